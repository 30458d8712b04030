"""Start the real app under uvicorn in a child process on 127.0.0.1, on a free port, for tests.

Usage (any test module; the dashboard's tests may reuse it)::

    from server_util import LiveServer

    with LiveServer(env={"CSFILTER_WORKERS": "2"}) as server:
        httpx.get(server.url + "/api/schema")

The child binds port 0 itself and reports the port it got on its first stdout line, so there is
no race for a port with other servers on the machine (``CSFILTER_TEST_PORT`` in ``env`` binds that
port instead: a server restarted where its pages reconnect). ``env`` adds environment variables (the
``CSFILTER_*`` limits) for that server only. ``stop()`` sends SIGTERM (uvicorn shuts down and the
app's lifespan stops its worker processes), then kills the child if it has not exited in 10 s.
The child's stderr goes to a temporary file; ``log()`` returns it (useful in failure messages).

``wait_for_workers`` and ``poll`` are helpers for the batch-run API (``/api/runs``); ``OWNER`` the
headers of a client that owns the runs it creates (its own ``X-Owner-Token``).
"""

from __future__ import annotations

import os
import secrets
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import IO, Any, NoReturn

import httpx

__all__ = ["OWNER", "LiveServer", "poll", "shared_server", "wait_for_workers"]

REPO = Path(__file__).resolve().parent.parent
OWNER = {"X-Owner-Token": "tests-own-token-" + secrets.token_urlsafe(12)}
"""Headers of a client that owns what it creates: every run and sweep it posts gets this token, so
it may cancel them and list them (what the API allows a client that keeps its own token)."""


class LiveServer:
    """A uvicorn server running ``app.main:create_app()`` in a child process."""

    def __init__(self, env: dict[str, str] | None = None, *, ready_path: str = "/api/schema", timeout: float = 60.0):
        self.env = dict(env or {})
        self.ready_path = ready_path
        self.timeout = timeout
        self.url = ""
        self.port = 0
        self.process: subprocess.Popen[str] | None = None
        self._stderr: IO[Any] | None = None
        self._log = ""

    def start(self) -> LiveServer:
        env = {**os.environ, **self.env, "PYTHONUNBUFFERED": "1"}
        self._stderr = tempfile.TemporaryFile(mode="w+")
        self.process = subprocess.Popen(
            [sys.executable, str(Path(__file__).resolve()), "--serve"],
            cwd=REPO,
            env=env,
            stdout=subprocess.PIPE,
            stderr=self._stderr,
            text=True,
        )
        port_line: list[str] = []
        reader = threading.Thread(target=lambda: port_line.append(self.process.stdout.readline()), daemon=True)  # type: ignore[union-attr]
        reader.start()
        reader.join(self.timeout)
        if not port_line or not port_line[0].strip().isdigit():
            self._give_up("the server did not report its port")
        self.port = int(port_line[0])
        self.url = f"http://127.0.0.1:{self.port}"
        deadline = time.monotonic() + self.timeout
        while True:
            try:
                if httpx.get(self.url + self.ready_path, timeout=2.0).status_code == 200:
                    return self
            except httpx.TransportError:
                pass
            if self.process.poll() is not None or time.monotonic() > deadline:
                self._give_up(f"the server did not answer {self.ready_path}")
            time.sleep(0.05)

    def _give_up(self, why: str) -> NoReturn:
        """A start that failed: stop the child and close its log file (``__exit__`` never runs when
        ``__enter__`` raises, and an unclosed file surfaces later as a ResourceWarning in whichever
        test the garbage collector happens to run in), then raise with its stderr."""
        self.__exit__(None, None, None)
        raise RuntimeError(f"{why}; stderr:\n{self._log}")

    def stop(self) -> None:
        p = self.process
        if p is not None and p.poll() is None:
            p.send_signal(signal.SIGTERM)
            try:
                p.wait(10.0)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait(5.0)
        if p is not None and p.stdout is not None:
            p.stdout.close()

    def log(self) -> str:
        """The child's stderr so far (kept after the server has stopped)."""
        if self._stderr is None or self._stderr.closed:
            return self._log
        self._stderr.flush()
        self._stderr.seek(0)
        self._log = str(self._stderr.read())
        return self._log

    def __enter__(self) -> LiveServer:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()
        if self._stderr is not None:
            self._log = self.log()
            self._stderr.close()


_SHARED: dict[tuple[tuple[str, str], ...], LiveServer] = {}


def shared_server(config: Any, env: dict[str, str]) -> LiveServer:
    """One server per ``env`` for the whole test session (``config``: pytest's, which stops it at
    the end), for modules that can share one: each start costs seconds of kernel loading."""
    key = tuple(sorted(env.items()))
    if key not in _SHARED:
        server = LiveServer(env=env).start()
        _SHARED[key] = server
        config.add_cleanup(lambda: server.__exit__(None, None, None))
    return _SHARED[key]


def _serve() -> None:
    """Child side: bind 127.0.0.1:0, print the port, run uvicorn on that socket."""
    import socket

    import uvicorn

    from app.main import create_app

    # proto=IPPROTO_TCP matters: asyncio only sets TCP_NODELAY on accepted sockets whose proto is
    # IPPROTO_TCP, and without it every small response stalls ~40 ms (Nagle × delayed ACK).
    sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM, socket.IPPROTO_TCP)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    sock.bind(("127.0.0.1", int(os.environ.get("CSFILTER_TEST_PORT", "0"))))  # a given port: a restart
    print(sock.getsockname()[1], flush=True)
    server = uvicorn.Server(uvicorn.Config(create_app(), log_level="warning", lifespan="on"))
    server.run(sockets=[sock])


# --------------------------------------------------------------------------- REST helpers
def wait_for_workers(client: httpx.Client, timeout: float = 180.0) -> None:
    """Until every worker has warmed up (first start on a fresh checkout compiles the kernels)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        w = client.get("/api/runs").json()["workers"]
        if w["idle"] == w["total"]:
            return
        time.sleep(0.1)
    raise AssertionError(f"workers not ready after {timeout} s: {client.get('/api/runs').json()['workers']}")


def poll(client: httpx.Client, url: str, until: set[str], timeout: float = 60.0) -> list[dict[str, Any]]:
    """GET ``url`` every 50 ms until its ``status`` is in ``until``; every status seen, in order."""
    seen: list[dict[str, Any]] = []
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        st = client.get(url).json()
        seen.append(st)
        if st["status"] in until:
            return seen
        time.sleep(0.05)
    raise AssertionError(f"{url} still {seen[-1]['status']} after {timeout} s")


if __name__ == "__main__":
    # Run as a script, this file's folder (tests/) is sys.path[0], where tests/app is a namespace
    # package that would shadow the web app: the checkout's root goes first, as in the tests' process
    # (the installed wheel names the app csfilter_app; a checkout imports it as app).
    sys.path.insert(0, str(REPO))
    if sys.argv[1:] == ["--serve"]:
        _serve()
