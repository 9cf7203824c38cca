"""A run folder: a :class:`~encircle.Result` written to files and read back.

The folder that ``encircle run`` writes and :func:`load_result` reads:

``result.nc`` (:data:`NETCDF_FILE`)
    netCDF4 through xarray and h5netcdf: every variable of
    :meth:`Result.to_xarray <encircle.Result.to_xarray>` with its units, the
    per-trial counts of the safety filter (:attr:`Result.counts
    <encircle.Result.counts>`, ``count_*``) and, as global attributes, the
    resolved scenario as TOML, the encircle version, the seed, the first
    trial and whether the run completed. It alone is enough
    to rebuild the result.
``metrics.json`` (:data:`METRICS_FILE`)
    :func:`metrics_document`: the summary and per-trial metrics with their
    units (:data:`encircle.metrics.SUMMARY_METRICS`) and the scenario's
    :class:`~encircle.Analysis`.
``scenario.toml`` (:data:`SCENARIO_FILE`)
    The resolved scenario.
``result.csv`` (:data:`CSV_FILE`, optional)
    One row per (trial, time, vehicle), a column per variable (target
    variables repeated on each vehicle's row).
``result.mat`` (:data:`MAT_FILE`, optional)
    MATLAB, arrays of shape (trials, n_t, N).

Saving and loading give back the same arrays, bit for bit. The files are
written into a temporary folder inside ``directory`` and moved into place
at the end, so a failure never leaves a half-written run; the netCDF
variables carry fletcher32 checksums, so a damaged ``result.nc`` is refused
when read. :func:`check_run_folder` refuses a folder that holds another run
(unless it is to be overwritten), and saving clears the old run's files
first, so two runs' files are never mixed.
"""

from __future__ import annotations

import gc
import io
import json
import math
import shutil
import sys
import tempfile
from collections.abc import Callable, Sequence
from contextlib import nullcontext
from pathlib import Path
from typing import TYPE_CHECKING, Any, BinaryIO

import numpy as np

from ..analysis import Analysis, analyze
from ..errors import InputError, ResultFileError, ScenarioError, shown
from ..files import atomic_write, check_regular
from ..jsondata import to_json_data
from ..layout import ERROR_VARS, ESTIMATE_TARGET_VARS, ESTIMATE_VARS, TARGET_VARS, VEHICLE_VARS
from ..metrics import METRICS, SUMMARY_METRICS
from ..plan import memory_limit, time_grid
from ..results import COUNT_NAMES, Result
from ..scenario import load_scenario
from ..scenario.toml import parse_toml
from ..version import __version__

if TYPE_CHECKING:
    import xarray as xr


#: File names of a run folder.
NETCDF_FILE = "result.nc"
METRICS_FILE = "metrics.json"
SCENARIO_FILE = "scenario.toml"
CSV_FILE = "result.csv"
MAT_FILE = "result.mat"

#: Every file and folder a run writes (figures and animations included): what
#: marks a folder as holding a run, and what is cleared before another is saved.
RUN_FILES = (
    NETCDF_FILE,
    METRICS_FILE,
    SCENARIO_FILE,
    CSV_FILE,
    MAT_FILE,
    "figures",
    "animation.gif",
    "animation.mp4",
    "view.html",
    "run.rrd",
    "run.mcap",
)
#: Prefix of the temporary folder a run is written to before it is moved into place.
_PARTIAL_PREFIX = ".encircle-partial-"

#: Prefix of the per-trial metrics that a ``record=K`` run computed on every step.
_EVERY_STEP = "every_step_"
#: Prefix of the ensemble percentiles of a metrics-only run.
_QUANTILE = "quantile_"
#: Prefix of the per-trial counts (:data:`encircle.results.COUNT_NAMES`) of a run with signals.
_COUNT = "count_"


