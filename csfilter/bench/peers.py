"""The benchmark's filters: csfilter, a plain vectorised-numpy reference and the peer libraries.

Every implementation runs the same filter on the same data (docs/design.md section 3): the rigid
wall model, the noisy-input particle filter (NIPF: u = r + σ_ε·ε), a Gaussian position
likelihood, systematic resampling when ESS < N/2, the prior x ~ N(o_0, σ_x0), v ~ N(v0, σ_v0).
Each produces, per step, the posterior mean position and the contact confidence (the summed
weight of the particles in contact, λ > 0 or gap ≤ ε), both before resampling.

Each run also records what its resampler was given (:attr:`Implementation.events`): one entry
per resampling, the step whose weights were resampled and how many particles the resampler saw.
For the peers the bench wraps the library's own resampler (FilterPy's and pfilter's function,
Stone Soup's ``Resampler`` class) or reads the library's own record (particles' ``rs_flag``), so
a run that resamples less often or over fewer particles shows it, whatever its traces look like
(:mod:`csfilter.bench.agreement`).

The model formulas are written out here again, independently of :mod:`csfilter.dynamics`, so the
agreement check (:mod:`csfilter.bench.agreement`) also checks the engine's physics.

Peers (the optional extra ``bench``): FilterPy (its ``systematic_resample`` plus numpy, in place), pfilter
(``ParticleFilter`` with a dynamics and a weight function), particles (a ``FeynmanKac`` model run
by ``SMC``) and Stone Soup (``ParticlePredictor`` with a custom transition model,
``ParticleUpdater``, ``ESSResampler(SystematicResampler)``). Their resamplers draw from numpy's
*global* random state (their API offers no generator): they are seeded with ``np.random.seed``
at each run. Everything else draws from a ``np.random.Generator``.
"""

from __future__ import annotations

import importlib
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from .._types import F64
from ..filters import OUT_FIELDS, ParticleFilter
from ..params import Params
from ..scenario import simulate

_MEAN_X = OUT_FIELDS.index("mean_x")
_CONF = OUT_FIELDS.index("confidence")
_RESAMPLED = OUT_FIELDS.index("resampled")


@dataclass(frozen=True)
class Problem:
    """The data every implementation filters: step k uses reading r_k and observation o_{k+1}.

    reading, obs : (S,) N and m; obs0 : o_0, m (the prior's centre).
    """

    params: Params
    reading: F64
    obs: F64
    obs0: float
    reading0: float

    @property
    def steps(self) -> int:
        return int(self.reading.shape[0])

    def with_particles(self, n: int) -> Problem:
        return Problem(self.params.replace(particles=n), self.reading, self.obs, self.obs0, self.reading0)


def make_problem(steps: int = 1000, particles: int = 150, seed: int = 0) -> Problem:
    """The default (virtual) scenario, rigid wall, simulated for ``steps`` steps."""
    p = Params().replace(steps=steps, particles=particles)
    traj = simulate(p, trials=1, seed=seed)
    return Problem(
        p, traj.reading[0, :-1].copy(), traj.obs[0, 1:].copy(), float(traj.obs[0, 0]), float(traj.reading[0, 0])
    )


# --------------------------------------------------------------------------- the model, in numpy
def rigid_nipf_move(x: F64, v: F64, reading: float | F64, eps: F64 | float, p: Params) -> tuple[F64, F64, F64]:
    """One noisy-input rigid step: u = r + σ_ε·ε, λ = (m/h²)·max(0, x + h·v + h²·u/m − x_w),
    v⁺ = v + h·(u − λ)/m, x⁺ = x + h·v⁺. Returns (x⁺, v⁺, contact flag as 0/1 floats)."""
    h, m, wall = p.dt, p.mass, p.wall
    u = reading + p.input_noise * eps
    lam = (m / (h * h)) * np.maximum(x + h * v + h * h * u / m - wall, 0.0)
    v_new = v + h * (u - lam) / m
    x_new = x + h * v_new
    contact = ((lam > 0.0) | (wall - x_new <= p.contact_tolerance)).astype(np.float64)
    return x_new, v_new, contact


def _loglik(x: F64, o: float, p: Params) -> F64:
    z = (o - x) / p.obs_noise
    return -0.5 * z * z


