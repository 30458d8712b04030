"""Who may drive the server: Host names, browser origins and request bodies, checked for every route.

The server runs on the user's machine, usually on 127.0.0.1, and any web page the user visits can
make the browser send requests to it. :func:`install` puts three small ASGI middlewares around
the whole app, so a route added later is covered without doing anything:

- **Host** (DNS rebinding: a foreign domain re-pointed at 127.0.0.1 reads every answer as its
  own). The ``Host`` header must be an IP address, ``localhost`` or a name under it, the name
  given to ``--host``, or a name added with ``--allowed-host`` / ``CSFILTER_ALLOWED_HOSTS``
  (``*.example.org`` patterns; ``*`` turns the check off). Any IP address passes because an
  address cannot be re-pointed, and this keeps a container reachable at whatever address its port
  is published on; the port is not checked for the same reason. The matching is Starlette's
  :class:`~starlette.middleware.trustedhost.TrustedHostMiddleware`; a refused Host gets ``400``.
- **Origin** (a foreign page opening the live websocket, or posting a form to start runs). A
  browser sends ``Origin`` with every websocket handshake and every POST, PUT, PATCH or DELETE;
  it must be the server's own origin — the scheme of the request (``http``, or ``https`` behind a
  TLS proxy that says so) and the host and port of its (checked) ``Host`` — or one added with
  ``--allowed-origin`` / ``CSFILTER_ALLOWED_ORIGINS`` (``*``: any). Otherwise a
  request gets ``403`` and a websocket is refused before its handshake (``403`` too). A request
  without ``Origin`` (curl, httpx, scripts) does not come from a page and passes.
- **Content-Type** (a form on another site can send ``text/plain`` or url-encoded bodies without a
  CORS preflight). POST, PUT and PATCH take only ``application/json``, ``multipart/form-data``
  or ``text/csv`` (the dashboard's log upload; not a CORS-safelisted type, so another site's
  page cannot send it without a preflight, which is not answered); anything else, or none, gets
  ``415``. Each route still checks that the type is the one it reads.

- **Framing** (a foreign page showing the dashboard in a frame to trick clicks on it). Every
  answer says ``Content-Security-Policy: frame-ancestors 'self'`` (and ``X-Frame-Options:
  SAMEORIGIN`` for older browsers): only the server's own pages may frame its pages — the
  dashboard frames viser's scene, from the same origin. Nothing else is restricted, so the page,
  its inline start-up script and Plotly's styles work as before.

No CORS headers are sent unless origins are added; those get them (Starlette's
:class:`~starlette.middleware.cors.CORSMiddleware`) for GET, POST and DELETE, with the
``X-Owner-Token`` header allowed and shown (:mod:`app.api.owner`).
"""

from __future__ import annotations

import ipaddress
import os
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any
from urllib.parse import urlsplit

from starlette.datastructures import Headers
from starlette.middleware.cors import CORSMiddleware
from starlette.middleware.trustedhost import TrustedHostMiddleware
from starlette.responses import JSONResponse
from starlette.routing import Match
from starlette.types import ASGIApp, Receive, Scope, Send

__all__ = ["BODY_TYPES", "FRAME_HEADERS", "SecuritySettings", "install", "unsupported_media_type"]

BODY_TYPES = ("application/json", "multipart/form-data", "text/csv")
_UNSAFE = frozenset({"POST", "PUT", "PATCH", "DELETE"})
_WITH_BODY = frozenset({"POST", "PUT", "PATCH"})
_DEFAULT_PORT = {"http": "80", "ws": "80", "https": "443", "wss": "443"}
_HTTP_SCHEME = {"http": "http", "ws": "http", "https": "https", "wss": "https"}  # a websocket's page scheme
FRAME_HEADERS = ((b"content-security-policy", b"frame-ancestors 'self'"), (b"x-frame-options", b"SAMEORIGIN"))
_LOOPBACK_NAMES = ("localhost", "*.localhost")
_HOSTS_ENV = "CSFILTER_ALLOWED_HOSTS"
_ORIGINS_ENV = "CSFILTER_ALLOWED_ORIGINS"


def unsupported_media_type(ctype: str) -> str:
    what = f"unsupported Content-Type {ctype!r}" if ctype else "no Content-Type"
    return (
        f"{what}: send application/json (for POST /api/runs: a RunConfig) or multipart/form-data "
        "(a 'log' CSV file and an optional 'config' JSON field); the dashboard's log upload sends text/csv"
    )


