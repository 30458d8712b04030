/* Take the run home: "Save this run" writes one self-contained HTML file that opens without the
 * server (Plotly.js inlined, every chart the page shows with its data and layout, a 2-D replay of
 * the scene, the config, the metrics table and whatever text the page shows in its caption
 * area); and each shown chart as a PNG at print resolution or as an SVG (Plotly's toImage).
 * It reads the page (the charts' own data, S.run, S.data) and sends nothing. */
import { $$, toast } from "./util.js";

let S; // the page's state (state.js), handed over by app.js
export function init(state) { S = state; }

// Print resolution: a chart box of the page (about 450–900 px wide) times 4 is 1800–3600 px,
// 300 dpi at 15–30 cm.
export const PRINT_SCALE = 4;

function shownCharts() {
  return $$("main .chart").filter((el) => el.offsetParent && el.data && el.layout);
}
// A heading's text as shown: a select in it (the filter explained) reads as its chosen option.
function shownText(h) {
  const c = h.cloneNode(true);
  for (const sel of c.querySelectorAll("select")) {
    const live = h.querySelector(`#${sel.id}`);
    sel.replaceWith(live && live.selectedIndex >= 0 ? live.options[live.selectedIndex].textContent : "");
  }
  return c.textContent.replace(/\s+/g, " ").trim();
}
function chartTitle(el) {
  const panel = el.closest(".panel");
  const h = panel && panel.querySelector(".panel-head h2");
  const sel = panel && panel.querySelector("select#present-chart");
  if (sel && sel.offsetParent) return sel.options[sel.selectedIndex].textContent;
  const tab = panel && panel.querySelector(".tabs button.active");
  if (tab) return tab.title.split(":")[0] || tab.textContent;
  return h ? shownText(h) : el.id;
}
function slug(text) { return text.toLowerCase().replace(/[^a-z0-9]+/g, "-").replace(/^-|-$/g, "").slice(0, 40) || "chart"; }
function stem() { return S.run ? `csfilter-${S.run.config.preset}-seed${S.run.config.seed}` : "csfilter"; }

// A typed array becomes a plain one (JSON); NaN, a gap in a line, becomes null (Plotly's gap).
function plain(v) {
  if (ArrayBuffer.isView(v)) return Array.from(v, (x) => (Number.isFinite(x) ? x : null));
  if (Array.isArray(v)) return v.map(plain);
  if (v && typeof v === "object") {
    const out = {};
    for (const [k, x] of Object.entries(v)) if (!k.startsWith("_") && typeof x !== "function") out[k] = plain(x);
    return out;
  }
  return typeof v === "number" && !Number.isFinite(v) ? null : v;
}
// What a chart draws, as Plotly takes it again: its traces and its layout (the page's own).
function chartDoc(el) {
  const layout = plain(el.layout);
  delete layout.uirevision;
  return { id: el.id, title: chartTitle(el), data: el.data.map((t) => plain(t)), layout };
}
// The run's traces for the replay: time, truth, each lane's estimate, σ and confidence.
function replayDoc() {
  const d = S.data, n = d.n, cut = (a) => plain(a.subarray(0, n));
  return {
    time: cut(d.time), true_x: cut(d.true_x), contact: cut(d.contact), wall_mm: S.run.true_wall_mm,
    lanes: S.run.pairs.map((p) => ({ name: p.name, label: p.label, color: p.color, x: cut(d.x[p.name]), std: cut(d.std[p.name]), conf: cut(d.conf[p.name]) })),
  };
}
// The text the page shows in its caption area (a lesson's, a stage's), as it shows it.
function captionText() {
  const out = [];
  for (const el of $$("main .caption, main .lesson, main [data-caption]")) if (el.offsetParent && el.textContent.trim()) out.push(el.innerText.trim());
  const step = document.querySelector("#teach-h");
  if (out.length && step && step.offsetParent && step.dataset.step) out.unshift(`${shownText(step)} (${step.dataset.step})`);
  return [...new Set(out)];
}
const esc = (t) => String(t).replace(/&/g, "&amp;").replace(/</g, "&lt;").replace(/>/g, "&gt;");
// JSON inside a <script>: nothing in it may close the element.
const scriptJson = (v) => JSON.stringify(v).replace(/</g, "\\u003c");

