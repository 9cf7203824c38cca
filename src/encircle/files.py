"""Files written whole or not at all, with the permissions a user expects.

``tempfile.mkstemp`` creates its file readable by its owner only (mode 0600), so a
file renamed from it into place would stay private; the files ``encircle`` writes
(pages, sweep stores, manifests) get ``0666`` less the process's umask instead, as
``open()`` would give them.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

__all__ = ["atomic_write", "new_file_mode"]


def new_file_mode() -> int:
    """The mode ``open()`` gives a new file: ``0o666`` less the umask."""
    mask = os.umask(0)
    os.umask(mask)
    return 0o666 & ~mask


def atomic_write(path: str | Path, payload: bytes) -> Path:
    """Write ``payload`` to ``path`` whole or not at all: a temporary file in the same
    folder, fsync, the mode of :func:`new_file_mode`, then a rename over ``path``.

    Raises
    ------
    OSError
        The folder does not exist or cannot be written.
    """
    out = Path(path)
    fd, tmp = tempfile.mkstemp(dir=out.parent, prefix=f".{out.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(payload)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, new_file_mode())
        os.replace(tmp, out)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return out
