r"""Sweep files: a base scenario, fixed overrides, axes over key paths, trials and seeds.

A sweep file names a base scenario, fixed overrides, and axes over scenario
keys given by key path (``filter.gain``, ``vehicles.offset[0]``). The cells
are the cartesian product of the ``[axes]`` with one dimension for each group
of ``[zip]`` axes (the axes of a group vary together)::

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
    [zip]                         # the unnamed group: dimension "zip"
    "vehicles.gain" = [0.3, 0.6]
    "sample_period" = [0.2, 0.1]
    [zip.noise]                   # a named group: dimension "zip.noise"
    "sensor.covariance" = [0.001, 0.01, 0.1]
    "filter.gain" = [1.0, 2.0, 5.0]

A sub-table of ``[zip]`` is a named group when its name is not a table of
the scenario (``[zip.filter] gain = [...]`` is the key ``filter.gain`` of the
unnamed group) and its keys are not those of a range table (a range table
is a value). The dimensions are ordered as written: the ``[axes]`` keys,
then the unnamed group, then the named groups.

Seeds. Cell :math:`c` (flat C-order index over the axes) runs with the root
seed drawn from ``SeedSequence(seed, spawn_key=(c,))``, and trial :math:`i`
of that cell draws from ``SeedSequence(root, spawn_key=(i,))`` inside
:func:`~encircle.simulate`. The task decomposition (``trials_per_task``) is
part of the sweep file, so every number depends on the file alone, never on
the scheduling, the number of workers or on resumption.
"""

from __future__ import annotations

import hashlib
import json
import math
import re
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import InputError, ScenarioError, shown
from ..jsondata import to_json_data
from ..plan import check_run_size, check_sampled_stability, make_plan
from ..scenario import Scenario, load_scenario, read_toml
from ..scenario.load import packaged_file, packaged_names
from ..scenario.messages import closest, did_you_mean, table_name
from ..scenario.paths import format_path, key_paths, parse_path, spec_at
from ..scenario.schema import MAX_SEED
from .axes import RANGE_KEYS, Axis, axis_values
from .cluster import ClusterProfile, cluster_profile

__all__ = [
    "ZIP_DIM",
    "SweepSpec",
    "Task",
    "cell_seed",
    "digest",
    "is_zip_dim",
    "load_sweep_spec",
    "study_names",
    "study_path",
]

#: Name of the dimension of the unnamed ``[zip]`` group; a named group NAME has ``zip.NAME``.
ZIP_DIM = "zip"
_TOP_KEYS = (
    "axes",
    "base",
    "cluster",
    "description",
    "name",
    "seed",
    "set",
    "trials",
    "trials_per_task",
    "zip",
)


def is_zip_dim(dim: str) -> bool:
    """Whether the sweep dimension ``dim`` is a group of zipped keys (``zip``, ``zip.NAME``)."""
    return dim == ZIP_DIM or dim.startswith(f"{ZIP_DIM}.")


@dataclass(frozen=True, order=True)
class Task:
    """Trials ``first .. stop - 1`` of cell ``cell``: the unit of work and of storage."""

    cell: int
    first: int
    stop: int

    @property
    def trials(self) -> int:
        return self.stop - self.first


def digest(data: Any) -> str:
    """SHA-256 of the canonical JSON text of ``data`` (sorted keys, no spaces)."""
    text = json.dumps(to_json_data(data), sort_keys=True, separators=(",", ":"), allow_nan=False)
    return hashlib.sha256(text.encode()).hexdigest()


