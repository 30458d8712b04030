"""Every random stream of csfilter, in one table.

A stream is a numpy ``Generator`` (PCG64) seeded with ``SeedSequence(seed, spawn_key=key)``:
streams with different keys are independent, and a result depends only on the seed and the keys
of the streams it draws from — never on which other trials, filters or chunks run beside it, or
on how many threads run them.

| stream | key | drawn |
| --- | --- | --- |
| scenario: position sensor noise | (trial, 100, 0) | per step |
| scenario: F/T sensor noise | (trial, 100, 1) | per step |
| filter: proposal noise of particle chunk c | (trial, f, m, 0, c) | per step, particle-major within the chunk |
| filter: resampling uniforms | (trial, f, m, 1) | per resampling |
| filter: prior | (trial, f, m, 2) | once, at initialisation |
| filter: map moves (wall estimated) | (trial, f, m, 3) | per resampling |
| paper claim: one check | (claim number, check number) | per check |

``f`` = 1 + the filter's index in VARIANTS (registration order) and ``m`` the model's index in MODEL_NAMES
(:func:`filter_key`): the scenario's 100 is not a filter. Chunk c holds particles
c·CHUNK … (c + 1)·CHUNK − 1 (``csfilter._kernels.layout.CHUNK``).
"""

from __future__ import annotations

import numpy as np

from .params import MODEL_NAMES
from .variants import VARIANTS

__all__ = ["SCENARIO", "claim_rng", "filter_key", "filter_rng", "noise_rngs", "scenario_rng", "stream_rng"]

SCENARIO = 100
OBS, FT = 0, 1  # scenario purposes
NOISE, RESAMPLE, PRIOR, MAP = 0, 1, 2, 3  # filter purposes


def stream_rng(seed: int, *key: int) -> np.random.Generator:
    """The generator of one key of the table."""
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=tuple(int(k) for k in key)))


def scenario_rng(seed: int, trial: int, purpose: int) -> np.random.Generator:
    """A scenario stream of one trial (OBS or FT)."""
    return stream_rng(seed, trial, SCENARIO, purpose)


def filter_key(variant: str, model: str) -> tuple[int, int]:
    """(f, m) of a (filter, model) pair: results of one pair never depend on the others."""
    return list(VARIANTS).index(variant) + 1, MODEL_NAMES.index(model)


def filter_rng(seed: int, trial: int, key: tuple[int, int], purpose: int) -> np.random.Generator:
    """A per-trial filter stream (RESAMPLE, PRIOR or MAP)."""
    return stream_rng(seed, trial, *key, purpose)


def noise_rngs(seed: int, trial: int, key: tuple[int, int], chunks: int) -> list[np.random.Generator]:
    """The proposal-noise streams of a trial's particle chunks 0 … chunks−1."""
    return [stream_rng(seed, trial, *key, NOISE, c) for c in range(chunks)]


def claim_rng(seed: int, claim: int, check: int) -> np.random.Generator:
    """The stream of one check of a paper claim."""
    return stream_rng(seed, claim, check)
