"""The Dask cluster every job runs on: an embedded ``LocalCluster``, or an existing scheduler.

Embedded (the default): worker processes on this machine, sized to the CPUs this process may use
— the smallest of the host's CPUs, the CPU affinity mask and the cgroup CPU quota, so that a
2-CPU container on a 64-core host starts 2 workers' worth, not 64. Each worker runs one task at a
time (``threads_per_worker=1``) and gives the engine's own thread pool its share of the cores
(``NUMBA_NUM_THREADS``), so concurrent jobs share the cores instead of oversubscribing them.

Lanes: when the server keeps a small-run lane (``CSFILTER_SMALL_WORKERS``), the batch workers
advertise the Dask resource ``batch=1`` and every large job or sweep cell asks for it; the lane's
own workers do not have it, so a long batch can never occupy them, while a small run (which asks
for nothing) goes to whichever worker is free first. On an existing cluster the same holds if its
workers were started with ``dask worker … --resources batch=1``; without such workers there are
no lanes and small runs only go first in the queue (Dask priorities).

Outgrown: ``--scheduler tcp://HOST:8786`` (or ``CSFILTER_SCHEDULER``) connects to a cluster
started with Dask's own ``dask scheduler`` / ``dask worker`` commands. Every worker must have
the same csfilter installed; this is checked when connecting.

Dask's configuration is honoured (YAML files, ``DASK_*`` variables, ``dask.config.set``); for an
embedded cluster csfilter only fills in :data:`EMBEDDED_DEFAULTS` where the user has not set them.

Workers that keep their heartbeat. An embedded worker loads the kernels before it registers
(the :mod:`app.jobs.preload` preload), so it is never registered and silent. Dask's
``worker-ttl`` keeps its default (5 minutes), a backstop: a short one restarts workers that are
only starved on a loaded machine, and the restart itself times out ("nanny worker(s) did not
shut down within 30s"). Instead :meth:`Cluster.tend` — called twice a second by the job manager,
or by :meth:`Cluster.watch` for a command — looks at a silent worker's process
(:mod:`app.jobs.watchdog`): a stopped or hung one is killed and its nanny starts a fresh one, a
starved one is left alone. A worker slot left empty — a nanny that gave up (a restart that timed
out makes the scheduler drop the worker and close it, and nothing in Dask then replaces it), or a
worker process that does not get anywhere for ``replace_s`` — is started afresh: a failed
restart leads to a fresh worker, not to none. A worker only slow to start is waited for.

Every worker also runs :class:`~app.jobs.tasks.PrepareWorker` (a ``WorkerPlugin``, on each
replacement too): it reports the worker ready, preparing it first in the background where no
preload did (a cluster of your own).
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import contextlib
import logging
import os
import signal
import socket
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import dask
from distributed import Client, LocalCluster, Nanny
from distributed.core import Status

from csfilter.extensions import ClusterUnavailable

from ..settings import usable_cpus
from .procs import KILL_NOISE, abandon, kill, load_text, quiet
from .tasks import PrepareWorker
from .watchdog import Watchdog

__all__ = ["BATCH", "EMBEDDED_DEFAULTS", "Cluster", "ClusterError"]

log = logging.getLogger("csfilter.jobs")

# The Dask resource that marks a worker as one that takes batch jobs and sweep cells.
BATCH = "batch"
# Dask settings csfilter gives an embedded cluster unless the user's Dask configuration sets them.
# worker-saturation 1.0: a queued task goes only to a worker with a free thread, so a small run
# never waits on a worker that is busy with a long batch (Dask's default, 1.1, sends a 1-thread
# worker a second task). worker-ttl is left at Dask's default (see the module docstring).
EMBEDDED_DEFAULTS: dict[str, Any] = {
    "distributed.scheduler.worker-saturation": 1.0,
}
PRELOAD = f"{__package__}.preload"  # the name this package has here: app (a checkout) or csfilter_app
START_TIMEOUT_S = 300.0
"""Longest wait for the embedded cluster's workers at start. Each loads the kernels before it
registers: seconds from a warm cache, minutes when the machine is loaded."""
WAIT_SLICE_S = 0.5
"""The wait for the workers at start is taken in slices this long, so that a server told to stop
meanwhile stops waiting (``embedded_cluster``'s ``cancel``)."""


class ClusterError(ClusterUnavailable):
    """The cluster could not be started or reached, or its workers cannot run csfilter."""


# --------------------------------------------------------------------------- the cluster
def _user_sets(key: str) -> bool:
    """Whether the user's Dask configuration sets ``key`` (YAML, environment, or dask.config.set)."""
    if dask.config.get(key, default=None, config=dask.config.collect()) is not None:
        return True
    shipped = dask.config.get(key, default=None, config=dask.config.merge(*dask.config.defaults))
    return bool(dask.config.get(key, default=None) != shipped)


def embedded_config() -> dict[str, Any]:
    """:data:`EMBEDDED_DEFAULTS` without the keys the user's Dask configuration already sets."""
    return {k: v for k, v in EMBEDDED_DEFAULTS.items() if not _user_sets(k)}


@dataclass
class Cluster:
    """A connected :class:`distributed.Client`, and the ``LocalCluster`` when embedded.

    replace_s : an embedded worker slot without a registered worker for this long is started
    afresh (sooner when its nanny has given up); hang_s : a silent worker whose process used no
    CPU for this long is hung (see :mod:`app.jobs.watchdog`)."""

    client: Client
    local: LocalCluster | None = None
    expected_workers: int = 0  # embedded: how many workers the cluster keeps
    lanes_fixed: bool | None = None  # embedded: whether there is a small-run lane
    worker_ttl: str = ""
    replace_s: float = 60.0
    hang_s: float = 30.0
    watchdog: Watchdog = field(init=False)
    replaced: int = 0  # worker slots started afresh
    killed: int = 0  # stopped or hung workers killed
    _closed: bool = field(default=False, repr=False)
    _lock: threading.Lock = field(default_factory=threading.Lock, repr=False)
    _dashboard: tuple[str | None] | None = field(default=None, repr=False)
    _missing: dict[str, float] = field(default_factory=dict, repr=False)  # slot → since when it has no worker
    # slot → (pid, CPU s, when the CPU time last advanced) of the worker process starting in it
    _starting: dict[str, tuple[int, float, float]] = field(default_factory=dict, repr=False)
    _reopening: dict[str, concurrent.futures.Future[None]] = field(default_factory=dict, repr=False)
    _watcher: threading.Thread | None = field(default=None, repr=False)
    _stop_watch: threading.Event = field(default_factory=threading.Event, repr=False)

    def __post_init__(self) -> None:
        self.watchdog = Watchdog(self.hang_s)

    @property
    def embedded(self) -> bool:
        return self.local is not None

    @property
    def closed(self) -> bool:
        return self._closed

    @property
    def scheduler_address(self) -> str:
        rpc = self.client.scheduler
        return str(rpc.address) if rpc is not None else ""

    @property
    def dashboard_link(self) -> str | None:
        """Dask's dashboard URL, asked once: for a remote cluster the client asks the scheduler
        (a round trip), and the job manager describes the cluster with its lock held."""
        if self._dashboard is None:
            try:
                link = self.client.dashboard_link
            except Exception:  # no dashboard (bokeh missing, or disabled)
                link = None
            self._dashboard = (str(link) if link else None,)
        return self._dashboard[0]

    def describe(self) -> dict[str, Any]:
        return {
            "kind": "embedded" if self.embedded else "remote",
            "scheduler": self.scheduler_address,
            "dashboard": self.dashboard_link,
            "worker_ttl": self.worker_ttl,
        }

    # ------------------------------------------------------------------ start
    @staticmethod
    def dashboard_address(address: str | None) -> str | None:
        """``address`` (host:port), or the same host on a free port if that port is taken — so a
        second server on the machine does not collide with the first one's dashboard."""
        if not address:
            return None
        host, _, port = address.rpartition(":")
        with contextlib.closing(socket.socket(socket.AF_INET, socket.SOCK_STREAM)) as s:
            try:
                s.bind((host or "127.0.0.1", int(port)))
            except (OSError, ValueError):
                return f"{host or '127.0.0.1'}:0"
        return address

    @classmethod
    def embedded_cluster(
        cls,
        *,
        workers: int,
        small_workers: int = 0,
        threads: int | None = None,
        dashboard: str | None = "127.0.0.1:8787",
        silence_logs: int = logging.WARNING,
        start_timeout: float = START_TIMEOUT_S,
        replace_s: float = 60.0,
        hang_s: float = 30.0,
        cancel: threading.Event | None = None,
    ) -> Cluster:
        """Start a ``LocalCluster`` of ``workers`` batch worker processes (plus ``small_workers``
        that take only small runs) on 127.0.0.1, each preloaded with the kernels. Once ``cancel``
        is set (the server is stopping) the wait for the workers ends within WAIT_SLICE_S and the
        cluster is closed: a Ctrl-C reaches the whole process group, so workers still starting
        die with it and would never register."""
        cpus = usable_cpus()
        threads = threads or max(1, cpus // max(1, workers))
        lanes = small_workers > 0
        cfg = embedded_config()
        # Without a dashboard the scheduler still serves HTTP (health, metrics), by default on
        # Dask's dashboard port 8787: on a free loopback port instead, so it never meets the port
        # of another server on the machine.
        address = cls.dashboard_address(dashboard)
        quiet_http = {"dashboard": False, "dashboard_address": "127.0.0.1:0"} if address is None else None
        n = workers + small_workers
        with dask.config.set(cfg):
            # No worker at first, so that this returns at once; the workers are then added to the
            # spec and waited for with a timeout (a LocalCluster started with its workers waits for
            # them without one, and a worker that never starts would hang the caller for good).
            local = LocalCluster(
                n_workers=0,
                threads_per_worker=1,
                processes=True,
                host="127.0.0.1",
                dashboard_address=address,
                silence_logs=silence_logs,
                name="csfilter",
                resources={BATCH: 1} if lanes else None,
                env={"NUMBA_NUM_THREADS": str(threads)},
                preload=[PRELOAD],
                scheduler_kwargs=quiet_http,
            )
            client: Client | None = None
            try:
                # The client before the workers: made after them, it would wait for them itself
                # (seconds), where a stopping server could not cut the wait short.
                client = Client(local, set_as_default=False)
                for _ in range(workers):
                    local.worker_spec.update(local.new_worker_spec())
                template = local.new_spec["options"]
                for i in range(small_workers):
                    opts = {k: v for k, v in template.items() if k != "resources"}
                    opts["env"] = {"NUMBA_NUM_THREADS": "1"}
                    local.worker_spec[f"small-{i}"] = {"cls": Nanny, "options": opts}
                local.scale(len(local.worker_spec))  # starts them (the spec changed)
                _wait_for_workers(client, n, start_timeout, cancel)
                ttl = str(dask.config.get("distributed.scheduler.worker-ttl"))
            except BaseException:
                if cancel is not None and cancel.is_set():
                    abandon(client, local)
                else:
                    with contextlib.suppress(Exception):
                        local.close()
                raise
        assert client is not None
        self = cls(client, local, n, lanes, ttl, replace_s=replace_s, hang_s=hang_s)
        if address is None:
            self._dashboard = (None,)  # its HTTP server serves no dashboard
        self._prepare()
        return self

    @classmethod
    def connect(cls, address: str, *, timeout: float = 30.0) -> Cluster:
        """Connect to an existing scheduler and check that its workers can run csfilter."""
        try:
            client = Client(address, timeout=timeout, set_as_default=False)
        except (OSError, TimeoutError) as e:
            raise ClusterError(f"could not connect to the Dask scheduler at {address}: {e}") from None

        def scheduler_ttl(dask_scheduler: Any = None) -> str:  # nested: pickled by value for any scheduler
            t = getattr(dask_scheduler, "worker_ttl", None)
            return f"{t:g}s" if t else ""

        try:
            ttl = str(client.run_on_scheduler(scheduler_ttl))
        except Exception:
            ttl = ""
        self = cls(client, None, 0, None, ttl)
        try:
            self._prepare()
        except BaseException:
            self.close()
            raise
        return self

    def _prepare(self) -> None:
        """Register the worker plugin: every current worker (and each later one) reports itself
        ready and its csfilter version; a worker that cannot run csfilter is an error here, with
        its true reason, not a failed job."""
        from csfilter import __version__

        name = PrepareWorker.name

        def registered(dask_scheduler: Any = None) -> bool:  # nested: pickled by value for any scheduler
            return name in getattr(dask_scheduler, "worker_plugins", {})

        known = False
        if not self.embedded:
            with contextlib.suppress(Exception):
                known = bool(self.client.run_on_scheduler(registered))
        if not known:  # else every worker was prepared already (by a server or an earlier command)
            try:
                replies = self.client.register_plugin(PrepareWorker(), name=PrepareWorker.name)
            except Exception as e:
                raise ClusterError(_plugin_failure(e, __version__)) from None
            bad = {w: r for w, r in (replies or {}).items() if isinstance(r, dict) and r.get("status") == "error"}
            if bad:
                raise ClusterError(
                    f"{len(bad)} Dask worker(s) could not prepare for csfilter: "
                    + "; ".join(
                        f"{w}: {r.get('exception_text') or r.get('exception')}" for w, r in list(bad.items())[:3]
                    )
                )
        self._check_versions(__version__)

    def _check_versions(self, version: str) -> None:
        """Every worker runs this csfilter version; else a ClusterError that tells a worker without
        csfilter, one with another version and one that did not answer apart."""
        try:
            versions = self.client.run(_csfilter_version, on_error="return")
        except Exception as e:
            raise ClusterError(_plugin_failure(e, version)) from None
        missing = {w: v for w, v in versions.items() if isinstance(v, ImportError)}
        failed = {w: v for w, v in versions.items() if isinstance(v, BaseException) and w not in missing}
        wrong = {w: v for w, v in versions.items() if isinstance(v, str) and v != version}
        if missing:
            raise ClusterError(
                f"csfilter is not installed on {len(missing)} Dask worker(s) "
                f"({', '.join(list(missing)[:3])}: {next(iter(missing.values()))}); install csfilter {version} "
                "on every worker"
            )
        if wrong:
            raise ClusterError(
                f"Dask workers run another csfilter version than this one ({version}): "
                + ", ".join(f"{w}: {v}" for w, v in list(wrong.items())[:5])
            )
        if failed:
            w, err = next(iter(failed.items()))
            raise ClusterError(
                f"{len(failed)} Dask worker(s) did not answer the version check ({w}: {type(err).__name__}: {err}); "
                "a worker that is busy or starved answers late, one that was restarted meanwhile not at all: retry"
            )

    # ------------------------------------------------------------------ state
    def has_lanes(self, workers: dict[str, Any] | None = None) -> bool:
        """Whether some worker advertises the batch resource (so batch work can be kept off the others)."""
        if self.lanes_fixed is not None:
            return self.lanes_fixed
        ws = workers if workers is not None else self.client.scheduler_info(n_workers=-1).get("workers", {})
        return any((w.get("resources") or {}).get(BATCH) for w in ws.values())

    def worker_pids(self) -> dict[str, int]:
        """Embedded: each worker's address → the pid of its process, as its nanny knows it."""
        out: dict[str, int] = {}
        if self.local is None:
            return out
        for nanny in list(self.local.workers.values()):
            addr, pid = getattr(nanny, "worker_address", None), getattr(nanny, "pid", None)
            if addr and pid:
                out[str(addr)] = int(pid)
        return out

    # ------------------------------------------------------------------ tending
    def tend(self, workers: Mapping[str, Any], now: float | None = None) -> None:
        """One look at the workers (``workers``: ``scheduler_info()["workers"]``): on the embedded
        cluster, kill the stopped and hung ones (their nannies start fresh ones) and start afresh
        the worker slots left empty; elsewhere only the verdicts are kept (for /api/health)."""
        if self._closed:
            return
        now = time.time() if now is None else now
        pids = self.worker_pids()
        seen = {
            str(addr): (pids.get(str(addr)), max(0.0, now - float(w.get("last_seen") or now)))
            for addr, w in workers.items()
        }
        for _addr, pid, why in self.watchdog.look(now, seen):
            if pid in pids.values():  # only ever a worker process of this cluster
                log.warning("%s", why)
                with contextlib.suppress(ProcessLookupError, PermissionError):
                    os.kill(pid, signal.SIGKILL)
                    self.killed += 1
        if self.local is not None:
            self._tend_slots({str(w.get("name")) for w in workers.values()}, now)

    def _tend_slots(self, registered: set[str], now: float) -> None:
        """Start afresh each worker slot that has no registered worker and whose nanny gave up, or
        whose worker process is gone, stopped, or has used no CPU for ``replace_s`` (a worker that
        is only slow to start — importing, loading the kernels on a loaded machine — is waited for)."""
        local = self.local
        assert local is not None
        for name in list(local.worker_spec):
            key = str(name)
            if key in registered:
                self._missing.pop(key, None)
                self._starting.pop(key, None)
                continue
            since = self._missing.setdefault(key, now)
            busy = self._reopening.get(key)
            if busy is not None and not busy.done():
                continue
            nanny = local.workers.get(name)
            gave_up = nanny is None or getattr(nanny, "status", None) in _GAVE_UP
            waited = now - since
            stalled = self._start_stalled(key, getattr(nanny, "pid", None), now)
            if (gave_up and waited > _GAVE_UP_GRACE_S) or (waited > self.replace_s and stalled):
                why = (
                    f"worker slot {key} had no worker for {waited:.0f} s "
                    + ("(its nanny gave up)" if gave_up else f"(its worker process {stalled})")
                    + ": a fresh worker was started"
                )
                log.warning("%s", why)
                self.watchdog.note("slot-reopened", why)
                self.replaced += 1
                self._missing[key] = now  # a fresh wait for the fresh worker
                self._starting.pop(key, None)
                loop: Any = local.loop
                self._reopening[key] = asyncio.run_coroutine_threadsafe(self._reopen(name), loop.asyncio_loop)

    def _start_stalled(self, key: str, pid: int | None, now: float) -> str:
        """Why the worker process starting in slot ``key`` is not getting anywhere ("" while it is:
        it runs and its CPU time advances, however slowly)."""
        if not pid:
            return "is gone"
        state, cpu = self.watchdog.look_at(int(pid))
        if state != "running":
            return "is gone" if state == "gone" else "is stopped"
        seen = self._starting.get(key)
        if seen is None or seen[0] != pid or (cpu is not None and cpu > seen[1]):
            self._starting[key] = (int(pid), cpu if cpu is not None else 0.0, now)
            return ""
        return f"used no CPU for {now - seen[2]:.0f} s" if now - seen[2] > self.replace_s else ""

    async def _reopen(self, name: Any) -> None:
        """(the cluster's event loop) Close slot ``name``'s nanny if it has one, then let the
        ``LocalCluster`` start the worker its spec still asks for."""
        local = self.local
        assert local is not None
        nanny = local.workers.pop(name, None)
        if nanny is not None:
            pid = getattr(nanny, "pid", None)
            with contextlib.suppress(Exception):
                await asyncio.wait_for(nanny.close(timeout=5, reason="csfilter-reopen"), 10)
            if pid:
                with contextlib.suppress(ProcessLookupError, PermissionError):
                    os.kill(int(pid), signal.SIGKILL)
        if name in local.worker_spec and not self._closed:
            with contextlib.suppress(Exception):
                await local._correct_state()

    def watch(
        self,
        period: float = 0.5,
        *,
        no_worker_s: float | None = None,
        on_no_worker: Callable[[str], None] | None = None,
    ) -> None:
        """Tend the cluster from a thread of its own, until :meth:`close` (for commands; the
        server's job manager tends it from its own monitor). With no worker registered for
        ``no_worker_s`` (or the scheduler silent as long), ``on_no_worker(why)`` is called once."""

        def loop() -> None:
            none_since: float | None = None
            while not self._stop_watch.wait(period):
                try:
                    info = self.client.scheduler_info(n_workers=-1).get("workers", {})
                except Exception:
                    info = {}
                else:
                    self.tend(info)
                if info:
                    none_since = None
                    continue
                now = time.monotonic()
                none_since = none_since or now
                if no_worker_s is not None and on_no_worker is not None and now - none_since > no_worker_s:
                    last = self.watchdog.last_fault
                    on_no_worker(
                        f"the Dask cluster had no worker for {now - none_since:.0f} s (CSFILTER_NO_WORKER_FAIL_S)"
                        + (f"; the last fault: {last.message}" if last is not None else "")
                    )
                    return

        self._watcher = threading.Thread(target=loop, name="csfilter-cluster-watch", daemon=True)
        self._watcher.start()

    def close(self, *, fast: bool = False) -> None:
        """Close the client, and the embedded cluster with its worker processes (idempotent).

        ``fast`` (an interrupted command, a server stopping, a cluster recreated): the worker
        processes are killed first, so nothing waits for a task to finish or a busy worker to
        answer; finished results are already with the caller. Either way no worker process is
        left: one still alive after the close is killed."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
        self._stop_watch.set()
        pids = list(self.worker_pids().values())
        with quiet(KILL_NOISE) if fast else contextlib.nullcontext():
            if fast:
                kill(pids)
            with contextlib.suppress(Exception):
                self.client.close(timeout=3 if fast else 10)
            if self.local is not None:
                with contextlib.suppress(Exception):
                    self.local.close(timeout=3 if fast else 20)
            kill(pids, wait=2.0)
        if self._watcher is not None and self._watcher is not threading.current_thread():
            self._watcher.join(2)


_GAVE_UP = frozenset({Status.closed, Status.closing, Status.failed, Status.closing_gracefully})
_GAVE_UP_GRACE_S = 5.0  # a nanny that is closing may still be restarting its worker


def _wait_for_workers(client: Any, n: int, timeout: float, cancel: threading.Event | None) -> None:
    """Until ``n`` workers registered, in slices of WAIT_SLICE_S: ClusterError after ``timeout``
    s, or at once when ``cancel`` is set (the server is stopping)."""
    deadline = time.monotonic() + timeout
    while True:
        try:
            client.wait_for_workers(n, timeout=max(0.05, min(WAIT_SLICE_S, deadline - time.monotonic())))
            return
        except TimeoutError:
            if cancel is not None and cancel.is_set():
                raise ClusterError("the server is stopping: the embedded Dask cluster's start was abandoned") from None
            if time.monotonic() < deadline:
                continue
            got = len(client.scheduler_info(n_workers=-1).get("workers", {}))
            raise ClusterError(
                f"the embedded Dask cluster started {got} of its {n} workers within {timeout:g} s; "
                f"each loads the filter kernels before it registers, and this machine is loaded "
                f"({load_text()}); retry, or start fewer workers (--workers, CSFILTER_WORKERS)"
            ) from None


def _plugin_failure(e: BaseException, version: str) -> str:
    """The true reason csfilter's worker plugin or version check failed on a cluster."""
    if isinstance(e, ImportError) or "No module named" in str(e):
        return (
            f"the Dask workers cannot import csfilter ({type(e).__name__}: {e}); install csfilter {version} "
            "on every worker"
        )
    if isinstance(e, (OSError, TimeoutError)) or type(e).__name__ in ("CommClosedError", "StreamClosedError"):
        return (
            f"a Dask worker left or did not answer while it was being prepared ({type(e).__name__}: {e}); "
            f"workers that are restarted or starved on a loaded machine ({load_text()}) answer late: retry"
        )
    return f"the Dask workers could not be prepared for csfilter ({type(e).__name__}: {e})"


def _csfilter_version() -> str:
    from csfilter import __version__

    return __version__


def start(
    address: str | None,
    *,
    workers: int = 1,
    small_workers: int = 0,
    threads: int | None = None,
    dashboard: str | None = "127.0.0.1:8787",
    replace_s: float = 60.0,
    hang_s: float = 30.0,
    cancel: threading.Event | None = None,
) -> Cluster:
    """Connect to ``address`` if given (an existing cluster), else start an embedded one (given up
    once ``cancel`` is set)."""
    if address:
        return Cluster.connect(address)
    return Cluster.embedded_cluster(
        workers=workers,
        small_workers=small_workers,
        threads=threads,
        dashboard=dashboard,
        replace_s=replace_s,
        hang_s=hang_s,
        cancel=cancel,
    )
