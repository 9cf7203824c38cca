r"""Parameter sweeps and Monte Carlo studies, in process or on a Dask cluster.

A sweep file names a base scenario, fixed overrides, and axes over scenario
keys given by dotted path. The cells are the cartesian product of the
``[axes]`` with one shared dimension for the ``[zip]`` axes (which vary
together)::

    base = "paper-sim-case1"      # preset name or scenario file (relative to this file)
    trials = 20                   # Monte Carlo trials per cell
    seed = 1
    trials_per_task = 10          # optional: split a cell into tasks of this many trials
    [set]                         # optional: fixed overrides of the base
    "filter.enabled" = true
    [axes]
    "filter.gain" = [1.0, 5.0, 10.0]
    "sensor.covariance" = { start = 0.001, stop = 0.1, num = 5, scale = "log" }
    "graph.edges" = { values = [[...], [...]], labels = ["ring", "complete"] }
    [zip]
    "vehicles.gain" = [0.3, 0.6]
    "sample_period" = [0.2, 0.1]

Seeds. Cell :math:`c` (flat C-order index over the axes) runs with the root
seed drawn from ``SeedSequence(seed, spawn_key=(c,))``, and trial :math:`i`
of that cell draws from ``SeedSequence(root, spawn_key=(i,))`` inside
:func:`~encircle.simulate`. The task decomposition (``trials_per_task``) is
part of the sweep file, so every number depends on the file alone, never on
the scheduling, the number of workers or on resumption.

Storage. The client (never a worker, so workers need no shared file
system) writes each finished task atomically to ``DIR/cells/`` (temporary
file then rename) next to ``DIR/manifest.json``, which fingerprints the
resolved sweep. Running the same sweep again computes only the missing
tasks; a changed sweep is refused. When every task is done the per-trial
metrics are assembled into ``DIR/sweep.nc``: one dimension per cartesian
axis named by its key path, ``zip`` for the zipped axes (each key a
coordinate on it), then ``trial``; one variable per metric, plus
``diverged`` and ``divergence_time`` (a run that raises
:class:`~encircle.NumericalError` is recorded, not fatal).

Dask, xarray and rich are imported inside the functions that need them.
"""

from __future__ import annotations

import difflib
import hashlib
import inspect
import json
import math
import os
import re
import tempfile
import time
import typing
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from pydantic import BaseModel

from .errors import NumericalError, ScenarioError
from .scenario import Scenario, load_scenario, read_toml

if TYPE_CHECKING:
    import xarray as xr

__all__ = [
    "Axis",
    "Cost",
    "SweepSpec",
    "cell_seed",
    "estimate_cost",
    "load_sweep",
    "load_sweep_spec",
    "run_task",
    "study_names",
    "study_path",
    "sweep",
]

FORMAT = "encircle-sweep/1"
ZIP_DIM = "zip"
_TOP_KEYS = (
    "axes",
    "base",
    "description",
    "name",
    "seed",
    "set",
    "trials",
    "trials_per_task",
    "zip",
)
_RANGE_KEYS = ("labels", "num", "scale", "start", "step", "stop", "values")

#: Units of the per-trial metrics of :attr:`encircle.Result.trial_metrics`.
METRIC_UNITS: dict[str, tuple[str, str]] = {
    "final_max_abs_err_radius": ("m", "C1: max over vehicles of mean |err_radius| over the tail"),
    "final_max_abs_err_spacing": ("rad", "C2: max over vehicles of mean |err_spacing| over tail"),
    "final_max_abs_err_heading": ("rad", "C3: max over vehicles of mean |err_heading| over tail"),
    "settling_time_radius": ("s", "time from which every |err_radius| <= 5% of xi; NaN: never"),
    "filter_rmse": ("m", "RMS filter error over leaders and the second half of the run"),
    "divergence_time": ("s", "time of the numerical failure; NaN when the run finished"),
    "diverged": ("1", "the run raised NumericalError (diverged or non-finite)"),
}


# --------------------------------------------------------------------- the spec
@dataclass(frozen=True)
class Axis:
    """One dimension of the sweep: one key (``[axes]``) or several zipped keys.

    Attributes
    ----------
    dim : str
        Dimension name: the key path, or ``"zip"`` for the zipped keys.
    table : str
        ``"axes"`` or ``"zip"`` (for error messages).
    keys : tuple of str
        Dotted key paths set along this dimension.
    values : tuple of tuple
        ``values[k][i]`` is the value of ``keys[k]`` at position ``i``.
    labels : tuple of (tuple of str or None)
        Names of non-scalar values (e.g. edge lists), per key.
    scales : tuple of str
        ``"linear"`` or ``"log"`` (how a range was spaced; for plots).
    """

    dim: str
    table: str
    keys: tuple[str, ...]
    values: tuple[tuple[Any, ...], ...]
    labels: tuple[tuple[str, ...] | None, ...]
    scales: tuple[str, ...]

    def __len__(self) -> int:
        return len(self.values[0])

    def assignment(self, i: int) -> dict[str, Any]:
        """The key-path updates at position ``i``."""
        return {key: vals[i] for key, vals in zip(self.keys, self.values, strict=True)}

    def coordinate(self, k: int) -> list[Any]:
        """Coordinate values of key ``k``: the values if scalar, else their labels."""
        labels = self.labels[k]
        return list(labels) if labels is not None else list(self.values[k])

    def describe(self, i: int) -> str:
        return ", ".join(
            f"{key}={self.coordinate(k)[i]}" if self.labels[k] else f"{key}={self.values[k][i]!r}"
            for k, key in enumerate(self.keys)
        )


