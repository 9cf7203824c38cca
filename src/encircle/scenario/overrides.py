"""``--set key=value`` overrides: typed values, applied by key path, validated once.

An override names a key by its path (``filter.gain``, ``vehicles.offset[0]``)
and gives a TOML literal; the value is set on the scenario's plain data with
the one path setter of :mod:`encircle.scenario.paths` and the result is
validated as a whole, so a refusal is one :class:`~encircle.ScenarioError` line.
"""

from __future__ import annotations

import copy
import tomllib
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from ..errors import ScenarioError
from .load import load_scenario
from .paths import KeyPath, field_at, parse_path, set_path
from .schema import Scenario
from .toml import check_nesting, long_integer_error, nesting_error

__all__ = ["apply_overrides", "parse_override"]

_MOTION = ("target", "motion")
#: Keys of which a scenario has at most one: setting one removes the other.
_EXCLUSIVE: dict[KeyPath, str] = {
    ("vehicles", "initial_poses"): "initial_region",
    ("vehicles", "initial_region"): "initial_poses",
}


def parse_override(item: str, data: Mapping[str, Any] | None = None) -> tuple[str, Any]:
    """Split ``"key=value"`` and type the value.

    The value is read as a TOML literal (``3``, ``0.5``, ``true``, ``[0.2, 0.0]``,
    ``"text"``); anything that is not a TOML literal is taken as a bare string,
    and so is any value of a free-text key (``name``, ``description``) when
    the scenario ``data`` is given.
    """
    key, sep, text = item.partition("=")
    key, text = key.strip(), text.strip()
    if not sep or not key:
        raise ScenarioError("--set", f"got {item!r}, expected key=value (e.g. filter.gain=2.0)")
    try:
        value: Any = tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        value = text
    except RecursionError:
        raise nesting_error(f"--set {key}") from None
    except ValueError:  # an integer beyond Python's int-string limit
        raise long_integer_error(f"--set {key}") from None
    check_nesting(value, f"--set {key}")
    if data is not None and not isinstance(value, str):
        info = field_at(Scenario, parse_path(key, "--set"), data)
        if info is not None and info.annotation is str:
            value = text
    return key, value


def apply_overrides(
    source: Scenario | Mapping[str, Any] | str | Path, overrides: Sequence[str]
) -> Scenario:
    """A scenario with ``key=value`` overrides applied, validated by the schema.

    Parameters
    ----------
    source : Scenario, mapping, path or preset name
        What :func:`~encircle.load_scenario` accepts. A mapping that does not
        validate on its own is overridden as written, so overrides may repair it.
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
        check_nesting(source, "scenario")
        try:
            data = Scenario(**copy.deepcopy(dict(source))).to_dict()
        except ScenarioError:
            data = copy.deepcopy(dict(source))
    else:
        data = load_scenario(source).to_dict()
    parsed: list[tuple[KeyPath, Any]] = []
    for item in overrides:
        key, value = parse_override(item, data)
        parsed.append((parse_path(key, "--set"), value))
    parsed.sort(key=lambda kv: kv[0] != _MOTION)
    for path, value in parsed:
        if path == _MOTION:
            current = data.get("target")
            if not isinstance(current, dict) or current.get("motion", "line") != value:
                data["target"] = {"motion": value}
            continue
        other = _EXCLUSIVE.get(tuple(path[:2])) if len(path) >= 2 else None
        table = data.get("vehicles")
        if other is not None and isinstance(table, dict):
            # A preset resolves initial_region; given poses replace it.
            table.pop(other, None)
        set_path(data, path, value)
    return Scenario(**data)
