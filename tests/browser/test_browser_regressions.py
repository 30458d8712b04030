"""Regression tests of the dashboard's defects, in real headless Chromium against a real server.

Each test is named after what it guards and compares what the page draws or does with what the
server computed (or with the engine run independently), not merely that something changed.
"""

from __future__ import annotations

import contextlib
import json
import math
import re
import shutil
import threading
from collections.abc import Iterator
from typing import Any

import httpx
import numpy as np
import pytest
from browser_util import click_slider, gen, menu, run_to_end, scene_tree, traces, wait_drawn, wait_new_run
from conftest_web import ROOT, Server, free_port, screenshot, session_of, wait_for

from csfilter.params import RunConfig
from csfilter.runner import run as run_config

pytestmark = [pytest.mark.browser, pytest.mark.server]


def chart(page: Any, div: str) -> list[dict[str, Any]]:
    data: list[dict[str, Any]] = page.evaluate(
        f"document.getElementById('{div}').data.map(t => ({{name: t.name, x: Array.from(t.x), y: Array.from(t.y), "
        f"visible: t.visible, mode: t.mode, width: t.line ? t.line.width : null, symbol: t.marker ? t.marker.symbol : null}}))"
    )
    return data


# ---------------------------------------------------------------------- 1. Play draws the truth
def test_tracking_chart_after_play_draws_each_trace_at_its_own_times(dashboard: Any, live_server: Server) -> None:
    info = dashboard()
    page = info.page
    page.click("#play")
    wait_drawn(page, 500)
    page.wait_for_function("window.csf.playing === false")
    # The reference: the same config run by the engine on its own (same seed, same numbers).
    ref = run_config(RunConfig.from_dict(page.evaluate("window.csf.run.config")))
    tr = ref.traces
    t_ref = np.round(np.asarray(tr["time"]), 6)
    drawn = {t["name"]: t for t in chart(page, "chart-track")}
    kal = np.asarray(tr["single"]["kalman"][:, 0])
    for name, want in (("truth", tr["truth"]["true_x"][1:]), ("observations", tr["truth"]["obs"][1:]), ("Kalman", kal)):
        got = drawn[name]
        assert len(got["x"]) == len(got["y"]) == len(t_ref), (name, len(got["x"]), len(got["y"]))
        np.testing.assert_allclose(got["x"], t_ref, rtol=0, atol=1e-12)
        np.testing.assert_allclose(got["y"], np.round(np.asarray(want) * 1e3, 5), rtol=0, atol=1e-9)
    for p in page.evaluate("window.csf.run.pairs"):
        got = drawn[p["label"]]
        np.testing.assert_allclose(got["x"], t_ref, rtol=0, atol=1e-12)
        np.testing.assert_allclose(got["y"], np.round(ref.trace(p["name"], "mean_x") * 1e3, 5), rtol=0, atol=1e-9)
    # The markers extended while playing are those a rebuild draws (Error → Position rebuilds).
    marks = (
        "(() => { const t = document.getElementById('chart-a').data.find(t => t.name === 'markers'); "
        "return [Array.from(t.x), Array.from(t.y), Array.from(t.marker.symbol), Array.from(t.marker.color)]; })()"
    )
    played = page.evaluate(marks)
    page.click('#track-mode button[data-mode="error"]')
    page.click('#track-mode button[data-mode="position"]')
    rebuilt = page.evaluate(marks)
    key = lambda m: sorted(zip(*m, strict=True))  # noqa: E731  (the order of points differs)
    assert len(played[0]) >= 50 and key(played) == key(rebuilt)
    assert info.console_errors == [], info.console_errors


# ---------------------------------------------------------------------- 2. a refused value blocks only itself
def controls(page: Any) -> dict[str, Any]:
    out: dict[str, Any] = page.evaluate("""() => ({
        filters: [...document.querySelectorAll('#filters input:checked')].map(c => c.value),
        model: document.querySelector('#models input:checked').value,
        seed: Number(document.querySelector('#seed').value),
        params: Object.fromEntries([...document.querySelectorAll('.param')].map(d => {
            const n = d.querySelector('input[type=number]'), s = d.querySelector('select');
            return [d.dataset.param, n ? Number(n.value) : s.value]; })),
    })""")
    return out


