"""The app's settings, read once from ``CSFILTER_*`` environment variables by one loader.

Every limit that protects the server lives here, with its default and the variable that changes
it: the REST jobs' and workers' in :class:`Settings`, the live dashboard's (``CSFILTER_LIVE_*``,
each a positive number) in :class:`LiveSettings`, which is ``Settings.live``. Sizes accept a plain
number of bytes or a k/M/G suffix (powers of 1024: ``16M``); counts and work accept
``5e9``-style numbers. A bad value stops the server at start-up with the variable's name in the
message, rather than being ignored. The default worker count follows the CPUs this process may
use (:func:`usable_cpus`: affinity and cgroup quota), counted here so that the settings, which
every part of the app reads, import nothing of the app.

"Work" is particle-steps: particles × steps × trials × (filter, model) pairs. The default
per-request budget of 5e9 is a few minutes of one worker at the engine's speed (``csfilter sweep
--bench`` prints particle-steps per second; the README's performance section lists them).
"""

from __future__ import annotations

import dataclasses
import math
import os
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

__all__ = ["LiveSettings", "Settings", "SettingsError", "cgroup_cpu_limit", "usable_cpus"]

_SUFFIX = {"k": 1 << 10, "m": 1 << 20, "g": 1 << 30}


class SettingsError(ValueError):
    """An environment variable holds a value that is not allowed."""


def _s(
    env: str, default: float | str, help: str, *, kind: str = "float", lo: float = 0.0, positive: bool = False
) -> Any:
    return field(default=default, metadata={"env": env, "help": help, "kind": kind, "lo": lo, "positive": positive})


def _live(env: str, default: float, help: str, kind: str = "float") -> Any:
    return _s(env, default, help, kind=kind, positive=True)


@dataclass(frozen=True)
class LiveSettings:
    """Limits of the live dashboard; each can be set with its ``CSFILTER_LIVE_*`` variable (a
    positive number)."""

    max_sessions: int = _live("CSFILTER_LIVE_MAX_SESSIONS", 16, "live sessions (browser tabs) at once", "int")
    max_followers: int = _live(
        "CSFILTER_LIVE_MAX_FOLLOWERS", 300, "read-only viewers (follow links) of all sessions together", "int"
    )
    grace_s: float = _live("CSFILTER_LIVE_GRACE_S", 30.0, "a session whose tab closed is dropped after this, s")
    idle_s: float = _live(
        "CSFILTER_LIVE_IDLE_S", 4 * 3600.0, "a session whose tab sent nothing for this long is dropped, s"
    )
    max_particles: int = _live("CSFILTER_LIVE_MAX_PARTICLES", 100_000, "particles per filter in the dashboard", "int")
    max_particle_states: int = _live(
        "CSFILTER_LIVE_MAX_PARTICLE_STATES", 200_000, "particles × (filter, model) pairs × trials of one session", "int"
    )
    max_steps: int = _live("CSFILTER_LIVE_MAX_STEPS", 20_000, "steps of one dashboard run", "int")
    max_trials: int = _live("CSFILTER_LIVE_MAX_TRIALS", 50, "trials of one dashboard run (the 10–90 % band)", "int")
    fps: float = _live("CSFILTER_LIVE_FPS", 30.0, "frames per second sent to a playing page")
    follower_fps: float = _live("CSFILTER_LIVE_FOLLOWER_FPS", 4.0, "3-D scene redraws per second for read-only viewers")
    chunk_s: float = _live(
        "CSFILTER_LIVE_CHUNK_S", 0.12, "longest engine computation between two looks at new commands, s"
    )
    reap_every_s: float = _live(
        "CSFILTER_LIVE_REAP_EVERY_S", 5.0, "how often closed and idle sessions are looked for, s"
    )
    retry_s: float = _live("CSFILTER_LIVE_RETRY_S", 5.0, "a tab refused for capacity tries again after this, s")

    @classmethod
    def from_env(cls, environ: Mapping[str, str] | None = None) -> LiveSettings:
        """Settings from ``environ`` (default ``os.environ``); unset variables keep their default."""
        return cls(**_load(cls, os.environ if environ is None else environ))


