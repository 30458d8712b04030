"""The embedded cluster under faults, with real processes: workers killed (SIGKILL), stopped
(SIGSTOP) and starved by a CPU hog of twice the cores, a worker slot its nanny gave up on, a
scheduler shut down. Every submitted job ends — done, or failed with a reason — and none hangs;
the cluster heals (a fresh worker, or a fresh cluster) or says why in ``/api/health``.

Each server here runs with short deadlines (seconds, not the defaults' minutes) so that the tests
are bounded; the figures they measure (how long a stopped worker takes to be found and replaced
under the hog) are printed (``pytest -s``), not asserted: these tests judge what happens (every job
ends, with a reason; the cluster heals), and their waits only guard against a hang.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from typing import Any

import httpx
import psutil
import pytest
from dask_util import wait_until
from server_util import LiveServer, wait_for_workers

import csfilter
from csfilter.params import RunConfig

pytestmark = [pytest.mark.server, pytest.mark.slow]

FAST = {
    "CSFILTER_WORKER_HANG_S": "15",
    "CSFILTER_WORKER_REPLACE_S": "25",
    "CSFILTER_CLUSTER_RECREATE_S": "45",
    "CSFILTER_NO_WORKER_FAIL_S": "40",
    "CSFILTER_DASK_DASHBOARD": "none",
}
TERMINAL = {"done", "failed", "cancelled", "expired"}


@contextlib.contextmanager
def cpu_hog(factor: int = 2, max_s: float = 600.0) -> Iterator[list[int]]:
    """``factor`` × CPUs busy processes (killed by PID on exit, and by themselves after ``max_s``)."""
    n = factor * (os.cpu_count() or 1)
    code = f"import time\nt = time.monotonic() + {max_s}\nwhile time.monotonic() < t:\n    pass\n"
    procs = [subprocess.Popen([sys.executable, "-c", code]) for _ in range(n)]
    try:
        yield [p.pid for p in procs]
    finally:
        for p in procs:
            p.kill()
        for p in procs:
            p.wait(10)


def health(c: httpx.Client) -> dict[str, Any]:
    r = c.get("/api/health")
    assert r.status_code in (200, 503), r.text
    doc: dict[str, Any] = r.json()
    return doc


def worker_pids(c: httpx.Client) -> dict[str, int]:
    return {w["address"]: w["pid"] for w in health(c)["workers"]["list"] if w["pid"]}


def ready_pids(c: httpx.Client) -> set[int]:
    return {w["pid"] for w in health(c)["workers"]["list"] if w["ready"] and w["pid"]}


def strip(doc: dict[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in doc.items() if k != "elapsed_s"}


def resume_all(server: LiveServer) -> None:
    """SIGCONT every child of the server (a test that failed half-way leaves none stopped)."""
    with contextlib.suppress(psutil.NoSuchProcess):
        for child in psutil.Process(server.process.pid).children(recursive=True):  # type: ignore[union-attr]
            with contextlib.suppress(psutil.NoSuchProcess):
                child.send_signal(signal.SIGCONT)


RUN = {"filters": ["nipf"], "models": ["rigid"], "trials": 4, "traces": "none", "params": {"steps": 3000}}


def test_workers_killed_stopped_and_starved_repeatedly_every_job_ends() -> None:
    """Under a hog of twice the cores: a worker killed, then one stopped, three rounds, while jobs
    keep arriving. Every job ends; the done ones hold the right numbers; the cluster ends whole."""
    env = {**FAST, "CSFILTER_WORKERS": "1", "CSFILTER_SMALL_WORKERS": "1"}
    figures: dict[str, list[float]] = {"kill→fresh worker": [], "stop→found": [], "stop→fresh worker": []}
    ids: list[str] = []
    with LiveServer(env=env, timeout=180) as s, httpx.Client(base_url=s.url, timeout=60) as c:
        wait_for_workers(c, 240)
        try:
            with cpu_hog(2):
                for rnd in range(3):
                    for k in range(2):
                        seed = 10 * rnd + k
                        r = c.post("/api/runs", json={**RUN, "seed": seed}, params={"background": True})
                        assert r.status_code == 202, r.text
                        ids.append(r.json()["id"])
                    # a worker killed: its nanny starts a fresh one
                    victim = max(worker_pids(c).values())
                    t0 = time.monotonic()
                    os.kill(victim, signal.SIGKILL)
                    wait_until(
                        lambda v=victim: ready_pids(c) and v not in ready_pids(c) and len(ready_pids(c)) == 2,
                        120,
                        "a fresh worker after SIGKILL",
                        every=0.2,
                    )
                    figures["kill→fresh worker"].append(time.monotonic() - t0)
                    # a worker stopped: the watchdog finds it stopped (not merely slow), kills it, a fresh one starts
                    victim = min(worker_pids(c).values())
                    before = {f["at"] for f in health(c)["faults"]}
                    t0 = time.monotonic()
                    os.kill(victim, signal.SIGSTOP)
                    found = wait_until(
                        lambda b=before: [
                            f for f in health(c)["faults"] if f["kind"] == "worker-stopped" and f["at"] not in b
                        ],
                        60,
                        "the watchdog's verdict on the stopped worker",
                        every=0.2,
                    )
                    figures["stop→found"].append(time.monotonic() - t0)
                    assert str(victim) in found[0]["message"], found
                    wait_until(
                        lambda v=victim: v not in ready_pids(c) and len(ready_pids(c)) == 2,
                        120,
                        "a fresh worker after SIGSTOP",
                        every=0.2,
                    )
                    figures["stop→fresh worker"].append(time.monotonic() - t0)
                    assert not psutil.pid_exists(victim) or psutil.Process(victim).status() == psutil.STATUS_ZOMBIE
            # every job ends (the deadlines bound it: no worker for 40 s fails a job, saying why)
            deadline = time.monotonic() + 300
            while time.monotonic() < deadline:
                sts = [c.get(f"/api/runs/{i}").json() for i in ids]
                if all(st["status"] in TERMINAL for st in sts):
                    break
                time.sleep(0.5)
            assert all(st["status"] in TERMINAL for st in sts), [(st["status"], st["notes"]) for st in sts]
            for st in sts:
                assert st["status"] == "done" or (st["status"] == "failed" and st["reason"]), st
            done = [st for st in sts if st["status"] == "done"]
            assert done, "no job got done"
            doc = c.get(f"/api/runs/{done[0]['id']}").json()  # a job that survived the faults has the right numbers
            ref = csfilter.run(RunConfig.from_dict(doc["config"])).to_json()
            assert strip(c.get(f"/api/runs/{done[0]['id']}/result").json()) == strip(json.loads(json.dumps(ref)))
            h = health(c)
            assert h["workers"]["ready"] == h["workers"]["expected"] == 2, h["workers"]
            assert h["workers"]["killed"] >= 3, h["workers"]
        finally:
            resume_all(s)
    print("\nunder a hog of 2 × CPUs:", {k: [round(x, 1) for x in v] for k, v in figures.items()})


def test_a_slot_whose_nanny_gave_up_gets_a_fresh_worker_and_the_job_finishes() -> None:
    """The issue's chain, by Dask's own API: a worker retired with ``close_workers`` (as after a
    restart that timed out) makes its nanny close for good; the LocalCluster then never starts
    another. The cluster starts the slot afresh and the queued job runs."""
    from distributed import Client

    env = {**FAST, "CSFILTER_WORKERS": "1", "CSFILTER_SMALL_WORKERS": "0"}
    with LiveServer(env=env, timeout=180) as s, httpx.Client(base_url=s.url, timeout=60) as c:
        wait_for_workers(c, 240)
        address = health(c)["cluster"]["scheduler"]
        (old,) = worker_pids(c).items()
        with Client(address, timeout=30, set_as_default=False) as dc:
            dc.retire_workers([old[0]], close_workers=True, remove=True)
        t0 = time.monotonic()
        r = c.post("/api/runs", json={**RUN, "seed": 3}, params={"background": True})
        assert r.status_code == 202, r.text
        url = r.headers["location"]
        wait_until(lambda: ready_pids(c) and old[1] not in ready_pids(c), 120, "a fresh worker in the slot")
        fresh = time.monotonic() - t0
        st = wait_until(lambda: (x := c.get(url).json())["status"] in TERMINAL and x, 180, "the job to end")
        assert st["status"] == "done", st
        kinds = [f["kind"] for f in health(c)["faults"]]
        assert "slot-reopened" in kinds, kinds
    print(f"\na slot given up by its nanny had a fresh worker after {fresh:.1f} s")


def test_a_cluster_whose_scheduler_is_gone_is_recreated_and_its_job_runs_again() -> None:
    from distributed import Client

    env = {**FAST, "CSFILTER_WORKERS": "1", "CSFILTER_SMALL_WORKERS": "0"}
    with LiveServer(env=env, timeout=180) as s, httpx.Client(base_url=s.url, timeout=60) as c:
        wait_for_workers(c, 240)
        address = health(c)["cluster"]["scheduler"]
        r = c.post("/api/runs", json={**RUN, "seed": 4, "params": {"steps": 20000}}, params={"background": True})
        url = r.headers["location"]
        wait_until(lambda: c.get(url).json()["status"] == "running", 60, "the job to run")
        t0 = time.monotonic()
        with Client(address, timeout=30, set_as_default=False) as dc:
            dc.shutdown()  # the scheduler and its workers go
        st = wait_until(lambda: (x := c.get(url).json())["status"] in TERMINAL and x, 300, "the job to end")
        took = time.monotonic() - t0
        assert st["status"] == "done", st
        assert any("runs again" in n for n in st["notes"]), st["notes"]  # dropped with the scheduler, sent again
        h = health(c)
        assert h["cluster"]["generation"] == 2 and h["cluster"]["recreated"] == 1, h["cluster"]
        assert h["last_fault"] is not None
    print(f"\nthe scheduler shut down: the cluster was recreated and the job done {took:.1f} s later")


def test_jobs_fail_with_a_reason_when_no_worker_can_start() -> None:
    """A machine where no worker survives: every worker process is stopped as soon as it exists,
    before it can register. The queued job fails within the stated deadline, naming the fault; the
    health says ``down``; once the hostility ends the cluster heals and runs a job again."""
    env = {**FAST, "CSFILTER_WORKERS": "1", "CSFILTER_SMALL_WORKERS": "0"}
    with LiveServer(env=env, timeout=180) as s, httpx.Client(base_url=s.url, timeout=60) as c:
        wait_for_workers(c, 240)
        server = psutil.Process(s.process.pid)  # type: ignore[union-attr]
        stopped: set[int] = set()

        def stop_workers() -> None:
            for child in server.children(recursive=True):
                with contextlib.suppress(psutil.NoSuchProcess):
                    if child.pid not in stopped and "spawn_main" in " ".join(child.cmdline()):
                        child.send_signal(signal.SIGSTOP)
                        stopped.add(child.pid)

        try:
            stop_workers()
            t0 = time.monotonic()
            r = c.post("/api/runs", json={**RUN, "seed": 5}, params={"background": True})
            url = r.headers["location"]
            limit = float(FAST["CSFILTER_NO_WORKER_FAIL_S"])
            deadline = time.monotonic() + limit + 60
            while time.monotonic() < deadline and c.get(url).json()["status"] not in TERMINAL:
                stop_workers()
                time.sleep(0.1)
            st = c.get(url).json()
            took = time.monotonic() - t0
            assert st["status"] == "failed", st
            assert "no worker" in st["reason"] or "died each time" in st["reason"], st["reason"]
            if "no worker" in st["reason"]:  # the deadline was applied, not sooner; its fault is named
                waited = float(st["reason"].split("no worker could run it for ", 1)[1].split(" s", 1)[0])
                assert waited >= limit and "the last fault:" in st["reason"], st["reason"]
            assert health(c)["last_fault"] is not None
        finally:
            for pid in stopped:
                with contextlib.suppress(ProcessLookupError):
                    os.kill(pid, signal.SIGCONT)
            resume_all(s)
        wait_until(lambda: len(ready_pids(c)) == 1, 240, "the cluster to heal")
        r = c.post("/api/runs", json={**RUN, "seed": 6}, params={"background": True})
        st = wait_until(lambda: (x := c.get(r.headers["location"]).json())["status"] in TERMINAL and x, 180, "a job")
        assert st["status"] == "done", st
    print(f"\nno worker could start: the job failed {took:.1f} s after it was submitted (deadline {limit:g} s)")