def test_refused_value_blocks_only_itself_and_controls_match_the_drawn_run(dashboard: Any) -> None:
    info = dashboard()
    page = info.page
    g = gen(page)
    page.click('#models label:has(input[value="both"])')
    wait_new_run(page, g)
    k = page.locator('.param[data-param="stiffness"] input[type=number]')
    k.fill("5e6")
    k.press("Enter")
    page.wait_for_function("'params.stiffness' in window.csf.errors")
    g = gen(page)
    page.click('#models label:has(input[value="rigid"])')
    page.click('.filter[data-filter="sir"] input')
    box = page.locator('.param[data-param="input_noise"] input[type=number]')
    box.fill("2")
    box.press("Enter")
    page.wait_for_function(
        f"window.csf.gen > {g} && window.csf.run.config.params.input_noise === 2 "
        "&& !window.csf.run.config.filters.includes('sir') && window.csf.run.config.models.length === 1"
    )
    wait_drawn(page)
    cfg = page.evaluate("window.csf.run.config")
    ui = controls(page)
    # What is drawn is what the controls say, except the refused field, which is marked.
    assert ui["filters"] == cfg["filters"] == ["nipf", "nspf", "pjpf", "fspf"] and ui["model"] == "rigid"
    for name, v in cfg["params"].items():
        if name == "stiffness":
            continue
        if isinstance(v, str):
            assert ui["params"][name] == v, name
        else:  # the number boxes show 4 significant digits
            assert ui["params"][name] == pytest.approx(v, rel=1e-3), name
    assert ui["params"]["stiffness"] == 5e6 and cfg["params"]["stiffness"] == 1e4
    assert "invalid" in (page.locator('.param[data-param="stiffness"]').get_attribute("class") or "")
    assert set(traces(page)) == {"truth: in contact", "NIPF rigid", "NSPF rigid", "PJPF rigid", "FSPF rigid"}
    # Correcting the value applies it and clears the message and the status.
    g = gen(page)
    k.fill("20000")
    k.press("Enter")
    page.wait_for_function(f"window.csf.gen > {g} && window.csf.run.config.params.stiffness === 20000")
    page.wait_for_function("Object.keys(window.csf.errors).length === 0")
    assert "Not applied" not in page.locator("#status").inner_text(), "a stale 'Not applied' status stayed"
    assert page.locator('.param[data-param="stiffness"] .error').inner_text() == ""
    assert info.console_errors == [], info.console_errors


# ---------------------------------------------------------------------- 3. a dropped connection
class Cutter:
    """Routes the page's live websocket through playwright so a test can drop the connection the
    way a network does: the page sees it close, the server does not (yet)."""

    def __init__(self, page: Any):
        self.routes: list[Any] = []
        self.block = False
        page.route_web_socket("**/api/live/ws*", self._handle)

    def _handle(self, ws: Any) -> None:
        if self.block:
            ws.close(code=1006, reason="offline")
            return
        server = ws.connect_to_server()
        ws.on_close(lambda code, reason: None)  # the page's side closing does not reach the server
        self.routes.append((ws, server))

    def drop(self, tell_server: bool = False) -> None:
        ws, server = self.routes[-1]
        ws.close(code=1006, reason="network")
        if tell_server:
            server.close()


def test_dropped_connection_reconnects_to_the_same_session(dashboard: Any, new_page: Any, live_server: Server) -> None:
    info = new_page()
    page = info.page
    cut = Cutter(page)
    page.goto(live_server.url)
    page.wait_for_function("window.csf && window.csf.run", timeout=30_000)
    g = gen(page)
    page.fill("#seed", "7")
    page.press("#seed", "Enter")
    wait_new_run(page, g)
    page.click("#step")
    page.click("#step")
    page.wait_for_function("window.csf.row === 2")
    sid = page.evaluate("window.csf.sid")
    n_sessions = len(live_server.manager.sessions)
    cut.drop()  # the server still holds the old connection
    page.wait_for_function(
        "window.csf.ws.readyState === WebSocket.OPEN && window.csf.messages > 0 && document.querySelector('#conn').textContent.includes('live')",
        timeout=15_000,
    )
    page.wait_for_function(f"window.csf.sid === '{sid}' && window.csf.run.config.seed === 7", timeout=15_000)
    assert len(live_server.manager.sessions) == n_sessions, "the reconnect must not cost a new session"
    page.wait_for_function("window.csf.data.time.length === 2")
    assert page.locator("#banner").is_hidden()
    assert info.console_errors == [], info.console_errors


