r"""Summary figures of a sweep: percentile bands and heatmaps of its metrics.

For a metric :math:`m` with per-trial values :math:`m_{c,t}` in cell
:math:`c`, the figures show the percentiles :math:`P_5, P_{50}, P_{95}` over
trials :math:`t` against one axis (bands), and the median over trials on a
two-axis grid (heatmaps). Matplotlib is imported inside the functions (the
package :mod:`encircle.sweep` does not import this module), and figures are
built with :class:`matplotlib.figure.Figure` (no pyplot state).
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from .spec import is_zip_dim

if TYPE_CHECKING:
    import xarray as xr
    from matplotlib.axes import Axes

__all__ = ["band_plot", "heatmap", "summary_figures"]

#: Variables that are bookkeeping, not metrics.
SKIP = ("done", "cell_seed", "divergence_time")
MAX_PANELS = 12


@dataclass(frozen=True)
class _AxisInfo:
    """How a sweep dimension is drawn: values, tick labels, axis label, log spacing."""

    values: np.ndarray
    labels: list[str]
    name: str
    log: bool


def _axis_info(ds: xr.Dataset, dim: str) -> _AxisInfo:
    """How the sweep dimension ``dim`` is drawn."""
    if is_zip_dim(dim):
        keys = [str(k) for k, c in ds.coords.items() if c.dims == (dim,) and k != dim]
        coord = ds[keys[0]] if keys else ds[dim]
        name = " / ".join(keys) or dim
        labels = [
            " / ".join(_fmt(ds[k].values[i]) for k in keys) for i in range(ds.sizes[dim])
        ] or [str(i) for i in range(ds.sizes[dim])]
    else:
        coord = ds[dim]
        name = dim
        labels = [_fmt(v) for v in coord.values]
    return _AxisInfo(np.asarray(coord.values), labels, name, coord.attrs.get("scale") == "log")


def _fmt(v: Any) -> str:
    if isinstance(v, float | np.floating):
        return f"{float(v):.3g}"
    return str(v)


def _numeric(values: np.ndarray) -> bool:
    return values.dtype.kind in "iuf"


def _units(ds: xr.Dataset, metric: str) -> str:
    unit = ds[metric].attrs.get("units", "")
    return f"{metric} ({unit})" if unit and unit != "1" else metric


def _stat(arr: xr.DataArray, metric: str, q: float | None = None) -> xr.DataArray:
    """Median (or percentile ``q``) over trials; for ``diverged`` the fraction of trials."""
    if metric == "diverged":
        return arr.astype(float).mean("trial")
    data = np.asarray(arr.values, dtype=float)
    axis = arr.dims.index("trial")
    # A cell whose trials all diverged has only NaN: its percentile is NaN, silently.
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        out = np.nanpercentile(data, 50.0 if q is None else q, axis=axis)
    dims = [d for d in arr.dims if d != "trial"]
    return arr.isel(trial=0, drop=True).copy(data=out).transpose(*dims)


def band_plot(
    ds: xr.Dataset,
    metric: str,
    x: str,
    *,
    hue: str | None = None,
    ax: Axes | None = None,
    percentiles: Sequence[float] = (5.0, 50.0, 95.0),
    where: dict[str, int] | None = None,
) -> Axes:
    """Median of ``metric`` against axis ``x`` with a band between the outer percentiles.

    Parameters
    ----------
    ds : xarray.Dataset
        A sweep result (:func:`encircle.load_sweep`).
    metric : str
        Data variable with a ``trial`` dimension.
    x, hue : str
        Sweep dimensions: along the horizontal axis, and one line per value.
    where : dict, optional
        Positions of the remaining dimensions (default: the first value).
    """
    from matplotlib.figure import Figure

    if ax is None:
        ax = Figure(figsize=(6, 4)).add_subplot()
    arr = ds[metric]
    rest = {d: (where or {}).get(str(d), 0) for d in arr.dims if d not in (x, hue, "trial")}
    arr = arr.isel(rest)
    xa = _axis_info(ds, x)
    pos = xa.values.astype(float) if _numeric(xa.values) else np.arange(xa.values.size, dtype=float)
    lo_q, mid_q, hi_q = percentiles
    groups = [None] if hue is None else list(range(ds.sizes[hue]))
    hue_info = _axis_info(ds, hue) if hue is not None else None
    for g in groups:
        sel = arr if g is None else arr.isel({hue: g})
        sel = sel.transpose(x, "trial")
        mid = _stat(sel, metric, mid_q).values
        label = None if g is None or hue_info is None else hue_info.labels[g]
        (line,) = ax.plot(pos, mid, marker="o", ms=3, label=label)
        if metric != "diverged":
            lo = _stat(sel, metric, lo_q).values
            hi = _stat(sel, metric, hi_q).values
            ax.fill_between(pos, lo, hi, color=line.get_color(), alpha=0.2, lw=0)
    if not _numeric(xa.values):
        ax.set_xticks(pos, xa.labels, rotation=20, ha="right")
    elif xa.log:
        ax.set_xscale("log")
    if metric != "diverged" and _positive(arr):
        ax.set_yscale("log")
    ax.set_xlabel(xa.name)
    ax.set_ylabel(_units(ds, metric))
    if hue_info is not None:
        ax.legend(title=hue_info.name, fontsize="small", title_fontsize="small")
    ax.grid(True, alpha=0.3)
    return ax


def _positive(arr: xr.DataArray) -> bool:
    """Whether a log axis suits the values (positive, spanning two decades)."""
    v = np.asarray(arr.values, dtype=float)
    v = v[np.isfinite(v)]
    return bool(v.size) and bool((v > 0).all()) and float(v.max() / v.min()) > 100.0


def _index_of(coord: np.ndarray, values: np.ndarray, log: bool) -> np.ndarray:
    """Fractional index positions of ``values`` on a (monotone) coordinate."""
    c = np.asarray(coord, dtype=float)
    v = np.asarray(values, dtype=float)
    if log:
        c, v = np.log(c), np.log(v)
    return np.interp(v, c, np.arange(c.size, dtype=float), left=np.nan, right=np.nan)


def heatmap(
    ds: xr.Dataset,
    metric: str,
    x: str,
    y: str,
    *,
    ax: Axes | None = None,
    where: dict[str, int] | None = None,
    curve: tuple[np.ndarray, np.ndarray] | None = None,
    curve_label: str = "",
    annotate: bool | None = None,
) -> Axes:
    """Median over trials of ``metric`` on the grid of axes ``x`` and ``y``.

    Cells are drawn on index positions (tick labels show the values), so
    uneven and log-spaced axes give square cells. ``curve`` = (x values,
    y values) in data units is drawn on top (e.g. an analytic boundary).
    ``diverged`` is shown as the fraction of trials that diverged.
    """
    from matplotlib.colors import LogNorm
    from matplotlib.figure import Figure

    if ax is None:
        ax = Figure(figsize=(6.5, 5)).add_subplot()
    arr = ds[metric]
    rest = {d: (where or {}).get(str(d), 0) for d in arr.dims if d not in (x, y, "trial")}
    grid = _stat(arr.isel(rest), metric).transpose(y, x).values.astype(float)
    xa, ya = _axis_info(ds, x), _axis_info(ds, y)
    finite = grid[np.isfinite(grid)]
    norm = None
    if metric != "diverged" and finite.size and (finite > 0).all():
        if finite.max() / finite.min() > 100.0:
            norm = LogNorm(vmin=finite.min(), vmax=finite.max())
    kwargs: dict[str, Any] = {"vmin": 0.0, "vmax": 1.0} if metric == "diverged" else {}
    mesh = ax.imshow(
        np.ma.masked_invalid(grid),
        origin="lower",
        aspect="auto",
        cmap="viridis",
        norm=norm,
        interpolation="nearest",
        **kwargs,
    )
    cb = ax.figure.colorbar(mesh, ax=ax)
    label = "fraction of trials diverged" if metric == "diverged" else _units(ds, metric)
    cb.set_label(f"median {label}" if metric != "diverged" else label)
    nan_cells = np.argwhere(~np.isfinite(grid))
    for iy, ix in nan_cells:
        ax.text(ix, iy, "×", ha="center", va="center", color="0.4", fontsize=8)
    if annotate is None:
        annotate = grid.size <= 64
    if annotate:
        for iy in range(grid.shape[0]):
            for ix in range(grid.shape[1]):
                if np.isfinite(grid[iy, ix]):
                    ax.text(
                        ix,
                        iy,
                        f"{grid[iy, ix]:.2g}",
                        ha="center",
                        va="center",
                        fontsize=6,
                        color="w",
                    )
    ax.set_xticks(np.arange(len(xa.labels)), xa.labels, rotation=45, ha="right", fontsize="small")
    ax.set_yticks(np.arange(len(ya.labels)), ya.labels, fontsize="small")
    ax.set_xlabel(xa.name)
    ax.set_ylabel(ya.name)
    if curve is not None and _numeric(xa.values) and _numeric(ya.values):
        cx = _index_of(xa.values, np.asarray(curve[0]), xa.log)
        cy = _index_of(ya.values, np.asarray(curve[1]), ya.log)
        ax.plot(cx, cy, color="r", lw=2, label=curve_label or None)
        if curve_label:
            ax.legend(loc="upper right", fontsize="small")
        ax.set_xlim(-0.5, len(xa.labels) - 0.5)
        ax.set_ylim(-0.5, len(ya.labels) - 0.5)
    return ax


def _metrics(ds: xr.Dataset) -> list[str]:
    out = []
    for name in ds.data_vars:
        name = str(name)
        if name in SKIP or "trial" not in ds[name].dims:
            continue
        values = ds[name].values
        if name == "diverged":
            if values.any():
                out.append(name)
        elif np.isfinite(values).any():
            out.append(name)
    return out


def summary_figures(
    ds: xr.Dataset, out_dir: str | Path, *, metrics: Sequence[str] | None = None
) -> list[Path]:
    """Write the summary figures of a sweep to ``out_dir``; return their paths.

    For every metric: percentile bands against the first axis (one line per
    value of the second, one panel per value of the third and further
    axes), and for two or more axes a heatmap of the median on the first two
    axes (one panel per value of the rest). A single cell gives a histogram.
    """
    from matplotlib.figure import Figure

    folder = Path(out_dir)
    folder.mkdir(parents=True, exist_ok=True)
    names = list(metrics) if metrics is not None else _metrics(ds)
    ref = ds["done"] if "done" in ds else ds[names[0]]
    dims = [str(d) for d in ref.dims if d != "trial"]
    panels = _panels(ds, dims[2:])
    written: list[Path] = []
    for metric in names:
        if not dims:
            fig = Figure(figsize=(6, 4))
            ax = fig.add_subplot()
            v = np.asarray(ds[metric].values, dtype=float)
            ax.hist(v[np.isfinite(v)], bins=min(30, max(5, v.size // 3)))
            ax.set_xlabel(_units(ds, metric))
            ax.set_ylabel("trials")
            written.append(_save(fig, folder / f"{metric}.png"))
            continue
        ncol = min(3, len(panels))
        nrow = math.ceil(len(panels) / ncol)
        fig = Figure(figsize=(5.5 * ncol, 4 * nrow), layout="constrained")
        for k, (where, title) in enumerate(panels):
            ax = fig.add_subplot(nrow, ncol, k + 1)
            band_plot(
                ds, metric, dims[0], hue=dims[1] if len(dims) > 1 else None, ax=ax, where=where
            )
            if title:
                ax.set_title(title, fontsize="small")
        written.append(_save(fig, folder / f"{metric}.png"))
        if len(dims) >= 2:
            fig = Figure(figsize=(5.5 * ncol, 4.5 * nrow), layout="constrained")
            for k, (where, title) in enumerate(panels):
                ax = fig.add_subplot(nrow, ncol, k + 1)
                heatmap(ds, metric, dims[0], dims[1], ax=ax, where=where)
                if title:
                    ax.set_title(title, fontsize="small")
            written.append(_save(fig, folder / f"{metric}-heatmap.png"))
    return written


def _panels(ds: xr.Dataset, dims: list[str]) -> list[tuple[dict[str, int], str]]:
    """Positions of the dimensions beyond the first two, one panel each (at most 12)."""
    if not dims:
        return [({}, "")]
    shape = [ds.sizes[d] for d in dims]
    out = []
    for flat in range(min(math.prod(shape), MAX_PANELS)):
        idx = np.unravel_index(flat, shape)
        where = {d: int(i) for d, i in zip(dims, idx, strict=True)}
        title = ", ".join(
            f"{_axis_info(ds, d).name} = {_axis_info(ds, d).labels[i]}" for d, i in where.items()
        )
        out.append((where, title))
    return out


def _save(fig: Any, path: Path) -> Path:
    fig.savefig(path, dpi=120)
    return path
