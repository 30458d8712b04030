/* The charts: per-run data filled from binary frames, Plotly traces, legend, stages, metrics table. */
import { $, $$, css, dark, fontPx, inkColor, mark } from "./util.js";
import { send } from "./socket.js";
import { loadScene } from "./scene.js";
import * as teach from "./teach.js";

let S; // the page's state (state.js), handed over by app.js
export function init(state) { S = state; }

// The mode bar's camera saves the chart as a PNG at 4× its size on screen (print resolution).
const PLOT_CONFIG = { displaylogo: false, responsive: true, modeBarButtonsToRemove: ["lasso2d", "select2d"], toImageButtonOptions: { format: "png", scale: 4 } };
const STAGE_NAMES = ["before", "predict", "weight", "resample"];
const FILTER_ORDER = ["sir", "nipf", "nspf", "pjpf", "fspf"];
function filterIndex(f) { return Math.max(0, FILTER_ORDER.indexOf(f)); }
// Chart type: grows with A+ up to 21 px (the plot keeps its room), 1.25× in presentation mode.
function chartPx() { return S.mode === "present" ? fontPx() * 1.25 : Math.min(fontPx(), 21); }

// ------------------------------------------------------------------ chart data
// Per run, every trace is one Float64Array of the run's length, filled as "steps" frames come in
// (a binary frame's arrays are copied in place; traces named in "same" are copied from the
// previous run). S.data.time is a view of the rows filled so far; NaN is "no value".
const COMMON = ["time", "true_x", "true_v", "true_u", "lam", "reading", "obs", "contact", "kalman_x", "kalman_v"];
const PER = ["conf", "x", "std", "ess", "v", "u", "w_mean", "w_q05", "w_q95"];
const BAND = ["conf_lo", "conf_hi", "x_lo", "x_hi"];
export function emptyData(run) {
  const cap = run.steps, f = () => new Float64Array(cap).fill(NaN);
  const d = { n: 0, cap, buf: { time: f() }, band: {} };
  for (const k of COMMON) d[k] = k === "time" ? d.buf.time : f();
  for (const k of PER) d[k] = Object.fromEntries(run.pairs.map((p) => [p.name, f()]));
  for (const p of run.pairs) d.band[p.name] = Object.fromEntries(BAND.map((k) => [k, f()]));
  d.bconf = Object.fromEntries(baselines(run).map((b) => [b.name, f()])); // each baseline detector's confidence
  d.time = d.buf.time.subarray(0, 0);
  return d;
}
function setRows(d, n) { d.n = n; d.time = d.buf.time.subarray(0, n); }
// The run's baseline detectors (lanes beside the filters; none in a run without them).
function baselines(run) { return (run && run.baselines) || []; }
function target(d, key, pair) {
  if (!pair) return key === "time" ? d.buf.time : d[key];
  if (BAND.includes(key)) return d.band[pair] && d.band[pair][key];
  return d[key] && d[key][pair];
}
export function appendData(m) {
  const d = S.data, same = new Set(m.same || []), prev = S.prevData;
  const a = m.start, b = m.start + m.count;
  if (b > d.cap) return false;
  // Traces named in "same" are kept from the previous run; a page that lacks it asks for all.
  const lacks = [...same].some((k) => !prev || prev.n < b || (k !== "*common" && !prev.conf[k] && !(prev.bconf && prev.bconf[k])));
  if (lacks) { S.resyncs += 1; send({ type: "resync" }); return false; }
  for (const [key, pair, arr] of m.arrays) { const t = target(d, key, pair); if (t) t.set(arr, a); }
  // "*common": the truth, sensor and Kalman traces equal the previous run's (kept, not resent).
  if (same.has("*common")) for (const k of COMMON) (k === "time" ? d.buf.time : d[k]).set((k === "time" ? prev.buf.time : prev[k]).subarray(a, b), a);
  for (const p of S.run.pairs) {
    if (!same.has(p.name)) continue;
    for (const k of PER) if (prev[k][p.name]) d[k][p.name].set(prev[k][p.name].subarray(a, b), a);
    for (const k of BAND) if (prev.band[p.name]) d.band[p.name][k].set(prev.band[p.name][k].subarray(a, b), a);
  }
  for (const bl of baselines(S.run)) if (same.has(bl.name)) d.bconf[bl.name].set(prev.bconf[bl.name].subarray(a, b), a);
  setRows(d, b);
  return true;
}
export function truncateData(n) { setRows(S.data, Math.min(S.data.n, n)); } // later rows are overwritten as they come

