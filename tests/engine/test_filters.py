"""The particle filters: agreement with the Kalman filter, determinism, batching, robustness."""

from __future__ import annotations

import numpy as np
import pytest

from csfilter import (
    FILTER_NAMES,
    MODEL_NAMES,
    OUT_FIELDS,
    KalmanFilter,
    Params,
    ParticleFilter,
    RunConfig,
    Stepper,
    simulate,
)
from csfilter._kernels.step import _pjpf_distance
from csfilter.scenario import SimulatedScenario

F = {name: i for i, name in enumerate(OUT_FIELDS)}


def _free_motion(n: int, seed: int, steps: int = 300) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """NIPF and KF on a run that never reaches the wall: returns pf mean, kf mean, kf std (steps,)."""
    p = Params.from_dict({"wall": 10.0, "steps": steps, "particles": n})
    traj = simulate(p, trials=1, seed=seed)
    pf = ParticleFilter("nipf", "rigid", p, seed=seed)
    pf.initialize(traj.obs[:, 0], traj.reading[:, 0])
    out, _ = pf.step(traj.reading[:, :-1], traj.obs[:, 1:])
    kf = KalmanFilter(p)
    kf.initialize(traj.obs[:, 0])
    kout = kf.step(traj.reading[:, :-1], traj.obs[:, 1:])
    assert not out[0, :, F["confidence"]].any()  # truly free motion
    return out[0], kout[0, :, 0], kout[0, :, 2]


def test_nipf_matches_kalman_in_free_motion_within_monte_carlo_error() -> None:
    """Same linear-Gaussian model (Q = σ_ε² B Bᵀ), so the NIPF posterior converges to the KF's.

    The Monte Carlo error of a weighted mean is ≈ σ_post / sqrt(ESS), with ESS ≥ N/2 between
    resamplings and path dependence inflating it a few times: for N = 4000 that is ≈ 0.02–0.07
    σ_KF. We require the RMS over 300 steps and 3 seeds of (pf − kf)/σ_KF ≤ 0.1, and that it
    shrinks like 1/sqrt(N): going from N = 250 to 4000 (16×) must reduce it by more than 2×
    (4× expected), which a biased filter could not do.
    """
    dev = {}
    for n in (250, 4000):
        z = []
        for seed in range(3):
            out, kx, ks = _free_motion(n, seed)
            z.append((out[:, F["mean_x"]] - kx) / ks)
            # the posterior spread agrees too (distribution, not only the mean): within 15 %
            if n == 4000:
                ratio = out[50:, F["std_x"]] / ks[50:]
                assert 0.85 < np.median(ratio) < 1.15
        dev[n] = float(np.sqrt(np.mean(np.square(z))))
    assert dev[4000] <= 0.1, dev
    assert dev[250] / dev[4000] > 2.0, dev


def test_same_seed_is_bit_identical_and_seeds_differ() -> None:
    cfg = RunConfig.from_dict({"trials": 2, "params": {"steps": 200}, "traces": "all"})
    a = Stepper(cfg).run()
    b = Stepper(cfg).run()
    for name in a.traces["every"]:
        np.testing.assert_array_equal(a.traces["every"][name], b.traces["every"][name])
    c = Stepper(cfg.replace(seed=1)).run()
    assert not np.array_equal(a.traces["every"]["nipf/rigid"], c.traces["every"]["nipf/rigid"])


def test_block_size_and_threads_do_not_change_results() -> None:
    cfg = RunConfig.from_dict({"trials": 3, "params": {"steps": 120, "resampling": "stratified"}, "kalman": False})
    whole = Stepper(cfg).advance(120)
    s = Stepper(cfg)
    parts = [s.advance(k) for k in (1, 1, 7, 50, 61)]
    for pair, out in whole.outputs.items():
        np.testing.assert_array_equal(np.concatenate([p.outputs[pair] for p in parts], axis=1), out)
    # the multi-threaded kernel gives the same bits as the serial one
    p = cfg.params
    traj = simulate(p, trials=3, seed=0)
    res = []
    for parallel in (False, True):
        pf = ParticleFilter("pjpf", "compliant", p, trial_ids=3, parallel=parallel)
        pf.initialize(traj.obs[:, 0], traj.reading[:, 0])
        res.append(pf.step(traj.reading[:, :-1], traj.obs[:, 1:])[0])
    np.testing.assert_array_equal(res[0], res[1])


