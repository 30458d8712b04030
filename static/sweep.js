// The sweep page: submit a grid to POST /api/sweeps, follow its progress, draw the tidy table
// (GET /api/sweeps/{id}/results) as Plotly heatmaps — one per filter/model pair — over two swept
// fields, or lines over one. A cell's value is the mean over its trials; where other fields are
// swept too (seeds, …) the plot shows the mean over them. Plotly is the local copy (/vendor).
// An ES module (strict, its names its own): the sweep in view is this module's, not the window's.
//
// Cancelling a sweep needs its owner token, answered once by POST /api/sweeps: the page keeps the
// tokens of the sweeps it started (localStorage, the newest 50) and sends one with its DELETE. The
// sweep in view survives a reload (sessionStorage) and is followed again.

const EXAMPLE = {
  name: "input noise against F/T bias",
  base: { preset: "physical-like", filters: ["nipf", "fspf"], models: ["rigid"], trials: 4, kalman: false,
          params: { steps: 400 } },
  grid: { input_noise: { log: [0.25, 4], num: 5 }, ft_bias: { lin: [0, 2], num: 3 } },
};
const LABELS = { sir: "SIR", nipf: "NIPF", nspf: "NSPF", pjpf: "PJPF", fspf: "FSPF", kalman: "Kalman" };
const $ = (id) => document.getElementById(id);
let current = null;   // {id, axes}
let results = null;   // the last GET …/results
let timer = null;

const TOKENS = "csf-sweep-tokens", CURRENT = "csf-sweep-current";
function tokens() { try { return JSON.parse(localStorage.getItem(TOKENS) || "{}"); } catch { return {}; } }
function keepToken(id, token) {
  const t = tokens(); delete t[id]; t[id] = token;
  const ids = Object.keys(t); for (const old of ids.slice(0, Math.max(0, ids.length - 50))) delete t[old];
  localStorage.setItem(TOKENS, JSON.stringify(t));
}

function say(text) { $("status").textContent = text; }

function showErrors(detail) {
  if (!detail) { $("errors").textContent = ""; return; }
  if (typeof detail === "string") { $("errors").textContent = detail; return; }
  $("errors").textContent = detail.map((d) => (d.field ? d.field + ": " : "") + d.msg).join("\n");
}

async function submit() {
  showErrors(null);
  let body;
  try { body = JSON.parse($("grid").value); } catch (e) { showErrors("the grid is not valid JSON: " + e.message); return; }
  $("run").disabled = true;
  const r = await fetch("/api/sweeps", { method: "POST", headers: { "Content-Type": "application/json" },
                                         body: JSON.stringify(body) });
  const doc = await r.json();
  if (r.status !== 202) { $("run").disabled = false; showErrors(doc.detail); say(`refused (${r.status})`); return; }
  keepToken(doc.id, doc.owner_token);
  show(doc);
}

function show(doc) {
  current = { id: doc.id, axes: doc.axes };
  sessionStorage.setItem(CURRENT, doc.id);
  results = null;
  $("plots").innerHTML = "";
  $("cancel").disabled = !tokens()[doc.id];
  $("csv").href = `/api/sweeps/${doc.id}/results?format=csv`;
  $("json").href = `/api/sweeps/${doc.id}/results`;
  $("csv").hidden = $("json").hidden = false;
  fillAxes(doc.axes);
  follow();
}

// The plot's axes: the swept fields with more than one value but the seeds (averaged over), the
// numeric ones first; a field of names (the preset) is drawn as categories.
function fillAxes(axes) {
  const free = axes.filter((a) => a.name !== "seed" && a.values.length > 1);
  const named = free.filter((a) => !a.numeric && a.values.every((v) => typeof v === "string"));
  const shown = [...free.filter((a) => a.numeric), ...named];
  for (const [sel, idx] of [[$("x"), 0], [$("y"), 1]]) {
    sel.innerHTML = "";
    if (sel.id === "y") sel.add(new Option("(none: lines)", ""));
    for (const a of shown) sel.add(new Option(a.title, a.name));
    if (shown[idx]) sel.value = shown[idx].name;
  }
}

async function follow() {
  clearTimeout(timer);
  if (!current) return;
  const st = await (await fetch(`/api/sweeps/${current.id}`)).json();
  $("progress").value = st.progress;
  const c = st.cells;
  const eta = st.eta_s != null ? `, about ${st.eta_s.toFixed(1)} s left` : "";
  say(`${st.status}: ${c.done} of ${c.total} cells (${c.cached} from the cache, ${c.failed} failed)${eta}` +
      (st.reason ? ` — ${st.reason}` : ""));
  await refresh();
  if (["queued", "running"].includes(st.status)) { timer = setTimeout(follow, 400); return; }
  $("run").disabled = false;
  $("cancel").disabled = true;
  document.body.dataset.sweep = st.status;  // for tests and scripts: the sweep has ended
}

