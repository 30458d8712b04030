"""What every baseline detector is: its tuning knobs, what it knows of the run, what it emits.

A detector is one :class:`Baseline` (a declaration: name, label, description, knobs, the grid
its tuner searches, its ROC grid) and the :class:`Lane` it makes for a run: a streaming state
over the trials that, fed the rows block by block, emits per step and trial a contact
confidence in [0, 1] (0 or 1 for a binary detector), a continuous score (≥ 0 exactly when it
says "contact": the margin to its threshold), its position (and velocity) estimate where it has
one, and its detected state at every value of its ROC grid.

A detector sees what the filters see at row k: the observed position o_k and the F/T reading
r_{k−1} that the filters' step into row k uses. This module imports nothing of the parameter
schema, so that the schema can list the detectors (as it lists the filter variants).
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Mapping
from dataclasses import dataclass
from typing import ClassVar, Literal

import numpy as np
from numpy.typing import NDArray

from .._types import F64
from ..kernel_cache import kernel, warmup

__all__ = ["Baseline", "Context", "Knob", "Lane", "LaneOut", "TuneData", "ema", "noise_scale"]

Settings = dict[str, float]


@dataclass(frozen=True)
class Knob:
    """One parameter of a detector: its unit, the range a user may give, how the tuner refines it.

    ``scale``: ``log`` refines between neighbours geometrically (where both are positive),
    ``lin`` arithmetically. ``tuned``: searched over a grid; otherwise it is calibrated from the
    tuning data or the run (the position detector's wall estimate).
    """

    name: str
    label: str
    unit: str
    lo: float
    hi: float
    scale: Literal["lin", "log"]
    help: str
    tuned: bool = True

    def check(self, value: object) -> tuple[float | None, str | None]:
        """(value, None) or (None, what is allowed)."""
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            return None, f"expected a number, got {type(value).__name__}"
        v = float(value)
        if not math.isfinite(v):
            return None, f"got {v!r}; must be a finite number"
        if not self.lo <= v <= self.hi:
            unit = f" {self.unit}" if self.unit else ""
            return None, f"got {v:g}{unit}; allowed range is [{self.lo:g}, {self.hi:g}]{unit}"
        return v, None


@dataclass(frozen=True)
class Context:
    """What a detector knows of the run besides the rows.

    dt : s; wall : the wall given to the filters (m), None when it is estimated; threshold : the
    run's detection threshold (for a detector with a confidence); mass (kg), input_noise (N),
    obs_noise (m), init_pos_spread (m), init_vel_spread, prior_vel_mean (m/s): the filters' model
    (the IMM uses the Kalman baseline's); obs_scale (m), ft_scale (N): the position and F/T noise
    as measured on the tuning data (:func:`noise_scale`), or the config's where there is none;
    ft_levels (N): quantiles 2.5 %, 7.5 %, …, 97.5 % of the tuning data's F/T readings.
    """

    dt: float
    wall: float | None
    threshold: float
    mass: float
    input_noise: float
    obs_noise: float
    init_pos_spread: float
    init_vel_spread: float
    prior_vel_mean: float
    obs_scale: float
    ft_scale: float
    ft_levels: tuple[float, ...]


@dataclass(frozen=True)
class TuneData:
    """Rows 0 … K of some trials: obs, reading (trials, K+1); true_contact (K+1,) shared, (trials, K+1)
    where each trial has its own truth (a MuJoCo world), or None."""

    obs: F64
    reading: F64
    true_contact: NDArray[np.bool_] | None
    dt: float


@dataclass(frozen=True)
class LaneOut:
    """One block of a lane: confidence, score (trials, S); mean_x, mean_v (trials, S) or None;
    roc (trials, S, G) the detected state at each value of the ROC grid, or None."""

    confidence: F64
    score: F64
    mean_x: F64 | None = None
    mean_v: F64 | None = None
    roc: NDArray[np.bool_] | None = None


class Lane(ABC):
    """A detector's streaming state over the trials of a run."""

    @abstractmethod
    def initialize(self, obs0: F64, reading0: F64) -> None:
        """Row 0: obs0, reading0 (trials,)."""

    @abstractmethod
    def step(self, reading: F64, obs: F64) -> LaneOut:
        """The next S rows: reading r_{k−1} and obs o_k (trials, S)."""


class Baseline(ABC):
    """A detector's declaration. Subclasses set the class attributes and the methods below."""

    name: ClassVar[str]
    label: ClassVar[str]
    description: ClassVar[str]
    knobs: ClassVar[tuple[Knob, ...]]
    binary: ClassVar[bool] = True
    """Its confidence is 0 or 1 (the metrics read it at 0.5); otherwise a probability, read at the
    run's detection threshold like a filter's."""
    roc_knob: ClassVar[str]
    """The knob its ROC sweeps, or ``confidence`` (a threshold on its confidence)."""
    roc_unit: ClassVar[str] = ""
    context_fields: ClassVar[tuple[str, ...]] = ()
    """The :class:`Context` fields it reads (its tuning is reused while they stay the same); empty:
    every field (the safe default for a plug-in)."""

    @property
    def tuned_knobs(self) -> tuple[Knob, ...]:
        return tuple(k for k in self.knobs if k.tuned)

    @abstractmethod
    def coarse(self, ctx: Context) -> dict[str, tuple[float, ...]]:
        """The coarse grid of every tuned knob."""

    @abstractmethod
    def defaults(self, ctx: Context) -> Settings:
        """Settings for a run with nothing to tune on (a log without a contact column)."""

    def calibrate(self, settings: Settings, data: TuneData | None, ctx: Context) -> Settings:
        """``settings`` completed with the knobs that are not tuned (computed from ``data``)."""
        return dict(settings)

    def needs_data(self, given: Mapping[str, float], ctx: Context) -> bool:
        """Whether it needs tuning data with the knobs ``given``: any tuned knob missing."""
        return any(k.name not in given for k in self.knobs)

    @abstractmethod
    def roc_grid(self, settings: Settings, ctx: Context) -> F64:
        """The ROC's grid (G,), ascending, holding the used value exactly."""

    def used_value(self, settings: Settings, ctx: Context) -> float:
        """The value of the ROC's knob the detector runs at."""
        return ctx.threshold if self.roc_knob == "confidence" else settings[self.roc_knob]

    @abstractmethod
    def lane(self, settings: Settings, ctx: Context, trials: int, roc: F64 | None) -> Lane:
        """A lane over ``trials`` trials; with ``roc`` (G,), its detected state at each value too."""


def offsets_grid(used: float, scale: float, offsets: tuple[float, ...]) -> F64:
    """used + scale·offsets (ascending, the used value itself included exactly)."""
    grid = np.array([used + scale * k for k in offsets if k != 0.0] + [used], np.float64)
    return np.unique(grid)


# The ROC grid of a threshold detector: its threshold ± these many noise scales.
OFFSETS: tuple[float, ...] = tuple(
    sorted({s * k for s in (-1.0, 1.0) for k in (0.5, 1, 1.5, 2, 3, 4, 5, 6, 8, 10, 12)} | {0.0})
)


@kernel(nogil=True)
def _ema_block(y, state, alpha, out):  # type: ignore[no-untyped-def]
    """Exponential moving average along the rows: m ← m + α(y − m); a NaN y holds m.
    y (T, S); state (T,) in/out; out (T, S)."""
    for i in range(y.shape[0]):
        m = state[i]
        for s in range(y.shape[1]):
            v = y[i, s]
            if v == v:
                m = m + alpha * (v - m)
            out[i, s] = m
        state[i] = m


def ema(y: F64, state: F64, tau: float, dt: float) -> F64:
    """The EMA with time constant ``tau`` (s; 0: none) of ``y`` (T, S), continuing from ``state``
    (T,), updated in place: α = 1 − exp(−dt/τ)."""
    alpha = 1.0 if tau <= 0 else -math.expm1(-dt / tau)
    out = np.empty(y.shape)
    _ema_block(np.ascontiguousarray(y, np.float64), state, float(alpha), out)
    return out


def noise_scale(y: F64, floor: float) -> float:
    """A robust estimate of the white noise on ``y`` (trials, rows), in its units: the median
    absolute second difference over (0.6745 √6) — second differences cancel a constant slope,
    so a moving palm does not inflate it — and at least ``floor``."""
    d2 = np.diff(np.asarray(y, np.float64), n=2, axis=-1)
    d2 = np.abs(d2[np.isfinite(d2)])
    if d2.size == 0:
        return floor
    return max(float(np.median(d2)) / (0.6745 * math.sqrt(6.0)), floor)


@warmup(__name__)
def _warm() -> None:
    ema(np.zeros((2, 3)), np.zeros(2), 0.01, 0.002)
