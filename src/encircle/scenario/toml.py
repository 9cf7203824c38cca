"""TOML text in and out: scenario files read with line and column, written to round-trip.

:func:`dumps_toml` writes what ``tomllib`` reads back to equal data: floats
with ``repr`` (so they round-trip exactly), arrays on one line, one
``[table]`` per nested mapping. The standard library reads TOML but does not
write it, and this layout keeps a written scenario file short and readable.
"""

from __future__ import annotations

import json
import math
import re
import sys
import tomllib
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from ..errors import ScenarioError
from ..files import read_regular

__all__ = [
    "MAX_FILE_BYTES",
    "MAX_NESTING",
    "check_nesting",
    "dumps_toml",
    "loads_toml",
    "long_integer_error",
    "nesting_error",
    "parse_toml",
    "read_toml",
]

_BARE_KEY = re.compile(r"[A-Za-z0-9_-]+")

#: Largest scenario or sweep file read, bytes (a million initial poses fit in it).
MAX_FILE_BYTES = 64 * 2**20
#: Deepest nesting of tables and arrays in a scenario (the schema needs three).
MAX_NESTING = 16


#: Types of values that contain no other value.
_LEAVES = frozenset({int, float, str, bool, type(None)})


def nesting_error(where: str) -> ScenarioError:
    """The refusal of a value nested deeper than :data:`MAX_NESTING`."""
    return ScenarioError(
        where, f"got tables or arrays nested deeper than {MAX_NESTING}, expected at most 3"
    )


def check_nesting(data: Any, where: str) -> None:
    """Refuse ``data`` nested deeper than :data:`MAX_NESTING` (walked without recursion).

    A value nested hundreds deep would exhaust the interpreter's stack in the
    validation (or the copy) that follows; it is refused first, as one line.
    """
    todo: list[tuple[Any, int]] = [(data, 0)]
    while todo:
        node, depth = todo.pop()
        if isinstance(node, Mapping):
            children: Any = node.values()
        elif isinstance(node, list | tuple):
            children = node
        else:
            continue
        if depth >= MAX_NESTING:
            raise nesting_error(where)
        # Numbers, text and booleans hold nothing: only containers are walked on (a
        # list of a million pairs is one pass over its items).
        todo.extend((child, depth + 1) for child in children if type(child) not in _LEAVES)


def long_integer_error(where: str) -> ScenarioError:
    """The refusal of an integer literal beyond Python's int-string limit (4,300 digits)."""
    limit = sys.get_int_max_str_digits() or 4300
    return ScenarioError(
        where, f"got an integer of more than {limit:,} digits, expected a number of a sensible size"
    )


def parse_toml(text: str, where: str) -> dict[str, Any]:
    """``tomllib.loads`` with its failures as one ScenarioError line each.

    A syntax error, a value nested too deep for the interpreter's stack, or an
    integer of more digits than Python converts (its ``ValueError``).
    """
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError("", f"{where}: invalid TOML: {exc}") from None
    except RecursionError:
        raise nesting_error(where) from None
    except ValueError:  # int() of a literal beyond sys.get_int_max_str_digits()
        raise long_integer_error(where) from None


def loads_toml(text: str, where: str) -> dict[str, Any]:
    """Parse TOML text; a syntax error or a too deep nesting becomes one ScenarioError line."""
    data = parse_toml(text, where)
    check_nesting(data, where)
    return data


#: The header of an array-of-tables item, ``[[name]]``, at the start of a line.
_ITEM_HEADER = re.compile(rb"^[ \t]*\[\[[ \t]*([A-Za-z0-9_.\"' -]+?)[ \t]*\]\]", re.MULTILINE)


def check_item_counts(raw: bytes, caps: Mapping[str, tuple[int, str]], where: str) -> None:
    """Refuse TOML text with more ``[[name]]`` items than ``caps[name]`` allows, before
    it is parsed (one pass of a pattern over the text).

    ``tomllib`` takes time that grows faster than the number of items of an array of
    tables (200,000 ``[[obstacles]]`` take over a minute and hundreds of MB), so a
    count past its cap is refused from the headers alone.
    """
    for name, (cap, what) in caps.items():
        # The usual spelling, counted at the speed of a byte search.
        count = raw.count(b"[[" + name.encode() + b"]]")
        if count > cap:
            raise ScenarioError(name, f"got {count:,} {what} in {where}, expected at most {cap:,}")
    counts: dict[str, int] = {}
    for match in _ITEM_HEADER.finditer(raw):
        # Any spelling (spaces, quoted keys): stopped as soon as one count is past its cap.
        name = "".join(match[1].decode("utf-8", "replace").replace('"', "").split())
        counts[name] = counts.get(name, 0) + 1
        if name in caps and counts[name] > caps[name][0]:
            cap, what = caps[name]
            raise ScenarioError(name, f"got more than {cap:,} {what} in {where}")


def read_toml(
    path: str | Path,
    *,
    label: str | None = None,
    item_caps: Mapping[str, tuple[int, str]] | None = None,
) -> dict[str, Any]:
    """Parse a TOML file; a syntax error becomes a ScenarioError with line and column.

    ``item_caps``: the most items of each array of tables (``"obstacles": (1000,
    "obstacles")``), checked on the text before it is parsed (:func:`check_item_counts`).

    Only a regular file of at most :data:`MAX_FILE_BYTES` is read
    (:func:`encircle.files.read_regular`), so a huge file, a FIFO or a device
    (``/dev/zero``) is refused rather than waited on or read into memory.
    """
    where = label or str(path)
    try:
        raw = read_regular(path, MAX_FILE_BYTES)
    except OSError as exc:
        reason = exc.strerror or type(exc).__name__
        raise ScenarioError("", f"cannot read scenario file {where}: {reason}") from None
    if item_caps:
        check_item_counts(raw, item_caps, where)
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError:
        raise ScenarioError("", f"cannot read scenario file {where}: not UTF-8 text") from None
    return loads_toml(text, where)


def _key(key: str) -> str:
    return key if _BARE_KEY.fullmatch(key) else json.dumps(key, ensure_ascii=False)


def _value(value: Any) -> str:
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
        inner = ", ".join(f"{_key(str(k))} = {_value(v)}" for k, v in value.items())
        return "{ " + inner + " }" if inner else "{}"
    if isinstance(value, list | tuple):
        return "[" + ", ".join(_value(v) for v in value) + "]"
    raise TypeError(f"cannot write {type(value).__name__} as TOML")


def dumps_toml(data: Mapping[str, Any]) -> str:
    """A mapping as TOML: scalars and arrays first, then one ``[table]`` per mapping.

    Nested mappings become dotted tables (``[vehicles.initial_region]``);
    mappings inside arrays become inline tables.
    """
    lines: list[str] = []

    def table(node: Mapping[str, Any], prefix: str) -> None:
        for key, value in node.items():
            if not isinstance(value, Mapping):
                lines.append(f"{_key(str(key))} = {_value(value)}")
        for key, value in node.items():
            if isinstance(value, Mapping):
                name = f"{prefix}.{_key(str(key))}" if prefix else _key(str(key))
                lines.extend(["", f"[{name}]"])
                table(value, name)

    table(data, "")
    return "\n".join(lines).lstrip("\n") + "\n"
