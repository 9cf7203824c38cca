r"""The safety phases of the step: the barrier filter of the inputs and the body metrics.

Both schedules call these functions with the same arguments and types. The filter
with every half-plane (:func:`_filter_all`) is compiled once and called, not inlined
(it is the only phase with a QP, and a copy per schedule, mode and flag would multiply
the compile time); the small phases (the filter's usual case, the body metrics, the
deadlock counters and the escape update) are inlined, which saves a call that copies
their arguments.

The filter (:func:`filter_inputs`) runs after the law's solve and before
:func:`.phases.unicycle_inputs`: vehicle i keeps its nominal input
:math:`u_{nom,i}` (``w[UX], w[UY]``) if it satisfies every half-plane, else
replaces it by the exact minimiser of :math:`\|u - u_{nom,i}\|^2` over

* :math:`2 (p_i - p_j)^T u \ge -\tfrac{\gamma}{2} h_{ij}` for every vehicle j whose
  virtual point is within the sensing radius (its share of the pair condition,
  :func:`encircle.safety.pair_halfplane`),
* :math:`2 (p_i - r_{obj})^T u \ge 2 (p_i - r_{obj})^T \dot r_{obj} - \gamma h_{i0}` for
  the true target (:func:`encircle.safety.target_halfplane`),
* one half-plane per obstacle and the speed limits (:func:`encircle.safety.speed_halfplanes`),

solved by :func:`encircle.safety.solve_qp2_compiled`. No vehicle reads another's
input, so the vehicles of a team can be filtered in any order or in parallel.

Neighbours are found by a loop over every other vehicle (small teams), or by a
cell list (:attr:`.structures.Safety.grid`): the points are binned into square
cells of side the sensing radius, the occupied cells hashed into a table of at
least 2N buckets filled by a counting sort (:func:`bin_points`), so each point is
compared with the points of its 3 x 3 block of cells only and the cost stays linear
in N. Both give the sensed vehicles in increasing index (the cell list sorts the few
it collects), so the half-planes (and the numbers) do not depend on which is used.

:func:`filter_inputs` is inlined: it settles the usual case of a small team (no two
points within the sensing radius, no speed limits, no escape, every nominal input
inside its target and obstacle half-planes) without a call, and calls
:func:`_filter_all`, the filter with every half-plane, for the rest.
"""

from __future__ import annotations

import math

from ..safety import (
    INFEASIBLE,
    UNCHANGED,
    escape_update,
    obstacle_halfplane,
    pair_halfplane,
    roundabout_input,
    solve_qp2_compiled,
    speed_halfplanes,
    target_halfplane,
)
from ._jit import jit
from .structures import (
    E1,
    ESC,
    GRX,
    GRY,
    NOMX,
    NOMY,
    PX,
    PY,
    SST,
    STL,
    TH,
    TRX,
    TRY,
    TVX,
    TVY,
    UX,
    UY,
    VVX,
    VVY,
)

__all__ = [
    "bin_points",
    "count_infeasible",
    "deadlocks",
    "escape_step",
    "filter_inputs",
    "separations",
]

# The half-plane builders of encircle.safety, compiled into the phases below.
_pair = jit(forceinline=True)(pair_halfplane)
_target = jit(forceinline=True)(target_halfplane)
_obstacle = jit(forceinline=True)(obstacle_halfplane)
_speed = jit(forceinline=True)(speed_halfplanes)
_roundabout = jit(forceinline=True)(roundabout_input)
_escape = jit(forceinline=True)(escape_update)

# Multipliers of the cell hash (large primes: neighbouring cells land in different buckets).
_HX = 73856093
_HY = 19349663


@jit(forceinline=True)
def _bucket(gx, gy, mask):
    """Hash bucket of cell (gx, gy)."""
    return ((gx * _HX) ^ (gy * _HY)) & mask


@jit(forceinline=True)
def _block_cell(i, ox, oy, cx, cy, start, mask):
    """The cell (gx, gy) at offset (ox, oy) from vehicle i's and the range [e0, e1) of
    ``order`` holding its bucket's points (other cells' points may share the bucket)."""
    gx = cx[i] + ox
    gy = cy[i] + oy
    g = _bucket(gx, gy, mask)
    return gx, gy, start[g], start[g + 1]


