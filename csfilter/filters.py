"""The particle-filter engine (paper section IV, docs/design.md section 3).

:class:`ParticleFilter` runs one variant (:mod:`csfilter.variants`: a declaration of how it
proposes and how it weights) with one contact model over a batch of independent trials, arrays
shaped (trials, particles), through one compiled step (:mod:`csfilter._kernels`), to which it
hands its parameters, particles, map, streams and steps as named bundles
(:mod:`csfilter._kernels.layout`): each parameter under its name in the schema.

With the wall estimated (``estimate_map``), each particle also carries static map parameters —
the wall x_w and, for the compliant model, K and C where their prior is not ``known`` — drawn
from the priors of the schema. A static parameter in a particle filter degenerates: resampling
copies values and nothing creates new ones, so after a few resamplings every particle holds one
of a handful of walls (the naive augmented-state filter, ``map_method="naive"``, shows it). The
remedy is the kernel shrinkage of Liu and West (2001): after each resampling every parameter
moves as φ ← a·φ + (1 − a)·φ̄ + h·s·z, with φ̄, s² the weighted mean and variance before
resampling, a = (3δ − 1)/(2δ) and h² = 1 − a² for a discount factor δ. The kernel restores
diversity without inflating the variance. φ is the parameter itself for a normal wall prior and
logit((θ − lo)/(hi − lo)) on a bounded support (a uniform prior, or a K or C prior, which must
stay positive and stable), so a move never leaves the prior's support. The map's prior comes from its
own stream per trial and its kernel normals from their own Philox counters (purpose MAP), so a run
with the wall estimated sees the same noise and resampling draws as with it known.

Weights are kept as normalised log-weights. Resampling happens when ESS < threshold·N. If every
weight vanishes (all log-weights −inf or NaN, which the log-space arithmetic makes possible only
for non-finite states or observations), the particles are kept and the weights reset to
uniform; the step's ``reset`` diagnostic is 1. A step where every particle's likelihood would
underflow in linear arithmetic (the observation is > ~37 σ from all particles: the filter has
lost track) is still normalised exactly in log space and flagged ``lost``.
"""

from __future__ import annotations

import math
import time

import numpy as np
from numpy.typing import NDArray

from . import _kernels
from ._kernels import drivers, layout, pool
from ._kernels.drivers import BoundBlock
from ._kernels.layout import (
    ANCHOR,
    CONTACT_ONLY,
    MAP_PARAMS,
    MOVE_LIU_WEST,
    MOVE_NAIVE,
    MOVE_RESAMPLE_MOVE,
    N_MAP,
    N_THETA,
    PHASE_JUMP,
    PHASE_NONE,
    PHASE_PRIOR,
    REACH,
    WALL_ROW,
    MapPrior,
    MapState,
    Method,
    Particles,
    Scratch,
    StepParams,
    Steps,
    Streams,
)
from ._kernels.wallmap import soft_prior_values
from ._kernels.wallstats import (
    CONTACT,
    DIRTY,
    FREE,
    N_STATS,
    ST_LO,
    ST_N,
    ST_OB,
    ST_RC,
    ST_STATE,
    ST_SUM,
    ST_UU,
    ST_VPREV,
    ST_WALL,
    ST_XF,
    ST_XPREV,
)
from ._streams import MAP, PRIOR, filter_key, filter_rng, philox_keys
from ._types import F64
from .kernel_cache import warmup
from .params import MODEL_NAMES, Params, known_map_value, prior_support, tiny_params
from .resampling import get_scheme
from .variants import VARIANTS, Variant

__all__ = [
    "EXTRA_FIELDS",
    "MAP_FIELDS",
    "MAP_PARAMS",
    "OUT_FIELDS",
    "VARIANTS",
    "ParticleFilter",
    "Variant",
    "liu_west_coefficients",
    "map_prior",
    "out_fields",
    "step_params",
]

