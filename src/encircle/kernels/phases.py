r"""The per-vehicle phases of a step, shared by both schedules.

Each phase computes one quantity of the paper for the vehicles ``lo <= i < hi``
(or the leaders ``lo <= p < hi``) of one trial, reading only values that earlier
phases wrote for every vehicle. The trial schedule calls a phase once with
``(0, N)``; the vehicle schedule calls it on blocks of vehicles in parallel, with
a barrier between phases. Since no phase sums over vehicles in a block-dependent
order, both compute the same numbers.

Arguments common to the phases:

``lo, hi`` : int
    The vehicles (or leaders) of the call.
``st`` : (N, NCH) float64
    The state of one trial (channels in :mod:`.structures`); in exact mode an RK4
    stage state.
``w`` : (NW, N) float64
    The vehicle work rows (:mod:`.structures`), ``w[ROW, i]``.
``lw`` : (NL, m) float64
    The leader work rows, ``lw[ROW, p]`` for leader p (vehicle ``law.lead[p]``).
``law``, ``adj``, ``fm``, ``filt``, ``F``, ``G``, ``solver``, ``L``, ``U``
    The groups of the :class:`~.structures.Model` (``fm`` its formation, ``filt``
    its filter).
``trow`` : (10,) float64
    The target-table row of the instant (columns ``TRX`` ... ``TOY``).
``tr`` : int
    The trial's index in the chunk (into ``noise`` and the outputs).
"""

from __future__ import annotations

import math

from ._jit import jit
from .structures import (
    ABAR,
    C0,
    CX,
    CY,
    DANG,
    DFX,
    DFY,
    DIVERGENCE_LIMIT,
    DSPD,
    DSTEP,
    DTH,
    E1,
    E2,
    E3,
    EAX,
    EAY,
    EOM,
    EOX,
    EOY,
    EPX,
    EPY,
    EREC_OM,
    EREC_TH,
    EREC_VX,
    EREC_VY,
    ETH,
    EVX,
    EVY,
    GMX,
    GMY,
    GRX,
    GRY,
    GTH,
    GVX,
    GVY,
    HEAD_ANCHOR,
    HEAD_FIRST,
    HEAD_PLAIN,
    HEAD_TURN,
    MX,
    MY,
    OM,
    PHI,
    PK_RHX,
    PK_RHY,
    PK_UX,
    PK_UY,
    PX,
    PY,
    QX,
    QY,
    RDX,
    RDY,
    REC_FILTER_X,
    REC_FILTER_Y,
    REC_MEAS_X,
    REC_MEAS_Y,
    REC_OMEGA,
    REC_RX,
    REC_RY,
    REC_THETA,
    REC_UX,
    REC_UY,
    REC_V,
    REC_X,
    REC_XVV,
    REC_Y,
    REC_YVV,
    RHX,
    RHY,
    ROX,
    ROY,
    RX,
    RY,
    S0,
    SBAR,
    SVX,
    SVY,
    TH,
    TOM,
    TOX,
    TOY,
    TRX,
    TRY,
    TVX,
    TVY,
    UNX,
    UNY,
    UX,
    UY,
    VOX,
    VOY,
    VVX,
    VVY,
    XCX,
    XCY,
    C,
    S,
    V,
)
from .trig import SMALL_ANGLE, fast_sincos, library_sincos, sincos, small_sincos

__all__ = [
    "accumulate",
    "arc",
    "dense_solve",
    "derivative",
    "enclosing_positions",
    "first_bad",
    "fixed_circle_inputs",
    "full_metrics_step",
    "heading",
    "headings",
    "law_rhs",
    "leader_estimates",
    "leader_terms",
    "measure",
    "neighbour_sums",
    "objective_errors",
    "pack_neighbour_values",
    "packed_sampled_law",
    "record",
    "record_estimates",
    "sampled_solve",
    "saturate",
    "sparse_solve",
    "speed_statistic",
    "take_sampled",
    "team_metrics",
    "tick_update",
    "track_samples",
    "track_target",
    "unicycle",
    "unicycle_inputs",
    "velocity_errors",
    "virtual_points",
    "wrap",
]

TWO_PI = 2.0 * math.pi


@jit(forceinline=True)
def wrap(a: float) -> float:
    """The angle a in [-pi, pi)."""
    t = a + math.pi
    # Most angles are already in range; fmod is slow and returns t there anyway.
    if t >= 0.0 and t < TWO_PI:
        return t - math.pi
    return t % TWO_PI - math.pi


@jit(forceinline=True)
def neighbour_sums(i, w, adj, rx, ry):
    """sum_j a_ij (w[rx, j], w[ry, j]) over the in-neighbours j of vehicle i.

    The unweighted neighbour sums of q (14)-(15), of the sampled law and of the
    heading consensus (26); ``adj`` the adjacency (:class:`~.structures.Csr`),
    summed in its storage order.
    """
    sx = 0.0
    sy = 0.0
    for e in range(adj.ptr[i], adj.ptr[i + 1]):
        j = adj.idx[e]
        sx += w[rx, j]
        sy += w[ry, j]
    return sx, sy


