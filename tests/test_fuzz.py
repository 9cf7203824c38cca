"""Fuzzed scenarios: a valid scenario, or one error line of bounded length, never a traceback.

Scenario mappings, TOML text and ``--set`` strings are drawn at random
(hostile values included: NaN, huge numbers, deep nesting, brackets, long
text) and taken through the command's load path with its size check and its
error printing (:func:`encircle.cli.guarded`). No simulation and no analysis
run, so a few hundred examples stay fast; the ``ci`` profile of
``conftest.py`` derandomizes them.
"""

from __future__ import annotations

import tomllib
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
import typer
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from encircle import Scenario
from encircle.cli import MAX_ERROR_CHARS, guarded
from encircle.plan import check_run_size
from encircle.scenario import apply_overrides, load_scenario
from encircle.scenario.load import packaged_file
from encircle.scenario.paths import key_paths

#: Examples per fuzzed form: enough to reach the schema's corners, quick without runs.
EXAMPLES = 200

CASE1 = load_scenario("paper-sim-case1")
KEYS = key_paths(Scenario, CASE1.to_dict())
PRESET_TEXT = packaged_file("presets", "paper-sim-case1", "scenario", "a preset").read_text(
    encoding="utf-8"
)

numbers = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([0, 1, 2, 3, 6, -1, 2**63, 2**70, 1e308, 1e-300, 1e9]),
    st.integers(-10, 50),
)
scalars = st.one_of(
    numbers, st.booleans(), st.text(max_size=20), st.sampled_from(["[/x]", "[red]", "x" * 5000])
)
values = st.recursive(
    scalars,
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=8), inner),
    max_leaves=12,
) | st.sampled_from([[[[[[[[[[[[[[[[[[[[0.0]]]]]]]]]]]]]]]]]]]])


def _outcome(
    action: Callable[[], Any], capsys: pytest.CaptureFixture[str]
) -> tuple[int, list[str]]:
    """The exit code and the stderr lines of ``action`` run as the command runs it."""
    capsys.readouterr()
    try:
        guarded(action)
        code = 0
    except typer.Exit as exc:
        code = exc.exit_code
    return code, [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]


def _assert_valid_or_one_line(code: int, lines: list[str]) -> None:
    if code == 0:
        assert lines == []
        return
    assert code == 2, lines
    assert len(lines) == 1, lines
    assert lines[0].startswith("error: ")
    assert len(lines[0]) <= MAX_ERROR_CHARS


def _sized(sc: Scenario) -> Scenario:
    """``sc`` once it passes the size check that ``run`` and ``check`` apply."""
    check_run_size(sc)
    return sc


FUZZ = settings(
    max_examples=EXAMPLES,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
)


@FUZZ
@given(
    changes=st.dictionaries(st.sampled_from(KEYS), values, min_size=1, max_size=3),
)
def test_fuzzed_mappings(capsys: pytest.CaptureFixture[str], changes: dict[str, Any]) -> None:
    data = CASE1.to_dict()
    for key, value in changes.items():
        table, _, leaf = key.rpartition(".")
        node = data
        for part in table.split(".") if table else []:
            node = node.setdefault(part, {}) if isinstance(node, dict) else {}
        if isinstance(node, dict):
            node[leaf] = value
    _assert_valid_or_one_line(*_outcome(lambda: _sized(load_scenario(data)), capsys))


@FUZZ
@given(
    cut=st.integers(0, len(PRESET_TEXT)),
    insert=st.text(max_size=12) | st.sampled_from(["[", "]]", "= 1e999", "\x00", "[" * 600]),
)
def test_fuzzed_toml_text(
    tmp_path_factory: pytest.TempPathFactory,
    capsys: pytest.CaptureFixture[str],
    cut: int,
    insert: str,
) -> None:
    path: Path = tmp_path_factory.mktemp("fuzz") / "scenario.toml"
    path.write_text(PRESET_TEXT[:cut] + insert + PRESET_TEXT[cut:], encoding="utf-8")
    code, lines = _outcome(lambda: _sized(load_scenario(path)), capsys)
    _assert_valid_or_one_line(code, lines)
    if code == 0:
        # What loads is what TOML reads plus the schema's defaults.
        assert load_scenario(tomllib.loads(path.read_text(encoding="utf-8"))) is not None


