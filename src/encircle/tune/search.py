"""The search: Optuna's samplers over the analysis' space, candidates run on Dask.

A tune is a sequence of batches of :attr:`TuneSettings.batch` candidates. Each
batch is asked of the sampler whole (the sampler re-seeded for every candidate
from the tune's seed and the candidate's number), judged by the analysis
(:func:`~encircle.tune.space.judge`), its feasible candidates run at once (a
local Dask cluster by default, the cluster machinery of the sweeps), and told
whole when every candidate has finished. What a sampler sees when it proposes
candidate n is therefore fixed by the seed and n: the study is the same on one
worker or many, and after any interruption.

The study lives in ``DIR``:

``study.journal``
    Optuna's journal storage: every candidate, its parameters, constraints and
    objective values; an interrupted tune reopens it and goes on.
``candidates/NNNNN.npz``
    The per-trial metrics of each candidate run, written as it finishes (a
    candidate evaluated before an interruption is not run again).
``tune.json``
    The settings; a folder holding a different tune is refused.
``study.nc``, ``study.csv``, ``best.toml``, ``validation.json``, ``figures/``
    What the user gets (:mod:`encircle.tune.outcome`), written at the end.
"""

from __future__ import annotations

import functools
import hashlib
import io
import json
import math
import warnings
from collections.abc import Callable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

import numpy as np

from ..errors import EncircleError, InputError
from ..files import atomic_write
from ..jsondata import to_json_data
from ..progress import ProgressArg, progress_reporter
from ..scenario import Scenario, load_scenario
from ..sweep.cluster import ClusterProfile, connect, resolve_profile
from ..sweep.spec import cell_seed
from ..version import __version__
from .objectives import ANALYSIS_METRICS, Objective, evaluate, parse_objectives
from .space import (
    DEFAULT_MARGIN,
    Space,
    Verdict,
    judge_values,
    parse_params,
    seed_points,
)

if TYPE_CHECKING:
    import optuna

__all__ = [
    "Candidate",
    "Runner",
    "TuneSettings",
    "open_study",
    "prepare",
    "quiet_optuna",
    "run_study",
    "runner",
    "settings_of",
    "where_to_run",
    "with_analysis",
]

STUDY_NAME = "encircle-tune"
JOURNAL = "study.journal"
SETTINGS = "tune.json"
CANDIDATES = "candidates"
#: Samplers by name; "auto": TPE for one objective, NSGA-II for several.
SAMPLERS = ("auto", "tpe", "gp", "nsga2", "random")
#: Most grid points judged to find out whether a space holds any feasible candidate.
FEASIBILITY_GRID = 256
#: Largest budget and trial count accepted.
MAX_BUDGET = 100_000
MAX_TRIALS = 1_000_000


@dataclass(frozen=True)
class TuneSettings:
    """Everything that decides a study (its digest guards the folder)."""

    scenario: Scenario
    space: Space
    objectives: tuple[Objective, ...]
    trials: int
    budget: int
    seed: int
    margin: float
    sampler: str
    batch: int
    validation_trials: int
    seeds: bool = True

    def to_dict(self) -> dict[str, Any]:
        return {
            "scenario": self.scenario.to_dict(),
            "params": [
                {"key": p.key, "low": p.low, "high": p.high, "log": p.log, "step": p.step}
                for p in self.space.parameters
            ],
            "objectives": [o.name for o in self.objectives],
            "trials": self.trials,
            "budget": self.budget,
            "seed": self.seed,
            "margin": self.margin,
            "sampler": self.sampler,
            "batch": self.batch,
            "validation_trials": self.validation_trials,
            "seeds": self.seeds,
        }

    @property
    def digest(self) -> str:
        text = json.dumps(to_json_data(self.to_dict()), sort_keys=True)
        return hashlib.sha256(text.encode()).hexdigest()

    @property
    def search_seed(self) -> int:
        """Root seed of the trials every candidate runs (common random numbers)."""
        return cell_seed(self.seed, 0)

    @property
    def validation_seed(self) -> int:
        """Root seed of the fresh trials of the validation (never searched on)."""
        return cell_seed(self.seed, 1)

    def sampler_seed(self, number: int) -> int:
        """The sampler's seed when it proposes candidate ``number`` (32 bits, Optuna's)."""
        state = np.random.SeedSequence(self.seed, spawn_key=(2, number)).generate_state(1)
        return int(state[0])

    @property
    def simulated(self) -> bool:
        """Whether candidates run Monte Carlo trials (an objective needs them)."""
        return any(o.simulated for o in self.objectives)

    @property
    def effort(self) -> bool:
        return any(o.metric == "control_effort" for o in self.objectives)


