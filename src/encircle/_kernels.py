r"""Compiled (Numba) step kernels of the closed loop; private, imported on first run.

This module is the only implementation of the run's mathematics: the
controller (14)-(15) with its algebraic loop :math:`MU = q`, the unicycle (4)
through (10), the consensus filter (35), the speed-adaptive positions
(25)-(26) with their low-pass states, the exact arcs of the sampled mode and
the on-the-fly C1-C3 metrics. :mod:`encircle.simulate` prepares arrays and
calls the two drivers:

* :func:`run_trials` parallel across trials (small teams, Monte Carlo);
* :func:`run_vehicles` parallel across vehicles within each phase (large teams).

Both drivers call the same per-vehicle phase functions, so the two schedules
compute the same numbers (no reduction over vehicles depends on the thread
count). A step of one trial is four sweeps over the vehicles, each needing
only the previous sweep's values of the in-neighbours:

0. heading cosines and virtual points (6);
1. enclosing positions :math:`R_i, \dot R_i` (16) or (25)-(26), :math:`\hat r_i`,
   and on leaders the filter derivative (35) and the virtual target (12);
2. the right-hand side :math:`q_i` of :math:`MU = q`;
3. the solve (dense :math:`M^{-1}` or sparse triangular factors) in exact
   mode, or :math:`u^k = D^{-1}[q^k + \mathcal{A}_f u^{k-1}]` in sampled mode;
4. :math:`[v, \omega] = B^{-1}u` (10), saturation, speed statistic of (25).

Arrays are indexed ``[trial, row, vehicle]``; row names are the constants below.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numba as nb
import numpy as np
from numba import prange

# Rows of the per-trial vehicle work array W (NW, N).
C, S, VVX, VVY, RX, RY, RDX, RDY, RHX, RHY, DANG = range(11)
QX, QY, UX, UY, UNX, UNY, V, OM, DSPD, TMP0, TMP1, TMP2, SPC = range(11, 24)
NW = 24
# Rows of the per-trial leader work array L (NL, m).
DFX, DFY, ROX, ROY, VOX, VOY, MX, MY = range(8)
NL = 8
# Channels of the state (N, 7).
PX, PY, TH, XCX, XCY, ABAR, SBAR = range(7)
# Columns of the target table: position, velocity, heading, turn rate, the cosine
# and sine of the heading and the offset R(theta_obj) r_d of the virtual target (12)
# (precomputed: the same for every leader, vehicle and trial).
TRX, TRY, TVX, TVY, TTH, TOM, TCS, TSN, TOX, TOY = range(10)
# Columns of the truth table on the step grid: position, virtual target, heading.
GRX, GRY, GVX, GVY, GTH = range(5)
NREC = 15
TWO_PI = 2.0 * math.pi
DIVERGENCE_LIMIT = 1e8


class Model(NamedTuple):
    """Constants of a run (one compiled type for every scenario)."""

    alpha: float
    beta: float
    vmax: float  # inf when unbounded
    omax: float
    kc: float
    radius: float
    kr: float
    tau: float
    settle: float  # |err_radius| threshold of the settling time, m
    adaptive: int
    heading_sum: int
    speed_sum: int
    heading_ref: int
    speed_ref: int
    rate_filtered: int
    filter_on: int
    vel_filter: int
    noisy: int
    dense: int  # exact solve with the dense inverse (else sparse factors)
    gains: np.ndarray  # (N,)
    b: np.ndarray  # (N,) leader mask as floats
    deg: np.ndarray  # (N,) in-degree including the target edge
    vdeg: np.ndarray  # (N,) in-degree among vehicles
    aptr: np.ndarray  # CSR of A_f (int64)
    aidx: np.ndarray
    angles: np.ndarray  # (N,)
    asg: np.ndarray  # (N,) assigned spacing a_{i+1} - a_i
    rfx: np.ndarray  # (N,) fixed positions (16)
    rfy: np.ndarray
    lead: np.ndarray  # (m,) vehicle index of each leader
    lpos: np.ndarray  # (N,) leader position or -1
    fptr: np.ndarray  # CSR of F = I + D + L on the leaders
    fidx: np.ndarray
    fdat: np.ndarray
    gptr: np.ndarray  # CSR of G = I + A on the leaders
    gidx: np.ndarray
    gdat: np.ndarray
    minv: np.ndarray  # (N, N) dense inverse of M, or (0, 0)
    lptr: np.ndarray  # CSR of the unit-lower factor L of P_r M P_c
    lidx: np.ndarray
    ldat: np.ndarray
    uptr: np.ndarray  # CSR of the upper factor U
    uidx: np.ndarray
    udat: np.ndarray
    perm_r: np.ndarray
    perm_c: np.ndarray


class Timeline(NamedTuple):
    """Time-dependent inputs sampled on the run's grids."""

    exact: int  # 1: RK4, 0: sampled controller with arcs
    dt: float
    period: float  # sampled controller period (sampled mode)
    sub: int  # steps per tick (sampled mode)
    lp_gain: float  # exact zero-order-hold gain of the low-pass states per tick
    n_steps: int
    tgt: np.ndarray  # (n_g, 6): half-step grid (exact) or step grid (sampled)
    sample_r: np.ndarray  # (S, 2) target at the sensor instants
    midx: np.ndarray  # (n_steps + 1,) sensor sample held at each step
    truth: np.ndarray  # (n_steps + 1, 5) true target and virtual target per step
    tail: np.ndarray  # (n_steps + 1,) int8: step in the final metric window
    half: np.ndarray  # (n_steps + 1,) int8: step in the filter-RMSE window