def test_session_lost_after_the_grace_period_says_so_and_restores_the_settings(
    new_page: Any, live_server: Server
) -> None:
    info = new_page()
    page = info.page
    cut = Cutter(page)
    page.goto(live_server.url)
    page.wait_for_function("window.csf && window.csf.run", timeout=30_000)
    g = gen(page)
    page.fill("#seed", "9")
    page.press("#seed", "Enter")
    page.click('.filter[data-filter="sir"] input')
    page.wait_for_function(
        f"window.csf.gen > {g} && window.csf.run.config.seed === 9 && !window.csf.run.config.filters.includes('sir')"
    )
    sid = page.evaluate("window.csf.sid")
    cut.block = True
    cut.drop(tell_server=True)
    grace = live_server.manager.settings.grace_s
    wait_for(
        lambda: sid not in live_server.manager.sessions,
        timeout=grace + 5,
        what="the closed tab's session to be dropped",
    )
    cut.block = False
    page.wait_for_function(
        f"window.csf.sid !== '{sid}' && window.csf.run && window.csf.run.config.seed === 9 "
        "&& !window.csf.run.config.filters.includes('sir')",
        timeout=20_000,
    )
    text = page.locator("#banner").inner_text()
    assert "longer than" in text and "restored" in text, text
    assert info.console_errors == [] or all("WebSocket" in e for e in info.console_errors), info.console_errors


# ---------------------------------------------------------------------- 4. the scene with ten lanes
def _project(points: np.ndarray, pos: np.ndarray, look: np.ndarray, fov: float, aspect: float) -> np.ndarray:
    """Pinhole projection with +Z up (as viser's camera): normalised device coordinates."""
    f = (look - pos) / np.linalg.norm(look - pos)
    r = np.cross(f, [0.0, 0.0, 1.0])
    r /= np.linalg.norm(r)
    u = np.cross(r, f)
    rel = points - pos
    depth = rel @ f
    t = np.tan(fov / 2)
    return np.stack([(rel @ r) / depth / (t * aspect), (rel @ u) / depth / t], axis=1)


@pytest.mark.parametrize("size", [(1920, 1080), (1600, 900)])
def test_scene_shows_every_lane_label_and_tick_with_both_models(
    dashboard: Any, live_server: Server, size: tuple[int, int]
) -> None:
    info = dashboard(width=size[0], height=size[1])
    page = info.page
    g = gen(page)
    page.click('#models label:has(input[value="both"])')
    wait_new_run(page, g)
    sess = session_of(page, live_server)

    def framed() -> Any:
        tree = scene_tree(page)
        names = [k for k in tree if k.startswith("/csf/lanes/") and k.endswith("/label")]
        views = list(sess.views.values())
        return (
            (tree, views[0])
            if len(names) == 10 and views and views[0].lay is not None and len(views[0].lay.lanes) == 10
            else None
        )

    tree, view = wait_for(framed, timeout=20, what="ten lanes in the scene")
    page.wait_for_timeout(500)
    cam = view.client.camera
    pos, look, fov, aspect = np.asarray(cam.position), np.asarray(cam.look_at), float(cam.fov), float(cam.aspect)
    box = page.locator("#scene").bounding_box()
    assert box is not None and aspect == pytest.approx(box["width"] / box["height"], rel=0.05), (
        "the browser reports its panel"
    )
    # Every label, tick and lane strip (world positions from the page's own scene tree) in view.
    pts = {
        k: v["position"]
        for k, v in tree.items()
        if v.get("position") is not None
        and (k.endswith("/label") or "/ticks/" in k or k.endswith("/strip") or k == "/csf/wall_label")
    }
    assert len(pts) >= 10 + 10 + 6
    ndc = _project(np.array(list(pts.values()), np.float64), pos, look, fov, aspect)
    outside = {k: tuple(np.round(c, 2)) for k, c in zip(pts, ndc, strict=True) if not np.all(np.abs(c) <= 0.98)}
    assert not outside, f"cropped at {size}: {outside}"
    screenshot(page, f"scene-both-models-{size[0]}x{size[1]}")


