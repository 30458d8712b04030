/* csfilter live dashboard (an ES module; window.csf exposes its state to tests and the curious).
 *
 * Controls are generated from GET /api/schema. One WebSocket (/api/live/ws) per tab carries
 * commands to the server (config, play, pause, step, seek, reset, end, speed, teach, stage, ui,
 * camera, theme) and data back: "run" announces a new run (the charts are rebuilt), "steps"
 * messages carry per-step data (appended; traces the server found unchanged are named in
 * "same" and kept), "metrics" the table, "stages" one step of a filter in stages. A follower
 * (?follow=TOKEN) receives the same stream read-only. The 3-D scene is viser's client in an
 * iframe whose websocket goes to /viser/ws/<session id or follow token>.
 */
const $ = (sel) => document.querySelector(sel);
const $$ = (sel) => [...document.querySelectorAll(sel)];
const MAIN_PARAMS = ["input_noise", "state_noise_pos", "state_noise_vel", "obs_noise",
  "ft_bias", "ft_noise", "stiffness", "damping", "particles"];
// The map's parameters: shown (beside the wall toggle) only when the wall is estimated.
const MAP_GROUP = "Wall estimation (map)";
const MAP_EXTRA = ["map_converge_width"];
const PLOT_CONFIG = { displaylogo: false, responsive: true, modeBarButtonsToRemove: ["lasso2d", "select2d"] };
const STAGE_NAMES = ["before", "predict", "weight", "resample"];
const FILTER_ORDER = ["sir", "nipf", "nspf", "pjpf", "fspf"];
const query = new URLSearchParams(location.search);

const ICONS = {
  play: "M4 2l10 6-10 6z",
  pause: "M3 2h4v12H3zM9 2h4v12H9z",
  step: "M2 2l8 6-8 6zM11 2h2.5v12H11z",
  end: "M1 2l6 6-6 6zM7 2l6 6-6 6zM13 2h2v12h-2z",
  reset: "M8 2.2V0L3.6 3.2 8 6.4V4.2a4.8 4.8 0 1 1-4.6 6.3l-1.9.6A6.8 6.8 0 1 0 8 2.2z",
  download: "M7 1h2v7.2l2.6-2.6L13 7l-5 5-5-5 1.4-1.4L7 8.2zM2 13h12v2H2z",
  theme: "M8 1a7 7 0 1 0 0 14A7 7 0 0 0 8 1zm0 1.8v10.4A5.2 5.2 0 0 1 8 2.8z",
  dice: "M3 1h10a2 2 0 0 1 2 2v10a2 2 0 0 1-2 2H3a2 2 0 0 1-2-2V3a2 2 0 0 1 2-2zm1.5 2a1.5 1.5 0 1 0 0 3 1.5 1.5 0 0 0 0-3zm7 7a1.5 1.5 0 1 0 0 3 1.5 1.5 0 0 0 0-3zM8 6.5a1.5 1.5 0 1 0 0 3 1.5 1.5 0 0 0 0-3z",
};
function iconLabel(el, icon, label) {
  el.innerHTML = `<svg class="ic" viewBox="0 0 16 16" aria-hidden="true"><path d="${ICONS[icon]}"/></svg><span></span>`;
  el.querySelector("span").textContent = label;
}

const S = {
  schema: null, specs: {}, values: {}, preset: "virtual", seed: 0, trials: 1,
  sid: sessionStorage.getItem("csf-session"), instance: Math.random().toString(36).slice(2) + Date.now().toString(36),
  follow: query.get("follow"), follower: query.has("follow"), followToken: null,
  ws: null, fatal: false, gen: -1, run: null, data: null, prevData: null, onset: null, limits: null,
  playing: false, row: 0, trackMode: "position", moreChart: "ess", presentChart: "conf",
  mode: document.documentElement.dataset.mode || "lab", hidden: new Set(), ghost: null, metricsView: "contact",
  seq: 0, answered: 0, errSeq: -1, syncControls: true, lastInputT: 0, pending: null, latencies: [], bench: [],
  errors: {}, messages: 0, sceneClients: 0, drawn: { gen: -1, rows: 0 }, metrics: null,
  stages: null, stage: 3, teachPair: null, retries: 0, connectedOnce: false, firstChart: null,
  lastConfig: JSON.parse(sessionStorage.getItem("csf-config") || "null"), hashConfig: null, busy: null,
};
window.csf = S;
S.marks = {}; S.queue = []; S.ready = false;
function mark(name) { if (S.marks[name] === undefined) S.marks[name] = performance.now(); }
// Plotly.js loads asynchronously: the page connects and builds its controls while it parses.
const plotlyReady = new Promise((res) => {
  if (window.Plotly) { res(); return; }
  const el = document.getElementById("plotly-js");
  el.addEventListener("load", () => res(), { once: true });
  el.addEventListener("error", () => res(), { once: true });
});

// ------------------------------------------------------------------ helpers
function css(name) { return getComputedStyle(document.documentElement).getPropertyValue(name).trim(); }
function dark() { return document.documentElement.dataset.theme === "dark"; }
function fontPx() { return parseFloat(getComputedStyle(document.documentElement).fontSize) || 18; }
// Chart type: grows with A+ up to 21 px (the plot keeps its room), 1.25× in presentation mode.
function chartPx() { return S.mode === "present" ? fontPx() * 1.25 : Math.min(fontPx(), 21); }
function fmt(v, spec) {
  if (v === null || v === undefined || Number.isNaN(v)) return "";
  if (spec && spec.kind === "int") return String(Math.round(v));
  if (v === 0) return "0";
  return String(Number(Number(v).toPrecision(4)));
}
function toast(text, ms) {
  const t = $("#toast"); t.textContent = text; t.classList.add("show");
  clearTimeout(toast.timer); toast.timer = setTimeout(() => t.classList.remove("show"), ms || 3200);
}
function banner(text, kind) {
  const b = $("#banner");
  b.hidden = !text; b.textContent = text || ""; b.className = `banner ${kind || ""}`;
}
function send(msg) {
  if (S.ws && S.ws.readyState === WebSocket.OPEN && !S.follower) { S.ws.send(JSON.stringify(msg)); return true; }
  return false;
}
function inkColor() { return dark() ? "#eceef3" : "#15171c"; }
function filterIndex(f) { return Math.max(0, FILTER_ORDER.indexOf(f)); }

// ------------------------------------------------------------------ slider ranges from the schema
// The schema gives the allowed range; a slider shows a useful part of it around the default
// (the number box takes any value, and out-of-range values are reported, not clamped).
function pagePairs() {
  const f = $$("#filters input:checked").length || 1;
  const m = (($("#models input:checked") || {}).value === "both") ? 2 : 1;
  return f * m;
}
function viewRange(s) {
  const d = typeof s.default === "number" ? s.default : 0;
  let lo, hi;
  if (s.scale === "log") {
    const base = d > 0 ? d : (s.hi || 1) / 1e3;
    lo = Math.max(s.lo > 0 ? s.lo : 0, base / 1e3);
    hi = Math.min(s.hi ?? base * 1e3, base * 1e3);
  } else {
    const R = d !== 0 ? 12 * Math.abs(d) : 100 * (s.step || 0.01);
    lo = s.lo ?? -R; hi = s.hi ?? R;
    if (lo < 0) lo = Math.max(lo, -R);
    hi = Math.min(hi, Math.max(R, lo + (s.step || 0.01)));
  }
  if (s.name === "particles" && S.limits) {
    // The slider ends where the dashboard's limit for this many filters and trials is.
    hi = Math.min(hi, S.limits.max_particles, Math.floor(S.limits.max_particle_states / (pagePairs() * Math.max(1, S.trials))));
    lo = Math.min(lo, hi);
  }
  if (s.name === "steps" && S.limits) hi = Math.min(hi, S.limits.max_steps);
  return { lo, hi, log: s.scale === "log" };
}
const SLIDER_N = 1000;
function toSlider(v, r) {
  if (r.log) {
    if (!(v > 0)) return 0;
    return Math.round(SLIDER_N * (Math.log10(v) - Math.log10(r.lo)) / (Math.log10(r.hi) - Math.log10(r.lo)));
  }
  return Math.round(SLIDER_N * (v - r.lo) / (r.hi - r.lo));
}
function fromSlider(p, r, s) {
  let v;
  if (r.log) v = Math.pow(10, Math.log10(r.lo) + (p / SLIDER_N) * (Math.log10(r.hi) - Math.log10(r.lo)));
  else v = r.lo + (p / SLIDER_N) * (r.hi - r.lo);
  if (s.kind === "int") return Math.min(Math.max(Math.round(v), s.lo ?? -Infinity), Math.floor(r.hi));
  if (!r.log && s.step) v = Math.round(v / s.step) * s.step;
  return Number(v.toPrecision(3));
}
function convHint(v, s) {
  if (typeof v !== "number" || !Number.isFinite(v) || v === 0) return "";
  if (s.unit === "m" && Math.abs(v) < 1) return `= ${Number((v * 1e3).toPrecision(3))} mm`;
  if (s.unit === "m/s" && Math.abs(v) < 1) return `= ${Number((v * 1e3).toPrecision(3))} mm/s`;
  return "";
}