@dataclass(frozen=True, eq=False)
class SweepSpec:
    """A validated sweep: base scenario, axes, trials and seed.

    Build it with :func:`load_sweep_spec`. Cells are numbered in C order over
    :attr:`shape` (the last axis varies fastest).
    """

    base: Scenario
    base_label: str
    trials: int
    seed: int
    trials_per_task: int
    axes: tuple[Axis, ...]
    overrides: Mapping[str, Any]
    name: str = "sweep"
    description: str = ""
    source: str = "<mapping>"

    @property
    def shape(self) -> tuple[int, ...]:
        """Number of positions along each axis."""
        return tuple(len(a) for a in self.axes)

    @property
    def n_cells(self) -> int:
        return math.prod(self.shape)

    def position(self, cell: int) -> tuple[int, ...]:
        """Index along each axis of flat cell ``cell``."""
        if not self.axes:
            return ()
        return tuple(int(i) for i in np.unravel_index(cell, self.shape))

    def assignment(self, cell: int) -> dict[str, Any]:
        """The key-path updates of cell ``cell``."""
        out: dict[str, Any] = {}
        for axis, i in zip(self.axes, self.position(cell), strict=True):
            out.update(axis.assignment(i))
        return out

    def describe(self, cell: int) -> str:
        pos = self.position(cell)
        return "; ".join(a.describe(i) for a, i in zip(self.axes, pos, strict=True)) or "base"

    def cell_scenario(self, cell: int) -> Scenario:
        """The validated scenario of cell ``cell``."""
        assign = self.assignment(cell)
        return self.base.replace(**assign) if assign else self.base

    def cell_seed(self, cell: int) -> int:
        """Root seed passed to :func:`~encircle.simulate` for cell ``cell``."""
        return cell_seed(self.seed, cell)

    def tasks(self) -> list[tuple[int, int, int]]:
        """Every task ``(cell, first_trial, stop_trial)``, in cell order."""
        step = self.trials_per_task
        return [
            (c, a, min(a + step, self.trials))
            for c in range(self.n_cells)
            for a in range(0, self.trials, step)
        ]

    def fingerprint(self) -> dict[str, Any]:
        """Everything the numbers depend on, as plain JSON data."""
        return {
            "base": _jsonable(self.base.to_dict()),
            "trials": self.trials,
            "seed": self.seed,
            "trials_per_task": self.trials_per_task,
            "axes": [
                {
                    "dim": a.dim,
                    "keys": list(a.keys),
                    "values": _jsonable([list(v) for v in a.values]),
                    "labels": [list(x) if x else None for x in a.labels],
                }
                for a in self.axes
            ],
        }

    @property
    def digest(self) -> str:
        """SHA-256 of :meth:`fingerprint`."""
        return _digest(self.fingerprint())


def cell_seed(seed: int, cell: int) -> int:
    """Root seed of cell ``cell``: 63 bits of ``SeedSequence(seed, spawn_key=(cell,))``."""
    state = np.random.SeedSequence(seed, spawn_key=(cell,)).generate_state(1, np.uint64)
    return int(state[0]) >> 1


def _jsonable(value: Any) -> Any:
    return json.loads(json.dumps(value, default=_json_default))


def _json_default(value: Any) -> Any:
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    raise TypeError(f"not JSON serialisable: {type(value).__name__}")


def _digest(data: Any) -> str:
    text = json.dumps(data, sort_keys=True, separators=(",", ":"), default=_json_default)
    return hashlib.sha256(text.encode()).hexdigest()


# ------------------------------------------------------------------ parsing
def study_names() -> list[str]:
    """Names of the built-in studies (sweep files shipped with the package)."""
    folder = resources.files("encircle") / "studies"
    return sorted(p.name[:-5] for p in folder.iterdir() if p.name.endswith(".toml"))


def study_path(name: str) -> Path:
    """Path of the built-in study ``name`` (see :func:`study_names`)."""
    names = study_names()
    if name not in names:
        close = difflib.get_close_matches(name, names, n=1, cutoff=0.5)
        hint = f"; did you mean '{close[0]}'?" if close else ""
        raise ScenarioError("study", f"got {name!r}, expected one of {', '.join(names)}{hint}")
    return Path(str(resources.files("encircle") / "studies" / f"{name}.toml"))


def load_sweep_spec(source: SweepSpec | Mapping[str, Any] | str | Path) -> SweepSpec:
    """Parse and validate a sweep file, mapping or built-in study name.

    Every cell's scenario is built and validated, so a sweep that loads runs.

    Parameters
    ----------
    source : SweepSpec, mapping, path or study name
        A path to a TOML sweep file, the same content as a mapping (a
        relative ``base`` path is then relative to the working directory),
        or the name of a built-in study.

    Raises
    ------
    ScenarioError
        One line naming the sweep key (e.g. ``axes.filter.gain``): unknown
        key path (with a "did you mean"), empty axis, zipped axes of
        different lengths, or a value the scenario schema refuses.
    """
    if isinstance(source, SweepSpec):
        return source
    if isinstance(source, Mapping):
        return _parse(dict(source), Path.cwd(), "<mapping>")
    path = Path(source)
    if not path.exists() and path.suffix != ".toml" and str(source) in study_names():
        path = study_path(str(source))
    if not path.exists():
        raise ScenarioError("sweep", f"got {str(source)!r}, no such sweep file or study")
    return _parse(read_toml(path), path.resolve().parent, str(path))


