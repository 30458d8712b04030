"""The wall estimated (the map) in the dashboard, in real headless Chromium against a real server.

What is drawn is compared with what the engine computes for the same config and seed, run on its
own: the wall chart's estimate and 90 % interval, the scene's posterior band and stack of walls,
the map's metrics; the toggle, the prior controls, the config file and the share link carry the
wall mode; a recorded log with no wall gets the wall defaults of ``csfilter run --log``.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from browser_util import gen, menu, wait_drawn
from conftest_web import Server, screenshot, session_of, wait_for

from csfilter.params import RunConfig
from csfilter.runner import run as run_config

pytestmark = [pytest.mark.browser, pytest.mark.server]


def shown(page: Any, name: str) -> bool:
    return bool(page.locator(f'.param[data-param="{name}"]').is_visible())


def estimate(page: Any) -> None:
    g = gen(page)
    page.click('#wall-mode label:has(input[value="estimated"])')
    page.wait_for_function(f"window.csf.gen > {g} && window.csf.run.wall === 'estimated'", timeout=15_000)


def map_traces(page: Any) -> dict[str, list[float]]:
    data: dict[str, list[float]] = page.evaluate(
        """Object.fromEntries(document.getElementById('chart-more').data.filter(t => t.name !== 'markers')
            .map(t => [t.name, Array.from(t.y)]))"""
    )
    return data


def scene_node(page: Any, name: str) -> dict[str, Any] | None:
    """One node of viser's scene tree in the page: its pose and the props the dashboard sets."""
    f = next(fr for fr in page.frames if "/viser/" in fr.url)
    node: dict[str, Any] | None = f.evaluate(
        """(name) => {
        const n = window.__viserSceneTree.getState()[name];
        if (!n || !n.message) return null;
        const p = n.message.props || {}, pose = (window.__viserMutable.nodePoseData || {})[name];
        const arr = (a) => a ? Array.from(a) : null;
        return {position: pose ? pose.position : null, visible: n.visibility !== false, dimensions: arr(p.dimensions),
                batched_positions: arr(p.batched_positions), batched_scales: arr(p.batched_scales),
                batched_colors: arr(p.batched_colors)};
    }""",
        name,
    )
    return node


