"""The installed ``csfilter`` console script, run as a real process."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from csfilter import RunConfig, run

EXE = shutil.which("csfilter", path=str(Path(sys.executable).parent)) or "csfilter"


def _run(*args: str, cwd: Path | None = None) -> subprocess.CompletedProcess[str]:
    return subprocess.run([EXE, *args], capture_output=True, text=True, cwd=cwd, timeout=300)


def test_run_writes_the_documented_result(tmp_path: Path) -> None:
    config = {"preset": "physical-like", "filters": ["sir", "nipf"], "models": ["rigid"], "trials": 2,
              "seed": 4, "params": {"steps": 300}}
    (tmp_path / "config.json").write_text(json.dumps(config))
    proc = _run("run", "config.json", "--out", "out.json", "--csv", "out.csv", "--ft-bias", "0.5", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert "sir/rigid" in proc.stdout and "true contact onset" in proc.stdout
    doc = json.loads((tmp_path / "out.json").read_text())
    assert set(doc) >= {"csfilter_version", "config", "scenario", "metrics", "per_trial", "traces", "elapsed_s"}
    assert doc["config"]["params"]["ft_bias"] == 0.5 and doc["config"]["seed"] == 4
    assert set(doc["metrics"]) == {"sir/rigid", "nipf/rigid", "kalman"}
    m = doc["metrics"]["nipf/rigid"]["detection_delay"]
    assert set(m) == {"mean", "std", "p10", "p50", "p90", "n"}
    assert len(doc["per_trial"]["sir/rigid"]["brier"]) == 2
    assert len(doc["traces"]["time"]) == 300
    assert set(doc["traces"]["single"]["nipf/rigid"]) >= {"confidence", "mean_x", "ess"}
    assert set(doc["traces"]["summary"]["nipf/rigid"]["confidence"]) == {"mean", "p10", "p90"}
    # the echoed config reproduces the run through the library exactly
    again = run(RunConfig.from_dict(doc["config"])).to_json()
    assert again["per_trial"] == doc["per_trial"]
    header = (tmp_path / "out.csv").read_text().splitlines()[0].split(",")
    assert header[0] == "time" and "nipf/rigid:confidence" in header


def test_help_for_every_subcommand() -> None:
    top = _run("--help")
    assert top.returncode == 0 and "run" in top.stdout
    for sub in ("run", "schema"):
        proc = _run(sub, "--help")
        assert proc.returncode == 0 and "usage: csfilter " + sub in proc.stdout
    assert "--stiffness" in _run("run", "--help").stdout


def test_bad_input_exits_2_with_a_clear_message(tmp_path: Path) -> None:
    proc = _run("run", "--filters", "sir,ekf", "--mass", "-1", "--out", str(tmp_path / "x.json"))
    assert proc.returncode == 2
    assert "filters[1]: unknown name 'ekf'" in proc.stderr and "params.mass" in proc.stderr
    assert not (tmp_path / "x.json").exists()
    (tmp_path / "bad.csv").write_text("time,position,force\n0,0,1\n0.002,x,1\n")
    proc = _run("run", "--log", str(tmp_path / "bad.csv"), "--out", str(tmp_path / "x.json"))
    assert proc.returncode == 2 and "line 3, column 'position'" in proc.stderr
    proc = _run("run", str(tmp_path / "missing.json"))
    assert proc.returncode == 2 and "not found" in proc.stderr


def test_schema_command_prints_every_parameter() -> None:
    proc = _run("schema")
    doc = json.loads(proc.stdout)
    assert {p["name"] for p in doc["params"]} >= {"stiffness", "damping", "obs_noise"}
    assert "physical-like" in doc["presets"]
    # each preset with every parameter (its overrides applied) and a description of its truth
    for name in ("virtual", "physical-like", "physical-like-bouncing"):
        params = doc["preset_params"][name]
        assert set(params) == {p["name"] for p in doc["params"]}
        assert RunConfig.from_dict({"preset": name}).params.to_dict() == params
        assert doc["preset_descriptions"][name]
    assert doc["preset_params"]["physical-like"]["force_profile"] == "guarded-approach"


@pytest.mark.parametrize("flag", ["--trials", "--seed"])
def test_non_numeric_flags_are_rejected_by_argparse(flag: str) -> None:
    proc = _run("run", flag, "many")
    assert proc.returncode == 2 and "invalid int value" in proc.stderr
