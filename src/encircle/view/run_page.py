r"""The page of a run: the plane, play controls and time plots, built with Bokeh.

What the page shows (trial by trial, a selector for a multi-trial result):

* the plane, equal scales: the target :math:`r_{obj}` (a star) and its whole
  path (dashed), the enclosing circle of radius :math:`\xi` about the
  virtual target :math:`r_{vobj}` (12), each vehicle as a triangle at
  :math:`(x_i, y_i)` pointing along :math:`\theta_i` (4) with its virtual
  point :math:`r_{vv,i}` (6) and the trail of that point so far; the graph's
  vehicle-vehicle edges between virtual points and, dashed, the target's
  edges to the leaders, whose bodies have a black outline;
* play / pause, a speed in multiples of real time, a slider over the frames
  and the time of the frame shown;
* time plots of the C1-C3 errors of :mod:`encircle.metrics` and of the
  leaders' filter estimates :math:`x^c_i` (34) against the true target (the
  held measurements (32) when the filter is off), each with a cursor at the
  frame's time;
* a click on a body or on a curve highlights that vehicle everywhere (a
  click on empty space clears it); hovering a body shows its numbers.

The frames are recorded samples, never interpolated: frame ``j`` is record
index ``frames[j]`` of :func:`view_frames`, so the bodies sit exactly at the
recorded poses. The page ships only those samples (see :class:`ViewLimits`):
at most :attr:`ViewLimits.max_frames` frames per trial, at most
:attr:`ViewLimits.max_trials` trials, and at most
:attr:`ViewLimits.max_samples` vehicle-samples (frames x vehicles x trials)
in all, the frames thinned evenly to fit. Every sample costs the page about
85 bytes (eight float64 values in base64).
"""

from __future__ import annotations

import html
from typing import TYPE_CHECKING, Any, NamedTuple

import numpy as np

from ..errors import InputError
from ..metrics import SUMMARY_METRICS
from ..plotting import frame_indices, vehicle_colors
from .page import Behaviour, page_document, standalone_html

if TYPE_CHECKING:
    from ..results import Result

__all__ = ["DEFAULT_LIMITS", "PageData", "ViewLimits", "run_document", "run_html", "view_frames"]


class ViewLimits(NamedTuple):
    """What a run's page ships at most.

    Attributes
    ----------
    max_frames : int
        Frames per trial (evenly spaced recorded samples, first and last included).
    max_trials : int
        Trials shown (the first ones of the result).
    max_samples : int
        Vehicle-samples in all, frames x vehicles x trials shown; the frames
        are thinned to fit.
    min_frames : int
        Fewest frames per trial; a run whose vehicles cannot have that many
        within ``max_samples`` is refused.
    """

    max_frames: int = 2000
    max_trials: int = 20
    max_samples: int = 100_000
    min_frames: int = 50


DEFAULT_LIMITS = ViewLimits()


class PageData(NamedTuple):
    """What a run's page holds, for the caller to report.

    Attributes
    ----------
    frames : numpy.ndarray of int, shape (n_frames,)
        Record indices shown.
    trials : int
        Trials shown (the result's first ``trials``).
    recorded : int
        Samples the result recorded per trial.
    """

    frames: np.ndarray
    trials: int
    recorded: int