// ------------------------------------------------------------------ chart series
// A chart is a list of series; each gives its x and y for rows [0, n) as typed arrays (views of
// the run's buffers, or computed), reduced to at most four points per pixel column when the
// data has more rows than the plot has columns (first, lowest, highest and last of each
// column: the drawn line keeps every extreme).
function widthOf(p) { return 1.8 + 1.1 * (4 - filterIndex(p.filter)); } // wider first: overlaps stay visible
function vis(key, group) { return S.hidden.has(key) || (group && S.hidden.has(group)) ? "legendonly" : true; }
// The baseline detectors are shown as a group ("baselines" in S.hidden hides them all) and each
// on its own (its name in S.hidden).
function baselinesShown() { return !S.hidden.has("baselines"); }
function laneShown(name) { return !S.hidden.has(name) && (!baselines(S.run).some((b) => b.name === name) || baselinesShown()); }
// A baseline's lane: its confidence as a thin line of its own style (a step for a binary detector,
// whose confidence is 0 or 1), in the legend group "baselines".
function baselineSeries(b, y) {
  return { name: b.label, key: b.name, group: "baselines", y, lane: b,
    style: { mode: "lines", legendgroup: "baselines", line: { color: b.color, dash: b.dash, width: 2, shape: b.binary ? "hv" : "linear" } } };
}
function lineSeries(name, key, y, style) { return { name, key, y, style: { mode: "lines", ...style } }; }
function view(arr, n) { return arr.subarray(0, n); }
function diff(a, b, n) { const out = new Float64Array(n); for (let i = 0; i < n; i++) out[i] = a[i] - b[i]; return out; }
function markEvery() { return Math.max(50, Math.ceil((S.run ? S.run.steps : 500) / 10)); } // ≈ 10 markers per filter
function markPhase(p) { return Math.round((filterIndex(p.filter) * 2 + (p.model === "compliant" ? 1 : 0)) * markEvery() / 10); }
function pairSeries(p, y, extra) {
  const s = lineSeries(p.label, p.name, y, { line: { color: p.color, dash: p.dash, width: widthOf(p) }, ...(extra || {}) });
  s.pair = p;
  return [s];
}
// One trace holds every filter's markers (colour and symbol per point): half the traces to draw.
function markerSeries(series) {
  const lines = series.filter((s) => s.pair && !S.hidden.has(s.pair.name));
  return {
    name: "markers", key: "markers", markers: true,
    make: (n) => {
      const x = [], y = [], color = [], symbol = [], every = markEvery(), t = S.data.time;
      for (const s of lines) {
        const ph = markPhase(s.pair), ys = s.y(n);
        for (let i = (every - ph) % every; i < n; i += every) { x.push(t[i]); y.push(ys[i]); color.push(s.pair.color); symbol.push(s.pair.marker); }
      }
      return { x: Float64Array.from(x), y: Float64Array.from(y), color, symbol };
    },
    style: { mode: "markers", marker: { size: 9, line: { color: dark() ? "#000" : "#fff", width: 1 } }, showlegend: false, hoverinfo: "skip" },
  };
}
function bandSeries(p, lo, hi, fillAlpha) {
  const fill = hexAlpha(p.color, fillAlpha || 0.16);
  return [
    lineSeries(`${p.label} p10`, p.name, lo, { line: { width: 0, color: p.color }, hoverinfo: "skip", showlegend: false }),
    lineSeries(`${p.label} 10–90 %`, p.name, hi, { line: { width: 0, color: p.color }, fill: "tonexty", fillcolor: fill, hoverinfo: "skip", showlegend: false }),
  ];
}
function trialBands(p, lo, hi) { return S.run && S.run.trials > 1 ? bandSeries(p, lo, hi) : []; }
function hexAlpha(hex, a) {
  const h = hex.replace("#", ""); const n = parseInt(h, 16);
  return `rgba(${(n >> 16) & 255},${(n >> 8) & 255},${n & 255},${a})`;
}
function ghostSeries(field) { // the pinned run, faint and dotted
  const g = S.ghost;
  if (!g || S.hidden.has("ghost")) return [];
  const out = [];
  for (const p of g.run.pairs) {
    if (S.hidden.has(p.name) || !g.data[field] || !g.data[field][p.name]) continue;
    const arr = g.data[field][p.name], t = g.data.time;
    out.push({ name: `ghost ${p.label}`, key: "ghost", x: () => t, y: () => arr,
      style: { mode: "lines", line: { color: hexAlpha(p.color, 0.55), dash: "dot", width: 2 }, hoverinfo: "skip" } });
  }
  return out;
}
const CHARTS = {
  conf: {
    title: "Contact confidence", y: "confidence", range: [-0.03, 1.05],
    series() {
      const d = S.data, out = [];
      out.push(lineSeries("truth: in contact", "contact", (n) => view(d.contact, n), {
        line: { shape: "hv", width: 0, color: "#888" }, fill: "tozeroy", fillcolor: dark() ? "rgba(200,200,200,0.16)" : "rgba(120,120,120,0.16)", hoverinfo: "skip" }));
      out.push(...ghostSeries("conf"));
      for (const p of S.run.pairs) out.push(...trialBands(p, (n) => view(d.band[p.name].conf_lo, n), (n) => view(d.band[p.name].conf_hi, n)));
      for (const p of S.run.pairs) out.push(...pairSeries(p, (n) => view(d.conf[p.name], n)));
      for (const b of baselines(S.run)) out.push(baselineSeries(b, (n) => view(d.bconf[b.name], n)));
      return out;
    },
    layout() {
      const o = onsetShapes(true);
      return { shapes: [hline(S.run.detect_threshold, css("--muted"), "dot"), ...o.shapes, ...playhead()], annotations: o.annotations };
    },
  },
  track: {
    title: "Tracking",
    get y() { return S.trackMode === "position" ? "position (mm)" : "estimate − truth (mm)"; },
    series() {
      const d = S.data, pos = S.trackMode === "position";
      const off = (arr) => (pos ? (n) => view(arr, n) : (n) => diff(arr, d.true_x, n));
      const out = [];
      out.push(lineSeries("truth", "truth", pos ? (n) => view(d.true_x, n) : (n) => diff(d.true_x, d.true_x, n), { line: { color: inkColor(), width: 2.5 } }));
      out.push({ name: "observations", key: "obs", y: off(d.obs), style: { mode: "markers", marker: { color: S.schema.colors.obs, size: 4, opacity: 0.6 } } });
      out.push(lineSeries("Kalman", "kalman", off(d.kalman_x), { line: { color: S.schema.colors.kalman, dash: "dashdot", width: 2 } }));
      if (pos) out.push(...ghostSeries("x"));
      for (const p of S.run.pairs) out.push(...trialBands(p, off(d.band[p.name].x_lo), off(d.band[p.name].x_hi)));
      for (const p of S.run.pairs) out.push(...pairSeries(p, off(d.x[p.name])));
      return out;
    },
    layout() {
      const o = onsetShapes(false), pos = S.trackMode === "position";
      const w = S.run.true_wall_mm;
      return {
        shapes: [...(pos && w !== null ? [hline(w, S.schema.colors.wall, "solid")] : []), ...o.shapes, ...playhead()],
        annotations: pos && w !== null ? [{ xref: "paper", yref: "y", x: 0.01, y: w, text: S.run.wall === "estimated" ? "true wall" : "wall", showarrow: false, yanchor: "bottom", xanchor: "left", font: { color: S.schema.colors.wall } }] : [],
      };
    },
  },
  ess: {
    title: "Effective sample size", y: "ESS / N", range: [-0.03, 1.05],
    series() { return S.run.pairs.flatMap((p) => pairSeries(p, (n) => view(S.data.ess[p.name], n))); },
    layout() {
      const o = onsetShapes(false);
      return { shapes: [hline(S.run.ess_threshold, css("--muted"), "dot"), ...o.shapes, ...playhead()],
        annotations: [{ xref: "paper", yref: "y", x: 1, y: S.run.ess_threshold, text: "resample below", showarrow: false, yanchor: "bottom", xanchor: "right", font: { color: css("--muted") } }] };
    },
  },
  vel: {
    title: "Velocity", y: "velocity (mm/s)",
    series() {
      const d = S.data;
      return [lineSeries("truth", "truth", (n) => view(d.true_v, n), { line: { color: inkColor(), width: 2.5 } }),
        lineSeries("Kalman", "kalman", (n) => view(d.kalman_v, n), { line: { color: S.schema.colors.kalman, dash: "dashdot", width: 2 } }),
        ...S.run.pairs.flatMap((p) => pairSeries(p, (n) => view(d.v[p.name], n)))];
    },
    layout() { return { shapes: [...onsetShapes(false).shapes, ...playhead()], annotations: [] }; },
  },
  force: {
    title: "Force", y: "force (N)",
    series() {
      const d = S.data, out = [];
      out.push(lineSeries("true applied force", "truth", (n) => view(d.true_u, n), { line: { color: inkColor(), width: 2.5 } }));
      out.push({ name: "F/T reading", key: "obs", y: (n) => view(d.reading, n), style: { mode: "markers", marker: { color: S.schema.colors.obs, size: 3, opacity: 0.5 } } });
      out.push(lineSeries("contact force λ (truth)", "truth", (n) => view(d.lam, n), { line: { color: S.schema.colors.wall, width: 2, dash: "dash" } }));
      for (const p of S.run.pairs) if (p.filter === "fspf") out.push(...pairSeries(p, (n) => view(d.u[p.name], n)).map((s) => ({ ...s, name: `${p.label}: force estimate` })));
      return out;
    },
    layout() { return { shapes: [...onsetShapes(false).shapes, ...playhead()], annotations: [] }; },
  },
  // The map: each filter's wall estimate (posterior mean) with its 90 % interval (5–95 %
  // quantiles) over time, against the true wall.
  map: {
    title: "Wall estimate", y: "x_w (mm)",
    series() {
      const d = S.data, out = [];
      for (const p of S.run.pairs) out.push(...bandSeries(p, (n) => view(d.w_q05[p.name], n), (n) => view(d.w_q95[p.name], n), 0.12)
        .map((s, i) => ({ ...s, name: `${p.label} ${i ? "95 %" : "5 %"}` })));
      for (const p of S.run.pairs) out.push(...pairSeries(p, (n) => view(d.w_mean[p.name], n)).map((s) => ({ ...s, name: `${p.label}: wall estimate` })));
      return out;
    },
    layout() {
      const o = onsetShapes(false), w = S.run.true_wall_mm;
      return {
        shapes: [...(w !== null ? [hline(w, inkColor(), "solid")] : []), ...o.shapes, ...playhead()],
        annotations: w !== null ? [{ xref: "paper", yref: "y", x: 0.01, y: w, text: "true wall", showarrow: false, yanchor: "bottom", xanchor: "left", font: { color: inkColor() } }] : [],
      };
    },
  },
};
function layoutBase(ytitle, extra, xtitle, xrange) {
  const ink = inkColor(), grid = css("--line"), paper = css("--panel");
  const f = chartPx();
  const T = S.run ? S.run.steps * S.run.dt : 1;
  return Object.assign({
    margin: { l: 3.6 * f, r: 0.8 * f, t: 0.4 * f, b: 2.5 * f }, paper_bgcolor: paper, plot_bgcolor: paper,
    font: { size: Math.round(0.78 * f), color: ink, family: "system-ui, DejaVu Sans, sans-serif" },
    xaxis: { title: { text: xtitle || "time (s)", standoff: 4 }, range: xrange || [0, T], gridcolor: grid, zeroline: false, linecolor: grid },
    yaxis: { title: { text: ytitle, standoff: 4 }, gridcolor: grid, zeroline: false, linecolor: grid },
    showlegend: false, // one HTML legend above the charts serves all of them (#legend)
    hovermode: "x unified", uirevision: "keep", shapes: [], annotations: [],
  }, extra || {});
}
function onsetShapes(withLabel) {
  if (S.onset === null) return { shapes: [], annotations: [] };
  const c = S.schema.colors.onset;
  return {
    shapes: [{ type: "line", xref: "x", yref: "paper", x0: S.onset, x1: S.onset, y0: 0, y1: 1, line: { color: c, width: 2.5, dash: "dot" } }],
    annotations: withLabel ? [{ xref: "x", yref: "paper", x: S.onset, y: 0.98, text: "true contact", showarrow: false, xanchor: "right", font: { color: c } }] : [],
  };
}
function playhead() {
  if (S.mode !== "teach" || !S.run) return [];
  const t = S.row * S.run.dt;
  return [{ type: "line", xref: "x", yref: "paper", x0: t, x1: t, y0: 0, y1: 1, line: { color: css("--accent"), width: 2 } }];
}
function hline(y, color, dash) {
  return { type: "line", xref: "paper", yref: "y", x0: 0, x1: 1, y0: y, y1: y, line: { color, width: 1.5, dash: dash || "dash" } };
}