# --------------------------------------------------------------- the command
@jit(forceinline=True)
def heading(i, st, w, turn):
    """(cos theta_i, sin theta_i) of vehicle i's heading in ``st``, as ``turn`` says
    (:data:`.structures.HEAD_PLAIN` ...): :func:`.trig.sincos` (``HEAD_PLAIN``); at an
    exact step's first stage, sincos (``HEAD_ANCHOR``) or the last step's ``w[C0], w[S0]``
    turned by its increment ``w[DSTEP]`` (``HEAD_FIRST``), kept in ``w[C0], w[S0]``; at its
    later stages those turned by the stage's increment ``w[DTH]`` (:mod:`.trig`). A turn
    that is not small takes sincos.

    Groups: reads heading; writes heading.
    """
    if turn == HEAD_TURN or turn == HEAD_FIRST:
        d = w[DTH, i] if turn == HEAD_TURN else w[DSTEP, i]
        if abs(d) <= SMALL_ANGLE:
            sd, cd = small_sincos(d)
            c0 = w[C0, i]
            s0 = w[S0, i]
            c = c0 * cd - s0 * sd
            s = s0 * cd + c0 * sd
            if turn == HEAD_FIRST:
                w[C0, i] = c
                w[S0, i] = s
            return c, s
    s, c = sincos(st[i, TH])
    if turn == HEAD_ANCHOR or turn == HEAD_FIRST:  # the step's own, for its later stages
        w[C0, i] = c
        w[S0, i] = s
    return c, s


@jit(forceinline=True)
def headings(lo, hi, st, w, turn):
    """Every vehicle's :func:`heading` into ``w[C], w[S]`` (and ``w[C0], w[S0]`` where it
    keeps them), to the bit, in two passes.

    The first pass has no call and no branch per vehicle, so that it vectorises: every
    heading's :func:`.trig.fast_sincos` pair (``HEAD_PLAIN``, ``HEAD_ANCHOR``), or every
    turn by :func:`.trig.small_sincos` (``HEAD_TURN``, ``HEAD_FIRST``). It also notes
    whether any vehicle needs the library's pair (a rare heading) or a sincos (a turn
    that is not small, or not finite); only then does a second pass redo those vehicles
    by :func:`heading` itself.

    Groups: reads heading; writes heading.
    """
    if turn == HEAD_PLAIN or turn == HEAD_ANCHOR:
        rare = False
        for i in range(lo, hi):
            s, c, ok = fast_sincos(st[i, TH])
            w[C, i] = c
            w[S, i] = s
            rare |= not ok
        if rare:
            for i in range(lo, hi):
                w[C, i], w[S, i] = heading(i, st, w, turn)
        if turn == HEAD_ANCHOR:  # the step's own, for its later stages
            for i in range(lo, hi):
                w[C0, i] = w[C, i]
                w[S0, i] = w[S, i]
    else:
        row = DTH if turn == HEAD_TURN else DSTEP
        big = False
        for i in range(lo, hi):
            d = w[row, i]
            sd, cd = small_sincos(d)
            c0 = w[C0, i]
            s0 = w[S0, i]
            c = c0 * cd - s0 * sd
            s = s0 * cd + c0 * sd
            w[C, i] = c
            w[S, i] = s
            if turn == HEAD_FIRST:
                w[C0, i] = c
                w[S0, i] = s
            big |= not abs(d) <= SMALL_ANGLE
        if big:
            # Only the vehicles whose turn is not small: the others' kept pair is already
            # turned (HEAD_FIRST), and heading would turn it again.
            for i in range(lo, hi):
                if not abs(w[row, i]) <= SMALL_ANGLE:
                    w[C, i], w[S, i] = heading(i, st, w, turn)


@jit(forceinline=True)
def virtual_points(lo, hi, st, w, law, turn):
    """Heading cosine and sine (:func:`headings`, ``turn`` as there), and the virtual point
    r_vv,i = r_i + Rot(theta_i) r_d (6). Writes ``w[C], w[S], w[VVX], w[VVY]``.

    Groups: reads heading; writes heading, command.
    """
    headings(lo, hi, st, w, turn)
    for i in range(lo, hi):
        c = w[C, i]
        s = w[S, i]
        w[VVX, i] = st[i, PX] + law.alpha * c - law.beta * s
        w[VVY, i] = st[i, PY] + law.alpha * s + law.beta * c


