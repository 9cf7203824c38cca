r"""Closed-loop simulation of the team, the target and the leaders' filters.

Two modes (``scenario.mode``):

``"exact"``
    The continuous-time controller: (14)-(15) with the algebraic loop
    :math:`MU = q` solved exactly at every Runge-Kutta stage (in closed form
    through dense :math:`M^{-1}` for small teams, sparse LU factors computed once for large
    ones, an iterative solve to a stated tolerance for large ones whose graph
    has cycles), the consensus filter (35) in continuous form, all integrated by
    classical fourth-order Runge-Kutta with fixed step ``dt``. Measurements
    are held over each step.
``"sampled"``
    The digital controller of period ``sample_period`` (docs/paper-notes.md, "The
    sampled controller"):
    at each tick the inputs use current positions and the neighbours' inputs
    of the previous tick, :math:`[v, \omega] = B^{-1}u` is held and the
    unicycle drives exact arcs in between; the filter is its Euler form. The
    state is recorded every ``dt``. Before running, the spectral radius of the
    tick-to-tick map is checked.

State layout: one array of shape (trials, N, 7) with channels
``x, y, theta`` (pose), ``xc_x, xc_y`` (filter state, leaders only),
``Theta_bar, s_bar`` (low-pass states of the speed-adaptive formation)
(:mod:`encircle.layout`).

The step itself is compiled (:mod:`encircle.kernels`, imported on the first
run so that ``import encircle`` stays light); :mod:`encircle.kernels.build`
derives its inputs from the run's :class:`~encircle.plan.Plan`. This module
validates the arguments, chooses the schedule (parallel across trials, or
across vehicles for large teams), processes trials in chunks so that memory
follows what is recorded, calls the kernels and builds the
:class:`~encircle.Result`.

What a run computes before its random draws depends on the scenario alone (the
plan, the stability check, the time grid, the kernels' constants and tables, the
target's columns of the result), so it is kept for the
:data:`SETUP_CACHE_SIZE` scenarios used last (teams of at most
:data:`SETUP_CACHE_MAX_VEHICLES` vehicles), found by the (frozen) scenario
object, or by its fields for a scenario built anew from a preset name, a file
or a mapping: a second call with the same scenario only draws, runs and wraps.
The kept arrays never reach a caller writable: the kernels' own copies stay
inside, the plan's arrays are read-only, and each result gets fresh copies of
the target's columns.

Large teams in sampled mode run renumbered for locality
(:func:`encircle.kernels.build.renumbering`): the kernels see the vehicles in
reverse Cuthill-McKee order, and the records, the failure report and every
output come back in the scenario's numbering, with the same numbers.
"""

from __future__ import annotations

import threading
import warnings
from collections import OrderedDict
from collections.abc import Callable
from typing import Any, Literal, NamedTuple

import numpy as np

from .errors import EncircleWarning, NumericalError, ScenarioError
from .layout import ERROR_VARS, ESTIMATE_TARGET_VARS, ESTIMATE_VARS, TARGET_VARS, VEHICLE_VARS
from .metrics import QUANTILES
from .plan import (
    CHUNK_TRIALS,
    ENSEMBLE_POINTS,
    Plan,
    RunSetup,
    TimeGrid,
    check_run_size,
    check_sampled_stability,
    draw_trials,
    make_plan,
    time_grid,
)
from .results import Result
from .scenario import Scenario, load_scenario
from .targets import Target, TargetState, virtual_target

__all__ = ["simulate"]

#: Teams at least this large run parallel across vehicles (else across trials).
VEHICLE_SCHEDULE_MIN = 1000


def auto_schedule(n: int) -> Literal["trials", "vehicles"]:
    """The schedule ``schedule="auto"`` takes for a team of ``n`` vehicles."""
    return "vehicles" if n >= VEHICLE_SCHEDULE_MIN else "trials"


