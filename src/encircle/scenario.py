"""The scenario schema: every parameter of a run, validated and frozen.

A :class:`Scenario` is built from a mapping with the same shape as a TOML
scenario file (see ``docs/scenario-reference.md``). Validation is strict:
unknown keys are refused with a "did you mean", wrong types and values are
refused with the key path, the value and what was expected, always as one
:class:`~encircle.ScenarioError` line.
"""

from __future__ import annotations

import copy
import difflib
import json
import math
import re
import tomllib
from collections.abc import Mapping, Sequence
from importlib import resources
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    PrivateAttr,
    ValidationError,
    field_validator,
    model_validator,
)

from .errors import ScenarioError
from .graph import TARGET, Graph
from .noise import covariance_matrix
from .targets import CircleTarget, LineTarget, RampTarget, Target, WaypointsTarget

__all__ = [
    "FilterSpec",
    "FormationSpec",
    "GraphSpec",
    "Region",
    "Scenario",
    "SensorSpec",
    "VehiclesSpec",
    "apply_overrides",
    "default_edges",
    "load_preset",
    "load_scenario",
    "preset_names",
    "read_toml",
]

TWO_PI = 2.0 * math.pi


class _Spec(BaseModel):
    model_config = ConfigDict(
        extra="forbid", frozen=True, strict=True, allow_inf_nan=False, validate_default=True
    )


Pair = Annotated[list[float], Field(min_length=2, max_length=2)]


def _is_multiple(a: float, b: float) -> bool:
    """Whether ``a`` is an integer multiple of ``b`` up to round-off."""
    ratio = a / b
    return abs(ratio - round(ratio)) <= 1e-9 * max(1.0, ratio) and round(ratio) >= 1


class Region(_Spec):
    """Box from which initial poses are drawn uniformly, per trial."""

    x: Pair = [-4.0, 0.0]
    y: Pair = [-3.0, 3.0]
    theta: Pair = [0.0, TWO_PI]

    @model_validator(mode="after")
    def _ordered(self) -> Region:
        for name in ("x", "y", "theta"):
            lo, hi = getattr(self, name)
            if lo > hi:
                raise ScenarioError(
                    f"vehicles.initial_region.{name}",
                    f"got [{lo}, {hi}], expected [low, high] with low <= high",
                )
        return self


class VehiclesSpec(_Spec):
    """The team: size, virtual-vehicle offset (6), gains of (14)-(15), initial poses."""

    count: int = Field(6, ge=2)
    offset: Pair = [0.2, 0.0]
    gain: float | list[float] = 1.5
    initial_poses: list[Annotated[list[float], Field(min_length=3, max_length=3)]] | None = None
    initial_region: Region | None = None
    v_max: float | None = Field(None, gt=0)
    omega_max: float | None = Field(None, gt=0)

    @field_validator("offset")
    @classmethod
    def _alpha(cls, value: list[float]) -> list[float]:
        if value[0] == 0.0:
            raise ScenarioError(
                "vehicles.offset[0]",
                "got 0.0, expected alpha != 0 (B in eq. (8) is singular when alpha = 0)",
            )
        return value

    @model_validator(mode="after")
    def _lengths(self) -> VehiclesSpec:
        n = self.count
        if isinstance(self.gain, list):
            if len(self.gain) != n:
                raise ScenarioError(
                    "vehicles.gain",
                    f"got a list of {len(self.gain)} gains, expected one number or "
                    f"{n} (vehicles.count)",
                )
            for i, k in enumerate(self.gain):
                if not k > 0:
                    raise ScenarioError(f"vehicles.gain[{i}]", f"got {k}, expected k_i > 0")
        elif not self.gain > 0:
            raise ScenarioError("vehicles.gain", f"got {self.gain}, expected k_i > 0")
        if self.initial_poses is not None:
            if len(self.initial_poses) != n:
                raise ScenarioError(
                    "vehicles.initial_poses",
                    f"got {len(self.initial_poses)} poses, expected {n} (vehicles.count) "
                    "rows [x, y, theta]",
                )
            if self.initial_region is not None:
                raise ScenarioError(
                    "vehicles.initial_region",
                    "got both initial_poses and initial_region, expected only one",
                )
        return self

    @property
    def gains(self) -> np.ndarray:
        """Per-vehicle gains :math:`k_i`, shape (N,)."""
        return np.broadcast_to(np.asarray(self.gain, dtype=float), (self.count,)).copy()


