"""The touched wall's exact move (``map_touched_move`` "gibbs", :mod:`csfilter._kernels.wallstats`).

Checked here:

- the statistics are what they say: the free prediction rebuilt from the same Philox normals is
  the free particles' new position; a pinned particle sits on its wall and its (n, S) are the
  count and sum of the last n observations;
- the move draws from the conditional it states: from closed-form statistics, the draws of
  20,000 particles against the truncated normal (normal prior) and, for a soft-uniform prior,
  the Metropolis–Hastings step leaves that conditional invariant (a start drawn from it stays
  distributed as it);
- the posterior agrees with the grid reference of ``test_map`` (the judge), with its tolerances
  and its one-sided check 3 steps after contact, for a normal and a soft-uniform prior. (At 150
  particles it passes there two-sided too, log std ratio +0.093 against 0.187; at 1000 particles
  the posterior is then 14 % wider than the grid's, +0.139 against 0.108 — and the Liu–West move's
  16 %, +0.155 against 0.110: common to both, so not this move's; nor the grid filters' own
  Monte-Carlo error: with 4000 particles each +0.135 against 0.111; what makes it is open.)
- where the move does not apply, the outputs are the Liu–West move's to the bit;
- the calibration at the dashboard's size (issue 22.4), slow.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest
from scipy import stats as sps
from test_map import Case, _assert_agrees

from csfilter._kernels import layout
from csfilter._kernels import wallstats as ws
from csfilter._kernels import wallthreads as wt
from csfilter._kernels.layout import OUT_RESAMPLED, REACH, WALL_ROW
from csfilter.bench.peers import make_problem
from csfilter.filters import ParticleFilter
from csfilter.paper.calibration import coverage_config, wall_coverage
from csfilter.params import Params
from csfilter.scenario import simulate

TRIALS = 300
BANDS = {"cover90": (0.87, 0.93), "cover50": (0.44, 0.56)}  # issue 22.4: two binomial s.e. of 300 trials


def _filter(variant: str, p: Params, trials: int) -> ParticleFilter:
    pf = ParticleFilter(variant, "rigid", p, seed=4, trial_ids=list(range(trials)), estimate_map=True)
    assert pf.tracks_wall_stats
    return pf


@pytest.mark.parametrize("variant", ["sir", "nipf", "fspf"])
def test_the_statistics_follow_the_particles(variant: str) -> None:
    p = Params.from_dict(
        {"steps": 260, "particles": 200, "wall_prior_mean": 0.053, "wall_prior_std": 0.005, "map_touched_move": "gibbs"}
    )
    traj = simulate(p, 3, 1)
    pf = _filter(variant, p, 3)
    pf.initialize(traj.obs[:, 0], traj.reading[:, 0])
    st = pf.map_state.stats
    pinned_seen = 0
    for s in range(traj.steps):
        pf.step(traj.reading[:, s : s + 1], traj.obs[:, s + 1 : s + 2])
        state = st[ws.ST_STATE]
        free = (state == ws.FREE) & (pf.theta[REACH] < np.inf)
        # a free step's new position is its free prediction: the rebuilt input is the step's own
        np.testing.assert_allclose(pf.x[free], st[ws.ST_TRIG][free], rtol=0, atol=1e-15)
        assert np.all(st[ws.ST_LO][free] == pf.theta[REACH][free])
        pinned = (state == ws.PINNED) | (state == ws.JUST_PINNED)
        np.testing.assert_allclose(pf.x[pinned], pf.theta[WALL_ROW][pinned], rtol=0, atol=1e-15)
        assert np.all(st[ws.ST_LO][pinned] < pf.theta[WALL_ROW][pinned])
        assert np.all(pf.theta[WALL_ROW][pinned] < st[ws.ST_HI][pinned])
        for t, i in zip(*np.nonzero(pinned), strict=True):
            n = int(st[ws.ST_N, t, i])
            assert n >= 1
            np.testing.assert_allclose(st[ws.ST_SUM, t, i], traj.obs[t, s + 2 - n : s + 2].sum(), rtol=1e-12)
        pinned_seen += int(pinned.sum())
    assert pinned_seen > 0 and (st[ws.ST_STATE] == ws.PINNED).mean() > 0.9  # the palm rests on the wall


def test_the_statistics_do_not_depend_on_the_chunks_or_the_threads() -> None:
    """A trial of several chunks, past its contact and several resamplings with pinned particles
    (the move writes the statistics chunk by chunk, a resampling copies them): the same bits
    serial, on threads and with half-size chunks — the outputs, the particles, their walls and
    every row of the statistics."""
    n, steps = 3 * layout.CHUNK + 17, 250
    pr = make_problem(steps=steps, particles=n)
    runs = []
    for kw in ({"parallel": False}, {"parallel": True}, {"chunk": layout.CHUNK // 2, "parallel": True}):
        pf = ParticleFilter("nipf", "rigid", pr.params, seed=0, trial_ids=1, estimate_map=True, **kw)  # type: ignore[arg-type]
        assert pf.tracks_wall_stats
        pf.initialize(np.array([pr.obs0]), np.array([pr.reading0]))
        out, _ = pf.step(pr.reading[None, :steps], pr.obs[None, :steps])
        runs.append((out, pf.x.copy(), pf.theta.copy(), pf.map_state.stats.copy()))
    assert runs[0][0][0, :, OUT_RESAMPLED].sum() >= 5 and (runs[0][3][ws.ST_STATE] == ws.PINNED).mean() > 0.5
    for other in runs[1:]:
        for a, b in zip(runs[0], other, strict=True):
            assert np.array_equal(a, b, equal_nan=True)


def _private_pages(a: np.ndarray) -> bool | None:
    """Whether every page under array ``a`` is mapped, and to this process alone (not the system's
    shared zero page), from /proc/self/pagemap (bit 63: present, bit 56: mapped exclusively);
    None where that file cannot be read."""
    try:
        pagemap = open("/proc/self/pagemap", "rb")
    except OSError:
        return None
    page = 4096
    lo = a.__array_interface__["data"][0] // page
    hi = (a.__array_interface__["data"][0] + a.nbytes - 1) // page
    with pagemap:
        pagemap.seek(lo * 8)
        entries = np.frombuffer(pagemap.read((hi - lo + 1) * 8), np.uint64)
    if entries.size != hi - lo + 1:
        return None
    present = (entries >> np.uint64(63)) & np.uint64(1)
    exclusive = (entries >> np.uint64(56)) & np.uint64(1)
    return bool(np.all(present == 1) and np.all(exclusive == 1))


def test_the_rows_the_pinned_pass_writes_back_are_written_at_initialize() -> None:
    # _pinned_after writes these rows back whole every step, compiled to masked stores; a masked
    # store that writes nothing to a page never written (the zero page) takes a microcode assist
    # at every call without faulting the page in: 4.5x the step before the first contact. So
    # initialize writes them. 100,000 particles: the statistics (41 MB) exceed glibc's largest
    # mmap threshold, so they are a fresh mapping whatever this process allocated before.
    p = make_problem(steps=10, particles=100_000).params
    pf = ParticleFilter("nipf", "rigid", p, seed=0, trial_ids=1, estimate_map=True)
    assert pf.tracks_wall_stats
    st = pf.map_state.stats
    if _private_pages(st[ws.ST_N, 0]) is None:
        pytest.skip("no /proc/self/pagemap")
    pf.initialize(np.array([0.0]), np.array([0.0]))
    for row in (ws.ST_STATE, ws.ST_WALL, ws.ST_N, ws.ST_SUM):
        assert _private_pages(st[row, 0]), row


def _moved(p: Params, stats: dict[int, float], walls: np.ndarray, seed: int = 0) -> np.ndarray:
    """Every particle of one trial in the state ``stats`` (rows of MapState.stats), pinned, holding
    ``walls``: the walls after one move (stats_move called directly)."""
    n = walls.size
    pf = _filter("nipf", p.replace(particles=n), 1)
    pf.initialize(np.zeros(1), np.zeros(1))
    st = pf.map_state.stats
    for row, value in stats.items():
        st[row] = value
    st[ws.ST_STATE] = ws.PINNED
    st[ws.ST_WALL, 0] = walls
    pf.theta[WALL_ROW, 0] = walls
    pf.phi[WALL_ROW, 0] = walls
    pf.theta[REACH] = np.inf
    pf.x[0] = walls
    pf.contact[:] = True
    lo, hi = np.zeros(4), np.zeros(4)
    key = (pf.streams.keys[0, 0], pf.streams.keys[0, 1], np.int64(seed))
    ones = np.ones(n, np.int64)  # no copies
    ws.stats_move(0, pf.map_state, pf.particles, key, pf._params, pf._prior, ones, lo, hi, np.empty(ws.SPAN))
    out = pf.theta[WALL_ROW, 0].copy()
    np.testing.assert_array_equal(pf.x[0], out)  # the particle moves with its wall
    assert lo[WALL_ROW] == out.min() and hi[WALL_ROW] == out.max()
    return out


def test_the_move_draws_the_conditional_of_a_normal_prior() -> None:
    # a prior as informative as the observations, so that a draw that left it out would show
    p = Params.from_dict({"wall_prior_mean": 0.0503, "wall_prior_std": 0.0002, "map_touched_move": "gibbs"})
    n_obs, mean_obs = 9, 0.0504
    stats = {ws.ST_LO: 0.0502, ws.ST_HI: 0.0509, ws.ST_N: n_obs, ws.ST_SUM: n_obs * mean_obs}
    out = _moved(p, stats, np.full(20_000, 0.0505))
    prec = 1 / p.wall_prior_std**2 + n_obs / p.obs_noise**2
    mu = (p.wall_prior_mean / p.wall_prior_std**2 + n_obs * mean_obs / p.obs_noise**2) / prec
    sd = 1 / math.sqrt(prec)
    lo = 0.0502 + p.contact_tolerance
    ref = sps.truncnorm((lo - mu) / sd, (0.0509 - mu) / sd, loc=mu, scale=sd)
    assert out.min() > lo and out.max() < 0.0509
    assert sps.kstest(out, ref.cdf).pvalue > 1e-3


def test_the_move_leaves_a_soft_uniform_conditional_invariant() -> None:
    """Soft-uniform prior (core [49.9, 50.1] mm, tails of std 0.05 mm): the MH step proposes the
    likelihood's truncated normal and accepts by the prior's ratio; from the exact conditional it
    stays the exact conditional (and it does move)."""
    a, b, s = 0.0499, 0.0501, 0.00005
    p = Params.from_dict(
        {
            "wall_prior": "soft-uniform",
            "wall_prior_lo": a,
            "wall_prior_hi": b,
            "wall_prior_std": s,
            "map_touched_move": "gibbs",
        }
    )
    n_obs, mean_obs, cell = 4, 0.0502, (0.0495, 0.0506)
    stats = {ws.ST_LO: cell[0], ws.ST_HI: cell[1], ws.ST_N: n_obs, ws.ST_SUM: n_obs * mean_obs}
    grid = np.linspace(cell[0], cell[1], 200_001)
    d = np.maximum(a - grid, 0) + np.maximum(grid - b, 0)
    dens = np.exp(-0.5 * (d / s) ** 2 - 0.5 * n_obs * ((grid - mean_obs) / p.obs_noise) ** 2)
    cdf = np.cumsum(dens)
    cdf /= cdf[-1]
    start = np.interp(np.random.default_rng(3).random(20_000), cdf, grid)
    out = _moved(p, stats, start)
    assert 0.3 < np.mean(out != start) < 1.0  # it moves, and sometimes rejects
    assert sps.kstest(out, lambda x: np.interp(x, grid, cdf)).pvalue > 1e-3


def test_the_window_move_draws_the_conditional_over_its_cells() -> None:
    """Well after the first contact: the wall drawn from the conditional on the union of its
    window's cells (a contact at each of its steps, the free path before it), against that
    density computed on a grid: on cell c the prior × the observations from slot c on as of the
    wall × those before it as of the free path, × the later observations' Gaussian (n_b, mean
    m_b). The window is the first SPAN of the kept slots; those after it are unobserved here."""
    mm = 1e-3
    p = Params.from_dict({"wall_prior_mean": 50.5 * mm, "wall_prior_std": 1 * mm, "map_touched_move": "gibbs"})
    rc = np.array([49.0, 49.6, 50.2, 50.8, 51.4]) * mm
    xf = np.array([49.6, 50.2, 50.8, 51.4, 52.0]) * mm
    ob = np.array([49.9, 50.6, 50.6, 50.4, 50.5]) * mm
    assert ws.SPAN == ob.size
    n_b, m_b = 20, 50.3 * mm
    cur = 2
    stats = {ws.ST_N: n_b + ob.size - cur, ws.ST_SUM: n_b * m_b + ob[cur:].sum(), ws.ST_AGE: ws.CONTACT + 2}
    stats |= {ws.ST_WOK: 1, ws.ST_OFF: 0, ws.ST_CUR: cur, ws.ST_LO: rc[cur], ws.ST_HI: xf[cur]}
    for d in range(ws.SLOTS):
        later = d >= ws.SPAN  # kept, after the window: unobserved, pinned whichever
        x = 52.0 * mm + d * 0.6 * mm
        stats |= {ws.ST_RC + d: x - 0.6 * mm if later else rc[d], ws.ST_XF + d: x if later else xf[d]}
        stats |= {ws.ST_OB + d: np.nan if later else ob[d], ws.ST_UU + d: 2.0}
    out = _moved(p, stats, np.full(20_000, 50.5 * mm))
    grid = np.linspace(rc[0], xf[-1], 300_001)
    cell = np.clip(np.searchsorted(xf, grid), 0, ws.SPAN - 1)
    s2 = p.obs_noise**2
    logd = -0.5 * ((grid - p.wall_prior_mean) / p.wall_prior_std) ** 2 - 0.5 * n_b * (grid - m_b) ** 2 / s2
    for d in range(ws.SPAN):
        logd += np.where(d < cell, -0.5 * (ob[d] - xf[d]) ** 2 / s2, -0.5 * (ob[d] - grid) ** 2 / s2)
    cdf = np.cumsum(np.exp(logd - logd.max()))
    cdf /= cdf[-1]
    picked = np.searchsorted(xf, out)
    assert 0.05 < np.mean(picked != cur) < 0.95  # it crosses cells
    assert sps.kstest(out, lambda x: np.interp(x, grid, cdf)).pvalue > 1e-3


@pytest.fixture(scope="module")
def rigid_gibbs() -> Case:
    return Case("rigid", map_touched_move="gibbs")


@pytest.mark.slow
def test_the_gibbs_posterior_agrees_with_the_grid_reference(rigid_gibbs: Case) -> None:
    """NIPF, rigid model, 150 particles: mean and std against the grid of known-wall filters on
    test_map's 30 data sets and checkpoints, with its tolerances."""
    _assert_agrees(rigid_gibbs.stats(rigid_gibbs.posterior(150)))


