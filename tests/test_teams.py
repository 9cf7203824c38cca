"""A team that changes: the scenario keys, their refusals, the epochs and re-spacing."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

from encircle.cli import app
from encircle.errors import ScenarioError
from encircle.scenario import dumps_toml, load_scenario
from encircle.teams import (
    SMOOTHSTEP_PEAK,
    bernoulli_links,
    even_angles,
    markov_links,
    respace_profile,
    unreachable_intervals,
)

RING5 = [["target", 1], ["target", 2], [1, 2], [2, 3], [3, 4], [4, 5], [5, 1]]


def case1(**top: Any) -> dict[str, Any]:
    """Case 1 as a mapping, with top-level keys and ``graph``/``formation`` entries merged."""
    d = load_scenario("paper-sim-case1").to_dict()
    for key, value in top.items():
        if key in ("graph", "formation"):
            d[key].update(value)
        else:
            d[key] = value
    return d


BAD: list[tuple[str, dict[str, Any], str]] = [
    (
        "schedule-time-outside",
        case1(graph={"schedule": [{"time": 50.0, "edges": RING5}]}),
        "graph.schedule[0].time: got 50.0 s, expected a time inside the run",
    ),
    (
        "schedule-time-zero",
        case1(graph={"schedule": [{"time": 0.0, "edges": RING5}]}),
        "graph.schedule[0].time",
    ),
    (
        "schedule-unsorted",
        case1(
            graph={
                "schedule": [
                    {"time": 20.0, "edges": case1()["graph"]["edges"]},
                    {"time": 10.0, "edges": case1()["graph"]["edges"]},
                ]
            }
        ),
        "graph.schedule[1].time: got 10.0 s, expected a time after",
    ),
    (
        "event-vehicle-missing",
        case1(events=[{"time": 10.0, "kind": "lose", "vehicle": 7}]),
        "events[0].vehicle: got 7, expected a vehicle number 1..6",
    ),
    (
        "join-present",
        case1(
            events=[
                {"time": 10.0, "kind": "join", "vehicle": 3, "pose": [0, 0, 0], "edges": []},
                {"time": 20.0, "kind": "join", "vehicle": 3, "pose": [0, 0, 0], "edges": []},
            ]
        ),
        "events[1].vehicle: got vehicle 3, which is present at t = 20 s",
    ),
    ("loss-1", case1(mode="sampled", graph={"link_loss": 1.0}), "graph.link_loss: got 1.0"),
    ("loss-negative", case1(mode="sampled", graph={"link_loss": -0.1}), "graph.link_loss"),
    (
        "target-loss-1",
        case1(mode="sampled", graph={"target_link_loss": 1.5}),
        "graph.target_link_loss",
    ),
    (
        "loss-in-exact-mode",
        case1(graph={"link_loss": 0.3}),
        "graph.link_loss: got 0.3 with mode = 'exact'",
    ),
    (
        "markov-in-sampled-mode",
        case1(mode="sampled", graph={"link_up_time": 3.0, "link_down_time": 1.0}),
        "graph.link_up_time: got 3.0 with mode = 'sampled'",
    ),
    (
        "markov-half",
        case1(graph={"link_up_time": 3.0}),
        "graph.link_down_time: is not set",
    ),
    (
        "schedule-unrooted",
        case1(
            graph={"schedule": [{"time": 10.0, "edges": [["target", 1], [1, 2], [2, 3], [4, 5]]}]}
        ),
        "graph.schedule[0].edges: leaves vehicle(s) 4, 5, 6 unreachable from the target from t = 10 s",
    ),
    (
        "loss-unroots",
        case1(
            graph={"edges": [["target", 1], [1, 2], [2, 3], [3, 4], [4, 5], [5, 6]]},
            events=[{"time": 12.5, "kind": "lose", "vehicle": 3}],
        ),
        "events[0]: leaves vehicle(s) 4, 5, 6 unreachable from the target from t = 12.5 s",
    ),
    (
        "join-without-pose",
        case1(events=[{"time": 10.0, "kind": "join", "vehicle": 6, "edges": []}]),
        "events[0].pose: is not set",
    ),
    (
        "loss-with-edges",
        case1(events=[{"time": 10.0, "kind": "lose", "vehicle": 6, "edges": [[5, 6]]}]),
        "events[0].edges: got [[5, 6]], expected no edges for a lost vehicle",
    ),
    (
        "lose-twice",
        case1(
            events=[
                {"time": 10.0, "kind": "lose", "vehicle": 6},
                {"time": 20.0, "kind": "lose", "vehicle": 6},
            ]
        ),
        "events[1].vehicle: got vehicle 6, which is not present at t = 20 s",
    ),
    (
        "respace-adaptive",
        case1(formation={"respace": True, "kind": "speed-adaptive"}),
        "formation.kind: got 'speed-adaptive', expected 'circle' with a changing team",
    ),
    ("respace-rate", case1(formation={"respace_rate": 0.0}), "formation.respace_rate"),
    ("stale-ticks", case1(graph={"stale_ticks": 0}), "graph.stale_ticks"),
    (
        "event-kind",
        case1(events=[{"time": 10.0, "kind": "crash", "vehicle": 6}]),
        "events[0].kind",
    ),
    (
        "schedule-bad-edge",
        case1(graph={"schedule": [{"time": 10.0, "edges": [["target", 9]]}]}),
        "graph.schedule[0].edges[0][1]: got vehicle 9",
    ),
]


@pytest.mark.parametrize(("data", "line"), [(d, m) for _, d, m in BAD], ids=[i for i, _, _ in BAD])
def test_bad_keys_are_one_line_naming_the_key(data: dict[str, Any], line: str) -> None:
    with pytest.raises(ScenarioError) as info:
        load_scenario(data)
    assert line in str(info.value)
    assert "\n" not in str(info.value)


@pytest.mark.parametrize(
    ("data", "line"), [(d, m) for _, d, m in BAD[:6]], ids=[i for i, _, _ in BAD[:6]]
)
def test_bad_keys_exit_2_from_the_cli(tmp_path: Path, data: dict[str, Any], line: str) -> None:
    path = tmp_path / "bad.toml"
    path.write_text(dumps_toml(data), encoding="utf-8")
    res = CliRunner().invoke(app, ["check", str(path)])
    assert res.exit_code == 2, res.output
    lines = [ln for ln in res.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and line in lines[0] and "Traceback" not in res.output


def test_a_team_that_does_not_change_has_no_epochs_and_its_keys_round_trip() -> None:
    sc = load_scenario("paper-sim-case1")
    assert not sc.changing and sc.epochs == []
    lose = load_scenario(
        case1(duration=60.0, events=[{"time": 25.0, "kind": "lose", "vehicle": 4}])
    )
    assert lose.changing
    assert load_scenario(lose.to_dict()) == lose
    again = load_scenario(__import__("tomllib").loads(lose.to_toml()))
    assert again == lose


def test_epochs_of_a_join_and_a_loss() -> None:
    sc = load_scenario(
        case1(
            graph={"edges": RING5},
            events=[
                {
                    "time": 30.0,
                    "kind": "join",
                    "vehicle": 6,
                    "pose": [1, 1, 0],
                    "edges": [[5, 6], [6, 1]],
                },
                {"time": 40.0, "kind": "lose", "vehicle": 2},
            ],
        )
    )
    ep = sc.epochs
    assert [e.start for e in ep] == [0.0, 30.0, 40.0]
    assert ep[0].present.tolist() == [True] * 5 + [False]
    assert ep[1].present.all()
    assert ep[2].present.tolist() == [True, False, True, True, True, True]
    # Undirected join edges count both ways; the lost vehicle's edges are gone.
    edges2 = set(zip(ep[2].sources.tolist(), ep[2].targets.tolist(), strict=True))
    assert (4, 5) in edges2 and (5, 4) in edges2 and (5, 0) in edges2
    assert not any(1 in e for e in edges2)


def test_allow_unrooted_reports_every_interval() -> None:
    cut = [["target", 1], ["target", 2], [1, 2], [2, 3], [3, 4], [4, 5]]
    sc = load_scenario(
        case1(
            graph={
                "allow_unrooted": True,
                "schedule": [
                    {"time": 10.0, "edges": cut},
                    {"time": 20.0, "edges": case1()["graph"]["edges"]},
                    {"time": 30.0, "edges": cut},
                ],
            }
        )
    )
    assert unreachable_intervals(sc.epochs, sc.duration) == [(6, 10.0, 20.0), (6, 30.0, 50.0)]


# ------------------------------------------------------------------ re-spacing
@settings(max_examples=60, deadline=None)
@given(st.lists(st.floats(-10.0, 10.0), min_size=1, max_size=12))
def test_even_angles_keep_the_order_and_move_the_least(angles: list[float]) -> None:
    a = np.array(angles)
    b = even_angles(a)
    n = a.size
    wrapped = np.mod(b, 2 * math.pi)
    order = np.argsort(np.mod(a, 2 * math.pi), kind="stable")
    gaps = np.diff(np.append(wrapped[order], wrapped[order[0]] + 2 * math.pi))
    gaps = np.mod(gaps + 1e-9, 2 * math.pi) - 1e-9
    if n > 1:
        np.testing.assert_allclose(gaps, 2 * math.pi / n, atol=1e-9)
    # No common rotation of the even set moves the vehicles less (midrange optimum).
    worst = np.abs(b - a).max()
    for c in np.linspace(-0.5, 0.5, 11):
        assert np.abs(b + c - a).max() >= worst - 1e-9


def test_respace_profile_is_continuous_and_rate_bounded() -> None:
    sc = load_scenario(
        case1(
            duration=60.0,
            formation={"respace": True},
            events=[{"time": 25.0, "kind": "lose", "vehicle": 4}],
        )
    )
    t = np.arange(0.0, 60.0 + 1e-9, 0.01)
    a, ad = respace_profile(t, sc.epochs, sc.angles, sc.formation.respace_rate)
    assert np.abs(ad).max() <= sc.formation.respace_rate + 1e-12
    assert np.abs(np.diff(a, axis=0)).max() <= sc.formation.respace_rate * 0.01 + 1e-12
    assert np.abs(np.diff(ad, axis=0)).max() < 1e-3  # the rates are continuous too
    # The rates are the derivative of the angles.
    # (central differences: an error of h^2 |a'''| / 6 plus h |a''| at the two kinks)
    np.testing.assert_allclose(np.gradient(a, t, axis=0)[1:-1], ad[1:-1], atol=2e-4)
    keep = [0, 1, 2, 4, 5]
    end = np.sort(np.mod(a[-1, keep], 2 * math.pi))
    np.testing.assert_allclose(np.diff(end), 2 * math.pi / 5, atol=1e-12)
    # A six-vehicle team re-spaces within 15 s after a loss with the default rate.
    moving = np.flatnonzero(np.abs(ad).max(axis=1) > 0)
    assert t[moving[-1]] - 25.0 <= 15.0
    assert SMOOTHSTEP_PEAK * np.abs(a[-1] - a[0]).max() / sc.formation.respace_rate <= 15.0


# ----------------------------------------------------------------- link draws
def test_bernoulli_links_have_the_loss_probability() -> None:
    up = bernoulli_links(np.random.default_rng(1), 20000, np.array([0.0, 0.3, 0.6]))
    np.testing.assert_allclose(1.0 - up.mean(axis=0), [0.0, 0.3, 0.6], atol=0.015)


def test_markov_links_have_the_mean_durations() -> None:
    dt, up_t, down_t = 0.01, 2.0, 0.5
    up = markov_links(np.random.default_rng(2), 400_000, dt, np.array([up_t]), np.array([down_t]))
    s = up[:, 0].astype(int)
    assert s[0] == 1
    change = np.flatnonzero(np.diff(s)) + 1
    runs = np.diff(np.concatenate([[0], change, [s.size]]))
    kinds = s[np.concatenate([[0], change])]
    # Steps of a geometric duration of mean T: 1 / (1 - exp(-dt / T)).
    for kind, mean in ((1, up_t), (0, down_t)):
        expect = 1.0 / -math.expm1(-dt / mean)
        assert abs(runs[kinds == kind][1:].mean() / expect - 1.0) < 0.08
    assert abs((1 - s.mean()) - down_t / (up_t + down_t)) < 0.03
