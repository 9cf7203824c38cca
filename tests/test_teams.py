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

from encircle import simulate
from encircle.cli import app
from encircle.errors import ScenarioError
from encircle.report import HEADING_TOL, RADIUS_TOL, SPACING_TOL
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
        "rejoin-after-loss",
        case1(
            events=[
                {"time": 10.0, "kind": "lose", "vehicle": 6},
                {"time": 20.0, "kind": "join", "vehicle": 6, "pose": [0, 0, 0], "edges": [[5, 6]]},
            ]
        ),
        "events[1].vehicle: got vehicle 6, which was lost before t = 20 s",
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
    (
        "estimated-velocity",
        {
            **case1(formation={"respace": True}),
            "filter": {"enabled": True, "target_velocity": "estimated"},
        },
        "filter.target_velocity: got 'estimated' with a changing team",
    ),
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


# --------------------------------------------------------------- simulations
TWO_PI = 2.0 * math.pi


def final_gaps(res: Any, keep: list[int]) -> np.ndarray:
    """Bearing gaps round the target between consecutive vehicles of ``keep`` at the end, rad."""
    x = res["x_vv"][0, -1, keep] - res["x_vobj"][-1]
    y = res["y_vv"][0, -1, keep] - res["y_vobj"][-1]
    phi = np.arctan2(y, x)
    return np.mod(np.diff(np.append(phi, phi[0])), TWO_PI)


def ideal(data: dict[str, Any]) -> dict[str, Any]:
    """The scenario with an ideal sensor (filter off, no noise): the error decays at rate k."""
    data["filter"]["enabled"] = False
    data["sensor"]["covariance"] = 0.0
    return data


def enclosing_error(res: Any) -> np.ndarray:
    """|r_hat_i - r_vobj|, the error of (14)-(15), shape (n_t, N), m."""
    ex = res["x_vv"][0] - res["R_x"][0] - res["x_vobj"][:, None]
    ey = res["y_vv"][0] - res["R_y"][0] - res["y_vobj"][:, None]
    return np.hypot(ex, ey)


@pytest.fixture(scope="module")
def lose4() -> dict[str, Any]:
    out = {}
    for respace in (False, True):
        data = case1(
            duration=60.0,
            formation={"respace": respace},
            events=[{"time": 25.0, "kind": "lose", "vehicle": 4}],
        )
        out[respace] = simulate(data)
    out[None] = simulate(case1(duration=60.0))
    return out


def test_a_loss_with_respace_ends_evenly_spaced_with_c1_c3_met(lose4: dict[Any, Any]) -> None:
    res = lose4[True]
    keep = [0, 1, 2, 4, 5]
    np.testing.assert_allclose(final_gaps(res, keep), TWO_PI / 5, atol=SPACING_TOL * TWO_PI / 5)
    m = res.trial_metrics
    assert m["final_max_abs_err_radius"][0] < RADIUS_TOL * 2.0
    assert m["final_max_abs_err_spacing"][0] < SPACING_TOL * TWO_PI / 5
    # C3: the noisy filter's target velocity keeps Case 1's own heading error near the
    # 0.1 rad tolerance (0.120 rad in this trial); the five do as the six do.
    fixed = lose4[None].trial_metrics["final_max_abs_err_heading"][0]
    assert m["final_max_abs_err_heading"][0] < max(HEADING_TOL, fixed + 0.01)
    assert 0.0 < m["respace_time"][0] < 15.0
    # The lost vehicle stopped where it was, and is not present from 25 s on.
    k = int(np.searchsorted(res.time, 25.0))
    assert np.all(res["x"][0, k:, 3] == res["x"][0, k, 3])
    assert res["present"][0, k:, 3].sum() == 0 and res["present"][0, :k, 3].all()
    assert np.isnan(res["err_radius"][0, k:, 3]).all()


def test_a_loss_without_respace_keeps_the_gap(lose4: dict[Any, Any]) -> None:
    res = lose4[False]
    gaps = final_gaps(res, [0, 1, 2, 4, 5])
    # The gap left by vehicle 4 stays twice the others: 2 (2 pi / 6), not 2 pi / 5.
    np.testing.assert_allclose(gaps, [1, 1, 2, 1, 1] * np.full(5, TWO_PI / 6), atol=0.05)
    m = res.trial_metrics
    assert m["final_max_abs_err_spacing"][0] < SPACING_TOL * TWO_PI / 6  # to the assignment
    assert np.isnan(m["respace_time"][0])  # never evenly spaced