@jit()
def bin_points(xs, ys, cell, cx, cy, start, fill, order):
    """Bin the points (xs[i], ys[i]) into cells of side ``cell`` (m) by a counting sort.

    Writes the cell coordinates ``cx, cy`` (N,) (from the lowest point, so they are
    non-negative), ``start`` (H + 1,): the points of bucket g are
    ``order[start[g]:start[g + 1]]``, in increasing index. H, a power of two of at
    least 2N, is ``fill.size``.
    """
    n = xs.size
    size = fill.size
    mask = size - 1
    xmin = xs[0]
    ymin = ys[0]
    for i in range(1, n):
        xmin = min(xmin, xs[i])
        ymin = min(ymin, ys[i])
    for g in range(size + 1):
        start[g] = 0
    for i in range(n):
        cx[i] = math.floor((xs[i] - xmin) / cell)
        cy[i] = math.floor((ys[i] - ymin) / cell)
        start[_bucket(cx[i], cy[i], mask) + 1] += 1
    for g in range(size):
        start[g + 1] += start[g]
        fill[g] = start[g]
    for i in range(n):
        g = _bucket(cx[i], cy[i], mask)
        order[fill[g]] = i
        fill[g] += 1


@jit(forceinline=True)
def _pair_key(i, j, n, hits, count):
    """Insert the pair i < j into the open-addressing set ``hits``; 1 if it is new, else 0.

    ``count``: the pairs counted so far. Once it reaches half the set's size, every
    further pair counts as new without a probe (the count is then an upper bound):
    a fuller set would make each probe walk long runs of taken slots, and a team
    packed so tightly that its bodies overlap by the thousand would spend its run
    there.
    """
    size = hits.size
    if 2 * count >= size:
        return 1
    key = i * n + j
    g = (key * _HX) & (size - 1)
    for _ in range(size):
        if hits[g] == key:
            return 0
        if hits[g] < 0:
            hits[g] = key
            return 1
        g = (g + 1) & (size - 1)
    return 1


@jit(forceinline=True)
def _close_pair(tr, i, j, st, sf, out, best):
    """The squared body distance of i and j; an overlap (< (2 rho)^2) enters the set."""
    dx = st[i, PX] - st[j, PX]
    dy = st[i, PY] - st[j, PY]
    d2 = dx * dx + dy * dy
    if d2 < sf.coll2:
        out.ncoll[tr] += _pair_key(min(i, j), max(i, j), st.shape[0], out.hits[tr], out.ncoll[tr])
    return min(best, d2)


@jit(forceinline=True)
def separations(tr, st, grow, sf, cx, cy, start, fill, order, out):
    """The body metrics at one step: smallest squared body-centre distance (``out.sep``),
    to the target (``out.tdist``), and the overlapping pairs (``out.hits``, ``out.ncoll``).

    Body centres are the vehicles' positions (x, y). With the cell list only pairs
    within the sensing radius are visited: a smallest separation above it is then
    kept as the sensing radius. ``grow``: the truth-table row of the step.
    """
    n = st.shape[0]
    best = out.sep[tr]
    if sf.grid:
        bin_points(st[:, PX], st[:, PY], sf.cell, cx, cy, start, fill, order)
        best = min(best, sf.cell * sf.cell)
        mask = fill.size - 1
        for i in range(n):
            for ox in range(-1, 2):
                for oy in range(-1, 2):
                    gx, gy, e0, e1 = _block_cell(i, ox, oy, cx, cy, start, mask)
                    for e in range(e0, e1):
                        j = order[e]
                        if j > i and cx[j] == gx and cy[j] == gy:
                            best = _close_pair(tr, i, j, st, sf, out, best)
    else:
        for i in range(n):
            for j in range(i + 1, n):
                best = _close_pair(tr, i, j, st, sf, out, best)
    out.sep[tr] = best
    t2 = out.tdist[tr]
    for i in range(n):
        dx = st[i, PX] - grow[GRX]
        dy = st[i, PY] - grow[GRY]
        t2 = min(t2, dx * dx + dy * dy)
    out.tdist[tr] = t2


