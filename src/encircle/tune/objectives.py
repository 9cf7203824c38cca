r"""What a tune optimises: metrics of the registry over a candidate's Monte Carlo trials.

An objective is a metric of :data:`encircle.metrics.METRICS` (a summary metric
or ``control_effort``) and an aggregation over the N trials, written
``METRIC[:AGG]``:

``worst`` (default)
    The worst trial: the largest value, or the smallest for a metric whose
    registry entry says its worst end is the minimum (``min_separation``,
    ``min_target_distance``), which is then maximised.
``mean``, ``median``
    Over the trials.
``qP`` (``q0.9``)
    The P-quantile of the bad side: P of the trials are at least this good.

``loop_radius`` and ``filter_radius`` are the analysis' spectral radii
(:data:`ANALYSIS_METRICS`), the same for every trial: a tune of them alone runs no
simulation. A trial whose C1 error never settles counts as the run's duration for
``settling_time_radius``; a diverged trial makes the candidate's objective the
worst possible (infinite). Every candidate runs the same trials (trial i of the
root seed, :func:`encircle.plan.trial_rng`): common random numbers, so the
difference between two candidates is their parameters', not their draws'.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..errors import InputError, NumericalError
from ..metrics import EFFORT_METRICS, METRICS, SUMMARY_METRICS, control_effort
from ..scenario import load_scenario
from ..scenario.messages import did_you_mean
from ..simulate import simulate
from ..sweep.execute import run_task

__all__ = ["ANALYSIS_METRICS", "OBJECTIVE_METRICS", "Objective", "evaluate", "parse_objectives"]

#: Objectives the analysis gives without simulating: the spectral radius of the sampled
#: loop or filter (sampled mode; the step's fraction of the RK4 limit in exact mode), the
#: per-tick contraction of the slowest mode (:mod:`encircle.tune.space`).
ANALYSIS_METRICS = ("loop_radius", "filter_radius")
#: The metrics an objective may name.
OBJECTIVE_METRICS = (*(m.name for m in (*SUMMARY_METRICS, *EFFORT_METRICS)), *ANALYSIS_METRICS)
#: Recorded instants a run keeps to compute the control effort (at most).
EFFORT_SAMPLES = 500
_AGGREGATIONS = ("worst", "mean", "median")


@dataclass(frozen=True)
class Objective:
    """One objective: a metric and its aggregation over trials.

    Attributes
    ----------
    metric : str
        A name of :data:`OBJECTIVE_METRICS`.
    aggregate : str
        ``"worst"``, ``"mean"``, ``"median"`` or ``"qP"`` with 0 < P < 1.
    """

    metric: str
    aggregate: str = "worst"

    @property
    def name(self) -> str:
        return f"{self.metric}:{self.aggregate}"

    @property
    def maximize(self) -> bool:
        """Whether larger is better (a metric whose worst end is its minimum)."""
        return self.metric in METRICS and METRICS[self.metric].worst == "min"

    @property
    def unit(self) -> str:
        return METRICS[self.metric].unit if self.metric in METRICS else "1"

    @property
    def simulated(self) -> bool:
        """Whether the objective needs the candidate's Monte Carlo trials."""
        return self.metric not in ANALYSIS_METRICS

    def per_trial(self, values: np.ndarray, duration: float) -> np.ndarray:
        """The trials' values as the objective reads them (a never-settled trial: duration)."""
        v = np.asarray(values, dtype=float)
        if self.metric == "settling_time_radius":
            v = np.where(np.isnan(v), duration, v)
        return v

    def value(self, values: np.ndarray, duration: float) -> float:
        """The aggregate of one candidate's trials (``inf`` or ``-inf`` when one has no value)."""
        v = self.per_trial(values, duration)
        if v.size == 0 or np.isnan(v).any():
            return -math.inf if self.maximize else math.inf
        return aggregate(v, self.aggregate, self.maximize)


def aggregate(v: np.ndarray, how: str, maximize: bool) -> float:
    """``how`` (see :class:`Objective`) of the values ``v`` (no NaN)."""
    if how == "worst":
        return float(v.min() if maximize else v.max())
    if how == "mean":
        return float(v.mean())
    if how == "median":
        return float(np.median(v))
    p = float(how[1:])
    return float(np.quantile(v, 1.0 - p if maximize else p))


def _objective(text: str) -> Objective:
    metric, _, how = str(text).strip().partition(":")
    metric = metric.strip()
    how = how.strip() or "worst"
    if metric not in OBJECTIVE_METRICS:
        hint = did_you_mean(metric, OBJECTIVE_METRICS, cutoff=0.5) or ";"
        raise InputError(
            "objective",
            f"got unknown metric {metric!r}{hint} expected one of {', '.join(OBJECTIVE_METRICS)}",
        )
    if how not in _AGGREGATIONS:
        ok = how.startswith("q")
        try:
            p = float(how[1:]) if ok else math.nan
        except ValueError:
            p = math.nan
        if not 0.0 < p < 1.0:
            raise InputError(
                "objective",
                f"got aggregation {how!r} for {metric}, expected worst, mean, median or qP "
                "with 0 < P < 1 (e.g. q0.9)",
            )
    return Objective(metric, how)


def parse_objectives(objectives: Sequence[str] | str | None) -> tuple[Objective, ...]:
    """Objectives from ``METRIC[:AGG]`` texts (a comma-separated text or a list).

    Default: the worst trial's C1 settling time.
    """
    if objectives is None:
        return (Objective("settling_time_radius"),)
    texts = objectives.split(",") if isinstance(objectives, str) else list(objectives)
    out = tuple(_objective(t) for t in texts if str(t).strip())
    if not out:
        raise InputError("objective", "got no objective, expected at least one METRIC[:AGG]")
    names = [o.metric for o in out]
    for name in names:
        if names.count(name) > 1:
            raise InputError("objective", f"got {name!r} twice, expected each metric once")
    return out


def evaluate(
    scenario: Mapping[str, Any], seed: int, trials: int, effort: bool
) -> dict[str, np.ndarray]:
    """Run one candidate's N trials (the compiled Monte Carlo batch); their per-trial metrics.

    This is what a Dask worker executes. Without ``effort`` it is a sweep's
    task (:func:`encircle.sweep.run_task`: ``record="metrics"``, a diverging
    trial rerun alone and marked). With it, the run keeps every K-th step
    (at most :data:`EFFORT_SAMPLES` instants) to add ``control_effort``; a
    batch that diverges then falls back to the metrics-only task with NaN effort.

    Returns
    -------
    dict of numpy.ndarray, each of shape (trials,)
        The summary metrics, ``diverged``, ``divergence_time`` and, with
        ``effort``, ``control_effort``.
    """
    if not effort:
        return run_task(scenario, seed, 0, trials)
    sc = load_scenario(scenario)
    steps = max(1, round(sc.duration / sc.dt))
    every = max(1, steps // EFFORT_SAMPLES)
    try:
        res = simulate(sc, trials=trials, seed=seed, record=every)
    except NumericalError:
        out = run_task(scenario, seed, 0, trials)
        out["control_effort"] = np.full(trials, np.nan)
        return out
    out = {m.name: np.asarray(res.trial_metrics[m.name], dtype=float) for m in SUMMARY_METRICS}
    out["diverged"] = np.zeros(trials, dtype=bool)
    out["divergence_time"] = np.full(trials, np.nan)
    u_x = np.asarray(res["u_x"], dtype=float)
    u_y = np.asarray(res["u_y"], dtype=float)
    out["control_effort"] = control_effort(u_x, u_y)
    return out
