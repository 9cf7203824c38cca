"""The NumPy reference simulator: the baseline of ``make bench`` and of the kernel tests.

A plain NumPy implementation of the same closed loop as :func:`encircle.simulate`
(RK4 in exact mode, ticks and exact arcs in sampled mode), one step at a time and
vectorised over trials and vehicles: every quantity of a step is one (T, N, ...)
array expression, with no Python loop over vehicles or trials. It is the
independent reference that the compiled kernels are checked against, and the
best plain NumPy version of the loop they are timed against:

- the graph operators are dense arrays up to :data:`DENSE_LIMIT` vehicles (a
  matmul broadcast over the trials, and a precomputed inverse of the grounded
  Laplacian M for the exact solve), scipy.sparse and SuperLU beyond;
- the consensus filter (35) acts on the leaders' rows of (T, N, 2) arrays (its
  matrices embedded in N x N ones), so a step has no fancy indexing;
- the heading's cosine and sine are computed once per evaluation and shared by
  the virtual points (6), the inputs (10) and the unicycle (4);
- the target's records are computed once for the whole run.

Its arithmetic follows the equations term by term in the order the package writes
them, so that it agrees with the kernels to round-off. Use :func:`simulate_reference`
like ``encircle.simulate`` with ``record="full"``.

It shares with the package what defines a run, not the arithmetic it checks: the
layouts (:mod:`encircle.layout`), the run setup (:mod:`encircle.plan`: operators,
time grid, draws), the divergence threshold, and the package's NumPy building
blocks of the formation, the saturation, the arc and the virtual target
(:mod:`encircle.formation`, :mod:`encircle.vehicles`, :mod:`encircle.targets`),
never :mod:`encircle.kernels`' compiled step.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np
import scipy.sparse as sp

from encircle.control import apply_vehicles, exact_input
from encircle.errors import NumericalError, ScenarioError
from encircle.formation import (
    adaptive_angle,
    heading_statistic,
    positions_from_angle,
    speed_statistic,
    wrap_angle,
)
from encircle.kernels.structures import DIVERGENCE_LIMIT
from encircle.layout import (
    ANGLE,
    ESTIMATE_TARGET_VARS,
    ESTIMATE_VARS,
    FILT,
    POSE,
    SPEED,
    STATE_CHANNELS,
    VEHICLE_VARS,
)

# The plan, time grid, draws and stability check are the package's own: the
# baseline differs from encircle.simulate only in how the step is computed.
from encircle.plan import Plan, check_sampled_stability, draw_trials, make_plan, time_grid
from encircle.results import Result
from encircle.scenario import Scenario, load_scenario
from encircle.targets import TargetState, virtual_target
from encircle.tracking import kinematics, track, tracking_gains
from encircle.vehicles import arc_step, saturate, virtual_point

__all__ = [
    "Operators",
    "command",
    "derivative",
    "on_leader_rows",
    "operators",
    "simulate_reference",
    "tick_update",
]

# The state's layout (encircle.layout): the pose, its channels, the filter's channels.
X, Y, THETA = (STATE_CHANNELS.index(c) for c in ("x", "y", "theta"))
FILT_X, FILT_Y = (STATE_CHANNELS.index(c) for c in ("filter_x", "filter_y"))

#: Teams up to this many vehicles (and leader sets up to this many leaders) get
#: dense operators: a dense product of a few dozen numbers costs a microsecond
#: where a scipy.sparse product costs twenty, and the step of a small team is
#: nothing but such products. Larger teams keep the sparse ones (memory linear in N).
DENSE_LIMIT = 1000


class Operators(NamedTuple):
    """The run's constant operators, dense for small teams, sparse for large ones.

    The filter's matrices act on the leaders' rows of an (N, N) operator (zero rows and
    columns for the followers), so that the filter states, the measurements and the
    leaders' estimates are plain (T, N, 2) arrays whose followers' rows stay zero
    (they are multiplied by :math:`b_i = 0` in (17)).

    Attributes
    ----------
    plan : Plan
    adjacency : numpy.ndarray or scipy.sparse.csr_array, shape (N, N)
        :math:`\\mathcal{A}_f`.
    filter_f, filter_g : numpy.ndarray or scipy.sparse.csr_array, shape (N, N)
        :math:`k_c F` and :math:`k_c G` of (35) on the leaders' rows and columns, 1/s.
    solve : callable
        :math:`q \\mapsto M^{-1} q` for q of shape (T, N, 2).
    gain, leader, degree, vehicle_degree : numpy.ndarray, shape (N, 1)
        :math:`k_i` (1/s), :math:`b_i`, :math:`\\deg_i` and :math:`\\deg_i - b_i`, as
        columns that broadcast over a (T, N, 2) array.
    leaders : numpy.ndarray of int, shape (m,)
        0-based indices of the leaders.
    """

    plan: Plan
    adjacency: Any
    filter_f: Any
    filter_g: Any
    solve: Callable[[np.ndarray], np.ndarray]
    gain: np.ndarray
    leader: np.ndarray
    degree: np.ndarray
    vehicle_degree: np.ndarray
    leaders: np.ndarray


def _dense_or_sparse(matrix: Any) -> Any:
    return matrix.toarray() if matrix.shape[0] <= DENSE_LIMIT else sp.csr_array(matrix)


def _apply(op: Any, x: np.ndarray) -> np.ndarray:
    """``op`` along the vehicle axis of x, shape (T, N, C)."""
    if isinstance(op, np.ndarray):
        return op @ x  # (N, N) @ (T, N, C): a matmul broadcast over the trials
    return apply_vehicles(op, x)


def on_leader_rows(plan: Plan, values: np.ndarray) -> np.ndarray:
    """Leader values (..., m, C) on the leaders' rows of a zero (..., N, C) array."""
    out = np.zeros((*values.shape[:-2], plan.n, values.shape[-1]))
    out[..., plan.leaders, :] = values
    return out


