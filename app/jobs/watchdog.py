"""The worker watchdog: tells a stopped or hung worker from a slow one, and keeps the faults it saw.

A missed heartbeat says only that the scheduler has not heard from a worker. On a loaded machine
that is most often a worker that is merely starved of CPU (or busy in a long compiled block), and
restarting it then costs far more than waiting: the restart itself is slow, may time out, and
leaves the cluster with no worker at all. So a worker whose heartbeats stop is *looked at*, by its
process, before anything is done:

- its process is gone: it died (the nanny restarts it; the watchdog notes it);
- its process is stopped (``SIGSTOP``, a debugger): it can answer nothing until someone resumes
  it, so it is killed at once and its nanny starts a fresh one;
- its process runs and its CPU time advances: it is alive, only slow — it is left alone, and shown
  as ``slow`` in ``/api/health``;
- its process runs but has used no CPU for ``hang_s`` while its heartbeats were silent: it is
  hung (a deadlock), and is killed like a stopped one.

The process is known on the embedded cluster, whose workers are this server's own child
processes (the nanny reports each one's pid). On a cluster of your own the watchdog cannot see
the processes: Dask's ``worker-ttl`` decides there, as configured.

Every fault — a worker lost, stopped, hung, replaced, a slot reopened, the cluster recreated, a
job failed for want of a worker — is kept (the last :data:`KEEP`) for ``GET /api/health`` and the
reasons jobs fail with.
"""

from __future__ import annotations

import datetime as _dt
import time
from collections import deque
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import psutil  # type: ignore[import-untyped]  # a dependency of distributed

__all__ = ["KEEP", "SUSPECT_S", "Fault", "Watchdog", "probe"]

SUSPECT_S = 2.0
"""Heartbeat silence (s) after which a worker's process is looked at: four missed heartbeats at
Dask's interval of 0.5 s. Looking costs one ``/proc`` read; it decides nothing by itself."""
KEEP = 50
"""Faults kept for ``/api/health``."""


def _iso(t: float) -> str:
    return _dt.datetime.fromtimestamp(t, _dt.UTC).isoformat(timespec="milliseconds").replace("+00:00", "Z")


@dataclass(frozen=True)
class Fault:
    """Something that went wrong with the cluster, when (epoch s) and on which worker."""

    at: float
    kind: str
    message: str
    worker: str | None = None

    def to_dict(self) -> dict[str, Any]:
        return {"at": _iso(self.at), "kind": self.kind, "message": self.message, "worker": self.worker}


def probe(pid: int) -> tuple[str, float | None]:
    """``(state, cpu_s)`` of process ``pid``: state ``running`` (or sleeping), ``stopped`` or
    ``gone`` (no such process, or a zombie); cpu_s its user + system CPU seconds (None if unknown)."""
    try:
        p = psutil.Process(pid)
        with p.oneshot():
            status = p.status()
            t = p.cpu_times()
    except (psutil.NoSuchProcess, psutil.ZombieProcess):
        return "gone", None
    except psutil.AccessDenied:
        return "running", None
    if status in (psutil.STATUS_ZOMBIE, psutil.STATUS_DEAD):
        return "gone", None
    cpu = float(t.user + t.system)
    if status in (psutil.STATUS_STOPPED, psutil.STATUS_TRACING_STOP):
        return "stopped", cpu
    return "running", cpu


@dataclass
class _Seen:
    pid: int | None
    progressed_at: float  # when it last heartbeated or its CPU time last advanced
    cpu: float | None = None
    verdict: str = "ok"
    noted: bool = False  # this episode of silence has been noted as a fault
    killed: bool = False


class Watchdog:
    """Verdicts on the workers from their heartbeats and their processes; the faults seen.

    ``look`` is called by the job manager's monitor (twice a second) with every worker's pid (None
    when unknown: a remote cluster) and heartbeat silence; it returns the workers to kill. Not
    thread-safe: the manager calls it with its lock held."""

    def __init__(
        self, hang_s: float, *, suspect_s: float = SUSPECT_S, look_at: Callable[[int], tuple[str, float | None]] = probe
    ):
        self.hang_s = hang_s
        self.suspect_s = suspect_s
        self.look_at = look_at
        self.faults: deque[Fault] = deque(maxlen=KEEP)
        self._seen: dict[str, _Seen] = {}

    def note(self, kind: str, message: str, worker: str | None = None, at: float | None = None) -> Fault:
        f = Fault(time.time() if at is None else at, kind, message, worker)
        self.faults.append(f)
        return f

    @property
    def last_fault(self) -> Fault | None:
        return self.faults[-1] if self.faults else None

    def verdict(self, address: str) -> str:
        """``ok``, ``late`` (silent, process unknown), ``slow``, ``stopped``, ``hung`` or ``gone``."""
        s = self._seen.get(address)
        return "ok" if s is None else s.verdict

    def look(self, now: float, workers: Mapping[str, tuple[int | None, float]]) -> list[tuple[str, int, str]]:
        """Update the verdicts; return ``(address, pid, why)`` for each worker to kill now."""
        kill: list[tuple[str, int, str]] = []
        for gone in set(self._seen) - set(workers):
            del self._seen[gone]
        for addr, (pid, silent) in workers.items():
            s = self._seen.get(addr)
            if s is None or s.pid != pid:
                s = self._seen[addr] = _Seen(pid, now)
            if silent <= self.suspect_s:
                s.verdict, s.progressed_at, s.cpu, s.noted = "ok", now, None, False
                continue
            if pid is None:
                s.verdict = "late"
                continue
            state, cpu = self.look_at(pid)
            if state == "gone":
                s.verdict = "gone"
                if not s.noted:
                    s.noted = True
                    self.note("worker-died", f"worker {addr}: its process {pid} has exited", addr, now)
            elif state == "stopped":
                s.verdict = "stopped"
                if not s.killed:
                    s.killed = s.noted = True
                    why = (
                        f"worker {addr} sent no heartbeat for {silent:.1f} s and its process {pid} is stopped "
                        "(SIGSTOP or a debugger): it was killed and its nanny starts a fresh worker"
                    )
                    self.note("worker-stopped", why, addr, now)
                    kill.append((addr, pid, why))
            else:
                if cpu is not None and (s.cpu is None or cpu > s.cpu):
                    if s.cpu is not None:
                        s.progressed_at = now
                    s.cpu = cpu
                if cpu is not None and now - s.progressed_at > self.hang_s:
                    s.verdict = "hung"
                    if not s.killed:
                        s.killed = s.noted = True
                        why = (
                            f"worker {addr} sent no heartbeat for {silent:.1f} s and its process {pid} used no CPU "
                            f"for {now - s.progressed_at:.0f} s (hung): it was killed and its nanny starts a fresh worker"
                        )
                        self.note("worker-hung", why, addr, now)
                        kill.append((addr, pid, why))
                else:
                    s.verdict = "slow"
                    if not s.noted and silent > 2 * self.suspect_s:
                        s.noted = True
                        self.note(
                            "worker-slow",
                            f"worker {addr} sent no heartbeat for {silent:.1f} s, but its process {pid} runs and "
                            "uses CPU (starved by other processes, or in a long block): kept",
                            addr,
                            now,
                        )
        return kill
