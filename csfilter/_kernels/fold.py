"""Weighted sums of a step, folded block → trial without a second pass over the particles.

Each step does one pass: blocks of BLOCK particles are drawn, moved, weighted and summed while
they sit in the L1 cache (:mod:`csfilter._kernels.step`); each block keeps its weighted sums
relative to log-weight 0 (or, if they underflow, to its own maximum) and its weighted mean and
sum of squared deviations of position. The blocks are then combined in block order
(:func:`_combine`: log-sum-exp and Chan's formula). Neither a block's arithmetic nor the order
of the combination depends on which chunk or thread ran the block.
"""

from __future__ import annotations

import math

import numpy as np
from numba import prange

from ..kernel_cache import kernel
from .fastmath import _exp
from .layout import BLOCK, C_ALIVE, C_M2, C_MX, C_SC, C_SU, C_SV, C_SW, C_SW2, C_TOP, CHUNK, OPTS, Sums

# A block summed relative to log-weight 0 whose Σw falls below this is summed again relative to
# its largest log-weight (so that Σw² cannot underflow: Σw² ≥ (Σw)²/BLOCK stays a normal float64).
_SW_SAFE = 1e-140


@kernel(**OPTS, inline="always")
def _no_sums():  # type: ignore[no-untyped-def]
    """The sums over no particle."""
    return Sums(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)


@kernel(**OPTS, inline="always")
def _first_max(logw, tr, lo, hi, top):  # type: ignore[no-untyped-def]
    """max(top, logw[tr, lo:hi]) scanning in order (the first of equal values wins)."""
    for i in range(np.uint64(lo), np.uint64(hi)):
        if logw[tr, i] > top:
            top = logw[tr, i]
    return top


@kernel(**OPTS, inline="always")
def _block_weights(logw, tr, lo, hi, top, scale, w, off):  # type: ignore[no-untyped-def]
    """w[i − off] = exp(logw[tr, i] − top)·scale for lo ≤ i < hi (vectorised)."""
    uoff = np.uint64(off)
    for i in range(np.uint64(lo), np.uint64(hi)):
        w[i - uoff] = _exp(logw[tr, i] - top) * scale


@kernel(**OPTS, inline="always")
def _block_sums(tr, lo, hi, w, ps, force_state):  # type: ignore[no-untyped-def]
    """(Σw, Σw², Σw·x, Σw·v, Σw·u (FSPF; else 0), Σw·contact) over particles lo … hi−1 of
    ``ps`` (Particles), whose weights are w[0 … hi−lo−1], each summed in particle order."""
    x = ps.x
    v = ps.v
    u = ps.u
    contact = ps.contact
    sw = 0.0
    sw2 = 0.0
    sx = 0.0
    sv = 0.0
    su = 0.0
    sc = 0.0
    uoff = np.uint64(lo)
    if force_state:
        for i in range(np.uint64(lo), np.uint64(hi)):
            su += w[i - uoff] * u[tr, i]
    for i in range(np.uint64(lo), np.uint64(hi)):
        wi = w[i - uoff]
        sw += wi
        sw2 += wi * wi
        sx += wi * x[tr, i]
        sv += wi * v[tr, i]
        sc += wi if contact[tr, i] else 0.0
    return sw, sw2, sx, sv, su, sc


@kernel(**OPTS, inline="always")
def _block_m2(tr, lo, hi, w, x, mean):  # type: ignore[no-untyped-def]
    """Σw·(x − mean)² over particles lo … hi−1 (weights w[0 …]), in particle order."""
    s = 0.0
    uoff = np.uint64(lo)
    for i in range(np.uint64(lo), np.uint64(hi)):
        d = x[tr, i] - mean
        s += w[i - uoff] * d * d
    return s


@kernel(**OPTS, inline="always")
def _fold(tr, lo, hi, ref, ps, wblk, force_state, acc):  # type: ignore[no-untyped-def]
    """``acc`` (Sums) with particles lo … hi−1 (one block) folded in, with weights
    w = exp(lw − ref) (vectorised ``_exp``, into wblk): the block's sums, its weighted mean and
    squared deviations from it (computed while the block is in cache), merged with Chan's
    formula: for weights W, W_b, means μ, μ_b and δ = μ_b − μ, μ ← μ + δ·W_b/(W + W_b) and
    M2 ← M2 + M2_b + δ²·W·W_b/(W + W_b). A block whose weights are all 0 adds nothing."""
    _block_weights(ps.log_weights, tr, lo, hi, ref, 1.0, wblk, lo)
    bw, bw2, bx, bv, bu, bc = _block_sums(tr, lo, hi, wblk, ps, force_state)
    if not bw > 0.0:
        return acc
    bmean = bx / bw
    bm2 = _block_m2(tr, lo, hi, wblk, ps.x, bmean)
    return _merge(acc, bw, bw2, bmean, bm2, bv, bu, bc)


@kernel(**OPTS, inline="always")
def _merge(acc, bw, bw2, bmean, bm2, bv, bu, bc):  # type: ignore[no-untyped-def]
    """``acc`` (Sums) with a block's sums merged in (Σw = bw > 0, its weighted mean ``bmean``
    and squared deviations ``bm2``): Chan's formula, as :func:`_fold` states it."""
    tot = acc.sw + bw
    d = bmean - acc.mean_x
    f = bw / tot
    return Sums(
        tot, acc.sw2 + bw2, acc.mean_x + d * f, acc.m2 + bm2 + d * d * acc.sw * f, acc.sv + bv, acc.su + bu, acc.sc + bc
    )


