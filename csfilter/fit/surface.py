"""The response surface: a quadratic in the fitted coordinates, by weighted least squares.

The design maps unit coordinates u to fitted coordinates z = c + M·u (c the centre, M a
diagonal box while the optimum is being located, then the Cholesky factor of the surface's own
covariance so that the final design spans the same number of standard errors in every
direction). The quadratic is fitted in u, where the design is well conditioned:

    ℓ(u) ≈ a_s + gᵀu + ½·uᵀHu,

with one intercept a_s per filter seed s (replicates differ by a constant offset first of all:
the seed's own Monte-Carlo error common to every point), and g, H shared; or (``seed_gradients``)
one gradient g_s per seed too, ℓ_s(u) ≈ a_s + g_sᵀu + ½·uᵀHu with H shared: a seed's smooth
Monte-Carlo error tilts its surface, and the tilt is what moves its maximiser −H⁻¹g_s, so the
spread of the g_s over the seeds is the Monte-Carlo error of the pooled maximiser −H⁻¹ḡ, measured
without asking each seed's own 21-coefficient surface to be concave. In z:
g_z = M⁻ᵀg, H_z = M⁻ᵀHM⁻¹. The maximiser within a trust region (‖u‖ ≤ Δ) solves the classic
trust-region subproblem (Moré and Sorensen, 1983) by the eigen-decomposition of H.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

__all__ = ["Quadratic", "design_points", "fit_quadratic", "trust_region_step"]

F = NDArray[np.float64]


def design_points(d: int, seed: int = 0) -> F:
    """Unit design (n, d) in the unit ball: the centre, the 2d axial points ±e_j (each parameter's
    curvature on its own) and a scrambled Sobol set of at least as many points as a quadratic has
    coefficients (its cross terms), a power of two, mapped from the cube [−1, 1]^d onto the ball
    radially (u·‖u‖_∞/‖u‖). In the ball, a design of ±k standard errors never asks the surface
    about points more than k standard errors away (a cube's corners are √d·k away, where a
    likelihood is far from quadratic and the filter's noise grows)."""
    from scipy.stats import qmc

    p = 1 + d + d * (d + 1) // 2
    m = max(3, math.ceil(math.log2(max(p, 8))))
    cube = qmc.Sobol(d, scramble=True, seed=seed).random_base2(m) * 2.0 - 1.0
    norm2 = np.linalg.norm(cube, axis=1)
    ball = cube * (np.abs(cube).max(axis=1) / np.where(norm2 > 0, norm2, 1.0))[:, None]
    axial = np.vstack([np.eye(d), -np.eye(d)])
    return np.vstack([np.zeros((1, d)), axial, ball])


def _features(u: F) -> F:
    """[u_j] and [u_j·u_k, j ≤ k] (the intercepts come separately)."""
    _n, d = u.shape
    quad = [u[:, j] * u[:, k] for j in range(d) for k in range(j, d)]
    return np.column_stack([u, *quad]) if quad else u


@dataclass(frozen=True)
class Quadratic:
    """A fitted quadratic in unit coordinates: ℓ(u) ≈ a[s] + g·u + ½·uᵀHu.

    a : (seeds,) intercepts, g : (d,) (with per-seed gradients: their mean), H : (d, d)
    symmetric; cov : the covariance of (g, the upper triangle of H) from the weighted residuals
    (without per-seed gradients; for the regression's own error of the maximiser); resid_sd : the
    weighted residuals' standard deviation, nats; n : points used; g_seeds : (seeds, d), each
    seed's own gradient (``seed_gradients``), else None.
    """

    a: F
    g: F
    H: F
    cov: F
    resid_sd: float
    n: int
    g_seeds: F | None = None

    def value(self, u: F, seed: int = 0) -> F:
        u = np.atleast_2d(u)
        return np.asarray(self.a[seed] + u @ self.g + 0.5 * np.einsum("ij,jk,ik->i", u, self.H, u), np.float64)

    @property
    def concave(self) -> bool:
        return bool(np.all(np.linalg.eigvalsh(self.H) < 0))

    def argmax(self) -> F:
        """−H⁻¹g (meaningful where the surface is concave)."""
        return np.asarray(-np.linalg.solve(self.H, self.g), np.float64)

    def seed_argmax(self) -> F:
        """(seeds, d): each seed's maximiser −H⁻¹g_s under the shared curvature (per-seed gradients)."""
        if self.g_seeds is None:
            raise ValueError("fitted without per-seed gradients")
        return np.asarray(-np.linalg.solve(self.H, self.g_seeds.T).T, np.float64)

    def argmax_cov(self) -> F:
        """The covariance of :meth:`argmax` from the coefficients' own (delta method), unit coordinates."""
        d = self.g.size
        u = self.argmax()
        hinv = np.linalg.inv(self.H)
        # d u* / d g = −H⁻¹; d u* / d H_jk = H⁻¹ (E_jk) H⁻¹ g, E_jk the symmetric unit at (j, k)
        cols = [-hinv[:, j] for j in range(d)]
        for j in range(d):
            for k in range(j, d):
                e = np.zeros((d, d))
                if j == k:
                    e[j, j] = 2.0  # the feature u_j² carries ½·H_jj·u_j², coefficient H_jj/2
                else:
                    e[j, k] = e[k, j] = 1.0
                cols.append(-hinv @ e @ u)
        jac = np.column_stack(cols)
        return np.asarray(jac @ self.cov @ jac.T, np.float64)


def fit_quadratic(
    u: F, y: F, w: F, seeds: NDArray[np.int64] | None = None, *, seed_gradients: bool = False
) -> Quadratic:
    """Weighted least squares of y (n,) on the quadratic in u (n, d) with weights w (n,) and one
    intercept per seed index in ``seeds`` (n,) (default: one), and with ``seed_gradients`` one
    gradient per seed too. Points with y = −inf or w = 0 are left out. Raises ValueError when
    fewer points remain than coefficients."""
    n, d = u.shape
    seeds = np.zeros(n, np.int64) if seeds is None else np.asarray(seeds, np.int64)
    keep = np.isfinite(y) & (w > 0)
    u, y, w, seeds = u[keep], y[keep], w[keep], seeds[keep]
    n_seeds = int(seeds.max()) + 1 if seeds.size else 1
    onehot = np.eye(n_seeds)[seeds]
    feats = _features(u)
    if seed_gradients:
        lin = np.column_stack([onehot[:, k : k + 1] * u for k in range(n_seeds)])
        x = np.column_stack([onehot, lin, feats[:, d:]])
        n_lin = n_seeds * d
    else:
        x = np.column_stack([onehot, feats])
        n_lin = d
    p = x.shape[1]
    if y.size < p + 1:
        raise ValueError(f"{y.size} usable evaluations for a quadratic of {p} coefficients")
    sw = np.sqrt(w)
    xw, yw = x * sw[:, None], y * sw
    coef, *_ = np.linalg.lstsq(xw, yw, rcond=None)
    resid = yw - xw @ coef
    dof = max(1, y.size - p)
    s2 = float(resid @ resid) / dof
    cov_all = s2 * np.linalg.pinv(xw.T @ xw)
    a = coef[:n_seeds]
    lin_coef = coef[n_seeds : n_seeds + n_lin]
    g_seeds = lin_coef.reshape(n_seeds, d) if seed_gradients else None
    g = g_seeds.mean(axis=0) if g_seeds is not None else lin_coef
    h = np.zeros((d, d))
    i = n_seeds + n_lin
    for j in range(d):
        for k in range(j, d):
            if j == k:
                h[j, j] = 2.0 * coef[i]
            else:
                h[j, k] = h[k, j] = coef[i]
            i += 1
    cov_gh = cov_all[n_seeds:, n_seeds:] if not seed_gradients else np.full((d + d * (d + 1) // 2,) * 2, np.nan)
    return Quadratic(
        np.asarray(a, np.float64),
        np.asarray(g, np.float64),
        h,
        np.asarray(cov_gh, np.float64),
        math.sqrt(s2),
        int(y.size),
        None if g_seeds is None else np.asarray(g_seeds, np.float64),
    )


def trust_region_step(g: F, h: F, radius: float) -> F:
    """The u with ‖u‖ ≤ radius maximising gᵀu + ½uᵀHu (H any symmetric matrix)."""
    lam, q = np.linalg.eigh(h)
    gq = q.T @ g
    if lam.max() < 0:
        u = -q @ (gq / lam)
        if np.linalg.norm(u) <= radius:
            return np.asarray(u, np.float64)

    def step(mu: float) -> F:
        return np.asarray(-q @ (gq / (lam - mu)), np.float64)

    lo = max(0.0, float(lam.max())) + 1e-12 * (1.0 + abs(float(lam.max())))
    if np.linalg.norm(step(lo)) < radius:
        # the hard case: g has (almost) no component along the top eigenvector; go along it
        u = step(lo)
        top = q[:, int(np.argmax(lam))]
        extra = math.sqrt(max(0.0, radius * radius - float(u @ u)))
        return np.asarray(u + extra * top, np.float64)
    hi = lo + 1.0
    while np.linalg.norm(step(hi)) > radius:
        hi = lo + 2.0 * (hi - lo)
    for _ in range(100):
        mid = 0.5 * (lo + hi)
        if np.linalg.norm(step(mid)) > radius:
            lo = mid
        else:
            hi = mid
    return step(hi)
