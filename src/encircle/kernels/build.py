r"""The kernels' inputs from a :class:`~encircle.plan.Plan`: constants, tables and arrays."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

import numpy as np

from .._lazy import LazyModule
from ..graph import Csr, csr
from ..layout import CHANNELS, ESTIMATE_VARS, VEHICLE_VARS
from ..metrics import SETTLE_FRACTION, filter_window, final_window
from ..plan import (
    Plan,
    TimeGrid,
    epoch_index,
    link_count,
    respace_columns,
    safety_constants,
    time_grid,
)
from ..targets import TargetState, virtual_target
from ..tracking import STATE, tracking_gains
from . import iterative as itr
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
    PACK,
    RESPACE,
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
    Features,
    Filter,
    Formation,
    Law,
    Model,
    Outputs,
    Scratch,
    Solver,
    Teams,
    Timeline,
)

if TYPE_CHECKING:
    import scipy.sparse as sp
else:
    sp = LazyModule("scipy.sparse")

__all__ = [
    "DENSE_SOLVE_LIMIT",
    "ENVELOPE_LIMIT",
    "RENUMBER_MIN",
    "SPARSE_LU_LIMIT",
    "chunk_outputs",
    "features",
    "model",
    "outputs",
    "renumbered",
    "renumbering",
    "scratch",
    "target_table",
    "teams",
    "timeline",
    "truth_table",
    "work_arrays",
]

#: Exact mode applies a dense M^-1 up to this many vehicles, sparse LU factors beyond.
DENSE_SOLVE_LIMIT = 300
#: Beyond this many vehicles exact mode on a graph with cycles solves M U = q
#: iteratively (.iterative) instead of by SuperLU's factors, which fill in ...
SPARSE_LU_LIMIT = 2000
#: ... unless M's envelope in reverse Cuthill-McKee order (which holds the factors of
#: that order, fill included) has at most this many entries per entry of M: a ring or
#: a chain of clusters keeps its small factors.
ENVELOPE_LIMIT = 20


# --------------------------------------------------------------- operators
def empty_csr() -> Csr:
    """A placeholder for factors a run does not use (one compiled type for all runs)."""
    return Csr(np.zeros(1, dtype=np.int64), np.zeros(1, dtype=np.int64), np.zeros(1))


@jit(_nrt=True)
def topological_order(n, ptr, idx):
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


def _inverse(order: np.ndarray) -> np.ndarray:
    """The inverse permutation (N,) int64: ``_inverse(order)[order[p]] == p``."""
    inv = np.empty(order.size, dtype=np.int64)
    inv[order] = np.arange(order.size)
    return inv


def _fills_in(graph: Any) -> bool:
    """Whether M's envelope in reverse Cuthill-McKee order exceeds :data:`ENVELOPE_LIMIT`
    entries per entry of M (sum over rows of the distance from the diagonal to the
    row's first entry, both triangles)."""
    from scipy.sparse.csgraph import reverse_cuthill_mckee

    m = sp.csr_array(graph.grounded_laplacian)
    sym = sp.csr_array(abs(m) + abs(m).T)
    perm = reverse_cuthill_mckee(sym, symmetric_mode=True)
    p = sp.csr_array(sym[perm][:, perm])
    p.sort_indices()
    first = p.indices[p.indptr[:-1]]  # every row holds its diagonal
    envelope = 2 * int((np.arange(graph.n) - first).sum()) + graph.n
    return envelope > ENVELOPE_LIMIT * m.nnz


def solve_order(graph: Any) -> np.ndarray:
    """The solve's numbering: ``order[p]`` is the vehicle at position p.

    Strongly connected components in a topological order of the condensation, and
    within one by hop distance from the target (then by vehicle), so that every link
    between components goes from an earlier position to a later one.
    """
    from scipy.sparse.csgraph import breadth_first_order, connected_components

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


def triangular_factors(graph: Any) -> tuple[Csr, Csr, np.ndarray, np.ndarray]:
    """Factors L (unit lower), U (upper) and permutations with P_r M P_c = L U.

    When the vehicles' graph is acyclic, M is triangular in a topological
    order and the factors have no fill; otherwise SuperLU factors M once.
    """
    m = sp.csr_array(graph.grounded_laplacian)
    n = graph.n
    order = _topological(graph)
    if order is not None:
        inv = _inverse(order)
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


def no_solver() -> Solver:
    """The solver group of a run that solves nothing (sampled mode); the dense kind with
    every array a placeholder (one compiled type for all runs)."""
    none = np.zeros(1, dtype=np.int64)
    return Solver(
        dense=1,
        common=1,
        k=0.0,
        mkm=np.zeros((0, 0)),
        lead_w=np.zeros((0, 0)),
        perm_r=none,
        perm_c=none,
        iterative=0,
        tol=0.0,
        restart=0,
        maxit=0,
        predict=0,
        mptr=none,
        midx=none,
        mdat=np.zeros(1),
        mdiag=none,
        dinv=np.zeros(1),
    )


def closed_form_inputs(graph: Any, law: Any, lead: np.ndarray, solver: Solver) -> Solver:
    r"""The dense exact solve's operators: U = M^-1 q in closed form.

    With q = -K M r_hat + B c + M R' (docs/paper-notes.md, "The laws (14)-(15)"),
    c_p = r_vobj,p' + k_i r_vobj,p on leader p = vehicle i, the solve is
    U = R' - (M^-1 K M) r_hat + (M^-1 B) c: with a common gain k, M^-1 K M = k I.
    ``lead_w`` holds M^-1 B on the leaders' columns (N, m), ``mkm`` M^-1 K M when the
    gains differ; ``solver`` the placeholder group.
    """
    m = graph.grounded_laplacian.toarray()
    minv = np.linalg.inv(m)
    gains = np.asarray(law.gains, dtype=float)
    b = np.asarray(law.leader, dtype=float)
    lead_w = np.ascontiguousarray(minv[:, lead] * b[lead])
    if np.all(gains == gains[0]):
        return solver._replace(common=1, k=float(gains[0]), lead_w=lead_w)
    mkm = np.ascontiguousarray(minv @ (gains[:, None] * m))
    return solver._replace(common=0, k=0.0, mkm=mkm, lead_w=lead_w)


def iterative_inputs(graph: Any, solver: Solver) -> Solver:
    """The iterative solve's inputs (:mod:`.iterative`): M in the solve's numbering
    (:func:`solve_order`), the position of each row's diagonal entry and the
    inverse diagonal; ``solver``: the placeholder group whose fields it replaces."""
    n = graph.n
    order = solve_order(graph)
    inv = _inverse(order)
    mat = csr(sp.csr_array(graph.grounded_laplacian)[order][:, order])
    rows = np.repeat(np.arange(n), np.diff(mat.ptr))
    diag = np.flatnonzero(mat.idx == rows)  # one per row (deg_i >= 1), in row order
    return solver._replace(
        dense=0,
        perm_r=inv,
        perm_c=inv,
        iterative=1,
        tol=float(itr.SOLVE_TOLERANCE),
        restart=int(itr.SOLVE_RESTART),
        maxit=int(itr.SOLVE_MAX_ITERATIONS),
        predict=int(itr.SOLVE_PREDICT),
        mptr=mat.ptr,
        midx=mat.idx,
        mdat=mat.dat,
        mdiag=diag.astype(np.int64),
        dinv=1.0 / mat.dat[diag],
    )


def model(plan: Plan, exact: bool, order: np.ndarray | None = None) -> Model:
    """The run's constants; exact mode gets M^-1 (dense), its factors (large teams), or
    the iterative solve's inputs (large teams whose graph has cycles).

    ``order`` (N,) int64: the kernels' numbering of the vehicles (:func:`renumbering`),
    run vehicle i being the scenario's vehicle ``order[i]``; None keeps the scenario's.
    The per-vehicle arrays are the model's own copies (none is a view of the plan).
    """
    md = _model(plan, exact)
    return md if order is None else renumbered(md, order)


def _model(plan: Plan, exact: bool) -> Model:
    """The run's constants in the scenario's numbering."""
    sc = plan.scenario
    graph = sc.network
    n = plan.n
    law = plan.law
    fm = plan.formation
    lead = plan.leaders.astype(np.int64)
    lpos = np.full(n, -1, dtype=np.int64)
    lpos[lead] = np.arange(lead.size)
    v = plan.vehicle
    angles = np.array(fm.angles, dtype=float)
    solver = no_solver()
    lower = upper = empty_csr()
    if exact:
        if n <= DENSE_SOLVE_LIMIT:
            solver = closed_form_inputs(graph, law, lead, solver)
        elif n > SPARSE_LU_LIMIT and _topological(graph) is None and _fills_in(graph):
            solver = iterative_inputs(graph, solver)
        else:
            lower, upper, perm_r, perm_c = triangular_factors(graph)
            solver = solver._replace(dense=0, perm_r=perm_r, perm_c=perm_c)
    return Model(
        law=Law(
            alpha=float(v.alpha),
            beta=float(v.beta),
            vmax=math.inf if v.v_max is None else float(v.v_max),
            omax=math.inf if v.omega_max is None else float(v.omega_max),
            gains=np.array(law.gains, dtype=float),
            b=np.array(law.leader, dtype=float),
            deg=np.array(law.degree, dtype=float),
            vdeg=np.array(law.vehicle_degree, dtype=float),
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
            succ=np.roll(np.arange(n, dtype=np.int64), -1),
            rfx=np.array(plan.r_fixed[:, 0]),
            rfy=np.array(plan.r_fixed[:, 1]),
        ),
        filter=Filter(
            kc=float(sc.filter.gain),
            on=int(plan.filter_on),
            vel_filter=int(sc.filter.target_velocity == "filter"),
            noisy=int(plan.noisy),
            est=int(estimated(plan)),
            sens_period=float(sc.sensor.period),
        ),
        F=csr(plan.filt.F),
        G=csr(plan.filt.G),
        solver=solver,
        L=lower,
        U=upper,
        safety=safety_constants(plan, exact),
        teams=teams(plan, time_grid(sc)),
    )


# ----------------------------------------------------------- renumbering
#: Sampled-mode teams at least this large run renumbered for locality (:func:`renumbering`).
RENUMBER_MIN = 2000


def renumbering(plan: Plan, exact: bool) -> np.ndarray | None:
    r"""A numbering of the vehicles whose neighbours lie close together, or None.

    The reverse Cuthill-McKee order of the symmetrised vehicle graph
    :math:`\mathcal A_f + \mathcal A_f^T`, for a sampled-mode team of at least
    :data:`RENUMBER_MIN` vehicles whose graph does not change and which runs without
    the safety filter; kept only when it brings the neighbours closer than the
    scenario's numbering does (mean :math:`|i - j|` over the edges). Returns
    ``order`` (N,) int64: run vehicle i is the scenario's vehicle ``order[i]``.

    Renumbering changes no number: each vehicle's arithmetic keeps its order
    (:func:`renumbered` keeps each vehicle's neighbours in the scenario's order), the
    leaders keep theirs, the reductions over vehicles are maxima, and the circle's
    next vehicle (C2) is the scenario's. Exact mode keeps the scenario's numbering
    (its solve has its own order), and so does the safety filter (each vehicle's
    constraints are listed in vehicle order).
    """
    sc = plan.scenario
    if exact or sc.changing or sc.safety.enabled or plan.n < RENUMBER_MIN:
        return None
    from scipy.sparse.csgraph import reverse_cuthill_mckee

    adj = sp.csr_matrix(plan.law.adjacency)
    order = reverse_cuthill_mckee(adj, symmetric_mode=False).astype(np.int64)
    if _spread(adj, order) >= _spread(adj, None):
        return None
    return order


def _spread(adj: Any, order: np.ndarray | None) -> float:
    """Mean distance |i - j| between the two ends of an edge in the numbering ``order``."""
    coo = adj.tocoo()
    if coo.nnz == 0:
        return 0.0
    rows, cols = coo.row.astype(np.int64), coo.col.astype(np.int64)
    if order is not None:
        where = _inverse(order)
        rows, cols = where[rows], where[cols]
    return float(np.abs(rows - cols).mean())


def renumbered(md: Model, order: np.ndarray) -> Model:
    """The constants ``md`` with the scenario's vehicle ``order[i]`` as vehicle i.

    The per-vehicle arrays are taken in the new order; the adjacency's rows too, each
    row's entries kept in their order (the scenario's numbering of the neighbours), so
    that every neighbour sum adds the same numbers in the same order. Leader p stays
    leader p (the filter's matrices and the noise are indexed by it); the next vehicle
    round the circle is the scenario's (``formation.succ``). For the groups this
    numbering applies to (:func:`renumbering`): no exact solve, safety filter or
    changing team.
    """
    where = _inverse(order)
    law = md.law
    fm = md.formation
    return md._replace(
        law=law._replace(
            gains=law.gains[order],
            b=law.b[order],
            deg=law.deg[order],
            vdeg=law.vdeg[order],
            lead=where[law.lead],
            lpos=law.lpos[order],
        ),
        adj=_rows_renumbered(md.adj, order, where),
        formation=fm._replace(
            angles=fm.angles[order],
            spacing=fm.spacing[order],
            succ=where[fm.succ[order]],
            rfx=fm.rfx[order],
            rfy=fm.rfy[order],
        ),
    )


def _rows_renumbered(a: Csr, order: np.ndarray, where: np.ndarray) -> Csr:
    """Row i of the result is row ``order[i]`` of ``a``, its columns j renumbered to
    ``where[j]``, its entries in their stored order."""
    lengths = np.diff(a.ptr)[order]
    ptr = np.zeros(order.size + 1, dtype=np.int64)
    np.cumsum(lengths, out=ptr[1:])
    take = np.arange(int(ptr[-1]), dtype=np.int64) + np.repeat(a.ptr[order] - ptr[:-1], lengths)
    return Csr(ptr, np.ascontiguousarray(where[a.idx[take]]), np.ascontiguousarray(a.dat[take]))


def teams(plan: Plan, grid: TimeGrid) -> Teams:
    """The changing team's group: each epoch's edges as a mask of the union's CSR entries.

    For a team that does not change, a group with ``on = 0`` and empty tables.
    """
    sc = plan.scenario
    n = plan.n
    if not sc.changing:
        return Teams(
            on=0,
            links=0,
            respace=0,
            stale=1,
            epoch=np.zeros(1, dtype=np.int64),
            emask=np.zeros((1, 0), dtype=np.int8),
            tmask=np.zeros((1, 0), dtype=np.int8),
            present=np.zeros((1, 0), dtype=np.int8),
        )
    adj = csr(plan.law.adjacency)
    rows = np.repeat(np.arange(n), np.diff(adj.ptr))
    epochs = sc.epochs
    emask = np.zeros((len(epochs), adj.idx.size), dtype=np.int8)
    tmask = np.zeros((len(epochs), n), dtype=np.int8)
    for k, ep in enumerate(epochs):
        vehicle = ep.sources < n
        edge = np.zeros((n, n), dtype=bool) if n <= DENSE_SOLVE_LIMIT else None
        if edge is not None:
            edge[ep.targets[vehicle], ep.sources[vehicle]] = True
            emask[k] = edge[rows, adj.idx]
        else:
            keys = set(zip(ep.targets[vehicle].tolist(), ep.sources[vehicle].tolist(), strict=True))
            emask[k] = [(int(i), int(j)) in keys for i, j in zip(rows, adj.idx, strict=True)]
        tmask[k, ep.targets[~vehicle]] = 1
    return Teams(
        on=1,
        links=int(sc.graph.link_failures),
        respace=int(sc.formation.respace),
        stale=int(sc.graph.stale_ticks),
        epoch=epoch_index(sc, grid),
        emask=emask,
        tmask=tmask,
        present=np.array([ep.present for ep in epochs], dtype=np.int8),
    )


def features(md: Model, tl: Timeline, out: Outputs) -> Features:
    """The groups a run uses (:class:`.structures.Features`), from its constants and outputs."""

    def on(flag: object) -> bool | None:
        return True if flag else None

    exact = bool(tl.exact)
    fixed = not md.teams.on
    dense, iterative = bool(md.solver.dense), bool(md.solver.iterative)
    # The dense solve of a fixed circle with a common gain needs no other vehicle's state.
    circle = exact and fixed and dense and bool(md.solver.common) and not md.formation.adaptive
    return Features(
        safe=on(md.safety.on),
        bodies=on(md.safety.bodies and out.metrics),
        team=on(md.teams.on),
        fixed=on(fixed),
        dense=on(exact and fixed and dense and not circle),
        circle=on(circle),
        sparse=on(exact and fixed and not dense and not iterative),
        gmres=on(exact and fixed and iterative),
        est=on(md.filter.est),
        record=on(out.rec.shape[2] > 0),
        metrics=on(out.metrics),
    )


def estimated(plan: Plan) -> bool:
    """Whether the leaders use their own Kalman estimates (``target_velocity = "estimated"``)."""
    return plan.scenario.filter.target_velocity == "estimated"


def _buckets(n: int) -> int:
    """Hash buckets of the cell list: the power of two of at least 2 N."""
    return 1 << max(1, (2 * n - 1).bit_length())


def scratch(
    plan: Plan, md: Model, trials: int, links: np.ndarray | None = None, *, packed: bool = False
) -> Scratch:
    """Zeroed scratch of a chunk of ``trials`` trials (sized to what the run uses).

    ``links`` (T, n_li, L): the chunk's drawn link states (:func:`encircle.plan.draw_links`),
    or None. The team's fields are empty unless the team changes; the packed neighbour
    values (``pk``) unless ``packed`` (a sampled run on the vehicle schedule).

    A vehicle's QP holds at most its sensed vehicles (every other vehicle for a small
    team; for a large one, the most points at least d apart within the sensing
    radius R of it, at most (2 R / d + 1)^2), the target, the obstacles and four
    speed limits.
    """
    n = plan.n
    sf = md.safety
    m_max = 0
    if sf.on:
        d = plan.scenario.safety_limits.distance
        bound = (2.0 * math.sqrt(sf.sensing2) / d + 1.0) ** 2
        m_max = min(n - 1, int(bound)) + 1 + sf.obs.shape[0] + 4
    grid = n if sf.grid else 0
    h = _buckets(n) if sf.grid else 1
    ints = np.zeros((trials, grid), dtype=np.int64)
    return Scratch(
        a=np.zeros((trials, n if sf.on else 0, m_max, 2)),
        b=np.zeros((trials, n if sf.on else 0, m_max)),
        cx=ints,
        cy=ints.copy(),
        start=np.zeros((trials, h + 1), dtype=np.int64),
        fill=np.zeros((trials, h), dtype=np.int64),
        order=ints.copy(),
        **team_scratch(plan, md, trials, links),
        **solve_scratch(md, trials),
        pk=np.zeros((trials, n if packed else 0, PACK)),
    )


def solve_scratch(md: Model, trials: int) -> dict[str, np.ndarray]:
    """The iterative solve's fields of :class:`Scratch` (zero-size unless it is used)."""
    on = md.solver.iterative != 0
    n = md.solver.perm_r.size if on else 0
    m = md.solver.restart
    return {
        "kv": np.zeros((trials, m + 6 if on else 0, n), dtype=complex),
        "kh": np.zeros((trials, m + 1 if on else 0, m + 3 if on else 0), dtype=complex),
        "kst": np.zeros((trials, itr.NKST)),
    }


def team_scratch(
    plan: Plan, md: Model, trials: int, links: np.ndarray | None
) -> dict[str, np.ndarray]:
    """The changing team's fields of :class:`Scratch` (zero-size for a fixed team)."""
    on = md.teams.on != 0
    n = plan.n if on else 0
    e = md.adj.idx.size if on else 0
    count = link_count(plan) if on else 0
    m = int(plan.leaders.size) if on else 0
    exact = on and plan.scenario.mode == "exact"
    nn = n if exact else 0
    up = links if links is not None else np.zeros((trials, 0, 0), dtype=np.int8)
    return {
        "up": np.ascontiguousarray(up, dtype=np.int8),
        "wt": np.zeros((trials, e)),
        "bt": np.zeros((trials, n)),
        "vd": np.zeros((trials, n)),
        "dg": np.zeros((trials, n)),
        "age": np.full((trials, count), md.teams.stale + 1, dtype=np.int64),
        "hold": np.zeros((trials, 4, e)),
        "lhold": np.zeros((trials, 6, m)),
        "minv": np.zeros((trials, nn, nn)),
        "lu": np.zeros((trials, nn, nn)),
        "pat": np.full((trials, count), -1, dtype=np.int8),
        "reach": np.zeros((trials, n), dtype=np.int8),
        "here": np.zeros((trials, n), dtype=np.int8),
    }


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
    respace = np.zeros((tgt.shape[0], 0, RESPACE))
    if plan.scenario.formation.respace:
        t_g = 0.5 * dt * np.arange(2 * n_steps + 1) if exact else grid.time
        respace = respace_columns(plan, t_g).reshape(t_g.size, plan.n, RESPACE)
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
        respace=np.ascontiguousarray(respace),
        sample_r=np.ascontiguousarray(plan.target.evaluate(grid.sample_time).r),
        midx=grid.sample_index,
        truth=truth_table(steps, alpha, beta),
        tail=final_window(grid.time).astype(np.int8),
        half=filter_window(grid.time).astype(np.int8),
        est_gain=np.zeros((0, STATE, 2)),
        est_vvar=np.zeros(0),
    )
    if estimated(plan):
        sc = plan.scenario
        gains = tracking_gains(
            grid.sensor_period, sc.filter.jerk_density, sc.covariance, grid.n_samples
        )
        tl = tl._replace(
            est_gain=np.ascontiguousarray(gains.gain),
            est_vvar=np.ascontiguousarray(gains.velocity_variance),
        )
    return tl, steps


