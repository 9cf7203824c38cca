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
    E1,
    ESC,
    GRX,
    GRY,
    NOMX,
    NOMY,
    NW,
    PX,
    PY,
    SST,
    STL,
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
from encircle.plan import make_plan, safety_constants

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
    sf = safety_constants(plan, exact=mode == "exact")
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


def _draw(
    rng: np.random.Generator, n: int, case: Case, spread: bool, ring: bool = False
) -> tuple[np.ndarray, ...]:
    """Virtual points and nominal inputs: each vehicle near the target, near the obstacle
    or anywhere, heading at what it is near or anywhere. ``spread``: no two points within
    the sensing radius (redrawn until so). ``ring``: instead, one point and the others on
    a ring about it, each sensing four or five others in the cells all round it."""
    sf = case.sf
    if ring:
        turn = rng.uniform(0.0, 2.0 * math.pi) + np.linspace(0.0, 2.0 * math.pi, n, endpoint=False)
        pts = 0.65 * math.sqrt(sf.sensing2) * np.column_stack([np.cos(turn), np.sin(turn)])
        pts[0] = 0.0
        return pts[rng.permutation(n)] + rng.uniform(-3.0, 3.0, 2), rng.normal(0.0, 0.6, (n, 2))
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
    grid: int = 0, escape: bool = False, cap: int | None = None, ring: bool = False,
) -> Paths:  # fmt: skip
    """``draws`` random teams through the kernels' filter, each checked against the
    reference with the path of every vehicle asserted; the paths taken, counted."""
    rng = np.random.default_rng(seed)
    n = 7
    case = _case(mode, limits != "none", n)
    sf = case.sf._replace(grid=grid, escape=int(escape))
    if limits == "v only":  # one limit is enough to leave the shortcut
        sf = sf._replace(wcap=math.inf)
    if limits == "omega only":
        sf = sf._replace(vcap=math.inf)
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
        pts, nom = _draw(rng, n, case, spread, ring)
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
    for limits in ("both", "v only", "omega only"):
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
        # Every vehicle of a ring senses more than two, in the cells on all its sides.
        ring = _run_draws(mode, "trials", "both", False, draws=6, seed=10, grid=g, cap=2,
                          ring=True)  # fmt: skip
        assert ring.overfull >= 5 * 6  # all but the two beside the gap in the ring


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
    sf = safety_constants(make_plan(sc), exact=mode == "exact")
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


# ------------------------------------------------------------------ the other safety phases
def _outputs(n: int) -> Any:
    sc = _scenario("exact", False, n)
    return build.outputs(make_plan(sc), 1, 0, 0, every=1, metrics=True, ens_every=1)