// Which chart each chart box shows in the current mode.
function mapShown() { return S.run && S.run.wall === "estimated"; }
function boxes() {
  const m = S.mode;
  const out = {};
  const more = S.moreChart === "map" && !mapShown() ? "ess" : S.moreChart;
  if (m === "present") out["chart-a"] = S.presentChart === "map" && !mapShown() ? "conf" : S.presentChart;
  else {
    out["chart-a"] = "conf";
    if (m === "lab") { out["chart-track"] = "track"; out["chart-more"] = more; }
  }
  if (m === "teach") out["chart-hist"] = "hist";
  return out;
}
function drawable(el) { // room for the margins and some plot (else Plotly computes a negative plot area)
  const r = el.getBoundingClientRect(), f = chartPx();
  return r.width >= 4.4 * f + 40 && r.height >= 2.9 * f + 12;
}
// The plot's width in pixels (the chart box less its margins).
function plotWidth(el) { const f = chartPx(); return Math.max(40, Math.floor(el.clientWidth - 4.4 * f)); }
// Rows [0, n) reduced to the first, lowest, highest and last point of each of ``cols`` pixel
// columns (in row order), when n is more than four times ``cols``: the indices kept.
function decimateIndex(ys, n, cols) {
  if (n <= 4 * cols) return null;
  const keep = [];
  for (let c = 0; c < cols; c++) {
    const a = Math.floor((c * n) / cols), b = Math.floor(((c + 1) * n) / cols);
    if (b <= a) continue;
    let lo = -1, hi = -1;
    for (let i = a; i < b; i++) {
      const v = ys[i];
      if (v !== v) continue;
      if (lo < 0 || v < ys[lo]) lo = i;
      if (hi < 0 || v > ys[hi]) hi = i;
    }
    const pts = lo < 0 ? [a, b - 1] : [a, lo, hi, b - 1];
    pts.sort((u, v) => u - v);
    for (let k = 0; k < pts.length; k++) if (k === 0 || pts[k] !== pts[k - 1]) keep.push(pts[k]);
  }
  return keep;
}
function pick(arr, idx) { const out = new Float64Array(idx.length); for (let i = 0; i < idx.length; i++) out[i] = arr[idx[i]]; return out; }
// The time-series lines as SVG (Plotly's scatter), or with ?render=gl as WebGL traces (scattergl).
// Measured (app/bench_browser.py --render both, software-rendered Chromium, 2 cores at load 10-14):
// WebGL drew ten lanes in 153 ms against SVG's 179 (five: 125 against 137) but made the 3-D scene's
// redraw three times slower (1.8 s against 0.6 s: both share the one software GL), so SVG stays the default.
const TRACE_TYPE = new URLSearchParams(location.search).get("render") === "gl" ? "scattergl" : "scatter";
function traceOf(s, n, cols) {
  const t = { type: TRACE_TYPE, name: s.name, ...s.style, visible: vis(s.key, s.group) };
  if (s.markers) {
    const m = s.make(n);
    t.x = m.x; t.y = m.y; t.marker = { ...t.marker, color: m.color, symbol: m.symbol };
    return t;
  }
  const x = s.x ? s.x(n) : S.data.time, y = s.y(n);
  const idx = decimateIndex(y, y.length, cols);
  if (idx) { t.x = pick(x, idx); t.y = pick(y, idx); } else { t.x = x; t.y = y; }
  return t;
}
// A y-axis title longer than a short chart is tall is clipped by Plotly: keep only its unit,
// "(mm)" of "position (mm)" (the panel's heading names the quantity).
function fitsAxis(text, el) { const f = chartPx(); return text.length * 0.78 * f * 0.58 <= el.clientHeight - 2.9 * f; }
function fitAxisTitle(text, el) {
  if (fitsAxis(text, el)) return text;
  const m = /\(([^()]*)\)\s*$/.exec(text);
  return m ? m[1] : text;
}
function buildChart(div, name) {
  const el = document.getElementById(div);
  if (!el || !el.offsetParent || !drawable(el)) return; // hidden or squeezed: drawn when shown
  if (name === "hist") { drawHist(div); S.built[div] = { chart: name, gen: S.gen }; return; }
  if (SCORE_CHARTS.has(name)) { drawScores(div, name); S.built[div] = { chart: name, gen: S.gen, rows: S.data.n }; return; }
  const c = CHARTS[name];
  const lines = c.series();
  const series = lines.some((x) => x.pair) ? [...lines, markerSeries(lines)] : lines;
  const n = S.data.n, cols = plotWidth(el);
  const traces = series.map((s) => traceOf(s, n, cols));
  const lay = layoutBase(fitAxisTitle(c.y, el), c.layout());
  if (c.range) lay.yaxis.range = c.range;
  Plotly.react(el, traces, lay, PLOT_CONFIG);
  S.built[div] = { chart: name, gen: S.gen, rows: n, cols };
}
export function drawAll() {
  if (!S.run || !S.data || !window.Plotly) return;
  drawLegend();
  S.drawTimes = {};
  let todo = Object.entries(boxes());
  if (S.firstChart === null && todo.length > 1) {
    // The very first drawing (Plotly's first use is its slowest): one chart at once, the
    // others in the next frame, then the scene's page.
    buildChart(...todo[0]);
    if (document.getElementById(todo[0][0]).data) {
      S.firstChart = performance.now(); mark(S, "chart"); performance.mark("csf-first-chart");
      requestAnimationFrame(() => { drawAll(); loadScene(); });
      return;
    }
  }
  for (const [div, name] of todo) { const t0 = performance.now(); buildChart(div, name); S.drawTimes[div] = performance.now() - t0; }
  if (S.firstChart === null) {
    S.firstChart = performance.now(); mark(S, "chart");
    performance.mark("csf-first-chart");
  }
  loadScene();
}

