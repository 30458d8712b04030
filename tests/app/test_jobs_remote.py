"""The job system on an existing Dask cluster: a real ``dask scheduler`` and two ``dask worker``
processes on 127.0.0.1 (worker-ttl 2 s), as a user who outgrew one machine starts them.

- a sweep on the cluster equals the same sweep run locally, cell for cell;
- ``csfilter run --scheduler`` writes the same result as ``csfilter run``;
- REST on the cluster (``CSFILTER_SCHEDULER``): a small run equals the library, a long one is
  cancelled promptly;
- a SIGSTOPped worker is found by Dask's heartbeats, the job is run again elsewhere and ends with
  the right result, and a fresh worker takes the stopped one's place;
- a worker killed by PID mid-sweep: the sweep completes, identical, nothing lost or duplicated.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import psutil
import pytest
from dask_util import DaskCluster, wait_until
from server_util import OWNER, LiveServer, poll

import csfilter
from csfilter import sweep as S
from csfilter.cli import main as cli_main
from csfilter.params import RunConfig

pytestmark = pytest.mark.server

EXE = str(Path(sys.executable).with_name("csfilter"))
GRID = {
    "name": "remote",
    "base": {
        "filters": ["nipf", "fspf"],
        "models": ["rigid"],
        "trials": 2,
        "kalman": False,
        "preset": "physical-like",
        "params": {"steps": 150, "particles": 60},
    },
    "grid": {"input_noise": [0.5, 2.0], "ft_bias": {"lin": [0, 2], "num": 3}, "seed": [0, 1]},
}


@pytest.fixture(scope="module")
def cluster() -> Iterator[DaskCluster]:
    with DaskCluster(workers=2, ttl="2s") as c:
        yield c


def strip(rec: dict[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in rec.items() if k not in ("elapsed_s", "cell_s")}


def sweep_cli(grid: dict[str, Any], out: Path, *args: str, timeout: float = 240) -> subprocess.CompletedProcess[str]:
    out.mkdir(parents=True, exist_ok=True)
    (out.parent / f"{out.name}.json").write_text(json.dumps(grid))
    return subprocess.run(
        [EXE, "sweep", str(out.parent / f"{out.name}.json"), "--out", str(out), "-q", *args],
        capture_output=True,
        text=True,
        timeout=timeout,
    )


def records(out: Path, grid: S.Grid) -> list[dict[str, Any]]:
    cache = S.CellCache(out)
    recs = [cache.get(c) for c in grid.cells]
    assert all(r is not None for r in recs)
    return [strip(r) for r in recs if r is not None]


def test_a_sweep_on_the_cluster_equals_the_same_sweep_run_locally(cluster: DaskCluster, tmp_path: Path) -> None:
    grid = S.parse_grid(GRID)
    remote = sweep_cli(GRID, tmp_path / "remote", "--scheduler", cluster.address, "--no-figures")
    assert remote.returncode == 0, remote.stderr + cluster.log()[-3000:]
    assert "12 computed" in remote.stdout
    local = S.run_cells(grid.cells)  # in this process, no Dask
    assert records(tmp_path / "remote", grid) == [strip(r) for r in local.records if r is not None]
    want = S.write_csv(S.table(grid, local.records), S.table_columns(grid))
    assert (tmp_path / "remote" / "table.csv").read_text() == want


def test_csfilter_run_on_the_cluster_writes_the_same_result(cluster: DaskCluster, tmp_path: Path) -> None:
    cfg = {
        "filters": ["sir", "nipf"],
        "models": ["rigid", "compliant"],
        "trials": 3,
        "seed": 9,
        "params": {"steps": 300},
    }
    (tmp_path / "c.json").write_text(json.dumps(cfg))
    p = subprocess.run(
        [EXE, "run", "c.json", "--out", "remote.json", "--csv", "remote.csv", "-q", "--scheduler", cluster.address],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=180,
    )
    assert p.returncode == 0, p.stderr
    assert (
        cli_main(
            [
                "run",
                str(tmp_path / "c.json"),
                "--out",
                str(tmp_path / "local.json"),
                "--csv",
                str(tmp_path / "local.csv"),
                "-q",
            ]
        )
        == 0
    )  # the same command, in this process
    out = {
        name: (json.loads((tmp_path / f"{name}.json").read_text()), (tmp_path / f"{name}.csv").read_text())
        for name in ("local", "remote")
    }
    assert strip(out["remote"][0]) == strip(out["local"][0]) and out["remote"][1] == out["local"][1]


@pytest.fixture(scope="module")
def server(cluster: DaskCluster) -> Iterator[LiveServer]:
    with LiveServer(env={"CSFILTER_SCHEDULER": cluster.address}) as s:
        yield s


def test_rest_runs_on_the_cluster_and_a_long_one_is_cancelled_promptly(
    server: LiveServer, cluster: DaskCluster
) -> None:
    with httpx.Client(base_url=server.url, headers=OWNER, timeout=60) as c:
        info = c.get("/api/runs").json()
        assert info["cluster"]["kind"] == "remote" and info["cluster"]["scheduler"] == cluster.address
        assert info["workers"]["total"] == 2 and info["workers"]["small_lane"] == 0  # no lanes on this cluster
        small = {"filters": ["nipf", "sir"], "models": ["rigid"], "trials": 3, "seed": 2, "params": {"steps": 200}}
        r = c.post("/api/runs", json=small)
        assert r.status_code == 200, r.text
        ref = json.loads(json.dumps(csfilter.run(RunConfig.from_dict(small)).to_json()))
        assert strip(r.json()) == strip(ref)
        r = c.post("/api/runs", json={"trials": 20, "params": {"steps": 50_000}, "traces": "none"})
        assert r.status_code == 202, r.text
        url = r.headers["location"]
        poll(c, url, {"running"}, timeout=30)
        wait_until(lambda: c.get(url).json()["progress"] > 0, 30, "progress from the remote worker")
        t0 = time.perf_counter()
        d = c.delete(url)
        took = time.perf_counter() - t0
        assert d.status_code == 200 and d.json()["status"] == "cancelled", d.text
        assert d.json()["reason"].startswith("cancelled at step"), d.json()  # the engine stopped, not a kill
        # the engine stopped at a block (the reason says so): cooperatively, not by a kill after the
        # grace; how long it took is printed (the timed tests measure the cancel's latency)
        print(f"\ncancel on a remote cluster: {took:.3f} s")
        wait_until(
            lambda: all(w["tasks"] == 0 for w in c.get("/api/runs").json()["workers"]["list"]),
            10,
            "the cancelled task to leave its worker",
        )


def test_a_stopped_worker_is_found_by_heartbeat_and_its_job_runs_again(
    server: LiveServer, cluster: DaskCluster
) -> None:
    cfg = {
        "filters": ["nipf", "fspf"],
        "models": ["rigid"],
        "trials": 20,
        "seed": 4,
        "params": {"steps": 5000},
        "traces": "none",
    }
    with httpx.Client(base_url=server.url, headers=OWNER, timeout=60) as c:
        r = c.post("/api/runs", json=cfg)
        assert r.status_code == 202, r.text
        url = r.headers["location"]
        st = poll(c, url, {"running"}, timeout=30)[-1]
        pids = cluster.worker_pids()
        victim = pids[st["worker"]]
        os.kill(victim, signal.SIGSTOP)
        t0 = time.monotonic()
        try:
            warned = wait_until(lambda: (s := c.get(url).json())["warning"] and s, 10, "the no-heartbeat warning")
            t_warn = time.monotonic() - t0
            wait_until(
                lambda: any("heartbeat" in n for n in c.get(url).json()["notes"]),
                20,
                "the scheduler's worker-ttl verdict",
            )
            t_ttl = time.monotonic() - t0
            done = poll(c, url, {"done", "failed", "cancelled"}, timeout=60)[-1]
        finally:
            if psutil.pid_exists(victim):
                os.kill(victim, signal.SIGCONT)
        assert "no heartbeat" in warned["warning"]
        # Dask: the scheduler acts after max(worker-ttl, 10 heartbeats = 5 s), checking every worker-ttl
        # (2 s); the waits above bound it, and the time is printed
        assert any("attempt 2 started" in n for n in done["notes"]), done["notes"]
        assert done["status"] == "done" and done["attempts"] == 2, done
        ref = json.loads(json.dumps(csfilter.run(RunConfig.from_dict(cfg)).to_json()))
        assert strip(c.get(url + "/result").json()) == strip(ref)
        # the nanny killed the stopped process and started a fresh worker in its place
        wait_until(
            lambda: not psutil.pid_exists(victim) or psutil.Process(victim).status() == psutil.STATUS_ZOMBIE,
            20,
            "the stopped worker process to be killed",
        )
        cluster.wait_workers(2)
        wait_until(
            lambda: sum(w["ready"] for w in c.get("/api/runs").json()["workers"]["list"]) == 2,
            30,
            "two ready workers again",
        )
        print(f"SIGSTOP: warning after {t_warn:.1f} s, scheduler's verdict after {t_ttl:.1f} s")


def test_a_worker_killed_mid_sweep_loses_and_duplicates_nothing(cluster: DaskCluster, tmp_path: Path) -> None:
    grid_doc = {
        "name": "kill",
        "base": {
            "filters": ["nipf"],
            "models": ["rigid"],
            "trials": 2,
            "kalman": False,
            "params": {"steps": 2000, "particles": 150},
        },
        "grid": {"input_noise": [0.5, 1.0, 2.0, 4.0], "seed": {"lin": [0, 9], "num": 10}},
    }
    grid = S.parse_grid(grid_doc)
    out = tmp_path / "kill"
    out.mkdir()
    (tmp_path / "kill.json").write_text(json.dumps(grid_doc))
    proc = subprocess.Popen(
        [
            EXE,
            "sweep",
            str(tmp_path / "kill.json"),
            "--out",
            str(out),
            "-q",
            "--no-figures",
            "--scheduler",
            cluster.address,
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        cache = S.CellCache(out)
        wait_until(lambda: len(cache.keys()) >= 4 or proc.poll() is not None, 120, "the first cells")
        assert proc.poll() is None, "the sweep ended before a worker could be killed"
        pids = cluster.worker_pids()
        os.kill(next(iter(pids.values())), signal.SIGKILL)
        stdout, stderr = proc.communicate(timeout=240)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0, stderr + cluster.log()[-3000:]
    assert f"{len(grid.cells)} cells: " in stdout and "0 failed" in stdout
    files = sorted(p.name for p in (out / "cells").iterdir())
    assert files == sorted(f"{c.key}.json" for c in grid.cells)  # every cell once; no temporary file left
    local = S.run_cells(grid.cells)
    assert records(out, grid) == [strip(r) for r in local.records if r is not None]
    cluster.wait_workers(2)  # the nanny replaced the killed worker
