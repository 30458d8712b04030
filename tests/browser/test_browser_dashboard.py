"""The dashboard in real headless Chromium (Debian ``chromium`` driven by Python playwright).

The page loads with no console errors and no request leaving the server (offline); moving the K
slider and a noise slider changes the confidence chart — only for the filters the parameter
enters; an invalid value is shown next to its control; changing the filter choice changes the
traces and the scene's lanes; the 3-D scene (read from viser's own scene tree in the page) holds
the wall, the palm and the particles the server computed; two tabs stay independent; exports
give what the CLI accepts. Screenshots go to test-artifacts/.
"""

from __future__ import annotations

import json
import statistics
import time
from typing import Any

import numpy as np
import pytest
from browser_util import (
    click_slider,
    gen,
    menu,
    run_to_end,
    scene_tree,
    traces,
    wait_drawn,
    wait_new_run,
)
from conftest_web import ARTIFACTS, Server, screenshot, wait_for

from csfilter.filters import VARIANTS

pytestmark = [pytest.mark.browser, pytest.mark.server]

LATENCIES_MS: list[float] = []


# ---------------------------------------------------------------------- helpers
def last_latency(page: Any) -> float:
    page.wait_for_function("window.csf.latencies.length > 0 && window.csf.pending === null", timeout=15_000)
    ms = float(page.evaluate("window.csf.latencies[window.csf.latencies.length - 1]"))
    LATENCIES_MS.append(ms)
    return ms


def lanes(tree: dict[str, Any]) -> set[str]:
    return {k.split("/")[3] for k in tree if k.startswith("/csf/lanes/") and k.endswith("/particles")}


# ---------------------------------------------------------------------- tests
def test_page_loads_offline_without_console_errors(dashboard: Any, live_server: Server) -> None:
    info = dashboard(width=1600, height=900)
    page = info.page
    # Each filter's one-line description from the paper is on the page, beside its checkbox.
    for v in VARIANTS.values():
        desc = page.locator(f'.filter[data-filter="{v.name}"] .desc')
        assert desc.is_visible() and desc.inner_text() == v.description
    page.click("#play")
    wait_drawn(page, 500)
    page.wait_for_function("window.csf.playing === false")
    conf = traces(page)
    assert set(conf) == {"truth: in contact", "SIR rigid", "NIPF rigid", "NSPF rigid", "PJPF rigid", "FSPF rigid"}
    assert all(len(y) == 500 for y in conf.values())
    onset = page.evaluate("window.csf.onset")
    assert onset is not None and 0.2 < onset < 0.5  # u = 2 N, m = 2 kg, 50 mm: t = sqrt(2·0.05/1) ≈ 0.316 s
    shapes = page.evaluate("document.getElementById('chart-a').layout.shapes.map(s => s.x0)")
    assert onset in shapes, "the true contact onset is marked on the confidence chart"
    screenshot(page, "dashboard-light-1600x900")
    for view in ("wall", "top", "approach"):
        page.click(f'#views button[data-view="{view}"]')
    page.click("#theme")
    page.wait_for_timeout(600)
    assert page.evaluate("document.documentElement.dataset.theme") == "dark"
    screenshot(page, "dashboard-dark-1600x900")
    page.click("#theme")
    # window.csf is a read-only view for tests: nothing can be set or added through it.
    seen = page.evaluate("""() => {
        const gen = window.csf.gen;
        try { window.csf.gen = -7; } catch (e) {}
        try { window.csf.extra = 1; } catch (e) {}
        return {frozen: Object.isFrozen(window.csf), gen: window.csf.gen === gen, extra: 'extra' in window.csf};
    }""")
    assert seen == {"frozen": True, "gen": True, "extra": False}, seen
    assert info.outside_requests == [], f"the page asked for outside resources: {info.outside_requests}"
    assert info.console_errors == [], info.console_errors