def _parse(data: dict[str, Any], folder: Path, source: str) -> SweepSpec:
    for key in data:
        if key not in _TOP_KEYS:
            close = difflib.get_close_matches(key, _TOP_KEYS, n=1, cutoff=0.5)
            hint = f"; did you mean '{close[0]}'?" if close else ";"
            raise ScenarioError(
                key,
                f"unknown key '{key}' in the sweep file{hint} valid keys: {', '.join(_TOP_KEYS)}",
            )
    if "base" not in data:
        raise ScenarioError("base", "missing, expected a preset name or a scenario file path")
    base, label = _load_base(data["base"], folder)
    trials = _whole(data.get("trials", 1), "trials", 1)
    seed = _whole(data.get("seed", 0), "seed", 0)
    per_task = _whole(data.get("trials_per_task", trials), "trials_per_task", 1)
    per_task = min(per_task, trials)

    overrides = _flatten(_table(data.get("set", {}), "set"), leaf_tables=False)
    for key, value in overrides.items():
        _check_key(base, key, "set")
        try:
            base = base.replace(**{key: value})
        except ScenarioError as exc:
            raise ScenarioError(f"set.{key}", f"value {value!r} refused: {exc}") from None

    axes: list[Axis] = []
    cart = _flatten(_table(data.get("axes", {}), "axes"), leaf_tables=True)
    zipped = _flatten(_table(data.get("zip", {}), "zip"), leaf_tables=True)
    for key in cart:
        if key in zipped:
            raise ScenarioError(f"zip.{key}", "got the key in both [axes] and [zip], expected one")
        if key in overrides:
            raise ScenarioError(f"axes.{key}", "got the key in both [set] and [axes], expected one")
    for key in zipped:
        if key in overrides:
            raise ScenarioError(f"zip.{key}", "got the key in both [set] and [zip], expected one")
    if ZIP_DIM in cart:
        raise ScenarioError("axes.zip", "'zip' is not a scenario key (the [zip] table is separate)")
    for key, spec in cart.items():
        _check_key(base, key, "axes")
        vals, labels, scale = _resolve_values(spec, f"axes.{key}")
        axes.append(Axis(key, "axes", (key,), (tuple(vals),), (labels,), (scale,)))
    if zipped:
        keys: list[str] = []
        values: list[tuple[Any, ...]] = []
        labels_: list[tuple[str, ...] | None] = []
        scales: list[str] = []
        for key, spec in zipped.items():
            _check_key(base, key, "zip")
            vals, labels, scale = _resolve_values(spec, f"zip.{key}")
            if values and len(vals) != len(values[0]):
                raise ScenarioError(
                    f"zip.{key}",
                    f"got {len(vals)} values, expected {len(values[0])} like zip.{keys[0]} "
                    "(zipped axes vary together and must have equal lengths)",
                )
            keys.append(key)
            values.append(tuple(vals))
            labels_.append(labels)
            scales.append(scale)
        axes.append(Axis(ZIP_DIM, "zip", tuple(keys), tuple(values), tuple(labels_), tuple(scales)))

    spec = SweepSpec(
        base=base,
        base_label=label,
        trials=trials,
        seed=seed,
        trials_per_task=per_task,
        axes=tuple(axes),
        overrides=overrides,
        name=str(data.get("name", Path(source).stem if source != "<mapping>" else "sweep")),
        description=str(data.get("description", "")),
        source=source,
    )
    _validate_cells(spec)
    return spec


def _load_base(value: Any, folder: Path) -> tuple[Scenario, str]:
    if isinstance(value, Mapping):
        try:
            return load_scenario(value), "<inline>"
        except ScenarioError as exc:
            raise ScenarioError(f"base.{exc.path}" if exc.path else "base", exc.detail) from None
    if not isinstance(value, str | Path):
        raise ScenarioError("base", f"got {value!r}, expected a preset name or a scenario file")
    text = str(value)
    candidate = Path(text) if Path(text).is_absolute() else folder / text
    try:
        if candidate.exists() or text.endswith(".toml"):
            if not candidate.exists():
                raise ScenarioError("base", f"got {text!r}, no such scenario file")
            return load_scenario(candidate), text
        return load_scenario(text), text
    except ScenarioError as exc:
        if exc.path in ("base", "scenario"):
            raise ScenarioError("base", exc.detail) from None
        raise ScenarioError("base", f"{text}: {exc}") from None


