"""The ``encircle`` command: a thin layer over the library (typer + rich).

Exit codes: 0 success, 2 bad input (one line, no traceback: every
:class:`~encircle.InputError`, a result that did not record what was asked,
a file that cannot be read or written), 3 numerical failure (the partial
result is saved where the command writes results).

Each command is a small function that parses options, calls the library and
reports.
"""

from __future__ import annotations

import errno
import functools
import inspect
import json
import re
import sys
import tempfile
import time
import warnings
from collections.abc import Callable, Iterator
from contextlib import contextmanager, nullcontext
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any, Literal, TypeVar

import typer
from rich.console import Console
from rich.text import Text
from typer.core import TyperGroup

from .errors import EncircleError, InputError, NumericalError, shorten_numbers
from .progress import ProgressBar
from .version import __version__

if TYPE_CHECKING:
    from .analysis import Analysis
    from .results import Result
    from .runtime.config import RuntimeConfig
    from .runtime.world import World
    from .scenario import Scenario

#: Longest error line the command prints, characters.
MAX_ERROR_CHARS = 500
#: A list of more numbers than this in an error is shown as its first three and its last.
_LIST_SHOWN = 8
_NUMBER_LIST = re.compile(rf"-?\d+(?:, -?\d+){{{_LIST_SHOWN},}}")


def _summarise_list(match: re.Match[str]) -> str:
    items = match.group(0).split(", ")
    return f"{', '.join(items[:3])}, ... {items[-1]} ({len(items):,} in all)"


def one_line(message: str, limit: int = MAX_ERROR_CHARS) -> str:
    """``message`` as one line of at most ``limit`` characters.

    Line breaks become spaces, every number of more than
    :data:`~encircle.errors.MAX_SHOWN_DIGITS` digits is shortened first (so the
    pattern that follows runs on bounded runs of digits, in linear time), a long
    list of numbers (vehicles, edges) is shown as its first three and its last
    with the count, and what is still too long is cut with an ellipsis, so an
    error never floods the terminal.
    """
    text = shorten_numbers(" ".join(message.split()))
    text = _NUMBER_LIST.sub(_summarise_list, text)
    return text if len(text) <= limit else text[: limit - 3] + "..."


class _OneLineErrors(TyperGroup):
    """The command group, with click's usage errors as one ``error:`` line (exit 2).

    Typer draws a usage error (``--trials abc``) in a multi-line box; every
    error of the command is one line on stderr instead.
    """

    def main(  # type: ignore[override]  # click's signature, with standalone_mode by keyword
        self,
        args: Any = None,
        prog_name: str | None = None,
        *,
        standalone_mode: bool = True,
        **kwargs: Any,
    ) -> Any:
        try:
            code = super().main(args, prog_name, standalone_mode=False, **kwargs)
        except typer.TyperException as exc:
            # Typer's usage errors (click's): a message and an exit code of 2.
            _print_error(str(getattr(exc, "format_message", exc.__str__)()))
            code = int(getattr(exc, "exit_code", EXIT_BAD_INPUT))
        except typer.Abort:
            code = 1
        if not standalone_mode:
            return code
        sys.exit(code if isinstance(code, int) else 0)


