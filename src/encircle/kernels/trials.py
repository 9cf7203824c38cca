r"""The trial schedule: trials in parallel, each trial's step sequential over its vehicles.

For small teams and Monte Carlo runs. Each phase of :mod:`.phases` runs once over
every vehicle ``(0, N)``; the exact step is :func:`.rk4.rk4_step` with the
functions below.

Arrays of a chunk of T trials, indexed ``[trial, ...]``:
``state`` (T, N, NCH), ``work`` (T, NW, N), ``lwork`` (T, NL, m) and ``kwork``
(T, STAGES + 1, N, NCH) (the RK4 slopes and the stage state) persist between calls,
so a run may be split in segments of steps (progress reports) with identical
numbers; ``noise`` (T, S, m, 2) (or (1, 1, 1, 2) when noise-free, never read).
"""

from __future__ import annotations

import numba as nb
import numpy as np

from . import barrier as bar
from . import phases as ph
from . import teams as chg
from ._jit import jit
from .iterative import KST_FAILED, KST_VEHICLE, iterative_solve
from .rk4 import combine, rk4_step, stage
from .structures import NOMX, NOMY, TCS, TSN, TTH, UX, UY, VVX, VVY, Model, Scratch

__all__ = ["run_trials", "trial_scratch"]


@jit(inline="always")
def command(st, w, lw, md, trow, srow, noise, tr, si, scr, sampled):  # type: ignore[no-untyped-def]
    """The controller of one trial at one instant: every phase over every vehicle.

    Virtual points (6), the leaders' measurements (32) and estimates (35)/(12), the
    enclosing positions, q, the solve of M U = q (``sampled``: the sampled law,
    else exact), the safety filter (with ``scr``, the trial's scratch), [v, omega]
    (10) and the speed statistic of (25).
    """
    n = st.shape[0]
    law = md.law
    fm = md.formation
    m = law.lead.size
    ph.virtual_points(0, n, st, w, law)
    ph.measure(0, m, lw, md.filter, srow, noise, tr, si)
    if md.teams.on:
        changing_command(st, w, lw, md, trow, si, scr, sampled)
    else:
        ph.leader_estimates(0, m, st, lw, law, md.filter, md.F, md.G, trow)
        ph.enclosing_positions(0, n, st, w, law, md.adj, fm, trow[TTH], trow[TCS], trow[TSN])
        ph.law_rhs(0, n, w, lw, law, md.adj, fm)
        if sampled:
            ph.sampled_solve(0, n, w, law, md.adj)
            ph.take_sampled(0, n, w)
        elif md.solver.dense:
            ph.dense_solve(0, n, w, md.solver.minv)
        elif md.solver.iterative:
            iterative_solve(w, md.solver, scr.kv, scr.kh, scr.kst)
        else:
            ph.sparse_solve(w, md.solver, md.L, md.U)
    if md.safety.on:
        safe_filter(st, w, md, trow, scr)
    ph.unicycle_inputs(0, n, w, law)
    if md.teams.on:
        chg.team_stop(0, n, w, scr)
    if fm.adaptive:
        ph.speed_statistic(0, n, st, w, lw, law, md.adj, fm)


@jit(inline="always")
def safe_filter(st, w, md, trow, scr):  # type: ignore[no-untyped-def]
    """The safety filter of every vehicle (the virtual points binned first for the cell
    list), with ``scr``, the trial's scratch."""
    sf = md.safety
    if sf.grid:
        bar.bin_points(w[VVX], w[VVY], sf.cell, scr.cx, scr.cy, scr.start, scr.fill, scr.order)
    bar.filter_inputs(
        0, st.shape[0], st, w, md.law.alpha, md.law.beta, sf, scr.a, scr.b, scr.cx, scr.cy,
        scr.start, scr.order, trow,
    )  # fmt: skip


@jit()
def refilter(st, w, lw, md, trow, scr):  # type: ignore[no-untyped-def]
    """The end of a command again from its nominal inputs (``w[NOMX], w[NOMY]``): the
    safety filter, [v, omega] and the speed statistic, after the escape state changed.

    The same numbers as the whole command again (the law's part depends on the state
    only), at the cost of a call that is rare; not inlined, so that the schedule is not
    compiled with one more copy of the command.
    """
    n = st.shape[0]
    law = md.law
    for i in range(n):
        w[UX, i] = w[NOMX, i]
        w[UY, i] = w[NOMY, i]
    safe_filter(st, w, md, trow, scr)
    ph.unicycle_inputs(0, n, w, law)
    if md.teams.on:
        chg.team_stop(0, n, w, scr)
    if md.formation.adaptive:
        ph.speed_statistic(0, n, st, w, lw, law, md.adj, md.formation)


