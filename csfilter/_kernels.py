"""Compiled inner loops: the particle-filter step over a block of steps and a batch of trials.

This is the only implementation of the filter step. It calls the same elementwise dynamics
formulas as :mod:`csfilter.dynamics` (compiled here with numba) and the same resampling core
as :mod:`csfilter.resampling`.

Random numbers come from numpy ``Generator`` objects (one stream per trial and purpose) and are
drawn *inside* the kernel through numba's implementation of ``Generator.standard_normal`` and
``Generator.random``, which consume the bit generator exactly as numpy does: step s of a trial
uses the values ``rng.standard_normal((S, N, k))[s]`` (particle-major) and
``rng.random((S, n_unif))[s]`` would hold. So results do not depend on how the steps are split
into blocks, how the trials are batched, or how many threads run, and no noise array is stored.

Parallelism never changes a result. Trials are independent: :func:`pf_block_threads` runs groups
of trials on Python threads (the kernels release the GIL), one barrier per block. Within one
trial with many particles (``chunked``) only elementwise passes are split over fixed chunks of
particles (propagation and ``exp``); every sum is accumulated serially in particle order, the
maximum is order-free and random draws stay serial in particle order.

Log-weights are normalised lazily: the shift log Σw of step s is subtracted when step s+1 reads
the log-weight (``(lw − shift) + inc``, the very operations an eager pass would do), and at the
end of a block; normalised weights are only formed when a step resamples or is snapshotted.
"""

from __future__ import annotations

import functools
import itertools
import math
import os
import threading
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from typing import Any, TypeVar

import numpy as np
from numba import prange
from numba.typed import List

from . import dynamics
from .kernel_cache import kernel
from .resampling import _counts

_rigid_force = kernel()(dynamics._rigid_force)
_compliant_force = kernel()(dynamics._compliant_force)
_integrate = kernel()(dynamics._integrate)
_in_contact = kernel()(dynamics._in_contact)

# Layout of the float parameter vector ``cfg``.
H, M, WALL, K, C, SIG_IN, SIG_X, SIG_V, SIG_W, SIG_O, PROJ_W, EPS, ESS_FRAC = range(13)
# FSPF's F/T likelihood width (N); PJPF's distance: 1.0 measures the compliant gap directly
SIG_FT, PJPF_GAP = 13, 14
N_CFG = 15

# Per-step outputs, last axis of ``out``.
OUT_FIELDS: tuple[str, ...] = (
    "mean_x",  # weighted posterior mean position, m
    "mean_v",  # weighted posterior mean velocity, m/s
    "mean_u",  # weighted mean applied force used by the particles, N
    "std_x",  # weighted posterior std of position, m
    "confidence",  # sum of the weights of the particles in contact
    "ess",  # effective sample size before resampling
    "resampled",  # 1 if the step resampled
    "reset",  # 1 if every weight was non-finite and the weights were reset to uniform
    "lost",  # 1 if every particle's likelihood would underflow a float64 (> ~37 sigma off)
    "unique",  # distinct lineages: initial particles with a descendant (SIR: distinct particles)
)
N_OUT = len(OUT_FIELDS)
SNAP_FIELDS: tuple[str, ...] = ("x", "v", "weight", "contact")

# log of the smallest normal float64: a likelihood below exp(this) underflows in linear space.
_UNDERFLOW = -708.0

# Particles per chunk of the particle-parallel passes: fixed, not derived from the thread count
# (the chunks only split elementwise work, so they could not change a result anyway).
CHUNK = 32768
# One trial with at least this many particles splits its elementwise passes over threads. Off by
# default: on the shared 2-core machines this project runs on, the per-step barriers (two
# parallel regions a step) cost more than they save (measured at 1e6 particles: 27–30 ms/step
# serial, 27–41 ms split). Set CSFILTER_PARALLEL_PARTICLES=N to split trials of ≥ N particles.
_env_pp = os.environ.get("CSFILTER_PARALLEL_PARTICLES", "")
PARALLEL_PARTICLES = int(_env_pp) if _env_pp.isdigit() else 1 << 62
# Trials × particles from which a batch spreads its trials over threads.
PARALLEL_WORK = 20_000

