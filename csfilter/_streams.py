"""Every random stream of csfilter, in one table.

A stream drawn from Python is a numpy ``Generator`` (PCG64) seeded with
``SeedSequence(seed, spawn_key=key)``. The compiled filter's draws are counter-based instead:
Philox4x32-10 (Random123) under a trial's key — two 32-bit words of
``SeedSequence(seed, spawn_key=(trial, f, m, 0))`` (:func:`philox_keys`) — at the counter
(index, step, purpose << 24 | sub, 0), so each is a pure function of (seed, trial, filter,
purpose, step, index) (:mod:`csfilter._kernels.philox`). Streams with different keys are
independent, and a result depends only on the seed and the keys — never on which other
trials, filters or chunks run beside it, on the chunk size, or on how many threads run them.

| stream | key | drawn |
| --- | --- | --- |
| scenario: position sensor noise | (trial, 100, 0) | per step |
| scenario: F/T sensor noise | (trial, 100, 1) | per step |
| scenario: F/T bias drift (``ft_drift`` > 0) | (trial, 100, 2) | per step |
| scenario: sensor dropout (``dropout`` > 0) | (trial, 100, 3) | per step |
| scenario: a MuJoCo world's physics of the trial | (trial, 100, 4) | once, before it is simulated |
| filter: proposal noise of particle i (Philox) | key (trial, f, m, 0), counter (i, step, 0, 0); a one-normal filter: (i // 2, step, 0, 0), z₀ for even i, z₁ for odd | per step, two normals per counter |
| filter: resampling uniforms (Philox) | key (trial, f, m, 0), counter (j // 2, step, 1 << 24, 0) | per resampling |
| filter: prior | (trial, f, m, 2) | once, at initialisation |
| filter: map prior (wall estimated) | (trial, f, m, 3) | once, at initialisation |
| filter: map moves of particle i, parameter j (Philox) | key (trial, f, m, 0), counter (i, step, (3 << 24) + (j << 16) + attempt, 0) | per resampling |
| claim of kind C: one check | (claim number, check number) | per check |
| claim of another kind: one check | (claim number, check number, 101, kind) | per check |
| filters against baselines: scenario i, check j | (1000 + i, j) | per check |
| baseline tuning: the scenario of tuning trial i | its scenario keys as trial TUNING + i | as the scenario's |

``f`` = 1 + the filter's index in VARIANTS (registration order) and ``m`` the model's index in MODEL_NAMES
(:func:`filter_key`): the scenario's 100 is not a filter; ``step`` counts the trial's steps from 0
(``Streams.step``). The baselines are tuned on trials
whose ids start at ``TUNING`` = 2⁴⁰, beyond any scored trial's (a run has at most 100 000 trials,
numbered from 0), so a tuning trial's data is never a scored trial's (:func:`tuning_trial_ids`).
The reproduction's comparison of the filters with the baselines bootstraps like a claim of
kind C numbered 1000 + the scenario's number (:func:`yardstick_rng`).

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
    "TUNING",
    "YARDSTICK_KEY",
    "claim_id",
    "claim_key",
    "claim_rng",
    "filter_key",
    "filter_rng",
    "philox_keys",
    "scenario_rng",
    "stream_rng",
    "tuning_trial_ids",
    "yardstick_rng",
]

SCENARIO = 100
CLAIM = 101  # in a claim's key of a kind other than C
CLAIM_KINDS: tuple[str, ...] = ("C", "M")
"""The kinds of claim, in stream order: C the paper's section V, M the mapping experiments."""
_CLAIM_ID = re.compile(r"([A-Z]+)([0-9]+)")
OBS, FT, DRIFT, DROPOUT, WORLD = 0, 1, 2, 3, 4  # scenario purposes
NOISE, RESAMPLE, PRIOR, MAP = 0, 1, 2, 3  # filter purposes
TUNING = 1 << 40  # the first trial id of the baselines' tuning trials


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


def philox_keys(seed: int, trials: np.ndarray, key: tuple[int, int]) -> np.ndarray:
    """(T, 2) uint64: each trial's Philox key for the filter (f, m) = ``key``, two 32-bit words of
    ``SeedSequence(seed, spawn_key=(trial, f, m, NOISE))`` (the kernels' noise, resampling
    uniforms and map moves, told apart by the counter's purpose)."""
    out = np.empty((len(trials), 2), np.uint64)
    for r, t in enumerate(trials):
        ss = np.random.SeedSequence(seed, spawn_key=(int(t), *key, NOISE))
        out[r] = ss.generate_state(2, np.uint32)
    return out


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


YARDSTICK_KEY = 1000
"""The first claim number of the filters-against-baselines comparison's streams (one per scenario)."""


def yardstick_rng(seed: int, scenario: int, check: int) -> np.random.Generator:
    """The stream of one check of the filters-against-baselines comparison of scenario ``scenario``."""
    return stream_rng(seed, YARDSTICK_KEY + scenario, check)


def tuning_trial_ids(count: int) -> np.ndarray:
    """The trial ids of ``count`` tuning trials: TUNING, TUNING + 1, … (never a scored trial's)."""
    return TUNING + np.arange(count, dtype=np.int64)
