/* The page's state: one object, made once by app.js and handed to every module (its init), and
 * the read-only view of it that window.csf shows to tests and the curious. */

// What the page is (run, data, playback, mode, settings) and what it measured (marks, latencies,
// redraws): every field the modules use is declared here, none is added later.
export function createState() {
  const query = new URLSearchParams(location.search);
  return {
    // the settings: the schema's controls and the values they hold
    schema: null, specs: {}, values: {}, preset: "virtual", seed: 0, trials: 1,
    runValues: {}, // the run config's fields the page builds from their declaration (schema.run)
    errors: {}, errSeq: -1, syncControls: true, hashConfig: null,
    lastConfig: JSON.parse(sessionStorage.getItem("csf-config") || "null"),
    // the session and its connection
    // the session's control token: only this tab holds it (sessionStorage), to reconnect and to
    // use the session's routes; the scene token names its 3-D view; a follower has neither
    sid: sessionStorage.getItem("csf-session"), control: sessionStorage.getItem("csf-control"), sceneKey: null,
    instance: Math.random().toString(36).slice(2) + Date.now().toString(36),
    follow: query.get("follow"), follower: query.has("follow"), followToken: null, ownerAway: false,
    ws: null, downSince: null, fatal: false, retries: 0, connectedOnce: false, busy: null, busyTimer: null, retryAt: 0,
    limits: null, ready: false, queue: [], messages: 0,
    // the run, its data and the playback
    gen: -1, run: null, data: null, prevData: null, onset: null, metrics: null, lastWall: null, runStatus: "",
    playing: false, row: 0, sceneClients: 0, sceneSrc: null,
    // what the page shows
    mode: document.documentElement.dataset.mode || "lab", trackMode: "position", moreChart: "ess", presentChart: "conf",
    hidden: new Set(), ghost: null, metricsView: "contact", legendTimer: null, copied: null,
    built: {}, // chart box id -> { chart, gen, rows, cols (pixel columns the traces were reduced to) }
    drawn: { gen: -1, rows: 0 }, firstChart: null,
    // "how it works": one step of a filter in stages
    stages: null, stage: 3, wantStage: null, teachPair: null,
    // a lesson (lessons.js): the step shown, {id, step}, or null
    lesson: null,
    // a change's way to the charts, and what the page measured
    seq: 0, lastInputT: 0, pending: null, latencies: [], bench: [], marks: {}, flushes: 0, resyncs: 0, drawTimes: {},
  };
}

// The names window.csf shows. Each is a getter of the live state (a field the page replaces, as
// errors or data, is seen anew), and the view is frozen: tests and the console can look but not
// set, and no module reads window.csf. The values themselves are the page's own: look, do not touch.
const DEBUG_NAMES = [
  "run", "gen", "sid", "control", "followToken", "ownerAway", "ws", "messages", "retries", "sceneClients",
  "data", "built", "drawn", "firstChart", "metrics", "onset", "playing", "row", "mode",
  "values", "runValues", "errors", "hidden", "copied", "stages", "stage", "lesson",
  "pending", "latencies", "bench", "marks", "flushes", "resyncs", "drawTimes",
];
export function debugView(S) {
  const view = {};
  for (const name of DEBUG_NAMES) Object.defineProperty(view, name, { get: () => S[name], enumerable: true });
  return Object.freeze(view);
}
