"""Contact dynamics of a palm pushed toward a wall: the rigid LCP step and the compliant step.

Symbols (SI units): m mass, h time step, x position (toward the wall is +), v velocity, u applied
force, x_w wall position, Ψ = x_w − x the gap, λ ≥ 0 the wall's force on the palm.

Rigid step (paper eqs. 3–6): a scalar LCP with the closed-form solution
``λ = (m/h²)·max(0, x + h·v + h²·u/m − x_w)``; a state that already penetrates is thrown back
to the wall with v⁺ = −(x − x_w)/h, the paper's "shot away from the boundary" effect.

Compliant step (eqs. 7–9, nonsmooth Voigt–Kelvin): ``δ = max(0, x − x_w)``,
``δ̇ = (δ − δ_prev)/h``, ``λ = max(0, K·δ + C·δ̇)``; the previous penetration δ_prev is part of
the state.

Both then integrate semi-implicitly: v⁺ = v + h·(u − λ)/m, x⁺ = x + h·v⁺ (eqs. 3–4).

The private ``_``-functions are elementwise formulas written once: numpy evaluates them on
arrays of any shape here, and :mod:`csfilter._kernels.step` compiles the very same functions with
numba for the particle-filter loops, so the truth and the filters share one implementation.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ._types import F64

__all__ = ["CompliantStep", "RigidStep", "compliant_step", "in_contact", "rigid_step"]

# The shared formulas take floats (inside numba loops) or float64 arrays (numpy): either works.
# They multiply by the constant ratios (h²/m, h/m, c/h) rather than divide each value: in a loop
# the ratio is computed once, and a division per particle costs more than the rest of the step.
Num = Any


# --------------------------------------------------------------------------- shared formulas
def _rigid_force(x: Num, v: Num, u: Num, h: float, m: float, wall: float) -> Num:
    """Contact force λ of the rigid LCP step (eqs. 3–6), N."""
    return (m / (h * h)) * np.maximum(x + h * v + (h * h / m) * u - wall, 0.0)


def _compliant_force(x: Num, d_prev: Num, k: float, c: float, h: float, wall: float) -> tuple[Num, Num]:
    """Voigt–Kelvin force (eqs. 7–9), N, and the current penetration δ, m."""
    d = np.maximum(x - wall, 0.0)
    return np.maximum(k * d + (c / h) * (d - d_prev), 0.0), d


def _integrate(x: Num, v: Num, u: Num, lam: Num, h: float, m: float) -> tuple[Num, Num]:
    """Semi-implicit Euler update (eqs. 3–4): returns (x⁺, v⁺)."""
    v_new = v + (h / m) * (u - lam)
    return x + h * v_new, v_new


def _in_contact(x: Num, lam: Num, wall: float, eps: float) -> Any:
    """Contact flag: the wall pushed (λ > 0) or the gap Ψ = x_w − x is at most ε."""
    return (lam > 0.0) | (wall - x <= eps)


# --------------------------------------------------------------------------- public API
class RigidStep(NamedTuple):
    x: F64
    v: F64
    force: F64


class CompliantStep(NamedTuple):
    x: F64
    v: F64
    penetration: F64
    """δ_t, the penetration before the step: the next step's ``penetration_prev``."""
    force: F64


def _check(mass: float, dt: float, **arrays: ArrayLike) -> list[F64]:
    if not (np.isfinite(mass) and mass > 0):
        raise ValueError(f"mass must be a positive finite number (kg), got {mass!r}")
    if not (np.isfinite(dt) and dt > 0):
        raise ValueError(f"dt must be a positive finite number (s), got {dt!r}")
    out = []
    for name, a in arrays.items():
        arr = np.asarray(a, dtype=np.float64)
        if not np.all(np.isfinite(arr)):
            raise ValueError(f"{name} must be finite; got NaN or infinity")
        out.append(arr)
    return out


def rigid_step(x: ArrayLike, v: ArrayLike, u: ArrayLike, *, mass: float, dt: float, wall: float) -> RigidStep:
    """One rigid time step (paper eqs. 3–6), vectorised over any broadcastable shape.

    x : m, v : m/s, u : N (applied force), arrays of any common shape.
    Returns (x⁺, v⁺, λ) with λ ≥ 0, Ψ⁺ = wall − x⁺ ≥ 0 (to rounding) and Ψ⁺·λ = 0.
    """
    xa, va, ua = _check(mass, dt, x=x, v=v, u=u)
    lam = _rigid_force(xa, va, ua, dt, mass, wall)
    xn, vn = _integrate(xa, va, ua, lam, dt, mass)
    return RigidStep(xn, vn, lam)


def compliant_step(
    x: ArrayLike,
    v: ArrayLike,
    penetration_prev: ArrayLike,
    u: ArrayLike,
    *,
    mass: float,
    dt: float,
    wall: float,
    stiffness: float,
    damping: float,
) -> CompliantStep:
    """One compliant (Voigt–Kelvin) time step (eqs. 3, 4, 7–9), vectorised over any shape.

    penetration_prev : δ_{t−1} = max(0, x_{t−1} − wall), m — carried in the state.
    Returns (x⁺, v⁺, δ_t, λ); pass δ_t as ``penetration_prev`` of the next step.
    """
    xa, va, da, ua = _check(mass, dt, x=x, v=v, penetration_prev=penetration_prev, u=u)
    if stiffness < 0 or damping < 0:
        raise ValueError(f"stiffness and damping must be >= 0, got K={stiffness!r}, C={damping!r}")
    lam, d = _compliant_force(xa, da, stiffness, damping, dt, wall)
    xn, vn = _integrate(xa, va, ua, lam, dt, mass)
    return CompliantStep(xn, vn, d, lam)


def in_contact(x: ArrayLike, force: ArrayLike, *, wall: float, tolerance: float) -> NDArray[np.bool_]:
    """True where the palm touches the wall: λ > 0 or the gap is at most ``tolerance`` (m)."""
    return np.asarray(_in_contact(np.asarray(x, np.float64), np.asarray(force, np.float64), wall, tolerance), bool)
