"""The one progress bar: hidden for quick work, on a terminal or forced, or a callback."""

from __future__ import annotations

import io

from rich.console import Console

from encircle.progress import ProgressBar, ProgressCallback, progress_reporter


def _console(terminal: bool) -> Console:
    return Console(file=io.StringIO(), force_terminal=terminal)


def test_quick_work_shows_no_bar() -> None:
    bar = ProgressBar("x", show=True, console=_console(True))
    with bar:
        for k in range(11):
            bar(k / 10)
    assert bar.bar is None


def test_slow_work_shows_a_bar_on_a_terminal_only() -> None:
    shown = ProgressBar("x", console=_console(True))
    shown.start -= 10.0
    with shown:
        shown(0.1)
        assert shown.bar is not None
    hidden = ProgressBar("x", console=_console(False))
    hidden.start -= 10.0
    hidden(0.1)
    assert hidden.bar is None
    forced = ProgressBar("x", show=True, console=_console(False))
    forced.start -= 10.0
    with forced:
        forced(0.1)
        assert forced.bar is not None
    off = ProgressBar("x", show=False, console=_console(True))
    off.start -= 10.0
    off(0.1)
    assert off.bar is None


def test_projection_counts_only_the_work_since_the_start() -> None:
    # 15 of 16 tasks were done before; one more in 0.5 s projects 0.5 s: no bar.
    bar = ProgressBar("sweep", total=16, completed=15, show=True, unit="tasks")
    bar.start -= 0.5
    bar.advance()
    assert bar.bar is None and bar.completed == 16
    # 1 of 16 in 0.5 s projects 8 s: a bar counting tasks.
    slow = ProgressBar("sweep", total=16, show=True, unit="tasks", console=_console(True))
    slow.start -= 0.5
    with slow:
        slow.advance()
        assert slow.bar is not None
        assert slow.bar.tasks[0].completed == 1 and slow.bar.tasks[0].total == 16


def test_callback_instead_of_a_bar() -> None:
    seen: list[tuple[int, int]] = []
    report = progress_reporter(lambda d, t: seen.append((d, t)), "sweep", total=5, completed=2)
    assert isinstance(report, ProgressCallback)
    with report:
        report.advance()
        report.advance()
    assert seen == [(3, 5), (4, 5)]
    assert isinstance(progress_reporter(False, "sweep", total=5), ProgressBar)
