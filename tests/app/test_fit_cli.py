"""``csfilter fit`` as a user meets it: bad input exits 2 naming what is wrong and what is allowed
(before any cluster starts), and a fit written by the command is a config ``csfilter run`` takes."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from csfilter.fit.check import CHECK_WORLD, check_logs, check_truth
from csfilter.scenario import write_log

CLI = [sys.executable, "-m", "csfilter.cli"]


def _run(*args: str, timeout: float = 600) -> subprocess.CompletedProcess[str]:
    return subprocess.run([*CLI, *args], capture_output=True, text=True, timeout=timeout)


@pytest.fixture(scope="module")
def log_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("fit") / "log.csv"
    write_log(check_logs(1)[0], path)
    return path


def test_a_bad_fit_name_exits_2_and_lists_the_allowed(log_file: Path, tmp_path: Path) -> None:
    p = _run("fit", str(log_file), "--fit", "obs_noise,stifness", "--local", "--out", str(tmp_path / "f.json"))
    assert p.returncode == 2
    assert "stifness" in p.stderr and "allowed for nipf/compliant: obs_noise, mass, stiffness, damping" in p.stderr
    assert not (tmp_path / "f.json").exists()


def test_an_unreadable_log_exits_2_naming_it(tmp_path: Path) -> None:
    p = _run("fit", str(tmp_path / "missing.csv"), "--local")
    assert p.returncode == 2 and "missing.csv not found" in p.stderr
    bad = tmp_path / "bad.csv"
    bad.write_text("time,position,force\n0,0,1\n0.002,zero,1\n")
    p = _run("fit", str(bad), "--local")
    assert p.returncode == 2 and "line 3, column 'position'" in p.stderr and "'zero' is not a number" in p.stderr


def test_a_fitted_file_runs_with_csfilter_run(log_file: Path, tmp_path: Path) -> None:
    out = tmp_path / "fitted.json"
    known = tmp_path / "known.json"  # the parameters not fitted, at the log's truth
    known.write_text(json.dumps({"params": {k: v for k, v in check_truth().items() if k != "obs_noise"}}))
    p = _run(
        "fit",
        str(log_file),
        "--config",
        str(known),
        "--fit",
        "obs_noise",
        "--particles",
        "300",
        "--replicates",
        "2",
        "--profile",
        "--local",
        "--out",
        str(out),
    )
    assert p.returncode == 0, p.stderr
    doc = json.loads(out.read_text())
    assert set(doc) == {"config", "fit"} and list(doc["fit"]["parameters"]) == ["obs_noise"]
    assert "obs_noise" in p.stdout and "95 % interval" in p.stdout and "profile 95 %" in p.stdout
    prof = doc["fit"]["parameters"]["obs_noise"]["profile_interval95"]
    assert prof[0] < doc["fit"]["parameters"]["obs_noise"]["estimate"] < prof[1]
    drops = doc["fit"]["profile"]["obs_noise"]["drop"]
    # nine points or more along the path, the estimate's (the reference) among them, and the profile
    # fallen by more than the interval's 1.92 nats at both ends
    assert len(drops) >= 9 and 0.0 in drops and drops[0] > 1.92 and drops[-1] > 1.92
    est = doc["fit"]["parameters"]["obs_noise"]["estimate"]
    r = _run("run", str(out), "--log", str(log_file), "--out", str(tmp_path / "r.json"), "--quiet")
    assert r.returncode == 0, r.stderr
    res = json.loads((tmp_path / "r.json").read_text())
    assert res["config"]["params"]["obs_noise"] == est and res["config"]["filters"] == ["nipf"]


def test_the_check_reports_the_intervals_of_its_fits_that_hold_the_truth(tmp_path: Path) -> None:
    """``--check`` bounded (2 logs, 2 parameters, the rest at the truth): the counts it prints are
    the intervals in the file it writes that hold the world's parameters, recounted here."""
    out = tmp_path / "check.json"
    p = _run(
        "fit",
        "--check",
        "2",
        "--fit",
        "obs_noise,mass",
        "--particles",
        "300",
        "--replicates",
        "2",
        "--profile",
        "--local",
        "--out",
        str(out),
    )
    assert p.returncode == 0, p.stderr
    doc = json.loads(out.read_text())
    assert len(doc["fits"]) == 2 and doc["fitted"] == 2
    rows = {
        line.split()[0]: line.split() for line in p.stdout.splitlines() if line.split()[:1] in (["obs_noise"], ["mass"])
    }
    for name in ("obs_noise", "mass"):
        truth = CHECK_WORLD[name]
        wald = sum(f["interval95"][name][0] <= truth <= f["interval95"][name][1] for f in doc["fits"])
        prof = sum(f["profile_interval95"][name][0] <= truth <= f["profile_interval95"][name][1] for f in doc["fits"])
        # parameter, truth, "k/2" (Wald), rate, "k/2" (profile), rate, median estimate
        assert rows[name][2] == f"{wald}/2" and rows[name][4] == f"{prof}/2", p.stdout
        assert doc["covered"][name] == wald and doc["covered_profile"][name] == prof
