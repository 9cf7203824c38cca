"""The one Numba decorator of the kernels, the freshness stamp of their cache, and the
lock that lets several processes fill that cache at once."""

from __future__ import annotations

import hashlib
import os
import pickle
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numba as nb

try:
    import fcntl
except ImportError:  # not POSIX: the cache is not locked
    fcntl = None  # type: ignore[assignment]

_HERE = Path(__file__).resolve().parent


def _source_stamp() -> bytes | None:
    """A hash of every kernels module and of what they compile in: the layouts, the sparse
    matrices' named tuple (``graph``), the safety blocks and constants, and the sine-cosine
    arithmetic (None: no sources)."""
    h = hashlib.sha256()
    try:
        for path in (
            *sorted(_HERE.glob("*.py")),
            _HERE.parent / "graph.py",
            _HERE.parent / "layout.py",
            _HERE.parent / "safety.py",
            _HERE.parent / "trig.py",
        ):
            h.update(path.name.encode())
            h.update(path.read_bytes())
    except OSError:
        return None
    return h.digest()


#: Numba keys a function's cache on its own source file only, but a kernel compiles
#: in the phases, constants and layouts of the other kernels modules: each kernel's
#: cache is stamped with all of them, so that editing any one recompiles them all.
SOURCE_STAMP = _source_stamp()

#: The lock file in each cache folder (:func:`cache_lock`).
LOCK_NAME = "encircle-cache.lock"


@contextmanager
def cache_lock(folder: str, exclusive: bool) -> Iterator[None]:
    """Hold the lock of the Numba cache in ``folder``: exclusive to write, shared to read.

    Numba saves a compiled signature by reading the function's index, choosing the first
    free data-file number, and writing the index and then the data file back, with no
    lock. Two processes that compile different signatures of one function at once (the
    workers of a sweep, or of ``encircle compile``) can both choose the same number: one
    signature is lost from the index, and the other's entry may then name the data of
    the first, which a later process would load and run with the wrong argument types
    (known Numba bugs). Under this lock each save is one step, and a load
    never reads an index whose data file is not written yet. ``flock`` locks are released
    when their file is closed, so a process that dies holding one frees it.

    No lock where the folder cannot be opened for writing (nothing can write there
    either) or without ``fcntl`` (not POSIX).
    """
    if fcntl is None:
        yield
        return
    try:
        fd = os.open(os.path.join(folder, LOCK_NAME), os.O_RDWR | os.O_CREAT, 0o666)
    except OSError:
        yield
        return
    try:
        fcntl.flock(fd, fcntl.LOCK_EX if exclusive else fcntl.LOCK_SH)
        yield
    finally:
        os.close(fd)


def _locked(method: Callable[..., Any], folder: str, exclusive: bool) -> Callable[..., Any]:
    def call(*args: Any) -> Any:
        with cache_lock(folder, exclusive):
            return method(*args)

    return call


#: What unpickling a cache index written by other code can raise: a type it names that
#: has since moved or gone (AttributeError, ImportError), or bytes of another format.
_OBSOLETE_INDEX = (AttributeError, ImportError, pickle.UnpicklingError, EOFError, TypeError)


def _tolerant(load_index: Callable[[], dict[Any, Any]]) -> Callable[[], dict[Any, Any]]:
    """Numba's index loader, reading an index it cannot unpickle as an empty (obsolete) one.

    Numba compares its version before it unpickles an index, but the index also pickles
    the kernels' own types (the named tuples of :mod:`.structures`); a cache written by
    an earlier version of the package can name a type that has since moved, and Numba
    lets that error escape from the first call of a kernel. Such an index is as stale as
    one with another stamp: the kernel compiles again and the next save replaces it.
    """

    def load() -> dict[Any, Any]:
        try:
            return load_index()
        except _OBSOLETE_INDEX:
            return {}

    return load


def jit(**kw: Any) -> Any:
    """``numba.njit`` with the kernels' options: cached, no GIL, NumPy error model.

    The step kernels never allocate, so they run without Numba's reference counts
    (``_nrt=False``, as in Numba's own unicode and mergesort code): measured, the
    atomic increments and decrements of every view and inlined call were a tenth of
    a small-team step. The drivers and the vehicle schedule's sweeps, which allocate
    or run a parallel loop, pass ``_nrt=True``.

    Two kinds of inlining. The phases (:mod:`.phases`, :func:`.rk4.stage`) are
    ``forceinline=True``, LLVM's ``alwaysinline``: the compiled step makes no call
    to them. LLVM inlined them by itself while they took the whole model, but with
    the phases' short argument lists its cost model keeps most of them as calls,
    which measured 22 % longer on P1 and 40 % on P2 (1,000 trials).
    ``inline="always"`` (Numba's IR inlining, before LLVM) is set where it was
    measured to matter (docs/performance.md): on the phases LLVM had left as calls
    even then (enclosing positions, leader estimates, speed statistic, the metrics'
    reductions, the RK4 combination) and on both schedules' command and observation.
    Those two are inlined in Numba's IR, not by LLVM, for the compile time: a
    function compiled on its own is optimised again inside every function that calls
    it (Numba links its LLVM module into the caller's and optimises the whole), so
    each level of calls above the phases costs the step's optimisation once more. The
    functions that only run under a feature's flag (:class:`.structures.Features`: the
    safety filter, a changing team's command) are ``forceinline`` instead: Numba's IR
    inliner would copy them in before the dead branch that holds them is pruned.
    """
    kw.setdefault("_nrt", False)
    decorate = nb.njit(cache=True, nogil=True, error_model="numpy", **kw)

    def apply(fn: Any) -> Any:
        dispatcher = decorate(fn)
        # The private attributes of Numba's IndexDataCacheFile (checked by the tests):
        # without them the kernels keep Numba's own per-file stamp, and no lock.
        cache_file: Any = getattr(getattr(dispatcher, "_cache", None), "_cache_file", None)
        if SOURCE_STAMP is not None and hasattr(cache_file, "_source_stamp"):
            cache_file._source_stamp = SOURCE_STAMP
        if hasattr(cache_file, "_load_index"):
            cache_file._load_index = _tolerant(cache_file._load_index)
        folder = getattr(cache_file, "_cache_path", None)
        if isinstance(folder, str) and hasattr(cache_file, "save"):
            cache_file.save = _locked(cache_file.save, folder, exclusive=True)
            cache_file.load = _locked(cache_file.load, folder, exclusive=False)
        return dispatcher

    return apply
