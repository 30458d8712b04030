"""What runs on a Dask worker: its one-time preparation, a REST run, a sweep cell.

Each task runs through ``Stepper.run`` exactly as ``csfilter run`` and ``csfilter.run`` do, so the
same config and seed give identical results through every face and on every worker.

- Progress and start: ``worker.log_event("csfilter-progress", …)`` (at most 10 a second), which
  the scheduler forwards to the server's client (``Client.subscribe_topic``).
- Cancellation: a ``distributed.Event`` named after the job, set by the server and looked at by
  the engine between blocks (``Stepper.run(should_stop=...)``), at most every 50 ms.
- Results: a run is three tasks — the run (its ``RunResult`` stays in the worker's memory), then
  its JSON bytes and its CSV bytes made from it on the same worker — so the server process only
  stores and sends bytes, and a synchronous answer has its JSON before the CSV is written. A cell
  returns its record (a small dict). A cancelled task *returns* ``("cancelled", message)`` rather
  than raising: a stop that was asked for is not an error in the worker's log.
"""

from __future__ import annotations

import json
import os
import threading
import time
from typing import Any

from distributed import Event, get_worker
from distributed.diagnostics.plugin import WorkerPlugin

from csfilter.params import RunConfig
from csfilter.scenario import Trajectory

__all__ = [
    "PREPARED",
    "PROGRESS_TOPIC",
    "WORKER_TOPIC",
    "CancelFlag",
    "PrepareWorker",
    "cancel_event_name",
    "prepare_worker",
    "result_csv",
    "result_json",
    "run_cell",
    "run_job",
]

PROGRESS_TOPIC = "csfilter-progress"
WORKER_TOPIC = "csfilter-worker"
PREPARED = threading.Event()
"""Set in a worker process once :func:`prepare_worker` has run there (by the preload, or the plugin)."""


def prepare_worker() -> None:
    """Make this process ready to run jobs at full speed: make the compiled kernels ready (load the
    verified cache, or compile them under the inter-process lock when no process has yet), then
    run every kernel (serial and threaded paths) once, so the first job pays nothing. The one
    place a worker prepares itself."""
    from csfilter.kernel_cache import ensure_compiled
    from csfilter.runner import Stepper

    ensure_compiled()

    for d in (
        {"params": {"steps": 3}},
        {"params": {"steps": 2, "particles": 10_000}, "trials": 4, "traces": "none"},
        {"params": {"steps": 2, "particles": 200_000}, "filters": ["nipf"], "models": ["rigid"], "traces": "none"},
    ):
        Stepper(RunConfig.from_dict(d)).run()


class PrepareWorker(WorkerPlugin):
    """Reports each worker ready (``WORKER_TOPIC``) once it is prepared, on every worker and each
    replacement.

    Dask runs a plugin's ``setup`` inside the worker's registration, before its first heartbeat,
    so ``setup`` returns at once: a worker the preload (:mod:`app.jobs.preload`) prepared is
    reported ready now; any other is prepared on a thread of its own, and reported when done,
    while its heartbeats run."""

    name = "csfilter-prepare"

    def setup(self, worker: Any) -> None:
        if PREPARED.is_set():
            _report_ready(worker, 0.0)
            return
        threading.Thread(target=_prepare_and_report, args=(worker,), name="csfilter-prepare", daemon=True).start()


def _prepare_and_report(worker: Any) -> None:
    t0 = time.perf_counter()
    prepare_worker()
    PREPARED.set()
    _report_ready(worker, time.perf_counter() - t0)


def _report_ready(worker: Any, prepare_s: float) -> None:
    from csfilter import __version__

    worker.log_event(
        WORKER_TOPIC, {"state": "ready", "pid": os.getpid(), "version": __version__, "prepare_s": round(prepare_s, 3)}
    )


def cancel_event_name(job_id: str) -> str:
    return f"csfilter-cancel-{job_id}"


class CancelFlag:
    """``should_stop`` for the engine: whether the job's ``distributed.Event`` is set, asked of the
    scheduler at most every ``interval`` s (the first block starts without asking: a job cancelled
    before it started is dropped by Dask itself)."""

    def __init__(self, job_id: str, interval: float = 0.05):
        self.name = cancel_event_name(job_id)
        self.interval = interval
        self._event: Event | None = None
        self._next = time.monotonic() + interval
        self.cancelled = False

    def __call__(self) -> bool:
        if self.cancelled:
            return True
        now = time.monotonic()
        if now < self._next:
            return False
        self._next = now + self.interval
        if self._event is None:
            self._event = Event(self.name)
        self.cancelled = bool(self._event.is_set())
        return self.cancelled


class _Reporter:
    def __init__(self, job_id: str):
        self.job_id = job_id
        self.worker = get_worker()
        self.last = 0.0

    def started(self) -> None:
        self.worker.log_event(PROGRESS_TOPIC, {"id": self.job_id, "started": True, "pid": os.getpid()})

    def __call__(self, frac: float) -> None:
        now = time.monotonic()
        if now - self.last >= 0.1 or frac >= 1.0:
            self.last = now
            self.worker.log_event(PROGRESS_TOPIC, {"id": self.job_id, "frac": float(frac)})


def run_job(job_id: str, config: RunConfig, trajectory: Trajectory | None) -> Any:
    """A REST run or an export, to its ``RunResult`` (kept in the worker's memory for
    :func:`result_json` and :func:`result_csv`), or ``("cancelled", message)``."""
    from csfilter.runner import Cancelled, Stepper
    from csfilter.scenario import TrajectoryScenario

    report = _Reporter(job_id)
    report.started()
    scenario = TrajectoryScenario(trajectory) if trajectory is not None else None
    stepper = Stepper(config, scenario)
    try:
        return stepper.run(progress=report, should_stop=CancelFlag(job_id))
    except Cancelled as e:
        return ("cancelled", str(e))
    except MemoryError:
        raise MemoryError("the worker ran out of memory; use fewer particles, trials or traces") from None


def result_json(result: Any) -> tuple[Any, ...]:
    """``("done", the result document as JSON bytes)`` — what ``csfilter run`` writes — or the
    run's ``("cancelled", message)``. A task of its own, so that a synchronous answer does not
    wait for the CSV."""
    if isinstance(result, tuple):
        return result
    return ("done", json.dumps(result.to_json(), allow_nan=False, separators=(",", ":")).encode())


def result_csv(result: Any) -> tuple[Any, ...]:
    """``("done", CSV bytes of trial 0's per-step traces, or None without traces)``."""
    if isinstance(result, tuple):
        return result
    return ("done", result.to_csv().encode() if result.traces else None)


def run_cell(
    group_id: str, config: RunConfig, count_distinct: bool = False, keep_traces: bool = False
) -> dict[str, Any]:
    """One sweep cell: its record (``csfilter.sweep.run_cell``), or ``{"cancelled": message}`` if
    the sweep ``group_id`` was cancelled meanwhile."""
    from csfilter.runner import Cancelled
    from csfilter.sweep import run_cell as cell

    try:
        return cell(
            config,
            should_stop=CancelFlag(group_id, interval=0.1),
            count_distinct=count_distinct,
            keep_traces=keep_traces,
        )
    except Cancelled as e:
        return {"cancelled": str(e)}
