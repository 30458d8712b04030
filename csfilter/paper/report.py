"""The reproduction's folder: figures, ``claims.json``, ``config.json``, ``claims.md``, ``index.html``.

- ``fig3_…`` – ``fig8_…``: the analogues of the paper's figures (Plotly HTML, offline; PNG where
  kaleido can drive a local Chromium), ``sweep_…``, ``grid_…``, ``regions_…`` (where each claim
  holds, the default point ringed) and the mapping figures;
- ``claims.md`` / ``claims.json``: every claim as a checkable statement with its metric, the
  exact check and threshold, the measured values per filter (mean, p10, p90 over trials), a
  bootstrap 95 % interval, the verdict at the default and the fraction of the grid where it
  holds; measured findings that are not claims; the event metrics per filter; PJPF's two
  distance readings;
- ``config.json`` and ``configs/*.json``: the exact run configs and seeds (each runnable with
  ``csfilter run configs/<name>.json``), ``results/*.json`` the per-trial metrics;
- ``index.html``: one page linking every figure and showing the claims table.

The writers take a finished :class:`Report` and compute nothing of the science themselves.
"""

from __future__ import annotations

import html
import json
import math
import sys
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .._version import __version__
from ..metrics import summarize
from ..params import FILTER_NAMES, MODEL_NAMES, Params
from ..style import COLORS, LABELS
from . import yardstick
from .claims import ALL_PAIRS, BOOTSTRAP_RESAMPLES, DERIVED, THRESHOLDS, B, P, V, _fmt, _metric_label, _thr
from .experiments import MAP_PRIOR_OFFSET, MAP_PRIOR_STD, MAP_SPECS, SWEEPS, Experiment, Grid, Sweep, experiment_config
from .verdicts import Region, _region_at_default, grid_default, map_verdict

__all__ = [
    "EVENT_TABLE",
    "Report",
    "map_summary",
    "map_table_rows",
    "write_data",
    "write_figures",
    "write_index",
    "write_markdown",
]


def _grid_table(grid: Grid, metric: str) -> dict[str, list[list[dict[str, float | int | None]]]]:
    """pair → [y][x] summaries of ``metric``."""
    pairs = [f"{f}/{m}" for f in grid.spec.filters for m in MODEL_NAMES]
    return {p: [[summarize(r.per_trial[p][metric]) for r in row] for row in grid.runs] for p in pairs}


@dataclass
class Report:
    """Everything the writers need: the runs, the judged claims, the findings, the timings."""

    out: Path
    trials: int
    seed: int
    quick: bool
    experiments: dict[str, Experiment]
    sweeps: dict[str, Sweep]
    grid: Grid
    claims: list[dict[str, Any]]
    sweep_claims: dict[str, dict[str, list[bool]]]
    figures: list[dict[str, Any]]
    png_note: str | None
    wall_time_s: float
    engine_time_s: float
    particle_steps: float
    files: list[str] = field(default_factory=list)
    map_experiments: dict[str, Experiment] = field(default_factory=dict)
    map_claims: list[dict[str, Any]] = field(default_factory=list)
    map_rows: list[dict[str, Any]] = field(default_factory=list)
    regions: list[Region] = field(default_factory=list)
    bouncing_claims: dict[str, str] = field(default_factory=dict)
    findings: list[dict[str, Any]] = field(default_factory=list)
    pjpf: dict[str, Any] = field(default_factory=dict)
    truths: dict[str, dict[str, float | None]] = field(default_factory=dict)
    yardstick: dict[str, Any] = field(default_factory=dict)  # filters against baselines (paper.yardstick)

    def region_summary(self, cid: str) -> dict[str, Any] | None:
        """verdict at the default point, fraction of the grid where the claim holds (and per window)."""
        if cid not in self.grid.spec.claims:
            return None
        main, at_default = _region_at_default(self.regions, self.grid, cid)
        per_window = {f"{1e3 * r.window:g} ms": r.fraction for r in self.regions if r.claim == cid and r.window}
        n = sum(len(row) for row in main.verdicts)
        return {
            "verdict_at_default": at_default,
            "fraction": main.fraction,
            "cells": n,
            "cells_holding": round(main.fraction * n),
            "fraction_per_window": per_window,
        }


_FIGS = (
    ("fig3_tracking_virtual", "Fig. 3", "Tracking, virtual experiment (zero-mean F/T noise, rigid wall)", V, None),
    (
        "fig4_tracking_physical_like",
        "Fig. 4",
        "Tracking, physical-like experiment (biased F/T sensor, simulated)",
        P,
        None,
    ),
    ("fig5_confidence_virtual_rigid", "Fig. 5", "Contact confidence, virtual experiment, rigid model", V, "rigid"),
    (
        "fig6_confidence_virtual_compliant",
        "Fig. 6",
        "Contact confidence, virtual experiment, compliant model",
        V,
        "compliant",
    ),
    (
        "fig7_confidence_physical_like_rigid",
        "Fig. 7",
        "Contact confidence, physical-like experiment, rigid model",
        P,
        "rigid",
    ),
    (
        "fig8_confidence_physical_like_compliant",
        "Fig. 8",
        "Contact confidence, physical-like experiment, compliant model",
        P,
        "compliant",
    ),
    (
        "fig7b_confidence_bouncing_rigid",
        "Fig. 7 (bouncing truth)",
        "Contact confidence, physical-like with the bouncing truth (force ramp, no speed limit), rigid model",
        B,
        "rigid",
    ),
    (
        "fig8b_confidence_bouncing_compliant",
        "Fig. 8 (bouncing truth)",
        "Contact confidence, physical-like with the bouncing truth (force ramp, no speed limit), compliant model",
        B,
        "compliant",
    ),
)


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


