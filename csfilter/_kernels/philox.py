"""The kernels' random numbers: Philox4x32-10 (Random123) as a pure function of a counter, and a
branch-free Box–Muller normal, both inlined so that a loop of draws vectorises.

Every draw of the filter is ``philox(counter, key)``: the key (two 32-bit words) is the trial's and
the filter's (:func:`csfilter._streams.philox_key`: from the seed, the trial and the (filter, model)
pair), the counter (four 32-bit words) is (particle or index i, step, purpose << 24 | sub, 0). So a
draw is a pure function of (seed, trial, filter, purpose, step, index): no state is carried from
draw to draw, and a result cannot depend on how the particles are split into chunks, how the
trials are batched, or how many threads run them.

One Philox call gives 128 bits: two uniforms of 53 bits on (0, 1] and [0, 1), and from them two
normals (Box–Muller: r = √(−2 ln u₁), z₀ = r·cos 2πu₂, z₁ = r·sin 2πu₂). ``ln``, ``cos`` and
``sin`` are fdlibm's polynomials with the argument reduced by bit arithmetic, no branch and no
call, so the compiler vectorises them; ``sqrt`` is the hardware's. The normals are within a few
ulp of Box–Muller evaluated with numpy's ln/cos/sin on the same uniforms
(tests/engine/test_philox.py measures the bound), and |z| ≤ √(2·53·ln 2) = 8.57.
"""

from __future__ import annotations

import math

import numpy as np

from ..kernel_cache import kernel
from .fastmath import _bits_float, _float_bits
from .layout import OPTS

# Philox4x32's multipliers and Weyl constants (Random123, philox.h)
_M0 = np.uint64(0xD2511F53)
_M1 = np.uint64(0xCD9E8D57)
_W0 = np.uint64(0x9E3779B9)
_W1 = np.uint64(0xBB67AE85)
_MASK = np.uint64(0xFFFFFFFF)
_S32 = np.uint64(32)
ROUNDS = 10

# the purposes of the filter's draws (the counter's third word's top byte)
NOISE, RESAMPLE, MAP = 0, 1, 3  # as csfilter._streams' filter purposes


@kernel(**OPTS, inline="always")
def philox(c0, c1, c2, c3, k0, k1):  # type: ignore[no-untyped-def]
    """Philox4x32-10 of the counter (c0, c1, c2, c3) under the key (k0, k1): four 32-bit words,
    each held in a uint64 (inputs are taken modulo 2³²). Ten rounds, the key bumped by the Weyl
    constants before rounds 2 … 10, as Random123's philox4x32_R(10, ...)."""
    x0 = np.uint64(c0) & _MASK
    x1 = np.uint64(c1) & _MASK
    x2 = np.uint64(c2) & _MASK
    x3 = np.uint64(c3) & _MASK
    a = np.uint64(k0) & _MASK
    b = np.uint64(k1) & _MASK
    for r in range(ROUNDS):
        if r > 0:
            a = (a + _W0) & _MASK
            b = (b + _W1) & _MASK
        p0 = _M0 * x0
        p1 = _M1 * x2
        y0 = (p1 >> _S32) ^ x1 ^ a
        y2 = (p0 >> _S32) ^ x3 ^ b
        x1 = p1 & _MASK
        x3 = p0 & _MASK
        x0 = y0
        x2 = y2
    return x0, x1, x2, x3


_TWO53 = 1.0 / 9007199254740992.0  # 2⁻⁵³


@kernel(**OPTS, inline="always")
def _unit(hi, lo):  # type: ignore[no-untyped-def]
    """The 53 top bits of the 64-bit word hi·2³² + lo, as an integer k: k·2⁻⁵³ ∈ [0, 1)."""
    return float(((hi << _S32) | lo) >> np.uint64(11))


@kernel(**OPTS, inline="always")
def uniforms2(k0, k1, i, step, purpose, sub):  # type: ignore[no-untyped-def]
    """Two uniforms on [0, 1) of 53 bits each, from one Philox call at counter
    (i, step, purpose << 24 | sub, 0): words (0, 1) then (2, 3)."""
    x0, x1, x2, x3 = philox(i, step, (np.uint64(purpose) << np.uint64(24)) | np.uint64(sub), 0, k0, k1)
    return _unit(x0, x1) * _TWO53, _unit(x2, x3) * _TWO53


