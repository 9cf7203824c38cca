"""What a sweep will cost: cells, tasks, agent-steps, and seconds measured on this machine."""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from pathlib import Path

from ..plan import n_steps_of
from .execute import run_task
from .spec import SweepSpec
from .store import MANIFEST, Store

__all__ = ["Cost", "estimate_cost"]

#: Steps of the shortened run that times a task.
TIMED_STEPS = 100


@dataclass(frozen=True)
class Cost:
    """What a sweep will cost.

    Attributes
    ----------
    cells, tasks, trials : int
        Cells, tasks and trials in total.
    agent_steps : int
        Sum over cells of trials x vehicles x integration steps.
    seconds_per_task : float or None
        Measured on this machine for the first cell, scaled to full length.
    todo_tasks : int
        Tasks not yet in the output directory.
    """

    cells: int
    tasks: int
    trials: int
    agent_steps: int
    seconds_per_task: float | None
    todo_tasks: int

    def seconds(self, workers: int) -> float | None:
        """Estimated wall time of the remaining tasks on ``workers`` workers, s."""
        if self.seconds_per_task is None:
            return None
        return self.seconds_per_task * math.ceil(self.todo_tasks / max(1, workers))


def estimate_cost(spec: SweepSpec, *, out: str | Path | None = None, time_it: bool = True) -> Cost:
    """Count cells, tasks and agent-steps; time a shortened run of the first cell.

    The timing runs the first cell with ``trials_per_task`` trials for at most
    :data:`TIMED_STEPS` steps (but at least three controller ticks and one
    sensor period), after one warm-up run so that one-off compilation is not
    counted, and scales it by the number of steps of a full run.
    """
    tasks = spec.tasks()
    agent_steps = 0
    for cell in range(spec.n_cells):
        sc = spec.cell_scenario(cell)
        agent_steps += spec.trials * sc.vehicles.count * n_steps_of(sc)
    todo = len(tasks)
    if out is not None and (Path(out) / MANIFEST).exists():
        store = Store(out, spec)
        store.open()
        todo = len(set(tasks) - store.done())
    per_task = None
    if time_it and tasks:
        sc = spec.cell_scenario(0)
        short = min(sc.duration, max(TIMED_STEPS * sc.dt, 3 * sc.sample_period, sc.sensor.period))
        timed = sc.replace(duration=short)
        n = spec.trials_per_task
        run_task(timed.to_dict(), 0, 0, n)
        start = time.perf_counter()
        run_task(timed.to_dict(), 0, 0, n)
        elapsed = time.perf_counter() - start
        per_task = elapsed * n_steps_of(sc) / n_steps_of(timed)
    return Cost(spec.n_cells, len(tasks), spec.n_cells * spec.trials, agent_steps, per_task, todo)
