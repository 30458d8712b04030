"""The dashboard's modes in real headless Chromium: "how it works" (one step in stages), the
presentation mode at 1280×720, the tuning lab (trials band, metrics, ghost, share link, velocity
and force charts, a recorded log) and an automated accessibility check with axe-core."""

from __future__ import annotations

import json
import struct
import zlib
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from browser_util import axe, gen, menu, need_axe, scene_tree, traces, wait_drawn, wait_new_run
from conftest_web import Server, screenshot, session_of, wait_for

from csfilter.params import RunConfig
from csfilter.runner import run as run_config

pytestmark = [pytest.mark.browser, pytest.mark.server]


# ---------------------------------------------------------------------- how it works
def test_how_it_works_shows_one_step_in_stages_as_the_server_computed_it(dashboard: Any, live_server: Server) -> None:
    info = dashboard(scene=True, width=1366, height=768)
    page = info.page
    page.click('#modes button[data-mode="teach"]')
    page.wait_for_function("window.csf.stages && window.csf.stages.pair === 'nipf/rigid'", timeout=15_000)
    sess = session_of(page, live_server)
    st = sess.run_.stages
    assert st is not None and st["row"] == page.evaluate("window.csf.stages.row")

    # Drawn == sent: the histogram bars are the server's weighted histogram of that stage.
    def bars() -> list[float]:
        return list(page.evaluate("document.getElementById('chart-hist').data.at(-1).y"))

    assert page.evaluate("window.csf.stage") == 1
    np.testing.assert_allclose(bars(), st["stages"][1]["hist"], atol=1e-12)
    for s in st["stages"]:
        assert sum(s["hist"]) == pytest.approx(1.0, abs=1e-4)  # shares of the weight (rounded bins)
    # Predict moves the particles but keeps their weights; weight gives the posterior mean the
    # engine reports for that step (an independent number: the filter's own output).
    pr = sess.run_.teach_pair
    row = st["row"]
    assert st["stages"][1]["ess"] == pytest.approx(st["stages"][0]["ess"], rel=1e-12)
    assert st["stages"][2]["mean_mm"] == pytest.approx(sess.run_.out[pr][row, 1] * 1e3, abs=1e-9)
    caption1 = page.locator("#caption").inner_text()
    assert caption1.startswith("Predict:") and caption1.count(". ") >= 1
    page.keyboard.press("ArrowRight")
    page.wait_for_function("window.csf.stage === 2")
    np.testing.assert_allclose(bars(), st["stages"][2]["hist"], atol=1e-12)
    assert page.locator("#caption").inner_text().startswith("Weight:")
    shapes = page.evaluate("document.getElementById('chart-hist').layout.annotations.map(a => a.text)")
    assert "truth" in shapes and "observation" in shapes
    # The scene's lane holds the stage's particles (as the server drew them for that stage).
    wall = sess.run_.cfg.params.wall

    def lane_is_stage() -> bool:
        tree = scene_tree(page)
        node = tree.get("/csf/lanes/nipf_rigid/particles")
        if not node or not node["points"] or not sess.run_.stage_snaps:
            return False
        x = np.asarray(node["points"], np.float64).reshape(-1, 3)[:, 0]
        ref = (sess.run_.stage_snaps[2][:, 0] - wall) * 1e3
        return x.shape == ref.shape and bool(np.allclose(x, ref, atol=1e-4))

    wait_for(lane_is_stage, timeout=10, what="the scene to show the weighted cloud")
    page.keyboard.press("ArrowRight")
    page.wait_for_function("window.csf.stage === 3")
    assert page.locator("#caption").inner_text().startswith("Resample:")
    # → past the last stage: the next step, from its first stage.
    page.keyboard.press("ArrowRight")
    page.wait_for_function(f"window.csf.stages.row === {row + 1} && window.csf.stage === 1")
    # C: the step into contact.
    page.keyboard.press("c")
    page.wait_for_function("window.csf.stages && window.csf.onset !== null", timeout=15_000)
    on = sess.run_.engine.onset_row
    page.wait_for_function(f"window.csf.stages.row === {on - 1}")
    assert on is not None and page.evaluate("window.csf.row") == on
    st = sess.run_.stages
    assert st is not None and any(s["confidence"] > 0 for s in st["stages"][1:])
    page.keyboard.press("Home")
    page.wait_for_function("window.csf.stages.row === 0")
    page.keyboard.press("End")
    page.wait_for_function("window.csf.row === window.csf.run.steps")
    # The timeline is draggable: a drag seeks.
    tl = page.locator("#timeline")
    box = tl.bounding_box()
    assert box is not None
    page.mouse.click(box["x"] + 0.5 * box["width"], box["y"] + box["height"] / 2)
    page.wait_for_function("Math.abs(window.csf.row - window.csf.run.steps / 2) < 20", timeout=15_000)
    # Space plays the stages by itself.
    page.locator("body").click(position={"x": 5, "y": 700})
    s0 = page.evaluate("[window.csf.stages.row, window.csf.stage]")
    page.keyboard.press("Space")
    page.wait_for_function(
        f"JSON.stringify([window.csf.stages.row, window.csf.stage]) !== '{json.dumps(s0, separators=(',', ':'))}'",
        timeout=5_000,
    )
    page.keyboard.press("Space")
    # The scene shows the stage's cloud: the lane's points are the stage's particles.
    screenshot(page, "how-it-works-1366x768")
    assert info.console_errors == [], info.console_errors


