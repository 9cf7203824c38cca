"""Running a sweep: its tasks in this process or on a Dask cluster, stored as they finish.

A task (:class:`~encircle.sweep.spec.Task`) runs on a worker with
:func:`run_task` and returns small arrays; only this process writes them to
the store, in the order they finish. What is stored is never recomputed, so
an interrupted sweep resumes where it stopped.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ..errors import EncircleError, InputError, NumericalError, SchedulerError
from ..metrics import SUMMARY_METRICS
from ..progress import ProgressArg, ProgressBar, ProgressCallback, progress_reporter
from ..scenario import load_scenario
from ..simulate import simulate
from .assemble import assemble
from .spec import SweepSpec, Task, load_sweep_spec
from .store import Store

if TYPE_CHECKING:
    import xarray as xr

__all__ = ["run_task", "sweep"]

#: Seconds to wait for a Dask scheduler to answer.
CONNECT_TIMEOUT = "20s"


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
    progress: ProgressArg = None,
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
        ``"tcp://10.0.0.5:8786"``, a ``Client``, or a cluster object (its
        ``scheduler_address`` is used). Its workers need ``encircle``
        installed; they return small arrays, and only this process writes
        to ``out``.
    progress : bool or callable, optional
        Show a progress bar with ETA (default: when stderr is a terminal and
        the sweep lasts over a second), or a function ``progress(done, total)``
        called after every stored task.

    Returns
    -------
    xarray.Dataset
        As :func:`~encircle.load_sweep`; also written to ``out/sweep.nc``.

    Raises
    ------
    ScenarioError
        A bad sweep, or ``out`` holds a different sweep.
    SchedulerError
        The scheduler cannot be reached, or the local cluster cannot start.
    ResultFileError
        A stored task file is damaged.
    EncircleError
        Some tasks failed with an unexpected error; the others are stored.
    """
    spec = load_sweep_spec(spec_or_path)
    if workers is not None and scheduler is not None:
        raise InputError("workers", "got both workers and scheduler, expected at most one")
    if workers is not None and (isinstance(workers, bool) or workers < 0):
        raise InputError("workers", f"got {workers!r}, expected a whole number >= 0")
    store = Store(out, spec)
    store.open()
    store.drop_damaged()
    tasks = spec.tasks()
    done = store.done()
    todo = [t for t in tasks if t not in done]
    if todo:
        total = len(tasks)
        with progress_reporter(
            progress, "sweep", total=total, completed=total - len(todo), unit="tasks"
        ) as report:
            if workers == 0 and scheduler is None:
                for task in todo:
                    store.write(task, run_task(*_task_args(spec, task)))
                    report.advance()
            else:
                _run_dask(spec, store, todo, workers, scheduler, report)
    ds = assemble(spec, store)
    store.write_result(ds)
    return ds


def _connect(workers: int | None, scheduler: Any) -> tuple[Any, Any, bool]:
    """The Dask client to use, the local cluster started for it (or None), and who owns it."""
    from distributed import Client, LocalCluster

    if scheduler is None:
        try:
            cluster = LocalCluster(
                n_workers=workers or os.cpu_count() or 1,
                threads_per_worker=1,
                processes=True,
                dashboard_address=":0",
            )
        except (OSError, TimeoutError) as exc:
            raise SchedulerError("workers", f"cannot start a local Dask cluster: {exc}") from None
        return Client(cluster), cluster, True
    if isinstance(scheduler, Client):
        return scheduler, None, False
    address = getattr(scheduler, "scheduler_address", scheduler)
    try:
        return Client(address, timeout=CONNECT_TIMEOUT), None, True
    except (OSError, TimeoutError, ValueError) as exc:
        raise SchedulerError(
            "scheduler", f"got {address!r}, cannot connect to a Dask scheduler there: {exc}"
        ) from None


def _run_dask(
    spec: SweepSpec,
    store: Store,
    todo: list[Task],
    workers: int | None,
    scheduler: Any,
    report: ProgressBar | ProgressCallback,
) -> None:
    from distributed import as_completed

    client, cluster, own_client = _connect(workers, scheduler)
    failures: list[str] = []
    try:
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
        for fut in as_completed(futures):
            task = futures[fut]
            if fut.status == "error":
                failures.append(
                    f"cell {task.cell} trials {task.first}..{task.stop - 1}: {fut.exception()!r}"
                )
            else:
                store.write(task, fut.result())
                report.advance()
            fut.release()
    finally:
        if own_client:
            client.close()
        if cluster is not None:
            cluster.close()
    if failures:
        raise EncircleError(
            f"{len(failures)} task(s) failed (the others are stored; run again to retry): "
            + "; ".join(failures[:3])
        )
