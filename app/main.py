"""FastAPI app factory and lifespan; ``csfilter serve``.

The app owns one port. Routers: ``/api/schema``, ``/api/runs`` (REST batch runs) and the live
dashboard (``app.api.live``: page sessions, the viser scene under a path). Static files
(``static/``) and Plotly.js (from the installed plotly package) are served locally, compressed
and cached (:mod:`app.assets`): the page works offline.
"""

from __future__ import annotations

import argparse
from collections.abc import AsyncIterator
from contextlib import AsyncExitStack, asynccontextmanager
from pathlib import Path
from typing import Any

from fastapi import FastAPI

from csfilter import __version__

from . import assets
from .api import docs, live, runs, schema

STATIC_DIR = Path(__file__).resolve().parent.parent / "static"


def plotly_js_path() -> Path:
    import plotly

    return Path(plotly.__file__).resolve().parent / "package_data" / "plotly.min.js"


def create_app() -> FastAPI:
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
    return app


def add_parser(sub: Any) -> None:
    p = sub.add_parser(
        "serve",
        help="start the dashboard and REST API on one port",
        description="Start the web app: the live dashboard at / and the REST API at /api (docs at /docs).",
    )
    p.add_argument("--host", default="127.0.0.1", help="interface to bind (default 127.0.0.1; 0.0.0.0 in Docker)")
    p.add_argument("--port", type=int, default=8000, help="port (default 8000)")
    p.set_defaults(func=serve)


def serve(args: argparse.Namespace) -> int:
    import uvicorn

    print(f"csfilter {__version__}: dashboard at http://{args.host}:{args.port}/  (REST docs at /docs)", flush=True)
    uvicorn.run(create_app(), host=args.host, port=args.port, log_level="info")
    return 0
