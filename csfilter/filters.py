"""The particle-filter engine (paper section IV, docs/design.md section 3).

:class:`ParticleFilter` runs one variant (:mod:`csfilter.variants`: a declaration of how it
proposes and how it weights) with one contact model over a batch of independent trials, arrays
shaped (trials, particles), through one compiled step (:mod:`csfilter._kernels`).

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
stay positive and stable), so a move never leaves the prior's support. The map draws (prior and
kernel normals) come from their own stream per trial, so a run with the wall estimated sees the
same noise and resampling streams as with it known, and a known-wall run is unchanged.

Weights are kept as normalised log-weights. Resampling happens when ESS < threshold·N. If every
weight vanishes (all log-weights −inf or NaN, which the log-space arithmetic makes possible only
for non-finite states or observations), the particles are kept and the weights reset to
uniform; the step's ``reset`` diagnostic is 1. A step where every particle's likelihood would
underflow in linear arithmetic (the observation is > ~37 σ from all particles: the filter has
lost track) is still normalised exactly in log space and flagged ``lost``.
"""

from __future__ import annotations

import time

import numpy as np
from numpy.typing import NDArray

from . import _kernels as kern
from ._streams import MAP, PRIOR, RESAMPLE, filter_key, filter_rng, noise_rngs
from ._types import F64
from .kernel_cache import warmup
from .params import MODEL_NAMES, Params, prior_support, tiny_params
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
    "out_fields",
]

OUT_FIELDS = kern.OUT_FIELDS
EXTRA_FIELDS = kern.EXTRA_FIELDS
MAP_FIELDS = kern.MAP_FIELDS
MAP_PARAMS = kern.MAP_PARAMS
SNAP_MAP_FIELDS = (*kern.SNAP_FIELDS, *kern.MAP_PARAMS)
_MOVES = {"naive": kern.MOVE_NAIVE, "liu-west": kern.MOVE_LIU_WEST, "resample-move": kern.MOVE_RESAMPLE_MOVE}


def out_fields(estimate_map: bool) -> tuple[str, ...]:
    """Names of the last axis of a filter's per-step output: OUT_FIELDS, EXTRA_FIELDS and, with
    the wall estimated, MAP_FIELDS."""
    return (*OUT_FIELDS, *EXTRA_FIELDS, *(MAP_FIELDS if estimate_map else ()))


def liu_west_coefficients(discount: float) -> tuple[float, float]:
    """Liu–West shrinkage a = (3δ − 1)/(2δ) and kernel scale h = sqrt(1 − a²) for discount δ."""
    a = (3.0 * discount - 1.0) / (2.0 * discount)
    return a, float(np.sqrt(max(0.0, 1.0 - a * a)))


def estimated_params(params: Params, model: str) -> tuple[bool, bool, bool]:
    """Which map parameters a filter with the wall estimated carries: the wall always; K and C
    only for the compliant model and where their prior is not ``known``."""
    compliant = model == "compliant"
    return True, compliant and params.stiffness_prior != "known", compliant and params.damping_prior != "known"


