"""A follower's page in Chromium: its controls are the lecturer's, shown read-only (disabled, under a
note that says so), and it is told when the lecturer's tab leaves or reloads — and when it is back.
The lecturer's reload takes the same session back with the control token its tab kept."""

from __future__ import annotations

from typing import Any

import pytest
from conftest_web import PageInfo, Server, screenshot

pytestmark = [pytest.mark.browser, pytest.mark.server]

BANNERS = """(() => { window.__banners = [];
  new MutationObserver(() => window.__banners.push(document.querySelector('#banner').textContent))
    .observe(document.querySelector('#banner'), { childList: true, characterData: true, subtree: true }); })()"""


def test_a_follower_sees_read_only_controls_and_is_told_when_the_lecturer_leaves(
    new_page: Any, live_server: Server
) -> None:
    lecturer: PageInfo = new_page(width=1366, height=768)
    lp = lecturer.page
    lp.goto(live_server.url)
    lp.wait_for_function("window.csf && window.csf.run && window.csf.followToken && window.csf.control", timeout=30_000)
    sid, token = lp.evaluate("window.csf.sid"), lp.evaluate("window.csf.followToken")
    follower: PageInfo = new_page(width=1366, height=768)
    fp = follower.page
    fp.goto(f"{live_server.url}/?follow={token}")
    fp.wait_for_function(
        "window.csf && window.csf.run && document.querySelectorAll('#main-params input').length > 0", timeout=30_000
    )
    assert fp.evaluate("window.csf.control") is None, "a follower holds no control token"

    # Read-only: the controls are shown, every one disabled, under a note that says why.
    note = fp.locator("#readonly-note")
    assert note.is_visible() and "Read-only" in note.inner_text() and "lecturer" in note.inner_text()
    assert fp.locator("#main-params").is_visible() and fp.locator("#play").is_visible()
    enabled = fp.evaluate(
        "[...document.querySelectorAll('.owner-controls :is(input, select, button)')].filter(e => !e.disabled).map(e => e.id || e.name)"
    )
    assert enabled == [], enabled
    assert not fp.locator("#upload-log").is_visible() and not fp.locator("#follow-link").is_visible()
    # … and they show the lecturer's settings, as the lecturer changes them.
    lp.fill("#seed", "5")
    lp.press("#seed", "Enter")
    fp.wait_for_function(
        "window.csf.run.config.seed === 5 && document.querySelector('#seed').value === '5'", timeout=15_000
    )
    fp.evaluate(BANNERS)

    # The lecturer reloads: the follower is told it left, then that it is back; the same session.
    lp.reload()
    lp.wait_for_function("window.csf && window.csf.run && window.csf.sid", timeout=30_000)
    assert lp.evaluate("window.csf.sid") == sid, "the reload took the session back with its control token"
    fp.wait_for_function(
        "window.csf.ownerAway === false && window.__banners.some(t => t.includes('disconnected'))", timeout=15_000
    )
    assert any("disconnected" in t for t in fp.evaluate("window.__banners"))

    # The lecturer closes the tab: the follower says so, in its banner and its connection badge.
    lp.close()
    fp.wait_for_function("window.csf.ownerAway === true", timeout=15_000)
    banner = fp.locator("#banner").inner_text()
    assert "lecturer" in banner and "disconnected" in banner, banner
    assert "lecturer away" in fp.locator("#conn").inner_text()
    path = screenshot(fp, "follower-lecturer-gone")
    assert path.exists()
    assert follower.console_errors == [], follower.console_errors


def test_a_follow_link_opened_while_the_lecturer_is_away_says_so(new_page: Any, live_server: Server) -> None:
    lecturer: PageInfo = new_page()
    lp = lecturer.page
    lp.goto(live_server.url)
    lp.wait_for_function("window.csf && window.csf.run && window.csf.followToken", timeout=30_000)
    token = lp.evaluate("window.csf.followToken")
    first: PageInfo = new_page()
    first.page.goto(f"{live_server.url}/?follow={token}")  # keeps the session alive while the lecturer is away
    first.page.wait_for_function("window.csf && window.csf.run", timeout=30_000)
    lp.close()
    first.page.wait_for_function("window.csf.ownerAway === true", timeout=15_000)
    late: PageInfo = new_page()
    late.page.goto(f"{live_server.url}/?follow={token}")
    late.page.wait_for_function("window.csf && window.csf.run && window.csf.ownerAway === true", timeout=30_000)
    assert "disconnected" in late.page.locator("#banner").inner_text()
