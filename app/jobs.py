"""Batch jobs: a bounded pool of worker processes, a queue, progress, cancellation, a result store.

Why processes and not threads. A batch is CPU-bound, and much of it holds the GIL: the engine's
compiled kernels release it, but the Python between them (per-block numpy, online metrics) and
above all serialising the result do not — ``json.dumps`` of a large result is one C call that
holds the GIL throughout. Measured with a batch in a thread beside an asyncio loop: the loop stalls
up to ~150 ms during the run and 2.6 s while an 86 MB result is serialised; every REST call and the
live dashboard's stream would freeze with it. Worker processes keep the server process free (the
same measurement through the server: /api/schema p90 13 ms, max 24 ms with both workers busy and a
dashboard playing), run truly in parallel, and isolate the server: a job that crashes its process
or runs out of memory fails with that reason and a fresh worker takes its place; a job that does
not stop when cancelled can be killed, which a thread cannot. The price is IPC, which stays small
here: a job goes to its worker over a pipe (the validated ``RunConfig`` and, for an uploaded log,
the parsed ``Trajectory``); the worker sends back ``started``, ``progress`` (at most 10 per
second), then ``done`` with the result already serialised as JSON bytes, then the CSV bytes, or
``failed``/``cancelled``. Cancellation is a ``cancel`` message that ``Session.run(should_stop=...)``
looks for between blocks; a worker that has not stopped within ``cancel_grace_s`` is killed and
replaced, so a cancel never takes much longer than that.

Each worker is a fresh interpreter (``python -m app.jobs --worker FD``, talking over an inherited
socket): no ``fork`` of a server that has threads (uvicorn, viser), no re-import of the server's
main module, and its own ``NUMBA_NUM_THREADS`` so that the workers share the cores instead of each
starting a thread per core (measured: two concurrent batches took 3.5–3.8 s oversubscribed, 2.7 s
partitioned). Each warms the compiled kernels up once and runs one job at a time: at most ``Settings.workers`` large jobs run at once, the
rest wait in a FIFO queue. Small runs (answered synchronously) go ahead of large ones, and
``Settings.small_workers`` extra workers (default 1) take only small runs, so a small run is
answered at once even while long batches occupy every general worker; a small run is bounded
(≤ ``sync_work`` particle-steps, ~0.1 s), so that lane never holds a core for long.

Each job runs through ``Session.run`` exactly as ``csfilter run`` and ``csfilter.run`` do, so
the same config and seed give identical results through every face.

Results are kept as bytes, bounded in total (``store_bytes``: the oldest finished results
expire first when a new one needs room) and in age (``result_ttl_s``); an expired run keeps its
record with status ``expired``. At most ``max_runs`` records are kept.

Thread model in the server: one reader thread per worker (blocking ``recv``), one dispatcher
thread; all state behind one lock. Waiting coroutines (a synchronous POST, a DELETE) are woken
through ``loop.call_soon_threadsafe``.
"""

from __future__ import annotations

import asyncio
import contextlib
import datetime as _dt
import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
import uuid
from collections import deque
from dataclasses import dataclass, field
from multiprocessing.connection import Connection
from typing import Any

from csfilter.filters import estimated_params, out_fields
from csfilter.kalman import KALMAN_FIELDS
from csfilter.kernel_cache import ensure_compiled
from csfilter.metrics import KALMAN_METRICS, METRICS, map_metric_names
from csfilter.params import RunConfig
from csfilter.runner import SUMMARY_FIELDS
from csfilter.scenario import Trajectory

from .settings import Settings

__all__ = ["Estimate", "Job", "JobManager", "LimitError", "ServerBusy", "check_limits", "estimate"]

STATUSES = ("queued", "running", "done", "failed", "cancelled", "expired")
TERMINAL = frozenset({"done", "failed", "cancelled", "expired"})
# Engine throughput on one core of this kind of machine (DESIGN.md §6), particle-steps/s; used
# only for the Retry-After hint of a busy server.
_THROUGHPUT = 2e7
# JSON bytes per recorded float (repr of a float64 is ≤ 24 characters with its separator).
_BYTES_PER_VALUE = 24


