r"""The phases of a changing team (:mod:`encircle.teams`): the law on the links that are up.

Called instead of (or after) the fixed-graph phases of :mod:`.phases` only when
:attr:`~.structures.Teams.on`; a run whose team does not change never enters them.

At each controller instant (every step in exact mode, every tick in sampled
mode) :func:`team_links` sets the law's weights from the epoch in force
(:attr:`~.structures.Teams.emask`, ``tmask``) and the trial's drawn link states
(``scr.up``):

exact mode
    An edge (or a leader's target link) is in the law while its link is up: the
    law (14)-(15) runs on the up sub-graph, :math:`M_{up} U = q_{up}`. A vehicle
    that the up sub-graph leaves unreachable from the target (and every absent
    one) holds still, :math:`u_i = 0`; the others solve
    :math:`M_{up}` restricted to the reachable vehicles (:func:`factor`, a dense
    inverse refactored when the weights change).
sampled mode
    A link that is down delivers nothing; the receiver uses the last values it
    received (:math:`\hat r_j` and :math:`u_j^{k-1}`, or on a leader the target's
    measurement and the virtual target's estimate) for ``stale`` ticks after the
    last delivery, then drops the link from its row of the law (``deg_i``
    renormalised); a vehicle with no link left holds still.

Shapes as in :mod:`.phases`, with E the entries of :attr:`~.structures.Model.adj`
and the per-trial fields of :class:`~.structures.Scratch` (``scr``) of one trial:
``up`` (n_li, E + N), ``wt`` (E,), ``bt``, ``vd``, ``dg`` (N,), ``age`` (E + N,),
``hold`` (4, E), ``lhold`` (6, m), ``minv``, ``lu`` (N, N), ``pat`` (E + N,),
``reach``, ``here`` (N,).
"""

from __future__ import annotations

# The rows through their module: Numba compiles a module's int attribute in as a
# constant, as it does an imported name.
from ._jit import jit
from .phases import consensus_q
from .structures import (
    MX,
    MY,
    OM,
    QX,
    QY,
    RDPX,
    RDPY,
    RDX,
    RDY,
    RHX,
    RHY,
    ROX,
    ROY,
    RPX,
    RPY,
    RX,
    RY,
    UNX,
    UNY,
    UX,
    UY,
    VOX,
    VOY,
    VVX,
    VVY,
    V,
)

__all__ = [
    "factor",
    "link_weight",
    "team_estimates",
    "team_exact_solve",
    "team_law_rhs",
    "team_links",
    "team_measure",
    "team_positions",
    "team_receive",
    "team_sampled_solve",
    "team_stop",
]


@jit(forceinline=True)
def team_links(k, row, adj, tm, scr, sampled):
    """The law's weights at step k (``row``: its link instant, tick or step).

    Writes ``scr.wt``, ``scr.bt``, ``scr.vd``, ``scr.dg``, ``scr.here`` and ``scr.age`` (0 where the
    link delivers now); in exact mode also ``scr.reach`` and, when the weights
    changed, ``scr.minv`` (:func:`factor`).
    """
    ep = tm.epoch[k]
    n = tm.tmask.shape[1]
    ne = adj.ptr[n]
    changed = False
    for i in range(n):
        vd = 0.0
        for e in range(adj.ptr[i], adj.ptr[i + 1]):
            a = link_weight(e, tm.emask[ep, e] != 0, row, tm, scr, sampled)
            scr.wt[e] = a
            vd += a
            changed |= scr.pat[e] != a
            scr.pat[e] = a
        lt = ne + i
        b = link_weight(lt, tm.tmask[ep, i] != 0, row, tm, scr, sampled)
        changed |= scr.pat[lt] != b
        scr.pat[lt] = b
        scr.bt[i] = b
        scr.vd[i] = vd
        scr.dg[i] = vd + b
        scr.here[i] = tm.present[ep, i]
    if not sampled and changed:
        reachable(n, adj, scr)
        factor(n, adj, scr)


@jit(forceinline=True)
def link_weight(lt, on, row, tm, scr, sampled):
    """Link ``lt``'s weight in the law now (1.0 or 0.0), its age ``scr.age[lt]`` updated.

    ``on``: the link is an edge of the epoch's graph. It delivers (age 0) when on and
    drawn up at ``row``; on and down, it ages by a tick (sampled mode) and stays in the
    law while its age is at most ``tm.stale``; off (or down in exact mode), it is out.
    """
    gone = tm.stale + 1
    up = scr.up[row, lt] != 0 if tm.links else True
    if on and up:
        scr.age[lt] = 0
    elif on and sampled:
        scr.age[lt] = min(scr.age[lt] + 1, gone)
    else:
        scr.age[lt] = gone
    return 1.0 if scr.age[lt] <= tm.stale else 0.0


