"""All live sessions of the app: creation under a cap, lookup, viser attachment, reaping."""

from __future__ import annotations

import asyncio
import contextlib
import logging
import secrets
import time
from concurrent.futures import ThreadPoolExecutor
from typing import Any

from ..settings import LiveSettings
from .config import DEFAULT_CONFIG, parse_page_config
from .session import LiveSession
from .store import LiveRun

log = logging.getLogger("csfilter.live")


class SessionLimit(RuntimeError):
    """No room for another live session (or viewer)."""


class SessionManager:
    """All live sessions of the app: creation under a cap, lookup, viser attachment, reaping."""

    def __init__(self, settings: LiveSettings | None = None, workers: int = 2):
        self.settings = settings or LiveSettings.from_env()
        self.sessions: dict[str, LiveSession] = {}
        self.pool = ThreadPoolExecutor(max_workers=workers, thread_name_prefix="csfilter-live")
        self._reaper: asyncio.Task[None] | None = None
        self.default_config = parse_page_config(DEFAULT_CONFIG, self.settings)

    async def start(self) -> None:
        self._reaper = asyncio.create_task(self._reap_loop(), name="live-session-reaper")
        # Compile/warm the engine kernels once so the first tab does not wait for it.
        loop = asyncio.get_running_loop()
        await loop.run_in_executor(self.pool, lambda: LiveRun(self.default_config).compute(2))

    async def stop(self) -> None:
        if self._reaper is not None:
            self._reaper.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._reaper
        for sid in list(self.sessions):
            await self.drop(sid)
        self.pool.shutdown(wait=True, cancel_futures=True)

    def create(self) -> LiveSession:
        if len(self.sessions) >= self.settings.max_sessions:
            # Make room by dropping the longest-closed session; never a connected or watched one.
            closed = sorted(
                (s for s in self.sessions.values() if s.sender is None and not s.followers),
                key=lambda s: s.detached_at or 0.0,
            )
            if not closed:
                raise SessionLimit(
                    f"the server already runs {len(self.sessions)} live sessions (one per open "
                    f"tab), its limit (CSFILTER_LIVE_MAX_SESSIONS); close a tab, or open a "
                    f"follow link to watch another tab's session read-only"
                )
            victim = closed[0]
            self.sessions.pop(victim.sid, None)
            asyncio.get_running_loop().create_task(victim.close())
        sid = secrets.token_urlsafe(12)
        sess = LiveSession(sid, self.default_config, self.settings, self.pool)
        self.sessions[sid] = sess
        sess.start()
        return sess

    def get(self, sid: str | None) -> LiveSession | None:
        return None if sid is None else self.sessions.get(sid)

    def by_follow(self, token: str | None) -> LiveSession | None:
        if not token:
            return None
        return next((s for s in self.sessions.values() if secrets.compare_digest(s.follow_token, token)), None)

    def follower_count(self) -> int:
        return sum(len(s.followers) for s in self.sessions.values())

    async def drop(self, sid: str) -> None:
        sess = self.sessions.pop(sid, None)
        if sess is not None:
            await sess.close()

    # viser callbacks (viser's threads); ``key`` is a session's scene token (its owner's view) or
    # its follow token (a viewer's): never the session id, which is not a capability
    def _lookup(self, key: str) -> tuple[LiveSession | None, bool]:
        for s in list(self.sessions.values()):
            if secrets.compare_digest(s.scene_token, key):
                return s, False
            if secrets.compare_digest(s.follow_token, key):
                return s, True
        return None, False

    def attach_viser(self, key: str, client: Any) -> None:
        sess, follower = self._lookup(key)
        if sess is not None:
            sess.post_threadsafe("viser_attach", (client, follower))

    def detach_viser(self, key: str, client: Any) -> None:
        sess, _ = self._lookup(key)
        if sess is not None:
            sess.post_threadsafe("viser_detach", client)

    def viser_aspect(self, key: str, client: Any) -> None:
        sess, _ = self._lookup(key)
        if sess is not None:
            sess.post_threadsafe("viser_aspect", client)

    def reap(self, now: float | None = None) -> list[str]:
        """Sessions to drop now: tab closed for longer than ``grace_s`` (and no viewer left), or
        silent for ``idle_s``."""
        now = time.monotonic() if now is None else now
        s = self.settings
        return [
            sid
            for sid, x in self.sessions.items()
            if (x.sender is None and not x.followers and x.detached_at is not None and now - x.detached_at > s.grace_s)
            or now - x.last_seen > s.idle_s
        ]

    async def _reap_loop(self) -> None:
        while True:
            await asyncio.sleep(self.settings.reap_every_s)
            for sid in self.reap():
                log.info("dropping live session %s", sid)
                await self.drop(sid)