OUT_FIELDS = layout.OUT_FIELDS
EXTRA_FIELDS = layout.EXTRA_FIELDS
MAP_FIELDS = layout.MAP_FIELDS
SNAP_MAP_FIELDS = (*layout.SNAP_FIELDS, *MAP_PARAMS)
_MOVES = {"naive": MOVE_NAIVE, "liu-west": MOVE_LIU_WEST, "resample-move": MOVE_RESAMPLE_MOVE}
# ``wall_jump``: how a wall re-estimated at each contact phase (``wall_motion`` per_phase) jumps
_PHASES = {"normal": PHASE_JUMP, "prior": PHASE_PRIOR}
# ... and how far (in wall_jump_std) a particle must be clear of its wall before it jumps: at 2 std
# the truncation of the jump to the particle's side of the wall drops at most 2.3 % of it, and a
# particle that only bounces off its wall (a wrong contact model's, or noise's) keeps its wall
JUMP_CLEARANCE = 2.0


def out_fields(estimate_map: bool) -> tuple[str, ...]:
    """Names of the last axis of a filter's per-step output: OUT_FIELDS, EXTRA_FIELDS and, with
    the wall estimated, MAP_FIELDS."""
    return (*OUT_FIELDS, *EXTRA_FIELDS, *(MAP_FIELDS if estimate_map else ()))


def liu_west_coefficients(discount: float) -> tuple[float, float]:
    """Liu–West shrinkage a = (3δ − 1)/(2δ) and kernel scale h = sqrt(1 − a²) for discount δ."""
    a = (3.0 * discount - 1.0) / (2.0 * discount)
    return a, float(np.sqrt(max(0.0, 1.0 - a * a)))


def step_params(p: Params) -> StepParams:
    """The values of the schema the compiled step reads, each under its schema name."""
    return StepParams(
        dt=float(p.dt),
        mass=float(p.mass),
        wall=float(p.wall),
        stiffness=float(p.stiffness),
        damping=float(p.damping),
        contact_tolerance=float(p.contact_tolerance),
        input_noise=float(p.input_noise),
        state_noise_pos=float(p.state_noise_pos),
        state_noise_vel=float(p.state_noise_vel),
        force_walk_noise=float(p.force_walk_noise),
        obs_noise=float(p.obs_noise),
        ft_likelihood_width=float(p.ft_likelihood_width),
        projection_width=float(p.projection_width),
        ess_threshold=float(p.ess_threshold),
        pjpf_gap=p.pjpf_distance == "gap",
        ft_contact=p.ft_model == "contact",
    )


def map_prior(p: Params, estimated: tuple[bool, ...]) -> MapPrior:
    """The priors of the map parameters (MAP_PARAMS) ``estimated`` carries, from the schema's
    ``<name>_prior*`` values, and how they move (``map_method``, ``map_discount``); a parameter
    that is not estimated has no prior (zeros)."""
    lo, hi, logit, uniform, mean, std, core_lo, core_hi = [], [], [], [], [], [], [], []
    for j, name in enumerate(MAP_PARAMS):
        a, b = prior_support(p, name) if estimated[j] else (0.0, 0.0)
        lo.append(float(a))
        hi.append(float(b))
        logit.append(bool(estimated[j] and np.isfinite(a) and np.isfinite(b)))
        uniform.append(bool(estimated[j] and getattr(p, f"{name}_prior") == "uniform"))
        mean.append(float(getattr(p, f"{name}_prior_mean")) if estimated[j] else 0.0)
        std.append(float(getattr(p, f"{name}_prior_std")) if estimated[j] else 0.0)
        soft = estimated[j] and getattr(p, f"{name}_prior") == "soft-uniform"
        core_lo.append(float(getattr(p, f"{name}_prior_lo")) if soft else 0.0)
        core_hi.append(float(getattr(p, f"{name}_prior_hi")) if soft else 0.0)
    a, h = liu_west_coefficients(p.map_discount)
    est = tuple(bool(e) for e in estimated)
    return MapPrior(
        est,
        CONTACT_ONLY,
        tuple(logit),
        tuple(uniform),
        tuple(mean),
        tuple(std),
        tuple(lo),
        tuple(hi),
        tuple(core_lo),
        tuple(core_hi),
        _MOVES[p.map_method],
        a,
        h,
        walk_std(p) if estimated[0] else 0.0,
        _PHASES[p.wall_jump] if estimated[0] and p.wall_motion == "per_phase" else PHASE_NONE,
        float(p.wall_jump_std),
        JUMP_CLEARANCE * float(p.wall_jump_std),
    )


