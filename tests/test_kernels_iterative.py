"""Exact mode's iterative solve of M U = q (encircle.kernels.iterative) on graphs with cycles.

Its preconditioned operator and numbering (symmetric Gauss-Seidel by Eisenstat's trick,
components in topological order), its agreement with the direct (SuperLU) solve at N = 2,000 within bounds
derived from the tolerance, its determinism across schedules, segments and runs, and
the run it stops when it does not converge.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from benchmarks.run import big_graph, cyclic_graph

import encircle
from encircle.errors import NumericalError
from encircle.graph import Graph
from encircle.kernels import build
from encircle.kernels import iterative as itr
from encircle.plan import make_plan
from encircle.results import VEHICLE_VARS

N = 2000
GAIN = 0.8
DT = 0.01


def _scenario(duration: float = 0.5) -> dict[str, Any]:
    # The fixed circle, one gain, no saturation and an ideal sensor: the virtual points
    # then obey r_vv' = u, with u = -k r_hat + (terms of the target alone).
    return {
        "duration": duration,
        "dt": DT,
        "vehicles": {
            "count": N,
            "gain": GAIN,
            "initial_region": {"x": [-30, 30], "y": [-30, 30]},
        },
        "graph": {"edges": cyclic_graph(N, seed=3), "undirected": False},
        "formation": {"radius": 20.0},
        "target": {"motion": "line", "speed": 0.5, "heading": 0.4},
        "sensor": {"covariance": 0.0},
    }


@pytest.fixture(scope="module")
def scenario() -> Any:
    return encircle.load_scenario(_scenario())


@pytest.fixture
def iterative(monkeypatch: pytest.MonkeyPatch) -> None:
    """Exact mode takes the iterative solve at N = 2,000 (the direct one by default)."""
    monkeypatch.setattr(build, "SPARSE_LU_LIMIT", N - 1)


def _graph(n: int, edges: list[list[Any]]) -> Graph:
    return Graph.from_edges(n, edges)


# ------------------------------------------------------------ the preconditioner
def _inputs(g: Graph) -> Any:
    return build.iterative_inputs(g, build.no_solver())


def test_operator_is_the_split_symmetric_gauss_seidel_system() -> None:
    g = _graph(N, cyclic_graph(N, seed=5))
    solver = _inputs(g)
    m = sp.csr_array((solver.mdat, solver.midx, solver.mptr), shape=(N, N))
    d = sp.diags_array(m.diagonal())
    lower = sp.csr_array(sp.tril(m))  # D + E
    upper = sp.csr_array(sp.triu(m))  # D + F
    v = np.array([1.0, 1j]) @ np.random.default_rng(1).normal(size=(2, N))
    t = spla.spsolve_triangular(upper, d @ v, lower=False)
    want = spla.spsolve_triangular(lower, m @ t, lower=True)
    out = np.zeros(N, dtype=complex)
    itr._operator(solver, v, out, np.zeros(N, dtype=complex))
    np.testing.assert_allclose(out, want, rtol=0, atol=1e-12 * np.abs(want).max())
    np.testing.assert_array_equal(solver.dinv, 1.0 / m.diagonal())
    # On an acyclic graph the components' order is topological: M = D + E there, and
    # the preconditioned operator is the identity.
    dag = _graph(200, big_graph(200, seed=2))
    solver = _inputs(dag)
    m = sp.csr_array((solver.mdat, solver.midx, solver.mptr), shape=(200, 200))
    assert sp.triu(m, k=1).nnz == 0
    v = np.arange(200) * (1 + 2j)
    out = np.zeros(200, dtype=complex)
    itr._operator(solver, v, out, np.zeros(200, dtype=complex))
    np.testing.assert_allclose(out, v, rtol=1e-13)


def test_solve_order_puts_every_link_between_components_forward() -> None:
    from scipy.sparse.csgraph import connected_components

    # Two cycles, the second fed by the first, plus a chain out of the second.
    edges = [["target", 3], [1, 2], [2, 3], [3, 1], [3, 4], [4, 5], [5, 4], [5, 6], [6, 7]]
    g = _graph(7, edges)
    order = build.solve_order(g)
    assert sorted(order.tolist()) == list(range(7))
    pos = np.empty(7, dtype=int)
    pos[order] = np.arange(7)
    _, label = connected_components(g.vehicle_adjacency, directed=True, connection="strong")
    for src, dst in zip(g.sources, g.targets, strict=True):
        if src < g.n and label[src] != label[dst]:
            assert pos[src] < pos[dst]


# ------------------------------------------------------------ against the direct solve
def test_default_keeps_superlu_up_to_the_limit_and_iterates_beyond(
    scenario: Any, monkeypatch: pytest.MonkeyPatch
) -> None:
    plan = make_plan(scenario)
    assert build.model(plan, True).solver.iterative == 0  # N = 2,000 <= SPARSE_LU_LIMIT
    monkeypatch.setattr(build, "SPARSE_LU_LIMIT", N - 1)
    md = build.model(plan, True)
    assert md.solver.iterative == 1
    assert md.solver.tol == itr.SOLVE_TOLERANCE
    assert build.model(plan, False).solver.iterative == 0  # sampled mode solves nothing


def test_iterative_agrees_with_direct_within_the_tolerance_bound(
    scenario: Any, monkeypatch: pytest.MonkeyPatch
) -> None:
    direct = encircle.simulate(scenario)
    monkeypatch.setattr(build, "SPARSE_LU_LIMIT", N - 1)
    # A new scenario object: simulate keeps the set-up (the SuperLU factors) of this one.
    ours = encircle.simulate(scenario.replace())
    m = sp.csc_array(scenario.network.grounded_laplacian)
    eps = itr.SOLVE_TOLERANCE
    # ||M^-1||_inf = max_i (M^-1 1)_i, M^-1 >= 0 (an M-matrix).
    inv_norm = float(spla.spsolve(m, np.ones(N)).max())
    u_dir = direct.data["u_x"][0] + 1j * direct.data["u_y"][0]  # (steps + 1, N)
    u_it = ours.data["u_x"][0] + 1j * ours.data["u_y"][0]
    q = np.array([m @ u for u in u_dir])  # q = M U of each recorded command
    # At t = 0 the two runs solve for the same q: the residual meets the tolerance
    # (up to the direct solve's own round-off) ...
    r0 = np.linalg.norm(m @ u_it[0] - q[0]) / np.linalg.norm(q[0])
    assert r0 <= eps * (1 + 1e-3) + 1e-13
    # ... and each input is within ||M^-1||_inf ||r||_inf <= ||M^-1||_inf eps ||q||_2.
    err = inv_norm * eps * np.linalg.norm(q, axis=1).max() * 1.1
    assert np.abs(u_it[0] - u_dir[0]).max() <= err
    # The virtual points obey r_vv' = -k r_vv + f(t) + e(t) with |e| <= err at every
    # stage, so they part by at most t err (x 2 for the RK4 step's own round-off).
    t = ours.time
    for var in ("x_vv", "y_vv"):
        gap = np.abs(ours.data[var][0] - direct.data[var][0]).max(axis=1)
        assert (gap <= 2.0 * t * err + 1e-12).all(), var
    assert not np.array_equal(ours.data["u_x"], direct.data["u_x"])  # a different solve


def test_iterative_solve_is_deterministic_across_schedules_segments_and_runs(
    scenario: Any, iterative: None
) -> None:
    sc = scenario.replace(duration=0.1)
    first = encircle.simulate(sc, trials=2, schedule="trials")
    again = encircle.simulate(sc, trials=2, schedule="trials")
    veh = encircle.simulate(sc, trials=2, schedule="vehicles")
    seen: list[float] = []
    parts = encircle.simulate(sc, trials=2, schedule="vehicles", progress=seen.append)
    assert len(seen) > 2  # the run went in segments; the warm start carries over
    alone = encircle.simulate(sc, trials=1, first_trial=1, schedule="trials")
    for name in VEHICLE_VARS:
        np.testing.assert_array_equal(again.data[name], first.data[name])
        np.testing.assert_array_equal(veh.data[name], first.data[name])
        np.testing.assert_array_equal(parts.data[name], first.data[name])
        np.testing.assert_array_equal(alone.data[name][0], first.data[name][1])


# ------------------------------------------------------------ when it does not converge
def test_a_solve_that_does_not_converge_stops_the_run_naming_the_component(
    scenario: Any, iterative: None, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(itr, "SOLVE_MAX_ITERATIONS", 2)
    with pytest.raises(NumericalError) as info:
        encircle.simulate(scenario.replace(duration=0.1))
    msg = str(info.value)
    assert "\n" not in msg
    assert "iterative solve of M U = q stopped after 2 iterations" in msg
    assert "strongly connected component of" in msg
    assert "result up to the last good step is kept" in msg
    assert info.value.time == 0.0  # the first command already failed
    assert not info.value.result.complete
    assert info.value.result.time.size == 0


def test_failure_message_names_the_least_grounded_component() -> None:
    # A bidirectional ring of 40 vehicles with one target link, and ten vehicles that
    # hear the target (the first also hears the ring): the ring is the weak part.
    ring = [[i, i % 40 + 1] for i in range(1, 41)] + [[i % 40 + 1, i] for i in range(1, 41)]
    chain = [["target", i] for i in range(41, 51)] + [[40, 41]]
    g = _graph(50, [["target", 1], *ring, *chain])
    msg = itr.failure_message(g, 7, 3e-6, 400, 1e-10)
    assert "stopped after 400 iterations at relative residual 3e-06" in msg
    assert "tolerance 1e-10" in msg
    assert "vehicle 8" in msg
    assert "component of 40 vehicles (1, 2, 3, ...) receives 1 link from" in msg
    assert "0.025 per vehicle" in msg
