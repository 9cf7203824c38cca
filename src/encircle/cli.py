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


# The runtime's options, shared by `agent`, `world` and `launch` (see docs/runtime.md).
_RtTeam = Annotated[str, typer.Option("--team", help="Key prefix: encircle/<team>/...")]
_RtClock = Annotated[str, typer.Option("--clock", help="lockstep (virtual time) or realtime.")]
_RtListen = Annotated[
    list[str] | None, typer.Option("--listen", help="Zenoh endpoint(s) to listen on.")
]
_RtConnect = Annotated[
    list[str] | None, typer.Option("--connect", help="Zenoh endpoint(s) to connect to.")
]
_RtDeadline = Annotated[
    float, typer.Option("--deadline", help="Lock-step: wall s the world waits for a tick.")
]
_RtWait = Annotated[
    float | None, typer.Option("--wait", help="Wall s an agent waits for its neighbours.")
]
_RtStale = Annotated[
    int, typer.Option("--stale-ticks", help="Ticks after which a silent neighbour is dropped.")
]
_RtStartup = Annotated[float, typer.Option("--startup-timeout", help="s to wait for agents.")]
_RtIdle = Annotated[float, typer.Option("--idle-timeout", help="s of world silence to exit.")]
_RtSeed = Annotated[int | None, typer.Option("--seed", help="Root seed (default: scenario's).")]
_RtLoss = Annotated[float, typer.Option("--loss", help="Probability a data message is lost.")]
_RtDup = Annotated[float, typer.Option("--duplicate", help="Probability it is sent twice.")]
_RtDelay = Annotated[float, typer.Option("--delay", help="Probability it is delayed.")]
_RtDelayTime = Annotated[float, typer.Option("--delay-time", help="Delay, wall s.")]
_RtFaultSeed = Annotated[int | None, typer.Option("--fault-seed", help="Seed of the faults.")]
_RtSummary = Annotated[str | None, typer.Option("--summary", help="Write counters as JSON here.")]


def _runtime_config(
    default_listen: str, listen: list[str] | None, connect: list[str] | None, **kw: Any
) -> Any:
    from .runtime.config import DEFAULT_ENDPOINT, Faults, RuntimeConfig

    faults = Faults(
        loss=kw.pop("loss"),
        duplicate=kw.pop("duplicate"),
        delay=kw.pop("delay"),
        delay_time=kw.pop("delay_time"),
        seed=kw.pop("fault_seed"),
    )
    return RuntimeConfig(
        listen=tuple(listen or [default_listen]),
        connect=tuple(connect or [DEFAULT_ENDPOINT]),
        faults=faults,
        **kw,
    )


@app.command("agent")
def agent_cmd(
    scenario: Annotated[str, typer.Argument(help="Scenario file or preset name.")],
    vehicle: Annotated[int, typer.Option("--vehicle", help="This agent's vehicle, 1..N.")],
    team: _RtTeam = "default",
    clock: _RtClock = "lockstep",
    listen: _RtListen = None,
    connect: _RtConnect = None,
    deadline: _RtDeadline = 1.0,
    wait: _RtWait = None,
    stale_ticks: _RtStale = 3,
    startup_timeout: _RtStartup = 30.0,
    idle_timeout: _RtIdle = 10.0,
    seed: _RtSeed = None,
    loss: _RtLoss = 0.0,
    duplicate: _RtDup = 0.0,
    delay: _RtDelay = 0.0,
    delay_time: _RtDelayTime = 0.05,
    fault_seed: _RtFaultSeed = None,
    summary: _RtSummary = None,
) -> None:
    """Run one vehicle's sampled controller (and, on a leader, its filter) over Zenoh."""
    from .runtime.launch import AGENT_LISTEN, read_scenario, run_agent

    def go() -> None:
        cfg = _runtime_config(
            AGENT_LISTEN, listen, connect, team=team, clock=clock, deadline=deadline, wait=wait,
            stale_ticks=stale_ticks, startup_timeout=startup_timeout, idle_timeout=idle_timeout,
            seed=seed, loss=loss, duplicate=duplicate, delay=delay, delay_time=delay_time,
            fault_seed=fault_seed,
        )  # fmt: skip
        run_agent(read_scenario(scenario), vehicle, cfg, summary)

    guarded(go)