def walk_std(p: Params) -> float:
    """The std of the wall's random walk per step (m): wall_walk_std·sqrt(dt) for a moving wall
    (``wall_motion`` random_walk), else 0 (static; ``auto`` runs a static and a moving twin)."""
    return float(p.wall_walk_std * math.sqrt(p.dt)) if p.wall_motion == "random_walk" else 0.0


def tracks_wall_stats(params: Params, model: str, variant: Variant) -> bool:
    """Whether a filter with the wall estimated carries the wall's sufficient statistics and
    draws a touched particle's wall from its exact conditional (``map_touched_move`` "gibbs",
    :mod:`csfilter._kernels.wallstats`): where a pinned particle's likelihood is Gaussian in its
    wall — the rigid model, no state noise or projection, a static wall, the reading the applied
    force — and the map moves after a resampling (not ``naive``)."""
    return (
        params.map_touched_move == "gibbs"
        and model == "rigid"
        and not (variant.state_noise or variant.projection)
        and walk_std(params) == 0.0
        and params.ft_model == "applied"
        and params.map_method != "naive"
    )


def estimated_params(params: Params, model: str) -> tuple[bool, bool, bool, bool]:
    """Which map parameters (MAP_PARAMS) a filter with the wall estimated carries: the wall
    always; K and C only for the compliant model and where their prior is not ``known``; the F/T
    bias where its prior is not ``known``."""
    compliant = model == "compliant"
    return (
        True,
        compliant and params.stiffness_prior != "known",
        compliant and params.damping_prior != "known",
        params.ft_bias_prior != "known",
    )


