"""The engine against its former self: the same distribution of results.

The engine's random streams changed twice: from one stream per trial, drawn in particle order, to
one numpy stream per chunk of particles (``engine_before_chunked_streams.npz`` holds runs of the
engine before that change), and then from those to counter-based draws — Philox4x32-10 at
(trial, step, purpose, particle) with a Box–Muller normal, and a step's sums folded block by
block — so that no result depends on the chunk size or the thread count. Each time the outputs
for a seed changed, but their distribution over seeds must not.
``tests/engine/data/engine_before_philox_streams.npz`` holds runs of the engine just before the
second change (written by ``tests/engine/data/engine_traces.py`` from it): the benchmark's filter
over 8 seeds × 1000 steps and every filter × model over 6 seeds × 300 steps, on one fixed data
set; this engine is compared with it. This engine runs the same
filters on the same data with other seeds (from 1000 on: seeds of the former runs would share
their prior draws, a stream that did not change, and not be independent of them).

Each comparison is a permutation test, so it needs no model of the runs' distribution: the
runs of the two engines are exchangeable if the engines agree. Statistic of a per-step output
(posterior mean position, contact confidence): Σ_s (mean_new,s − mean_old,s)² / var_s, over the
steps whose variance over all runs var_s is not 0 (the denominator does not change under
permutation); of the spread of a per-step output over seeds (the Monte-Carlo error, which
fewer particles would widen): the rank-sum of each run's median squared distance from the median
run (steps scaled by their variance over all runs); of the
resampling count: (mean_new − mean_old)². The p-value is the share of PERMS random relabellings
with a statistic at least as large. With 11 × 5 comparisons, each is judged at ALPHA / 55, so
that a correct engine fails the whole test with probability ≤ ALPHA (Bonferroni). The same tests are shown to refuse a filter with a 20 % wider likelihood, with
10× fewer particles, or with an ESS threshold of 0.2 instead of 0.5.
"""

from __future__ import annotations

import dataclasses
import importlib.util
from pathlib import Path
from types import ModuleType

import numpy as np
import pytest
from scipy.stats import rankdata

from csfilter.bench import peers as P
from csfilter.params import FILTER_NAMES, MODEL_NAMES, Params

DATA = Path(__file__).parent / "data"
ALPHA = 0.01
N_TESTS = 11 * 5  # (the benchmark's filter + 10 pairs) × 5 statistics
PERMS = 9999  # the smallest p-value is 1e-4 < ALPHA / N_TESTS ≈ 1.8e-4
NEW_SEEDS = range(1000, 1024)
# Steps whose outputs differ over the runs by no more than rounding (a std below 1e-10 of their
# size: e.g. every particle held at the wall, x = x_w up to an ulp) say nothing about the
# distribution and are left out (a variance below this share of the squared size).
_ROUNDING = 1e-20


def _traces_module() -> ModuleType:
    spec = importlib.util.spec_from_file_location("engine_traces", DATA / "engine_traces.py")
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="module")
def old() -> dict[str, np.ndarray]:
    with np.load(DATA / "engine_before_philox_streams.npz") as f:
        return {k: f[k] for k in f.files}


@pytest.fixture(scope="module")
def problem() -> P.Problem:
    return P.make_problem(steps=1000)


