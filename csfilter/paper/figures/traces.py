"""The paper's figures over time: position tracking (Figs. 3–4) and contact confidence (Figs. 5–8)."""

from __future__ import annotations

import numpy as np
import plotly.graph_objects as go
from plotly.subplots import make_subplots

from ..._types import F64
from ...plotting import layout
from ...runner import RunResult
from ...style import COLORS, DASH, LABELS
from ...variants import PAPER_FILTERS
from .common import band, legend_keys, onset_line

__all__ = ["confidence_figure", "tracking_figure"]

# mean-line widths in the confidence figures, widest first (the paper's five; their order is the drawing order)
_CONF_WIDTH = dict(zip(PAPER_FILTERS, (5.0, 3.8, 2.8, 2.2, 1.6), strict=True))


def _truth_and_observations(fig: go.Figure, t: F64, tx: F64, obs: F64) -> None:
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


def _tracking_lines(fig: go.Figure, result: RunResult, key: str, name: str, model: str, t: F64, tx: F64) -> None:
    """One filter's mean position (top), its error band, mean error and trial 0's error (bottom)."""
    label = LABELS[key] if key == "kalman" else f"{LABELS[key]} ({model})"
    color = COLORS[key]
    mean = result.trace(name, "mean_x", "mean") * 1e3
    lo = result.trace(name, "mean_x", "p10") * 1e3
    hi = result.trace(name, "mean_x", "p90") * 1e3
    single = result.trace(name, "mean_x", "single") * 1e3
    dash = "dashdot" if key == "kalman" else DASH[model]
    line = {"color": color, "width": 2, "dash": dash}
    fig.add_trace(
        go.Scatter(x=t, y=mean, mode="lines", line=line, name=f"{label} mean", legendgroup=name), row=1, col=1
    )
    band(fig, t, lo - tx, hi - tx, key, name, row=2)
    fig.add_trace(
        go.Scatter(
            x=t, y=mean - tx, mode="lines", line=line, name=f"{label} error", legendgroup=name, showlegend=False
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


def _tracking_axes(
    fig: go.Figure, result: RunResult, names: list[tuple[str, str]], t: F64, tx: F64, window: float
) -> None:
    """The time range up to ``window`` after the onset, the axis titles, the wall, the error scale."""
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


def tracking_figure(result: RunResult, title: str, *, model: str = "rigid", window: float = 0.06) -> go.Figure:
    """Position tracking (paper Figs. 3–4): truth, observations, each filter's estimate, Kalman.

    Top: position (mm) over time; bottom: estimation error (estimate − truth, mm), where the
    filters can be told apart. Each filter: mean over trials (solid), 10–90 % band, trial 0
    (dotted). Only ``model`` is drawn: before contact both contact models step identically.
    The x-axis shows the run up to ``window`` s after the onset.
    """
    tr = result.traces
    t = np.asarray(tr["time"])
    tx = np.asarray(tr["truth"]["true_x"])[1:] * 1e3
    fig = make_subplots(rows=2, cols=1, shared_xaxes=True, vertical_spacing=0.07, row_heights=[0.55, 0.45])
    _truth_and_observations(fig, t, tx, np.asarray(tr["truth"]["obs"])[1:] * 1e3)
    names = [(f, f"{f}/{model}") for f in PAPER_FILTERS if (f, model) in result.metrics]
    if result.config.kalman:
        names.append(("kalman", "kalman"))
    for key, name in names:
        _tracking_lines(fig, result, key, name, model, t, tx)
    legend_keys(fig, row=2, col=1)
    _tracking_axes(fig, result, names, t, tx, window)
    layout(
        fig,
        title,
        f"{result.trials} trials, {result.config.params.particles} particles, "
        f"{model} model shown (both coincide before contact); mean, 10–90 % band, dotted: trial 0; "
        "the Kalman filter knows no wall (valid before contact only)",
    )
    onset_line(fig, result.onset_time, rows=(1, 2))
    return fig


def _confidence_lines(fig: go.Figure, result: RunResult, f: str, model: str, t: F64) -> None:
    """One filter's confidence: its 10–90 % band, mean (its width by filter) and trial 0."""
    name = f"{f}/{model}"
    color = COLORS[f]
    band(fig, t, result.trace(name, "confidence", "p10"), result.trace(name, "confidence", "p90"), f, name)
    # drawn widest first, so filters whose means coincide show as nested stripes
    fig.add_trace(
        go.Scatter(
            x=t,
            y=result.trace(name, "confidence", "mean"),
            mode="lines",
            line={"color": color, "width": _CONF_WIDTH[f], "dash": DASH[model]},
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
        if (f, model) in result.metrics:
            _confidence_lines(fig, result, f, model, t)
    legend_keys(fig)
    fig.update_xaxes(title_text="time t (s)", range=[0.0, float(t[-1])])
    fig.update_yaxes(title_text="contact confidence (weight in contact, 0–1)", range=[-0.03, 1.05])
    layout(
        fig,
        title,
        f"{result.trials} trials, {result.config.params.particles} particles; "
        f"mean over trials, 10–90 % band, dotted: trial 0",
    )
    onset_line(fig, result.onset_time)
    return fig
