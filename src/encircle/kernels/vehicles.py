r"""The vehicle schedule: trial after trial, each phase a parallel sweep over vehicle blocks.

For large teams. A sweep runs one phase of :mod:`.phases` (or a few fused ones) on
blocks of :data:`~.structures.BLOCK` vehicles in parallel; consecutive sweeps are
separated by the parallel loop's end, so a phase may read any vehicle's values of
the sweeps before it. The leaders' phases (measurements, filter) and the sparse
solve run sequentially between sweeps. The exact step is classical RK4 (:mod:`.rk4`)
with one copy of the command for its four stages, as in :mod:`.trials`.

A sampled tick fuses its sweeps where each only reads the vehicle's own values of
the sweep before (so fusing changes no number): four sweeps instead of nine (tick
update, virtual points and fixed enclosing positions; q and the sampled law; u^k,
[v, omega] and the C1-C3 errors; the arcs), six instead of ten with the
speed-adaptive formation, whose enclosing positions and speed statistic read the
neighbours' values of the sweep before. A changing team (:mod:`.teams`) runs its
own sweeps (:func:`changing_sweeps`) in place of the estimates, q and the solve.

Arrays as in :mod:`.trials`; a sweep's arguments are those of the phases it runs
(:mod:`.phases`), and ``flags`` (n_blocks,) int64 receives each block's first bad
vehicle (or -1).
"""

from __future__ import annotations

import numba as nb
import numpy as np

from . import teams as chg
from ._jit import jit
from .barrier import (
    bin_points,
    count_infeasible,
    deadlocks,
    escape_step,
    filter_inputs,
    separations,
)
from .iterative import KST_FAILED, KST_VEHICLE, iterative_solve
from .phases import (
    accumulate,
    arc,
    dense_solve,
    derivative,
    enclosing_positions,
    first_bad,
    full_metrics_step,
    law_rhs,
    leader_estimates,
    measure,
    objective_errors,
    pack_neighbour_values,
    packed_sampled_law,
    record,
    record_estimates,
    sampled_solve,
    sparse_solve,
    speed_statistic,
    take_sampled,
    team_metrics,
    tick_update,
    unicycle_inputs,
    velocity_errors,
    virtual_points,
)
from .rk4 import A_SUB, C_HALF, STAGES, combine, stage
from .structures import (
    BLOCK,
    DSTEP,
    DTH,
    HEAD_PLAIN,
    HEAD_TURN,
    NOMX,
    NOMY,
    TCS,
    TH,
    TSN,
    TTH,
    UX,
    UY,
    VVX,
    VVY,
)
from .trials import first_turn, step_start, trial_scratch

__all__ = ["run_vehicles"]

# Numba's threading layer must be up before a kernel of this module is loaded from the
# cache. A kernel compiled in a process that loaded its parallel sweeps from the cache
# (a new feature combination, compiled after an earlier run) is cached without the hook
# that starts the layer (a Numba bug), so a later process that loaded only that kernel
# would call the layer's entry points at address 0 and crash. get_num_threads starts it.
nb.get_num_threads()


@jit()
def n_blocks(n):
    """Blocks of BLOCK vehicles covering N vehicles."""
    return (n + BLOCK - 1) // BLOCK


@jit()
def first_flag(flags):
    """The first bad vehicle of the lowest block that has one, or -1."""
    for c in range(flags.size):
        if flags[c] >= 0:
            return flags[c]
    return -1


# ------------------------------------------------------------------ sweeps
# Each sweep: for every block [lo, hi) in parallel, the phases named. The prange
# index is unsigned; it is cast so that block bounds stay integers.
#
# Why a family of sweeps and not one sweep that takes the phase as an argument: Numba
# types a function argument by its dispatcher object, whose key holds the function's
# address, so the signature differs in every process and the disk cache never hits.
# Measured (Numba 0.68, a 4-line phase, a parallel sweep(phase, a, law), two fresh
# processes on one cache folder, a loaded machine): 11.1 s and 11.6 s on the first
# call, a cache miss both times; the same sweep naming its phase took 9.3 s, then 3.5 s
# in the second process (a cache hit, most of it Numba's start). Every process would
# recompile every sweep (minutes on this machine); and the groups cannot travel as
# one tuple of arguments either (a parallel loop refuses a tuple field that is itself
# a tuple: kernels/structures.py).
@jit(parallel=True, _nrt=True)
def sweep_virtual_points(st, w, law, turn):
    n = st.shape[0]
    for c_ in nb.prange(n_blocks(n)):
        lo = np.int64(c_) * BLOCK
        virtual_points(lo, min(n, lo + BLOCK), st, w, law, turn)


