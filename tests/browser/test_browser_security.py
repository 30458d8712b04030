"""A page of another site, open in the user's real browser, cannot drive the server.

The app runs on 127.0.0.1 (``live_server``); a second origin is a plain HTTP server on another
port of 127.0.0.1 serving one page, as a site the user happens to visit would. In headless
Chromium that page tries what the hardening issue found it could do: open the live websocket
(take the live sessions), open viser's websocket, post a form (start runs, with a log upload or a
text/plain body shaped like JSON), and fetch without CORS. Each is refused and leaves no session
and no run on the server, while the dashboard served from the app's own origin works (its live
session, its 3-D scene over the forwarded viser websocket, a POST of its own).
"""

from __future__ import annotations

import contextlib
import threading
from collections.abc import Iterator
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from typing import Any

import httpx
import pytest
from conftest_web import Server

pytestmark = [pytest.mark.browser, pytest.mark.server]

FOREIGN_PAGE = """<!doctype html><html><body>
<form id="upload" method="post" enctype="multipart/form-data" action="{app}/api/runs">
  <input type="file" name="log" id="log"><input type="hidden" name="config" value='{{"trials": 1}}'>
</form>
<form id="plain" method="post" enctype="text/plain" action="{app}/api/runs">
  <input type="hidden" name='{{"params": {{"steps": 10}}, "x": "' value='"}}'>
</form>
<script>
window.tryWebSocket = (url) => new Promise((resolve) => {{
  const ws = new WebSocket(url);
  const timer = setTimeout(() => resolve("no answer"), 10000);
  ws.onopen = () => {{ clearTimeout(timer); resolve("open"); ws.close(); }};
  ws.onclose = (e) => {{ clearTimeout(timer); resolve("closed " + e.code); }};
}});
window.attachLog = () => {{
  const dt = new DataTransfer();
  dt.items.add(new File(["time,position,force\\n0,0,1\\n0.002,0,1\\n0.004,0,1\\n"], "log.csv", {{type: "text/csv"}}));
  document.getElementById("log").files = dt.files;
}};
</script></body></html>"""


@pytest.fixture(scope="module")
def foreign_origin(live_server: Server) -> Iterator[str]:
    page = FOREIGN_PAGE.format(app=live_server.url).encode()

    class Handler(BaseHTTPRequestHandler):
        def do_GET(self) -> None:
            self.send_response(200)
            self.send_header("Content-Type", "text/html; charset=utf-8")
            self.send_header("Content-Length", str(len(page)))
            self.end_headers()
            self.wfile.write(page)

        def log_message(self, *args: Any) -> None:
            return None

    httpd = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
    thread = threading.Thread(target=httpd.serve_forever, daemon=True)
    thread.start()
    try:
        yield f"http://127.0.0.1:{httpd.server_address[1]}"
    finally:
        httpd.shutdown()
        httpd.server_close()
        thread.join(5)


@pytest.fixture
def foreign_page(browser: Any, foreign_origin: str) -> Iterator[Any]:
    context = browser.new_context()
    page = context.new_page()
    page.goto(foreign_origin + "/page.html")
    try:
        yield page
    finally:
        with contextlib.suppress(Exception):
            context.close()


def run_count(server: Server) -> int:
    """Every run the server holds a record of (the list of runs is each owner's own: not this)."""
    with httpx.Client(base_url=server.url, timeout=30) as c:
        return int(c.get("/api/runs").json()["runs_kept"])


def test_a_foreign_page_cannot_open_the_live_or_the_viser_websocket(foreign_page: Any, live_server: Server) -> None:
    sessions = set(live_server.manager.sessions)
    ws = live_server.url.replace("http://", "ws://")
    for url in (ws + "/api/live/ws", ws + "/api/live/ws?session=abcdefgh12345678", ws + "/viser/ws/abcdefgh12345678"):
        outcome = foreign_page.evaluate("(url) => window.tryWebSocket(url)", url)
        assert outcome.startswith("closed") and outcome != "closed 1000", (url, outcome)  # 1006: handshake refused
    assert set(live_server.manager.sessions) == sessions  # it took no session


@pytest.mark.parametrize("form", ["upload", "plain"])
def test_a_foreign_form_cannot_start_a_run(foreign_page: Any, live_server: Server, form: str) -> None:
    before = run_count(live_server)
    if form == "upload":
        foreign_page.evaluate("window.attachLog()")
    with foreign_page.expect_navigation() as nav:
        foreign_page.evaluate(f"document.getElementById('{form}').submit()")
    response = nav.value
    assert response is not None and response.status == 403, response and response.status
    assert "cross-origin POST request refused" in foreign_page.content()
    assert run_count(live_server) == before


def test_a_foreign_fetch_cannot_start_a_run(foreign_page: Any, live_server: Server) -> None:
    before = run_count(live_server)
    outcome = foreign_page.evaluate(
        """async (url) => {
        const out = [];
        const form = new FormData();
        form.append("log", new Blob(["time,position,force\\n0,0,1\\n0.002,0,1\\n"]), "log.csv");
        await fetch(url, {method: "POST", mode: "no-cors", body: form}).then(r => out.push(r.type));
        try {  // a JSON body needs a CORS preflight, which the server does not answer
            await fetch(url, {method: "POST", headers: {"Content-Type": "application/json"}, body: "{}"});
            out.push("read");
        } catch (e) { out.push("blocked"); }
        return out;
    }""",
        live_server.url + "/api/runs",
    )
    assert outcome == ["opaque", "blocked"], outcome
    assert run_count(live_server) == before


def test_the_dashboard_on_its_own_origin_still_works(new_page: Any, live_server: Server) -> None:
    info = new_page()
    page = info.page
    page.goto(live_server.url)
    # the live websocket gave the page its run, and the forwarded viser websocket its 3-D scene
    page.wait_for_function("window.csf && window.csf.run && window.csf.sceneClients > 0", timeout=30_000)
    sid = page.evaluate("window.csf.sid")
    assert live_server.manager.get(sid) is not None and live_server.manager.get(sid).views
    before = run_count(live_server)
    status = page.evaluate("""async () => (await fetch("/api/runs", {method: "POST",
        headers: {"Content-Type": "application/json"},
        body: JSON.stringify({filters: ["sir"], models: ["rigid"], params: {steps: 20}})})).status""")
    assert status == 200 and run_count(live_server) == before + 1
    assert not info.console_errors, info.console_errors
