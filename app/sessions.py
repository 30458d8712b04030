"""Live dashboard sessions: one per browser tab, each with its own run, playhead and 3-D scene.

A :class:`LiveSession` owns one :class:`csfilter.runner.Session` (one trial, every selected
(filter, model) pair and the Kalman baseline) and steps it *live*: while playing, each frame
(``fps`` per second) advances the engine by as many steps as the playback speed asks for
(``speed × (1 / dt)`` steps per second of wall time, so 1× is real time) and sends those steps
to the page as one small ``steps`` message, which the page appends to its charts with
``Plotly.extendTraces``. The particles of the last step of each frame go to the session's viser
client(s) (:mod:`app.scene`).

A change of any setting builds a new engine from t = 0 with the same seed (so the change is
comparable: the same sensor noise, the same particle draws) and recomputes at once up to the
current playhead — the charts show the new curves up to where the playhead was, within a
fraction of a second for the default sizes — then carries on playing (or stays paused). An
invalid setting (outside the schema's range, an unstable K/C, or above the dashboard's limits)
changes nothing and is answered with the offending fields and messages.

Each session runs as one asyncio task (an actor): commands from the page and from viser are
queued and handled in order, coalescing bursts (a dragged slider sends many values; only the
last one is computed). Engine work runs in a small thread pool, in chunks of at most
``chunk_s`` seconds, so the event loop stays responsive and a new setting interrupts a long
recomputation.

Memory is bounded per session and in total. A session keeps, per pair, four floats per step
(confidence, mean, std, ESS) and a few truth traces, for at most ``max_steps`` steps, plus the
particle state of the *current* step only (no per-step particle history). Limits: particles
per filter ≤ ``max_particles``, particles × pairs ≤ ``max_particle_states``, steps ≤
``max_steps``, sessions ≤ ``max_sessions``. A session whose page websocket closed is dropped
after ``grace_s`` (a reload within that time resumes it); one whose page has sent nothing for
``idle_s`` is dropped too.
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import json
import logging
import math
import os
import secrets
import time
from collections.abc import Awaitable, Callable, Mapping
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from csfilter.filters import VARIANTS
from csfilter.params import ConfigError, RunConfig
from csfilter.runner import Advance, Session
from csfilter.style import COLORS, DASH, LABELS

from . import scene as scene_mod

log = logging.getLogger("csfilter.live")

F64 = NDArray[np.float64]
Pair = tuple[str, str]
Sender = Callable[[str], Awaitable[None]]

SPEEDS: tuple[float, ...] = (0.02, 0.05, 0.1, 0.25, 0.5, 1.0, 2.0, 5.0)
DEFAULT_CONFIG: dict[str, Any] = {
    "preset": "virtual",
    "filters": ["sir", "nipf", "nspf", "pjpf", "fspf"],
    "models": ["rigid"],
    "seed": 0,
}
PAGE_KEYS = ("preset", "params", "filters", "models", "seed")
# Fields kept per pair and step (indices into OUT_FIELDS are looked up at import).
_KEEP = ("confidence", "mean_x", "std_x", "ess")


def _f(env: str, default: float, help: str, kind: str = "float") -> Any:
    return field(default=default, metadata={"env": env, "help": help, "kind": kind})


@dataclass(frozen=True)
class LiveSettings:
    """Limits of the live dashboard; each can be set with its ``CSFILTER_LIVE_*`` variable."""

    max_sessions: int = _f("CSFILTER_LIVE_MAX_SESSIONS", 16, "live sessions (browser tabs) at once", "int")
    grace_s: float = _f("CSFILTER_LIVE_GRACE_S", 30.0, "a session whose tab closed is dropped after this, s")
    idle_s: float = _f("CSFILTER_LIVE_IDLE_S", 4 * 3600.0, "a session whose tab sent nothing for this long is dropped, s")
    max_particles: int = _f("CSFILTER_LIVE_MAX_PARTICLES", 100_000, "particles per filter in the dashboard", "int")
    max_particle_states: int = _f("CSFILTER_LIVE_MAX_PARTICLE_STATES", 200_000, "particles × (filter, model) pairs of one session", "int")
    max_steps: int = _f("CSFILTER_LIVE_MAX_STEPS", 20_000, "steps of one dashboard run", "int")
    fps: float = _f("CSFILTER_LIVE_FPS", 30.0, "frames per second sent to a playing page")
    chunk_s: float = _f("CSFILTER_LIVE_CHUNK_S", 0.12, "longest engine computation between two looks at new commands, s")
    reap_every_s: float = _f("CSFILTER_LIVE_REAP_EVERY_S", 5.0, "how often closed and idle sessions are looked for, s")

    @classmethod
    def from_env(cls, environ: Mapping[str, str] | None = None) -> LiveSettings:
        env = os.environ if environ is None else environ
        values: dict[str, Any] = {}
        for f in dataclasses.fields(cls):
            raw = env.get(f.metadata["env"], "").strip()
            if not raw:
                continue
            try:
                v = float(raw)
            except ValueError:
                raise ValueError(f"{f.metadata['env']}={raw!r} is not a number") from None
            if not math.isfinite(v) or v <= 0:
                raise ValueError(f"{f.metadata['env']}={raw!r} must be a positive number")
            values[f.name] = int(v) if f.metadata["kind"] == "int" else v
        return cls(**values)

    def limits(self) -> dict[str, Any]:
        return {"max_particles": self.max_particles, "max_particle_states": self.max_particle_states,
                "max_steps": self.max_steps, "speeds": list(SPEEDS)}


class SessionLimit(RuntimeError):
    """No room for another live session."""


def dashboard_problems(cfg: RunConfig, s: LiveSettings) -> list[tuple[str, str]]:
    """What the live dashboard refuses beyond the schema (sizes that would not stay live)."""
    out: list[tuple[str, str]] = []
    p = cfg.params
    big = "; use `csfilter run` or POST /api/runs for bigger runs"
    if p.particles > s.max_particles:
        out.append(("params.particles", f"got {p.particles}; the live dashboard runs at most {s.max_particles} particles per filter{big}"))
    elif p.particles * len(cfg.pairs) > s.max_particle_states:
        n = len(cfg.pairs)
        out.append(("params.particles", f"{p.particles} particles × {n} filter/model pairs = {p.particles * n}; the live "
                    f"dashboard runs at most {s.max_particle_states} particles in all (at most "
                    f"{s.max_particle_states // n} each for {n} pairs){big}"))
    if p.steps > s.max_steps:
        out.append(("params.steps", f"got {p.steps}; the live dashboard keeps every step and runs at most {s.max_steps} steps{big}"))
    return out


def parse_page_config(data: object, s: LiveSettings) -> RunConfig:
    """The run config for what the page asks: ``{preset, params, filters, models, seed}``.

    One trial, per-step traces, Kalman baseline on: the same config ``csfilter run`` and POST
    /api/runs accept (``to_dict()`` is what "copy config" gives). Raises :class:`ConfigError`.
    """
    if not isinstance(data, Mapping):
        raise ConfigError([("", f"expected a JSON object, got {type(data).__name__}")])
    errors = [(str(k), f"not a dashboard setting; allowed: {', '.join(PAGE_KEYS)}") for k in data if k not in PAGE_KEYS]
    if errors:
        raise ConfigError(errors)
    cfg = RunConfig.from_dict({**{k: data[k] for k in PAGE_KEYS if k in data}, "trials": 1, "traces": "summary", "kalman": True})
    problems = dashboard_problems(cfg, s)
    if problems:
        raise ConfigError(problems)
    return cfg


def _floats(a: F64, nd: int) -> list[float | None]:
    """JSON-safe list (NaN → null), rounded to ``nd`` decimals."""
    return [None if v != v else v for v in np.round(np.asarray(a, np.float64), nd).tolist()]


def pair_info(pair: Pair) -> dict[str, Any]:
    f, m = pair
    return {"name": f"{f}/{m}", "filter": f, "model": m, "label": f"{LABELS[f]} {m}", "color": COLORS[f],
            "dash": DASH[m], "description": VARIANTS[f].description}


class _Run:
    """The engine of one config plus the per-step traces kept for the page (trial 0)."""

    def __init__(self, cfg: RunConfig):
        from csfilter.filters import OUT_FIELDS

        self.cfg = cfg
        self.engine = Session(cfg, traces="none")
        self.steps = self.engine.steps
        self.dt = self.engine.dt
        self.pairs: list[Pair] = list(self.engine.filters)
        s = self.steps
        self.keep = [OUT_FIELDS.index(k) for k in _KEEP]
        self.out = {pr: np.full((s, len(_KEEP)), np.nan) for pr in self.pairs}
        self.time = np.full(s, np.nan)
        self.true_x = np.full(s, np.nan)
        self.obs = np.full(s, np.nan)
        self.contact = np.full(s, np.nan)
        self.kalman_x = np.full(s, np.nan)
        n = cfg.params.particles
        self.shown = scene_mod.subset(n, cfg.seed)
        self.snaps: dict[Pair, F64] = {}
        self.true_x_now: float = float(self.engine.first_rows.true_x[0]) if self.engine.first_rows.true_x is not None else math.nan
        for pr, pf in self.engine.filters.items():
            idx = self.shown
            self.snaps[pr] = np.stack([pf.x[0, idx], pf.v[0, idx], pf.weights[0, idx], pf.contact[0, idx].astype(float)], axis=1)
        self.sec_per_step = 1e-5 * max(1, n) * len(self.pairs) / 1e3 + 2e-5  # first guess, refined by timing

    @property
    def row(self) -> int:
        return self.engine.row

    def onset_time(self) -> float | None:
        on = self.engine.onset_row
        return None if on is None else on * self.dt

    def compute(self, n: int) -> tuple[int, int]:
        """Advance ``n`` steps (fewer at the end); returns the index range ``[i0, i1)`` filled."""
        eng = self.engine
        i0 = eng.row
        n = min(n, self.steps - i0)
        if n <= 0:
            return i0, i0
        t0 = time.perf_counter()
        done = 0
        while done < n:
            k = min(n - done, eng.block_steps())
            last = done + k == n
            if last and k > 1:
                self._store(eng.advance(k - 1))
                k = 1
            adv = eng.advance(k, snapshot=last)
            self._store(adv)
            done = eng.row - i0
        per = (time.perf_counter() - t0) / n
        self.sec_per_step = 0.7 * self.sec_per_step + 0.3 * per
        return i0, eng.row

    def _store(self, adv: Advance) -> None:
        rows = adv.rows
        i0 = rows.start - 1
        sl = slice(i0, i0 + rows.count)
        self.time[sl] = rows.time
        if rows.true_x is not None:
            self.true_x[sl] = rows.true_x
            self.true_x_now = float(rows.true_x[-1])
        if rows.true_contact is not None:
            self.contact[sl] = rows.true_contact
        self.obs[sl] = rows.obs[0]
        for pr, out in adv.outputs.items():
            self.out[pr][sl] = out[0][:, self.keep]
        if adv.kalman is not None:
            self.kalman_x[sl] = adv.kalman[0, :, 0]
        for pr, snap in adv.snapshots.items():
            self.snaps[pr] = snap[0, -1][self.shown]

    def payload(self, i0: int, i1: int) -> dict[str, Any]:
        """Per-step chart data of steps ``[i0, i1)``: times in s, positions in mm, ESS / N."""
        n = self.cfg.params.particles
        sl = slice(i0, i1)
        out: dict[str, Any] = {
            "start": i0,
            "time": _floats(self.time[sl], 6),
            "true_x": _floats(self.true_x[sl] * 1e3, 5),
            "obs": _floats(self.obs[sl] * 1e3, 5),
            "contact": _floats(self.contact[sl], 0),
            "kalman_x": _floats(self.kalman_x[sl] * 1e3, 5),
            "conf": {}, "x": {}, "std": {}, "ess": {},
        }
        for pr in self.pairs:
            name = f"{pr[0]}/{pr[1]}"
            a = self.out[pr][sl]
            out["conf"][name] = _floats(a[:, 0], 4)
            out["x"][name] = _floats(a[:, 1] * 1e3, 5)
            out["std"][name] = _floats(a[:, 2] * 1e3, 5)
            out["ess"][name] = _floats(a[:, 3] / n, 4)
        return out

    def nbytes(self) -> int:
        arrays = [self.time, self.true_x, self.obs, self.contact, self.kalman_x, *self.out.values(), *self.snaps.values()]
        engine = sum(pf.x.nbytes * 6 for pf in self.engine.filters.values())
        return int(sum(a.nbytes for a in arrays) + engine)


class LiveSession:
    """One tab's run, playback state and scene(s); see the module docstring."""

    def __init__(self, sid: str, cfg: RunConfig, settings: LiveSettings, pool: ThreadPoolExecutor):
        self.sid = sid
        self.settings = settings
        self.pool = pool
        self.run_: _Run = _Run(cfg)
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
        self.closer: Callable[[], Awaitable[None]] | None = None
        self.views: dict[int, scene_mod.SceneView] = {}
        self.inbox: asyncio.Queue[tuple[str, Any]] = asyncio.Queue()
        self.task: asyncio.Task[None] | None = None
        self.closed = False
        self.last_latency_s: float | None = None
        self._due = 0.0
        self._last_tick = 0.0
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

    def connect(self, sender: Sender) -> None:
        self.sender = sender
        self.detached_at = None
        self.last_seen = time.monotonic()
        self.post("hello")

    def disconnect(self, sender: Sender) -> None:
        if self.sender is sender:
            self.sender = None
            self.detached_at = time.monotonic()
            self.post("pause")

    async def close(self) -> None:
        self.closed = True
        if self.sender is not None and self.closer is not None:
            await self.closer()
        if self.task is not None:
            self.task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self.task
        self.views.clear()

    def describe(self) -> dict[str, Any]:
        r = self.run_
        return {"id": self.sid, "connected": self.sender is not None, "viser_clients": sorted(self.views),
                "row": r.row, "steps": r.steps, "playing": self.playing, "speed": self.speed,
                "config": r.cfg.to_dict(), "bytes": r.nbytes(),
                "idle_s": round(time.monotonic() - self.last_seen, 3),
                "scene": {str(cid): v.node_names() for cid, v in self.views.items()}}

    # ------------------------------------------------------------------ the actor
    async def _send(self, msg: dict[str, Any]) -> None:
        if self.sender is None:
            return
        try:
            await self.sender(json.dumps(msg, separators=(",", ":"), allow_nan=False))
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
                await self._send({"type": "error", "message": "internal error in the live session; see the server log"})

    async def _handle(self, cmds: list[tuple[str, Any]]) -> None:
        # Coalesce: only the last config of a burst is computed; the others are superseded.
        last_cfg = max((i for i, (k, _) in enumerate(cmds) if k == "config"), default=-1)
        for i, (kind, data) in enumerate(cmds):
            if kind == "config" and i != last_cfg:
                continue
            await self._command(kind, data)

    async def _command(self, kind: str, data: Any) -> None:
        r = self.run_
        if kind == "hello":
            await self._send({"type": "hello", "session": self.sid, "viser_path": f"/viser/?session={self.sid}",
                              "limits": self.settings.limits()})
            await self._announce(full=True)
        elif kind == "config":
            await self._apply_config(data.get("config") if isinstance(data, Mapping) else data)
        elif kind == "play":
            if r.row >= r.steps:
                await self._restart(r.cfg, keep_playhead=False)
            self.playing = True
            self._due = 0.0
            self._last_tick = time.monotonic()
            await self._state()
        elif kind == "pause":
            self.playing = False
            self.target = min(self.target, self.run_.row)
            await self._state()
        elif kind == "step":
            self.playing = False
            n = int(data.get("n", 1)) if isinstance(data, Mapping) else 1
            self.target = min(r.steps, r.row + max(1, n))
            await self._catch_up()
            await self._state()
        elif kind == "end":
            self.target = r.steps
            await self._state()
        elif kind == "reset":
            self.playing = False
            await self._restart(r.cfg, keep_playhead=False)
        elif kind == "speed":
            v = data.get("value") if isinstance(data, Mapping) else None
            if isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) and 0.001 <= v <= 100:
                self.speed = float(v)
                await self._state()
            else:
                await self._send({"type": "invalid", "errors": [{"path": "speed", "message": f"got {v!r}; expected a number in [0.001, 100] (× real time)"}]})
        elif kind == "camera":
            view = data.get("view") if isinstance(data, Mapping) else None
            if view in scene_mod.ZOOMS:
                rebuild = scene_mod.ZOOMS[str(view)] != scene_mod.ZOOMS[self.view]
                self.view = str(view)
                for v in self.views.values():
                    if rebuild:  # another X scale: new geometry
                        await self._in_pool(self._build_view, v)
                    else:
                        await self._in_pool(v.frame_camera, self.view)
        elif kind == "theme":
            dark = bool(data.get("dark")) if isinstance(data, Mapping) else False
            if dark != self.dark:
                self.dark = dark
                for v in self.views.values():
                    await self._in_pool(self._theme_view, v)
        elif kind == "viser_attach":
            client = data
            view = scene_mod.SceneView(client, self.dark)
            self.views[client.client_id] = view
            await self._in_pool(self._build_view, view)
            await self._send({"type": "scene", "clients": sorted(self.views)})
        elif kind == "viser_detach":
            self.views.pop(data.client_id, None)
        elif kind == "latency":
            v = data.get("ms") if isinstance(data, Mapping) else None
            if isinstance(v, (int, float)) and math.isfinite(v):
                self.last_latency_s = float(v) / 1e3
        else:
            await self._send({"type": "error", "message": f"unknown message type {kind!r}"})

    async def _apply_config(self, data: Any) -> None:
        try:
            cfg = parse_page_config(data, self.settings)
        except ConfigError as e:
            await self._send({"type": "invalid", "errors": [{"path": p, "message": m} for p, m in e.errors],
                              "config": self.run_.cfg.to_dict()})
            return
        if cfg == self.run_.cfg:
            await self._send({"type": "applied", "gen": self.gen, "unchanged": True})
            return
        await self._restart(cfg, keep_playhead=True)

    async def _restart(self, cfg: RunConfig, *, keep_playhead: bool) -> None:
        old = self.run_
        row = old.row if keep_playhead else 0
        new = await self._in_pool(_Run, cfg)
        relayout = (old.pairs != new.pairs or old.cfg.params.wall != cfg.params.wall
                    or old.cfg.params.x0 != cfg.params.x0)
        self.run_ = new
        self.gen += 1
        self.target = min(row, new.steps)
        self._due = 0.0
        if relayout:
            for v in self.views.values():
                v.lay = None  # stale: not drawn until rebuilt below
        await self._announce(full=False)
        await self._catch_up()  # the charts first (the page measures its latency on them) ...
        for v in self.views.values():  # ... then the scene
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
        msg = {"type": "steps", "gen": gen, "row": r.row, "steps": r.steps, "onset": r.onset_time(), **r.payload(i0, i1)}
        await self._send(msg)  # the charts first; the scene follows
        t1 = time.perf_counter()
        if self.views:
            await self._in_pool(self._draw_all, r)
        log.debug("session %s: %d steps computed and sent in %.1f ms, scene %.1f ms", self.sid, i1 - i0,
                  (t1 - t0) * 1e3, (time.perf_counter() - t1) * 1e3)
        return i1 - i0

    def _draw_all(self, r: _Run) -> None:
        """In a pool thread: move every scene of this session to the run's current step."""
        for v in list(self.views.values()):
            self._draw_view(v, r)

    def _draw_view(self, v: scene_mod.SceneView, r: _Run | None = None) -> None:
        r = r or self.run_
        try:
            v.update(r.true_x_now, r.snaps)
        except Exception as e:  # a client that went away mid-update
            log.debug("scene update failed: %s", e)

    def _build_view(self, v: scene_mod.SceneView) -> None:
        r = self.run_
        try:
            v.client.gui.configure_theme(dark_mode=self.dark, show_logo=False, show_share_button=False)
            v.client.gui.main_panel.minimize()
            v.build(scene_mod.layout(r.pairs, r.cfg.params.wall, r.cfg.params.x0, self.view), self.view)
            v.update(r.true_x_now, r.snaps)
        except Exception:
            log.warning("drawing the scene of session %s failed", self.sid, exc_info=True)

    def _theme_view(self, v: scene_mod.SceneView) -> None:
        v.dark = self.dark
        self._build_view(v)

    async def _announce(self, *, full: bool) -> None:
        """Tell the page what the current run is (it rebuilds its charts), then its data so far."""
        r = self.run_
        p = r.cfg.params
        await self._send({
            "type": "run", "gen": self.gen, "config": r.cfg.to_dict(), "pairs": [pair_info(pr) for pr in r.pairs],
            "steps": r.steps, "dt": r.dt, "wall_mm": p.wall * 1e3, "x0_mm": p.x0 * 1e3, "particles": p.particles,
            "ess_threshold": p.ess_threshold, "detect_threshold": p.confidence_threshold, "target": self.target,
            "shown_particles": len(r.shown),
        })
        if full and r.row > 0:
            await self._send({"type": "steps", "gen": self.gen, "row": r.row, "steps": r.steps,
                              "onset": r.onset_time(), **r.payload(0, r.row)})
        await self._state()

    async def _state(self) -> None:
        r = self.run_
        await self._send({"type": "state", "gen": self.gen, "playing": self.playing, "speed": self.speed,
                          "row": r.row, "steps": r.steps, "time": r.row * r.dt, "done": r.row >= r.steps,
                          "catching_up": self.target > r.row, "scene_clients": len(self.views)})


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
        await loop.run_in_executor(self.pool, lambda: _Run(self.default_config).compute(2))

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
            # Make room by dropping the longest-closed session; never a connected one.
            closed = sorted((s for s in self.sessions.values() if s.sender is None),
                            key=lambda s: s.detached_at or 0.0)
            if not closed:
                raise SessionLimit(f"the server already runs {len(self.sessions)} live sessions (one per open "
                                   f"tab), its limit; close a tab, or raise CSFILTER_LIVE_MAX_SESSIONS")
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

    async def drop(self, sid: str) -> None:
        sess = self.sessions.pop(sid, None)
        if sess is not None:
            await sess.close()

    # viser callbacks (viser's threads)
    def attach_viser(self, sid: str, client: Any) -> None:
        sess = self.sessions.get(sid)
        if sess is not None:
            sess.post_threadsafe("viser_attach", client)

    def detach_viser(self, sid: str, client: Any) -> None:
        sess = self.sessions.get(sid)
        if sess is not None:
            sess.post_threadsafe("viser_detach", client)

    def reap(self, now: float | None = None) -> list[str]:
        """Sessions to drop now: tab closed for longer than ``grace_s``, or silent for ``idle_s``."""
        now = time.monotonic() if now is None else now
        s = self.settings
        return [sid for sid, x in self.sessions.items()
                if (x.sender is None and x.detached_at is not None and now - x.detached_at > s.grace_s)
                or now - x.last_seen > s.idle_s]

    async def _reap_loop(self) -> None:
        while True:
            await asyncio.sleep(self.settings.reap_every_s)
            for sid in self.reap():
                log.info("dropping live session %s", sid)
                await self.drop(sid)
