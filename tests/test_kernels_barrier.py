"""The compiled safety filter (encircle.kernels.barrier) on every one of its paths.

The filter of the kernels is checked against the reference team filter
:func:`encircle.safety.filter_inputs` (the same half-planes, the same exact QP) on
random configurations drawn so that each branch is taken: with and without speed
limits, points spread beyond the sensing radius of each other and within it, the
target and the obstacle active and inactive, escaping vehicles, the loop over every
vehicle and the cell list (and its merge for a vehicle that senses more than its
scratch holds), called once for the team (the trial schedule) and block by block (the
vehicle schedule), in exact and sampled mode.

Which path settled a vehicle is read from the half-plane scratch: the shortcut of
:func:`barrier.filter_inputs` (no pair within the sensing radius, no speed limits, no
escape, a nominal input inside its target and obstacle half-planes) keeps the nominal
input without writing a half-plane, while the full filter (``_filter_all``) writes at
least the target's. The scratch is filled with NaN before each call, so a vehicle whose
rows are still NaN was settled by the shortcut. Each test asserts the path it expects
for every vehicle and that every path was taken over its draws.

An end-to-end run drives a vehicle straight at the target, and one straight at an
obstacle, from just outside the safety distance, in both modes and both schedules.
"""

from __future__ import annotations

import itertools
import math
from typing import Any, NamedTuple

import numpy as np
import pytest

import encircle
from encircle import safety
from encircle.kernels import barrier, build
from encircle.kernels.structures import (
    ESC,
    NOMX,
    NOMY,
    NW,
    SST,
    TH,
    TRX,
    TRY,
    TVX,
    TVY,
    UX,
    UY,
    VVX,
    VVY,
)
from encircle.layout import CHANNELS
from encircle.plan import make_plan

#: The obstacle of the scenarios here, off the enclosing circle: centre x, y and radius, m.
OBSTACLE = (1.5, 7.5, 0.4)
#: The target row: position and velocity, m and m/s.
TARGET = (0.3, -0.2, 0.06, -0.02)


def _scenario(mode: str, limits: bool, n: int) -> encircle.Scenario:
    ring = [["target", 1]] + [[i, i % n + 1] for i in range(1, n + 1 if n > 2 else n)]
    extra: dict[str, Any] = {"vehicles.v_max": 0.5, "vehicles.omega_max": 2.0} if limits else {}
    return encircle.load_scenario("paper-sim-case1").replace(
        **{"safety.enabled": True, "mode": mode, "sample_period": 0.05, "vehicles.count": n,
           "graph.edges": ring, "graph.undirected": True, "formation.radius": 3.0,
           "obstacles": [{"center": list(OBSTACLE[:2]), "radius": OBSTACLE[2]}], **extra}
    )  # fmt: skip


class Case(NamedTuple):
    """A team's filter: the scenario, its kernels' safety group and the reference's keywords."""

    sc: encircle.Scenario
    sf: Any  # structures.Safety
    alpha: float
    beta: float
    ref: dict[str, Any]  # the keywords of safety.filter_inputs that give the same filter


def _case(mode: str, limits: bool, n: int) -> Case:
    sc = _scenario(mode, limits, n)
    plan = make_plan(sc)
    sf = build.safety(plan, exact=mode == "exact")
    lim = sc.safety_limits
    alpha, beta = (float(x) for x in sc.vehicles.offset)
    obs = np.array([OBSTACLE])
    # The reference computes its own distances from the scenario's: the continuous form
    # in exact mode, the sampled form (period, deviations) in sampled mode.
    ref: dict[str, Any] = dict(
        distance=lim.distance, sensing_radius=lim.sensing_radius, target_distance=lim.target_distance,
        obstacles=obs, margin=lim.margin, offset=(alpha, beta), v_max=sf.vcap, omega_max=sf.wcap,
    )  # fmt: skip
    if mode == "exact":
        ref["gamma"] = lim.gamma
    else:
        form = safety.sampled_form(
            lim.distance, lim.target_distance, math.hypot(alpha, beta), sc.sample_period,
            sc.vehicles.v_max, sc.vehicles.omega_max,
            plan.target.hold_departure(sc.duration, sc.sample_period, sc.dt),
        )  # fmt: skip
        assert (form.v_cap, form.omega_cap) == (sf.vcap, sf.wcap)
        ref.update(
            period=sc.sample_period, deviation=form.deviation,
            target_deviation=form.target_deviation,
        )  # fmt: skip
    return Case(sc, sf, alpha, beta, ref)


