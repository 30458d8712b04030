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

Dask's configuration is honoured (YAML files, ``DASK_*`` variables, ``dask.config.set``). For an
embedded cluster csfilter only fills in, where the user has not set them, a short
``distributed.scheduler.worker-ttl`` (a stopped worker is noticed in seconds rather than Dask's
5 minutes) — see :data:`EMBEDDED_DEFAULTS`.

Every worker prepares itself once, before its first task, in :class:`~app.jobs.tasks.PrepareWorker`
(a ``WorkerPlugin``; it also runs on each replacement worker).
"""

from __future__ import annotations

import contextlib
import logging
import socket
import threading
from dataclasses import dataclass, field
from typing import Any

import dask
from distributed import Client, LocalCluster, Nanny

from csfilter.extensions import ClusterUnavailable

from ..settings import usable_cpus
from .tasks import PrepareWorker

__all__ = ["BATCH", "EMBEDDED_DEFAULTS", "Cluster", "ClusterError"]

log = logging.getLogger("csfilter.jobs")

# The Dask resource that marks a worker as one that takes batch jobs and sweep cells.
BATCH = "batch"
# Dask settings csfilter gives an embedded cluster unless the user's Dask configuration sets them.
# worker-ttl: the scheduler restarts (through its nanny) a worker that has not sent a heartbeat for
# max(worker-ttl, 10 heartbeat intervals = 5 s for ≤ 10 workers), checking every worker-ttl, so a
# stopped worker is found 5-10 s after it stopped, then killed and replaced within 4 s more.
# worker-saturation 1.0: a queued task goes only to a worker with a free thread, so a small run
# never waits on a worker that is busy with a long batch (Dask's default, 1.1, sends a 1-thread
# worker a second task).
EMBEDDED_DEFAULTS: dict[str, Any] = {
    "distributed.scheduler.worker-ttl": "5s",
    "distributed.scheduler.worker-saturation": 1.0,
}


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
    """A connected :class:`distributed.Client`, and the ``LocalCluster`` when embedded."""

    client: Client
    local: LocalCluster | None = None
    expected_workers: int = 0  # embedded: how many workers the cluster keeps
    lanes_fixed: bool | None = None  # embedded: whether there is a small-run lane
    worker_ttl: str = ""
    _closed: bool = field(default=False, repr=False)
    _lock: threading.Lock = field(default_factory=threading.Lock, repr=False)
    _dashboard: tuple[str | None] | None = field(default=None, repr=False)

    @property
    def embedded(self) -> bool:
        return self.local is not None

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
    ) -> Cluster:
        """Start a ``LocalCluster`` of ``workers`` batch worker processes (plus ``small_workers``
        that take only small runs) on 127.0.0.1, and prepare every worker."""
        cpus = usable_cpus()
        threads = threads or max(1, cpus // max(1, workers))
        lanes = small_workers > 0
        cfg = embedded_config()
        # Without a dashboard the scheduler still serves HTTP (health, metrics), by default on
        # Dask's dashboard port 8787: on a free loopback port instead, so it never meets the port
        # of another server on the machine.
        address = cls.dashboard_address(dashboard)
        quiet_http = {"dashboard": False, "dashboard_address": "127.0.0.1:0"} if address is None else None
        with dask.config.set(cfg):
            local = LocalCluster(
                n_workers=workers,
                threads_per_worker=1,
                processes=True,
                host="127.0.0.1",
                dashboard_address=address,
                silence_logs=silence_logs,
                name="csfilter",
                resources={BATCH: 1} if lanes else None,
                env={"NUMBA_NUM_THREADS": str(threads)},
                scheduler_kwargs=quiet_http,
            )
            try:
                template = local.new_spec["options"]
                for i in range(small_workers):
                    opts = {k: v for k, v in template.items() if k != "resources"}
                    opts["env"] = {"NUMBA_NUM_THREADS": "1"}
                    local.worker_spec[f"small-{i}"] = {"cls": Nanny, "options": opts}
                if small_workers:
                    local.scale(len(local.worker_spec))  # starts the lane's workers (the spec changed)
                client = Client(local, set_as_default=False)
                client.wait_for_workers(workers + small_workers, timeout=120)
                ttl = str(dask.config.get("distributed.scheduler.worker-ttl"))
            except BaseException:
                with contextlib.suppress(Exception):
                    local.close()
                raise
        self = cls(client, local, workers + small_workers, lanes, ttl)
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
        """Register the worker plugin: every current worker (and each later one) prepares itself
        and reports its csfilter version; a worker that cannot is an error here, not a failed job."""
        from csfilter import __version__

        name = PrepareWorker.name

        def registered(dask_scheduler: Any = None) -> bool:  # nested: pickled by value for any scheduler
            return name in getattr(dask_scheduler, "worker_plugins", {})

        known = False
        if not self.embedded:
            with contextlib.suppress(Exception):
                known = bool(self.client.run_on_scheduler(registered))
        if known:  # every worker was prepared already (by a server or an earlier command), and so is each new one
            self._check_versions(__version__)
            return
        try:
            replies = self.client.register_plugin(PrepareWorker(), name=PrepareWorker.name)
        except Exception as e:
            raise ClusterError(
                f"the Dask workers could not load csfilter's worker plugin ({type(e).__name__}: {e}); "
                f"install csfilter {__version__} on every worker"
            ) from None
        bad = {w: r for w, r in (replies or {}).items() if isinstance(r, dict) and r.get("status") == "error"}
        if bad:
            raise ClusterError(
                f"{len(bad)} Dask worker(s) could not prepare for csfilter: "
                + "; ".join(f"{w}: {r.get('exception_text') or r.get('exception')}" for w, r in list(bad.items())[:3])
            )
        self._check_versions(__version__)

    def _check_versions(self, version: str) -> None:
        __version__ = version
        versions = self.client.run(_csfilter_version)
        wrong = {w: v for w, v in versions.items() if v != __version__}
        if wrong:
            raise ClusterError(
                f"Dask workers run another csfilter version than this one ({__version__}): "
                + ", ".join(f"{w}: {v}" for w, v in list(wrong.items())[:5])
            )

    # ------------------------------------------------------------------ state
    def has_lanes(self, workers: dict[str, Any] | None = None) -> bool:
        """Whether some worker advertises the batch resource (so batch work can be kept off the others)."""
        if self.lanes_fixed is not None:
            return self.lanes_fixed
        ws = workers if workers is not None else self.client.scheduler_info(n_workers=-1).get("workers", {})
        return any((w.get("resources") or {}).get(BATCH) for w in ws.values())

    def close(self) -> None:
        """Close the client, and the embedded cluster with its worker processes (idempotent)."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
        with contextlib.suppress(Exception):
            self.client.close(timeout=10)
        if self.local is not None:
            with contextlib.suppress(Exception):
                self.local.close(timeout=20)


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
) -> Cluster:
    """Connect to ``address`` if given (an existing cluster), else start an embedded one."""
    if address:
        return Cluster.connect(address)
    return Cluster.embedded_cluster(workers=workers, small_workers=small_workers, threads=threads, dashboard=dashboard)
