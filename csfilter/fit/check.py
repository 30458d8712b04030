"""The fit checked where the truth is known, and the noise of its objective measured.

:func:`coverage` simulates logs of :data:`CHECK_WORLD` — the closed-form block against a
compliant wall, whose model NIPF with the compliant model matches exactly (its input noise σ_ε is
the F/T sensor's noise: the truth moves with u = r − η) — fits each with the defaults of
``csfilter fit`` and counts, per parameter, the logs whose 95 % interval holds the truth.

:func:`noise` measures what decides the method: at a point, the spread of ℓ̂ over filter seeds
(the Monte-Carlo error common to a seed), and along each parameter with one seed (common random
numbers) the residual of a quadratic and the largest jump between neighbouring points.
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..params import RunConfig
from ..scenario import Trajectory, simulate
from .engine import FitOptions, FitResult, base_config, fit
from .objective import Executor, log_likelihood

__all__ = ["CHECK_WORLD", "Coverage", "check_logs", "check_truth", "coverage", "holds", "noise"]

CHECK_WORLD: dict[str, Any] = {
    "truth_model": "compliant",
    "truth_stiffness": 2.0e4,
    "truth_damping_ratio": 0.3,
    "mass": 1.0,
    "obs_noise": 3e-4,
    "ft_noise": 0.5,
    "steps": 400,
}
"""The check's world over the defaults: a 1 kg palm pushed by 2 N from 50 mm onto a wall of
K = 2·10⁴ N/m, ζ = 0.3 (C = 84.9 N·s/m), touching after 0.22 s and bouncing, 400 steps of 2 ms;
position noise 0.3 mm, F/T noise 0.5 N."""


def check_truth() -> dict[str, float]:
    """The true value of every parameter a default fit estimates on the check's logs."""
    p = RunConfig.from_dict({"params": CHECK_WORLD}).params
    return {
        "obs_noise": p.obs_noise,
        "mass": p.mass,
        "stiffness": p.truth_stiffness,
        "damping": p.truth_damping,
        "input_noise": p.ft_noise,
    }


def check_logs(count: int, seed: int = 0) -> list[Trajectory]:
    """``count`` simulated logs of the check's world (trials 0 … count−1 of ``seed``), each as a
    recorded log is read: one trial, positions, readings and the contact flag."""
    p = RunConfig.from_dict({"params": CHECK_WORLD}).params
    traj = simulate(p, trials=count, seed=seed)
    return [
        Trajectory(
            traj.dt,
            traj.time,
            traj.obs[i : i + 1],
            traj.reading[i : i + 1],
            true_contact=traj.true_contact,
            source=f"check log {i}",
        )
        for i in range(count)
    ]


@dataclass(frozen=True)
class Coverage:
    """The check's outcome: per parameter, the logs whose 95 % interval holds the truth (Wald;
    and the profile-likelihood interval's, when the fits computed one). ``fits``: per log, what
    the counts are made of (its estimates, intervals and warnings), so that they can be recounted."""

    truth: dict[str, float]
    covered: dict[str, int]
    fitted: int
    failed: int
    particles: int
    steps: int
    evaluations: int
    elapsed_s: float
    warnings: int
    estimates: list[dict[str, float]]
    covered_profile: dict[str, int] | None = None
    fits: list[dict[str, Any]] = field(default_factory=list)

    def table(self) -> str:
        prof = self.covered_profile is not None
        lines = [
            f"{'parameter':<14}{'truth':>12}{'Wald holds it':>16}{'rate':>7}"
            + (f"{'profile holds it':>19}{'rate':>7}" if prof else "")
            + f"{'median estimate':>18}"
        ]
        for n, t in self.truth.items():
            est = [e[n] for e in self.estimates if n in e]
            med = float(np.median(est)) if est else math.nan
            row = (
                f"{n:<14}{t:>12.4g}{self.covered[n]:>13}/{self.fitted:<2}{self.covered[n] / max(1, self.fitted):>7.2f}"
            )
            if self.covered_profile is not None:
                k = self.covered_profile[n]
                row += f"{k:>16}/{self.fitted:<2}{k / max(1, self.fitted):>7.2f}"
            lines.append(row + f"{med:>18.4g}")
        lines.append(
            f"{self.fitted} logs fitted ({self.failed} without standard errors), {self.particles} particles, "
            f"{self.steps} steps, {self.evaluations} evaluations, {self.warnings} warnings, {self.elapsed_s:.0f} s"
        )
        return "\n".join(lines)

    def to_json(self) -> dict[str, Any]:
        """The outcome and every fit it counts (``csfilter fit --check N --out FILE``)."""

        def num(x: float) -> float | None:
            return float(x) if math.isfinite(x) else None

        return {
            "world": dict(CHECK_WORLD),
            "truth": self.truth,
            "covered": self.covered,
            "covered_profile": self.covered_profile,
            "fitted": self.fitted,
            "failed": self.failed,
            "particles": self.particles,
            "steps": self.steps,
            "evaluations": self.evaluations,
            "warnings": self.warnings,
            "elapsed_s": self.elapsed_s,
            "fits": [
                {
                    k: (
                        {n: [num(x) for x in v] if isinstance(v, (list, tuple)) else num(v) for n, v in val.items()}
                        if isinstance(val, dict)
                        else val
                    )
                    for k, val in f.items()
                }
                for f in self.fits
            ],
        }


