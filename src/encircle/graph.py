"""Information-exchange graphs rooted at the target (paper Section II, Assumption 2).

Nodes are the vehicles ``1..N`` and the target, written ``"target"`` (node N+1
of the paper). An edge ``(j, i)`` means that ``i`` receives ``j``'s
information, so ``a_ij = 1`` (eq. (1)). Vehicle ``i`` is a *leader* when the
target is one of its in-neighbours, ``b_i = a_{i,N+1} = 1``.

Internally vehicles are indexed ``0..N-1`` and the target is index ``N``.
All matrices are :mod:`scipy.sparse` CSR so that teams of 10^5 vehicles fit.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from functools import cached_property
from typing import TYPE_CHECKING, Any

import numpy as np

from ._lazy import LazyModule
from .errors import GraphError

if TYPE_CHECKING:
    import networkx as nx
    import scipy.sparse as sp
else:
    sp = LazyModule("scipy.sparse")

__all__ = [
    "ROBUSTNESS_LIMIT",
    "TARGET",
    "Graph",
    "edge_arrays",
    "reached_from_target",
    "robustness",
]

TARGET = "target"

Node = int | str


def _node_index(node: Any, n: int, path: str) -> int:
    """Map a node label to its internal index (vehicles 0..N-1, target N)."""
    if isinstance(node, str):
        if node == TARGET:
            return n
        try:
            node = int(node)
        except ValueError:
            raise GraphError(
                path, f"got {node!r}, expected 'target' or a vehicle number 1..{n}"
            ) from None
    if isinstance(node, bool) or not isinstance(node, int | np.integer):
        raise GraphError(path, f"got {node!r}, expected 'target' or a vehicle number 1..{n}")
    if not 1 <= int(node) <= n:
        raise GraphError(path, f"got vehicle {node}, expected a vehicle number 1..{n}")
    return int(node) - 1


def _label(index: int, n: int) -> Node:
    return TARGET if index == n else index + 1


def edge_arrays(
    n: int,
    edges: Iterable[Sequence[Node]],
    *,
    undirected: bool = False,
    path: str = "graph.edges",
) -> tuple[np.ndarray, np.ndarray]:
    """The internal indices ``(sources, targets)``, each (E,) int64, of an edge list.

    Checks each edge as :meth:`Graph.from_edges` does (nodes, no self-loop, no
    duplicate, no edge into the target) but not Assumption 2, so that graphs over a
    part of the team (a changing team) can be parsed; see :func:`reached_from_target`.
    """
    if n < 2:
        raise GraphError("vehicles.count", f"got {n}, expected at least 2 vehicles")
    fast = _valid_edge_arrays(n, edges, undirected)
    if fast is not None:
        return fast
    # The edge-by-edge walk: slower, and names the first bad edge.
    seen: dict[tuple[int, int], int] = {}
    src: list[int] = []
    dst: list[int] = []
    for k, edge in enumerate(edges):
        here = f"{path}[{k}]"
        if isinstance(edge, str | bytes) or len(edge) != 2:
            raise GraphError(here, f"got {edge!r}, expected a pair [from, to]")
        a = _node_index(edge[0], n, f"{here}[0]")
        b = _node_index(edge[1], n, f"{here}[1]")
        if b == n:
            raise GraphError(
                here,
                f"got {list(edge)!r}, expected no edge into the target "
                "(the target receives no information)",
            )
        if a == b:
            raise GraphError(here, f"got self-loop {list(edge)!r}, expected from != to")
        pairs = [(a, b)]
        if undirected and a != n:
            pairs.append((b, a))
        for p in pairs:
            if p in seen:
                first = seen[p]
                how = " (the graph is undirected)" if undirected else ""
                raise GraphError(
                    here,
                    f"got {list(edge)!r}, which duplicates edges[{first}]{how}; "
                    "expected each edge once",
                )
            seen[p] = k
            src.append(p[0])
            dst.append(p[1])
    return np.array(src, dtype=np.int64), np.array(dst, dtype=np.int64)


def _valid_edge_arrays(
    n: int, edges: Iterable[Sequence[Node]], undirected: bool
) -> tuple[np.ndarray, np.ndarray] | None:
    """:func:`edge_arrays` of a list of valid edges, checked as whole arrays (a million
    edges in a fraction of a second); ``None`` for anything else (a bad edge, a label
    given as text other than ``"target"``), which the edge-by-edge walk then names."""
    if not isinstance(edges, list) or not edges:
        return None
    if not all(type(e) is list and len(e) == 2 for e in edges):
        return None
    flat = [node for e in edges for node in e]
    if not all(type(v) is int or v == TARGET for v in flat):
        return None
    is_target = np.array([v == TARGET for v in flat], dtype=bool)
    number = np.array([0 if v == TARGET else v for v in flat], dtype=np.int64)
    if ((number[~is_target] < 1) | (number[~is_target] > n)).any():
        return None
    index = np.where(is_target, n, number - 1)
    a, b = index[0::2], index[1::2]
    if (b == n).any() or (a == b).any():
        return None
    if undirected:
        # Each edge, then its reverse unless it leaves the target: the walk's order.
        both = np.empty((a.size, 2, 2), dtype=np.int64)
        both[:, 0, 0], both[:, 0, 1], both[:, 1, 0], both[:, 1, 1] = a, b, b, a
        keep = np.ones((a.size, 2), dtype=bool)
        keep[:, 1] = a != n
        pairs = both[keep]
        src, dst = pairs[:, 0], pairs[:, 1]
    else:
        src, dst = a, b
    codes = src * (n + 1) + dst
    if np.unique(codes).size != codes.size:
        return None
    return src.copy(), dst.copy()


def reached_from_target(n: int, sources: np.ndarray, targets: np.ndarray) -> np.ndarray:
    """Which vehicles a directed path from the target reaches, shape (N,) bool (Assumption 2)."""
    # csgraph pulls in scipy.linalg: imported here to keep ``import encircle`` light.
    from scipy.sparse.csgraph import breadth_first_order

    m = n + 1
    # Row i of `forward` lists the nodes that i sends to: the transpose of A.
    forward = sp.csr_array((np.ones(sources.size), (sources, targets)), shape=(m, m))
    order = breadth_first_order(forward, n, directed=True, return_predecessors=False)
    reached = np.zeros(m, dtype=bool)
    reached[order] = True
    return reached[:n]


#: Most nodes whose robustness :func:`robustness` computes exactly (it enumerates the
#: 2^n subsets: 2^16 of them, a fraction of a second).
ROBUSTNESS_LIMIT = 16


def robustness(n: int, sources: np.ndarray, targets: np.ndarray) -> int:
    r"""The largest r for which the digraph on nodes ``0..n-1`` is r-robust.

    LeBlanc et al. (2013): a nonempty set S is *r-reachable* when some node of S
    has at least r in-neighbours outside S; the graph is **r-robust** when of any
    two nonempty disjoint sets S_1, S_2, at least one is r-reachable. With F
    faulty neighbours per node (F-local), W-MSR (each node drops the F largest
    and the F smallest neighbour values beyond its own) brings the normal nodes
    to agreement when the graph is (2F + 1)-robust.

    Exact, over the 2^n subsets: the sets that are not r-reachable, U, and by a
    sum over subsets (zeta transform) whether the complement of each holds one
    of them; the graph is r-robust when no set of U has another of U in its
    complement. Every graph is 0-robust; none of n >= 2 nodes is more than
    ceil(n / 2)-robust (the complete graph is exactly that).

    Parameters
    ----------
    n : int
        Nodes, at most :data:`ROBUSTNESS_LIMIT`.
    sources, targets : numpy.ndarray of int, shape (E,)
        The edges ``sources[e] -> targets[e]``.
    """
    if n > ROBUSTNESS_LIMIT:
        raise GraphError("graph", f"robustness of {n} nodes: at most {ROBUSTNESS_LIMIT}")
    full = (1 << n) - 1
    sets = np.arange(1 << n, dtype=np.int64)
    in_mask = np.zeros(n, dtype=np.int64)
    for u, v in zip(np.asarray(sources).tolist(), np.asarray(targets).tolist(), strict=True):
        in_mask[v] |= 1 << u
    # outside[v, S]: in-neighbours of v outside S (only read where v is in S).
    outside = np.stack([np.bitwise_count(in_mask[v] & (full & ~sets)) for v in range(n)])
    member = ((sets[None, :] >> np.arange(n)[:, None]) & 1).astype(bool)
    best = 0
    for r in range(1, (n + 1) // 2 + 1):
        reach = np.any(member & (outside >= r), axis=0)
        unreach = ~reach
        unreach[0] = False  # the empty set is not a candidate
        holds = unreach.copy()
        for bit in range(n):  # holds[C]: some subset of C is not r-reachable
            has = (sets >> bit) & 1 == 1
            holds[has] |= holds[sets[has] ^ (1 << bit)]
        if np.any(unreach & holds[full & ~sets]):
            break
        best = r
    return best


@dataclass(frozen=True, eq=False)
class Graph:
    r"""A directed information-exchange graph over N vehicles and the target.

    The graph is validated on construction: no self-loops, no duplicate
    edges, no edge *into* the target, and every vehicle reachable from the
    target by a directed path (Assumption 2). The last condition is exactly
    what makes the grounded Laplacian :math:`M = L_f + \operatorname{diag}(b)`
    nonsingular.

    Parameters
    ----------
    n : int
        Number of vehicles N >= 2.
    sources, targets : numpy.ndarray of int, shape (E,)
        Internal indices of the edges ``sources[e] -> targets[e]`` (vehicles
        ``0..N-1``, target ``N``). Build graphs with :meth:`from_edges` or
        :meth:`from_networkx` rather than directly.

    Examples
    --------
    >>> g = Graph.from_edges(3, [("target", 1), (1, 2), (2, 3)])
    >>> g.leaders
    (1,)
    """

    n: int
    sources: np.ndarray = field(repr=False)
    targets: np.ndarray = field(repr=False)

    def __post_init__(self) -> None:
        if self.n < 2:
            raise GraphError("vehicles.count", f"got {self.n}, expected at least 2 vehicles")
        src = np.asarray(self.sources, dtype=np.int64)
        dst = np.asarray(self.targets, dtype=np.int64)
        object.__setattr__(self, "sources", src)
        object.__setattr__(self, "targets", dst)
        src.setflags(write=False)
        dst.setflags(write=False)
        unreachable = self.unreachable()
        if unreachable:
            names = ", ".join(str(v) for v in unreachable)
            raise GraphError(
                "graph.edges",
                f"vehicle(s) {names} cannot be reached from the target by a directed "
                "path; expected a spanning tree rooted at the target (Assumption 2)",
            )

    # ------------------------------------------------------------------ builders
    @classmethod
    def from_edges(
        cls,
        n: int,
        edges: Iterable[Sequence[Node]],
        *,
        undirected: bool = False,
        path: str = "graph.edges",
    ) -> Graph:
        """Build a graph from an edge list ``[[from, to], ...]``.

        Parameters
        ----------
        n : int
            Number of vehicles.
        edges : iterable of pairs
            Each pair ``(from, to)``: ``to`` receives ``from``'s information.
            Nodes are vehicle numbers ``1..n`` or ``"target"``.
        undirected : bool
            If true, every vehicle-vehicle edge also works in the reverse
            direction. Target edges stay directed (the target listens to no one).
        path : str
            Key path used in error messages.
        """
        src, dst = edge_arrays(n, edges, undirected=undirected, path=path)
        return cls(n, src, dst)

    @classmethod
    def from_networkx(cls, graph: nx.DiGraph | nx.Graph, n: int | None = None) -> Graph:
        """Build from a networkx graph whose nodes are ``"target"`` and ``1..N``.

        An undirected :class:`networkx.Graph` makes vehicle-vehicle edges work
        both ways; an edge touching the target is taken as ``target -> vehicle``.
        """
        import networkx as nx

        vehicles = [v for v in graph.nodes if v != TARGET]
        count = n if n is not None else len(vehicles)
        if isinstance(graph, nx.DiGraph):
            return cls.from_edges(count, list(graph.edges), path="graph")
        edges: list[tuple[Node, Node]] = []
        for a, b in graph.edges:
            if b == TARGET:
                a, b = b, a
            edges.append((a, b))
        return cls.from_edges(count, edges, undirected=True, path="graph")

    def to_networkx(self) -> nx.DiGraph:
        """The graph as a :class:`networkx.DiGraph` with nodes ``"target"``, ``1..N``."""
        import networkx as nx

        g = nx.DiGraph()
        g.add_node(TARGET)
        g.add_nodes_from(range(1, self.n + 1))
        g.add_edges_from(
            (_label(int(a), self.n), _label(int(b), self.n))
            for a, b in zip(self.sources, self.targets, strict=True)
        )
        return g

    # ------------------------------------------------------------------ matrices
    @property
    def edges(self) -> list[tuple[Node, Node]]:
        """Edges as labelled pairs ``(from, to)``."""
        return [
            (_label(int(a), self.n), _label(int(b), self.n))
            for a, b in zip(self.sources, self.targets, strict=True)
        ]

    @cached_property
    def adjacency(self) -> sp.csr_array:
        """Adjacency :math:`\\mathcal{A}_{N+1}`, ``a_ij = 1`` for edge j -> i, shape (N+1, N+1)."""
        m = self.n + 1
        data = np.ones(self.sources.size)
        return sp.csr_array((data, (self.targets, self.sources)), shape=(m, m))

    @cached_property
    def vehicle_adjacency(self) -> sp.csr_array:
        """Adjacency among vehicles only, :math:`\\mathcal{A}_f`, shape (N, N)."""
        keep = self.sources < self.n
        data = np.ones(int(keep.sum()))
        return sp.csr_array(
            (data, (self.targets[keep], self.sources[keep])), shape=(self.n, self.n)
        )

    @cached_property
    def leader_mask(self) -> np.ndarray:
        """``b_i = a_{i,N+1}`` as booleans, shape (N,)."""
        b = np.zeros(self.n, dtype=bool)
        b[self.targets[self.sources == self.n]] = True
        b.setflags(write=False)
        return b

    @cached_property
    def leaders(self) -> tuple[int, ...]:
        """1-based numbers of the vehicles that see the target."""
        return tuple(int(i) + 1 for i in np.flatnonzero(self.leader_mask))

    @property
    def followers(self) -> tuple[int, ...]:
        """1-based numbers of the vehicles that do not see the target."""
        return tuple(int(i) + 1 for i in np.flatnonzero(~self.leader_mask))

    @cached_property
    def in_degree(self) -> np.ndarray:
        """``deg_i = sum_{j=1}^{N+1} a_ij``, counting the target edge, shape (N,)."""
        d = np.bincount(self.targets, minlength=self.n + 1)[: self.n].astype(float)
        d.setflags(write=False)
        return d

    def degree(self) -> sp.csr_array:
        """Degree matrix :math:`\\mathcal{D}_{N+1}` (2), shape (N+1, N+1)."""
        d = np.bincount(self.targets, minlength=self.n + 1).astype(float)
        return sp.diags_array(d, format="csr")

    def laplacian(self) -> sp.csr_array:
        """Laplacian :math:`\\mathcal{L}_{N+1} = \\mathcal{D} - \\mathcal{A}` (3), shape (N+1, N+1).

        The target's row is zero: it receives nothing.
        """
        return sp.csr_array(self.degree() - self.adjacency)

    @cached_property
    def grounded_laplacian(self) -> sp.csc_array:
        r"""Grounded Laplacian :math:`M = L_f + \operatorname{diag}(b)`, shape (N, N).

        :math:`L_f` is the Laplacian among vehicles; :math:`M` is the vehicles'
        block of :math:`\mathcal{L}_{N+1}`. It is a nonsingular M-matrix exactly
        when every vehicle is reachable from the target.
        """
        m = sp.diags_array(self.in_degree) - self.vehicle_adjacency
        return sp.csc_array(m)

    def leader_subgraph(self) -> tuple[np.ndarray, sp.csr_array]:
        """Edges among leaders, used by the consensus filter (34).

        Returns
        -------
        index : numpy.ndarray of int, shape (m,)
            0-based vehicle indices of the leaders, ascending.
        adjacency : scipy.sparse.csr_array, shape (m, m)
            ``a_pq = 1`` when leader ``index[p]`` receives leader ``index[q]``.
        """
        index = np.flatnonzero(self.leader_mask)
        sub = self.vehicle_adjacency[index][:, index]
        return index, sp.csr_array(sub)

    # -------------------------------------------------------------- reachability
    def robustness(self) -> int:
        """The largest r for which the vehicle graph (the vehicles and the edges between
        them; the target's edges are the trusted camera, which W-MSR does not filter)
        is r-robust (:func:`robustness`): W-MSR tolerates F faulty vehicles per
        neighbourhood when it is at least 2F + 1."""
        keep = self.sources < self.n
        return robustness(self.n, self.sources[keep], self.targets[keep])

    def unreachable(self) -> list[int]:
        """Vehicles (1-based) with no directed path from the target (Assumption 2)."""
        reached = reached_from_target(self.n, self.sources, self.targets)
        return [int(i) + 1 for i in np.flatnonzero(~reached)]

    @property
    def num_edges(self) -> int:
        """Number of directed edges, counting both directions of undirected ones."""
        return int(self.sources.size)

    def __repr__(self) -> str:
        return f"Graph(n={self.n}, edges={self.num_edges}, leaders={list(self.leaders)})"
