"""Charts draw what the server sent, also when a run has more steps than a chart has pixel columns:
each line keeps, per column, the first, lowest, highest and last of the rows that fall in it (in
real headless Chromium against a real server)."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
from browser_util import gen, wait_drawn
from conftest_web import Server

pytestmark = [pytest.mark.browser, pytest.mark.server]


def reduced(y: np.ndarray, cols: int) -> list[int]:
    """The rows kept for ``cols`` pixel columns: an independent statement of the page's rule."""
    n = len(y)
    keep: list[int] = []
    for c in range(cols):
        a, b = (c * n) // cols, ((c + 1) * n) // cols
        if b <= a:
            continue
        seg = y[a:b]
        ok = ~np.isnan(seg)
        pts = {a, b - 1} if not ok.any() else {a, b - 1, a + int(np.nanargmin(seg)), a + int(np.nanargmax(seg))}
        keep += sorted(pts)
    return keep


def test_a_long_run_is_drawn_with_every_extreme_of_each_pixel_column(new_page: Any, live_server: Server) -> None:
    info = new_page(width=1280, height=720)
    page = info.page
    page.goto(live_server.url)
    page.wait_for_function("window.csf && window.csf.run", timeout=30_000)
    g = gen(page)
    page.click("#more summary")
    box = page.locator('.param[data-param="steps"] input[type=number]')
    box.scroll_into_view_if_needed()
    box.fill("6000")
    box.press("Enter")
    page.wait_for_function(f"window.csf.gen > {g} && window.csf.run.steps === 6000", timeout=15_000)
    page.click("#to-end")
    wait_drawn(page, 6000)
    got = page.evaluate("""(() => {
        const el = document.getElementById('chart-track'), d = window.csf.data;
        const line = el.data.find(t => t.name === 'NIPF rigid'), kal = el.data.find(t => t.name === 'Kalman');
        return {cols: window.csf.built['chart-track'].cols, width: el._fullLayout._size.w,
                x: Array.from(line.x), y: Array.from(line.y), kx: Array.from(kal.x), ky: Array.from(kal.y),
                time: Array.from(d.time), sent: Array.from(d.x['nipf/rigid'].subarray(0, d.n)),
                kal: Array.from(d.kalman_x.subarray(0, d.n))};
    })()""")
    cols = got["cols"]
    assert cols <= got["width"] + 1, "no more columns than the plot has pixels"
    time = np.asarray(got["time"])
    for xs, ys, sent in ((got["x"], got["y"], got["sent"]), (got["kx"], got["ky"], got["kal"])):
        y = np.asarray(sent, float)
        keep = reduced(y, cols)
        assert len(xs) == len(keep) < 4 * cols + 1 < len(y), "reduced to at most four points per column"
        np.testing.assert_array_equal(np.asarray(xs), time[keep])
        np.testing.assert_array_equal(np.asarray(ys), y[keep])  # drawn == sent, at the rows kept
        assert max(ys) == np.nanmax(y) and min(ys) == np.nanmin(y)
    assert info.console_errors == [], info.console_errors