// ------------------------------------------------------------------ controls
function buildParam(s, parent) {
  const div = document.createElement("div");
  div.className = "param"; div.dataset.param = s.name;
  if (s.kind === "choice") {
    div.innerHTML = `<div class="head"><label class="label" for="p-${s.name}"></label></div>
      <select id="p-${s.name}"></select><div class="help"></div><div class="error" role="alert"></div>`;
    const sel = div.querySelector("select");
    for (const c of s.choices) { const o = document.createElement("option"); o.value = c; o.textContent = c; sel.appendChild(o); }
    sel.addEventListener("change", () => { S.values[s.name] = sel.value; showMapControls(); changed(); });
  } else {
    div.innerHTML = `<div class="head"><label class="label" for="p-${s.name}"></label>
        <span class="value"><input id="p-${s.name}" type="number" step="any"><span class="unit"></span></span></div>
      <input type="range" min="0" max="${SLIDER_N}" step="1">
      <div class="help"><span class="conv"></span> <span class="text"></span></div><div class="error" role="alert"></div>`;
    const num = div.querySelector("input[type=number]");
    const rng = div.querySelector("input[type=range]");
    rng.setAttribute("aria-label", `${s.label} slider`);
    rng.addEventListener("input", () => {
      const v = fromSlider(Number(rng.value), viewRange(s), s);
      S.values[s.name] = v; num.value = fmt(v, s); showConv(div, s); changed();
    });
    // Arrow keys move a slider by 2 % of its range, Page Up/Down by 10 % (the browser's own
    // step would be 1/1000: invisible).
    rng.addEventListener("keydown", (e) => {
      const by = { ArrowRight: 20, ArrowUp: 20, ArrowLeft: -20, ArrowDown: -20, PageUp: 100, PageDown: -100 }[e.key];
      if (by === undefined) return;
      e.preventDefault(); e.stopPropagation();
      rng.value = String(Math.min(SLIDER_N, Math.max(0, Number(rng.value) + by)));
      rng.dispatchEvent(new Event("input"));
    });
    num.addEventListener("change", () => {
      const v = Number(num.value);
      if (num.value.trim() === "" || !Number.isFinite(v)) { setError(s.name, `“${num.value}” is not a number`); return; }
      S.values[s.name] = v; rng.value = toSlider(v, viewRange(s)); showConv(div, s); changed();
    });
    div.querySelector(".unit").textContent = s.unit || "";
  }
  div.querySelector(".label").textContent = s.label;
  div.querySelector(".label").title = s.help;
  (div.querySelector(".help .text") || div.querySelector(".help")).textContent = s.help;
  parent.appendChild(div);
}
function showConv(div, s) {
  const c = div.querySelector(".conv"), t = convHint(S.values[s.name], s);
  if (c && c.textContent !== t) c.textContent = t;
}
function setControl(name, v) {
  const s = S.specs[name]; const div = document.querySelector(`.param[data-param="${name}"]`);
  if (!s) return;
  S.values[name] = v;
  if (!div) return;
  if (s.kind === "choice") { const sel = div.querySelector("select"); if (sel.value !== v) sel.value = v; return; }
  // only what differs: rewriting sixty unchanged controls after every change costs a style pass
  const num = div.querySelector("input[type=number]"), rng = div.querySelector("input[type=range]");
  const text = fmt(v, s), pos = String(toSlider(v, viewRange(s)));
  if (num.value !== text) num.value = text;
  if (rng.value !== pos) rng.value = pos;
  showConv(div, s);
}
function refreshRanges() {
  for (const name of Object.keys(S.specs)) if (typeof S.values[name] === "number") setControl(name, S.values[name]);
}
function buildControls(schema) {
  S.schema = schema;
  for (const s of schema.params) { S.specs[s.name] = s; S.values[s.name] = s.default; }
  const main = $("#main-params");
  for (const name of MAIN_PARAMS) if (S.specs[name]) buildParam(S.specs[name], main);
  const more = $("#more-params"), map = $("#map-params");
  let group = null;
  for (const s of schema.params) {
    if (MAIN_PARAMS.includes(s.name)) continue;
    if (isMapParam(s)) { buildParam(s, map); continue; }
    if (s.group !== group) { group = s.group; const h = document.createElement("h3"); h.textContent = group; more.appendChild(h); }
    buildParam(s, more);
  }
  for (const r of $$("#wall-mode input")) r.addEventListener("change", () => { showMapControls(); changed(); });
  const fl = $("#filters");
  for (const f of schema.filters) {
    const lab = document.createElement("label");
    lab.className = "filter"; lab.style.setProperty("--swatch", f.color); lab.dataset.filter = f.name; lab.title = f.description;
    lab.innerHTML = `<input type="checkbox" value="${f.name}" checked><svg class="swatch" viewBox="0 0 40 12" aria-hidden="true">${lineSvg(f.color, "solid", 3, f.marker)}</svg><span class="name"></span><span class="desc"></span>`;
    lab.querySelector(".name").textContent = f.label;
    lab.querySelector(".desc").textContent = f.description;
    lab.querySelector("input").addEventListener("change", () => { refreshRanges(); changed(); });
    fl.appendChild(lab);
  }
  for (const r of $$("#models input")) r.addEventListener("change", () => { refreshRanges(); showMapControls(); changed(); });
  const ps = $("#preset");
  for (const [name, p] of Object.entries(schema.presets)) {
    const o = document.createElement("option"); o.value = name; o.textContent = name; o.title = p.description; ps.appendChild(o);
  }
  ps.addEventListener("change", () => {
    S.preset = ps.value; ps.title = schema.presets[ps.value].description;
    const base = Object.fromEntries(schema.params.map((s) => [s.name, s.default]));
    for (const [k, v] of Object.entries({ ...base, ...schema.presets[ps.value].params })) setControl(k, v);
    changed();
  });
  ps.title = schema.presets.virtual ? schema.presets.virtual.description : "";
  $("#seed").addEventListener("change", () => { S.seed = Number($("#seed").value); changed(); });
  $("#new-seed").addEventListener("click", () => { S.seed = Math.floor(Math.random() * 1e6); $("#seed").value = S.seed; changed(); });
  $("#trials").addEventListener("change", () => { S.trials = Math.max(1, Math.round(Number($("#trials").value) || 1)); refreshRanges(); changed(); });
}
function isMapParam(s) { return s.group === MAP_GROUP || MAP_EXTRA.includes(s.name); }
function wallMode() { return ($("#wall-mode input:checked") || {}).value || "known"; }
// The prior controls that matter for the settings: the section only with the wall estimated;
// mean and std for a normal prior, low and high for a uniform one; K's and C's priors only for
// the compliant model (and their fields only when they are estimated); δ unless naive.
function showMapControls() {
  const on = wallMode() === "estimated";
  $("#map-section").hidden = !on;
  const v = S.values, compliant = (($("#models input:checked") || {}).value || "rigid") !== "rigid";
  const show = (name, yes) => { const d = document.querySelector(`.param[data-param="${name}"]`); if (d) d.hidden = !yes; };
  for (const q of ["wall", "stiffness", "damping"]) {
    const kind = v[`${q}_prior`], used = q === "wall" || compliant;
    if (q !== "wall") show(`${q}_prior`, used);
    show(`${q}_prior_mean`, used && kind === "normal"); show(`${q}_prior_std`, used && kind === "normal");
    show(`${q}_prior_lo`, used && kind === "uniform"); show(`${q}_prior_hi`, used && kind === "uniform");
  }
  show("map_discount", v.map_method !== "naive");
}
// Put a config into the controls; fields the server refused keep what the user typed.
function loadConfig(cfg, keepInvalid) {
  const skip = keepInvalid ? new Set(Object.keys(S.errors)) : new Set();
  if (!skip.has("preset")) { S.preset = cfg.preset; $("#preset").value = cfg.preset; }
  if (!skip.has("seed")) { S.seed = cfg.seed; $("#seed").value = cfg.seed; }
  if (!skip.has("trials")) { S.trials = cfg.trials || 1; $("#trials").value = S.trials; }
  if (!skip.has("filters") && ![...skip].some((k) => k.startsWith("filters"))) {
    for (const cb of $$("#filters input")) cb.checked = cfg.filters.includes(cb.value);
  }
  if (!skip.has("models") && ![...skip].some((k) => k.startsWith("models"))) {
    const m = cfg.models.length === 2 ? "both" : cfg.models[0];
    for (const r of $$("#models input")) r.checked = r.value === m;
  }
  if (!skip.has("wall")) for (const r of $$("#wall-mode input")) r.checked = r.value === (cfg.wall || "known");
  for (const [k, v] of Object.entries(cfg.params)) if (!skip.has(`params.${k}`)) setControl(k, v);
  refreshRanges();
  showMapControls();
}
function pageConfig() {
  const filters = $$("#filters input:checked").map((c) => c.value);
  const m = ($("#models input:checked") || {}).value || "rigid";
  return { preset: S.preset, params: { ...S.values }, filters, models: m === "both" ? ["rigid", "compliant"] : [m], seed: S.seed, trials: S.trials, wall: wallMode() };
}
// A change goes to the server at once (after the handler that made it: one message for all it
// set); a burst (a dragged slider) sends at most one value per THROTTLE_MS, the last one last.
// The server computes only the newest of what has queued up.
const THROTTLE_MS = 12;
let sendTimer = null, lastSend = -1e9;
function changed() {
  S.lastInputT = performance.now();
  if (sendTimer) return;
  const wait = lastSend + THROTTLE_MS - S.lastInputT;
  if (wait > 0) sendTimer = setTimeout(sendChange, wait);
  else { sendTimer = true; queueMicrotask(sendChange); }
}
function sendChange() {
  sendTimer = null; lastSend = performance.now();
  S.seq += 1;
  S.pending = { t: S.lastInputT, sent: lastSend, gen: S.gen, seq: S.seq, server: 0, recv: 0, decode: 0, plotly: 0 };
  send({ type: "config", seq: S.seq, config: pageConfig() });
}
function sendConfig(cfg) {
  S.seq += 1;
  send({ type: "config", seq: S.seq, config: cfg });
}

