"""The particle-filter engine and its five variants (paper section IV, DESIGN.md section 3).

A variant is a small declarative strategy — how it proposes (noise on the input, on the state,
or a force state) and how it weights (position likelihood, plus the F/T likelihood for FSPF and
the constraint-distance factor for PJPF) — interpreted by one compiled step
(:mod:`csfilter._kernels`). :class:`ParticleFilter` holds one variant with one contact model
over a batch of independent trials, arrays shaped (trials, particles).

Weights are kept as normalised log-weights. Resampling happens when ESS < threshold·N. If every
weight vanishes (all log-weights −inf or NaN, which the log-space arithmetic makes possible only
for non-finite states or observations), the particles are kept and the weights reset to
uniform; the step's ``reset`` diagnostic is 1. A step where every particle's likelihood would
underflow in linear arithmetic (the observation is > ~37 σ from all particles: the filter has
lost track) is still normalised exactly in log space and flagged ``lost``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from . import _kernels as K
from .params import FILTER_NAMES, MODEL_NAMES, Params
from .resampling import SCHEME_CODES, uniforms_needed
from .scenario import stream_rng

__all__ = ["OUT_FIELDS", "VARIANTS", "ParticleFilter", "Variant"]

F64 = NDArray[np.float64]
OUT_FIELDS = K.OUT_FIELDS
_NOISE_STREAM, _RESAMPLE_STREAM, _PRIOR_STREAM = 0, 1, 2


@dataclass(frozen=True)
class Variant:
    """How a filter proposes and weights. Flags are independent plug points."""

    name: str
    label: str
    description: str
    input_noise: bool = False  # ε on the applied force (eq. 10)
    state_noise: bool = False  # η on (x, v) after the transition (eq. 10)
    projection: bool = False  # weight by distance to the contact constraint
    force_state: bool = False  # applied force is a state, u⁺ = u + w (eq. 12), F/T observes it

    @property
    def noise_dims(self) -> int:
        """Normal draws per particle and step."""
        return 2 if self.state_noise else (1 if self.input_noise or self.force_state else 0)


VARIANTS: dict[str, Variant] = {
    "sir": Variant(
        "sir", "SIR",
        "Sampling-importance-resampling with a deterministic transition: the particles differ only "
        "by their initial spread.",
    ),
    "nipf": Variant(
        "nipf", "NIPF",
        "Noisy-input PF: Gaussian noise on the applied force; every particle obeys the contact model.",
        input_noise=True,
    ),
    "nspf": Variant(
        "nspf", "NSPF",
        "Noisy-state PF: Gaussian noise on position and velocity after each step; it absorbs model "
        "error but can push particles through the wall.",
        state_noise=True,
    ),
    "pjpf": Variant(
        "pjpf", "PJPF",
        "Projected PF: NSPF plus a weight exp(-d²/2w²) on each particle's distance d to the contact "
        "constraint.",
        state_noise=True, projection=True,
    ),
    "fspf": Variant(
        "fspf", "FSPF",
        "Force-state PF: the applied force is a state with a random walk, and the F/T reading is "
        "its observation.",
        force_state=True,
    ),
}
assert tuple(VARIANTS) == FILTER_NAMES


def filter_key(variant: str, model: str) -> tuple[int, int]:
    """Stream key of a (filter, model) pair: results of one pair never depend on the others."""
    return FILTER_NAMES.index(variant) + 1, MODEL_NAMES.index(model)


class ParticleFilter:
    """One variant with one contact model over ``trials`` independent trials.

    State arrays (trials, N): ``x`` m, ``v`` m/s, ``u`` N (FSPF's force state; the last input
    otherwise unused), ``penetration_prev`` m (compliant model), ``log_weights`` (normalised),
    ``contact`` bool, ``lineage`` int32 (the initial particle each descends from: the ``unique``
    diagnostic counts the distinct lineages, which for SIR's deterministic transition is the
    number of distinct particles). Call :meth:`initialize` with row 0, then :meth:`step`.
    """

    def __init__(self, variant: str, model: str, params: Params, *, seed: int = 0,
                 trial_ids: NDArray[np.int64] | list[int] | int = 1, parallel: bool | None = None):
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
        self.parallel = (t > 1 and t * n >= 20_000) if parallel is None else parallel
        key = filter_key(variant, model)
        self._noise_rng = [stream_rng(seed, int(i), *key, _NOISE_STREAM) for i in ids]
        self._resample_rng = [stream_rng(seed, int(i), *key, _RESAMPLE_STREAM) for i in ids]
        self._prior_rng = [stream_rng(seed, int(i), *key, _PRIOR_STREAM) for i in ids]
        self.x = np.zeros((t, n))
        self.v = np.zeros((t, n))
        self.u = np.zeros((t, n))
        self.penetration_prev = np.zeros((t, n))
        self.log_weights = np.full((t, n), -np.log(n))
        self.contact = np.zeros((t, n), bool)
        self.lineage = np.tile(np.arange(n, dtype=np.int32), (t, 1))
        self.unique = np.full(t, n, np.int64)
        p = params
        cfg = np.zeros(K.N_CFG)
        cfg[K.H], cfg[K.M], cfg[K.WALL] = p.dt, p.mass, p.wall
        cfg[K.K], cfg[K.C] = p.stiffness, p.damping
        cfg[K.SIG_IN], cfg[K.SIG_X], cfg[K.SIG_V] = p.input_noise, p.state_noise_pos, p.state_noise_vel
        cfg[K.SIG_W], cfg[K.SIG_O], cfg[K.PROJ_W] = p.force_walk_noise, p.obs_noise, p.projection_width
        cfg[K.EPS], cfg[K.ESS_FRAC] = p.contact_tolerance, p.ess_threshold
        cfg[K.SIG_FT], cfg[K.PJPF_GAP] = p.ft_likelihood_width, 1.0 if p.pjpf_distance == "gap" else 0.0
        self._cfg = cfg
        self._n_unif = uniforms_needed(p.resampling, n)
        self._scheme = SCHEME_CODES[p.resampling]

    @property
    def name(self) -> str:
        return f"{self.variant.name}/{self.model}"

    @property
    def weights(self) -> F64:
        """Normalised weights (trials, N)."""
        return np.asarray(np.exp(self.log_weights), np.float64)

    def bytes_per_step(self) -> int:
        """Random-number bytes one step of all trials needs (to size blocks)."""
        return 8 * self.trials * (self.n * self.variant.noise_dims + self._n_unif)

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
        self.penetration_prev[:] = np.maximum(self.x - p.dt * self.v - p.wall, 0.0)
        self.log_weights[:] = -np.log(self.n)
        self.contact[:] = p.wall - self.x <= p.contact_tolerance
        self.lineage[:] = np.arange(self.n)
        self.unique[:] = self.n

    def step(self, reading: F64, obs: F64, *, snapshot: bool = False) -> tuple[F64, F64 | None]:
        """Advance S steps. reading r_k and obs o_{k+1}: (trials, S), NaN obs = no observation.

        Returns ``out`` (trials, S, len(OUT_FIELDS)) and, if ``snapshot``, the particles after
        each step before resampling, (trials, S, N, 4) with fields x, v, weight, contact.

        Random numbers are drawn inside the compiled kernel from this filter's generators (per
        trial: ``noise_dims`` normals per particle and step, particle-major, then the
        resampling uniforms), exactly the values numpy would draw with
        ``rng.standard_normal((S, N, noise_dims))`` and ``rng.random((S, n_unif))``.
        """
        t, s = reading.shape
        rngs = self.__dict__.get("_rng_lists")
        if rngs is None:  # typed lists of the generators (built once; they share their state)
            rngs = self._rng_lists = (K.generator_list(self._noise_rng), K.generator_list(self._resample_rng))
        out = np.empty((t, s, K.N_OUT))
        snap = np.empty((t, s, self.n, 4)) if snapshot else np.empty((0, 0, 0, 0))
        v = self.variant
        args = (
            self.x, self.v, self.u, self.penetration_prev, self.log_weights, self.contact, self.lineage, self.unique,
            np.require(reading, np.float64, ["C", "W"]), np.require(obs, np.float64, ["C", "W"]), rngs[0], rngs[1],
            v.noise_dims, self._n_unif, self._cfg, self.model == "compliant", v.input_noise, v.state_noise,
            v.projection, v.force_state, self._scheme, out, snap,
        )
        if t == 1 and self.n >= K.PARALLEL_PARTICLES:
            K.pf_block(0, 1, *args, True)  # one trial, many particles: particle-parallel passes
        elif self.parallel:
            K.pf_block_threads(*args, False)  # trial groups on threads
        else:
            K.pf_block(0, t, *args, False)
        return out, (snap if snapshot else None)
