r"""What a tune gives back: the best candidate, its validation, the study's files.

The best candidate (:func:`best_candidate`): with one objective, the best value
among the feasible candidates; with several, the point of the Pareto front (the
feasible candidates no other feasible candidate dominates) nearest the utopia
point after scaling each objective to [0, 1] over the front (the "knee"); when
some points of the front dominate the original (the scenario's own values, better
on every objective), the knee of those.

Validation (:func:`validation`): the best candidate and the scenario's original
values run again on fresh trials (another root seed than the search's) and
compared objective by objective: the aggregate with a 95 % bootstrap interval
(percentile method, 2,000 resamples of the trials; for ``worst`` its upper end
is the largest value seen, so read it as the spread of the sample, not a bound),
the mean with its 95 % t interval, and the mean of the paired difference
(the same trials: common random numbers) with its 95 % t interval.
"""

from __future__ import annotations

import csv
import io
import json
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ..files import atomic_write
from ..jsondata import to_json_data
from ..metrics import METRICS, SUMMARY_METRICS
from ..version import __version__
from .objectives import Objective, aggregate
from .search import Candidate, TuneSettings
from .space import CONSTRAINTS

if TYPE_CHECKING:
    import xarray as xr

__all__ = [
    "BEST",
    "STUDY_CSV",
    "STUDY_NC",
    "VALIDATION",
    "best_candidate",
    "pareto_front",
    "study_dataset",
    "validation",
    "write_outputs",
]

BEST = "best.toml"
STUDY_NC = "study.nc"
STUDY_CSV = "study.csv"
VALIDATION = "validation.json"
#: Resamples of the validation's bootstrap intervals.
BOOTSTRAP_RESAMPLES = 2000


def _signed(values: Sequence[float], objectives: Sequence[Objective]) -> np.ndarray:
    """Values with every objective turned into one to minimise."""
    return np.array([-v if o.maximize else v for v, o in zip(values, objectives, strict=True)])


def _usable(c: Candidate) -> bool:
    return c.state == "feasible" and c.values is not None and all(map(math.isfinite, c.values))


def pareto_front(
    candidates: Sequence[Candidate], objectives: Sequence[Objective]
) -> list[Candidate]:
    """The feasible candidates that no other feasible candidate dominates, by number."""
    pool = [c for c in candidates if _usable(c)]
    pts = [_signed(c.values or (), objectives) for c in pool]
    front = []
    for i, c in enumerate(pool):
        if not any(np.all(q <= pts[i]) and np.any(q < pts[i]) for j, q in enumerate(pts) if j != i):
            front.append(c)
    return front


def _dominates(a: np.ndarray, b: np.ndarray) -> bool:
    return bool(np.all(a <= b) and np.any(a < b))


def best_candidate(
    candidates: Sequence[Candidate], objectives: Sequence[Objective]
) -> Candidate | None:
    """The chosen candidate (see the module docstring); None when none is feasible."""
    front = pareto_front(candidates, objectives)
    if not front:
        return None
    original = next((c for c in candidates if c.label == "original" and _usable(c)), None)
    if original is not None and len(objectives) > 1:
        mine = _signed(original.values or (), objectives)
        better = [c for c in front if _dominates(_signed(c.values or (), objectives), mine)]
        front = better or front
    pts = np.array([_signed(c.values or (), objectives) for c in front])
    low, high = pts.min(axis=0), pts.max(axis=0)
    span = np.where(high > low, high - low, 1.0)
    dist = np.sqrt((((pts - low) / span) ** 2).sum(axis=1))
    return front[int(np.argmin(dist))]


# ------------------------------------------------------------------ validation
def _t_interval(x: np.ndarray) -> tuple[float, float, float]:
    from scipy import stats

    x = np.asarray(x, dtype=float)
    mean = float(x.mean())
    if x.size < 2 or not np.all(np.isfinite(x)):
        return mean, math.nan, math.nan
    half = float(stats.t.ppf(0.975, x.size - 1) * x.std(ddof=1) / math.sqrt(x.size))
    return mean, mean - half, mean + half


