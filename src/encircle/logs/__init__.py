"""Robotics logs of a run: a Rerun recording (``run.rrd``) and an MCAP file for Foxglove.

:mod:`~encircle.logs.frames` defines what is logged at each record instant;
:mod:`~encircle.logs.rerun_log` and :mod:`~encircle.logs.mcap_log` write it.
``encircle run --rerun/--mcap`` writes them from a result
(:func:`write_logs`); the runtime's world writes them live as it records.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Literal

from .frames import Frame, LogWriter, frame_at, frames_of, trail_spacing

if TYPE_CHECKING:
    from ..results import Result
    from ..scenario import Scenario

__all__ = [
    "LOG_FILES",
    "Frame",
    "LogKind",
    "LogWriter",
    "frame_at",
    "frames_of",
    "open_log",
    "trail_spacing",
    "write_logs",
]

LogKind = Literal["rerun", "mcap"]
#: The file each kind of log is written to in a run folder.
LOG_FILES: dict[str, str] = {"rerun": "run.rrd", "mcap": "run.mcap"}


def open_log(kind: LogKind, path: str | Path, scenario: Scenario, samples: int) -> LogWriter:
    """A writer of ``kind`` to ``path`` for a run of ``samples`` record instants."""
    if kind == "rerun":
        from .rerun_log import RerunLog

        return RerunLog(path, scenario, samples)
    from .mcap_log import McapLog

    return McapLog(path, scenario, samples)


def write_logs(
    result: Result, directory: str | Path, kinds: Sequence[LogKind], trial: int = 0
) -> list[Path]:
    """Write the logs ``kinds`` of trial ``trial`` of ``result`` into ``directory``.

    Each file is written under a temporary name and renamed when complete.

    Returns
    -------
    list of pathlib.Path
        The files written, in the order of ``kinds``.
    """
    out = []
    for kind in kinds:
        path = Path(directory) / LOG_FILES[kind]
        tmp = path.with_name(f".{path.name}.partial")
        log = open_log(kind, tmp, result.scenario, int(result.time.size))
        try:
            for frame in frames_of(result, trial):
                log.write(frame)
        finally:
            log.close()
        tmp.replace(path)
        out.append(path)
    return out