class FormationSpec(_Spec):
    """Enclosing positions: (16) or the speed-adaptive (25)-(26)."""

    kind: Literal["circle", "speed-adaptive"] = "circle"
    radius: float = Field(2.0, gt=0)
    angles: list[float] | None = None
    k_r: float = Field(10.0, ge=0)
    heading_rule: Literal["mean", "sum", "reference"] = "mean"
    speed_rule: Literal["mean", "sum", "reference"] = "mean"
    tau: float = Field(0.5, gt=0)
    rate: Literal["filtered", "zero"] = "filtered"


class LineSpec(_Spec):
    """Straight line at constant speed."""

    motion: Literal["line"] = "line"
    start: Pair = [0.0, 0.0]
    heading: float = 0.0
    speed: float = Field(0.06, ge=0)


class RampSpec(_Spec):
    """Straight line from rest, speed = acceleration * t (Case 2)."""

    motion: Literal["ramp"]
    start: Pair = [0.0, 0.0]
    heading: float = 0.0
    acceleration: float = Field(0.0012, ge=0)


class CircleSpec(_Spec):
    """Counter-clockwise circle."""

    motion: Literal["circle"]
    center: Pair = [0.0, 0.0]
    radius: float = Field(5.0, gt=0)
    speed: float = Field(0.06, ge=0)
    phase: float = 0.0


class WaypointsSpec(_Spec):
    """Piecewise-linear path at constant speed."""

    motion: Literal["waypoints"]
    points: list[Pair] = Field(min_length=2)
    speed: float = Field(0.06, ge=0)
    loop: bool = False


TargetSpec = Annotated[
    LineSpec | RampSpec | CircleSpec | WaypointsSpec, Field(discriminator="motion")
]


class GraphSpec(_Spec):
    """Edges ``[from, to]``: ``to`` receives ``from``'s information."""

    edges: list[list[int | str]] | None = None
    undirected: bool = False


class FilterSpec(_Spec):
    """The consensus filter (34) on the leaders."""

    enabled: bool = False
    gain: float = Field(5.0, gt=0)
    target_velocity: Literal["measured", "filter"] = "measured"


class SensorSpec(_Spec):
    """Leaders' target measurements (32): covariance W and sensor period."""

    # Any nested list reaches the validator so that a wrong shape gets its own message.
    covariance: float | list[list[float]] = 0.0
    period: float = Field(0.2, gt=0)

    @field_validator("covariance")
    @classmethod
    def _psd(cls, value: float | list[list[float]]) -> float | list[list[float]]:
        covariance_matrix(value, "sensor.covariance")
        return value


def default_edges(n: int) -> list[list[int | str]]:
    """The default graph: leaders {1, 2} and an undirected ring 1-2-...-N-1."""
    edges: list[list[int | str]] = [[TARGET, 1], [TARGET, 2]]
    edges += [[i, i % n + 1] for i in range(1, n + 1)] if n > 2 else [[1, 2]]
    return edges


