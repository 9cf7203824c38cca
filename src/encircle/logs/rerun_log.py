r"""A run as a Rerun recording (``run.rrd``), written frame by frame with rerun-sdk.

Entities, on the timeline ``time`` (a duration, the run's time in s):

``world/vehicle/{i}``
    ``Arrows2D``: vehicle i's pose (4), the arrow from :math:`(x_i, y_i)` along
    :math:`\theta_i`, of length :math:`0.3 \xi`.
``world/point/{i}``
    ``Points2D``: its virtual point :math:`r_{vv,i}` (6).
``world/trail/{i}``
    ``LineStrips2D``: the trail of the virtual point
    (:class:`~encircle.logs.frames.Trails`), logged when it gains a point.
``world/estimate/{i}``
    ``Points2D``: a leader's filter estimate :math:`x^c_i` (34), leaders with the filter on only.
``world/target``, ``world/circle``
    ``Points2D`` at the target; ``LineStrips2D``, the circle of radius
    :math:`\xi` about the virtual target :math:`r_{vobj}` (12), 64 segments.
``errors/{i}``
    ``Scalars``: three series, C1 (m), C2 (rad), C3 (rad) of vehicle i.

Rerun stores positions as float32: a pose read back equals the result's to
float32 rounding (relative 6e-8).
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from .frames import Frame, Trails, trail_spacing

if TYPE_CHECKING:
    from ..scenario import Scenario

__all__ = ["ERROR_SERIES", "TIMELINE", "RerunLog"]

#: The timeline of the recording.
TIMELINE = "time"
#: Names of the series of ``errors/{i}``, in the order of Frame.errors.
ERROR_SERIES = ("C1 radius [m]", "C2 spacing [rad]", "C3 heading [rad]")
_CIRCLE = np.linspace(0.0, 2.0 * np.pi, 65)


class RerunLog:
    """Write frames to the Rerun recording ``path`` (see the module docstring).

    Parameters
    ----------
    path : str or pathlib.Path
        The ``.rrd`` file, written as frames arrive (a viewer may read it while it grows).
    scenario : Scenario
    samples : int
        Number of frames expected (sets the trail spacing).
    """

    def __init__(self, path: str | Path, scenario: Scenario, samples: int) -> None:
        import rerun as rr

        self._rr = rr
        self.n = n = scenario.vehicles.count
        self.xi = float(scenario.formation.radius)
        self.leaders = [i - 1 for i in scenario.network.leaders] if scenario.filter.enabled else []
        self.trails = Trails(trail_spacing(samples))
        self.rec = rr.RecordingStream("encircle", recording_id=None)
        self.rec.save(str(path))
        self.rec.send_recording_name(scenario.name)
        colours = _colours(n)
        self.colours = colours
        for i in range(n):
            self.rec.log(f"errors/{i + 1}", rr.SeriesLines(names=list(ERROR_SERIES)), static=True)

    def write(self, frame: Frame) -> None:
        """Log one frame at its time."""
        rr, rec = self._rr, self.rec
        rec.set_time(TIMELINE, duration=frame.t)
        length = 0.3 * self.xi
        trails = self.trails.update(frame.point)
        for i in range(self.n):
            x, y, th = frame.pose[i]
            tag = i + 1
            rec.log(
                f"world/vehicle/{tag}",
                rr.Arrows2D(
                    origins=[[x, y]],
                    vectors=[[length * np.cos(th), length * np.sin(th)]],
                    colors=self.colours[i],
                ),
            )
            rec.log(f"world/point/{tag}", rr.Points2D([frame.point[i]], colors=self.colours[i]))
            if trails is not None:
                rec.log(f"world/trail/{tag}", rr.LineStrips2D([trails[i]], colors=self.colours[i]))
            rec.log(f"errors/{tag}", rr.Scalars(frame.errors[:, i]))
        for i in self.leaders:
            if np.isfinite(frame.estimate[i]).all():
                rec.log(f"world/estimate/{i + 1}", rr.Points2D([frame.estimate[i]]))
        rec.log("world/target", rr.Points2D([frame.target[:2]], colors=[0, 0, 0], radii=0.05))
        circle = frame.centre + self.xi * np.column_stack([np.cos(_CIRCLE), np.sin(_CIRCLE)])
        rec.log("world/circle", rr.LineStrips2D([circle], colors=[128, 128, 128]))

    def close(self) -> None:
        """Flush and close the file."""
        self.rec.flush()
        self.rec.disconnect()


def _colours(n: int) -> list[list[int]]:
    """The vehicles' colours of the figures, as RGB bytes."""
    from ..plotting import vehicle_colors

    return [[int(h[k : k + 2], 16) for k in (1, 3, 5)] for h in vehicle_colors(n)]
