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

The move across cells (fixed-lag). The cells of a contact at each step of a window of SPAN steps
about the first contact k0 are known from the particle's noise alone: its free path there (the
positions before k0 it took, those after k0 it would have taken with the inputs it drew while
pinned) and its reach. Once every one of them would have the particle pinned by now (v = 0
whichever), the conditional on their union is a mixture: on the cell of a contact at step c, the
prior × the Gaussian of the observations from c on × those before c as observations of the free
path. The move draws a cell by its mass, then the wall within it, and rebuilds the particle's path
from it (its contact step, its statistics; its position moves with the wall). The window is an
auxiliary variable drawn at the contact from its conditional given the wall, uniformly among the
SPAN windows that hold the contact's cell (so 2·LAG steps are kept either side of k0); given it,
the draw is a Gibbs step of (wall, window) and exact. This removes the cell's cut-off from the
posterior once the particles have come to share one contact step; before, and for a soft-uniform
prior, the draw stays within the cell.

A particle whose path leaves this form (touched by the tolerance ε with λ = 0, bounced off the
wall, or pushed away on the step after contact, u < 0) is marked ``DIRTY`` and keeps the Liu–West
move; so is one in contact at the start. The statistics are kept only where the form holds for
every particle: the rigid model, no state noise or projection, a static wall, the applied-force
sensor model (:func:`csfilter.filters.tracks_wall_stats`); elsewhere the array is empty and
nothing here runs.

Each step the move (:func:`csfilter._kernels.step._move`, its ``stats`` loop) writes every
particle's free prediction and input as it computes them; then two passes, each a
loop over one trial's particles, from :mod:`.drivers`: :func:`stats_after` (after the move: the
cell, n and S) and :func:`stats_move` (after a resampling's map move: the Gibbs draw), over
blocks on numba's threads in a large trial that runs on both cores (:mod:`.wallthreads`). The copies
of a resampling carry the rows (:func:`csfilter._kernels.drivers._copy_survivors`).
"""

from __future__ import annotations

import math

import numpy as np

from ..kernel_cache import kernel
from .fastmath import _ncdf
from .layout import N_BINS, OPTS, REACH, WALL_ROW
from .philox import MAP, uniforms2
from .wallmap import JUMP_SUB, WALK_SUB, _map_range, _map_value, _tnormal_draw

# The steps kept about the first contact k0: the 2·LAG before it, k0 (slot CONTACT) and the 2·LAG
# after it, each a slot: the free path's position there (XF), the observation (OB, NaN: none), the
# reach before it (RC: the cell of a contact there is (RC + ε, XF)) and the input (UU). Filled as the
# particle goes (before its contact the last 2·LAG steps, a ring: step s at slot s mod 2·LAG, put in
# order at the contact, so a free step writes one slot). The window of the move is SPAN of
# them, from slot ST_OFF, drawn uniformly at the contact among the windows that hold it.
LAG = 2
SPAN = 2 * LAG + 1
CONTACT = 2 * LAG
SLOTS = 4 * LAG + 1
# Rows of MapState.stats (N_STATS, T, N): per particle, then the slots' rows.
(
    ST_STATE,
    ST_LO,
    ST_HI,
    ST_N,
    ST_SUM,
    ST_TRIG,
    ST_XPREV,
    ST_U,
    ST_WALL,
    ST_VPREV,
    ST_VF,
    ST_AGE,
    ST_CUR,
    ST_WOK,
    ST_OFF,
) = range(15)
ST_XF = 15
ST_OB = ST_XF + SLOTS
ST_RC = ST_OB + SLOTS
ST_UU = ST_RC + SLOTS
N_STATS = ST_UU + SLOTS
if SPAN > N_BINS:  # the cells' log masses use the map's histogram scratch (MapScratch.hist)
    raise ValueError("the window's slots do not fit the map's scratch")
# ST_AGE: the steps since the contact, up to AGE_FULL (then every slot is filled and known pinned)
AGE_FULL = CONTACT + 2
# ST_STATE: not touched yet; touched on this step (pinned, v_k set by the wall); pinned since;
# left the form (the Liu–West move)
FREE, JUST_PINNED, PINNED, DIRTY = 0.0, 1.0, 2.0, 3.0
# The Gibbs move's Philox sub-counters under the map's purpose (rows use j << 16, the walk 15 << 16,
# the per-phase jump 10 << 16).
DRAW_SUB = 14 << 16
ACCEPT_SUB = 13 << 16
CELL_SUB = 12 << 16
ANCHOR_SUB = 11 << 16
if len({DRAW_SUB, ACCEPT_SUB, CELL_SUB, ANCHOR_SUB, WALK_SUB, JUMP_SUB}) != 6:  # one stream, one use
    raise ValueError("two of the map's Philox sub-counters are the same")


@kernel(**OPTS, inline="always")
def stats_copy(st, tr, i, j):  # type: ignore[no-untyped-def]
    """Particle i of trial tr ← a copy of particle j's statistics (a resampling's copy): the rows
    that j's state reads before it writes them. A DIRTY particle's state only (nothing else is
    read); a free one's state, reach, free prediction, input, previous state and the ring of
    its last steps (the rest is written at its contact); a touched one's every row."""
    state = st[ST_STATE, tr, j]
    if state == DIRTY:
        st[ST_STATE, tr, i] = state
    elif state == FREE:
        for k in (ST_STATE, ST_LO, ST_TRIG, ST_XPREV, ST_U, ST_VPREV):
            st[k, tr, i] = st[k, tr, j]
        for row in (ST_XF, ST_OB, ST_RC, ST_UU):
            for d in range(CONTACT):
                st[row + d, tr, i] = st[row + d, tr, j]
    else:
        for k in range(N_STATS):
            st[k, tr, i] = st[k, tr, j]