@jit(forceinline=True)
def reachable(n, adj, scr):
    """``scr.reach``: the vehicles a path of weighted edges from the target reaches."""
    for i in range(n):
        scr.reach[i] = 1 if scr.bt[i] != 0.0 else 0
    grew = True
    while grew:
        grew = False
        for i in range(n):
            if scr.reach[i]:
                continue
            for e in range(adj.ptr[i], adj.ptr[i + 1]):
                if scr.wt[e] != 0.0 and scr.reach[adj.idx[e]]:
                    scr.reach[i] = 1
                    grew = True
                    break


@jit(forceinline=True)
def factor(n, adj, scr):
    r"""``scr.minv``: the inverse of the up sub-graph's M over the reachable vehicles.

    Row i of the reachable vehicles is :math:`\deg_i e_i - \sum_j a_{ij} e_j` over
    the reachable in-neighbours j (an unreachable neighbour's :math:`u_j = 0`), any
    other row is the identity's; Gauss-Jordan elimination with partial pivoting on
    ``scr.lu`` (nonsingular: the reachable block is a grounded M-matrix).
    """
    a = scr.lu
    inv = scr.minv
    for i in range(n):
        for j in range(n):
            a[i, j] = 0.0
            inv[i, j] = 0.0
        inv[i, i] = 1.0
        if scr.reach[i]:
            a[i, i] = scr.dg[i]
            for e in range(adj.ptr[i], adj.ptr[i + 1]):
                j = adj.idx[e]
                if scr.wt[e] != 0.0 and scr.reach[j]:
                    a[i, j] -= 1.0
        else:
            a[i, i] = 1.0
    for c in range(n):
        p = c
        big = abs(a[c, c])
        for r in range(c + 1, n):
            if abs(a[r, c]) > big:
                big = abs(a[r, c])
                p = r
        if p != c:
            for j in range(n):
                t = a[c, j]
                a[c, j] = a[p, j]
                a[p, j] = t
                t = inv[c, j]
                inv[c, j] = inv[p, j]
                inv[p, j] = t
        d = a[c, c]
        for j in range(n):
            a[c, j] /= d
            inv[c, j] /= d
        for r in range(n):
            if r != c and a[r, c] != 0.0:
                f = a[r, c]
                for j in range(n):
                    a[r, j] -= f * a[c, j]
                    inv[r, j] -= f * inv[c, j]


@jit(forceinline=True)
def team_measure(lo, hi, lw, law, scr, first):
    """Leader p holds its last measurement while its target link delivers nothing.

    After :func:`.phases.measure`: where the target link delivers (or at the first
    instant, ``first``, where the filter starts) ``lw[MX], lw[MY]`` are kept in
    ``scr.lhold``; elsewhere they are replaced by the held ones.

    Groups: reads filter; writes filter.
    """
    ne = scr.wt.size
    for p in range(lo, hi):
        i = law.lead[p]
        if first or scr.age[ne + i] == 0:
            scr.lhold[0, p] = lw[MX, p]
            scr.lhold[1, p] = lw[MY, p]
        else:
            lw[MX, p] = scr.lhold[0, p]
            lw[MY, p] = scr.lhold[1, p]


@jit(forceinline=True)
def team_estimates(lo, hi, lw, law, scr):
    """Leader p's virtual-target estimate (12) held likewise (sampled mode).

    After :func:`.phases.leader_estimates`: ``lw[ROX] ... lw[VOY]`` kept where the
    target link delivers, replaced by the held ones where it does not (a leader whose
    target link has never delivered has b_i = 0, so its estimate is not read).

    Groups: reads filter; writes filter.
    """
    ne = scr.wt.size
    for p in range(lo, hi):
        i = law.lead[p]
        if scr.age[ne + i] == 0:
            scr.lhold[2, p] = lw[ROX, p]
            scr.lhold[3, p] = lw[ROY, p]
            scr.lhold[4, p] = lw[VOX, p]
            scr.lhold[5, p] = lw[VOY, p]
        else:
            lw[ROX, p] = scr.lhold[2, p]
            lw[ROY, p] = scr.lhold[3, p]
            lw[VOX, p] = scr.lhold[4, p]
            lw[VOY, p] = scr.lhold[5, p]


