"""Key paths into scenario data: parsed, walked through the schema, and set.

A key path names one value of a scenario file by its tables and, inside
list values, by item index: ``"vehicles.offset[0]"`` is the path
``("vehicles", "offset", 0)``. This module is the one place that parses
such paths (:func:`parse_path`), finds the spec class that owns a table
(:func:`spec_at`, which follows a tagged union such as ``[target]`` by the
tag in the data) and sets a value by path on plain data (:func:`set_path`).
``Scenario.replace``, ``--set`` overrides and sweep axes all go through it.
"""

from __future__ import annotations

import re
import types
import typing
from collections.abc import Mapping, Sequence
from typing import Any

from pydantic import BaseModel
from pydantic.fields import FieldInfo

from ..errors import ScenarioError

__all__ = [
    "KeyPath",
    "field_at",
    "format_path",
    "key_paths",
    "parse_path",
    "set_path",
    "spec_at",
    "table_spec",
    "tagged_members",
]

#: A parsed key path: table and field names, and list indices.
KeyPath = tuple[str | int, ...]

_PART = re.compile(r"([A-Za-z_][A-Za-z0-9_-]*)((?:\[\d+\])*)")
_INDEX = re.compile(r"\[(\d+)\]")


def parse_path(key: str, label: str = "key") -> KeyPath:
    """``"vehicles.offset[0]"`` -> ``("vehicles", "offset", 0)``.

    Raises
    ------
    ScenarioError
        Under ``label`` (e.g. ``"--set"``) when ``key`` is not a dotted path.
    """
    parts: list[str | int] = []
    for piece in key.split("."):
        match = _PART.fullmatch(piece.strip())
        if match is None:
            raise ScenarioError(
                label, f"got key {key!r}, expected a dotted path like vehicles.offset[0]"
            )
        parts.append(match.group(1))
        parts.extend(int(i) for i in _INDEX.findall(match.group(2)))
    return tuple(parts)


def format_path(path: Sequence[Any]) -> str:
    """``("vehicles", "offset", 0)`` -> ``"vehicles.offset[0]"``."""
    out = ""
    for part in path:
        if isinstance(part, int):
            out += f"[{part}]"
        else:
            out += ("." if out else "") + str(part)
    return out


def set_path(data: dict[str, Any], path: str | KeyPath, value: Any) -> None:
    """Set the value at ``path`` in plain scenario data, in place.

    Missing (or ``None``) tables on the way are created. A list item is
    addressed by its index and must exist: a list grows only by setting it whole.

    Raises
    ------
    ScenarioError
        Naming the path: a value where a table or a list was expected, an
        index out of range, or an index into a list that is not set.
    """
    parts = parse_path(path) if isinstance(path, str) else tuple(path)
    node: Any = data
    for i, part in enumerate(parts):
        last = i == len(parts) - 1
        here = format_path(parts[: i + 1])
        if isinstance(part, int):
            if not isinstance(node, list):
                raise ScenarioError(
                    format_path(parts[:i]), f"got {node!r}, expected a list to index"
                )
            if part >= len(node):
                raise ScenarioError(
                    here, f"index {part} out of range: the list has {len(node)} items"
                )
        elif not isinstance(node, dict):
            raise ScenarioError(format_path(parts[:i]), f"got {node!r}, expected a table")
        if last:
            node[part] = value
        elif isinstance(part, int):
            node = node[part]
        elif isinstance(parts[i + 1], int):
            if node.get(part) is None:
                raise ScenarioError(
                    here,
                    f"is not set, so it cannot be indexed; set the whole list, e.g. {here}=[...]",
                )
            node = node[part]
        else:
            if node.get(part) is None:
                node[part] = {}
            node = node[part]


# ---------------------------------------------------------------- the schema walk
def _models_in(annotation: Any) -> list[type[BaseModel]]:
    """Spec classes a field may hold as a table: the class, or the classes of a union."""
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return [annotation]
    if typing.get_origin(annotation) in (typing.Union, types.UnionType):
        return [m for arg in typing.get_args(annotation) for m in _models_in(arg)]
    return []


def tagged_members(info: FieldInfo) -> dict[str, type[BaseModel]]:
    """The members of a tagged-union field by tag (``{"line": LineSpec, ...}``); else empty."""
    tag = info.discriminator
    if not isinstance(tag, str):
        return {}
    out: dict[str, type[BaseModel]] = {}
    for model in _models_in(info.annotation):
        for value in typing.get_args(model.model_fields[tag].annotation):
            out[str(value)] = model
    return out


def table_spec(info: FieldInfo, value: Any) -> type[BaseModel] | None:
    """The spec class of the table held by a field (``None`` when it holds a value).

    For a tagged union the tag in ``value`` picks the member, or the tag of
    the field's default when ``value`` names none.
    """
    members = tagged_members(info)
    if members:
        assert isinstance(info.discriminator, str)
        tag = value.get(info.discriminator) if isinstance(value, Mapping) else None
        if tag is None:
            tag = getattr(info.default, info.discriminator, None)
        return members.get(str(tag))
    models = _models_in(info.annotation)
    return models[0] if models else None


def _item_spec(info: FieldInfo) -> type[BaseModel] | None:
    """The spec class of each item of a field that holds a list of tables
    (``[[obstacles]]``, ``[[events]]``, ``[[graph.schedule]]``), or ``None``."""
    if typing.get_origin(info.annotation) is not list:
        return None
    models = _models_in(typing.get_args(info.annotation)[0])
    return models[0] if models else None


def spec_at(root: type[BaseModel], path: Sequence[Any], data: Any) -> type[BaseModel] | None:
    """The spec class of the table at ``path`` of ``data`` (plain data of ``root``).

    ``None`` when the path names a value (a number, a list, an item of a list
    of values) or no field at all; an item of a list of tables
    (``("obstacles", 0)``) is a table. ``spec_at(Scenario, ("target",), data)``
    is the class of the motion model that ``data`` describes.
    """
    model: type[BaseModel] | None = root
    items: type[BaseModel] | None = None
    node = data
    for part in path:
        if isinstance(part, int):
            if items is None:
                return None
            model, items = items, None
            ok = isinstance(node, list) and 0 <= part < len(node)
            node = node[part] if ok else None
            continue
        if model is None:
            return None
        info = model.model_fields.get(str(part))
        if info is None:
            return None
        node = node.get(part) if isinstance(node, Mapping) else None
        model = table_spec(info, node)
        items = _item_spec(info)
    return model


def field_at(root: type[BaseModel], path: Sequence[Any], data: Any) -> FieldInfo | None:
    """The field that ``path`` names (its last part a key), or ``None``."""
    if not path or not isinstance(path[-1], str):
        return None
    model = spec_at(root, path[:-1], data)
    return model.model_fields.get(path[-1]) if model is not None else None


def key_paths(root: type[BaseModel], data: Any, prefix: str = "") -> list[str]:
    """Every dotted key path of the schema, tables and values, as ``data`` selects them."""
    out: list[str] = []
    for name, info in root.model_fields.items():
        path = f"{prefix}{name}"
        out.append(path)
        node = data.get(name) if isinstance(data, Mapping) else None
        sub = table_spec(info, node)
        if sub is not None:
            out += key_paths(sub, node, f"{path}.")
    return out
