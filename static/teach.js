/* "How it works", explained: what charts.js draws over the stage histograms beyond the bars (the
 * likelihood curve at the weight stage, the most-copied particles at the resample stage), where the
 * marks' labels go (rows, so they never stack), the stage-to-stage transition (none when the
 * reader prefers reduced motion) and the captions. Every number comes from the server's "stages"
 * message (app/live/store.py, app/live/teach.py): spreads and their change are read there with a
 * resolution, so rounding noise reads "unchanged". Imports only util.js. */
import { css } from "./util.js";

export const TRANSITION_MS = 350;
export function reducedMotion() { return matchMedia("(prefers-reduced-motion: reduce)").matches; }
// The move from one stage to the next of the same step: the chart and the caption fade in anew
// (teach.css; its animation is none under prefers-reduced-motion). A new step, run or chart is
// drawn at once. (Plotly's own transitions cannot morph a curve that appears at the weight stage:
// they left bars and the curve outside the axes.)
export function stageMove(els, key) {
  const el = els[0];
  const moved = el.dataset.stageKey === key.step && el.dataset.stageNo !== String(key.stage);
  el.dataset.stageKey = key.step; el.dataset.stageNo = String(key.stage);
  if (!moved) return false;
  for (const e of els) { if (!e) continue; e.classList.remove("stage-in"); void e.offsetWidth; e.classList.add("stage-in"); }
  return true;
}
// Traces beyond the bars, the same two at every stage (so that Plotly can animate one stage into
// the next): the likelihood (on the right-hand axis y2; empty but at the weight stage) and the
// copied particles (a marker with ×copies above each of the most copied; empty but after resampling).
export function extraTraces(st, k, color) {
  const lk = k === 2 && st.likelihood ? st.likelihood : { x_mm: [], y: [] };
  const out = [{ type: "scatter", mode: "lines", x: lk.x_mm, y: lk.y, yaxis: "y2", name: "position likelihood",
    line: { color: css("--muted") || "#666", width: 2.5, dash: "dot" }, hovertemplate: "p(o | x) = %{y:.3g} /mm<extra>likelihood</extra>" }];
  const c = k === 3 && st.resample ? st.resample.copied : [];
  const e = st.edges_mm, bw = e[1] - e[0], h = st.stages[3].hist;
  const top = c.map((p) => h[Math.max(0, Math.min(h.length - 1, Math.floor((p.x_mm - e[0]) / bw)))]);
  out.push({ type: "scatter", mode: "markers+text", x: c.map((p) => p.x_mm), y: top, name: "copied",
    text: c.map((p) => `×${p.copies}`), textposition: "top center", cliponaxis: false,
    marker: { symbol: "triangle-down", size: 10, color }, hovertemplate: "%{text} copies<extra></extra>" });
  return out;
}
// The likelihood's axis: at every stage (an axis that comes and goes cannot be animated), shown at
// the weight stage only.
export function y2Axis(st, k, px) {
  const on = k === 2 && !!st.likelihood;
  const m = st.likelihood ? Math.max(...st.likelihood.y) : 1;
  return { overlaying: "y", side: "right", range: [0, 1.12 * m], autorange: false, showgrid: false, zeroline: false, visible: on,
    title: { text: on ? "likelihood (1/mm)" : "", font: { size: Math.round(0.8 * px) } }, tickfont: { size: Math.round(0.75 * px) } };
}

