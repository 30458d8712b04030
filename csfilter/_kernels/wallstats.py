"""A touched particle's wall drawn from its exact conditional (``map_touched_move`` "gibbs"):
the rigid wall's sufficient statistics, carried per particle, and the Gibbs move that reads them.

Why it is exact. The rigid step is invariant under a shift of the wall and the particle together
(λ depends on x + h·v + h²u/m − x_w; the integration is linear), and before its first contact a
particle's path does not depend on its wall at all. So, given the particle's own noise (its
inputs u_1 … u_t), its path is: free up to the first step k whose free prediction
trig_k = x + h·v + h²u_k/m passes the wall, then pinned on the wall, x_j = x_w for j ≥ k (with
v_k = (x_w − x_{k−1})/h, then v = 0), for as long as the wall pushes (λ > 0). Its likelihood as a
function of x_w is then, on the *cell* C = (reach_{k−1} + ε, trig_k) of walls that give the same
first contact (the largest free prediction before k, the contact tolerance ε):

    Π_{j ≥ k, observed} N(o_j; x_w, σ_o²)  =  N(x_w; S/n, σ_o²/n)  (times what does not depend on x_w),

n the observations since k and S their sum. The wall's conditional given the particle's noise is
the prior times that Gaussian, cut to C: a truncated normal for a normal or uniform prior, drawn
exactly; for a soft-uniform prior an independence Metropolis–Hastings step that proposes the
likelihood's truncated normal and accepts with the prior's ratio. A draw restricted to the cell
the current wall lies in leaves p(x_w | noise, data) invariant (Gibbs on a partition), so the
resample–move stays exact where the Liu–West kernel it replaces is an approximation; the
particle's state moves with its wall (x by the shift, v_k recomputed on the contact step).

A particle whose path leaves this form (touched by the tolerance ε with λ = 0, bounced off the
wall, or pushed away on the step after contact, u < 0) is marked ``DIRTY`` and keeps the Liu–West
move; so is one in contact at the start. The statistics are kept only where the form holds for
every particle: the rigid model, no state noise or projection, a static wall, the applied-force
sensor model (:func:`csfilter.filters.tracks_wall_stats`); elsewhere the array is empty and
nothing here runs.

Three passes, each a loop over one trial's particles, from :mod:`.drivers`:
:func:`stats_before` (each step, before the move: the free prediction and input this step will
use, rebuilt from the same Philox normals), :func:`stats_after` (after it: the cell, n and S) and
:func:`stats_move` (after a resampling's map move: the Gibbs draw). The copies of a resampling carry
the rows (:func:`csfilter._kernels.drivers._copy_survivors`).
"""

from __future__ import annotations

import math

import numpy as np

from ..kernel_cache import kernel
from .layout import BIAS_ROW, OPTS, REACH, WALL_ROW
from .philox import MAP, NOISE, normals2, uniforms2
from .wallmap import _map_value, _tnormal_draw

# Rows of MapState.stats (N_STATS, T, N).
ST_STATE, ST_LO, ST_HI, ST_N, ST_SUM, ST_TRIG, ST_XPREV, ST_U, ST_WALL = range(9)
N_STATS = 9
# ST_STATE: not touched yet; touched on this step (pinned, v_k set by the wall); pinned since;
# left the form (the Liu–West move)
FREE, JUST_PINNED, PINNED, DIRTY = 0.0, 1.0, 2.0, 3.0
# The Gibbs move's Philox sub-counters under the map's purpose (rows use j << 16, the walk 15 << 16).
DRAW_SUB = 14 << 16
ACCEPT_SUB = 13 << 16