def test_the_wall_estimated_draws_the_engines_posterior_in_the_chart_the_scene_and_the_table(
    dashboard: Any, live_server: Server
) -> None:
    info = dashboard(width=1600, height=900)
    page = info.page
    # Known wall: no prior controls anywhere (they would do nothing), no wall chart.
    assert page.locator("#map-section").is_hidden()
    assert not any(shown(page, n) for n in ("wall_prior", "wall_prior_mean", "map_method", "map_converge_width"))
    page.click("#more summary")
    assert page.locator('#more-params .param[data-param="wall_prior_mean"]').count() == 0
    assert page.locator('#more-tabs button[data-chart="map"]').is_hidden()
    estimate(page)
    # The prior's controls: those of its kind, K's and C's only for the compliant model.
    assert shown(page, "wall_prior") and shown(page, "wall_prior_mean") and shown(page, "wall_prior_std")
    assert not shown(page, "wall_prior_lo") and not shown(page, "stiffness_prior")
    # the F/T bias's prior for either model, its fields only when it is estimated (known by default)
    assert shown(page, "ft_bias_prior") and not shown(page, "ft_bias_prior_mean")
    g = gen(page)
    page.select_option('.param[data-param="wall_prior"] select', "uniform")
    page.wait_for_function(f"window.csf.gen > {g} && window.csf.run.config.params.wall_prior === 'uniform'")
    assert shown(page, "wall_prior_lo") and shown(page, "wall_prior_hi") and not shown(page, "wall_prior_mean")
    g = gen(page)
    page.select_option('.param[data-param="wall_prior"] select', "normal")
    page.wait_for_function(f"window.csf.gen > {g} && window.csf.run.config.params.wall_prior === 'normal'")
    g = gen(page)
    page.click('#models label:has(input[value="both"])')
    page.wait_for_function(f"window.csf.gen > {g} && window.csf.run.config.models.length === 2")
    assert shown(page, "stiffness_prior") and not shown(page, "stiffness_prior_mean")  # K known by default
    g = gen(page)
    page.click('#models label:has(input[value="rigid"])')
    page.wait_for_function(f"window.csf.gen > {g} && window.csf.run.config.models.length === 1")
    page.click("#to-end")
    wait_drawn(page, "window.csf.run.steps")
    page.wait_for_function("window.csf.metrics && window.csf.metrics.row === window.csf.run.steps")
    cfg = page.evaluate("window.csf.run.config")
    assert cfg["wall"] == "estimated"
    # The reference: the same config run by the engine on its own.
    ref = run_config(RunConfig.from_dict(cfg))
    truth = ref.config.params.wall
    # The wall chart (shown by itself when the wall became estimated): estimate and 90 % interval.
    page.wait_for_function("document.getElementById('chart-more').data.some(t => /wall estimate/.test(t.name))")
    drawn = map_traces(page)
    pairs = page.evaluate("window.csf.run.pairs")
    for p in pairs:
        name = p["name"]
        np.testing.assert_allclose(
            drawn[f"{p['label']}: wall estimate"], np.round(ref.trace(name, "wall_mean") * 1e3, 5), atol=1e-9
        )
        np.testing.assert_allclose(
            drawn[f"{p['label']} 5 %"], np.round(ref.trace(name, "wall_q05") * 1e3, 5), atol=1e-9
        )
        np.testing.assert_allclose(
            drawn[f"{p['label']} 95 %"], np.round(ref.trace(name, "wall_q95") * 1e3, 5), atol=1e-9
        )
    shapes = page.evaluate(
        "document.getElementById('chart-more').layout.shapes.filter(s => s.yref === 'y').map(s => s.y0)"
    )
    assert truth * 1e3 in shapes, "the true wall is drawn in the wall chart"
    # The scene: per lane, the band spans the engine's 5–95 % quantiles at this step, the stack
    # of walls sits at the bins of the particles' walls; the true wall stands apart at X = 0.
    sess = session_of(page, live_server)

    def band(pair: dict[str, Any]) -> tuple[float, float] | None:
        node = scene_node(page, f"/csf/lanes/{pair['filter']}_{pair['model']}/map_band")
        if not node or node["position"] is None or node["dimensions"] is None or not node["visible"]:
            return None
        x, w = node["position"][0], node["dimensions"][0]
        return x - w / 2, x + w / 2

    def settled() -> bool:
        for p in pairs:
            b = band(p)
            q05, q95 = (ref.trace(p["name"], k)[-1] for k in ("wall_q05", "wall_q95"))
            want = ((q05 - truth) * 1e3, (q95 - truth) * 1e3)
            if (
                b is None
                or max(want[1] - want[0], 0.05) != pytest.approx(b[1] - b[0], abs=1e-4)
                or (want[0] + want[1]) / 2 != pytest.approx((b[0] + b[1]) / 2, abs=1e-4)
            ):
                return False
        return True

    wait_for(settled, timeout=15, what="each lane's band to span the engine's 90 % interval at the last step")
    for p in pairs:
        pr = (p["filter"], p["model"])
        post = sess.run_.wall_now[pr]
        node = scene_node(page, f"/csf/lanes/{p['filter']}_{p['model']}/map_walls")
        assert node is not None
        pos = np.asarray(node["batched_positions"], float).reshape(-1, 3)
        scale = np.asarray(node["batched_scales"], float).reshape(-1, 3)
        edges = np.asarray(post["edges"])
        k = len(edges) - 1
        centres = (0.5 * (edges[:-1] + edges[1:]) - truth) * 1e3
        np.testing.assert_allclose(pos[:k, 0], np.clip(centres, -60, 30), atol=1e-4)  # float32 on the wire
        drawn_bins = scale[:k, 0] > 0
        assert np.array_equal(drawn_bins, np.asarray(post["share"]) > 0), "a wall per bin that holds weight"
        # the posterior the stack shows is the engine's: its weighted mean is the engine's estimate
        share = np.asarray(post["share"])
        assert float((share * centres).sum()) == pytest.approx(
            (ref.trace(p["name"], "wall_mean")[-1] - truth) * 1e3, abs=(edges[-1] - edges[0]) * 1e3 / k
        )
    wall = scene_node(page, "/csf/wall")
    assert wall is not None and wall["position"][0] == pytest.approx(0.0) and wall["dimensions"][0] < 1.0
    assert "true wall" in page.evaluate("""(() => { const f = [...document.querySelectorAll('iframe')][0].contentWindow;
        const n = f.__viserSceneTree.getState()['/csf/wall_label']; return n ? n.message.props.text : ''; })()""")
    # The table: the map's metrics as the engine reports them.
    sent = page.evaluate("window.csf.metrics.table")
    cells = page.evaluate("""Object.fromEntries([...document.querySelectorAll('#metrics tbody tr')].map(r =>
        [r.dataset.pair, Object.fromEntries([...r.querySelectorAll('td')].map(c => [c.dataset.metric, c.textContent]))]))""")
    for p in pairs:
        m = ref.metrics[(p["filter"], p["model"])]
        assert sent[p["name"]]["wall_error"]["mean"] == pytest.approx(float(m["wall_error"][0]), rel=1e-9, abs=1e-15)
        assert sent[p["name"]]["wall_cover90"]["mean"] == float(m["wall_cover90"][0])
        assert cells[p["name"]]["wall_error"] == f"{float(m['wall_error'][0]) * 1e3:.2f}"
        assert cells[p["name"]]["wall_width90"] == f"{float(m['wall_width90'][0]) * 1e3:.2f}"
    screenshot(page, "map-estimated-1600x900")
    page.click('#views button[data-view="wall"]')
    page.wait_for_timeout(800)
    screenshot(page, "map-estimated-wall-x10")
    # Back to a known wall: the map's chart, controls and scene nodes go.
    g = gen(page)
    page.click('#wall-mode label:has(input[value="known"])')
    page.wait_for_function(f"window.csf.gen > {g} && window.csf.run.wall === 'known'")
    assert page.locator("#map-section").is_hidden() and page.locator('#more-tabs button[data-chart="map"]').is_hidden()
    wait_for(
        lambda: (
            scene_node(page, "/csf/lanes/nipf_rigid/map_walls") is None and scene_node(page, "/csf/wall") is not None
        ),
        timeout=15,
        what="the scene without the map",
    )
    assert info.console_errors == [], info.console_errors


