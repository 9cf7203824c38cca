"""The stored tasks of a sweep as one :class:`xarray.Dataset`.

Dimensions: one per ``[axes]`` key (named by its key path), ``zip`` for the
unnamed group of zipped keys and ``zip.NAME`` for each named group (each
zipped key a coordinate on its group's dimension), then ``trial``. Variables: every
summary metric of :data:`encircle.metrics.SUMMARY_METRICS` and the run
metrics ``diverged`` and ``divergence_time`` (units and long names from
:data:`encircle.metrics.METRICS`), ``done`` (the trial has been computed)
and ``cell_seed``. A trial not yet computed holds NaN and ``done = False``.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ..errors import ResultFileError
from ..jsondata import to_json_data
from ..metrics import METRICS, SUMMARY_METRICS
from .axes import scalar_kind
from .spec import SweepSpec, is_zip_dim
from .store import MANIFEST, RESULT, Store, read_manifest

if TYPE_CHECKING:
    import xarray as xr

__all__ = ["assemble", "load_sweep"]

#: Attributes of the bookkeeping variables (the metrics' come from the registry).
_BOOKKEEPING = {
    "done": ("1", "the trial has been computed"),
    "cell_seed": ("1", "root seed of the cell, from SeedSequence(seed, spawn_key=(cell,))"),
}


def _coord_array(values: list[Any]) -> np.ndarray:
    kind = scalar_kind(values)
    if kind == "number":
        return np.asarray(values, dtype=float if any(isinstance(v, float) for v in values) else int)
    if kind == "bool":
        return np.asarray(values, dtype=bool)
    return np.asarray([str(v) for v in values], dtype=str)


def _coords(spec: SweepSpec) -> dict[str, Any]:
    coords: dict[str, Any] = {}
    for axis in spec.axes:
        if is_zip_dim(axis.dim):
            coords[axis.dim] = (axis.dim, np.arange(len(axis)))
            for k, key in enumerate(axis.keys):
                coords[key] = (axis.dim, _coord_array(axis.coordinate(k)))
        else:
            coords[axis.dim] = (axis.dim, _coord_array(axis.coordinate(0)))
    coords["trial"] = ("trial", np.arange(spec.trials))
    return coords


def assemble(spec: SweepSpec, store: Store) -> xr.Dataset:
    """The per-trial metrics held in ``store`` as one Dataset (NaN where not done).

    Raises
    ------
    ResultFileError
        A stored task file is damaged.
    """
    import xarray as xr

    shape = (*spec.shape, spec.trials)
    dims = (*[a.dim for a in spec.axes], "trial")
    names = sorted(m.name for m in SUMMARY_METRICS)
    arrays = {name: np.full(shape, np.nan) for name in (*names, "divergence_time")}
    diverged = np.zeros(shape, dtype=bool)
    done = np.zeros(shape, dtype=bool)
    for task in sorted(store.done() & set(spec.tasks())):
        where: tuple[int | slice, ...] = (*spec.position(task.cell), slice(task.first, task.stop))
        for name, values in store.read(task).items():
            if name == "diverged":
                diverged[where] = values
            elif name in arrays:
                arrays[name][where] = values
        done[where] = True
    variables: dict[str, Any] = {name: (dims, arrays[name]) for name in names}
    variables["diverged"] = (dims, diverged)
    variables["divergence_time"] = (dims, arrays["divergence_time"])
    variables["done"] = (dims, done)
    seeds = np.array([spec.cell_seed(c) for c in range(spec.n_cells)], dtype=np.int64)
    variables["cell_seed"] = (dims[:-1], seeds.reshape(spec.shape))
    ds = xr.Dataset(variables, coords=_coords(spec))
    for var in map(str, ds.data_vars):
        metric = METRICS.get(var)
        unit, meaning = (metric.unit, metric.long_name) if metric else _BOOKKEEPING[var]
        ds[var].attrs.update(units=unit, long_name=meaning)
    for axis in spec.axes:
        for k, key in enumerate(axis.keys):
            attrs: dict[str, Any] = {"scale": axis.scales[k], "long_name": f"scenario key {key}"}
            if axis.labels[k] is not None:
                attrs["values"] = json.dumps(
                    to_json_data(list(axis.values[k])), separators=(",", ":")
                )
            ds[key].attrs.update(attrs)
    from ..version import __version__

    ds.attrs.update(
        sweep_name=spec.name,
        sweep_description=spec.description,
        sweep_source=spec.source,
        sweep_digest=spec.digest,
        base=spec.base_label,
        seed=spec.seed,
        trials=spec.trials,
        trials_per_task=spec.trials_per_task,
        axes=json.dumps(to_json_data([{"dim": a.dim, "keys": a.keys} for a in spec.axes])),
        fixed=json.dumps(to_json_data(dict(spec.overrides))),
        complete=int(done.all()),
        encircle_version=__version__,
    )
    return ds


def load_sweep(out: str | Path) -> xr.Dataset:
    """The results of the sweep in ``out`` as one :class:`xarray.Dataset`.

    Returns ``out/sweep.nc`` when the sweep finished; otherwise the tasks
    computed so far, with NaN (and ``done = False``) where a trial is missing
    and the attribute ``complete = 0``.

    Dimensions: one per ``[axes]`` key (named by its key path), ``zip`` and
    ``zip.NAME`` for the groups of zipped keys (each key a coordinate on its
    group's dimension), and ``trial``.

    Raises
    ------
    ResultFileError
        ``out`` holds no sweep, or a damaged manifest, task file or ``sweep.nc``.
    """
    from ..io.run_folder import read_netcdf

    folder = Path(out)
    final = folder / RESULT
    if final.exists():
        return read_netcdf(final)
    manifest = read_manifest(folder)
    where = str(folder / MANIFEST)
    try:
        spec = SweepSpec.from_fingerprint(
            manifest["fingerprint"],
            name=manifest.get("name", "sweep"),
            source=manifest.get("source", "<manifest>"),
            base_label=manifest.get("base", "<manifest>"),
        )
    except (KeyError, TypeError, ValueError) as exc:
        raise ResultFileError(where, f"damaged sweep fingerprint ({exc})") from None
    if spec.digest != manifest.get("digest"):
        raise ResultFileError(where, "the manifest does not match its own fingerprint")
    return assemble(spec, Store(folder, spec))
