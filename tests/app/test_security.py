"""The cross-site checks of ``app.security`` on a small app, request by request (the real server and
a real browser page from another origin are in test_api_hardening.py and test_browser_security.py)."""

from __future__ import annotations

import asyncio
from typing import Any

import httpx
import pytest
from starlette.applications import Starlette
from starlette.responses import PlainTextResponse
from starlette.routing import Route, WebSocketRoute
from starlette.websockets import WebSocket

from app.security import SecuritySettings, install


def make_app(settings: SecuritySettings) -> Starlette:
    async def hello(request: Any) -> PlainTextResponse:
        return PlainTextResponse(f"{request.method} ok")

    async def ws(websocket: WebSocket) -> None:
        await websocket.accept()
        await websocket.close()

    app = Starlette(routes=[Route("/x", hello, methods=["GET", "POST", "DELETE"]), WebSocketRoute("/ws", ws)])
    install(app, settings)
    return app


def call(
    settings: SecuritySettings, method: str, url: str, headers: dict[str, str] | None = None, content: bytes = b"{}"
) -> httpx.Response:
    async def go() -> httpx.Response:
        transport = httpx.ASGITransport(app=make_app(settings))
        async with httpx.AsyncClient(transport=transport) as client:
            return await client.request(method, url, headers=headers, content=content)

    return asyncio.run(go())


DEFAULT = SecuritySettings()
JSON = {"content-type": "application/json"}


@pytest.mark.parametrize(
    ("host", "ok"),
    [
        ("127.0.0.1:8000", True),
        ("localhost", True),
        ("LOCALHOST:8000", True),
        ("dev.localhost:8000", True),
        ("[::1]:8000", True),
        ("192.168.1.20:8080", True),
        ("10.0.0.1", True),
        ("attacker.example", False),
        ("localhost.attacker.example", False),
        ("127.0.0.1.nip.io:8000", False),
    ],
)
def test_host_names_ip_addresses_and_localhost_pass_other_names_are_400(host: str, ok: bool) -> None:
    r = call(DEFAULT, "GET", f"http://{host}/x")
    assert r.status_code == (200 if ok else 400), (host, r.text)
    if not ok:
        assert "DNS rebinding" in r.json()["detail"] and "--allowed-host" in r.json()["detail"]


def test_the_bind_name_and_added_names_or_patterns_pass() -> None:
    s = SecuritySettings.from_env(
        {"CSFILTER_ALLOWED_HOSTS": "Lab.Example.org, *.robots.test"}, bind_host="myhost.lan", hosts=["other.test"]
    )
    assert s.host_patterns() == [
        "localhost",
        "*.localhost",
        "myhost.lan",
        "lab.example.org",
        "*.robots.test",
        "other.test",
    ]
    for host in ("myhost.lan:8000", "lab.example.org", "arm3.robots.test", "other.test"):
        assert call(s, "GET", f"http://{host}/x").status_code == 200, host
    for host in ("robots.test", "example.org"):
        assert call(s, "GET", f"http://{host}/x").status_code == 400, host
    assert call(SecuritySettings(allowed_hosts=("*",)), "GET", "http://anything.example/x").status_code == 200
    # binding every interface adds no name: the addresses it is reached at are IP addresses
    assert SecuritySettings(bind_host="0.0.0.0").host_patterns() == ["localhost", "*.localhost"]


@pytest.mark.parametrize(
    ("env", "text"),
    [
        ({"CSFILTER_ALLOWED_HOSTS": "http://lab.example.org"}, "CSFILTER_ALLOWED_HOSTS"),
        ({"CSFILTER_ALLOWED_HOSTS": "lab.example.org:8000"}, "without scheme or port"),
        ({"CSFILTER_ALLOWED_HOSTS": "lab.*.org"}, "'*.example.org'"),
        ({"CSFILTER_ALLOWED_ORIGINS": "lab.example.org"}, "CSFILTER_ALLOWED_ORIGINS"),
        ({"CSFILTER_ALLOWED_ORIGINS": "https://lab.example.org/app"}, "scheme://host[:port]"),
    ],
)
def test_a_bad_allowed_host_or_origin_is_refused_naming_the_variable(env: dict[str, str], text: str) -> None:
    with pytest.raises(ValueError, match=text.replace("*", r"\*").replace("[", r"\[").replace("]", r"\]")):
        SecuritySettings.from_env(env)


@pytest.mark.parametrize(
    ("method", "origin", "host", "scheme", "status"),
    [
        ("POST", None, "127.0.0.1:8000", "http", 200),  # a script: no Origin
        ("POST", "http://127.0.0.1:8000", "127.0.0.1:8000", "http", 200),  # the server's own page
        ("POST", "http://localhost", "localhost:80", "http", 200),  # default port written or not
        # behind a TLS proxy passing Host and the scheme (uvicorn takes it from X-Forwarded-Proto)
        ("POST", "https://lab.example.org", "lab.example.org", "https", 200),
        ("POST", "https://lab.example.org", "lab.example.org", "http", 403),  # another scheme is another origin
        ("POST", "https://127.0.0.1:8000", "127.0.0.1:8000", "http", 403),
        ("POST", "http://127.0.0.1:9000", "127.0.0.1:8000", "http", 403),  # another port is another origin
        ("POST", "http://attacker.example", "127.0.0.1:8000", "http", 403),
        ("POST", "null", "127.0.0.1:8000", "http", 403),  # sandboxed frames, file: pages
        ("DELETE", "http://attacker.example", "127.0.0.1:8000", "http", 403),
        (
            "GET",
            "http://attacker.example",
            "127.0.0.1:8000",
            "http",
            200,
        ),  # reading is the browser's same-origin policy's job
    ],
)
def test_state_changing_requests_from_another_origin_are_403(
    method: str, origin: str | None, host: str, scheme: str, status: int
) -> None:
    s = SecuritySettings(allowed_hosts=("lab.example.org",))
    headers = {"host": host, **JSON, **({"origin": origin} if origin else {})}
    r = call(s, method, f"{scheme}://127.0.0.1/x", headers=headers)
    assert r.status_code == status, r.text
    if status == 403:
        assert "cross-origin" in r.json()["detail"] and "--allowed-origin" in r.json()["detail"]


