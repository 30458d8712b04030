"""``config.json``, ``configs/*.json`` and ``results/*.json``: every run config and seed, and every
run's per-trial metrics.

Each config in ``configs/`` runs with ``csfilter run configs/<name>.json`` to the same per-trial
metrics, bit for bit; ``config.json`` gathers them with the bootstrap and the thresholds.
"""

from __future__ import annotations

import sys
from collections.abc import Callable, Mapping
from typing import Any

from ..._version import __version__
from ..claims import BOOTSTRAP_RESAMPLES, DERIVED, THRESHOLDS
from ..experiments import Experiment
from .model import Report, write_json

__all__ = ["result_doc", "slug", "thresholds_doc", "write_config"]


def thresholds_doc() -> dict[str, dict[str, Any]]:
    """Every threshold of the claims with its meaning."""
    return {k: {"value": v, "meaning": m} for k, (v, m) in THRESHOLDS.items()}


def slug(name: str) -> str:
    """A run's name as a file name."""
    return name.replace("-", "_").replace("=", "_").replace(".", "p")


def result_doc(e: Experiment) -> dict[str, Any]:
    """The result of one run without its traces, with the reproduction's derived per-trial metrics."""
    doc = e.result.to_json()
    doc.pop("traces", None)
    doc["derived_per_trial"] = {
        p: {k: v.tolist() for k, v in d.items() if k in DERIVED} for p, d in e.per_trial.items()
    }
    doc["onset_row"] = e.onset_row
    return doc


def _runs(report: Report, runs: Mapping[str, Experiment], file: Callable[[str], str]) -> dict[str, Any]:
    """Each run's config (echoed), written with its result as ``configs/`` and ``results/<file(name)>.json``."""
    docs = {}
    for name, e in runs.items():
        docs[name] = d = e.config.to_dict()
        write_json(report.out / "configs" / f"{file(name)}.json", d)
        write_json(report.out / "results" / f"{file(name)}.json", result_doc(e))
    return docs


def _sweeps(report: Report) -> dict[str, Any]:
    docs = {}
    for name, sw in report.sweeps.items():
        docs[name] = {
            "preset": sw.spec.preset,
            "param": sw.spec.param,
            "values": list(sw.spec.values),
            "configs": [c.to_dict() for c in sw.configs],
        }
        write_json(
            report.out / "results" / f"sweep_{name}.json",
            {"param": sw.spec.param, "values": list(sw.spec.values), "runs": [result_doc(r) for r in sw.runs]},
        )
    return docs


def _grid(report: Report) -> dict[str, Any]:
    g = report.grid
    write_json(
        report.out / "results" / f"grid_{g.spec.name}.json",
        {
            "x_param": g.spec.x_param,
            "x_values": list(g.x_values),
            "y_param": g.spec.y_param,
            "y_values": list(g.y_values),
            "runs": [[result_doc(r) for r in row] for row in g.runs],
        },
    )
    return {
        "preset": g.spec.preset,
        "x_param": g.spec.x_param,
        "x_also": list(g.spec.x_also),
        "x_values": list(g.x_values),
        "y_param": g.spec.y_param,
        "y_values": list(g.y_values),
        "windows": list(g.spec.windows),
        "configs": [[c.to_dict() for c in row] for row in g.configs],
    }


def write_config(report: Report) -> None:
    """``configs/``, ``results/`` and ``config.json``."""
    out = report.out
    (out / "configs").mkdir(exist_ok=True)
    (out / "results").mkdir(exist_ok=True)
    doc: dict[str, Any] = {
        "csfilter_version": __version__,
        "command": "csfilter reproduce",
        "argv": sys.argv[1:],
        "trials": report.trials,
        "seed": report.seed,
        "quick": report.quick,
        "bootstrap": {
            "resamples": BOOTSTRAP_RESAMPLES,
            "interval": "percentile 95 %",
            "seeding": "SeedSequence(seed, spawn_key=(claim number, check number)) for C claims, "
            "(claim number, check number, 101, kind index) for the other kinds (M: 1)",
        },
        "thresholds": thresholds_doc(),
        "experiments": _runs(report, report.experiments, slug),
    }
    doc["sweeps"] = _sweeps(report)
    doc["grid"] = _grid(report)
    doc["pjpf_gap"] = _runs(report, report.pjpf.get("experiments", {}), lambda preset: f"pjpf_gap_{slug(preset)}")
    doc["map_experiments"] = _runs(report, report.map_experiments, lambda name: name)
    write_json(out / "config.json", doc)