#: The end of a numerical failure's message: what the error's ``result`` holds.
PARTIAL_NOTE = "the result up to the last good step is kept"
#: Above this many vehicles the sampled stability check is skipped with a warning
#: (an Arnoldi iteration on the 2N x 2N tick map takes longer than the run).
STABILITY_CHECK_LIMIT = 20000
#: Scenarios whose run set-up (:class:`_Prepared`) is kept between calls, the most
#: recently used ...
SETUP_CACHE_SIZE = 4
#: ... among the teams of at most this many vehicles (a larger team's set-up is a small
#: part of its run, and would hold its tables in memory).
SETUP_CACHE_MAX_VEHICLES = 10_000

Record = Literal["full", "metrics"] | int


# ----------------------------------------------------------------- the run
def parse_record(record: Any) -> tuple[str, int]:
    """A :data:`Record` as (kind, K): ``("full", 1)``, ``("metrics", 1)`` or
    ``("every", K)``; a ``ScenarioError`` for anything else."""
    if isinstance(record, str) and record in ("full", "metrics"):
        return record, 1
    if isinstance(record, int | np.integer) and not isinstance(record, bool) and record >= 1:
        return "every", int(record)
    raise ScenarioError(
        "record", f"got {record!r}, expected 'full', 'metrics' or a whole number K >= 1"
    )


def simulate(
    scenario: Scenario | dict[str, Any],
    *,
    trials: int = 1,
    seed: int | None = None,
    first_trial: int = 0,
    target: Target | None = None,
    record: Record = "full",
    progress: Callable[[float], None] | None = None,
    schedule: Literal["auto", "trials", "vehicles"] = "auto",
) -> Result:
    """Simulate the closed loop of (4), (10), (12), (14)-(15) and (34).

    Parameters
    ----------
    scenario : Scenario or mapping
        The run's parameters (validated by :func:`~encircle.load_scenario`).
    trials : int
        Independent trials run side by side (leading axis of every array).
        Trials differ in their random initial poses (when drawn from
        ``vehicles.initial_region``) and measurement noise.
    seed : int, optional
        Root seed; defaults to ``scenario.seed``. Trial ``i`` uses
        ``SeedSequence(seed, spawn_key=(i,))``, so a trial's numbers do not
        depend on how many trials run with it.
    first_trial : int
        Index of the first trial (to rerun trial ``i`` alone, pass ``i``).
    target : Target, optional
        A motion model overriding ``scenario.target``; it is evaluated once
        on the run's time grid before the compiled loop starts.
    record : {"full", "metrics"} or int
        What the result keeps. ``"full"``: every variable of
        :data:`~encircle.results.VEHICLE_VARS` at every step, memory
        ``trials * steps * N * 15 * 8`` bytes. ``K`` (an int): every K-th
        step (times ``0, K dt, 2K dt, ...``), with the summary metrics still
        computed on every step. ``"metrics"``: only the per-trial summary
        metrics (:attr:`Result.trial_metrics`, computed on every step, equal
        to those of a ``"full"`` run) and the ensemble percentiles of the
        worst vehicle's C1-C3 errors at up to 201 instants
        (:attr:`Result.error_quantiles`); memory is independent of N times
        the number of steps.
    progress : callable, optional
        Called with the fraction done, from 0.0 to 1.0, at most about 100 times.
    schedule : {"auto", "trials", "vehicles"}
        Parallelise across trials or across vehicles; ``"auto"`` picks
        vehicles for teams of at least 1000. The numbers do not depend on it.

    Returns
    -------
    Result

    Raises
    ------
    ScenarioError
        Bad parameters, or an unstable sampled setting
        (:class:`~encircle.UnstableSettingError`).
    NumericalError
        The state became non-finite or diverged; ``.result`` keeps the run
        up to the last good step.
    """
    sc = load_scenario(scenario)
    if not isinstance(trials, int) or isinstance(trials, bool) or trials < 1:
        raise ScenarioError("trials", f"got {trials!r}, expected a whole number >= 1")
    if first_trial < 0:
        raise ScenarioError("first_trial", f"got {first_trial!r}, expected >= 0")
    root = sc.seed if seed is None else int(seed)
    if root < 0:
        raise ScenarioError("seed", f"got {root}, expected a non-negative integer")
    kind, every = parse_record(record)
    check_run_size(sc, trials, record)
    if schedule not in ("auto", "trials", "vehicles"):
        raise ScenarioError(
            "schedule", f"got {schedule!r}, expected 'auto', 'trials' or 'vehicles'"
        )
    if sc.changing:
        schedule = _changing_schedule(schedule)
        if kind == "metrics":
            full = simulate(
                sc, trials=trials, seed=root, first_trial=first_trial, target=target,
                progress=progress, schedule=schedule,
            )  # fmt: skip
            return _metrics_only(full)
    prep = _prepared(sc, target, built=sc is not scenario)
    if sc.mode == "sampled" and not sc.allow_unstable and prep.setup.plan.n > STABILITY_CHECK_LIMIT:
        warnings.warn(
            f"vehicles.count: got {prep.setup.plan.n} vehicles, above {STABILITY_CHECK_LIMIT}; "
            "the sampled-mode stability check is skipped (its eigenvalue problem would take "
            "longer than the run); set allow_unstable = true to silence this warning",
            EncircleWarning,
            stacklevel=2,
        )
    # A set-up found by fields belongs to an equal scenario: the result names that one,
    # so that its set-up is the one of its scenario (the analysis reuses it).
    sc = prep.setup.plan.scenario
    return _Run(sc, prep, trials, root, first_trial, kind, every, progress, schedule).execute()


