"""The job manager's runtime watch: the workers polled twice a second, jobs whose worker was lost
sent again, the deadlines enforced (a worker replaced, a cluster recreated, a job failed when no
worker comes), and the health report of ``GET /api/health`` (:meth:`WorkerMonitor.health`).

A part of :class:`~app.jobs.manager.JobManager` (its base class): the methods share the
manager's state and its lock, as the module docstring of :mod:`app.jobs.manager` describes.
"""

from __future__ import annotations

import contextlib
import logging
import threading
import time
from typing import Any

from distributed import Future
from distributed.core import Status

from .cluster import BATCH
from .records import Job, _iso, _WorkerView

__all__ = ["WorkerMonitor"]

log = logging.getLogger("csfilter.jobs")

# A job's worker that has not heartbeated for this long is flagged in the job's status (the
# watchdog, or on a cluster of your own Dask's worker-ttl, decides what is done about it).
_STALE_S = 2.5
# The scheduler of the embedded cluster not answering for this long: the cluster is recreated.
_UNREACHABLE_S = 15.0
# A job whose task the cluster dropped more often than this fails (else it is sent again).
_MAX_LOST = 5

_VERDICTS = {
    "slow": "its process runs: starved or busy, so it is kept",
    "stopped": "its process is stopped: it is being replaced",
    "hung": "its process is hung: it is being replaced",
    "gone": "its process has exited",
}