class Implementation:
    """One filter implementation. ``run(steps)`` → trace (steps, 2): mean_x, confidence.

    After a run, ``events`` lists its resamplings of trial 0: (step whose weights were
    resampled, particles the resampler was given). ``run`` starts it afresh.
    """

    name = ""
    library = ""  # import name of the peer library ("" for csfilter and the reference)

    def __init__(self, problem: Problem, seed: int):
        self.problem = problem
        self.p = problem.params
        self.n = problem.params.particles
        self.seed = seed
        self.events: list[tuple[int, int]] = []
        self._step = 0  # the step being filtered, for the resampler's tally

    def run(self, steps: int) -> F64:
        raise NotImplementedError

    def _tally(self, resample: Any) -> Any:
        """``resample`` (weights (N,) → indices) that also records (step, N) in ``events``."""

        def counted(weights: Any, *args: Any, **kwargs: Any) -> Any:
            self.events.append((self._step, int(np.shape(weights)[-1])))
            return resample(weights, *args, **kwargs)

        return counted


class Csfilter(Implementation):
    """csfilter's engine: all ``steps`` in one :meth:`ParticleFilter.step` call (one block)."""

    name = "csfilter"

    def __init__(self, problem: Problem, seed: int, *, trials: int = 1):
        super().__init__(problem, seed)
        self.trials = trials
        self.pf = ParticleFilter("nipf", "rigid", self.p, seed=seed, trial_ids=trials)

    def run(self, steps: int) -> F64:
        first: F64 = self.run_all(steps)[0]
        return first

    def run_all(self, steps: int) -> F64:
        """Every trial (independent runs on the same data): (trials, steps, 2)."""
        pr, t = self.problem, self.trials
        self.pf.initialize(np.full(t, pr.obs0), np.full(t, pr.reading0))
        reading = np.broadcast_to(pr.reading[:steps], (t, steps))
        obs = np.broadcast_to(pr.obs[:steps], (t, steps))
        out, _ = self.pf.step(reading, obs)
        self.resampled = out[:, :, _RESAMPLED] > 0.5
        self.events = [(int(k), self.n) for k in np.flatnonzero(self.resampled[0])]
        return out[:, :, [_MEAN_X, _CONF]]


class CsfilterPerStep(Csfilter):
    """csfilter called once per step (as a live dashboard does): shows the per-call overhead."""

    name = "csfilter, 1 call/step"

    def run(self, steps: int) -> F64:
        pr = self.problem
        self.pf.initialize(np.array([pr.obs0]), np.array([pr.reading0]))
        trace = np.empty((steps, 2))
        self.events = []
        for k in range(steps):
            out, _ = self.pf.step(pr.reading[None, k : k + 1], pr.obs[None, k : k + 1])
            trace[k] = out[0, 0, [_MEAN_X, _CONF]]
            if out[0, 0, _RESAMPLED] > 0.5:
                self.events.append((k, self.n))
        return trace


class NumpyReference(Implementation):
    """Plain vectorised numpy over (trials, N) arrays, log-weights, systematic resampling."""

    name = "numpy reference"

    def __init__(self, problem: Problem, seed: int, *, trials: int = 1):
        super().__init__(problem, seed)
        self.trials = trials

    def run(self, steps: int) -> F64:
        p, pr, n, t = self.p, self.problem, self.n, self.trials
        rng = np.random.default_rng(self.seed)
        x = pr.obs0 + p.init_pos_spread * rng.standard_normal((t, n))
        v = p.prior_vel_mean + p.init_vel_spread * rng.standard_normal((t, n))
        logw = np.full((t, n), -math.log(n))
        base = np.arange(n)
        trace = np.empty((steps, 2))
        self.events = []
        for k in range(steps):
            x, v, contact = rigid_nipf_move(x, v, pr.reading[k], rng.standard_normal((t, n)), p)
            if np.isfinite(pr.obs[k]):
                logw += _loglik(x, pr.obs[k], p)
            top = logw.max(axis=1, keepdims=True)
            w = np.exp(logw - top)
            sw = w.sum(axis=1, keepdims=True)
            logw -= top + np.log(sw)
            w /= sw
            trace[k, 0] = np.sum(w[0] * x[0])
            trace[k, 1] = np.sum(w[0] * contact[0])
            ess = 1.0 / np.sum(w * w, axis=1)
            low = np.flatnonzero(ess < p.ess_threshold * n)
            if low.size:
                cw = np.cumsum(w[low], axis=1)
                if low[0] == 0:
                    self.events.append((k, int(cw.shape[1])))
                pos = (base + rng.random((low.size, 1))) / n
                idx = np.empty((low.size, n), np.int64)
                for j in range(low.size):
                    idx[j] = np.minimum(np.searchsorted(cw[j], pos[j]), n - 1)
                x[low] = x[low[:, None], idx]
                v[low] = v[low[:, None], idx]
                logw[low] = -math.log(n)
        return trace


