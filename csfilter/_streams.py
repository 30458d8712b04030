"""Every random stream of csfilter, in one table.

A stream is a numpy ``Generator`` (PCG64) seeded with ``SeedSequence(seed, spawn_key=key)``:
streams with different keys are independent, and a result depends only on the seed and the keys
of the streams it draws from — never on which other trials, filters or chunks run beside it, or
on how many threads run them.

| stream | key | drawn |
| --- | --- | --- |
| scenario: position sensor noise | (trial, 100, 0) | per step |
| scenario: F/T sensor noise | (trial, 100, 1) | per step |
| scenario: F/T bias drift (``ft_drift`` > 0) | (trial, 100, 2) | per step |
| scenario: sensor dropout (``dropout`` > 0) | (trial, 100, 3) | per step |
| scenario: a MuJoCo world's physics of the trial | (trial, 100, 4) | once, before it is simulated |
| filter: proposal noise of particle chunk c | (trial, f, m, 0, c) | per step, particle-major within the chunk |
| filter: resampling uniforms | (trial, f, m, 1) | per resampling |
| filter: prior | (trial, f, m, 2) | once, at initialisation |
| filter: map moves (wall estimated) | (trial, f, m, 3) | per resampling |
| claim of kind C: one check | (claim number, check number) | per check |
| claim of another kind: one check | (claim number, check number, 101, kind) | per check |

``f`` = 1 + the filter's index in VARIANTS (registration order) and ``m`` the model's index in MODEL_NAMES
(:func:`filter_key`): the scenario's 100 is not a filter. Chunk c holds particles
c·CHUNK … (c + 1)·CHUNK − 1 (``csfilter._kernels.CHUNK``).

A claim's id is its kind and its number (``C07``, ``M2``; :func:`claim_id`), so two claims share
no stream: kind C (the paper's section V) keeps the short key, every other kind appends the
claims' 101 and its index in :data:`CLAIM_KINDS` (a place where no other key holds 101). A new
kind is appended to that table, never inserted, or the later kinds' streams change.
"""

from __future__ import annotations

import re

import numpy as np

from .params import MODEL_NAMES
from .variants import VARIANTS

__all__ = [
    "CLAIM",
    "CLAIM_KINDS",
    "SCENARIO",
    "claim_id",
    "claim_key",
    "claim_rng",
    "filter_key",
    "filter_rng",
    "noise_rngs",
    "scenario_rng",
    "stream_rng",
]

SCENARIO = 100
CLAIM = 101  # in a claim's key of a kind other than C
CLAIM_KINDS: tuple[str, ...] = ("C", "M")
"""The kinds of claim, in stream order: C the paper's section V, M the mapping experiments."""
_CLAIM_ID = re.compile(r"([A-Z]+)([0-9]+)")
OBS, FT, DRIFT, DROPOUT, WORLD = 0, 1, 2, 3, 4  # scenario purposes
NOISE, RESAMPLE, PRIOR, MAP = 0, 1, 2, 3  # filter purposes


def stream_rng(seed: int, *key: int) -> np.random.Generator:
    """The generator of one key of the table."""
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=tuple(int(k) for k in key)))


def scenario_rng(seed: int, trial: int, purpose: int) -> np.random.Generator:
    """A scenario stream of one trial (OBS, FT, DRIFT, DROPOUT or WORLD)."""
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


def claim_id(text: str) -> tuple[str, int]:
    """(kind, number) of a claim id such as ``C07`` or ``M2``; a clear error for any other text."""
    m = _CLAIM_ID.fullmatch(text)
    if m is None or m.group(1) not in CLAIM_KINDS:
        raise ValueError(
            f"claim id {text!r} must be a kind ({', '.join(CLAIM_KINDS)}) followed by a number, e.g. C07 or M2 "
            "(a new kind is appended to CLAIM_KINDS in csfilter/_streams.py)"
        )
    return m.group(1), int(m.group(2))


def claim_key(claim: str, check: int) -> tuple[int, ...]:
    """The stream key of check ``check`` of the claim with id ``claim``."""
    kind, number = claim_id(claim)
    k = CLAIM_KINDS.index(kind)
    return (number, check) if k == 0 else (number, check, CLAIM, k)


def claim_rng(seed: int, claim: str, check: int) -> np.random.Generator:
    """The stream of one check of a claim (``claim``: its id, e.g. ``C07``)."""
    return stream_rng(seed, *claim_key(claim, check))
