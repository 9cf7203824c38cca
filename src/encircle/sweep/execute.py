"""Running a sweep: its tasks in this process or on a Dask cluster, stored as they finish.

A task (:class:`~encircle.sweep.spec.Task`) runs on a worker with
:func:`run_task` and returns small arrays; only this process writes them to
the store, in the order they finish. What is stored is never recomputed, so
an interrupted sweep resumes where it stopped.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Mapping
from concurrent.futures import CancelledError
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ..errors import EncircleError, InputError, NumericalError
from ..metrics import SUMMARY_METRICS
from ..progress import ProgressArg, ProgressBar, ProgressCallback, progress_reporter
from ..scenario import load_scenario
from ..simulate import simulate
from .assemble import assemble
from .cluster import ClusterProfile, Connection, connect, resolve_profile
from .spec import SweepSpec, Task, load_sweep_spec
from .store import Store

if TYPE_CHECKING:
    import xarray as xr

__all__ = ["run_task", "sweep"]


def _finished(trial_metrics: Mapping[str, np.ndarray], n: int) -> dict[str, np.ndarray]:
    """The stored arrays of ``n`` trials that ran to the end."""
    out = {m.name: np.asarray(trial_metrics[m.name], dtype=float) for m in SUMMARY_METRICS}
    out["diverged"] = np.zeros(n, dtype=bool)
    out["divergence_time"] = np.full(n, np.nan)
    return out


def _diverged(time: float) -> dict[str, np.ndarray]:
    """The stored arrays of one trial that raised NumericalError at ``time``."""
    out = {m.name: np.full(1, np.nan) for m in SUMMARY_METRICS}
    out["diverged"] = np.ones(1, dtype=bool)
    out["divergence_time"] = np.array([time])
    return out


def run_task(
    scenario: Mapping[str, Any], seed: int, first_trial: int, stop_trial: int
) -> dict[str, np.ndarray]:
    """Run trials ``first_trial .. stop_trial - 1`` of one cell; their per-trial metrics.

    This is what a Dask worker executes. The run keeps the metrics only
    (``record="metrics"``). When the batch raises
    :class:`~encircle.NumericalError` the trials are rerun one by one, so a
    diverging trial gets NaN metrics and ``diverged = True`` while the
    others keep their numbers (a trial's numbers do not depend on its batch).

    Returns
    -------
    dict of numpy.ndarray, each of shape (stop_trial - first_trial,)
        The metrics of :data:`~encircle.metrics.SUMMARY_METRICS`, plus
        ``diverged`` (bool) and ``divergence_time`` (s, NaN if none).
    """
    sc = load_scenario(scenario)
    n = stop_trial - first_trial
    try:
        res = simulate(sc, trials=n, seed=seed, first_trial=first_trial, record="metrics")
    except NumericalError:
        pass
    else:
        return _finished(res.trial_metrics, n)
    rows: list[dict[str, np.ndarray]] = []
    for i in range(first_trial, stop_trial):
        try:
            one = simulate(sc, trials=1, seed=seed, first_trial=i, record="metrics")
        except NumericalError as exc:
            rows.append(_diverged(exc.time))
        else:
            rows.append(_finished(one.trial_metrics, 1))
    return {name: np.concatenate([r[name] for r in rows]) for name in rows[0]}


def _task_args(spec: SweepSpec, task: Task) -> tuple[dict[str, Any], int, int, int]:
    """The arguments of :func:`run_task` for ``task``."""
    return spec.cell_scenario(task.cell).to_dict(), spec.cell_seed(task.cell), task.first, task.stop


def sweep(
    spec_or_path: SweepSpec | Mapping[str, Any] | str | Path,
    out: str | Path,
    *,
    workers: int | None = None,
    scheduler: Any = None,
    cluster: ClusterProfile | Mapping[str, Any] | str | bool | None = None,
    progress: ProgressArg = None,
    recompute: bool = False,
) -> xr.Dataset:
    """Run a sweep (or resume it) and return its per-trial metrics.

    Parameters
    ----------
    spec_or_path : SweepSpec, mapping, path or study name
        The sweep (see :func:`~encircle.sweep.load_sweep_spec` and ``docs/sweeps.md``).
    out : path
        Output directory; the tasks already stored there are not recomputed.
    workers : int, optional
        Size of the local Dask cluster of worker processes (one thread
        each); default: every core. ``0`` runs in this process without Dask.
    scheduler : str, distributed.Client or cluster, optional
        An existing Dask cluster: a scheduler address such as
        ``"tcp://10.0.0.5:8786"`` (which must answer within
        :data:`~encircle.sweep.cluster.CONNECT_SECONDS`), a ``Client``, or a
        cluster object. Its workers need ``encircle`` installed; they return
        small arrays, and only this process writes to ``out``.
    cluster : {"slurm", "pbs"}, True, mapping or ClusterProfile, optional
        Run on batch jobs (dask-jobqueue): the sweep file's ``[cluster]``
        table, with the system named here (``"slurm"``), or as it is
        (``True``), or with the settings of a mapping on top (``partition``,
        ``account``, ``walltime``, ``cores``, ``memory``, ``jobs``, ``extra``,
        ...: see :class:`~encircle.sweep.cluster.ClusterProfile`). The jobs
        are cancelled when the sweep ends.
    progress : bool or callable, optional
        Show a progress bar with ETA (default: when stderr is a terminal and
        the sweep lasts over a second), or a function ``progress(done, total)``
        called after every stored task.
    recompute : bool
        Compute every cell again when ``out`` holds cells computed by another
        version of the code (another :func:`~encircle.version.numbers_digest`);
        without it such a store is refused, so that one study never mixes the
        numbers of two versions.

    Returns
    -------
    xarray.Dataset
        As :func:`~encircle.load_sweep`; also written to ``out/sweep.nc``.

    Raises
    ------
    ScenarioError
        A bad sweep, or ``out`` holds a different sweep, or cells computed by
        other code (without ``recompute``).
    SchedulerError
        The scheduler cannot be reached, the local cluster cannot start, or
        the batch system refuses the jobs (nothing is written to ``out``).
    ResultFileError
        A stored task file is damaged.
    EncircleError
        Some tasks failed with an unexpected error, or every batch job ended
        before the sweep did; the tasks finished are stored.
    """
    spec = load_sweep_spec(spec_or_path)
    chosen = [n for n, v in (("workers", workers), ("scheduler", scheduler)) if v is not None]
    if cluster is not None and cluster is not False:
        chosen.append("cluster")
    if len(chosen) > 1:
        raise InputError(chosen[0], f"got both {' and '.join(chosen)}, expected at most one")
    if workers is not None and (isinstance(workers, bool) or workers < 0):
        raise InputError("workers", f"got {workers!r}, expected a whole number >= 0")
    profile = None
    if cluster is not None and cluster is not False:
        profile = resolve_profile(spec.cluster, cluster)
    store = Store(out, spec)
    if store.check(recompute=recompute) and store.stale() is not None:
        store.discard_cells()
    store.drop_damaged()
    tasks = spec.tasks()
    done = store.done()
    todo = [t for t in tasks if t not in done]
    if todo:
        total = len(tasks)
        with progress_reporter(
            progress, "sweep", total=total, completed=total - len(todo), unit="tasks"
        ) as report:
            if workers == 0 and scheduler is None and profile is None:
                store.open()
                for task in todo:
                    store.write(task, run_task(*_task_args(spec, task)))
                    report.advance()
            else:
                # Connect before writing anything: a wrong address leaves no folder behind.
                with connect(workers, scheduler, profile) as connection:
                    store.open()
                    _run_dask(spec, store, todo, connection, report)
    store.open()
    ds = assemble(spec, store)
    store.write_result(ds)
    return ds


def _lost_gather(record: logging.LogRecord) -> bool:
    """False for the scheduler's "Couldn't gather keys" record (a job ended under a task)."""
    return not record.getMessage().startswith("Couldn't gather keys")


def _run_dask(
    spec: SweepSpec,
    store: Store,
    todo: list[Task],
    connection: Connection,
    report: ProgressBar | ProgressCallback,
) -> None:
    from distributed import as_completed

    client = connection.client
    failures: list[str] = []
    prefix = f"encircle-sweep-{spec.digest[:12]}"
    futures = {
        client.submit(
            run_task,
            *_task_args(spec, task),
            key=f"{prefix}-{task.cell}-{task.first}",
            pure=False,
        ): task
        for task in todo
    }
    lock = threading.Lock()

    def stop() -> None:
        with lock:
            client.cancel([f for f in futures if not f.done()])

    left = 0
    # A gather that loses the race with a cancelled job is counted below; the
    # scheduler's own log line about it would be a second line on stderr.
    scheduler_log = logging.getLogger("distributed.scheduler")
    scheduler_log.addFilter(_lost_gather)
    try:
        with connection.watch(stop) as watch:
            for fut in as_completed(futures):
                task = futures[fut]
                if fut.status == "cancelled":
                    left += 1
                elif fut.status == "error":
                    span = f"{task.first}..{task.stop - 1}"
                    failures.append(f"cell {task.cell} trials {span}: {fut.exception()!r}")
                else:
                    try:
                        value = fut.result()
                    except CancelledError:
                        # Cancelled between the status check and the gather: the jobs
                        # ended under it, as for a future already marked cancelled.
                        left += 1
                    else:
                        store.write(task, value)
                        report.advance()
                fut.release()
    finally:
        scheduler_log.removeFilter(_lost_gather)
    if left and watch is not None and watch.ended:
        raise EncircleError(
            f"every batch job ended (cancelled, or out of walltime) with {left} of "
            f"{len(spec.tasks())} tasks still to run; the others are stored in {store.dir}: "
            "run the same command again to compute only the rest"
        )
    if failures:
        raise EncircleError(
            f"{len(failures)} task(s) failed (the others are stored; run again to retry): "
            + "; ".join(failures[:3])
        )