class Outputs(NamedTuple):
    """What the drivers write."""

    rec: np.ndarray  # (T, 15, n_rec, N) records, or (T, 15, 0, N)
    every: int  # record every `every`-th step
    metrics: int  # accumulate the summary metrics
    acc: np.ndarray  # (T, 3, N) sums of |err| over the final window
    lastbad: np.ndarray  # (T,) last step with |err_radius| > settle, -1 if none
    fsq: np.ndarray  # (T,) sum of squared filter errors over the second half
    ens: np.ndarray  # (T, 3, n_e) worst-vehicle |err| at every ens_every-th step
    ens_every: int
    fail: np.ndarray  # (T, 2) int64: first bad step (or -1) and vehicle


def _jit(**kw):  # type: ignore[no-untyped-def]
    # The step kernels never allocate, so they run without Numba's reference counts
    # (``_nrt=False``, as in Numba's own unicode and mergesort code): measured, the
    # atomic increments and decrements of every view and inlined call were a tenth of
    # a small-team step. The drivers, which allocate, pass ``_nrt=True``.
    kw.setdefault("_nrt", False)
    return nb.njit(cache=True, nogil=True, error_model="numpy", **kw)


@_jit()
def wrap(a: float) -> float:
    t = a + math.pi
    # Most angles are already in range; fmod is slow and returns t there anyway.
    if t >= 0.0 and t < TWO_PI:
        return t - math.pi
    return t % TWO_PI - math.pi


# ------------------------------------------------------------------ phases
@_jit()
def phase0(lo, hi, st, w, md):  # type: ignore[no-untyped-def]
    """Heading cosines and virtual point (6) of vehicle i."""
    for i in range(lo, hi):
        th = st[i, TH]
        c = math.cos(th)
        s = math.sin(th)
        w[C, i] = c
        w[S, i] = s
        w[VVX, i] = st[i, PX] + md.alpha * c - md.beta * s
        w[VVY, i] = st[i, PY] + md.alpha * s + md.beta * c


@_jit(inline="always")
def phase1(lo, hi, st, w, md, tth, tcs, tsn):  # type: ignore[no-untyped-def]
    """Enclosing position R_i, its rate and r_hat_i = r_vv,i - R_i."""
    for i in range(lo, hi):
        if md.adaptive:
            bi = md.b[i]
            if md.heading_sum:
                acc = 0.0
                for e in range(md.aptr[i], md.aptr[i + 1]):
                    acc += st[md.aidx[e], TH]
                psi = acc + bi * tth
            elif md.heading_ref:
                # Neighbour j's reference heading Theta_j - a_j exp(-k_r s_j): a heading
                # consensus that does not feed the vehicles' own turning back into R.
                ss = 0.0
                cc = 0.0
                for e in range(md.aptr[i], md.aptr[i + 1]):
                    j = md.aidx[e]
                    ref = st[j, ABAR] - md.angles[j] * math.exp(-md.kr * st[j, SBAR])
                    ss += math.sin(ref)
                    cc += math.cos(ref)
                psi = math.atan2(ss + bi * tsn, cc + bi * tcs)
            else:
                ss = 0.0
                cc = 0.0
                for e in range(md.aptr[i], md.aptr[i + 1]):
                    j = md.aidx[e]
                    ss += w[S, j]
                    cc += w[C, j]
                psi = math.atan2(ss + bi * tsn, cc + bi * tcs)
            raw = psi + md.angles[i] * math.exp(-md.kr * st[i, SBAR])
            dang = wrap(raw - st[i, ABAR]) / md.tau
            ca = math.cos(st[i, ABAR])
            sa = math.sin(st[i, ABAR])
            w[DANG, i] = dang
            w[RX, i] = md.radius * ca
            w[RY, i] = md.radius * sa
            if md.rate_filtered:
                g = md.radius * dang
                w[RDX, i] = g * -sa
                w[RDY, i] = g * ca
            else:
                w[RDX, i] = 0.0
                w[RDY, i] = 0.0
        else:
            w[RX, i] = md.rfx[i]
            w[RY, i] = md.rfy[i]
        w[RHX, i] = w[VVX, i] - w[RX, i]
        w[RHY, i] = w[VVY, i] - w[RY, i]