@kernel(**OPTS, inline="always")
def _slot(st, tr, i, d, xf, ob, rc, uu):  # type: ignore[no-untyped-def]
    st[ST_XF + d, tr, i] = xf
    st[ST_OB + d, tr, i] = ob
    st[ST_RC + d, tr, i] = rc
    st[ST_UU + d, tr, i] = uu


@kernel(**OPTS, inline="always")
def _reverse(st, tr, i, a, b):  # type: ignore[no-untyped-def]
    """Slots a … b − 1 of particle i reversed, in each of the rows XF, OB, RC, UU."""
    for row in (ST_XF, ST_OB, ST_RC, ST_UU):
        lo = row + a
        hi = row + b - 1
        while lo < hi:
            t = st[lo, tr, i]
            st[lo, tr, i] = st[hi, tr, i]
            st[hi, tr, i] = t
            lo += 1
            hi -= 1


@kernel(**OPTS)
def _unroll(st, tr, i, q):  # type: ignore[no-untyped-def]
    """The ring of slots 0 … CONTACT − 1 whose oldest step is at slot q, rotated so that it is at
    slot 0 (the steps in order; three reversals, in place)."""
    _reverse(st, tr, i, 0, q)
    _reverse(st, tr, i, q, CONTACT)
    _reverse(st, tr, i, 0, CONTACT)


@kernel(**OPTS, inline="always")
def _pinned_full(state, age):  # type: ignore[no-untyped-def]
    """Pinned for AGE_FULL steps or more (a particle's ST_STATE and ST_AGE): every slot filled,
    the particle known pinned; :func:`_pinned_after` does its statistics. Bitwise: no branch."""
    return (state == PINNED) & (not age < AGE_FULL)


@kernel(**OPTS)
def _pinned_after(state, age, trig, swall, sn, ssum, wall, x, o, has_obs):  # type: ignore[no-untyped-def]
    """:func:`stats_after` for the particles pinned for AGE_FULL steps or more (most of them, once
    the particles touch), in a loop without a branch so that it vectorises: one the wall still
    pushes holds its wall and adds its observation, any other leaves the form (DIRTY); the same
    operations as :func:`stats_after`'s, each row written back whole (a particle's own value where
    nothing changes). The rows of one trial (ST_STATE, ST_AGE, ST_TRIG, ST_WALL, ST_N, ST_SUM,
    the walls, the positions) are passed as arrays: a call of its own, so that LLVM vectorises it
    (inlined, with the rows taken from the 3-d array inside, it did not: 2.2 → 0.55 ns/particle
    at 1e4). Returns how many particles :func:`stats_after` has left to do (neither so pinned nor
    DIRTY)."""
    rest = 0
    for i in range(np.uint64(state.shape[0])):
        s = state[i]
        full = _pinned_full(s, age[i])
        w = wall[i]
        pushed = trig[i] > w
        done = full & pushed
        rest += not (full | (s == DIRTY))
        state[i] = DIRTY if full & (not pushed) else s
        swall[i] = w if done else swall[i]
        add = done & has_obs
        sn[i] = sn[i] + 1.0 if add else sn[i]
        ssum[i] = ssum[i] + (o - (x[i] - w)) if add else ssum[i]
    return rest