def test_a_join_ends_with_six_evenly_spaced() -> None:
    data = case1(
        duration=60.0,
        graph={"edges": RING5},
        formation={"respace": True},
        events=[
            {
                "time": 30.0,
                "kind": "join",
                "vehicle": 6,
                "pose": [-3.0, 2.0, 0.0],
                "edges": [[5, 6], [6, 1]],
            }
        ],
    )
    res = simulate(data)
    np.testing.assert_allclose(final_gaps(res, list(range(6))), TWO_PI / 6, atol=0.05 * TWO_PI / 6)
    k = int(np.searchsorted(res.time, 30.0))
    assert np.all(res["x"][0, :k, 5] == -3.0) and not res["present"][0, :k, 5].any()
    assert res["present"][0, k:].all()
    # Before the join the five present were evenly spaced too (re-spacing from t = 0).
    np.testing.assert_allclose(
        np.mod(np.diff(res.assigned_angles[k - 1, :5]), TWO_PI), TWO_PI / 5, atol=1e-12
    )
    assert res.trial_metrics["final_max_abs_err_radius"][0] < RADIUS_TOL * 2.0


def test_a_follower_cut_off_stops_decaying_then_decays_at_rate_k() -> None:
    cut = [["target", 1], ["target", 2], [1, 2], [2, 3], [5, 6], [6, 1]]
    full = case1()["graph"]["edges"]
    data = ideal(
        case1(
            duration=30.0,
            graph={
                "allow_unrooted": True,
                "schedule": [{"time": 10.0, "edges": cut}, {"time": 20.0, "edges": full}],
            },
        )
    )
    sc = load_scenario(data)
    assert unreachable_intervals(sc.epochs, sc.duration) == [(4, 10.0, 20.0)]
    res = simulate(sc)
    e = enclosing_error(res)[:, 3]
    t = res.time
    k = 1.5
    k10, k20 = np.searchsorted(t, 10.0), np.searchsorted(t, 20.0)
    # Before the cut: exp(-k t); during it vehicle 4 holds still while the target moves on.
    np.testing.assert_allclose(e[:k10], e[0] * np.exp(-k * t[:k10]), rtol=1e-6)
    assert e[k20] > 1e6 * e[k10] * math.exp(-k * 10.0)
    assert e[k20] > 0.5  # about 10 s x 0.06 m/s of target travel
    # After it: exp(-k (t - 20)) again.
    after = slice(k20, k20 + 1000)
    np.testing.assert_allclose(e[after], e[k20] * np.exp(-k * (t[after] - 20.0)), rtol=1e-6)


def test_switching_rooted_graphs_every_2_s_still_decays_at_rate_k() -> None:
    other = [["target", 3], [3, 4], [4, 5], [5, 6], [6, 1], [1, 2]]
    full = case1()["graph"]["edges"]
    schedule = [{"time": 2.0 * j, "edges": other if j % 2 else full} for j in range(1, 10)]
    data = ideal(case1(duration=20.0, graph={"schedule": schedule, "undirected": False}))
    data["graph"]["edges"] = full + [[b, a] for a, b in full if a != "target"]
    res = simulate(data)
    e = enclosing_error(res)
    t = res.time
    live = t <= 12.0  # beyond, the error nears round-off
    # RK4 integrates the poses, not the virtual points: 2e-6 relative over the first
    # steps, where the vehicles turn fast; a graph that slowed the decay would be far off.
    np.testing.assert_allclose(e[live], e[0] * np.exp(-1.5 * t[live, None]), rtol=2e-5)


def test_a_team_that_changes_nothing_runs_as_the_fixed_team() -> None:
    # Sampled mode: every link up gives the fixed-graph law to the bit.
    data = load_scenario("paper-experiment").to_dict()
    fixed = simulate(data, trials=2, seed=3)
    data["graph"]["link_loss"] = 0.0
    data["graph"]["schedule"] = [{"time": 10.0, "edges": data["graph"]["edges"]}]
    same = simulate(data, trials=2, seed=3)
    for name in ("x", "y", "theta", "u_x", "filter_x"):
        np.testing.assert_array_equal(same[name], fixed[name])
    # Exact mode: its M^-1 is refactored in the kernel, equal to round-off.
    d1 = case1(duration=10.0)
    d2 = case1(duration=10.0, graph={"schedule": [{"time": 5.0, "edges": d1["graph"]["edges"]}]})
    a, b = simulate(d1), simulate(d2)
    np.testing.assert_allclose(b["x"], a["x"], atol=1e-9)


def test_link_draws_repeat_per_trial() -> None:
    data = load_scenario("paper-experiment").to_dict()
    data["duration"] = 10.0
    data["graph"]["link_loss"] = 0.4
    many = simulate(data, trials=3, seed=7)
    one = simulate(data, trials=1, seed=7, first_trial=1)
    np.testing.assert_array_equal(one["x"][0], many["x"][1])
    again = simulate(data, trials=3, seed=7)
    np.testing.assert_array_equal(again["x"], many["x"])
    data["graph"]["link_loss"] = 0.0
    lossless = simulate(data, trials=3, seed=7)
    assert not np.array_equal(lossless["x"], many["x"])
    # Same poses: the link draws come after the poses and the noise.
    np.testing.assert_array_equal(lossless["x"][:, 0], many["x"][:, 0])