def _sweep_table(sw: Sweep) -> dict[str, dict[str, list[dict[str, float | int | None]]]]:
    table: dict[str, dict[str, list[dict[str, float | int | None]]]] = {}
    for metric, _, _ in sw.spec.metrics:
        table[metric] = {p: [summarize(r.per_trial[p][metric]) for r in sw.runs] for p in ALL_PAIRS}
    return table


def write_figures(report: Report, png: bool) -> None:
    from ..plotting import grid_figure, write_figure
    from . import figures as F

    figs: list[Any] = []
    paths: list[Path] = []
    for stem, paper_fig, title, exp, model in _FIGS:
        res = report.experiments[exp].result
        fig = F.tracking_figure(res, title) if model is None else F.confidence_figure(res, model, title)
        figs.append(fig)
        paths.append(report.out / f"{stem}.png")
        write_figure(fig, report.out / f"{stem}.html")
        report.figures.append(
            {
                "file": f"{stem}.html",
                "png": None,
                "paper_figure": paper_fig,
                "title": title,
                "experiment": exp,
                "model": model,
            }
        )
    for spec in SWEEPS:
        sw = report.sweeps[spec.name]
        base = experiment_config(spec.preset, 1, 0).params
        default = float(getattr(base, spec.param))
        title = f"Sweep of {spec.label}, {spec.preset} experiment"
        fig = F.sweep_figure(
            spec.label,
            spec.values,
            _sweep_table(sw),
            spec.metrics,
            title,
            f"{report.trials} trials per value, seed {report.seed}; mean with 10–90 % bars; "
            f"dotted line: the preset's default ({default:g})",
            log_x=spec.log_x,
            default=default,
            labels={m: _metric_label(m) for m, _, _ in spec.metrics},
        )
        stem = f"sweep_{spec.name}"
        figs.append(fig)
        paths.append(report.out / f"{stem}.png")
        write_figure(fig, report.out / f"{stem}.html")
        report.figures.append(
            {
                "file": f"{stem}.html",
                "png": None,
                "paper_figure": "sweep",
                "title": title,
                "experiment": spec.preset,
                "model": None,
            }
        )
    g = report.grid
    panels = []
    sigma_o = float(g.configs[0][0].params.obs_noise)
    for f in g.spec.filters:
        pair = f"{f}/rigid"
        rmse = _grid_table(g, "rmse_pos_pre")[pair]
        acc = _grid_table(g, "acceptable")[pair]
        z_rmse = np.array([[np.nan if s["mean"] is None else float(s["mean"]) / sigma_o for s in row] for row in rmse])
        z_acc = np.array([[np.nan if s["mean"] is None else float(s["mean"]) for s in row] for row in acc])
        panels.append(
            (f"{LABELS[f]} (rigid): pre-contact RMSE / σ_o (≤ 1: tracks)", z_rmse, ".2g", "RdYlGn_r", 0.0, 4.0)
        )
        panels.append((f"{LABELS[f]} (rigid): fraction of trials acceptable", z_acc, ".2f", "RdYlGn", 0.0, 1.0))
    stem = f"grid_{g.spec.name}"
    fig = grid_figure(
        g.spec.x_label,
        g.x_values,
        g.spec.y_label,
        g.y_values,
        panels,
        "NIPF and FSPF under a biased F/T sensor: input noise σ_ε against the bias (physical-like)",
        f"{report.trials} trials per cell, seed {report.seed}; rigid model shown (compliant in "
        "claims.md); RMSE colour scale clipped at 4 σ_o",
    )
    figs.append(fig)
    paths.append(report.out / f"{stem}.png")
    write_figure(fig, report.out / f"{stem}.html")
    report.figures.append(
        {
            "file": f"{stem}.html",
            "png": None,
            "paper_figure": "grid",
            "title": "NIPF and FSPF: σ_ε against the F/T bias",
            "experiment": g.spec.preset,
            "model": "rigid",
        }
    )
    x0, y0 = grid_default(g.spec)
    region_panels = []
    for r in report.regions:
        n = sum(len(row) for row in r.verdicts)
        k = sum(h for row in r.holds for h in row)
        win = "" if r.window is None else f", window ±{1e3 * r.window:g} ms"
        region_panels.append((f"{r.claim}{win}: holds in {k}/{n}", r.verdicts))
    stem = f"regions_{g.spec.name}"
    fig = F.region_figure(
        g.spec.x_label,
        g.x_values,
        g.spec.y_label,
        g.y_values,
        region_panels,
        (x0, y0),
        "Where each physical-experiment claim holds: F/T error model σ_ε × F/T bias (physical-like)",
        f"{report.trials} trials per cell, seed {report.seed}; green holds, yellow holds but a 95 % "
        f"interval crosses a threshold, red fails; ring: the preset's default (σ_ε = {x0:g} N, "
        f"bias = {y0:g} N)",
    )
    figs.append(fig)
    paths.append(report.out / f"{stem}.png")
    write_figure(fig, report.out / f"{stem}.html")
    report.figures.append(
        {
            "file": f"{stem}.html",
            "png": None,
            "paper_figure": "regions",
            "title": "Claims as regions: σ_ε × F/T bias (and the event window)",
            "experiment": g.spec.preset,
            "model": None,
        }
    )
    for mspec in MAP_SPECS:
        e = report.map_experiments.get(mspec.name)
        if e is None:
            continue
        for stem, fig, kind in (
            (f"fig_{mspec.name}", F.map_figure(e.result, f"Wall posterior over time: {mspec.label}"), "posterior"),
            (
                f"fig_{mspec.name}_error",
                F.map_error_figure(e.result, f"Map error against its interval: {mspec.label}"),
                "error",
            ),
        ):
            figs.append(fig)
            paths.append(report.out / f"{stem}.png")
            write_figure(fig, report.out / f"{stem}.html")
            report.figures.append(
                {
                    "file": f"{stem}.html",
                    "png": None,
                    "paper_figure": "map",
                    "title": f"{'Wall posterior' if kind == 'posterior' else 'Map error'}: {mspec.label}",
                    "experiment": mspec.name,
                    "model": None,
                }
            )
    if report.map_rows:
        labels = {s.name: s.label for s in MAP_SPECS}
        rows = [
            (labels[r["experiment"]], r["pair"], r["wall_cover50"], r["wall_cover90"], r["wall_error"])
            for r in report.map_rows
        ]
        fig = F.map_summary_figure(
            rows,
            "Coverage of the wall's 50 % and 90 % intervals at the end",
            f"{report.trials} trials per experiment, seed {report.seed}; dashed: the "
            "nominal 0.5 and 0.9; hover for the mean error",
        )
        figs.append(fig)
        paths.append(report.out / "fig_map_coverage.png")
        write_figure(fig, report.out / "fig_map_coverage.html")
        report.figures.append(
            {
                "file": "fig_map_coverage.html",
                "png": None,
                "paper_figure": "map",
                "title": "Coverage of the wall's intervals, every mapping experiment",
                "experiment": None,
                "model": None,
            }
        )
    if png:
        note = F.write_pngs(figs, paths)
        report.png_note = note
        if note is None:
            for entry, pth in zip(report.figures, paths, strict=True):
                if pth.exists():
                    entry["png"] = pth.name
    else:
        report.png_note = "PNGs not requested (--no-png)"


