/* The controls: generated from the schema, the page's config, errors, modes, share links, files, keys. */
import { $, $$, b64url, dark, fmt, fontPx, iconLabel, status, toast, unb64url } from "./util.js";
import { drawAll, drawMetrics, lineSvg, seekContact, setTeachPair, showStage, teachBack, teachNext, teachPlay, teachPlaying, teaching } from "./charts.js";
import { send } from "./socket.js";

let S; // the page's state (state.js), handed over by app.js
export function init(state) { S = state; }

// The main controls are the parameters the schema features (each declared so in csfilter/params.py),
// the others sit under "More parameters".
// The map's parameters: shown (beside the wall toggle) only when the wall is estimated.
const MAP_GROUP = "Wall estimation (map)";
const MAP_EXTRA = ["map_converge_width"];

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
      S.values[s.name] = v; num.value = fmt(v, s); showConv(div, s); if (isMapParam(s)) showMapControls(); changed();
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
      S.values[s.name] = v; rng.value = toSlider(v, viewRange(s)); showConv(div, s); if (isMapParam(s)) showMapControls(); changed();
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
export function buildControls(schema) {
  S.schema = schema;
  for (const s of schema.params) { S.specs[s.name] = s; S.values[s.name] = s.default; }
  const main = $("#main-params");
  for (const s of schema.params) if (s.featured) buildParam(s, main);
  const more = $("#more-params"), map = $("#map-params");
  for (const f of builtRunFields()) buildRunField(f, f.featured ? main : more);
  let group = null;
  for (const s of schema.params) {
    if (s.featured) continue;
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
// The run config's fields the page has no control of its own for (csfilter/runconfig.py declares
// how each is shown): a number box, a checkbox or a list, built from the declaration.
function builtRunFields() {
  return ((S.schema && S.schema.run) || []).filter((f) => ["number", "checkbox", "select"].includes(f.control));
}
function buildRunField(f, parent) {
  S.runValues[f.name] = f.default;
  const div = document.createElement("div");
  div.className = "param run-field"; div.dataset.run = f.name;
  const id = `run-${f.name}`;
  const input = f.control === "select" ? `<select id="${id}"></select>`
    : f.control === "checkbox" ? `<input id="${id}" type="checkbox">`
      : `<input id="${id}" type="number" step="1"${f.lo != null ? ` min="${f.lo}"` : ""}${f.hi != null ? ` max="${f.hi}"` : ""}>`;
  div.innerHTML = `<div class="head"><label class="label" for="${id}"></label> ${input}</div><div class="help"></div><div class="error" role="alert"></div>`;
  const el = div.querySelector(`#${id}`);
  if (f.control === "select") for (const c of f.choices) { const o = document.createElement("option"); o.value = c; o.textContent = c; el.appendChild(o); }
  const read = () => (f.control === "checkbox" ? el.checked : f.control === "number" ? Number(el.value) : el.value);
  el.addEventListener("change", () => { S.runValues[f.name] = read(); changed(); });
  div.querySelector(".label").textContent = f.label;
  div.querySelector(".label").title = f.description;
  div.querySelector(".help").textContent = f.description;
  parent.appendChild(div);
  setRunField(f.name, f.default);
}
function setRunField(name, v) {
  const el = document.getElementById(`run-${name}`);
  S.runValues[name] = v;
  if (!el) return;
  if (el.type === "checkbox") el.checked = Boolean(v); else el.value = String(v);
}
// The parameters the chosen contact models do not use: the filters' compliant model's (K, C) when
// every filter is rigid. Shown dimmed, with a note; a refused value of one is not named in the status.
const COMPLIANT_GROUP = "Filter contact model";
function unusedParams() {
  const rigid = (($("#models input:checked") || {}).value || "rigid") === "rigid";
  return new Set(rigid && S.schema ? S.schema.params.filter((p) => p.group === COMPLIANT_GROUP).map((p) => p.name) : []);
}
function showUnused() {
  const idle = unusedParams();
  for (const d of $$(".param[data-param]")) {
    const off = idle.has(d.dataset.param);
    const label = d.querySelector(".label");
    d.classList.toggle("unused", off);
    if (off) label.dataset.note = "not used by the rigid model"; else delete label.dataset.note;
  }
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
  for (const q of ["wall", "stiffness", "damping", "ft_bias"]) {
    // the wall's and the F/T bias's priors for either model, K's and C's for the compliant one
    const always = q === "wall" || q === "ft_bias", kind = v[`${q}_prior`], used = always || compliant;
    if (!always) show(`${q}_prior`, used);
    const soft = kind === "soft-uniform";
    show(`${q}_prior_mean`, used && kind === "normal"); show(`${q}_prior_std`, used && (kind === "normal" || soft));
    show(`${q}_prior_lo`, used && (kind === "uniform" || soft)); show(`${q}_prior_hi`, used && (kind === "uniform" || soft));
  }
  show("map_discount", v.map_method !== "naive");
  const walks = v.wall_motion === "random_walk" || v.wall_motion === "auto", jumps = v.wall_motion === "per_phase" || v.wall_motion === "auto";
  show("wall_walk_std", walks); show("wall_walk_sizes", v.wall_motion === "auto");
  show("wall_jump", jumps); show("wall_jump_std", jumps && v.wall_jump === "normal");
  const jump = v.wall_jump === "prior" ? "a new draw of its prior" : `${v.wall_jump_std} m`;
  const motion = { random_walk: `moving (walk ${v.wall_walk_std} m/√s)`, per_phase: `re-found at each contact phase (jump ${jump})`,
    auto: `static, moving (walk ${v.wall_walk_std} m/√s, ${v.wall_walk_sizes} sizes) or re-found at each contact phase (jump ${jump}), chosen by the evidence` }[v.wall_motion];
  const line = $("#map-prior-line");
  if (line) line.textContent = `wall prior: ${priorText(v)}` + (motion ? `; wall ${motion}` : "");
  showUnused();
}
// The wall prior in words, as the CLI prints it (csfilter.scenario.describe_wall_prior).
export function priorText(v) {
  const mm = (x) => Number((1e3 * x).toPrecision(6));
  if (v.wall_prior === "normal") return `normal, mean ${mm(v.wall_prior_mean)} mm, std ${mm(v.wall_prior_std)} mm`;
  const span = `[${mm(v.wall_prior_lo)}, ${mm(v.wall_prior_hi)}] mm`;
  if (v.wall_prior === "uniform") return `uniform over ${span}`;
  return `soft-uniform: flat over ${span}, normal tails of std ${mm(v.wall_prior_std)} mm beyond`;
}
// Put a config into the controls; fields the server refused keep what the user typed.
export function loadConfig(cfg, keepInvalid) {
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
  for (const f of builtRunFields()) if (!skip.has(f.name) && f.name in cfg) setRunField(f.name, cfg[f.name]);
  for (const [k, v] of Object.entries(cfg.params)) if (!skip.has(`params.${k}`)) setControl(k, v);
  refreshRanges();
  showMapControls();
}
function pageConfig() {
  const filters = $$("#filters input:checked").map((c) => c.value);
  const m = ($("#models input:checked") || {}).value || "rigid";
  // The baseline detectors have no control of their own: a change keeps the run's (a loaded config's choice).
  const keep = S.run ? { baselines: S.run.config.baselines, baseline_params: S.run.config.baseline_params } : {};
  return { preset: S.preset, params: { ...S.values }, filters, models: m === "both" ? ["rigid", "compliant"] : [m], seed: S.seed, trials: S.trials, wall: wallMode(), ...S.runValues, ...keep };
}
// A change goes to the server at once (after the handler that made it: one message for all it
// set); a burst (a dragged slider) sends at most one value per THROTTLE_MS, the last one last.
// The server computes only the newest of what has queued up.
const THROTTLE_MS = 12;
let sendTimer = null, lastSend = -1e9; // a change waiting to be sent (timeout or microtask), and when the last went
// A change is on its way to the server (queued, not yet sent): a run's config does not overwrite it.
export function changeQueued() { return sendTimer !== null; }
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
export function sendConfig(cfg) {
  S.seq += 1;
  send({ type: "config", seq: S.seq, config: cfg });
}

// ------------------------------------------------------------------ errors next to controls
function errorSlot(path) {
  let m = /^params\.(\w+)/.exec(path);
  if (m) { const d = document.querySelector(`.param[data-param="${m[1]}"]`); if (d && !d.hidden && !d.closest("[hidden]")) return [d.querySelector(".error"), d]; }
  m = /^(\w+)/.exec(path);
  if (m) { const d = document.querySelector(`.run-field[data-run="${m[1]}"]`); if (d) return [d.querySelector(".error"), d]; }
  m = /^(filters|models|wall)/.exec(path);
  if (m) return [document.querySelector(`[data-error-for="${m[1]}"]`), null];
  return [document.querySelector('[data-error-for="other"]'), null];
}
function setError(name, msg) {
  const [slot, div] = errorSlot(`params.${name}`);
  slot.textContent = msg; if (div) div.classList.add("invalid");
  S.errors[`params.${name}`] = msg;
}
export function clearErrors() {
  for (const e of $$(".error")) e.textContent = "";
  for (const d of $$(".param.invalid")) d.classList.remove("invalid");
  S.errors = {};
  if ($("#status").classList.contains("bad")) status(S.runStatus || "");
}
export function showErrors(errors, applied) {
  clearErrors();
  for (const { path, message } of errors) {
    const [slot, div] = errorSlot(path);
    slot.textContent = slot.textContent ? `${slot.textContent} ${message}` : message;
    if (div) { div.classList.add("invalid"); if (div.closest("details")) div.closest("details").open = true; }
    S.errors[path] = message;
  }
  // A refused value of a parameter the chosen models do not use (K and C with the filters rigid)
  // changes nothing the charts show: its message stays by its control, the status does not name it.
  const idle = unusedParams();
  const names = errors.filter(({ path }) => !idle.has(path.replace(/^params\./, ""))).map(({ path }) => {
    const m = /^params\.(\w+)/.exec(path);
    return m && S.specs[m[1]] ? S.specs[m[1]].label : path;
  });
  const what = [...new Set(names)].join(", ");
  if (!what) { status(S.runStatus || ""); return; }
  status(applied ? `Not applied: ${what} (see the message by the control); your other changes are applied.`
    : `Not applied: ${what} — see the message by the control; the charts still show the last valid settings.`, true);
}

// ------------------------------------------------------------------ modes, share link, files
export function setMode(mode, fromServer) {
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
export function sendUi() { if (!S.follower) send({ type: "ui", mode: S.mode, chart: S.presentChart, track_mode: S.trackMode, hidden: [...S.hidden], lesson: S.lesson }); }
export function applyUi(m) {
  if (m.track_mode) S.trackMode = m.track_mode;
  if (m.chart) { S.presentChart = m.chart; $("#present-chart").value = m.chart; document.documentElement.dataset.chart = m.chart; }
  if (Array.isArray(m.hidden)) S.hidden = new Set(m.hidden);
  if (m.mode && m.mode !== S.mode) setMode(m.mode, true); else drawAll();
}
function compactConfig(cfg) {
  // Only what differs from the preset: a short link.
  const base = { ...Object.fromEntries(S.schema.params.map((s) => [s.name, s.default])), ...(S.schema.presets[cfg.preset] || {}).params };
  const params = Object.fromEntries(Object.entries(cfg.params).filter(([k, v]) => base[k] !== v));
  const out = { preset: cfg.preset, filters: cfg.filters, models: cfg.models, seed: cfg.seed, trials: cfg.trials, params };
  if (cfg.wall && cfg.wall !== "known") out.wall = cfg.wall;
  for (const f of builtRunFields()) if (f.name in cfg && cfg[f.name] !== f.default) out[f.name] = cfg[f.name];
  // The detectors run and their knobs fixed by hand (no control of their own: a loaded config's choice).
  for (const f of S.schema.run || []) {
    if (["baselines", "baseline_params"].includes(f.name) && f.name in cfg && JSON.stringify(cfg[f.name]) !== JSON.stringify(f.default)) out[f.name] = cfg[f.name];
  }
  return out;
}
// Whether the baselines are shown is in the address (?baselines=hidden), so a share link carries it too.
function baselinesInUrl() {
  const u = new URL(location.href);
  if (S.hidden.has("baselines")) u.searchParams.set("baselines", "hidden"); else u.searchParams.delete("baselines");
  if (u.href !== location.href) history.replaceState(null, "", u);
}
// The address follows the settings a moment after they settle: history.replaceState costs a
// good part of a frame in Chromium, too much to pay in the middle of a change's redraw.
let hashTimer = null;
export function updateHash(cfg, now) {
  if (!S.schema) return;
  clearTimeout(hashTimer);
  const write = () => {
    const url = `${location.pathname}${location.search}#cfg=${b64url(JSON.stringify(compactConfig(cfg)))}`;
    if (url !== location.pathname + location.search + location.hash) history.replaceState(null, "", url);
  };
  if (now) write(); else hashTimer = setTimeout(write, 250);
}
export function readHash() {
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
export function selectMore(chart) {
  S.moreChart = chart;
  for (const o of $$("#more-tabs button")) { const on = o.dataset.chart === chart; o.classList.toggle("active", on); o.setAttribute("aria-selected", String(on)); }
}
// A legend item clicked: its traces hidden or shown; double-clicked: only its traces shown (or,
// when they already are alone, all again).
function toggleKey(key, only) {
  if (only) {
    const keys = $$("#legend .item").map((b) => b.dataset.key);
    const alone = keys.every((k) => (k === key) !== S.hidden.has(k));
    S.hidden = alone ? new Set() : new Set(keys.filter((k) => k !== key));
  } else if (S.hidden.has(key)) S.hidden.delete(key); else S.hidden.add(key);
  sendUi();
  drawAll();
}
function closeMenu() { $("#file-menu").open = false; }
export function wire() {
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
  // The Baselines checkbox (the lab's and Present mode's); a link with ?baselines=hidden starts with it off.
  if (new URLSearchParams(location.search).get("baselines") === "hidden" && !S.follower) S.hidden.add("baselines");
  $("#show-baselines").checked = !S.hidden.has("baselines");
  $("#show-baselines").addEventListener("change", () => {
    if ($("#show-baselines").checked) S.hidden.delete("baselines"); else S.hidden.add("baselines");
    baselinesInUrl(); sendUi(); drawAll(); drawMetrics();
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
  $("#t-play").addEventListener("click", () => teachPlay(!teachPlaying()));
  $("#t-home").addEventListener("click", () => { S.wantStage = 1; send({ type: "seek", row: 1 }); });
  $("#t-end").addEventListener("click", () => { S.wantStage = 1; send({ type: "seek", row: S.run ? S.run.steps : 1 }); });
  $("#t-contact").addEventListener("click", seekContact);
  document.addEventListener("keydown", (e) => {
    if (e.target.closest && e.target.closest("input, select, textarea, dialog")) return;
    if (e.ctrlKey || e.metaKey || e.altKey) return;
    const teach = teaching();
    if (e.code === "Space") { e.preventDefault(); if (teach) teachPlay(!teachPlaying()); else $("#play").click(); }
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
  const token = () => `token=${encodeURIComponent(S.control || "")}`; // a download link cannot send a header
  $("#download-config").addEventListener("click", () => {
    closeMenu();
    if (sid()) download(`/api/live/sessions/${sid()}/config?download=true&${token()}`, "config downloaded: csfilter run config.json reruns it");
    else if (S.run) { // a viewer has no session of its own: the config it is shown
      const url = URL.createObjectURL(new Blob([JSON.stringify(S.run.config, null, 2)], { type: "application/json" }));
      download(url, "config downloaded: csfilter run config.json reruns it"); setTimeout(() => URL.revokeObjectURL(url), 5000);
    }
  });
  $("#export-json").addEventListener("click", () => { closeMenu(); if (sid()) download(`/api/live/sessions/${sid()}/result.json?${token()}`, "computing the run and downloading the result…"); });
  $("#export-csv").addEventListener("click", () => { closeMenu(); if (sid()) download(`/api/live/sessions/${sid()}/result.csv?${token()}`, "computing the run and downloading the traces…"); });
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
    const r = await fetch(`/api/live/sessions/${S.sid}/log?name=${encodeURIComponent(f.name)}`, { method: "POST", headers: { "Content-Type": "text/csv", "X-Owner-Token": S.control || "" }, body: f });
    const doc = await r.json().catch(() => ({}));
    if (r.ok) {
      // A log gives no wall: as csfilter run --log, it is estimated unless the page set one.
      toast(`running on ${f.name}: ${doc.steps} steps of ${Number(doc.dt.toPrecision(6))} s${doc.note ? `; ${doc.note}` : ""}`, doc.note ? 8000 : 3200);
      // The log's run (over the websocket) may come before this answer: its status, which names
      // the log and the wall prior, then stays; else this one holds until the run replaces it.
      if ($("#status").textContent === `uploading ${f.name}…`) status(`log ${f.name}: starting its run…`);
    }
    else {
      const d = Array.isArray(doc.detail) ? doc.detail[0] : { msg: doc.detail || r.statusText };
      status(`${f.name} was not loaded: ${d.msg}`, true);
    }
  });
  $("#unlog").addEventListener("click", () => { closeMenu(); send({ type: "unlog" }); });
  document.addEventListener("click", (e) => { if (!e.target.closest("#file-menu")) closeMenu(); });
}