@jit(inline="always")
def enclosing_positions(lo, hi, st, w, law, adj, fm, tth, tcs, tsn):
    """Enclosing position R_i, its rate R_i' and r_hat_i = r_vv,i - R_i.

    The fixed circle (16), or the speed-adaptive position (25)-(26) read from the
    low-pass state Theta_bar_i: R_i = xi [cos Theta_bar_i, sin Theta_bar_i], with the
    drive (Theta_i - Theta_bar_i) / tau of Theta_bar_i, Theta_i = psi_i + a_i
    exp(-k_r s_bar_i) and psi_i the rotation of chi (26) from the in-neighbours'
    headings (and, on a leader, the target's: ``tth``, ``tcs``, ``tsn`` are its
    heading and their cosine and sine). Reads ``w[C], w[S]`` of the neighbours and
    ``w[VVX], w[VVY]``; writes ``w[RX] ... w[RHY]`` and ``w[DANG]``.

    Groups: reads heading, command; writes command.
    """
    for i in range(lo, hi):
        if fm.adaptive:
            bi = law.b[i]
            if fm.heading_sum:
                acc = 0.0
                for e in range(adj.ptr[i], adj.ptr[i + 1]):
                    acc += st[adj.idx[e], TH]
                psi = acc + bi * tth
            elif fm.heading_ref:
                # Neighbour j's reference heading Theta_j - a_j exp(-k_r s_j): a heading
                # consensus that does not feed the vehicles' own turning back into R.
                ss = 0.0
                cc = 0.0
                for e in range(adj.ptr[i], adj.ptr[i + 1]):
                    j = adj.idx[e]
                    ref = st[j, ABAR] - fm.angles[j] * math.exp(-fm.k_r * st[j, SBAR])
                    ss += math.sin(ref)
                    cc += math.cos(ref)
                psi = math.atan2(ss + bi * tsn, cc + bi * tcs)
            else:
                ss, cc = neighbour_sums(i, w, adj, S, C)
                psi = math.atan2(ss + bi * tsn, cc + bi * tcs)
            raw = psi + fm.angles[i] * math.exp(-fm.k_r * st[i, SBAR])
            dang = wrap(raw - st[i, ABAR]) / fm.tau
            ca = math.cos(st[i, ABAR])
            sa = math.sin(st[i, ABAR])
            w[DANG, i] = dang
            w[RX, i] = fm.radius * ca
            w[RY, i] = fm.radius * sa
            if fm.rate_filtered:
                g = fm.radius * dang
                w[RDX, i] = g * -sa
                w[RDY, i] = g * ca
            else:
                w[RDX, i] = 0.0
                w[RDY, i] = 0.0
        else:
            w[RX, i] = fm.rfx[i]
            w[RY, i] = fm.rfy[i]
        w[RHX, i] = w[VVX, i] - w[RX, i]
        w[RHY, i] = w[VVY, i] - w[RY, i]


@jit(forceinline=True)
def measure(lo, hi, lw, filt, srow, noise, tr, si):
    """Leader p's held measurement r_obj(t_s) + w_p (32) into ``lw[MX], lw[MY]``.

    ``srow`` (2,): the target at the sensor instant t_s; ``noise`` (T, S, m, 2): the
    measurement noise of the chunk (read only when ``filt.noisy``); ``si``: the index s.

    Groups: reads nothing; writes filter.
    """
    for p in range(lo, hi):
        if filt.noisy:
            lw[MX, p] = srow[0] + noise[tr, si, p, 0]
            lw[MY, p] = srow[1] + noise[tr, si, p, 1]
        else:
            lw[MX, p] = srow[0]
            lw[MY, p] = srow[1]


@jit(inline="always")
def leader_estimates(lo, hi, st, lw, law, filt, F, G, trow, fresh):
    """Leader p's filter derivative (35) and its estimate of the virtual target (12).

    (35): x_p' = k_c (G r_tilde - F x)_p, from the measurements ``lw[MX], lw[MY]`` and
    the leaders' filter states; ``fresh``: the measurements changed since the last call
    (G r_tilde is formed into ``lw[GMX], lw[GMY]``, else read from there: the exact
    step's later stages hold its measurements). The estimate of the target (the filter
    state, the measurement, or the true target for an ideal sensor) and of its velocity
    (the filter derivative or the measured velocity) give r_vobj and r_vobj' by (12); in
    the estimated mode (``filt.est``) the velocity, the heading (through the offset
    Rot(theta) r_d) and the turn rate are the leader's Kalman estimates
    (:func:`track_target`). Writes ``lw[DFX] ... lw[VOY]`` and the leader's term
    ``lw[CX], lw[CY]`` of :func:`dense_solve`.

    Groups: reads filter, tracking; writes filter.
    """
    for p in range(lo, hi):
        i = law.lead[p]
        if filt.on:
            if fresh:
                gx = 0.0
                gy = 0.0
                for e in range(G.ptr[p], G.ptr[p + 1]):
                    q = G.idx[e]
                    gx += G.dat[e] * lw[MX, q]
                    gy += G.dat[e] * lw[MY, q]
                lw[GMX, p] = gx
                lw[GMY, p] = gy
            gx = lw[GMX, p]
            gy = lw[GMY, p]
            fx = 0.0
            fy = 0.0
            for e in range(F.ptr[p], F.ptr[p + 1]):
                j = law.lead[F.idx[e]]
                fx += F.dat[e] * st[j, XCX]
                fy += F.dat[e] * st[j, XCY]
            dfx = filt.kc * (gx - fx)
            dfy = filt.kc * (gy - fy)
            lw[DFX, p] = dfx
            lw[DFY, p] = dfy
            ex = st[i, XCX]
            ey = st[i, XCY]
            if filt.vel_filter:
                evx = dfx
                evy = dfy
            else:
                evx = trow[TVX]
                evy = trow[TVY]
        elif filt.noisy:
            ex = lw[MX, p]
            ey = lw[MY, p]
            evx = trow[TVX]
            evy = trow[TVY]
        else:
            # An ideal sensor (Section IV): leaders see the true target continuously.
            ex = trow[TRX]
            ey = trow[TRY]
            evx = trow[TVX]
            evy = trow[TVY]
        if filt.est:
            # The leader's own Kalman estimates (track_target) of r_obj', theta_obj, theta_obj'.
            evx = lw[EVX, p]
            evy = lw[EVY, p]
            ox = lw[EOX, p]
            oy = lw[EOY, p]
            om = lw[EOM, p]
        else:
            ox = trow[TOX]
            oy = trow[TOY]
            om = trow[TOM]
        lw[ROX, p] = ex + ox
        lw[ROY, p] = ey + oy
        lw[VOX, p] = evx + om * -oy
        lw[VOY, p] = evy + om * ox
        lw[CX, p] = lw[VOX, p] + law.gains[i] * lw[ROX, p]
        lw[CY, p] = lw[VOY, p] + law.gains[i] * lw[ROY, p]


