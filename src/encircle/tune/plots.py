"""Figures of a tune: the objectives' history, the front with the original marked, importances.

Built from the study's Dataset (:func:`encircle.tune.outcome.study_dataset`) with
:class:`matplotlib.figure.Figure` (no pyplot state):

``history.png``
    Each objective against the candidate number: feasible candidates as dots,
    the best so far as a line, infeasible ones as crosses on the lower edge.
``pareto.png`` (two objectives or more)
    The first two objectives of the feasible candidates, the Pareto front
    joined, the original (the scenario's gains) and the best marked.
``landscape.png`` (one objective)
    The objective against each parameter, the original and the best marked.
``importances.png`` (two parameters or more)
    Optuna's PED-ANOVA importance of each parameter for each objective.
"""

from __future__ import annotations

import functools
import json
import math
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    import xarray as xr

__all__ = ["tune_figures"]


def _objectives(ds: xr.Dataset) -> list[str]:
    return [str(v) for v in ds.data_vars if str(v).startswith("objective_")]


def _label(ds: xr.Dataset, var: str) -> str:
    a = ds[var].attrs
    return f"{var.removeprefix('objective_')} ({a.get('aggregate', '')}), {a.get('units', '')}"


def _dominated(i: int, idx: np.ndarray, sx: np.ndarray, sy: np.ndarray) -> bool:
    """Whether point i is dominated by one of ``idx`` (both coordinates minimised)."""
    return any(sx[j] <= sx[i] and sy[j] <= sy[i] and (sx[j] < sx[i] or sy[j] < sy[i]) for j in idx)


def _value_of(k: int, sign: float, trial: Any) -> float:
    """Objective k of a trial, as one to minimise (PED-ANOVA looks at low values)."""
    return sign * float(trial.values[k])


def _save(fig: Any, path: Path) -> Path:
    fig.savefig(path, dpi=100)
    return path


def _marks(ax: Any, ds: xr.Dataset, x: np.ndarray, y: np.ndarray, best: int | None) -> None:
    labels = ds["label"].values
    for i in np.flatnonzero(labels == "original"):
        if np.isfinite(y[i]):
            ax.plot(x[i], y[i], "*", ms=16, color="tab:red", label="original (scenario's gains)")
    for i in np.flatnonzero(labels == "analytic"):
        if np.isfinite(y[i]):
            ax.plot(x[i], y[i], "D", ms=8, mfc="none", color="tab:green", label="analytic seed")
    if best is not None and np.isfinite(y[best]):
        ax.plot(x[best], y[best], "o", ms=14, mfc="none", mew=2, color="k", label="best")