# --------------------------------------------------------------------------- work and limits
@dataclass(frozen=True)
class Estimate:
    """What a run will cost, known before it starts.

    work : particle-steps, particles × steps × trials × pairs; particle_states : particles ×
    trials × pairs (held in memory at once); result_bytes : upper estimate of JSON + CSV size.
    """

    work: float
    particle_states: float
    result_bytes: float
    particles: int
    steps: int
    trials: int
    pairs: int
    traces: str = "summary"

    def to_dict(self) -> dict[str, Any]:
        return {
            "particle_steps": self.work,
            "particles": self.particles,
            "steps": self.steps,
            "trials": self.trials,
            "pairs": self.pairs,
            "result_bytes_estimate": int(self.result_bytes),
        }


def estimate(config: RunConfig, steps: int | None = None, trials: int | None = None) -> Estimate:
    """The cost of ``config`` (``steps``/``trials`` from a log, else from the config)."""
    p = config.params
    steps = p.steps if steps is None else steps
    trials = config.trials if trials is None else trials
    pairs = len(config.pairs)
    k = 1 if config.kalman else 0
    # an estimated wall adds the map's columns to every filter's per-step output and its metrics
    fields = out_fields(config.estimates_wall)
    n_out, n_k = len(fields), len(KALMAN_FIELDS)
    n_sum = sum(f in SUMMARY_FIELDS for f in fields)
    n_metrics = pairs * len(METRICS)
    if config.estimates_wall:
        n_metrics += sum(len(map_metric_names(estimated_params(p, m))) for _, m in config.pairs)
    values = (trials + 6) * (n_metrics + k * len(KALMAN_METRICS))  # per_trial + 6-number summaries
    if config.traces != "none":
        per_step = pairs * n_out + k * n_k
        stats = trials > 1 and config.traces == "summary"
        values += (steps + 1) * 8  # truth
        values += steps * per_step  # trial 0, every field
        if stats:
            values += steps * 3 * (pairs * n_sum + k * n_k)
        if config.traces == "all":
            values += trials * steps * per_step
        values += steps * (8 + per_step + ((pairs * n_sum + k * n_k) if stats else 0))  # CSV
    return Estimate(
        work=float(p.particles) * steps * trials * pairs,
        particle_states=float(p.particles) * trials * pairs,
        result_bytes=float(values * _BYTES_PER_VALUE + 4096),
        particles=p.particles,
        steps=steps,
        trials=trials,
        pairs=pairs,
        traces=config.traces,
    )


@dataclass(frozen=True)
class LimitError:
    """A per-request limit exceeded: where (a config path), the limit and the value sent."""

    loc: tuple[str, ...]
    msg: str
    limit: float
    value: float

    def to_dict(self) -> dict[str, Any]:
        return {"loc": ["body", *self.loc], "msg": self.msg, "type": "limit", "limit": self.limit, "value": self.value}


def check_limits(est: Estimate, settings: Settings) -> list[LimitError]:
    """Per-request limits (the server-wide budget is checked at submission, under the lock)."""
    out: list[LimitError] = []
    budget = min(settings.max_work, settings.max_server_work)
    if est.work > budget:
        out.append(LimitError(
            ("params", "particles"),
            f"work budget exceeded: particles × steps × trials × (filter, model) pairs = {est.particles} × "
            f"{est.steps} × {est.trials} × {est.pairs} = {est.work:.4g} particle-steps; the limit per request is "
            f"{budget:.4g} (CSFILTER_MAX_WORK)",
            budget, est.work,
        ))
    if est.particle_states > settings.max_particle_states:
        out.append(LimitError(
            ("params", "particles"),
            f"too many particles held at once: particles × trials × pairs = {est.particles} × {est.trials} × "
            f"{est.pairs} = {est.particle_states:.4g}; the limit is {settings.max_particle_states:.4g} "
            "(CSFILTER_MAX_PARTICLE_STATES)",
            settings.max_particle_states, est.particle_states,
        ))
    cap = min(settings.max_result_bytes, settings.store_bytes)
    if est.result_bytes > cap:
        var = "CSFILTER_MAX_RESULT_BYTES" if settings.max_result_bytes <= settings.store_bytes else \
            "CSFILTER_RESULT_STORE_BYTES, the whole result store"
        fewer = {"all": "use traces 'summary' or 'none', or fewer steps or trials",
                 "summary": "use traces 'none', or fewer steps or trials"}.get(est.traces, "use fewer trials or pairs")
        out.append(LimitError(
            ("traces",),
            f"the result would be about {est.result_bytes / 2**20:.1f} MiB; the limit is "
            f"{cap / 2**20:.1f} MiB ({var}): {fewer}",
            cap, est.result_bytes,
        ))
    return out