// ------------------------------------------------------------------ legend (its clicks: toggleKey in controls.js)
const DASHES = { dash: "8 5", dot: "2 4", dashdot: "8 4 2 4", longdash: "12 5", longdashdot: "12 4 2 4" };
export function lineSvg(color, dash, width, marker) {
  return `<line x1="1" y1="6" x2="39" y2="6" stroke="${color}" stroke-width="${width || 3.5}" stroke-dasharray="${DASHES[dash] || "none"}"/>` + markerSvg(marker, color);
}
// A baseline's key: its line style, as a step for a binary detector (its confidence is 0 or 1).
export function laneSvg(b, width) {
  if (!b.binary) return lineSvg(b.color, b.dash, width || 2.5);
  return `<path d="M1 10 H15 V2 H39" fill="none" stroke="${b.color}" stroke-width="${width || 2.5}" stroke-dasharray="${DASHES[b.dash] || "none"}"/>`;
}
function markerSvg(symbol, color) {
  if (!symbol) return "";
  const c = color;
  switch (symbol) {
    case "circle": return `<circle cx="20" cy="6" r="4" fill="${c}" stroke="#fff" stroke-width="1"/>`;
    case "square": return `<rect x="16" y="2" width="8" height="8" fill="${c}" stroke="#fff" stroke-width="1"/>`;
    case "diamond": return `<path d="M20 1 L25 6 L20 11 L15 6 Z" fill="${c}" stroke="#fff" stroke-width="1"/>`;
    case "triangle-up": return `<path d="M20 1 L25 10 L15 10 Z" fill="${c}" stroke="#fff" stroke-width="1"/>`;
    case "x": return `<path d="M16 2 L24 10 M24 2 L16 10" stroke="${c}" stroke-width="3"/>`;
    default: return `<path d="M20 1 V11 M15 6 H25" stroke="${c}" stroke-width="3"/>`;
  }
}
function legendItem(key, svg, label, title) {
  const b = document.createElement("button");
  b.type = "button"; b.className = "item"; b.dataset.key = key; b.title = `${title || label} — click to hide or show, double-click to show only this`;
  b.setAttribute("aria-pressed", String(!S.hidden.has(key)));
  b.innerHTML = `<svg viewBox="0 0 40 12" aria-hidden="true">${svg}</svg><span></span>`;
  b.querySelector("span").textContent = label;
  return b;
}
function drawLegend() {
  const el = $("#legend");
  // Rebuilt only when what it shows changed: a new legend re-lays the whole grid out.
  const key = JSON.stringify([S.run && S.run.pairs.map((p) => p.name), baselines(S.run).map((b) => b.name), [...S.hidden], S.ghost && S.ghost.label, dark()]);
  const box = $("#show-baselines");
  box.checked = baselinesShown();
  box.closest("label").hidden = !baselines(S.run).length;
  if (el.dataset.key === key) return;
  el.dataset.key = key; el.innerHTML = "";
  if (!S.run) return;
  const c = S.schema.colors;
  for (const p of S.run.pairs) el.appendChild(legendItem(p.name, lineSvg(p.color, p.dash, 3.5, p.marker), p.label, p.description));
  if (baselinesShown()) {
    for (const b of baselines(S.run)) {
      const it = legendItem(b.name, laneSvg(b), b.label, `Baseline, ${b.title}: ${b.description}`);
      it.classList.add("baseline");
      el.appendChild(it);
    }
  }
  el.appendChild(legendItem("truth", lineSvg(inkColor(), "solid", 2.5), "truth", "The simulated true position"));
  el.appendChild(legendItem("obs", '<circle cx="10" cy="6" r="2" fill="#8a8a8a"/><circle cx="20" cy="6" r="2" fill="#8a8a8a"/><circle cx="30" cy="6" r="2" fill="#8a8a8a"/>', "observations", "Noisy position measurements (and F/T readings)"));
  el.appendChild(legendItem("kalman", lineSvg(c.kalman, "dashdot", 2.5), "Kalman", "Kalman filter of the free motion (it knows nothing of the wall): the tracking baseline"));
  el.appendChild(legendItem("contact", '<rect x="1" y="1" width="38" height="10" fill="rgba(128,128,128,0.3)"/>', "truly in contact", "Steps at which the true palm touches the wall"));
  if (S.ghost) el.appendChild(legendItem("ghost", lineSvg("#888", "dot", 2.5), `ghost: ${S.ghost.label}`, "The pinned earlier run"));
  const on = document.createElement("span");
  on.className = "onset-key"; on.innerHTML = `<svg viewBox="0 0 40 12" aria-hidden="true">${lineSvg(c.onset, "dot", 3)}</svg><span>true contact onset</span>`;
  el.appendChild(on);
}