@pytest.mark.timed
def test_k_and_noise_sliders_change_the_confidence_chart(dashboard: Any) -> None:
    info = dashboard(width=1600, height=900)
    page = info.page
    g = gen(page)
    page.click('#models label:has(input[value="both"])')
    wait_new_run(page, g)
    t0 = time.perf_counter()
    run_to_end(page)
    end_ms = (time.perf_counter() - t0) * 1e3  # the same 500 steps computed and drawn: this machine's baseline
    base = traces(page)
    assert "NIPF compliant" in base and "NIPF rigid" in base
    # K enters only the compliant contact model.
    g = gen(page)
    click_slider(page, "stiffness", 0.62)
    wait_new_run(page, g, rows=500)
    ms = last_latency(page)
    after_k = traces(page)
    k = page.evaluate("window.csf.values.stiffness")
    assert k != 1e4
    assert any(after_k[f"{f} compliant"] != base[f"{f} compliant"] for f in ("NIPF", "NSPF", "FSPF"))
    for f in ("SIR", "NIPF", "NSPF", "PJPF", "FSPF"):
        assert after_k[f"{f} rigid"] == base[f"{f} rigid"], f"K changed the rigid {f} curve"
    # 1.5 s on an idle machine; on a loaded one no more than twice what running to the end took here
    assert ms < max(1500, 2 * end_ms + 500), f"slider to chart took {ms:.0f} ms (running to the end: {end_ms:.0f} ms)"
    # The input noise enters NIPF only: FSPF's F/T likelihood width is a parameter of its own.
    g = gen(page)
    click_slider(page, "input_noise", 0.55)
    wait_new_run(page, g, rows=500)
    last_latency(page)
    after_n = traces(page)
    assert after_n["NIPF rigid"] != after_k["NIPF rigid"]
    for f in ("SIR", "NSPF", "PJPF", "FSPF"):
        assert after_n[f"{f} rigid"] == after_k[f"{f} rigid"]
    # The observation noise enters every filter's likelihood.
    g = gen(page)
    click_slider(page, "obs_noise", 0.8)
    wait_new_run(page, g, rows=500)
    last_latency(page)
    after_o = traces(page)
    assert all(after_o[n] != after_n[n] for n in after_o if n != "truth: in contact")
    assert info.console_errors == [], info.console_errors
    ARTIFACTS.mkdir(exist_ok=True)
    (ARTIFACTS / "latency.txt").write_text(
        f"slider -> chart latency (input event to charts redrawn with the full new run, 10 pairs x 150 particles x 500 steps): "
        f"median {statistics.median(LATENCIES_MS):.0f} ms, max {max(LATENCIES_MS):.0f} ms over {len(LATENCIES_MS)} changes\n"
    )


def test_invalid_value_is_shown_next_to_its_control(dashboard: Any, live_server: Server) -> None:
    info = dashboard(width=1600, height=900)
    page = info.page
    g = gen(page)
    page.click('#models label:has(input[value="compliant"])')
    wait_new_run(page, g)
    run_to_end(page)
    before = traces(page)
    g = gen(page)
    box = page.locator('.param[data-param="stiffness"] input[type=number]')
    box.scroll_into_view_if_needed()
    box.fill("1e8")
    box.press("Enter")
    err = page.locator('.param[data-param="stiffness"] .error')
    err.wait_for(state="visible", timeout=10_000)
    assert "unstable" in err.inner_text() and "K <" in err.inner_text()
    assert "invalid" in (page.locator('.param[data-param="stiffness"]').get_attribute("class") or "")
    assert float(box.input_value()) == 1e8, "the value the user typed stays: shown as invalid, not clamped"
    assert gen(page) == g and traces(page) == before, "an invalid value must not change the run"
    assert "Not applied" in page.locator("#status").inner_text()
    screenshot(page, "dashboard-invalid-K")
    # Out of the schema's range: the schema's message.
    box2 = page.locator('.param[data-param="obs_noise"] input[type=number]')
    box2.fill("5")
    box2.press("Enter")
    page.wait_for_function("Object.keys(window.csf.errors).some(k => k === 'params.obs_noise')")
    assert "allowed range" in page.locator('.param[data-param="obs_noise"] .error').inner_text()
    box2.fill("0.0005")
    box2.press("Enter")
    box.fill("20000")
    box.press("Enter")
    wait_new_run(page, g)
    page.wait_for_function("Object.keys(window.csf.errors).length === 0")
    assert err.inner_text() == ""
    assert info.console_errors == [], info.console_errors


def test_filter_choice_changes_traces_and_scene(dashboard: Any) -> None:
    info = dashboard(width=1600, height=900)
    page = info.page
    run_to_end(page)
    wait_for(
        lambda: lanes(scene_tree(page)) == {"sir_rigid", "nipf_rigid", "nspf_rigid", "pjpf_rigid", "fspf_rigid"},
        what="five lanes in the scene",
    )
    g = gen(page)
    for f in ("sir", "nspf", "pjpf"):
        page.click(f'.filter[data-filter="{f}"] input')
    page.wait_for_function("window.csf.run.pairs.length === 2")
    wait_new_run(page, g, rows=500)
    assert set(traces(page)) == {"truth: in contact", "NIPF rigid", "FSPF rigid"}
    assert set(traces(page, "chart-more")) == {"NIPF rigid", "FSPF rigid"}
    wait_for(
        lambda: lanes(scene_tree(page)) == {"nipf_rigid", "fspf_rigid"}, what="the scene to follow the filter choice"
    )
    legend = page.locator("#legend").inner_text()
    assert "NIPF rigid" in legend and "SIR rigid" not in legend
    assert info.console_errors == [], info.console_errors


