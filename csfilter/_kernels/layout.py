"""What the kernels and the engine agree on: the named bundles the compiled step passes, the
layout of its outputs and of the map, the chunk and block sizes, and the kernels' options.

No kernels here. The kernels compile these values in as constants (numba freezes globals) and
read a bundle's fields by position, so this module is part of the kernel group's key
(:func:`csfilter.kernel_cache.group_package`).

The bundles are NamedTuples: numba passes one as a struct of its fields (arrays, scalars, typed
lists), at the cost of passing the fields one by one, and a kernel reads ``params.stiffness``
as it would a local. Each field of :class:`StepParams` bears the name of its schema parameter
(:mod:`csfilter.params`), so a parameter keeps its name from the slider to the move of a
particle. The bundles are flat (no bundle holds another): numba's parallel regions rebuild a
tuple argument from its parts, one level deep.

Two rules of numba that the kernels keep (both silently wrong otherwise, numba issues #7135 and
#10338): a ``prange`` body never writes to an array it reached through a bundle's field, nor
calls an ``inline="always"`` kernel that does; it passes the bundles on to a kernel that is not
inlined, which writes as any kernel does.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np
from numpy.typing import NDArray

# ``error_model="numpy"`` drops Python's zero-division checks, which block vectorisation; no
# divisor here can be zero (σ's, m, h are validated > 0, Σw ≥ 1 after the max shift), and it
# changes no value. ``nogil`` lets trial groups run on threads. Every kernel is declared with
# ``kernel`` (csfilter.kernel_cache): numba.njit with a cache that is compiled under a file lock
# and checked before it is loaded. ``inline="always"`` (numba inlines the function's body where
# it is called) goes on the small helpers of the per-step path: a call that is not inlined costs
# about 10 ns per array it is passed (reference counting), which for a step of a few hundred
# particles is more than their work.
OPTS: dict[str, Any] = {"error_model": "numpy", "nogil": True}

# --------------------------------------------------------------------------- outputs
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
# Their columns, by name.
(
    OUT_MEAN_X,
    OUT_MEAN_V,
    OUT_MEAN_U,
    OUT_STD_X,
    OUT_CONFIDENCE,
    OUT_ESS,
    OUT_RESAMPLED,
    OUT_RESET,
    OUT_LOST,
    OUT_UNIQUE,
) = range(N_OUT)
SNAP_FIELDS: tuple[str, ...] = ("x", "v", "weight", "contact")
# Written after OUT_FIELDS by every filter: log p̂(o_s | o_1 … o_{s−1}) = log Σ_i W_i·p(o_s | particle i),
# the step's factor of the particle estimate of the evidence (marginal likelihood; its product over
# steps is unbiased), −inf after a reset. FSPF's includes the F/T reading's density; PJPF's its
# unnormalised constraint factor.
EXTRA_FIELDS: tuple[str, ...] = ("log_evidence",)
N_EXTRA = len(EXTRA_FIELDS)
OUT_LOG_EVIDENCE = N_OUT

# --------------------------------------------------------------------------- the map
# The map: static parameters carried per particle when the wall is estimated (``mapped``).
# ft_bias: the F/T sensor's constant offset b, subtracted from the reading r by the move (its known
# value, when not estimated, is 0: the filters' sensor is unbiased).
MAP_PARAMS: tuple[str, ...] = ("wall", "stiffness", "damping", "ft_bias")
N_MAP = len(MAP_PARAMS)
MAP_STATS: tuple[str, ...] = ("mean", "std", "q05", "q25", "q50", "q75", "q95")
MAP_QUANTILES: tuple[float, ...] = (0.05, 0.25, 0.5, 0.75, 0.95)
# Written after EXTRA_FIELDS when mapped: the weighted posterior of each map parameter (a known
# one is reported as a point: its value, std 0).
MAP_FIELDS: tuple[str, ...] = tuple(f"{p}_{st}" for p in MAP_PARAMS for st in MAP_STATS)
N_MAP_STATS = len(MAP_STATS)
OUT_MAP = N_OUT + N_EXTRA  # the first map column
# Quantiles come from a weighted histogram of N_BINS bins between the smallest and largest value
# carried by a particle, linear within a bin: exact to within (max − min)/N_BINS.
N_BINS = 128
# theta (N_THETA, T, N): rows of the map parameters of each particle (MAP_PARAMS order: the
# named rows below, also the index j of a parameter in MapPrior's arrays), then its *reach*: how
# far its contact check has got (rigid: the largest free prediction x + h·v + h²u/m, compliant:
# the largest x), +inf once it has touched its wall. A particle that has not touched is
# consistent with every wall beyond its reach and nothing else, so p(x_w | its path) is the prior
# truncated to [reach, ∞): the exact conditional the resample–move step draws from.
WALL_ROW, STIFFNESS_ROW, DAMPING_ROW, BIAS_ROW = (
    MAP_PARAMS.index(p) for p in ("wall", "stiffness", "damping", "ft_bias")
)
# How each map parameter is informed (MapPrior.contact_only): the wall, K and C only through a
# contact (a path that has not touched says nothing of them but its reach, so the resample–move
# step's exact conditional for such a particle is their prior, truncated for the wall), the F/T
# bias by every step's reading (no particle's conditional is its prior: it always takes the
# Liu–West move).
CONTACT_ONLY: tuple[bool, ...] = tuple(p != "ft_bias" for p in MAP_PARAMS)
REACH = N_MAP
# theta's last row, read only with a wall re-estimated at each contact phase (MapPrior.phase): the
# wall a particle carried when it last lifted off, the centre of its jump (NaN: no jump yet, or
# a jump that redraws the prior). A particle that has jumped and not yet touched has reach < inf.
ANCHOR = N_MAP + 1
N_THETA = N_MAP + 2
# How a wall re-estimated at each new contact phase moves (MapPrior.phase): not at all; by a
# jump N(0, jump_std²) of the wall it left; by a fresh draw of its prior.
PHASE_NONE, PHASE_JUMP, PHASE_PRIOR = 0, 1, 2
# How the map parameters move after a resampling (MapPrior.move).
MOVE_NAIVE, MOVE_LIU_WEST, MOVE_RESAMPLE_MOVE = 0, 1, 2

# --------------------------------------------------------------------------- chunks and blocks
# Particles per block: drawn, moved, weighted and summed in one go while in L1 (a block's particle
# arrays, normals and weights take about 25 kB). A block's sums are a step's unit of summation:
# the trial's sums are the blocks' combined in block order (Scratch.chunk_stats holds one row per
# block), so a result depends on BLOCK and the seed only.
BLOCK = 512
# Particles per chunk, the unit of parallel work (a multiple of BLOCK), when the caller does not
# choose: a trial's chunks are a scheduling choice only. Every draw is a pure function of its
# counter (csfilter._kernels.philox), and the sums are folded block by block in block order, so
# neither the chunk size nor the thread count changes a result. Small enough that a trial of
# 1e4 particles splits over two cores (5 chunks); one chunk costs about 1 µs of overhead a step.
CHUNK = 2048
# At most this many chunks per trial (csfilter.filters.default_chunk takes larger chunks past it): a
# chunk costs about 1 µs a step (its call and its last block's squared deviations, summed alone),
# and 128 chunks still balance two cores to within a percent. Measured at 1e6 particles on one
# thread (CPU time, interleaved, the same bits): chunks of 8,192 particles (123 chunks) took
# 0.94–0.95× the CPU time of chunks of 2,048 (489).
MAX_CHUNKS = 128
# Slots per window of a resampling's copies: the dead slots of a window and their sources are
# listed first (no branch per slot), then copied (a scheduling choice: no result depends on it).
COPY_WINDOW = 1024
# Per-block statistics of a step (last axis of Scratch.chunk_stats): the block's largest
# log-weight m (0 when summed relative to log-weight 0); with w = exp(lw − m): Σw, Σw², the
# weighted mean position, Σw·(x − mean)², Σw·v, Σw·u, Σw over the particles in contact; and how
# many particles are not lost.
C_TOP, C_SW, C_SW2, C_MX, C_M2, C_SV, C_SU, C_SC, C_ALIVE = range(9)
N_CSTAT = 9


def chunks(n: int, chunk: int = CHUNK) -> int:
    """Chunks of a trial of ``n`` particles in chunks of ``chunk`` particles (rounded up to a
    multiple of BLOCK)."""
    per = max(BLOCK, -(-chunk // BLOCK) * BLOCK)
    return max(1, (n + per - 1) // per)


def blocks(n: int) -> int:
    """Blocks of a trial of ``n`` particles."""
    return max(1, (n + BLOCK - 1) // BLOCK)


# --------------------------------------------------------------------------- bundles
class StepParams(NamedTuple):
    """The parameters the step reads, each under its name in the schema (:mod:`csfilter.params`),
    float64 throughout (the one derived field says so)."""

    dt: float  # time step h, s
    mass: float  # m, kg
    wall: float  # the known wall x_w, m
    stiffness: float  # K of the filters' compliant model, N/m
    damping: float  # C of the filters' compliant model, N·s/m
    contact_tolerance: float  # ε: a gap Ψ ≤ ε counts as contact, m
    input_noise: float  # σ_ε on the applied force (NIPF), N
    state_noise_pos: float  # σ_x on the position (NSPF, PJPF), m
    state_noise_vel: float  # σ_v on the velocity (NSPF, PJPF), m/s
    force_walk_noise: float  # σ_w of the force state's random walk (FSPF), N
    obs_noise: float  # σ_o, the position likelihood's width, m
    ft_likelihood_width: float  # σ_r, the F/T likelihood's width (FSPF), N
    projection_width: float  # w, the constraint factor's width (PJPF), m
    ess_threshold: float  # resample when ESS < this × N
    pjpf_gap: bool  # derived: pjpf_distance == "gap" (the compliant gap measured directly)
    ft_contact: bool  # derived: ft_model == "contact" (the reading is the contact force λ, the input u known)


class Method(NamedTuple):
    """How the filter proposes, weights and resamples: its variant's flags
    (:class:`csfilter.variants.Variant`), the contact model and the wall mode, which the step's
    dispatcher turns into constants; what it draws; its resampling scheme."""

    compliant: bool  # the compliant (Voigt–Kelvin) contact model, else the rigid LCP
    input_noise: bool  # noise on the applied force
    state_noise: bool  # noise on (x, v) after the transition
    projection: bool  # weight by the distance to the contact constraint
    force_state: bool  # the applied force is a state; the F/T reading observes it
    mapped: bool  # each particle carries its own wall (and K, C): MapState
    mapped_bias: bool  # with ``mapped``, the F/T bias is estimated (MapState.theta's BIAS_ROW), else 0
    noise_dims: int  # normals per particle and step
    scheme: int  # the resampling scheme's code (csfilter.resampling)
    uniforms: int  # uniforms per resampling


class Particles(NamedTuple):
    """The particles of every trial (the arrays of :class:`csfilter.filters.ParticleFilter`, by
    the same names), changed in place; (T, N) unless said."""

    x: NDArray[np.float64]  # position, m
    v: NDArray[np.float64]  # velocity, m/s
    u: NDArray[np.float64]  # applied force (FSPF's force state), N
    penetration_prev: NDArray[np.float64]  # δ of the previous step (compliant model), m
    log_weights: NDArray[np.float64]  # normalised log-weights
    contact: NDArray[np.bool_]  # in contact after the last step
    lineage: NDArray[np.int32]  # the initial particle each descends from (0 … N−1)
    unique: NDArray[np.int64]  # (T,): distinct lineages at the last resampling


class MapState(NamedTuple):
    """The map each particle carries when the wall is estimated (else shaped (·, 0, 0), unread)."""

    theta: NDArray[np.float64]  # (N_THETA, T, N): wall m, K N/m, C N·s/m, F/T bias N, the reach m, the anchor m
    phi: NDArray[np.float64]  # (N_MAP, T, N): the transformed values the Liu–West kernel moves
    # (wallstats.N_STATS, T, N): the rigid wall's sufficient statistics per particle
    # (``map_touched_move`` "gibbs", :mod:`.wallstats`), else (·, 0, 0) and unread
    stats: NDArray[np.float64]


class MapPrior(NamedTuple):
    """The map parameters' priors and how they move: per parameter, in MAP_PARAMS order, a tuple
    of N_MAP values (a few numbers: tuples pass into a kernel for less than arrays do)."""

    estimated: tuple[bool, ...]  # carried per particle (else the known value of StepParams)
    contact_only: tuple[bool, ...]  # informed only through a contact (CONTACT_ONLY), else by every step
    logit: tuple[bool, ...]  # moved as logit((θ − lo)/(hi − lo)) (a bounded support), else as θ
    uniform: tuple[bool, ...]  # a uniform prior on [lo, hi], else normal (mean, std) truncated to it
    mean: tuple[float, ...]
    std: tuple[float, ...]
    lo: tuple[float, ...]  # the support's ends (±inf for a normal wall prior)
    hi: tuple[float, ...]
    # a soft-uniform prior (core_lo < core_hi): flat on [core_lo, core_hi] with normal tails of
    # std ``std`` beyond each end, on (lo, hi) = (−inf, inf); else both 0
    core_lo: tuple[float, ...]
    core_hi: tuple[float, ...]
    move: int  # MOVE_NAIVE | MOVE_LIU_WEST | MOVE_RESAMPLE_MOVE
    shrinkage: float  # Liu–West's a
    kernel_scale: float  # Liu–West's h = sqrt(1 − a²)
    walk_std: float  # std of the wall's random walk per step, m (wall_walk_std·sqrt(dt)); 0: a static wall
    phase: int  # PHASE_NONE | PHASE_JUMP | PHASE_PRIOR: the wall re-estimated at each new contact phase
    jump_std: float  # PHASE_JUMP's jump std, m
    jump_clear: float  # how far a particle must be clear of its wall before it jumps, m (2·jump_std)


class Streams(NamedTuple):
    """The filter's random streams (csfilter._streams, csfilter._kernels.philox): each trial's
    Philox key and how many steps it has taken. A draw is Philox at counter (index, step,
    purpose << 24 | sub, 0) under its trial's key: nothing else is carried from draw to draw."""

    keys: NDArray[np.uint64]  # (T, 2) trial t's Philox key, two 32-bit words
    step: NDArray[np.int64]  # (T,) the steps trial t has taken (the counter's step word)


