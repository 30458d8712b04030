"""Traces of the engine as it is, for a later engine to be compared with statistically.

``python tests/engine/data/engine_traces.py OUT.npz`` runs, on the benchmark's problem (the default
virtual world, rigid truth, 150 particles; :func:`csfilter.bench.peers.make_problem`):

- ``bench``: the benchmark's filter (NIPF, rigid) for seeds 0 … BENCH_SEEDS − 1 over 1000 steps, one run per
  seed: (BENCH_SEEDS, 1000, 2) posterior mean position and contact confidence, and ``bench_resampled``
  (BENCH_SEEDS, 1000) whether each step resampled;
- ``pairs``: every filter × model for seeds 0 … 5 over 300 steps: (10, 6, 300, 2), with
  ``pairs_resampled`` (10, 6, 300) and ``pair_names``.

``engine_before_chunked_streams.npz`` was written by this script from the engine whose trials
drew their random numbers from one stream each, in particle order (numpy 2.4, numba 0.68);
``engine_before_philox_streams.npz`` from the engine whose chunks of 32 768 particles drew from
one numpy stream each (numba's ``Generator.standard_normal``), the last before the kernels drew
from Philox: what ``tests/engine/test_engine_agreement.py`` compares the engine with.
"""

from __future__ import annotations

import sys

import numpy as np

from csfilter.bench import peers as P
from csfilter.filters import OUT_FIELDS, ParticleFilter
from csfilter.params import FILTER_NAMES, MODEL_NAMES

COLUMNS = [OUT_FIELDS.index("mean_x"), OUT_FIELDS.index("confidence")]
RESAMPLED = OUT_FIELDS.index("resampled")
BENCH_SEEDS = 16  # the benchmark filter's runs (8 in engine_before_chunked_streams.npz)


def run(problem: P.Problem, variant: str, model: str, seed: int, steps: int) -> np.ndarray:
    """(steps, F) outputs of one run of one filter on the problem's data."""
    pf = ParticleFilter(variant, model, problem.params, seed=seed, trial_ids=1)
    pf.initialize(np.array([problem.obs0]), np.array([problem.reading0]))
    out, _ = pf.step(problem.reading[None, :steps].copy(), problem.obs[None, :steps].copy())
    return out[0]


def main(path: str) -> None:
    problem = P.make_problem(steps=1000)
    bench = np.stack([run(problem, "nipf", "rigid", s, 1000) for s in range(BENCH_SEEDS)])
    names = [f"{f}/{m}" for f in FILTER_NAMES for m in MODEL_NAMES]
    pairs = np.stack(
        [np.stack([run(problem, f, m, s, 300) for s in range(6)]) for f in FILTER_NAMES for m in MODEL_NAMES]
    )
    np.savez_compressed(
        path,
        bench=bench[..., COLUMNS],
        bench_resampled=bench[..., RESAMPLED] > 0.5,
        pairs=pairs[..., COLUMNS],
        pairs_resampled=pairs[..., RESAMPLED] > 0.5,
        pair_names=np.array(names),
    )


if __name__ == "__main__":
    main(sys.argv[1])