def _whole(value: Any, path: str, low: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < low:
        raise ScenarioError(path, f"got {value!r}, expected a whole number >= {low}")
    return int(value)


def _table(value: Any, path: str) -> dict[str, Any]:
    if not isinstance(value, Mapping):
        raise ScenarioError(path, f"got {value!r}, expected a table of key paths")
    return dict(value)


def _is_leaf_table(value: Mapping[str, Any]) -> bool:
    return bool(value) and any(k in _RANGE_KEYS for k in value)


def _flatten(table: Mapping[str, Any], *, leaf_tables: bool, prefix: str = "") -> dict[str, Any]:
    """``{"a": {"b": 1}}`` -> ``{"a.b": 1}`` (quoted and unquoted dotted keys alike)."""
    out: dict[str, Any] = {}
    for key, value in table.items():
        path = f"{prefix}{key}"
        if isinstance(value, Mapping) and not (leaf_tables and _is_leaf_table(value)):
            if not value:
                out[path] = value
            out.update(_flatten(value, leaf_tables=leaf_tables, prefix=f"{path}."))
        else:
            out[path] = value
    return out


def _model_of(annotation: Any) -> type[BaseModel] | None:
    """The spec class inside an annotation (``Region | None`` -> ``Region``)."""
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return annotation
    for arg in typing.get_args(annotation):
        found = _model_of(arg)
        if found is not None:
            return found
    return None


def _schema_paths(model: type[BaseModel], base: Any, prefix: str = "") -> list[str]:
    out: list[str] = []
    for name, info in model.model_fields.items():
        path = f"{prefix}{name}"
        out.append(path)
        sub = type(getattr(base, name)) if name == "target" and prefix == "" else None
        sub = sub or _model_of(info.annotation)
        if sub is not None:
            out += _schema_paths(sub, getattr(base, name, None), f"{path}.")
    return out


def _check_key(base: Scenario, key: str, table: str) -> None:
    """Refuse a key path that names no field of the scenario schema."""
    model: type[BaseModel] | None = Scenario
    node: Any = base
    parts = key.split(".")
    for i, part in enumerate(parts):
        where = ".".join(parts[:i]) or "the scenario"
        if model is None:
            raise ScenarioError(
                f"{table}.{key}", f"unknown key path: '{where}' is a value, not a table"
            )
        if part not in model.model_fields:
            paths = _schema_paths(Scenario, base)
            close = difflib.get_close_matches(key, paths, n=1, cutoff=0.5)
            if not close:
                close = [
                    f"{'.'.join(parts[:i])}.{c}" if i else c
                    for c in difflib.get_close_matches(part, list(model.model_fields), n=1)
                ]
            hint = f"; did you mean '{close[0]}'?" if close else ""
            if where == "target":
                where = f"target (motion '{base.target.motion}')"
            raise ScenarioError(
                f"{table}.{key}",
                f"unknown key path: no key '{part}' in {where}{hint} "
                f"(valid keys: {', '.join(sorted(model.model_fields))})",
            )
        child = getattr(node, part, None) if node is not None else None
        if part == "target" and i == 0:
            model = type(base.target)
        else:
            model = _model_of(model.model_fields[part].annotation)
        node = child


def _clean_number(x: float) -> float:
    """Round to 12 significant digits: 0.30000000000000004 -> 0.3."""
    return float(f"{x:.12g}")


def _resolve_values(spec: Any, path: str) -> tuple[list[Any], tuple[str, ...] | None, str]:
    """Values, optional labels and spacing of one axis entry."""
    scale = "linear"
    labels: tuple[str, ...] | None = None
    if isinstance(spec, np.ndarray):
        spec = spec.tolist()
    if isinstance(spec, list | tuple):
        values = list(spec)
    elif isinstance(spec, Mapping):
        unknown = [k for k in spec if k not in _RANGE_KEYS]
        if unknown:
            raise ScenarioError(
                path,
                f"unknown key '{unknown[0]}' in the axis table; expected a range "
                "{start, stop, num[, scale]} or {start, stop, step}, or {values[, labels]}",
            )
        if "values" in spec:
            values, labels = _labelled(spec, path)
        else:
            values, scale = _range(spec, path)
    else:
        raise ScenarioError(
            path,
            f"got {spec!r}, expected a list of values or a range table "
            "{ start, stop, num, scale } / { start, stop, step }",
        )
    if not values:
        raise ScenarioError(path, "got an empty axis, expected at least one value")
    values = [v.tolist() if isinstance(v, np.ndarray | np.generic) else v for v in values]
    if labels is None and not _scalar_kind(values):
        labels = tuple(json.dumps(v, separators=(",", ":")) for v in values)
    return values, labels, scale


def _labelled(spec: Mapping[str, Any], path: str) -> tuple[list[Any], tuple[str, ...] | None]:
    extra = [k for k in spec if k not in ("values", "labels")]
    if extra:
        raise ScenarioError(path, f"got '{extra[0]}' with 'values', expected only values, labels")
    values = spec["values"]
    if not isinstance(values, list | tuple):
        raise ScenarioError(f"{path}.values", f"got {values!r}, expected a list")
    values = list(values)
    if "labels" not in spec:
        return values, None
    labels = spec["labels"]
    if not isinstance(labels, list | tuple) or not all(isinstance(x, str) for x in labels):
        raise ScenarioError(f"{path}.labels", f"got {labels!r}, expected a list of strings")
    if len(labels) != len(values):
        raise ScenarioError(
            f"{path}.labels", f"got {len(labels)} labels, expected {len(values)} (one per value)"
        )
    if len(set(labels)) != len(labels):
        raise ScenarioError(f"{path}.labels", f"got {list(labels)}, expected distinct labels")
    return values, tuple(labels)


def _number(spec: Mapping[str, Any], key: str, path: str) -> float:
    if key not in spec:
        raise ScenarioError(f"{path}.{key}", "missing, expected a number for this range")
    value = spec[key]
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise ScenarioError(f"{path}.{key}", f"got {value!r}, expected a finite number")
    return value


def _range(spec: Mapping[str, Any], path: str) -> tuple[list[Any], str]:
    start, stop = _number(spec, "start", path), _number(spec, "stop", path)
    if "num" in spec and "step" in spec:
        raise ScenarioError(path, "got both 'num' and 'step', expected one")
    if "step" in spec:
        if "scale" in spec:
            raise ScenarioError(f"{path}.scale", "got a scale with 'step', expected 'num'")
        step = _number(spec, "step", path)
        if step == 0:
            raise ScenarioError(f"{path}.step", "got 0, expected a non-zero step")
        count = math.floor((stop - start) / step + 1e-9) + 1
        ints = all(isinstance(spec[k], int) for k in ("start", "step"))
        values = [
            start + k * step if ints else _clean_number(start + k * step) for k in range(count)
        ]
        return values, "linear"
    num = spec.get("num")
    if isinstance(num, bool) or not isinstance(num, int) or num < 0:
        raise ScenarioError(f"{path}.num", f"got {num!r}, expected a whole number of values")
    scale = spec.get("scale", "linear")
    if scale not in ("linear", "log"):
        raise ScenarioError(f"{path}.scale", f"got {scale!r}, expected 'linear' or 'log'")
    if scale == "log":
        if start <= 0 or stop <= 0:
            raise ScenarioError(path, f"got start {start}, stop {stop}, expected both > 0 for log")
        grid = np.geomspace(start, stop, num)
    else:
        grid = np.linspace(start, stop, num)
    return [_clean_number(float(v)) for v in grid], scale


def _scalar_kind(values: Sequence[Any]) -> str | None:
    """``"number"``, ``"bool"`` or ``"str"`` when the values make a plain coordinate."""
    if all(isinstance(v, bool) for v in values):
        return "bool"
    if all(isinstance(v, int | float) and not isinstance(v, bool) for v in values):
        return "number"
    if all(isinstance(v, str) for v in values):
        return "str"
    return None


def _blame(spec: SweepSpec, cell: int, exc: ScenarioError) -> tuple[Axis, str]:
    """The axis key responsible for a refused cell."""
    pos = spec.position(cell)
    for axis in spec.axes:
        for key in axis.keys:
            if exc.path == key or exc.path.startswith((f"{key}.", f"{key}[")):
                return axis, key
    for axis, i in zip(spec.axes, pos, strict=True):
        try:
            spec.base.replace(**axis.assignment(i))
        except ScenarioError:
            return axis, axis.keys[0]
    return spec.axes[0], spec.axes[0].keys[0]


def _validate_cells(spec: SweepSpec) -> None:
    """Build every cell's scenario (and check sampled stability where it is enforced)."""
    from .plan import check_sampled_stability, make_plan

    checked: set[str] = set()
    for cell in range(spec.n_cells):
        try:
            sc = spec.cell_scenario(cell)
            if sc.mode == "sampled" and not sc.allow_unstable:
                # Stability depends on graph, gains, period and filter gain only.
                key = _digest(
                    [
                        sc.graph.model_dump(),
                        sc.vehicles.gain,
                        sc.sample_period,
                        sc.filter.model_dump(),
                        sc.vehicles.count,
                    ]
                )
                if key not in checked:
                    check_sampled_stability(make_plan(sc))
                    checked.add(key)
        except ScenarioError as exc:
            if not spec.axes:
                raise
            axis, key = _blame(spec, cell, exc)
            i = spec.position(cell)[spec.axes.index(axis)]
            value = axis.assignment(i)[key]
            shown = axis.coordinate(axis.keys.index(key))[i]
            where = f" in cell {cell} ({spec.describe(cell)})" if len(spec.axes) > 1 else ""
            raise ScenarioError(
                f"{axis.table}.{key}",
                f"value {shown if shown != value else value!r}{where} refused: {exc}",
            ) from None


# ---------------------------------------------------------------- one task
def _simulate(scenario: Scenario, trials: int, seed: int, first_trial: int) -> Any:
    from .simulate import simulate

    kwargs: dict[str, Any] = {}
    # The compiled simulator (issue 5) accepts record="metrics" and then skips the
    # time series; the reference simulator records everything. Both give trial_metrics.
    if "record" in inspect.signature(simulate).parameters:
        kwargs["record"] = "metrics"
    return simulate(scenario, trials=trials, seed=seed, first_trial=first_trial, **kwargs)


def run_task(
    scenario: Mapping[str, Any], seed: int, first_trial: int, stop_trial: int
) -> dict[str, np.ndarray]:
    """Run trials ``first_trial..stop_trial-1`` of one cell; per-trial metrics.

    This is what a Dask worker executes. When the batch raises
    :class:`~encircle.NumericalError` the trials are rerun one by one, so a
    diverging trial gets NaN metrics and ``diverged = True`` while the
    others keep their numbers.

    Returns
    -------
    dict of numpy.ndarray, each of shape (stop_trial - first_trial,)
        The metrics of :attr:`~encircle.Result.trial_metrics`, plus
        ``diverged`` (bool) and ``divergence_time`` (s, NaN if none).
    """
    sc = load_scenario(scenario)
    n = stop_trial - first_trial
    try:
        res = _simulate(sc, n, seed, first_trial)
    except NumericalError:
        pass
    else:
        out = {k: np.asarray(v, dtype=float) for k, v in res.trial_metrics.items()}
        out["diverged"] = np.zeros(n, dtype=bool)
        out["divergence_time"] = np.full(n, np.nan)
        return out
    rows: list[dict[str, np.ndarray]] = []
    for i in range(first_trial, stop_trial):
        try:
            one = _simulate(sc, 1, seed, i)
        except NumericalError as exc:
            rows.append({"diverged": np.ones(1, bool), "divergence_time": np.array([exc.time])})
        else:
            row = {k: np.asarray(v, dtype=float) for k, v in one.trial_metrics.items()}
            row["diverged"] = np.zeros(1, bool)
            row["divergence_time"] = np.full(1, np.nan)
            rows.append(row)
    names = sorted(
        {k for r in rows for k in r}, key=lambda k: (k in ("diverged", "divergence_time"), k)
    )
    result: dict[str, np.ndarray] = {}
    for name in names:
        if name == "diverged":
            result[name] = np.concatenate([r[name] for r in rows])
        else:
            result[name] = np.concatenate([r.get(name, np.full(1, np.nan)) for r in rows])
    return result


# ------------------------------------------------------------------ storage
class _Store:
    """DIR/manifest.json, DIR/cells/*.npz, DIR/sweep.nc."""

    _NAME = re.compile(r"^c(\d+)-t(\d+)-(\d+)\.npz$")

    def __init__(self, out: str | Path, spec: SweepSpec) -> None:
        self.dir = Path(out)
        self.spec = spec
        self.cells = self.dir / "cells"

    @property
    def manifest_path(self) -> Path:
        return self.dir / "manifest.json"

    def open(self) -> None:
        """Create the directory, or check that it holds this very sweep."""
        spec = self.spec
        if self.manifest_path.exists():
            old = _read_manifest(self.dir)
            if old.get("digest") != spec.digest:
                changed = _changes(old.get("fingerprint", {}), spec.fingerprint())
                raise ScenarioError(
                    "out",
                    f"{self.dir} holds results of a different sweep (changed: {changed}); "
                    "expected the same sweep file to resume, or a new output directory",
                )
            return
        if self.dir.exists() and any(self.dir.iterdir()):
            raise ScenarioError(
                "out",
                f"got {str(self.dir)!r}, a non-empty directory without a sweep manifest; "
                "expected a new or empty directory, or one written by this sweep",
            )
        try:
            self.cells.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise ScenarioError("out", f"cannot create {self.dir}: {exc.strerror}") from None
        from . import __version__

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
        }
        _atomic_write(self.manifest_path, json.dumps(manifest, indent=1).encode())

    def task_path(self, task: tuple[int, int, int]) -> Path:
        c, a, b = task
        return self.cells / f"c{c:07d}-t{a:06d}-{b:06d}.npz"

    def done(self) -> set[tuple[int, int, int]]:
        if not self.cells.exists():
            return set()
        out = set()
        for p in self.cells.iterdir():
            m = self._NAME.match(p.name)
            if m:
                out.add((int(m[1]), int(m[2]), int(m[3])))
        return out

    def write(self, task: tuple[int, int, int], arrays: Mapping[str, np.ndarray]) -> None:
        import io

        buf = io.BytesIO()
        np.savez(buf, **{k: np.asarray(v) for k, v in arrays.items()})  # type: ignore[arg-type]
        _atomic_write(self.task_path(task), buf.getvalue())

    def assemble(self) -> xr.Dataset:
        return _assemble(self.spec, self)


