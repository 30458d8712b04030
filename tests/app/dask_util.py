"""A real Dask cluster for tests: ``dask scheduler`` and ``dask worker`` processes on 127.0.0.1.

Started with Dask's own commands, exactly as a user would (``DaskCluster(workers=2)`` as a
context manager); the scheduler writes its address to a scheduler file. ``worker-ttl`` is short
(seconds) so that a stopped worker is found quickly. Every wait is bounded; ``close()`` kills
whatever is left, by PID.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import psutil

__all__ = ["DaskCluster", "children_alive", "wait_until"]

BIN = Path(sys.executable).parent


def wait_until(cond: Any, timeout: float, what: str, every: float = 0.1) -> Any:
    deadline = time.monotonic() + timeout
    while True:
        v = cond()
        if v:
            return v
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout} s waiting for {what}")
        time.sleep(every)


def children_alive(pids: list[int]) -> list[int]:
    """Those of ``pids`` that still run (zombies count as gone)."""
    out = []
    for pid in pids:
        try:
            if psutil.Process(pid).status() != psutil.STATUS_ZOMBIE:
                out.append(pid)
        except psutil.NoSuchProcess:
            pass
    return out


class DaskCluster:
    """``dask scheduler`` + ``workers`` × ``dask worker`` (each with its nanny), on loopback."""

    def __init__(self, workers: int = 2, ttl: str = "2s", nthreads: int = 1):
        self.n = workers
        self.ttl = ttl
        self.nthreads = nthreads
        self.dir = Path(tempfile.mkdtemp(prefix="csfilter-dask-"))
        self.procs: list[subprocess.Popen[bytes]] = []
        self.workers: list[subprocess.Popen[bytes]] = []
        self.address = ""
        self._log = self.dir / "log.txt"

    def env(self) -> dict[str, str]:
        return {
            **os.environ,
            "NUMBA_NUM_THREADS": "1",
            "DASK_DISTRIBUTED__SCHEDULER__WORKER_TTL": self.ttl,
            "PYTHONUNBUFFERED": "1",
        }

    def __enter__(self) -> DaskCluster:
        sched_file = self.dir / "scheduler.json"
        log = open(self._log, "ab")  # closed with the processes
        self._logf = log
        p = subprocess.Popen(
            [
                str(BIN / "dask"),
                "scheduler",
                "--host",
                "127.0.0.1",
                "--port",
                "0",
                "--no-dashboard",
                "--scheduler-file",
                str(sched_file),
            ],
            env=self.env(),
            stdout=log,
            stderr=subprocess.STDOUT,
            cwd=self.dir,
        )
        self.procs.append(p)
        try:
            wait_until(lambda: sched_file.exists() and sched_file.stat().st_size > 0, 60, "the scheduler file")
            self.address = json.loads(sched_file.read_text())["address"]
            for _ in range(self.n):
                self.add_worker()
            self.wait_workers(self.n)
        except BaseException:
            self.close()
            raise
        return self

    def add_worker(self) -> subprocess.Popen[bytes]:
        i = len(self.workers)
        p = subprocess.Popen(
            [
                str(BIN / "dask"),
                "worker",
                self.address,
                "--host",
                "127.0.0.1",
                "--nthreads",
                str(self.nthreads),
                "--no-dashboard",
                "--name",
                f"w{i}",
                "--local-directory",
                str(self.dir / f"w{i}"),
            ],
            env=self.env(),
            stdout=self._logf,
            stderr=subprocess.STDOUT,
            cwd=self.dir,
        )
        self.procs.append(p)
        self.workers.append(p)
        return p

    def client(self) -> Any:
        from distributed import Client

        return Client(self.address, timeout=30, set_as_default=False)

    def worker_pids(self) -> dict[str, int]:
        """Worker address → the PID of its worker process (the child of its nanny)."""
        with self.client() as c:
            return dict(c.run(os.getpid))

    def wait_workers(self, n: int, timeout: float = 90.0) -> None:
        with self.client() as c:
            c.wait_for_workers(n, timeout=timeout)

    def log(self) -> str:
        return self._log.read_text(errors="replace") if self._log.exists() else ""

    def close(self) -> None:
        for p in reversed(self.procs):
            with contextlib.suppress(ProcessLookupError, psutil.NoSuchProcess):
                for child in psutil.Process(p.pid).children(recursive=True):
                    with contextlib.suppress(psutil.NoSuchProcess):
                        child.send_signal(signal.SIGCONT)  # a worker a test stopped
                p.send_signal(signal.SIGTERM)
        for p in self.procs:
            try:
                p.wait(15)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait(5)
        with contextlib.suppress(Exception):
            self._logf.close()
        shutil.rmtree(self.dir, ignore_errors=True)

    def __exit__(self, *exc: object) -> None:
        self.close()