# ---------------------------------------------------------------------- 5. a 1280×720 projector
def test_projector_1280x720_layout_fits_after_three_larger_text_steps(dashboard: Any) -> None:
    info = dashboard(width=1280, height=720)
    page = info.page
    run_to_end(page)
    for _ in range(3):
        page.click("#font-up")
    page.wait_for_timeout(800)
    res = page.evaluate("""() => {
        const r = (el) => el.getBoundingClientRect();
        const charts = [...document.querySelectorAll('main .chart')].filter(c => c.offsetParent && c.querySelector('.main-svg'));
        const spill = charts.map(c => { const p = r(c.closest('.panel')), s = r(c.querySelector('.main-svg'));
            return {id: c.id, ok: s.top >= p.top - 1 && s.bottom <= p.bottom + 1 && s.left >= p.left - 1 && s.right <= p.right + 1}; });
        const heads = [...document.querySelectorAll('main h2')].filter(h => h.offsetParent)
            .map(h => ({text: h.textContent.trim(), cut: h.scrollWidth > h.clientWidth + 1}));
        const area = (el) => { const b = r(el); return b.width * b.height; };
        const panels = [...document.querySelectorAll('main .panel')].filter(p => p.offsetParent).map(p => ({label: p.getAttribute('aria-label') || p.querySelector('h2').textContent, area: area(p)}));
        const sliders = [...document.querySelectorAll('aside input[type=range]')].filter(s => s.offsetParent && !s.closest('.transport'))
            .filter(s => { const b = r(s); return b.top >= 0 && b.bottom <= innerHeight; }).length;
        const tops = [...document.querySelectorAll('.transport .buttons button')].map(b => Math.round(r(b).top));
        return {spill, heads, panels, scene: area(document.querySelector('.scene-panel')), sliders, tops,
                scroll: document.documentElement.scrollHeight > innerHeight + 1, sh: document.documentElement.scrollHeight, bodyH: document.body.getBoundingClientRect().height, footer: r(document.querySelector('.statusbar')).bottom, play: document.querySelector('#play').textContent};
    }""")
    screenshot(page, "projector-1280x720-A+3")
    assert res["spill"] and all(c["ok"] for c in res["spill"]), res["spill"]
    assert not any(h["cut"] for h in res["heads"]), res["heads"]
    assert res["scene"] >= max(p["area"] for p in res["panels"]) - 1, res["panels"]
    assert res["sliders"] >= 1, "a parameter slider must be visible without scrolling"
    assert res["footer"] <= 720 and res["bodyH"] <= 720, "the page fits the projector: the status bar is on screen"
    assert res["play"] == "Replay" and len(set(res["tops"])) == 1, f"transport buttons on one row: {res['tops']}"
    for _ in range(3):
        page.click("#font-down")
    assert info.console_errors == [], info.console_errors


