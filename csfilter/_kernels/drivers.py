"""The filter's step loop over a block of steps and a range of trials (:func:`pf_block`), read as
its stages, and the working arrays it needs (:func:`scratch`).

One step of a trial (:func:`_trial_block`):

0. with a moving map, the walls' random walk (:func:`csfilter._kernels.wallmap._map_walk`) or
   their jump at a new contact phase (:func:`csfilter._kernels.wallmap._map_phase`);
1. propose and weigh (:func:`_propose_and_weigh`): every chunk draws its normals, moves and
   weighs its particles and folds their sums (:mod:`.step`, :mod:`.fold`);
2. combine the chunks' sums (:func:`csfilter._kernels.fold._combine`), restarting uniform
   weights if every weight vanished (:func:`_reset_weights`);
3. record the step's outputs (:func:`_record`) and form the weights a resampling, a snapshot
   or the map's posterior reads (:func:`_posterior`);
4. if the ESS is low, resample (:func:`_resample`) and move the map
   (:func:`csfilter._kernels.wallmap._map_move`).

Log-weights are normalised lazily: the shift log Σw of step s is subtracted when step s+1 reads
the log-weight (``(lw − shift) + inc``, the very operations an eager pass would do), and at the
end of a block; normalised weights are only formed when a step resamples or is snapshotted, or
the map's posterior needs them. Resampling stays per trial (one stream of uniforms per trial,
drawn only when the trial resamples); a large trial's copies run on numba's threads with the
step's chunks (:func:`_copy_parallel`), the same copies as the serial pass.
"""

from __future__ import annotations

import functools
import math
from typing import Any

import numpy as np
from numba import prange

from ..kernel_cache import generated_kernel, kernel
from ..resampling import _counts
from .fold import _chunk_stats, _combine, _weights
from .layout import (
    ANCHOR,
    BLOCK,
    C_TOP,
    CHUNK,
    COPY_WINDOW,
    MOVE_NAIVE,
    N_BINS,
    N_CSTAT,
    N_MAP,
    OPTS,
    OUT_CONFIDENCE,
    OUT_ESS,
    OUT_LOG_EVIDENCE,
    OUT_LOST,
    OUT_MEAN_U,
    OUT_MEAN_V,
    OUT_MEAN_X,
    OUT_RESAMPLED,
    OUT_RESET,
    OUT_STD_X,
    OUT_UNIQUE,
    REACH,
    SNAP_FIELDS,
    MapPrior,
    MapScratch,
    MapState,
    Method,
    Particles,
    Scratch,
    StepParams,
    Steps,
    Streams,
    blocks,
    chunks,
)
from .philox import RESAMPLE, uniforms2
from .step import _chunk, _chunks_parallel, _chunks_serial
from .wallmap import _map_moments, _map_move, _map_phase, _map_range, _map_stats, _map_walk
from .wallstats import stats_copy
from .wallthreads import wall_stats_after, wall_stats_move

_SQRT_2PI = math.sqrt(2.0 * math.pi)
_SNAP_MAP = len(SNAP_FIELDS)  # the first map column of a snapshot


@kernel(**OPTS, inline="always")
def _propose_and_weigh(tr, shift, r, uk, o, k0, k1, stp, first, params, ps, wmap, method, scratch, par):  # type: ignore[no-untyped-def]
    """Step every chunk of trial tr (draw, move and weigh its particles, sum their blocks) at step
    ``stp`` under the trial's key (k0, k1) → scratch.chunk_stats; on numba's threads if ``par``.
    ``first``: chunk 0's scratch, looked up once per block (one chunk is the usual case). With the
    wall estimated and no statistics of the wall, every block's weights exp(lw − 0) are left in
    scratch.weights (:func:`_chunk`)."""
    n = ps.x.shape[1]
    cstat = scratch.chunk_stats
    nbuf = scratch.normals
    wout = scratch.weights
    if nbuf.shape[0] == 1:
        nb0, wb0 = first
        _chunk(tr, 0, n, shift, r, uk, o, k0, k1, stp, nb0, wb0, wout, params, ps, wmap, method, cstat)
    elif par:
        _chunks_parallel(
            tr, shift, r, uk, o, k0, k1, stp, nbuf, scratch.block_weights, wout, params, ps, wmap, method, cstat
        )
    else:
        _chunks_serial(
            tr, shift, r, uk, o, k0, k1, stp, nbuf, scratch.block_weights, wout, params, ps, wmap, method, cstat
        )