@jit(parallel=True, _nrt=True)
def sweep_enclosing_positions(st, w, law, adj, fm, trow):
    n = st.shape[0]
    for c_ in nb.prange(n_blocks(n)):
        lo = np.int64(c_) * BLOCK
        enclosing_positions(
            lo, min(n, lo + BLOCK), st, w, law, adj, fm, trow[TTH], trow[TCS], trow[TSN]
        )


@jit(parallel=True, _nrt=True)
def sweep_law_rhs(w, lw, law, adj, fm):
    n = w.shape[1]
    for c_ in nb.prange(n_blocks(n)):
        lo = np.int64(c_) * BLOCK
        law_rhs(lo, min(n, lo + BLOCK), w, lw, law, adj, fm)


@jit(parallel=True, _nrt=True)
def sweep_dense_solve(w, lw, law, fm, solver):
    n = w.shape[1]
    for c_ in nb.prange(n_blocks(n)):
        lo = np.int64(c_) * BLOCK
        dense_solve(lo, min(n, lo + BLOCK), w, lw, law, fm, solver)


@jit(parallel=True, _nrt=True)
def sweep_unicycle_inputs(w, law):
    n = w.shape[1]
    for c_ in nb.prange(n_blocks(n)):
        lo = np.int64(c_) * BLOCK
        unicycle_inputs(lo, min(n, lo + BLOCK), w, law)


@jit(parallel=True, _nrt=True)
def sweep_filter(st, w, law, sf, scr, trow):
    """The safety filter of every vehicle (the points binned before, when ``sf.grid``)."""
    n = st.shape[0]
    for c_ in nb.prange(n_blocks(n)):
        lo = np.int64(c_) * BLOCK
        filter_inputs(
            lo, min(n, lo + BLOCK), st, w, law.alpha, law.beta, sf, scr.a, scr.b, scr.cx,
            scr.cy, scr.start, scr.order, trow,
        )  # fmt: skip


@jit()
def safe_inputs(st, w, law, sf, scr, trow):
    """Bin the virtual points (large teams; sequential) and filter every vehicle's input."""
    if sf.grid:
        bin_points(w[VVX], w[VVY], sf.cell, scr.cx, scr.cy, scr.start, scr.fill, scr.order)
    sweep_filter(st, w, law, sf, scr, trow)


@jit()
def refilter(st, w, lw, md, trow, scr, team):
    """The end of a command again from its nominal inputs (``w[NOMX], w[NOMY]``): the
    safety filter, [v, omega] and the speed statistic, after the escape state changed
    (the same numbers as the whole command again)."""
    for i in range(st.shape[0]):
        w[UX, i] = w[NOMX, i]
        w[UY, i] = w[NOMY, i]
    safe_inputs(st, w, md.law, md.safety, scr, trow)
    sweep_unicycle_inputs(w, md.law)
    if team is not None:
        sweep_team_stop(w, scr)
    if md.formation.adaptive:
        sweep_speed_statistic(st, w, lw, md.law, md.adj, md.formation)


@jit(parallel=True, _nrt=True)
def sweep_speed_statistic(st, w, lw, law, adj, fm):
    n = st.shape[0]
    for c_ in nb.prange(n_blocks(n)):
        lo = np.int64(c_) * BLOCK
        speed_statistic(lo, min(n, lo + BLOCK), st, w, lw, law, adj, fm)


@jit(parallel=True, _nrt=True)
def sweep_stage(kout, y, ynext, h, w, lw, law, fm, filter_on):
    n = y.shape[0]
    for c_ in nb.prange(n_blocks(n)):
        lo = np.int64(c_) * BLOCK
        hi = min(n, lo + BLOCK)
        # The stage's slope, and the next stage's state with its heading's increments.
        derivative(lo, hi, w, lw, law, fm, filter_on, kout)
        stage(lo, hi, kout, y, ynext, h, TH, w[DTH])


