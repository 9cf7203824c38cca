"""Scenario files: TOML writing and reading, ``--set`` overrides, presets, the reference doc."""

from __future__ import annotations

import re
import tomllib
import typing
from pathlib import Path
from typing import Any

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pydantic import BaseModel

import encircle
from encircle import ScenarioError, load_scenario
from encircle.scenario import (
    Scenario,
    apply_overrides,
    dumps_toml,
    format_path,
    parse_override,
    parse_path,
    preset_names,
    read_toml,
    schema,
    set_path,
    spec_at,
)
from encircle.scenario.paths import field_at, key_paths, table_spec, tagged_members

REFERENCE = Path(__file__).resolve().parent.parent / "docs" / "scenario-reference.md"


def round_trip(sc: Scenario) -> Scenario:
    return encircle.load_scenario(tomllib.loads(sc.to_toml()))


# ------------------------------------------------------------------ to_toml
@pytest.mark.parametrize("name", preset_names())
def test_presets_round_trip_through_toml(name: str) -> None:
    sc = encircle.load_scenario(name)
    assert round_trip(sc).to_dict() == sc.to_dict()


def test_rich_scenario_round_trips(tmp_path: Path) -> None:
    sc = encircle.load_scenario(
        {
            "name": 'odd "name" \\ with\nnewline, ünïcode',
            "vehicles": {
                "count": 3,
                "gain": [1.0, 2.0, 0.5],
                "initial_poses": [[0.1, -0.2, 0.3], [1e-7, 2.0, -1.0], [3.0, 1.0, 6.0]],
                "v_max": 0.5,
            },
            "formation": {"angles": [0.0, 2.0, 4.0]},
            "target": {"motion": "waypoints", "points": [[0, 0], [1, 1], [2, 0]], "loop": True},
            "graph": {"edges": [["target", 1], [1, 2], [2, 3], [3, 1]]},
            "sensor": {"covariance": [[0.01, 0.001], [0.001, 0.02]]},
        }
    )
    path = tmp_path / "s.toml"
    path.write_text(sc.to_toml(), encoding="utf-8")
    again = encircle.load_scenario(path)
    assert again.to_dict() == sc.to_dict()
    assert again.name == sc.name


@settings(max_examples=25, deadline=None)
@given(
    duration=st.floats(0.1, 1e4),
    radius=st.floats(1e-3, 1e3),
    gain=st.floats(1e-6, 1e6),
    offset=st.tuples(st.floats(0.01, 1.0), st.floats(-1.0, 1.0)),
)
def test_floats_round_trip_exactly(
    duration: float, radius: float, gain: float, offset: tuple[float, float]
) -> None:
    sc = encircle.load_scenario(
        {
            "duration": duration,
            "dt": duration / 10,
            "sensor": {"period": duration / 10},
            "formation": {"radius": radius},
            "vehicles": {"gain": gain, "offset": list(offset)},
        }
    )
    assert round_trip(sc).to_dict() == sc.to_dict()


def test_dumps_toml_layout() -> None:
    text = dumps_toml({"a": 1, "t": {"b": [1, "x"], "u": {"c": True}}, "z": 2.5})
    assert text == 'a = 1\nz = 2.5\n\n[t]\nb = [1, "x"]\n\n[t.u]\nc = true\n'
    assert tomllib.loads(text) == {"a": 1, "z": 2.5, "t": {"b": [1, "x"], "u": {"c": True}}}


# ------------------------------------------------------------------ overrides
def test_parse_override_types() -> None:
    assert parse_override("a=3") == ("a", 3)
    assert parse_override("a = 0.5") == ("a", 0.5)
    assert parse_override("a=true") == ("a", True)
    assert parse_override("a=[0.2, 0.0]") == ("a", [0.2, 0.0])
    assert parse_override('a="3"') == ("a", "3")
    assert parse_override("a=sampled") == ("a", "sampled")
    assert parse_override("a=x=y") == ("a", "x=y")
    with pytest.raises(encircle.ScenarioError, match="--set"):
        parse_override("novalue")


def test_apply_overrides_typed_by_schema() -> None:
    base = encircle.load_scenario("paper-sim-case1")
    sc = apply_overrides(
        base,
        [
            "filter.gain=2",  # an integer literal for a float field
            "vehicles.offset[0]=0.3",
            "graph.edges[0][1]=3",
            "mode=sampled",
            "name=2024",  # free text stays text
            "sensor.covariance=[[0.02, 0.0], [0.0, 0.01]]",
            "allow_unstable=true",
        ],
    )
    assert sc.filter.gain == 2.0 and isinstance(sc.filter.gain, float)
    assert sc.vehicles.offset == [0.3, 0.0]
    assert sc.graph.edges is not None and sc.graph.edges[0] == ["target", 3]
    assert sc.mode == "sampled" and sc.allow_unstable
    assert sc.name == "2024"
    assert sc.covariance[0, 0] == 0.02
    assert base.filter.gain == 5.0  # the source is untouched