def test_the_wall_mode_goes_out_and_comes_back_in_the_config_and_the_share_link(
    dashboard: Any, live_server: Server, tmp_path: Path
) -> None:
    from csfilter.cli import main as cli_main

    info = dashboard(scene=False)
    page = info.page
    estimate(page)
    g = gen(page)
    box = page.locator('.param[data-param="wall_prior_std"] input[type=number]')
    box.fill("0.002")
    box.press("Enter")
    page.wait_for_function(f"window.csf.gen > {g} && window.csf.run.config.params.wall_prior_std === 0.002")
    with page.expect_download() as dl:
        menu(page, "#download-config")
    path = tmp_path / "config.json"
    dl.value.save_as(path)
    cfg = json.loads(path.read_text())
    assert cfg["wall"] == "estimated" and cfg["params"]["wall_prior_std"] == 0.002
    out = tmp_path / "result.json"
    assert cli_main(["run", str(path), "--out", str(out), "--quiet"]) == 0
    doc = json.loads(out.read_text())
    assert doc["config"]["wall"] == "estimated" and "wall_error" in doc["metrics"]["nipf/rigid"]
    # The share link holds the wall mode: a new tab opened with it estimates the wall too.
    page.wait_for_function("location.hash.startsWith('#cfg=')")
    page.wait_for_timeout(400)  # the address follows the settings a moment after they settle
    url = page.evaluate("location.href")
    other = dashboard(path=url[len(live_server.url) :], scene=False)
    other.page.wait_for_function(
        "window.csf.run.wall === 'estimated' && window.csf.run.config.params.wall_prior_std === 0.002", timeout=15_000
    )
    assert other.page.locator("#map-section").is_visible()
    # A config file with the wall estimated loads into a page with the wall known.
    g = gen(other.page)
    other.page.click('#wall-mode label:has(input[value="known"])')
    other.page.wait_for_function(f"window.csf.gen > {g} && window.csf.run.wall === 'known'")
    g = gen(other.page)
    other.page.click("#file-menu summary")
    other.page.set_input_files("#config-file", str(path))
    other.page.wait_for_function(f"window.csf.gen > {g} && window.csf.run.wall === 'estimated'")
    assert other.page.evaluate("window.csf.run.config") == cfg
    assert other.page.locator('#wall-mode input[value="estimated"]').is_checked()
    assert info.console_errors == [] and other.console_errors == [], (info.console_errors, other.console_errors)