@pytest.mark.slow
def test_a_soft_uniform_gibbs_posterior_agrees_with_the_grid_reference() -> None:
    """test_map's soft-uniform case (flat on [19, 23] mm, tails of std 2 mm; the Liu–West move's std
    is 10 % narrower than the grid's at the end there, an xfail): with the Metropolis–Hastings step
    within the cell it agrees (at the end: log std ratio −0.006, tolerance 0.055)."""
    soft = Case(
        "rigid",
        wall_prior="soft-uniform",
        wall_prior_lo=0.019,
        wall_prior_hi=0.023,
        wall_prior_std=0.002,
        map_touched_move="gibbs",
    )
    _assert_agrees(soft.stats(soft.posterior(150)))


def _coverage(variant: str, **params: Any) -> dict[str, dict[str, float]]:
    cfg = coverage_config(TRIALS, 0, particles=150, **params).replace(filters=[variant], models=["rigid"])
    return wall_coverage(cfg, (0.05,))["pairs"][f"{variant}/rigid"]


@pytest.mark.slow
@pytest.mark.parametrize("variant", ["nipf", "fspf"])
def test_the_gibbs_move_is_calibrated_at_150_particles(variant: str) -> None:
    """The README's measurement (300 trials, seed 0, one filter of 150 particles): at the end the
    90 % and 50 % intervals in the issue's bands (measured on seeds 0-2), where the Liu–West move
    is below them."""
    gibbs = _coverage(variant, map_touched_move="gibbs")
    for k, (lo, hi) in BANDS.items():
        assert lo <= gibbs["end"][k] <= hi, ("end", k, gibbs)
    liu_west = _coverage(variant, map_touched_move="liu-west")
    assert liu_west["end"]["cover90"] < BANDS["cover90"][0], liu_west
    # 50 ms after contact only better than the Liu–West move: in the bands on seeds 0 and 1, but on
    # seed 2 0.860 (NIPF) / 0.870 (FSPF), where the grid posterior itself holds the truth in 0.870
    assert gibbs["+50 ms"]["cover90"] > liu_west["+50 ms"]["cover90"], (gibbs, liu_west)


