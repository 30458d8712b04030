"""Capabilities, not listings, against a real server: who may act on a run, a sweep or a live
session is whoever holds its token, never whoever knows its id.

- A REST run or sweep is created with an owner token, answered once; reading by id stays open,
  cancelling and deleting need the token (403 with a clear message otherwise), and the lists show
  only the runs of the token sent.
- A live session's control token goes to the tab that opened it only: the session list shows no
  ids, the session's routes need the token, a follow link cannot be turned into control, and an id
  presented without its token (a stranger, after the owner's socket dropped) gets a session of its
  own, while the owner's reconnect with the token resumes.
- Every answer says ``frame-ancestors 'self'``; the Origin check compares schemes too.
"""

from __future__ import annotations

import json
import time
from collections.abc import Iterator
from typing import Any

import httpx
import pytest
from server_util import LiveServer, poll, shared_server, wait_for_workers

from app.main import exposure

pytestmark = pytest.mark.server

ENV = {"CSFILTER_WORKERS": "1", "CSFILTER_SMALL_WORKERS": "0", "CSFILTER_LIVE_GRACE_S": "30"}
LONG = {"filters": ["nipf"], "models": ["rigid"], "trials": 2, "traces": "none", "params": {"steps": 200_000}}
SMALL = {"filters": ["nipf"], "models": ["rigid"], "params": {"steps": 100}}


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


class Tab:
    """The page's side of /api/live/ws (owner or follower), with timeouts."""

    def __init__(self, server: LiveServer, query: str = ""):
        from websockets.sync.client import connect

        self.ws = connect(server.url.replace("http", "ws") + "/api/live/ws" + query, open_timeout=10, max_size=64 << 20)
        self.hello = self.wait("hello")

    def wait(self, kind: str, timeout: float = 15.0) -> dict[str, Any]:
        from app.live import decode_message

        deadline = time.monotonic() + timeout
        while True:
            m: dict[str, Any] = decode_message(self.ws.recv(timeout=max(0.01, deadline - time.monotonic())))
            if m["type"] == kind:
                return m

    def close(self) -> None:
        self.ws.close()


# --------------------------------------------------------------------------- REST runs and sweeps
def test_a_run_is_cancelled_only_with_its_owner_token(client: httpx.Client) -> None:
    r = client.post("/api/runs", json=LONG, params={"background": True})
    assert r.status_code == 202, r.text
    token, url = r.json()["owner_token"], r.headers["location"]
    assert r.headers["x-owner-token"] == token and len(token) >= 32
    assert "owner_token" not in client.get(url).json(), "answered once, at creation"
    try:
        assert client.get(url).status_code == 200  # reading by id stays open
        for headers in ({}, {"X-Owner-Token": "x" * 32}):
            d = client.delete(url, headers=headers)
            assert d.status_code == 403, d.text
            assert "owner token" in d.json()["detail"] and "X-Owner-Token" in d.json()["detail"]
        assert client.get(url).json()["status"] in ("queued", "running"), "a refused cancel changes nothing"
        assert client.get("/api/runs").json()["runs"] == [], "the list is not public"
        mine = client.get("/api/runs", headers={"X-Owner-Token": token}).json()["runs"]
        assert [x["id"] for x in mine] == [r.json()["id"]]
    finally:
        d = client.delete(url, headers={"X-Owner-Token": token})
    assert d.status_code == 200 and d.json()["status"] == "cancelled", d.text


def test_a_small_runs_token_is_in_its_header_and_deleting_its_result_needs_it(client: httpx.Client) -> None:
    r = client.post("/api/runs", json=SMALL)
    assert r.status_code == 200, r.text
    token, url = r.headers["x-owner-token"], r.headers["location"]
    assert "owner_token" not in r.json(), "the 200 body is the result file, as csfilter run writes it"
    assert client.delete(url + "/result").status_code == 403
    assert client.get(url + "/result").status_code == 200
    d = client.delete(url + "/result", headers={"X-Owner-Token": token})
    assert d.status_code == 200 and d.json()["status"] == "expired", d.text
    assert client.get(url + "/result").status_code == 410


