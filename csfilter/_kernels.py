"""Compiled inner loops: the particle-filter step over a block of steps and a batch of trials.

This is the only implementation of the filter step. It calls the same elementwise dynamics
formulas as :mod:`csfilter.dynamics` (compiled here with numba) and the same resampling core
as :mod:`csfilter.resampling`.

Chunked streams. The particles of a trial are split into fixed chunks of CHUNK particles (a
constant, never derived from the thread count). Chunk c of trial t draws its normals from its
own stream (:func:`csfilter._streams.noise_rng`), through numba's implementation of
``Generator.standard_normal``, in particle-major order within the chunk. Each step does one pass
per chunk: blocks of BLOCK particles are drawn, moved, weighted and summed while they sit in
the L1 cache, and the chunk keeps its maximum log-weight and its weighted sums relative to it
(rescaled when a later block raises the maximum: log-sum-exp) and its weighted mean and sum of
squared deviations of position (merged block by block with Chan's formula). The chunks are
then combined in chunk order the same way. The chunks of one trial may run on several threads
(one parallel region per step); the arithmetic of a chunk and the order of the combination do
not depend on which thread ran which chunk, so results depend on the seed and CHUNK only.
Resampling stays per trial (one stream of uniforms per trial, drawn only when the trial
resamples) and serial.

Parallelism never changes a result. Trials are independent: :func:`pf_block_threads` runs groups
of trials on Python threads (the kernels release the GIL), one barrier per block; a single
trial with several chunks spreads its chunks over numba's threads instead (``par``).

Log-weights are normalised lazily: the shift log Σw of step s is subtracted when step s+1 reads
the log-weight (``(lw − shift) + inc``, the very operations an eager pass would do), and at the
end of a block; normalised weights are only formed when a step resamples or is snapshotted, or
the map's posterior needs them.

``exp`` of the weights is :func:`_exp`, a branch-free polynomial exp that the compiler
vectorises (within 1 ulp of the exact value on [−708.39, 709.43]; 0 below and for NaN).
"""

from __future__ import annotations

import functools
import itertools
import math
import os
import threading
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import ThreadPoolExecutor
from typing import Any, TypeVar

import numba
import numpy as np
from numba import prange, types
from numba.extending import intrinsic
from numba.typed import List

from . import dynamics
from .kernel_cache import generated_kernel, kernel
from .resampling import _counts
from .variants import VARIANTS, Variant

_rigid_force = kernel()(dynamics._rigid_force)
_compliant_force = kernel()(dynamics._compliant_force)
_integrate = kernel()(dynamics._integrate)
_in_contact = kernel()(dynamics._in_contact)

# Layout of the float parameter vector ``cfg``.
DT, MASS, WALL, STIFFNESS, DAMPING, SIG_IN, SIG_X, SIG_V, SIG_W, SIG_O, PROJ_W, EPS, ESS_FRAC = range(13)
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
# Written after OUT_FIELDS by every filter: log p̂(o_s | o_1 … o_{s−1}) = log Σ_i W_i·p(o_s | particle i),
# the step's factor of the particle estimate of the evidence (marginal likelihood; its product over
# steps is unbiased), −inf after a reset. FSPF's includes the F/T reading's density; PJPF's its
# unnormalised constraint factor.
EXTRA_FIELDS: tuple[str, ...] = ("log_evidence",)
N_EXTRA = len(EXTRA_FIELDS)

# The map: static parameters carried per particle when the wall is estimated (``mapped``).
MAP_PARAMS: tuple[str, ...] = ("wall", "stiffness", "damping")
N_MAP = len(MAP_PARAMS)
MAP_STATS: tuple[str, ...] = ("mean", "std", "q05", "q25", "q50", "q75", "q95")
MAP_QUANTILES: tuple[float, ...] = (0.05, 0.25, 0.5, 0.75, 0.95)
# Written after EXTRA_FIELDS when mapped: the weighted posterior of each map parameter (a known
# one is reported as a point: its value, std 0).
MAP_FIELDS: tuple[str, ...] = tuple(f"{p}_{st}" for p in MAP_PARAMS for st in MAP_STATS)
N_MAP_STATS = len(MAP_STATS)
# Quantiles come from a weighted histogram of N_BINS bins between the smallest and largest value
# carried by a particle, linear within a bin: exact to within (max − min)/N_BINS.
N_BINS = 128
# theta (N_MAP + 1, T, N): rows of the map parameters of each particle (MAP_PARAMS order: the
# named rows below, also the index j of a parameter in ``mcfg``'s blocks), then its *reach*: how far its
# contact check has got (rigid: the largest free prediction x + h·v + h²u/m, compliant: the
# largest x), +inf once it has touched its wall. A particle that has not touched is consistent
# with every wall beyond its reach and nothing else, so p(x_w | its path) is the prior truncated
# to [reach, ∞): the exact conditional the resample–move step draws from.
WALL_ROW, STIFFNESS_ROW, DAMPING_ROW = (MAP_PARAMS.index(p) for p in ("wall", "stiffness", "damping"))
REACH = N_MAP
# Layout of the float map vector ``mcfg``: per parameter j (0 wall, 1 K, 2 C) whether it is
# estimated (1/0), its transform (0 identity, 1 logit on the support [lo, hi]), its prior (0
# normal, 1 uniform), the prior's mean and std (normal), the support's ends lo, hi (±inf for a
# normal wall prior); then the move after resampling (MOVE_*), and Liu–West's shrinkage a and
# kernel scale h = sqrt(1 − a²).
M_EST, M_TRANSFORM, M_KIND, M_MEAN, M_STD, M_LO, M_HI = 0, 3, 6, 9, 12, 15, 18
M_METHOD, M_A, M_HS = 21, 22, 23
N_MCFG = 24
MOVE_NAIVE, MOVE_LIU_WEST, MOVE_RESAMPLE_MOVE = 0.0, 1.0, 2.0

_SQRT_2PI = math.sqrt(2.0 * math.pi)
# log of the smallest normal float64: a likelihood below exp(this) underflows in linear space.
_UNDERFLOW = -708.0

# Particles per chunk: each chunk of a trial has its own noise stream and is the unit of parallel
# work. A constant: results depend on it (and on the seed), never on the thread count.
CHUNK = 32768
# Particles per block within a chunk: drawn, moved, weighted and summed in one go while in L1
# (a block's particle arrays, normals and weights take about 25 kB). Divides CHUNK.
BLOCK = 512
# Per-chunk statistics of a step (last axis of ``cstat``): the chunk's largest log-weight m; with
# w = exp(lw − m): Σw, Σw², the weighted mean position, Σw·(x − mean)², Σw·v, Σw·u, Σw over the
# particles in contact; and how many particles are not lost.
C_TOP, C_SW, C_SW2, C_MX, C_M2, C_SV, C_SU, C_SC, C_ALIVE = range(9)
N_CSTAT = 9
# Trials × particles from which a batch spreads its trials over threads.
PARALLEL_WORK = 20_000