def test_where_the_move_does_not_apply_nothing_changes() -> None:
    """The compliant model, the filters with state noise, a moving wall and the contact sensor
    model carry no statistics: with "gibbs" their outputs are Liu–West's to the bit; the rigid
    SIR, NIPF and FSPF do change."""
    from csfilter.runner import Stepper

    base = coverage_config(3, 1).replace(params={"steps": 240, "map_touched_move": "liu-west"})
    cases = [
        (base, ["nspf", "pjpf", "nipf"], ["compliant"]),
        (base, ["nspf", "pjpf"], ["rigid"]),
        (base.replace(params={"wall_motion": "random_walk"}), ["nipf"], ["rigid"]),
        (base.replace(params={"ft_model": "contact"}), ["nipf"], ["rigid"]),
    ]
    for cfg, filters, models in cases:
        cfg = cfg.replace(filters=filters, models=models)
        a = Stepper(cfg, traces="none").advance(240).outputs
        b = Stepper(cfg.replace(params={"map_touched_move": "gibbs"}), traces="none").advance(240).outputs
        for pair in a:
            np.testing.assert_array_equal(a[pair], b[pair], err_msg=str(pair))
    cfg = base.replace(filters=["sir", "nipf", "fspf"], models=["rigid"])
    a = Stepper(cfg, traces="none").advance(240).outputs
    b = Stepper(cfg.replace(params={"map_touched_move": "gibbs"}), traces="none").advance(240).outputs
    assert all(not np.array_equal(a[pair], b[pair]) for pair in a)


