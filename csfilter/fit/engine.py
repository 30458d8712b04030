"""``fit``: the parameters of a filter estimated from a log by maximising its marginal likelihood.

The objective is the filter's own estimate ℓ̂(θ) = log p̂(o_1:T | θ) (:mod:`.objective`), with
the same filter seeds at every θ (common random numbers). ℓ̂ is then a smooth function of θ
but for small jumps where a resampling picks another particle, and its Monte-Carlo error has a
part common to every θ of a seed (an offset) and a smooth part that differs by seed. So the
optimum and its curvature are read off a response surface (:mod:`.surface`) rather than chased
by an optimiser step by step:

0. A coarse grid over the parameters the log gives no start for (K, C): far from their values
   the filter's likelihood is too noisy (tens of nats) and falls too steeply for a local method.
1. Scale: probes along each parameter alone, for the width over which each one's ℓ̂ falls by
   25 nats (the parameters' scales differ by orders of magnitude).
2. Locate and settle: a ball design of cells (:func:`~.surface.design_points`) in those widths, a
   quadratic fitted by weighted least squares, and a trust-region step to its maximiser; each new
   design shaped by the last surface's curvature. Once the maximiser lies inside, the design is
   laid in the surface's own metric (±``span`` standard errors in every direction) and re-centred
   until the maximiser lies within one standard error of its centre.
3. Replicate: the settled design is run with ``replicates`` seeds, each seed's design its own
   scrambled Sobol set shifted by up to one standard error (so that the seeds differ by all that
   moves the estimate, the particles and where the points fall), and re-centred and re-shaped on
   the pooled surface until it is concave, centred and shaped (at most ``max_replicate`` designs).
   Every surface from the settling on is fitted to all the evaluations so far within 1.5 design
   radii (with common random numbers a seed's values lie on one surface, so the designs add up),
   with one intercept and one gradient per seed and the curvature shared. The pooled maximiser
   −H⁻¹ḡ is the estimate, −H the observed information, and the seeds' own maximisers −H⁻¹g_s
   measure its Monte-Carlo error.
4. Profile (``profile=True``): along each parameter's profile path, the likelihood-ratio interval
   (:meth:`~.profile.Profiling.profile`).

Standard errors: Var = (−H)⁻¹ + Var_MC on the fitted scale, where (−H)⁻¹ is the inverse
observed information of the pooled surface and Var_MC the covariance of the seeds' maximisers
divided by the number of seeds (the pooled maximiser is their mean). Intervals: ẑ ± q·SE on the
fitted scale, mapped back (a log-scaled parameter's interval is asymmetric and positive), q the
97.5 % point of Student's t with the Welch–Satterthwaite degrees of freedom of Var (Var_MC has
R − 1; 1.96 when it is negligible). A parameter at a bound, a flat direction or a surface that is
not concave is a warning in the result, never a silent number.

One job: this file is the search (:class:`_Search`, stages 0-3 above, and :func:`fit`, which
runs it); it is long because the stages share one state, the evaluations pooled so far. The
profile step (:mod:`.profile`), the options and the result (:mod:`.result`), the surfaces
(:mod:`.surface`) and the objective (:mod:`.objective`) are their own modules.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np

from ..params import ConfigError, RunConfig
from ..scenario import Trajectory, log_config, log_wall_defaults
from .objective import Executor, FitCell, run_locally
from .profile import Profiling
from .result import FitOptions, FitResult
from .surface import Quadratic, design_points, fit_quadratic, trust_region_step
from .table import FITTABLE, LogStats, default_names, log_stats, parse_names

__all__ = [
    "DEFAULT_FILTER",
    "DEFAULT_MODEL",
    "DEFAULT_PARTICLES",
    "FitOptions",
    "FitResult",
    "Progress",
    "base_config",
    "fit",
]

DEFAULT_FILTER = "nipf"
DEFAULT_MODEL = "compliant"
DEFAULT_PARTICLES = 1000
Z95 = 1.959963984540054
# while locating, each design spans this fall of the log-likelihood along every direction, nats
_LOCATE_DROP = 25.0
# once the surface is concave but its maximiser is not yet inside the design
_NEAR_DROP = 6.0
# the widest half-width of a design in a log-scaled parameter (a factor e each way)
_MAX_LOG_WIDTH = 1.0
# locating hands over when two steps in a row gain less than this, nats
_STALL = 3.0
# the coarse grid's most cells
_MAX_COARSE = 150
# the final surfaces pool every evaluation within this radius of the design's centre (unit
# coordinates: the design itself has radius 1)
_POOL_RADIUS = 1.5

Progress = Callable[[str, int, int], None]
"""progress(stage, cells done, cells in the batch): after every cell of a batch."""


def base_config(
    trajectory: Trajectory,
    config: RunConfig | Mapping[str, Any] | None = None,
    *,
    filter: str | None = None,
    model: str | None = None,
    particles: int | None = None,
) -> tuple[RunConfig, str | None]:
    """The config a fit runs on the log: ``config`` (default: the defaults) with one filter and one
    model (given, else the config's first, else NIPF with the compliant model), no Kalman, no
    traces, K and C given to the filter (their priors ``known``: the fit estimates them), the wall
    as ``csfilter run --log`` takes it (estimated from the log's range unless the config gives it),
    and the log's time step and length. Returns it and the note of what the log assumed."""
    data: dict[str, Any] = dict(config.to_dict() if isinstance(config, RunConfig) else (config or {}))
    given = isinstance(config, RunConfig) or (config is not None and ("filters" in config or "models" in config))
    data["filters"] = [filter or (next(iter(data["filters"])) if given and "filters" in data else DEFAULT_FILTER)]
    data["models"] = [model or (next(iter(data["models"])) if given and "models" in data else DEFAULT_MODEL)]
    params = dict(data.get("params", {}))
    if particles is not None:
        params["particles"] = particles
    elif "particles" not in params:
        params["particles"] = DEFAULT_PARTICLES
    params["stiffness_prior"] = "known"
    params["damping_prior"] = "known"
    data["params"] = params
    data.update(kalman=False, traces="none", trials=1)
    data, note = log_wall_defaults(data, trajectory)
    return log_config(RunConfig.from_dict(data), trajectory), note


class _Runner:
    """Evaluates batches of points through the executor, counting them and keeping every one."""

    def __init__(self, execute: Executor, names: Sequence[str], progress: Progress | None, should_stop: Any):
        self.execute = execute
        self.names = tuple(names)
        self.progress = progress
        self.should_stop = should_stop
        self.count = 0
        self.failures: list[str] = []

    def __call__(self, stage: str, points: Sequence[Mapping[str, float]], seeds: Sequence[int]) -> np.ndarray:
        cells = [
            FitCell(self.count + i, tuple((n, float(p[n])) for n in self.names), int(s))
            for i, (p, s) in enumerate(zip(points, seeds, strict=True))
        ]
        out = np.full(len(cells), np.nan)
        first = self.count
        done = 0
        for cell, res in self.execute(cells):
            if isinstance(res, BaseException):
                self.failures.append(f"{type(res).__name__}: {res}")
                out[cell.index - first] = -math.inf
            else:
                out[cell.index - first] = float(res)
            done += 1
            if self.progress is not None:
                self.progress(stage, done, len(cells))
            if self.should_stop is not None and self.should_stop():
                raise KeyboardInterrupt("the fit was stopped")
        if np.isnan(out).any():
            raise RuntimeError(f"{int(np.isnan(out).sum())} of {len(cells)} cells returned no result")
        self.count += len(cells)
        return out


def fit(
    trajectory: Trajectory,
    config: RunConfig | Mapping[str, Any] | None = None,
    *,
    names: str | Sequence[str] | None = None,
    filter: str | None = None,
    model: str | None = None,
    particles: int | None = None,
    start: Mapping[str, float] | None = None,
    bounds: Mapping[str, tuple[float, float]] | None = None,
    options: FitOptions | None = None,
    execute: Executor | None = None,
    progress: Progress | None = None,
    should_stop: Callable[[], bool] | None = None,
) -> FitResult:
    """Fit the parameters ``names`` (default: those the log can tell for the chosen filter and
    model, :func:`~csfilter.fit.table.default_names`) of one filter to trial 0 of ``trajectory``
    by maximising its marginal likelihood; see the module docstring for how.

    config : the run config the others come from (a RunConfig or its dict; default the
    defaults), made a fit's by :func:`base_config`. start, bounds : override the values the log
    gives (natural units). execute : runs the cells (default: here, one after the other).
    progress : ``progress(stage, done, total)`` per cell. Raises
    :class:`~csfilter.params.ConfigError` for a bad name, start or bound.
    """
    t0 = time.perf_counter()
    opt = options or FitOptions()
    base, note = base_config(trajectory, config, filter=filter, model=model, particles=particles)
    variant, mdl = base.filters[0], base.models[0]
    stats = log_stats(trajectory)
    chosen = parse_names(names, variant, mdl) if names is not None else default_names(variant, mdl, stats)
    notes = [note] if note else []
    if names is None:
        notes.append(_default_note(chosen, variant, mdl, stats))
    starts, bnds = _starts_and_bounds(chosen, base, stats, start or {}, bounds or {})
    notes += [f"{n}: start {starts[n][0]:.4g} {FITTABLE[n].unit} from {starts[n][1]}" for n in chosen]
    if not chosen:
        raise ConfigError([("fit", "no parameter to fit")])
    # the base config carries the starts, so that a cell that sets only some names is consistent
    base = base.replace(params={n: starts[n][0] for n in chosen})
    run = _Runner(execute or run_locally(trajectory, base), chosen, progress, should_stop)
    search = _Search(chosen, base, starts, bnds, opt, run)
    return search.run(t0, notes, stats)


def _default_note(chosen: Sequence[str], variant: str, model: str, stats: LogStats) -> str:
    left = []
    if model == "compliant" and stats.has_contact is False:
        left.append("stiffness and damping (the log's contact column never touches)")
    if model != "compliant":
        left.append("stiffness and damping (the rigid model has none)")
    return f"fitted by default for {variant}/{model}: {', '.join(chosen)}" + (
        f"; not fitted: {'; '.join(left)}" if left else ""
    )


def _starts_and_bounds(
    names: Sequence[str],
    base: RunConfig,
    stats: LogStats,
    start: Mapping[str, float],
    bounds: Mapping[str, tuple[float, float]],
) -> tuple[dict[str, tuple[float, str]], dict[str, tuple[float, float]]]:
    errors: list[tuple[str, str]] = []
    for n in list(start) + list(bounds):
        if n not in names:
            errors.append(
                (f"start.{n}" if n in start else f"bounds.{n}", f"{n!r} is not fitted; fitted: {', '.join(names)}")
            )
    starts: dict[str, tuple[float, str]] = {}
    for n in FITTABLE:  # table order: K before C, whose start may use it
        if n not in names:
            continue
        if n in start:
            starts[n] = (float(start[n]), "given")
        else:
            starts[n] = FITTABLE[n].start_value(stats, base.params, {k: v for k, (v, _) in starts.items()})
    out_b: dict[str, tuple[float, float]] = {}
    for n in names:
        f = FITTABLE[n]
        s = starts[n][0]
        lo, hi = (float(bounds[n][0]), float(bounds[n][1])) if n in bounds else f.bounds(s, base.params)
        if not (lo < hi) or (f.transform.name == "log" and lo <= 0):
            errors.append(
                (
                    f"bounds.{n}",
                    f"got [{lo:g}, {hi:g}]; need 0 < low < high"
                    if f.transform.name == "log"
                    else f"got [{lo:g}, {hi:g}]; need low < high",
                )
            )
        elif not lo <= s <= hi:
            errors.append((f"start.{n}", f"the start {s:g} {f.unit} is outside the bounds [{lo:g}, {hi:g}]"))
        out_b[n] = (lo, hi)
    if errors:
        raise ConfigError(errors)
    return {n: starts[n] for n in names}, out_b


class _Search(Profiling):
    """The two stages and the replicated final design, on the fitted scale z."""

    def __init__(
        self,
        names: Sequence[str],
        base: RunConfig,
        starts: Mapping[str, tuple[float, str]],
        bounds: Mapping[str, tuple[float, float]],
        opt: FitOptions,
        run: _Runner,
    ):
        self.names = tuple(names)
        self.d = len(names)
        self.base = base
        self.starts = starts
        self.bounds = bounds
        self.opt = opt
        self.run_cells = run
        self.tf = [FITTABLE[n].transform for n in names]
        self.lo = np.array([t.forward(bounds[n][0]) for t, n in zip(self.tf, names, strict=True)])
        self.hi = np.array([t.forward(bounds[n][1]) for t, n in zip(self.tf, names, strict=True)])
        self.unit = design_points(self.d, opt.design_seed)
        self.log_scaled = np.array([t.name == "log" for t in self.tf])
        self.history: list[dict[str, Any]] = []
        self.warnings: list[str] = []
        # every evaluation near the optimum (settle and replicate designs): z, ℓ, filter seed
        self.pool_z: list[np.ndarray] = []
        self.pool_y: list[np.ndarray] = []
        self.pool_seed: list[np.ndarray] = []
        self.randomised = 0  # randomised designs laid so far (each draws its own shifts and scrambles)
        self.settled = False  # a replicated surface was concave, centred and shaped like its design

    # ---------------------------------------------------------------- helpers
    def natural(self, z: np.ndarray) -> dict[str, float]:
        return {n: t.inverse(float(v)) for n, t, v in zip(self.names, self.tf, z, strict=True)}

    def evaluate(
        self, stage: str, c: np.ndarray, m: np.ndarray, seeds: Sequence[int], randomise: bool = False
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The design around c (z = c + M·u, clipped to the bounds) for each seed: (u, ℓ, seed index).

        ``randomise``: each seed's design its own, independently scrambled Sobol set, moved by a
        random shift of at most one standard error (|δu| ≤ 1/span) — so that the seeds'
        maximisers differ by all that makes the final estimate vary from one run to the next (the
        particles, and where the design's points fall on a surface that is not exactly quadratic),
        not by the particles alone, and their spread measures that (the replicates of randomised
        quasi-Monte Carlo)."""
        units: list[np.ndarray] = []
        for seed in seeds:
            if randomise:
                rng = np.random.default_rng([self.opt.design_seed, int(seed), self.randomised])
                shift = rng.standard_normal(self.d)
                shift *= rng.uniform() ** (1.0 / self.d) / max(float(np.linalg.norm(shift)), 1e-300) / self.opt.span
                scramble = int(rng.integers(2**31))
                units.append(design_points(self.d, scramble) + shift[None, :])
            else:
                units.append(self.unit)
        if randomise:
            self.randomised += 1
        zs = [np.clip(c[None, :] + unit @ m.T, self.lo, self.hi) for unit in units]
        pts = [self.natural(row) for z in zs for row in z]
        ys = self.run_cells(stage, pts, [s for s, z in zip(seeds, zs, strict=True) for _ in z])
        z_all = np.vstack(zs)
        if stage in ("settle", "replicate"):
            self.pool_z.append(z_all)
            self.pool_y.append(np.asarray(ys, np.float64))
            self.pool_seed.append(
                np.concatenate([np.full(len(z), s, np.int64) for s, z in zip(seeds, zs, strict=True)])
            )
        u = np.linalg.solve(m, (z_all - c[None, :]).T).T
        idx = np.concatenate([np.full(len(z), i, np.int64) for i, z in enumerate(zs)])
        return u, np.asarray(ys, np.float64), idx

    def pooled(
        self, c: np.ndarray, m: np.ndarray, seeds: Sequence[int], radius: float = _POOL_RADIUS
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, Quadratic | None]:
        """The quadratic fitted, in the unit coordinates of the design (c, M), to every evaluation
        near the optimum so far with one of ``seeds`` that lies within ``radius`` of the centre
        (the settle and replicate designs: with common random numbers, a seed's values at any
        point lie on one surface, so designs laid one after the other add up instead of replacing
        each other). One intercept per seed, and one gradient per seed when there are several.
        Returns (u, ℓ, seed index, the surface or None)."""
        z = np.vstack(self.pool_z)
        y = np.concatenate(self.pool_y)
        sd = np.concatenate(self.pool_seed)
        u = np.linalg.solve(m, (z - c[None, :]).T).T
        near = (np.linalg.norm(u, axis=1) <= radius) & np.isin(sd, np.asarray(seeds, np.int64))
        index = {int(v): k for k, v in enumerate(seeds)}
        u, y = u[near], y[near]
        s = np.array([index[int(v)] for v in sd[near]], np.int64)
        try:
            q = fit_quadratic(u, y, self.weights(y, s), s, seed_gradients=len(seeds) > 1)
        except ValueError:
            q = None
        return u, y, s, q

    def weights(self, y: np.ndarray, s: np.ndarray) -> np.ndarray:
        w = np.zeros_like(y)
        for k in np.unique(s):
            sel = (s == k) & np.isfinite(y)
            if sel.any():
                drop = y[sel].max() - y[sel]
                w[sel] = 1.0 / (1.0 + (drop / self.opt.weight_scale) ** 2)
        return w

    def record(self, stage: str, c: np.ndarray, m: np.ndarray, q: Quadratic | None, y: np.ndarray) -> None:
        self.history.append(
            {
                "stage": stage,
                "centre": self.natural(c),
                "half_widths_fitted_scale": [float(x) for x in np.sqrt((m @ m.T).diagonal())],
                "cells": int(y.size),
                "best": float(np.max(y[np.isfinite(y)])) if np.isfinite(y).any() else None,
                "lost": int((~np.isfinite(y)).sum()),
                "concave": None if q is None else q.concave,
                "resid_sd": None if q is None else q.resid_sd,
            }
        )

    # ---------------------------------------------------------------- stages
    def run(self, t0: float, notes: list[str], stats: LogStats) -> FitResult:
        c0 = np.array([t.forward(self.starts[n][0]) for t, n in zip(self.tf, self.names, strict=True)])
        step = np.minimum(np.array([FITTABLE[n].step for n in self.names]), 0.5 * (self.hi - self.lo))
        c0 = self.coarse(c0)
        c, width = self.scale(c0, step, _LOCATE_DROP)
        c, m = self.locate(c, np.diag(width))
        c, metric = self.settle(c, m @ m.T / _LOCATE_DROP * 0.5)
        return self.finish(c, metric, t0, notes, stats)

    def coarse(self, c: np.ndarray) -> np.ndarray:
        """The best point of a grid over the bounds of the parameters with a ``coarse`` count in
        the table (the others at their starts); at most _MAX_COARSE cells, fewer points each."""
        idx = [j for j, n in enumerate(self.names) if FITTABLE[n].coarse > 0]
        if not idx:
            return c
        counts = [FITTABLE[self.names[j]].coarse for j in idx]
        while math.prod(counts) > _MAX_COARSE:
            counts = [max(3, k - 1) for k in counts]
        axes = [np.linspace(self.lo[j], self.hi[j], k + 2)[1:-1] for j, k in zip(idx, counts, strict=True)]
        grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, len(idx))
        zs = np.repeat(c[None, :], len(grid), axis=0)
        zs[:, idx] = grid
        y = self.run_cells("coarse grid", [self.natural(z) for z in zs], [self.opt.seed] * len(zs))
        fin = np.isfinite(y)
        i = int(np.argmax(np.where(fin, y, -np.inf)))
        self.history.append(
            {
                "stage": "coarse grid",
                "parameters": [self.names[j] for j in idx],
                "cells": int(y.size),
                "lost": int((~fin).sum()),
                "best": float(y[i]) if fin.any() else None,
                "centre": self.natural(zs[i]),
            }
        )
        return zs[i] if fin.any() else c

    def scale(self, c: np.ndarray, step: np.ndarray, target: float) -> tuple[np.ndarray, np.ndarray]:
        """Probes along each parameter alone (±1/16, ±1/4, ±1 of ``step``): the half-width over
        which each one's log-likelihood falls by ``target`` nats (the parameters' scales differ by
        orders of magnitude), and the best probe as the new centre."""
        opt = self.opt
        fracs = np.array([1 / 16, 1 / 4, 1.0])
        pts = [c]
        for j in range(self.d):
            for f in fracs:
                for sign in (1.0, -1.0):
                    z = c.copy()
                    z[j] += sign * f * step[j]
                    pts.append(self._clip(z))
        zs = np.array(pts)
        y = self.run_cells("scale", [self.natural(z) for z in zs], [opt.seed] * len(zs))
        y0 = float(y[0])
        width = step.copy()
        for j in range(self.d):
            best = None
            for k, f in enumerate(fracs):
                yp, ym = y[1 + j * 6 + 2 * k], y[2 + j * 6 + 2 * k]
                dp, dm = zs[1 + j * 6 + 2 * k, j] - c[j], c[j] - zs[2 + j * 6 + 2 * k, j]
                if not (np.isfinite(yp) and np.isfinite(ym)) or dp <= 0 or dm <= 0:
                    continue
                # the parabola through (−dm, ym), (0, y0), (dp, yp): its z² coefficient
                a = ((yp - y0) / dp + (ym - y0) / dm) / (dp + dm)
                drop = y0 - min(yp, ym)
                if best is None or drop <= 4 * target:
                    best = (a, f)
                if drop > target:
                    break
            if best is None:
                width[j] = step[j] / 16
            elif best[0] < 0:
                width[j] = math.sqrt(target / -best[0])
            else:
                width[j] = 2.0 * best[1] * step[j]  # no curvature seen within the probes
        width = np.clip(width, 1e-6 * (self.hi - self.lo), np.minimum(0.5 * (self.hi - self.lo), _cap(self.log_scaled)))
        fin = np.isfinite(y)
        i_best = int(np.argmax(np.where(fin, y, -np.inf)))
        self.record("scale", c, np.diag(width), None, y)
        return zs[i_best], width

    def locate(self, c: np.ndarray, m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Trust-region steps on quadratics fitted over ball designs z = c + M·u, each new M shaped
        by the last surface's curvature so that every eigen-direction spans a fall of
        _LOCATE_DROP nats. Far from the optimum the filter's noise is several nats (the model is
        wrong there and its particles degenerate), so the designs must span far more than that;
        it hands over to :meth:`settle` once two steps in a row gain less than _STALL nats or the
        surface's maximiser lies inside its design. Returns the centre and the last M."""
        opt = self.opt
        prev: tuple[np.ndarray, np.ndarray, float] | None = None  # (centre, M, its ℓ)
        gains: list[float] = []
        noise = 1.0  # the last fit's residual sd: far from the optimum the filter's noise is larger
        m_min = m / 8.0  # never smaller than this: a design inside the noise shows nothing
        for _ in range(opt.max_locate):
            u, y, s = self.evaluate("locate", c, m, [opt.seed])
            f_c = float(y[0])  # the design's first point is its centre
            if prev is not None:
                if not f_c > prev[2] - max(1.0, 2.0 * noise):
                    # the step made things worse: back to where it started (or to a point of this
                    # design that beats it), in a smaller design
                    self.record("locate (step refused)", c, m, None, y)
                    fin = np.isfinite(y)
                    i_best = int(np.argmax(np.where(fin, y, -np.inf)))
                    better = float(y[i_best]) > prev[2] + 1.0
                    gains.append(float(y[i_best]) - prev[2] if better else 0.0)
                    c = self._clip(c + m @ u[i_best]) if better else prev[0]
                    m, prev = self._at_least(prev[1] * 0.5, m_min), None
                    if len(gains) >= 2 and sum(gains[-2:]) < _STALL:
                        break
                    continue
                gains.append(f_c - prev[2])
            fin = np.isfinite(y)
            drops = np.where(fin, np.max(y[fin]) - y, 0.0)
            # far points inform the direction, not the curvature; but while locating the design's
            # values spread over tens of nats, so the weights' scale is their median fall
            tau = max(opt.weight_scale, float(np.median(drops[fin])))
            try:
                q = fit_quadratic(u, y, np.where(fin, 1.0 / (1.0 + (drops / tau) ** 2), 0.0), s)
            except ValueError:
                q = None
            self.record("locate", c, m, q, y)
            i_best = int(np.argmax(np.where(fin, y, -np.inf)))
            if q is None:
                prev, c, m = (c, m, f_c), self._clip(c + m @ u[i_best]), self._at_least(m * 0.5, m_min)
                continue
            noise = q.resid_sd
            inside = q.concave and float(np.linalg.norm(q.argmax())) < 0.7
            step = q.argmax() if inside else trust_region_step(q.g, q.H, radius=1.0)
            if float(y[i_best]) > float(q.value(step)[0]) + 1.0:  # a design point beats the surface's own step
                step = u[i_best]
            prev = (c, m, f_c)
            c = self._clip(c + m @ step)
            m = self._at_least(self._reshape(m, q, _LOCATE_DROP), m_min)
            if inside or (len(gains) >= 2 and sum(gains[-2:]) < _STALL):
                break
        return c, m

    def settle(self, c: np.ndarray, metric: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Quadratics on designs of ±span standard errors (a ball in the surface's own metric),
        re-centred on each fit's maximiser until it lies within one standard error of the
        design's centre. The design's shape follows a fit only where it is off by more than a
        factor 2 along some direction (one fit's curvature is itself noisy; a shape right within
        a factor 2 holds a quadratic as well), growing a direction where the surface is flat
        within the filter's noise and shrinking one where no quadratic holds. Returns the centre
        and the covariance of the last concave surface, (−H_z)⁻¹."""
        opt = self.opt
        final_drop = 0.5 * opt.span**2
        q: Quadratic | None = None
        last_cov: np.ndarray | None = None
        m = self._design_matrix(metric)
        for _ in range(opt.max_settle):
            _, y_new, _ = self.evaluate("settle", c, m, [opt.seed])
            u, y, _s, q = self.pooled(c, m, [opt.seed])
            self.record("settle", c, m, q, y_new)
            fin = np.isfinite(y)
            if q is None or not q.concave:
                i_best = int(np.argmax(np.where(fin, y, -np.inf)))
                if float(y[i_best]) > float(y[0]) + 1.0:  # a clearly better point: centre there
                    c = self._clip(c + m @ u[i_best])
                spread = float(np.ptp(y[fin])) if fin.sum() > 1 else 0.0
                noise = q.resid_sd if q is not None else math.inf
                # a fit that holds (its residuals small beside the values' spread) but is not
                # concave has a direction too short to show its curvature: grow that one (and
                # shape the others); a fit that does not hold is too wide for a quadratic
                m = self._reshape(m, q, final_drop, limit=2.0) if q is not None and noise < 0.2 * spread else m * 0.5
                continue
            ustar = q.argmax()
            last_cov = m @ np.linalg.inv(-q.H) @ m.T
            if float(np.linalg.norm(ustar)) * opt.span < 1.0:
                return self._clip(c + m @ ustar), last_cov
            c = self._clip(c + m @ (ustar if float(np.linalg.norm(ustar)) < 1.0 else trust_region_step(q.g, q.H, 1.0)))
            lam = np.linalg.eigvalsh(q.H)
            off = np.sqrt(2.0 * final_drop / -lam)
            if off.max() > 2.0 or off.min() < 0.5:
                m = self._reshape(m, q, final_drop, limit=2.0)
        # not centred yet: the replicated designs go on from here (and warn if they do not get there)
        self.history.append({"stage": "settle", "note": f"not centred after {opt.max_settle} designs"})
        if last_cov is not None:
            return c, last_cov
        return c, (m @ m.T) / opt.span**2

    def _reshape(self, m: np.ndarray, q: Quadratic, drop: float, limit: float = 4.0) -> np.ndarray:
        """The next design's M: along each eigen-direction v of H (unit coordinates) the half-width
        at which the surface falls by ``drop`` nats, sqrt(2·drop/|λ|) (at most ``limit`` times
        the current one and at least 1/limit; twice it where the surface is flat or convex)."""
        lam, vec = np.linalg.eigh(q.H)
        scale = np.where(lam < 0, np.sqrt(2.0 * drop / np.maximum(-lam, 1e-300)), 2.0)
        scale = np.clip(scale, 1.0 / limit, limit)
        new = m @ vec @ np.diag(scale)
        return self._capped(new)

    @staticmethod
    def _at_least(m: np.ndarray, m_min: np.ndarray) -> np.ndarray:
        """M grown where a parameter's half-width fell below that of ``m_min``."""
        width = np.sqrt((m @ m.T).diagonal())
        floor = np.sqrt((m_min @ m_min.T).diagonal())
        return np.asarray(np.diag(np.maximum(1.0, floor / np.maximum(width, 1e-300))) @ m, np.float64)

    def _capped(self, m: np.ndarray) -> np.ndarray:
        """M with no parameter's half-width beyond half its bounds, nor (log scale) beyond
        _MAX_LOG_WIDTH: over a wider range no quadratic describes a likelihood in log σ."""
        width = np.sqrt((m @ m.T).diagonal())
        cap = np.minimum(0.5 * (self.hi - self.lo), _cap(self.log_scaled))
        shrink = np.minimum(1.0, cap / np.maximum(width, 1e-300))
        return np.asarray(np.diag(shrink) @ m, np.float64)

    def _clip(self, z: np.ndarray) -> np.ndarray:
        return np.asarray(np.clip(z, self.lo, self.hi), np.float64)

    def _design_matrix(self, metric: np.ndarray) -> np.ndarray:
        """M with M·Mᵀ = span²·metric (the design spans ±span SE), kept within the bounds' width."""
        cov = 0.5 * (metric + metric.T)
        lam, q = np.linalg.eigh(cov)
        lam = np.clip(lam, 1e-12, None)
        return self._capped(q @ np.diag(np.sqrt(lam)) * self.opt.span)

    def replicate(
        self, c: np.ndarray, metric: np.ndarray, seeds: Sequence[int]
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, Quadratic]:
        """The settled design run with every replicate seed, its surface fitted with one intercept
        and one gradient per seed and the curvature shared; re-centred and re-shaped (as
        :meth:`settle` does, now on the pooled surface) until it is concave, its maximiser within
        one standard error of the centre and its shape within a factor 2 of the design's, at most
        ``max_replicate`` designs. A single seed's design cannot tell its curvature from its
        noise often enough (a 5-parameter surface has 21 coefficients and falls 4.5 nats over the
        design against a noise of 0.5–1 nats): pooling the seeds is what makes the last surface
        hold. Returns (c, M, u, ℓ, seed index, the surface) of the last design."""
        opt = self.opt
        final_drop = 0.5 * opt.span**2
        m = self._design_matrix(metric)
        cap = np.minimum(0.5 * (self.hi - self.lo), _cap(self.log_scaled))
        best: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, Quadratic] | None = None
        for attempt in range(max(1, opt.max_replicate)):
            _, y_new, _ = self.evaluate("replicate", c, m, seeds, randomise=len(seeds) > 1)
            u, y, s, fitted = self.pooled(c, m, seeds)
            if fitted is None:  # cannot happen: the design itself holds enough points
                raise RuntimeError(f"{y.size} evaluations within the replicate design: too few for a quadratic")
            q = fitted
            self.record("replicate", c, m, q, y_new)
            if q.concave:
                best = (c, m, u, y, s, q)
            if attempt == opt.max_replicate - 1:
                break
            if not q.concave:
                fin = np.isfinite(y)
                noise, spread = q.resid_sd, float(np.ptp(y[fin])) if fin.sum() > 1 else 0.0
                m = self._reshape(m, q, final_drop, limit=2.0) if noise < 0.2 * spread else m * 0.5
                continue
            ustar = q.argmax()
            lam, vec = np.linalg.eigh(q.H)
            off = np.sqrt(2.0 * final_drop / -lam)  # the wanted half-width over the design's, per direction
            # a direction the design could not widen (a bound, or the log-scale cap) is flat by the
            # log's own account, not by a design too short: it does not count against the shape
            capped = np.any(np.abs(m @ vec) >= 0.99 * cap[:, None], axis=0)
            shaped = bool(np.all((off <= 2.0) | capped) and np.all(off >= 0.5))
            centred = float(np.linalg.norm(ustar)) * opt.span < 1.0
            if centred and shaped:
                self.settled = True
                break
            step = ustar if float(np.linalg.norm(ustar)) < 1.0 else trust_region_step(q.g, q.H, 1.0)
            c = self._clip(c + m @ step)
            if not shaped:
                m = self._reshape(m, q, final_drop, limit=2.0)
        if best is not None and not q.concave:
            return best  # the last concave surface: the designs after it did not make a better one
        return c, m, u, y, s, q

    def finish(self, c: np.ndarray, metric: np.ndarray, t0: float, notes: list[str], stats: LogStats) -> FitResult:
        opt = self.opt
        seeds = [opt.seed + r for r in range(max(1, opt.replicates))]
        c, m, u, y, s, q = self.replicate(c, metric, seeds)
        if q.concave and not self.settled:
            self.warnings.append(
                f"the replicated surface did not settle in {opt.max_replicate} designs (its maximiser "
                f"{float(np.linalg.norm(q.argmax())) * opt.span:.1f} standard errors from the centre, or its shape "
                "off by more than a factor 2): the estimate and its errors come from the last concave surface"
            )
        d = self.d
        lost = int((~np.isfinite(y)).sum())
        if lost:
            self.warnings.append(f"the filter lost the log at {lost} of {y.size} points of the final design")
        zhat, cov_stat = self._estimate(c, m, u, y, q)
        cov_mc = self._monte_carlo(m, u, y, s, q, len(seeds))
        cov = cov_stat + cov_mc
        se_z = np.sqrt(np.clip(np.diag(cov), 0.0, None)) if np.all(np.isfinite(np.diag(cov))) else np.full(d, np.nan)
        se_mc = np.sqrt(np.clip(np.diag(cov_mc), 0.0, None))
        estimate = self.natural(zhat)
        se_nat, interval = {}, {}
        quantile = _quantiles(se_z, se_mc, len(seeds))
        for j, (n, t) in enumerate(zip(self.names, self.tf, strict=True)):
            se_nat[n] = t.derivative(float(zhat[j])) * float(se_z[j])
            half = quantile[j] * se_z[j]
            interval[n] = (t.inverse(float(zhat[j] - half)), t.inverse(float(zhat[j] + half)))
            self._check(n, j, zhat, se_z, se_mc)
        profile = self.profile(zhat, cov_stat, se_mc, quantile, seeds) if opt.profile and q.concave else {}
        if opt.profile and not q.concave:
            self.warnings.append("no profile: the final surface is not concave, so it gives no path to profile along")
        # the log-likelihood at the estimate: the pooled surface there, averaged over the seeds
        lvals = q.value(np.linalg.solve(m, zhat - c)[None, :].repeat(len(seeds), 0), 0)
        ll = float(np.mean(q.a)) + float(lvals[0] - q.a[0])
        ll_sd = float(np.std(q.a, ddof=1)) if len(seeds) > 1 else math.nan
        if self.run_cells.failures:
            self.warnings.append(
                f"{len(self.run_cells.failures)} cell(s) failed; the first: {self.run_cells.failures[0]}"
            )
        cfg = self.base.replace(params=estimate, seed=opt.seed)
        return FitResult(
            config=cfg,
            names=self.names,
            estimate=estimate,
            se=se_nat,
            se_z={n: float(se_z[j]) for j, n in enumerate(self.names)},
            se_mc_z={n: float(se_mc[j]) for j, n in enumerate(self.names)},
            interval=interval,
            start=dict(self.starts),
            bounds=dict(self.bounds),
            log_likelihood=ll,
            log_likelihood_sd=ll_sd,
            evaluations=self.run_cells.count,
            seeds=tuple(seeds),
            warnings=tuple(self.warnings),
            history=tuple(self.history),
            notes=tuple(notes),
            elapsed_s=time.perf_counter() - t0,
            covariance_z=[[float(x) for x in row] for row in cov],
            profile=profile,
        )

    def _estimate(
        self, c: np.ndarray, m: np.ndarray, u: np.ndarray, y: np.ndarray, q: Quadratic
    ) -> tuple[np.ndarray, np.ndarray]:
        """The estimate ẑ and the statistical part of its covariance, (−H)⁻¹ on the fitted scale (NaN
        where the final surface is not concave: then ẑ is the best point evaluated)."""
        d = self.d
        if q.concave:
            ustar = q.argmax()
            if float(np.linalg.norm(ustar)) > 1.5:
                self.warnings.append(
                    "the final surface's maximiser lies outside its design (|u| = "
                    f"{float(np.linalg.norm(ustar)):.2f}): the estimate extrapolates"
                )
                ustar = trust_region_step(q.g, q.H, radius=1.5)
            cov_stat = m @ np.linalg.inv(-q.H) @ m.T
        else:
            fin = np.isfinite(y)
            ustar = u[int(np.argmax(np.where(fin, y, -np.inf)))]
            cov_stat = np.full((d, d), np.nan)
            lam, vec = np.linalg.eigh(q.H)
            bad = vec[:, int(np.argmax(lam))]
            main = ", ".join(self.names[j] for j in np.argsort(-np.abs(bad))[:2] if abs(bad[j]) > 0.3)
            self.warnings.append(
                f"the log-likelihood surface is not concave at the optimum found (a curvature of "
                f"{lam.max():+.3g} nats along a direction mostly of {main}): no standard errors; "
                "the estimate is the best point evaluated"
            )
        return self._clip(c + m @ ustar), cov_stat

    def _monte_carlo(
        self, m: np.ndarray, u: np.ndarray, y: np.ndarray, s: np.ndarray, q: Quadratic, seeds: int
    ) -> np.ndarray:
        """The estimate's Monte-Carlo covariance on the fitted scale."""
        d = self.d
        # Monte-Carlo error: the spread of the seeds' maximisers under the shared curvature, over
        # the number of seeds (the pooled maximiser is their mean); R − 1 degrees of freedom
        if q.concave and q.g_seeds is not None:
            per_seed = q.seed_argmax() @ m.T
            cov_mc = np.atleast_2d(np.cov(per_seed.T)) / seeds
        elif q.concave:
            qr = fit_quadratic(u, y, self.weights(y, s), s)
            cov_mc = m @ qr.argmax_cov() @ m.T
            self.warnings.append("one replicate seed: the Monte-Carlo error is the regression's own")
        else:
            cov_mc = np.full((d, d), np.nan)
        return cov_mc

    def _check(self, n: str, j: int, zhat: np.ndarray, se_z: np.ndarray, se_mc: np.ndarray) -> None:
        f = FITTABLE[n]
        span = self.hi[j] - self.lo[j]
        if min(zhat[j] - self.lo[j], self.hi[j] - zhat[j]) <= 1e-3 * span:
            side = "lower" if zhat[j] - self.lo[j] <= self.hi[j] - zhat[j] else "upper"
            self.warnings.append(
                f"{n} is at its {side} bound ({self.bounds[n][0 if side == 'lower' else 1]:.4g} {f.unit}): "
                "the maximum may lie beyond it; widen the bounds (--bounds) if the value is possible"
            )
        elif math.isfinite(se_z[j]) and (zhat[j] - Z95 * se_z[j] < self.lo[j] or zhat[j] + Z95 * se_z[j] > self.hi[j]):
            self.warnings.append(f"{n}'s 95 % interval reaches past its bounds: read it with care")
        if math.isfinite(se_z[j]) and f.transform.name == "log" and se_z[j] > 1.0:
            self.warnings.append(
                f"{n} is barely identified by this log: its standard error is a factor {math.exp(se_z[j]):.3g} "
                "(a flat direction of the likelihood); fix it (leave it out of --fit) if you know it"
            )
        if math.isfinite(se_z[j]) and se_z[j] > 0 and se_mc[j] > 0.5 * se_z[j]:
            self.warnings.append(
                f"{n}: the Monte-Carlo error is {100 * se_mc[j] ** 2 / se_z[j] ** 2:.0f} % of its variance; "
                "more particles (--particles) would make the estimate sharper"
            )


def _quantiles(se: np.ndarray, se_mc: np.ndarray, replicates: int) -> np.ndarray:
    """The 97.5 % quantile each parameter's interval uses: Student's t with the Welch–Satterthwaite
    degrees of freedom of Var = Var_stat + Var_MC, Var_MC estimated from ``replicates`` seeds
    (R − 1 degrees of freedom; the curvature's part taken as known): ν = Var² / (Var_MC²/(R − 1)).
    The normal's 1.96 where the Monte-Carlo part is negligible or not measured."""
    from scipy.stats import t as student

    out = np.full(se.shape, Z95)
    if replicates < 2:
        return out
    for j, (v, vm) in enumerate(zip(se**2, se_mc**2, strict=True)):
        if math.isfinite(v) and math.isfinite(vm) and vm > 0:
            nu = v * v / (vm * vm / (replicates - 1))
            out[j] = float(student.ppf(0.975, nu)) if nu < 1e6 else Z95
    return out


def _cap(log_scaled: np.ndarray) -> np.ndarray:
    return np.where(log_scaled, _MAX_LOG_WIDTH, np.inf)