# ------------------------------------------------------------------- writing
def save_result(
    result: Result,
    directory: str | Path,
    *,
    csv: bool = False,
    mat: bool = False,
    analysis: Analysis | None = None,
    overwrite: bool = False,
    extras: Callable[[Path], Sequence[str]] | None = None,
) -> list[Path]:
    """Write ``result`` to the run folder ``directory`` (created if needed).

    The files are written into a staging folder inside ``directory``
    (``.encircle-partial-*``) and moved into place only when every one is
    written, so a run folder never holds half a run: a process killed or a disk
    filled meanwhile leaves the old run (or nothing) in place. A folder that
    holds another run is refused unless ``overwrite``; then that run's files,
    and staging folders left by runs that were killed, are removed first.

    Parameters
    ----------
    result : Result
    directory : str or pathlib.Path
    csv : bool
        Also write ``result.csv``.
    mat : bool
        Also write ``result.mat``.
    analysis : Analysis, optional
        The scenario's analysis for ``metrics.json``; computed with
        :func:`~encircle.analyze` when not given, reusing what the run
        computed (:attr:`Result.setup <encircle.Result.setup>`).
    overwrite : bool
        Replace the run ``directory`` holds, if any (:data:`RUN_FILES`;
        other files stay).
    extras : callable, optional
        ``extras(staging)`` writes more of the run's files (figures,
        animations, logs; names among :data:`RUN_FILES`) into the staging
        folder and returns their names, moved into place with the others: a
        process killed while it draws leaves no run marked complete without
        its figures.

    Returns
    -------
    list of pathlib.Path
        The files written: ``result.nc``, ``metrics.json``, ``scenario.toml``,
        then the optional ones, then those of ``extras``.

    Raises
    ------
    InputError
        ``csv`` or ``mat`` for a metrics-only result (no signals to write), or
        ``directory`` holds another run and ``overwrite`` is false.
    OSError
        A file cannot be written (its name in ``filename``); nothing was moved
        into place.
    """
    if (csv or mat) and not result.has_signals:
        raise InputError(
            "csv" if csv else "mat",
            f"a record={result.record!r} result keeps no signals to write as "
            f"{'CSV' if csv else 'MATLAB'}; expected a run with record='full' or K",
        )
    check_run_folder(directory, overwrite=overwrite, option="directory")
    out = Path(directory)
    out.mkdir(parents=True, exist_ok=True)
    # The run hands over what it computed before its first step (result.setup).
    document = metrics_document(result, analysis or analyze(result.scenario, setup=result.setup))
    staging = Path(tempfile.mkdtemp(prefix=_PARTIAL_PREFIX, dir=out))
    try:
        names = _write_files(result, staging, document, csv=csv, mat=mat)
        if extras is not None:
            names += list(extras(staging))
        clear_run(out, keep=staging)
        for name in names:
            (staging / name).replace(out / name)
    except OSError as exc:
        # Named by its place in the run folder, not in the staging folder.
        failed = Path(exc.filename) if isinstance(exc.filename, str) else None
        if failed is None or staging not in failed.parents:
            raise
        raise OSError(exc.errno, exc.strerror, str(out / failed.relative_to(staging))) from None
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    return [out / name for name in names]


def netcdf_bytes(ds: xr.Dataset, encoding: dict[str, Any]) -> bytes:
    """The netCDF-4 file of ``ds`` (h5netcdf), made in memory, to be written with
    :func:`encircle.files.atomic_write` (HDF5 never meets a full disk)."""
    buffer = io.BytesIO()
    # xarray takes a write lock of the active Dask scheduler, keyed by the target: a
    # distributed client (a sweep's) knows no lock for a buffer. The dataset is in
    # memory, so the synchronous scheduler, whose lock is a local one, is the right one.
    dask = sys.modules.get("dask")
    local = dask.config.set(scheduler="synchronous") if dask is not None else nullcontext()
    with local:
        ds.to_netcdf(buffer, engine="h5netcdf", encoding=encoding)
    return buffer.getvalue()


