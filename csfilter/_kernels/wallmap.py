"""The wall map carried by the particles when the wall is estimated: its posterior per step, and
its move after each resampling (resample–move, Liu–West) with the draws it takes.

Each particle carries its wall, K and C in ``MapState.theta`` (rows WALL_ROW, STIFFNESS_ROW,
DAMPING_ROW; a parameter that is not estimated holds its known value everywhere) and the
transformed values the Liu–West kernel moves in ``phi``; ``MapPrior`` says which are estimated,
their priors and how they move (:mod:`.layout`). The map's draws come from the trial's map
stream, parameter-major then particle, only at a resampling (:func:`_map_move`).
"""

from __future__ import annotations

import math

import numpy as np

from ..kernel_cache import kernel
from .fastmath import _ncdf, _ndtri
from .layout import (
    ANCHOR,
    DAMPING_ROW,
    MAP_QUANTILES,
    MOVE_RESAMPLE_MOVE,
    N_BINS,
    N_MAP,
    N_MAP_STATS,
    OPTS,
    OUT_MAP,
    PHASE_JUMP,
    REACH,
    STIFFNESS_ROW,
    WALL_ROW,
)
from .philox import MAP, normals2, uniforms2


@kernel(**OPTS)
def _map_value(phi, lo, hi, logit):  # type: ignore[no-untyped-def]
    """A map parameter from its transformed value: lo + (hi − lo)·σ(φ) on a bounded support, else φ."""
    if logit:
        return lo + (hi - lo) / (1.0 + math.exp(-phi))
    return phi


@kernel(**OPTS)
def _map_range(tr, wmap, prior, qlo, qhi):  # type: ignore[no-untyped-def]
    """qlo[j], qhi[j] ← the smallest and largest value of each estimated map parameter over the
    particles of trial tr. The values change only when the particles are resampled and moved, so
    this runs at the start of a block and after each resampling, not every step."""
    theta = wmap.theta
    n = theta.shape[2]
    for j in range(N_MAP):
        if not prior.estimated[j]:
            continue
        lo = np.inf
        hi = -np.inf
        for i in range(n):
            t = theta[j, tr, i]
            lo = min(lo, t)
            hi = max(hi, t)
        qlo[j] = lo
        qhi[j] = hi


@kernel(**OPTS, inline="always")
def _map_stats(tr, wmap, wbuf, sw, params, prior, hist, o_, qlo, qhi):  # type: ignore[no-untyped-def]
    """Weighted posterior of each map parameter into o_[OUT_MAP …]: per parameter MAP_STATS
    (mean, std, then the MAP_QUANTILES from a weighted histogram of N_BINS bins over [qlo, qhi],
    the range of the particles' values, linear within a bin). One pass: the moments are summed
    relative to qlo, so the variance does not cancel. wbuf (N,) holds the unnormalised weights,
    sw their sum. A parameter that is not estimated is reported as a point: its value in
    ``params`` (StepParams). Inlined (it runs every step): a call passes the bundles by value,
    ~50 ns a step, 4 % of a 150-particle step with the wall known."""
    theta = wmap.theta
    n = wbuf.shape[0]
    for j in range(N_MAP):
        base = OUT_MAP + N_MAP_STATS * j
        if not prior.estimated[j]:
            val = 0.0  # BIAS_ROW: a known bias is 0
            if j == WALL_ROW:
                val = params.wall
            elif j == STIFFNESS_ROW:
                val = params.stiffness
            elif j == DAMPING_ROW:
                val = params.damping
            o_[base] = val
            o_[base + 1] = 0.0
            for q in range(len(MAP_QUANTILES)):
                o_[base + 2 + q] = val
            continue
        lo = qlo[j]
        span = qhi[j] - lo
        scale = N_BINS / span if span > 0.0 else 0.0
        for b in range(N_BINS):
            hist[b] = 0.0
        s1 = 0.0
        s2 = 0.0
        for i in range(n):
            w = wbuf[i]
            d = theta[j, tr, i] - lo
            s1 += w * d
            s2 += w * d * d
            hist[min(int(d * scale), N_BINS - 1)] += w
        m1 = s1 / sw
        o_[base] = lo + m1
        o_[base + 1] = math.sqrt(max(s2 / sw - m1 * m1, 0.0))
        if not span > 0.0:
            for q in range(len(MAP_QUANTILES)):
                o_[base + 2 + q] = lo
            continue
        below = 0.0  # weight in the bins before b
        b = 0
        for q in range(len(MAP_QUANTILES)):
            target = MAP_QUANTILES[q] * sw
            while b < N_BINS - 1 and below + hist[b] < target:
                below += hist[b]
                b += 1
            frac = (target - below) / hist[b] if hist[b] > 0.0 else 0.5
            o_[base + 2 + q] = lo + (b + min(max(frac, 0.0), 1.0)) / scale