// ------------------------------------------------------------------ errors next to controls
function errorSlot(path) {
  let m = /^params\.(\w+)/.exec(path);
  if (m) { const d = document.querySelector(`.param[data-param="${m[1]}"]`); if (d && !d.hidden && !d.closest("[hidden]")) return [d.querySelector(".error"), d]; }
  m = /^(filters|models|wall)/.exec(path);
  if (m) return [document.querySelector(`[data-error-for="${m[1]}"]`), null];
  return [document.querySelector('[data-error-for="other"]'), null];
}
function setError(name, msg) {
  const [slot, div] = errorSlot(`params.${name}`);
  slot.textContent = msg; if (div) div.classList.add("invalid");
  S.errors[`params.${name}`] = msg;
}
function clearErrors() {
  for (const e of $$(".error")) e.textContent = "";
  for (const d of $$(".param.invalid")) d.classList.remove("invalid");
  S.errors = {};
  if ($("#status").classList.contains("bad")) status(S.runStatus || "");
}
function showErrors(errors, applied) {
  clearErrors();
  for (const { path, message } of errors) {
    const [slot, div] = errorSlot(path);
    slot.textContent = slot.textContent ? `${slot.textContent} ${message}` : message;
    if (div) { div.classList.add("invalid"); if (div.closest("details")) div.closest("details").open = true; }
    S.errors[path] = message;
  }
  const names = errors.map(({ path }) => {
    const m = /^params\.(\w+)/.exec(path);
    return m && S.specs[m[1]] ? S.specs[m[1]].label : path;
  });
  const what = [...new Set(names)].join(", ");
  status(applied ? `Not applied: ${what} (see the message by the control); your other changes are applied.`
    : `Not applied: ${what} — see the message by the control; the charts still show the last valid settings.`, true);
}
function status(text, bad) { const s = $("#status"); s.textContent = text; s.classList.toggle("bad", !!bad); }

// ------------------------------------------------------------------ chart data
// Per run, every trace is one Float64Array of the run's length, filled as "steps" frames come in
// (a binary frame's arrays are copied in place; traces named in "same" are copied from the
// previous run). S.data.time is a view of the rows filled so far; NaN is "no value".
const COMMON = ["time", "true_x", "true_v", "true_u", "lam", "reading", "obs", "contact", "kalman_x", "kalman_v"];
const PER = ["conf", "x", "std", "ess", "v", "u", "w_mean", "w_q05", "w_q95"];
const BAND = ["conf_lo", "conf_hi", "x_lo", "x_hi"];
function emptyData(run) {
  const cap = run.steps, f = () => new Float64Array(cap).fill(NaN);
  const d = { n: 0, cap, buf: { time: f() }, band: {} };
  for (const k of COMMON) d[k] = k === "time" ? d.buf.time : f();
  for (const k of PER) d[k] = Object.fromEntries(run.pairs.map((p) => [p.name, f()]));
  for (const p of run.pairs) d.band[p.name] = Object.fromEntries(BAND.map((k) => [k, f()]));
  d.time = d.buf.time.subarray(0, 0);
  return d;
}
function setRows(d, n) { d.n = n; d.time = d.buf.time.subarray(0, n); }
// A binary "steps" frame: uint32 n, n bytes of JSON header, float64 arrays (see app/sessions.py).
function decodeFrame(buf) {
  const n = new DataView(buf).getUint32(0, true);
  const head = JSON.parse(new TextDecoder().decode(new Uint8Array(buf, 4, n)));
  const count = head.count, off = 4 + n;
  head.arrays = head.arrays.map(([key, pair], i) => [key, pair, new Float64Array(buf, off + 8 * i * count, count)]);
  return head;
}
function target(d, key, pair) {
  if (!pair) return key === "time" ? d.buf.time : d[key];
  if (BAND.includes(key)) return d.band[pair] && d.band[pair][key];
  return d[key] && d[key][pair];
}
function appendData(m) {
  const d = S.data, same = new Set(m.same || []), prev = S.prevData;
  const a = m.start, b = m.start + m.count;
  if (b > d.cap) return false;
  // Traces named in "same" are kept from the previous run; a page that lacks it asks for all.
  const lacks = [...same].some((k) => !prev || prev.n < b || (k !== "*common" && !prev.conf[k]));
  if (lacks) { S.resyncs = (S.resyncs || 0) + 1; send({ type: "resync" }); return false; }
  for (const [key, pair, arr] of m.arrays) { const t = target(d, key, pair); if (t) t.set(arr, a); }
  // "*common": the truth, sensor and Kalman traces equal the previous run's (kept, not resent).
  if (same.has("*common")) for (const k of COMMON) (k === "time" ? d.buf.time : d[k]).set((k === "time" ? prev.buf.time : prev[k]).subarray(a, b), a);
  for (const p of S.run.pairs) {
    if (!same.has(p.name)) continue;
    for (const k of PER) if (prev[k][p.name]) d[k][p.name].set(prev[k][p.name].subarray(a, b), a);
    for (const k of BAND) if (prev.band[p.name]) d.band[p.name][k].set(prev.band[p.name][k].subarray(a, b), a);
  }
  setRows(d, b);
  return true;
}
function truncateData(n) { setRows(S.data, Math.min(S.data.n, n)); } // later rows are overwritten as they come

