"""``GET /api/health``: can the server run work now, and if not, why — for an operator or a monitor.

It reports the workers (each with the watchdog's verdict: ok, slow, stopped, hung, gone), the
queues, the age of the oldest unfinished job, the faults the job system saw (the last one first
in ``last_fault``), the deadlines in force, the live dashboard's sessions and followers, and how
late the event loop runs (the delay every request meets). ``status`` is ``ok``, ``degraded``
(fewer workers than expected, one slow or being replaced, the cluster being recreated),
``starting`` or ``down`` (no worker for 30 s, the scheduler unreachable, the cluster failed to
start); ``down`` answers ``503`` so that a plain HTTP check sees it.
"""

from __future__ import annotations

import asyncio
import contextlib
import statistics
import time
from collections import deque
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from typing import Any

from fastapi import APIRouter, FastAPI, Request
from fastapi.responses import JSONResponse

__all__ = ["LoopLag", "lifespan", "router"]

router = APIRouter(tags=["health"])


class LoopLag:
    """How late the event loop runs a timer: sampled every ``period`` s, the last ``keep`` kept."""

    def __init__(self, period: float = 0.1, keep: int = 600):
        self.period = period
        self.samples: deque[float] = deque(maxlen=keep)

    async def run(self) -> None:
        loop = asyncio.get_running_loop()
        while True:
            t = loop.time()
            await asyncio.sleep(self.period)
            self.samples.append(max(0.0, loop.time() - t - self.period))

    def summary(self) -> dict[str, Any]:
        xs = sorted(self.samples)
        if not xs:
            return {"lag_ms_p50": None, "lag_ms_p99": None, "lag_ms_max": None, "window_s": 0.0}
        return {
            "lag_ms_p50": round(statistics.median(xs) * 1e3, 2),
            "lag_ms_p99": round(xs[min(len(xs) - 1, int(0.99 * len(xs)))] * 1e3, 2),
            "lag_ms_max": round(xs[-1] * 1e3, 2),
            "window_s": round(len(xs) * self.period, 1),
        }


@asynccontextmanager
async def lifespan(app: FastAPI) -> AsyncIterator[None]:
    """Measure the event loop's lag for as long as the app runs."""
    lag = LoopLag()
    app.state.loop_lag = lag
    task = asyncio.create_task(lag.run(), name="csfilter-loop-lag")
    try:
        yield
    finally:
        task.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await task


_EXAMPLE = {
    "status": "degraded",
    "workers": {
        "expected": 2,
        "registered": 2,
        "ready": 2,
        "busy": 1,
        "restarts": 1,
        "killed": 1,
        "replaced": 0,
        "no_worker_for_s": None,
        "list": [
            {
                "address": "tcp://127.0.0.1:40111",
                "name": "0",
                "lane": "batch",
                "ready": True,
                "verdict": "slow",
                "tasks": 1,
                "pid": 4242,
                "last_heartbeat_s": 6.2,
            }
        ],
    },
    "cluster": {"kind": "embedded", "scheduler": "tcp://127.0.0.1:40100", "generation": 1, "recreated": 0},
    "queue": {"queued": {"small": 0, "batch": 2}, "running": 1, "sweeps": {"queued": 0, "running": 0}},
    "oldest_job_age_s": 41.5,
    "last_fault": {
        "at": "2025-01-01T12:00:03.120Z",
        "kind": "worker-stopped",
        "message": "worker tcp://127.0.0.1:40123 sent no heartbeat for 2.4 s and its process 4200 is stopped "
        "(SIGSTOP or a debugger): it was killed and its nanny starts a fresh worker",
        "worker": "tcp://127.0.0.1:40123",
    },
    "faults": ["…"],
    "deadlines_s": {"worker_hang": 30.0, "worker_replace": 60.0, "cluster_recreate": 120.0, "no_worker_fail": 180.0},
    "event_loop": {"lag_ms_p50": 0.4, "lag_ms_p99": 3.1, "lag_ms_max": 7.9, "window_s": 60.0},
    "live": {"sessions": 3, "followers": 40},
}


@router.get(
    "/health",
    summary="Workers, queues, the oldest job's age and the last fault",
    responses={
        200: {"description": "ok or degraded.", "content": {"application/json": {"example": _EXAMPLE}}},
        503: {"description": "down: no worker can run jobs now (the body says why)."},
    },
)
def health(request: Request) -> JSONResponse:
    """The job system's view (workers and the watchdog's verdicts, queues, faults, deadlines),
    the live dashboard's load and the event loop's lag."""
    t0 = time.perf_counter()
    doc: dict[str, Any] = request.app.state.jobs.health()
    lag: LoopLag | None = getattr(request.app.state, "loop_lag", None)
    doc["event_loop"] = lag.summary() if lag is not None else None
    live = getattr(request.app.state, "live", None)
    if live is not None:
        doc["live"] = {"sessions": len(live.sessions), "followers": live.follower_count()}
    doc["answered_in_ms"] = round((time.perf_counter() - t0) * 1e3, 2)
    return JSONResponse(doc, 503 if doc["status"] == "down" else 200)