def _atomic_write(path: Path, payload: bytes) -> None:
    """Write to a temporary file in the same folder, fsync, then rename over ``path``."""
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(payload)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def _read_manifest(folder: Path) -> dict[str, Any]:
    path = folder / "manifest.json"
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ScenarioError("out", f"got {str(folder)!r}, no sweep manifest.json there") from None
    except (OSError, json.JSONDecodeError) as exc:
        raise ScenarioError("out", f"cannot read {path}: {exc}") from None
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        raise ScenarioError("out", f"{path} is not an encircle sweep manifest ({FORMAT})")
    return data


def _changes(old: Mapping[str, Any], new: Mapping[str, Any]) -> str:
    keys = sorted(set(old) | set(new))
    diff = [k for k in keys if _digest(old.get(k)) != _digest(new.get(k))]
    if "base" in diff:
        o, n = old.get("base") or {}, new.get("base") or {}
        sub = [
            f"base.{k}" for k in sorted(set(o) | set(n)) if _digest(o.get(k)) != _digest(n.get(k))
        ]
        diff = [d for d in diff if d != "base"] + sub
    if "axes" in diff:
        o_axes = {a["dim"]: a for a in old.get("axes", [])}
        n_axes = {a["dim"]: a for a in new.get("axes", [])}
        sub = [
            f"axes.{d}" if d != ZIP_DIM else "zip"
            for d in sorted(set(o_axes) | set(n_axes))
            if _digest(o_axes.get(d)) != _digest(n_axes.get(d))
        ]
        diff = [d for d in diff if d != "axes"] + (sub or ["axes order"])
    return ", ".join(diff) or "unknown"