def operators(plan: Plan) -> Operators:
    """The operators of :func:`command` for ``plan``, built once per run."""
    law = plan.law
    n = plan.n
    if n <= DENSE_LIMIT:
        m_inv = np.linalg.inv(law.graph.grounded_laplacian.toarray())

        def solve(q: np.ndarray) -> np.ndarray:
            return m_inv @ q

    else:

        def solve(q: np.ndarray) -> np.ndarray:
            return exact_input(law, q)

    def col(a: np.ndarray) -> np.ndarray:
        return np.asarray(a, dtype=float).reshape(n, 1)

    # S (N, m) puts leader j on row leaders[j]: S (k_c F) S^T is F on the leaders' block.
    lead = plan.leaders
    pick = sp.csr_array((np.ones(lead.size), (lead, np.arange(lead.size))), shape=(n, lead.size))
    gain = plan.filt.gain
    return Operators(
        plan=plan,
        adjacency=_dense_or_sparse(law.adjacency),
        filter_f=_dense_or_sparse(pick @ (gain * plan.filt.F) @ pick.T),
        filter_g=_dense_or_sparse(pick @ (gain * plan.filt.G) @ pick.T),
        solve=solve,
        gain=col(law.gains),
        leader=col(law.leader),
        degree=col(law.degree),
        vehicle_degree=col(law.vehicle_degree),
        leaders=lead,
    )


#: The leaders' estimates at one instant (estimated mode): velocity (T, m, 2), heading
#: (T, m) and turn rate (T, m) of encircle.tracking.
Estimate = tuple[np.ndarray, np.ndarray, np.ndarray]


class Command(NamedTuple):
    """What the controller computes from a state at one instant."""

    u: np.ndarray  # (T, N, 2) virtual-vehicle input
    v: np.ndarray  # (T, N)
    omega: np.ndarray  # (T, N)
    cos: np.ndarray  # (T, N) cos(theta)
    sin: np.ndarray  # (T, N) sin(theta)
    vv: np.ndarray  # (T, N, 2) virtual-vehicle positions (6)
    r: np.ndarray  # (T, N, 2) or (N, 2): enclosing positions R_i
    d_filter: np.ndarray | None  # (T, N, 2) filter derivative (35), zero on followers
    d_angle: np.ndarray | None  # (T, N) raw low-pass drive wrap(Theta - Theta_bar)/tau
    d_speed: np.ndarray | None  # (T, N) (s - s_bar)/tau


