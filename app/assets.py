"""The page and its assets, sent compressed and cached by the browser.

Every file of ``static/`` and Plotly.js (from the installed plotly package, never a CDN) is read
once, gzip-compressed once (Plotly.js: 4.8 MB → about 1.4 MB) and kept in memory with a content
hash. The page (``/``) names each asset with its hash (``/static/app.js?v=…``): such a URL never
changes content, so it is cached for a year (``immutable``) and a reload costs no request; the
page itself and unversioned URLs (ES-module imports) are revalidated with their ``ETag`` (a
``304`` without a body when unchanged). A client that does not accept gzip gets the plain bytes.
"""

from __future__ import annotations

import gzip
import hashlib
import mimetypes
import re
import threading
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path

from fastapi import APIRouter, HTTPException, Request
from fastapi.responses import Response

YEAR = "public, max-age=31536000, immutable"
REVALIDATE = "no-cache"
_TYPES = {
    ".js": "text/javascript; charset=utf-8",
    ".mjs": "text/javascript; charset=utf-8",
    ".css": "text/css; charset=utf-8",
    ".html": "text/html; charset=utf-8",
    ".json": "application/json",
    ".svg": "image/svg+xml",
}
_REF = re.compile(r'((?:src|href)=")(/(?:static|vendor)/[^"?#]+)(")')


@dataclass(frozen=True)
class Asset:
    body: bytes
    gz: bytes
    etag: str
    media_type: str

    @property
    def version(self) -> str:
        return self.etag.strip('"')[:12]


def _make(body: bytes, name: str) -> Asset:
    suffix = Path(name).suffix.lower()
    media = _TYPES.get(suffix) or mimetypes.guess_type(name)[0] or "application/octet-stream"
    return Asset(body, gzip.compress(body, 9, mtime=0), f'"{hashlib.sha256(body).hexdigest()[:20]}"', media)


class Assets:
    """The served files, loaded and compressed on first use (each once per process)."""

    def __init__(self, static_dir: Path, plotly_js: Callable[[], Path]):
        self.static_dir = static_dir.resolve()
        self._plotly_js = plotly_js
        self._cache: dict[str, Asset] = {}
        self._lock = threading.Lock()

    def _path(self, url: str) -> Path | None:
        if url == "/vendor/plotly.min.js":
            return self._plotly_js()
        if url.startswith("/static/"):
            p = (self.static_dir / url[len("/static/") :]).resolve()
            if p.is_relative_to(self.static_dir) and p.is_file():
                return p
        return None

    def get(self, url: str) -> Asset | None:
        a = self._cache.get(url)
        if a is not None:
            return a
        with self._lock:  # compress once even when several tabs ask at the same moment
            a = self._cache.get(url)
            if a is None:
                path = self._path(url)
                if path is None:
                    return None
                a = self._cache[url] = _make(path.read_bytes(), path.name)
        return a

    def index(self) -> Asset:
        return self.page("/", "index.html")

    def page(self, url: str, name: str) -> Asset:
        """The page ``static/name`` served at ``url``, its assets named with their hashes."""
        a = self._cache.get(url)
        if a is None:
            html = (self.static_dir / name).read_text(encoding="utf-8")

            def versioned(m: re.Match[str]) -> str:
                asset = self.get(m.group(2))
                return m.group(0) if asset is None else f"{m.group(1)}{m.group(2)}?v={asset.version}{m.group(3)}"

            a = self._cache[url] = _make(_REF.sub(versioned, html).encode(), name)
        return a


def respond(request: Request, asset: Asset, cache: str) -> Response:
    headers = {"ETag": asset.etag, "Cache-Control": cache, "Vary": "Accept-Encoding"}
    if asset.etag in (t.strip() for t in request.headers.get("if-none-match", "").split(",")):
        return Response(status_code=304, headers=headers)
    if "gzip" in request.headers.get("accept-encoding", ""):
        return Response(asset.gz, media_type=asset.media_type, headers={**headers, "Content-Encoding": "gzip"})
    return Response(asset.body, media_type=asset.media_type, headers=headers)


def router(static_dir: Path, plotly_js: Callable[[], Path], pages: Mapping[str, str] | None = None) -> APIRouter:
    """``/``, ``/static/…``, ``/vendor/plotly.min.js`` and further ``pages`` (URL → file of
    ``static_dir``, served like ``/``)."""
    assets = Assets(static_dir, plotly_js)
    r = APIRouter(include_in_schema=False)

    def serve(request: Request, url: str) -> Response:
        asset = assets.get(url)
        if asset is None:
            raise HTTPException(404, f"no such file: {url}")
        v = request.query_params.get("v")
        return respond(request, asset, YEAR if v is not None and v == asset.version else REVALIDATE)

    @r.get("/")
    def index(request: Request) -> Response:
        return respond(request, assets.index(), REVALIDATE)

    def page_route(url: str, name: str) -> Callable[[Request], Response]:
        def page(request: Request) -> Response:
            return respond(request, assets.page(url, name), REVALIDATE)

        return page

    for url, name in (pages or {}).items():
        r.add_api_route(url, page_route(url, name), methods=["GET"])

    @r.get("/vendor/plotly.min.js")
    def plotly(request: Request) -> Response:
        return serve(request, "/vendor/plotly.min.js")

    @r.get("/static/{path:path}")
    def static(request: Request, path: str) -> Response:
        return serve(request, f"/static/{path}")

    r.assets = assets  # type: ignore[attr-defined]  # for tests and warm-up
    return r
