"""Compile ahead: fill Numba's cache with the kernels that later runs will use.

A run compiles the kernels of the features it uses (its mode, schedule, solve, safety
filter, team, estimates and record kind), once, into Numba's on-disk cache; a fresh
environment (a new install, a CI machine, a cluster image) pays that on its first runs.
:func:`compile_kernels` pays it up front and in parallel. Each job is one short
:func:`~encircle.simulate` of a scenario (:func:`short_run`: two steps, or one sensor
period), which compiles the signatures a run of any length or number of trials of it
would, with one record kind on one schedule. The jobs run in worker processes, grouped
by schedule and mode (:func:`compile_kernels`), which fill one cache at once: the
kernels' cache lock
(:func:`encircle.kernels._jit.cache_lock`) makes that safe.

Without scenarios, the jobs are every preset with a full record and with the metrics
only, on the schedule its team takes, and each preset mode with the metrics on the
vehicle schedule that large teams take (:func:`default_jobs`).
"""

from __future__ import annotations

import multiprocessing
import os
import time
import warnings
from collections.abc import Callable, Iterable, Mapping, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from typing import TYPE_CHECKING, Any, Literal, NamedTuple

from .compile_notice import expected_compile_seconds
from .errors import InputError, NumericalError, ScenarioError

if TYPE_CHECKING:
    from .scenario import Scenario
    from .simulate import Record

__all__ = [
    "RECORDS",
    "CompileJob",
    "CompiledJob",
    "compile_kernels",
    "default_jobs",
    "scenario_jobs",
    "short_run",
]

Schedule = Literal["trials", "vehicles"]

#: The record kinds compiled by default: the full record and the metrics only.
RECORDS: tuple[Record, ...] = ("full", "metrics")


class CompileJob(NamedTuple):
    """One run whose kernels are to be compiled: a scenario, a record kind, a schedule."""

    scenario: Scenario
    record: Record  # "full", "metrics" or K (every K-th step)
    schedule: Schedule


class CompiledJob(NamedTuple):
    """A job done: its scenario's name, record kind and schedule, and its wall time, s."""

    name: str
    record: Record
    schedule: Schedule
    seconds: float


def short_run(sc: Scenario) -> Scenario:
    """``sc`` cut to the shortest run the scenario rules allow: two steps, or one sensor
    period when that is longer, or two steps past a changing team's last change (which
    must lie inside the run); ``sc`` itself where the rules refuse the cut.

    Its kernels are those of ``sc``: the features a run compiles depend on its model
    and record kind, not on its length.
    """
    ends = [2 * sc.dt, sc.sensor.period]
    if sc.changing:
        ends.append(max((e.start for e in sc.epochs), default=0.0) + 2 * sc.dt)
    try:
        return sc.replace(duration=min(sc.duration, max(ends)))
    except ScenarioError:
        return sc


def default_jobs(records: Sequence[Record] = RECORDS) -> list[CompileJob]:
    """Every preset with each record kind (on the schedule its team takes), and each of
    the presets' modes with the metrics on the vehicle schedule that large teams take."""
    from .scenario import load_scenario, preset_names

    presets = [load_scenario(name) for name in preset_names()]
    modes = {sc.mode: sc for sc in reversed(presets)}  # the first preset of each mode
    big = [CompileJob(sc, "metrics", "vehicles") for sc in modes.values()]
    return scenario_jobs(presets, records) + big


def scenario_jobs(
    scenarios: Iterable[Scenario], records: Sequence[Record] = RECORDS
) -> list[CompileJob]:
    """Each scenario with each record kind, on the schedule its team takes."""
    from .simulate import auto_schedule

    return [
        CompileJob(sc, record, auto_schedule(sc.vehicles.count))
        for sc in scenarios
        for record in records
    ]


def _group_key(job: CompileJob) -> tuple[str, str]:
    return (job.schedule, job.scenario.mode)


def _expected_seconds(job: CompileJob) -> int:
    return expected_compile_seconds(job.schedule, job.scenario.mode)


