"""The force threshold: contact when the smoothed F/T reading is at or above a threshold.

f̄_k is the exponential moving average (time constant τ; τ = 0: the raw reading) of the F/T
readings r_{k−1} the filters use; the detector says "contact" at row k when f̄_k ≥ f_c. Pressing
on a wall raises the reading of a wrist sensor (and a foot's ground-reaction force), so one
upward threshold is what a practitioner tries first; where the reading carries the applied
force only (the closed-form worlds' sensor), it sees contact only through what the controller
does on contact.

Tuned: f_c over the 2.5 %, 7.5 %, …, 97.5 % quantiles of the tuning trials' readings, and τ.
Score: f̄_k − f_c (N). ROC: over f_c, ± up to 12 F/T-noise scales.
"""

from __future__ import annotations

import numpy as np

from .._types import F64
from .base import OFFSETS, Baseline, Context, Knob, Lane, LaneOut, Settings, ema, offsets_grid

__all__ = ["ForceThreshold"]

SMOOTHING_STEPS = (0.0, 1.0, 2.0, 4.0, 8.0, 16.0)


class ForceThreshold(Baseline):
    name = "force"
    label = "Force threshold"
    description = "Contact when the smoothed F/T reading is at or above a threshold."
    knobs = (
        Knob("threshold", "Threshold f_c", "N", -1e4, 1e4, "lin", "contact when the smoothed reading is ≥ f_c"),
        Knob("smoothing", "Smoothing τ", "s", 0.0, 10.0, "lin", "time constant of the reading's moving average"),
    )
    roc_knob = "threshold"
    context_fields = ("dt", "ft_scale", "ft_levels")
    roc_unit = "N"

    def coarse(self, ctx: Context) -> dict[str, tuple[float, ...]]:
        return {"threshold": tuple(sorted(set(ctx.ft_levels))), "smoothing": tuple(ctx.dt * k for k in SMOOTHING_STEPS)}

    def defaults(self, ctx: Context) -> Settings:
        lv = ctx.ft_levels  # the midpoint of the 12.5 % and 87.5 % quantiles of the readings
        return {"threshold": 0.5 * (lv[2] + lv[-3]) if len(lv) >= 5 else 0.0, "smoothing": 4.0 * ctx.dt}

    def roc_grid(self, settings: Settings, ctx: Context) -> F64:
        return offsets_grid(settings["threshold"], ctx.ft_scale, OFFSETS)

    def lane(self, settings: Settings, ctx: Context, trials: int, roc: F64 | None) -> Lane:
        return _Lane(settings, ctx.dt, trials, roc)


class _Lane(Lane):
    def __init__(self, settings: Settings, dt: float, trials: int, roc: F64 | None):
        self.tau = settings["smoothing"]
        self.level = settings["threshold"]
        self.levels = roc
        self.dt = dt
        self.state = np.zeros(trials)

    def initialize(self, obs0: F64, reading0: F64) -> None:
        self.state[:] = reading0

    def step(self, reading: F64, obs: F64) -> LaneOut:
        fs = ema(reading, self.state, self.tau, self.dt)
        roc = None if self.levels is None else fs[:, :, None] >= self.levels[None, None, :]
        return LaneOut((fs >= self.level).astype(np.float64), fs - self.level, roc=roc)
