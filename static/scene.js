/* The 3-D scene: viser's client in an iframe, loaded after the first chart. */
import { $, dark } from "./util.js";

let S; // the page's state (state.js), handed over by app.js
export function init(state) { S = state; }

// ------------------------------------------------------------------ the 3-D scene (after the first chart)
export function loadScene(path, force) {
  if (S.firstChart === null && !force) return;
  const target = path || (S.follower ? `/viser/ws/${S.follow}` : (S.sceneKey ? `/viser/ws/${S.sceneKey}` : null));
  if (!target || S.sceneSrc === target) return;
  S.sceneSrc = target;
  const proto = location.protocol === "https:" ? "wss" : "ws";
  $("#scene").src = `/viser/?websocket=${encodeURIComponent(`${proto}://${location.host}${target}`)}${dark() ? "&darkMode" : ""}`;
}
