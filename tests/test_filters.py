"""The consensus filter (34)-(38): reference values, properties and the runtime filter."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import encircle
from encircle import TARGET, Graph
from encircle.filters import (
    FilterOperators,
    epsilon_bound,
    filter_rhs,
    filter_rhs_nodewise,
    gershgorin_interval,
)


# ------------------------------------------------------------------ strategies
@st.composite
def team_graphs(draw: st.DrawFn, directed: bool = False, max_n: int = 8) -> tuple[Graph, list]:
    """A valid graph: random leaders, random leader-leader edges, followers on a chain.

    Returns the graph and its edge list (undirected pairs listed once when
    ``directed`` is false).
    """
    n = draw(st.integers(2, max_n))
    leaders = sorted(draw(st.sets(st.integers(1, n), min_size=1, max_size=n)))
    pairs = [(a, b) for a in leaders for b in leaders if a < b]
    if directed:
        pairs += [(b, a) for a, b in pairs]
    chosen = [p for p in pairs if draw(st.booleans())]
    edges: list[list[int | str]] = [["target", i] for i in leaders]
    edges += [list(p) for p in chosen]
    placed = list(leaders)
    for f in (v for v in range(1, n + 1) if v not in leaders):
        edges.append([draw(st.sampled_from(placed)), f])
        placed.append(f)
    return Graph.from_edges(n, edges, undirected=not directed), edges


def _leader_adjacency_by_hand(graph: Graph) -> np.ndarray:
    """Leader adjacency from the edge list, independent of ``leader_subgraph``."""
    leaders = list(graph.leaders)
    adj = np.zeros((len(leaders), len(leaders)))
    for a, b in graph.edges:
        if a in leaders and b in leaders:
            adj[leaders.index(b), leaders.index(a)] = 1.0  # b receives a
    return adj


# ------------------------------------------------------------ reference values
def test_three_node_path_eigenvalues_and_gershgorin() -> None:
    g = Graph.from_edges(
        3, [("target", 1), ("target", 2), ("target", 3), (1, 2), (2, 3)], undirected=True
    )
    ops = FilterOperators(g, 1.0)
    np.testing.assert_allclose(ops.eigenvalues.real, [4 - np.sqrt(3), 3.0, 4 + np.sqrt(3)])
    np.testing.assert_allclose(ops.eigenvalues.real, [2.2679, 3.0, 5.7321], atol=1e-4)
    assert gershgorin_interval(ops) == (2.0, 7.0)


def test_epsilon_bound_two_leaders_reference() -> None:
    # NOTES section 5: two leaders, k_c = 5, nu = 0.06 gives about 0.0085 m.
    ops = FilterOperators(encircle.load_scenario("paper-sim-case1").network, 5.0)
    assert epsilon_bound(ops, 0.06) == pytest.approx(0.06 * np.sqrt(2) / (5 * 2.0))
    assert epsilon_bound(ops, 0.06) == pytest.approx(0.0085, abs=5e-5)


def test_euler_limit_is_where_the_spectral_radius_reaches_one() -> None:
    ops = FilterOperators(encircle.load_scenario("paper-experiment").network, 1.0)
    limit = ops.euler_max_period()
    assert limit == pytest.approx(2.0 / (4 + np.sqrt(3)))
    assert ops.euler_spectral_radius(0.999 * limit) < 1.0 < ops.euler_spectral_radius(1.001 * limit)


# ------------------------------------------------------------------ properties
@settings(max_examples=30)
@given(team_graphs(directed=True), st.floats(0.1, 20.0), st.integers(0, 2**31 - 1))
def test_matrix_form_35_equals_nodewise_34(
    built: tuple[Graph, list], gain: float, seed: int
) -> None:
    graph, _ = built
    ops = FilterOperators(graph, gain)
    rng = np.random.default_rng(seed)
    m = len(graph.leaders)
    xc = rng.normal(size=(m, 2))
    meas = rng.normal(size=(m, 2))
    adj = _leader_adjacency_by_hand(graph)
    np.testing.assert_array_equal(ops.adjacency.toarray(), adj)
    matrix = filter_rhs(ops, xc[None], meas[None])[0]
    nodewise = filter_rhs_nodewise(adj, gain, xc, meas)
    np.testing.assert_allclose(matrix, nodewise, rtol=1e-12, atol=1e-12)


@settings(max_examples=40)
@given(team_graphs(max_n=12))
def test_filter_eigenvalues_inside_gershgorin_interval(built: tuple[Graph, list]) -> None:
    graph, _ = built
    ops = FilterOperators(graph, 1.0)
    lo, hi = gershgorin_interval(ops)
    vals = ops.eigenvalues
    assert np.all(np.abs(vals.imag) < 1e-9)  # undirected: F is symmetric
    assert np.all(vals.real >= lo - 1e-9)
    assert np.all(vals.real <= hi + 1e-9)


@settings(max_examples=25)
@given(team_graphs(directed=True, max_n=10))
def test_directed_filter_real_parts_inside_gershgorin_interval(built: tuple[Graph, list]) -> None:
    graph, _ = built
    ops = FilterOperators(graph, 1.0)
    lo, hi = gershgorin_interval(ops)
    assert np.all(ops.eigenvalues.real >= lo - 1e-9)
    assert np.all(ops.eigenvalues.real <= hi + 1e-9)


@st.composite
def moving_targets(draw: st.DrawFn) -> dict:
    heading = draw(st.floats(-np.pi, np.pi))
    speed = draw(st.floats(0.0, 0.3))
    if draw(st.booleans()):
        return {"motion": "line", "heading": heading, "speed": speed}
    radius = draw(st.floats(0.5, 5.0))
    return {"motion": "circle", "radius": radius, "speed": speed, "phase": heading}


@settings(max_examples=20)
@given(team_graphs(), st.floats(0.5, 20.0), moving_targets())
def test_noise_free_filter_error_inside_epsilon_bound(
    built: tuple[Graph, list], gain: float, target: dict
) -> None:
    """Lemma 1 (38), stacked over the leaders: ||x^c - 1 (x) r_obj|| <= epsilon.

    The filter starts at the first measurement, so e(0) = 0 and
    ||e(t)|| <= int ||exp(-k_c F s)|| sqrt(m) nu ds <= epsilon holds from t = 0 on
    (F is symmetric). With ``sensor.period = dt`` the measurement is held for one
    step only: the held samples differ from the true position by at most nu*dt,
    and the filter averages them with nonnegative weights summing to one
    (-F is Metzler, G >= 0, F^-1 G 1 = 1), so they add at most sqrt(m) nu dt.
    A longer sensor period would add nu * period and the bound (38) would not
    apply as stated.
    """
    graph, edges = built
    dt = 0.01
    scenario = encircle.load_scenario(
        {
            "duration": 12.0,
            "dt": dt,
            "vehicles": {"count": graph.n, "initial_poses": [[0.0, 0.0, 0.0]] * graph.n},
            "graph": {"edges": edges, "undirected": True},
            "target": target,
            "filter": {"enabled": True, "gain": gain},
            "sensor": {"covariance": 0.0, "period": dt},
        }
    )
    ops = FilterOperators(scenario.network, gain)
    nu = scenario.build_target().max_speed(scenario.duration)
    m = len(graph.leaders)
    eps = epsilon_bound(ops, nu)
    run = encircle.simulate_filter(scenario)
    stacked = np.sqrt(np.sum(run.error[0] ** 2, axis=(1, 2)))  # (n_t,)
    assert np.all(stacked <= eps + np.sqrt(m) * nu * dt + 1e-9)


def test_epsilon_bound_is_tight_for_a_regular_leader_graph() -> None:
    # For a d-regular leader graph and a straight line, the steady error is
    # -(k_c F)^-1 1 v with norm exactly epsilon: the test above can fail.
    sc = encircle.load_scenario(
        {
            "duration": 20.0,
            "dt": 0.01,
            "vehicles": {"count": 4, "initial_poses": [[0.0, 0.0, 0.0]] * 4},
            "graph": {
                "edges": [["target", i] for i in range(1, 5)] + [[1, 2], [2, 3], [3, 4], [4, 1]],
                "undirected": True,
            },
            "target": {"motion": "line", "speed": 0.1},
            "filter": {"enabled": True, "gain": 2.0},
            "sensor": {"period": 0.01},
        }
    )
    ops = FilterOperators(sc.network, 2.0)
    eps = epsilon_bound(ops, 0.1)
    run = encircle.simulate_filter(sc)
    final = float(np.sqrt(np.sum(run.error[0, -1] ** 2)))
    # The one-step hold adds a lag of at most nu*dt per leader (see above).
    assert eps - 1e-9 <= final <= eps + 2 * 0.1 * 0.01


# ------------------------------------------------------- the filter at runtime
def test_full_simulation_filter_error_inside_epsilon_bound() -> None:
    """The same bound on the recorded filter states of a full Case 1 run (noise off)."""
    sc = encircle.load_scenario("paper-sim-case1").replace(
        duration=10.0, dt=0.01, **{"sensor.covariance": 0.0, "sensor.period": 0.01}
    )
    res = encircle.simulate(sc)
    lead = np.asarray(sc.network.leaders) - 1
    ex = res["filter_x"][0][:, lead] - res["target_x"][:, None]
    ey = res["filter_y"][0][:, lead] - res["target_y"][:, None]
    stacked = np.sqrt(np.sum(ex**2 + ey**2, axis=1))
    eps = epsilon_bound(FilterOperators(sc.network, 5.0), 0.06)
    assert np.all(stacked <= eps + np.sqrt(2) * 0.06 * 0.01 + 1e-7)
    assert stacked[-1] > 0.9 * eps  # the bound is nearly attained (2-regular pair)


@pytest.mark.parametrize("mode", ["exact", "sampled"])
def test_filter_alone_matches_full_simulation(mode: str) -> None:
    """``simulate_filter`` reproduces the filter states of ``simulate`` (same noise)."""
    name = "paper-sim-case1" if mode == "exact" else "paper-experiment"
    sc = encircle.load_scenario(name).replace(duration=8.0)
    res = encircle.simulate(sc, trials=2, seed=11)
    run = encircle.simulate_filter(sc, trials=2, seed=11)
    lead = np.asarray(run.leaders) - 1
    tol = 1e-5 if mode == "exact" else 1e-12  # RK4 truncation vs exact propagation
    np.testing.assert_allclose(run.estimate[..., 0], res["filter_x"][:, :, lead], atol=tol)
    np.testing.assert_allclose(run.estimate[..., 1], res["filter_y"][:, :, lead], atol=tol)
    np.testing.assert_allclose(run.rms(), res.trial_metrics["filter_rmse"], rtol=1e-4)


def test_filter_starts_at_first_measurement_and_followers_have_nan() -> None:
    sc = encircle.load_scenario("paper-sim-case1").replace(duration=1.0)
    res = encircle.simulate(sc)
    lead = np.asarray(sc.network.leaders) - 1
    np.testing.assert_array_equal(res["filter_x"][0, 0, lead], res["meas_x"][0, 0, lead])
    followers = np.asarray(sc.network.followers) - 1
    assert np.all(np.isnan(res["filter_x"][0][:, followers]))
    assert np.all(np.isnan(res["meas_y"][0][:, followers]))


def test_filter_off_has_no_filter_rmse() -> None:
    sc = encircle.load_scenario("paper-sim-case1").replace(
        duration=2.0, **{"filter.enabled": False}
    )
    res = encircle.simulate(sc)
    assert res.metrics["filter_rmse"] is None
    assert np.all(np.isnan(res["filter_x"]))


def test_asymmetric_leader_graph_warns_naming_the_edge() -> None:
    sc = encircle.load_scenario(
        {
            "duration": 0.5,
            "vehicles": {"count": 3},
            "graph": {"edges": [["target", 1], ["target", 2], [1, 2], [2, 3]]},
            "filter": {"enabled": True},
        }
    )
    with pytest.warns(encircle.EncircleWarning, match=r"leader edge \[1, 2\] has no reverse"):
        encircle.simulate(sc)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        encircle.simulate(sc.replace(**{"filter.enabled": False}))


def test_sampled_filter_beyond_euler_limit_is_refused() -> None:
    sc = encircle.load_scenario("paper-experiment").replace(**{"filter.gain": 2.0})
    # 0.2 s exceeds 2 / (k_c lambda_max) = 0.174 s.
    for run in (encircle.simulate, encircle.simulate_filter):
        with pytest.raises(encircle.UnstableSettingError, match="consensus filter") as info:
            run(sc)
        assert info.value.max_stable_period == pytest.approx(1.0 / (4 + np.sqrt(3)))


def test_filter_velocity_option_runs_and_differs() -> None:
    sc = encircle.load_scenario("paper-sim-case1").replace(duration=3.0, dt=0.02)
    measured = encircle.simulate(sc)
    filt = encircle.simulate(sc.replace(**{"filter.target_velocity": "filter"}))
    assert not np.allclose(measured["u_x"], filt["u_x"])
    np.testing.assert_allclose(measured["filter_x"], filt["filter_x"], equal_nan=True)


def test_epsilon_bound_by_hand_on_three_leaders() -> None:
    """(38) worked by hand: three leaders on a path, undirected, F = I + D + L =
    [[3, -1, 0], [-1, 5, -1], [0, -1, 3]], whose eigenvalues are 3 (on [1, 0, -1]) and
    the roots of l^2 - 8 l + 13 (on [a, b, a]), 4 -+ sqrt(3): lambda_min = 4 - sqrt(3);
    directed 1 -> 2 -> 3, F = [[1, 0, 0], [-1, 3, 0], [0, -1, 3]]: lambda_min = 1."""
    path = [[TARGET, 1], [TARGET, 2], [TARGET, 3], [1, 2], [2, 3]]
    nu, kc = 0.06, 5.0
    undirected = FilterOperators(Graph.from_edges(3, path, undirected=True), kc)
    np.testing.assert_array_equal(
        undirected.F.toarray(), [[3.0, -1.0, 0.0], [-1.0, 5.0, -1.0], [0.0, -1.0, 3.0]]
    )
    hand = nu * math.sqrt(3.0) / (kc * (4.0 - math.sqrt(3.0)))
    assert epsilon_bound(undirected, nu) == pytest.approx(hand, rel=1e-12)
    assert epsilon_bound(undirected, nu) == pytest.approx(0.0091645, rel=1e-4)
    directed = FilterOperators(Graph.from_edges(3, path), kc)
    assert epsilon_bound(directed, nu) == pytest.approx(nu * math.sqrt(3.0) / kc, rel=1e-12)
    # Linear in the noise bound, inverse in the gain.
    assert epsilon_bound(undirected, 2 * nu) == pytest.approx(2 * hand, rel=1e-12)
    doubled = FilterOperators(Graph.from_edges(3, path, undirected=True), 2 * kc)
    assert epsilon_bound(doubled, nu) == pytest.approx(hand / 2, rel=1e-12)