app = typer.Typer(
    cls=_OneLineErrors,
    name="encircle",
    help="Cooperative target-enclosing with consensus filters: simulate, analyse, reproduce.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)
# No markup: every string printed (a scenario name, a folder, a value) is the
# user's text and is shown as written; styles are given as rich Text.
console = Console(markup=False)
err_console = Console(stderr=True, markup=False)

EXIT_OK = 0
EXIT_BAD_INPUT = 2
EXIT_NUMERICAL = 3

T = TypeVar("T")


def _print_error(message: str) -> None:
    # The whole line, "error: " included, stays within MAX_ERROR_CHARS.
    err_console.print(
        Text.assemble(("error:", "bold red"), " ", one_line(message, MAX_ERROR_CHARS - 7)),
        highlight=False,
        soft_wrap=True,
    )


def fail(message: str, code: int = EXIT_BAD_INPUT) -> typer.Exit:
    """Print one error line to stderr and return the exit to raise.

    ``message`` is plain text (never read as markup: a value or a folder with
    brackets is printed as written), made one line by :func:`one_line`.
    """
    _print_error(message)
    return typer.Exit(code)


#: Errors of a file system that cannot take what is written: one line even unnamed.
_DISK_ERRORS = frozenset(
    {errno.ENOSPC, errno.EDQUOT, errno.EFBIG, errno.EROFS, errno.EIO, errno.EACCES}
)


def guarded(fn: Callable[[], T], on_numerical: Callable[[NumericalError], str] | None = None) -> T:
    """Run ``fn``, mapping library errors to the CLI's exit codes.

    ``NumericalError`` calls ``on_numerical`` (to save the partial result; it
    returns where that went, which ends the error's one line) and exits 3.
    Every other :class:`~encircle.EncircleError` (an ``InputError``, or a
    ``NotRecordedError`` for a result that kept only metrics) and every
    ``OSError`` naming a file (one that cannot be read or written) exit 2
    with one line.
    """
    try:
        return fn()
    except NumericalError as exc:
        message = str(exc)
        if on_numerical is not None:
            from .simulate import PARTIAL_NOTE

            message = f"{message.removesuffix(PARTIAL_NOTE).rstrip('; ')}; {on_numerical(exc)}"
        raise fail(message, EXIT_NUMERICAL) from None
    except EncircleError as exc:
        raise fail(str(exc)) from None
    except OSError as exc:
        if exc.filename is not None:
            raise fail(f"{exc.filename}: {exc.strerror or exc}") from None
        if exc.errno in _DISK_ERRORS:
            raise fail(exc.strerror or str(exc)) from None
        raise


def _version(value: bool) -> None:
    if value:
        console.print(f"encircle {__version__}")
        raise typer.Exit(EXIT_OK)


@app.callback()
def main(
    version: Annotated[
        bool,
        typer.Option("--version", callback=_version, is_eager=True, help="Show the version."),
    ] = False,
) -> None:
    """Cooperative target-enclosing by nonholonomic vehicles with consensus filters."""


# ---------------------------------------------------------------- run, check, presets, plot,
# ---------------------------------------------------------------- reproduce

DEFAULT_SCENARIO = "paper-sim-case1"

ScenarioArg = Annotated[
    str | None,
    typer.Argument(
        help=f"Scenario TOML file or preset name (see `encircle presets`); "
        f"default {DEFAULT_SCENARIO}.",
        show_default=False,
    ),
]
SetOpt = Annotated[
    list[str] | None,
    typer.Option(
        "--set",
        "-s",
        metavar="KEY=VALUE",
        help="Override a scenario key by its dotted path, e.g. --set filter.gain=2 "
        "--set vehicles.offset[0]=0.3 (values are TOML literals). Repeatable.",
    ),
]


# The robotics logs (docs/viewing.md): Rerun's .rrd and Foxglove's MCAP, beside the result.
_RerunOpt = Annotated[bool, typer.Option("--rerun", help="Also write run.rrd (Rerun).")]
_McapOpt = Annotated[bool, typer.Option("--mcap", help="Also write run.mcap (Foxglove).")]
#: The packages of each optional feature, and the extra that installs them.
_EXTRAS = {
    "view": (("bokeh",), "view"),
    "--rerun": (("rerun",), "logs"),
    "--mcap": (("mcap", "mcap_protobuf", "foxglove_schemas_protobuf"), "logs"),
}


def _require(feature: str) -> None:
    """Refuse, in one line, a feature whose optional packages are not installed."""
    import importlib.util

    modules, extra = _EXTRAS[feature]
    missing = [m for m in modules if importlib.util.find_spec(m) is None]
    if missing:
        raise fail(
            f"{feature}: needs {', '.join(missing)}, not installed; expected the "
            f"{extra!r} extra (pip install 'encircle[{extra}]')"
        )


@contextmanager
def _warnings_as_lines() -> Iterator[None]:
    """Show library warnings as one 'warning:' line each, not Python's two-line form."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            yield
        finally:
            seen: set[str] = set()
            for w in caught:
                text = str(w.message)
                if text not in seen:
                    seen.add(text)
                    err_console.print(
                        Text.assemble(("warning:", "yellow"), " ", one_line(text)),
                        highlight=False,
                        soft_wrap=True,
                    )


def _load(source: str, overrides: list[str]) -> Scenario:
    from .scenario import apply_overrides, load_scenario

    return apply_overrides(source, overrides) if overrides else load_scenario(source)


def _ensure_writable(directory: Path) -> None:
    """Create ``directory`` and prove it writable before any long computation."""
    try:
        directory.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=directory, prefix=".encircle-write-test-"):
            pass
    except OSError as exc:
        reason = exc.strerror or type(exc).__name__
        raise fail(f"--out: got '{directory}', expected a writable directory ({reason})") from None


def _safe_name(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9._-]+", "-", name).strip("-.") or "run"


class _ProgressBar(ProgressBar):
    """The run command's bar: ``simulate``'s fraction done, on stderr unless ``quiet``.

    It appears only for runs expected to last over a second (see
    :class:`~encircle.progress.ProgressBar`).
    """

    def __init__(self, label: str, quiet: bool) -> None:
        super().__init__(label, show=not quiet, console=err_console)


def _show(value: float | None, key: str) -> str:
    if value is None:
        return "never" if key == "settling_time_radius" else "off"
    return f"{value:.4g}"


def _metrics_table(result: Result) -> Any:
    """The summary metrics in the order, with the labels and units, of the registry."""
    from rich.table import Table

    from .metrics import SUMMARY_METRICS

    sc = result.scenario
    worst = ", worst over trials" if result.trials > 1 else ""
    title = Text(f"{sc.name}: {sc.vehicles.count} vehicles, {result.trials} trial(s){worst}")
    if not result.complete:
        title.append(" (partial)", style="red")
    table = Table(title=title, title_justify="left")
    table.add_column("objective")
    table.add_column("metric")
    table.add_column("value", justify="right")
    table.add_column("unit")
    metrics = result.metrics
    for m in SUMMARY_METRICS:
        table.add_row(m.objective, m.label, _show(metrics.get(m.name), m.name), m.unit)
    return table


def _save(
    result: Result,
    directory: Path,
    csv: bool,
    mat: bool,
    extras: Callable[[Path], list[str]] | None = None,
) -> list[Path]:
    """Save the run (``run`` checked the folder already: it overwrites what it may)."""
    from .io import save_result

    try:
        return save_result(result, directory, csv=csv, mat=mat, overwrite=True, extras=extras)
    except OSError as exc:
        reason = exc.strerror or str(exc)
        where = f" ({exc.filename})" if exc.filename else ""
        raise fail(f"--out: cannot write the result to '{directory}': {reason}{where}") from None


def _note(message: str, quiet: bool) -> None:
    if not quiet:
        err_console.print(message, highlight=False, soft_wrap=True)


@dataclass
class _Drawings:
    """The figures, animation and logs of a run, drawn into its staging folder
    (:func:`encircle.io.save_result`'s ``extras``), so that they are moved into place
    with the result: a run killed while it draws leaves no run that looks complete.

    A drawing that fails (a full disk, a missing encoder) keeps the result: what was
    drawn whole is kept, and the failure is reported once the result is saved.
    """

    result: Result
    plots: bool
    animate: bool
    logs: list[Any]
    failure: str | None = None
    notes: list[Callable[[Path], str]] = field(default_factory=list)

    def __call__(self, staging: Path) -> list[str]:
        from . import plotting

        names: list[str] = []
        steps: list[tuple[str, Callable[[], list[Path]]]] = []
        if self.plots:
            steps.append(
                ("figures", lambda: plotting.plot_result(self.result, staging / "figures"))
            )
        if self.animate:
            steps.append(("animation", lambda: plotting.animate(self.result, staging)))
        if self.logs:
            from .logs import write_logs

            steps.append(("logs", lambda: write_logs(self.result, staging, self.logs)))
        with _warnings_as_lines():
            for what, draw in steps:
                try:
                    files = draw()
                except (EncircleError, OSError, RuntimeError, ValueError) as exc:
                    reason = getattr(exc, "strerror", None) or str(exc) or type(exc).__name__
                    self.failure = f"{what}: could not be written ({reason})"
                    break
                top = sorted({f.relative_to(staging).parts[0] for f in files})
                names += top
                self.notes.append(_drawn_note(what, files, staging))
        return names


def _drawn_note(what: str, files: list[Path], staging: Path) -> Callable[[Path], str]:
    """The line that says where the drawings went, once moved from ``staging`` to a folder."""
    relative = [f.relative_to(staging) for f in files]
    if what == "figures":
        return lambda folder: f"figures: {len(files)} PNG file(s) in {folder / 'figures'}"
    return lambda folder: f"{what}: {', '.join(str(folder / r) for r in relative)}"


def _parse_record(value: str) -> Literal["full", "metrics"] | int:
    """``--record``: "full", "metrics" or a whole number K >= 1."""
    text = value.strip().lower()
    if text == "full" or text == "metrics":
        return "full" if text == "full" else "metrics"
    if text.isdigit() and int(text) >= 1:
        return int(text)
    raise fail(f"--record: got {value!r}, expected full, metrics or a whole number K >= 1")


@app.command()
def run(
    scenario: ScenarioArg = None,
    out: Annotated[
        str | None,
        typer.Option(
            "--out",
            "-o",
            help="Output directory (default: runs/<scenario name>).",
            show_default=False,
        ),
    ] = None,
    overwrite: Annotated[
        bool,
        typer.Option("--overwrite", help="Replace the run already in the output directory."),
    ] = False,
    set_: SetOpt = None,
    trials: Annotated[int, typer.Option("--trials", "-n", help="Independent trials.")] = 1,
    seed: Annotated[
        int | None, typer.Option("--seed", help="Root seed (overrides the scenario's seed).")
    ] = None,
    no_plots: Annotated[bool, typer.Option("--no-plots", help="Do not write figures.")] = False,
    animate: Annotated[
        bool, typer.Option("--animate", help="Also write animation.gif and animation.mp4.")
    ] = False,
    csv: Annotated[bool, typer.Option("--csv", help="Also write result.csv (tidy).")] = False,
    mat: Annotated[bool, typer.Option("--mat", help="Also write result.mat (MATLAB).")] = False,
    quiet: Annotated[
        bool, typer.Option("--quiet", "-q", help="No progress bar, table or notes.")
    ] = False,
    record: Annotated[
        str,
        typer.Option(
            "--record",
            help="What to keep: full, metrics (per-trial metrics and ensemble "
            "percentiles only), or K (every K-th step).",
        ),
    ] = "full",
    rerun: _RerunOpt = False,
    mcap: _McapOpt = False,
) -> None:
    """Simulate a scenario, save the result and figures, print the C1-C3 metrics.

    Writes DIR/result.nc, DIR/metrics.json, DIR/scenario.toml and DIR/figures/.
    A DIR that holds another run is refused unless --overwrite, which clears
    that run's files first.
    """
    from .io import check_run_folder
    from .plan import check_run_size

    overrides = list(set_ or [])
    if seed is not None:
        overrides.append(f"seed={seed}")
    sc = guarded(lambda: _load(scenario or DEFAULT_SCENARIO, overrides))
    if trials < 1:
        raise fail(f"--trials: got {trials}, expected a whole number >= 1")
    keep = _parse_record(record)
    logs = [k for k, on in (("rerun", rerun), ("mcap", mcap)) if on]
    for kind in logs:
        _require(f"--{kind}")
    if keep == "metrics" and logs:
        raise fail(f"--record: got 'metrics' with --{logs[0]}, expected --record full or K")
    if keep == "metrics" and (csv or mat):
        raise fail(
            f"--record: got 'metrics' with {'--csv' if csv else '--mat'}, expected "
            "--record full or K to write signals"
        )
    guarded(lambda: check_run_size(sc, trials, keep))
    directory = Path(out) if out is not None else Path("runs") / _safe_name(sc.name)
    guarded(lambda: check_run_folder(out if out is not None else directory, overwrite=overwrite))
    with _new_folder(directory):
        _run_into(
            sc,
            directory,
            trials,
            keep,
            csv=csv,
            mat=mat,
            quiet=quiet,
            no_plots=no_plots,
            animate=animate,
            logs=logs,
        )


@contextmanager
def _new_folder(directory: Path) -> Iterator[None]:
    """Create ``directory`` (proved writable); remove what was created if the body fails empty.

    A failed run leaves no empty folder behind; a folder that already
    existed, or that holds a partial result, stays.
    """
    created = [p for p in (directory, *directory.parents) if not p.exists()]
    _ensure_writable(directory)
    try:
        yield
    except BaseException:
        for folder in created:  # deepest first
            try:
                folder.rmdir()
            except OSError:
                break
        raise


def _run_into(
    sc: Scenario,
    directory: Path,
    trials: int,
    keep: Literal["full", "metrics"] | int,
    *,
    csv: bool,
    mat: bool,
    quiet: bool,
    no_plots: bool,
    animate: bool,
    logs: list[Any] | None = None,
) -> None:
    """The run command once its inputs are checked: simulate, save, draw, log, report."""
    from .simulate import simulate

    def save_partial(exc: NumericalError) -> str:
        """Save the partial result; where it is, for the error's one line."""
        import numpy as np

        from .io import save_result

        partial = exc.result
        try:
            # The metrics of a diverged run overflow on purpose: no warning lines.
            with np.errstate(all="ignore"):
                save_result(partial, directory, csv=csv, mat=mat, overwrite=True)
        except Exception as save_exc:  # the numerical error is the one to report
            return f"the partial result could not be saved in '{directory}' ({save_exc})"
        span = f"0..{partial.time[-1]:g} s" if partial.time.size else "no steps"
        return f"the partial result ({span}) is saved in '{directory}'"

    from .compile_notice import compile_notice
    from .simulate import auto_schedule

    schedule = auto_schedule(sc.vehicles.count)
    notice = compile_notice(sc.mode, err_console, schedule) if not quiet else nullcontext()
    with _warnings_as_lines(), _ProgressBar(sc.name, quiet) as bar, notice:
        result = guarded(
            lambda: simulate(sc, trials=trials, progress=bar, record=keep), save_partial
        )
    drawings = None
    if keep != "metrics":
        drawings = _Drawings(result, plots=not no_plots, animate=animate, logs=list(logs or []))
    _save(result, directory, csv, mat, drawings)
    if keep == "metrics":
        _note("figures: none (--record metrics keeps no signals to draw)", quiet or no_plots)
    elif drawings is not None:
        for note in drawings.notes:
            _note(note(directory), quiet)
        if drawings.failure is not None:
            raise fail(f"{drawings.failure}; the result is saved in '{directory}'")
    if not quiet:
        console.print(_metrics_table(result))
        console.print(f"result written to {directory}", highlight=False, soft_wrap=True)


@app.command()
def presets() -> None:
    """List the built-in scenario presets."""
    from rich.table import Table

    from .scenario import load_preset, preset_names

    table = Table(title="built-in presets (use the name wherever a scenario file is expected)")
    table.add_column("name", no_wrap=True)
    table.add_column("N", justify="right")
    table.add_column("mode")
    table.add_column("description")
    for name in preset_names():
        sc = load_preset(name)
        table.add_row(name, str(sc.vehicles.count), sc.mode, sc.description)
    console.print(table)


@app.command("compile")
def compile_command(
    scenarios: Annotated[
        list[str] | None,
        typer.Argument(
            help="Scenario TOML files or preset names (default: every preset, and both "
            "modes on the vehicle schedule).",
            show_default=False,
        ),
    ] = None,
    set_: SetOpt = None,
    record: Annotated[
        list[str] | None,
        typer.Option(
            "--record",
            help="A record kind the runs will use: full, metrics or K. Repeatable "
            "(default: full and metrics).",
            show_default=False,
        ),
    ] = None,
    jobs: Annotated[
        int | None,
        typer.Option(
            "--jobs", "-j", help="Worker processes (default: the cores).", show_default=False
        ),
    ] = None,
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="No table.")] = False,
) -> None:
    """Compile the kernels that runs of the scenarios will use, into Numba's cache.

    A fresh environment (a new install, a CI machine, a cluster image)
    otherwise compiles them during its first runs. Each scenario runs for two
    steps with each record kind, in worker processes at once; later runs, of
    any length and any number of trials, load what they compiled.
    """
    from .warmup import RECORDS, compile_kernels

    if jobs is not None and jobs < 1:
        raise fail(f"--jobs: got {jobs}, expected a whole number >= 1")
    if set_ and not scenarios:
        raise fail(f"--set: got {set_[0]!r} without a scenario, expected a scenario to set it in")
    overrides = list(set_ or [])
    loaded = [guarded(functools.partial(_load, source, overrides)) for source in scenarios or []]
    kinds = [_parse_record(r) for r in record] if record else list(RECORDS)
    shown = err_console.is_terminal and not quiet
    status = err_console.status("compiling kernels") if shown else None

    def progress(done: int, total: int) -> None:
        if status is not None:
            status.update(f"compiling kernels: {done}/{total} runs")

    t0 = time.perf_counter()
    with status if status is not None else nullcontext():
        done = guarded(
            lambda: compile_kernels(
                loaded if scenarios else None, records=kinds, processes=jobs, progress=progress
            )
        )
    seconds = time.perf_counter() - t0
    if quiet:
        return
    from rich.table import Table

    table = Table(title="kernels compiled (a run that found them compiled takes milliseconds)")
    for column in ("scenario", "record", "schedule"):
        table.add_column(column)
    table.add_column("s", justify="right")
    for job in done:
        table.add_row(job.name, str(job.record), job.schedule, f"{job.seconds:.1f}")
    console.print(table)
    runs = f"{len(done)} run" + ("" if len(done) == 1 else "s")
    console.print(f"{runs} compiled in {seconds:.1f} s", highlight=False)