def robot_log(folder: Path) -> Path:
    """A recorded log with no wall in it: 300 steps of a simulated run's observations and readings."""
    from csfilter.params import Params
    from csfilter.scenario import simulate

    traj = simulate(Params(steps=300), trials=1, seed=4)
    lines = ["time,position,force"] + [
        f"{t:.6f},{x:.9f},{r:.9f}" for t, x, r in zip(traj.time, traj.obs[0], traj.reading[0], strict=True)
    ]
    log = folder / "robot.csv"
    log.write_text("\n".join(lines) + "\n")
    return log


def test_a_log_without_a_wall_is_run_with_the_cli_wall_defaults(
    dashboard: Any, live_server: Server, tmp_path: Path
) -> None:
    from csfilter.scenario import load_log, log_config, log_wall_defaults

    log = robot_log(tmp_path)
    info = dashboard(width=1600, height=900)
    page = info.page
    g = gen(page)
    menu(page, "#upload-log")
    page.set_input_files("#log-file", str(log))
    page.wait_for_function(f"window.csf.gen > {g} && window.csf.run.source === 'log: robot.csv'", timeout=15_000)
    cfg = page.evaluate("window.csf.run.config")
    # What csfilter run --log gives for this log and no wall: the same config.
    data, note = log_wall_defaults({"filters": cfg["filters"], "models": cfg["models"]}, load_log(log))
    want = log_config(RunConfig.from_dict(data), load_log(log))
    assert note and cfg["wall"] == "estimated" == want.wall
    for k in ("wall_prior", "wall_prior_lo", "wall_prior_hi", "wall_prior_std"):
        assert cfg["params"][k] == getattr(want.params, k), k
    # the run's prior in words in the status bar, as the CLI prints it
    from csfilter.scenario import describe_wall_prior

    said = f"wall prior: {describe_wall_prior(want.params)}"
    page.wait_for_function(f"document.querySelector('#status').textContent.endsWith({said!r})")
    page.wait_for_function("document.querySelector('#toast').textContent.includes('wall estimated')")
    page.click("#to-end")
    wait_drawn(page, 300)
    # No truth in a log: no true wall in the scene or the chart; the table shows the estimate.
    wait_for(
        lambda: scene_node(page, "/csf/lanes/nipf_rigid/map_band") is not None, timeout=15, what="the map in the scene"
    )
    assert scene_node(page, "/csf/wall") is None
    page.wait_for_function("window.csf.metrics && window.csf.metrics.row === 300")
    ref = run_config(RunConfig.from_dict(cfg), __import__("csfilter").TrajectoryScenario(load_log(log)))
    cell = page.locator('#metrics tr[data-pair="nipf/rigid"] td[data-metric="wall_estimate"]').inner_text()
    assert cell == f"{float(ref.metrics[('nipf', 'rigid')]['wall_estimate'][0]) * 1e3:.1f}"
    shapes = page.evaluate("document.getElementById('chart-more').layout.shapes.filter(s => s.yref === 'y').length")
    assert shapes == 0
    screenshot(page, "map-log-1600x900")
    # Back to the simulation: the wall settings it had before the log.
    g = gen(page)
    menu(page, "#unlog")
    page.wait_for_function(f"window.csf.gen > {g} && window.csf.run.source === 'simulated'")
    assert page.evaluate("window.csf.run.wall") == "known"
    assert page.evaluate("window.csf.run.config.params.wall_prior") == "normal"
    # A wall the user set stays known on a log (as --wall X does).
    g = gen(page)
    box = page.locator('.param[data-param="wall"] input[type=number]')
    page.click("#more summary")
    box.scroll_into_view_if_needed()
    box.fill("0.0498")
    box.press("Enter")
    page.wait_for_function(f"window.csf.gen > {g} && window.csf.run.config.params.wall === 0.0498")
    g = gen(page)
    menu(page, "#upload-log")
    page.set_input_files("#log-file", str(log))
    page.wait_for_function(f"window.csf.gen > {g} && window.csf.run.source === 'log: robot.csv'", timeout=15_000)
    assert (
        page.evaluate("window.csf.run.wall") == "known" and page.evaluate("window.csf.run.config.params.wall") == 0.0498
    )
    assert info.console_errors == [], info.console_errors


