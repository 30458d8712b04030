"""Issue 26.5, the first chart: the dashboard loads Plotly.js's partial bundle (scatter and bar,
1.2 MB to parse instead of 4.8 MB), and the pages that need more get the full one: the WebGL
lines (``?render=gl``) and the sweep page's heatmap. In real headless Chromium."""

from __future__ import annotations

import functools
import re
from typing import Any

import httpx
import pytest
from conftest_web import (  # noqa: F401
    Server,
    browser,
    live_server,
    new_page,
    open_dashboard,
)

pytestmark = [pytest.mark.browser, pytest.mark.server]

# The trace types a loaded Plotly.js knows.
TRACE_TYPES = "() => Object.keys(Plotly.PlotSchema.get().traces).sort()"


@pytest.fixture
def dashboard(new_page: Any, live_server: Server) -> Any:
    return functools.partial(open_dashboard, new_page, live_server)


def _charts_drawn(page: Any) -> list[set[str]]:
    page.click("#to-end")
    page.wait_for_function(
        "window.csf.drawn.gen === window.csf.gen && window.csf.drawn.rows === window.csf.run.steps", timeout=30_000
    )
    return page.evaluate(
        "() => [...document.querySelectorAll('main .chart')].filter((e) => e.data && e.offsetParent)"
        ".map((e) => [...new Set(e.data.map((t) => t.type))])"
    )


def test_dashboard_draws_with_the_partial_bundle(dashboard: Any, live_server: Server) -> None:
    info = dashboard(scene=False)
    page = info.page
    types = page.evaluate(TRACE_TYPES)
    assert "scatter" in types and "bar" in types
    assert "scattergl" not in types and "heatmap" not in types, types  # the partial bundle, not the full one
    charts = _charts_drawn(page)
    assert len(charts) >= 3 and all(set(c) == {"scatter"} for c in charts), charts
    # The bundle on the wire: the partial one is a quarter of the full one.
    part = httpx.get(live_server.url + "/vendor/plotly.min.js", headers={"Accept-Encoding": "identity"}).content
    full = httpx.get(live_server.url + "/vendor/plotly-full.min.js", headers={"Accept-Encoding": "identity"}).content
    assert b"plotly.js (basic - minified)" in part[:200]
    assert len(part) < 0.35 * len(full), (len(part), len(full))
    # How it works: the histogram's bars come from the same bundle.
    page.click('#modes button[data-mode="teach"]')
    page.wait_for_function("window.csf.stages !== null", timeout=15_000)
    page.wait_for_function(
        "(() => { const e = document.getElementById('chart-hist'); return e && e.data && e.data.some((t) => t.type === 'bar'); })()",
        timeout=15_000,
    )
    assert info.console_errors == [], info.console_errors


def test_webgl_lines_load_the_full_bundle(dashboard: Any) -> None:
    info = dashboard(path="/?render=gl", scene=False)
    page = info.page
    assert "scattergl" in page.evaluate(TRACE_TYPES)
    charts = _charts_drawn(page)
    assert charts and all("scattergl" in c for c in charts), charts
    assert info.console_errors == [], info.console_errors


def test_sweep_page_has_the_heatmap(new_page: Any, live_server: Server) -> None:
    info = new_page()
    info.page.goto(live_server.url + "/sweep")
    info.page.wait_for_function("window.Plotly !== undefined", timeout=30_000)
    assert "heatmap" in info.page.evaluate(TRACE_TYPES)
    assert info.console_errors == [], info.console_errors


def test_modules_are_preloaded_once_each(new_page: Any, live_server: Server) -> None:
    """The page names every module app.js reaches as a modulepreload (fetched at once, not level by
    level), each with the same versioned URL its importer asks for: one request per module."""
    from conftest_web import ROOT
    from test_browser_regressions import module_graph

    html = httpx.get(live_server.url + "/").text
    preloads = re.findall(r'<link rel="modulepreload" href="/static/([\w.]+\.js)\?v=([0-9a-f]+)">', html)
    graph = module_graph(ROOT / "static", "app.js") - {"app.js"}
    assert {m for m, _ in preloads} == graph
    info = new_page()
    urls: list[str] = []
    info.page.on("request", lambda r: urls.append(r.url))
    info.page.goto(live_server.url + "/")
    info.page.wait_for_function("window.csf && window.csf.run", timeout=30_000)
    for m, v in preloads:
        asked = [u for u in urls if f"/static/{m}" in u]
        assert asked == [f"{live_server.url}/static/{m}?v={v}"], (m, asked)
    assert [u for u in urls if "/api/schema" in u] == [f"{live_server.url}/api/schema"]  # asked once, early
    assert info.console_errors == [], info.console_errors
