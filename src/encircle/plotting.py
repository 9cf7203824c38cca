r"""Figures and animations of a run, in the style of the paper's Figs. 4 and 6-11.

Every figure is built on a bare :class:`matplotlib.figure.Figure` with the Agg
canvas, never through :mod:`matplotlib.pyplot`: nothing here touches a GUI or
global figure state, so it runs headless and in threads. The ``*_figure``
functions return the Figure (for notebooks); :func:`plot_result` writes them
all as PNG files; :func:`animate` writes a GIF and an MP4.

Figures (trial 0 of a multi-trial result, unless ``trial`` says otherwise):

``trajectories.png`` (:func:`trajectory_figure`, Figs. 6-8)
    Virtual-vehicle paths :math:`r_{vv,i}(t)` (eq. (6)) with x at the start and a
    dot at the end, the target path :math:`r_{obj}(t)` and the final enclosing
    circle of radius :math:`\xi` about the final virtual target :math:`r_{vobj}`.
``relative.png`` (:func:`relative_figure`, Fig. 9)
    :math:`\hat r_i - r_{obj}` (x and y), :math:`\hat r_i = r_{vv,i} - R_i`, which tends to
    :math:`r_{vobj} - r_{obj} = \mathrm{Rot}(\theta_{obj}) r_d` (eq. (12)), and
    :math:`\theta_i - \theta_{obj}`.
``measurements.png`` (:func:`measurement_figure`, Fig. 10)
    The leaders' noisy measurements :math:`\tilde r_{obj}` (eq. (32)) against the truth.
``filter.png`` (:func:`filter_figure`, Fig. 11)
    The leaders' consensus-filter states :math:`x^c_i` (eq. (34)) against the truth;
    not written when the filter is off.
``errors.png`` (:func:`error_figure`)
    The C1-C3 error signals of :mod:`encircle.metrics`; with several trials a band
    shows their range over all trials and vehicles.

:func:`graph_figure` draws information-exchange graphs (Fig. 4) from the
scenarios rather than from a run; :func:`save_figure` writes any of these
figures under the same style.

A partial result (``complete=False``) is drawn up to its last sample, with the
stop time in every title.
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import TYPE_CHECKING, Any, cast

import matplotlib as mpl
import numpy as np
from matplotlib.animation import FFMpegWriter, FuncAnimation, PillowWriter
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.colors import to_hex
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Circle, FancyArrowPatch, Polygon

from .graph import TARGET

if TYPE_CHECKING:
    from .graph import Graph
    from .results import Result

__all__ = [
    "FIGURE_FILES",
    "STYLE",
    "animate",
    "error_figure",
    "filter_figure",
    "frame_indices",
    "graph_figure",
    "measurement_figure",
    "plot_min_separation",
    "plot_result",
    "relative_figure",
    "save_figure",
    "trajectory_figure",
    "vehicle_colors",
]

#: File written by :func:`plot_result` for each figure function.
FIGURE_FILES = {
    "trajectory": "trajectories.png",
    "relative": "relative.png",
    "measurement": "measurements.png",
    "filter": "filter.png",
    "error": "errors.png",
}

#: Matplotlib settings every figure is drawn under (a journal-like look; fonts
#: bundled with matplotlib so the pixels do not depend on the machine's fonts).
STYLE: dict[str, Any] = {
    "font.family": "DejaVu Sans",
    "font.size": 9.0,
    "axes.titlesize": 9.5,
    "axes.labelsize": 9.0,
    "legend.fontsize": 7.5,
    "xtick.labelsize": 8.0,
    "ytick.labelsize": 8.0,
    "xtick.direction": "in",
    "ytick.direction": "in",
    "xtick.top": True,
    "ytick.right": True,
    "axes.grid": True,
    "grid.color": "0.85",
    "grid.linewidth": 0.6,
    "lines.linewidth": 1.2,
    "legend.frameon": True,
    "legend.framealpha": 0.9,
    "savefig.dpi": 150,
    "figure.dpi": 100,
}

_TRUE: dict[str, Any] = {"color": "black", "linewidth": 1.4, "linestyle": "--"}


@contextmanager
def _style() -> Iterator[None]:
    # cast: matplotlib types rc keys as a Literal of every known key.
    with mpl.rc_context(cast(Any, STYLE)):
        yield


def _new_figure(figsize: tuple[float, float], dpi: float | None) -> Figure:
    fig = Figure(figsize=figsize, dpi=dpi if dpi is not None else STYLE["figure.dpi"])
    FigureCanvasAgg(fig)
    return fig


def _colors(n: int) -> list[Any]:
    """One colour per vehicle: tab10 up to ten vehicles, viridis beyond."""
    if n <= 10:
        return [mpl.colormaps["tab10"](i) for i in range(n)]
    cmap = mpl.colormaps["viridis"]
    return [cmap(x) for x in np.linspace(0.0, 0.9, n)]


def vehicle_colors(n: int) -> list[str]:
    """The colours of vehicles 1..n in every figure, as ``#rrggbb`` (for the browser viewer)."""
    return [to_hex(c) for c in _colors(n)]