# ``error_model="numpy"`` drops Python's zero-division checks, which block vectorisation; no
# divisor here can be zero (σ's, m, h are validated > 0, Σw ≥ 1 after the max shift), and it
# changes no value. ``nogil`` lets trial groups run on threads. Every kernel is declared with
# ``kernel`` (csfilter.kernel_cache): numba.njit with a cache that is compiled under a file lock
# and checked before it is loaded.
_OPTS: dict[str, Any] = {"error_model": "numpy", "nogil": True}
# ``inline="always"`` (numba inlines the function's body where it is called) on the small helpers
# of the per-step path: a call that is not inlined costs about 10 ns per array it is passed
# (reference counting), which for a step of a few hundred particles is more than their work.


# --------------------------------------------------------------------------- exp
@intrinsic
def _float_bits(typingctx, x):  # type: ignore[no-untyped-def]
    """The IEEE-754 bits of a float64 as an int64 (a bit cast, no conversion)."""

    def codegen(context, builder, signature, args):  # type: ignore[no-untyped-def]
        return builder.bitcast(args[0], context.get_value_type(types.int64))

    return types.int64(types.float64), codegen


@intrinsic
def _bits_float(typingctx, x):  # type: ignore[no-untyped-def]
    """The float64 whose IEEE-754 bits are the int64 ``x`` (a bit cast, no conversion)."""

    def codegen(context, builder, signature, args):  # type: ignore[no-untyped-def]
        return builder.bitcast(args[0], context.get_value_type(types.float64))

    return types.float64(types.int64), codegen


_LOG2E = 1.4426950408889634
_LN2_HI = 6.93147180369123816490e-01  # ln 2 to 32 bits: k·_LN2_HI is exact for |k| < 2^20
_LN2_LO = 1.90821492927058770002e-10
_ROUND = 6755399441055744.0  # 1.5·2^52: adding it rounds to an integer held in the low bits
_EXP_P = (
    1.66666666666666019037e-01,
    -2.77777777770155933842e-03,
    6.61375632143793436117e-05,
    -1.65339022054652515390e-06,
    4.13813679705723846039e-08,
)
_EXP_MIN = -708.3964185322641  # log of the smallest normal float64


@kernel(**_OPTS)
def _exp(x):  # type: ignore[no-untyped-def]
    """exp(x) without a branch or a call, so that a loop of it vectorises.

    fdlibm's method: x = k·ln2 + r with k = round(x/ln2) (by the 1.5·2^52 trick, whose low bits
    then hold k) and |r| ≤ ln2/2 (ln 2 split in two so that k·ln2 is exact), exp(r) from the
    rational form 1 + r + r·c/(2 − c) with c = r − r²·P(r²) (P of degree 5, fdlibm's minimax
    coefficients), and 2^k put in the exponent bits. Within 1 ulp of the exact value for
    −708.39 ≤ x ≤ 709.43 (tests/engine/test_streams.py measures it against numpy.exp and an
    extended-precision reference). Below, where exp(x) is subnormal or zero, and for NaN: 0.
    Above 709.43 (2^k overflows): inf. The engine only takes exp of log-weights relative to
    their maximum, x ≤ 0.
    """
    t = x * _LOG2E + _ROUND
    k = t - _ROUND
    hi = x - k * _LN2_HI
    lo = k * _LN2_LO
    r = hi - lo
    rr = r * r
    c = r - rr * (_EXP_P[0] + rr * (_EXP_P[1] + rr * (_EXP_P[2] + rr * (_EXP_P[3] + rr * _EXP_P[4]))))
    y = 1.0 - ((lo - (r * c) / (2.0 - c)) - hi)
    scale = _bits_float((_float_bits(t) - _float_bits(_ROUND) + 1023) << 52)  # type: ignore[call-arg, var-annotated]
    return y * scale if x >= _EXP_MIN else 0.0


@kernel(**_OPTS)
def exp_array(x, out):  # type: ignore[no-untyped-def]
    """out[i] = _exp(x[i]) (for tests and the benchmark's floor)."""
    for i in range(x.shape[0]):
        out[i] = _exp(x[i])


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
    return min(gap, lam * (h * h / m))


@kernel(**_OPTS, inline="always")
def _draw(noise_rng, nbuf, count, n_noise):  # type: ignore[no-untyped-def]
    """nbuf[:count] ← the next count × n_noise standard normals of ``noise_rng``, particle-major."""
    for i in range(count):
        for k in range(n_noise):
            nbuf[i, k] = noise_rng.standard_normal()


@kernel(**_OPTS, _nrt=False)
def _move(
    tr,
    lo,
    hi,
    off,
    shift,
    n_noise,
    nbuf,
    r,
    o,
    x,
    v,
    u,
    dp,
    logw,
    contact,
    cfg,
    theta,
    compliant,
    input_noise,
    state_noise,
    projection,
    force_state,
    mapped,
):  # type: ignore[no-untyped-def]
    """Propagate and weight particles lo … hi−1 of trial tr in place (the model step, eqs. 10–12).

    Particle i uses the normals nbuf[i − off, :n_noise]. The previous step's normalisation
    ``shift`` is applied first; a NaN log-weight becomes -inf. Elementwise only (no reduction,
    no call), so the compiler vectorises it. Returns how many particles have a log-likelihood
    increment ≥ _UNDERFLOW (none: the filter has lost track).

    ``mapped``: each particle carries its own wall, K and C in ``theta`` (N_MAP + 1, T, N) and
    its reach is updated (+inf once it touches); otherwise they are the constants of ``cfg`` (and
    ``theta`` is not read).
    """
    h = cfg[DT]
    m = cfg[MASS]
    wall0 = cfg[WALL]
    k0 = cfg[STIFFNESS]
    c0 = cfg[DAMPING]
    has_obs = o == o  # NaN means no position observation this step
    # reciprocals of the likelihood widths: a division per particle would cost more than the rest
    inv_o = 1.0 / cfg[SIG_O]
    inv_ft = 1.0 / cfg[SIG_FT]
    inv_pw = 1.0 / cfg[PROJ_W]
    h2m = h * h / m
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
        if mapped:
            wall = theta[WALL_ROW, tr, i]
            kk = theta[STIFFNESS_ROW, tr, i]
            cc = theta[DAMPING_ROW, tr, i]
            # where this step's contact check runs (the rigid LCP: the free prediction)
            trig = x[tr, i] if compliant else x[tr, i] + h * v[tr, i] + h2m * ui  # as _rigid_force
            reach = max(theta[REACH, tr, i], trig)
        else:
            wall = wall0
            kk = k0
            cc = c0
        xi = x[tr, i]
        vi = v[tr, i]
        if compliant:
            lam, d = _compliant_force(xi, dp[tr, i], kk, cc, h, wall)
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
        touching = _in_contact(xn, lam, wall, cfg[EPS])
        contact[tr, i] = touching
        if mapped:
            theta[REACH, tr, i] = np.inf if touching else reach
        inc = 0.0
        if has_obs:
            z = (o - xn) * inv_o
            inc -= 0.5 * z * z
        if force_state:
            z = (r - ui) * inv_ft
            inc -= 0.5 * z * z
        if projection:
            z = _pjpf_distance(xn, lam, compliant and cfg[PJPF_GAP] == 0.0, h, m, wall, kk) * inv_pw
            inc -= 0.5 * z * z
        alive += inc >= _UNDERFLOW
        lw = (logw[tr, i] - shift) + inc
        if lw != lw:
            lw = -np.inf  # a NaN particle is dead
        logw[tr, i] = lw
    return alive


