r"""The kernels' inputs from a :class:`~encircle.plan.Plan`: constants, tables and arrays."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

import numpy as np

from .._lazy import LazyModule
from ..layout import CHANNELS, VEHICLE_VARS
from ..metrics import SETTLE_FRACTION, filter_window, final_window
from ..plan import Plan, TimeGrid
from ..targets import TargetState, virtual_target
from ._jit import jit
from .rk4 import STAGES
from .structures import (
    GRX,
    GRY,
    GTH,
    GVX,
    GVY,
    NL,
    NTGT,
    NTRUTH,
    NW,
    TCS,
    TOM,
    TOX,
    TOY,
    TRX,
    TRY,
    TSN,
    TTH,
    TVX,
    TVY,
    Csr,
    Filter,
    Formation,
    Law,
    Model,
    Outputs,
    Solver,
    Timeline,
)

if TYPE_CHECKING:
    import scipy.sparse as sp
else:
    sp = LazyModule("scipy.sparse")

__all__ = [
    "DENSE_SOLVE_LIMIT",
    "chunk_outputs",
    "model",
    "outputs",
    "target_table",
    "timeline",
    "truth_table",
    "work_arrays",
]

#: Exact mode applies a dense M^-1 up to this many vehicles, sparse LU factors beyond.
DENSE_SOLVE_LIMIT = 300


# --------------------------------------------------------------- operators
def csr(mat: Any) -> Csr:
    """A SciPy sparse matrix as a :class:`Csr` with sorted columns."""
    a = sp.csr_array(mat)
    a.sort_indices()
    return Csr(a.indptr.astype(np.int64), a.indices.astype(np.int64), a.data.astype(float))


def empty_csr() -> Csr:
    """A placeholder for factors a run does not use (one compiled type for all runs)."""
    return Csr(np.zeros(1, dtype=np.int64), np.zeros(1, dtype=np.int64), np.zeros(1))


@jit(_nrt=True)
def topological_order(n, ptr, idx):  # type: ignore[no-untyped-def]
    """Kahn's order of the vehicles (each after all its in-neighbours); shorter if cyclic.

    ``ptr`` (n + 1,), ``idx`` (nnz,): the CSR pattern of the vehicles' adjacency,
    row i listing i's in-neighbours.
    """
    indeg = np.zeros(n, dtype=np.int64)
    # Row i of the CSR lists i's in-neighbours; build the out-lists.
    outdeg = np.zeros(n + 1, dtype=np.int64)
    for i in range(n):
        indeg[i] = ptr[i + 1] - ptr[i]
        for e in range(ptr[i], ptr[i + 1]):
            outdeg[idx[e] + 1] += 1
    optr = np.cumsum(outdeg)
    fill = optr[:-1].copy()
    oidx = np.empty(idx.size, dtype=np.int64)
    for i in range(n):
        for e in range(ptr[i], ptr[i + 1]):
            j = idx[e]
            oidx[fill[j]] = i
            fill[j] += 1
    order = np.empty(n, dtype=np.int64)
    head = 0
    tail = 0
    for i in range(n):
        if indeg[i] == 0:
            order[tail] = i
            tail += 1
    while head < tail:
        j = order[head]
        head += 1
        for e in range(optr[j], optr[j + 1]):
            i = oidx[e]
            indeg[i] -= 1
            if indeg[i] == 0:
                order[tail] = i
                tail += 1
    return order[:tail]


def _topological(graph: Any) -> np.ndarray | None:
    """Vehicles in an order where each receives only from earlier ones, or None (cycles)."""
    adj = sp.csr_array(graph.vehicle_adjacency)
    order = topological_order(graph.n, adj.indptr.astype(np.int64), adj.indices.astype(np.int64))
    return order if order.size == graph.n else None


def triangular_factors(graph: Any) -> tuple[Csr, Csr, np.ndarray, np.ndarray]:
    """Factors L (unit lower), U (upper) and permutations with P_r M P_c = L U.

    When the vehicles' graph is acyclic, M is triangular in a topological
    order and the factors have no fill; otherwise SuperLU factors M once.
    """
    m = sp.csr_array(graph.grounded_laplacian)
    n = graph.n
    order = _topological(graph)
    if order is not None:
        inv = np.empty(n, dtype=np.int64)
        inv[order] = np.arange(n)
        t = sp.csr_array(m[order][:, order])
        diag = t.diagonal()
        lower = sp.csr_array(sp.tril(t, k=-1) @ sp.diags_array(1.0 / diag))
        lower = sp.csr_array(lower + sp.eye_array(n))
        upper = sp.csr_array(sp.diags_array(diag))
        perm_r = perm_c = inv
    else:
        import scipy.sparse.linalg as spla

        lu = spla.splu(sp.csc_matrix(m), permc_spec="MMD_AT_PLUS_A")
        lower = sp.csr_array(lu.L)
        upper = sp.csr_array(lu.U)
        perm_r = lu.perm_r.astype(np.int64)
        perm_c = lu.perm_c.astype(np.int64)
    return (
        csr(lower),
        csr(upper),
        np.ascontiguousarray(perm_r),
        np.ascontiguousarray(perm_c),
    )


def model(plan: Plan, exact: bool) -> Model:
    """The run's constants; exact mode gets M^-1 (dense) or its factors (large teams)."""
    sc = plan.scenario
    graph = sc.network
    n = plan.n
    law = plan.law
    fm = plan.formation
    lead = plan.leaders.astype(np.int64)
    lpos = np.full(n, -1, dtype=np.int64)
    lpos[lead] = np.arange(lead.size)
    v = plan.vehicle
    angles = np.asarray(fm.angles, dtype=float)
    no_perm = np.zeros(1, dtype=np.int64)
    solver = Solver(dense=1, minv=np.zeros((0, 0)), perm_r=no_perm, perm_c=no_perm)
    lower = upper = empty_csr()
    if exact:
        if n <= DENSE_SOLVE_LIMIT:
            minv = np.ascontiguousarray(np.linalg.inv(graph.grounded_laplacian.toarray()))
            solver = solver._replace(minv=minv)
        else:
            lower, upper, perm_r, perm_c = triangular_factors(graph)
            solver = Solver(dense=0, minv=np.zeros((0, 0)), perm_r=perm_r, perm_c=perm_c)
    return Model(
        law=Law(
            alpha=float(v.alpha),
            beta=float(v.beta),
            vmax=math.inf if v.v_max is None else float(v.v_max),
            omax=math.inf if v.omega_max is None else float(v.omega_max),
            gains=np.ascontiguousarray(law.gains, dtype=float),
            b=np.ascontiguousarray(law.leader, dtype=float),
            deg=np.ascontiguousarray(law.degree, dtype=float),
            vdeg=np.ascontiguousarray(law.vehicle_degree, dtype=float),
            lead=lead,
            lpos=lpos,
        ),
        adj=csr(law.adjacency),
        formation=Formation(
            radius=float(fm.radius),
            k_r=float(fm.k_r),
            tau=float(fm.tau),
            adaptive=int(fm.adaptive),
            heading_sum=int(fm.heading_rule == "sum"),
            heading_ref=int(fm.heading_rule == "reference"),
            speed_sum=int(fm.speed_rule == "sum"),
            speed_ref=int(fm.speed_rule == "reference"),
            rate_filtered=int(fm.rate == "filtered"),
            angles=angles,
            spacing=np.roll(angles, -1) - angles,
            rfx=np.ascontiguousarray(plan.r_fixed[:, 0]),
            rfy=np.ascontiguousarray(plan.r_fixed[:, 1]),
        ),
        filter=Filter(
            kc=float(sc.filter.gain),
            on=int(plan.filter_on),
            vel_filter=int(sc.filter.target_velocity == "filter"),
            noisy=int(plan.noisy),
        ),
        F=csr(plan.filt.F),
        G=csr(plan.filt.G),
        solver=solver,
        L=lower,
        U=upper,
    )


