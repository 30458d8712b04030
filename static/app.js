/* csfilter live dashboard.
 *
 * Controls are generated from GET /api/schema. One WebSocket (/api/live/ws) per tab carries
 * commands to the server (config, play, pause, step, reset, end, speed, camera, theme) and
 * per-step data back ("run" announces a new run — the charts are rebuilt empty with
 * Plotly.react — then "steps" messages are appended with Plotly.extendTraces). The 3-D scene is
 * viser's client in an iframe whose websocket goes to /viser/ws/<session id>, so the server
 * draws this tab's scene into this tab's viser client only.
 */
"use strict";
(function () {
  const $ = (sel) => document.querySelector(sel);
  const MAIN_PARAMS = ["input_noise", "state_noise_pos", "state_noise_vel", "obs_noise",
    "ft_bias", "ft_noise", "stiffness", "damping", "particles"];
  const PLOT_CONFIG = { displaylogo: false, responsive: true, modeBarButtonsToRemove: ["lasso2d", "select2d"] };

  // Inline icons (no icon font, no emoji: the page must look the same on any machine, offline).
  const ICONS = {
    play: "M4 2l10 6-10 6z",
    pause: "M3 2h4v12H3zM9 2h4v12H9z",
    step: "M2 2l8 6-8 6zM11 2h2.5v12H11z",
    end: "M1 2l6 6-6 6zM7 2l6 6-6 6zM13 2h2v12h-2z",
    reset: "M8 2.2V0L3.6 3.2 8 6.4V4.2a4.8 4.8 0 1 1-4.6 6.3l-1.9.6A6.8 6.8 0 1 0 8 2.2z",
    download: "M7 1h2v7.2l2.6-2.6L13 7l-5 5-5-5 1.4-1.4L7 8.2zM2 13h12v2H2z",
    copy: "M5 1h9v10H5zm1.6 1.6v6.8h5.8V2.6zM2 4h1.6v9.4H10V15H2z",
    theme: "M8 1a7 7 0 1 0 0 14A7 7 0 0 0 8 1zm0 1.8v10.4A5.2 5.2 0 0 1 8 2.8z",
    dice: "M3 1h10a2 2 0 0 1 2 2v10a2 2 0 0 1-2 2H3a2 2 0 0 1-2-2V3a2 2 0 0 1 2-2zm1.5 2a1.5 1.5 0 1 0 0 3 1.5 1.5 0 0 0 0-3zm7 7a1.5 1.5 0 1 0 0 3 1.5 1.5 0 0 0 0-3zM8 6.5a1.5 1.5 0 1 0 0 3 1.5 1.5 0 0 0 0-3z",
  };
  function iconLabel(btn, icon, label) {
    btn.innerHTML = `<svg class="ic" viewBox="0 0 16 16" aria-hidden="true"><path d="${ICONS[icon]}"/></svg><span></span>`;
    btn.querySelector("span").textContent = label;
  }

  const S = {
    schema: null, specs: {}, values: {}, preset: "virtual", seed: 0,
    sid: sessionStorage.getItem("csf-session"), ws: null, fatal: false, gen: -1, run: null, data: null,
    onset: null, limits: null, playing: false, trackMode: "position", syncControls: true,
    lastInputT: 0, pending: null, latencies: [], errors: {}, messages: 0, sceneClients: 0, drawn: { gen: -1, rows: 0 },
  };
  window.csf = S; // state, for tests and the curious

  // ------------------------------------------------------------------ helpers
  function css(name) { return getComputedStyle(document.documentElement).getPropertyValue(name).trim(); }
  function dark() { return document.documentElement.dataset.theme === "dark"; }
  function fontPx() { return parseFloat(getComputedStyle(document.documentElement).fontSize) || 18; }
  function fmt(v, spec) {
    if (v === null || v === undefined || Number.isNaN(v)) return "";
    if (spec && spec.kind === "int") return String(Math.round(v));
    if (v === 0) return "0";
    return String(Number(Number(v).toPrecision(4)));
  }
  function toast(text) {
    const t = $("#toast"); t.textContent = text; t.classList.add("show");
    clearTimeout(toast.timer); toast.timer = setTimeout(() => t.classList.remove("show"), 2600);
  }
  function send(msg) {
    if (S.ws && S.ws.readyState === WebSocket.OPEN) { S.ws.send(JSON.stringify(msg)); return true; }
    return false;
  }
  function pairColor(p) { return p.color; }
  function inkColor() { return dark() ? "#eceef3" : "#15171c"; }

  // ------------------------------------------------------------------ slider ranges from the schema
  // The schema gives the allowed range; a slider shows a useful part of it around the default
  // (the number box takes any value, and out-of-range values are reported, not clamped).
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
    if (s.name === "particles" && S.limits) hi = Math.min(hi, S.limits.max_particles);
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
    if (s.kind === "int") return Math.max(Math.round(v), s.lo ?? -Infinity);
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
    const unit = s.unit ? s.unit : "";
    if (s.kind === "choice") {
      div.innerHTML = `<div class="head"><label class="label" for="p-${s.name}" title=""></label></div>
        <select id="p-${s.name}"></select><div class="help"></div><div class="error"></div>`;
      const sel = div.querySelector("select");
      for (const c of s.choices) { const o = document.createElement("option"); o.value = c; o.textContent = c; sel.appendChild(o); }
      sel.addEventListener("change", () => { S.values[s.name] = sel.value; changed(); });
    } else {
      div.innerHTML = `<div class="head"><label class="label" for="p-${s.name}"></label>
          <span class="value"><input id="p-${s.name}" type="number" step="any"><span class="unit"></span></span></div>
        <input type="range" min="0" max="${SLIDER_N}" step="1">
        <div class="help"><span class="conv"></span> <span class="text"></span></div><div class="error"></div>`;
      const num = div.querySelector("input[type=number]");
      const rng = div.querySelector("input[type=range]");
      rng.setAttribute("aria-label", s.label);
      rng.addEventListener("input", () => {
        const v = fromSlider(Number(rng.value), viewRange(s), s);
        S.values[s.name] = v; num.value = fmt(v, s); showConv(div, s); changed();
      });
      num.addEventListener("change", () => {
        const v = Number(num.value);
        if (num.value.trim() === "" || !Number.isFinite(v)) { setError(s.name, `“${num.value}” is not a number`); return; }
        S.values[s.name] = v; rng.value = toSlider(v, viewRange(s)); showConv(div, s); changed();
      });
      div.querySelector(".unit").textContent = unit;
    }
    div.querySelector(".label").textContent = s.label;
    div.querySelector(".label").title = s.help;
    const help = div.querySelector(".help .text") || div.querySelector(".help");
    help.textContent = s.help;
    parent.appendChild(div);
  }
  function showConv(div, s) { const c = div.querySelector(".conv"); if (c) c.textContent = convHint(S.values[s.name], s); }
  function setControl(name, v) {
    const s = S.specs[name]; const div = document.querySelector(`.param[data-param="${name}"]`);
    S.values[name] = v;
    if (!div) return;
    if (s.kind === "choice") { div.querySelector("select").value = v; return; }
    div.querySelector("input[type=number]").value = fmt(v, s);
    div.querySelector("input[type=range]").value = toSlider(v, viewRange(s));
    showConv(div, s);
  }
  function buildControls(schema) {
    S.schema = schema;
    for (const s of schema.params) S.specs[s.name] = s;
    const main = $("#main-params");
    for (const name of MAIN_PARAMS) if (S.specs[name]) buildParam(S.specs[name], main);
    const more = $("#more-params");
    let group = null;
    for (const s of schema.params) {
      if (MAIN_PARAMS.includes(s.name)) continue;
      if (s.group !== group) { group = s.group; const h = document.createElement("h3"); h.textContent = group; more.appendChild(h); }
      buildParam(s, more);
    }
    const fl = $("#filters");
    for (const f of schema.filters) {
      const lab = document.createElement("label");
      lab.className = "filter"; lab.style.setProperty("--swatch", f.color); lab.dataset.filter = f.name;
      lab.innerHTML = `<input type="checkbox" value="${f.name}"><span class="swatch"></span><span class="name"></span><span class="desc"></span>`;
      lab.querySelector(".name").textContent = f.label;
      lab.querySelector(".desc").textContent = f.description;
      lab.querySelector("input").addEventListener("change", changed);
      fl.appendChild(lab);
    }
    for (const r of document.querySelectorAll('#models input')) r.addEventListener("change", changed);
    const ps = $("#preset");
    for (const [name, p] of Object.entries(schema.presets)) {
      const o = document.createElement("option"); o.value = name; o.textContent = name; o.title = p.description; ps.appendChild(o);
    }
    ps.addEventListener("change", () => {
      S.preset = ps.value; ps.title = schema.presets[ps.value].description;
      for (const [k, v] of Object.entries(schema.presets[ps.value].params)) setControl(k, v);
      changed();
    });
    ps.title = schema.presets.virtual ? schema.presets.virtual.description : "";
    $("#seed").addEventListener("change", () => { S.seed = Number($("#seed").value); changed(); });
    $("#new-seed").addEventListener("click", () => { S.seed = Math.floor(Math.random() * 1e6); $("#seed").value = S.seed; changed(); });
  }
  function loadConfig(cfg) {
    S.preset = cfg.preset; $("#preset").value = cfg.preset;
    S.seed = cfg.seed; $("#seed").value = cfg.seed;
    for (const [k, v] of Object.entries(cfg.params)) setControl(k, v);
    for (const cb of document.querySelectorAll("#filters input")) cb.checked = cfg.filters.includes(cb.value);
    const m = cfg.models.length === 2 ? "both" : cfg.models[0];
    for (const r of document.querySelectorAll("#models input")) r.checked = r.value === m;
  }
  function pageConfig() {
    const filters = [...document.querySelectorAll("#filters input:checked")].map((c) => c.value);
    const m = (document.querySelector("#models input:checked") || {}).value || "rigid";
    return { preset: S.preset, params: { ...S.values }, filters, models: m === "both" ? ["rigid", "compliant"] : [m], seed: S.seed };
  }
  let sendTimer = null;
  function changed() {
    S.lastInputT = performance.now();
    if (sendTimer) return;
    sendTimer = setTimeout(() => {
      sendTimer = null;
      S.pending = { t: S.lastInputT, gen: S.gen };
      send({ type: "config", config: pageConfig() });
    }, 15);
  }

  // ------------------------------------------------------------------ errors next to controls
  function errorSlot(path) {
    let m = /^params\.(\w+)/.exec(path);
    if (m) { const d = document.querySelector(`.param[data-param="${m[1]}"]`); if (d) return [d.querySelector(".error"), d]; }
    m = /^(filters|models)/.exec(path);
    if (m) return [document.querySelector(`[data-error-for="${m[1]}"]`), null];
    return [document.querySelector('[data-error-for="other"]'), null];
  }
  function setError(name, msg) {
    const [slot, div] = errorSlot(`params.${name}`);
    slot.textContent = msg; if (div) div.classList.add("invalid");
  }
  function clearErrors() {
    for (const e of document.querySelectorAll(".error")) e.textContent = "";
    for (const d of document.querySelectorAll(".param.invalid")) d.classList.remove("invalid");
    S.errors = {};
  }
  function showErrors(errors) {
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
    status(`Not applied: ${[...new Set(names)].join(", ")} — see the message by the control; the charts still show the last valid settings.`, true);
  }
  function status(text, bad) { const s = $("#status"); s.textContent = text; s.classList.toggle("bad", !!bad); }

  // ------------------------------------------------------------------ charts
  function layoutBase(ytitle, extra) {
    const ink = inkColor(), grid = css("--line"), paper = css("--panel");
    const f = fontPx();
    const T = S.run ? S.run.steps * S.run.dt : 1;
    return Object.assign({
      margin: { l: 3.6 * f, r: 0.8 * f, t: 0.4 * f, b: 2.6 * f }, paper_bgcolor: paper, plot_bgcolor: paper,
      font: { size: Math.round(0.78 * f), color: ink, family: "system-ui, DejaVu Sans, sans-serif" },
      xaxis: { title: { text: "time (s)", standoff: 4 }, range: [0, T], gridcolor: grid, zeroline: false, linecolor: grid },
      yaxis: { title: { text: ytitle, standoff: 4 }, gridcolor: grid, zeroline: false, linecolor: grid },
      showlegend: false, // one HTML legend above the charts serves all three (#legend)
      hovermode: "x unified", uirevision: "keep", shapes: [], annotations: [],
    }, extra || {});
  }
  function onsetShapes(withLabel) {
    if (S.onset === null) return { shapes: [], annotations: [] };
    const c = S.schema ? S.schema.colors.onset : "#e377c2";
    return {
      shapes: [{ type: "line", xref: "x", yref: "paper", x0: S.onset, x1: S.onset, y0: 0, y1: 1, line: { color: c, width: 2.5, dash: "dot" } }],
      annotations: withLabel ? [{ xref: "x", yref: "paper", x: S.onset, y: 0.98, text: "true contact", showarrow: false, xanchor: "right", font: { color: c } }] : [],
    };
  }
  function hline(y, color, dash) {
    return { type: "line", xref: "paper", yref: "y", x0: 0, x1: 1, y0: y, y1: y, line: { color, width: 1.5, dash: dash || "dash" } };
  }
  function confTraces() {
    const d = S.data, r = S.run;
    const tr = [{ x: d.time.slice(), y: d.contact.slice(), name: "truth: in contact", mode: "lines", line: { shape: "hv", width: 0, color: "#888" },
      fill: "tozeroy", fillcolor: dark() ? "rgba(200,200,200,0.16)" : "rgba(120,120,120,0.16)", hoverinfo: "skip" }];
    for (const p of r.pairs) tr.push({ x: d.time.slice(), y: d.conf[p.name].slice(), name: p.label, mode: "lines", line: { color: pairColor(p), dash: p.dash, width: 3 } });
    return tr;
  }
  function trackSeries(name) {
    const d = S.data;
    if (S.trackMode === "position") return d[name] || d.x[name];
    const est = d[name] || d.x[name];
    return est.map((v, i) => (v === null || d.true_x[i] === null ? null : v - d.true_x[i]));
  }
  function trackTraces() {
    const d = S.data, r = S.run, pos = S.trackMode === "position";
    const tr = [];
    tr.push({ x: d.time.slice(), y: pos ? d.true_x.slice() : d.true_x.map(() => 0), name: "truth", mode: "lines", line: { color: inkColor(), width: 2.5 } });
    tr.push({ x: d.time.slice(), y: trackSeries("obs"), name: "observations", mode: "markers", marker: { color: "#9e9e9e", size: 4, opacity: 0.6 } });
    tr.push({ x: d.time.slice(), y: trackSeries("kalman_x"), name: "Kalman", mode: "lines", line: { color: S.schema.colors.kalman, dash: "dashdot", width: 2 } });
    for (const p of r.pairs) tr.push({ x: d.time.slice(), y: trackSeries(p.name), name: p.label, mode: "lines", line: { color: pairColor(p), dash: p.dash, width: 2.5 } });
    return tr;
  }
  function essTraces() {
    const d = S.data;
    return S.run.pairs.map((p) => ({ x: d.time.slice(), y: d.ess[p.name].slice(), name: p.label, mode: "lines", line: { color: pairColor(p), dash: p.dash, width: 1.8 } }));
  }
  function confLayout() {
    const o = onsetShapes(true);
    return layoutBase("confidence", {
      yaxis: Object.assign(layoutBase("confidence").yaxis, { range: [-0.03, 1.05] }),
      shapes: [hline(S.run.detect_threshold, css("--muted"), "dot"), ...o.shapes], annotations: o.annotations,
    });
  }
  function trackLayout() {
    const o = onsetShapes(false);
    const pos = S.trackMode === "position";
    return layoutBase(pos ? "position (mm)" : "estimate − truth (mm)", {
      shapes: [...(pos ? [hline(S.run.wall_mm, S.schema.colors.wall, "solid")] : []), ...o.shapes],
      annotations: pos ? [{ xref: "paper", yref: "y", x: 0.01, y: S.run.wall_mm, text: "wall", showarrow: false, yanchor: "bottom", xanchor: "left", font: { color: S.schema.colors.wall } }] : [],
    });
  }
  function essLayout() {
    const o = onsetShapes(false);
    return layoutBase("ESS / N", {
      yaxis: Object.assign(layoutBase("ESS / N").yaxis, { range: [0, 1.05] }),
      shapes: [hline(S.run.ess_threshold, css("--muted"), "dot"), ...o.shapes],
      annotations: [{ xref: "paper", yref: "y", x: 1, y: S.run.ess_threshold, text: "resample below", showarrow: false, yanchor: "bottom", xanchor: "right", font: { color: css("--muted") } }],
    });
  }
  function legendItem(svg, label, title) {
    const span = document.createElement("span");
    span.className = "item"; span.title = title || label;
    span.innerHTML = `<svg viewBox="0 0 40 12" aria-hidden="true">${svg}</svg><span></span>`;
    span.querySelector("span").textContent = label;
    return span;
  }
  function lineSvg(color, dash, width) {
    const da = dash === "dash" ? "8 5" : dash === "dot" ? "2 4" : dash === "dashdot" ? "8 4 2 4" : "none";
    return `<line x1="1" y1="6" x2="39" y2="6" stroke="${color}" stroke-width="${width || 3.5}" stroke-dasharray="${da}"/>`;
  }
  function drawLegend() {
    const el = $("#legend"); el.innerHTML = "";
    if (!S.run) return;
    const c = S.schema.colors;
    for (const p of S.run.pairs) el.appendChild(legendItem(lineSvg(p.color, p.dash), p.label, p.description));
    el.appendChild(legendItem(lineSvg(inkColor(), "solid", 2.5), "truth", "The simulated true position"));
    el.appendChild(legendItem('<circle cx="10" cy="6" r="2" fill="#9e9e9e"/><circle cx="20" cy="6" r="2" fill="#9e9e9e"/><circle cx="30" cy="6" r="2" fill="#9e9e9e"/>', "observations", "Noisy position measurements"));
    el.appendChild(legendItem(lineSvg(c.kalman, "dashdot", 2.5), "Kalman", "Kalman filter of the free motion (it knows nothing of the wall): the tracking baseline"));
    el.appendChild(legendItem(lineSvg(c.onset, "dot", 3), "true contact onset", "First step at which the true palm touches the wall"));
    el.appendChild(legendItem('<rect x="1" y="1" width="38" height="10" fill="rgba(128,128,128,0.3)"/>', "truly in contact", "Steps at which the true palm touches the wall"));
  }
  function drawAll() {
    if (!S.run || !S.data) return;
    drawLegend();
    Plotly.react("chart-conf", confTraces(), confLayout(), PLOT_CONFIG);
    Plotly.react("chart-track", trackTraces(), trackLayout(), PLOT_CONFIG);
    Plotly.react("chart-ess", essTraces(), essLayout(), PLOT_CONFIG);
  }
  function emptyData(run) {
    const per = () => Object.fromEntries(run.pairs.map((p) => [p.name, []]));
    return { time: [], true_x: [], obs: [], contact: [], kalman_x: [], conf: per(), x: per(), std: per(), ess: per() };
  }
  function appendData(m) {
    const d = S.data;
    for (const k of ["time", "true_x", "obs", "contact", "kalman_x"]) d[k].push(...m[k]);
    for (const k of ["conf", "x", "std", "ess"]) for (const p of S.run.pairs) d[k][p.name].push(...m[k][p.name]);
  }
  function truncateData(n) {
    const d = S.data;
    for (const k of ["time", "true_x", "obs", "contact", "kalman_x"]) d[k].length = n;
    for (const k of ["conf", "x", "std", "ess"]) for (const p of S.run.pairs) d[k][p.name].length = n;
  }
  function extendCharts(m) {
    const t = m.time, P = S.run.pairs;
    const idx = (n) => [...Array(n).keys()];
    Plotly.extendTraces("chart-conf", { x: [t, ...P.map(() => t)], y: [m.contact, ...P.map((p) => m.conf[p.name])] }, idx(P.length + 1));
    const pos = S.trackMode === "position";
    const off = (arr) => (pos ? arr : arr.map((v, i) => (v === null || m.true_x[i] === null ? null : v - m.true_x[i])));
    Plotly.extendTraces("chart-track", {
      x: [t, t, t, ...P.map(() => t)],
      y: [pos ? m.true_x : m.true_x.map(() => 0), off(m.obs), off(m.kalman_x), ...P.map((p) => off(m.x[p.name]))],
    }, idx(P.length + 3));
    Plotly.extendTraces("chart-ess", { x: P.map(() => t), y: P.map((p) => m.ess[p.name]) }, idx(P.length));
  }

  // ------------------------------------------------------------------ messages
  function onRun(m) {
    const first = S.syncControls;
    S.run = m; S.gen = m.gen; S.data = emptyData(m); S.onset = null;
    if (first) { loadConfig(m.config); S.syncControls = false; }
    clearErrors();
    drawLegend();
    // The charts are rebuilt once, with the steps up to the playhead that follow at once
    // (or right away when the new run starts at t = 0).
    chartQ.rebuild = true; chartQ.msgs = []; chartQ.gen = m.gen; chartQ.row = 0; chartQ.steps = m.steps;
    chartQ.runAt = performance.now();
    if (m.target > 0) setTimeout(scheduleCharts, CATCHUP_WAIT_MS); // a slow catch-up still shows its progress
    else scheduleCharts();
    S.runStatus = `${m.pairs.length} filter${m.pairs.length > 1 ? "s" : ""} × ${m.particles} particles` +
      (m.shown_particles < m.particles ? ` (the scene shows ${m.shown_particles} per filter)` : "") + `, seed ${m.config.seed}`;
    status(S.runStatus);
  }
  // Chart updates are coalesced: steps are appended to S.data at once, and the charts are
  // extended at most once per animation frame — less often when a redraw is slow (a weak
  // projector laptop), so the page never falls behind the stream.
  const chartQ = { msgs: [], rebuild: false, scheduled: false, cost: 0, last: 0, runAt: 0 };
  const CATCHUP_WAIT_MS = 150;
  function onSteps(m) {
    if (m.gen !== S.gen || !S.data) return;
    if (m.start !== S.data.time.length) {
      truncateData(Math.min(m.start, S.data.time.length));
      if (m.start !== S.data.time.length) return; // a gap: wait for the next full run
      appendData(m); chartQ.rebuild = true; chartQ.msgs = [];
    } else {
      appendData(m); if (!chartQ.rebuild) chartQ.msgs.push(m);
    }
    if (m.onset !== null && S.onset === null) { S.onset = m.onset; chartQ.onset = true; }
    chartQ.row = m.row; chartQ.steps = m.steps; chartQ.gen = m.gen;
    // More of the catch-up to the playhead comes at once: draw it in one go, unless it is slow.
    if (chartQ.rebuild && S.run && S.data.time.length < S.run.target && performance.now() - chartQ.runAt < CATCHUP_WAIT_MS) return;
    scheduleCharts();
  }
  function scheduleCharts() {
    if (chartQ.scheduled) return;
    chartQ.scheduled = true;
    const wait = Math.max(0, chartQ.last + Math.min(2 * chartQ.cost, 400) - performance.now());
    setTimeout(() => requestAnimationFrame(flushCharts), wait);
  }
  function mergeSteps(msgs) {
    const m = { time: [], true_x: [], obs: [], contact: [], kalman_x: [], conf: {}, x: {}, std: {}, ess: {} };
    for (const p of S.run.pairs) for (const k of ["conf", "x", "std", "ess"]) m[k][p.name] = [];
    for (const x of msgs) {
      for (const k of ["time", "true_x", "obs", "contact", "kalman_x"]) m[k].push(...x[k]);
      for (const p of S.run.pairs) for (const k of ["conf", "x", "std", "ess"]) m[k][p.name].push(...x[k][p.name]);
    }
    return m;
  }
  function flushCharts() {
    chartQ.scheduled = false;
    if (!S.run || chartQ.gen !== S.gen) { chartQ.msgs = []; chartQ.rebuild = false; return; }
    const t0 = performance.now();
    if (chartQ.rebuild) { chartQ.rebuild = false; chartQ.msgs = []; chartQ.onset = false; drawAll(); }
    else if (chartQ.msgs.length) { const m = mergeSteps(chartQ.msgs); chartQ.msgs = []; extendCharts(m); }
    if (chartQ.onset) {
      chartQ.onset = false;
      Plotly.relayout("chart-conf", { shapes: confLayout().shapes, annotations: confLayout().annotations });
      Plotly.relayout("chart-track", { shapes: trackLayout().shapes });
      Plotly.relayout("chart-ess", { shapes: essLayout().shapes });
    }
    clock(chartQ.row, chartQ.steps);
    chartQ.last = performance.now(); chartQ.cost = chartQ.last - t0;
    S.drawn = { gen: S.gen, rows: S.data.time.length };
    maybeLatency(S.gen);
  }
  function maybeLatency(gen) {
    const p = S.pending;
    if (!p || gen <= p.gen) return;
    // A change shows when the new run's charts hold everything up to the playhead.
    if (S.run && S.data.time.length < S.run.target) return;
    requestAnimationFrame(() => {
      const ms = performance.now() - p.t;
      S.pending = null; S.latencies.push(ms);
      $("#latency").textContent = `charts updated ${Math.round(ms)} ms after your change`;
      send({ type: "latency", ms });
    });
  }
  function clock(row, steps) {
    const dt = S.run ? S.run.dt : 0;
    $("#clock").textContent = `t = ${(row * dt).toFixed(3)} s of ${(steps * dt).toFixed(3)} s · step ${row} / ${steps}`;
    $("#progress-bar").style.width = `${(100 * row) / Math.max(steps, 1)}%`;
  }
  function onState(m) {
    S.playing = m.playing; S.sceneClients = m.scene_clients;
    const b = $("#play");
    const label = m.playing ? "Pause" : (m.done ? "Replay" : "Play");
    if (b.textContent !== label) iconLabel(b, m.playing ? "pause" : "play", label);
    const sp = $("#speed"); if (Number(sp.value) !== m.speed) sp.value = String(m.speed);
    clock(m.row, m.steps);
    if (m.catching_up) status("computing the new settings…");
    else if ($("#status").textContent.startsWith("computing")) status(S.runStatus || "");
  }
  function onHello(m) {
    const newSession = S.sid !== m.session || $("#scene").src === "about:blank";
    S.sid = m.session; sessionStorage.setItem("csf-session", m.session);
    S.limits = m.limits;
    const sp = $("#speed");
    if (!sp.options.length) {
      for (const v of m.limits.speeds) { const o = document.createElement("option"); o.value = String(v); o.textContent = v === 1 ? "1× (real time)" : `${v}×`; sp.appendChild(o); }
      sp.value = "1";
    }
    if (newSession) {
      S.syncControls = true;
      const proto = location.protocol === "https:" ? "wss" : "ws";
      const wsUrl = `${proto}://${location.host}/viser/ws/${m.session}`;
      $("#scene").src = `/viser/?websocket=${encodeURIComponent(wsUrl)}${dark() ? "&darkMode" : ""}`;
    }
    send({ type: "theme", dark: dark() });
  }
  function onMessage(ev) {
    const m = JSON.parse(ev.data);
    S.messages++;
    switch (m.type) {
      case "hello": onHello(m); break;
      case "run": onRun(m); break;
      case "steps": onSteps(m); break;
      case "state": onState(m); break;
      case "invalid": S.pending = null; showErrors(m.errors); break;
      case "applied": S.pending = null; clearErrors(); break;
      case "scene": S.sceneClients = m.clients.length; break;
      case "fatal": S.fatal = true; status(m.message, true); break;
      case "error": status(m.message, true); break;
      default: break;
    }
  }
  function connect() {
    const proto = location.protocol === "https:" ? "wss" : "ws";
    const url = `${proto}://${location.host}/api/live/ws${S.sid ? `?session=${encodeURIComponent(S.sid)}` : ""}`;
    const ws = new WebSocket(url);
    S.ws = ws;
    const conn = $("#conn");
    ws.onopen = () => { conn.textContent = "● live"; conn.className = "conn ok"; };
    ws.onmessage = onMessage;
    ws.onclose = () => {
      conn.textContent = S.fatal ? "● closed" : "● reconnecting…"; conn.className = "conn bad";
      if (!S.fatal) setTimeout(connect, 1000);
    };
  }

  // ------------------------------------------------------------------ buttons, keys, theme, export
  function wire() {
    for (const b of document.querySelectorAll("button[data-icon]")) iconLabel(b, b.dataset.icon, b.textContent.trim());
    $("#play").addEventListener("click", () => send({ type: S.playing ? "pause" : "play" }));
    $("#step").addEventListener("click", () => send({ type: "step", n: 1 }));
    $("#to-end").addEventListener("click", () => send({ type: "end" }));
    $("#reset").addEventListener("click", () => send({ type: "reset" }));
    $("#speed").addEventListener("change", () => send({ type: "speed", value: Number($("#speed").value) }));
    for (const b of document.querySelectorAll("#views button")) {
      b.addEventListener("click", () => {
        for (const o of document.querySelectorAll("#views button")) o.classList.toggle("active", o === b);
        send({ type: "camera", view: b.dataset.view });
      });
    }
    for (const b of document.querySelectorAll("#track-mode button")) {
      b.addEventListener("click", () => {
        S.trackMode = b.dataset.mode;
        for (const o of document.querySelectorAll("#track-mode button")) o.classList.toggle("active", o === b);
        $("#track-unit").textContent = S.trackMode === "position" ? "(position, mm)" : "(estimate − truth, mm)";
        if (S.run) Plotly.react("chart-track", trackTraces(), trackLayout(), PLOT_CONFIG);
      });
    }
    document.addEventListener("keydown", (e) => {
      if (e.target.closest && e.target.closest("input, select, textarea")) return;
      if (e.code === "Space") { e.preventDefault(); $("#play").click(); }
      if (e.code === "ArrowRight") { e.preventDefault(); $("#step").click(); }
    });
    $("#theme").addEventListener("click", () => {
      const t = dark() ? "light" : "dark";
      document.documentElement.dataset.theme = t; localStorage.setItem("csf-theme", t);
      drawAll(); send({ type: "theme", dark: t === "dark" });
    });
    const font = (d) => {
      const s = Math.min(28, Math.max(12, fontPx() + d));
      document.documentElement.style.fontSize = s + "px"; localStorage.setItem("csf-font", String(s));
      drawAll();
    };
    $("#font-up").addEventListener("click", () => font(2));
    $("#font-down").addEventListener("click", () => font(-2));
    const download = (ext) => {
      if (!S.sid) return;
      const a = document.createElement("a");
      a.href = `/api/live/sessions/${S.sid}/result.${ext}`; a.download = ""; document.body.appendChild(a); a.click(); a.remove();
      toast(`computing the run and downloading ${ext.toUpperCase()}…`);
    };
    $("#export-json").addEventListener("click", () => download("json"));
    $("#export-csv").addEventListener("click", () => download("csv"));
    $("#copy-config").addEventListener("click", async () => {
      if (!S.sid) return;
      const cfg = await (await fetch(`/api/live/sessions/${S.sid}/config`)).json();
      const text = JSON.stringify(cfg, null, 2);
      S.copied = text;
      try {
        await navigator.clipboard.writeText(text);
        toast("config copied: csfilter run config.json, or POST /api/runs");
      } catch (err) {
        $("#copy-text").value = text; $("#copy-dialog").showModal(); $("#copy-text").select();
      }
    });
  }

  function watchSizes() {
    // Plotly's "responsive" follows the window only; panels also change size with the text
    // size and the legend's height, so each chart follows its own box.
    const ro = new ResizeObserver((entries) => {
      for (const e of entries) if (e.target.data) Plotly.Plots.resize(e.target);
    });
    for (const id of ["chart-conf", "chart-track", "chart-ess"]) ro.observe(document.getElementById(id));
  }

  async function main() {
    wire();
    watchSizes();
    try {
      const schema = await (await fetch("/api/schema")).json();
      buildControls(schema);
    } catch (e) {
      status(`could not load the parameter schema: ${e}`, true);
      return;
    }
    connect();
  }
  main();
})();