def compile_one(job: CompileJob) -> CompiledJob:
    """Run ``job``'s short run (compiling what it needs), in this process."""
    from .simulate import simulate

    t0 = time.perf_counter()
    with warnings.catch_warnings():
        # The short run's warnings (an unstable setting, say) are the full run's to give.
        warnings.simplefilter("ignore")
        try:
            simulate(short_run(job.scenario), record=job.record, schedule=job.schedule)
        except NumericalError:
            pass  # it stopped on a bad state: its kernels are compiled all the same
    return CompiledJob(job.scenario.name, job.record, job.schedule, time.perf_counter() - t0)


def compile_kernels(
    scenarios: Iterable[Scenario | str | Mapping[str, Any]] | None = None,
    *,
    records: Sequence[Record] = RECORDS,
    processes: int | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> list[CompiledJob]:
    """Compile the kernels that runs of ``scenarios`` will use into Numba's cache, in
    ``processes`` worker processes at once.

    Parameters
    ----------
    scenarios : iterable of Scenario, preset name, file or mapping, optional
        The scenarios (:func:`~encircle.load_scenario`), each with each of ``records``
        (:func:`scenario_jobs`); without them, :func:`default_jobs`.
    records : sequence of {"full", "metrics"} or int
        The record kinds the runs will use (each compiles its own kernels).
    processes : int, optional
        Worker processes (default: the machine's cores; at most one per group of jobs of
        one schedule and mode, :func:`_groups`); 1 runs the jobs one after the other in
        this process.
    progress : callable, optional
        Called as ``progress(done, total)`` after each job.

    Returns
    -------
    list of CompiledJob
        The jobs in the order they finished, each with its wall time (a job whose
        kernels an earlier job of its group compiled takes milliseconds).

    Raises
    ------
    InputError
        ``processes`` is not a whole number >= 1 (a ``ScenarioError`` for a scenario
        that does not load, or a record kind that is none of the three).
    """
    from .scenario import load_scenario
    from .simulate import parse_record

    for kind in records:
        parse_record(kind)
    if scenarios is None:
        todo = default_jobs(records)
    else:
        todo = scenario_jobs([load_scenario(sc) for sc in scenarios], records)
    if processes is None:
        processes = os.cpu_count() or 1
    if isinstance(processes, bool) or not isinstance(processes, int) or processes < 1:
        raise InputError("processes", f"got {processes!r}, expected a whole number >= 1")
    groups = _groups(todo)
    done: list[CompiledJob] = []

    def finished(batch: list[CompiledJob]) -> None:
        for item in batch:
            done.append(item)
            if progress is not None:
                progress(len(done), len(todo))

    if processes == 1 or len(groups) <= 1:
        for group in groups:
            for job in group:
                finished([compile_one(job)])
        return done
    # Spawned, not forked: a fork of a process that has started threads (Numba's, a
    # progress bar's) can hold their locks forever.
    context = multiprocessing.get_context("spawn")
    workers = min(processes, len(groups))
    with ProcessPoolExecutor(max_workers=workers, mp_context=context) as pool:
        for future in as_completed([pool.submit(_compile_group, g) for g in groups]):
            finished(future.result())
    return done


def _groups(jobs: list[CompileJob]) -> list[list[CompileJob]]:
    """The jobs by schedule and mode, the longest group first (by
    :func:`~encircle.compile_notice.expected_compile_seconds`).

    Each group runs in one worker, one job after the other: the jobs of a group share
    most of their compiled functions (the phases, the sweeps), which the later ones
    then find compiled.
    """
    groups: dict[tuple[str, str], list[CompileJob]] = {}
    for job in jobs:
        groups.setdefault(_group_key(job), []).append(job)
    return sorted(groups.values(), key=lambda g: sum(map(_expected_seconds, g)), reverse=True)


def _compile_group(jobs: list[CompileJob]) -> list[CompiledJob]:
    return [compile_one(job) for job in jobs]
