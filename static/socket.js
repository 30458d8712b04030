/* The session's WebSocket, the page's wire: it connects (and reconnects), sends the page's
 * commands and hands each message of the server, decoded, to the handler of its type. It knows
 * no message's meaning: app.js gives it the table of handlers (messages.js), so the modules that
 * send (controls, charts) and the one that handles what comes back all stand above it. */
import { $, banner, mark } from "./util.js";

let S; // the page's state (state.js), handed over by app.js
let handlers = {}; // message type -> what it does to the page (messages.js), handed over by app.js
export function init(state, onType) { S = state; handlers = onType; }

export function send(msg) {
  if (S.ws && S.ws.readyState === WebSocket.OPEN && !S.follower) { S.ws.send(JSON.stringify(msg)); return true; }
  return false;
}

// A binary "steps" frame: uint32 n, n bytes of JSON header, float64 arrays (see app/live/wire.py).
function decodeFrame(buf) {
  const n = new DataView(buf).getUint32(0, true);
  const head = JSON.parse(new TextDecoder().decode(new Uint8Array(buf, 4, n)));
  const count = head.count, off = 4 + n;
  head.arrays = head.arrays.map(([key, pair], i) => [key, pair, new Float64Array(buf, off + 8 * i * count, count)]);
  return head;
}
export function onMessage(ev) {
  if (!S.ready) { S.queue.push(ev); return; } // the schema or Plotly.js is still loading
  let m;
  if (typeof ev.data === "string") m = JSON.parse(ev.data);
  else { const t0 = performance.now(); m = decodeFrame(ev.data); m.decodeMs = performance.now() - t0; } // a binary steps frame
  m.recvAt = ev.at;
  if (m.type === "hello" || m.type === "run") mark(S, m.type);
  S.messages++;
  const on = Object.hasOwn(handlers, m.type) ? handlers[m.type] : null;
  if (on) on(m);
}
export function connect() {
  const proto = location.protocol === "https:" ? "wss" : "ws";
  // a tab takes its session back with the session's id and control token (the id alone is not enough)
  const q = S.follower ? `follow=${encodeURIComponent(S.follow || "")}`
    : `instance=${S.instance}${S.sid && S.control ? `&session=${encodeURIComponent(S.sid)}&control=${encodeURIComponent(S.control)}` : ""}`;
  const ws = new WebSocket(`${proto}://${location.host}/api/live/ws?${q}`);
  ws.binaryType = "arraybuffer";
  S.ws = ws;
  const conn = $("#conn");
  ws.onopen = () => { conn.textContent = S.follower ? "● watching (read-only)" : "● live"; conn.className = "conn ok"; };
  ws.onmessage = (ev) => onMessage({ data: ev.data, at: performance.now() });
  ws.onclose = () => {
    if (S.ws !== ws) return;
    if (S.downSince === null) S.downSince = Date.now(); // how long it was down, told when it is back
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
