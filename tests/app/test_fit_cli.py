"""``csfilter fit`` as a user meets it: bad input exits 2 naming what is wrong and what is allowed
(before any cluster starts), and a fit written by the command is a config ``csfilter run`` takes."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from csfilter.fit.check import check_logs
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
    p = _run(
        "fit",
        str(log_file),
        "--fit",
        "obs_noise",
        "--particles",
        "100",
        "--replicates",
        "2",
        "--local",
        "--out",
        str(out),
    )
    assert p.returncode == 0, p.stderr
    doc = json.loads(out.read_text())
    assert set(doc) == {"config", "fit"} and list(doc["fit"]["parameters"]) == ["obs_noise"]
    assert "obs_noise" in p.stdout and "95 % interval" in p.stdout
    est = doc["fit"]["parameters"]["obs_noise"]["estimate"]
    r = _run("run", str(out), "--log", str(log_file), "--out", str(tmp_path / "r.json"), "--quiet")
    assert r.returncode == 0, r.stderr
    res = json.loads((tmp_path / "r.json").read_text())
    assert res["config"]["params"]["obs_noise"] == est and res["config"]["filters"] == ["nipf"]
