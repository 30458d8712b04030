"""FastAPI app factory and lifespan; ``csfilter serve``.

The app owns one port. Routers: ``/api/schema``, ``/api/runs`` (REST batch runs), ``/api/sweeps``
(grids of runs), ``/api/health`` (workers, queues, faults) and the live dashboard (``app.api.live``: page sessions, the viser scene under a
path). The pages (``/``, ``/sweep``), static files (``static/``) and Plotly.js (from the installed
plotly package) are served locally, compressed and cached (:mod:`app.assets`): the pages work
offline.

The port opens at once: the kernels compile (first start) or load, and the services start, in
the background (:mod:`app.startup`); meanwhile ``/`` shows the progress and the API answers 503.
"""

from __future__ import annotations

import argparse
import contextlib
import copy
import importlib.resources
import ipaddress
import logging
import re
import socket
import sys
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from pathlib import Path
from typing import TYPE_CHECKING, Any

from csfilter import __version__

if TYPE_CHECKING:
    from fastapi import FastAPI

    from .security import SecuritySettings

# The web framework and the routers are imported in create_app, not here: ``csfilter serve``
# binds its port before it imports them (app.early answers meanwhile).


def static_dir() -> Path:
    """The dashboard's files: package data of the installed wheel (``csfilter_app/static``, found
    by :mod:`importlib.resources`), or the ``static/`` folder beside ``app/`` in a source checkout."""
    installed = importlib.resources.files(__package__ or "app").joinpath("static")
    if installed.is_dir():
        return Path(str(installed)).resolve()
    return Path(__file__).resolve().parent.parent / "static"


STATIC_DIR = static_dir()


PLOTLY_BASIC = "plotly-basic.min.js"
"""Plotly.js's partial bundle of only the trace types the dashboard draws (scatter, bar; the npm
package plotly.js-basic-dist-min at the plotly package's version, MIT, its header kept), in
``static/``: 1.2 MB to parse instead of 4.8 MB. Parsing the full bundle was most of the first
chart's time on a fresh profile (schema → Plotly ready 1.1–2.4 s at load 3–5)."""


def plotly_full_js_path() -> Path:
    """Plotly.js with every trace type (the installed plotly package's): the sweep page's heatmap
    and the dashboard's WebGL lines (``?render=gl``)."""
    import plotly

    return Path(plotly.__file__).resolve().parent / "package_data" / "plotly.min.js"


def plotly_js_path() -> Path:
    """The dashboard's Plotly.js: the partial bundle, or the full one where it is missing."""
    basic = STATIC_DIR / PLOTLY_BASIC
    return basic if basic.is_file() else plotly_full_js_path()


SHUTDOWN_GRACE_S = 3
"""On SIGTERM/SIGINT, requests still open after this long are cancelled (a client trickling its
body one byte a second would otherwise hold the server up for as long as it likes)."""


def create_app(security: SecuritySettings | None = None) -> FastAPI:
    """The app; ``security`` (default: from ``CSFILTER_ALLOWED_*``) says which Host names and
    browser origins it answers (:mod:`app.security`)."""
    from fastapi import FastAPI
    from starlette.exceptions import HTTPException as StarletteHTTPException

    from . import assets
    from .api import docs, health, lessons, live, runs, schema, sweeps
    from .errors import AnswerAtShutdown, http_error, internal_error
    from .security import SecuritySettings
    from .security import install as install_security
    from .startup import Startup, StartupGate
    from .startup import router as startup_router

    # The live dashboard first: the batch workers start (and warm up, competing for the cores)
    # once the page can be used.
    startup = Startup((live.lifespan, runs.lifespan, health.lifespan))

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        async with startup.lifespan(app):
            yield

    app = FastAPI(
        title="csfilter",
        version=__version__,
        summary="Particle filters for contact-SLAM: live dashboard and batch-run REST API.",
        lifespan=lifespan,
        docs_url=None,  # served offline by app.api.docs (FastAPI's default page loads a CDN)
        redoc_url=None,
    )
    app.state.startup = startup
    app.add_middleware(StartupGate, startup=startup)
    app.include_router(startup_router)
    app.include_router(docs.router)
    app.include_router(schema.router, prefix="/api")
    runs.request_schema_now()
    app.include_router(runs.router, prefix="/api")
    app.include_router(sweeps.router, prefix="/api")
    app.include_router(health.router, prefix="/api")
    app.include_router(lessons.router, prefix="/api")
    app.include_router(live.router)

    # The pages, static/ and Plotly.js: compressed once, cached by the browser (app.assets).
    app.include_router(
        assets.router(STATIC_DIR, plotly_js_path, pages={"/sweep": "sweep.html"}, plotly_full=plotly_full_js_path)
    )

    app.add_exception_handler(StarletteHTTPException, http_error)
    app.add_exception_handler(500, internal_error)
    install_security(app, security if security is not None else SecuritySettings.from_env())
    app.add_middleware(AnswerAtShutdown)
    return app


