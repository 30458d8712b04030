"""The look every Plotly figure shares, the grid heatmap, and the offline HTML writer.

Sweeps (:mod:`csfilter.sweep`, ``csfilter sweep``) and the paper's reproduction
(:mod:`csfilter.paper.figures`) draw with these, so a sweep's heatmaps and the paper's region grid
look alike; the dependency runs from the paper to here, never back. Colours and line styles are in
:mod:`csfilter.style`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

import plotly.graph_objects as go
from plotly.subplots import make_subplots

from ._types import F64

__all__ = ["FONT", "HEIGHT", "WIDTH", "grid_figure", "layout", "write_figure"]

FONT = {"family": "Helvetica, Arial, sans-serif", "size": 14}
WIDTH, HEIGHT = 1100, 620


def layout(fig: go.Figure, title: str, subtitle: str) -> None:
    """Title with its subtitle, the white template, the font, the default size and the legend at the right."""
    fig.update_layout(
        title={"text": f"{title}<br><sup>{subtitle}</sup>", "x": 0.01, "xanchor": "left"},
        template="plotly_white",
        font=FONT,
        width=WIDTH,
        height=HEIGHT,
        margin={"l": 80, "r": 30, "t": 90, "b": 60},
        legend={
            "orientation": "v",
            "x": 1.01,
            "y": 1.0,
            "xanchor": "left",
            "bgcolor": "rgba(255,255,255,0.85)",
            "groupclick": "togglegroup",
        },
        hovermode="x unified",
    )


def grid_figure(
    x_label: str,
    x_values: Sequence[float],
    y_label: str,
    y_values: Sequence[float],
    panels: Sequence[tuple[str, F64, str, str, float, float]],
    title: str,
    subtitle: str,
) -> go.Figure:
    """Heatmaps over a two-parameter grid, one panel per (filter, metric), values printed in the cells.

    panels : (panel title, z (len(y_values), len(x_values)), cell text format e.g. ".2f",
    colour scale name, zmin, zmax) each; two panels per row.
    """
    cols = 2
    rows = math.ceil(len(panels) / cols)
    fig = make_subplots(
        rows=rows, cols=cols, subplot_titles=[p[0] for p in panels], horizontal_spacing=0.14, vertical_spacing=0.2
    )
    xs = [f"{v:g}" for v in x_values]
    ys = [f"{v:g}" for v in y_values]
    for k, (_, z, fmt, scale, zmin, zmax) in enumerate(panels):
        r, c = k // cols + 1, k % cols + 1
        bar_x = 0.43 if c == 1 else 1.0
        bar_y = 1.0 - (r - 0.5) / rows
        fig.add_trace(
            go.Heatmap(
                x=xs,
                y=ys,
                z=z,
                zmin=zmin,
                zmax=zmax,
                colorscale=scale,
                texttemplate=f"%{{z:{fmt}}}",
                textfont={"size": 13},
                colorbar={"x": bar_x, "y": bar_y, "len": 0.9 / rows, "thickness": 12},
                hovertemplate=f"{x_label} = %{{x}}<br>{y_label} = %{{y}}<br>%{{z:{fmt}}}<extra></extra>",
            ),
            row=r,
            col=c,
        )
        fig.update_xaxes(title_text=x_label, type="category", row=r, col=c)
        fig.update_yaxes(title_text=y_label, type="category", row=r, col=c)
    layout(fig, title, subtitle)
    fig.update_layout(height=max(HEIGHT, 360 * rows + 120), hovermode="closest")
    return fig


def write_figure(fig: go.Figure, path: Path) -> None:
    """Write ``fig`` as HTML next to a shared local ``plotly.min.js`` (no network needed)."""
    fig.write_html(
        str(path), include_plotlyjs="directory", full_html=True, config={"displaylogo": False, "responsive": True}
    )