def _fixed(names: Sequence[str] | None) -> dict[str, Any] | None:
    """The config of a check's fit of ``names`` only: every other parameter at the truth."""
    if names is None:
        return None
    return {"params": {k: v for k, v in check_truth().items() if k not in names}}


def _fit_one(args: tuple[Trajectory, int, FitOptions, tuple[str, ...] | None]) -> FitResult:
    traj, particles, options, names = args
    return fit(traj, _fixed(names), names=names, particles=particles, options=options)


def holds(interval: tuple[float, float] | None, truth: float) -> bool:
    """Whether ``interval`` holds ``truth`` (a missing or NaN interval does not)."""
    return interval is not None and bool(interval[0] <= truth <= interval[1])


def coverage(
    count: int = 30,
    *,
    seed: int = 0,
    particles: int = 250,
    options: FitOptions | None = None,
    processes: int | None = None,
    names: Sequence[str] | None = None,
    executor: Callable[[Trajectory, RunConfig], Executor] | None = None,
    on_fit: Callable[[int, FitResult], None] | None = None,
) -> Coverage:
    """Fit ``count`` logs of :data:`CHECK_WORLD` with the defaults of a fit (NIPF, compliant,
    ``particles``; ``names``, default all the fit's defaults, the rest at the truth) and count
    the 95 % intervals that hold the truth. The fits run in ``processes`` worker processes
    (default: the usable CPUs), or, given ``executor`` (a factory of a fit's executor from its
    log and base config: a cluster's), one after the other with their cells on it."""
    t0 = time.perf_counter()
    opt = options or FitOptions()
    logs = check_logs(count, seed)
    truth = check_truth()
    chosen = tuple(names) if names is not None else None
    if chosen is not None:
        truth = {n: truth[n] for n in chosen if n in truth}
    results = _fit_all(logs, chosen, particles, opt, processes, executor, on_fit)
    covered = dict.fromkeys(truth, 0)
    profiled = opt.profile
    covered_profile = dict.fromkeys(truth, 0)
    failed = 0
    fits: list[dict[str, Any]] = []
    for i, r in enumerate(results):
        if not all(math.isfinite(r.se_z[n]) for n in r.names):
            failed += 1
        for n, t in truth.items():
            covered[n] += int(holds(r.interval.get(n), t))
            covered_profile[n] += int(holds(r.profile_interval(n), t))
        fits.append(_fit_record(i, r, profiled))
    return Coverage(
        truth=truth,
        covered=covered,
        fitted=len(results),
        failed=failed,
        particles=particles,
        steps=int(CHECK_WORLD["steps"]),
        evaluations=sum(r.evaluations for r in results),
        elapsed_s=time.perf_counter() - t0,
        warnings=sum(len(r.warnings) for r in results),
        estimates=[dict(r.estimate) for r in results],
        covered_profile=covered_profile if profiled else None,
        fits=fits,
    )


