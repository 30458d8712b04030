"""Plotly figure builders for the paper reproduction (``csfilter reproduce``).

Each builder takes a finished :class:`~csfilter.runner.RunResult` (or sweep table) and returns a
``plotly.graph_objects.Figure``; :func:`csfilter.plotting.write_figure` saves it as HTML that opens
offline (the plotly.js bundle is one local ``plotly.min.js`` next to the HTML files, never a CDN)
and :func:`write_pngs`, when a Chromium-based browser is available to kaleido, as PNG. The layout
they share with the sweep figures, and the grid heatmap, are in :mod:`csfilter.plotting`. By family:
over time (:mod:`~csfilter.paper.figures.traces`: Figs. 3–8), over parameters
(:mod:`~csfilter.paper.figures.sweeps`: sweeps and the claims' regions), the map
(:mod:`~csfilter.paper.figures.maps`), and the PNGs (:mod:`~csfilter.paper.figures.png`).

Conventions shared with the dashboard (:mod:`csfilter.style`): one colour per filter, the
contact model is the line style of the mean (rigid solid, compliant dashed); the single run
(trial 0, as the paper plots it) is dotted and thinner; the 10–90 % band over trials is the
filter's colour, translucent; the true contact onset is a vertical line in ``COLORS["onset"]``.
"""

from __future__ import annotations

from .maps import map_error_figure, map_figure, map_summary_figure
from .png import find_browser, write_pngs
from .sweeps import VERDICT_LEVEL, region_figure, sweep_figure
from .traces import confidence_figure, tracking_figure

__all__ = [
    "VERDICT_LEVEL",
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