def scenario_summary(sc: Scenario, analysis: Analysis) -> dict[str, Any]:
    """Plain facts about a validated scenario (what ``check`` prints before the analysis).

    The stability margin of a sampled scenario is read from ``analysis``.
    """
    from .graph import ROBUSTNESS_LIMIT

    g = sc.network
    summary: dict[str, Any] = {
        "name": sc.name,
        "description": sc.description,
        "mode": sc.mode,
        "duration_s": sc.duration,
        "dt_s": sc.dt,
        "vehicles": sc.vehicles.count,
        "leaders": list(g.leaders),
        "followers": list(g.followers),
        "edges": [list(e) for e in g.edges],
        "reachable": not g.unreachable(),
        # W-MSR (`--resilient F` of the runtime) needs (2F + 1)-robustness.
        "robustness": g.robustness() if g.n <= ROBUSTNESS_LIMIT else None,
        "formation": sc.formation.kind,
        "radius_m": sc.formation.radius,
        "angles_rad": sc.angles.tolist(),
        "target_motion": sc.target.motion,
        "target_max_speed_m_s": sc.build_target().max_speed(sc.duration),
        "filter_enabled": sc.filter.enabled,
        "filter_gain": sc.filter.gain,
        "sensor_covariance_m2": sc.covariance.tolist(),
        "sensor_period_s": sc.sensor.period,
    }
    if sc.mode == "sampled":
        summary["sample_period_s"] = sc.sample_period
        summary["sampled_spectral_radius"] = analysis.sampled_spectral_radius
        summary["max_stable_sample_period_s"] = analysis.max_stable_sample_period
    return summary