def _draw(rng: np.random.Generator, n: int, case: Case, spread: bool) -> tuple[np.ndarray, ...]:
    """Virtual points and nominal inputs: each vehicle near the target, near the obstacle
    or anywhere, heading at what it is near or anywhere. ``spread``: no two points within
    the sensing radius (redrawn until so)."""
    sf = case.sf
    d0 = sf.d_target
    ro = float(sf.obs[0, 2])
    anchors = [np.array(TARGET[:2]), np.array(OBSTACLE[:2])]
    sensing = math.sqrt(sf.sensing2)
    while True:
        pts = np.empty((n, 2))
        nom = np.empty((n, 2))
        near = rng.integers(0, 3, n)
        for i in range(n):
            if near[i] < 2:
                c = anchors[near[i]]
                keep = d0 if near[i] == 0 else ro
                angle = rng.uniform(-math.pi, math.pi)
                r = keep * rng.uniform(1.0, 1.6)
                pts[i] = c + r * np.array([math.cos(angle), math.sin(angle)])
                # Mostly at what it is near, sometimes away; fast enough to meet the
                # half-plane's slack gamma h (gamma = 1 / T_s in sampled mode).
                toward = (c - pts[i]) / r
                speed = max(1.0, 0.5 * sf.gamma * keep)
                nom[i] = speed * rng.uniform(-0.5, 1.5) * toward + rng.normal(0.0, 0.2, 2)
            else:
                pts[i] = rng.uniform(-6.0, 8.0, 2)
                nom[i] = rng.normal(0.0, 0.6, 2)
        gaps = np.linalg.norm(pts[:, None] - pts[None], axis=2) + np.diag(np.full(n, np.inf))
        if not spread or gaps.min() > sensing * (1 + 1e-9):
            return pts, nom


def _kept(case: Case, p: np.ndarray, u: np.ndarray) -> bool:
    """The shortcut's test with the kernels' numbers: u inside the target and obstacle
    half-planes (the same exact comparison)."""
    sf = case.sf
    ax, ay, b = safety.target_halfplane(*p, *TARGET, sf.d_target, sf.gamma)
    if ax * u[0] + ay * u[1] < b:
        return False
    for cx, cy, r in sf.obs:
        ax, ay, b = safety.obstacle_halfplane(*p, cx, cy, r, 0.0, sf.gamma)
        if ax * u[0] + ay * u[1] < b:
            return False
    return True


def _capped_reference(
    case: Case, pts: np.ndarray, nom: np.ndarray, heads: np.ndarray, esc: np.ndarray, cap: int
) -> tuple[np.ndarray, np.ndarray]:
    """The filter with at most ``cap`` pair half-planes per vehicle, those of the sensed
    vehicles of smallest index (what the kernels keep when the scratch is full), built
    from the kernels' numbers with the reference's builders and QP."""
    sf = case.sf
    n = len(pts)
    out, status = np.empty((n, 2)), np.empty(n, np.int64)
    a, b = np.zeros((cap + 5 + len(sf.obs), 2)), np.zeros(cap + 5 + len(sf.obs))
    for i in range(n):
        u = nom[i]
        if esc[i]:
            u = np.array(safety.roundabout_input(*pts[i], *TARGET, *nom[i]))
        k = 0
        for j in range(n):
            if j != i and k < cap and np.sum((pts[i] - pts[j]) ** 2) <= sf.sensing2:
                a[k, 0], a[k, 1], b[k] = safety.pair_halfplane(
                    *pts[i], *pts[j], sf.d_pair, sf.gamma
                )
                k += 1
        a[k, 0], a[k, 1], b[k] = safety.target_halfplane(*pts[i], *TARGET, sf.d_target, sf.gamma)
        k += 1
        for cx, cy, r in sf.obs:
            a[k, 0], a[k, 1], b[k] = safety.obstacle_halfplane(*pts[i], cx, cy, r, 0.0, sf.gamma)
            k += 1
        k = safety.speed_halfplanes(heads[i], case.alpha, case.beta, sf.vcap, sf.wcap, a, b, k)
        *out[i], status[i] = safety.solve_qp2(u, a, b, k)
    return out, status


