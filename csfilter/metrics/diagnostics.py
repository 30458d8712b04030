"""A particle filter's step diagnostics, counted over the run."""

from __future__ import annotations

import numpy as np

from .._types import F64
from .accumulate import Block, RunState
from .declare import Metric, metric

__all__ = ["FinalUnique", "Lost", "MinEss", "Resamples", "Resets"]


class _Count(Metric):
    """Steps flagged in the output ``field``, counted per trial."""

    field = "resampled"
    needs = ("particles",)

    def __init__(self, run: RunState) -> None:
        super().__init__(run)
        self.count = np.zeros(run.trials)

    def update(self, b: Block) -> None:
        self.count += b.out[self.field].sum(axis=1)

    def result(self) -> F64:
        return self.count.copy()

    def absent(self) -> F64:
        return np.zeros(self.run.trials)  # none counted (a filter without these diagnostics)


@metric
class Resamples(_Count):
    """Steps at which the filter resampled."""

    name, unit, label = "resamples", "", "resampling steps"


@metric
class Resets(_Count):
    """Steps at which every weight vanished and the weights were reset."""

    name, unit, label, field = "resets", "", "weight resets (all weights vanished)", "reset"


@metric
class Lost(_Count):
    """Steps at which every particle's likelihood was below the float64 range."""

    name, unit, label, field = "lost", "", "steps with every likelihood below float64 range", "lost"


@metric
class MinEss(Metric):
    """The smallest effective sample size over the run."""

    name, unit, label = "min_ess", "", "smallest ESS"
    needs = ("particles",)

    def __init__(self, run: RunState) -> None:
        super().__init__(run)
        self.low = np.full(run.trials, np.inf)

    def update(self, b: Block) -> None:
        self.low = np.minimum(self.low, b.out["ess"].min(axis=1))

    def result(self) -> F64:
        return np.where(np.isfinite(self.low), self.low, np.nan)


@metric
class FinalUnique(Metric):
    """Distinct lineages at the last row: initial particles that still have a descendant (SIR,
    whose transition is deterministic: distinct particles)."""

    name, unit, label = "final_unique", "", "distinct lineages at the end (SIR: distinct particles)"
    needs = ("particles",)

    def __init__(self, run: RunState) -> None:
        super().__init__(run)
        self.last = np.full(run.trials, np.nan)

    def update(self, b: Block) -> None:
        self.last = b.out["unique"][:, -1].astype(np.float64)

    def result(self) -> F64:
        return self.last.copy()
