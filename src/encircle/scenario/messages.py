"""One-line error messages: pydantic's validation report as a :class:`ScenarioError`.

Every refusal of a scenario is one line ``path: got VALUE, expected WHAT``.
Validators of the schema raise :class:`~encircle.ScenarioError` themselves;
the errors pydantic finds (types, bounds, unknown keys) are translated here,
with the valid keys and a "did you mean" for an unknown one.
"""

from __future__ import annotations

import difflib
from collections.abc import Mapping, Sequence
from typing import Any

from pydantic import BaseModel, ValidationError

from ..errors import ScenarioError, shown
from .paths import format_path, spec_at, tagged_members

__all__ = ["closest", "did_you_mean", "scenario_error", "table_name"]

# Parts of a pydantic error location that name a type tried, not a key.
_TYPE_TAGS = ("float", "int", "str", "bool")
_TYPE_PREFIXES = ("list[", "function-")


def closest(word: str, choices: Sequence[str], *, cutoff: float = 0.6) -> str | None:
    """The choice closest to ``word`` (``difflib`` similarity at least ``cutoff``), or None."""
    close = difflib.get_close_matches(word, list(choices), n=1, cutoff=cutoff)
    return close[0] if close else None


def did_you_mean(word: str, choices: Sequence[str], *, cutoff: float = 0.6) -> str:
    """``"; did you mean 'x'?"`` for the choice closest to ``word``, or ``""`` if none is close."""
    close = closest(word, choices, cutoff=cutoff)
    return f"; did you mean '{close}'?" if close else ""


def _clean_loc(
    root: type[BaseModel], loc: Sequence[Any], *, key_last: bool = False
) -> tuple[Any, ...]:
    """The key path of a pydantic location: drop union-member tags and type names.

    ``("target", "line", "speed")`` -> ``("target", "speed")``. A location always starts
    with a key, and with ``key_last`` (an unknown key) it ends with one, so those
    are kept even when named like a type (``--set bool=...``).
    """
    out: list[Any] = []
    for k, part in enumerate(loc):
        keep = k == 0 or (key_last and k == len(loc) - 1)
        is_type = isinstance(part, str) and (part in _TYPE_TAGS or part.startswith(_TYPE_PREFIXES))
        if is_type and not keep:
            continue
        parent = spec_at(root, out[:-1], {}) if out else None
        info = parent.model_fields.get(out[-1]) if parent is not None else None
        if info is not None and part in tagged_members(info):
            continue
        out.append(part)
    return tuple(out)


def table_name(root: type[BaseModel], path: Sequence[Any], data: Mapping[str, Any]) -> str:
    """How an error names the table at ``path``: ``vehicles``, ``target (motion 'line')``."""
    where = format_path(path) or "the scenario"
    parent = spec_at(root, path[:-1], data) if path else None
    info = parent.model_fields.get(str(path[-1])) if parent is not None else None
    model = spec_at(root, path, data)
    if info is not None and model is not None:
        tags = [tag for tag, member in tagged_members(info).items() if member is model]
        if tags:
            where = f"{where} ({info.discriminator} '{tags[0]}')"
    return where


def scenario_error(
    exc: ValidationError, root: type[BaseModel], data: Mapping[str, Any]
) -> ScenarioError:
    """Turn pydantic's report on ``data`` (validated as ``root``) into one ScenarioError line.

    A ScenarioError raised by a validator is returned as it is. Otherwise
    the most informative error is reported: an unknown key first, then the
    one with the shortest path.
    """
    errors = exc.errors()
    for err in errors:
        inner = (err.get("ctx") or {}).get("error")
        if isinstance(inner, ScenarioError):
            return inner
    errors.sort(key=lambda e: (e["type"] != "extra_forbidden", len(e["loc"])))
    err = errors[0]
    loc = _clean_loc(root, err["loc"], key_last=err["type"] == "extra_forbidden")
    path = format_path(loc)
    kind = err["type"]
    if kind == "extra_forbidden":
        model = spec_at(root, loc[:-1], data)
        valid = sorted(model.model_fields) if model is not None else []
        key = str(loc[-1])
        hint = did_you_mean(key, valid) or ";"
        where = table_name(root, loc[:-1], data)
        return ScenarioError(
            path, f"unknown key '{key}' in {where}{hint} valid keys: {', '.join(valid)}"
        )
    if kind == "union_tag_invalid":
        parent = spec_at(root, loc[:-1], data)
        info = parent.model_fields[str(loc[-1])] if parent is not None else None
        tags = list(tagged_members(info)) if info is not None else []
        discriminator = info.discriminator if info is not None else "tag"
        tag = (err.get("ctx") or {}).get("tag")
        return ScenarioError(
            f"{path}.{discriminator}", f"got {tag!r}, expected one of {', '.join(tags)}"
        )
    if kind == "missing":
        return ScenarioError(path, "missing, expected a value for this required key")
    msg = err["msg"].removeprefix("Value error, ")
    expected = msg[0].lower() + msg[1:] if msg else "a valid value"
    expected = expected.replace("input should be", "expected")
    return ScenarioError(path, f"got {shown(err.get('input'))}, {expected}")
