r"""One recorded instant of a run, what the robotics logs write for it, and the trails.

A :class:`Frame` is what :mod:`encircle.logs.rerun_log` and
:mod:`encircle.logs.mcap_log` write at one record time: the poses (4), the
virtual points (6), the target and the virtual target (12), the C1-C3 errors
of :func:`encircle.metrics.objective_errors` and the leaders' filter
estimates (34). :func:`frames_of` gives the frames of a saved
:class:`~encircle.Result`; the runtime's world builds them as it records
(:func:`frame_at`), so a log written live equals one written afterwards.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Iterator
from typing import TYPE_CHECKING, NamedTuple, Protocol

import numpy as np

from ..metrics import objective_errors

if TYPE_CHECKING:
    from ..results import Result
    from ..scenario import Scenario

__all__ = ["TRAIL_POINTS", "Frame", "LogWriter", "Trails", "frame_at", "frames_of", "trail_spacing"]

#: Points of a vehicle's trail in a log (its virtual point's latest positions).
TRAIL_POINTS = 100


class Frame(NamedTuple):
    """One record instant.

    Attributes
    ----------
    t : float
        Time, s.
    pose : numpy.ndarray, shape (N, 3)
        :math:`(x_i, y_i, \\theta_i)`, m, m, rad.
    point : numpy.ndarray, shape (N, 2)
        Virtual points :math:`r_{vv,i}`, m.
    target : numpy.ndarray, shape (3,)
        Target position and heading :math:`(x_{obj}, y_{obj}, \\theta_{obj})`.
    centre : numpy.ndarray, shape (2,)
        Virtual target :math:`r_{vobj}` (the circle's centre), m.
    errors : numpy.ndarray, shape (3, N)
        C1 (m), C2 (rad), C3 (rad) of every vehicle.
    estimate : numpy.ndarray, shape (N, 2)
        Filter estimates :math:`x^c_i`, m; NaN for followers and with the filter off.
    """

    t: float
    pose: np.ndarray
    point: np.ndarray
    target: np.ndarray
    centre: np.ndarray
    errors: np.ndarray
    estimate: np.ndarray


class LogWriter(Protocol):
    """A log that takes frames in time order and is closed once."""

    def write(self, frame: Frame) -> None: ...

    def close(self) -> None: ...


def frame_at(
    scenario: Scenario,
    t: float,
    pose: np.ndarray,
    point: np.ndarray,
    target: np.ndarray,
    centre: np.ndarray,
    estimate: np.ndarray,
) -> Frame:
    """The frame of one instant, its C1-C3 errors computed by :func:`objective_errors`.

    Shapes as in :class:`Frame`.
    """
    e = objective_errors(
        point[None, None, :, 0],
        point[None, None, :, 1],
        pose[None, None, :, 2],
        np.array([centre[0]]),
        np.array([centre[1]]),
        np.array([target[2]]),
        scenario.formation.radius,
        scenario.angles,
    )
    errors = np.stack([a[0, 0] for a in e])
    return Frame(float(t), pose, point, target, centre, errors, estimate)


def frames_of(result: Result, trial: int = 0) -> Iterator[Frame]:
    """Every recorded instant of trial ``trial`` of ``result``, in time order."""
    result.require_signals("logs")
    d = result.data
    e = result.errors
    errors = np.stack([e["err_radius"][trial], e["err_spacing"][trial], e["err_heading"][trial]])
    for k, t in enumerate(result.time):
        yield Frame(
            float(t),
            np.column_stack([d["x"][trial, k], d["y"][trial, k], d["theta"][trial, k]]),
            np.column_stack([d["x_vv"][trial, k], d["y_vv"][trial, k]]),
            np.array([d["target_x"][k], d["target_y"][k], d["target_theta"][k]]),
            np.array([d["x_vobj"][k], d["y_vobj"][k]]),
            errors[:, k],
            np.column_stack([d["filter_x"][trial, k], d["filter_y"][trial, k]]),
        )


def trail_spacing(samples: int) -> int:
    """Record samples between two trail points: a trail spans about a quarter of the run."""
    return max(1, samples // (4 * TRAIL_POINTS))


class Trails:
    """The latest :data:`TRAIL_POINTS` virtual-point positions of each vehicle, one every
    ``spacing`` frames."""

    def __init__(self, spacing: int) -> None:
        self.spacing = spacing
        self._kept: deque[np.ndarray] = deque(maxlen=TRAIL_POINTS - 1)
        self._count = 0

    def update(self, point: np.ndarray) -> np.ndarray | None:
        """Take a frame's virtual points (N, 2).

        Returns
        -------
        numpy.ndarray, shape (N, points, 2), or None
            The trails when this frame adds a point to them (every
            ``spacing`` frames, the first included); None otherwise, when a
            log keeps the trails it wrote last.
        """
        due = self._count % self.spacing == 0
        self._count += 1
        if not due:
            return None
        self._kept.append(point.copy())
        return np.stack(list(self._kept), axis=1)