@jit(parallel=True, _nrt=True)
def sweep_finish(y, slopes, dt, w, lw, law, fm, filter_on, flags):
    """Last RK4 slope, the combination and the bad-state check, fused."""
    n = y.shape[0]
    for c_ in nb.prange(n_blocks(n)):
        c = np.int64(c_)
        lo = c * BLOCK
        hi = min(n, lo + BLOCK)
        derivative(lo, hi, w, lw, law, fm, filter_on, slopes[3])
        combine(lo, hi, y, slopes, dt, TH, w[DSTEP])
        flags[c] = first_bad(lo, hi, y)


@jit(parallel=True, _nrt=True)
def sweep_arc(st, w, dt, flags):
    """Exact arcs and the bad-state check, fused."""
    n = st.shape[0]
    for c_ in nb.prange(n_blocks(n)):
        c = np.int64(c_)
        lo = c * BLOCK
        hi = min(n, lo + BLOCK)
        arc(lo, hi, st, w, dt)
        flags[c] = first_bad(lo, hi, st)


@jit(parallel=True, _nrt=True)
def sweep_record(tr, j, st, w, lw, law, filter_on, rec):
    n = st.shape[0]
    for c_ in nb.prange(n_blocks(n)):
        lo = np.int64(c_) * BLOCK
        record(lo, min(n, lo + BLOCK), tr, j, st, w, lw, law, filter_on, rec)


@jit(parallel=True, _nrt=True)
def sweep_objective_errors(st, w, fm, grow, full):
    n = st.shape[0]
    for c_ in nb.prange(n_blocks(n)):
        lo = np.int64(c_) * BLOCK
        objective_errors(lo, min(n, lo + BLOCK), st, w, fm, grow, full)


@jit(parallel=True, _nrt=True)
def sweep_accumulate(tr, k, w, fm, tl, out):
    n = w.shape[1]
    for c_ in nb.prange(n_blocks(n)):
        lo = np.int64(c_) * BLOCK
        accumulate(lo, min(n, lo + BLOCK), tr, k, w, fm, tl, out)


# Fused sweeps of a sampled tick.
@jit(parallel=True, _nrt=True)
def sweep_tick_start(st, w, lw, law, adj, fm, filter_on, period, lp_gain, trow, update, pk):
    """The tick update (``update``: not at the first tick), the virtual points and,
    for the fixed circle (own values only), the enclosing positions and the values the
    sampled law sums over in-neighbours, packed (``pk``)."""
    n = st.shape[0]
    for c_ in nb.prange(n_blocks(n)):
        lo = np.int64(c_) * BLOCK
        hi = min(n, lo + BLOCK)
        if update:
            tick_update(lo, hi, st, w, lw, law, fm, filter_on, period, lp_gain)
        virtual_points(lo, hi, st, w, law, HEAD_PLAIN)
        if not fm.adaptive:
            enclosing_positions(lo, hi, st, w, law, adj, fm, trow[TTH], trow[TCS], trow[TSN])
            pack_neighbour_values(lo, hi, w, pk)


@jit(parallel=True, _nrt=True)
def sweep_sampled_solve(w, lw, law, adj, fm, pk):
    """q and the sampled law u^k (into the UN rows); for the fixed circle from the
    packed neighbour values (:func:`sweep_tick_start`), one cache line per link."""
    n = w.shape[1]
    for c_ in nb.prange(n_blocks(n)):
        lo = np.int64(c_) * BLOCK
        hi = min(n, lo + BLOCK)
        if fm.adaptive:
            law_rhs(lo, hi, w, lw, law, adj, fm)
            sampled_solve(lo, hi, w, law, adj)
        else:
            packed_sampled_law(lo, hi, w, lw, law, adj, pk)


@jit(parallel=True, _nrt=True)
def sweep_take_sampled(w):
    """u^k replaces u^(k-1) (before the safety filter)."""
    n = w.shape[1]
    for c_ in nb.prange(n_blocks(n)):
        lo = np.int64(c_) * BLOCK
        take_sampled(lo, min(n, lo + BLOCK), w)


@jit(parallel=True, _nrt=True)
def sweep_sampled_inputs(st, w, law, fm, grow, errors, full, taken):
    """u^k replaces u^(k-1) (unless ``taken``: the safety filter ran in between), [v, omega]
    (10) and, with ``errors``, the C1-C3 errors."""
    n = st.shape[0]
    for c_ in nb.prange(n_blocks(n)):
        lo = np.int64(c_) * BLOCK
        hi = min(n, lo + BLOCK)
        if not taken:
            take_sampled(lo, hi, w)
        unicycle_inputs(lo, hi, w, law)
        if errors:
            objective_errors(lo, hi, st, w, fm, grow, full)


