/* The server's messages, applied to the page: a new run (the charts rebuilt), its steps (copied
 * into the run's data, the charts redrawn at most once a frame), the playback's state, the
 * session's hello, the metrics, a step in stages, refused and applied changes. socket.js, the
 * wire, hands each message here by its type (the table `handlers`, given to it by app.js). */
import { $, banner, dark, iconLabel, status, toast } from "./util.js";
import { send } from "./socket.js";
import { appendData, drawAll, drawMetrics, emptyData, onStages, setTeachPair, showStage, truncateData } from "./charts.js";
import { applyUi, changeQueued, clearErrors, loadConfig, priorText, selectMore, sendConfig, sendUi, showErrors, updateHash } from "./controls.js";
import { loadScene } from "./scene.js";
import { onLessonUi } from "./lessons.js";

let S; // the page's state (state.js), handed over by app.js
export function init(state) { S = state; }

function onRun(m) {
  S.prevData = S.data && S.run && S.run.pairs.length ? S.data : null;
  S.run = m; S.gen = m.gen; S.data = emptyData(m); S.onset = null; S.row = 0;
  const answer = m.seq !== null && m.seq !== undefined && m.seq >= S.seq;
  if (S.follower || S.syncControls || (answer && !changeQueued())) { loadConfig(m.config, !S.syncControls && !S.follower); S.syncControls = false; }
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
    (m.source !== "simulated" ? ` · ${m.source}` : "") +
    (mapped ? ` · wall prior: ${priorText(m.config.params)}` : "");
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
  S.flushes += 1;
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
  S.playing = m.playing; S.sceneClients = m.scene_clients; S.row = m.row;
  const b = $("#play");
  const label = m.playing ? "Pause" : (m.done ? "Replay" : "Play");
  if (b.dataset.label !== label) { iconLabel(b, m.playing ? "pause" : "play", label); b.dataset.label = label; }
  const sp = $("#speed"); if (Number(sp.value) !== m.speed) sp.value = String(m.speed);
  clock(m.row, m.steps);
  if (m.catching_up) status("computing the new settings…");
  else if ($("#status").textContent.startsWith("computing")) status(S.runStatus || "");
  if (S.follower) { if (!S.ownerAway) $("#conn").textContent = "● watching (read-only)"; }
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
    S.syncControls = true; // the read-only controls show the lecturer's settings
    if (m.owner_connected === false) ownerAway(true, m.grace_s);
    else {
      banner("Watching the lecturer's session (read-only).", "info");
      setTimeout(() => { if ($("#banner").textContent.startsWith("Watching")) banner(""); }, 4000);
    }
    loadScene(`/viser/ws/${S.follow}`, true);
    return;
  }
  const downFor = S.downSince === null ? null : (Date.now() - S.downSince) / 1000;
  S.downSince = null;
  const newSession = S.sid !== m.session;
  S.sid = m.session; sessionStorage.setItem("csf-session", m.session);
  S.control = m.control_token; sessionStorage.setItem("csf-control", m.control_token);
  S.sceneKey = m.scene;
  if (m.resumed) {
    banner("");
    if (S.connectedOnce) toast("reconnected to your session");
  } else if (m.asked) {
    // The server could not give back the session this tab had: say why, and carry the settings over.
    const why = m.reason === "held"
      ? "This tab's session is open in another tab, so this tab got a session of its own"
      : m.reason === "denied"
        ? "The server did not recognise this tab as the owner of its session, so this is a new session"
        : downFor !== null && downFor < m.limits.grace_s
          // back sooner than the server keeps a closed tab's session: the server itself was restarted
          ? `The server was restarted (the connection was down for ${Math.max(1, Math.round(downFor))} s), so this is a new session`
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
// A follower: the lecturer's tab left (closed, reloading, network) or is back.
function ownerAway(away, graceS, message) {
  S.ownerAway = away;
  document.documentElement.toggleAttribute("data-owner-away", away);
  if (away) {
    banner(message || `The lecturer's tab has disconnected (closed, reloading, or its network dropped). You keep the run as it stopped; it goes on when the lecturer is back (the session is kept for ${graceS} s).`, "warn");
    $("#conn").textContent = "● lecturer away"; $("#conn").className = "conn bad";
  } else {
    banner(""); toast(message || "The lecturer is back.");
    $("#conn").textContent = "● watching (read-only)"; $("#conn").className = "conn ok";
  }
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
function onInvalid(m) {
  if (m.seq !== undefined && m.seq !== null && m.seq < S.seq) return; // superseded by a later change
  S.errSeq = m.seq ?? S.seq;
  if (!m.applied) S.pending = null;
  showErrors(m.errors, m.applied);
}
// What each message type does (a type not named here is ignored).
export const handlers = {
  hello: onHello,
  run: onRun,
  steps: onSteps,
  state: onState,
  metrics: (m) => { if (m.gen === S.gen) { S.metrics = m; drawMetrics(); } },
  stages: onStages,
  stage: (m) => { if (S.follower && S.stages) showStage(m.stage, false); },
  ui: (m) => { if (S.follower) applyUi(m); onLessonUi(m); },
  invalid: onInvalid,
  applied: (m) => { if (m.seq === undefined || m.seq === null || m.seq >= S.seq) { S.pending = null; clearErrors(); } },
  scene: (m) => { S.sceneClients = m.clients.length; },
  busy: onBusy,
  fatal: (m) => { S.fatal = !m.retry; status(m.message, true); if (m.retry) banner(`${m.message}. Trying again…`, "warn"); },
  owner: (m) => { if (S.follower) ownerAway(m.state === "left", S.limits ? S.limits.grace_s : 30, m.message); },
  error: (m) => status(m.message, true),
};
