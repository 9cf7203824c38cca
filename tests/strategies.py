"""Hypothesis strategies shared by the tests: random valid graphs and scenarios."""

from __future__ import annotations

from typing import Any

from hypothesis import strategies as st

from encircle import TARGET


@st.composite
def rooted_edges(draw: st.DrawFn, min_n: int = 2, max_n: int = 7) -> tuple[int, list[list[Any]]]:
    """A vehicle count and an edge list with a spanning tree rooted at the target.

    Each vehicle, in a random order, takes a parent among the target and the
    vehicles placed before it; random extra vehicle-vehicle and target edges
    are added on top. Every vehicle is therefore reachable (Assumption 2).
    """
    n = draw(st.integers(min_n, max_n))
    order = draw(st.permutations(list(range(1, n + 1))))
    edges: set[tuple[Any, Any]] = set()
    placed: list[Any] = [TARGET]
    for v in order:
        parent = draw(st.sampled_from(placed))
        edges.add((parent, v))
        placed.append(v)
    extra = draw(
        st.lists(
            st.tuples(st.integers(1, n), st.integers(1, n)).filter(lambda p: p[0] != p[1]),
            max_size=2 * n,
        )
    )
    edges.update(extra)
    leaders_extra = draw(st.lists(st.integers(1, n), max_size=2))
    edges.update((TARGET, v) for v in leaders_extra)
    return n, [list(e) for e in sorted(edges, key=str)]
