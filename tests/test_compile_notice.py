"""The notice ``compiling kernels, once: ~N s`` while Numba compiles.

The mechanism on a small function compiled on purpose (a terminal console, a
non-terminal one, a function already compiled), then the command end to end on a
pseudo-terminal with an empty Numba cache: the notice appears while the kernels
compile, and a run refused before it starts prints its error line only.
"""

from __future__ import annotations

import io
import os
import pty
import re
import select
import subprocess
import sys
import time
from pathlib import Path

import numba
from rich.console import Console
from typer.testing import CliRunner

import encircle
from encircle.cli import app
from encircle.compile_notice import COMPILE_SECONDS, compile_notice

SRC = Path(encircle.__file__).resolve().parent.parent
NOTICE = "compiling kernels, once: ~"


def _compile_something() -> None:
    @numba.njit(cache=False)
    def add_one(x: float) -> float:
        return x + 1.0

    assert add_one(1.0) == 2.0


def test_notice_on_a_terminal_while_compiling() -> None:
    out = io.StringIO()
    with compile_notice("exact", Console(file=out, force_terminal=True)):
        _compile_something()
    text = out.getvalue()
    assert f"{NOTICE}{COMPILE_SECONDS['trials', 'exact']} s" in text
    assert "\n" not in text  # one line, redrawn in place
    assert text.endswith("\r\x1b[2K")  # and cleared when the compile ends


def test_the_estimate_is_the_schedules() -> None:
    out = io.StringIO()
    with compile_notice("sampled", Console(file=out, force_terminal=True), "vehicles"):
        _compile_something()
    assert f"{NOTICE}{COMPILE_SECONDS['vehicles', 'sampled']} s" in out.getvalue()
    assert COMPILE_SECONDS["vehicles", "sampled"] != COMPILE_SECONDS["trials", "sampled"]


def test_no_notice_off_a_terminal() -> None:
    out = io.StringIO()
    with compile_notice("sampled", Console(file=out, force_terminal=False)):
        _compile_something()
    assert out.getvalue() == ""


def test_no_notice_without_a_compile() -> None:
    @numba.njit(cache=False)
    def twice(x: float) -> float:
        return 2.0 * x

    twice(1.0)  # compiled before the notice is armed
    out = io.StringIO()
    with compile_notice("exact", Console(file=out, force_terminal=True)):
        assert twice(2.0) == 4.0
    assert out.getvalue() == ""


def _env(cache: Path) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k not in ("FORCE_COLOR", "TTY_COMPATIBLE")}
    return {**env, "PYTHONPATH": str(SRC), "NUMBA_CACHE_DIR": str(cache), "TERM": "xterm"}


def _on_pty(args: list[str], cache: Path, cwd: Path, until: str | None, limit: float) -> str:
    """Run ``python -m encircle.cli ARGS`` with stderr on a pseudo-terminal.

    Reads the terminal until ``until`` appears (then stops the run) or the run
    ends; returns what it printed there.
    """
    master, slave = pty.openpty()
    proc = subprocess.Popen(
        [sys.executable, "-m", "encircle.cli", *args],
        stdin=subprocess.DEVNULL,
        stdout=subprocess.DEVNULL,
        stderr=slave,
        env=_env(cache),
        cwd=cwd,
    )
    os.close(slave)
    seen = b""
    deadline = time.monotonic() + limit
    try:
        while time.monotonic() < deadline:
            ready, _, _ = select.select([master], [], [], 0.2)
            if ready:
                try:
                    chunk = os.read(master, 4096)
                except OSError:  # the run ended and closed the terminal
                    break
                if not chunk:
                    break
                seen += chunk
                if until is not None and until.encode() in seen:
                    break
            elif proc.poll() is not None:
                break
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.wait()
        os.close(master)
    return seen.decode(errors="replace")


def test_cli_notice_on_a_terminal_with_an_empty_cache(tmp_path: Path) -> None:
    cache = tmp_path / "numba-cache"
    cache.mkdir()
    text = _on_pty(
        ["run", "paper-sim-case1", "--no-plots", "--out", str(tmp_path / "out")],
        cache,
        tmp_path,
        until=NOTICE,
        limit=120.0,
    )
    assert re.search(r"compiling kernels, once: ~\d+ s", text), text


def test_cli_refused_run_prints_only_its_error(tmp_path: Path) -> None:
    cache = tmp_path / "numba-cache"
    cache.mkdir()
    text = _on_pty(
        ["run", "paper-sim-case1", "--trials", "0", "--out", str(tmp_path / "out")],
        cache,
        tmp_path,
        until=None,
        limit=60.0,
    )
    lines = [line for line in re.sub(r"\x1b\[[0-9;]*m", "", text).splitlines() if line.strip()]
    assert len(lines) == 1, text
    assert "--trials" in lines[0]
    assert NOTICE not in text


def test_cli_no_notice_when_stderr_is_not_a_terminal(tmp_path: Path) -> None:
    # CliRunner's stderr is a buffer, not a terminal: whether or not this tree's cache
    # holds the kernels, nothing about compiling is printed.
    result = CliRunner().invoke(
        app,
        ["run", "paper-sim-case1", "--no-plots", "--set", "duration=0.5", "--out",
         str(tmp_path / "out")],
    )  # fmt: skip
    assert result.exit_code == 0, result.output
    assert "compiling" not in result.output
