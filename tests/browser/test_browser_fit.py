"""Issue 26.3, fits every projector: at 1024×768, 1280×720, 1366×768 and 1920×1080, in the lab,
"how it works" and the presentation mode (its "how it works" chart, with the caption), in real
headless Chromium:

- no caption scrolls (``scrollHeight <= clientHeight``: the back row cannot scroll it);
- no chart (nor the 3-D scene's panel) is shorter than 200 px;
- no two labels overlap: the bounding boxes of each chart's tick labels, axis titles and
  annotations as the browser laid them out, each inside its chart; and the scene's labels
  (ticks, lanes, wall, palm), projected with the camera the server framed for the browser's panel,
  each as wide as the browser measures its text at viser's screen size (12 px × its scale);
- axe-core finds no violation (the 3-D scene, viser's own page, excluded).

A screenshot of each goes to test-artifacts/fit-<mode>-<w>x<h>.png.
"""

from __future__ import annotations

import json
from typing import Any

import numpy as np
import pytest
from browser_util import axe, need_axe
from conftest_web import Server, screenshot, session_of

from app.scene import project

pytestmark = [pytest.mark.browser, pytest.mark.server]

SIZES = [(1024, 768), (1280, 720), (1366, 768), (1920, 1080)]
MODES = ["lab", "teach", "present"]
MIN_CHART_PX = 200

# What the page shows, measured as the browser laid it out.
MEASURE = """() => {
  const shown = (e) => !!e && e.offsetParent !== null && e.getClientRects().length > 0;
  const box = (e) => { const r = e.getBoundingClientRect(); return { x: r.left, y: r.top, w: r.width, h: r.height }; };
  const out = { captions: [], charts: [], overlaps: [], outside: [] };
  for (const id of ["caption", "present-caption"]) {
    const e = document.getElementById(id);
    if (shown(e)) out.captions.push({ id, text: e.textContent.length, scroll: e.scrollHeight, client: e.clientHeight });
  }
  for (const e of document.querySelectorAll("main .chart, main .scene-wrap")) {
    if (shown(e)) out.charts.push({ id: e.id || "scene", h: Math.round(box(e).h), w: Math.round(box(e).w), drawn: !!e.data || !e.id });
  }
  const hit = (a, b) => a.x < b.x + b.w - 0.5 && b.x < a.x + a.w - 0.5 && a.y < b.y + b.h - 0.5 && b.y < a.y + a.h - 0.5;
  for (const c of document.querySelectorAll("main .chart")) {
    if (!shown(c) || !c.data) continue;
    const cb = box(c);
    const bs = [...c.querySelectorAll(".xtick text, .ytick text, .annotation-text, .g-xtitle text, .g-ytitle text")]
      .filter((t) => t.textContent.trim() && t.getClientRects().length && box(t).w > 0)
      .map((t) => ({ t: t.textContent.trim(), k: t.classList.contains("annotation-text") ? "annotation" : "axis", b: box(t) }));
    out.labels = (out.labels || 0) + bs.length;
    for (let i = 0; i < bs.length; i++) {
      const b = bs[i].b;
      if (b.x < cb.x - 1 || b.y < cb.y - 1 || b.x + b.w > cb.x + cb.w + 1 || b.y + b.h > cb.y + cb.h + 1) out.outside.push([c.id, bs[i].t]);
      for (let j = i + 1; j < bs.length; j++) if (hit(b, bs[j].b)) out.overlaps.push([c.id, bs[i].k, bs[i].t, bs[j].k, bs[j].t]);
    }
  }
  return out;
}"""

# The scene's labels as the page's viser holds them: text, anchor, screen scale, world position.
SCENE_LABELS = """() => {
  const st = window.__viserSceneTree ? window.__viserSceneTree.getState() : {};
  const pose = window.__viserMutable ? window.__viserMutable.nodePoseData : {};
  const ctx = document.createElement("canvas").getContext("2d");
  const out = [];
  for (const [name, n] of Object.entries(st)) {
    if (!n || !n.message || n.message.type !== "LabelMessage" || n.visibility === false || !pose[name]) continue;
    const p = n.message.props, px = 12 * (p.font_screen_scale || 1);
    ctx.font = `${px}px system-ui, -apple-system, "Segoe UI", Roboto, sans-serif`;
    out.push({ name, text: p.text, anchor: p.anchor, px, w: ctx.measureText(p.text).width, position: pose[name].position });
  }
  return out;
}"""


