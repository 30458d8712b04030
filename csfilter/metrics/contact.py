"""Contact prediction: the confidence against the true contact flag, and the first onset.

With θ the detection threshold and W the event window: ``state_accuracy``, the confidences in and
out of contact, the Brier score and the total variation judge every row; ``detection_delay``,
``false_alarm_any``, ``false_alarm_lead`` and ``drops`` keep their original definitions, which look
only at the first true onset and its first crossing (the shared
:attr:`~csfilter.metrics.accumulate.RunState.detect_row` and ``alarm_row``).
"""

from __future__ import annotations

import numpy as np

from .._types import F64
from .accumulate import Block, RunState, ratio, seq_add
from .declare import Column, Metric, metric

__all__ = [
    "Brier",
    "DetectionDelay",
    "Drops",
    "FalseAlarm",
    "FalseAlarmAny",
    "FalseAlarmLead",
    "OffConfidence",
    "PostConfidence",
    "StateAccuracy",
    "TvConfidence",
]


class _Sum(Metric):
    """A per-trial sum over the judged rows, strictly left to right (:func:`seq_add`)."""

    needs = ("contact",)

    def __init__(self, run: RunState) -> None:
        super().__init__(run)
        self.total = np.zeros(run.trials)


@metric
class StateAccuracy(_Sum):
    """Fraction of the rows where the detected state (confidence ≥ θ) equals the true one."""

    name, unit, label = "state_accuracy", "", "fraction of steps with the right contact state"

    def update(self, b: Block) -> None:
        self.total += np.sum(b.above == b.flag, axis=1)

    def result(self) -> F64:
        return self.total / self.run.judged


@metric
class PostConfidence(_Sum):
    """Mean confidence over the rows truly in contact (1 is ideal; read with the confidence off
    contact: a filter that always says "contact" has 1 here)."""

    name, unit, label = "post_confidence", "", "mean confidence while in contact"
    column = Column("run", "confidence in contact")

    def update(self, b: Block) -> None:
        self.total = seq_add(self.total, np.where(b.flag, b.conf, 0.0))

    def result(self) -> F64:
        return ratio(self.total, self.run.in_contact) if self.run.onset is not None else self.run.nan()


@metric
class OffConfidence(_Sum):
    """Mean confidence over the rows truly out of contact (0 is ideal)."""

    name, unit, label = "off_confidence", "", "mean confidence while out of contact"
    column = Column("run", "confidence off contact")

    def update(self, b: Block) -> None:
        self.total = seq_add(self.total, np.where(b.flag, 0.0, b.conf))

    def result(self) -> F64:
        return ratio(self.total, self.run.judged - self.run.in_contact)


@metric
class FalseAlarm(Metric):
    """1 if the confidence reached θ more than W before the first onset, else 0 (a crossing within
    the window is an early detection, not a false alarm; without any true contact every crossing
    is one)."""

    name, unit, label = "false_alarm", "", "alarm more than the event window before the onset (fraction of trials)"
    needs = ("contact",)
    column = Column("run", "false alarms", 100.0, "%")

    def result(self) -> F64:
        run = self.run
        alarmed = run.alarm_row >= 0
        # the first crossing is the earliest: an alarm more than W early exists iff it is one
        early = alarmed if run.onset is None else alarmed & (run.onset - run.alarm_row > run.window_rows)
        return early.astype(np.float64)


@metric
class Brier(_Sum):
    """Mean squared difference of the confidence and the true contact flag (calibration; 0 is
    perfect, 0.25 is a constant ½)."""

    name, unit, label = "brier", "", "Brier score of the contact confidence"

    def update(self, b: Block) -> None:
        d = b.conf - b.flag
        self.total = seq_add(self.total, d * d)

    def result(self) -> F64:
        return self.total / self.run.judged


@metric
class TvConfidence(_Sum):
    """Total variation of the confidence over the run, Σ|c_r − c_{r−1}|."""

    name, unit, label = "tv_confidence", "", "total variation of the confidence, Σ|Δc|"

    def update(self, b: Block) -> None:
        step = np.abs(b.conf - b.prev_conf)
        self.total = seq_add(self.total, np.where(np.isfinite(step), step, 0.0))

    def result(self) -> F64:
        return self.total.copy()


@metric
class DetectionDelay(Metric):
    """Time from the first onset to the first row at or after it with confidence ≥ θ (NaN when
    never detected). It is 0 when an alarm raised before the onset persists, so it rewards early
    alarms; the touch-down delays do not."""

    name, unit, label = "detection_delay", "s", "first-onset detection delay"
    needs = ("contact",)
    column = Column("run", "detection delay", 1e3, "ms")

    def result(self) -> F64:
        run = self.run
        if run.onset is None:
            return run.nan()
        return np.where(run.detect_row >= 0, (run.detect_row - run.onset) * run.dt, np.nan)


@metric
class FalseAlarmAny(Metric):
    """1 if the confidence reached θ at any row before the first onset, else 0 (even a single step early)."""

    name, unit, label = "false_alarm_any", "", "first onset: any alarm before it (fraction of trials)"
    needs = ("contact",)

    def result(self) -> F64:
        return (self.run.alarm_row >= 0).astype(np.float64)


@metric
class FalseAlarmLead(Metric):
    """How long before the first onset the first crossing of θ came (NaN if none)."""

    name, unit, label = "false_alarm_lead", "s", "first onset: lead of the first early alarm"
    needs = ("contact",)

    def result(self) -> F64:
        run = self.run
        if run.onset is None:
            return run.nan()
        return np.where(run.alarm_row >= 0, (run.onset - run.alarm_row) * run.dt, np.nan)


@metric
class Drops(_Sum):
    """Times the confidence fell from ≥ θ to < θ after the first detection."""

    name, unit, label = "drops", "", "confidence drops after detection"
    column = Column("run", "drops")

    def update(self, b: Block) -> None:
        detect = self.run.detect_row[:, None]
        after = (b.rows[None, :] > detect) & (detect >= 0)
        self.total += np.sum(b.prev_above & ~b.above & after, axis=1)

    def result(self) -> F64:
        return self.total.copy()