def _check_runnable(sc: Scenario, analysis: Analysis) -> None:
    """Refuse, as ``simulate`` would, a sampled setting that ``analysis`` finds unstable.

    The run setup is built as a run builds it (with its warnings); the plan's
    stability gate, which raises the error ``simulate`` raises, is consulted
    only when the analysis' spectral radii say it will refuse.
    """
    from .plan import check_sampled_stability, make_plan

    plan = make_plan(sc)
    unstable = analysis.sampled_spectral_radius >= 1.0 or (
        sc.filter.enabled and analysis.filter_euler_spectral_radius >= 1.0
    )
    if sc.mode == "sampled" and not sc.allow_unstable and unstable:
        check_sampled_stability(plan)


@app.command()
def check(
    scenario: Annotated[str, typer.Argument(help="Scenario TOML file or preset name.")],
    set_: SetOpt = None,
    as_json: Annotated[bool, typer.Option("--json", help="Print JSON instead of text.")] = False,
    trials: Annotated[
        int, typer.Option("--trials", "-n", help="Trials of the run to size (as `run`).")
    ] = 1,
    record: Annotated[
        str, typer.Option("--record", help="What the run would keep (as `run`).")
    ] = "full",
) -> None:
    """Validate a scenario and print its analysis (graph, stability, filter bounds).

    Refuses (exit 2) what `encircle run` with the same --trials and --record
    would refuse, its size included.
    """
    from .analysis import analyze
    from .jsondata import to_json_data
    from .plan import check_run_size

    if trials < 1:
        raise fail(f"--trials: got {trials}, expected a whole number >= 1")
    keep = _parse_record(record)
    try:
        with _warnings_as_lines():
            sc = _load(scenario, list(set_ or []))
            size = check_run_size(sc, trials, keep)
            analysis = analyze(sc)
            _check_runnable(sc, analysis)
            summary = scenario_summary(sc, analysis)
    except InputError as exc:
        if as_json:
            doc = {"valid": False, "path": exc.path, "error": str(exc)}
            typer.echo(json.dumps(doc, indent=2))
        raise fail(str(exc)) from None
    if as_json:
        doc = {
            "valid": True,
            "summary": to_json_data(summary),
            "analysis": to_json_data(analysis.to_dict()),
            "run_size": to_json_data(size.to_dict()),
            "scenario": sc.to_dict(),
        }
        typer.echo(json.dumps(doc, indent=2, allow_nan=False))
        return
    from rich.table import Table

    table = Table(title=f"{sc.name}: valid", title_justify="left", show_header=False)
    table.add_column("key", style="bold")
    table.add_column("value")
    for key, value in summary.items():
        shown = f"{value:.6g}" if isinstance(value, float) else str(value)
        table.add_row(key, shown)
    console.print(table)
    console.print(analysis.to_text(), highlight=False)


@app.command()
def plot(
    result_dir: Annotated[Path, typer.Argument(help="Directory written by `encircle run`.")],
) -> None:
    """Draw the figures of a saved result into RESULT_DIR/figures."""
    from .io import load_result
    from .plotting import plot_result

    result = guarded(lambda: load_result(result_dir))
    _ensure_writable(result_dir / "figures")
    with _warnings_as_lines():
        files = guarded(lambda: plot_result(result, result_dir / "figures"))
    for f in files:
        console.print(str(f), highlight=False, soft_wrap=True)


@app.command()
def reproduce(
    out: Annotated[Path, typer.Option("--out", "-o", help="Output directory.")] = Path(
        "runs/reproduce"
    ),
    dt: Annotated[
        float | None,
        typer.Option("--dt", help="Override every preset's time step, s (coarser is faster)."),
    ] = None,
    duration: Annotated[
        float | None,
        typer.Option("--duration", help="Override every preset's duration, s (for short runs)."),
    ] = None,
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="No progress lines.")] = False,
) -> None:
    """Run the paper's presets; write its Figs. 4 and 6-11 and the report (Markdown + HTML)."""
    if dt is not None and not dt > 0:
        raise fail(f"--dt: got {dt}, expected a step > 0 s")
    if duration is not None and not duration > 0:
        raise fail(f"--duration: got {duration}, expected a duration > 0 s")
    from . import report

    _ensure_writable(out)

    def progress(line: str) -> None:
        _note(line, quiet)

    with _warnings_as_lines():
        path = guarded(lambda: report.reproduce(out, dt=dt, duration=duration, progress=progress))
    console.print(
        f"report written to {path} and {Path(path).with_suffix('.html')}", highlight=False
    )


# ---------------------------------------------------------------- sweep
EXIT_INTERRUPTED = 130


def _batch(help: str) -> Any:
    """A batch-job option of ``sweep`` (its flag from the parameter's name)."""
    return typer.Option(help=f"Batch jobs: {help}")