def test_scene_holds_wall_palm_and_the_servers_particles(dashboard: Any, live_server: Server) -> None:
    info = dashboard(width=1600, height=900)
    page = info.page
    run_to_end(page)
    sid = page.evaluate("window.csf.sid")
    sess = live_server.manager.get(sid)
    assert sess is not None and len(sess.views) == 1

    def settled() -> dict[str, Any] | None:
        tree = scene_tree(page)
        palm = tree.get("/csf/truth", {}).get("position")
        return tree if palm is not None and abs(palm[0]) < 0.5 else None

    tree = wait_for(settled, timeout=10, what="the palm to reach the wall in the scene")
    for name in ("/csf/wall", "/csf/palm", "/csf/truth", "/csf/grid"):
        assert name in tree, name
    assert tree["/csf/wall"]["type"] == "BoxMessage"
    r = sess.run_
    for pair in r.pairs:
        node = tree[f"/csf/lanes/{pair[0]}_{pair[1]}/particles"]
        pts = np.asarray(node["points"], np.float64).reshape(-1, 3)
        assert pts.shape == (len(r.shown), 3)
        # Scene X is (x − x_w) in mm; float32 on the wire: 1e-4 mm is well above its rounding at |X| < 100.
        np.testing.assert_allclose(pts[:, 0], (r.snaps[pair][:, 0] - r.cfg.params.wall) * 1e3, atol=1e-4)
    # At the end the palm rests on the wall: particles of the rigid-model filters are in contact.
    contact = tree["/csf/lanes/nipf_rigid/contact"]
    assert contact["visible"] and len(contact["points"]) >= 3
    page.click('#views button[data-view="wall"]')
    wait_for(lambda: "/csf/zoom_label" in scene_tree(page), what="the magnified wall view")
    page.wait_for_timeout(500)
    screenshot(page, "dashboard-scene-wall-x10")
    assert info.console_errors == [], info.console_errors


def test_two_tabs_are_independent(dashboard: Any, live_server: Server) -> None:
    a = dashboard(width=1280, height=720)
    b = dashboard(width=1280, height=720)
    pa, pb = a.page, b.page
    assert pa.evaluate("window.csf.sid") != pb.evaluate("window.csf.sid")
    ga, gb = gen(pa), gen(pb)
    for f in ("nipf", "nspf", "pjpf", "fspf"):
        pa.click(f'.filter[data-filter="{f}"] input')
    wait_new_run(pa, ga)
    for f in ("sir", "nipf", "nspf", "pjpf"):
        pb.click(f'.filter[data-filter="{f}"] input')
    pb.click('#models label:has(input[value="compliant"])')
    pb.wait_for_function(
        f"window.csf.gen > {gb} && window.csf.run.pairs.length === 1 && window.csf.run.pairs[0].name === 'fspf/compliant'"
    )
    wait_drawn(pb)
    run_to_end(pa)
    assert set(traces(pa)) == {"truth: in contact", "SIR rigid"}
    assert set(traces(pb)) == {"truth: in contact", "FSPF compliant"}
    assert pb.evaluate("window.csf.data.time.length") == 0, "playing tab A must not advance tab B"
    wait_for(lambda: lanes(scene_tree(pa)) == {"sir_rigid"}, what="tab A's scene")
    wait_for(lambda: lanes(scene_tree(pb)) == {"fspf_compliant"}, what="tab B's scene")
    sa = live_server.manager.get(pa.evaluate("window.csf.sid"))
    sb = live_server.manager.get(pb.evaluate("window.csf.sid"))
    assert sa is not None and sb is not None
    assert sa.config.filters == ("sir",) and sb.config.filters == ("fspf",) and sb.config.models == ("compliant",)
    assert set(sa.views).isdisjoint(sb.views), "each tab draws into its own viser client"
    screenshot(pa, "dashboard-tab-a-1280x720")
    screenshot(pb, "dashboard-tab-b-1280x720")
    assert a.console_errors == [] and b.console_errors == [], (a.console_errors, b.console_errors)


def test_exports_and_copy_config(dashboard: Any, live_server: Server, tmp_path: Any) -> None:
    from csfilter.params import RunConfig

    info = dashboard(width=1600, height=900)
    page, ctx = info.page, info.context
    ctx.grant_permissions(["clipboard-read", "clipboard-write"], origin=live_server.url)
    g = gen(page)
    page.select_option("#preset", "physical-like")  # loads the preset's parameters into the controls
    wait_new_run(page, g)
    assert page.locator('.param[data-param="ft_bias"] input[type=number]').input_value() == "1"
    g = gen(page)
    page.fill("#seed", "11")
    page.press("#seed", "Enter")
    wait_new_run(page, g)
    sid = page.evaluate("window.csf.sid")
    with page.expect_download() as dl:
        menu(page, "#export-json")
    path = tmp_path / "run.json"
    dl.value.save_as(path)
    doc = json.loads(path.read_text())
    assert doc["config"]["seed"] == 11 and doc["traces"]["single"]
    assert doc["config"]["preset"] == "physical-like" and doc["config"]["params"]["ft_bias"] == 1.0
    with page.expect_download() as dl2:
        menu(page, "#export-csv")
    csv_path = tmp_path / "run.csv"
    dl2.value.save_as(csv_path)
    assert csv_path.read_text().splitlines()[0].startswith("time,")
    menu(page, "#copy-config")
    page.wait_for_function("typeof window.csf.copied === 'string'")
    copied = page.evaluate("window.csf.copied")
    cfg = json.loads(copied)
    assert cfg == doc["config"] == live_server.manager.get(sid).config.to_dict()
    assert RunConfig.from_dict(cfg).to_dict() == cfg
    assert info.console_errors == [], info.console_errors
