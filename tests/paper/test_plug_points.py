"""The plug points keep the recipe's promise: a filter variant, a metric and a claim, each added by a
plug-in, run through ``csfilter reproduce --quick`` and the dashboard's schema without breaking them.

A child process imports a plug-in module written by this test (what a plug-in package does when it
is imported) that registers

- a filter variant (``toyplug``: NIPF's flags under another name, so it would run if it joined a run),
- a metric with a table column (``peak_confidence``: the highest contact confidence of a trial),
- a claim of the paper's kind (``C16``: NIPF/rigid's mean peak confidence in the virtual experiment
  is at least 0.9) that reads the plug-in's metric,

then runs the reduced reproduction of ``test_reproduce.py`` (8 trials, seed 0), ``csfilter run`` and
the dashboard's ``/api/schema`` answer and its live metrics table. The reproduction with the
plug-ins must be the pinned one plus the plug-in's claim: the paper's claims, figures and pins are
the paper's five filters' alone, and the new claim draws its own bootstrap stream.
"""

from __future__ import annotations

import hashlib
import json
import subprocess
import sys
import textwrap
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from test_reproduce import CLAIMS_DIGEST, TRIALS, _timeless

from csfilter import _streams
from csfilter.paper.claims import BOOTSTRAP_RESAMPLES

PLUGIN = '''
"""A plug-in: one filter variant, one metric, one claim."""
import numpy as np

from csfilter import metrics, variants
from csfilter.paper import claims

variants.register(
    variants.Variant("toyplug", "Toy", "NIPF's flags under another name (a plug-in's variant).", input_noise=True)
)


@metrics.register
class PeakConfidence(metrics.Metric):
    """The highest contact confidence a trial reached over the run."""

    name, unit, label = "peak_confidence", "", "highest contact confidence"
    needs = ("contact",)
    column = metrics.Column("run", "peak confidence")

    def __init__(self, run):
        super().__init__(run)
        self.peak = np.full(run.trials, -np.inf)

    def update(self, block):
        self.peak = np.maximum(self.peak, block.conf.max(axis=1))

    def result(self):
        return self.peak.copy()


claims.register(
    claims.Claim(
        "C16",
        "plug-in",
        "NIPF with the rigid model is sure of the contact at some point of every virtual trial.",
        "Virtual: NIPF/rigid's mean peak confidence over trials is at least 0.9.",
        ("peak_confidence",),
        ("nipf/rigid",),
        ("virtual",),
        (claims.Check("mean", "peak_confidence", "nipf/rigid", ">=", 0.9, exp="virtual"),),
    )
)
'''

DRIVER = """
import contextlib, io, json, sys
sys.path.insert(0, sys.argv[1])
import plugin  # registers the plug-ins, as importing a plug-in package does

from app.api.schema import schema_document
from app.live.store import LiveRun
from csfilter.cli import main
from csfilter.paper import claims
from csfilter.params import RunConfig

out = sys.argv[2]
report = {}
try:
    claims.register(claims.Claim("C16", "again", "s", "r", (), (), (), ()))
except ValueError as e:
    report["duplicate"] = str(e)
report["reproduce"] = main(["reproduce", "--quick", "--trials", sys.argv[3], "--seed", "0", "--no-png", "--quiet",
                            "--out", out])
text = io.StringIO()
with contextlib.redirect_stdout(text):
    report["run"] = main(["run", "--trials", "2", "--steps", "400", "--out", out + "/run.json"])
report["run_table"] = text.getvalue()
report["schema"] = schema_document()
live = LiveRun(RunConfig.from_dict({"filters": ["nipf", "toyplug"], "models": ["rigid"], "params": {"steps": 400}}))
live.compute(400)
report["live_table"] = live.metrics()["table"]
print(json.dumps(report))
"""