_ATTEMPTS = 1 << 16  # the rejection's bound (each attempt accepts with probability > 0.997)
WALK_SUB = 15 << 16  # the walls' random walk: a sub-counter of the map's purpose no map row uses
JUMP_SUB = 10 << 16  # the walls' jump at a new contact phase: another (11–14 are .wallstats')


@kernel(**OPTS, inline="always")
def _tnormal_draw(mean, std, lo, hi, key, i, sub):  # type: ignore[no-untyped-def]
    """One draw of N(mean, std²) truncated to [lo, hi] for particle i: Philox at counter
    (i, step, MAP << 24 | sub | a, 0) under ``key`` = (k0, k1, step), a the rejection's attempt."""
    k0, k1, stp = key
    a = (lo - mean) / std
    b = (hi - mean) / std
    if a < -3.0 and b > 3.0:  # mild truncation: rejection (accepts with probability > 0.997)
        value = mean
        for attempt in range(_ATTEMPTS):
            z, _ = normals2(k0, k1, i, stp, MAP, sub | attempt)
            value = mean + std * z
            if lo <= value <= hi:
                return value
        return min(max(value, lo), hi)
    u, _ = uniforms2(k0, k1, i, stp, MAP, sub)
    if a > 0.0:  # far in the upper tail: work with upper-tail probabilities, Φ(−z)
        pa = _ncdf(-a)
        pb = _ncdf(-b)
        p = pb + u * (pa - pb)
        if not p > 0.0:  # beyond Φ's range (a ≳ 37.5): the tail's limit, an exponential of rate a from lo
            return min(lo - std * math.log1p(u * math.expm1(-a * (b - a))) / a, hi)
        z = -_ndtri(p)
    else:
        pa = _ncdf(a)
        pb = _ncdf(b)
        p = pa + u * (pb - pa)
        if not p > 0.0:  # the same below (b ≲ −37.5): an exponential of rate −b down from hi
            return max(hi - std * math.log1p(u * math.expm1(b * (b - a))) / b, lo)
        z = _ndtri(p)
    return min(max(mean + std * z, lo), hi)


@kernel(**OPTS, inline="always")
def map_normal(key, i, j):  # type: ignore[no-untyped-def]
    """The map's normal of particle i and parameter j at the step of ``key`` = (k0, k1, step):
    Philox at counter (i, step, MAP << 24 | j << 16, 0). The one place the map's kernel moves
    draw (a new draw of the map takes its own j or sub-counter)."""
    k0, k1, stp = key
    z, _ = normals2(k0, k1, i, stp, MAP, j << 16)
    return z


@kernel(**OPTS)
def _soft_mass(x, a, b, s):  # type: ignore[no-untyped-def]
    """The soft-uniform prior's unnormalised mass below x (its density is 1 on the core [a, b],
    exp(−d²/2s²) at a distance d beyond an end): 2c·Φ((x − a)/s) below a, c + (x − a) on the
    core, c + (b − a) + 2c·(Φ((x − b)/s) − ½) above b, with c = s·sqrt(2π)/2 each tail's mass."""
    c = 0.5 * s * math.sqrt(2.0 * math.pi)
    if x < a:
        return 2.0 * c * _ncdf((x - a) / s)
    if x <= b:
        return c + (x - a)
    return c + (b - a) + 2.0 * c * (_ncdf((x - b) / s) - 0.5)