# Sweeps of a changing team (:mod:`.teams`).
@jit(parallel=True, _nrt=True)
def sweep_team_positions(w, rrow):
    n = w.shape[1]
    for c_ in nb.prange(n_blocks(n)):
        lo = np.int64(c_) * BLOCK
        chg.team_positions(lo, min(n, lo + BLOCK), w, rrow)


@jit(parallel=True, _nrt=True)
def sweep_team_receive(w, adj, scr):
    n = w.shape[1]
    for c_ in nb.prange(n_blocks(n)):
        lo = np.int64(c_) * BLOCK
        chg.team_receive(lo, min(n, lo + BLOCK), w, adj, scr)


@jit(parallel=True, _nrt=True)
def sweep_team_law(w, lw, law, adj, tm, scr, sampled):
    """q on the links in the law and, in sampled mode, the sampled law u^k (into UN)."""
    n = w.shape[1]
    for c_ in nb.prange(n_blocks(n)):
        lo = np.int64(c_) * BLOCK
        hi = min(n, lo + BLOCK)
        chg.team_law_rhs(lo, hi, w, lw, law, adj, tm, scr, sampled)
        if sampled:
            chg.team_sampled_solve(lo, hi, w, adj, scr)


@jit(parallel=True, _nrt=True)
def sweep_team_exact_solve(w, scr):
    n = w.shape[1]
    for c_ in nb.prange(n_blocks(n)):
        lo = np.int64(c_) * BLOCK
        chg.team_exact_solve(lo, min(n, lo + BLOCK), w, scr)


@jit(parallel=True, _nrt=True)
def sweep_team_stop(w, scr):
    n = w.shape[1]
    for c_ in nb.prange(n_blocks(n)):
        lo = np.int64(c_) * BLOCK
        chg.team_stop(lo, min(n, lo + BLOCK), w, scr)


@jit()
def changing_sweeps(st, w, lw, md, trow, rrow, si, scr, exact, sampled):
    """A changing team's estimates, positions, q and solve after the measurements, as
    :func:`.trials.changing_command` (sampled mode: u^k left in the UN rows)."""
    law = md.law
    m = law.lead.size
    chg.team_measure(0, m, lw, law, scr, si == 0)
    leader_estimates(0, m, st, lw, law, md.filter, md.F, md.G, trow, True)
    if sampled is not None:
        chg.team_estimates(0, m, lw, law, scr)
    if md.teams.respace:
        sweep_team_positions(w, rrow)
    else:
        sweep_enclosing_positions(st, w, law, md.adj, md.formation, trow)
    if sampled is not None:
        sweep_team_receive(w, md.adj, scr)
    sweep_team_law(w, lw, law, md.adj, md.teams, scr, sampled is not None)
    if exact is not None:
        sweep_team_exact_solve(w, scr)


# ------------------------------------------------------------ the steps
# The flags are the run's Features, tested as in the trial schedule (kernels/trials.py):
# only ``if flag is not None:`` on a flag passed on unchanged, so that a run compiles only
# the sweeps it uses. The command and the observation are inlined in Numba's IR into the
# two kernels, which hold their step's body themselves (each function compiled on its own
# is optimised again in every caller); the sweeps they call are compiled once each.
@jit(inline="always")
def command(
    st, w, lw, md, trow, rrow, srow, noise, tr, si, scr, turn,
    safe, team, fixed, dense, circle, sparse, gmres,
):  # fmt: skip
    """The controller at one instant of an exact-mode stage, sweep after sweep; ``turn``
    as in :func:`.trials.command`."""
    law = md.law
    fm = md.formation
    m = law.lead.size
    sweep_virtual_points(st, w, law, turn)
    measure(0, m, lw, md.filter, srow, noise, tr, si)
    if team is not None:
        changing_sweeps(st, w, lw, md, trow, rrow, si, scr, True, None)
    if fixed is not None:
        leader_estimates(0, m, st, lw, law, md.filter, md.F, md.G, trow, True)
        sweep_enclosing_positions(st, w, law, md.adj, fm, trow)
        if dense is not None:
            sweep_dense_solve(w, lw, law, fm, md.solver)
        if circle is not None:
            # The general dense solve's sweeps: the trial schedule's one loop computes the
            # same expressions, so the schedules give the same numbers.
            sweep_dense_solve(w, lw, law, fm, md.solver)
        if sparse is not None:
            sweep_law_rhs(w, lw, law, md.adj, fm)
            sparse_solve(w, md.solver, md.L, md.U)
        if gmres is not None:
            sweep_law_rhs(w, lw, law, md.adj, fm)
            iterative_solve(w, md.solver, scr.kv, scr.kh, scr.kst)
    if safe is not None:
        safe_inputs(st, w, law, md.safety, scr, trow)
    sweep_unicycle_inputs(w, law)
    if team is not None:
        sweep_team_stop(w, scr)
    if fm.adaptive:
        sweep_speed_statistic(st, w, lw, law, md.adj, fm)