@dataclass(frozen=True)
class Settings:
    """Limits and worker settings (see the module docstring; units in each name)."""

    scheduler: str = _s(
        "CSFILTER_SCHEDULER",
        "",
        "address of an existing Dask scheduler (tcp://HOST:8786) to run every job on; empty: an embedded cluster of worker processes on this machine",
        kind="str",
    )
    workers: int = _s(
        "CSFILTER_WORKERS",
        0,
        "embedded cluster: worker processes running batch jobs and sweep cells (0: usable CPUs − 1, at least 1)",
        kind="int",
    )
    small_workers: int = _s(
        "CSFILTER_SMALL_WORKERS",
        1,
        "embedded cluster: extra worker processes that take only small runs, so these answer at once even while long batches fill the other workers",
        kind="int",
    )
    dask_dashboard: str = _s(
        "CSFILTER_DASK_DASHBOARD",
        "127.0.0.1:8787",
        "embedded cluster: address of Dask's dashboard (another free port is taken if it is in use; none: no dashboard)",
        kind="str",
    )
    sync_work: float = _s("CSFILTER_SYNC_WORK", 2e6, "runs with at most this work answer 200 with the result at once")
    sync_timeout_s: float = _s(
        "CSFILTER_SYNC_TIMEOUT_S", 10.0, "a small run not finished by then (busy workers) answers 202 instead"
    )
    max_work: float = _s(
        "CSFILTER_MAX_WORK", 5e9, "work budget of one request (particles × steps × trials × pairs)", lo=1.0
    )
    max_server_work: float = _s("CSFILTER_MAX_SERVER_WORK", 2e10, "total work of all queued and running jobs", lo=1.0)
    max_particle_states: float = _s(
        "CSFILTER_MAX_PARTICLE_STATES",
        4e6,
        "particles × trials × pairs held in memory at once (bounds memory and the time of one step, hence cancellation latency)",
        lo=1.0,
    )
    max_result_bytes: int = _s(
        "CSFILTER_MAX_RESULT_BYTES",
        64 << 20,
        "estimated size of one result (JSON + CSV); more traces are refused",
        kind="bytes",
        lo=1.0,
    )
    store_bytes: int = _s(
        "CSFILTER_RESULT_STORE_BYTES",
        256 << 20,
        "total size of kept results; the oldest expire first when full",
        kind="bytes",
        lo=1.0,
    )
    result_ttl_s: float = _s("CSFILTER_RESULT_TTL_S", 3600.0, "a finished run's result is kept this long, s", lo=1e-3)
    max_runs: int = _s(
        "CSFILTER_MAX_RUNS", 1000, "run records kept (the oldest finished are forgotten first)", kind="int", lo=1.0
    )
    max_queued: int = _s(
        "CSFILTER_MAX_QUEUED", 100, "jobs waiting for a worker, per lane (small runs, large runs)", kind="int", lo=1.0
    )
    max_sweep_cells: int = _s(
        "CSFILTER_MAX_SWEEP_CELLS", 10_000, "cells of one sweep (POST /api/sweeps)", kind="int", lo=1.0
    )
    max_sweeps: int = _s("CSFILTER_MAX_SWEEPS", 4, "sweeps queued or running at once", kind="int", lo=1.0)
    sweep_dir: str = _s(
        "CSFILTER_SWEEP_DIR",
        "",
        "directory where REST sweeps cache their cells by config hash (shared with `csfilter sweep --out`); empty: no disk cache",
        kind="str",
    )
    max_body_bytes: int = _s("CSFILTER_MAX_BODY_BYTES", 1 << 20, "JSON request body", kind="bytes", lo=1.0)
    max_upload_bytes: int = _s(
        "CSFILTER_MAX_UPLOAD_BYTES", 16 << 20, "multipart request body with a CSV log", kind="bytes", lo=1.0
    )
    validate_cpu_s: float = _s(
        "CSFILTER_VALIDATE_CPU_S",
        10.0,
        "CPU time one large request body may take to be parsed and validated (in the validator's own process) before it is refused with 422, s",
        lo=0.01,
    )
    validate_queue: int = _s(
        "CSFILTER_VALIDATE_QUEUE",
        8,
        "large request bodies waiting for the validator at once; more are refused with 429",
        kind="int",
        lo=1.0,
    )
    cancel_grace_s: float = _s(
        "CSFILTER_CANCEL_GRACE_S",
        0.75,
        "a cancelled job that has not stopped by then is released (on the embedded cluster its worker process is replaced), s",
        lo=0.0,
    )
    worker_hang_s: float = _s(
        "CSFILTER_WORKER_HANG_S",
        30.0,
        "embedded cluster: a worker silent (no heartbeat) whose process used no CPU for this long is hung: it is killed and replaced (a stopped one is replaced at once, a starved one that still runs never), s",
        lo=1.0,
    )
    worker_replace_s: float = _s(
        "CSFILTER_WORKER_REPLACE_S",
        60.0,
        "embedded cluster: a worker slot without a worker gets a fresh one once its nanny gave up (after 5 s), or once the worker it starts has been gone, stopped or without CPU progress for this long (a worker slow to start is waited for), s",
        lo=1.0,
    )
    cluster_recreate_s: float = _s(
        "CSFILTER_CLUSTER_RECREATE_S",
        120.0,
        "embedded cluster: with no worker up for this long (or its scheduler silent for 15 s) it is closed and started afresh, and its jobs run again, s",
        lo=1.0,
    )
    no_worker_fail_s: float = _s(
        "CSFILTER_NO_WORKER_FAIL_S",
        180.0,
        "a job or sweep that waited this long while no worker could take it fails, its reason naming the last fault, s",
        lo=1.0,
    )
    live: LiveSettings = field(default_factory=LiveSettings, metadata={"kind": "group"})

    def __post_init__(self) -> None:
        if self.workers <= 0:
            object.__setattr__(self, "workers", _cpu_workers())

    @classmethod
    def from_env(cls, environ: Mapping[str, str] | None = None) -> Settings:
        """Settings from ``environ`` (default ``os.environ``); unset variables keep their default."""
        env = os.environ if environ is None else environ
        return cls(**_load(cls, env), live=LiveSettings.from_env(env))

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def describe(cls) -> list[dict[str, Any]]:
        """One entry per setting: variable, default and meaning (for the docs)."""
        return [
            {"name": f"{prefix}{f.name}", "env": f.metadata["env"], "default": f.default, "help": f.metadata["help"]}
            for prefix, group in (("", cls), ("live.", LiveSettings))
            for f in dataclasses.fields(group)
            if f.metadata["kind"] != "group"
        ]