class ServerBusy(Exception):
    """The server-wide budget or the queue is full; retry after ``retry_after`` s."""

    def __init__(self, message: str, retry_after: float):
        super().__init__(message)
        self.retry_after = retry_after


# --------------------------------------------------------------------------- jobs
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
    priority: bool
    trajectory: Trajectory | None = None
    status: str = "queued"
    created: float = field(default_factory=time.time)
    started: float | None = None
    finished: float | None = None
    progress: float = 0.0
    reason: str | None = None
    result_json: bytes | None = None
    result_csv: bytes | None = None
    csv_pending: bool = False  # the worker is still writing the CSV (sent after the JSON)
    csv_error: str | None = None
    result_bytes: int = 0
    cancel_requested: bool = False
    worker: _Worker | None = None
    waiters: list[asyncio.Future[None]] = field(default_factory=list)
    csv_waiters: list[asyncio.Future[None]] = field(default_factory=list)
    _t_start: float = 0.0  # monotonic, when it started running

    @property
    def terminal(self) -> bool:
        return self.status in TERMINAL


class _Worker:
    """One worker process, its connection and the job it runs."""

    def __init__(self, index: int, small_only: bool = False):
        self.index = index
        self.small_only = small_only  # the small-run lane: never takes a large job
        self.process: subprocess.Popen[bytes] | None = None
        self.conn: Connection | None = None
        self.send_lock = threading.Lock()  # the dispatcher, a cancel and the shutdown all send
        self.state = "starting"  # starting | idle | busy | dead
        self.job: Job | None = None
        self.tail: Job | None = None  # a finished job whose CSV the worker is still writing
        self.failures = 0  # consecutive deaths before becoming ready