class FilterPyBook(Implementation):
    """FilterPy's ``systematic_resample`` with the rest in numpy, linear weights, written as in
    the FilterPy book's particle-filter chapter (new arrays every step). Not timed: the
    reference that :class:`FilterPy`, its in-place form, must reproduce to rounding."""

    name = "FilterPy + numpy (book form)"
    library = "filterpy"

    def run(self, steps: int) -> F64:
        systematic_resample = self._tally(importlib.import_module("filterpy.monte_carlo").systematic_resample)
        self.events = []
        p, pr, n = self.p, self.problem, self.n
        rng = np.random.default_rng(self.seed)
        np.random.seed(self.seed % 2**32)  # FilterPy's resampler uses numpy's global random state
        x = pr.obs0 + p.init_pos_spread * rng.standard_normal(n)
        v = p.prior_vel_mean + p.init_vel_spread * rng.standard_normal(n)
        weights = np.full(n, 1.0 / n)
        trace = np.empty((steps, 2))
        for k in range(steps):
            self._step = k
            x, v, contact = rigid_nipf_move(x, v, pr.reading[k], rng.standard_normal(n), p)
            if np.isfinite(pr.obs[k]):
                weights *= np.exp(_loglik(x, pr.obs[k], p))
            weights += 1.0e-300  # the book's guard against all-zero weights
            weights /= np.sum(weights)
            trace[k, 0] = np.average(x, weights=weights)
            trace[k, 1] = np.dot(weights, contact)
            if 1.0 / np.sum(np.square(weights)) < p.ess_threshold * n:
                idx = systematic_resample(weights)
                x, v = x[idx], v[idx]
                weights.fill(1.0 / n)
        return trace


class FilterPy(Implementation):
    """FilterPy in its fastest faithful form: the book's filter (:class:`FilterPyBook`) on
    arrays allocated once per run and updated in place (numpy's ``out=``), the same draws in the
    same order and the same floating-point operations, so its weights and resampling decisions
    are bit-identical to the book form's and its traces equal to rounding in the final sums;
    resampling by FilterPy's own ``systematic_resample`` (which allocates its index array, as
    the library does)."""

    name = "FilterPy + numpy"
    library = "filterpy"

    def run(self, steps: int) -> F64:
        systematic_resample = self._tally(importlib.import_module("filterpy.monte_carlo").systematic_resample)
        self.events = []
        p, pr, n = self.p, self.problem, self.n
        h, m, wall = p.dt, p.mass, p.wall
        rng = np.random.default_rng(self.seed)
        np.random.seed(self.seed % 2**32)  # FilterPy's resampler uses numpy's global random state
        x, v, u, lam, t, t2, spare = (np.empty(n) for _ in range(7))
        flag, flag2 = np.empty(n, np.bool_), np.empty(n, np.bool_)
        contact = np.empty(n)
        rng.standard_normal(out=x)
        x *= p.init_pos_spread
        x += pr.obs0
        rng.standard_normal(out=v)
        v *= p.init_vel_spread
        v += p.prior_vel_mean
        weights = np.full(n, 1.0 / n)
        trace = np.empty((steps, 2))
        readings, observations = pr.reading[:steps].tolist(), pr.obs[:steps].tolist()  # Python floats
        sigma, tol, obs_noise = p.input_noise, p.contact_tolerance, p.obs_noise
        for k in range(steps):
            self._step = k
            # rigid_nipf_move, operation for operation: u = r + σ_ε·ε
            rng.standard_normal(out=u)
            u *= sigma
            u += readings[k]
            # λ = (m/h²)·max(0, ((x + h·v) + (h·h·u)/m) − x_w)
            np.multiply(u, h * h, out=t)
            t /= m
            np.multiply(v, h, out=lam)
            lam += x
            lam += t
            lam -= wall
            np.maximum(lam, 0.0, out=lam)
            lam *= m / (h * h)
            # v⁺ = v + h·(u − λ)/m, x⁺ = x + h·v⁺
            np.subtract(u, lam, out=t)
            t *= h
            t /= m
            v += t
            np.multiply(v, h, out=t)
            x += t
            np.greater(lam, 0.0, out=flag)
            np.subtract(wall, x, out=t)
            np.less_equal(t, tol, out=flag2)
            np.logical_or(flag, flag2, out=contact)  # as 0/1 floats
            o = observations[k]
            if math.isfinite(o):  # weights *= exp(−½·z·z), z = (o − x)/σ
                np.subtract(o, x, out=t)
                t /= obs_noise
                np.multiply(t, -0.5, out=t2)
                t2 *= t
                np.exp(t2, out=t2)
                weights *= t2
            weights += 1.0e-300  # the book's guard against all-zero weights
            weights /= weights.sum()  # np.sum's reduction, without its dispatch (0.7 µs a call)
            trace[k, 0] = np.dot(x, weights)
            trace[k, 1] = np.dot(weights, contact)
            np.multiply(weights, weights, out=t)
            if 1.0 / t.sum() < p.ess_threshold * n:
                idx = systematic_resample(weights)
                np.take(x, idx, out=spare)
                x, spare = spare, x
                np.take(v, idx, out=spare)
                v, spare = spare, v
                weights.fill(1.0 / n)
        return trace


