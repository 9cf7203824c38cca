r"""Unicycle vehicles and their virtual vehicles, eqs. (4)-(10).

The unicycle (4) is :math:`\dot x = v\cos\theta,\ \dot y = v\sin\theta,\
\dot\theta = \omega`. Its virtual vehicle (6) sits at the body-frame offset
:math:`r_d = [\alpha, \beta]`:

.. math:: r_{vv} = r + \operatorname{Rot}(\theta)\, r_d,

and moves as :math:`\dot r_{vv} = B(\theta) [v, \omega]^T` with :math:`B` of (8),
:math:`\det B = \alpha`. The input (10) :math:`[v, \omega]^T = B^{-1} u` has the
closed form

.. math:: \omega = (-\sin\theta\, u_x + \cos\theta\, u_y)/\alpha, \qquad
          v = \cos\theta\, u_x + \sin\theta\, u_y + \beta\,\omega,

after which the virtual point is a single integrator :math:`\dot r_{vv} = u`.

All functions are pure and broadcast over leading axes: a pose array has
shape ``(..., 3)`` holding ``[x, y, theta]`` (m, m, rad). A heading's cosine and sine
come from :func:`encircle.trig.sincos`, the compiled kernels' arithmetic, so that
these functions give the kernels' numbers to the bit (a run on robots, through the
runtime, gives a simulation's).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .errors import ScenarioError
from .trig import sincos

__all__ = [
    "VehicleParams",
    "arc_step",
    "input_matrix",
    "inverse_input",
    "saturate",
    "unicycle_rhs",
    "virtual_point",
]


@dataclass(frozen=True)
class VehicleParams:
    """Frozen physical parameters shared by the team.

    Parameters
    ----------
    alpha, beta : float
        Virtual-vehicle offset :math:`r_d = [\\alpha, \\beta]` in the body frame, m.
        ``alpha`` must be nonzero, otherwise :math:`B` (8) is singular.
    v_max : float or None
        Largest linear speed, m/s (``None``: unbounded).
    omega_max : float or None
        Largest angular speed, rad/s (``None``: unbounded).
    """

    alpha: float
    beta: float = 0.0
    v_max: float | None = None
    omega_max: float | None = None

    def __post_init__(self) -> None:
        if not np.isfinite(self.alpha) or self.alpha == 0.0:
            raise ScenarioError(
                "vehicles.offset[0]",
                f"got alpha = {self.alpha!r}, expected a finite nonzero number "
                "(B in eq. (8) has determinant alpha)",
            )
        if not np.isfinite(self.beta):
            raise ScenarioError(
                "vehicles.offset[1]", f"got {self.beta!r}, expected a finite number"
            )
        for name in ("v_max", "omega_max"):
            value = getattr(self, name)
            if value is not None and not (np.isfinite(value) and value > 0):
                raise ScenarioError(
                    f"vehicles.{name}", f"got {value!r}, expected a positive number"
                )


def virtual_point(pose: np.ndarray, alpha: float, beta: float) -> np.ndarray:
    """Virtual-vehicle position (6), :math:`r + \\operatorname{Rot}(\\theta) r_d`.

    Parameters
    ----------
    pose : numpy.ndarray, shape (..., 3)
        ``[x, y, theta]``.
    alpha, beta : float
        Offset, m.

    Returns
    -------
    numpy.ndarray, shape (..., 2)
    """
    s, c = sincos(pose[..., 2])
    out = np.empty((*pose.shape[:-1], 2), dtype=pose.dtype)
    out[..., 0] = pose[..., 0] + alpha * c - beta * s
    out[..., 1] = pose[..., 1] + alpha * s + beta * c
    return out


def input_matrix(theta: np.ndarray, alpha: float, beta: float) -> np.ndarray:
    """The matrix :math:`B(\\theta)` of (8), shape ``theta.shape + (2, 2)``."""
    theta = np.asarray(theta, dtype=float)
    s, c = sincos(theta)
    out = np.empty((*theta.shape, 2, 2))
    out[..., 0, 0] = c
    out[..., 0, 1] = -alpha * s - beta * c
    out[..., 1, 0] = s
    out[..., 1, 1] = alpha * c - beta * s
    return out


def inverse_input(
    u: np.ndarray, theta: np.ndarray, alpha: float, beta: float
) -> tuple[np.ndarray, np.ndarray]:
    """Unicycle input (10), :math:`[v, \\omega] = B(\\theta)^{-1} u`, in closed form.

    Parameters
    ----------
    u : numpy.ndarray, shape (..., 2)
        Desired virtual-vehicle velocity, m/s.
    theta : numpy.ndarray, shape (...)
        Headings, rad.

    Returns
    -------
    v : numpy.ndarray, shape (...)
        Linear speed, m/s.
    omega : numpy.ndarray, shape (...)
        Angular speed, rad/s.
    """
    s, c = sincos(theta)
    # Times 1 / alpha, as the compiled kernels take it (the same rounding: a run on robots
    # gives a simulation's numbers to the bit).
    omega = (c * u[..., 1] - s * u[..., 0]) * (1.0 / alpha)
    v = c * u[..., 0] + s * u[..., 1] + beta * omega
    return v, omega


def saturate(
    v: np.ndarray, omega: np.ndarray, v_max: float | None, omega_max: float | None
) -> tuple[np.ndarray, np.ndarray]:
    """Scale ``(v, omega)`` by one common factor so both respect their limits.

    The factor :math:`c = \\min(1, v_{max}/|v|, \\omega_{max}/|\\omega|)` keeps the
    curvature :math:`\\omega / v` of the commanded arc, so a saturated vehicle
    drives the path it was asked to, only slower. With a saturated command the
    virtual point no longer moves exactly with ``u``.
    """
    if v_max is None and omega_max is None:
        return v, omega
    scale = np.ones_like(v)
    with np.errstate(divide="ignore", invalid="ignore"):
        if v_max is not None:
            scale = np.minimum(scale, np.where(np.abs(v) > v_max, v_max / np.abs(v), 1.0))
        if omega_max is not None:
            scale = np.minimum(
                scale, np.where(np.abs(omega) > omega_max, omega_max / np.abs(omega), 1.0)
            )
    return v * scale, omega * scale


def unicycle_rhs(theta: np.ndarray, v: np.ndarray, omega: np.ndarray) -> np.ndarray:
    """Right-hand side of the unicycle (4), shape ``theta.shape + (3,)``."""
    s, c = sincos(theta)
    out = np.empty((*np.shape(theta), 3))
    out[..., 0] = v * c
    out[..., 1] = v * s
    out[..., 2] = omega
    return out


def arc_step(pose: np.ndarray, v: np.ndarray, omega: np.ndarray, h: float) -> np.ndarray:
    """Exact solution of (4) over time ``h`` with ``v`` and ``omega`` held.

    The vehicle drives a circular arc (a straight segment when omega = 0):

    .. math:: \\Delta r = v h\\, \\frac{\\sin\\eta}{\\eta}
              [\\cos(\\theta + \\eta), \\sin(\\theta + \\eta)], \\quad \\eta = \\omega h / 2,

    written with sin(eta)/eta (1 at eta = 0) so that small ``omega`` loses no
    precision, and the mid-arc direction by the angle-sum formulas from
    cos/sin theta: the same arithmetic as the compiled sampled step.
    """
    theta = pose[..., 2]
    half = np.asarray(0.5 * omega * h, dtype=float)
    sh, ch = sincos(half)
    sinc = np.divide(sh, half, out=np.ones_like(half), where=half != 0.0)
    dist = v * h * sinc
    s, c = sincos(theta)
    out = np.empty_like(pose)
    out[..., 0] = pose[..., 0] + dist * (c * ch - s * sh)
    out[..., 1] = pose[..., 1] + dist * (s * ch + c * sh)
    out[..., 2] = theta + omega * h
    return out
