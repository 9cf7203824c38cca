"""Gains designed from the stability analysis and Monte Carlo: ``encircle tune``.

* :mod:`~encircle.tune.space`: the tunable parameters, their default ranges from
  the analysis, the analysis' verdict on a candidate (constraints), the seed points;
* :mod:`~encircle.tune.objectives`: objectives (metrics of the registry,
  aggregated over common random trials) and one candidate's Monte Carlo batch;
* :mod:`~encircle.tune.search`: the Optuna study, its journal under the output
  folder, the candidates run on Dask as the sweeps' tasks are;
* :mod:`~encircle.tune.outcome`: the best candidate, its validation on fresh
  seeds, ``best.toml``, ``study.nc``, ``study.csv``, ``validation.json``;
* :mod:`~encircle.tune.plots`: the figures (matplotlib; not imported here).

Optuna is an optional dependency (``pip install 'encircle[tune]'``), imported
when a study runs. As with :func:`encircle.sweep`, the function :func:`tune`
has the package's name: after ``import encircle``, ``encircle.tune`` is the
function; reach the modules by import (``from encircle.tune import space``).
"""

from __future__ import annotations

import importlib.util
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ..errors import InputError
from ..progress import ProgressArg
from .outcome import best_candidate, load_study, validation, write_outputs
from .search import (
    Candidate,
    TuneSettings,
    prepare,
    run_study,
    runner,
    settings_of,
    where_to_run,
    with_analysis,
)
from .space import DEFAULT_MARGIN, TUNABLE, judge

if TYPE_CHECKING:
    import xarray as xr

    from ..scenario import Scenario
    from ..sweep.cluster import ClusterProfile

__all__ = ["TUNABLE", "Candidate", "TuneResult", "TuneSettings", "load_study", "tune"]


@dataclass(frozen=True, eq=False)
class TuneResult:
    """What :func:`tune` found.

    Attributes
    ----------
    settings : TuneSettings
    candidates : list of Candidate
        Every candidate, by number.
    best : Candidate
        The chosen candidate (:func:`encircle.tune.outcome.best_candidate`).
    original : Candidate or None
        The scenario's own values, when they were in the ranges.
    validation : dict
        The best and the original side by side on fresh trials, with
        confidence intervals (:func:`encircle.tune.outcome.validation`).
    study : xarray.Dataset
        ``DIR/study.nc``.
    folder : pathlib.Path
    files : list of pathlib.Path
        Every file written (figures included).
    """

    settings: TuneSettings
    candidates: list[Candidate]
    best: Candidate
    original: Candidate | None
    validation: dict[str, Any]
    study: xr.Dataset
    folder: Path
    files: list[Path]

    @property
    def best_scenario(self) -> Scenario:
        """The scenario with the chosen values (``DIR/best.toml``)."""
        assert self.best.verdict.scenario is not None
        return self.best.verdict.scenario


def require_optuna() -> None:
    """Refuse, in one line, a tune without Optuna installed."""
    if importlib.util.find_spec("optuna") is None:
        raise InputError(
            "tune", "needs optuna, not installed; expected the 'tune' extra "
            "(pip install 'encircle[tune]')"
        )  # fmt: skip