def test_the_move_is_the_same_in_any_blocks_and_threads() -> None:
    """The statistics live in the filter between calls: stepping one row at a time (the live
    dashboard) or in one block, on the calling thread or on threads, gives the same outputs."""
    from csfilter.runner import Stepper

    cfg = coverage_config(4, 5, map_touched_move="gibbs").replace(
        filters=["nipf", "fspf"], models=["rigid"], params={"steps": 230}
    )
    outs = []
    for block in (1, 230):
        s = Stepper(cfg, traces="none")
        parts: dict[tuple[str, str], list[np.ndarray]] = {pair: [] for pair in s.filters}
        while not s.done:
            adv = s.advance(block)
            for pair in parts:
                parts[pair].append(adv.outputs[pair])
        outs.append({pair: np.concatenate(v, axis=1) for pair, v in parts.items()})
    for pair in outs[0]:
        np.testing.assert_array_equal(outs[0][pair], outs[1][pair])
    p = cfg.params
    traj = simulate(p, 4, 5)
    runs = []
    for parallel in (False, True):
        pf = ParticleFilter("nipf", "rigid", p, seed=5, trial_ids=list(range(4)), estimate_map=True, parallel=parallel)
        pf.initialize(traj.obs[:, 0], traj.reading[:, 0])
        runs.append(pf.step(traj.reading[:, :-1], traj.obs[:, 1:])[0])
    np.testing.assert_array_equal(runs[0], runs[1])