@kernel(**OPTS)
def _reset_weights(tr, ps, method, scratch):  # type: ignore[no-untyped-def]
    """Every weight of trial tr vanished (all −inf or NaN): keep the particles, restart uniform
    weights, and return their sums (top, Sums) as :func:`_combine` does."""
    n = ps.x.shape[1]
    n_blocks = (n + BLOCK - 1) // BLOCK
    for i in range(n):
        ps.log_weights[tr, i] = 0.0
    wblk = scratch.block_weights[0]
    for b in range(n_blocks):
        lo = b * BLOCK
        _chunk_stats(tr, b, lo, min(n, lo + BLOCK), ps, wblk, method.force_state, 0, scratch.chunk_stats)
    top, acc, _ = _combine(scratch.chunk_stats, n_blocks)
    return top, acc


@kernel(**OPTS, inline="always")
def _record(o_, r, uk, o, top, acc, ess, reset, alive, log_norm_o, log_norm_in, force_state, ft_contact):  # type: ignore[no-untyped-def]
    """The step's outputs from its sums ``acc`` (Sums, relative to log-weight ``top``): every
    field but ``resampled`` and ``unique`` (the resampling's), and the log evidence. The mean
    applied force: FSPF's force state (with ``ft_contact``, the known input ``uk`` plus its
    offset), else the reading (``ft_contact``: the known input)."""
    sw = acc.sw
    # the increments leave out the Gaussian densities' constants: add them back
    log_ev = top + math.log(sw) - (log_norm_o if o == o else 0.0) - log_norm_in if not reset else -np.inf
    o_[OUT_LOG_EVIDENCE] = log_ev
    o_[OUT_MEAN_X] = acc.mean_x
    o_[OUT_MEAN_V] = acc.sv / sw
    if ft_contact:
        o_[OUT_MEAN_U] = uk + acc.su / sw if force_state else uk
    else:
        o_[OUT_MEAN_U] = acc.su / sw if force_state else r
    o_[OUT_STD_X] = math.sqrt(acc.m2 / sw)
    o_[OUT_CONFIDENCE] = acc.sc / sw
    o_[OUT_ESS] = ess
    o_[OUT_RESET] = 1.0 if reset else 0.0
    o_[OUT_LOST] = 1.0 if alive == 0 else 0.0