def test_a_client_may_bring_its_own_token_but_not_a_weak_one(client: httpx.Client) -> None:
    own = {"X-Owner-Token": "my-lab-script-token-0123456789"}
    ids = [client.post("/api/runs", json={**SMALL, "seed": k}, headers=own).headers["x-run-id"] for k in range(2)]
    listed = [x["id"] for x in client.get("/api/runs", headers=own).json()["runs"]]
    assert listed == ids[::-1], listed
    weak = client.post("/api/runs", json=SMALL, headers={"X-Owner-Token": "abc"})
    assert weak.status_code == 422 and "X-Owner-Token" in weak.json()["detail"], weak.text


def test_a_sweep_is_cancelled_only_with_its_owner_token(client: httpx.Client) -> None:
    grid = {"base": {**LONG, "params": {"steps": 100_000}}, "grid": {"seed": [1, 2, 3, 4]}}
    r = client.post("/api/sweeps", json=grid)
    assert r.status_code == 202, r.text
    token, url = r.json()["owner_token"], r.headers["location"]
    assert r.headers["x-owner-token"] == token
    try:
        d = client.delete(url)
        assert d.status_code == 403 and "owner token" in d.json()["detail"], d.text
        assert client.get("/api/sweeps").json()["sweeps"] == []
        assert client.get(url + "/results").status_code == 200
    finally:
        d = client.delete(url, headers={"X-Owner-Token": token})
    assert d.status_code == 200 and d.json()["status"] == "cancelled", d.text


def test_the_openapi_documents_the_owner_token(client: httpx.Client) -> None:
    doc = client.get("/openapi.json").json()
    for path, method in (("/api/runs/{run_id}", "delete"), ("/api/sweeps/{sweep_id}", "delete")):
        op = doc["paths"][path][method]
        assert any(p["name"] == "X-Owner-Token" and p["in"] == "header" and p["required"] for p in op["parameters"])
        assert "403" in op["responses"]
    post = doc["paths"]["/api/runs"]["post"]
    assert "owner_token" in json.dumps(post["responses"]["202"])
    assert "/api/health" in doc["paths"]


# --------------------------------------------------------------------------- live sessions
def test_the_session_list_shows_no_ids_and_a_sessions_routes_need_its_token(
    server: LiveServer, client: httpx.Client
) -> None:
    tab = Tab(server)
    try:
        sid, control, follow = tab.hello["session"], tab.hello["control_token"], tab.hello["follow"]
        listed = client.get("/api/live/sessions").json()
        assert listed["count"] >= 1 and sid not in json.dumps(listed) and "sessions" not in listed
        base = f"/api/live/sessions/{sid}"
        for path in ("", "/config", "/result.json"):
            for headers in ({}, {"X-Owner-Token": follow}, {"X-Owner-Token": "y" * 32}):
                r = client.get(base + path, headers=headers)
                assert r.status_code == 403 and "control token" in r.json()["detail"], (path, r.text)
        r = client.post(base + "/log", content=b"time,position,force\n0,0,1\n", headers={"content-type": "text/csv"})
        assert r.status_code == 403, r.text
        assert client.get(base + "/config", headers={"X-Owner-Token": control}).status_code == 200
        assert client.get(base + "/config", params={"token": control}).status_code == 200  # the page's links
    finally:
        tab.close()


def test_a_log_posted_to_a_session_answers_with_its_wall_prior_in_words(
    server: LiveServer, client: httpx.Client
) -> None:
    """The log's default wall prior (soft-uniform over its whole travel) as its range and as the
    CLI says it."""
    from csfilter.params import Params
    from csfilter.scenario import describe_wall_prior, log_wall_prior, simulate

    tr = simulate(Params(steps=200), trials=1, seed=2)
    rows = ["time,position,force"] + [
        f"{float(t)!r},{float(x)!r},{float(r)!r}" for t, x, r in zip(tr.time, tr.obs[0], tr.reading[0], strict=True)
    ]
    tab = Tab(server)
    try:
        sid, control = tab.hello["session"], tab.hello["control_token"]
        r = client.post(
            f"/api/live/sessions/{sid}/log",
            content="\n".join(rows).encode(),
            headers={"content-type": "text/csv", "X-Owner-Token": control},
        )
        assert r.status_code == 200, r.text
        doc = r.json()
        want = Params.from_dict(log_wall_prior(tr))
        assert doc["wall"] == "estimated" and doc["wall_prior"] == [want.wall_prior_lo, want.wall_prior_hi]
        assert doc["wall_prior_text"] == describe_wall_prior(want)
    finally:
        tab.close()