def test_the_status_names_the_logs_wall_prior_when_the_run_comes_before_the_uploads_answer(
    dashboard: Any, live_server: Server, tmp_path: Path
) -> None:
    """The upload's HTTP answer and the log's run (over the websocket) race: the page gets them in
    either order. Here the answer is held back until the run is there; the status bar must still
    end with the run's wall prior (the answer once overwrote it with "log robot.csv" for good)."""
    from csfilter.scenario import describe_wall_prior

    log = robot_log(tmp_path)
    info = dashboard(scene=False, width=1366, height=768)
    page = info.page
    held: list[tuple[Any, Any]] = []

    def hold(route: Any) -> None:
        held.append((route, route.fetch()))  # the server has the log; the page does not have its answer yet

    page.route("**/api/live/sessions/*/log*", hold)
    g = gen(page)
    menu(page, "#upload-log")
    page.set_input_files("#log-file", str(log))
    page.wait_for_function(f"window.csf.gen > {g} && window.csf.run.source === 'log: robot.csv'", timeout=15_000)
    cfg = RunConfig.from_dict(page.evaluate("window.csf.run.config"))
    said = f"wall prior: {describe_wall_prior(cfg.params)}"
    page.wait_for_function(f"document.querySelector('#status').textContent.endsWith({said!r})")
    wait_for(lambda: held, timeout=5, what="the upload's answer to be held")
    route, answer = held[0]
    assert answer.status == 200, answer.text()
    route.fulfill(response=answer)
    page.wait_for_function("document.querySelector('#toast').textContent.includes('running on robot.csv')")
    status = page.locator("#status")
    assert status.inner_text().endswith(said), status.inner_text()
    assert "bad" not in (status.get_attribute("class") or "")
    assert info.console_errors == [], info.console_errors