class PFilter(Implementation):
    """pfilter's ``ParticleFilter``: state columns (x, v, contact), dynamics does the noisy-input
    step, ``weight_fn`` the Gaussian likelihood, ``n_eff_threshold`` = 0.5."""

    name = "pfilter"
    library = "pfilter"

    def run(self, steps: int) -> F64:
        pfilter = importlib.import_module("pfilter")
        p, pr, n = self.p, self.problem, self.n
        rng = np.random.default_rng(self.seed)
        np.random.seed(self.seed % 2**32)  # pfilter's resamplers use numpy's global random state

        def prior(count: int) -> F64:
            return np.column_stack(
                [
                    pr.obs0 + p.init_pos_spread * rng.standard_normal(count),
                    p.prior_vel_mean + p.init_vel_spread * rng.standard_normal(count),
                    np.zeros(count),
                ]
            )

        def dynamics(s: F64, reading: float = 0.0, **_: Any) -> F64:
            xn, vn, c = rigid_nipf_move(s[:, 0], s[:, 1], reading, rng.standard_normal(s.shape[0]), p)
            return np.column_stack([xn, vn, c])

        def observe(s: F64, **_: Any) -> F64:
            return s[:, :1]

        def no_noise(s: F64, **_: Any) -> F64:  # the noise is on the input, inside ``dynamics``
            return s

        def weight(hyp: F64, obs: F64, **_: Any) -> F64:
            return np.exp(_loglik(hyp[:, 0], float(obs[0, 0]), p))

        pf = pfilter.ParticleFilter(
            prior_fn=prior,
            observe_fn=observe,
            dynamics_fn=dynamics,
            noise_fn=no_noise,
            weight_fn=weight,
            n_particles=n,
            resample_fn=self._tally(pfilter.systematic_resample),
            n_eff_threshold=p.ess_threshold,
        )
        trace = np.empty((steps, 2))
        self.events = []
        for k in range(steps):
            self._step = k
            o = pr.obs[k]
            pf.update(np.array([o]) if np.isfinite(o) else None, reading=float(pr.reading[k]))
            trace[k, 0] = pf.mean_state[0]
            trace[k, 1] = np.dot(pf.original_weights, pf.original_particles[:, 2])
        return trace


