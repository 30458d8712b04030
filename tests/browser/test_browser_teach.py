"""How it works, explained, in Chromium: the weight stage draws the server's likelihood curve, the
resample stage marks the particles the server counted as copied and says how many survive, the
marks' labels never stack (at contact: wall, truth and observation at one place), rounding noise
reads "keeps its width", and the stage-to-stage transition is off for prefers-reduced-motion."""

from __future__ import annotations

from typing import Any

import pytest
from conftest_web import PageInfo, Server, screenshot, session_of

from app.lessons import load_lessons

pytestmark = [pytest.mark.browser, pytest.mark.server, pytest.mark.slow]

ANIM = "getComputedStyle(document.getElementById({id!r})).animationName"
TRACE = "document.getElementById('chart-a').data.find(t => t.name === {name!r})"
BOXES = """[...document.querySelectorAll('#chart-a .annotation')].map(a => {
  const r = a.getBoundingClientRect(); return [a.textContent, r.left, r.top, r.right, r.bottom]; })"""


def _lesson(p: Any, lesson: str, row: int, stage: int, step: int = 0) -> None:
    p.select_option("#lesson-pick", lesson)
    for k in range(step):
        p.wait_for_function(f"document.querySelector('#lesson-card').dataset.step === '{k}'")
        p.click("#lesson-next")
    p.wait_for_function(
        f"window.csf.stages && window.csf.stages.row === {row - 1} && window.csf.stage === {stage}"
        " && document.getElementById('chart-a').data && document.getElementById('chart-a').data.length > 0",
        timeout=30_000,
    )
    p.evaluate("document.activeElement && document.activeElement.blur()")
    p.wait_for_timeout(500)  # the fade (350 ms) ends


def _next_stage(p: Any, stage: int) -> None:
    p.keyboard.press("ArrowRight")
    p.wait_for_function(f"window.csf.stage === {stage}")
    p.wait_for_timeout(500)  # the fade (350 ms) ends: the labels are where they stay


def _no_overlap(p: Any) -> list[str]:
    boxes = p.evaluate(BOXES)
    for i, a in enumerate(boxes):
        for b in boxes[i + 1 :]:
            inter = min(a[3], b[3]) - max(a[1], b[1]) > 0.5 and min(a[4], b[4]) - max(a[2], b[2]) > 0.5
            assert not inter, f"labels {a[0]!r} and {b[0]!r} overlap: {a[1:]} {b[1:]}"
    return [b[0] for b in boxes]


def test_the_stages_explain_what_the_server_computed(new_page: Any, live_server: Server) -> None:
    info: PageInfo = new_page(width=1366, height=768)
    p = info.page
    p.goto(f"{live_server.url}/?mode=present")
    p.wait_for_function(
        "window.csf && window.csf.run && document.querySelectorAll('#lesson-pick option').length > 1", timeout=30_000
    )
    # The lesson's step that resamples (its claims, checked against the engine, say so), at its weight stage.
    step = load_lessons()["resampling"].steps[0]
    assert step.pair == "nipf/rigid" and step.stage == 2
    _lesson(p, "resampling", step.row(), step.stage)
    sess = session_of(p, live_server)
    st = sess.run_.stages
    assert st is not None and st["pair"] == step.pair and st["row"] == step.row() - 1 and st["resampled"]
    # Drawn == sent: the curve's points are the server's likelihood, on its own axis.
    lk = p.evaluate(TRACE.format(name="position likelihood"))
    assert lk is not None and lk["yaxis"] == "y2"
    assert lk["x"] == st["likelihood"]["x_mm"] and lk["y"] == st["likelihood"]["y"]
    assert p.evaluate("document.getElementById('chart-a').layout.yaxis2.title.text") == "likelihood (1/mm)"
    assert "The dotted curve is that likelihood." in p.locator("#present-caption").inner_text()
    screenshot(p, "teach-weight-likelihood-1366x768")
    _next_stage(p, 3)
    # Normal motion: the move to the next stage is animated (the chart and the caption fade in anew).
    assert p.evaluate(ANIM.format(id="chart-a")) == "csf-stage-in"
    assert p.evaluate(ANIM.format(id="present-caption")) == "csf-stage-in"
    cp = p.evaluate(TRACE.format(name="copied"))
    rs = st["resample"]
    assert cp["x"] == [c["x_mm"] for c in rs["copied"]] and cp["text"] == [f"×{c['copies']}" for c in rs["copied"]]
    assert p.evaluate(TRACE.format(name="position likelihood"))["x"] == [], "the curve belongs to the weight stage"
    assert p.evaluate("document.getElementById('chart-a').layout.yaxis2.visible") is False
    cap = p.locator("#present-caption").inner_text()
    assert f"Only {rs['survivors']} of 150 particles survive" in cap and f"{rs['dropped']} were dropped" in cap, cap
    assert f"up to {rs['copies_max']} times" in cap

    # At contact: SIR's cloud is one point on the wall, the truth and the observation beside it.
    _lesson(p, "sir-collapse", 163, 1, step=1)
    st = sess.run_.stages
    assert st is not None and st["pair"] == "sir/rigid"
    assert (
        "keeps its width (spread below 1e-06 mm: every particle at one place)"
        in p.locator("#present-caption").inner_text()
    )
    assert "narrows" not in p.locator("#present-caption").inner_text()
    assert _no_overlap(p) == ["true wall" if st["wall_label"] == "true wall" else "wall", "truth"]
    # The axis covers the weight: every bar with weight is inside it, and it is no wider than needed.
    e = st["edges_mm"]
    assert e[-1] - e[0] < 1.0, e
    p.emulate_media(reduced_motion="reduce")
    _next_stage(p, 2)
    assert sorted(_no_overlap(p)) == ["observation", "truth", "wall"]
    assert p.evaluate("document.getElementById('chart-a').classList.contains('stage-in')"), "a stage move"
    assert p.evaluate(ANIM.format(id="chart-a")) == "none", "reduced motion: no animation"
    assert p.evaluate(ANIM.format(id="present-caption")) == "none"
    _next_stage(p, 3)
    _no_overlap(p)
    screenshot(p, "teach-contact-resample-1366x768")
    assert info.console_errors == [], info.console_errors