@pytest.mark.parametrize("side", [1.0, -1.0])
def test_a_truncated_normal_beyond_the_normal_cdfs_range_is_its_tail(side: float) -> None:
    """A pinned particle whose observations sit far below its cell (a +1 N F/T bias, ``map_bias``)
    asks for N(m, s²) cut to a cell 38–41 s away, where Φ underflows to 0 and Φ⁻¹(0) gave NaN (every
    rigid SIR/NIPF/FSPF output of that run went NaN). The draw there is the tail's limit, an
    exponential of rate a from the near end: checked against the exact truncated normal's CDF."""
    from scipy.special import log_ndtr

    from csfilter._kernels.wallmap import _tnormal_draw

    key = (np.uint32(11), np.uint32(12), 7)
    for lo in (36.0, 38.0, 40.0):  # Φ(−36) > 0; Φ(−38) subnormal; Φ(−40) = 0
        a, b = (lo, lo + 1.0) if side > 0 else (-lo - 1.0, -lo)
        z = np.array([_tnormal_draw(0.0, 1.0, a, b, key, i, ws.DRAW_SUB) for i in range(3000)])
        assert np.all((a <= z) & (z <= b)), lo
        t = side * z  # the upper tail: P(T ≤ t | T ≥ lo) = 1 − Φ(−t)/Φ(−lo); the cell's far end adds < e⁻³⁶
        p = sps.kstest(t, lambda x, lo=lo: -np.expm1(log_ndtr(-x) - log_ndtr(-lo))).pvalue
        assert p > 1e-3, (lo, side, p)