# The arguments of a move, before the flags (the flags and ``mapped`` follow).
_MOVE_ARGS: tuple[str, ...] = tuple("tr lo hi off shift n_noise nbuf r o x v u dp logw contact cfg theta".split())
_FLAGS = ("input_noise", "state_noise", "projection", "force_state")


def move_dispatch_source(variants: Iterable[Variant]) -> str:
    """The source of ``_move_variant``, generated from the variant declarations
    (:data:`csfilter.variants.VARIANTS`): for every variant, contact model and wall mode it is
    ``specialised`` for, a branch that calls :func:`_move` with that variant's flags, its number
    of normals and the model as constants, so that numba compiles a loop of its own for it
    (numba specialises a call on its constant arguments and drops the branches they decide);
    any other combination runs the general loop, with the flags as values."""
    head = ", ".join((*_MOVE_ARGS, "compliant", *_FLAGS, "mapped"))
    lines = [
        f"def _move_variant({head}):",
        '    """:func:`_move` with the flags of a declared variant as constants (generated by',
        '    csfilter._kernels.move_dispatch_source from csfilter.variants.VARIANTS)."""',
    ]
    for v in variants:
        for mode in v.specialised:
            mapped = mode == "estimated"
            for compliant, model in ((False, "rigid"), (True, "compliant")):
                want = (compliant, *v.flags, mapped)
                cond = " and ".join(
                    n if on else f"not {n}" for n, on in zip(("compliant", *_FLAGS, "mapped"), want, strict=True)
                )
                args = ", ".join(str(v.noise_dims) if a == "n_noise" else a for a in _MOVE_ARGS)
                lines.append(f"    if {cond}:  # {v.name}/{model}, wall {mode}")
                lines.append(f"        return _move({args}, {', '.join(map(str, want))})")
    rest = ", ".join((*_MOVE_ARGS, "compliant", *_FLAGS))
    lines.append("    if mapped:")
    lines.append(f"        return _move({rest}, True)")
    lines.append(f"    return _move({rest}, False)")
    return "\n".join(lines) + "\n"


_move_variant = generated_kernel(
    move_dispatch_source(VARIANTS.values()), "_move_variant", globals(), **_OPTS, inline="always"
)


@kernel(**_OPTS, inline="always")
def _first_max(logw, tr, lo, hi, top):  # type: ignore[no-untyped-def]
    """max(top, logw[tr, lo:hi]) scanning in order (the first of equal values wins)."""
    for i in range(np.uint64(lo), np.uint64(hi)):
        if logw[tr, i] > top:
            top = logw[tr, i]
    return top


@kernel(**_OPTS, inline="always")
def _block_weights(logw, tr, lo, hi, top, scale, w, off):  # type: ignore[no-untyped-def]
    """w[i − off] = exp(logw[tr, i] − top)·scale for lo ≤ i < hi (vectorised)."""
    uoff = np.uint64(off)
    for i in range(np.uint64(lo), np.uint64(hi)):
        w[i - uoff] = _exp(logw[tr, i] - top) * scale


@kernel(**_OPTS, inline="always")
def _block_sums(tr, lo, hi, w, x, v, u, contact, force_state):  # type: ignore[no-untyped-def]
    """(Σw, Σw², Σw·x, Σw·v, Σw·u (FSPF; else 0), Σw·contact) over particles lo … hi−1, whose
    weights are w[0 … hi−lo−1], each summed in particle order."""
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


@kernel(**_OPTS, inline="always")
def _block_m2(tr, lo, hi, w, x, mean):  # type: ignore[no-untyped-def]
    """Σw·(x − mean)² over particles lo … hi−1 (weights w[0 …]), in particle order."""
    s = 0.0
    uoff = np.uint64(lo)
    for i in range(np.uint64(lo), np.uint64(hi)):
        d = x[tr, i] - mean
        s += w[i - uoff] * d * d
    return s


@kernel(**_OPTS, inline="always")
def _fold(tr, lo, hi, ref, logw, x, v, u, contact, wblk, force_state, sw, sw2, mx, m2, sv, su, sc):  # type: ignore[no-untyped-def]
    """Fold particles lo … hi−1 (one block) into a chunk's running statistics, with weights
    w = exp(lw − ref) (vectorised ``_exp``, into wblk): the block's sums, its weighted mean and
    squared deviations from it (computed while the block is in cache), merged with Chan's
    formula: for weights W, W_b, means μ, μ_b and δ = μ_b − μ, μ ← μ + δ·W_b/(W + W_b) and
    M2 ← M2 + M2_b + δ²·W·W_b/(W + W_b). A block whose weights are all 0 adds nothing."""
    _block_weights(logw, tr, lo, hi, ref, 1.0, wblk, lo)
    bw, bw2, bx, bv, bu, bc = _block_sums(tr, lo, hi, wblk, x, v, u, contact, force_state)
    if not bw > 0.0:
        return sw, sw2, mx, m2, sv, su, sc
    bmean = bx / bw
    bm2 = _block_m2(tr, lo, hi, wblk, x, bmean)
    tot = sw + bw
    d = bmean - mx
    f = bw / tot
    return tot, sw2 + bw2, mx + d * f, m2 + bm2 + d * d * sw * f, sv + bv, su + bu, sc + bc


@kernel(**_OPTS, inline="always")
def _store(cstat, c, top, sw, sw2, mx, m2, sv, su, sc, alive):  # type: ignore[no-untyped-def]
    cstat[c, C_TOP] = top
    cstat[c, C_SW] = sw
    cstat[c, C_SW2] = sw2
    cstat[c, C_MX] = mx
    cstat[c, C_M2] = m2
    cstat[c, C_SV] = sv
    cstat[c, C_SU] = su
    cstat[c, C_SC] = sc
    cstat[c, C_ALIVE] = alive