# ------------------------------------------------------------ the run set-up
class _Prepared(NamedTuple):
    """What a run of a scenario computes before its draws: the same on every call.

    ``order``: the kernels' numbering (:func:`encircle.kernels.build.renumbering`),
    run vehicle i being the scenario's vehicle ``order[i]``, or None (the
    scenario's). ``columns``: the target's columns of a result, by what it records
    (filled by the first call that needs them; handed out as copies).
    """

    setup: RunSetup
    grid: TimeGrid
    tl: Any  # kernels.structures.Timeline
    steps: TargetState
    md: Any  # kernels.structures.Model
    order: np.ndarray | None
    asymmetric: bool  # make_plan warned about the leader graph: warn on every call
    columns: dict[tuple[str, int, int], dict[str, np.ndarray]]


class _SetupCache:
    """The :class:`_Prepared` of the last :data:`SETUP_CACHE_SIZE` scenarios.

    A scenario is frozen, so its object identifies what was derived from it; a
    scenario built anew for each call (from a preset name, a file or a mapping) is
    found by its fields (:meth:`Scenario.to_dict`, what scenario equality compares).
    An entry holds its scenario (its plan does), so the object cannot be replaced by
    another with the same id while the entry lives; the entries are bounded by
    number, and only teams of at most :data:`SETUP_CACHE_MAX_VEHICLES` vehicles are
    kept, so that what is kept stays small beside what a run allocates.
    """

    def __init__(self, size: int) -> None:
        self.size = size
        # id -> [scenario, set-up, its fields (computed when first compared)]
        self._items: OrderedDict[int, list[Any]] = OrderedDict()
        self._lock = threading.Lock()

    def get(self, sc: Scenario, by_fields: bool = False) -> _Prepared | None:
        """The kept set-up of ``sc`` itself or, with ``by_fields``, of an equal scenario."""
        with self._lock:
            item = self._items.get(id(sc))
            if item is not None and item[0] is sc:
                self._items.move_to_end(id(sc))
                return item[1]
        if not by_fields or sc.vehicles.count > SETUP_CACHE_MAX_VEHICLES:
            return None
        fields = sc.to_dict()
        with self._lock:
            for key, item in reversed(self._items.items()):
                if item[2] is None:
                    item[2] = item[0].to_dict()
                if item[2] == fields:
                    self._items.move_to_end(key)
                    return item[1]
        return None

    def put(self, sc: Scenario, prep: _Prepared) -> None:
        if sc.vehicles.count > SETUP_CACHE_MAX_VEHICLES:
            return
        with self._lock:
            self._items[id(sc)] = [sc, prep, None]
            self._items.move_to_end(id(sc))
            while len(self._items) > self.size:
                self._items.popitem(last=False)

    def clear(self) -> None:
        with self._lock:
            self._items.clear()

    def __len__(self) -> int:
        return len(self._items)


