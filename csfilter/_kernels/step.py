"""The step of the particles: propose and weigh them chunk by chunk, block by block.

A trial's particles are split into chunks of whole blocks, the unit of parallel work. Every
normal is a pure function of (trial's key, step, particle) (:func:`_draw`, the only place the
proposal's normals are drawn: Philox4x32-10 and Box–Muller, :mod:`.philox`). A block of BLOCK
particles is drawn, moved and weighted (:func:`_move`: the model step, eqs. 10–12) and summed
(:mod:`.fold`) while it sits in the L1 cache; the trial's sums are the blocks' in block order.
The chunks of one trial may run on numba's threads (:func:`_chunks_parallel`, one parallel
region per step); results depend on the seed only, not on the chunks or the threads.

:func:`_move` is one loop for every variant, its flags arguments; :func:`_move_variant`, generated
from the variant declarations, calls it with a declared variant's flags as constants, so that
numba compiles (and vectorises) a loop of its own for it.
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np
from numba import prange

from .. import dynamics
from ..kernel_cache import generated_kernel, kernel
from ..variants import VARIANTS, Variant
from .fold import _SW_SAFE, _block_m2, _block_sums_m2, _block_weights, _chunk_stats, _merge, _no_sums, _store
from .layout import BIAS_ROW, BLOCK, DAMPING_ROW, OPTS, REACH, STIFFNESS_ROW, WALL_ROW
from .philox import draw_normals
from .wallstats import ST_TRIG, ST_U

_rigid_force = kernel()(dynamics._rigid_force)
_compliant_force = kernel()(dynamics._compliant_force)
_integrate = kernel()(dynamics._integrate)
_in_contact = kernel()(dynamics._in_contact)

# log of the smallest normal float64: a likelihood below exp(this) underflows in linear space.
_UNDERFLOW = -708.0


@kernel(error_model="numpy", nogil=True)  # = OPTS, spelled out for mypy
def _pjpf_distance(x: float, lam: float, compliant: bool, h: float, m: float, wall: float, k: float) -> float:
    """Distance of (gap, λ·h²/m) to the complementarity set {gap ≥ 0, λ ≥ 0, gap·λ = 0}, m.

    With ``compliant`` the gap is measured from the penetration the spring explains (λ/K), so a
    particle resting on the compliant wall is at distance 0; without it the gap is Ψ itself (the
    rigid model, and the compliant model's ``pjpf_distance = "gap"`` reading, where a particle
    resting on the compliant wall is penalised for its penetration).
    """
    gap = wall - x
    if compliant:
        gap += lam / k
    if gap < 0.0:
        return -gap
    return min(gap, lam * (h * h / m))


@kernel(**OPTS, inline="always")
def _draw(k0, k1, step, lo, count, nbuf, n_noise):  # type: ignore[no-untyped-def]
    """nbuf[:n_noise, j] ← the proposal's normals of particles lo … lo + count − 1 at ``step``
    under the trial's Philox key (k0, k1): the only place the proposal's normals are drawn.
    Each is a pure function of (key, step, particle): :func:`csfilter._kernels.philox.normals2`
    at counter (particle, step, NOISE << 24, 0), at most two per particle."""
    draw_normals(k0, k1, step, lo, count, nbuf, n_noise)


# forceinline: LLVM inlines each specialisation into its caller (numba's own inline="always" would
# retype the body at each of the 18 call sites, doubling the compile). A call would pass the
# bundles' ~130 words through the stack once per block; measured in the 150-particle NIPF step,
# inlined by LLVM: 1306 → 919 ns per step (CPU time, interleaved), the same bits.
@kernel(**OPTS, _nrt=False, forceinline=True)
def _move(
    tr,
    lo,
    hi,
    off,
    shift,
    n_noise,
    nbuf,
    r,
    uk,
    o,
    params,
    ps,
    wmap,
    compliant,
    input_noise,
    state_noise,
    projection,
    force_state,
    mapped,
    stats,
    bias,
):  # type: ignore[no-untyped-def]
    """Propagate and weight particles lo … hi−1 of trial tr of ``ps`` (Particles) in place with
    the parameters ``params`` (StepParams): the model step, eqs. 10–12.

    Particle i uses the normals nbuf[:n_noise, i − off]. The previous step's normalisation
    ``shift`` is applied first; a NaN log-weight becomes -inf. Elementwise only (no reduction,
    no call), so the compiler vectorises it. Returns how many particles have a log-likelihood
    increment ≥ _UNDERFLOW (none: the filter has lost track).

    ``mapped``: each particle carries its own wall, K, C and F/T bias b in ``wmap.theta``
    (N_THETA, T, N) and its reach is updated (+inf once it touches); otherwise they are
    params.wall, params.stiffness, params.damping and 0 (and ``wmap`` is not read). ``bias``
    (with ``mapped``): the bias is estimated; else its row holds 0 and is not read (r − 0.0 is r
    to the bit).

    ``stats`` (rigid and ``mapped`` only: ``map_touched_move`` "gibbs", :mod:`.wallstats`): each
    particle's free prediction and input this step go to ``wmap.stats`` (ST_TRIG, ST_U), for
    every particle (a DIRTY one's are not read): the statistics' pass after the move reads them,
    so nothing is computed twice.

    The F/T sensor model (``params.ft_contact``): the reading r is the applied force (the paper's
    model: the input is r − b, NIPF's r − b + σ_ε·n, FSPF weighs its force state by r − b − u), or
    the contact force λ the wall exerts (the input is the known force ``uk``, NIPF's uk + σ_ε·n,
    FSPF's force state is an offset from uk; every filter weighs by r − b − λ_predicted).
    """
    x = ps.x
    v = ps.v
    u = ps.u
    dp = ps.penetration_prev
    logw = ps.log_weights
    contact = ps.contact
    theta = wmap.theta
    st = wmap.stats
    h = params.dt
    m = params.mass
    wall0 = params.wall
    k0 = params.stiffness
    c0 = params.damping
    sig_in = params.input_noise
    sig_x = params.state_noise_pos
    sig_v = params.state_noise_vel
    sig_w = params.force_walk_noise
    eps = params.contact_tolerance
    spring_gap = compliant and not params.pjpf_gap  # PJPF's gap from the penetration λ/K explains
    has_obs = o == o  # NaN means no position observation this step
    # reciprocals of the likelihood widths: a division per particle would cost more than the rest
    inv_o = 1.0 / params.obs_noise
    inv_ft = 1.0 / params.ft_likelihood_width
    inv_pw = 1.0 / params.projection_width
    h2m = h * h / m
    ft_contact = params.ft_contact
    alive = 0
    n0 = 0.0
    n1 = 0.0
    # Unsigned indices: numba then emits no negative-index wraparound, which would block vectorisation.
    uoff = np.uint64(off)
    for i in range(np.uint64(lo), np.uint64(hi)):
        if n_noise >= 1:
            n0 = nbuf[0, i - uoff]
        if n_noise >= 2:
            n1 = nbuf[1, i - uoff]
        # the reading less the particle's bias (r − 0.0 is r to the bit: a known, zero bias)
        rb = r - theta[BIAS_ROW, tr, i] if mapped and bias else r
        base = uk if ft_contact else rb
        ui = base
        if input_noise:
            ui = base + sig_in * n0
        if force_state:
            fs = u[tr, i] + sig_w * n0
            u[tr, i] = fs
            ui = uk + fs if ft_contact else fs  # contact: the state is the offset from the known input
        if mapped:
            wall = theta[WALL_ROW, tr, i]
            kk = theta[STIFFNESS_ROW, tr, i]
            cc = theta[DAMPING_ROW, tr, i]
            # where this step's contact check runs (the rigid LCP: the free prediction)
            trig = x[tr, i] if compliant else x[tr, i] + h * v[tr, i] + h2m * ui  # as _rigid_force
            reach = max(theta[REACH, tr, i], trig)
            if stats:
                st[ST_TRIG, tr, i] = trig
                st[ST_U, tr, i] = ui
        else:
            wall = wall0
            kk = k0
            cc = c0
        xi = x[tr, i]
        vi = v[tr, i]
        if compliant:
            lam, d = _compliant_force(xi, dp[tr, i], kk, cc, h, wall)
        else:
            lam = _rigid_force(xi, vi, ui, h, m, wall)
            d = 0.0
        xn, vn = _integrate(xi, vi, ui, lam, h, m)
        if state_noise:
            xn += sig_x * n0
            vn += sig_v * n1
            # keep δ_prev consistent with the moved state: x_prev = x − h·v
            d = max(0.0, xn - h * vn - wall)
        if compliant:
            dp[tr, i] = d
        x[tr, i] = xn
        v[tr, i] = vn
        touching = _in_contact(xn, lam, wall, eps)
        contact[tr, i] = touching
        if mapped:
            theta[REACH, tr, i] = np.inf if touching else reach
        inc = 0.0
        if has_obs:
            z = (o - xn) * inv_o
            inc -= 0.5 * z * z
        if ft_contact:
            z = (rb - lam) * inv_ft
            inc -= 0.5 * z * z
        elif force_state:
            z = (rb - ui) * inv_ft
            inc -= 0.5 * z * z
        if projection:
            z = _pjpf_distance(xn, lam, spring_gap, h, m, wall, kk) * inv_pw
            inc -= 0.5 * z * z
        alive += inc >= _UNDERFLOW
        lw = (logw[tr, i] - shift) + inc
        if lw != lw:
            lw = -np.inf  # a NaN particle is dead
        logw[tr, i] = lw
    return alive


# The arguments of a move, before the flags (the flags and ``mapped`` follow).
_MOVE_ARGS: tuple[str, ...] = tuple("tr lo hi off shift n_noise nbuf r uk o params ps wmap".split())
_FLAGS = ("input_noise", "state_noise", "projection", "force_state")


def move_dispatch_source(variants: Iterable[Variant]) -> str:
    """The source of ``_move_variant``, generated from the variant declarations
    (:data:`csfilter.variants.VARIANTS`): for every variant, contact model and wall mode it is
    ``specialised`` for, a branch that calls :func:`_move` with that variant's flags, its number
    of normals and the model as constants, so that numba compiles a loop of its own for it
    (numba specialises a call on its constant arguments and drops the branches they decide);
    any other combination runs the general loop, with the flags of ``method`` (Method) as values.
    A variant with the flags of an earlier one adds no branch (that branch already runs it), so a
    plug-in that renames a flag combination leaves the source, and the kernel cache's key, as they
    were: no recompile of the whole group at its first start.
    A rigid variant with the wall estimated that can carry the wall's statistics (no state noise,
    no projection: :func:`csfilter.filters.tracks_wall_stats`) gets a second loop that writes
    them (``stats``: ``wmap.stats`` is not empty), in two forms: the F/T bias estimated or known
    (``method.mapped_bias``; known, its row of ``wmap.theta`` is not read). Every other mapped
    loop reads the bias row (0 where the bias is known)."""
    head = ", ".join((*(a for a in _MOVE_ARGS if a != "n_noise"), "method"))
    lines = [
        f"def _move_variant({head}):",
        '    """:func:`_move` with the flags of a declared variant as constants (generated by',
        '    csfilter._kernels.step.move_dispatch_source from csfilter.variants.VARIANTS)."""',
        *(f"    {n} = method.{n}" for n in ("compliant", *_FLAGS, "mapped", "mapped_bias")),
        "    n_noise = method.noise_dims",
        "    stats = mapped and not compliant and wmap.stats.shape[1] > 0",
    ]
    seen: set[tuple[bool, ...]] = set()
    for v in variants:
        for mode in v.specialised:
            mapped = mode == "estimated"
            for compliant, model in ((False, "rigid"), (True, "compliant")):
                want = (compliant, *v.flags, mapped)
                if want in seen:  # an earlier variant's branch already takes these flags
                    continue
                seen.add(want)
                cond = " and ".join(
                    n if on else f"not {n}" for n, on in zip(("compliant", *_FLAGS, "mapped"), want, strict=True)
                )
                args = ", ".join(str(v.noise_dims) if a == "n_noise" else a for a in _MOVE_ARGS)
                flags = ", ".join(map(str, want))
                lines.append(f"    if {cond}:  # {v.name}/{model}, wall {mode}")
                if mapped and not compliant and not (v.state_noise or v.projection):
                    lines.append("        if stats:")
                    lines.append("            if mapped_bias:")
                    lines.append(f"                return _move({args}, {flags}, True, True)")
                    lines.append(f"            return _move({args}, {flags}, True, False)")
                lines.append(f"        return _move({args}, {flags}, False, {mapped})")
    rest = ", ".join((*_MOVE_ARGS, "compliant", *_FLAGS))
    lines.append("    if mapped:")
    lines.append(f"        return _move({rest}, True, stats, True)")
    lines.append(f"    return _move({rest}, False, False, False)")
    return "\n".join(lines) + "\n"


_move_variant = generated_kernel(
    move_dispatch_source(VARIANTS.values()), "_move_variant", globals(), **OPTS, inline="always"
)


@kernel(**OPTS, inline="always")
def _chunk_size(n, n_chunks):  # type: ignore[no-untyped-def]
    """Particles per chunk when a trial of n particles is split into (at most) n_chunks chunks of
    whole blocks."""
    n_blocks = max(1, (n + BLOCK - 1) // BLOCK)
    return ((n_blocks + n_chunks - 1) // n_chunks) * BLOCK


@kernel(**OPTS, inline="always")
def _chunk(tr, lo, hi, shift, r, uk, o, k0, k1, stp, nbuf, wblk, wout, params, ps, wmap, method, cstat):  # type: ignore[no-untyped-def]
    """One step of the particles lo … hi−1 of trial tr (lo a multiple of BLOCK), block by block
    while each block is in cache: draw its normals (step ``stp``, Philox key (k0, k1)), move and
    weight its particles, sum them (:func:`_fold`'s sums); then cstat[b] ← block b's sums (C_*).
    nbuf (≥ noise_dims, BLOCK) and wblk (2·BLOCK,) are this chunk's own scratch. With the wall
    estimated (``method.mapped``) and no statistics of the wall (``wmap.stats`` empty) a block's
    weights go to its own slots of ``wout`` (the trial's (N,) Scratch.weights) instead of wblk:
    the map's posterior reads exactly these weights (exp(lw − 0)·1 is exp(lw − top)·1 when
    top = 0), so :func:`csfilter._kernels.drivers._posterior` need not form them again (full
    runs, one thread, CPU time interleaved with the step before: 0.86-0.90x at 1e4 and
    0.87-0.88x at 150 with the map naive or Liu-West, the same bits). Not with the statistics
    (the default "gibbs"): there the same change made the 150-particle run 1.3-1.5x slower, for
    a reason not found (no loop lost its vectors). Inlined where a
    trial has one chunk (a call would pass every field of the bundles, each step);
    :func:`_chunk_task` is its call of its own.

    A block's weights are summed relative to log-weight 0, with no pass for the maximum: the
    log-weights a step starts from are normalised (≤ 0, their exponentials sum to 1) and every
    increment is a log-likelihood without its constant (≤ 0), so no weight exceeds 1. A block
    whose every weight is tiny (Σw < _SW_SAFE: the observation is far from all its particles) or
    not finite (log-weights set from outside) is summed again relative to its own maximum. The
    blocks' sums are combined in block order (:func:`csfilter._kernels.fold._combine`), so the
    result does not depend on which chunk or thread summed a block.

    A block's squared deviations from its mean are summed in the loop that sums the next block
    (:func:`_block_sums_m2`; the block's weights wait in the other half of wblk): the same
    operations in the same order as :func:`_fold`'s, two chains of additions side by side."""
    fs = method.force_state
    keep = method.mapped and wmap.stats.shape[1] == 0  # see the docstring; not with the wall's statistics
    p0 = lo  # the block before, particles p0 … p1−1 (none yet), its sums, mean and live count
    p1 = lo
    psums = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    pmean = 0.0
    palive = 0
    half = 0  # the half of wblk this block's weights go to
    for b0 in range(lo, hi, BLOCK):
        b1 = min(hi, b0 + BLOCK)
        _draw(k0, k1, stp, b0, b1 - b0, nbuf, method.noise_dims)
        alive = _move_variant(tr, b0, b1, b0, shift, nbuf, r, uk, o, params, ps, wmap, method)
        if keep:  # the trial's weights, kept for the map's posterior
            w = wout[b0:b1]
            pw = wout[p0:p1]
        else:
            w = wblk[half * BLOCK : half * BLOCK + BLOCK]
            pw = wblk[BLOCK - half * BLOCK : 2 * BLOCK - half * BLOCK]
        _block_weights(ps.log_weights, tr, b0, b1, 0.0, 1.0, w, b0)
        sw, sw2, sx, sv, su, sc, pm2 = _block_sums_m2(tr, b0, b1, w, ps, fs, p0, p1, pw, pmean)
        if p1 > p0:
            _block_done(tr, p0, p1, ps, pw, fs, palive, psums, pmean, pm2, cstat)
        psums = (sw, sw2, sx, sv, su, sc)
        pmean = sx / sw  # read only if sw > 0
        p0 = b0
        p1 = b1
        palive = alive
        half = 1 - half
    if p1 > p0:
        pw = wout[p0:p1] if keep else wblk[BLOCK - half * BLOCK : 2 * BLOCK - half * BLOCK]
        _block_done(tr, p0, p1, ps, pw, fs, palive, psums, pmean, _block_m2(tr, p0, p1, pw, ps.x, pmean), cstat)


@kernel(**OPTS, inline="always")
def _block_done(tr, b0, b1, ps, wfree, force_state, alive, sums, mean, m2, cstat):  # type: ignore[no-untyped-def]
    """cstat[b] ← the sums of block b (particles b0 … b1−1) relative to log-weight 0, from its
    ``sums`` (:func:`_block_sums`), ``mean`` (Σw·x / Σw) and ``m2``, as :func:`_fold` merges
    them into no sums; or, if they are tiny or not finite, from its log-weights relative to their
    maximum (:func:`_chunk_stats`, its weights in ``wfree``, BLOCK long)."""
    bw, bw2, _, bv, bu, bc = sums
    acc = _no_sums()
    if bw > 0.0:
        acc = _merge(acc, bw, bw2, mean, m2, bv, bu, bc)
    b = b0 // BLOCK
    if acc.sw >= _SW_SAFE and acc.sw < np.inf:
        _store(cstat, b, 0.0, acc, alive)
    else:
        _chunk_stats(tr, b, b0, b1, ps, wfree, force_state, alive, cstat)


@kernel(**OPTS, _nrt=False)
def _chunk_task(tr, lo, hi, shift, r, uk, o, k0, k1, stp, nbuf, wblk, wout, params, ps, wmap, method, cstat):  # type: ignore[no-untyped-def]
    """:func:`_chunk` as a call of its own: what a parallel region's body may call (it must not
    write through a bundle's field itself, nor inline a kernel that does: see :mod:`.layout`)."""
    _chunk(tr, lo, hi, shift, r, uk, o, k0, k1, stp, nbuf, wblk, wout, params, ps, wmap, method, cstat)


@kernel(**OPTS, _nrt=False)
def _chunks_serial(tr, shift, r, uk, o, k0, k1, stp, nbuf, wblk, wout, params, ps, wmap, method, cstat):  # type: ignore[no-untyped-def]
    """:func:`_chunk` for every chunk of trial tr (as many as nbuf has rows), one after another;
    nbuf[c] and wblk[c] chunk c's scratch."""
    n = ps.x.shape[1]
    per = _chunk_size(n, nbuf.shape[0])
    for c in range((n + per - 1) // per):
        lo = c * per
        hi = min(n, lo + per)
        _chunk_task(tr, lo, hi, shift, r, uk, o, k0, k1, stp, nbuf[c], wblk[c], wout, params, ps, wmap, method, cstat)


@kernel(**OPTS, parallel=True, _nrt=True)
def _chunks_parallel(tr, shift, r, uk, o, k0, k1, stp, nbuf, wblk, wout, params, ps, wmap, method, cstat):  # type: ignore[no-untyped-def]
    """:func:`_chunks_serial` with the chunks spread over numba's threads, handed out one at a time
    (a thread that another process slows down takes fewer chunks) when the caller sets numba's
    parallel chunk size to 1 (``numba.parallel_chunksize(1)``: set from Python, because a kernel
    that sets it itself cannot be cached). Same results. The loop's body only hands the bundles
    on to :func:`_chunk_task`, which is not inlined (see :mod:`.layout`)."""
    n = ps.x.shape[1]
    per = _chunk_size(n, nbuf.shape[0])
    for c in prange((n + per - 1) // per):
        lo = c * per
        hi = min(n, lo + per)
        _chunk_task(tr, lo, hi, shift, r, uk, o, k0, k1, stp, nbuf[c], wblk[c], wout, params, ps, wmap, method, cstat)
