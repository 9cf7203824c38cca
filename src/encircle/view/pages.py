"""The page of a folder: a run folder's viewer or a sweep folder's summary."""

from __future__ import annotations

from pathlib import Path

from ..errors import InputError
from ..io import NETCDF_FILE, load_result
from .run_page import run_html

__all__ = ["page_of"]


def page_of(path: str | Path) -> tuple[str, str]:
    """The HTML page of the run or sweep folder ``path``, and one line saying what it shows.

    A folder holding ``result.nc`` is a run; one holding a sweep's
    ``manifest.json`` or ``sweep.nc`` is a sweep.

    Raises
    ------
    InputError
        ``path`` is neither (a :class:`~encircle.errors.ResultFileError` for a
        damaged file), or a run that cannot be shown (see
        :func:`encircle.view.view_frames`).
    """
    from ..sweep.store import MANIFEST, RESULT

    folder = Path(path)
    if (folder / NETCDF_FILE).is_file() or (folder.suffix == ".nc" and folder.is_file()):
        result = load_result(folder)
        html, info = run_html(result)
        note = (
            f"view: {info.frames.size} frames of {info.recorded} recorded samples, "
            f"{info.trials} of {result.trials} trial(s)"
        )
        return html, note
    if (folder / MANIFEST).is_file() or (folder / RESULT).is_file():
        from ..sweep import load_sweep
        from .sweep_page import sweep_html

        ds = load_sweep(folder)
        html, cells = sweep_html(ds, title=folder.name or str(folder))
        return html, f"view: sweep of {cells} cells"
    raise InputError(
        "path",
        f"got '{folder}', expected a run folder (with {NETCDF_FILE}) or a sweep folder "
        f"(with {MANIFEST} or {RESULT})",
    )
