"""A sweep's figures: for each metric a heatmap over two swept fields (one panel per filter/model
and per combination of the other swept fields), or lines over one field; the cell means over
trials, averaged over seeds when seed is swept."""

from __future__ import annotations

import itertools
import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from ..metrics import KALMAN_METRICS, MAP_METRICS, METRICS
from ..params import ConfigError
from .grid import Axis, Grid, value_label
from .tidy import table_metrics

__all__ = ["DEFAULT_METRICS", "figures", "plot_axes"]

DEFAULT_METRICS: tuple[str, ...] = ("detection_delay", "false_alarm", "post_confidence", "rmse_pos_pre")
"""The metrics drawn when none are asked for."""
# the metrics for which less is better: a red-to-green scale reversed
_LOWER_IS_BETTER = ("detection_delay", "false_alarm", "false_alarm_lead", "brier", "drops")

Pair = tuple[str, str | None]


def plot_axes(grid: Grid, x: str | None = None, y: str | None = None) -> tuple[Axis | None, Axis | None]:
    """The axes to plot over: the given names, else the first two swept numeric fields with more
    than one value, else one swept field of names (a preset, a filter list: lines over its values,
    as categories). ``seed`` is never an axis: figures average over seeds, the replicates."""
    by_name = {a.name: a for a in grid.axes}
    for n in (x, y):
        if n is not None and n not in by_name:
            raise ConfigError([("plot", f"{n!r} is not a swept field; swept: {', '.join(by_name) or 'none'}")])
    if "seed" in (x, y):
        raise ConfigError([("plot", "'seed' cannot be a plot axis: figures average over the seeds (the replicates)")])
    if y is not None and not (by_name[y].numeric and (x is None or by_name[x].numeric)):
        raise ConfigError(
            [("plot", "a heatmap is over two numeric fields; a field of names can be the x of lines only (no y)")]
        )
    swept = [a for a in grid.axes if len(a.values) > 1 and a.name != "seed"]
    free = [a for a in swept if a.numeric] or [a for a in swept if not a.numeric][:1]
    ax = by_name[x] if x is not None else (free[0] if free else None)
    rest = [a for a in free if a is not ax and a.numeric and ax is not None and ax.numeric]
    ay = by_name[y] if y is not None else (rest[0] if rest and x is None else None)
    if ax is not None and ay is not None and ax.name == ay.name:
        raise ConfigError([("plot", "x and y must be different fields")])
    return ax, ay


def _facets(grid: Grid, used: set[str]) -> list[dict[str, Any]]:
    """Every combination of the swept fields not plotted and not averaged (seed)."""
    others = [a for a in grid.axes if a.name not in used and a.name != "seed" and len(a.values) > 1]
    return [
        dict(zip([a.name for a in others], combo, strict=True))
        for combo in itertools.product(*(a.values for a in others))
    ] or [{}]


def _mean_over_seeds(
    grid: Grid, rows: Sequence[Mapping[str, Any]], metric: str, where: Mapping[str, Any], pair: tuple[str, str | None]
) -> float:
    vals = []
    for r in rows:
        cell = grid.cells[r["cell"]]
        if (r["filter"], r["model"]) != pair or any(cell.coords.get(k) != v for k, v in where.items()):
            continue
        v = r.get(f"{metric}_mean")
        if v is not None:
            vals.append(float(v))
    return float(np.mean(vals)) if vals else math.nan


def _tick(v: Any) -> float:
    return float(v)


def _pair_title(pair: tuple[str, str | None], labels: Mapping[str, str]) -> str:
    f, m = pair
    return labels.get(f, f) + (f" ({m})" if m else "")


class _Plot:
    """What every figure of one sweep shares: the grid, its table, the axes, the facets, the note."""

    def __init__(self, grid: Grid, rows: Sequence[Mapping[str, Any]], ax: Axis, ay: Axis | None, max_panels: int):
        from ..style import LABELS

        self.grid, self.rows, self.ax, self.ay, self.max_panels = grid, rows, ax, ay, max_panels
        self.labels = LABELS
        self.pairs: list[Pair] = list(dict.fromkeys((r["filter"], r["model"]) for r in rows))
        self.facets = _facets(grid, {ax.name} | ({ay.name} if ay is not None else set()))
        seeds = next((len(a.values) for a in grid.axes if a.name == "seed"), 1)
        self.note = f"cell means over {grid.cells[0].config.trials if grid.cells else 0} trials"
        self.note += f", averaged over {seeds} seeds" if seeds > 1 else ""

    def usable(self, metric: str) -> list[Pair]:
        """The pairs that have ``metric`` (the Kalman filter only its own); of those, the lanes that
        have it in some row, if any does (a threshold detector has no tracking metrics)."""
        usable = [p for p in self.pairs if p[0] != "kalman" or metric in KALMAN_METRICS]
        return [
            p
            for p in usable
            if any((r["filter"], r["model"]) == p and r.get(f"{metric}_mean") is not None for r in self.rows)
        ] or usable

    def name(self, pair: Pair, facet: Mapping[str, Any]) -> str:
        return _pair_title(pair, self.labels) + "".join(f", {k}={value_label(v)}" for k, v in facet.items())


