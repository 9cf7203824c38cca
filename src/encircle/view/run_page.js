// The behaviour of a run's page (encircle.view.run_page): one script for every
// callback, told what happened by `action`. The models are the CustomJS args:
// trials (one source per trial, a row per vehicle, each cell a series over the
// frames), frames (time and target per frame), the display sources (bodies,
// points, links, leads, circle, target, trails, curves), spans, the widgets,
// and meta (vehicle count, leaders, edges, colours, per-trial metrics).
// State shared between callbacks lives on window.encircleView.
const S = (window.encircleView = window.encircleView || {
  trial: 0,
  timer: null,
  simTime: 0,
  ticking: false,
  syncing: false,
});
const F = frames.data.time.length;
const n = meta.n;
const rows = [...Array(n).keys()];

function head(a, k) {
  // The first k + 1 values of a series, copied (Bokeh draws a typed array's whole buffer).
  return a.slice(0, k + 1);
}

function triangle(x, y, th, len) {
  // The body of plotting._triangle: nose 0.6 len ahead, tail 0.4 len behind.
  const c = Math.cos(th), s = Math.sin(th);
  const px = [0.6 * len, -0.4 * len, -0.4 * len];
  const py = [0.0, 0.35 * len, -0.35 * len];
  return [
    px.map((u, j) => x + c * u - s * py[j]),
    px.map((u, j) => y + s * u + c * py[j]),
  ];
}

function fillCurves() {
  // The time plots of the current trial: C1-C3 of every vehicle, estimates of the leaders.
  const d = trials[S.trial].data;
  const t = frames.data.time;
  const vehicle = rows.map((i) => i + 1);
  ["e1", "e2", "e3"].forEach((key, j) => {
    curves[j].data = { xs: rows.map(() => t), ys: d[key], vehicle, color: meta.colors };
  });
  ["fx", "fy"].forEach((key, j) => {
    curves[3 + j].data = {
      xs: meta.leaders.map(() => t),
      ys: meta.leaders.map((i) => d[key][i]),
      vehicle: meta.leaders.map((i) => i + 1),
      color: meta.leaders.map((i) => meta.colors[i]),
    };
  });
  metrics.text = "<b>trial " + meta.trial_numbers[S.trial] + "</b> " + meta.metrics[S.trial];
}

function drawFrame(k) {
  const d = trials[S.trial].data;
  const f = frames.data;
  const at = (key) => rows.map((i) => d[key][i][k]);
  const x = at("x"), y = at("y"), th = at("theta"), xv = at("xv"), yv = at("yv");
  const xs = [], ys = [];
  for (const i of rows) {
    const [a, b] = triangle(x[i], y[i], th[i], meta.size);
    xs.push(a);
    ys.push(b);
  }
  const lead = new Set(meta.leaders);
  bodies.data = {
    x, y, theta: th, xs, ys,
    vehicle: rows.map((i) => i + 1),
    color: meta.colors,
    line: rows.map((i) => (lead.has(i) ? "black" : meta.colors[i])),
    width: rows.map((i) => (lead.has(i) ? 2.5 : 1.0)),
    role: rows.map((i) => (lead.has(i) ? "leader" : "follower")),
    e1: at("e1"), e2: at("e2"), e3: at("e3"),
  };
  points.data = { x: xv, y: yv, vehicle: rows.map((i) => i + 1), color: meta.colors };
  const e = meta.vehicle_edges;
  links.data = {
    x0: e.map(([a]) => xv[a]), y0: e.map(([a]) => yv[a]),
    x1: e.map(([, b]) => xv[b]), y1: e.map(([, b]) => yv[b]),
  };
  const l = meta.leader_edges;
  leads.data = {
    x0: l.map(() => f.tx[k]), y0: l.map(() => f.ty[k]),
    x1: l.map((b) => xv[b]), y1: l.map((b) => yv[b]),
  };
  circle.data = { x: [f.vx[k]], y: [f.vy[k]] };
  target.data = { x: [f.tx[k]], y: [f.ty[k]] };
  trails.data = {
    xs: rows.map((i) => head(d.xv[i], k)),
    ys: rows.map((i) => head(d.yv[i], k)),
    color: meta.colors,
  };
  for (const span of spans) span.location = f.time[k];
  clock.text =
    "<b>t = " + f.time[k].toFixed(3) + " s</b> &nbsp; frame " + k + " of " + (F - 1) +
    " (record index " + f.index[k] + ")";
}

function same(a, b) {
  return a.length === b.length && a.every((v, j) => v === b[j]);
}

function selectVehicles(vs) {
  // Highlight vehicles vs (0-based) in the plane and every time plot.
  S.syncing = true;
  try {
    for (const src of [bodies, points, curves[0], curves[1], curves[2]]) {
      if (!same(src.selected.indices, vs)) src.selected.indices = vs;
    }
    const lrows = vs.map((v) => meta.leaders.indexOf(v)).filter((r) => r >= 0);
    for (const src of [curves[3], curves[4]]) {
      if (!same(src.selected.indices, lrows)) src.selected.indices = lrows;
    }
  } finally {
    S.syncing = false;
  }
}

function stopTimer() {
  if (S.timer !== null) clearInterval(S.timer);
  S.timer = null;
  play.label = "▶ Play";
}

function startTimer() {
  const f = frames.data;
  if (slider.value >= F - 1) slider.value = 0;
  S.simTime = f.time[slider.value];
  let last = performance.now();
  play.label = "❚❚ Pause";
  S.timer = setInterval(() => {
    const now = performance.now();
    S.simTime += parseFloat(speed.value) * (now - last) / 1000;
    last = now;
    let k = slider.value;
    while (k < F - 1 && f.time[k + 1] <= S.simTime) k++;
    S.ticking = true;
    try {
      if (k !== slider.value) slider.value = k;
    } finally {
      S.ticking = false;
    }
    if (k >= F - 1) play.active = false;
  }, 40);
}

switch (action) {
  case "init":
    fillCurves();
    drawFrame(slider.value);
    break;
  case "frame":
    if (!S.ticking) S.simTime = frames.data.time[slider.value];
    drawFrame(slider.value);
    break;
  case "trial":
    S.trial = parseInt(trial.value, 10);
    fillCurves();
    drawFrame(slider.value);
    break;
  case "play":
    if (play.active) startTimer();
    else stopTimer();
    break;
  case "select":
    if (!S.syncing) {
      const ind = origin.selected.indices;
      const est = origin === curves[3] || origin === curves[4];
      selectVehicles(est ? ind.map((r) => meta.leaders[r]) : [...ind]);
    }
    break;
}