class Particles(Implementation):
    """particles (N. Chopin): a ``FeynmanKac`` model (M0, M, logG) run by ``SMC`` with
    ``resampling="systematic"``, ``ESSrmin=0.5``. Particle arrays (N, 3): x, v, contact."""

    name = "particles"
    library = "particles"

    def run(self, steps: int) -> F64:
        particles = importlib.import_module("particles")
        p, pr, n = self.p, self.problem, self.n
        rng = np.random.default_rng(self.seed)
        np.random.seed(self.seed % 2**32)  # particles' resamplers use numpy's global random state

        def move(t: int, xp: F64) -> F64:
            xn, vn, c = rigid_nipf_move(xp[:, 0], xp[:, 1], pr.reading[t], rng.standard_normal(xp.shape[0]), p)
            return np.column_stack([xn, vn, c])

        class ContactFK(particles.FeynmanKac):  # type: ignore[misc,valid-type,name-defined]
            def M0(self, count: int) -> F64:
                x0 = np.column_stack(
                    [
                        pr.obs0 + p.init_pos_spread * rng.standard_normal(count),
                        p.prior_vel_mean + p.init_vel_spread * rng.standard_normal(count),
                        np.zeros(count),
                    ]
                )
                return move(0, x0)

            def M(self, t: int, xp: F64) -> F64:
                return move(t, xp)

            def logG(self, t: int, xp: F64, x: F64) -> F64:
                o = pr.obs[t]
                return _loglik(x[:, 0], o, p) if np.isfinite(o) else np.zeros(x.shape[0])

        smc = particles.SMC(fk=ContactFK(T=steps), N=n, resampling="systematic", ESSrmin=p.ess_threshold, collect="off")
        trace = np.empty((steps, 2))
        self.events = []
        for k in range(steps):
            seen = 0 if k == 0 else len(smc.W)  # what a resampling at this iteration is given
            next(smc)
            # particles resamples the weights of step k−1 at the start of iteration k
            if smc.rs_flag:
                self.events.append((k - 1, seen))
            w = smc.W
            trace[k, 0] = np.dot(w, smc.X[:, 0])
            trace[k, 1] = np.dot(w, smc.X[:, 2])
        return trace


class StoneSoup(Implementation):
    """Stone Soup: ``ParticlePredictor`` with a custom transition model (the noisy-input rigid
    step), ``ParticleUpdater`` with a ``LinearGaussian`` position measurement, then
    ``ESSResampler(SystematicResampler)`` (threshold N/2) applied after the estimates are read.
    A run keeps only the current state, as a long filter run must: each prediction's link to its
    prior (``parent``, through which every state reaches all earlier ones) is cut, and the
    predictor's and updater's result caches (``lru_cache``, 128 entries each) are cleared after
    every step. With them a run held every step's particles (33 MB per step at 1e6: the
    benchmark was killed out of memory at 24 GB)."""

    name = "Stone Soup"
    library = "stonesoup"

    def run(self, steps: int) -> F64:
        import datetime

        LinearGaussian = _stonesoup("models.measurement.linear").LinearGaussian
        ParticlePredictor = _stonesoup("predictor.particle").ParticlePredictor
        Detection = _stonesoup("types.detection").Detection
        SingleHypothesis = _stonesoup("types.hypothesis").SingleHypothesis
        ParticleUpdater = _stonesoup("updater.particle").ParticleUpdater
        p, pr = self.p, self.problem
        rng = np.random.default_rng(self.seed)
        np.random.seed(self.seed % 2**32)  # Stone Soup's resamplers use numpy's global random state
        measurement = LinearGaussian(ndim_state=3, mapping=(0,), noise_covar=np.array([[p.obs_noise**2]]))
        predictor = ParticlePredictor(_rigid_transition(p, rng))
        updater = ParticleUpdater(measurement_model=measurement, resampler=None)
        self.events = []
        resampler = self._resampler()
        t0 = datetime.datetime(2000, 1, 1)
        dt = datetime.timedelta(seconds=p.dt)
        state = self._prior(rng, t0)
        trace = np.empty((steps, 2))
        for k in range(steps):
            self._step = k
            when = t0 + (k + 1) * dt
            pred = predictor.predict(state, timestamp=when, reading=float(pr.reading[k]))
            pred.parent = None  # see the docstring
            if np.isfinite(pr.obs[k]):
                det = Detection(np.array([[pr.obs[k]]]), timestamp=when, measurement_model=measurement)
                post = updater.update(SingleHypothesis(pred, det))
            else:
                post = pred
            w = np.exp(np.asarray(post.log_weight, np.float64))
            sv = np.asarray(post.state_vector, np.float64)
            trace[k, 0] = np.dot(w, sv[0]) / w.sum()
            trace[k, 1] = np.dot(w, sv[2]) / w.sum()
            state = resampler.resample(post)
            # the predictor's and updater's result caches (see the docstring)
            ParticlePredictor.predict.__wrapped__.cache_clear()
            ParticleUpdater.predict_measurement.cache_clear()
        return trace

    def _prior(self, rng: np.random.Generator, when: Any) -> Any:
        """The prior x ~ N(o_0, σ_x0), v ~ N(v0, σ_v0), contact 0, as a ``ParticleState`` of equal weights."""
        p, pr, n = self.p, self.problem, self.n
        sv0 = np.vstack(
            [
                pr.obs0 + p.init_pos_spread * rng.standard_normal(n),
                p.prior_vel_mean + p.init_vel_spread * rng.standard_normal(n),
                np.zeros(n),
            ]
        )
        StateVectors = _stonesoup("types.array").StateVectors
        ParticleState = _stonesoup("types.state").ParticleState
        return ParticleState(state_vector=StateVectors(sv0), log_weight=np.full(n, -math.log(n)), timestamp=when)

    def _resampler(self) -> Any:
        """``ESSResampler`` (threshold N/2) over Stone Soup's systematic resampler, each call of
        which records (the step being filtered, particles given) in ``events``."""
        resamplers = _stonesoup("resampler.particle")
        impl = self

        class Counted(resamplers.SystematicResampler):  # type: ignore[misc,valid-type,name-defined]
            """Stone Soup's systematic resampler, recording what it is given."""

            def resample(self, particles: Any, nparts: int | None = None) -> Any:
                impl.events.append((impl._step, len(particles)))
                return super().resample(particles, nparts)

        return resamplers.ESSResampler(threshold=self.p.ess_threshold * self.n, resampler=Counted())