@_jit(inline="always")
def leader_phase(lo, hi, st, lw, md, trow, srow, noise, tr, si):  # type: ignore[no-untyped-def]
    """Leader p: held measurement (32), filter derivative (35), virtual target (12)."""
    # Measurements of every leader are set by `measure` before this phase.
    for p in range(lo, hi):
        i = md.lead[p]
        if md.filter_on:
            gx = 0.0
            gy = 0.0
            for e in range(md.gptr[p], md.gptr[p + 1]):
                q = md.gidx[e]
                gx += md.gdat[e] * lw[MX, q]
                gy += md.gdat[e] * lw[MY, q]
            fx = 0.0
            fy = 0.0
            for e in range(md.fptr[p], md.fptr[p + 1]):
                j = md.lead[md.fidx[e]]
                fx += md.fdat[e] * st[j, XCX]
                fy += md.fdat[e] * st[j, XCY]
            dfx = md.kc * (gx - fx)
            dfy = md.kc * (gy - fy)
            lw[DFX, p] = dfx
            lw[DFY, p] = dfy
            ex = st[i, XCX]
            ey = st[i, XCY]
            if md.vel_filter:
                evx = dfx
                evy = dfy
            else:
                evx = trow[TVX]
                evy = trow[TVY]
        elif md.noisy:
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
        ox = trow[TOX]
        oy = trow[TOY]
        lw[ROX, p] = ex + ox
        lw[ROY, p] = ey + oy
        lw[VOX, p] = evx + trow[TOM] * -oy
        lw[VOY, p] = evy + trow[TOM] * ox


@_jit()
def measure(lo, hi, lw, md, srow, noise, tr, si):  # type: ignore[no-untyped-def]
    """Leader p's held measurement r_obj(t_s) + w_p (32)."""
    for p in range(lo, hi):
        if md.noisy:
            lw[MX, p] = srow[0] + noise[tr, si, p, 0]
            lw[MY, p] = srow[1] + noise[tr, si, p, 1]
        else:
            lw[MX, p] = srow[0]
            lw[MY, p] = srow[1]


@_jit()
def phase2(lo, hi, w, lw, md):  # type: ignore[no-untyped-def]
    """q_i of M U = q (NOTES section 3)."""
    for i in range(lo, hi):
        nx = 0.0
        ny = 0.0
        for e in range(md.aptr[i], md.aptr[i + 1]):
            j = md.aidx[e]
            nx += w[RHX, j]
            ny += w[RHY, j]
        k = md.gains[i]
        p = md.lpos[i]
        lx = 0.0
        ly = 0.0
        if p >= 0:
            bi = md.b[i]
            lx = bi * (lw[VOX, p] - k * (w[RHX, i] - lw[ROX, p]))
            ly = bi * (lw[VOY, p] - k * (w[RHY, i] - lw[ROY, p]))
        qx = lx - k * (md.vdeg[i] * w[RHX, i] - nx)
        qy = ly - k * (md.vdeg[i] * w[RHY, i] - ny)
        if md.adaptive:
            rx = 0.0
            ry = 0.0
            for e in range(md.aptr[i], md.aptr[i + 1]):
                j = md.aidx[e]
                rx += w[RDX, j]
                ry += w[RDY, j]
            qx = qx + md.deg[i] * w[RDX, i] - rx
            qy = qy + md.deg[i] * w[RDY, i] - ry
        w[QX, i] = qx
        w[QY, i] = qy


@_jit()
def sampled_row(lo, hi, w, md):  # type: ignore[no-untyped-def]
    """u_i^k = (q_i + sum_j a_ij u_j^{k-1}) / deg_i into the UN rows."""
    for i in range(lo, hi):
        ax = 0.0
        ay = 0.0
        for e in range(md.aptr[i], md.aptr[i + 1]):
            j = md.aidx[e]
            ax += w[UX, j]
            ay += w[UY, j]
        w[UNX, i] = (w[QX, i] + ax) / md.deg[i]
        w[UNY, i] = (w[QY, i] + ay) / md.deg[i]


@_jit()
def dense_row(lo, hi, w, md):  # type: ignore[no-untyped-def]
    """Row i of U = M^{-1} q."""
    for i in range(lo, hi):
        n = md.minv.shape[0]
        ax = 0.0
        ay = 0.0
        for j in range(n):
            ax += md.minv[i, j] * w[QX, j]
            ay += md.minv[i, j] * w[QY, j]
        w[UX, i] = ax
        w[UY, i] = ay