class Scenario(_Spec):
    """A complete, validated, frozen description of a run.

    Build it with :func:`load_scenario` (or ``Scenario(**mapping)``). The
    fields mirror the scenario file; see the scenario reference for units and
    the paper equation behind each key.
    """

    name: str = "custom"
    description: str = ""
    duration: float = Field(50.0, gt=0)
    dt: float = Field(0.01, gt=0)
    mode: Literal["exact", "sampled"] = "exact"
    sample_period: float = Field(0.2, gt=0)
    allow_unstable: bool = False
    seed: int = Field(0, ge=0)
    vehicles: VehiclesSpec = VehiclesSpec()
    formation: FormationSpec = FormationSpec()
    target: TargetSpec = LineSpec()
    graph: GraphSpec = GraphSpec()
    filter: FilterSpec = FilterSpec()
    sensor: SensorSpec = SensorSpec()

    _graph: Graph = PrivateAttr()

    def __init__(self, **data: Any) -> None:
        try:
            super().__init__(**data)
        except ValidationError as exc:
            raise _convert(exc, data) from None

    @model_validator(mode="before")
    @classmethod
    def _default_motion(cls, data: Any) -> Any:
        # A [target] table without `motion` is a straight line, the default model.
        if isinstance(data, dict) and isinstance(data.get("target"), dict):
            if "motion" not in data["target"]:
                data = {**data, "target": {"motion": "line", **data["target"]}}
        return data

    @model_validator(mode="after")
    def _consistent(self) -> Scenario:
        n = self.vehicles.count
        if self.dt > self.duration:
            raise ScenarioError(
                "dt", f"got {self.dt} s, expected at most duration = {self.duration} s"
            )
        if self.mode == "sampled":
            if self.sample_period > self.duration:
                raise ScenarioError(
                    "sample_period",
                    f"got {self.sample_period} s, expected at most duration = {self.duration} s",
                )
            if not _is_multiple(self.sample_period, self.dt):
                raise ScenarioError(
                    "sample_period",
                    f"got {self.sample_period} s, expected a whole multiple of dt = {self.dt} s",
                )
        sensing = self.filter.enabled or np.any(self.covariance != 0)
        if sensing and not _is_multiple(self.sensor.period, self.dt):
            raise ScenarioError(
                "sensor.period",
                f"got {self.sensor.period} s, expected a whole multiple of dt = {self.dt} s",
            )
        if self.formation.angles is not None and len(self.formation.angles) != n:
            raise ScenarioError(
                "formation.angles",
                f"got {len(self.formation.angles)} angles, expected {n} (vehicles.count)",
            )
        edges = self.graph.edges if self.graph.edges is not None else default_edges(n)
        undirected = self.graph.undirected if self.graph.edges is not None else True
        self._graph = Graph.from_edges(n, edges, undirected=undirected)
        return self

    # ------------------------------------------------------------- built objects
    @property
    def network(self) -> Graph:
        """The validated information-exchange :class:`~encircle.Graph`."""
        return self._graph

    @property
    def angles(self) -> np.ndarray:
        """Assigned angles :math:`a_i`, rad, shape (N,)."""
        if self.formation.angles is not None:
            return np.asarray(self.formation.angles, dtype=float)
        return TWO_PI * np.arange(self.vehicles.count) / self.vehicles.count

    @property
    def covariance(self) -> np.ndarray:
        """Measurement covariance W, m^2, shape (2, 2)."""
        return covariance_matrix(self.sensor.covariance, "sensor.covariance")

    def build_target(self) -> Target:
        """The target motion model described by ``[target]``."""
        t = self.target
        if isinstance(t, LineSpec):
            return LineTarget((t.start[0], t.start[1]), t.heading, t.speed)
        if isinstance(t, RampSpec):
            return RampTarget((t.start[0], t.start[1]), t.heading, t.acceleration)
        if isinstance(t, CircleSpec):
            return CircleTarget((t.center[0], t.center[1]), t.radius, t.speed, t.phase)
        return WaypointsTarget(tuple((p[0], p[1]) for p in t.points), t.speed, t.loop)

    def __eq__(self, other: object) -> bool:
        # The cached Graph compares by identity; scenarios are equal when their fields are.
        return isinstance(other, Scenario) and self.to_dict() == other.to_dict()

    __hash__ = None  # type: ignore[assignment]

    def to_dict(self) -> dict[str, Any]:
        """Plain mapping of every field (defaults included) that rebuilds this scenario."""
        return self.model_dump(mode="python", exclude_none=True)

    def to_toml(self) -> str:
        """The resolved scenario (every key, defaults included) as TOML text.

        ``load_scenario`` of the text (through a file or ``tomllib.loads``)
        rebuilds an equal scenario; floats are written with ``repr`` so they
        round-trip exactly.
        """
        return dumps_toml(self.to_dict())

    def replace(self, **updates: Any) -> Scenario:
        """A copy with dotted-path updates, validated: ``s.replace(**{"filter.gain": 2.0})``."""
        data = self.to_dict()
        for key, value in updates.items():
            set_path(data, key, value)
        return Scenario(**data)


# ---------------------------------------------------------------------- helpers
def set_path(data: dict[str, Any], key: str, value: Any) -> None:
    """Set ``data[a][b] = value`` for ``key = "a.b"``, creating tables on the way."""
    parts = key.split(".")
    node = data
    for i, part in enumerate(parts[:-1]):
        child = node.get(part)
        if child is None:
            child = {}
            node[part] = child
        if not isinstance(child, dict):
            raise ScenarioError(".".join(parts[: i + 1]), f"got {child!r}, expected a table")
        node = child
    node[parts[-1]] = value


