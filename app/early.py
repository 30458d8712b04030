"""The port's first second: a minimal responder on the listening socket while the app is imported.

``csfilter serve`` binds its port before it imports the web app (FastAPI, the routers, viser's
glue: a noticeable pause, much longer on a loaded machine). Until uvicorn takes
the same socket over, this thread answers every request, so a browser opened at once gets a
page instead of "connection refused": ``/`` the starting page (which polls and reloads),
``/api/startup`` ``{"ready": false, "phase": "starting"}``, anything else ``503`` with
``Retry-After: 1``. Standard library only, so that it runs before anything heavy is imported.
Connections it has not accepted stay queued on the socket for uvicorn.
"""

from __future__ import annotations

import contextlib
import json
import selectors
import socket
import threading
import time
from pathlib import Path

__all__ = ["EarlyResponder", "listen"]

STARTING_PAGE = Path(__file__).resolve().parent.parent / "static" / "starting.html"


def listen(host: str, port: int) -> socket.socket:
    """A listening TCP socket on ``host:port``, bound as uvicorn binds it (IPv6 if the host has a
    colon; IPPROTO_TCP, so that asyncio sets TCP_NODELAY on accepted connections)."""
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    sock = socket.socket(family=family, type=socket.SOCK_STREAM, proto=socket.IPPROTO_TCP)
    try:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        sock.bind((host, port))
        sock.listen(2048)
    except BaseException:
        sock.close()
        raise
    sock.set_inheritable(True)
    return sock


class EarlyResponder:
    """Answers on ``sock`` from :meth:`start` until :meth:`stop` (then uvicorn serves it)."""

    def __init__(self, sock: socket.socket):
        self.sock = sock
        self.t0 = time.monotonic()
        self._stop_r, self._stop_w = socket.socketpair()
        self._thread = threading.Thread(target=self._loop, name="csfilter-early", daemon=True)
        self.answered = 0

    def start(self) -> EarlyResponder:
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop_w.send(b"x")
        self._thread.join(5.0)
        self._stop_r.close()
        self._stop_w.close()

    def _loop(self) -> None:
        sel = selectors.DefaultSelector()
        self.sock.setblocking(False)
        sel.register(self.sock, selectors.EVENT_READ)
        sel.register(self._stop_r, selectors.EVENT_READ)
        try:
            while True:
                events = sel.select(timeout=1.0)
                if any(key.fileobj == self._stop_r for key, _ in events):
                    return
                if events:
                    try:
                        conn, _ = self.sock.accept()
                    except (BlockingIOError, InterruptedError):
                        continue
                    with conn:
                        self._answer(conn)
        finally:
            sel.close()

    def _answer(self, conn: socket.socket) -> None:
        conn.settimeout(1.0)
        data = b""
        with contextlib.suppress(OSError):
            while b"\r\n\r\n" not in data and len(data) < 16384:
                chunk = conn.recv(4096)
                if not chunk:
                    break
                data += chunk
        parts = data.split(b" ", 2)
        method, path = (parts[0], parts[1].split(b"?")[0]) if len(parts) >= 2 else (b"GET", b"/")
        state = {
            "ready": False,
            "phase": "starting",
            "message": "starting the server",
            "kernels": {"state": "idle", "done": 0, "total": 0, "detail": ""},
            "elapsed_s": round(time.monotonic() - self.t0, 1),
            "ready_after_s": None,
        }
        headers = [
            ("Cache-Control", "no-store"),
            ("Connection", "close"),
            ("Content-Security-Policy", "frame-ancestors 'self'"),  # as app.security says of every answer
            ("X-Frame-Options", "SAMEORIGIN"),
        ]
        if path == b"/":
            status, ctype, body = "200 OK", "text/html; charset=utf-8", STARTING_PAGE.read_bytes()
        elif path == b"/api/startup":
            status, ctype, body = "200 OK", "application/json", json.dumps(state).encode()
        else:
            status, ctype = "503 Service Unavailable", "application/json"
            body = json.dumps({"detail": "the server is starting; retry shortly", "startup": state}).encode()
            headers.append(("Retry-After", "1"))
        head = "".join(
            f"{k}: {v}\r\n" for k, v in [("Content-Type", ctype), ("Content-Length", str(len(body))), *headers]
        )
        with contextlib.suppress(OSError):
            conn.sendall(f"HTTP/1.1 {status}\r\n{head}\r\n".encode() + (b"" if method == b"HEAD" else body))
        self.answered += 1