def _blocks(rng: np.random.Generator, n: int, schedule: str) -> list[tuple[int, int]]:
    """The calls of one command: the whole team (trials), or consecutive blocks (vehicles;
    the kernels' blocks are 2048 vehicles, smaller here so that a block starts mid-team)."""
    if schedule == "trials":
        return [(0, n)]
    cuts = np.sort(rng.choice(np.arange(1, n), size=min(n - 1, 2), replace=False))
    edges = [0, *cuts.tolist(), n]
    return list(itertools.pairwise(edges))


class Paths(NamedTuple):
    shortcut: int  # vehicles settled by the shortcut
    full: int  # vehicles settled by the full filter
    target_out: int  # ... of which the shortcut refused at the target's half-plane
    obstacle_out: int  # ... at the obstacle's
    status: tuple[int, int, int]  # statuses seen: UNCHANGED, CONSTRAINED, INFEASIBLE
    overfull: int  # vehicles that sensed more vehicles than the scratch holds


def _run_draws(
    mode: str, schedule: str, limits: str, spread: bool, *, draws: int, seed: int,
    grid: int = 0, escape: bool = False, cap: int | None = None,
) -> Paths:  # fmt: skip
    """``draws`` random teams through the kernels' filter, each checked against the
    reference with the path of every vehicle asserted; the paths taken, counted."""
    rng = np.random.default_rng(seed)
    n = 7
    case = _case(mode, limits != "none", n)
    sf = case.sf._replace(grid=grid, escape=int(escape))
    if limits == "v only":  # one limit is enough to leave the shortcut
        sf = sf._replace(wcap=math.inf)
    case = case._replace(sf=sf)
    ref_kw = {**case.ref, "v_max": sf.vcap, "omega_max": sf.wcap}
    plan = make_plan(case.sc)
    md = build.model(plan, mode == "exact")
    scr = build.scratch(plan, md._replace(safety=sf), 1)
    m_max = scr.a.shape[2] if cap is None else cap + 5 + sf.obs.shape[0]
    cx, cy, start, fill, order = (x[0] for x in (scr.cx, scr.cy, scr.start, scr.fill, scr.order))
    counts = dict(shortcut=0, full=0, target_out=0, obstacle_out=0, overfull=0)
    seen = [0, 0, 0]
    for _ in range(draws):
        pts, nom = _draw(rng, n, case, spread)
        heads = rng.uniform(-math.pi, math.pi, n)
        esc = (rng.random(n) < 0.3) if escape else np.zeros(n, bool)
        w = np.full((NW, n), np.nan)
        w[VVX], w[VVY], w[UX], w[UY] = pts[:, 0], pts[:, 1], nom[:, 0], nom[:, 1]
        # A stale escape flag must be ignored when the escape is off.
        w[ESC] = np.where(esc, 1.0, 0.0) if escape else (rng.random(n) < 0.3)
        state = np.zeros((n, CHANNELS))
        state[:, TH] = heads
        trow = np.zeros(10)
        trow[[TRX, TRY, TVX, TVY]] = TARGET
        a = np.full((n, m_max, 2), np.nan)
        b = np.full((n, m_max), np.nan)
        if grid:
            barrier.bin_points(w[VVX], w[VVY], sf.cell, cx, cy, start, fill, order)
        blocks = _blocks(rng, n, schedule)
        for lo, hi in blocks:
            barrier.filter_inputs(
                lo, hi, state, w, case.alpha, case.beta, sf, a, b, cx, cy, start, order, trow
            )  # fmt: skip
        if cap is None:
            ref, status = safety.filter_inputs(
                pts, nom, target=np.array(TARGET[:2]), target_velocity=np.array(TARGET[2:]),
                headings=heads, escaping=esc, **ref_kw,
            )  # fmt: skip
        else:
            ref, status = _capped_reference(case, pts, nom, heads, esc, cap)
        # Every number of the reference, to the last bit (the same arithmetic compiled).
        np.testing.assert_array_equal(w[UX], ref[:, 0])
        np.testing.assert_array_equal(w[UY], ref[:, 1])
        np.testing.assert_array_equal(w[SST], status)
        np.testing.assert_array_equal(w[NOMX], nom[:, 0])
        np.testing.assert_array_equal(w[NOMY], nom[:, 1])
        # The path of every vehicle: the shortcut from the start of a block while each
        # vehicle passes its test, the full filter from the first that does not.
        gaps = np.sum((pts[:, None] - pts[None]) ** 2, axis=2) + np.diag(np.full(n, np.inf))
        open_ = not grid and gaps.min() > sf.sensing2 and sf.vcap == sf.wcap == math.inf
        if cap is not None:
            counts["overfull"] += int(np.sum(np.sum(gaps <= sf.sensing2, axis=1) > cap))
        untouched = np.all(np.isnan(a), axis=(1, 2)) & np.all(np.isnan(b), axis=1)
        for lo, hi in blocks:
            short = open_
            for i in range(lo, hi):
                kept = _kept(case, pts[i], nom[i])
                short = short and not esc[i] and kept
                assert untouched[i] == short, (i, blocks, "shortcut" if short else "full filter")
                counts["shortcut" if short else "full"] += 1
                if open_ and not esc[i] and not kept:
                    ax, ay, bt = safety.target_halfplane(*pts[i], *TARGET, sf.d_target, sf.gamma)
                    at_target = ax * nom[i, 0] + ay * nom[i, 1] < bt
                    counts["target_out" if at_target else "obstacle_out"] += 1
        for s in status:
            seen[int(s)] += 1
    return Paths(**counts, status=(seen[0], seen[1], seen[2]))