class JobManager:
    """Owns the workers, the queue and the results. Create, ``await start()``, ``await stop()``."""

    def __init__(self, settings: Settings):
        self.settings = settings
        self._lock = threading.RLock()
        self._cond = threading.Condition(self._lock)
        self._jobs: dict[str, Job] = {}  # insertion order = submission order
        self._small: deque[Job] = deque()
        self._large: deque[Job] = deque()
        self._workers: list[_Worker] = []
        self._seq = 0
        self._store_used = 0
        self._stopping = False
        self._loop: asyncio.AbstractEventLoop | None = None
        # threads per worker: the cores shared by the general workers; one for the small-run lane
        self._threads = max(1, _usable_cpus() // settings.workers)
        self._sweeper: asyncio.Task[None] | None = None
        self._restarts = 0  # workers replaced after dying (crash, out of memory, killed on cancel)

    # ------------------------------------------------------------------ lifecycle
    async def start(self) -> None:
        self._loop = asyncio.get_running_loop()
        lanes = [False] * self.settings.workers + [True] * self.settings.small_workers
        for i, small_only in enumerate(lanes):
            w = _Worker(i, small_only)
            self._workers.append(w)
            self._spawn(w)
        threading.Thread(target=self._dispatch_loop, name="csfilter-dispatch", daemon=True).start()
        self._sweeper = asyncio.create_task(self._sweep_loop())

    async def stop(self) -> None:
        """Cancel queued and running jobs, stop the workers (killing any that do not stop in 3 s)."""
        with self._lock:
            self._stopping = True
            for q in (self._small, self._large):
                while q:
                    self._finish(q.popleft(), "cancelled", reason="the server shut down")
            for w in self._workers:
                if w.job is not None:
                    w.job.cancel_requested = True
            self._cond.notify_all()
        if self._sweeper is not None:
            self._sweeper.cancel()
        await asyncio.to_thread(self._stop_workers)

    def _stop_workers(self) -> None:
        for w in self._workers:
            self._send(w, ("stop",))  # a busy worker stops at its next block
        deadline = time.monotonic() + 3.0
        for w in self._workers:
            if w.process is not None:
                try:
                    w.process.wait(max(0.0, deadline - time.monotonic()))
                except subprocess.TimeoutExpired:
                    w.process.kill()
                    w.process.wait(1.0)

    def _send(self, w: _Worker, msg: tuple[Any, ...]) -> None:
        conn = w.conn
        if conn is None:
            return
        with w.send_lock, contextlib.suppress(OSError, ValueError):
            conn.send(msg)  # a dead worker: its reader thread fails its job and replaces it

    def _spawn(self, w: _Worker) -> None:
        parent, child = socket.socketpair()
        threads = 1 if w.small_only else self._threads
        w.process = subprocess.Popen(
            [sys.executable, "-m", "app.jobs", "--worker", str(child.fileno())],
            pass_fds=(child.fileno(),), stdin=subprocess.DEVNULL,
            env={**os.environ, "NUMBA_NUM_THREADS": str(threads)},
        )
        child.close()
        w.conn = Connection(parent.detach())
        w.state = "starting"
        threading.Thread(target=self._read_loop, args=(w, w.conn, w.process), name=f"csfilter-reader-{w.index}",
                         daemon=True).start()

    # ------------------------------------------------------------------ submission
    def submit(self, config: RunConfig, est: Estimate, *, trajectory: Trajectory | None = None,
               source: str = "simulated", priority: bool = False) -> Job:
        """Queue a run (validated and within the per-request limits). Raises :class:`ServerBusy`."""
        with self._lock:
            if self._stopping:
                raise ServerBusy("the server is shutting down", 5.0)
            self._sweep()
            queued = len(self._small) + len(self._large)
            pending = sum(j.estimate.work for j in self._jobs.values() if j.status in ("queued", "running"))
            retry = max(1.0, round(pending / (_THROUGHPUT * self.settings.workers), 1))
            if queued >= self.settings.max_queued:
                raise ServerBusy(
                    f"the queue is full: {queued} jobs are waiting and the limit is {self.settings.max_queued} "
                    "(CSFILTER_MAX_QUEUED); retry later", retry)
            if pending + est.work > self.settings.max_server_work:
                raise ServerBusy(
                    f"the server's work budget is {self.settings.max_server_work:.4g} particle-steps "
                    f"(CSFILTER_MAX_SERVER_WORK); {pending:.4g} are queued or running and this run needs "
                    f"{est.work:.4g}; retry later", retry)
            self._seq += 1
            job = Job(uuid.uuid4().hex, self._seq, config, est, source, priority, trajectory)
            self._jobs[job.id] = job
            (self._small if priority else self._large).append(job)
            self._prune_records()
            self._cond.notify_all()
            return job

    def get(self, job_id: str) -> Job | None:
        with self._lock:
            self._sweep()
            return self._jobs.get(job_id)

    def recent(self, limit: int) -> list[Job]:
        with self._lock:
            self._sweep()
            return list(reversed(self._jobs.values()))[:limit]

    def cancel(self, job: Job) -> None:
        """Cancel a queued job at once, or ask a running one to stop (killed after the grace)."""
        with self._lock:
            if job.terminal:
                return
            job.cancel_requested = True
            if job.status == "queued":
                with contextlib.suppress(ValueError):
                    (self._small if job.priority else self._large).remove(job)
                self._finish(job, "cancelled", reason="cancelled while queued")
                return
            w = job.worker
            if w is not None and w.job is job:
                self._send(w, ("cancel", job.seq))
                timer = threading.Timer(self.settings.cancel_grace_s, self._force_cancel, args=(w, job))
                timer.daemon = True
                timer.start()

    def _force_cancel(self, w: _Worker, job: Job) -> None:
        with self._lock:
            if w.job is job and not job.terminal and w.process is not None:
                w.process.kill()  # the reader thread sees EOF, finishes the job as cancelled, respawns

    async def wait(self, job: Job, timeout: float) -> bool:
        """Wait until ``job`` is finished (True) or ``timeout`` s have passed (False)."""
        loop = asyncio.get_running_loop()
        fut: asyncio.Future[None] = loop.create_future()
        with self._lock:
            if job.terminal:
                return True
            job.waiters.append(fut)
        try:
            await asyncio.wait_for(fut, timeout)
            return True
        except TimeoutError:
            with self._lock:
                with contextlib.suppress(ValueError):
                    job.waiters.remove(fut)
                return job.terminal

    async def wait_csv(self, job: Job, timeout: float) -> None:
        """Wait until a done job's CSV has arrived (it follows the JSON by a few ms per 1000 steps)."""
        loop = asyncio.get_running_loop()
        fut: asyncio.Future[None] = loop.create_future()
        with self._lock:
            if not job.csv_pending:
                return
            job.csv_waiters.append(fut)
        with contextlib.suppress(TimeoutError):
            await asyncio.wait_for(fut, timeout)

    # ------------------------------------------------------------------ views
    def status(self, job: Job, *, detail: bool = False) -> dict[str, Any]:
        with self._lock:
            now = time.monotonic()
            elapsed = eta = None
            if job.status == "running":
                elapsed = now - job._t_start
                if job.progress > 0:
                    eta = elapsed * (1 - job.progress) / job.progress
            elif job.started is not None and job.finished is not None:
                elapsed = job.finished - job.started
            position = None
            if job.status == "queued":
                order = list(self._small) + list(self._large)
                position = order.index(job) if job in order else None
            expires = job.finished + self.settings.result_ttl_s if job.status == "done" and job.finished else None
            out: dict[str, Any] = {
                "id": job.id,
                "status": job.status,
                "progress": 1.0 if job.status == "done" else round(job.progress, 6),
                "eta_s": None if eta is None else round(eta, 3),
                "elapsed_s": None if elapsed is None else round(elapsed, 3),
                "queue_position": position,
                "reason": job.reason,
                "created_at": _iso(job.created),
                "started_at": _iso(job.started),
                "finished_at": _iso(job.finished),
                "expires_at": _iso(expires),
                "source": job.source,
                "work": job.estimate.to_dict(),
                "result_bytes": job.result_bytes if job.status == "done" else None,
                "links": {"self": f"/api/runs/{job.id}", "result": f"/api/runs/{job.id}/result"},
            }
            if detail:
                out["config"] = job.config.to_dict()
            return out

    def info(self) -> dict[str, Any]:
        with self._lock:
            states = [w.state for w in self._workers]
            return {
                "workers": {"total": len(states), "idle": states.count("idle"), "busy": states.count("busy"),
                            "starting": states.count("starting") + states.count("dead"),
                            "restarts": self._restarts, "small_lane": self.settings.small_workers},
                "queued": len(self._small) + len(self._large),
                "running": states.count("busy"),
                "pending_work": sum(j.estimate.work for j in self._jobs.values() if j.status in ("queued", "running")),
                "store": {"bytes": self._store_used, "limit": self.settings.store_bytes},
                "runs_kept": len(self._jobs),
            }

    def result(self, job: Job) -> tuple[bytes | None, bytes | None]:
        with self._lock:
            return job.result_json, job.result_csv

    # ------------------------------------------------------------------ internals (lock held)
    def _finish(self, job: Job, status: str, *, reason: str | None = None) -> None:
        job.status = status
        job.reason = reason
        job.finished = time.time()
        job.trajectory = None
        if job.worker is not None and job.worker.job is job:
            job.worker.job = None
        job.worker = None
        waiters, job.waiters = job.waiters, []
        if self._loop is not None:
            for fut in waiters:
                self._loop.call_soon_threadsafe(_resolve, fut)

    def _expire(self, job: Job, reason: str) -> None:
        self._store_used -= job.result_bytes
        job.result_json = job.result_csv = None
        job.result_bytes = 0
        job.status = "expired"
        job.reason = reason
        self._csv_arrived(job)

    def _csv_arrived(self, job: Job) -> None:
        job.csv_pending = False
        waiters, job.csv_waiters = job.csv_waiters, []
        if self._loop is not None:
            for fut in waiters:
                self._loop.call_soon_threadsafe(_resolve, fut)

    def _sweep(self) -> None:
        """Expire results past their age."""
        now = time.time()
        ttl = self.settings.result_ttl_s
        for job in self._jobs.values():
            if job.status == "done" and job.finished is not None and now - job.finished > ttl:
                self._expire(job, f"the result expired {ttl:g} s after the run finished (CSFILTER_RESULT_TTL_S)")

    def _prune_records(self) -> None:
        excess = len(self._jobs) - self.settings.max_runs
        if excess <= 0:
            return
        for job in [j for j in self._jobs.values() if j.terminal][:excess]:
            if job.status == "done":
                self._store_used -= job.result_bytes
            del self._jobs[job.id]

    def _make_room(self, size: int, keep: Job) -> bool:
        """Expire the oldest done results until ``size`` more bytes fit; False if they never can."""
        cap = self.settings.store_bytes
        if size + keep.result_bytes > cap:
            return False
        if self._store_used + size > cap:
            done = sorted((j for j in self._jobs.values() if j.status == "done" and j is not keep),
                          key=lambda j: j.finished or 0.0)
            for old in done:
                if self._store_used + size <= cap:
                    break
                self._expire(old, f"the result was dropped to make room for newer ones: the result store holds "
                             f"{cap} bytes (CSFILTER_RESULT_STORE_BYTES)")
        return True

    def _store(self, job: Job, body: bytes, csv_follows: bool) -> None:
        if not self._make_room(len(body), job):
            self._finish(job, "failed", reason=f"the result is {len(body)} bytes, more than the whole result "
                         f"store ({self.settings.store_bytes} bytes, CSFILTER_RESULT_STORE_BYTES)")
            return
        job.result_json, job.result_bytes, job.csv_pending = body, len(body), csv_follows
        self._store_used += len(body)
        self._finish(job, "done")

    def _store_csv(self, job: Job, csv: bytes | None, error: str | None) -> None:
        if job.status == "done" and csv is not None:
            if self._make_room(len(csv), job):
                job.result_csv = csv
                job.result_bytes += len(csv)
                self._store_used += len(csv)
            else:
                job.csv_error = (f"the CSV ({len(csv)} bytes) does not fit the result store "
                                 f"({self.settings.store_bytes} bytes, CSFILTER_RESULT_STORE_BYTES)")
        elif error is not None:
            job.csv_error = error
        self._csv_arrived(job)

    async def _sweep_loop(self) -> None:
        period = min(30.0, max(0.5, self.settings.result_ttl_s / 4))
        while True:
            await asyncio.sleep(period)
            with self._lock:
                self._sweep()

    # ------------------------------------------------------------------ threads
    def _dispatch_loop(self) -> None:
        while True:
            with self._cond:
                while True:
                    if self._stopping:
                        return
                    picked = self._pick()
                    if picked is not None:
                        break
                    self._cond.wait()
                job, w = picked
                w.state = "busy"
                w.job = job
                job.worker = w
                job.status = "running"
                job.started = time.time()
                job._t_start = time.monotonic()
                payload = ("run", job.seq, job.config, job.trajectory)
                job.trajectory = None
                conn = w.conn
            try:
                assert conn is not None
                with w.send_lock:
                    conn.send(payload)
            except (OSError, ValueError):
                pass  # the worker died; its reader thread fails the job and replaces it

    def _pick(self) -> tuple[Job, _Worker] | None:
        """The next (job, idle worker): small runs first, on the small lane if it is free."""
        idle = [w for w in self._workers if w.state == "idle"]
        general = [w for w in idle if not w.small_only]
        lane = [w for w in idle if w.small_only] + general
        if self._small and lane:
            return self._small.popleft(), lane[0]
        if self._large and general:
            return self._large.popleft(), general[0]
        return None

    def _read_loop(self, w: _Worker, conn: Connection, process: subprocess.Popen[bytes]) -> None:
        while True:
            try:
                msg = conn.recv()
            except (EOFError, OSError):
                break
            except Exception as e:  # an unpicklable message: treat the worker as broken
                with self._lock:
                    if w.job is not None:
                        self._finish(w.job, "failed", reason=f"could not read the worker's message: {e}")
                break
            self._on_message(w, msg)
        try:
            code: int | None = process.wait(5.0)
        except subprocess.TimeoutExpired:  # closed its end but lingers: not a worker we can use
            process.kill()
            code = process.wait(5.0)
        with self._lock:
            job = w.job
            if job is not None and not job.terminal:
                if job.cancel_requested:
                    self._finish(job, "cancelled", reason=f"cancelled; the worker did not stop within "
                                 f"{self.settings.cancel_grace_s:g} s and was replaced")
                else:
                    self._finish(job, "failed", reason=f"the worker process exited with code {code} while running "
                                 "this job (crashed or was killed, e.g. out of memory)")
            w.job = None
            if w.tail is not None:
                self._store_csv(w.tail, None, f"the worker process exited with code {code} while writing the CSV")
                w.tail = None
            if w.state == "starting":
                w.failures += 1
            w.state = "dead"
            if self._stopping:
                return
        with contextlib.suppress(OSError):
            conn.close()
        if w.failures:
            time.sleep(min(30.0, 0.5 * 2 ** w.failures))  # a worker that cannot start: back off
        with self._lock:
            if not self._stopping:
                self._restarts += 1
                self._spawn(w)

    def _on_message(self, w: _Worker, msg: tuple[Any, ...]) -> None:
        kind = msg[0]
        with self._lock:
            if kind == "ready":
                w.state = "idle"
                w.failures = 0
                self._cond.notify_all()
                return
            if kind == "csv":
                tail, w.tail = w.tail, None
                if tail is not None and tail.seq == msg[1]:
                    self._store_csv(tail, msg[2], msg[3])
                w.state = "idle"
                self._cond.notify_all()
                return
            job = w.job
            if job is None or job.seq != msg[1] or job.terminal:
                return
            if kind == "progress":
                job.progress = float(msg[2])
                return
            if kind == "started":
                return
            if kind == "done":
                self._store(job, msg[2], msg[3])
                if msg[3]:  # the CSV follows; the worker stays busy until it is sent
                    w.tail = job
                    return
            elif kind == "cancelled":
                self._finish(job, "cancelled", reason=str(msg[2]))
            elif kind == "failed":
                self._finish(job, "failed", reason=str(msg[2]))
            w.state = "idle"
            self._cond.notify_all()


def _resolve(fut: asyncio.Future[None]) -> None:
    if not fut.done():
        fut.set_result(None)


# --------------------------------------------------------------------------- worker process
def _usable_cpus() -> int:
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)