@_jit()
def sparse_solve(w, md):  # type: ignore[no-untyped-def]
    """U = M^{-1} q from P_r M P_c = L U_f: forward then backward substitution."""
    n = md.perm_r.size
    # y = P_r q: y[perm_r[i]] = q[i]
    for i in range(n):
        w[TMP0, md.perm_r[i]] = w[QX, i]
        w[TMP1, md.perm_r[i]] = w[QY, i]
    for i in range(n):  # unit lower: L y = P_r q
        ax = w[TMP0, i]
        ay = w[TMP1, i]
        for e in range(md.lptr[i], md.lptr[i + 1]):
            j = md.lidx[e]
            if j < i:
                ax -= md.ldat[e] * w[TMP0, j]
                ay -= md.ldat[e] * w[TMP1, j]
        w[TMP0, i] = ax
        w[TMP1, i] = ay
    for i in range(n - 1, -1, -1):  # upper: U z = y
        ax = w[TMP0, i]
        ay = w[TMP1, i]
        diag = 1.0
        for e in range(md.uptr[i], md.uptr[i + 1]):
            j = md.uidx[e]
            if j > i:
                ax -= md.udat[e] * w[TMP0, j]
                ay -= md.udat[e] * w[TMP1, j]
            elif j == i:
                diag = md.udat[e]
        w[TMP0, i] = ax / diag
        w[TMP1, i] = ay / diag
    for i in range(n):  # x = P_c z: x[i] = z[perm_c[i]]
        w[UX, i] = w[TMP0, md.perm_c[i]]
        w[UY, i] = w[TMP1, md.perm_c[i]]


@_jit()
def phase4(lo, hi, w, lw, md):  # type: ignore[no-untyped-def]
    """[v, omega] = B^{-1} u (10), saturation, and the speed statistic of (25)."""
    for i in range(lo, hi):
        c = w[C, i]
        s = w[S, i]
        ux = w[UX, i]
        uy = w[UY, i]
        om = (c * uy - s * ux) / md.alpha
        w[V, i] = c * ux + s * uy + md.beta * om
        w[OM, i] = om
    # A separate pass: inside the loop above the compiler computes both quotients
    # of the saturation on every vehicle, saturated or not.
    if md.vmax < math.inf or md.omax < math.inf:
        for i in range(lo, hi):
            v = w[V, i]
            om = w[OM, i]
            scale = 1.0
            if abs(v) > md.vmax:
                scale = min(scale, md.vmax / abs(v))
            if abs(om) > md.omax:
                scale = min(scale, md.omax / abs(om))
            w[V, i] = v * scale
            w[OM, i] = om * scale


@_jit(inline="always")
def speed_row(lo, hi, st, w, lw, md):  # type: ignore[no-untyped-def]
    """d s_bar_i / dt = (s_i - s_bar_i) / tau with s_i of (25)."""
    for i in range(lo, hi):
        acc = 0.0
        for e in range(md.aptr[i], md.aptr[i + 1]):
            j = md.aidx[e]
            if md.speed_ref:
                acc += st[j, SBAR]  # neighbours' speed states: a speed consensus
            else:
                acc += math.sqrt(w[UX, j] * w[UX, j] + w[UY, j] * w[UY, j])
        p = md.lpos[i]
        if p >= 0:
            acc += md.b[i] * math.sqrt(lw[VOX, p] * lw[VOX, p] + lw[VOY, p] * lw[VOY, p])
        if not md.speed_sum:
            acc = acc / md.deg[i]
        w[DSPD, i] = (acc - st[i, SBAR]) / md.tau


@_jit()
def deriv_row(lo, hi, st, w, lw, md, out):  # type: ignore[no-untyped-def]
    """Time derivative of vehicle i's state (exact mode)."""
    for i in range(lo, hi):
        out[i, PX] = w[V, i] * w[C, i]
        out[i, PY] = w[V, i] * w[S, i]
        out[i, TH] = w[OM, i]
        p = md.lpos[i]
        if md.filter_on and p >= 0:
            out[i, XCX] = lw[DFX, p]
            out[i, XCY] = lw[DFY, p]
        else:
            out[i, XCX] = 0.0
            out[i, XCY] = 0.0
        if md.adaptive:
            out[i, ABAR] = w[DANG, i]
            out[i, SBAR] = w[DSPD, i]
        else:
            out[i, ABAR] = 0.0
            out[i, SBAR] = 0.0


@_jit()
def arc_row(lo, hi, st, w, dt):  # type: ignore[no-untyped-def]
    """Exact arc of (4) over dt with v, omega held.

    The chord has length v dt sin(h)/h along the mid-arc heading theta + h,
    h = omega dt / 2; its direction comes from cos/sin theta (phase 0, current)
    by the angle-sum formulas, so one sine-cosine pair per vehicle is enough.
    """
    for i in range(lo, hi):
        om = w[OM, i]
        half = 0.5 * om * dt
        ch = math.cos(half)
        sh = math.sin(half)
        sinc = sh / half if half != 0.0 else 1.0
        dist = w[V, i] * dt * sinc
        c = w[C, i]
        s = w[S, i]
        st[i, PX] = st[i, PX] + dist * (c * ch - s * sh)
        st[i, PY] = st[i, PY] + dist * (s * ch + c * sh)
        st[i, TH] = st[i, TH] + om * dt