@kernel(**OPTS)
def stats_after(tr, lo, hi, o, k0, k1, stp, params, ps, wmap):  # type: ignore[no-untyped-def]
    """Particles lo … hi−1 of trial tr after step ``stp`` (observation ``o``, NaN: none; the free prediction and input in ST_TRIG,
    ST_U, written by the move: :func:`csfilter._kernels.step._move`'s ``stats``): a free
    particle's cell keeps its reach, its step goes to slot stp mod 2·LAG (the last 2·LAG steps, a
    ring, put in order at the contact) and its state to ST_XPREV, ST_VPREV (the next step's
    previous state: set at the start by :meth:`csfilter.filters.ParticleFilter.initialize`); one
    that touched with the wall pushing starts
    its statistics (slot CONTACT) and draws its window (Philox under the trial's key (k0, k1)); a
    pinned one adds its observation (and fills the slots after k0, the free path continued with
    its inputs); any other leaves the form (DIRTY). Each particle reads and writes only its own
    rows, so ranges may run side by side (:func:`csfilter._kernels.wallthreads.wall_stats_after`)."""
    st = wmap.stats
    theta = wmap.theta
    has_obs = o == o
    h = params.dt
    hm = h / params.mass
    h2m = h * hm
    ring = stp % CONTACT  # a free step's slot: the slots before the contact are a ring
    rest = _pinned_after(
        st[ST_STATE, tr, lo:hi],
        st[ST_AGE, tr, lo:hi],
        st[ST_TRIG, tr, lo:hi],
        st[ST_WALL, tr, lo:hi],
        st[ST_N, tr, lo:hi],
        st[ST_SUM, tr, lo:hi],
        theta[WALL_ROW, tr, lo:hi],
        ps.x[tr, lo:hi],
        o,
        has_obs,
    )
    if rest == 0:
        return  # nothing left: every particle pinned for AGE_FULL steps or DIRTY
    for i in range(lo, hi):
        state = st[ST_STATE, tr, i]
        if state == DIRTY:
            continue
        if _pinned_full(state, st[ST_AGE, tr, i]):
            continue  # done by _pinned_after
        if state == FREE and theta[REACH, tr, i] < np.inf:  # not touched yet
            _slot(st, tr, i, ring, st[ST_TRIG, tr, i], o, st[ST_LO, tr, i], st[ST_U, tr, i])
            st[ST_LO, tr, i] = theta[REACH, tr, i]
            # the state the next step starts from (nothing moves a free particle in between but
            # a resampling's copy, which carries these rows too)
            st[ST_XPREV, tr, i] = ps.x[tr, i]
            st[ST_VPREV, tr, i] = ps.v[tr, i]
            continue
        w = theta[WALL_ROW, tr, i]
        pushed = st[ST_TRIG, tr, i] > w  # λ > 0: the wall set the position
        if state == FREE:
            if not pushed:
                st[ST_STATE, tr, i] = DIRTY
                continue
            if ring != 0:  # the steps before the contact in order, oldest first (slots 0 … CONTACT − 1)
                _unroll(st, tr, i, ring)
            st[ST_STATE, tr, i] = JUST_PINNED
            st[ST_HI, tr, i] = st[ST_TRIG, tr, i]
            st[ST_N, tr, i] = 0.0
            st[ST_SUM, tr, i] = 0.0
            _slot(st, tr, i, CONTACT, st[ST_TRIG, tr, i], o, st[ST_LO, tr, i], st[ST_U, tr, i])
            st[ST_VF, tr, i] = st[ST_VPREV, tr, i] + hm * st[ST_U, tr, i]
            st[ST_AGE, tr, i] = 0.0
            st[ST_CUR, tr, i] = CONTACT
            st[ST_WOK, tr, i] = 1.0
            # the window: one of the SPAN that hold the contact's cell, uniformly (an auxiliary
            # variable drawn from its conditional, so the move given it is exact)
            ua, _ = uniforms2(k0, k1, i, stp, MAP, ANCHOR_SUB)
            st[ST_OFF, tr, i] = float(min(int(ua * SPAN), SPAN - 1))
        elif pushed and (state == PINNED or st[ST_U, tr, i] >= 0.0):
            # the step after contact: pushed for every wall of the cell only if u ≥ 0
            if state != PINNED:
                st[ST_STATE, tr, i] = PINNED
            # the steps since the contact, counted up to AGE_FULL (nothing reads past it: every
            # slot filled, the move across cells allowed)
            age = st[ST_AGE, tr, i]
            if age < AGE_FULL:
                age += 1.0
                st[ST_AGE, tr, i] = age
                u = st[ST_U, tr, i]
                if age <= CONTACT:  # the free path the particle would have taken past k0
                    d = CONTACT + int(age)
                    xp = st[ST_XF + d - 1, tr, i]
                    xf = xp + h * st[ST_VF, tr, i] + h2m * u
                    st[ST_VF, tr, i] += hm * u
                    _slot(st, tr, i, d, xf, o, max(st[ST_RC + d - 1, tr, i], xp), u)
                elif age == CONTACT + 1 and not u >= 0.0:
                    st[ST_WOK, tr, i] = 0.0  # pushed after a contact at the last slot only for some walls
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