class _Control:
    """The worker's view of the messages that may arrive while it runs a job."""

    def __init__(self, conn: Connection):
        self.conn = conn
        self.cancelled: set[int] = set()
        self.stopping = False

    def drain(self) -> None:
        """Read every pending ``cancel``/``stop`` message (a lost server counts as ``stop``)."""
        try:
            while self.conn.poll():
                msg = self.conn.recv()
                if msg[0] == "cancel":
                    self.cancelled.add(int(msg[1]))
                elif msg[0] == "stop":
                    self.stopping = True
        except (EOFError, OSError):
            self.stopping = True

    def should_stop(self, seq: int) -> bool:
        self.drain()
        return self.stopping or seq in self.cancelled


def _worker_main(fd: int) -> None:
    """Entry point of a worker process: warm up, then run jobs until told to stop."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C reaches the process group; the server stops us
    from csfilter.runner import Session

    conn = Connection(fd)
    ensure_compiled()  # the server compiled them (or another process does, under the lock): load them
    # Load every compiled kernel (serial and threaded paths) once, so the first job pays nothing.
    for d in ({"params": {"steps": 3}}, {"params": {"steps": 2, "particles": 10_000}, "trials": 4, "traces": "none"},
              {"params": {"steps": 2, "particles": 200_000}, "filters": ["nipf"], "models": ["rigid"],
               "traces": "none"}):
        Session(RunConfig.from_dict(d)).run()
    conn.send(("ready", os.getpid()))
    control = _Control(conn)
    while not control.stopping:
        try:
            msg = conn.recv()
        except (EOFError, OSError):
            return
        if msg[0] == "run":
            _, seq, config, trajectory = msg
            _run_job(conn, control, seq, config, trajectory)
            control.cancelled.clear()  # a late cancel of this job must not hit the next one
        elif msg[0] == "stop":
            return


def _run_job(conn: Connection, control: _Control, seq: int, config: RunConfig, trajectory: Trajectory | None) -> None:
    from csfilter.runner import Cancelled, Session
    from csfilter.scenario import TrajectoryScenario

    last = [0.0]

    def progress(frac: float) -> None:
        now = time.monotonic()
        if now - last[0] >= 0.1 or frac >= 1.0:
            last[0] = now
            conn.send(("progress", seq, frac))

    try:
        scenario = TrajectoryScenario(trajectory) if trajectory is not None else None
        session = Session(config, scenario)
        conn.send(("started", seq))
        result = session.run(progress=progress, should_stop=lambda: control.should_stop(seq))
        body = json.dumps(result.to_json(), allow_nan=False, separators=(",", ":")).encode()
    except Cancelled as e:
        conn.send(("cancelled", seq, str(e)))
        return
    except MemoryError:
        conn.send(("failed", seq, "the worker ran out of memory; use fewer particles, trials or traces"))
        return
    except Exception as e:
        conn.send(("failed", seq, f"{type(e).__name__}: {e}"))
        return
    # The JSON goes first (a synchronous POST answers with it), the CSV right after.
    conn.send(("done", seq, body, bool(result.traces)))
    if result.traces:
        try:
            conn.send(("csv", seq, result.to_csv().encode(), None))
        except Exception as e:
            conn.send(("csv", seq, None, f"the CSV could not be written: {type(e).__name__}: {e}"))


if __name__ == "__main__":
    if len(sys.argv) == 3 and sys.argv[1] == "--worker":
        _worker_main(int(sys.argv[2]))
