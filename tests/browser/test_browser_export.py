"""Issue 26.4, take the run home, in real headless Chromium: "Save this run" writes one HTML file
that opens from file:// in a browser with no network at all, and its charts hold the data the
server sent (the engine's run of the config saved in the same file, to the wire's four decimals);
its 2-D replay plays; it holds the config and the caption the page showed. Each chart saves as a
PNG at four times its size on screen, and as an SVG."""

from __future__ import annotations

import json
import struct
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from browser_util import wait_drawn
from conftest_web import screenshot

from csfilter.params import RunConfig
from csfilter.runner import run as run_config

pytestmark = [pytest.mark.browser, pytest.mark.server]


def _menu_download(page: Any, item: str, tmp: Path) -> list[Path]:
    page.click("#file-menu summary")
    with page.expect_download(timeout=60_000) as d:
        page.click(item)
    out = tmp / d.value.suggested_filename
    d.value.save_as(out)
    return [out]


def test_saved_run_opens_offline_with_the_servers_data(dashboard: Any, browser: Any, tmp_path: Path) -> None:
    info = dashboard(scene=False, path="/?mode=teach", width=1366, height=768)
    page = info.page
    page.click("#to-end")
    wait_drawn(page, 500)
    page.wait_for_function("window.csf.stages !== null", timeout=15_000)
    caption = page.locator("#caption").inner_text()
    assert caption
    (path,) = _menu_download(page, "#save-run", tmp_path)
    assert path.suffix == ".html" and path.stat().st_size > 1_000_000, "Plotly.js is inlined"
    html = path.read_text()
    assert "/vendor/" not in html.split("<script>")[0] and 'src="http' not in html, "nothing to fetch"
    # Opened from the file, in a context with no network (every request refused and recorded).
    ctx = browser.new_context(viewport={"width": 1280, "height": 900}, offline=True)
    asked: list[str] = []
    ctx.route(
        "**/*",
        lambda r: (
            (asked.append(r.request.url), r.abort())
            if not r.request.url.startswith(("file:", "data:", "blob:"))
            else r.continue_()
        ),
    )
    errors: list[str] = []
    saved = ctx.new_page()
    saved.on("pageerror", lambda e: errors.append(str(e)))
    saved.goto(path.as_uri())
    saved.wait_for_function(
        "window.csfSaved && document.querySelectorAll('.chart .main-svg').length > 0", timeout=30_000
    )
    doc = saved.evaluate("window.csfSaved")
    assert asked == [] and errors == [], (asked, errors)
    # The config in the file reruns to the charts in the file (the wire sends four decimals).
    cfg = RunConfig.from_dict({**doc["config"], "traces": "all"})
    ref = run_config(cfg)
    assert doc["config"] == page.evaluate("window.csf.run.config")
    conf = saved.evaluate("""(() => { const el = [...document.querySelectorAll('.chart')].find(e => e.data && e.data.some(t => t.name === 'NIPF rigid'));
        return Object.fromEntries(el.data.filter(t => / rigid$/.test(t.name)).map(t => [t.name, t.y.map(v => v === null ? NaN : v)])); })()""")
    assert set(conf) >= {"SIR rigid", "NIPF rigid", "FSPF rigid"}
    for name, ys in conf.items():
        pair = name.split()[0].lower() + "/rigid"
        np.testing.assert_allclose(
            np.asarray(ys, float), np.round(ref.trace(pair, "confidence"), 4), atol=1e-9, err_msg=name
        )
    # Every chart the page showed, trace for trace.
    shown = page.evaluate(
        "[...document.querySelectorAll('main .chart')].filter(e => e.offsetParent && e.data).map(e => e.data.length)"
    )
    assert [len(c["data"]) for c in doc["charts"]] == shown
    # The caption, the config as text, the replay playing.
    assert caption in doc["captions"][-1] or any(caption in c for c in doc["captions"]), doc["captions"]
    assert json.loads(saved.locator("#config").inner_text()) == doc["config"]
    before = saved.locator("#replay-clock").inner_text()
    saved.fill("#replay-t", "0")
    saved.dispatch_event("#replay-t", "input")
    assert saved.locator("#replay-clock").inner_text() != before
    x0 = saved.evaluate("document.querySelector('#replay rect[fill=\"#15171c\"]').getAttribute('x')")
    saved.click("#replay-play")
    saved.wait_for_function(
        f"document.querySelector('#replay rect[fill=\"#15171c\"]').getAttribute('x') !== '{x0}'", timeout=10_000
    )
    screenshot(saved, "saved-run-offline")
    ctx.close()
    assert info.console_errors == [], info.console_errors


def test_charts_save_as_print_resolution_png_and_svg(dashboard: Any, tmp_path: Path) -> None:
    info = dashboard(scene=False, width=1600, height=900)
    page = info.page
    page.click("#to-end")
    wait_drawn(page, 500)
    sizes = page.evaluate(
        "[...document.querySelectorAll('main .chart')].filter(e => e.offsetParent && e.data).map(e => [e.clientWidth, e.clientHeight])"
    )
    assert len(sizes) == 3
    got: list[Path] = []
    pngs: list[Any] = []
    page.on("download", lambda d: pngs.append(d) if d.suggested_filename.endswith(".png") else None)
    page.click("#file-menu summary")
    page.click("#save-png")
    page.wait_for_function("document.querySelector('#toast').textContent.includes('PNG')", timeout=60_000)
    page.wait_for_timeout(500)
    assert len(pngs) == 3, [d.suggested_filename for d in pngs]
    for d, (w, h) in zip(pngs, sizes, strict=True):
        out = tmp_path / d.suggested_filename
        d.save_as(out)
        got.append(out)
        data = out.read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n"
        pw, ph = struct.unpack(">II", data[16:24])
        assert (pw, ph) == (4 * w, 4 * h), (out.name, pw, ph, w, h)
    svgs: list[Any] = []
    page.on("download", lambda d: svgs.append(d) if d.suggested_filename.endswith(".svg") else None)
    page.click("#file-menu summary")
    page.click("#save-svg")
    page.wait_for_function("document.querySelector('#toast').textContent.includes('SVG')", timeout=60_000)
    page.wait_for_timeout(500)
    assert len(svgs) == 3
    out = tmp_path / svgs[0].suggested_filename
    svgs[0].save_as(out)
    text = out.read_text()
    assert text.startswith("<svg") and "<path" in text
    assert info.console_errors == [], info.console_errors
