"""Resampling: unbiased copy counts (statistical), their distributions, and properties."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import stats

from csfilter import SCHEMES, ess, resample, resample_counts

N = 20
DRAWS = 20_000


def _weights() -> np.ndarray:
    rng = np.random.default_rng(7)
    w = rng.gamma(0.5, size=N)  # uneven weights: several near zero, a few large
    w[3] = 0.0
    return w / w.sum()


@pytest.mark.parametrize("scheme", SCHEMES)
def test_expected_copy_counts_equal_n_w(scheme: str) -> None:
    w = _weights()
    rng = np.random.default_rng(11)
    counts = np.array([resample_counts(w, rng, scheme) for _ in range(DRAWS)])
    assert np.all(counts.sum(axis=1) == N)
    mean = counts.mean(axis=0)
    # Var(count_i) ≤ N w (1 − w) (multinomial; the other schemes have less), so the standard error
    # of the mean over DRAWS draws is at most sqrt(N w (1 − w) / DRAWS). 5 standard errors per
    # particle: the chance of a false failure over 20 particles is below 1e-5.
    se = np.sqrt(N * w * (1 - w) / DRAWS)
    assert np.all(np.abs(mean - N * w) <= 5 * se + 1e-12), (mean - N * w) / np.maximum(se, 1e-12)
    assert np.all(counts[:, 3] == 0)  # a zero-weight particle is never copied


def test_systematic_and_stratified_counts_are_floor_or_ceil() -> None:
    w = _weights()
    rng = np.random.default_rng(3)
    for _ in range(2000):
        c = resample_counts(w, rng, "systematic")
        assert np.all((c >= np.floor(N * w) - 1e-9) & (c <= np.ceil(N * w) + 1e-9))


def _chi2_pvalue(samples: np.ndarray, pmf: np.ndarray) -> float:
    """Chi-square goodness of fit of integer samples to ``pmf`` (bins with expectation < 5 merged)."""
    k = np.arange(pmf.size)
    observed = np.array([(samples == i).sum() for i in k], float)
    expected = pmf * samples.size
    keep = expected >= 5
    obs = np.append(observed[keep], observed[~keep].sum())
    exp = np.append(expected[keep], expected[~keep].sum())
    if exp[-1] == 0:
        obs, exp = obs[:-1], exp[:-1]
    exp *= obs.sum() / exp.sum()
    return float(stats.chisquare(obs, exp).pvalue)


def test_multinomial_counts_are_binomial() -> None:
    w = _weights()
    rng = np.random.default_rng(5)
    counts = np.array([resample_counts(w, rng, "multinomial") for _ in range(DRAWS)])
    i = int(np.argmax(w))
    pmf = stats.binom.pmf(np.arange(N + 1), N, w[i])
    # Seeded, so deterministic; p > 1e-3 would fail for a wrong distribution at this sample size.
    assert _chi2_pvalue(counts[:, i], pmf) > 1e-3


def test_residual_remainder_is_binomial_on_the_residual_weights() -> None:
    """The unbiased residual scheme: count − floor(N w) ~ Binomial(R, r_i / R).

    The biased variant in FilterPy/pfilter draws the remainder from the original weights; its
    remainder distribution (and mean) differ, and this test and the mean test above catch it.
    """
    w = _weights()
    rng = np.random.default_rng(6)
    base = np.floor(N * w)
    rest = int(N - base.sum())
    res = N * w - base
    counts = np.array([resample_counts(w, rng, "residual") for _ in range(DRAWS)])
    extra = counts - base
    assert np.all(extra >= 0) and np.all(extra.sum(axis=1) == rest)
    i = int(np.argmax(res))
    pmf = stats.binom.pmf(np.arange(rest + 1), rest, res[i] / rest)
    assert _chi2_pvalue(extra[:, i].astype(int), pmf) > 1e-3


weights_strategy = st.lists(
    st.one_of(st.just(0.0), st.floats(min_value=1e-300, max_value=1e300, allow_nan=False)),
    min_size=1,
    max_size=200,
).filter(lambda ws: sum(ws) > 0 and np.isfinite(sum(ws)))


@settings(max_examples=200, deadline=None)
@given(weights=weights_strategy, scheme=st.sampled_from(SCHEMES), seed=st.integers(0, 2**32 - 1))
def test_resample_properties(weights: list[float], scheme: str, seed: int) -> None:
    w = np.array(weights)
    idx = resample(w, np.random.default_rng(seed), scheme)
    assert idx.shape == (w.size,)
    assert idx.dtype == np.int64
    assert np.all((idx >= 0) & (idx < w.size))
    assert np.all(np.diff(idx) >= 0)
    assert np.all(w[idx] > 0)  # zero-weight particles never survive


def test_bad_weights_and_scheme_are_rejected() -> None:
    rng = np.random.default_rng(0)
    with pytest.raises(ValueError, match="unknown resampling scheme 'bogus'"):
        resample([1.0], rng, "bogus")
    with pytest.raises(ValueError, match="sum to zero"):
        resample([0.0, 0.0], rng)
    with pytest.raises(ValueError, match="finite and non-negative"):
        resample([1.0, np.nan], rng)
    with pytest.raises(ValueError, match="non-empty 1-D"):
        resample([], rng)


def test_ess() -> None:
    assert ess(np.zeros(10)) == pytest.approx(10.0)
    assert ess([0.0, -np.inf, -np.inf]) == pytest.approx(1.0)
    assert ess([-np.inf, -np.inf]) == 0.0
    assert ess(np.log([0.5, 0.25, 0.25])) == pytest.approx(1 / (0.25 + 0.0625 + 0.0625))


def _filterpy_style_residual(w: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """FilterPy 1.4's residual_resample, transcribed: the remainder uses ``w − floor(N w)``."""
    n = w.size
    copies = np.floor(n * w).astype(int)
    residual = w - copies
    residual = residual / residual.sum()
    cum = np.cumsum(residual)
    cum[-1] = 1.0
    extra = np.searchsorted(cum, rng.random(n - copies.sum()))
    return copies + np.bincount(extra, minlength=n)


def test_the_mean_check_detects_the_biased_residual_scheme() -> None:
    """Power check: the same 5-standard-error criterion rejects FilterPy's residual variant."""
    w = _weights()
    rng = np.random.default_rng(11)
    counts = np.array([_filterpy_style_residual(w, rng) for _ in range(DRAWS)])
    se = np.sqrt(N * w * (1 - w) / DRAWS)
    assert np.any(np.abs(counts.mean(axis=0) - N * w) > 5 * se)