@_jit()
def tick_row(lo, hi, st, w, lw, md, tl):  # type: ignore[no-untyped-def]
    """Discrete update at a tick: Euler filter (35), exact ZOH low-pass states."""
    for i in range(lo, hi):
        p = md.lpos[i]
        if md.filter_on and p >= 0:
            st[i, XCX] += tl.period * lw[DFX, p]
            st[i, XCY] += tl.period * lw[DFY, p]
        if md.adaptive:
            st[i, ABAR] += tl.lp_gain * w[DANG, i]
            st[i, SBAR] += tl.lp_gain * w[DSPD, i]


@_jit()
def bad_row(lo, hi, st):  # type: ignore[no-untyped-def]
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


@_jit()
def record_row(lo, hi, tr, j, st, w, lw, md, rec):  # type: ignore[no-untyped-def]
    """Record vehicle i at record index j (VEHICLE_VARS order)."""
    for i in range(lo, hi):
        rec[tr, 0, j, i] = st[i, PX]
        rec[tr, 1, j, i] = st[i, PY]
        rec[tr, 2, j, i] = st[i, TH]
        rec[tr, 3, j, i] = w[V, i]
        rec[tr, 4, j, i] = w[OM, i]
        rec[tr, 5, j, i] = w[UX, i]
        rec[tr, 6, j, i] = w[UY, i]
        rec[tr, 7, j, i] = w[VVX, i]
        rec[tr, 8, j, i] = w[VVY, i]
        rec[tr, 9, j, i] = w[RX, i]
        rec[tr, 10, j, i] = w[RY, i]
        p = md.lpos[i]
        if p >= 0:
            rec[tr, 11, j, i] = lw[MX, p]
            rec[tr, 12, j, i] = lw[MY, p]
            if md.filter_on:
                rec[tr, 13, j, i] = st[i, XCX]
                rec[tr, 14, j, i] = st[i, XCY]


@_jit()
def error_row(lo, hi, st, w, md, grow, full):  # type: ignore[no-untyped-def]
    """C1 error of vehicle i into TMP0; if ``full``, its bearing phi_i and C3 error
    into TMP1, TMP2 (needed only in the final window and at ensemble steps)."""
    for i in range(lo, hi):
        dx = w[VVX, i] - grow[GVX]
        dy = w[VVY, i] - grow[GVY]
        w[TMP0, i] = math.sqrt(dx * dx + dy * dy) - md.radius
        if full:
            w[TMP1, i] = math.atan2(dy, dx)
            w[TMP2, i] = wrap(st[i, TH] - grow[GTH])


@_jit()
def accumulate_row(lo, hi, tr, k, w, md, tl, out):  # type: ignore[no-untyped-def]
    """C2 error of vehicle i into SPC and the final-window sums of |C1|, |C2|, |C3|."""
    for i in range(lo, hi):
        n = w.shape[1]
        nxt = i + 1 if i + 1 < n else 0
        sp = wrap(w[TMP1, nxt] - w[TMP1, i] - md.asg[i])
        w[SPC, i] = sp
        if tl.tail[k]:
            out.acc[tr, 0, i] += abs(w[TMP0, i])
            out.acc[tr, 1, i] += abs(sp)
            out.acc[tr, 2, i] += abs(w[TMP2, i])


@_jit(inline="always")
def finish_metrics(tr, k, st, w, lw, md, tl, out):  # type: ignore[no-untyped-def]
    """Cross-vehicle parts of the metrics at step k (sequential, thread-count free)."""
    n = w.shape[1]
    for i in range(n):
        if abs(w[TMP0, i]) > md.settle:
            out.lastbad[tr] = k
            break
    if md.filter_on and tl.half[k]:
        acc = 0.0
        for p in range(md.lead.size):
            j = md.lead[p]
            dx = st[j, XCX] - tl.truth[k, GRX]
            dy = st[j, XCY] - tl.truth[k, GRY]
            acc += dx * dx + dy * dy
        out.fsq[tr] += acc
    if k % out.ens_every == 0:
        e0 = 0.0
        e1 = 0.0
        e2 = 0.0
        for i in range(n):
            e0 = max(e0, abs(w[TMP0, i]))
            e1 = max(e1, abs(w[SPC, i]))
            e2 = max(e2, abs(w[TMP2, i]))
        j = k // out.ens_every
        out.ens[tr, 0, j] = e0
        out.ens[tr, 1, j] = e1
        out.ens[tr, 2, j] = e2