# ln: fdlibm's e_log.c, its branches replaced by bit arithmetic (the argument is normal and > 0)
_LN2_HI = 6.93147180369123816490e-01
_LN2_LO = 1.90821492927058770002e-10
_LG = (
    6.666666666666735130e-01,
    3.999999999940941908e-01,
    2.857142874366239149e-01,
    2.222219843214978396e-01,
    1.818357216161805012e-01,
    1.531383769920937332e-01,
    1.479819860511658591e-01,
)
_SQRT_HALF_BITS = 0x3FE6A09E667F3BCD  # √½: the mantissa is taken in [√½, √2)


@kernel(**OPTS, inline="always")
def _log_normal(x):  # type: ignore[no-untyped-def]
    """ln x for a normal float64 x > 0, without a branch or a call (fdlibm's e_log.c: x = 2^k·m,
    m ∈ [√½, √2), ln m = 2s + s·R(s²) with s = (m − 1)/(m + 1); within 1 ulp)."""
    bits = _float_bits(x)
    # shift the exponent so that the mantissa lands in [√½, √2)
    k = (bits - _SQRT_HALF_BITS) >> 52  # arithmetic shift: floor(log2(x / √½))
    mbits = bits - (k << 52)
    m = _bits_float(mbits)
    f = m - 1.0
    s = f / (2.0 + f)
    z = s * s
    w = z * z
    t1 = w * (_LG[1] + w * (_LG[3] + w * _LG[5]))
    t2 = z * (_LG[0] + w * (_LG[2] + w * (_LG[4] + w * _LG[6])))
    r = t2 + t1
    hfsq = 0.5 * f * f
    dk = float(k)
    return dk * _LN2_HI - ((hfsq - (s * (hfsq + r) + dk * _LN2_LO)) - f)


# sin and cos on [−π/4, π/4]: fdlibm's k_sin.c and k_cos.c (the tail term y = 0)
_S = (
    -1.66666666666666324348e-01,
    8.33333333332248946124e-03,
    -1.98412698298579493134e-04,
    2.75573137070700676789e-06,
    -2.50507602534068634195e-08,
    1.58969099521155010221e-10,
)
_C = (
    4.16666666666666019037e-02,
    -1.38888888888741095749e-03,
    2.48015872894767294178e-05,
    -2.75573143513906633035e-07,
    2.08757232129817482790e-09,
    -1.13596475577881948265e-11,
)
_HALF_PI = 1.5707963267948966


@kernel(**OPTS, inline="always")
def _sincos_turn(u):  # type: ignore[no-untyped-def]
    """(sin 2πu, cos 2πu) for u ∈ [0, 1), without a branch or a call: 4u = q + f with q the
    nearest integer (exact: u has 53 bits), θ = f·π/2 ∈ [−π/4, π/4], fdlibm's kernels for sin θ
    and cos θ, then the quadrant q mod 4 as swaps and signs (selects, which vectorise)."""
    t = 4.0 * u
    q = math.floor(t + 0.5)
    th = (t - q) * _HALF_PI
    z = th * th
    sr = _S[1] + z * (_S[2] + z * (_S[3] + z * (_S[4] + z * _S[5])))
    s = th + th * z * (_S[0] + z * sr)
    cr = z * (_C[0] + z * (_C[1] + z * (_C[2] + z * (_C[3] + z * (_C[4] + z * _C[5])))))
    hz = 0.5 * z
    w = 1.0 - hz
    c = w + (((1.0 - w) - hz) + z * cr)
    qi = int(q) & 3
    sn = c if qi & 1 else s
    cs = s if qi & 1 else c
    sn = -sn if qi >= 2 else sn
    cs = -cs if (qi == 1 or qi == 2) else cs
    return sn, cs


@kernel(**OPTS, inline="always")
def normals2(k0, k1, i, step, purpose, sub):  # type: ignore[no-untyped-def]
    """Two independent standard normals from one Philox call at counter
    (i, step, purpose << 24 | sub, 0): Box–Muller on the uniforms 1 − u₀ ∈ (0, 1] and u₁."""
    u0, u1 = uniforms2(k0, k1, i, step, purpose, sub)
    r = math.sqrt(-2.0 * _log_normal(1.0 - u0))
    sn, cs = _sincos_turn(u1)
    return r * cs, r * sn