def _whole(value: Any, name: str, low: int, high: int) -> int:
    if (
        isinstance(value, bool)
        or not isinstance(value, int | np.integer)
        or not low <= value <= high
    ):
        raise InputError(name, f"got {value!r}, expected a whole number from {low} to {high}")
    return int(value)


def settings_of(
    scenario: Scenario | Mapping[str, Any] | str | Path,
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
) -> TuneSettings:
    """The validated settings of a tune (every argument as :func:`encircle.tune`).

    Raises
    ------
    InputError
        One line naming the argument.
    """
    sc = load_scenario(scenario)
    budget = _whole(budget, "budget", 1, MAX_BUDGET)
    trials = _whole(trials, "trials", 1, MAX_TRIALS)
    seed = _whole(seed, "seed", 0, 2**63 - 1)
    if isinstance(margin, bool) or not isinstance(margin, int | float) or not 0 < margin < 1:
        raise InputError("margin", f"got {margin!r}, expected a number with 0 < margin < 1")
    if sampler not in SAMPLERS:
        raise InputError("sampler", f"got {sampler!r}, expected one of {', '.join(SAMPLERS)}")
    objs = parse_objectives(objectives)
    if sampler == "auto":
        sampler = "tpe" if len(objs) == 1 else "nsga2"
    if sampler in ("tpe", "gp") and len(objs) > 1 and sampler == "gp":
        raise InputError("sampler", "got 'gp' with several objectives, expected one objective")
    if sampler == "gp":
        import importlib.util

        if importlib.util.find_spec("torch") is None:
            raise InputError(
                "sampler", "got 'gp', which needs PyTorch (not installed); expected tpe"
            )
    space = parse_params(sc, params, float(margin))
    if batch is None:
        batch = 8 if sampler == "nsga2" else 4
    batch = _whole(batch, "batch", 1, 10_000)
    if sampler == "nsga2" and batch < 2:
        raise InputError("batch", f"got {batch}, expected at least 2 (NSGA-II's population)")
    vtrials = trials if validation_trials is None else validation_trials
    vtrials = _whole(vtrials, "validation_trials", 1, MAX_TRIALS)
    return TuneSettings(
        sc, space, objs, trials, budget, seed, float(margin), sampler, batch, vtrials, bool(seeds)
    )


# ------------------------------------------------------------------ candidates
@dataclass
class Candidate:
    """One candidate of a study.

    Attributes
    ----------
    number : int
        Optuna's trial number (0-based, in the order proposed).
    label : str
        ``"analytic"``, ``"original"`` (the scenario's own values) or ``"sampled"``.
    params : dict of str to float
        Key path to value.
    verdict : Verdict
        The analysis' judgement.
    metrics : dict of str to numpy.ndarray or None
        Per-trial metrics (None: not run, infeasible).
    values : tuple of float or None
        The objectives' values (None: infeasible).
    """

    number: int
    label: str
    params: dict[str, float]
    verdict: Verdict
    metrics: dict[str, np.ndarray] | None = None
    values: tuple[float, ...] | None = None

    @property
    def state(self) -> str:
        """``"infeasible"``, ``"diverged"`` (a trial diverged) or ``"feasible"``."""
        if not self.verdict.feasible:
            return "infeasible"
        if self.metrics is not None and bool(np.any(self.metrics["diverged"])):
            return "diverged"
        return "feasible"


def _candidate_file(folder: Path, number: int) -> Path:
    return folder / CANDIDATES / f"{number:05d}.npz"


def _write_metrics(
    folder: Path, number: int, params: Mapping[str, float], m: Mapping[str, Any]
) -> None:
    buf = io.BytesIO()
    keys = sorted(params)
    arrays: dict[str, Any] = {k: np.asarray(v) for k, v in m.items()}
    arrays["__params__"] = np.array([params[k] for k in keys])
    arrays["__keys__"] = np.array(keys)
    np.savez(buf, **arrays)
    atomic_write(_candidate_file(folder, number), buf.getvalue())