# A chunk summed relative to log-weight 0 whose Σw falls below this is summed again relative to
# its largest log-weight (so that Σw² cannot underflow: Σw² ≥ (Σw)²/CHUNK stays a normal float64).
_SW_SAFE = 1e-140


@kernel(**_OPTS, _nrt=False)
def _chunk_stats(tr, c, lo, hi, logw, x, v, u, contact, wblk, force_state, alive, cstat):  # type: ignore[no-untyped-def]
    """cstat[c] from the current log-weights of chunk c (particles lo … hi−1), relative to the
    chunk's largest log-weight m (C_TOP = m; −inf if every particle is dead)."""
    m = _first_max(logw, tr, lo, hi, -np.inf)
    sw = 0.0
    sw2 = 0.0
    mx = 0.0
    m2 = 0.0
    sv = 0.0
    su = 0.0
    sc = 0.0
    if m > -np.inf:
        for b0 in range(lo, hi, BLOCK):
            sw, sw2, mx, m2, sv, su, sc = _fold(
                tr, b0, min(hi, b0 + BLOCK), m, logw, x, v, u, contact, wblk, force_state, sw, sw2, mx, m2, sv, su, sc
            )
    _store(cstat, c, m, sw, sw2, mx, m2, sv, su, sc, alive)


@kernel(**_OPTS, _nrt=False)
def _chunk(
    tr,
    c,
    lo,
    hi,
    shift,
    n_noise,
    noise_rng,
    nbuf,
    wblk,
    r,
    o,
    x,
    v,
    u,
    dp,
    logw,
    contact,
    cfg,
    theta,
    compliant,
    input_noise,
    state_noise,
    projection,
    force_state,
    mapped,
    cstat,
):  # type: ignore[no-untyped-def]
    """One step of chunk c (particles lo … hi−1) of trial tr, block by block while each block is
    in cache: draw its normals, move and weight its particles, fold them into the chunk's
    statistics (:func:`_fold`); then cstat[c] ← them (C_*). nbuf (BLOCK, ≥ n_noise) and wblk
    (BLOCK,) are this chunk's own scratch.

    The weights are summed relative to log-weight 0, with no pass for the maximum: the
    log-weights a step starts from are normalised (≤ 0, their exponentials sum to 1) and every
    increment is a log-likelihood without its constant (≤ 0), so no weight exceeds 1. A chunk
    whose every weight is tiny (Σw < _SW_SAFE: the observation is far from all its particles) or
    not finite (log-weights set from outside) is summed again relative to its own maximum."""
    sw = 0.0
    sw2 = 0.0
    mx = 0.0
    m2 = 0.0
    sv = 0.0
    su = 0.0
    sc = 0.0
    alive = 0
    for b0 in range(lo, hi, BLOCK):
        b1 = min(hi, b0 + BLOCK)
        _draw(noise_rng, nbuf, b1 - b0, n_noise)
        alive += _move_variant(
            tr,
            b0,
            b1,
            b0,
            shift,
            n_noise,
            nbuf,
            r,
            o,
            x,
            v,
            u,
            dp,
            logw,
            contact,
            cfg,
            theta,
            compliant,
            input_noise,
            state_noise,
            projection,
            force_state,
            mapped,
        )
        sw, sw2, mx, m2, sv, su, sc = _fold(
            tr, b0, b1, 0.0, logw, x, v, u, contact, wblk, force_state, sw, sw2, mx, m2, sv, su, sc
        )
    if sw >= _SW_SAFE and sw < np.inf:
        _store(cstat, c, 0.0, sw, sw2, mx, m2, sv, su, sc, alive)
    else:
        _chunk_stats(tr, c, lo, hi, logw, x, v, u, contact, wblk, force_state, alive, cstat)


