"""The detectors a practitioner tries first, run beside the filters in every result.

One module per detector, each one :class:`~csfilter.baselines.base.Baseline` declaration:

- :mod:`~csfilter.baselines.position`: a position threshold against the wall (or its estimate);
- :mod:`~csfilter.baselines.force`: a threshold on the F/T reading;
- :mod:`~csfilter.baselines.cusum`: Page's CUSUM test on the F/T reading, a two-state machine
  that detects touch-downs and lift-offs;
- :mod:`~csfilter.baselines.imm`: an IMM filter with a free and a held mode.

:data:`BASELINES` is the registry (the run field ``baselines`` takes its names; a plug-in adds
one with :func:`register`). Their tuning on trials that are never scored is
:mod:`csfilter.baselines.tuning`, and :mod:`csfilter.baselines.bank` runs them in a
:class:`~csfilter.runner.Stepper`. This package's modules import nothing of the parameter
schema, which lists the detectors.
"""

from __future__ import annotations

from .._types import Names
from .base import Baseline, Context, Knob, Lane, LaneOut, TuneData
from .cusum import Cusum
from .force import ForceThreshold
from .imm import Imm
from .position import PositionThreshold

__all__ = [
    "BASELINES",
    "BASELINE_NAMES",
    "Baseline",
    "Context",
    "Knob",
    "Lane",
    "LaneOut",
    "TuneData",
    "register",
]

BASELINES: dict[str, Baseline] = {b.name: b for b in (PositionThreshold(), ForceThreshold(), Cusum(), Imm())}
"""Every registered detector, in the order results list them."""

BASELINE_NAMES = Names(BASELINES)
"""The names the run field ``baselines`` accepts (a live view: it grows with :func:`register`)."""


def register(baseline: Baseline) -> Baseline:
    """Add a detector (a plug-in's or a test's). The same class again is a no-op; another one under
    a taken name, or a name a filter or the Kalman baseline has, is refused."""
    from ..variants import NAMES

    have = BASELINES.get(baseline.name)
    if have is not None and type(have) is not type(baseline):
        raise ValueError(f"a different baseline is already registered as {baseline.name!r}")
    if baseline.name in NAMES or baseline.name == "kalman" or "/" in baseline.name:
        raise ValueError(f"{baseline.name!r} cannot name a baseline: results key it beside the filters")
    BASELINES[baseline.name] = baseline
    return baseline