def _json_default(o: Any) -> Any:
    if isinstance(o, np.generic):
        return o.item()
    raise TypeError(type(o).__name__)


def _clean(o: Any) -> Any:
    if isinstance(o, float):
        return o if math.isfinite(o) else None
    if isinstance(o, dict):
        return {k: _clean(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_clean(v) for v in o]
    return o


def _write_json(path: Path, doc: Any) -> None:
    path.write_text(json.dumps(_clean(doc), indent=1, allow_nan=False, default=_json_default, ensure_ascii=False))


def write_data(report: Report) -> None:
    out = report.out
    (out / "configs").mkdir(exist_ok=True)
    (out / "results").mkdir(exist_ok=True)
    cfg_doc: dict[str, Any] = {
        "csfilter_version": __version__,
        "command": "csfilter reproduce",
        "argv": sys.argv[1:],
        "trials": report.trials,
        "seed": report.seed,
        "quick": report.quick,
        "bootstrap": {
            "resamples": BOOTSTRAP_RESAMPLES,
            "interval": "percentile 95 %",
            "seeding": "SeedSequence(seed, spawn_key=(claim number, check number))",
        },
        "thresholds": {k: {"value": v, "meaning": m} for k, (v, m) in THRESHOLDS.items()},
        "experiments": {},
        "sweeps": {},
    }
    for name, e in report.experiments.items():
        d = e.config.to_dict()
        cfg_doc["experiments"][name] = d
        _write_json(out / "configs" / f"{_slug(name)}.json", d)
        _write_json(out / "results" / f"{_slug(name)}.json", _result_doc(e))
    for name, sw in report.sweeps.items():
        cfg_doc["sweeps"][name] = {
            "preset": sw.spec.preset,
            "param": sw.spec.param,
            "values": list(sw.spec.values),
            "configs": [c.to_dict() for c in sw.configs],
        }
        _write_json(
            out / "results" / f"sweep_{name}.json",
            {"param": sw.spec.param, "values": list(sw.spec.values), "runs": [_result_doc(r) for r in sw.runs]},
        )
    g = report.grid
    cfg_doc["grid"] = {
        "preset": g.spec.preset,
        "x_param": g.spec.x_param,
        "x_also": list(g.spec.x_also),
        "x_values": list(g.x_values),
        "y_param": g.spec.y_param,
        "y_values": list(g.y_values),
        "windows": list(g.spec.windows),
        "configs": [[c.to_dict() for c in row] for row in g.configs],
    }
    _write_json(
        out / "results" / f"grid_{g.spec.name}.json",
        {
            "x_param": g.spec.x_param,
            "x_values": list(g.x_values),
            "y_param": g.spec.y_param,
            "y_values": list(g.y_values),
            "runs": [[_result_doc(r) for r in row] for row in g.runs],
        },
    )
    cfg_doc["pjpf_gap"] = {}
    for preset, e in report.pjpf.get("experiments", {}).items():
        d = e.config.to_dict()
        cfg_doc["pjpf_gap"][preset] = d
        _write_json(out / "configs" / f"pjpf_gap_{_slug(preset)}.json", d)
        _write_json(out / "results" / f"pjpf_gap_{_slug(preset)}.json", _result_doc(e))
    cfg_doc["map_experiments"] = {}
    for name, e in report.map_experiments.items():
        d = e.config.to_dict()
        cfg_doc["map_experiments"][name] = d
        _write_json(out / "configs" / f"{name}.json", d)
        _write_json(out / "results" / f"{name}.json", _result_doc(e))
    if report.yardstick.get("configs"):
        cfg_doc["yardstick"] = report.yardstick["configs"]
    _write_json(out / "config.json", cfg_doc)
    claims_doc = {
        "csfilter_version": __version__,
        "trials": report.trials,
        "seed": report.seed,
        "quick": report.quick,
        "wall_time_s": report.wall_time_s,
        "engine_time_s": report.engine_time_s,
        "particle_steps": report.particle_steps,
        "fields": {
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
        },
        "thresholds": cfg_doc["thresholds"],
        "claims": report.claims,
        "sweeps": [
            {
                "name": n,
                "preset": s.spec.preset,
                "param": s.spec.param,
                "label": s.spec.label,
                "values": list(s.spec.values),
                "why": s.spec.why,
                "holds": report.sweep_claims[n],
                "metrics": _sweep_table(s),
            }
            for n, s in report.sweeps.items()
        ],
        "regions": {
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
        },
        "bouncing": {"preset": B, "verdicts": report.bouncing_claims},
        "findings": report.findings,
        "pjpf_distance": {k: v for k, v in report.pjpf.items() if k != "experiments"},
        "truth": report.truths,
        "event_metrics": {name: _event_table(e) for name, e in report.experiments.items()},
        "grid": {
            "name": g.spec.name,
            "preset": g.spec.preset,
            "x_param": g.spec.x_param,
            "x_values": list(g.x_values),
            "y_param": g.spec.y_param,
            "y_values": list(g.y_values),
            "why": g.spec.why,
            "layout": "metric → filter/model → [y][x] summary",
            "metrics": {m: _grid_table(g, m) for m in ("rmse_pos_pre", "acceptable", "false_alarm", "post_confidence")},
        },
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
    if report.yardstick:
        claims_doc["yardstick"] = report.yardstick
    _write_json(out / "claims.json", claims_doc)
    report.files = sorted(str(p.relative_to(out)) for p in out.rglob("*") if p.is_file())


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


def _event_table(e: Experiment) -> dict[str, dict[str, dict[str, float | int | None]]]:
    """filter/model → event metric → summary over trials."""
    return {pair: {m: summarize(d[m]) for m in EVENT_TABLE} for pair, d in e.per_trial.items() if pair != "kalman"}


def _slug(name: str) -> str:
    return name.replace("-", "_").replace("=", "_").replace(".", "p")


def _result_doc(e: Experiment) -> dict[str, Any]:
    doc = e.result.to_json()
    doc.pop("traces", None)
    doc["derived_per_trial"] = {
        p: {k: v.tolist() for k, v in d.items() if k in DERIVED} for p, d in e.per_trial.items()
    }
    doc["onset_row"] = e.onset_row
    return doc


def _claims_rows(report: Report) -> list[tuple[str, str, str, str, str]]:
    rows = []
    for c in report.claims:
        rows.append(
            (
                c["id"],
                c["figure"],
                c["reading"],
                c["verdict"],
                "; ".join(c["failed_checks"][:3])
                + (f"; … {len(c['failed_checks']) - 3} more" if len(c["failed_checks"]) > 3 else ""),
            )
        )
    return rows


def _check_line(ch: dict[str, Any]) -> str:
    v = _fmt_check(ch["value"], ch)
    ci = "–" if ch["ci95"] is None else f"[{_fmt_check(ch['ci95'][0], ch)}, {_fmt_check(ch['ci95'][1], ch)}]"
    mark = "✔" if ch["passed"] else "✘"
    rob = "" if not ch["passed"] else (" robust" if ch["robust"] else " marginal")
    return f"| {mark}{rob} | {ch['description']} | {v} | {ci} | {ch['n']} |"


def _fmt_check(x: float | None, ch: dict[str, Any]) -> str:
    if x is None:
        return "–"
    return _fmt(x, ch["metric"]) if ch["kind"] in ("mean", "diff") else f"{x:.3g}"


def _region_text(c: dict[str, Any]) -> str:
    r = c.get("region")
    if not r:
        return "–"
    text = f"{r['cells_holding']}/{r['cells']} ({100 * r['fraction']:.0f} %)"
    if r["fraction_per_window"]:
        text += "; by window: " + ", ".join(f"±{w} {100 * f:.0f} %" for w, f in r["fraction_per_window"].items())
    return text


def _truth_lines(report: Report) -> list[str]:
    lines = [
        "## The simulated truths",
        "",
        "Measured from each preset's simulated truth (the same for every trial):",
        "",
        "| preset | onset | impact speed | in contact after the onset | farthest off the wall after the onset "
        "| contact force (settled) | peak contact force | touch-downs / lift-offs |",
        "| --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for name, t in report.truths.items():
        if t["onset_s"] is None:
            lines.append(f"| {name} | no contact | – | – | – | – | – | – |")
            continue
        lines.append(
            f"| {name} | {t['onset_s']:.3f} s | {t['impact_speed']:.3g} m/s | "
            f"{100 * float(t['contact_fraction_after_onset'] or 0):.0f} % | "
            f"{1e3 * float(t['max_gap_after_onset'] or 0):.2f} mm | {t['contact_force']:.2f} N | "
            f"{t['peak_force']:.0f} N | {t['touch_downs']:g} / {t['lift_offs']:g} |"
        )
    lines += ["", "Preset descriptions (also in `csfilter schema`):", ""]
    from ..params import PRESET_DESCRIPTIONS

    lines += [f"- `{k}`: {PRESET_DESCRIPTIONS[k]}" for k in report.truths]
    return [*lines, ""]


def _event_lines(report: Report) -> list[str]:
    lines = [
        "## Event metrics at the defaults",
        "",
        f"Every true touch-down and lift-off matched to a threshold crossing of the same direction within "
        f"±{1e3 * Params().event_window:g} ms (`event_window`); delays are signed (negative: early). Mean over "
        "trials; `–` where undefined (no such event or crossing).",
        "",
    ]
    for name, e in report.experiments.items():
        cols = EVENT_TABLE
        lines += [f"### {name}", "", "| filter/model | " + " | ".join(cols) + " |", "| --- |" + " --- |" * len(cols)]
        for pair, d in _event_table(e).items():
            lines.append(f"| {pair} | " + " | ".join(_fmt(d[m]["mean"], m) for m in cols) + " |")  # type: ignore[arg-type]
        lines.append("")
    return lines


def _region_lines(report: Report) -> list[str]:
    g = report.grid
    x0, y0 = grid_default(g.spec)
    lines = [
        f"## Claims as regions: `regions_{g.spec.name}.html`",
        "",
        g.spec.why,
        "",
        f"Grid: {g.spec.x_label} ∈ {{{', '.join(f'{v:g}' for v in g.x_values)}}} (columns) × {g.spec.y_label} ∈ "
        f"{{{', '.join(f'{v:g}' for v in g.y_values)}}} (rows), {len(g.x_values) * len(g.y_values)} cells; "
        f"each cell is the whole physical-like experiment ({report.trials} trials, seed {report.seed}) judged "
        f"with the same checks as the default point (σ_ε = {x0:g} N, bias = {y0:g} N, marked *). "
        f"The event-window claims ({', '.join(g.spec.window_claims)}) are judged at windows ±"
        f"{', ±'.join(f'{1e3 * w:g}' for w in g.spec.windows)} ms as well. C14 is a trend along σ_ε, judged "
        "per row. ✔ holds, ~ holds (marginal), ✘ does not hold.",
        "",
    ]
    sym = {"holds": "✔", "holds (marginal)": "~", "does not hold": "✘"}
    for r in report.regions:
        n = sum(len(row) for row in r.verdicts)
        k = sum(h for row in r.holds for h in row)
        win = "" if r.window is None else f", window ±{1e3 * r.window:g} ms"
        lines += [
            f"**{r.claim}{win}**: holds in {k} of {n} cells ({100 * r.fraction:.0f} %).",
            "",
            "| bias \\ σ_ε | " + " | ".join(f"{v:g}" for v in g.x_values) + " |",
            "| --- |" + " --- |" * len(g.x_values),
        ]
        for y, row in zip(g.y_values, r.verdicts, strict=True):
            cells = [sym[v] + ("*" if (x == x0 and y == y0) else "") for x, v in zip(g.x_values, row, strict=True)]
            lines.append(f"| {y:g} | " + " | ".join(cells) + " |")
        lines.append("")
    return lines


def _finding_lines(report: Report) -> list[str]:
    lines = []
    for f in report.findings:
        lines += [
            f"## Measured: {f['title']} ({f['id']})",
            "",
            f["statement"],
            "",
            "| case | filter/model | distinct states just before the onset: mean [min, max] | distinct lineages "
            "then (mean) | trials whose confidence crossed θ before the onset |",
            "| --- | --- | --- | --- | --- |",
        ]
        for r in f["rows"]:
            lines.append(
                f"| {r['case']} | {r['pair']} | {r['distinct_at_onset']['mean']:.3g} [{r['min']:g}, "
                f"{r['max']:g}] | {r['lineages_at_onset']['mean']:.3g} | "
                f"{100 * r['alarm_before_onset']['mean']:.0f} % |"
            )
        lines.append("")
    return lines


def _pjpf_lines(report: Report) -> list[str]:
    pj = report.pjpf
    lines = [
        "## PJPF's distance: two readings, compliant model",
        "",
        "The paper leaves PJPF's distance to the complementarity set open. *spring* (the default) measures the "
        "gap from the penetration the spring explains, Ψ + λ/K, so a particle resting on the compliant wall is "
        "on the set; *gap* measures Ψ = x_w − x directly, so that particle is penalised for its penetration "
        "(`pjpf_distance`; the rigid model is the same under both). Same seeds and random streams: paired "
        "trial by trial. Mean [p10, p90] over trials.",
        "",
    ]
    for preset, per in pj["table"].items():
        lines += [f"### {preset}", "", "| metric | spring | gap |", "| --- | --- | --- |"]
        for m in pj["metrics"]:
            cells = []
            for reading in ("spring", "gap"):
                st = per[reading][m]
                cells.append(
                    "–" if st["mean"] is None else f"{_fmt(st['mean'], m)} [{_fmt(st['p10'], m)}, {_fmt(st['p90'], m)}]"
                )
            lines.append(f"| {m} | " + " | ".join(cells) + " |")
        lines.append("")
    lines += [
        f"C10 (the compliant model moves NSPF's and PJPF's particles back “gently”): {pj['C10']['spring']} with "
        f"the spring reading, {pj['C10']['gap']} with the gap reading.",
        "",
    ]
    return lines


def write_markdown(report: Report) -> None:
    e0 = next(iter(report.experiments.values()))
    lines = [
        "# Reproduction of “An Evaluation of Particle Filters for Contact-SLAM Problems”, section V",
        "",
        f"`csfilter reproduce` {__version__}: {report.trials} trials per experiment, per sweep value and per grid "
        f"cell, seed {report.seed}{' (quick run)' if report.quick else ''}, {e0.config.params.particles} particles, "
        f"{e0.config.params.steps} steps of {1e3 * e0.config.params.dt:g} ms. Wall time {report.wall_time_s:.1f} s "
        f"(engine {report.engine_time_s:.1f} s, {report.particle_steps / max(report.engine_time_s, 1e-9):.3g} "
        "particle-steps/s). The configs are in `config.json` and `configs/`; every number below is "
        "reproducible from them.",
        "",
        "The *physical-like* experiment is simulated (biased F/T sensor +1 N, stiff compliant wall, friction, a "
        "velocity-limited guarded move that stays on the wall), a stand-in for the paper's WAM experiment, not "
        "recorded data. The earlier force-ramped truth, which bounces off the wall, is run as "
        "*physical-like-bouncing* for comparison.",
        "",
        "A check passes when its point estimate is on the claimed side of the threshold and is *robust* when the "
        "whole bootstrap 95 % interval over trials is. Thresholds were fixed from each claim's meaning before "
        "the results were seen (listed at the end). A physical-experiment claim is also judged on every cell of a "
        "σ_ε × F/T bias grid (and over the event window where it uses one): *region* is the share of the grid "
        "where it holds.",
        "",
        "## Summary",
        "",
        "| id | figure | checkable statement | verdict at the default | region: holds in | with the bouncing truth "
        "| failing checks |",
        "| --- | --- | --- | --- | --- | --- | --- |",
    ]
    by_id = {c["id"]: c for c in report.claims}
    for cid, fig, reading, verdict, failed in _claims_rows(report):
        c = by_id[cid]
        lines.append(
            f"| {cid} | {fig} | {reading} | **{verdict}** | {_region_text(c)} | "
            f"{c.get('bouncing_verdict') or '–'} | {failed or '–'} |"
        )
    lines.append("")
    lines += _finding_lines(report)
    lines += ["## Claims in detail", ""]
    for c in report.claims:
        lines += [
            f"### {c['id']} ({c['figure']}): {c['verdict']}",
            "",
            f"> {c['statement']}",
            "",
            f"Read as: {c['reading']}",
            "",
        ]
        if c.get("region"):
            r = c["region"]
            lines += [
                f"Verdict at the default point: **{r['verdict_at_default']}**. Over the σ_ε × bias grid it holds "
                f"in {_region_text(c)} of the cells (`regions_{report.grid.spec.name}.html`)."
                + (f" With the bouncing truth: {c['bouncing_verdict']}." if c.get("bouncing_verdict") else ""),
                "",
            ]
        lines += ["| | check | value | 95 % CI | trials |", "| --- | --- | --- | --- | --- |"]
        lines += [_check_line(ch) for ch in c["checks"]]
        lines.append("")
        for exp, per in c["values"].items():
            metrics = list(c["metrics"])
            lines.append(f"Measured, {exp} (mean [p10, p90] over trials):")
            lines.append("")
            lines.append("| filter/model | " + " | ".join(metrics) + " |")
            lines.append("| --- |" + " --- |" * len(metrics))
            for pair, vals in per.items():
                cells = []
                for m in metrics:
                    st = vals.get(m)
                    if st is None or st["mean"] is None:
                        cells.append("–")
                    else:
                        cells.append(f"{_fmt(st['mean'], m)} [{_fmt(st['p10'], m)}, {_fmt(st['p90'], m)}]")
                lines.append(f"| {pair} | " + " | ".join(cells) + " |")
            lines.append("")
        for sname in c["sweeps"]:
            if sname in report.sweep_claims and c["id"] in report.sweep_claims[sname]:
                sw = report.sweeps[sname]
                held = report.sweep_claims[sname][c["id"]]
                lines.append(
                    f"Dependence on {sw.spec.label} (sweep `{sname}`): "
                    + ", ".join(
                        f"{v:g}: {'holds' if h else 'fails'}" for v, h in zip(sw.spec.values, held, strict=True)
                    )
                    + f" — see `sweep_{sname}.html`."
                )
                lines.append("")
    lines += _region_lines(report)
    lines += _truth_lines(report)
    lines += _event_lines(report)
    lines += _pjpf_lines(report)
    lines += ["## Sweeps", ""]
    for name, sw in report.sweeps.items():
        lines += [f"### {sw.spec.label} ({sw.spec.preset}), `sweep_{name}.html`", "", sw.spec.why, ""]
        head = "| claim | " + " | ".join(f"{v:g}" for v in sw.spec.values) + " |"
        lines += [head, "| --- |" + " --- |" * len(sw.spec.values)]
        for cid, held in report.sweep_claims[name].items():
            lines.append(f"| {cid} | " + " | ".join("holds" if h else "fails" for h in held) + " |")
        lines.append("")
        table = _sweep_table(sw)
        for metric, _, _ in sw.spec.metrics[:2]:
            lines += [
                f"Mean {metric} ({_metric_label(metric)}):",
                "",
                head.replace("claim", "filter/model"),
                "| --- |" + " --- |" * len(sw.spec.values),
            ]
            for pair, per_value in table[metric].items():
                lines.append(f"| {pair} | " + " | ".join(_fmt(st["mean"], metric) for st in per_value) + " |")  # type: ignore[arg-type]
            lines.append("")
    g = report.grid
    lines += [f"## Grid metrics: {g.spec.x_label} × {g.spec.y_label} ({g.spec.preset}), `grid_{g.spec.name}.html`", ""]
    for metric in ("rmse_pos_pre", "acceptable"):
        for pair, grid_cells in _grid_table(g, metric).items():
            lines += [
                f"Mean {metric} of {pair} (rows: {g.spec.y_label}; columns: {g.spec.x_label}):",
                "",
                "| bias \\ σ_ε | " + " | ".join(f"{v:g}" for v in g.x_values) + " |",
                "| --- |" + " --- |" * len(g.x_values),
            ]
            for y, grid_row in zip(g.y_values, grid_cells, strict=True):
                lines.append(f"| {y:g} | " + " | ".join(_fmt(cell["mean"], metric) for cell in grid_row) + " |")  # type: ignore[arg-type]
            lines.append("")
    lines += _map_markdown(report)
    lines += yardstick.markdown(report.yardstick)
    lines += ["## Thresholds (fixed before the results)", "", "| name | value | meaning |", "| --- | --- | --- |"]
    lines += [f"| {k} | {v:g} | {m} |" for k, (v, m) in THRESHOLDS.items()]
    lines += ["", "## Derived metrics", ""]
    lines += [f"- `{k}`: {lab}" for k, (_, lab) in DERIVED.items()]
    lines += ["", f"PNG: {report.png_note or 'written next to each HTML figure'}", ""]
    (report.out / "claims.md").write_text("\n".join(lines))


def _map_markdown(report: Report) -> list[str]:
    if not report.map_rows:
        return []
    lines = [
        "## Mapping: the wall estimated (not in the paper)",
        "",
        f"Every filter estimates the wall from a prior {1e3 * MAP_PRIOR_OFFSET:g} mm too far "
        f"(± {1e3 * MAP_PRIOR_STD:g} mm). Verdict: *maps well* = mean error ≤ {1e3 * _thr('map_error'):g} mm "
        f"and the 90 % interval holds the truth at the end in ≥ {_thr('map_coverage'):g} of the trials; "
        "*accurate, overconfident* = the error but not the coverage; *wrong wall* otherwise. The thresholds "
        "follow from their meaning; which filters the claims below name was written after exploratory runs of "
        "this engine (they record what it does), unlike the paper's claims above.",
        "",
    ]
    lines += [f"- {sentence}" for sentence in map_summary(report.map_rows)]
    lines += [
        "",
        "| experiment | filter/model | N | mean error | mean std | 50 % coverage | 90 % coverage | "
        "converged (median time) | distinct lineages | verdict |",
        "| --- |" + " --- |" * 9,
    ]
    for r in report.map_rows:
        conv = r["wall_converge_time_median"]
        lines.append(
            f"| {r['experiment']} | {r['pair']} | {r['particles']} | {_fmt(r['wall_error'], 'wall_error')} | "
            f"{_fmt(r['wall_std'], 'wall_std')} | {r['wall_cover50']:.2f} | {r['wall_cover90']:.2f} | "
            f"{r['wall_converged']:.2f} ({_fmt(conv, 'wall_converge_time')}) | {r['final_unique']:.1f} | "
            f"{r['verdict']} |"
        )
    lines += ["", "### Mapping claims", ""]
    for c in report.map_claims:
        lines += [
            f"#### {c['id']}: {c['verdict']}",
            "",
            f"> {c['statement']}",
            "",
            f"Read as: {c['reading']}",
            "",
            "| | check | value | 95 % CI | trials |",
            "| --- | --- | --- | --- | --- |",
        ]
        lines += [_check_line(ch) for ch in c["checks"]]
        lines.append("")
    for spec in MAP_SPECS:
        lines += [
            f"- `{spec.name}`: {spec.label}. {spec.why} Figures: `fig_{spec.name}.html`, `fig_{spec.name}_error.html`."
        ]
    lines.append("")
    return lines


_CSS = """
body{font-family:Helvetica,Arial,sans-serif;margin:24px auto;max-width:1200px;color:#222;line-height:1.4;padding:0 16px}
h1{font-size:1.6em}h2{margin-top:1.6em;border-bottom:1px solid #ddd}
table{border-collapse:collapse;width:100%;font-size:0.92em;margin:8px 0 16px}
th,td{border:1px solid #ddd;padding:6px 8px;text-align:left;vertical-align:top}th{background:#f4f4f4}
.holds{background:#e5f5e0;font-weight:bold}.marginal{background:#fff7d6;font-weight:bold}
.fails{background:#fde0dd;font-weight:bold}
.grid{display:grid;grid-template-columns:repeat(auto-fill,minmax(340px,1fr));gap:16px}
.card{border:1px solid #ddd;border-radius:6px;padding:10px;background:#fafafa}.card img{width:100%;border:1px solid #eee}
.key span{display:inline-block;margin-right:14px}.sw{display:inline-block;width:26px;height:4px;vertical-align:middle;
margin-right:4px}code{background:#f2f2f2;padding:1px 4px;border-radius:3px}.small{font-size:0.88em;color:#555}
"""


def _verdict_class(v: str) -> str:
    return "holds" if v == "holds" else ("marginal" if v.startswith("holds") else "fails")


def write_index(report: Report) -> None:
    e = html.escape
    e0 = next(iter(report.experiments.values()))
    key = "".join(
        f'<span><i class="sw" style="background:{COLORS[f]}"></i>{LABELS[f]}</span>' for f in (*FILTER_NAMES, "kalman")
    )
    key += (
        f'<span><i class="sw" style="background:{COLORS["onset"]}"></i>true contact onset</span>'
        "<span>solid: rigid model · dashed: compliant · dotted: single run (trial 0)</span>"
    )
    rows = []
    for c in report.claims:
        failed = "<br>".join(e(f) for f in c["failed_checks"][:4])
        if len(c["failed_checks"]) > 4:
            failed += f"<br>… {len(c['failed_checks']) - 4} more"
        bounce = c.get("bouncing_verdict")
        bounce_td = f'<td class="{_verdict_class(bounce)}">{e(bounce)}</td>' if bounce else "<td>–</td>"
        rows.append(
            f"<tr><td>{e(c['id'])}</td><td>{e(c['figure'])}</td><td>{e(c['statement'])}</td>"
            f'<td>{e(c["reading"])}</td><td class="{_verdict_class(c["verdict"])}">{e(c["verdict"])}</td>'
            f'<td>{e(_region_text(c))}</td>{bounce_td}<td class="small">{failed or "–"}</td></tr>'
        )
    cards = []
    for f in report.figures:
        img = f'<a href="{e(f["file"])}"><img src="{e(f["png"])}" alt="{e(f["title"])}"></a>' if f["png"] else ""
        cards.append(
            f'<div class="card"><b>{e(f["paper_figure"])}</b>: <a href="{e(f["file"])}">{e(f["title"])}</a>{img}</div>'
        )
    sweeps = []
    for name, sw in report.sweeps.items():
        head = "".join(f"<th>{v:g}</th>" for v in sw.spec.values)
        body = "".join(
            f"<tr><td>{e(cid)}</td>"
            + "".join(f'<td class="{"holds" if h else "fails"}">{"holds" if h else "fails"}</td>' for h in held)
            + "</tr>"
            for cid, held in report.sweep_claims[name].items()
        )
        sweeps.append(
            f'<h3><a href="sweep_{e(name)}.html">{e(sw.spec.label)}</a> ({e(sw.spec.preset)})</h3>'
            f'<p class="small">{e(sw.spec.why)}</p><table><tr><th>claim</th>{head}</tr>{body}</table>'
        )
    p = e0.config.params
    findings = "".join(f"<h3>{e(f['id'])}: {e(f['title'])}</h3><p>{e(f['statement'])}</p>" for f in report.findings)
    page = f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>csfilter: reproduction of the paper's section V</title>
<meta name="viewport" content="width=device-width, initial-scale=1"><style>{_CSS}</style></head><body>
<h1>Reproduction: An Evaluation of Particle Filters for Contact-SLAM Problems</h1>
<p>{report.trials} trials per experiment{" (quick run)" if report.quick else ""}, seed {report.seed},
{p.particles} particles, {p.steps} steps of {1e3 * p.dt:g} ms; wall time {report.wall_time_s:.1f} s
(engine {report.engine_time_s:.1f} s). csfilter {e(__version__)}.
The <i>physical-like</i> experiment is simulated (biased F/T sensor, stiff compliant wall, friction, a
velocity-limited guarded move), not recorded data. Configs: <a href="config.json">config.json</a>, <code>configs/</code> (each runnable with
<code>csfilter run configs/NAME.json --traces none</code>: the same per-trial metrics, bit for bit); claims: <a href="claims.md">claims.md</a>,
<a href="claims.json">claims.json</a>.</p>
<p class="key">{key}</p>
<h2>Claims</h2>
<p class="small">A check passes when the mean over trials is on the claimed side of its threshold (fixed before the
results were seen); “marginal” when its bootstrap 95 % interval crosses the threshold. Details and per-filter values
in <a href="claims.md">claims.md</a>.</p>
<table><tr><th>id</th><th>figure</th><th>the paper says</th><th>checked as</th><th>verdict at the default</th>
<th>region: holds in (<a href="regions_{e(report.grid.spec.name)}.html">map</a>)</th><th>with the bouncing truth</th>
<th>failing checks</th></tr>
{"".join(rows)}</table>
{findings}
{_map_index(report)}
{yardstick.html_section(report.yardstick)}
<h2>Figures</h2><div class="grid">{"".join(cards)}</div>
<p class="small">PNG: {e(report.png_note or "rendered with kaleido")}</p>
<h2>Parameter sweeps</h2>{"".join(sweeps)}
</body></html>
"""
    (report.out / "index.html").write_text(page)


def _map_index(report: Report) -> str:
    if not report.map_rows:
        return ""
    e = html.escape
    claims = "".join(
        f"<tr><td>{e(c['id'])}</td><td>{e(c['statement'])}</td><td>{e(c['reading'])}</td>"
        f'<td class="{_verdict_class(c["verdict"])}">{e(c["verdict"])}</td>'
        f'<td class="small">{"<br>".join(e(f) for f in c["failed_checks"][:4]) or "–"}</td></tr>'
        for c in report.map_claims
    )
    rows = "".join(
        f"<tr><td>{e(r['experiment'])}</td><td>{e(r['pair'])}</td><td>{r['particles']}</td>"
        f"<td>{e(_fmt(r['wall_error'], 'wall_error'))}</td><td>{r['wall_cover50']:.2f}</td>"
        f"<td>{r['wall_cover90']:.2f}</td><td>{r['wall_converged']:.2f}</td>"
        f'<td class="{"holds" if r["verdict"] == "maps well" else ("marginal" if r["verdict"].startswith("accurate") else "fails")}">'
        f"{e(r['verdict'])}</td></tr>"
        for r in report.map_rows
    )
    sentences = "".join(f"<li>{e(x)}</li>" for x in map_summary(report.map_rows))
    return (
        f'<h2>Mapping: the wall estimated (not in the paper)</h2><p class="small">Prior '
        f"{1e3 * MAP_PRIOR_OFFSET:g} mm too far, ± {1e3 * MAP_PRIOR_STD:g} mm. Figures: "
        '<code>fig_map_*.html</code>; details in <a href="claims.md">claims.md</a>.</p><ul>'
        + sentences
        + "</ul><table><tr><th>id</th><th>finding</th><th>checked as</th><th>verdict</th><th>failing checks</th>"
        f"</tr>{claims}</table><table><tr><th>experiment</th><th>filter/model</th><th>N</th><th>mean error</th>"
        "<th>50 % coverage</th><th>90 % coverage</th><th>converged</th><th>verdict</th></tr>" + rows + "</table>"
    )
