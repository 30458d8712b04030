"""The embedded default: what ``csfilter serve`` and ``csfilter sweep`` start when no scheduler is
given — a LocalCluster of worker processes — checked with real processes.

- ``csfilter sweep`` on the embedded cluster equals the same sweep run in this process; SIGTERM
  mid-sweep stops it with no process left behind and only whole cache entries; the same command
  then resumes and computes only what was missing;
- ``csfilter serve`` prints Dask's dashboard link (it answers) and leaves no process after SIGTERM;
- a SIGSTOPped worker of the embedded cluster is found by Dask's heartbeats (the user's
  ``worker-ttl`` from the Dask configuration is honoured) and a fresh worker finishes the job;
- live exports go through the job system (its limits; each a run readable by its id), on the
  session's uploaded log when it runs on one;
- the small-run lane is refused only when that lane's own queue is full.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import httpx
import psutil
import pytest
from conftest_web import free_port
from dask_util import children_alive, wait_until
from server_util import OWNER, LiveServer, poll, wait_for_workers

import csfilter
from csfilter import sweep as S
from csfilter.cli import main as cli_main
from csfilter.params import RunConfig

pytestmark = pytest.mark.server

EXE = str(Path(sys.executable).with_name("csfilter"))
GRID = {
    "name": "embedded",
    "base": {
        "filters": ["nipf"],
        "models": ["rigid"],
        "trials": 2,
        "kalman": False,
        "params": {"steps": 6000, "particles": 150},
    },  # cells of ~0.2 s
    "grid": {"input_noise": [0.5, 2.0], "seed": {"lin": [0, 5], "num": 6}},
}


def strip(rec: dict[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in rec.items() if k not in ("elapsed_s", "cell_s")}


def test_embedded_sweep_resumes_after_sigterm_and_leaves_no_process(tmp_path: Path) -> None:
    grid = S.parse_grid(GRID)
    (tmp_path / "grid.json").write_text(json.dumps(GRID))
    out = tmp_path / "out"
    argv = [EXE, "sweep", str(tmp_path / "grid.json"), "--out", str(out), "--workers", "2", "-q", "--no-figures"]
    proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    cache = S.CellCache(out)
    try:
        wait_until(lambda: len(cache.keys()) >= 3 or proc.poll() is not None, 120, "the first cells")
        assert proc.poll() is None, "the sweep finished before it could be interrupted"
        kids = [c.pid for c in psutil.Process(proc.pid).children(recursive=True)]
        assert len(kids) >= 2  # the two worker processes (and multiprocessing's helper)
        proc.send_signal(signal.SIGTERM)
        _, stderr = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 128 + signal.SIGTERM, stderr
    assert "Traceback" not in stderr, stderr
    wait_until(lambda: not children_alive(kids), 20, "the worker processes to exit")
    kept = cache.keys()
    assert 3 <= len(kept) < len(grid.cells)
    assert all(cache.get(c) is not None for c in grid.cells if c.key in kept)  # only whole entries
    assert not [p for p in cache.dir.iterdir() if p.suffix != ".json"]
    done = subprocess.run(argv, capture_output=True, text=True, timeout=240)
    assert done.returncode == 0, done.stderr
    assert f"{len(grid.cells) - len(kept)} computed, {len(kept)} from the cache, 0 failed" in done.stdout
    local = S.run_cells(grid.cells)  # the reference: the same cells in this process, no Dask
    got = [cache.get(c) for c in grid.cells]
    assert [strip(r) for r in got if r is not None] == [strip(r) for r in local.records if r is not None]
    assert (out / "table.csv").read_text() == S.write_csv(S.table(grid, local.records), S.table_columns(grid))


def test_serve_prints_the_dask_dashboard_and_leaves_no_process_after_sigterm() -> None:
    port = free_port()
    env = dict(os.environ, CSFILTER_WORKERS="1", PYTHONUNBUFFERED="1", CSFILTER_DASK_DASHBOARD="127.0.0.1:0")
    proc = subprocess.Popen(
        [EXE, "serve", "--port", str(port)], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env
    )
    lines: list[str] = []
    reader = threading.Thread(target=lambda: lines.extend(iter(proc.stdout.readline, "")), daemon=True)  # type: ignore[union-attr]
    reader.start()
    try:
        link_line = wait_until(
            lambda: next((ln for ln in lines if "Dask dashboard" in ln), None), 90, "the dashboard line"
        )
        link = link_line.split("Dask dashboard: ")[1].strip()
        assert link.startswith("http://127.0.0.1:") and link.endswith("/status"), link_line
        assert httpx.get(link, timeout=10).status_code == 200
        with httpx.Client(base_url=f"http://127.0.0.1:{port}", headers=OWNER, timeout=30) as c:
            wait_for_workers(c, 90)
            info = c.get("/api/runs").json()
            assert info["cluster"]["kind"] == "embedded" and info["workers"]["total"] == 2  # one + the small lane
        kids = [k.pid for k in psutil.Process(proc.pid).children(recursive=True)]
        assert len(kids) >= 2
        proc.send_signal(signal.SIGTERM)
        proc.wait(30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    reader.join(5)
    proc.stdout.close()  # type: ignore[union-attr]
    assert proc.returncode in (0, -signal.SIGTERM), "".join(lines)
    wait_until(lambda: not children_alive(kids), 20, f"no process left: {children_alive(kids)}")
    assert "Traceback" not in "".join(lines)


@pytest.mark.timed
def test_a_stopped_embedded_worker_is_replaced_and_the_job_finishes() -> None:
    env = {"CSFILTER_WORKERS": "1", "DASK_DISTRIBUTED__SCHEDULER__WORKER_TTL": "2s"}  # the user's Dask config
    cfg = {
        "filters": ["nipf", "fspf"],
        "models": ["rigid"],
        "trials": 20,
        "seed": 8,
        "params": {"steps": 4000},
        "traces": "none",
    }
    with LiveServer(env=env) as s, httpx.Client(base_url=s.url, headers=OWNER, timeout=60) as c:
        wait_for_workers(c, 90)
        assert c.get("/api/runs").json()["cluster"]["worker_ttl"] == "2s"  # not csfilter's own default (5 s)
        r = c.post("/api/runs", json=cfg)
        url = r.headers["location"]
        st = poll(c, url, {"running"}, timeout=30)[-1]
        victim = next(w["pid"] for w in c.get("/api/runs").json()["workers"]["list"] if w["address"] == st["worker"])
        assert victim and psutil.Process(victim).ppid() == s.process.pid  # a worker process of this server
        os.kill(victim, signal.SIGSTOP)
        t0 = time.monotonic()
        try:
            wait_until(lambda: any("heartbeat" in n for n in c.get(url).json()["notes"]), 20, "the heartbeat verdict")
            found = time.monotonic() - t0
            done = poll(c, url, {"done", "failed", "cancelled"}, timeout=90)[-1]
        finally:
            if psutil.pid_exists(victim):
                os.kill(victim, signal.SIGCONT)
        # the watchdog looks at a worker silent for 2 s and acts at once on a stopped one (the user's 2 s
        # worker-ttl may come first); 12 s leaves room for a loaded machine's late heartbeats and polls
        assert found < 12.0, f"found after {found:.1f} s"
        assert done["status"] == "done" and done["attempts"] == 2, done
        ref = json.loads(json.dumps(csfilter.run(RunConfig.from_dict(cfg)).to_json()))
        assert strip(c.get(url + "/result").json()) == strip(ref)
        wait_for_workers(c, 60)
        workers = c.get("/api/runs").json()["workers"]
        assert workers["total"] == 2 and victim not in [w["pid"] for w in workers["list"]]
        assert workers["restarts"] >= 1


def test_exports_and_lanes_go_through_the_job_system(tmp_path: Path) -> None:
    env = {
        "CSFILTER_WORKERS": "1",
        "CSFILTER_MAX_QUEUED": "1",
        "CSFILTER_SYNC_WORK": "3e8",
        # A small run must be answered within it, a long one must outlast it: 1.5 s sits between the
        # 100-step run (0.28 s through the cluster at load 8; 0.3 s failed a rehearsal) and the long
        # ones (400,000 steps: 7.8 s on one idle thread)
        "CSFILTER_SYNC_TIMEOUT_S": "1.5",
        "CSFILTER_MAX_PARTICLE_STATES": "500",
    }
    from websockets.sync.client import connect

    with LiveServer(env=env) as s, httpx.Client(base_url=s.url, headers=OWNER, timeout=60) as c:
        wait_for_workers(c, 90)
        with connect(s.url.replace("http", "ws") + "/api/live/ws", open_timeout=10, max_size=64 << 20) as ws:
            hello = next(m for m in (json.loads(ws.recv(timeout=10)) for _ in range(20)) if m["type"] == "hello")
            sid = hello["session"]
            live = {"X-Owner-Token": hello["control_token"]}  # the session's routes need its control token
            base = f"/api/live/sessions/{sid}"
            # the default page runs 5 filters × 150 particles = 750 states, over this server's limit of 500
            r = c.get(base + "/result.json", headers=live)
            assert r.status_code == 422 and "CSFILTER_MAX_PARTICLE_STATES" in r.text, r.text
            ws.send(json.dumps({"type": "config", "config": {"filters": ["nipf"], "models": ["rigid"], "seed": 3}}))
            wait_until(
                lambda: c.get(base + "/config", headers=live).json()["filters"] == ["nipf"], 10, "the new config"
            )
            r = c.get(base + "/result.json", headers=live)
            assert r.status_code == 200 and "attachment" in r.headers["content-disposition"], r.text
            run_id = r.headers["x-run-id"]
            cfg = c.get(base + "/config", headers=live).json()
            assert (
                r.json()["per_trial"]
                == json.loads(json.dumps(csfilter.run(RunConfig.from_dict(cfg)).to_json()))["per_trial"]
            )
            listed = c.get(f"/api/runs/{run_id}").json()  # the export is a run: readable by its id
            assert listed["source"] == f"live session {sid} export" and listed["status"] == "done"
            csv = c.get(base + "/result.csv", headers=live)
            assert csv.status_code == 200 and csv.text.startswith("time,")
            # a session running on an uploaded log exports the run on that log: what csfilter run --log writes
            log = tmp_path / "robot.csv"
            tr = csfilter.simulate(csfilter.Params(steps=300), trials=1, seed=5)
            log.write_text(
                "time,position,force\n"
                + "".join(
                    f"{float(tr.time[i])!r},{float(tr.obs[0, i])!r},{float(tr.reading[0, i])!r}\n" for i in range(301)
                )
            )
            r = c.post(
                base + "/log?name=robot.csv", content=log.read_bytes(), headers={"content-type": "text/csv", **live}
            )
            assert r.status_code == 200, r.text
            wait_until(lambda: c.get(base, headers=live).json()["log"], 10, "the session to run on the log")
            (tmp_path / "cfg.json").write_text(json.dumps(c.get(base + "/config", headers=live).json()))
            assert (
                cli_main(
                    [
                        "run",
                        str(tmp_path / "cfg.json"),
                        "--log",
                        str(log),
                        "--out",
                        str(tmp_path / "cli.json"),
                        "--quiet",
                    ]
                )
                == 0
            )
            cli = json.loads((tmp_path / "cli.json").read_text())
            r = c.get(base + "/result.json", headers=live)
            assert r.status_code == 200, r.text
            doc = r.json()
            assert doc["scenario"]["source"] == cli["scenario"]["source"] == "log: robot.csv"
            assert doc["config"] == cli["config"] and doc["config"]["params"]["steps"] == 300
            assert doc["per_trial"] == cli["per_trial"] and doc["traces"]["single"] == cli["traces"]["single"]
            listed = c.get(f"/api/runs/{r.headers['x-run-id']}").json()
            assert listed["source"] == f"live session {sid} export (log: robot.csv)"
        # lanes: a long batch runs, one more waits (the batch queue of 1 is full) …
        long = {
            "filters": ["nipf"],
            "models": ["rigid"],
            "trials": 3,
            "params": {"steps": 400_000, "particles": 100},
            "traces": "none",
        }  # 1.2e8: ~8 s; "small" here (CSFILTER_SYNC_WORK 3e8) unless background
        ids: list[str] = []
        small_ids: list[str] = []
        try:
            for seed in (1, 2):
                r = c.post("/api/runs", json={**long, "seed": seed}, params={"background": True})
                assert r.status_code == 202, r.text
                ids.append(r.json()["id"])
                if seed == 1:
                    poll(c, f"/api/runs/{ids[0]}", {"running"}, timeout=30)
            r = c.post("/api/runs", json={**long, "seed": 3}, params={"background": True})
            assert r.status_code == 429 and "batch-run queue is full" in r.json()["detail"], r.text
            # … yet a small run is answered: its lane is not full
            r = c.post("/api/runs", json={"filters": ["nipf"], "models": ["rigid"], "params": {"steps": 100}})
            assert r.status_code == 200, r.text
            # fill the small lane: one small run on its worker, one waiting (the small queue of 1)
            for seed in (4, 5):
                r = c.post("/api/runs", json={**long, "seed": seed})  # answers 202 after the 1.5 s sync timeout
                assert r.status_code == 202, r.text
                small_ids.append(r.json()["id"])
                if seed == 4:
                    poll(c, f"/api/runs/{small_ids[0]}", {"running"}, timeout=30)
            wait_until(
                lambda: c.get(f"/api/runs/{small_ids[1]}").json()["status"] == "queued", 10, "a queued small run"
            )
            r = c.post("/api/runs", json={**long, "seed": 6})
            assert r.status_code == 429 and "small-run queue is full" in r.json()["detail"], r.text
        finally:
            for run_id in ids + small_ids:
                c.delete(f"/api/runs/{run_id}")