def _check(result: Result, trial: int) -> int:
    if not 0 <= trial < result.trials:
        raise ValueError(f"trial: got {trial}, expected 0 <= trial < {result.trials}")
    if result.time.size == 0:
        raise ValueError("result: got a result with no samples, expected at least one")
    return trial


def _title(result: Result, what: str) -> str:
    name = result.scenario.name
    if result.complete:
        return f"{what} — {name}"
    return f"{what} — {name} (partial: stopped at t = {result.time[-1]:.4g} s)"


def _trial_label(result: Result, trial: int) -> str:
    return f", trial {result.first_trial + trial}" if result.trials > 1 else ""


def _leaders(result: Result) -> np.ndarray:
    """0-based leader indices."""
    return np.asarray(result.scenario.network.leaders, dtype=int) - 1


def _time_axis(ax: Axes, result: Result) -> None:
    ax.set_xlabel("time t [s]")
    t = result.time
    if t.size > 1:
        ax.set_xlim(float(t[0]), float(t[-1]))


# --------------------------------------------------------------------- figures
def trajectory_figure(
    result: Result,
    *,
    trial: int = 0,
    figsize: tuple[float, float] = (6.4, 4.6),
    dpi: float | None = None,
) -> Figure:
    r"""Trajectories of the virtual vehicles and the target (the paper's Figs. 6-8).

    Draws :math:`r_{vv,i}(t)` per vehicle (x: initial, dot: final position), the
    target path :math:`r_{obj}(t)` and the final enclosing circle
    :math:`\|r - r_{vobj}(t_{end})\| = \xi`; equal axis scales.

    Parameters
    ----------
    result : Result
    trial : int
        Index into the result's trial axis.
    figsize : (float, float)
        Inches.
    dpi : float, optional

    Returns
    -------
    matplotlib.figure.Figure
    """
    k = _check(result, trial)
    d = result.data
    n = result.scenario.vehicles.count
    xi = result.scenario.formation.radius
    colors = _colors(n)
    with _style():
        fig = _new_figure(figsize, dpi)
        ax = fig.add_subplot()
        xv, yv = d["x_vv"][k], d["y_vv"][k]
        for i in range(n):
            ax.plot(xv[:, i], yv[:, i], color=colors[i], label=f"vehicle {i + 1}")
            ax.plot(xv[0, i], yv[0, i], "x", color=colors[i], markersize=7, mew=1.5)
            ax.plot(xv[-1, i], yv[-1, i], "o", color=colors[i], markersize=5)
        ax.plot(d["target_x"], d["target_y"], label="target $r_{obj}$", zorder=3, **_TRUE)
        ax.plot(d["target_x"][-1], d["target_y"][-1], "*", color="black", markersize=10)
        centre = (float(d["x_vobj"][-1]), float(d["y_vobj"][-1]))
        ax.add_patch(
            Circle(centre, xi, fill=False, color="0.45", linestyle=":", linewidth=1.2, zorder=1)
        )
        handles, labels = ax.get_legend_handles_labels()
        handles += [
            Line2D([], [], color="0.45", linestyle=":", linewidth=1.2),
            Line2D([], [], color="black", marker="x", linestyle="none", markersize=7, mew=1.5),
            Line2D([], [], color="black", marker="o", linestyle="none", markersize=5),
        ]
        labels += [f"final circle, ξ = {xi:g} m", "initial $r_{vv,i}$", "final $r_{vv,i}$"]
        ax.legend(handles, labels, loc="upper left", bbox_to_anchor=(1.02, 1.0), borderaxespad=0)
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
        ax.set_title(_title(result, "Trajectories" + _trial_label(result, k)))
        fig.tight_layout()
    return fig