# ------------------------------------------------------------ trial schedule
@_jit(inline="always")
def command_all(tr, lo, hi, st, w, lw, md, trow, srow, noise, si, sampled):  # type: ignore[no-untyped-def]
    """Phases 0-4 of one trial with every vehicle (lo, hi = 0, N), sequentially."""
    n = st.shape[0]
    m = md.lead.size
    phase0(0, n, st, w, md)
    measure(0, m, lw, md, srow, noise, tr, si)
    leader_phase(0, m, st, lw, md, trow, srow, noise, tr, si)
    phase1(0, n, st, w, md, trow[TTH], trow[TCS], trow[TSN])
    phase2(0, n, w, lw, md)
    if sampled:
        sampled_row(0, n, w, md)
        for i in range(n):
            w[UX, i] = w[UNX, i]
            w[UY, i] = w[UNY, i]
    elif md.dense:
        dense_row(0, n, w, md)
    else:
        sparse_solve(w, md)
    phase4(0, n, w, lw, md)
    if md.adaptive:
        speed_row(0, n, st, w, lw, md)


@_jit()
def full_metrics_step(k, tl, out):  # type: ignore[no-untyped-def]
    """Whether step k needs bearings and heading errors (final window, ensemble point)."""
    return tl.tail[k] != 0 or k % out.ens_every == 0