@jit(forceinline=True)
def track_target(lo, hi, lw, law, filt, tl, noise, tr, si):
    """Leader p's Kalman filter of the target at sensor sample ``si`` (encircle.tracking).

    Sample 0 initialises x = [z_0, 0, 0]; later samples predict x^- = Phi x over the
    sensor period ``filt.sens_period`` and update x = x^- + K_s (z_s - H x^-), with
    z_s = r_obj(t_s) + w_s (32) and the gains ``tl.est_gain[si]`` (6, 2). Then the
    heading atan2(v_y, v_x), the turn rate (v_x a_y - v_y a_x) / |v|^2 (0 while
    |v|^2 <= ``tl.est_vvar[si]``) and the offset Rot(theta) r_d of (12). Writes
    ``lw[EPX] ... lw[EOY]``; ``noise`` (T, S, m, 2) as in :func:`measure`.

    Groups: reads tracking; writes tracking.
    """
    for p in range(lo, hi):
        zx = tl.sample_r[si, 0]
        zy = tl.sample_r[si, 1]
        if filt.noisy:
            zx = zx + noise[tr, si, p, 0]
            zy = zy + noise[tr, si, p, 1]
        if si == 0:
            lw[EPX, p] = zx
            lw[EPY, p] = zy
            for r in range(EVX, EAY + 1):
                lw[r, p] = 0.0
        else:
            t = filt.sens_period
            h = 0.5 * t * t
            for r in range(2):  # the two axes: p, v, a in rows EPX + r, EVX + r, EAX + r
                pr = lw[EPX + r, p]
                vr = lw[EVX + r, p]
                ar = lw[EAX + r, p]
                lw[EPX + r, p] = pr + t * vr + h * ar
                lw[EVX + r, p] = vr + t * ar
            ix = zx - lw[EPX, p]
            iy = zy - lw[EPY, p]
            gain = tl.est_gain[si]
            for r in range(6):  # rows EPX ... EAY in the state order [p, v, a]
                lw[EPX + r, p] += gain[r, 0] * ix + gain[r, 1] * iy
        vx = lw[EVX, p]
        vy = lw[EVY, p]
        sp2 = vx * vx + vy * vy
        th = math.atan2(vy, vx)
        om = 0.0
        if sp2 > tl.est_vvar[si]:
            om = (vx * lw[EAY, p] - vy * lw[EAX, p]) / sp2
        c = math.cos(th)
        s = math.sin(th)
        lw[ETH, p] = th
        lw[EOM, p] = om
        lw[EOX, p] = law.alpha * c - law.beta * s
        lw[EOY, p] = law.alpha * s + law.beta * c


@jit(forceinline=True)
def track_samples(lo, hi, k, lw, law, filt, tl, noise, tr):
    """The sensor samples that arrive at step k, each through :func:`track_target`.

    Samples midx[k-1] + 1 ... midx[k] (0 ... midx[0] at k = 0), so that every sample is
    filtered once, whatever the steps, the ticks or the segments of a run.

    Groups: reads tracking; writes tracking.
    """
    first = 0 if k == 0 else tl.midx[k - 1] + 1
    for si in range(first, tl.midx[k] + 1):
        track_target(lo, hi, lw, law, filt, tl, noise, tr, si)


@jit(forceinline=True)
def consensus_q(i, k, b, vdeg, p, w, lw, nx, ny, rates, deg, rx, ry):
    """q_i of (14)-(15) from its parts, as (qx, qy):
    b [r_vobj' - k (r_hat_i - r_vobj)] - k (vdeg r_hat_i - sum_j a_ij r_hat_j), plus
    (M R')_i = deg R_i' - sum_j a_ij R_j' when ``rates`` (the formation moves).

    ``p``: vehicle i's leader row (its own estimates of the virtual target), or -1 for
    a vehicle that does not hear the target; ``b``: the weight of that link; ``vdeg``:
    the weighted in-degree over the vehicles, ``deg`` with the target link; ``nx, ny``:
    the neighbour sums of r_hat_j, m; ``rx, ry``: those of R_j', m/s.
    """
    lx = 0.0
    ly = 0.0
    if p >= 0:
        lx = b * (lw[VOX, p] - k * (w[RHX, i] - lw[ROX, p]))
        ly = b * (lw[VOY, p] - k * (w[RHY, i] - lw[ROY, p]))
    qx = lx - k * (vdeg * w[RHX, i] - nx)
    qy = ly - k * (vdeg * w[RHY, i] - ny)
    if rates:
        qx = qx + deg * w[RDX, i] - rx
        qy = qy + deg * w[RDY, i] - ry
    return qx, qy


@jit(forceinline=True)
def law_rhs(lo, hi, w, lw, law, adj, fm):
    """q_i of M U = q (14)-(15) (docs/paper-notes.md, "The laws (14)-(15)") into ``w[QX], w[QY]``.

    q_i = b_i [r_vobj' - k_i (r_hat_i - r_vobj)] - k_i sum_j a_ij (r_hat_i - r_hat_j)
    + (M R')_i, with the leader's own estimate of the virtual target.

    Groups: reads command, filter; writes law.
    """
    for i in range(lo, hi):
        nx, ny = neighbour_sums(i, w, adj, RHX, RHY)
        rx = 0.0
        ry = 0.0
        if fm.adaptive:
            rx, ry = neighbour_sums(i, w, adj, RDX, RDY)
        w[QX, i], w[QY, i] = consensus_q(
            i, law.gains[i], law.b[i], law.vdeg[i], law.lpos[i], w, lw, nx, ny,
            fm.adaptive, law.deg[i], rx, ry,
        )  # fmt: skip


