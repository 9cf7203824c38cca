"""The package version (the one place it is written: pyproject.toml reads it from here),
and the digest of the code that makes a run's numbers.

Versions follow ``MAJOR.MINOR.PATCH``: MINOR goes up with any change of the numbers a
run gives for the same scenario and seed (the arithmetic, the draws, a default), PATCH
for changes that leave every number as it was, MAJOR (from 1.0) for changes of the
public interface. Between releases the version alone cannot tell two builds apart, so
what a sweep stores is also stamped with :func:`numbers_digest`.
"""

from __future__ import annotations

import hashlib
from functools import lru_cache
from pathlib import Path

__all__ = ["NUMBER_SOURCES", "__version__", "numbers_digest"]

__version__ = "0.2.0"

#: The sources (package-relative globs) whose code makes a run's numbers: the compiled
#: kernels, the layouts, safety blocks and trigonometry they compile in, and the run
#: setup and draws around them.
NUMBER_SOURCES = (
    "kernels/*.py",
    "layout.py",
    "safety.py",
    "trig.py",
    "plan.py",
    "simulate.py",
    "metrics.py",
)


@lru_cache(maxsize=1)
def numbers_digest() -> str:
    """SHA-256 (hex) of the package version and of every file of :data:`NUMBER_SOURCES`.

    Two installations with the same digest compute the same numbers for the same
    scenario and seed (on the same platform); a sweep refuses to resume cells stored
    under another digest (:class:`encircle.sweep.store.Store`).
    """
    here = Path(__file__).resolve().parent
    h = hashlib.sha256(__version__.encode())
    for pattern in NUMBER_SOURCES:
        for path in sorted(here.glob(pattern)):
            h.update(str(path.relative_to(here)).encode())
            h.update(path.read_bytes())
    return h.hexdigest()