@jit(forceinline=True)
def _sensed(i, j, w, sf, a, b, k):
    """Vehicle i's share of the pair condition with j, if j is within the sensing radius."""
    dx = w[VVX, i] - w[VVX, j]
    dy = w[VVY, i] - w[VVY, j]
    if dx * dx + dy * dy <= sf.sensing2:
        a[k, 0], a[k, 1], b[k] = _pair(
            w[VVX, i], w[VVY, i], w[VVX, j], w[VVY, j], sf.d_pair, sf.gamma
        )
        return k + 1
    return k


@jit(forceinline=True)
def _apart(w, n, sensing2):
    """True if no two of the n virtual points are within the sensing radius (then no
    vehicle has a pair half-plane): one test per pair, the first close pair ends it."""
    for i in range(n):
        for j in range(i + 1, n):
            dx = w[VVX, i] - w[VVX, j]
            dy = w[VVY, i] - w[VVY, j]
            if dx * dx + dy * dy <= sensing2:
                return False
    return True


@jit(forceinline=True)
def _grid_sensed(i, w, sf, a, b, cx, cy, start, order, mask, cap):
    """Vehicle i's pair half-planes from the cell list, in increasing index of the other
    vehicle, into rows 0, 1, ... of ``a, b``; returns how many, or -1 if more than
    ``cap`` vehicles are sensed.

    One pass over the 3 x 3 block of cells collects the sensed vehicles (their indices
    held in ``b`` meanwhile), an insertion sort puts them in increasing index (a vehicle
    senses a handful), and the half-planes are written in that order: the rows of the
    plain loop over every vehicle.
    """
    k = 0
    for ox in range(-1, 2):
        for oy in range(-1, 2):
            gx, gy, e0, e1 = _block_cell(i, ox, oy, cx, cy, start, mask)
            for e in range(e0, e1):
                j = order[e]
                if j != i and cx[j] == gx and cy[j] == gy:
                    dx = w[VVX, i] - w[VVX, j]
                    dy = w[VVY, i] - w[VVY, j]
                    if dx * dx + dy * dy <= sf.sensing2:
                        if k == cap:
                            return -1
                        b[k] = j
                        k += 1
    for r in range(1, k):
        v = b[r]
        q = r - 1
        while q >= 0 and b[q] > v:
            b[q + 1] = b[q]
            q -= 1
        b[q + 1] = v
    for r in range(k):
        j = int(b[r])
        a[r, 0], a[r, 1], b[r] = _pair(
            w[VVX, i], w[VVY, i], w[VVX, j], w[VVY, j], sf.d_pair, sf.gamma
        )
    return k


@jit(forceinline=True)
def _merge_sensed(i, n, w, sf, a, b, cx, cy, start, order, mask, cap):
    """The first ``cap`` sensed vehicles of the 3 x 3 block by increasing index (a merge
    on the next smallest index; for a team packed beyond the bound of ``build.scratch``)."""
    k = 0
    last = -1
    while True:
        nxt = n
        for ox in range(-1, 2):
            for oy in range(-1, 2):
                gx, gy, e0, e1 = _block_cell(i, ox, oy, cx, cy, start, mask)
                for e in range(e0, e1):
                    j = order[e]
                    if j > last and j < nxt and cx[j] == gx and cy[j] == gy:
                        nxt = j
                        break
        if nxt == n:
            break
        if nxt != i and k < cap:
            k = _sensed(i, nxt, w, sf, a, b, k)
        last = nxt
    return k