def cell_seed(seed: int, cell: int) -> int:
    """Root seed of cell ``cell``: 63 bits of ``SeedSequence(seed, spawn_key=(cell,))``."""
    state = np.random.SeedSequence(seed, spawn_key=(cell,)).generate_state(1, np.uint64)
    return int(state[0]) >> 1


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
    #: The ``[cluster]`` table: where the sweep may run (not part of its numbers).
    cluster: ClusterProfile | None = None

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
        """The settings of cell ``cell`` in words (``"base"`` for a sweep without axes)."""
        pos = self.position(cell)
        return "; ".join(a.describe(i) for a, i in zip(self.axes, pos, strict=True)) or "base"

    def cell_scenario(self, cell: int) -> Scenario:
        """The validated scenario of cell ``cell``."""
        assign = self.assignment(cell)
        return self.base.replace(**assign) if assign else self.base

    def cell_seed(self, cell: int) -> int:
        """Root seed passed to :func:`~encircle.simulate` for cell ``cell``."""
        return cell_seed(self.seed, cell)

    def tasks(self) -> list[Task]:
        """Every task, in cell order."""
        step = self.trials_per_task
        return [
            Task(c, a, min(a + step, self.trials))
            for c in range(self.n_cells)
            for a in range(0, self.trials, step)
        ]

    def fingerprint(self) -> dict[str, Any]:
        """Everything the numbers depend on, as plain JSON data."""
        return {
            "base": to_json_data(self.base.to_dict()),
            "trials": self.trials,
            "seed": self.seed,
            "trials_per_task": self.trials_per_task,
            "axes": [
                {
                    "dim": a.dim,
                    "keys": list(a.keys),
                    "values": to_json_data([list(v) for v in a.values]),
                    "labels": [list(x) if x else None for x in a.labels],
                }
                for a in self.axes
            ],
        }

    @property
    def digest(self) -> str:
        """SHA-256 of :meth:`fingerprint`."""
        return digest(self.fingerprint())

    @classmethod
    def from_fingerprint(
        cls, fingerprint: Mapping[str, Any], *, name: str, source: str, base_label: str
    ) -> SweepSpec:
        """The sweep a :meth:`fingerprint` describes (as stored in a sweep's manifest).

        The fingerprint holds what the numbers depend on, not how a range
        was spaced, so every axis of the rebuilt sweep has the scale "linear".
        """
        axes = tuple(
            Axis(
                a["dim"],
                a["dim"] if is_zip_dim(a["dim"]) else "axes",
                tuple(a["keys"]),
                tuple(tuple(v) for v in a["values"]),
                tuple(tuple(x) if x else None for x in a["labels"]),
                tuple("linear" for _ in a["keys"]),
            )
            for a in fingerprint["axes"]
        )
        return cls(
            base=load_scenario(fingerprint["base"]),
            base_label=base_label,
            trials=fingerprint["trials"],
            seed=fingerprint["seed"],
            trials_per_task=fingerprint["trials_per_task"],
            axes=axes,
            overrides={},
            name=name,
            source=source,
        )


# ------------------------------------------------------------------ parsing
def study_names() -> list[str]:
    """Names of the built-in studies (sweep files shipped with the package)."""
    return packaged_names("studies")


def study_path(name: str) -> Path:
    """Path of the built-in study ``name`` (see :func:`study_names`)."""
    return packaged_file("studies", name, "study", "a built-in study")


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
            hint = did_you_mean(key, _TOP_KEYS, cutoff=0.5) or ";"
            raise ScenarioError(
                key,
                f"unknown key '{key}' in the sweep file{hint} valid keys: {', '.join(_TOP_KEYS)}",
            )
    if "base" not in data:
        raise ScenarioError("base", "missing, expected a preset name or a scenario file path")
    base, label = _load_base(data["base"], folder)
    trials = _whole(data.get("trials", 1), "trials", 1)
    seed = _whole(data.get("seed", 0), "seed", 0, MAX_SEED)
    per_task = _whole(data.get("trials_per_task", trials), "trials_per_task", 1)
    per_task = min(per_task, trials)

    overrides = _flatten(_table(data.get("set", {}), "set"), leaf_tables=False)
    for key, value in overrides.items():
        _check_key(base, key, "set")
        try:
            base = base.replace(**{key: value})
        except ScenarioError as exc:
            raise ScenarioError(f"set.{key}", f"value {value!r} refused: {exc}") from None

    cart = _flatten(_table(data.get("axes", {}), "axes"), leaf_tables=True)
    groups = _zip_groups(base, _table(data.get("zip", {}), "zip"))
    if ZIP_DIM in cart:
        raise ScenarioError("axes.zip", "'zip' is not a scenario key (the [zip] table is separate)")
    seen: dict[str, str] = {key: "axes" for key in cart}
    for key in cart:
        if key in overrides:
            raise ScenarioError(f"axes.{key}", "got the key in both [set] and [axes], expected one")
    for dim, zipped in groups.items():
        for key in zipped:
            if key in seen:
                raise ScenarioError(
                    f"{dim}.{key}",
                    f"got the key in both [{seen[key]}] and [{dim}], expected one",
                )
            if key in overrides:
                raise ScenarioError(
                    f"{dim}.{key}", f"got the key in both [set] and [{dim}], expected one"
                )
            seen[key] = dim
    axes: list[Axis] = []
    for key, entry in cart.items():
        _check_key(base, key, "axes")
        parsed = axis_values(entry, f"axes.{key}")
        axes.append(Axis(key, "axes", (key,), (parsed.values,), (parsed.labels,), (parsed.scale,)))
    axes.extend(_zip_axis(base, dim, zipped) for dim, zipped in groups.items())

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
        cluster=cluster_profile(data["cluster"]) if "cluster" in data else None,
    )
    _check_size(spec)
    _validate_cells(spec)
    return spec


#: Most cells and tasks a sweep may have: beyond, even listing them does not fit.
MAX_CELLS = 1_000_000
MAX_TASKS = 10_000_000


