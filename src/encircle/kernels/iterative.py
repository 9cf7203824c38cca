r"""The iterative solve of :math:`MU = q` (exact mode, large teams whose graph has cycles).

:math:`M = L_f + \operatorname{diag}(b)` (the grounded Laplacian of (14)-(15)) is a
nonsingular M-matrix on every graph rooted at the target (Assumption 2), but on a
graph with cycles its sparse LU factors fill in (a random digraph has no small
separators). Beyond :data:`~.build.SPARSE_LU_LIMIT` vehicles, on a graph whose
factors would fill in (:data:`~.build.ENVELOPE_LIMIT`), exact mode therefore solves,
at every RK4 stage, the planar system

.. math:: M (U_x + i U_y) = q_x + i q_y

(one real matrix, one complex right-hand side: the x and y columns share one
Krylov space and one pass over M) by restarted GMRES(m), preconditioned by symmetric
Gauss-Seidel, :math:`P = (D + E) D^{-1} (D + F)` with :math:`M = D + E + F` (diagonal,
strict lower and strict upper parts), and warm-started from the trial's previous
solves (the previous RK4 stages, a few milliseconds earlier). GMRES runs on the split
system :math:`\hat A \hat y = (D + E)^{-1} q`, :math:`\hat A = (D + E)^{-1} M (D + F)^{-1}
D` (similar to :math:`M P^{-1}`), whose product costs one pass over M's entries by
Eisenstat's trick (:func:`_operator`): half of what a matrix product and a separate
preconditioner solve would cost.

Why this converges on every rooted graph
    :math:`M = P - R` with :math:`R = E D^{-1} F \ge 0` (E, F <= 0) and
    :math:`P^{-1} = (D + F)^{-1} D (D + E)^{-1} \ge 0` (triangular M-matrices have
    nonnegative inverses) is a regular splitting of the nonsingular M-matrix M, so the
    stationary iteration :math:`x \leftarrow x + P^{-1}(q - Mx)` converges,
    :math:`\rho(P^{-1} R) < 1` (Varga's theorem on regular splittings). Its residuals
    are a polynomial of degree k in the preconditioned matrix with value 1 at 0; GMRES
    minimises the residual over all such polynomials, so within a cycle it is never
    worse than the stationary iteration (in the norm it minimises), and it removes in a
    few iterations the isolated eigenvalues near 0 that a poorly grounded graph gives.
    What makes it slow is what makes M nearly singular: a strongly connected component
    C of the vehicles' graph that receives few links from outside itself. M is block
    triangular in the order of the components, and the smallest eigenvalue of the
    block of C is :math:`\sum_i \pi_i g_i / \sum_i \pi_i` (:math:`\pi` its left Perron
    vector, :math:`g_i` the links vehicle i of C receives from the target or other
    components), a weighted mean of those links per vehicle. On a random digraph
    (few reciprocal links) this preconditioner measured the same iterations as ILU(0).

Tolerance
    Stop when the true residual (recomputed, not GMRES's estimate) satisfies
    :math:`\|q - MU\|_2 \le \varepsilon \|q\|_2`, with the planar norm
    :math:`\|v\|_2^2 = \sum_i |v_i|^2` (invariant under a rotation of the plane, as the
    law is), :math:`\varepsilon` = :data:`SOLVE_TOLERANCE`. Then each vehicle's input is
    within :math:`\|M^{-1}\|_\infty \varepsilon \|q\|_2` of the exact solve, where
    :math:`\|M^{-1}\|_\infty = \max_i (M^{-1} \mathbf 1)_i` (M^-1 >= 0); with the virtual
    points driven by :math:`\dot r_{vv} = u`, trajectories part by at most the time
    integral of that. Why 1e-8: the solve should not limit the accuracy of the
    integration, and measured on the benchmark's random digraph with cycles
    (N = 2,000, 2 s, dt = 0.01 s) the positions part from the direct solve's by
    9e-5 m, a thousandth of RK4's own error there (0.12 m between dt and dt / 2); at
    N = 10,000 it takes 4 iterations a solve, and 1e-10 (1e-8 m apart) takes 8.
    :data:`SOLVE_MAX_ITERATIONS` iterations without reaching it stop the run
    (:func:`failure_message` names the component).

Ordering
    The vehicles are renumbered (for the solve only, :func:`.build.solve_order`) in a
    topological order of the strongly connected components, and within a component by
    hop distance from the target: every link between components then lies in E, so P
    is exact across components and only the links that close cycles are left to the
    iteration (on an acyclic graph :math:`\hat A = I`).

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
    "iterative_solve",
]

#: Relative planar residual ||q - M U||_2 / ||q||_2 at which the iterative solve stops.
SOLVE_TOLERANCE = 1e-8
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


# ------------------------------------------------------------------ the kernel
@jit(forceinline=True)
def _matvec(solver, x, y):
    """y = M x in the solve's numbering (M: ``solver.mptr``, ``midx``, ``mdat``)."""
    for i in range(x.size):
        acc = 0j
        for e in range(solver.mptr[i], solver.mptr[i + 1]):
            acc += solver.mdat[e] * x[solver.midx[e]]
        y[i] = acc