@app.command("sweep")
def sweep_command(
    file: Annotated[
        str | None, typer.Argument(help="Sweep file (TOML), or a built-in study name.")
    ] = None,
    out: Annotated[
        str | None, typer.Option("--out", "-o", help="Output directory (resumable).")
    ] = None,
    study: Annotated[
        str | None, typer.Option("--study", help="Run a built-in study (see --list-studies).")
    ] = None,
    workers: Annotated[
        int | None,
        typer.Option("--workers", "-w", min=0, help="Local worker processes (0: no Dask)."),
    ] = None,
    scheduler: Annotated[
        str | None, typer.Option("--scheduler", help="Address of an existing Dask scheduler.")
    ] = None,
    slurm: Annotated[
        bool, typer.Option("--slurm", help="Run the workers as SLURM batch jobs (dask-jobqueue).")
    ] = False,
    pbs: Annotated[bool, typer.Option("--pbs", help="Run the workers as PBS batch jobs.")] = False,
    partition: Annotated[str | None, _batch("partition (PBS: queue).")] = None,
    account: Annotated[str | None, _batch("account to charge.")] = None,
    walltime: Annotated[str | None, _batch("time limit, [D-]HH:MM:SS.")] = None,
    job_cores: Annotated[int | None, _batch("cores (workers) per job.")] = None,
    job_memory: Annotated[str | None, _batch("memory per job, e.g. 4GB.")] = None,
    jobs: Annotated[int | None, _batch("how many.")] = None,
    job_extra: Annotated[
        list[str] | None, _batch("one more #SBATCH/#PBS directive (repeat).")
    ] = None,
    dry_run: Annotated[
        bool, typer.Option("--dry-run", help="List the cells and the estimated cost; run nothing.")
    ] = False,
    figures: Annotated[
        bool, typer.Option("--figures/--no-figures", help="Write summary figures to OUT/figures.")
    ] = True,
    list_studies: Annotated[
        bool, typer.Option("--list-studies", help="List the built-in studies.")
    ] = False,
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="No progress bar.")] = False,
    recompute: Annotated[
        bool,
        typer.Option(
            "--recompute",
            help="Compute every cell again if OUT holds cells of another encircle version.",
        ),
    ] = False,
) -> None:
    """Run a parameter sweep / Monte Carlo study locally or on a Dask cluster (resumable)."""
    from pathlib import Path

    from .sweep import estimate_cost, load_sweep_spec, study_names, study_path
    from .sweep import sweep as run_sweep

    if list_studies:
        for name in study_names():
            console.print(f"{name}  {study_path(name)}", highlight=False, soft_wrap=True)
        return
    if (file is None) == (study is None):
        raise fail("sweep: expected a sweep file or --study NAME (exactly one)")
    where = [
        name
        for name, given in (
            ("--workers", workers is not None),
            ("--scheduler", scheduler is not None),
            ("--slurm", slurm),
            ("--pbs", pbs),
        )
        if given
    ]
    if len(where) > 1:
        raise fail(f"{where[0]}: got {' and '.join(where)}, expected at most one")
    source = str(guarded(lambda: study_path(study)) if study is not None else file)
    spec = guarded(lambda: load_sweep_spec(source))
    job_options = {
        key: value
        for key, value in (
            ("partition", partition),
            ("account", account),
            ("walltime", walltime),
            ("cores", job_cores),
            ("memory", job_memory),
            ("jobs", jobs),
            ("extra", job_extra or None),
        )
        if value is not None
    }
    cluster: dict[str, Any] | None = None
    if slurm or pbs:
        cluster = {"system": "slurm" if slurm else "pbs", **job_options}
    elif job_options:
        option = {"cores": "job-cores", "memory": "job-memory", "extra": "job-extra"}
        first = next(iter(job_options))
        raise fail(
            f"--{option.get(first, first)}: a batch-job option, expected with --slurm or --pbs"
        )
    profile = None
    if cluster is not None:
        from .sweep.cluster import resolve_profile

        options = cluster
        profile = guarded(lambda: resolve_profile(spec.cluster, options))
    if dry_run:
        _sweep_dry_run(spec, out, workers, scheduler, estimate_cost, profile)
        return
    if out is None:
        raise fail("--out: missing, expected an output directory for the results")
    folder = Path(out)
    try:
        ds = guarded(
            lambda: run_sweep(
                spec,
                folder,
                workers=workers,
                scheduler=scheduler,
                cluster=profile,
                progress=False if quiet else None,
                recompute=recompute,
            )
        )
    except KeyboardInterrupt:
        from .sweep import load_sweep

        try:
            saved = int(load_sweep(folder)["done"].values.sum())
        except EncircleError:
            saved = 0
        raise fail(
            f"interrupted: {saved} of {spec.n_cells * spec.trials} trials are saved in {out}; "
            "run the same command again to compute only the rest",
            EXIT_INTERRUPTED,
        ) from None
    n_div = int(ds["diverged"].values.sum())
    console.print(
        f"sweep '{spec.name}': {spec.n_cells} cells x {spec.trials} trials -> {folder / 'sweep.nc'}"
        + (f" ({n_div} diverged trials recorded)" if n_div else ""),
        highlight=False,
        soft_wrap=True,
    )
    if figures:
        from .sweep.plots import summary_figures

        paths = guarded(lambda: summary_figures(ds, folder / "figures"))
        console.print(f"{len(paths)} figures in {folder / 'figures'}", highlight=False)


def _sweep_dry_run(
    spec: Any,
    out: str | None,
    workers: int | None,
    scheduler: str | None,
    estimate: Any,
    profile: Any = None,
) -> None:
    import os

    from rich.table import Table

    cost = guarded(lambda: estimate(spec, out=out))
    table = Table(title=f"sweep '{spec.name}': base {spec.base_label}", show_lines=False)
    table.add_column("cell", justify="right")
    table.add_column("settings")
    table.add_column("seed", justify="right")
    shown = list(range(spec.n_cells))
    if len(shown) > 40:
        shown = [*shown[:20], -1, *shown[-10:]]
    for cell in shown:
        if cell < 0:
            table.add_row("...", f"({spec.n_cells - 30} more cells)", "")
        else:
            table.add_row(str(cell), spec.describe(cell), str(spec.cell_seed(cell)))
    console.print(table)
    n_workers = workers if workers else (None if scheduler else os.cpu_count() or 1)
    if profile is not None:
        n_workers = profile.jobs * profile.workers_per_job
    lines = [
        f"cells {cost.cells}, trials per cell {spec.trials}, tasks {cost.tasks} "
        f"({spec.trials_per_task} trials each), still to run {cost.todo_tasks}",
        f"agent-steps (trials x vehicles x steps) {cost.agent_steps:.3g}",
    ]
    if cost.seconds_per_task is not None:
        lines.append(f"measured ~{cost.seconds_per_task:.3g} s per task on this machine")
        if n_workers:
            lines.append(
                f"estimated wall time ~{cost.seconds(n_workers):.3g} s on {n_workers} worker(s) "
                f"(~{cost.seconds(1):.3g} s on one)"
            )
    for line in lines:
        console.print(line, highlight=False)
    if profile is not None:
        from .sweep.cluster import job_script

        console.print(
            f"{profile.jobs} {profile.system.upper()} job(s) of {profile.workers_per_job} "
            "worker(s), each running this script:",
            highlight=False,
        )
        console.print(guarded(lambda: job_script(profile)), highlight=False, soft_wrap=True)


# ---------------------------------------------------------------- tune
def _tune_table(result: Any) -> Any:
    """The validation of a tune: best and original side by side, with 95 % intervals."""
    from rich.table import Table

    v = result.validation
    best = result.best
    title = Text(
        f"{result.settings.scenario.name}: candidate {best.number} ("
        + ", ".join(f"{k} = {x:.4g}" for k, x in best.params.items())
        + f") on {v['trials']} fresh trials"
    )
    table = Table(title=title, title_justify="left", caption="[95 % intervals]")
    table.add_column("objective (unit)", no_wrap=True)
    for column in ("tuned", "original", "tuned - original, mean"):
        table.add_column(column, justify="right")

    def ci(value: float, lo_hi: list[float]) -> str:
        lo, hi = lo_hi
        return f"{value:.4g} [{lo:.3g}, {hi:.3g}]"

    for row in v["objectives"]:
        b, o, d = row["best"], row["original"], row["paired_difference"]
        table.add_row(
            f"{row['objective']} ({row['unit']})",
            ci(b["value"], b["value_ci95"]),
            ci(o["value"], o["value_ci95"]),
            ci(d["mean"], d["ci95"]),
        )
    return table


