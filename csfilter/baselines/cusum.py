"""A CUSUM (Page) test on the F/T reading as a two-state machine: touch-downs *and* lift-offs.

Out of contact the machine runs Page's one-sided test for a rise of the reading y_k (the F/T
reading r_{k−1} the filters use) above a reference level μ by more than the drift δ; in contact,
the mirror test for a fall below it:

    free:     g ← max(0, g + (y − μ) − δ/2),   contact declared when g ≥ h;
    contact:  g ← max(0, g + (μ − y) − δ/2),   release declared when g ≥ h.

At each declaration the state flips, g restarts at 0 and μ becomes the mean of the readings since
the change began (the rows since g last left 0: Page's change-point estimate), so the next test
runs against the new level. While g is 0 (no change suspected) μ follows slow drifts of the
reading as an exponential moving average with time constant τ_ref; while g > 0 it is held.
μ starts at the row-0 reading, the state out of contact.

Tuned: δ and h (in F/T-noise scales σ̂_ft) and τ_ref. Score: g − h out of contact, h − g in
contact (N; ≥ 0 exactly in the contact state). ROC: over h, ×1/16 … ×16 (17 machines run side
by side, one per value).
"""

from __future__ import annotations

import math

import numpy as np

from .._types import F64
from ..kernel_cache import kernel, warmup
from .base import Baseline, Context, Knob, Lane, LaneOut, Settings

__all__ = ["Cusum"]

DRIFTS = (0.5, 1.0, 2.0, 4.0, 8.0)  # × σ̂_ft
THRESHOLDS = (1.0, 2.0, 4.0, 8.0, 16.0, 32.0, 64.0)  # × σ̂_ft
REFERENCE_TIMES = (0.05, 0.2, 1.0)  # s
ROC_FACTORS = tuple(2.0 ** (j / 2) for j in range(-8, 9))


@kernel(nogil=True)
def _cusum_block(y, h, drift, alpha, used, state, g, mu, csum, cn, out_state, out_score):  # type: ignore[no-untyped-def]
    """y (T, S); h (G,); state (T, G) int8, g, mu, csum, cn (T, G) in/out; out_state (T, S, G)
    bool; out_score (T, S) of machine ``used``."""
    n_t, n_s = y.shape
    n_g = h.shape[0]
    half = 0.5 * drift
    for i in range(n_t):
        for j in range(n_g):
            st, gj, m, cs, c = state[i, j], g[i, j], mu[i, j], csum[i, j], cn[i, j]
            hj = h[j]
            for s in range(n_s):
                v = y[i, s]
                if v == v:
                    z = (v - m) if st == 0 else (m - v)
                    gn = gj + z - half
                    if gn <= 0.0:
                        gj = 0.0
                        cs = 0.0
                        c = 0.0
                        m = m + alpha * (v - m)
                    else:
                        gj = gn
                        cs += v
                        c += 1.0
                        if gj >= hj:
                            st = 1 - st
                            m = cs / c
                            gj = 0.0
                            cs = 0.0
                            c = 0.0
                out_state[i, s, j] = st == 1
                if j == used:
                    out_score[i, s] = (gj - hj) if st == 0 else (hj - gj)
            state[i, j], g[i, j], mu[i, j], csum[i, j], cn[i, j] = st, gj, m, cs, c


class Cusum(Baseline):
    name = "cusum"
    label = "CUSUM on the force"
    description = (
        "Page's CUSUM test on the F/T reading as a two-state machine: a rise above the reference level declares "
        "a touch-down, then a fall below the new level a lift-off."
    )
    knobs = (
        Knob("drift", "Drift δ", "N", 1e-9, 1e4, "log", "the smallest change of the reading to detect"),
        Knob("threshold", "Threshold h", "N", 1e-9, 1e6, "log", "the cumulative sum that declares a change"),
        Knob(
            "reference_time",
            "Reference time τ_ref",
            "s",
            1e-6,
            1e4,
            "log",
            "time constant of the reference level's moving average while no change is suspected",
        ),
    )
    roc_knob = "threshold"
    context_fields = ("dt", "ft_scale")
    roc_unit = "N"

    def coarse(self, ctx: Context) -> dict[str, tuple[float, ...]]:
        return {
            "drift": tuple(ctx.ft_scale * k for k in DRIFTS),
            "threshold": tuple(ctx.ft_scale * k for k in THRESHOLDS),
            "reference_time": REFERENCE_TIMES,
        }

    def defaults(self, ctx: Context) -> Settings:
        return {"drift": 2.0 * ctx.ft_scale, "threshold": 8.0 * ctx.ft_scale, "reference_time": 0.2}

    def roc_grid(self, settings: Settings, ctx: Context) -> F64:
        h = settings["threshold"]
        return np.unique(np.array([h * f for f in ROC_FACTORS if f != 1.0] + [h], np.float64))

    def lane(self, settings: Settings, ctx: Context, trials: int, roc: F64 | None) -> Lane:
        return _Lane(settings, ctx.dt, trials, roc)


class _Lane(Lane):
    def __init__(self, settings: Settings, dt: float, trials: int, roc: F64 | None):
        h = settings["threshold"]
        self.h = np.array([h]) if roc is None else np.asarray(roc, np.float64)
        self.used = int(np.flatnonzero(self.h == h)[0])
        self.drift = settings["drift"]
        self.alpha = -math.expm1(-dt / settings["reference_time"])
        self.with_roc = roc is not None
        g = self.h.size
        self.state = np.zeros((trials, g), np.int8)
        self.g = np.zeros((trials, g))
        self.mu = np.zeros((trials, g))
        self.csum = np.zeros((trials, g))
        self.cn = np.zeros((trials, g))

    def initialize(self, obs0: F64, reading0: F64) -> None:
        self.mu[:] = reading0[:, None]

    def step(self, reading: F64, obs: F64) -> LaneOut:
        t, s = reading.shape
        states = np.empty((t, s, self.h.size), np.bool_)
        score = np.empty((t, s))
        _cusum_block(
            np.ascontiguousarray(reading, np.float64),
            self.h,
            self.drift,
            self.alpha,
            self.used,
            self.state,
            self.g,
            self.mu,
            self.csum,
            self.cn,
            states,
            score,
        )
        conf = states[:, :, self.used].astype(np.float64)
        return LaneOut(conf, score, roc=states if self.with_roc else None)


@warmup(__name__)
def _warm() -> None:
    lane = _Lane({"drift": 0.1, "threshold": 0.5, "reference_time": 0.2}, 0.002, 2, np.array([0.25, 0.5, 1.0]))
    lane.initialize(np.zeros(2), np.zeros(2))
    lane.step(np.ones((2, 4)), np.zeros((2, 4)))