def command(
    ops: Operators,
    state: np.ndarray,
    tgt: tuple[np.ndarray, np.ndarray, float, float],
    meas: np.ndarray,
    u_prev: np.ndarray | None,
    estimate: Estimate | None = None,
) -> Command:
    """Evaluate the controller, filter and formation drives at one instant.

    Parameters
    ----------
    ops : Operators
    state : numpy.ndarray, shape (T, N, 7)
    tgt : (r, v, theta, omega)
        True target kinematics (2,), (2,), rad, rad/s.
    meas : numpy.ndarray, shape (T, N, 2)
        Leaders' held measurements on the leaders' rows, zero on the followers'
        (:func:`on_leader_rows`), m.
    u_prev : numpy.ndarray, shape (T, N, 2), or None
        Previous tick's inputs (sampled mode); ``None`` solves exactly.
    estimate : Estimate, optional
        The leaders' own estimates of the target's velocity, heading and turn rate
        (``target_velocity = "estimated"``), used in (12) in place of the truth.
    """
    plan = ops.plan
    sc = plan.scenario
    alpha, beta = plan.vehicle.alpha, plan.vehicle.beta
    tr, tv, tth, tom = tgt
    theta = state[..., THETA]
    cos, sin = np.cos(theta), np.sin(theta)

    # Each leader's estimate of the target position and velocity (on followers'
    # rows anything finite: b_i = 0 there).
    d_filter = None
    est_v: np.ndarray = tv
    if plan.filter_on:
        est = state[..., FILT]
        d_filter = _apply(ops.filter_g, meas) - _apply(ops.filter_f, est)  # (35)
        if sc.filter.target_velocity == "filter":
            est_v = d_filter
    elif plan.noisy:
        est = meas
    else:
        # An ideal sensor (Section IV): leaders see the true target continuously.
        est = tr
    # The virtual target (12) as each leader estimates it, and its velocity.
    if estimate is None:
        c, s = math.cos(tth), math.sin(tth)
        off = np.array([alpha * c - beta * s, alpha * s + beta * c])
        r_vobj = est + off
        v_vobj = est_v + tom * np.array([-off[1], off[0]])
    else:
        ev, eth, eom = estimate
        est_v = on_leader_rows(plan, ev)
        c_l, s_l = np.cos(eth), np.sin(eth)
        offs = on_leader_rows(
            plan, np.stack([alpha * c_l - beta * s_l, alpha * s_l + beta * c_l], axis=-1)
        )
        rates = on_leader_rows(plan, eom[..., None])
        r_vobj = est + offs
        v_vobj = est_v + rates * np.stack([-offs[..., 1], offs[..., 0]], axis=-1)

    fm = plan.formation
    d_angle = d_speed = None
    if fm.adaptive:
        src = theta
        if fm.heading_rule == "reference":
            src = state[..., ANGLE] - fm.angles * np.exp(-fm.k_r * state[..., SPEED])
        psi = heading_statistic(src, tth, ops.adjacency, plan.law.leader, fm.heading_rule)
        raw = adaptive_angle(psi, fm.angles, fm.k_r, state[..., SPEED])
        d_angle = wrap_angle(raw - state[..., ANGLE]) / fm.tau
        r_pos, r_dot = positions_from_angle(
            fm.radius, state[..., ANGLE], d_angle if fm.rate == "filtered" else None
        )
    else:
        r_pos, r_dot = plan.r_fixed, None

    # Virtual vehicles (6) and the right-hand side q of M U = q (17).
    vv = np.empty((*theta.shape, 2))
    vv[..., 0] = state[..., X] + alpha * cos - beta * sin
    vv[..., 1] = state[..., Y] + alpha * sin + beta * cos
    rhat = vv - r_pos
    k = ops.gain
    q = ops.leader * (v_vobj - k * (rhat - r_vobj)) - k * (
        ops.vehicle_degree * rhat - _apply(ops.adjacency, rhat)
    )
    if r_dot is not None:
        q = q + ops.degree * r_dot - _apply(ops.adjacency, r_dot)
    if u_prev is None:
        u = ops.solve(q)
    else:
        u = (q + _apply(ops.adjacency, u_prev)) / ops.degree
    # Unicycle inputs (10), [v, omega] = B(theta)^-1 u, then the common saturation.
    omega = (cos * u[..., 1] - sin * u[..., 0]) / alpha
    v = cos * u[..., 0] + sin * u[..., 1] + beta * omega
    v, omega = saturate(v, omega, plan.vehicle.v_max, plan.vehicle.omega_max)

    if fm.adaptive:
        target_speed = np.linalg.norm(np.broadcast_to(v_vobj, u.shape), axis=-1)
        speeds = speed_statistic(
            state[..., SPEED] if fm.speed_rule == "reference" else np.linalg.norm(u, axis=-1),
            target_speed,
            ops.adjacency,
            plan.law.leader,
            plan.law.degree,
            fm.speed_rule,
        )
        d_speed = (speeds - state[..., SPEED]) / fm.tau
    return Command(u, v, omega, cos, sin, vv, r_pos, d_filter, d_angle, d_speed)


