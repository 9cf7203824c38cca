r"""Target motion models (11) and the virtual target (12).

A target gives, at each time :math:`t`, its position :math:`r_{obj}`, velocity
:math:`\dot r_{obj}`, heading :math:`\theta_{obj}` (the direction of motion)
and turn rate :math:`\dot\theta_{obj}`. Where the target is at rest the heading
is defined by continuity with the path direction, never by ``atan2(0, 0)``.

The virtual target (12) is :math:`r_{vobj} = r_{obj} + \operatorname{Rot}(\theta_{obj}) r_d`
with derivative :math:`\dot r_{vobj} = \dot r_{obj} + \dot\theta_{obj} J
\operatorname{Rot}(\theta_{obj}) r_d`, :math:`J = [[0, -1], [1, 0]]`.

Every model is a frozen dataclass with a vectorised :meth:`Target.evaluate`.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from .errors import ScenarioError

__all__ = [
    "CallableTarget",
    "CircleTarget",
    "LineTarget",
    "RampTarget",
    "Target",
    "TargetState",
    "WaypointsTarget",
    "virtual_target",
]


class TargetState(NamedTuple):
    """Target kinematics sampled at times ``t`` of shape (n,).

    Attributes
    ----------
    r : numpy.ndarray, shape (n, 2)
        Position, m.
    v : numpy.ndarray, shape (n, 2)
        Velocity, m/s.
    theta : numpy.ndarray, shape (n,)
        Heading (direction of motion), rad.
    omega : numpy.ndarray, shape (n,)
        Heading rate, rad/s.
    """

    r: np.ndarray
    v: np.ndarray
    theta: np.ndarray
    omega: np.ndarray


def _unit(angle: float) -> np.ndarray:
    return np.array([np.cos(angle), np.sin(angle)])


def _finite_point(value: Sequence[float], path: str) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
    if arr.shape != (2,) or not np.all(np.isfinite(arr)):
        raise ScenarioError(path, f"got {list(value)!r}, expected two finite numbers [x, y]")
    return arr


#: Most instants :meth:`Target.hold_departure` evaluates the target at.
HOLD_POINTS = 1_000_000


class Target(ABC):
    """Base class of target motion models."""

    @abstractmethod
    def evaluate(self, t: np.ndarray) -> TargetState:
        """Kinematics at the times ``t`` (s), shape (n,)."""

    def max_speed(self, duration: float) -> float:
        """Largest speed :math:`\\nu = \\max \\|\\dot r_{obj}\\|` over ``[0, duration]``, m/s.

        Used as the rate bound of Lemma 1 (38). The default samples densely.
        """
        t = np.linspace(0.0, duration, 2001)
        return float(np.max(np.linalg.norm(self.evaluate(t).v, axis=1)))

    def hold_departure(self, duration: float, period: float, dt: float) -> float:
        r"""Largest departure of the target from its tangent line over a hold, m.

        .. math:: \varepsilon_0 = \max_k \max_{1 \le j \le p}
                  \|r(t_k + j\,dt) - r(t_k) - j\,dt\,\dot r(t_k)\|,
                  \qquad t_k = k T,\ p = T / dt,

        over the ticks of :math:`[0, \text{duration}]`: the target's share of the
        deviation that the sampled barrier form tightens its distance by
        (:func:`encircle.safety.sampled_distances`), zero for a straight line at
        constant speed. At most :data:`HOLD_POINTS` instants are evaluated: beyond
        that the ticks and the steps of a hold are evenly subsampled (both ends kept).

        Parameters
        ----------
        duration, period, dt : float
            The run's duration, its hold (sample) period T and its step, s.
        """
        # The ticks up to one past the end, as the kernels' inputs take them.
        n_ticks = math.ceil((duration + period) / period)
        steps = max(1, round(period / dt))
        if n_ticks * steps > HOLD_POINTS:
            last = period * (n_ticks - 1)
            ticks = np.unique(np.linspace(0.0, last, min(n_ticks, HOLD_POINTS // 64)))
            per_hold = max(1, HOLD_POINTS // ticks.size)
            js = np.unique(np.linspace(1, steps, min(steps, per_hold)).round().astype(int))
        else:
            ticks = np.arange(0.0, duration + period, period)
            js = np.arange(1, steps + 1)
        base = self.evaluate(ticks)
        worst = 0.0
        for j in js:
            later = self.evaluate(ticks + j * dt).r
            dev = later - base.r - (j * dt) * base.v
            worst = max(worst, float(np.hypot(dev[:, 0], dev[:, 1]).max()))
        return worst


def _along_line(
    start: tuple[float, float], heading: float, distance: np.ndarray, speed: np.ndarray
) -> TargetState:
    """Motion along the ray from ``start`` at ``heading``: distances and speeds, shape (n,)."""
    d = _unit(heading)
    r = np.asarray(start, dtype=float) + distance[:, None] * d
    v = speed[:, None] * d
    return TargetState(r, v, np.full(distance.shape, float(heading)), np.zeros(distance.shape))


@dataclass(frozen=True)
class LineTarget(Target):
    """Straight line at constant speed: :math:`r = r_0 + s t [\\cos h, \\sin h]`."""

    start: tuple[float, float] = (0.0, 0.0)
    heading: float = 0.0
    speed: float = 0.06

    def evaluate(self, t: np.ndarray) -> TargetState:
        t = np.asarray(t, dtype=float)
        return _along_line(self.start, self.heading, self.speed * t, np.full(t.shape, self.speed))

    def max_speed(self, duration: float) -> float:
        return abs(float(self.speed))


@dataclass(frozen=True)
class RampTarget(Target):
    """Straight line from rest with speed :math:`a t` (the paper's Case 2, a = 0.0012 m/s^2).

    With ``speed_cap`` :math:`c` the speed is :math:`a t` until it reaches
    :math:`c` at :math:`t_c = c / |a|` and :math:`c` from then on (ramp, then
    hold); the position and the velocity are continuous at :math:`t_c`, only
    the acceleration jumps. The heading is the line's direction at every
    time, including t = 0, so the virtual target (12) is continuous too.
    ``None`` (the default) is a ramp without end.
    """

    start: tuple[float, float] = (0.0, 0.0)
    heading: float = 0.0
    acceleration: float = 0.0012
    speed_cap: float | None = None

    def __post_init__(self) -> None:
        cap = self.speed_cap
        if cap is not None and not (np.isfinite(cap) and cap >= 0):
            raise ScenarioError(
                "target.max_speed", f"got {cap!r}, expected a speed >= 0 m/s or no cap"
            )

    def evaluate(self, t: np.ndarray) -> TargetState:
        t = np.asarray(t, dtype=float)
        a = self.acceleration
        if self.speed_cap is None:
            return _along_line(self.start, self.heading, 0.5 * a * t**2, a * t)
        cap = float(self.speed_cap)
        # Up to t_c the ramp; after it the distance grows at the cap (|a| = 0: never reached).
        t_c = cap / abs(a) if a != 0 else np.inf
        t_ramp = np.minimum(t, t_c)
        sign = np.sign(a)
        distance = sign * (0.5 * abs(a) * t_ramp**2 + cap * (t - t_ramp))
        speed = sign * np.minimum(abs(a) * t, cap)
        return _along_line(self.start, self.heading, distance, speed)

    def max_speed(self, duration: float) -> float:
        ramp = abs(float(self.acceleration)) * duration
        return ramp if self.speed_cap is None else min(ramp, float(self.speed_cap))


@dataclass(frozen=True)
class CircleTarget(Target):
    """Counter-clockwise circle: :math:`r = c + \\rho[\\cos\\varphi, \\sin\\varphi]`,
    :math:`\\varphi = \\varphi_0 + (s/\\rho) t`, heading :math:`\\varphi + \\pi/2`.
    """

    center: tuple[float, float] = (0.0, 0.0)
    radius: float = 5.0
    speed: float = 0.06
    phase: float = 0.0

    def __post_init__(self) -> None:
        if not (np.isfinite(self.radius) and self.radius > 0):
            raise ScenarioError("target.radius", f"got {self.radius!r}, expected a positive number")

    def evaluate(self, t: np.ndarray) -> TargetState:
        t = np.asarray(t, dtype=float)
        rate = self.speed / self.radius
        phi = self.phase + rate * t
        c = np.asarray(self.center, dtype=float)
        r = c + self.radius * np.stack([np.cos(phi), np.sin(phi)], axis=-1)
        v = self.speed * np.stack([-np.sin(phi), np.cos(phi)], axis=-1)
        return TargetState(r, v, phi + 0.5 * np.pi, np.full(t.shape, rate))

    def max_speed(self, duration: float) -> float:
        return abs(float(self.speed))


@dataclass(frozen=True)
class WaypointsTarget(Target):
    """Piecewise-linear path through ``points`` at constant ``speed``.

    After the last point the target stops there, keeping the last segment's
    heading (continuity at zero speed). With ``loop`` it returns to the first
    point and goes round again. The heading jumps at corners, so the virtual
    target (12) jumps there too when :math:`r_d \\neq 0`.
    """

    points: tuple[tuple[float, float], ...] = ((0.0, 0.0), (5.0, 0.0))
    speed: float = 0.06
    loop: bool = False
    _cum: np.ndarray = field(init=False, repr=False, compare=False)
    _pts: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        pts = np.asarray(self.points, dtype=float)
        if pts.ndim != 2 or pts.shape[1] != 2 or pts.shape[0] < 2 or not np.all(np.isfinite(pts)):
            raise ScenarioError(
                "target.points",
                f"got {self.points!r}, expected at least two finite points [[x, y], ...]",
            )
        if self.loop:
            pts = np.vstack([pts, pts[:1]])
        seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
        if np.any(seg == 0):
            k = int(np.flatnonzero(seg == 0)[0])
            raise ScenarioError(
                f"target.points[{k + 1}]",
                f"got {pts[k + 1].tolist()!r}, expected a point different from the previous one",
            )
        object.__setattr__(self, "_pts", pts)
        object.__setattr__(self, "_cum", np.concatenate([[0.0], np.cumsum(seg)]))

    def evaluate(self, t: np.ndarray) -> TargetState:
        t = np.asarray(t, dtype=float)
        total = self._cum[-1]
        s = self.speed * t
        moving = np.ones(t.shape, dtype=bool)
        if self.loop:
            s = np.mod(s, total)
        else:
            moving = s < total
            s = np.clip(s, 0.0, total)
        k = np.clip(np.searchsorted(self._cum, s, side="right") - 1, 0, len(self._cum) - 2)
        d = self._pts[k + 1] - self._pts[k]
        length = (self._cum[k + 1] - self._cum[k])[:, None]
        unit = d / length
        r = self._pts[k] + (s - self._cum[k])[:, None] * unit
        v = np.where(moving[:, None], self.speed * unit, 0.0)
        theta = np.arctan2(unit[:, 1], unit[:, 0])
        return TargetState(r, v, theta, np.zeros(t.shape))

    def max_speed(self, duration: float) -> float:
        return abs(float(self.speed))


@dataclass(frozen=True)
class CallableTarget(Target):
    """A user-supplied motion ``fn(t) -> (r, v)`` or ``(r, v, theta, omega)``.

    ``fn`` is called with one float time at a time. When it gives no heading,
    the heading is the direction of ``v``; where the speed is below
    ``rest_speed`` the last heading is kept (the first moving heading is used
    before the target ever moves) and the turn rate comes from a finite
    difference of the unwrapped heading.
    """

    fn: Callable[[float], tuple[Sequence[float], ...]]
    rest_speed: float = 1e-9
    initial_heading: float = 0.0

    def evaluate(self, t: np.ndarray) -> TargetState:
        t = np.asarray(t, dtype=float)
        rows = [self.fn(float(ti)) for ti in t]
        r = np.array([np.asarray(row[0], dtype=float) for row in rows]).reshape(-1, 2)
        v = np.array([np.asarray(row[1], dtype=float) for row in rows]).reshape(-1, 2)
        if len(rows[0]) >= 4:
            theta = np.array([float(row[2]) for row in rows])  # type: ignore[arg-type]
            omega = np.array([float(row[3]) for row in rows])  # type: ignore[arg-type]
            return TargetState(r, v, theta, omega)
        speed = np.linalg.norm(v, axis=1)
        raw = np.arctan2(v[:, 1], v[:, 0])
        moving = speed > self.rest_speed
        theta = np.empty(t.shape)
        if moving.any():
            last = raw[int(np.argmax(moving))]
        else:
            last = self.initial_heading
        for k in range(t.size):
            if moving[k]:
                last = raw[k]
            theta[k] = last
        theta = np.unwrap(theta)
        omega = np.gradient(theta, t) if t.size > 1 else np.zeros(t.shape)
        return TargetState(r, v, theta, omega)


def virtual_target(state: TargetState, alpha: float, beta: float) -> tuple[np.ndarray, np.ndarray]:
    """Virtual target (12) and its velocity.

    Returns
    -------
    r_vobj, v_vobj : numpy.ndarray, shape (n, 2)
        :math:`r_{obj} + \\operatorname{Rot}(\\theta) r_d` and its time derivative.
    """
    c = np.cos(state.theta)
    s = np.sin(state.theta)
    off = np.stack([alpha * c - beta * s, alpha * s + beta * c], axis=-1)
    rot = np.stack([-off[..., 1], off[..., 0]], axis=-1)
    return state.r + off, state.v + state.omega[..., None] * rot
