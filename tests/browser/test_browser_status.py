"""What the page says about its connection and its settings, in real headless Chromium: after the
server restarts, the banner says so and for how long the connection was down (not that it was
down "for longer than 30 s" after 5); with every filter rigid, a refused stiffness K (which the
rigid model does not use) stays by its control and the status does not name it."""

from __future__ import annotations

import re
import time
from typing import Any

import pytest
from conftest_web import screenshot
from server_util import LiveServer

pytestmark = [pytest.mark.browser, pytest.mark.server]


def test_banner_after_a_server_restart_says_the_server_restarted(browser: Any) -> None:
    first = LiveServer().start()
    second = None
    ctx = browser.new_context(viewport={"width": 1366, "height": 768})
    try:
        page = ctx.new_page()
        page.goto(first.url)
        page.wait_for_function("window.csf && window.csf.run", timeout=60_000)
        sid = page.evaluate("window.csf.sid")
        t0 = time.monotonic()
        first.stop()
        page.wait_for_function("document.querySelector('#conn').textContent.includes('reconnecting')", timeout=15_000)
        second = LiveServer(env={"CSFILTER_TEST_PORT": str(first.port)}).start()
        page.wait_for_function(f"window.csf.sid && window.csf.sid !== {sid!r}", timeout=30_000)
        down = time.monotonic() - t0
        assert down < 30, f"the restart took {down:.0f} s: longer than the server keeps a session (30 s)"
        text = page.locator("#banner").inner_text()
        assert "restarted" in text, text
        assert "longer than" not in text, text
        said = int(re.search(r"down for (\d+) s", text).group(1))  # type: ignore[union-attr]
        assert 1 <= said <= down + 1, (said, down)
        screenshot(page, "banner-after-restart")
    finally:
        ctx.close()
        first.__exit__(None, None, None)
        if second is not None:
            second.__exit__(None, None, None)


def test_refused_k_with_rigid_filters_is_not_named_in_the_status(dashboard: Any) -> None:
    info = dashboard(scene=False, width=1366, height=768)
    page = info.page
    assert page.evaluate("window.csf.run.config.models") == ["rigid"]
    assert "not used by the rigid model" in page.evaluate(
        "getComputedStyle(document.querySelector('.param[data-param=stiffness] .label'), '::after').content"
    )
    page.fill("#p-stiffness", "-5")
    page.press("#p-stiffness", "Enter")
    page.wait_for_function("document.querySelector('.param[data-param=stiffness] .error').textContent.includes('-5')")
    page.wait_for_timeout(300)
    status = page.locator("#status")
    assert "Stiffness" not in status.inner_text() and "bad" not in (status.get_attribute("class") or ""), (
        status.inner_text()
    )
    # A change that the rigid filters do use still goes through.
    g = page.evaluate("window.csf.gen")
    page.fill("#p-input_noise", "0.7")
    page.press("#p-input_noise", "Enter")
    page.wait_for_function(f"window.csf.gen > {g} && window.csf.run.config.params.input_noise === 0.7")
    page.wait_for_timeout(300)
    assert "Stiffness" not in status.inner_text(), status.inner_text()
    # With a compliant model K matters: the status names it.
    page.click('#models label:has(input[value="compliant"])')
    page.wait_for_function("document.querySelector('#status').textContent.includes('Stiffness K')", timeout=15_000)
    assert "bad" in (status.get_attribute("class") or "")
    assert info.console_errors == [] or all("400" in e or "refused" in e for e in info.console_errors), (
        info.console_errors
    )