# ------------------------------------------------------------------ arrays
def work_arrays(
    trials: int, n: int, m: int, exact: bool
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Zeroed ``work`` (T, NW, N), ``lwork`` (T, NL, m), ``kwork`` (T, STAGES + 1, N, NCH).

    Only RK4 uses ``kwork``: in sampled mode it has no vehicles (T, STAGES + 1, 0, NCH).
    """
    return (
        np.zeros((trials, NW, n)),
        np.zeros((trials, NL, m)),
        np.zeros((trials, STAGES + 1, n if exact else 0, CHANNELS)),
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
    """The outputs of a run of ``trials`` trials: records and sums.

    The records are not filled: the kernels write every entry of each instant a trial
    reaches (:func:`.phases.record`, NaN where a vehicle has no value), and a result keeps
    only the instants before the first failure, which every trial of the run reached.
    """
    n = plan.n
    return Outputs(
        rec=np.empty((trials, len(VEHICLE_VARS), n_rec, n)),
        every=int(every),
        metrics=int(metrics),
        settle=SETTLE_FRACTION * float(plan.formation.radius),
        acc=np.zeros((trials, 3, n if metrics else 0)),
        lastbad=np.full(trials, -1, dtype=np.int64),
        fsq=np.zeros(trials),
        ens=np.zeros((trials, 3, n_e)),
        ens_every=int(ens_every),
        fail=np.full((trials, 2), -1, dtype=np.int64),
        sep=np.full(trials, math.inf),
        tdist=np.full(trials, math.inf),
        hits=np.full((trials, max(64, _buckets(2 * n)) if metrics else 0), -1, dtype=np.int64),
        ncoll=np.zeros(trials, dtype=np.int64),
        infeas=np.zeros(trials, dtype=np.int64),
        stall=np.zeros((trials, n if metrics else 0), dtype=np.int64),
        dead=np.zeros(trials, dtype=np.int64),
        erec=np.empty(
            (trials, len(ESTIMATE_VARS), n_rec if estimated(plan) else 0, plan.leaders.size)
        ),
        vsq=np.zeros(trials),
    )


def chunk_outputs(out: Outputs, c0: int, c1: int) -> Outputs:
    """The outputs of trials c0 <= t < c1 (views: the kernels write into ``out``).

    Every array of :class:`~.structures.Outputs` is indexed by trial first; the
    scalars (``every``, ``metrics``, ``settle``, ``ens_every``) are shared.
    """
    views: dict[str, Any] = {
        k: v[c0:c1] for k, v in out._asdict().items() if isinstance(v, np.ndarray)
    }
    return out._replace(**views)
