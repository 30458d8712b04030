"""The tables several writers of the reproduction show: per-filter summaries over a sweep, the grid,
the events and the mapping experiments, and the claim's region as text.

Each is computed from the finished :class:`~csfilter.paper.report.model.Report` (or its runs) and
nothing else, so ``claims.json``, ``claims.md`` and ``index.html`` say the same numbers.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from ...metrics import summarize
from ...params import MODEL_NAMES
from ..claims import ALL_PAIRS
from ..experiments import MAP_SPECS, Experiment, Grid, Sweep
from ..verdicts import map_verdict

__all__ = [
    "EVENT_TABLE",
    "event_table",
    "grid_table",
    "map_summary",
    "map_table_rows",
    "region_text",
    "sweep_table",
]

Summary = dict[str, float | int | None]


def grid_table(grid: Grid, metric: str) -> dict[str, list[list[Summary]]]:
    """pair → [y][x] summaries of ``metric``."""
    pairs = [f"{f}/{m}" for f in grid.spec.filters for m in MODEL_NAMES]
    return {p: [[summarize(r.per_trial[p][metric]) for r in row] for row in grid.runs] for p in pairs}


def sweep_table(sw: Sweep) -> dict[str, dict[str, list[Summary]]]:
    """metric → pair → one summary per swept value, for the sweep's panels' metrics."""
    table: dict[str, dict[str, list[Summary]]] = {}
    for metric, _, _ in sw.spec.metrics:
        table[metric] = {p: [summarize(r.per_trial[p][metric]) for r in sw.runs] for p in ALL_PAIRS}
    return table


EVENT_TABLE = (
    "touch_recall",
    "touch_precision",
    "touch_delay_median",
    "lift_events",
    "lift_recall",
    "lift_precision",
    "lift_delay_median",
    "false_touch_rate",
    "false_lift_rate",
    "state_accuracy",
    "post_confidence",
    "off_confidence",
    "false_alarm",
    "false_alarm_any",
)


def event_table(e: Experiment) -> dict[str, dict[str, Summary]]:
    """filter/model → event metric → summary over trials."""
    return {pair: {m: summarize(d[m]) for m in EVENT_TABLE} for pair, d in e.per_trial.items() if pair != "kalman"}


def map_table_rows(maps: Mapping[str, Experiment]) -> list[dict[str, Any]]:
    """One row per mapping experiment and filter/model: the summary and the verdict."""
    labels = {s.name: s.label for s in MAP_SPECS}
    rows = []
    for name, e in maps.items():
        for pair, d in e.per_trial.items():
            conv = d["wall_converge_time"]
            rows.append(
                {
                    "experiment": name,
                    "label": labels[name],
                    "pair": pair,
                    "particles": e.config.params.particles,
                    "wall_error": float(np.nanmean(d["wall_error"])),
                    "wall_std": float(np.nanmean(d["wall_std"])),
                    "wall_cover50": float(np.nanmean(d["wall_cover50"])),
                    "wall_cover90": float(np.nanmean(d["wall_cover90"])),
                    "wall_converged": float(np.nanmean(d["wall_converged"])),
                    "wall_converge_time_median": float(np.nanmedian(conv)) if np.isfinite(conv).any() else None,
                    "final_unique": float(np.mean(d["final_unique"])),
                    "stiffness_cover90": float(np.nanmean(d["stiffness_cover90"]))
                    if "stiffness_cover90" in d
                    else None,
                    "verdict": map_verdict(d),
                }
            )
    return rows


def map_summary(rows: list[dict[str, Any]]) -> list[str]:
    """Sentences: which filters map well, per mapping experiment."""
    out = []
    for spec in MAP_SPECS:
        sub = [r for r in rows if r["experiment"] == spec.name]
        if not sub:
            continue
        by: dict[str, list[str]] = {}
        for r in sub:
            by.setdefault(r["verdict"], []).append(r["pair"])
        parts = [f"{v}: {', '.join(by[v])}" for v in ("maps well", "accurate, overconfident", "wrong wall") if v in by]
        out.append(f"{spec.label} — " + "; ".join(parts))
    return out


def region_text(c: Mapping[str, Any]) -> str:
    """A claim's region: the cells of the grid where it holds (and per event window)."""
    r = c.get("region")
    if not r:
        return "–"
    text = f"{r['cells_holding']}/{r['cells']} ({100 * r['fraction']:.0f} %)"
    if r["fraction_per_window"]:
        text += "; by window: " + ", ".join(f"±{w} {100 * f:.0f} %" for w, f in r["fraction_per_window"].items())
    return text
