"""The checks across fields of :class:`csfilter.params.Params`, run by ``Params.from_dict``.

Each returns ``(field, message)`` pairs, empty when the parameters are fine: the compliant walls'
explicit-stepping stability, what MuJoCo would not simulate as stated, and the map priors'
consistency (their support, and the stability of every K, C they allow).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from .params import Params

__all__ = ["PRIOR_TRUNCATION_SIGMAS", "prior_problems", "prior_support", "stability_problems", "world_problems"]

# A normal prior on K or C is truncated to mean ± this many std (and to ≥ 0): a bounded support
# whose upper end is checked for stability, like a uniform range.
PRIOR_TRUNCATION_SIGMAS = 5.0


def stability_problems(p: Params) -> list[tuple[str, str]]:
    """Explicit-stepping stability of the compliant model, for the filters' and the true wall.

    The penetration obeys δ⁺ = (2 − a − b)·δ − (1 − b)·δ⁻ with a = h²K/m, b = hC/m, whose roots
    lie inside the unit circle iff b < 2 and a + 2b < 4 (Jury's test; a > 0 always). b = 0
    (no damping) is marginally stable: the palm bounces without losing energy, which is allowed.
    Returns ``(field, message)`` pairs, empty when both walls are stable.
    """
    out: list[tuple[str, str]] = []
    h, m = p.dt, p.mass
    for k_name, c_name, who in (
        ("stiffness", "damping", "filters' compliant model"),
        ("truth_stiffness", "truth_damping_ratio", "true compliant wall"),
    ):
        truth = who.startswith("true")
        if truth and p.truth_model != "compliant":
            continue
        k = getattr(p, k_name)
        c = p.truth_damping if truth else p.damping
        # the true wall's damping is set by its ratio ζ: C = 2ζ√(K·m), so c_per converts C to ζ
        c_per = 1.0 / (2.0 * math.sqrt(k * m)) if truth else 1.0
        c_unit = "" if truth else " N·s/m"
        c_sym = "ζ" if truth else "C"
        a, b = h * h * k / m, h * c / m
        if b >= 2.0:
            # b < 2 follows from a + 2b < 4 when a > 0: suggest the bound that meets both
            c_max = (4.0 - a) * m / (2.0 * h) if a < 4.0 else 2.0 * m / h
            out.append(
                (
                    c_name,
                    f"{who} is unstable with explicit stepping: hC/m = {b:.3g} must be < 2; "
                    f"with h = {h:g} s and m = {m:g} kg use {c_sym} < {c_max * c_per:.4g}{c_unit}",
                )
            )
        elif a + 2.0 * b >= 4.0:
            k_max = (4.0 - 2.0 * b) * m / (h * h)
            c_max = (4.0 - a) * m / (2.0 * h)
            hint = f"use K < {k_max:.4g} N/m" + (f" or {c_sym} < {c_max * c_per:.4g}{c_unit}" if c_max > 0 else "")
            out.append(
                (
                    k_name,
                    f"{who} is unstable with explicit stepping: h²K/m + 2hC/m = {a + 2 * b:.3g} "
                    f"must be < 4; with h = {h:g} s, m = {m:g} kg, C = {c:.4g} N·s/m {hint}",
                )
            )
    if p.force_profile == "guarded-approach" and h * p.velocity_gain / m >= 2.0:
        # v⁺ = v + (h/m)·g·(v_a − v): the explicit servo loop converges only if h·g/m < 2
        out.append(
            (
                "velocity_gain",
                f"the guarded approach's velocity servo is unstable: h·gain/m = "
                f"{h * p.velocity_gain / m:.3g} must be < 2; with h = {h:g} s and m = {m:g} kg use gain < "
                f"{2.0 * m / h:.4g} N·s/m",
            )
        )
    return out


def world_problems(p: Params) -> list[tuple[str, str]]:
    """What MuJoCo would not simulate as stated, for a MuJoCo world (none for the closed-form one).

    - the MuJoCo timestep must divide the time step h into whole substeps (rows are sampled at h);
    - a standard solref needs timeconst ≥ 2 × timestep: below it MuJoCo's ``refsafe`` silently uses
      2 × timestep instead, so the stated contact would not be the simulated one;
    - a direct solref is a spring-damper on the penetration with (mass-normalised) stiffness
      k_e = stiffness·(d/dwidth)² and damping b_e = damping·d/dwidth, d up to max(d0, dwidth), which
      MuJoCo's semi-implicit Euler integrates stably only if h·b_e < 2 and h²·k_e + 2h·b_e < 4 (h the
      MuJoCo timestep; the Jury test of the closed-form compliant model);
    - the arm's servo and the leg's spring, integrated explicitly, obey the same bound on their masses;
    - the palm (foot) must start off the wall (ground): the start gap wall − x0 must not be negative.
    """
    if p.world == "closed-form":
        return []
    out: list[tuple[str, str]] = []
    h, ts = p.dt, p.mj_timestep
    n = round(h / ts)
    if n < 1 or abs(n * ts - h) > 1e-9 * h:
        near = [h / k for k in (1, 2, 4, 5, 10) if h / k >= 1e-6]
        out.append(
            (
                "mj_timestep",
                f"got {ts:g} s; it must divide the time step h = {h:g} s into whole substeps (h/n, e.g. "
                + ", ".join(f"{v:g}" for v in near)
                + " s)",
            )
        )
        return out
    out += _solref_problems(p, ts) + _body_problems(p, ts)
    if p.wall - p.x0 < 0:
        out.append(
            (
                "x0",
                f"a MuJoCo world starts off the wall: got x0 = {p.x0:g} m beyond the wall at {p.wall:g} m "
                "(the start gap wall − x0 must be ≥ 0)",
            )
        )
    return out


def _solref_problems(p: Params, ts: float) -> list[tuple[str, str]]:
    """The contact's solref: a standard one's time constant, a direct one's stability at the MuJoCo timestep ``ts``."""
    out: list[tuple[str, str]] = []
    if p.mj_solref == "standard":
        if p.mj_timeconst < 2 * ts:
            out.append(
                (
                    "mj_timeconst",
                    f"got {p.mj_timeconst:g} s; a standard solref needs timeconst ≥ 2 × the MuJoCo timestep = "
                    f"{2 * ts:g} s (below it MuJoCo's refsafe replaces it by that value)",
                )
            )
    else:
        d = max(p.mj_solimp_d0, p.mj_solimp_dwidth)
        k_e = p.mj_stiffness * (d / p.mj_solimp_dwidth) ** 2
        b_e = p.mj_damping * d / p.mj_solimp_dwidth
        if ts * b_e >= 2.0 or ts * ts * k_e + 2.0 * ts * b_e >= 4.0:
            k_max = (4.0 - 2.0 * ts * b_e) / (ts * ts) / (d / p.mj_solimp_dwidth) ** 2
            out.append(
                (
                    "mj_stiffness",
                    f"a direct solref of stiffness {p.mj_stiffness:g} and damping {p.mj_damping:g} is unstable with "
                    f"the MuJoCo timestep {ts:g} s: h·b = {ts * b_e:.3g} must be < 2 and h²·k + 2h·b = "
                    f"{ts * ts * k_e + 2 * ts * b_e:.3g} < 4"
                    + (f"; use stiffness < {k_max:.4g} or a smaller timestep" if k_max > 0 else "; lower the damping"),
                )
            )
    return out


