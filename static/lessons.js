/* Lessons in Present mode: a picker, the previous and next step, and the step's card (what to look
 * at, the question for the class, what the run shows in numbers). A lesson is a file of lessons/
 * served by GET /api/lessons (docs/lessons.md). The lecturer's "lesson" command runs the step's
 * config up to its moment on the server; the step shown travels in the "ui" message, so every
 * follower shows the same card (onLessonUi). */
import { $, status } from "./util.js";
import { send } from "./socket.js";
import { drawAll, showStage } from "./charts.js";
import { sendUi } from "./controls.js";

let S; // the page's state (state.js), handed over by app.js
const cache = new Map(); // id -> lesson (GET /api/lessons/{id})
export function init(state) { S = state; }

async function getLesson(id) {
  if (!cache.has(id)) {
    const r = await fetch(`/api/lessons/${encodeURIComponent(id)}`);
    if (!r.ok) throw new Error(`lesson ${id}: HTTP ${r.status}`);
    cache.set(id, await r.json());
  }
  return cache.get(id);
}

export async function loadLessonList() {
  const sel = $("#lesson-pick");
  try {
    const r = await fetch("/api/lessons");
    const body = await r.json();
    for (const l of body.lessons) {
      const o = document.createElement("option");
      o.value = l.id; o.textContent = l.title; sel.appendChild(o);
    }
    if (body.invalid.length) status(`lessons not loaded: ${body.invalid.map((b) => `${b.file}: ${b.problems.join("; ")}`).join(" · ")}`, true);
  } catch (e) { status(`could not load the lessons: ${e}`, true); }
}

// The lecturer goes to step k of lesson id: the server runs it, the page shows its chart and card.
export async function goStep(id, k) {
  if (S.follower) return;
  if (!id) { S.lesson = null; render(null, 0); sendUi(); return; }
  const les = await getLesson(id);
  k = Math.max(0, Math.min(les.steps.length - 1, k));
  const st = les.steps[k];
  S.lesson = { id, step: k };
  S.syncControls = true; // the step's run fills the controls
  S.presentChart = st.chart; $("#present-chart").value = st.chart; document.documentElement.dataset.chart = st.chart;
  if (st.chart === "hist") { S.teachPair = st.pair || null; S.wantStage = st.stage || 1; }
  send({ type: "lesson", id, step: k });
  sendUi();
  render(les, k);
  drawAll();
  if (st.chart === "hist" && st.stage) showStageWhenReady(id, k, st.row - 1, st.stage);
}
// The step's stages arrive with the run's last chunk (earlier chunks may bring earlier ones):
// once they are the moment's, its stage is shown (and sent to the class). Bounded: 30 s.
function showStageWhenReady(id, k, row, stage) {
  const t0 = performance.now();
  const poll = () => {
    if (!S.lesson || S.lesson.id !== id || S.lesson.step !== k || performance.now() - t0 > 30_000) return;
    if (S.stages && S.stages.row === row && S.row === row + 1) { if (S.stage !== stage) showStage(stage, true); return; }
    setTimeout(poll, 50);
  };
  poll();
}

function render(les, k) {
  const card = $("#lesson-card");
  $("#lesson-pick").value = les ? les.id : "";
  $("#lesson-prev").disabled = S.follower || !les || k === 0;
  $("#lesson-next").disabled = S.follower || !les || k >= les.steps.length - 1;
  $("#lesson-pos").textContent = les ? `step ${k + 1} of ${les.steps.length}` : "";
  card.hidden = !les;
  document.documentElement.dataset.lesson = les ? "1" : "";
  if (!les) return;
  const st = les.steps[k];
  card.dataset.lesson = les.id; card.dataset.step = String(k);
  $("#lesson-title").textContent = st.title;
  $("#lesson-look").textContent = st.look;
  $("#lesson-question").textContent = st.question;
  $("#lesson-claims").textContent = `At row ${st.row}: ` + st.claims.map((c) => c.why || c.text).join("; ") + ". (Checked against the engine by the tests.)";
}

// A "ui" message (the lecturer's, or the owner's own at reconnect): the step it names is shown.
export async function onLessonUi(m) {
  const l = m.lesson;
  if (!l) { if (S.follower) { S.lesson = null; render(null, 0); } return; }
  try {
    const les = await getLesson(l.id);
    S.lesson = { id: l.id, step: l.step };
    render(les, Math.max(0, Math.min(les.steps.length - 1, l.step)));
  } catch (e) { status(String(e), true); }
}

export function wireLessons() {
  $("#lesson-pick").addEventListener("change", () => goStep($("#lesson-pick").value, 0));
  $("#lesson-prev").addEventListener("click", () => { if (S.lesson) goStep(S.lesson.id, S.lesson.step - 1); });
  $("#lesson-next").addEventListener("click", () => { if (S.lesson) goStep(S.lesson.id, S.lesson.step + 1); });
  // The lecturer's own change of the settings leaves the lesson: its card would describe another run.
  const leave = (e) => { if (S.lesson && !S.follower && e.isTrusted && e.target.closest("#preset, #seed, #trials, #new-seed, aside .owner-controls, #main-params")) goStep("", 0); };
  document.addEventListener("change", leave);
  document.addEventListener("click", (e) => { if (e.target.closest("#new-seed")) leave(e); });
  // A presenter's clicker sends Page Down / Page Up: the next / previous step of the lesson.
  document.addEventListener("keydown", (e) => {
    if (!S.lesson || S.follower || S.mode !== "present" || e.target.closest("input, select, textarea")) return;
    if (e.code === "PageDown") { e.preventDefault(); goStep(S.lesson.id, S.lesson.step + 1); }
    else if (e.code === "PageUp") { e.preventDefault(); goStep(S.lesson.id, S.lesson.step - 1); }
  });
  loadLessonList();
}
