"""Plotly figure builders for the paper reproduction (``csfilter reproduce``).

Each builder takes a finished :class:`~csfilter.runner.RunResult` (or sweep table) and returns a
``plotly.graph_objects.Figure``; :func:`csfilter.plotting.write_figure` saves it as HTML that opens
offline (the plotly.js bundle is one local ``plotly.min.js`` next to the HTML files, never a CDN)
and :func:`write_pngs`, when a Chromium-based browser is available to kaleido, as PNG. The layout
they share with the sweep figures, and the grid heatmap, are in :mod:`csfilter.plotting`.

Conventions shared with the dashboard (:mod:`csfilter.style`): one colour per filter, the
contact model is the line style of the mean (rigid solid, compliant dashed); the single run
(trial 0, as the paper plots it) is dotted and thinner; the 10–90 % band over trials is the
filter's colour, translucent; the true contact onset is a vertical line in ``COLORS["onset"]``.
"""

from __future__ import annotations

import math
import os
import shutil
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import plotly.graph_objects as go
from plotly.subplots import make_subplots

from .._types import F64
from ..metrics import METRICS
from ..plotting import HEIGHT, WIDTH, layout
from ..runner import RunResult
from ..style import COLORS, DASH, LABELS
from ..variants import PAPER_FILTERS

__all__ = [
    "confidence_figure",
    "find_browser",
    "map_error_figure",
    "map_figure",
    "map_summary_figure",
    "region_figure",
    "sweep_figure",
    "tracking_figure",
    "write_pngs",
]

# mean-line widths in the confidence figures, widest first (the paper's five; their order is the drawing order)
_CONF_WIDTH = dict(zip(PAPER_FILTERS, (5.0, 3.8, 2.8, 2.2, 1.6), strict=True))


def _band_color(name: str, alpha: float = 0.14) -> str:
    h = COLORS[name].lstrip("#")
    r, g, b = int(h[0:2], 16), int(h[2:4], 16), int(h[4:6], 16)
    return f"rgba({r},{g},{b},{alpha})"


def _onset(fig: go.Figure, onset: float | None, rows: Sequence[int] = (1,)) -> None:
    if onset is None:
        return
    for r in rows:
        fig.add_vline(x=onset, line={"color": COLORS["onset"], "width": 2, "dash": "longdash"}, row=r, col=1)
    fig.add_annotation(
        x=onset,
        y=1.0,
        xref="x",
        yref="paper",
        text=f"true contact onset {onset:.3f} s",
        showarrow=False,
        xanchor="left",
        yanchor="bottom",
        font={"color": COLORS["onset"], "size": 13},
    )


def _band(fig: go.Figure, t: F64, lo: F64, hi: F64, name: str, group: str, row: int | None = None) -> None:
    kw: dict[str, Any] = {} if row is None else {"row": row, "col": 1}
    fig.add_trace(
        go.Scatter(x=t, y=hi, mode="lines", line={"width": 0}, hoverinfo="skip", showlegend=False, legendgroup=group),
        **kw,
    )
    fig.add_trace(
        go.Scatter(
            x=t,
            y=lo,
            mode="lines",
            line={"width": 0},
            fill="tonexty",
            fillcolor=_band_color(name),
            hoverinfo="skip",
            showlegend=False,
            legendgroup=group,
            name=f"{group} 10–90 %",
        ),
        **kw,
    )