def _load(cls: type, env: Mapping[str, str]) -> dict[str, Any]:
    """The fields of the settings class ``cls`` that ``env`` sets, parsed and checked."""
    values: dict[str, Any] = {}
    for f in dataclasses.fields(cls):
        if f.metadata["kind"] == "group":
            continue
        name = f.metadata["env"]
        raw = env.get(name)
        if raw is None or raw.strip() == "":
            continue
        kind = f.metadata["kind"]
        values[f.name] = (
            raw.strip() if kind == "str" else _parse(name, raw, kind, f.metadata["lo"], f.metadata["positive"])
        )
    return values


def _parse(name: str, raw: str, kind: str, lo: float, positive: bool = False) -> float | int:
    text = raw.strip()
    mult = 1
    if kind == "bytes" and text[-1:].lower() in _SUFFIX:
        mult = _SUFFIX[text[-1].lower()]
        text = text[:-1]
    try:
        value = float(text) * mult
    except ValueError:
        raise SettingsError(f"{name}={raw!r} is not a number") from None
    if value != value or value in (float("inf"), float("-inf")):
        raise SettingsError(f"{name}={raw!r} must be finite")
    if positive and value <= 0:
        raise SettingsError(f"{name}={raw!r} must be a positive number")
    if value < lo:
        raise SettingsError(f"{name}={raw!r} must be at least {lo:g}")
    if kind in ("int", "bytes"):
        if value != int(value):
            raise SettingsError(f"{name}={raw!r} must be a whole number")
        return int(value)
    return value


