"""Graph construction, matrices and Assumption 2 (paper Section II)."""

from __future__ import annotations

from typing import Any

import networkx as nx
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from encircle import TARGET, Graph, GraphError
from strategies import rooted_edges

RING6 = [[TARGET, 1], [TARGET, 2]] + [[i, i % 6 + 1] for i in range(1, 7)]


# ------------------------------------------------------------------ reference values
def test_ring_matrices() -> None:
    g = Graph.from_edges(6, RING6, undirected=True)
    assert g.leaders == (1, 2)
    assert g.followers == (3, 4, 5, 6)
    np.testing.assert_array_equal(g.in_degree, [3, 3, 2, 2, 2, 2])
    m = g.grounded_laplacian.toarray()
    assert m[0, 0] == 3 and m[0, 1] == -1 and m[0, 5] == -1 and m[0, 2] == 0
    lap = g.laplacian().toarray()
    assert lap.shape == (7, 7)
    np.testing.assert_array_equal(lap[6], 0)  # the target receives nothing
    np.testing.assert_array_equal(lap[:6, :6], m)


def test_edge_direction_convention() -> None:
    # [1, 2]: vehicle 2 receives vehicle 1's information, so a_21 = 1.
    g = Graph.from_edges(2, [[TARGET, 1], [1, 2]])
    a = g.adjacency.toarray()
    assert a[1, 0] == 1 and a[0, 1] == 0
    assert a[0, 2] == 1  # a_{1, N+1}: vehicle 1 is a leader


def test_networkx_round_trip() -> None:
    g = Graph.from_edges(4, [[TARGET, 1], [1, 2], [2, 3], [3, 4], [4, 1]])
    h = Graph.from_networkx(g.to_networkx())
    assert sorted(map(str, h.edges)) == sorted(map(str, g.edges))
    und = nx.Graph([(TARGET, 1), (1, 2), (2, 3)])
    gu = Graph.from_networkx(und)
    assert gu.num_edges == 5  # target edge once, two vehicle edges both ways


# ------------------------------------------------------------------ properties
@given(rooted_edges())
def test_laplacian_rows_sum_to_zero_and_m_nonsingular(case: tuple[int, list]) -> None:
    n, edges = case
    g = Graph.from_edges(n, edges)
    lap = g.laplacian().toarray()
    np.testing.assert_allclose(lap.sum(axis=1), 0.0)
    m = g.grounded_laplacian.toarray()
    # M is a nonsingular M-matrix: M 1 = b and every eigenvalue has positive real part.
    np.testing.assert_allclose(m @ np.ones(n), g.leader_mask.astype(float))
    assert np.min(np.linalg.eigvals(m).real) > 0


@given(rooted_edges(min_n=3))
def test_removing_all_paths_is_detected(case: tuple[int, list]) -> None:
    n, edges = case
    # Cut every edge into vehicle n: it becomes unreachable.
    cut = [e for e in edges if e[1] != n]
    with pytest.raises(GraphError, match=r"cannot be reached") as info:
        Graph.from_edges(n, cut)
    named = str(info.value).split("vehicle(s) ")[1].split(" cannot")[0]
    assert str(n) in named.split(", ")


# ------------------------------------------------------------------ bad input
@pytest.mark.parametrize(
    ("edges", "pattern"),
    [
        ([[TARGET, 1], [1, 1]], r"graph.edges\[1\]: got self-loop"),
        ([[TARGET, 1], [1, 7]], r"graph.edges\[1\]\[1\]: got vehicle 7, expected a vehicle"),
        ([[TARGET, 1], [1, 0]], r"graph.edges\[1\]\[1\]: got vehicle 0"),
        ([[TARGET, 1], [1, TARGET]], r"no edge into the target"),
        ([[TARGET, 1], [1, 2], [1, 2]], r"duplicates edges\[1\]"),
        ([[TARGET, 1], ["robot", 2]], r"expected 'target' or a vehicle number"),
        ([[TARGET, 1], [1, 2, 3]], r"expected a pair"),
        ([[TARGET, 1], [1, 2]], r"vehicle\(s\) 3, 4, 5, 6 cannot be reached"),
    ],
)
def test_bad_edges(edges: list, pattern: str) -> None:
    with pytest.raises(GraphError, match=pattern):
        Graph.from_edges(6, edges)


