"""Simulated logs: `csfilter simulate` writes the CSV that `--log` reads, and a run on the file is
the run on the simulation (what the filters saw, bit for bit)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from csfilter.cli import main
from csfilter.params import RunConfig
from csfilter.runner import Stepper
from csfilter.scenario import load_log, make_scenario

STEPS = "400"


@pytest.mark.parametrize("preset", ["mujoco-foot", "physical-like"])
def test_a_simulated_log_reads_back_to_the_bit(preset: str, tmp_path: Path) -> None:
    path = tmp_path / "log.csv"
    assert (
        main(
            ["simulate", "--preset", preset, "--trial", "2", "--seed", "5", "--steps", STEPS, "-q", "--out", str(path)]
        )
        == 0
    )
    assert path.read_text().splitlines()[0] == "time,position,force,contact"
    log = load_log(path)
    p = RunConfig.from_dict({"preset": preset, "params": {"steps": int(STEPS)}}).params
    rows = make_scenario(p, 5, [2]).stream().take(p.steps + 1)
    assert np.array_equal(log.obs, rows.obs) and np.array_equal(log.reading, rows.reading)
    truth = rows.trial_truth().true_contact
    assert truth is not None and log.true_contact is not None
    assert np.array_equal(log.true_contact, truth[0] if truth.ndim == 2 else truth)
    assert log.dt == pytest.approx(p.dt, rel=1e-12) and log.steps == p.steps


def test_a_run_on_the_log_is_the_run_on_the_simulation(tmp_path: Path) -> None:
    # The filters see the same observations and readings, seeded by the same (seed, trial 0): their
    # per-step outputs must be identical, and so must every metric that needs only the contact flag
    # (a log has no true position: the RMSEs are NaN there).
    path, out = tmp_path / "foot.csv", tmp_path / "result.json"
    steps = 900  # 0.9 s at 1 kHz: the landing, the push-off and the second landing
    common = ["--preset", "mujoco-foot", "--steps", str(steps)]
    assert main(["simulate", *common, "-q", "--out", str(path)]) == 0
    argv = ["run", "--log", str(path), *common, "--wall", "0", "--filters", "nipf", "--models", "rigid"]
    assert main([*argv, "--no-kalman", "-q", "--out", str(out)]) == 0
    from_log = json.loads(out.read_text())
    cfg = RunConfig.from_dict(
        {
            "preset": "mujoco-foot",
            "filters": ["nipf"],
            "models": ["rigid"],
            "kalman": False,
            "params": {"steps": steps},
        }
    )
    direct = Stepper(cfg).run().to_json()
    assert from_log["scenario"]["source"] == "log: foot.csv"
    for field, values in direct["traces"]["single"]["nipf/rigid"].items():
        assert from_log["traces"]["single"]["nipf/rigid"][field] == values, field
    metrics = direct["metrics"]["nipf/rigid"]
    assert metrics["touch_events"]["mean"] == 2 and metrics["lift_events"]["mean"] == 1  # land, lift, land
    for name in ("touch_recall", "lift_recall", "state_accuracy", "brier", "false_touch_rate", "touch_delay_mean"):
        a, b = from_log["metrics"]["nipf/rigid"][name]["mean"], metrics[name]["mean"]
        assert (a is None and b is None) or a == pytest.approx(b, rel=1e-12), name
    assert from_log["metrics"]["nipf/rigid"]["rmse_pos"]["mean"] is None


def test_simulate_refuses_what_it_cannot_do(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["simulate", "--preset", "mujoco-palm"]) == 2
    assert "--out: give the CSV log to write" in capsys.readouterr().err
    assert (
        main(["simulate", "--preset", "mujoco-palm", "--mj-timestep", "0.0007", "--out", str(tmp_path / "a.csv")]) == 2
    )
    err = capsys.readouterr().err
    assert "params.mj_timestep" in err and "divide the time step" in err
    assert main(["simulate", "--trial", "-1", "--out", str(tmp_path / "b.csv")]) == 2
    assert "trial" in capsys.readouterr().err
    assert not (tmp_path / "a.csv").exists() and not (tmp_path / "b.csv").exists()


def test_the_command_line_does_not_import_mujoco_until_a_world_runs() -> None:
    code = (
        "import sys\n"
        "from csfilter.cli import build_parser\n"
        "import csfilter, csfilter.runner, csfilter.scenario\n"
        "build_parser().format_help()\n"
        "print('mujoco' in sys.modules)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=True)
    assert out.stdout.strip() == "False"
