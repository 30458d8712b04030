"""A read-only viewer of a session (a follow link): its own bounded queue of messages."""

from __future__ import annotations

import asyncio
import logging

from .wire import Sender

log = logging.getLogger("csfilter.live")


class Follower:
    """One read-only viewer: a bounded queue of serialised messages, drained by its websocket."""

    QUEUE = 400

    def __init__(self, fid: int):
        self.fid = fid
        self.queue: asyncio.Queue[str | bytes | None] = asyncio.Queue(self.QUEUE)
        self.lagging = False
        self.sent = 0
        self.synced_gen = -1  # the run it was last sent whole

    def push(self, text: str | bytes) -> bool:
        """Queue ``text``; False when the viewer is too far behind (the queue is then emptied)."""
        if self.lagging:
            return True  # a resync is on its way; it carries everything
        try:
            self.queue.put_nowait(text)
            return True
        except asyncio.QueueFull:
            while not self.queue.empty():
                self.queue.get_nowait()
            self.lagging = True
            return False

    async def pump(self, send: Sender) -> None:
        while True:
            text = await self.queue.get()
            if text is None:
                return
            await send(text)
            self.sent += 1