@jit(inline="always")
def changing_command(st, w, lw, md, trow, si, scr, sampled):  # type: ignore[no-untyped-def]
    """The estimates, positions, q and solve of a changing team (:mod:`.teams`), after the
    measurements: the law on the links in the law now (held values in sampled mode)."""
    n = st.shape[0]
    law = md.law
    fm = md.formation
    tm = md.teams
    m = law.lead.size
    chg.team_measure(0, m, lw, law, scr, si == 0)
    ph.leader_estimates(0, m, st, lw, law, md.filter, md.F, md.G, trow)
    if sampled:
        chg.team_estimates(0, m, lw, law, scr)
    if tm.respace:
        chg.team_positions(0, n, w, trow)
    else:
        ph.enclosing_positions(0, n, st, w, law, md.adj, fm, trow[TTH], trow[TCS], trow[TSN])
    if sampled:
        chg.team_receive(0, n, w, md.adj, scr)
    chg.team_law_rhs(0, n, w, lw, law, md.adj, tm, scr, sampled)
    if sampled:
        chg.team_sampled_solve(0, n, w, md.adj, scr)
        ph.take_sampled(0, n, w)
    else:
        chg.team_exact_solve(0, n, w, scr)


# The adaptors below give the phases the signatures of rk4_step; inlined, they
# cost nothing (a call would pass the constants by value).
@jit(inline="always")
def exact_command(st, w, lw, md, trow, srow, noise, tr, si, scr):  # type: ignore[no-untyped-def]
    """The command of an RK4 stage (the exact solve)."""
    command(st, w, lw, md, trow, srow, noise, tr, si, scr, False)


@jit(inline="always")
def slope(kout, y, ynext, h, w, lw, md):  # type: ignore[no-untyped-def]
    """RK4 slope of every vehicle and the next stage state."""
    stage(0, y.shape[0], w, lw, md.law, md.formation, md.filter.on, kout, y, ynext, h)


@jit(inline="always")
def finish(y, ks, dt, w, lw, md):  # type: ignore[no-untyped-def]
    """Last RK4 slope, the combination, and the first bad vehicle."""
    n = y.shape[0]
    ph.derivative(0, n, w, lw, md.law, md.formation, md.filter.on, ks[3])
    combine(0, n, y, ks, dt)
    return ph.first_bad(0, n, y)


