"""The baseline detectors (csfilter.baselines): each on a hand-made trace with a known answer, the
IMM against FilterPy's IMMEstimator, the tuning on trials that are never scored, and the
detectors in every result (metrics, scores, traces, the run field)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from csfilter import scenario as scenario_mod
from csfilter._streams import TUNING
from csfilter.baselines import BASELINES, Baseline, Context, register
from csfilter.baselines import tuning as tuning_mod
from csfilter.baselines.bank import BASELINE_FIELDS, BASELINE_METRICS
from csfilter.baselines.imm import ImmModel
from csfilter.params import ConfigError, RunConfig
from csfilter.runner import Stepper, run
from csfilter.scenario import SimulatedScenario, TrajectoryScenario, simulate

H = 0.002


def _ctx(**kw: object) -> Context:
    base = dict(
        dt=H,
        wall=0.05,
        threshold=0.5,
        mass=2.0,
        input_noise=0.5,
        obs_noise=5e-4,
        init_pos_spread=1e-3,
        init_vel_spread=1e-2,
        prior_vel_mean=0.0,
        obs_scale=5e-4,
        ft_scale=0.1,
        ft_levels=tuple(np.linspace(0, 2, 20)),
    )
    base.update(kw)
    return Context(**base)  # type: ignore[arg-type]


def _run_lane(
    name: str,
    settings: dict[str, float],
    obs: np.ndarray,
    reading: np.ndarray,
    ctx: Context | None = None,
    roc: np.ndarray | None = None,
):  # type: ignore[no-untyped-def]
    """The lane on one trial: row 0 initialises, then rows 1 … (obs[1:], reading[1:] as the step's inputs)."""
    ctx = ctx or _ctx()
    det = BASELINES[name]
    lane = det.lane(det.calibrate(settings, None, ctx), ctx, 1, roc)
    lane.initialize(obs[:1], reading[:1])
    return lane.step(reading[None, 1:], obs[None, 1:])


# --------------------------------------------------------------------------- each detector, by hand
def test_position_threshold_without_smoothing_is_the_gap_test() -> None:
    obs = np.array([0.040, 0.045, 0.0485, 0.0491, 0.0502, 0.0489, 0.0495, 0.030])
    out = _run_lane("position", {"distance": 0.001, "smoothing": 0.0}, obs, np.zeros(8))
    # contact when obs ≥ 0.05 − 0.001 = 0.049
    np.testing.assert_array_equal(out.confidence[0], [0, 0, 1, 1, 0, 1, 0])
    np.testing.assert_allclose(out.score[0], obs[1:] - 0.049, atol=1e-15)
    np.testing.assert_array_equal(out.mean_x[0], obs[1:])


def test_position_threshold_smooths_with_the_stated_moving_average() -> None:
    obs = np.array([0.0, 1.0, 1.0, 1.0, np.nan, 1.0])
    tau = 2 * H
    out = _run_lane("position", {"distance": 0.0, "smoothing": tau, "wall": 0.5}, obs, np.zeros(6))
    a = 1 - math.exp(-H / tau)
    m, want = 0.0, []
    for o in obs[1:]:
        if not math.isnan(o):
            m += a * (o - m)
        want.append(m)
    np.testing.assert_allclose(out.mean_x[0], want, rtol=1e-15)
    np.testing.assert_array_equal(out.confidence[0], np.array(want) >= 0.5)


def test_position_threshold_calibrates_an_estimated_wall_from_the_tuning_data() -> None:
    det = BASELINES["position"]
    obs = np.array([[0.0, 0.02, 0.051, 0.049], [0.0, 0.02, 0.047, 0.050]])
    data = tuning_mod.TuneData(obs, np.zeros_like(obs), np.zeros(4, bool), H)
    got = det.calibrate({"distance": 0.0, "smoothing": 0.0}, data, _ctx(wall=None))
    assert got["wall"] == pytest.approx(np.median([0.051, 0.050]))  # each trial's furthest, their median
    assert det.calibrate({"distance": 0.0, "smoothing": 0.0}, data, _ctx())["wall"] == 0.05  # known wall


def test_force_threshold() -> None:
    reading = np.array([1.0, 1.0, 1.0, 3.0, 3.0, 1.0, 1.0])
    out = _run_lane("force", {"threshold": 2.0, "smoothing": 0.0}, np.zeros(7), reading)
    np.testing.assert_array_equal(out.confidence[0], [0, 0, 1, 1, 0, 0])
    np.testing.assert_allclose(out.score[0], reading[1:] - 2.0)
    assert out.mean_x is None


def test_cusum_detects_a_step_up_and_back_down() -> None:
    # 0 N for 10 rows, 2 N for 10, 0 N again; δ = 0.5 N (δ/2 = 0.25), a slow reference
    reading = np.r_[np.zeros(10), np.full(10, 2.0), np.zeros(10)]
    # h = 1.5 N: one sample of the step (2 − 0 − 0.25 = 1.75) declares it, the level becomes 2 N,
    # and one sample of the fall (2 − 0 − 0.25) releases it: the state is the step itself
    out = _run_lane("cusum", {"drift": 0.5, "threshold": 1.5, "reference_time": 100.0}, np.zeros(30), reading)
    np.testing.assert_array_equal(out.confidence[0], (reading[1:] > 1).astype(float))
    # h = 3 N: two samples each (1.75 + 1.75 = 3.5 ≥ 3), one row late in both directions
    out = _run_lane("cusum", {"drift": 0.5, "threshold": 3.0, "reference_time": 100.0}, np.zeros(30), reading)
    want = np.zeros(29)
    want[10:20] = 1  # declared at the step's second sample (row 11), released at the fall's second (row 21)
    np.testing.assert_array_equal(out.confidence[0], want)
    # the score is g − h out of contact, h − g in contact: ≥ 0 exactly in contact
    np.testing.assert_array_equal(out.score[0] >= 0, want == 1)
    assert out.score[0][9] == pytest.approx(1.75 - 3.0)  # row 10 (index 9): the first sample of the step


def test_cusum_reference_follows_a_slow_drift_without_alarming() -> None:
    # a 0.5 N/s drift over 1 s: far below δ per sample, followed by the reference
    reading = 0.5 * np.arange(500) * H + 1.0
    out = _run_lane("cusum", {"drift": 0.2, "threshold": 1.0, "reference_time": 0.05}, np.zeros(500), reading)
    assert out.confidence.max() == 0.0


def test_imm_rises_when_a_moving_palm_stops() -> None:
    # a palm moving at 0.3 m/s that stops dead at row 100 (no noise): the held mode takes over
    x = np.minimum(np.arange(200) * H * 0.3, 100 * H * 0.3)
    ctx = _ctx(obs_noise=1e-4)
    out = _run_lane("imm", {"touch_prob": 1e-3, "lift_prob": 1e-4, "held_noise": 1e-6}, x, np.zeros(200), ctx)
    conf = out.confidence[0]
    assert conf[20:99].max() < 0.05 and conf[110:].min() > 0.95


@pytest.mark.parametrize("missing", [False, True])
def test_imm_equals_filterpy_imm_estimator(missing: bool) -> None:
    # The same two models, prior, transition matrix and data in FilterPy's IMMEstimator (the
    # oracle): mode probabilities and mixed states agree to 1e-9 relative (FilterPy updates P in
    # Joseph form and inverts S; the IMM here uses the equivalent (I − KH)P and divides).
    filterpy = pytest.importorskip("filterpy.kalman")
    p = RunConfig.from_dict({"preset": "physical-like-bouncing", "params": {"steps": 400}}).params
    traj = simulate(p, 1, 3)
    ctx = _ctx(obs_noise=p.obs_noise, input_noise=p.input_noise, mass=p.mass, init_pos_spread=p.init_pos_spread)
    settings = {"touch_prob": 0.01, "lift_prob": 0.05, "held_noise": 2e-5}
    obs = traj.obs[0].copy()
    if missing:
        obs[300:310] = np.nan  # FilterPy keeps μ on a missing observation; compare before it only
    model = ImmModel(settings, ctx)
    kfs = []
    for j in range(2):
        kf = filterpy.KalmanFilter(dim_x=2, dim_z=1, dim_u=1)
        kf.F, kf.B, kf.Q, kf.H, kf.R = model.F[j], model.B[j], model.Q[j], model.H, model.R
        kf.x = np.array([[obs[0]], [model.prior_v]])
        kf.P = model.prior_P.copy()
        kfs.append(kf)
    ref = filterpy.IMMEstimator(kfs, [0.5, 0.5], model.trans)
    out = _run_lane("imm", settings, obs, traj.reading[0], ctx)
    stop = 299 if missing else obs.size - 1
    for k in range(1, stop + 1):
        ref.predict(np.array([[traj.reading[0][k]]]))  # the reading the helper feeds at row k
        ref.update(np.array([[obs[k]]]))
        assert out.confidence[0, k - 1] == pytest.approx(ref.mu[1], rel=1e-9, abs=1e-12), k
        assert out.mean_x[0, k - 1] == pytest.approx(ref.x[0, 0], rel=1e-9), k
        assert out.mean_v[0, k - 1] == pytest.approx(ref.x[1, 0], rel=1e-9, abs=1e-12), k
    assert 0.0 < out.confidence[0, :stop].min() < 0.1 and out.confidence[0, :stop].max() > 0.9


def test_the_imm_handles_a_missing_observation_by_its_prediction() -> None:
    x = np.linspace(0, 0.01, 40)
    x[10:15] = np.nan
    out = _run_lane("imm", BASELINES["imm"].defaults(_ctx()), x, np.zeros(40))
    assert np.all(np.isfinite(out.confidence)) and np.all(np.isfinite(out.mean_x))


# --------------------------------------------------------------------------- tuning on unscored trials
def test_tuning_simulates_only_unscored_trials(monkeypatch: pytest.MonkeyPatch) -> None:
    built: list[np.ndarray] = []
    real = scenario_mod.make_scenario

    def spy(params, seed, trial_ids):  # type: ignore[no-untyped-def]
        built.append(np.atleast_1d(np.asarray(trial_ids)))
        return real(params, seed, trial_ids)

    monkeypatch.setattr(tuning_mod, "make_scenario", spy)
    tuning_mod.clear_cache()

    class Scored(SimulatedScenario):
        """The scored scenario: its data may be streamed once, by the run itself."""

        streams = 0

        def stream(self):  # type: ignore[no-untyped-def]
            Scored.streams += 1
            assert Scored.streams == 1, "the scored trials' data were read twice"
            return super().stream()

    cfg = RunConfig.from_dict({"trials": 3, "seed": 11, "filters": ["nipf"], "models": ["rigid"]})
    res = Stepper(cfg, Scored(cfg.params, cfg.seed, cfg.trials)).run()
    assert Scored.streams == 1
    assert len(built) == 1
    ids = built[0]
    assert ids.min() >= TUNING and not set(ids.tolist()) & set(range(cfg.trials))
    assert res.baselines["tuning"]["trial_ids"] == ids.tolist()
    assert res.baselines["tuning"]["data"] == "simulated" and not res.baselines["tuning"]["in_sample"]
    # every detector was tuned, on the stated number of trials
    assert len(ids) == tuning_mod.tuning_rows(cfg.params.steps)[0]
    for name, d in res.baselines["detectors"].items():
        assert d["source"] == "tuned" and d["candidates"] > 1, name


def test_tuned_settings_do_not_depend_on_the_number_of_scored_trials() -> None:
    one = run(RunConfig.from_dict({"trials": 1, "seed": 5, "filters": ["nipf"], "models": ["rigid"]}))
    five = run(RunConfig.from_dict({"trials": 5, "seed": 5, "filters": ["nipf"], "models": ["rigid"]}))
    for n in BASELINES:
        assert one.baselines["detectors"][n]["settings"] == five.baselines["detectors"][n]["settings"]
        for k, v in one.baseline_metrics[n].items():  # trial 0 alone is trial 0 of the batch
            np.testing.assert_array_equal(v[0], five.baseline_metrics[n][k][0], err_msg=f"{n} {k}")


def test_given_knobs_are_kept_and_a_fully_given_detector_needs_no_tuning(monkeypatch: pytest.MonkeyPatch) -> None:
    called: list[object] = []
    monkeypatch.setattr(tuning_mod, "make_scenario", lambda *a: called.append(a))
    tuning_mod.clear_cache()
    cfg = RunConfig.from_dict(
        {
            "trials": 2,
            "filters": ["nipf"],
            "models": ["rigid"],
            "baselines": ["force", "cusum"],
            "baseline_params": {
                "force": {"threshold": 2.5, "smoothing": 0.01},
                "cusum": {"drift": 0.2, "threshold": 1.0, "reference_time": 0.2},
            },
        }
    )
    res = run(cfg)
    assert called == []
    d = res.baselines["detectors"]
    assert d["force"]["settings"] == {"threshold": 2.5, "smoothing": 0.01} and d["force"]["source"] == "given"
    assert d["cusum"]["settings"]["threshold"] == 1.0 and d["cusum"]["source"] == "given"
    assert res.baselines["tuning"]["data"] == "none"


def test_a_partly_given_detector_tunes_only_the_rest() -> None:
    cfg = RunConfig.from_dict(
        {
            "filters": ["nipf"],
            "models": ["rigid"],
            "baselines": ["position"],
            "baseline_params": {"position": {"smoothing": 0.0}},
        }
    )
    d = run(cfg).baselines["detectors"]["position"]
    assert d["settings"]["smoothing"] == 0.0 and d["given"] == ["smoothing"] and d["source"] == "tuned"
    assert list(d["grid"]) == ["distance"]


def test_a_recorded_log_is_tuned_in_sample_and_says_so() -> None:
    p = RunConfig.from_dict({"preset": "physical-like-bouncing"}).params
    traj = simulate(p, 1, 9)
    cfg = RunConfig.from_dict({"preset": "physical-like-bouncing", "filters": ["nipf"], "models": ["rigid"]})
    res = run(cfg, TrajectoryScenario(traj))
    t = res.baselines["tuning"]
    assert t["data"] == "in-sample" and t["in_sample"] and t["trial_ids"] == []
    for n in BASELINES:
        assert res.baselines["detectors"][n]["source"] == "tuned"
    # the same world simulated from the config is tuned on unscored trials instead
    assert run(cfg).baselines["tuning"]["data"] == "simulated"


def test_a_log_without_contact_runs_the_stated_defaults() -> None:
    p = RunConfig.from_dict({}).params
    traj = simulate(p, 1, 1)
    import dataclasses

    bare = dataclasses.replace(traj, true_x=None, true_v=None, true_force=None, contact_force=None, true_contact=None)
    cfg = RunConfig.from_dict({"filters": ["nipf"], "models": ["rigid"]})
    res = run(cfg, TrajectoryScenario(bare))
    assert res.scores == {}
    for n in BASELINES:
        assert res.baselines["detectors"][n]["source"] == "defaults"
    assert res.traces["single"]["position"].shape == (p.steps, len(BASELINE_FIELDS))


def test_the_objective_of_the_chosen_settings_is_the_best_of_the_coarse_grid() -> None:
    # the search is exhaustive over the coarse grid, then refines: nothing in the coarse grid beats it
    p = RunConfig.from_dict({"preset": "physical-like"}).params
    t = tuning_mod.tune(p, True, ["force"], {}, seed=3)
    det = BASELINES["force"]
    data_sc = scenario_mod.make_scenario(p, 3, tuning_mod.tuning_trial_ids(tuning_mod.tuning_rows(p.steps)[0]))
    rows = data_sc.stream().take(p.steps + 1)
    data = tuning_mod.TuneData(rows.obs, rows.reading, rows.true_contact, p.dt)
    grid = det.coarse(t.context)
    cands = [{"threshold": a, "smoothing": b} for a in grid["threshold"] for b in grid["smoothing"]]
    window = math.floor(p.event_window / p.dt + 1e-9)
    scores = tuning_mod.evaluate(det, cands, data, t.context, window)
    chosen = t.detectors["force"]
    assert chosen.objective is not None and chosen.objective >= max(s[0] for s in scores) - 1e-12
    assert chosen.objective == tuning_mod.evaluate(det, [chosen.settings], data, t.context, window)[0][0]


# --------------------------------------------------------------------------- in every result
def test_baselines_are_in_the_result_beside_the_filters() -> None:
    cfg = RunConfig.from_dict({"trials": 2, "filters": ["nipf"], "models": ["rigid"], "traces": "summary"})
    res = run(cfg)
    doc = json.loads(json.dumps(res.to_json(), allow_nan=False))
    names = list(BASELINES)
    assert set(doc["metrics"]) == {"nipf/rigid", "kalman", *names}
    assert set(doc["per_trial"]) == set(doc["metrics"])
    for n in names:
        assert set(doc["metrics"][n]) == set(BASELINE_METRICS)
        assert len(doc["per_trial"][n]["touch_recall"]) == 2
        assert doc["traces"]["single"][n].keys() == set(BASELINE_FIELDS)
        assert set(doc["traces"]["summary"][n]) == set(BASELINE_FIELDS)
        assert doc["scores"][n]["roc"]["thresholds"]
    assert doc["traces"]["fields"]["baselines"] == list(BASELINE_FIELDS)
    assert doc["baselines"]["names"] == names
    # the IMM tracks; the thresholds do not (their tracking metrics are undefined, not zero)
    assert doc["metrics"]["imm"]["rmse_pos"]["mean"] is not None
    assert doc["metrics"]["force"]["rmse_pos"]["mean"] is None
    assert "imm:confidence" in res.to_csv().splitlines()[0].split(",")


def test_baselines_off_and_a_bad_field_is_a_clear_error() -> None:
    res = run(RunConfig.from_dict({"filters": ["nipf"], "models": ["rigid"], "baselines": []}))
    assert res.baseline_metrics == {} and "baselines" not in res.to_json()
    assert set(res.scores) == {"nipf/rigid"}
    with pytest.raises(ConfigError) as e:
        RunConfig.from_dict({"baselines": ["position", "threshold"], "baseline_params": {"imm": {"held_noise": -1}}})
    msg = str(e.value)
    assert "baselines[1]: unknown name 'threshold'; allowed: position, force, cusum, imm" in msg
    assert "baseline_params.imm.held_noise: got -1 m; allowed range is [1e-12, 1] m" in msg
    with pytest.raises(ConfigError, match="baselines: expected a list of names, got the string"):
        RunConfig.from_dict({"baselines": "imm"})
    with pytest.raises(ConfigError, match=r"baseline_params.cusum.gain: unknown knob of cusum; allowed: drift"):
        RunConfig.from_dict({"baseline_params": {"cusum": {"gain": 1}}})
    cfg = RunConfig.from_dict({"baselines": ["imm"], "baseline_params": {"imm": {"touch_prob": 0.01}}})
    assert RunConfig.from_dict(cfg.to_dict()) == cfg


def test_stepping_row_by_row_equals_the_batch_run() -> None:
    cfg = RunConfig.from_dict(
        {"trials": 2, "seed": 3, "filters": ["nipf"], "models": ["rigid"], "params": {"steps": 90}}
    )
    whole = Stepper(cfg, traces="none").run()
    st = Stepper(cfg, traces="none")
    while not st.done:
        st.advance(1)
    rows = st.result()
    for n in BASELINES:
        for k, v in whole.baseline_metrics[n].items():
            np.testing.assert_array_equal(rows.baseline_metrics[n][k], v, err_msg=f"{n} {k}")


def test_a_plugged_in_baseline_runs_through_the_same_path() -> None:
    class Always(Baseline):
        name = "always"
        label = "Always contact"
        description = "says contact at every row"
        knobs = ()
        roc_knob = "confidence"

        def coarse(self, ctx):  # type: ignore[no-untyped-def]
            return {}

        def defaults(self, ctx):  # type: ignore[no-untyped-def]
            return {}

        def roc_grid(self, settings, ctx):  # type: ignore[no-untyped-def]
            return np.array([ctx.threshold])

        def lane(self, settings, ctx, trials, roc):  # type: ignore[no-untyped-def]
            from csfilter.baselines.base import Lane, LaneOut

            class L(Lane):
                def initialize(self, obs0, reading0):  # type: ignore[no-untyped-def]
                    pass

                def step(self, reading, obs):  # type: ignore[no-untyped-def]
                    one = np.ones(reading.shape)
                    return LaneOut(one, one, roc=np.ones((*reading.shape, 1), bool))

            return L()

    with pytest.raises(ValueError, match="cannot name a baseline"):
        register(type("K", (Always,), {"name": "kalman"})())
    register(Always())
    try:
        res = run(RunConfig.from_dict({"filters": ["nipf"], "models": ["rigid"], "baselines": ["always"]}))
        m = res.baseline_metrics["always"]
        # one crossing at row 1 (a false touch-down: the palm is off the wall), then contact throughout
        assert m["touch_recall"][0] == 0.0 and m["false_touch_rate"][0] > 0 and m["state_accuracy"][0] < 1
    finally:
        del BASELINES["always"]


def test_detectors_sharing_an_accumulator_get_what_one_of_their_own_gives() -> None:
    # the bank stacks the detectors that read their confidence at one threshold into one
    # MetricAccumulator; each detector's metrics equal those of an accumulator fed only its outputs
    from csfilter.metrics import MetricAccumulator

    cfg = RunConfig.from_dict(
        {"preset": "physical-like-bouncing", "trials": 3, "seed": 6, "filters": ["nipf"], "models": ["rigid"]}
    )
    st = Stepper(cfg, traces="all")
    res = st.run()
    assert st.bank is not None and len(st.bank.metrics) == 1  # θ = 0.5: all four share it
    p = cfg.params
    truth = res.traces["truth"]
    rows = np.arange(1, p.steps + 1)
    contact = truth["true_contact"][1:] > 0.5
    from csfilter.scenario import simulate as sim

    traj = sim(p, cfg.trials, cfg.seed)
    for n in BASELINES:
        every = res.traces["every"][n]  # (trials, steps, fields)
        acc = MetricAccumulator(
            cfg.trials, p.dt, tuning_mod.metric_threshold(BASELINES[n], st.bank.tuning.context), p.event_window
        )
        fields = {"confidence": every[:, :, 0], "mean_x": every[:, :, 2], "mean_v": every[:, :, 3]}
        acc.update(rows, fields, traj.obs[:, 1:], traj.true_x[1:], traj.true_v[1:], contact)
        own = acc.result()
        for k, v in res.baseline_metrics[n].items():
            np.testing.assert_array_equal(v, own[k], err_msg=f"{n} {k}")
