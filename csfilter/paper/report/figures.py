"""The reproduction's figures: which are drawn, from what, under which file names, and their PNGs.

The builders are :mod:`csfilter.paper.figures` (and the grid heatmap :func:`csfilter.plotting.grid_figure`);
this writer draws Figs. 3–8 and their bouncing-truth variants, one figure per sweep, the grid, the
claims' regions and the mapping figures, writes each as offline HTML, lists it in
``report.figures`` and renders the PNGs in one browser session where it can.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from ...plotting import grid_figure, write_figure
from ...style import LABELS
from .. import figures as F
from ..claims import B, P, V, _metric_label
from ..experiments import MAP_SPECS, SWEEPS, experiment_config
from ..verdicts import grid_default
from .model import Report
from .tables import grid_table, sweep_table

__all__ = ["write_figures"]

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


class _Written:
    """The figures written so far, their PNG paths, and their entries in ``report.figures``."""

    def __init__(self, report: Report):
        self.report = report
        self.figs: list[Any] = []
        self.paths: list[Path] = []

    def add(
        self, stem: str, fig: Any, paper_figure: str, title: str, experiment: str | None, model: str | None
    ) -> None:
        out = self.report.out
        self.figs.append(fig)
        self.paths.append(out / f"{stem}.png")
        write_figure(fig, out / f"{stem}.html")
        self.report.figures.append(
            {
                "file": f"{stem}.html",
                "png": None,
                "paper_figure": paper_figure,
                "title": title,
                "experiment": experiment,
                "model": model,
            }
        )


def _paper_figures(w: _Written) -> None:
    """Figs. 3–8 (and 7–8 with the bouncing truth): tracking and contact confidence."""
    for stem, paper_fig, title, exp, model in _FIGS:
        res = w.report.experiments[exp].result
        fig = F.tracking_figure(res, title) if model is None else F.confidence_figure(res, model, title)
        w.add(stem, fig, paper_fig, title, exp, model)


def _sweep_figures(w: _Written) -> None:
    """One figure per sweep: its metrics against the swept value, the preset's default dotted."""
    report = w.report
    for spec in SWEEPS:
        sw = report.sweeps[spec.name]
        default = float(getattr(experiment_config(spec.preset, 1, 0).params, spec.param))
        title = f"Sweep of {spec.label}, {spec.preset} experiment"
        fig = F.sweep_figure(
            spec.label,
            spec.values,
            sweep_table(sw),
            spec.metrics,
            title,
            f"{report.trials} trials per value, seed {report.seed}; mean with 10–90 % bars; "
            f"dotted line: the preset's default ({default:g})",
            log_x=spec.log_x,
            default=default,
            labels={m: _metric_label(m) for m, _, _ in spec.metrics},
        )
        w.add(f"sweep_{spec.name}", fig, "sweep", title, spec.preset, None)


def _grid_figure(w: _Written) -> None:
    """NIPF's and FSPF's tracking and acceptability over the σ_ε × F/T bias grid."""
    report, g = w.report, w.report.grid
    panels = []
    sigma_o = float(g.configs[0][0].params.obs_noise)
    for f in g.spec.filters:
        pair = f"{f}/rigid"
        rmse = grid_table(g, "rmse_pos_pre")[pair]
        acc = grid_table(g, "acceptable")[pair]
        z_rmse = np.array([[np.nan if s["mean"] is None else float(s["mean"]) / sigma_o for s in row] for row in rmse])
        z_acc = np.array([[np.nan if s["mean"] is None else float(s["mean"]) for s in row] for row in acc])
        panels.append(
            (f"{LABELS[f]} (rigid): pre-contact RMSE / σ_o (≤ 1: tracks)", z_rmse, ".2g", "RdYlGn_r", 0.0, 4.0)
        )
        panels.append((f"{LABELS[f]} (rigid): fraction of trials acceptable", z_acc, ".2f", "RdYlGn", 0.0, 1.0))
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
    w.add(f"grid_{g.spec.name}", fig, "grid", "NIPF and FSPF: σ_ε against the F/T bias", g.spec.preset, "rigid")


def _region_figure(w: _Written) -> None:
    """Where each physical-experiment claim holds over the grid, the default point ringed."""
    report, g = w.report, w.report.grid
    x0, y0 = grid_default(g.spec)
    panels = []
    for r in report.regions:
        n = sum(len(row) for row in r.verdicts)
        k = sum(h for row in r.holds for h in row)
        win = "" if r.window is None else f", window ±{1e3 * r.window:g} ms"
        panels.append((f"{r.claim}{win}: holds in {k}/{n}", r.verdicts))
    fig = F.region_figure(
        g.spec.x_label,
        g.x_values,
        g.spec.y_label,
        g.y_values,
        panels,
        (x0, y0),
        "Where each physical-experiment claim holds: F/T error model σ_ε × F/T bias (physical-like)",
        f"{report.trials} trials per cell, seed {report.seed}; green holds, yellow holds but a 95 % "
        f"interval crosses a threshold, red fails; ring: the preset's default (σ_ε = {x0:g} N, "
        f"bias = {y0:g} N)",
    )
    title = "Claims as regions: σ_ε × F/T bias (and the event window)"
    w.add(f"regions_{g.spec.name}", fig, "regions", title, g.spec.preset, None)


def _map_figures(w: _Written) -> None:
    """Per mapping experiment its wall posterior and map error over time; then every coverage."""
    report = w.report
    for mspec in MAP_SPECS:
        e = report.map_experiments.get(mspec.name)
        if e is None:
            continue
        fig = F.map_figure(e.result, f"Wall posterior over time: {mspec.label}")
        w.add(f"fig_{mspec.name}", fig, "map", f"Wall posterior: {mspec.label}", mspec.name, None)
        fig = F.map_error_figure(e.result, f"Map error against its interval: {mspec.label}")
        w.add(f"fig_{mspec.name}_error", fig, "map", f"Map error: {mspec.label}", mspec.name, None)
    if not report.map_rows:
        return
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
    w.add("fig_map_coverage", fig, "map", "Coverage of the wall's intervals, every mapping experiment", None, None)


def write_figures(report: Report, png: bool) -> None:
    """Every figure as offline HTML (listed in ``report.figures``), and its PNG with ``png``."""
    w = _Written(report)
    _paper_figures(w)
    _sweep_figures(w)
    _grid_figure(w)
    _region_figure(w)
    _map_figures(w)
    if not png:
        report.png_note = "PNGs not requested (--no-png)"
        return
    report.png_note = F.write_pngs(w.figs, w.paths)
    if report.png_note is None:
        for entry, path in zip(report.figures, w.paths, strict=True):
            if path.exists():
                entry["png"] = path.name