@kernel(**OPTS, inline="always")
def _input(tr, i, r, uk, k0, k1, stp, params, ps, wmap, method):  # type: ignore[no-untyped-def]
    """The applied force particle i of trial tr will use at step ``stp``: what
    :func:`csfilter._kernels.step._move` computes, with its normal rebuilt from the same counter
    (:func:`csfilter._kernels.philox.draw_normals`; no variant with two normals gets here)."""
    n0 = 0.0
    if method.noise_dims == 1:
        z0, z1 = normals2(k0, k1, i // 2, stp, NOISE, 0)
        n0 = z0 if i % 2 == 0 else z1
    rb = r - wmap.theta[BIAS_ROW, tr, i]
    base = uk if params.ft_contact else rb
    ui = base
    if method.input_noise:
        ui = base + params.input_noise * n0
    if method.force_state:
        fs = ps.u[tr, i] + params.force_walk_noise * n0
        ui = uk + fs if params.ft_contact else fs
    return ui


@kernel(**OPTS)
def stats_before(tr, r, uk, k0, k1, stp, params, ps, wmap, method):  # type: ignore[no-untyped-def]
    """Before step ``stp`` of trial tr: each particle's free prediction (the rigid contact check
    of :func:`csfilter._kernels.step._move`, the same arithmetic), its input and its position."""
    st = wmap.stats
    h = params.dt
    h2m = h * h / params.mass
    for i in range(ps.x.shape[1]):
        if st[ST_STATE, tr, i] == DIRTY:
            continue
        ui = _input(tr, i, r, uk, k0, k1, stp, params, ps, wmap, method)
        st[ST_TRIG, tr, i] = ps.x[tr, i] + h * ps.v[tr, i] + h2m * ui
        st[ST_U, tr, i] = ui
        st[ST_XPREV, tr, i] = ps.x[tr, i]


@kernel(**OPTS)
def stats_after(tr, o, ps, wmap):  # type: ignore[no-untyped-def]
    """After the step (observation ``o``, NaN: none): a free particle's cell keeps its reach; one
    that touched with the wall pushing starts its statistics; a pinned one adds its observation;
    any other leaves the form (DIRTY)."""
    st = wmap.stats
    theta = wmap.theta
    has_obs = o == o
    for i in range(ps.x.shape[1]):
        state = st[ST_STATE, tr, i]
        if state == DIRTY:
            continue
        w = theta[WALL_ROW, tr, i]
        pushed = st[ST_TRIG, tr, i] > w  # λ > 0: the wall set the position
        if state == FREE:
            if theta[REACH, tr, i] < np.inf:
                st[ST_LO, tr, i] = theta[REACH, tr, i]
                continue
            if not pushed:
                st[ST_STATE, tr, i] = DIRTY
                continue
            st[ST_STATE, tr, i] = JUST_PINNED
            st[ST_HI, tr, i] = st[ST_TRIG, tr, i]
            st[ST_N, tr, i] = 0.0
            st[ST_SUM, tr, i] = 0.0
        elif pushed and (state == PINNED or st[ST_U, tr, i] >= 0.0):
            # the step after contact: pushed for every wall of the cell only if u ≥ 0
            st[ST_STATE, tr, i] = PINNED
        else:
            st[ST_STATE, tr, i] = DIRTY
            continue
        st[ST_WALL, tr, i] = w
        if has_obs:
            st[ST_N, tr, i] += 1.0
            st[ST_SUM, tr, i] += o - (ps.x[tr, i] - w)


@kernel(**OPTS, inline="always")
def _soft_log_density(x, a, b, s):  # type: ignore[no-untyped-def]
    """log of the soft-uniform prior's unnormalised density: 0 on [a, b], −d²/2s² at a distance d beyond."""
    d = max(a - x, 0.0) + max(x - b, 0.0)
    return -0.5 * (d / s) * (d / s)


@kernel(**OPTS)
def _conditional_draw(tr, i, st, prior, sigma_o, eps, key):  # type: ignore[no-untyped-def]
    """A draw of particle i's wall from its conditional: the prior × N(x_w; S/n, σ_o²/n) on its cell."""
    j = WALL_ROW
    a = max(st[ST_LO, tr, i] + eps, prior.lo[j])
    b = min(st[ST_HI, tr, i], prior.hi[j])
    old = st[ST_WALL, tr, i]
    n = st[ST_N, tr, i]
    if not a < b:
        return old
    prec = n / (sigma_o * sigma_o)
    lik_mean = st[ST_SUM, tr, i] / n if n > 0.0 else 0.0
    soft = prior.core_hi[j] > prior.core_lo[j]
    if prior.uniform[j] or soft:
        if n == 0.0:
            if soft:
                return old  # the identity (an MH step that never proposes): invariant
            k0, k1, stp = key
            u, _ = uniforms2(k0, k1, i, stp, MAP, DRAW_SUB)
            return a + (b - a) * u
        value = _tnormal_draw(lik_mean, 1.0 / math.sqrt(prec), a, b, key, i, DRAW_SUB)
        if soft:
            k0, k1, stp = key
            u, _ = uniforms2(k0, k1, i, stp, MAP, ACCEPT_SUB)
            lo, hi, s = prior.core_lo[j], prior.core_hi[j], prior.std[j]
            if math.log(max(u, 1e-300)) > _soft_log_density(value, lo, hi, s) - _soft_log_density(old, lo, hi, s):
                return old
        return value
    p0 = 1.0 / (prior.std[j] * prior.std[j])
    post = p0 + prec
    mean = (prior.mean[j] * p0 + st[ST_SUM, tr, i] / (sigma_o * sigma_o)) / post
    return _tnormal_draw(mean, 1.0 / math.sqrt(post), a, b, key, i, DRAW_SUB)


@kernel(**OPTS)
def stats_move(tr, wmap, ps, key, params, prior, qlo, qhi):  # type: ignore[no-untyped-def]
    """After a resampling's map move (``key`` = (k0, k1, step)): every pinned particle's wall ←
    a draw from its exact conditional, its state moved with it (x by the shift from the wall it
    holds, v on its contact step from its previous position); the wall's range qlo, qhi again."""
    st = wmap.stats
    theta = wmap.theta
    phi = wmap.phi
    j = WALL_ROW
    lo = prior.lo[j]
    hi = prior.hi[j]
    logit = prior.logit[j]
    vlo = np.inf
    vhi = -np.inf
    for i in range(ps.x.shape[1]):
        state = st[ST_STATE, tr, i]
        if state == JUST_PINNED or state == PINNED:
            value = _conditional_draw(tr, i, st, prior, params.obs_noise, params.contact_tolerance, key)
            if logit:
                f = min(max((value - lo) / (hi - lo), 1e-12), 1.0 - 1e-12)
                phi[j, tr, i] = math.log(f) - math.log1p(-f)
                value = _map_value(phi[j, tr, i], lo, hi, True)
            else:
                phi[j, tr, i] = value
            ps.x[tr, i] += value - theta[j, tr, i]
            if state == JUST_PINNED:
                ps.v[tr, i] = (value - st[ST_XPREV, tr, i]) / params.dt
            theta[j, tr, i] = value
            st[ST_WALL, tr, i] = value
        t = theta[j, tr, i]
        vlo = min(vlo, t)
        vhi = max(vhi, t)
    qlo[j] = vlo
    qhi[j] = vhi
