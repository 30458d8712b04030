"""No 5xx, no stall, against a real uvicorn server.

- Every path under ``/static/`` and the other asset routes answers 404 or 200: a hypothesis fuzz
  over arbitrary bytes (percent-encoded), ``%00``, components over 255 bytes, ``..``.
- Bodies built to amplify errors (a megabyte of unknown keys, of NaNs), four clients posting them
  in a loop, slow ``/api/schema`` by at most 2× its own baseline measured in the same test, in
  phases that alternate with the attack's.
- Silent followers (sockets that never read) of playing sessions slow ``/api/schema`` by at most
  2×, and are dropped once they stay behind.

Each ratio is the median over alternating phases of the phase's median during over the median of
the baseline just before it, so it holds on a loaded machine (the tests carry the ``timed`` mark:
``.ci/run`` runs them under a CPU hog): a burst of outside load (the hog's steps, another test's
processes winding down) that meets one phase moves one phase's ratio, not the verdict.
"""

from __future__ import annotations

import contextlib
import json
import socket
import statistics
import threading
import time
from collections.abc import Iterator
from typing import Any

import httpx
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from server_util import LiveServer, shared_server, wait_for_workers

pytestmark = pytest.mark.server

ENV = {"CSFILTER_WORKERS": "1", "CSFILTER_SMALL_WORKERS": "0", "CSFILTER_LIVE_MAX_FOLLOWERS": "300"}


@pytest.fixture(scope="module")
def server(request: pytest.FixtureRequest) -> LiveServer:
    s = shared_server(request.config, ENV)
    with httpx.Client(base_url=s.url, timeout=60) as c:
        wait_for_workers(c)
    return s


def raw_get(server: LiveServer, target: bytes) -> int:
    """The status of ``GET target`` sent as bytes (no client library normalises the path)."""
    with socket.create_connection(("127.0.0.1", server.port), timeout=30) as s:
        s.sendall(b"GET " + target + b" HTTP/1.1\r\nHost: 127.0.0.1\r\nConnection: close\r\n\r\n")
        head = b""
        while b"\r\n" not in head:
            chunk = s.recv(4096)
            if not chunk:
                break
            head += chunk
    return int(head.split(b" ", 2)[1])


# what a request-target may hold (RFC 3986 pchar and "/"), and any byte percent-encoded
_PCHAR = "abcdefghijklmnopqrstuvwxyzABCDEFGHIJKLMNOPQRSTUVWXYZ0123456789-._~!$&'()*+,;=:@"
_piece = st.one_of(
    st.text(alphabet=_PCHAR, min_size=0, max_size=40),
    st.binary(min_size=1, max_size=12).map(lambda b: "".join(f"%{x:02X}" for x in b)),
    st.sampled_from(["..", "%2e%2e", "%2E%2E", ".", "%00", "%2f", "%5c", "app.js", "style.css", "%C0%AE"]),
    st.integers(256, 400).map(lambda n: "a" * n),  # a component over NAME_MAX
    st.integers(86, 140).map(lambda n: "%E2%82%AC" * n),  # one of 258–420 bytes, percent-encoded
)
_paths = st.tuples(
    st.sampled_from(["/static/", "/vendor/", "/static//", "/static/./", "/vendor/plotly.min.js/"]),
    st.lists(_piece, min_size=0, max_size=6),
    st.sampled_from(["", "?v=1", "?v=%00", "/"]),
).map(lambda t: (t[0] + "/".join(t[1]) + t[2]).encode("ascii"))


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(target=_paths)
def test_every_static_and_asset_path_answers_200_or_404(server: LiveServer, target: bytes) -> None:
    assert raw_get(server, target) in (200, 404), target


def test_the_named_bad_paths_answer_404_and_leave_no_traceback(server: LiveServer) -> None:
    for target in (
        b"/static/%00",
        b"/static/app.js%00",
        b"/static/" + b"a" * 300,
        b"/static/" + b"%E2%82%AC" * 100,
        b"/static/../pyproject.toml",
        b"/static/%2e%2e/%2e%2e/etc/passwd",
        b"/static/%ED%A0%80",  # a lone surrogate, UTF-8 encoded
        b"/vendor/plotly.min.js%00",
    ):
        assert raw_get(server, target) == 404, target
    assert raw_get(server, b"/static/app.js") == 200
    assert "Traceback" not in server.log(), server.log()[-3000:]


# --------------------------------------------------------------------------- hostile bodies
def unknown_keys_body(size: int = 1 << 20) -> bytes:
    n = size // 16
    return json.dumps({"params": {f"p{i:05d}": 1 for i in range(n)}})[:size].rsplit(",", 1)[0].encode() + b"}}"


