"""What the paper's figures share: the band colour, the onset line, the 10–90 % band and the
legend entries that explain the line styles."""

from __future__ import annotations

from typing import Any

import plotly.graph_objects as go

from ..._types import F64
from ...style import COLORS

__all__ = ["band", "band_color", "legend_keys", "onset_line"]


def band_color(name: str, alpha: float = 0.14) -> str:
    """The colour of ``name`` as translucent rgba."""
    h = COLORS[name].lstrip("#")
    r, g, b = int(h[0:2], 16), int(h[2:4], 16), int(h[4:6], 16)
    return f"rgba({r},{g},{b},{alpha})"


def onset_line(fig: go.Figure, onset: float | None, rows: tuple[int, ...] = (1,)) -> None:
    """The true contact onset: a vertical line in each of ``rows`` and its label on top."""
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


def band(fig: go.Figure, t: F64, lo: F64, hi: F64, name: str, group: str, row: int | None = None) -> None:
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
            fillcolor=band_color(name),
            hoverinfo="skip",
            showlegend=False,
            legendgroup=group,
            name=f"{group} 10–90 %",
        ),
        **kw,
    )


def legend_keys(fig: go.Figure, **where: Any) -> None:
    """Two legend entries that explain the line styles: the dotted single run and the band."""
    fig.add_trace(
        go.Scatter(
            x=[None],
            y=[None],
            mode="lines",
            line={"color": "#555", "dash": "dot", "width": 1},
            name="dotted: single run (trial 0)",
        ),
        **where,
    )
    fig.add_trace(
        go.Scatter(
            x=[None],
            y=[None],
            mode="lines",
            fill="toself",
            fillcolor=band_color("kalman", 0.3),
            line={"width": 0},
            name="band: 10–90 % over trials",
        ),
        **where,
    )