@_jit(inline="always")
def observe_all(tr, k, st, w, lw, md, tl, out):  # type: ignore[no-untyped-def]
    """Record and accumulate metrics of one trial at step k (state and command current)."""
    n = st.shape[0]
    if out.rec.shape[2] > 0 and k % out.every == 0:
        record_row(0, n, tr, k // out.every, st, w, lw, md, out.rec)
    if out.metrics:
        full = full_metrics_step(k, tl, out)
        error_row(0, n, st, w, md, tl.truth[k], full)
        if full:
            accumulate_row(0, n, tr, k, w, md, tl, out)
        finish_metrics(tr, k, st, w, lw, md, tl, out)


@_jit()
def rk_stage(lo, hi, w, lw, md, kout, base, tmp, h):  # type: ignore[no-untyped-def]
    """kout = f(stage state) from the command in w; tmp = base + h * kout."""
    deriv_row(lo, hi, base, w, lw, md, kout)
    for i in range(lo, hi):
        for c in range(7):
            tmp[i, c] = base[i, c] + h * kout[i, c]


@_jit(inline="always")
def rk_combine(lo, hi, st, ks, dt):  # type: ignore[no-untyped-def]
    for i in range(lo, hi):
        for c in range(7):
            st[i, c] = st[i, c] + (dt / 6.0) * (
                ks[0, i, c] + 2.0 * ks[1, i, c] + 2.0 * ks[2, i, c] + ks[3, i, c]
            )


@_jit()
def steps_trial(tr, k0, k1, st, w, lw, ks, md, tl, noise, out):  # type: ignore[no-untyped-def]
    """Steps k0 <= k < k1 of one trial; stops at the first bad state."""
    n = st.shape[0]
    dt = tl.dt
    # A runtime flag, not a literal, so that one compiled command serves both modes.
    sampled = tl.exact == 0
    tmp = ks[4]
    for k in range(k0, k1):
        if out.fail[tr, 0] >= 0:
            return
        si = tl.midx[k]
        srow = tl.sample_r[si]
        if tl.exact:
            command_all(tr, 0, n, st, w, lw, md, tl.tgt[2 * k], srow, noise, si, sampled)
            observe_all(tr, k, st, w, lw, md, tl, out)
            if k == tl.n_steps:
                return
            rk_stage(0, n, w, lw, md, ks[0], st, tmp, 0.5 * dt)
            command_all(tr, 0, n, tmp, w, lw, md, tl.tgt[2 * k + 1], srow, noise, si, sampled)
            rk_stage(0, n, w, lw, md, ks[1], st, tmp, 0.5 * dt)
            command_all(tr, 0, n, tmp, w, lw, md, tl.tgt[2 * k + 1], srow, noise, si, sampled)
            rk_stage(0, n, w, lw, md, ks[2], st, tmp, dt)
            command_all(tr, 0, n, tmp, w, lw, md, tl.tgt[2 * k + 2], srow, noise, si, sampled)
            deriv_row(0, n, tmp, w, lw, md, ks[3])
            rk_combine(0, n, st, ks, dt)
        else:
            if k % tl.sub == 0:
                if k > 0:
                    tick_row(0, n, st, w, lw, md, tl)
                command_all(tr, 0, n, st, w, lw, md, tl.tgt[k], srow, noise, si, sampled)
            else:
                phase0(0, n, st, w, md)
            observe_all(tr, k, st, w, lw, md, tl, out)
            if k == tl.n_steps:
                return
            arc_row(0, n, st, w, dt)
        bad = bad_row(0, n, st)
        if bad >= 0:
            out.fail[tr, 0] = k + 1
            out.fail[tr, 1] = bad
            return


@_jit(parallel=True, _nrt=True)
def run_trials(k0, k1, state, work, lwork, kwork, md, tl, noise, out):  # type: ignore[no-untyped-def]
    """Steps k0 <= k < k1 of every trial, in parallel across trials.

    ``state`` (T, N, 7), ``work`` (T, NW, N), ``lwork`` (T, NL, m) and
    ``kwork`` (T, 5, N, 7) persist between calls, so a run may be split in
    segments (progress reports) with identical numbers.
    """
    for t in prange(state.shape[0]):
        tr = np.int64(t)
        steps_trial(tr, k0, k1, state[tr], work[tr], lwork[tr], kwork[tr], md, tl, noise, out)


# ---------------------------------------------------------- vehicle schedule
#: Vehicles per parallel block of the vehicle schedule.
BLOCK = 2048


@_jit(parallel=True, _nrt=True)
def _par(kind, tr, k, st, w, lw, md, tl, trow, srow, noise, si, ks, h, out, flags):  # type: ignore[no-untyped-def]
    """One sweep over the vehicles (parallel across blocks); ``kind`` selects it."""
    n = st.shape[0]
    nb_ = (n + BLOCK - 1) // BLOCK
    for c_ in prange(nb_):
        c = np.int64(c_)
        lo = c * BLOCK
        hi = min(n, lo + BLOCK)
        if kind == 0:
            phase0(lo, hi, st, w, md)
        elif kind == 1:
            phase1(lo, hi, st, w, md, trow[TTH], trow[TCS], trow[TSN])
        elif kind == 2:
            phase2(lo, hi, w, lw, md)
        elif kind == 5:
            dense_row(lo, hi, w, md)
        elif kind == 6:
            phase4(lo, hi, w, lw, md)
        elif kind == 7:
            speed_row(lo, hi, st, w, lw, md)
        elif kind == 8:
            rk_stage(lo, hi, w, lw, md, ks[np.int64(h[1])], ks[5], ks[4], h[0])
        elif kind == 9:
            rk_combine(lo, hi, st, ks, h[0])
            flags[c] = bad_row(lo, hi, st)
        elif kind == 10:
            arc_row(lo, hi, st, w, h[0])
            flags[c] = bad_row(lo, hi, st)
        elif kind == 12:
            record_row(lo, hi, tr, k // out.every, st, w, lw, md, out.rec)
        elif kind == 13:
            error_row(lo, hi, st, w, md, tl.truth[k], h[2] != 0.0)
        elif kind == 14:
            accumulate_row(lo, hi, tr, k, w, md, tl, out)
        # Fused sweeps of a sampled tick: each pair below only reads the vehicle's
        # own values of the sweep before, so fusing them changes no number.
        elif kind == 15:
            if h[3] != 0.0:
                tick_row(lo, hi, st, w, lw, md, tl)
            phase0(lo, hi, st, w, md)
            if not md.adaptive:
                phase1(lo, hi, st, w, md, trow[TTH], trow[TCS], trow[TSN])
        elif kind == 16:
            phase2(lo, hi, w, lw, md)
            sampled_row(lo, hi, w, md)
        elif kind == 17:
            for i in range(lo, hi):
                w[UX, i] = w[UNX, i]
                w[UY, i] = w[UNY, i]
            phase4(lo, hi, w, lw, md)
            if out.metrics:
                error_row(lo, hi, st, w, md, tl.truth[k], h[2] != 0.0)


@_jit()
def _command_vehicles(tr, k, st, w, lw, md, tl, trow, srow, noise, si, ks, h, out, flags):  # type: ignore[no-untyped-def]
    """Phases 0-4 of an exact-mode stage (a sampled tick fuses them in run_vehicles)."""
    m = md.lead.size
    _par(0, tr, k, st, w, lw, md, tl, trow, srow, noise, si, ks, h, out, flags)
    measure(0, m, lw, md, srow, noise, tr, si)
    leader_phase(0, m, st, lw, md, trow, srow, noise, tr, si)
    _par(1, tr, k, st, w, lw, md, tl, trow, srow, noise, si, ks, h, out, flags)
    _par(2, tr, k, st, w, lw, md, tl, trow, srow, noise, si, ks, h, out, flags)
    if md.dense:
        _par(5, tr, k, st, w, lw, md, tl, trow, srow, noise, si, ks, h, out, flags)
    else:
        sparse_solve(w, md)
    _par(6, tr, k, st, w, lw, md, tl, trow, srow, noise, si, ks, h, out, flags)
    if md.adaptive:
        _par(7, tr, k, st, w, lw, md, tl, trow, srow, noise, si, ks, h, out, flags)


@_jit()
def _observe_vehicles(tr, k, st, w, lw, md, tl, trow, srow, noise, si, ks, h, out, flags, done):  # type: ignore[no-untyped-def]
    """Record and metrics at step k; ``done``: sweep 17 already wrote the C1-C3 errors."""
    if out.rec.shape[2] > 0 and k % out.every == 0:
        _par(12, tr, k, st, w, lw, md, tl, trow, srow, noise, si, ks, h, out, flags)
    if out.metrics:
        full = full_metrics_step(k, tl, out)
        h[2] = 1.0 if full else 0.0
        if not done:
            _par(13, tr, k, st, w, lw, md, tl, trow, srow, noise, si, ks, h, out, flags)
        if full:
            _par(14, tr, k, st, w, lw, md, tl, trow, srow, noise, si, ks, h, out, flags)
        finish_metrics(tr, k, st, w, lw, md, tl, out)


@_jit(_nrt=True)
def run_vehicles(k0, k1, state, work, lwork, kwork, md, tl, noise, out):  # type: ignore[no-untyped-def]
    """Steps k0 <= k < k1, trial after trial, each sweep parallel across vehicle blocks.

    ``kwork`` is (T, 6, N, 7) here: four stage slopes, the stage state and the
    step's start state.
    """
    n = state.shape[1]
    flags = np.full((n + BLOCK - 1) // BLOCK, -1, dtype=np.int64)
    dt = tl.dt
    h = np.zeros(4)  # stage step, stage index, full-metrics flag, tick-update flag
    for tr in range(state.shape[0]):
        st = state[tr]
        w = work[tr]
        lw = lwork[tr]
        ks = kwork[tr]
        for k in range(k0, k1):
            if out.fail[tr, 0] >= 0:
                break
            si = tl.midx[k]
            srow = tl.sample_r[si]
            flags[:] = -1
            if tl.exact:
                a = (tr, k)
                trow = tl.tgt[2 * k]
                _command_vehicles(*a, st, w, lw, md, tl, trow, srow, noise, si, ks, h, out, flags)
                _observe_vehicles(
                    *a, st, w, lw, md, tl, trow, srow, noise, si, ks, h, out, flags, False
                )
                if k == tl.n_steps:
                    break
                ks[5, :, :] = st
                for stage in range(4):
                    h[0] = 0.5 * dt if stage < 2 else dt
                    h[1] = stage
                    _par(8, *a, ks[4], w, lw, md, tl, trow, srow, noise, si, ks, h, out, flags)
                    if stage < 3:
                        trow = tl.tgt[2 * k + 1] if stage < 2 else tl.tgt[2 * k + 2]
                        _command_vehicles(
                            *a, ks[4], w, lw, md, tl, trow, srow, noise, si, ks, h, out, flags
                        )
                h[0] = dt
                _par(9, *a, st, w, lw, md, tl, trow, srow, noise, si, ks, h, out, flags)
            else:
                # A sampled step in four sweeps over the vehicles (the order of
                # _command_vehicles, with independent sweeps fused).
                trow = tl.tgt[k]
                a = (tr, k)
                h[2] = 1.0 if full_metrics_step(k, tl, out) else 0.0
                tick = k % tl.sub == 0
                if tick:
                    h[3] = 1.0 if k > 0 else 0.0
                    _par(15, *a, st, w, lw, md, tl, trow, srow, noise, si, ks, h, out, flags)
                    m = md.lead.size
                    measure(0, m, lw, md, srow, noise, tr, si)
                    leader_phase(0, m, st, lw, md, trow, srow, noise, tr, si)
                    if md.adaptive:
                        _par(1, *a, st, w, lw, md, tl, trow, srow, noise, si, ks, h, out, flags)
                    _par(16, *a, st, w, lw, md, tl, trow, srow, noise, si, ks, h, out, flags)
                    _par(17, *a, st, w, lw, md, tl, trow, srow, noise, si, ks, h, out, flags)
                    if md.adaptive:
                        _par(7, *a, st, w, lw, md, tl, trow, srow, noise, si, ks, h, out, flags)
                else:
                    _par(0, *a, st, w, lw, md, tl, trow, srow, noise, si, ks, h, out, flags)
                _observe_vehicles(
                    *a, st, w, lw, md, tl, trow, srow, noise, si, ks, h, out, flags, tick
                )
                if k == tl.n_steps:
                    break
                h[0] = dt
                _par(10, *a, st, w, lw, md, tl, trow, srow, noise, si, ks, h, out, flags)
            for c in range(flags.size):
                if flags[c] >= 0:
                    out.fail[tr, 0] = k + 1
                    out.fail[tr, 1] = flags[c]
                    break


@_jit(_nrt=True)
def topological_order(n, ptr, idx):  # type: ignore[no-untyped-def]
    """Kahn's order of the vehicles (each after all its in-neighbours); shorter if cyclic."""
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