def tracking_figure(result: RunResult, title: str, *, model: str = "rigid", window: float = 0.06) -> go.Figure:
    """Position tracking (paper Figs. 3–4): truth, observations, each filter's estimate, Kalman.

    Top: position (mm) over time; bottom: estimation error (estimate − truth, mm), where the
    filters can be told apart. Each filter: mean over trials (solid), 10–90 % band, trial 0
    (dotted). Only ``model`` is drawn: before contact both contact models step identically.
    The x-axis shows the run up to ``window`` s after the onset.
    """
    tr = result.traces
    t = np.asarray(tr["time"])
    truth = tr["truth"]
    tx = np.asarray(truth["true_x"])[1:] * 1e3
    obs = np.asarray(truth["obs"])[1:] * 1e3
    fig = make_subplots(rows=2, cols=1, shared_xaxes=True, vertical_spacing=0.07, row_heights=[0.55, 0.45])
    fig.add_trace(
        go.Scatter(
            x=t,
            y=obs,
            mode="markers",
            marker={"color": COLORS["obs"], "size": 3},
            name="observations (trial 0)",
            legendgroup="obs",
        ),
        row=1,
        col=1,
    )
    fig.add_trace(
        go.Scatter(
            x=t, y=tx, mode="lines", line={"color": COLORS["truth"], "width": 2}, name="truth", legendgroup="truth"
        ),
        row=1,
        col=1,
    )
    names = [(f, f"{f}/{model}") for f in PAPER_FILTERS if (f, model) in result.metrics]
    if result.config.kalman:
        names.append(("kalman", "kalman"))
    for key, name in names:
        label = LABELS[key] if key == "kalman" else f"{LABELS[key]} ({model})"
        color = COLORS[key]
        mean = result.trace(name, "mean_x", "mean") * 1e3
        lo = result.trace(name, "mean_x", "p10") * 1e3
        hi = result.trace(name, "mean_x", "p90") * 1e3
        single = result.trace(name, "mean_x", "single") * 1e3
        dash = "dashdot" if key == "kalman" else DASH[model]
        fig.add_trace(
            go.Scatter(
                x=t,
                y=mean,
                mode="lines",
                line={"color": color, "width": 2, "dash": dash},
                name=f"{label} mean",
                legendgroup=name,
            ),
            row=1,
            col=1,
        )
        _band(fig, t, lo - tx, hi - tx, key, name, row=2)
        fig.add_trace(
            go.Scatter(
                x=t,
                y=mean - tx,
                mode="lines",
                line={"color": color, "width": 2, "dash": dash},
                name=f"{label} error",
                legendgroup=name,
                showlegend=False,
            ),
            row=2,
            col=1,
        )
        fig.add_trace(
            go.Scatter(
                x=t,
                y=single - tx,
                mode="lines",
                line={"color": color, "width": 1, "dash": "dot"},
                opacity=0.75,
                name=f"{label} single run",
                legendgroup=name,
                showlegend=False,
            ),
            row=2,
            col=1,
        )
    # legend entries explaining the line styles
    fig.add_trace(
        go.Scatter(
            x=[None],
            y=[None],
            mode="lines",
            line={"color": "#555", "dash": "dot", "width": 1},
            name="dotted: single run (trial 0)",
        ),
        row=2,
        col=1,
    )
    fig.add_trace(
        go.Scatter(
            x=[None],
            y=[None],
            mode="lines",
            fill="toself",
            fillcolor=_band_color("kalman", 0.3),
            line={"width": 0},
            name="band: 10–90 % over trials",
        ),
        row=2,
        col=1,
    )
    onset = result.onset_time
    t_end = float(t[-1]) if onset is None else min(float(t[-1]), onset + window)
    fig.update_xaxes(range=[0.0, t_end])
    fig.update_xaxes(title_text="time t (s)", row=2, col=1)
    fig.update_yaxes(title_text="position x (mm)", row=1, col=1)
    fig.update_yaxes(title_text="estimate − truth (mm)", row=2, col=1)
    wall = result.config.params.wall * 1e3
    fig.add_hline(
        y=wall,
        line={"color": COLORS["wall"], "width": 1, "dash": "dash"},
        row=1,
        col=1,
        annotation_text=f"wall x_w = {wall:g} mm",
        annotation_position="top left",
        annotation_font={"color": COLORS["wall"], "size": 12},
    )
    # the error panel's scale: the band of the filters up to the onset, padded
    pre = t <= (onset if onset is not None else t[-1])
    errs = [np.abs(result.trace(n, "mean_x", s)[pre] * 1e3 - tx[pre]) for _, n in names for s in ("p10", "p90")]
    top = float(np.nanmax(np.concatenate(errs))) if errs else 1.0
    top = max(top, 0.5)
    fig.update_yaxes(range=[-1.1 * top, 1.1 * top], row=2, col=1)
    layout(
        fig,
        title,
        f"{result.trials} trials, {result.config.params.particles} particles, "
        f"{model} model shown (both coincide before contact); mean, 10–90 % band, dotted: trial 0; "
        "the Kalman filter knows no wall (valid before contact only)",
    )
    _onset(fig, onset, rows=(1, 2))
    return fig