def preset_names() -> list[str]:
    """Names of the built-in scenario presets."""
    folder = resources.files("encircle") / "presets"
    return sorted(p.name[:-5] for p in folder.iterdir() if p.name.endswith(".toml"))


def read_toml(path: str | Path, *, label: str | None = None) -> dict[str, Any]:
    """Parse a TOML file; a syntax error becomes a ScenarioError with line and column."""
    where = label or str(path)
    try:
        text = Path(path).read_text(encoding="utf-8")
    except OSError as exc:
        raise ScenarioError("", f"cannot read scenario file {where}: {exc.strerror}") from None
    except UnicodeDecodeError:
        raise ScenarioError("", f"cannot read scenario file {where}: not UTF-8 text") from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError("", f"{where}: invalid TOML: {exc}") from None


def load_preset(name: str) -> Scenario:
    """A built-in preset by name (see :func:`preset_names`)."""
    names = preset_names()
    if name not in names:
        close = difflib.get_close_matches(name, names, n=1, cutoff=0.5)
        hint = f"; did you mean '{close[0]}'?" if close else ""
        raise ScenarioError(
            "scenario", f"got {name!r}, expected a file or a preset ({', '.join(names)}){hint}"
        )
    res = resources.files("encircle") / "presets" / f"{name}.toml"
    return Scenario(**tomllib.loads(res.read_text(encoding="utf-8")))


def load_scenario(source: Scenario | Mapping[str, Any] | str | Path) -> Scenario:
    """Build a validated :class:`Scenario`.

    Parameters
    ----------
    source : Scenario, mapping, path or preset name
        A mapping with the scenario-file schema, a path to a TOML file, or
        the name of a built-in preset (``paper-sim-case1``, ``paper-sim-case2``,
        ``paper-experiment``). A Scenario is returned as is.

    Raises
    ------
    ScenarioError
        One line naming the key path, the value and what was expected.
    """
    if isinstance(source, Scenario):
        return source
    if isinstance(source, Mapping):
        return Scenario(**dict(source))
    if isinstance(source, str | Path):
        path = Path(source)
        if path.suffix == ".toml" or path.exists():
            if not path.exists():
                raise ScenarioError("scenario", f"got {str(source)!r}, no such file")
            return Scenario(**read_toml(path))
        return load_preset(str(source))
    raise ScenarioError(
        "scenario", f"got {type(source).__name__}, expected a Scenario, mapping, path or preset"
    )


# ------------------------------------------------------------ TOML and --set
_BARE_KEY = re.compile(r"[A-Za-z0-9_-]+")


def _toml_key(key: str) -> str:
    return key if _BARE_KEY.fullmatch(key) else json.dumps(key, ensure_ascii=False)


def _toml_value(value: Any) -> str:
    # JSON string escapes are a subset of TOML basic-string escapes.
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if math.isnan(value):
            return "nan"
        if math.isinf(value):
            return "inf" if value > 0 else "-inf"
        return repr(value)
    if isinstance(value, str):
        return json.dumps(value, ensure_ascii=False)
    if isinstance(value, Mapping):
        inner = ", ".join(f"{_toml_key(str(k))} = {_toml_value(v)}" for k, v in value.items())
        return "{ " + inner + " }" if inner else "{}"
    if isinstance(value, list | tuple):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    raise TypeError(f"cannot write {type(value).__name__} as TOML")


def dumps_toml(data: Mapping[str, Any]) -> str:
    """A mapping as TOML: scalars and arrays first, then one ``[table]`` per mapping.

    Nested mappings become dotted tables (``[vehicles.initial_region]``);
    mappings inside arrays become inline tables.
    """
    lines: list[str] = []

    def table(node: Mapping[str, Any], prefix: str) -> None:
        subtables = [(k, v) for k, v in node.items() if isinstance(v, Mapping)]
        for key, value in node.items():
            if not isinstance(value, Mapping):
                lines.append(f"{_toml_key(str(key))} = {_toml_value(value)}")
        for key, value in subtables:
            name = f"{prefix}.{_toml_key(str(key))}" if prefix else _toml_key(str(key))
            lines.extend(["", f"[{name}]"])
            table(value, name)

    table(data, "")
    return "\n".join(lines).lstrip("\n") + "\n"


_PATH_PART = re.compile(r"([A-Za-z_][A-Za-z0-9_-]*)((?:\[\d+\])*)")