// ------------------------------------------------------------------ "how it works": one step in stages
function drawHist(div) {
  const st = S.stages, el = document.getElementById(div);
  if (!st) { Plotly.react(el, [], layoutBase("weight", { annotations: [{ text: "computing the step…", showarrow: false, xref: "paper", yref: "paper", x: 0.5, y: 0.5 }] }, "position (mm)"), PLOT_CONFIG); return; }
  const e = st.edges_mm, mids = e.slice(0, -1).map((v, i) => (v + e[i + 1]) / 2), w = e[1] - e[0];
  const pair = (S.run.pairs.find((p) => p.name === st.pair) || { color: "#0072b2", label: st.pair });
  const k = S.stage, cur = st.stages[k];
  const traces = [];
  const ref = k === 1 ? st.stages[0] : k === 3 ? st.stages[2] : k === 2 ? st.stages[1] : null;
  if (ref) traces.push({ type: "bar", x: mids, y: ref.hist, width: w, name: k === 1 ? "before the step" : k === 2 ? "after predict" : "before resampling",
    marker: { color: "rgba(0,0,0,0)", line: { color: css("--muted"), width: 1.5 } }, hoverinfo: "skip" });
  traces.push(...teach.extraTraces(st, k, pair.color)); // the likelihood, the copied particles (teach.js)
  traces.push({ type: "bar", x: mids, y: cur.hist, width: w, name: STAGE_NAMES[k], marker: { color: hexAlpha(pair.color, 0.75), line: { color: pair.color, width: 1 } } });
  const lo = e[0], hi = e[e.length - 1], px = chartPx(), font = Math.round(0.8 * px);
  const marks = [];
  if (st.wall_mm !== null && st.wall_mm >= lo && st.wall_mm <= hi) marks.push({ x: st.wall_mm, color: S.schema.colors.wall, dash: "solid", text: st.wall_label || "wall", width: 5 });
  const tx = k === 0 ? st.true_before_mm : st.true_mm;
  if (tx !== null && tx !== undefined) marks.push({ x: tx, color: inkColor(), dash: "solid", text: "truth", width: 2.5 });
  if (k >= 2 && st.obs_mm !== null && st.obs_mm !== undefined) marks.push({ x: st.obs_mm, color: S.schema.colors.onset, dash: "dash", text: "observation", width: 2.5 });
  const lay = layoutBase("weight", { barmode: "overlay", bargap: 0, hovermode: "closest" }, "position (mm)", [lo, hi]);
  lay.margin = { ...lay.margin, r: Math.max(lay.margin.r || 0, Math.round(3.2 * px)) };
  // The plot's width as Plotly will lay it out: the box less these margins (not the last drawing's
  // size, which is stale on a first drawing or after the box was resized).
  const plotW = Math.max(40, el.clientWidth - lay.margin.l - lay.margin.r);
  const placed = teach.placeLabels(marks, lo, hi, plotW, font, lay.font.family); // rows: labels never stack
  const shapes = placed.map((m) => ({ type: "line", xref: "x", yref: "paper", x0: m.x, x1: m.x, y0: 0, y1: 1, line: { color: m.color, width: m.width, dash: m.dash } }));
  const ann = placed.map((m) => ({ xref: "x", yref: "paper", x: m.x, y: 1, yshift: m.yshift, text: m.text, showarrow: false, xanchor: m.xanchor, yanchor: "top", font: { color: m.color, size: font }, bgcolor: css("--panel") }));
  const top = Math.max(...cur.hist, ...(ref ? ref.hist : [0]), 1e-9);
  lay.shapes = shapes; lay.annotations = ann;
  lay.yaxis = { ...lay.yaxis, range: [0, 1.25 * top], autorange: false }; // room above the bars for the labels' rows
  lay.xaxis = { ...lay.xaxis, autorange: false };
  lay.uirevision = `hist:${S.gen}:${st.pair}:${st.row}`; // a new step's axes are its own, not the last chart's
  const y2 = teach.y2Axis(st, k, px);
  lay.yaxis2 = y2;
  const step = `${S.gen}:${st.pair}:${st.row}`;
  teach.stageMove([el, document.getElementById(S.mode === "present" ? "present-caption" : "caption")], { step, stage: k });
  Plotly.react(el, traces, lay, PLOT_CONFIG);
}
export function showStage(k, tell) {
  S.stage = Math.max(1, Math.min(3, k));
  for (const b of $$("#stages button")) b.setAttribute("aria-current", String(Number(b.dataset.stage) === S.stage));
  if (S.stages) {
    $("#caption").textContent = $("#present-caption").textContent = teach.caption(S.stages, S.stage);
    const st = S.stages;
    $("#teach-h").dataset.step = `step ${st.row} → ${st.row + 1}, t = ${st.time.toFixed(3)} s`;
  }
  if (S.mode === "teach" || boxes()["chart-a"] === "hist") for (const [div, name] of Object.entries(boxes())) if (name === "hist") drawHist(div);
  if (tell) send({ type: "stage", stage: S.stage });
}
export function onStages(m) {
  if (m.gen !== S.gen && m.gen !== undefined && m.gen < S.gen) return;
  S.stages = m.stages;
  if (!m.stages) return;
  showStage(S.wantStage || 1, true);
  S.wantStage = null;
}
export function teachNext() {
  if (!S.stages) return;
  if (S.stage < 3) showStage(S.stage + 1, true);
  else if (S.row < S.run.steps) { S.wantStage = 1; send({ type: "step", n: 1 }); }
}
export function teachBack() {
  if (!S.stages) return;
  if (S.stage > 1) showStage(S.stage - 1, true);
  else if (S.row > 1) { S.wantStage = 3; send({ type: "seek", row: S.row - 1 }); }
}
let teachTimer = null; // "how it works" playing: the next stage every 1.4 s
export function teachPlaying() { return teachTimer !== null; }
export function teachPlay(on) {
  clearInterval(teachTimer); teachTimer = null;
  if (on) teachTimer = setInterval(() => { if (S.row >= S.run.steps && S.stage === 3) teachPlay(false); else teachNext(); }, 1400);
  $("#t-play").textContent = on ? "Pause" : "Play";
}
export function setTeachPair() {
  const sel = $("#teach-pair");
  if (!S.run) return;
  const names = S.run.pairs.map((p) => p.name);
  if (sel.options.length !== names.length || [...sel.options].some((o, i) => o.value !== names[i])) {
    sel.innerHTML = "";
    for (const p of S.run.pairs) { const o = document.createElement("option"); o.value = p.name; o.textContent = p.label; sel.appendChild(o); }
  }
  const want = S.run.teach || (names.includes(S.teachPair) ? S.teachPair : (names.find((n) => n.startsWith("nipf")) || names[0]));
  sel.value = want;
  if (teaching() && S.run.teach !== want && !S.follower) { S.teachPair = want; send({ type: "teach", pair: want }); }
}
// "How it works" is on: its own mode, or its chart chosen in the presentation mode.
export function teaching() { return S.mode === "teach" || (S.mode === "present" && S.presentChart === "hist"); }
export function seekContact() {
  if (!S.run) return;
  send({ type: "seek", to: "contact" });
  S.wantStage = 1;
}

