r"""The setup of a run, defined once: its operators, time grid, generators and draws.

Everything that runs a scenario (:func:`encircle.simulate`, the analysis'
filter-only runs, the runtime's world, sweeps and the benchmarks' references)
derives its numbers from here, so they agree by construction:

* :func:`make_plan`: the operators of (8), (14)-(15), (16)/(25) and (34)-(35);
* :func:`time_grid`: the steps ``t_k = k dt``, ``k = 0 .. n_steps``, and the
  sensor instants ``t_s = s T_sens`` with the sample held at each step;
* :func:`trial_rng`: trial ``i`` draws from ``SeedSequence(seed, spawn_key=(i,))``;
* :func:`draw_trials`: the draw order of a trial, **initial poses first, then
  the measurement noise, then the link failures of a changing team**, so the
  poses do not depend on the noise setting and neither on the link failures;
* :func:`link_count`, :func:`link_instants`, :func:`draw_links`: the links of a
  changing team, their instants and their states; :func:`epoch_index`: the epoch
  (:mod:`encircle.teams`) in force at each step;
* :func:`check_sampled_stability`: the refusal of an unstable sampled setting;
* :func:`estimate_run` and :func:`check_run_size`: the memory and time of a
  run from its sizes, and the refusal, before anything is allocated, of one
  that does not fit under :func:`memory_limit`.
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from dataclasses import dataclass
from functools import cached_property, lru_cache
from typing import TYPE_CHECKING, Any, NamedTuple

import numpy as np

from ._lazy import LazyModule
from .control import LawOperators, max_stable_sample_period, sampled_spectral_radius
from .errors import InputError, ScenarioError, UnstableSettingError
from .filters import FilterOperators
from .formation import FormationParams, adaptive_angle, circle_positions, heading_statistic
from .layout import ANGLE, CHANNELS, ESTIMATE_VARS, FILT, POSE, VEHICLE_VARS
from .metrics import SETTLE_FRACTION
from .noise import draw_noise, noise_factor
from .safety import SafetyConstants, sampled_distances, sampled_form
from .scenario import Region, Scenario
from .targets import Target, TargetState
from .teams import Epoch, bernoulli_links, markov_links, respace_profile
from .vehicles import VehicleParams

if TYPE_CHECKING:
    import scipy.sparse as sp
else:
    sp = LazyModule("scipy.sparse")

__all__ = [
    "MEMORY_LIMIT_ENV",
    "Plan",
    "RunSetup",
    "RunSize",
    "Stability",
    "TimeGrid",
    "TrialDraws",
    "check_run_size",
    "check_sampled_stability",
    "draw_links",
    "draw_trials",
    "epoch_index",
    "estimate_run",
    "link_count",
    "link_instants",
    "make_plan",
    "memory_limit",
    "respace_columns",
    "safe_poses",
    "safety_constants",
    "time_grid",
    "trial_rng",
]


@dataclass(frozen=True, eq=False)
class Plan:
    """Everything a run needs, derived once from a scenario.

    Attributes
    ----------
    scenario : Scenario
    vehicle : VehicleParams
    law : LawOperators
    filt : FilterOperators
        Built for the leaders even when the filter is off (used by the analysis).
    formation : FormationParams
    target : Target
    r_fixed : numpy.ndarray, shape (N, 2)
        Positions (16) when the formation is the fixed circle.
    """

    scenario: Scenario
    vehicle: VehicleParams
    law: LawOperators
    filt: FilterOperators
    formation: FormationParams
    target: Target
    r_fixed: np.ndarray

    @property
    def n(self) -> int:
        return self.scenario.vehicles.count

    @property
    def leaders(self) -> np.ndarray:
        """0-based indices of the leaders, shape (m,)."""
        return self.filt.index

    @property
    def filter_on(self) -> bool:
        return self.scenario.filter.enabled

    @property
    def noisy(self) -> bool:
        return bool(np.any(self.scenario.covariance != 0))

    @cached_property
    def noise_factor(self) -> np.ndarray:
        """:func:`~encircle.noise.noise_factor` of W, shape (2, 2) (read-only)."""
        factor = noise_factor(self.scenario.covariance)
        factor.setflags(write=False)
        return factor


def make_plan(scenario: Scenario, target: Target | None = None) -> Plan:
    """Derive the operators of a run from a validated scenario.

    ``target`` overrides ``scenario.target`` (e.g. a
    :class:`~encircle.CallableTarget`).
    """
    v = scenario.vehicles
    vehicle = VehicleParams(v.offset[0], v.offset[1], v.v_max, v.omega_max)
    graph = scenario.network
    f = scenario.formation
    formation = FormationParams(
        f.kind, f.radius, scenario.angles, f.k_r, f.heading_rule, f.speed_rule, f.tau, f.rate
    )
    filt = FilterOperators(graph, scenario.filter.gain)
    if scenario.filter.enabled:
        filt.warn_if_asymmetric()
    return Plan(
        scenario=scenario,
        vehicle=vehicle,
        law=LawOperators(graph, v.gains),
        filt=filt,
        formation=formation,
        target=target if target is not None else scenario.build_target(),
        r_fixed=circle_positions(f.radius, scenario.angles),
    )


# ----------------------------------------------------------------- time grid
@dataclass(frozen=True, eq=False)
class TimeGrid:
    r"""The instants of a run.

    Attributes
    ----------
    dt : float
        Step, s.
    n_steps : int
        Steps of the run, :math:`\lceil \text{duration} / dt \rceil` (at least 1).
    time : numpy.ndarray, shape (n_steps + 1,)
        :math:`t_k = k\,dt`, s.
    sensor_period : float
        :math:`T_{sens}`, s.
    sample_time : numpy.ndarray, shape (n_samples,)
        Sensor instants :math:`t_s = s\,T_{sens}` up to the last step, s.
    sample_index : numpy.ndarray of int64, shape (n_steps + 1,)
        Index of the sensor sample held at each step (32).
    sub : int
        Steps per controller tick: ``sample_period / dt`` in sampled mode, 1 in
        exact mode.
    """

    dt: float
    n_steps: int
    time: np.ndarray
    sensor_period: float
    sample_time: np.ndarray
    sample_index: np.ndarray
    sub: int

    @property
    def n_samples(self) -> int:
        return int(self.sample_time.size)

    @property
    def tick(self) -> float:
        """Controller period ``sub * dt`` (``dt`` in exact mode), s."""
        return self.sub * self.dt


def n_steps_of(scenario: Scenario) -> int:
    """Steps of a run of the scenario, without building its grid."""
    return max(1, math.ceil(scenario.duration / scenario.dt - 1e-9))


def time_grid(scenario: Scenario) -> TimeGrid:
    """The steps and sensor instants of a run of ``scenario``."""
    dt = scenario.dt
    n_steps = n_steps_of(scenario)
    time = dt * np.arange(n_steps + 1)
    period = scenario.sensor.period
    n_samples = math.floor(n_steps * dt / period + 1e-9) + 1
    sub = 1 if scenario.mode == "exact" else round(scenario.sample_period / dt)
    return TimeGrid(
        dt=dt,
        n_steps=n_steps,
        time=time,
        sensor_period=period,
        sample_time=period * np.arange(n_samples),
        sample_index=np.floor(time / period + 1e-9).astype(np.int64),
        sub=sub,
    )


# ----------------------------------------------------------- random draws
def trial_rng(seed: int, trial: int) -> np.random.Generator:
    """The generator of trial ``trial``: independent of how trials are grouped."""
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(trial,)))


@dataclass(frozen=True, eq=False)
class TrialDraws:
    """The random inputs of a group of trials, drawn in the one draw order.

    Attributes
    ----------
    state : numpy.ndarray, shape (T, N, CHANNELS)
        Initial state (:mod:`encircle.layout`): the poses, the formation's
        low-pass angle state and, when the filter is on, the leaders' filter
        states at their first measurement.
    noise : numpy.ndarray or None, shape (T, n_samples, m, 2)
        Measurement noise of (32) at the sensor instants, m; ``None`` when the
        covariance is zero.
    measurements : numpy.ndarray, shape (T, n_samples, m, 2)
        Held measurements :math:`r_{obj}(t_s) + w` (a broadcast view when
        noise-free), m.
    redraws : numpy.ndarray of int64, shape (T,)
        Poses redrawn to start inside the safe set (:func:`safe_poses`); zeros with
        the safety filter off or given poses.
    links : numpy.ndarray of int8 or None, shape (T, n_li, L)
        A changing team's link states (:func:`draw_links`), 1 where up; ``None``
        without link failures.
    """

    state: np.ndarray
    noise: np.ndarray | None
    measurements: np.ndarray
    redraws: np.ndarray
    links: np.ndarray | None = None


def draw_trials(
    plan: Plan,
    grid: TimeGrid,
    seed: int,
    first_trial: int,
    count: int,
    *,
    sample_r: np.ndarray | None = None,
) -> TrialDraws:
    """Draw trials ``first_trial .. first_trial + count - 1``: poses, then noise, then links.

    A vehicle absent at t = 0 (its first event a join) gets its pose drawn like the
    others (the draws do not depend on the events), then replaced by its join pose.
    ``sample_r`` (n_samples, 2): the target at the sensor instants, when the caller
    has it already (else evaluated here), m.
    """
    rngs = [trial_rng(seed, first_trial + k) for k in range(count)]
    redraws = np.zeros(count, dtype=np.int64)
    state = initial_state(plan, rngs, redraws)
    m = int(plan.leaders.size)
    if sample_r is None:
        sample_r = plan.target.evaluate(grid.sample_time).r
    noise: np.ndarray | None = None
    if plan.noisy:
        cov = plan.scenario.covariance
        factor = plan.noise_factor
        noise = np.stack([draw_noise(rng, grid.n_samples, m, cov, factor) for rng in rngs])
        meas = sample_r[None, :, None, :] + noise
    else:
        meas = np.broadcast_to(sample_r[None, :, None, :], (count, grid.n_samples, m, 2))
    if plan.filter_on:
        # The filter starts at the first measurement.
        state[:, plan.leaders, FILT] = meas[:, 0]
    links = None
    if plan.scenario.changing:
        join_poses(plan.scenario, state)
        if plan.scenario.graph.link_failures:
            links = np.stack([draw_links(plan, grid, rng) for rng in rngs])
    return TrialDraws(state, noise, meas, redraws, links)


# ----------------------------------------------------------- a changing team
def join_poses(scenario: Scenario, state: np.ndarray) -> None:
    """Vehicles absent at t = 0 start at the pose of their first join (state (T, N, CHANNELS))."""
    seen: set[int] = set()
    for ev in sorted(scenario.events, key=lambda e: e.time):
        if ev.vehicle in seen:
            continue
        seen.add(ev.vehicle)
        if ev.kind == "join" and ev.pose is not None:
            state[:, ev.vehicle - 1, POSE] = np.asarray(ev.pose, dtype=float)


def link_count(plan: Plan) -> int:
    """Links L of a changing team: the E edges of the union graph, then the N target links.

    Link e < E is entry e of the vehicles' adjacency (the union of the run's graphs,
    :attr:`Scenario.network`) in CSR order, rows the receivers, senders ascending;
    link E + i is vehicle i's view of the target (drawn for every vehicle, read
    only where i is a leader).
    """
    adj = sp.csr_array(plan.law.adjacency)
    adj.sum_duplicates()
    return int(adj.nnz) + plan.n


def link_instants(scenario: Scenario, grid: TimeGrid) -> int:
    """Instants at which the links are drawn: the ticks (sampled mode) or the steps (exact)."""
    if scenario.mode == "sampled":
        return grid.n_steps // grid.sub + 1
    return grid.n_steps + 1


def draw_links(plan: Plan, grid: TimeGrid, rng: np.random.Generator) -> np.ndarray:
    """One trial's link states, shape (n_li, L) int8, 1 where up (:func:`link_count`).

    Sampled mode: independent Bernoulli draws (:func:`encircle.teams.bernoulli_links`)
    with ``link_loss`` on the vehicle links and ``target_link_loss`` (default
    ``link_loss``) on the target links; every link is up at the first tick (the
    run starts from a connected team). Exact mode: the Markov chains of
    :func:`encircle.teams.markov_links` with the up and down times.
    """
    sc = plan.scenario
    g = sc.graph
    count = link_count(plan)
    e = count - plan.n
    instants = link_instants(sc, grid)
    if sc.mode == "sampled":
        loss = np.empty(count)
        lv = g.link_loss or 0.0
        loss[:e] = lv
        loss[e:] = g.target_link_loss if g.target_link_loss is not None else lv
        up = bernoulli_links(rng, instants, loss)
        up[0] = 1
        return up
    up_t = np.full(count, math.inf)
    down_t = np.ones(count)
    if g.link_up_time is not None and g.link_down_time is not None:
        up_t[:e], down_t[:e] = g.link_up_time, g.link_down_time
    tu = g.target_link_up_time if g.target_link_up_time is not None else g.link_up_time
    td = g.target_link_down_time if g.target_link_down_time is not None else g.link_down_time
    if tu is not None and td is not None:
        up_t[e:], down_t[e:] = tu, td
    return markov_links(rng, instants, grid.dt, up_t, down_t)


def epoch_index(
    scenario: Scenario, grid: TimeGrid, epochs: Sequence[Epoch] | None = None
) -> np.ndarray:
    """The epoch (:attr:`Scenario.epochs`, or ``epochs``) in force at each step, shape
    (n_steps + 1,) int64.

    An epoch starting at t applies from the first step at or after t; in sampled
    mode from the first controller tick at or after t (the controller sees the
    change there).
    """
    starts = np.array([ep.start for ep in (scenario.epochs if epochs is None else epochs)])
    step = np.ceil(starts / grid.tick - 1e-9).astype(np.int64) * grid.sub
    k = np.arange(grid.n_steps + 1)
    return (np.searchsorted(step, k, side="right") - 1).astype(np.int64)


def respace_columns(
    plan: Plan, times: np.ndarray, epochs: Sequence[Epoch] | None = None
) -> np.ndarray:
    r"""The re-spaced circle (16) on ``times``: columns ``4 i + (0 .. 3)`` are
    :math:`R_i = \xi [\cos a_i, \sin a_i]` and :math:`\dot R_i = \xi \dot a_i
    [-\sin a_i, \cos a_i]` (:func:`encircle.teams.respace_profile`), shape (n_t, 4 N).

    ``epochs``: the membership to re-space for (default the scenario's epochs; a runtime
    agent passes the epochs of the membership it has observed)."""
    sc = plan.scenario
    eps = sc.epochs if epochs is None else epochs
    a, a_dot = respace_profile(times, eps, sc.angles, sc.formation.respace_rate)
    xi = float(plan.formation.radius)
    c, s = np.cos(a), np.sin(a)
    cols = np.stack([xi * c, xi * s, -xi * a_dot * s, xi * a_dot * c], axis=2)
    return cols.reshape(times.size, 4 * plan.n)


# ------------------------------------------------------------ safety filter
#: The safety phases loop over every pair up to this many vehicles, use a cell list beyond.
PAIR_LOOP_LIMIT = 64
#: A deadlock: a vehicle held by the filter, away from its circle (|C1| above the settling
#: threshold) and moving relative to the target slower than STALL_FRACTION k_min |C1|
#: (a tenth of what the nominal law asks), for DEADLOCK_WINDOW seconds.
DEADLOCK_WINDOW = 5.0
STALL_FRACTION = 0.1
#: The deadlock escape (encircle.safety.escape_update) starts after ESCAPE_AFTER seconds
#: of stalled commands: a vehicle held although its nominal input asks for at least
#: k_min times the settling threshold (what the law asks at that error) relative to the
#: target, and moving slower than STALL_FRACTION of that.
ESCAPE_AFTER = 1.0


def safety_constants(plan: Plan, exact: bool) -> SafetyConstants:
    r"""The safety filter's constants of a run, the kernels' and a runtime agent's: the
    scenario's distances (exact mode), or their sampled forms.

    Sampled mode: the speed caps, the gain and the pair and target distances are those
    of :func:`encircle.safety.sampled_form` (:math:`\kappa = 1`, :math:`\gamma = 1 / T_s`;
    the caps :data:`encircle.safety.SAMPLED_STEP` and :data:`encircle.safety.SAMPLED_TURN`
    when a limit is unset), with :math:`\varepsilon_0` the target's largest departure
    from its tangent line over a hold (:meth:`encircle.targets.Target.hold_departure`),
    the numbers :meth:`encircle.scenario.Scenario.safety_feasibility` checks the circle
    with; each obstacle's radius (plus the margin) is tightened by :math:`\varepsilon`
    (:func:`encircle.safety.sampled_distances`).
    """
    sc = plan.scenario
    lim = sc.safety_limits
    v = plan.vehicle
    obs = np.array([[*o.center, o.radius + lim.margin] for o in sc.obstacles], dtype=float)
    obs = obs.reshape(-1, 3)
    d_pair, d_target, gamma = lim.distance, lim.target_distance, lim.gamma
    settle = SETTLE_FRACTION * float(plan.formation.radius)
    vcap = math.inf if v.v_max is None else float(v.v_max)
    wcap = math.inf if v.omega_max is None else float(v.omega_max)
    if not exact and sc.safety.enabled:
        period = sc.sample_period
        form = sampled_form(
            lim.distance,
            lim.target_distance,
            math.hypot(v.alpha, v.beta),
            period,
            v.v_max,
            v.omega_max,
            plan.target.hold_departure(sc.duration, period, sc.dt),
        )
        vcap, wcap, gamma = form.v_cap, form.omega_cap, form.gamma
        d_pair, d_target = form.distance, form.target_distance
        for o in range(len(obs)):
            obs[o, 2] = sampled_distances(float(obs[o, 2]), form.deviation, 1.0)[1]
    return SafetyConstants(
        on=int(sc.safety.enabled),
        bodies=int(sc.safety.body_metrics),
        coll2=(2.0 * lim.robot_radius) ** 2,
        d_pair=float(d_pair),
        d_target=float(d_target),
        gamma=float(gamma),
        sensing2=float(lim.sensing_radius) ** 2,
        grid=int(plan.n > PAIR_LOOP_LIMIT),
        cell=float(lim.sensing_radius),
        obs=np.ascontiguousarray(obs),
        vcap=vcap,
        wcap=wcap,
        stall_speed=STALL_FRACTION * float(np.min(plan.law.gains)) * settle,
        stall_error=settle,
        stall_steps=max(1, round(DEADLOCK_WINDOW / sc.dt)),
        escape=int(sc.safety.escape),
        demand=float(np.min(plan.law.gains)) * settle,
        escape_steps=max(1, round(ESCAPE_AFTER / (sc.dt if exact else sc.sample_period))),
    )


#: Most poses a trial may redraw to start inside the safe set before the region is refused.
MAX_REDRAWS = 100_000


def safe_poses(
    plan: Plan, rng: np.random.Generator, lo: np.ndarray, hi: np.ndarray
) -> tuple[np.ndarray, int]:
    r"""Poses drawn uniformly in the box [lo, hi] with the virtual points in the safe set.

    Vehicle after vehicle, a pose :math:`[x, y, \theta]` is drawn (three numbers, in the
    order ``rng.random((N, 3))`` would draw them) and redrawn while its virtual point
    :math:`p_i = r_i + R(\theta_i) r_d` (6) is closer than ``safety.distance`` to an
    earlier vehicle's or than ``safety.target_distance`` to the target at t = 0. A
    trial whose first draw is safe gets the poses it gets with the filter off.

    Returns
    -------
    poses : numpy.ndarray, shape (N, 3)
        m, m, rad.
    redraws : int
        Poses drawn again.

    Raises
    ------
    ScenarioError
        After :data:`MAX_REDRAWS` redraws (the region is too small for the team).
    """
    sc = plan.scenario
    lim = sc.safety_limits
    alpha, beta = plan.vehicle.alpha, plan.vehicle.beta
    r0 = plan.target.evaluate(np.array([0.0])).r[0]
    n = plan.n
    poses = np.empty((n, 3))
    points = np.empty((n, 2))
    # The earlier points by square cells of side (just over) the distance: a point closer
    # than it to p lies in p's cell or an adjacent one, so only those are compared (the
    # same test on fewer points: the same poses, in time linear in N).
    side = lim.distance * (1.0 + 1e-9)
    cells: dict[tuple[int, int], list[int]] = {}
    redraws = 0
    for i in range(n):
        while True:
            pose = lo + (hi - lo) * rng.random(3)
            c, s = math.cos(pose[2]), math.sin(pose[2])
            p = pose[:2] + np.array([alpha * c - beta * s, alpha * s + beta * c])
            key = (math.floor(p[0] / side), math.floor(p[1] / side))
            block = [
                j
                for ox in (-1, 0, 1)
                for oy in (-1, 0, 1)
                for j in cells.get((key[0] + ox, key[1] + oy), ())
            ]
            near = np.hypot(*(points[block] - p).T) < lim.distance
            if not near.any() and math.hypot(*(p - r0)) >= lim.target_distance:
                break
            redraws += 1
            if redraws > MAX_REDRAWS:
                raise ScenarioError(
                    "vehicles.initial_region",
                    f"got no safe start after {MAX_REDRAWS} redraws of {n} vehicles, expected "
                    f"a region with room for virtual points {lim.distance:g} m apart and "
                    f"{lim.target_distance:g} m from the target",
                )
        poses[i] = pose
        points[i] = p
        cells.setdefault(key, []).append(i)
    return poses, redraws


def initial_state(
    plan: Plan, rngs: list[np.random.Generator], redraws: np.ndarray | None = None
) -> np.ndarray:
    """Initial state of one trial per generator, shape (len(rngs), N, CHANNELS).

    The poses are given (``vehicles.initial_poses``) or drawn uniformly from
    ``vehicles.initial_region`` (inside the safe set with the safety filter on,
    :func:`safe_poses`, the trials' redraws into ``redraws``); the filter channels are
    left at zero (see :func:`draw_trials`).
    """
    sc = plan.scenario
    n = plan.n
    state = np.zeros((len(rngs), n, CHANNELS))
    spec = sc.vehicles
    if spec.initial_poses is not None:
        state[..., POSE] = np.asarray(spec.initial_poses, dtype=float)
    else:
        region = spec.initial_region or Region()
        lo = np.array([region.x[0], region.y[0], region.theta[0]])
        hi = np.array([region.x[1], region.y[1], region.theta[1]])
        for k, rng in enumerate(rngs):
            if sc.safety.enabled:
                state[k, :, POSE], again = safe_poses(plan, rng, lo, hi)
                if redraws is not None:
                    redraws[k] = again
            else:
                state[k, :, POSE] = lo + (hi - lo) * rng.random((n, 3))
    fm = plan.formation
    if fm.adaptive:
        if fm.heading_rule == "reference":
            # Each vehicle starts with its own heading as the reference of its frame.
            psi = state[..., 2]
        else:
            tgt0: TargetState = plan.target.evaluate(np.array([0.0]))
            th0 = float(tgt0.theta[0])
            psi = heading_statistic(
                state[..., 2], th0, plan.law.adjacency, plan.law.leader, fm.heading_rule
            )
        state[..., ANGLE] = adaptive_angle(psi, fm.angles, fm.k_r, np.zeros((len(rngs), n)))
    return state


# --------------------------------------------------------------- stability
class Stability(NamedTuple):
    """The spectral radii :func:`check_sampled_stability` computed."""

    spectral_radius: float  # of the sampled loop's tick-to-tick map at T_s
    filter_spectral_radius: float | None  # rho(I - T_s k_c F) with the filter on, else None


class RunSetup(NamedTuple):
    """What a run computed before its first step: its operators and stability numbers.

    :func:`~encircle.simulate` keeps it on the result (``Result.setup``) so that the
    analysis written with the result (:func:`~encircle.analyze` with ``setup=``)
    reuses them instead of computing them again.
    """

    plan: Plan
    stability: Stability | None  # None: the run did not check (exact mode, allow_unstable)


def check_sampled_stability(plan: Plan) -> Stability:
    """Refuse a sampled setting whose controller or filter is unstable.

    Returns
    -------
    Stability
        The spectral radii, when the setting is stable.

    Raises
    ------
    UnstableSettingError
        With the spectral radius and the largest stable sample period.
    """
    sc = plan.scenario
    period = sc.sample_period
    rho = sampled_spectral_radius(sc.network, plan.law.gains, period)
    if rho >= 1.0:
        best = max_stable_sample_period(sc.network, plan.law.gains)
        limit = f"{best:.4g} s" if best is not None else "unbounded"
        raise UnstableSettingError(
            "sample_period",
            f"got {period} s, which makes the sampled enclosing loop unstable "
            f"(spectral radius {rho:.4f} >= 1); expected a period below the largest stable "
            f"one, {limit}, for these gains and this graph (set allow_unstable = true to "
            "run anyway)",
            rho,
            best,
        )
    frho: float | None = None
    if sc.filter.enabled:
        frho, best = sampled_filter_stability(plan, period)
        if frho >= 1.0:
            raise UnstableSettingError(
                "sample_period",
                f"got {period} s, which makes the sampled consensus filter unstable "
                f"(spectral radius {frho:.4f} >= 1 with filter.gain = {sc.filter.gain}); "
                f"expected a period below {best:.4g} s (set allow_unstable = true to run anyway)",
                frho,
                best,
            )
    return Stability(rho, frho)


#: Largest leader count whose sampled-filter check uses dense eigenvalues.
DENSE_FILTER_LIMIT = 1500


def sampled_filter_stability(plan: Plan, period: float) -> tuple[float, float]:
    """Spectral radius of the Euler filter I - T k_c F and its largest stable period."""
    filt = plan.filt
    if filt.index.size <= DENSE_FILTER_LIMIT:
        return filt.euler_spectral_radius(period), filt.euler_max_period()
    import scipy.sparse.linalg as spla

    op = sp.csr_array(sp.eye_array(filt.index.size) - period * filt.gain * filt.F)
    vals = spla.eigs(op, k=1, which="LM", return_eigenvectors=False, maxiter=20000, tol=1e-8)
    lam_max = spla.eigs(
        sp.csr_array(filt.gain * filt.F), k=1, which="LM", return_eigenvectors=False
    )
    # For an undirected leader graph F is symmetric: T < 2 / lambda_max.
    return float(np.max(np.abs(vals))), float(2.0 / np.max(np.abs(lam_max)))


# ------------------------------------------------------------------ run size
#: Environment variable that overrides :func:`memory_limit`: bytes, with an
#: optional K, M, G or T suffix (powers of 1024), e.g. ``ENCIRCLE_MEMORY_LIMIT=64G``.
MEMORY_LIMIT_ENV = "ENCIRCLE_MEMORY_LIMIT"
#: Share of the machine's physical memory a run may use by default.
MEMORY_SHARE = 0.5
#: Limit used when the machine's memory cannot be read, bytes.
FALLBACK_MEMORY = 4 * 2**30
#: Bytes held per time step whatever is recorded: the grid, the target's
#: evaluation on it (twice as fine in exact mode), its kernel table and masks.
STEP_BYTES = 8 * 48
#: Bytes of a trial's metrics-only outputs per vehicle and per ensemble instant.
METRIC_BYTES = 8 * 3
#: Trials whose inputs and work arrays are allocated together (the runs' chunk).
CHUNK_TRIALS = 1024
#: Kernel time per agent-step (one vehicle, one step, one trial), s: the order
#: measured on one core; the estimate is a guide, not a limit.
SECONDS_PER_AGENT_STEP = 2e-7
#: Instants that carry a metrics-only run's ensemble percentiles.
ENSEMBLE_POINTS = 201
_SUFFIX = {"": 1, "K": 2**10, "M": 2**20, "G": 2**30, "T": 2**40}


def memory_limit() -> int:
    """Bytes a run (or an analysis) may allocate before it is refused.

    :data:`MEMORY_LIMIT_ENV` when set, else :data:`MEMORY_SHARE` of the
    machine's physical memory.

    Raises
    ------
    InputError
        The environment variable is not a size.
    """
    text = os.environ.get(MEMORY_LIMIT_ENV, "").strip().upper().removesuffix("B")
    if text:
        number, unit = (text[:-1], text[-1]) if text[-1] in _SUFFIX else (text, "")
        try:
            value = float(number) * _SUFFIX[unit]
        except ValueError:
            value = math.nan
        if not (math.isfinite(value) and value > 0):
            raise InputError(
                MEMORY_LIMIT_ENV,
                f"got {os.environ[MEMORY_LIMIT_ENV]!r}, expected a size in bytes "
                "(a number, optionally with K, M, G or T)",
            )
        return int(min(value, 2.0**62))
    total = _physical_memory()
    return int(MEMORY_SHARE * total) if total > 0 else FALLBACK_MEMORY


@lru_cache(maxsize=1)
def _physical_memory() -> int:
    """The machine's physical memory, bytes (asked once)."""
    try:
        return int(os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE"))
    except (AttributeError, OSError, ValueError):
        return 2 * FALLBACK_MEMORY


@dataclass(frozen=True)
class RunSize:
    """What a run will allocate and how long its kernels will take, from its sizes.

    Attributes
    ----------
    bytes_steps : float
        Time grid and target evaluation, bytes.
    bytes_samples : float
        Sensor samples and the measurement noise of one chunk of trials, bytes.
    bytes_record : float
        Recorded signals (or the per-trial metrics of a metrics-only run), bytes.
    bytes_work : float
        Kernel work arrays of one chunk of trials, bytes.
    seconds : float
        Kernel time on one core, s (an order of magnitude).
    metrics_only : bool
        The run keeps metrics only (``record = "metrics"``).
    """

    bytes_steps: float
    bytes_samples: float
    bytes_record: float
    bytes_work: float
    seconds: float
    metrics_only: bool = False

    @property
    def bytes(self) -> float:
        """Total, bytes."""
        return self.bytes_steps + self.bytes_samples + self.bytes_record + self.bytes_work

    def advice(self, limit: float) -> str:
        """What to change: the largest part, or that of the grid when it alone exceeds ``limit``."""
        parts = {
            "steps": self.bytes_steps,
            "samples": self.bytes_samples,
            "work": self.bytes_work,
        }
        if sum(parts.values()) <= limit:
            parts["record"] = self.bytes_record
        return {
            "record": "fewer trials"
            if self.metrics_only
            else 'record = "metrics" (--record metrics), a record every K-th step, or fewer trials',
            "steps": "a larger dt or a shorter duration",
            "samples": "a longer sensor.period or fewer trials",
            "work": "fewer vehicles",
        }[max(parts, key=lambda k: parts[k])]

    def to_dict(self) -> dict[str, Any]:
        """Plain numbers (bytes, s) for JSON."""
        return {"bytes": self.bytes, "seconds": self.seconds, "limit_bytes": memory_limit()}


def estimate_run(scenario: Scenario, trials: int = 1, record: str | int = "full") -> RunSize:
    """The memory and time of ``simulate(scenario, trials=trials, record=record)``.

    Computed from the sizes alone (no array is built), in floats so that
    absurd sizes give a number rather than an overflow.
    """
    sc = scenario
    n = float(sc.vehicles.count)
    steps = float(sc.duration) / float(sc.dt) + 1.0
    samples = float(sc.duration) / float(sc.sensor.period) + 1.0
    leaders = float(len(sc.network.leaders))
    chunk = float(min(trials, CHUNK_TRIALS))
    per_sample = 2.0 + (2.0 * 2.0 * leaders * chunk if np.any(sc.covariance != 0) else 0.0)
    if record == "metrics":
        ensemble = float(min(steps, ENSEMBLE_POINTS))
        kept = trials * (METRIC_BYTES * n + METRIC_BYTES * ensemble)
    else:
        every = 1 if record == "full" else int(record)
        # The recorded signals (with the leaders' estimates in the estimated mode), and
        # their copy into the result.
        rows = len(VEHICLE_VARS)
        if sc.filter.target_velocity == "estimated":
            rows += len(ESTIMATE_VARS)
        kept = 2.0 * trials * rows * (steps / every + 1.0) * n * 8.0
    work = chunk * 8.0 * n * (24 + 6 * CHANNELS) + 8.0 * n * min(n, 300.0)
    return RunSize(
        bytes_steps=STEP_BYTES * steps,
        bytes_samples=8.0 * samples * per_sample,
        bytes_record=kept,
        bytes_work=work,
        seconds=SECONDS_PER_AGENT_STEP * trials * n * steps,
        metrics_only=record == "metrics",
    )


def _gib(size: float) -> str:
    return f"{size / 2**30:.3g} GiB"


def check_run_size(scenario: Scenario, trials: int = 1, record: str | int = "full") -> RunSize:
    """Refuse, before any allocation, a run that needs more than :func:`memory_limit`.

    Returns
    -------
    RunSize
        The estimate, when it fits.

    Raises
    ------
    InputError
        One line with the size, the limit and what to change.
    """
    size = estimate_run(scenario, trials, record)
    limit = memory_limit()
    if size.bytes > limit:
        raise InputError(
            "scenario",
            f"a run of {trials:,} trial(s) x {scenario.vehicles.count:,} vehicles x "
            f"{scenario.duration / scenario.dt:.3g} steps (record {record}) needs ~"
            f"{_gib(size.bytes)}, above the limit of {_gib(limit)} (set {MEMORY_LIMIT_ENV} "
            f"to change it); expected {size.advice(limit)}",
        )
    return size
