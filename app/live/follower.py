"""A read-only viewer of a session (a follow link): its own bounded queue, so that a slow viewer
costs the others nothing.

A class may hold viewers on a weak network, tabs in the background, or clients that never read.
Each viewer has its own queue of serialised messages, drained by its websocket; queueing for it
never waits and costs the same whatever the viewer does:

- the queue holds at most :attr:`Follower.MAX_BYTES` (and :attr:`Follower.MAX_MESSAGES`); a burst
  of ``state`` messages keeps only the latest (the playback state is a state, not a history);
- a viewer whose queue would overflow is *behind*: what it holds is dropped and nothing more is
  queued for it; once its socket has drained it is sent the whole run once, as one snapshot that
  every viewer behind at the same moment shares (:meth:`LiveSession._on_follower_sync`);
- a viewer still behind after :attr:`Follower.DROP_S` (its socket never drained), or behind again
  :attr:`Follower.MAX_RESYNCS` times within :attr:`Follower.RESYNC_WINDOW_S`, is dropped: its
  socket is closed with a message that says why, and the link works again once its connection can
  keep up.
"""

from __future__ import annotations

import asyncio
import logging
import time
from collections import deque
from collections.abc import Callable

from .wire import Sender

log = logging.getLogger("csfilter.live")


class Follower:
    """One read-only viewer: a bounded queue of serialised messages, drained by :meth:`pump`."""

    MAX_BYTES = 8 << 20
    MAX_MESSAGES = 400
    DROP_S = 10.0
    MAX_RESYNCS = 4
    RESYNC_WINDOW_S = 60.0

    def __init__(self, fid: int, on_drained: Callable[[Follower], None] | None = None):
        self.fid = fid
        self.on_drained = on_drained  # asked for the whole run once a viewer that was behind has drained
        self.queue: deque[str | bytes] = deque()
        self.bytes = 0
        self.latest_state: str | bytes | None = None  # a "state" not queued yet (only the latest is kept)
        self.behind_since: float | None = None  # monotonic, since when it is behind (None: it keeps up)
        self.resyncs: deque[float] = deque()  # when it was sent the whole run again
        self.sync_asked = False
        self.drop_reason: str | None = None
        self.closed = False
        self.closing = False  # stop once the queue is sent
        self.sent = 0
        self.synced_gen = -1  # the run it was last sent whole
        self._wake = asyncio.Event()

    @property
    def lagging(self) -> bool:
        return self.behind_since is not None

    def push(self, text: str | bytes, *, kind: str = "", whole: bool = False) -> bool:
        """Queue ``text`` (a message of type ``kind``); never waits. ``whole``: part of a snapshot
        of the run, queued past the byte limit. False when the viewer is (now) behind."""
        if self.closed:
            return True
        if self.behind_since is not None and not whole:
            return False  # the snapshot it will be sent carries everything
        if kind == "state" and not whole:
            self.latest_state = text
            self._wake.set()
            return True
        if not whole and (self.bytes + len(text) > self.MAX_BYTES or len(self.queue) >= self.MAX_MESSAGES):
            self.fall_behind()
            return False
        if self.latest_state is not None:  # keep the order: the state before what follows it
            self._append(self.latest_state)
            self.latest_state = None
        self._append(text)
        return True

    def _append(self, text: str | bytes) -> None:
        self.queue.append(text)
        self.bytes += len(text)
        self._wake.set()

    def fall_behind(self) -> None:
        """Drop what is queued; the viewer gets the whole run once its socket has drained."""
        self.queue.clear()
        self.bytes = 0
        self.latest_state = None
        self.sync_asked = False
        if self.behind_since is None:
            self.behind_since = time.monotonic()
        self._wake.set()

    def synced(self, gen: int) -> None:
        """The session queued the whole run for this viewer (it is no longer behind)."""
        now = time.monotonic()
        if self.behind_since is not None and self.synced_gen >= 0:  # behind again after a first sync
            self.resyncs.append(now)
        while self.resyncs and now - self.resyncs[0] > self.RESYNC_WINDOW_S:
            self.resyncs.popleft()
        self.behind_since = None
        self.sync_asked = False
        self.synced_gen = gen

    def overdue(self, now: float | None = None) -> str | None:
        """Why this viewer must be dropped now, or None."""
        now = time.monotonic() if now is None else now
        if self.drop_reason is not None:
            return self.drop_reason
        if self.behind_since is not None and now - self.behind_since > self.DROP_S:
            return (
                f"your connection fell behind the lecturer's stream for more than {self.DROP_S:g} s, so the server "
                "stopped sending to it; reload the page to follow again"
            )
        if len(self.resyncs) >= self.MAX_RESYNCS:
            return (
                f"your connection fell behind {len(self.resyncs)} times within {self.RESYNC_WINDOW_S:g} s and had to "
                "be sent the whole run each time; reload the page (on a faster network) to follow again"
            )
        return None

    def close(self) -> None:
        self.closed = True
        self._wake.set()

    def finish(self) -> None:
        """Stop once what is queued has been sent (a last message: why the session ended)."""
        self.closing = True
        self._wake.set()

    async def pump(self, send: Sender) -> None:
        """Send what is queued, in order, until :meth:`close`; ask for the whole run when behind."""
        while not self.closed:
            if self.queue:
                text = self.queue.popleft()
                self.bytes -= len(text)
            elif self.latest_state is not None:
                text, self.latest_state = self.latest_state, None
            else:
                if self.closing:
                    return
                if self.behind_since is not None and not self.sync_asked and self.on_drained is not None:
                    self.sync_asked = True
                    self.on_drained(self)
                self._wake.clear()
                await self._wake.wait()
                continue
            await send(text)
            self.sent += 1
