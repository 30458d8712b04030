"""The baseline detectors on the dashboard and the lab's scores, in real headless Chromium.

What is drawn (Plotly's ``gd.data`` read in the page) is compared with what the page was sent and
with a REST run of the same config (POST /api/runs): the baselines' lanes on the confidence chart
(a binary detector's 0/1 confidence as a step), their rows in the metrics table, the toggle that
hides and shows them (in the lab and in Present mode, where a follower follows it), the share
link that carries the detectors run and whether they are shown, and the lab's event ROC and reliability diagram against the result's scores.
Screenshots go to test-artifacts/.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest
from browser_util import baseline_traces, gen, menu, run_to_end, traces, wait_drawn, wait_new_run
from conftest_web import Server, screenshot, session_of
from server_util import OWNER, poll

pytestmark = [pytest.mark.browser, pytest.mark.server]

BASELINES = ["position", "force", "cusum", "imm"]


def rest_run(server: Server, config: dict[str, Any]) -> dict[str, Any]:
    """The result of ``config`` run through POST /api/runs (answered at once, or polled)."""
    with httpx.Client(base_url=server.url, headers=OWNER, timeout=120) as c:
        r = c.post("/api/runs", json=config)
        assert r.status_code in (200, 202), r.text
        if r.status_code == 202:
            st = poll(c, r.headers["location"], {"done", "failed", "cancelled"}, timeout=120)[-1]
            assert st["status"] == "done", st
            r = c.get(f"{r.headers['location']}/result")
        doc: dict[str, Any] = r.json()
        return doc


def finished(page: Any) -> dict[str, Any]:
    """Run to the end; the config the page shows, once its charts and metrics hold every step."""
    run_to_end(page)
    page.wait_for_function("window.csf.metrics && window.csf.metrics.row === window.csf.run.steps")
    cfg: dict[str, Any] = page.evaluate("window.csf.run.config")
    return cfg


def visible(page: Any, div: str = "chart-a") -> dict[str, Any]:
    data: dict[str, Any] = page.evaluate(
        f"Object.fromEntries(document.getElementById('{div}').data.map(t => [t.name, t.visible]))"
    )
    return data


def test_the_baselines_are_lanes_beside_the_filters_as_the_rest_run_computes_them(
    dashboard: Any, live_server: Server
) -> None:
    info = dashboard(scene=False, width=1600, height=900)
    page = info.page
    cfg = finished(page)
    run = page.evaluate("window.csf.run")
    assert [b["name"] for b in run["baselines"]] == cfg["baselines"] == BASELINES
    doc = rest_run(live_server, cfg)
    assert doc["config"] == cfg
    drawn = baseline_traces(page)
    sent = page.evaluate(
        "Object.fromEntries(Object.entries(window.csf.data.bconf).map(([k, v]) => [k, Array.from(v)]))"
    )
    time_s = np.round(np.asarray(doc["traces"]["time"], float), 6)
    for b in run["baselines"]:
        name = b["name"]
        t = drawn[b["label"]]
        want = np.round(np.asarray(doc["traces"]["single"][name]["confidence"], float), 4)  # the wire's rounding
        assert len(t["y"]) == len(sent[name]) == 500
        np.testing.assert_allclose(t["y"], sent[name], rtol=0, atol=1e-12)  # drawn == sent
        np.testing.assert_allclose(t["y"], want, rtol=0, atol=1e-12)  # == the REST run's lane
        np.testing.assert_allclose(t["x"], time_s, rtol=0, atol=1e-12)
        assert t["visible"] is True and t["line"]["color"] == b["color"] and t["line"]["dash"] == b["dash"]
        # a binary detector's confidence is 0 or 1, drawn as a step; the IMM's is a probability, a line
        assert b["binary"] == doc["baselines"]["detectors"][name]["binary"]
        assert t["line"]["shape"] == ("hv" if b["binary"] else "linear")
        if b["binary"]:
            assert set(t["y"]) <= {0.0, 1.0}
    assert len({b["dash"] for b in run["baselines"]}) == 4, "each baseline has a line style of its own"
    assert not {b["dash"] for b in run["baselines"]} & {p["dash"] for p in run["pairs"]}, "and none is a filter's"
    # the filters' lanes are still there, unchanged in number
    assert set(traces(page)) == {"truth: in contact", *(p["label"] for p in run["pairs"])}
    # the legend: one item per baseline, after the filters'
    keys = page.evaluate("[...document.querySelectorAll('#legend .item')].map(b => b.dataset.key)")
    assert keys[: len(run["pairs"]) + 4] == [p["name"] for p in run["pairs"]] + BASELINES
    # the metrics table: a row per baseline, its cells the REST result's metrics summarised over trials
    rows = page.evaluate("[...document.querySelectorAll('#metrics tbody tr')].map(r => r.dataset.pair)")
    assert rows == [p["name"] for p in run["pairs"]] + [*BASELINES, "kalman"]
    table = page.evaluate("window.csf.metrics.table")
    for name in BASELINES:
        checked = [k for k in table[name] if k in doc["metrics"][name]]
        assert {"detection_delay", "false_alarm", "post_confidence"} <= set(checked)
        for k in checked:
            assert table[name][k] == doc["metrics"][name][k], (name, k)
    screenshot(page, "dashboard-baselines-1600x900")
    assert info.console_errors == [], info.console_errors


def test_the_baselines_toggle_hides_and_shows_their_lanes(dashboard: Any, live_server: Server) -> None:
    info = dashboard(scene=False, width=1366, height=768)
    page = info.page
    finished(page)
    labels = {b["name"]: b["label"] for b in page.evaluate("window.csf.run.baselines")}
    filters = [p["label"] for p in page.evaluate("window.csf.run.pairs")]
    box = page.locator("#show-baselines")
    assert box.is_visible() and box.is_checked()
    page.uncheck("#show-baselines")
    page.wait_for_function("window.csf.hidden.has('baselines')")
    vis = visible(page)
    assert all(vis[labels[n]] == "legendonly" for n in BASELINES), vis
    assert all(vis[f] is True for f in filters), "the filters' lanes stay"
    assert page.locator("#legend .item.baseline").count() == 0
    assert page.locator("#metrics tr.baseline").count() == 0
    # the choice goes to the session (a class following it sees the same)
    sess = session_of(page, live_server)
    assert "baselines" in sess.ui.get("hidden", [])
    # a change of settings keeps them hidden
    g = gen(page)
    page.fill("#seed", "4")
    page.press("#seed", "Enter")
    wait_new_run(page, g)
    vis = visible(page)
    assert all(vis[labels[n]] == "legendonly" for n in BASELINES), vis
    page.check("#show-baselines")
    page.wait_for_function("!window.csf.hidden.has('baselines')")
    wait_drawn(page)
    vis = visible(page)
    assert all(vis[labels[n]] is True for n in BASELINES), vis
    assert page.locator("#legend .item.baseline").count() == 4
    # one baseline on its own: its legend item hides it alone
    page.click('#legend .item[data-key="cusum"]')
    page.wait_for_function("window.csf.hidden.has('cusum')")
    vis = visible(page)
    assert vis[labels["cusum"]] == "legendonly" and vis[labels["imm"]] is True
    assert info.console_errors == [], info.console_errors


def _kept(*cols: list[Any]) -> list[int]:
    return [i for i in range(len(cols[0])) if all(c[i] is not None for c in cols)]


def test_the_lab_draws_each_lanes_roc_and_reliability_from_the_runs_scores(dashboard: Any, live_server: Server) -> None:
    info = dashboard(scene=False, width=1920, height=1080)
    page = info.page
    g = gen(page)
    page.select_option("#preset", "physical-like")
    wait_new_run(page, g)
    g = gen(page)
    page.fill("#trials", "3")
    page.press("#trials", "Enter")
    page.wait_for_function(f"window.csf.gen > {g} && window.csf.run.trials === 3")
    cfg = finished(page)
    doc = rest_run(live_server, cfg)
    scores = doc["scores"]
    run = page.evaluate("window.csf.run")
    lanes = [(p["name"], p["label"]) for p in run["pairs"]] + [(b["name"], b["label"]) for b in run["baselines"]]
    assert {n for n, _ in lanes} == set(scores)
    # the event ROC: recall against false alarms per second over each lane's threshold grid
    page.click('#more-tabs button[data-chart="roc"]')
    page.wait_for_function("document.getElementById('chart-more').data.some(t => / ROC$/.test(t.name))")
    roc = page.evaluate("""Object.fromEntries(document.getElementById('chart-more').data
        .map(t => [t.name, {x: Array.from(t.x), y: Array.from(t.y), c: t.customdata ? Array.from(t.customdata) : null}]))""")
    points = 0
    for name, label in lanes:
        s = scores[name]["roc"]
        i = _kept(s["false_rate"], s["recall"])
        d = roc[f"{label}: ROC"]
        np.testing.assert_allclose(d["x"], [s["false_rate"][k] for k in i], rtol=0, atol=1e-12)
        np.testing.assert_allclose(d["y"], [s["recall"][k] for k in i], rtol=0, atol=1e-12)
        np.testing.assert_allclose(d["c"], [s["thresholds"][k] for k in i], rtol=0, atol=1e-12)
        op = scores[name]["at_false_rate"]
        if op is None:
            assert f"{label}: operating point" not in roc
            continue
        points += 1
        star = roc[f"{label}: operating point"]
        assert star["x"] == pytest.approx([op["false_rate"]], abs=1e-12)
        assert star["y"] == pytest.approx([op["recall"]], abs=1e-12)
        assert star["c"] == pytest.approx([op["threshold"]], abs=1e-12)
    assert points >= 3, "most lanes have an operating point at <= 1 false alarm/s"
    budget = page.evaluate(
        "document.getElementById('chart-more').layout.shapes.filter(s => s.xref === 'x' && s.x0 === s.x1).map(s => s.x0)"
    )
    assert budget == [1.0], "the false-alarm budget of the operating point is marked"
    screenshot(page, "lab-roc-1920x1080")
    # the reliability diagram: observed contact frequency against mean confidence, per bin with rows
    page.click('#more-tabs button[data-chart="reliability"]')
    page.wait_for_function("document.getElementById('chart-more').data.some(t => / reliability$/.test(t.name))")
    rel = page.evaluate("""Object.fromEntries(document.getElementById('chart-more').data
        .map(t => [t.name, {x: Array.from(t.x), y: Array.from(t.y), c: Array.from(t.customdata)}]))""")
    for name, label in lanes:
        r = scores[name]["reliability"]
        k = [j for j in _kept(r["confidence"], r["frequency"]) if r["count"][j] > 0]
        d = rel[f"{label}: reliability"]
        np.testing.assert_allclose(d["x"], [r["confidence"][j] for j in k], rtol=0, atol=1e-12)
        np.testing.assert_allclose(d["y"], [r["frequency"][j] for j in k], rtol=0, atol=1e-12)
        assert d["c"] == [r["count"][j] for j in k]
    diagonal = page.evaluate(
        "document.getElementById('chart-more').layout.shapes.map(s => [s.x0, s.y0, s.x1, s.y1, s.xref, s.yref])"
    )
    assert [0, 0, 1, 1, "x", "y"] in diagonal, "the diagonal of a calibrated lane is drawn"
    screenshot(page, "lab-reliability-1920x1080")
    # the selected lanes only: a hidden filter and the hidden baselines leave the charts
    page.click('#legend .item[data-key="nipf/rigid"]')
    page.uncheck("#show-baselines")
    page.wait_for_function(
        "!document.getElementById('chart-more').data.some(t => /^NIPF rigid|^CUSUM/.test(t.name))"
        " && document.getElementById('chart-more').data.some(t => /^SIR rigid/.test(t.name))"
    )
    assert info.console_errors == [], info.console_errors


BASELINE_LANES = "document.getElementById('chart-a').data.filter(t => t.legendgroup === 'baselines')"


def lanes_shown(page: Any, shown: bool) -> None:
    """Until the confidence chart draws the baselines' lanes shown (or hidden: legend only)."""
    want = "true" if shown else "'legendonly'"
    page.wait_for_function(f"{BASELINE_LANES}.length > 0 && {BASELINE_LANES}.every(t => t.visible === {want})")


