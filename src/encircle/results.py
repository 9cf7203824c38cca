"""Simulation results: recorded signals, C1-C3 metrics and the xarray view."""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from .errors import ScenarioError
from .layout import TARGET_VARS, UNITS, VEHICLE_VARS
from .metrics import QUANTILES, objective_errors, summary_metrics

if TYPE_CHECKING:
    import xarray as xr

    from .scenario import Scenario

__all__ = ["METRIC_UNITS", "QUANTILES", "UNITS", "Result", "load_result"]


#: Units of the summary metrics (:attr:`Result.metrics`).
METRIC_UNITS: dict[str, str] = {
    "final_max_abs_err_radius": "m",
    "final_max_abs_err_spacing": "rad",
    "final_max_abs_err_heading": "rad",
    "settling_time_radius": "s",
    "filter_rmse": "m",
}

#: File names written by :meth:`Result.save`.
NETCDF_FILE = "result.nc"
METRICS_FILE = "metrics.json"
SCENARIO_FILE = "scenario.toml"
CSV_FILE = "result.csv"
MAT_FILE = "result.mat"

#: Units of the per-trial metrics and ensemble percentiles (record="metrics").
SUMMARY_UNITS: dict[str, tuple[str, str]] = {
    "final_max_abs_err_radius": ("m", "largest over vehicles of the final-window mean |C1|"),
    "final_max_abs_err_spacing": ("rad", "largest over vehicles of the final-window mean |C2|"),
    "final_max_abs_err_heading": ("rad", "largest over vehicles of the final-window mean |C3|"),
    "settling_time_radius": ("s", "time from which every |C1| <= 5% of xi; NaN if never"),
    "filter_rmse": ("m", "RMS filter error over leaders, second half of the run"),
    "quantile_err_radius": ("m", "ensemble percentiles over trials of max_i |C1|"),
    "quantile_err_spacing": ("rad", "ensemble percentiles over trials of max_i |C2|"),
    "quantile_err_heading": ("rad", "ensemble percentiles over trials of max_i |C3|"),
}