def _body_problems(p: Params, ts: float) -> list[tuple[str, str]]:
    """The arm's servo and the leg's spring, integrated explicitly at the MuJoCo timestep ``ts``."""
    out: list[tuple[str, str]] = []
    if p.world == "mujoco-arm":
        m = p.mass + p.mj_arm_mass
        a, b = ts * ts * p.mj_kp / m if p.mj_servo == "position" else 0.0, ts * p.mj_kv / m
        if b >= 2.0 or a + 2.0 * b >= 4.0:
            out.append(
                (
                    "mj_kp" if p.mj_servo == "position" else "mj_kv",
                    f"the arm's servo is unstable with the MuJoCo timestep {ts:g} s on {m:g} kg: "
                    f"h²·kp/m + 2h·kv/m = {a + 2 * b:.3g} must be < 4"
                    + (
                        f"; use kp < {(4.0 - 2.0 * b) * m / (ts * ts):.4g} N/m or a smaller mj_timestep"
                        if p.mj_servo == "position" and b < 2.0
                        else f"; use kv < {2.0 * m / ts:.4g} N·s/m or a smaller mj_timestep"
                    ),
                )
            )
    if p.world == "mujoco-foot":
        mu = p.mass * p.mj_body_mass / (p.mass + p.mj_body_mass)  # the leg's reduced mass
        a, b = ts * ts * p.mj_leg_stiffness / mu, ts * p.mj_leg_damping / mu
        if b >= 2.0 or a + 2.0 * b >= 4.0:
            out.append(
                (
                    "mj_leg_stiffness",
                    f"the leg's spring is unstable with the MuJoCo timestep {ts:g} s on its reduced mass {mu:.3g} kg: "
                    f"h²·k/μ + 2h·c/μ = {a + 2 * b:.3g} must be < 4; use a softer leg or a smaller mj_timestep",
                )
            )
    return out