@jit()
def _filter_all(lo, hi, st, w, alpha, beta, sf, a, b, cx, cy, start, order, trow, apart):
    """:func:`filter_inputs` of the vehicles lo <= i < hi, every half-plane assembled;
    ``apart``: :func:`_apart` of the virtual points (False with the cell list)."""
    n = st.shape[0]
    mask = start.size - 2
    # Rows left for the sensed vehicles after the target, obstacles and speed limits
    # (build.scratch sizes them by a packing bound that a safe team never exceeds).
    cap = a.shape[1] - 5 - sf.obs.shape[0]
    for i in range(lo, hi):
        ai = a[i]
        bi = b[i]
        w[NOMX, i] = w[UX, i]
        w[NOMY, i] = w[UY, i]
        if sf.escape and w[ESC, i] != 0.0:
            w[UX, i], w[UY, i] = _roundabout(
                w[VVX, i], w[VVY, i], trow[TRX], trow[TRY], trow[TVX], trow[TVY], w[UX, i], w[UY, i]
            )
        k = 0
        if sf.grid:
            k = _grid_sensed(i, w, sf, ai, bi, cx, cy, start, order, mask, cap)
            if k < 0:
                k = _merge_sensed(i, n, w, sf, ai, bi, cx, cy, start, order, mask, cap)
        elif not apart:
            for j in range(n):
                if j != i and k < cap:
                    k = _sensed(i, j, w, sf, ai, bi, k)
        ai[k, 0], ai[k, 1], bi[k] = _target(
            w[VVX, i], w[VVY, i], trow[TRX], trow[TRY], trow[TVX], trow[TVY], sf.d_target, sf.gamma
        )
        k += 1
        for o in range(sf.obs.shape[0]):
            ai[k, 0], ai[k, 1], bi[k] = _obstacle(
                w[VVX, i], w[VVY, i], sf.obs[o, 0], sf.obs[o, 1], sf.obs[o, 2], 0.0, sf.gamma
            )
            k += 1
        if sf.vcap < math.inf or sf.wcap < math.inf:
            # (Without limits the function writes nothing: skip its cosine and sine.)
            k = _speed(st[i, TH], alpha, beta, sf.vcap, sf.wcap, ai, bi, k)
        # The first test of solve_qp2, here: a nominal input that satisfies every
        # half-plane (the usual case) is returned unchanged without the call.
        ux = w[UX, i]
        uy = w[UY, i]
        inside = True
        for r in range(k):
            if ai[r, 0] * ux + ai[r, 1] * uy < bi[r]:
                inside = False
                break
        if inside:
            w[SST, i] = UNCHANGED
            continue
        ux, uy, status = solve_qp2_compiled(w[UX : UY + 1, i], ai, bi, k)
        w[UX, i] = ux
        w[UY, i] = uy
        w[SST, i] = status


@jit(forceinline=True)
def _kept(i, w, sf, trow):
    """Whether vehicle i's nominal input satisfies its target and obstacle half-planes
    (the same numbers and the same exact test as :func:`_filter_all`)."""
    ux = w[UX, i]
    uy = w[UY, i]
    ax, ay, bt = _target(
        w[VVX, i], w[VVY, i], trow[TRX], trow[TRY], trow[TVX], trow[TVY], sf.d_target, sf.gamma
    )
    if ax * ux + ay * uy < bt:
        return False
    for o in range(sf.obs.shape[0]):
        ax, ay, bt = _obstacle(
            w[VVX, i], w[VVY, i], sf.obs[o, 0], sf.obs[o, 1], sf.obs[o, 2], 0.0, sf.gamma
        )
        if ax * ux + ay * uy < bt:
            return False
    return True


