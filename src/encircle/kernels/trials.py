r"""The trial schedule: trials in parallel, each trial's step sequential over its vehicles.

For small teams and Monte Carlo runs. Each phase of :mod:`.phases` runs once over
every vehicle ``(0, N)``; the exact step is classical RK4 (:mod:`.rk4`'s tableau) with
one copy of the command for its four stages.

What a run uses is compiled, and nothing else. Each mode has its kernel
(:func:`steps_exact`, :func:`steps_sampled`), and the kernels take the run's
:class:`.structures.Features` as separate arguments, each True or None: Numba's
dead-branch pruning removes the code under a None flag before the function is typed
(the safety filter, the body metrics, a changing or a fixed team, the dense solve (a
fixed circle's in one loop), the sparse or the iterative solve, the leaders' Kalman
estimates, the record, the metrics). Each combination is one signature, compiled once
and cached. Within the functions a flag is tested only as ``if flag is not None:``,
with no ``else``: Numba resolves ``flag is not None`` when the flag is None, not when it
is True, so every alternative has a flag of its own (``team`` and ``fixed``; ``dense``,
``circle``, ``sparse`` and ``gmres``; the kernels' own constants ``exact`` and
``sampled``); and only on the argument
itself, passed on unchanged (the pruning follows plain assignments and the inlined
functions' arguments, never an expression).

Arrays of a chunk of T trials, indexed ``[trial, ...]``:
``state`` (T, N, NCH), ``work`` (T, NW, N), ``lwork`` (T, NL, m) and ``kwork``
(T, STAGES + 1, N, NCH) (the RK4 slopes and the stage state) persist between calls,
so a run may be split in segments of steps (progress reports) with identical
numbers; ``noise`` (T, S, m, 2) (or (1, 1, 1, 2) when noise-free, never read).
"""

from __future__ import annotations

import threading
from concurrent.futures import ThreadPoolExecutor

import numba as nb
import numpy as np

from . import barrier as bar
from . import phases as ph
from . import teams as chg
from ._jit import jit
from .iterative import KST_FAILED, KST_VEHICLE, iterative_solve
from .rk4 import A_SUB, C_HALF, STAGES, combine, stage
from .structures import (
    ANCHOR_STEPS,
    DSTEP,
    DTH,
    HEAD_ANCHOR,
    HEAD_FIRST,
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
    Scratch,
)

__all__ = ["run_trials", "step_start", "steps_exact", "steps_sampled", "trial_scratch"]


@jit(inline="always")
def command(
    st, w, lw, md, trow, rrow, srow, noise, tr, si, scr, turn,
    exact, sampled, safe, team, fixed, dense, circle, sparse, gmres,
):  # fmt: skip
    """The controller of one trial at one instant: every phase over every vehicle.

    Virtual points (6), the leaders' measurements (32) and estimates (35)/(12), the
    enclosing positions, q, the solve of M U = q (the exact solve in exact mode: the
    ``dense`` closed form, or the ``circle``'s (a fixed circle with a common gain) in one
    loop with the positions, or the ``sparse`` factors or the ``gmres`` iteration; the
    ``sampled`` law), the safety filter (``safe``, with ``scr``, the trial's scratch),
    [v, omega] (10) and the speed statistic of (25). ``turn``: how the headings' cos and
    sin are found (:func:`.phases.heading`); the measurements are new unless it is
    ``HEAD_TURN`` (an exact step's later stages). ``trow``, ``rrow``: the instant's rows of
    the target table and of the re-spaced circle (:class:`.structures.Timeline`). The
    flags are :class:`.structures.Features`.
    """
    n = st.shape[0]
    law = md.law
    fm = md.formation
    m = law.lead.size
    ph.measure(0, m, lw, md.filter, srow, noise, tr, si)
    if team is not None:
        ph.virtual_points(0, n, st, w, law, turn)
        changing_command(st, w, lw, md, trow, rrow, si, scr, exact, sampled)
        ph.unicycle_inputs(0, n, w, law)
    if fixed is not None:
        fresh = turn != HEAD_TURN
        ph.leader_estimates(0, m, st, lw, law, md.filter, md.F, md.G, trow, fresh)
        if dense is not None:
            positions(st, w, md, trow, turn)
            ph.dense_solve(0, n, w, lw, law, fm, md.solver)
            ph.unicycle_inputs(0, n, w, law)
        if circle is not None:
            ph.fixed_circle_inputs(0, n, st, w, lw, law, fm, md.solver, turn)
        if sampled is not None:
            positions(st, w, md, trow, turn)
            ph.law_rhs(0, n, w, lw, law, md.adj, fm)
            ph.sampled_solve(0, n, w, law, md.adj)
            ph.take_sampled(0, n, w)
            ph.unicycle_inputs(0, n, w, law)
        if sparse is not None:
            positions(st, w, md, trow, turn)
            ph.law_rhs(0, n, w, lw, law, md.adj, fm)
            ph.sparse_solve(w, md.solver, md.L, md.U)
            ph.unicycle_inputs(0, n, w, law)
        if gmres is not None:
            positions(st, w, md, trow, turn)
            ph.law_rhs(0, n, w, lw, law, md.adj, fm)
            iterative_solve(w, md.solver, scr.kv, scr.kh, scr.kst)
            ph.unicycle_inputs(0, n, w, law)
    if safe is not None:
        safe_filter(st, w, md, trow, scr)
        ph.unicycle_inputs(0, n, w, law)
    if team is not None:
        chg.team_stop(0, n, w, scr)
    if fm.adaptive:
        ph.speed_statistic(0, n, st, w, lw, law, md.adj, fm)