def known_map_value(p: Params, name: str) -> float:
    """The value the filters use for map parameter ``name`` when it is not estimated: the wall,
    K and C of the filters' model; the F/T bias 0 (``ft_bias`` is the simulated sensor's, which
    the filters do not know)."""
    return 0.0 if name == "ft_bias" else float(getattr(p, name))


def prior_support(p: Params, name: str) -> tuple[float, float]:
    """The support [lo, hi] of the prior of map parameter ``name`` (wall, stiffness, damping, ft_bias).

    A normal or soft-uniform wall prior and a normal F/T bias prior are unbounded (−inf, inf); a
    normal K or C prior is truncated to mean ± PRIOR_TRUNCATION_SIGMAS·std and to ≥ 0; a uniform
    prior is its range.
    """
    kind = getattr(p, f"{name}_prior")
    if kind == "soft-uniform":
        return -math.inf, math.inf
    if kind == "uniform":
        return float(getattr(p, f"{name}_prior_lo")), float(getattr(p, f"{name}_prior_hi"))
    if kind == "known":
        value = known_map_value(p, name)
        return value, value
    mean, std = float(getattr(p, f"{name}_prior_mean")), float(getattr(p, f"{name}_prior_std"))
    if name in ("wall", "ft_bias"):
        return -math.inf, math.inf
    return max(0.0, mean - PRIOR_TRUNCATION_SIGMAS * std), mean + PRIOR_TRUNCATION_SIGMAS * std


def prior_problems(p: Params) -> list[tuple[str, str]]:
    """Consistency of the map priors: a uniform range needs lo < hi, a truncated normal K or C
    prior a non-empty support, and every K, C the priors allow must keep the filters' compliant
    model stable (the largest K with the largest C; a known one at its value). Checked whether or
    not the wall is estimated in a run, like every other field."""
    out: list[tuple[str, str]] = []
    units = {"wall": "m", "stiffness": "N/m", "damping": "N·s/m", "ft_bias": "N"}
    for name in ("wall", "stiffness", "damping", "ft_bias"):
        if getattr(p, f"{name}_prior") in ("uniform", "soft-uniform"):
            lo, hi = getattr(p, f"{name}_prior_lo"), getattr(p, f"{name}_prior_hi")
            if not lo < hi:
                out.append(
                    (
                        f"{name}_prior_hi",
                        f"a {getattr(p, f'{name}_prior')} prior needs low < high; got low {lo:g} {units[name]}, high {hi:g} {units[name]}",
                    )
                )
    for name in ("stiffness", "damping"):
        if getattr(p, f"{name}_prior") == "normal":
            mean, std = getattr(p, f"{name}_prior_mean"), getattr(p, f"{name}_prior_std")
            if mean + PRIOR_TRUNCATION_SIGMAS * std <= 0:
                out.append(
                    (
                        f"{name}_prior_mean",
                        f"a normal prior on {name} needs mean + "
                        f"{PRIOR_TRUNCATION_SIGMAS:g} std > 0; got {mean:g} ± {std:g} {units[name]}",
                    )
                )
    if out or (p.stiffness_prior == "known" and p.damping_prior == "known"):
        return out
    k_hi, c_hi = prior_support(p, "stiffness")[1], prior_support(p, "damping")[1]
    h, m = p.dt, p.mass
    a, b = h * h * k_hi / m, h * c_hi / m
    if b >= 2.0 or a + 2.0 * b >= 4.0:
        k_field = "stiffness_prior_hi" if p.stiffness_prior == "uniform" else "stiffness_prior_mean"
        c_field = "damping_prior_hi" if p.damping_prior == "uniform" else "damping_prior_mean"
        fld = k_field if p.stiffness_prior != "known" else c_field
        out.append(
            (
                fld,
                f"the priors allow K = {k_hi:g} N/m with C = {c_hi:g} N·s/m, for which the filters' compliant "
                f"model is unstable with explicit stepping (needs hC/m = {b:.3g} < 2 and h²K/m + 2hC/m = "
                f"{a + 2 * b:.3g} < 4 with h = {h:g} s, m = {m:g} kg); narrow the prior",
            )
        )
    return out