# ---------------------------------------------------------------------- 6. sending the page
def test_page_assets_are_sent_compressed_and_cached(dashboard: Any, browser: Any, live_server: Server) -> None:
    info = dashboard(scene=False)
    page = info.page
    responses: list[Any] = []
    page.on("response", lambda r: responses.append(r))
    page.reload()
    page.wait_for_function("window.csf && window.csf.run", timeout=30_000)
    html = httpx.get(live_server.url + "/").text
    for asset in ("/vendor/plotly.min.js", "/static/app.js", "/static/style.css"):
        assert f"{asset}?v=" in html, f"{asset} is not named with its version"
    # The browser got the page's own files versioned and cacheable for good; after a reload it
    # does not ask for Plotly.js again (or is answered 304 without a body).
    plotly = [r for r in responses if "/vendor/plotly.min.js" in r.url]
    assert all(r.status in (200, 304) for r in plotly)
    plain = httpx.get(live_server.url + "/vendor/plotly.min.js", headers={"Accept-Encoding": "identity"})
    gz = httpx.get(live_server.url + "/vendor/plotly.min.js", headers={"Accept-Encoding": "gzip"})
    assert gz.headers["content-encoding"] == "gzip" and int(gz.headers["content-length"]) < 0.4 * len(plain.content)
    assert gz.content == plain.content  # httpx decompresses: the same file
    url = html.split('src="/vendor/plotly.min.js?v=')[1].split('"')[0]
    v = httpx.get(f"{live_server.url}/vendor/plotly.min.js?v={url}", headers={"Accept-Encoding": "gzip"})
    assert "immutable" in v.headers["cache-control"] and "max-age=31536000" in v.headers["cache-control"]
    etag = httpx.get(live_server.url + "/static/app.js").headers["etag"]
    again = httpx.get(live_server.url + "/static/app.js", headers={"If-None-Match": etag})
    assert again.status_code == 304 and again.content == b""
    if plotly:
        assert plotly[-1].status == 304 or plotly[-1].headers.get("content-encoding") == "gzip"
    # The page's ES modules: the page names app.js with its version and every served module
    # names the modules it imports with theirs, so each module URL the browser loads is
    # versioned and cached for good, and a reload asks the server for none of them.
    modules = module_graph(ROOT / "static", "app.js")
    assert modules == {
        "app.js",
        "state.js",
        "util.js",
        "controls.js",
        "socket.js",
        "messages.js",
        "charts.js",
        "scene.js",
        "export.js",
        "lessons.js",
        "teach.js",
    }
    first_load, reload_asked = loads_of_a_reload(browser, live_server.url + "/")
    loaded = {
        u.split("?")[0].rsplit("/", 1)[1]: (u, cache)
        for u, cache in first_load.items()
        if "/static/" in u and u.split("?")[0].endswith(".js")
    }
    assert set(loaded) == modules, loaded
    for name, (u, cache) in loaded.items():
        assert "?v=" in u, f"{name} is loaded unversioned: {u}"
        assert "immutable" in cache and "max-age=31536000" in cache, (u, cache)
    asked = sorted(u for u in reload_asked if "/static/" in u or "/vendor/" in u)
    assert asked == [], f"a reload asked the server again for {asked}"
    # Unversioned URLs still work, revalidated by their ETag.
    for m in modules:
        r = httpx.get(f"{live_server.url}/static/{m}")
        assert r.status_code == 200 and r.headers["cache-control"] == "no-cache"
        assert (
            httpx.get(f"{live_server.url}/static/{m}", headers={"If-None-Match": r.headers["etag"]}).status_code == 304
        )
    assert info.console_errors == [], info.console_errors


IMPORTS = re.compile(r"""(?:\bfrom\s*|\bimport\s*\(?\s*)["'](\./[\w.]+\.js)(?:\?v=([0-9a-f]+))?["']""")


def module_graph(static: Any, entry: str) -> set[str]:
    """The modules ``entry`` reaches through its imports (read from the files of ``static``)."""
    seen: set[str] = set()
    todo = [entry]
    while todo:
        m = todo.pop()
        if m not in seen:
            seen.add(m)
            todo += [spec[2:] for spec, _ in IMPORTS.findall((static / m).read_text(encoding="utf-8"))]
    return seen


def loads_of_a_reload(browser: Any, url: str) -> tuple[dict[str, str], list[str]]:
    """Open ``url`` in a fresh browser context, then reload it: the URLs the first load got (with
    their Cache-Control), and the URLs the reload asked the server for (a 304 counts; what came
    from the browser's cache does not). No request interception here: it would turn the cache off."""
    ctx = browser.new_context()
    try:
        page = ctx.new_page()
        cdp = ctx.new_cdp_session(page)
        cdp.send("Network.enable")
        log: dict[str, dict[str, Any]] = {}

        def sent(e: dict[str, Any]) -> None:
            log[e["requestId"]] = {"url": e["request"]["url"], "cached": False, "cache": ""}

        def served_from_cache(e: dict[str, Any]) -> None:
            if e["requestId"] in log:
                log[e["requestId"]]["cached"] = True

        def got(e: dict[str, Any]) -> None:
            r, resp = log.get(e["requestId"]), e["response"]
            if r is not None:
                r["cache"] = {k.lower(): v for k, v in resp["headers"].items()}.get("cache-control", "")
                r["cached"] = r["cached"] or bool(resp.get("fromDiskCache") or resp.get("fromPrefetchCache"))

        cdp.on("Network.requestWillBeSent", sent)
        cdp.on("Network.requestServedFromCache", served_from_cache)
        cdp.on("Network.responseReceived", got)
        page.goto(url)
        page.wait_for_function("window.csf && window.csf.run", timeout=30_000)
        first = {r["url"]: r["cache"] for r in log.values()}
        log.clear()
        page.reload()
        page.wait_for_function("window.csf && window.csf.run", timeout=30_000)
        page.wait_for_timeout(500)
        again = [r["url"] for r in log.values() if not r["cached"] and r["url"].startswith(url)]
        return first, again
    finally:
        ctx.close()