# ``error_model="numpy"`` drops Python's zero-division checks, which block vectorisation; no
# divisor here can be zero (σ's, m, h are validated > 0, Σw ≥ 1 after the max shift), and it
# changes no value. ``nogil`` lets trial groups run on threads. Every kernel is declared with
# ``kernel`` (csfilter.kernel_cache): numba.njit with a cache that is compiled under a file lock
# and checked before it is loaded.
_OPTS: dict[str, Any] = {"error_model": "numpy", "nogil": True}


@kernel(error_model="numpy", nogil=True)  # = _OPTS, spelled out for mypy
def _pjpf_distance(x: float, lam: float, compliant: bool, h: float, m: float, wall: float, k: float) -> float:
    """Distance of (gap, λ·h²/m) to the complementarity set {gap ≥ 0, λ ≥ 0, gap·λ = 0}, m.

    With ``compliant`` the gap is measured from the penetration the spring explains (λ/K), so a
    particle resting on the compliant wall is at distance 0; without it the gap is Ψ itself (the
    rigid model, and the compliant model's ``pjpf_distance = "gap"`` reading, where a particle
    resting on the compliant wall is penalised for its penetration).
    """
    gap = wall - x
    if compliant:
        gap += lam / k
    if gap < 0.0:
        return -gap
    return min(gap, lam * h * h / m)


@kernel(**_OPTS)
def _draw(noise_rng, nbuf, count, n_noise):  # type: ignore[no-untyped-def]
    """nbuf[:count] ← the next count × n_noise standard normals of ``noise_rng``, particle-major."""
    for i in range(count):
        for k in range(n_noise):
            nbuf[i, k] = noise_rng.standard_normal()


@kernel(**_OPTS)
def _move(tr, lo, hi, off, shift, n_noise, nbuf, r, o, x, v, u, dp, logw, contact, cfg,
          compliant, input_noise, state_noise, projection, force_state):  # type: ignore[no-untyped-def]
    """Propagate and weight particles lo … hi−1 of trial tr in place (the model step, eqs. 10–12).

    Particle i uses the normals nbuf[i − off, :n_noise]. The previous step's normalisation
    ``shift`` is applied first; a NaN log-weight becomes -inf. Elementwise only (no reduction,
    no call), so the compiler vectorises it. Returns how many particles have a log-likelihood
    increment ≥ _UNDERFLOW (none: the filter has lost track).
    """
    h = cfg[H]
    m = cfg[M]
    wall = cfg[WALL]
    has_obs = o == o  # NaN means no position observation this step
    alive = 0
    n0 = 0.0
    n1 = 0.0
    # Unsigned indices: numba then emits no negative-index wraparound, which would block vectorisation.
    uoff = np.uint64(off)
    for i in range(np.uint64(lo), np.uint64(hi)):
        if n_noise >= 1:
            n0 = nbuf[i - uoff, 0]
        if n_noise >= 2:
            n1 = nbuf[i - uoff, 1]
        ui = r
        if input_noise:
            ui = r + cfg[SIG_IN] * n0
        if force_state:
            ui = u[tr, i] + cfg[SIG_W] * n0
            u[tr, i] = ui
        xi = x[tr, i]
        vi = v[tr, i]
        if compliant:
            lam, d = _compliant_force(xi, dp[tr, i], cfg[K], cfg[C], h, wall)
        else:
            lam = _rigid_force(xi, vi, ui, h, m, wall)
            d = 0.0
        xn, vn = _integrate(xi, vi, ui, lam, h, m)
        if state_noise:
            xn += cfg[SIG_X] * n0
            vn += cfg[SIG_V] * n1
            # keep δ_prev consistent with the moved state: x_prev = x − h·v
            d = max(0.0, xn - h * vn - wall)
        if compliant:
            dp[tr, i] = d
        x[tr, i] = xn
        v[tr, i] = vn
        contact[tr, i] = _in_contact(xn, lam, wall, cfg[EPS])
        inc = 0.0
        if has_obs:
            z = (o - xn) / cfg[SIG_O]
            inc -= 0.5 * z * z
        if force_state:
            z = (r - ui) / cfg[SIG_FT]
            inc -= 0.5 * z * z
        if projection:
            z = _pjpf_distance(xn, lam, compliant and cfg[PJPF_GAP] == 0.0, h, m, wall, cfg[K]) / cfg[PROJ_W]
            inc -= 0.5 * z * z
        alive += inc >= _UNDERFLOW
        lw = (logw[tr, i] - shift) + inc
        if lw != lw:
            lw = -np.inf  # a NaN particle is dead
        logw[tr, i] = lw
    return alive