@kernel(**OPTS)
def _soft_inverse(m, a, b, s):  # type: ignore[no-untyped-def]
    """The x whose mass below is m (the inverse of :func:`_soft_mass`); the upper tail through its
    survival mass, so that a value far above b keeps its precision."""
    c = 0.5 * s * math.sqrt(2.0 * math.pi)
    if m < c:
        return a + s * _ndtri(max(m, 1e-300) / (2.0 * c))
    if m <= c + (b - a):
        return a + (m - c)
    above = 2.0 * c + (b - a) - m  # the mass above x
    return b - s * _ndtri(min(max(above, 1e-300) / (2.0 * c), 0.5))


@kernel(**OPTS)
def _soft_draw(lower, a, b, s, key, i, sub):  # type: ignore[no-untyped-def]
    """One draw of the soft-uniform prior (core [a, b], normal tails of std s) truncated to
    [lower, ∞) for particle i: in the upper tail alone a truncated normal, else by its inverse
    distribution (Philox at counter (i, step, MAP << 24 | sub, 0))."""
    if lower >= b:
        return _tnormal_draw(b, s, lower, np.inf, key, i, sub)
    k0, k1, stp = key
    u, _ = uniforms2(k0, k1, i, stp, MAP, sub)
    m_lo = _soft_mass(lower, a, b, s) if lower > -np.inf else 0.0
    total = 0.5 * s * math.sqrt(2.0 * math.pi) * 2.0 + (b - a)
    return max(_soft_inverse(m_lo + u * (total - m_lo), a, b, s), lower)


@kernel(**OPTS)
def soft_prior_values(us, a, b, s):  # type: ignore[no-untyped-def]
    """The soft-uniform prior's quantiles at the uniforms ``us`` (the initial draw of the map)."""
    total = s * math.sqrt(2.0 * math.pi) + (b - a)
    out = np.empty(us.shape[0])
    for i in range(us.shape[0]):
        out[i] = _soft_inverse(us[i] * total, a, b, s)
    return out


@kernel(**OPTS)
def _prior_draw(j, lower, prior, key, i):  # type: ignore[no-untyped-def]
    """One draw of map parameter j of particle i from its prior truncated to [max(lo, lower), hi].
    ``key`` = (k0, k1, step): the draws are Philox at counter (i, step, MAP << 24 | j << 16 | a, 0),
    a the rejection's attempt."""
    return _prior_draw_at(j, lower, prior, key, i, j << 16)


@kernel(**OPTS)
def _prior_draw_at(j, lower, prior, key, i, sub):  # type: ignore[no-untyped-def]
    """:func:`_prior_draw` at the sub-counter ``sub`` (a draw of another purpose of the map's)."""
    lo = max(prior.lo[j], lower)
    hi = prior.hi[j]
    if prior.uniform[j]:
        k0, k1, stp = key
        u, _ = uniforms2(k0, k1, i, stp, MAP, sub)
        return lo + (hi - lo) * u
    if prior.core_hi[j] > prior.core_lo[j]:
        return _soft_draw(lo, prior.core_lo[j], prior.core_hi[j], prior.std[j], key, i, sub)
    return _tnormal_draw(prior.mean[j], prior.std[j], lo, hi, key, i, sub)


@kernel(**OPTS, inline="always")
def _store_value(phi, j, tr, i, value, lo, hi, logit):  # type: ignore[no-untyped-def]
    """Store a new value of map parameter j of particle i (drawn in θ's own units) in its
    transformed row phi[j]: logit((θ − lo)/(hi − lo)), clipped inside a bounded support, else θ.
    Returns the value θ that transformed value stands for (the clipped one on a bounded support)."""
    if logit:
        f = min(max((value - lo) / (hi - lo), 1e-12), 1.0 - 1e-12)
        phi[j, tr, i] = math.log(f) - math.log1p(-f)
        return _map_value(phi[j, tr, i], lo, hi, True)
    phi[j, tr, i] = value
    return value


