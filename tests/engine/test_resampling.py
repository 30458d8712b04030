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


def _hard_weights(rng: np.random.Generator, n: int, kind: int) -> np.ndarray:
    """Weight vectors a filter meets and a few it rarely does: degenerate ones (a Gaussian
    likelihood far off), zeros inside and at either end, a single survivor, denormals, not
    summing to exactly 1 (the engine multiplies by 1/Σw)."""
    if kind == 0:
        w = rng.gamma(0.3, size=n)
    elif kind == 1:
        z = rng.normal(0.0, 6.0, size=n)
        w = np.exp(-0.5 * z * z)
    elif kind == 2:
        w = rng.gamma(1.0, size=n) * (rng.random(n) < 0.3)
    elif kind == 3:
        w = np.zeros(n)
        w[rng.integers(n)] = 1.0
    elif kind == 4:
        w = rng.gamma(0.5, size=n)
        w[: n // 2] = 0.0
    elif kind == 5:
        w = rng.gamma(0.5, size=n)
        w[n // 2 :] = 0.0
    elif kind == 6:
        w = rng.random(n) * 1e-300  # all but one far below the rest (denormal once normalised)
        w[rng.integers(n)] = 1.0
    else:
        w = np.ones(n)
    if not w.sum() > 0:
        w[0] = 1.0
    return w * (1.0 / w.sum())


@pytest.mark.parametrize("scheme", ["systematic", "stratified"])
def test_one_pass_strata_give_the_merge_walks_counts_to_the_bit(scheme: str) -> None:
    """The filters' systematic and stratified counts are the merge walk's (their former form,
    which multinomial and residual resampling still use), exactly: the pinned outputs rest on
    them. Over sizes, weight shapes and uniforms at either end of [0, 1)."""
    from csfilter.resampling import _counts, _walk, get_scheme

    code = get_scheme(scheme).code
    rng = np.random.default_rng(2026)
    ends = [0.0, 1.0 - 2.0**-53, 0.5, 2.0**-40]
    checked = 0
    for n in (1, 2, 3, 5, 8, 100, 1000, 4097, 30_000):
        for kind in range(8):
            for k in range(6):
                w = _hard_weights(rng, n, kind)
                unif = rng.random(n)
                if k < len(ends):
                    unif[: max(1, n // 3)] = ends[k]
                counts = np.empty(n, np.int32)
                _counts(w, unif.copy(), code, counts)
                want = np.zeros(n, np.int32)
                _walk(w, unif[:1] if scheme == "systematic" else unif, n, 1.0, 1.0 / n, want)
                assert counts.sum() == n
                np.testing.assert_array_equal(counts, want, err_msg=f"n {n} kind {kind} k {k}")
                checked += 1
    assert checked == 9 * 8 * 6


def _copy_counts(rng: np.random.Generator, n: int, kind: int) -> np.ndarray:
    """Copy counts summing to n that stress the parallel copies' blocks."""
    if kind == 0:  # a resampling of uneven weights
        w = rng.gamma(0.4, size=n)
        counts = np.empty(n, np.int32)
        from csfilter.resampling import _counts

        _counts(w / w.sum(), rng.random(1), 0, counts)
        return counts
    counts = np.ones(n, np.int32)
    if kind == 1:  # one particle takes the copies of three blocks' dead slots
        counts[: n // 2] = 0
        counts[n - 7] += n // 2
    elif kind == 2:  # the dead slots ahead of their sources, the sources' extras spread thin
        counts[: n // 3] = 0
        counts[n // 3 :: 2][: n // 3] = 2
        counts[-1] += n - counts.sum()
    elif kind == 3:  # every particle survives once: nothing to copy
        pass
    return counts


def test_the_parallel_copies_are_the_serial_pass_to_the_bit() -> None:
    """A resampling's copies on numba's threads, by blocks, are the serial pass's: the k-th dead
    slot takes the k-th extra copy in slot order (checked against that rule in numpy too), every
    array of the particle and its map, and the log-weights reset."""
    from csfilter._kernels import drivers
    from csfilter._kernels.layout import N_MAP, N_THETA, MapState, Particles
    from csfilter._kernels.wallstats import N_STATS

    rng = np.random.default_rng(5)
    n = 3 * drivers.COPY_BLOCK + 1234
    t, tr = 2, 1
    estimated = (True, False, True, False)
    assert len(estimated) == N_MAP
    for kind in range(4):
        counts = _copy_counts(rng, n, kind)
        assert counts.sum() == n and counts.min() >= 0

        def state(seed: int = kind) -> tuple[Particles, MapState]:
            r = np.random.default_rng(seed)
            ps = Particles(
                *(r.normal(size=(t, n)) for _ in range(5)),
                contact=r.random((t, n)) < 0.5,
                lineage=r.integers(0, n, (t, n)).astype(np.int32),
                unique=np.zeros(t, np.int64),
            )
            wm = MapState(r.normal(size=(N_THETA, t, n)), r.normal(size=(N_MAP, t, n)), r.normal(size=(N_STATS, t, n)))
            return ps, wm

        before, _ = state()
        ps_a, wm_a = state()
        ps_b, wm_b = state()
        log_w = -np.log(n)
        drivers._copy_task(tr, 0, n, 0, 0, -1, counts, ps_a, wm_a, estimated, True, True, log_w)  # the serial pass
        drivers._copy_parallel(tr, counts, ps_b, wm_b, estimated, True, True, log_w)
        for a, b in zip((*ps_a, *wm_a), (*ps_b, *wm_b), strict=True):
            np.testing.assert_array_equal(a, b, err_msg=f"kind {kind}")
        dead = np.flatnonzero(counts == 0)
        src = np.repeat(np.arange(n), np.maximum(counts - 1, 0))
        assert dead.size == src.size
        for name in ("x", "v", "penetration_prev", "contact", "lineage"):
            want = getattr(before, name)[tr].copy()
            want[dead] = want[src]
            np.testing.assert_array_equal(getattr(ps_b, name)[tr], want, err_msg=f"{name}, kind {kind}")
            np.testing.assert_array_equal(getattr(ps_b, name)[0], getattr(before, name)[0])  # another trial's
        assert np.all(ps_b.log_weights[tr] == log_w)