def test_a_changing_team_metrics_only_equal_the_full_run() -> None:
    data = case1(
        duration=30.0,
        formation={"respace": True},
        events=[{"time": 10.0, "kind": "lose", "vehicle": 4}],
    )
    full = simulate(data, trials=2)
    only = simulate(data, trials=2, record="metrics")
    assert not only.has_signals
    for name, value in full.trial_metrics.items():
        np.testing.assert_array_equal(only.trial_metrics[name], value)
    assert np.isfinite(only.error_quantiles["err_radius"]).all()
    assert np.isfinite(only.trial_metrics["respace_time"]).all()


@pytest.mark.parametrize("mode", ["exact", "sampled"])
def test_both_schedules_give_the_same_numbers(mode: str) -> None:
    data = case1(
        duration=12.0,
        mode=mode,
        graph={"edges": RING5},
        formation={"respace": True},
        events=[
            {"time": 4.0, "kind": "lose", "vehicle": 4},
            {
                "time": 8.0,
                "kind": "join",
                "vehicle": 6,
                "pose": [1.0, -2.0, 0.5],
                "edges": [[5, 6], [6, 1]],
            },
        ],
    )
    if mode == "exact":
        data["graph"].update(link_up_time=2.0, link_down_time=0.5)
    else:
        data["graph"]["link_loss"] = 0.3
        data["sample_period"] = 0.05  # 0.2 s is unstable for k = 1.5 on this ring
    a = simulate(data, trials=2, seed=5, schedule="trials")
    b = simulate(data, trials=2, seed=5, schedule="vehicles")
    for name in ("x", "y", "theta", "u_x", "R_x", "filter_x"):
        np.testing.assert_array_equal(b[name], a[name])


def test_check_lists_the_unreachable_intervals(tmp_path: Path) -> None:
    cut = [["target", 1], ["target", 2], [1, 2], [2, 3], [3, 4], [4, 5]]
    data = case1(graph={"allow_unrooted": True, "schedule": [{"time": 10.0, "edges": cut}]})
    path = tmp_path / "cut.toml"
    path.write_text(dumps_toml(data), encoding="utf-8")
    res = CliRunner().invoke(app, ["check", str(path)])
    assert res.exit_code == 0, res.output
    assert "UNREACHABLE: vehicle 6 from 10 s to 50 s" in res.stdout
    doc = CliRunner().invoke(app, ["check", str(path), "--json"])
    assert [6, 10.0, 50.0] in __import__("json").loads(doc.stdout)["analysis"][
        "unreachable_intervals"
    ]


#: The bound docs/changing-teams.md states for the experiment with link loss 0.3:
#: every trial settles and ends within 5 % of xi (measured worst of 20 trials: 4.1 %).
LOSS_RADIUS_BOUND = 0.05


def test_sampled_link_loss_0_3_on_the_experiment_converges_within_the_bound() -> None:
    data = load_scenario("paper-experiment").to_dict()
    data["graph"]["link_loss"] = 0.3
    res = simulate(data, trials=20, seed=0, record="metrics")
    m = res.trial_metrics
    xi = data["formation"]["radius"]
    assert np.all(m["final_max_abs_err_radius"] < LOSS_RADIUS_BOUND * xi)
    assert np.all(np.isfinite(m["settling_time_radius"]))
    assert np.all(m["final_max_abs_err_spacing"] < 0.1)
    # The loss costs something: the lossless run settles sooner in the worst trial.
    data["graph"]["link_loss"] = 0.0
    clean = simulate(data, trials=20, seed=0, record="metrics").trial_metrics
    assert clean["settling_time_radius"].max() < m["settling_time_radius"].max()


def test_the_runtime_reads_stale_ticks_from_the_scenario_and_runs_a_changing_team() -> None:
    from encircle.runtime.agent import check_supported
    from encircle.runtime.config import RuntimeConfig

    sc = load_scenario("paper-experiment").replace(**{"graph.stale_ticks": 7})
    assert RuntimeConfig().stale(sc) == 7
    assert RuntimeConfig(stale_ticks=2).stale(sc) == 2
    assert "--stale-ticks" not in RuntimeConfig().to_args()
    # A changing team runs in the runtime (tests/test_runtime.py equals it to simulate).
    check_supported(sc.replace(**{"graph.link_loss": 0.2}))