@jit(forceinline=True)
def positions(st, w, md, trow, turn):
    """The virtual points (``turn`` as in :func:`command`) and the enclosing positions of
    every vehicle (r_hat)."""
    n = st.shape[0]
    ph.virtual_points(0, n, st, w, md.law, turn)
    ph.enclosing_positions(
        0, n, st, w, md.law, md.adj, md.formation, trow[TTH], trow[TCS], trow[TSN]
    )  # fmt: skip


@jit(forceinline=True)
def safe_filter(st, w, md, trow, scr):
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
def refilter(st, w, lw, md, trow, scr, team):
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
    if team is not None:
        chg.team_stop(0, n, w, scr)
    if md.formation.adaptive:
        ph.speed_statistic(0, n, st, w, lw, law, md.adj, md.formation)


@jit(forceinline=True)
def changing_command(st, w, lw, md, trow, rrow, si, scr, exact, sampled):
    """The estimates, positions, q and solve of a changing team (:mod:`.teams`), after the
    measurements: the law on the links in the law now (held values in sampled mode)."""
    n = st.shape[0]
    law = md.law
    fm = md.formation
    tm = md.teams
    m = law.lead.size
    chg.team_measure(0, m, lw, law, scr, si == 0)
    ph.leader_estimates(0, m, st, lw, law, md.filter, md.F, md.G, trow, True)
    if sampled is not None:
        chg.team_estimates(0, m, lw, law, scr)
    if tm.respace:
        chg.team_positions(0, n, w, rrow)
    else:
        ph.enclosing_positions(0, n, st, w, law, md.adj, fm, trow[TTH], trow[TCS], trow[TSN])
    if sampled is not None:
        chg.team_receive(0, n, w, md.adj, scr)
    chg.team_law_rhs(0, n, w, lw, law, md.adj, tm, scr, sampled is not None)
    if sampled is not None:
        chg.team_sampled_solve(0, n, w, md.adj, scr)
        ph.take_sampled(0, n, w)
    if exact is not None:
        chg.team_exact_solve(0, n, w, scr)