@kernel(**_OPTS)
def _move_sir_rigid(tr, lo, hi, off, shift, n_noise, nbuf, r, o, x, v, u, dp, logw, contact, cfg):  # type: ignore[no-untyped-def]
    return _move(tr, lo, hi, off, shift, 0, nbuf, r, o, x, v, u, dp, logw, contact, cfg, False, False, False, False, False)


@kernel(**_OPTS)
def _move_sir_compliant(tr, lo, hi, off, shift, n_noise, nbuf, r, o, x, v, u, dp, logw, contact, cfg):  # type: ignore[no-untyped-def]
    return _move(tr, lo, hi, off, shift, 0, nbuf, r, o, x, v, u, dp, logw, contact, cfg, True, False, False, False, False)


@kernel(**_OPTS)
def _move_nipf_rigid(tr, lo, hi, off, shift, n_noise, nbuf, r, o, x, v, u, dp, logw, contact, cfg):  # type: ignore[no-untyped-def]
    return _move(tr, lo, hi, off, shift, 1, nbuf, r, o, x, v, u, dp, logw, contact, cfg, False, True, False, False, False)


@kernel(**_OPTS)
def _move_nipf_compliant(tr, lo, hi, off, shift, n_noise, nbuf, r, o, x, v, u, dp, logw, contact, cfg):  # type: ignore[no-untyped-def]
    return _move(tr, lo, hi, off, shift, 1, nbuf, r, o, x, v, u, dp, logw, contact, cfg, True, True, False, False, False)


@kernel(**_OPTS)
def _move_nspf_rigid(tr, lo, hi, off, shift, n_noise, nbuf, r, o, x, v, u, dp, logw, contact, cfg):  # type: ignore[no-untyped-def]
    return _move(tr, lo, hi, off, shift, 2, nbuf, r, o, x, v, u, dp, logw, contact, cfg, False, False, True, False, False)


@kernel(**_OPTS)
def _move_nspf_compliant(tr, lo, hi, off, shift, n_noise, nbuf, r, o, x, v, u, dp, logw, contact, cfg):  # type: ignore[no-untyped-def]
    return _move(tr, lo, hi, off, shift, 2, nbuf, r, o, x, v, u, dp, logw, contact, cfg, True, False, True, False, False)


@kernel(**_OPTS)
def _move_pjpf_rigid(tr, lo, hi, off, shift, n_noise, nbuf, r, o, x, v, u, dp, logw, contact, cfg):  # type: ignore[no-untyped-def]
    return _move(tr, lo, hi, off, shift, 2, nbuf, r, o, x, v, u, dp, logw, contact, cfg, False, False, True, True, False)