@kernel(**OPTS, inline="always")
def _follow_wall(tr, i, ps, value, old, params, compliant):  # type: ignore[no-untyped-def]
    """Particle i's wall moves from ``old`` to ``value``: a particle in contact moves with its wall
    (it keeps its gap: rigid, x = x_w), a compliant free one's stored penetration is recomputed for
    its new wall (see :func:`_map_move`). The caller then stores the wall in theta."""
    if ps.contact[tr, i]:
        ps.x[tr, i] += value - old
    elif compliant:
        ps.penetration_prev[tr, i] = max(0.0, ps.x[tr, i] - params.dt * ps.v[tr, i] - value)


@kernel(**OPTS)
def _map_walk(tr, wmap, ps, key, params, prior, compliant, qlo, qhi, zbuf):  # type: ignore[no-untyped-def]
    """A moving map: every particle's wall takes one step of its random walk, x_w ← x_w + σ·z,
    z ~ N(0, 1) (Philox at counter (i, step, MAP << 24 | WALK_SUB, 0) under ``key`` = (k0, k1,
    step); σ = prior.walk_std per step), before the step moves the
    particles. As in :func:`_map_move`, a particle in contact moves with its wall and a compliant
    one's stored penetration is recomputed; a wall on a bounded support stays inside it.
    qlo, qhi ← the walls' new range. Called only when the wall walks: a static map draws
    nothing more than it always drew. zbuf (any length ≥ 1): scratch for a block's normals, drawn
    before the block's walls move so that the draws vectorise (the same values as drawn one by one)."""
    theta = wmap.theta
    phi = wmap.phi
    j = WALL_ROW
    lo = prior.lo[j]
    hi = prior.hi[j]
    logit = prior.logit[j]
    sd = prior.walk_std
    vlo = np.inf
    vhi = -np.inf
    k0, k1, stp = key
    n = ps.x.shape[1]
    nz = zbuf.shape[0]
    for b0 in range(0, n, nz):
        b1 = min(n, b0 + nz)
        for k in range(b1 - b0):  # the block's normals first, in a loop that vectorises
            z, _ = normals2(k0, k1, b0 + k, stp, MAP, WALK_SUB)
            zbuf[k] = z
        for i in range(b0, b1):
            old = theta[j, tr, i]
            value = _store_value(phi, j, tr, i, old + sd * zbuf[i - b0], lo, hi, logit)
            _follow_wall(tr, i, ps, value, old, params, compliant)
            theta[j, tr, i] = value
            vlo = min(vlo, value)
            vhi = max(vhi, value)
    qlo[j] = vlo
    qhi[j] = vhi


@kernel(**OPTS)
def _phase_draw(reach, anchor, prior, key, i, sub):  # type: ignore[no-untyped-def]
    """The wall of particle i that jumped at a new contact phase, drawn from its exact conditional
    given its path since the jump (it has not touched a wall up to its reach): the jump
    N(anchor, jump_std²) (PHASE_JUMP, with an anchor), else the wall's prior, truncated to
    [reach, ∞) and to the prior's support. Philox at counter (i, step, MAP << 24 | sub | a, 0)."""
    j = WALL_ROW
    if prior.phase == PHASE_JUMP and anchor == anchor:
        return _tnormal_draw(anchor, prior.jump_std, max(prior.lo[j], reach), prior.hi[j], key, i, sub)
    return _prior_draw_at(j, reach, prior, key, i, sub)