@pytest.mark.parametrize("schedule", ["trials", "vehicles"])
def test_the_shortcut_and_the_full_filter_equal_the_reference_exact_mode(schedule: str) -> None:
    # Spread and no limits: the shortcut's own case, refused at the target and at the
    # obstacle; with the points close or with limits the full filter every time.
    spread = _run_draws("exact", schedule, "none", True, draws=40, seed=1)
    assert spread.shortcut > 15 and spread.full > 15
    assert spread.target_out >= 5 and spread.obstacle_out >= 5
    assert spread.status[safety.UNCHANGED] > 0 and spread.status[safety.CONSTRAINED] > 0
    close = _run_draws("exact", schedule, "none", False, draws=15, seed=2)
    assert close.full > close.shortcut  # points within sensing: the shortcut is off
    for limits in ("both", "v only"):
        lim = _run_draws("exact", schedule, limits, True, draws=12, seed=3)
        assert lim.shortcut == 0 and lim.status[safety.CONSTRAINED] > 0


@pytest.mark.parametrize("schedule", ["trials", "vehicles"])
def test_the_sampled_filter_equals_the_reference_on_every_path(schedule: str) -> None:
    # Sampled mode always caps the speeds, so the full filter settles every vehicle.
    for spread, seed in ((True, 4), (False, 5)):
        paths = _run_draws("sampled", schedule, "none", spread, draws=15, seed=seed)
        assert paths.shortcut == 0 and paths.status[safety.CONSTRAINED] > 0
    paths = _run_draws("sampled", schedule, "both", False, draws=12, seed=6)
    assert paths.shortcut == 0 and paths.status[safety.CONSTRAINED] > 0


@pytest.mark.parametrize("mode", ["exact", "sampled"])
def test_escaping_vehicles_leave_the_shortcut_and_are_filtered_from_the_roundabout(
    mode: str,
) -> None:
    paths = _run_draws(mode, "vehicles", "none", True, draws=25, seed=7, escape=True)
    assert paths.full > 0 and paths.status[safety.CONSTRAINED] > 0
    if mode == "exact":
        assert paths.shortcut > 0


@pytest.mark.parametrize("mode", ["exact", "sampled"])
def test_the_cell_list_and_a_full_scratch_equal_the_reference(mode: str) -> None:
    # The cell list (never the shortcut), then both neighbour searches with room for two
    # pair half-planes only: the two sensed vehicles of smallest index are kept (the cell
    # list's merge, the loop's count).
    grid = _run_draws(mode, "trials", "none", False, draws=15, seed=8, grid=1)
    assert grid.shortcut == 0 and grid.status[safety.CONSTRAINED] > 0
    for g in (1, 0):
        full = _run_draws(mode, "vehicles", "both", False, draws=15, seed=9, grid=g, cap=2)
        assert full.shortcut == 0 and full.status[safety.CONSTRAINED] > 0
        assert full.overfull > 0


