"""Files of encircle: a run folder written from a :class:`~encircle.Result` and read back.

:mod:`encircle.io.run_folder` writes and reads the folder that ``encircle run``
produces (``result.nc``, ``metrics.json``, ``scenario.toml``, optionally
``result.csv`` and ``result.mat``).
"""

from __future__ import annotations

from .run_folder import (
    CSV_FILE,
    MAT_FILE,
    METRICS_FILE,
    NETCDF_FILE,
    RUN_FILES,
    SCENARIO_FILE,
    check_run_folder,
    clear_run,
    holds_run,
    load_result,
    metrics_document,
    save_result,
)

__all__ = [
    "CSV_FILE",
    "MAT_FILE",
    "METRICS_FILE",
    "NETCDF_FILE",
    "RUN_FILES",
    "SCENARIO_FILE",
    "check_run_folder",
    "clear_run",
    "holds_run",
    "load_result",
    "metrics_document",
    "save_result",
]