@kernel(**_OPTS)
def _move_pjpf_compliant(tr, lo, hi, off, shift, n_noise, nbuf, r, o, x, v, u, dp, logw, contact, cfg):  # type: ignore[no-untyped-def]
    return _move(tr, lo, hi, off, shift, 2, nbuf, r, o, x, v, u, dp, logw, contact, cfg, True, False, True, True, False)


@kernel(**_OPTS)
def _move_fspf_rigid(tr, lo, hi, off, shift, n_noise, nbuf, r, o, x, v, u, dp, logw, contact, cfg):  # type: ignore[no-untyped-def]
    return _move(tr, lo, hi, off, shift, 1, nbuf, r, o, x, v, u, dp, logw, contact, cfg, False, False, False, False, True)


@kernel(**_OPTS)
def _move_fspf_compliant(tr, lo, hi, off, shift, n_noise, nbuf, r, o, x, v, u, dp, logw, contact, cfg):  # type: ignore[no-untyped-def]
    return _move(tr, lo, hi, off, shift, 1, nbuf, r, o, x, v, u, dp, logw, contact, cfg, True, False, False, False, True)


@kernel(**_OPTS)
def _move_variant(tr, lo, hi, off, shift, n_noise, nbuf, r, o, x, v, u, dp, logw, contact, cfg,
                  compliant, input_noise, state_noise, projection, force_state):  # type: ignore[no-untyped-def]
    """:func:`_move` through a wrapper that fixes the flags of one of the five variants × two
    models as constants: the compiler drops the other variants' branches and vectorises the loop.
    Any other combination of flags runs the general loop."""
    if not (input_noise or state_noise or projection or force_state):
        if compliant:
            return _move_sir_compliant(tr, lo, hi, off, shift, n_noise, nbuf, r, o, x, v, u, dp, logw, contact, cfg)
        return _move_sir_rigid(tr, lo, hi, off, shift, n_noise, nbuf, r, o, x, v, u, dp, logw, contact, cfg)
    if input_noise and not (state_noise or projection or force_state):
        if compliant:
            return _move_nipf_compliant(tr, lo, hi, off, shift, n_noise, nbuf, r, o, x, v, u, dp, logw, contact, cfg)
        return _move_nipf_rigid(tr, lo, hi, off, shift, n_noise, nbuf, r, o, x, v, u, dp, logw, contact, cfg)
    if state_noise and not (input_noise or projection or force_state):
        if compliant:
            return _move_nspf_compliant(tr, lo, hi, off, shift, n_noise, nbuf, r, o, x, v, u, dp, logw, contact, cfg)
        return _move_nspf_rigid(tr, lo, hi, off, shift, n_noise, nbuf, r, o, x, v, u, dp, logw, contact, cfg)
    if state_noise and projection and not (input_noise or force_state):
        if compliant:
            return _move_pjpf_compliant(tr, lo, hi, off, shift, n_noise, nbuf, r, o, x, v, u, dp, logw, contact, cfg)
        return _move_pjpf_rigid(tr, lo, hi, off, shift, n_noise, nbuf, r, o, x, v, u, dp, logw, contact, cfg)
    if force_state and not (input_noise or state_noise or projection):
        if compliant:
            return _move_fspf_compliant(tr, lo, hi, off, shift, n_noise, nbuf, r, o, x, v, u, dp, logw, contact, cfg)
        return _move_fspf_rigid(tr, lo, hi, off, shift, n_noise, nbuf, r, o, x, v, u, dp, logw, contact, cfg)
    return _move(tr, lo, hi, off, shift, n_noise, nbuf, r, o, x, v, u, dp, logw, contact, cfg,
                 compliant, input_noise, state_noise, projection, force_state)


@kernel(**_OPTS)
def _first_max(logw, tr, lo, hi, top):  # type: ignore[no-untyped-def]
    """max(top, logw[tr, lo:hi]) scanning in order (the first of equal values wins)."""
    for i in range(np.uint64(lo), np.uint64(hi)):
        if logw[tr, i] > top:
            top = logw[tr, i]
    return top


