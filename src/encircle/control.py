r"""The enclosing laws (14)-(15) in continuous (exact) and sampled form.

With :math:`\hat r_i = r_{vv,i} - R_i`, :math:`\hat r_{N+1} = r_{vobj}` and
:math:`R_{N+1} = 0`, both laws read (17)

.. math:: \deg_i u_i = \sum_{j=1}^{N+1} a_{ij}\left[-k_i(\hat r_i - \hat r_j)
          + \dot{\hat r}_j + \dot R_i\right],

and :math:`\dot{\hat r}_j = u_j - \dot R_j` couples each vehicle's input to its
neighbours' inputs. Stacked, with the grounded Laplacian
:math:`M = L_f + \operatorname{diag}(b)`,

.. math:: M U = q, \quad q_i = b_i[\dot r_{vobj} - k_i(\hat r_i - r_{vobj})]
          - k_i \sum_{j\le N} a_{ij}(\hat r_i - \hat r_j) + (M\dot R)_i.

*Exact mode* solves this linear system at every evaluation (M is factored
once, sparse LU). For a common target estimate, since :math:`M\mathbf 1 = b`,
the error :math:`e = \hat r - 1\otimes r_{vobj}` obeys
:math:`\dot e = -M^{-1} K M e`, whose eigenvalues are the gains :math:`k_i`;
with equal gains :math:`\dot e = -k e`, exponential convergence at exactly rate k
on every graph that satisfies Assumption 2.

*Sampled mode* is a digital controller at period :math:`T_s`: at tick k
vehicle i uses current positions and the input :math:`u_j^{k-1}` its
neighbours computed at the previous tick,

.. math:: u^k = D^{-1}\left[q^k + \mathcal{A}_f u^{k-1}\right], \quad u^{-1} = 0.

For a common target estimate moving at constant velocity and ideal
integrators :math:`r_{vv}^{k+1} = r_{vv}^k + T_s u^k`, the errors evolve by the
linear tick-to-tick map

.. math:: \begin{bmatrix} e^{k+1} \\ w^k \end{bmatrix} =
          \begin{bmatrix} I - T_s K D^{-1} M & T_s D^{-1}\mathcal{A}_f \\
                          -K D^{-1} M & D^{-1}\mathcal{A}_f \end{bmatrix}
          \begin{bmatrix} e^{k} \\ w^{k-1} \end{bmatrix},

:math:`w = u - 1\otimes\dot r_{vobj}`; its spectral radius decides stability.

With equal gains k and an undirected vehicle graph the map needs no
eigenvalue problem of its own. An eigenvector :math:`(e, w)` with eigenvalue
:math:`\lambda` has :math:`w = (\lambda - 1) e / (T_s \lambda)`, and with
:math:`P = D^{-1} M` (so :math:`D^{-1}\mathcal{A}_f = I - P`) each eigenvalue
:math:`\mu` of P gives the two roots of

.. math:: \lambda^2 + (\mu(1 + T_s k) - 2)\lambda + 1 - \mu = 0.

P is similar to the symmetric :math:`D^{-1/2} M D^{-1/2}`, so
:math:`0 < \mu_{min} \le \mu \le \mu_{max} < 2`. The Jury conditions give
stability exactly when :math:`T_s < (4 - 2\mu_{max}) / (k \mu_{max})`, and
the largest root modulus, :math:`\sqrt{1 - \mu}` while the roots are
complex and increasing in :math:`\mu` once they are real, is quasi-convex
in :math:`\mu`: the spectral radius is the larger of its values at
:math:`\mu_{min}` and :math:`\mu_{max}`. Two extreme eigenvalues of a sparse
symmetric matrix replace the 2N x 2N problems (:func:`tick_extremes`); teams
of at least :data:`CLOSED_FORM_MIN` vehicles use it.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from typing import TYPE_CHECKING

import numpy as np

from ._lazy import LazyModule
from .graph import Graph

if TYPE_CHECKING:
    import scipy.sparse as sp
    import scipy.sparse.linalg as spla
else:
    sp = LazyModule("scipy.sparse")

# scipy.linalg and scipy.sparse.linalg are imported where used: together they are
# most of the import time of the package (``import encircle`` stays light).

__all__ = [
    "LawOperators",
    "apply_vehicles",
    "enclosing_rhs",
    "exact_input",
    "max_stable_sample_period",
    "sampled_input",
    "sampled_spectral_radius",
    "tick_extremes",
    "tick_map",
    "vehicle_sampled_input",
]

#: Dense eigenvalue problems up to this many vehicles; sparse Arnoldi beyond.
DENSE_LIMIT = 1500
#: Teams at least this large with equal gains and an undirected vehicle graph get
#: the sampled loop's spectral radius and largest stable period in closed form.
CLOSED_FORM_MIN = 200


@dataclass(frozen=True, eq=False)
class LawOperators:
    """Precomputed graph operators and gains for (14)-(15).

    Parameters
    ----------
    graph : Graph
        The information-exchange graph.
    gains : numpy.ndarray, shape (N,)
        :math:`k_i > 0`, 1/s.
    """

    graph: Graph
    gains: np.ndarray

    @property
    def adjacency(self) -> sp.csr_array:
        """:math:`\\mathcal{A}_f`, shape (N, N)."""
        return self.graph.vehicle_adjacency

    @cached_property
    def leader(self) -> np.ndarray:
        """:math:`b_i` as floats, shape (N,)."""
        return self.graph.leader_mask.astype(float)

    @property
    def degree(self) -> np.ndarray:
        """:math:`\\deg_i` including the target edge, shape (N,)."""
        return self.graph.in_degree

    @cached_property
    def vehicle_degree(self) -> np.ndarray:
        """In-degree among vehicles only, shape (N,)."""
        return self.graph.in_degree - self.leader

    @cached_property
    def lu(self) -> spla.SuperLU:
        """Sparse LU factors of the grounded Laplacian M, computed once."""
        import scipy.sparse.linalg as spla

        return spla.splu(sp.csc_matrix(self.graph.grounded_laplacian))


def apply_vehicles(matrix: sp.sparray, x: np.ndarray) -> np.ndarray:
    """Apply an (N, N) operator along the vehicle axis of ``x`` of shape (T, N, C)."""
    t, n, c = x.shape
    y = matrix @ x.transpose(1, 0, 2).reshape(n, t * c)
    return np.asarray(y).reshape(n, t, c).transpose(1, 0, 2)


def enclosing_rhs(
    ops: LawOperators,
    rhat: np.ndarray,
    r_vobj: np.ndarray,
    v_vobj: np.ndarray,
    r_dot: np.ndarray | None,
) -> np.ndarray:
    """The right-hand side ``q`` of :math:`MU = q` (docs/paper-notes.md, "The laws
    (14)-(15) and the algebraic loop").

    Parameters
    ----------
    ops : LawOperators
    rhat : numpy.ndarray, shape (T, N, 2)
        :math:`\\hat r_i = r_{vv,i} - R_i`, m.
    r_vobj, v_vobj : numpy.ndarray, shape (T, N, 2) or (T, 1, 2)
        Each leader's estimate of the virtual target (12) and its velocity;
        followers' rows are multiplied by :math:`b_i = 0` and must be finite.
    r_dot : numpy.ndarray, shape (T, N, 2), or None
        :math:`\\dot R_i` (``None`` for fixed positions).

    Returns
    -------
    numpy.ndarray, shape (T, N, 2)
    """
    k = ops.gains[:, None]
    b = ops.leader[:, None]
    neigh = apply_vehicles(ops.adjacency, rhat)
    q = b * (v_vobj - k * (rhat - r_vobj)) - k * (ops.vehicle_degree[:, None] * rhat - neigh)
    if r_dot is not None:
        q = q + ops.degree[:, None] * r_dot - apply_vehicles(ops.adjacency, r_dot)
    return q


def exact_input(ops: LawOperators, q: np.ndarray) -> np.ndarray:
    """Solve the algebraic loop :math:`M U = q` exactly, shape (T, N, 2)."""
    t, n, c = q.shape
    rhs = np.ascontiguousarray(q.transpose(1, 0, 2).reshape(n, t * c))
    sol = ops.lu.solve(rhs)
    return sol.reshape(n, t, c).transpose(1, 0, 2)


def sampled_input(ops: LawOperators, q: np.ndarray, u_prev: np.ndarray) -> np.ndarray:
    """One tick of the digital controller, :math:`u^k = D^{-1}[q^k + \\mathcal{A}_f u^{k-1}]`."""
    return (q + apply_vehicles(ops.adjacency, u_prev)) / ops.degree[:, None]


def vehicle_sampled_input(
    gain: float,
    leader: float,
    rhat: np.ndarray,
    r_vobj: np.ndarray,
    v_vobj: np.ndarray,
    rhat_nbrs: np.ndarray,
    u_prev_nbrs: np.ndarray,
    r_dot: np.ndarray | None = None,
    r_dot_nbrs: np.ndarray | None = None,
) -> np.ndarray:
    r"""Vehicle i's row of the sampled law, :math:`u_i^k = (q_i^k + \sum_j a_{ij}u_j^{k-1})/\deg_i`.

    The row of (17) that vehicle i evaluates from its own data and its
    in-neighbours' messages only (the decentralized runtime), with
    :math:`\deg_i = b_i + d_i` and :math:`d_i` the number of in-neighbours given:

    .. math:: q_i = b_i[\dot r_{vobj} - k_i(\hat r_i - r_{vobj})]
              - k_i\Big(d_i \hat r_i - \sum_j \hat r_j\Big)
              + \deg_i \dot R_i - \sum_j \dot R_j.

    Stacking it over all vehicles gives :func:`sampled_input` of
    :func:`enclosing_rhs` (tested to round-off). A vehicle left with no
    in-neighbour and no target edge (:math:`\deg_i = 0`) gets ``u = 0``.

    Parameters
    ----------
    gain : float
        :math:`k_i`, 1/s.
    leader : float
        :math:`b_i`, 0 or 1.
    rhat : numpy.ndarray, shape (2,)
        :math:`\hat r_i = r_{vv,i} - R_i`, m.
    r_vobj, v_vobj : numpy.ndarray, shape (2,)
        The vehicle's estimate of the virtual target (12) and its velocity
        (ignored, but must be finite, when ``leader == 0``), m and m/s.
    rhat_nbrs : numpy.ndarray, shape (d, 2)
        :math:`\hat r_j` of the in-neighbours used, m.
    u_prev_nbrs : numpy.ndarray, shape (d, 2)
        Their inputs of the previous tick, :math:`u_j^{k-1}`, m/s.
    r_dot, r_dot_nbrs : numpy.ndarray, shapes (2,) and (d, 2), optional
        :math:`\dot R_i` and :math:`\dot R_j` (``None``: fixed positions).

    Returns
    -------
    numpy.ndarray, shape (2,), m/s.
    """
    d = rhat_nbrs.shape[0]
    deg = leader + d
    if deg == 0:
        return np.zeros(2)
    q = leader * (v_vobj - gain * (rhat - r_vobj)) - gain * (d * rhat - rhat_nbrs.sum(axis=0))
    if r_dot is not None:
        nbr_dot = r_dot_nbrs.sum(axis=0) if r_dot_nbrs is not None else 0.0
        q = q + deg * r_dot - nbr_dot
    return np.asarray((q + u_prev_nbrs.sum(axis=0)) / deg)


def tick_map(graph: Graph, gains: np.ndarray, period: float) -> np.ndarray:
    """The (2N, 2N) tick-to-tick error map of the sampled loop, per coordinate.

    Dense; see the module docstring. Used by :func:`sampled_spectral_radius`.
    """
    n = graph.n
    dinv = 1.0 / graph.in_degree
    m = graph.grounded_laplacian.toarray()
    a = graph.vehicle_adjacency.toarray()
    kdm = (np.asarray(gains) * dinv)[:, None] * m
    da = dinv[:, None] * a
    eye = np.eye(n)
    return np.block([[eye - period * kdm, period * da], [-kdm, da]])


def _sparse_tick_map(graph: Graph, gains: np.ndarray, period: float) -> sp.csr_array:
    dinv = sp.diags_array(1.0 / graph.in_degree)
    kdm = sp.diags_array(np.asarray(gains)) @ dinv @ graph.grounded_laplacian
    da = dinv @ graph.vehicle_adjacency
    eye = sp.eye_array(graph.n)
    return sp.csr_array(sp.block_array([[eye - period * kdm, period * da], [-kdm, da]]))


def tick_extremes(graph: Graph) -> tuple[float, float]:
    """Smallest and largest eigenvalue of :math:`P = D^{-1} M` for an undirected vehicle graph.

    From the symmetric :math:`D^{-1/2} M D^{-1/2}` (same eigenvalues):
    dense up to :data:`DENSE_LIMIT` vehicles, else shift-invert Lanczos
    about 0 and about 2 (the eigenvalues lie strictly between; on a large
    ring they crowd near both ends, where plain Lanczos converges slowly).
    """
    import scipy.sparse.linalg as spla

    half = sp.diags_array(1.0 / np.sqrt(graph.in_degree))
    sym = sp.csc_array(half @ graph.grounded_laplacian @ half)
    if graph.n <= DENSE_LIMIT:
        vals = np.linalg.eigvalsh(sym.toarray())
        return float(vals[0]), float(vals[-1])
    top = spla.eigsh(sym, k=1, sigma=2.0, which="LM", return_eigenvectors=False, tol=1e-12)
    low = spla.eigsh(sym, k=1, sigma=0.0, which="LM", return_eigenvectors=False, tol=1e-12)
    return float(low[0]), float(top[0])


def _closed_form(graph: Graph, gains: np.ndarray) -> bool:
    # Equal gains and a symmetric vehicle adjacency: see the module docstring.
    if graph.n < CLOSED_FORM_MIN or np.ptp(gains) != 0.0:
        return False
    adjacency = graph.vehicle_adjacency
    return bool((adjacency - adjacency.T).count_nonzero() == 0)


def _root_modulus(mu: float, kt: float) -> float:
    """Largest modulus of the roots of lambda^2 + (mu (1 + kt) - 2) lambda + 1 - mu."""
    return float(np.max(np.abs(np.roots([1.0, mu * (1.0 + kt) - 2.0, 1.0 - mu]))))


def sampled_spectral_radius(graph: Graph, gains: np.ndarray | float, period: float) -> float:
    """Spectral radius of the sampled loop's tick-to-tick map at ``period`` (s).

    The loop is asymptotically stable exactly when the value is below 1.
    Teams of at least :data:`CLOSED_FORM_MIN` vehicles with equal gains and
    an undirected vehicle graph use the closed form of the module docstring.
    """
    import scipy.linalg as sla
    import scipy.sparse.linalg as spla

    g = np.broadcast_to(np.asarray(gains, dtype=float), (graph.n,))
    if _closed_form(graph, g):
        low, high = tick_extremes(graph)
        kt = float(g[0]) * period
        return max(_root_modulus(low, kt), _root_modulus(high, kt))
    if graph.n <= DENSE_LIMIT:
        return float(np.max(np.abs(sla.eigvals(tick_map(graph, g, period)))))
    op = _sparse_tick_map(graph, g, period)
    vals = spla.eigs(op, k=1, which="LM", return_eigenvectors=False, maxiter=20000, tol=1e-8)
    return float(np.max(np.abs(vals)))


def max_stable_sample_period(
    graph: Graph,
    gains: np.ndarray | float,
    *,
    upper: float = 100.0,
    rtol: float = 1e-6,
) -> float | None:
    r"""Largest :math:`T_s` below which the sampled loop is stable, s.

    Scans a geometric grid from 1e-5 s to ``upper`` for the first period whose
    spectral radius reaches 1, then bisects. Returns ``None`` when every
    period up to ``upper`` is stable. Teams of at least
    :data:`CLOSED_FORM_MIN` vehicles with equal gains and an undirected
    vehicle graph get :math:`(4 - 2\mu_{max}) / (k \mu_{max})` instead.
    """
    g = np.broadcast_to(np.asarray(gains, dtype=float), (graph.n,))
    if _closed_form(graph, g):
        high = tick_extremes(graph)[1]
        best = (4.0 - 2.0 * high) / (float(g[0]) * high)
        return best if best < upper else None
    grid = np.geomspace(1e-5, upper, 240)
    prev = 0.0
    for period in grid:
        if sampled_spectral_radius(graph, gains, float(period)) >= 1.0:
            lo, hi = prev, float(period)
            while hi - lo > rtol * hi:
                mid = 0.5 * (lo + hi)
                if sampled_spectral_radius(graph, gains, mid) >= 1.0:
                    hi = mid
                else:
                    lo = mid
            return lo
        prev = float(period)
    return None