# ------------------------------------------------------------------ tables
def target_table(ts: TargetState, alpha: float, beta: float) -> np.ndarray:
    """The target table (n, 10) of the instants of ``ts`` (columns ``TRX`` ... ``TOY``)."""
    c, s = np.cos(ts.theta), np.sin(ts.theta)
    table = np.empty((ts.theta.size, NTGT))
    table[:, TRX] = ts.r[:, 0]
    table[:, TRY] = ts.r[:, 1]
    table[:, TVX] = ts.v[:, 0]
    table[:, TVY] = ts.v[:, 1]
    table[:, TTH] = ts.theta
    table[:, TOM] = ts.omega
    table[:, TCS] = c
    table[:, TSN] = s
    table[:, TOX] = alpha * c - beta * s
    table[:, TOY] = alpha * s + beta * c
    return table


def truth_table(steps: TargetState, alpha: float, beta: float) -> np.ndarray:
    """The truth table (n_steps + 1, 5): true target, virtual target (12), heading."""
    rv, _ = virtual_target(steps, alpha, beta)
    table = np.empty((steps.theta.size, NTRUTH))
    table[:, GRX] = steps.r[:, 0]
    table[:, GRY] = steps.r[:, 1]
    table[:, GVX] = rv[:, 0]
    table[:, GVY] = rv[:, 1]
    table[:, GTH] = steps.theta
    return table


