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
    config = {
        "preset": "physical-like",
        "filters": ["sir", "nipf"],
        "models": ["rigid"],
        "trials": 2,
        "seed": 4,
        "params": {"steps": 300},
    }
    (tmp_path / "config.json").write_text(json.dumps(config))
    proc = _run("run", "config.json", "--out", "out.json", "--csv", "out.csv", "--ft-bias", "0.5", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert "sir/rigid" in proc.stdout and "true contact onset" in proc.stdout
    doc = json.loads((tmp_path / "out.json").read_text())
    assert set(doc) >= {"csfilter_version", "config", "scenario", "metrics", "per_trial", "traces", "elapsed_s"}
    assert doc["config"]["params"]["ft_bias"] == 0.5 and doc["config"]["seed"] == 4
    # the filters, the Kalman baseline and every baseline detector (under their names)
    assert set(doc["metrics"]) == {"sir/rigid", "nipf/rigid", "kalman", "position", "force", "cusum", "imm"}
    assert "recall @≤1 FA/s" in proc.stdout and "tuned on 10 unscored trial(s)" in proc.stdout
    assert set(doc["scores"]) == {"sir/rigid", "nipf/rigid", "position", "force", "cusum", "imm"}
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


# What ``csfilter --help`` must not load: the compiler, the compiled kernels and the parameter
# schema that imports them, the cluster, the plots, and the web app's server, jobs and sessions.
_HEAVY = ("numba", "dask", "distributed", "plotly", "fastapi", "starlette", "uvicorn", "viser", "pydantic")
_HEAVY_OURS = (
    "csfilter._kernels",
    "csfilter.params",
    "csfilter.runner",
    *(f"{app}.{part}" for app in ("app", "csfilter_app") for part in ("jobs", "api", "live")),
)
_MODULES_AFTER = """
import json, runpy, sys
sys.argv = ["csfilter", *sys.argv[1:]]
try:
    runpy.run_module("csfilter", run_name="__main__")
except SystemExit as e:
    code = e.code
print(json.dumps({"code": code, "modules": sorted(sys.modules)}), file=sys.stderr)
"""


def _modules_after(*args: str) -> tuple[int, str, list[str]]:
    """(exit code, stdout, every module loaded) of ``python -m csfilter ARGS`` in a child process."""
    proc = subprocess.run([sys.executable, "-c", _MODULES_AFTER, *args], capture_output=True, text=True, timeout=120)
    doc = json.loads(proc.stderr.strip().splitlines()[-1])
    return int(doc["code"] or 0), proc.stdout, list(doc["modules"])


def test_help_loads_neither_numba_nor_dask_nor_the_apps_heavy_modules() -> None:
    code, out, modules = _modules_after("--help")
    assert code == 0
    for sub in ("run", "reproduce", "bench", "serve", "startup", "sweep", "kernels", "schema"):
        assert f"    {sub}" in out  # every subcommand is listed with its help line
    heavy = [m for m in modules if m.split(".")[0] in _HEAVY or m.startswith(_HEAVY_OURS)]
    assert heavy == []
    # a subcommand's own --help builds only it: ``run --help`` needs the schema (its flags), others not
    code, out, modules = _modules_after("reproduce", "--help")
    assert code == 0 and "--quick" in out and not any(m.split(".")[0] in _HEAVY for m in modules)
    code, out, modules = _modules_after("run", "--help")
    assert code == 0 and "--stiffness" in out and "csfilter.params" in modules


def test_python_m_csfilter_is_the_command() -> None:
    proc = subprocess.run([sys.executable, "-m", "csfilter", "--version"], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0 and proc.stdout.startswith("csfilter ")
    proc = subprocess.run([sys.executable, "-m", "csfilter"], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2 and "usage: csfilter" in proc.stdout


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


def _log_file(path: Path, seed: int = 3) -> float:
    """A simulated run (virtual preset: rigid wall at 0.05 m) written as a CSV log; returns the wall."""
    from csfilter.params import Params
    from csfilter.scenario import simulate

    p = Params(steps=400)
    tr = simulate(p, trials=1, seed=seed)
    rows = ["time,position,force,contact"]
    rows += [
        f"{float(tr.time[i])!r},{float(tr.obs[0, i])!r},{float(tr.reading[0, i])!r},{int(tr.true_contact[i])}"
        for i in range(401)
    ]
    path.write_text("\n".join(rows) + "\n")
    return p.wall


def test_a_log_without_a_wall_estimates_it(tmp_path: Path) -> None:
    """No --wall: the wall is estimated from a prior over the log's whole travel (said on
    stderr and echoed in the config) and lands on the true wall: the posterior std after ~240
    steps in contact is σ_o/√240 ≈ 0.03 mm, so 0.2 mm is more than 6 std."""
    wall = _log_file(tmp_path / "log.csv")
    proc = _run("run", "--log", "log.csv", "--filters", "nipf", "--models", "rigid", "--out", "out.json", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert "wall estimated (no wall given)" in proc.stderr and "wall prior soft-uniform: flat over" in proc.stderr
    # the map table shows the estimate; the error needs the true wall, which a log has not
    assert "estimate" in proc.stdout and "wall error" not in proc.stdout and "true wall unknown" in proc.stdout
    doc = json.loads((tmp_path / "out.json").read_text())
    cfg = doc["config"]
    assert cfg["wall"] == "estimated" and cfg["params"]["wall_prior"] == "soft-uniform"
    assert "wall prior: soft-uniform: flat over [" in proc.stdout  # the table's line says the prior
    assert cfg["params"]["steps"] == 400 and doc["scenario"]["steps"] == 400  # the log's length, echoed
    assert cfg["params"]["wall_prior_lo"] < wall < cfg["params"]["wall_prior_hi"]
    est = doc["metrics"]["nipf/rigid"]["wall_estimate"]["mean"]
    assert abs(est - wall) < 2e-4
    single = doc["traces"]["single"]["nipf/rigid"]
    assert single["wall_q05"][-1] <= est <= single["wall_q95"][-1]
    assert doc["scenario"]["map_truth"] == {"wall": None, "stiffness": None, "damping": None}
    # the echoed config runs the same estimate again through the library
    from csfilter.scenario import TrajectoryScenario, load_log

    again = run(RunConfig.from_dict(cfg), TrajectoryScenario(load_log(tmp_path / "log.csv"))).to_json()
    assert again["metrics"]["nipf/rigid"]["wall_estimate"] == doc["metrics"]["nipf/rigid"]["wall_estimate"]


def test_the_cli_prints_the_wall_motion_choice_and_a_prior_edge_warning(tmp_path: Path) -> None:
    """--wall-motion auto on a log: the lines under the table give each trial's log evidence for
    the static and the moving wall and the choice (the result's, which prefers the static wall on
    this static one); a uniform prior that ends 1 mm short of the wall is warned about."""
    _log_file(tmp_path / "log.csv")
    args = ["run", "--log", "log.csv", "--filters", "nipf", "--models", "rigid", "--out", "out.json"]
    prior = ["--wall-prior", "uniform", "--wall-prior-lo", "0.03", "--wall-prior-hi", "0.049"]
    proc = _run(*args, "--wall-motion", "auto", *prior, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    doc = json.loads((tmp_path / "out.json").read_text())
    m = doc["wall_motion"]["nipf/rigid"]
    line = next(x for x in proc.stdout.splitlines() if x.startswith("nipf/rigid: wall motion auto"))
    moving = [k for k, c in enumerate(m["candidates"]) if c["motion"] != "static"]
    best = m["candidates"][max(moving, key=lambda k: m["evidence_by_candidate"][k][0])]
    name = best["motion"] + (f" {best['walk_std']:g} m/√s" if "walk_std" in best else "")
    assert f"{m['evidence_static'][0]:.1f} vs {m['evidence_moving'][0]:.1f} ({name}) → {m['chosen'][0]}" in line
    assert f"moving chosen in {100 * m['moving_rate']:.0f} % of trials" in line
    assert "wall prior: uniform over [30, 49] mm" in proc.stdout
    warning = next(x for x in proc.stdout.splitlines() if x.startswith("warning: "))
    assert warning == f"warning: {doc['warnings'][0]}" and "prior's end" in warning
    bad = _run(*args, "--wall-motion", "sometimes", cwd=tmp_path)
    assert bad.returncode != 0 and "wall_motion" in bad.stderr and "static, random_walk, per_phase, auto" in bad.stderr


def test_a_log_with_a_wall_keeps_it_known(tmp_path: Path) -> None:
    _log_file(tmp_path / "log.csv")
    proc = _run(
        "run",
        "--log",
        "log.csv",
        "--wall",
        "0.05",
        "--filters",
        "nipf",
        "--models",
        "rigid",
        "--out",
        "out.json",
        cwd=tmp_path,
    )
    assert proc.returncode == 0, proc.stderr
    assert "estimated" not in proc.stderr
    doc = json.loads((tmp_path / "out.json").read_text())
    assert doc["config"]["wall"] == "known" and "wall_estimate" not in doc["metrics"]["nipf/rigid"]


# --------------------------------------------------------------------------- hostile input, as a new user
DEEP = '{"params": {"mass": ' + "[" * 700 + "]" * 700 + "}}"
HOSTILE_CONFIGS = [
    # (case, config file text, text the message must hold)
    ("unhashable preset", '{"preset": []}', "preset: got a list of 0 item(s); allowed: virtual, physical-like"),
    (
        "integer beyond float range",
        '{"seed": 1' + "0" * 400 + "}",
        "seed: got 10000000000000000000… (an integer of 401",
    ),
    ("deep nesting in params", DEEP, "params.mass: expected a number, got a list of 1 item(s)"),
    ("nesting too deep to read", "[" * 100_000 + "]" * 100_000, "nested too deeply to read"),
    ("lone surrogate key", '{"\\ud800": 1}', "unknown field; allowed: preset, params"),
    ("integer of 5001 digits", '{"seed": ' + "1" * 5001 + "}", "integer too long to read"),
    ("filters as a string", '{"filters": "nipf"}', "filters: expected a list of names, got the string 'nipf'"),
]


@pytest.mark.parametrize(("case", "text", "message"), HOSTILE_CONFIGS, ids=[c[0] for c in HOSTILE_CONFIGS])
def test_hostile_config_files_exit_2_with_a_message(
    case: str, text: str, message: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from csfilter.cli import main

    (tmp_path / "config.json").write_text(text)
    out = tmp_path / "out.json"
    assert main(["run", str(tmp_path / "config.json"), "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert message in err, err
    assert not out.exists()


def _long_run(tmp_path: Path) -> list[str]:
    """A config that computes for seconds (4e7 particle-steps) and would print progress lines."""
    (tmp_path / "long.json").write_text(
        json.dumps(
            {"filters": ["nipf"], "models": ["rigid"], "trials": 40, "params": {"steps": 5000, "particles": 200}}
        )
    )
    return ["run", str(tmp_path / "long.json")]


def test_paths_are_checked_before_the_run_exit_2_no_traceback(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from csfilter.cli import main

    (tmp_path / "folder").mkdir()
    (tmp_path / "log.csv").write_text("time,position,force\n0,0,1\n0.002,0,1\n")
    cases = [
        (["run", "--log", str(tmp_path / "missing.csv")], "--log: log file", "not found"),
        (["run", "--log", str(tmp_path / "folder")], "--log: log file", "is a folder"),
        (["run", str(tmp_path / "folder")], "config file", "is a folder"),
        (
            [*_long_run(tmp_path), "--out", str(tmp_path / "no" / "such" / "r.json")],
            "--out: the folder",
            "does not exist",
        ),
        ([*_long_run(tmp_path), "--out", str(tmp_path / "folder")], "--out:", "is a folder"),
        (
            [*_long_run(tmp_path), "--out", str(tmp_path / "r.json"), "--csv", str(tmp_path / "none" / "t.csv")],
            "--csv: the folder",
            "does not exist",
        ),
    ]
    for argv, where, what in cases:
        assert main(argv) == 2, argv  # in this process: an exception escaping main() would fail the test
        err = capsys.readouterr().err
        assert where in err and what in err and "progress" not in err, (argv, err)  # no run began
    assert not (tmp_path / "r.json").exists()


def test_a_log_run_with_trials_is_refused_like_rest(tmp_path: Path) -> None:
    (tmp_path / "log.csv").write_text("time,position,force\n0,0,1\n0.002,0,1\n0.004,0.0001,1\n")
    proc = _run("run", "--log", str(tmp_path / "log.csv"), "--trials", "3", "--out", str(tmp_path / "r.json"))
    assert proc.returncode == 2 and "trials: got 3; a log is one recording, so trials must be 1" in proc.stderr
    assert not (tmp_path / "r.json").exists()
    proc = _run("run", "--log", str(tmp_path / "log.csv"), "--filters", "nipf", "--out", str(tmp_path / "r.json"))
    assert proc.returncode == 0, proc.stderr
    doc = json.loads((tmp_path / "r.json").read_text())
    assert doc["config"]["trials"] == 1 and doc["scenario"]["trials"] == 1 and doc["scenario"]["steps"] == 2


def test_a_bare_cr_log_and_an_over_long_cell(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from csfilter.cli import main

    (tmp_path / "cr.csv").write_bytes(b"time,position,force\r0,0,1\r0.002,0,1\r0.004,0.0001,1\r")
    assert (
        main(
            [
                "run",
                "--log",
                str(tmp_path / "cr.csv"),
                "--filters",
                "nipf",
                "--quiet",
                "--out",
                str(tmp_path / "r.json"),
            ]
        )
        == 0
    )
    assert json.loads((tmp_path / "r.json").read_text())["scenario"]["steps"] == 2
    (tmp_path / "long.csv").write_text("time,position,force\n0,0,1\n0.002," + "9" * 200_000 + ",1\n")
    assert main(["run", "--log", str(tmp_path / "long.csv"), "--quiet", "--out", str(tmp_path / "x.json")]) == 2
    assert "line 3: a value is longer than 131072 characters" in capsys.readouterr().err
