"""The sensors between a world and the filters: what the position sensor and the F/T sensor deliver.

Every truth engine (the closed-form block of :mod:`csfilter.scenario`, the MuJoCo worlds of
:mod:`csfilter.worlds`) produces, for each row k, the true position x_k and the true force u_k
the F/T sensor sees over the step from row k to row k+1. :class:`SensorLayer` turns them into
the observation o_k and the reading r_k the filters are given, in this order:

1. **measurement**: o = x + σ_o·n and r = u + bias + b_k + σ_ft·n, where b_k is the bias's
   drift, a random walk from 0: b_0 = 0, b_k = b_{k−1} + σ_b·√h·n_k, so Var b_k = σ_b²·k·h (after
   t seconds the bias has wandered by N(0, σ_b²·t); σ_b = ``ft_drift``, N/√s);
2. **quantisation**: o and r are rounded to the nearest multiple of their resolution
   (``obs_resolution``, m; ``ft_resolution``, N; 0: none);
3. **latency**: row k delivers the measurement of row k − L (L = ``obs_latency``, ``ft_latency``
   rows); the rows before the first measurement arrives hold measurement 0;
4. **dropout**: each row k ≥ 1 is lost with probability ``dropout`` (both channels: one packet);
   a lost row delivers the previous row's values again (the driver repeats the last packet). Row 0
   is never lost (the filters start from it).

Random streams (:mod:`csfilter._streams`): the noise of each channel is drawn from its scenario
stream (OBS, FT) as it always was, the drift from DRIFT and the dropout from DROPOUT. A stream is
drawn from only when its feature is on, so with the defaults (no drift, quantisation, latency or
dropout) the readings are the plain noisy ones bit for bit. Rows must be fed in order, in blocks
of any size: the layer keeps the drift, the latency buffers and the last delivered packet, so
the result does not depend on how the rows were split.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from ._streams import DRIFT, DROPOUT, FT, OBS, scenario_rng
from ._types import F64
from .params import Params

__all__ = ["SensorLayer", "SensorSpec", "quantise"]


@dataclass(frozen=True)
class SensorSpec:
    """The sensor parameters of :class:`~csfilter.params.Params` (SI units; latencies in rows)."""

    dt: float
    obs_noise: float
    ft_noise: float
    ft_bias: float
    ft_drift: float
    obs_resolution: float
    ft_resolution: float
    obs_latency: int
    ft_latency: int
    dropout: float

    @classmethod
    def from_params(cls, p: Params) -> SensorSpec:
        return cls(
            p.dt,
            p.obs_noise,
            p.ft_noise,
            p.ft_bias,
            p.ft_drift,
            p.obs_resolution,
            p.ft_resolution,
            p.obs_latency,
            p.ft_latency,
            p.dropout,
        )


def quantise(values: F64, resolution: float) -> F64:
    """``values`` rounded to the nearest multiple of ``resolution`` (unchanged when it is 0)."""
    if resolution <= 0.0:
        return values
    return np.round(values / resolution) * resolution


class _Delay:
    """A latency of ``lag`` rows on a (trials, S) channel fed block by block."""

    def __init__(self, lag: int):
        self.lag = lag
        self.held: F64 | None = None  # (trials, lag): the last ``lag`` measurements, oldest first

    def __call__(self, measured: F64) -> F64:
        if self.lag == 0:
            return measured
        if self.held is None:  # before the first measurement arrives, the sensor holds it
            self.held = np.repeat(measured[:, :1], self.lag, axis=1)
        full = np.concatenate([self.held, measured], axis=1)
        self.held = full[:, -self.lag :].copy()
        return full[:, : measured.shape[1]]


class SensorLayer:
    """The sensors of trials ``trial_ids`` of one scenario (see the module docstring).

    ``measure`` takes the next block of truth and returns what the sensors deliver for it.
    """

    def __init__(self, params: Params | SensorSpec, seed: int, trial_ids: NDArray[np.int64]):
        self.spec = params if isinstance(params, SensorSpec) else SensorSpec.from_params(params)
        s = self.spec
        ids = [int(t) for t in np.asarray(trial_ids, np.int64)]
        self.trials = len(ids)
        self._obs_rngs = [scenario_rng(seed, t, OBS) for t in ids]
        self._ft_rngs = [scenario_rng(seed, t, FT) for t in ids]
        self._drift_rngs = [scenario_rng(seed, t, DRIFT) for t in ids] if s.ft_drift > 0 else []
        self._drop_rngs = [scenario_rng(seed, t, DROPOUT) for t in ids] if s.dropout > 0 else []
        self._drift = np.zeros(self.trials)  # b at the last row measured
        self._obs_delay = _Delay(s.obs_latency)
        self._ft_delay = _Delay(s.ft_latency)
        self._last: tuple[F64, F64] | None = None  # the last delivered (obs, reading), (trials,)
        self.row = 0

    def measure(self, true_x: F64, true_force: F64) -> tuple[F64, F64]:
        """The next block of rows: ``true_x`` (m) and ``true_force`` (N), each (S,) when every
        trial shares the truth or (trials, S); returns (obs, reading), each (trials, S)."""
        s = self.spec
        count = int(true_x.shape[-1])
        obs = np.empty((self.trials, count))
        reading = np.empty((self.trials, count))
        for i in range(self.trials):
            x = true_x if true_x.ndim == 1 else true_x[i]
            u = true_force if true_force.ndim == 1 else true_force[i]
            obs[i] = x + s.obs_noise * self._obs_rngs[i].standard_normal(count)
            base = u + s.ft_bias
            if self._drift_rngs:
                step = s.ft_drift * math.sqrt(s.dt) * self._drift_rngs[i].standard_normal(count)
                if self.row == 0:
                    step[0] = 0.0  # the bias starts at ft_bias
                # summed left to right from the carried value (np.cumsum is sequential), so the walk
                # does not depend on how the rows were split into blocks
                walk = np.cumsum(np.concatenate([self._drift[i : i + 1], step]))[1:]
                self._drift[i] = walk[-1]
                base = base + walk
            reading[i] = base + s.ft_noise * self._ft_rngs[i].standard_normal(count)
        obs = self._obs_delay(quantise(obs, s.obs_resolution))
        reading = self._ft_delay(quantise(reading, s.ft_resolution))
        if self._drop_rngs:
            obs, reading = self._drop(obs, reading)
        self.row += count
        return obs, reading

    def _drop(self, obs: F64, reading: F64) -> tuple[F64, F64]:
        """Lost rows repeat the last delivered packet (one uniform per row and trial)."""
        count = obs.shape[1]
        lost = np.stack([r.random(count) < self.spec.dropout for r in self._drop_rngs])
        if self.row == 0:
            lost[:, 0] = False
        if self._last is None:
            prev_obs, prev_reading = obs[:, 0], reading[:, 0]  # row 0 is never lost
        else:
            prev_obs, prev_reading = self._last
        # the index of the row each row delivers: itself, or the last kept row before it (−1:
        # the packet delivered before this block)
        cols = np.arange(count)
        src = np.maximum.accumulate(np.where(lost, -1, cols[None, :]), axis=1)
        full_obs = np.concatenate([prev_obs[:, None], obs], axis=1)
        full_reading = np.concatenate([prev_reading[:, None], reading], axis=1)
        rows = np.arange(self.trials)[:, None]
        obs, reading = full_obs[rows, src + 1], full_reading[rows, src + 1]
        self._last = (obs[:, -1].copy(), reading[:, -1].copy())
        return obs, reading