@dataclass(eq=False)
class Result:
    """What a run recorded.

    Attributes
    ----------
    scenario : Scenario
        The resolved scenario that produced it.
    seed : int
        Root seed; trial ``i`` drew from ``SeedSequence(seed, spawn_key=(i,))``.
    first_trial : int
        Index of the first trial held here.
    time : numpy.ndarray, shape (n_t,)
        Record times, s.
    data : dict of numpy.ndarray
        Vehicle variables of shape (trials, n_t, N) and target variables of
        shape (n_t,); see :data:`UNITS`.
    complete : bool
        False when the run stopped early (see :class:`~encircle.NumericalError`).
    record : {"full", "metrics"} or int
        What was kept (see :func:`~encircle.simulate`): with ``"metrics"``,
        ``data`` holds only the target variables and :attr:`time` is the grid
        of the ensemble percentiles; with ``K``, every K-th step.
    summary : dict of numpy.ndarray, optional
        Per-trial metrics computed during the run on every step; when
        present, :attr:`trial_metrics` returns them.
    quantiles : dict of numpy.ndarray, optional
        Ensemble percentiles computed during the run, each (len(QUANTILES), n_t).
    trial_count : int, optional
        Number of trials when no vehicle variable is kept.
    """

    scenario: Scenario
    seed: int
    first_trial: int
    time: np.ndarray
    data: dict[str, np.ndarray]
    complete: bool = True
    message: str = ""
    record: str | int = "full"
    summary: dict[str, np.ndarray] | None = None
    quantiles: dict[str, np.ndarray] | None = None
    trial_count: int | None = None

    @property
    def trials(self) -> int:
        """Number of trials held."""
        if "x" in self.data:
            return int(self.data["x"].shape[0])
        if self.trial_count is not None:
            return self.trial_count
        return int(next(iter(self.summary.values())).shape[0]) if self.summary else 0

    def _require_vehicles(self, name: str) -> None:
        if "x" not in self.data:
            raise KeyError(
                f"{name}: this result kept only metrics (record={self.record!r}); "
                "expected a run with record='full' or an integer K"
            )

    def __getitem__(self, name: str) -> np.ndarray:
        if name in ("err_radius", "err_spacing", "err_heading"):
            return self.errors[name]
        if name in VEHICLE_VARS:
            self._require_vehicles(name)
        return self.data[name]

    @cached_property
    def errors(self) -> dict[str, np.ndarray]:
        """C1-C3 error signals, each of shape (trials, n_t, N)."""
        self._require_vehicles("errors")
        rad, sp_, hd = objective_errors(
            self.data["x_vv"],
            self.data["y_vv"],
            self.data["theta"],
            self.data["x_vobj"],
            self.data["y_vobj"],
            self.data["target_theta"],
            self.scenario.formation.radius,
            self.scenario.angles,
        )
        return {"err_radius": rad, "err_spacing": sp_, "err_heading": hd}

    @cached_property
    def trial_metrics(self) -> dict[str, np.ndarray]:
        """Per-trial metrics, each of shape (trials,); NaN where a metric is undefined.

        Computed on every step of the run when the run kept them
        (``record="metrics"`` or ``K``), else from the recorded signals.
        """
        if self.summary is not None:
            return dict(self.summary)
        e = self.errors
        out = summary_metrics(
            self.time,
            e["err_radius"],
            e["err_spacing"],
            e["err_heading"],
            self.scenario.formation.radius,
        )
        out["filter_rmse"] = self._filter_rmse()
        return out

    def _filter_rmse(self) -> np.ndarray:
        """RMS over leaders and the second half of the run of filter minus truth, m."""
        if not self.scenario.filter.enabled:
            return np.full(self.trials, np.nan)
        leaders = np.asarray(self.scenario.network.leaders) - 1
        half = self.time >= self.time[0] + 0.5 * (self.time[-1] - self.time[0])
        dx = self.data["filter_x"][:, half][:, :, leaders] - self.data["target_x"][half, None]
        dy = self.data["filter_y"][:, half][:, :, leaders] - self.data["target_y"][half, None]
        return np.sqrt(np.mean(dx**2 + dy**2, axis=(1, 2)))

    @cached_property
    def error_quantiles(self) -> dict[str, np.ndarray]:
        """Ensemble percentiles over trials of the worst vehicle's |C1|, |C2|, |C3|.

        ``out["err_radius"][q, k]`` is the :data:`QUANTILES` ``[q]`` quantile
        over trials of :math:`\\max_i |e^{rad}_i(t_k)|` at ``time[k]``
        (linear interpolation); likewise ``err_spacing`` and ``err_heading``.
        Each array has shape (len(QUANTILES), n_t).
        """
        if self.quantiles is not None:
            return dict(self.quantiles)
        return {
            name: np.quantile(np.abs(err).max(axis=2), QUANTILES, axis=0)
            for name, err in self.errors.items()
        }

    @property
    def metrics(self) -> dict[str, float | None]:
        """Summary metrics; with several trials, the worst case over trials.

        Keys: ``final_max_abs_err_radius`` (m), ``final_max_abs_err_spacing``
        (rad), ``final_max_abs_err_heading`` (rad), ``settling_time_radius``
        (s, ``None`` if never settled) and ``filter_rmse`` (m, ``None`` when
        the filter is off).
        """
        out: dict[str, float | None] = {}
        for name, values in self.trial_metrics.items():
            never = name == "settling_time_radius" and bool(np.isnan(values).any())
            if never or np.all(np.isnan(values)):
                out[name] = None
            else:
                out[name] = float(np.nanmax(values))
        return out

    def to_xarray(self) -> xr.Dataset:
        """The result as an :class:`xarray.Dataset` with units in attributes.

        Dims are ``time`` and ``vehicle`` (1..N), with a leading ``trial``
        when there is more than one trial.
        """
        import xarray as xr

        if "x" not in self.data:
            return self._summary_xarray()
        n = self.scenario.vehicles.count
        single = self.trials == 1
        coords: dict[str, Any] = {"time": self.time, "vehicle": np.arange(1, n + 1)}
        if not single:
            coords["trial"] = np.arange(self.first_trial, self.first_trial + self.trials)
        variables: dict[str, Any] = {}
        vdims = ("time", "vehicle") if single else ("trial", "time", "vehicle")
        for name in (*VEHICLE_VARS, "err_radius", "err_spacing", "err_heading"):
            arr = self[name]
            variables[name] = (vdims, arr[0] if single else arr)
        for name in TARGET_VARS:
            variables[name] = (("time",), self.data[name])
        return self._labelled(xr.Dataset(variables, coords=coords))

    # ------------------------------------------------------------------ files
    def save(self, directory: str | Path, *, csv: bool = False, mat: bool = False) -> list[Path]:
        """Write the result to ``directory`` (created if needed).

        Files: ``result.nc`` (netCDF4 through xarray and h5netcdf: every
        variable of :meth:`to_xarray` with its units, and as global attributes
        the resolved scenario as TOML, the encircle version, the seed, the
        first trial and whether the run completed), ``metrics.json`` (summary
        and per-trial metrics with units, plus the scenario analysis when
        ``encircle.analysis`` is installed) and ``scenario.toml`` (resolved).
        ``csv`` adds ``result.csv``, one row per (trial, time, vehicle) with a
        column per variable (target variables repeated on each vehicle's
        row); ``mat`` adds ``result.mat`` (MATLAB, arrays (trials, n_t, N)).

        Returns
        -------
        list of pathlib.Path
            The files written.
        """
        from . import __version__

        if (csv or mat) and "x" not in self.data:
            raise ScenarioError(
                "csv" if csv else "mat",
                f"a record={self.record!r} result keeps no signals to write as "
                f"{'CSV' if csv else 'MATLAB'}; expected a run with record='full' or K",
            )
        out = Path(directory)
        out.mkdir(parents=True, exist_ok=True)
        toml_text = self.scenario.to_toml()
        ds = self.to_xarray()
        ds.attrs.update(
            scenario=toml_text,
            encircle_version=__version__,
            seed=_attr_int(self.seed),
            trials=self.trials,
            message=self.message,
            conventions="time in s, vehicles numbered 1..N as in the paper",
            record=str(self.record),
        )
        if self.summary is not None and "x" in self.data:
            # record=K: the per-trial metrics were computed on every step, keep them.
            for name, values in self.summary.items():
                ds[f"every_step_{name}"] = (("metric_trial",), np.asarray(values))
        encoding = {str(v): {"compression": "gzip", "compression_opts": 4} for v in ds.data_vars}
        written = [out / NETCDF_FILE, out / METRICS_FILE, out / SCENARIO_FILE]
        ds.to_netcdf(written[0], engine="h5netcdf", encoding=encoding)
        written[1].write_text(
            json.dumps(self.metrics_document(), indent=2, allow_nan=False) + "\n",
            encoding="utf-8",
        )
        written[2].write_text(toml_text, encoding="utf-8")
        if csv:
            frame = ds.to_dataframe().reset_index()
            if "trial" not in frame.columns:
                frame.insert(0, "trial", self.first_trial)
            lead = ["trial", "time", "vehicle"]
            frame = frame[lead + [c for c in frame.columns if c not in lead]]
            frame.to_csv(out / CSV_FILE, index=False)
            written.append(out / CSV_FILE)
        if mat:
            from scipy.io import savemat

            arrays: dict[str, Any] = {name: self[name] for name in _SAVED_VEHICLE_VARS}
            arrays.update({name: self.data[name] for name in TARGET_VARS})
            arrays.update(
                time=self.time,
                vehicle=np.arange(1, self.scenario.vehicles.count + 1),
                trial=np.arange(self.first_trial, self.first_trial + self.trials),
                seed=float(self.seed) if self.seed >= 2**63 else np.int64(self.seed),
                first_trial=np.int64(self.first_trial),
                complete=np.int64(self.complete),
                scenario=toml_text,
                encircle_version=__version__,
            )
            savemat(out / MAT_FILE, arrays, do_compression=True, oned_as="column")
            written.append(out / MAT_FILE)
        return written

    def metrics_document(self) -> dict[str, Any]:
        """What ``metrics.json`` holds: metrics, per-trial metrics, units, analysis."""
        return {
            "scenario": self.scenario.name,
            "seed": self.seed,
            "first_trial": self.first_trial,
            "trials": self.trials,
            "complete": self.complete,
            "message": self.message,
            "units": METRIC_UNITS,
            "metrics": self.metrics,
            "trial_metrics": {k: _jsonable(v) for k, v in self.trial_metrics.items()},
            "analysis": analysis_document(self.scenario),
        }

    def _summary_xarray(self) -> xr.Dataset:
        """Dataset of a metrics-only result: metrics per trial, percentiles over time."""
        import xarray as xr

        coords: dict[str, Any] = {
            "time": self.time,
            "trial": np.arange(self.first_trial, self.first_trial + self.trials),
            "quantile": np.asarray(QUANTILES),
        }
        variables: dict[str, Any] = {
            name: (("trial",), values) for name, values in self.trial_metrics.items()
        }
        for name, q in self.error_quantiles.items():
            variables[f"quantile_{name}"] = (("quantile", "time"), q)
        for name in TARGET_VARS:
            variables[name] = (("time",), self.data[name])
        ds = self._labelled(xr.Dataset(variables, coords=coords))
        ds.attrs["record"] = str(self.record)
        return ds

    def _labelled(self, ds: xr.Dataset) -> xr.Dataset:
        """Units and meanings on every variable, the run's identity as global attributes."""
        for var in ds.data_vars:
            unit, meaning = {**UNITS, **SUMMARY_UNITS}[str(var)]
            ds[var].attrs.update(units=unit, long_name=meaning)
        ds["time"].attrs.update(units="s", long_name="simulation time")
        ds.attrs.update(
            seed=self.seed,
            first_trial=self.first_trial,
            complete=int(self.complete),
            scenario_name=self.scenario.name,
        )
        return ds

    def __repr__(self) -> str:
        status = "complete" if self.complete else f"partial: {self.message}"
        span = f"{self.time[0]:g}..{self.time[-1]:g} s" if self.time.size else "empty"
        return (
            f"Result(scenario={self.scenario.name!r}, trials={self.trials}, "
            f"vehicles={self.scenario.vehicles.count}, time={span}, {status})"
        )


