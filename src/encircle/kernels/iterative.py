r"""The iterative solve of :math:`MU = q` (exact mode, large teams whose graph has cycles).

:math:`M = L_f + \operatorname{diag}(b)` (the grounded Laplacian of (14)-(15)) is a
nonsingular M-matrix on every graph rooted at the target (Assumption 2), but on a
graph with cycles its sparse LU factors fill in (a random digraph has no small
separators). Beyond :data:`~.build.SPARSE_LU_LIMIT` vehicles exact mode therefore
solves, at every RK4 stage, the planar system

.. math:: M (U_x + i U_y) = q_x + i q_y

(one real matrix, one complex right-hand side: the x and y columns share one
Krylov space and one pass over M) by restarted GMRES(m) with the ILU(0)
preconditioner :math:`P = \tilde L \tilde U` on the right, warm-started from the
trial's previous solves (the previous RK4 stages, a few milliseconds earlier).

Why this converges on every rooted graph
    ILU(0) of an M-matrix exists with positive pivots and is a regular splitting
    :math:`M = P - R`, :math:`P^{-1} \ge 0`, :math:`R \ge 0` (Meijerink and van der
    Vorst, 1977), so the stationary iteration :math:`x \leftarrow x + P^{-1}(q - Mx)`
    converges, :math:`\rho(P^{-1} R) < 1` (Varga's theorem on regular splittings). Its
    residuals are :math:`(R P^{-1})^k r_0`, a polynomial of degree k in
    :math:`M P^{-1}` with value 1 at 0; GMRES minimises the residual over all such
    polynomials, so within a cycle it is never worse than the stationary iteration,
    and it also removes the few isolated eigenvalues near 0 that a poorly grounded
    graph gives :math:`M P^{-1}` in a few iterations. What makes it slow is what makes
    M nearly singular: a strongly connected component C of the vehicles' graph that
    receives few links from outside itself. M is block triangular in the order of the
    components, and the smallest eigenvalue of the block of C is
    :math:`\sum_i \pi_i g_i / \sum_i \pi_i` (:math:`\pi` its left Perron vector,
    :math:`g_i` the links vehicle i of C receives from the target or other components),
    a weighted mean of those links per vehicle.

Tolerance
    Stop when the true residual (recomputed, not GMRES's estimate) satisfies
    :math:`\|q - MU\|_2 \le \varepsilon \|q\|_2`, with the planar norm
    :math:`\|v\|_2^2 = \sum_i |v_i|^2` (invariant under a rotation of the plane, as the
    law is), :math:`\varepsilon` = :data:`SOLVE_TOLERANCE`. Then each vehicle's input is
    within :math:`\|M^{-1}\|_\infty \varepsilon \|q\|_2` of the exact solve, where
    :math:`\|M^{-1}\|_\infty = \max_i (M^{-1} \mathbf 1)_i` (M^-1 >= 0); with the virtual
    points driven by :math:`\dot r_{vv} = u`, trajectories part by at most the time
    integral of that. :data:`SOLVE_MAX_ITERATIONS` iterations without reaching it stop
    the run (:func:`failure_message` names the component).

Ordering
    The vehicles are renumbered (for the solve only) in a topological order of the
    strongly connected components, and within a component by hop distance from the
    target: every link between components then lies in :math:`\tilde L`, so ILU(0) is
    exact across components and drops fill only inside cycles (on an acyclic graph it
    would be the exact triangular factorisation the direct path uses).

Warm start
    Each solve starts from the trial's earlier solutions (:func:`_predict`): a stage at
    the time of the last solve from that solution, a stage half a step later from the
    linear extrapolation in time of two earlier stages, so that the starting residual is
    :math:`O(dt^2)` rather than :math:`O(dt)`. The solve counts its calls to know the
    stage (every exact step solves at its four stages, in order); the start changes only
    the iterations, never what the tolerance guarantees.

Workspace (per trial, :class:`~.structures.Scratch`): ``kv`` (m + 6, N) complex: the
Arnoldi basis v_0 ... v_m, then the preconditioned vector, the right-hand side, the
solution (kept between solves), and the solutions of this step's first stage and of
the last step's third stage, all in the solve's numbering; ``kh``
(m + 1, m + 3) complex: the Hessenberg matrix, the least-squares right-hand side and
the Givens rotations; ``kst`` (:data:`NKST`,) float: the solve's status (rows ``KST_*``).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from ._jit import jit
from .structures import QX, QY, UX, UY

__all__ = [
    "KST_FAILED",
    "KST_ITERATIONS",
    "KST_RESIDUAL",
    "KST_SOLVES",
    "KST_TOTAL",
    "KST_VEHICLE",
    "NKST",
    "SOLVE_MAX_ITERATIONS",
    "SOLVE_RESTART",
    "SOLVE_TOLERANCE",
    "failure_message",
    "ilu0",
    "iterative_solve",
    "solve_order",
]

#: Relative planar residual ||q - M U||_2 / ||q||_2 at which the iterative solve stops.
SOLVE_TOLERANCE = 1e-10
#: GMRES restart length m (Krylov vectors kept per trial).
SOLVE_RESTART = 20
#: Iterations of one solve (over all its restarts) after which the run stops.
SOLVE_MAX_ITERATIONS = 400
#: Start each RK4 stage from a linear extrapolation of the earlier stages' solutions.
SOLVE_PREDICT = 1

#: Rows of the solve status ``kst``: relative residual and iterations of the last solve;
#: 1.0 once a solve failed to converge; the vehicle (0-based) with the largest residual
#: of the failed solve; iterations and solves since the trial's first.
KST_RESIDUAL, KST_ITERATIONS, KST_FAILED, KST_VEHICLE, KST_TOTAL, KST_SOLVES = range(6)
NKST = 6


# ------------------------------------------------------------------ the inputs
def solve_order(graph: Any) -> np.ndarray:
    """The solve's numbering: ``order[p]`` is the vehicle at position p.

    Strongly connected components in a topological order of the condensation, and
    within one by hop distance from the target (then by vehicle), so that every link
    between components goes from an earlier position to a later one.
    """
    import scipy.sparse as sp
    from scipy.sparse.csgraph import breadth_first_order, connected_components

    from .build import topological_order  # build imports this module

    n = graph.n
    adj = sp.csr_array(graph.vehicle_adjacency)  # row i: i's in-neighbours
    ncomp, label = connected_components(adj, directed=True, connection="strong")
    rows = np.repeat(np.arange(n), np.diff(adj.indptr))
    cols = adj.indices
    cross = label[rows] != label[cols]
    # The condensation, row c listing the components that send to c.
    cond = sp.csr_array(
        (np.ones(int(cross.sum())), (label[rows[cross]], label[cols[cross]])),
        shape=(ncomp, ncomp),
    )
    cond.sum_duplicates()
    corder = topological_order(ncomp, cond.indptr.astype(np.int64), cond.indices.astype(np.int64))
    rank = np.empty(ncomp, dtype=np.int64)
    rank[corder] = np.arange(ncomp)
    forward = sp.csr_array(graph.adjacency.T)  # row j: the nodes j sends to
    bfs, pred = breadth_first_order(forward, n, directed=True, return_predecessors=True)
    depth = np.zeros(n + 1, dtype=np.int64)
    for v in bfs[1:]:
        depth[v] = depth[pred[v]] + 1
    return np.lexsort((np.arange(n), depth[:n], rank[label])).astype(np.int64)


@jit(_nrt=True)
def ilu0(n, ptr, idx, dat):  # type: ignore[no-untyped-def]
    """ILU(0) of a CSR matrix with sorted columns and every diagonal entry stored.

    Returns the factors on the matrix's own pattern, ``lu`` (nnz,) (strictly lower
    entries: the unit lower factor; the others: the upper factor) and ``diag`` (n,),
    the position of each row's diagonal entry. IKJ order: row i's entries a_ik, k < i,
    are divided by the pivot u_kk in increasing k, each then updating the entries
    a_ij, j > k, of row i's pattern by -l_ik u_kj.
    """
    lu = dat.copy()
    diag = np.full(n, -1, dtype=np.int64)
    pos = np.full(n, -1, dtype=np.int64)
    for i in range(n):
        for e in range(ptr[i], ptr[i + 1]):
            if idx[e] == i:
                diag[i] = e
    for i in range(n):
        for e in range(ptr[i], ptr[i + 1]):
            pos[idx[e]] = e
        for e in range(ptr[i], diag[i]):
            k = idx[e]
            lik = lu[e] / lu[diag[k]]
            lu[e] = lik
            for f in range(diag[k] + 1, ptr[k + 1]):
                p = pos[idx[f]]
                if p >= 0:
                    lu[p] -= lik * lu[f]
        for e in range(ptr[i], ptr[i + 1]):
            pos[idx[e]] = -1
    return lu, diag


# ------------------------------------------------------------------ the kernel
@jit(forceinline=True)
def _matvec(solver, x, y):  # type: ignore[no-untyped-def]
    """y = M x in the solve's numbering (M: ``solver.mptr``, ``midx``, ``mdat``)."""
    for i in range(x.size):
        acc = 0j
        for e in range(solver.mptr[i], solver.mptr[i + 1]):
            acc += solver.mdat[e] * x[solver.midx[e]]
        y[i] = acc


