"""csfilter.fit: the pieces checked against what they must give, and the check's machinery.

The quadratic fit recovers a known quadratic (exactly without noise, within its stated error
with it), and each seed's gradient; the trust-region step solves its subproblem (checked against a
brute-force search on the circle); transforms round-trip; the interval's quantile; the profile's
ends on a known skewed profile; the whole search on a log-likelihood known exactly; the table's
names, starts and bounds; the written config is one RunConfig.from_dict takes; and the check's
counts are the intervals of its fits that hold the truth. How often the intervals hold the truth
of 30 simulated logs is a measurement (``csfilter fit --check 30``, quoted in the README), not a
test here: it takes minutes, and the mass's falls short of the 90 % target.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator, Sequence

import numpy as np
import pytest

from csfilter.fit import FITTABLE, TRANSFORMS, FitCell, base_config, log_stats, parse_names
from csfilter.fit.check import CHECK_WORLD, check_logs, check_truth
from csfilter.fit.objective import log_likelihood, run_cell
from csfilter.fit.surface import design_points, fit_quadratic, trust_region_step
from csfilter.params import ConfigError, RunConfig


def _quadratic(d: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, float]:
    a = rng.standard_normal((d, d))
    h = -(a @ a.T + d * np.eye(d))  # negative definite
    g = rng.standard_normal(d)
    return g, h, 3.0


@pytest.mark.parametrize("d", [1, 2, 5])
def test_the_quadratic_fit_recovers_a_known_quadratic_exactly(d: int) -> None:
    rng = np.random.default_rng(d)
    g, h, a = _quadratic(d, rng)
    u = design_points(d)
    y = a + u @ g + 0.5 * np.einsum("ij,jk,ik->i", u, h, u)
    q = fit_quadratic(u, y, np.ones(len(y)))
    # exact data: the least squares is an interpolation up to rounding (1e-9 of the values' scale)
    np.testing.assert_allclose(q.g, g, atol=1e-9)
    np.testing.assert_allclose(q.H, h, atol=1e-9)
    np.testing.assert_allclose(q.a, [a], atol=1e-9)
    np.testing.assert_allclose(q.argmax(), -np.linalg.solve(h, g), atol=1e-9)


def test_the_quadratic_fit_with_noise_and_seed_offsets_is_within_its_stated_error() -> None:
    rng = np.random.default_rng(7)
    d = 3
    g, h, a = _quadratic(d, rng)
    u = np.vstack([design_points(d)] * 3)
    seeds = np.repeat(np.arange(3), len(design_points(d)))
    offsets = np.array([0.0, 5.0, -2.0])  # each seed's common Monte-Carlo error
    sd = 0.05
    errs = []
    for _ in range(200):
        y = a + offsets[seeds] + u @ g + 0.5 * np.einsum("ij,jk,ik->i", u, h, u) + sd * rng.standard_normal(len(u))
        q = fit_quadratic(u, y, np.ones(len(y)), seeds)
        se = np.sqrt(np.diag(q.argmax_cov()))
        errs.append((q.argmax() + np.linalg.solve(h, g)) / se)
    z = np.array(errs)
    # the maximiser's error in units of its delta-method standard error: mean 0, sd 1 within
    # what 200 replicates allow (sd of a mean 0.07, of an sd ≈ 0.05; bounds at about 3 of those)
    assert np.all(np.abs(z.mean(axis=0)) < 0.25)
    assert np.all(np.abs(z.std(axis=0) - 1.0) < 0.2)


def test_the_trust_region_step_maximises_on_the_circle() -> None:
    rng = np.random.default_rng(3)
    for _ in range(20):
        a = rng.standard_normal((2, 2))
        h = a + a.T  # indefinite in general
        g = rng.standard_normal(2)
        r = 0.7
        step = trust_region_step(g, h, r)
        assert np.linalg.norm(step) <= r * (1 + 1e-9)
        # brute force over the disc (its boundary and a grid inside): nothing beats the step
        ang = np.linspace(0, 2 * np.pi, 4001)
        rad = np.linspace(0, r, 201)
        pts = np.array(
            [[rr * np.cos(t), rr * np.sin(t)] for rr in rad[::20] for t in ang[::10]]
            + [[r * np.cos(t), r * np.sin(t)] for t in ang]
        )
        vals = pts @ g + 0.5 * np.einsum("ij,jk,ik->i", pts, h, pts)
        best = step @ g + 0.5 * step @ h @ step
        assert best >= vals.max() - 1e-5


def test_the_design_lies_in_the_unit_ball_and_holds_a_quadratic() -> None:
    for d in range(1, 7):
        u = design_points(d)
        assert np.all(np.linalg.norm(u, axis=1) <= 1 + 1e-12)
        p = 1 + d + d * (d + 1) // 2
        assert len(u) >= p + 2
        x = np.column_stack([np.ones(len(u)), u] + [u[:, j] * u[:, k] for j in range(d) for k in range(j, d)])
        assert np.linalg.matrix_rank(x) == p


@pytest.mark.parametrize("name", sorted(TRANSFORMS))
def test_transforms_round_trip(name: str) -> None:
    t = TRANSFORMS[name]
    for v in (1e-7, 0.003, 1.0, 2.5e4, 1e9):
        assert math.isclose(t.inverse(t.forward(v)), v, rel_tol=1e-12)
        z = t.forward(v)
        eps = 1e-6 * max(1.0, abs(z))
        assert math.isclose(t.derivative(z), (t.inverse(z + eps) - t.inverse(z - eps)) / (2 * eps), rel_tol=1e-5)
    if name == "log":
        with pytest.raises(ValueError):
            t.forward(0.0)


def test_every_fittable_parameter_is_a_schema_field_with_bounds_inside_its_range() -> None:
    from csfilter.params import SCHEMA

    spec = {s.name: s for s in SCHEMA}
    p = RunConfig.from_dict({}).params
    for name, f in FITTABLE.items():
        assert name in spec and spec[name].kind == "float"
        lo, hi = f.bounds(getattr(p, name) or 1.0, p)
        assert 0 < lo < hi if f.transform.name == "log" else lo < hi
        assert spec[name].lo is None or lo >= spec[name].lo
        assert spec[name].hi is None or hi <= spec[name].hi


def test_log_stats_read_the_noise_and_mass_of_a_simulated_log() -> None:
    logs = check_logs(8)
    truth = check_truth()
    stats = [log_stats(t) for t in logs]
    # each from one 400-row log: MAD of ~130–400 differences is good to ~10 %; 1/m from ~110
    # free rows to a few %. Every log within 25 % / 10 %, the mean within 8 % / 3 %.
    sig_o = np.array([s.obs_noise for s in stats])
    sig_r = np.array([s.force_noise for s in stats])
    mass = np.array([s.mass for s in stats])
    assert np.all(np.abs(sig_o / truth["obs_noise"] - 1) < 0.25) and abs(sig_o.mean() / truth["obs_noise"] - 1) < 0.08
    assert (
        np.all(np.abs(sig_r / CHECK_WORLD["ft_noise"] - 1) < 0.25)
        and abs(sig_r.mean() / CHECK_WORLD["ft_noise"] - 1) < 0.08
    )
    assert np.all(np.abs(mass / truth["mass"] - 1) < 0.1) and abs(mass.mean() / truth["mass"] - 1) < 0.03
    assert all(s.has_contact for s in stats)


def test_default_names_follow_the_filter_and_the_log() -> None:
    (log,) = check_logs(1)
    stats = log_stats(log)
    from csfilter.fit import default_names

    assert default_names("nipf", "compliant", stats) == ("obs_noise", "mass", "stiffness", "damping", "input_noise")
    assert default_names("nipf", "rigid", stats) == ("obs_noise", "mass", "input_noise")
    assert default_names("fspf", "rigid", stats) == ("obs_noise", "mass", "ft_likelihood_width", "force_walk_noise")
    assert default_names("sir", "rigid", stats) == ("obs_noise", "mass")
    untouched = type(stats)(**{**stats.__dict__, "has_contact": False})
    assert "stiffness" not in default_names("nipf", "compliant", untouched)


def test_a_bad_fit_name_says_what_is_allowed() -> None:
    with pytest.raises(ConfigError) as e:
        parse_names("obs_noise,bogus", "nipf", "compliant")
    ((path, msg),) = e.value.errors
    assert path == "fit" and "bogus" in msg and "obs_noise, mass, stiffness, damping, input_noise" in msg
    with pytest.raises(ConfigError) as e:
        parse_names("stiffness", "nipf", "rigid")
    assert "does not enter" in e.value.errors[0][1]


def test_the_objective_is_the_runs_own_evidence_and_common_random_numbers_repeat() -> None:
    (log,) = check_logs(1)
    base, _ = base_config(log, None, particles=200)
    cell = FitCell(0, (("obs_noise", 3e-4), ("stiffness", 2e4)), 5)
    a = run_cell(log, base, cell)
    b = run_cell(log, base, cell)
    assert a == b  # the same seed: the same number, to the bit
    # the per-step log_evidence of a run of the same config, summed, is the objective
    from csfilter.runner import Stepper
    from csfilter.scenario import TrajectoryScenario

    cfg = base.replace(params=cell.params, seed=5, traces="all")
    res = Stepper(cfg, TrajectoryScenario(log)).run()
    total = float(np.sum(res.trace("nipf/compliant", "log_evidence")))
    assert math.isclose(a, total, rel_tol=0, abs_tol=1e-9 * abs(total))
    # an unstable point is refused, not run: −inf
    assert run_cell(log, base, FitCell(1, (("stiffness", 5e9),), 0)) == -math.inf
    # the truth explains the log far better than the defaults (K = 1e4 N/m, m = 2 kg, σ_ε = 0.5 N)
    assert log_likelihood(log, base.replace(params=check_truth())) > log_likelihood(log, base) + 100


def test_the_fitted_config_is_a_run_config_and_reruns() -> None:
    from csfilter.fit import FitOptions, fit

    (log,) = check_logs(1)
    known = {k: v for k, v in check_truth().items() if k not in ("obs_noise", "mass")}
    r = fit(log, {"params": known}, names="obs_noise,mass", particles=200, options=FitOptions(replicates=2))
    doc = r.to_json()
    cfg = RunConfig.from_dict(doc["config"])
    assert cfg == r.config
    assert cfg.filters == ("nipf",) and cfg.models == ("compliant",)
    assert cfg.params.obs_noise == pytest.approx(r.estimate["obs_noise"])
    assert set(doc["fit"]["parameters"]) == {"obs_noise", "mass"}
    for n in ("obs_noise", "mass"):
        lo, hi = r.interval[n]
        assert lo < r.estimate[n] < hi
    # the estimates of two well-identified parameters lie near the truth (within 6 of their SEs)
    truth = check_truth()
    for n in ("obs_noise", "mass"):
        assert abs(r.estimate[n] - truth[n]) < 6 * r.se[n]


def test_per_seed_gradients_recover_each_seeds_tilt_and_maximiser() -> None:
    rng = np.random.default_rng(11)
    d = 3
    g, h, a = _quadratic(d, rng)
    u = np.vstack([design_points(d)] * 3)
    seeds = np.repeat(np.arange(3), len(design_points(d)))
    tilt = 0.3 * rng.standard_normal((3, d))  # each seed's smooth Monte-Carlo error, to first order
    offsets = np.array([0.0, 4.0, -1.0])
    y = a + offsets[seeds] + np.einsum("ij,ij->i", u, g + tilt[seeds]) + 0.5 * np.einsum("ij,jk,ik->i", u, h, u)
    q = fit_quadratic(u, y, np.ones(len(y)), seeds, seed_gradients=True)
    assert q.g_seeds is not None
    np.testing.assert_allclose(q.g_seeds, g + tilt, atol=1e-9)
    np.testing.assert_allclose(q.H, h, atol=1e-9)
    np.testing.assert_allclose(q.g, (g + tilt).mean(axis=0), atol=1e-9)
    np.testing.assert_allclose(q.seed_argmax(), -np.linalg.solve(h, (g + tilt).T).T, atol=1e-9)


def test_the_interval_quantile_carries_the_degrees_of_freedom_of_the_monte_carlo_part() -> None:
    from scipy.stats import t as student

    from csfilter.fit.engine import Z95, _quantiles

    se = np.array([1.0, 1.0, 1.0, 1.0])
    se_mc = np.array([0.0, 1.0, math.sqrt(0.5), math.nan])
    q = _quantiles(se, se_mc, 3)
    assert q[0] == Z95 and q[3] == Z95  # no Monte-Carlo part, or none measured: the normal's
    assert q[1] == pytest.approx(student.ppf(0.975, 2))  # all of it from 3 seeds: t with 2 dof
    # half of it: ν = 1² / (0.5²/2) = 8
    assert q[2] == pytest.approx(student.ppf(0.975, 8))
    assert np.all(_quantiles(se, se_mc, 1)[:3] == Z95)


def test_the_profile_interval_is_where_each_side_falls_1_92_nats() -> None:
    from csfilter.fit.engine import _Search
    from csfilter.fit.profile import _LR_DROP

    # a skewed profile: ℓ(t) = −(0.2·t + 0.9·t²) below the estimate, −(−0.1·t + 0.3·t²) above,
    # in standard errors t, with one offset per seed (common random numbers)
    def ell(t: float) -> float:
        return -(0.2 * t + 0.9 * t * t) if t < 0 else -(-0.1 * t + 0.3 * t * t)

    ts = [0.0, 1.0, -1.0, 2.0, -2.0, 3.0, -3.0, 4.0, -4.0]
    offsets = np.array([10.0, -3.0, 0.5])
    ys = [offsets + ell(t) for t in ts]
    (lo, hi), (open_lo, open_hi), _, drop = _Search._profile_curve(ts, ys)
    # each end where ℓ has fallen 1.92 below its value at the estimate, t = 0
    lo_true = (-0.2 - math.sqrt(0.04 + 4 * 0.9 * _LR_DROP)) / (2 * 0.9)
    hi_true = (0.1 + math.sqrt(0.01 + 4 * 0.3 * _LR_DROP)) / (2 * 0.3)
    assert lo == pytest.approx(lo_true, abs=2e-3) and hi == pytest.approx(hi_true, abs=2e-3)
    assert not open_lo and not open_hi
    np.testing.assert_allclose(drop, [-ell(t) for t in ts], atol=1e-12)
    # a side that never falls far enough within the points is open, its end the last point
    flat = [offsets - 0.01 * t * t if t > 0 else offsets + ell(t) for t in ts]
    (_, hi2), (open_lo2, open_hi2), _, _ = _Search._profile_curve(ts, flat)
    assert open_hi2 and hi2 == 4.0 and not open_lo2


def _analytic_executor(
    centre: dict[str, float], cov: np.ndarray, names: tuple[str, ...], jitter: float
) -> Callable[[Sequence[FitCell]], Iterator[tuple[FitCell, float]]]:
    """Cells whose log-likelihood is an exact quadratic in the log parameters, maximal at
    ``centre`` with covariance ``cov``, plus each seed's offset (sd 5 nats) and tilt (moving its
    maximiser by ``jitter`` standard errors): the shape of the filter's Monte-Carlo error under
    common random numbers."""
    prec = np.linalg.inv(cov)
    zc = np.log([centre[n] for n in names])
    sd = np.sqrt(np.diag(cov))

    def execute(cells: Sequence[FitCell]) -> Iterator[tuple[FitCell, float]]:
        for c in cells:
            z = np.log([c.params[n] for n in names]) - zc
            rng = np.random.default_rng(c.seed)
            offset, shift = 5.0 * rng.standard_normal(), jitter * sd * rng.standard_normal(len(names))
            yield c, float(100.0 + offset + (prec @ shift) @ z - 0.5 * z @ prec @ z)

    return execute


def test_a_fit_of_an_exact_quadratic_finds_its_maximum_and_curvature() -> None:
    """The whole search (probes, trust region, settled and replicated designs, the profile) on a
    log-likelihood known exactly: a quadratic in (log σ_o, log m) with a correlation of 0.6 and
    each seed's own offset and small tilt. The estimate is the maximum within its Monte-Carlo
    error, the standard errors the quadratic's own (√ of (−H)⁻¹'s diagonal) within 10 %, and the
    profile interval the Wald one (a quadratic's profile is itself quadratic)."""
    from csfilter.fit import FitOptions, fit

    (log,) = check_logs(1)
    names = ("obs_noise", "mass")
    centre = {"obs_noise": 2.8e-4, "mass": 1.1}
    sd = np.array([0.04, 0.02])
    cov = np.diag(sd) @ np.array([[1.0, 0.6], [0.6, 1.0]]) @ np.diag(sd)
    r = fit(
        log,
        None,
        names=",".join(names),
        particles=50,
        options=FitOptions(replicates=3, profile=True),
        execute=_analytic_executor(centre, cov, names, jitter=0.05),
    )
    assert not r.warnings, r.warnings
    for j, n in enumerate(names):
        assert r.se_z[n] == pytest.approx(sd[j], rel=0.1)
        # the tilt moves each seed's maximiser by ~0.05 SE: the pooled one within 4 of its MC error
        err = math.log(r.estimate[n] / centre[n])
        assert abs(err) < 4 * r.se_mc_z[n] + 1e-3 * sd[j], (n, err, r.se_mc_z[n])
        lo, hi = r.interval[n]
        plo, phi = r.profile_interval(n) or (math.nan, math.nan)
        assert math.log(plo / lo) == pytest.approx(0.0, abs=0.1 * sd[j])
        assert math.log(phi / hi) == pytest.approx(0.0, abs=0.1 * sd[j])


def test_the_check_counts_the_intervals_that_hold_the_truth() -> None:
    """The check's machinery, bounded (2 logs, 2 parameters, the rest at the truth): its counts are
    the intervals of its fits that hold the world's truth, recounted here from the fits it
    reports and the world's own parameters (not from the check's truth table)."""
    from csfilter.fit import FitOptions
    from csfilter.fit.check import coverage

    cov = coverage(
        2, particles=300, names=("obs_noise", "mass"), processes=1, options=FitOptions(replicates=2, profile=True)
    )
    world = {"obs_noise": CHECK_WORLD["obs_noise"], "mass": CHECK_WORLD["mass"]}
    assert cov.truth == world and cov.fitted == 2 and len(cov.fits) == 2
    assert cov.covered_profile is not None
    for n, t in world.items():
        assert cov.covered[n] == sum(f["interval95"][n][0] <= t <= f["interval95"][n][1] for f in cov.fits)
        assert cov.covered_profile[n] == sum(
            f["profile_interval95"][n][0] <= t <= f["profile_interval95"][n][1] for f in cov.fits
        )
    for f in cov.fits:  # each interval is about its estimate
        for n in world:
            assert f["interval95"][n][0] < f["estimate"][n] < f["interval95"][n][1]
    assert "Wald holds it" in cov.table() and "profile holds it" in cov.table()