@FUZZ
@given(
    key=st.sampled_from(KEYS) | st.text(max_size=16),
    text=st.text(max_size=30)
    | st.sampled_from(["[nan, 0.0]", "[/x]", "1e308", str(2**70), "[" * 500 + "]" * 500]),
)
def test_fuzzed_set_strings(capsys: pytest.CaptureFixture[str], key: str, text: str) -> None:
    item = f"{key}={text}"
    _assert_valid_or_one_line(
        *_outcome(lambda: _sized(apply_overrides("paper-sim-case1", [item])), capsys)
    )


# ------------------------------------------------------------------ item tables
#: The keys of each list of tables, and a few that are not.
ITEM_KEYS = {
    "obstacles": ["center", "radius", "colour"],
    "events": ["time", "kind", "vehicle", "pose", "edges", "when"],
    "graph.schedule": ["time", "edges", "edgs"],
}
item_values = st.one_of(
    values,
    st.sampled_from(["lose", "join", "target", [1.0, 2.0], [[0, 1]], [["target", 1], [1, 2]]]),
)


@settings(FUZZ, max_examples=EXAMPLES // 2)
@given(
    table=st.sampled_from(sorted(ITEM_KEYS)),
    items=st.lists(
        st.dictionaries(st.sampled_from(sorted({k for v in ITEM_KEYS.values() for k in v})),
                        item_values, max_size=5),
        min_size=1,
        max_size=3,
    ),
)  # fmt: skip
def test_fuzzed_item_tables(
    capsys: pytest.CaptureFixture[str], table: str, items: list[dict[str, Any]]
) -> None:
    data = {**CASE1.to_dict(), "mode": "sampled"}
    if table == "graph.schedule":
        data["graph"] = {**data.get("graph", {}), "schedule": items}
    else:
        data[table] = items
    code, lines = _outcome(lambda: _sized(load_scenario(data)), capsys)
    _assert_valid_or_one_line(code, lines)
    if code:
        assert not lines[0].rstrip().endswith("valid keys:"), lines


# ------------------------------------------------------------------ damaged sweep stores
SWEEP: dict[str, Any] = {
    "base": "paper-sim-case1",
    "trials": 2,
    "trials_per_task": 1,
    "set": {"duration": 0.5, "dt": 0.05},
    "axes": {"filter.gain": [1.0]},
}
json_values = st.recursive(
    st.one_of(st.none(), st.booleans(), st.integers(-(2**70), 2**70), st.text(max_size=8),
              st.floats(allow_nan=False, allow_infinity=False)),
    lambda inner: st.lists(inner, max_size=3) | st.dictionaries(st.text(max_size=6), inner,
                                                                max_size=3),
    max_leaves=8,
)  # fmt: skip


@pytest.fixture(scope="module")
def sweep_store(tmp_path_factory: pytest.TempPathFactory) -> Path:
    import encircle

    out = tmp_path_factory.mktemp("store") / "out"
    encircle.sweep(SWEEP, out, workers=0)
    (out / "sweep.nc").unlink()  # the manifest and the cells are what is read
    return out


@settings(FUZZ, max_examples=60)
@given(
    field=st.sampled_from(
        ["digest", "name", "shape", "tasks", "fingerprint", "cells", "encircle_version",
         "numbers", "format", "extra"]
    ),
    value=json_values,
    flips=st.lists(st.tuples(st.integers(0, 10_000), st.integers(1, 255)), max_size=4),
    cut=st.none() | st.integers(0, 2_000),
)  # fmt: skip
def test_fuzzed_damaged_sweep_stores(
    capsys: pytest.CaptureFixture[str],
    sweep_store: Path,
    field: str,
    value: Any,
    flips: list[tuple[int, int]],
    cut: int | None,
) -> None:
    import json

    from encircle.sweep import load_sweep

    manifest_path = sweep_store / "manifest.json"
    cell = sorted((sweep_store / "cells").glob("*.npz"))[0]
    manifest_bytes, cell_bytes = manifest_path.read_bytes(), cell.read_bytes()
    try:
        manifest = json.loads(manifest_bytes)
        manifest[field] = value
        manifest_path.write_text(json.dumps(manifest), encoding="utf-8")
        damaged = bytearray(cell_bytes if cut is None else cell_bytes[:cut])
        for offset, mask in flips:
            if damaged:
                damaged[offset % len(damaged)] ^= mask
        cell.write_bytes(bytes(damaged))
        code, lines = _outcome(lambda: load_sweep(sweep_store), capsys)
        _assert_valid_or_one_line(code, lines)
    finally:
        manifest_path.write_bytes(manifest_bytes)
        cell.write_bytes(cell_bytes)
