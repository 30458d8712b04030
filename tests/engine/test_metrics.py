"""Event metrics on hand-built sequences with known answers, against an offline reference, and
on a recorded log with several contacts."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from csfilter import dynamics
from csfilter.cli import main as cli_main
from csfilter.metrics import MetricAccumulator

DT = 1e-3  # 1 ms rows: a delay of k rows is k ms
W = 0.010  # the event window, 10 rows


def score(
    conf: np.ndarray, truth: np.ndarray, *, blocks: list[int] | None = None, window: float = W, threshold: float = 0.5
) -> dict[str, np.ndarray]:
    """Feed rows 1 … K of ``conf`` (trials, K) and ``truth`` (K,) in blocks of the given sizes."""
    conf = np.atleast_2d(np.asarray(conf, float))
    truth = np.asarray(truth, bool)
    k = truth.size
    acc = MetricAccumulator(conf.shape[0], DT, threshold, window)
    sizes = blocks or [k]
    start = 0
    while start < k:
        s = min(sizes[0] if len(sizes) == 1 else sizes.pop(0), k - start)
        rows = np.arange(start + 1, start + 1 + s)
        z = np.zeros((conf.shape[0], s))
        acc.update(
            rows, {"mean_x": z, "confidence": conf[:, start : start + s]}, z, None, None, truth[start : start + s]
        )
        start += s
    return acc.result()


def steps(k: int, *on: tuple[int, int]) -> np.ndarray:
    """A 0/1 sequence over rows 1 … k, 1 on the half-open row ranges [a, b)."""
    x = np.zeros(k)
    for a, b in on:
        x[a - 1 : b - 1] = 1.0
    return x


def one(r: dict[str, np.ndarray], name: str) -> float:
    return float(r[name][0])


def test_a_crossing_one_ms_early_is_a_detection_not_a_false_alarm() -> None:
    truth = steps(300, (100, 301))
    r = score(steps(300, (99, 301)), truth)
    assert one(r, "touch_events") == 1 and one(r, "touch_recall") == 1 and one(r, "touch_precision") == 1
    assert one(r, "touch_delay_mean") == pytest.approx(-1e-3) and one(r, "touch_delay_median") == pytest.approx(-1e-3)
    assert one(r, "false_alarm") == 0  # within the ±10 ms window
    assert one(r, "false_touch_rate") == 0
    # the first-onset metrics keep their old definitions: an alarm 1 ms early is a false alarm
    # there, and the persisting early alarm gives a detection delay of 0
    assert one(r, "false_alarm_any") == 1 and one(r, "false_alarm_lead") == pytest.approx(1e-3)
    assert one(r, "detection_delay") == 0
    # one wrong row out of 300; off the wall the confidence is 1 on one of 99 rows
    assert one(r, "state_accuracy") == pytest.approx(299 / 300)
    assert one(r, "off_confidence") == pytest.approx(1 / 99)
    assert one(r, "post_confidence") == 1


def test_an_alarm_beyond_the_window_is_a_false_alarm_and_a_false_contact() -> None:
    truth = steps(300, (100, 301))
    r = score(steps(300, (89, 301)), truth)  # 11 ms early: outside ±10 ms
    assert one(r, "false_alarm") == 1 and one(r, "touch_recall") == 0 and one(r, "touch_precision") == 0
    assert math.isnan(one(r, "touch_delay_mean"))
    assert one(r, "false_touch_rate") == pytest.approx(1 / (99 * DT))  # one per 99 ms out of contact
    r = score(steps(300, (90, 301)), truth)  # exactly 10 ms early: inside (the window is inclusive)
    assert one(r, "false_alarm") == 0 and one(r, "touch_delay_mean") == pytest.approx(-10e-3)


def test_a_missed_lift_off() -> None:
    truth = steps(400, (100, 200))
    r = score(steps(400, (103, 401)), truth)  # detects the touch-down 3 ms late, never lets go
    assert one(r, "touch_recall") == 1 and one(r, "touch_delay_mean") == pytest.approx(3e-3)
    assert one(r, "lift_events") == 1 and one(r, "lift_recall") == 0
    assert math.isnan(one(r, "lift_precision"))  # no lift-off crossing at all
    assert math.isnan(one(r, "lift_delay_mean"))
    assert one(r, "false_lift_rate") == 0 and one(r, "false_touch_rate") == 0
    # wrong on rows 100-102 and 200-400; off the wall: 99 + 201 rows, confidence 1 on the last 201
    assert one(r, "state_accuracy") == pytest.approx(1 - (3 + 201) / 400)
    assert one(r, "off_confidence") == pytest.approx(201 / 300)
    # post_confidence alone cannot see the missed lift-off: it is nearly perfect
    assert one(r, "post_confidence") == pytest.approx(97 / 100)


def test_a_double_contact_is_scored_on_both() -> None:
    truth = steps(500, (100, 150), (300, 350))
    # touch-downs 2 ms late and 5 ms early; lift-offs 1 ms late and 11 ms late (missed)
    r = score(steps(500, (102, 151), (295, 361)), truth)
    assert one(r, "touch_events") == 2 and one(r, "touch_recall") == 1 and one(r, "touch_precision") == 1
    assert one(r, "touch_delay_mean") == pytest.approx(-1.5e-3) and one(r, "touch_delay_median") == pytest.approx(
        -1.5e-3
    )
    assert one(r, "lift_events") == 2 and one(r, "lift_recall") == 0.5 and one(r, "lift_precision") == 0.5
    assert one(r, "lift_delay_mean") == pytest.approx(1e-3)
    # the late lift-off crossing comes after the truth left the wall: a missed event, not a
    # false release while in contact
    assert one(r, "false_lift_rate") == 0
    # only the first contact is seen by the first-onset metrics
    assert one(r, "detection_delay") == pytest.approx(2e-3) and one(r, "false_alarm_any") == 0
    # the old drops count cannot tell a right lift-off from a wrong one: both falls count
    assert one(r, "drops") == 2


def test_flicker_and_drop_count_once_each_as_false_contact_and_false_release() -> None:
    truth = steps(400, (200, 401))
    conf = steps(400, (50, 53), (200, 300), (305, 401))  # a 3 ms flicker off the wall; a 5 ms drop on it
    r = score(conf, truth)
    assert one(r, "touch_recall") == 1 and one(r, "touch_precision") == pytest.approx(1 / 3)
    assert one(r, "false_touch_rate") == pytest.approx(1 / (199 * DT))  # the flicker; the re-touch is on the wall
    assert one(r, "false_lift_rate") == pytest.approx(1 / (201 * DT))  # the drop; the flicker's end is off it
    assert one(r, "lift_events") == 0 and one(r, "lift_precision") == 0  # two lift-off crossings, none true
    assert one(r, "tv_confidence") == 5  # five unit steps: rows 50, 53, 200, 300, 305


def test_no_contact_at_all() -> None:
    r = score(steps(200, (20, 30)), np.zeros(200))
    assert one(r, "touch_events") == 0 and math.isnan(one(r, "touch_recall")) and one(r, "touch_precision") == 0
    assert one(r, "false_alarm") == 1 and math.isnan(one(r, "detection_delay"))
    assert math.isnan(one(r, "false_lift_rate")) and math.isnan(one(r, "post_confidence"))


def _reference(
    conf: np.ndarray, truth: np.ndarray, window_rows: int, threshold: float, dt: float = DT
) -> dict[str, float]:
    """An offline, whole-history implementation of the event metrics of one trial."""
    det = np.concatenate([[False], conf >= threshold])
    tru = np.concatenate([[False], truth.astype(bool)])
    rows = np.arange(1, truth.size + 1)
    out: dict[str, float] = {}
    for name, ev_mask, cr_mask in (
        ("touch", tru[1:] & ~tru[:-1], det[1:] & ~det[:-1]),
        ("lift", ~tru[1:] & tru[:-1], ~det[1:] & det[:-1]),
    ):
        events, crossings = rows[ev_mask], rows[cr_mask]
        used = np.zeros(crossings.size, bool)
        delays = []
        for e in events:  # in time order, each takes the earliest free crossing within ±W
            free = np.flatnonzero(~used & (np.abs(crossings - e) <= window_rows))
            if free.size:
                used[free[0]] = True
                delays.append(crossings[free[0]] - e)
        out[f"{name}_events"] = float(events.size)
        out[f"{name}_recall"] = len(delays) / events.size if events.size else math.nan
        out[f"{name}_precision"] = len(delays) / crossings.size if crossings.size else math.nan
        out[f"{name}_delay_mean"] = float(np.mean(delays)) * dt if delays else math.nan
        out[f"{name}_delay_median"] = float(np.median(delays)) * dt if delays else math.nan
        state = truth.astype(bool)[crossings[~used] - 1]
        if name == "touch":
            t_out = (~truth.astype(bool)).sum() * dt
            out["false_touch_rate"] = float((~state).sum()) / t_out if t_out else math.nan
        else:
            t_in = truth.astype(bool).sum() * dt
            out["false_lift_rate"] = float(state.sum()) / t_in if t_in else math.nan
    out["state_accuracy"] = float(np.mean((conf >= threshold) == truth.astype(bool)))
    return out


def test_online_matches_the_offline_reference_for_any_block_split() -> None:
    # 150 random sequences (several contacts, a noisy confidence that flickers around θ), each
    # scored whole, one row at a time and in random blocks: all three must equal the reference
    # exactly (counts and delays are whole rows; no tolerance is needed).
    rng = np.random.default_rng(11)
    for case in range(150):
        k = int(rng.integers(30, 400))
        truth = np.zeros(k)
        for _ in range(int(rng.integers(0, 5))):
            a = int(rng.integers(0, k))
            truth[a : a + int(rng.integers(1, 60))] = 1.0
        lag = int(rng.integers(-15, 16))
        conf = np.clip(np.roll(truth, lag) + rng.normal(0, rng.uniform(0.05, 0.6), (3, k)), 0, 1)
        win = int(rng.integers(0, 20))
        ref = [_reference(conf[i], truth, win, 0.5) for i in range(3)]
        splits = [None, [1], list(rng.integers(1, 40, size=k))]
        results = [score(conf, truth, blocks=b, window=win * DT) for b in splits]
        for r in results:
            for i in range(3):
                for key, value in ref[i].items():
                    got = float(r[key][i])
                    assert (math.isnan(got) and math.isnan(value)) or got == pytest.approx(value, abs=1e-12), (
                        case,
                        i,
                        key,
                        got,
                        value,
                    )
        for r in results[1:]:
            for key in r:
                np.testing.assert_array_equal(r[key], results[0][key], err_msg=f"{case} {key}")


# --------------------------------------------------------------------------- a recorded log
def _taps_log(path: Path) -> tuple[np.ndarray, float]:
    """A log of three guarded taps on a rigid wall at 0.05 m: a velocity servo approaches at
    0.05 m/s, presses with 2 N for 0.15 s, backs off at 0.05 m/s for 0.1 s, and again. The
    position column has 0.5 mm noise and the force column (the F/T reading) 0.1 N; seeded."""
    h, m, wall = 0.002, 2.0, 0.05
    rng = np.random.default_rng(3)
    x, v, phase_end, phase = 0.04, 0.0, 0.0, "approach"
    rows = []
    taps = 0
    for k in range(1000):
        t = k * h
        if phase == "approach":
            u = float(np.clip(40.0 * (0.05 - v), -3, 3))
        elif phase == "press":
            u = 2.0
        else:
            u = float(np.clip(40.0 * (-0.05 - v), -3, 3))
        xn, vn, lam = dynamics.rigid_step(x, v, u, mass=m, dt=h, wall=wall)
        contact = bool(wall - x <= 1e-6)
        rows.append((t, x + 5e-4 * rng.standard_normal(), u + 0.1 * rng.standard_normal(), int(contact)))
        if phase == "approach" and lam > 0:
            phase, phase_end, taps = "press", t + 0.15, taps + 1
        elif phase == "press" and t >= phase_end:
            phase, phase_end = "retract", t + 0.1
        elif phase == "retract" and t >= phase_end and taps < 3:
            phase = "approach"
        x, v = float(xn), float(vn)
    lines = ["time,position,force,contact"] + [f"{t:.4f},{p:.7f},{f:.5f},{c}" for t, p, f, c in rows]
    path.write_text("\n".join(lines) + "\n")
    return np.array([r[3] for r in rows], float), h


def test_a_recorded_log_with_several_contacts_is_scored_on_all_of_them(tmp_path: Path) -> None:
    log = tmp_path / "taps.csv"
    contact, h = _taps_log(log)
    true_rows = contact[1:].astype(bool)  # rows 1 … K are scored
    n_touch = int(np.sum(true_rows[1:] & ~true_rows[:-1]) + true_rows[0])
    n_lift = int(np.sum(~true_rows[1:] & true_rows[:-1]))
    assert n_touch == 3 and n_lift == 3
    out = tmp_path / "r.json"
    # the wall given (a log without one would have it estimated): the filters' model matches the log's
    code = cli_main(
        [
            "run",
            "--log",
            str(log),
            "--wall",
            "0.05",
            "--filters",
            "nipf,nspf",
            "--models",
            "rigid",
            "--traces",
            "summary",
            "--quiet",
            "--out",
            str(out),
        ]
    )
    assert code == 0
    doc = json.loads(out.read_text())
    window = doc["config"]["params"]["event_window"]
    for pair in ("nipf/rigid", "nspf/rigid"):
        per = doc["per_trial"][pair]
        assert per["touch_events"] == [3] and per["lift_events"] == [3]
        conf = np.array(doc["traces"]["single"][pair]["confidence"])
        ref = _reference(
            conf, true_rows, math.floor(window / h + 1e-9), doc["config"]["params"]["confidence_threshold"], dt=h
        )
        for key, value in ref.items():
            got = per[key][0]
            got = math.nan if got is None else got
            assert (math.isnan(got) and math.isnan(value)) or got == pytest.approx(value, rel=1e-12), (pair, key)
    # NIPF with the matching rigid model finds every touch-down and lift-off of this clean log
    nipf = doc["per_trial"]["nipf/rigid"]
    assert nipf["touch_recall"] == [1.0] and nipf["lift_recall"] == [1.0]


# --------------------------------------------------------------------------- tracking, calibration, diagnostics
def _tracking_case(blocks: list[tuple[int, int]]) -> dict[str, np.ndarray]:
    """Four rows worked out by hand (1 trial, 1 ms rows, θ = 0.5, W = 10 ms), fed in ``blocks``.

    true x 0 1 2 3 m, estimate 0 2 2 5 (errors 0 1 0 2); true v 0, estimate 1 1 3 3; the
    observations 0, missing, 2, 4 (distances 0, –, 0, 1); true contact from row 3 (the onset);
    confidence 0 0.6 1 0.2."""
    true_x, mean_x = np.array([0.0, 1, 2, 3]), np.array([[0.0, 2, 2, 5]])
    true_v, mean_v = np.zeros(4), np.array([[1.0, 1, 3, 3]])
    obs = np.array([[0.0, np.nan, 2, 4]])
    contact = np.array([False, False, True, True])
    out = {
        "mean_x": mean_x,
        "mean_v": mean_v,
        "confidence": np.array([[0.0, 0.6, 1.0, 0.2]]),
        "resampled": np.array([[1.0, 0, 1, 1]]),
        "reset": np.array([[0.0, 0, 1, 0]]),
        "lost": np.array([[0.0, 0, 0, 1]]),
        "ess": np.array([[100.0, 50, 20, 80]]),
        "unique": np.array([[10.0, 9, 8, 7]]),
    }
    acc = MetricAccumulator(1, DT, 0.5, W)
    for a, b in blocks:
        acc.update(
            np.arange(a + 1, b + 1),
            {k: v[:, a:b] for k, v in out.items()},
            obs[:, a:b],
            true_x[a:b],
            true_v[a:b],
            contact[a:b],
        )
    return acc.result()


@pytest.mark.parametrize("blocks", [[(0, 4)], [(0, 1), (1, 3), (3, 4)]], ids=["whole", "split"])
def test_tracking_calibration_and_diagnostics_against_hand_computed_values(blocks: list[tuple[int, int]]) -> None:
    r = _tracking_case(blocks)
    exact = 1e-15  # sums of a few exact values: rounding only
    want = {
        "rmse_pos_pre": math.sqrt((0 + 1) / 2),  # rows 1-2, before the onset
        "rmse_vel_pre": 1.0,
        "rmse_pos": math.sqrt((0 + 1 + 0 + 4) / 4),
        "rmse_obs": math.sqrt((0 + 0 + 1) / 3),  # the missing observation is left out
        "brier": (0 + 0.6**2 + 0 + 0.8**2) / 4,
        "post_confidence": (1.0 + 0.2) / 2,
        "off_confidence": (0.0 + 0.6) / 2,
        "tv_confidence": 0.6 + 0.4 + 0.8,
        "state_accuracy": 2 / 4,  # right on rows 1 and 3
        "detection_delay": 0.0,  # above θ at the onset row itself
        "false_alarm_any": 1.0,  # row 2, one step early …
        "false_alarm_lead": 1 * DT,
        "false_alarm": 0.0,  # … within the window: not a false alarm
        "drops": 1.0,  # row 4 falls below θ after the detection
        "resamples": 3.0,
        "resets": 1.0,
        "lost": 1.0,
        "min_ess": 20.0,
        "final_unique": 7.0,
    }
    for key, value in want.items():
        assert one(r, key) == pytest.approx(value, abs=exact), key


def test_without_truth_only_the_observation_metrics_are_defined() -> None:
    acc = MetricAccumulator(2, DT, 0.5, W)
    est = np.array([[1.0, 2.0], [0.0, 0.0]])
    acc.update(
        np.arange(1, 3),
        {"mean_x": est, "confidence": np.ones((2, 2))},
        np.array([[1.0, 0.0], [3.0, 4.0]]),
        None,
        None,
        None,
    )
    r = acc.result()
    np.testing.assert_allclose(r["rmse_obs"], [math.sqrt(4 / 2), math.sqrt(25 / 2)], rtol=1e-15)
    for key in ("rmse_pos_pre", "rmse_pos", "post_confidence", "brier", "touch_recall", "state_accuracy"):
        assert np.isnan(r[key]).all(), key


def test_the_event_window_is_whole_steps() -> None:
    # 10 ms at 2 ms steps is 5 rows although 0.010 / 0.002 is not exactly 5 in binary
    assert MetricAccumulator(1, 0.002, 0.5, 0.010).window_rows == 5
    assert MetricAccumulator(1, 0.003, 0.5, 0.010).window_rows == 3


# --------------------------------------------------------------------------- map metrics
def test_map_metrics_against_hand_computed_values() -> None:
    # 1 trial, rows 1-4, onset at row 3, true wall 1.0 m; K estimated in a world whose K is
    # unknown (no truth), C estimated with the truth 50 N·s/m.
    from csfilter.metrics import map_metric_names

    acc = MetricAccumulator(
        1, DT, 0.5, W, map_truth={"wall": 1.0, "stiffness": None, "damping": 50.0}, converge_width=0.1
    )
    a = lambda *v: np.array([v], np.float64)  # noqa: E731
    out = {
        "mean_x": np.zeros((1, 4)),
        "mean_v": np.zeros((1, 4)),
        "confidence": np.ones((1, 4)),
        "wall_mean": a(0.8, 0.9, 1.1, 1.0),
        "wall_std": a(0.3, 0.2, 0.1, 0.01),
        "wall_q05": a(0.5, 0.6, 0.95, 0.98),
        "wall_q25": a(0.7, 0.8, 1.02, 0.99),
        "wall_q75": a(1.2, 1.0, 1.15, 1.005),
        "wall_q95": a(1.5, 1.2, 1.2, 1.01),
    }
    for name, last in (
        ("stiffness", (1e4, 2e3, 7e3, 9e3, 1.1e4, 1.3e4)),
        ("damping", (60.0, 5.0, 52.0, 55.0, 65.0, 70.0)),
    ):
        for st, value in zip(("mean", "std", "q05", "q25", "q75", "q95"), last, strict=True):
            out[f"{name}_{st}"] = np.full((1, 4), value)
    acc.update(np.arange(1, 5), out, np.zeros((1, 4)), np.zeros(4), np.zeros(4), np.array([False, False, True, True]))
    r = acc.result()
    assert set(map_metric_names((True, True, True))) <= set(r)
    want = {
        "wall_estimate": 1.0,
        "wall_error": 0.0,
        "wall_std": 0.01,
        "wall_width90": 1.01 - 0.98,
        "wall_rmse": math.sqrt((0.04 + 0.01 + 0.01 + 0) / 4),
        "wall_rmse_post": math.sqrt((0.01 + 0) / 2),
        "wall_cover50": 1.0,
        "wall_cover90": 1.0,  # 0.99 ≤ 1 ≤ 1.005 and 0.98 ≤ 1 ≤ 1.01 at the end
        "wall_cover90_post": 1.0,  # rows 3 and 4 both hold the truth
        "wall_converge_time": 1 * DT,  # row 3 is 0.25 m wide, row 4 (0.03 m) is the first narrower than 0.1
        "damping_error": 10.0,
        "damping_cover50": 0.0,
        "damping_cover90": 0.0,  # 50 < 52 and < 55
    }
    for key, value in want.items():
        assert one(r, key) == pytest.approx(value, abs=1e-12), key
    for key in ("stiffness_error", "stiffness_cover50", "stiffness_cover90"):
        assert math.isnan(one(r, key)), key


def test_map_truth_names_what_the_world_knows() -> None:
    from csfilter.metrics import map_truth
    from csfilter.params import Params

    compliant = Params.from_dict({"truth_model": "compliant", "truth_stiffness": 5e4})
    assert map_truth(compliant, (True, True, True), simulated=True) == {
        "wall": compliant.wall,
        "stiffness": 5e4,
        "damping": compliant.truth_damping,
    }
    assert map_truth(Params(), (True, True, False), simulated=True) == {"wall": Params().wall, "stiffness": None}
    assert map_truth(compliant, (True, False, False), simulated=False) == {"wall": None}


def test_summarize_over_the_finite_values() -> None:
    from csfilter.metrics import summarize

    s = summarize(np.array([4.0, 1.0, np.nan, 3.0, 2.0, np.inf]))
    assert s["n"] == 4 and s["mean"] == 2.5 and s["p50"] == 2.5
    assert s["std"] == pytest.approx(math.sqrt(5 / 3), rel=1e-15)  # sample std, ddof = 1
    # linear interpolation between order statistics: the 10 % point lies 0.3 of the way from 1 to 2
    assert s["p10"] == pytest.approx(1.3, rel=1e-15) and s["p90"] == pytest.approx(3.7, rel=1e-15)
    assert summarize(np.array([7.0]))["std"] == 0.0
    assert summarize(np.array([np.nan])) == {"mean": None, "std": None, "p10": None, "p50": None, "p90": None, "n": 0}


def test_outputs_without_diagnostics_count_no_resampling_and_have_no_ess() -> None:
    # a confidence without a particle filter's diagnostics (a detector's): its counts are 0, its
    # ESS and lineages undefined; without the truth the errors are undefined too
    r = score(np.ones((2, 4)), np.array([False, True, True, True]))
    for name in ("resamples", "resets", "lost"):
        np.testing.assert_array_equal(r[name], [0.0, 0.0])
    assert np.isnan(r["min_ess"]).all() and np.isnan(r["final_unique"]).all() and np.isnan(r["rmse_pos"]).all()
    assert one(r, "post_confidence") == 1.0
