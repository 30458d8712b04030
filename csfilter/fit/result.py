"""What a fit is asked (:class:`FitOptions`) and what it found (:class:`FitResult`: the
estimates, their errors and intervals, the config to run with them, its JSON and its table)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

from ..params import RunConfig
from .table import FITTABLE

__all__ = ["FitOptions", "FitResult"]


@dataclass(frozen=True)
class FitOptions:
    """How a fit searches.

    replicates : filter seeds of the final design (≥ 2 measures the Monte-Carlo error).
    seed : the first filter seed; replicate r uses seed + r.
    span : half-width of the settled design, in standard errors of the surface.
    max_locate, max_settle, max_replicate : iterations of the three stages.
    profile : also the profile-likelihood interval of each parameter (:meth:`~.profile.Profiling.profile`).
    weight_scale : τ, nats: a point whose log-likelihood is Δ below the design's best weighs
    1/(1 + (Δ/τ)²) in the least squares (far points inform the direction, not the curvature).
    """

    replicates: int = 3
    seed: int = 0
    span: float = 3.0
    max_locate: int = 20
    max_settle: int = 5
    max_replicate: int = 3
    profile: bool = False
    weight_scale: float = 10.0
    design_seed: int = 0


@dataclass(frozen=True)
class FitResult:
    """What a fit found. ``config`` is a :class:`RunConfig` with the estimates (``csfilter run``
    takes it); ``doc`` its JSON form, the file ``csfilter fit --out`` writes."""

    config: RunConfig
    names: tuple[str, ...]
    estimate: dict[str, float]
    se: dict[str, float]  # natural units (delta method)
    se_z: dict[str, float]  # on the fitted scale
    se_mc_z: dict[str, float]  # its Monte-Carlo part
    interval: dict[str, tuple[float, float]]
    start: dict[str, tuple[float, str]]
    bounds: dict[str, tuple[float, float]]
    log_likelihood: float
    log_likelihood_sd: float
    evaluations: int
    seeds: tuple[int, ...]
    warnings: tuple[str, ...]
    history: tuple[dict[str, Any], ...]
    notes: tuple[str, ...]
    elapsed_s: float
    covariance_z: list[list[float]] = field(default_factory=list)
    profile: dict[str, dict[str, Any]] = field(default_factory=dict)
    """With ``FitOptions(profile=True)``: per parameter, ``interval95`` (natural units), the
    path's ``t`` (standard errors from the estimate), ``drop`` (nats below the estimate, mean
    over the seeds), ``values`` (natural units) and ``open`` (sides the profile never fell by
    χ²₁(0.95)/2 within the evaluated range or the bounds)."""

    def profile_interval(self, name: str) -> tuple[float, float] | None:
        """The profile-likelihood 95 % interval of ``name``, if the fit computed one."""
        p = self.profile.get(name)
        return None if p is None else (float(p["interval95"][0]), float(p["interval95"][1]))

    def to_json(self) -> dict[str, Any]:
        """``{"config": RunConfig dict, "fit": {...}}`` (no NaN: null)."""

        def num(x: float) -> float | None:
            return float(x) if math.isfinite(x) else None

        params = {}
        for n in self.names:
            f = FITTABLE[n]
            params[n] = {
                "estimate": num(self.estimate[n]),
                "se": num(self.se[n]),
                "scale": f.transform.name,
                "se_fitted_scale": num(self.se_z[n]),
                "se_monte_carlo_fitted_scale": num(self.se_mc_z[n]),
                "interval95": [num(self.interval[n][0]), num(self.interval[n][1])],
                **(
                    {"profile_interval95": [num(x) for x in self.profile[n]["interval95"]]} if n in self.profile else {}
                ),
                "start": num(self.start[n][0]),
                "start_from": self.start[n][1],
                "bounds": [num(self.bounds[n][0]), num(self.bounds[n][1])],
                "unit": f.unit,
            }
        return {
            "config": self.config.to_dict(),
            "fit": {
                "filter": self.config.filters[0],
                "model": self.config.models[0],
                "particles": self.config.params.particles,
                "parameters": params,
                "interval": "95 % Wald on the fitted scale (log for positive scales), mapped back; Student's t "
                "quantile with the Welch-Satterthwaite degrees of freedom of the Monte-Carlo part",
                **(
                    {
                        "profile": {n: {k: v for k, v in p.items()} for n, p in self.profile.items()},
                        "profile_interval": "likelihood ratio: the profile within chi2_1(0.95)/2 = 1.92 nats of its "
                        "maximum, along the final surface's conditional maximiser, each end moved out by the "
                        "Monte-Carlo error",
                    }
                    if self.profile
                    else {}
                ),
                "covariance_fitted_scale": [[num(x) for x in row] for row in self.covariance_z],
                "log_likelihood": num(self.log_likelihood),
                "log_likelihood_mc_sd": num(self.log_likelihood_sd),
                "evaluations": self.evaluations,
                "method": "response surface: quadratic in the fitted scale by weighted least squares on designs "
                "around the optimum (common random numbers), iterated; the final designs replicated over seeds "
                "(each seed its own scrambled, shifted design), every evaluation near the optimum pooled, one "
                "intercept and gradient per seed, the curvature shared",
                "seeds": list(self.seeds),
                "warnings": list(self.warnings),
                "notes": list(self.notes),
                "iterations": list(self.history),
                "elapsed_s": self.elapsed_s,
            },
        }

    def table(self) -> str:
        """The result as a text table: parameter, estimate, SE, 95 % interval, start, bounds."""
        prof = f"{'profile 95 %':>26}" if self.profile else ""
        head = (
            f"{'parameter':<20}{'estimate':>12}{'SE':>11}{'95 % interval':>26}{prof}{'start':>12}{'bounds':>24}  unit"
        )
        lines = [head, "-" * len(head)]
        for n in self.names:
            lo, hi = self.interval[n]
            blo, bhi = self.bounds[n]
            pi = self.profile_interval(n)
            pcol = ("[" + _g(pi[0]) + ", " + _g(pi[1]) + "]" if pi else "-") if self.profile else ""
            lines.append(
                f"{n:<20}{_g(self.estimate[n]):>12}{_g(self.se[n]):>11}{'[' + _g(lo) + ', ' + _g(hi) + ']':>26}"
                + (f"{pcol:>26}" if self.profile else "")
                + f"{_g(self.start[n][0]):>12}{'[' + _g(blo) + ', ' + _g(bhi) + ']':>24}  {FITTABLE[n].unit}"
            )
        lines.append(
            f"log-likelihood {self.log_likelihood:.2f} nats (Monte-Carlo sd {self.log_likelihood_sd:.2f}), "
            f"{self.evaluations} evaluations, {self.config.filters[0]}/{self.config.models[0]} with "
            f"{self.config.params.particles} particles, seeds {', '.join(map(str, self.seeds))}, {self.elapsed_s:.1f} s"
        )
        lines += [f"warning: {w}" for w in self.warnings]
        return "\n".join(lines)


def _g(x: float) -> str:
    return "-" if not math.isfinite(x) else f"{x:.4g}"
