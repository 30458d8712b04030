"""Map intervals that carry the estimate's own Monte-Carlo error, measured from replicas.

With the wall estimated and ``map_replicas`` = M > 1, each (filter, model) pair runs M
independent filters of ``particles`` each on the same data: replica 0 is the filter the run
would have run anyway (its streams, outputs and particles unchanged); replica r ≥ 1 draws every
stream of trial t as trial t + r·:data:`REPLICA` (:func:`replica_trial_ids`), the same stream
layout in a key space no scored or tuning trial uses. The map columns of the pair's outputs
(``wall_*``, and ``stiffness_*``, ``damping_*``) are then replaced by the replicas' pool
(:func:`pool_map`); every other output, the snapshots and the log-evidence stay replica 0's.

The pool, per map parameter, step and trial, from the replicas' posterior means μ_r, stds σ_r
and quantiles q_r:

- mean μ̄ = mean_r μ_r: M filters' estimate, its Monte-Carlo variance s²/M, with s² the
  replicas' between-filter variance (ddof 1), an unbiased estimate of one filter's;
- posterior variance σ̄² = mean_r σ_r² (the filters' own spread);
- the reported std sqrt(σ̄² + s²/M), and each quantile mean_r q_r stretched about μ̄ by
  k = sqrt(1 + s²/(M·σ̄²)): the posterior's shape (a prior cut off below before contact, a
  near-Gaussian after) kept, its width grown by the Monte-Carlo error of the estimate.

Why (measured, README "Calibration at the dashboard's size"): at 150 particles one filter's
mean is off the exact posterior's by ≈ 0.35–0.45 posterior std, which its interval does not
hold, so its 90 % / 50 % intervals hold the truth in ≈ 0.82 / 0.44 of trials instead of
0.90 / 0.50. The cost is M× the mapped filters' stepping.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from ._kernels.layout import MAP_PARAMS, MAP_STATS, N_MAP_STATS, OUT_MAP
from ._types import F64

__all__ = ["REPLICA", "pool_map", "replica_trial_ids"]

REPLICA = 1 << 41
"""Replica r ≥ 1 of trial t draws its filter streams as trial t + r·REPLICA: beyond every scored
trial (< 100 000) and every baseline tuning trial (from 2⁴⁰ = TUNING, fewer than 2⁴⁰ of them)."""

_MEAN, _STD = MAP_STATS.index("mean"), MAP_STATS.index("std")
_QUANTILES = tuple(j for j, s in enumerate(MAP_STATS) if s not in ("mean", "std"))


def replica_trial_ids(ids: NDArray[np.int64], r: int) -> NDArray[np.int64]:
    """The trial ids whose streams replica ``r`` of the trials ``ids`` draws (r = 0: ``ids``)."""
    return np.asarray(ids, np.int64) + np.int64(r) * np.int64(REPLICA)


def pool_map(outs: list[F64]) -> F64:
    """Replica 0's outputs (T, S, F) with its map columns replaced by the pool of ``outs`` (one
    (T, S, F) array per replica, the same fields; see the module's docstring). A parameter that is
    known (std 0 in every replica) stays a point."""
    pooled = outs[0].copy()
    m = len(outs)
    if m < 2:
        return pooled
    for j in range(len(MAP_PARAMS)):
        base = OUT_MAP + N_MAP_STATS * j
        block = np.stack([o[:, :, base : base + N_MAP_STATS] for o in outs])  # (M, T, S, stats)
        mean = block[..., _MEAN]
        centre = mean.mean(axis=0)
        between = mean.var(axis=0, ddof=1) / m  # Monte-Carlo variance of the pooled mean
        within = np.mean(block[..., _STD] ** 2, axis=0)
        with np.errstate(divide="ignore", invalid="ignore"):
            stretch = np.where(within > 0.0, np.sqrt(1.0 + between / within), 1.0)
        pooled[:, :, base + _MEAN] = centre
        pooled[:, :, base + _STD] = np.sqrt(within + between)
        for q in _QUANTILES:
            pooled[:, :, base + q] = centre + (block[..., q].mean(axis=0) - centre) * stretch
    return pooled