def tune_figures(
    ds: xr.Dataset, out_dir: str | Path, best: int | None = None, study: Any = None
) -> list[Path]:
    """Write the figures of a study to ``out_dir``; return their paths.

    ``best`` is the position of the best candidate in ``ds``; ``study`` the Optuna
    study (for the importances; none without it).
    """
    from matplotlib.figure import Figure

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    objs = _objectives(ds)
    number = ds["candidate"].values
    feasible = ds["state"].values == "feasible"
    fig = Figure(figsize=(6.4, 2.6 * len(objs) + 0.6), layout="constrained")
    for k, var in enumerate(objs):
        ax = fig.add_subplot(len(objs), 1, k + 1)
        y = np.asarray(ds[var].values, dtype=float)
        ok = feasible & np.isfinite(y)
        ax.plot(number[ok], y[ok], ".", color="tab:blue", label="feasible")
        if ok.any():
            maximize = ds[var].attrs.get("direction") == "maximize"
            run = np.where(ok, y, -np.inf if maximize else np.inf)
            acc = np.maximum.accumulate(run) if maximize else np.minimum.accumulate(run)
            shown = np.isfinite(acc)
            ax.step(number[shown], acc[shown], where="post", color="k", lw=1, label="best so far")
            bottom = np.nanmin(y[ok])
        else:
            bottom = 0.0
        bad = ~feasible
        if bad.any():
            ax.plot(
                number[bad],
                np.full(bad.sum(), bottom),
                "x",
                color="tab:red",
                label="infeasible / diverged",
            )
        _marks(ax, ds, number, y, best)
        ax.set_ylabel(_label(ds, var), fontsize=8)
        ax.set_xlabel("candidate")
        ax.legend(fontsize=7, loc="upper right")
    fig.suptitle(f"tune of {ds.attrs.get('scenario', '')}: objective history", fontsize=10)
    paths.append(_save(fig, out / "history.png"))

    params = json.loads(ds.attrs.get("params", "[]"))
    if len(objs) >= 2:
        fig = Figure(figsize=(5.6, 4.4), layout="constrained")
        ax = fig.add_subplot()
        x = np.asarray(ds[objs[0]].values, dtype=float)
        y = np.asarray(ds[objs[1]].values, dtype=float)
        ok = feasible & np.isfinite(x) & np.isfinite(y)
        ax.plot(x[ok], y[ok], ".", color="tab:blue", alpha=0.6, label="feasible")
        sx = -x if ds[objs[0]].attrs.get("direction") == "maximize" else x
        sy = -y if ds[objs[1]].attrs.get("direction") == "maximize" else y
        idx = np.flatnonzero(ok)
        front = [int(i) for i in idx if not _dominated(int(i), idx, sx, sy)]
        front.sort(key=lambda i: x[i])
        ax.plot(x[front], y[front], "-o", color="tab:orange", ms=4, label="Pareto front")
        _marks(ax, ds, x, y, best)
        ax.set_xlabel(_label(ds, objs[0]), fontsize=8)
        ax.set_ylabel(_label(ds, objs[1]), fontsize=8)
        ax.legend(fontsize=7)
        ax.set_title("Pareto front (feasible candidates)", fontsize=10)
        paths.append(_save(fig, out / "pareto.png"))
    else:
        fig = Figure(figsize=(4.2 * len(params), 3.6), layout="constrained")
        y = np.asarray(ds[objs[0]].values, dtype=float)
        ok = feasible & np.isfinite(y)
        for k, key in enumerate(params):
            ax = fig.add_subplot(1, len(params), k + 1)
            x = np.asarray(ds[key].values, dtype=float)
            ax.plot(x[ok], y[ok], ".", color="tab:blue", label="feasible")
            _marks(ax, ds, x, y, best)
            if np.all(x > 0) and x.max() > 4 * x.min():
                ax.set_xscale("log")
            ax.set_xlabel(key)
            ax.set_ylabel(_label(ds, objs[0]), fontsize=8)
            ax.legend(fontsize=7)
        fig.suptitle("objective against the parameters", fontsize=10)
        paths.append(_save(fig, out / "landscape.png"))

    if study is not None and len(params) >= 2:
        import optuna

        fig = Figure(figsize=(5.6, 1.2 + 0.5 * len(params) * len(objs)), layout="constrained")
        ax = fig.add_subplot()
        rows, vals = [], []
        for k, var in enumerate(objs):
            sign = -1.0 if ds[var].attrs.get("direction") == "maximize" else 1.0
            try:
                imp = optuna.importance.get_param_importances(
                    study,
                    evaluator=optuna.importance.PedAnovaImportanceEvaluator(),
                    target=functools.partial(_value_of, k, sign),
                )
            except (ValueError, RuntimeError):
                continue
            for key in params:
                rows.append(f"{key}\n{var.removeprefix('objective_')}")
                vals.append(float(imp.get(key, math.nan)))
        if rows:
            ax.barh(range(len(rows)), vals, color="tab:blue")
            ax.set_yticks(range(len(rows)), rows, fontsize=7)
            ax.set_xlabel("importance (PED-ANOVA)")
            ax.invert_yaxis()
            paths.append(_save(fig, out / "importances.png"))
    return paths
