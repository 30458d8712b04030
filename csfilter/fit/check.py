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
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..params import RunConfig
from ..scenario import Trajectory, simulate
from .engine import FitOptions, FitResult, base_config, fit
from .objective import Executor, log_likelihood

__all__ = ["CHECK_WORLD", "Coverage", "check_logs", "check_truth", "coverage", "noise"]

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
    """The check's outcome: per parameter, the logs whose 95 % interval holds the truth."""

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

    def table(self) -> str:
        lines = [f"{'parameter':<14}{'truth':>12}{'covered':>10}{'rate':>8}{'median estimate':>18}"]
        for n, t in self.truth.items():
            est = [e[n] for e in self.estimates if n in e]
            med = float(np.median(est)) if est else math.nan
            lines.append(
                f"{n:<14}{t:>12.4g}{self.covered[n]:>7}/{self.fitted:<2}{self.covered[n] / max(1, self.fitted):>8.2f}{med:>18.4g}"
            )
        lines.append(
            f"{self.fitted} logs fitted ({self.failed} without standard errors), {self.particles} particles, "
            f"{self.steps} steps, {self.evaluations} evaluations, {self.warnings} warnings, {self.elapsed_s:.0f} s"
        )
        return "\n".join(lines)


def _fit_one(args: tuple[Trajectory, int, FitOptions]) -> FitResult:
    traj, particles, options = args
    return fit(traj, None, particles=particles, options=options)


def coverage(
    count: int = 30,
    *,
    seed: int = 0,
    particles: int = 250,
    options: FitOptions | None = None,
    processes: int | None = None,
    executor: Callable[[Trajectory, RunConfig], Executor] | None = None,
    on_fit: Callable[[int, FitResult], None] | None = None,
) -> Coverage:
    """Fit ``count`` logs of :data:`CHECK_WORLD` with the defaults of a fit (NIPF, compliant,
    ``particles``) and count the 95 % intervals that hold the truth. The fits run in
    ``processes`` worker processes (default: the usable CPUs), or, given ``executor`` (a
    factory of a fit's executor from its log and base config: a cluster's), one after the other
    with their cells on it."""
    t0 = time.perf_counter()
    opt = options or FitOptions()
    logs = check_logs(count, seed)
    truth = check_truth()
    results: list[FitResult] = []
    if executor is not None:
        for i, traj in enumerate(logs):
            base, _ = base_config(traj, None, particles=particles)
            r = fit(traj, None, particles=particles, options=opt, execute=executor(traj, base))
            results.append(r)
            if on_fit is not None:
                on_fit(i, r)
    else:
        n_proc = processes or len(os.sched_getaffinity(0))
        if n_proc <= 1:
            mapped = map(_fit_one, [(t, particles, opt) for t in logs])
            for i, r in enumerate(mapped):
                results.append(r)
                if on_fit is not None:
                    on_fit(i, r)
        else:
            import multiprocessing

            ctx = multiprocessing.get_context("spawn")
            with ProcessPoolExecutor(n_proc, mp_context=ctx) as pool:
                for i, r in enumerate(pool.map(_fit_one, [(t, particles, opt) for t in logs])):
                    results.append(r)
                    if on_fit is not None:
                        on_fit(i, r)
    covered = dict.fromkeys(truth, 0)
    failed = 0
    for r in results:
        if not all(math.isfinite(r.se_z[n]) for n in r.names):
            failed += 1
        for n, t in truth.items():
            lo, hi = r.interval.get(n, (math.nan, math.nan))
            covered[n] += int(lo <= t <= hi)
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
    )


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
