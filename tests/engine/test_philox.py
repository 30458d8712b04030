"""The kernels' random numbers (csfilter._kernels.philox): Philox4x32-10 against Random123's
known answers and an independent implementation (itself checked against numpy's Philox4x64-10),
the Box–Muller normal against numpy's log/cos/sin on the same uniforms (its stated bound), and the
normals' distribution at scale — moments, Kolmogorov–Smirnov and Anderson–Darling over 1e8
draws, tails to 6σ over 4e8, no correlation between neighbouring counters, trials' keys or
purposes — counted in a compiled kernel so that the test takes a few seconds.

The statistical tests run at fixed keys, so they are deterministic; each is judged at a level
(p < 1e-4 two-sided, or the critical values below) that a correct generator passes with
probability ≥ 0.999 over keys.
"""

from __future__ import annotations

import math

import numba
import numpy as np
import pytest
from philox_reference import philox4x32, philox_words, reference_normals, reference_uniforms

import csfilter.filters  # noqa: F401  (the kernel group's warm-up)
from csfilter import _streams
from csfilter._kernels import philox as P

# Random123, tests/kat_vectors: the three "philox4x32 10" lines (counter, key, expected)
KAT = [
    ((0, 0, 0, 0), (0, 0), (0x6627E8D5, 0xE169C58D, 0xBC57AC4C, 0x9B00DBD8)),
    ((0xFFFFFFFF,) * 4, (0xFFFFFFFF,) * 2, (0x408F276D, 0x41C83B0E, 0xA20BC7C6, 0x6D5451FD)),
    (
        (0x243F6A88, 0x85A308D3, 0x13198A2E, 0x03707344),
        (0xA4093822, 0x299F31D0),
        (0xD16CFE09, 0x94FDCCEB, 0x5001E420, 0x24126EA1),
    ),
]


def test_philox_gives_random123s_known_answers() -> None:
    ctr = np.array([c for c, _, _ in KAT], np.uint64)
    key = np.array([k for _, k, _ in KAT], np.uint64)
    out = np.zeros((len(KAT), 4), np.uint64)
    P.philox_array(ctr, key, out)
    assert [tuple(int(v) for v in row) for row in out] == [e for _, _, e in KAT]
    assert [philox_words(c, k, 32) for c, k, _ in KAT] == [e for _, _, e in KAT]  # the reference too


def test_the_reference_philox_at_64_bits_is_numpys() -> None:
    """The generic reference at W = 64 gives numpy's Philox4x64-10 (which increments its counter
    before each block of four words): the rounds, the key schedule and the word order the kernel
    shares with it are the published ones."""
    for counter, key in (((0, 0, 0, 0), (0, 0)), ((5, 2**63 + 7, 11, 3), (0x0123456789ABCDEF, 0xFEDCBA9876543210))):
        bg = np.random.Philox(counter=np.array(counter, np.uint64), key=np.array(key, np.uint64))
        raw = [int(v) for v in bg.random_raw(8)]
        c0 = counter[0] + 1
        assert raw[:4] == list(philox_words((c0, *counter[1:]), key, 64))
        assert raw[4:] == list(philox_words((c0 + 1, *counter[1:]), key, 64))


def test_the_kernel_philox_matches_the_reference_on_random_counters() -> None:
    rng = np.random.default_rng(1)
    ctr = rng.integers(0, 2**32, (100_000, 4), dtype=np.uint64)
    key = rng.integers(0, 2**32, (100_000, 2), dtype=np.uint64)
    out = np.zeros((100_000, 4), np.uint64)
    P.philox_array(ctr, key, out)
    want = np.stack(philox4x32(*ctr.T, *key.T), axis=1)
    assert np.array_equal(out, want)


# The stated bound of the normal transform: within 2e-15·max(1, |z|) of Box–Muller evaluated
# with numpy's log1p, cos and sin on the same 53-bit uniforms (fdlibm's polynomials, < 1 ulp
# each; the rest is the rounding of the products).
NORMAL_BOUND = 2e-15