@kernel(**OPTS, inline="always")
def _block_sums_m2(tr, lo, hi, w, ps, force_state, plo, phi, pw, pmean):  # type: ignore[no-untyped-def]
    """:func:`_block_sums` of particles lo … hi−1 (weights w[0 …]) and, in the same loop,
    :func:`_block_m2` of the block before, particles plo … phi−1 (weights pw[0 …], mean
    ``pmean``; none if phi = plo): (Σw, Σw², Σw·x, Σw·v, Σw·u, Σw·contact, Σpw·(x − pmean)²).

    Each sum is a chain of dependent additions in particle order (so that its bits do not depend
    on the blocking); run one after the other, a block's sums and its squared deviations wait on
    the adder's latency twice per particle, side by side once. The same operations in the same
    order as the two functions."""
    x = ps.x
    v = ps.v
    u = ps.u
    contact = ps.contact
    sw = 0.0
    sw2 = 0.0
    sx = 0.0
    sv = 0.0
    su = 0.0
    sc = 0.0
    m2 = 0.0
    ulo = np.uint64(lo)
    uplo = np.uint64(plo)
    nc = np.uint64(hi - lo)
    npv = np.uint64(phi - plo)
    both = min(nc, npv)
    if force_state:
        for t in range(nc):
            su += w[t] * u[tr, ulo + t]
    for t in range(both):
        wi = w[t]
        sw += wi
        sw2 += wi * wi
        sx += wi * x[tr, ulo + t]
        sv += wi * v[tr, ulo + t]
        sc += wi if contact[tr, ulo + t] else 0.0
        d = x[tr, uplo + t] - pmean
        m2 += pw[t] * d * d
    for t in range(both, nc):
        wi = w[t]
        sw += wi
        sw2 += wi * wi
        sx += wi * x[tr, ulo + t]
        sv += wi * v[tr, ulo + t]
        sc += wi if contact[tr, ulo + t] else 0.0
    for t in range(both, npv):
        d = x[tr, uplo + t] - pmean
        m2 += pw[t] * d * d
    return sw, sw2, sx, sv, su, sc, m2


@kernel(**OPTS, inline="always")
def _store(cstat, c, top, acc, alive):  # type: ignore[no-untyped-def]
    """cstat[c] ← chunk c's sums ``acc`` relative to log-weight ``top`` and its count of live particles."""
    cstat[c, C_TOP] = top
    cstat[c, C_SW] = acc.sw
    cstat[c, C_SW2] = acc.sw2
    cstat[c, C_MX] = acc.mean_x
    cstat[c, C_M2] = acc.m2
    cstat[c, C_SV] = acc.sv
    cstat[c, C_SU] = acc.su
    cstat[c, C_SC] = acc.sc
    cstat[c, C_ALIVE] = alive


@kernel(**OPTS, _nrt=False)
def _chunk_stats(tr, c, lo, hi, ps, wblk, force_state, alive, cstat):  # type: ignore[no-untyped-def]
    """cstat[c] from the current log-weights of particles lo … hi−1 (a block), relative to their
    largest log-weight m (C_TOP = m; −inf if every particle is dead)."""
    m = _first_max(ps.log_weights, tr, lo, hi, -np.inf)
    acc = _no_sums()
    if m > -np.inf:
        for b0 in range(lo, hi, BLOCK):
            acc = _fold(tr, b0, min(hi, b0 + BLOCK), m, ps, wblk, force_state, acc)
    _store(cstat, c, m, acc, alive)


@kernel(**OPTS, inline="always")
def _combine(cstat, n_chunks):  # type: ignore[no-untyped-def]
    """The trial's sums from its blocks' (rows 0 … n_chunks − 1 of cstat), in block order:
    (top, Sums, alive) with w = exp(lw − top), top the largest log-weight. Each block's sums are
    rescaled by exp(m_b − top) and merged with Chan's formula (as :func:`_fold`)."""
    top = -np.inf
    for c in range(n_chunks):
        if cstat[c, C_TOP] > top:
            top = cstat[c, C_TOP]
    sw = 0.0
    sw2 = 0.0
    mx = 0.0
    m2 = 0.0
    sv = 0.0
    su = 0.0
    sc = 0.0
    alive = 0
    for c in range(n_chunks):
        alive += int(cstat[c, C_ALIVE])
        mc = cstat[c, C_TOP]
        if not mc > -np.inf:
            continue
        e = math.exp(mc - top)
        cw = cstat[c, C_SW] * e
        if not cw > 0.0:
            continue
        tot = sw + cw
        d = cstat[c, C_MX] - mx
        f = cw / tot
        mx += d * f
        m2 += cstat[c, C_M2] * e + d * d * sw * f
        sw = tot
        sw2 += cstat[c, C_SW2] * e * e
        sv += cstat[c, C_SV] * e
        su += cstat[c, C_SU] * e
        sc += cstat[c, C_SC] * e
    return top, Sums(sw, sw2, mx, m2, sv, su, sc), alive


@kernel(**OPTS, parallel=True, _nrt=True)
def _weights_parallel(tr, logw, top, scale, wbuf):  # type: ignore[no-untyped-def]
    """wbuf[i] = exp(logw[tr, i] − top)·scale, the chunks on numba's threads (plain arrays: a
    parallel region must not write through a bundle's field)."""
    n = wbuf.shape[0]
    for c in prange((n + CHUNK - 1) // CHUNK):
        _block_weights(logw, tr, c * CHUNK, min(n, (c + 1) * CHUNK), top, scale, wbuf, 0)


@kernel(**OPTS)
def _weights(tr, logw, top, scale, wbuf, par):  # type: ignore[no-untyped-def]
    """wbuf[i] = exp(logw[tr, i] − top)·scale for the whole trial."""
    if par:
        _weights_parallel(tr, logw, top, scale, wbuf)
    else:
        _block_weights(logw, tr, 0, wbuf.shape[0], top, scale, wbuf, 0)
