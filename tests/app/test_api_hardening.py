"""Hostile and odd input against a real uvicorn server: each case that once answered a bare 500,
froze the server or let a foreign client in is a test named after what it guards.

One server for the module (one worker, no small-run lane: nothing here needs compute beyond a
few tiny runs). Every 4xx must be the documented JSON (``{"detail": ...}`` naming the field) on a
connection that stays usable: the client is one pooled ``httpx.Client`` throughout.
"""

from __future__ import annotations

import json
import socket
import statistics
import threading
import time
from collections.abc import Iterator
from typing import Any

import httpx
import pytest
from server_util import LiveServer, shared_server, wait_for_workers

from csfilter.params import MAX_ERRORS

pytestmark = pytest.mark.server

# shared with test_fuzz_api.py: one worker, no small-run lane, runs above 2e6 particle-steps refused
ENV = {
    "CSFILTER_WORKERS": "1",
    "CSFILTER_SMALL_WORKERS": "0",
    "CSFILTER_MAX_WORK": "2e6",
    "CSFILTER_MAX_UPLOAD_BYTES": "2M",
}
JSON = {"content-type": "application/json"}


@pytest.fixture(scope="module")
def server(request: pytest.FixtureRequest) -> LiveServer:
    s = shared_server(request.config, ENV)
    with httpx.Client(base_url=s.url, timeout=60) as c:
        wait_for_workers(c)
    return s


@pytest.fixture(scope="module")
def client(server: LiveServer) -> Iterator[httpx.Client]:
    with httpx.Client(base_url=server.url, timeout=60) as c:
        yield c


def detail_of(r: httpx.Response, status: int = 422) -> list[dict[str, Any]]:
    """The documented error list, after checking the answer is JSON on a connection kept open."""
    assert r.status_code == status, r.text[:500]
    assert r.headers["content-type"].startswith("application/json")
    assert r.headers.get("connection", "").lower() != "close"
    detail: list[dict[str, Any]] = r.json()["detail"]
    assert isinstance(detail, list) and detail
    return detail


def healthy(client: httpx.Client) -> None:
    assert client.get("/api/schema").status_code == 200


# --------------------------------------------------------------------------- the six 500s
def _deep(depth: int) -> str:
    return '{"params": {"mass": ' + "[" * depth + "]" * depth + "}}"


SIX = [
    # (case, body, field named, text in its message)
    ("unhashable preset list", '{"preset": []}', "preset", "allowed: virtual, physical-like"),
    ("unhashable preset object", '{"preset": {}}', "preset", "allowed: virtual, physical-like"),
    ("integer of 1e309 and more", '{"seed": 1' + "0" * 400 + "}", "seed", "an integer of 401 digits"),
    ("integer of 1e309 as a parameter", '{"params": {"mass": 1' + "0" * 400 + "}}", "params.mass", "allowed range"),
    ("arrays nested 500 deep in params", _deep(500), "params.mass" + "[0]" * 62, "nested deeper than 64 levels"),
    ("arrays nested 980 deep in params", _deep(980), "params.mass" + "[0]" * 62, "nested deeper than 64 levels"),
    ("lone surrogate key", '{"\\ud800": 1}', "\\ud800", "lone UTF-16 surrogate"),
    ("lone surrogate key in params", '{"params": {"\\udfff": 1}}', "params.\\udfff", "lone UTF-16 surrogate"),
    (
        "integer of 5001 digits",
        '{"params": {"steps": ' + "7" * 5001 + "}}",
        "params.steps",
        "an integer of 5001 digits is too long to read",
    ),
]


@pytest.mark.parametrize(("case", "body", "field", "text"), SIX, ids=[c[0] for c in SIX])
def test_inputs_that_answered_500_answer_422_naming_the_field(
    client: httpx.Client, case: str, body: str, field: str, text: str
) -> None:
    detail = detail_of(client.post("/api/runs", content=body, headers=JSON))
    assert [d["field"] for d in detail] == [field], detail
    assert text in detail[0]["msg"] and "sys.set_int_max_str_digits" not in detail[0]["msg"], detail
    healthy(client)