def timeline(plan: Plan, grid: TimeGrid, exact: bool) -> tuple[Timeline, TargetState]:
    """The time-dependent inputs, and the target on the step grid (for the result)."""
    alpha, beta = plan.vehicle.alpha, plan.vehicle.beta
    dt, n_steps = grid.dt, grid.n_steps
    if exact:
        half = plan.target.evaluate(0.5 * dt * np.arange(2 * n_steps + 1))
        tgt = target_table(half, alpha, beta)
        steps = TargetState(half.r[::2], half.v[::2], half.theta[::2], half.omega[::2])
    else:
        steps = plan.target.evaluate(grid.time)
        tgt = target_table(steps, alpha, beta)
    tau = plan.formation.tau
    tick = grid.tick
    tl = Timeline(
        exact=int(exact),
        dt=float(dt),
        period=float(tick),
        sub=int(grid.sub),
        lp_gain=float(-math.expm1(-tick / tau) * tau),
        n_steps=int(n_steps),
        tgt=tgt,
        sample_r=np.ascontiguousarray(plan.target.evaluate(grid.sample_time).r),
        midx=grid.sample_index,
        truth=truth_table(steps, alpha, beta),
        tail=final_window(grid.time).astype(np.int8),
        half=filter_window(grid.time).astype(np.int8),
    )
    return tl, steps


# ------------------------------------------------------------------ arrays
def work_arrays(trials: int, n: int, m: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Zeroed ``work`` (T, NW, N), ``lwork`` (T, NL, m), ``kwork`` (T, STAGES + 1, N, NCH)."""
    return (
        np.zeros((trials, NW, n)),
        np.zeros((trials, NL, m)),
        np.zeros((trials, STAGES + 1, n, CHANNELS)),
    )


def outputs(
    plan: Plan,
    trials: int,
    n_rec: int,
    n_e: int,
    *,
    every: int,
    metrics: bool,
    ens_every: int,
) -> Outputs:
    """The outputs of a run of ``trials`` trials: records (NaN where unwritten) and sums."""
    n = plan.n
    return Outputs(
        rec=np.full((trials, len(VEHICLE_VARS), n_rec, n), np.nan),
        every=int(every),
        metrics=int(metrics),
        settle=SETTLE_FRACTION * float(plan.formation.radius),
        acc=np.zeros((trials, 3, n if metrics else 0)),
        lastbad=np.full(trials, -1, dtype=np.int64),
        fsq=np.zeros(trials),
        ens=np.zeros((trials, 3, n_e)),
        ens_every=int(ens_every),
        fail=np.full((trials, 2), -1, dtype=np.int64),
    )


def chunk_outputs(out: Outputs, c0: int, c1: int) -> Outputs:
    """The outputs of trials c0 <= t < c1 (views: the kernels write into ``out``)."""
    return out._replace(
        rec=out.rec[c0:c1],
        acc=out.acc[c0:c1],
        lastbad=out.lastbad[c0:c1],
        fsq=out.fsq[c0:c1],
        ens=out.ens[c0:c1],
        fail=out.fail[c0:c1],
    )
