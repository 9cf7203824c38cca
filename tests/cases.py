"""Small scenarios shared by several test modules (a module of data, not tests)."""

from __future__ import annotations

from pathlib import Path
from typing import Any


def small(**tables: Any) -> dict[str, Any]:
    """A 4-vehicle, 1.5 s scenario with the filter on; ``tables`` replace its keys."""
    base: dict[str, Any] = {
        "name": "small",
        "duration": 1.5,
        "dt": 0.05,
        "vehicles": {"count": 4},
        "filter": {"enabled": True},
        "sensor": {"covariance": 0.01, "period": 0.1},
    }
    return {**base, **tables}


def team_keys(directory: Path, team: str, processes: int) -> Path:
    """A team authority in ``directory`` with keys for the world and vehicles 1 .. processes-1."""
    from encircle.runtime.keys import identity, init_team, issue

    init_team(directory, team)
    for src in range(processes):
        issue(directory, identity(src))
    return directory