class Steps(NamedTuple):
    """One call's steps: what comes in and where the outputs go."""

    reading: NDArray[np.float64]  # (T, S) r_k, N
    inputs: NDArray[np.float64]  # (T, S) the known applied force u_k, N (read with ft_model "contact")
    obs: NDArray[np.float64]  # (T, S) o_{k+1}, m; NaN: no observation
    out: NDArray[np.float64]  # (T, S, N_OUT + N_EXTRA [+ N_MAP·N_MAP_STATS if mapped])
    snap: NDArray[np.float64]  # (T, S, N, 4 [+ N_MAP]) the particles after each step, or (0, 0, 0, 0)


class Scratch(NamedTuple):
    """Working arrays of one group of trials run one after another (reused from call to call)."""

    counts: NDArray[np.int32]  # (N,) copies per particle at a resampling
    weights: NDArray[np.float64]  # (N,) a step's weights
    uniforms: NDArray[np.float64]  # (Method.uniforms,) a resampling's uniforms
    normals: NDArray[np.float64]  # (chunks, max(1, noise_dims), BLOCK) a block's normals, per chunk
    block_weights: NDArray[np.float64]  # (chunks, 2·BLOCK) two blocks' weights, per chunk
    chunk_stats: NDArray[np.float64]  # (blocks, N_CSTAT) each block's sums of a step (C_*)
    slots: NDArray[np.int64]  # (2, COPY_WINDOW) a resampling's dead slots and their sources, a window at a time


class MapScratch(NamedTuple):
    """The map's working arrays, a few numbers each (allocated by the kernel at every call)."""

    hist: NDArray[np.float64]  # (N_BINS,) the weighted histogram of a map parameter
    moments: NDArray[np.float64]  # (N_MAP, 2) mean and std of each transformed map parameter
    lo: NDArray[np.float64]  # (N_MAP,) the smallest value of each map parameter over the particles
    hi: NDArray[np.float64]  # (N_MAP,) the largest


class Sums(NamedTuple):
    """Weighted sums over some particles, with w = exp(lw − ref) for a reference log-weight."""

    sw: float  # Σw
    sw2: float  # Σw²
    mean_x: float  # Σw·x / Σw
    m2: float  # Σw·(x − mean_x)²
    sv: float  # Σw·v
    su: float  # Σw·u (FSPF; else 0)
    sc: float  # Σw over the particles in contact