# -------------------------------------------------------------------- solves
@jit(forceinline=True)
def sampled_solve(lo, hi, w, law, adj):
    """The sampled law u_i^k = (q_i^k + sum_j a_ij u_j^(k-1)) / deg_i into ``w[UNX], w[UNY]``.

    Reads the neighbours' previous inputs ``w[UX], w[UY]``, so it cannot overwrite
    them: :func:`take_sampled` does once every vehicle has its u^k.

    Groups: reads law; writes law.
    """
    for i in range(lo, hi):
        ax, ay = neighbour_sums(i, w, adj, UX, UY)
        w[UNX, i] = (w[QX, i] + ax) / law.deg[i]
        w[UNY, i] = (w[QY, i] + ay) / law.deg[i]


@jit(forceinline=True)
def pack_neighbour_values(lo, hi, w, pk):
    """r_hat_i and u_i^(k-1) of vehicles lo..hi into their row of ``pk`` (N, PACK).

    Groups: reads command, law; writes nothing.
    """
    for i in range(lo, hi):
        pk[i, PK_RHX] = w[RHX, i]
        pk[i, PK_RHY] = w[RHY, i]
        pk[i, PK_UX] = w[UX, i]
        pk[i, PK_UY] = w[UY, i]


@jit(forceinline=True)
def packed_sampled_law(lo, hi, w, lw, law, adj, pk):
    """q_i (:func:`law_rhs`) and the sampled law u_i^k (:func:`sampled_solve`) of a fixed
    circle (no rates), with the neighbour sums read from ``pk``
    (:func:`pack_neighbour_values`): one row per link instead of four.

    The same sums, in the same order, so the same numbers as :func:`law_rhs` then
    :func:`sampled_solve`. Writes ``w[QX], w[QY], w[UNX], w[UNY]``.

    Groups: reads command, filter, law; writes law.
    """
    for i in range(lo, hi):
        nx = 0.0
        ny = 0.0
        ax = 0.0
        ay = 0.0
        for e in range(adj.ptr[i], adj.ptr[i + 1]):
            j = adj.idx[e]
            nx += pk[j, PK_RHX]
            ny += pk[j, PK_RHY]
            ax += pk[j, PK_UX]
            ay += pk[j, PK_UY]
        qx, qy = consensus_q(
            i, law.gains[i], law.b[i], law.vdeg[i], law.lpos[i], w, lw, nx, ny, False,
            law.deg[i], 0.0, 0.0,
        )  # fmt: skip
        w[QX, i] = qx
        w[QY, i] = qy
        w[UNX, i] = (qx + ax) / law.deg[i]
        w[UNY, i] = (qy + ay) / law.deg[i]


@jit(forceinline=True)
def take_sampled(lo, hi, w):
    """u^k replaces u^(k-1): ``w[UX], w[UY]`` from ``w[UNX], w[UNY]``.

    Groups: reads law; writes law.
    """
    for i in range(lo, hi):
        w[UX, i] = w[UNX, i]
        w[UY, i] = w[UNY, i]


@jit(forceinline=True)
def leader_terms(i, ux, uy, lw, law, solver):
    """(ux, uy) + (M^-1 B c)_i, with c_p = r_vobj,p' + k r_vobj,p of leader p (its gain k)
    in ``lw[CX], lw[CY]`` (:func:`leader_estimates`)."""
    for p in range(law.lead.size):
        ux += solver.lead_w[i, p] * lw[CX, p]
        uy += solver.lead_w[i, p] * lw[CY, p]
    return ux, uy


@jit(forceinline=True)
def dense_solve(lo, hi, w, lw, law, fm, solver):
    r"""Rows lo..hi of U = M^-1 q (14)-(15) in closed form into ``w[UX], w[UY]``.

    q = -K M r_hat + B c + M R' with c_p = r_vobj,p' + k_i r_vobj,p on leader p (vehicle
    i), so U = R' - (M^-1 K M) r_hat + (M^-1 B) c, and M^-1 K M = k I for a common gain k
    (:func:`.build.closed_form_inputs`): no neighbour sums and no N x N product. Reads
    ``w[RHX], w[RHY]`` (and ``w[RDX], w[RDY]`` of a moving formation) and the leaders'
    terms ``lw[CX], lw[CY]`` (:func:`leader_terms`).

    Groups: reads command, filter; writes law.
    """
    n = w.shape[1]
    for i in range(lo, hi):
        if solver.common:
            ux = -solver.k * w[RHX, i]
            uy = -solver.k * w[RHY, i]
        else:
            ux = 0.0
            uy = 0.0
            for j in range(n):
                ux -= solver.mkm[i, j] * w[RHX, j]
                uy -= solver.mkm[i, j] * w[RHY, j]
        ux, uy = leader_terms(i, ux, uy, lw, law, solver)
        if fm.adaptive:
            ux += w[RDX, i]
            uy += w[RDY, i]
        w[UX, i] = ux
        w[UY, i] = uy


