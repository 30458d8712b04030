"""``claims.json``: every claim judged, with its checks, values, intervals and verdict; the
regions over the grid, the sweeps, the findings, the event metrics, the mapping experiments.

The field list (:data:`FIELDS`) is written into the file itself, so a reader needs nothing else.
"""

from __future__ import annotations

from typing import Any

from ..._version import __version__
from ..claims import B
from ..experiments import MAP_PRIOR_OFFSET, MAP_PRIOR_STD, MAP_SPECS
from ..verdicts import grid_default
from .config_json import thresholds_doc
from .model import Report, write_json
from .tables import event_table, grid_table, map_summary, sweep_table

__all__ = ["FIELDS", "claims_document", "write_claims"]

FIELDS: dict[str, str] = {
    "claims[].id": "claim id",
    "claims[].figure": "the paper's figure or section",
    "claims[].statement": "the paper's statement (quoted or paraphrased)",
    "claims[].reading": "how it is read as a checkable statement",
    "claims[].metrics": "metrics used: name → unit, label",
    "claims[].checks": "each exact check: description, kind, metric, a, b, experiment(s), op, threshold, "
    "value, ci95 (bootstrap over trials), n, passed, robust",
    "claims[].values": "experiment → filter/model → metric → {mean, std, p10, p50, p90, n} over trials (SI units)",
    "claims[].holds": "every check passed",
    "claims[].marginal": "holds but some interval crosses its threshold",
    "claims[].verdict": "holds | holds (marginal) | does not hold",
    "claims[].region": "the claim over the grid (physical-experiment claims): verdict_at_default, fraction "
    "of the cells where it holds, cells, cells_holding, fraction_per_window",
    "regions.claims[]": "claim, window (s; null: each cell's own event window), verdicts[y][x], fraction",
    "bouncing.verdicts": "claim id → verdict with the bouncing truth in place of the physical-like one",
    "findings[]": "measured statements that are not claims of the paper",
    "pjpf_distance": "PJPF/compliant with both readings of its distance: preset → reading → metric → summary",
    "truth": "preset → what its simulated truth does (onset s, impact speed m/s, contact fraction after the "
    "onset, max gap after the onset m, settled and peak contact force N)",
    "event_metrics": "experiment → filter/model → event metric → summary over trials",
    "sweeps[].holds": "claim id → holds at each swept value",
}
"""What each field of ``claims.json`` holds (written into it as ``fields``)."""


def _sweeps(report: Report) -> list[dict[str, Any]]:
    return [
        {
            "name": n,
            "preset": s.spec.preset,
            "param": s.spec.param,
            "label": s.spec.label,
            "values": list(s.spec.values),
            "why": s.spec.why,
            "holds": report.sweep_claims[n],
            "metrics": sweep_table(s),
        }
        for n, s in report.sweeps.items()
    ]


def _regions(report: Report) -> dict[str, Any]:
    g = report.grid
    return {
        "grid": {
            "name": g.spec.name,
            "preset": g.spec.preset,
            "x_param": g.spec.x_param,
            "x_also": list(g.spec.x_also),
            "x_values": list(g.x_values),
            "y_param": g.spec.y_param,
            "y_values": list(g.y_values),
            "default": list(grid_default(g.spec)),
            "layout": "verdicts[y][x]",
            "figure": f"regions_{g.spec.name}.html",
        },
        "claims": [
            {"claim": r.claim, "window": r.window, "verdicts": r.verdicts, "fraction": r.fraction}
            for r in report.regions
        ],
        "summary": {cid: report.region_summary(cid) for cid in g.spec.claims},
    }


def _grid(report: Report) -> dict[str, Any]:
    g = report.grid
    return {
        "name": g.spec.name,
        "preset": g.spec.preset,
        "x_param": g.spec.x_param,
        "x_values": list(g.x_values),
        "y_param": g.spec.y_param,
        "y_values": list(g.y_values),
        "why": g.spec.why,
        "layout": "metric → filter/model → [y][x] summary",
        "metrics": {m: grid_table(g, m) for m in ("rmse_pos_pre", "acceptable", "false_alarm", "post_confidence")},
    }


def claims_document(report: Report) -> dict[str, Any]:
    """The whole of ``claims.json``."""
    return {
        "csfilter_version": __version__,
        "trials": report.trials,
        "seed": report.seed,
        "quick": report.quick,
        "wall_time_s": report.wall_time_s,
        "engine_time_s": report.engine_time_s,
        "particle_steps": report.particle_steps,
        "fields": FIELDS,
        "thresholds": thresholds_doc(),
        "claims": report.claims,
        "sweeps": _sweeps(report),
        "regions": _regions(report),
        "bouncing": {"preset": B, "verdicts": report.bouncing_claims},
        "findings": report.findings,
        "pjpf_distance": {k: v for k, v in report.pjpf.items() if k != "experiments"},
        "truth": report.truths,
        "event_metrics": {name: event_table(e) for name, e in report.experiments.items()},
        "grid": _grid(report),
        "figures": report.figures,
        "png_note": report.png_note,
        "map_claims": report.map_claims,
        "map_summary": {
            "rows": report.map_rows,
            "sentences": map_summary(report.map_rows),
            "prior": {"offset_m": MAP_PRIOR_OFFSET, "std_m": MAP_PRIOR_STD},
            "experiments": {s.name: {"label": s.label, "why": s.why} for s in MAP_SPECS},
        },
    }


def write_claims(report: Report) -> None:
    """``claims.json``."""
    write_json(report.out / "claims.json", claims_document(report))
