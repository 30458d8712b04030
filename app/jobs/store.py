"""The result store: finished results kept in the server's memory, bounded in bytes and in age.

Runs and sweeps both keep their results here. When a new result needs room, the oldest finished
results expire first; a result older than ``result_ttl_s`` expires at the next look. An expired
entry keeps its record (status ``expired`` and the reason); only its bytes are dropped. The store
is not thread-safe by itself: the job manager calls it under its lock.
"""

from __future__ import annotations

import time
from collections.abc import Iterable
from typing import Protocol

__all__ = ["Entry", "ResultStore"]


class Entry(Protocol):
    """What the store needs of a run or a sweep."""

    status: str
    finished: float | None
    result_bytes: int

    def drop_result(self, reason: str) -> None:
        """Forget the result bytes and become ``expired`` with ``reason``."""


class ResultStore:
    """Byte accounting and expiry over the entries the manager holds."""

    def __init__(self, limit_bytes: int, ttl_s: float):
        self.limit = limit_bytes
        self.ttl_s = ttl_s
        self.used = 0

    def admit(self, size: int, keep: Entry, entries: Iterable[Entry]) -> bool:
        """Make room for ``size`` more bytes of ``keep`` by expiring the oldest done results;
        False (nothing expired) if they could never fit. On True the bytes are counted."""
        if size + keep.result_bytes > self.limit:
            return False
        if self.used + size > self.limit:
            done = sorted(
                (e for e in entries if e.status == "done" and e is not keep and e.result_bytes),
                key=lambda e: e.finished or 0.0,
            )
            for old in done:
                if self.used + size <= self.limit:
                    break
                self.expire(
                    old,
                    f"the result was dropped to make room for newer ones: the result store holds "
                    f"{self.limit} bytes (CSFILTER_RESULT_STORE_BYTES)",
                )
        self.used += size
        return True

    def expire(self, entry: Entry, reason: str) -> None:
        self.used -= entry.result_bytes
        entry.drop_result(reason)

    def forget(self, entry: Entry) -> None:
        """An entry leaves the manager (its record is pruned): release its bytes."""
        self.used -= entry.result_bytes
        entry.result_bytes = 0

    def sweep(self, entries: Iterable[Entry], now: float | None = None) -> None:
        """Expire results past their age."""
        now = time.time() if now is None else now
        for e in list(entries):
            if e.status == "done" and e.finished is not None and now - e.finished > self.ttl_s:
                self.expire(e, f"the result expired {self.ttl_s:g} s after it finished (CSFILTER_RESULT_TTL_S)")