@pytest.fixture(scope="module")
def plugged(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    root = tmp_path_factory.mktemp("plug_points")
    (root / "plugin.py").write_text(textwrap.dedent(PLUGIN))
    out = root / "reproduction"
    proc = subprocess.run(
        [sys.executable, "-c", DRIVER, str(root), str(out), str(TRIALS)],
        capture_output=True,
        text=True,
        timeout=2400,  # the reproduction takes ~1 min on 2 idle cores; the bound holds at load 6
    )
    assert proc.returncode == 0, proc.stderr[-4000:]
    report: dict[str, Any] = json.loads(proc.stdout.strip().splitlines()[-1])
    report["out"] = out
    return report


def _claims(out: Path) -> dict[str, Any]:
    doc: dict[str, Any] = json.loads((out / "claims.json").read_text())
    return doc


def test_the_reproduction_with_the_plug_ins_is_the_pinned_one_plus_the_plug_in_claim(plugged: dict[str, Any]) -> None:
    assert plugged["reproduce"] == 0
    doc = _claims(plugged["out"])
    assert [c["id"] for c in doc["claims"]][-1] == "C16"
    doc["claims"] = [c for c in doc["claims"] if c["id"] != "C16"]
    doc = _timeless(doc)
    doc.pop("csfilter_version")
    assert hashlib.sha256(json.dumps(doc, sort_keys=True).encode()).hexdigest()[:16] == CLAIMS_DIGEST


def test_a_variant_joins_no_paper_run_figure_or_table(plugged: dict[str, Any]) -> None:
    out = plugged["out"]
    # the paper's five only: no config, result, figure or page of the reproduction names the variant
    assert [p.name for p in out.rglob("*") if p.is_file() and "toyplug" in p.read_text(errors="replace")] == []
    for cfg in (out / "configs").glob("*.json"):
        assert set(json.loads(cfg.read_text())["filters"]) <= {"sir", "nipf", "nspf", "pjpf", "fspf"}
    # … nor a run that names no filters; but every run config may name it, and the dashboard offers it
    run = json.loads((out / "run.json").read_text())
    assert "toyplug/rigid" not in run["metrics"]
    toy = next(f for f in plugged["schema"]["filters"] if f["name"] == "toyplug")
    assert toy["label"] == "Toy" and toy["color"].startswith("#") and toy["marker"]
    assert set(plugged["live_table"]) == {"nipf/rigid", "toyplug/rigid", "kalman"}


def test_a_metric_reaches_the_json_the_cli_table_the_schema_and_the_dashboard_table(plugged: dict[str, Any]) -> None:
    out = plugged["out"]
    # the run's JSON: every filter of every experiment, per trial
    virtual = json.loads((out / "results" / "virtual.json").read_text())
    peaks = virtual["per_trial"]["nipf/rigid"]["peak_confidence"]
    assert len(peaks) == TRIALS and all(0.0 <= p <= 1.0 for p in peaks)
    assert all("peak_confidence" in m for pair, m in virtual["per_trial"].items() if pair != "kalman")
    assert "peak_confidence" not in virtual["per_trial"]["kalman"]  # the Kalman filter has no confidence
    run = json.loads((out / "run.json").read_text())
    assert run["metrics"]["nipf/rigid"]["peak_confidence"]["mean"] is not None
    # the CLI's table: its heading and each filter's mean
    table = plugged["run_table"]
    assert "peak" in table and "confidence" in table
    row = next(line for line in table.splitlines() if line.startswith("nipf/rigid"))
    assert f"{run['metrics']['nipf/rigid']['peak_confidence']['mean']:.3f}" in row.split()
    # the REST schema: unit, label, description (the docstring), needs and column
    m = plugged["schema"]["metrics"]["peak_confidence"]
    assert m["label"] == "highest contact confidence" and m["needs"] == ["contact"]
    assert m["description"] == "The highest contact confidence a trial reached over the run."
    assert m["column"]["table"] == "run" and m["column"]["heading"] == "peak confidence"
    # the dashboard's table: the live session sends its summary for every pair with a confidence
    live = plugged["live_table"]
    assert live["nipf/rigid"]["peak_confidence"]["n"] == 1 and "peak_confidence" not in live["kalman"]


def test_a_claim_draws_its_own_stream_and_a_duplicate_id_is_refused(plugged: dict[str, Any]) -> None:
    assert "claim id 'C16' is declared twice" in plugged["duplicate"]
    out = plugged["out"]
    c16 = next(c for c in _claims(out)["claims"] if c["id"] == "C16")
    check = c16["checks"][0]
    # the interval, recomputed from the written per-trial values on the claim's own stream
    v = np.array(
        json.loads((out / "results" / "virtual.json").read_text())["per_trial"]["nipf/rigid"]["peak_confidence"]
    )
    rng = _streams.claim_rng(0, "C16", 0)
    boot = v[rng.integers(0, v.size, (BOOTSTRAP_RESAMPLES, v.size))].mean(axis=1)
    lo, hi = np.quantile(boot, [0.025, 0.975])
    assert check["value"] == pytest.approx(float(v.mean()), rel=1e-15)
    assert check["ci95"] == pytest.approx([float(lo), float(hi)], rel=1e-15)
    assert c16["verdict"] == ("holds" if lo >= 0.9 else "holds (marginal)" if v.mean() >= 0.9 else "does not hold")
    assert _streams.claim_key("C16", 0) == (16, 0)
