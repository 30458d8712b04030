"""The MuJoCo worlds' truth, cached by its config hash: in memory and on disk.

A trial's truth is a pure function of what shapes it — the parameters of the groups "Palm and
wall", "Applied force" and "MuJoCo world" (not the sensors, filters or metrics: a sweep over
sensor noise or filters reuses the truth), the seed, the trial id — and of the csfilter and
MuJoCo versions (MuJoCo is bit-reproducible within one version on one machine only) and the
worlds' own source (models.py, simulate.py). Its key is
the SHA-256 of those, as canonical JSON; each trial is one entry, so trial 7 of a batch and
trial 7 on its own share it.

On disk an entry is ``<cache root>/worlds/<key[:2]>/<key>.npz`` under the folder the compiled
kernels use (:func:`csfilter.kernel_cache.cache_root`: ``CSFILTER_CACHE_DIR``, else
``NUMBA_CACHE_DIR``, else the per-user cache folder). It is written to a temporary file and
renamed, so a reader never sees half an entry; an entry that does not load, holds another key,
has the wrong shape or a value that is not finite is recomputed and rewritten, never trusted.
The folder holds at most :data:`MAX_DISK_ENTRIES` entries (the oldest are removed). In memory,
the last :data:`MEMORY_BYTES` bytes of truth are kept (least recently used first out).
"""

from __future__ import annotations

import functools
import hashlib
import json
import os
import tempfile
import threading
from collections import OrderedDict
from collections.abc import Callable
from pathlib import Path

import numpy as np

from .._types import F64
from .._version import __version__
from ..kernel_cache import cache_root
from ..params import SCHEMA, WORLD, Params

__all__ = ["MAX_DISK_ENTRIES", "MEMORY_BYTES", "TruthCache", "cache_folder", "truth_key", "truth_params"]

FORMAT = 1
MEMORY_BYTES = 256 << 20
MAX_DISK_ENTRIES = 20_000
_TRUTH_GROUPS = ("Palm and wall", "Applied force", WORLD)
_TRUTH_NAMES = tuple(s.name for s in SCHEMA if s.group in _TRUTH_GROUPS)


def truth_params(p: Params) -> dict[str, object]:
    """The parameters that shape a world's truth (the key's part of the config)."""
    return {name: getattr(p, name) for name in _TRUTH_NAMES}


def _mujoco_version() -> str:
    import mujoco

    return str(mujoco.__version__)


@functools.cache
def _source_digest() -> str:
    """SHA-256 of the worlds' own code (the MJCF and the stepping): a changed world never reads
    a truth cached by the former code, released or not (as the compiled kernels' cache does)."""
    h = hashlib.sha256()
    for name in ("models.py", "simulate.py"):
        h.update((Path(__file__).parent / name).read_bytes())
    return h.hexdigest()


def truth_key(p: Params, seed: int, trial: int) -> str:
    """The SHA-256 (hex) naming one trial's truth."""
    doc = {
        "format": FORMAT,
        "csfilter": __version__,
        "mujoco": _mujoco_version(),
        "source": _source_digest(),
        "params": truth_params(p),
        "seed": int(seed),
        "trial": int(trial),
    }
    return hashlib.sha256(json.dumps(doc, sort_keys=True, separators=(",", ":")).encode()).hexdigest()


def cache_folder() -> Path:
    return cache_root() / "worlds"


class TruthCache:
    """Memory and disk entries of per-trial truths (arrays of a fixed shape per key)."""

    def __init__(self, memory_bytes: int = MEMORY_BYTES, max_disk_entries: int = MAX_DISK_ENTRIES):
        self.memory_bytes = memory_bytes
        self.max_disk_entries = max_disk_entries
        self._mem: OrderedDict[str, F64] = OrderedDict()
        self._held = 0
        self._lock = threading.Lock()
        self._writes = 0
        self.stats = {"memory": 0, "disk": 0, "computed": 0, "corrupt": 0}

    # ------------------------------------------------------------------ memory
    def _remember(self, key: str, value: F64) -> None:
        with self._lock:
            if key in self._mem:
                self._mem.move_to_end(key)
                return
            self._mem[key] = value
            self._held += value.nbytes
            while self._held > self.memory_bytes and len(self._mem) > 1:
                _, old = self._mem.popitem(last=False)
                self._held -= old.nbytes

    def forget(self) -> None:
        """Drop the memory entries (the disk keeps its own)."""
        with self._lock:
            self._mem.clear()
            self._held = 0

    # ------------------------------------------------------------------ disk
    @staticmethod
    def path(key: str) -> Path:
        return cache_folder() / key[:2] / f"{key}.npz"

    def _read(self, key: str, shape: tuple[int, ...]) -> F64 | None:
        path = self.path(key)
        if not path.is_file():
            return None
        try:
            with open(path, "rb") as f, np.load(f, allow_pickle=False) as z:
                stored = str(z["key"])
                value = np.asarray(z["truth"])
        except Exception:  # a truncated, foreign or damaged file (zip's CRC catches a changed byte)
            self.stats["corrupt"] += 1
            return None
        if stored != key or value.shape != shape or value.dtype != np.float64 or not np.isfinite(value).all():
            self.stats["corrupt"] += 1
            return None
        return value

    def _write(self, key: str, value: F64) -> None:
        path = self.path(key)
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            fd, tmp = tempfile.mkstemp(prefix=".tmp-", suffix=".npz", dir=path.parent)
            try:
                with os.fdopen(fd, "wb") as f:
                    np.savez(f, key=np.array(key), truth=value)
                os.replace(tmp, path)
            except BaseException:
                Path(tmp).unlink(missing_ok=True)
                raise
        except OSError:
            return  # a read-only or full disk: the truth is still right, only not cached
        self._writes += 1
        if self._writes % 64 == 0:
            self._prune()

    def _prune(self) -> None:
        """Keep at most ``max_disk_entries`` entries, removing the least recently written."""
        try:
            files = sorted(cache_folder().glob("*/*.npz"), key=lambda f: f.stat().st_mtime)
        except OSError:
            return
        for f in files[: max(0, len(files) - self.max_disk_entries)]:
            f.unlink(missing_ok=True)

    # ------------------------------------------------------------------ the one entry point
    def get(self, key: str, shape: tuple[int, ...], compute: Callable[[], F64], *, disk: bool = True) -> F64:
        """The truth of ``key``: from memory, else from disk, else ``compute()`` (then stored)."""
        with self._lock:
            hit = self._mem.get(key)
            if hit is not None:
                self._mem.move_to_end(key)
        if hit is not None:
            self.stats["memory"] += 1
            return hit
        value = self._read(key, shape) if disk else None
        if value is not None:
            self.stats["disk"] += 1
        else:
            value = np.ascontiguousarray(compute(), dtype=np.float64)
            if value.shape != shape:
                raise ValueError(f"computed truth has shape {value.shape}, expected {shape}")
            self.stats["computed"] += 1
            if disk:
                self._write(key, value)
        value.setflags(write=False)
        self._remember(key, value)
        return value


CACHE = TruthCache()
"""The process's cache of MuJoCo truths."""