def test_an_added_origin_may_post_and_gets_cors_headers_others_get_none() -> None:
    s = SecuritySettings.from_env({"CSFILTER_ALLOWED_ORIGINS": "https://lab.example.org:443/"})
    assert s.allowed_origins == ("https://lab.example.org",)
    ok = {"origin": "https://lab.example.org", **JSON}
    r = call(s, "POST", "http://127.0.0.1:8000/x", headers=ok)
    assert r.status_code == 200 and r.headers["access-control-allow-origin"] == "https://lab.example.org"
    pre = call(
        s,
        "OPTIONS",
        "http://127.0.0.1:8000/x",
        headers={
            "origin": "https://lab.example.org",
            "access-control-request-method": "POST",
            "access-control-request-headers": "content-type",
        },
    )
    assert pre.status_code == 200 and "POST" in pre.headers["access-control-allow-methods"]
    other = call(s, "POST", "http://127.0.0.1:8000/x", headers={"origin": "https://else.example", **JSON})
    assert other.status_code == 403 and "access-control-allow-origin" not in other.headers
    # without configured origins: no CORS at all
    r = call(DEFAULT, "GET", "http://127.0.0.1:8000/x", headers={"origin": "https://lab.example.org"})
    assert r.status_code == 200 and not any(k.startswith("access-control-") for k in r.headers)


@pytest.mark.parametrize(
    ("ctype", "status"),
    [
        ("application/json", 200),
        ("application/json; charset=utf-8", 200),
        ("multipart/form-data; boundary=x", 200),
        ("text/csv", 200),
        (None, 415),
        ("text/plain", 415),
        ("application/x-www-form-urlencoded", 415),
        ("application/ld+json", 415),
    ],
)
def test_post_takes_only_json_multipart_or_csv(ctype: str | None, status: int) -> None:
    headers = {"host": "127.0.0.1"} | ({"content-type": ctype} if ctype else {})
    r = call(DEFAULT, "POST", "http://127.0.0.1/x", headers=headers)
    assert r.status_code == status, r.text
    if status == 415:
        assert "application/json" in r.json()["detail"]


def test_the_content_type_check_leaves_unknown_paths_and_methods_to_the_router() -> None:
    assert call(DEFAULT, "POST", "http://127.0.0.1/nothing", headers={"content-type": "text/plain"}).status_code == 404
    assert call(DEFAULT, "PUT", "http://127.0.0.1/x", headers={"content-type": "text/plain"}).status_code == 405


def _handshake(settings: SecuritySettings, headers: dict[str, str]) -> list[dict[str, Any]]:
    """What the app sends in answer to a websocket connect (the ASGI messages)."""
    sent: list[dict[str, Any]] = []
    scope = {
        "type": "websocket",
        "path": "/ws",
        "raw_path": b"/ws",
        "query_string": b"",
        "root_path": "",
        "scheme": "ws",
        "server": ("127.0.0.1", 8000),
        "subprotocols": [],
        "headers": [(k.encode(), v.encode()) for k, v in headers.items()],
    }
    inbox = [{"type": "websocket.connect"}, {"type": "websocket.disconnect", "code": 1000}]

    async def receive() -> dict[str, Any]:
        return inbox.pop(0) if inbox else {"type": "websocket.disconnect", "code": 1000}

    async def send(message: dict[str, Any]) -> None:
        sent.append(message)

    asyncio.run(make_app(settings)(scope, receive, send))  # type: ignore[arg-type]
    return sent


def test_websockets_from_another_origin_are_refused_before_the_handshake() -> None:
    own = _handshake(DEFAULT, {"host": "127.0.0.1:8000", "origin": "http://127.0.0.1:8000"})
    assert own[0]["type"] == "websocket.accept"
    for origin in ("http://attacker.example", "http://127.0.0.1:8001", "null"):
        refused = _handshake(DEFAULT, {"host": "127.0.0.1:8000", "origin": origin})
        assert [m["type"] for m in refused] == ["websocket.close"] and refused[0]["code"] == 1008, origin
    bad_host = _handshake(DEFAULT, {"host": "attacker.example:8000", "origin": "http://attacker.example:8000"})
    assert [m["type"] for m in bad_host] == ["websocket.close"]  # DNS rebinding: same origin, foreign name
    assert _handshake(DEFAULT, {"host": "127.0.0.1:8000"})[0]["type"] == "websocket.accept"  # no Origin: a script