@jit(inline="always")
def observe(tr, k, st, w, lw, md, tl, out, scr, tick):  # type: ignore[no-untyped-def]
    """Record and accumulate the metrics of one trial at step k (state and command current);
    ``tick``: the command was computed at this step (its infeasible solves are counted)."""
    n = st.shape[0]
    if md.safety.on and tick:
        bar.count_infeasible(tr, w, out)
    if out.rec.shape[2] > 0 and k % out.every == 0:
        ph.record(0, n, tr, k // out.every, st, w, lw, md.law, md.filter.on, out.rec)
        if out.erec.shape[2] > 0:
            ph.record_estimates(tr, k // out.every, lw, out.erec)
    if out.metrics:
        if md.filter.est:
            ph.velocity_errors(tr, k, lw, md.law.lead.size, tl, out)
        full = ph.full_metrics_step(k, tl, out)
        ph.objective_errors(0, n, st, w, md.formation, tl.truth[k], full)
        if full:
            ph.accumulate(0, n, tr, k, w, md.formation, tl, out)
        ph.team_metrics(tr, k, st, w, md.law, md.filter.on, tl, out)
        if md.safety.bodies:
            bar.separations(
                tr, st, tl.truth[k], md.safety, scr.cx, scr.cy, scr.start, scr.fill, scr.order, out
            )
        if md.safety.on:
            bar.deadlocks(tr, w, md.safety, tl.tgt[2 * k if tl.exact else k], out)


@jit()
def steps_trial(tr, k0, k1, st, w, lw, ks, md, tl, noise, out, scr):  # type: ignore[no-untyped-def]
    """Steps k0 <= k < k1 of trial ``tr``; stops at the first bad state.

    ``st`` (N, NCH), ``w`` (NW, N), ``lw`` (NL, m), ``ks`` (STAGES + 1, N, NCH),
    ``scr`` (:class:`.structures.Scratch`, one trial): the trial's slices of the
    chunk's arrays.
    """
    n = st.shape[0]
    dt = tl.dt
    for k in range(k0, k1):
        if out.fail[tr, 0] >= 0:
            return
        if md.filter.est:
            ph.track_samples(0, md.law.lead.size, k, lw, md.law, md.filter, tl, noise, tr)
        si = tl.midx[k]
        srow = tl.sample_r[si]
        if md.teams.on and (tl.exact or k % tl.sub == 0):
            chg.team_links(k, k if tl.exact else k // tl.sub, md.adj, md.teams, scr, not tl.exact)
        if tl.exact:
            exact_command(st, w, lw, md, tl.tgt[2 * k], srow, noise, tr, si, scr)
            if md.solver.iterative and scr.kst[KST_FAILED] != 0.0:
                # The iterative solve did not converge: step k's command is not the law's.
                out.fail[tr, 0] = k
                out.fail[tr, 1] = np.int64(scr.kst[KST_VEHICLE])
                return
            if md.safety.on and bar.escape_step(0, n, w, md.safety, tl.tgt[2 * k]) > 0:
                # An escape started or ended: the step's command again, with the new state.
                refilter(st, w, lw, md, tl.tgt[2 * k], scr)
            observe(tr, k, st, w, lw, md, tl, out, scr, True)
            if k == tl.n_steps:
                return
            bad = rk4_step(
                exact_command, slope, finish, k, st, ks, w, lw, md, tl.tgt, dt, srow, noise, tr,
                si, scr,
            )  # fmt: skip
            if md.solver.iterative and scr.kst[KST_FAILED] != 0.0 and bad < 0:
                bad = np.int64(scr.kst[KST_VEHICLE])  # a stage's solve did not converge
        else:
            tick = k % tl.sub == 0
            if tick:
                if k > 0:
                    ph.tick_update(
                        0, n, st, w, lw, md.law, md.formation, md.filter.on, tl.period, tl.lp_gain
                    )
                command(st, w, lw, md, tl.tgt[k], srow, noise, tr, si, scr, True)
                if md.safety.on:
                    bar.escape_step(0, n, w, md.safety, tl.tgt[k])
            else:
                ph.virtual_points(0, n, st, w, md.law)
            observe(tr, k, st, w, lw, md, tl, out, scr, tick)
            if k == tl.n_steps:
                return
            ph.arc(0, n, st, w, dt)
            bad = ph.first_bad(0, n, st)
        if bad >= 0:
            out.fail[tr, 0] = k + 1
            out.fail[tr, 1] = bad
            return


@jit(inline="always")
def trial_scratch(scr, tr):  # type: ignore[no-untyped-def]
    """Trial ``tr``'s slices of the chunk's :class:`.structures.Scratch`."""
    return Scratch(
        scr.a[tr], scr.b[tr], scr.cx[tr], scr.cy[tr], scr.start[tr], scr.fill[tr],
        scr.order[tr], scr.up[tr], scr.wt[tr], scr.bt[tr], scr.vd[tr], scr.dg[tr],
        scr.age[tr], scr.hold[tr], scr.lhold[tr], scr.minv[tr], scr.lu[tr], scr.pat[tr],
        scr.reach[tr], scr.here[tr], scr.kv[tr], scr.kh[tr], scr.kst[tr],
    )  # fmt: skip


@jit(parallel=True, _nrt=True)
def _across_trials(  # type: ignore[no-untyped-def]
    k0, k1, state, work, lwork, kwork, law, adj, fm, filt, F, G, solver, L, U, sf, tm, tl, noise,
    out, scr,
):  # fmt: skip
    """The parallel loop over trials; it takes the model's groups one by one (a tuple
    of tuples cannot enter a parallel loop) and rebuilds the model (and the trial's
    scratch) in each trial."""
    for t in nb.prange(state.shape[0]):
        tr = np.int64(t)
        md = Model(law, adj, fm, filt, F, G, solver, L, U, sf, tm)
        mine = trial_scratch(scr, tr)
        steps_trial(tr, k0, k1, state[tr], work[tr], lwork[tr], kwork[tr], md, tl, noise, out, mine)


@jit(_nrt=True)
def run_trials(k0, k1, state, work, lwork, kwork, md, tl, noise, out, scr):  # type: ignore[no-untyped-def]
    """Steps k0 <= k < k1 of every trial of the chunk, in parallel across trials;
    ``scr``: the chunk's safety scratch (:class:`.structures.Scratch`)."""
    _across_trials(
        k0, k1, state, work, lwork, kwork,
        md.law, md.adj, md.formation, md.filter, md.F, md.G, md.solver, md.L, md.U, md.safety,
        md.teams, tl, noise, out, scr,
    )  # fmt: skip