def test_a_follow_link_watches_and_cannot_control(server: LiveServer, client: httpx.Client) -> None:
    owner = Tab(server)
    try:
        follow = owner.hello["follow"]
        viewer = Tab(server, f"?follow={follow}")
        try:
            assert viewer.hello["role"] == "follower" and viewer.hello["session"] is None
            assert "control_token" not in viewer.hello and owner.hello["control_token"] not in json.dumps(viewer.hello)
            viewer.ws.send(json.dumps({"type": "config", "config": {"seed": 99}}))
            viewer.ws.send(json.dumps({"type": "owner", "state": "left"}))
        finally:
            viewer.close()
        # the follow token is no session id and no control token
        as_session = Tab(server, f"?session={follow}&control={follow}")
        assert as_session.hello["session"] != owner.hello["session"]
        as_session.close()
        cfg = client.get(
            f"/api/live/sessions/{owner.hello['session']}/config",
            headers={"X-Owner-Token": owner.hello["control_token"]},
        ).json()
        assert cfg["seed"] != 99
    finally:
        owner.close()


def test_a_dropped_session_goes_back_to_its_owner_not_to_whoever_has_its_id(server: LiveServer) -> None:
    owner = Tab(server)
    sid, control = owner.hello["session"], owner.hello["control_token"]
    owner.close()  # the lecturer's socket drops (a network blip, a reload)
    stranger = Tab(server, f"?session={sid}")
    try:
        assert stranger.hello["session"] != sid and stranger.hello["reason"] == "denied", stranger.hello
        assert stranger.hello["control_token"] != control
    finally:
        stranger.close()
    back = Tab(server, f"?session={sid}&control={control}")
    try:
        assert back.hello["session"] == sid and back.hello["resumed"], back.hello
    finally:
        back.close()


# --------------------------------------------------------------------------- headers and the console
def test_every_answer_forbids_framing_by_other_sites(client: httpx.Client) -> None:
    for path in ("/", "/sweep", "/api/schema", "/api/health", "/static/app.js", "/no/such/page"):
        r = client.get(path)
        assert r.headers["content-security-policy"] == "frame-ancestors 'self'", (path, r.headers)
        assert r.headers["x-frame-options"] == "SAMEORIGIN"


def test_an_origin_of_another_scheme_is_refused(server: LiveServer, client: httpx.Client) -> None:
    host = f"127.0.0.1:{server.port}"
    ok = client.post("/api/runs", json=SMALL, headers={"Origin": f"http://{host}"})
    assert ok.status_code == 200, ok.text
    r = client.post("/api/runs", json=SMALL, headers={"Origin": f"https://{host}"})
    assert r.status_code == 403 and "cross-origin" in r.json()["detail"], r.text


@pytest.mark.parametrize(
    ("host", "says"),
    [
        ("127.0.0.1", False),
        ("localhost", False),
        ("::1", False),
        ("0.0.0.0", True),
        ("::", True),
        ("192.168.1.20", True),
    ],
)
def test_a_server_bound_beyond_loopback_says_who_can_reach_it(host: str, says: bool) -> None:
    text = exposure(host, 8000)
    assert (text is not None) == says
    if text is not None:
        assert "anyone who can reach this machine" in text and "--host 127.0.0.1" in text
        assert "port 8000" in text


def test_a_finished_run_of_the_list_is_still_readable_by_its_id(client: httpx.Client) -> None:
    r = client.post("/api/runs", json=SMALL, params={"background": True})
    st = poll(client, r.headers["location"], {"done"}, timeout=60)[-1]
    assert client.get(st["links"]["result"]).status_code == 200


def test_a_cluster_that_cannot_be_prepared_is_named_for_what_it_is() -> None:
    """A worker without csfilter is told to install it; one that left or was slow is not."""
    from distributed.comm.core import CommClosedError

    from app.jobs.cluster import _plugin_failure

    missing = _plugin_failure(ModuleNotFoundError("No module named 'csfilter'"), "0.1.0")
    assert "install csfilter 0.1.0" in missing
    for slow in (
        OSError("Timed out trying to connect"),
        TimeoutError("timed out"),
        CommClosedError("in <TCP>: closed"),
    ):
        why = _plugin_failure(slow, "0.1.0")
        assert "install" not in why and "did not answer" in why and "retry" in why, why
