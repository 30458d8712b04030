"""One tab's live session: the playback actor, its commands dispatched through a table of handlers.

One job: what one tab's session does with the commands it receives (play, seek, restart, a
lesson's step, a follower's view), each a handler in its table over one playback actor; the state
it serves (app/live/store.py), the wire format (app/live/wire.py) and the teaching stages
(app/live/teach.py) live beside it."""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import math
import secrets
import time
from collections.abc import Awaitable, Callable, Mapping
from concurrent.futures import ThreadPoolExecutor
from typing import Any, ClassVar

from csfilter.params import RunConfig
from csfilter.scenario import Trajectory, simulate

from .. import scene as scene_mod
from ..settings import LiveSettings
from .config import LOG_WALL_PARAMS, log_page_config, page_limits, resolve_page_config
from .follower import Follower
from .store import STAGES, LiveRun
from .wire import Sender, baseline_info, encode_steps, pair_info

log = logging.getLogger("csfilter.live")

# A command handler: the session, the posted data and the same when it is a mapping (else {}).
Handler = Callable[["LiveSession", Any, Mapping[str, Any]], Awaitable[None]]


class LiveSession:
    """One tab's run, playback state and scene(s); see the module docstring."""

    def __init__(self, sid: str, cfg: RunConfig, settings: LiveSettings, pool: ThreadPoolExecutor):
        self.sid = sid
        # Capabilities (unguessable): the control token is the owner's alone (its tab keeps it to
        # reconnect, the session's REST routes need it); the follow token only watches; the scene
        # token names the owner's 3-D view to viser. None of them is derived from another.
        self.control_token = secrets.token_urlsafe(24)
        self.follow_token = secrets.token_urlsafe(18)
        self.scene_token = secrets.token_urlsafe(18)
        self.settings = settings
        self.pool = pool
        self.log_traj: Trajectory | None = None
        self.run_: LiveRun = LiveRun(cfg)
        self.gen = 0
        self.playing = False
        self.speed = 1.0
        self.target = 0  # row to catch up to after a change
        self.dark = False
        self.view = "approach"
        self.created = time.monotonic()
        self.last_seen = time.monotonic()
        self.detached_at: float | None = time.monotonic()
        self.sender: Sender | None = None
        self.instance: str | None = None  # the page instance holding the session (a reload is another)
        self.closer: Callable[[], Awaitable[None]] | None = None
        self.drop_connection: Callable[[], Awaitable[None]] | None = None
        self.views: dict[int, scene_mod.SceneView] = {}
        self.follower_views: dict[int, scene_mod.SceneView] = {}
        self.followers: dict[int, Follower] = {}
        self._next_fid = 0
        self.inbox: asyncio.Queue[tuple[str, Any]] = asyncio.Queue()
        self.task: asyncio.Task[None] | None = None
        self.closed = False
        self.last_latency_s: float | None = None
        self.ui: dict[str, Any] = {}
        self.stage_shown = 3
        self._prev: LiveRun | None = None  # the run a change replaced, until the new one caught up
        self._seq: int | None = None  # the page's number of the config message being answered
        # when the change being answered arrived and its engine was built (epoch ms), and the
        # engine time spent on it so far: sent with its steps for the page's latency breakdown
        self._timing: dict[str, float] | None = None
        self._compute_ms = 0.0
        self._pre_log: RunConfig | None = None  # the simulation's settings while a log runs
        self._due = 0.0
        self._last_tick = 0.0
        self._last_metrics = 0.0
        self._last_follower_draw = 0.0
        self._loop: asyncio.AbstractEventLoop | None = None

    # ------------------------------------------------------------------ outside API (event loop)
    @property
    def config(self) -> RunConfig:
        return self.run_.cfg

    def start(self) -> None:
        self._loop = asyncio.get_running_loop()
        self.task = asyncio.create_task(self._actor(), name=f"live-session-{self.sid}")

    def post(self, kind: str, data: Any = None) -> None:
        self.inbox.put_nowait((kind, data))

    def post_threadsafe(self, kind: str, data: Any = None) -> None:
        """Queue a command from another thread (viser's callbacks)."""
        if self._loop is not None and not self.closed:
            with contextlib.suppress(RuntimeError):
                self._loop.call_soon_threadsafe(self.inbox.put_nowait, (kind, data))

    def touch(self) -> None:
        self.last_seen = time.monotonic()

    def connect(
        self,
        sender: Sender,
        instance: str | None = None,
        *,
        resumed: bool = False,
        asked: str | None = None,
        reason: str = "",
    ) -> None:
        self.sender = sender
        self.instance = instance
        self.detached_at = None
        self.last_seen = time.monotonic()
        self.post("hello", {"resumed": resumed, "asked": asked, "reason": reason})
        if resumed:
            self.post("owner", {"state": "back"})

    def disconnect(self, sender: Sender) -> None:
        if self.sender is sender:
            self.sender = None
            self.detached_at = time.monotonic()
            self.post("pause")
            self.post("owner", {"state": "left"})

    def add_follower(self) -> Follower:
        self._next_fid += 1
        f = Follower(self._next_fid, on_drained=lambda f: self.post("follower_sync", f))
        f.fall_behind()  # a new viewer has nothing yet: it is sent the whole run at once
        f.sync_asked = True
        self.followers[f.fid] = f
        self.post("follower_sync", f)
        return f

    def remove_follower(self, f: Follower) -> None:
        self.followers.pop(f.fid, None)
        f.close()

    async def close(self) -> None:
        self.closed = True
        if self.sender is not None and self.closer is not None:
            await self.closer()
        for f in list(self.followers.values()):
            f.push(
                json.dumps(
                    {"type": "fatal", "message": "the session you follow has ended (its tab was closed)", "retry": True}
                ),
                whole=True,
            )
            f.finish()
            self.followers.pop(f.fid, None)
        if self.task is not None:
            self.task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self.task
        self.views.clear()
        self.follower_views.clear()

    def describe(self) -> dict[str, Any]:
        r = self.run_
        return {
            "id": self.sid,
            "connected": self.sender is not None,
            "viser_clients": sorted(self.views),
            "followers": len(self.followers),
            "follower_scenes": len(self.follower_views),
            "row": r.row,
            "steps": r.steps,
            "playing": self.playing,
            "speed": self.speed,
            "config": r.cfg.to_dict(),
            "bytes": r.nbytes(),
            "log": r.log_traj is not None,
            "idle_s": round(time.monotonic() - self.last_seen, 3),
            "scene": {str(cid): v.node_names() for cid, v in self.views.items()},
        }

    # ------------------------------------------------------------------ the actor
    async def _send(
        self,
        msg: dict[str, Any] | bytes,
        *,
        owner_only: bool = False,
        followers_only: bool = False,
        to: Follower | list[Follower] | None = None,
        exclude: list[Follower] | None = None,
    ) -> None:
        """Send ``msg`` (a JSON message, or an encoded binary frame) to the owner and the viewers.

        A viewer's queue never makes this wait (:mod:`app.live.follower`); ``to`` (one viewer or
        several, serialised once) queues a snapshot of the run past the viewers' byte limit."""
        text = msg if isinstance(msg, bytes) else json.dumps(msg, separators=(",", ":"), allow_nan=False)
        kind = "steps" if isinstance(msg, bytes) else str(msg.get("type", ""))
        if to is not None:
            for f in to if isinstance(to, list) else [to]:
                f.push(text, kind=kind, whole=True)
            return
        if not owner_only:
            for f in list(self.followers.values()):
                if exclude and f in exclude:
                    continue
                f.push(text, kind=kind)  # a viewer that falls behind asks for the whole run once it has drained
        if self.sender is None or followers_only:
            return
        try:
            await self.sender(text)
        except Exception as e:  # a closing socket; the websocket handler notices and detaches
            log.debug("send to %s failed: %s", self.sid, e)

    async def _in_pool(self, fn: Callable[..., Any], *args: Any) -> Any:
        loop = asyncio.get_running_loop()
        return await loop.run_in_executor(self.pool, fn, *args)

    async def _actor(self) -> None:
        interval = 1.0 / self.settings.fps
        next_tick = 0.0
        while not self.closed:
            loop = asyncio.get_running_loop()
            busy = self.playing or self.target > self.run_.row
            cmds: list[tuple[str, Any]] = []
            try:
                if busy:
                    timeout = max(0.0, next_tick - loop.time())
                    cmds.append(await asyncio.wait_for(self.inbox.get(), timeout))
                else:
                    cmds.append(await self.inbox.get())
            except TimeoutError:
                pass
            while not self.inbox.empty():
                cmds.append(self.inbox.get_nowait())
            try:
                if cmds:
                    await self._handle(cmds)
                if (self.playing or self.target > self.run_.row) and loop.time() >= next_tick:
                    await self._tick()
                    next_tick = max(next_tick + interval, loop.time() + interval / 4)
            except asyncio.CancelledError:
                raise
            except Exception:  # never let one bad command kill the tab's session
                log.exception("live session %s", self.sid)
                await self._send(
                    {"type": "error", "message": "internal error in the live session; see the server log"},
                    owner_only=True,
                )

    async def _handle(self, cmds: list[tuple[str, Any]]) -> None:
        # Coalesce: only the last config of a burst is computed; the others are superseded.
        last_cfg = max((i for i, (k, _) in enumerate(cmds) if k == "config"), default=-1)
        # Every viewer that asked for the whole run in this burst gets one snapshot, serialised once.
        syncs = list({data.fid: data for kind, data in cmds if kind == "follower_sync"}.values())
        for i, (kind, data) in enumerate(cmds):
            if kind == "config" and i != last_cfg:
                continue
            if kind == "follower_sync":
                if syncs:
                    await self._sync_followers(syncs)
                    syncs = []
                continue
            await self._command(kind, data)

    async def _command(self, kind: str, data: Any) -> None:
        """Handle one command with its handler from :attr:`_HANDLERS`."""
        handler = self._HANDLERS.get(kind)
        if handler is None:
            await self._send({"type": "error", "message": f"unknown message type {kind!r}"}, owner_only=True)
            return
        await handler(self, data, data if isinstance(data, Mapping) else {})

    # One handler per command: ``data`` as posted, ``d`` the same when it is a mapping (else {}).
    async def _on_hello(self, data: Any, d: Mapping[str, Any]) -> None:
        await self._send(
            {
                "type": "hello",
                "role": "owner",
                "session": self.sid,
                "control_token": self.control_token,
                "follow": self.follow_token,
                "scene": self.scene_token,
                "viser_path": f"/viser/?session={self.scene_token}",
                "limits": page_limits(self.settings),
                "resumed": bool(d.get("resumed")),
                "asked": d.get("asked"),
                "reason": d.get("reason", ""),
            },
            owner_only=True,
        )
        await self._announce(full=True, owner_only=True)

    async def _on_follower_sync(self, data: Any, d: Mapping[str, Any]) -> None:
        await self._sync_followers([data])

    async def _sync_followers(self, fs: list[Follower]) -> None:
        """Send the viewers ``fs`` (new, or behind and drained) the whole run: one snapshot."""
        fs = [f for f in fs if f.fid in self.followers and not f.closed]
        if not fs:
            return
        for f in fs:
            f.synced(self.gen)
        await self._send(
            {
                "type": "hello",
                "role": "follower",
                "session": None,
                "follow": self.follow_token,
                "viser_path": f"/viser/?follow={self.follow_token}",
                "limits": page_limits(self.settings),
                "owner_connected": self.sender is not None,
                "grace_s": self.settings.grace_s,
            },
            to=fs,
        )
        await self._announce(full=True, to=fs)

    async def _on_owner(self, data: Any, d: Mapping[str, Any]) -> None:
        """Tell the viewers that the lecturer's tab left (closed, reloading, network) or is back."""
        if d.get("state") == "left":
            if self.sender is not None:  # back already (a reload is quick)
                return
            message = (
                "The lecturer's tab has disconnected (closed, reloading, or its network dropped). You keep the "
                f"run as it stopped; it goes on when the lecturer is back (the session is kept for "
                f"{self.settings.grace_s:g} s)."
            )
        else:
            message = "The lecturer is back."
        await self._send({"type": "owner", "state": d.get("state"), "message": message}, followers_only=True)

    async def _on_config(self, data: Any, d: Mapping[str, Any]) -> None:
        seq = d.get("seq")
        self._seq = seq if isinstance(seq, int) and not isinstance(seq, bool) else None
        recv = d.get("received_at")
        recv = float(recv) if isinstance(recv, float) and math.isfinite(recv) else time.time() * 1e3
        await self._apply_config(d.get("config") if "config" in d else data, received_at=recv)

    async def _on_play(self, data: Any, d: Mapping[str, Any]) -> None:
        r = self.run_
        if r.row >= r.steps:
            await self._restart(r.cfg, row=0)
        self.playing = True
        self._due = 0.0
        self._last_tick = time.monotonic()
        await self._state()

    async def _on_pause(self, data: Any, d: Mapping[str, Any]) -> None:
        self.playing = False
        self.target = min(self.target, self.run_.row)
        await self._state()

    async def _on_step(self, data: Any, d: Mapping[str, Any]) -> None:
        r = self.run_
        self.playing = False
        n = d.get("n", 1)
        n = int(n) if isinstance(n, (int, float)) and not isinstance(n, bool) and math.isfinite(n) else 1
        self.target = min(r.steps, r.row + max(1, n))
        await self._catch_up()
        await self._state()

    async def _on_seek(self, data: Any, d: Mapping[str, Any]) -> None:
        r = self.run_
        v = d.get("row")
        if d.get("to") == "contact":
            v = await self._in_pool(self._onset_row)
            if v is None:
                await self._send(
                    {
                        "type": "invalid",
                        "errors": [{"path": "row", "message": "the palm never touches the wall in this run"}],
                    },
                    owner_only=True,
                )
                return
        if not (isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)):
            await self._send(
                {"type": "invalid", "errors": [{"path": "row", "message": f"got {v!r}; expected a step number"}]},
                owner_only=True,
            )
            return
        row = max(0, min(int(v), r.steps))
        self.playing = False
        if row < r.row:
            await self._restart(r.cfg, row=row)
        else:
            self.target = row
            await self._catch_up()
            await self._state()

    async def _on_end(self, data: Any, d: Mapping[str, Any]) -> None:
        r = self.run_
        self.target = r.steps
        await self._state()

    async def _on_reset(self, data: Any, d: Mapping[str, Any]) -> None:
        r = self.run_
        self.playing = False
        await self._restart(r.cfg, row=0)

    async def _on_speed(self, data: Any, d: Mapping[str, Any]) -> None:
        v = d.get("value")
        if isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) and 0.001 <= v <= 100:
            self.speed = float(v)
            await self._state()
        else:
            await self._send(
                {
                    "type": "invalid",
                    "errors": [
                        {"path": "speed", "message": f"got {v!r}; expected a number in [0.001, 100] (× real time)"}
                    ],
                },
                owner_only=True,
            )

    async def _on_resync(
        self, data: Any, d: Mapping[str, Any]
    ) -> None:  # the page lost track (it says so): everything again
        await self._announce(full=True, owner_only=True)

    async def _on_teach(self, data: Any, d: Mapping[str, Any]) -> None:
        await self._teach(d.get("pair"))

    async def _on_stage(self, data: Any, d: Mapping[str, Any]) -> None:
        k = d.get("stage")
        if isinstance(k, int) and not isinstance(k, bool) and 0 <= k < len(STAGES):
            self.stage_shown = k
            await self._send({"type": "stage", "stage": k})
            await self._in_pool(self._draw_stage)

    async def _on_lesson(self, data: Any, d: Mapping[str, Any]) -> None:
        """A lesson's step (app.lessons): its config run from t = 0 up to its moment, the filter it
        explains in stages (its chart "hist") or none. The page says which step it shows (``ui``)."""
        from ..api.lessons import lesson

        les = await self._in_pool(lesson, d["id"]) if isinstance(d.get("id"), str) else None  # reads files
        k = d.get("step")
        if les is None or isinstance(k, bool) or not isinstance(k, int) or not 0 <= k < len(les.steps):
            msg = f"got lesson {d.get('id')!r} step {k!r}; GET /api/lessons lists the lessons and their steps"
            await self._send({"type": "invalid", "errors": [{"path": "lesson", "message": msg}]}, owner_only=True)
            return
        if self.log_traj is not None:
            await self._set_log(None)
        step = les.steps[k]
        cfg = step.run_config
        pair = step.pair or f"{cfg.filters[0]}/{cfg.models[0]}"
        # the new run takes the pair explained from the old one (one restart, its stages sent once)
        self.run_.teach_pair = tuple(pair.split("/")) if step.chart == "hist" else None  # type: ignore[assignment]
        self.playing = False
        await self._restart(cfg, row=step.row())

    async def _on_ui(self, data: Any, d: Mapping[str, Any]) -> None:
        allowed = {"mode", "chart", "track_mode", "hidden", "lesson"}
        self.ui = {k: v for k, v in d.items() if k in allowed}
        les = self.ui.get("lesson")
        if les is not None and not (
            isinstance(les, dict)
            and set(les) == {"id", "step"}
            and isinstance(les["id"], str)
            and len(les["id"]) <= 100
            and isinstance(les["step"], int)
            and not isinstance(les["step"], bool)
        ):
            self.ui.pop("lesson")  # a step is {id, step}; anything else is not passed on
        await self._send({"type": "ui", **self.ui})

    async def _on_log(self, data: Any, d: Mapping[str, Any]) -> None:
        traj, cfg = data
        await self._set_log(traj, cfg)

    async def _on_unlog(self, data: Any, d: Mapping[str, Any]) -> None:
        if self.log_traj is not None:
            await self._set_log(None)

    async def _on_camera(self, data: Any, d: Mapping[str, Any]) -> None:
        view = d.get("view")
        if view in scene_mod.ZOOMS:
            rebuild = scene_mod.ZOOMS[str(view)] != scene_mod.ZOOMS[self.view]
            self.view = str(view)
            for v in self._all_views():
                if rebuild:  # another X scale: new geometry
                    await self._in_pool(self._build_view, v)
                else:
                    await self._in_pool(v.frame_camera, self.view)

    async def _on_theme(self, data: Any, d: Mapping[str, Any]) -> None:
        dark = bool(d.get("dark"))
        if dark != self.dark:
            self.dark = dark
            for v in self.views.values():
                await self._in_pool(self._theme_view, v)

    async def _on_viser_attach(self, data: Any, d: Mapping[str, Any]) -> None:
        client, follower = data
        view = scene_mod.SceneView(client, self.dark)
        self._watch_aspect(client)
        (self.follower_views if follower else self.views)[client.client_id] = view
        await self._in_pool(self._build_view, view)
        if not follower:
            await self._send({"type": "scene", "clients": sorted(self.views)}, owner_only=True)

    async def _on_viser_detach(self, data: Any, d: Mapping[str, Any]) -> None:
        self.views.pop(data.client_id, None)
        self.follower_views.pop(data.client_id, None)

    async def _on_viser_aspect(self, data: Any, d: Mapping[str, Any]) -> None:
        client = data
        for v in self._all_views():
            if v.client is client and v.lay is not None:
                await self._in_pool(v.frame_camera, self.view)

    async def _on_latency(self, data: Any, d: Mapping[str, Any]) -> None:
        v = d.get("ms")
        if isinstance(v, (int, float)) and math.isfinite(v):
            self.last_latency_s = float(v) / 1e3

    _HANDLERS: ClassVar[dict[str, Handler]] = {
        "hello": _on_hello,
        "follower_sync": _on_follower_sync,
        "owner": _on_owner,
        "config": _on_config,
        "play": _on_play,
        "pause": _on_pause,
        "step": _on_step,
        "seek": _on_seek,
        "end": _on_end,
        "reset": _on_reset,
        "speed": _on_speed,
        "resync": _on_resync,
        "teach": _on_teach,
        "stage": _on_stage,
        "ui": _on_ui,
        "lesson": _on_lesson,
        "log": _on_log,
        "unlog": _on_unlog,
        "camera": _on_camera,
        "theme": _on_theme,
        "viser_attach": _on_viser_attach,
        "viser_detach": _on_viser_detach,
        "viser_aspect": _on_viser_aspect,
        "latency": _on_latency,
    }

    def _onset_row(self) -> int | None:
        """The first row truly in contact (the step into it is the one to explain), from the
        log or a truth-only simulation of the same parameters and seed (no filters: cheap)."""
        r = self.run_
        if r.engine.onset_row is not None:
            return int(r.engine.onset_row)
        traj = r.log_traj if r.log_traj is not None else simulate(r.cfg.params, 1, r.cfg.seed)
        on = traj.onset_row
        return None if on is None else max(1, int(on))

    def _watch_aspect(self, client: Any) -> None:
        """Frame the camera again when the scene's panel changes shape (presentation mode, a
        resized window): the framing depends on the width / height of the panel."""
        seen = {"aspect": getattr(client.camera, "aspect", None)}

        def on_update(cam: Any) -> None:
            a, b = seen["aspect"], getattr(cam, "aspect", None)
            if b and (not a or abs(b / a - 1.0) > 0.03):
                seen["aspect"] = b
                self.post_threadsafe("viser_aspect", client)

        with contextlib.suppress(Exception):
            client.camera.on_update(on_update)

    def _all_views(self) -> list[scene_mod.SceneView]:
        return [*self.views.values(), *self.follower_views.values()]

    async def _apply_config(self, data: Any, received_at: float | None = None) -> None:
        cfg, refused = resolve_page_config(data, self.run_.cfg, self.settings)
        if cfg is not None and self.run_.log_traj is not None:
            # the log sets the time step and length: compare like with like
            cfg = (
                cfg.replace(params={"dt": self.run_.cfg.params.dt, "steps": self.run_.cfg.params.steps})
                if (cfg.params.dt != self.run_.cfg.params.dt or cfg.params.steps != self.run_.cfg.params.steps)
                else cfg
            )
        applied = cfg is not None and cfg != self.run_.cfg
        if refused:
            await self._send(
                {
                    "type": "invalid",
                    "seq": self._seq,
                    "applied": applied,
                    "errors": [{"path": p, "message": m} for p, m in refused],
                    "config": (cfg or self.run_.cfg).to_dict(),
                },
                owner_only=True,
            )
        if not applied:
            if not refused:
                await self._send(
                    {"type": "applied", "seq": self._seq, "gen": self.gen, "unchanged": True}, owner_only=True
                )
            return
        assert cfg is not None
        await self._restart(cfg, row=None, received_at=received_at)

    async def _set_log(self, traj: Trajectory | None, cfg: RunConfig | None = None) -> None:
        """Run on a recorded log with ``cfg`` (from :func:`log_page_config`); ``None``: back to the
        simulation, with its time step, length and wall settings as they were before the log."""
        cur = self.run_.cfg
        if traj is None:
            pre = self._pre_log
            keep = ("dt", "steps", *LOG_WALL_PARAMS)
            params = {k: (getattr(pre.params, k) if pre is not None else cur.params.spec(k).default) for k in keep}
            cfg = RunConfig.from_dict(
                {
                    **cur.to_dict(),
                    "wall": pre.wall if pre is not None else "known",
                    "trials": pre.trials if pre is not None else cur.trials,
                    "params": {**cur.params.to_dict(), **params},
                }
            )
            self._pre_log = None
        else:
            if self.log_traj is None:
                self._pre_log = cur
            cfg = cfg if cfg is not None else log_page_config(cur, traj)[0]
        self.log_traj = traj
        await self._restart(cfg, row=0)

    async def _teach(self, pair: Any) -> None:
        r = self.run_
        names = {f"{p[0]}/{p[1]}": p for p in r.pairs}
        want = names.get(pair) if isinstance(pair, str) else None
        if pair is not None and want is None:
            await self._send(
                {
                    "type": "invalid",
                    "errors": [{"path": "pair", "message": f"got {pair!r}; running: {', '.join(names)}"}],
                },
                owner_only=True,
            )
            return
        r.teach_pair = want
        if want is None:
            r.stages = None
            await self._send({"type": "stages", "gen": self.gen, "stages": None})
            return
        # Recompute the last step in stages (from t = 0, same seed: the same numbers).
        await self._restart(r.cfg, row=max(r.row, 1))

    async def _restart(self, cfg: RunConfig, *, row: int | None, received_at: float | None = None) -> None:
        """A new engine for ``cfg`` from t = 0, caught up to ``row`` (None: the current playhead).

        ``received_at`` (epoch ms): when the change that asks for it arrived; its steps then carry
        the timing of the answer (arrival, engine built, engine time) for the page's breakdown."""
        old = self.run_
        row = old.row if row is None else row
        new = await self._in_pool(LiveRun, cfg, self.log_traj)
        self._timing = None if received_at is None else {"recv": received_at, "built": time.time() * 1e3}
        self._compute_ms = 0.0
        new.teach_pair = old.teach_pair if old.teach_pair in new.pairs else None
        relayout = (
            old.pairs != new.pairs
            or old.origin != new.origin
            or old.mapped != new.mapped
            or (old.true_wall is None) != (new.true_wall is None)
            or old.cfg.params.x0 != new.cfg.params.x0
        )
        self._prev = old if old.row > 0 else None
        self.run_ = new
        self.gen += 1
        self.target = min(row, new.steps)
        self._due = 0.0
        if relayout:
            for v in self._all_views():
                v.lay = None  # stale: not drawn until rebuilt below
        await self._announce(full=False)
        await self._catch_up()  # the charts first (the page measures its latency on them) ...
        if relayout or new.row == 0:  # ... then the scene (each computed chunk has drawn it already)
            for v in self._all_views():
                await self._in_pool(self._build_view if relayout else self._draw_view, v)
        await self._state()

    async def _catch_up(self) -> None:
        """Compute up to ``target`` now, in chunks, sending each chunk; a new command interrupts."""
        while self.target > self.run_.row and not self.closed:
            await self._compute_and_send(self.target - self.run_.row)
            if not self.inbox.empty():
                return  # the actor loop comes back here via _tick once the commands are handled

    async def _tick(self) -> None:
        r = self.run_
        if self.target > r.row:
            await self._compute_and_send(self.target - r.row)
            if self.target <= self.run_.row:
                self._last_tick = time.monotonic()
                self._due = 0.0
                await self._state()
            return
        if not self.playing:
            return
        now = time.monotonic()
        self._due += self.speed * (now - self._last_tick) / r.dt
        self._last_tick = now
        self._due = min(self._due, self.speed * 0.25 / r.dt + 1.0)
        n = int(self._due)
        if n >= 1:
            done = await self._compute_and_send(n)
            self._due -= done
        if self.run_.row >= self.run_.steps:
            self.playing = False
            await self._state()

    async def _compute_and_send(self, want: int) -> int:
        r = self.run_
        budget = max(1, int(self.settings.chunk_s / max(r.sec_per_step, 1e-7)))
        n = min(want, budget, r.steps - r.row)
        if n <= 0:
            return 0
        gen = self.gen
        t0 = time.perf_counter()
        i0, i1 = (int(i) for i in await self._in_pool(r.compute, n))
        if gen != self.gen or r is not self.run_:
            return 0
        compute_ms = (time.perf_counter() - t0) * 1e3
        prev = self._prev
        skip = r.same_as(prev, i0, i1) if prev is not None else frozenset()
        if prev is not None and i1 >= min(prev.row, r.steps):
            self._prev = None  # caught up past the old run: nothing more to compare
        self._compute_ms += compute_ms
        head = {
            "type": "steps",
            "gen": gen,
            "row": r.row,
            "steps": r.steps,
            "onset": r.onset_time(),
            "compute_ms": round(compute_ms, 2),
            "seq": self._seq,
        }
        if self._timing is not None:  # where a change's time went, for the page's latency breakdown
            head["timing"] = {**self._timing, "compute_ms": round(self._compute_ms, 2)}

        def frame(skip: frozenset[str] = frozenset()) -> bytes:
            h, arrays = r.payload(i0, i1, skip)
            return encode_steps({**head, **h, "sent_at": time.time() * 1e3}, arrays)

        if skip:
            # Viewers who joined during this run never had the previous one: they get it all.
            fresh = [f for f in self.followers.values() if f.synced_gen >= gen]
            if fresh:
                full = frame()
                for f in fresh:
                    f.push(full, kind="steps")
            await self._send(frame(skip), exclude=fresh)
        else:
            await self._send(frame())
        # The charts first, then the scene, then the rest. The scene shares the page's main
        # thread, and without a GPU each update of it is a costly burst of frames: drawn after
        # the charts, it does not slow them down (drawn before, it delays them), and it still shows
        # in the frame after theirs.
        t1 = time.perf_counter()
        if self.views or self.follower_views:
            await self._in_pool(self._draw_all, r)
        scene_ms = (time.perf_counter() - t1) * 1e3
        now = time.monotonic()
        caught_up = r.row >= self.target
        if r.stages is not None and (caught_up or not self.playing):
            self.stage_shown = 3
            await self._send({"type": "stages", "gen": gen, "stages": r.stages})
        if caught_up or now - self._last_metrics > 0.25 or r.row >= r.steps:
            self._last_metrics = now
            await self._send({"type": "metrics", "gen": gen, **await self._in_pool(r.metrics)})
        log.debug(
            "session %s: %d steps computed in %.1f ms, scene %.1f ms, sent", self.sid, i1 - i0, compute_ms, scene_ms
        )
        return i1 - i0

    def _draw_all(self, r: LiveRun) -> None:
        """In a pool thread: move every scene of this session to the run's current step."""
        for v in list(self.views.values()):
            self._draw_view(v, r)
        now = time.monotonic()
        if self.follower_views and (
            now - self._last_follower_draw >= 1.0 / self.settings.follower_fps or r.row >= r.steps or not self.playing
        ):
            self._last_follower_draw = now
            for v in list(self.follower_views.values()):
                self._draw_view(v, r)

    def _draw_view(self, v: scene_mod.SceneView, r: LiveRun | None = None) -> None:
        r = r or self.run_
        try:
            v.update(r.true_x_now, r.snaps, r.wall_now)
        except Exception as e:  # a client that went away mid-update
            log.debug("scene update failed: %s", e)

    def _draw_stage(self) -> None:
        r = self.run_
        if r.teach_pair is None or not r.stage_snaps:
            return
        k = self.stage_shown
        for v in self._all_views():
            try:
                v.update(r.stage_truth[k], {**r.snaps, r.teach_pair: r.stage_snaps[k]}, r.wall_now)
            except Exception as e:
                log.debug("scene update failed: %s", e)

    def _build_view(self, v: scene_mod.SceneView) -> None:
        r = self.run_
        try:
            v.client.gui.configure_theme(dark_mode=self.dark, show_logo=False, show_share_button=False)
            v.client.gui.main_panel.minimize()
            v.build(
                scene_mod.layout(
                    r.pairs, r.origin, r.cfg.params.x0, self.view, mapped=r.mapped, truth=r.true_wall is not None
                ),
                self.view,
            )
            v.update(r.true_x_now, r.snaps, r.wall_now)
        except Exception:
            log.warning("drawing the scene of session %s failed", self.sid, exc_info=True)

    def _theme_view(self, v: scene_mod.SceneView) -> None:
        v.dark = self.dark
        self._build_view(v)

    async def _announce(
        self, *, full: bool, owner_only: bool = False, to: Follower | list[Follower] | None = None
    ) -> None:
        """Tell the page what the current run is (it rebuilds its charts), then its data so far."""
        r = self.run_
        p = r.cfg.params
        kw: dict[str, Any] = {"owner_only": owner_only, "to": to}
        await self._send(
            {
                "type": "run",
                "gen": self.gen,
                "seq": self._seq,
                "config": r.cfg.to_dict(),
                "pairs": [pair_info(pr) for pr in r.pairs],
                "baselines": [baseline_info(b, r.baseline_info) for b in r.baselines],
                "steps": r.steps,
                "dt": r.dt,
                "wall_mm": p.wall * 1e3,
                "x0_mm": p.x0 * 1e3,
                "particles": p.particles,
                "wall": r.cfg.wall,
                "true_wall_mm": None if r.true_wall is None else r.true_wall * 1e3,
                "trials": r.trials,
                "ess_threshold": p.ess_threshold,
                "detect_threshold": p.confidence_threshold,
                "target": self.target,
                "shown_particles": len(r.shown),
                "source": "simulated" if r.log_traj is None else r.log_traj.source,
                "has_truth": bool(r.engine.scenario.has_truth),
                "has_contact": bool(r.engine.scenario.has_contact),
                "teach": None if r.teach_pair is None else f"{r.teach_pair[0]}/{r.teach_pair[1]}",
            },
            **kw,
        )
        if full and r.row > 0:
            h, arrays = r.payload(0, r.row)
            await self._send(
                encode_steps(
                    {
                        "type": "steps",
                        "gen": self.gen,
                        "row": r.row,
                        "steps": r.steps,
                        "onset": r.onset_time(),
                        "sent_at": time.time() * 1e3,
                        **h,
                    },
                    arrays,
                ),
                **kw,
            )
            await self._send({"type": "metrics", "gen": self.gen, **await self._in_pool(r.metrics)}, **kw)
            if r.stages is not None:
                await self._send({"type": "stages", "gen": self.gen, "stages": r.stages}, **kw)
                await self._send({"type": "stage", "stage": self.stage_shown}, **kw)
        if self.ui and to is not None:
            await self._send({"type": "ui", **self.ui}, to=to)
        await self._state(**kw)

    async def _state(self, owner_only: bool = False, to: Follower | list[Follower] | None = None) -> None:
        r = self.run_
        await self._send(
            {
                "type": "state",
                "gen": self.gen,
                "playing": self.playing,
                "speed": self.speed,
                "row": r.row,
                "steps": r.steps,
                "time": r.row * r.dt,
                "done": r.row >= r.steps,
                "catching_up": self.target > r.row,
                "scene_clients": len(self.views),
                "followers": len(self.followers),
            },
            owner_only=owner_only,
            to=to,
        )
