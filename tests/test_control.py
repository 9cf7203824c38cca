"""The laws (14)-(15): the algebraic loop, its closed form, and the sampled map."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from encircle import TARGET, Graph, max_stable_sample_period, sampled_spectral_radius
from encircle.control import LawOperators, enclosing_rhs, exact_input, sampled_input, tick_map
from strategies import rooted_edges

RING6 = [[TARGET, 1], [TARGET, 2]] + [[i, i % 6 + 1] for i in range(1, 7)]
PATH3 = [[TARGET, 1], [TARGET, 2], [TARGET, 3], [1, 2], [2, 3]]


@given(rooted_edges(), st.floats(0.1, 5.0), st.integers(0, 2**31))
def test_exact_input_closed_form(case: tuple[int, list], k: float, seed: int) -> None:
    """Equal gains, one target estimate, moving R: U = r_vobj' + R' - k (r_vv - R - r_vobj)."""
    n, edges = case
    g = Graph.from_edges(n, edges)
    ops = LawOperators(g, np.full(n, k))
    rng = np.random.default_rng(seed)
    rvv = rng.normal(size=(3, n, 2))
    r = rng.normal(size=(3, n, 2))
    rd = rng.normal(size=(3, n, 2))
    r_vobj = rng.normal(size=(3, 1, 2))
    v_vobj = rng.normal(size=(3, 1, 2))
    q = enclosing_rhs(
        ops, rvv - r, np.broadcast_to(r_vobj, (3, n, 2)), np.broadcast_to(v_vobj, (3, n, 2)), rd
    )
    u = exact_input(ops, q)
    np.testing.assert_allclose(u, v_vobj + rd - k * (rvv - r - r_vobj), atol=1e-9)


@given(rooted_edges(), st.integers(0, 2**31))
def test_exact_input_satisfies_each_law(case: tuple[int, list], seed: int) -> None:
    """Row i of the solution satisfies (14) for leaders and (15) for followers."""
    n, edges = case
    g = Graph.from_edges(n, edges)
    rng = np.random.default_rng(seed)
    k = rng.uniform(0.2, 3.0, n)
    ops = LawOperators(g, k)
    rhat = rng.normal(size=(1, n, 2))
    est = rng.normal(size=(1, n, 2))  # each leader its own target estimate
    vel = rng.normal(size=(1, n, 2))
    rdot = rng.normal(size=(1, n, 2))
    u = exact_input(ops, enclosing_rhs(ops, rhat, est, vel, rdot))[0]
    a = g.vehicle_adjacency.toarray()
    b = g.leader_mask
    for i in range(n):
        total = np.zeros(2)
        if b[i]:
            total += -k[i] * (rhat[0, i] - est[0, i]) + vel[0, i] + rdot[0, i]
        for j in range(n):
            if a[i, j]:
                total += -k[i] * (rhat[0, i] - rhat[0, j]) + (u[j] - rdot[0, j]) + rdot[0, i]
        np.testing.assert_allclose(g.in_degree[i] * u[i], total, atol=1e-9)


def test_sampled_input_uses_previous_neighbour_inputs() -> None:
    g = Graph.from_edges(3, [[TARGET, 1], [1, 2], [2, 3]])
    ops = LawOperators(g, np.full(3, 1.0))
    q = np.zeros((1, 3, 2))
    prev = np.array([[[1.0, 0.0], [0.0, 2.0], [5.0, 5.0]]])
    u = sampled_input(ops, q, prev)
    np.testing.assert_allclose(u[0], [[0.0, 0.0], [1.0, 0.0], [0.0, 2.0]])


def test_spectral_radius_reference_values() -> None:
    ring = Graph.from_edges(6, RING6, undirected=True)
    assert max_stable_sample_period(ring, 1.5) == pytest.approx(0.0656, abs=5e-4)
    assert sampled_spectral_radius(ring, 1.5, 0.2) > 1.0
    path = Graph.from_edges(3, PATH3, undirected=True)
    assert sampled_spectral_radius(path, 0.3, 0.2) == pytest.approx(0.94, abs=0.005)


def test_tick_map_matches_direct_iteration() -> None:
    """The analysed map is the sampled law iterated on ideal integrators."""
    g = Graph.from_edges(6, RING6, undirected=True)
    k, ts = 1.5, 0.05
    ops = LawOperators(g, np.full(6, k))
    rng = np.random.default_rng(3)
    e = rng.normal(size=(1, 6, 2))
    v = np.array([0.06, -0.02])
    u_prev = np.zeros((1, 6, 2))
    phi = tick_map(g, np.full(6, k), ts)
    z = np.concatenate([e[0, :, 0], u_prev[0, :, 0] - v[0]])
    for _ in range(30):
        q = enclosing_rhs(ops, e, np.zeros((1, 6, 2)), np.broadcast_to(v, (1, 6, 2)), None)
        u = sampled_input(ops, q, u_prev)
        e = e + ts * (u - v)
        u_prev = u
        z = phi @ z
        np.testing.assert_allclose(z[:6], e[0, :, 0], atol=1e-10)
        np.testing.assert_allclose(z[6:], u[0, :, 0] - v[0], atol=1e-10)


def _kinds(n: int) -> dict[str, list[list[object]]]:
    """Undirected vehicle graphs of n vehicles of several kinds, each rooted at the target."""
    side = int(np.sqrt(n))
    grid = [[i, i + 1] for i in range(1, n) if i % side] + [
        [i, i + side] for i in range(1, n - side + 1)
    ]
    return {
        "ring, two leaders": [[TARGET, 1], [TARGET, 2]] + [[i, i % n + 1] for i in range(1, n + 1)],
        "path, one leader": [[TARGET, 1]] + [[i, i + 1] for i in range(1, n)],
        "star, the hub leads": [[TARGET, 1]] + [[1, i] for i in range(2, n + 1)],
        "complete, all lead": [[TARGET, i] for i in range(1, n + 1)]
        + [[i, j] for i in range(1, n + 1) for j in range(i + 1, n + 1)],
        "grid, a corner leads": [[TARGET, 1], *grid],
    }


@pytest.mark.parametrize("n", [5, 12, 40])
def test_the_closed_form_margin_equals_the_dense_eigenvalues(
    n: int, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The closed form of the sampled loop (equal gains, undirected vehicle graph) against
    the eigenvalues of the dense tick map, on small teams of several kinds (the closed
    form's size threshold lowered to reach them)."""
    from encircle import control

    k = 0.8
    for kind, edges in _kinds(n).items():
        g = Graph.from_edges(n, edges, undirected=True)
        monkeypatch.setattr(control, "CLOSED_FORM_MIN", 2)
        best = max_stable_sample_period(g, k)
        closed = [sampled_spectral_radius(g, k, t) for t in (0.01, 0.3, 1.0, 3.0)]
        monkeypatch.setattr(control, "CLOSED_FORM_MIN", 10**9)
        dense = [float(np.max(np.abs(np.linalg.eigvals(tick_map(g, np.full(n, k), t)))))
                 for t in (0.01, 0.3, 1.0, 3.0)]  # fmt: skip
        np.testing.assert_allclose(closed, dense, rtol=1e-9, err_msg=kind)
        # The largest stable period: the scan-and-bisect on the dense map finds it too.
        scanned = max_stable_sample_period(g, k)
        assert best is not None and scanned is not None, kind
        assert best == pytest.approx(scanned, rel=1e-5), kind
        for t, stable in ((0.999 * best, True), (1.001 * best, False)):
            rho = np.max(np.abs(np.linalg.eigvals(tick_map(g, np.full(n, k), t))))
            assert (rho < 1.0) == stable, (kind, t, rho)