def relative_figure(
    result: Result,
    *,
    trial: int = 0,
    figsize: tuple[float, float] = (6.4, 6.0),
    dpi: float | None = None,
) -> Figure:
    r"""Time plots of :math:`\hat r_i - r_{obj}` and :math:`\theta_i - \theta_{obj}` (Fig. 9).

    :math:`\hat r_i = r_{vv,i} - R_i` (eq. (17)); under C1-C2 it tends to the
    virtual target, so :math:`\hat r_i - r_{obj} \to r_{vobj} - r_{obj}`
    (dashed, eq. (12)). The heading difference is wrapped to :math:`(-\pi, \pi]`.
    """
    k = _check(result, trial)
    d = result.data
    n = result.scenario.vehicles.count
    colors = _colors(n)
    t = result.time
    rel_x = d["x_vv"][k] - d["R_x"][k] - d["target_x"][:, None]
    rel_y = d["y_vv"][k] - d["R_y"][k] - d["target_y"][:, None]
    heading = result.errors["err_heading"][k]
    with _style():
        fig = _new_figure(figsize, dpi)
        axes = fig.subplots(3, 1, sharex=True)
        limits = (d["x_vobj"] - d["target_x"], d["y_vobj"] - d["target_y"], np.zeros_like(t))
        names = (
            r"$\hat{x}_i - x_{obj}$ [m]",
            r"$\hat{y}_i - y_{obj}$ [m]",
            r"$\theta_i - \theta_{obj}$ [rad]",
        )
        series = zip(axes, (rel_x, rel_y, heading), limits, names, strict=True)
        for ax, values, limit, name in series:
            for i in range(n):
                ax.plot(t, values[:, i], color=colors[i], label=f"vehicle {i + 1}")
            ax.plot(t, limit, label="limit", **{**_TRUE, "linewidth": 1.0})
            ax.set_ylabel(name)
        axes[0].legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0)
        axes[2].set_ylim(-math.pi * 1.05, math.pi * 1.05)
        axes[2].set_yticks([-math.pi, -math.pi / 2, 0.0, math.pi / 2, math.pi])
        axes[2].set_yticklabels(["−π", "−π/2", "0", "π/2", "π"])
        _time_axis(axes[2], result)
        axes[0].set_title(_title(result, "Relative position and heading" + _trial_label(result, k)))
        fig.tight_layout()
    return fig


def _leader_signal_figure(
    result: Result,
    trial: int,
    xname: str,
    yname: str,
    what: str,
    symbol: str,
    figsize: tuple[float, float],
    dpi: float | None,
) -> Figure:
    k = _check(result, trial)
    d = result.data
    n = result.scenario.vehicles.count
    colors = _colors(n)
    t = result.time
    with _style():
        fig = _new_figure(figsize, dpi)
        axes = fig.subplots(2, 1, sharex=True)
        for ax, name, truth, axis in zip(
            axes, (xname, yname), (d["target_x"], d["target_y"]), "xy", strict=True
        ):
            for i in _leaders(result):
                ax.plot(
                    t, d[name][k][:, i], color=colors[i], linewidth=0.9, label=f"leader {i + 1}"
                )
            ax.plot(t, truth, label=f"true ${axis}_{{obj}}$", **_TRUE)
            ax.set_ylabel(f"${symbol}_{axis}$ [m]")
        axes[0].legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0)
        _time_axis(axes[1], result)
        axes[0].set_title(_title(result, what + _trial_label(result, k)))
        fig.tight_layout()
    return fig


def measurement_figure(
    result: Result,
    *,
    trial: int = 0,
    figsize: tuple[float, float] = (6.4, 4.4),
    dpi: float | None = None,
) -> Figure:
    r"""The leaders' measurements :math:`\tilde r_{obj} = r_{obj} + w_i` (eq. (32), Fig. 10).

    Measurements are drawn once per sensor period and held in between.
    """
    return _leader_signal_figure(
        result, trial, "meas_x", "meas_y", "Leaders' noisy measurements", r"\tilde{r}", figsize, dpi
    )


