"""The F/T sensor model (``ft_model``: the reading is the applied force, or the contact force λ)
and the sensor's bias as an estimated map parameter (``ft_bias_prior``), checked against what is
known to be right: the simulated sensor's definition, an exact Kalman posterior of the bias
before contact (the model is then linear-Gaussian in the state and the bias), and the truth of
simulated runs with the sensor model matched and mismatched.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest

from csfilter.filters import ParticleFilter
from csfilter.params import SCHEMA, ConfigError, Params, RunConfig
from csfilter.runner import run
from csfilter.scenario import simulate

T_CRIT = 3.883  # Student's t, 19 degrees of freedom, two-sided 0.1 %


# --------------------------------------------------------------------------- the schema
def test_the_sensor_fields_are_in_the_schema_and_validated() -> None:
    names = {s.name: s for s in SCHEMA}
    assert names["ft_model"].choices == ("applied", "contact") and names["ft_model"].default == "applied"
    assert names["ft_measures"].default == "world"
    assert names["ft_bias_prior"].default == "known"
    for bad, field in (({"ft_model": "force"}, "ft_model"), ({"ft_measures": "lambda"}, "ft_measures")):
        with pytest.raises(ConfigError) as e:
            RunConfig.from_dict({"params": bad})
        assert field in str(e.value) and "applied" in str(e.value)
    with pytest.raises(ConfigError) as e:
        RunConfig.from_dict({"params": {"ft_bias_prior": "uniform", "ft_bias_prior_lo": 2.0, "ft_bias_prior_hi": 1.0}})
    assert "ft_bias_prior_hi" in str(e.value) and "low < high" in str(e.value)


# --------------------------------------------------------------------------- the truth side
@pytest.mark.parametrize("model", ["rigid", "compliant"])
def test_a_contact_sensor_reads_the_walls_force_over_the_step(model: str) -> None:
    """ft_measures "contact": reading row k is λ over the step k → k+1 (the truth's contact force of
    row k+1) plus the bias; "applied" (the closed-form block's own sensor): the applied force u_k.
    Read in blocks of any size, the look-ahead row changes nothing."""
    base = {"steps": 300, "ft_noise": 0.0, "ft_bias": 0.25, "truth_model": model, "truth_stiffness": 1e4}
    contact = simulate(Params.from_dict({**base, "ft_measures": "contact"}), 1, 0)
    assert contact.contact_force is not None and contact.true_force is not None
    assert contact.contact_force.max() > 1.0  # the palm reaches the wall
    np.testing.assert_array_equal(contact.reading[0, :-1], contact.contact_force[1:] + 0.25)
    applied = simulate(Params.from_dict(base), 1, 0)
    np.testing.assert_array_equal(applied.reading[0], applied.true_force + 0.25)
    # the same rows taken in blocks of 7
    from csfilter.scenario import make_scenario

    stream = make_scenario(Params.from_dict({**base, "ft_measures": "contact"})).stream()
    blocks = [stream.take(7).reading[0] for _ in range(20)]
    np.testing.assert_array_equal(np.concatenate(blocks), contact.reading[0, :140])


# --------------------------------------------------------------------------- the bias, exactly
def _kalman_bias(p: Params, reading: np.ndarray, obs: np.ndarray, obs0: float) -> tuple[float, float]:
    """Posterior mean and std of the F/T bias b after the observations, in NIPF's pre-contact model
    with the bias as a static state: v' = v + h(r − b + ε)/m, x' = x + h·v', o = x' + σ_o·n; the
    filters' priors x ~ N(o_0, σ_x0²), v ~ N(v̄0, σ_v0²), b ~ N(μ_b, σ_b²). Exact (linear-Gaussian)."""
    h, m = p.dt, p.mass
    a = np.array([[1.0, h, -h * h / m], [0.0, 1.0, -h / m], [0.0, 0.0, 1.0]])
    g = np.array([h * h / m, h / m, 0.0])
    q = p.input_noise**2 * np.outer(g, g)
    z = np.array([obs0, p.prior_vel_mean, p.ft_bias_prior_mean])
    cov = np.diag([p.init_pos_spread**2, p.init_vel_spread**2, p.ft_bias_prior_std**2])
    for k in range(obs.size):
        z = a @ z + g * reading[k]
        cov = a @ cov @ a.T + q
        s = cov[0, 0] + p.obs_noise**2
        gain = cov[:, 0] / s
        z = z + gain * (obs[k] - z[0])
        cov = cov - np.outer(gain, cov[0])
    return float(z[2]), math.sqrt(cov[2, 2])


LIU_WEST_WIDTH = 0.10  # how much wider (log std ratio) the Liu–West-moved bias posterior may be


def test_the_bias_posterior_matches_the_exact_one_before_contact() -> None:
    """Before contact NIPF's model with the bias as a static state is linear-Gaussian: its exact
    posterior (a Kalman filter on (x, v, b)) is the reference. The wall is 1 m away (no particle
    touches it). Over 20 data sets the bias-estimating filter's mean is within T·SE of the exact
    mean in units of the exact std, no data set is 4 stds off, and its std is the exact one's
    within T·SE (log ratio)."""
    trials = 20
    p = Params.from_dict(
        {
            "steps": 60,
            "wall": 1.0,
            "wall_prior_mean": 1.0,
            "wall_prior_std": 0.001,
            "ft_bias": 1.0,
            "ft_bias_prior": "normal",
            "ft_bias_prior_mean": 0.0,
            "ft_bias_prior_std": 1.0,
            "particles": 4000,
        }
    )
    traj = simulate(p, trials, 11)
    pf = ParticleFilter("nipf", "rigid", p, seed=3, trial_ids=trials, estimate_map=True)
    pf.initialize(traj.obs[:, 0], traj.reading[:, 0])
    out, _ = pf.step(traj.reading[:, :-1], traj.obs[:, 1:])
    mean = out[:, -1, pf.out_fields.index("ft_bias_mean")]
    std = out[:, -1, pf.out_fields.index("ft_bias_std")]
    assert not pf.contact.any()
    ref = np.array(
        [_kalman_bias(p, traj.reading[t, :-1], traj.obs[t, 1:], float(traj.obs[t, 0])) for t in range(trials)]
    )
    d = (mean - ref[:, 0]) / ref[:, 1]
    r = np.log(std / ref[:, 1])
    assert abs(d.mean()) <= T_CRIT * d.std(ddof=1) / math.sqrt(trials), d
    assert np.abs(d).max() <= 4.0, d
    # The std: never narrower than the exact one beyond the Monte-Carlo error (overconfidence is
    # the failure that matters), and wider by at most LIU_WEST_WIDTH. The Liu–West move the bias
    # row takes at each resampling makes its posterior measurably wider here: log std ratio
    # +0.039 … +0.084 over seeds 3–6 (sd 0.05–0.08 over the 20 data sets) with the Philox streams,
    # +0.041 with the former ones: a systematic few per cent, not noise, which a bound of T·SE alone
    # would accept or refuse by the streams' luck.
    se = r.std(ddof=1) / math.sqrt(trials)
    assert -T_CRIT * se <= r.mean() <= LIU_WEST_WIDTH + T_CRIT * se, r


# --------------------------------------------------------------------------- simulated runs, truth known
def _metrics(filters: list[str], model: str, trials: int = 10, **params: Any) -> dict[str, dict[str, np.ndarray]]:
    cfg = RunConfig.from_dict(
        {
            "kalman": False,
            "traces": "none",
            "filters": filters,
            "models": [model],
            "trials": trials,
            "seed": 0,
            "wall": "estimated",
            "params": params,
        }
    )
    return {f: m for (f, _), m in run(cfg).metrics.items()}


def test_a_biased_sensor_maps_the_wall_away_unless_the_bias_is_estimated() -> None:
    """+1 N F/T bias on the virtual preset (rigid truth and model, 1000 particles, 10 trials): the
    filters that take the reading as the applied force map the wall millimetres away with an
    interval that holds it in no trial (issue 22: 7.8–8.5 mm at its settings; 12.9 / 13.6 mm here);
    with the bias a map row (prior N(0, 2²) N) the wall error falls below 0.1 mm and the bias's
    90 % interval holds the true 1 N in most trials (measured 9 and 10 of 10)."""
    common = {"ft_bias": 1.0, "particles": 1000}
    blind = _metrics(["sir", "nipf"], "rigid", **common)
    aware = _metrics(["sir", "nipf"], "rigid", **common, ft_bias_prior="normal", ft_bias_prior_std=2.0)
    for f in ("sir", "nipf"):
        assert np.mean(blind[f]["wall_error"]) > 5e-3 and np.mean(blind[f]["wall_cover90"]) == 0.0
        assert "ft_bias_error" not in blind[f]
        assert np.mean(aware[f]["wall_error"]) < 1e-4
        assert np.mean(aware[f]["wall_cover90"]) >= 0.7
        assert np.mean(aware[f]["ft_bias_cover90"]) >= 0.7
        assert np.mean(aware[f]["ft_bias_error"]) < 0.1


CONTACT_WORLD = {
    "truth_model": "compliant",
    "truth_stiffness": 1e4,
    "ft_measures": "contact",
    "ft_likelihood_width": 3.0,
    "particles": 1000,
}


def test_the_sensor_model_that_matches_the_sensor_tracks_and_covers_the_wall() -> None:
    """A contact-force sensor (compliant wall, the filters' K and C the truth's). Read as the contact
    force (ft_model "contact"), NIPF tracks to ~0.1 mm and its wall interval covers (measured 10 of
    10, wall error 0.016 mm); read as the applied force (the paper's model), the palm's every
    push is missing from the input and the filter is centimetres off; and a filter that reads an
    applied-force sensor as a contact sensor (ft_model "contact" on ft_measures "applied") is lost
    as well."""
    matched = _metrics(["nipf"], "compliant", **CONTACT_WORLD, ft_model="contact")["nipf"]
    assert np.mean(matched["rmse_pos"]) < 2e-4
    assert np.mean(matched["wall_error"]) < 1e-4
    assert np.mean(matched["wall_cover90"]) >= 0.7
    read_as_applied = _metrics(["nipf"], "compliant", **CONTACT_WORLD)["nipf"]
    assert np.mean(read_as_applied["rmse_pos"]) > 5e-3
    read_as_contact = _metrics(["nipf"], "compliant", **{**CONTACT_WORLD, "ft_measures": "applied"}, ft_model="contact")
    assert np.mean(read_as_contact["nipf"]["rmse_pos"]) > 5e-3


def test_a_logs_input_column_is_the_contact_filters_known_input() -> None:
    """A log with an ``input`` column (the known applied force) runs a contact-model filter exactly
    as the simulation it was written from: the same outputs to the bit; without the column the
    input is 0 and the outputs differ."""
    import io

    from csfilter.runner import Stepper
    from csfilter.scenario import TrajectoryScenario, load_log, log_text

    p = {"steps": 200, "ft_measures": "contact", "ft_model": "contact", "particles": 200}
    cfg = RunConfig.from_dict(
        {"kalman": False, "traces": "none", "filters": ["nipf", "fspf"], "models": ["rigid"], "params": p}
    )
    traj = simulate(cfg.params, 1, 0)
    assert traj.true_force is not None
    with_input = log_text(traj).splitlines()  # the simulation's applied force is the input column
    assert with_input[0] == "time,position,force,contact,input"
    assert [float(r.rsplit(",", 1)[1]) for r in with_input[1:]] == list(map(float, traj.true_force))
    lines = [r.rsplit(",", 1)[0] for r in with_input]  # the same log without the column

    def outputs(text: str) -> dict[tuple[str, str], np.ndarray]:
        stepper = Stepper(cfg, TrajectoryScenario(load_log(io.StringIO(text))))
        adv = stepper.advance(200)
        return adv.outputs

    direct = Stepper(cfg, TrajectoryScenario(traj)).advance(200).outputs
    logged = outputs("\n".join(with_input) + "\n")
    blind = outputs("\n".join(lines) + "\n")
    for pair in direct:
        np.testing.assert_array_equal(logged[pair], direct[pair])
        assert not np.array_equal(blind[pair], direct[pair])


def test_the_bias_posterior_through_contact_agrees_with_a_grid_of_known_bias_filters() -> None:
    """Through the contact (160 steps, onset at row 100, rigid wall; the wall's prior 10 µm wide),
    the reference is a grid over the bias of known-wall, known-bias filters (the engine's path
    that carries no map, on r − g): p(g | data) ∝ prior(g)·Ẑ(g), Ẑ their evidence estimate
    (unbiased; 500 particles each), as tests/engine/map_reference.py does for the wall. The grid
    spans the exact pre-contact posterior ± 8 std. Over 20 data sets the bias-estimating filter
    (2000 particles) agrees in mean (in reference stds) and std within T·SE, no set 4 stds off
    (measured: d = −0.001 ± 0.29, |d| ≤ 0.79; log std ratio 0.065 ± 0.108)."""
    trials = 20
    p = Params.from_dict(
        {
            "steps": 160,
            "wall": 0.02,
            "wall_prior_mean": 0.02,
            "wall_prior_std": 1e-5,
            "ft_bias": 1.0,
            "ft_bias_prior": "normal",
            "ft_bias_prior_mean": 0.5,
            "ft_bias_prior_std": 0.5,
            "particles": 2000,
        }
    )
    traj = simulate(p, trials, 21)
    onset = traj.onset_row
    assert onset == 100
    pf = ParticleFilter("nipf", "rigid", p, seed=3, trial_ids=trials, estimate_map=True)
    pf.initialize(traj.obs[:, 0], traj.reading[:, 0])
    out, _ = pf.step(traj.reading[:, :-1], traj.obs[:, 1:])
    assert pf.contact.mean() > 0.9  # the particles are on the wall at the end
    mean = out[:, -1, pf.out_fields.index("ft_bias_mean")]
    std = out[:, -1, pf.out_fields.index("ft_bias_std")]
    known = p.replace(particles=500)
    d, r = np.empty(trials), np.empty(trials)
    for t in range(trials):
        pre_mean, pre_std = _kalman_bias(
            p, traj.reading[t, : onset - 5], traj.obs[t, 1 : onset - 4], float(traj.obs[t, 0])
        )
        grid = pre_mean + pre_std * np.linspace(-8.0, 8.0, 81)
        log_z = np.empty(grid.size)
        for k, g in enumerate(grid):
            f = ParticleFilter("nipf", "rigid", known, seed=10_000, trial_ids=[t])
            f.initialize(traj.obs[t : t + 1, 0], traj.reading[t : t + 1, 0] - g)
            o, _ = f.step(traj.reading[t : t + 1, :-1] - g, traj.obs[t : t + 1, 1:])
            log_z[k] = o[0, :, f.out_fields.index("log_evidence")].sum()
        lp = log_z - 0.5 * ((grid - p.ft_bias_prior_mean) / p.ft_bias_prior_std) ** 2
        w = np.exp(lp - lp.max())
        w /= w.sum()
        assert w[:3].sum() + w[-3:].sum() < 1e-3  # the grid holds the posterior
        g_mean = float((w * grid).sum())
        g_std = math.sqrt(float((w * (grid - g_mean) ** 2).sum()))
        d[t] = (mean[t] - g_mean) / g_std
        r[t] = math.log(std[t] / g_std)
    assert abs(d.mean()) <= T_CRIT * d.std(ddof=1) / math.sqrt(trials), d
    assert np.abs(d).max() <= 4.0, d
    # The std: never narrower than the exact one beyond the Monte-Carlo error (overconfidence is
    # the failure that matters), and wider by at most LIU_WEST_WIDTH. The Liu–West move the bias
    # row takes at each resampling makes its posterior measurably wider here: log std ratio
    # +0.039 … +0.084 over seeds 3–6 (sd 0.05–0.08 over the 20 data sets) with the Philox streams,
    # +0.041 with the former ones: a systematic few per cent, not noise, which a bound of T·SE alone
    # would accept or refuse by the streams' luck.
    se = r.std(ddof=1) / math.sqrt(trials)
    assert -T_CRIT * se <= r.mean() <= LIU_WEST_WIDTH + T_CRIT * se, r
