"""The output directory of a sweep: manifest, one file per finished task, the final dataset.

Layout of ``DIR``:

* ``manifest.json``: the format, the encircle version and the digest of the
  code that computed the cells (:func:`~encircle.version.numbers_digest`: a
  store of other code is refused, or recomputed whole with ``recompute``), the
  digest and the fingerprint of the resolved sweep
  (:meth:`~encircle.sweep.spec.SweepSpec.fingerprint`), so a run of a different
  sweep into ``DIR`` is refused and a run of the same sweep resumes, and the
  SHA-256 of every task file written (``"cells"``): a task file that is
  damaged, edited, not a regular file, or not in the manifest does not count
  as done and is recomputed on the next run (this does not stop someone who
  rewrites the manifest too); every field is checked for its type when read;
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
import re
import zipfile
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ..errors import ResultFileError, ScenarioError, shown
from ..files import atomic_write, read_regular
from ..jsondata import to_json_data
from ..metrics import SUMMARY_METRICS
from ..scenario.toml import check_nesting
from ..version import __version__, numbers_digest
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


#: The array kinds (``numpy.dtype.kind``) each task array may have: numbers, and
#: booleans for ``diverged``; a string array of the right shape is refused too.
_TASK_KINDS = {name: ("b" if name == "diverged" else "fiub") for name in TASK_KEYS}
_KIND_NAMES = {"b": "booleans", "fiub": "numbers"}
#: Largest manifest read, bytes (a SHA-256 line per task of MAX_TASKS tasks).
MAX_MANIFEST_BYTES = 2**30


def task_file_limit(task: Task) -> int:
    """Largest task file read, bytes: twice its arrays as float64, plus room for the
    ``.npz`` headers."""
    return 2 * 8 * task.trials * len(TASK_KEYS) + 2**16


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

    def _payload(self, task: Task) -> bytes | None:
        """The bytes of ``task``'s file when it is the file the manifest recorded (same
        SHA-256), else ``None``: damaged, edited, unrecorded, or not a regular file of
        at most :func:`task_file_limit` bytes (a FIFO or a link to a device is never
        opened for reading, so it can neither block nor be read without end)."""
        path = self.task_path(task)
        recorded = self._digests().get(path.name)
        if recorded is None:
            return None
        try:
            payload = read_regular(path, task_file_limit(task))
        except OSError:
            return None
        return payload if _sha256(payload) == recorded else None

    @property
    def manifest_path(self) -> Path:
        return self.dir / MANIFEST

    @property
    def result_path(self) -> Path:
        return self.dir / RESULT

    def stale(self) -> str | None:
        """What other code computed the cells stored here (its version and numbers
        digest, :func:`encircle.version.numbers_digest`), or ``None`` when it is this
        code (or nothing is stored)."""
        if not self.manifest_path.exists():
            return None
        if self._manifest is None:
            self._manifest = read_manifest(self.dir)
        stored = self._manifest.get("numbers")
        if stored == numbers_digest():
            return None
        version = self._manifest.get("encircle_version", "an unknown version")
        digest_text = f"numbers {str(stored)[:12]}" if stored else "no numbers digest"
        return f"encircle {version} ({digest_text})"

    def discard_cells(self) -> None:
        """Delete every stored task and ``sweep.nc`` and stamp the manifest with this
        code, so that the sweep computes every cell again (``recompute=True``)."""
        if self._manifest is None:
            self._manifest = read_manifest(self.dir)
        for task in self.done():
            self.task_path(task).unlink(missing_ok=True)
        self.result_path.unlink(missing_ok=True)
        self._manifest.update(cells={}, encircle_version=__version__, numbers=numbers_digest())
        self._write_manifest()

    def check(self, *, recompute: bool = False) -> bool:
        """Check, writing nothing, that ``out`` is new, empty or holds this very sweep,
        its cells computed by this code (unless ``recompute``: see :meth:`stale`).

        Returns
        -------
        bool
            Whether ``out`` already holds this sweep's manifest.

        Raises
        ------
        ScenarioError
            ``out`` holds a different sweep, files that are not a sweep's, or cells
            computed by other code while ``recompute`` is false.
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
            other = self.stale()
            if other is not None and not recompute:
                raise ScenarioError(
                    "out",
                    f"{self.dir} holds cells computed by {other}, whose numbers may differ "
                    f"from this code's (encircle {__version__}, numbers "
                    f"{numbers_digest()[:12]}); expected cells of this code to resume, or "
                    "--recompute (recompute=True) to compute them all again",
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
        manifest = {
            "format": FORMAT,
            "digest": spec.digest,
            "name": spec.name,
            "source": spec.source,
            "base": spec.base_label,
            "shape": list(spec.shape),
            "tasks": len(spec.tasks()),
            "encircle_version": __version__,
            "numbers": numbers_digest(),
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
        dropped = []
        for task in sorted(self.done()):
            path = self.task_path(task)
            try:
                self.read(task)
                continue
            except ResultFileError:
                pass
            if path.is_dir() and not path.is_symlink():
                raise ResultFileError(
                    str(path), "a folder in the place of a task file; expected it removed"
                )
            path.unlink()
            dropped.append(path)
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
        payload = self._payload(task)
        if payload is None:
            raise ResultFileError(
                str(path),
                "cannot read this stored task (missing, not a regular file of its size, or "
                "its SHA-256 is not the one in the manifest: damaged or edited); run the "
                "sweep again to recompute it",
            )
        try:
            with np.load(io.BytesIO(payload), allow_pickle=False) as data:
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
        arrays = {name: arrays[name] for name in TASK_KEYS}
        for name, values in arrays.items():
            if values.shape != (task.trials,) or values.dtype.kind not in _TASK_KINDS[name]:
                raise ResultFileError(
                    str(path),
                    f"got {name} of shape {values.shape} and type {values.dtype}, expected "
                    f"({task.trials},) of {_KIND_NAMES[_TASK_KINDS[name]]}; delete the file "
                    "to recompute it",
                )
        return arrays

    def write_result(self, ds: xr.Dataset) -> None:
        """Write the assembled dataset to ``DIR/sweep.nc`` (made in memory, written whole)."""
        from ..io.run_folder import netcdf_bytes

        # fletcher32: a checksum per chunk, verified by HDF5 when the file is read.
        encoding = {str(v): {"fletcher32": True} for v in ds.data_vars}
        atomic_write(self.result_path, netcdf_bytes(ds, encoding))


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
        data = json.loads(read_regular(path, MAX_MANIFEST_BYTES).decode("utf-8"))
    except FileNotFoundError:
        raise ResultFileError(str(folder), f"no sweep {MANIFEST} there") from None
    except OSError as exc:
        reason = exc.strerror or type(exc).__name__
        raise ResultFileError(str(path), f"cannot read the sweep manifest: {reason}") from None
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ResultFileError(str(path), f"cannot read the sweep manifest: {exc}") from None
    except RecursionError:
        raise ResultFileError(
            str(path), "cannot read the sweep manifest: JSON nested too deep"
        ) from None
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        raise ResultFileError(str(path), f"not an encircle sweep manifest ({FORMAT})")
    try:
        check_nesting(data, str(path))
    except ScenarioError:
        raise ResultFileError(
            str(path), "cannot read the sweep manifest: JSON nested too deep"
        ) from None
    _check_manifest(data, str(path))
    return data


#: The manifest's fields and the JSON types each may have (``cells`` is checked apart).
_MANIFEST_TYPES: dict[str, tuple[type, ...]] = {
    "digest": (str,),
    "name": (str,),
    "source": (str,),
    "base": (str,),
    "shape": (list,),
    "tasks": (int,),
    "encircle_version": (str,),
    "numbers": (str,),
    "fingerprint": (dict,),
    "cells": (dict,),
}


def _check_manifest(data: dict[str, Any], where: str) -> None:
    """Refuse a manifest whose fields are not of their types (a JSON file edited or
    damaged into something else), so that nothing later compares a string with a number.

    Raises
    ------
    ResultFileError
        Naming the field, its type and the type expected.
    """
    for key, types in _MANIFEST_TYPES.items():
        if key in data and (not isinstance(data[key], types) or isinstance(data[key], bool)):
            raise ResultFileError(
                where,
                f"its {key!r} is {type(data[key]).__name__}, expected "
                f"{' or '.join(t.__name__ for t in types)} (a damaged or edited manifest)",
            )
    for name, value in data.get("cells", {}).items():
        if not (isinstance(value, str) and _TASK_FILE.match(name)):
            raise ResultFileError(
                where,
                f"its 'cells' holds {shown(name)}: {shown(value)}, expected task file names "
                "and their SHA-256 as text (a damaged or edited manifest)",
            )


def _differing(old: Mapping[str, Any], new: Mapping[str, Any]) -> list[str]:
    """Keys whose values differ between two mappings, sorted."""
    return [k for k in sorted(set(old) | set(new)) if digest(old.get(k)) != digest(new.get(k))]


def _changes(old: Any, new: Mapping[str, Any]) -> str:
    """The parts of a fingerprint that differ, e.g. ``"trials, axes.filter.gain"``;
    ``"unknown"`` for a stored fingerprint that is not one."""
    try:
        return _listed_changes(old, new)
    except (TypeError, KeyError, AttributeError, ValueError):
        return "unknown"


def _listed_changes(old: Mapping[str, Any], new: Mapping[str, Any]) -> str:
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