// The saved page's own script: draws the charts and plays the replay (no server, no module).
const SAVED_JS = String.raw`
(function () {
  var doc = JSON.parse(document.getElementById("csf-run").textContent);
  window.csfSaved = doc;
  doc.charts.forEach(function (c, i) {
    var el = document.getElementById("chart-" + i);
    Plotly.newPlot(el, c.data, Object.assign({}, c.layout, { autosize: true, height: 360 }), { displaylogo: false, responsive: true,
      toImageButtonOptions: { format: "png", scale: 4, filename: "csfilter-" + i } });
  });
  var r = doc.replay, svg = document.getElementById("replay"), slider = document.getElementById("replay-t"), play = document.getElementById("replay-play");
  var NS = "http://www.w3.org/2000/svg", W = 900, lane = 46, top = 30, H = top + lane * r.lanes.length + 30;
  svg.setAttribute("viewBox", "0 0 " + W + " " + H);
  var lo = Infinity, hi = -Infinity;
  r.true_x.forEach(function (v) { if (v !== null) { lo = Math.min(lo, v); hi = Math.max(hi, v); } });
  if (r.wall_mm !== null) hi = Math.max(hi, r.wall_mm);
  var pad = 0.06 * (hi - lo || 1); lo -= pad; hi += pad;
  var L0 = 120, R0 = W - 120; // lane labels left, contact confidence right
  var X = function (mm) { return L0 + (R0 - L0) * (mm - lo) / (hi - lo); };
  function el(name, attrs, text) { var e = document.createElementNS(NS, name); for (var k in attrs) e.setAttribute(k, attrs[k]); if (text) e.textContent = text; svg.appendChild(e); return e; }
  if (r.wall_mm !== null) { el("rect", { x: X(r.wall_mm), y: top - 10, width: 10, height: lane * r.lanes.length + 20, fill: "#8c564b" }); el("text", { x: X(r.wall_mm) + 14, y: top - 14, "font-size": 13 }, "wall"); }
  for (var t = Math.ceil(lo / 10) * 10; t <= hi; t += 10) el("text", { x: X(t), y: H - 8, "font-size": 12, "text-anchor": "middle", fill: "#555" }, t + " mm");
  var rows = r.lanes.map(function (L, i) {
    var y = top + i * lane;
    el("text", { x: 4, y: y + lane / 2 + 4, "font-size": 12, fill: L.color }, L.label);
    el("line", { x1: L0, x2: R0, y1: y + lane / 2, y2: y + lane / 2, stroke: "#ddd" });
    return { band: el("rect", { y: y + 8, height: lane - 16, fill: L.color, "fill-opacity": 0.25 }), bar: el("rect", { y: y + 6, width: 3, height: lane - 12, fill: L.color }),
      conf: el("text", { x: W - 4, y: y + lane / 2 + 4, "font-size": 12, "text-anchor": "end" }) };
  });
  var palm = el("rect", { y: top - 6, width: 4, height: lane * r.lanes.length + 12, fill: "#15171c", "fill-opacity": 0.8 });
  var clock = document.getElementById("replay-clock");
  slider.max = String(r.time.length - 1);
  function show(k) {
    var x = r.true_x[k];
    if (x !== null) palm.setAttribute("x", X(x) - 2);
    r.lanes.forEach(function (L, i) {
      var m = L.x[k], s = L.std[k] || 0, c = L.conf[k];
      if (m === null) return;
      rows[i].bar.setAttribute("x", X(m) - 1.5);
      rows[i].band.setAttribute("x", X(m - s)); rows[i].band.setAttribute("width", Math.max(1, X(m + s) - X(m - s)));
      rows[i].conf.textContent = c === null ? "" : "contact " + Math.round(100 * c) + " %";
    });
    clock.textContent = "t = " + (r.time[k] || 0).toFixed(3) + " s" + (r.contact[k] ? " · in contact" : "");
  }
  slider.addEventListener("input", function () { show(Number(slider.value)); });
  var timer = null;
  play.addEventListener("click", function () {
    if (timer) { clearInterval(timer); timer = null; play.textContent = "Play"; return; }
    if (Number(slider.value) >= r.time.length - 1) slider.value = "0";
    play.textContent = "Pause";
    timer = setInterval(function () { var k = Number(slider.value) + 1; if (k >= r.time.length) { clearInterval(timer); timer = null; play.textContent = "Play"; return; } slider.value = String(k); show(k); }, 20);
  });
  slider.value = slider.max; show(r.time.length - 1);
})();
`;

const SAVED_CSS = `body{font-family:system-ui,-apple-system,"Segoe UI",Roboto,"DejaVu Sans",sans-serif;margin:0 auto;max-width:1100px;padding:1rem 1.2rem;color:#15171c;line-height:1.4}
h1{font-size:1.4rem}h2{font-size:1.1rem;margin:1.4rem 0 .4rem}.caption{font-size:1.1rem;background:#f6f7f9;border-left:4px solid #0b63a5;padding:.5rem .8rem;white-space:pre-wrap}
pre{background:#f6f7f9;padding:.6rem;overflow:auto;font-size:.8rem}table{border-collapse:collapse;font-size:.85rem}th,td{padding:.15rem .4rem;border-bottom:1px solid #d5d9e0;text-align:right}
th[scope=row]{text-align:left}svg#replay{width:100%;height:auto;border:1px solid #d5d9e0;border-radius:.4rem}.controls{display:flex;gap:.8rem;align-items:center}.controls input{flex:1}
.chart{border:1px solid #d5d9e0;border-radius:.4rem;margin-bottom:.6rem}small{color:#50566a}`;