def _bootstrap(x: np.ndarray, o: Objective, seed: int) -> tuple[float, float]:
    from scipy import stats

    if x.size < 2 or not np.all(np.isfinite(x)) or np.ptp(x) == 0:
        v = aggregate(x, o.aggregate, o.maximize) if np.all(np.isfinite(x)) else math.nan
        return v, v
    res = stats.bootstrap(
        (x,),
        lambda s, axis=-1: np.apply_along_axis(
            lambda r: aggregate(r, o.aggregate, o.maximize), axis, s
        ),
        n_resamples=BOOTSTRAP_RESAMPLES,
        confidence_level=0.95,
        method="percentile",
        rng=np.random.default_rng(seed),
    )
    return float(res.confidence_interval.low), float(res.confidence_interval.high)


def validation(
    settings: TuneSettings,
    best: Mapping[str, np.ndarray],
    original: Mapping[str, np.ndarray],
) -> dict[str, Any]:
    """The side-by-side comparison of the best and the original on the validation trials."""
    duration = settings.scenario.duration
    rows = []
    for o in settings.objectives:
        entry: dict[str, Any] = {"objective": o.name, "unit": o.unit, "maximize": o.maximize}
        per = {}
        for who, metrics in (("best", best), ("original", original)):
            x = o.per_trial(metrics[o.metric], duration)
            per[who] = x
            lo, hi = _bootstrap(x, o, settings.seed)
            mean, mlo, mhi = _t_interval(x)
            entry[who] = {
                "value": o.value(metrics[o.metric], duration),
                "value_ci95": [lo, hi],
                "mean": mean,
                "mean_ci95": [mlo, mhi],
                "diverged": int(np.sum(metrics["diverged"])),
            }
        diff = per["best"] - per["original"]
        mean, lo, hi = _t_interval(diff)
        entry["paired_difference"] = {"mean": mean, "ci95": [lo, hi]}
        better = entry["best"]["value"] > entry["original"]["value"]
        if not o.maximize:
            better = entry["best"]["value"] < entry["original"]["value"]
        entry["best_is_better"] = bool(better)
        rows.append(entry)
    return {
        "trials": settings.validation_trials,
        "seed": settings.validation_seed,
        "objectives": rows,
    }


# ------------------------------------------------------------------ the files
def study_dataset(settings: TuneSettings, candidates: Sequence[Candidate]) -> xr.Dataset:
    """Every candidate as one Dataset: dims ``candidate`` and ``trial``.

    Per candidate and trial, the summary metrics (and ``control_effort`` when an
    objective needs it), ``diverged`` and ``done`` (NaN and false where not run);
    per candidate, the parameters (coordinates named by their key paths),
    ``cell_seed`` (the trials' root seed, the same for every candidate), ``label``,
    ``state``, ``reason``, every constraint ``constraint_NAME`` and every
    objective ``objective_METRIC`` (its aggregation in the attributes; NaN when
    infeasible). Laid out like a sweep's dataset with one axis, so ``encircle view``
    shows it.
    """
    import xarray as xr

    n, t = len(candidates), settings.trials
    names = [m.name for m in SUMMARY_METRICS] + (["control_effort"] if settings.effort else [])
    arrays = {name: np.full((n, t), np.nan) for name in names}
    diverged = np.zeros((n, t), dtype=bool)
    done = np.zeros((n, t), dtype=bool)
    for i, c in enumerate(candidates):
        if c.metrics is not None:
            for name in names:
                arrays[name][i] = c.metrics.get(name, np.nan)
            diverged[i] = c.metrics["diverged"]
            done[i] = settings.simulated
    data: dict[str, Any] = {
        name: (
            ("candidate", "trial"),
            arr,
            {"units": METRICS[name].unit, "long_name": METRICS[name].long_name},
        )
        for name, arr in arrays.items()
    }
    data["diverged"] = (("candidate", "trial"), diverged, {"units": "1"})
    data["done"] = (("candidate", "trial"), done, {"units": "1"})
    # Every candidate runs the same trials (common random numbers): one root seed.
    data["cell_seed"] = (
        ("candidate",),
        np.full(n, settings.search_seed, dtype=np.int64),
        {"units": "1", "long_name": "root seed of the candidate's trials, the same for all"},
    )
    data["label"] = (("candidate",), np.array([c.label for c in candidates], dtype=str))
    data["state"] = (("candidate",), np.array([c.state for c in candidates], dtype=str))
    data["reason"] = (
        ("candidate",),
        np.array([c.verdict.reason or "" for c in candidates], dtype=str),
    )
    for name in CONSTRAINTS:
        data[f"constraint_{name}"] = (
            ("candidate",),
            np.array([c.verdict.constraints.get(name, math.nan) for c in candidates], dtype=float),
            {
                "units": "1",
                "long_name": f"constraint {name} (feasible when <= 0; NaN: not applied)",
            },
        )
    for k, o in enumerate(settings.objectives):
        vals = [c.values[k] if c.values is not None else math.nan for c in candidates]
        data[f"objective_{o.metric}"] = (
            ("candidate",),
            np.array(vals, dtype=float),
            {
                "units": o.unit,
                "aggregate": o.aggregate,
                "direction": "maximize" if o.maximize else "minimize",
            },
        )
    coords: dict[str, Any] = {
        "candidate": ("candidate", np.array([c.number for c in candidates], dtype=int)),
        "trial": ("trial", np.arange(t)),
    }
    for p in settings.space.parameters:
        coords[p.key] = ("candidate", np.array([c.params[p.key] for c in candidates], dtype=float))
    ds = xr.Dataset(data, coords=coords)
    ds.attrs.update(
        encircle_version=__version__,
        kind="encircle tune study",
        scenario=settings.scenario.name,
        objectives=json.dumps([o.name for o in settings.objectives]),
        params=json.dumps(list(settings.space.keys)),
        seed=settings.seed,
        search_seed=settings.search_seed,
        margin=settings.margin,
        sampler=settings.sampler,
    )
    return ds


