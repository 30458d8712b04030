"""FastAPI app factory and lifespan; ``csfilter serve``.

The app owns one port. Routers: ``/api/schema``, ``/api/runs`` (REST batch runs) and the live
dashboard (``app.api.live``: page sessions, the viser scene under a path). Static files
(``static/``) and Plotly.js (from the installed plotly package) are served locally, compressed
and cached (:mod:`app.assets`): the page works offline.
"""

from __future__ import annotations

import argparse
import asyncio
import sys
from collections.abc import AsyncIterator
from contextlib import AsyncExitStack, asynccontextmanager
from pathlib import Path
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exception_handlers import http_exception_handler
from fastapi.responses import JSONResponse, Response
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.routing import Match, Mount
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from csfilter import __version__

from . import assets
from .api import docs, live, runs, schema
from .security import SecuritySettings
from .security import install as install_security

STATIC_DIR = Path(__file__).resolve().parent.parent / "static"


def plotly_js_path() -> Path:
    import plotly

    return Path(plotly.__file__).resolve().parent / "package_data" / "plotly.min.js"


SHUTDOWN_GRACE_S = 3
"""On SIGTERM/SIGINT, requests still open after this long are cancelled (a client trickling its
body one byte a second would otherwise hold the server up for as long as it likes)."""


def create_app(security: SecuritySettings | None = None) -> FastAPI:
    """The app; ``security`` (default: from ``CSFILTER_ALLOWED_*``) says which Host names and
    browser origins it answers (:mod:`app.security`)."""

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        async with AsyncExitStack() as stack:
            for hook in (runs.lifespan, live.lifespan):
                await stack.enter_async_context(hook(app))
            yield

    app = FastAPI(
        title="csfilter",
        version=__version__,
        summary="Particle filters for contact-SLAM: live dashboard and batch-run REST API.",
        lifespan=lifespan,
        docs_url=None,  # served offline by app.api.docs (FastAPI's default page loads a CDN)
        redoc_url=None,
    )
    app.include_router(docs.router)
    app.include_router(schema.router, prefix="/api")
    app.include_router(runs.router, prefix="/api")
    app.include_router(live.router)

    # The page, static/ and Plotly.js: compressed once, cached by the browser (app.assets).
    app.include_router(assets.router(STATIC_DIR, plotly_js_path))

    app.add_exception_handler(StarletteHTTPException, _http_error)
    app.add_exception_handler(500, _internal_error)
    install_security(app, security if security is not None else SecuritySettings.from_env())
    app.add_middleware(AnswerAtShutdown)
    return app


class AnswerAtShutdown:
    """A request still open when the graceful shutdown ends (``SHUTDOWN_GRACE_S``) is cancelled by
    uvicorn; answer it ``503`` with ``Connection: close`` if nothing was sent yet, rather than let
    the cancellation escape as an "Exception in ASGI application" traceback. Only the server
    cancels a request task, so a cancellation here always means the server is stopping."""

    def __init__(self, app: ASGIApp):
        self.app = app

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        started = False

        async def tracked(message: Message) -> None:
            nonlocal started
            started = started or message["type"] == "http.response.start"
            await send(message)

        try:
            await self.app(scope, receive, tracked)
        except asyncio.CancelledError:
            task = asyncio.current_task()
            if task is not None:
                task.uncancel()
            if not started:
                answer = JSONResponse({"detail": "the server is shutting down; retry in a moment"}, 503,
                                      headers={"Connection": "close", "Retry-After": "5"})
                await answer(scope, receive, send)


async def _http_error(request: Request, exc: Exception) -> Response:
    """FastAPI's answer, except that a 405 lists every method of the path in ``Allow`` (Starlette
    names only those of the first route that matched it: GET and POST /api/runs are two routes)."""
    assert isinstance(exc, StarletteHTTPException)
    if exc.status_code != 405:
        return await http_exception_handler(request, exc)
    allow = ", ".join(m for m in _METHODS if any(
        not isinstance(route, Mount) and route.matches({**request.scope, "method": m})[0] == Match.FULL
        for route in request.app.router.routes
    )) or (exc.headers or {}).get("Allow", "")
    return JSONResponse({"detail": f"method {request.method} is not allowed on {request.url.path}; allowed: {allow}"},
                        405, headers={"Allow": allow})


_METHODS = ("DELETE", "GET", "HEAD", "OPTIONS", "PATCH", "POST", "PUT")


async def _internal_error(request: Request, exc: Exception) -> Response:
    """A bug is still a bug (uvicorn logs its traceback), but the client gets the documented JSON
    shape and ``Connection: close``, so a pooled connection is not reused after a failed answer."""
    return JSONResponse({"detail": "internal server error (the server logged the details)"}, 500,
                        headers={"Connection": "close"})


def add_parser(sub: Any) -> None:
    p = sub.add_parser(
        "serve",
        help="start the dashboard and REST API on one port",
        description="Start the web app: the live dashboard at / and the REST API at /api (docs at /docs).",
    )
    p.add_argument("--host", default="127.0.0.1", help="interface to bind (default 127.0.0.1; 0.0.0.0 in Docker)")
    p.add_argument("--port", type=int, default=8000, help="port (default 8000)")
    p.add_argument("--allowed-host", action="append", default=[], metavar="NAME",
                   help="also answer requests for this Host name (besides IP addresses, localhost and --host); "
                   "'*.example.org' patterns, '*' for any; repeatable; also CSFILTER_ALLOWED_HOSTS=a,b")
    p.add_argument("--allowed-origin", action="append", default=[], metavar="URL",
                   help="also let pages of this origin (scheme://host[:port]) use the API and the live websocket "
                   "from a browser, with CORS; repeatable; also CSFILTER_ALLOWED_ORIGINS=a,b")
    p.set_defaults(func=serve)


def serve(args: argparse.Namespace) -> int:
    import uvicorn

    try:
        security = SecuritySettings.from_env(bind_host=args.host, hosts=args.allowed_host,
                                             origins=args.allowed_origin)
    except ValueError as e:
        print(f"csfilter serve: {e}", file=sys.stderr)
        return 2
    print(f"csfilter {__version__}: dashboard at http://{args.host}:{args.port}/  (REST docs at /docs)", flush=True)
    uvicorn.run(create_app(security), host=args.host, port=args.port, log_level="info",
                timeout_graceful_shutdown=SHUTDOWN_GRACE_S)
    return 0