@jit(inline="always")
def observe(
    tr, k, st, w, lw, md, tl, out, scr, tick, safe, bodies, est, record, metrics
):  # fmt: skip
    """Record and accumulate the metrics of one trial at step k (state and command current);
    ``tick``: the command was computed at this step (its infeasible solves are counted)."""
    n = st.shape[0]
    if safe is not None and tick:
        bar.count_infeasible(tr, w, out)
    if record is not None and k % out.every == 0:
        ph.record(0, n, tr, k // out.every, st, w, lw, md.law, md.filter.on, out.rec)
        if out.erec.shape[2] > 0:
            ph.record_estimates(tr, k // out.every, lw, out.erec)
    if metrics is not None:
        if est is not None:
            ph.velocity_errors(tr, k, lw, md.law.lead.size, tl, out)
        full = ph.full_metrics_step(k, tl, out)
        ph.objective_errors(0, n, st, w, md.formation, tl.truth[k], full)
        if full:
            ph.accumulate(0, n, tr, k, w, md.formation, tl, out)
        ph.team_metrics(tr, k, st, w, md.law, md.filter.on, tl, out)
        if bodies is not None:
            bar.separations(
                tr, st, tl.truth[k], md.safety, scr.cx, scr.cy, scr.start, scr.fill, scr.order, out
            )
        if safe is not None:
            bar.deadlocks(tr, w, md.safety, tl.tgt[2 * k if tl.exact else k], out)


@jit(inline="always")
def step_start(tr, k, lw, md, tl, noise, scr, sampled, team, est):
    """What step k of trial ``tr`` does before its command: the leaders' Kalman update at
    a new sensor sample (``est``) and a changing team's links; returns the sample s."""
    if est is not None:
        ph.track_samples(0, md.law.lead.size, k, lw, md.law, md.filter, tl, noise, tr)
    if team is not None:
        if sampled is None:
            chg.team_links(k, k, md.adj, md.teams, scr, False)
        elif k % tl.sub == 0:
            chg.team_links(k, k // tl.sub, md.adj, md.teams, scr, True)
    return tl.midx[k]


# The two kernels below hold their step's body themselves rather than calling an
# inlined step function: Numba's IR inlining of a function that has inlined others
# (the command, the observation) measured 2 s of Case 1's 7 s compile.
@jit()
def steps_exact(
    t0, t1, k0, k1, state, work, lwork, kwork, md, tl, noise, out, chunk_scr,
    safe, bodies, team, fixed, dense, circle, sparse, gmres, est, record, metrics,
):  # fmt: skip
    """Exact-mode steps k0 <= k < k1 of trials t0 <= tr < t1 of the chunk, one trial after
    the other; each trial stops at its first bad state.

    Step k: the command at (t_k, y), the observation, then RK4 (:mod:`.rk4`) to
    t_k + dt. The stage loop runs the commands of stages 1 to 4 (the first at y itself)
    and after each the slope that starts the next stage, so the compiled step holds one
    copy of the command.

    ``state`` (T, N, NCH), ``work`` (T, NW, N), ``lwork`` (T, NL, m), ``kwork``
    (T, STAGES + 1, N, NCH), ``chunk_scr`` (:class:`.structures.Scratch`, the chunk's): the
    chunk's arrays, of which trial tr's slices are its own. The last eleven arguments are
    the run's :class:`.structures.Features`.
    """
    exact = True
    sampled = None
    n = state.shape[1]
    dt = tl.dt
    for tr in range(t0, t1):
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
                turn = HEAD_TURN if s > 0 else first_turn(k)
                command(
                    y, w, lw, md, trow, tl.respace[g], srow, noise, tr, si, scr, turn,
                    exact, sampled, safe, team, fixed, dense, circle, sparse, gmres,
                )  # fmt: skip
                if s == 0:
                    if gmres is not None and scr.kst[KST_FAILED] != 0.0:
                        # The iterative solve did not converge: step k's command is not
                        # the law's.
                        out.fail[tr, 0] = k
                        out.fail[tr, 1] = np.int64(scr.kst[KST_VEHICLE])
                        over = True
                        break
                    if safe is not None and bar.escape_step(0, n, w, md.safety, trow) > 0:
                        # An escape started or ended: the step's command again, with the
                        # new state.
                        refilter(st, w, lw, md, trow, scr, team)
                    observe(
                        tr, k, st, w, lw, md, tl, out, scr, True, safe, bodies, est, record,
                        metrics,
                    )  # fmt: skip
                    if k == tl.n_steps:
                        over = True
                        break
                if s < STAGES - 1:
                    # The stage's slope, and the next stage's state with its heading's
                    # increments, by which that stage's command turns (phases.headings).
                    ph.derivative(0, n, w, lw, md.law, md.formation, md.filter.on, slopes[s])
                    stage(0, n, slopes[s], st, ystage, A_SUB[s] * dt, TH, w[DTH])
            if over:
                break
            ph.derivative(0, n, w, lw, md.law, md.formation, md.filter.on, slopes[STAGES - 1])
            combine(0, n, st, slopes, dt, TH, w[DSTEP])  # the next step's first stage turns
            bad = ph.first_bad(0, n, st)
            if gmres is not None and scr.kst[KST_FAILED] != 0.0 and bad < 0:
                bad = np.int64(scr.kst[KST_VEHICLE])  # a stage's solve did not converge
            if bad >= 0:
                out.fail[tr, 0] = k + 1
                out.fail[tr, 1] = bad
                break


@jit()
def steps_sampled(
    t0, t1, k0, k1, state, work, lwork, kwork, md, tl, noise, out, chunk_scr,
    safe, bodies, team, fixed, dense, circle, sparse, gmres, est, record, metrics,
):  # fmt: skip
    """Sampled-mode steps k0 <= k < k1 of trials t0 <= tr < t1, as :func:`steps_exact`:
    at a tick the new command (the held one otherwise), the observation, then the exact
    arcs. ``dense``, ``circle``, ``sparse`` and ``gmres`` are None (the sampled law solves
    nothing)."""
    exact = None
    sampled = True
    n = state.shape[1]
    for tr in range(t0, t1):
        st = state[tr]
        w = work[tr]
        lw = lwork[tr]
        scr = trial_scratch(chunk_scr, tr)
        for k in range(k0, k1):
            if out.fail[tr, 0] >= 0:
                break
            si = step_start(tr, k, lw, md, tl, noise, scr, sampled, team, est)
            tick = k % tl.sub == 0
            if tick:
                if k > 0:
                    ph.tick_update(
                        0, n, st, w, lw, md.law, md.formation, md.filter.on, tl.period,
                        tl.lp_gain,
                    )  # fmt: skip
                command(
                    st, w, lw, md, tl.tgt[k], tl.respace[k], tl.sample_r[si], noise, tr, si, scr,
                    HEAD_PLAIN,
                    exact, sampled, safe, team, fixed, dense, circle, sparse, gmres,
                )  # fmt: skip
                if safe is not None:
                    bar.escape_step(0, n, w, md.safety, tl.tgt[k])
            else:
                ph.virtual_points(0, n, st, w, md.law, HEAD_PLAIN)
            observe(tr, k, st, w, lw, md, tl, out, scr, tick, safe, bodies, est, record, metrics)
            if k == tl.n_steps:
                break
            ph.arc(0, n, st, w, tl.dt)
            bad = ph.first_bad(0, n, st)
            if bad >= 0:
                out.fail[tr, 0] = k + 1
                out.fail[tr, 1] = bad
                break


@jit(forceinline=True)
def first_turn(k):
    """How exact step k's first stage finds its headings' cos and sin (:func:`.phases.heading`)."""
    return HEAD_ANCHOR if k % ANCHOR_STEPS == 0 else HEAD_FIRST


@jit(inline="always")
def trial_scratch(scr, tr):
    """Trial ``tr``'s slices of the chunk's :class:`.structures.Scratch`."""
    return Scratch(
        scr.a[tr], scr.b[tr], scr.cx[tr], scr.cy[tr], scr.start[tr], scr.fill[tr],
        scr.order[tr], scr.up[tr], scr.wt[tr], scr.bt[tr], scr.vd[tr], scr.dg[tr],
        scr.age[tr], scr.hold[tr], scr.lhold[tr], scr.minv[tr], scr.lu[tr], scr.pat[tr],
        scr.reach[tr], scr.here[tr], scr.kv[tr], scr.kh[tr], scr.kst[tr], scr.pk[tr],
    )  # fmt: skip


def run_trials(k0, k1, state, work, lwork, kwork, md, tl, noise, out, scr, ft):
    """Steps k0 <= k < k1 of every trial of the chunk, in parallel across trials;
    ``scr``: the chunk's scratch (:class:`.structures.Scratch`), ``ft`` the run's
    :class:`.structures.Features`.

    The trials are shared among Numba's threads (``numba.get_num_threads()``) as
    Python threads, each calling :func:`steps_exact` or :func:`steps_sampled` (which
    release the GIL) on the next block of trials: no trial reads another's arrays, so
    the numbers do not depend on the threads. Threads rather than a compiled parallel
    loop, because Numba optimises a parallel loop's body again in the loop's function
    and in each function above it: measured on Case 1, that more than doubled the
    compile (149 s, of which the step itself took 71 s, before the flags).
    """
    steps = steps_exact if tl.exact else steps_sampled
    n_trials = state.shape[0]
    args = (k0, k1, state, work, lwork, kwork, md, tl, noise, out, scr, *ft)
    threads = min(nb.get_num_threads(), n_trials)
    if threads <= 1:
        steps(0, n_trials, *args)
        return
    # Blocks of trials taken in turn, so that a thread whose trials fail early takes more.
    block = max(1, n_trials // (4 * threads))
    starts = iter(range(0, n_trials, block))
    lock = threading.Lock()

    def work_on() -> None:
        while True:
            with lock:
                t0 = next(starts, None)
            if t0 is None:
                return
            steps(t0, min(n_trials, t0 + block), *args)

    with ThreadPoolExecutor(max_workers=threads) as pool:
        for job in [pool.submit(work_on) for _ in range(threads)]:
            job.result()
