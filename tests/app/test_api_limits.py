"""Server-wide limits of the REST API against a real uvicorn server with tight settings.

One worker (no small-run lane), a result store of 200 kB (three of the ~60 kB results used here), results kept 4 s,
a server work budget of 8e8 particle-steps, a queue of 2, and no cancel grace (a cancelled job's
worker is killed at once and replaced: the path that guarantees prompt cancellation even when a
block is slow, and that isolates the server from a broken job).
"""

from __future__ import annotations

import time
from collections.abc import Iterator

import httpx
import pytest
from server_util import OWNER, LiveServer, poll, wait_for_workers

pytestmark = pytest.mark.server

TTL = 4.0
ENV = {
    "CSFILTER_WORKERS": "1",
    "CSFILTER_SMALL_WORKERS": "0",
    "CSFILTER_RESULT_STORE_BYTES": "200000",
    "CSFILTER_RESULT_TTL_S": str(TTL),
    "CSFILTER_MAX_WORK": "4e8",
    "CSFILTER_MAX_SERVER_WORK": "8e8",
    "CSFILTER_MAX_QUEUED": "2",
    "CSFILTER_CANCEL_GRACE_S": "0",
}
# ~60 kB of JSON + CSV each (measured: 35 kB, then +60 kB a run; the config they echo grew with the
# sensor model's and the moving map's fields), so the 200 kB store holds three and the fourth expires the first
# No baseline detector: these runs measure the store, the budget and the queue with the filter's own
# result size and work (the detectors would add their traces, metrics and scores to every result).
SMALL = {"filters": ["nipf"], "models": ["rigid"], "params": {"steps": 100}, "kalman": False, "baselines": []}
LONG = {
    "filters": ["nipf"],
    "models": ["rigid"],
    "trials": 100,
    "params": {"steps": 20_000},
    "traces": "none",
    "baselines": [],
}  # 3e8


@pytest.fixture(scope="module")
def client() -> Iterator[httpx.Client]:
    with LiveServer(env=ENV) as s, httpx.Client(base_url=s.url, headers=OWNER, timeout=60) as c:
        wait_for_workers(c)
        yield c


def test_limits_in_force_are_listed(client: httpx.Client) -> None:
    limits = client.get("/api/runs").json()["limits"]
    assert limits["workers"] == 1 and limits["store_bytes"] == 200_000 and limits["result_ttl_s"] == TTL
    assert limits["max_server_work"] == 8e8 and limits["max_queued"] == 2 and limits["cancel_grace_s"] == 0


def test_full_store_expires_the_oldest_result_first(client: httpx.Client) -> None:
    wait_for_workers(client)
    ids = []
    for seed in range(4):
        r = client.post("/api/runs", json={**SMALL, "seed": seed})
        assert r.status_code == 200, r.text
        ids.append(r.headers["x-run-id"])
    first = client.get(f"/api/runs/{ids[0]}").json()
    assert first["status"] == "expired" and "CSFILTER_RESULT_STORE_BYTES" in first["reason"]
    r = client.get(f"/api/runs/{ids[0]}/result")
    assert r.status_code == 410 and "make room" in r.json()["detail"]
    for run_id in ids[1:]:
        assert client.get(f"/api/runs/{run_id}/result").status_code == 200
    store = client.get("/api/runs").json()["store"]
    assert 0 < store["bytes"] <= store["limit"] == 200_000


def test_results_expire_after_their_ttl(client: httpx.Client) -> None:
    r = client.post("/api/runs", json={**SMALL, "seed": 99})
    run_id = r.headers["x-run-id"]
    st = client.get(f"/api/runs/{run_id}").json()
    assert st["status"] == "done" and st["expires_at"] is not None
    time.sleep(TTL + 0.5)
    st = client.get(f"/api/runs/{run_id}").json()
    assert st["status"] == "expired" and "CSFILTER_RESULT_TTL_S" in st["reason"]
    assert client.get(f"/api/runs/{run_id}/result").status_code == 410


def test_server_budget_and_queue_answer_429_with_the_limit_and_retry_after(client: httpx.Client) -> None:
    wait_for_workers(client)
    ids = [client.post("/api/runs", json={**LONG, "seed": 0}).json()["id"]]
    poll(client, f"/api/runs/{ids[0]}", {"running"}, timeout=30)  # (queued until its worker has started it)
    ids.append(client.post("/api/runs", json={**LONG, "seed": 1}).json()["id"])  # 6e8: 1 runs, 1 waits
    try:
        r = client.post("/api/runs", json={**LONG, "seed": 3})
        assert r.status_code == 429, r.text
        msg = r.json()["detail"]
        assert "8e+08" in msg and "6e+08" in msg and "3e+08" in msg and "CSFILTER_MAX_SERVER_WORK" in msg, msg
        assert int(r.headers["retry-after"]) >= 1
        # a tiny run still fits the budget and fills the queue (limit 2); the next one is refused
        r = client.post("/api/runs", json=SMALL, params={"background": True})
        assert r.status_code == 202, r.text
        ids.append(r.json()["id"])
        r = client.post("/api/runs", json=SMALL, params={"background": True})
        assert r.status_code == 429 and "queue is full" in r.json()["detail"] and "CSFILTER_MAX_QUEUED" in r.text
    finally:
        for run_id in reversed(ids):
            client.delete(f"/api/runs/{run_id}")
    assert all(client.get(f"/api/runs/{i}").json()["status"] == "cancelled" for i in ids)


@pytest.mark.timed
def test_a_worker_that_does_not_stop_is_killed_and_replaced(client: httpx.Client) -> None:
    wait_for_workers(client)
    restarts = client.get("/api/runs").json()["workers"]["restarts"]
    t0 = time.perf_counter()
    assert client.post("/api/runs", json=SMALL).status_code == 200
    small_s = time.perf_counter() - t0  # a round trip to a worker on this machine now: the baseline
    r = client.post("/api/runs", json={**LONG, "seed": 7})
    run_id = r.json()["id"]
    poll(client, f"/api/runs/{run_id}", {"running"}, timeout=30)
    t0 = time.perf_counter()
    d = client.delete(f"/api/runs/{run_id}")
    took = time.perf_counter() - t0
    assert d.status_code == 200 and d.json()["status"] == "cancelled", d.text
    # with no grace the answer comes at once: 1 s, plus three round trips to a worker on a loaded machine
    assert took < 1.0 + 3 * small_s, f"cancel took {took:.3f} s (a small run: {small_s:.3f} s)"
    reason = d.json()["reason"]
    # with no grace the kill comes first unless the worker happened to reach a block boundary first
    assert "was replaced" in reason or reason.startswith("cancelled at step"), reason
    # with no grace the worker process was killed; a new one takes over and serves the next run
    r = client.post("/api/runs", json=SMALL)
    assert r.status_code in (200, 202), r.text
    assert poll(client, r.headers["location"], {"done", "failed"})[-1]["status"] == "done"
    wait_for_workers(client)
    workers = client.get("/api/runs").json()["workers"]
    counts = {k: workers[k] for k in ("total", "idle", "busy", "starting", "small_lane")}
    assert counts == {"total": 1, "idle": 1, "busy": 0, "starting": 0, "small_lane": 0}
    assert len(workers["list"]) == 1 and workers["list"][0]["ready"]
    if "was replaced" in reason:
        assert workers["restarts"] == restarts + 1
