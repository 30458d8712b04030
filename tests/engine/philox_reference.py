"""An independent Philox and Box–Muller in numpy and Python integers, written from the published
algorithm (Salmon et al., "Parallel random numbers: as easy as 1, 2, 3", SC 2011; Random123's
philox.h), for the tests of the kernels' random numbers (csfilter._kernels.philox).

:func:`philox_words` is the generic PhiloxNxW-R on Python integers (any word width): at W = 64 it
is numpy's ``np.random.Philox`` (4x64-10), which the tests check, and at W = 32 the kernels'
4x32-10, checked against Random123's known answers. :func:`philox4x32` is the same at W = 32,
vectorised over numpy arrays; :func:`reference_normals` Box–Muller on it with numpy's log, cos and
sin.
"""

from __future__ import annotations

import numpy as np

# Random123's constants: multipliers and Weyl increments, by word width
MULTIPLIERS = {32: (0xD2511F53, 0xCD9E8D57), 64: (0xD2E7470EE14C6C93, 0xCA5A826395121157)}
WEYL = {32: (0x9E3779B9, 0xBB67AE85), 64: (0x9E3779B97F4A7C15, 0xBB67AE8584CAA73B)}


def philox_words(ctr: tuple[int, int, int, int], key: tuple[int, int], width: int, rounds: int = 10) -> tuple[int, ...]:
    """Philox4xW-R of ``ctr`` under ``key`` (Python integers, W = ``width`` bits)."""
    mask = (1 << width) - 1
    m0, m1 = MULTIPLIERS[width]
    w0, w1 = WEYL[width]
    x0, x1, x2, x3 = (c & mask for c in ctr)
    k0, k1 = (k & mask for k in key)
    for r in range(rounds):
        if r:
            k0, k1 = (k0 + w0) & mask, (k1 + w1) & mask
        p0, p1 = m0 * x0, m1 * x2
        x0, x1, x2, x3 = (p1 >> width) ^ x1 ^ k0, p1 & mask, (p0 >> width) ^ x3 ^ k1, p0 & mask
    return x0, x1, x2, x3


def philox4x32(c0, c1, c2, c3, k0, k1):  # type: ignore[no-untyped-def]
    """Philox4x32-10 over numpy arrays of counters and keys (uint64 arrays holding 32-bit words)."""
    mask = np.uint64(0xFFFFFFFF)
    m0, m1 = (np.uint64(m) for m in MULTIPLIERS[32])
    w0, w1 = (np.uint64(w) for w in WEYL[32])
    x = [np.asarray(c, np.uint64) & mask for c in (c0, c1, c2, c3)]
    a, b = np.asarray(k0, np.uint64) & mask, np.asarray(k1, np.uint64) & mask
    x0, x1, x2, x3 = np.broadcast_arrays(*x)
    for r in range(10):
        if r:
            a, b = (a + w0) & mask, (b + w1) & mask
        p0, p1 = m0 * x0, m1 * x2
        x0, x1, x2, x3 = (p1 >> np.uint64(32)) ^ x1 ^ a, p1 & mask, (p0 >> np.uint64(32)) ^ x3 ^ b, p0 & mask
    return x0, x1, x2, x3


def reference_uniforms(key, i, step, purpose, sub):  # type: ignore[no-untyped-def]
    """The two 53-bit uniforms of counter (i, step, purpose << 24 | sub, 0): words (0, 1), (2, 3)."""
    c2 = (np.uint64(purpose) << np.uint64(24)) | np.uint64(sub)
    x0, x1, x2, x3 = philox4x32(i, step, c2, 0, key[0], key[1])
    s32, s11 = np.uint64(32), np.uint64(11)
    u0 = (((x0 << s32) | x1) >> s11).astype(np.float64) * 2.0**-53
    u1 = (((x2 << s32) | x3) >> s11).astype(np.float64) * 2.0**-53
    return u0, u1


def reference_normals(key, i, step, purpose, sub):  # type: ignore[no-untyped-def]
    """Box–Muller of those uniforms with numpy's log, cos and sin: r·cos 2πu₁, r·sin 2πu₁ with
    r = √(−2 ln(1 − u₀))."""
    u0, u1 = reference_uniforms(key, i, step, purpose, sub)
    r = np.sqrt(-2.0 * np.log1p(-u0))
    return r * np.cos(2.0 * np.pi * u1), r * np.sin(2.0 * np.pi * u1)