def _csv(rows: int, newline: str) -> str:
    lines = ["time,position,force,contact"]
    lines += [f"{i * 0.002:.3f},{min(i * 2e-4, 0.05):.6f},2.0,{int(i * 2e-4 >= 0.05)}" for i in range(rows)]
    return newline.join(lines) + newline


def test_a_bare_cr_log_gives_the_result_of_the_same_log_with_lf(client: httpx.Client) -> None:
    config = '{"filters": ["nipf"], "models": ["rigid"], "seed": 3}'
    results = []
    for newline in ("\n", "\r"):
        r = client.post(
            "/api/runs", files={"log": ("log.csv", _csv(300, newline), "text/csv")}, data={"config": config}
        )
        assert r.status_code == 200, r.text[:500]
        results.append({k: v for k, v in r.json().items() if k != "elapsed_s"})
    assert results[0]["scenario"]["steps"] == 299
    assert results[1] == results[0]


def test_a_csv_cell_longer_than_the_csv_limit_is_422_naming_the_line(client: httpx.Client) -> None:
    text = "time,position,force\n0,0,1\n0.002," + "1" * 140_000 + ",1\n0.004,0,1\n"
    (d,) = detail_of(client.post("/api/runs", files={"log": ("log.csv", text, "text/csv")}))
    assert d["field"] == "log" and d["line"] == 3 and "longer than 131072 characters" in d["msg"]
    healthy(client)


# --------------------------------------------------------------------------- bounded work
def unknown_keys_body() -> str:
    """The issue's freezing body: ~90 000 unknown parameter names in under 1 MiB."""
    return json.dumps({"params": {f"p{i:05x}": 1 for i in range(90_000)}}, separators=(",", ":"))


def nan_body() -> str:
    """250 000 NaNs: every one a problem (the most expensive body to check per byte)."""
    return '{"params":[' + ",".join(["NaN"] * 250_000) + "]}"


def test_an_error_list_is_capped_and_names_the_allowed_values_once(client: httpx.Client) -> None:
    body = unknown_keys_body()
    assert len(body) < 1 << 20
    r = client.post("/api/runs", content=body, headers=JSON)
    detail = detail_of(r)
    assert len(r.content) < 16_000, len(r.content)  # was 43 MB, 52 times the body
    assert len(detail) == MAX_ERRORS + 1 and detail[-1]["type"] == "too_many_errors"
    assert detail[-1]["count"] == 90_000 - MAX_ERRORS
    assert r.text.count("mass, dt, steps") == 1
    assert [d["field"] for d in detail[:3]] == ["params.p00000", "params.p00001", "params.p00002"]