@dataclass(frozen=True)
class SecuritySettings:
    """The names and origins the server accepts beyond its own (see the module docstring).

    bind_host : the ``--host`` the server listens on (a name there is allowed as a Host);
    allowed_hosts : extra Host names or ``*.domain`` patterns, ``*`` for any;
    allowed_origins : extra browser origins (``scheme://host[:port]``), ``*`` for any.
    """

    bind_host: str = "127.0.0.1"
    allowed_hosts: tuple[str, ...] = ()
    allowed_origins: tuple[str, ...] = ()

    @classmethod
    def from_env(
        cls,
        environ: Mapping[str, str] | None = None,
        *,
        bind_host: str = "127.0.0.1",
        hosts: Iterable[str] = (),
        origins: Iterable[str] = (),
    ) -> SecuritySettings:
        """Settings from ``CSFILTER_ALLOWED_HOSTS`` / ``CSFILTER_ALLOWED_ORIGINS`` (comma-separated)
        plus ``hosts`` / ``origins`` (the command-line flags). Raises ValueError naming a bad entry."""
        env = os.environ if environ is None else environ
        host_items = [*_split(env.get(_HOSTS_ENV, "")), *hosts]
        origin_items = [*_split(env.get(_ORIGINS_ENV, "")), *origins]
        return cls(
            bind_host=bind_host,
            allowed_hosts=tuple(dict.fromkeys(_host_pattern(h) for h in host_items)),
            allowed_origins=tuple(dict.fromkeys(_origin(o) for o in origin_items)),
        )

    def host_patterns(self) -> list[str]:
        """The Host names accepted besides IP addresses, as TrustedHostMiddleware patterns."""
        names = [*_LOOPBACK_NAMES]
        bind = self.bind_host.strip("[]").lower()
        if bind and not _is_ip(bind):
            names.append(bind)
        names += self.allowed_hosts
        return list(dict.fromkeys(names))


def _split(text: str) -> list[str]:
    return [s.strip() for s in text.split(",") if s.strip()]


def _host_pattern(item: str) -> str:
    name = item.strip().lower()
    if name == "*":
        return name
    body = name[2:] if name.startswith("*.") else name
    if not body or "*" in body or "/" in body or (":" in body.strip("[]") and not _is_ip(body.strip("[]"))):
        raise ValueError(
            f"allowed host {item!r} ({_HOSTS_ENV} or --allowed-host): give a host name without "
            "scheme or port, a pattern like '*.example.org', or '*' for any"
        )
    return name


def _origin(item: str) -> str:
    text = item.strip().lower().rstrip("/")
    if text == "*":
        return text
    parts = urlsplit(text)
    if parts.scheme not in ("http", "https") or not parts.hostname or parts.path or parts.query or parts.fragment:
        raise ValueError(
            f"allowed origin {item!r} ({_ORIGINS_ENV} or --allowed-origin): give scheme://host[:port], "
            "e.g. https://lab.example.org or http://127.0.0.1:3000, or '*' for any"
        )
    return f"{parts.scheme}://{_netloc(parts.netloc, parts.scheme)}"


def _netloc(netloc: str, scheme: str) -> str:
    """``host[:port]`` lower-cased, without the scheme's default port."""
    netloc = netloc.lower()
    default = _DEFAULT_PORT.get(scheme)
    if default and netloc.endswith(f":{default}"):
        netloc = netloc[: -len(default) - 1]
    return netloc


def _is_ip(text: str) -> bool:
    try:
        ipaddress.ip_address(text)
    except ValueError:
        return False
    return True


def _host_name(header: str) -> str:
    """The host part of a Host header: ``[::1]:8000`` → ``::1``, ``a.b:80`` → ``a.b``."""
    header = header.strip().lower()
    if header.startswith("["):
        return header[1:].partition("]")[0]
    return header.rpartition(":")[0] if header.count(":") == 1 else header


async def _refuse(scope: Scope, receive: Receive, send: Send, status: int, detail: str) -> None:
    if scope["type"] == "websocket":
        # closing before accepting refuses the handshake: the server answers it with 403
        await send({"type": "websocket.close", "code": 1008, "reason": detail[:120]})
        return
    await JSONResponse({"detail": detail}, status_code=status)(scope, receive, send)


