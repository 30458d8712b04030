"""An independent reference for the posterior over the wall: a grid of known-wall filters.

For each wall value g of a grid, the *known-wall* filter (the engine's path that never carries a
map) runs on the same data with its own random streams, and its estimate of the evidence,
Ẑ_t(g) = Π_{s ≤ t} p̂(o_s | o_{<s}; g) (the product over steps of the weighted mean of the
unnormalised weights: the ``log_evidence`` output summed), weights the grid value:
p(g | o_{1:t}) ∝ prior(g)·Ẑ_t(g). Ẑ is unbiased for the evidence, so with enough particles in
each grid filter this is the exact posterior up to the grid's quadrature; nothing of the
estimated-map path (its kernels, moves, streams or quantiles) is used.

Two grids: a coarse one over the prior (before contact the posterior is the prior cut off below
by where the palm has been) and, where that posterior is too narrow for it (after contact), a
fine one around it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from csfilter.filters import ParticleFilter
from csfilter.params import Params
from csfilter.scenario import Trajectory

F64 = NDArray[np.float64]


def grid_log_evidence(
    variant: str,
    model: str,
    params: Params,
    traj: Trajectory,
    trial: int,
    walls: F64,
    seed: int,
    steps: int | None = None,
) -> F64:
    """Cumulative log evidence (len(walls), steps) of the known-wall filter at each wall, over the
    first ``steps`` steps (default: all)."""
    steps = traj.steps if steps is None else steps
    out = np.empty((walls.size, steps))
    reading = traj.reading[trial : trial + 1, :steps]
    obs = traj.obs[trial : trial + 1, 1 : steps + 1]
    for k, w in enumerate(walls):
        pf = ParticleFilter(variant, model, params.replace(wall=float(w)), seed=seed, trial_ids=[trial])
        pf.initialize(traj.obs[trial : trial + 1, 0], traj.reading[trial : trial + 1, 0])
        res, _ = pf.step(reading, obs)
        out[k] = np.cumsum(res[0, :, pf.out_fields.index("log_evidence")])
    return out


def log_prior(params: Params, walls: F64) -> F64:
    """The wall prior's log density, up to a constant."""
    if params.wall_prior == "uniform":
        inside = (walls >= params.wall_prior_lo) & (walls <= params.wall_prior_hi)
        return np.where(inside, 0.0, -np.inf)
    if params.wall_prior == "soft-uniform":  # flat on [lo, hi], normal tails of std beyond
        d = np.maximum(params.wall_prior_lo - walls, 0.0) + np.maximum(walls - params.wall_prior_hi, 0.0)
        z = d / params.wall_prior_std
        return -0.5 * z * z
    z = (walls - params.wall_prior_mean) / params.wall_prior_std
    return -0.5 * z * z


@dataclass(frozen=True)
class GridMoments:
    """Posterior mean and std (m) of the wall at one step, and the posterior mass on the two
    outermost grid values at each end (small: the grid holds the posterior)."""

    mean: float
    std: float
    edge_mass: float
    spacing: float


def _moments(walls: F64, log_prior_: F64, log_ev: F64) -> GridMoments:
    lp = log_prior_ + log_ev
    w = np.exp(lp - lp.max())
    w /= w.sum()
    mean = float((w * walls).sum())
    std = float(np.sqrt((w * (walls - mean) ** 2).sum()))
    return GridMoments(mean, std, float(w[:2].sum() + w[-2:].sum()), float(walls[1] - walls[0]))


def grid_posterior(
    variant: str,
    model: str,
    params: Params,
    traj: Trajectory,
    trial: int,
    rows: list[int],
    *,
    seed: int,
    particles: int,
    points: int = 41,
    sigmas: float = 4.0,
) -> list[GridMoments]:
    """The wall's posterior after each row of ``rows`` (1 … steps) for one trial of ``traj``.

    A coarse grid of ``points`` walls spans the prior (mean ± ``sigmas`` std, the uniform
    range, or a soft-uniform core ± ``sigmas`` std). Where its posterior is narrower than 4 spacings (after contact), a fine grid of
    ``points`` walls over the coarse posterior mean ± max(6 std, 3 spacings) replaces it; its
    filters run only up to that row. Every grid filter has its own streams (from ``seed``).
    """
    p = params.replace(particles=particles)
    if p.wall_prior == "uniform":
        walls = np.linspace(p.wall_prior_lo, p.wall_prior_hi, points)
    elif p.wall_prior == "soft-uniform":
        span = sigmas * p.wall_prior_std
        walls = np.linspace(p.wall_prior_lo - span, p.wall_prior_hi + span, points)
    else:
        walls = p.wall_prior_mean + p.wall_prior_std * np.linspace(-sigmas, sigmas, points)
    last = max(rows)
    ev = grid_log_evidence(variant, model, p, traj, trial, walls, seed, last)
    lp = log_prior(p, walls)
    out = []
    for k, row in enumerate(rows):
        c = _moments(walls, lp, ev[:, row - 1])
        if c.std >= 4 * c.spacing:
            out.append(c)
            continue
        half = max(6 * c.std, 3 * c.spacing)
        fine = np.linspace(c.mean - half, c.mean + half, points)
        ev_f = grid_log_evidence(variant, model, p, traj, trial, fine, seed + 1 + k, row)
        out.append(_moments(fine, log_prior(p, fine), ev_f[:, -1]))
    return out
