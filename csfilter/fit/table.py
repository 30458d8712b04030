"""The parameters ``csfilter fit`` can estimate: one declaration each, and what a log tells of them.

A :class:`Fittable` names a field of the parameter schema (:mod:`csfilter.params`), the scale it
is fitted on (:mod:`csfilter.fit.transforms`), where its starting value comes from (a figure
measured on the log, :class:`LogStats`, or the config's own value), its default bounds (a factor
or a span around the start, inside the schema's range), and when it is fitted by default (the
chosen filter's likelihood depends on it and the log can tell it). A new parameter joins by a
row in :data:`FITTABLE`; the engine, the CLI's ``--fit`` names, the result's table and the
checks read the table and nothing else.

Rows to come, once the filters model them (the row is ready; it needs the schema field and the
filters' use of it, nothing in the fit):

- ``Fittable("ft_bias_estimate", IDENTITY, start="zero", span=("force_noise", 20.0),
  default="always")`` — a constant F/T sensor bias b the filters subtract from the reading
  (r − b), fitted as an offset in N: its start 0, its bounds ± 20 × the reading's noise (or
  ± the config's value where that is wider), identifiable wherever the palm moves freely (the
  acceleration the reading implies and the positions disagree by b/m).
- a sensor-model choice (the reading is the applied force, or the contact force λ) is not a
  continuous parameter: it is chosen by comparing the maximised log-likelihoods of two fits
  (one ``fit`` per choice, the same seeds), not by a row here.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from functools import cache
from typing import TYPE_CHECKING, Literal

import numpy as np

from ..variants import VARIANTS, Variant
from .transforms import TRANSFORMS, Transform

if TYPE_CHECKING:  # the schema imports the compiled kernels' declarations: read it when needed
    from ..params import Params, ParamSpec
    from ..scenario import Trajectory

__all__ = ["FITTABLE", "Fittable", "LogStats", "default_names", "log_stats", "parse_names"]


@cache
def _spec(name: str) -> ParamSpec:
    """The schema's field ``name`` (:class:`~csfilter.params.ParamSpec`)."""
    from ..params import SCHEMA

    return {s.name: s for s in SCHEMA}[name]


LOG = TRANSFORMS["log"]
IDENTITY = TRANSFORMS["identity"]

Default = Literal["always", "input_noise", "state_noise", "force_state", "compliant_contact", "never"]


@dataclass(frozen=True)
class LogStats:
    """What a log tells before any filter runs, the starting values of a fit.

    obs_noise : m, the position noise from the second differences of the positions (robust:
    their median absolute deviation, MAD / 0.6745 / √6; a second difference of a smooth motion
    sampled at h is ≈ h²·a, far below the noise at a robot's rates).
    force_noise : N, the F/T reading's noise from its first differences (MAD / 0.6745 / √2).
    mass : kg or None, from the free motion before the first contact: a least-squares fit of
    the positions to x₀ + v₀·t + (h²/m)·ΣΣ r (the filters' own discrete integrator) gives 1/m;
    None where it cannot be told (the reading does not vary, or 1/m is not positive and
    resolved to 30 %). free_rows : the rows that fit used.
    has_contact : the log's contact column says the palm touched (None: the log has none).
    """

    obs_noise: float
    force_noise: float
    mass: float | None
    mass_note: str
    free_rows: int
    has_contact: bool | None
    dt: float
    steps: int


def _mad_sigma(d: np.ndarray, order: int) -> float:
    d = d[np.isfinite(d)]
    if d.size < 5:
        return math.nan
    mad = float(np.median(np.abs(d - np.median(d))))
    return mad / 0.6745 / math.sqrt(6.0 if order == 2 else 2.0)


def log_stats(trajectory: Trajectory) -> LogStats:
    """The figures of :class:`LogStats` measured on trial 0 of ``trajectory``."""
    obs = np.asarray(trajectory.obs[0], np.float64)
    reading = np.asarray(trajectory.reading[0], np.float64)
    h = float(trajectory.dt)
    # a repeated position (a lost packet, the last one repeated) is no new sample: leave it out
    fresh = np.isfinite(obs)
    fresh[1:] &= obs[1:] != obs[:-1]
    sig_o = _mad_sigma(np.diff(np.where(fresh, obs, np.nan), 2), 2)
    sig_r = _mad_sigma(np.diff(reading), 1)
    contact = trajectory.true_contact
    has_contact = None if contact is None else bool(np.any(contact))
    # free rows: before the first contact (the contact column), else before the palm first comes
    # within 20 % of its travel of the furthest position it reaches (where a wall may be)
    if contact is not None and contact.any():
        n_free = int(np.argmax(contact))
    elif contact is not None:
        n_free = obs.size
    else:
        finite = np.where(np.isfinite(obs), obs, obs[0])
        furthest = float(finite.max())
        near = finite >= furthest - 0.2 * (furthest - float(finite[0]))
        n_free = int(np.argmax(near)) if near.any() else obs.size
    mass, note = _mass_from_free_motion(obs[:n_free], reading[:n_free], h, sig_o)
    return LogStats(
        obs_noise=sig_o if math.isfinite(sig_o) and sig_o > 0 else math.nan,
        force_noise=sig_r if math.isfinite(sig_r) else math.nan,
        mass=mass,
        mass_note=note,
        free_rows=n_free,
        has_contact=has_contact,
        dt=h,
        steps=trajectory.steps,
    )


