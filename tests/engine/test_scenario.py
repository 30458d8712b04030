"""Simulated scenarios (truth and sensors) and recorded CSV logs."""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np
import pytest

from csfilter import LogFormatError, Params, RunConfig, Stepper, TrajectoryScenario, load_log, simulate
from csfilter.scenario import SimulatedScenario


def test_rigid_truth_stops_at_the_wall_and_has_one_onset() -> None:
    p = Params()
    tr = simulate(p, trials=3, seed=0)
    assert tr.obs.shape == (3, p.steps + 1) and tr.reading.shape == (3, p.steps + 1)
    assert tr.true_x is not None and tr.true_contact is not None and tr.true_force is not None
    assert tr.true_x.max() <= p.wall + 1e-12
    onset = tr.onset_row
    assert onset is not None
    # constant force from rest: x = ½ (u/m) t² reaches the wall at t = sqrt(2 m d / u)
    t_expected = np.sqrt(2 * p.mass * (p.wall - p.x0) / p.force)
    assert abs(onset * p.dt - t_expected) <= 2 * p.dt
    assert tr.true_contact[onset:].all() and not tr.true_contact[:onset].any()
    # zero-mean F/T noise of the stated size around the true force
    err = tr.reading - tr.true_force
    assert abs(err.mean()) < 4 * p.ft_noise / np.sqrt(err.size)
    assert err.std() == pytest.approx(p.ft_noise, rel=0.05)


def test_bouncing_truth_force_ramp_friction_and_bias() -> None:
    cfg = RunConfig.from_dict({"preset": "physical-like-bouncing"})
    p = cfg.params
    tr = simulate(p, trials=1, seed=0)
    assert tr.true_force is not None and tr.true_x is not None
    onset = tr.onset_row
    assert onset is not None
    # ramps from 0 to the guarded force, then holds a lower force once contact is sensed
    assert tr.true_force[0] == 0.0
    assert tr.true_force[onset - 5] == pytest.approx(p.force)
    assert tr.true_force[-1] == pytest.approx(p.hold_force)
    # the compliant truth penetrates a little (F/K ≈ 2 N / 1e5 N/m = 20 µm at rest)
    assert 0 < tr.true_x[-1] - p.wall < 1e-4
    assert (tr.reading - tr.true_force).mean() == pytest.approx(p.ft_bias, abs=0.05)


def _truth_figures(preset: str, **params: object) -> dict[str, float]:
    """What a preset's description states, measured from its simulated truth."""
    p = RunConfig.from_dict({"preset": preset, "params": params}).params
    tr = simulate(p, trials=1, seed=0)
    assert tr.true_v is not None and tr.true_x is not None and tr.contact_force is not None
    assert tr.true_contact is not None
    on = tr.onset_row
    assert on is not None
    after = tr.true_contact[on:]
    return {
        "onset_s": on * p.dt,
        "impact_speed": float(tr.true_v[on - 1]),  # the palm's speed on the row before it touches
        "contact_fraction": float(after.mean()),  # of the rows from the onset on
        "max_gap_mm": float(1e3 * (p.wall - tr.true_x[on:]).max()),
        "contact_force": float(tr.contact_force[-20:].mean()),  # settled, at the end of the run
        "peak_force": float(tr.contact_force.max()),
        "start_gap_mm": 1e3 * (p.wall - p.x0),
    }


def test_guarded_approach_arrives_slowly_and_stays_on_the_wall() -> None:
    # A velocity servo u = g·(v_a − v), |u| ≤ 3 N, against 0.2 N of friction settles at
    # v_a − f/g = 0.05 − 0.2/40 = 0.045 m/s; it must touch at that speed and then never leave.
    p = RunConfig.from_dict({"preset": "physical-like"}).params
    tr = simulate(p, trials=1, seed=0)
    assert tr.true_v is not None and tr.true_force is not None and tr.true_contact is not None
    on = tr.onset_row
    assert on is not None
    assert tr.true_v[on - 1] == pytest.approx(p.approach_speed - p.friction / p.velocity_gain, rel=1e-3)
    assert np.all(np.abs(tr.true_force[:on]) <= p.force)
    assert tr.true_contact[on:].all()
    assert tr.true_force[-1] == pytest.approx(p.hold_force)
    # the servo (time constant m/g = 50 ms) has settled long before the wall: after ~9 time
    # constants the speed changes by < 1e-5 m/s (0.02 %) over the last 50 ms
    assert np.ptp(tr.true_v[on - 25 : on]) < 1e-5
    assert (tr.reading - tr.true_force).mean() == pytest.approx(p.ft_bias, abs=0.05)


