"""The MuJoCo worlds: physics checked against what MuJoCo's model and the closed-form block say.

Each check compares with an independent reference where one exists: MuJoCo's documented rest
penetration, the momentum balance of the palm's own F/T reading, the closed-form compliant model
on the same approach, an energy bound. Tolerances are stated with their reasons.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from worlds_figures import figures

from csfilter.params import PRESET_DESCRIPTIONS, ConfigError, Params, RunConfig
from csfilter.runner import Stepper
from csfilter.scenario import SimulatedScenario, make_scenario, simulate
from csfilter.worlds import models
from csfilter.worlds.cache import CACHE, truth_key
from csfilter.worlds.simulate import CONTACT, LAM, ROWS, SENSED, WALL, MujocoScenario, U, V, X, simulate_trial

PRESETS = ("mujoco-palm", "mujoco-foot", "mujoco-soft-wall")


def _params(preset: str, **changes: object) -> Params:
    return RunConfig.from_dict({"preset": preset, "params": changes}).params


@pytest.fixture(scope="module")
def truths() -> dict[str, np.ndarray]:
    """Trials 0 … 3 of seed 0 of each preset, simulated afresh (no cache)."""
    return {name: np.stack([simulate_trial(_params(name), 0, t) for t in range(4)]) for name in PRESETS}


# --------------------------------------------------------------------------- what the presets say
def _rng(a: np.ndarray, digits: int, unit: str, scale: float = 1.0) -> str:
    lo, hi = a.min() * scale, a.max() * scale
    return f"{lo:.{digits}f}–{hi:.{digits}f} {unit}" if unit else f"{lo:.{digits}f}–{hi:.{digits}f}"


def test_preset_descriptions_state_what_the_truth_does() -> None:
    # Every figure of the three descriptions, re-measured (trial 0 and the range over trials
    # 0 … 19 of seed 0) to the precision written there.
    f = figures("mujoco-palm")
    stated = {
        "mujoco-palm": [
            f"{f['onset_s'][0]:.2f} s",
            f"{f['impact_speed'][0]:.3f} m/s",
            _rng(f["onset_s"], 2, "s"),
            _rng(f["impact_speed"], 3, "m/s"),
            f"{f['peak_force'][0]:.0f} N",
            f"({_rng(f['peak_force'], 0, 'N')})",
            f"{100 * f['contact_fraction'].min():.0f} %",
            f"{f['settled_force'][0]:.1f} N",
            f"{f['penetration_um'][0]:.0f} µm",
            f"{f['gap_mm'].min():.0f}–{f['gap_mm'].max():.0f} mm",
        ]
    }
    g = figures("mujoco-foot")
    assert np.all(g["events"] == 3)  # land, lift off, land again: every trial
    stated["mujoco-foot"] = [
        f"{g['gap_mm'].min():.0f}–{g['gap_mm'].max():.0f} mm",
        f"{g['onset_s'][0]:.3f} s",
        f"{g['impact_speed'][0]:.2f} m/s",
        _rng(g["onset_s"], 3, "s"),
        f"{g['peak_force'][0]:.0f} N",
        f"within {g['settle_after_landing_s'][0]:.2f} s",
        f"({_rng(g['settle_after_landing_s'], 2, 's')})",
        f"{g['wall_end_mm'][0]:.1f} mm below",
        f"x_w = {g['wall_end_mm'][0]:.1f} mm",
        f"{g['standing_force'][0]:.0f} N",
        f"{g['penetration_um'][0] / 1e3:.1f} mm into the ground",
        f"lift-off at {g['liftoff_s'][0]:.2f} s ({_rng(g['liftoff_s'], 2, 's')})",
        f"a {g['flight_height_mm'][0]:.0f} mm hop",
        f"at {g['landing2_s'][0]:.2f} s ({_rng(g['landing2_s'], 2, 's')}; {g['peak_force2'][0]:.0f} N peak)",
    ]
    assert np.ptp(g["wall_end_mm"]) < 1e-3  # every trial's ground settles its whole travel (within 1 µm)
    s = figures("mujoco-soft-wall")
    p = s["params"]
    k, c = models.equivalent_wall(p)  # type: ignore[misc]
    stated["mujoco-soft-wall"] = [
        f"μ = {p.mj_friction:g}: {p.mj_friction * p.mass * models.GRAVITY:.2f} N",
        f"K = {k:.0f} N/m",
        f"C = {c:.0f} N·s/m",
        f"ζ = {c / (2 * math.sqrt(k * p.mass)):.2f}",
        f"{s['onset_s'][0]:.2f} s",
        f"{s['impact_speed'][0]:.3f} m/s",
        _rng(s["onset_s"], 2, "s"),
        _rng(s["impact_speed"], 3, "m/s"),
        f"{s['peak_force'][0]:.1f} N ({_rng(s['peak_force'], 1, 'N')})",
        f"{100 * s['contact_fraction'].min():.0f} %",
        f"{s['settled_force'][0]:.1f} N ({_rng(s['settled_force'], 1, 'N')})",
        f"{s['penetration_um'][0]:.0f} µm",
    ]
    # the settled penetration is the Voigt–Kelvin wall's u/K (to 0.1 %)
    assert s["penetration_um"][0] * 1e-6 == pytest.approx(s["settled_force"][0] / k, rel=1e-3)
    for name, figs in stated.items():
        for text in figs:
            assert text in PRESET_DESCRIPTIONS[name], (name, text, PRESET_DESCRIPTIONS[name])


# --------------------------------------------------------------------------- physics
@pytest.mark.parametrize("name", PRESETS)
def test_the_contact_force_never_pulls(name: str, truths: dict[str, np.ndarray]) -> None:
    substeps: list[float] = []
    simulate_trial(_params(name), 0, 1, substeps=substeps)
    assert min(substeps) >= 0.0  # every substep's normal force, not only the rows' means
    assert np.all(truths[name][:, LAM] >= 0.0)
    # the flag is MuJoCo's contact force above the stated threshold, on every row after row 0
    p = _params(name)
    assert np.array_equal(truths[name][:, CONTACT, 1:] > 0.5, truths[name][:, LAM, 1:] > p.mj_contact_threshold)


@pytest.mark.parametrize("name", PRESETS)
def test_rest_penetration_is_mujocos_own_formula(name: str, truths: dict[str, np.ndarray]) -> None:
    # MuJoCo's docs give the rest penetration of a soft contact under a steady load (solref,
    # solimp, the effective mass): models.rest_penetration. The arm's palm–wall contact is one
    # constraint row with an exact diagonal (diagexact): it must agree to 1e-6. The formula sees one
    # constraint alone, at rest: the soft wall (ζ = 0.21, decaying at ζ·√(K/m) = 30 /s) still rings
    # at 1e-5 at the end of a trial that touches late (1e-4); the foot's ground is also held by
    # its travel limit, a second constraint (0.1 %).
    p = _params(name)
    tol = {"mujoco-palm": 1e-6, "mujoco-soft-wall": 1e-4, "mujoco-foot": 1e-3}[name]
    for tr in truths[name]:
        load = tr[LAM, -20:].mean()
        rest = (tr[X, -20:] - tr[WALL, -20:]).mean()
        assert rest == pytest.approx(models.rest_penetration(p, load), rel=tol)


@pytest.mark.parametrize("name", ["mujoco-palm", "mujoco-soft-wall"])
def test_the_palm_does_not_pass_through_the_wall_beyond_the_stated_softness(
    name: str, truths: dict[str, np.ndarray]
) -> None:
    # models.softness_bound: the deepest a palm hitting at speed v under a push of at most F can
    # go (derived from solref and solimp; its docstring). The push: the arm's servo is limited to
    # mj_force_limit; the table's guarded approach to its force (× its trial's scale, ≤ 1 + jitter).
    p = _params(name)
    push = p.mj_force_limit if p.world == "mujoco-arm" else abs(p.force) * (1 + p.mj_jitter)
    for tr in truths[name]:
        on = int(np.argmax(tr[CONTACT] > 0.5))
        deepest = (tr[X] - tr[WALL]).max()
        assert 0 < deepest <= models.softness_bound(p, push, tr[V, on - 1])


def test_the_wrist_sensor_sees_what_moves_the_palm(truths: dict[str, np.ndarray]) -> None:
    # The filters' model m·(v_{k+1} − v_k) = h·(u_k − λ_{k+1}) must hold for the palm with u the
    # wrist sensor's reading (MuJoCo's force sensor, an independent quantity): the palm's inertia
    # is between the sensor and the wall. Exact up to rounding (1e-12 N·s).
    p = _params("mujoco-palm")
    for tr in truths["mujoco-palm"]:
        residual = p.mass * np.diff(tr[V]) - p.dt * (tr[U, :-1] - tr[LAM, 1:])
        assert np.abs(residual).max() < 1e-12
    # the table's palm also feels the table's friction: the residual is the friction force, at
    # most μ·N. N is m·g at rest; MuJoCo's soft friction cone couples slip with normal motion, so
    # while the palm slides N rises a little (0.65 % measured): bounded by 1.01·μ·m·g, μ the trial's.
    q = _params("mujoco-soft-wall")
    for t, tr in enumerate(truths["mujoco-soft-wall"]):
        residual = q.mass * np.diff(tr[V]) / q.dt - (tr[U, :-1] - tr[LAM, 1:])
        mu = models.trial_physics(q, 0, t).friction
        assert np.abs(residual).max() <= 1.01 * mu * q.mass * models.GRAVITY
        assert np.abs(residual).max() >= 0.99 * mu * q.mass * models.GRAVITY  # it slides: friction at its limit


def _energy(p: Params, steps: int, **changes: object) -> np.ndarray:
    """Kinetic + potential energy (J) of the foot world at each substep of its free fall, from
    MuJoCo's state (masses from the parameters; independent of MuJoCo's own energy code)."""
    import mujoco

    q = p.replace(**changes)
    tp = models.trial_physics(q, 0, 0)
    m = mujoco.MjModel.from_xml_string(models.mjcf(q, tp))
    d = mujoco.MjData(m)
    hop, leg = m.joint("hop").qposadr[0], m.joint("leg").qposadr[0]
    out = []
    for _ in range(steps):
        mujoco.mj_step(m, d)
        vb, vf = d.qvel[hop], d.qvel[hop] + d.qvel[leg]
        zb, zf = d.qpos[hop], d.qpos[hop] + d.qpos[leg]
        out.append(
            0.5 * q.mj_body_mass * vb**2
            + 0.5 * q.mass * vf**2
            + models.GRAVITY * (q.mj_body_mass * zb + q.mass * zf)
            + 0.5 * q.mj_leg_stiffness * d.qpos[leg] ** 2
        )
        assert d.ncon == 0  # free flight: no contact all along
    return np.asarray(out)


def test_energy_does_not_grow_in_free_flight() -> None:
    # The foot world before it lands: no contact, no actuation (the push-off is later). Semi-
    # implicit Euler loses ½·M·g²·h_s² per substep in a free fall (E⁺ − E = −½·M·g²·h²); it may
    # never gain more than rounding (1e-12 J).
    p = _params("mujoco-foot")
    e = _energy(p, 150)
    assert np.all(np.diff(e) <= 1e-12)
    m_total = p.mass + p.mj_body_mass
    loss = 0.5 * m_total * models.GRAVITY**2 * p.mj_timestep**2
    assert np.diff(e) == pytest.approx(-loss, rel=1e-6)
    # a coasting arm (no servo force: kp = kv = 0) keeps its kinetic energy to rounding
    q = _params("mujoco-palm", mj_kp=0.0, mj_kv=0.0, v0=0.02, steps=200, x0=-1.0)
    tr = simulate_trial(q, 0, 0)
    assert not tr[CONTACT].any()
    ke = 0.5 * (q.mass + q.mj_arm_mass) * tr[V] ** 2
    assert np.all(np.diff(ke) <= 1e-15) and ke[-1] == pytest.approx(ke[0], rel=1e-12)


def test_the_foot_ground_settles_and_stays(truths: dict[str, np.ndarray]) -> None:
    p = _params("mujoco-foot")
    for tr in truths["mujoco-foot"]:
        wall = tr[WALL]
        # it sinks (x_w grows) and never comes back: the travel limit is a soft constraint too, which
        # gives by 5 µm under the standing load and by 32 µm under the second landing, springing back
        # as much as the load goes (bounded here by 50 µm)
        assert (np.maximum.accumulate(wall) - wall).max() < 50e-6
        assert wall[-1] - p.wall == pytest.approx(p.mj_settle, abs=10e-6)  # its travel is mj_settle
        # the map's truth is the settled surface
        assert models.map_truth(p)["wall"] == pytest.approx(wall[-1], abs=10e-6)
    # the reading's truth is the ground reaction force of the next step (a load cell)
    tr = truths["mujoco-foot"][0]
    assert np.array_equal(tr[SENSED, :-1], tr[LAM, 1:])


def test_closed_form_compliant_model_agrees_with_mujoco_on_the_same_wall() -> None:
    # The same palm (2 kg, 2 N from rest, 50 mm away) on the same Voigt–Kelvin wall (K = 1e4 N/m,
    # ζ = 0.7) in both engines: the closed-form block steps it at h = 2 ms, MuJoCo (direct solref,
    # constant impedance 1e-4, so its contact is that wall to 1e-4) at h/4. Both discretise one
    # ODE with semi-implicit Euler, whose position error in the approach is a·h·t/2: they differ
    # by a·t·(h − h/4)/2 = 0.24 mm at the wall, 0.8 ms at 0.32 m/s, less than a row: the impact
    # rows agree within one. At rest both sit at u/K (the closed form exactly, MuJoCo to its
    # impedance, 1e-4): within 0.1 %.
    k, zeta, m = 1e4, 0.7, 2.0
    common = {"steps": 500, "mass": m, "force": 2.0, "x0": 0.0, "wall": 0.05}
    closed = simulate(Params.from_dict({**common, "truth_model": "compliant", "truth_stiffness": k}), 1, 0)
    c = 2 * zeta * math.sqrt(k * m)
    mj = Params.from_dict(
        {
            **common,
            "world": "mujoco-table",
            "mj_friction": 0.0,
            "mj_jitter": 0.0,
            "mj_solref": "direct",
            "mj_stiffness": k / m,
            "mj_damping": c / m,
            "mj_solimp_d0": 1e-4,
            "mj_solimp_dwidth": 1e-4,
            "mj_contact_threshold": 0.0,
        }
    )
    assert models.equivalent_wall(mj) == pytest.approx((k, c))
    tr = simulate_trial(mj, 0, 0)
    assert closed.onset_row is not None and closed.true_x is not None
    onset = int(np.argmax(tr[CONTACT] > 0.5))
    assert abs(onset - closed.onset_row) <= 1
    assert tr[X, -1] - 0.05 == pytest.approx(2.0 / k, rel=1e-3)
    assert closed.true_x[-1] - 0.05 == pytest.approx(2.0 / k, rel=1e-9)
    assert np.abs(tr[X] - closed.true_x).max() < 0.35e-3  # the discretisation difference above, with margin


def test_each_presets_filters_read_the_f_t_column_as_what_its_sensor_measures(truths: dict[str, np.ndarray]) -> None:
    # The preset's ft_model names a reading (applied: u_k; contact: λ over the step k → k+1); the
    # world's own sensor (ft_measures world) must be that reading, on every trial simulated: the
    # palms' wrist sensor and the table's commanded push the applied force, the foot's load cell
    # the ground's reaction. (Before, mujoco-foot's filters took its load cell for the applied force.)
    from csfilter.worlds.simulate import sensed_force

    read_as = {}
    for name in PRESETS:
        p = _params(name)
        assert p.ft_measures == "world"
        sensed = sensed_force(truths[name], "world")[:, :-1]  # the last row: the step beyond the run
        assert np.array_equal(sensed, sensed_force(truths[name], p.ft_model)[:, :-1]), name
        other = "contact" if p.ft_model == "applied" else "applied"
        assert np.abs(sensed - sensed_force(truths[name], other)[:, :-1]).max() > 1.0, name  # they differ here
        read_as[name] = p.ft_model
    assert read_as == {"mujoco-palm": "applied", "mujoco-foot": "contact", "mujoco-soft-wall": "applied"}


# --------------------------------------------------------------------------- determinism, trials
def test_a_rerun_is_bit_identical_and_seeds_and_trials_differ() -> None:
    p = _params("mujoco-foot", steps=300)
    a = simulate_trial(p, 3, 2)
    assert np.array_equal(a, simulate_trial(p, 3, 2))
    assert not np.array_equal(a, simulate_trial(p, 4, 2))  # another seed: other physics
    assert not np.array_equal(a, simulate_trial(p, 3, 1))  # another trial: other physics
    # without jitter every trial has the same truth; the sensors still differ
    flat = p.replace(mj_jitter=0.0)
    assert np.array_equal(simulate_trial(flat, 3, 1), simulate_trial(flat, 3, 2))
    # through the scenario (and its cache): the same rows again, and trial 2 of a batch is trial 2 alone
    batch = make_scenario(p, 3, 3).stream().take(301)
    alone = make_scenario(p, 3, [2]).stream().take(301)
    again = MujocoScenario(p, 3, 3, cache=False).stream().take(301)
    assert batch.per_trial is not None and alone.per_trial is not None and again.per_trial is not None
    assert np.array_equal(batch.obs, again.obs) and np.array_equal(batch.reading, again.reading)
    assert np.array_equal(batch.obs[2], alone.obs[0]) and np.array_equal(batch.reading[2], alone.reading[0])
    for field in ("true_x", "true_v", "true_force", "contact_force", "true_contact", "true_wall"):
        assert np.array_equal(getattr(batch.per_trial, field)[2], getattr(alone.per_trial, field)[0])
        assert np.array_equal(getattr(batch, field), getattr(batch.per_trial, field)[0])  # trial 0's


def test_each_trial_is_scored_against_its_own_truth() -> None:
    # The same trial scored in a batch and alone gives the same metrics: a batch scored against
    # trial 0's truth would put trial 2's onset (and every delay and event) in the wrong place.
    cfg = RunConfig.from_dict(
        {"preset": "mujoco-palm", "filters": ["nipf"], "models": ["rigid"], "trials": 3, "params": {"steps": 300}}
    )
    batch = Stepper(cfg, traces="none").run()
    alone = Stepper(cfg, make_scenario(cfg.params, cfg.seed, [2]), traces="none").run()
    onsets = set(_onsets(cfg.params, 3))
    assert len(onsets) == 3  # the trials' onsets differ, so the check has teeth
    for key, values in batch.metrics[("nipf", "rigid")].items():
        assert np.array_equal(values[2:3], alone.metrics[("nipf", "rigid")][key], equal_nan=True), key
    assert batch.kalman_metrics is not None and alone.kalman_metrics is not None
    assert np.array_equal(batch.kalman_metrics["rmse_pos"][2:3], alone.kalman_metrics["rmse_pos"])


def _onsets(p: Params, trials: int) -> list[int]:
    """The first row in contact of each trial (seed 0)."""
    tr = simulate(p, trials, 0)
    assert tr.per_trial is not None and tr.per_trial.true_contact is not None
    return [int(np.argmax(c)) for c in tr.per_trial.true_contact]


# --------------------------------------------------------------------------- validation
def test_meaningless_mujoco_settings_are_refused_with_what_is_allowed() -> None:
    with pytest.raises(ConfigError, match=r"mj_timestep.*divide the time step h = 0.002 s.*0.001, 0.0005"):
        _params("mujoco-palm", mj_timestep=0.0007)
    with pytest.raises(ConfigError, match=r"mj_timeconst.*≥ 2 × the MuJoCo timestep = 0.001 s.*refsafe"):
        _params("mujoco-palm", mj_timeconst=0.0008)
    with pytest.raises(ConfigError, match=r"mj_stiffness.*unstable.*h²·k \+ 2h·b = .* < 4; use stiffness <"):
        _params("mujoco-soft-wall", mj_stiffness=2e7)
    with pytest.raises(ConfigError, match=r"x0.*starts off the wall"):
        _params("mujoco-palm", x0=0.06)
    with pytest.raises(ConfigError, match=r"mj_solimp_d0.*allowed range is \[0.0001, 0.9999\]"):
        _params("mujoco-palm", mj_solimp_d0=1.0)
    # the closed-form world never looks at the MuJoCo fields
    assert Params.from_dict({"mj_timestep": 0.0007}).world == "closed-form"


def test_a_world_that_diverges_is_reported_not_reset() -> None:
    # a servo far too stiff for the timestep (the validation refuses it; built here without it):
    # MuJoCo's state blows up and it would reset it and carry on; the run must say so instead
    p = _params("mujoco-palm", steps=100, mj_timestep=0.002)
    with pytest.raises(
        ConfigError,
        match=r"mj_kp.*arm's servo is unstable.*h²·kp/m \+ 2h·kv/m = 7.89 must be < 4; use kp < 5.04e\+06 N/m",
    ):
        p.replace(mj_kp=1e7, mj_force_limit=1e5)
    p = dataclasses.replace(p, mj_kp=1e7, mj_force_limit=1e5)
    with pytest.raises(ConfigError, match=r"diverged in MuJoCo"):
        simulate_trial(p, 0, 0)


# --------------------------------------------------------------------------- the cache
def test_the_cache_returns_the_simulation_and_recomputes_a_corrupt_entry(tmp_path, monkeypatch) -> None:  # type: ignore[no-untyped-def]
    monkeypatch.setenv("CSFILTER_CACHE_DIR", str(tmp_path))
    p = _params("mujoco-soft-wall", steps=200)
    key = truth_key(p, 5, 1)
    fresh = simulate_trial(p, 5, 1)
    sc = MujocoScenario(p, 5, [1])
    CACHE.forget()
    before = dict(CACHE.stats)
    assert np.array_equal(sc.truth()[0], fresh)
    assert CACHE.stats["computed"] == before["computed"] + 1
    path = CACHE.path(key)
    assert path.is_file() and path.is_relative_to(tmp_path)
    CACHE.forget()
    assert np.array_equal(MujocoScenario(p, 5, [1]).truth()[0], fresh)
    assert CACHE.stats["disk"] == before["disk"] + 1
    for damage in (b"not a zip file", path.read_bytes()[:100]):
        path.write_bytes(damage)
        CACHE.forget()
        corrupt = CACHE.stats["corrupt"]
        assert np.array_equal(MujocoScenario(p, 5, [1]).truth()[0], fresh)
        assert CACHE.stats["corrupt"] == corrupt + 1
    # an entry holding another key (a file copied by hand) is not trusted either
    other = CACHE.path(truth_key(p, 5, 2))
    other.parent.mkdir(parents=True, exist_ok=True)
    other.write_bytes(path.read_bytes())
    CACHE.forget()
    assert not np.array_equal(MujocoScenario(p, 5, [2]).truth()[0], fresh)
    # what shapes the truth is in the key; the sensors and filters are not
    assert truth_key(p.replace(ft_noise=0.7, particles=10), 5, 1) == key
    assert truth_key(p.replace(mj_stiffness=30000.0), 5, 1) != key
    assert truth_key(p, 6, 1) != key and truth_key(p, 5, 2) != key


def test_rows_carry_every_trials_truth_and_the_closed_form_world_is_unchanged() -> None:
    p = _params("mujoco-foot", steps=200)
    sc = make_scenario(p, 0, 3)
    assert isinstance(sc, MujocoScenario) and sc.varies_by_trial
    rows = sc.stream().take(201)
    assert rows.per_trial is not None and rows.per_trial.true_x is not None
    assert rows.per_trial.true_x.shape == (3, 201) and rows.obs.shape == (3, 201)
    assert rows.trial_truth() is rows.per_trial
    assert len(ROWS) == 7
    closed = make_scenario(Params(), 0, 2)
    assert isinstance(closed, SimulatedScenario) and not closed.varies_by_trial
    assert closed.stream().take(3).per_trial is None


def test_trialwise_scoring_is_the_batched_metric_trial_by_trial() -> None:
    # On a shared truth the per-trial accumulator must give exactly the batched accumulator's
    # metrics (each trial scored alone, gathered blocks of any size): the same metric, only split.
    from csfilter.filters import out_fields
    from csfilter.metrics import MetricAccumulator, TrialwiseAccumulator

    cfg = RunConfig.from_dict(
        {"preset": "physical-like-bouncing", "filters": ["nipf"], "models": ["rigid"], "trials": 4, "kalman": False}
    )
    p = cfg.params
    stepper = Stepper(cfg, traces="none")
    batched = MetricAccumulator(4, p.dt, p.confidence_threshold, p.event_window)
    split = TrialwiseAccumulator(4, p.dt, p.confidence_threshold, p.event_window)
    names = out_fields(False)
    while not stepper.done:
        adv = stepper.advance(37)
        rows = adv.rows.start + np.arange(adv.rows.count)
        out = {n: adv.outputs[("nipf", "rigid")][:, :, j] for j, n in enumerate(names)}
        for acc in (batched, split):
            acc.update(rows, out, adv.rows.obs, adv.rows.true_x, adv.rows.true_v, adv.rows.true_contact)
    assert split.onsets == [batched.onset] * 4
    a, b = batched.result(), split.result()
    assert a.keys() == b.keys()
    for key in a:
        assert np.array_equal(a[key], b[key], equal_nan=True), key