def _write_files(
    result: Result, folder: Path, document: dict[str, Any], *, csv: bool, mat: bool
) -> list[str]:
    """Write the run's files into ``folder``; their names, in :func:`save_result`'s order."""
    toml_text = result.scenario.to_toml()
    ds = _dataset(result, toml_text)
    # fletcher32: a checksum per chunk, verified by HDF5 on every read.
    encoding = {
        str(v): {"compression": "gzip", "compression_opts": 4, "fletcher32": True}
        for v in ds.data_vars
    }
    names = [NETCDF_FILE, METRICS_FILE, SCENARIO_FILE]
    atomic_write(folder / NETCDF_FILE, netcdf_bytes(ds, encoding))
    text = json.dumps(document, indent=2, allow_nan=False) + "\n"
    atomic_write(folder / METRICS_FILE, text.encode("utf-8"))
    atomic_write(folder / SCENARIO_FILE, toml_text.encode("utf-8"))
    if csv:
        names.append(_write_csv(ds, result.first_trial, folder / CSV_FILE).name)
    if mat:
        names.append(_write_mat(result, toml_text, folder / MAT_FILE).name)
    return names


def holds_run(directory: str | Path) -> bool:
    """Whether ``directory`` holds a run's files (any of :data:`RUN_FILES`)."""
    folder = Path(directory)
    return folder.is_dir() and any((folder / name).exists() for name in RUN_FILES)


def clear_run(directory: str | Path, *, keep: Path | None = None) -> None:
    """Remove the files of a run (:data:`RUN_FILES`) from ``directory``, and the staging
    folders (``.encircle-partial-*``) of runs killed before they finished, except
    ``keep``; other files stay."""
    folder = Path(directory)
    for stale in folder.glob(f"{_PARTIAL_PREFIX}*"):
        if stale.is_dir() and not stale.is_symlink() and stale != keep:
            shutil.rmtree(stale, ignore_errors=True)
    for name in RUN_FILES:
        path = folder / name
        if path.is_dir() and not path.is_symlink():
            shutil.rmtree(path)
        elif path.exists() or path.is_symlink():
            path.unlink()


def check_run_folder(directory: str | Path, *, overwrite: bool, option: str = "--out") -> None:
    """Refuse a folder that cannot take a new run.

    Raises
    ------
    InputError
        ``directory`` is empty text, a file, or a folder holding another run
        while ``overwrite`` is false.
    """
    text = str(directory)
    if not text.strip():
        raise InputError(option, "got '', expected a folder name")
    folder = Path(directory)
    if folder.exists() and not folder.is_dir():
        raise InputError(option, f"got '{text}', which is a file; expected a folder")
    if not overwrite and holds_run(folder):
        found = next(name for name in RUN_FILES if (folder / name).exists())
        raise InputError(
            option,
            f"got '{text}', which holds another run ({found}); expected a new or empty "
            "folder, or --overwrite to replace that run",
        )


def metrics_document(result: Result, analysis: Analysis) -> dict[str, Any]:
    """What ``metrics.json`` holds: identity, metrics, per-trial metrics, units, analysis.

    Plain JSON data (:func:`encircle.jsondata.to_json_data`), which has no NaN
    or infinity: a metric that is not a finite number is ``null`` in
    ``"metrics"``, and ``"non_finite"`` says which it is, by name: ``"nan"``
    (undefined, e.g. no filter), ``"inf"`` or ``"-inf"`` (a run that diverged).
    Per-trial values that are not finite are ``null``.
    """
    metrics = result.metrics
    non_finite = {
        name: "nan" if math.isnan(value) else ("inf" if value > 0 else "-inf")
        for name, value in metrics.items()
        if isinstance(value, float) and not math.isfinite(value)
    }
    return {
        "scenario": result.scenario.name,
        "seed": result.seed,
        "first_trial": result.first_trial,
        "trials": result.trials,
        "complete": result.complete,
        "message": result.message,
        "units": {m.name: m.unit for m in SUMMARY_METRICS},
        "metrics": to_json_data(metrics),
        "non_finite": non_finite,
        "trial_metrics": to_json_data(result.trial_metrics),
        "analysis": to_json_data(analysis.to_dict()),
    }