@kernel(**_OPTS)
def _chunks_serial(
    tr,
    shift,
    n_noise,
    noise_rngs,
    rng0,
    nbuf,
    wblk,
    r,
    o,
    x,
    v,
    u,
    dp,
    logw,
    contact,
    cfg,
    theta,
    compliant,
    input_noise,
    state_noise,
    projection,
    force_state,
    mapped,
    cstat,
):  # type: ignore[no-untyped-def]
    """:func:`_chunk` for every chunk of trial tr, one after another; noise_rngs[rng0 + c] is chunk c's stream."""
    n = x.shape[1]
    for c in range((n + CHUNK - 1) // CHUNK):
        _chunk(
            tr,
            c,
            c * CHUNK,
            min(n, (c + 1) * CHUNK),
            shift,
            n_noise,
            noise_rngs[rng0 + c],
            nbuf[c],
            wblk[c],
            r,
            o,
            x,
            v,
            u,
            dp,
            logw,
            contact,
            cfg,
            theta,
            compliant,
            input_noise,
            state_noise,
            projection,
            force_state,
            mapped,
            cstat,
        )


@kernel(**_OPTS, parallel=True)
def _chunks_parallel(
    tr,
    shift,
    n_noise,
    noise_rngs,
    rng0,
    nbuf,
    wblk,
    r,
    o,
    x,
    v,
    u,
    dp,
    logw,
    contact,
    cfg,
    theta,
    compliant,
    input_noise,
    state_noise,
    projection,
    force_state,
    mapped,
    cstat,
):  # type: ignore[no-untyped-def]
    """:func:`_chunks_serial` with the chunks spread over numba's threads, handed out one at a time
    (a thread that another process slows down takes fewer chunks) when the caller sets numba's
    parallel chunk size to 1 (``numba.parallel_chunksize(1)``: set from Python, because a kernel
    that sets it itself cannot be cached). Same results."""
    n = x.shape[1]
    for c in prange((n + CHUNK - 1) // CHUNK):
        _chunk(
            tr,
            c,
            c * CHUNK,
            min(n, (c + 1) * CHUNK),
            shift,
            n_noise,
            noise_rngs[rng0 + c],
            nbuf[c],
            wblk[c],
            r,
            o,
            x,
            v,
            u,
            dp,
            logw,
            contact,
            cfg,
            theta,
            compliant,
            input_noise,
            state_noise,
            projection,
            force_state,
            mapped,
            cstat,
        )


@kernel(**_OPTS, parallel=True)
def _weights_parallel(tr, logw, top, scale, wbuf):  # type: ignore[no-untyped-def]
    """wbuf[i] = exp(logw[tr, i] − top)·scale, the chunks on numba's threads."""
    n = wbuf.shape[0]
    for c in prange((n + CHUNK - 1) // CHUNK):
        _block_weights(logw, tr, c * CHUNK, min(n, (c + 1) * CHUNK), top, scale, wbuf, 0)


@kernel(**_OPTS, inline="always")
def _combine(cstat, n_chunks):  # type: ignore[no-untyped-def]
    """The trial's statistics from its chunks', in chunk order: (top, Σw, Σw², mean x, Σw·(x − mean)²,
    Σw·v, Σw·u, Σw·contact, alive) with w = exp(lw − top), top the largest log-weight. Each chunk's
    sums are rescaled by exp(m_c − top) and merged with Chan's formula (as :func:`_chunk`)."""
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
    return top, sw, sw2, mx, m2, sv, su, sc, alive


@kernel(**_OPTS)
def _weights(tr, logw, top, scale, wbuf, par):  # type: ignore[no-untyped-def]
    """wbuf[i] = exp(logw[tr, i] − top)·scale for the whole trial."""
    if par:
        _weights_parallel(tr, logw, top, scale, wbuf)
    else:
        _block_weights(logw, tr, 0, wbuf.shape[0], top, scale, wbuf, 0)


@kernel(**_OPTS)
def _map_value(phi, lo, hi, logit):  # type: ignore[no-untyped-def]
    """A map parameter from its transformed value: lo + (hi − lo)·σ(φ) on a bounded support, else φ."""
    if logit:
        return lo + (hi - lo) / (1.0 + math.exp(-phi))
    return phi


@kernel(**_OPTS)
def _map_range(tr, theta, mcfg, qlo, qhi):  # type: ignore[no-untyped-def]
    """qlo[j], qhi[j] ← the smallest and largest value of each estimated map parameter over the
    particles of trial tr. The values change only when the particles are resampled and moved, so
    this runs at the start of a block and after each resampling, not every step."""
    n = theta.shape[2]
    for j in range(N_MAP):
        if mcfg[M_EST + j] < 0.5:
            continue
        lo = np.inf
        hi = -np.inf
        for i in range(n):
            t = theta[j, tr, i]
            lo = min(lo, t)
            hi = max(hi, t)
        qlo[j] = lo
        qhi[j] = hi


@kernel(**_OPTS)
def _map_stats(tr, theta, wbuf, sw, cfg, mcfg, hist, o_, col, qlo, qhi):  # type: ignore[no-untyped-def]
    """Weighted posterior of each map parameter into o_[col …]: per parameter MAP_STATS (mean,
    std, then the MAP_QUANTILES from a weighted histogram of N_BINS bins over [qlo, qhi], the
    range of the particles' values, linear within a bin). One pass: the moments are summed
    relative to qlo, so the variance does not cancel. wbuf (N,) holds the unnormalised weights,
    sw their sum. A parameter that is not estimated is reported as a point."""
    n = wbuf.shape[0]
    for j in range(N_MAP):
        base = col + N_MAP_STATS * j
        if mcfg[M_EST + j] < 0.5:
            val = cfg[WALL] if j == WALL_ROW else (cfg[STIFFNESS] if j == STIFFNESS_ROW else cfg[DAMPING])
            o_[base] = val
            o_[base + 1] = 0.0
            for q in range(len(MAP_QUANTILES)):
                o_[base + 2 + q] = val
            continue
        lo = qlo[j]
        span = qhi[j] - lo
        scale = N_BINS / span if span > 0.0 else 0.0
        for b in range(N_BINS):
            hist[b] = 0.0
        s1 = 0.0
        s2 = 0.0
        for i in range(n):
            w = wbuf[i]
            d = theta[j, tr, i] - lo
            s1 += w * d
            s2 += w * d * d
            hist[min(int(d * scale), N_BINS - 1)] += w
        m1 = s1 / sw
        o_[base] = lo + m1
        o_[base + 1] = math.sqrt(max(s2 / sw - m1 * m1, 0.0))
        if not span > 0.0:
            for q in range(len(MAP_QUANTILES)):
                o_[base + 2 + q] = lo
            continue
        below = 0.0  # weight in the bins before b
        b = 0
        for q in range(len(MAP_QUANTILES)):
            target = MAP_QUANTILES[q] * sw
            while b < N_BINS - 1 and below + hist[b] < target:
                below += hist[b]
                b += 1
            frac = (target - below) / hist[b] if hist[b] > 0.0 else 0.5
            o_[base + 2 + q] = lo + (b + min(max(frac, 0.0), 1.0)) / scale


# Wichura's algorithm AS 241 (PPND16): the standard normal quantile to about 1e-16.
_AS241_A = (
    3.387132872796366608,
    133.14166789178437745,
    1971.5909503065514427,
    13731.693765509461125,
    45921.953931549871457,
    67265.770927008700853,
    33430.575583588128105,
    2509.0809287301226727,
)
_AS241_B = (
    1.0,
    42.313330701600911252,
    687.1870074920579083,
    5394.1960214247511077,
    21213.794301586595867,
    39307.89580009271061,
    28729.085735721942674,
    5226.495278852545925,
)
_AS241_C = (
    1.42343711074968357734,
    4.6303378461565452959,
    5.7694972214606914055,
    3.64784832476320460504,
    1.27045825245236838258,
    0.24178072517745061177,
    0.0227238449892691845833,
    7.7454501427834140764e-4,
)
_AS241_D = (
    1.0,
    2.05319162663775882187,
    1.6763848301838038494,
    0.68976733498510000455,
    0.14810397642748007459,
    0.0151986665636164571966,
    5.475938084995344946e-4,
    1.05075007164441684324e-9,
)
_AS241_E = (
    6.6579046435011037772,
    5.4637849111641143699,
    1.7848265399172913358,
    0.29656057182850489123,
    0.026532189526576123093,
    0.0012426609473880784386,
    2.71155556874348757815e-5,
    2.01033439929228813265e-7,
)
_AS241_F = (
    1.0,
    0.59983220655588793769,
    0.13692988092273580531,
    0.0148753612908506148525,
    7.868691311456132591e-4,
    1.8463183175100546818e-5,
    1.4215117583164458887e-7,
    2.04426310338993978564e-15,
)


@kernel(**_OPTS)
def _poly(c, x):  # type: ignore[no-untyped-def]
    """c[0] + c[1]·x + … + c[7]·x⁷ (Horner)."""
    r = c[7]
    for k in range(6, -1, -1):
        r = r * x + c[k]
    return r


@kernel(**_OPTS)
def _ndtri(p):  # type: ignore[no-untyped-def]
    """Φ⁻¹(p), the standard normal quantile, 0 < p < 1 (AS 241)."""
    q = p - 0.5
    if abs(q) <= 0.425:
        r = 0.180625 - q * q
        return q * _poly(_AS241_A, r) / _poly(_AS241_B, r)
    r = p if q < 0.0 else 1.0 - p
    r = math.sqrt(-math.log(r))
    if r <= 5.0:
        r -= 1.6
        z = _poly(_AS241_C, r) / _poly(_AS241_D, r)
    else:
        r -= 5.0
        z = _poly(_AS241_E, r) / _poly(_AS241_F, r)
    return -z if q < 0.0 else z


@kernel(**_OPTS)
def _ncdf(z):  # type: ignore[no-untyped-def]
    """Φ(z)."""
    return 0.5 * math.erfc(-z / math.sqrt(2.0))


@kernel(**_OPTS)
def _prior_draw(j, lower, mcfg, rng):  # type: ignore[no-untyped-def]
    """One draw of map parameter j from its prior truncated to [max(lo, lower), hi]."""
    lo = max(mcfg[M_LO + j], lower)
    hi = mcfg[M_HI + j]
    if mcfg[M_KIND + j] > 0.5:  # uniform
        return lo + (hi - lo) * rng.random()
    mean = mcfg[M_MEAN + j]
    std = mcfg[M_STD + j]
    a = (lo - mean) / std
    b = (hi - mean) / std
    if a < -3.0 and b > 3.0:  # mild truncation: rejection (accepts with probability > 0.997)
        while True:
            value = mean + std * rng.standard_normal()
            if lo <= value <= hi:
                return value
    u = rng.random()
    if a > 0.0:  # far in the upper tail: work with upper-tail probabilities, Φ(−z)
        pa = _ncdf(-a)
        pb = _ncdf(-b)
        z = -_ndtri(pb + u * (pa - pb))
    else:
        pa = _ncdf(a)
        pb = _ncdf(b)
        z = _ndtri(pa + u * (pb - pa))
    return min(max(mean + std * z, lo), hi)


@kernel(**_OPTS)
def _map_moments(tr, theta, phi, wbuf, mcfg, mstat):  # type: ignore[no-untyped-def]
    """Weighted mean and std of each estimated transformed parameter → mstat (N_MAP, 2), over the
    particles the Liu–West kernel will move: all of them, or (resample–move) those that have
    touched their wall. One pass, the sums taken relative to the first particle's value so that
    the variance does not cancel. A parameter with no such particle gets std 0."""
    n = wbuf.shape[0]
    only_touched = mcfg[M_METHOD] == MOVE_RESAMPLE_MOVE
    for j in range(N_MAP):
        if mcfg[M_EST + j] < 0.5:
            continue
        ref = phi[j, tr, 0]
        sw = 0.0
        s1 = 0.0
        s2 = 0.0
        for i in range(n):
            w = 0.0 if only_touched and theta[REACH, tr, i] < np.inf else wbuf[i]
            d = phi[j, tr, i] - ref
            sw += w
            s1 += w * d
            s2 += w * d * d
        if not sw > 0.0:
            mstat[j, 0] = 0.0
            mstat[j, 1] = 0.0
            continue
        m1 = s1 / sw
        mstat[j, 0] = ref + m1
        mstat[j, 1] = math.sqrt(max(s2 / sw - m1 * m1, 0.0))


@kernel(**_OPTS)
def _map_move(tr, theta, phi, x, v, dp, contact, map_rng, cfg, mcfg, mstat, compliant, qlo, qhi):  # type: ignore[no-untyped-def]
    """Move every estimated map parameter after resampling, so that copies become diverse again.
    Draws come from ``map_rng``, parameter-major, then particle.

    Resample–move (Gilks & Berzuini 2001): a particle that has not touched its wall gets a fresh
    draw from its exact conditional, the prior truncated to [reach, ∞) for the wall and the prior
    for K and C (which its path does not depend on): a Gibbs move on a sufficient statistic of
    its path (Storvik 2002, Fearnhead 2002), which leaves the posterior invariant. Once it has
    touched, its path pins its wall and that conditional is a point; it then takes the Liu–West
    kernel move, as every particle does with ``MOVE_LIU_WEST``:

    Liu–West (Liu & West 2001): φ ← a·φ + (1 − a)·φ̄ + h·s·z, z ~ N(0, 1), with φ̄, s the
    weighted mean and std before resampling (mstat). The shrinkage keeps the cloud's mean and
    variance, so the jitter that restores diversity does not inflate the posterior.

    A particle in contact keeps its gap to its wall: its position moves with the wall. While it
    touches, its position is set by its wall (rigid: x = x_w); moving the wall alone would put it
    inside the wall or off it, and the rigid step throws a penetrating particle back with
    v = −Δ/h, so only walls moved away from the palm would survive and the map would drift. A free
    particle keeps its position; a compliant one's stored penetration is recomputed for its new wall.

    qlo, qhi ← the range of the new values (as :func:`_map_range`)."""
    n = x.shape[1]
    a = mcfg[M_A]
    hs = mcfg[M_HS]
    gibbs = mcfg[M_METHOD] == MOVE_RESAMPLE_MOVE
    for j in range(N_MAP):
        if mcfg[M_EST + j] < 0.5:
            continue
        vlo = np.inf
        vhi = -np.inf
        centre = (1.0 - a) * mstat[j, 0]
        spread = hs * mstat[j, 1]
        lo = mcfg[M_LO + j]
        hi = mcfg[M_HI + j]
        logit = mcfg[M_TRANSFORM + j] > 0.5
        for i in range(n):
            reach = theta[REACH, tr, i]
            if gibbs and reach < np.inf:
                value = _prior_draw(j, reach if j == WALL_ROW else -np.inf, mcfg, map_rng)
                if logit:
                    f = min(max((value - lo) / (hi - lo), 1e-12), 1.0 - 1e-12)
                    phi[j, tr, i] = math.log(f) - math.log1p(-f)
                    value = _map_value(phi[j, tr, i], lo, hi, True)
                else:
                    phi[j, tr, i] = value
            else:
                f = a * phi[j, tr, i] + centre + spread * map_rng.standard_normal()
                phi[j, tr, i] = f
                value = _map_value(f, lo, hi, logit)
            if j == WALL_ROW:
                if contact[tr, i]:
                    x[tr, i] += value - theta[WALL_ROW, tr, i]
                elif compliant:
                    dp[tr, i] = max(0.0, x[tr, i] - cfg[DT] * v[tr, i] - value)
            theta[j, tr, i] = value
            vlo = min(vlo, value)
            vhi = max(vhi, value)
        qlo[j] = vlo
        qhi[j] = vhi


@kernel(**_OPTS)
def _trial_block(
    tr,
    x,
    v,
    u,
    dp,
    logw,
    contact,
    root,
    unique,
    reading,
    obs,
    noise_rngs,
    rng0,
    unif_rng,
    n_noise,
    n_unif,
    cfg,
    compliant,
    input_noise,
    state_noise,
    projection,
    force_state,
    scheme,
    out,
    snap,
    theta,
    phi,
    map_rng,
    mcfg,
    mapped,
    par,
    counts,
    wbuf,
    ubuf,
    nbuf,
    wblk,
    cstat,
    hist,
    mstat,
):  # type: ignore[no-untyped-def]
    """Advance trial ``tr`` by ``reading.shape[1]`` steps; chunk c draws from ``noise_rngs[rng0 + c]``.
    Scratch: counts, wbuf (N,), ubuf (n_unif,), nbuf (chunks, BLOCK, ≥ n_noise), wblk (chunks,
    BLOCK), cstat (chunks, N_CSTAT), hist (N_BINS,), mstat (N_MAP, 2). ``par``: the chunks of
    each step on numba's threads."""
    n = x.shape[1]
    n_chunks = (n + CHUNK - 1) // CHUNK
    par = par and n_chunks > 1
    n_steps = reading.shape[1]
    do_snap = snap.shape[0] > 0
    log_n = math.log(n)
    shift = 0.0  # pending normalisation of logw
    log_norm_o = math.log(cfg[SIG_O] * _SQRT_2PI)
    log_norm_in = math.log(cfg[SIG_FT] * _SQRT_2PI) if force_state else 0.0
    qlo = np.zeros(N_MAP)
    qhi = np.zeros(N_MAP)
    if mapped:
        _map_range(tr, theta, mcfg, qlo, qhi)
    # one chunk (the usual case): its stream and scratch looked up once, not at every step
    rng_first = noise_rngs[rng0]
    nbuf_first = nbuf[0]
    wblk_first = wblk[0]
    for s in range(n_steps):
        r = reading[tr, s]
        o = obs[tr, s]
        if n_chunks == 1:
            _chunk(
                tr,
                0,
                0,
                n,
                shift,
                n_noise,
                rng_first,
                nbuf_first,
                wblk_first,
                r,
                o,
                x,
                v,
                u,
                dp,
                logw,
                contact,
                cfg,
                theta,
                compliant,
                input_noise,
                state_noise,
                projection,
                force_state,
                mapped,
                cstat,
            )
        elif par:
            _chunks_parallel(
                tr,
                shift,
                n_noise,
                noise_rngs,
                rng0,
                nbuf,
                wblk,
                r,
                o,
                x,
                v,
                u,
                dp,
                logw,
                contact,
                cfg,
                theta,
                compliant,
                input_noise,
                state_noise,
                projection,
                force_state,
                mapped,
                cstat,
            )
        else:
            _chunks_serial(
                tr,
                shift,
                n_noise,
                noise_rngs,
                rng0,
                nbuf,
                wblk,
                r,
                o,
                x,
                v,
                u,
                dp,
                logw,
                contact,
                cfg,
                theta,
                compliant,
                input_noise,
                state_noise,
                projection,
                force_state,
                mapped,
                cstat,
            )
        shift = 0.0
        top, sw, sw2, mean_x, m2, sv, su, sc, alive = _combine(cstat, n_chunks)
        reset = 0.0
        if not (top > -np.inf and top < np.inf):
            # Every weight vanished (all -inf or NaN): keep the particles, restart uniform weights.
            for i in range(n):
                logw[tr, i] = 0.0
            for c in range(n_chunks):
                _chunk_stats(
                    tr, c, c * CHUNK, min(n, (c + 1) * CHUNK), logw, x, v, u, contact, wblk[c], force_state, 0, cstat
                )
            top, sw, sw2, mean_x, m2, sv, su, sc, _ = _combine(cstat, n_chunks)
            reset = 1.0
        ess = sw * sw / sw2
        resample = ess < cfg[ESS_FRAC] * n
        o_ = out[tr, s]
        # the increments leave out the Gaussian densities' constants: add them back
        log_ev = top + math.log(sw) - (log_norm_o if o == o else 0.0) - log_norm_in if reset == 0.0 else -np.inf
        o_[N_OUT] = log_ev
        normalised = resample or do_snap
        if mapped:
            _weights(tr, logw, top, 1.0, wbuf, par)
            _map_stats(tr, theta, wbuf, sw, cfg, mcfg, hist, o_, N_OUT + N_EXTRA, qlo, qhi)
            if normalised:
                inv = 1.0 / sw
                for i in range(n):
                    wbuf[i] *= inv
        elif normalised:
            _weights(tr, logw, top, 1.0 / sw, wbuf, par)
        if not resample:
            shift = top + math.log(sw)
        o_[0] = mean_x
        o_[1] = sv / sw
        o_[2] = su / sw if force_state else r
        o_[3] = math.sqrt(m2 / sw)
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
                if mapped:
                    for j in range(N_MAP):
                        snap[tr, s, i, 4 + j] = theta[j, tr, i]
        if resample:
            # the uniforms of a resampling, from the trial's own stream (drawn only when it resamples)
            for j in range(n_unif):
                ubuf[j] = unif_rng.random()
            map_move = mapped and mcfg[M_METHOD] != MOVE_NAIVE
            if map_move:
                _map_moments(tr, theta, phi, wbuf, mcfg, mstat)
            _counts(wbuf, ubuf, scheme, counts)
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
                    if mapped:
                        for k in range(N_MAP):
                            if mcfg[M_EST + k] > 0.5:  # the other rows hold the known value everywhere
                                theta[k, tr, i] = theta[k, tr, j]
                                phi[k, tr, i] = phi[k, tr, j]
                        theta[REACH, tr, i] = theta[REACH, tr, j]
            if map_move:
                _map_move(tr, theta, phi, x, v, dp, contact, map_rng, cfg, mcfg, mstat, compliant, qlo, qhi)
            elif mapped:
                _map_range(tr, theta, mcfg, qlo, qhi)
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
def pf_block(
    lo,
    hi,
    x,
    v,
    u,
    dp,
    logw,
    contact,
    root,
    unique,
    reading,
    obs,
    noise_rngs,
    unif_rngs,
    n_noise,
    n_unif,
    cfg,
    compliant,
    input_noise,
    state_noise,
    projection,
    force_state,
    scheme,
    out,
    snap,
    theta,
    phi,
    map_rngs,
    mcfg,
    mapped,
    par,
    counts,
    wbuf,
    ubuf,
    nbuf,
    wblk,
    cstat,
):  # type: ignore[no-untyped-def]
    """Advance trials lo … hi−1 by ``reading.shape[1]`` steps, one after another.

    Shapes: x, v, u, dp, logw, contact (T, N); root (T, N) int32, each particle's initial
    ancestor (0 … N−1); unique (T,); reading, obs (T, S);
    out (T, S, N_OUT + N_EXTRA [+ N_MAP·N_MAP_STATS if mapped]); snap (T, S, N, 4 [+ N_MAP]) or
    (0, 0, 0, 0). ``noise_rngs``: a typed list of T × chunks generators, trial-major (trial t's
    chunk c at t·chunks + c; chunks = ⌈N / CHUNK⌉); each step of a chunk draws ``n_noise``
    normals per particle, particle-major. ``unif_rngs``: T generators, ``n_unif`` uniforms per
    resampling. ``mapped``: theta (N_MAP + 1, T, N) each particle's map parameters and its
    reach, phi (N_MAP, T, N) the transformed parameters (mcfg says which are estimated and how);
    a resampling step then draws the map moves from ``map_rngs[tr]``, a separate stream, so a
    known-map run draws exactly what it always drew. Otherwise theta and phi are not read.
    ``par``: spread each step's chunks over numba's threads (one trial with many particles).
    Scratch (see :func:`scratch`): counts, wbuf (N,), ubuf (n_unif,), nbuf (chunks, BLOCK, ≥ 1),
    wblk (chunks, BLOCK), cstat (chunks, N_CSTAT). State arrays change in place.
    """
    n = x.shape[1]
    n_chunks = (n + CHUNK - 1) // CHUNK
    hist = np.empty(N_BINS)
    mstat = np.zeros((N_MAP, 2))
    for tr in range(lo, hi):
        map_rng = map_rngs[tr] if mapped else unif_rngs[tr]  # the latter is never drawn from
        _trial_block(
            tr,
            x,
            v,
            u,
            dp,
            logw,
            contact,
            root,
            unique,
            reading,
            obs,
            noise_rngs,
            tr * n_chunks,
            unif_rngs[tr],
            n_noise,
            n_unif,
            cfg,
            compliant,
            input_noise,
            state_noise,
            projection,
            force_state,
            scheme,
            out,
            snap,
            theta,
            phi,
            map_rng,
            mcfg,
            mapped,
            par,
            counts,
            wbuf,
            ubuf,
            nbuf,
            wblk,
            cstat,
            hist,
            mstat,
        )


def scratch(n: int, n_noise: int, n_unif: int) -> tuple[np.ndarray, ...]:
    """The working arrays :func:`pf_block` needs for trials of ``n`` particles (reused from call to
    call): counts (N,) int64, wbuf (N,), ubuf (n_unif,), nbuf (chunks, BLOCK, max(1, n_noise)),
    wblk (chunks, BLOCK), cstat (chunks, N_CSTAT)."""
    chunks = (n + CHUNK - 1) // CHUNK
    return (
        np.empty(n, np.int64),
        np.empty(n),
        np.empty(n_unif),
        np.empty((chunks, BLOCK, max(1, n_noise))),
        np.empty((chunks, BLOCK)),
        np.empty((chunks, N_CSTAT)),
    )


@kernel(**_OPTS)
def _generators_new(first):  # type: ignore[no-untyped-def]
    lst = List()
    lst.append(first)
    return lst


@kernel(**_OPTS)
def _generators_append(lst, g):  # type: ignore[no-untyped-def]
    lst.append(g)


@kernel(**_OPTS)
def _generators_empty(template):  # type: ignore[no-untyped-def]
    lst = List()
    lst.append(template)  # types the list
    lst.pop()
    return lst


_TEMPLATE = np.random.default_rng(0)  # only its type is used: an empty list needs an element type


def generator_list(generators: Sequence[np.random.Generator]) -> Any:
    """The generators as a numba typed list (what the kernels take), sharing their state with the
    Python objects; may be empty. Built by cached kernels: numba compiles its own typed-list
    helpers afresh in every process (about 0.5 s of CPU at each start)."""
    if not generators:
        return _generators_empty(_TEMPLATE)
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
            _pool = ThreadPoolExecutor(max_workers=threads(), thread_name_prefix="csfilter", initializer=_mark_worker)
        pool = _pool
    futures = [pool.submit(t) for t in tasks]
    return [f.result() for f in futures]


def may_use_threads() -> bool:
    """Whether a call may spread its work over threads: not on a pool thread (the pool already
    runs independent tasks side by side, one per core) and not with one thread."""
    return threads() > 1 and not getattr(_local, "worker", False)


def pf_block_chunks(args: Sequence[Any], par: bool, scratch: tuple[np.ndarray, ...]) -> None:
    """:func:`pf_block` over one trial (``args``: its arguments from ``x`` to ``mapped``), its
    chunks on numba's threads if ``par``, handed out one at a time so that a thread slowed down
    by another process takes fewer of them."""
    with numba.parallel_chunksize(1 if par else 0):
        pf_block(0, 1, *args, par, *scratch)


def pf_block_threads(args: Sequence[Any], scratches: Sequence[tuple[np.ndarray, ...]]) -> None:
    """:func:`pf_block` over all trials, the trials split into contiguous groups run on the shared
    thread pool, one group per set of scratch arrays; one wait per call. ``args``: pf_block's
    arguments from ``x`` to ``mapped``."""
    n_trials = args[0].shape[0]
    edges = np.linspace(0, n_trials, len(scratches) + 1).astype(np.int64)
    run_tasks(
        [
            functools.partial(pf_block, int(a), int(b), *args, False, *sc)
            for (a, b), sc in zip(itertools.pairwise(edges), scratches, strict=True)
        ]
    )


class ThreadChooser:
    """Chooses, block by block, whether one trial's chunks run on one thread or on all of numba's
    threads, from the measured speed of each; the results are the same either way.

    The parallel step waits for every thread once a step. When another process holds the second
    core, that wait can make a step slower than on one core, and how busy the machine is changes
    while it runs. So both ways are timed as the run goes: the steps are run in blocks of about
    WORK particle-steps; an exponential mean (weight ALPHA) of each way's seconds per
    particle-step is kept; the faster way runs, and every EXPLORE-th block the other, on a block
    a quarter as long, so that a change in the machine's load shows within a few blocks at a cost
    of about 1/(4·EXPLORE) of the run. Both cores first; one core is tried on the second block.
    """

    WORK = 4_000_000
    EXPLORE = 8
    ALPHA = 0.3

    def __init__(self) -> None:
        self.cost: dict[bool, float] = {}
        self.blocks = 0
        self.runs: dict[bool, int] = {False: 0, True: 0}

    def best(self) -> bool:
        """The way that is faster so far (both cores until one core has been measured)."""
        if False not in self.cost or True not in self.cost:
            return True
        return self.cost[True] <= self.cost[False]

    def next(self, n: int) -> tuple[bool, int]:
        """(parallel, steps) for the next block of a trial of ``n`` particles."""
        steps = max(1, self.WORK // n)
        self.blocks += 1
        if self.blocks == 2 and False not in self.cost:
            return False, max(1, steps // 4)
        best = self.best()
        if self.blocks > 2 and self.blocks % self.EXPLORE == 0:
            return not best, max(1, steps // 4)
        return best, steps

    def record(self, par: bool, seconds: float, particle_steps: int) -> None:
        """Fold one block's time into that way's mean."""
        c = seconds / max(particle_steps, 1)
        old = self.cost.get(par)
        self.cost[par] = c if old is None else old + self.ALPHA * (c - old)
        self.runs[par] += 1