def _runs(
    problem: P.Problem,
    variant: str,
    model: str,
    steps: int,
    params: Params | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """This engine's runs for NEW_SEEDS: (runs, steps, 2) mean position and confidence, and
    (runs,) resampling counts; the former engine's traces were made by the same function."""
    mod = _traces_module()
    if params is not None:
        problem = dataclasses.replace(problem, params=params)
    out = np.stack([mod.run(problem, variant, model, s, steps) for s in NEW_SEEDS])
    return out[..., mod.COLUMNS], (out[..., mod.RESAMPLED] > 0.5).sum(axis=1)


def _p_value(old: np.ndarray, new: np.ndarray, seed: int) -> float:
    """Permutation p-value of the difference of means, old (n1, S) against new (n2, S)."""
    data = np.concatenate([old, new]).reshape(old.shape[0] + new.shape[0], -1).astype(np.float64)
    var = data.var(axis=0)
    keep = var > _ROUNDING * (1.0 + np.abs(data).max(axis=0)) ** 2
    if not keep.any():
        return 1.0  # every run gave the same values
    data = data[:, keep] / np.sqrt(var[keep])
    n1, n = old.shape[0], data.shape[0]
    contrast = np.r_[np.full(n1, -1.0 / n1), np.full(n - n1, 1.0 / (n - n1))]
    observed = float(np.sum((contrast @ data) ** 2))
    rng = np.random.default_rng(seed)
    hits = 0
    for lo in range(0, PERMS, 1000):
        c = np.stack([rng.permutation(contrast) for _ in range(min(1000, PERMS - lo))])
        hits += int(np.sum(np.sum((c @ data) ** 2, axis=1) >= observed * (1.0 - 1e-12)))
    return (1 + hits) / (1 + PERMS)


def _p_spread(old: np.ndarray, new: np.ndarray, seed: int) -> float:
    """Permutation p-value of the spread over seeds (the Monte-Carlo error, which fewer particles
    would widen), old (n1, S) against new (n2, S): each run's median squared distance from the
    median of all runs, over the steps (each step scaled by its variance over all runs), ranked
    among the runs, and :func:`_p_value` of those (runs,) ranks (a rank-sum test)."""
    data = np.concatenate([old, new]).astype(np.float64)
    total = data.var(axis=0)
    keep = total > _ROUNDING * (1.0 + np.abs(data).max(axis=0)) ** 2
    if not keep.any():
        return 1.0
    d = (data[:, keep] - np.median(data[:, keep], axis=0)) ** 2 / total[keep]
    # the median over steps (a few steps where one run jumps do not decide), then its rank among
    # the runs (a few wild runs do not either; ties share their mean rank)
    score = rankdata(np.median(d, axis=1))
    return _p_value(score[: old.shape[0], None], score[old.shape[0] :, None], seed)


def _p_values(
    old_traces: np.ndarray,
    old_resampled: np.ndarray,
    new: np.ndarray,
    new_counts: np.ndarray,
) -> dict[str, float]:
    return {
        "mean_x": _p_value(old_traces[..., 0], new[..., 0], 1),
        "confidence": _p_value(old_traces[..., 1], new[..., 1], 2),
        "spread of mean_x": _p_spread(old_traces[..., 0], new[..., 0], 4),
        "spread of confidence": _p_spread(old_traces[..., 1], new[..., 1], 5),
        "resamplings": _p_value(old_resampled.sum(axis=1)[:, None], new_counts[:, None], 3),
    }


def test_the_benchmarks_filter_agrees_with_the_former_engine(old: dict[str, np.ndarray], problem: P.Problem) -> None:
    new, counts = _runs(problem, "nipf", "rigid", 1000)
    p = _p_values(old["bench"], old["bench_resampled"], new, counts)
    assert min(p.values()) >= ALPHA / N_TESTS, p


def test_every_filter_and_model_agrees_with_the_former_engine(old: dict[str, np.ndarray], problem: P.Problem) -> None:
    names = [f"{f}/{m}" for f in FILTER_NAMES for m in MODEL_NAMES]
    assert list(old["pair_names"]) == names
    failed = {}
    for j, name in enumerate(names):
        variant, model = name.split("/")
        new, counts = _runs(problem, variant, model, 300)
        p = _p_values(old["pairs"][j], old["pairs_resampled"][j], new, counts)
        if min(p.values()) < ALPHA / N_TESTS:
            failed[name] = p
    assert not failed, failed


@pytest.mark.parametrize("change", ["likelihood+20%", "particles/10", "ess_threshold=0.2"])
def test_the_comparison_refuses_a_different_filter(old: dict[str, np.ndarray], problem: P.Problem, change: str) -> None:
    """The same comparison has the power to see a filter that is cheaper or wider than the
    former engine's (the changes a benchmark peer could hide behind)."""
    p0 = problem.params
    params = {
        "likelihood+20%": p0.replace(obs_noise=1.2 * p0.obs_noise),
        "particles/10": p0.replace(particles=p0.particles // 10),
        "ess_threshold=0.2": p0.replace(ess_threshold=0.2),
    }[change]
    new, counts = _runs(problem, "nipf", "rigid", 1000, params)
    p = _p_values(old["bench"], old["bench_resampled"], new, counts)
    assert min(p.values()) < ALPHA / N_TESTS, p
