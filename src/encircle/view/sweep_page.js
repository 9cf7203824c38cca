// The behaviour of a sweep's page (encircle.view.sweep_page): one script for every
// callback, told what happened by `action`. `stats` holds a row per cell (C order
// over meta.dims) with "<metric>:median", ":p05", ":p95", "done" and "seed".
const dims = meta.dims;
const shape = meta.shape;
const strides = shape.map((_, d) => shape.slice(d + 1).reduce((a, b) => a * b, 1));

function cellOf(pos) {
  return pos.reduce((c, p, d) => c + p * strides[d], 0);
}

function positionOf(cell) {
  return strides.map((s, d) => Math.floor(cell / s) % shape[d]);
}

function esc(s) {
  // Axis labels are the sweep file's text: shown as text, never as markup.
  return String(s).replace(/[&<>"']/g, (ch) => "&#" + ch.charCodeAt(0) + ";");
}

function fmt(v) {
  return Number.isFinite(v) ? Number(v).toPrecision(3) : "—";
}

function axes() {
  const xd = dims.indexOf(x_axis.value);
  let yd = dims.indexOf(y_axis.value);
  if (yd === xd) yd = dims.findIndex((_, d) => d !== xd);
  const base = fixed.map((s, d) => Math.max(0, meta.labels[d].indexOf(s.value)));
  return { xd, yd, base };
}

function drawHeatmap(m, xd, yd, base) {
  if (xd < 0 || yd < 0) return;
  const med = stats.data[m + ":median"];
  const x = [], y = [], value = [], cell = [], text = [];
  for (let iy = 0; iy < shape[yd]; iy++) {
    for (let ix = 0; ix < shape[xd]; ix++) {
      const pos = base.slice();
      pos[xd] = ix;
      pos[yd] = iy;
      const c = cellOf(pos);
      x.push(meta.labels[xd][ix]);
      y.push(meta.labels[yd][iy]);
      value.push(med[c]);
      cell.push(c);
      text.push(shape[xd] * shape[yd] <= 64 ? fmt(med[c]) : "");
    }
  }
  const finite = value.filter(Number.isFinite);
  mapper.low = finite.length ? Math.min(...finite) : 0;
  mapper.high = finite.length ? Math.max(...finite) : 1;
  if (mapper.high === mapper.low) mapper.high = mapper.low + 1e-12;
  heatmap.x_range.factors = meta.labels[xd];
  heatmap.y_range.factors = meta.labels[yd];
  heat.selected.indices = [];
  heat.data = { x, y, value, cell, text };
  heatmap.title.text = "median " + meta.names[m] + " [" + meta.units[m] + "]";
  axes_of.hx.axis_label = dims[xd];
  axes_of.hy.axis_label = dims[yd];
}

function drawBands(m, xd, yd, base) {
  if (xd < 0) return;
  const col = (k) => stats.data[m + ":" + k];
  const hues = yd < 0 ? [null] : [...Array(shape[yd]).keys()];
  const xl = meta.labels[xd];
  const L = { xs: [], ys: [], color: [], label: [] };
  const B = { xs: [], ys: [], color: [] };
  const D = { x: [], y: [], color: [], cell: [] };
  const names = [];
  hues.forEach((h, j) => {
    const color = meta.palette[j % meta.palette.length];
    const ids = xl.map((_, ix) => {
      const pos = base.slice();
      pos[xd] = ix;
      if (h !== null) pos[yd] = h;
      return cellOf(pos);
    });
    const med = ids.map((c) => col("median")[c]);
    L.xs.push(xl); L.ys.push(med); L.color.push(color);
    L.label.push(h === null ? "" : meta.labels[yd][h]);
    B.xs.push(xl.concat(xl.slice().reverse()));
    B.ys.push(ids.map((c) => col("p05")[c]).concat(ids.map((c) => col("p95")[c]).reverse()));
    B.color.push(color);
    ids.forEach((c, ix) => { D.x.push(xl[ix]); D.y.push(med[ix]); D.color.push(color); D.cell.push(c); });
    if (h !== null) names.push("<span style='color:" + color + "'>━ " + dims[yd] + " = " + meta.labels[yd][h] + "</span>");
  });
  bandplot.x_range.factors = xl;
  dots.selected.indices = [];
  lines.data = L;
  bands.data = B;
  dots.data = D;
  bandplot.title.text = meta.names[m] + " [" + meta.units[m] + "]: median and 5-95 % band";
  axes_of.bx.axis_label = dims[xd];
  legend.text = names.join(" &nbsp; ");
}

function showCell(c) {
  const pos = positionOf(c);
  let h = "<b>cell " + c + "</b><br>";
  h += dims.map((d, k) => esc(d) + " = " + esc(meta.labels[k][pos[k]])).join("<br>");
  h += "<br>trials done " + stats.data.done[c] + " of " + meta.trials + ", seed " + stats.data.seed[c];
  h += "<table style='font-size:12px'><tr><th>metric</th><th>median</th><th>5 %</th><th>95 %</th><th>unit</th></tr>";
  for (const m of meta.metrics) {
    const v = (k) => fmt(stats.data[m + ":" + k][c]);
    h += "<tr><td>" + m + "</td><td>" + v("median") + "</td><td>" + v("p05") + "</td><td>" +
      v("p95") + "</td><td>" + meta.units[m] + "</td></tr>";
  }
  info.text = h + "</table>";
}

switch (action) {
  case "draw": {
    const { xd, yd, base } = axes();
    drawHeatmap(metric.value, xd, yd, base);
    drawBands(metric.value, xd, yd, base);
    if (dims.length === 0) showCell(0);
    break;
  }
  case "heat_cell":
    if (heat.selected.indices.length) showCell(heat.data.cell[heat.selected.indices[0]]);
    break;
  case "dot_cell":
    if (dots.selected.indices.length) showCell(dots.data.cell[dots.selected.indices[0]]);
    break;
}