@jit(forceinline=True)
def _lower(solver, v):
    """v <- (D + E)^-1 v in place (forward substitution; E the strict lower part of M)."""
    for i in range(v.size):
        acc = v[i]
        for e in range(solver.mptr[i], solver.mdiag[i]):
            acc -= solver.mdat[e] * v[solver.midx[e]]
        v[i] = acc * solver.dinv[i]


@jit(forceinline=True)
def _upper(solver, v):
    """v <- (D + F)^-1 v in place (backward substitution; F the strict upper part of M)."""
    for i in range(v.size - 1, -1, -1):
        acc = v[i]
        for e in range(solver.mdiag[i] + 1, solver.mptr[i + 1]):
            acc -= solver.mdat[e] * v[solver.midx[e]]
        v[i] = acc * solver.dinv[i]


@jit(forceinline=True)
def _operator(solver, v, out, tmp):
    """out = (D + E)^-1 M (D + F)^-1 D v by Eisenstat's trick, one pass over M's entries.

    With M = (D + E) + (D + F) - D: t = (D + F)^-1 D v, out = t + (D + E)^-1 D (v - t);
    the two substitutions carry the diagonal scalings, so ``tmp`` holds D (v - t).
    """
    n = v.size
    for i in range(n - 1, -1, -1):
        d = solver.mdat[solver.mdiag[i]]
        acc = d * v[i]
        for e in range(solver.mdiag[i] + 1, solver.mptr[i + 1]):
            acc -= solver.mdat[e] * out[solver.midx[e]]
        t = acc * solver.dinv[i]
        out[i] = t
        tmp[i] = d * (v[i] - t)
    for i in range(n):
        acc = tmp[i]
        for e in range(solver.mptr[i], solver.mdiag[i]):
            acc -= solver.mdat[e] * tmp[solver.midx[e]]
        tmp[i] = acc * solver.dinv[i]
        out[i] = out[i] + tmp[i]


@jit(forceinline=True)
def _norm(v):
    """The planar norm (sum_i |v_i|^2)^(1/2), summed in vehicle order."""
    acc = 0.0
    for i in range(v.size):
        acc += v[i].real * v[i].real + v[i].imag * v[i].imag
    return math.sqrt(acc)


@jit()
def iterative_solve(w, solver, kv, kh, kst):
    """U = M^-1 q into ``w[UX], w[UY]`` by GMRES(m) on :func:`_operator` (every vehicle).

    Sequential, and its sums in a fixed order, so that both schedules and any thread
    count compute the same numbers. Starts from the trial's previous solutions
    (:func:`_predict`, with ``solver.predict``); stops at the true relative residual
    ``solver.tol`` or after
    ``solver.maxit`` iterations, writing the status into ``kst`` (``KST_*``: on
    failure the vehicle with the largest residual, and the inputs of the last iterate).

    Groups: reads law; writes law.
    """
    n = solver.perm_r.size
    m = solver.restart
    zr = m + 1  # a work vector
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
        # GMRES minimises the preconditioned residual (D + E)^-1 r; the cycle aims at
        # the target scaled by its ratio to the true residual at the cycle's start, and
        # the true residual above decides.
        _lower(solver, r)
        bhat = _norm(r)
        aim = target * bhat / beta
        inv = 1.0 / bhat
        for i in range(n):
            r[i] = r[i] * inv
        for i in range(m + 1):
            kh[i, m] = 0j
        kh[0, m] = bhat
        j = 0
        while j < m and it < solver.maxit:
            v = kv[j + 1]
            _operator(solver, kv[j], v, z)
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
            if abs(kh[j, m]) <= aim:
                break
        for p in range(j - 1, -1, -1):  # y = H^-1 g (upper triangular), into column m
            acc = kh[p, m]
            for q in range(p + 1, j):
                acc -= kh[p, q] * kh[q, m]
            kh[p, m] = acc / kh[p, p]
        for i in range(n):  # x += (D + F)^-1 D V y
            acc = 0j
            for p in range(j):
                acc += kh[p, m] * kv[p, i]
            z[i] = acc * solver.mdat[solver.mdiag[i]]
        _upper(solver, z)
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
def _predict(kv, m, stage, later):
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
