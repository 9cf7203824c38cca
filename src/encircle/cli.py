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


# ---------------------------------------------------------------- agent, world, launch
# ---------------------------------------------------------------- (decentralized runtime)


def entry(argv: list[str] | None = None) -> Any:
    """Console-script entry point."""
    return app(args=argv if argv is not None else sys.argv[1:], prog_name="encircle")
