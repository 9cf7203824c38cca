"""The ``encircle`` command: a thin layer over the library (typer + rich).

Exit codes: 0 success, 2 bad input (one line, no traceback), 3 numerical
failure (the partial result is saved where the command writes results).

Sections of this module are owned by topic; each command is a small function
that parses options, calls the library and reports.
"""

from __future__ import annotations

import sys
from collections.abc import Callable
from typing import Annotated, Any, TypeVar

import typer
from rich.console import Console

from . import __version__
from .errors import EncircleError, NumericalError, ScenarioError

app = typer.Typer(
    name="encircle",
    help="Cooperative target-enclosing with consensus filters: simulate, analyse, reproduce.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)
console = Console()
err_console = Console(stderr=True)

EXIT_OK = 0
EXIT_BAD_INPUT = 2
EXIT_NUMERICAL = 3

T = TypeVar("T")


def fail(message: str, code: int = EXIT_BAD_INPUT) -> typer.Exit:
    """Print one error line to stderr and return the exit to raise."""
    err_console.print(f"[bold red]error:[/] {message}", highlight=False, soft_wrap=True)
    return typer.Exit(code)


def guarded(fn: Callable[[], T], on_numerical: Callable[[NumericalError], None] | None = None) -> T:
    """Run ``fn``, mapping library errors to the CLI's exit codes.

    ``ScenarioError`` (and ``OSError`` on outputs) exit 2; ``NumericalError``
    calls ``on_numerical`` (to save the partial result) and exits 3.
    """
    try:
        return fn()
    except NumericalError as exc:
        if on_numerical is not None:
            on_numerical(exc)
        raise fail(str(exc), EXIT_NUMERICAL) from None
    except (ScenarioError, EncircleError) as exc:
        raise fail(str(exc)) from None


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
# ---------------------------------------------------------------- reproduce (CLI issue)


# ---------------------------------------------------------------- sweep (sweeps issue)
EXIT_INTERRUPTED = 130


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
    if workers is not None and scheduler is not None:
        raise fail("--workers: got both --workers and --scheduler, expected at most one")
    source = str(guarded(lambda: study_path(study)) if study is not None else file)
    spec = guarded(lambda: load_sweep_spec(source))
    if dry_run:
        _sweep_dry_run(spec, out, workers, scheduler, estimate_cost)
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
                progress=False if quiet else None,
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
        from .sweep_plots import summary_figures

        paths = summary_figures(ds, folder / "figures")
        console.print(f"{len(paths)} figures in {folder / 'figures'}", highlight=False)


def _sweep_dry_run(
    spec: Any, out: str | None, workers: int | None, scheduler: str | None, estimate: Any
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


# ---------------------------------------------------------------- agent, world, launch
# ---------------------------------------------------------------- (decentralized runtime)


def entry(argv: list[str] | None = None) -> Any:
    """Console-script entry point."""
    return app(args=argv if argv is not None else sys.argv[1:], prog_name="encircle")