_CACHE = _SetupCache(SETUP_CACHE_SIZE)


def _prepared(sc: Scenario, target: Target | None, built: bool = False) -> _Prepared:
    """The run set-up of ``sc``: kept from an earlier call, or built (and kept, unless a
    ``target`` overrides the scenario's); ``built``: ``sc`` was built for this call (it
    is looked up by its fields)."""
    if target is None:
        prep = _CACHE.get(sc, by_fields=built)
        if prep is not None:
            if prep.asymmetric:
                prep.setup.plan.filt.warn_if_asymmetric()
            return prep
    from .kernels import build

    plan = make_plan(sc, target)
    stability = None
    if sc.mode == "sampled" and not sc.allow_unstable and plan.n <= STABILITY_CHECK_LIMIT:
        stability = check_sampled_stability(plan)
    grid = time_grid(sc)
    exact = sc.mode == "exact"
    tl, steps = build.timeline(plan, grid, exact)
    order = build.renumbering(plan, exact)
    md = build.model(plan, exact, order)
    asymmetric = sc.filter.enabled and bool(plan.filt.asymmetric_edges())
    prep = _Prepared(
        RunSetup(_read_only(plan), stability), grid, tl, steps, md, order, asymmetric, {}
    )
    if target is None:
        _CACHE.put(sc, prep)
    return prep


def _read_only(plan: Plan) -> Plan:
    """``plan`` with the arrays it made itself read-only: it is shared by every result of
    its scenario (``Result.setup``) and the next runs draw from it."""
    for arr in (plan.r_fixed, plan.law.gains, plan.formation.angles, plan.filt.index):
        arr.setflags(write=False)
    return plan