def _label_boxes(
    labels: list[dict[str, Any]], cam: Any, width: float, height: float
) -> list[tuple[str, float, float, float, float]]:
    pts = np.array([lab["position"] for lab in labels], np.float64)
    ndc = project(pts, np.asarray(cam.position), np.asarray(cam.look_at), float(cam.fov), width / height)
    out = []
    for lab, (nx, ny) in zip(labels, ndc, strict=True):
        if not (np.isfinite(nx) and np.isfinite(ny)):
            continue
        x, y, w, h = (nx + 1) / 2 * width, (1 - ny) / 2 * height, lab["w"], 1.2 * lab["px"]
        vert, horiz = (lab["anchor"] or "center-center").split("-")
        x0 = x - w / 2 if horiz == "center" else x if horiz == "left" else x - w
        y0 = y - h / 2 if vert == "center" else y if vert == "top" else y - h
        out.append((lab["text"], x0, y0, w, h))
    return out


def _overlapping(boxes: list[tuple[str, float, float, float, float]]) -> list[tuple[str, str]]:
    bad = []
    for i, (t1, x1, y1, w1, h1) in enumerate(boxes):
        for t2, x2, y2, w2, h2 in boxes[i + 1 :]:
            if x1 < x2 + w2 and x2 < x1 + w1 and y1 < y2 + h2 and y2 < y1 + h1:
                bad.append((t1, t2))
    return bad


@pytest.mark.parametrize("size", SIZES, ids=[f"{w}x{h}" for w, h in SIZES])
@pytest.mark.parametrize("mode", MODES)
def test_page_fits_the_projector(dashboard: Any, live_server: Server, mode: str, size: tuple[int, int]) -> None:
    need_axe()
    w, h = size
    info = dashboard(path=f"/?mode={mode}", width=w, height=h)
    page = info.page
    page.click("#to-end")
    page.wait_for_function(
        "window.csf.drawn.gen === window.csf.gen && window.csf.drawn.rows === window.csf.run.steps", timeout=30_000
    )
    if mode == "present":
        page.select_option("#present-chart", "hist")
    if mode != "lab":
        # The step into contact: the longest captions (the wall, the truth, the observation).
        page.wait_for_function("window.csf.stages !== null", timeout=15_000)
        page.keyboard.press("c")
        page.wait_for_function("window.csf.stages && window.csf.stages.row === window.csf.row - 1", timeout=15_000)
    page.wait_for_timeout(1200)  # the resize observers' redraws
    shot = f"fit-{mode}-{w}x{h}"
    res = page.evaluate(MEASURE)
    stages = [res]
    if mode != "lab":
        for _ in range(2):  # weight, resample: each stage's caption
            page.keyboard.press("ArrowRight")
            page.wait_for_timeout(400)
            stages.append(page.evaluate(MEASURE))
    screenshot(page, shot)
    for r in stages:
        assert r["captions"] or mode == "lab", "the caption is shown"
        for c in r["captions"]:
            assert c["scroll"] <= c["client"], (
                f"{shot}: caption {c['id']} scrolls ({c['scroll']} px of text in {c['client']} px)"
            )
        short = [c for c in r["charts"] if c["h"] < MIN_CHART_PX]
        assert not short, f"{shot}: charts shorter than {MIN_CHART_PX} px: {short}"
        assert all(c["drawn"] for c in r["charts"]), r["charts"]
        assert r["labels"] >= 8, "the labels were found"
        assert not r["outside"], f"{shot}: labels cut by their chart: {r['outside']}"
        # The histogram's wall/truth/observation markers too (issue 26.2: "labels that never stack").
        assert not r["overlaps"], f"{shot}: labels overlap: {r['overlaps']}"
    # The scene's labels, as drawn for this panel.
    sess = session_of(page, live_server)
    frame = next(fr for fr in page.frames if "/viser/" in fr.url)
    labels = frame.evaluate(SCENE_LABELS)
    assert len([lab for lab in labels if "/ticks/" in lab["name"]]) >= 5, labels
    view = next(iter(sess.views.values()))
    panel = page.locator("#scene").bounding_box()
    assert panel is not None
    boxes = _label_boxes(labels, view.client.camera, panel["width"], panel["height"])
    assert not _overlapping(boxes), f"{shot}: scene labels overlap: {_overlapping(boxes)}"
    # axe-core, at this size and in this mode.
    result = axe(page)
    assert result["passes"] >= 15, "axe ran its rules"
    assert result["violations"] == [], json.dumps(result["violations"], indent=1)
    print(
        shot,
        json.dumps(
            {
                "captions": [(c["id"], c["scroll"], c["client"]) for r in stages for c in r["captions"]],
                "min_chart": min(c["h"] for r in stages for c in r["charts"]),
                "axe": result["passes"],
            }
        ),
    )
    assert info.console_errors == [], info.console_errors