def test_batch_equals_trials_run_one_by_one() -> None:
    cfg = RunConfig.from_dict({"trials": 4, "params": {"steps": 150}, "traces": "all"})
    batch = Stepper(cfg).run()
    for k in range(4):
        single = Stepper(cfg, SimulatedScenario(cfg.params, cfg.seed, [k]), traces="all").run()
        for name in batch.traces["every"]:
            np.testing.assert_array_equal(batch.traces["every"][name][k], single.traces["every"][name][0])
        for pair, m in batch.metrics.items():
            for key, values in m.items():
                np.testing.assert_array_equal(values[k : k + 1], single.metrics[pair][key])


def test_filter_results_do_not_depend_on_which_other_filters_run() -> None:
    both = Stepper(RunConfig.from_dict({"params": {"steps": 100}, "traces": "all"})).run()
    alone = Stepper(
        RunConfig.from_dict({"params": {"steps": 100}, "filters": ["fspf"], "models": ["compliant"], "traces": "all"})
    ).run()
    np.testing.assert_array_equal(both.traces["every"]["fspf/compliant"], alone.traces["every"]["fspf/compliant"])


@pytest.mark.parametrize("variant", FILTER_NAMES)
@pytest.mark.parametrize("model", MODEL_NAMES)
def test_every_filter_runs_and_reports_sane_diagnostics(variant: str, model: str) -> None:
    p = Params.from_dict({"steps": 300})
    traj = simulate(p, seed=1)
    pf = ParticleFilter(variant, model, p, seed=1)
    pf.initialize(traj.obs[:, 0], traj.reading[:, 0])
    out, snap = pf.step(traj.reading[:, :-1], traj.obs[:, 1:], snapshot=True)
    assert np.all(np.isfinite(out))
    conf = out[0, :, F["confidence"]]
    assert np.all((conf >= 0) & (conf <= 1 + 1e-12))
    ess = out[0, :, F["ess"]]
    assert np.all((ess >= 1 - 1e-9) & (ess <= p.particles + 1e-9))
    np.testing.assert_allclose(pf.weights.sum(axis=1), 1.0, rtol=1e-12)
    assert snap is not None and snap.shape == (1, 300, p.particles, 4)
    np.testing.assert_allclose(snap[0, :, :, 2].sum(axis=1), 1.0, rtol=1e-12)
    # confidence is the weight of the particles in contact
    np.testing.assert_allclose((snap[0, :, :, 2] * snap[0, :, :, 3]).sum(axis=1), conf, rtol=1e-12, atol=1e-15)
    # pre-contact tracking within a few observation-noise widths of the truth (virtual preset)
    onset = traj.onset_row
    assert onset is not None
    err = out[0, : onset - 1, F["mean_x"]] - traj.true_x[1:onset]
    assert np.sqrt(np.mean(err**2)) < 2 * p.obs_noise


def test_constraint_respecting_filters_never_penetrate_the_rigid_wall() -> None:
    p = Params.from_dict({"steps": 400})
    traj = simulate(p, seed=2)
    for variant in ("sir", "nipf", "fspf"):
        pf = ParticleFilter(variant, "rigid", p, seed=2)
        pf.initialize(traj.obs[:, 0], traj.reading[:, 0])
        _, snap = pf.step(traj.reading[:, :-1], traj.obs[:, 1:], snapshot=True)
        assert snap is not None
        assert snap[..., 0].max() <= p.wall + 1e-12
    pf = ParticleFilter("nspf", "rigid", p, seed=2)
    pf.initialize(traj.obs[:, 0], traj.reading[:, 0])
    _, snap = pf.step(traj.reading[:, :-1], traj.obs[:, 1:], snapshot=True)
    assert snap is not None and snap[..., 0].max() > p.wall  # state noise does push particles through


def test_vanished_weights_are_reset_not_nan() -> None:
    p = Params.from_dict({"steps": 20})
    traj = simulate(p, seed=0)
    obs = traj.obs.copy()
    obs[0, 10] = 1e200  # ((o − x)/σ)² overflows: every log-weight becomes −inf
    obs[0, 15] = p.wall - 1.0  # 2000 σ away from every particle: each likelihood underflows float64
    for variant in FILTER_NAMES:
        pf = ParticleFilter(variant, "rigid", p)
        pf.initialize(obs[:, 0], traj.reading[:, 0])
        out, _ = pf.step(traj.reading[:, :-1], obs[:, 1:])
        assert np.all(np.isfinite(out[..., : len(OUT_FIELDS)])), variant
        assert out[0, 9, F["reset"]] == 1 and out[0, :, F["reset"]].sum() == 1
        assert out[0, 14, F["lost"]] == 1
        # the evidence of the impossible observation is exactly 0 (log −inf), of the lost one tiny
        log_ev = out[0, :, pf.out_fields.index("log_evidence")]
        assert log_ev[9] == -np.inf and np.isfinite(np.delete(log_ev, 9)).all() and log_ev[14] < -1e5
        assert np.all(np.isfinite(pf.log_weights))
        np.testing.assert_allclose(pf.weights.sum(), 1.0, rtol=1e-12)


