"""Progress of long work: a rich bar on the terminal, or a function of the caller's.

One bar serves every long computation (a run of the ``encircle run`` command,
the tasks of a sweep). It stays hidden for work that ends quickly: it
appears once :data:`DELAY` has passed and the work done so far projects a
total of at least :data:`MIN_SECONDS`. Rich is imported only when a bar is
drawn, so importing this module costs nothing.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable
from dataclasses import KW_ONLY, dataclass
from types import TracebackType
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from rich.console import Console
    from rich.progress import Progress

__all__ = [
    "DELAY",
    "MIN_SECONDS",
    "ProgressArg",
    "ProgressBar",
    "ProgressCallback",
    "progress_reporter",
]

#: Seconds of work before a bar may appear.
DELAY = 0.25
#: Projected duration (s) below which no bar appears.
MIN_SECONDS = 1.0

#: What a caller passes as ``progress``: show a bar (``True``), never (``False``),
#: on a terminal (``None``), or a function ``progress(done, total)`` instead.
ProgressArg = bool | Callable[[int, int], None] | None


@dataclass(eq=False, repr=False)
class ProgressBar:
    """A rich progress bar for work expected to last over :data:`MIN_SECONDS`.

    Call it with the amount done so far (``bar(0.4)`` of ``total = 1.0``, the
    form ``simulate(progress=...)`` calls), or :meth:`advance` it.

    Parameters
    ----------
    label : str
        Text in front of the bar.
    total : float
        Amount of the whole work (1.0 for a fraction).
    completed : float
        Amount done before this bar started (a resumed sweep); the projection
        of the duration counts only the work done since.
    show : bool or None
        ``None``: only when the console is a terminal; ``True``: also when it
        is not; ``False``: never.
    unit : str or None
        Shows ``done/total unit`` (``"3/16 tasks"``); ``None`` shows a percentage.
    console : rich.console.Console, optional
        Where to draw (default: standard error).
    """

    label: str
    _: KW_ONLY
    total: float = 1.0
    completed: float = 0.0
    show: bool | None = None
    unit: str | None = None
    console: Console | None = None

    def __post_init__(self) -> None:
        if self.show is None:
            self.show = (
                self.console.is_terminal if self.console is not None else sys.stderr.isatty()
            )
        self.start = time.monotonic()
        self._initial = self.completed
        self.bar: Progress | None = None
        self._task: Any = None

    def __call__(self, completed: float) -> None:
        self.completed = completed
        if not self.show:
            return
        if self.bar is None:
            if not self._long():
                return
            self._open()
        assert self.bar is not None
        self.bar.update(self._task, completed=completed)

    def advance(self, amount: float = 1.0) -> None:
        """Add ``amount`` to the work done."""
        self(self.completed + amount)

    def _long(self) -> bool:
        """Whether the work, projected from its progress so far, deserves a bar."""
        elapsed = time.monotonic() - self.start
        remaining = self.total - self._initial
        fraction = (self.completed - self._initial) / remaining if remaining > 0 else 1.0
        if fraction >= 1.0 or elapsed < DELAY:
            return False
        return fraction <= 0 or elapsed / fraction >= MIN_SECONDS

    def _open(self) -> None:
        from rich.console import Console
        from rich.progress import (
            BarColumn,
            MofNCompleteColumn,
            Progress,
            TextColumn,
            TimeElapsedColumn,
            TimeRemainingColumn,
        )

        amount = (
            [MofNCompleteColumn(), TextColumn(self.unit)]
            if self.unit is not None
            else [TextColumn("{task.percentage:>3.0f}%")]
        )
        self.bar = Progress(
            # The label is the user's text (a scenario name): shown as written, not as markup.
            TextColumn("{task.description}", markup=False),
            BarColumn(),
            *amount,
            TimeElapsedColumn(),
            TextColumn("ETA"),
            TimeRemainingColumn(),
            console=self.console if self.console is not None else Console(stderr=True),
            transient=True,
        )
        self.bar.start()
        self._task = self.bar.add_task(self.label, total=self.total)

    def __enter__(self) -> ProgressBar:
        return self

    def __exit__(
        self,
        kind: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        if self.bar is not None:
            self.bar.stop()


class ProgressCallback:
    """Progress reported to a function ``callback(done, total)`` after every step of work."""

    def __init__(self, callback: Callable[[int, int], None], *, total: int, completed: int) -> None:
        self.callback = callback
        self.total = total
        self.completed = completed

    def advance(self, amount: int = 1) -> None:
        """Add ``amount`` to the work done and tell the callback."""
        self.completed += amount
        self.callback(self.completed, self.total)

    def __enter__(self) -> ProgressCallback:
        return self

    def __exit__(self, *exc: object) -> None:
        return None


def progress_reporter(
    progress: ProgressArg, label: str, *, total: int, completed: int = 0, unit: str | None = None
) -> ProgressBar | ProgressCallback:
    """The reporter that ``progress`` asks for (see :data:`ProgressArg`), over ``total`` steps."""
    if callable(progress):
        return ProgressCallback(progress, total=total, completed=completed)
    return ProgressBar(label, total=total, completed=completed, show=progress, unit=unit)