_SAVED_VEHICLE_VARS = (*VEHICLE_VARS, "err_radius", "err_spacing", "err_heading")


def _attr_int(value: int) -> int | str:
    # netCDF attributes hold at most 64-bit integers; larger seeds go as text.
    return value if -(2**63) <= value < 2**63 else str(value)


def _jsonable(value: Any) -> Any:
    """Plain JSON data: arrays to lists, NaN and infinities to ``None``, complex to [re, im]."""
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return _jsonable(value.tolist())
    if isinstance(value, np.generic):
        return _jsonable(value.item())
    if isinstance(value, complex):
        return [_jsonable(value.real), _jsonable(value.imag)]
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def analysis_document(scenario: Scenario) -> dict[str, Any]:
    """The JSON form of :func:`encircle.analyze` for the scenario (stored in metrics.json)."""
    from .analysis import analyze

    return _jsonable(analyze(scenario).to_dict())


def load_result(directory: str | Path) -> Result:
    """Read a result written by :meth:`Result.save`.

    The scenario is rebuilt from the TOML stored in ``result.nc``; the arrays
    are those that were saved, so metrics and figures work on the loaded
    object as on the original.

    Raises
    ------
    ScenarioError
        No readable ``result.nc`` in ``directory``, or its stored scenario is
        not valid.
    """
    import tomllib

    import xarray as xr

    from .scenario import Scenario

    path = Path(directory)
    file = path / NETCDF_FILE if path.is_dir() or path.suffix != ".nc" else path
    if not file.is_file():
        raise ScenarioError(
            "result", f"got {str(directory)!r}, expected a directory with {NETCDF_FILE}"
        )
    try:
        with xr.open_dataset(file, engine="h5netcdf") as opened:
            ds = opened.load()
    except (OSError, ValueError) as exc:
        raise ScenarioError("result", f"cannot read {file}: {exc}") from None
    attrs = ds.attrs
    if "scenario" not in attrs:
        raise ScenarioError("result", f"{file} has no stored scenario; not written by encircle")
    try:
        scenario = Scenario(**tomllib.loads(str(attrs["scenario"])))
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError("result", f"{file}: stored scenario is not TOML: {exc}") from None
    multi = "trial" in ds.dims
    data = {name: np.asarray(ds[name].values) for name in TARGET_VARS}
    extra: dict[str, Any] = {}
    if "x" not in ds.data_vars:
        # A record="metrics" result: per-trial metrics and ensemble percentiles only.
        extra["record"] = "metrics"
        extra["trial_count"] = int(ds.sizes["trial"])
        extra["summary"] = {
            str(v): np.asarray(ds[v].values) for v in ds.data_vars if ds[v].dims == ("trial",)
        }
        extra["quantiles"] = {
            str(v)[len("quantile_") :]: np.asarray(ds[v].transpose("quantile", "time").values)
            for v in ds.data_vars
            if str(v).startswith("quantile_")
        }
    else:
        for name in VEHICLE_VARS:
            dims = (*(("trial",) if multi else ()), "time", "vehicle")
            arr = np.asarray(ds[name].transpose(*dims))
            data[name] = arr if multi else arr[None]
        # record=K: the per-trial metrics computed on every step, when they were stored.
        every = {
            str(v)[len("every_step_") :]: np.asarray(ds[v].values)
            for v in ds.data_vars
            if str(v).startswith("every_step_")
        }
        record = str(attrs.get("record", "full"))
        extra["record"] = int(record) if record.isdigit() else record
        extra["summary"] = every or None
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