def confidence_figure(result: RunResult, model: str, title: str) -> go.Figure:
    """Contact confidence over time for every filter with one contact model (paper Figs. 5–8).

    Each filter: mean over trials (solid for rigid, dashed for compliant), 10–90 % band,
    trial 0 dotted; the true contact onset as a vertical line.
    """
    t = np.asarray(result.traces["time"])
    fig = go.Figure()
    truth = result.traces["truth"].get("true_contact")
    if truth is not None:
        fig.add_trace(
            go.Scatter(
                x=t,
                y=np.asarray(truth, float)[1:],
                mode="lines",
                line={"width": 0, "shape": "hv"},
                fill="tozeroy",
                fillcolor="rgba(0,0,0,0.07)",
                hoverinfo="skip",
                name="truth in contact (shaded)",
            )
        )
    for f in PAPER_FILTERS:
        if (f, model) not in result.metrics:
            continue
        name = f"{f}/{model}"
        color = COLORS[f]
        _band(fig, t, result.trace(name, "confidence", "p10"), result.trace(name, "confidence", "p90"), f, name)
        # drawn widest first, so filters whose means coincide show as nested stripes
        width = _CONF_WIDTH[f]
        fig.add_trace(
            go.Scatter(
                x=t,
                y=result.trace(name, "confidence", "mean"),
                mode="lines",
                line={"color": color, "width": width, "dash": DASH[model]},
                name=f"{LABELS[f]} ({model})",
                legendgroup=name,
            )
        )
        fig.add_trace(
            go.Scatter(
                x=t,
                y=result.trace(name, "confidence", "single"),
                mode="lines",
                line={"color": color, "width": 1, "dash": "dot"},
                name=f"{LABELS[f]} single run",
                legendgroup=name,
                showlegend=False,
            )
        )
    fig.add_trace(
        go.Scatter(
            x=[None],
            y=[None],
            mode="lines",
            line={"color": "#555", "dash": "dot", "width": 1},
            name="dotted: single run (trial 0)",
        )
    )
    fig.add_trace(
        go.Scatter(
            x=[None],
            y=[None],
            mode="lines",
            fill="toself",
            fillcolor=_band_color("kalman", 0.3),
            line={"width": 0},
            name="band: 10–90 % over trials",
        )
    )
    fig.update_xaxes(title_text="time t (s)", range=[0.0, float(t[-1])])
    fig.update_yaxes(title_text="contact confidence (weight in contact, 0–1)", range=[-0.03, 1.05])
    layout(
        fig,
        title,
        f"{result.trials} trials, {result.config.params.particles} particles; "
        f"mean over trials, 10–90 % band, dotted: trial 0",
    )
    _onset(fig, result.onset_time)
    return fig


