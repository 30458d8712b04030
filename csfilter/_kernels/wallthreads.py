"""The exact move of the touched walls on numba's threads: the same bits as one thread.

A resampling of a trial whose particles carry the wall's statistics (``map_touched_move``
"gibbs", :mod:`.wallstats`) redraws every pinned particle's wall from its conditional: about
470 ns per particle (the cells' masses: some fifteen Φ, log and exp), at 1e6 particles half a
second, serial while the step around it runs on both cores. Each particle reads and writes only
its own rows (and the record its source left for it), so blocks of slots can run side by side;
what must match the serial pass is which record each copy reads: the k-th dead slot the k-th
extra copy's, k counted in slot order. A prefix over the blocks gives each block the rank of
its first extra copy and of its first dead slot, as :func:`csfilter._kernels.drivers.
_copy_parallel` does for the copies themselves.
"""

from __future__ import annotations

import numpy as np
from numba import prange

from ..kernel_cache import kernel
from .layout import OPTS, MapPrior
from .wallmap import _map_range
from .wallstats import REC, SPAN, stats_after, stats_move, stats_move_range

# Slots per block of the parallel move (a scheduling choice: the bits are the serial pass's), and
# the trial size from which it runs on the threads (a parallel region costs microseconds, one
# block of the move a few milliseconds).
MOVE_BLOCK = 4_096
MOVE_PARALLEL = 2 * MOVE_BLOCK
# The same for the statistics' pass after every step: 1–5 ns a particle, so blocks of 16,384 and
# only from 65,536 particles (at 1e4 the pass costs about what a parallel region a step costs).
AFTER_BLOCK = 16_384
AFTER_PARALLEL = 4 * AFTER_BLOCK


# A parallel region rebuilds a bundle from its fields one level deep, and MapPrior's fields are
# tuples: the prior crosses the region as its fields (layout.MapPrior's order), unpacked outside it.
# fmt: off
@kernel(**OPTS, _nrt=True)
def _move_task(tr, lo, hi, copies, k, rec, wmap, ps, key, params, counts,  # type: ignore[no-untyped-def]
               estimated, contact_only, logit, uniform, mean, std, lo_, hi_, core_lo, core_hi,
               move, shrinkage, kernel_scale, walk_std, phase, jump_std, jump_clear):
    """:func:`csfilter._kernels.wallstats.stats_move_range` over one block, with scratch of its
    own, the prior rebuilt from its fields. A call of its own: what a parallel region's body may
    call (see :mod:`.layout`)."""
    prior = MapPrior(estimated, contact_only, logit, uniform, mean, std, lo_, hi_, core_lo, core_hi,
                     move, shrinkage, kernel_scale, walk_std, phase, jump_std, jump_clear)
    buf = np.empty(SPAN)
    stats_move_range(tr, lo, hi, copies, k, rec, wmap, ps, key, params, prior, counts, buf)


@kernel(**OPTS, parallel=True, _nrt=True)
def _stats_move_blocks(tr, wmap, ps, key, params, prior, counts):  # type: ignore[no-untyped-def]
    """Both passes of :func:`csfilter._kernels.wallstats.stats_move` over blocks of MOVE_BLOCK
    slots on numba's threads: per block, the extra copies its sources give and its dead slots,
    then their prefixes (each block's first ranks), then the sources' pass and, once every
    record is written, the dead slots' pass."""
    (estimated, contact_only, logit, uniform, mean, std, lo_, hi_, core_lo, core_hi,
     move, shrinkage, kernel_scale, walk_std, phase, jump_std, jump_clear) = prior
    n = counts.shape[0]
    nb = (n + MOVE_BLOCK - 1) // MOVE_BLOCK
    extra = np.zeros(nb + 1, np.int64)  # per block, then the prefix: the ranks of its first ones
    dead = np.zeros(nb + 1, np.int64)
    for b in prange(nb):
        e = 0
        d = 0
        for i in range(b * MOVE_BLOCK, min(n, (b + 1) * MOVE_BLOCK)):
            c = counts[i]
            e += max(c - 1, 0)
            d += c == 0
        extra[b + 1] = e
        dead[b + 1] = d
    for b in range(nb):
        extra[b + 1] += extra[b]
        dead[b + 1] += dead[b]
    rec = np.empty((dead[nb], REC))
    for b in prange(nb):
        lo = b * MOVE_BLOCK
        _move_task(tr, lo, min(n, lo + MOVE_BLOCK), False, extra[b], rec, wmap, ps, key, params, counts,
                   estimated, contact_only, logit, uniform, mean, std, lo_, hi_, core_lo, core_hi,
                   move, shrinkage, kernel_scale, walk_std, phase, jump_std, jump_clear)
    for b in prange(nb):
        lo = b * MOVE_BLOCK
        _move_task(tr, lo, min(n, lo + MOVE_BLOCK), True, dead[b], rec, wmap, ps, key, params, counts,
                   estimated, contact_only, logit, uniform, mean, std, lo_, hi_, core_lo, core_hi,
                   move, shrinkage, kernel_scale, walk_std, phase, jump_std, jump_clear)
# fmt: on


@kernel(**OPTS, _nrt=True)
def stats_move_parallel(tr, wmap, ps, key, params, prior, counts, qlo, qhi):  # type: ignore[no-untyped-def]
    """:func:`csfilter._kernels.wallstats.stats_move` on numba's threads (the same bits), then
    the range of each map parameter, qlo, qhi."""
    _stats_move_blocks(tr, wmap, ps, key, params, prior, counts)
    _map_range(tr, wmap, prior, qlo, qhi)


@kernel(**OPTS, inline="always")
def wall_stats_move(tr, wmap, ps, key, params, prior, counts, qlo, qhi, buf, par):  # type: ignore[no-untyped-def]
    """:func:`csfilter._kernels.wallstats.stats_move`, on numba's threads if ``par`` and the
    trial is large (the same bits)."""
    if par and ps.x.shape[1] >= MOVE_PARALLEL:
        stats_move_parallel(tr, wmap, ps, key, params, prior, counts, qlo, qhi)
    else:
        stats_move(tr, wmap, ps, key, params, prior, counts, qlo, qhi, buf)


@kernel(**OPTS, parallel=True)
def _stats_after_blocks(tr, o, k0, k1, stp, params, ps, wmap):  # type: ignore[no-untyped-def]
    """:func:`csfilter._kernels.wallstats.stats_after` over blocks of AFTER_BLOCK particles on
    numba's threads."""
    n = ps.x.shape[1]
    for b in prange((n + AFTER_BLOCK - 1) // AFTER_BLOCK):
        lo = b * AFTER_BLOCK
        stats_after(tr, lo, min(n, lo + AFTER_BLOCK), o, k0, k1, stp, params, ps, wmap)


@kernel(**OPTS, inline="always")
def wall_stats_after(tr, o, k0, k1, stp, params, ps, wmap, par):  # type: ignore[no-untyped-def]
    """:func:`csfilter._kernels.wallstats.stats_after` over the whole trial, on numba's threads if
    ``par`` and the trial is large (the same bits)."""
    n = ps.x.shape[1]
    if par and n >= AFTER_PARALLEL:
        _stats_after_blocks(tr, o, k0, k1, stp, params, ps, wmap)
    else:
        stats_after(tr, 0, n, o, k0, k1, stp, params, ps, wmap)
