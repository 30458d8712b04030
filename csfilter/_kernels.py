"""Compiled inner loops: the particle-filter step over a block of steps and a batch of trials.

This is the only implementation of the filter step. It calls the same elementwise dynamics
formulas as :mod:`csfilter.dynamics` (compiled here with numba) and the same resampling core
as :mod:`csfilter.resampling`. Random numbers are drawn by numpy ``Generator`` objects outside
(one stream per trial and purpose) and passed in, so results do not depend on how the steps
are split into blocks or the trials into batches.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from . import dynamics
from .resampling import _counts

_rigid_force = njit(cache=True)(dynamics._rigid_force)
_compliant_force = njit(cache=True)(dynamics._compliant_force)
_integrate = njit(cache=True)(dynamics._integrate)
_in_contact = njit(cache=True)(dynamics._in_contact)

# Layout of the float parameter vector ``cfg``.
H, M, WALL, K, C, SIG_IN, SIG_X, SIG_V, SIG_W, SIG_O, PROJ_W, EPS, ESS_FRAC = range(13)
N_CFG = 13

# Per-step outputs, last axis of ``out``.
OUT_FIELDS: tuple[str, ...] = (
    "mean_x",  # weighted posterior mean position, m
    "mean_v",  # weighted posterior mean velocity, m/s
    "mean_u",  # weighted mean applied force used by the particles, N
    "std_x",  # weighted posterior std of position, m
    "confidence",  # sum of the weights of the particles in contact
    "ess",  # effective sample size before resampling
    "resampled",  # 1 if the step resampled
    "reset",  # 1 if every weight was non-finite and the weights were reset to uniform
    "lost",  # 1 if every particle's likelihood would underflow a float64 (> ~37 sigma off)
    "unique",  # distinct particles after the step (distinct ancestors at the last resampling)
)
N_OUT = len(OUT_FIELDS)
SNAP_FIELDS: tuple[str, ...] = ("x", "v", "weight", "contact")

# log of the smallest normal float64: a likelihood below exp(this) underflows in linear space.
_UNDERFLOW = -708.0


@njit(cache=True)
def _pjpf_distance(x: float, lam: float, compliant: bool, h: float, m: float, wall: float, k: float) -> float:
    """Distance of (gap, λ·h²/m) to the complementarity set {gap ≥ 0, λ ≥ 0, gap·λ = 0}, m.

    For the compliant model the gap is measured from the penetration the spring explains
    (λ/K), so a particle resting on the compliant wall is at distance 0.
    """
    gap = wall - x
    if compliant:
        gap += lam / k
    if gap < 0.0:
        return -gap
    return min(gap, lam * h * h / m)


@njit(cache=True)
def _trial_block(tr, x, v, u, dp, logw, contact, unique, reading, obs, noise, unif, cfg,
                 compliant, input_noise, state_noise, projection, force_state, scheme,
                 out, snap, counts, buf, wbuf):  # type: ignore[no-untyped-def]
    h = cfg[H]
    m = cfg[M]
    wall = cfg[WALL]
    n = x.shape[1]
    n_steps = reading.shape[1]
    do_snap = snap.shape[0] > 0
    log_n = math.log(n)
    for s in range(n_steps):
        r = reading[tr, s]
        o = obs[tr, s]
        has_obs = o == o  # NaN means no position observation this step
        top = -np.inf
        best_inc = -np.inf
        for i in range(n):
            ui = r
            if input_noise:
                ui = r + cfg[SIG_IN] * noise[tr, s, i, 0]
            if force_state:
                ui = u[tr, i] + cfg[SIG_W] * noise[tr, s, i, 0]
                u[tr, i] = ui
            xi = x[tr, i]
            vi = v[tr, i]
            if compliant:
                lam, d = _compliant_force(xi, dp[tr, i], cfg[K], cfg[C], h, wall)
            else:
                lam = _rigid_force(xi, vi, ui, h, m, wall)
                d = 0.0
            xn, vn = _integrate(xi, vi, ui, lam, h, m)
            if state_noise:
                xn += cfg[SIG_X] * noise[tr, s, i, 0]
                vn += cfg[SIG_V] * noise[tr, s, i, 1]
                # keep δ_prev consistent with the moved state: x_prev = x − h·v
                d = max(0.0, xn - h * vn - wall)
            if compliant:
                dp[tr, i] = d
            x[tr, i] = xn
            v[tr, i] = vn
            contact[tr, i] = _in_contact(xn, lam, wall, cfg[EPS])
            inc = 0.0
            if has_obs:
                z = (o - xn) / cfg[SIG_O]
                inc -= 0.5 * z * z
            if force_state:
                z = (r - ui) / cfg[SIG_IN]
                inc -= 0.5 * z * z
            if projection:
                z = _pjpf_distance(xn, lam, compliant, h, m, wall, cfg[K]) / cfg[PROJ_W]
                inc -= 0.5 * z * z
            if inc > best_inc:
                best_inc = inc
            lw = logw[tr, i] + inc
            if lw != lw:
                lw = -np.inf  # a NaN particle is dead
            logw[tr, i] = lw
            if lw > top:
                top = lw
        reset = 0.0
        if not (top > -np.inf and top < np.inf):
            # Every weight vanished (all -inf or NaN): keep the particles, restart uniform weights.
            for i in range(n):
                logw[tr, i] = 0.0
            top = 0.0
            reset = 1.0
        sw = 0.0
        sw2 = 0.0
        sx = 0.0
        sv = 0.0
        su = 0.0
        sc = 0.0
        for i in range(n):
            w = math.exp(logw[tr, i] - top)
            wbuf[i] = w
            sw += w
            sw2 += w * w
            sx += w * x[tr, i]
            sv += w * v[tr, i]
            su += w * (u[tr, i] if force_state else r)
            if contact[tr, i]:
                sc += w
        mean_x = sx / sw
        sxx = 0.0
        lsw = math.log(sw)
        for i in range(n):
            dx = x[tr, i] - mean_x
            sxx += wbuf[i] * dx * dx
            wbuf[i] /= sw
            logw[tr, i] -= top + lsw
        ess = sw * sw / sw2
        o_ = out[tr, s]
        o_[0] = mean_x
        o_[1] = sv / sw
        o_[2] = su / sw
        o_[3] = math.sqrt(sxx / sw)
        o_[4] = sc / sw
        o_[5] = ess
        o_[7] = reset
        o_[8] = 1.0 if best_inc < _UNDERFLOW else 0.0
        if do_snap:
            for i in range(n):
                snap[tr, s, i, 0] = x[tr, i]
                snap[tr, s, i, 1] = v[tr, i]
                snap[tr, s, i, 2] = wbuf[i]
                snap[tr, s, i, 3] = 1.0 if contact[tr, i] else 0.0
        if ess < cfg[ESS_FRAC] * n:
            _counts(wbuf, unif[tr, s], scheme, counts, buf)
            # In place: a survivor keeps its slot; extra copies fill the slots of dead particles.
            j = 0
            distinct = 0
            for i in range(n):
                if counts[i] > 0:
                    distinct += 1
            for i in range(n):
                if counts[i] == 0:
                    while counts[j] <= 1:
                        j += 1
                    counts[j] -= 1
                    x[tr, i] = x[tr, j]
                    v[tr, i] = v[tr, j]
                    u[tr, i] = u[tr, j]
                    dp[tr, i] = dp[tr, j]
                    contact[tr, i] = contact[tr, j]
            for i in range(n):
                logw[tr, i] = -log_n
            unique[tr] = distinct
            o_[6] = 1.0
        else:
            o_[6] = 0.0
        o_[9] = unique[tr]


@njit(cache=True)
def pf_block(x, v, u, dp, logw, contact, unique, reading, obs, noise, unif, cfg,
             compliant, input_noise, state_noise, projection, force_state, scheme,
             out, snap):  # type: ignore[no-untyped-def]
    """Advance every trial by ``reading.shape[1]`` steps, serially.

    Shapes: x, v, u, dp, logw, contact (T, N); unique (T,); reading, obs (T, S);
    noise (T, S, N, k); unif (T, S, n_unif); out (T, S, N_OUT); snap (T, S, N, 4) or (0, 0, 0, 0).
    State arrays are updated in place.
    """
    n = x.shape[1]
    counts = np.empty(n, np.int64)
    buf = np.empty(n)
    wbuf = np.empty(n)
    for tr in range(x.shape[0]):
        _trial_block(tr, x, v, u, dp, logw, contact, unique, reading, obs, noise, unif, cfg,
                     compliant, input_noise, state_noise, projection, force_state, scheme,
                     out, snap, counts, buf, wbuf)


@njit(cache=True, parallel=True)
def pf_block_parallel(x, v, u, dp, logw, contact, unique, reading, obs, noise, unif, cfg,
                      compliant, input_noise, state_noise, projection, force_state, scheme,
                      out, snap):  # type: ignore[no-untyped-def]
    """:func:`pf_block` with the trials spread over threads (identical results)."""
    n = x.shape[1]
    for tr in prange(x.shape[0]):
        counts = np.empty(n, np.int64)
        buf = np.empty(n)
        wbuf = np.empty(n)
        _trial_block(tr, x, v, u, dp, logw, contact, unique, reading, obs, noise, unif, cfg,
                     compliant, input_noise, state_noise, projection, force_state, scheme,
                     out, snap, counts, buf, wbuf)
