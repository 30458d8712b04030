"""The figures over parameters: metrics against a swept parameter, and where each claim holds
over a two-parameter grid."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import numpy as np
import plotly.graph_objects as go
from plotly.subplots import make_subplots

from ..._types import F64
from ...metrics import METRICS
from ...plotting import HEIGHT, WIDTH, layout
from ...style import COLORS, DASH, LABELS
from ...variants import PAPER_FILTERS
from .common import band_color

__all__ = ["VERDICT_LEVEL", "region_figure", "sweep_figure"]

Summaries = Sequence[Mapping[str, float | None]]


def _sweep_line(
    name: str, per_value: Summaries, x: F64, scale: float, log_x: bool, param_label: str, shown: set[str]
) -> go.Scatter:
    """One (filter, model)'s mean against the swept value with its 10–90 % error bars."""
    f, model = name.split("/")
    mean = np.array([np.nan if s["mean"] is None else s["mean"] * scale for s in per_value])
    lo = np.array([np.nan if s["p10"] is None else s["p10"] * scale for s in per_value])
    hi = np.array([np.nan if s["p90"] is None else s["p90"] * scale for s in per_value])
    # a small multiplicative offset per filter so the error bars do not hide each other
    off = 1.0 + 0.025 * (PAPER_FILTERS.index(f) - 2) + (0.008 if model == "compliant" else 0.0)
    xs = x * off if log_x else x + (off - 1.0) * (x.max() - x.min() + 1e-12)
    return go.Scatter(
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
            "color": band_color(f, 0.6),
        },
        name=f"{LABELS[f]} ({model})",
        legendgroup=name,
        showlegend=name not in shown,
        customdata=np.stack([x, lo, hi], axis=1),
        hovertemplate=f"{LABELS[f]} ({model})<br>{param_label} = %{{customdata[0]:.3g}}<br>"
        "mean %{y:.4g} (10–90 %: %{customdata[1]:.4g} – %{customdata[2]:.4g})<extra></extra>",
    )


def sweep_figure(
    param_label: str,
    values: Sequence[float],
    table: Mapping[str, Mapping[str, Summaries]],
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
    cols = 2 if len(metrics) > 1 else 1
    rows = math.ceil(len(metrics) / cols)
    fig = make_subplots(rows=rows, cols=cols, horizontal_spacing=0.1, vertical_spacing=0.16, subplot_titles=titles)
    x = np.asarray(values, float)
    shown: set[str] = set()
    for k, (metric, scale, axis) in enumerate(metrics):
        r, c = k // cols + 1, k % cols + 1
        for name, per_value in table[metric].items():
            fig.add_trace(_sweep_line(name, per_value, x, scale, log_x, param_label, shown), row=r, col=c)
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


def _verdict_map(
    verdicts: Sequence[Sequence[str]], xs: list[str], ys: list[str], first: bool, hover: str
) -> go.Heatmap:
    """One claim's verdicts [y][x] as a heatmap of three colours, each cell marked ✔ ~ ✘."""
    z = np.array([[VERDICT_LEVEL[v] for v in row] for row in verdicts], float)
    return go.Heatmap(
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
        showscale=first,
        colorbar={
            "tickvals": [1 / 6, 0.5, 5 / 6],
            "ticktext": ["fails", "holds (marginal)", "holds"],
            "len": 0.5,
            "y": 1.0,
            "yanchor": "top",
            "thickness": 14,
        },
        hovertemplate=hover,
    )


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
    hover = f"{x_label} = %{{x}}<br>{y_label} = %{{y}}<br>%{{customdata}}<extra></extra>"
    for k, (_, verdicts) in enumerate(panels):
        r, c = k // cols + 1, k % cols + 1
        fig.add_trace(_verdict_map(verdicts, xs, ys, k == 0, hover), row=r, col=c)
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