@kernel(**_OPTS)
def _propagate(tr, shift, n_noise, noise_rng, nbuf, r, o, x, v, u, dp, logw, contact, cfg,
               compliant, input_noise, state_noise, projection, force_state):  # type: ignore[no-untyped-def]
    """Move every particle of trial tr, a chunk of ``len(nbuf)`` at a time: draw its normals,
    move it, scan its maximum. Returns (max new log-weight, particles not lost)."""
    n = x.shape[1]
    size = nbuf.shape[0]
    top = -np.inf
    alive = 0
    for lo in range(0, n, size):
        hi = min(n, lo + size)
        _draw(noise_rng, nbuf, hi - lo, n_noise)
        alive += _move_variant(tr, lo, hi, lo, shift, n_noise, nbuf, r, o, x, v, u, dp, logw, contact, cfg,
                               compliant, input_noise, state_noise, projection, force_state)
        top = _first_max(logw, tr, lo, hi, top)
    return top, alive


@kernel(**_OPTS, parallel=True)
def _propagate_chunked(tr, shift, n_noise, noise_rng, nbuf, r, o, x, v, u, dp, logw, contact, cfg,
                       compliant, input_noise, state_noise, projection, force_state,
                       chunk_top, chunk_alive):  # type: ignore[no-untyped-def]
    """:func:`_propagate` with every normal drawn first (serially, in the same order) into
    ``nbuf`` (N, n_noise), then the particles moved in parallel chunks of CHUNK."""
    n = x.shape[1]
    _draw(noise_rng, nbuf, n, n_noise)
    n_chunks = (n + CHUNK - 1) // CHUNK
    for c in prange(n_chunks):
        lo = c * CHUNK
        hi = min(n, lo + CHUNK)
        chunk_alive[c] = _move(tr, lo, hi, 0, shift, n_noise, nbuf, r, o, x, v, u, dp, logw, contact, cfg,
                               compliant, input_noise, state_noise, projection, force_state)
        chunk_top[c] = _first_max(logw, tr, lo, hi, -np.inf)
    top = -np.inf
    alive = 0
    for c in range(n_chunks):  # in chunk order: the same first maximum as one scan
        if chunk_top[c] > top:
            top = chunk_top[c]
        alive += chunk_alive[c]
    return top, alive