@pytest.mark.parametrize("grid", [0, 1])
def test_the_body_metrics_equal_their_definition(grid: int) -> None:
    """Smallest body-centre separation and target distance, and the overlapping pairs
    counted once each over steps, by the pair loop and by the cell list. The bodies come
    in overlapping pairs about corners of the cells, so that every pair straddles their
    edges, in every direction."""
    n = 25
    case = _case("exact", False, n)
    sf = case.sf._replace(grid=grid)
    plan = make_plan(case.sc)
    md = build.model(plan, True)
    scr = build.scratch(plan, md._replace(safety=sf), 1)
    cx, cy, start, fill, order = (x[0] for x in (scr.cx, scr.cy, scr.start, scr.fill, scr.order))
    out = _outputs(n)
    rng = np.random.default_rng(11)
    grow = np.zeros(5)
    overlapping: set[tuple[int, int]] = set()
    best, tbest = math.inf, math.inf
    cell2 = sf.cell**2
    # The same pairs at every step (each counted once), numbered in a random order.
    numbering = rng.permutation(n)
    # Bodies further apart than the sensing radius: the cell list keeps it as the smallest.
    st = np.zeros((n, CHANNELS))
    st[:, PX] = 2.0 * sf.cell * np.arange(n)
    barrier.separations(0, st, grow, sf, cx, cy, start, fill, order, out)
    apart = float(np.diff(st[:, PX]).min() ** 2)
    assert out.sep[0] == (cell2 if grid else apart)
    out.sep[0] = out.tdist[0] = math.inf
    for _ in range(6):
        st = np.zeros((n, CHANNELS))
        # The lowest body (the cells count from it) alone; each pair about a corner of
        # the cells, one body on either side of it in both x and y.
        pick = rng.choice(25, n // 2, replace=False)  # corners two cells apart
        corners = -10.0 + sf.cell * (1 + 2 * np.column_stack([pick // 5, pick % 5]))
        turn = rng.uniform(-math.pi, math.pi, n // 2)
        half = 0.45 * math.sqrt(sf.coll2) * np.column_stack([np.cos(turn), np.sin(turn)])
        lowest = np.array([[-10.0, -10.0]])
        bodies = np.concatenate([corners + half, corners - half, lowest])[numbering]
        st[:, PX], st[:, PY] = bodies.T
        grow[GRX], grow[GRY] = rng.normal(0.0, 0.5, 2)
        barrier.separations(0, st, grow, sf, cx, cy, start, fill, order, out)
        d2 = np.sum((st[:, None, :2] - st[None, :, :2]) ** 2, axis=2)
        iu = np.triu_indices(n, 1)
        best = min(best, float(d2[iu].min()))
        overlapping |= {(int(i), int(j)) for i, j in zip(*iu, strict=True) if d2[i, j] < sf.coll2}
        tbest = min(tbest, float(np.min(np.sum((st[:, :2] - grow[[GRX, GRY]]) ** 2, axis=1))))
        # The cell list sees pairs within the sensing radius only, and says so.
        assert out.sep[0] == (min(best, cell2) if grid else best)
        assert out.tdist[0] == tbest
        assert out.ncoll[0] == len(overlapping)
    assert len(overlapping) == n // 2  # each pair once, however many steps it overlaps


def test_the_escape_step_infeasible_count_and_deadlock_counters() -> None:
    n = 6
    case = _case("exact", False, n)
    sf = case.sf._replace(escape=1, stall_steps=2, escape_steps=2)
    rng = np.random.default_rng(12)
    out = _outputs(n)
    trow = np.zeros(10)
    trow[[TRX, TRY, TVX, TVY]] = TARGET
    w = np.zeros((NW, n))
    count, esc = np.zeros(n, np.int64), np.zeros(n, np.int64)
    stall, dead, infeasible = np.zeros(n, np.int64), 0, 0
    for _ in range(12):
        w[VVX], w[VVY] = rng.normal(0.0, 1.0, (2, n))
        w[NOMX], w[NOMY] = rng.normal(0.0, 1.0, (2, n)) * rng.choice([0.0, 1.0], (2, n))
        slow = rng.random(n) < 0.6
        w[UX] = np.where(slow, TARGET[2], rng.normal(0.0, 1.0, n))
        w[UY] = np.where(slow, TARGET[3], rng.normal(0.0, 1.0, n))
        w[SST] = rng.choice([safety.UNCHANGED, safety.CONSTRAINED, safety.INFEASIBLE], n)
        w[E1] = rng.choice([0.0, sf.stall_error, 2.0 * sf.stall_error], n)  # at it: no stall
        w[STL], w[ESC] = count, esc
        before = esc.copy()
        for i in range(n):
            count[i], esc[i] = safety.escape_update(
                int(count[i]), int(esc[i]), int(w[SST, i]), (w[VVX, i], w[VVY, i]), TARGET,
                (w[NOMX, i], w[NOMY, i]), (w[UX, i], w[UY, i]), sf.stall_speed, sf.demand,
                sf.escape_steps,
            )  # fmt: skip
        changed = barrier.escape_step(0, n, w, sf, trow)
        assert changed == int(np.sum(esc != before))
        np.testing.assert_array_equal(w[STL], count)
        np.testing.assert_array_equal(w[ESC], esc)
        barrier.count_infeasible(0, w, out)
        infeasible += int(np.sum(w[SST] == safety.INFEASIBLE))
        assert out.infeas[0] == infeasible
        barrier.deadlocks(0, w, sf, trow, out)
        speed2 = (w[UX] - TARGET[2]) ** 2 + (w[UY] - TARGET[3]) ** 2
        held = (w[SST] != safety.UNCHANGED) & (np.abs(w[E1]) > sf.stall_error)
        held &= speed2 <= sf.stall_speed**2
        stall = np.where(held, stall + 1, 0)
        dead += int(np.sum(held & (stall == sf.stall_steps)))
        np.testing.assert_array_equal(out.stall[0], stall)
        assert out.dead[0] == dead
    assert dead > 0 and infeasible > 0 and esc.any()
    # Off, the escape changes nothing.
    w[STL] = -7.0
    assert barrier.escape_step(0, n, w, sf._replace(escape=0), trow) == 0
    assert np.all(w[STL] == -7.0)


@pytest.mark.parametrize("mode", ["exact", "sampled"])
def test_the_cell_list_writes_the_half_planes_of_the_pair_loop_in_their_order(mode: str) -> None:
    """The sensed vehicles' half-planes in increasing index of the other vehicle, whichever
    neighbour search found them: the same rows of the scratch, bit for bit."""
    n = 7
    case = _case(mode, True, n)
    plan = make_plan(case.sc)
    md = build.model(plan, mode == "exact")
    rows = []
    for grid in (0, 1):
        sf = case.sf._replace(grid=grid)
        scr = build.scratch(plan, md._replace(safety=sf), 1)
        cx, cy, start, fill, order = (
            x[0] for x in (scr.cx, scr.cy, scr.start, scr.fill, scr.order)
        )
        draw = np.random.default_rng(14)
        got = []
        for _ in range(5):
            pts, nom = _draw(draw, n, case._replace(sf=sf), False, ring=True)
            w = np.zeros((NW, n))
            w[VVX], w[VVY], w[UX], w[UY] = pts[:, 0], pts[:, 1], nom[:, 0], nom[:, 1]
            a, b = np.full(scr.a.shape[1:], np.nan), np.full(scr.b.shape[1:], np.nan)
            if grid:
                barrier.bin_points(w[VVX], w[VVY], sf.cell, cx, cy, start, fill, order)
            barrier.filter_inputs(
                0, n, np.zeros((n, CHANNELS)), w, case.alpha, case.beta, sf, a, b, cx, cy,
                start, order, np.zeros(10),
            )  # fmt: skip
            got.append((a, b))
        rows.append(got)
    for (a0, b0), (a1, b1) in zip(*rows, strict=True):
        np.testing.assert_array_equal(a0, a1)
        np.testing.assert_array_equal(b0, b1)


def test_the_overlap_set_counts_each_pair_once_through_collisions() -> None:
    # Pairs whose keys hash to the same slot of a 16-slot set: each is new once, then not.
    hits = np.full(16, -1, dtype=np.int64)
    n = 50
    slot = {}
    for i in range(n):
        for j in range(i + 1, n):
            slot.setdefault((i * n + j) * barrier._HX & 15, []).append((i, j))
    same = max(slot.values(), key=len)[:5]
    assert len(same) == 5
    count = 0
    for i, j in same:
        count += barrier._pair_key(i, j, n, hits, count)
    assert count == 5
    for i, j in same:
        assert barrier._pair_key(i, j, n, hits, count) == 0