def _stonesoup(module: str) -> Any:
    return importlib.import_module(f"stonesoup.{module}")


def _rigid_transition(params: Params, rng: np.random.Generator) -> Any:
    """A Stone Soup ``TransitionModel`` for the noisy-input rigid step, state (x, v, contact),
    drawing its input noise from ``rng``."""
    Property = _stonesoup("base").Property
    TransitionModel = _stonesoup("models.transition.base").TransitionModel
    StateVectors = _stonesoup("types.array").StateVectors

    class RigidWallInputNoise(TransitionModel):  # type: ignore[misc,valid-type]
        """The noisy-input rigid wall step; state (x, v, contact)."""

        params: Any = Property(doc="csfilter Params")

        @property
        def ndim_state(self) -> int:
            return 3

        def function(self, state: Any, noise: Any = False, reading: float = 0.0, **_: Any) -> Any:
            sv = np.asarray(state.state_vector)
            xn, vn, c = rigid_nipf_move(sv[0], sv[1], reading, rng.standard_normal(sv.shape[1]), self.params)
            return StateVectors(np.vstack([xn, vn, c]))

        def rvs(self, num_samples: int = 1, **_: Any) -> Any:
            raise NotImplementedError

        def pdf(self, state1: Any, state2: Any, **_: Any) -> Any:
            raise NotImplementedError

    return RigidWallInputNoise(params=params)


REFERENCE = Csfilter
IMPLEMENTATIONS: tuple[type[Implementation], ...] = (
    Csfilter,
    CsfilterPerStep,
    NumpyReference,
    FilterPy,
    PFilter,
    Particles,
    StoneSoup,
)
PEERS: tuple[type[Implementation], ...] = (FilterPy, PFilter, Particles, StoneSoup)


def available(impl: type[Implementation]) -> str | None:
    """None if ``impl`` can run here, else why not (e.g. its library is not installed)."""
    if not impl.library:
        return None
    try:
        importlib.import_module(impl.library)
    except Exception as e:  # an import may fail in many ways (missing deps, numpy ABI)
        return f"{impl.library} not importable: {type(e).__name__}: {e}"
    return None
