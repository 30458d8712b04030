"""Start-up behind an open port: the server answers at once and says what it is doing.

uvicorn opens its port only when the app's lifespan has started, and starting the app means
compiling (first start) or loading the filter kernels, starting the batch workers and the viser
server, and warming up the live dashboard. :class:`Startup` does that in a background task, so the
port opens at once, and :class:`StartupGate` answers meanwhile:

- ``GET /`` (and the sweep page, ``/sweep``) shows ``static/starting.html``: "compiling the filter
  kernels (first start): k of n" with a progress bar, polling ``GET /api/startup``; it reloads
  into the page as soon as the kernels are ready.
- ``GET /api/startup`` says where start-up is (always answered).
- While the kernels compile or load, every other API route (``/api/*``) and the live dashboard's
  routes answer ``503`` with ``Retry-After`` and a JSON reason (``{"detail", "startup"}``);
  WebSockets are closed with code 1013 ("try again later"). Static files, Plotly.js and the REST
  docs are served.
- Once the kernels are ready, the services start (about a second): ``/`` is the dashboard, and
  requests to the rest wait for the services instead of being refused (at most ``HOLD_S``). So the
  browser loads the dashboard's scripts while the server finishes starting.

When the kernels are already ready in this process (an app created in a process that ran
``ensure_compiled``, e.g. a test), start-up runs before the port opens, as any lifespan does.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import math
import threading
import time
from collections.abc import AsyncIterator, Callable, Sequence
from contextlib import AbstractAsyncContextManager, AsyncExitStack
from pathlib import Path
from typing import Any

from fastapi import APIRouter, FastAPI, Request

from csfilter import __version__, kernel_cache

__all__ = ["Startup", "StartupGate", "router"]

log = logging.getLogger("csfilter.startup")
STARTING_PAGE = Path(__file__).resolve().parent.parent / "static" / "starting.html"
# Served while starting: what needs no kernels and no running service.
OPEN_PATHS = ("/api/startup", "/static/", "/vendor/", "/docs", "/openapi.json", "/favicon.ico")
# Pages a browser opens: shown the starting page meanwhile (it reloads the same page when ready).
PAGES = ("/", "/sweep")

HOLD_S = 30.0  # longest a request waits for the services once the kernels are ready

Hook = Callable[[FastAPI], AbstractAsyncContextManager[None]]
router = APIRouter(tags=["startup"])


class Startup:
    """The app's start-up: kernels, then the services (lifespan hooks), then ready.

    ``on_progress(done, total, detail)`` (console) and ``on_ready()`` are called from the
    start-up thread / task.
    """

    def __init__(self, hooks: Sequence[Hook]):
        self.hooks = list(hooks)
        self.phase = "kernels"  # kernels | services | ready | failed
        self.error = ""
        self.t0 = time.monotonic()
        self.ready_after_s: float | None = None
        self.timings: dict[str, float] = {}  # seconds: kernels, services (each hook by name)
        self.on_progress: list[Callable[[int, int, str], None]] = []
        self.on_ready: list[Callable[[], None]] = []
        self._ready = threading.Event()
        self._settled: asyncio.Event | None = None  # ready or failed (for requests held meanwhile)
        self._stop: asyncio.Event | None = None
        self._task: asyncio.Task[None] | None = None

    @property
    def ready(self) -> bool:
        return self._ready.is_set()

    async def settled(self, timeout: float) -> bool:
        """Wait until start-up is ready or failed; True if ready."""
        if self._settled is not None and not self._settled.is_set():
            with contextlib.suppress(asyncio.TimeoutError):
                await asyncio.wait_for(self._settled.wait(), timeout)
        return self.ready

    def state(self) -> dict[str, Any]:
        """What ``GET /api/startup`` answers."""
        k = kernel_cache.status()
        if self.phase == "failed":
            message = f"the server could not start: {self.error}"
        elif self.phase == "kernels" and k["state"] == "compiling":
            message = k["detail"] or f"{kernel_cache.COMPILING}: {k['done']} of {k['total']}"
        elif self.phase == "kernels":
            message = "loading the filter kernels"
        elif self.phase == "services":
            message = "starting the dashboard and the batch workers"
        else:
            message = "ready"
        return {
            "ready": self.ready,
            "phase": self.phase,
            "message": message,
            "kernels": k,
            "elapsed_s": round(time.monotonic() - self.t0, 1),
            "ready_after_s": self.ready_after_s,
            "timings_s": dict(self.timings),
            "version": __version__,
        }

    def retry_after(self) -> int:
        """Seconds a client should wait before retrying: the remaining compile time, estimated."""
        k = kernel_cache.status()
        if self.phase == "kernels" and k["state"] == "compiling" and 0 < k["done"] < k["total"]:
            rate = (time.monotonic() - self.t0) / k["done"]
            return int(max(1, min(120, math.ceil(rate * (k["total"] - k["done"])))))
        return 5 if self.phase == "kernels" else 1

    # ------------------------------------------------------------------ lifespan
    @contextlib.asynccontextmanager
    async def lifespan(self, app: FastAPI) -> AsyncIterator[None]:
        self._stop = asyncio.Event()
        self._settled = asyncio.Event()
        if kernel_cache.status()["state"] == "ready":
            async with AsyncExitStack() as stack:
                await self._services(app, stack)
                yield
            return
        self._task = asyncio.create_task(self._run(app), name="csfilter-startup")
        try:
            yield
        finally:
            self._stop.set()
            if self.phase == "kernels":
                # still compiling (in a daemon thread that cannot be interrupted): do not wait for
                # it; the next start finds the cache unfinished and compiles it again
                self._task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._task

    async def _services(self, app: FastAPI, stack: AsyncExitStack) -> None:
        self.phase = "services"
        for hook in self.hooks:
            t = time.monotonic()
            await stack.enter_async_context(hook(app))
            self.timings[getattr(hook, "__module__", "hook")] = round(time.monotonic() - t, 3)
        self.phase = "ready"
        self.ready_after_s = round(time.monotonic() - self.t0, 2)
        self._ready.set()
        if self._settled is not None:
            self._settled.set()
        for cb in self.on_ready:
            cb()

    async def _run(self, app: FastAPI) -> None:
        try:
            t = time.monotonic()
            await _in_daemon_thread(lambda: kernel_cache.ensure_compiled(self._progress))
            self.timings["kernels"] = round(time.monotonic() - t, 3)
            async with AsyncExitStack() as stack:
                await self._services(app, stack)
                assert self._stop is not None
                await self._stop.wait()
        except asyncio.CancelledError:
            raise
        except Exception as e:
            self.phase = "failed"
            self.error = f"{type(e).__name__}: {e}"
            log.exception("start-up failed")
            if self._settled is not None:
                self._settled.set()

    def _progress(self, done: int, total: int, detail: str) -> None:
        for cb in self.on_progress:
            cb(done, total, detail)


async def _in_daemon_thread(fn: Callable[[], None]) -> None:
    """Run ``fn`` in a daemon thread (so that Ctrl-C during a compile exits at once)."""
    loop = asyncio.get_running_loop()
    fut: asyncio.Future[None] = loop.create_future()

    def settle(error: BaseException | None) -> None:
        if not fut.done():
            fut.set_exception(error) if error is not None else fut.set_result(None)

    def target() -> None:
        error: BaseException | None = None
        try:
            fn()
        except BaseException as e:
            error = e
        with contextlib.suppress(RuntimeError):  # the loop closed meanwhile (shutdown)
            loop.call_soon_threadsafe(settle, error)

    threading.Thread(target=target, name="csfilter-kernels", daemon=True).start()
    await fut


class StartupGate:
    """ASGI middleware: until :class:`Startup` is ready, serve the starting page and 503s."""

    def __init__(self, app: Any, startup: Startup):
        self.app = app
        self.startup = startup

    async def __call__(self, scope: dict[str, Any], receive: Any, send: Any) -> None:
        if self.startup.ready or scope["type"] == "lifespan":
            await self.app(scope, receive, send)
            return
        path: str = scope.get("path", "")
        if path.startswith(OPEN_PATHS):
            await self.app(scope, receive, send)
            return
        if self.startup.phase == "services" and (path == "/" or await self.startup.settled(HOLD_S)):
            await self.app(scope, receive, send)  # the dashboard page at once; the rest once ready
            return
        state = self.startup.state()
        if scope["type"] == "websocket":
            await receive()  # websocket.connect
            await send({"type": "websocket.close", "code": 1013, "reason": state["message"][:120]})
            return
        if path in PAGES and scope.get("method") in ("GET", "HEAD"):
            await _respond(
                send,
                200,
                STARTING_PAGE.read_bytes(),
                "text/html; charset=utf-8",
                [(b"cache-control", b"no-store")],
                head=scope.get("method") == "HEAD",
            )
            return
        failed = self.startup.phase == "failed"
        body = {"detail": state["message"] + ("" if failed else "; retry shortly"), "startup": state}
        headers = [] if failed else [(b"retry-after", str(self.startup.retry_after()).encode())]
        await _respond(
            send, 503, json.dumps(body).encode(), "application/json", headers, head=scope.get("method") == "HEAD"
        )


async def _respond(
    send: Any, status: int, body: bytes, content_type: str, headers: list[tuple[bytes, bytes]], *, head: bool = False
) -> None:
    await send(
        {
            "type": "http.response.start",
            "status": status,
            "headers": [
                (b"content-type", content_type.encode()),
                (b"content-length", str(len(body)).encode()),
                *headers,
            ],
        }
    )
    await send({"type": "http.response.body", "body": b"" if head else body})


@router.get("/api/startup", summary="Start-up progress (compiling the kernels on a first start)")
def startup_state(request: Request) -> dict[str, Any]:
    """``ready``; ``phase`` (``kernels``, ``services``, ``ready``, ``failed``); ``message``;
    ``kernels`` (``state``, ``done``, ``total``, ``detail``); ``elapsed_s``; ``ready_after_s``."""
    startup: Startup = request.app.state.startup
    return startup.state()