def derivative(ops: Operators, state: np.ndarray, cmd: Command) -> np.ndarray:
    """Time derivative of the full state (T, N, 7) under a command (exact mode).

    The unicycle (4), the filter (35) (zero on the followers' rows) and the
    formation's low-pass states; zero elsewhere.
    """
    d = np.zeros(state.shape)
    d[..., X] = cmd.v * cmd.cos
    d[..., Y] = cmd.v * cmd.sin
    d[..., THETA] = cmd.omega
    if cmd.d_filter is not None:
        d[..., FILT] = cmd.d_filter
    if cmd.d_angle is not None and cmd.d_speed is not None:
        d[..., ANGLE] = cmd.d_angle
        d[..., SPEED] = cmd.d_speed
    return d


def tick_update(plan: Plan, state: np.ndarray, cmd: Command, period: float) -> np.ndarray:
    """Discrete update of the filter (Euler) and formation (exact ZOH) states at a tick."""
    new = state.copy()
    if cmd.d_filter is not None:
        new[..., FILT] += period * cmd.d_filter
    if cmd.d_angle is not None and cmd.d_speed is not None:
        tau = plan.formation.tau
        gain = -math.expm1(-period / tau) * tau
        new[..., ANGLE] += gain * cmd.d_angle
        new[..., SPEED] += gain * cmd.d_speed
    return new


# ------------------------------------------------------------------- the runs
class _Recorder:
    """Fills the recorded arrays, one time index at a time; the target's at the end."""

    def __init__(self, plan: Plan, trials: int, target: TargetState) -> None:
        n, n_t = plan.n, target.theta.size
        self.plan = plan
        self.data: dict[str, np.ndarray] = {
            name: np.full((trials, n_t, n), np.nan) for name in VEHICLE_VARS
        }
        # The target's records depend on time only: all at once, from its states at the records.
        rv, _ = virtual_target(target, plan.vehicle.alpha, plan.vehicle.beta)
        self.data.update(
            target_x=target.r[:, 0],
            target_y=target.r[:, 1],
            target_theta=target.theta,
            x_vobj=rv[:, 0],
            y_vobj=rv[:, 1],
        )
        if plan.scenario.filter.target_velocity == "estimated":
            for name in ESTIMATE_VARS:
                self.data[name] = np.full((trials, n_t, n), np.nan)
            self.data.update(zip(ESTIMATE_TARGET_VARS, target.v.T, strict=True))
        self.filled = 0

    def put(
        self,
        k: int,
        state: np.ndarray,
        cmd: Command,
        vv: np.ndarray,
        meas: np.ndarray,
        estimate: Estimate | None = None,
    ) -> None:
        """Record index k: the state, the command in force, the virtual points (6)."""
        d = self.data
        lead = self.plan.leaders
        d["x"][:, k] = state[..., X]
        d["y"][:, k] = state[..., Y]
        d["theta"][:, k] = state[..., THETA]
        d["v"][:, k] = cmd.v
        d["omega"][:, k] = cmd.omega
        d["u_x"][:, k] = cmd.u[..., 0]
        d["u_y"][:, k] = cmd.u[..., 1]
        d["x_vv"][:, k] = vv[..., 0]
        d["y_vv"][:, k] = vv[..., 1]
        d["R_x"][:, k] = cmd.r[..., 0]
        d["R_y"][:, k] = cmd.r[..., 1]
        d["meas_x"][:, k, lead] = meas[:, lead, 0]
        d["meas_y"][:, k, lead] = meas[:, lead, 1]
        if self.plan.filter_on:
            d["filter_x"][:, k, lead] = state[:, lead, FILT_X]
            d["filter_y"][:, k, lead] = state[:, lead, FILT_Y]
        if estimate is not None:
            ev, eth, eom = estimate
            d["est_vx"][:, k, lead] = ev[..., 0]
            d["est_vy"][:, k, lead] = ev[..., 1]
            d["est_theta"][:, k, lead] = eth
            d["est_omega"][:, k, lead] = eom
        self.filled = k + 1

    def truncated(self) -> dict[str, np.ndarray]:
        k = self.filled
        return {name: (arr[:, :k] if arr.ndim == 3 else arr[:k]) for name, arr in self.data.items()}