def _parse_key(key: str) -> list[str | int]:
    """``"vehicles.offset[0]"`` -> ``["vehicles", "offset", 0]``."""
    parts: list[str | int] = []
    for piece in key.split("."):
        match = _PATH_PART.fullmatch(piece.strip())
        if match is None:
            raise ScenarioError(
                "--set", f"got key {key!r}, expected a dotted path like vehicles.offset[0]"
            )
        parts.append(match.group(1))
        parts.extend(int(i) for i in re.findall(r"\[(\d+)\]", match.group(2)))
    return parts


def _schema_wants_str(parts: Sequence[str | int], data: Mapping[str, Any]) -> bool:
    """Whether the schema types the key at ``parts`` as free text (``name``, ``description``)."""
    if not parts or not isinstance(parts[-1], str) or any(isinstance(p, int) for p in parts):
        return False
    model = _model_at(tuple(parts[:-1]), data)
    info = model.model_fields.get(parts[-1]) if model is not None else None
    return info is not None and info.annotation is str


def parse_override(item: str, data: Mapping[str, Any] | None = None) -> tuple[str, Any]:
    """Split ``"key=value"`` and type the value.

    The value is read as a TOML literal (``3``, ``0.5``, ``true``, ``[0.2, 0.0]``,
    ``"text"``); anything that is not a TOML literal is taken as a bare string,
    and so is any value of a free-text key.
    """
    key, sep, text = item.partition("=")
    key, text = key.strip(), text.strip()
    if not sep or not key:
        raise ScenarioError("--set", f"got {item!r}, expected key=value (e.g. filter.gain=2.0)")
    try:
        value: Any = tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        value = text
    if data is not None and not isinstance(value, str):
        if _schema_wants_str(_parse_key(key), data):
            value = text
    return key, value


def _format_parts(parts: Sequence[str | int]) -> str:
    return _format_path(tuple(parts))


def _set_parts(data: dict[str, Any], parts: Sequence[str | int], value: Any) -> None:
    """Set the value at a parsed path, creating tables on the way; lists are indexed."""
    node: Any = data
    for i, part in enumerate(parts):
        last = i == len(parts) - 1
        here = _format_parts(parts[: i + 1])
        if isinstance(part, int):
            if not isinstance(node, list):
                where = _format_parts(parts[:i])
                raise ScenarioError(where, f"got {node!r}, expected a list to index")
            if part >= len(node):
                raise ScenarioError(
                    here, f"index {part} out of range: the list has {len(node)} items"
                )
            if last:
                node[part] = value
            else:
                node = node[part]
            continue
        if not isinstance(node, dict):
            where = _format_parts(parts[:i])
            raise ScenarioError(where, f"got {node!r}, expected a table")
        if last:
            node[part] = value
        elif isinstance(parts[i + 1], int):
            if part not in node:
                raise ScenarioError(
                    here,
                    f"is not set, so it cannot be indexed; set the whole list, e.g. {here}=[...]",
                )
            node = node[part]
        else:
            node = node.setdefault(part, {})


def apply_overrides(
    source: Scenario | Mapping[str, Any] | str | Path, overrides: Sequence[str]
) -> Scenario:
    """A scenario with ``key=value`` overrides applied, validated by the schema.

    Parameters
    ----------
    source : Scenario, mapping, path or preset name
        What :func:`load_scenario` accepts. A mapping that does not validate
        on its own is overridden as written, so overrides may repair it.
    overrides : sequence of str
        ``"dotted.path=value"``, list items by index (``vehicles.offset[0]=0.3``);
        values typed as in :func:`parse_override`. A change of ``target.motion``
        is applied first and starts the ``[target]`` table afresh (every motion
        model has its own keys); the others apply in order.

    Raises
    ------
    ScenarioError
        A malformed override, an unknown key (with "did you mean"), or an
        invalid value, as one line naming the key path.
    """
    data: dict[str, Any]
    if isinstance(source, Mapping):
        try:
            data = Scenario(**copy.deepcopy(dict(source))).to_dict()
        except ScenarioError:
            data = copy.deepcopy(dict(source))
    else:
        data = load_scenario(source).to_dict()
    parsed = [parse_override(item, data) for item in overrides]
    parsed.sort(key=lambda kv: _parse_key(kv[0]) != ["target", "motion"])
    for key, value in parsed:
        parts = _parse_key(key)
        if parts == ["target", "motion"]:
            current = data.get("target")
            if not isinstance(current, dict) or current.get("motion", "line") != value:
                data["target"] = {"motion": value}
            continue
        _set_parts(data, parts, value)
    return Scenario(**data)