@kernel(**OPTS, inline="always")
def draw_normals(k0, k1, step, lo, count, nbuf, n_noise):  # type: ignore[no-untyped-def]
    """nbuf[:n_noise, j] ← the proposal normals of particle i = lo + j at ``step``, j < count
    (lo even). Two normals per particle: both of counter (i, step, NOISE << 24, 0). One: the
    two normals of counter (i // 2, step, NOISE << 24, 0) serve particles 2m and 2m + 1 (z₀ the
    even one's), so that no half of a Box–Muller pair is computed and thrown away. Each case is
    one loop storing into contiguous rows, so that it vectorises.

    The loops run to a multiple of _PAD Philox calls, as far as nbuf's width allows: the normals
    past ``count`` are those of the next particles' counters, never read, and the vector loop has
    no scalar remainder (at 150 particles, one normal: 3 scalar calls cost more than 5 more in
    the vector loop, 414 → 360 ns per block).

    Each iteration makes two calls, for a particle of the first half of the loop and one of the
    second: a call is a long chain of dependent operations (ten Philox rounds, then ln and √),
    and two independent chains side by side keep the vector units busy where one waits on
    latency. The same calls and stores: measured over 1e6 particles in blocks of 512 (CPU time,
    interleaved), one normal 1.74 → 1.36 ms (0.78×), two normals 0.89×; a block of 150
    particles, one normal, 413 → 384 ns. (Written with the split at a multiple of _PAD instead of
    the half, numba's loop did not vectorise: 6.5× slower.)"""
    width = nbuf.shape[1]
    if n_noise >= 2:
        calls = min(_padded(count), width)
        q = calls // 2
        for j in range(q):  # two calls an iteration, a half apart (see above)
            z0, z1 = normals2(k0, k1, lo + j, step, NOISE, 0)
            y0, y1 = normals2(k0, k1, lo + q + j, step, NOISE, 0)
            nbuf[0, j] = z0
            nbuf[1, j] = z1
            nbuf[0, q + j] = y0
            nbuf[1, q + j] = y1
        for j in range(2 * q, calls):  # an odd number of calls: the last
            z0, z1 = normals2(k0, k1, lo + j, step, NOISE, 0)
            nbuf[0, j] = z0
            nbuf[1, j] = z1
    elif n_noise == 1:
        half = min(_padded((count + 1) // 2), width // 2)
        base = lo // 2
        q = half // 2
        for m in range(q):
            z0, z1 = normals2(k0, k1, base + m, step, NOISE, 0)
            y0, y1 = normals2(k0, k1, base + q + m, step, NOISE, 0)
            nbuf[0, 2 * m] = z0
            nbuf[0, 2 * m + 1] = z1
            nbuf[0, 2 * (q + m)] = y0
            nbuf[0, 2 * (q + m) + 1] = y1
        for m in range(2 * q, half):
            z0, z1 = normals2(k0, k1, base + m, step, NOISE, 0)
            nbuf[0, 2 * m] = z0
            nbuf[0, 2 * m + 1] = z1
        if 2 * half < count:  # an odd count that fills nbuf's width
            z0, _ = normals2(k0, k1, base + half, step, NOISE, 0)
            nbuf[0, count - 1] = z0


# Philox calls per vector of the draw loops (8 float64 lanes: AVX-512; two AVX2 iterations)
_PAD = 8


@kernel(**OPTS, inline="always")
def _padded(calls):  # type: ignore[no-untyped-def]
    """``calls`` rounded up to a multiple of _PAD."""
    return ((calls + _PAD - 1) // _PAD) * _PAD


@kernel(**OPTS)
def fill_normals(k0, k1, step, purpose, sub, out):  # type: ignore[no-untyped-def]
    """out[2i], out[2i + 1] ← the two normals of counter (i, step, purpose << 24 | sub, 0) (tests,
    the bench's floor)."""
    for i in range(out.shape[0] // 2):
        z0, z1 = normals2(k0, k1, i, step, purpose, sub)
        out[2 * i] = z0
        out[2 * i + 1] = z1


@kernel(**OPTS)
def fill_uniforms(k0, k1, step, purpose, sub, out):  # type: ignore[no-untyped-def]
    """out[2i], out[2i + 1] ← the two uniforms of counter (i, step, purpose << 24 | sub, 0)."""
    for i in range(out.shape[0] // 2):
        a, b = uniforms2(k0, k1, i, step, purpose, sub)
        out[2 * i] = a
        out[2 * i + 1] = b


@kernel(**OPTS)
def philox_array(ctr, key, out):  # type: ignore[no-untyped-def]
    """out[i] ← Philox4x32-10 of ctr[i] (4 words) under key[i] (2 words) (the known-answer tests)."""
    for i in range(ctr.shape[0]):
        x0, x1, x2, x3 = philox(ctr[i, 0], ctr[i, 1], ctr[i, 2], ctr[i, 3], key[i, 0], key[i, 1])
        out[i, 0] = x0
        out[i, 1] = x1
        out[i, 2] = x2
        out[i, 3] = x3