# forceinline (LLVM inlines it into its callers, as step._move): a call per pinned particle passed
# the MapPrior bundle by value; stats_move on a pinned 1e4 trial 432-439 -> 356-358 ns/particle
# with _cell_log_mass and _window_draw inlined too (CPU time, main and branch alternating), same bits.
@kernel(**OPTS, forceinline=True)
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


@kernel(**OPTS, inline="always")
def _log_mass(a, b):  # type: ignore[no-untyped-def]
    """log(Φ(b) − Φ(a)), a < b, through the upper tail where a > 0 (−inf where it underflows)."""
    if a > 0.0:
        m = _ncdf(-a) - _ncdf(-b)
    else:
        m = _ncdf(b) - _ncdf(a)
    return math.log(m) if m > 0.0 else -np.inf


@kernel(**OPTS, forceinline=True)
def _cell_log_mass(tr, i, st, c, off, bad, base_n, base_s, ref, p0, m0, inv2, lo, hi, eps):  # type: ignore[no-untyped-def]
    """log of the conditional's mass on the cell of a contact at slot c of the window from slot
    ``off``: the free observations before it, the prior × the Gaussian of the observations from
    it on, integrated over the cell (sums relative to ``ref``; the terms every cell of the window
    shares left out); −inf for an empty cell or one whose walls would not all stay pushed (an
    input u < 0 after it: ``bad``, the last slot with one, is past c)."""
    a = max(st[ST_RC + c, tr, i] + eps, lo)
    b = min(st[ST_XF + c, tr, i], hi)
    if not a < b:
        return -np.inf
    if bad > c:
        return -np.inf
    n = base_n
    sm = base_s
    quad = 0.0
    for d in range(off, off + SPAN):
        ob = st[ST_OB + d, tr, i]
        if not ob == ob:
            continue
        if d < c:  # free: an observation of the free path
            z = ob - st[ST_XF + d, tr, i]
        else:  # pinned: an observation of the wall
            n += 1.0
            sm += ob - ref
            z = ob - ref
        quad += z * z
    prec = n * inv2 + p0
    if not prec > 0.0:
        return -np.inf
    mean = (sm * inv2 + p0 * m0) / prec
    sd = 1.0 / math.sqrt(prec)
    lm = -0.5 * quad * inv2 + 0.5 * prec * mean * mean - 0.5 * math.log(prec)
    return lm + _log_mass((a - ref - mean) / sd, (b - ref - mean) / sd)