def _read_metrics(
    folder: Path, number: int, params: Mapping[str, float]
) -> dict[str, np.ndarray] | None:
    """The stored metrics of ``number``, or None (absent, damaged, or for other parameters)."""
    path = _candidate_file(folder, number)
    if not path.is_file():
        return None
    try:
        with np.load(path) as data:
            keys = [str(k) for k in data["__keys__"]]
            vals = data["__params__"]
            if keys != sorted(params) or not np.array_equal(vals, [params[k] for k in keys]):
                return None
            return {k: data[k] for k in data.files if not k.startswith("__")}
    except (OSError, ValueError, KeyError):
        return None


# ------------------------------------------------------------------ Optuna
def _distributions(space: Space) -> dict[str, Any]:
    import optuna.distributions as od

    out: dict[str, Any] = {}
    for p in space.parameters:
        if p.step is not None:
            lo = round(p.low / p.step)
            hi = round(p.high / p.step)
            out[p.key] = od.FloatDistribution(lo * p.step, hi * p.step, step=p.step)
        else:
            out[p.key] = od.FloatDistribution(p.low, p.high, log=p.log)
    return out


def _constraints(settings: TuneSettings, trial: optuna.trial.FrozenTrial) -> Sequence[float]:
    """Optuna's constraint values of ``trial`` (feasible when all <= 0): the analysis'."""
    params = _trial_params(trial, settings.space)
    return judge_values(settings.scenario, settings.space, params, settings.margin).values()