@app.command("tune")
def tune_command(
    scenario: ScenarioArg = None,
    out: Annotated[
        str | None, typer.Option("--out", "-o", help="Study folder (resumable).")
    ] = None,
    params: Annotated[
        list[str] | None,
        typer.Option(
            "--params",
            "-p",
            help="Parameters to tune, comma-separated key paths, each optionally KEY=LOW:HIGH "
            "(default: vehicles.gain, and filter.gain with the filter on). Repeatable.",
            show_default=False,
        ),
    ] = None,
    objective: Annotated[
        list[str] | None,
        typer.Option(
            "--objective",
            help="METRIC[:AGG], AGG worst (default), mean, median or qP; several give a "
            "Pareto front. Comma-separated or repeated (default settling_time_radius).",
            show_default=False,
        ),
    ] = None,
    trials: Annotated[
        int | None, typer.Option("--trials", "-n", help="Monte Carlo trials per candidate [20].")
    ] = None,
    budget: Annotated[int | None, typer.Option("--budget", help="Candidates in all [50].")] = None,
    seed: Annotated[int | None, typer.Option("--seed", help="Root seed of the study [0].")] = None,
    margin: Annotated[
        float | None, typer.Option("--margin", help="Spectral radii at most 1 - margin [0.05].")
    ] = None,
    sampler: Annotated[
        str | None, typer.Option("--sampler", help="auto, tpe, gp, nsga2 or random [auto].")
    ] = None,
    batch: Annotated[
        int | None, typer.Option("--batch", help="Candidates proposed and run together.")
    ] = None,
    validation_trials: Annotated[
        int | None, typer.Option("--validation-trials", help="Fresh trials [--trials].")
    ] = None,
    config: Annotated[
        str | None, typer.Option("--config", help="A TOML file with a [tune] table.")
    ] = None,
    set_: SetOpt = None,
    workers: Annotated[
        int | None,
        typer.Option("--workers", "-w", min=0, help="Local worker processes (0: no Dask)."),
    ] = None,
    scheduler: Annotated[
        str | None, typer.Option("--scheduler", help="Address of an existing Dask scheduler.")
    ] = None,
    slurm: Annotated[
        bool, typer.Option("--slurm", help="Run the workers as SLURM batch jobs (dask-jobqueue).")
    ] = False,
    pbs: Annotated[bool, typer.Option("--pbs", help="Run the workers as PBS batch jobs.")] = False,
    partition: Annotated[str | None, _batch("partition (PBS: queue).")] = None,
    account: Annotated[str | None, _batch("account to charge.")] = None,
    walltime: Annotated[str | None, _batch("time limit, [D-]HH:MM:SS.")] = None,
    job_cores: Annotated[int | None, _batch("cores (workers) per job.")] = None,
    job_memory: Annotated[str | None, _batch("memory per job, e.g. 4GB.")] = None,
    jobs: Annotated[int | None, _batch("how many.")] = None,
    job_extra: Annotated[
        list[str] | None, _batch("one more #SBATCH/#PBS directive (repeat).")
    ] = None,
    figures: Annotated[
        bool, typer.Option("--figures/--no-figures", help="Write figures to OUT/figures.")
    ] = True,
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="No progress bar or table.")] = False,
) -> None:
    """Tune gains from the stability analysis and Monte Carlo (Optuna; resumable).

    Candidates the analysis finds infeasible are never simulated. Writes
    OUT/best.toml, OUT/study.nc, OUT/study.csv, OUT/validation.json and
    OUT/figures/; the same command again resumes an interrupted study.
    """
    from .tune import require_optuna
    from .tune import tune as run_tune
    from .tune.search import read_tune_table

    guarded(require_optuna)
    if out is None:
        raise fail("--out: missing, expected a folder for the study")
    options: dict[str, Any] = guarded(lambda: read_tune_table(config)) if config else {}
    given = {
        "params": [p for text in params for p in text.split(",") if p.strip()] if params else None,
        "objectives": [o for text in objective for o in text.split(",")] if objective else None,
        "trials": trials,
        "budget": budget,
        "seed": seed,
        "margin": margin,
        "sampler": sampler,
        "batch": batch,
        "validation_trials": validation_trials,
    }
    options.update({k: v for k, v in given.items() if v is not None})
    places = (
        ("--workers", workers is not None),
        ("--scheduler", scheduler is not None),
        ("--slurm", slurm),
        ("--pbs", pbs),
    )
    where = [name for name, on in places if on]
    if len(where) > 1:
        raise fail(f"{where[0]}: got {' and '.join(where)}, expected at most one")
    given_jobs = (
        ("partition", partition),
        ("account", account),
        ("walltime", walltime),
        ("cores", job_cores),
        ("memory", job_memory),
        ("jobs", jobs),
        ("extra", job_extra or None),
    )
    job_options = {key: value for key, value in given_jobs if value is not None}
    cluster: dict[str, Any] | None = None
    if slurm or pbs:
        cluster = {"system": "slurm" if slurm else "pbs", **job_options}
    elif job_options:
        option = {"cores": "job-cores", "memory": "job-memory", "extra": "job-extra"}
        first = next(iter(job_options))
        raise fail(
            f"--{option.get(first, first)}: a batch-job option, expected with --slurm or --pbs"
        )
    sc = guarded(lambda: _load(scenario or DEFAULT_SCENARIO, list(set_ or [])))
    try:
        with _warnings_as_lines():
            result = guarded(
                lambda: run_tune(
                    sc,
                    out,
                    workers=workers,
                    scheduler=scheduler,
                    cluster=cluster,
                    progress=False if quiet else None,
                    figures=figures,
                    **options,
                )
            )
    except KeyboardInterrupt:
        raise fail(
            f"interrupted: the candidates finished are stored in {out}; run the same command "
            "again to go on",
            EXIT_INTERRUPTED,
        ) from None
    if quiet:
        return
    states = [c.state for c in result.candidates]
    console.print(
        f"{len(states)} candidates: {states.count('feasible')} feasible, "
        f"{states.count('infeasible')} infeasible (not simulated), "
        f"{states.count('diverged')} with a diverged trial",
        highlight=False,
    )
    console.print(_tune_table(result))
    console.print(
        f"best scenario: {Path(out) / 'best.toml'}; study: {Path(out) / 'study.nc'}",
        highlight=False,
        soft_wrap=True,
    )


# ---------------------------------------------------------------- view
@app.command("view")
def view_command(
    path: Annotated[Path, typer.Argument(help="A run folder or a sweep folder.")],
    out: Annotated[
        Path | None, typer.Option("--out", "-o", help="Write the page to this HTML file instead.")
    ] = None,
    port: Annotated[int, typer.Option("--port", help="Port on 127.0.0.1 (0: a free one).")] = 0,
    no_open: Annotated[bool, typer.Option("--no-open", help="Do not open a browser.")] = False,
) -> None:
    """Show a run or a sweep in the browser: served on 127.0.0.1, or one offline HTML file."""
    _require("view")
    from .view.pages import page_of
    from .view.serve import PageServer

    # The port is bound first: a port in use is refused before the page is built.
    server = guarded(lambda: PageServer("", port)) if out is None else None
    try:
        html, note = guarded(lambda: page_of(path))
    except BaseException:
        if server is not None:
            server.close()
        raise
    _note(note, False)
    if out is not None:
        from .view import write_page

        target = out
        written = guarded(lambda: write_page(html, target))
        console.print(f"wrote {written}", highlight=False, soft_wrap=True)
        return
    assert server is not None  # bound above when there is no --out
    server.publish(html)
    console.print(f"serving {path} at {server.url} (Ctrl-C to stop)", highlight=False)
    if not no_open:
        import webbrowser

        webbrowser.open(server.url)
    try:
        server.serve_forever()
    except KeyboardInterrupt:
        pass
    finally:
        server.close()


# ---------------------------------------------------------------- agent, world, launch
# ---------------------------------------------------------------- (decentralized runtime)


def _option(default: Any, help: str) -> Any:
    """A runtime option's default and its help (the flag is the field's name)."""
    return field(default=default, metadata={"help": help})