// ------------------------------------------------------------------ metrics table
// The columns are the engine's metrics declared with a column (GET /api/schema's "metrics"): the
// run's table, or with the wall estimated the map's; a metric shows where the run has what it
// needs (the truth, the contact flag, the true wall …), and one that stands in for another only
// where that one cannot show (csfilter.metrics.shown: the same rule as the CLI's table).
function columns(table, m) {
  const has = { truth: m.has_truth, contact: m.has_contact, particles: true, map: S.run.wall === "estimated", "true wall": S.run.true_wall_mm !== null };
  const meets = (d) => d.needs.every((n) => has[n] === true);
  const all = S.schema.metrics;
  return Object.entries(all)
    .filter(([, d]) => d.column && d.column.table === table && meets(d) && !(d.column.instead_of && all[d.column.instead_of] && meets(all[d.column.instead_of])))
    .map(([name, d]) => ({ name, heading: d.column.heading, scale: d.column.scale, unit: d.column.unit, title: d.description, map: table === "map" }));
}
const attr = (text) => String(text).replace(/&/g, "&amp;").replace(/"/g, "&quot;").replace(/</g, "&lt;");
function cell(s, scale, trials) {
  if (!s || s.mean === null || s.mean === undefined) return "–";
  const f = (v) => { const x = v * scale; return Math.abs(x) >= 100 ? x.toFixed(0) : Math.abs(x) >= 10 ? x.toFixed(1) : x.toFixed(2); };
  return trials > 1 && s.n > 1 ? `${f(s.mean)} <small>(${f(s.p10)}–${f(s.p90)})</small>` : f(s.mean);
}
export function drawMetrics() {
  const m = S.metrics, t = $("#metrics");
  if (!m || !S.run) { t.innerHTML = ""; return; }
  const mapped = S.run.wall === "estimated";
  $("#metrics-view").hidden = !mapped;
  for (const b of $$("#metrics-view button")) b.classList.toggle("active", b.dataset.view === (mapped ? S.metricsView : "contact"));
  const cols = columns(mapped && S.metricsView === "map" ? "map" : "run", m);
  const cls = (c, i) => (c.map ? (i === 0 ? ' class="map first"' : ' class="map"') : "");
  const row = (r) => cols.map((c, i) => `<td data-metric="${c.name}"${cls(c, i)}>${cell(r[c.name], c.scale, m.trials)}</td>`).join("");
  let h = `<thead><tr><th scope="col">filter</th>${cols.map((c, i) => `<th scope="col"${cls(c, i)} title="${attr(c.title)}">${attr(c.heading)}${c.unit ? ` <small>${attr(c.unit)}</small>` : ""}</th>`).join("")}</tr></thead><tbody>`;
  for (const p of S.run.pairs) {
    h += `<tr data-pair="${p.name}"><th scope="row"><svg viewBox="0 0 40 12" aria-hidden="true">${lineSvg(p.color, p.dash, 3, p.marker)}</svg> ${p.label}</th>${row(m.table[p.name] || {})}</tr>`;
  }
  if (!cols.some((c) => c.map)) { // the baselines and the Kalman filter map nothing
    for (const b of baselines(S.run)) {
      if (laneShown(b.name) && m.table[b.name]) h += `<tr data-pair="${b.name}" class="baseline"><th scope="row" title="${attr(`Baseline, ${b.title}: ${b.description}`)}"><svg viewBox="0 0 40 12" aria-hidden="true">${laneSvg(b)}</svg> ${attr(b.label)}</th>${row(m.table[b.name])}</tr>`;
    }
    if (m.table.kalman) h += `<tr data-pair="kalman"><th scope="row">Kalman</th>${row(m.table.kalman)}</tr>`;
  }
  t.innerHTML = h + "</tbody>";
  $("#metrics-note").textContent = `(steps 1–${m.row}${m.trials > 1 ? `, mean and 10–90 % over ${m.trials} trials` : ""}${m.onset_time === null ? "; no contact yet" : ""})`;
  for (const [div, name] of Object.entries(boxes())) if (SCORE_CHARTS.has(name)) buildChart(div, name); // the scores come with the metrics
}

// ------------------------------------------------------------------ scores: event ROC and reliability
// From the run's scores so far (the metrics message's "scores": the numbers the result's "scores"
// holds), for the lanes shown (the filters' pairs and, with the baselines shown, the detectors).
// The event ROC: each lane's recall (touch-downs and lift-offs detected) against its false alarms
// per second over its threshold grid, its operating point (the best recall at ≤ 1 false alarm per
// second) starred. The reliability diagram: each lane's observed contact frequency against the
// mean confidence of each bin that holds rows, beside the diagonal of a calibrated lane.
const SCORE_CHARTS = new Set(["roc", "reliability"]);
const ROC_SHOWN = 10; // false alarms per second shown at first (zoom out for the rest)
function scoreLanes() {
  const out = S.run.pairs.filter((p) => laneShown(p.name)).map((p) => ({ ...p, unit: "" }));
  for (const b of baselines(S.run)) if (laneShown(b.name)) out.push({ ...b, unit: b.roc.unit ? ` ${b.roc.unit}` : "" });
  return out;
}
function kept(...cols) { // indices where every column has a value
  const out = [];
  for (let i = 0; i < cols[0].length; i++) if (cols.every((c) => c[i] !== null && c[i] !== undefined)) out.push(i);
  return out;
}
function drawScores(div, chart) {
  const el = document.getElementById(div), m = S.metrics;
  const scores = m && m.gen === S.gen ? m.scores : null;
  const ink = inkColor(), muted = css("--muted");
  const traces = [], shapes = [], annotations = [];
  let budget = null, most = 0;
  for (const l of scores ? scoreLanes() : []) {
    const s = scores[l.name];
    if (!s) continue;
    const line = { color: l.color, dash: l.dash, width: 1.8 };
    if (chart === "roc") {
      const roc = s.roc, i = kept(roc.false_rate, roc.recall);
      if (!i.length) continue;
      for (const k of i) most = Math.max(most, roc.false_rate[k]);
      traces.push({ name: `${l.label}: ROC`, type: "scatter", mode: "lines+markers", x: i.map((k) => roc.false_rate[k]), y: i.map((k) => roc.recall[k]),
        customdata: i.map((k) => roc.thresholds[k]), line, marker: { size: 5, color: l.color },
        hovertemplate: `${l.label}<br>threshold %{customdata:.3g}${l.unit}<br>recall %{y:.2f} at %{x:.2f} false alarms/s<extra></extra>` });
      const op = s.at_false_rate;
      if (op) {
        budget = op.budget;
        traces.push({ name: `${l.label}: operating point`, type: "scatter", mode: "markers", x: [op.false_rate], y: [op.recall], customdata: [op.threshold],
          marker: { symbol: "star", size: 15, color: l.color, line: { color: ink, width: 1 } }, cliponaxis: false,
          hovertemplate: `${l.label}: operating point (≤ ${op.budget} false alarm/s)<br>threshold %{customdata:.3g}${l.unit}<br>recall %{y:.2f} at %{x:.2f} false alarms/s<extra></extra>` });
      }
    } else {
      const r = s.reliability;
      if (!r) continue;
      const k = kept(r.confidence, r.frequency).filter((j) => r.count[j] > 0);
      traces.push({ name: `${l.label}: reliability`, type: "scatter", mode: "lines+markers", x: k.map((j) => r.confidence[j]), y: k.map((j) => r.frequency[j]),
        customdata: k.map((j) => r.count[j]), line, marker: { size: 6, color: l.color },
        hovertemplate: `${l.label}<br>mean confidence %{x:.2f}: in contact %{y:.2f} of %{customdata} steps<extra></extra>` });
    }
  }
  let lay;
  if (chart === "roc") {
    if (budget !== null) {
      shapes.push({ type: "line", xref: "x", yref: "paper", x0: budget, x1: budget, y0: 0, y1: 1, line: { color: muted, width: 1.5, dash: "dot" } });
      annotations.push({ xref: "x", yref: "paper", x: budget, y: 1, text: `★ at ≤ ${budget} false alarm/s`, showarrow: false, xanchor: "left", yanchor: "bottom", font: { color: muted } });
    }
    const hi = Math.max(2 * (budget || 1), Math.min(most, ROC_SHOWN)) * 1.04;
    lay = layoutBase("recall", { shapes, annotations, hovermode: "closest" }, most > ROC_SHOWN ? `false alarms / s (to ${ROC_SHOWN}; zoom out for all)` : "false alarms / s", [-0.02 * hi, hi]);
    lay.margin.t = 1.3 * chartPx(); // the budget's label above the plot
  } else {
    shapes.push({ type: "line", xref: "x", yref: "y", x0: 0, y0: 0, x1: 1, y1: 1, line: { color: muted, width: 1.5, dash: "dot" } });
    annotations.push({ xref: "paper", yref: "paper", x: 1, y: 0.02, text: "diagonal: calibrated", showarrow: false, xanchor: "right", yanchor: "bottom", font: { color: muted } });
    const long = "fraction truly in contact";
    lay = layoutBase(fitsAxis(long, el) ? long : "in contact", { shapes, annotations, hovermode: "closest" }, "mean confidence", [-0.03, 1.03]);
  }
  if (!traces.length) {
    const why = !S.run.has_contact ? "no scores: this run has no contact truth" : "computing the scores…";
    lay.annotations.push({ xref: "paper", yref: "paper", x: 0.5, y: 0.5, text: why, showarrow: false, font: { color: muted } });
  }
  lay.yaxis.range = [-0.03, 1.05];
  Plotly.react(el, traces, lay, PLOT_CONFIG);
}

export function watchSizes() {
  // Plotly's "responsive" follows the window only; panels also change size with the text
  // size, the mode and the legend's height, so each chart follows its own box.
  const ro = new ResizeObserver((entries) => {
    for (const e of entries) {
      const el = e.target;
      if (!el.offsetParent) continue;
      if (!drawable(el)) { if (el.data) { Plotly.purge(el); delete S.built[el.id]; } continue; } // redrawn when it grows
      if (el.data) {
        const resized = Plotly.Plots.resize(el);
        if (boxes()[el.id] === "hist" && resized) resized.then(() => { if (el.data && boxes()[el.id] === "hist") drawHist(el.id); }); // the marks' labels placed anew for the new width
      }
      else { const name = boxes()[el.id]; if (name && S.run && S.data) buildChart(el.id, name); } // it was too small to draw
    }
  });
  for (const id of ["chart-a", "chart-track", "chart-more", "chart-hist"]) ro.observe(document.getElementById(id));
}