def filter_figure(
    result: Result,
    *,
    trial: int = 0,
    figsize: tuple[float, float] = (6.4, 4.4),
    dpi: float | None = None,
) -> Figure:
    r"""The leaders' consensus-filter outputs :math:`x^c_i` (eq. (34), Fig. 11).

    Raises
    ------
    ValueError
        When the result's scenario has the filter off (``filter.enabled = false``).
    """
    if not result.scenario.filter.enabled:
        raise ValueError("filter.enabled: got false, expected a result with the filter on")
    return _leader_signal_figure(
        result, trial, "filter_x", "filter_y", "Consensus-filter outputs", "x^c", figsize, dpi
    )


def error_figure(
    result: Result,
    *,
    trial: int = 0,
    figsize: tuple[float, float] = (6.4, 6.0),
    dpi: float | None = None,
) -> Figure:
    r"""The control-objective errors C1-C3 against time.

    C1 :math:`\|r_{vv,i} - r_{vobj}\| - \xi` [m], C2 the spacing error [rad], C3
    :math:`\theta_i - \theta_{obj}` [rad] (see :mod:`encircle.metrics`). With
    several trials a grey band shows the range over all trials and vehicles.
    """
    k = _check(result, trial)
    e = result.errors
    n = result.scenario.vehicles.count
    colors = _colors(n)
    t = result.time
    names = (
        ("err_radius", r"C1: $\|r_{vv,i} - r_{vobj}\| - \xi$ [m]"),
        ("err_spacing", "C2: spacing error [rad]"),
        ("err_heading", r"C3: $\theta_i - \theta_{obj}$ [rad]"),
    )
    with _style():
        fig = _new_figure(figsize, dpi)
        axes = fig.subplots(3, 1, sharex=True)
        for ax, (key, label) in zip(axes, names, strict=True):
            err = e[key]
            if result.trials > 1:
                ax.fill_between(
                    t,
                    np.nanmin(err, axis=(0, 2)),
                    np.nanmax(err, axis=(0, 2)),
                    color="0.8",
                    linewidth=0,
                    label=f"range, {result.trials} trials",
                )
            for i in range(n):
                ax.plot(t, err[k][:, i], color=colors[i], label=f"vehicle {i + 1}")
            ax.axhline(0.0, color="black", linewidth=0.8)
            ax.set_ylabel(label)
        axes[0].legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0)
        _time_axis(axes[2], result)
        axes[0].set_title(_title(result, "Control-objective errors" + _trial_label(result, k)))
        fig.tight_layout()
    return fig


def plot_result(
    result: Result, directory: Path | str, *, trial: int = 0, dpi: float = 150
) -> list[Path]:
    """Write every figure of a run as PNG into ``directory`` (created if needed).

    Parameters
    ----------
    result : Result
        Complete or partial (``complete=False``) run.
    directory : pathlib.Path
    trial : int
        Which trial to draw (the error figure also shows the range over trials).
    dpi : float
        Resolution of the PNG files.

    Returns
    -------
    list of pathlib.Path
        The files written, in the order of :data:`FIGURE_FILES`; ``filter.png``
        is left out when the filter is off.
    """
    result.require_signals("figures")
    out = Path(directory)
    out.mkdir(parents=True, exist_ok=True)
    makers = {
        "trajectory": trajectory_figure,
        "relative": relative_figure,
        "measurement": measurement_figure,
        "filter": filter_figure,
        "error": error_figure,
    }
    written: list[Path] = []
    for key, make in makers.items():
        if key == "filter" and not result.scenario.filter.enabled:
            continue
        written.append(save_figure(make(result, trial=trial), out / FIGURE_FILES[key], dpi=dpi))
    return written


def save_figure(fig: Figure, path: Path | str, *, dpi: float = 150) -> Path:
    """Write a figure of this module as a PNG file under :data:`STYLE`.

    Parameters
    ----------
    fig : matplotlib.figure.Figure
        A figure returned by one of the ``*_figure`` functions.
    path : pathlib.Path
        The file; its folder must exist.
    dpi : float
        Resolution of the file.

    Returns
    -------
    pathlib.Path
    """
    out = Path(path)
    with _style():
        fig.savefig(out, dpi=dpi)
    return out