# The runtime's options (see docs/runtime.md), declared once: each field of
# `_RuntimeOptions` is an option --field-name of `agent`, `world` and `launch`,
# with the field's type, default and help (see `_with_runtime_options`).
@dataclass(frozen=True)
class _RuntimeOptions:
    team: str = _option("default", "Key prefix: encircle/<team>/...")
    clock: str = _option("lockstep", "lockstep (virtual time) or realtime.")
    # `_option` is a dataclasses.field (the lists are never shared: the default is None).
    listen: list[str] | None = _option(None, "Zenoh endpoint(s) to listen on.")  # noqa: RUF009
    connect: list[str] | None = _option(None, "Zenoh endpoint(s) to connect to.")  # noqa: RUF009
    deadline: float = _option(1.0, "Lock-step: wall s the world waits for a tick.")
    wait: float | None = _option(None, "Wall s an agent waits for its neighbours.")
    stale_ticks: int | None = _option(
        None, "Ticks after which a silent neighbour is dropped (default: graph.stale_ticks)."
    )
    startup_timeout: float = _option(30.0, "s to wait for agents.")
    idle_timeout: float = _option(10.0, "s of world silence to exit.")
    seed: int | None = _option(None, "Root seed (default: scenario's).")
    loss: float = _option(0.0, "Probability a data message is lost.")
    duplicate: float = _option(0.0, "Probability it is sent twice.")
    delay: float = _option(0.0, "Probability it is delayed.")
    delay_time: float = _option(0.05, "Delay, wall s.")
    fault_seed: int | None = _option(None, "Seed of the faults.")
    keys: str | None = _option(None, "Team keys (encircle keys): mutual TLS, signed messages.")
    zenoh_config: str | None = _option(None, "A Zenoh configuration file (JSON5).")
    insecure: bool = _option(False, "Allow endpoints off loopback without keys.")
    max_missed: float = _option(0.05, "Fraction of ticks a vehicle may miss.")
    max_speed: float = _option(100.0, "Hard limit on commanded speed, m/s.")
    max_turn_rate: float = _option(100.0, "Hard limit on commanded turn rate, rad/s.")
    resilient: int = _option(0, "W-MSR: drop the F most extreme neighbour terms (F).")

    def config(self, default_listen: str) -> RuntimeConfig:
        """The :class:`~encircle.runtime.config.RuntimeConfig` these options describe.

        The options are its fields of the same names, but for the endpoints (the
        default ``default_listen`` and the world's loopback endpoint) and the
        faults: the :class:`~encircle.runtime.config.Faults` fields of the same
        names, with ``fault_seed`` for its ``seed``.
        """
        from .runtime.config import DEFAULT_ENDPOINT, Faults, RuntimeConfig

        given = {f.name: getattr(self, f.name) for f in fields(self)}
        given["faults"] = Faults(
            seed=given.pop("fault_seed"),
            **{f.name: given.pop(f.name) for f in fields(Faults) if f.name != "seed"},
        )
        given["listen"] = tuple(given["listen"] or [default_listen])
        given["connect"] = tuple(given["connect"] or [DEFAULT_ENDPOINT])
        return RuntimeConfig(**given)


def _warn_insecure(cfg: RuntimeConfig) -> None:
    from .runtime.launch import insecure_warning

    warning = insecure_warning(cfg)
    if warning is not None:
        err_console.print(warning, highlight=False, soft_wrap=True)


_RtSummary = Annotated[str | None, typer.Option("--summary", help="Write counters as JSON here.")]


def _with_runtime_options(command: Callable[..., None]) -> Callable[..., None]:
    """Give ``command`` the options of :class:`_RuntimeOptions`.

    ``command`` declares its own parameters and ``runtime: _RuntimeOptions``;
    the command typer sees has, in place of ``runtime``, one option per field,
    and ``command`` is called with them gathered into ``runtime``.
    """
    hints = inspect.get_annotations(_RuntimeOptions, eval_str=True)
    shared = [
        inspect.Parameter(
            f.name,
            inspect.Parameter.POSITIONAL_OR_KEYWORD,
            default=f.default,
            annotation=Annotated[
                hints[f.name],
                typer.Option("--" + f.name.replace("_", "-"), help=f.metadata["help"]),
            ],
        )
        for f in fields(_RuntimeOptions)
    ]
    params: list[inspect.Parameter] = []
    for p in inspect.signature(command, eval_str=True).parameters.values():
        params += shared if p.name == "runtime" else [p]

    @functools.wraps(command)
    def with_options(**kwargs: Any) -> None:
        runtime = _RuntimeOptions(**{p.name: kwargs.pop(p.name) for p in shared})
        command(runtime=runtime, **kwargs)

    with_options.__signature__ = inspect.Signature(params)  # type: ignore[attr-defined]
    with_options.__annotations__ = {p.name: p.annotation for p in params}
    return with_options


def _runtime_command(name: str) -> Callable[[Callable[..., None]], Callable[..., None]]:
    """Register a command ``name`` of the runtime, with the options of :class:`_RuntimeOptions`."""

    def register(command: Callable[..., None]) -> Callable[..., None]:
        return app.command(name)(_with_runtime_options(command))

    return register


@_runtime_command("agent")
def agent_cmd(
    scenario: Annotated[str, typer.Argument(help="Scenario file or preset name.")],
    vehicle: Annotated[int, typer.Option("--vehicle", help="This agent's vehicle, 1..N.")],
    runtime: _RuntimeOptions,
    summary: _RtSummary = None,
    ros2: Annotated[
        bool,
        typer.Option(
            "--ros2",
            help="Drive a ROS 2 robot (docs/ros2.md); any ROS "
            "arguments follow --ros-args at the end.",
        ),
    ] = False,
    namespace: Annotated[str, typer.Option(help="--ros2: the node's namespace, e.g. /r1.")] = "",
    pose_type: Annotated[str, typer.Option(help="--ros2: own pose from odom or pose.")] = "odom",
    target_type: Annotated[str, typer.Option(help="--ros2: the target as pose or point.")] = "pose",
    stamped: Annotated[bool, typer.Option(help="--ros2: send TwistStamped.")] = False,
    frame: Annotated[str, typer.Option(help="--ros2: the own pose's frame_id.")] = "odom",
    team_frame: Annotated[str, typer.Option(help="--ros2: the team's frame_id.")] = "map",
    transform: Annotated[
        str, typer.Option(help="--ros2: X,Y,YAW of the robot frame in the team frame.")
    ] = "0,0,0",
    stale: Annotated[
        float | None, typer.Option(help="--ros2: s after which a pose is stale (2 T_s).")
    ] = None,
) -> None:
    """Run one vehicle's sampled controller (and, on a leader, its filter) over Zenoh."""
    from .runtime.config import DEFAULT_ENDPOINT
    from .runtime.launch import read_scenario, run_agent

    def go() -> None:
        cfg = runtime.config(DEFAULT_ENDPOINT)
        if not runtime.listen:
            cfg = replace(cfg, listen=(cfg.agent_listen,))
        _warn_insecure(cfg)
        if not ros2:
            if _ROS_ARGS:
                raise fail("--ros-args: only with --ros2")
            run_agent(read_scenario(scenario), vehicle, cfg, summary)
            return
        from .runtime.ros2.frames import Frame, Ros2Options

        opts = Ros2Options(
            namespace, pose_type, target_type, stamped, frame, team_frame,  # type: ignore[arg-type]
            Frame.parse(transform), stale, ros_args=tuple(_ROS_ARGS),
        )  # fmt: skip
        sc = read_scenario(scenario)
        try:
            from .runtime.ros2.agent import EXIT_LOST, run_ros2_agent
        except ImportError as exc:
            raise fail(
                f"--ros2: needs the ros2 extra (pip install 'encircle[ros2]'): {exc}"
            ) from None
        out = run_ros2_agent(sc, vehicle, cfg, opts, summary)
        stopped = out["ros2"]["stopped"]
        if stopped and stopped.startswith("signal-"):
            raise typer.Exit(128 + int(stopped.partition("-")[2]))
        if stopped != "done":
            raise fail(f"agent {vehicle} stopped the robot: {stopped} (see its log)", EXIT_LOST)

    guarded(go)