# ---------------------------------------------------------------- assembling
def _coords(spec: SweepSpec) -> dict[str, Any]:
    coords: dict[str, Any] = {}
    for axis in spec.axes:
        if axis.dim == ZIP_DIM:
            coords[ZIP_DIM] = (ZIP_DIM, np.arange(len(axis)))
            for k, key in enumerate(axis.keys):
                coords[key] = (ZIP_DIM, _coord_array(axis.coordinate(k)))
        else:
            coords[axis.dim] = (axis.dim, _coord_array(axis.coordinate(0)))
    coords["trial"] = ("trial", np.arange(spec.trials))
    return coords


def _coord_array(values: list[Any]) -> np.ndarray:
    kind = _scalar_kind(values)
    if kind == "number":
        return np.asarray(values, dtype=float if any(isinstance(v, float) for v in values) else int)
    if kind == "bool":
        return np.asarray(values, dtype=bool)
    return np.asarray([str(v) for v in values], dtype=str)


def _assemble(spec: SweepSpec, store: _Store) -> xr.Dataset:
    """The per-trial metrics held in DIR/cells as one Dataset (NaN where not done)."""
    import xarray as xr

    shape = (*spec.shape, spec.trials)
    dims = (*[a.dim for a in spec.axes], "trial")
    arrays: dict[str, np.ndarray] = {}
    diverged = np.zeros(shape, dtype=bool)
    done_tasks = store.done()
    valid = {t for t in spec.tasks()}
    task_done = np.zeros(shape, dtype=bool)
    for task in sorted(done_tasks & valid):
        cell, a, b = task
        where: tuple[int | slice, ...] = (*spec.position(cell), slice(a, b))
        with np.load(store.task_path(task)) as data:
            for name in data.files:
                values = data[name]
                if name == "diverged":
                    diverged[where] = values
                    continue
                if name not in arrays:
                    arrays[name] = np.full(shape, np.nan)
                arrays[name][where] = values
        task_done[where] = True
    names = sorted(k for k in arrays if k != "divergence_time")
    variables: dict[str, Any] = {name: (dims, arrays[name]) for name in names}
    variables["diverged"] = (dims, diverged)
    variables["divergence_time"] = (dims, arrays.get("divergence_time", np.full(shape, np.nan)))
    variables["done"] = (dims, task_done)
    seeds = np.array([spec.cell_seed(c) for c in range(spec.n_cells)], dtype=np.int64)
    variables["cell_seed"] = (dims[:-1], seeds.reshape(spec.shape))
    ds = xr.Dataset(variables, coords=_coords(spec))
    for name in ds.data_vars:
        unit, meaning = METRIC_UNITS.get(str(name), ("", ""))
        if name == "done":
            unit, meaning = "1", "the trial has been computed"
        elif name == "cell_seed":
            unit, meaning = "1", "root seed of the cell, from SeedSequence(seed, spawn_key=(cell,))"
        ds[name].attrs.update(units=unit, long_name=meaning)
    for axis in spec.axes:
        for k, key in enumerate(axis.keys):
            attrs: dict[str, Any] = {"scale": axis.scales[k], "long_name": f"scenario key {key}"}
            if axis.labels[k] is not None:
                attrs["values"] = json.dumps(list(axis.values[k]), separators=(",", ":"))
            ds[key].attrs.update(attrs)
    from . import __version__

    ds.attrs.update(
        sweep_name=spec.name,
        sweep_description=spec.description,
        sweep_source=spec.source,
        sweep_digest=spec.digest,
        base=spec.base_label,
        seed=spec.seed,
        trials=spec.trials,
        trials_per_task=spec.trials_per_task,
        axes=json.dumps([{"dim": a.dim, "keys": list(a.keys)} for a in spec.axes]),
        fixed=json.dumps(_jsonable(dict(spec.overrides))),
        complete=int(task_done.all()),
        encircle_version=__version__,
    )
    return ds


