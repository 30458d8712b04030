"""Fixtures for the dashboard's server and browser tests (imported by tests/test_dashboard_*.py,
tests/test_browser_*.py and tests/test_serve.py; not a conftest so that it stays theirs).

- :func:`free_port`: a free TCP port on 127.0.0.1 (other tests run servers too).
- :func:`live_server`: the real app under uvicorn in a background thread on 127.0.0.1, with
  the live-session limits made small enough for tests to see them act.
- :func:`browser` / :func:`new_page`: headless Debian Chromium through Python playwright, with
  every request that does not go to the test server aborted and recorded (the page must work
  offline), and console errors collected per page.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import socket
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest
from needs import missing

ROOT = Path(__file__).resolve().parent.parent
ARTIFACTS = ROOT / "test-artifacts"
CHROMIUM = os.environ.get("CSFILTER_CHROMIUM", "/usr/bin/chromium")
CHROMIUM_ARGS = [
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
    "--use-gl=angle",
    "--use-angle=swiftshader",
    "--enable-unsafe-swiftshader",
]


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def port_is_free(port: int) -> bool:
    """Nothing listens on ``port`` and a server could bind it again (as uvicorn does, with
    SO_REUSEADDR: connections the old server closed may linger in TIME_WAIT, harmlessly)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as c:
        c.settimeout(1.0)
        if c.connect_ex(("127.0.0.1", port)) == 0:
            return False
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind(("127.0.0.1", port))
            s.listen(1)
        except OSError:
            return False
        return True


@dataclass
class Server:
    url: str
    port: int
    app: Any
    thread: threading.Thread
    uvicorn: Any

    @property
    def manager(self) -> Any:
        return self.app.state.live


@pytest.fixture(scope="module")
def live_server() -> Iterator[Server]:
    """The app on a free port, in this process (so tests can look at the sessions directly)."""
    import uvicorn

    env = {
        "CSFILTER_WORKERS": "1",
        "CSFILTER_LIVE_GRACE_S": "1",
        "CSFILTER_LIVE_REAP_EVERY_S": "0.2",
        "CSFILTER_LIVE_MAX_SESSIONS": "4",
        "CSFILTER_LIVE_RETRY_S": "1",
    }
    old = {k: os.environ.get(k) for k in env}
    os.environ.update(env)
    try:
        from app.main import create_app

        app = create_app()
        port = free_port()
        config = uvicorn.Config(app, host="127.0.0.1", port=port, log_level="warning", ws="auto")
        server = uvicorn.Server(config)
        th = threading.Thread(target=server.run, name="test-uvicorn", daemon=True)
        th.start()
        deadline = time.monotonic() + 60
        while not server.started:
            if not th.is_alive() or time.monotonic() > deadline:
                raise RuntimeError("the test server did not start")
            time.sleep(0.05)
        yield Server(f"http://127.0.0.1:{port}", port, app, th, server)
        server.should_exit = True
        th.join(timeout=20)
    finally:
        for k, v in old.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def wait_for(cond: Callable[[], Any], timeout: float = 10.0, every: float = 0.05, what: str = "condition") -> Any:
    deadline = time.monotonic() + timeout
    while True:
        v = cond()
        if v:
            return v
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout} s waiting for {what}")
        time.sleep(every)


# ---------------------------------------------------------------------- browser
def _chromium_missing() -> str | None:
    if not Path(CHROMIUM).exists() and shutil.which(CHROMIUM) is None:
        return f"no Chromium at {CHROMIUM} (apt-get install chromium, or set CSFILTER_CHROMIUM)"
    try:
        import playwright.sync_api  # noqa: F401
    except ImportError:
        return "python playwright is not installed (pip install -e '.[test]')"
    return None


@pytest.fixture(scope="module")
def browser() -> Iterator[Any]:
    reason = _chromium_missing()
    if reason:
        missing(reason)
    from playwright.sync_api import sync_playwright

    with sync_playwright() as pw:
        b = pw.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS, headless=True)
        try:
            yield b
        finally:
            b.close()


@dataclass
class PageInfo:
    page: Any
    context: Any
    console_errors: list[str] = field(default_factory=list)
    outside_requests: list[str] = field(default_factory=list)


@pytest.fixture
def new_page(browser: Any, live_server: Server) -> Iterator[Callable[..., PageInfo]]:
    """Open pages (each in its own browser context unless ``context`` is given)."""
    opened: list[PageInfo] = []
    contexts: list[Any] = []

    def make(width: int = 1600, height: int = 900, context: Any = None, dark: bool | None = None) -> PageInfo:
        ctx = context
        if ctx is None:
            ctx = browser.new_context(
                viewport={"width": width, "height": height},
                device_scale_factor=1,
                color_scheme="dark" if dark else "light",
            )
            contexts.append(ctx)
        page = ctx.new_page()
        info = PageInfo(page, ctx)

        def on_console(msg: Any) -> None:
            if msg.type == "error":
                info.console_errors.append(msg.text)

        page.on("console", on_console)
        page.on("pageerror", lambda exc: info.console_errors.append(f"pageerror: {exc}"))

        def route(r: Any) -> None:
            url = r.request.url
            if url.startswith(live_server.url) or url.startswith(("data:", "blob:", "about:")):
                r.continue_()
            else:
                info.outside_requests.append(url)
                r.abort()

        page.route("**/*", route)
        opened.append(info)
        return info

    yield make
    for info in opened:
        with contextlib.suppress(Exception):
            info.page.close()
    for ctx in contexts:
        with contextlib.suppress(Exception):
            ctx.close()


def open_dashboard(
    new_page: Callable[..., PageInfo], server: Server, path: str = "/", scene: bool = True, **kw: Any
) -> PageInfo:
    """A new page on the dashboard, once its first run is there (and its 3-D scene connected, if ``scene``)."""
    info = new_page(**kw)
    info.page.goto(server.url + path)
    cond = "window.csf && window.csf.run" + (" && window.csf.sceneClients > 0" if scene else "")
    info.page.wait_for_function(cond, timeout=30_000)
    return info


def session_of(page: Any, server: Server) -> Any:
    """The server's live session behind a page."""
    sess = server.manager.get(page.evaluate("window.csf.sid"))
    assert sess is not None
    return sess


def screenshot(page: Any, name: str) -> Path:
    ARTIFACTS.mkdir(exist_ok=True)
    path = ARTIFACTS / f"{name}.png"
    page.screenshot(path=str(path))
    return path
