"""Tracking: how far the posterior mean is from the truth and from the observations."""

from __future__ import annotations

import numpy as np

from .._types import F64
from .accumulate import Block, RunState, ratio, seq_add
from .declare import Column, Metric, metric

__all__ = ["RmseObs", "RmsePos", "RmsePosPre", "RmseVelPre"]


class _PreContact(Metric):
    """RMS error of the posterior mean of ``field`` against the truth ``true`` over the rows
    before the onset (the whole run if contact never happens)."""

    field = "mean_x"
    true = "true_x"
    needs = ("truth",)

    def __init__(self, run: RunState) -> None:
        super().__init__(run)
        self.sse = np.zeros(run.trials)
        self.n = 0

    def update(self, b: Block) -> None:
        e = b.out[self.field] - getattr(b, self.true)
        self.sse = seq_add(self.sse, np.where(b.pre, e * e, 0.0))
        self.n += int(b.pre.sum())

    def result(self) -> F64:
        return np.sqrt(ratio(self.sse, self.n))


@metric
class RmsePosPre(_PreContact):
    """RMS error of the posterior mean position against the truth over the rows before the onset
    (the whole run if contact never happens)."""

    name, unit, label = "rmse_pos_pre", "m", "pre-contact position RMSE"
    column = Column("run", "RMSE before contact", 1e3, "mm")


@metric
class RmseVelPre(_PreContact):
    """RMS error of the posterior mean velocity against the truth over the rows before the onset."""

    name, unit, label = "rmse_vel_pre", "m/s", "pre-contact velocity RMSE"
    field, true = "mean_v", "true_v"


@metric
class RmsePos(Metric):
    """RMS error of the posterior mean position against the truth over the whole run."""

    name, unit, label = "rmse_pos", "m", "position RMSE, whole run"
    needs = ("truth",)

    def __init__(self, run: RunState) -> None:
        super().__init__(run)
        self.sse = np.zeros(run.trials)
        self.n = 0

    def update(self, b: Block) -> None:
        assert b.true_x is not None
        e = b.out["mean_x"] - b.true_x
        self.sse = seq_add(self.sse, e * e)
        self.n += b.rows.size

    def result(self) -> F64:
        return np.sqrt(ratio(self.sse, self.n))


@metric
class RmseObs(Metric):
    """RMS distance of the posterior mean position to the observations (needs no truth; a missing
    observation is left out)."""

    name, unit, label = "rmse_obs", "m", "RMS distance estimate to observations"
    column = Column("run", "RMS to observations", 1e3, "mm", instead_of="rmse_pos_pre")

    def __init__(self, run: RunState) -> None:
        super().__init__(run)
        self.sse = np.zeros(run.trials)
        self.n = np.zeros(run.trials)

    def update(self, b: Block) -> None:
        e = b.out["mean_x"] - b.obs
        ok = np.isfinite(e)
        self.sse = seq_add(self.sse, np.where(ok, e * e, 0.0))
        self.n += ok.sum(axis=1)

    def result(self) -> F64:
        return np.sqrt(ratio(self.sse, self.n))