# The histogram's marks' labels (wall, truth, observation) as the browser laid them out: each
# label's box, and every pair of them that overlaps.
HIST_LABELS = """() => {
  const c = [...document.querySelectorAll("main .chart")].find((e) => e.offsetParent && e.data && e.data.some((t) => t.type === "bar"));
  if (!c) return null;
  const bs = [...c.querySelectorAll(".annotation-text")].filter((t) => t.textContent.trim() && t.getBoundingClientRect().width > 0)
    .map((t) => { const r = t.getBoundingClientRect(); return { t: t.textContent.trim(), x: r.left, y: r.top, w: r.width, h: r.height }; });
  const over = [];
  for (let i = 0; i < bs.length; i++) for (let j = i + 1; j < bs.length; j++) {
    const a = bs[i], b = bs[j];
    if (a.x < b.x + b.w - 0.5 && b.x < a.x + a.w - 0.5 && a.y < b.y + b.h - 0.5 && b.y < a.y + a.h - 0.5) over.push([a.t, b.t]);
  }
  return { labels: bs.map((b) => `${b.t}@${Math.round(b.x)},${Math.round(b.y)}+${Math.round(b.w)}`), over, step: window.csf.stages && window.csf.stages.row, stage: window.csf.stage };
}"""


@pytest.mark.parametrize("size", [(1024, 768), (1280, 720)], ids=["1024x768", "1280x720"])
@pytest.mark.parametrize("mode", ["teach", "present"])
def test_histogram_marks_never_overlap(dashboard: Any, mode: str, size: tuple[int, int]) -> None:
    """Issue 26.2/26.3: the wall, truth and observation labels at every stage of the steps around
    the contact (where the three marks crowd together), at the widths where they used to stack."""
    w, h = size
    # Opened wider, then resized: the labels are placed for the width the chart has now.
    info = dashboard(path=f"/?mode={mode}", width=1600, height=900, scene=False)
    page = info.page
    if mode == "present":
        page.select_option("#present-chart", "hist")
    page.wait_for_function("window.csf.stages !== null", timeout=15_000)
    page.keyboard.press("c")
    page.wait_for_function("window.csf.stages && window.csf.stages.row === window.csf.row - 1", timeout=15_000)
    page.set_viewport_size({"width": w, "height": h})
    page.wait_for_timeout(600)  # the resize observers' redraws
    r = page.evaluate(HIST_LABELS)
    assert r is not None and not r["over"], f"{w}x{h} after a resize: the histogram's labels overlap: {r}"
    for _ in range(3 * 3):  # three steps back, by stage
        page.keyboard.press("ArrowLeft")
        page.wait_for_timeout(150)
    seen, three = [], 0
    for _ in range(3 * 7):  # seven steps forward, every stage
        page.keyboard.press("ArrowRight")
        page.wait_for_timeout(150)
        page.wait_for_function("window.csf.stages && window.csf.stages.row === window.csf.row - 1", timeout=15_000)
        page.wait_for_timeout(100)
        r = page.evaluate(HIST_LABELS)
        assert r is not None
        seen.append(r)
        three += len(r["labels"]) == 3
    assert three >= 3, f"the three marks were shown together: {seen}"
    bad = [r for r in seen if r["over"]]
    assert not bad, f"{w}x{h}: the histogram's labels overlap: {bad}"
    assert info.console_errors == [], info.console_errors