def _mass_from_free_motion(obs: np.ndarray, reading: np.ndarray, h: float, sig_o: float) -> tuple[float | None, str]:
    n = obs.size
    if n < 20:
        return None, f"only {n} rows of free motion before the first contact"
    k = np.arange(n, dtype=np.float64)
    # x_k = x_0 + k·h·v_0 + (h²/m)·S_k, S_k = Σ_{j<k} Σ_{i≤j} r_i (v⁺ = v + h·r/m, x⁺ = x + h·v⁺)
    inner = np.cumsum(reading)
    s = np.concatenate([[0.0], np.cumsum(inner[:-1])])
    ok = np.isfinite(obs)
    a = np.column_stack([np.ones(n), k * h, h * h * s])[ok]
    y = obs[ok]
    if np.ptp(a[:, 2]) == 0 or np.linalg.matrix_rank(a) < 3:
        return None, "the F/T reading does not move the palm in the free rows (no acceleration to weigh it by)"
    coef, *_ = np.linalg.lstsq(a, y, rcond=None)
    resid = y - a @ coef
    s2 = float(resid @ resid) / max(1, y.size - 3)
    cov = s2 * np.linalg.inv(a.T @ a)
    inv_m, se = float(coef[2]), float(math.sqrt(max(cov[2, 2], 0.0)))
    if not inv_m > 0 or se > 0.3 * inv_m:
        return None, f"1/m = {inv_m:.3g} ± {se:.2g} 1/kg from {n} free rows: not resolved"
    return 1.0 / inv_m, f"from {int(ok.sum())} free rows (the positions against the twice-summed reading)"


@dataclass(frozen=True)
class Fittable:
    """One parameter ``csfilter fit`` can estimate.

    name : the schema field it sets (its unit and range are the schema's).
    transform : the scale it is fitted on (log for a positive scale, identity for an offset).
    start : where its starting value comes from: a :class:`LogStats` field (``obs_noise``,
    ``force_noise``, ``mass``; the config's value where the log cannot tell it), ``config`` (the
    config's value), or ``damping_ratio`` (C = 2·0.7·√(K·m) from the starting K and m: a
    well-damped wall, the schema's default ratio).
    span : the default bounds around the start: a factor f (log scale: [start/f, start·f]) or a
    half-width (identity), always inside the schema's range (and, for K and C, inside the
    compliant model's stability region at the start).
    step : the first design's half-width, on the fitted scale (a log step of 0.7 is a factor 2).
    coarse : points of a first, coarse grid over its bounds (log-spaced on a log scale), 0 for
    none: a parameter the log gives no start for is first looked for on a grid (the others at
    their starts), since far from its value the filter's likelihood is too noisy and falls too
    steeply for any local method.
    default : when it is fitted without ``--fit``: ``always``; when the chosen variant has that
    flag (``input_noise``, ``state_noise``, ``force_state``); ``compliant_contact`` with the
    compliant model on a log that touches (or has no contact column); ``never``.
    why : one sentence for the README and the CLI's help: what identifies it.
    """

    name: str
    transform: Transform
    start: str
    span: float
    step: float
    coarse: int
    default: Default
    why: str

    @property
    def unit(self) -> str:
        return _spec(self.name).unit

    @property
    def label(self) -> str:
        return _spec(self.name).label

    def applies(self, variant: Variant, model: str) -> bool:
        """Whether the chosen filter's likelihood depends on this parameter at all."""
        if self.name in ("stiffness", "damping"):
            return model == "compliant"
        if self.name == "input_noise":
            return variant.input_noise
        if self.name in ("state_noise_pos", "state_noise_vel"):
            return variant.state_noise
        if self.name in ("force_walk_noise", "ft_likelihood_width"):
            return variant.force_state
        return True

    def fitted_by_default(self, variant: Variant, model: str, stats: LogStats) -> bool:
        if not self.applies(variant, model):
            return False
        if self.default == "always":
            return True
        if self.default == "compliant_contact":
            return model == "compliant" and stats.has_contact is not False
        if self.default in ("input_noise", "state_noise", "force_state"):
            return bool(getattr(variant, self.default))
        return False

    def start_value(self, stats: LogStats, params: Params, starts: Mapping[str, float]) -> tuple[float, str]:
        """(the starting value, where it came from)."""
        if self.start == "damping_ratio":
            k = starts.get("stiffness", params.stiffness)
            m = starts.get("mass", params.mass)
            return 2.0 * 0.7 * math.sqrt(k * m), "2·0.7·√(K·m) at the starting K and m"
        if self.start != "config":
            v = getattr(stats, self.start)
            if v is not None and math.isfinite(v) and v > 0:
                return float(v), _HOW[self.start]
        return float(getattr(params, self.name)), "the config's value"

    def bounds(self, start: float, params: Params) -> tuple[float, float]:
        """Default bounds around ``start`` (natural units), inside the schema's range."""
        spec = _spec(self.name)
        if self.transform.name == "log":
            lo, hi = start / self.span, start * self.span
        else:
            lo, hi = start - self.span, start + self.span
        if spec.lo is not None:
            lo = max(lo, spec.lo if spec.lo > 0 or self.transform.name != "log" else lo)
        if spec.hi is not None:
            hi = min(hi, spec.hi)
        h, m = params.dt, params.mass
        if self.name == "stiffness":  # h²K/m + 2hC/m < 4 at the smallest C and m the fit may try
            hi = min(hi, 0.9 * 4.0 * m / (h * h))
        if self.name == "damping":  # hC/m < 2
            hi = min(hi, 0.9 * 2.0 * m / h)
        return lo, hi