@jit(forceinline=True)
def filter_inputs(lo, hi, st, w, alpha, beta, sf, a, b, cx, cy, start, order, trow):
    """The filtered inputs of the vehicles lo <= i < hi into ``w[UX], w[UY]``, status ``w[SST]``.

    Reads every vehicle's virtual point ``w[VVX], w[VVY]`` (binned by
    :func:`bin_points` into ``cx, cy, start, order`` when ``sf.grid``) and the target
    row ``trow`` (its true position and velocity: the proximity sensor); ``alpha, beta``
    the offset r_d (the speed limits' half-planes; scalars, not the law's group, which a
    call would copy); ``a`` (N, m_max, 2) and ``b`` (N, m_max) hold each vehicle's
    half-planes. The nominal input is kept in ``w[NOMX], w[NOMY]``; a vehicle escaping a
    deadlock (``w[ESC]``, with ``sf.escape``) is filtered from
    :func:`encircle.safety.roundabout_input` of it.

    Inlined into the command, it first settles the usual case without a call: a small
    team (the loop over every vehicle) of which no two points are within the sensing
    radius has no pair half-plane, so without speed limits and escapes a vehicle whose
    nominal input satisfies its target and obstacle half-planes keeps it (``UNCHANGED``),
    exactly what :func:`_filter_all` returns; from the first vehicle that does not,
    :func:`_filter_all` (a call) filters the rest.

    Groups: reads command, law, safety; writes law, safety.
    """
    # Once per call: it is every vehicle's test, and _filter_all's.
    apart = False
    if not sf.grid:
        apart = _apart(w, st.shape[0], sf.sensing2)
    first = lo
    if apart and not (sf.vcap < math.inf or sf.wcap < math.inf):
        while first < hi:
            if (sf.escape and w[ESC, first] != 0.0) or not _kept(first, w, sf, trow):
                break
            w[NOMX, first] = w[UX, first]
            w[NOMY, first] = w[UY, first]
            w[SST, first] = UNCHANGED
            first += 1
    if first < hi:
        _filter_all(first, hi, st, w, alpha, beta, sf, a, b, cx, cy, start, order, trow, apart)


@jit(forceinline=True)
def escape_step(lo, hi, w, sf, trow):
    """The deadlock escape's update of vehicles lo <= i < hi after a command (once a step,
    or a tick; :func:`encircle.safety.escape_update`); returns how many vehicles started
    or ended an escape. Reads the nominal, filtered input and status the filter left in
    ``w`` and the target row ``trow``; writes ``w[STL], w[ESC]``.

    Groups: reads command, law, safety; writes safety.
    """
    changed = 0
    if not sf.escape:
        return changed
    for i in range(lo, hi):
        count, esc = _escape(
            int(w[STL, i]), int(w[ESC, i]), int(w[SST, i]), (w[VVX, i], w[VVY, i]),
            (trow[TRX], trow[TRY], trow[TVX], trow[TVY]), (w[NOMX, i], w[NOMY, i]),
            (w[UX, i], w[UY, i]), sf.stall_speed, sf.demand, sf.escape_steps,
        )  # fmt: skip
        if esc != int(w[ESC, i]):
            changed += 1
        w[STL, i] = count
        w[ESC, i] = esc
    return changed


@jit(forceinline=True)
def count_infeasible(tr, w, out):
    """Add the vehicles whose last solve was infeasible to ``out.infeas[tr]``.

    Groups: reads safety; writes nothing.
    """
    c = 0
    for i in range(w.shape[1]):
        if w[SST, i] == INFEASIBLE:
            c += 1
    out.infeas[tr] += c


@jit(forceinline=True)
def deadlocks(tr, w, sf, trow, out):
    r"""Stall counters of the vehicles at one step, and the deadlocks they reach.

    Vehicle i stalls while the filter changed its input (``w[SST]``), its C1 error
    (``w[E1]``) exceeds ``sf.stall_error`` and
    :math:`\|u_i - \dot r_{obj}\| \le` ``sf.stall_speed`` (``trow``: the target row);
    a vehicle that stalls for ``sf.stall_steps`` consecutive steps counts once in
    ``out.dead[tr]`` (the test of :func:`encircle.safety.detect_deadlock` over a
    sliding window, on the fly).

    Groups: reads law, metrics, safety; writes nothing.
    """
    for i in range(w.shape[1]):
        dx = w[UX, i] - trow[TVX]
        dy = w[UY, i] - trow[TVY]
        held = w[SST, i] != UNCHANGED
        if held and abs(w[E1, i]) > sf.stall_error and dx * dx + dy * dy <= sf.stall_speed**2:
            out.stall[tr, i] += 1
            if out.stall[tr, i] == sf.stall_steps:
                out.dead[tr] += 1
        else:
            out.stall[tr, i] = 0