@jit(forceinline=True)
def _precondition(solver, L, U, v):  # type: ignore[no-untyped-def]
    """v <- (L~ U~)^-1 v in place: forward substitution by the unit lower factor, then
    backward by the upper one (strict parts in ``L``, ``U``; ``solver.dinv`` = 1/u_ii)."""
    n = v.size
    for i in range(n):
        acc = v[i]
        for e in range(L.ptr[i], L.ptr[i + 1]):
            acc -= L.dat[e] * v[L.idx[e]]
        v[i] = acc
    for i in range(n - 1, -1, -1):
        acc = v[i]
        for e in range(U.ptr[i], U.ptr[i + 1]):
            acc -= U.dat[e] * v[U.idx[e]]
        v[i] = acc * solver.dinv[i]


@jit(forceinline=True)
def _norm(v):  # type: ignore[no-untyped-def]
    """The planar norm (sum_i |v_i|^2)^(1/2), summed in vehicle order."""
    acc = 0.0
    for i in range(v.size):
        acc += v[i].real * v[i].real + v[i].imag * v[i].imag
    return math.sqrt(acc)


@jit()
def iterative_solve(w, solver, L, U, kv, kh, kst):  # type: ignore[no-untyped-def]
    """U = M^-1 q into ``w[UX], w[UY]`` by right-preconditioned GMRES(m) (every vehicle).

    Sequential, and its sums in a fixed order, so that both schedules and any thread
    count compute the same numbers. Starts from the trial's previous solutions
    (:func:`_predict`, with ``solver.predict``); stops at the true relative residual
    ``solver.tol`` or after
    ``solver.maxit`` iterations, writing the status into ``kst`` (``KST_*``: on
    failure the vehicle with the largest residual, and the inputs of the last iterate).
    """
    n = solver.perm_r.size
    m = solver.restart
    zr = m + 1  # the preconditioned vector z = P^-1 v_j
    br = m + 2  # the right-hand side q
    xr = m + 3  # the solution
    perm = solver.perm_r
    x = kv[xr]
    b = kv[br]
    z = kv[zr]
    for i in range(n):
        b[perm[i]] = complex(w[QX, i], w[QY, i])
    stage = np.int64(kst[KST_SOLVES]) % 4
    if solver.predict:
        _predict(kv, m, stage, kst[KST_SOLVES] >= 4)
    bnorm = _norm(b)
    if bnorm == 0.0:
        # q = 0: U = 0 exactly (a relative residual cannot be reached from a warm start).
        for i in range(n):
            x[i] = 0j
    target = solver.tol * bnorm
    it = 0
    beta = 0.0
    while True:
        r = kv[0]
        _matvec(solver, x, r)
        for i in range(n):
            r[i] = b[i] - r[i]
        beta = _norm(r)
        if beta <= target or it >= solver.maxit:
            break
        inv = 1.0 / beta
        for i in range(n):
            r[i] = r[i] * inv
        for i in range(m + 1):
            kh[i, m] = 0j
        kh[0, m] = beta
        j = 0
        while j < m and it < solver.maxit:
            vj = kv[j]
            for i in range(n):
                z[i] = vj[i]
            _precondition(solver, L, U, z)
            v = kv[j + 1]
            _matvec(solver, z, v)
            for p in range(j + 1):  # modified Gram-Schmidt against v_0 ... v_j
                vp = kv[p]
                h = 0j
                for i in range(n):
                    h += vp[i].conjugate() * v[i]
                kh[p, j] = h
                for i in range(n):
                    v[i] = v[i] - h * vp[i]
            hn = _norm(v)
            kh[j + 1, j] = hn
            if hn > 0.0:
                inv = 1.0 / hn
                for i in range(n):
                    v[i] = v[i] * inv
            for p in range(j):  # the earlier rotations on column j
                c = kh[p, m + 1].real
                s = kh[p, m + 2]
                a0 = kh[p, j]
                a1 = kh[p + 1, j]
                kh[p, j] = c * a0 + s * a1
                kh[p + 1, j] = -s.conjugate() * a0 + c * a1
            a0 = kh[j, j]
            t = math.hypot(abs(a0), hn)
            if abs(a0) == 0.0:
                c = 0.0
                s = 1.0 + 0j
                kh[j, j] = hn
            else:
                ph = a0 / abs(a0)
                c = abs(a0) / t
                s = ph * hn / t
                kh[j, j] = ph * t
            kh[j + 1, j] = 0j
            kh[j, m + 1] = c
            kh[j, m + 2] = s
            g = kh[j, m]
            kh[j, m] = c * g
            kh[j + 1, m] = -s.conjugate() * g
            it += 1
            j += 1
            if abs(kh[j, m]) <= target:
                break
        for p in range(j - 1, -1, -1):  # y = H^-1 g (upper triangular), into column m
            acc = kh[p, m]
            for q in range(p + 1, j):
                acc -= kh[p, q] * kh[q, m]
            kh[p, m] = acc / kh[p, p]
        for i in range(n):
            acc = 0j
            for p in range(j):
                acc += kh[p, m] * kv[p, i]
            z[i] = acc
        _precondition(solver, L, U, z)
        for i in range(n):
            x[i] = x[i] + z[i]
    kst[KST_RESIDUAL] = beta / bnorm if bnorm > 0.0 else 0.0
    kst[KST_ITERATIONS] = it
    kst[KST_TOTAL] += it
    kst[KST_SOLVES] += 1
    if beta > target:
        kst[KST_FAILED] = 1.0
        worst = 0
        big = -1.0
        r = kv[0]
        for i in range(n):
            a = abs(r[perm[i]])
            if a > big:
                big = a
                worst = i
        kst[KST_VEHICLE] = worst
    if stage == 0 or stage == 2:  # keep U_1 of this step, U_3 for the next step's U_2
        h = kv[m + 4 + stage // 2]
        for i in range(n):
            h[i] = x[i]
    for i in range(n):
        w[UX, i] = x[perm[i]].real
        w[UY, i] = x[perm[i]].imag


@jit(forceinline=True)
def _predict(kv, m, stage, later):  # type: ignore[no-untyped-def]
    """The start of RK4 stage ``stage`` (0 ... 3) from the earlier stages' solutions.

    Stages 1 and 4 of a step are at t, stages 2 and 3 at t + dt/2, stage 4 at t + dt:
    U_2 = 2 U_1 - U_3(previous step) and U_4 = 2 U_3 - U_1 extrapolate linearly in time
    (an error O(dt^2) where the last solution's is O(dt)); U_1 and U_3 start from the
    last solution, a stage at the same time (``later``: a previous step exists).
    """
    x = kv[m + 3]
    h1 = kv[m + 4]
    h3 = kv[m + 5]
    if stage == 1 and later:
        for i in range(x.size):
            x[i] = 2.0 * h1[i] - h3[i]
    elif stage == 3:
        for i in range(x.size):
            x[i] = 2.0 * x[i] - h1[i]


# ------------------------------------------------------------------ the failure
def failure_message(
    graph: Any, vehicle: int, residual: float, iterations: int, tolerance: float
) -> str:
    """Why a solve did not converge: the component of the vehicles' graph least grounded.

    For each strongly connected component C, the links its vehicles receive from
    outside C (the target's and other components' vehicles'), per vehicle; the smallest
    eigenvalue of M's block of C is a weighted mean of those (module docstring).
    """
    import scipy.sparse as sp
    from scipy.sparse.csgraph import connected_components

    n = graph.n
    adj = sp.csr_array(graph.vehicle_adjacency)
    ncomp, label = connected_components(adj, directed=True, connection="strong")
    rows = np.repeat(np.arange(n), np.diff(adj.indptr))
    outside = (label[rows] != label[adj.indices]).astype(float)
    links = np.bincount(rows, weights=outside, minlength=n) + graph.leader_mask
    size = np.bincount(label, minlength=ncomp)
    per = np.bincount(label, weights=links, minlength=ncomp) / size
    weak = int(np.argmin(per))
    members = np.flatnonzero(label == weak)
    first = ", ".join(str(int(v) + 1) for v in members[:3]) + (", ..." if size[weak] > 3 else "")
    count = round(float(per[weak] * size[weak]))
    return (
        f"the iterative solve of M U = q stopped after {iterations} iterations at relative "
        f"residual {residual:.2g} (tolerance {tolerance:g}; largest at vehicle "
        f"{vehicle + 1}): the vehicles' graph is nearly ungrounded, its strongly connected "
        f"component of {size[weak]:,} vehicles ({first}) receives {count:,} "
        f"link{'' if count == 1 else 's'} from the target and other vehicles, "
        f"{per[weak]:.3g} per vehicle, and M's smallest eigenvalue is a weighted mean of "
        "those (add links from the target or into that component)"
    )
