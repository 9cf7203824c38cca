r"""Enclosing positions: the fixed circle (16) and the speed-adaptive (25)-(26).

Fixed circle (16): :math:`R_i = \xi[\cos a_i, \sin a_i]` with assigned angles
:math:`a_i` (default :math:`2\pi(i-1)/N`) and :math:`\dot R_i = 0`.

Speed-adaptive (25)-(26). The rotation :math:`\chi` of (26) turns the unit
vector of (25), so :math:`R_i = \xi[\cos\Theta_i, \sin\Theta_i]` with

.. math:: \Theta_i = \psi_i + a_i\, e^{-k_r s_i},

where :math:`\psi_i` is a heading statistic and :math:`s_i` a speed statistic
of vehicle i's in-neighbours (the target counting as node N+1). Readings
adopted (docs/paper-notes.md, "The speed-adaptive positions (25)-(26)"), literal
forms available as options:

* ``heading_rule = "mean"``: :math:`\psi_i` is the circular mean of the
  neighbours' headings (``"sum"``: their sum, the literal (26));
* ``speed_rule = "mean"``: :math:`s_i` is the mean of the neighbours' speeds
  :math:`\|\dot r_{vv,j}\|` (``"sum"``: their sum, the literal (25));
* ``"reference"`` (both rules): neighbour j contributes the heading of its own
  enclosing frame, :math:`\bar\Theta_j - a_j e^{-k_r\bar s_j}`, and its speed
  state :math:`\bar s_j` instead of its body heading and instantaneous speed;
  the target contributes :math:`\theta_{obj}` and :math:`\|\dot r_{vobj}\|`.
  This is a consensus on the target's heading and speed through the graph.

Measured (``docs/paper-notes.md``): with the body headings (``"mean"`` or
``"sum"``) the loop heading -> R -> velocity -> heading has a self-sustained
rotation: the whole team spins round the target at about
:math:`\xi\,(\pi/2)/\tau` (6 m/s for the paper's Case 2, a hundred times the
target's speed), from any start. With instantaneous speeds, transients feed
back into R. The ``"reference"`` rules remove both loops and agree with the
literal reading at steady state, where every vehicle moves with the target;
the ``paper-sim-case2`` preset uses them.

The paper gives no :math:`\dot R_i`; it would need the neighbours'
accelerations. Both statistics therefore pass through first-order low-pass
states with time constant :math:`\tau`, filtering the *angle* so that
:math:`\|R_i\| = \xi` holds exactly (Proposition 2):

.. math:: \dot{\bar s}_i = (s_i - \bar s_i)/\tau, \qquad
          \dot{\bar\Theta}_i = \operatorname{wrap}(\Theta_i(\bar s_i) - \bar\Theta_i)/\tau,

and :math:`R_i = \xi[\cos\bar\Theta_i, \sin\bar\Theta_i]`, :math:`\dot R_i =
\xi\dot{\bar\Theta}_i[-\sin\bar\Theta_i, \cos\bar\Theta_i]`, the exact
derivative of the filtered position (``rate = "zero"`` uses :math:`\dot R = 0`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

__all__ = [
    "FormationParams",
    "adaptive_angle",
    "circle_positions",
    "default_angles",
    "heading_statistic",
    "positions_from_angle",
    "speed_statistic",
    "wrap_angle",
]


def wrap_angle(a: np.ndarray) -> np.ndarray:
    """Wrap angles to :math:`[-\\pi, \\pi)`."""
    return (np.asarray(a) + np.pi) % (2.0 * np.pi) - np.pi


def default_angles(n: int) -> np.ndarray:
    """The assigned angles :math:`2\\pi(i-1)/N` of (16), shape (N,)."""
    return 2.0 * np.pi * np.arange(n) / n


@dataclass(frozen=True)
class FormationParams:
    """Frozen enclosing-position parameters.

    Parameters
    ----------
    kind : {"circle", "speed-adaptive"}
        (16) or (25)-(26).
    radius : float
        Enclosing radius :math:`\\xi`, m.
    angles : numpy.ndarray, shape (N,)
        Assigned angles :math:`a_i`, rad.
    k_r : float
        Speed gain of (25), s/m.
    heading_rule, speed_rule : {"mean", "sum", "reference"}
        Readings of (26) and (25).
    tau : float
        Low-pass time constant, s.
    rate : {"filtered", "zero"}
        :math:`\\dot R` as the low-pass derivative, or zero.
    """

    kind: Literal["circle", "speed-adaptive"]
    radius: float
    angles: np.ndarray
    k_r: float = 10.0
    heading_rule: Literal["mean", "sum", "reference"] = "mean"
    speed_rule: Literal["mean", "sum", "reference"] = "mean"
    tau: float = 0.5
    rate: Literal["filtered", "zero"] = "filtered"

    @property
    def adaptive(self) -> bool:
        """Whether the positions move with the team's speed, (25)-(26)."""
        return self.kind == "speed-adaptive"


