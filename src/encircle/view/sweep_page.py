"""The page of a sweep: a metric's heatmap over two axes and its bands against one.

For the Dataset of :func:`encircle.load_sweep` (dims: one per axis, then
``trial``), the page holds, per cell and per metric, the median and the 5 and
95 % percentiles over the trials computed (NaN-aware; ``diverged`` as the
fraction of trials that diverged), the trials done and the cell's seed. On
the page:

* a heatmap of the median of the chosen metric over the chosen x and y
  axes (linear colour scale between the shown cells' extremes; grey: no
  value), with the other axes fixed at chosen values;
* the median against the x axis with the 5-95 % band, one line per value of
  the y axis (the docs/sweeps.md summary figures, interactive);
* a click on a cell or on a point shows every number of that cell.

A sweep of more than :data:`MAX_CELLS` cells is refused (the page would
carry too much).
"""

from __future__ import annotations

import html
import json
import warnings
from typing import TYPE_CHECKING, Any

import numpy as np

from ..errors import InputError
from .page import Behaviour, page_document, standalone_html

if TYPE_CHECKING:
    import xarray as xr

__all__ = ["MAX_CELLS", "sweep_html"]

#: Most cells a sweep's page shows.
MAX_CELLS = 20_000

#: Variables of a sweep that are bookkeeping, not metrics.
_NOT_METRICS = ("done", "cell_seed")


def _label(value: Any) -> str:
    if isinstance(value, float | np.floating):
        return f"{float(value):.6g}"
    return str(value.item() if hasattr(value, "item") else value)


def _axes(ds: xr.Dataset) -> tuple[list[str], list[list[str]]]:
    """The sweep's dimensions (trial aside) and the label of every value of each."""
    dims = [str(d) for d in ds["done"].dims if d != "trial"]
    labels = []
    for dim in dims:
        zipped = [str(c) for c in ds.coords if ds[c].dims == (dim,) and str(c) != dim]
        if zipped:
            # A zip dimension: each value names the zipped keys' values together.
            labels.append(
                [
                    ", ".join(f"{c}={_label(ds[c].values[j])}" for c in zipped)
                    for j in range(ds.sizes[dim])
                ]
            )
        else:
            labels.append([_label(v) for v in ds[dim].values])
    return dims, labels


def _stats(ds: xr.Dataset, metric: str, dims: list[str]) -> dict[str, np.ndarray]:
    """Median, 5 % and 95 % over trials of ``metric``, each flattened over the cells (C order)."""
    values = np.asarray(ds[metric].transpose(*dims, "trial").values, dtype=float)
    flat = values.reshape(-1, values.shape[-1])
    if metric == "diverged":
        frac = flat.mean(axis=1)
        return {"median": frac, "p05": frac, "p95": frac}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # a cell with no value gives NaN
        q = np.nanpercentile(flat, [50.0, 5.0, 95.0], axis=1)
    return {"median": q[0], "p05": q[1], "p95": q[2]}