# ------------------------------------------------------------- error conversion
_SPEC_OF: dict[tuple[str, ...], type[BaseModel]] = {}
_TARGET_SPECS: dict[str, type[BaseModel]] = {
    "line": LineSpec,
    "ramp": RampSpec,
    "circle": CircleSpec,
    "waypoints": WaypointsSpec,
}


def _format_path(loc: tuple[Any, ...]) -> str:
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        else:
            out += ("." if out else "") + str(part)
    return out


def _model_at(loc: tuple[Any, ...], data: Mapping[str, Any]) -> type[BaseModel] | None:
    """The spec class that owns the key at ``loc`` (for listing valid keys)."""
    model: type[BaseModel] | None = Scenario
    node: Any = data
    for part in loc:
        if model is None:
            return None
        if part == "target" and model is Scenario:
            motion = node.get("target", {}).get("motion", "line") if isinstance(node, dict) else ""
            model = _TARGET_SPECS.get(str(motion))
            node = node.get("target", {}) if isinstance(node, dict) else {}
            continue
        info = model.model_fields.get(str(part))
        if info is None:
            return None
        ann = info.annotation
        nxt = None
        for cand in (VehiclesSpec, FormationSpec, GraphSpec, FilterSpec, SensorSpec, Region):
            if ann is cand or (hasattr(ann, "__args__") and cand in getattr(ann, "__args__", ())):
                nxt = cand
        model = nxt
        node = node.get(part, {}) if isinstance(node, dict) else {}
    return model


def _clean_loc(loc: tuple[Any, ...]) -> tuple[Any, ...]:
    """Drop pydantic's union-member tags (``target.line.speed`` -> ``target.speed``)."""
    out: list[Any] = []
    for i, part in enumerate(loc):
        if i == 1 and loc[0] == "target" and part in _TARGET_SPECS:
            continue
        if isinstance(part, str) and (
            part in ("float", "int", "str", "list[float]", "bool")
            or part.startswith(("list[", "function-"))
        ):
            continue
        out.append(part)
    return tuple(out)


def _convert(exc: ValidationError, data: Mapping[str, Any]) -> ScenarioError:
    """Turn pydantic's report into one :class:`ScenarioError` line."""
    errors = exc.errors()
    for err in errors:
        ctx = err.get("ctx") or {}
        inner = ctx.get("error")
        if isinstance(inner, ScenarioError):
            return inner
    # Prefer the most informative error: unknown keys first, then the shortest path.
    errors.sort(key=lambda e: (e["type"] != "extra_forbidden", len(e["loc"])))
    err = errors[0]
    loc = _clean_loc(tuple(err["loc"]))
    path = _format_path(loc)
    kind = err["type"]
    value = err.get("input")
    if kind == "extra_forbidden":
        model = _model_at(loc[:-1], data)
        valid = sorted(model.model_fields) if model is not None else []
        key = str(loc[-1])
        close = difflib.get_close_matches(key, valid, n=1, cutoff=0.6)
        hint = f"; did you mean '{close[0]}'?" if close else ";"
        where = _format_path(loc[:-1]) or "the scenario"
        if where == "target" and isinstance(data.get("target"), dict):
            where = f"target (motion '{data['target'].get('motion', 'line')}')"
        return ScenarioError(
            path,
            f"unknown key '{key}' in {where}{hint} valid keys: {', '.join(valid)}",
        )
    if kind == "union_tag_invalid":
        return ScenarioError(
            f"{path}.motion",
            f"got {ctx_get(err, 'tag')!r}, expected one of {', '.join(_TARGET_SPECS)}",
        )
    if kind == "missing":
        return ScenarioError(path, "missing, expected a value for this required key")
    msg = err["msg"]
    if msg.startswith("Value error, "):
        msg = msg[len("Value error, ") :]
    expected = msg[0].lower() + msg[1:] if msg else "a valid value"
    expected = expected.replace("input should be", "expected")
    return ScenarioError(path, f"got {value!r}, {expected}")


def ctx_get(err: Mapping[str, Any], key: str) -> Any:
    ctx = err.get("ctx") or {}
    return ctx.get(key)