@pytest.mark.timed
def test_schema_stays_responsive_while_four_worst_case_bodies_are_answered(
    server: LiveServer, client: httpx.Client
) -> None:
    """Four clients post worst-case bodies (two kinds, twice each) while this one asks for the
    schema every 20 ms. The old server validated on the event loop: the schema waited 6.1 s behind
    one such body and 11.8 s behind four. Its median stays within three times (plus 20 ms) its own
    baseline measured just before, on a loaded machine too; the figures are printed (pytest -s)."""
    bodies = [unknown_keys_body(), nan_body()]
    base = []
    for _ in range(20):
        t0 = time.perf_counter()
        assert client.get("/api/schema").status_code == 200
        base.append(time.perf_counter() - t0)
        time.sleep(0.02)
    answers: list[int] = []
    done = threading.Event()
    remaining = [4]
    lock = threading.Lock()

    def post(k: int) -> None:
        with httpx.Client(base_url=server.url, timeout=120) as c:
            for rep in range(2):
                r = c.post("/api/runs", content=bodies[(k + rep) % 2], headers=JSON)
                answers.append(r.status_code)
        with lock:
            remaining[0] -= 1
            if remaining[0] == 0:
                done.set()

    threads = [threading.Thread(target=post, args=(k,)) for k in range(4)]
    latencies: list[float] = []
    t_start = time.perf_counter()
    for t in threads:
        t.start()
    while not done.is_set():
        t0 = time.perf_counter()
        assert client.get("/api/schema").status_code == 200
        latencies.append(time.perf_counter() - t0)
        done.wait(0.02)
    window = time.perf_counter() - t_start
    for t in threads:
        t.join(60)
    assert answers == [422] * 8
    median, worst = statistics.median(latencies), max(latencies)
    print(
        f"\n/api/schema while 4 clients posted 8 worst-case bodies over {window:.2f} s: {len(latencies)} answers, "
        f"median {median * 1e3:.1f} ms, p90 {sorted(latencies)[int(0.9 * len(latencies))] * 1e3:.1f} ms, "
        f"max {worst * 1e3:.1f} ms"
    )
    # answered all along, not only between two bodies: on average at least two answers a second (the
    # poll asks ~30 times a second; the old server, frozen 11 s at a time, answered 12 times in 32 s)
    assert len(latencies) >= window / 0.5, (len(latencies), window)
    assert median < 3 * statistics.median(base) + 0.02, (statistics.median(base), latencies)


# --------------------------------------------------------------------------- smaller points
def test_a_client_leaving_mid_upload_logs_no_traceback(server: LiveServer, client: httpx.Client) -> None:
    for body in (b'{"seed": 1, "params": {', b'--x\r\nContent-Disposition: form-data; name="log"'):
        ctype = "application/json" if body.startswith(b"{") else "multipart/form-data; boundary=x"
        with socket.create_connection(("127.0.0.1", server.port), timeout=10) as s:
            s.sendall(
                f"POST /api/runs HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Type: {ctype}\r\n"
                "Content-Length: 100000\r\n\r\n".encode()
                + body
            )
            time.sleep(0.3)
        time.sleep(0.3)
    healthy(client)
    assert "Traceback" not in server.log() and "Exception in ASGI" not in server.log(), server.log()[-3000:]


def test_a_second_log_or_config_part_is_422(client: httpx.Client) -> None:
    log = _csv(50, "\n")
    r = client.post("/api/runs", files=[("log", ("a.csv", log, "text/csv")), ("log", ("b.csv", log, "text/csv"))])
    (d,) = detail_of(r)
    assert d["field"] == "log" and d["msg"] == "2 'log' parts; send it once"
    r = client.post(
        "/api/runs", files=[("log", ("a.csv", log, "text/csv"))], data={"config": ['{"seed": 1}', '{"seed": 2}']}
    )
    (d,) = detail_of(r)
    assert d["field"] == "config" and "2 'config' parts" in d["msg"]


def test_a_malformed_accept_q_value_still_gets_the_result(client: httpx.Client) -> None:
    r = client.post("/api/runs", json={"filters": ["nipf"], "models": ["rigid"], "params": {"steps": 50}})
    assert r.status_code == 200
    url = r.headers["location"] + "/result"
    got = client.get(url, headers={"Accept": "text/csv;q=high"})
    assert got.status_code == 200 and got.headers["content-type"].startswith("text/csv")
    got = client.get(url, headers={"Accept": "application/json;q=1.5, text/csv;q=0.5"})
    assert got.status_code == 200 and got.json() == r.json()


@pytest.mark.parametrize(
    ("method", "path", "allow"),
    [
        ("PUT", "/api/runs", "GET, POST"),  # two routes: Starlette named only the first one's methods
        ("PATCH", "/api/runs/abc", "DELETE, GET"),
        ("POST", "/api/schema", "GET"),
    ],
)
def test_a_405_lists_every_method_of_the_path(client: httpx.Client, method: str, path: str, allow: str) -> None:
    r = client.request(method, path, content=b"{}", headers=JSON)
    assert r.status_code == 405 and r.headers["allow"] == allow, (r.status_code, r.headers)
    assert allow in r.json()["detail"]