async function refresh() {
  const r = await fetch(`/api/sweeps/${current.id}/results`);
  if (!r.ok) return;
  results = await r.json();
  const metrics = results.columns.filter((c) => c.endsWith("_mean")).map((c) => c.slice(0, -5));
  const sel = $("metric");
  if (sel.options.length !== metrics.length) {
    const keep = sel.value || "detection_delay";
    sel.innerHTML = "";
    for (const m of metrics) sel.add(new Option(m, m));
    sel.value = metrics.includes(keep) ? keep : metrics[0];
  }
  draw();
}

const tick = (v) => (typeof v === "number" ? String(Number(v.toPrecision(6))) : String(v));

function mean(values) {
  const v = values.filter((x) => x !== null && Number.isFinite(x));
  return v.length ? v.reduce((a, b) => a + b, 0) / v.length : null;
}

// The plotted value at (x[, y]) for a pair: the mean over the table rows there (other fields averaged).
function cellValue(rows, pair, metric, xName, xv, yName, yv) {
  return mean(rows.filter((r) => r.filter === pair[0] && r.model === pair[1] && r[xName] === xv &&
                                 (yName === "" || r[yName] === yv)).map((r) => r[metric + "_mean"]));
}

function draw() {
  if (!results || !current) return;
  const metric = $("metric").value, xName = $("x").value, yName = $("y").value;
  const axes = Object.fromEntries(current.axes.map((a) => [a.name, a]));
  const plots = $("plots");
  if (!xName || !axes[xName]) { plots.innerHTML = ""; $("note").textContent = "nothing to plot: only the seeds are swept"; return; }
  const rows = results.rows;
  const pairs = [];
  for (const r of rows) if (!pairs.some((p) => p[0] === r.filter && p[1] === r.model)) pairs.push([r.filter, r.model]);
  const others = current.axes.filter((a) => a.name !== xName && a.name !== yName && a.values.length > 1).map((a) => a.name);
  $("note").textContent = `cell means over trials${others.length ? "; averaged over " + others.join(", ") : ""}` +
                          (results.complete ? "" : " — partial: cells still running");
  const xs = axes[xName].values;
  const ids = pairs.map((p) => `plot-${p[0]}-${p[1] || "none"}`);
  if (plots.children.length !== pairs.length || [...plots.children].some((d, i) => d.id !== ids[i])) {
    plots.innerHTML = "";
    for (const id of ids) { const d = document.createElement("div"); d.id = id; plots.appendChild(d); }
  }
  pairs.forEach((pair, i) => {
    const title = (LABELS[pair[0]] || pair[0]) + (pair[1] ? ` (${pair[1]})` : "");
    const layout = { title: { text: title, font: { size: 14 } }, margin: { l: 60, r: 20, t: 40, b: 50 },
                     xaxis: { title: { text: axes[xName].title }, type: yName || !axes[xName].numeric ? "category" : (axes[xName].log ? "log" : "linear") } };
    let data;
    if (yName && axes[yName]) {
      const ys = axes[yName].values;
      const z = ys.map((yv) => xs.map((xv) => cellValue(rows, pair, metric, xName, xv, yName, yv)));
      layout.yaxis = { title: { text: axes[yName].title }, type: "category" };
      data = [{ type: "heatmap", x: xs.map(tick), y: ys.map(tick), z, colorscale: "Viridis",
                hovertemplate: `${xName}=%{x}<br>${yName}=%{y}<br>${metric}=%{z:.4g}<extra></extra>` }];
    } else {
      data = [{ type: "scatter", mode: "lines+markers", x: axes[xName].numeric ? xs : xs.map(tick), y: xs.map((xv) => cellValue(rows, pair, metric, xName, xv, "", null)) }];
      layout.yaxis = { title: { text: metric } };
    }
    Plotly.react(ids[i], data, layout, { displaylogo: false, responsive: true });
  });
}

async function cancel() {
  if (!current) return;
  $("cancel").disabled = true;
  const r = await fetch(`/api/sweeps/${current.id}`, { method: "DELETE", headers: { "X-Owner-Token": tokens()[current.id] || "" } });
  if (!r.ok) showErrors((await r.json()).detail);
  follow();
}

$("grid").value = JSON.stringify(EXAMPLE, null, 2);
const again = sessionStorage.getItem(CURRENT); // the sweep this tab showed before a reload
if (again) fetch(`/api/sweeps/${again}`).then((r) => (r.ok ? r.json() : null)).then((doc) => { if (doc) { $("run").disabled = ["queued", "running"].includes(doc.status); show(doc); } });
$("run").addEventListener("click", submit);
$("cancel").addEventListener("click", cancel);
for (const id of ["metric", "x", "y"]) $(id).addEventListener("change", draw);