def test_the_normals_are_box_muller_within_the_stated_bound() -> None:
    n = 4_000_000
    key = (0x12345678, 0x9ABCDEF0)
    got = np.empty(n)
    P.fill_normals(key[0], key[1], 7, 0, 0, got)
    u = np.empty(n)
    P.fill_uniforms(key[0], key[1], 7, 0, 0, u)
    i = np.arange(n // 2, dtype=np.uint64)
    u0, u1 = reference_uniforms(key, i, 7, 0, 0)
    assert np.array_equal(u[0::2], u0) and np.array_equal(u[1::2], u1)
    z0, z1 = reference_normals(key, i, 7, 0, 0)
    err = np.maximum(np.abs(got[0::2] - z0), np.abs(got[1::2] - z1)) / np.maximum(1.0, np.maximum(abs(z0), abs(z1)))
    assert err.max() <= NORMAL_BOUND, err.max()
    # the transform's edges: u₀ = 0 (r = 0), the smallest 1 − u₀ (r = √(2·53·ln 2)), the quadrants
    assert abs(got).max() <= math.sqrt(2 * 53 * math.log(2)) + 1e-12


# --------------------------------------------------------------------------- at scale
_BINS = 1 << 20  # of Φ(z): the binned KS and AD statistics are within ~1e-6 of the exact ones


@numba.njit(nogil=True, cache=False)
def _count(k0, k1, pairs, bins):  # type: ignore[no-untyped-def]
    """Over the 2·pairs normals of counters (i, 0, 0, 0), i < pairs: power sums 1 … 4, a
    histogram of Φ(z) in ``bins`` equal bins, counts of |z| > 1 … 6, and the lag-1 products along
    the counter (z₀ of i with z₀ of i + 1) and within a call (z₀·z₁)."""
    s = np.zeros(4)
    hist = np.zeros(bins, np.int64)
    tails = np.zeros(7, np.int64)
    lag = 0.0
    within = 0.0
    prev = 0.0
    for i in range(pairs):
        z0, z1 = P.normals2(k0, k1, i, 0, 0, 0)
        for z in (z0, z1):
            z2 = z * z
            s[0] += z
            s[1] += z2
            s[2] += z2 * z
            s[3] += z2 * z2
            u = 0.5 * math.erfc(-z / math.sqrt(2.0))
            hist[min(bins - 1, int(u * bins))] += 1
            a = abs(z)
            for k in range(1, 7):
                if a > k:
                    tails[k] += 1
        within += z0 * z1
        if i > 0:
            lag += prev * z0
        prev = z0
    return s, hist, tails, lag, within


@numba.njit(nogil=True, cache=False)
def _tails(k0, k1, pairs):  # type: ignore[no-untyped-def]
    """Counts of |z| > 3, 4, 5, 6 over the 2·pairs normals of counters (i, 1, 0, 0)."""
    t = np.zeros(4, np.int64)
    for i in range(pairs):
        z0, z1 = P.normals2(k0, k1, i, 1, 0, 0)
        for z in (z0, z1):
            a = abs(z)
            t[0] += a > 3.0
            t[1] += a > 4.0
            t[2] += a > 5.0
            t[3] += a > 6.0
    return t


@numba.njit(nogil=True, cache=False)
def _cross(ka, kb, pairs, step_b, purpose_b, shift):  # type: ignore[no-untyped-def]
    """Σ z_a(i)·z_b(i + shift) over i < pairs: z_a the z₀ of counter (i, 0, 0, 0) under key ka, z_b
    that of (i + shift, step_b, purpose_b << 24, 0) under kb."""
    acc = 0.0
    for i in range(pairs):
        za, _ = P.normals2(ka[0], ka[1], i, 0, 0, 0)
        zb, _ = P.normals2(kb[0], kb[1], i + shift, step_b, purpose_b, 0)
        acc += za * zb
    return acc


def _anderson_darling(hist: np.ndarray) -> float:
    """A² = n ∫ (F_n(u) − u)² / (u(1 − u)) du, F_n linear within each bin of u = Φ(z)."""
    n = hist.sum()
    edges = np.linspace(0.0, 1.0, hist.size + 1)
    cdf = np.r_[0.0, np.cumsum(hist) / n]
    # the integral over each bin by Simpson's rule on its ends and midpoint (exact to ~1e-12 here)
    mid = 0.5 * (edges[:-1] + edges[1:])
    fmid = 0.5 * (cdf[:-1] + cdf[1:])

    def g(f: np.ndarray, u: np.ndarray) -> np.ndarray:
        with np.errstate(divide="ignore", invalid="ignore"):
            return np.where((u > 0) & (u < 1), (f - u) ** 2 / (u * (1 - u)), 0.0)

    h = 1.0 / hist.size
    integral = np.sum(h / 6 * (g(cdf[:-1], edges[:-1]) + 4 * g(fmid, mid) + g(cdf[1:], edges[1:])))
    return float(n * integral)


@pytest.fixture(scope="module")
def counted() -> tuple[np.ndarray, np.ndarray, np.ndarray, float, float, int]:
    pairs = 50_000_000  # 1e8 normals
    key = _streams.philox_keys(2026, np.array([0]), (1, 0))[0]
    s, hist, tails, lag, within = _count(int(key[0]), int(key[1]), pairs, _BINS)
    return s, hist, tails, lag, within, pairs


def test_moments_over_1e8_normals(counted) -> None:  # type: ignore[no-untyped-def]
    s, _, _, _, _, pairs = counted
    n = 2 * pairs
    m = s / n
    # each raw moment against its value (0, 1, 0, 3) in units of its standard error
    # (the variances of z, z², z³, z⁴ are 1, 2, 15, 96)
    z = [(m[0] - 0) / math.sqrt(1 / n), (m[1] - 1) / math.sqrt(2 / n), (m[2] - 0) / math.sqrt(15 / n)]
    z.append((m[3] - 3) / math.sqrt(96 / n))
    assert max(abs(v) for v in z) < 4.4, z  # two-sided p ≈ 1e-5 each


def test_kolmogorov_smirnov_and_anderson_darling_over_1e8_normals(counted) -> None:  # type: ignore[no-untyped-def]
    _, hist, _, _, _, pairs = counted
    n = 2 * pairs
    cdf = np.cumsum(hist) / n
    edges = np.arange(1, hist.size + 1) / hist.size
    ks = float(np.max(np.abs(cdf - edges)))  # at the bins' edges: within max(hist)/n of the exact sup
    assert hist.max() / n < 2e-6
    # Kolmogorov's distribution: P(√n·D > 1.95) ≈ 0.001
    assert math.sqrt(n) * ks < 1.95, math.sqrt(n) * ks
    # Anderson–Darling: P(A² > 6.0) ≈ 0.0008 (Marsaglia & Marsaglia 2004)
    ad = _anderson_darling(hist)
    assert ad < 6.0, ad


def test_tails_to_six_sigma(counted) -> None:  # type: ignore[no-untyped-def]
    """|z| > k for k = 1 … 6 over the first 1e8 and 3 … 6 over another 4e8: each count against
    n·2Φ(−k) (Poisson, two-sided p ≥ 1e-5; beyond 6σ, where 0.79 are expected in 4e8, at most 7)."""
    _, _, tails, _, _, pairs = counted
    n = 2 * pairs
    key = _streams.philox_keys(2026, np.array([1]), (1, 0))[0]
    more = 200_000_000
    big = _tails(int(key[0]), int(key[1]), more)
    for k, count, total in [*((k, tails[k], n) for k in range(1, 6)), *((k, big[k - 3], 2 * more) for k in (3, 4, 5))]:
        expect = total * math.erfc(k / math.sqrt(2))
        assert abs(count - expect) < 4.5 * math.sqrt(expect), (k, count, expect)
    assert big[3] <= 7 and tails[6] <= 5, (big[3], tails[6])
    # there are draws beyond 6σ at all over enough of them: the tail is not cut off
    assert big[2] > 0


def test_no_correlation_between_neighbouring_streams(counted) -> None:  # type: ignore[no-untyped-def]
    """Correlations of z along the counter (particle i, i + 1), within a call (z₀, z₁), between
    neighbouring steps, neighbouring purposes and neighbouring trials' keys: each within 4.4
    standard errors of 0 (1/√pairs)."""
    _, _, _, lag, within, pairs = counted
    bound = 4.4 / math.sqrt(pairs)
    assert abs(lag / (pairs - 1)) < bound and abs(within / pairs) < bound
    keys = _streams.philox_keys(2026, np.array([0, 1]), (1, 0))
    m = 10_000_000
    b = 4.4 / math.sqrt(m)
    k0 = (int(keys[0, 0]), int(keys[0, 1]))
    k1 = (int(keys[1, 0]), int(keys[1, 1]))
    for kb, step, purpose, shift in ((k0, 1, 0, 0), (k0, 0, 1, 0), (k1, 0, 0, 0), (k0, 0, 0, 1)):
        c = _cross(k0, kb, m, step, purpose, shift) / m
        assert abs(c) < b, (step, purpose, shift, c)


@numba.njit(nogil=True, cache=False)
def _draw(k0, k1, step, lo, count, n_noise, width):  # type: ignore[no-untyped-def]
    nbuf = np.full((2, width), np.nan)
    P.draw_normals(k0, k1, step, lo, count, nbuf, n_noise)
    return nbuf


@pytest.mark.parametrize("width", [301, 512])
@pytest.mark.parametrize("n_noise", [1, 2])
def test_a_blocks_proposal_normals_are_those_of_its_particles_counters(n_noise: int, width: int) -> None:
    """Two normals per particle: both of counter (i, step, NOISE, 0); one: counter i // 2's z₀ for
    an even i, z₁ for an odd one — whatever block (even lo) and count (odd too) the particle is in,
    in a buffer as wide as the count or wider (the loops then run on to whole vectors: the extra
    normals are the next counters', up to a multiple of 8 Philox calls and no further)."""
    key = (0xDEADBEEF, 0x01234567)
    lo, count, step = 1024, 301, 9
    full = _draw(key[0], key[1], step, lo, count, n_noise, width)
    filled = 304 if width > count else count  # 301 particles: 38 (two normals) or 19 (one) vectors of 8 calls
    assert not np.isnan(full[0, :filled]).any() and np.isnan(full[0, filled:]).all()
    got = full[:, :filled]  # the padding too: the next particles' normals
    i = np.arange(lo, lo + filled, dtype=np.uint64)
    if n_noise == 2:
        z0, z1 = reference_normals(key, i, step, 0, 0)
        np.testing.assert_allclose(got[0], z0, rtol=0, atol=NORMAL_BOUND * 9)
        np.testing.assert_allclose(got[1], z1, rtol=0, atol=NORMAL_BOUND * 9)
    else:
        z0, z1 = reference_normals(key, i // np.uint64(2), step, 0, 0)
        want = np.where(i % np.uint64(2) == 0, z0, z1)
        np.testing.assert_allclose(got[0], want, rtol=0, atol=NORMAL_BOUND * 9)
        assert np.isnan(full[1]).all()  # the second row is not written