def test_missing_observations_only_predict() -> None:
    p = Params.from_dict({"steps": 50})
    traj = simulate(p, seed=0)
    obs = traj.obs.copy()
    obs[0, 1:] = np.nan
    pf = ParticleFilter("sir", "rigid", p)
    pf.initialize(obs[:, 0], traj.reading[:, 0])
    out, _ = pf.step(traj.reading[:, :-1], obs[:, 1:])
    assert np.all(out[0, :, F["resampled"]] == 0)
    np.testing.assert_allclose(out[0, :, F["ess"]], p.particles)


def test_pjpf_distance_to_the_complementarity_set() -> None:
    h, m, wall, k = 0.002, 2.0, 0.05, 1e4
    assert _pjpf_distance(wall - 1e-3, 0.0, False, h, m, wall, k) == 0.0  # free, no force
    assert _pjpf_distance(wall, 5.0, False, h, m, wall, k) == 0.0  # on the wall, pushing
    assert _pjpf_distance(wall + 2e-4, 5.0, False, h, m, wall, k) == pytest.approx(2e-4)  # penetrating
    # off the wall yet feeling a force: the nearer of the gap and the force's displacement λh²/m
    assert _pjpf_distance(wall - 1e-3, 5.0, False, h, m, wall, k) == pytest.approx(5.0 * h * h / m)
    # compliant: resting at the penetration λ/K that the spring explains is on the set
    assert _pjpf_distance(wall + 5.0 / k, 5.0, True, h, m, wall, k) == pytest.approx(0.0, abs=1e-15)


def test_unknown_names_are_rejected() -> None:
    p = Params()
    with pytest.raises(ValueError, match="unknown filter 'ekf'; allowed: sir, nipf"):
        ParticleFilter("ekf", "rigid", p)
    with pytest.raises(ValueError, match="unknown model 'soft'"):
        ParticleFilter("sir", "soft", p)


def test_metrics_do_not_depend_on_how_steps_are_split() -> None:
    """A live session (one row at a time) and a batch run give bit-identical metrics."""
    cfg = RunConfig.from_dict({"trials": 5, "params": {"steps": 300}, "traces": "none"})
    whole = Stepper(cfg).run()
    s = Stepper(cfg)
    for k in (1, 1, 157, 3):
        s.advance(k)
    split = s.run()
    for pair, m in whole.metrics.items():
        for key, values in m.items():
            np.testing.assert_array_equal(values, split.metrics[pair][key], err_msg=f"{pair} {key}")
    assert whole.kalman_metrics is not None and split.kalman_metrics is not None
    for key, values in whole.kalman_metrics.items():
        np.testing.assert_array_equal(values, split.kalman_metrics[key])


def test_unique_counts_distinct_lineages_which_for_sir_are_distinct_particles() -> None:
    """SIR under a biased sensor collapses to few distinct particles (paper, Fig. 4)."""
    p = RunConfig.from_dict({"preset": "physical-like", "params": {"steps": 250}}).params
    traj = simulate(p, seed=0)
    pf = ParticleFilter("sir", "rigid", p)
    pf.initialize(traj.obs[:, 0], traj.reading[:, 0])
    counts = []
    for k in range(250):
        out, _ = pf.step(traj.reading[:, k : k + 1], traj.obs[:, k + 1 : k + 2])
        counts.append(out[0, 0, F["unique"]])
        # deterministic transition: copies never separate, so lineages = distinct states
        assert out[0, 0, F["unique"]] == np.unique(np.stack([pf.x[0], pf.v[0]]), axis=1).shape[1]
        assert np.unique(pf.lineage[0]).size == out[0, 0, F["unique"]]
    assert counts[0] >= 50 and counts[-1] <= 5  # from dozens of lineages after the first step to a handful
    assert np.all(np.diff(counts) <= 0)  # lineages only die out