def test_preset_descriptions_state_what_the_truth_does() -> None:
    # The numbers in each preset's description (csfilter schema, /api/schema) are measured values;
    # they are re-measured here to the precision written there.
    from csfilter.params import PRESET_DESCRIPTIONS

    v = _truth_figures("virtual")
    assert (round(v["impact_speed"], 2), round(v["onset_s"], 2), round(v["contact_force"], 1)) == (0.31, 0.32, 2.0)
    assert v["contact_fraction"] == 1.0
    g = _truth_figures("physical-like")
    assert (round(g["impact_speed"], 3), round(g["onset_s"], 2), round(g["contact_force"], 1)) == (0.045, 0.49, 1.8)
    assert g["contact_fraction"] == 1.0 and round(g["peak_force"]) == 29 and g["start_gap_mm"] == pytest.approx(20)
    b = _truth_figures("physical-like-bouncing")
    assert (round(b["impact_speed"], 2), round(b["onset_s"], 2), round(b["contact_force"], 1)) == (0.37, 0.32, 1.8)
    assert round(1 - b["contact_fraction"], 2) == 0.27 and round(b["max_gap_mm"], 1) == 3.5
    assert round(b["peak_force"], -1) == 240
    for text, figures in (
        (PRESET_DESCRIPTIONS["virtual"], ("0.31 m/s", "0.32 s", "2.0 N")),
        (PRESET_DESCRIPTIONS["physical-like"], ("0.045 m/s", "0.49 s", "1.8 N", "100 %", "29 N", "20 mm")),
        (PRESET_DESCRIPTIONS["physical-like-bouncing"], ("0.37 m/s", "0.32 s", "27 %", "3.5 mm", "1.8 N", "240 N")),
    ):
        for f in figures:
            assert f in text, (f, text)


def test_friction_can_hold_the_palm() -> None:
    p = Params.from_dict({"friction": 3.0, "force": 2.0})
    tr = simulate(p)
    assert tr.true_x is not None
    assert np.all(tr.true_x == p.x0)  # static friction 3 N > push 2 N: it never moves


def test_trial_k_of_a_batch_equals_trial_k_alone() -> None:
    p = Params.from_dict({"steps": 100})
    batch = SimulatedScenario(p, seed=5, trial_ids=4).stream().take(101)
    alone = SimulatedScenario(p, seed=5, trial_ids=[2]).stream().take(101)
    np.testing.assert_array_equal(batch.obs[2], alone.obs[0])
    np.testing.assert_array_equal(batch.reading[2], alone.reading[0])
    # blocks of rows give the same sequence
    s = SimulatedScenario(p, seed=5, trial_ids=4).stream()
    parts = [s.take(k) for k in (1, 30, 70)]
    np.testing.assert_array_equal(np.concatenate([r.obs for r in parts], axis=1), batch.obs)