@kernel(**OPTS, forceinline=True)
def _window_masses(tr, i, st, prior, sigma_o, eps, logm):  # type: ignore[no-untyped-def]
    """The cells of particle i's window (a contact at any of its steps, the free path before it:
    the particle's noise and its window fixed) by their masses (:func:`_cell_log_mass`):
    ``logm`` (scratch of SPAN values) ← each cell's mass relative to the largest. Returns their
    total (−1: every cell empty) and the observations after the window (their count and sum
    relative to the wall). Read from the statistics rows alone, so the same bits for every copy
    of a resampling's source (:func:`stats_move` computes them once per source)."""
    j = WALL_ROW
    ref = st[ST_WALL, tr, i]  # sums relative to the current wall: no cancellation
    cur = int(st[ST_CUR, tr, i])
    off = int(st[ST_OFF, tr, i])
    end = off + SPAN
    inv2 = 1.0 / (sigma_o * sigma_o)
    base_n = st[ST_N, tr, i]  # the observations after the window (every cell's)
    base_s = st[ST_SUM, tr, i] - base_n * ref
    for d in range(cur, end):
        ob = st[ST_OB + d, tr, i]
        if ob == ob:
            base_n -= 1.0
            base_s -= ob - ref
    p0 = 0.0 if prior.uniform[j] else 1.0 / (prior.std[j] * prior.std[j])
    m0 = 0.0 if prior.uniform[j] else prior.mean[j] - ref
    lo = prior.lo[j]
    hi = prior.hi[j]
    bad = -1  # the last slot after the window's first with an input u < 0 (a cell before it: −inf)
    for d in range(SLOTS - 1, off, -1):
        if not st[ST_UU + d, tr, i] >= 0.0:
            bad = d
            break
    top = -np.inf
    for c in range(off, end):
        logm[c - off] = _cell_log_mass(tr, i, st, c, off, bad, base_n, base_s, ref, p0, m0, inv2, lo, hi, eps)
        top = max(top, logm[c - off])
    if not top > -np.inf:
        return -1.0, base_n, base_s
    total = 0.0
    for c in range(off, end):
        m = math.exp(logm[c - off] - top)
        logm[c - off] = m  # the cell's mass relative to the largest
        total += m
    return total, base_n, base_s


@kernel(**OPTS, forceinline=True)
def _window_draw(tr, i, st, prior, sigma_o, eps, key, logm, total, base_n, base_s):  # type: ignore[no-untyped-def]
    """A draw of particle i's wall from its conditional on the union of its window's cells: a
    cell by its mass (``logm``, ``total``, ``base_n``, ``base_s``: :func:`_window_masses` of
    particle i's rows, or of a particle's whose rows it copies), its statistics written, then the
    wall within it (:func:`_conditional_draw`). Normal or uniform prior."""
    if total < 0.0:  # every cell empty
        return _conditional_draw(tr, i, st, prior, sigma_o, eps, key)
    ref = st[ST_WALL, tr, i]
    cur = int(st[ST_CUR, tr, i])
    off = int(st[ST_OFF, tr, i])
    end = off + SPAN
    k0, k1, stp = key
    u, _ = uniforms2(k0, k1, i, stp, MAP, CELL_SUB)
    target = u * total
    pick = cur
    acc = 0.0
    for c in range(off, end):
        m = logm[c - off]
        if m > 0.0:
            acc += m
            pick = c
            if acc >= target:
                break
    n = base_n
    sm = base_s
    for d in range(pick, end):
        ob = st[ST_OB + d, tr, i]
        if ob == ob:
            n += 1.0
            sm += ob - ref
    st[ST_CUR, tr, i] = pick
    st[ST_N, tr, i] = n
    st[ST_SUM, tr, i] = sm + n * ref
    st[ST_LO, tr, i] = st[ST_RC + pick, tr, i]
    st[ST_HI, tr, i] = st[ST_XF + pick, tr, i]
    return _conditional_draw(tr, i, st, prior, sigma_o, eps, key)


# a copy's record in stats_move: the SPAN cells' masses, their total, the count and the sum after the window
REC = SPAN + 3