def graph_figure(
    graphs: Sequence[tuple[str, Graph]],
    *,
    figsize: tuple[float, float] | None = None,
    dpi: float | None = None,
) -> Figure:
    """Information-exchange graphs side by side, one panel each (the paper's Fig. 4).

    The vehicles sit on a circle in numbering order (networkx's circular
    layout) in the colours of the other figures, the target in the middle.
    A pair of opposite edges is one plain line (an undirected edge); a single
    edge ``j -> i`` (i receives j's information) is an arrow; the target's
    edges, which make their heads leaders, are arrows out of the target.

    Parameters
    ----------
    graphs : sequence of (str, Graph)
        Panel title and graph.
    figsize : (float, float), optional
        Inches; 3.2 by 3.2 per panel by default.
    dpi : float, optional

    Returns
    -------
    matplotlib.figure.Figure
    """
    import networkx as nx

    if not graphs:
        raise ValueError("graphs: got none, expected at least one (title, Graph) pair")
    size = figsize if figsize is not None else (3.2 * len(graphs), 3.6)
    with _style():
        fig = _new_figure(size, dpi)
        axes = fig.subplots(1, len(graphs), squeeze=False)[0]
        for ax, (title, graph) in zip(axes, graphs, strict=True):
            g = graph.to_networkx()
            vehicles = list(range(1, graph.n + 1))
            # Vehicle 1 at the top, the others counter-clockwise, as in the paper's drawing.
            pos = {
                node: np.array([-xy[1], xy[0]]) for node, xy in nx.circular_layout(vehicles).items()
            }
            pos[TARGET] = np.zeros(2)
            for a, b in g.edges:
                undirected = g.has_edge(b, a)
                if undirected and str(a) > str(b):
                    continue
                ax.add_patch(
                    FancyArrowPatch(
                        tuple(pos[a]),
                        tuple(pos[b]),
                        arrowstyle="-" if undirected else "-|>",
                        mutation_scale=11,
                        shrinkA=11,
                        shrinkB=11,
                        color="0.35" if undirected else "black",
                        linewidth=1.2,
                        zorder=1,
                    )
                )
            colors = _colors(graph.n)
            for i in vehicles:
                x, y = pos[i]
                ax.plot(x, y, "o", markersize=19, color=colors[i - 1], zorder=2)
                ax.text(x, y, str(i), ha="center", va="center", color="white", zorder=3)
            ax.plot(0.0, 0.0, "s", markersize=21, color="black", zorder=2)
            ax.text(0.0, 0.0, "T", ha="center", va="center", color="white", zorder=3)
            ax.set_xlim(-1.35, 1.35)
            ax.set_ylim(-1.35, 1.35)
            ax.set_aspect("equal")
            ax.set_axis_off()
            ax.set_title(title)
        handles = [
            Line2D([], [], color="black", marker="s", linestyle="none", markersize=8),
            Line2D([], [], color="black", marker=r"$\rightarrow$", linestyle="none", markersize=10),
            Line2D([], [], color="0.35", linewidth=1.2),
        ]
        labels = ["target T", "j → i: i receives j", "undirected edge"]
        fig.legend(handles, labels, loc="lower center", ncols=3, frameon=False)
        # Not tight_layout: it ignores the equal aspect and crops the titles.
        fig.subplots_adjust(left=0.02, right=0.98, top=0.9, bottom=0.1, wspace=0.05)
    return fig


# ------------------------------------------------------------------- animation
def frame_indices(n_t: int, max_frames: int) -> np.ndarray:
    """At most ``max_frames`` evenly spaced record indices, first and last included.

    The frames of :func:`animate` and of the browser viewer (:mod:`encircle.view`).

    Parameters
    ----------
    n_t : int
        Number of recorded samples.
    max_frames : int
        Upper bound on the number of indices returned.

    Returns
    -------
    numpy.ndarray of int, shape (n_frames,), increasing
    """
    count = max(1, min(n_t, max_frames))
    return np.unique(np.round(np.linspace(0, n_t - 1, count)).astype(int))