# ---------------------------------------------------------------------- presentation
def _png_size_and_spread(path: Path) -> tuple[int, int, int]:
    data = path.read_bytes()
    w, h = struct.unpack(">II", data[16:24])
    # distinct bytes in the first IDAT chunk: a blank picture has one or two
    i = data.index(b"IDAT")
    n = struct.unpack(">I", data[i - 4 : i])[0]
    raw = zlib.decompressobj().decompress(data[i + 4 : i + 4 + n])
    return w, h, len(set(raw[:200_000]))


def test_presentation_mode_at_1280x720_shows_the_scene_and_one_large_chart(dashboard: Any) -> None:
    info = dashboard(scene=True, width=1280, height=720)
    page = info.page
    page.click("#to-end")
    wait_drawn(page, 500)
    page.click('#modes button[data-mode="present"]')
    page.wait_for_timeout(800)
    res = page.evaluate("""() => {
        const r = (s) => { const e = document.querySelector(s); const b = e.getBoundingClientRect(); return {w: b.width, h: b.height, shown: !!e.offsetParent}; };
        const svg = document.querySelector('#chart-a .main-svg');
        return {scene: r('.scene-panel'), chart: r('#panel-a'), params: r('#main-params'), filters: r('#filters'),
                track: r('#panel-track'), metrics: r('.metrics-panel'),
                tick: parseFloat(getComputedStyle(svg.querySelector('.xtick text')).fontSize),
                play: r('#play')};
    }""")
    assert not res["params"]["shown"] and not res["filters"]["shown"], "the sidebar's controls are hidden"
    assert not res["track"]["shown"] and not res["metrics"]["shown"], "one chart only"
    assert res["play"]["shown"], "playback stays at hand"
    for k in ("scene", "chart"):
        assert res[k]["w"] >= 0.45 * 1280 and res[k]["h"] >= 0.7 * 720, (k, res[k])
    assert res["tick"] >= 17, f"projector type: chart ticks {res['tick']} px"
    page.select_option("#present-chart", "track")
    page.wait_for_function("document.getElementById('chart-a').data.some(t => t.name === 'Kalman')")
    # "How it works" on the projector: the stage histogram large, with its caption.
    page.select_option("#present-chart", "hist")
    page.wait_for_function(
        "window.csf.stages !== null && document.getElementById('chart-a').data.some(t => t.type === 'bar')",
        timeout=15_000,
    )
    cap = page.locator("#present-caption")
    assert cap.is_visible() and cap.inner_text().startswith("Predict:")
    page.keyboard.press("ArrowRight")
    page.wait_for_function("document.querySelector('#present-caption').textContent.startsWith('Weight:')")
    screenshot(page, "presentation-how-it-works-1280x720")
    page.select_option("#present-chart", "track")
    page.wait_for_function("document.getElementById('chart-a').data.some(t => t.name === 'Kalman')")
    path = screenshot(page, "presentation-1280x720")
    w, h, spread = _png_size_and_spread(path)
    assert (w, h) == (1280, 720) and spread > 20
    assert info.console_errors == [], info.console_errors