def test_apply_overrides_on_paths_and_mappings(tmp_path: Path) -> None:
    path = tmp_path / "s.toml"
    path.write_text("duration = 3.0\n[vehicles]\ncount = 4\n")
    assert apply_overrides(path, ["vehicles.count=5"]).vehicles.count == 5
    assert apply_overrides("paper-experiment", ["formation.radius=1.5"]).formation.radius == 1.5
    # An invalid mapping may be repaired by an override.
    broken = {"vehicles": {"count": 1}}
    assert apply_overrides(broken, ["vehicles.count=3"]).vehicles.count == 3


def test_changing_motion_starts_target_afresh() -> None:
    sc = apply_overrides("paper-sim-case1", ["target.acceleration=0.01", "target.motion=ramp"])
    assert isinstance(sc.target, schema.RampSpec) and sc.target.acceleration == 0.01
    same = apply_overrides("paper-sim-case1", ["target.motion=line", "target.speed=0.1"])
    assert isinstance(same.target, schema.LineSpec) and same.target.speed == 0.1


@pytest.mark.parametrize(
    ("override", "message"),
    [
        ("vehicles.cont=3", "vehicles.cont: unknown key 'cont' in vehicles; did you mean 'count'?"),
        ("vehicle.count=3", "did you mean 'vehicles'?"),
        ("filter.gian=1", "did you mean 'gain'?"),
        ("duration=nan", "duration: got nan"),
        ("formation.radius=-2", "formation.radius: got -2"),
        ("vehicles.offset[2]=1", "vehicles.offset[2]: index 2 out of range"),
        ("formation.angles[0]=1", "formation.angles: is not set"),
        ("duration.x=1", "duration: got 50.0, expected a table"),
        ("vehicles.count[0]=1", "vehicles.count: got 6, expected a list"),
        ("vehicles..count=1", "--set"),
        ("target.motion=zigzag", "target.motion: got 'zigzag'"),
    ],
)
def test_bad_overrides(override: str, message: str) -> None:
    with pytest.raises(encircle.ScenarioError) as info:
        apply_overrides("paper-sim-case1", [override])
    assert message in str(info.value)
    assert "\n" not in str(info.value)


# ------------------------------------------------------------------ key paths
def test_key_paths_parse_and_format() -> None:
    assert parse_path("vehicles.offset[0]") == ("vehicles", "offset", 0)
    assert parse_path("graph.edges[1][0]") == ("graph", "edges", 1, 0)
    assert format_path(("graph", "edges", 1, 0)) == "graph.edges[1][0]"
    with pytest.raises(encircle.ScenarioError, match=r"^axes.x: got key 'a\[x\]'"):
        parse_path("a[x]", "axes.x")


def test_schema_walk_follows_the_target_motion() -> None:
    assert spec_at(Scenario, ("vehicles", "initial_region"), {}) is schema.Region
    assert spec_at(Scenario, ("target",), {}) is schema.LineSpec  # the default motion
    assert spec_at(Scenario, ("target",), {"target": {"motion": "circle"}}) is schema.CircleSpec
    assert spec_at(Scenario, ("vehicles", "offset"), {}) is None  # a value, not a table
    assert spec_at(Scenario, ("nothing",), {}) is None
    info = field_at(Scenario, ("target", "acceleration"), {"target": {"motion": "ramp"}})
    assert info is not None and info.annotation is float
    assert field_at(Scenario, ("target", "acceleration"), {}) is None
    paths = key_paths(Scenario, {"target": {"motion": "waypoints"}})
    assert {"vehicles.initial_region.theta", "target.points", "sensor.period"} <= set(paths)
    assert "target.start" not in paths


def test_set_path_on_plain_data() -> None:
    data: dict[str, Any] = {"vehicles": {"offset": [0.2, 0.0]}, "graph": {"edges": [[1, 2]]}}
    set_path(data, "vehicles.offset[1]", 0.1)
    set_path(data, ("graph", "edges", 0, 1), 3)
    set_path(data, "sensor.period", 0.5)  # a missing table is created
    assert data == {
        "vehicles": {"offset": [0.2, 0.1]},
        "graph": {"edges": [[1, 3]]},
        "sensor": {"period": 0.5},
    }
    with pytest.raises(encircle.ScenarioError, match=r"^sensor.period: got 0.5, expected a table"):
        set_path(data, "sensor.period.x", 1)


# ------------------------------------------------------------------ reading files
def test_toml_syntax_error_has_line_and_column(tmp_path: Path) -> None:
    path = tmp_path / "bad.toml"
    path.write_text("duration = 1.0\n\n[vehicles]\ncount = = 3\n")
    with pytest.raises(encircle.ScenarioError, match=r"line 4, column \d+"):
        read_toml(path)


def test_non_utf8_file(tmp_path: Path) -> None:
    path = tmp_path / "bad.toml"
    path.write_bytes(b"name = '\xff'\n")
    with pytest.raises(encircle.ScenarioError, match="not UTF-8"):
        encircle.load_scenario(path)


