"""The benchmark's implementations and agreement check, under their former import path.

They live in :mod:`csfilter.bench.peers` and :mod:`csfilter.bench.agreement`; scripts that
import ``csfilter._bench_peers`` keep working.
"""

from __future__ import annotations

from .bench.agreement import (
    QUANTITIES,
    Agreement,
    Reference,
    Runs,
    csfilter_runs,
    csfilter_traces,
    runs_of,
    statistic,
    traces,
    variance_ratio,
)
from .bench.peers import (
    IMPLEMENTATIONS,
    PEERS,
    REFERENCE,
    Csfilter,
    CsfilterPerStep,
    FilterPy,
    Implementation,
    NumpyReference,
    Particles,
    PFilter,
    Problem,
    StoneSoup,
    available,
    make_problem,
    rigid_nipf_move,
)

__all__ = [
    "IMPLEMENTATIONS",
    "PEERS",
    "QUANTITIES",
    "REFERENCE",
    "Agreement",
    "Csfilter",
    "CsfilterPerStep",
    "FilterPy",
    "Implementation",
    "NumpyReference",
    "PFilter",
    "Particles",
    "Problem",
    "Reference",
    "Runs",
    "StoneSoup",
    "available",
    "csfilter_runs",
    "csfilter_traces",
    "make_problem",
    "rigid_nipf_move",
    "runs_of",
    "statistic",
    "traces",
    "variance_ratio",
]