# ---------------------------------------------------------------------- the tuning lab
def test_lab_trials_band_and_metrics_table_match_the_engine(dashboard: Any, live_server: Server) -> None:
    info = dashboard(scene=False, width=1920, height=1080)
    page = info.page
    g = gen(page)
    page.fill("#trials", "6")
    page.press("#trials", "Enter")
    page.wait_for_function(f"window.csf.gen > {g} && window.csf.run.trials === 6")
    page.click("#to-end")
    wait_drawn(page, 500)
    page.wait_for_function("window.csf.metrics && window.csf.metrics.row === 500")
    cfg = RunConfig.from_dict({**page.evaluate("window.csf.run.config"), "traces": "all"})
    ref = run_config(cfg)
    # The band: p10/p90 over the six trials, per step, as the engine's own traces give them.
    band = page.evaluate("""Object.fromEntries(document.getElementById('chart-a').data
        .filter(t => / p10$| 10–90 %$/.test(t.name)).map(t => [t.name, Array.from(t.y)]))""")
    conf_all = conf_for(ref, "nipf/rigid")
    np.testing.assert_allclose(band["NIPF rigid p10"], np.round(np.quantile(conf_all, 0.1, axis=0), 4), atol=1e-9)
    np.testing.assert_allclose(band["NIPF rigid 10–90 %"], np.round(np.quantile(conf_all, 0.9, axis=0), 4), atol=1e-9)
    # The table: each cell is the engine's per-trial metric summarised over trials.
    cells = page.evaluate("""Object.fromEntries([...document.querySelectorAll('#metrics tbody tr')].map(r =>
        [r.dataset.pair, Object.fromEntries([...r.querySelectorAll('td')].map(c => [c.dataset.metric, c.textContent]))]))""")
    sent = page.evaluate("window.csf.metrics.table")
    for name in ("sir/rigid", "nipf/rigid", "fspf/rigid"):
        f, m = name.split("/")
        per = ref.metrics[(f, m)]
        for key in ("detection_delay", "false_alarm", "rmse_pos_pre", "post_confidence", "drops"):
            v = per[key][np.isfinite(per[key])]
            if v.size:
                assert sent[name][key]["mean"] == pytest.approx(float(v.mean()), rel=1e-9, abs=1e-12), (name, key)
                assert sent[name][key]["p90"] == pytest.approx(float(np.quantile(v, 0.9)), rel=1e-9, abs=1e-12)
        # off-contact confidence: mean confidence while truly not in contact, computed here from the traces.
        contact = np.asarray(ref.traces["truth"]["true_contact"][1:], bool)
        off = conf_for(ref, name)[:, ~contact].mean(axis=1)
        assert sent[name]["off_confidence"]["mean"] == pytest.approx(float(off.mean()), abs=1e-12)
        assert "(" in cells[name]["post_confidence"], "trials > 1: the cell shows the 10–90 % spread"
    assert info.console_errors == [], info.console_errors


def conf_for(ref: Any, name: str) -> np.ndarray:
    from csfilter.filters import OUT_FIELDS

    return np.asarray(ref.traces["every"][name][:, :, OUT_FIELDS.index("confidence")])