def _run_pair(variant: str, model: str, preset: str = "virtual", **params: object) -> np.ndarray:
    cfg = RunConfig.from_dict({"preset": preset, "params": {"steps": 250, **params}})
    traj = simulate(cfg.params, trials=2, seed=4)
    pf = ParticleFilter(variant, model, cfg.params, seed=4, trial_ids=2)
    pf.initialize(traj.obs[:, 0], traj.reading[:, 0])
    out, _ = pf.step(traj.reading[:, :-1], traj.obs[:, 1:])
    return out


def test_fspf_likelihood_width_and_nipf_input_noise_are_separate_parameters() -> None:
    # σ_ε used to be NIPF's input noise, FSPF's F/T likelihood width and FSPF's prior force spread
    # at once. Each now moves only its own filter: the other filters' outputs stay bit-identical.
    base = {f: _run_pair(f, "rigid", "physical-like") for f in ("nipf", "fspf", "nspf")}
    wide_r = {f: _run_pair(f, "rigid", "physical-like", ft_likelihood_width=2.0) for f in base}
    wide_e = {f: _run_pair(f, "rigid", "physical-like", input_noise=2.0) for f in base}
    wide_u = {f: _run_pair(f, "rigid", "physical-like", init_force_spread=2.0) for f in base}
    assert not np.array_equal(base["fspf"], wide_r["fspf"])
    assert not np.array_equal(base["fspf"], wide_u["fspf"])
    assert not np.array_equal(base["nipf"], wide_e["nipf"])
    np.testing.assert_array_equal(base["fspf"], wide_e["fspf"])
    for f in ("nipf", "nspf"):
        np.testing.assert_array_equal(base[f], wide_r[f])
        np.testing.assert_array_equal(base[f], wide_u[f])
    np.testing.assert_array_equal(base["nspf"], wide_e["nspf"])
    # a wider F/T likelihood lets FSPF's force state absorb more of the +1 N bias: its mean force
    # estimate ends closer to the true 2 N hold force than the biased 3 N reading (mean of 2 trials)
    u_end = {k: float(v["fspf"][:, -50:, F["mean_u"]].mean()) for k, v in (("base", base), ("wide", wide_r))}
    assert u_end["wide"] < u_end["base"]


def test_prior_spreads_and_means_are_the_filters_not_the_truths() -> None:
    # 20 000 particles: the sample mean of N(v̄0, σ_v0) is within 4 σ/√N of v̄0 (a 6e-5 chance to fail).
    n = 20_000
    p = Params.from_dict(
        {"prior_vel_mean": 0.3, "init_vel_spread": 0.05, "init_force_spread": 0.7, "v0": -0.2, "particles": n}
    )
    for variant in ("nipf", "fspf"):
        pf = ParticleFilter(variant, "rigid", p, seed=1)
        pf.initialize(np.array([0.0]), np.array([1.5]))
        assert abs(pf.v.mean() - 0.3) < 4 * 0.05 / np.sqrt(n)
        assert pf.v.std() == pytest.approx(0.05, rel=0.03)  # 3 % ≫ the 0.5 % sampling error of a std
        if variant == "fspf":
            assert abs(pf.u.mean() - 1.5) < 4 * 0.7 / np.sqrt(n)
            assert pf.u.std() == pytest.approx(0.7, rel=0.03)
        else:
            assert np.all(pf.u == 1.5)  # NIPF's force is the reading; no prior spread
    kf = KalmanFilter(p)
    kf.initialize(np.array([0.0]))
    assert kf.mean[0, 1] == 0.3


def test_pjpf_gap_reading_penalises_a_particle_resting_on_the_compliant_wall() -> None:
    h, m, wall, k = 0.002, 2.0, 0.05, 1e4
    # the direct gap: resting at the penetration λ/K is a distance λ/K from the set
    assert _pjpf_distance(wall + 5.0 / k, 5.0, False, h, m, wall, k) == pytest.approx(5.0 / k)
    # the filter: with the rigid model the reading is irrelevant (bit-identical), with the
    # compliant model the gap reading changes the weights after contact, not before
    rigid = [_run_pair("pjpf", "rigid", pjpf_distance=d) for d in ("spring", "gap")]
    np.testing.assert_array_equal(rigid[0], rigid[1])
    spring, gap = (_run_pair("pjpf", "compliant", pjpf_distance=d) for d in ("spring", "gap"))
    onset = simulate(Params.from_dict({"steps": 250})).onset_row
    assert onset is not None
    # before the first particle nears the wall the two readings agree to the bit
    np.testing.assert_array_equal(spring[:, : onset - 40], gap[:, : onset - 40])
    assert not np.array_equal(spring[:, onset:], gap[:, onset:])