def _check_finite(
    state: np.ndarray, t: float, first_trial: int, make_partial: Callable[[str], Result]
) -> None:
    planar = state[..., X : Y + 1]
    # One reduction in the common case: NaN fails both comparisons.
    if np.abs(planar).max() <= DIVERGENCE_LIMIT and np.isfinite(state[..., THETA]).all():
        return
    pos = state[..., POSE]
    bad = ~np.isfinite(pos).all(axis=-1) | (np.abs(planar) > DIVERGENCE_LIMIT).any(axis=-1)
    trial, vehicle = (int(i) for i in np.argwhere(bad)[0])
    value = pos[trial, vehicle]
    what = "became non-finite" if not np.isfinite(value).all() else "diverged"
    msg = (
        f"numerical failure at t = {t:.4g} s: vehicle {vehicle + 1} (trial "
        f"{first_trial + trial}) {what}, pose {np.array2string(value, precision=4)}; "
        "the result up to the last good step is kept"
    )
    raise NumericalError(
        msg, time=t, vehicle=vehicle + 1, trial=first_trial + trial, result=make_partial(msg)
    )


def simulate_reference(scenario: Scenario | dict[str, Any], *, trials: int = 1) -> Result:
    """:func:`encircle.simulate` (full record, trial schedule), step by step in NumPy.

    The result and the errors are those of ``encircle.simulate(scenario,
    trials=trials)`` (the scenario's seed and target, trials 0 to T - 1); only the
    arithmetic of a step differs.
    """
    sc = load_scenario(scenario)
    if not isinstance(trials, int) or trials < 1:
        raise ScenarioError("trials", f"got {trials!r}, expected a whole number >= 1")
    root, first_trial = sc.seed, 0
    plan = make_plan(sc)
    if sc.mode == "sampled" and not sc.allow_unstable:
        check_sampled_stability(plan)

    grid = time_grid(sc)
    n_steps, period = grid.n_steps, grid.sensor_period
    draws = draw_trials(plan, grid, root, first_trial, trials)
    state = draws.state
    meas_all = on_leader_rows(plan, draws.measurements)  # (T, S, N, 2)

    def meas_at(t: float) -> np.ndarray:
        return meas_all[:, math.floor(t / period + 1e-9)]

    estimates = None
    if sc.filter.target_velocity == "estimated":
        # Each leader's Kalman filter on its own measurements: (T, m, S, ...).
        jerk = sc.filter.jerk_density
        states = track(np.moveaxis(draws.measurements, 2, 1), period, jerk, sc.covariance)
        vvar = tracking_gains(period, jerk, sc.covariance, grid.n_samples).velocity_variance
        estimates = kinematics(states, vvar)

    def estimate_at(t: float) -> Estimate | None:
        if estimates is None:
            return None
        si = math.floor(t / period + 1e-9)
        ev, eth, eom = estimates
        return ev[:, :, si], eth[:, :, si], eom[:, :, si]

    time = grid.time
    dt = float(time[1] - time[0])
    # Exact mode samples the target on the half-step grid (RK4's midpoints), sampled
    # mode on the records.
    if sc.mode == "exact":
        target = plan.target.evaluate(0.5 * dt * np.arange(2 * n_steps + 1))
        at_records = TargetState(target.r[::2], target.v[::2], target.theta[::2], target.omega[::2])
    else:
        target = at_records = plan.target.evaluate(time)
    rec = _Recorder(plan, trials, at_records)

    def partial(msg: str) -> Result:
        k = rec.filled
        return Result(sc, root, first_trial, time[:k], rec.truncated(), complete=False, message=msg)

    loop = _Loop(operators(plan), time, target, meas_at, estimate_at, rec, first_trial, partial)
    (_run_exact if sc.mode == "exact" else _run_sampled)(loop, state)
    return Result(sc, root, first_trial, time, rec.data)


