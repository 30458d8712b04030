"""The baselines of one run: tuned once, then stepped beside the filters on the same rows.

A :class:`Bank` tunes the run's detectors (:mod:`csfilter.baselines.tuning`; on unscored trials
for a simulated world, in-sample on a recorded one), makes their lanes over the run's trials and,
block by block, steps them and feeds their outputs to the same
:class:`~csfilter.metrics.MetricAccumulator` the filters' go to (a binary detector's 0/1
confidence read at 0.5, the IMM's probability at the run's detection threshold) and to a
:class:`~csfilter.scores.Scorer` over the detector's ROC grid.
"""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .._types import F64
from ..metrics import METRICS, MetricAccumulator, TrialwiseAccumulator
from ..params import RunConfig
from ..scores import Scorer, TrialwiseScorer
from . import BASELINES
from .tuning import Tuning, metric_threshold, recorded_data, tune

__all__ = ["BASELINE_FIELDS", "BASELINE_METRICS", "Bank"]

BASELINE_FIELDS: tuple[str, ...] = ("confidence", "score", "mean_x", "mean_v")
"""A baseline's per-step trace fields: its confidence, its score (the margin to its threshold, in its
own unit), its position and velocity estimates (NaN for a detector without them)."""
BASELINE_METRICS: tuple[str, ...] = tuple(
    k for k in METRICS if k not in ("resamples", "resets", "lost", "min_ess", "final_unique")
)
"""The metrics a baseline reports: every metric but the particle filters' diagnostics."""


class Bank:
    """The detectors ``config.baselines`` over ``trials`` trials of the run on ``scenario``.

    ``simulated``: whether the scenario is simulated from a config (then the tuning runs on
    unscored trials of the same world, from ``world`` and ``seed``); otherwise the scenario's
    rows are read once here to tune in-sample.
    """

    def __init__(
        self,
        config: RunConfig,
        scenario: Any,
        trials: int,
        *,
        simulated: bool,
        world: Any = None,
        seed: int | None = None,
    ):
        p = config.params
        self.names = tuple(config.baselines)
        self.trials = trials
        self.elapsed = 0.0
        given = {n: config.given(n) for n in self.names}
        recorded = None
        if not simulated and self.names:
            rows = scenario.stream().take(scenario.steps + 1)
            recorded = recorded_data(rows.obs, rows.reading, rows.true_contact, scenario.dt)
        t0 = time.perf_counter()
        self.tuning: Tuning = tune(
            p, not config.estimates_wall, self.names, given, seed=seed, world=world, recorded=recorded
        )
        self.setup_s = time.perf_counter() - t0
        ctx = self.tuning.context
        window = math.floor(p.event_window / p.dt + 1e-9)
        self.lanes = {}
        self.scorers: dict[str, Scorer] = {}
        # The detectors that read their confidence at the same threshold share one accumulator, each
        # its own block of rows in it (the accumulator's metrics are per row, so each detector's are
        # exactly what an accumulator of its own would give, at a fraction of the calls).
        self._groups: dict[float, list[str]] = {}
        for n in self.names:
            self._groups.setdefault(metric_threshold(BASELINES[n], ctx), []).append(n)
        # where each trial has its own truth (a MuJoCo world), each is scored against it
        varies = bool(getattr(scenario, "varies_by_trial", False))
        acc = TrialwiseAccumulator if varies else MetricAccumulator
        scorer = TrialwiseScorer if varies else Scorer
        self.metrics: dict[float, MetricAccumulator | TrialwiseAccumulator] = {
            thr: acc(trials * len(names), p.dt, thr, p.event_window) for thr, names in self._groups.items()
        }
        self.grids: dict[str, F64] = {}
        for n in self.names:
            det = BASELINES[n]
            settings = self.tuning.detectors[n].settings
            grid = det.roc_grid(settings, ctx)
            used = int(np.flatnonzero(grid == det.used_value(settings, ctx))[0])
            self.grids[n] = grid
            self.lanes[n] = det.lane(settings, ctx, trials, grid)
            self.scorers[n] = scorer(
                trials,
                p.dt,
                window,
                grid,
                used,
                name=det.roc_knob,
                unit=det.roc_unit,
            )

    def initialize(self, obs0: F64, reading0: F64) -> None:
        for lane in self.lanes.values():
            lane.initialize(obs0, reading0)

    def step(
        self,
        rows: NDArray[np.int64],
        reading: F64,
        obs: F64,
        true_x: F64 | None,
        true_v: F64 | None,
        true_contact: NDArray[np.bool_] | None,
    ) -> dict[str, F64]:
        """One block (the filters' inputs: reading r_{k−1}, obs o_k, (trials, S)): each detector's
        outputs, name → (trials, S, len(BASELINE_FIELDS))."""
        t0 = time.perf_counter()
        out: dict[str, F64] = {}
        nan = np.full(reading.shape, np.nan)
        for n, lane in self.lanes.items():
            lo = lane.step(reading, obs)
            block = np.empty((*reading.shape, len(BASELINE_FIELDS)))
            block[..., 0] = lo.confidence
            block[..., 1] = lo.score
            block[..., 2] = nan if lo.mean_x is None else lo.mean_x
            block[..., 3] = nan if lo.mean_v is None else lo.mean_v
            if true_contact is not None and lo.roc is not None:
                self.scorers[n].update(rows, lo.roc, true_contact, lo.confidence)
            out[n] = block
        for thr, names in self._groups.items():
            stacked = np.concatenate([out[n] for n in names], axis=0)  # (detectors × trials, S, fields)
            fields = {"confidence": stacked[..., 0], "mean_x": stacked[..., 2], "mean_v": stacked[..., 3]}
            truth = [
                a if a is None or a.ndim == 1 else np.tile(a, (len(names), 1)) for a in (true_x, true_v, true_contact)
            ]
            self.metrics[thr].update(rows, fields, np.tile(obs, (len(names), 1)), *truth)
        self.elapsed += time.perf_counter() - t0
        return out

    def metric_results(self) -> dict[str, dict[str, F64]]:
        """Detector name → metric → (trials,) (BASELINE_METRICS; the tracking ones NaN for a
        detector without a position estimate)."""
        out = {}
        for thr, names in self._groups.items():
            r = self.metrics[thr].result()
            for j, n in enumerate(names):
                rows = slice(j * self.trials, (j + 1) * self.trials)
                out[n] = {k: r[k][rows].copy() for k in BASELINE_METRICS}
        return {n: out[n] for n in self.names}

    def info(self) -> dict[str, Any]:
        """The result's ``baselines`` section: each detector's label, settings and how they were
        chosen, its ROC knob and where the metrics read it, and the tuning's data and objective."""
        ctx = self.tuning.context
        dets = {}
        for n in self.names:
            det = BASELINES[n]
            t = self.tuning.detectors[n]
            dets[n] = {
                "label": det.label,
                "description": det.description,
                "binary": det.binary,
                "knobs": {k.name: {"unit": k.unit, "label": k.label, "tuned": k.tuned} for k in det.knobs},
                **t.to_json(),
                "metric_threshold": metric_threshold(det, ctx),
                "roc": {"knob": det.roc_knob, "unit": det.roc_unit, "used": det.used_value(t.settings, ctx)},
            }
        return {
            "names": list(self.names),
            "fields": list(BASELINE_FIELDS),
            "detectors": dets,
            "tuning": self.tuning.to_json(),
        }