def test_a_sources_copies_share_its_masses_and_draw_as_one_by_one() -> None:
    # stats_move computes a source's window masses once for its copies: with the copy counts it
    # must give every particle the bits it gets when each is drawn on its own (counts all ones)
    pr = make_problem(steps=300, particles=1000)
    pf = ParticleFilter("nipf", "rigid", pr.params, seed=0, trial_ids=1, estimate_map=True)
    pf.initialize(np.array([pr.obs0]), np.array([pr.reading0]))
    pf.step(pr.reading[None, :], pr.obs[None, :])
    ps, wm = pf.particles, pf.map_state
    n = ps.x.shape[1]
    w = np.exp(ps.log_weights[0] - ps.log_weights[0].max())
    u = (np.random.default_rng(1).random() + np.arange(n)) / n
    counts = np.bincount(np.searchsorted(np.cumsum(w / w.sum()), u).clip(0, n - 1), minlength=n).astype(np.int64)
    src = np.arange(n)  # the copy pass: the k-th dead slot holds the k-th extra copy
    src[counts == 0] = np.repeat(np.arange(n), np.maximum(counts - 1, 0))
    st0 = wm.stats[:, :, src].copy()
    full = (st0[ws.ST_STATE, 0] == ws.PINNED) & (st0[ws.ST_AGE, 0] >= ws.AGE_FULL) & (st0[ws.ST_WOK, 0] > 0)
    assert (full & (counts == 0)).sum() > n // 10  # copies that take the window's draw
    arrays = (ps.x, ps.v, wm.theta, wm.phi, wm.stats)
    before = [a[..., src].copy() for a in arrays]
    key = (pf.streams.keys[0, 0], pf.streams.keys[0, 1], np.int64(301))
    runs = []
    for c in (counts, np.ones(n, np.int64)):
        for a, b in zip(arrays, before, strict=True):
            a[...] = b
        lo, hi = np.zeros(4), np.zeros(4)
        ws.stats_move(0, wm, ps, key, pf._params, pf._prior, c, lo, hi, np.empty(ws.SPAN))
        runs.append([a.copy() for a in arrays] + [lo, hi])
    assert not np.array_equal(runs[0][2], before[2], equal_nan=True)  # the walls moved
    for a, b in zip(*runs, strict=True):
        assert np.array_equal(a, b, equal_nan=True)