def test_lab_ghost_share_link_and_more_charts(dashboard: Any, live_server: Server) -> None:
    info = dashboard(scene=False, width=1600, height=900)
    page = info.page
    page.click("#to-end")
    wait_drawn(page, 500)
    before = traces(page)
    page.click("#ghost")
    g = gen(page)
    page.fill("#seed", "3")
    page.press("#seed", "Enter")
    wait_new_run(page, g)
    page.click("#to-end")
    wait_drawn(page, 500)
    ghost = page.evaluate("""Object.fromEntries(document.getElementById('chart-a').data
        .filter(t => /^ghost /.test(t.name)).map(t => [t.name.slice(6), Array.from(t.y)]))""")
    assert ghost["NIPF rigid"] == before["NIPF rigid"] != traces(page)["NIPF rigid"], "the ghost is the pinned run"
    # Velocity and force charts: truth, Kalman, each filter; FSPF's force estimate.
    page.click('#more-tabs button[data-chart="vel"]')
    page.wait_for_function("document.getElementById('chart-more').data.some(t => t.name === 'Kalman')")
    sess = session_of(page, live_server)
    vel = traces(page, "chart-more")
    np.testing.assert_allclose(vel["truth"], np.round(sess.run_.truth["true_v"] * 1e3, 4), atol=1e-9)
    page.click('#more-tabs button[data-chart="force"]')
    page.wait_for_function("document.getElementById('chart-more').data.some(t => /force estimate/.test(t.name))")
    force = traces(page, "chart-more")
    pr = ("fspf", "rigid")
    np.testing.assert_allclose(force["FSPF rigid: force estimate"], np.round(sess.run_.out[pr][:, 5], 4), atol=1e-9)
    lam = np.asarray(force["contact force λ (truth)"], float)
    assert lam[:100].max() == 0 and lam[-50:].min() > 0, "the wall pushes back only in contact"
    # The share link holds the config: a new tab opened with it runs the same settings.
    url = page.evaluate("location.href")
    assert "#cfg=" in url
    other = dashboard(scene=False, path=url[len(live_server.url) :])
    other.page.wait_for_function("window.csf.run.config.seed === 3", timeout=15_000)
    assert other.page.evaluate("window.csf.run.config") == page.evaluate("window.csf.run.config")
    assert info.console_errors == [] and other.console_errors == [], (info.console_errors, other.console_errors)


def test_lab_runs_an_uploaded_log_through_the_rest_parser(dashboard: Any, live_server: Server, tmp_path: Path) -> None:
    from csfilter.params import Params
    from csfilter.scenario import TrajectoryScenario, load_log, simulate

    traj = simulate(Params(steps=300), trials=1, seed=4)
    lines = ["time,position,force,contact"] + [
        f"{t:.6f},{x:.9f},{r:.9f},{int(c)}"
        for t, x, r, c in zip(traj.time, traj.obs[0], traj.reading[0], traj.true_contact, strict=True)
    ]
    good = tmp_path / "robot.csv"
    good.write_text("\n".join(lines) + "\n")
    info = dashboard(scene=False)
    page = info.page
    g = gen(page)
    menu(page, "#upload-log")
    page.set_input_files("#log-file", str(good))
    page.wait_for_function(f"window.csf.gen > {g} && window.csf.run.source === 'log: robot.csv'", timeout=15_000)
    assert page.evaluate("window.csf.run.steps") == 300
    page.click("#to-end")
    wait_drawn(page, 300)
    sess = session_of(page, live_server)
    ref = run_config(sess.config, TrajectoryScenario(load_log(good)))
    np.testing.assert_allclose(
        traces(page)["NIPF rigid"], np.round(ref.trace("nipf/rigid", "confidence"), 4), atol=1e-9
    )
    # A malformed log: the REST parser's message, line and column, shown in the page.
    bad = tmp_path / "bad.csv"
    bad.write_text("time,position,force\n0,0.0,1\n0.002,abc,1\n")
    menu(page, "#upload-log")
    page.set_input_files("#log-file", str(bad))
    page.wait_for_function("document.querySelector('#status').textContent.includes('line 3')")
    assert "column 'position'" in page.locator("#status").inner_text()
    assert page.evaluate("window.csf.run.source") == "log: robot.csv", "a bad log changes nothing"
    g = gen(page)
    menu(page, "#unlog")
    page.wait_for_function(
        f"window.csf.gen > {g} && window.csf.run.source === 'simulated' && window.csf.run.steps === 500"
    )


# ---------------------------------------------------------------------- accessibility


@pytest.mark.parametrize("mode", ["lab", "teach", "present"])
def test_page_passes_an_axe_core_accessibility_check(dashboard: Any, mode: str) -> None:
    need_axe()
    info = dashboard(scene=False, path=f"/?mode={mode}", width=1366, height=768)
    page = info.page
    page.wait_for_function("window.csf.drawn.gen === window.csf.gen")
    if mode == "teach":
        page.wait_for_function("window.csf.stages !== null", timeout=15_000)
    result = axe(page)
    assert result["passes"] >= 15, "axe ran its rules"
    assert result["violations"] == [], json.dumps(result["violations"], indent=1)