// Labels of vertical marks (x in data units): each goes to the first row where it overlaps no label
// already there, in pixels of the plot (width w) with each label's text measured in the chart's
// font (a canvas, the same font as Plotly's) and a margin either side.
let measurer = null;
export function textWidth(text, fontSize, family) {
  measurer = measurer || document.createElement("canvas").getContext("2d");
  measurer.font = `${fontSize}px ${family || "system-ui, DejaVu Sans, sans-serif"}`;
  return measurer.measureText(text).width;
}
export function placeLabels(marks, lo, hi, w, fontSize, family) {
  const rows = [], out = [], lineH = 1.35 * fontSize, pad = 0.4 * fontSize + 4;
  for (const m of marks) {
    const px = ((m.x - lo) / (hi - lo)) * w, tw = textWidth(m.text, fontSize, family) + 2 * pad;
    const right = px > 0.7 * w; // near the right edge: the label goes to the line's left
    const a = right ? px - tw : px, b = right ? px : px + tw;
    let r = 0;
    while (r < 8 && (rows[r] || []).some(([c, d]) => a < d && c < b)) r++;
    (rows[r] = rows[r] || []).push([a, b]);
    out.push({ ...m, row: r, xanchor: right ? "right" : "left", yshift: -Math.round(r * lineH) }); // rows in pixels, below the top
  }
  return out;
}

function pct(v) { return `${Math.round(100 * v)} %`; }
function mm(v) { return `${Number(v.toPrecision(2))} mm`; }
const SPREAD = { unchanged: "keeps its width", narrows: "narrows", spreads: "spreads a little" };
export function caption(st, k) {
  const f = st.filter, model = st.model, cur = st.stages[k], prev = st.stages[Math.max(0, k - 1)];
  const ms = `${Number((st.dt * 1e3).toPrecision(3))} ms`;
  const wall = model === "rigid" ? "the rigid wall model (a particle cannot pass the wall)" : "the spring-and-damper wall model";
  if (k === 1) {
    const push = { sir: `pushed by the F/T reading (${st.reading.toFixed(2)} N), with no noise of its own`,
      nipf: `pushed by the F/T reading plus its own random force error (σ_ε = ${st.input_noise} N)`,
      nspf: `pushed by the F/T reading, then nudged by random position and velocity noise (σ_x = ${mm(st.state_noise_pos * 1e3)})`,
      pjpf: `pushed by the F/T reading, then nudged by random position and velocity noise (σ_x = ${mm(st.state_noise_pos * 1e3)})`,
      fspf: `pushed by its own guess of the force, which takes a small random step (σ_w = ${st.force_walk_noise} N)` }[f];
    return `Predict: every particle is moved one time step (${ms}) by ${wall}, ${push}. ` +
      `The cloud ${SPREAD[cur.change] || "keeps its width"} (spread ${cur.spread_text}), and nothing has looked at the measurement yet.`;
  }
  if (k === 2) {
    const extra = { fspf: " and by how well its force guess matches the F/T reading", pjpf: " and by how close it is to obeying the wall's contact rule" }[f] || "";
    const curve = st.likelihood ? " The dotted curve is that likelihood." : " This step has no position measurement: the weights stay.";
    return `Weight: each particle's weight is multiplied by how well its position agrees with the noisy position measurement (σ_o = ${mm(st.obs_noise * 1e3)})${extra}.${curve} ` +
      `The effective sample size is now ${pct(cur.ess)} of the particles.`;
  }
  if (k === 3) {
    if (st.resampled) {
      const r = st.resample;
      const who = r && r.copies_of_before
        ? `Only ${r.survivors} of ${st.particles} particles survive, as copies: ${r.dropped} were dropped, the heaviest copied up to ${r.copies_max} times (▼ ×k). Your particles are now copies of a few.`
        : `${cur.distinct} of ${st.particles} particles are distinct.`;
      return `Resample: the effective sample size (${pct(prev.ess)}) fell below the threshold (${pct(st.ess_threshold)}), so particles were drawn in proportion to their weight, with equal weights again. ${who}`;
    }
    return `Resample: the effective sample size (${pct(prev.ess)}) is still above the threshold (${pct(st.ess_threshold)}), so nothing is resampled this step. ` +
      `The particles carry their unequal weights into the next step; contact confidence is ${pct(cur.confidence)}.`;
  }
  return "";
}