@contextlib.contextmanager
def static_server(static_dir: Any) -> Iterator[str]:
    """Only the page's assets (app.assets over ``static_dir``) under uvicorn on 127.0.0.1: its URL."""
    import uvicorn
    from fastapi import FastAPI

    from app import assets
    from app.main import plotly_js_path

    app = FastAPI()
    app.include_router(assets.router(static_dir, plotly_js_path))
    server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=free_port(), log_level="warning"))
    th = threading.Thread(target=server.run, name="test-static", daemon=True)
    th.start()
    wait_for(lambda: server.started, timeout=30, what="the static server")
    try:
        yield f"http://127.0.0.1:{server.config.port}"
    finally:
        server.should_exit = True
        th.join(timeout=10)


def served_imports(url: str, module: str) -> dict[str, str]:
    """What the served ``module`` imports: module file -> the version its URL carries."""
    text = httpx.get(f"{url}/static/{module}").text
    return {spec[2:]: v for spec, v in IMPORTS.findall(text)}


def test_a_changed_module_changes_the_url_every_module_above_it_imports_it_by(tmp_path: Any) -> None:
    static = tmp_path / "static"
    shutil.copytree(ROOT / "static", static)

    def look() -> tuple[str, dict[str, dict[str, str]]]:
        with static_server(static) as url:
            page = httpx.get(url + "/").text
            app_v = page.split('src="/static/app.js?v=')[1].split('"')[0]
            graph = {m: served_imports(url, m) for m in module_graph(static, "app.js")}
            for m, deps in graph.items():  # each versioned URL is cached for good
                for dep, v in deps.items():
                    assert v, f"{m} imports {dep} unversioned"
                    r = httpx.get(f"{url}/static/{dep}?v={v}")
                    assert r.status_code == 200 and "immutable" in r.headers["cache-control"], (m, dep)
            return app_v, graph

    app_before, before = look()
    # util.js, imported by most modules but by no module it imports: change it (a comment).
    (static / "util.js").write_text(
        (static / "util.js").read_text(encoding="utf-8") + "\n// changed\n", encoding="utf-8"
    )
    app_after, after = look()
    assert app_after != app_before, "the page must load a new app.js when a module below it changed"
    assert after["app.js"]["util.js"] != before["app.js"]["util.js"]
    assert after["scene.js"]["util.js"] != before["scene.js"]["util.js"]
    # scene.js imports util.js: its own URL changes too; state.js imports nothing: its URL stays.
    assert after["app.js"]["scene.js"] != before["app.js"]["scene.js"]
    assert after["app.js"]["state.js"] == before["app.js"]["state.js"]


def test_a_tab_refused_for_capacity_says_why_and_retries(dashboard: Any, new_page: Any, live_server: Server) -> None:
    m = live_server.manager
    wait_for(lambda: not m.sessions, timeout=10, what="earlier sessions to be reaped")
    tabs = [dashboard(scene=False) for _ in range(m.settings.max_sessions)]
    late = new_page()
    late.page.goto(live_server.url)
    late.page.wait_for_function(
        "document.querySelector('#banner').textContent.includes('CSFILTER_LIVE_MAX_SESSIONS')", timeout=15_000
    )
    text = late.page.locator("#banner").inner_text()
    assert "Trying again" in text and late.page.locator("#banner").is_visible()
    late.page.wait_for_function("window.csf.retries >= 2", timeout=15_000)  # it keeps trying
    tabs[0].page.close()
    late.page.wait_for_function("window.csf.run && window.csf.sid", timeout=20_000)
    assert late.page.locator("#banner").is_hidden()


