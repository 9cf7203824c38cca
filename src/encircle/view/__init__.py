"""Pages in the browser: a run's interactive viewer and a sweep's interactive summary.

:mod:`~encircle.view.run_page` builds the page of a run (plane, play
controls, time plots), :mod:`~encircle.view.sweep_page` the page of a sweep
(heatmaps and metric-against-parameter plots), both with Bokeh and written by
:mod:`~encircle.view.page` as one self-contained HTML file that makes no
request to any host. :mod:`~encircle.view.serve` serves a page on the
loopback interface for ``encircle view``.
"""

from __future__ import annotations

from .page import CONTENT_SECURITY_POLICY, standalone_html, write_page
from .run_page import DEFAULT_LIMITS, PageData, ViewLimits, run_html, view_frames

__all__ = [
    "CONTENT_SECURITY_POLICY",
    "DEFAULT_LIMITS",
    "PageData",
    "ViewLimits",
    "run_html",
    "standalone_html",
    "view_frames",
    "write_page",
]
