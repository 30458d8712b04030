"""A class following the lecturer's tab: 60 read-only viewers (real Chromium pages plus websocket
clients speaking the page's protocol) on one shared stream that costs the server one session."""

from __future__ import annotations

import json
import threading
import time
from typing import Any

import pytest
from browser_util import gen, wait_drawn, wait_new_run
from conftest_web import PageInfo, Server, wait_for

from app.live import decode_message

pytestmark = [pytest.mark.browser, pytest.mark.server, pytest.mark.slow]

VIEWERS = 60
PAGES = 3  # real browser pages; the rest are websocket clients


class Viewer(threading.Thread):
    """A follower without a browser: records every message until ``stop`` (bounded in time)."""

    def __init__(self, url: str, deadline: float):
        super().__init__(daemon=True)
        self.url, self.deadline = url, deadline
        self.msgs: list[dict[str, Any]] = []
        self.ready = threading.Event()
        self.stop = threading.Event()
        self.error: Exception | None = None

    def run(self) -> None:
        from websockets.sync.client import connect

        try:
            with connect(self.url, open_timeout=20, max_size=64 << 20) as ws:
                while not self.stop.is_set() and time.monotonic() < self.deadline:
                    try:
                        m = decode_message(ws.recv(timeout=0.5))
                    except TimeoutError:
                        continue
                    self.msgs.append(m)
                    if m["type"] == "hello":
                        self.ready.set()
                    if m["type"] == "state" and m.get("done") and self.stop.is_set():
                        break
        except Exception as e:  # recorded: the test fails with it
            self.error = e
            self.ready.set()

    def conf(self, gen: int, name: str) -> list[float | None]:
        out: list[float | None] = []
        for m in list(self.msgs):  # a snapshot: the thread may still append
            if m["type"] == "run" and m["gen"] == gen:
                out = []
            if m["type"] == "steps" and m["gen"] == gen:
                assert m["start"] == len(out), "steps in order, without gaps"
                out += m["conf"][name]
        return out


def test_sixty_viewers_follow_one_session_read_only(new_page: Any, live_server: Server) -> None:
    m = live_server.manager
    wait_for(lambda: not m.sessions, timeout=10, what="earlier sessions to be reaped")
    lecturer: PageInfo = new_page(width=1366, height=768)
    lp = lecturer.page
    lp.goto(live_server.url)
    lp.wait_for_function("window.csf && window.csf.run && window.csf.followToken", timeout=30_000)
    token = lp.evaluate("window.csf.followToken")
    deadline = time.monotonic() + 120
    pages = []
    for _ in range(PAGES):
        info = new_page(width=1280, height=720)
        info.page.goto(f"{live_server.url}/?follow={token}")
        pages.append(info)
    ws_url = live_server.url.replace("http", "ws") + f"/api/live/ws?follow={token}"
    viewers = [Viewer(ws_url, deadline) for _ in range(VIEWERS - PAGES)]
    for v in viewers:
        v.start()
    for v in viewers:
        assert v.ready.wait(30) and v.error is None, v.error
    for info in pages:
        info.page.wait_for_function("window.csf && window.csf.run", timeout=30_000)
    sess = m.get(lp.evaluate("window.csf.sid"))
    assert sess is not None
    wait_for(lambda: len(sess.followers) == VIEWERS, timeout=20, what="60 followers")
    assert len(m.sessions) == 1, "60 viewers cost one session"
    # The lecturer changes a setting and runs to the end; everyone sees exactly that.
    g = gen(lp)
    lp.fill("#seed", "2")
    lp.press("#seed", "Enter")
    wait_new_run(lp, g)
    lp.click("#to-end")
    wait_drawn(lp, 500)
    g = gen(lp)
    want = lp.evaluate("window.csf.data.conf['nipf/rigid']")
    assert len(want) == 500
    for info in pages:
        p = info.page
        p.wait_for_function(f"window.csf.gen === {g} && window.csf.drawn.rows === 500", timeout=30_000)
        assert p.evaluate("window.csf.data.conf['nipf/rigid']") == want
        assert p.evaluate("window.csf.run.config.seed") == 2
        assert p.locator("#play").is_disabled() and p.locator("#seed").is_disabled(), "read-only"
        assert p.locator("#seed").input_value() == "2", "the controls show the lecturer's settings"
        assert "watching" in p.locator("#conn").inner_text()
    for v in viewers:  # a viewer reads until it is stopped: stopped once it holds the run (a loaded machine lags)
        wait_for(lambda v=v: len(v.conf(g, "nipf/rigid")) == 500, timeout=30, what="a viewer's steps")
        assert v.conf(g, "nipf/rigid") == want
    for v in viewers:
        v.stop.set()
    # The viewers' pages draw the scene too (their own viser clients, redrawn at a lower rate).
    wait_for(lambda: len(sess.follower_views) == PAGES, timeout=30, what="the viewers' scenes")
    # The lecturer switches to "how it works" and steps through a stage: the class follows.
    lp.click('#modes button[data-mode="teach"]')
    lp.wait_for_function("window.csf.stages !== null", timeout=15_000)
    lp.keyboard.press("ArrowRight")
    lp.wait_for_function("window.csf.stage === 2")
    for info in pages:
        info.page.wait_for_function(
            "document.documentElement.dataset.mode === 'teach' && window.csf.stages !== null && window.csf.stage === 2",
            timeout=15_000,
        )
        assert info.page.locator("#caption").inner_text() == lp.locator("#caption").inner_text()
    # A viewer's commands change nothing.
    from websockets.sync.client import connect

    with connect(ws_url, open_timeout=10) as ws:
        ws.send(json.dumps({"type": "config", "config": {"seed": 99}}))
        ws.send(json.dumps({"type": "reset"}))
        time.sleep(0.5)
    assert sess.config.seed == 2 and sess.run_.row >= 1 and sess.run_.teach_pair is not None
    for v in viewers:
        v.join(timeout=10)
    for info in pages:
        assert info.console_errors == [], info.console_errors
    assert lecturer.console_errors == [], lecturer.console_errors


def test_a_follow_link_without_its_session_says_why_and_retries(new_page: Any, live_server: Server) -> None:
    info = new_page()
    p = info.page
    p.goto(f"{live_server.url}/?follow=nosuchsession0")
    p.wait_for_function(
        "document.querySelector('#banner').textContent.includes('no live session for this follow link')", timeout=15_000
    )
    assert "Trying again" in p.locator("#banner").inner_text()
    p.wait_for_function("window.csf.retries >= 2", timeout=15_000)