def test_a_vehicle_heading_at_the_target_from_just_outside_d0_is_slowed() -> None:
    # One vehicle 1.05 d_0 from a target at rest, its nominal input -1 m/s straight at
    # it: the half-plane 2 dx u >= -gamma (dx^2 - d0^2) allows
    # u = -gamma (1.05^2 - 1) d0 / 2.1 = -0.02928... m/s (d0 = 0.6, gamma = 1).
    case = _case("exact", False, 2)
    sf = case.sf._replace(obs=np.zeros((0, 3)))
    d0 = sf.d_target
    w = np.zeros((NW, 1))
    w[VVX, 0], w[UX, 0] = 1.05 * d0, -1.0
    a, b = np.full((1, 8, 2), np.nan), np.full((1, 8), np.nan)
    none = np.zeros(0, np.int64)
    barrier.filter_inputs(
        0, 1, np.zeros((1, CHANNELS)), w, case.alpha, case.beta, sf, a, b, none, none,
        np.zeros(2, np.int64), none, np.zeros(10),
    )  # fmt: skip
    expected = -sf.gamma * (1.05**2 - 1.0) * d0 / 2.1
    assert w[UX, 0] == pytest.approx(expected, rel=1e-12)
    assert w[UX, 0] == pytest.approx(-0.029285714285714, rel=1e-9)
    assert w[UY, 0] == 0.0 and w[SST, 0] == safety.CONSTRAINED


# ------------------------------------------------------------------ end to end
def _straight_at(what: str, mode: str) -> tuple[encircle.Scenario, np.ndarray, float, float]:
    """Vehicle 1's law drives its virtual point straight through the target (or the
    obstacle), heading at it from 1.05 times the distance of its half-plane (the
    scenario's distance in exact mode, its sampled form's d_2 in sampled mode); vehicle 2
    waits on its place on the circle, beyond the sensing radius. Returns the scenario,
    the centre, the distance that must hold and that of the half-plane."""
    sc = _scenario(mode, False, 2).replace(
        **{"duration": 6.0, "target.speed": 0.0, "sensor.covariance": 0.0}
    )
    alpha = float(sc.vehicles.offset[0])
    lim = sc.safety_limits
    xi = float(sc.formation.radius)
    if what == "target":
        centre, bound = np.zeros(2), lim.target_distance
    else:
        # An obstacle beyond vehicle 1's place on the circle, (alpha + xi, 0).
        centre, bound = np.array([alpha + xi + 1.5, 0.0]), 0.3 + lim.margin
        sc = sc.replace(obstacles=[{"center": centre.tolist(), "radius": 0.3}])
    sf = build.safety(make_plan(sc), exact=mode == "exact")
    keep = sf.d_target if what == "target" else float(sf.obs[0, 2])
    if what == "target":  # on the other side of the target from its place
        point, heading = np.array([-1.05 * keep, 0.0]), 0.0
    else:  # beyond the obstacle
        point, heading = centre + np.array([1.05 * keep, 0.0]), math.pi
    poses = [
        [point[0] - alpha * math.cos(heading), point[1] - alpha * math.sin(heading), heading],
        [-xi, 0.0, 0.0],  # vehicle 2's virtual point on its place (alpha - xi, 0)
    ]
    data = sc.to_dict()
    del data["vehicles"]["initial_region"]
    data["vehicles"]["initial_poses"] = poses
    return encircle.load_scenario(data), centre, bound, keep


@pytest.mark.parametrize("what", ["target", "obstacle"])
@pytest.mark.parametrize("mode", ["exact", "sampled"])
def test_driving_straight_at_the_target_or_an_obstacle_keeps_the_distance(
    what: str, mode: str
) -> None:
    sc, centre, bound, keep = _straight_at(what, mode)
    alpha = float(sc.vehicles.offset[0])
    runs = [encircle.simulate(sc, schedule=s) for s in ("trials", "vehicles")]
    off = encircle.simulate(sc.replace(**{"safety.enabled": False}))

    def gap(res: encircle.Result) -> np.ndarray:
        x, y, th = (np.asarray(res[v])[..., 0].reshape(-1) for v in ("x", "y", "theta"))
        return np.hypot(x + alpha * np.cos(th) - centre[0], y + alpha * np.sin(th) - centre[1])

    # Without the filter the law drives the point through (the test has teeth) ...
    assert gap(off).min() < 0.5 * bound
    for res in runs:
        g = gap(res)
        assert g[0] == pytest.approx(1.05 * keep)
        # ... with it the point never comes within the distance: at every dt point in
        # sampled mode (the discrete form's guarantee), up to the integration error of
        # RK4 across the filter's switch in exact mode (docs/safety.md, section 9).
        tol = 1e-9 if mode == "sampled" else 1e-4 * bound
        assert g.min() >= bound - tol, g.min()
        # And it came to the half-plane's distance: the constraint was at work.
        assert g.min() < 1.02 * keep
    np.testing.assert_array_equal(runs[0]["x"], runs[1]["x"])
