"""The embedded cluster's processes, handled from outside Dask: killed by PID and waited for, the
scheduler's log noise about a worker killed on purpose silenced, a start given up, the machine's
load for a message (:mod:`app.jobs.cluster` uses them)."""

from __future__ import annotations

import contextlib
import logging
import os
import signal
import time
from collections.abc import Iterator
from typing import Any

import psutil  # type: ignore[import-untyped]  # a dependency of distributed

# What the scheduler logs, with a traceback, when it writes to a worker that a fast close has just
# killed on purpose ("Batched Comm Closed", CommClosedError): the expected end of that worker, not
# a fault, and a traceback in the log of a server stopping normally reads as one.
KILL_NOISE = ("distributed.batched", "distributed.comm", "distributed.core")


@contextlib.contextmanager
def quiet(names: tuple[str, ...]) -> Iterator[None]:
    """Only errors from the loggers ``names`` while the block runs; their levels restored after."""
    loggers = [logging.getLogger(n) for n in names]
    levels = [lg.level for lg in loggers]
    for lg in loggers:
        lg.setLevel(logging.ERROR)
    try:
        yield
    finally:
        for lg, level in zip(loggers, levels, strict=True):
            lg.setLevel(level)


def abandon(client: Any | None, local: Any) -> None:
    """A start given up because the server is stopping: kill the worker processes its nannies
    started, then close the client and the cluster within seconds (a nanny whose worker died
    while it started would otherwise hold the close for tens of seconds)."""
    pids = [int(pid) for nanny in list(local.workers.values()) if (pid := getattr(nanny, "pid", None))]
    with quiet(KILL_NOISE):
        kill(pids)
        if client is not None:
            with contextlib.suppress(Exception):
                client.close(timeout=1)
        with contextlib.suppress(Exception):
            local.close(timeout=1)
        kill(pids, wait=2.0)
    # Not again at exit: distributed's atexit hook closes every cluster not closed yet, with 10 s
    # more for each (measured: the server then exited 14.5 s after Ctrl-C instead of 1.7 s).
    local.shutdown_on_close = False


def kill(pids: list[int], wait: float = 0.0) -> None:
    """SIGKILL each of ``pids`` still alive; then wait up to ``wait`` s for them to be gone."""
    for pid in pids:
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.kill(pid, signal.SIGKILL)
    deadline = time.monotonic() + wait
    while wait and time.monotonic() < deadline and any(psutil.pid_exists(p) and alive(p) for p in pids):
        time.sleep(0.05)


def alive(pid: int) -> bool:
    try:
        return bool(psutil.Process(pid).status() != psutil.STATUS_ZOMBIE)
    except psutil.NoSuchProcess:
        return False


def load_text() -> str:
    try:
        one, _, _ = os.getloadavg()
    except OSError:
        return "load unknown"
    return f"load average {one:.1f} on {os.cpu_count() or 1} CPUs"