def sweep_html(ds: xr.Dataset, title: str = "sweep") -> tuple[str, int]:
    """The page of a sweep as one self-contained HTML text, and its number of cells.

    Raises
    ------
    InputError
        More than :data:`MAX_CELLS` cells, or no metric with a value.
    """
    from bokeh.layouts import column, row
    from bokeh.models import (
        ColorBar,
        ColumnDataSource,
        Div,
        FactorRange,
        HoverTool,
        LinearColorMapper,
        Select,
        TapTool,
    )
    from bokeh.palettes import Category10_10, Viridis256
    from bokeh.plotting import figure

    dims, labels = _axes(ds)
    shape = [len(v) for v in labels]
    cells = int(np.prod(shape)) if shape else 1
    if cells > MAX_CELLS:
        raise InputError("sweep", f"got {cells:,} cells, the viewer shows at most {MAX_CELLS:,}")
    metrics = [
        str(v)
        for v in ds.data_vars
        if "trial" in ds[v].dims
        and str(v) not in _NOT_METRICS
        and (str(v) == "diverged" or np.isfinite(np.asarray(ds[v].values, dtype=float)).any())
    ]
    if not metrics:
        raise InputError("sweep", "got a sweep with no computed metric, expected at least one")
    columns: dict[str, Any] = {}
    for m in metrics:
        for key, arr in _stats(ds, m, dims).items():
            columns[f"{m}:{key}"] = arr
    done = np.asarray(ds["done"].transpose(*dims, "trial").values).reshape(cells, -1)
    columns["done"] = done.sum(axis=1).astype(float)
    columns["seed"] = [str(s) for s in np.asarray(ds["cell_seed"].values).ravel()]
    stats = ColumnDataSource(columns, name="stats")
    units = {
        m: "fraction of trials" if m == "diverged" else str(ds[m].attrs.get("units", ""))
        for m in metrics
    }
    names = {m: str(ds[m].attrs.get("long_name", m)) for m in metrics}
    first = "filter_rmse" if "filter_rmse" in metrics else metrics[0]
    meta = {
        "dims": dims,
        "labels": labels,
        "shape": shape,
        "metrics": metrics,
        "units": units,
        "names": names,
        "trials": int(ds.sizes["trial"]),
        "palette": list(Category10_10),
    }

    metric = Select(title="metric", value=first, options=metrics, width=260, name="metric")
    x_axis = Select(
        title="x axis",
        value=dims[0] if dims else "",
        options=dims,
        width=200,
        name="x_axis",
        disabled=len(dims) < 1,
    )
    y_axis = Select(
        title="y axis (heatmap) / lines",
        value=dims[1] if len(dims) > 1 else "",
        options=dims,
        width=200,
        name="y_axis",
        disabled=len(dims) < 2,
    )
    fixed = [
        Select(
            title=f"{d} (when not an axis)",
            value=labels[k][0],
            options=labels[k],
            width=200,
            name=f"fix_{k}",
        )
        for k, d in enumerate(dims)
    ]
    mapper = LinearColorMapper(palette=Viridis256, low=0.0, high=1.0, nan_color="lightgray")
    heat = ColumnDataSource({"x": [], "y": [], "value": [], "cell": [], "text": []}, name="heat")
    xf = labels[0] if dims else ["all"]
    yf = labels[1] if len(dims) > 1 else ["all"]
    heatmap = figure(
        width=620,
        height=520,
        x_range=FactorRange(factors=xf),
        y_range=FactorRange(factors=yf),
        tools="tap,hover,save,reset",
        title="median",
        name="heatmap",
        tooltips=[("cell", "@cell"), ("median", "@value")],
    )
    cells_r = heatmap.rect(
        "x",
        "y",
        width=1,
        height=1,
        source=heat,
        line_color="white",
        fill_color={"field": "value", "transform": mapper},
        nonselection_fill_alpha=0.6,
    )
    heatmap.text(
        "x",
        "y",
        text="text",
        source=heat,
        text_align="center",
        text_baseline="middle",
        text_font_size="8pt",
        text_color="white",
    )
    heatmap.add_layout(ColorBar(color_mapper=mapper, width=12, name="colorbar"), "right")
    heatmap.xaxis.major_label_orientation = 0.8
    heatmap.select_one(TapTool).renderers = [cells_r]
    heatmap.select_one(HoverTool).renderers = [cells_r]
    heatmap.visible = len(dims) >= 2

    lines = ColumnDataSource({"xs": [], "ys": [], "color": [], "label": []}, name="lines")
    bands = ColumnDataSource({"xs": [], "ys": [], "color": []}, name="bands")
    dots = ColumnDataSource({"x": [], "y": [], "color": [], "cell": []}, name="dots")
    bandplot = figure(
        width=620,
        height=380,
        x_range=FactorRange(factors=xf),
        tools="tap,save,reset,ywheel_zoom",
        title="median and 5-95 % band over trials",
        name="bandplot",
    )
    bandplot.patches("xs", "ys", source=bands, fill_color="color", fill_alpha=0.18, line_alpha=0)
    bandplot.multi_line("xs", "ys", source=lines, line_color="color", line_width=2)
    dots_r = bandplot.scatter("x", "y", source=dots, size=8, fill_color="color", line_color="black")
    bandplot.select_one(TapTool).renderers = [dots_r]
    bandplot.add_tools(
        HoverTool(renderers=[dots_r], tooltips=[("cell", "@cell"), ("median", "@y")])
    )
    bandplot.xaxis.major_label_orientation = 0.8
    bandplot.visible = len(dims) >= 1
    legend = Div(text="", width=620, name="legend")
    info = Div(text="<i>click a cell or a point for its numbers</i>", width=520, name="cell")

    models = (stats, metric, x_axis, y_axis, heat, heatmap, lines, bands, dots, bandplot, legend)
    axes_of = {"hx": heatmap.xaxis[0], "hy": heatmap.yaxis[0], "bx": bandplot.xaxis[0]}
    callback = Behaviour(
        "sweep_page.js", models, meta=meta, fixed=fixed, mapper=mapper, info=info, axes_of=axes_of
    )

    for widget in (metric, x_axis, y_axis, *fixed):
        widget.js_on_change("value", callback("draw"))
    heat.selected.js_on_change("indices", callback("heat_cell"))
    dots.selected.js_on_change("indices", callback("dot_cell"))
    header = Div(
        text=f"<h3>{html.escape(title)}: {cells} cells × {meta['trials']} trials</h3>"
        f"<small>axes: {html.escape(json.dumps(dims))}</small>",
        width=1100,
    )
    layout = column(
        header,
        row(metric, x_axis, y_axis),
        row(*fixed) if fixed else Div(text=""),
        row(column(heatmap, bandplot, legend), info),
    )
    doc = page_document(layout, f"encircle view: {title}", lambda: callback("draw"))
    return standalone_html(doc, f"encircle view: {title}"), cells
