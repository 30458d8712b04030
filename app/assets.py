"""The page and its assets, sent compressed and cached by the browser.

Every file of ``static/`` and Plotly.js (never a CDN) is read once, gzip-compressed once and kept
in memory with a content
hash. The page (``/``) names each asset with its hash (``/static/app.js?v=…``): such a URL never
changes content, so it is cached for a year (``immutable``) and a reload costs no request; the
page itself and unversioned URLs are revalidated with their ``ETag`` (a ``304`` without a body
when unchanged). A client that does not accept gzip gets the plain bytes.

The ES modules import each other by relative URL (``import … from "./charts.js"``), which the
browser would fetch unversioned, and so revalidate one by one on every reload. Each served module
therefore has its relative import specifiers rewritten to versioned URLs (``./charts.js?v=…``).
A module's version hashes the module and every module it reaches through its imports (its
transitive closure): a change in a deep module
changes the URL every module above it is imported by, up to the page's own ``app.js?v=…``.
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
# A relative module specifier: ``from "./x.js"`` (import and export), ``import "./x.js"`` and
# ``import("./x.js")``. Group 3 is the specifier.
_IMPORT = re.compile(r"""(\bfrom\s*|\bimport\s*\(?\s*)(["'])(\.\.?/[^"'?#\s]+\.m?js)\2""")
_MODULE = (".js", ".mjs")


_MAX_PATH = 1024  # bytes of a static path; the page's own are a few dozen
_MAX_NAME = 255  # bytes of one path component (NAME_MAX on Linux, macOS and Windows)


def _plausible(rel: str) -> bool:
    """Whether ``rel`` could name a file at all (checked before the file system is asked)."""
    if "\x00" in rel:
        return False
    try:
        raw = rel.encode("utf-8")
    except UnicodeEncodeError:  # a lone surrogate
        return False
    return len(raw) <= _MAX_PATH and all(len(part) <= _MAX_NAME for part in raw.split(b"/"))


@dataclass(frozen=True)
class Asset:
    body: bytes
    gz: bytes
    etag: str
    media_type: str
    version: str  # what ``?v=`` must say for the URL to be cached for good


def _make(body: bytes, name: str, version: str | None = None) -> Asset:
    suffix = Path(name).suffix.lower()
    media = _TYPES.get(suffix) or mimetypes.guess_type(name)[0] or "application/octet-stream"
    digest = hashlib.sha256(body).hexdigest()
    return Asset(body, gzip.compress(body, 9, mtime=0), f'"{digest[:20]}"', media, version or digest[:12])


class Assets:
    """The served files, loaded and compressed on first use (each once per process)."""

    def __init__(self, static_dir: Path, plotly_js: Callable[[], Path], plotly_full: Callable[[], Path] | None = None):
        self.static_dir = static_dir.resolve()
        self._plotly_js = plotly_js
        self._plotly_full = plotly_full or plotly_js
        self._cache: dict[str, Asset] = {}
        self._sources: dict[Path, bytes] = {}  # static files as read (modules before their rewriting)
        self._lock = threading.Lock()

    def _path(self, url: str) -> Path | None:
        """The file ``url`` names, or None: every path that is not a file of ``static/`` (``..``,
        a NUL byte, a component longer than the file system allows, text that is not a file name)
        is simply not found — a 404, never an error."""
        if url == "/vendor/plotly.min.js":
            return self._plotly_js()
        if url == "/vendor/plotly-full.min.js":
            return self._plotly_full()
        if url.startswith("/static/"):
            rel = url[len("/static/") :]
            if not _plausible(rel):
                return None
            try:
                p = (self.static_dir / rel).resolve()
                if p.is_relative_to(self.static_dir) and p.is_file():
                    return p
            except (OSError, ValueError):  # ENAMETOOLONG, ELOOP, an unencodable name, …
                return None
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
                if path.suffix.lower() in _MODULE and path.is_relative_to(self.static_dir):
                    body, version = self._module(path)
                    a = self._cache[url] = _make(body, path.name, version)
                else:
                    a = self._cache[url] = _make(path.read_bytes(), path.name)
        return a

    def _source(self, path: Path) -> bytes:
        b = self._sources.get(path)
        if b is None:
            b = self._sources[path] = path.read_bytes()
        return b

    def _imports(self, path: Path) -> list[tuple[str, Path]]:
        """The relative specifiers of module ``path`` that name a module of ``static/``, with its file."""
        out = []
        for m in _IMPORT.finditer(self._source(path).decode("utf-8")):
            dep = (path.parent / m.group(3)).resolve()
            if dep.is_relative_to(self.static_dir) and dep.is_file():
                out.append((m.group(3), dep))
        return out

    def _version(self, path: Path) -> str:
        """The hash of module ``path`` and every module its imports reach (in a fixed order)."""
        seen, todo = {path}, [path]
        while todo:
            for _, dep in self._imports(todo.pop()):
                if dep not in seen:
                    seen.add(dep)
                    todo.append(dep)
        h = hashlib.sha256()
        for p in sorted(seen):
            h.update(p.relative_to(self.static_dir).as_posix().encode() + b"\0" + self._source(p) + b"\0")
        return h.hexdigest()[:12]

    def _module(self, path: Path) -> tuple[bytes, str]:
        """Module ``path`` with its imports of ``static/`` versioned, and its own version."""
        versions = {spec: self._version(dep) for spec, dep in self._imports(path)}

        def versioned(m: re.Match[str]) -> str:
            v = versions.get(m.group(3))
            return m.group(0) if v is None else f"{m.group(1)}{m.group(2)}{m.group(3)}?v={v}{m.group(2)}"

        return _IMPORT.sub(versioned, self._source(path).decode("utf-8")).encode(), self._version(path)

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


def router(
    static_dir: Path,
    plotly_js: Callable[[], Path],
    pages: Mapping[str, str] | None = None,
    plotly_full: Callable[[], Path] | None = None,
) -> APIRouter:
    """``/``, ``/static/…``, ``/vendor/plotly.min.js`` (the page's Plotly.js), ``/vendor/plotly-full.min.js``
    (every trace type; ``plotly_js`` when not given) and further ``pages`` (URL → file of
    ``static_dir``, served like ``/``)."""
    assets = Assets(static_dir, plotly_js, plotly_full)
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

    @r.get("/vendor/{path:path}")  # every path under /vendor/ is answered here: the file, or 404
    def vendor(request: Request, path: str) -> Response:
        return serve(request, f"/vendor/{path}")

    @r.get("/static/{path:path}")
    def static(request: Request, path: str) -> Response:
        return serve(request, f"/static/{path}")

    r.assets = assets  # type: ignore[attr-defined]  # for tests and warm-up
    return r