@_runtime_command("world")
def world_cmd(
    scenario: Annotated[str, typer.Argument(help="Scenario file or preset name.")],
    runtime: _RuntimeOptions,
    log: Annotated[str | None, typer.Option("--log", help="Write the record (.npz) here.")] = None,
    summary: _RtSummary = None,
    rerun: Annotated[str | None, typer.Option("--rerun", help="Write a Rerun .rrd live.")] = None,
    mcap: Annotated[str | None, typer.Option("--mcap", help="Write an MCAP file live.")] = None,
    ros2: Annotated[
        bool, typer.Option("--ros2", help="Simulate the team as ROS 2 robots (docs/ros2.md).")
    ] = False,
) -> None:
    """Emulate the plant and the camera, run the clock and log the run."""
    from .runtime.config import DEFAULT_ENDPOINT
    from .runtime.launch import read_scenario, run_world

    live: dict[Any, str] = {k: p for k, p in (("rerun", rerun), ("mcap", mcap)) if p is not None}
    if ros2:
        if rerun or log:
            raise fail("--ros2: the ROS 2 world writes --summary and --mcap (no --log/--rerun)")
        from .runtime.ros2.frames import Ros2Options

        sc = guarded(lambda: read_scenario(scenario))
        try:
            from .runtime.ros2.world import run_ros2_world
        except ImportError as exc:
            raise fail(
                f"--ros2: needs the ros2 extra (pip install 'encircle[ros2]'): {exc}"
            ) from None
        cfg = guarded(lambda: runtime.config(DEFAULT_ENDPOINT))
        opts = Ros2Options(ros_args=tuple(_ROS_ARGS))
        out = guarded(lambda: run_ros2_world(sc, cfg, opts, summary, mcap))
        if out["stopped"].startswith("signal-"):
            raise typer.Exit(128 + int(out["stopped"].partition("-")[2]))
        return
    if _ROS_ARGS:
        raise fail("--ros-args: only with --ros2")

    def go() -> World:
        cfg = runtime.config(DEFAULT_ENDPOINT)
        _warn_insecure(cfg)
        return run_world(read_scenario(scenario), cfg, log, summary, live)

    world = guarded(go)
    if not world.done:
        raise fail("the world did not finish (see its log)", 1)


@_runtime_command("launch")
def launch_cmd(
    scenario: Annotated[str, typer.Argument(help="Scenario file or preset name.")],
    out: Annotated[str, typer.Option("--out", help="Output directory.")],
    runtime: _RuntimeOptions,
    kill: Annotated[
        list[str] | None,
        typer.Option("--kill", help="VEHICLE@T[:T2]: kill at run time T s, restart at T2 s."),
    ] = None,
    no_plots: Annotated[bool, typer.Option("--no-plots", help="Do not draw figures.")] = False,
    rerun: _RerunOpt = False,
    mcap: _McapOpt = False,
) -> None:
    """Start the world and one agent process per vehicle, run, stop them, save the result.

    Exit status: 0 for a clean run; 2 for bad input or a process that could
    not bind, connect, read its keys or write; 4 when the run finished but is
    unhealthy (messages refused for security reasons, commands clipped,
    deadlines missed beyond --max-missed, a process that died); 128 + the
    signal after SIGINT or SIGTERM (a partial result is saved).
    """
    from .runtime.config import DEFAULT_ENDPOINT
    from .runtime.launch import (
        EXIT_UNHEALTHY,
        Interrupted,
        Kill,
        LaunchReport,
        launch,
        read_scenario,
    )

    def go() -> LaunchReport:
        cfg = runtime.config(DEFAULT_ENDPOINT)
        _warn_insecure(cfg)
        kills = [Kill.parse(k) for k in kill or []]
        live = [k for k, on in (("rerun", rerun), ("mcap", mcap)) if on]
        for kind in live:
            _require(f"--{kind}")
        report = launch(read_scenario(scenario), out, cfg, kills=kills, live=live)  # type: ignore[arg-type]
        w = report.world
        rejected = sum(w.get("rejected", {}).values())
        console.print(
            f"{report.result.scenario.name}: {w.get('ticks')} ticks in "
            f"{w.get('wall_elapsed', 0.0):.2f} s ({cfg.clock}); missed deadlines "
            f"{sum(w.get('missed_deadlines', {}).values())}, rejected messages {rejected}; "
            f"wrote {out}",
            highlight=False,
        )
        console.print(_metrics_table(report.result))
        if not no_plots and report.health.interrupted is None:
            from .plotting import plot_result

            plot_result(report.result, Path(out) / "figures")
        return report

    try:
        report = guarded(go)
    except Interrupted as stop:
        raise fail(str(stop), 128 + stop.signum) from None
    for problem in report.health.problems:
        err_console.print(f"unhealthy: {problem}", highlight=False, soft_wrap=True)
    if report.health.interrupted is not None:
        raise typer.Exit(128 + report.health.interrupted)
    if not report.health.ok:
        raise typer.Exit(EXIT_UNHEALTHY)


@app.command("recover")
def recover_cmd(
    directory: Annotated[str, typer.Argument(metavar="DIR", help="A launch's --out.")],
    no_plots: Annotated[bool, typer.Option("--no-plots", help="Do not draw figures.")] = False,
) -> None:
    """Save a launched run whose launcher died (SIGKILL) from its processes' records.

    Writes result.nc, metrics.json, runtime.json (and figures/) from logs/world.npz;
    exit status 4 (the run is reported unhealthy: it was recovered).
    """
    from .runtime.launch import EXIT_UNHEALTHY, recover

    report = guarded(lambda: recover(directory))
    console.print(_metrics_table(report.result))
    if not no_plots:
        from .plotting import plot_result

        plot_result(report.result, Path(directory) / "figures")
    for problem in report.health.problems:
        err_console.print(f"unhealthy: {problem}", highlight=False, soft_wrap=True)
    raise typer.Exit(EXIT_UNHEALTHY)


# ---------------------------------------------------------------- keys
keys_app = typer.Typer(
    help="A team's keys: a certificate authority and one certificate per process.",
    no_args_is_help=True,
)
app.add_typer(keys_app, name="keys")


@keys_app.command("init")
def keys_init(
    directory: Annotated[str, typer.Argument(metavar="DIR", help="Where the keys live.")],
    team: Annotated[str, typer.Option("--team", help="Team name (in the certificates).")] = (
        "default"
    ),
) -> None:
    """Make the team's certificate authority (ca.pem; keep ca.key offline once issued)."""
    from .runtime.keys import init_team

    path = guarded(lambda: init_team(directory, team))
    console.print(f"wrote {path} and {path.with_suffix('.key')}", highlight=False)


@keys_app.command("issue")
def keys_issue(
    directory: Annotated[str, typer.Argument(metavar="DIR", help="Holds ca.pem and ca.key.")],
    vehicle: Annotated[
        int | None, typer.Option("--vehicle", help="Issue vehicle I's key pair.")
    ] = None,
    world: Annotated[bool, typer.Option("--world", help="Issue the world's key pair.")] = False,
    host: Annotated[
        list[str] | None,
        typer.Option("--host", help="Host name or address it serves (repeat; default loopback)."),
    ] = None,
) -> None:
    """Issue one process's key pair and certificate (identity in the certificate)."""
    from .runtime.keys import LOCAL_HOSTS, identity, issue

    if world == (vehicle is not None):
        raise fail("--vehicle/--world: give exactly one of --vehicle I and --world")
    if vehicle is not None and vehicle < 1:
        raise fail(f"--vehicle: got {vehicle}, expected a vehicle number >= 1")
    name = identity(0 if world else int(vehicle or 0))
    path = guarded(lambda: issue(directory, name, host or LOCAL_HOSTS))
    console.print(f"wrote {path} and {path.with_suffix('.key')} for {name}", highlight=False)


#: What follows ``--ros-args`` on the command line: ROS's own arguments (remapping).
_ROS_ARGS: list[str] = []


def entry(argv: list[str] | None = None) -> Any:
    """Console-script entry point (``--ros-args ...`` at the end is handed to ROS)."""
    args = list(argv if argv is not None else sys.argv[1:])
    _ROS_ARGS[:] = []
    if "--ros-args" in args:
        at = args.index("--ros-args")
        _ROS_ARGS[:] = args[at + 1 :]
        del args[at:]
    return app(args=args, prog_name="encircle")


if __name__ == "__main__":
    sys.exit(entry())