def _dataset(result: Result, toml_text: str) -> xr.Dataset:
    """:meth:`Result.to_xarray` with what :func:`load_result` needs to rebuild the result."""
    ds = result.to_xarray()
    ds.attrs.update(
        scenario=toml_text,
        encircle_version=__version__,
        seed=_attr_int(result.seed),
        trials=result.trials,
        message=result.message,
        conventions="time in s, vehicles numbered 1..N as in the paper",
        record=str(result.record),
    )
    if result.summary is not None and result.has_signals:
        # record=K: the per-trial metrics were computed on every step, keep them.
        for name, values in result.summary.items():
            ds[f"{_EVERY_STEP}{name}"] = (("metric_trial",), np.asarray(values))
    if result.has_signals:
        # The signals do not show the safety filter's counts: keep those the run holds (a
        # metrics-only dataset has them among its per-trial metrics already).
        for name, values in (result.counts or {}).items():
            ds[f"{_COUNT}{name}"] = (("metric_trial",), np.asarray(values, dtype=float))
            metric = METRICS[name]
            ds[f"{_COUNT}{name}"].attrs.update(units=metric.unit, long_name=metric.long_name)
    return ds


def _write_csv(ds: xr.Dataset, first_trial: int, path: Path) -> Path:
    # One row per (trial, time, vehicle): the per-trial metrics and counts stay in result.nc.
    per_trial = [v for v in ds.data_vars if "metric_trial" in ds[v].dims]
    frame = ds.drop_vars(per_trial).to_dataframe().reset_index()
    if "trial" not in frame.columns:
        frame.insert(0, "trial", first_trial)
    lead = ["trial", "time", "vehicle"]
    frame = frame[lead + [c for c in frame.columns if c not in lead]]

    def write(stream: BinaryIO) -> None:
        text = io.TextIOWrapper(stream, encoding="utf-8", newline="")
        frame.to_csv(text, index=False)
        text.flush()
        text.detach()

    return atomic_write(path, write)


def _write_mat(result: Result, toml_text: str, path: Path) -> Path:
    from scipy.io import savemat

    names = (*VEHICLE_VARS, *result.estimate_vars, *ERROR_VARS)
    arrays: dict[str, Any] = {name: result[name] for name in names}
    extra = ESTIMATE_TARGET_VARS if result.estimate_vars else ()
    arrays.update({name: result.data[name] for name in (*TARGET_VARS, *extra)})
    arrays.update(
        time=result.time,
        vehicle=np.arange(1, result.scenario.vehicles.count + 1),
        trial=result.trial_numbers,
        # MATLAB integers stop at 64 bits; a larger seed goes as a double.
        seed=float(result.seed) if result.seed >= 2**63 else np.int64(result.seed),
        first_trial=np.int64(result.first_trial),
        complete=np.int64(result.complete),
        scenario=toml_text,
        encircle_version=__version__,
    )
    return atomic_write(
        # savemat writes to a file object too (its stub names paths only).
        path,
        lambda stream: savemat(stream, arrays, do_compression=True, oned_as="column"),  # type: ignore[arg-type]
    )


def _attr_int(value: int) -> int | str:
    # netCDF attributes hold at most 64-bit integers; larger seeds go as text.
    return value if -(2**63) <= value < 2**63 else str(value)


# ------------------------------------------------------------------- reading
def load_result(directory: str | Path) -> Result:
    """Read a result written by :func:`save_result` (or ``encircle run``).

    The scenario is rebuilt from the TOML stored in ``result.nc``; the arrays
    are those that were saved, so metrics and figures work on the loaded
    object as on the original.

    Parameters
    ----------
    directory : str or pathlib.Path
        The run folder, or its ``result.nc``.

    Raises
    ------
    ResultFileError
        No ``result.nc`` there, or one that is damaged, foreign (not written
        by encircle) or whose stored scenario is not valid; the message names
        the file.
    """
    path = Path(directory)
    file = path / NETCDF_FILE if path.is_dir() or path.suffix != ".nc" else path
    where = str(file)
    if not file.exists():
        raise ResultFileError(
            where, f"no such file; expected a run folder with {NETCDF_FILE} written by encircle"
        )
    return result_of_dataset(read_netcdf(file), where)