def test_undirected_duplicate_is_named() -> None:
    with pytest.raises(GraphError, match="undirected"):
        Graph.from_edges(3, [[TARGET, 1], [1, 2], [2, 1], [2, 3]], undirected=True)


def test_too_few_vehicles() -> None:
    with pytest.raises(GraphError, match=r"vehicles.count: got 1"):
        Graph.from_edges(1, [[TARGET, 1]])


def test_large_sparse_graph_fits() -> None:
    n = 100_000
    rng = np.random.default_rng(0)
    parents = [TARGET] + [int(p) + 1 for p in rng.integers(0, np.arange(1, n))]
    edges = [[parents[0], 1]] + [[parents[i], i + 1] for i in range(1, n)]
    g = Graph.from_edges(n, edges)
    assert g.grounded_laplacian.nnz <= 2 * n
    assert not g.unreachable()


# ------------------------------------------------------------------ r-robustness
def _robust_by_definition(n: int, edges: list[tuple[int, int]], r: int) -> bool:
    """LeBlanc et al.'s definition, by brute force over every pair of disjoint sets."""
    import itertools

    inn = {v: {u for u, w in edges if w == v} for v in range(n)}

    def reachable(s: frozenset[int]) -> bool:
        return any(len(inn[v] - s) >= r for v in s)

    subsets = [frozenset(c) for k in range(1, n + 1) for c in itertools.combinations(range(n), k)]
    return all(
        reachable(a) or reachable(b) for a, b in itertools.product(subsets, subsets) if not a & b
    )


@settings(max_examples=60, deadline=None)
@given(
    n=st.integers(2, 6),
    data=st.data(),
)
def test_robustness_is_the_definitions(n: int, data: st.DataObject) -> None:
    from encircle.graph import robustness

    pairs = [(u, v) for u in range(n) for v in range(n) if u != v]
    edges = data.draw(st.lists(st.sampled_from(pairs), unique=True))
    src = np.array([u for u, _ in edges], dtype=np.int64)
    dst = np.array([v for _, v in edges], dtype=np.int64)
    got = robustness(n, src, dst)
    for r in range(1, (n + 1) // 2 + 2):
        assert _robust_by_definition(n, edges, r) == (r <= got), (r, got, edges)


def test_robustness_of_known_graphs() -> None:
    from encircle.graph import robustness

    def complete(n: int) -> int:
        e = [(u, v) for u in range(n) for v in range(n) if u != v]
        return robustness(n, np.array([u for u, _ in e]), np.array([v for _, v in e]))

    assert [complete(n) for n in (2, 3, 4, 5, 6, 7)] == [1, 2, 2, 3, 3, 4]  # ceil(n / 2)
    ring = Graph.from_edges(6, [("target", 1), *[(i, i % 6 + 1) for i in range(1, 7)]],
                            undirected=True)  # fmt: skip
    assert ring.robustness() == 1


_LABELS = st.one_of(st.integers(-1, 7), st.just(TARGET), st.just("3"), st.just(True))


@given(
    n=st.integers(2, 6),
    edges=st.lists(st.lists(_LABELS, min_size=1, max_size=3), min_size=1, max_size=10),
    undirected=st.booleans(),
)
def test_whole_array_edge_check_agrees_with_the_edge_by_edge_walk(
    n: int, edges: list[list[Any]], undirected: bool
) -> None:
    import encircle.graph as graph

    def outcome() -> Any:
        try:
            return graph.edge_arrays(n, edges, undirected=undirected)
        except GraphError as exc:
            return str(exc)

    fast = outcome()
    whole = graph._valid_edge_arrays
    try:
        graph._valid_edge_arrays = lambda *args: None  # the walk alone
        walked = outcome()
    finally:
        graph._valid_edge_arrays = whole
    if isinstance(walked, str):
        assert fast == walked  # the same error, naming the same edge
    else:
        np.testing.assert_array_equal(fast[0], walked[0])
        np.testing.assert_array_equal(fast[1], walked[1])