def test_a_bad_prior_value_is_refused_by_its_own_control_and_blocks_nothing_else(dashboard: Any) -> None:
    """A prior value out of range, or a uniform prior whose low end passes its high end, is
    refused by the control the user typed it in, with what was wrong and what is allowed; the
    box keeps what was typed; every other change in the same message, and every later one, is
    applied and drawn as the engine computes it."""
    info = dashboard(scene=False)
    page = info.page
    estimate(page)

    def err(name: str) -> str:
        return str(page.locator(f'.param[data-param="{name}"] .error').inner_text())

    def invalid(name: str) -> bool:
        return "invalid" in (page.locator(f'.param[data-param="{name}"]').get_attribute("class") or "")

    def box(name: str) -> Any:
        return page.locator(f'.param[data-param="{name}"] input[type=number]')

    # Out of range: std 0 (a normal prior needs std > 0), sent in one message with a new mean.
    page.evaluate("""() => { const set = (n, v) => { const b = document.querySelector(`.param[data-param="${n}"] input[type=number]`);
        b.value = v; b.dispatchEvent(new Event('change', {bubbles: true})); };
        set('wall_prior_std', '0'); set('wall_prior_mean', '0.052'); }""")
    page.wait_for_function(
        "'params.wall_prior_std' in window.csf.errors && window.csf.run.config.params.wall_prior_mean === 0.052",
        timeout=15_000,
    )
    assert err("wall_prior_std") == "got 0 m; allowed range is [1e-06, 10] m"
    assert invalid("wall_prior_std") and not invalid("wall_prior_mean") and err("wall_prior_mean") == ""
    assert box("wall_prior_std").input_value() == "0"
    assert page.evaluate("window.csf.run.config.params.wall_prior_std") == 0.005
    assert list(page.evaluate("Object.keys(window.csf.errors)")) == ["params.wall_prior_std"]
    g = gen(page)
    box("wall_prior_std").fill("0.004")
    box("wall_prior_std").press("Enter")
    page.wait_for_function(f"window.csf.gen > {g} && window.csf.run.config.params.wall_prior_std === 0.004")
    page.wait_for_function("Object.keys(window.csf.errors).length === 0")
    assert not invalid("wall_prior_std") and err("wall_prior_std") == ""
    # A uniform prior's low end above its high end: refused by the low end, the one typed.
    g = gen(page)
    page.select_option('.param[data-param="wall_prior"] select', "uniform")
    page.wait_for_function(f"window.csf.gen > {g} && window.csf.run.config.params.wall_prior === 'uniform'")
    box("wall_prior_lo").fill("0.08")
    box("wall_prior_lo").press("Enter")
    page.wait_for_function("'params.wall_prior_lo' in window.csf.errors", timeout=15_000)
    assert err("wall_prior_lo") == "a uniform prior needs low < high; got low 0.08 m, high 0.07 m"
    assert invalid("wall_prior_lo") and not invalid("wall_prior_hi") and box("wall_prior_lo").input_value() == "0.08"
    # A later change elsewhere is applied; the refused low end stays the run's and stays marked.
    g = gen(page)
    box("input_noise").fill("0.7")
    box("input_noise").press("Enter")
    page.wait_for_function(f"window.csf.gen > {g} && window.csf.run.config.params.input_noise === 0.7", timeout=15_000)
    cfg = page.evaluate("window.csf.run.config")
    assert cfg["params"]["wall_prior_lo"] == 0.03 and cfg["params"]["wall_prior_hi"] == 0.07
    assert cfg["params"]["wall_prior_mean"] == 0.052 and cfg["params"]["wall_prior_std"] == 0.004
    assert invalid("wall_prior_lo") and box("wall_prior_lo").input_value() == "0.08"
    # What is drawn is the engine's run of the applied config.
    page.click("#to-end")
    wait_drawn(page, "window.csf.run.steps")
    page.wait_for_function("document.getElementById('chart-more').data.some(t => /wall estimate/.test(t.name))")
    ref = run_config(RunConfig.from_dict(cfg))
    drawn = map_traces(page)
    for p in page.evaluate("window.csf.run.pairs"):
        np.testing.assert_allclose(
            drawn[f"{p['label']}: wall estimate"], np.round(ref.trace(p["name"], "wall_mean") * 1e3, 5), atol=1e-9
        )
    assert info.console_errors == [], info.console_errors


def test_the_wall_motion_shows_its_own_controls_and_says_what_it_does(dashboard: Any) -> None:
    """The wall's motion (issue 22.2): per_phase shows the jump's controls (its std only for a
    normal jump) and not the walk's; auto shows both and the ladder's size count; the wall-prior
    line says what the wall does, and the run's config carries the choice."""
    info = dashboard(scene=False)
    page = info.page
    estimate(page)

    def choose(name: str, value: str) -> None:
        g = gen(page)
        page.select_option(f'.param[data-param="{name}"] select', value)
        page.wait_for_function(f"window.csf.gen > {g} && window.csf.run.config.params.{name} === '{value}'")

    controls = ("wall_walk_std", "wall_walk_sizes", "wall_jump", "wall_jump_std")
    assert [shown(page, n) for n in controls] == [False] * 4  # static
    choose("wall_motion", "per_phase")
    assert [shown(page, n) for n in controls] == [False, False, True, True]
    line = page.locator("#map-prior-line").inner_text()
    assert line.endswith("; wall re-found at each contact phase (jump 0.005 m)"), line
    choose("wall_jump", "prior")
    assert not shown(page, "wall_jump_std")
    assert page.locator("#map-prior-line").inner_text().endswith("(jump a new draw of its prior)")
    choose("wall_motion", "auto")
    assert [shown(page, n) for n in controls] == [True, True, True, False]
    assert "3 sizes" in page.locator("#map-prior-line").inner_text()
    assert info.console_errors == [], info.console_errors