def circle_positions(radius: float, angles: np.ndarray) -> np.ndarray:
    """Fixed enclosing positions (16), shape (N, 2)."""
    return radius * np.stack([np.cos(angles), np.sin(angles)], axis=-1)


def positions_from_angle(
    radius: float, angle: np.ndarray, angle_rate: np.ndarray | None
) -> tuple[np.ndarray, np.ndarray]:
    """:math:`R = \\xi[\\cos\\Theta, \\sin\\Theta]` and :math:`\\dot R`, shape ``(..., 2)``."""
    c = np.cos(angle)
    s = np.sin(angle)
    r = radius * np.stack([c, s], axis=-1)
    if angle_rate is None:
        return r, np.zeros_like(r)
    rd = (radius * angle_rate)[..., None] * np.stack([-s, c], axis=-1)
    return r, rd


def heading_statistic(
    theta: np.ndarray,
    target_theta: float | np.ndarray,
    adjacency: Any,
    leader: np.ndarray,
    rule: Literal["mean", "sum", "reference"],
) -> np.ndarray:
    """:math:`\\psi_i` of (26) from the in-neighbours' headings.

    Parameters
    ----------
    theta : numpy.ndarray, shape (T, N)
        Vehicle headings (the virtual vehicles' headings equal them, (6)), rad.
    target_theta : float
        :math:`\\theta_{obj}`, rad, the heading of node N+1.
    adjacency : scipy.sparse array, shape (N, N)
        :math:`\\mathcal{A}_f`.
    leader : numpy.ndarray, shape (N,)
        :math:`b_i` as 0/1 floats.
    rule : {"mean", "sum"}
        Circular mean, or the literal sum of (26).

    Returns
    -------
    numpy.ndarray, shape (T, N)
    """
    if rule == "sum":
        return _apply_rows(adjacency, theta) + leader * target_theta
    sin_sum = _apply_rows(adjacency, np.sin(theta)) + leader * np.sin(target_theta)
    cos_sum = _apply_rows(adjacency, np.cos(theta)) + leader * np.cos(target_theta)
    return np.arctan2(sin_sum, cos_sum)


def speed_statistic(
    speed: np.ndarray,
    target_speed: np.ndarray,
    adjacency: Any,
    leader: np.ndarray,
    degree: np.ndarray,
    rule: Literal["mean", "sum", "reference"],
) -> np.ndarray:
    """:math:`s_i` of (25): neighbours' virtual-vehicle speeds, shape (T, N).

    ``target_speed`` (T, N) is each leader's own estimate of
    :math:`\\|\\dot r_{vobj}\\|` (ignored on followers' rows).
    """
    total = _apply_rows(adjacency, speed) + leader * target_speed
    return total if rule == "sum" else total / degree


def adaptive_angle(
    psi: np.ndarray, angles: np.ndarray, k_r: float, speed: np.ndarray
) -> np.ndarray:
    """:math:`\\Theta_i = \\psi_i + a_i e^{-k_r s_i}`, the angle of (25)-(26)."""
    return psi + angles * np.exp(-k_r * speed)


def _apply_rows(adjacency: Any, values: np.ndarray) -> np.ndarray:
    """``(A @ values.T).T`` for values of shape (T, N): sums over in-neighbours."""
    return np.asarray((adjacency @ values.T).T)