def _write_dataset(ds: xr.Dataset, path: Path) -> None:
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    os.close(fd)
    try:
        ds.to_netcdf(tmp, engine="h5netcdf")
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def load_sweep(out: str | Path) -> xr.Dataset:
    """The results of the sweep in ``out`` as one :class:`xarray.Dataset`.

    Returns ``out/sweep.nc`` when the sweep finished; otherwise the tasks
    computed so far, with NaN (and ``done = False``) where a trial is missing
    and the attribute ``complete = 0``.

    Dimensions: one per ``[axes]`` key (named by its key path), ``zip`` for
    the zipped keys (each a coordinate on it), and ``trial``.
    """
    import xarray as xr

    folder = Path(out)
    final = folder / "sweep.nc"
    if final.exists():
        return xr.load_dataset(final, engine="h5netcdf")
    manifest = _read_manifest(folder)
    fp = manifest["fingerprint"]
    data = {
        "base": fp["base"],
        "trials": fp["trials"],
        "seed": fp["seed"],
        "trials_per_task": fp["trials_per_task"],
    }
    spec = _parse(data, folder, manifest.get("source", "<manifest>"))
    axes = []
    for a in fp["axes"]:
        labels = tuple(tuple(x) if x else None for x in a["labels"])
        scales = tuple("linear" for _ in a["keys"])
        table = "zip" if a["dim"] == ZIP_DIM else "axes"
        values = tuple(tuple(v) for v in a["values"])
        axes.append(Axis(a["dim"], table, tuple(a["keys"]), values, labels, scales))
    spec = SweepSpec(
        base=spec.base,
        base_label=manifest.get("base", "<manifest>"),
        trials=spec.trials,
        seed=spec.seed,
        trials_per_task=spec.trials_per_task,
        axes=tuple(axes),
        overrides={},
        name=manifest.get("name", "sweep"),
        source=manifest.get("source", "<manifest>"),
    )
    if spec.digest != manifest["digest"]:
        raise ScenarioError("out", f"{folder}/manifest.json does not match its own fingerprint")
    return _Store(folder, spec).assemble()


# ----------------------------------------------------------------- cost
@dataclass(frozen=True)
class Cost:
    """What a sweep will cost.

    Attributes
    ----------
    cells, tasks, trials : int
        Cells, Dask tasks and trials in total.
    agent_steps : int
        Sum over cells of trials x vehicles x integration steps.
    seconds_per_task : float or None
        Measured on this machine for the first cell, scaled to full length.
    todo_tasks : int
        Tasks not yet in the output directory.
    """

    cells: int
    tasks: int
    trials: int
    agent_steps: int
    seconds_per_task: float | None
    todo_tasks: int

    def seconds(self, workers: int) -> float | None:
        """Estimated wall time of the remaining tasks on ``workers`` workers, s."""
        if self.seconds_per_task is None:
            return None
        return self.seconds_per_task * math.ceil(self.todo_tasks / max(1, workers))


def _steps(sc: Scenario) -> int:
    return max(1, math.ceil(sc.duration / sc.dt - 1e-9))


def estimate_cost(spec: SweepSpec, *, out: str | Path | None = None, time_it: bool = True) -> Cost:
    """Count cells, tasks and agent-steps; time a shortened run of the first cell.

    The timing runs the first cell with ``trials_per_task`` trials for at most
    100 steps (after one warm-up run, so one-off compilation is not counted)
    and scales it by the number of steps of a full run.
    """
    tasks = spec.tasks()
    agent_steps = 0
    for cell in range(spec.n_cells):
        sc = spec.cell_scenario(cell)
        agent_steps += spec.trials * sc.vehicles.count * _steps(sc)
    todo = len(tasks)
    if out is not None and (Path(out) / "manifest.json").exists():
        store = _Store(out, spec)
        store.open()
        todo = len(set(tasks) - store.done())
    per_task = None
    if time_it and tasks:
        sc = spec.cell_scenario(0)
        short = min(sc.duration, max(100 * sc.dt, 3 * sc.sample_period, sc.sensor.period))
        trial = sc.replace(duration=short)
        n = min(spec.trials_per_task, spec.trials)
        run_task(trial.to_dict(), 0, 0, n)
        start = time.perf_counter()
        run_task(trial.to_dict(), 0, 0, n)
        elapsed = time.perf_counter() - start
        per_task = elapsed * _steps(sc) / _steps(trial)
    return Cost(spec.n_cells, len(tasks), spec.n_cells * spec.trials, agent_steps, per_task, todo)


# ----------------------------------------------------------------- running
ProgressArg = bool | Callable[[int, int], None] | None