def _write_log(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "log.csv"
    path.write_text(text)
    return path


def test_load_log_and_run_filters_on_it(tmp_path: Path) -> None:
    p = Params.from_dict({"steps": 300})
    tr = simulate(p, seed=3)
    assert tr.true_contact is not None
    lines = ["time,position,force,contact"]
    lines += [
        f"{float(t)!r},{float(x)!r},{float(u)!r},{int(c)}"
        for t, x, u, c in zip(tr.time, tr.obs[0], tr.reading[0], tr.true_contact, strict=True)
    ]
    log = load_log(_write_log(tmp_path, "\n".join(lines) + "\n"))
    assert log.steps == 300 and log.dt == pytest.approx(p.dt)
    np.testing.assert_array_equal(log.obs, tr.obs)
    assert log.onset_row == tr.onset_row
    cfg = RunConfig.from_dict({"filters": ["nipf"], "models": ["rigid"], "params": {"steps": 300}})
    res = Stepper(cfg, TrajectoryScenario(log)).run()
    m = res.metrics[("nipf", "rigid")]
    assert np.isnan(m["rmse_pos_pre"][0])  # no true position in a log
    assert np.isfinite(m["detection_delay"][0])  # but a contact column
    assert m["rmse_obs"][0] < 2 * p.obs_noise
    # the log dictates the time step and the length: the echoed config says so
    echoed = Stepper(RunConfig.from_dict({"filters": ["sir"], "params": {"dt": 0.01}}), TrajectoryScenario(log)).run()
    assert echoed.config.params.steps == 300 and echoed.config.params.dt == pytest.approx(p.dt)
    # the same numbers as running on the simulated scenario directly (the log holds the same rows)
    direct = Stepper(cfg).run().metrics[("nipf", "rigid")]
    assert m["detection_delay"][0] == direct["detection_delay"][0]


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("", "empty"),
        ("time,position\n0,1\n", r"missing column\(s\) \['force'\]"),
        ("time,position,force,speed\n", r"unknown column\(s\) \['speed'\]"),
        ("time,position,force\n0,0,1\n0.002,abc,1\n", r"line 3, column 'position': 'abc' is not a number"),
        ("time,position,force\n0,0,1\n0.002,0,1,5\n", "line 3: expected 3 values, found 4"),
        ("time,position,force\n0,0,1\n0.002,0,nan\n", r"line 3, column 'force': 'nan' is not a finite number"),
        (
            "time,position,force\n0,0,1\n0.002,0,1\n0.001,0,1\n",
            r"line 4, column 'time': time 0.001 s does not increase",
        ),
        (
            "time,position,force\n0,0,1\n0.002,0,1\n0.006,0,1\n0.008,0,1\n",
            r"line 4, column 'time': time step 0.004 s differs",
        ),
        (
            "time,position,force,contact\n0,0,1,0\n0.002,0,1,maybe\n",
            r"line 3, column 'contact': 'maybe' is not a contact flag",
        ),
        ("time,position,force\n0,0,1\n", "at least two data rows"),
        ("time,position,force\n0,,1\n0.002,0,1\n", r"line 2, column 'position': the first row needs a position"),
    ],
)
def test_malformed_logs_name_the_line_and_column(tmp_path: Path, text: str, match: str) -> None:
    with pytest.raises(LogFormatError, match=match):
        load_log(_write_log(tmp_path, text))


def test_log_from_a_text_stream_with_comments_and_gaps() -> None:
    text = "# recorded on a WAM\nTime,Position,Force\n0,0.0,1\n0.01,,1\n0.02,0.001,1\n"
    log = load_log(io.StringIO(text))
    assert log.dt == pytest.approx(0.01) and np.isnan(log.obs[0, 1])
    assert log.true_contact is None and log.source == "log: upload"


@pytest.mark.parametrize("newline", ["\n", "\r\n", "\r"], ids=["LF", "CRLF", "bare CR"])
def test_every_line_ending_reads_the_same_log(newline: str, tmp_path: Path) -> None:
    lines = ["time,position,force,contact", "0.000,0.001,2.0,0", "0.002,0.0012,2.0,0", "0.004,0.0015,2.1,1"]
    text = newline.join(lines) + newline
    from_stream = load_log(io.StringIO(text))
    path = tmp_path / "log.csv"
    path.write_bytes(text.encode())
    for tr in (from_stream, load_log(path)):
        assert tr.steps == 2 and tr.dt == pytest.approx(0.002)
        np.testing.assert_array_equal(tr.obs[0], [0.001, 0.0012, 0.0015])
        np.testing.assert_array_equal(tr.reading[0], [2.0, 2.0, 2.1])
        assert tr.true_contact is not None and tr.true_contact.tolist() == [False, False, True]


def test_a_cell_longer_than_the_csv_field_limit_is_a_log_error_naming_the_line() -> None:
    text = "time,position,force\n0,0,1\n0.002," + "1" * 200_000 + ",1\n0.004,0,1\n"
    with pytest.raises(LogFormatError) as e:
        load_log(io.StringIO(text))
    assert e.value.line == 3 and "longer than 131072 characters" in str(e.value)


def test_log_config_takes_the_logs_step_and_refuses_trials() -> None:
    from csfilter import ConfigError, log_config

    tr = load_log(io.StringIO("time,position,force\n0,0,1\n0.001,0,1\n0.002,0,1\n"))
    cfg = log_config(RunConfig.from_dict({"filters": ["nipf"]}), tr)
    assert (cfg.params.dt, cfg.params.steps, cfg.trials) == (pytest.approx(0.001), 2, 1)
    with pytest.raises(ConfigError) as e:
        log_config(RunConfig.from_dict({"trials": 3}), tr)
    assert e.value.errors == [("trials", "got 3; a log is one recording, so trials must be 1")]
    slow = load_log(io.StringIO("time,position,force\n0,0,1\n0.05,0,1\n0.1,0,1\n"))
    with pytest.raises(ConfigError) as e:  # the default compliant model is unstable at a 50 ms step (hC/m ≥ 2)
        log_config(RunConfig.from_dict({}), slow)
    assert e.value.errors[0][0] == "params.damping" and "dt = 0.05 s" in e.value.errors[0][1]
