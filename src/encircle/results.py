"""Simulation results: the recorded signals, the C1-C3 metrics and the xarray view.

A :class:`Result` holds what a run recorded. It knows the metric registry
(:mod:`encircle.metrics`) and the array layouts (:mod:`encircle.layout`);
writing it to a run folder and reading it back is :mod:`encircle.io`.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from typing import TYPE_CHECKING, Any

import numpy as np

from .errors import NotRecordedError
from .layout import (
    ERROR_VARS,
    ESTIMATE_TARGET_VARS,
    ESTIMATE_VARS,
    TARGET_VARS,
    UNITS,
    VEHICLE_VARS,
)
from .metrics import (
    METRICS,
    QUANTILES,
    body_metrics,
    filter_window,
    objective_errors,
    summary_metrics,
)

if TYPE_CHECKING:
    import xarray as xr

    from .plan import RunSetup
    from .scenario import Scenario

__all__ = ["COUNT_NAMES", "Result"]

#: The per-trial counts a run keeps beside its signals (:attr:`Result.counts`): the
#: safety filter's infeasible solves and deadlocks, the redraws of safe starts.
COUNT_NAMES = ("safety_infeasible", "safety_deadlocks", "start_redraws")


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
        shape (n_t,); see :data:`encircle.layout.UNITS`.
    complete : bool
        False when the run stopped early (see :class:`~encircle.NumericalError`).
    message : str
        Why the run stopped early; empty when it completed.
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
    counts : dict of numpy.ndarray, optional
        Per-trial counts of the run that the signals do not show (the safety
        filter's infeasible solves and deadlocks, the redraws of safe starts), each
        (trials,); NaN in the metrics when absent.
    setup : RunSetup, optional
        The run's operators and stability numbers, handed to the analysis
        that saving writes (:func:`encircle.io.save_result`); None for a
        result read from a file.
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
    counts: dict[str, np.ndarray] | None = None
    setup: RunSetup | None = None

    @property
    def trials(self) -> int:
        """Number of trials held."""
        if "x" in self.data:
            return int(self.data["x"].shape[0])
        if self.trial_count is not None:
            return self.trial_count
        return int(next(iter(self.summary.values())).shape[0]) if self.summary else 0

    @property
    def has_signals(self) -> bool:
        """Whether the vehicle signals were kept (``record="full"`` or ``K``)."""
        return "x" in self.data

    def require_signals(self, what: str) -> None:
        """Refuse, in a sentence, a request for signals that a metrics-only run did not keep.

        Raises
        ------
        NotRecordedError
            When :attr:`has_signals` is false; the message names ``what``.
        """
        if not self.has_signals:
            raise NotRecordedError(
                f"{what}: this result kept only metrics (record={self.record!r}), so it has "
                "no vehicle signals; expected a run with record='full' or an integer K"
            )

    @property
    def estimate_vars(self) -> tuple[str, ...]:
        """The leaders' target estimates this result holds (:data:`~encircle.layout.ESTIMATE_VARS`,
        recorded with ``filter.target_velocity = "estimated"``), or ``()``."""
        return ESTIMATE_VARS if ESTIMATE_VARS[0] in self.data else ()

    def __getitem__(self, name: str) -> np.ndarray:
        if name in (*VEHICLE_VARS, *ERROR_VARS):
            self.require_signals(name)
        if name in ERROR_VARS:
            return self.errors[name]
        if name not in self.data:
            known = ", ".join((*VEHICLE_VARS, *self.estimate_vars, *ERROR_VARS, *TARGET_VARS))
            raise NotRecordedError(
                f"{name!r} is not a variable of a result; expected one of {known}"
            )
        return self.data[name]

    @cached_property
    def errors(self) -> dict[str, np.ndarray]:
        """C1-C3 error signals, each of shape (trials, n_t, N)."""
        self.require_signals("errors")
        errors = objective_errors(
            self.data["x_vv"],
            self.data["y_vv"],
            self.data["theta"],
            self.data["x_vobj"],
            self.data["y_vobj"],
            self.data["target_theta"],
            self.scenario.formation.radius,
            self.scenario.angles,
        )
        return dict(zip(ERROR_VARS, errors, strict=True))

    @cached_property
    def trial_metrics(self) -> dict[str, np.ndarray]:
        """Per-trial metrics, each of shape (trials,); NaN where a metric is undefined.

        Computed on every step of the run when the run kept them
        (``record="metrics"`` or ``K``), else from the recorded signals.
        """
        if self.summary is not None:
            return {**self.summary, **self._counts()}
        e = self.errors
        out = summary_metrics(
            self.time,
            e["err_radius"],
            e["err_spacing"],
            e["err_heading"],
            self.scenario.formation.radius,
        )
        if self.scenario.filter.enabled:
            out["filter_rmse"] = self.leader_rms_error("filter_x", "filter_y")
        else:
            out["filter_rmse"] = np.full(self.trials, np.nan)
        if self.estimate_vars:
            out["target_velocity_rmse"] = self.leader_rms_error(
                "est_vx", "est_vy", reference=ESTIMATE_TARGET_VARS
            )
        else:
            out["target_velocity_rmse"] = np.full(self.trials, np.nan)
        out.update(
            body_metrics(
                self.data["x"],
                self.data["y"],
                self.data["target_x"],
                self.data["target_y"],
                self.scenario.safety.robot_radius,
            )
        )
        out.update(self._counts())
        return out

    def _counts(self) -> dict[str, np.ndarray]:
        """The run's counts (:attr:`counts`), NaN for a count the result does not hold."""
        counts = self.counts or {}
        # With the filter off there is nothing to count: zeros, also for a result that
        # does not hold them.
        known = 0.0 if not self.scenario.safety.enabled else np.nan
        return {
            name: np.asarray(counts.get(name, np.full(self.trials, known)), dtype=float)
            for name in COUNT_NAMES
        }

    def leader_rms_error(
        self, x: str, y: str, reference: tuple[str, str] = ("target_x", "target_y")
    ) -> np.ndarray:
        r"""RMS over the leaders and the filter window of a leader estimate minus the target, m.

        :math:`\sqrt{\operatorname{mean}_{i \in \text{leaders},\, t_k \in W}
        \|(x_i(t_k), y_i(t_k)) - r_{obj}(t_k)\|^2}` per trial, with W the window
        of :func:`encircle.metrics.filter_window`. With ``"filter_x", "filter_y"``
        this is the ``filter_rmse`` metric; with ``"meas_x", "meas_y"`` the error
        of the raw measurements (32); with ``"est_vx", "est_vy"`` and ``reference =
        ("target_vx", "target_vy")`` the ``target_velocity_rmse`` metric (m/s).

        Parameters
        ----------
        x, y : str
            Names of two vehicle variables, m.
        reference : (str, str)
            The two target variables they are compared with.

        Returns
        -------
        numpy.ndarray, shape (trials,)
        """
        leaders = np.asarray(self.scenario.network.leaders) - 1
        half = filter_window(self.time)
        dx = self[x][:, half][:, :, leaders] - self.data[reference[0]][half, None]
        dy = self[y][:, half][:, :, leaders] - self.data[reference[1]][half, None]
        return np.sqrt(np.mean(dx**2 + dy**2, axis=(1, 2)))

    @cached_property
    def error_quantiles(self) -> dict[str, np.ndarray]:
        """Ensemble percentiles over trials of the worst vehicle's |C1|, |C2|, |C3|.

        ``out["err_radius"][q, k]`` is the :data:`~encircle.metrics.QUANTILES`
        ``[q]`` quantile over trials of :math:`\\max_i |e^{rad}_i(t_k)|` at
        ``time[k]`` (linear interpolation); likewise ``err_spacing`` and
        ``err_heading``. Each array has shape (len(QUANTILES), n_t).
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

        Keys and units are those of :data:`encircle.metrics.SUMMARY_METRICS`:
        ``final_max_abs_err_radius`` (m), ``final_max_abs_err_spacing``
        (rad), ``final_max_abs_err_heading`` (rad), ``settling_time_radius``
        (s, ``None`` if never settled) and ``filter_rmse`` (m, ``None`` when
        the filter is off).
        """
        out: dict[str, float | None] = {}
        for name, values in self.trial_metrics.items():
            never = name == "settling_time_radius" and bool(np.isnan(values).any())
            if never or np.all(np.isnan(values)):
                out[name] = None
            elif name in METRICS and METRICS[name].worst == "min":
                out[name] = float(np.nanmin(values))
            else:
                out[name] = float(np.nanmax(values))
        return out

    def to_xarray(self) -> xr.Dataset:
        """The result as an :class:`xarray.Dataset` with units in attributes.

        Dims are ``time`` and ``vehicle`` (1..N), with a leading ``trial``
        when there is more than one trial. A metrics-only result gives the
        per-trial metrics (dim ``trial``) and the ensemble percentiles (dims
        ``quantile``, ``time``) instead of the signals.
        """
        import xarray as xr

        if not self.has_signals:
            return self._summary_xarray()
        n = self.scenario.vehicles.count
        single = self.trials == 1
        coords: dict[str, Any] = {"time": self.time, "vehicle": np.arange(1, n + 1)}
        if not single:
            coords["trial"] = self.trial_numbers
        variables: dict[str, Any] = {}
        vdims = ("time", "vehicle") if single else ("trial", "time", "vehicle")
        for name in (*VEHICLE_VARS, *self.estimate_vars, *ERROR_VARS):
            arr = self[name]
            variables[name] = (vdims, arr[0] if single else arr)
        extra = ESTIMATE_TARGET_VARS if self.estimate_vars else ()
        for name in (*TARGET_VARS, *extra):
            variables[name] = (("time",), self.data[name])
        return self._labelled(xr.Dataset(variables, coords=coords))

    @property
    def trial_numbers(self) -> np.ndarray:
        """Indices of the trials held, shape (trials,)."""
        return np.arange(self.first_trial, self.first_trial + self.trials)

    def _summary_xarray(self) -> xr.Dataset:
        """Dataset of a metrics-only result: metrics per trial, percentiles over time."""
        import xarray as xr

        coords: dict[str, Any] = {
            "time": self.time,
            "trial": self.trial_numbers,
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
            name = str(var)
            if name in UNITS:
                unit, meaning = UNITS[name]
            else:
                unit, meaning = METRICS[name].unit, METRICS[name].long_name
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
