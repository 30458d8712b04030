"""The mapping figures: the wall's posterior over time, its error against its interval, and the
coverage of the intervals of every mapping experiment."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import plotly.graph_objects as go
from plotly.subplots import make_subplots

from ..._types import F64
from ...plotting import HEIGHT, layout
from ...runner import RunResult
from ...style import COLORS, DASH, LABELS
from ...variants import PAPER_FILTERS
from .common import band_color

__all__ = ["map_error_figure", "map_figure", "map_summary_figure"]


def _pairs(result: RunResult) -> list[tuple[str, str]]:
    return [(f, m) for f in PAPER_FILTERS for m in ("rigid", "compliant") if (f, m) in result.metrics]


def _posterior_panel(
    fig: go.Figure, result: RunResult, name: str, f: str, r: int, c: int, first: bool, span: tuple[float, float]
) -> None:
    """One pair's panel: trial 0's 90 % and 50 % bands and median, the mean over trials, the truth
    (the y-axis from ``span[0]`` below it to ``span[1]`` above, m) and the onset."""
    t = np.asarray(result.traces["time"])
    truth = result.map_truth["wall"]

    def tr(fld: str, stat: str = "single") -> F64:
        return result.trace(name, fld, stat) * 1e3

    for lo, hi, alpha, label in (
        ("wall_q05", "wall_q95", 0.16, "90 % interval (trial 0)"),
        ("wall_q25", "wall_q75", 0.35, "50 % interval (trial 0)"),
    ):
        fig.add_trace(
            go.Scatter(
                x=t, y=tr(hi), mode="lines", line={"width": 0}, hoverinfo="skip", showlegend=False, legendgroup=label
            ),
            row=r,
            col=c,
        )
        fig.add_trace(
            go.Scatter(
                x=t,
                y=tr(lo),
                mode="lines",
                line={"width": 0},
                fill="tonexty",
                fillcolor=band_color(f, alpha),
                name=label,
                legendgroup=label,
                showlegend=first,
            ),
            row=r,
            col=c,
        )
    median = {"color": COLORS[f], "width": 2}
    fig.add_trace(
        go.Scatter(
            x=t,
            y=tr("wall_q50"),
            mode="lines",
            line=median,
            name="median (trial 0)",
            legendgroup="median",
            showlegend=first,
        ),
        row=r,
        col=c,
    )
    if result.trials > 1:
        fig.add_trace(
            go.Scatter(
                x=t,
                y=tr("wall_mean", "mean"),
                mode="lines",
                line={"color": "#333", "width": 1, "dash": "dot"},
                name="posterior mean, mean over trials",
                legendgroup="mean",
                showlegend=first,
            ),
            row=r,
            col=c,
        )
    if truth is not None:
        fig.add_hline(y=truth * 1e3, line={"color": COLORS["truth"], "width": 1.5}, row=r, col=c)
        fig.update_yaxes(range=[(truth - span[0]) * 1e3, (truth + span[1]) * 1e3], row=r, col=c)
    if result.onset_time is not None:
        fig.add_vline(
            x=result.onset_time, line={"color": COLORS["onset"], "width": 1.5, "dash": "longdash"}, row=r, col=c
        )


def map_figure(result: RunResult, title: str, *, below: float = 4e-3, above: float = 8e-3) -> go.Figure:
    """The wall's posterior over time with the truth, one panel per filter (rows) and contact
    model (columns): trial 0's 90 % (q05–q95) and 50 % (q25–q75) intervals as bands and its
    median; the mean over trials of the posterior mean (thin); the true wall and the onset.

    The y-axis spans the true wall − ``below`` … + ``above`` (m): the prior's part the palm
    has not yet ruled out before contact; after contact the bands are far narrower (see
    :func:`map_error_figure` for the scale there).
    """
    pairs = _pairs(result)
    filters = [f for f in PAPER_FILTERS if any(p[0] == f for p in pairs)]
    models = [m for m in ("rigid", "compliant") if any(p[1] == m for p in pairs)]
    fig = make_subplots(
        rows=len(filters),
        cols=len(models),
        shared_xaxes=True,
        vertical_spacing=0.035,
        horizontal_spacing=0.07,
        subplot_titles=[f"{LABELS[f]} ({m})" for f in filters for m in models],
    )
    for r, f in enumerate(filters, 1):
        for c, m in enumerate(models, 1):
            if (f, m) in result.metrics:
                _posterior_panel(fig, result, f"{f}/{m}", f, r, c, r == 1 and c == 1, (below, above))
    for c in range(1, len(models) + 1):
        fig.update_xaxes(title_text="time t (s)", row=len(filters), col=c)
    for r in range(1, len(filters) + 1):
        fig.update_yaxes(title_text="x_w (mm)", row=r, col=1)
    p = result.config.params
    prior = (
        f"N({1e3 * p.wall_prior_mean:g} mm, {1e3 * p.wall_prior_std:g} mm)"
        if p.wall_prior == "normal"
        else f"U({1e3 * p.wall_prior_lo:g}, {1e3 * p.wall_prior_hi:g}) mm"
    )
    layout(
        fig,
        title,
        f"{result.trials} trials, {p.particles} particles, {p.map_method}, prior {prior}; "
        "black line: true wall; pink: true contact onset",
    )
    fig.update_layout(height=max(HEIGHT, 190 * len(filters) + 140), hovermode="closest")
    return fig


def _error_panel(fig: go.Figure, result: RunResult, model: str, r: int) -> None:
    """One contact model's panel: each filter's |mean − truth| and 90 % half-width, the converged
    width, the onset."""
    truth = result.map_truth["wall"]
    t = np.asarray(result.traces["time"])
    for f, m in _pairs(result):
        if m != model:
            continue
        name = f"{f}/{m}"
        mean = result.trace(name, "wall_mean")
        err = np.abs(mean - truth) * 1e3 if truth is not None else np.full_like(mean, np.nan)
        half = (result.trace(name, "wall_q95") - result.trace(name, "wall_q05")) * 0.5e3
        fig.add_trace(
            go.Scatter(
                x=t,
                y=np.maximum(err, 1e-4),
                mode="lines",
                line={"color": COLORS[f], "width": 2, "dash": DASH[m]},
                name=f"{LABELS[f]} ({m}) error",
                legendgroup=name,
            ),
            row=r,
            col=1,
        )
        fig.add_trace(
            go.Scatter(
                x=t,
                y=np.maximum(half, 1e-4),
                mode="lines",
                line={"color": COLORS[f], "width": 1, "dash": "dot"},
                name=f"{LABELS[f]} ({m}) 90 % half-width",
                legendgroup=name,
                showlegend=False,
            ),
            row=r,
            col=1,
        )
    ticks = [1e-3, 3e-3, 0.01, 0.03, 0.1, 0.3, 1, 3, 10]
    fig.update_yaxes(
        type="log",
        title_text="mm (log scale)",
        tickvals=ticks,
        ticktext=[f"{v:g}" for v in ticks],
        range=[-3.2, 1.3],
        row=r,
        col=1,
    )
    width = result.config.params.map_converge_width
    fig.add_trace(
        go.Scatter(
            x=[t[0], t[-1]],
            y=[width * 0.5e3] * 2,
            mode="lines",
            line={"color": "#999", "width": 1, "dash": "dash"},
            hoverinfo="skip",
            name=f"half of {width * 1e3:g} mm: below it the map has converged",
            legendgroup="width",
            showlegend=r == 1,
        ),
        row=r,
        col=1,
    )
    if result.onset_time is not None:
        fig.add_vline(
            x=result.onset_time, line={"color": COLORS["onset"], "width": 1.5, "dash": "longdash"}, row=r, col=1
        )


def map_error_figure(result: RunResult, title: str) -> go.Figure:
    """The map error over time on a log scale, trial 0, one panel per contact model:
    |posterior mean − true wall| (solid) and the half-width of the 90 % interval (dotted), one
    colour per filter. Where the solid line runs below the dotted one, the interval holds the truth."""
    t = np.asarray(result.traces["time"])
    models = [m for m in ("rigid", "compliant") if any(p[1] == m for p in _pairs(result))]
    fig = make_subplots(
        rows=len(models),
        cols=1,
        shared_xaxes=True,
        vertical_spacing=0.08,
        subplot_titles=[f"{m} model" for m in models],
    )
    for r, model in enumerate(models, 1):
        _error_panel(fig, result, model, r)
    fig.add_trace(
        go.Scatter(
            x=[None],
            y=[None],
            mode="lines",
            line={"color": "#555", "dash": "dot", "width": 1},
            name="dotted: half-width of the 90 % interval",
        ),
        row=1,
        col=1,
    )
    fig.update_xaxes(title_text="time t (s)", range=[0.0, float(t[-1])], row=len(models), col=1)
    layout(
        fig,
        title,
        f"trial 0 of {result.trials}, {result.config.params.particles} particles; "
        "solid: |posterior mean − true wall|, dotted: half-width of the 90 % interval; pink: true onset",
    )
    fig.update_layout(height=max(HEIGHT, 380 * len(models) + 120))
    return fig


def map_summary_figure(rows: Sequence[tuple[str, str, float, float, float]], title: str, subtitle: str) -> go.Figure:
    """Coverage of the 50 % and 90 % intervals at the end, per experiment (panel) and filter.

    rows : (experiment label, filter/model, coverage 50 %, coverage 90 %, mean error in m).
    The nominal coverages are drawn as dashed lines.
    """
    exps = list(dict.fromkeys(r[0] for r in rows))
    fig = make_subplots(rows=len(exps), cols=1, shared_xaxes=False, vertical_spacing=0.08, subplot_titles=exps)
    for k, e in enumerate(exps, 1):
        sub = [r for r in rows if r[0] == e]
        names = [r[1] for r in sub]
        for j, (label, nominal, alpha) in enumerate((("50 %", 0.5, 0.45), ("90 %", 0.9, 0.9))):
            fig.add_trace(
                go.Bar(
                    x=names,
                    y=[r[2 + j] for r in sub],
                    name=f"truth in the {label} interval",
                    marker={"color": [band_color(n.split("/")[0], alpha) for n in names]},
                    text=[f"{r[2 + j]:.2f}" for r in sub],
                    textposition="outside",
                    customdata=[r[4] * 1e3 for r in sub],
                    showlegend=k == 1,
                    legendgroup=label,
                    hovertemplate="%{x}: %{y:.2f} (mean error %{customdata:.3g} mm)<extra>" + label + "</extra>",
                ),
                row=k,
                col=1,
            )
            fig.add_hline(y=nominal, line={"color": "#777", "width": 1, "dash": "dash"}, row=k, col=1)
        fig.update_yaxes(range=[0, 1.15], title_text="coverage", row=k, col=1)
    layout(fig, title, subtitle)
    fig.update_layout(barmode="group", height=max(HEIGHT, 260 * len(exps) + 140), hovermode="closest")
    return fig