def _check_size(spec: SweepSpec) -> None:
    """Refuse, from the sizes alone, a sweep whose cells or tasks could not even be listed."""
    cells = spec.n_cells
    tasks = cells * -(-spec.trials // spec.trials_per_task)
    if cells > MAX_CELLS:
        raise InputError(
            "axes", f"got {cells:,} cells, expected at most {MAX_CELLS:,} (fewer axis values)"
        )
    if tasks > MAX_TASKS:
        raise InputError(
            "trials",
            f"got {spec.trials:,} trials x {cells:,} cells in {tasks:,} tasks, expected at most "
            f"{MAX_TASKS:,} tasks (fewer trials, or a larger trials_per_task)",
        )


#: A named ``[zip.NAME]`` group: a plain name.
_GROUP_NAME = re.compile(r"[A-Za-z_][A-Za-z0-9_-]*")


def _zip_groups(base: Scenario, table: Mapping[str, Any]) -> dict[str, dict[str, Any]]:
    """The ``[zip]`` table as its groups: dimension name -> flat key paths and their entries.

    The plain keys (and the sub-tables named after a scenario table, and the
    range tables) make the unnamed group ``zip``; every other sub-table is the
    named group ``zip.NAME``. The unnamed group comes first, then the named
    ones in the order written.
    """
    data = base.to_dict()
    plain: dict[str, Any] = {}
    named: dict[str, dict[str, Any]] = {}
    for name, value in table.items():
        if (
            isinstance(value, Mapping)
            and value
            and not _is_leaf_table(value)
            and _GROUP_NAME.fullmatch(name)
            and spec_at(Scenario, (name,), data) is None
        ):
            named[f"{ZIP_DIM}.{name}"] = _flatten(value, leaf_tables=True)
        elif isinstance(value, Mapping) and not value and "." not in name:
            raise ScenarioError(f"zip.{name}", "got an empty table, expected zipped keys in it")
        else:
            plain[name] = value
    groups = {ZIP_DIM: _flatten(plain, leaf_tables=True)} if plain else {}
    groups.update(named)
    return groups


def _zip_axis(base: Scenario, dim: str, zipped: Mapping[str, Any]) -> Axis:
    """The one dimension ``dim`` of a group of zipped keys, which must have equal lengths."""
    keys = list(zipped)
    parsed = []
    for key, entry in zipped.items():
        _check_key(base, key, dim)
        parsed.append(axis_values(entry, f"{dim}.{key}"))
        if len(parsed[-1].values) != len(parsed[0].values):
            raise ScenarioError(
                f"{dim}.{key}",
                f"got {len(parsed[-1].values)} values, expected {len(parsed[0].values)} like "
                f"{dim}.{keys[0]} (zipped axes vary together and must have equal lengths)",
            )
    return Axis(
        dim,
        dim,
        tuple(keys),
        tuple(p.values for p in parsed),
        tuple(p.labels for p in parsed),
        tuple(p.scale for p in parsed),
    )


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


#: Most trials of a cell (beyond, the tasks could not even be listed; see MAX_TASKS).
MAX_TRIALS = 10_000_000


def _whole(value: Any, path: str, low: int, high: int = MAX_TRIALS) -> int:
    whole = not isinstance(value, bool) and isinstance(value, int | np.integer)
    if not whole or value < low:
        raise ScenarioError(path, f"got {shown(value)}, expected a whole number >= {low}")
    if value > high:
        raise ScenarioError(path, f"got {shown(value)}, expected at most {high:.4g}")
    return int(value)


def _table(value: Any, path: str) -> dict[str, Any]:
    if not isinstance(value, Mapping):
        raise ScenarioError(path, f"got {value!r}, expected a table of key paths")
    return dict(value)


def _is_leaf_table(value: Mapping[str, Any]) -> bool:
    return bool(value) and any(k in RANGE_KEYS for k in value)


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


def _check_key(base: Scenario, key: str, table: str) -> None:
    """Refuse a key path that names no field of the scenario schema.

    List indices (``vehicles.offset[0]``) are checked when the cells are
    built, against the list each cell holds.
    """
    label = f"{table}.{key}"
    parts = parse_path(key, label)
    data = base.to_dict()
    for i, part in enumerate(parts):
        if isinstance(part, int):
            continue
        model = spec_at(Scenario, parts[:i], data)
        if model is None:
            where = format_path(parts[:i])
            raise ScenarioError(label, f"unknown key path: '{where}' is a value, not a table")
        if part not in model.model_fields:
            fields = sorted(model.model_fields)
            close = closest(key, key_paths(Scenario, data), cutoff=0.5)
            if close is None:
                near = closest(part, fields)
                close = format_path((*parts[:i], near)) if near else None
            hint = f"; did you mean '{close}'?" if close else ""
            raise ScenarioError(
                label,
                f"unknown key path: no key '{part}' in {table_name(Scenario, parts[:i], data)}"
                f"{hint} (valid keys: {', '.join(fields)})",
            )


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
    checked: set[str] = set()
    for cell in range(spec.n_cells):
        try:
            sc = spec.cell_scenario(cell)
            # A task runs trials_per_task trials, keeping metrics only.
            check_run_size(sc, spec.trials_per_task, "metrics")
            if sc.mode == "sampled" and not sc.allow_unstable:
                # Stability depends on graph, gains, period and filter gain only.
                key = digest(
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