async function plotlySource() {
  const el = document.getElementById("plotly-full-js") || document.getElementById("plotly-js"); // the bundle the charts were drawn with
  const r = await fetch(el ? el.src : "/vendor/plotly.min.js");
  if (!r.ok) throw new Error(`Plotly.js: ${r.status}`);
  return (await r.text()).replace(/<\/script/gi, "<\\/script");
}

// The saved page, as a string.
export async function savedHtml() {
  const charts = shownCharts().map(chartDoc);
  const doc = { saved_at: new Date().toISOString(), config: S.run.config, steps: S.run.steps, row: S.data.n, charts, replay: replayDoc(), captions: captionText() };
  const table = document.querySelector("#metrics");
  const title = `csfilter run: ${S.run.config.preset}, seed ${S.run.config.seed}, ${S.run.pairs.map((p) => p.label).join(", ")}`;
  return `<!doctype html>
<html lang="en"><head><meta charset="utf-8"><meta name="viewport" content="width=device-width, initial-scale=1">
<title>${esc(title)}</title><style>${SAVED_CSS}</style></head>
<body>
<h1>${esc(title)}</h1>
<p><small>Saved ${esc(doc.saved_at)} from the csfilter dashboard at step ${doc.row} of ${doc.steps}. This file needs no server: the charts can be zoomed, and the replay plays the run.</small></p>
${doc.captions.length ? `<h2>What the page said</h2>${doc.captions.map((c) => `<p class="caption">${esc(c)}</p>`).join("")}` : ""}
<h2>The scene, in 2-D <small>(a lane per filter: the bar is its estimate, the band ± σ, the dark plate the true palm)</small></h2>
<svg id="replay" role="img" aria-label="Replay of the run: the palm, the wall and each filter's estimate"></svg>
<div class="controls"><button id="replay-play" type="button">Play</button><input id="replay-t" type="range" min="0" value="0" aria-label="Time step"><span id="replay-clock"></span></div>
<h2>Charts</h2>
${charts.map((c, i) => `<h3>${esc(c.title)}</h3><div class="chart" id="chart-${i}"></div>`).join("\n")}
${table && table.innerHTML ? `<h2>Metrics</h2><table>${table.innerHTML}</table>` : ""}
<h2>Config <small>(csfilter run config.json reruns it)</small></h2>
<pre id="config">${esc(JSON.stringify(S.run.config, null, 2))}</pre>
<script id="csf-run" type="application/json">${scriptJson(doc)}</script>
<script>${await plotlySource()}</script>
<script>${SAVED_JS}</script>
</body></html>`;
}

function download(blob, name) {
  const url = URL.createObjectURL(blob), a = document.createElement("a");
  a.href = url; a.download = name; document.body.appendChild(a); a.click(); a.remove();
  setTimeout(() => URL.revokeObjectURL(url), 10_000);
}
export async function saveRun() {
  if (!S.run || !S.data) return;
  toast("saving the run…");
  try {
    const html = await savedHtml();
    download(new Blob([html], { type: "text/html" }), `${stem()}.html`);
    toast(`saved ${stem()}.html: it opens without the server`);
  } catch (e) { toast(`could not save the run: ${e.message}`, 6000); }
}
// Each chart shown, as an image file: PNG at PRINT_SCALE times its size on screen, or SVG.
export async function saveCharts(format) {
  const charts = shownCharts();
  for (const el of charts) {
    const opts = { format, scale: format === "png" ? PRINT_SCALE : 1, width: el.clientWidth, height: el.clientHeight };
    const url = await window.Plotly.toImage(el, opts);
    const blob = await (await fetch(url)).blob();
    download(blob, `${stem()}-${slug(chartTitle(el))}.${format}`);
  }
  toast(`${charts.length} chart${charts.length === 1 ? "" : "s"} saved as ${format.toUpperCase()}${format === "png" ? ` (${PRINT_SCALE}× the screen: print resolution)` : ""}`);
}
export function wireExport() {
  const close = () => { document.getElementById("file-menu").open = false; };
  document.getElementById("save-run").addEventListener("click", () => { close(); saveRun(); });
  document.getElementById("save-png").addEventListener("click", () => { close(); saveCharts("png"); });
  document.getElementById("save-svg").addEventListener("click", () => { close(); saveCharts("svg"); });
}