@kernel(**OPTS, inline="always")
def _posterior(tr, top, sw, reset, normalised, par, params, ps, wmap, prior, method, scratch, mscratch, o_):  # type: ignore[no-untyped-def]
    """scratch.weights ← the step's weights exp(lw − top), divided by their sum ``sw`` if
    ``normalised`` (a resampling or a snapshot reads them). With the wall estimated, the map's
    posterior into o_ first, from the unnormalised weights.

    With the wall estimated (and no statistics of the wall) the step has left exp(lw − 0)·1 in
    scratch.weights, block by block (:func:`csfilter._kernels.step._chunk`): those are the
    weights, to the bit, when every block was summed relative to log-weight 0 (its C_TOP 0, so
    top = 0) and the weights were not reset;
    a block summed again relative to its own maximum (C_TOP ≠ 0) overwrote its slots, so then
    they are formed again here."""
    wbuf = scratch.weights
    if method.mapped:
        kept = not reset and wmap.stats.shape[1] == 0  # as _chunk keeps them
        cstat = scratch.chunk_stats
        for b in range((wbuf.shape[0] + BLOCK - 1) // BLOCK):
            kept &= cstat[b, C_TOP] == 0.0
        if not kept:
            _weights(tr, ps.log_weights, top, 1.0, wbuf, par)
        _map_stats(tr, wmap, wbuf, sw, params, prior, mscratch.hist, o_, mscratch.lo, mscratch.hi)
        if normalised:
            inv = 1.0 / sw
            for i in range(wbuf.shape[0]):
                wbuf[i] *= inv
    elif normalised:
        _weights(tr, ps.log_weights, top, 1.0 / sw, wbuf, par)


@kernel(**OPTS, inline="always")
def _snapshot(tr, s, ps, wmap, wbuf, snap, mapped):  # type: ignore[no-untyped-def]
    """snap[tr, s] ← the particles after step s (SNAP_FIELDS, then each one's map when mapped)."""
    theta = wmap.theta
    for i in range(ps.x.shape[1]):
        snap[tr, s, i, 0] = ps.x[tr, i]
        snap[tr, s, i, 1] = ps.v[tr, i]
        snap[tr, s, i, 2] = wbuf[i]
        snap[tr, s, i, 3] = 1.0 if ps.contact[tr, i] else 0.0
        if mapped:
            for j in range(N_MAP):
                snap[tr, s, i, _SNAP_MAP + j] = theta[j, tr, i]


# Particles per block of a resampling's copies when they run on numba's threads (a scheduling
# choice: the copies are the serial pass's, whatever the blocks), and the trial size from which
# they do (a parallel region costs microseconds; a resampling of 32,768 particles a few hundred).
COPY_BLOCK = 16_384
COPY_PARALLEL = 2 * COPY_BLOCK


@kernel(**OPTS, inline="always")
def _copy_range(tr, lo, hi, j, rem, counts, ps, wmap, estimated, phase, mapped, log_w, slots):  # type: ignore[no-untyped-def]
    """Slots lo … hi−1 of trial tr after a resampling: each dead one (count 0) takes the next
    extra copy in source order (``rem`` copies of source j are left; then those of the next
    particles, a particle of count c giving c − 1: the serial pass starts at j = −1, rem = 0),
    and every slot's log-weight becomes ``log_w``. Reads ``counts`` only. A source (count ≥ 1)
    is never a dead slot, so blocks of slots may run side by side (:func:`_copy_parallel`).
    ``estimated``: MapPrior.estimated; ``phase``: MapPrior.phase != 0.

    A window of slots at a time: its dead slots are listed (slots[0]) and as many sources
    (slots[1]), then copied; listing them costs no branch per slot or per source of one or two
    copies (whether a slot is dead is a coin toss, which a branch would mispredict)."""
    theta = wmap.theta
    phi = wmap.phi
    stats = wmap.stats
    logw = ps.log_weights
    dst = slots[0]
    src = slots[1]
    for w0 in range(lo, hi, dst.shape[0]):
        m = 0
        for i in range(w0, min(hi, w0 + dst.shape[0])):
            dst[m] = i
            m += counts[i] == 0
            logw[tr, i] = log_w
        q = 0
        while q < m:
            if rem > 0:  # a source of three copies or more
                src[q] = j
                q += 1
                rem -= 1
            else:
                j += 1
                e = counts[j] - 1
                src[q] = j
                q += e > 0
                rem = max(e - 1, 0)
        for t in range(m):
            i = dst[t]
            s = src[t]
            ps.x[tr, i] = ps.x[tr, s]
            ps.v[tr, i] = ps.v[tr, s]
            ps.u[tr, i] = ps.u[tr, s]
            ps.penetration_prev[tr, i] = ps.penetration_prev[tr, s]
            ps.contact[tr, i] = ps.contact[tr, s]
            ps.lineage[tr, i] = ps.lineage[tr, s]
            if mapped:
                for k in range(N_MAP):
                    if estimated[k]:  # the other rows hold the known value everywhere
                        theta[k, tr, i] = theta[k, tr, s]
                        phi[k, tr, i] = phi[k, tr, s]
                theta[REACH, tr, i] = theta[REACH, tr, s]
                if phase:
                    theta[ANCHOR, tr, i] = theta[ANCHOR, tr, s]
                if stats.shape[1] > 0:  # map_touched_move "gibbs": the wall's statistics
                    stats_copy(stats, tr, i, s)


@kernel(**OPTS, _nrt=True)
def _copy_task(tr, lo, hi, src, before, k, counts, ps, wmap, estimated, phase, mapped, log_w):  # type: ignore[no-untyped-def]
    """:func:`_copy_range` over one block of slots whose first dead slot takes extra copy k (in
    source order, counted from 0), found from ``src``, a particle at or before its source, with
    ``before`` extra copies ahead of it (k < 0: the block has no dead slot). A call of its own:
    what a parallel region's body may call (see :mod:`.layout`); its window's lists its own."""
    j = -1
    rem = 0
    if k >= 0:
        j = src
        acc = before
        while acc + max(counts[j] - 1, 0) <= k:
            acc += max(counts[j] - 1, 0)
            j += 1
        rem = acc + counts[j] - 1 - k
    slots = np.empty((2, COPY_WINDOW), np.int64)
    _copy_range(tr, lo, hi, j, rem, counts, ps, wmap, estimated, phase, mapped, log_w, slots)


@kernel(**OPTS, parallel=True, _nrt=True)
def _copy_parallel(tr, counts, ps, wmap, estimated, phase, mapped, log_w):  # type: ignore[no-untyped-def]
    """:func:`_copy_range` over the whole trial in blocks of COPY_BLOCK slots on numba's threads,
    the same copies as the serial pass: the k-th dead slot takes the k-th extra copy. Each
    block's dead slots and extra copies are counted, a prefix over the blocks gives the rank of
    each block's first dead slot and the block of sources where that extra copy lies, and each
    block then copies on its own (:func:`_copy_task`)."""
    n = counts.shape[0]
    nb = (n + COPY_BLOCK - 1) // COPY_BLOCK
    dead = np.empty(nb, np.int64)
    extra = np.empty(nb, np.int64)
    for b in prange(nb):
        d = 0
        e = 0
        for i in range(b * COPY_BLOCK, min(n, (b + 1) * COPY_BLOCK)):
            c = counts[i]
            d += c == 0
            e += max(c - 1, 0)
        dead[b] = d
        extra[b] = e
    src = np.empty(nb, np.int64)  # per block of slots: the first particle of its sources' block,
    before = np.empty(nb, np.int64)  # the extra copies ahead of that particle,
    first = np.empty(nb, np.int64)  # and the rank of its first dead slot's copy (−1: none)
    s = 0
    ahead = 0
    rank = 0
    for b in range(nb):
        if dead[b] > 0:
            while s < nb - 1 and ahead + extra[s] <= rank:
                ahead += extra[s]
                s += 1
            first[b] = rank
        else:
            first[b] = -1
        src[b] = s * COPY_BLOCK
        before[b] = ahead
        rank += dead[b]
    for b in prange(nb):
        lo = b * COPY_BLOCK
        hi = min(n, lo + COPY_BLOCK)
        _copy_task(tr, lo, hi, src[b], before[b], first[b], counts, ps, wmap, estimated, phase, mapped, log_w)


@kernel(**OPTS, inline="always")
def _copy_survivors(tr, counts, ps, wmap, prior, mapped, log_w, par, slots):  # type: ignore[no-untyped-def]
    """Apply the copy counts in place: a survivor keeps its slot; the k-th dead slot takes the
    k-th extra copy (in slot order: a particle of count c gives c − 1); every log-weight becomes
    ``log_w``. On numba's threads if ``par`` and the trial is large (the same copies)."""
    n = ps.x.shape[1]
    if par and n >= COPY_PARALLEL:
        _copy_parallel(tr, counts, ps, wmap, prior.estimated, prior.phase != 0, mapped, log_w)
    else:
        _copy_range(tr, 0, n, -1, 0, counts, ps, wmap, prior.estimated, prior.phase != 0, mapped, log_w, slots)


@kernel(**OPTS, inline="always")
def _distinct_lineages(tr, lineage, seen):  # type: ignore[no-untyped-def]
    """Initial particles (lineage ids 0 … N−1) that still have a descendant in trial tr (``seen``:
    (N,) scratch). Without a branch per particle (whether an id was seen is a coin toss)."""
    n = lineage.shape[1]
    for i in range(n):
        seen[i] = 0
    distinct = 0
    for i in range(n):
        g = lineage[tr, i]
        distinct += 1 - seen[g]
        seen[g] = 1
    return distinct


@kernel(**OPTS, inline="always")
def _resample(tr, params, ps, wmap, prior, method, scratch, mscratch, key, par):  # type: ignore[no-untyped-def]
    """Resample trial tr in place from the normalised weights scratch.weights: the uniforms
    (Philox at counters (j, step, RESAMPLE << 24, 0) under the trial's key: ``key`` = (k0, k1,
    step), drawn only when it resamples), the scheme's copy counts, the copies and uniform
    log-weights (on numba's threads if ``par`` and the trial is large); then the map's move
    (its moments taken before the copies) and the count of distinct lineages."""
    n = ps.x.shape[1]
    wbuf = scratch.weights
    ubuf = scratch.uniforms
    counts = scratch.counts
    k0, k1, stp = key
    for j in range(0, method.uniforms, 2):
        u0, u1 = uniforms2(k0, k1, j // 2, stp, RESAMPLE, 0)
        ubuf[j] = u0
        if j + 1 < method.uniforms:
            ubuf[j + 1] = u1
    map_move = method.mapped and prior.move != MOVE_NAIVE
    if map_move:
        _map_moments(tr, wmap, wbuf, prior, mscratch.moments)
    _counts(wbuf, ubuf, method.scheme, counts)
    _copy_survivors(tr, counts, ps, wmap, prior, method.mapped, -math.log(n), par, scratch.slots)
    if map_move:
        mstat = mscratch.moments
        _map_move(tr, wmap, ps, key, params, prior, mstat, method.compliant, mscratch.lo, mscratch.hi, mscratch.hist)
        if wmap.stats.shape[1] > 0:  # map_touched_move "gibbs": pinned walls from their statistics
            wall_stats_move(tr, wmap, ps, key, params, prior, counts, mscratch.lo, mscratch.hi, mscratch.hist, par)
    elif method.mapped:
        _map_range(tr, wmap, prior, mscratch.lo, mscratch.hi)
    ps.unique[tr] = _distinct_lineages(tr, ps.lineage, counts)


@kernel(**OPTS, _nrt=False, no_cpython_wrapper=True)
def _run_steps(tr, params, ps, wmap, prior, method, streams, steps, scratch, mscratch, par, first):  # type: ignore[no-untyped-def]
    """The steps of :func:`_trial_block`, stage by stage (see the module docstring).

    Compiled without numba's reference counting, which would count every array taken from a
    bundle at every step (a call each way): the bundles outlive the call, and nothing here
    allocates. A kernel it calls that needs the counting (a typed list's item, an allocation)
    says so itself (``_nrt=True``); the others inherit this setting when numba compiles them.
    Called from kernels only (``no_cpython_wrapper``: a Python call would unbox the typed lists
    of ``streams``, which needs the counting)."""
    n = ps.x.shape[1]
    n_blocks = (n + BLOCK - 1) // BLOCK
    k0 = streams.keys[tr, 0]
    k1 = streams.keys[tr, 1]
    do_snap = steps.snap.shape[0] > 0
    shift = 0.0  # pending normalisation of the log-weights
    log_norm_o = math.log(params.obs_noise * _SQRT_2PI)
    # the F/T reading's density enters the weight: FSPF's, and every filter's with ft_model "contact"
    weighs_ft = method.force_state or params.ft_contact
    log_norm_in = math.log(params.ft_likelihood_width * _SQRT_2PI) if weighs_ft else 0.0
    walk = method.mapped and prior.walk_std > 0.0  # a moving map: the walls walk before each step
    phase = method.mapped and prior.phase != 0  # or jump at each new contact phase
    stats = method.mapped and wmap.stats.shape[1] > 0  # map_touched_move "gibbs" (.wallstats)
    for s in range(steps.reading.shape[1]):
        r = steps.reading[tr, s]
        uk = steps.inputs[tr, s]
        o = steps.obs[tr, s]
        stp = streams.step[tr]
        if walk:
            _map_walk(
                tr, wmap, ps, (k0, k1, stp), params, prior, method.compliant, mscratch.lo, mscratch.hi, mscratch.hist
            )
        if phase:
            _map_phase(tr, wmap, ps, (k0, k1, stp), params, prior, method.compliant, mscratch.lo, mscratch.hi)
        _propose_and_weigh(tr, shift, r, uk, o, k0, k1, stp, first, params, ps, wmap, method, scratch, par)
        if stats:
            wall_stats_after(tr, o, k0, k1, stp, params, ps, wmap, par)
        shift = 0.0
        top, acc, alive = _combine(scratch.chunk_stats, n_blocks)
        reset = not (top > -np.inf and top < np.inf)
        if reset:
            top, acc = _reset_weights(tr, ps, method, scratch)
        ess = acc.sw * acc.sw / acc.sw2
        resample = ess < params.ess_threshold * n
        o_ = steps.out[tr, s]
        _record(
            o_, r, uk, o, top, acc, ess, reset, alive, log_norm_o, log_norm_in, method.force_state, params.ft_contact
        )
        _posterior(
            tr, top, acc.sw, reset, resample or do_snap, par, params, ps, wmap, prior, method, scratch, mscratch, o_
        )
        if not resample:
            shift = top + math.log(acc.sw)
        if do_snap:
            _snapshot(tr, s, ps, wmap, scratch.weights, steps.snap, method.mapped)
        if resample:
            _resample(tr, params, ps, wmap, prior, method, scratch, mscratch, (k0, k1, stp), par)
        o_[OUT_RESAMPLED] = 1.0 if resample else 0.0
        o_[OUT_UNIQUE] = ps.unique[tr]
        streams.step[tr] = stp + 1
    if shift != 0.0:
        for i in range(n):
            ps.log_weights[tr, i] -= shift


@kernel(**OPTS, inline="always")
def _trial_block(tr, params, ps, wmap, prior, method, streams, steps, scratch, mscratch, par):  # type: ignore[no-untyped-def]
    """Advance trial ``tr`` by ``steps.reading.shape[1]`` steps (the arguments are
    :func:`pf_block`'s): chunk 0's scratch (one chunk is the usual case), looked up once, then
    :func:`_run_steps`. ``par``: the chunks of each step on numba's threads."""
    if method.mapped:
        _map_range(tr, wmap, prior, mscratch.lo, mscratch.hi)
    first = (scratch.normals[0], scratch.block_weights[0])
    par = par and scratch.normals.shape[0] > 1
    _run_steps(tr, params, ps, wmap, prior, method, streams, steps, scratch, mscratch, par, first)


@kernel(**OPTS, inline="always")
def pf_block(lo, hi, params, ps, wmap, prior, method, streams, steps, scratch, par):  # type: ignore[no-untyped-def]
    """Advance trials lo … hi−1 by ``steps.reading.shape[1]`` steps, one after another.

    ``params`` (StepParams) the schema's values; ``ps`` (Particles) every trial's particles, in
    place; ``wmap`` (MapState) each particle's map, read and moved only if ``method.mapped``
    (else shaped (·, 0, 0)), from ``prior`` (MapPrior); ``method`` (Method) the variant's flags,
    the model, the draws and the scheme; ``streams`` (Streams): every draw of trial t (its
    particles' ``method.noise_dims`` normals, a resampling's ``method.uniforms`` uniforms, the
    map's moves) is Philox under its key ``streams.keys[t]`` at counter (index, step,
    purpose << 24 | sub, 0), the step ``streams.step[t]`` (advanced here); ``steps`` (Steps) the
    readings and observations in, the outputs out; ``scratch`` (Scratch, :func:`scratch`) the working arrays
    of this range of trials. ``par``: spread each step's chunks over numba's threads (one trial
    with many particles). Bundles are described in :mod:`csfilter._kernels.layout`.

    Inlined, with :func:`_trial_block`, into the entry from Python (:class:`BoundBlock`): each
    layer that numba counts references in would count every array of the bundles at each call.
    """
    mscratch = MapScratch(np.empty(N_BINS), np.zeros((N_MAP, 2)), np.zeros(N_MAP), np.zeros(N_MAP))
    for tr in range(lo, hi):
        _trial_block(tr, params, ps, wmap, prior, method, streams, steps, scratch, mscratch, par)


# The call from Python. numba types every argument at every call, and what it costs depends on
# the kind (measured: about 2 µs for a NamedTuple, typed from its class and each field's name;
# 0.35 µs for StepParams as a plain tuple, 0.6 µs for MapPrior, which holds tuples; 1.1 µs for a
# typed list; 0.1 µs for an array or a number). So the entry kernel takes the bundles' numbers
# (float, int, bool and tuples of N_MAP of them) packed into one float64 array, exactly (the
# ints are small), their arrays field by field, and rebuilds
# the bundles with every field of the type it would have had from Python. Its source is
# generated from the bundles' declarations (their fields' annotations).
_ENTRY: tuple[tuple[str, Any], ...] = (
    ("params", StepParams),
    ("ps", Particles),
    ("wmap", MapState),
    ("prior", MapPrior),
    ("method", Method),
    ("streams", Streams),
    ("steps", Steps),
    ("scratch", Scratch),
)
_PER_CALL = 2  # the last bundles of _ENTRY change at every call (Steps, Scratch): no numbers
# How a packed number is read back from the array ``numbers``, by its field's annotation.
_READ = {"float": "numbers[{}]", "bool": "numbers[{}] != 0.0", "int": "int(numbers[{}])"}


def _packed(cls: Any, field: str) -> tuple[str, int] | None:
    """(kind, count) of a field of numbers, packed into the entry's array (count N_MAP for a
    tuple); None for a field passed on its own (an array, a typed list)."""
    note = cls.__annotations__[field]
    note = getattr(note, "__forward_arg__", note)  # the annotation's text (postponed: a ForwardRef)
    if note in _READ:
        return note, 1
    for kind in _READ:
        if note == f"tuple[{kind}, ...]":
            return kind, N_MAP
    return None


def entry_source() -> str:
    """The source of ``_pf_entry(numbers, <the other fields of the bundles, in order>, lo, hi,
    par)``, which calls :func:`pf_block` with the bundles rebuilt (generated from :data:`_ENTRY`)."""
    args, build, k = ["numbers"], [], 0
    for name, cls in _ENTRY:
        values = []
        for f in cls._fields:
            packed = _packed(cls, f)
            if packed is None:
                values.append(f"{name}_{f}")
                args.append(values[-1])
                continue
            kind, count = packed
            read = [_READ[kind].format(k + j) for j in range(count)]
            values.append(read[0] if count == 1 else f"({', '.join(read)},)")
            k += count
        build.append(f"    {name} = {cls.__name__}({', '.join(values)})")
    lines = [
        f"def _pf_entry({', '.join(args)}, lo, hi, par):",
        '    """:func:`pf_block` with the bundles passed flat, their numbers in ``numbers`` (generated',
        '    by csfilter._kernels.drivers.entry_source from the bundles\' declarations)."""',
        *build,
        f"    pf_block(lo, hi, {', '.join(name for name, _ in _ENTRY)}, par)",
    ]
    return "\n".join(lines) + "\n"


if any(_packed(cls, f) for _, cls in _ENTRY[-_PER_CALL:] for f in cls._fields):
    raise TypeError("the bundles of each call hold arrays only: BoundBlock packs the numbers once")
_pf_entry = generated_kernel(entry_source(), "_pf_entry", globals(), **OPTS)


def _flat(bundles: tuple[tuple[Any, ...], ...]) -> tuple[Any, ...]:
    """The bundles as :func:`_pf_entry` takes them after ``numbers``: their fields that are not
    numbers, in order; and their numbers, as ``numbers``."""
    numbers: list[float] = []
    rest: list[Any] = []
    for bundle in bundles:
        for f, value in zip(bundle._fields, bundle, strict=True):  # type: ignore[attr-defined]
            packed = _packed(type(bundle), f)
            if packed is None:
                rest.append(value)
            elif packed[1] == 1:
                numbers.append(float(value))
            elif len(value) != packed[1]:
                raise ValueError(f"{type(bundle).__name__}.{f}: {len(value)} values, not {packed[1]}")
            else:
                numbers += map(float, value)
    return (np.array(numbers, np.float64), *rest)


class BoundBlock:
    """:func:`pf_block` for one filter, called from Python: the bundles that stay from call to call
    (their arrays change in place) flattened once, then each call's steps, scratch and threads."""

    def __init__(
        self, params: StepParams, ps: Particles, wmap: MapState, prior: MapPrior, method: Method, streams: Streams
    ):
        self.trials = int(ps.x.shape[0])
        self._entry = functools.partial(_pf_entry, *_flat((params, ps, wmap, prior, method, streams)))

    def __call__(self, lo: int, hi: int, steps: Steps, scratch: Scratch, par: bool) -> None:
        """Advance trials lo … hi−1 by the steps of ``steps``."""
        self._entry(*steps, *scratch, lo, hi, par)


def scratch(n: int, noise_dims: int, uniforms: int, chunk: int = CHUNK) -> Scratch:
    """The working arrays :func:`pf_block` needs for trials of ``n`` particles drawing
    ``noise_dims`` normals per particle and ``uniforms`` per resampling (reused from call to call),
    a step split into chunks of ``chunk`` particles (a scheduling choice: no result depends on it;
    :func:`csfilter.filters.default_chunk` chooses it when the caller does not)."""
    c = chunks(n, chunk)
    return Scratch(
        counts=np.empty(n, np.int32),
        weights=np.empty(n),
        uniforms=np.empty(uniforms),
        normals=np.empty((c, max(1, noise_dims), BLOCK)),
        block_weights=np.empty((c, 2 * BLOCK)),
        chunk_stats=np.empty((blocks(n), N_CSTAT)),
        slots=np.empty((2, COPY_WINDOW), np.int64),
    )