def load_study(folder: str | Path) -> xr.Dataset:
    """The ``study.nc`` of a tune folder (or the file itself), read whole.

    Raises
    ------
    ResultFileError
        Naming the file: missing, damaged or not a netCDF file.
    """
    from ..io.run_folder import read_netcdf

    path = Path(folder)
    return read_netcdf(path if path.suffix == ".nc" else path / STUDY_NC)


def _csv(settings: TuneSettings, candidates: Sequence[Candidate]) -> str:
    out = io.StringIO()
    w = csv.writer(out)
    keys = list(settings.space.keys)
    objs = [o.name for o in settings.objectives]
    w.writerow(
        [
            "candidate",
            "label",
            "state",
            *keys,
            *objs,
            *(f"constraint_{c}" for c in CONSTRAINTS),
            "reason",
        ]
    )
    for c in candidates:
        vals = c.values if c.values is not None else [math.nan] * len(objs)
        cons = [c.verdict.constraints.get(n, math.nan) for n in CONSTRAINTS]
        w.writerow(
            [
                c.number,
                c.label,
                c.state,
                *(repr(c.params[k]) for k in keys),
                *map(repr, vals),
                *map(repr, cons),
                c.verdict.reason or "",
            ]
        )
    return out.getvalue()


def write_outputs(
    settings: TuneSettings,
    candidates: Sequence[Candidate],
    best: Candidate,
    checked: Mapping[str, Any],
    folder: Path,
) -> list[Path]:
    """``best.toml``, ``study.nc``, ``study.csv`` and ``validation.json`` in ``folder``."""
    assert best.verdict.scenario is not None
    sc = best.verdict.scenario
    paths = []
    atomic_write(folder / BEST, sc.to_toml().encode())
    paths.append(folder / BEST)
    ds = study_dataset(settings, candidates)
    encoding = {
        v: {"zlib": True, "fletcher32": True} for v in ds.data_vars if ds[v].dtype.kind == "f"
    }
    tmp = folder / f".{STUDY_NC}.tmp"
    ds.to_netcdf(tmp, engine="h5netcdf", encoding=encoding)
    tmp.replace(folder / STUDY_NC)
    paths.append(folder / STUDY_NC)
    atomic_write(folder / STUDY_CSV, _csv(settings, candidates).encode())
    paths.append(folder / STUDY_CSV)
    doc = {"best": {"candidate": best.number, "params": best.params}, **checked}
    atomic_write(folder / VALIDATION, json.dumps(to_json_data(doc), indent=2).encode())
    paths.append(folder / VALIDATION)
    return paths