def result_of_dataset(ds: xr.Dataset, where: str) -> Result:
    """The :class:`Result` that the dataset of a ``result.nc`` describes, checked.

    The scenario is rebuilt from the TOML in ``ds.attrs["scenario"]`` and the
    arrays are checked against it (:func:`check_result`).

    Raises
    ------
    ResultFileError
        Naming ``where``: no stored scenario, an invalid one, a missing or
        malformed variable, or arrays that contradict the scenario.
    """
    if "scenario" not in ds.attrs:
        raise ResultFileError(where, "no stored scenario; expected a result written by encircle")
    try:
        scenario = load_scenario(parse_toml(str(ds.attrs["scenario"]), where))
    except ScenarioError as exc:
        raise ResultFileError(where, f"the stored scenario is not valid ({exc})") from None
    try:
        result = _result_of(ds, scenario)
    except (KeyError, ValueError, TypeError, IndexError) as exc:
        raise ResultFileError(
            where, f"missing or malformed {shown(exc)}; expected a result written by encircle"
        ) from None
    check_result(result, where)
    return result


def read_netcdf(file: str | Path) -> xr.Dataset:
    """The netCDF file ``file`` read whole into memory (h5netcdf).

    Only a regular file of at most :func:`~encircle.plan.memory_limit` bytes is
    opened (:func:`encircle.files.check_regular`: never a FIFO, which HDF5 would
    wait on, nor a device). A damaged or foreign file is refused in one line; the
    half-opened file that h5netcdf leaves behind then is closed here, so its failing
    ``close`` prints nothing ("Exception ignored ...") when it is collected.

    Raises
    ------
    ResultFileError
        Naming the file: not a regular file, too large, damaged or foreign.
    """
    import xarray as xr

    where = str(file)
    try:
        check_regular(file, memory_limit())
    except OSError as exc:
        raise ResultFileError(where, f"cannot read it: {exc.strerror or exc}") from None
    hook = sys.unraisablehook
    # A file h5netcdf failed to open raises again from its __del__ (its close finds
    # attributes that were never set): that noise is dropped while the half-opened
    # file is collected, here, instead of printed at some later point.
    sys.unraisablehook = lambda _: None
    try:
        try:
            with xr.open_dataset(file, engine="h5netcdf") as opened:
                return opened.load()
        except Exception as exc:  # HDF5 and its decoders raise many types on damage
            reason = " ".join(str(exc).split())[:200] or type(exc).__name__
        gc.collect()  # only after a failure: the exception and its frames are gone
    finally:
        sys.unraisablehook = hook
    raise ResultFileError(where, f"cannot read it as netCDF, damaged or foreign ({reason})")


#: Round-off allowed between a stored time and the run's grid, relative.
_TIME_TOLERANCE = 1e-9