@jit(forceinline=True)
def fixed_circle_inputs(lo, hi, st, w, lw, law, fm, solver, turn):
    r"""The command of a fixed circle (16) with a common gain k, vehicle by vehicle.

    :func:`virtual_points`, :func:`enclosing_positions`, :func:`dense_solve` and
    :func:`unicycle_inputs` in one loop after the headings (:func:`headings`, ``turn`` as
    there): with R_i fixed and M^-1 K M = k I, vehicle i's
    input U_i = -k r_hat_i + (M^-1 B c)_i needs no other vehicle's state. The same
    expressions in the same order, so the same numbers. Needs the leaders' estimates
    (:func:`leader_estimates`) first.

    Groups: reads heading, filter; writes heading, command, law.
    """
    k = solver.k
    headings(lo, hi, st, w, turn)
    for i in range(lo, hi):
        c = w[C, i]
        s = w[S, i]
        vx = st[i, PX] + law.alpha * c - law.beta * s
        vy = st[i, PY] + law.alpha * s + law.beta * c
        rx = fm.rfx[i]
        ry = fm.rfy[i]
        hx = vx - rx
        hy = vy - ry
        w[VVX, i] = vx
        w[VVY, i] = vy
        w[RX, i] = rx
        w[RY, i] = ry
        w[RHX, i] = hx
        w[RHY, i] = hy
        ux = -k * hx
        uy = -k * hy
        ux, uy = leader_terms(i, ux, uy, lw, law, solver)
        w[UX, i] = ux
        w[UY, i] = uy
        w[V, i], w[OM, i] = unicycle(c, s, ux, uy, law)
    saturate(lo, hi, w, law)


@jit(forceinline=True)
def sparse_solve(w, solver, L, U):
    """U = M^-1 q from P_r M P_c = L U_f: forward then backward substitution (every vehicle).

    Sequential (each row needs the rows before it); uses ``w[SVX], w[SVY]``.

    Groups: reads law; writes law.
    """
    n = solver.perm_r.size
    # y = P_r q: y[perm_r[i]] = q[i]
    for i in range(n):
        w[SVX, solver.perm_r[i]] = w[QX, i]
        w[SVY, solver.perm_r[i]] = w[QY, i]
    for i in range(n):  # unit lower: L y = P_r q
        ax = w[SVX, i]
        ay = w[SVY, i]
        for e in range(L.ptr[i], L.ptr[i + 1]):
            j = L.idx[e]
            if j < i:
                ax -= L.dat[e] * w[SVX, j]
                ay -= L.dat[e] * w[SVY, j]
        w[SVX, i] = ax
        w[SVY, i] = ay
    for i in range(n - 1, -1, -1):  # upper: U z = y
        ax = w[SVX, i]
        ay = w[SVY, i]
        diag = 1.0
        for e in range(U.ptr[i], U.ptr[i + 1]):
            j = U.idx[e]
            if j > i:
                ax -= U.dat[e] * w[SVX, j]
                ay -= U.dat[e] * w[SVY, j]
            elif j == i:
                diag = U.dat[e]
        w[SVX, i] = ax / diag
        w[SVY, i] = ay / diag
    for i in range(n):  # x = P_c z: x[i] = z[perm_c[i]]
        w[UX, i] = w[SVX, solver.perm_c[i]]
        w[UY, i] = w[SVY, solver.perm_c[i]]


# ------------------------------------------------------------ vehicle inputs
@jit(forceinline=True)
def unicycle_inputs(lo, hi, w, law):
    """[v, omega] = B^-1 u (10), then the common saturation scale, into ``w[V], w[OM]``.

    Groups: reads heading, law; writes command.
    """
    for i in range(lo, hi):
        w[V, i], w[OM, i] = unicycle(w[C, i], w[S, i], w[UX, i], w[UY, i], law)
    saturate(lo, hi, w, law)


@jit(forceinline=True)
def unicycle(c, s, ux, uy, law):
    """[v, omega] = B^-1 u (10) of one vehicle, from cos and sin of its heading."""
    # Times 1 / alpha (hoisted out of the loops) rather than over alpha: the division's
    # latency sat on the path of every command.
    om = (c * uy - s * ux) * (1.0 / law.alpha)
    return c * ux + s * uy + law.beta * om, om


@jit(forceinline=True)
def saturate(lo, hi, w, law):
    """The common saturation scale of [v, omega] (``w[V], w[OM]``) under the limits.

    Groups: reads command; writes command.
    """
    # A pass of its own: inside the loop of [v, omega] the compiler computes both
    # quotients of the saturation on every vehicle, saturated or not.
    if law.vmax < math.inf or law.omax < math.inf:
        for i in range(lo, hi):
            v = w[V, i]
            om = w[OM, i]
            scale = 1.0
            if abs(v) > law.vmax:
                scale = min(scale, law.vmax / abs(v))
            if abs(om) > law.omax:
                scale = min(scale, law.omax / abs(om))
            w[V, i] = v * scale
            w[OM, i] = om * scale


