"""Files read only when they are regular files of a bounded size; files written whole.

Reading. Every file the package reads is first opened without blocking and checked
on the open descriptor (:func:`read_regular`): a FIFO, a device (``/dev/zero``), a
socket or a folder is refused, and so is a file larger than the reader's bound, so
no input can hang a command or make it read without limit. A file that another
library opens by name (HDF5's netCDF) is checked the same way first
(:func:`check_regular`). A refusal is an :class:`OSError` with the file's name and
a short reason, which the command prints as one line.

Writing. ``tempfile.mkstemp`` creates its file readable by its owner only (mode
0600), so a file renamed from it into place would stay private; the files
``encircle`` writes (pages, sweep stores, manifests) get ``0666`` less the
process's umask instead, as ``open()`` would give them (:func:`atomic_write`).
"""

from __future__ import annotations

import errno
import os
import stat
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import BinaryIO

__all__ = [
    "atomic_write",
    "check_regular",
    "is_regular",
    "new_file_mode",
    "read_regular",
]

_KINDS = (
    (stat.S_ISDIR, "a folder"),
    (stat.S_ISFIFO, "a FIFO"),
    (stat.S_ISCHR, "a character device"),
    (stat.S_ISBLK, "a block device"),
    (stat.S_ISSOCK, "a socket"),
)


def _check_status(st: os.stat_result, path: str | Path, limit: int) -> None:
    """Refuse what ``st`` describes unless it is a regular file of at most ``limit`` bytes."""
    if not stat.S_ISREG(st.st_mode):
        kind = next((name for test, name in _KINDS if test(st.st_mode)), "not a file")
        raise OSError(errno.EINVAL, f"{kind}, expected a regular file", str(path))
    if st.st_size > limit:
        raise OSError(errno.EFBIG, f"{st.st_size:,} bytes, expected at most {limit:,}", str(path))


def read_regular(path: str | Path, limit: int) -> bytes:
    """The bytes of ``path``, a regular file of at most ``limit`` bytes.

    The file is opened with ``O_NONBLOCK`` (opening a FIFO would otherwise wait
    for a writer) and checked with ``fstat`` on the open descriptor, so the check
    is of the very file read (a symlink to ``/dev/zero`` is a character device);
    at most ``limit + 1`` bytes are read, so a file that grows meanwhile is
    still bounded.

    Raises
    ------
    OSError
        ``filename`` set: no such file, not readable, not a regular file, or
        larger than ``limit`` bytes.
    """
    flags = os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_CLOEXEC", 0)
    fd = os.open(path, flags)
    with os.fdopen(fd, "rb", buffering=0) as stream:
        _check_status(os.fstat(fd), path, limit)
        os.set_blocking(fd, True)
        chunks = []
        left = limit + 1
        while left > 0:
            chunk = stream.read(min(left, 1 << 24))
            if not chunk:
                break
            chunks.append(chunk)
            left -= len(chunk)
    data = b"".join(chunks)
    if len(data) > limit:
        raise OSError(errno.EFBIG, f"more than {limit:,} bytes", str(path))
    return data


def check_regular(path: str | Path, limit: int) -> None:
    """Refuse ``path`` (:class:`OSError`, as :func:`read_regular`) unless it is a regular
    file of at most ``limit`` bytes; for a file another library opens by name."""
    _check_status(os.stat(path), path, limit)


def is_regular(path: str | Path) -> bool:
    """Whether ``path`` is a regular file (after symlinks), without opening it."""
    try:
        return stat.S_ISREG(os.stat(path).st_mode)
    except OSError:
        return False


def new_file_mode() -> int:
    """The mode ``open()`` gives a new file: ``0o666`` less the umask."""
    mask = os.umask(0)
    os.umask(mask)
    return 0o666 & ~mask


def atomic_write(path: str | Path, payload: bytes | Callable[[BinaryIO], object]) -> Path:
    """Write ``path`` whole or not at all: the one way the package writes a file.

    ``payload`` is the bytes, or a function that writes them to the binary stream
    it is given (a CSV or MATLAB writer). They go to a temporary file in the same
    folder, are flushed and fsynced, given the mode of :func:`new_file_mode`, and
    the file is renamed over ``path``. On any failure the temporary file is
    removed and ``path`` is as it was; an :class:`OSError` (a full disk, a
    read-only or vanished folder) is raised again as one ``OSError`` that names
    ``path``, so the command prints it as one line.

    A file written by a library that does its own I/O (HDF5's netCDF) is made in
    memory first and handed over as bytes: HDF5 writing to a full disk fails in
    its own layers, and its clean-up then reports errors at every object it
    frees, and can crash the interpreter.

    Raises
    ------
    OSError
        ``filename`` is ``path``; ``strerror`` says why (e.g. "No space left on
        device").
    """
    out = Path(path)
    tmp: str | None = None
    try:
        fd, tmp = tempfile.mkstemp(dir=out.parent, prefix=f".{out.name}.", suffix=".tmp")
        with os.fdopen(fd, "wb") as f:
            if isinstance(payload, bytes | bytearray | memoryview):
                f.write(payload)
            else:
                payload(f)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, new_file_mode())
        os.replace(tmp, out)
    except OSError as exc:
        _discard(tmp)
        reason = exc.strerror or str(exc) or type(exc).__name__
        raise OSError(exc.errno, reason, str(out)) from None
    except BaseException:
        _discard(tmp)
        raise
    return out


def _discard(tmp: str | None) -> None:
    if tmp is not None:
        try:
            Path(tmp).unlink(missing_ok=True)
        except OSError:
            pass