def test_unknown_preset_suggests_close_name() -> None:
    with pytest.raises(encircle.ScenarioError, match="did you mean 'paper-experiment'"):
        encircle.load_scenario("paper-experimnt")
    with pytest.raises(encircle.ScenarioError) as info:
        encircle.load_scenario("zzz")
    assert not str(info.value).endswith(";")


# ------------------------------------------------------------------ the reference doc
def _sections(model: type[BaseModel], prefix: str = "") -> list[tuple[str, type[BaseModel]]]:
    """Every table of the schema by its heading in the reference: the dotted path, an
    array of tables by its name, a tagged union's members as ``"target:line"``."""
    out = [(prefix, model)]
    for name, info in model.model_fields.items():
        path = f"{prefix}.{name}" if prefix else name
        members = tagged_members(info)
        if members:
            out += [(f"{path}:{tag}", member) for tag, member in members.items()]
            continue
        sub = table_spec(info, None)
        if sub is None and typing.get_origin(info.annotation) is list:  # [[name]]
            (item,) = typing.get_args(info.annotation)
            sub = item if isinstance(item, type) and issubclass(item, BaseModel) else None
        if sub is not None:
            out += _sections(sub, path)
    return out


SECTIONS = _sections(Scenario)


def _reference_rows() -> dict[str, dict[str, list[str]]]:
    """Section heading -> key -> table cells, from docs/scenario-reference.md."""
    rows: dict[str, dict[str, list[str]]] = {}
    section = None
    for line in REFERENCE.read_text(encoding="utf-8").splitlines():
        if line == "## Top level":
            section = ""
            rows[section] = {}
            continue
        heading = re.match(r'^## `\[{1,2}([a-z_.]+)\]{1,2}`(?:, motion = "(\w+)")?$', line)
        if heading:
            section = heading.group(1) + (f":{heading.group(2)}" if heading.group(2) else "")
            rows[section] = {}
            continue
        cell = re.match(r"^\| `([a-z_]+)` \|(.*)\|$", line)
        if cell and section is not None:
            rows[section][cell.group(1)] = [c.strip() for c in cell.group(2).split("|")]
    return rows


def _default_text(value: Any) -> str:
    if value is None:
        return "unset"
    if isinstance(value, BaseModel):
        return "table"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return f'"{value}"'
    return repr(value)


@pytest.mark.parametrize(("section", "model"), SECTIONS, ids=[s or "top" for s, _ in SECTIONS])
def test_reference_lists_every_key_with_its_default(section: str, model: type[BaseModel]) -> None:
    rows = _reference_rows()
    assert section in rows, f"no section for [{section}] in {REFERENCE.name}"
    documented = rows[section]
    assert set(documented) == set(model.model_fields), section
    for key, info in model.model_fields.items():
        cells = documented[key]
        assert len(cells) == 5, (section, key)  # type, unit, default, valid values, source
        if info.is_required():
            assert cells[2] == "required", (section, key)
        else:
            default = info.get_default(call_default_factory=True)
            shown = cells[2].strip("`")
            assert shown == _default_text(default) or shown == "table", (section, key, shown)


def test_reference_defaults_match_a_default_scenario() -> None:
    # Spot-check numbers users rely on against the live schema.
    sc = Scenario()
    rows = _reference_rows()
    assert rows[""]["duration"][2] == f"`{sc.duration!r}`"
    assert rows["sensor"]["period"][2] == f"`{sc.sensor.period!r}`"
    assert rows["filter"]["gain"][2] == f"`{sc.filter.gain!r}`"


def test_case2_hold_preset_differs_from_case2_only_in_the_target_speed() -> None:
    base = encircle.load_scenario("paper-sim-case2").to_dict()
    hold = encircle.load_scenario("paper-sim-case2-hold").to_dict()
    assert hold["target"].pop("max_speed") == 0.06
    assert hold.pop("duration") == 80.0 and base.pop("duration") == 50.0
    # The cap is reached at t = 0.06 / 0.0012 = 50 s, the end of the documented run.
    assert 0.06 / hold["target"]["acceleration"] == pytest.approx(50.0)
    for doc in (hold, base):
        del doc["name"], doc["description"]
    assert hold == base


@pytest.mark.parametrize(
    ("header", "text"),
    [("[[obstacles]]", "got 200,000 obstacles"), ("[[ obstacles ]]", "more than 1,000")],
)
def test_an_array_of_tables_past_its_cap_is_refused_before_parsing(
    tmp_path: Path, header: str, text: str
) -> None:
    import time
    import tomllib

    item = f"{header}\ncenter = [1.0, 2.0]\nradius = 0.1\n"
    path = tmp_path / "many.toml"
    path.write_text(item * 200_000, encoding="utf-8")
    t0 = time.perf_counter()
    with pytest.raises(ScenarioError, match=text):
        load_scenario(path)
    refused = time.perf_counter() - t0
    # The reference: parsing the cap's worth of items (tomllib grows faster than the
    # count, so parsing them all would take minutes).
    t0 = time.perf_counter()
    tomllib.loads(item * 1000)
    assert refused < 20 * (time.perf_counter() - t0) + 0.05
