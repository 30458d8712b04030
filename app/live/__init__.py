"""Live dashboard sessions: one per browser tab, each with its own run, playhead and 3-D scene.

A :class:`LiveSession` owns one :class:`csfilter.runner.Stepper` (every selected (filter, model)
pair over ``trials`` trials, the Kalman baseline and the baseline detectors of
:mod:`csfilter.baselines`) and steps it *live*: while playing, each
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

Classroom: besides its owner (the tab that controls it, holding the session's control token) a
session has any number of read-only *followers* (``/?follow=TOKEN``). Every message is serialised
once and queued to each follower's bounded queue, which never makes the session wait: a follower
that cannot keep up gets the whole run once its connection drains, and one that stays behind is
dropped (:mod:`.follower`), so a class costs the server one session however its network is.
Followers are told when the owner's tab leaves and comes back (``owner``). Their 3-D scenes are
redrawn at most ``follower_fps`` times a second.

Teaching: with a teaching pair set, the last step of each computation is captured in its three
stages (predict, weight, resample) for that pair: weighted histograms of the particle positions
for the page and the shown particles of each stage for the scene.

The baseline detectors are lanes beside the filters: their confidence (trial 0; 0 or 1 for a
binary detector) goes with the filters' traces in every ``steps`` message, their metrics with the
filters' in ``metrics``, and so do every lane's scores so far (the event ROC over its threshold
grid, the operating point, the reliability diagram: what the result's ``scores`` holds).

Memory is bounded per session and in total. A session keeps, per pair, a few floats per step
(confidence, mean, std, ESS, velocity, force; a 10–90 % band over trials), per baseline one, for at most
``max_steps`` steps, plus the particle state of the *current* step only. Limits: particles per
filter ≤ ``max_particles``, particles × pairs × trials ≤ ``max_particle_states``, steps ≤
``max_steps``, trials ≤ ``max_trials``, sessions ≤ ``max_sessions``, followers ≤
``max_followers``. A session whose owner's websocket closed is dropped after ``grace_s`` once no
follower watches it (a reconnect within that time resumes it); one whose owner has sent nothing
for ``idle_s`` is dropped too. A reconnecting tab takes its session back only with the session's
control token (its id alone is not enough). The limits are :class:`app.settings.LiveSettings`.

The package: ``config`` (what the page may ask for, parsed into a run config), ``wire`` (the
websocket's messages), ``store`` (the engine of one config and the traces kept for the page),
``follower`` (a read-only viewer's queue), ``session`` (the actor; one handler per command, in
its handler table) and ``manager`` (all sessions: cap, lookup, viser, reaping).
"""

from ..settings import LiveSettings
from .config import (
    DEFAULT_CONFIG,
    SPEEDS,
    dashboard_problems,
    log_page_config,
    page_limits,
    parse_page_config,
    resolve_page_config,
)
from .follower import Follower
from .manager import SessionLimit, SessionManager
from .session import LiveSession
from .store import LiveRun
from .wire import WALL_BINS, decode_message, encode_steps, pair_info, wall_posterior

__all__ = [
    "DEFAULT_CONFIG",
    "SPEEDS",
    "WALL_BINS",
    "Follower",
    "LiveRun",
    "LiveSession",
    "LiveSettings",
    "SessionLimit",
    "SessionManager",
    "dashboard_problems",
    "decode_message",
    "encode_steps",
    "log_page_config",
    "page_limits",
    "pair_info",
    "parse_page_config",
    "resolve_page_config",
    "wall_posterior",
]