# ---------------------------------------------------------------------- 7. configs out and in
def test_downloaded_config_reruns_with_csfilter_run_and_loads_back(
    dashboard: Any, live_server: Server, tmp_path: Any
) -> None:
    from csfilter.cli import main as cli_main

    info = dashboard(scene=False)
    page = info.page
    g = gen(page)
    page.fill("#trials", "3")
    page.press("#trials", "Enter")
    page.fill("#seed", "5")
    page.press("#seed", "Enter")
    page.wait_for_function(
        f"window.csf.gen > {g} && window.csf.run.config.seed === 5 && window.csf.run.config.trials === 3"
    )
    with page.expect_download() as dl:
        menu(page, "#download-config")
    path = tmp_path / "config.json"
    dl.value.save_as(path)
    cfg = json.loads(path.read_text())
    assert cfg == page.evaluate("window.csf.run.config") and cfg["trials"] == 3
    out = tmp_path / "result.json"
    assert cli_main(["run", str(path), "--out", str(out), "--quiet"]) == 0
    assert json.loads(out.read_text())["config"] == RunConfig.from_dict(cfg).to_dict()
    # Change the page, then load the file back: the page runs the file's config.
    g = gen(page)
    page.fill("#seed", "6")
    page.press("#seed", "Enter")
    wait_new_run(page, g)
    g = gen(page)
    page.click("#file-menu summary")
    page.set_input_files("#config-file", str(path))
    page.wait_for_function(f"window.csf.gen > {g} && window.csf.run.config.seed === 5")
    assert page.evaluate("window.csf.run.config") == cfg
    assert int(page.locator("#trials").input_value()) == 3 and int(page.locator("#seed").input_value()) == 5
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    page.set_input_files("#config-file", str(bad))
    page.wait_for_function("document.querySelector('#status').textContent.includes('not a config')")
    assert info.console_errors == [], info.console_errors