class WorkerMonitor:
    """The watch over the workers and the health report (mixed into the job manager, whose
    state it reads and writes under the manager's lock)."""

    _lock: Any

    def _monitor_loop(self) -> None:
        while not self._monitor_stop.wait(0.5):
            try:
                self._poll_workers(False)
                self._enforce()
                self._resend()
            except Exception:  # the monitor outlives any one bad look: it is what notices hangs
                log.exception("the job monitor")

    def _poll_workers(self, initial: bool) -> None:
        cluster = self.cluster
        if cluster is None or (self._recreating and not initial):
            return
        c: Any = cluster.client
        try:
            if c.status in (Status.closing, Status.closed) or c.status == "closed":
                raise ConnectionError("the Dask client is closed")
            info = c.scheduler_info(n_workers=-1).get("workers", {})
            processing = c.processing()
        except Exception as e:
            with self._lock:
                if self._unreachable_since is None and not self._stopping:
                    self._unreachable_since = time.monotonic()
                    self.watchdog.note(
                        "scheduler-unreachable",
                        f"the Dask scheduler at {cluster.scheduler_address} did not answer ({type(e).__name__}: {e})",
                    )
            return
        lanes = cluster.has_lanes(info)
        now = time.time()
        with self._lock:
            self._unreachable_since = None
            self._lanes = lanes
            gone = set(self._workers) - set(info)
            for addr in gone:
                if not self._stopping:
                    self._restarts += 1
                why = self._why_lost(addr)
                for job in self._jobs.values():
                    if job.status == "running" and job.worker == addr:
                        job.notes.append(f"{_iso(now)}: its worker {addr} was lost ({why}); Dask runs the job again")
                        job.status = "queued"
                        job.progress = 0.0
                        job.warning = None
                        job.queued_since = time.monotonic()
                self._ttl_lost.pop(addr, None)
                self._restarting.discard(addr)
                self._ready.discard(addr)
                self._pids.pop(addr, None)
            pids = cluster.worker_pids()
            views: dict[str, _WorkerView] = {}
            for addr, w in info.items():
                lane = "batch" if not lanes or (w.get("resources") or {}).get(BATCH) else "small"
                if initial:
                    self._ready.add(addr)
                views[addr] = _WorkerView(
                    addr,
                    str(w.get("name")),
                    int(w.get("nthreads") or 1),
                    lane,
                    float(w.get("last_seen") or now),
                    len(processing.get(addr, ())),
                    # an embedded worker is prepared before it registers (the preload); another
                    # says so once its plugin has prepared it
                    (cluster.embedded or addr in self._ready) and addr not in self._restarting,
                    pids.get(addr) or self._pids.get(addr),
                )
            self._workers = views
        if not self._stopping:
            cluster.tend(info, now)  # kills stopped and hung workers, refills empty slots (embedded)
        with self._lock:
            for job in self._jobs.values():
                if job.status != "running" or job.worker not in self._workers:
                    continue
                silent = now - self._workers[job.worker].last_seen
                job.warning = None
                if silent > _STALE_S:
                    what = _VERDICTS.get(self.watchdog.verdict(job.worker), "")
                    job.warning = f"its worker has sent no heartbeat for {silent:.1f} s" + (
                        f" ({what})" if what else ""
                    )

    def _requeue(self, job: Job, why: str) -> bool:
        """(lock held) The cluster dropped ``job``'s task — not a cancel: a scheduler that went away
        or restarted. The job waits to be sent again (by the monitor, or to the cluster that
        replaces this one); False once that happened :data:`_MAX_LOST` times."""
        job.lost += 1
        if job.lost > _MAX_LOST:
            return False
        for f in (job.future, job.csv_future):
            if f is not None:
                self._by_key.pop(str(f.key), None)
        job.future = job.csv_future = None
        job.early_csv = None
        job.notes.append(f"{_iso(time.time())}: {why}; it runs again")
        job.status, job.progress, job.warning = "queued", 0.0, None
        job.queued_since = time.monotonic()
        self._pending.append((job, job.trajectory))
        return True

    def _resend(self) -> None:
        """Send the jobs that wait for a cluster that is up again (not one being recreated)."""
        with self._lock:
            if not self._pending or not self._ready_to_send or self._recreating or self._stopping:
                return
            if self._unreachable_since is not None:
                return
            pending, self._pending = self._pending, []
        for job, trajectory in pending:
            self._send(job, trajectory)

    def _why_lost(self, addr: str) -> str:
        """Why worker ``addr`` left (lock held), from the watchdog's last verdict on it."""
        verdict = self.watchdog.verdict(addr)
        if verdict == "stopped":
            return "it sent no heartbeat and its process was stopped, so the watchdog killed it; a fresh worker starts"
        if verdict == "hung":
            return "it sent no heartbeat and its process used no CPU (hung), so the watchdog killed it"
        if addr in self._ttl_lost:
            return f"it sent no heartbeat for more than {self._ttl_lost[addr]:g} s (Dask's worker-ttl)"
        return "its process died or was killed"

    def _enforce(self) -> None:
        """The deadlines: a job that waited ``no_worker_fail_s`` with no worker up fails, saying
        why; an embedded cluster with no worker for ``cluster_recreate_s`` (or whose scheduler
        stopped answering) is recreated."""
        now = time.monotonic()
        s = self.settings
        failed: list[Future[Any]] = []
        why: str | None = None
        with self._lock:
            if self._stopping or self.cluster is None:
                return
            ready = [w for w in self._workers.values() if w.ready]
            ok = {"small": bool(ready), "batch": any(w.lane == "batch" for w in ready) if self._lanes else bool(ready)}
            for lane, up in ok.items():
                if up:
                    self._no_worker_since[lane] = None
                elif self._no_worker_since[lane] is None:
                    self._no_worker_since[lane] = now
            for job in list(self._jobs.values()):
                since = self._no_worker_since[job.lane]
                if job.status != "queued" or since is None:
                    continue
                waited = now - max(since, job.queued_since)
                if waited > s.no_worker_fail_s:
                    failed += [f for f in (job.future, job.csv_future) if f is not None]
                    for f in (job.future, job.csv_future):
                        if f is not None:
                            self._by_key.pop(str(f.key), None)
                    job.future = job.csv_future = None
                    self._finish(job, "failed", reason=self._no_worker_reason(waited))
                    self.watchdog.note("job-failed", f"run {job.id} failed: {job.reason}")
            none_since = self._no_worker_since["small"]
            if self.cluster.embedded and self._own_cluster and not self._recreating:
                if self._unreachable_since is not None and now - self._unreachable_since > _UNREACHABLE_S:
                    why = f"its scheduler did not answer for {now - self._unreachable_since:.0f} s"
                elif none_since is not None and now - none_since > s.cluster_recreate_s:
                    why = (
                        f"it had no worker for {now - none_since:.0f} s (CSFILTER_CLUSTER_RECREATE_S = "
                        f"{s.cluster_recreate_s:g})"
                    )
                if why is not None:
                    self._recreating = True
        if self.sweeps is not None:
            since = self._no_worker_since["batch"]
            if since is not None and now - since > s.no_worker_fail_s:
                self.sweeps.fail_waiting(self._no_worker_reason(now - since), s.no_worker_fail_s)
        if failed:
            self._bg(self._cancel_futures, failed)
        if why is not None:
            threading.Thread(target=self._recreate, args=(why,), name="csfilter-jobs-recreate", daemon=True).start()

    def _no_worker_reason(self, waited: float) -> str:
        last = self.watchdog.last_fault
        return (
            f"no worker could run it for {waited:.0f} s (CSFILTER_NO_WORKER_FAIL_S = {self.settings.no_worker_fail_s:g})"
            + (f"; the last fault: {last.message}" if last is not None else "")
        )

    def _cancel_futures(self, futs: list[Future[Any]]) -> None:
        with contextlib.suppress(Exception):
            self.client.cancel(futs, force=True)

    def _recreate(self, why: str) -> None:
        """(thread) Close the embedded cluster and start a fresh one; the jobs it held run again."""
        msg = f"the embedded Dask cluster was recreated: {why}"
        log.error("%s", msg)
        old = self.cluster
        with self._lock:
            self.watchdog.note("cluster-recreated", msg)
            self.recreated += 1
            self._ready_to_send = False
            stamp = _iso(time.time())
            for job in self._jobs.values():
                if job.terminal or (job.future is None and job.csv_future is None):
                    continue  # still pending: sent once the new cluster is up
                for f in (job.future, job.csv_future):
                    if f is not None:
                        self._by_key.pop(str(f.key), None)
                job.future = job.csv_future = None
                job.early_csv = None
                if job.status == "running":
                    job.notes.append(f"{stamp}: {msg}; the job runs again from the start")
                    job.status, job.progress, job.warning = "queued", 0.0, None
                job.queued_since = time.monotonic()
                self._pending.append((job, job.trajectory))
            self._workers = {}
        if self.sweeps is not None:
            self.sweeps.interrupt(msg)
        if old is not None:
            with contextlib.suppress(Exception):
                old.close(fast=True)
        delay = 1.0
        while not self._stopping:
            try:
                cluster = self._start_embedded()
                break
            except Exception as e:
                with self._lock:
                    self.watchdog.note("cluster-failed", f"a fresh embedded cluster could not be started: {e}")
                log.error("a fresh embedded cluster could not be started: %s", e)
                self._monitor_stop.wait(delay)
                delay = min(30.0, 2 * delay)
        else:
            return
        self._attach(cluster)
        with self._lock:
            self._recreating = False
            self._no_worker_since = {"small": None, "batch": None}

    # ------------------------------------------------------------------ health
    def _health_status(
        self, cluster: Any, mono: float, none_since: float | None, short: bool, verdicts: dict[str, str]
    ) -> str:
        """down, starting, degraded (fewer workers ready than expected, one not ok, a recreation) or ok."""
        if self._start_error is not None and cluster is None:
            return "down"
        if cluster is None:
            return "starting"
        if self._unreachable_since is not None or (none_since is not None and mono - none_since > 30):
            return "down"
        if self._recreating or short or any(v != "ok" for v in verdicts.values()):
            return "degraded"
        return "ok"

    def health(self) -> dict[str, Any]:
        """What ``GET /api/health`` reports: the workers (and the watchdog's verdict on each), the
        queues, the oldest unfinished job's age, and the faults seen."""
        with self._lock:
            now, mono = time.time(), time.monotonic()
            cluster = self.cluster
            ws = list(self._workers.values())
            ready = [w for w in ws if w.ready]
            if cluster is None or not cluster.embedded:
                expected = len(ws) if cluster is not None else self.settings.workers + self.settings.small_workers
            else:
                expected = cluster.expected_workers
            live = [j for j in self._jobs.values() if not j.terminal]
            sweeps = [r for r in (self.sweeps.entries() if self.sweeps is not None else []) if not r.terminal]
            created = [j.created for j in live] + [r.created for r in sweeps]
            verdicts = {w.address: self.watchdog.verdict(w.address) for w in ws}
            none_since = self._no_worker_since["small"]
            status = self._health_status(cluster, mono, none_since, len(ready) < expected, verdicts)
            last = self.watchdog.last_fault
            s = self.settings
            return {
                "status": status,
                "workers": {
                    "expected": expected,
                    "registered": len(ws),
                    "ready": len(ready),
                    "busy": sum(1 for w in ready if w.processing),
                    "restarts": self._restarts,
                    "killed": cluster.killed if cluster is not None else 0,
                    "replaced": cluster.replaced if cluster is not None else 0,
                    "no_worker_for_s": None if none_since is None else round(mono - none_since, 1),
                    "list": [_worker_row(w, verdicts[w.address], now) for w in ws],
                },
                "cluster": {
                    **(cluster.describe() if cluster is not None else {"kind": None}),
                    "generation": self.generation,
                    "recreated": self.recreated,
                    "recreating": self._recreating,
                    "error": self._start_error,
                },
                "queue": {
                    "queued": {
                        lane: sum(1 for j in live if j.status == "queued" and j.lane == lane)
                        for lane in ("small", "batch")
                    },
                    "running": sum(1 for j in live if j.status == "running"),
                    "sweeps": {
                        "queued": sum(1 for r in sweeps if r.status == "queued"),
                        "running": sum(1 for r in sweeps if r.status == "running"),
                    },
                },
                "oldest_job_age_s": round(now - min(created), 3) if created else None,
                "last_fault": last.to_dict() if last is not None else None,
                "faults": [f.to_dict() for f in list(self.watchdog.faults)[-10:]],
                "deadlines_s": {
                    "worker_hang": s.worker_hang_s,
                    "worker_replace": s.worker_replace_s,
                    "cluster_recreate": s.cluster_recreate_s,
                    "no_worker_fail": s.no_worker_fail_s,
                },
            }


def _worker_row(w: _WorkerView, verdict: str, now: float) -> dict[str, Any]:
    """One worker as ``/api/health`` lists it."""
    return {
        "address": w.address,
        "name": w.name,
        "lane": w.lane,
        "ready": w.ready,
        "verdict": verdict,
        "tasks": w.processing,
        "pid": w.pid,
        "last_heartbeat_s": round(max(0.0, now - w.last_seen), 3),
    }