@jit(_nrt=True)
def finish(y, slopes, dt, w, lw, md):
    """Last RK4 slope, the combination and the first bad vehicle, one sweep."""
    flags = np.full(n_blocks(y.shape[0]), -1, dtype=np.int64)
    sweep_finish(y, slopes, dt, w, lw, md.law, md.formation, md.filter.on, flags)
    return first_flag(flags)


@jit(inline="always")
def observe(
    tr, k, st, w, lw, md, tl, out, errors_done, scr, tick, safe, bodies, est, record, metrics
):  # fmt: skip
    """Record and metrics at step k; ``errors_done``: a fused sweep wrote the C1-C3 errors;
    ``tick``: the command was computed at this step (its infeasible solves are counted)."""
    if safe is not None and tick:
        count_infeasible(tr, w, out)
    if record is not None and k % out.every == 0:
        sweep_record(tr, k // out.every, st, w, lw, md.law, md.filter.on, out.rec)
        if out.erec.shape[2] > 0:
            record_estimates(tr, k // out.every, lw, out.erec)
    if metrics is not None:
        if est is not None:
            velocity_errors(tr, k, lw, md.law.lead.size, tl, out)
        full = full_metrics_step(k, tl, out)
        if not errors_done:
            sweep_objective_errors(st, w, md.formation, tl.truth[k], full)
        if full:
            sweep_accumulate(tr, k, w, md.formation, tl, out)
        team_metrics(tr, k, st, w, md.law, md.filter.on, tl, out)
        if bodies is not None:
            separations(
                tr, st, tl.truth[k], md.safety, scr.cx, scr.cy, scr.start, scr.fill, scr.order, out
            )
        if safe is not None:
            deadlocks(tr, w, md.safety, tl.tgt[2 * k if tl.exact else k], out)


@jit(_nrt=True)
def vehicles_exact(
    k0, k1, state, work, lwork, kwork, md, tl, noise, out, chunk_scr,
    safe, bodies, team, fixed, dense, circle, sparse, gmres, est, record, metrics,
):  # fmt: skip
    """Exact-mode steps k0 <= k < k1, trial after trial, in the order of
    :func:`.trials.steps_exact` (one command for the four RK4 stages), each sweep parallel
    across vehicle blocks; the last eleven arguments are the run's
    :class:`.structures.Features`."""
    sampled = None
    for tr in range(state.shape[0]):
        st = state[tr]
        w = work[tr]
        lw = lwork[tr]
        slopes = kwork[tr]
        scr = trial_scratch(chunk_scr, tr)
        ystage = slopes[STAGES]
        for k in range(k0, k1):
            if out.fail[tr, 0] >= 0:
                break
            si = step_start(tr, k, lw, md, tl, noise, scr, sampled, team, est)
            srow = tl.sample_r[si]
            over = False
            for s in range(STAGES):
                y = st if s == 0 else ystage
                g = 2 * k + C_HALF[s]
                trow = tl.tgt[g]
                command(
                    y, w, lw, md, trow, tl.respace[g], srow, noise, tr, si, scr,
                    HEAD_TURN if s > 0 else first_turn(k),
                    safe, team, fixed, dense, circle, sparse, gmres,
                )  # fmt: skip
                if s == 0:
                    if gmres is not None and scr.kst[KST_FAILED] != 0.0:
                        # The iterative solve did not converge: step k's command is not
                        # the law's.
                        out.fail[tr, 0] = k
                        out.fail[tr, 1] = np.int64(scr.kst[KST_VEHICLE])
                        over = True
                        break
                    if safe is not None and escape_step(0, st.shape[0], w, md.safety, trow) > 0:
                        # An escape started or ended: the step's command again, with the
                        # new state.
                        refilter(st, w, lw, md, trow, scr, team)
                    observe(
                        tr, k, st, w, lw, md, tl, out, False, scr, True, safe, bodies, est,
                        record, metrics,
                    )  # fmt: skip
                    if k == tl.n_steps:
                        over = True
                        break
                if s < STAGES - 1:
                    sweep_stage(
                        slopes[s], st, ystage, A_SUB[s] * tl.dt, w, lw, md.law, md.formation,
                        md.filter.on,
                    )  # fmt: skip
            if over:
                break
            bad = finish(st, slopes, tl.dt, w, lw, md)
            if gmres is not None and scr.kst[KST_FAILED] != 0.0 and bad < 0:
                bad = np.int64(scr.kst[KST_VEHICLE])  # a stage's solve did not converge
            if bad >= 0:
                out.fail[tr, 0] = k + 1
                out.fail[tr, 1] = bad
                break


@jit(_nrt=True)
def vehicles_sampled(
    k0, k1, state, work, lwork, kwork, md, tl, noise, out, chunk_scr,
    safe, bodies, team, fixed, dense, circle, sparse, gmres, est, record, metrics,
):  # fmt: skip
    """Sampled-mode steps k0 <= k < k1, trial after trial, each sweep parallel across
    vehicle blocks: at a tick the new command (the held one otherwise), the observation,
    then the exact arcs; arguments as :func:`vehicles_exact`."""
    sampled = True
    law = md.law
    fm = md.formation
    m = law.lead.size
    for tr in range(state.shape[0]):
        st = state[tr]
        w = work[tr]
        lw = lwork[tr]
        scr = trial_scratch(chunk_scr, tr)
        for k in range(k0, k1):
            if out.fail[tr, 0] >= 0:
                break
            si = step_start(tr, k, lw, md, tl, noise, scr, sampled, team, est)
            trow = tl.tgt[k]
            tick = k % tl.sub == 0
            if tick:
                sweep_tick_start(
                    st, w, lw, law, md.adj, fm, md.filter.on, tl.period, tl.lp_gain, trow,
                    k > 0, scr.pk,
                )  # fmt: skip
                measure(0, m, lw, md.filter, tl.sample_r[si], noise, tr, si)
                if team is not None:
                    changing_sweeps(st, w, lw, md, trow, tl.respace[k], si, scr, None, True)
                if fixed is not None:
                    leader_estimates(0, m, st, lw, law, md.filter, md.F, md.G, trow, True)
                    if fm.adaptive:
                        sweep_enclosing_positions(st, w, law, md.adj, fm, trow)
                    sweep_sampled_solve(w, lw, law, md.adj, fm, scr.pk)
                full = full_metrics_step(k, tl, out)
                taken = False
                if safe is not None:
                    sweep_take_sampled(w)
                    safe_inputs(st, w, law, md.safety, scr, trow)
                    escape_step(0, st.shape[0], w, md.safety, trow)
                    taken = True
                errors = metrics is not None
                sweep_sampled_inputs(st, w, law, fm, tl.truth[k], errors, full, taken)
                if team is not None:
                    sweep_team_stop(w, scr)
                if fm.adaptive:
                    sweep_speed_statistic(st, w, lw, law, md.adj, fm)
            else:
                sweep_virtual_points(st, w, law, HEAD_PLAIN)
            observe(
                tr, k, st, w, lw, md, tl, out, tick, scr, tick, safe, bodies, est, record,
                metrics,
            )  # fmt: skip
            if k == tl.n_steps:
                break
            flags = np.full(n_blocks(st.shape[0]), -1, dtype=np.int64)
            sweep_arc(st, w, tl.dt, flags)
            bad = first_flag(flags)
            if bad >= 0:
                out.fail[tr, 0] = k + 1
                out.fail[tr, 1] = bad
                break


def run_vehicles(k0, k1, state, work, lwork, kwork, md, tl, noise, out, scr, ft):
    """Steps k0 <= k < k1 of every trial of the chunk (:func:`vehicles_exact` or
    :func:`vehicles_sampled`); ``scr``: the chunk's scratch
    (:class:`.structures.Scratch`), ``ft`` the run's :class:`.structures.Features`."""
    steps = vehicles_exact if tl.exact else vehicles_sampled
    steps(k0, k1, state, work, lwork, kwork, md, tl, noise, out, scr, *ft)
