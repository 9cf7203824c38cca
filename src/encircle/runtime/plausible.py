r"""Plausibility of what an agent is told: bounds no honest run exceeds.

A vehicle's key can be stolen, and a signed message is then well-formed, fresh
and authentic, yet absurd. Before an agent uses a neighbour's ``state`` (or its
own observation from the world), the message must be one an honest run can
produce (:class:`Plausibility`):

* **in the arena**: every position (:math:`r_{vv}`, :math:`x^c`, the
  measurement, the pose) within :math:`A(t) = A_0 + \bar v t` of the origin, where
  :math:`A_0` bounds where the run starts (the initial region's corners or the
  initial poses, the joining poses, the target's path, the circle and the
  offset, plus the noise bound) and :math:`\bar v` is the virtual point's speed
  bound below;
* **on the circle**: :math:`|R_j| \le \rho` (every enclosing position of (16) is on
  the circle of the formation's radius);
* **a bounded input**: :math:`|u_j| \le U(t) = 2(k_{\max}(2A + 2\rho) + \bar v_t) + \bar v`,
  a bound of the law (14)-(15) (each :math:`u_i` is a weighted mean of terms
  :math:`k_i(\cdot)` of distances within the arena, the virtual target's speed
  :math:`\bar v_t` and the neighbours' inputs), doubled;
* **kinematically consistent** with the sender's last plausible message, ``d``
  ticks earlier: :math:`|\Delta r_{vv}| \le \bar v\, d\, T_s` with
  :math:`\bar v = v_{\max} + \omega_{\max}|r_d|` (the world integrates commands
  clipped to these limits, the vehicle's own or the runtime's hard limits);
  :math:`|\Delta x^c| \le d\, T_s\, k_c (1 + 2m)\, 2A` (the filter's own rate
  (34), :math:`m` leaders);
* **a measurement near the target**: within the noise bound
  :math:`N = 8\sqrt{\lambda_{\max}(W)}` of the box of the target's path up to now
  (a Gaussian draw exceeds 8 standard deviations with probability below 1e-13).

The bounds are loose on purpose (no honest message may ever fail: tested over
seeded runs with noise and changing teams); they stop what moves a team far
(a position at 1e5 m, an input at 1e300, a jump of the filter state), not a
liar who stays within what a vehicle could do.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..plan import Plan, time_grid
from ..scenario import Region

__all__ = ["ISOLATE_AFTER", "NOISE_SIGMAS", "Bounds", "Plausibility"]

#: Implausible messages after which a neighbour is isolated for the rest of the run.
ISOLATE_AFTER = 3

#: The noise bound in standard deviations of the measurement noise.
NOISE_SIGMAS = 8.0

#: Rounding allowance of every comparison, m (and relative 1e-9).
_EPS = 1e-9


@dataclass(frozen=True)
class Bounds:
    """The constants of the checks (see the module docstring).

    Attributes
    ----------
    start : float
        :math:`A_0`, m.
    speed : float
        :math:`\\bar v`, the virtual point's speed bound, m/s.
    v, omega : float
        The vehicle's speed and turn-rate bounds, m/s and rad/s.
    radius : float
        :math:`\\rho`, m.
    gain : float
        :math:`k_{\\max}`, 1/s.
    target_speed : float
        :math:`\\bar v_t`, m/s.
    filter_rate : float
        :math:`k_c (1 + 2m)`, 1/s.
    noise : float
        :math:`N`, m.
    period : float
        :math:`T_s`, s.
    box : numpy.ndarray, shape (n_ticks, 2, 2)
        Per tick, the lower and upper corners of the box of the target's path up to it, m.
    """

    start: float
    speed: float
    v: float
    omega: float
    radius: float
    gain: float
    target_speed: float
    filter_rate: float
    noise: float
    period: float
    box: np.ndarray

    @classmethod
    def from_plan(cls, plan: Plan, max_speed: float, max_turn_rate: float) -> Bounds:
        """The bounds of a run: its scenario, and the runtime's hard limits on commands."""
        sc = plan.scenario
        grid = time_grid(sc)
        vp = plan.vehicle
        v = min(max_speed, math.inf if vp.v_max is None else vp.v_max)
        omega = min(max_turn_rate, math.inf if vp.omega_max is None else vp.omega_max)
        off = math.hypot(vp.alpha, vp.beta)
        ts = plan.target.evaluate(grid.time)
        cov = np.atleast_2d(np.asarray(sc.covariance, dtype=float))
        noise = NOISE_SIGMAS * math.sqrt(max(float(np.linalg.eigvalsh(cov).max()), 0.0))
        spec = sc.vehicles
        if spec.initial_poses is not None:
            starts = [math.hypot(p[0], p[1]) for p in spec.initial_poses]
        else:
            region = spec.initial_region or Region()
            starts = [math.hypot(x, y) for x in region.x for y in region.y]
        starts += [math.hypot(*ev.pose[:2]) for ev in sc.events if ev.pose is not None]
        radius = float(np.hypot(*plan.r_fixed.T).max())
        target = float(np.hypot(*ts.r.T).max())
        start = max(*starts, target + radius) + off + noise + 1.0
        rows = grid.sub * np.arange(grid.n_steps // grid.sub + 1)
        lo = np.minimum.accumulate(ts.r[rows], axis=0)
        hi = np.maximum.accumulate(ts.r[rows], axis=0)
        target_speed = float(np.hypot(*ts.v.T).max() + np.abs(ts.omega).max() * off)
        m = plan.leaders.size
        return cls(
            start=start,
            speed=v + omega * off,
            v=v,
            omega=omega,
            radius=radius,
            gain=float(np.max(plan.law.gains)),
            target_speed=target_speed,
            filter_rate=float(plan.filt.gain) * (1 + 2 * m),
            noise=noise,
            period=float(sc.sample_period),
            box=np.stack([lo, hi], axis=1),
        )

    def arena(self, tick: int) -> float:
        """:math:`A(t_k)`, m."""
        return self.start + self.speed * max(tick, 0) * self.period

    def near_target(self, tick: int, point: np.ndarray) -> bool:
        """Whether ``point`` is within the noise bound of the target's path up to ``tick``."""
        lo, hi = self.box[min(max(tick, 0), self.box.shape[0] - 1)]
        gap = np.maximum(np.maximum(lo - point, point - hi), 0.0)
        return bool(np.hypot(*gap) <= self.noise * (1 + _EPS) + _EPS)


def _within(value: float, bound: float) -> bool:
    return value <= bound * (1 + _EPS) + _EPS


class Plausibility:
    """The checks of one agent, with each sender's last plausible message.

    :meth:`state` and :meth:`obs` return ``None`` for a plausible message (and
    remember it), else why it is not, in a few words.
    """

    def __init__(self, bounds: Bounds) -> None:
        self.bounds = bounds
        self._last: dict[int, tuple[int, np.ndarray, np.ndarray | None]] = {}
        self._pose: tuple[int, np.ndarray] | None = None

    def state(self, src: int, tick: int, body: dict[str, Any]) -> str | None:
        """Check neighbour ``src``'s state of ``tick`` (its body, as decoded)."""
        b = self.bounds
        arena = b.arena(tick)
        r_vv = np.asarray(body["r_vv"], dtype=float)
        xc = None if body.get("xc") is None else np.asarray(body["xc"], dtype=float)
        for name in ("r_vv", "xc", "meas"):
            if body.get(name) is not None and not _within(float(np.hypot(*body[name])), arena):
                return f"{name} {_fmt(body[name])} outside the arena ({arena:.4g} m)"
        if not _within(float(np.hypot(*body["R"])), b.radius):
            return f"R {_fmt(body['R'])} off the circle (radius {b.radius:.4g} m)"
        u_bound = 2 * (b.gain * (2 * arena + 2 * b.radius) + b.target_speed) + b.speed
        if not _within(float(np.hypot(*body["u"])), u_bound):
            return f"u {_fmt(body['u'])} beyond {u_bound:.4g} m/s"
        if body.get("meas") is not None and not b.near_target(tick, np.asarray(body["meas"])):
            return f"meas {_fmt(body['meas'])} not near the target"
        last = self._last.get(src)
        if last is not None and tick > last[0]:
            span = (tick - last[0]) * b.period
            moved = float(np.hypot(*(r_vv - last[1])))
            if not _within(moved, b.speed * span):
                return f"r_vv moved {moved:.4g} m in {span:.4g} s (at most {b.speed:.4g} m/s)"
            if xc is not None and last[2] is not None:
                jump = float(np.hypot(*(xc - last[2])))
                limit = span * b.filter_rate * 2 * arena
                if not _within(jump, limit):
                    return f"xc jumped {jump:.4g} m in {span:.4g} s (at most {limit:.4g} m)"
        if last is None or tick >= last[0]:
            self._last[src] = (tick, r_vv, xc)
        return None

    def obs(self, tick: int, body: dict[str, Any]) -> str | None:
        """Check the world's observation of ``tick`` (its body, as decoded)."""
        b = self.bounds
        arena = b.arena(tick)
        pose = np.asarray(body["pose"], dtype=float)
        if not _within(float(np.hypot(*pose[:2])), arena):
            return f"pose {_fmt(body['pose'])} outside the arena ({arena:.4g} m)"
        if body.get("meas") is not None and not b.near_target(tick, np.asarray(body["meas"])):
            return f"meas {_fmt(body['meas'])} not near the target"
        if self._pose is not None and tick > self._pose[0]:
            span = (tick - self._pose[0]) * b.period
            moved = float(np.hypot(*(pose[:2] - self._pose[1][:2])))
            # Headings may be wrapped (a robot's odometry) or not (the world's).
            turned = abs(math.remainder(float(pose[2] - self._pose[1][2]), 2 * math.pi))
            if not _within(moved, b.v * span) or not _within(turned, b.omega * span):
                return f"pose moved {moved:.4g} m and turned {turned:.4g} rad in {span:.4g} s"
        if self._pose is None or tick > self._pose[0]:
            self._pose = (tick, pose)
        return None


def _fmt(vec: Any) -> str:
    return "[" + ", ".join(f"{float(x):.4g}" for x in vec) + "]"
