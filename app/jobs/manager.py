"""The job manager: REST runs and exports as Dask tasks, with limits, progress, cancel and results.

What it adds to Dask is only what the REST API promises: a run record per job (status, progress,
ETA, reason), the work budget and queue limits (429), the result store (bytes and age), and the
glue from Dask's futures and events to waiting requests, and a runtime that never hangs in
silence. Dask does the rest — placing tasks on workers, retrying a task whose worker died,
cancelling tasks that have not started.

Nothing hangs without saying so. Twice a second the monitor looks at the workers: on the embedded
cluster :meth:`~app.jobs.cluster.Cluster.tend` kills a stopped or hung worker (its nanny starts a
fresh one) and starts an empty worker slot afresh (``worker_replace_s``); a cluster with no worker
for ``cluster_recreate_s``, or whose scheduler stopped answering, is closed and started anew, and
its jobs run again. A job that cannot start because no worker is up fails after
``no_worker_fail_s``, its reason naming the last fault. Every fault is kept for ``/api/health``
(:meth:`JobManager.health`).

Thread model in the server: the Dask ``Client`` runs its own event loop in a thread. Progress
arrives there (``subscribe_topic``); finished futures are handled on Dask's callback thread; a
monitor thread looks at the scheduler's view of the workers twice a second; blocking calls to
the scheduler (setting a cancel flag, restarting a worker) go to a small thread pool. All state
is behind one lock, and no blocking Dask call is ever made while holding it (the client's loop
needs the lock to deliver events). Waiting coroutines are woken with ``call_soon_threadsafe``.

Lanes: small runs (answered synchronously) have Dask priority over large jobs and sweep cells,
and on a cluster with a small-run lane (see :mod:`app.jobs.cluster`) large work is kept off the
lane's workers, so a small run is answered at once while batches fill every other worker. Each
lane has its own queue limit: a small run is refused only when the small lane's queue is full.

One job: this file is the lifecycle of a job (submit, send, cancel, finish, store its result),
long because Dask's callbacks and the REST views share one record and one lock. The watch over
the workers and the health report are :mod:`app.jobs.monitor` (its base class), the records
:mod:`app.jobs.records`.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import os
import signal
import threading
import time
import uuid
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from typing import Any

from distributed import Event, Future

from csfilter.params import RunConfig
from csfilter.runner import Cancelled
from csfilter.scenario import Trajectory

from ..settings import Settings
from . import tasks
from .cluster import BATCH, Cluster, start
from .cost import THROUGHPUT, Estimate, ServerBusy
from .monitor import WorkerMonitor
from .records import STATUSES, TERMINAL, Job, _iso, _WorkerView
from .store import ResultStore
from .watchdog import Watchdog

__all__ = ["STATUSES", "TERMINAL", "Job", "JobManager"]

log = logging.getLogger("csfilter.jobs")

PRIORITY_SMALL, PRIORITY_RUN, PRIORITY_CELL = 10, 1, 0


class JobManager(WorkerMonitor):
    """Owns the Dask client (and the embedded cluster), the run records and the result store.

    Create, ``await start()``, ``await stop()``. ``cluster`` may be given (already connected);
    otherwise ``start()`` connects to ``settings.scheduler`` or starts an embedded cluster.
    """

    def __init__(self, settings: Settings, cluster: Cluster | None = None):
        self.settings = settings
        self.cluster = cluster
        self._own_cluster = cluster is None
        self._lock = threading.RLock()
        self._jobs: dict[str, Job] = {}  # insertion order = submission order
        self._by_key: dict[str, Job] = {}
        self._seq = 0
        self.store = ResultStore(settings.store_bytes, settings.result_ttl_s)
        self._stopping = False
        self._stop_event = threading.Event()  # set with _stopping: an embedded start gives up
        self._loop: asyncio.AbstractEventLoop | None = None
        self._io = ThreadPoolExecutor(4, thread_name_prefix="csfilter-jobs")
        self._sweeper: asyncio.Task[None] | None = None
        self._monitor_stop = threading.Event()
        self._monitor: threading.Thread | None = None
        self._workers: dict[str, _WorkerView] = {}
        self._ready: set[str] = set()
        self._restarting: set[str] = set()  # workers being replaced (not ready, still listed)
        self._pids: dict[str, int | None] = {}  # worker address → its process id (from its ready event)
        self._ttl_lost: dict[str, float] = {}
        self._restarts = 0
        self._lanes = False
        # other users of the work budget (the sweeps): each returns the work it still has to do
        self.work_providers: list[Callable[[], float]] = []
        self.sweeps: Any = None  # the sweep runs (app.jobs.sweeps.SweepRuns), set by it
        self.announce: Callable[[Cluster], None] | None = None  # told once the cluster is up
        self._starter: asyncio.Task[None] | None = None
        self._start_error: str | None = None
        self._pending: list[tuple[Job, Trajectory | None]] = []  # submitted before the cluster was up
        self._ready_to_send = False
        self.watchdog = Watchdog(settings.worker_hang_s)  # the faults seen, across cluster generations
        self.generation = 0  # how many times the cluster was (re)started
        self.recreated = 0
        self._recreating = False
        self._no_worker_since: dict[str, float | None] = {"small": None, "batch": None}  # monotonic
        self._unreachable_since: float | None = None
        self._started_at = time.monotonic()

    @property
    def client(self) -> Any:
        assert self.cluster is not None, "the job manager is not started"
        return self.cluster.client

    @property
    def ready(self) -> bool:
        """Whether the cluster is up (jobs submitted before wait in the queue)."""
        return self._ready_to_send

    # ------------------------------------------------------------------ lifecycle
    async def start(self, *, wait: bool = False) -> None:
        """Connect (an existing cluster: now, failing loudly if it cannot be reached) or start the
        embedded cluster in the background: jobs submitted meanwhile wait in the queue. With
        ``wait`` return only once the workers are ready."""
        self._loop = asyncio.get_running_loop()
        self._sweeper = asyncio.create_task(self._sweep_loop())
        if self.cluster is None and self.settings.scheduler:
            self.cluster = await asyncio.to_thread(start, self.settings.scheduler)
        self._starter = asyncio.create_task(asyncio.to_thread(self._connect))
        if wait or self.cluster is not None:
            await self._starter

    def _connect(self) -> None:
        """(thread) Start the embedded cluster if needed, then attach to it."""
        try:
            cluster = self.cluster if self.cluster is not None else self._start_embedded()
        except Exception as e:
            if self._stopping:  # the start was abandoned: stop() closes the rest
                return
            log.error("the Dask cluster could not be started: %s", e)
            with self._lock:
                self._start_error = f"the job system's Dask cluster could not be started: {type(e).__name__}: {e}"
                self.watchdog.note("cluster-failed", self._start_error)
                for job, _ in self._pending:
                    if not job.terminal:
                        self._finish(job, "failed", reason=self._start_error)
                self._pending.clear()
            return
        self._attach(cluster)
        if self._monitor is None:
            self._monitor = threading.Thread(target=self._monitor_loop, name="csfilter-jobs-monitor", daemon=True)
            self._monitor.start()

    def _start_embedded(self) -> Cluster:
        s = self.settings
        dashboard = None if s.dask_dashboard.lower() in ("", "none") else s.dask_dashboard
        return start(
            None,
            workers=s.workers,
            small_workers=s.small_workers,
            dashboard=dashboard,
            replace_s=s.worker_replace_s,
            hang_s=s.worker_hang_s,
            cancel=self._stop_event,
        )

    def _attach(self, cluster: Cluster) -> None:
        """(thread) Subscribe to the cluster's events, take its workers as prepared, and send the
        jobs that waited for it."""
        cluster.watchdog = self.watchdog
        c = cluster.client
        c.subscribe_topic(tasks.PROGRESS_TOPIC, self._on_progress)
        c.subscribe_topic(tasks.WORKER_TOPIC, self._on_worker_event)
        c.subscribe_topic("scheduler", self._on_scheduler_event)
        try:
            pids = c.run(os.getpid)
        except Exception:
            pids = {}
        with self._lock:
            self.cluster = cluster
            self.generation += 1
            self._workers = {}
            self._ready = set()
            self._restarting = set()
            self._pids = dict(pids)
            self._unreachable_since = None
            if self._stopping:
                return
        self._poll_workers(True)  # every current worker has been prepared (the plugin ran on it)
        link = cluster.dashboard_link
        log.info(
            "Dask cluster %s (%s), dashboard %s",
            cluster.scheduler_address,
            "embedded" if cluster.embedded else "remote",
            link or "none",
        )
        if self.announce is not None and self.generation == 1:
            self.announce(cluster)
        with self._lock:
            pending, self._pending = self._pending, []
            self._ready_to_send = True
        for job, trajectory in pending:
            self._send(job, trajectory)

    async def stop(self) -> None:
        """Cancel queued and running jobs, then close the client (and the embedded cluster)."""
        with self._lock:
            self._stopping = True
            self._stop_event.set()
            live = [j for j in self._jobs.values() if not j.terminal]
            running = [j.id for j in live if j.status == "running"]
            for job in live:
                job.cancel_requested = True
                self._finish(job, "cancelled", reason="the server shut down")
        if self._sweeper is not None:
            self._sweeper.cancel()
        if self._starter is not None:
            with contextlib.suppress(Exception):
                await self._starter  # a cluster still starting gives up within WAIT_SLICE_S, or is closed once up
        if self.sweeps is not None:
            await self.sweeps.stop()
        self._monitor_stop.set()
        await asyncio.to_thread(self._shutdown, live, running)

    def _shutdown(self, live: list[Job], running: list[str]) -> None:
        """Stop within seconds: an embedded cluster's worker processes are killed (its jobs are
        cancelled and nothing of theirs is kept); a remote cluster's jobs are told to stop."""
        self._io.shutdown(wait=False, cancel_futures=True)  # a pending worker restart is moot now
        if self._monitor is not None:
            self._monitor.join(5)
        if self.cluster is None:
            return
        if self._own_cluster and self.cluster.embedded:
            self.cluster.close(fast=True)
            return
        c = self.client
        futures = [f for j in live for f in (j.future, j.csv_future) if f is not None]
        with contextlib.suppress(Exception):
            for job_id in running:  # a remote cluster's workers stop at their next block
                Event(tasks.cancel_event_name(job_id), client=c).set()
            if futures:
                c.cancel(futures, force=True)
        for topic in (tasks.PROGRESS_TOPIC, tasks.WORKER_TOPIC, "scheduler"):
            with contextlib.suppress(Exception):
                c.unsubscribe_topic(topic)
        if self._own_cluster:
            self.cluster.close()

    # ------------------------------------------------------------------ submission
    def pending_work(self) -> float:
        """Work of every queued and running large job and sweep cell (lock held or not)."""
        with self._lock:
            runs = sum(j.estimate.work for j in self._jobs.values() if not j.terminal and not j.priority)
        return runs + sum(p() for p in self.work_providers)

    def check_budget(self, work: float, what: str = "this run") -> None:
        """Raise :class:`ServerBusy` if ``work`` more would exceed the server's work budget."""
        pending = self.pending_work()
        if pending + work > self.settings.max_server_work:
            raise ServerBusy(
                f"the server's work budget is {self.settings.max_server_work:.4g} particle-steps "
                f"(CSFILTER_MAX_SERVER_WORK); {pending:.4g} are queued or running and {what} needs "
                f"{work:.4g}; retry later",
                self._retry_after(pending),
            )

    def _retry_after(self, pending: float) -> float:
        return max(1.0, round(pending / (THROUGHPUT * max(1, self._batch_workers())), 1))

    def _batch_workers(self) -> int:
        return sum(1 for w in self._workers.values() if w.lane == "batch") or 1

    def submit(
        self,
        config: RunConfig,
        est: Estimate,
        *,
        trajectory: Trajectory | None = None,
        source: str = "simulated",
        priority: bool = False,
        owner: str | None = None,
    ) -> Job:
        """Queue a run (validated and within the per-request limits) owned by the holder of the
        token whose digest is ``owner``. Raises :class:`ServerBusy`."""
        if not priority:
            self.check_budget(est.work)
        with self._lock:
            if self._stopping:
                raise ServerBusy("the server is shutting down", 5.0)
            if self._start_error is not None:
                raise ServerBusy(self._start_error, 30.0)
            self.store.sweep(self._jobs.values())
            lane = "small" if priority else "batch"
            queued = sum(1 for j in self._jobs.values() if j.status == "queued" and j.priority == priority)
            if queued >= self.settings.max_queued:
                raise ServerBusy(
                    f"the {lane}-run queue is full: {queued} jobs are waiting and the limit is "
                    f"{self.settings.max_queued} per lane (CSFILTER_MAX_QUEUED); retry later",
                    self._retry_after(self.pending_work()) if not priority else 1.0,
                )
            self._seq += 1
            job = Job(uuid.uuid4().hex, self._seq, config, est, source, priority, trajectory=trajectory, owner=owner)
            self._jobs[job.id] = job
            self._prune_records()
            if not self._ready_to_send:
                self._pending.append((job, trajectory))
                return job
        self._send(job, trajectory)
        return job

    def _send(self, job: Job, trajectory: Trajectory | None) -> None:
        """Submit ``job`` to Dask (never under the lock: the client serialises the arguments)."""
        with self._lock:
            if job.terminal:
                return
            lanes = self._lanes
            # a small run goes to a free worker or to the small-run lane, never behind a batch on a
            # busy worker (Dask would place a task of a new kind on the least occupied worker, which
            # may be one with a long job just started)
            targets = (
                [w.address for w in self._workers.values() if w.ready and (w.lane == "small" or w.processing == 0)]
                if job.priority
                else []
            )
        prio = PRIORITY_SMALL if job.priority else PRIORITY_RUN
        kwargs: dict[str, Any] = {"pure": False}
        if lanes and not job.priority:
            kwargs["resources"] = {BATCH: 1}
        c = self.client
        place: dict[str, Any] = {"workers": targets, "allow_other_workers": True} if targets else {}
        # Dask places a task with resource restrictions at once, on the worker of least estimated
        # occupancy, estimated from the durations of earlier tasks of the same key prefix: small and
        # large runs get prefixes of their own, so that a worker busy with a long run looks busy
        run = c.submit(
            tasks.run_job,
            job.id,
            job.config,
            trajectory,
            key=f"csfilter-{job.lane}-run-{job.id}",
            priority=prio,
            **kwargs,
            **place,
        )
        # its JSON, then its CSV, from the RunResult in the worker's memory (Dask drops it after both)
        js = c.submit(tasks.result_json, run, key=f"csfilter-json-{job.id}", priority=prio + 1, **kwargs)
        # the CSV of a small run waits for the other small runs (they are answered with JSON)
        cs = c.submit(tasks.result_csv, run, key=f"csfilter-csv-{job.id}", priority=PRIORITY_RUN, **kwargs)
        with self._lock:
            self._by_key[str(js.key)] = job
            self._by_key[str(cs.key)] = job
            job.future, job.csv_future = js, cs
        js.add_done_callback(self._on_done)
        cs.add_done_callback(self._on_csv)

    def get(self, job_id: str) -> Job | None:
        with self._lock:
            self.store.sweep(self._jobs.values())
            return self._jobs.get(job_id)

    def recent(self, limit: int, owner: str | None = None) -> list[Job]:
        """The newest ``limit`` runs (only those owned by ``owner``'s digest when given)."""
        with self._lock:
            self.store.sweep(self._jobs.values())
            jobs = reversed(self._jobs.values())
            return [j for j in jobs if owner is None or j.owner == owner][:limit]

    def forget_result(self, job: Job) -> None:
        """Drop a finished run's result now (its owner asked): the run is then ``expired``."""
        with self._lock:
            if job.status == "done":
                self.store.forget(job)
                job.drop_result("its owner deleted the result")

    def cancel(self, job: Job) -> None:
        """Cancel a queued job at once, or ask a running one to stop at its next block; one that
        has not stopped after ``cancel_grace_s`` is released (and on the embedded cluster its
        worker is restarted, freeing the core)."""
        with self._lock:
            if job.terminal:
                return
            job.cancel_requested = True
            futs = [f for f in (job.future, job.csv_future) if f is not None]
            queued = job.status == "queued"
            if queued:
                self._finish(job, "cancelled", reason="cancelled while queued")
            if not futs:  # not sent to Dask yet (the cluster is starting)
                return
        self._bg(self._signal_cancel, job.id, futs, queued)
        if not queued:
            timer = threading.Timer(self.settings.cancel_grace_s, self._force_cancel, args=(job,))
            timer.daemon = True
            timer.start()

    def _signal_cancel(self, job_id: str, futs: list[Future[Any]], queued: bool) -> None:
        with contextlib.suppress(Exception):
            Event(tasks.cancel_event_name(job_id), client=self.client).set()
            if queued:
                self.client.cancel(futs)  # and so the run they need, if it has not started

    def _force_cancel(self, job: Job) -> None:
        with self._lock:
            if job.terminal:
                return
            worker, futs = job.worker, [f for f in (job.future, job.csv_future) if f is not None]
            embedded = self.cluster is not None and self.cluster.embedded
            if embedded and worker:
                self._restarting.add(worker)  # not ready from now on: its replacement will be
                if worker in self._workers:
                    self._workers[worker].ready = False
            self._finish(
                job,
                "cancelled",
                reason=f"cancelled; the job did not stop within {self.settings.cancel_grace_s:g} s"
                + (", so its worker process was replaced" if embedded and worker else ""),
            )
        self._bg(self._release, futs, worker if embedded else None)

    def _release(self, futs: list[Future[Any]], restart: str | None) -> None:
        """Release a job that would not stop; on the embedded cluster kill its worker's process, so
        its nanny starts a fresh one (a restart through the scheduler can time out on a loaded
        machine and leave the slot empty; a killed process is always noticed)."""
        with contextlib.suppress(Exception):
            if futs:
                self.client.cancel(futs, force=True)
        cluster = self.cluster
        if restart is not None and cluster is not None and cluster.embedded:
            pid = cluster.worker_pids().get(restart)
            if pid is not None:
                with contextlib.suppress(ProcessLookupError, PermissionError):
                    os.kill(pid, signal.SIGKILL)

    def _bg(self, fn: Callable[..., Any], *args: Any) -> None:
        """``fn(*args)`` on the manager's thread pool (dropped once the manager has stopped)."""
        with contextlib.suppress(RuntimeError):
            self._io.submit(fn, *args)

    async def wait(self, job: Job, timeout: float | None) -> bool:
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
                order = [j for j in self._jobs.values() if j.status == "queued" and j.priority == job.priority]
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
                "lane": job.lane,
                "worker": job.worker,
                "attempts": job.attempts,
                "notes": list(job.notes),
                "warning": job.warning if job.status == "running" else None,
                "work": job.estimate.to_dict(),
                "result_bytes": job.result_bytes if job.status == "done" else None,
                "links": {"self": f"/api/runs/{job.id}", "result": f"/api/runs/{job.id}/result"},
            }
            if detail:
                out["config"] = job.config.to_dict()
            return out

    def info(self) -> dict[str, Any]:
        with self._lock:
            ws = list(self._workers.values())
            ready = [w for w in ws if w.ready]
            busy = sum(1 for w in ready if w.processing)
            if self.cluster is None:  # the embedded cluster is starting
                expected = self.settings.workers + self.settings.small_workers
            else:
                expected = self.cluster.expected_workers if self.cluster.embedded else len(ws)
            live = [j for j in self._jobs.values() if not j.terminal]
            return {
                "workers": {
                    "total": max(expected, len(ws)),
                    "idle": len(ready) - busy,
                    "busy": busy,
                    "starting": max(expected, len(ws)) - len(ready),
                    "restarts": self._restarts,
                    "small_lane": sum(1 for w in ws if w.lane == "small"),
                    "list": [
                        {
                            "address": w.address,
                            "name": w.name,
                            "lane": w.lane,
                            "threads": w.nthreads,
                            "ready": w.ready,
                            "tasks": w.processing,
                            "pid": w.pid,
                            "last_heartbeat_s": round(max(0.0, time.time() - w.last_seen), 3),
                        }
                        for w in ws
                    ],
                },
                "cluster": self.cluster.describe() if self.cluster is not None else None,
                "queued": sum(1 for j in live if j.status == "queued"),
                "running": sum(1 for j in live if j.status == "running"),
                "pending_work": sum(j.estimate.work for j in live),
                "store": {"bytes": self.store.used, "limit": self.store.limit},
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
        job.warning = None
        waiters, job.waiters = job.waiters, []
        if self._loop is not None:
            for fut in waiters:
                self._loop.call_soon_threadsafe(_resolve, fut)

    def _prune_records(self) -> None:
        excess = len(self._jobs) - self.settings.max_runs
        if excess <= 0:
            return
        for job in [j for j in self._jobs.values() if j.terminal][:excess]:
            self.store.forget(job)
            del self._jobs[job.id]

    def _entries(self) -> list[Any]:
        return list(self._jobs.values()) + (self.sweeps.entries() if self.sweeps is not None else [])

    def _store(self, job: Job, body: bytes) -> None:
        if self.store.admit(len(body), job, self._entries()):
            job.result_json, job.result_bytes = body, len(body)
            job.csv_pending = job.csv_future is not None
            self._finish(job, "done")
            return
        self._finish(
            job,
            "failed",
            reason=f"the result is {len(body)} bytes, more than the whole result store "
            f"({self.settings.store_bytes} bytes, CSFILTER_RESULT_STORE_BYTES)",
        )

    def _store_csv(self, job: Job, csv: bytes | None, error: str | None) -> None:
        if job.status == "done" and csv is not None:
            if self.store.admit(len(csv), job, self._entries()):
                job.result_csv = csv
                job.result_bytes += len(csv)
            else:
                job.csv_error = (
                    f"the CSV ({len(csv)} bytes) does not fit the result store "
                    f"({self.settings.store_bytes} bytes, CSFILTER_RESULT_STORE_BYTES)"
                )
        elif error is not None:
            job.csv_error = error
        job.csv_pending = False
        waiters, job.csv_waiters = job.csv_waiters, []
        if self._loop is not None:
            for fut in waiters:
                self._loop.call_soon_threadsafe(_resolve, fut)

    async def _sweep_loop(self) -> None:
        period = min(30.0, max(0.5, self.settings.result_ttl_s / 4))
        while True:
            await asyncio.sleep(period)
            with self._lock:
                self.store.sweep(self._jobs.values())
                if self.sweeps is not None:
                    self.store.sweep(self.sweeps.entries())

    # ------------------------------------------------------------------ Dask callbacks
    def _on_done(self, fut: Future[Any]) -> None:
        """A job's future finished (Dask's callback thread): store its result or its reason."""
        with self._lock:
            job = self._by_key.pop(str(fut.key), None)
        if job is None:
            return
        body = None
        status, reason = "done", None
        try:
            state = fut.status
            if state == "finished":
                out = fut.result()
                if out[0] == "done":
                    body = out[1]
                else:
                    status, reason = "cancelled", str(out[1])
            elif state in ("cancelled", "lost"):
                status, reason = "lost", f"its task was {state} by the cluster"
            else:
                exc = fut.exception()
                status, reason = _failure(exc)
        except Exception as e:  # the result could not be fetched (its worker died meanwhile, …)
            status, reason = _failure(e)
        with self._lock:
            job.future = None
            if job.terminal:
                pass
            elif status == "done" and body is not None:
                self._store(job, body)
                if job.status == "done" and job.csv_future is None:  # the CSV came first
                    self._store_csv(job, *(job.early_csv or (None, None)))
                job.early_csv = None
            elif status == "lost" and not job.cancel_requested and not self._stopping:
                if not self._requeue(job, str(reason)):
                    self._finish(
                        job,
                        "failed",
                        reason=f"the cluster dropped its task {job.lost} times ({reason}); the last fault: "
                        + (f.message if (f := self.watchdog.last_fault) is not None else "none seen"),
                    )
            else:
                if status == "lost":
                    status, reason = "cancelled", "cancelled"
                if job.cancel_requested and status != "cancelled":
                    status, reason = "cancelled", reason or "cancelled"
                self._finish(job, status, reason=reason)
            was_running = job.attempts > 0
        if was_running and self.cluster is not None and not self._stopping:
            self._bg(self._clear_flag, job.id)

    def _on_csv(self, fut: Future[Any]) -> None:
        """A job's CSV finished (Dask's callback thread)."""
        with self._lock:
            job = self._by_key.pop(str(fut.key), None)
        if job is None:
            return
        csv, error = None, None
        try:
            if fut.status == "finished":
                out = fut.result()
                csv = out[1] if out[0] == "done" else None
            elif fut.status != "cancelled":
                error = f"the CSV could not be written: {_failure(fut.exception())[1]}"
        except Exception as e:
            error = f"the CSV could not be fetched: {type(e).__name__}: {e}"
        with self._lock:
            job.csv_future = None
            if job.status == "done":
                self._store_csv(job, csv, error)
            elif not job.terminal:  # the JSON's callback has not run yet: keep it for then
                job.early_csv = (csv, error)

    def _clear_flag(self, job_id: str) -> None:
        with contextlib.suppress(Exception):
            Event(tasks.cancel_event_name(job_id), client=self.client).clear()

    def _on_progress(self, event: tuple[float, dict[str, Any]]) -> None:
        _, msg = event
        if not isinstance(msg, dict):
            return
        with self._lock:
            job = self._jobs.get(str(msg.get("id")))
            if job is None or job.terminal:
                return
            if msg.get("started"):
                job.attempts += 1
                worker = str(msg.get("worker") or "")
                if job.attempts > 1:
                    lost = f" (its worker {job.worker} was lost)" if job.worker and job.worker != worker else ""
                    job.notes.append(f"{_iso(time.time())}: attempt {job.attempts} started on {worker}{lost}")
                job.worker = worker or None
                job.status = "running"
                if worker in self._workers:  # busy from now on (the monitor's view lags by up to 0.5 s)
                    self._workers[worker].processing = max(1, self._workers[worker].processing)
                job.progress = 0.0
                job.warning = None
                job._t_start = time.monotonic()
                if job.started is None:
                    job.started = time.time()
                return
            if "frac" in msg and job.status == "running":
                job.progress = max(job.progress, float(msg["frac"]))

    def _on_worker_event(self, event: tuple[float, dict[str, Any]]) -> None:
        _, msg = event
        if isinstance(msg, dict) and msg.get("state") == "ready" and msg.get("worker"):
            with self._lock:
                addr = str(msg["worker"])
                self._ready.add(addr)
                self._pids[addr] = int(msg.get("pid") or 0) or None
                if addr in self._workers:
                    self._workers[addr].ready = True
                    self._workers[addr].pid = self._pids[addr]

    def _on_scheduler_event(self, event: tuple[float, dict[str, Any]]) -> None:
        t, msg = event
        if not isinstance(msg, dict) or msg.get("action") != "worker-ttl-timed-out":
            return
        ttl = msg.get("ttl")
        with self._lock:
            for addr in msg.get("workers", []):
                self._ttl_lost[str(addr)] = float(ttl or 0)
                for job in self._jobs.values():
                    if job.status == "running" and job.worker == addr:
                        job.notes.append(
                            f"{_iso(t)}: its worker {addr} sent no heartbeat for more than "
                            f"{float(ttl or 0):g} s (Dask's worker-ttl); the scheduler is replacing it "
                            "and Dask will run the job again"
                        )


def _failure(exc: BaseException | None) -> tuple[str, str]:
    """(status, reason) for a job whose task raised ``exc``."""
    from distributed.scheduler import KilledWorker

    if isinstance(exc, Cancelled):
        return "cancelled", str(exc)
    if isinstance(exc, KilledWorker):
        return "failed", (
            f"the worker process running this job died each time it was tried, on {exc.allowed_failures + 1} "
            "workers in turn (crashed, killed, out of memory, or stopped responding), so Dask gave up "
            f"(distributed.scheduler.allowed-failures); the last was {exc.last_worker.address}"
        )
    if isinstance(exc, MemoryError):
        return "failed", str(exc) or "the worker ran out of memory; use fewer particles, trials or traces"
    if isinstance(exc, asyncio.CancelledError):
        return "cancelled", "cancelled"
    return "failed", f"{type(exc).__name__}: {exc}"


def _resolve(fut: asyncio.Future[None]) -> None:
    if not fut.done():
        fut.set_result(None)
