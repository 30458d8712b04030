"""Contact events, every one of them, in both directions: recall, precision, delays, false events.

The true events of each direction are matched to the filter's crossings within ±W by one
:class:`~csfilter.metrics.matcher.EventMatcher` per direction, which the metrics of a pair share
(:attr:`~csfilter.metrics.accumulate.RunState.touch`, ``.lift``).
"""

from __future__ import annotations

from .._types import F64
from .declare import Metric, metric

__all__ = [
    "FalseLiftRate",
    "FalseTouchRate",
    "LiftDelayMean",
    "LiftDelayMedian",
    "LiftEvents",
    "LiftPrecision",
    "LiftRecall",
    "TouchDelayMean",
    "TouchDelayMedian",
    "TouchEvents",
    "TouchPrecision",
    "TouchRecall",
]


class _Event(Metric):
    """One field of a direction's matcher result (``direction``, ``field``)."""

    direction = "touch"
    field = "events"
    needs = ("contact",)

    def result(self) -> F64:
        return self.run.events(self.direction)[self.field]


@metric
class TouchEvents(_Event):
    """True touch-downs: rows where the true contact flag turns on."""

    name, unit, label = "touch_events", "", "true touch-downs"


@metric
class TouchRecall(_Event):
    """Fraction of the true touch-downs matched by a crossing within ±W (NaN without events)."""

    name, unit, label, field = "touch_recall", "", "touch-downs detected within the window (recall)", "recall"


@metric
class TouchPrecision(_Event):
    """Fraction of the filter's touch-down crossings matched to a true touch-down (NaN without crossings)."""

    name, unit, label = "touch_precision", "", "touch-down crossings matching a true touch-down (precision)"
    field = "precision"


@metric
class TouchDelayMean(_Event):
    """Mean signed delay of the matched touch-down crossings after their events (negative: early)."""

    name, unit, label = "touch_delay_mean", "s", "mean delay of detected touch-downs (negative: early)"
    field = "delay_mean"


@metric
class TouchDelayMedian(_Event):
    """Median signed delay of the matched touch-down crossings after their events (negative: early)."""

    name, unit, label = "touch_delay_median", "s", "median delay of detected touch-downs (negative: early)"
    field = "delay_median"


@metric
class LiftEvents(_Event):
    """True lift-offs: rows where the true contact flag turns off."""

    name, unit, label, direction = "lift_events", "", "true lift-offs", "lift"


@metric
class LiftRecall(_Event):
    """Fraction of the true lift-offs matched by a crossing within ±W (NaN without events)."""

    name, unit, label = "lift_recall", "", "lift-offs detected within the window (recall)"
    direction, field = "lift", "recall"


@metric
class LiftPrecision(_Event):
    """Fraction of the filter's lift-off crossings matched to a true lift-off (NaN without crossings)."""

    name, unit, label = "lift_precision", "", "lift-off crossings matching a true lift-off (precision)"
    direction, field = "lift", "precision"


@metric
class LiftDelayMean(_Event):
    """Mean signed delay of the matched lift-off crossings after their events (negative: early)."""

    name, unit, label = "lift_delay_mean", "s", "mean delay of detected lift-offs (negative: early)"
    direction, field = "lift", "delay_mean"


@metric
class LiftDelayMedian(_Event):
    """Median signed delay of the matched lift-off crossings after their events (negative: early)."""

    name, unit, label = "lift_delay_median", "s", "median delay of detected lift-offs (negative: early)"
    direction, field = "lift", "delay_median"


@metric
class FalseTouchRate(Metric):
    """Unmatched touch-down crossings at rows truly out of contact, per second out of contact: false
    contacts, each spurious "contact" episode counted once (its closing crossing is not)."""

    name, unit, label = "false_touch_rate", "1/s", "false touch-downs per second out of contact"
    needs = ("contact",)

    def result(self) -> F64:
        t_out = (self.run.judged - self.run.in_contact) * self.run.dt
        return self.run.events("touch")["false_out"] / t_out if t_out > 0 else self.run.nan()


@metric
class FalseLiftRate(Metric):
    """Unmatched lift-off crossings at rows truly in contact, per second in contact: false releases."""

    name, unit, label = "false_lift_rate", "1/s", "false lift-offs per second in contact"
    needs = ("contact",)

    def result(self) -> F64:
        t_in = self.run.in_contact * self.run.dt
        return self.run.events("lift")["false_in"] / t_in if t_in > 0 else self.run.nan()