@kernel(**OPTS)
def stats_move_range(tr, lo, hi, copies, k, rec, wmap, ps, key, params, prior, counts, buf):  # type: ignore[no-untyped-def]
    """One of :func:`stats_move`'s two passes over slots lo … hi−1: the sources (``copies``
    false: each pinned one's window masses, its own draw, and a record of the masses in ``rec``
    for each of its extra copies) or the dead slots (``copies``: each pinned one reads its
    record). ``k``: the rank of the first extra copy a source in the range gives, or of the
    range's first dead slot (counted over the slots before lo). Each particle reads and writes
    only its own rows and its records, so ranges may run in any order or side by side
    (:func:`csfilter._kernels.wallthreads.stats_move_parallel`): the same bits. ``buf``: scratch
    of at least SPAN values. A call of its own: what a parallel region's body may call."""
    st = wmap.stats
    theta = wmap.theta
    phi = wmap.phi
    j = WALL_ROW
    lo_j = prior.lo[j]
    hi_j = prior.hi[j]
    logit = prior.logit[j]
    soft = prior.core_hi[j] > prior.core_lo[j]
    sigma_o = params.obs_noise
    eps = params.contact_tolerance
    dead = rec.shape[0]
    for i in range(lo, hi):
        c = counts[i]
        if (c == 0) != copies or c < 0:
            continue
        r = k
        k += 1 if copies else c - 1
        state = st[ST_STATE, tr, i]
        if not (state == JUST_PINNED or state == PINNED):
            continue
        # every cell of the window pinned by now (v = 0): a move across cells
        window = state == PINNED and st[ST_AGE, tr, i] >= AGE_FULL and st[ST_WOK, tr, i] > 0.0 and not soft
        if window:
            if copies:  # its source's masses (its rows are theirs)
                for d in range(SPAN):
                    buf[d] = rec[r, d]
                total = rec[r, SPAN]
                base_n = rec[r, SPAN + 1]
                base_s = rec[r, SPAN + 2]
            else:
                total, base_n, base_s = _window_masses(tr, i, st, prior, sigma_o, eps, buf)
                for q in range(r, min(r + c - 1, dead)):
                    for d in range(SPAN):
                        rec[q, d] = buf[d]
                    rec[q, SPAN] = total
                    rec[q, SPAN + 1] = base_n
                    rec[q, SPAN + 2] = base_s
            value = _window_draw(tr, i, st, prior, sigma_o, eps, key, buf, total, base_n, base_s)
        else:
            value = _conditional_draw(tr, i, st, prior, sigma_o, eps, key)
        # here, not in an inlined function of its own: that made a pinned 1e4 trial's move
        # 320 -> 420 ns/particle (CPU time, the same bits)
        if logit:
            f = min(max((value - lo_j) / (hi_j - lo_j), 1e-12), 1.0 - 1e-12)
            phi[j, tr, i] = math.log(f) - math.log1p(-f)
            value = _map_value(phi[j, tr, i], lo_j, hi_j, True)
        else:
            phi[j, tr, i] = value
        ps.x[tr, i] += value - theta[j, tr, i]
        if state == JUST_PINNED:
            ps.v[tr, i] = (value - st[ST_XPREV, tr, i]) / params.dt
        theta[j, tr, i] = value
        st[ST_WALL, tr, i] = value


@kernel(**OPTS, _nrt=True)  # it allocates its copies' records
def stats_move(tr, wmap, ps, key, params, prior, counts, qlo, qhi, buf):  # type: ignore[no-untyped-def]
    """After a resampling's map move (``key`` = (k0, k1, step)): every pinned particle's wall ←
    a draw from its exact conditional, its state moved with it (x by the shift from the wall it
    holds, v on its contact step from its previous position); the map's ranges qlo, qhi again.
    ``buf``: scratch of at least SPAN values (the cells' masses).

    ``counts``: the copy counts the resampling has just applied (a survivor keeps its slot, the
    k-th dead slot holds the k-th extra copy in source order: :func:`csfilter._kernels.drivers.
    _copy_range`; all ones: no copies). The copies of a source carry its statistics rows, so what
    the draw computes from them before its own random numbers (the window's cell masses, most of
    its cost) is the same for each: it is computed once per source, and each copy then draws its
    cell and wall with its own counters. Every particle gets the same bits as drawn one by one.

    Two passes in slot order (:func:`stats_move_range`): the sources (each one's masses, its own
    draw, a record of the masses for each of its extra copies, in copy order), then the dead
    slots (the k-th reads the k-th record). Each pass streams the rows in slot order: walking a
    source's copies right after it (two streams of slots, far apart at 1e6) took one resampling
    of a pinned trial from 381 to 360 ns/particle at 1e6, two passes to 329-348 (at 1e4 both
    334-352 -> 251-262; CPU time). On numba's threads, the same bits:
    :func:`csfilter._kernels.wallthreads.stats_move_parallel`."""
    n = ps.x.shape[1]
    dead = 0
    for i in range(n):
        dead += counts[i] == 0
    rec = np.empty((dead, REC))
    for copies in (False, True):  # the sources, then their copies
        stats_move_range(tr, 0, n, copies, 0, rec, wmap, ps, key, params, prior, counts, buf)
    _map_range(tr, wmap, prior, qlo, qhi)