def tune(
    scenario: Scenario | Mapping[str, Any] | str | Path,
    out: str | Path,
    *,
    params: Sequence[str] | Mapping[str, Any] | None = None,
    objectives: Sequence[str] | str | None = None,
    trials: int = 20,
    budget: int = 50,
    seed: int = 0,
    margin: float = DEFAULT_MARGIN,
    sampler: str = "auto",
    batch: int | None = None,
    validation_trials: int | None = None,
    seeds: bool = True,
    workers: int | None = None,
    scheduler: Any = None,
    cluster: ClusterProfile | Mapping[str, Any] | str | bool | None = None,
    progress: ProgressArg = None,
    figures: bool = True,
) -> TuneResult:
    """Tune a scenario's gains (or resume a tune) and validate the result.

    Parameters
    ----------
    scenario : Scenario, mapping, path or preset name
    out : path
        The study's folder (resumable: a tune interrupted goes on from what is stored).
    params : list of str or mapping, optional
        Key paths of :data:`~encircle.tune.space.TUNABLE`, each optionally with a
        range ``"vehicles.gain=0.1:2"`` (default ranges from the analysis: see
        :mod:`encircle.tune.space`). Default: ``vehicles.gain``, and ``filter.gain``
        when the filter is on.
    objectives : list of str or str, optional
        ``METRIC[:AGG]`` (see :mod:`encircle.tune.objectives`); several give a
        Pareto front. Default ``settling_time_radius:worst``.
    trials : int
        Monte Carlo trials per candidate, the same for every candidate.
    budget : int
        Candidates in all (infeasible ones included: they cost no simulation).
    seed : int
        Root seed of the study: of the sampler, the search's trials and the
        validation's fresh trials.
    margin : float
        Every spectral radius the analysis checks must be at most 1 - margin.
    sampler : {"auto", "tpe", "gp", "nsga2", "random"}
        ``"auto"``: TPE for one objective, NSGA-II for several (``"gp"`` needs PyTorch).
    batch : int, optional
        Candidates proposed and run together (NSGA-II's population); default 4, 8 for NSGA-II.
        The study depends on it, not on the number of workers.
    validation_trials : int, optional
        Fresh trials of the validation (default ``trials``).
    seeds : bool
        Evaluate the analytic seed point and the scenario's own values first
        (:func:`~encircle.tune.space.seed_points`).
    workers, scheduler, cluster
        Where the candidates run, as for :func:`encircle.sweep`: a local Dask
        cluster (default; ``workers=0`` runs in this process), a scheduler, or
        SLURM/PBS batch jobs.
    progress : bool or callable, optional
        A progress bar (default: on a terminal), or ``progress(done, total)``.
    figures : bool
        Write ``DIR/figures/``.

    Returns
    -------
    TuneResult

    Raises
    ------
    InputError
        Bad settings (an unknown parameter, an empty range, a range with no
        feasible candidate, a budget of 0, ...), or ``out`` holds another tune.
    """
    require_optuna()
    settings = settings_of(
        scenario, params=params, objectives=objectives, trials=trials, budget=budget,
        seed=seed, margin=margin, sampler=sampler, batch=batch,
        validation_trials=validation_trials, seeds=seeds,
    )  # fmt: skip
    folder = Path(out)
    profile = where_to_run(workers, scheduler, cluster)
    prepare(settings, folder)
    # The cluster is reached before the folder is written: a wrong address or a
    # refused batch job leaves nothing behind.
    with runner(settings, workers, scheduler, profile) as run:
        candidates = run_study(settings, folder, run, progress)
        best = best_candidate(candidates, settings.objectives)
        if best is None:
            raise InputError(
                "tune", f"no feasible candidate ran to the end of {len(candidates)}; the study "
                f"is stored in '{folder}' (expected wider ranges or a larger budget)"
            )  # fmt: skip
        assert best.verdict.scenario is not None
        jobs = [(0, best.verdict.scenario.to_dict()), (1, settings.scenario.to_dict())]
        n = settings.validation_trials
        fresh = run(jobs, settings.validation_seed, n) if settings.simulated else {0: None, 1: None}
    own = judge(settings.scenario, settings.margin)
    checked = validation(
        settings,
        with_analysis(settings, best.verdict, fresh[0], n),
        with_analysis(settings, own, fresh[1], n),
    )
    original = next((c for c in candidates if c.label == "original"), None)
    files = write_outputs(settings, candidates, best, checked, folder)
    ds = load_study(folder)
    if figures:
        from .plots import tune_figures
        from .search import open_study, quiet_optuna

        position = [c.number for c in candidates].index(best.number)
        with quiet_optuna():
            study = open_study(settings, folder)
            files += tune_figures(ds, folder / "figures", position, study)
    return TuneResult(settings, candidates, best, original, checked, ds, folder, files)