def default_chunk(n: int, threads: int) -> int:
    """Particles per chunk of a trial of ``n`` particles on ``threads`` threads (a scheduling
    choice: no result depends on it). A trial of fewer than 8 chunks of CHUNK per thread takes
    chunks of 1 … 2·CHUNK particles in whole blocks, those whose busiest thread has the fewest
    blocks (the fewest chunks among those): at 1e4 on 2 threads, chunks of 2048 give 5 chunks,
    of which one thread runs 3 (5,904 particles, 59 % of the step's particles), where 4 chunks of
    2560 split 5,120 / 4,880. A larger trial takes CHUNK, its chunks many enough to balance, or
    the fewest whole blocks that make at most MAX_CHUNKS chunks (above 262,144 particles: at 1e6,
    123 chunks of 8192), so that :attr:`ParticleFilter.chunks` is the kernels' count."""
    fewest = -(-layout.blocks(n) // layout.MAX_CHUNKS) * layout.BLOCK  # at most MAX_CHUNKS chunks
    if threads <= 1 or layout.chunks(n) <= 1 or layout.chunks(n) >= 8 * threads:
        return max(layout.CHUNK, fewest)
    n_blocks = layout.blocks(n)
    best: tuple[int, int, int] | None = None
    for per in range(1, 2 * layout.CHUNK // layout.BLOCK + 1):
        c = -(-n_blocks // per)
        key = (-(-c // threads) * per, c, per)
        best = key if best is None or key < best else best
    assert best is not None
    return max(best[2] * layout.BLOCK, fewest)


class ParticleFilter:
    """One variant with one contact model over ``trials`` independent trials.

    State arrays (trials, N): ``x`` m, ``v`` m/s, ``u`` N (FSPF's force state; the last input
    otherwise unused), ``penetration_prev`` m (compliant model), ``log_weights`` (normalised),
    ``contact`` bool, ``lineage`` int32 (the initial particle each descends from: the ``unique``
    diagnostic counts the distinct lineages, which for SIR's deterministic transition is the
    number of distinct particles). Call :meth:`initialize` with row 0, then :meth:`step`.

    With ``estimate_map``: ``theta`` (6, trials, N) each particle's wall (m), K (N/m), C
    (N·s/m) and F/T bias (N) — rows of parameters that are not estimated hold their known value —,
    its reach (m; +inf once it has touched its wall) and its wall's anchor (m: with ``wall_motion``
    per_phase the wall it left at its last lift-off, NaN before), and ``phi`` (4, trials, N) the transformed values
    the Liu–West kernel moves (see the module docstring).

    ``parallel`` only decides where the work runs (None: on threads where it pays; False: on
    the calling thread; True: on threads whenever there are several trials or chunks), and
    ``chunk`` how many particles of a trial make one unit of parallel work (None:
    :func:`default_chunk`); the results depend
    on the seed alone (every draw is a pure function of its counter: :mod:`csfilter._streams`).
    """

    def __init__(
        self,
        variant: str,
        model: str,
        params: Params,
        *,
        seed: int = 0,
        trial_ids: NDArray[np.int64] | list[int] | int = 1,
        parallel: bool | None = None,
        estimate_map: bool = False,
        chunk: int | None = None,
    ):
        if variant not in VARIANTS:
            raise ValueError(f"unknown filter {variant!r}; allowed: {', '.join(VARIANTS)}")
        if model not in MODEL_NAMES:
            raise ValueError(f"unknown model {model!r}; allowed: {', '.join(MODEL_NAMES)}")
        self.variant = VARIANTS[variant]
        self.model = model
        self.params = params
        self.seed = seed
        ids = np.arange(trial_ids) if isinstance(trial_ids, int) else np.asarray(trial_ids, np.int64)
        self.trial_ids = ids
        self.trials = t = int(ids.size)
        self.n = n = params.particles
        self.chunk = chunk = default_chunk(n, pool.threads()) if chunk is None else chunk
        self.chunks = layout.chunks(n, chunk)
        self.parallel = parallel
        key = filter_key(variant, model)
        # the kernels' draws: Philox under each trial's key, counted by its steps (csfilter._streams)
        self.streams = Streams(keys=philox_keys(seed, ids, key), step=np.zeros(t, np.int64))
        self._prior_rng = [filter_rng(seed, int(i), key, PRIOR) for i in ids]
        self.particles = Particles(
            x=np.zeros((t, n)),
            v=np.zeros((t, n)),
            u=np.zeros((t, n)),
            penetration_prev=np.zeros((t, n)),
            log_weights=np.full((t, n), -np.log(n)),
            contact=np.zeros((t, n), bool),
            lineage=np.tile(np.arange(n, dtype=np.int32), (t, 1)),
            unique=np.full(t, n, np.int64),
        )
        self._params = step_params(params)
        scheme = get_scheme(params.resampling)
        self.estimate_map = estimate_map
        self.estimated = estimated_params(params, model) if estimate_map else (False,) * N_MAP
        v = self.variant
        self._method = Method(
            compliant=model == "compliant",
            input_noise=v.input_noise,
            state_noise=v.state_noise,
            projection=v.projection,
            force_state=v.force_state,
            mapped=estimate_map,
            mapped_bias=self.estimated[layout.BIAS_ROW],
            noise_dims=v.noise_dims,
            scheme=scheme.code,
            uniforms=scheme.uniforms(n),
        )
        self.out_fields = out_fields(estimate_map)
        shape = (t, n) if estimate_map else (0, 0)
        self.tracks_wall_stats = estimate_map and tracks_wall_stats(params, model, self.variant)
        self.map_state = MapState(
            theta=np.zeros((N_THETA, *shape)),
            phi=np.zeros((N_MAP, *shape)),
            stats=np.zeros((N_STATS, t, n) if self.tracks_wall_stats else (N_STATS, 0, 0)),
        )
        self._map_rng = [filter_rng(seed, int(i), key, MAP) for i in ids] if estimate_map else []
        self._prior = map_prior(params, self.estimated)

    # The state, read from its bundles (the arrays change in place; they are never replaced).
    @property
    def x(self) -> F64:
        return self.particles.x

    @property
    def v(self) -> F64:
        return self.particles.v

    @property
    def u(self) -> F64:
        return self.particles.u

    @property
    def penetration_prev(self) -> F64:
        return self.particles.penetration_prev

    @property
    def log_weights(self) -> F64:
        return self.particles.log_weights

    @property
    def contact(self) -> NDArray[np.bool_]:
        return self.particles.contact

    @property
    def lineage(self) -> NDArray[np.int32]:
        return self.particles.lineage

    @property
    def unique(self) -> NDArray[np.int64]:
        return self.particles.unique

    @property
    def theta(self) -> F64:
        return self.map_state.theta

    @property
    def phi(self) -> F64:
        return self.map_state.phi

    @property
    def name(self) -> str:
        return f"{self.variant.name}/{self.model}"

    @property
    def weights(self) -> F64:
        """Normalised weights (trials, N)."""
        return np.asarray(np.exp(self.log_weights), np.float64)

    @property
    def walls(self) -> F64:
        """Each particle's wall (trials, N), m: its own when estimated, else the known one."""
        if self.estimate_map:
            return np.asarray(self.theta[WALL_ROW], np.float64)
        return np.full((self.trials, self.n), self.params.wall)

    def bytes_per_step(self) -> int:
        """Random-number bytes one step of all trials needs (to size blocks); the map's kernel
        normals are counted as if every step resampled."""
        return 8 * self.trials * (self.n * (self.variant.noise_dims + sum(self.estimated)) + self._method.uniforms)

    def _draw_map_prior(self) -> None:
        """theta, phi ← the priors (estimated rows) or the known values, per trial from its map stream."""
        p = self.params
        known = [known_map_value(p, name) for name in MAP_PARAMS]
        for j in range(N_MAP):
            self.theta[j] = known[j]
            self.phi[j] = known[j]
        self.theta[REACH] = -np.inf  # nothing checked yet
        self.theta[ANCHOR] = np.nan  # no jump yet
        for i, rng in enumerate(self._map_rng):
            for j, name in enumerate(MAP_PARAMS):
                if not self.estimated[j]:
                    continue
                lo, hi = prior_support(p, name)
                if getattr(p, f"{name}_prior") == "uniform":
                    values = lo + (hi - lo) * rng.random(self.n)
                elif getattr(p, f"{name}_prior") == "soft-uniform":  # by its inverse distribution
                    a, b = getattr(p, f"{name}_prior_lo"), getattr(p, f"{name}_prior_hi")
                    values = soft_prior_values(rng.random(self.n), a, b, getattr(p, f"{name}_prior_std"))
                else:  # normal, truncated to its support by rejection
                    mean, std = getattr(p, f"{name}_prior_mean"), getattr(p, f"{name}_prior_std")
                    values = mean + std * rng.standard_normal(self.n)
                    bad = ~((values >= lo) & (values <= hi))
                    while bad.any():
                        values[bad] = mean + std * rng.standard_normal(int(bad.sum()))
                        bad = ~((values >= lo) & (values <= hi))
                self.theta[j, i] = values
                if self._prior.logit[j]:
                    # logit on the support, kept off its ends so that φ is finite
                    span = hi - lo
                    f = np.clip((values - lo) / span, 1e-12, 1.0 - 1e-12)
                    self.phi[j, i] = np.log(f) - np.log1p(-f)
                    self.theta[j, i] = lo + span / (1.0 + np.exp(-self.phi[j, i]))
                else:
                    self.phi[j, i] = values

    def initialize(self, first_obs: F64, first_reading: F64) -> None:
        """Draw the prior around row 0: x ~ N(o_0, σ_x0), v ~ N(v̄0, σ_v0), FSPF u ~ N(r_0, σ_u0)
        (with ``ft_model`` "contact" FSPF's force state is its offset from the known input: u ~ N(0, σ_u0)).

        first_obs, first_reading : (trials,).
        """
        p = self.params
        for i, rng in enumerate(self._prior_rng):
            # three rows of N normals, drawn one row at a time into the particle arrays and scaled
            # there (the same values as one (3, N) draw and the same operations, without a
            # temporary the size of a particle array: the prior is the run's peak of memory)
            x, v, u = self.x[i], self.v[i], self.u[i]
            rng.standard_normal(out=x)
            x *= p.init_pos_spread
            x += first_obs[i]
            rng.standard_normal(out=v)
            v *= p.init_vel_spread
            v += p.prior_vel_mean
            rng.standard_normal(out=u)  # drawn whatever the variant: the stream's next rows
            start = 0.0 if p.ft_model == "contact" else first_reading[i]
            if self.variant.force_state:
                u *= p.init_force_spread
                u += start
            else:
                u[:] = start + 0.0
        if self.estimate_map:
            self._draw_map_prior()
            wall: F64 | float = self.theta[WALL_ROW]
        else:
            wall = p.wall
        pp = self.penetration_prev  # max(x − h·v − wall, 0), in place
        np.multiply(self.v, p.dt, out=pp)
        np.subtract(self.x, pp, out=pp)
        np.subtract(pp, wall, out=pp)
        np.maximum(pp, 0.0, out=pp)
        self.log_weights[:] = -np.log(self.n)
        for i in range(self.trials):  # a row at a time: a temporary of one row, not of every trial
            w = wall[i] if self.estimate_map else wall
            np.less_equal(np.subtract(w, self.x[i]), p.contact_tolerance, out=self.contact[i])
        if self.estimate_map:
            self.theta[REACH][self.contact] = np.inf
        if self.tracks_wall_stats:  # map_touched_move "gibbs": in contact at the start, the Liu–West move
            # the rows a free particle reads before it writes them (the others are written at
            # its contact, or by each step's move: see wallstats.stats_copy)
            st = self.map_state.stats
            st[ST_STATE] = np.where(self.contact, DIRTY, FREE)
            st[ST_LO] = self.theta[REACH]
            st[ST_XPREV] = self.x  # the state the first step starts from (then kept by stats_after)
            st[ST_VPREV] = self.v
            st[ST_XF : ST_XF + CONTACT] = -np.inf  # the slots of the steps before a contact: none yet
            st[ST_OB : ST_OB + CONTACT] = np.nan
            st[ST_RC : ST_RC + CONTACT] = -np.inf
            st[ST_UU : ST_UU + CONTACT] = 0.0
            # Not read before a contact writes them, but written here all the same: every step
            # wallstats._pinned_after writes these rows back whole, which LLVM compiles to masked
            # stores, and a masked store that writes no value to a page never written (still the
            # system's shared zero page) does not fault the page in: it takes a microcode assist
            # at every call. Before the first contact that made the step 4.5x slower at 1e4
            # (111.5 against 24.9 ns per particle-step for Liu-West, CPU time, fresh filters).
            st[ST_N] = 0.0
            st[ST_SUM] = 0.0
            st[ST_WALL] = 0.0
        self.lineage[:] = np.arange(self.n, dtype=np.int32)
        self.unique[:] = self.n

    def step(
        self, reading: F64, obs: F64, *, snapshot: bool = False, inputs: F64 | None = None
    ) -> tuple[F64, F64 | None]:
        """Advance S steps. reading r_k and obs o_{k+1}: (trials, S), NaN obs = no observation.
        ``inputs``: the known applied force u_k (trials, S), read with ``ft_model`` "contact"
        (None: 0, no known force; with "applied" it is not read).

        Returns ``out`` (trials, S, len(self.out_fields)) and, if ``snapshot``, the particles
        after each step before resampling, (trials, S, N, 4) with fields x, v, weight, contact
        (SNAP_FIELDS), or (trials, S, N, 7) with the wall estimated: also each particle's wall,
        K and C (SNAP_MAP_FIELDS).

        Random numbers are drawn inside the compiled kernel, each a pure function of (seed, trial,
        filter, purpose, step, particle): Philox4x32-10 under the trial's key at counter
        (particle, step, purpose, 0) (see :mod:`csfilter._streams`). How the steps are split into
        calls, how the trials are batched, the chunk size and how many threads run them change
        no result.
        """
        t, s = reading.shape
        out = np.empty((t, s, len(self.out_fields)))
        snap_width = len(SNAP_MAP_FIELDS) if self.estimate_map else len(layout.SNAP_FIELDS)
        snap = np.empty((t, s, self.n, snap_width)) if snapshot else np.empty((0, 0, 0, 0))
        reading = np.require(reading, np.float64, ["C", "W"])
        obs = np.require(obs, np.float64, ["C", "W"])
        if self.params.ft_model != "contact":
            inputs = reading  # not read
        elif inputs is None:
            inputs = np.zeros_like(reading)
        else:
            inputs = np.require(np.broadcast_to(inputs, reading.shape), np.float64, ["C", "W"])
        block = self._block()

        def steps(a: int, b: int) -> Steps:
            return Steps(reading[:, a:b], inputs[:, a:b], obs[:, a:b], out[:, a:b], snap[:, a:b])

        if t == 1 and self.chunks > 1 and self.parallel is not False and pool.may_use_threads():
            # one trial, several chunks: each step's chunks on the cores, in blocks of steps whose
            # speed decides between one thread and all of them (the same results either way)
            chooser = self.__dict__.get("_chooser")
            if chooser is None:
                chooser = self._chooser = pool.ThreadChooser()
            sc = self._scratch(1)[0]

            def run(a: int, b: int, par: bool) -> None:
                pool.pf_block_chunks(block, steps(a, b), sc, par)

            pool.pf_block_chosen(chooser, self.n, s, run, time.perf_counter)
        elif (
            t > 1
            and (self.parallel or (self.parallel is None and t * self.n >= pool.PARALLEL_WORK))
            and pool.may_use_threads()
        ):
            groups = min(pool.threads(), t)
            pool.pf_block_threads(block, steps(0, s), self._scratch(groups))
        else:
            block(0, t, steps(0, s), self._scratch(1)[0], False)
        return out, (snap if snapshot else None)

    def _block(self) -> BoundBlock:
        """The compiled block with this filter's bundles (built once: the arrays change in place)."""
        block: BoundBlock | None = self.__dict__.get("_bound")
        if block is None:
            block = self._bound = BoundBlock(
                self._params, self.particles, self.map_state, self._prior, self._method, self.streams
            )
        return block

    def _scratch(self, groups: int) -> list[Scratch]:
        """Working arrays of the kernel, one set per group of trials run side by side (kept:
        allocating them anew for every call would cost more than a small call itself)."""
        have: list[Scratch] = self.__dict__.setdefault("_scratch_sets", [])
        while len(have) < groups:
            have.append(drivers.scratch(self.n, self.variant.noise_dims, self._method.uniforms, self.chunk))
        return have[:groups]


@warmup(_kernels.__name__)
def _warm() -> None:
    """Compile the step kernels: every variant and model runs through the same compiled block (the
    flags are arguments), so one filter compiles them all; with and without per-step snapshots
    (the dashboard). Serial: a warm-up runs on the thread that holds the lock."""
    pf = ParticleFilter("nipf", "rigid", tiny_params(), trial_ids=2, parallel=False)
    pf.initialize(np.zeros(2), np.zeros(2))
    pf.step(np.zeros((2, 3)), np.zeros((2, 3)))
    pf.step(np.zeros((2, 3)), np.zeros((2, 3)), snapshot=True)
