"""The one Numba decorator of the kernels, and the freshness stamp of their cache."""

from __future__ import annotations

import hashlib
from pathlib import Path
from typing import Any

import numba as nb

_HERE = Path(__file__).resolve().parent


def _source_stamp() -> bytes | None:
    """A hash of every kernels module and of the layouts and safety blocks they compile in
    (None: no sources)."""
    h = hashlib.sha256()
    try:
        for path in (
            *sorted(_HERE.glob("*.py")),
            _HERE.parent / "layout.py",
            _HERE.parent / "safety.py",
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
        # The private attribute of Numba's IndexDataCacheFile (checked by the tests);
        # without it the kernels keep Numba's own per-file stamp.
        cache_file: Any = getattr(getattr(dispatcher, "_cache", None), "_cache_file", None)
        if SOURCE_STAMP is not None and hasattr(cache_file, "_source_stamp"):
            cache_file._source_stamp = SOURCE_STAMP
        return dispatcher

    return apply