def _metrics_only(full: Result) -> Result:
    """The metrics-only result of a changing team, from its full record (its C1-C3 metrics
    over the vehicles present are computed from the signals, not in the kernels)."""
    n_steps = full.time.size - 1
    ens_every = max(1, -(-n_steps // (ENSEMBLE_POINTS - 1)))
    idx = np.arange(0, full.time.size, ens_every)
    counts = {k: v for k, v in (full.counts or {}).items()}
    summary = {k: v for k, v in full.trial_metrics.items() if k not in counts}
    quant = {name: q[:, idx] for name, q in full.error_quantiles.items()}
    return Result(
        full.scenario,
        full.seed,
        full.first_trial,
        full.time[idx],
        {name: full.data[name][idx] for name in TARGET_VARS},
        complete=full.complete,
        message=full.message,
        record="metrics",
        summary=summary,
        quantiles=quant,
        trial_count=full.trials,
        counts=counts,
    )


def _changing_schedule(schedule: str) -> Literal["auto", "trials", "vehicles"]:
    """The schedule of a changing team: as asked (its exact mode has at most
    :data:`~encircle.scenario.schema.MAX_CHANGING_EXACT` vehicles)."""
    if schedule not in ("auto", "trials", "vehicles"):
        raise ScenarioError(
            "schedule", f"got {schedule!r}, expected 'auto', 'trials' or 'vehicles'"
        )
    return schedule  # type: ignore[return-value]


class _Run:
    """One call of :func:`simulate`: chunks, kernel calls and the result."""

    def __init__(
        self,
        sc: Scenario,
        prep: _Prepared,
        trials: int,
        root: int,
        first_trial: int,
        kind: str,
        every: int,
        progress: Callable[[float], None] | None,
        schedule: str,
    ) -> None:
        plan = prep.setup.plan
        self.plan = plan
        self.prep = prep
        #: What the run computed before its first step, kept on the result.
        self.setup = prep.setup
        self.sc = sc
        self.trials = trials
        self.root = root
        self.first_trial = first_trial
        self.kind = kind
        self.every = every
        self.progress = progress
        if schedule == "auto":
            schedule = auto_schedule(plan.n)
        self.schedule = schedule
        self.grid = prep.grid
        self.n_steps = self.grid.n_steps
        self.time = self.grid.time
        self.tl, self.steps, self.md = prep.tl, prep.steps, prep.md
        self.order = prep.order
        self.n_tail = int(self.tl.tail.sum())
        self.n_half = int(self.tl.half.sum())
        self.ens_every = max(1, -(-self.n_steps // (ENSEMBLE_POINTS - 1)))
        self.n_rec = 0 if kind == "metrics" else self.n_steps // every + 1
        self.m = int(plan.leaders.size)
        self.erec: np.ndarray | None = None

    # ----------------------------------------------------------- chunk inputs
    def _chunk_inputs(self, c0: int, c1: int) -> tuple[np.ndarray, np.ndarray, Any]:
        draws = draw_trials(
            self.plan, self.grid, self.root, self.first_trial + c0, c1 - c0,
            sample_r=self.tl.sample_r,
        )  # fmt: skip
        # The kernels add the noise to the target's samples themselves.
        noise = draws.noise if draws.noise is not None else np.zeros((1, 1, 1, 2))
        self.redraws[c0:c1] = draws.redraws
        state = draws.state if self.order is None else draws.state[:, self.order]
        return np.ascontiguousarray(state), np.ascontiguousarray(noise), draws.links

    def execute(self) -> Result:
        from .kernels import build
        from .kernels.iterative import NKST
        from .kernels.trials import run_trials
        from .kernels.vehicles import run_vehicles

        n, trials = self.plan.n, self.trials
        # A changing team's metrics come from the record (Result.trial_metrics).
        metrics = self.kind != "full" and not self.sc.changing
        n_e = self.n_steps // self.ens_every + 1 if metrics else 0
        out = build.outputs(
            self.plan,
            trials,
            self.n_rec,
            n_e,
            every=self.every,
            metrics=metrics,
            ens_every=self.ens_every,
        )
        fail = out.fail
        self.erec = out.erec
        self.poses = np.full((trials, 3), np.nan)
        #: The iterative solve's status (kernels.iterative.KST_*) of each failed trial.
        self.solves = np.zeros((trials, NKST))
        self.redraws = np.zeros(trials, dtype=np.int64)
        chunk = trials if self.kind == "full" and self.schedule == "trials" else CHUNK_TRIALS
        chunk = max(1, min(chunk, trials))
        starts = list(range(0, trials, chunk))
        segments = 1
        if self.progress is not None:
            segments = max(1, min(self.n_steps + 1, 100 // len(starts)))
        bounds = np.linspace(0, self.n_steps + 1, segments + 1).round().astype(int)
        ft = build.features(self.md, self.tl, out)
        limit = self.n_steps + 1
        done = 0
        if self.progress is not None:
            self.progress(0.0)
        for c0 in starts:
            c1 = min(trials, c0 + chunk)
            state, noise, links = self._chunk_inputs(c0, c1)
            work, lwork, kwork = build.work_arrays(c1 - c0, n, self.m, self.tl.exact == 1)
            packed = self.schedule == "vehicles" and self.tl.exact == 0
            scr = build.scratch(self.plan, self.md, c1 - c0, links, packed=packed)
            part = out if (c0, c1) == (0, trials) else build.chunk_outputs(out, c0, c1)
            for s in range(segments):
                lo, hi = int(bounds[s]), min(int(bounds[s + 1]), limit)
                if lo < hi:
                    args = (lo, hi, state, work, lwork, kwork, self.md, self.tl, noise, part, scr)
                    if self.schedule == "trials":
                        run_trials(*args, ft)
                    else:
                        run_vehicles(*args, ft)
                bad = fail[c0:c1, 0]
                if (bad >= 0).any():
                    limit = min(limit, int(bad[bad >= 0].min()))
                    for j in np.flatnonzero(bad >= 0):
                        self.poses[c0 + j] = state[j, fail[c0 + j, 1], :3]
                        self.solves[c0 + j] = scr.kst[j]
                done += 1
                if self.progress is not None:
                    self.progress(done / (len(starts) * segments))
        summary = None
        if metrics:
            summary = self._summary(out.acc, out.lastbad, out.fsq)
            summary["target_velocity_rmse"] = self._velocity_rmse(out.vsq)
            summary.update(self._body_metrics(out))
        counts = {
            "safety_infeasible": out.infeas.astype(float),
            "start_redraws": self.redraws.astype(float),
        }
        if metrics and self.sc.safety.enabled:
            # On the fly only (the stall test needs the filter's status, never recorded).
            counts["safety_deadlocks"] = out.dead.astype(float)
        quant = None
        if self.kind == "metrics":
            quant = self._quantiles(out.ens, n_e)
        rec = out.rec
        if self.order is not None:
            # Back to the scenario's numbering: its vehicle j ran as vehicle inverse[j].
            inverse = np.argsort(self.order)
            rec = rec[..., inverse]
            fail[:, 1] = np.where(fail[:, 1] >= 0, self.order[fail[:, 1]], -1)
        if limit <= self.n_steps:
            self._fail(fail, limit, rec, out.ens, summary)
        return self._result(rec, summary, quant, self.n_steps + 1, counts=counts)

    # --------------------------------------------------------------- outputs
    def _body_metrics(self, out: Any) -> dict[str, np.ndarray]:
        """The body metrics (:data:`~encircle.metrics.SAFETY_METRICS`) from the kernels' minima;
        NaN with ``safety.body_metrics = false``, where the kernels skip them."""
        if not self.sc.safety.body_metrics:
            nan = np.full(out.sep.shape, np.nan)
            return {"min_separation": nan, "min_target_distance": nan, "collisions": nan}
        return {
            "min_separation": np.sqrt(out.sep),
            "min_target_distance": np.sqrt(out.tdist),
            "collisions": out.ncoll.astype(float),
        }

    def _summary(self, acc: np.ndarray, lastbad: np.ndarray, fsq: np.ndarray) -> dict[str, Any]:
        """The summary metrics (:data:`~encircle.metrics.SUMMARY_METRICS`) from the sums."""
        out: dict[str, np.ndarray] = {}
        for e, var in enumerate(ERROR_VARS):  # acc rows: |C1|, |C2|, |C3|
            out[f"final_max_abs_{var}"] = (acc[:, e] / self.n_tail).max(axis=1)
        t = self.time
        settle = np.full(lastbad.shape, np.nan)
        settle[lastbad < 0] = t[0]
        ok = (lastbad >= 0) & (lastbad < t.size - 1)
        settle[ok] = t[lastbad[ok] + 1]
        out["settling_time_radius"] = settle
        if self.plan.filter_on:
            out["filter_rmse"] = np.sqrt(fsq / (self.n_half * self.m))
        else:
            out["filter_rmse"] = np.full(lastbad.shape, np.nan)
        return out

    def _velocity_rmse(self, vsq: np.ndarray) -> np.ndarray:
        """``target_velocity_rmse`` from the kernels' sums of squared errors (NaN when off)."""
        if self.sc.filter.target_velocity != "estimated":
            return np.full(vsq.shape, np.nan)
        return np.sqrt(vsq / (self.n_half * self.m))

    def _quantiles(self, ens: np.ndarray, n_e: int) -> dict[str, np.ndarray]:
        """Ensemble percentiles of the worst vehicle's C1-C3 errors at the first n_e instants."""
        return {
            var: np.quantile(ens[:, e, :n_e], QUANTILES, axis=0)
            for e, var in enumerate(ERROR_VARS)  # ens rows: max |C1|, |C2|, |C3|
        }

    def _result(
        self,
        rec: np.ndarray,
        summary: dict[str, np.ndarray] | None,
        quant: dict[str, np.ndarray] | None,
        upto: int,
        *,
        message: str = "",
        counts: dict[str, np.ndarray] | None = None,
    ) -> Result:
        """The result of steps ``< upto``."""
        if self.kind == "metrics":
            idx = np.arange(0, upto, self.ens_every)
        else:
            idx = np.arange(0, upto, self.every)
        data: dict[str, np.ndarray] = {}
        if self.kind != "metrics":
            for v, name in enumerate(VEHICLE_VARS):
                data[name] = rec[:, v, : idx.size]
        steps = self.steps
        erec = self.erec
        if erec is not None and erec.shape[2] > 0:
            # The leaders' estimates, NaN for followers (like the measurements).
            for v, name in enumerate(ESTIMATE_VARS):
                arr = np.full((self.trials, idx.size, self.plan.n), np.nan)
                arr[:, :, self.plan.leaders] = erec[:, v, : idx.size]
                data[name] = arr
            for c, name in enumerate(ESTIMATE_TARGET_VARS):
                data[name] = np.ascontiguousarray(steps.v[idx, c])
        for name, col in self._target_columns(idx, upto == self.n_steps + 1).items():
            data[name] = col.copy()  # the kept columns stay the run set-up's
        if quant is not None:
            quant = {name: q[:, : idx.size] for name, q in quant.items()}
        record: str | int = self.kind if self.kind != "every" else self.every
        return Result(
            self.sc,
            self.root,
            self.first_trial,
            self.time[idx],
            data,
            complete=upto == self.n_steps + 1,
            message=message,
            record=record,
            summary=summary,
            quantiles=quant,
            trial_count=self.trials,
            counts=counts,
            setup=self.setup,
        )

    def _target_columns(self, idx: np.ndarray, keep: bool) -> dict[str, np.ndarray]:
        """The target's columns (:data:`~encircle.layout.TARGET_VARS`) at the steps ``idx``;
        with ``keep`` (a complete run) kept in the run set-up for the next calls."""
        key = (self.kind, self.every, int(idx.size))
        cols = self.prep.columns.get(key) if keep else None
        if cols is None:
            steps = self.steps
            rv, _ = virtual_target(
                TargetState(steps.r[idx], steps.v[idx], steps.theta[idx], steps.omega[idx]),
                self.plan.vehicle.alpha,
                self.plan.vehicle.beta,
            )
            values = (steps.r[idx, 0], steps.r[idx, 1], steps.theta[idx], rv[:, 0], rv[:, 1])
            cols = {
                name: np.ascontiguousarray(col)
                for name, col in zip(TARGET_VARS, values, strict=True)
            }
            if keep:
                self.prep.columns[key] = cols
        return cols

    def _fail(
        self,
        fail: np.ndarray,
        limit: int,
        rec: np.ndarray,
        ens: np.ndarray,
        summary: dict[str, np.ndarray] | None,
    ) -> None:
        from .kernels import iterative as itr

        trial = int(np.flatnonzero(fail[:, 0] == limit)[0])
        vehicle = int(fail[trial, 1])
        t = float(self.time[limit])
        pose = self.poses[trial]
        what = "became non-finite" if not np.isfinite(pose).all() else "diverged"
        msg = (
            f"numerical failure at t = {t:.4g} s: vehicle {vehicle + 1} (trial "
            f"{self.first_trial + trial}) {what}, pose {np.array2string(pose, precision=4)}; "
            f"{PARTIAL_NOTE}"
        )
        solve = self.solves[trial]
        if solve[itr.KST_FAILED]:
            why = itr.failure_message(
                self.sc.network, vehicle, float(solve[itr.KST_RESIDUAL]),
                int(solve[itr.KST_ITERATIONS]), self.md.solver.tol,
            )  # fmt: skip
            msg = (
                f"numerical failure at t = {t:.4g} s (trial {self.first_trial + trial}): {why}; "
                f"{PARTIAL_NOTE}"
            )
        quant = None
        if self.kind == "metrics":
            quant = self._quantiles(ens, -(-limit // self.ens_every))
        nan_summary = None
        if summary is not None:
            nan_summary = {name: np.full(self.trials, np.nan) for name in summary}
        partial = self._result(rec, nan_summary, quant, limit, message=msg)
        raise NumericalError(
            msg, time=t, vehicle=vehicle + 1, trial=self.first_trial + trial, result=partial
        )
