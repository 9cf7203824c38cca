"""Parameter sweeps and Monte Carlo studies, in process or on a Dask cluster.

* :mod:`~encircle.sweep.spec`: sweep files, cells, seeds and tasks;
* :mod:`~encircle.sweep.axes`: the values of one axis (lists, ranges, labels);
* :mod:`~encircle.sweep.store`: the output directory (manifest, task files);
* :mod:`~encircle.sweep.assemble`: the stored tasks as one xarray Dataset;
* :mod:`~encircle.sweep.cost`: the cost estimate of a dry run;
* :mod:`~encircle.sweep.cluster`: where the tasks run (local, a scheduler, SLURM/PBS jobs);
* :mod:`~encircle.sweep.execute`: running the tasks, in process or on Dask;
* :mod:`~encircle.sweep.plots`: summary figures (matplotlib; not imported here).

Dask, xarray and matplotlib are imported inside the functions that need them,
so importing this package is light. The function :func:`sweep` has the
package's name: after ``import encircle`` the attribute ``encircle.sweep`` is
the function, so reach the modules by import (``from encircle.sweep import
execute``, ``from encircle.sweep.plots import heatmap``), not by attribute.
"""

from __future__ import annotations

from .assemble import load_sweep
from .axes import Axis
from .cluster import ClusterProfile
from .cost import Cost, estimate_cost
from .execute import run_task, sweep
from .spec import SweepSpec, Task, cell_seed, load_sweep_spec, study_names, study_path

__all__ = [
    "Axis",
    "ClusterProfile",
    "Cost",
    "SweepSpec",
    "Task",
    "cell_seed",
    "estimate_cost",
    "load_sweep",
    "load_sweep_spec",
    "run_task",
    "study_names",
    "study_path",
    "sweep",
]
