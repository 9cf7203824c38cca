"""The output directory of a sweep: manifest, one file per finished task, the final dataset.

Layout of ``DIR``:

* ``manifest.json``: the format, the digest and the fingerprint of the
  resolved sweep (:meth:`~encircle.sweep.spec.SweepSpec.fingerprint`), so a
  run of a different sweep into ``DIR`` is refused and a run of the same
  sweep resumes, and the SHA-256 of every task file written (``"cells"``):
  a task file that is damaged, edited, or not in the manifest does not
  count as done and is recomputed on the next run (this does not stop
  someone who rewrites the manifest too);
* ``cells/cCCCCCCC-tAAAAAA-BBBBBB.npz``: the per-trial metrics of trials
  ``A .. B - 1`` of cell ``C``, one file per task;
* ``sweep.nc``: every task assembled (:mod:`~encircle.sweep.assemble`).

Only the client writes, never a worker, so workers need no shared file
system. Every file is written atomically (a temporary file in the same
folder, then a rename), so a killed run leaves whole files or none.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import re
import tempfile
import zipfile
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ..errors import ResultFileError, ScenarioError
from ..files import atomic_write, new_file_mode
from ..jsondata import to_json_data
from ..metrics import SUMMARY_METRICS
from .spec import SweepSpec, Task, digest, is_zip_dim

if TYPE_CHECKING:
    import xarray as xr

__all__ = ["FORMAT", "MANIFEST", "RESULT", "Store", "atomic_write", "read_manifest"]

#: Format tag of the manifest.
FORMAT = "encircle-sweep/1"
#: File names inside the output directory.
MANIFEST = "manifest.json"
RESULT = "sweep.nc"
CELLS = "cells"

_TASK_FILE = re.compile(r"^c(\d+)-t(\d+)-(\d+)\.npz$")
#: Arrays every task file holds: each summary metric, ``diverged``, ``divergence_time``.
TASK_KEYS = (*sorted(m.name for m in SUMMARY_METRICS), "diverged", "divergence_time")


class Store:
    """The output directory ``out`` of the sweep ``spec``."""

    def __init__(self, out: str | Path, spec: SweepSpec) -> None:
        self.dir = Path(out)
        self.spec = spec
        self.cells = self.dir / CELLS
        self._manifest: dict[str, Any] | None = None

    def _digests(self) -> dict[str, str]:
        """The SHA-256 of each task file, by file name, as the manifest records them."""
        if self._manifest is None:
            self._manifest = read_manifest(self.dir) if self.manifest_path.exists() else {}
        cells = self._manifest.setdefault("cells", {})
        if not isinstance(cells, dict):
            raise ResultFileError(str(self.manifest_path), "its 'cells' is not a mapping")
        return cells

    def _intact(self, path: Path) -> bool:
        """Whether ``path`` is the task file the manifest recorded (same SHA-256)."""
        recorded = self._digests().get(path.name)
        return recorded is not None and _sha256(path.read_bytes()) == recorded

    @property
    def manifest_path(self) -> Path:
        return self.dir / MANIFEST

    @property
    def result_path(self) -> Path:
        return self.dir / RESULT

    def check(self) -> bool:
        """Check, writing nothing, that ``out`` is new, empty or holds this very sweep.

        Returns
        -------
        bool
            Whether ``out`` already holds this sweep's manifest.

        Raises
        ------
        ScenarioError
            ``out`` holds a different sweep, or files that are not a sweep's.
        ResultFileError
            Its manifest cannot be read.
        """
        spec = self.spec
        if self.manifest_path.exists():
            old = read_manifest(self.dir)
            self._manifest = old
            if old.get("digest") != spec.digest:
                changed = _changes(old.get("fingerprint", {}), spec.fingerprint())
                raise ScenarioError(
                    "out",
                    f"{self.dir} holds results of a different sweep (changed: {changed}); "
                    "expected the same sweep file to resume, or a new output directory",
                )
            return True
        if self.dir.exists() and any(self.dir.iterdir()):
            raise ScenarioError(
                "out",
                f"got {str(self.dir)!r}, a non-empty directory without a sweep manifest; "
                "expected a new or empty directory, or one written by this sweep",
            )
        return False

    def open(self) -> None:
        """Create the directory, or check that it holds this very sweep (see :meth:`check`)."""
        spec = self.spec
        if self.check():
            return
        try:
            self.cells.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise ScenarioError("out", f"cannot create {self.dir}: {exc.strerror}") from None
        from ..version import __version__

        manifest = {
            "format": FORMAT,
            "digest": spec.digest,
            "name": spec.name,
            "source": spec.source,
            "base": spec.base_label,
            "shape": list(spec.shape),
            "tasks": len(spec.tasks()),
            "encircle_version": __version__,
            "fingerprint": spec.fingerprint(),
            "cells": {},
        }
        self._manifest = manifest
        self._write_manifest()

    def _write_manifest(self) -> None:
        text = json.dumps(to_json_data(self._manifest), indent=1, allow_nan=False)
        atomic_write(self.manifest_path, text.encode())

    def task_path(self, task: Task) -> Path:
        return self.cells / f"c{task.cell:07d}-t{task.first:06d}-{task.stop:06d}.npz"

    def done(self) -> set[Task]:
        """The tasks stored so far (see :meth:`drop_damaged` for their check)."""
        if not self.cells.exists():
            return set()
        out = set()
        for p in self.cells.iterdir():
            m = _TASK_FILE.match(p.name)
            if m:
                out.add(Task(int(m[1]), int(m[2]), int(m[3])))
        return out

    def drop_damaged(self) -> list[Path]:
        """Delete the task files that are not as written (their SHA-256 differs from the
        manifest's, or the manifest has none), so that a resumed sweep recomputes them.

        Returns
        -------
        list of pathlib.Path
            The files deleted.
        """
        dropped = [self.task_path(t) for t in self.done() if not self._intact(self.task_path(t))]
        for path in dropped:
            path.unlink()
        return dropped

    def write(self, task: Task, arrays: Mapping[str, np.ndarray]) -> None:
        """Store the per-trial metrics of a finished task, and its SHA-256 in the manifest."""
        buf = io.BytesIO()
        np.savez(buf, **{k: np.asarray(v) for k, v in arrays.items()})  # type: ignore[arg-type]
        payload = buf.getvalue()
        path = self.task_path(task)
        # The digest first: a process killed in between leaves a recorded digest
        # and no file (the task is still to do), never a file that seems damaged.
        self._digests()[path.name] = _sha256(payload)
        self._write_manifest()
        atomic_write(path, payload)

    def read(self, task: Task) -> dict[str, np.ndarray]:
        """The per-trial metrics of a stored task.

        Raises
        ------
        ResultFileError
            The file is damaged or not a task file.
        """
        path = self.task_path(task)
        if path.is_file() and not self._intact(path):
            raise ResultFileError(
                str(path),
                "cannot read this stored task (its SHA-256 is not the one in the manifest: "
                "damaged or edited); run the sweep again to recompute it",
            )
        try:
            with np.load(path, allow_pickle=False) as data:
                arrays = {name: data[name] for name in data.files}
        except (OSError, ValueError, EOFError, zipfile.BadZipFile) as exc:
            raise ResultFileError(
                str(path), f"cannot read this stored task ({exc}); delete it to recompute it"
            ) from None
        missing = sorted(set(TASK_KEYS) - set(arrays))
        if missing:
            raise ResultFileError(
                str(path), f"missing {', '.join(missing)}; run the sweep again to recompute it"
            )
        for name, values in arrays.items():
            if values.shape != (task.trials,):
                raise ResultFileError(
                    str(path),
                    f"got {name} of shape {values.shape}, expected ({task.trials},); "
                    "delete the file to recompute it",
                )
        return arrays

    def write_result(self, ds: xr.Dataset) -> None:
        """Write the assembled dataset to ``DIR/sweep.nc``."""
        fd, tmp = tempfile.mkstemp(dir=self.dir, prefix=f".{RESULT}.", suffix=".tmp")
        os.close(fd)
        try:
            # fletcher32: a checksum per chunk, verified by HDF5 when the file is read.
            encoding = {str(v): {"fletcher32": True} for v in ds.data_vars}
            ds.to_netcdf(tmp, engine="h5netcdf", encoding=encoding)
            os.chmod(tmp, new_file_mode())
            os.replace(tmp, self.result_path)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise


def _sha256(payload: bytes) -> str:
    return hashlib.sha256(payload).hexdigest()


def read_manifest(folder: str | Path) -> dict[str, Any]:
    """The manifest of the sweep stored in ``folder``.

    Raises
    ------
    ResultFileError
        There is no manifest, or it is damaged or not a sweep manifest.
    """
    path = Path(folder) / MANIFEST
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ResultFileError(str(folder), f"no sweep {MANIFEST} there") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ResultFileError(str(path), f"cannot read the sweep manifest: {exc}") from None
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        raise ResultFileError(str(path), f"not an encircle sweep manifest ({FORMAT})")
    return data


def _differing(old: Mapping[str, Any], new: Mapping[str, Any]) -> list[str]:
    """Keys whose values differ between two mappings, sorted."""
    return [k for k in sorted(set(old) | set(new)) if digest(old.get(k)) != digest(new.get(k))]


def _changes(old: Mapping[str, Any], new: Mapping[str, Any]) -> str:
    """The parts of a fingerprint that differ, e.g. ``"trials, axes.filter.gain"``."""
    diff = _differing(old, new)
    if "base" in diff:
        sub = [f"base.{k}" for k in _differing(old.get("base") or {}, new.get("base") or {})]
        diff = [d for d in diff if d != "base"] + sub
    if "axes" in diff:
        o_axes = {a["dim"]: a for a in old.get("axes", [])}
        n_axes = {a["dim"]: a for a in new.get("axes", [])}
        sub = [d if is_zip_dim(d) else f"axes.{d}" for d in _differing(o_axes, n_axes)]
        diff = [d for d in diff if d != "axes"] + (sub or ["axes order"])
    return ", ".join(diff) or "unknown"