@jit(forceinline=True)
def team_positions(lo, hi, w, rrow):
    """The re-spaced circle: R_i, R_i' from the instant's row of the re-spaced circle; r_hat_i.

    ``rrow`` (N, RESPACE): row of :attr:`.structures.Timeline.respace`, R_i x, y and
    R_i' x, y of vehicle i (columns ``RPX`` ... ``RDPY``).

    Groups: reads command; writes command.
    """
    for i in range(lo, hi):
        w[RX, i] = rrow[i, RPX]
        w[RY, i] = rrow[i, RPY]
        w[RDX, i] = rrow[i, RDPX]
        w[RDY, i] = rrow[i, RDPY]
        w[RHX, i] = w[VVX, i] - w[RX, i]
        w[RHY, i] = w[VVY, i] - w[RY, i]


@jit(forceinline=True)
def team_receive(lo, hi, w, adj, scr):
    """Sampled mode: what each delivering link carries now, r_hat_j^k and u_j^(k-1), kept
    in ``scr.hold`` (after the enclosing positions, before the law).

    Groups: reads command, law; writes nothing.
    """
    for i in range(lo, hi):
        for e in range(adj.ptr[i], adj.ptr[i + 1]):
            if scr.age[e] == 0:
                j = adj.idx[e]
                scr.hold[0, e] = w[RHX, j]
                scr.hold[1, e] = w[RHY, j]
                scr.hold[2, e] = w[UX, j]
                scr.hold[3, e] = w[UY, j]


@jit(forceinline=True)
def team_law_rhs(lo, hi, w, lw, law, adj, tm, scr, sampled):
    """q_i of (14)-(15) on the links in the law (:func:`.phases.law_rhs` with weights).

    q_i = b_i [r_vobj' - k_i (r_hat_i - r_vobj)] - k_i sum_j a_ij (r_hat_i - r_hat_j)
    + (M R')_i (the last term with re-spacing), a_ij and b_i the current weights; the
    neighbours' r_hat_j are the held ones in sampled mode. With every link up and
    every vehicle present it is the fixed-graph q, to the bit.

    Groups: reads command, filter; writes law.
    """
    for i in range(lo, hi):
        nx = 0.0
        ny = 0.0
        rx = 0.0
        ry = 0.0
        for e in range(adj.ptr[i], adj.ptr[i + 1]):
            if scr.wt[e] != 0.0:
                j = adj.idx[e]
                if sampled:
                    nx += scr.hold[0, e]
                    ny += scr.hold[1, e]
                else:
                    nx += w[RHX, j]
                    ny += w[RHY, j]
                rx += w[RDX, j]
                ry += w[RDY, j]
        k = law.gains[i]
        # A leader whose view of the target is down is a follower for now (row -1).
        p = law.lpos[i] if scr.bt[i] != 0.0 else -1
        w[QX, i], w[QY, i] = consensus_q(
            i, k, scr.bt[i], scr.vd[i], p, w, lw, nx, ny, tm.respace, scr.dg[i], rx, ry
        )


@jit(forceinline=True)
def team_sampled_solve(lo, hi, w, adj, scr):
    """u_i^k = (q_i^k + sum_j a_ij u_j^(k-1)) / deg_i on the held inputs, into ``w[UNX], w[UNY]``;
    zero for a vehicle with no link in the law.

    Groups: reads law; writes law.
    """
    for i in range(lo, hi):
        if scr.dg[i] == 0.0:
            w[UNX, i] = 0.0
            w[UNY, i] = 0.0
            continue
        ax = 0.0
        ay = 0.0
        for e in range(adj.ptr[i], adj.ptr[i + 1]):
            if scr.wt[e] != 0.0:
                ax += scr.hold[2, e]
                ay += scr.hold[3, e]
        w[UNX, i] = (w[QX, i] + ax) / scr.dg[i]
        w[UNY, i] = (w[QY, i] + ay) / scr.dg[i]


@jit(forceinline=True)
def team_exact_solve(lo, hi, w, scr):
    """U = M_up^-1 q over the reachable vehicles, into ``w[UX], w[UY]``; zero elsewhere.

    Groups: reads law; writes law.
    """
    n = scr.minv.shape[0]
    for i in range(lo, hi):
        ax = 0.0
        ay = 0.0
        if scr.reach[i]:
            for j in range(n):
                if scr.reach[j]:
                    ax += scr.minv[i, j] * w[QX, j]
                    ay += scr.minv[i, j] * w[QY, j]
        w[UX, i] = ax
        w[UY, i] = ay


@jit(forceinline=True)
def team_stop(lo, hi, w, scr):
    """A vehicle absent now (lost, or not yet joined) holds still: u = v = omega = 0.

    Groups: reads nothing; writes command, law.
    """
    for i in range(lo, hi):
        if scr.here[i] == 0:
            w[UX, i] = 0.0
            w[UY, i] = 0.0
            w[V, i] = 0.0
            w[OM, i] = 0.0