def nan_body(size: int = 1 << 20) -> bytes:
    return b"[" + b",".join([b"NaN"] * (size // 4 - 1)) + b"]"


def phase_ratio(phases: list[tuple[list[float], list[float]]]) -> tuple[float, str]:
    """The median over ``phases`` (each: the baseline's latencies, then those during) of
    median(during) ÷ median(baseline), and a line that says it with the pooled medians."""
    ratios = [statistics.median(d) / statistics.median(b) for b, d in phases]
    ratio = statistics.median(ratios)
    b = statistics.median([x for p in phases for x in p[0]])
    d = statistics.median([x for p in phases for x in p[1]])
    return ratio, (
        f"p50 {b * 1e3:.1f} ms before, {d * 1e3:.1f} ms during; ratio {ratio:.2f}, the median of "
        f"{len(phases)} alternating phases' {[round(r, 2) for r in ratios]}"
    )


def schema_latency(url: str, seconds: float, stop: threading.Event | None = None) -> list[float]:
    """Latencies of GET /api/schema, one every 20 ms, for ``seconds`` (or until ``stop``)."""
    out: list[float] = []
    with httpx.Client(base_url=url, timeout=60) as c:
        end = time.monotonic() + seconds
        while time.monotonic() < end and not (stop is not None and stop.is_set()):
            t0 = time.perf_counter()
            assert c.get("/api/schema").status_code == 200
            out.append(time.perf_counter() - t0)
            time.sleep(0.02)
    return out


@pytest.mark.timed
def test_four_clients_looping_error_amplifying_bodies_slow_others_at_most_2x(server: LiveServer) -> None:
    # Alone and under attack are measured in alternating phases (4 of each), so that both medians
    # see the same machine: on a shared machine (and under .ci/hog.py, which adds or stops a spinner
    # every 5 s) one phase of each could meet different loads and the ratio would measure that.
    bodies = [unknown_keys_body(), nan_body()]
    assert all(len(b) <= 1 << 20 for b in bodies)
    go, stop = threading.Event(), threading.Event()
    answers: list[int] = []
    in_flight = [0]
    lock = threading.Lock()

    def hostile(k: int) -> None:
        with httpx.Client(base_url=server.url, timeout=120) as c:
            i = k
            while not stop.is_set():
                if not go.wait(0.05):
                    continue
                with lock:
                    in_flight[0] += 1
                try:
                    r = c.post("/api/runs", content=bodies[i % 2], headers={"content-type": "application/json"})
                finally:
                    with lock:
                        in_flight[0] -= 1
                answers.append(r.status_code)
                i += 1

    threads = [threading.Thread(target=hostile, args=(k,), daemon=True) for k in range(4)]
    for t in threads:
        t.start()
    phases: list[tuple[list[float], list[float]]] = []
    try:
        for _ in range(5):
            go.clear()
            deadline = time.monotonic() + 120
            while in_flight[0]:  # the bodies already sent are answered before the server is alone
                assert time.monotonic() < deadline, "the hostile requests were not answered within 120 s"
                time.sleep(0.02)
            base = schema_latency(server.url, 2.5)
            go.set()
            time.sleep(0.5)  # the bodies are on their way
            phases.append((base, schema_latency(server.url, 4.0)))
    finally:
        stop.set()
        go.set()
        for t in threads:
            t.join(120)
    ratio, said = phase_ratio(phases)
    print(
        f"\n/api/schema alone, then with 4 clients looping 1 MiB bodies: {said}; "
        f"{len(answers)} hostile answers: {sorted(set(answers))}"
    )
    assert answers and set(answers) <= {422, 429}, set(answers)
    assert 422 in answers, "the bodies were validated (and refused), not only turned away"
    assert ratio <= 2.0, said


def test_a_body_over_its_cpu_budget_is_refused_and_the_validator_recovers(request: pytest.FixtureRequest) -> None:
    # 8 MiB of unknown keys: a 1 MiB body now parses and validates in 12–14 ms of CPU, below the
    # smallest budget allowed (0.01 s), so the limit on bodies is raised for this server
    s = shared_server(
        request.config, {**ENV, "CSFILTER_VALIDATE_CPU_S": "0.05", "CSFILTER_MAX_BODY_BYTES": str(8 << 20)}
    )
    with httpx.Client(base_url=s.url, timeout=120) as c:
        r = c.post("/api/runs", content=unknown_keys_body(8 << 20), headers={"content-type": "application/json"})
        assert r.status_code == 422, r.text
        (item,) = r.json()["detail"]
        assert item["type"] == "too_costly" and "CSFILTER_VALIDATE_CPU_S" in item["msg"], item
        small = c.post("/api/runs", json={"filters": ["nipf"], "models": ["rigid"], "params": {"steps": 30}})
        assert small.status_code in (200, 202), small.text  # small bodies never meet the validator
        r = c.post(
            "/api/runs", content=b'{"seed": 1' + b" " * (40 << 10) + b"}", headers={"content-type": "application/json"}
        )
        assert r.status_code in (200, 202), r.text  # a large but cheap body passes the fresh validator


# --------------------------------------------------------------------------- silent followers
class Owner(threading.Thread):
    """A lecturer's tab that reads everything (so that its own socket never holds its session up)."""

    def __init__(self, url: str, deadline: float):
        super().__init__(daemon=True)
        from websockets.sync.client import connect

        self.ws = connect(url, open_timeout=20, max_size=64 << 20)
        self.deadline = deadline
        self.hello: dict[str, Any] = {}
        self.ready = threading.Event()

    def run(self) -> None:
        from app.live import decode_message

        with contextlib.suppress(Exception):
            while time.monotonic() < self.deadline:
                try:
                    m = decode_message(self.ws.recv(timeout=0.5))
                except TimeoutError:
                    continue
                if m["type"] == "hello":
                    self.hello = m
                    self.ready.set()

    def send(self, **msg: Any) -> None:
        self.ws.send(json.dumps(msg))


def silent_follower(server: LiveServer, token: str) -> socket.socket:
    """A websocket handshake, then nothing: the socket is never read (a tiny receive buffer)."""
    s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    s.connect(("127.0.0.1", server.port))
    s.sendall(
        f"GET /api/live/ws?follow={token} HTTP/1.1\r\nHost: 127.0.0.1:{server.port}\r\nUpgrade: websocket\r\n"
        "Connection: Upgrade\r\nSec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\nSec-WebSocket-Version: 13\r\n\r\n".encode()
    )
    return s


@pytest.fixture
def owners(server: LiveServer) -> Iterator[list[Owner]]:
    deadline = time.monotonic() + 240
    url = server.url.replace("http", "ws") + "/api/live/ws"
    tabs = [Owner(url, deadline) for _ in range(4)]
    for t in tabs:
        t.start()
    for t in tabs:
        assert t.ready.wait(30)
    try:
        yield tabs
    finally:
        for t in tabs:
            with contextlib.suppress(Exception):
                t.ws.close()


@pytest.mark.timed
def test_silent_followers_of_playing_sessions_slow_others_at_most_2x_and_are_dropped(
    server: LiveServer, owners: list[Owner]
) -> None:
    for t in owners:  # the lecturers press Play (5 filters, 20 000 steps each: playing all along)
        t.send(type="config", config={"params": {"steps": 20000}})
        t.send(type="speed", value=2.0)
        t.send(type="play")
    time.sleep(2.0)
    # Without and with the followers in alternating phases (5 of each, as for the hostile bodies):
    # a phase before and a phase during could meet different loads on a shared machine. The last
    # followers are left connected until the server drops them.
    per, n_phases = 30, 5
    phases: list[tuple[list[float], list[float]]] = []
    socks: list[socket.socket] = []
    lag = None
    with httpx.Client(base_url=server.url, timeout=30) as c:

        def followers() -> int:
            return int(c.get("/api/health").json()["live"]["followers"])

        try:
            for phase in range(n_phases):
                deadline = time.monotonic() + 60
                while followers() > 0:  # the last phase's followers are gone before the server is measured alone
                    assert time.monotonic() < deadline, "closed followers still held"
                    time.sleep(0.2)
                if phase > 0:  # each round from the start of the run: the sessions play all along
                    for t in owners:
                        t.send(type="reset")
                        t.send(type="play")
                    time.sleep(1.0)
                base = schema_latency(server.url, 2.5)
                socks = [silent_follower(server, t.hello["follow"]) for t in owners for _ in range(per)]
                deadline = time.monotonic() + 30
                while followers() < len(socks) // 2:
                    assert time.monotonic() < deadline, "the followers did not connect"
                    time.sleep(0.2)
                phases.append((base, schema_latency(server.url, 4.0)))
                lag = c.get("/api/health").json()["event_loop"]
                if phase < n_phases - 1:
                    for s in socks:
                        s.close()
            # behind for more than 10 s (Follower.DROP_S), a follower is dropped
            deadline = time.monotonic() + 60
            while (n := followers()) > 0:
                assert time.monotonic() < deadline, f"{n} silent followers still held"
                time.sleep(0.5)
        finally:
            for s in socks:
                s.close()
    ratio, said = phase_ratio(phases)
    print(
        f"\n/api/schema with 4 sessions playing, then with {len(socks)} silent followers too: {said}; "
        f"event-loop lag {lag}"
    )
    assert ratio <= 2.0, said
