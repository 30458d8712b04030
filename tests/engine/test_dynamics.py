"""Rigid and compliant steps against independent formulations, and the stability boundary."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.optimize import lsq_linear

from csfilter import Params, compliant_step, rigid_step, stability_problems
from csfilter.params import ConfigError


def lemke(M: np.ndarray, q: np.ndarray, max_iter: int = 1000) -> np.ndarray:
    """Solve the LCP w = M z + q, w, z >= 0, wᵀz = 0 by Lemke's complementary pivoting.

    A general textbook implementation (covering vector of ones), independent of the closed form.
    """
    n = q.size
    if np.all(q >= 0):
        return np.zeros(n)
    # tableau columns: w (n), z (n), z0 (1), rhs
    T = np.hstack([np.eye(n), -M, -np.ones((n, 1)), q[:, None]]).astype(float)
    basis = list(range(n))  # w basic
    r = int(np.argmin(q))
    entering = 2 * n  # z0
    for _ in range(max_iter):
        T[r] /= T[r, entering]
        for i in range(n):
            if i != r:
                T[i] -= T[i, entering] * T[r]
        leaving = basis[r]
        basis[r] = entering
        if leaving == 2 * n:
            break
        entering = leaving + n if leaving < n else leaving - n  # complement
        col = T[:, entering]
        ratios = np.where(col > 1e-12, T[:, -1] / np.where(col > 1e-12, col, 1.0), np.inf)
        r = int(np.argmin(ratios))
        if not np.isfinite(ratios[r]):
            raise RuntimeError("ray termination")
    z = np.zeros(2 * n + 1)
    for i, b in enumerate(basis):
        z[b] = T[i, -1]
    return z[n : 2 * n]


H, M_KG, WALL = 0.002, 2.0, 0.05


def random_states(rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    # positions within ±5 mm of the wall, a third of them already penetrating; speeds up to 1 m/s
    x = WALL + rng.uniform(-5e-3, 2.5e-3, n)
    v = rng.uniform(-1.0, 1.0, n)
    u = rng.uniform(-20.0, 20.0, n)
    return x, v, u


def test_rigid_step_matches_lemke_and_nnls_on_random_states() -> None:
    rng = np.random.default_rng(1)
    n = 3000
    x, v, u = random_states(rng, n)
    assert np.mean(x > WALL) > 0.25  # the sample really includes penetrating states
    step = rigid_step(x, v, u, mass=M_KG, dt=H, wall=WALL)
    # Scalar LCP per state (eqs. 3-6): Ψ⁺ = (x_w − x − h v − h² u/m) + (h²/m) λ ⟂ λ.
    q = WALL - x - H * v - H * H * u / M_KG
    m_lcp = H * H / M_KG
    # Lemke on a block-diagonal LCP of 50 states at a time (a genuinely multi-dimensional solve).
    lam_lemke = np.concatenate([lemke(np.eye(50) * m_lcp, q[i : i + 50]) for i in range(0, n, 50)])
    # Bound-constrained least squares: min ½ m λ² + q λ, λ ≥ 0  ⇔  min (√m λ + q/√m)², λ ≥ 0.
    lam_nnls = np.array(
        [
            lsq_linear(np.array([[math.sqrt(m_lcp)]]), [-qi / math.sqrt(m_lcp)], bounds=(0, np.inf), method="bvls").x[0]
            for qi in q[:300]
        ]
    )
    # λ is ~m·Δx/h² with Δx up to 1e-2 m, so ~5e3 N; rounding of Lemke's pivots is ~1e-16 relative.
    np.testing.assert_allclose(step.force, lam_lemke, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(step.force[:300], lam_nnls, rtol=1e-9, atol=1e-9)  # BVLS is an exact active-set solve
    gap = WALL - step.x
    # Complementarity: λ ≥ 0, Ψ⁺ ≥ 0 to rounding (1e-12 m ≫ 1e-16·0.05 m), Ψ⁺ = 0 where λ > 0.
    assert np.all(step.force >= 0)
    assert np.all(gap >= -1e-12)
    assert np.all(np.abs(gap[step.force > 0]) <= 1e-12)
    assert np.all(step.force[gap > 1e-12] == 0)
    # Penetrating states are thrown back: v⁺ = −(x − x_w)/h when they end on the wall.
    hit = (x > WALL) & (step.force > 0)
    np.testing.assert_allclose(step.v[hit], -(x[hit] - WALL) / H, rtol=1e-9)


def test_rigid_step_free_motion_and_shapes() -> None:
    x = np.zeros((3, 4))
    s = rigid_step(x, 0.1, 2.0, mass=M_KG, dt=H, wall=1.0)
    assert s.x.shape == (3, 4) and s.force.shape == (3, 4)
    np.testing.assert_allclose(s.v, 0.1 + H * 2.0 / M_KG)
    np.testing.assert_allclose(s.x, H * s.v)
    assert np.all(s.force == 0)


def compliant_reference(
    x: float, v: float, d_prev: float, u: float, k: float, c: float
) -> tuple[float, float, float, float]:
    """Eqs. (3), (4), (7)-(9) written out scalar by scalar."""
    psi = WALL - x
    delta = max(0.0, -psi)  # (7)
    delta_dot = (max(0.0, -psi) - d_prev) / H  # (8), with max{0, -Ψ_{t-1}} = d_prev
    lam = max(0.0, k * delta + c * delta_dot)  # (9)
    v_new = (u * H - lam * H + M_KG * v) / M_KG  # (3)
    x_new = v_new * H + x  # (4)
    return x_new, v_new, delta, lam


def test_compliant_step_matches_equations_7_to_9() -> None:
    rng = np.random.default_rng(2)
    x, v, u = random_states(rng, 2000)
    d_prev = np.maximum(0.0, x - H * rng.uniform(-1, 1, x.size) - WALL)
    k, c = 1e4, 198.0
    s = compliant_step(x, v, d_prev, u, mass=M_KG, dt=H, wall=WALL, stiffness=k, damping=c)
    ref = np.array([compliant_reference(*args, k, c) for args in zip(x, v, d_prev, u, strict=True)])
    # Same operations in a different order: agreement to a few ulps of the largest term.
    np.testing.assert_allclose(s.x, ref[:, 0], rtol=0, atol=1e-14)
    np.testing.assert_allclose(s.v, ref[:, 1], rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(s.penetration, ref[:, 2], rtol=0, atol=0)
    np.testing.assert_allclose(s.force, ref[:, 3], rtol=1e-12, atol=1e-9)
    assert np.all(s.force >= 0)


def _perturbation_growth(k: float, c: float, steps: int = 3000) -> float:
    """Press the palm onto the compliant wall at equilibrium, nudge it, return |δ error| growth."""
    u = 5.0
    d_eq = u / k
    x = np.array(WALL + d_eq + 1e-9)
    v = np.array(0.0)
    d_prev = np.array(d_eq)
    err0 = 1e-9
    for _ in range(steps):
        s = compliant_step(x, v, d_prev, u, mass=M_KG, dt=H, wall=WALL, stiffness=k, damping=c)
        x, v, d_prev = s.x, s.v, s.penetration
        if abs(float(x) - WALL - d_eq) > 0.5 * d_eq:
            break  # left the linear regime: clearly growing
    return abs(float(x) - WALL - d_eq) / err0


def _near_boundary(boundary: str, side: float) -> tuple[float, float]:
    """(K, C) at ``side`` × the critical value of one stability limit, the other far from its own."""
    if boundary == "stiffness":
        c = 100.0  # b = hC/m = 0.1
        return side * (4.0 - 2.0 * H * c / M_KG) * M_KG / (H * H), c  # a + 2b = 4
    return 1e3, side * 2.0 * M_KG / H  # b = 2, with a = 2e-3


@pytest.mark.parametrize("boundary", ["stiffness", "damping"])
@pytest.mark.parametrize("side", [0.98, 1.02])
def test_stability_condition_matches_simulation_on_both_sides(boundary: str, side: float) -> None:
    k, c = _near_boundary(boundary, side)
    growth = _perturbation_growth(k, c)
    p_ok = not stability_problems(Params(stiffness=k, damping=c, mass=M_KG, dt=H))
    if side < 1:
        assert p_ok and growth < 1.0
    else:
        assert not p_ok and growth > 1e3


def test_unstable_parameters_are_rejected_with_a_stable_suggestion() -> None:
    with pytest.raises(ConfigError) as e:
        Params.from_dict({"stiffness": 5e6})
    ((path, msg),) = e.value.errors
    assert path == "params.stiffness"
    assert "h²K/m + 2hC/m" in msg and "use K <" in msg
    k_max = float(msg.split("use K < ")[1].split(" ")[0])
    assert not stability_problems(Params(stiffness=0.99 * k_max))
    with pytest.raises(ConfigError, match=r"hC/m = .* must be < 2"):
        Params.from_dict({"damping": 3000.0})


def test_bad_physical_inputs_raise() -> None:
    with pytest.raises(ValueError, match="mass must be a positive"):
        rigid_step(0.0, 0.0, 1.0, mass=0.0, dt=H, wall=WALL)
    with pytest.raises(ValueError, match="dt must be a positive"):
        rigid_step(0.0, 0.0, 1.0, mass=1.0, dt=-1.0, wall=WALL)
    with pytest.raises(ValueError, match="x must be finite"):
        rigid_step(np.nan, 0.0, 1.0, mass=1.0, dt=H, wall=WALL)
    with pytest.raises(ValueError, match="stiffness and damping"):
        compliant_step(0.0, 0.0, 0.0, 1.0, mass=1.0, dt=H, wall=WALL, stiffness=-1.0, damping=0.0)