# --------------------------------------------------------------------------- CPUs
# Here, not in the job system, so that the settings (which every part of the app reads) import
# nothing of the app; the cluster sizes itself with the same count.
def _cpu_workers() -> int:
    # Leave one core to the event loop and the live dashboard; at least one worker. The CPUs are
    # those this process may use (affinity, cgroup quota), not the host's.
    return max(1, usable_cpus() - 1)


def cgroup_cpu_limit(proc: Path | str = "/proc/self") -> float | None:
    """CPUs allowed by the cgroup CPU quota of this process (v1 ``cpu.cfs_quota_us`` /
    ``cpu.cfs_period_us`` or v2 ``cpu.max``, the tightest along the path up to the mount), or None.

    Reads ``proc/cgroup`` and ``proc/mountinfo`` to find where this process's cgroup is mounted,
    so it also works inside a container and for a nested cgroup.
    """
    proc = Path(proc)
    try:
        groups = (proc / "cgroup").read_text()
        mounts = (proc / "mountinfo").read_text()
    except OSError:
        return None
    paths: dict[str, str] = {}  # "v2" or a v1 controller list → this process's cgroup path
    for line in groups.splitlines():
        parts = line.split(":", 2)
        if len(parts) == 3:
            paths["v2" if parts[0] == "0" and parts[1] == "" else parts[1]] = parts[2]
    limits: list[float] = []
    for line in mounts.splitlines():
        left, sep, right = line.partition(" - ")
        f, r = left.split(), right.split()
        if not sep or len(f) < 5 or len(r) < 3:
            continue
        root, point, fstype, opts = f[3], f[4], r[0], r[2].split(",")
        if fstype == "cgroup2":
            own = paths.get("v2")
        elif fstype == "cgroup" and "cpu" in opts:
            own = next((p for c, p in paths.items() if "cpu" in c.split(",")), None)
        else:
            continue
        if own is None:
            continue
        rel = os.path.relpath(own, root) if own == root or own.startswith(root.rstrip("/") + "/") else "."
        d = Path(point) / rel
        top = Path(point)
        while True:
            q = _quota(d, fstype == "cgroup2")
            if q is not None:
                limits.append(q)
            if d == top or top not in d.parents:
                break
            d = d.parent
    return min(limits) if limits else None


def _quota(d: Path, v2: bool) -> float | None:
    try:
        if v2:
            quota, period = (d / "cpu.max").read_text().split()[:2]
            if quota == "max":
                return None
            q, p = int(quota), int(period)
        else:
            q = int((d / "cpu.cfs_quota_us").read_text())
            p = int((d / "cpu.cfs_period_us").read_text())
    except (OSError, ValueError):
        return None
    return q / p if q > 0 and p > 0 else None


def usable_cpus() -> int:
    """CPUs this process may use: Dask's count (host CPUs, affinity, cgroup quota where Dask finds
    it) and the cgroup quota read from this process's own cgroup, whichever is smaller (≥ 1)."""
    import dask.system

    n = dask.system.cpu_count()
    if hasattr(os, "sched_getaffinity"):
        n = min(n, len(os.sched_getaffinity(0)))
    limit = cgroup_cpu_limit()
    if limit is not None:
        n = min(n, max(1, math.ceil(limit)))  # a fractional quota still gets a worker, as in Dask
    return max(1, n)
