/* csfilter live dashboard (ES modules: this one starts the page; window.csf is a read-only view of its state for tests and the curious).
 *
 * Controls are generated from GET /api/schema. One WebSocket (/api/live/ws) per tab carries
 * commands to the server (config, play, pause, step, seek, reset, end, speed, teach, stage, ui,
 * camera, theme) and data back: "run" announces a new run (the charts are rebuilt), "steps"
 * messages carry per-step data (appended; traces the server found unchanged are named in
 * "same" and kept), "metrics" the table, "stages" one step of a filter in stages. A follower
 * (?follow=TOKEN) receives the same stream read-only. The 3-D scene is viser's client in an
 * iframe whose websocket goes to /viser/ws/<session id or follow token>.
 *
 * Modules, each importing only modules below it (no import loop), from the ground up:
 *   state.js (the one state object and its read-only view), util.js (stateless helpers);
 *   scene.js (viser's iframe), socket.js (the wire: the WebSocket, commands out, each message of
 *     the server handed to its handler);
 *   charts.js (data, Plotly charts, legend, stages, metrics), which sends (socket.js);
 *   controls.js (controls, config, modes, files, keys), which sends and redraws (charts.js);
 *   lessons.js (a lesson's picker, steps and card in Present mode), which sends and redraws;
 *   messages.js (the server's messages applied to the page: the charts and the controls);
 *   export.js (the run saved as one offline HTML file, the charts as PNG/SVG), which only reads;
 *   app.js, this one: it makes the state, hands it to each module (its init) and gives the wire
 *     its table of handlers (messages.js), the one way up from the socket.
 * Each exports only what the modules above it use, and gets the state from here, never through
 * window.
 */
import { createState, debugView } from "./state.js";
import { $$, mark, plotlyReady, status } from "./util.js";
import * as controls from "./controls.js";
import * as charts from "./charts.js";
import * as messages from "./messages.js";
import * as socket from "./socket.js";
import * as scene from "./scene.js";
import * as lessons from "./lessons.js";
import * as exporter from "./export.js";

const S = createState();
for (const m of [controls, charts, messages, scene, lessons, exporter]) m.init(S);
socket.init(S, messages.handlers); // the server's messages, each to its handler
window.csf = debugView(S); // for tests and the curious (state.js); no module reads it
const { wire, setMode, readHash, buildControls } = controls;
const { watchSizes } = charts;
const { connect, onMessage } = socket;

async function main() {
  mark(S, "start");
  wire();
  lessons.wireLessons();
  exporter.wireExport();
  setMode(S.mode, true);
  if (S.follower) lockControls();
  S.hashConfig = readHash();
  // Asked for by the page's head script while the modules loaded (a failed answer is asked again).
  const early = window.csfSchemaRequest;
  delete window.csfSchemaRequest;
  const schema = (early || Promise.reject(new Error("none"))).then((r) => (r.ok ? r : fetch("/api/schema")), () => fetch("/api/schema")).then((r) => r.json());
  connect(); // the session starts on the server while the page loads Plotly.js
  try { buildControls(await schema); } catch (e) { status(`could not load the parameter schema: ${e}`, true); return; }
  mark(S, "schema");
  await plotlyReady;
  mark(S, "plotly");
  if (!window.Plotly) { status("could not load Plotly.js (/vendor/plotly.min.js)", true); return; }
  watchSizes();
  S.ready = true;
  for (const ev of S.queue.splice(0)) onMessage(ev);
}
// A follower's controls show the lecturer's settings and take no input: every control of the
// owner's sections is disabled, those built later from the schema too (and kept so).
function lockControls() {
  const sel = ".owner-controls :is(input, select, button, textarea)";
  const lock = () => { for (const el of $$(sel)) if (!el.disabled) el.disabled = true; };
  lock();
  new MutationObserver(lock).observe(document.body, { childList: true, subtree: true, attributes: true, attributeFilter: ["disabled"] });
}
main();