@kernel(**OPTS)
def _map_phase(tr, wmap, ps, key, params, prior, compliant, qlo, qhi):  # type: ignore[no-untyped-def]
    """A wall re-estimated at each new contact phase (``prior.phase``), before the step moves the
    particles: a particle that has touched its wall (reach +inf), is free now, at least
    ``prior.jump_clear`` short of its wall, and moves towards it again (v > 0: the top of its hop)
    takes a jump of its wall, drawn truncated to [x, ∞) (its wall lies beyond it) by
    :func:`_phase_draw` with the wall it carried as the jump's anchor (Philox at counter
    (i, step, MAP << 24 | JUMP_SUB | a, 0) under ``key`` = (k0, k1, step)). Its reach restarts at
    its position, so until it touches again the resample–move step redraws its wall from the same
    conditional truncated to its reach (:func:`_map_move`). A particle that never touched keeps
    its prior. A free particle does not move with its wall; a compliant one's stored
    penetration is recomputed. qlo, qhi ← the walls' new range. Called only with ``prior.phase``."""
    theta = wmap.theta
    phi = wmap.phi
    j = WALL_ROW
    vlo = np.inf
    vhi = -np.inf
    for i in range(ps.x.shape[1]):
        old = theta[j, tr, i]
        clear = old - ps.x[tr, i] >= prior.jump_clear
        if theta[REACH, tr, i] == np.inf and not ps.contact[tr, i] and ps.v[tr, i] > 0.0 and clear:
            xi = ps.x[tr, i]
            anchor = old if prior.phase == PHASE_JUMP else np.nan
            value = _phase_draw(xi, anchor, prior, key, i, JUMP_SUB)
            value = _store_value(phi, j, tr, i, value, prior.lo[j], prior.hi[j], prior.logit[j])
            _follow_wall(tr, i, ps, value, old, params, compliant)
            theta[j, tr, i] = value
            theta[ANCHOR, tr, i] = anchor
            theta[REACH, tr, i] = xi
        vlo = min(vlo, theta[j, tr, i])
        vhi = max(vhi, theta[j, tr, i])
    qlo[j] = vlo
    qhi[j] = vhi


@kernel(**OPTS)
def _map_moments(tr, wmap, wbuf, prior, mstat):  # type: ignore[no-untyped-def]
    """Weighted mean and std of each estimated transformed parameter → mstat (N_MAP, 2), over the
    particles the Liu–West kernel will move: all of them, or (resample–move) those that have
    touched their wall (but a parameter every step informs, ``prior.contact_only`` false: the F/T
    bias, over all of them: see :func:`_map_move`). One pass, the sums taken relative to the first particle's value so that
    the variance does not cancel. A parameter with no such particle gets std 0."""
    theta = wmap.theta
    phi = wmap.phi
    n = wbuf.shape[0]
    only_touched = prior.move == MOVE_RESAMPLE_MOVE
    for j in range(N_MAP):
        if not prior.estimated[j]:
            continue
        ref = phi[j, tr, 0]
        sw = 0.0
        s1 = 0.0
        s2 = 0.0
        for i in range(n):
            w = 0.0 if only_touched and prior.contact_only[j] and theta[REACH, tr, i] < np.inf else wbuf[i]
            d = phi[j, tr, i] - ref
            sw += w
            s1 += w * d
            s2 += w * d * d
        if not sw > 0.0:
            mstat[j, 0] = 0.0
            mstat[j, 1] = 0.0
            continue
        m1 = s1 / sw
        mstat[j, 0] = ref + m1
        mstat[j, 1] = math.sqrt(max(s2 / sw - m1 * m1, 0.0))