def add_parser(sub: Any) -> None:
    p = sub.add_parser(
        "serve",
        help="start the dashboard and REST API on one port",
        description="Start the web app: the live dashboard at / and the REST API at /api (docs at /docs).",
    )
    p.add_argument("--host", default="127.0.0.1", help="interface to bind (default 127.0.0.1; 0.0.0.0 in Docker)")
    p.add_argument("--port", type=int, default=8000, help="port (default 8000)")
    p.add_argument(
        "--scheduler",
        metavar="ADDRESS",
        help="run every job on this existing Dask scheduler (tcp://HOST:8786; default: $CSFILTER_SCHEDULER, "
        "else an embedded cluster of worker processes on this machine)",
    )
    p.add_argument(
        "--allowed-host",
        action="append",
        default=[],
        metavar="NAME",
        help="also answer requests for this Host name (besides IP addresses, localhost and --host); "
        "'*.example.org' patterns, '*' for any; repeatable; also CSFILTER_ALLOWED_HOSTS=a,b",
    )
    p.add_argument(
        "--allowed-origin",
        action="append",
        default=[],
        metavar="URL",
        help="also let pages of this origin (scheme://host[:port]) use the API and the live websocket "
        "from a browser, with CORS; repeatable; also CSFILTER_ALLOWED_ORIGINS=a,b",
    )
    p.set_defaults(func=serve)


def serve(args: argparse.Namespace) -> int:
    import os

    from csfilter.kernel_cache import ProgressLine

    from .early import EarlyResponder, listen
    from .security import SecuritySettings

    if getattr(args, "scheduler", None):
        os.environ["CSFILTER_SCHEDULER"] = args.scheduler  # read with the other settings at start-up
    try:
        security = SecuritySettings.from_env(bind_host=args.host, hosts=args.allowed_host, origins=args.allowed_origin)
    except ValueError as e:
        print(f"csfilter serve: {e}", file=sys.stderr)
        return 2

    url = f"http://{args.host}:{args.port}/"
    try:
        sock = listen(args.host, args.port)  # the port answers from here on
    except OSError as e:
        print(f"csfilter: cannot listen on {args.host}:{args.port}: {e.strerror or e}", file=sys.stderr)
        return 3  # as uvicorn exits when it cannot bind
    early = EarlyResponder(sock).start()
    import uvicorn

    app = create_app(security)
    startup = app.state.startup
    line = ProgressLine(lines=True, url=url)
    startup.on_progress.append(line)

    def ready() -> None:
        line.finish()
        print(
            f"csfilter {__version__}: dashboard at {url}  (REST docs at /docs; ready {startup.ready_after_s:.1f} s "
            "after start)",
            flush=True,
        )

    startup.on_ready.append(ready)
    notice = exposure(args.host, args.port)
    if notice:
        print(notice, flush=True)
    server = uvicorn.Server(
        uvicorn.Config(
            app,
            host=args.host,
            port=args.port,
            log_level="info",
            log_config=_log_config(),
            timeout_graceful_shutdown=SHUTDOWN_GRACE_S,
        )
    )
    early.stop()
    with contextlib.suppress(KeyboardInterrupt):  # Ctrl-C: uvicorn has shut down (as uvicorn.run does)
        server.run(sockets=[sock])
    return 0 if server.started else 3  # 3: uvicorn's start-up failure


def exposure(host: str, port: int) -> str | None:
    """What ``csfilter serve`` says when it binds beyond loopback: who can reach it, and what they
    can and cannot do there. None on a loopback address (only this machine's users)."""
    name = host.strip("[]").lower()
    if name in ("localhost", "") or name.endswith(".localhost"):
        return None
    try:
        ip = ipaddress.ip_address(name)
    except ValueError:
        ip = None
    if ip is not None and ip.is_loopback:
        return None
    if ip is not None and ip.is_unspecified:
        where = f"every network interface of this machine ({', '.join(_addresses()) or 'its addresses'})"
    else:
        where = f"{host}"
    return (
        f"csfilter serve: listening on {where}, port {port}: anyone who can reach this machine on that "
        "network can open the dashboard, start live sessions and REST runs (within the CSFILTER_* limits) "
        "and read a run's result if they know its id. Only the tab that opened a live session controls it "
        "(follow links watch, read-only), and only the owner token of a run or sweep cancels it. To keep the "
        "server to this machine, bind --host 127.0.0.1; to share it, put it behind a firewall or a TLS proxy."
    )


def _addresses() -> list[str]:
    """This machine's IPv4 addresses other than loopback (best effort)."""
    try:
        import psutil  # type: ignore[import-untyped]  # a dependency of distributed
    except ImportError:
        return []
    out = []
    for addrs in psutil.net_if_addrs().values():
        for a in addrs:
            if a.family == socket.AF_INET and not a.address.startswith("127."):
                out.append(a.address)
    return sorted(set(out))


class QuietStartupPolls(logging.Filter):
    """Drop the access-log lines of the starting page's polls (two a second while compiling)."""

    def filter(self, record: logging.LogRecord) -> bool:
        return "/api/startup" not in record.getMessage()


_SECRET = re.compile(r"((?:^|[?&])(?:control|follow|token)=)[^&\s\"]+")


class HideTokens(logging.Filter):
    """Write ``control=…``, ``follow=…`` and ``token=…`` of a logged URL as ``…=[hidden]``: the
    access log is read by more people than the capabilities are meant for."""

    def filter(self, record: logging.LogRecord) -> bool:
        if record.args and isinstance(record.args, tuple):
            record.args = tuple(_SECRET.sub(r"\1[hidden]", a) if isinstance(a, str) else a for a in record.args)
        return True


def _log_config() -> dict[str, Any]:
    from uvicorn.config import LOGGING_CONFIG

    cfg = copy.deepcopy(LOGGING_CONFIG)
    cfg.setdefault("filters", {})["quiet_startup_polls"] = {"()": QuietStartupPolls}
    cfg["filters"]["hide_tokens"] = {"()": HideTokens}
    cfg["handlers"]["access"].setdefault("filters", []).extend(["quiet_startup_polls", "hide_tokens"])
    cfg["handlers"]["default"].setdefault("filters", []).append("hide_tokens")  # websocket lines go there
    return cfg
