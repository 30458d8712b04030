"""The job manager's records: a job from submission to its result, and the manager's view of a worker."""

from __future__ import annotations

import asyncio
import datetime as _dt
import time
from dataclasses import dataclass, field
from typing import Any

from distributed import Future

from csfilter.params import RunConfig
from csfilter.scenario import Trajectory

from .cost import Estimate

__all__ = ["STATUSES", "TERMINAL", "Job"]

STATUSES = ("queued", "running", "done", "failed", "cancelled", "expired")
TERMINAL = frozenset({"done", "failed", "cancelled", "expired"})


def _iso(t: float | None) -> str | None:
    if t is None:
        return None
    return _dt.datetime.fromtimestamp(t, _dt.UTC).isoformat(timespec="milliseconds").replace("+00:00", "Z")


@dataclass(eq=False)
class Job:
    """One run, from submission to its result (mutable; guarded by the manager's lock)."""

    id: str
    seq: int
    config: RunConfig
    estimate: Estimate
    source: str
    priority: bool  # the small-run lane
    trajectory: Trajectory | None = None
    owner: str | None = None  # the SHA-256 of its owner token (app.api.owner): who may cancel it
    status: str = "queued"
    created: float = field(default_factory=time.time)
    started: float | None = None
    finished: float | None = None
    progress: float = 0.0
    reason: str | None = None
    result_json: bytes | None = None
    result_csv: bytes | None = None
    csv_pending: bool = False  # done, and the worker is still writing the CSV (it follows the JSON)
    csv_error: str | None = None
    result_bytes: int = 0
    cancel_requested: bool = False
    future: Future[Any] | None = None  # the JSON of the result (the run's last step)
    csv_future: Future[Any] | None = None
    early_csv: tuple[bytes | None, str | None] | None = None  # a CSV that arrived before the JSON
    worker: str | None = None
    attempts: int = 0
    lost: int = 0  # times the cluster dropped its task (a scheduler lost or restarted): it was sent again
    notes: list[str] = field(default_factory=list)
    warning: str | None = None
    queued_since: float = field(default_factory=time.monotonic)  # when it last started waiting for a worker
    waiters: list[asyncio.Future[None]] = field(default_factory=list)
    csv_waiters: list[asyncio.Future[None]] = field(default_factory=list)
    _t_start: float = 0.0  # monotonic, when the current attempt started

    @property
    def terminal(self) -> bool:
        return self.status in TERMINAL

    @property
    def lane(self) -> str:
        return "small" if self.priority else "batch"

    def drop_result(self, reason: str) -> None:
        self.result_json = self.result_csv = None
        self.result_bytes = 0
        self.status = "expired"
        self.reason = reason


@dataclass
class _WorkerView:
    address: str
    name: str
    nthreads: int
    lane: str
    last_seen: float
    processing: int = 0
    ready: bool = False
    pid: int | None = None