@kernel(**_OPTS, parallel=True)
def _exp_chunked(tr, logw, top, wbuf):  # type: ignore[no-untyped-def]
    """wbuf[i] = exp(logw[tr, i] − top), in parallel chunks of CHUNK."""
    n = wbuf.shape[0]
    for c in prange((n + CHUNK - 1) // CHUNK):
        for i in range(np.uint64(c * CHUNK), np.uint64(min(n, (c + 1) * CHUNK))):
            wbuf[i] = math.exp(logw[tr, i] - top)


@kernel(**_OPTS)
def _trial_block(tr, x, v, u, dp, logw, contact, root, unique, reading, obs, noise_rng, unif_rng, n_noise, cfg,
                 compliant, input_noise, state_noise, projection, force_state, scheme, out, snap,
                 counts, buf, wbuf, ubuf, nbuf, chunk_top, chunk_alive, chunked):  # type: ignore[no-untyped-def]
    """Advance trial ``tr`` by ``reading.shape[1]`` steps. Scratch: counts, buf, wbuf (N,),
    ubuf (n_unif,), nbuf (N if ``chunked`` else min(N, CHUNK), n_noise)."""
    n = x.shape[1]
    n_steps = reading.shape[1]
    do_snap = snap.shape[0] > 0
    log_n = math.log(n)
    shift = 0.0  # pending normalisation of logw
    for s in range(n_steps):
        r = reading[tr, s]
        o = obs[tr, s]
        if chunked:
            top, alive = _propagate_chunked(tr, shift, n_noise, noise_rng, nbuf, r, o, x, v, u, dp, logw,
                                            contact, cfg, compliant, input_noise, state_noise, projection,
                                            force_state, chunk_top, chunk_alive)
        else:
            top, alive = _propagate(tr, shift, n_noise, noise_rng, nbuf, r, o, x, v, u, dp, logw,
                                    contact, cfg, compliant, input_noise, state_noise, projection, force_state)
        shift = 0.0
        # This step's resampling uniforms are drawn whether or not it resamples.
        for j in range(ubuf.shape[0]):
            ubuf[j] = unif_rng.random()
        reset = 0.0
        if not (top > -np.inf and top < np.inf):
            # Every weight vanished (all -inf or NaN): keep the particles, restart uniform weights.
            for i in range(n):
                logw[tr, i] = 0.0
            top = 0.0
            reset = 1.0
        sw = 0.0
        sw2 = 0.0
        sx = 0.0
        sv = 0.0
        su = 0.0
        sc = 0.0
        if chunked:
            _exp_chunked(tr, logw, top, wbuf)
        for i in range(n):
            if chunked:
                w = wbuf[i]
            else:
                w = math.exp(logw[tr, i] - top)
                wbuf[i] = w
            sw += w
            sw2 += w * w
            sx += w * x[tr, i]
            sv += w * v[tr, i]
            su += w * (u[tr, i] if force_state else r)
            if contact[tr, i]:
                sc += w
        mean_x = sx / sw
        sxx = 0.0
        for i in range(n):
            dx = x[tr, i] - mean_x
            sxx += wbuf[i] * dx * dx
        ess = sw * sw / sw2
        resample = ess < cfg[ESS_FRAC] * n
        if resample or do_snap:
            for i in range(n):
                wbuf[i] /= sw
        if not resample:
            shift = top + math.log(sw)
        o_ = out[tr, s]
        o_[0] = mean_x
        o_[1] = sv / sw
        o_[2] = su / sw
        o_[3] = math.sqrt(sxx / sw)
        o_[4] = sc / sw
        o_[5] = ess
        o_[7] = reset
        o_[8] = 1.0 if alive == 0 else 0.0
        if do_snap:
            for i in range(n):
                snap[tr, s, i, 0] = x[tr, i]
                snap[tr, s, i, 1] = v[tr, i]
                snap[tr, s, i, 2] = wbuf[i]
                snap[tr, s, i, 3] = 1.0 if contact[tr, i] else 0.0
        if resample:
            _counts(wbuf, ubuf, scheme, counts, buf)
            # In place: a survivor keeps its slot; extra copies fill the slots of dead particles.
            j = 0
            for i in range(n):
                if counts[i] == 0:
                    while counts[j] <= 1:
                        j += 1
                    counts[j] -= 1
                    x[tr, i] = x[tr, j]
                    v[tr, i] = v[tr, j]
                    u[tr, i] = u[tr, j]
                    dp[tr, i] = dp[tr, j]
                    contact[tr, i] = contact[tr, j]
                    root[tr, i] = root[tr, j]
            for i in range(n):
                logw[tr, i] = -log_n
            # distinct lineages: initial particles (root ids 0 … N−1) that still have a descendant
            for i in range(n):
                counts[i] = 0
            distinct = 0
            for i in range(n):
                if counts[root[tr, i]] == 0:
                    counts[root[tr, i]] = 1
                    distinct += 1
            unique[tr] = distinct
            o_[6] = 1.0
        else:
            o_[6] = 0.0
        o_[9] = unique[tr]
    if shift != 0.0:
        for i in range(n):
            logw[tr, i] -= shift


@kernel(**_OPTS)
def pf_block(lo, hi, x, v, u, dp, logw, contact, root, unique, reading, obs, noise_rngs, unif_rngs, n_noise, n_unif, cfg,
             compliant, input_noise, state_noise, projection, force_state, scheme, out, snap,
             chunked):  # type: ignore[no-untyped-def]
    """Advance trials lo … hi−1 by ``reading.shape[1]`` steps, one after another.

    Shapes: x, v, u, dp, logw, contact (T, N); root (T, N) int32, each particle's initial
    ancestor (0 … N−1); unique (T,); reading, obs (T, S);
    out (T, S, N_OUT); snap (T, S, N, 4) or (0, 0, 0, 0). ``noise_rngs``, ``unif_rngs``: typed
    lists of T generators; each step of a trial draws ``n_noise`` normals per particle
    (particle-major), then ``n_unif`` uniforms. ``chunked``: split each step's elementwise
    passes over threads (for one trial with many particles). State arrays change in place.
    """
    n = x.shape[1]
    counts = np.empty(n, np.int64)
    buf = np.empty(n)
    wbuf = np.empty(n)
    ubuf = np.empty(n_unif)
    nbuf = np.empty((n if chunked else min(n, CHUNK), n_noise))
    n_chunks = (n + CHUNK - 1) // CHUNK
    chunk_top = np.empty(n_chunks)
    chunk_alive = np.empty(n_chunks, np.int64)
    for tr in range(lo, hi):
        _trial_block(tr, x, v, u, dp, logw, contact, root, unique, reading, obs, noise_rngs[tr], unif_rngs[tr], n_noise,
                     cfg, compliant, input_noise, state_noise, projection, force_state, scheme, out, snap,
                     counts, buf, wbuf, ubuf, nbuf, chunk_top, chunk_alive, chunked)


@kernel(**_OPTS)
def _generators_new(first):  # type: ignore[no-untyped-def]
    lst = List()
    lst.append(first)
    return lst


@kernel(**_OPTS)
def _generators_append(lst, g):  # type: ignore[no-untyped-def]
    lst.append(g)


def generator_list(generators: Sequence[np.random.Generator]) -> Any:
    """The generators as a numba typed list (what the kernels take), sharing their state with the
    Python objects. Built by cached kernels: numba compiles its own typed-list helpers afresh in
    every process (about 0.5 s of CPU at each start)."""
    lst = _generators_new(generators[0])
    for g in generators[1:]:
        _generators_append(lst, g)
    return lst


_pool: ThreadPoolExecutor | None = None
_pool_lock = threading.Lock()
_local = threading.local()  # .worker is True on the pool's own threads

T = TypeVar("T")


def threads() -> int:
    """Worker threads: NUMBA_NUM_THREADS if set, else the usable CPUs."""
    env = os.environ.get("NUMBA_NUM_THREADS")
    if env and env.isdigit() and int(env) > 0:
        return int(env)
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)


def _mark_worker() -> None:
    _local.worker = True


def run_tasks(tasks: Sequence[Callable[[], T]]) -> list[T]:
    """Run independent tasks (kernels that release the GIL) on the shared thread pool and return
    their results in order. Serial when there is one thread or one task, or when called from a
    pool thread (no nested waits, so no deadlock)."""
    global _pool
    if len(tasks) <= 1 or threads() <= 1 or getattr(_local, "worker", False):
        return [t() for t in tasks]
    with _pool_lock:
        if _pool is None:
            _pool = ThreadPoolExecutor(max_workers=threads(), thread_name_prefix="csfilter",
                                       initializer=_mark_worker)
        pool = _pool
    futures = [pool.submit(t) for t in tasks]
    return [f.result() for f in futures]


def pf_block_threads(*args: Any) -> None:
    """:func:`pf_block` over all trials (without ``lo, hi``), the trials split into contiguous
    groups run on the shared thread pool; one wait per call."""
    n_trials = args[0].shape[0]
    workers = min(threads(), n_trials)
    edges = np.linspace(0, n_trials, workers + 1).astype(np.int64)
    run_tasks([functools.partial(pf_block, int(a), int(b), *args) for a, b in itertools.pairwise(edges)])