def sweep_figure(
    param_label: str,
    values: Sequence[float],
    table: Mapping[str, Mapping[str, Sequence[Mapping[str, float | None]]]],
    metrics: Sequence[tuple[str, float, str]],
    title: str,
    subtitle: str,
    *,
    log_x: bool = True,
    default: float | None = None,
    labels: Mapping[str, str] | None = None,
) -> go.Figure:
    """Metrics against a swept parameter, one line per (filter, model) with 10–90 % error bars.

    table : metric → pair name → one summary {mean, p10, p90} per value.
    metrics : (metric, scale, axis title) per panel, e.g. ("rmse_pos_pre", 1e3, "pre-contact RMSE (mm)").
    labels : metric → panel title (default: the label in :data:`csfilter.metrics.METRICS`).
    """
    titles = [(labels or {}).get(m) or (METRICS[m][1] if m in METRICS else m) for m, _, _ in metrics]
    n = len(metrics)
    cols = 2 if n > 1 else 1
    rows = math.ceil(n / cols)
    fig = make_subplots(rows=rows, cols=cols, horizontal_spacing=0.1, vertical_spacing=0.16, subplot_titles=titles)
    x = np.asarray(values, float)
    shown: set[str] = set()
    for k, (metric, scale, axis) in enumerate(metrics):
        r, c = k // cols + 1, k % cols + 1
        for name, per_value in table[metric].items():
            f, model = name.split("/")
            mean = np.array([np.nan if s["mean"] is None else s["mean"] * scale for s in per_value])
            lo = np.array([np.nan if s["p10"] is None else s["p10"] * scale for s in per_value])
            hi = np.array([np.nan if s["p90"] is None else s["p90"] * scale for s in per_value])
            # a small multiplicative offset per filter so the error bars do not hide each other
            off = 1.0 + 0.025 * (PAPER_FILTERS.index(f) - 2) + (0.008 if model == "compliant" else 0.0)
            xs = x * off if log_x else x + (off - 1.0) * (x.max() - x.min() + 1e-12)
            fig.add_trace(
                go.Scatter(
                    x=xs,
                    y=mean,
                    mode="lines+markers",
                    line={"color": COLORS[f], "dash": DASH[model], "width": 2},
                    marker={"size": 6},
                    error_y={
                        "type": "data",
                        "symmetric": False,
                        "array": hi - mean,
                        "arrayminus": mean - lo,
                        "thickness": 1,
                        "width": 3,
                        "color": _band_color(f, 0.6),
                    },
                    name=f"{LABELS[f]} ({model})",
                    legendgroup=name,
                    showlegend=name not in shown,
                    customdata=np.stack([x, lo, hi], axis=1),
                    hovertemplate=f"{LABELS[f]} ({model})<br>{param_label} = %{{customdata[0]:.3g}}<br>"
                    "mean %{y:.4g} (10–90 %: %{customdata[1]:.4g} – %{customdata[2]:.4g})<extra></extra>",
                ),
                row=r,
                col=c,
            )
            shown.add(name)
        fig.update_yaxes(title_text=axis, row=r, col=c)
        fig.update_xaxes(
            title_text=param_label,
            type="log" if log_x else "linear",
            row=r,
            col=c,
            tickvals=list(x),
            ticktext=[f"{v:g}" for v in x],
        )
        if metric.startswith("rmse"):
            ticks = [v for v in (0.05, 0.1, 0.2, 0.5, 1, 2, 5, 10, 20, 50, 100)]
            fig.update_yaxes(type="log", row=r, col=c, tickvals=ticks, ticktext=[f"{v:g}" for v in ticks])
        elif metric in ("acceptable", "false_alarm", "near_onset", "post_confidence"):
            fig.update_yaxes(range=[-0.05, 1.05], row=r, col=c)
        if default is not None:
            fig.add_vline(x=default, line={"color": "#999", "width": 1, "dash": "dot"}, row=r, col=c)
    layout(fig, title, subtitle)
    fig.update_layout(height=max(HEIGHT, 330 * rows + 120), hovermode="closest")
    return fig