@jit(inline="always")
def speed_statistic(lo, hi, st, w, lw, law, adj, fm):
    """Drive (s_i - s_bar_i) / tau of the low-pass speed state, s_i of (25), into ``w[DSPD]``.

    s_i: the mean (or sum) of the in-neighbours' speeds ||u_j|| (or of their speed
    states) and, on a leader, of the virtual target's estimated speed.

    Groups: reads law, filter; writes command.
    """
    for i in range(lo, hi):
        acc = 0.0
        for e in range(adj.ptr[i], adj.ptr[i + 1]):
            j = adj.idx[e]
            if fm.speed_ref:
                acc += st[j, SBAR]  # neighbours' speed states: a speed consensus
            else:
                acc += math.sqrt(w[UX, j] * w[UX, j] + w[UY, j] * w[UY, j])
        p = law.lpos[i]
        if p >= 0:
            acc += law.b[i] * math.sqrt(lw[VOX, p] * lw[VOX, p] + lw[VOY, p] * lw[VOY, p])
        if not fm.speed_sum:
            acc = acc / law.deg[i]
        w[DSPD, i] = (acc - st[i, SBAR]) / fm.tau


# --------------------------------------------------------- state evolution
@jit(forceinline=True)
def derivative(lo, hi, w, lw, law, fm, filter_on, kout):
    """Time derivative of the state under the command in ``w`` (exact mode) into ``kout``.

    ``kout`` (N, NCH): the unicycle (4), the filter (35) on leaders, and the low-pass
    states of (25)-(26) when the formation is speed-adaptive (zero otherwise).

    Groups: reads heading, command, filter; writes nothing.
    """
    for i in range(lo, hi):
        kout[i, PX] = w[V, i] * w[C, i]
        kout[i, PY] = w[V, i] * w[S, i]
        kout[i, TH] = w[OM, i]
        p = law.lpos[i]
        if filter_on and p >= 0:
            kout[i, XCX] = lw[DFX, p]
            kout[i, XCY] = lw[DFY, p]
        else:
            kout[i, XCX] = 0.0
            kout[i, XCY] = 0.0
        if fm.adaptive:
            kout[i, ABAR] = w[DANG, i]
            kout[i, SBAR] = w[DSPD, i]
        else:
            kout[i, ABAR] = 0.0
            kout[i, SBAR] = 0.0


@jit(forceinline=True)
def arc(lo, hi, st, w, dt):
    """Exact arc of (4) over dt with v, omega held (sampled mode).

    The chord has length v dt sin(h)/h along the mid-arc heading theta + h,
    h = omega dt / 2; its direction comes from cos/sin theta (``w[C], w[S]``, current)
    by the angle-sum formulas, so one sine-cosine pair per vehicle is enough.

    Groups: reads heading, command; writes nothing.
    """
    # The half-angles' pairs with no call (the loop vectorises); the rare arcs whose
    # half-angle needs the library's pair (:func:`.trig.sincos`) in a second loop.
    rare = False
    for i in range(lo, hi):
        half = 0.5 * w[OM, i] * dt
        sh, ch, ok = fast_sincos(half)
        if ok:
            arc_move(i, st, w, dt, half, sh, ch)
        rare |= not ok
    if rare:
        for i in range(lo, hi):
            half = 0.5 * w[OM, i] * dt
            sh, ch, ok = fast_sincos(half)
            if not ok:
                sh, ch = library_sincos(half)
                arc_move(i, st, w, dt, half, sh, ch)


@jit(forceinline=True)
def arc_move(i, st, w, dt, half, sh, ch):
    """Vehicle i's arc of :func:`arc`, from its half-angle and that angle's sine and cosine."""
    sinc = sh / half if half != 0.0 else 1.0
    dist = w[V, i] * dt * sinc
    c = w[C, i]
    s = w[S, i]
    st[i, PX] = st[i, PX] + dist * (c * ch - s * sh)
    st[i, PY] = st[i, PY] + dist * (s * ch + c * sh)
    st[i, TH] = st[i, TH] + w[OM, i] * dt


@jit(forceinline=True)
def tick_update(lo, hi, st, w, lw, law, fm, filter_on, period, lp_gain):
    """Discrete update at a tick (sampled mode) from the previous tick's drives.

    The filter's Euler step x_p += T x_p' (35) (``period`` T, s) and the exact
    zero-order hold of the low-pass states, state += ``lp_gain`` * drive with
    lp_gain = tau (1 - exp(-T / tau)).

    Groups: reads command, filter; writes nothing.
    """
    for i in range(lo, hi):
        p = law.lpos[i]
        if filter_on and p >= 0:
            st[i, XCX] += period * lw[DFX, p]
            st[i, XCY] += period * lw[DFY, p]
        if fm.adaptive:
            st[i, ABAR] += lp_gain * w[DANG, i]
            st[i, SBAR] += lp_gain * w[DSPD, i]


@jit(forceinline=True)
def first_bad(lo, hi, st):
    """First vehicle in [lo, hi) whose pose is non-finite or diverged, or -1."""
    for i in range(lo, hi):
        x = st[i, PX]
        y = st[i, PY]
        t = st[i, TH]
        if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(t)):
            return i
        if abs(x) > DIVERGENCE_LIMIT or abs(y) > DIVERGENCE_LIMIT:
            return i
    return -1