class HostCheck:
    """Refuses a Host header that is not an IP address or an allowed name (400)."""

    def __init__(self, app: ASGIApp, patterns: Sequence[str]):
        self.app = app
        self.patterns = list(patterns)
        self.allow_any = "*" in self.patterns

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if self.allow_any or scope["type"] not in ("http", "websocket"):
            await self.app(scope, receive, send)
            return
        header = Headers(scope=scope).get("host", "")
        if _is_ip(_host_name(header)):
            await self.app(scope, receive, send)
            return
        passed = False

        async def allowed(scope: Scope, receive: Receive, _send: Send) -> None:
            nonlocal passed
            passed = True
            await self.app(scope, receive, send)

        async def discard(message: Any) -> None:  # TrustedHostMiddleware's own plain-text refusal
            return None

        await TrustedHostMiddleware(allowed, self.patterns, www_redirect=False)(scope, receive, discard)
        if not passed:
            await _refuse(
                scope,
                receive,
                send,
                400,
                f"Host {header[:100]!r} is not one this server answers to (it protects against DNS "
                f"rebinding); allowed: IP addresses, {', '.join(self.patterns)}; add a name with "
                f"--allowed-host or {_HOSTS_ENV}",
            )


class OriginCheck:
    """Refuses websockets and state-changing requests whose Origin is not the server's own (403)."""

    def __init__(self, app: ASGIApp, allowed_origins: Sequence[str]):
        self.app = app
        self.allowed = frozenset(allowed_origins)
        self.allow_any = "*" in self.allowed

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        checked = scope["type"] == "websocket" or (scope["type"] == "http" and scope["method"] in _UNSAFE)
        if checked and not self.allow_any:
            headers = Headers(scope=scope)
            origin = headers.get("origin")
            if origin is not None and not self._same_or_allowed(origin, headers.get("host", ""), scope):
                what = "websocket" if scope["type"] == "websocket" else f"{scope['method']} request"
                await _refuse(
                    scope,
                    receive,
                    send,
                    403,
                    f"cross-origin {what} refused: Origin {origin[:100]!r} is not this server's own; allow "
                    f"another origin with --allowed-origin or {_ORIGINS_ENV}",
                )
                return
        await self.app(scope, receive, send)

    def _same_or_allowed(self, origin: str, host: str, scope: Scope) -> bool:
        parts = urlsplit(origin.strip().lower())
        if parts.scheme not in ("http", "https") or not parts.netloc:
            return False  # "null" (sandboxed frames, file: pages) and anything else
        netloc = _netloc(parts.netloc, parts.scheme)
        if f"{parts.scheme}://{netloc}" in self.allowed:
            return True
        # the same origin is the same scheme too: a page of https://host:port is not this http server's
        scheme = _HTTP_SCHEME.get(str(scope.get("scheme", "http")), "http")
        return bool(host) and parts.scheme == scheme and netloc == _netloc(host, scheme)


class ContentTypeCheck:
    """Refuses a POST, PUT or PATCH whose body is not one of ``BODY_TYPES`` (415)."""

    def __init__(self, app: ASGIApp):
        self.app = app

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] == "http" and scope["method"] in _WITH_BODY and _routed(scope):
            ctype = Headers(scope=scope).get("content-type", "").split(";")[0].strip().lower()
            if ctype not in BODY_TYPES:
                await _refuse(scope, receive, send, 415, unsupported_media_type(ctype))
                return
        await self.app(scope, receive, send)


class FrameHeaders:
    """Adds :data:`FRAME_HEADERS` to every HTTP answer that does not set them itself."""

    def __init__(self, app: ASGIApp):
        self.app = app

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return

        async def with_headers(message: Any) -> None:
            if message["type"] == "http.response.start":
                have = {k.lower() for k, _ in message.get("headers", [])}
                extra = [(k, v) for k, v in FRAME_HEADERS if k not in have]
                if extra:
                    message = {**message, "headers": [*message.get("headers", []), *extra]}
            await send(message)

        await self.app(scope, receive, with_headers)


def _routed(scope: Scope) -> bool:
    """Some route takes this method on this path (else the router's 404 or 405 is the right answer)."""
    router = getattr(scope.get("app"), "router", None)
    if router is None:
        return True
    return any(route.matches(scope)[0] == Match.FULL for route in router.routes)


def install(app: Any, settings: SecuritySettings) -> None:
    """Add the checks to a Starlette/FastAPI ``app``: Host outermost, then CORS (only when origins
    are configured, so that their preflights are answered), then Origin and Content-Type."""
    app.add_middleware(ContentTypeCheck)
    app.add_middleware(OriginCheck, allowed_origins=settings.allowed_origins)
    if settings.allowed_origins:
        app.add_middleware(
            CORSMiddleware,
            allow_origins=list(settings.allowed_origins),
            allow_methods=["GET", "POST", "DELETE"],
            allow_headers=["Content-Type", "Accept", "X-Owner-Token"],
            expose_headers=["Location", "Content-Location", "X-Run-Id", "X-Sweep-Id", "X-Owner-Token", "Retry-After"],
        )
    app.add_middleware(HostCheck, patterns=settings.host_patterns())
    app.add_middleware(FrameHeaders)  # outermost: every answer, refusals too
