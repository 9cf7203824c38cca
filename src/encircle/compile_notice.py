"""A one-line notice with a spinner while Numba compiles kernels.

The first run in a fresh environment compiles the kernels it needs (Numba's cache
is empty) and would sit silent for tens of seconds. :func:`compile_notice` shows
``compiling kernels, once: ~N s`` on one line of a terminal for exactly as long as
something compiles, and nothing otherwise.

How a compile is known: a Numba dispatcher first looks for the signature in memory,
then in its on-disk cache (the ``*.nbi`` index beside the cached objects), and only
on a miss compiles, inside the event ``"numba:compile"`` (``numba.core.event``). A
listener on that event therefore fires for real compiles only, never for a cache
load, and from the first kernel the run dispatches: no guess about which kernels
and signatures a run needs, and a refused run (validated before any kernel is
dispatched) shows nothing. Nested compiles (a kernel's callees) count as one.

The ``~N`` is :data:`COMPILE_SECONDS` of the run's schedule and mode, measured (see its
comment).
Importing this module imports neither Numba nor rich.
"""

from __future__ import annotations

import threading
from collections.abc import Iterator
from contextlib import contextmanager
from typing import IO, Any

__all__ = ["COMPILE_SECONDS", "compile_notice", "expected_compile_seconds"]

#: Seconds a cold run spends compiling, by schedule and mode, rounded. A run compiles
#: only the kernels of the features it uses, so these are the presets' (a fixed team,
#: no safety filter): the CPU time (user) of ``encircle run PRESET -q --no-plots`` with
#: ``NUMBA_CACHE_DIR`` an empty folder, minus that of the same run with the cache filled
#: (paper-sim-case1, exact: 7.44 s - 1.94 s; paper-experiment, sampled: 6.80 s -
#: 1.76 s), and the first ``simulate`` of the same presets on the vehicle schedule
#: (15.7 s and 16.0 s of CPU time, most of it compiling). With the safety filter, Case
#: 1's kernel took 14 s.
COMPILE_SECONDS = {
    ("trials", "exact"): 6,
    ("trials", "sampled"): 5,
    ("vehicles", "exact"): 16,
    ("vehicles", "sampled"): 16,
}


def expected_compile_seconds(schedule: str, mode: str) -> int:
    """:data:`COMPILE_SECONDS` of a schedule and mode (the largest for any other pair)."""
    return COMPILE_SECONDS.get((schedule, mode), max(COMPILE_SECONDS.values()))


#: The spinner's frames and their period, s.
FRAMES = "⠋⠙⠹⠸⠼⠴⠦⠧⠇⠏"
PERIOD = 0.1


class _Spinner:
    """The notice line: drawn by a thread while compiles are under way.

    ``stream`` is a terminal; ``text`` the notice. :meth:`start` and :meth:`stop`
    nest (the listener's start and end events).
    """

    def __init__(self, stream: IO[str], text: str) -> None:
        self.stream = stream
        self.text = text
        self.depth = 0
        self.lock = threading.Lock()
        self.done = threading.Event()
        self.thread: threading.Thread | None = None

    def start(self) -> None:
        with self.lock:
            self.depth += 1
            if self.depth == 1:
                self.done.clear()
                self.thread = threading.Thread(target=self._draw, daemon=True)
                self.thread.start()

    def stop(self) -> None:
        with self.lock:
            self.depth = max(0, self.depth - 1)
            thread = self.thread if self.depth == 0 else None
            if thread is not None:
                self.thread = None
                self.done.set()
        if thread is not None:
            thread.join()

    def _draw(self) -> None:
        k = 0
        while True:
            self.stream.write(f"\r{FRAMES[k % len(FRAMES)]} {self.text}")
            self.stream.flush()
            k += 1
            if self.done.wait(PERIOD):
                break
        # Leave the line as it was: carriage return, clear to the end of the line.
        self.stream.write("\r\x1b[2K")
        self.stream.flush()


@contextmanager
def compile_notice(mode: str, console: Any, schedule: str = "trials") -> Iterator[None]:
    """Show the compile notice on ``console`` (a rich Console) while the body compiles.

    Parameters
    ----------
    mode : {"exact", "sampled"}
        The run's mode: with ``schedule``, picks the expected duration of
        :data:`COMPILE_SECONDS`.
    console : rich.console.Console
        Where the notice goes; nothing is shown unless it is a terminal.
    schedule : {"trials", "vehicles"}
        The schedule the run will take (the vehicle schedule for large teams).
    """
    if not console.is_terminal:
        yield
        return
    from numba.core import event

    seconds = expected_compile_seconds(schedule, mode)
    spinner = _Spinner(console.file, f"compiling kernels, once: ~{seconds} s")

    class Listener(event.Listener):
        def on_start(self, ev: Any) -> None:
            spinner.start()

        def on_end(self, ev: Any) -> None:
            spinner.stop()

    with event.install_listener("numba:compile", Listener()):
        try:
            yield
        finally:
            while spinner.depth:  # an exception inside a compile: clear the line
                spinner.stop()
