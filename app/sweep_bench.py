"""``csfilter sweep --bench``: what the job system costs and how it scales, measured.

Three sweeps through the same path as ``csfilter sweep`` (each cell a task on a fresh embedded
``LocalCluster``, results gathered as they finish, no cache):

1. per-task overhead: ``--cells`` near-empty cells (1 step, 1 particle) on 1 worker; the wall
   time per cell minus the time the cell itself took inside the worker;
2. ``--cells`` cells of ≥ 50 ms (NIPF, rigid model, 4 trials × 200 particles × 4000 steps; the
   seed is swept so no two cells are the same) on 1 worker, then on 2 workers: cells/s,
   particle-steps/s, and the scaling efficiency (cells/s on 2) / (2 × cells/s on 1).

Targets: efficiency ≥ 0.8 at 2 workers for cells of ≥ 50 ms, per-task overhead ≤ 5 ms. The cluster's
start-up is not timed (it is paid once per command). On a machine whose cores are shared with
other processes, the 2-worker figure is bounded by the cores actually free: the load average is
printed with the results.

Then the REST server as ``csfilter serve`` runs it (embedded cluster, default settings) on a free
loopback port: while a long batch job keeps the batch worker busy, 8 clients each post 10 small
runs one after another (2 filters × 2 models × 3 trials × 300 steps, answered synchronously);
the latency of each (p50, p99, max) is printed, then the latency of cancelling running batch jobs
(DELETE until the job has stopped).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from typing import Any

from csfilter import sweep as S

__all__ = ["main", "measure"]

TINY = {"filters": ["nipf"], "models": ["rigid"], "trials": 1, "kalman": False, "params": {"steps": 1, "particles": 1}}
CELL = {
    "filters": ["nipf"],
    "models": ["rigid"],
    "trials": 4,
    "kalman": False,
    "params": {"steps": 4000, "particles": 200},
}


def _grid(base: dict[str, Any], cells: int) -> S.Grid:
    return S.parse_grid(
        {"name": "bench", "base": base, "grid": {"seed": {"lin": [0, cells - 1], "num": cells}}},
        max_cells=max(cells, 1),
    )


def measure(grid: S.Grid, workers: int) -> dict[str, Any]:
    """Run ``grid`` on a fresh embedded cluster of ``workers`` single-threaded workers."""
    from .jobs.cluster import start
    from .jobs.sweeps import dask_executor

    cluster = start(None, workers=workers, threads=1, dashboard=None)
    try:
        t0 = time.perf_counter()
        out = S.run_cells(grid.cells, execute=dask_executor(cluster.client))
        wall = time.perf_counter() - t0
    finally:
        cluster.close()
    if out.errors:
        raise RuntimeError(f"{len(out.errors)} cells failed: {next(iter(out.errors.values()))}")
    recs = [r for r in out.records if r is not None]
    inside = sum(float(r["cell_s"]) for r in recs)
    n = len(recs)
    return {
        "workers": workers,
        "cells": n,
        "wall_s": wall,
        "cells_per_s": n / wall,
        "particle_steps_per_s": sum(float(r["particle_steps"]) for r in recs) / wall,
        "cell_ms": 1e3 * inside / n,
        "overhead_ms": 1e3 * (wall * workers - inside) / n,
    }


def main(args: argparse.Namespace) -> int:
    from csfilter.cli import compile_kernels

    cells = max(10, int(args.cells))
    compile_kernels()  # once, with a progress line on a first start; the workers then load them
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    from .settings import usable_cpus

    print(
        f"csfilter sweep --bench: {cells} cells per sweep; {usable_cpus()} usable CPUs, load average {load:.2f} before",
        flush=True,
    )
    tiny = measure(_grid(TINY, cells), 1)
    print(
        f"  overhead: {cells} near-empty cells on 1 worker: {tiny['cells_per_s']:.0f} cells/s, "
        f"{tiny['overhead_ms']:.2f} ms per task (the cell itself {tiny['cell_ms']:.2f} ms)",
        flush=True,
    )
    one = measure(_grid(CELL, cells), 1)
    print(
        f"  1 worker : {one['cells_per_s']:.2f} cells/s, {one['particle_steps_per_s']:.3g} particle-steps/s "
        f"(cells of {one['cell_ms']:.1f} ms, {one['overhead_ms']:.2f} ms per task besides)",
        flush=True,
    )
    two = measure(_grid(CELL, cells), 2)
    print(
        f"  2 workers: {two['cells_per_s']:.2f} cells/s, {two['particle_steps_per_s']:.3g} particle-steps/s "
        f"(cells of {two['cell_ms']:.1f} ms, {two['overhead_ms']:.2f} ms per task besides)",
        flush=True,
    )
    eff = two["cells_per_s"] / (2 * one["cells_per_s"])
    load_after = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    eff_ok = eff >= 0.8  # (cells smaller than 50 ms only make the target harder)
    ovh_ok = tiny["overhead_ms"] <= 5.0
    print(
        f"scaling efficiency at 2 workers: {eff:.2f} with cells of {one['cell_ms']:.0f} ms (target ≥ 0.8 for "
        f"cells ≥ 50 ms): {'met' if eff_ok else 'missed'}"
    )
    print(f"per-task overhead: {tiny['overhead_ms']:.2f} ms (target ≤ 5 ms): {'met' if ovh_ok else 'missed'}")
    print(f"load average {load:.2f} before, {load_after:.2f} after (other processes share these cores)")
    rest = rest_latency()
    print(
        f"REST, 8 clients × 10 small runs while a batch job runs: p50 {rest['p50_s']:.3f} s, p99 "
        f"{rest['p99_s']:.3f} s, max {rest['max_s']:.3f} s ({rest['answered_200']} of {rest['runs']} answered 200)"
    )
    print(
        f"REST cancel of a running job (DELETE until stopped): median {rest['cancel_median_s']:.3f} s, "
        f"max {rest['cancel_max_s']:.3f} s over {len(rest['cancel_s'])}"
    )
    if args.json is not None:
        doc = {
            "cells": cells,
            "overhead": tiny,
            "one_worker": one,
            "two_workers": two,
            "efficiency": eff,
            "targets": {"efficiency": {"target": 0.8, "met": eff_ok}, "overhead_ms": {"target": 5.0, "met": ovh_ok}},
            "rest": rest,
            "load_average": [load, load_after],
        }
        args.json.write_text(json.dumps(doc, indent=1))
        print(f"wrote {args.json}", file=sys.stderr)
    return 0


SMALL = {"filters": ["nipf", "sir"], "models": ["rigid", "compliant"], "trials": 3, "params": {"steps": 300}}
LONG = {"trials": 20, "params": {"steps": 50_000}, "traces": "none"}


def rest_latency(clients: int = 8, runs: int = 10, cancels: int = 5) -> dict[str, Any]:
    """Small-run latency under load and cancel latency, against the app served on loopback."""
    import socket
    import statistics
    import threading

    import httpx
    import uvicorn

    from .main import create_app

    sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM, socket.IPPROTO_TCP)
    sock.bind(("127.0.0.1", 0))
    url = f"http://127.0.0.1:{sock.getsockname()[1]}"
    server = uvicorn.Server(uvicorn.Config(create_app(), log_level="warning", lifespan="on"))
    th = threading.Thread(target=server.run, kwargs={"sockets": [sock]}, daemon=True)
    th.start()
    lat: list[float] = []
    codes: list[int] = []
    cancel: list[float] = []
    try:
        with httpx.Client(base_url=url, timeout=120) as c:
            deadline = time.monotonic() + 180
            while True:
                try:
                    w = c.get("/api/runs").json()["workers"]
                    if w["idle"] == w["total"] > 0:
                        break
                except httpx.TransportError:
                    pass
                if time.monotonic() > deadline:
                    raise RuntimeError("the server's workers did not start")
                time.sleep(0.2)
            long_id = c.post("/api/runs", json={**LONG, "seed": 1}).json()["id"]
            while c.get(f"/api/runs/{long_id}").json()["status"] != "running":
                time.sleep(0.05)

            def client(k: int) -> None:
                with httpx.Client(base_url=url, timeout=120) as cc:
                    for i in range(runs):
                        t0 = time.perf_counter()
                        r = cc.post("/api/runs", json={**SMALL, "seed": 100 * k + i})
                        lat.append(time.perf_counter() - t0)
                        codes.append(r.status_code)

            threads = [threading.Thread(target=client, args=(k,)) for k in range(clients)]
            for t in threads:
                t.start()
            for t in threads:
                t.join(600)
            c.delete(f"/api/runs/{long_id}")
            for i in range(cancels):
                run_id = c.post("/api/runs", json={**LONG, "seed": 10 + i}).json()["id"]
                while c.get(f"/api/runs/{run_id}").json()["progress"] <= 0:
                    time.sleep(0.05)
                t0 = time.perf_counter()
                c.delete(f"/api/runs/{run_id}")
                cancel.append(time.perf_counter() - t0)
    finally:
        server.should_exit = True
        th.join(60)
    q = sorted(lat)
    return {
        "runs": len(lat),
        "answered_200": codes.count(200),
        "p50_s": statistics.median(q),
        "p99_s": q[min(len(q) - 1, round(0.99 * (len(q) - 1)))],
        "max_s": q[-1],
        "latencies_s": lat,
        "cancel_s": cancel,
        "cancel_median_s": statistics.median(cancel),
        "cancel_max_s": max(cancel),
    }