def _pairs(result: RunResult) -> list[tuple[str, str]]:
    return [(f, m) for f in PAPER_FILTERS for m in ("rigid", "compliant") if (f, m) in result.metrics]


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
    truth = result.map_truth["wall"]
    fig = make_subplots(
        rows=len(filters),
        cols=len(models),
        shared_xaxes=True,
        vertical_spacing=0.035,
        horizontal_spacing=0.07,
        subplot_titles=[f"{LABELS[f]} ({m})" for f in filters for m in models],
    )
    t = np.asarray(result.traces["time"])
    for r, f in enumerate(filters, 1):
        for c, m in enumerate(models, 1):
            if (f, m) not in result.metrics:
                continue
            name = f"{f}/{m}"
            first = r == 1 and c == 1

            def tr(fld: str, stat: str = "single", name: str = name) -> F64:
                return result.trace(name, fld, stat) * 1e3

            for lo, hi, alpha, label in (
                ("wall_q05", "wall_q95", 0.16, "90 % interval (trial 0)"),
                ("wall_q25", "wall_q75", 0.35, "50 % interval (trial 0)"),
            ):
                fig.add_trace(
                    go.Scatter(
                        x=t,
                        y=tr(hi),
                        mode="lines",
                        line={"width": 0},
                        hoverinfo="skip",
                        showlegend=False,
                        legendgroup=label,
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
                        fillcolor=_band_color(f, alpha),
                        name=label,
                        legendgroup=label,
                        showlegend=first,
                    ),
                    row=r,
                    col=c,
                )
            fig.add_trace(
                go.Scatter(
                    x=t,
                    y=tr("wall_q50"),
                    mode="lines",
                    line={"color": COLORS[f], "width": 2},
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
                fig.update_yaxes(range=[(truth - below) * 1e3, (truth + above) * 1e3], row=r, col=c)
            if result.onset_time is not None:
                fig.add_vline(
                    x=result.onset_time, line={"color": COLORS["onset"], "width": 1.5, "dash": "longdash"}, row=r, col=c
                )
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


def map_error_figure(result: RunResult, title: str) -> go.Figure:
    """The map error over time on a log scale, trial 0, one panel per contact model:
    |posterior mean − true wall| (solid) and the half-width of the 90 % interval (dotted), one
    colour per filter. Where the solid line runs below the dotted one, the interval holds the truth."""
    truth = result.map_truth["wall"]
    t = np.asarray(result.traces["time"])
    models = [m for m in ("rigid", "compliant") if any(p[1] == m for p in _pairs(result))]
    fig = make_subplots(
        rows=len(models),
        cols=1,
        shared_xaxes=True,
        vertical_spacing=0.08,
        subplot_titles=[f"{m} model" for m in models],
    )
    ticks = [1e-3, 3e-3, 0.01, 0.03, 0.1, 0.3, 1, 3, 10]
    width = result.config.params.map_converge_width
    for r, model in enumerate(models, 1):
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
        fig.update_yaxes(
            type="log",
            title_text="mm (log scale)",
            tickvals=ticks,
            ticktext=[f"{v:g}" for v in ticks],
            range=[-3.2, 1.3],
            row=r,
            col=1,
        )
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
                    marker={"color": [_band_color(n.split("/")[0], alpha) for n in names]},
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


VERDICT_LEVEL: dict[str, float] = {"does not hold": 0.0, "holds (marginal)": 0.5, "holds": 1.0}
_VERDICT_TEXT = {0.0: "✘", 0.5: "~", 1.0: "✔"}
_VERDICT_SCALE = [
    [0.0, "#d73027"],
    [0.3333, "#d73027"],
    [0.3333, "#fee08b"],
    [0.6667, "#fee08b"],
    [0.6667, "#1a9850"],
    [1.0, "#1a9850"],
]


def region_figure(
    x_label: str,
    x_values: Sequence[float],
    y_label: str,
    y_values: Sequence[float],
    panels: Sequence[tuple[str, Sequence[Sequence[str]]]],
    default: tuple[float, float],
    title: str,
    subtitle: str,
) -> go.Figure:
    """Where each claim holds over a two-parameter grid: one heatmap panel per claim.

    panels : (panel title, verdicts [y][x] — "holds", "holds (marginal)" or "does not hold") each.
    Cells are green (holds), yellow (holds, but a bootstrap interval crosses a threshold) or red
    (fails), marked ✔ ~ ✘; the preset's default (x, y) is ringed in every panel.
    """
    cols = 3 if len(panels) > 4 else 2
    rows = math.ceil(len(panels) / cols)
    fig = make_subplots(
        rows=rows,
        cols=cols,
        subplot_titles=[p[0] for p in panels],
        horizontal_spacing=0.08,
        vertical_spacing=min(0.12, 0.5 / max(rows, 1)),
    )
    xs = [f"{v:g}" for v in x_values]
    ys = [f"{v:g}" for v in y_values]
    for k, (_, verdicts) in enumerate(panels):
        r, c = k // cols + 1, k % cols + 1
        z = np.array([[VERDICT_LEVEL[v] for v in row] for row in verdicts], float)
        fig.add_trace(
            go.Heatmap(
                x=xs,
                y=ys,
                z=z,
                zmin=0.0,
                zmax=1.0,
                colorscale=_VERDICT_SCALE,
                xgap=2,
                ygap=2,
                text=[[_VERDICT_TEXT[v] for v in row] for row in z.tolist()],
                texttemplate="%{text}",
                textfont={"size": 14},
                customdata=[list(row) for row in verdicts],
                showscale=k == 0,
                colorbar={
                    "tickvals": [1 / 6, 0.5, 5 / 6],
                    "ticktext": ["fails", "holds (marginal)", "holds"],
                    "len": 0.5,
                    "y": 1.0,
                    "yanchor": "top",
                    "thickness": 14,
                },
                hovertemplate=f"{x_label} = %{{x}}<br>{y_label} = %{{y}}<br>%{{customdata}}<extra></extra>",
            ),
            row=r,
            col=c,
        )
        fig.add_trace(
            go.Scatter(
                x=[f"{default[0]:g}"],
                y=[f"{default[1]:g}"],
                mode="markers",
                marker={"symbol": "circle-open", "size": 26, "color": "#111", "line": {"width": 3}},
                name="the preset's default",
                legendgroup="default",
                showlegend=k == 0,
                hovertemplate=f"default: {x_label} = {default[0]:g}, {y_label} = {default[1]:g}<extra></extra>",
            ),
            row=r,
            col=c,
        )
        fig.update_xaxes(type="category", title_text=x_label if r == rows else None, row=r, col=c)
        fig.update_yaxes(type="category", title_text=y_label if c == 1 else None, row=r, col=c)
    layout(fig, title, subtitle)
    fig.update_layout(
        height=max(HEIGHT, 300 * rows + 140),
        width=max(WIDTH, 420 * cols),
        hovermode="closest",
        legend={"orientation": "h", "x": 0.0, "y": -0.06, "xanchor": "left", "yanchor": "top"},
    )
    fig.update_annotations(font={"size": 13})
    return fig


def find_browser() -> str | None:
    """A Chromium-family browser for kaleido: ``$BROWSER_PATH`` or one found on ``PATH``."""
    env = os.environ.get("BROWSER_PATH")
    if env and Path(env).exists():
        return env
    for name in ("chromium", "chromium-browser", "google-chrome", "google-chrome-stable", "chrome"):
        found = shutil.which(name)
        if found:
            return found
    return None


def write_pngs(figs: Sequence[go.Figure], paths: Sequence[Path]) -> str | None:
    """Render PNGs with kaleido in one browser session. Returns None or why it could not.

    kaleido ≥ 1 drives an installed Chromium (found by :func:`find_browser` and passed as
    ``BROWSER_PATH``); it never downloads one here.
    """
    import importlib.util

    import plotly.io as pio

    if importlib.util.find_spec("kaleido") is None:
        return "kaleido is not installed (pip install 'kaleido>=1'); PNGs skipped"
    browser = find_browser()
    if browser is None:
        return "no Chromium/Chrome found for kaleido (set BROWSER_PATH); PNGs skipped"
    old = os.environ.get("BROWSER_PATH")
    os.environ["BROWSER_PATH"] = browser
    try:
        pio.write_images(list(figs), [str(p) for p in paths], format="png", scale=1)
    except Exception as e:  # kaleido/browser failures are reported, not fatal
        return f"PNG rendering failed ({type(e).__name__}: {e}); PNGs skipped"
    finally:
        if old is None:
            os.environ.pop("BROWSER_PATH", None)
        else:
            os.environ["BROWSER_PATH"] = old
    return None