def view_frames(result: Result, limits: ViewLimits = DEFAULT_LIMITS) -> PageData:
    """The record indices and the trials that the page of ``result`` shows.

    Raises
    ------
    NotRecordedError
        The result kept only metrics.
    InputError
        So many vehicles that even ``limits.min_frames`` frames of one trial
        exceed ``limits.max_samples``.
    """
    result.require_signals("view")
    n = result.scenario.vehicles.count
    n_t = int(result.time.size)
    if n_t == 0:
        raise InputError("result", "got a result with no samples, expected at least one")
    most = limits.max_samples // (n * limits.min_frames)
    if most < 1:
        raise InputError(
            "vehicles.count",
            f"got {n}, the viewer shows at most {limits.max_samples // limits.min_frames} "
            f"vehicles ({limits.min_frames} frames each within {limits.max_samples:,} samples)",
        )
    trials = min(result.trials, limits.max_trials, most)
    per_trial = min(limits.max_frames, limits.max_samples // (n * trials))
    return PageData(frame_indices(n_t, per_trial), trials, n_t)


def _plane_ranges(result: Result, trials: int, xi: float) -> tuple[tuple[float, float], ...]:
    """Equal-scale x and y ranges holding every body, virtual point and the target."""
    d = result.data
    xs = [d["x"][:trials].ravel(), d["x_vv"][:trials].ravel(), d["target_x"]]
    ys = [d["y"][:trials].ravel(), d["y_vv"][:trials].ravel(), d["target_y"]]
    x, y = np.concatenate(xs), np.concatenate(ys)
    x, y = x[np.isfinite(x)], y[np.isfinite(y)]
    if x.size == 0:
        x, y = np.zeros(1), np.zeros(1)
    cx, cy = (x.min() + x.max()) / 2, (y.min() + y.max()) / 2
    half = max(x.max() - x.min(), y.max() - y.min()) / 2 + 0.25 * xi
    return (float(cx - half), float(cx + half)), (float(cy - half), float(cy + half))


def _metrics_html(result: Result, trial: int) -> str:
    """The summary metrics of one trial as a small HTML table."""
    values = result.trial_metrics
    rows = []
    for m in SUMMARY_METRICS:
        v = float(values[m.name][trial])
        shown = "—" if not np.isfinite(v) else f"{v:.4g}"
        rows.append(
            f"<tr><td>{html.escape(m.objective)}</td><td>{html.escape(m.label)}</td>"
            f"<td style='text-align:right'>{shown}</td><td>{html.escape(m.unit)}</td></tr>"
        )
    return "<table style='font-size:12px'>" + "".join(rows) + "</table>"


def run_document(result: Result, limits: ViewLimits = DEFAULT_LIMITS) -> tuple[Any, PageData]:
    """The Bokeh document of the page of ``result`` and what it holds.

    Returns
    -------
    (bokeh.document.Document, PageData)
    """
    from bokeh.layouts import column, row
    from bokeh.models import (
        ColumnDataSource,
        Div,
        HoverTool,
        MultiLine,
        Range1d,
        Select,
        Slider,
        Span,
        TapTool,
        Toggle,
    )
    from bokeh.plotting import figure

    info = view_frames(result, limits)
    sc = result.scenario
    n = sc.vehicles.count
    xi = float(sc.formation.radius)
    frames = info.frames
    leaders = [int(i) - 1 for i in sc.network.leaders]
    colors = vehicle_colors(n)
    d = result.data
    errors = result.errors
    filter_on = sc.filter.enabled
    est = ("filter_x", "filter_y") if filter_on else ("meas_x", "meas_y")

    # Per trial, one row per vehicle, each cell a float64 series over the frames.
    def series(a: np.ndarray) -> list[np.ndarray]:
        return [np.ascontiguousarray(a[frames, i], dtype=float) for i in range(n)]

    trial_sources = []
    for k in range(info.trials):
        cols: dict[str, Any] = {
            "x": series(d["x"][k]),
            "y": series(d["y"][k]),
            "theta": series(d["theta"][k]),
            "xv": series(d["x_vv"][k]),
            "yv": series(d["y_vv"][k]),
            "e1": series(errors["err_radius"][k]),
            "e2": series(errors["err_spacing"][k]),
            "e3": series(errors["err_heading"][k]),
        }
        # Estimates exist on the leaders only: empty series for the followers.
        for key, name in zip(("fx", "fy"), est, strict=True):
            full = series(d[name][k])
            cols[key] = [full[i] if i in leaders else np.zeros(0) for i in range(n)]
        trial_sources.append(ColumnDataSource(cols, name=f"trial{k}"))
    frame_source = ColumnDataSource(
        {
            "time": np.asarray(result.time[frames], dtype=float),
            "index": frames.astype(np.int64),
            "tx": np.asarray(d["target_x"][frames], dtype=float),
            "ty": np.asarray(d["target_y"][frames], dtype=float),
            "vx": np.asarray(d["x_vobj"][frames], dtype=float),
            "vy": np.asarray(d["y_vobj"][frames], dtype=float),
        },
        name="frames",
    )
    edges = [(-1 if a == "target" else int(a) - 1, int(b) - 1) for a, b in sc.network.edges]
    pairs = {(a, b) for a, b in edges}
    vehicle_edges = [(a, b) for a, b in edges if a >= 0 and not (b < a and (b, a) in pairs)]
    trial_numbers = [int(t) for t in result.trial_numbers[: info.trials]]
    meta: dict[str, Any] = {
        "n": n,
        "xi": xi,
        "size": 0.15 * xi,
        "leaders": leaders,
        "colors": colors,
        "vehicle_edges": vehicle_edges,
        "leader_edges": [b for a, b in edges if a < 0],
        "trial_numbers": trial_numbers,
        "metrics": [_metrics_html(result, k) for k in range(info.trials)],
    }

    def empty(*names: str, name: str) -> ColumnDataSource:
        return ColumnDataSource({c: [] for c in names}, name=name)

    bodies = empty(
        "x",
        "y",
        "theta",
        "xs",
        "ys",
        "vehicle",
        "color",
        "line",
        "width",
        "role",
        "e1",
        "e2",
        "e3",
        name="bodies",
    )
    points = empty("x", "y", "vehicle", "color", name="points")
    links = empty("x0", "y0", "x1", "y1", name="links")
    leads = empty("x0", "y0", "x1", "y1", name="leads")
    circle = empty("x", "y", name="circle")
    target = empty("x", "y", name="target")
    trails = empty("xs", "ys", "color", name="trails")

    (x0, x1), (y0, y1) = _plane_ranges(result, info.trials, xi)
    plane = figure(
        width=620,
        height=620,
        x_range=Range1d(x0, x1),
        y_range=Range1d(y0, y1),
        x_axis_label="x [m]",
        y_axis_label="y [m]",
        tools="pan,wheel_zoom,box_zoom,reset,save",
        title=f"{sc.name}: {n} vehicles, {sc.mode}"
        + ("" if result.complete else f" (partial: stopped at t = {result.time[-1]:.4g} s)"),
        name="plane",
    )
    plane.line(
        "tx",
        "ty",
        source=frame_source,
        color="black",
        line_dash="dashed",
        legend_label="target path",
    )
    plane.multi_line("xs", "ys", source=trails, line_color="color", line_alpha=0.6, line_width=1.2)
    plane.segment(
        "x0", "y0", "x1", "y1", source=links, color="gray", line_width=1, legend_label="graph edge"
    )
    plane.segment(
        "x0",
        "y0",
        "x1",
        "y1",
        source=leads,
        color="black",
        line_dash="dotted",
        line_width=1.2,
        legend_label="target → leader",
    )
    plane.circle(
        "x",
        "y",
        radius=xi,
        source=circle,
        fill_alpha=0,
        line_color="gray",
        line_dash="dotted",
        line_width=1.5,
        legend_label=f"circle ξ = {xi:g} m",
    )
    body_renderer = plane.patches(
        "xs",
        "ys",
        source=bodies,
        fill_color="color",
        fill_alpha=0.85,
        line_color="line",
        line_width="width",
        nonselection_fill_alpha=0.25,
        nonselection_line_alpha=0.3,
        legend_label="vehicle (leaders outlined)",
    )
    plane.scatter(
        "x",
        "y",
        source=points,
        size=6,
        fill_color="color",
        line_color="black",
        nonselection_fill_alpha=0.25,
        legend_label="virtual point r_vv",
    )
    plane.scatter(
        "x", "y", source=target, marker="star", size=16, color="black", legend_label="target"
    )
    plane.legend.location = "top_left"
    plane.legend.label_text_font_size = "9pt"
    plane.legend.background_fill_alpha = 0.7
    plane.add_tools(
        TapTool(renderers=[body_renderer]),
        HoverTool(
            renderers=[body_renderer],
            tooltips=[
                ("vehicle", "@vehicle (@role)"),
                ("x, y", "@x{0.000}, @y{0.000} m"),
                ("θ", "@theta{0.000} rad"),
                ("C1", "@e1{0.0000} m"),
                ("C2", "@e2{0.0000} rad"),
                ("C3", "@e3{0.0000} rad"),
            ],
        ),
    )

    t0, t1 = float(result.time[0]), float(result.time[-1])
    time_range = Range1d(t0, t1 if t1 > t0 else t0 + 1.0)
    plots = []
    curve_sources = []
    spans = []
    names = [
        ("C1: ‖r_vv,i − r_vobj‖ − ξ [m]", "err1"),
        ("C2: spacing error [rad]", "err2"),
        ("C3: θ_i − θ_obj [rad]", "err3"),
        ("filter estimate x^c_i,x [m]" if filter_on else "measurement x (filter off) [m]", "estx"),
        ("filter estimate x^c_i,y [m]" if filter_on else "measurement y (filter off) [m]", "esty"),
    ]
    for k, (label, key) in enumerate(names):
        p = figure(
            width=560,
            height=150 if k < 4 else 175,
            x_range=time_range,
            title=label,
            tools="xpan,xwheel_zoom,reset,tap",
            name=f"plot_{key}",
        )
        src = empty("xs", "ys", "vehicle", "color", name=key)
        r = p.multi_line("xs", "ys", source=src, line_color="color", line_width=1.3)
        r.selection_glyph = MultiLine(line_color="color", line_width=3.2)
        r.nonselection_glyph = MultiLine(line_color="color", line_width=1.0, line_alpha=0.15)
        r.hover_glyph = MultiLine(line_color="color", line_width=2.6)
        p.add_tools(HoverTool(renderers=[r], tooltips=[("vehicle", "@vehicle")]))
        if key.startswith("est"):
            col = "tx" if key == "estx" else "ty"
            p.line(
                "time",
                col,
                source=frame_source,
                color="black",
                line_dash="dashed",
                legend_label="true target",
            )
            p.legend.location = "top_right"
            p.legend.label_text_font_size = "8pt"
        span = Span(
            location=t0,
            dimension="height",
            line_color="crimson",
            line_width=1.5,
            name=f"cursor_{key}",
        )
        p.add_layout(span)
        p.xaxis.axis_label = "time t [s]" if k == len(names) - 1 else None
        p.title.text_font_size = "9pt"
        plots.append(p)
        curve_sources.append(src)
        spans.append(span)

    slider = Slider(
        start=0,
        end=max(len(frames) - 1, 1),
        value=0,
        step=1,
        title="frame",
        width=440,
        name="slider",
        disabled=len(frames) < 2,
    )
    play = Toggle(label="▶ Play", button_type="success", width=90, name="play")
    rates = [0.25, 0.5, 1, 2, 5, 10, 20, 50, 100, 200]
    default = min(rates, key=lambda r: abs(np.log((t1 - t0 + 1e-9) / 20.0 / r)))
    speed = Select(
        title="speed (× real time)",
        value=f"{default:g}",
        options=[f"{r:g}" for r in rates],
        width=120,
        name="speed",
    )
    trial = Select(
        title="trial",
        value="0",
        width=110,
        name="trial",
        options=[(str(k), str(t)) for k, t in enumerate(trial_numbers)],
        disabled=info.trials < 2,
    )
    clock = Div(text="", width=300, name="clock")
    shown = f"{len(frames)} of {info.recorded} recorded samples" + (
        f"; trials {info.trials} of {result.trials}" if info.trials < result.trials else ""
    )
    notes = Div(text=f"<small>{html.escape(shown)}</small>", width=600, name="notes")
    metrics = Div(text="", width=600, name="metrics")

    widgets = (slider, play, speed, trial, clock, metrics)
    models = (frame_source, bodies, points, links, leads, circle, target, trails, *widgets)
    behaviour = Behaviour(
        "run_page.js", models, trials=trial_sources, curves=curve_sources, spans=spans, meta=meta
    )

    def callback(action: str, origin: Any = None) -> Any:
        return behaviour(action, origin=origin)

    slider.js_on_change("value", callback("frame"))
    play.js_on_change("active", callback("play"))
    trial.js_on_change("value", callback("trial"))
    for src in (bodies, points, *curve_sources):
        src.selected.js_on_change("indices", callback("select", src))
    layout = row(
        column(plane, row(play, speed, trial), slider, clock, notes, metrics),
        column(*plots),
    )
    return page_document(layout, f"encircle view: {sc.name}", lambda: callback("init")), info


def run_html(result: Result, limits: ViewLimits = DEFAULT_LIMITS) -> tuple[str, PageData]:
    """The page of ``result`` as one self-contained HTML text, and what it holds."""
    doc, info = run_document(result, limits)
    return standalone_html(doc, f"encircle view: {result.scenario.name}"), info