def test_present_mode_has_the_baselines_checkbox_and_a_follower_follows_it(new_page: Any, live_server: Server) -> None:
    lecturer = new_page(width=1280, height=720)
    lp = lecturer.page
    lp.goto(f"{live_server.url}/?mode=present")
    lp.wait_for_function("window.csf && window.csf.run && window.csf.followToken", timeout=30_000)
    follower = new_page(width=1280, height=720)
    fp = follower.page
    fp.goto(f"{live_server.url}/?follow={lp.evaluate('window.csf.followToken')}")
    fp.wait_for_function("window.csf && window.csf.run && window.csf.mode === 'present'", timeout=30_000)
    labels = sorted(b["label"] for b in lp.evaluate("window.csf.run.baselines"))
    assert len(labels) == len(BASELINES)
    for p in (lp, fp):
        box = p.locator("#show-baselines")
        assert box.is_visible() and box.is_checked(), "Present mode shows the Baselines checkbox, as the lab does"
        lanes_shown(p, True)
        assert sorted(baseline_traces(p)) == labels
    screenshot(lp, "present-baselines-checkbox-1280x720")
    lp.uncheck("#show-baselines")
    for p in (lp, fp):  # the lecturer's choice, and the class sees it: lanes, legend and the checkbox itself
        p.wait_for_function("window.csf.hidden.has('baselines') && !document.querySelector('#show-baselines').checked")
        lanes_shown(p, False)
        vis = visible(p)
        assert all(vis[p_["label"]] is True for p_ in p.evaluate("window.csf.run.pairs")), "the filters' lanes stay"
        assert p.locator("#legend .item.baseline").count() == 0
    lp.check("#show-baselines")
    for p in (lp, fp):
        p.wait_for_function("!window.csf.hidden.has('baselines') && document.querySelector('#show-baselines').checked")
        lanes_shown(p, True)
        assert p.locator("#legend .item.baseline").count() == len(BASELINES)
    assert lecturer.console_errors == [] and follower.console_errors == [], (
        lecturer.console_errors,
        follower.console_errors,
    )