// ------------------------------------------------------------------ chart series
// A chart is a list of series; each gives its x and y for rows [0, n) as typed arrays (views of
// the run's buffers, or computed), reduced to at most four points per pixel column when the
// data has more rows than the plot has columns (first, lowest, highest and last of each
// column: the drawn line keeps every extreme).
function widthOf(p) { return 1.8 + 1.1 * (4 - filterIndex(p.filter)); } // wider first: overlaps stay visible
function vis(key) { return S.hidden.has(key) ? "legendonly" : true; }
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
    title: "Effective sample size", y: "ESS / N", range: [0, 1.05],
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
const built = {}; // div id -> { chart, gen, rows, cols (pixel columns the traces were reduced to) }
S.built = built;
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
function traceOf(s, n, cols) {
  const t = { name: s.name, ...s.style, visible: vis(s.key) };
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
function fitAxisTitle(text, el) {
  const f = chartPx(), plotH = el.clientHeight - 2.9 * f;
  if (text.length * 0.78 * f * 0.58 <= plotH) return text;
  const m = /\(([^()]*)\)\s*$/.exec(text);
  return m ? m[1] : text;
}
function buildChart(div, name) {
  const el = document.getElementById(div);
  if (!el || !el.offsetParent || !drawable(el)) return; // hidden or squeezed: drawn when shown
  if (name === "hist") { drawHist(div); built[div] = { chart: name, gen: S.gen }; return; }
  const c = CHARTS[name];
  const lines = c.series();
  const series = lines.some((x) => x.pair) ? [...lines, markerSeries(lines)] : lines;
  const n = S.data.n, cols = plotWidth(el);
  const traces = series.map((s) => traceOf(s, n, cols));
  const lay = layoutBase(fitAxisTitle(c.y, el), c.layout());
  if (c.range) lay.yaxis.range = c.range;
  Plotly.react(el, traces, lay, PLOT_CONFIG);
  built[div] = { chart: name, gen: S.gen, rows: n, cols };
}
function drawAll() {
  if (!S.run || !S.data || !window.Plotly) return;
  drawLegend();
  S.drawTimes = {};
  let todo = Object.entries(boxes());
  if (S.firstChart === null && todo.length > 1) {
    // The very first drawing (Plotly's first use is its slowest): one chart at once, the
    // others in the next frame, then the scene's page.
    buildChart(...todo[0]);
    if (document.getElementById(todo[0][0]).data) {
      S.firstChart = performance.now(); mark("chart"); performance.mark("csf-first-chart");
      requestAnimationFrame(() => { drawAll(); loadScene(); });
      return;
    }
  }
  for (const [div, name] of todo) { const t0 = performance.now(); buildChart(div, name); S.drawTimes[div] = performance.now() - t0; }
  if (S.firstChart === null) {
    S.firstChart = performance.now(); mark("chart");
    performance.mark("csf-first-chart");
  }
  loadScene();
}
function relayoutAll() {
  for (const [div, name] of Object.entries(boxes())) {
    const el = document.getElementById(div);
    if (!el || !el.data || name === "hist") continue;
    const l = CHARTS[name].layout();
    Plotly.relayout(el, { shapes: l.shapes, annotations: l.annotations });
  }
}

// ------------------------------------------------------------------ legend (click: hide/show; double-click: only this)
function lineSvg(color, dash, width, marker) {
  const da = dash === "dash" ? "8 5" : dash === "dot" ? "2 4" : dash === "dashdot" ? "8 4 2 4" : "none";
  return `<line x1="1" y1="6" x2="39" y2="6" stroke="${color}" stroke-width="${width || 3.5}" stroke-dasharray="${da}"/>` + markerSvg(marker, color);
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
function legendKeys() { return $$("#legend .item").map((b) => b.dataset.key); }
function drawLegend() {
  const el = $("#legend");
  // Rebuilt only when what it shows changed: a new legend re-lays the whole grid out.
  const key = JSON.stringify([S.run && S.run.pairs.map((p) => p.name), [...S.hidden], S.ghost && S.ghost.label, dark()]);
  if (el.dataset.key === key) return;
  el.dataset.key = key; el.innerHTML = "";
  if (!S.run) return;
  const c = S.schema.colors;
  for (const p of S.run.pairs) el.appendChild(legendItem(p.name, lineSvg(p.color, p.dash, 3.5, p.marker), p.label, p.description));
  el.appendChild(legendItem("truth", lineSvg(inkColor(), "solid", 2.5), "truth", "The simulated true position"));
  el.appendChild(legendItem("obs", '<circle cx="10" cy="6" r="2" fill="#8a8a8a"/><circle cx="20" cy="6" r="2" fill="#8a8a8a"/><circle cx="30" cy="6" r="2" fill="#8a8a8a"/>', "observations", "Noisy position measurements (and F/T readings)"));
  el.appendChild(legendItem("kalman", lineSvg(c.kalman, "dashdot", 2.5), "Kalman", "Kalman filter of the free motion (it knows nothing of the wall): the tracking baseline"));
  el.appendChild(legendItem("contact", '<rect x="1" y="1" width="38" height="10" fill="rgba(128,128,128,0.3)"/>', "truly in contact", "Steps at which the true palm touches the wall"));
  if (S.ghost) el.appendChild(legendItem("ghost", lineSvg("#888", "dot", 2.5), `ghost: ${S.ghost.label}`, "The pinned earlier run"));
  const on = document.createElement("span");
  on.className = "onset-key"; on.innerHTML = `<svg viewBox="0 0 40 12" aria-hidden="true">${lineSvg(c.onset, "dot", 3)}</svg><span>true contact onset</span>`;
  el.appendChild(on);
}
function toggleKey(key, only) {
  if (only) {
    const keys = legendKeys();
    const alone = keys.every((k) => (k === key) !== S.hidden.has(k));
    S.hidden = alone ? new Set() : new Set(keys.filter((k) => k !== key));
  } else if (S.hidden.has(key)) S.hidden.delete(key); else S.hidden.add(key);
  sendUi();
  drawAll();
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
  traces.push({ type: "bar", x: mids, y: cur.hist, width: w, name: STAGE_NAMES[k], marker: { color: hexAlpha(pair.color, 0.75), line: { color: pair.color, width: 1 } } });
  const shapes = [], ann = [];
  const mark = (x, color, dash, text, width, y) => {
    if (x === null || x === undefined) return;
    shapes.push({ type: "line", xref: "x", yref: "paper", x0: x, x1: x, y0: 0, y1: 1, line: { color, width: width || 2.5, dash } });
    const right = (x - e[0]) / (e[e.length - 1] - e[0]) > 0.7; // labels near the right edge go to the line's left
    ann.push({ xref: "x", yref: "paper", x, y, text, showarrow: false, xanchor: right ? "right" : "left", yanchor: "top", font: { color, size: Math.round(0.8 * chartPx()) }, bgcolor: css("--panel") });
  };
  const lo = e[0], hi = e[e.length - 1];
  if (st.wall_mm !== null && st.wall_mm >= lo && st.wall_mm <= hi) mark(st.wall_mm, S.schema.colors.wall, "solid", st.wall_label || "wall", 5, 0.99);
  mark(k === 0 ? st.true_before_mm : st.true_mm, inkColor(), "solid", "truth", 2.5, 0.9);
  if (k >= 2) mark(st.obs_mm, S.schema.colors.onset, "dash", "observation", 2.5, 0.8);
  const lay = layoutBase("weight", { shapes, annotations: ann, barmode: "overlay", bargap: 0, hovermode: "closest" }, "position (mm)", [lo, hi]);
  Plotly.react(el, traces, lay, PLOT_CONFIG);
}
function pct(v) { return `${Math.round(100 * v)} %`; }
function mm(v) { return `${Number(v.toPrecision(2))} mm`; }
function caption(st, k) {
  const f = st.filter, model = st.model, cur = st.stages[k], prev = st.stages[Math.max(0, k - 1)];
  const ms = `${Number((st.dt * 1e3).toPrecision(3))} ms`;
  const wall = model === "rigid" ? "the rigid wall model (a particle cannot pass the wall)" : "the spring-and-damper wall model";
  if (k === 1) {
    const push = { sir: `pushed by the F/T reading (${st.reading.toFixed(2)} N), with no noise of its own`,
      nipf: `pushed by the F/T reading plus its own random force error (σ_ε = ${st.input_noise} N)`,
      nspf: `pushed by the F/T reading, then nudged by random position and velocity noise (σ_x = ${mm(st.state_noise_pos * 1e3)})`,
      pjpf: `pushed by the F/T reading, then nudged by random position and velocity noise (σ_x = ${mm(st.state_noise_pos * 1e3)})`,
      fspf: `pushed by its own guess of the force, which takes a small random step (σ_w = ${st.force_walk_noise} N)` }[f];
    const spread = cur.std_mm > prev.std_mm * 1.02 ? "spreads a little" : cur.std_mm < prev.std_mm * 0.98 ? "narrows" : "keeps its width";
    return `Predict: every particle is moved one time step (${ms}) by ${wall}, ${push}. ` +
      `The cloud ${spread} (spread ${mm(cur.std_mm)}), and nothing has looked at the measurement yet.`;
  }
  if (k === 2) {
    const extra = { fspf: " and by how well its force guess matches the F/T reading", pjpf: " and by how close it is to obeying the wall's contact rule" }[f] || "";
    return `Weight: each particle's weight is how well its position agrees with the noisy position measurement (σ_o = ${mm(st.obs_noise * 1e3)})${extra}. ` +
      `Particles near the measurement grow tall and far ones shrink: the effective sample size is now ${pct(cur.ess)} of the particles.`;
  }
  if (k === 3) {
    if (st.resampled) {
      return `Resample: the effective sample size (${pct(prev.ess)}) fell below the threshold (${pct(st.ess_threshold)}), so particles were copied in proportion to their weight and the light ones dropped. ` +
        `The cloud now sits where the measurement points, with equal weights again: ${cur.distinct} of ${st.particles} particles are distinct.`;
    }
    return `Resample: the effective sample size (${pct(prev.ess)}) is still above the threshold (${pct(st.ess_threshold)}), so nothing is resampled this step. ` +
      `The particles carry their unequal weights into the next step; contact confidence is ${pct(cur.confidence)}.`;
  }
  return "";
}
function showStage(k, tell) {
  S.stage = Math.max(1, Math.min(3, k));
  for (const b of $$("#stages button")) b.setAttribute("aria-current", String(Number(b.dataset.stage) === S.stage));
  if (S.stages) {
    $("#caption").textContent = $("#present-caption").textContent = caption(S.stages, S.stage);
    const st = S.stages;
    $("#teach-h").dataset.step = `step ${st.row} → ${st.row + 1}, t = ${st.time.toFixed(3)} s`;
  }
  if (S.mode === "teach" || boxes()["chart-a"] === "hist") for (const [div, name] of Object.entries(boxes())) if (name === "hist") drawHist(div);
  if (tell) send({ type: "stage", stage: S.stage });
}
function onStages(m) {
  if (m.gen !== S.gen && m.gen !== undefined && m.gen < S.gen) return;
  S.stages = m.stages;
  if (!m.stages) return;
  showStage(S.wantStage || 1, true);
  S.wantStage = null;
}
function teachNext() {
  if (!S.stages) return;
  if (S.stage < 3) showStage(S.stage + 1, true);
  else if (S.row < S.run.steps) { S.wantStage = 1; send({ type: "step", n: 1 }); }
}
function teachBack() {
  if (!S.stages) return;
  if (S.stage > 1) showStage(S.stage - 1, true);
  else if (S.row > 1) { S.wantStage = 3; send({ type: "seek", row: S.row - 1 }); }
}
let teachTimer = null;
function teachPlay(on) {
  clearInterval(teachTimer); teachTimer = null;
  if (on) teachTimer = setInterval(() => { if (S.row >= S.run.steps && S.stage === 3) teachPlay(false); else teachNext(); }, 1400);
  $("#t-play").textContent = on ? "Pause" : "Play";
}
function setTeachPair() {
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
function teaching() { return S.mode === "teach" || (S.mode === "present" && S.presentChart === "hist"); }
function seekContact() {
  if (!S.run) return;
  send({ type: "seek", to: "contact" });
  S.wantStage = 1;
}

// ------------------------------------------------------------------ metrics table
const TABLE = [
  ["detection_delay", "detection delay", 1e3, "ms", "Time from the true contact to confidence ≥ the detection threshold"],
  ["false_alarm", "false alarms", 100, "%", "Share of trials whose confidence reached the threshold before the true contact"],
  ["rmse_pos_pre", "RMSE before contact", 1e3, "mm", "RMS position error before the true contact"],
  ["post_confidence", "confidence in contact", 1, "", "Mean confidence while truly in contact (1 is ideal)"],
  ["off_confidence", "confidence off contact", 1, "", "Mean confidence while truly not in contact (0 is ideal)"],
  ["drops", "drops", 1, "", "Times the confidence fell below the threshold after detecting"],
];
// With the wall estimated, the map's metrics (of the wall's posterior at the current step).
const MAP_TABLE = [
  ["wall_error", "wall error", 1e3, "mm", "Distance of the wall estimate (posterior mean) from the true wall"],
  ["wall_width90", "90 % width", 1e3, "mm", "Width of the wall's 90 % interval (5–95 % quantiles)"],
  ["wall_cover90", "90 % holds truth", 100, "% trials", "Share of trials whose 90 % interval holds the true wall"],
  ["wall_converge_time", "converged", 1e3, "ms", "Time from the true contact until the 90 % interval is narrower than the converged width (Map converged width) and holds the true wall"],
];
const CONTACT_ONLY = ["detection_delay", "false_alarm", "post_confidence", "off_confidence", "drops"];
const MAP_TABLE_LOG = [ // a recorded log has no true wall: the estimate and its width
  ["wall_estimate", "wall estimate", 1e3, "mm", "The wall estimate (posterior mean)"],
  ["wall_width90", "90 % width", 1e3, "mm", "Width of the wall's 90 % interval (5–95 % quantiles)"],
];
function cell(s, scale, trials) {
  if (!s || s.mean === null || s.mean === undefined) return "–";
  const f = (v) => { const x = v * scale; return Math.abs(x) >= 100 ? x.toFixed(0) : Math.abs(x) >= 10 ? x.toFixed(1) : x.toFixed(2); };
  return trials > 1 && s.n > 1 ? `${f(s.mean)} <small>(${f(s.p10)}–${f(s.p90)})</small>` : f(s.mean);
}
function drawMetrics() {
  const m = S.metrics, t = $("#metrics");
  if (!m || !S.run) { t.innerHTML = ""; return; }
  let cols = m.has_truth ? TABLE : TABLE.filter((c) => c[0] !== "rmse_pos_pre").concat([["rmse_obs", "RMS to observations", 1e3, "mm", "RMS distance of the estimate to the observations"]]);
  if (!m.has_contact) cols = cols.filter((c) => !CONTACT_ONLY.includes(c[0])); // a log without contact flags
  const mapped = S.run.wall === "estimated";
  $("#metrics-view").hidden = !mapped;
  for (const b of $$("#metrics-view button")) b.classList.toggle("active", b.dataset.view === (mapped ? S.metricsView : "contact"));
  if (mapped && S.metricsView === "map") cols = [...(S.run.true_wall_mm !== null ? MAP_TABLE : MAP_TABLE_LOG), ...(m.has_truth ? [] : cols.filter((c) => c[0] === "rmse_obs"))];
  const first = cols.findIndex((c) => c[0].startsWith("wall_"));
  const cls = (c) => (c[0].startsWith("wall_") ? (cols[first] === c ? ' class="map first"' : ' class="map"') : "");
  let h = `<thead><tr><th scope="col">filter</th>${cols.map((c) => `<th scope="col"${cls(c)} title="${c[4]}">${c[1]}${c[3] ? ` <small>${c[3]}</small>` : ""}</th>`).join("")}</tr></thead><tbody>`;
  for (const p of S.run.pairs) {
    const r = m.table[p.name] || {};
    h += `<tr data-pair="${p.name}"><th scope="row"><svg viewBox="0 0 40 12" aria-hidden="true">${lineSvg(p.color, p.dash, 3, p.marker)}</svg> ${p.label}</th>${cols.map((c) => `<td data-metric="${c[0]}"${cls(c)}>${cell(r[c[0]], c[2], m.trials)}</td>`).join("")}</tr>`;
  }
  if (m.table.kalman && !(mapped && S.metricsView === "map")) { // the Kalman filter maps nothing
    const r = m.table.kalman;
    h += `<tr data-pair="kalman"><th scope="row">Kalman</th>${cols.map((c) => `<td data-metric="${c[0]}"${cls(c)}>${r[c[0]] ? cell(r[c[0]], c[2], m.trials) : "–"}</td>`).join("")}</tr>`;
  }
  t.innerHTML = h + "</tbody>";
  $("#metrics-note").textContent = `(steps 1–${m.row}${m.trials > 1 ? `, mean and 10–90 % over ${m.trials} trials` : ""}${m.onset_time === null ? "; no contact yet" : ""})`;
}

// ------------------------------------------------------------------ messages
function onRun(m) {
  S.prevData = S.data && S.run && S.run.pairs.length ? S.data : null;
  S.run = m; S.gen = m.gen; S.data = emptyData(m); S.onset = null; S.row = 0;
  const answer = m.seq !== null && m.seq !== undefined && m.seq >= S.seq;
  if (S.syncControls || (answer && !sendTimer)) { loadConfig(m.config, !S.syncControls); S.syncControls = false; }
  if (m.seq === null || m.seq === undefined || m.seq > S.errSeq) clearErrors();
  if (!S.follower) { S.lastConfig = m.config; sessionStorage.setItem("csf-config", JSON.stringify(m.config)); updateHash(m.config); }
  $("#unlog").hidden = m.source === "simulated";
  $("#timeline").max = String(m.steps);
  // The wall estimated: its chart and the scene's key appear (and the chart is shown when the
  // wall has just become estimated); with the wall known they go.
  const mapped = m.wall === "estimated";
  $('#more-tabs button[data-chart="map"]').hidden = !mapped;
  $(".scene-legend .map-key").hidden = !mapped;
  if (mapped && S.lastWall !== "estimated" && !S.follower) { if (S.moreChart !== "map") selectMore("map"); S.metricsView = "map"; }
  if (!mapped && S.moreChart === "map") selectMore("ess");
  S.lastWall = m.wall;
  chartQ.rebuild = true; chartQ.pending = false; chartQ.gen = m.gen; chartQ.row = 0; chartQ.steps = m.steps;
  chartQ.runAt = performance.now();
  if (m.target > 0) setTimeout(scheduleCharts, CATCHUP_WAIT_MS); // a slow catch-up still shows its progress
  else scheduleCharts();
  S.runStatus = `${m.pairs.length} filter${m.pairs.length > 1 ? "s" : ""} × ${m.particles} particles` +
    (m.trials > 1 ? ` × ${m.trials} trials` : "") +
    (m.shown_particles < m.particles ? ` (the scene shows ${m.shown_particles} per filter)` : "") + `, seed ${m.config.seed}` +
    (m.source !== "simulated" ? ` · ${m.source}` : "");
  if (!$("#status").classList.contains("bad")) status(S.runStatus);
  setTeachPair();
}
// Chart updates are coalesced: steps are copied into S.data at once, and the charts are
// redrawn at most once per animation frame — less often when a redraw is slow (a weak
// projector laptop), so the page never falls behind the stream.
const chartQ = { pending: false, rebuild: false, scheduled: false, cost: 0, last: 0, runAt: 0 };
// A change recomputes up to the playhead, sent in chunks: the charts wait for all of it (one
// redraw instead of several) unless it takes long (then they show progress).
const CATCHUP_WAIT_MS = 400;
function onSteps(m) {
  if (m.gen !== S.gen || !S.data) return;
  const p = S.pending, t0 = performance.now();
  const len = S.data.n;
  if (m.start !== len) {
    truncateData(Math.min(m.start, len));
    if (m.start !== S.data.n) return; // a gap: wait for the next full run
  }
  if (appendData(m) === false) return;
  if (p && m.gen > p.gen) {
    p.server = (m.timing || {}).compute_ms || p.server; p.recv = m.recvAt; p.timing = m.timing || p.timing;
    p.sentAt = m.sent_at; p.decode += m.decodeMs + performance.now() - t0;
  }
  chartQ.pending = true;
  if (m.onset !== null && S.onset === null) S.onset = m.onset;
  chartQ.row = m.row; chartQ.steps = m.steps; chartQ.gen = m.gen;
  S.row = m.row;
  if (chartQ.rebuild && S.run && S.data.n < S.run.target && performance.now() - chartQ.runAt < CATCHUP_WAIT_MS) return;
  // The last piece of a change the user waits for: drawn at once (the frame it lands in paints it).
  if (p && m.gen > p.gen && S.data.n >= S.run.target) { flushCharts(); return; }
  scheduleCharts();
}
function scheduleCharts() {
  if (chartQ.scheduled) return;
  chartQ.scheduled = true;
  // While playing, leave the page time to breathe after a costly redraw; a change's first
  // redraw is drawn in the next frame (the user is waiting for it).
  const wait = chartQ.rebuild ? 0 : Math.max(0, chartQ.last + Math.min(2 * chartQ.cost, 400) - performance.now());
  if (wait > 0) setTimeout(() => requestAnimationFrame(flushCharts), wait);
  else requestAnimationFrame(flushCharts);
}
function flushCharts() {
  chartQ.scheduled = false;
  S.flushes = (S.flushes || 0) + 1;
  if (!S.run || chartQ.gen !== S.gen) { chartQ.pending = false; chartQ.rebuild = false; return; }
  const t0 = performance.now();
  if (S.pending && !S.pending.flushAt && S.pending.recv) S.pending.flushAt = t0;
  if (chartQ.rebuild || chartQ.pending) { chartQ.rebuild = false; chartQ.pending = false; drawAll(); }
  clock(chartQ.row, chartQ.steps);
  chartQ.last = performance.now(); chartQ.cost = chartQ.last - t0;
  if (S.pending) S.pending.plotly += chartQ.cost;
  S.drawn = { gen: S.gen, rows: S.data.n };
  maybeLatency(S.gen);
}
// A change's latency, from the input to the first frame painted after the charts show all of
// it, and where it went: the page's debounce, the websocket up, the server (the engine built,
// its steps computed, the frame encoded), the websocket down, the page (decode, waiting for a
// frame), Plotly, and the browser's painting of that frame.
function maybeLatency(gen) {
  const p = S.pending;
  if (!p || gen <= p.gen) return;
  if (S.run && S.data.n < S.run.target) return; // the change shows when the charts hold everything up to the playhead
  const drawnAt = performance.now();
  requestAnimationFrame(() => {
    const end = performance.now(), ms = end - p.t, T = p.timing || {}, o = performance.timeOrigin;
    const recv = T.recv ? T.recv - o : p.sent, sent = p.sentAt ? p.sentAt - o : p.recv;
    S.pending = null; S.latencies.push(ms);
    S.bench.push({ at: o + p.t, total: ms, debounce: p.sent - p.t, up: Math.max(0, recv - p.sent), server: Math.max(0, sent - recv),
      build: T.built ? T.built - T.recv : 0, compute: p.server, down: Math.max(0, p.recv - sent),
      page: Math.max(0, p.flushAt - p.recv), decode: p.decode, plotly: p.plotly, paint: end - drawnAt,
      transfer: Math.max(0, p.recv - p.t - p.server) });
    $("#latency").textContent = `charts updated ${Math.round(ms)} ms after your change`;
    send({ type: "latency", ms });
  });
}
function clock(row, steps) {
  const dt = S.run ? S.run.dt : 0;
  $("#clock").textContent = `t = ${(row * dt).toFixed(3)} s · step ${row} / ${steps}`;
  const tl = $("#timeline");
  if (document.activeElement !== tl && !tl.dragging) tl.value = String(row);
}
function onState(m) {
  S.playing = m.playing; S.sceneClients = m.scene_clients; S.row = m.row; S.followers = m.followers;
  const b = $("#play");
  const label = m.playing ? "Pause" : (m.done ? "Replay" : "Play");
  if (b.dataset.label !== label) { iconLabel(b, m.playing ? "pause" : "play", label); b.dataset.label = label; }
  const sp = $("#speed"); if (Number(sp.value) !== m.speed) sp.value = String(m.speed);
  clock(m.row, m.steps);
  if (m.catching_up) status("computing the new settings…");
  else if ($("#status").textContent.startsWith("computing")) status(S.runStatus || "");
  if (S.follower) $("#conn").textContent = "● watching (read-only)";
  else if (m.followers) $("#conn").textContent = `● live · ${m.followers} watching`;
  else if (S.ws && S.ws.readyState === WebSocket.OPEN) $("#conn").textContent = "● live";
}
function onHello(m) {
  S.limits = m.limits; S.retries = 0; S.busy = null; clearInterval(S.busyTimer);
  const sp = $("#speed");
  if (!sp.options.length) {
    for (const v of m.limits.speeds) { const o = document.createElement("option"); o.value = String(v); o.textContent = v === 1 ? "1× (real time)" : `${v}×`; sp.appendChild(o); }
    sp.value = "1";
  }
  S.followToken = m.follow;
  if (m.role === "follower") {
    banner("Watching the lecturer's session (read-only).", "info");
    setTimeout(() => { if ($("#banner").textContent.startsWith("Watching")) banner(""); }, 4000);
    loadScene(`/viser/ws/${S.follow}`, true);
    return;
  }
  const newSession = S.sid !== m.session;
  S.sid = m.session; sessionStorage.setItem("csf-session", m.session);
  if (m.resumed) {
    banner("");
    if (S.connectedOnce) toast("reconnected to your session");
  } else if (m.asked) {
    // The server could not give back the session this tab had: say why, and carry the settings over.
    const why = m.reason === "held"
      ? "This tab's session is open in another tab, so this tab got a session of its own"
      : `The connection was down for longer than the server keeps a closed tab's session (${m.limits.grace_s} s), so this is a new session`;
    if (S.lastConfig) { sendConfig(S.lastConfig); banner(`${why}; your settings were restored (the playhead is back at t = 0).`, "warn"); }
    else banner(`${why}.`, "warn");
  } else {
    banner("");
    if (S.hashConfig) { sendConfig(S.hashConfig); S.hashConfig = null; }
  }
  S.connectedOnce = true;
  if (newSession) { S.syncControls = true; S.sceneSrc = null; loadScene(); }
  send({ type: "theme", dark: dark() });
  sendUi();
}
function onBusy(m) {
  // Refused for capacity: say why, and try again (a tab closes, the lecturer's tab reopens).
  S.busy = m; S.retryAt = Date.now() + 1000 * (m.retry_s || 5);
  const show = () => {
    const s = Math.max(0, Math.ceil((S.retryAt - Date.now()) / 1000));
    banner(`Not connected: ${m.message}. Trying again in ${s} s${S.retries > 1 ? ` (attempt ${S.retries})` : ""}.`, "warn");
  };
  show(); clearInterval(S.busyTimer); S.busyTimer = setInterval(show, 1000);
}
function onMessage(ev) {
  if (!S.ready) { S.queue.push(ev); return; } // the schema or Plotly.js is still loading
  let m;
  if (typeof ev.data === "string") m = JSON.parse(ev.data);
  else { const t0 = performance.now(); m = decodeFrame(ev.data); m.decodeMs = performance.now() - t0; } // a binary steps frame
  m.recvAt = ev.at;
  if (m.type === "hello" || m.type === "run") mark(m.type);
  S.messages++;
  switch (m.type) {
    case "hello": onHello(m); break;
    case "run": onRun(m); break;
    case "steps": onSteps(m); break;
    case "state": onState(m); break;
    case "metrics": if (m.gen === S.gen) { S.metrics = m; drawMetrics(); } break;
    case "stages": onStages(m); break;
    case "stage": if (S.follower && S.stages) showStage(m.stage, false); break;
    case "ui": if (S.follower) applyUi(m); break;
    case "invalid":
      if (m.seq !== undefined && m.seq !== null && m.seq < S.seq) break; // superseded by a later change
      S.errSeq = m.seq ?? S.seq;
      if (!m.applied) S.pending = null;
      showErrors(m.errors, m.applied);
      break;
    case "applied": if (m.seq === undefined || m.seq === null || m.seq >= S.seq) { S.pending = null; clearErrors(); } break;
    case "scene": S.sceneClients = m.clients.length; break;
    case "busy": onBusy(m); break;
    case "fatal": S.fatal = !m.retry; status(m.message, true); if (m.retry) banner(`${m.message}. Trying again…`, "warn"); break;
    case "error": status(m.message, true); break;
    default: break;
  }
}
function connect() {
  const proto = location.protocol === "https:" ? "wss" : "ws";
  const q = S.follower ? `follow=${encodeURIComponent(S.follow || "")}`
    : `instance=${S.instance}${S.sid ? `&session=${encodeURIComponent(S.sid)}` : ""}`;
  const ws = new WebSocket(`${proto}://${location.host}/api/live/ws?${q}`);
  ws.binaryType = "arraybuffer";
  S.ws = ws;
  const conn = $("#conn");
  ws.onopen = () => { conn.textContent = S.follower ? "● watching (read-only)" : "● live"; conn.className = "conn ok"; };
  ws.onmessage = (ev) => onMessage({ data: ev.data, at: performance.now() });
  ws.onclose = () => {
    if (S.ws !== ws) return;
    conn.className = "conn bad";
    if (S.fatal) { conn.textContent = "● closed"; return; }
    S.retries += 1;
    const wait = S.busy ? Math.max(0, S.retryAt - Date.now()) : Math.min(5000, 500 * S.retries);
    conn.textContent = S.busy ? "● waiting for room" : "● reconnecting…";
    if (!S.busy && S.retries > 2) banner("Connection lost; reconnecting to your session…", "warn");
    setTimeout(connect, wait);
  };
}
window.addEventListener("pagehide", () => { if (S.ws) { S.ws.onclose = null; S.ws.close(); } });

// ------------------------------------------------------------------ the 3-D scene (after the first chart)
function loadScene(path, force) {
  if (S.firstChart === null && !force) return;
  const target = path || (S.follower ? `/viser/ws/${S.follow}` : (S.sid ? `/viser/ws/${S.sid}` : null));
  if (!target || S.sceneSrc === target) return;
  S.sceneSrc = target;
  const proto = location.protocol === "https:" ? "wss" : "ws";
  $("#scene").src = `/viser/?websocket=${encodeURIComponent(`${proto}://${location.host}${target}`)}${dark() ? "&darkMode" : ""}`;
}

// ------------------------------------------------------------------ modes, share link, files
function setMode(mode, fromServer) {
  S.mode = mode; document.documentElement.dataset.mode = mode; document.documentElement.dataset.chart = S.presentChart;
  for (const b of $$("#modes button")) b.setAttribute("aria-pressed", String(b.dataset.mode === mode));
  const u = new URL(location.href);
  if (mode === "lab") u.searchParams.delete("mode"); else u.searchParams.set("mode", mode);
  history.replaceState(null, "", u);
  teachPlay(false);
  if (mode === "teach") setTeachPair();
  else if (teaching()) setTeachPair();
  else if (S.run && S.run.teach && !S.follower && !fromServer) send({ type: "teach", pair: null });
  if (!fromServer) sendUi();
  requestAnimationFrame(drawAll);
}
function sendUi() { if (!S.follower) send({ type: "ui", mode: S.mode, chart: S.presentChart, track_mode: S.trackMode, hidden: [...S.hidden] }); }
function applyUi(m) {
  if (m.track_mode) S.trackMode = m.track_mode;
  if (m.chart) { S.presentChart = m.chart; $("#present-chart").value = m.chart; document.documentElement.dataset.chart = m.chart; }
  if (Array.isArray(m.hidden)) S.hidden = new Set(m.hidden);
  if (m.mode && m.mode !== S.mode) setMode(m.mode, true); else drawAll();
}
function b64url(text) { return btoa(unescape(encodeURIComponent(text))).replace(/\+/g, "-").replace(/\//g, "_").replace(/=+$/, ""); }
function unb64url(s) { return decodeURIComponent(escape(atob(s.replace(/-/g, "+").replace(/_/g, "/")))); }
function compactConfig(cfg) {
  // Only what differs from the preset: a short link.
  const base = { ...Object.fromEntries(S.schema.params.map((s) => [s.name, s.default])), ...(S.schema.presets[cfg.preset] || {}).params };
  const params = Object.fromEntries(Object.entries(cfg.params).filter(([k, v]) => base[k] !== v));
  const out = { preset: cfg.preset, filters: cfg.filters, models: cfg.models, seed: cfg.seed, trials: cfg.trials, params };
  if (cfg.wall && cfg.wall !== "known") out.wall = cfg.wall;
  return out;
}
// The address follows the settings a moment after they settle: history.replaceState costs a
// good part of a frame in Chromium, too much to pay in the middle of a change's redraw.
let hashTimer = null;
function updateHash(cfg, now) {
  if (!S.schema) return;
  clearTimeout(hashTimer);
  const write = () => {
    const url = `${location.pathname}${location.search}#cfg=${b64url(JSON.stringify(compactConfig(cfg)))}`;
    if (url !== location.pathname + location.search + location.hash) history.replaceState(null, "", url);
  };
  if (now) write(); else hashTimer = setTimeout(write, 250);
}
function readHash() {
  const m = /#cfg=([A-Za-z0-9_-]+)/.exec(location.hash);
  if (!m) return null;
  try { return JSON.parse(unb64url(m[1])); } catch (e) { toast("the link's settings could not be read"); return null; }
}
async function copyText(text, what) {
  S.copied = text;
  try { await navigator.clipboard.writeText(text); toast(`${what} copied`); }
  catch (err) { $("#copy-text").value = text; $("#copy-title").textContent = `Copy the ${what} (Ctrl+C):`; $("#copy-dialog").showModal(); $("#copy-text").select(); }
}
function pageKeys(doc) {
  const cfg = doc && typeof doc === "object" && doc.config && doc.csfilter_version ? doc.config : doc; // a result file holds its config
  if (!cfg || typeof cfg !== "object" || Array.isArray(cfg)) throw new Error("the file holds no config object");
  const out = {};
  for (const [k, v] of Object.entries(cfg)) if (!["kalman", "traces"].includes(k)) out[k] = v;
  return out;
}
function selectMore(chart) {
  S.moreChart = chart;
  for (const o of $$("#more-tabs button")) { const on = o.dataset.chart === chart; o.classList.toggle("active", on); o.setAttribute("aria-selected", String(on)); }
}
function closeMenu() { $("#file-menu").open = false; }
function wire() {
  for (const b of $$("button[data-icon]")) iconLabel(b, b.dataset.icon, b.textContent.trim());
  iconLabel($("#file-menu summary"), "download", "File");
  $("#play").addEventListener("click", () => send({ type: S.playing ? "pause" : "play" }));
  $("#step").addEventListener("click", () => send({ type: "step", n: 1 }));
  $("#to-end").addEventListener("click", () => send({ type: "end" }));
  $("#reset").addEventListener("click", () => send({ type: "reset" }));
  $("#speed").addEventListener("change", () => send({ type: "speed", value: Number($("#speed").value) }));
  const tl = $("#timeline");
  let seekTimer = null;
  tl.addEventListener("input", () => {
    tl.dragging = true;
    clearTimeout(seekTimer);
    seekTimer = setTimeout(() => { S.wantStage = 1; send({ type: "seek", row: Math.max(S.mode === "teach" ? 1 : 0, Number(tl.value)) }); }, 40);
  });
  tl.addEventListener("change", () => { tl.dragging = false; });
  for (const b of $$("#views button")) {
    b.addEventListener("click", () => {
      for (const o of $$("#views button")) o.classList.toggle("active", o === b);
      send({ type: "camera", view: b.dataset.view });
    });
  }
  for (const b of $$("#track-mode button")) {
    b.addEventListener("click", () => {
      S.trackMode = b.dataset.mode;
      for (const o of $$("#track-mode button")) o.classList.toggle("active", o === b);
      $("#track-unit").textContent = S.trackMode === "position" ? "(position, mm)" : "(estimate − truth, mm)";
      sendUi(); drawAll();
    });
  }
  for (const b of $$("#more-tabs button")) b.addEventListener("click", () => { selectMore(b.dataset.chart); drawAll(); });
  for (const b of $$("#metrics-view button")) b.addEventListener("click", () => { S.metricsView = b.dataset.view; drawMetrics(); });
  $("#present-chart").addEventListener("change", () => {
    S.presentChart = $("#present-chart").value; document.documentElement.dataset.chart = S.presentChart;
    if (teaching()) setTeachPair();
    else if (S.run && S.run.teach) send({ type: "teach", pair: null });
    sendUi(); drawAll();
  });
  for (const b of $$("#modes button")) b.addEventListener("click", () => setMode(b.dataset.mode));
  $("#legend").addEventListener("click", (e) => {
    const it = e.target.closest(".item"); if (!it) return;
    clearTimeout(S.legendTimer);
    if (e.detail >= 2) { toggleKey(it.dataset.key, true); return; }
    S.legendTimer = setTimeout(() => toggleKey(it.dataset.key, false), 220);
  });
  $("#ghost").addEventListener("click", () => {
    if (!S.run || !S.data) return;
    const n = S.data.n, copy = (o) => Object.fromEntries(Object.entries(o).map(([k, v]) => [k, v.slice(0, n)]));
    const p = S.run.config.params;
    S.ghost = { run: S.run, data: { time: S.data.time.slice(), conf: copy(S.data.conf), x: copy(S.data.x) },
      label: `σ_ε ${p.input_noise} N, K ${Number(p.stiffness.toPrecision(3))}, seed ${S.run.config.seed}` };
    $("#clear-ghost").hidden = false; toast("kept as ghost: change a setting to compare"); drawAll();
  });
  $("#clear-ghost").addEventListener("click", () => { S.ghost = null; $("#clear-ghost").hidden = true; S.hidden.delete("ghost"); drawAll(); });
  $("#teach-pair").addEventListener("change", () => { S.teachPair = $("#teach-pair").value; send({ type: "teach", pair: S.teachPair }); });
  for (const b of $$("#stages button")) b.addEventListener("click", () => showStage(Number(b.dataset.stage), true));
  $("#t-next").addEventListener("click", teachNext);
  $("#t-back").addEventListener("click", teachBack);
  $("#t-play").addEventListener("click", () => teachPlay(!teachTimer));
  $("#t-home").addEventListener("click", () => { S.wantStage = 1; send({ type: "seek", row: 1 }); });
  $("#t-end").addEventListener("click", () => { S.wantStage = 1; send({ type: "seek", row: S.run ? S.run.steps : 1 }); });
  $("#t-contact").addEventListener("click", seekContact);
  document.addEventListener("keydown", (e) => {
    if (e.target.closest && e.target.closest("input, select, textarea, dialog")) return;
    if (e.ctrlKey || e.metaKey || e.altKey) return;
    const teach = teaching();
    if (e.code === "Space") { e.preventDefault(); if (teach) teachPlay(!teachTimer); else $("#play").click(); }
    else if (e.code === "ArrowRight") { e.preventDefault(); if (teach) teachNext(); else $("#step").click(); }
    else if (e.code === "ArrowLeft") { e.preventDefault(); if (teach) teachBack(); else send({ type: "seek", row: Math.max(0, S.row - 1) }); }
    else if (e.code === "Home") { e.preventDefault(); S.wantStage = 1; send({ type: "seek", row: teach ? 1 : 0 }); }
    else if (e.code === "End") { e.preventDefault(); S.wantStage = 1; send({ type: "seek", row: S.run ? S.run.steps : 0 }); }
    else if (e.key === "c" || e.key === "C") { e.preventDefault(); seekContact(); }
  });
  $("#theme").addEventListener("click", () => {
    const t = dark() ? "light" : "dark";
    document.documentElement.dataset.theme = t; localStorage.setItem("csf-theme", t);
    drawAll(); send({ type: "theme", dark: t === "dark" });
  });
  const font = (d) => {
    const s = Math.min(28, Math.max(12, fontPx() + d));
    document.documentElement.style.fontSize = s + "px"; localStorage.setItem("csf-font", String(s));
    requestAnimationFrame(drawAll);
  };
  $("#font-up").addEventListener("click", () => font(2));
  $("#font-down").addEventListener("click", () => font(-2));
  const download = (url, what) => {
    const a = document.createElement("a");
    a.href = url; a.download = ""; document.body.appendChild(a); a.click(); a.remove();
    toast(what);
  };
  const sid = () => S.sid;
  $("#download-config").addEventListener("click", () => {
    closeMenu();
    if (sid()) download(`/api/live/sessions/${sid()}/config?download=true`, "config downloaded: csfilter run config.json reruns it");
    else if (S.run) { // a viewer has no session of its own: the config it is shown
      const url = URL.createObjectURL(new Blob([JSON.stringify(S.run.config, null, 2)], { type: "application/json" }));
      download(url, "config downloaded: csfilter run config.json reruns it"); setTimeout(() => URL.revokeObjectURL(url), 5000);
    }
  });
  $("#export-json").addEventListener("click", () => { closeMenu(); if (sid()) download(`/api/live/sessions/${sid()}/result.json`, "computing the run and downloading the result…"); });
  $("#export-csv").addEventListener("click", () => { closeMenu(); if (sid()) download(`/api/live/sessions/${sid()}/result.csv`, "computing the run and downloading the traces…"); });
  $("#copy-config").addEventListener("click", async () => {
    closeMenu();
    if (!S.run) return;
    await copyText(JSON.stringify(S.run.config, null, 2), "config (csfilter run config.json, POST /api/runs)");
  });
  $("#share").addEventListener("click", () => { closeMenu(); if (S.run) { updateHash(S.run.config, true); copyText(location.href, "share link"); } });
  $("#follow-link").addEventListener("click", () => {
    closeMenu();
    if (S.followToken) copyText(`${location.origin}/?follow=${S.followToken}`, "follow link (read-only, for a class)");
  });
  $("#load-config").addEventListener("click", () => { closeMenu(); $("#config-file").click(); });
  $("#config-file").addEventListener("change", async () => {
    const f = $("#config-file").files[0]; $("#config-file").value = "";
    if (!f) return;
    try {
      const cfg = pageKeys(JSON.parse(await f.text()));
      sendConfig(cfg); toast(`loaded ${f.name}`);
    } catch (e) { status(`${f.name}: not a config (${e.message}); expected the JSON that “Download config” or csfilter run writes`, true); }
  });
  $("#upload-log").addEventListener("click", () => { closeMenu(); $("#log-file").click(); });
  $("#log-file").addEventListener("change", async () => {
    const f = $("#log-file").files[0]; $("#log-file").value = "";
    if (!f || !S.sid) return;
    status(`uploading ${f.name}…`);
    const r = await fetch(`/api/live/sessions/${S.sid}/log?name=${encodeURIComponent(f.name)}`, { method: "POST", headers: { "Content-Type": "text/csv" }, body: f });
    const doc = await r.json().catch(() => ({}));
    if (r.ok) {
      // A log gives no wall: as csfilter run --log, it is estimated unless the page set one.
      toast(`running on ${f.name}: ${doc.steps} steps of ${Number(doc.dt.toPrecision(6))} s${doc.note ? `; ${doc.note}` : ""}`, doc.note ? 8000 : 3200);
      status(`log ${f.name}`);
    }
    else {
      const d = Array.isArray(doc.detail) ? doc.detail[0] : { msg: doc.detail || r.statusText };
      S.logError = d.msg; status(`${f.name} was not loaded: ${d.msg}`, true);
    }
  });
  $("#unlog").addEventListener("click", () => { closeMenu(); send({ type: "unlog" }); });
  document.addEventListener("click", (e) => { if (!e.target.closest("#file-menu")) closeMenu(); });
}

function watchSizes() {
  // Plotly's "responsive" follows the window only; panels also change size with the text
  // size, the mode and the legend's height, so each chart follows its own box.
  const ro = new ResizeObserver((entries) => {
    for (const e of entries) {
      const el = e.target;
      if (!el.offsetParent) continue;
      if (!drawable(el)) { if (el.data) { Plotly.purge(el); delete built[el.id]; } continue; } // redrawn when it grows
      if (el.data) Plotly.Plots.resize(el);
      else { const name = boxes()[el.id]; if (name && S.run && S.data) buildChart(el.id, name); } // it was too small to draw
    }
  });
  for (const id of ["chart-a", "chart-track", "chart-more", "chart-hist"]) ro.observe(document.getElementById(id));
}

async function main() {
  mark("start");
  wire();
  setMode(S.mode, true);
  if (S.follower) { for (const el of $$(".owner-only input, .owner-only select, .owner-only button")) el.disabled = true; }
  S.hashConfig = readHash();
  const schema = fetch("/api/schema").then((r) => r.json());
  connect(); // the session starts on the server while the page loads Plotly.js
  try { buildControls(await schema); } catch (e) { status(`could not load the parameter schema: ${e}`, true); return; }
  mark("schema");
  await plotlyReady;
  mark("plotly");
  if (!window.Plotly) { status("could not load Plotly.js (/vendor/plotly.min.js)", true); return; }
  watchSizes();
  S.ready = true;
  for (const ev of S.queue.splice(0)) onMessage(ev);
}
main();
