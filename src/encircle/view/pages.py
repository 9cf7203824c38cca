"""The page of a folder: a run folder's viewer or a sweep folder's summary."""

from __future__ import annotations

from pathlib import Path

from ..errors import InputError
from ..io import NETCDF_FILE, load_result
from .run_page import run_html
from .sweep_page import sweep_html

__all__ = ["page_of"]


def page_of(path: str | Path) -> tuple[str, str]:
    """The HTML page of the run, sweep or tune folder ``path``, and one line saying what it shows.

    A folder holding ``result.nc`` is a run; one holding a tune's ``study.nc``
    a tune, shown as a sweep over its candidates; one holding a sweep's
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
    from ..tune.outcome import STUDY_NC

    if (folder / STUDY_NC).is_file():
        from ..tune import load_study

        # A tune's study has the layout of a sweep with one axis, its candidates.
        ds = load_study(folder)
        html, cells = sweep_html(ds, title=f"tune {folder.name or folder}")
        return html, f"view: tune study of {cells} candidates"
    if (folder / MANIFEST).is_file() or (folder / RESULT).is_file():
        from ..sweep import load_sweep

        ds = load_sweep(folder)
        html, cells = sweep_html(ds, title=folder.name or str(folder))
        return html, f"view: sweep of {cells} cells"
    raise InputError(
        "path",
        f"got '{folder}', expected a run folder (with {NETCDF_FILE}) or a sweep folder "
        f"(with {MANIFEST} or {RESULT})",
    )
