"""A lesson in Chromium: the lecturer picks one in Present mode and steps through it; each step
runs its own config up to its moment, shows its chart and card, and a follower shows the same
step, with the same run, at the same row."""

from __future__ import annotations

from typing import Any

import pytest
from conftest_web import PageInfo, Server, screenshot

from app.lessons import load_lessons
from csfilter.runner import run

pytestmark = [pytest.mark.browser, pytest.mark.server, pytest.mark.slow]

LESSONS = load_lessons()


def _at_step(p: Any, lesson: str, k: int, row: int, filters: list[str]) -> None:
    p.wait_for_function(
        f"""(() => {{ const c = document.querySelector('#lesson-card');
            return window.csf.run && !c.hidden && c.dataset.lesson === '{lesson}' && c.dataset.step === '{k}'
              && JSON.stringify(window.csf.run.config.filters) === '{str(filters).replace("'", '"').replace(" ", "")}'
              && window.csf.row === {row} && window.csf.data.n >= {row}; }})()""",
        timeout=30_000,
    )


def test_the_lecturer_steps_through_a_lesson_and_a_follower_shows_the_same_step(
    new_page: Any, live_server: Server
) -> None:
    lecturer: PageInfo = new_page(width=1366, height=768)
    lp = lecturer.page
    lp.goto(f"{live_server.url}/?mode=present")
    lp.wait_for_function("window.csf && window.csf.run && window.csf.followToken", timeout=30_000)
    lp.wait_for_function("document.querySelectorAll('#lesson-pick option').length > 6", timeout=15_000)
    names = lp.evaluate("[...document.querySelectorAll('#lesson-pick option')].map(o => o.value).filter(Boolean)")
    assert names == list(LESSONS), names
    follower: PageInfo = new_page(width=1280, height=720)
    fp = follower.page
    fp.goto(f"{live_server.url}/?follow={lp.evaluate('window.csf.followToken')}")
    fp.wait_for_function("window.csf && window.csf.run", timeout=30_000)

    les = LESSONS["state-noise"]
    lp.select_option("#lesson-pick", "state-noise")
    for k, st in enumerate(les.steps):
        if k:
            lp.click("#lesson-next")
        row = st.row()
        for p in (lp, fp):
            _at_step(p, les.id, k, row, list(st.run_config.filters))
            assert p.locator("#lesson-question").inner_text() == st.question
            assert p.locator("#lesson-title").inner_text() == st.title
            assert p.evaluate("document.documentElement.dataset.mode") == "present"
            assert p.evaluate("document.querySelector('#present-chart').value") == st.chart
            assert p.locator("#lesson-pos").inner_text() == f"step {k + 1} of {len(les.steps)}"
        # what the class sees is the engine's run of the step's config: its confidence up to the moment
        ref = run(st.run_config)
        for name in ("sir/rigid", "nspf/rigid"):
            want = [round(float(v), 4) for v in ref.trace(name, "confidence")[:row]]
            for p in (lp, fp):
                got = p.evaluate(f"Array.from(window.csf.data.conf['{name}'].slice(0, {row}))")
                assert got == pytest.approx(want, abs=1e-4), name
    assert lp.locator("#lesson-next").is_disabled() and not lp.locator("#lesson-prev").is_disabled()
    # A student who opens the link late lands on the step the class is at.
    late: PageInfo = new_page(width=1280, height=720)
    late.page.goto(f"{live_server.url}/?follow={lp.evaluate('window.csf.followToken')}")
    last = les.steps[-1]
    _at_step(late.page, les.id, len(les.steps) - 1, last.row(), list(last.run_config.filters))
    assert late.page.locator("#lesson-question").inner_text() == last.question
    assert late.console_errors == [], late.console_errors
    late.page.close()
    assert fp.locator("#lesson-prev").is_disabled() and fp.locator("#lesson-next").is_disabled(), "read-only"

    # A step in stages: "how it works" on the lesson's filter, at its stage, for both.
    les = LESSONS["resampling"]
    st = les.steps[0]
    lp.select_option("#lesson-pick", "resampling")
    for p in (lp, fp):
        _at_step(p, les.id, 0, st.row(), list(st.run_config.filters))
        p.wait_for_function(
            f"window.csf.stages && window.csf.stages.pair === '{st.pair}' && window.csf.stages.row === {st.row() - 1}"
            f" && window.csf.stage === {st.stage}",
            timeout=20_000,
        )
    assert fp.locator("#present-caption").inner_text() == lp.locator("#present-caption").inner_text()
    assert lp.locator("#lesson-prev").is_disabled(), "at the first step: nothing before it"
    lp.evaluate("document.activeElement && document.activeElement.blur()")
    lp.keyboard.press("PageDown")  # a presenter's clicker: the next step
    for p in (lp, fp):
        _at_step(p, les.id, 1, les.steps[1].row(), list(les.steps[1].run_config.filters))
        p.wait_for_function(f"window.csf.stage === {les.steps[1].stage}", timeout=20_000)
    for name, p in (("lecturer", lp), ("follower", fp)):
        h = p.evaluate("document.querySelector('#chart-a').getBoundingClientRect().height")
        # its min-height is 200 px (static/lessons.css); the rectangle comes back in floats, so a chart
        # held at that minimum may read 199.99998 (seen in CI): one layout unit (1/64 px) of rounding
        assert h >= 200 - 1 / 64, f"{name}: the chart beside the lesson's card is {h} px tall"
    screenshot(fp, "lesson-follower")
    # No lesson: the card goes, for the class too.
    lp.select_option("#lesson-pick", "")
    for p in (lp, fp):
        p.wait_for_function("document.querySelector('#lesson-card').hidden", timeout=15_000)
    # The lecturer's own change of a setting leaves the lesson (its card would tell of another run).
    lp.select_option("#lesson-pick", "wall-cutoff")
    for p in (lp, fp):
        p.wait_for_function(
            "document.querySelector('#lesson-card').dataset.lesson === 'wall-cutoff' && !document.querySelector('#lesson-card').hidden",
            timeout=30_000,
        )
    lp.fill("#seed", "3")
    lp.press("#seed", "Enter")
    for p in (lp, fp):
        p.wait_for_function(
            "document.querySelector('#lesson-card').hidden && window.csf.run.config.seed === 3", timeout=30_000
        )
    assert lp.evaluate("window.csf.lesson") is None and lp.locator("#lesson-pick").input_value() == ""
    assert lecturer.console_errors == [], lecturer.console_errors
    assert follower.console_errors == [], follower.console_errors