def _triangle(x: float, y: float, theta: float, length: float) -> np.ndarray:
    """Vertices (3, 2) of an isosceles triangle at (x, y) pointing along theta."""
    body = np.array([[0.6, 0.0], [-0.4, 0.35], [-0.4, -0.35]]) * length
    c, s = math.cos(theta), math.sin(theta)
    return body @ np.array([[c, s], [-s, c]]) + np.array([x, y])


def _bounds(result: Result, k: int, pad: float) -> tuple[float, float, float, float]:
    d = result.data
    xs = np.concatenate([d["x"][k].ravel(), d["x_vv"][k].ravel(), d["target_x"]])
    ys = np.concatenate([d["y"][k].ravel(), d["y_vv"][k].ravel(), d["target_y"]])
    xs, ys = xs[np.isfinite(xs)], ys[np.isfinite(ys)]
    return (
        float(xs.min()) - pad,
        float(xs.max()) + pad,
        float(ys.min()) - pad,
        float(ys.max()) + pad,
    )


def animate(
    result: Result,
    directory: Path | str,
    *,
    fps: int = 20,
    max_frames: int = 200,
    trial: int = 0,
    formats: Sequence[str] = ("gif", "mp4"),
    dpi: float = 100,
) -> list[Path]:
    r"""Animate the team enclosing the target; write ``animation.gif`` and ``animation.mp4``.

    Vehicles are oriented triangles at :math:`(x_i, y_i, \theta_i)` (eq. (4)),
    virtual vehicles dots at :math:`r_{vv,i}` (eq. (6)) with their trails, the
    target a star with its path, and the desired circle of radius :math:`\xi`
    about the virtual target :math:`r_{vobj}` (eq. (12)). The record is
    subsampled to at most ``max_frames`` evenly spaced frames.

    Parameters
    ----------
    result : Result
    directory : pathlib.Path
        Created if needed.
    fps : int
        Frames per second of the files.
    max_frames : int
        Upper bound on the number of frames.
    trial : int
    formats : sequence of {"gif", "mp4"}
        The GIF is written with Pillow, the MP4 (H.264) with the ffmpeg binary
        bundled by ``imageio-ffmpeg``.
    dpi : float
        Pixels per inch of the 6.4 x 4.8 inch frames.

    Returns
    -------
    list of pathlib.Path
        The files written.
    """
    result.require_signals("figures")
    k = _check(result, trial)
    if fps < 1:
        raise ValueError(f"fps: got {fps}, expected a whole number >= 1")
    if max_frames < 1:
        raise ValueError(f"max_frames: got {max_frames}, expected a whole number >= 1")
    unknown = sorted(set(formats) - {"gif", "mp4"})
    if unknown:
        raise ValueError(f"formats: got {unknown[0]!r}, expected 'gif' or 'mp4'")
    out = Path(directory)
    out.mkdir(parents=True, exist_ok=True)
    d = result.data
    n = result.scenario.vehicles.count
    xi = result.scenario.formation.radius
    colors = _colors(n)
    frames = frame_indices(result.time.size, max_frames)
    x, y, th = d["x"][k], d["y"][k], d["theta"][k]
    xv, yv = d["x_vv"][k], d["y_vv"][k]
    size = 0.15 * xi

    with _style():
        fig = _new_figure((6.4, 4.8), dpi)
        ax = fig.add_subplot()
        x0, x1, y0, y1 = _bounds(result, k, 0.2 * xi)
        ax.set_xlim(x0, x1)
        ax.set_ylim(y0, y1)
        ax.set_aspect("equal", adjustable="box")
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
        ax.set_title(_title(result, "Target enclosing" + _trial_label(result, k)))
        (target_path,) = ax.plot([], [], color="black", linestyle="--", linewidth=1.0)
        (target_dot,) = ax.plot([], [], "*", color="black", markersize=11, label="target")
        circle = Circle(
            (0.0, 0.0), xi, fill=False, color="0.45", linestyle=":", linewidth=1.2, label="ξ circle"
        )
        ax.add_patch(circle)
        trails = [ax.plot([], [], color=c, linewidth=0.9, alpha=0.7)[0] for c in colors]
        bodies = [Polygon(np.zeros((3, 2)), closed=True, color=c, alpha=0.85) for c in colors]
        for body in bodies:
            ax.add_patch(body)
        dots = ax.scatter(
            xv[0], yv[0], s=14, c=colors, edgecolors="black", linewidths=0.4, zorder=4
        )
        clock = ax.text(0.02, 0.96, "", transform=ax.transAxes, va="top", fontsize=8.5)
        proxies = [
            Line2D([], [], color="0.3", marker=">", linestyle="none", markersize=8),
            Line2D([], [], color="0.3", marker="o", linestyle="none", markersize=4),
        ]
        handles, labels = ax.get_legend_handles_labels()
        ax.legend([*handles, *proxies], [*labels, "vehicle", "virtual vehicle"], loc="lower right")
        fig.tight_layout()

        def draw(j: int) -> list[Any]:
            m = int(frames[j])
            target_path.set_data(d["target_x"][: m + 1], d["target_y"][: m + 1])
            target_dot.set_data([d["target_x"][m]], [d["target_y"][m]])
            circle.set_center((float(d["x_vobj"][m]), float(d["y_vobj"][m])))
            for i in range(n):
                trails[i].set_data(xv[: m + 1, i], yv[: m + 1, i])
                bodies[i].set_xy(_triangle(x[m, i], y[m, i], th[m, i], size))
            dots.set_offsets(np.column_stack([xv[m], yv[m]]))
            clock.set_text(f"t = {result.time[m]:.1f} s")
            return [target_path, target_dot, circle, *trails, *bodies, dots, clock]

        anim = FuncAnimation(fig, draw, frames=len(frames), blit=False, repeat=False)
        written: list[Path] = []
        for fmt in formats:
            path = out / f"animation.{fmt}"
            if fmt == "gif":
                anim.save(path, writer=PillowWriter(fps=fps), dpi=dpi)
            else:
                anim.save(path, writer=_mp4_writer(fps), dpi=dpi)
            written.append(path)
    return written


