"""The NumPy reference simulator: the baseline of ``make bench`` and of the kernel tests.

A straightforward per-step NumPy implementation of the same closed loop as
:func:`encircle.simulate` (RK4 in exact mode, ticks and exact arcs in sampled
mode), vectorised over trials and vehicles with scipy.sparse operators. It is
the simulator encircle had before its step was compiled, kept here, outside
the package, so that the compiled kernels can be checked against it and
timed against it. Use :func:`simulate_reference` like ``encircle.simulate``
with ``record="full"``.

It shares with the package what defines a run, not the arithmetic it checks: the
layouts (:mod:`encircle.layout`), the run setup (:mod:`encircle.plan`: operators,
time grid, draws), the divergence threshold, and the package's NumPy building
blocks of the laws (:mod:`encircle.control`, :mod:`encircle.formation`, ...), never
:mod:`encircle.kernels`' compiled step.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from encircle.control import (
    enclosing_rhs,
    exact_input,
    sampled_input,
)
from encircle.errors import NumericalError, ScenarioError
from encircle.filters import filter_rhs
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
    TARGET_VARS,
    VEHICLE_VARS,
)

# The plan, time grid, draws and stability check are the package's own: the
# baseline differs from encircle.simulate only in how the step is computed.
from encircle.plan import Plan, check_sampled_stability, draw_trials, make_plan, time_grid
from encircle.results import Result
from encircle.scenario import Scenario, load_scenario
from encircle.targets import TargetState, virtual_target
from encircle.tracking import kinematics, track, tracking_gains
from encircle.vehicles import (
    arc_step,
    inverse_input,
    saturate,
    unicycle_rhs,
    virtual_point,
)

__all__ = ["command", "derivative", "simulate_reference", "tick_update"]

# The state's layout (encircle.layout): the pose, its channels, the filter's channels.
X, Y, THETA = (STATE_CHANNELS.index(c) for c in ("x", "y", "theta"))
FILT_X, FILT_Y = (STATE_CHANNELS.index(c) for c in ("filter_x", "filter_y"))


@dataclass(frozen=True)
class Command:
    """What the controller computes from a state at one instant."""

    u: np.ndarray  # (T, N, 2) virtual-vehicle input
    v: np.ndarray  # (T, N)
    omega: np.ndarray  # (T, N)
    r: np.ndarray  # (T, N, 2) or (N, 2): enclosing positions R_i
    d_filter: np.ndarray | None  # (T, m, 2) filter derivative (35)
    d_angle: np.ndarray | None  # (T, N) raw low-pass drive wrap(Theta - Theta_bar)/tau
    d_speed: np.ndarray | None  # (T, N) (s - s_bar)/tau


#: The leaders' estimates at one instant (estimated mode): velocity (T, m, 2), heading
#: (T, m) and turn rate (T, m) of encircle.tracking.
Estimate = tuple[np.ndarray, np.ndarray, np.ndarray]


def command(
    plan: Plan,
    state: np.ndarray,
    tgt: tuple[np.ndarray, np.ndarray, float, float],
    meas: np.ndarray,
    u_prev: np.ndarray | None,
    estimate: Estimate | None = None,
) -> Command:
    """Evaluate the controller, filter and formation drives at one instant.

    Parameters
    ----------
    plan : Plan
    state : numpy.ndarray, shape (T, N, 7)
    tgt : (r, v, theta, omega)
        True target kinematics (2,), (2,), rad, rad/s.
    meas : numpy.ndarray, shape (T, m, 2)
        Leaders' held measurements.
    u_prev : numpy.ndarray, shape (T, N, 2), or None
        Previous tick's inputs (sampled mode); ``None`` solves exactly.
    estimate : Estimate, optional
        The leaders' own estimates of the target's velocity, heading and turn rate
        (``target_velocity = "estimated"``), used in (12) in place of the truth.
    """
    sc = plan.scenario
    alpha, beta = plan.vehicle.alpha, plan.vehicle.beta
    t_count, n = state.shape[0], plan.n
    lead = plan.leaders
    tr, tv, tth, tom = tgt
    theta = state[..., THETA]

    # Each leader's estimate of the target position and velocity (followers: zero rows).
    est = np.zeros((t_count, n, 2))
    est_v = np.zeros((t_count, n, 2))
    d_filter = None
    if plan.filter_on:
        xc = state[:, lead, FILT]
        d_filter = filter_rhs(plan.filt, xc, meas)
        est[:, lead] = xc
        est_v[:, lead] = d_filter if sc.filter.target_velocity == "filter" else tv
    elif plan.noisy:
        est[:, lead] = meas
        est_v[:, lead] = tv
    else:
        # An ideal sensor (Section IV): leaders see the true target continuously.
        est[:, lead] = tr
        est_v[:, lead] = tv
    if estimate is None:
        c, s = math.cos(tth), math.sin(tth)
        off = np.array([alpha * c - beta * s, alpha * s + beta * c])
        r_vobj = est + off
        v_vobj = est_v + tom * np.array([-off[1], off[0]])
    else:
        ev, eth, eom = estimate
        est_v[:, lead] = ev
        c, s = np.cos(eth), np.sin(eth)
        offs = np.zeros((t_count, n, 2))
        offs[:, lead] = np.stack([alpha * c - beta * s, alpha * s + beta * c], axis=-1)
        rates = np.zeros((t_count, n, 1))
        rates[:, lead, 0] = eom
        r_vobj = est + offs
        v_vobj = est_v + rates * np.stack([-offs[..., 1], offs[..., 0]], axis=-1)
    b = plan.law.leader

    fm = plan.formation
    d_angle = d_speed = None
    if fm.adaptive:
        src = theta
        if fm.heading_rule == "reference":
            src = state[..., ANGLE] - fm.angles * np.exp(-fm.k_r * state[..., SPEED])
        psi = heading_statistic(src, tth, plan.law.adjacency, b, fm.heading_rule)
        raw = adaptive_angle(psi, fm.angles, fm.k_r, state[..., SPEED])
        d_angle = wrap_angle(raw - state[..., ANGLE]) / fm.tau
        r_pos, r_dot = positions_from_angle(
            fm.radius, state[..., ANGLE], d_angle if fm.rate == "filtered" else None
        )
    else:
        r_pos, r_dot = plan.r_fixed, None

    rhat = virtual_point(state[..., POSE], alpha, beta) - r_pos
    q = enclosing_rhs(plan.law, rhat, r_vobj, v_vobj, r_dot)
    u = exact_input(plan.law, q) if u_prev is None else sampled_input(plan.law, q, u_prev)
    v, omega = inverse_input(u, theta, alpha, beta)
    v, omega = saturate(v, omega, plan.vehicle.v_max, plan.vehicle.omega_max)

    if fm.adaptive:
        speeds = speed_statistic(
            state[..., SPEED] if fm.speed_rule == "reference" else np.linalg.norm(u, axis=-1),
            np.linalg.norm(v_vobj, axis=-1),
            plan.law.adjacency,
            b,
            plan.law.degree,
            fm.speed_rule,
        )
        d_speed = (speeds - state[..., SPEED]) / fm.tau
    return Command(u, v, omega, r_pos, d_filter, d_angle, d_speed)


def derivative(plan: Plan, state: np.ndarray, cmd: Command) -> np.ndarray:
    """Time derivative of the full state (T, N, 7) under a command (exact mode)."""
    d = np.zeros_like(state)
    d[..., POSE] = unicycle_rhs(state[..., THETA], cmd.v, cmd.omega)
    if cmd.d_filter is not None:
        d[:, plan.leaders, FILT] = cmd.d_filter
    if cmd.d_angle is not None and cmd.d_speed is not None:
        d[..., ANGLE] = cmd.d_angle
        d[..., SPEED] = cmd.d_speed
    return d


def tick_update(plan: Plan, state: np.ndarray, cmd: Command, period: float) -> np.ndarray:
    """Discrete update of the filter (Euler) and formation (exact ZOH) states at a tick."""
    new = state.copy()
    if cmd.d_filter is not None:
        new[:, plan.leaders, FILT] += period * cmd.d_filter
    if cmd.d_angle is not None and cmd.d_speed is not None:
        tau = plan.formation.tau
        gain = -math.expm1(-period / tau) * tau
        new[..., ANGLE] += gain * cmd.d_angle
        new[..., SPEED] += gain * cmd.d_speed
    return new


# ------------------------------------------------------------------- the runs
class _Recorder:
    """Fills the recorded arrays, one time index at a time."""

    def __init__(self, plan: Plan, trials: int, n_t: int) -> None:
        n = plan.n
        self.plan = plan
        self.data: dict[str, np.ndarray] = {
            name: np.full((trials, n_t, n), np.nan) for name in VEHICLE_VARS
        }
        for name in TARGET_VARS:
            self.data[name] = np.full(n_t, np.nan)
        self.estimated = plan.scenario.filter.target_velocity == "estimated"
        if self.estimated:
            for name in ESTIMATE_VARS:
                self.data[name] = np.full((trials, n_t, n), np.nan)
            for name in ESTIMATE_TARGET_VARS:
                self.data[name] = np.full(n_t, np.nan)
        self.filled = 0

    def put(
        self,
        k: int,
        state: np.ndarray,
        cmd: Command,
        tgt: tuple[np.ndarray, np.ndarray, float, float],
        meas: np.ndarray,
        estimate: Estimate | None = None,
    ) -> None:
        d = self.data
        plan = self.plan
        lead = plan.leaders
        d["x"][:, k] = state[..., X]
        d["y"][:, k] = state[..., Y]
        d["theta"][:, k] = state[..., THETA]
        d["v"][:, k] = cmd.v
        d["omega"][:, k] = cmd.omega
        d["u_x"][:, k] = cmd.u[..., 0]
        d["u_y"][:, k] = cmd.u[..., 1]
        vv = virtual_point(state[..., POSE], plan.vehicle.alpha, plan.vehicle.beta)
        d["x_vv"][:, k] = vv[..., 0]
        d["y_vv"][:, k] = vv[..., 1]
        d["R_x"][:, k] = cmd.r[..., 0]
        d["R_y"][:, k] = cmd.r[..., 1]
        d["meas_x"][:, k, lead] = meas[..., 0]
        d["meas_y"][:, k, lead] = meas[..., 1]
        if plan.filter_on:
            d["filter_x"][:, k, lead] = state[:, lead, FILT_X]
            d["filter_y"][:, k, lead] = state[:, lead, FILT_Y]
        r, v, th, om = tgt
        st = TargetState(r[None], v[None], np.array([th]), np.array([om]))
        rv, _ = virtual_target(st, plan.vehicle.alpha, plan.vehicle.beta)
        d["target_x"][k], d["target_y"][k] = r
        d["target_theta"][k] = th
        d["x_vobj"][k], d["y_vobj"][k] = rv[0]
        if estimate is not None:
            ev, eth, eom = estimate
            d["est_vx"][:, k, lead] = ev[..., 0]
            d["est_vy"][:, k, lead] = ev[..., 1]
            d["est_theta"][:, k, lead] = eth
            d["est_omega"][:, k, lead] = eom
            d["target_vx"][k], d["target_vy"][k] = v
        self.filled = k + 1

    def truncated(self) -> dict[str, np.ndarray]:
        k = self.filled
        return {name: (arr[:, :k] if arr.ndim == 3 else arr[:k]) for name, arr in self.data.items()}


def _check_finite(
    state: np.ndarray, t: float, first_trial: int, make_partial: Callable[[str], Result]
) -> None:
    pos = state[..., POSE]
    planar = state[..., [X, Y]]
    bad = ~np.isfinite(pos).all(axis=-1) | (np.abs(planar) > DIVERGENCE_LIMIT).any(axis=-1)
    if bad.any():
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
    meas_all = draws.measurements  # (T, S, m, 2)

    def meas_at(t: float) -> np.ndarray:
        return meas_all[:, math.floor(t / period + 1e-9)]

    estimates = None
    if sc.filter.target_velocity == "estimated":
        # Each leader's Kalman filter on its own measurements: (T, m, S, ...).
        jerk = sc.filter.jerk_density
        states = track(np.moveaxis(meas_all, 2, 1), period, jerk, sc.covariance)
        vvar = tracking_gains(period, jerk, sc.covariance, grid.n_samples).velocity_variance
        estimates = kinematics(states, vvar)

    def estimate_at(t: float) -> Estimate | None:
        if estimates is None:
            return None
        si = math.floor(t / period + 1e-9)
        ev, eth, eom = estimates
        return ev[:, :, si], eth[:, :, si], eom[:, :, si]

    time = grid.time
    rec = _Recorder(plan, trials, n_steps + 1)

    def partial(msg: str) -> Result:
        k = rec.filled
        return Result(sc, root, first_trial, time[:k], rec.truncated(), complete=False, message=msg)

    loop = _Loop(plan, time, meas_at, estimate_at, rec, first_trial, partial)
    (_run_exact if sc.mode == "exact" else _run_sampled)(loop, state)
    return Result(sc, root, first_trial, time, rec.data)


@dataclass(frozen=True)
class _Loop:
    """What both drivers read besides the state (T, N, CHANNELS).

    Attributes
    ----------
    plan : Plan
    time : numpy.ndarray, shape (n_t,)
        The run's steps, s.
    meas_at : callable
        The held measurements at time t, shape (T, m, 2), m.
    estimate_at : callable
        The leaders' held estimates at time t (estimated mode), or None.
    rec : _Recorder
    first_trial : int
    partial : callable
        The result up to the last recorded step, with a message.
    """

    plan: Plan
    time: np.ndarray
    meas_at: Callable[[float], np.ndarray]
    estimate_at: Callable[[float], Estimate | None]
    rec: _Recorder
    first_trial: int
    partial: Callable[[str], Result]


def _target_tuple(ts: TargetState, k: int) -> tuple[np.ndarray, np.ndarray, float, float]:
    return ts.r[k], ts.v[k], float(ts.theta[k]), float(ts.omega[k])


def _run_exact(loop: _Loop, state: np.ndarray) -> None:
    """Classical RK4 with fixed step; the target is sampled on the half-step grid."""
    plan, time, meas_at, rec = loop.plan, loop.time, loop.meas_at, loop.rec
    dt = float(time[1] - time[0])
    n_steps = time.size - 1
    half = plan.target.evaluate(0.5 * dt * np.arange(2 * n_steps + 1))
    for k in range(n_steps + 1):
        meas = meas_at(time[k])
        est = loop.estimate_at(time[k])
        tgt = _target_tuple(half, 2 * k)
        c1 = command(plan, state, tgt, meas, None, est)
        rec.put(k, state, c1, tgt, meas, est)
        if k == n_steps:
            break
        mid = _target_tuple(half, 2 * k + 1)
        end = _target_tuple(half, 2 * k + 2)
        k1 = derivative(plan, state, c1)
        c2 = command(plan, s2 := state + 0.5 * dt * k1, mid, meas, None, est)
        k2 = derivative(plan, s2, c2)
        c3 = command(plan, s3 := state + 0.5 * dt * k2, mid, meas, None, est)
        k3 = derivative(plan, s3, c3)
        k4 = derivative(plan, s4 := state + dt * k3, command(plan, s4, end, meas, None, est))
        state = state + (dt / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        _check_finite(state, float(time[k + 1]), loop.first_trial, loop.partial)


def _run_sampled(loop: _Loop, state: np.ndarray) -> None:
    """Digital controller: commands at ticks, exact arcs between records."""
    plan, time, meas_at, rec = loop.plan, loop.time, loop.meas_at, loop.rec
    sc = plan.scenario
    dt = float(time[1] - time[0])
    sub = round(sc.sample_period / dt)
    period = sub * dt
    n_steps = time.size - 1
    ts = plan.target.evaluate(time)
    u_prev = np.zeros((state.shape[0], plan.n, 2))
    cmd: Command | None = None
    meas = meas_at(0.0)
    for k in range(n_steps + 1):
        tgt = _target_tuple(ts, k)
        if k % sub == 0:
            if cmd is not None:
                state = tick_update(plan, state, cmd, period)
            meas = meas_at(time[k])
            cmd = command(plan, state, tgt, meas, u_prev, loop.estimate_at(time[k]))
            u_prev = cmd.u
        assert cmd is not None
        # The estimates are recorded at every step (the leaders' filters run at the sensor
        # instants, not at the ticks).
        rec.put(k, state, cmd, tgt, meas, loop.estimate_at(time[k]))
        if k == n_steps:
            break
        nxt = state.copy()
        nxt[..., POSE] = arc_step(state[..., POSE], cmd.v, cmd.omega, dt)
        state = nxt
        _check_finite(state, float(time[k + 1]), loop.first_trial, loop.partial)