@dataclass(frozen=True)
class _Loop:
    """What both drivers read besides the state (T, N, CHANNELS).

    Attributes
    ----------
    ops : Operators
    time : numpy.ndarray, shape (n_t,)
        The run's steps, s.
    target : TargetState
        The true target on the half-step grid (exact mode, 2 n_t - 1 instants) or
        on the steps (sampled mode).
    meas_at : callable
        The held measurements at time t on the leaders' rows, shape (T, N, 2), m.
    estimate_at : callable
        The leaders' held estimates at time t (estimated mode), or None.
    rec : _Recorder
    first_trial : int
    partial : callable
        The result up to the last recorded step, with a message.
    """

    ops: Operators
    time: np.ndarray
    target: TargetState
    meas_at: Callable[[float], np.ndarray]
    estimate_at: Callable[[float], Estimate | None]
    rec: _Recorder
    first_trial: int
    partial: Callable[[str], Result]


def _target_tuple(ts: TargetState, k: int) -> tuple[np.ndarray, np.ndarray, float, float]:
    return ts.r[k], ts.v[k], float(ts.theta[k]), float(ts.omega[k])


def _run_exact(loop: _Loop, state: np.ndarray) -> None:
    """Classical RK4 with fixed step; the target is sampled on the half-step grid."""
    ops, time, meas_at, rec, half = loop.ops, loop.time, loop.meas_at, loop.rec, loop.target
    dt = float(time[1] - time[0])
    n_steps = time.size - 1
    for k in range(n_steps + 1):
        meas = meas_at(time[k])
        est = loop.estimate_at(time[k])
        c1 = command(ops, state, _target_tuple(half, 2 * k), meas, None, est)
        rec.put(k, state, c1, c1.vv, meas, est)
        if k == n_steps:
            break
        mid = _target_tuple(half, 2 * k + 1)
        end = _target_tuple(half, 2 * k + 2)
        k1 = derivative(ops, state, c1)
        k2 = derivative(ops, s2 := state + 0.5 * dt * k1, command(ops, s2, mid, meas, None, est))
        k3 = derivative(ops, s3 := state + 0.5 * dt * k2, command(ops, s3, mid, meas, None, est))
        k4 = derivative(ops, s4 := state + dt * k3, command(ops, s4, end, meas, None, est))
        state = state + (dt / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        _check_finite(state, float(time[k + 1]), loop.first_trial, loop.partial)


def _run_sampled(loop: _Loop, state: np.ndarray) -> None:
    """Digital controller: commands at ticks, exact arcs between records."""
    ops, time, meas_at, rec, ts = loop.ops, loop.time, loop.meas_at, loop.rec, loop.target
    plan = ops.plan
    dt = float(time[1] - time[0])
    sub = round(plan.scenario.sample_period / dt)
    period = sub * dt
    n_steps = time.size - 1
    alpha, beta = plan.vehicle.alpha, plan.vehicle.beta
    u_prev = np.zeros((state.shape[0], plan.n, 2))
    cmd: Command | None = None
    meas = meas_at(0.0)
    for k in range(n_steps + 1):
        if k % sub == 0:
            if cmd is not None:
                state = tick_update(plan, state, cmd, period)
            meas = meas_at(time[k])
            cmd = command(ops, state, _target_tuple(ts, k), meas, u_prev, loop.estimate_at(time[k]))
            u_prev = cmd.u
        assert cmd is not None
        # Between ticks the pose moves on under the held command.
        vv = cmd.vv if k % sub == 0 else virtual_point(state[..., POSE], alpha, beta)
        # The estimates are recorded at every step (the leaders' filters run at the sensor
        # instants, not at the ticks).
        rec.put(k, state, cmd, vv, meas, loop.estimate_at(time[k]))
        if k == n_steps:
            break
        nxt = state.copy()
        nxt[..., POSE] = arc_step(state[..., POSE], cmd.v, cmd.omega, dt)
        state = nxt
        _check_finite(state, float(time[k + 1]), loop.first_trial, loop.partial)