_HOW = {
    "obs_noise": "the log's position noise (MAD of its second differences)",
    "force_noise": "the log's F/T noise (MAD of the reading's differences)",
    "mass": "the log's free motion (positions against the twice-summed reading)",
}

FITTABLE: dict[str, Fittable] = {
    f.name: f
    for f in (
        Fittable(
            "obs_noise",
            LOG,
            "obs_noise",
            10.0,
            0.3,
            0,
            "always",
            "every filter's likelihood width: the scatter of the positions about any smooth path",
        ),
        Fittable(
            "mass",
            LOG,
            "mass",
            10.0,
            0.3,
            0,
            "always",
            "the acceleration the F/T reading gives the palm in free motion",
        ),
        Fittable(
            "stiffness",
            LOG,
            "config",
            100.0,
            0.7,
            9,
            "compliant_contact",
            "compliant model, in contact: the penetration under a held force and the frequency of the bounce",
        ),
        Fittable(
            "damping",
            LOG,
            "damping_ratio",
            100.0,
            0.7,
            9,
            "compliant_contact",
            "compliant model, in contact: how fast the bounce after an impact dies out",
        ),
        Fittable(
            "input_noise",
            LOG,
            "force_noise",
            100.0,
            0.7,
            0,
            "input_noise",
            "NIPF: how far the palm's path wanders from the one the reading implies (weakly: it sums over many steps)",
        ),
        Fittable(
            "ft_likelihood_width",
            LOG,
            "force_noise",
            100.0,
            0.7,
            0,
            "force_state",
            "FSPF: the scatter of the F/T reading about the force state",
        ),
        Fittable(
            "force_walk_noise",
            LOG,
            "config",
            100.0,
            0.7,
            7,
            "force_state",
            "FSPF: how fast the applied force wanders from step to step",
        ),
        Fittable(
            "state_noise_pos",
            LOG,
            "config",
            100.0,
            0.7,
            7,
            "state_noise",
            "NSPF/PJPF: the position noise added at each step",
        ),
        Fittable(
            "state_noise_vel",
            LOG,
            "config",
            100.0,
            0.7,
            7,
            "state_noise",
            "NSPF/PJPF: the velocity noise added at each step",
        ),
    )
}
"""Every fittable parameter, by schema name, in the order the CLI lists them. (PJPF's projection
width is not one: its constraint factor is not a density, so its 'evidence' grows without bound
as the width does.)"""


def default_names(variant: str, model: str, stats: LogStats) -> tuple[str, ...]:
    """The parameters fitted without ``--fit``: those the chosen filter's likelihood depends on
    and the log can tell (:meth:`Fittable.fitted_by_default`)."""
    v = VARIANTS[variant]
    return tuple(n for n, f in FITTABLE.items() if f.fitted_by_default(v, model, stats))


def parse_names(names: str | Sequence[str], variant: str, model: str) -> tuple[str, ...]:
    """``--fit obs_noise,mass,…`` as names, checked: each must be in :data:`FITTABLE` and matter to
    the chosen filter. Raises :class:`~csfilter.params.ConfigError` naming what is allowed."""
    raw = [s.strip() for s in (names.split(",") if isinstance(names, str) else names)]
    items = [s for s in raw if s]
    v = VARIANTS[variant]
    allowed = [n for n, f in FITTABLE.items() if f.applies(v, model)]
    errors: list[tuple[str, str]] = []
    if not items:
        errors.append(("fit", f"no parameter named; allowed for {variant}/{model}: {', '.join(allowed)}"))
    out: list[str] = []
    for s in items:
        if s not in FITTABLE:
            errors.append(("fit", f"unknown parameter {s!r}; allowed for {variant}/{model}: {', '.join(allowed)}"))
        elif s not in allowed:
            errors.append(
                (
                    "fit",
                    f"{s!r} does not enter the {variant}/{model} filter's likelihood; allowed: {', '.join(allowed)}",
                )
            )
        elif s not in out:
            out.append(s)
    if errors:
        from ..params import ConfigError

        raise ConfigError(errors)
    return tuple(out)