def test_the_openapi_document_lists_every_answer(client: httpx.Client) -> None:
    spec = client.get("/openapi.json").json()
    post = spec["paths"]["/api/runs"]["post"]["responses"]
    assert {"200", "202", "403", "409", "413", "415", "422", "429", "500"} <= set(post)
    for path, ops in spec["paths"].items():
        if path.startswith("/api/live/sessions/{sid}"):
            for method, op in ops.items():
                assert "404" in op["responses"], (method, path)


# --------------------------------------------------------------------------- cross-site, without a browser
def test_a_foreign_host_header_is_refused_ip_addresses_and_localhost_are_served(
    server: LiveServer, client: httpx.Client
) -> None:
    for host in ("attacker.example", "attacker.example:8000", "127.0.0.1.attacker.example", ""):
        r = client.get("/api/runs", headers={"Host": host})
        assert r.status_code == 400, (host, r.status_code)
        assert "--allowed-host" in r.json()["detail"] and "CSFILTER_ALLOWED_HOSTS" in r.json()["detail"]
    for host in (f"127.0.0.1:{server.port}", "localhost", f"app.localhost:{server.port}", "[::1]:8000", "10.1.2.3"):
        assert client.get("/api/schema", headers={"Host": host}).status_code == 200, host


def test_a_websocket_or_post_from_a_foreign_origin_is_refused(server: LiveServer, client: httpx.Client) -> None:
    from websockets.exceptions import InvalidStatus
    from websockets.sync.client import connect

    ws_url = server.url.replace("http://", "ws://")
    for path in ("/api/live/ws", "/viser/ws/abcdefgh12345678"):
        for origin in ("http://attacker.example", f"http://127.0.0.1:{server.port + 1}", "null"):
            with pytest.raises(InvalidStatus) as e:
                connect(ws_url + path, origin=origin, open_timeout=10)  # type: ignore[arg-type]
            assert e.value.response.status_code == 403, (path, origin)
    before = client.get("/api/runs").json()["runs_kept"]
    for origin in ("http://attacker.example", f"http://localhost:{server.port}"):
        r = client.post("/api/runs", json={"params": {"steps": 10}}, headers={"Origin": origin})
        assert r.status_code == 403 and "--allowed-origin" in r.json()["detail"], r.text
    assert client.delete("/api/runs/abc", headers={"Origin": "http://attacker.example"}).status_code == 403
    assert client.get("/api/runs").json()["runs_kept"] == before
    # the server's own origin, and no Origin at all (scripts), are served
    with connect(ws_url + "/api/live/ws", origin=server.url, open_timeout=10) as ws:  # type: ignore[arg-type]
        assert json.loads(ws.recv(timeout=10))["type"] == "hello"
    r = client.post(
        "/api/runs",
        json={"filters": ["sir"], "models": ["rigid"], "params": {"steps": 10}},
        headers={"Origin": server.url},
    )
    assert r.status_code == 200, r.text


@pytest.mark.parametrize("ctype", [None, "text/plain", "application/x-www-form-urlencoded", "application/xml"])
def test_a_post_that_is_neither_json_nor_multipart_is_415(client: httpx.Client, ctype: str | None) -> None:
    headers = {} if ctype is None else {"content-type": ctype}
    r = client.post("/api/runs", content=b'{"seed": 1}', headers=headers)
    assert r.status_code == 415, r.text
    assert "application/json" in r.json()["detail"] and "multipart/form-data" in r.json()["detail"]


def test_no_cors_headers_unless_configured(client: httpx.Client) -> None:
    r = client.options(
        "/api/runs", headers={"Origin": "http://attacker.example", "Access-Control-Request-Method": "POST"}
    )
    assert not any(h.lower().startswith("access-control-") for h in r.headers), r.headers
    r = client.get("/api/schema", headers={"Origin": "http://attacker.example"})
    assert r.status_code == 200 and "access-control-allow-origin" not in r.headers
