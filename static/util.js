/* Helpers of the page: DOM lookups, formatting, toasts, the page's icons. They hold no state:
 * what one needs of the page's state is handed to it (mark). */

export const $ = (sel) => document.querySelector(sel);
export const $$ = (sel) => [...document.querySelectorAll(sel)];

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
export function iconLabel(el, icon, label) {
  el.innerHTML = `<svg class="ic" viewBox="0 0 16 16" aria-hidden="true"><path d="${ICONS[icon]}"/></svg><span></span>`;
  el.querySelector("span").textContent = label;
}

// When the page first got this far (S.marks: for the curious, in window.csf).
export function mark(S, name) { if (S.marks[name] === undefined) S.marks[name] = performance.now(); }
// Plotly.js loads asynchronously: the page connects and builds its controls while it parses.
// The page's bundle holds only the trace types it draws (scatter, bar); the WebGL lines
// (?render=gl) need the full one, loaded after it (and replacing it) only then.
export const FULL_PLOTLY = "/vendor/plotly-full.min.js";
export const wantsFullPlotly = new URLSearchParams(location.search).get("render") === "gl";
function loadScript(src) {
  return new Promise((res) => {
    const el = document.createElement("script");
    el.src = src; el.async = true; el.id = "plotly-full-js";
    el.addEventListener("load", () => res(), { once: true });
    el.addEventListener("error", () => res(), { once: true });
    document.head.appendChild(el);
  });
}
export const plotlyReady = new Promise((res) => {
  if (window.Plotly) { res(); return; }
  const el = document.getElementById("plotly-js");
  el.addEventListener("load", () => res(), { once: true });
  el.addEventListener("error", () => res(), { once: true });
}).then(() => (wantsFullPlotly ? loadScript(FULL_PLOTLY) : undefined));

// ------------------------------------------------------------------ helpers
export function css(name) { return getComputedStyle(document.documentElement).getPropertyValue(name).trim(); }
export function dark() { return document.documentElement.dataset.theme === "dark"; }
export function fontPx() { return parseFloat(getComputedStyle(document.documentElement).fontSize) || 18; }
export function fmt(v, spec) {
  if (v === null || v === undefined || Number.isNaN(v)) return "";
  if (spec && spec.kind === "int") return String(Math.round(v));
  if (v === 0) return "0";
  return String(Number(Number(v).toPrecision(4)));
}
let toastTimer = null; // the toast shown hides after its time (a new one restarts it)
export function toast(text, ms) {
  const t = $("#toast"); t.textContent = text; t.classList.add("show");
  clearTimeout(toastTimer); toastTimer = setTimeout(() => t.classList.remove("show"), ms || 3200);
}
export function banner(text, kind) {
  const b = $("#banner");
  b.hidden = !text; b.textContent = text || ""; b.className = `banner ${kind || ""}`;
}
export function inkColor() { return dark() ? "#eceef3" : "#15171c"; }

export function status(text, bad) { const s = $("#status"); s.textContent = text; s.classList.toggle("bad", !!bad); }
export function b64url(text) { return btoa(unescape(encodeURIComponent(text))).replace(/\+/g, "-").replace(/\//g, "_").replace(/=+$/, ""); }
export function unb64url(s) { return decodeURIComponent(escape(atob(s.replace(/-/g, "+").replace(/_/g, "/")))); }
