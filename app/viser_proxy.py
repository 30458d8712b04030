"""viser in the same process, behind FastAPI's one port.

The dashboard's 3-D scene is a viser client page in an ``<iframe>``. viser runs its own
websocket server; :class:`ViserHost` starts it on an internal loopback port (``127.0.0.1``,
an ephemeral port) and the app

- serves viser's built client page (one HTML file shipped inside the viser package) at
  ``/viser/``, and
- forwards the page's websocket, ``/viser/ws/{sid}``, to the internal server (:meth:`proxy`),

so a user opens one address and only that port is ever published.

Which tab is which viser client. viser's ``server.scene``/``server.gui`` are shared by every
client, so each tab draws through ``client.scene`` of *its* :class:`viser.ClientHandle`. The
dashboard page puts its live-session id ``sid`` in the websocket URL; the proxy forwards the
connection upstream to ``ws://127.0.0.1:<port>/s/{sid}``, so the internal server sees the sid
in the request path of the raw connection. A low-level connect hook records ``client_id →
sid`` from that path (viser creates the connection, assigns the id and runs the hook before
any message is exchanged), and viser's public ``on_client_connect`` (fired once the client's
first camera message arrives) then hands the :class:`~viser.ClientHandle` to ``on_attach(sid,
client)``. A reconnect (viser's client retries by itself) is a new client id with the same
path, so the scene is simply redrawn for it.

The hook reads two private attributes of viser's websocket server (``_websock_server`` and its
``_live_connections``); they are isolated here and checked at start-up, and the browser tests
exercise the mapping (two tabs, two scenes).
"""

from __future__ import annotations

import asyncio
import contextlib
import gzip
import io
import logging
import re
from collections.abc import Callable
from pathlib import Path
from typing import Any

from fastapi import WebSocket, WebSocketDisconnect

log = logging.getLogger("csfilter.viser")

SID_PATTERN = re.compile(r"^[A-Za-z0-9_-]{8,64}$")
# The dashboard page has its own controls: hide viser's control panel (it would only show
# connection details and dev tools here) and its "software WebGL" notice (a projector laptop
# without a GPU still renders this small scene fine). Added to the <head> of the served page.
_CLIENT_STYLE = (
    b"<style id='csfilter-embed'>.mantine-Paper-root{display:none!important}"
    b"#webgl-software-rendering{display:none!important}</style>"
)
_UPSTREAM_PREFIX = "/s/"


def client_build_dir() -> Path:
    """The directory of viser's built client (``index.html``) inside the installed package."""
    import viser

    return Path(viser.__file__).resolve().parent / "client" / "build"


class ViserHost:
    """One in-process viser server on ``127.0.0.1`` and the sid ↔ client mapping.

    ``on_attach(sid, client)`` / ``on_detach(sid, client)`` are called from viser's threads
    (keep them short and thread-safe; the live sessions post to their own event loop).
    """

    def __init__(self, on_attach: Callable[[str, Any], None], on_detach: Callable[[str, Any], None]):
        self._on_attach = on_attach
        self._on_detach = on_detach
        self._sid_of_client: dict[int, str] = {}
        self.server: Any = None
        self.port: int = 0
        html = (client_build_dir() / "index.html").read_bytes()
        if b"</head>" in html:
            html = html.replace(b"</head>", _CLIENT_STYLE + b"</head>", 1)
        self.index_html = html
        self.index_html_gz = gzip.compress(html, 6)

    # ------------------------------------------------------------------ lifecycle
    def start(self) -> None:
        import viser

        # viser prints a banner with its own (internal) address; users must open the app's port
        # instead, so keep it off the console (it goes to stdout only while the server starts).
        with contextlib.redirect_stdout(io.StringIO()):
            server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
        self.server = server
        self.port = int(server.get_port())
        # Shared by every client and replayed to each on connect, before its first frame: no
        # image-based lighting (its prefiltering is the costliest part of a first frame without
        # a GPU) and no shadows; the default lights light the few boxes of this scene well.
        server.scene.configure_environment_map(hdri=None)
        server.scene.configure_default_lights(True, cast_shadow=False)
        ws_server = getattr(server, "_websock_server", None)
        if ws_server is None or not hasattr(ws_server, "_live_connections"):
            server.stop()
            raise RuntimeError(
                f"viser {viser.__version__}: its websocket server no longer exposes the connection "
                "table the dashboard uses to tell tabs apart (see app/viser_proxy.py)"
            )

        def on_raw_connect(conn: Any) -> None:
            raw = ws_server._live_connections.get(conn.client_id)
            path = getattr(getattr(raw, "request", None), "path", "") or ""
            sid = path.partition("?")[0]
            if sid.startswith(_UPSTREAM_PREFIX):
                self._sid_of_client[conn.client_id] = sid[len(_UPSTREAM_PREFIX) :].strip("/")

        ws_server.on_client_connect(on_raw_connect)

        @server.on_client_connect
        def _(client: Any) -> None:
            sid = self._sid_of_client.get(client.client_id)
            if sid is not None:
                self._on_attach(sid, client)

        @server.on_client_disconnect
        def _(client: Any) -> None:
            sid = self._sid_of_client.pop(client.client_id, None)
            if sid is not None:
                self._on_detach(sid, client)

        log.info("viser %s on 127.0.0.1:%d (internal)", viser.__version__, self.port)

    def stop(self) -> None:
        if self.server is not None:
            self.server.stop()
            self.server = None

    def client_count(self) -> int:
        return 0 if self.server is None else len(self.server.get_clients())

    # ------------------------------------------------------------------ websocket forwarding
    async def proxy(self, ws: WebSocket, sid: str) -> None:
        """Forward one browser websocket to the internal viser server, both ways, until either closes."""
        from websockets.asyncio.client import connect
        from websockets.exceptions import ConnectionClosed
        from websockets.typing import Subprotocol

        if not SID_PATTERN.match(sid) or self.server is None:
            await ws.close(code=1008)
            return
        protocols = [Subprotocol(p) for p in ws.scope.get("subprotocols", [])]
        try:
            upstream = await connect(
                f"ws://127.0.0.1:{self.port}{_UPSTREAM_PREFIX}{sid}",
                subprotocols=protocols or None,
                max_size=50 * 1024 * 1024,
                compression=None,
                open_timeout=10,
            )
        except (OSError, TimeoutError) as e:
            log.warning("viser upstream connect failed: %s", e)
            await ws.close(code=1011)
            return
        await ws.accept(subprotocol=upstream.subprotocol)

        async def down() -> None:  # viser -> browser
            async for msg in upstream:
                if isinstance(msg, bytes):
                    await ws.send_bytes(msg)
                else:
                    await ws.send_text(msg)

        async def up() -> None:  # browser -> viser
            while True:
                msg = await ws.receive()
                if msg["type"] == "websocket.disconnect":
                    return
                if msg.get("bytes") is not None:
                    await upstream.send(msg["bytes"])
                elif msg.get("text") is not None:
                    await upstream.send(msg["text"])

        tasks = [asyncio.create_task(down()), asyncio.create_task(up())]
        try:
            await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
        finally:
            for t in tasks:
                t.cancel()
            for t in tasks:
                with contextlib.suppress(asyncio.CancelledError, ConnectionClosed, WebSocketDisconnect, RuntimeError):
                    await t
            await upstream.close()
            with contextlib.suppress(RuntimeError, WebSocketDisconnect):  # the browser may be gone already
                await ws.close()