def test_the_share_link_carries_the_baselines_and_restores_them(
    dashboard: Any, live_server: Server, tmp_path: Path
) -> None:
    info = dashboard(scene=False, width=1366, height=768)
    page = info.page
    # A config with two of the four detectors, one knob fixed by hand: the page has no control for
    # them, so they come from a config file (as "Load config" does).
    cfg = {
        **page.evaluate("window.csf.run.config"),
        "seed": 2,
        "baselines": ["cusum", "imm"],
        "baseline_params": {"cusum": {"threshold": 2.5}},
    }
    path = tmp_path / "two-detectors.json"
    path.write_text(json.dumps(cfg))
    g = gen(page)
    page.click("#file-menu summary")
    with page.expect_file_chooser() as chooser:
        page.click("#load-config")
    chooser.value.set_files(str(path))
    page.wait_for_function(f"window.csf.gen > {g} && window.csf.run.config.seed === 2", timeout=15_000)
    shared = page.evaluate("window.csf.run.config")
    assert shared["baselines"] == ["cusum", "imm"] and shared["baseline_params"] == {"cusum": {"threshold": 2.5}}
    page.uncheck("#show-baselines")
    page.wait_for_function("window.csf.hidden.has('baselines')")
    lanes_shown(page, False)
    menu(page, "#share")
    page.wait_for_function("window.csf.copied && window.csf.copied.includes('#cfg=')")
    url = page.evaluate("window.csf.copied")
    # The link opened in a new browser (no session, no storage of the first tab): the same run.
    other = dashboard(scene=False, path=url[len(live_server.url) :])
    op = other.page
    op.wait_for_function("window.csf.run.config.seed === 2", timeout=15_000)
    assert op.evaluate("window.csf.run.config") == shared
    assert [b["name"] for b in op.evaluate("window.csf.run.baselines")] == ["cusum", "imm"]
    assert op.evaluate("[...window.csf.hidden]") == page.evaluate("[...window.csf.hidden]") == ["baselines"]
    assert not op.locator("#show-baselines").is_checked()
    lanes_shown(op, False)
    want = sorted(b["label"] for b in page.evaluate("window.csf.run.baselines"))
    assert len(want) == 2 and sorted(baseline_traces(op)) == sorted(baseline_traces(page)) == want
    assert "baselines" in session_of(op, live_server).ui.get("hidden", []), "the restored choice reaches its session"
    # Shown again, the link says so: a tab opened with it shows the lanes.
    page.check("#show-baselines")
    page.wait_for_function("!window.csf.hidden.has('baselines')")
    menu(page, "#share")
    page.wait_for_function(f"window.csf.copied && window.csf.copied !== {url!r}")
    third = dashboard(scene=False, path=page.evaluate("window.csf.copied")[len(live_server.url) :])
    third.page.wait_for_function("window.csf.run.config.seed === 2", timeout=15_000)
    assert third.page.evaluate("window.csf.run.config") == shared
    assert third.page.locator("#show-baselines").is_checked()
    lanes_shown(third.page, True)
    assert info.console_errors == other.console_errors == third.console_errors == [], (
        info.console_errors,
        other.console_errors,
        third.console_errors,
    )
