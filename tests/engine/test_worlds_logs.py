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
    assert path.read_text().splitlines()[0] == "time,position,force,contact,input"
    log = load_log(path)
    p = RunConfig.from_dict({"preset": preset, "params": {"steps": int(STEPS)}}).params
    rows = make_scenario(p, 5, [2]).stream().take(p.steps + 1)
    assert np.array_equal(log.obs, rows.obs) and np.array_equal(log.reading, rows.reading)
    truth = rows.trial_truth()
    assert truth.true_contact is not None and log.true_contact is not None
    assert np.array_equal(
        log.true_contact, truth.true_contact[0] if truth.true_contact.ndim == 2 else truth.true_contact
    )
    # the input column: trial 2's own applied force ū (each MuJoCo trial draws its physics)
    assert truth.true_force is not None and log.true_force is not None
    u = np.broadcast_to(truth.true_force, rows.obs.shape)[0]
    assert np.array_equal(log.true_force, u) and np.ptp(u) > 1.0  # a force that varies, not a column of 0
    assert log.dt == pytest.approx(p.dt, rel=1e-12) and log.steps == p.steps


@pytest.mark.parametrize("ft_model", ["applied", "contact"])
def test_a_run_on_the_log_is_the_run_on_the_simulation(ft_model: str, tmp_path: Path) -> None:
    # The filters see the same observations and readings, seeded by the same (seed, trial 0): their
    # per-step outputs must be identical, and so must every metric that needs only the contact flag
    # (a log has no true position: the RMSEs are NaN there). Read as the contact force, the reading
    # is weighed against λ and the filters (and the Kalman filter) take the known applied force ū as
    # their input: the log's input column, which must carry it to the bit for the runs to agree.
    path, out = tmp_path / "foot.csv", tmp_path / "result.json"
    steps = 900  # 0.9 s at 1 kHz: the landing, the push-off and the second landing
    common = ["--preset", "mujoco-foot", "--steps", str(steps), "--ft-model", ft_model]
    assert main(["simulate", *common, "-q", "--out", str(path)]) == 0
    argv = ["run", "--log", str(path), *common, "--wall", "0", "--filters", "nipf,fspf", "--models", "rigid"]
    assert main([*argv, "-q", "--out", str(out)]) == 0
    from_log = json.loads(out.read_text())
    cfg = RunConfig.from_dict(
        {
            "preset": "mujoco-foot",
            "filters": ["nipf", "fspf"],
            "models": ["rigid"],
            "params": {"steps": steps, "ft_model": ft_model},
        }
    )
    direct = Stepper(cfg).run().to_json()
    assert from_log["scenario"]["source"] == "log: foot.csv"
    assert from_log["config"]["params"]["ft_model"] == ft_model
    for pair in ("nipf/rigid", "fspf/rigid"):
        for field, values in direct["traces"]["single"][pair].items():
            assert from_log["traces"]["single"][pair][field] == values, (pair, field)
    for field, values in direct["traces"]["single"]["kalman"].items():
        assert from_log["traces"]["single"]["kalman"][field] == values, field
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
