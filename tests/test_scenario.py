"""Scenario schema: defaults, presets, and one clear error line for every bad value."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest

import encircle
from encircle import GraphError, ScenarioError
from encircle.scenario import Scenario, is_multiple, load_scenario, preset_names


def test_defaults_build() -> None:
    sc = encircle.load_scenario({})
    assert sc.vehicles.count == 6
    assert sc.network.leaders == (1, 2)
    np.testing.assert_allclose(sc.angles, 2 * np.pi * np.arange(6) / 6)
    assert sc.target.motion == "line"


def test_presets_load() -> None:
    assert set(preset_names()) >= {"paper-sim-case1", "paper-sim-case2", "paper-experiment"}
    exp = encircle.load_scenario("paper-experiment")
    assert exp.mode == "sampled" and exp.sample_period == 0.2
    assert exp.network.leaders == (1, 2, 3)


def test_replace_round_trip() -> None:
    sc = encircle.load_scenario("paper-sim-case1")
    other = sc.replace(**{"filter.gain": 2.0, "vehicles.count": 4, "graph.edges": None})
    assert other.filter.gain == 2.0 and other.vehicles.count == 4
    assert encircle.load_scenario(sc.to_dict()) == sc


def test_replace_sets_list_items_by_key_path() -> None:
    sc = encircle.load_scenario("paper-sim-case1")
    other = sc.replace(**{"vehicles.offset[0]": 0.3, "vehicles.initial_region.x": [-1.0, 0.0]})
    assert other.vehicles.offset == [0.3, sc.vehicles.offset[1]]
    assert other.vehicles.initial_region is not None
    assert other.vehicles.initial_region.x == [-1.0, 0.0]
    assert sc.vehicles.offset == [0.2, 0.0]  # the source is untouched
    with pytest.raises(ScenarioError, match=r"^vehicles.offset\[2\]: index 2 out of range"):
        sc.replace(**{"vehicles.offset[2]": 0.3})
    with pytest.raises(ScenarioError, match=r"^vehicles.offset\[0\]: got 0.0, expected alpha"):
        sc.replace(**{"vehicles.offset[0]": 0.0})
    with pytest.raises(ScenarioError, match=r"^key: got key 'vehicles..count'"):
        sc.replace(**{"vehicles..count": 3})


def test_is_multiple() -> None:
    assert is_multiple(0.2, 0.01) and is_multiple(0.3, 0.1) and is_multiple(1.0, 1.0)
    assert not is_multiple(0.015, 0.01) and not is_multiple(0.005, 0.01)


NAN = float("nan")
INF = float("inf")

BAD: list[tuple[dict[str, Any], str]] = [
    ({"vehicles": {"count": 1}}, r"vehicles.count: got 1, expected greater than or equal to 2"),
    ({"vehicles": {"offset": [0.0, 0.1]}}, r"vehicles.offset\[0\]: got 0.0, expected alpha != 0"),
    ({"vehicles": {"gain": 0.0}}, r"vehicles.gain: got 0.0, expected k_i > 0"),
    ({"vehicles": {"gain": -1.5}}, r"vehicles.gain: got -1.5"),
    ({"vehicles": {"gain": [1.0, 1.0, -1.0, 1.0, 1.0, 1.0]}}, r"vehicles.gain\[2\]: got -1.0"),
    ({"vehicles": {"gain": [1.0, 2.0]}}, r"vehicles.gain: got a list of 2 gains, expected .* 6"),
    ({"vehicles": {"offset": [0.2]}}, r"vehicles.offset: got \[0.2\]"),
    ({"vehicles": {"initial_poses": [[0, 0, 0]] * 5}}, r"vehicles.initial_poses: got 5 poses"),
    ({"vehicles": {"initial_poses": [[0, 0]] * 6}}, r"vehicles.initial_poses\[0\]"),
    ({"formation": {"angles": [0.0, 1.0]}}, r"formation.angles: got 2 angles, expected 6"),
    ({"formation": {"radius": -2.0}}, r"formation.radius: got -2.0, expected greater than 0"),
    ({"graph": {"edges": [["target", 1], [1, 2]]}}, r"graph.edges: vehicle\(s\) 3, 4, 5, 6"),
    ({"graph": {"edges": [["target", 1], [1, 9]]}}, r"graph.edges\[1\]\[1\]: got vehicle 9"),
    ({"graph": {"edges": [["target", 1], [2, 2]]}}, r"graph.edges\[1\]: got self-loop"),
    ({"graph": {"edges": [["target", 1], [1, 2], [1, 2]]}}, r"graph.edges\[2\].*duplicates"),
    (
        {"mode": "sampled", "sample_period": 0.015},
        r"sample_period: got 0.015 s, expected a whole multiple of dt",
    ),
    ({"dt": 60.0}, r"dt: got 60.0 s, expected at most duration"),
    ({"dt": NAN}, r"dt: got nan, expected a finite number"),
    ({"duration": INF}, r"duration: got inf, expected a finite number"),
    ({"vehicles": {"offset": [0.2, NAN]}}, r"vehicles.offset\[1\]: got nan"),
    ({"target": {"motion": "line", "speed": NAN}}, r"target.speed: got nan"),
    (
        {"sensor": {"covariance": [[1.0, 2.0], [2.0, 1.0]]}},
        r"sensor.covariance: .* positive semi-definite",
    ),
    ({"sensor": {"covariance": [[1.0, 0.5], [0.0, 1.0]]}}, r"sensor.covariance: .* symmetric"),
    ({"sensor": {"covariance": -0.1}}, r"sensor.covariance: got -0.1, expected a variance >= 0"),
    ({"vehicles": {"count": "6"}}, r"vehicles.count: got '6', expected a valid integer"),
    (
        {"vehicles": {"cuont": 6}},
        r"vehicles.cuont: unknown key 'cuont' in vehicles; did you mean 'count'\?",
    ),
    ({"fliter": {}}, r"fliter: unknown key 'fliter' .* did you mean 'filter'\?"),
    (
        {"target": {"motion": "line", "acceleration": 1.0}},
        r"target.acceleration: unknown key .*\(motion 'line'\)",
    ),
    ({"target": {"motion": "spiral"}}, r"target.motion: got 'spiral', expected one of line, ramp"),
    ({"mode": "fast"}, r"mode: got 'fast', expected 'exact' or 'sampled'"),
    ({"filter": {"gain": 0.0}}, r"filter.gain: got 0.0, expected greater than 0"),
    (
        {"vehicles": {"initial_region": {"x": [1.0, -1.0]}}},
        r"vehicles.initial_region.x: got \[1.0, -1.0\]",
    ),
    (
        {"filter": {"enabled": True}, "dt": 0.03},
        r"sensor.period: got 0.2 s, expected a whole multiple of dt",
    ),
]


@pytest.mark.parametrize(("data", "pattern"), BAD, ids=[p[:40] for _, p in BAD])
def test_bad_values_name_field_value_and_expectation(data: dict[str, Any], pattern: str) -> None:
    with pytest.raises(ScenarioError, match=pattern) as info:
        encircle.load_scenario(data)
    message = str(info.value)
    assert "\n" not in message
    assert isinstance(info.value, ValueError)


def test_graph_errors_are_scenario_errors() -> None:
    with pytest.raises(GraphError):
        encircle.load_scenario({"graph": {"edges": [["target", 1], [1, 2]]}})


def test_unknown_preset_suggests() -> None:
    with pytest.raises(ScenarioError, match="did you mean 'paper-sim-case1'"):
        encircle.load_scenario("paper-sim-cse1")


def test_toml_syntax_error_gives_line_and_column(tmp_path: Any) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text("duration = 5.0\n[vehicles\ncount = 3\n")
    with pytest.raises(ScenarioError, match=r"line 2, column"):
        encircle.load_scenario(bad)


def test_simulate_rejects_bad_trials() -> None:
    with pytest.raises(ScenarioError, match="trials: got 0"):
        encircle.simulate({}, trials=0)


# ------------------------------------------------------------------ safety keys
def _case1_without_region(**updates: object) -> Scenario:
    data = load_scenario("paper-sim-case1").to_dict()
    data["vehicles"].pop("initial_region", None)
    return load_scenario(data).replace(**updates)


@pytest.mark.parametrize("preset", preset_names())
def test_safety_enabled_alone_is_valid_on_every_preset(preset: str) -> None:
    sc = load_scenario(preset).replace(**{"safety.enabled": True})
    lim = sc.safety_limits
    norm = float(np.hypot(*sc.vehicles.offset))
    assert lim.distance == pytest.approx(2 * (0.1 + norm))
    assert lim.target_distance == lim.distance and lim.sensing_radius > lim.distance


def test_safety_distance_below_the_body_rule_is_refused_with_the_reason() -> None:
    with pytest.raises(ScenarioError, match=r"^safety.distance: got 0.3, .*2 \(0.1 \+ 0.2\) = 0.6"):
        load_scenario("paper-sim-case1").replace(**{"safety.distance": 0.3})


def test_safety_refuses_an_infeasible_circle_with_the_numbers() -> None:
    with pytest.raises(ScenarioError, match=r"^formation.radius: got 0.5, .*sin\(pi/6\) = 0.5 m"):
        load_scenario("paper-sim-case1").replace(
            **{"safety.enabled": True, "formation.radius": 0.5}
        )
    with pytest.raises(ScenarioError, match=r"obstacle 0 .* crosses the circle"):
        load_scenario("paper-sim-case1").replace(
            **{"safety.enabled": True, "obstacles": [{"center": [1.0, 2.0], "radius": 0.3}]}
        )


def test_safety_refuses_initial_poses_outside_the_safe_set() -> None:
    far = [[3.0, 3.0, 0.0], [4.0, 4.0, 0.0], [5.0, 5.0, 0.0], [6.0, 6.0, 0.0]]
    on = {"safety.enabled": True}
    with pytest.raises(ScenarioError, match=r"vehicles 1 and 2 with virtual points 0\.1 m apart"):
        _case1_without_region(**on, **{"vehicles.initial_poses": [[0, -2, 0], [0.1, -2, 0], *far]})
    with pytest.raises(ScenarioError, match=r"initial_poses\[0\]: .*keep-out disc"):
        _case1_without_region(**on, **{"vehicles.initial_poses": [[-0.5, 0, 0], [1, 1, 0], *far]})
    # The same poses are accepted with the filter off.
    _case1_without_region(**{"vehicles.initial_poses": [[-0.5, 0, 0], [1, 1, 0], *far]})


def test_sampled_sensing_radius_covers_what_two_vehicles_close_in_one_hold() -> None:
    """In sampled mode with safety on, no vehicle outside the sensing radius at a tick can
    come within d_2 of another before the next tick: radius >= d_2 + 2 T_s u_bar."""
    from encircle.safety import sampled_form

    sc = encircle.load_scenario("paper-experiment").replace(**{"safety.enabled": True})
    assert sc.mode == "sampled"
    lim = sc.safety_limits
    rd = math.hypot(*sc.vehicles.offset)
    form = sampled_form(lim.distance, lim.target_distance, rd, sc.sample_period, None, None, 0.0)
    need = form.distance + 2 * sc.sample_period * (form.v_cap + form.omega_cap * rd)
    # The default is raised to the bound (above 3 d here) ...
    assert need > 3 * lim.distance
    assert lim.sensing_radius == pytest.approx(need, rel=1e-12)
    # ... a smaller explicit value is refused, naming the key, and a larger one kept.
    with pytest.raises(encircle.ScenarioError, match=r"safety\.sensing_radius"):
        sc.replace(**{"safety.sensing_radius": 0.99 * need})
    assert sc.replace(**{"safety.sensing_radius": 1.01 * need}).safety_limits.sensing_radius == (
        pytest.approx(1.01 * need)
    )
    # With the filter off, or in exact mode, the default stays 3 d.
    off = sc.replace(**{"safety.enabled": False}).safety_limits
    assert off.sensing_radius == pytest.approx(3 * off.distance)
    exact = encircle.load_scenario("paper-sim-case1").replace(**{"safety.enabled": True})
    assert exact.safety_limits.sensing_radius == pytest.approx(3 * exact.safety_limits.distance)


@pytest.mark.parametrize(
    ("data", "text"),
    [
        ({"obstacles": [{"center": [9.0, 9.0], "radius": 0.1}] * 200_000}, "200,000 obstacles"),
        ({"events": [{"time": 1.0, "kind": "lose", "vehicle": 1}] * 1_000_000}, "1,000,000 ev"),
        ({"events": [{"time": 1.0, "kind": "lose", "vehicle": 1}] * 13}, "two per vehicle"),
        ({"graph": {"schedule": [{"time": 1.0, "edges": []}] * 100_000}}, "100,000 schedule"),
        ({"target": {"motion": "waypoints", "points": [[0.0, 0.0]] * 200_000}}, "200,000 way"),
    ],
    ids=["obstacles", "events", "events-per-vehicle", "schedule", "waypoints"],
)
def test_every_list_is_capped_before_it_is_read(data: dict[str, Any], text: str) -> None:
    import time

    t0 = time.perf_counter()
    with pytest.raises(ScenarioError, match=text):
        load_scenario(data)
    refused = time.perf_counter() - t0
    # Refused from the length alone: quicker than validating a thousand items (the
    # reference: a list of 1,000 obstacles, refused at its first bad radius).
    t0 = time.perf_counter()
    with pytest.raises(ScenarioError):
        load_scenario({"obstacles": [{"center": [9.0, 9.0], "radius": -1.0}] * 1000})
    reference = time.perf_counter() - t0
    assert refused < reference + 0.01, (refused, reference)
