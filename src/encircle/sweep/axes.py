"""One dimension of a sweep: its keys and the values they take along it.

An ``[axes]`` or ``[zip]`` entry is a list of values, a numeric range
``{ start, stop, num[, scale] }`` or ``{ start, stop, step }``, or
``{ values[, labels] }`` for values that are not plain numbers (edge lists):
a range with ``num`` is ``numpy.linspace``/``numpy.geomspace`` and one with
``step`` is ``start + k * step`` up to ``stop``, each value rounded to 12
significant digits so that 0.1 + 0.2 is written 0.3.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from ..errors import ScenarioError
from ..jsondata import to_json_data

__all__ = ["RANGE_KEYS", "Axis", "AxisValues", "axis_values", "scalar_kind"]

#: Keys of an axis table.
#: Most values one axis may take (a range with a tiny step is refused, not built).
MAX_AXIS_VALUES = 100_000
RANGE_KEYS = ("labels", "num", "scale", "start", "step", "stop", "values")


@dataclass(frozen=True)
class Axis:
    """One dimension of the sweep: one key (``[axes]``) or several zipped keys.

    Attributes
    ----------
    dim : str
        Dimension name: the key path, or ``"zip"`` / ``"zip.NAME"`` for a
        group of zipped keys.
    table : str
        ``"axes"``, ``"zip"`` or ``"zip.NAME"`` (for error messages).
    keys : tuple of str
        Key paths set along this dimension.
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
        """``key=value`` for every key at position ``i`` (labels for non-scalar values)."""
        return ", ".join(
            f"{key}={self.coordinate(k)[i]}" if self.labels[k] else f"{key}={self.values[k][i]!r}"
            for k, key in enumerate(self.keys)
        )


@dataclass(frozen=True)
class AxisValues:
    """The parsed entry of one key: its values, their labels and their spacing."""

    values: tuple[Any, ...]
    labels: tuple[str, ...] | None
    scale: Literal["linear", "log"]


def scalar_kind(values: Sequence[Any]) -> str | None:
    """``"number"``, ``"bool"`` or ``"str"`` when the values make a plain coordinate."""
    if all(isinstance(v, bool) for v in values):
        return "bool"
    if all(isinstance(v, int | float) and not isinstance(v, bool) for v in values):
        return "number"
    if all(isinstance(v, str) for v in values):
        return "str"
    return None


def axis_values(spec: Any, path: str) -> AxisValues:
    """Parse the entry ``spec`` of the axis key ``path`` (e.g. ``"axes.filter.gain"``).

    Raises
    ------
    ScenarioError
        Naming ``path``: an empty axis, a malformed range, or labels that do
        not match the values.
    """
    scale: Literal["linear", "log"] = "linear"
    labels: tuple[str, ...] | None = None
    if isinstance(spec, np.ndarray):
        spec = spec.tolist()
    if isinstance(spec, list | tuple):
        values = list(spec)
    elif isinstance(spec, Mapping):
        unknown = [k for k in spec if k not in RANGE_KEYS]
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
    if labels is None and not scalar_kind(values):
        labels = tuple(json.dumps(to_json_data(v), separators=(",", ":")) for v in values)
    return AxisValues(tuple(values), labels, scale)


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


def _clean_number(x: float) -> float:
    """Round to 12 significant digits: 0.30000000000000004 -> 0.3."""
    return float(f"{x:.12g}")


def _number(spec: Mapping[str, Any], key: str, path: str) -> float:
    if key not in spec:
        raise ScenarioError(f"{path}.{key}", "missing, expected a number for this range")
    value = spec[key]
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise ScenarioError(f"{path}.{key}", f"got {value!r}, expected a finite number")
    return value


def _range(spec: Mapping[str, Any], path: str) -> tuple[list[Any], Literal["linear", "log"]]:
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
        if count > MAX_AXIS_VALUES:
            raise ScenarioError(
                f"{path}.step",
                f"got {step}, which gives {count:.3g} values from {start} to {stop}; expected "
                f"at most {MAX_AXIS_VALUES:,} values (a larger step)",
            )
        ints = all(isinstance(spec[k], int) for k in ("start", "step"))
        values = [
            start + k * step if ints else _clean_number(start + k * step) for k in range(count)
        ]
        return values, "linear"
    num = spec.get("num")
    if isinstance(num, bool) or not isinstance(num, int) or num < 0:
        raise ScenarioError(f"{path}.num", f"got {num!r}, expected a whole number of values")
    if num > MAX_AXIS_VALUES:
        raise ScenarioError(f"{path}.num", f"got {num}, expected at most {MAX_AXIS_VALUES:,}")
    scale = spec.get("scale", "linear")
    if scale == "log":
        if start <= 0 or stop <= 0:
            raise ScenarioError(path, f"got start {start}, stop {stop}, expected both > 0 for log")
        return [_clean_number(float(v)) for v in np.geomspace(start, stop, num)], "log"
    if scale == "linear":
        return [_clean_number(float(v)) for v in np.linspace(start, stop, num)], "linear"
    raise ScenarioError(f"{path}.scale", f"got {scale!r}, expected 'linear' or 'log'")