# ---------------------------------------------------------------------- 8. smaller
def test_particles_slider_stays_within_the_limit_for_five_filters(dashboard: Any, live_server: Server) -> None:
    info = dashboard(scene=False)
    page = info.page
    lim = live_server.manager.settings
    for frac in (0.4, 0.7, 1.0):
        g = gen(page)
        click_slider(page, "particles", min(frac, 0.995))
        page.wait_for_function(f"window.csf.gen > {g} || Object.keys(window.csf.errors).length > 0", timeout=15_000)
        assert page.evaluate("Object.keys(window.csf.errors)") == [], page.evaluate("window.csf.errors")
        n = page.evaluate("window.csf.run.config.params.particles")
        assert n <= min(lim.max_particles, lim.max_particle_states // 5)
    assert n > 0.9 * min(lim.max_particles, lim.max_particle_states // 5), "the slider's end is the limit"


def test_arrow_key_moves_a_slider_by_a_visible_step(dashboard: Any) -> None:
    info = dashboard(scene=False)
    page = info.page
    rng = page.locator('.param[data-param="ft_bias"] input[type=range]')
    rng.scroll_into_view_if_needed()
    before = float(rng.input_value())
    g = gen(page)
    rng.focus()
    page.keyboard.press("ArrowRight")
    page.wait_for_function(f"window.csf.gen > {g}")
    assert float(rng.input_value()) - before == 20, "2 % of the slider per arrow key"
    bias = page.evaluate("window.csf.run.config.params.ft_bias")
    assert bias == pytest.approx(page.evaluate("window.csf.values.ft_bias")) and bias != 0


def test_every_filter_stays_visible_where_lines_overlap(dashboard: Any) -> None:
    info = dashboard(scene=False)
    page = info.page
    run_to_end(page)
    t = chart(page, "chart-a")
    lines = {x["name"]: x for x in t if x["mode"] == "lines" and x["name"].endswith("rigid")}
    order = ["SIR rigid", "NIPF rigid", "NSPF rigid", "PJPF rigid", "FSPF rigid"]
    widths = [lines[n]["width"] for n in order]
    assert widths == sorted(widths, reverse=True) and len(set(widths)) == 5, (
        "drawn first is wider: overlaps stay visible"
    )
    # One marker trace on top: each filter's own symbol, at its own steps, on its own line.
    mk = page.evaluate("""(() => { const t = document.getElementById('chart-a').data.find(t => t.name === 'markers');
        return {x: Array.from(t.x), y: Array.from(t.y), symbol: Array.from(t.marker.symbol), color: Array.from(t.marker.color)}; })()""")
    pairs = {p["label"]: p for p in page.evaluate("window.csf.run.pairs")}
    assert len({pairs[n]["marker"] for n in order}) == 5, "each filter has its own marker"
    xs = []
    for n in order:
        sel = [i for i, s in enumerate(mk["symbol"]) if s == pairs[n]["marker"]]
        assert all(mk["color"][i] == pairs[n]["color"] for i in sel)
        line = dict(zip(lines[n]["x"], lines[n]["y"], strict=True))
        assert all(line[mk["x"][i]] == mk["y"][i] for i in sel), f"{n}'s markers sit on its line"
        xs.append({mk["x"][i] for i in sel})
    assert all(len(x) >= 5 for x in xs) and all(not (a & b) for i, a in enumerate(xs) for b in xs[i + 1 :]), (
        "markers staggered"
    )
    # At full confidence (after contact) SIR's markers are there, on its line.
    sir = [mk["y"][i] for i, s in enumerate(mk["symbol"]) if s == pairs["SIR rigid"]["marker"]]
    assert any(y == 1.0 for y in sir)


def test_legend_click_hides_a_trace_and_double_click_shows_only_it(dashboard: Any) -> None:
    info = dashboard(scene=False)
    page = info.page
    run_to_end(page)
    page.click('#legend .item[data-key="sir/rigid"]')
    page.wait_for_function("window.csf.hidden.has('sir/rigid')")
    vis = {x["name"]: x["visible"] for x in chart(page, "chart-a")}
    assert vis["SIR rigid"] == "legendonly" and vis["NIPF rigid"] is True
    assert page.locator('#legend .item[data-key="sir/rigid"]').get_attribute("aria-pressed") == "false"
    page.dblclick('#legend .item[data-key="nipf/rigid"]')
    page.wait_for_function("window.csf.hidden.size > 3")
    vis = {x["name"]: x["visible"] for x in chart(page, "chart-a")}
    shown = {n for n, v in vis.items() if v is True and n != "markers"}
    assert shown == {"NIPF rigid"}, shown
    page.dblclick('#legend .item[data-key="nipf/rigid"]')  # again: everything back
    page.wait_for_function("window.csf.hidden.size === 0")


def _deuteranopia(hex_color: str) -> np.ndarray:
    """sRGB → linear → Machado et al. (2009) deuteranopia (severity 1) → linear RGB."""
    c = np.array([int(hex_color[i : i + 2], 16) / 255 for i in (1, 3, 5)])
    lin = np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)
    m = np.array([[0.367322, 0.860646, -0.227968], [0.280085, 0.672501, 0.047413], [-0.011820, 0.042940, 0.968881]])
    return np.clip(m @ lin, 0, 1)


def test_filters_are_told_apart_without_red_green_vision(dashboard: Any) -> None:
    info = dashboard(scene=False)
    page = info.page
    pairs = page.evaluate("window.csf.run.pairs")
    cols = {p["filter"]: p["color"] for p in pairs}
    assert len({p["marker"] for p in pairs}) == len(pairs), "a marker per filter: a cue besides colour"
    sim = {f: _deuteranopia(c) for f, c in cols.items()}
    names = list(sim)
    closest = min(float(np.linalg.norm(sim[a] - sim[b])) for i, a in enumerate(names) for b in names[i + 1 :])
    # Measured: red #d62728 vs green #2ca02c (the old SIR/FSPF pair) are 0.067 apart in linear
    # RGB for a deuteranope; the Okabe–Ito pair vermillion/bluish green 0.20 (three times as far),
    # and no two filters are closer than that.
    assert closest > 0.15, f"two filters look alike with deuteranopia: {closest:.3f}"
    assert math.dist(sim["sir"], sim["fspf"]) > 2 * 0.067
    svg = page.locator('#legend .item[data-key="sir/rigid"] svg').inner_html()
    assert "circle" in svg, "the legend shows the marker too"