@kernel(**OPTS)
def _map_move(tr, wmap, ps, key, params, prior, mstat, compliant, qlo, qhi, zbuf):  # type: ignore[no-untyped-def]
    """Move every estimated map parameter after resampling, so that copies become diverse again.
    ``key`` = (k0, k1, step): particle i's draws for parameter j are Philox at counter
    (i, step, MAP << 24 | j << 16 | attempt, 0) (:func:`map_normal`, :func:`_prior_draw`).

    Resample–move (Gilks & Berzuini 2001): a particle that has not touched its wall gets a fresh
    draw from its exact conditional, the prior truncated to [reach, ∞) for the wall and the prior
    for K and C (which its path does not depend on): a Gibbs move on a sufficient statistic of
    its path (Storvik 2002, Fearnhead 2002), which leaves the posterior invariant. Once it has
    touched, its path pins its wall and that conditional is a point; it then takes the Liu–West
    kernel move, as every particle does with ``MOVE_LIU_WEST``. A parameter that every step
    informs (``prior.contact_only`` false: the F/T bias) always takes the Liu–West move: every
    step's reading depends on it, touched or not, so the prior is no particle's conditional:

    Liu–West (Liu & West 2001): φ ← a·φ + (1 − a)·φ̄ + h·s·z, z ~ N(0, 1), with φ̄, s the
    weighted mean and std before resampling (mstat). The shrinkage keeps the cloud's mean and
    variance, so the jitter that restores diversity does not inflate the posterior.

    A particle in contact keeps its gap to its wall: its position moves with the wall. While it
    touches, its position is set by its wall (rigid: x = x_w); moving the wall alone would put it
    inside the wall or off it, and the rigid step throws a penetrating particle back with
    v = −Δ/h, so only walls moved away from the palm would survive and the map would drift. A free
    particle keeps its position; a compliant one's stored penetration is recomputed for its new wall.

    qlo, qhi ← the range of the new values (as :func:`_map_range`). zbuf (any length ≥ 1):
    scratch for the normals of a block of particles that all take the Liu–West move, drawn before
    the block moves so that the draws vectorise (the same values as drawn one by one: drawn in
    the loop that moves them, they cost ~35 ns a particle at 1e4, most of a resampling's cost)."""
    theta = wmap.theta
    phi = wmap.phi
    n = ps.x.shape[1]
    nz = zbuf.shape[0]
    a = prior.shrinkage
    hs = prior.kernel_scale
    gibbs = prior.move == MOVE_RESAMPLE_MOVE
    for j in range(N_MAP):
        if not prior.estimated[j]:
            continue
        vlo = np.inf
        vhi = -np.inf
        centre = (1.0 - a) * mstat[j, 0]
        spread = hs * mstat[j, 1]
        lo = prior.lo[j]
        hi = prior.hi[j]
        logit = prior.logit[j]
        mixed = gibbs and prior.contact_only[j]  # an untouched particle draws from its conditional
        for b0 in range(0, n, nz):
            b1 = min(n, b0 + nz)
            fresh = False  # some particle of the block has not touched its wall
            if mixed:
                for i in range(b0, b1):
                    fresh |= theta[REACH, tr, i] < np.inf
            if fresh:  # particle by particle, each taking the move its reach says
                for i in range(b0, b1):
                    reach = theta[REACH, tr, i]
                    if reach < np.inf:
                        if j == WALL_ROW and prior.phase:  # the jumped wall's conditional, or its prior
                            value = _phase_draw(reach, theta[ANCHOR, tr, i], prior, key, i, j << 16)
                        else:
                            value = _prior_draw(j, reach if j == WALL_ROW else -np.inf, prior, key, i)
                        value = _store_value(phi, j, tr, i, value, lo, hi, logit)
                    else:
                        f = a * phi[j, tr, i] + centre + spread * map_normal(key, i, j)
                        phi[j, tr, i] = f
                        value = _map_value(f, lo, hi, logit)
                    if j == WALL_ROW:
                        _follow_wall(tr, i, ps, value, theta[WALL_ROW, tr, i], params, compliant)
                    theta[j, tr, i] = value
                    vlo = min(vlo, value)
                    vhi = max(vhi, value)
                continue
            for k in range(b1 - b0):  # every particle of the block takes the Liu–West move: its
                zbuf[k] = map_normal(key, b0 + k, j)  # normals first, in a loop that vectorises
            for i in range(b0, b1):
                f = a * phi[j, tr, i] + centre + spread * zbuf[i - b0]
                phi[j, tr, i] = f
                value = _map_value(f, lo, hi, logit)
                if j == WALL_ROW:
                    _follow_wall(tr, i, ps, value, theta[WALL_ROW, tr, i], params, compliant)
                theta[j, tr, i] = value
                vlo = min(vlo, value)
                vhi = max(vhi, value)
        qlo[j] = vlo
        qhi[j] = vhi
