"""The position threshold: contact when the smoothed observed position is within d of the wall.

x̄_k is the exponential moving average of the observed positions (time constant τ; τ = 0 is
the raw observation; a missing observation holds it). The detector says "contact" at row k when
x̄_k ≥ ŵ − d: the gap to the wall estimate ŵ is at most d (d < 0: only beyond the wall by |d|).

The wall estimate ŵ: the wall given to the filters when the wall is known; when it is estimated,
a practitioner's calibration — push to the wall once and note where the palm stopped: the
median over the tuning trials of the furthest smoothed position each reached (on a recorded
log, the log's own furthest smoothed position, in hindsight). A user may give ŵ (``wall``).

Tuned: d and τ. Score: x̄_k − (ŵ − d) (m). ROC: over d, ± up to 12 position-noise scales.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from .._types import F64
from .base import OFFSETS, Baseline, Context, Knob, Lane, LaneOut, Settings, TuneData, ema, offsets_grid

__all__ = ["PositionThreshold"]

# coarse grids: d in position-noise scales σ̂_o, τ in time steps
DISTANCES = (-8.0, -4.0, -2.0, -1.0, 0.0, 0.5, 1.0, 2.0, 3.0, 4.0, 6.0, 8.0, 12.0, 16.0, 24.0, 32.0)
SMOOTHING_STEPS = (0.0, 1.0, 2.0, 4.0, 8.0, 16.0)


class PositionThreshold(Baseline):
    name = "position"
    label = "Position threshold"
    description = (
        "Contact when the smoothed observed position is within d of the wall estimate (the known wall, or the "
        "furthest smoothed position reached on the tuning trials when the wall is estimated)."
    )
    knobs = (
        Knob("distance", "Distance d", "m", -1.0, 1.0, "lin", "contact when the gap to the wall estimate is ≤ d"),
        Knob("smoothing", "Smoothing τ", "s", 0.0, 10.0, "lin", "time constant of the position's moving average"),
        Knob(
            "wall",
            "Wall estimate ŵ",
            "m",
            -10.0,
            10.0,
            "lin",
            "the known wall, else the furthest smoothed position on the tuning trials",
            tuned=False,
        ),
    )
    roc_knob = "distance"
    context_fields = ("dt", "wall", "obs_scale")
    roc_unit = "m"

    def coarse(self, ctx: Context) -> dict[str, tuple[float, ...]]:
        return {
            "distance": tuple(ctx.obs_scale * k for k in DISTANCES),
            "smoothing": tuple(ctx.dt * k for k in SMOOTHING_STEPS),
        }

    def defaults(self, ctx: Context) -> Settings:
        return {"distance": 3.0 * ctx.obs_scale, "smoothing": 4.0 * ctx.dt}

    def needs_data(self, given: Mapping[str, float], ctx: Context) -> bool:
        wall_known = "wall" in given or ctx.wall is not None
        return "distance" not in given or "smoothing" not in given or not wall_known

    def calibrate(self, settings: Settings, data: TuneData | None, ctx: Context) -> Settings:
        out = dict(settings)
        if "wall" in out:
            return out
        if ctx.wall is not None:
            out["wall"] = ctx.wall
        elif data is not None:
            smooth = ema(data.obs, data.obs[:, 0].copy(), out["smoothing"], data.dt)
            out["wall"] = float(np.median(np.nanmax(smooth, axis=1)))
        else:
            raise ValueError("the position threshold needs a wall: give baseline_params.position.wall")
        return out

    def roc_grid(self, settings: Settings, ctx: Context) -> F64:
        return offsets_grid(settings["distance"], ctx.obs_scale, OFFSETS)

    def lane(self, settings: Settings, ctx: Context, trials: int, roc: F64 | None) -> Lane:
        return _Lane(settings, ctx.dt, trials, roc)


class _Lane(Lane):
    def __init__(self, settings: Settings, dt: float, trials: int, roc: F64 | None):
        self.tau = settings["smoothing"]
        self.level = settings["wall"] - settings["distance"]
        self.levels = None if roc is None else settings["wall"] - roc
        self.dt = dt
        self.state = np.zeros(trials)

    def initialize(self, obs0: F64, reading0: F64) -> None:
        self.state[:] = obs0

    def step(self, reading: F64, obs: F64) -> LaneOut:
        xs = ema(obs, self.state, self.tau, self.dt)
        detected = xs >= self.level
        roc = None if self.levels is None else xs[:, :, None] >= self.levels[None, None, :]
        return LaneOut(detected.astype(np.float64), xs - self.level, mean_x=xs, roc=roc)