def _heatmap(plot: _Plot, metric: str, unit: str, label: str) -> Any:
    """The metric over two swept fields: one panel per (facet, pair), one colour scale for all."""
    from ..plotting import grid_figure

    ax, ay = plot.ax, plot.ay
    assert ay is not None
    panels = []
    for facet in plot.facets:
        for pair in plot.usable(metric):
            z = np.array(
                [
                    [
                        _mean_over_seeds(plot.grid, plot.rows, metric, {**facet, ax.name: xv, ay.name: yv}, pair)
                        for xv in ax.values
                    ]
                    for yv in ay.values
                ]
            )
            panels.append((plot.name(pair, facet), z))
    panels = panels[: plot.max_panels]
    finite = np.concatenate([p[1][np.isfinite(p[1])] for p in panels]) if panels else np.array([])
    zmin = float(finite.min()) if finite.size else 0.0
    zmax = float(finite.max()) if finite.size else 1.0
    scale = "RdYlGn_r" if metric in _LOWER_IS_BETTER or metric.startswith("rmse") else "Viridis"
    return grid_figure(
        ax.title,
        [_tick(v) for v in ax.values],
        ay.title,
        [_tick(v) for v in ay.values],
        [(t, z, ".3g", scale, zmin, zmax) for t, z in panels],
        f"{plot.grid.name}: {label}" + (f" ({unit})" if unit else ""),
        plot.note,
    )


def _lines(plot: _Plot, metric: str, unit: str, label: str) -> Any:
    """The metric over one swept field: one line per (facet, pair)."""
    import plotly.graph_objects as go

    from ..style import BASELINE_DASH, COLORS, DASH

    ax = plot.ax
    fig = go.Figure()
    xs = [float(v) if ax.numeric else value_label(v) for v in ax.values]
    for facet in plot.facets:
        for pair in plot.usable(metric):
            ys = [_mean_over_seeds(plot.grid, plot.rows, metric, {**facet, ax.name: xv}, pair) for xv in ax.values]
            f, m = pair
            fig.add_trace(
                go.Scatter(
                    x=xs,
                    y=ys,
                    mode="lines+markers",
                    name=plot.name(pair, facet),
                    line={
                        "color": COLORS.get(f, "#333"),
                        # a baseline detector (no model): its own line style, as on the dashboard
                        "dash": BASELINE_DASH[f] if m is None and f in BASELINE_DASH else DASH.get(m or "", "solid"),
                    },
                )
            )
    fig.update_layout(
        title={"text": f"{plot.grid.name}: {label}<br><sup>{plot.note}</sup>", "x": 0.01},
        template="plotly_white",
        width=1100,
        height=620,
        xaxis={"title": ax.title, "type": "log" if ax.log else ("linear" if ax.numeric else "category")},
        yaxis={"title": f"{label}" + (f" ({unit})" if unit else "")},
    )
    return fig


def figures(
    grid: Grid,
    rows: Sequence[Mapping[str, Any]],
    *,
    metrics: Sequence[str] = DEFAULT_METRICS,
    x: str | None = None,
    y: str | None = None,
    max_panels: int = 24,
) -> list[tuple[str, Any]]:
    """Plotly figures (name, figure): for each metric a heatmap over two swept fields (one panel
    per filter/model and per combination of the other swept fields), or lines over one field.
    Values are the cell means over trials, averaged over seeds when seed is swept."""
    known = {**METRICS, **MAP_METRICS} if len(table_metrics(grid)) > len(METRICS) else dict(METRICS)
    for m in metrics:
        if m not in known:
            raise ConfigError([("metric", f"unknown metric {m!r}; allowed: {', '.join(known)}")])
    ax, ay = plot_axes(grid, x, y)
    if ax is None:
        return []
    plot = _Plot(grid, rows, ax, ay, max_panels)
    out: list[tuple[str, Any]] = []
    for metric in metrics:
        unit, label = known[metric]
        if ay is not None:
            out.append((f"heatmap_{metric}", _heatmap(plot, metric, unit, label)))
        else:
            out.append((f"lines_{metric}", _lines(plot, metric, unit, label)))
    return out