# ------------------------------------------------------- records and metrics
@jit(forceinline=True)
def record(lo, hi, tr, j, st, w, lw, law, filter_on, rec):
    """Record the vehicles at record index j: ``rec`` (T, len(VEHICLE_VARS), n_rec, N).

    Every entry of the instant, NaN where a vehicle has no value (a follower's
    measurement, the filter state without the filter): the record is allocated unfilled.

    Groups: reads command, law, filter; writes nothing.
    """
    for i in range(lo, hi):
        rec[tr, REC_X, j, i] = st[i, PX]
        rec[tr, REC_Y, j, i] = st[i, PY]
        rec[tr, REC_THETA, j, i] = st[i, TH]
        rec[tr, REC_V, j, i] = w[V, i]
        rec[tr, REC_OMEGA, j, i] = w[OM, i]
        rec[tr, REC_UX, j, i] = w[UX, i]
        rec[tr, REC_UY, j, i] = w[UY, i]
        rec[tr, REC_XVV, j, i] = w[VVX, i]
        rec[tr, REC_YVV, j, i] = w[VVY, i]
        rec[tr, REC_RX, j, i] = w[RX, i]
        rec[tr, REC_RY, j, i] = w[RY, i]
        p = law.lpos[i]
        mx = math.nan
        my = math.nan
        fx = math.nan
        fy = math.nan
        if p >= 0:
            mx = lw[MX, p]
            my = lw[MY, p]
            if filter_on:
                fx = st[i, XCX]
                fy = st[i, XCY]
        rec[tr, REC_MEAS_X, j, i] = mx
        rec[tr, REC_MEAS_Y, j, i] = my
        rec[tr, REC_FILTER_X, j, i] = fx
        rec[tr, REC_FILTER_Y, j, i] = fy


@jit(forceinline=True)
def record_estimates(tr, j, lw, erec):
    """Record the leaders' estimates at record index j: ``erec`` (T, 4, n_rec, m).

    Groups: reads tracking; writes nothing.
    """
    for p in range(erec.shape[3]):
        erec[tr, EREC_VX, j, p] = lw[EVX, p]
        erec[tr, EREC_VY, j, p] = lw[EVY, p]
        erec[tr, EREC_TH, j, p] = lw[ETH, p]
        erec[tr, EREC_OM, j, p] = lw[EOM, p]


@jit(forceinline=True)
def velocity_errors(tr, k, lw, m, tl, out):
    """In the filter-RMSE window, the leaders' squared velocity-estimate errors into
    ``out.vsq``: the sum over the m leaders of |v_hat_p - r_obj'(t_k)|^2.

    Groups: reads tracking; writes nothing.
    """
    if tl.half[k]:
        row = tl.tgt[2 * k if tl.exact else k]
        acc = 0.0
        for p in range(m):
            dx = lw[EVX, p] - row[TVX]
            dy = lw[EVY, p] - row[TVY]
            acc += dx * dx + dy * dy
        out.vsq[tr] += acc


@jit(forceinline=True)
def objective_errors(lo, hi, st, w, fm, grow, full):
    """C1 error into ``w[E1]``; if ``full``, the bearing phi_i and the C3 error into
    ``w[PHI], w[E3]`` (needed only in the final window and at ensemble steps).

    ``grow`` (5,): the truth-table row of the step (columns ``GRX`` ... ``GTH``).

    Groups: reads command; writes metrics.
    """
    for i in range(lo, hi):
        dx = w[VVX, i] - grow[GVX]
        dy = w[VVY, i] - grow[GVY]
        w[E1, i] = math.sqrt(dx * dx + dy * dy) - fm.radius
        if full:
            w[PHI, i] = math.atan2(dy, dx)
            w[E3, i] = wrap(st[i, TH] - grow[GTH])


@jit(forceinline=True)
def accumulate(lo, hi, tr, k, w, fm, tl, out):
    """C2 error into ``w[E2]`` (needs every bearing; ``fm.succ``: the next vehicle round
    the circle) and, in the final window, the sums of |C1|, |C2|, |C3| into ``out.acc``.

    Groups: reads metrics; writes metrics.
    """
    for i in range(lo, hi):
        sp = wrap(w[PHI, fm.succ[i]] - w[PHI, i] - fm.spacing[i])
        w[E2, i] = sp
        if tl.tail[k]:
            out.acc[tr, 0, i] += abs(w[E1, i])
            out.acc[tr, 1, i] += abs(sp)
            out.acc[tr, 2, i] += abs(w[E3, i])


@jit(forceinline=True)
def full_metrics_step(k, tl, out):
    """Whether step k needs bearings and heading errors (final window, ensemble point)."""
    return tl.tail[k] != 0 or k % out.ens_every == 0


@jit(inline="always")
def team_metrics(tr, k, st, w, law, filter_on, tl, out):
    """The metrics' reductions over vehicles at step k, in vehicle order (thread-count free).

    The last step with some |C1| above the settling threshold, the leaders'
    squared filter errors in the filter-RMSE window, and every ``ens_every``-th step
    the worst vehicle's |C1|, |C2|, |C3|.

    Groups: reads metrics; writes nothing.
    """
    n = w.shape[1]
    for i in range(n):
        if abs(w[E1, i]) > out.settle:
            out.lastbad[tr] = k
            break
    if filter_on and tl.half[k]:
        acc = 0.0
        for p in range(law.lead.size):
            j = law.lead[p]
            dx = st[j, XCX] - tl.truth[k, GRX]
            dy = st[j, XCY] - tl.truth[k, GRY]
            acc += dx * dx + dy * dy
        out.fsq[tr] += acc
    if k % out.ens_every == 0:
        e0 = 0.0
        e1 = 0.0
        e2 = 0.0
        for i in range(n):
            e0 = max(e0, abs(w[E1, i]))
            e1 = max(e1, abs(w[E2, i]))
            e2 = max(e2, abs(w[E3, i]))
        j = k // out.ens_every
        out.ens[tr, 0, j] = e0
        out.ens[tr, 1, j] = e1
        out.ens[tr, 2, j] = e2
