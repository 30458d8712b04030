"""Metrics of tracking, contact prediction and the map, computed online, block by block.

Each metric is one small class (:class:`Metric`: its name, SI unit, label, what it needs of a run,
``update`` and ``result``; the docstring is its description), registered by name in
:data:`REGISTRY`. :class:`MetricAccumulator` feeds a filter's per-step outputs to every registered
metric as they are produced, so a batch run needs no history; :func:`summarize` reduces trials to
mean / std / 10-50-90 % quantiles. Every metric is per trial; with rows r = 1 … K, θ the detection
threshold and W the event window (``event_window``). The families:

- :mod:`~csfilter.metrics.tracking`: ``rmse_pos_pre``, ``rmse_vel_pre``, ``rmse_pos``, ``rmse_obs``;
- :mod:`~csfilter.metrics.events`: every touch-down and lift-off matched to a crossing within ±W
  (``touch_*``, ``lift_*``, ``false_touch_rate``, ``false_lift_rate``);
- :mod:`~csfilter.metrics.contact`: the confidence against the true contact flag row by row
  (``state_accuracy``, ``post_confidence``, ``off_confidence``, ``brier``, ``tv_confidence``,
  ``false_alarm``) and the first-onset metrics (``detection_delay``, ``false_alarm_any``,
  ``false_alarm_lead``, ``drops``);
- :mod:`~csfilter.metrics.diagnostics`: ``resamples``, ``resets``, ``lost``, ``min_ess``, ``final_unique``;
- :mod:`~csfilter.metrics.map`: with the wall estimated, its (and K's, C's) posterior against the
  truth (:data:`MAP_METRICS`).

A metric that needs a truth the scenario lacks is NaN. A new metric is one class with ``@metric``
in its family's module (or :func:`register` from a plug-in): the run's JSON, the CLI's table (with
a ``column``), the REST schema and the dashboard's table pick it up from the registry.
"""

from __future__ import annotations

import numpy as np

from .._types import F64

# isort: off
# the families register their metrics on import, in this order (the order of every listing)
from . import tracking as tracking
from . import events as events
from . import contact as contact
from . import diagnostics as diagnostics
from . import map as map

# isort: on
from .accumulate import Block, MetricAccumulator, RunState, ratio, seq_add
from .declare import (
    KALMAN_METRICS,
    MAP_METRICS,
    METRICS,
    NEEDS,
    REGISTRY,
    TABLES,
    Column,
    Metric,
    map_metric_names,
    metric,
    register,
    shown,
)
from .map import map_truth
from .matcher import EventMatcher
from .trialwise import TRIALWISE_FLUSH_BYTES, TrialwiseAccumulator

__all__ = [
    "KALMAN_METRICS",
    "MAP_METRICS",
    "METRICS",
    "NEEDS",
    "REGISTRY",
    "TABLES",
    "TRIALWISE_FLUSH_BYTES",
    "Block",
    "Column",
    "EventMatcher",
    "Metric",
    "MetricAccumulator",
    "RunState",
    "TrialwiseAccumulator",
    "map_metric_names",
    "map_truth",
    "metric",
    "ratio",
    "register",
    "seq_add",
    "shown",
    "summarize",
]


def summarize(values: F64) -> dict[str, float | int | None]:
    """mean, std, p10, p50, p90 over the finite values and their count ``n`` (None if none)."""
    v = np.asarray(values, np.float64)
    v = v[np.isfinite(v)]
    if v.size == 0:
        return {"mean": None, "std": None, "p10": None, "p50": None, "p90": None, "n": 0}
    q = np.quantile(v, [0.1, 0.5, 0.9])
    return {
        "mean": float(v.mean()),
        "std": float(v.std(ddof=1)) if v.size > 1 else 0.0,
        "p10": float(q[0]),
        "p50": float(q[1]),
        "p90": float(q[2]),
        "n": int(v.size),
    }
