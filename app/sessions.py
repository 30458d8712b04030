"""Live dashboard sessions: one per browser tab, each with its own run, playhead and 3-D scene.

A :class:`LiveSession` owns one :class:`csfilter.runner.Session` (every selected (filter, model)
pair over ``trials`` trials, and the Kalman baseline) and steps it *live*: while playing, each
frame (``fps`` per second) advances the engine by as many steps as the playback speed asks for
(``speed × (1 / dt)`` steps per second of wall time, so 1× is real time) and sends those steps
to the page as one small ``steps`` message, which the page appends to its charts. The particles
of trial 0 at the last step of each frame go to the session's viser client(s) (:mod:`app.scene`).

A change of any setting builds a new engine from t = 0 with the same seed (so the change is
comparable: the same sensor noise, the same particle draws) and recomputes at once up to the
current playhead. Traces that came out bit-identical to the previous run's (K changes nothing
for a rigid-model filter) are not sent again: the message names them in ``same`` and the page
keeps what it has. A setting that is refused (outside the schema's range, an unstable K/C, above
the dashboard's limits) blocks only itself: the other fields of the same message are applied,
and the answer names the refused fields with their messages.

Each session runs as one asyncio task (an actor): commands from the page and from viser are
queued and handled in order, coalescing bursts (a dragged slider sends many values; only the
last one is computed). Engine work runs in a small thread pool, in chunks of at most
``chunk_s`` seconds, so the event loop stays responsive and a new setting interrupts a long
recomputation.

Classroom: besides its owner (the tab that controls it) a session has any number of read-only
*followers* (``/?follow=TOKEN``). Every message is serialised once and queued to each follower;
a follower that cannot keep up is resynchronised with the whole run instead of slowing the
others, so a class costs the server one session. Followers' 3-D scenes are redrawn at most
``follower_fps`` times a second.

Teaching: with a teaching pair set, the last step of each computation is captured in its three
stages (predict, weight, resample) for that pair: weighted histograms of the particle positions
for the page and the shown particles of each stage for the scene.

Memory is bounded per session and in total. A session keeps, per pair, a few floats per step
(confidence, mean, std, ESS, velocity, force; a 10–90 % band over trials), for at most
``max_steps`` steps, plus the particle state of the *current* step only. Limits: particles per
filter ≤ ``max_particles``, particles × pairs × trials ≤ ``max_particle_states``, steps ≤
``max_steps``, trials ≤ ``max_trials``, sessions ≤ ``max_sessions``, followers ≤
``max_followers``. A session whose owner's websocket closed is dropped after ``grace_s`` once no
follower watches it (a reconnect within that time resumes it); one whose owner has sent nothing
for ``idle_s`` is dropped too.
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
from csfilter.metrics import summarize
from csfilter.params import ConfigError, RunConfig, preset_params
from csfilter.runner import Advance, Session
from csfilter.scenario import Trajectory, TrajectoryScenario, log_config, log_wall_defaults, simulate
from csfilter.style import COLORS, DASH, LABELS, MARKERS

from . import scene as scene_mod

log = logging.getLogger("csfilter.live")

F64 = NDArray[np.float64]
Pair = tuple[str, str]
Sender = Callable[[str | bytes], Awaitable[None]]  # text: a JSON message; bytes: a binary steps frame

SPEEDS: tuple[float, ...] = (0.02, 0.05, 0.1, 0.25, 0.5, 1.0, 2.0, 5.0)
DEFAULT_CONFIG: dict[str, Any] = {
    "preset": "virtual",
    "filters": ["sir", "nipf", "nspf", "pjpf", "fspf"],
    "models": ["rigid"],
    "seed": 0,
}
PAGE_KEYS = ("preset", "params", "filters", "models", "seed", "trials", "wall")
# Keys of a full run config the dashboard accepts but sets itself (a config file from
# `csfilter run` may hold them).
FIXED_KEYS = ("kalman", "traces")
# Fields kept per pair and step, looked up by name in each filter's out_fields.
_KEEP = ("confidence", "mean_x", "std_x", "ess", "mean_v", "mean_u")
# With the wall estimated, also its posterior (trial 0): the mean and the 90 % interval's ends.
_KEEP_MAP = ("wall_mean", "wall_q05", "wall_q95")
# Bins of the weighted histogram of the particles' walls drawn in the scene (a stack of thin walls).
WALL_BINS = scene_mod.MAP_BINS
STAGES = ("before", "predict", "weight", "resample")
COMMON = "*common"  # in a steps message's "same": the truth, sensor and Kalman traces are unchanged
HIST_BINS = 48
# Metrics shown in the page's table (engine names) plus the session's own off-contact confidence.
TABLE_METRICS = ("detection_delay", "false_alarm", "rmse_pos_pre", "rmse_pos", "rmse_obs", "post_confidence",
                 "off_confidence", "drops", "brier", "wall_estimate", "wall_error", "wall_width90", "wall_cover90",
                 "wall_converge_time")


def _f(env: str, default: float, help: str, kind: str = "float") -> Any:
    return field(default=default, metadata={"env": env, "help": help, "kind": kind})


@dataclass(frozen=True)
class LiveSettings:
    """Limits of the live dashboard; each can be set with its ``CSFILTER_LIVE_*`` variable."""

    max_sessions: int = _f("CSFILTER_LIVE_MAX_SESSIONS", 16, "live sessions (browser tabs) at once", "int")
    max_followers: int = _f("CSFILTER_LIVE_MAX_FOLLOWERS", 300, "read-only viewers (follow links) of all sessions together", "int")
    grace_s: float = _f("CSFILTER_LIVE_GRACE_S", 30.0, "a session whose tab closed is dropped after this, s")
    idle_s: float = _f("CSFILTER_LIVE_IDLE_S", 4 * 3600.0, "a session whose tab sent nothing for this long is dropped, s")
    max_particles: int = _f("CSFILTER_LIVE_MAX_PARTICLES", 100_000, "particles per filter in the dashboard", "int")
    max_particle_states: int = _f("CSFILTER_LIVE_MAX_PARTICLE_STATES", 200_000, "particles × (filter, model) pairs × trials of one session", "int")
    max_steps: int = _f("CSFILTER_LIVE_MAX_STEPS", 20_000, "steps of one dashboard run", "int")
    max_trials: int = _f("CSFILTER_LIVE_MAX_TRIALS", 50, "trials of one dashboard run (the 10–90 % band)", "int")
    fps: float = _f("CSFILTER_LIVE_FPS", 30.0, "frames per second sent to a playing page")
    follower_fps: float = _f("CSFILTER_LIVE_FOLLOWER_FPS", 4.0, "3-D scene redraws per second for read-only viewers")
    chunk_s: float = _f("CSFILTER_LIVE_CHUNK_S", 0.12, "longest engine computation between two looks at new commands, s")
    reap_every_s: float = _f("CSFILTER_LIVE_REAP_EVERY_S", 5.0, "how often closed and idle sessions are looked for, s")
    retry_s: float = _f("CSFILTER_LIVE_RETRY_S", 5.0, "a tab refused for capacity tries again after this, s")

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
                "max_steps": self.max_steps, "max_trials": self.max_trials, "speeds": list(SPEEDS),
                "grace_s": self.grace_s, "retry_s": self.retry_s}


class SessionLimit(RuntimeError):
    """No room for another live session (or viewer)."""


def dashboard_problems(cfg: RunConfig, s: LiveSettings) -> list[tuple[str, str]]:
    """What the live dashboard refuses beyond the schema (sizes that would not stay live)."""
    out: list[tuple[str, str]] = []
    p = cfg.params
    big = "; use `csfilter run` or POST /api/runs for bigger runs"
    n = len(cfg.pairs)
    if cfg.trials > s.max_trials:
        out.append(("trials", f"got {cfg.trials}; the live dashboard runs at most {s.max_trials} trials{big}"))
    if p.particles > s.max_particles:
        out.append(("params.particles", f"got {p.particles}; the live dashboard runs at most {s.max_particles} particles per filter{big}"))
    elif p.particles * n * cfg.trials > s.max_particle_states:
        t = cfg.trials
        each = s.max_particle_states // (n * t)
        what = f"{n} filter/model pairs" + (f" × {t} trials" if t > 1 else "")
        out.append(("params.particles", f"{p.particles} particles × {what} = {p.particles * n * t}; the live "
                    f"dashboard runs at most {s.max_particle_states} particles in all (at most "
                    f"{each} each for {what}){big}"))
    if p.steps > s.max_steps:
        out.append(("params.steps", f"got {p.steps}; the live dashboard keeps every step and runs at most {s.max_steps} steps{big}"))
    return out


def parse_page_config(data: object, s: LiveSettings) -> RunConfig:
    """The run config for what the page asks: ``{preset, params, filters, models, seed, trials}``.

    ``wall`` is ``known`` or ``estimated`` (then the priors are the map's parameters in
    ``params``). Per-step traces and the Kalman baseline are on (``kalman`` and ``traces`` of a
    loaded config file are accepted and set by the dashboard): the same config ``csfilter run``
    and POST /api/runs accept (``to_dict()`` is what "download config" gives). Raises
    :class:`ConfigError`.
    """
    if not isinstance(data, Mapping):
        raise ConfigError([("", f"expected a JSON object, got {type(data).__name__}")])
    errors = [(str(k), f"not a dashboard setting; allowed: {', '.join(PAGE_KEYS)}") for k in data
              if k not in PAGE_KEYS and k not in FIXED_KEYS]
    if errors:
        raise ConfigError(errors)
    cfg = RunConfig.from_dict({"trials": 1, **{k: data[k] for k in PAGE_KEYS if k in data},
                               "traces": "summary", "kalman": True})
    problems = dashboard_problems(cfg, s)
    if problems:
        raise ConfigError(problems)
    return cfg


# What a log's wall defaults set (csfilter.scenario.log_wall_defaults): restored when the page
# goes back from a log to the simulation.
LOG_WALL_PARAMS = ("wall_prior", "wall_prior_mean", "wall_prior_std", "wall_prior_lo", "wall_prior_hi")


def log_page_config(cfg: RunConfig, traj: Trajectory) -> tuple[RunConfig, str | None]:
    """The page's settings ``cfg`` for the recorded log ``traj``, with the wall defaults of
    ``csfilter run --log`` and POST /api/runs: ``(config, note)``.

    What the page holds beyond its preset counts as given, as a flag or a field does on the
    command line. So a wall the user set (``params.wall`` differs from the preset's) is kept
    known; otherwise the wall is estimated, from the user's own wall prior if any field of it
    was changed, else from a prior around the log's furthest position
    (:func:`csfilter.scenario.log_wall_defaults`). The log sets the time step and length and
    one trial (:func:`csfilter.scenario.log_config`). ``note`` says what was assumed (None if
    nothing). Raises :class:`ConfigError` when the settings cannot take the log.
    """
    base = preset_params(cfg.preset).to_dict()
    d = cfg.to_dict()
    given = {k: v for k, v in d["params"].items() if base.get(k) != v}
    data: dict[str, Any] = {**d, "params": given, "trials": 1}
    if cfg.wall == "known" and "wall" not in given:
        data.pop("wall")  # the page's default, not the user's word: a log without a wall estimates it
    data, note = log_wall_defaults(data, traj)
    return log_config(RunConfig.from_dict(data), traj), note


def resolve_page_config(data: object, current: RunConfig, s: LiveSettings) -> tuple[RunConfig | None, list[tuple[str, str]]]:
    """Apply what can be applied of ``data``: ``(config, refused)``.

    Each refused field keeps the value of ``current`` and the rest of the message is applied, so
    one bad value never blocks the others. ``config`` is None only when nothing can be made of
    the message (it is not an object).
    """
    try:
        return parse_page_config(data, s), []
    except ConfigError as e:
        refused = list(e.errors)
    if not isinstance(data, Mapping):
        return None, refused
    cur = current.to_dict()
    d: dict[str, Any] = {k: v for k, v in data.items()}
    if isinstance(d.get("params"), Mapping):
        d["params"] = dict(d["params"])
    errs = refused = _blame(refused, d, cur)
    for _ in range(6):  # each round replaces the refused fields; stability can name a partner
        for path, _msg in errs:
            head = path.split(".")[0].split("[")[0]
            if head == "params" and "." in path and isinstance(d.get("params"), dict):
                name = path.split(".", 1)[1]
                if name in cur["params"]:
                    d["params"][name] = cur["params"][name]
                else:
                    d["params"].pop(name, None)
            elif head in cur:
                d[head] = cur[head]
            else:
                d.pop(head, None)
        try:
            return parse_page_config(d, s), refused
        except ConfigError as e:
            errs = _blame(list(e.errors), d, cur)
            refused += [x for x in errs if x not in refused]
    return None, refused


def _blame(errors: list[tuple[str, str]], data: Mapping[str, Any], cur: Mapping[str, Any]) -> list[tuple[str, str]]:
    """``errors`` laid on the fields the message changed.

    A check across the fields of one prior (a uniform prior's low < high) names one of them; when
    the message left that one as it was, the fault is a partner's that it changed (the low end
    typed above the high end, the kind switched to uniform): the error goes to that partner, so
    the page marks the control the user typed in, keeps what was typed there, and putting the
    partner back makes the rest of the message valid.
    """
    params = data.get("params")
    now = cur.get("params", {})
    if not isinstance(params, Mapping):
        return errors
    out: list[tuple[str, str]] = []
    for path, msg in errors:
        name = path[len("params."):] if path.startswith("params.") else ""
        if "_prior" in name and name in now and params.get(name) == now[name]:
            group = name.split("_prior")[0] + "_prior"
            moved = [k for k, v in params.items() if k.startswith(group) and k in now and v != now[k]]
            if moved:
                out += [(f"params.{k}", msg) for k in moved if (f"params.{k}", msg) not in out]
                continue
        if (path, msg) not in out:
            out.append((path, msg))
    return out


def _floats(a: F64, nd: int) -> list[float | None]:
    """JSON-safe list (NaN → null), rounded to ``nd`` decimals."""
    return [None if v != v else v for v in np.round(np.asarray(a, np.float64), nd).tolist()]


def _rounded(a: F64, nd: int) -> F64:
    """``a`` rounded to ``nd`` decimals as float64 (NaN stays NaN): what the page is sent."""
    return np.asarray(np.round(np.asarray(a, np.float64), nd), np.float64)


# ---------------------------------------------------------------------- the steps wire format
# A "steps" message carries thousands of numbers per change. It goes as one binary websocket
# frame, not JSON: a little-endian uint32 n, n bytes of a JSON header (padded with spaces so
# that the arrays start at a multiple of 8 bytes), then float64 little-endian arrays of
# header["count"] values each, in the order header["arrays"] lists them as [key, pair] (pair ""
# for the truth, sensor and Kalman traces). NaN stands for "no value" (JSON's null). The page
# reads the arrays in place (Float64Array views over the frame); encoding costs a memcpy, not a
# float-to-text conversion per number.
Arrays = list[tuple[str, str, F64]]


def encode_steps(head: Mapping[str, Any], arrays: Arrays) -> bytes:
    """One binary ``steps`` frame (see above) from its header fields and ``(key, pair, values)``."""
    count = int(head["count"])
    header = {**head, "arrays": [[k, pr] for k, pr, _ in arrays]}
    text = json.dumps(header, separators=(",", ":"), allow_nan=False).encode()
    text += b" " * (-(4 + len(text)) % 8)
    body = np.empty((len(arrays), count), "<f8")
    for i, (_k, _pr, a) in enumerate(arrays):
        body[i] = a
    return len(text).to_bytes(4, "little") + text + body.tobytes()


def decode_message(data: str | bytes) -> dict[str, Any]:
    """A message of the page's websocket as a dict: JSON as it is; a binary ``steps`` frame with its
    arrays as lists (NaN → None) placed as the JSON form had them — the truth, sensor and Kalman
    traces at the top, per pair under their key (``conf``, ``x``, …) and the 10–90 % band under
    ``band`` (for Python clients and tests)."""
    if isinstance(data, str):
        out: dict[str, Any] = json.loads(data)
        return out
    n = int.from_bytes(data[:4], "little")
    head: dict[str, Any] = json.loads(data[4:4 + n])
    count = int(head["count"])
    body = np.frombuffer(data, "<f8", offset=4 + n).reshape(len(head["arrays"]), count) if count else \
        np.zeros((len(head["arrays"]), 0))
    msg = {k: v for k, v in head.items() if k != "arrays"}
    for key in PER_PAIR:
        msg.setdefault(key, {})
    for (key, pr), row in zip(head.pop("arrays"), body, strict=True):
        values = [None if v != v else v for v in row.tolist()]
        if not pr:
            msg[key] = values
        elif key in BAND_KEYS:
            msg.setdefault("band", {}).setdefault(pr, {})[key] = values
        else:
            msg.setdefault(key, {})[pr] = values
    return msg


def pair_info(pair: Pair) -> dict[str, Any]:
    f, m = pair
    return {"name": f"{f}/{m}", "filter": f, "model": m, "label": f"{LABELS[f]} {m}", "color": COLORS[f],
            "dash": DASH[m], "marker": MARKERS[f], "description": VARIANTS[f].description}


def _same(a: F64, b: F64) -> bool:
    return a.shape == b.shape and bool(np.array_equal(a, b, equal_nan=True))


def wall_posterior(walls: F64, weights: F64, quantiles: Mapping[str, float] | None = None) -> dict[str, Any]:
    """The wall posterior of one filter's cloud as the scene draws it: a weighted histogram of the
    particles' walls ``walls`` (N,) m with ``weights`` (N,) over WALL_BINS bins between the
    smallest and largest wall (``edges`` m, ``share`` of the weight per bin), the weighted
    ``mean`` and the 5 % and 95 % quantiles ``q05``, ``q95`` (given: the engine's, else computed
    here, as the smallest wall whose cumulative weight reaches the level)."""
    w = np.clip(np.nan_to_num(np.asarray(weights, np.float64)), 0.0, None)
    x = np.asarray(walls, np.float64)
    total = float(w.sum())
    w = w / total if total > 0 else np.full(len(x), 1.0 / max(len(x), 1))
    lo, hi = float(x.min()), float(x.max())
    edges = np.linspace(lo, hi, WALL_BINS + 1) if hi > lo else np.array([lo, hi])
    share = np.histogram(x, edges, weights=w)[0] if hi > lo else np.array([1.0])
    if quantiles is None:
        order = np.argsort(x)
        cdf = np.cumsum(w[order])
        qs = {f"q{round(q * 100):02d}": float(x[order][min(int(np.searchsorted(cdf, q)), len(x) - 1)])
              for q in (0.05, 0.95)}
    else:
        qs = {k: float(quantiles[k]) for k in ("q05", "q95")}
    return {"edges": edges, "share": share, "mean": float((w * x).sum()), **qs}


# Keys of a steps message: the truth, sensor and Kalman traces, the per-pair traces, the band.
COMMON_KEYS = ("time", "true_x", "true_v", "true_u", "lam", "reading", "obs", "contact", "kalman_x", "kalman_v")
PER_PAIR = ("conf", "x", "std", "ess", "v", "u")
MAP_KEYS = ("w_mean", "w_q05", "w_q95")
BAND_KEYS = ("conf_lo", "conf_hi", "x_lo", "x_hi")


class _Run:
    """The engine of one config plus the per-step traces kept for the page (trial 0, bands)."""

    def __init__(self, cfg: RunConfig, log_traj: Trajectory | None = None):
        self.log_traj = log_traj
        self.engine = Session(cfg, TrajectoryScenario(log_traj) if log_traj is not None else None, traces="none")
        self.cfg = self.engine.config  # a log sets its own time step and length
        self.steps = self.engine.steps
        self.dt = self.engine.dt
        self.trials = self.engine.trials
        self.pairs: list[Pair] = list(self.engine.filters)
        s = self.steps
        p = self.cfg.params
        self.mapped = self.cfg.estimates_wall
        # the wall drawn as the truth: the simulated world's, or the one given to the filters;
        # none for an estimated wall on a recorded log (the scene then centres on the prior)
        self.true_wall: float | None = p.wall if (not self.mapped or self.engine.scenario.has_truth) else None
        centre = p.wall_prior_mean if p.wall_prior == "normal" else 0.5 * (p.wall_prior_lo + p.wall_prior_hi)
        self.origin = self.true_wall if self.true_wall is not None else float(centre)
        fields = next(iter(self.engine.filters.values())).out_fields  # the same columns for every filter
        self.keep = [fields.index(k) for k in _KEEP]
        self.keep_map = [fields.index(k) for k in _KEEP_MAP] if self.mapped else []
        self._i_conf, self._i_x = fields.index("confidence"), fields.index("mean_x")
        self._i_res = fields.index("resampled")
        self.out = {pr: np.full((s, len(_KEEP)), np.nan) for pr in self.pairs}
        self.map_out = {pr: np.full((s, len(_KEEP_MAP)), np.nan) for pr in self.pairs} if self.mapped else {}
        self.wall_now: dict[Pair, dict[str, Any]] = {}
        self.band = {pr: np.full((s, 4), np.nan) for pr in self.pairs} if self.trials > 1 else {}
        self.time = np.full(s, np.nan)
        self.truth = {k: np.full(s, np.nan) for k in ("true_x", "true_v", "true_u", "lam", "contact", "obs", "reading")}
        self.kalman_x = np.full(s, np.nan)
        self.kalman_v = np.full(s, np.nan)
        # off-contact confidence (mean confidence while truly not in contact), per pair and trial
        self._off_sum = {pr: np.zeros(self.trials) for pr in self.pairs}
        self._off_n = 0
        n = self.cfg.params.particles
        self.shown = scene_mod.subset(n, self.cfg.seed)
        self.snaps: dict[Pair, F64] = {}
        r0 = self.engine.first_rows
        self.true_x_now: float = float(r0.true_x[0]) if r0.true_x is not None else math.nan
        for pr, pf in self.engine.filters.items():
            idx = self.shown
            self.snaps[pr] = np.stack([pf.x[0, idx], pf.v[0, idx], pf.weights[0, idx], pf.contact[0, idx].astype(float)], axis=1)
            if self.mapped:  # the prior
                self.wall_now[pr] = wall_posterior(pf.walls[0], pf.weights[0])
        self.sec_per_step = 1e-5 * max(1, n) * len(self.pairs) * self.trials / 1e3 + 2e-5  # refined by timing
        self.teach_pair: Pair | None = None
        self.stages: dict[str, Any] | None = None
        self.stage_snaps: list[F64] = []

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
            pre = self._before() if last and self.teach_pair is not None else None
            adv = eng.advance(k, snapshot=last)
            self._store(adv)
            if pre is not None:
                self._stages(pre, adv)
            done = eng.row - i0
        per = (time.perf_counter() - t0) / n
        self.sec_per_step = 0.7 * self.sec_per_step + 0.3 * per
        return i0, eng.row

    def _store(self, adv: Advance) -> None:
        rows = adv.rows
        i0 = rows.start - 1
        sl = slice(i0, i0 + rows.count)
        self.time[sl] = rows.time
        tr = self.truth
        for key, arr in (("true_x", rows.true_x), ("true_v", rows.true_v), ("true_u", rows.true_force),
                         ("lam", rows.contact_force)):
            if arr is not None:
                tr[key][sl] = arr
        if rows.true_x is not None:
            self.true_x_now = float(rows.true_x[-1])
        if rows.true_contact is not None:
            tr["contact"][sl] = rows.true_contact
        tr["obs"][sl] = rows.obs[0]
        tr["reading"][sl] = rows.reading[0]
        off = None if rows.true_contact is None else ~np.asarray(rows.true_contact, bool)
        if off is not None:
            self._off_n += int(off.sum())
        for pr, out in adv.outputs.items():
            self.out[pr][sl] = out[0][:, self.keep]
            if self.mapped:
                self.map_out[pr][sl] = out[0][:, self.keep_map]
            if self.trials > 1:
                q = np.quantile(out[:, :, [self._i_conf, self._i_x]], [0.1, 0.9], axis=0)  # (2, S, 2)
                self.band[pr][sl] = np.stack([q[0, :, 0], q[1, :, 0], q[0, :, 1], q[1, :, 1]], axis=1)
            if off is not None:
                self._off_sum[pr] += out[:, off, self._i_conf].sum(axis=1)
        if adv.kalman is not None:
            self.kalman_x[sl] = adv.kalman[0, :, 0]
            self.kalman_v[sl] = adv.kalman[0, :, 1]
        for pr, snap in adv.snapshots.items():
            self.snaps[pr] = snap[0, -1][self.shown]
            if self.mapped:  # every particle's wall (the weights before resampling, as the engine's quantiles)
                q = self.map_out[pr][sl][-1]
                self.wall_now[pr] = wall_posterior(snap[0, -1][:, 4], snap[0, -1][:, 2], {"q05": q[1], "q95": q[2]})

    # ------------------------------------------------------------------ teaching: one step in stages
    def _before(self) -> dict[str, Any]:
        assert self.teach_pair is not None
        pf = self.engine.filters[self.teach_pair]
        return {"row": self.engine.row, "x": pf.x[0].copy(), "v": pf.v[0].copy(), "w": pf.weights[0].copy(),
                "contact": pf.contact[0].astype(float), "true_x": self.true_x_now}

    def _stages(self, pre: dict[str, Any], adv: Advance) -> None:
        pr = self.teach_pair
        assert pr is not None
        pf = self.engine.filters[pr]
        snap = adv.snapshots[pr][0, -1]  # after predict and weight, before resampling: (N, 4)
        out = adv.outputs[pr][0, -1]
        post = {"x": pf.x[0].copy(), "v": pf.v[0].copy(), "w": pf.weights[0].copy(), "contact": pf.contact[0].astype(float)}
        clouds = [
            (pre["x"], pre["v"], pre["w"], pre["contact"]),
            (snap[:, 0], snap[:, 1], pre["w"], snap[:, 3]),
            (snap[:, 0], snap[:, 1], snap[:, 2], snap[:, 3]),
            (post["x"], post["v"], post["w"], post["contact"]),
        ]
        rows = adv.rows
        k = pre["row"]
        true_next = float(rows.true_x[-1]) if rows.true_x is not None else math.nan
        obs_next = float(rows.obs[0, -1])
        wall = self.true_wall if self.true_wall is not None else self.origin
        xs_mm = [c[0] * 1e3 for c in clouds]
        lo = min(float(np.quantile(x, 0.002)) for x in xs_mm)
        hi = max(float(np.quantile(x, 0.998)) for x in xs_mm)
        marks = [v * 1e3 for v in (pre["true_x"], true_next, obs_next) if math.isfinite(v)]
        lo, hi = min([lo, *marks]), max([hi, *marks])
        width = max(hi - lo, 0.2)
        if wall * 1e3 - hi < 2.0 * width:  # the wall is near: show it
            hi = max(hi, wall * 1e3)
            lo = min(lo, wall * 1e3)
        pad = 0.08 * max(hi - lo, 0.2)
        edges = np.linspace(lo - pad, hi + pad, HIST_BINS + 1)
        stages = []
        for name, (x, _v, w, c) in zip(STAGES, clouds, strict=True):
            wn = w / w.sum() if w.sum() > 0 else np.full(len(w), 1.0 / len(w))
            hist, _ = np.histogram(x * 1e3, edges, weights=wn)
            mean = float((wn * x).sum())
            stages.append({
                "name": name, "hist": _floats(hist, 5), "mean_mm": mean * 1e3,
                "std_mm": float(np.sqrt(max(float((wn * (x - mean) ** 2).sum()), 0.0))) * 1e3,
                "ess": float(1.0 / np.sum(wn * wn)) / len(wn), "confidence": float((wn * c).sum()),
                "distinct": int(np.unique(x).size),
            })
        p = self.cfg.params
        self.stages = {
            "pair": f"{pr[0]}/{pr[1]}", "filter": pr[0], "model": pr[1], "row": k, "time": (k + 1) * self.dt,
            "edges_mm": _floats(edges, 5), "true_before_mm": pre["true_x"] * 1e3 if math.isfinite(pre["true_x"]) else None,
            "true_mm": true_next * 1e3 if math.isfinite(true_next) else None,
            "obs_mm": obs_next * 1e3 if math.isfinite(obs_next) else None,
            "reading": float(rows.reading[0, -2]) if rows.count > 1 else float(self.truth["reading"][k - 1]) if k > 0 else float(self.engine.first_rows.reading[0, 0]),
            "wall_mm": None if self.true_wall is None else wall * 1e3,
            "wall_label": "true wall" if self.mapped else "wall", "resampled": bool(out[self._i_res] > 0.5), "stages": stages,
            "particles": p.particles, "dt": p.dt, "obs_noise": p.obs_noise, "input_noise": p.input_noise,
            "state_noise_pos": p.state_noise_pos, "state_noise_vel": p.state_noise_vel,
            "force_walk_noise": p.force_walk_noise, "projection_width": p.projection_width,
            "ess_threshold": p.ess_threshold,
        }
        idx = self.shown
        self.stage_snaps = [np.stack([x[idx], v[idx], w[idx], c[idx]], axis=1) for (x, v, w, c) in clouds]
        self.stage_truth = [pre["true_x"], true_next, true_next, true_next]

    # ------------------------------------------------------------------ page data
    def payload(self, i0: int, i1: int, skip: frozenset[str] = frozenset()) -> tuple[dict[str, Any], Arrays]:
        """Per-step chart data of steps ``[i0, i1)``: header fields and ``(key, pair, values)``
        arrays (see :func:`encode_steps`): times in s, positions in mm, ESS / N.

        Pairs named in ``skip`` are left out (their traces equal what the page already has), and
        so are the truth, sensor and Kalman traces when ``skip`` holds :data:`COMMON`.
        """
        n = self.cfg.params.particles
        sl = slice(i0, i1)
        head: dict[str, Any] = {"start": i0, "count": i1 - i0}
        if skip:
            head["same"] = sorted(skip)
        arrays: Arrays = [] if COMMON in skip else self._common(i0, i1)
        for pr in self.pairs:
            name = f"{pr[0]}/{pr[1]}"
            if name in skip:
                continue
            a = self.out[pr][sl]
            arrays += [("conf", name, _rounded(a[:, 0], 4)), ("x", name, _rounded(a[:, 1] * 1e3, 5)),
                       ("std", name, _rounded(a[:, 2] * 1e3, 5)), ("ess", name, _rounded(a[:, 3] / n, 4)),
                       ("v", name, _rounded(a[:, 4] * 1e3, 4)), ("u", name, _rounded(a[:, 5], 4))]
            if self.mapped:
                m = self.map_out[pr][sl]
                arrays += [(k, name, _rounded(m[:, j] * 1e3, 5)) for j, k in enumerate(MAP_KEYS)]
            if self.trials > 1:
                b = self.band[pr][sl]
                arrays += [("conf_lo", name, _rounded(b[:, 0], 4)), ("conf_hi", name, _rounded(b[:, 1], 4)),
                           ("x_lo", name, _rounded(b[:, 2] * 1e3, 5)), ("x_hi", name, _rounded(b[:, 3] * 1e3, 5))]
        return head, arrays

    def _common(self, i0: int, i1: int) -> Arrays:
        sl = slice(i0, i1)
        tr = self.truth
        return [
            ("time", "", _rounded(self.time[sl], 6)),
            ("true_x", "", _rounded(tr["true_x"][sl] * 1e3, 5)),
            ("true_v", "", _rounded(tr["true_v"][sl] * 1e3, 4)),
            ("true_u", "", _rounded(tr["true_u"][sl], 5)),
            ("lam", "", _rounded(tr["lam"][sl], 4)),
            ("reading", "", _rounded(tr["reading"][sl], 5)),
            ("obs", "", _rounded(tr["obs"][sl] * 1e3, 5)),
            ("contact", "", _rounded(tr["contact"][sl], 0)),
            ("kalman_x", "", _rounded(self.kalman_x[sl] * 1e3, 5)),
            ("kalman_v", "", _rounded(self.kalman_v[sl] * 1e3, 4)),
        ]

    def same_as(self, other: _Run, i0: int, i1: int) -> frozenset[str]:
        """Pairs whose kept traces over ``[i0, i1)`` equal ``other``'s bit for bit, and
        ``COMMON`` when the truth, sensor and Kalman traces do too."""
        if other.trials != self.trials or other.row < i1 or other.mapped != self.mapped:
            return frozenset()
        out = {f"{pr[0]}/{pr[1]}" for pr in self.pairs if pr in other.out
               and _same(self.out[pr][i0:i1], other.out[pr][i0:i1])
               and (not self.band or _same(self.band[pr][i0:i1], other.band[pr][i0:i1]))
               and (not self.mapped or _same(self.map_out[pr][i0:i1], other.map_out[pr][i0:i1]))}
        if (_same(self.time[i0:i1], other.time[i0:i1]) and _same(self.kalman_x[i0:i1], other.kalman_x[i0:i1])
                and _same(self.kalman_v[i0:i1], other.kalman_v[i0:i1])
                and all(_same(a[i0:i1], other.truth[k][i0:i1]) for k, a in self.truth.items())):
            out.add(COMMON)
        return frozenset(out)

    def metrics(self) -> dict[str, Any]:
        """The metrics so far, per pair (and Kalman): name → metric → mean/p10/p90/n over trials.

        ``off_confidence`` (mean confidence while truly out of contact: how sure a filter is of a
        contact that is not there) is computed here from the per-trial sums.
        """
        res = self.engine.result()
        table: dict[str, Any] = {}
        for pr, m in res.metrics.items():
            vals = dict(m)
            vals["off_confidence"] = (self._off_sum[pr] / self._off_n) if self._off_n else np.full(self.trials, np.nan)
            table[f"{pr[0]}/{pr[1]}"] = {k: summarize(vals[k]) for k in TABLE_METRICS if k in vals}
        if res.kalman_metrics is not None:
            table["kalman"] = {k: summarize(v) for k, v in res.kalman_metrics.items()}
        return {"row": self.row, "steps": self.steps, "trials": self.trials, "onset_time": res.onset_time,
                "has_truth": res.has_truth, "has_contact": res.has_contact, "table": table}

    def nbytes(self) -> int:
        arrays = [self.time, self.kalman_x, self.kalman_v, *self.truth.values(), *self.out.values(),
                  *self.band.values(), *self.snaps.values(), *self.map_out.values()]
        engine = sum(pf.x.nbytes * 6 for pf in self.engine.filters.values())
        return int(sum(a.nbytes for a in arrays) + engine)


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


class LiveSession:
    """One tab's run, playback state and scene(s); see the module docstring."""

    def __init__(self, sid: str, cfg: RunConfig, settings: LiveSettings, pool: ThreadPoolExecutor):
        self.sid = sid
        self.follow_token = secrets.token_urlsafe(9)
        self.settings = settings
        self.pool = pool
        self.log_traj: Trajectory | None = None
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
        self._prev: _Run | None = None  # the run a change replaced, until the new one caught up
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

    def connect(self, sender: Sender, instance: str | None = None, *, resumed: bool = False,
                asked: str | None = None, reason: str = "") -> None:
        self.sender = sender
        self.instance = instance
        self.detached_at = None
        self.last_seen = time.monotonic()
        self.post("hello", {"resumed": resumed, "asked": asked, "reason": reason})

    def disconnect(self, sender: Sender) -> None:
        if self.sender is sender:
            self.sender = None
            self.detached_at = time.monotonic()
            self.post("pause")

    def add_follower(self) -> Follower:
        self._next_fid += 1
        f = Follower(self._next_fid)
        self.followers[f.fid] = f
        self.post("follower_sync", f)
        return f

    def remove_follower(self, f: Follower) -> None:
        self.followers.pop(f.fid, None)
        with contextlib.suppress(asyncio.QueueFull):
            f.queue.put_nowait(None)

    async def close(self) -> None:
        self.closed = True
        if self.sender is not None and self.closer is not None:
            await self.closer()
        for f in list(self.followers.values()):
            f.push(json.dumps({"type": "fatal", "message": "the session you follow has ended (its tab was closed)", "retry": True}))
            self.remove_follower(f)
        if self.task is not None:
            self.task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self.task
        self.views.clear()
        self.follower_views.clear()

    def describe(self) -> dict[str, Any]:
        r = self.run_
        return {"id": self.sid, "connected": self.sender is not None, "viser_clients": sorted(self.views),
                "followers": len(self.followers), "follower_scenes": len(self.follower_views),
                "row": r.row, "steps": r.steps, "playing": self.playing, "speed": self.speed,
                "config": r.cfg.to_dict(), "bytes": r.nbytes(), "log": r.log_traj is not None,
                "idle_s": round(time.monotonic() - self.last_seen, 3),
                "scene": {str(cid): v.node_names() for cid, v in self.views.items()}}

    # ------------------------------------------------------------------ the actor
    async def _send(self, msg: dict[str, Any] | bytes, *, owner_only: bool = False, to: Follower | None = None,
                    exclude: list[Follower] | None = None) -> None:
        """Send ``msg`` (a JSON message, or an encoded binary frame) to the owner and the viewers."""
        text = msg if isinstance(msg, bytes) else json.dumps(msg, separators=(",", ":"), allow_nan=False)
        if to is not None:
            to.push(text)
            return
        if not owner_only:
            for f in list(self.followers.values()):
                if exclude and f in exclude:
                    continue
                if not f.push(text):
                    self.post("follower_sync", f)
        if self.sender is None:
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
                await self._send({"type": "error", "message": "internal error in the live session; see the server log"}, owner_only=True)

    async def _handle(self, cmds: list[tuple[str, Any]]) -> None:
        # Coalesce: only the last config of a burst is computed; the others are superseded.
        last_cfg = max((i for i, (k, _) in enumerate(cmds) if k == "config"), default=-1)
        synced: set[int] = set()
        for i, (kind, data) in enumerate(cmds):
            if kind == "config" and i != last_cfg:
                continue
            if kind == "follower_sync":  # one resync per viewer per burst
                if data.fid in synced:
                    continue
                synced.add(data.fid)
            await self._command(kind, data)

    async def _command(self, kind: str, data: Any) -> None:
        r = self.run_
        d = data if isinstance(data, Mapping) else {}
        if kind == "hello":
            await self._send({"type": "hello", "role": "owner", "session": self.sid, "follow": self.follow_token,
                              "viser_path": f"/viser/?session={self.sid}", "limits": self.settings.limits(),
                              "resumed": bool(d.get("resumed")), "asked": d.get("asked"), "reason": d.get("reason", "")},
                             owner_only=True)
            await self._announce(full=True, owner_only=True)
        elif kind == "follower_sync":
            f: Follower = data
            if f.fid not in self.followers:
                return
            f.lagging = False
            f.synced_gen = self.gen
            await self._send({"type": "hello", "role": "follower", "session": None, "follow": self.follow_token,
                              "viser_path": f"/viser/?follow={self.follow_token}", "limits": self.settings.limits()}, to=f)
            await self._announce(full=True, to=f)
        elif kind == "config":
            seq = d.get("seq")
            self._seq = seq if isinstance(seq, int) and not isinstance(seq, bool) else None
            recv = d.get("received_at")
            recv = float(recv) if isinstance(recv, float) and math.isfinite(recv) else time.time() * 1e3
            await self._apply_config(d.get("config") if "config" in d else data, received_at=recv)
        elif kind == "play":
            if r.row >= r.steps:
                await self._restart(r.cfg, row=0)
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
            n = d.get("n", 1)
            n = int(n) if isinstance(n, (int, float)) and not isinstance(n, bool) and math.isfinite(n) else 1
            self.target = min(r.steps, r.row + max(1, n))
            await self._catch_up()
            await self._state()
        elif kind == "seek":
            v = d.get("row")
            if d.get("to") == "contact":
                v = await self._in_pool(self._onset_row)
                if v is None:
                    await self._send({"type": "invalid", "errors": [{"path": "row", "message": "the palm never touches the wall in this run"}]}, owner_only=True)
                    return
            if not (isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)):
                await self._send({"type": "invalid", "errors": [{"path": "row", "message": f"got {v!r}; expected a step number"}]}, owner_only=True)
                return
            row = max(0, min(int(v), r.steps))
            self.playing = False
            if row < r.row:
                await self._restart(r.cfg, row=row)
            else:
                self.target = row
                await self._catch_up()
                await self._state()
        elif kind == "end":
            self.target = r.steps
            await self._state()
        elif kind == "reset":
            self.playing = False
            await self._restart(r.cfg, row=0)
        elif kind == "speed":
            v = d.get("value")
            if isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) and 0.001 <= v <= 100:
                self.speed = float(v)
                await self._state()
            else:
                await self._send({"type": "invalid", "errors": [{"path": "speed", "message": f"got {v!r}; expected a number in [0.001, 100] (× real time)"}]}, owner_only=True)
        elif kind == "resync":  # the page lost track (it says so): everything again
            await self._announce(full=True, owner_only=True)
        elif kind == "teach":
            await self._teach(d.get("pair"))
        elif kind == "stage":
            k = d.get("stage")
            if isinstance(k, int) and not isinstance(k, bool) and 0 <= k < len(STAGES):
                self.stage_shown = k
                await self._send({"type": "stage", "stage": k})
                await self._in_pool(self._draw_stage)
        elif kind == "ui":
            allowed = {"mode", "chart", "track_mode", "hidden"}
            self.ui = {k: v for k, v in d.items() if k in allowed}
            await self._send({"type": "ui", **self.ui})
        elif kind == "log":
            traj, cfg = data
            await self._set_log(traj, cfg)
        elif kind == "unlog":
            if self.log_traj is not None:
                await self._set_log(None)
        elif kind == "camera":
            view = d.get("view")
            if view in scene_mod.ZOOMS:
                rebuild = scene_mod.ZOOMS[str(view)] != scene_mod.ZOOMS[self.view]
                self.view = str(view)
                for v in self._all_views():
                    if rebuild:  # another X scale: new geometry
                        await self._in_pool(self._build_view, v)
                    else:
                        await self._in_pool(v.frame_camera, self.view)
        elif kind == "theme":
            dark = bool(d.get("dark"))
            if dark != self.dark:
                self.dark = dark
                for v in self.views.values():
                    await self._in_pool(self._theme_view, v)
        elif kind == "viser_attach":
            client, follower = data
            view = scene_mod.SceneView(client, self.dark)
            self._watch_aspect(client)
            (self.follower_views if follower else self.views)[client.client_id] = view
            await self._in_pool(self._build_view, view)
            if not follower:
                await self._send({"type": "scene", "clients": sorted(self.views)}, owner_only=True)
        elif kind == "viser_detach":
            self.views.pop(data.client_id, None)
            self.follower_views.pop(data.client_id, None)
        elif kind == "viser_aspect":
            client = data
            for v in self._all_views():
                if v.client is client and v.lay is not None:
                    await self._in_pool(v.frame_camera, self.view)
        elif kind == "latency":
            v = d.get("ms")
            if isinstance(v, (int, float)) and math.isfinite(v):
                self.last_latency_s = float(v) / 1e3
        else:
            await self._send({"type": "error", "message": f"unknown message type {kind!r}"}, owner_only=True)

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
            cfg = cfg.replace(params={"dt": self.run_.cfg.params.dt, "steps": self.run_.cfg.params.steps}) if (
                cfg.params.dt != self.run_.cfg.params.dt or cfg.params.steps != self.run_.cfg.params.steps) else cfg
        applied = cfg is not None and cfg != self.run_.cfg
        if refused:
            await self._send({"type": "invalid", "seq": self._seq, "applied": applied,
                              "errors": [{"path": p, "message": m} for p, m in refused],
                              "config": (cfg or self.run_.cfg).to_dict()}, owner_only=True)
        if not applied:
            if not refused:
                await self._send({"type": "applied", "seq": self._seq, "gen": self.gen, "unchanged": True}, owner_only=True)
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
            cfg = RunConfig.from_dict({**cur.to_dict(), "wall": pre.wall if pre is not None else "known",
                                       "trials": pre.trials if pre is not None else cur.trials,
                                       "params": {**cur.params.to_dict(), **params}})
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
            await self._send({"type": "invalid", "errors": [{"path": "pair", "message": f"got {pair!r}; running: {', '.join(names)}"}]}, owner_only=True)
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
        new = await self._in_pool(_Run, cfg, self.log_traj)
        self._timing = None if received_at is None else {"recv": received_at, "built": time.time() * 1e3}
        self._compute_ms = 0.0
        new.teach_pair = old.teach_pair if old.teach_pair in new.pairs else None
        relayout = (old.pairs != new.pairs or old.origin != new.origin or old.mapped != new.mapped
                    or (old.true_wall is None) != (new.true_wall is None) or old.cfg.params.x0 != new.cfg.params.x0)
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
        head = {"type": "steps", "gen": gen, "row": r.row, "steps": r.steps, "onset": r.onset_time(),
                "compute_ms": round(compute_ms, 2), "seq": self._seq}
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
                    f.push(full)
            await self._send(frame(skip), exclude=fresh)
        else:
            await self._send(frame())
        # The charts first, then the scene, then the rest. The scene shares the page's main
        # thread, and without a GPU each update of it is a costly burst of frames: drawn after
        # the charts, it does not slow them down (measured: drawn before, the charts took up to
        # twice as long), and it still shows in the frame after theirs.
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
        log.debug("session %s: %d steps computed in %.1f ms, scene %.1f ms, sent", self.sid, i1 - i0,
                  compute_ms, scene_ms)
        return i1 - i0

    def _draw_all(self, r: _Run) -> None:
        """In a pool thread: move every scene of this session to the run's current step."""
        for v in list(self.views.values()):
            self._draw_view(v, r)
        now = time.monotonic()
        if self.follower_views and (now - self._last_follower_draw >= 1.0 / self.settings.follower_fps
                                    or r.row >= r.steps or not self.playing):
            self._last_follower_draw = now
            for v in list(self.follower_views.values()):
                self._draw_view(v, r)

    def _draw_view(self, v: scene_mod.SceneView, r: _Run | None = None) -> None:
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
            v.build(scene_mod.layout(r.pairs, r.origin, r.cfg.params.x0, self.view, mapped=r.mapped,
                                     truth=r.true_wall is not None), self.view)
            v.update(r.true_x_now, r.snaps, r.wall_now)
        except Exception:
            log.warning("drawing the scene of session %s failed", self.sid, exc_info=True)

    def _theme_view(self, v: scene_mod.SceneView) -> None:
        v.dark = self.dark
        self._build_view(v)

    async def _announce(self, *, full: bool, owner_only: bool = False, to: Follower | None = None) -> None:
        """Tell the page what the current run is (it rebuilds its charts), then its data so far."""
        r = self.run_
        p = r.cfg.params
        kw: dict[str, Any] = {"owner_only": owner_only, "to": to}
        await self._send({
            "type": "run", "gen": self.gen, "seq": self._seq, "config": r.cfg.to_dict(), "pairs": [pair_info(pr) for pr in r.pairs],
            "steps": r.steps, "dt": r.dt, "wall_mm": p.wall * 1e3, "x0_mm": p.x0 * 1e3, "particles": p.particles,
            "wall": r.cfg.wall, "true_wall_mm": None if r.true_wall is None else r.true_wall * 1e3,
            "trials": r.trials, "ess_threshold": p.ess_threshold, "detect_threshold": p.confidence_threshold,
            "target": self.target, "shown_particles": len(r.shown),
            "source": "simulated" if r.log_traj is None else r.log_traj.source,
            "has_truth": bool(r.engine.scenario.has_truth), "has_contact": bool(r.engine.scenario.has_contact),
            "teach": None if r.teach_pair is None else f"{r.teach_pair[0]}/{r.teach_pair[1]}",
        }, **kw)
        if full and r.row > 0:
            h, arrays = r.payload(0, r.row)
            await self._send(encode_steps({"type": "steps", "gen": self.gen, "row": r.row, "steps": r.steps,
                                           "onset": r.onset_time(), "sent_at": time.time() * 1e3, **h}, arrays), **kw)
            await self._send({"type": "metrics", "gen": self.gen, **await self._in_pool(r.metrics)}, **kw)
            if r.stages is not None:
                await self._send({"type": "stages", "gen": self.gen, "stages": r.stages}, **kw)
                await self._send({"type": "stage", "stage": self.stage_shown}, **kw)
        if self.ui and to is not None:
            await self._send({"type": "ui", **self.ui}, to=to)
        await self._state(**kw)

    async def _state(self, owner_only: bool = False, to: Follower | None = None) -> None:
        r = self.run_
        await self._send({"type": "state", "gen": self.gen, "playing": self.playing, "speed": self.speed,
                          "row": r.row, "steps": r.steps, "time": r.row * r.dt, "done": r.row >= r.steps,
                          "catching_up": self.target > r.row, "scene_clients": len(self.views),
                          "followers": len(self.followers)}, owner_only=owner_only, to=to)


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
            # Make room by dropping the longest-closed session; never a connected or watched one.
            closed = sorted((s for s in self.sessions.values() if s.sender is None and not s.followers),
                            key=lambda s: s.detached_at or 0.0)
            if not closed:
                raise SessionLimit(f"the server already runs {len(self.sessions)} live sessions (one per open "
                                   f"tab), its limit (CSFILTER_LIVE_MAX_SESSIONS); close a tab, or open a "
                                   f"follow link to watch another tab's session read-only")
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

    # viser callbacks (viser's threads); ``key`` is a session id or a follow token
    def _lookup(self, key: str) -> tuple[LiveSession | None, bool]:
        sess = self.sessions.get(key)
        if sess is not None:
            return sess, False
        for s in list(self.sessions.values()):
            if s.follow_token == key:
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
        return [sid for sid, x in self.sessions.items()
                if (x.sender is None and not x.followers and x.detached_at is not None and now - x.detached_at > s.grace_s)
                or now - x.last_seen > s.idle_s]

    async def _reap_loop(self) -> None:
        while True:
            await asyncio.sleep(self.settings.reap_every_s)
            for sid in self.reap():
                log.info("dropping live session %s", sid)
                await self.drop(sid)