@app.command("world")
def world_cmd(
    scenario: Annotated[str, typer.Argument(help="Scenario file or preset name.")],
    team: _RtTeam = "default",
    clock: _RtClock = "lockstep",
    listen: _RtListen = None,
    connect: _RtConnect = None,
    deadline: _RtDeadline = 1.0,
    wait: _RtWait = None,
    stale_ticks: _RtStale = 3,
    startup_timeout: _RtStartup = 30.0,
    idle_timeout: _RtIdle = 10.0,
    seed: _RtSeed = None,
    loss: _RtLoss = 0.0,
    duplicate: _RtDup = 0.0,
    delay: _RtDelay = 0.0,
    delay_time: _RtDelayTime = 0.05,
    fault_seed: _RtFaultSeed = None,
    log: Annotated[str | None, typer.Option("--log", help="Write the record (.npz) here.")] = None,
    summary: _RtSummary = None,
) -> None:
    """Emulate the plant and the camera, run the clock and log the run."""
    from .runtime.config import DEFAULT_ENDPOINT
    from .runtime.launch import read_scenario, run_world

    def go() -> None:
        cfg = _runtime_config(
            DEFAULT_ENDPOINT, listen, connect, team=team, clock=clock, deadline=deadline,
            wait=wait, stale_ticks=stale_ticks, startup_timeout=startup_timeout,
            idle_timeout=idle_timeout, seed=seed, loss=loss, duplicate=duplicate, delay=delay,
            delay_time=delay_time, fault_seed=fault_seed,
        )  # fmt: skip
        world = run_world(read_scenario(scenario), cfg, log, summary)
        if not world.done:
            raise fail("the world did not finish (see its log)", 1)

    guarded(go)


@app.command("launch")
def launch_cmd(
    scenario: Annotated[str, typer.Argument(help="Scenario file or preset name.")],
    out: Annotated[str, typer.Option("--out", help="Output directory.")],
    team: _RtTeam = "default",
    clock: _RtClock = "lockstep",
    listen: _RtListen = None,
    connect: _RtConnect = None,
    deadline: _RtDeadline = 1.0,
    wait: _RtWait = None,
    stale_ticks: _RtStale = 3,
    startup_timeout: _RtStartup = 30.0,
    idle_timeout: _RtIdle = 10.0,
    seed: _RtSeed = None,
    loss: _RtLoss = 0.0,
    duplicate: _RtDup = 0.0,
    delay: _RtDelay = 0.0,
    delay_time: _RtDelayTime = 0.05,
    fault_seed: _RtFaultSeed = None,
    kill: Annotated[
        list[str] | None,
        typer.Option("--kill", help="VEHICLE@T[:T2]: kill at run time T s, restart at T2 s."),
    ] = None,
) -> None:
    """Start the world and one agent process per vehicle, run, stop them, save the result."""
    from .runtime.config import DEFAULT_ENDPOINT
    from .runtime.launch import Kill, launch, read_scenario

    def go() -> None:
        cfg = _runtime_config(
            DEFAULT_ENDPOINT, listen, connect, team=team, clock=clock, deadline=deadline,
            wait=wait, stale_ticks=stale_ticks, startup_timeout=startup_timeout,
            idle_timeout=idle_timeout, seed=seed, loss=loss, duplicate=duplicate, delay=delay,
            delay_time=delay_time, fault_seed=fault_seed,
        )  # fmt: skip
        kills = [Kill.parse(k) for k in kill or []]
        report = launch(read_scenario(scenario), out, cfg, kills=kills)
        w = report.world
        rejected = sum(w.get("rejected", {}).values())
        console.print(
            f"{report.result.scenario.name}: {w.get('ticks')} ticks in "
            f"{w.get('wall_elapsed', 0.0):.2f} s ({cfg.clock}); missed deadlines "
            f"{sum(w.get('missed_deadlines', {}).values())}, rejected messages {rejected}; "
            f"wrote {out}",
            highlight=False,
        )
        for name, value in report.result.metrics.items():
            shown = "never" if value is None else f"{value:.4g}"
            console.print(f"  {name:28s} {shown}", highlight=False)

    guarded(go)


def entry(argv: list[str] | None = None) -> Any:
    """Console-script entry point."""
    return app(args=argv if argv is not None else sys.argv[1:], prog_name="encircle")


if __name__ == "__main__":
    sys.exit(entry())
