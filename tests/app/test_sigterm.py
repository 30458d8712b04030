"""``csfilter sweep`` and ``csfilter serve`` exit within 5 s of SIGTERM, as real processes, keeping
every finished cell and leaving no process behind.

An interrupted command kills its embedded cluster's worker processes instead of waiting for them
(a running cell is lost either way; the finished ones are in the cache already): the old sweep took
19.8 s to exit on a loaded machine. The 5 s bound is the product's promise, not a baseline ratio:
the work after SIGTERM is a few kills and closes, whatever the load (``timed``: run again under the
CI's hog).
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import httpx
import psutil
import pytest
from conftest_web import free_port
from dask_util import children_alive, wait_until

from csfilter import sweep as S

pytestmark = [pytest.mark.server, pytest.mark.timed]

EXE = str(Path(sys.executable).with_name("csfilter"))
GRID = {
    "name": "sigterm",
    "base": {
        "filters": ["nipf"],
        "models": ["rigid"],
        "trials": 2,
        "kalman": False,
        "params": {"steps": 6000, "particles": 150},
    },
    "grid": {"seed": {"lin": [0, 39], "num": 40}},
}


def stop(proc: subprocess.Popen[str], sig: int = signal.SIGTERM, *, group: bool = False) -> tuple[float, str]:
    """Send ``sig`` to ``proc`` (to its whole process group if ``group``); the seconds until it
    exited, and its stderr."""
    t0 = time.monotonic()
    if group:
        os.killpg(proc.pid, sig)
    else:
        proc.send_signal(sig)
    try:
        _, err = proc.communicate(timeout=60)
    except subprocess.TimeoutExpired:
        if group:
            os.killpg(proc.pid, signal.SIGKILL)
        else:
            proc.kill()
        _, err = proc.communicate()
        raise AssertionError(f"still running 60 s after {signal.Signals(sig).name}") from None
    return time.monotonic() - t0, err


def _cmdline(pid: int) -> str:
    try:
        return f"{pid}: {' '.join(psutil.Process(pid).cmdline()[:4])}"
    except psutil.Error:
        return f"{pid}: gone"


def test_an_interrupted_sweep_exits_within_5_s_keeping_every_finished_cell(tmp_path: Path) -> None:
    (tmp_path / "grid.json").write_text(json.dumps(GRID))
    out = tmp_path / "out"
    argv = [EXE, "sweep", str(tmp_path / "grid.json"), "--out", str(out), "--workers", "2", "-q", "--no-figures"]
    proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    cache = S.CellCache(out)
    try:
        wait_until(lambda: len(cache.keys()) >= 2 or proc.poll() is not None, 240, "the first cells")
        assert proc.poll() is None, "the sweep finished before it could be interrupted"
        kids = [c.pid for c in psutil.Process(proc.pid).children(recursive=True)]
        before = set(cache.keys())
        took, err = stop(proc)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    print(f"\ncsfilter sweep exited {took:.2f} s after SIGTERM (load {os.getloadavg()[0]:.1f})")
    assert proc.returncode == 128 + signal.SIGTERM and "Traceback" not in err, err
    assert took < 5.0, took
    # and no process of its left: the whole shutdown within the 5 s, its children included (a helper
    # process such as multiprocessing's resource tracker ends on its own once its parent is gone,
    # a few ms later, more on a loaded machine; a worker that was not killed never would)
    deadline = time.monotonic() + max(0.0, 5.0 - took)
    while children_alive(kids) and time.monotonic() < deadline:
        time.sleep(0.05)
    left = children_alive(kids)
    assert not left, [_cmdline(p) for p in left]
    grid = S.parse_grid(GRID)
    kept = set(cache.keys())
    assert before <= kept, "every cell finished before SIGTERM is kept"
    assert all(cache.get(c) is not None for c in grid.cells if c.key in kept), "only whole cells"


def test_serve_exits_within_5_s_of_sigterm_with_a_job_running() -> None:
    port = free_port()
    env = dict(os.environ, CSFILTER_WORKERS="1", CSFILTER_DASK_DASHBOARD="none", PYTHONUNBUFFERED="1")
    proc = subprocess.Popen(
        [EXE, "serve", "--port", str(port)], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, env=env
    )
    try:
        with httpx.Client(base_url=f"http://127.0.0.1:{port}", timeout=30) as c:

            def ready() -> bool:
                try:
                    w = c.get("/api/health").json()["workers"]
                except (httpx.TransportError, ValueError, KeyError):
                    return False
                return bool(w["expected"]) and w["ready"] == w["expected"]

            wait_until(ready, 240, "the workers")
            long = {"filters": ["nipf"], "models": ["rigid"], "traces": "none", "params": {"steps": 400_000}}
            r = c.post("/api/runs", json=long, params={"background": True})
            wait_until(lambda: c.get(r.headers["location"]).json()["status"] == "running", 60, "the job to run")
        kids = [k.pid for k in psutil.Process(proc.pid).children(recursive=True)]
        took, err = stop(proc)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    print(f"\ncsfilter serve exited {took:.2f} s after SIGTERM with a job running (load {os.getloadavg()[0]:.1f})")
    assert proc.returncode in (0, -signal.SIGTERM), (proc.returncode, err[-2000:])
    assert "Traceback" not in err, err[-3000:]
    assert took < 5.0, took
    wait_until(lambda: not children_alive(kids), 5, f"no process left: {children_alive(kids)}")


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["ctrl-c", "sigterm"])
def test_serve_signalled_with_its_process_group_while_its_workers_start_exits_and_leaves_no_process(sig: int) -> None:
    """Ctrl-C in a terminal signals the whole foreground process group: the server, and the worker
    processes its embedded cluster is starting, which then die before they register. The server
    waited for them until its start timeout (300 s; measured: still running 60 s after the
    signal). Now the wait is cut short once the server stops: it exited 1.2–2.8 s after a Ctrl-C on
    an idle machine; the bound is 10 s (under the CI's hog too)."""
    port = free_port()
    env = dict(os.environ, CSFILTER_WORKERS="1", CSFILTER_DASK_DASHBOARD="none", PYTHONUNBUFFERED="1")
    proc = subprocess.Popen(
        [EXE, "serve", "--host", "127.0.0.1", "--port", str(port)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
        start_new_session=True,  # its own process group, as a terminal's foreground job has
    )
    try:
        with httpx.Client(base_url=f"http://127.0.0.1:{port}", timeout=30) as c:

            def workers_starting() -> dict[str, Any] | None:
                """The health while a worker process exists that has not registered yet."""
                spawned = any("spawn_main" in _cmdline(k.pid) for k in psutil.Process(proc.pid).children())
                try:
                    doc: dict[str, Any] = c.get("/api/health").json()
                except (httpx.TransportError, ValueError):
                    return None
                if doc.get("status") == "ok" or (spawned and doc.get("status") == "starting"):
                    return doc
                return None

            doc = wait_until(workers_starting, 240, "a worker process to start", every=0.02)
        assert doc["status"] == "starting" and doc["workers"]["registered"] == 0, (
            f"the workers registered before the test saw them start, nothing to interrupt: {doc}"
        )
        kids = [k.pid for k in psutil.Process(proc.pid).children(recursive=True)]
        took, err = stop(proc, sig, group=True)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    print(
        f"\ncsfilter serve exited {took:.2f} s after {signal.Signals(sig).name} to its group (load {os.getloadavg()[0]:.1f})"
    )
    assert proc.returncode in (0, -signal.SIGTERM), (proc.returncode, err[-2000:])
    assert took < 10.0, (took, err[-2000:])
    wait_until(lambda: not children_alive(kids), 5, f"no process left: {children_alive(kids)}")