def _threads_case(n: int, steps: int) -> tuple[ParticleFilter, tuple[np.ndarray, ...], tuple[Any, ...]]:
    """A filter of n particles after ``steps`` steps, its arrays the passes write, and its key."""
    pr = make_problem(steps=steps, particles=n)
    pf = ParticleFilter("nipf", "rigid", pr.params, seed=0, trial_ids=1, estimate_map=True, parallel=False)
    pf.initialize(np.array([pr.obs0]), np.array([pr.reading0]))
    pf.step(pr.reading[None, :], pr.obs[None, :])
    ps, wm = pf.particles, pf.map_state
    key = (pf.streams.keys[0, 0], pf.streams.keys[0, 1], np.int64(pf.streams.step[0]))
    return pf, (ps.x, ps.v, wm.theta, wm.phi, wm.stats), key


def _same_bits(arrays: tuple[np.ndarray, ...], before: list[np.ndarray], serial: Any, parallel: Any) -> None:
    """``serial`` and ``parallel`` (each returns a tuple of arrays), each from ``before``: the same
    bits in every array, and the statistics changed."""
    runs = []
    for f in (serial, parallel):
        for a, b in zip(arrays, before, strict=True):
            a[...] = b
        extra = list(f())
        runs.append([a.copy() for a in arrays] + extra)
    assert not np.array_equal(runs[0][4], before[4], equal_nan=True)  # the statistics changed
    for a, b in zip(*runs, strict=True):
        assert np.array_equal(a, b, equal_nan=True)


def test_the_passes_on_numbas_threads_give_the_serial_bits() -> None:
    """The statistics' pass after a step and the exact move after a resampling, each over blocks
    of particles on numba's threads (:mod:`csfilter._kernels.wallthreads`, what a large trial on
    both cores runs), give every row the bits of the serial pass: the pass in the middle of the
    contact, where free, just-pinned and pinned particles sit side by side; the move with the
    copy counts of a resampling once most particles take the window's draw (each copy reads its
    source's record, which another block may have written)."""
    n = 2 * wt.AFTER_BLOCK + 123  # several blocks of each pass
    pf, arrays, (k0, k1, stp) = _threads_case(n, 150)
    state = pf.map_state.stats[ws.ST_STATE, 0]
    for s in (ws.FREE, ws.JUST_PINNED, ws.PINNED):
        assert (state == s).sum() > 50, s  # every state, in many blocks
    o = 0.045
    ps, wm = pf.particles, pf.map_state
    _same_bits(
        arrays,
        [a.copy() for a in arrays],
        lambda: ws.stats_after(0, 0, n, o, k0, k1, stp, pf._params, ps, wm) or (),
        lambda: wt._stats_after_blocks(0, o, k0, k1, stp, pf._params, ps, wm) or (),
    )
    pf, arrays, key = _threads_case(n, 300)
    ps, wm = pf.particles, pf.map_state
    w = np.exp(ps.log_weights[0] - ps.log_weights[0].max())
    u = (np.random.default_rng(1).random() + np.arange(n)) / n
    counts = np.bincount(np.searchsorted(np.cumsum(w / w.sum()), u).clip(0, n - 1), minlength=n).astype(np.int64)
    src = np.arange(n)  # the copy pass: the k-th dead slot holds the k-th extra copy
    src[counts == 0] = np.repeat(np.arange(n), np.maximum(counts - 1, 0))
    st = wm.stats[:, 0, src]
    full = (st[ws.ST_STATE] == ws.PINNED) & (st[ws.ST_AGE] >= ws.AGE_FULL) & (st[ws.ST_WOK] > 0)
    assert (full & (counts == 0)).sum() > n // 10  # copies that take the window's draw

    def move(parallel: bool) -> Any:
        def run() -> tuple[np.ndarray, np.ndarray]:
            lo, hi = np.zeros(4), np.zeros(4)
            if parallel:
                wt.stats_move_parallel(0, wm, ps, key, pf._params, pf._prior, counts, lo, hi)
            else:
                ws.stats_move(0, wm, ps, key, pf._params, pf._prior, counts, lo, hi, np.empty(ws.SPAN))
            return lo, hi

        return run

    _same_bits(arrays, [a[..., src].copy() for a in arrays], move(False), move(True))