def sweep(
    spec_or_path: SweepSpec | Mapping[str, Any] | str | Path,
    out: str | Path,
    *,
    workers: int | None = None,
    scheduler: Any = None,
    progress: ProgressArg = None,
) -> xr.Dataset:
    """Run a sweep (or resume it) and return its per-trial metrics.

    Parameters
    ----------
    spec_or_path : SweepSpec, mapping, path or study name
        The sweep (see :func:`load_sweep_spec` and the module docstring).
    out : path
        Output directory; the tasks already stored there are not recomputed.
    workers : int, optional
        Size of the local Dask cluster of worker processes (one thread
        each); default: every core. ``0`` runs in this process without Dask.
    scheduler : str, distributed.Client or cluster, optional
        An existing Dask cluster: a scheduler address such as
        ``"tcp://10.0.0.5:8786"``, a ``Client``, or a cluster object (its
        ``scheduler_address`` is used). Its workers need ``encircle``
        installed; they return small arrays, and only this process writes
        to ``out``.
    progress : bool or callable, optional
        Show a progress bar with ETA (default: when stderr is a terminal),
        or a function ``progress(done, total)`` called after every stored task.

    Returns
    -------
    xarray.Dataset
        As :func:`load_sweep`; also written to ``out/sweep.nc``.

    Raises
    ------
    ScenarioError
        A bad sweep, or ``out`` holds a different sweep.
    EncircleError
        Some tasks failed with an unexpected error; the others are stored.
    """
    spec = load_sweep_spec(spec_or_path)
    if workers is not None and scheduler is not None:
        raise ScenarioError("workers", "got both workers and scheduler, expected at most one")
    if workers is not None and (isinstance(workers, bool) or workers < 0):
        raise ScenarioError("workers", f"got {workers!r}, expected a whole number >= 0")
    store = _Store(out, spec)
    store.open()
    done = store.done()
    todo = [t for t in spec.tasks() if t not in done]
    if todo:
        with _Reporter(progress, len(spec.tasks()), len(spec.tasks()) - len(todo)) as report:
            if workers == 0 and scheduler is None:
                for task in todo:
                    store.write(task, _task_call(spec, task))
                    report.advance()
            else:
                _run_dask(spec, store, todo, workers, scheduler, report)
    ds = store.assemble()
    _write_dataset(ds, store.dir / "sweep.nc")
    return ds


def _task_args(spec: SweepSpec, task: tuple[int, int, int]) -> tuple[Any, ...]:
    cell, a, b = task
    return spec.cell_scenario(cell).to_dict(), spec.cell_seed(cell), a, b


def _task_call(spec: SweepSpec, task: tuple[int, int, int]) -> dict[str, np.ndarray]:
    return run_task(*_task_args(spec, task))


def _run_dask(
    spec: SweepSpec,
    store: _Store,
    todo: list[tuple[int, int, int]],
    workers: int | None,
    scheduler: Any,
    report: _Reporter,
) -> None:
    from distributed import Client, LocalCluster, as_completed

    from .errors import EncircleError

    cluster = None
    own_client = True
    if scheduler is None:
        cluster = LocalCluster(
            n_workers=workers or os.cpu_count() or 1,
            threads_per_worker=1,
            processes=True,
            dashboard_address=":0",
        )
        client = Client(cluster)
    elif isinstance(scheduler, Client):
        client, own_client = scheduler, False
    else:
        address = getattr(scheduler, "scheduler_address", scheduler)
        try:
            client = Client(address, timeout="20s")
        except (OSError, TimeoutError, ValueError) as exc:
            raise ScenarioError(
                "scheduler", f"got {address!r}, cannot connect to a Dask scheduler there: {exc}"
            ) from None
    failures: list[str] = []
    try:
        prefix = f"encircle-sweep-{spec.digest[:12]}"
        futures = {}
        for task in todo:
            fut = client.submit(
                run_task, *_task_args(spec, task), key=f"{prefix}-{task[0]}-{task[1]}", pure=False
            )
            futures[fut] = task
        for fut in as_completed(futures):
            task = futures[fut]
            if fut.status == "error":
                err = fut.exception()
                failures.append(f"cell {task[0]} trials {task[1]}..{task[2] - 1}: {err!r}")
            else:
                store.write(task, fut.result())
                report.advance()
            fut.release()
    finally:
        if own_client:
            client.close()
        if cluster is not None:
            cluster.close()
    if failures:
        raise EncircleError(
            f"{len(failures)} task(s) failed (the others are stored; run again to retry): "
            + "; ".join(failures[:3])
        )


class _Reporter:
    """Rich progress bar, a user callback, or nothing."""

    def __init__(self, progress: ProgressArg, total: int, done: int) -> None:
        import sys

        self.total = total
        self.done = done
        self.callback = progress if callable(progress) else None
        show = (
            progress if isinstance(progress, bool) else (progress is None and sys.stderr.isatty())
        )
        self.bar: Any = None
        if show and self.callback is None:
            from rich.console import Console
            from rich.progress import (
                BarColumn,
                MofNCompleteColumn,
                Progress,
                TextColumn,
                TimeElapsedColumn,
                TimeRemainingColumn,
            )

            self.bar = Progress(
                TextColumn("sweep"),
                BarColumn(),
                MofNCompleteColumn(),
                TextColumn("tasks"),
                TimeElapsedColumn(),
                TextColumn("ETA"),
                TimeRemainingColumn(),
                console=Console(stderr=True),
            )
            self.task_id = self.bar.add_task("sweep", total=total, completed=done)

    def __enter__(self) -> _Reporter:
        if self.bar is not None:
            self.bar.start()
        return self

    def __exit__(self, *exc: object) -> None:
        if self.bar is not None:
            self.bar.stop()

    def advance(self) -> None:
        self.done += 1
        if self.bar is not None:
            self.bar.advance(self.task_id)
        if self.callback is not None:
            self.callback(self.done, self.total)