def check_result(result: Result, where: str) -> None:
    """Refuse a result whose arrays contradict its stored scenario and record kind.

    What :func:`load_result` read is drawn and analysed with the scenario's
    numbers (its vehicle count, time step, duration, changing team), so they must
    agree with the arrays: every vehicle array of shape (trials, n_t, N) with the
    scenario's N, every target array (n_t,), all of them numbers; the times finite,
    starting at 0 and increasing on the scenario's step grid, every step for
    ``record = "full"``, every K-th for ``K``, evenly for ``"metrics"``; none
    after the duration, and a result marked complete reaching its end.

    Raises
    ------
    ResultFileError
        Naming ``where`` and the first disagreement found.
    """
    sc = result.scenario
    time = np.asarray(result.time)

    def bad(what: str) -> ResultFileError:
        return ResultFileError(where, f"{what}; expected a result written by encircle")

    if time.ndim != 1 or time.size == 0 or time.dtype.kind != "f":
        raise bad(f"got a time of shape {time.shape} and type {time.dtype}")
    if not np.isfinite(time).all():
        raise bad("got a non-finite time")
    if time.size > 1 and not (np.diff(time) > 0).all():
        raise bad("got times that do not increase")
    grid = time_grid(sc)
    dt, n_steps = grid.dt, grid.n_steps
    steps = time / dt
    if time[0] != 0 or not np.allclose(steps, np.rint(steps), rtol=0, atol=_TIME_TOLERANCE * 1e3):
        raise bad(f"got times off the run's grid of dt = {dt:g} s from 0")
    stride = int(np.rint(steps[1])) if time.size > 1 else 1
    expected_stride = {"full": 1, "metrics": stride}.get(str(result.record), result.record)
    if stride != expected_stride:
        raise bad(
            f"got times {stride} step(s) of dt = {dt:g} s apart with record = "
            f"{result.record!r}, expected {expected_stride}"
        )
    if not np.allclose(time, stride * dt * np.arange(time.size), rtol=_TIME_TOLERANCE, atol=0):
        raise bad(f"got times unevenly spaced on the run's grid of dt = {dt:g} s")
    last = (time.size - 1) * stride
    if last > n_steps:
        raise bad(f"got times up to {time[-1]:g} s, after the duration {sc.duration:g} s")
    if result.complete and last + stride <= n_steps:
        raise bad(f"got a complete run that ends at {time[-1]:g} s of {sc.duration:g} s")
    n_t, n = time.size, sc.vehicles.count
    shapes: dict[str, tuple[int, ...]] = {name: (n_t,) for name in TARGET_VARS}
    if result.has_signals:
        shape = (result.trials, n_t, n)
        shapes.update({name: shape for name in (*VEHICLE_VARS, *result.estimate_vars)})
    for name, want in shapes.items():
        arr = np.asarray(result.data[name])
        if arr.shape != want or arr.dtype.kind not in "fiu":
            raise bad(
                f"got {name} of shape {arr.shape} and type {arr.dtype}, expected {want} of "
                f"numbers ({n} vehicles, {n_t} times, as the stored scenario says)"
            )
    for name, values in (result.quantiles or {}).items():
        if np.shape(values)[1:] != (n_t,):
            raise bad(f"got quantile_{name} of shape {np.shape(values)}, expected (..., {n_t})")


def _result_of(ds: xr.Dataset, scenario: Any) -> Result:
    """The :class:`Result` that ``ds`` (as :func:`_dataset` wrote it) describes."""
    attrs = ds.attrs
    data = {name: np.asarray(ds[name].values) for name in TARGET_VARS}
    extra: dict[str, Any] = {}
    if "x" not in ds.data_vars:
        # A record="metrics" result: per-trial metrics and ensemble percentiles only.
        extra["record"] = "metrics"
        extra["trial_count"] = int(ds.sizes["trial"])
        summary = {
            str(v): np.asarray(ds[v].values) for v in ds.data_vars if ds[v].dims == ("trial",)
        }
        extra["counts"] = {name: summary.pop(name) for name in COUNT_NAMES if name in summary}
        extra["summary"] = summary
        extra["quantiles"] = {
            str(v)[len(_QUANTILE) :]: np.asarray(ds[v].transpose("quantile", "time").values)
            for v in ds.data_vars
            if str(v).startswith(_QUANTILE)
        }
    else:
        multi = "trial" in ds.dims
        dims = (*(("trial",) if multi else ()), "time", "vehicle")
        held = ESTIMATE_VARS if ESTIMATE_VARS[0] in ds.data_vars else ()
        for name in (*VEHICLE_VARS, *held):
            arr = np.asarray(ds[name].transpose(*dims))
            data[name] = arr if multi else arr[None]
        for name in ESTIMATE_TARGET_VARS if held else ():
            data[name] = np.asarray(ds[name].values)
        # record=K: the per-trial metrics computed on every step, when they were stored.
        every = {
            str(v)[len(_EVERY_STEP) :]: np.asarray(ds[v].values)
            for v in ds.data_vars
            if str(v).startswith(_EVERY_STEP)
        }
        record = str(attrs.get("record", "full"))
        extra["record"] = int(record) if record.isdigit() else record
        extra["summary"] = every or None
        extra["counts"] = {
            name: np.asarray(ds[f"{_COUNT}{name}"].values)
            for name in COUNT_NAMES
            if f"{_COUNT}{name}" in ds.data_vars
        }
    return Result(
        scenario=scenario,
        seed=int(attrs["seed"]),
        first_trial=int(attrs["first_trial"]),
        time=np.asarray(ds["time"].values),
        data=data,
        complete=bool(int(attrs["complete"])),
        message=str(attrs.get("message", "")),
        **extra,
    )