def _fit_all(
    logs: Sequence[Trajectory],
    chosen: tuple[str, ...] | None,
    particles: int,
    opt: FitOptions,
    processes: int | None,
    executor: Callable[[Trajectory, RunConfig], Executor] | None,
    on_fit: Callable[[int, FitResult], None] | None,
) -> list[FitResult]:
    """Every log fitted: on ``executor``'s cells one after the other, else in worker processes."""
    results: list[FitResult] = []
    if executor is not None:
        for i, traj in enumerate(logs):
            config = _fixed(chosen)
            base, _ = base_config(traj, config, particles=particles)
            r = fit(traj, config, names=chosen, particles=particles, options=opt, execute=executor(traj, base))
            results.append(r)
            if on_fit is not None:
                on_fit(i, r)
    else:
        n_proc = processes or len(os.sched_getaffinity(0))
        if n_proc <= 1:
            mapped = map(_fit_one, [(t, particles, opt, chosen) for t in logs])
            for i, r in enumerate(mapped):
                results.append(r)
                if on_fit is not None:
                    on_fit(i, r)
        else:
            import multiprocessing

            ctx = multiprocessing.get_context("spawn")
            with ProcessPoolExecutor(n_proc, mp_context=ctx) as pool:
                for i, r in enumerate(pool.map(_fit_one, [(t, particles, opt, chosen) for t in logs])):
                    results.append(r)
                    if on_fit is not None:
                        on_fit(i, r)
    return results


def _fit_record(i: int, r: FitResult, profiled: bool) -> dict[str, Any]:
    """One fit of the check as the report writes it."""
    return {
        "log": i,
        "estimate": dict(r.estimate),
        "se_fitted_scale": dict(r.se_z),
        "se_monte_carlo_fitted_scale": dict(r.se_mc_z),
        "interval95": {n: list(r.interval[n]) for n in r.names},
        **(
            {"profile_interval95": {n: list(p) for n in r.names if (p := r.profile_interval(n)) is not None}}
            if profiled
            else {}
        ),
        "evaluations": r.evaluations,
        "warnings": list(r.warnings),
    }


def noise(
    trajectory: Trajectory,
    config: RunConfig | Mapping[str, Any] | None,
    point: Mapping[str, float],
    widths: Mapping[str, float],
    *,
    seeds: int = 10,
    points: int = 21,
    particles: Sequence[int] = (250, 1000),
) -> list[dict[str, Any]]:
    """The objective's noise at ``point`` (name → value; the fit's estimate, say): for each
    particle count, the sd of ℓ̂ over ``seeds`` filter seeds, and along each name over ± its
    width (fitted scale, log for every parameter here) with seed 0, the residual sd of a
    quadratic, the largest jump between neighbours after it, and the curvature's standard
    error (1/√(−2a), fitted scale). Rows: one per (particles, name), and (particles, "seeds")."""
    rows: list[dict[str, Any]] = []
    for n_part in particles:
        base, _ = base_config(trajectory, config, particles=n_part)
        base = base.replace(params=dict(point))
        t0 = time.perf_counter()
        vals = [log_likelihood(trajectory, base.replace(seed=s)) for s in range(seeds)]
        cost = (time.perf_counter() - t0) / seeds
        rows.append({"particles": n_part, "name": "seeds", "sd": float(np.std(vals, ddof=1)), "ms": 1e3 * cost})
        for name, w in widths.items():
            z = np.linspace(-w, w, points)
            y = np.array(
                [log_likelihood(trajectory, base.replace(params={name: point[name] * math.exp(dz)})) for dz in z]
            )
            fin = np.isfinite(y)
            a = np.vstack([np.ones(fin.sum()), z[fin], z[fin] ** 2]).T
            coef, *_ = np.linalg.lstsq(a, y[fin], rcond=None)
            res = y[fin] - a @ coef
            rows.append(
                {
                    "particles": n_part,
                    "name": name,
                    "resid_sd": float(np.std(res, ddof=3)),
                    "max_jump": float(np.abs(np.diff(res)).max()),
                    "se_fitted_scale": float(1 / math.sqrt(-2 * coef[2])) if coef[2] < 0 else math.nan,
                    "fall": float(np.max(y[fin]) - np.min(y[fin])),
                }
            )
    return rows