def _sampler(settings: TuneSettings, number: int) -> Any:
    import optuna

    seed = settings.sampler_seed(number)
    constraints = functools.partial(_constraints, settings)
    if settings.sampler == "tpe":
        startup = max(1, min(10, settings.budget // 4))
        return optuna.samplers.TPESampler(
            seed=seed, n_startup_trials=startup, multivariate=True, constraints_func=constraints
        )
    if settings.sampler == "gp":
        return optuna.samplers.GPSampler(seed=seed, constraints_func=constraints)
    if settings.sampler == "nsga2":
        return optuna.samplers.NSGAIISampler(
            seed=seed, population_size=settings.batch, constraints_func=constraints
        )
    return optuna.samplers.RandomSampler(seed=seed)


@contextmanager
def quiet_optuna() -> Any:
    import optuna

    level = optuna.logging.get_verbosity()
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
        # Optuna 5 deprecates the samplers' constraints_func (kept until 7) for
        # Trial.set_constraint, which a resumed study cannot call on the trials an
        # interrupted run asked.
        warnings.filterwarnings("ignore", "`constraints_func`", FutureWarning)
        # Every objective is told as one to minimise or maximise by its direction.
        warnings.filterwarnings("ignore", "PedAnovaImportanceEvaluator", UserWarning)
        try:
            yield
        finally:
            optuna.logging.set_verbosity(level)


def open_study(settings: TuneSettings, folder: Path) -> optuna.Study:
    import optuna
    from optuna.storages import JournalStorage
    from optuna.storages.journal import JournalFileBackend

    storage = JournalStorage(JournalFileBackend(str(folder / JOURNAL)))
    directions: list[Literal["minimize", "maximize"]] = [
        "maximize" if o.maximize else "minimize" for o in settings.objectives
    ]
    return optuna.create_study(
        study_name=STUDY_NAME,
        storage=storage,
        directions=directions,
        load_if_exists=True,
        sampler=_sampler(settings, 0),
    )


def _check_folder(settings: TuneSettings, folder: Path, create: bool) -> None:
    """Refuse a ``folder`` that holds another tune's study; with ``create``, make it ours."""
    path = folder / SETTINGS
    if path.is_file():
        try:
            doc = json.loads(path.read_text())
        except (OSError, ValueError):
            doc = {}
        if doc.get("digest") != settings.digest:
            raise InputError(
                "out",
                f"got '{folder}', which holds a different tune (other scenario or settings); "
                "expected the same settings to resume, or a new folder",
            )
        return
    if folder.exists() and any(folder.iterdir()):
        if (folder / JOURNAL).exists():
            raise InputError("out", f"got '{folder}', which holds a study without its {SETTINGS}")
    if not create:
        return
    (folder / CANDIDATES).mkdir(parents=True, exist_ok=True)
    doc = {"encircle": __version__, "digest": settings.digest, "settings": settings.to_dict()}
    atomic_write(path, json.dumps(to_json_data(doc), indent=2).encode())


def check_feasible(settings: TuneSettings) -> None:
    """Refuse, in one line, a space in which no point of a grid over it is feasible."""
    space = settings.space
    per_axis = max(2, int(FEASIBILITY_GRID ** (1.0 / len(space.parameters))))
    reasons: dict[str, int] = {}
    for values in space.grid(per_axis):
        verdict = judge_values(settings.scenario, space, values, settings.margin)
        if verdict.feasible:
            return
        assert verdict.reason is not None
        head = verdict.reason.split(" at ")[0].split(" > ")[0].split(" of the run")[0]
        reasons[head] = reasons.get(head, 0) + 1
    common = max(reasons, key=lambda k: reasons[k])
    ranges = ", ".join(f"{p.key} {p.low:.4g}:{p.high:.4g}" for p in space.parameters)
    raise InputError(
        "params",
        f"every candidate of {ranges} is infeasible (of a grid of "
        f"{sum(reasons.values())}, e.g. {common}); expected a range the analysis accepts",
    )


def _trial_params(trial: Any, space: Space) -> dict[str, float]:
    return {p.key: p.value(float(trial.params[p.key])) for p in space.parameters}


# ------------------------------------------------------------------ the loop
#: Runs candidates: ``run(jobs, seed, trials)`` with jobs ``(number, scenario mapping)``,
#: returning each number's per-trial metrics.
Runner = Callable[[list[tuple[int, dict[str, Any]]], int, int], dict[int, dict[str, np.ndarray]]]


def _in_process(settings: TuneSettings) -> Runner:
    def run(
        jobs: list[tuple[int, dict[str, Any]]], seed: int, trials: int
    ) -> dict[int, dict[str, np.ndarray]]:
        return {n: evaluate(sc, seed, trials, settings.effort) for n, sc in jobs}

    return run


def _on_dask(client: Any, settings: TuneSettings) -> Runner:
    tag = settings.digest[:12]

    def run(
        jobs: list[tuple[int, dict[str, Any]]], seed: int, trials: int
    ) -> dict[int, dict[str, np.ndarray]]:
        from distributed import as_completed

        futures = {
            client.submit(
                evaluate, sc, seed, trials, settings.effort,
                key=f"encircle-tune-{tag}-{seed}-{n}", pure=False,
            ): n
            for n, sc in jobs
        }  # fmt: skip
        out: dict[int, dict[str, np.ndarray]] = {}
        failures = []
        for fut in as_completed(futures):
            n = futures[fut]
            if fut.status == "error":
                failures.append(f"candidate {n}: {fut.exception()!r}")
            else:
                out[n] = fut.result()
            fut.release()
        if failures:
            raise EncircleError(
                f"{len(failures)} candidate run(s) failed (run again to retry): "
                + "; ".join(failures[:3])
            )
        return out

    return run


def where_to_run(
    workers: int | None,
    scheduler: Any,
    cluster: ClusterProfile | Mapping[str, Any] | str | bool | None,
) -> ClusterProfile | None:
    """Check that at most one place is chosen; the batch jobs' profile, if any."""
    if workers is not None and (isinstance(workers, bool) or workers < 0):
        raise InputError("workers", f"got {workers!r}, expected a whole number >= 0")
    profile = None
    if cluster is not None and cluster is not False:
        profile = resolve_profile(None, cluster)
    given = (("workers", workers), ("scheduler", scheduler), ("cluster", profile))
    chosen = [n for n, v in given if v is not None]
    if len(chosen) > 1:
        raise InputError(chosen[0], f"got both {' and '.join(chosen)}, expected at most one")
    return profile


@contextmanager
def runner(
    settings: TuneSettings, workers: int | None, scheduler: Any, profile: ClusterProfile | None
) -> Iterator[Runner]:
    """Where candidates run: in this process (``workers=0``) or on Dask (the sweeps' machinery:
    a local cluster by default, a scheduler, or batch jobs)."""
    if workers == 0 and scheduler is None and profile is None:
        yield _in_process(settings)
        return
    with connect(workers, scheduler, profile) as connection:
        yield _on_dask(connection.client, settings)


def prepare(settings: TuneSettings, folder: Path) -> None:
    """Before anything starts: refuse a space with no feasible candidate, and a folder
    holding another tune (nothing is written)."""
    check_feasible(settings)
    _check_folder(settings, folder, create=False)


def _tell(study: Any, cand: Candidate, settings: TuneSettings) -> None:
    from optuna.trial import TrialState

    values = cand.values
    assert values is not None
    study.tell(cand.number, list(values), state=TrialState.COMPLETE)


def _job_params(pending: list[Candidate], number: int, space: Space) -> list[float]:
    params = next(c.params for c in pending if c.number == number)
    return [params[k] for k in space.keys]


def with_analysis(
    settings: TuneSettings, verdict: Verdict, metrics: Mapping[str, np.ndarray] | None, trials: int
) -> dict[str, np.ndarray]:
    """``metrics`` with the analysis' radii of :data:`ANALYSIS_METRICS`, one value a trial."""
    out = dict(metrics) if metrics is not None else {"diverged": np.zeros(trials, dtype=bool)}
    for name in ANALYSIS_METRICS:
        out[name] = np.full(trials, verdict.constraints[name] + 1.0 - settings.margin)
    return out


def _values(settings: TuneSettings, metrics: Mapping[str, np.ndarray]) -> tuple[float, ...]:
    duration = settings.scenario.duration
    return tuple(o.value(metrics[o.metric], duration) for o in settings.objectives)


def _worst(settings: TuneSettings) -> tuple[float, ...]:
    return tuple(-math.inf if o.maximize else math.inf for o in settings.objectives)


def run_study(
    settings: TuneSettings, folder: Path, run: Runner, progress: ProgressArg = None
) -> list[Candidate]:
    """Run (or resume) the study of ``settings`` in ``folder`` (see :func:`prepare`);
    every candidate, by number."""
    import optuna

    _check_folder(settings, folder, create=True)
    space = settings.space
    dists = _distributions(space)
    with quiet_optuna():
        study = open_study(settings, folder)
        labels = {t.user_attrs.get("label") for t in study.get_trials(deepcopy=False)}
        if settings.seeds and not study.get_trials(deepcopy=False):
            for label, point in seed_points(settings.scenario, space):
                if label not in labels:
                    study.enqueue_trial(point, user_attrs={"label": label})
        candidates: dict[int, Candidate] = {}
        for t in study.get_trials(deepcopy=False, states=(optuna.trial.TrialState.COMPLETE,)):
            params = _trial_params(t, space)
            verdict = judge_values(settings.scenario, space, params, settings.margin)
            metrics = None
            if verdict.feasible:
                stored = _read_metrics(folder, t.number, params) if settings.simulated else None
                metrics = with_analysis(settings, verdict, stored, settings.trials)
            values = None if not verdict.feasible else tuple(t.values)
            candidates[t.number] = Candidate(
                t.number, t.user_attrs.get("label", "sampled"), params, verdict, metrics, values
            )
        done = len(candidates)
        # Samplers propose a point again (NSGA-II's offspring, TPE near an edge): its
        # trials are the same (common random numbers), so its metrics are too.
        known = {
            tuple(c.params[k] for k in space.keys): c.metrics
            for c in candidates.values()
            if c.metrics is not None and settings.simulated
        }
        with progress_reporter(
            progress, "tune", total=settings.budget, completed=done, unit="candidates"
        ) as report:
            while True:
                trials = study.get_trials(deepcopy=False)
                running = [t for t in trials if t.state == optuna.trial.TrialState.RUNNING]
                asked = len([t for t in trials if t.state != optuna.trial.TrialState.WAITING])
                if not running and asked >= settings.budget:
                    break
                # Batches are whole multiples of `batch` candidates: an interrupted
                # batch is completed before a new one is asked.
                size = settings.batch
                end = -(-asked // size) * size if running else (asked // size + 1) * size
                batch_end = min(settings.budget, end)
                while asked < batch_end:
                    study.sampler = _sampler(settings, asked)
                    trial = study.ask(dists)
                    if "label" not in trial.user_attrs:
                        trial.set_user_attr("label", "sampled")
                    asked += 1
                batch = [
                    t for t in study.get_trials(deepcopy=False)
                    if t.state == optuna.trial.TrialState.RUNNING
                ]  # fmt: skip
                jobs = []
                pending: list[Candidate] = []
                for t in sorted(batch, key=lambda t: t.number):
                    params = _trial_params(t, space)
                    verdict = judge_values(settings.scenario, space, params, settings.margin)
                    cand = Candidate(
                        t.number, t.user_attrs.get("label", "sampled"), params, verdict
                    )
                    pending.append(cand)
                    if verdict.feasible and not settings.simulated:
                        cand.metrics = with_analysis(settings, verdict, None, settings.trials)
                    elif verdict.feasible:
                        again = known.get(tuple(params[k] for k in space.keys))
                        if again is not None:
                            _write_metrics(folder, t.number, params, again)
                        stored = again or _read_metrics(folder, t.number, params)
                        if stored is not None:
                            cand.metrics = with_analysis(settings, verdict, stored, settings.trials)
                        else:
                            assert verdict.scenario is not None
                            jobs.append((t.number, verdict.scenario.to_dict()))
                unique: dict[tuple[float, ...], int] = {}
                for n, _ in jobs:
                    unique.setdefault(tuple(_job_params(pending, n, space)), n)
                todo = [(n, d) for n, d in jobs if n in unique.values()]
                ran = run(todo, settings.search_seed, settings.trials) if todo else {}
                results = {n: ran[unique[tuple(_job_params(pending, n, space))]] for n, _ in jobs}
                for n, m in results.items():
                    params = next(c.params for c in pending if c.number == n)
                    _write_metrics(folder, n, params, m)
                for cand in pending:
                    if cand.number in results:
                        m = results[cand.number]
                        cand.metrics = with_analysis(settings, cand.verdict, m, settings.trials)
                        known[tuple(cand.params[k] for k in space.keys)] = cand.metrics
                    cand.values = (
                        _values(settings, cand.metrics)
                        if cand.metrics is not None
                        else _worst(settings)
                    )
                    _tell(study, cand, settings)
                    if not cand.verdict.feasible:
                        cand.values = None
                    candidates[cand.number] = cand
                    report.advance()
    return [candidates[n] for n in sorted(candidates)]


#: Keys of a ``[tune]`` table, the keyword arguments of :func:`encircle.tune` they set.
TABLE_KEYS = (
    "params",
    "objectives",
    "trials",
    "budget",
    "seed",
    "margin",
    "sampler",
    "batch",
    "validation_trials",
    "seeds",
)


def read_tune_table(path: str | Path) -> dict[str, Any]:
    """The ``[tune]`` table of a TOML file, checked key by key (one line naming a bad key).

    ``params`` is a list of key paths (``"vehicles.gain=0.1:2"``) or a table of key
    path to ``[low, high]`` (or an empty table for the default range);
    ``objectives`` a list of ``METRIC[:AGG]``.
    """
    import tomllib

    try:
        doc = tomllib.loads(Path(path).read_text(encoding="utf-8"))
    except OSError as exc:
        raise InputError("config", f"got '{path}', cannot read it ({exc.strerror})") from None
    except tomllib.TOMLDecodeError as exc:
        raise InputError("config", f"got '{path}', not valid TOML ({exc})") from None
    table = doc.get("tune")
    if not isinstance(table, dict):
        raise InputError("config", f"got '{path}' with no [tune] table, expected one")
    for key in table:
        if key not in TABLE_KEYS:
            from ..scenario.messages import did_you_mean

            hint = did_you_mean(key, TABLE_KEYS, cutoff=0.5) or ";"
            raise InputError(
                f"tune.{key}", f"unknown key{hint} valid keys: {', '.join(TABLE_KEYS)}"
            )
    out = dict(table)
    if isinstance(out.get("params"), dict):
        out["params"] = {k: (v if v else None) for k, v in out["params"].items()}
    return out
