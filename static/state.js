/* The page's state: one object, made once by app.js and handed to every module (init). */

// What the page is (run, data, playback, mode, settings) and what it measured (marks, latencies):
// read by the modules that app.js hands it to, and by tests (window.csf).
export function createState() {
  const query = new URLSearchParams(location.search);
  return {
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
    marks: {}, queue: [], ready: false,
  };
}
