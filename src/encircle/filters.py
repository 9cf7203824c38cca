r"""The consensus filter (34)-(35) that fuses the leaders' noisy measurements.

Leader i holds a state :math:`x^c_i \in \mathbb{R}^2` and runs (34)

.. math:: \dot x^c_i = k_c \sum_{j\in\mathcal{N}_i}(x^c_j - x^c_i)
          + k_c \sum_{j\in\mathcal{J}_i}(\tilde r^j_{obj} - x^c_i),
          \qquad \mathcal{J}_i = \mathcal{N}_i \cup \{i\},

over the leader subgraph (the leaders' in-neighbours among leaders). Stacked,
this is (35):

.. math:: \dot x^c = -k_c (F \otimes I_2) x^c + k_c (G \otimes I_2)\tilde r_{obj},
          \quad F = I_m + \mathcal{D}_m + \mathcal{L}_m, \quad G = I_m + \mathcal{A}_m.

The eigenvalues of F lie in the Gershgorin interval (37)
:math:`[1 + d_{min}, 1 + 3 d_{max}]` and Lemma 1 bounds the noise-free error by
:math:`\epsilon = \nu\sqrt{m}/(k_c\lambda_{min}(F))` (38).

In sampled mode the filter is the forward-Euler discretisation at the
controller period, :math:`x^{k+1} = x^k + T_s \dot x^c(x^k, \tilde r^k)`, stable
while :math:`\rho(I - T_s k_c F) < 1`.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from functools import cached_property
from typing import TYPE_CHECKING

import numpy as np

from ._lazy import LazyModule
from .errors import EncircleWarning
from .graph import Graph

if TYPE_CHECKING:
    import scipy.sparse as sp
else:
    sp = LazyModule("scipy.sparse")

__all__ = [
    "FilterOperators",
    "epsilon_bound",
    "filter_rhs",
    "filter_rhs_nodewise",
    "gershgorin_interval",
    "leader_filter_rhs",
]


@dataclass(frozen=True, eq=False)
class FilterOperators:
    r"""The matrices of (35) on the leader subgraph, each (m, m) and sparse.

    .. math:: F = I_m + \mathcal{D}_m + \mathcal{L}_m, \qquad G = I_m + \mathcal{A}_m.

    Parameters
    ----------
    graph : Graph
        The team's graph; its edges among the leaders form the subgraph.
    gain : float
        :math:`k_c > 0`, 1/s.
    """

    graph: Graph
    gain: float

    @cached_property
    def _sub(self) -> tuple[np.ndarray, sp.csr_array]:
        return self.graph.leader_subgraph()

    @property
    def index(self) -> np.ndarray:
        """0-based vehicle indices of the m leaders."""
        return self._sub[0]

    @property
    def adjacency(self) -> sp.csr_array:
        """:math:`\\mathcal{A}_m`, shape (m, m)."""
        return self._sub[1]

    @cached_property
    def degree(self) -> np.ndarray:
        """Leader in-degrees :math:`d_i` within the leader subgraph, shape (m,)."""
        return np.asarray(self.adjacency.sum(axis=1)).ravel()

    @cached_property
    def F(self) -> sp.csr_array:
        """:math:`I + \\mathcal{D}_m + \\mathcal{L}_m = I + 2\\mathcal{D}_m - \\mathcal{A}_m`."""
        m = self.index.size
        return sp.csr_array(sp.eye_array(m) + sp.diags_array(2.0 * self.degree) - self.adjacency)

    @cached_property
    def G(self) -> sp.csr_array:
        """:math:`I + \\mathcal{A}_m`."""
        return sp.csr_array(sp.eye_array(self.index.size) + self.adjacency)

    def asymmetric_edges(self) -> list[tuple[int, int]]:
        """Leader-leader edges ``(from, to)`` (1-based) whose reverse is missing."""
        adj = self.adjacency
        diff = sp.csr_array(adj - adj.T)
        rows, cols = diff.nonzero()
        pairs = [
            (int(c), int(r)) for r, c in zip(rows, cols, strict=True) if diff[int(r), int(c)] > 0
        ]
        return [(int(self.index[s]) + 1, int(self.index[t]) + 1) for s, t in pairs]

    def warn_if_asymmetric(self) -> None:
        """Warn, naming one edge, when the leader subgraph is directed.

        Gershgorin's interval (37) and the bound (38) assume an undirected
        leader graph; a directed one still runs.
        """
        bad = self.asymmetric_edges()
        if bad:
            s, t = bad[0]
            warnings.warn(
                f"graph.edges: leader edge [{s}, {t}] has no reverse edge [{t}, {s}]; the "
                "consensus filter's guarantees (37)-(38) assume an undirected leader graph",
                EncircleWarning,
                stacklevel=3,
            )

    @cached_property
    def eigenvalues(self) -> np.ndarray:
        """Eigenvalues of F, sorted by real part, shape (m,)."""
        vals = np.linalg.eigvals(self.F.toarray())
        return vals[np.argsort(vals.real)]

    def euler_spectral_radius(self, period: float) -> float:
        """:math:`\\rho(I - T_s k_c F)` of the sampled filter."""
        return float(np.max(np.abs(1.0 - period * self.gain * self.eigenvalues)))

    def euler_max_period(self) -> float:
        """Largest stable period of the sampled filter, s.

        For an eigenvalue :math:`\\lambda` of :math:`k_c F` the Euler factor
        :math:`|1 - T\\lambda| < 1` holds for :math:`T < 2\\,\\mathrm{Re}\\lambda/|\\lambda|^2`.
        """
        lam = self.gain * self.eigenvalues
        return float(np.min(2.0 * lam.real / np.abs(lam) ** 2))


def filter_rhs(ops: FilterOperators, xc: np.ndarray, meas: np.ndarray) -> np.ndarray:
    """Matrix form (35) of the filter, :math:`-k_c F x^c + k_c G \\tilde r`.

    Parameters
    ----------
    xc, meas : numpy.ndarray, shape (T, m, 2)
        Filter states and the leaders' measurements, m.

    Returns
    -------
    numpy.ndarray, shape (T, m, 2), m/s.
    """
    from .control import apply_vehicles

    return ops.gain * (apply_vehicles(ops.G, meas) - apply_vehicles(ops.F, xc))


def filter_rhs_nodewise(
    adjacency: np.ndarray, gain: float, xc: np.ndarray, meas: np.ndarray
) -> np.ndarray:
    """Node-by-node form (34), a reference for tests (loops over leaders).

    ``adjacency`` is the dense (m, m) leader adjacency; ``xc`` and ``meas``
    have shape (m, 2).
    """
    m = adjacency.shape[0]
    out = np.zeros((m, 2))
    for i in range(m):
        neigh = [j for j in range(m) if adjacency[i, j]]
        for j in neigh:
            out[i] += gain * (xc[j] - xc[i])
        for j in [*neigh, i]:
            out[i] += gain * (meas[j] - xc[i])
    return out


def leader_filter_rhs(
    gain: float,
    xc: np.ndarray,
    meas: np.ndarray,
    xc_nbrs: np.ndarray,
    meas_nbrs: np.ndarray,
) -> np.ndarray:
    r"""One leader's row of (34)-(35), from its own data and its neighbour leaders'.

    .. math:: \dot x^c_i = k_c\Big[\tilde r_i + \sum_{j\in\mathcal N_i}\tilde r_j
              - (1 + 2 d_i) x^c_i + \sum_{j\in\mathcal N_i} x^c_j\Big],
              \qquad d_i = |\mathcal N_i|,

    the row of :math:`-k_c F x^c + k_c G\tilde r` (:func:`filter_rhs`) that the
    decentralized runtime evaluates on each leader.

    Parameters
    ----------
    gain : float
        :math:`k_c`, 1/s.
    xc, meas : numpy.ndarray, shape (2,)
        The leader's filter state and measurement, m.
    xc_nbrs, meas_nbrs : numpy.ndarray, shape (d, 2)
        Those of its in-neighbour leaders used this tick, m.

    Returns
    -------
    numpy.ndarray, shape (2,), m/s.
    """
    d = xc_nbrs.shape[0]
    drive = meas + meas_nbrs.sum(axis=0)
    pull = (1.0 + 2.0 * d) * xc - xc_nbrs.sum(axis=0)
    return np.asarray(gain * (drive - pull))


def gershgorin_interval(ops: FilterOperators) -> tuple[float, float]:
    """The interval (37), :math:`[1 + d_{min}, 1 + 3 d_{max}]`."""
    d = ops.degree
    return 1.0 + float(d.min()), 1.0 + 3.0 * float(d.max())


def epsilon_bound(ops: FilterOperators, nu: float) -> float:
    """Lemma 1's radius (38), :math:`\\nu\\sqrt{m}/(k_c\\lambda_{min}(F))`, m.

    For a directed leader graph the smallest real part is used.
    """
    lam = float(np.min(ops.eigenvalues.real))
    return nu * np.sqrt(ops.index.size) / (ops.gain * lam)