class ParticleFilter:
    """One variant with one contact model over ``trials`` independent trials.

    State arrays (trials, N): ``x`` m, ``v`` m/s, ``u`` N (FSPF's force state; the last input
    otherwise unused), ``penetration_prev`` m (compliant model), ``log_weights`` (normalised),
    ``contact`` bool, ``lineage`` int32 (the initial particle each descends from: the ``unique``
    diagnostic counts the distinct lineages, which for SIR's deterministic transition is the
    number of distinct particles). Call :meth:`initialize` with row 0, then :meth:`step`.

    With ``estimate_map``: ``theta`` (4, trials, N) each particle's wall (m), K (N/m) and C
    (N·s/m) — rows of parameters that are not estimated hold their known value — and its reach
    (m; +inf once it has touched its wall), and ``phi`` (3, trials, N) the transformed values
    the Liu–West kernel moves (see the module docstring).

    ``parallel`` only decides where the work runs (None: on threads where it pays; False: on
    the calling thread; True: on threads whenever there are several trials or chunks); the
    results depend on the seed and the chunk size alone.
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
        self.chunks = chunks = -(-n // kern.CHUNK)
        self.parallel = parallel
        key = filter_key(variant, model)
        self._noise_rng = [g for i in ids for g in noise_rngs(seed, int(i), key, chunks)]
        self._resample_rng = [filter_rng(seed, int(i), key, RESAMPLE) for i in ids]
        self._prior_rng = [filter_rng(seed, int(i), key, PRIOR) for i in ids]
        self.x = np.zeros((t, n))
        self.v = np.zeros((t, n))
        self.u = np.zeros((t, n))
        self.penetration_prev = np.zeros((t, n))
        self.log_weights = np.full((t, n), -np.log(n))
        self.contact = np.zeros((t, n), bool)
        self.lineage = np.tile(np.arange(n, dtype=np.int32), (t, 1))
        self.unique = np.full(t, n, np.int64)
        p = params
        cfg = np.zeros(kern.N_CFG)
        cfg[kern.DT], cfg[kern.MASS], cfg[kern.WALL] = p.dt, p.mass, p.wall
        cfg[kern.STIFFNESS], cfg[kern.DAMPING] = p.stiffness, p.damping
        cfg[kern.SIG_IN], cfg[kern.SIG_X], cfg[kern.SIG_V] = p.input_noise, p.state_noise_pos, p.state_noise_vel
        cfg[kern.SIG_W], cfg[kern.SIG_O], cfg[kern.PROJ_W] = p.force_walk_noise, p.obs_noise, p.projection_width
        cfg[kern.EPS], cfg[kern.ESS_FRAC] = p.contact_tolerance, p.ess_threshold
        cfg[kern.SIG_FT], cfg[kern.PJPF_GAP] = p.ft_likelihood_width, 1.0 if p.pjpf_distance == "gap" else 0.0
        self._cfg = cfg
        scheme = get_scheme(p.resampling)
        self._n_unif = scheme.uniforms(n)
        self._scheme = scheme.code
        self.estimate_map = estimate_map
        self.estimated = estimated_params(p, model) if estimate_map else (False, False, False)
        self.out_fields = out_fields(estimate_map)
        self.theta = np.zeros((kern.N_MAP + 1, t, n) if estimate_map else (kern.N_MAP + 1, 0, 0))
        self.phi = np.zeros((kern.N_MAP, t, n) if estimate_map else (kern.N_MAP, 0, 0))
        self._map_rng = [filter_rng(seed, int(i), key, MAP) for i in ids] if estimate_map else []
        mcfg = np.zeros(kern.N_MCFG)
        for j, name in enumerate(kern.MAP_PARAMS):
            if self.estimated[j]:
                lo, hi = prior_support(p, name)
                kind = getattr(p, f"{name}_prior")
                mcfg[kern.M_EST + j] = 1.0
                mcfg[kern.M_TRANSFORM + j] = 1.0 if np.isfinite(lo) and np.isfinite(hi) else 0.0
                mcfg[kern.M_KIND + j] = 1.0 if kind == "uniform" else 0.0
                mcfg[kern.M_MEAN + j] = getattr(p, f"{name}_prior_mean")
                mcfg[kern.M_STD + j] = getattr(p, f"{name}_prior_std")
                mcfg[kern.M_LO + j], mcfg[kern.M_HI + j] = lo, hi
        mcfg[kern.M_METHOD] = _MOVES[p.map_method]
        mcfg[kern.M_A], mcfg[kern.M_HS] = liu_west_coefficients(p.map_discount)
        self._mcfg = mcfg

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
            return np.asarray(self.theta[kern.WALL_ROW], np.float64)
        return np.full((self.trials, self.n), self.params.wall)

    def bytes_per_step(self) -> int:
        """Random-number bytes one step of all trials needs (to size blocks); the map's kernel
        normals are counted as if every step resampled."""
        return 8 * self.trials * (self.n * (self.variant.noise_dims + sum(self.estimated)) + self._n_unif)

    def _draw_map_prior(self) -> None:
        """theta, phi ← the priors (estimated rows) or the known values, per trial from its map stream."""
        p = self.params
        known = [getattr(p, name) for name in kern.MAP_PARAMS]
        for j in range(kern.N_MAP):
            self.theta[j] = known[j]
            self.phi[j] = known[j]
        self.theta[kern.REACH] = -np.inf  # nothing checked yet
        for i, rng in enumerate(self._map_rng):
            for j, name in enumerate(kern.MAP_PARAMS):
                if not self.estimated[j]:
                    continue
                lo, hi = prior_support(p, name)
                if getattr(p, f"{name}_prior") == "uniform":
                    values = lo + (hi - lo) * rng.random(self.n)
                else:  # normal, truncated to its support by rejection
                    mean, std = getattr(p, f"{name}_prior_mean"), getattr(p, f"{name}_prior_std")
                    values = mean + std * rng.standard_normal(self.n)
                    bad = ~((values >= lo) & (values <= hi))
                    while bad.any():
                        values[bad] = mean + std * rng.standard_normal(int(bad.sum()))
                        bad = ~((values >= lo) & (values <= hi))
                self.theta[j, i] = values
                if self._mcfg[kern.M_TRANSFORM + j]:
                    # logit on the support, kept off its ends so that φ is finite
                    span = hi - lo
                    f = np.clip((values - lo) / span, 1e-12, 1.0 - 1e-12)
                    self.phi[j, i] = np.log(f) - np.log1p(-f)
                    self.theta[j, i] = lo + span / (1.0 + np.exp(-self.phi[j, i]))
                else:
                    self.phi[j, i] = values

    def initialize(self, first_obs: F64, first_reading: F64) -> None:
        """Draw the prior around row 0: x ~ N(o_0, σ_x0), v ~ N(v̄0, σ_v0), FSPF u ~ N(r_0, σ_u0).

        first_obs, first_reading : (trials,).
        """
        p = self.params
        for i, rng in enumerate(self._prior_rng):
            # three rows of N normals, drawn one row at a time (the same values as one (3, N)
            # draw, without a temporary the size of three particle arrays)
            self.x[i] = first_obs[i] + p.init_pos_spread * rng.standard_normal(self.n)
            self.v[i] = p.prior_vel_mean + p.init_vel_spread * rng.standard_normal(self.n)
            z = rng.standard_normal(self.n)
            self.u[i] = first_reading[i] + (p.init_force_spread * z if self.variant.force_state else 0.0)
        if self.estimate_map:
            self._draw_map_prior()
            wall: F64 | float = self.theta[kern.WALL_ROW]
        else:
            wall = p.wall
        self.penetration_prev[:] = np.maximum(self.x - p.dt * self.v - wall, 0.0)
        self.log_weights[:] = -np.log(self.n)
        self.contact[:] = wall - self.x <= p.contact_tolerance
        if self.estimate_map:
            self.theta[kern.REACH][self.contact] = np.inf
        self.lineage[:] = np.arange(self.n)
        self.unique[:] = self.n

    def step(self, reading: F64, obs: F64, *, snapshot: bool = False) -> tuple[F64, F64 | None]:
        """Advance S steps. reading r_k and obs o_{k+1}: (trials, S), NaN obs = no observation.

        Returns ``out`` (trials, S, len(self.out_fields)) and, if ``snapshot``, the particles
        after each step before resampling, (trials, S, N, 4) with fields x, v, weight, contact
        (SNAP_FIELDS), or (trials, S, N, 7) with the wall estimated: also each particle's wall,
        K and C (SNAP_MAP_FIELDS).

        Random numbers are drawn inside the compiled kernel from this filter's generators: per
        trial and step, ``noise_dims`` normals per particle from the stream of its chunk of
        kern.CHUNK particles (particle-major within the chunk), the resampling uniforms from the
        trial's resampling stream when it resamples, and with the wall estimated the map's moves
        from its map stream (see :mod:`csfilter._streams`). How the steps are split into calls,
        how the trials are batched and how many threads run them changes no result.
        """
        t, s = reading.shape
        rngs = self.__dict__.get("_rng_lists")
        if rngs is None:  # typed lists of the generators (built once; they share their state)
            noise = kern.generator_list(self._noise_rng)
            # a known map draws nothing from the map streams: the kernel gets the noise list, unread
            rngs = self._rng_lists = (
                noise,
                kern.generator_list(self._resample_rng),
                kern.generator_list(self._map_rng) if self._map_rng else noise,
            )
        out = np.empty((t, s, len(self.out_fields)))
        snap_width = len(SNAP_MAP_FIELDS) if self.estimate_map else len(kern.SNAP_FIELDS)
        snap = np.empty((t, s, self.n, snap_width)) if snapshot else np.empty((0, 0, 0, 0))
        reading = np.require(reading, np.float64, ["C", "W"])
        obs = np.require(obs, np.float64, ["C", "W"])
        v = self.variant

        def args(a: int, b: int) -> tuple[object, ...]:
            """pf_block's arguments after (lo, hi) up to ``mapped``, for steps a … b−1."""
            return (
                self.x,
                self.v,
                self.u,
                self.penetration_prev,
                self.log_weights,
                self.contact,
                self.lineage,
                self.unique,
                reading[:, a:b],
                obs[:, a:b],
                rngs[0],
                rngs[1],
                v.noise_dims,
                self._n_unif,
                self._cfg,
                self.model == "compliant",
                v.input_noise,
                v.state_noise,
                v.projection,
                v.force_state,
                self._scheme,
                out[:, a:b],
                snap[:, a:b],
                self.theta,
                self.phi,
                rngs[2],
                self._mcfg,
                self.estimate_map,
            )

        if t == 1 and self.chunks > 1 and self.parallel is not False and kern.may_use_threads():
            # one trial, several chunks: each step's chunks on the cores, in blocks of steps whose
            # speed decides between one thread and all of them (the same results either way)
            chooser = self.__dict__.get("_chooser")
            if chooser is None:
                chooser = self._chooser = kern.ThreadChooser()
            a = 0
            while a < s:
                par, steps = chooser.next(self.n)
                b = min(s, a + steps)
                t0 = time.perf_counter()
                kern.pf_block_chunks(args(a, b), par, self._scratch(1)[0])
                chooser.record(par, time.perf_counter() - t0, self.n * (b - a))
                a = b
        elif (
            t > 1
            and (self.parallel or (self.parallel is None and t * self.n >= kern.PARALLEL_WORK))
            and kern.may_use_threads()
        ):
            groups = min(kern.threads(), t)
            kern.pf_block_threads(args(0, s), self._scratch(groups))
        else:
            kern.pf_block(0, t, *args(0, s), False, *self._scratch(1)[0])
        return out, (snap if snapshot else None)

    def _scratch(self, groups: int) -> list[tuple[NDArray[np.generic], ...]]:
        """Working arrays of the kernel, one set per group of trials run side by side (kept:
        allocating them anew for every call would cost more than a small call itself)."""
        have: list[tuple[NDArray[np.generic], ...]] = self.__dict__.setdefault("_scratch_sets", [])
        while len(have) < groups:
            have.append(kern.scratch(self.n, self.variant.noise_dims, self._n_unif))
        return have[:groups]


@warmup(kern.__name__)
def _warm() -> None:
    """Compile the step kernels: every variant and model runs through the same compiled block (the
    flags are arguments), so one filter compiles them all; with and without per-step snapshots
    (the dashboard). Serial: a warm-up runs on the thread that holds the lock."""
    pf = ParticleFilter("nipf", "rigid", tiny_params(), trial_ids=2, parallel=False)
    pf.initialize(np.zeros(2), np.zeros(2))
    pf.step(np.zeros((2, 3)), np.zeros((2, 3)))
    pf.step(np.zeros((2, 3)), np.zeros((2, 3)), snapshot=True)