def _mp4_writer(fps: int) -> FFMpegWriter:
    """An H.264 writer driving the ffmpeg binary that ``imageio-ffmpeg`` ships."""
    import imageio_ffmpeg

    mpl.rcParams["animation.ffmpeg_path"] = imageio_ffmpeg.get_ffmpeg_exe()
    return FFMpegWriter(fps=fps, codec="libx264", extra_args=["-pix_fmt", "yuv420p"])


def plot_min_separation(
    results: Sequence[Result],
    *,
    labels: Sequence[str] | None = None,
    trial: int = 0,
    figsize: tuple[float, float] = (6.4, 3.6),
    dpi: float | None = None,
) -> Figure:
    r"""The smallest body-centre separation :math:`\min_{i<j} \|r_i - r_j\|` against time.

    One line per result (trial ``trial`` of each), with the bodies' contact distance
    :math:`2\rho` (``safety.robot_radius`` of the first result) drawn: below it two
    bodies overlap. ``labels``: one per result (default the scenario names).
    """
    if not results:
        raise ValueError("results: got none, expected at least one result")
    names = list(labels) if labels is not None else [r.scenario.name for r in results]
    if len(names) != len(results):
        raise ValueError(f"labels: got {len(names)}, expected one per result ({len(results)})")
    colors = _colors(len(results))
    with _style():
        fig = _new_figure(figsize, dpi)
        ax = fig.subplots()
        for res, name, color in zip(results, names, colors, strict=True):
            k = _check(res, trial)
            x, y = res["x"][k], res["y"][k]
            n = x.shape[1]
            i, j = np.triu_indices(n, 1)
            sep = np.hypot(x[:, i] - x[:, j], y[:, i] - y[:, j]).min(axis=1)
            ax.plot(res.time, sep, color=color, label=f"{name} (min {np.nanmin(sep):.3g} m)")
        rho = results[0].scenario.safety.robot_radius
        ax.axhline(2 * rho, color="black", linestyle="--", linewidth=1.0)
        ax.annotate(
            f"2 robot_radius = {2 * rho:g} m (bodies touch)",
            (0.01, 2 * rho),
            xycoords=("axes fraction", "data"),
            ha="left",
            va="bottom",
            fontsize=7.5,
        )
        ax.set_yscale("log")
        ax.set_ylabel(r"$\min_{i<j} \|r_i - r_j\|$ [m]")
        _time_axis(ax, results[0])
        ax.legend(loc="center right")
        ax.set_title(_title(results[0], "Smallest body-centre separation"))
        fig.tight_layout()
    return fig
