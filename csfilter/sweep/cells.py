"""Running cells: one cell's run and record, the executors that run many, and :func:`run_cells`.

*Where* cells run is not this module's concern: :func:`run_cells` takes an executor (by default
:func:`run_locally`: one after the other, in this process); the job system of the web app
supplies one that runs each cell as a task on a Dask cluster. Cells are deterministic for their
config, so a cell's record is the same whichever executor, machine or worker count ran it.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from .._types import F64
from ..params import RunConfig
from ..runner import RunResult, Stepper
from .cache import CellCache
from .grid import Cell, cell_key, cell_work

__all__ = [
    "Executor",
    "SweepOutcome",
    "distinct_at_onset",
    "result_from_record",
    "run_cell",
    "run_cells",
    "run_locally",
]


def run_cell(
    config: RunConfig,
    *,
    should_stop: Callable[[], bool] | None = None,
    progress: Callable[[float], None] | None = None,
    count_distinct: bool = False,
    keep_traces: bool = False,
) -> dict[str, Any]:
    """Run one cell and return its record: ``RunResult.to_json()`` (metrics only) plus ``key``
    and ``particle_steps`` (and ``distinct_at_onset`` with ``count_distinct``; ``trace_arrays``
    with ``keep_traces``, see :class:`Cell`). Raises :class:`~csfilter.runner.Cancelled` if
    ``should_stop`` says so."""
    cfg = config if keep_traces or config.traces == "none" else config.replace(traces="none")
    t0 = time.perf_counter()
    diversity = distinct_at_onset(cfg) if count_distinct else None
    result = Stepper(cfg).run(progress=progress, should_stop=should_stop)
    doc = dataclasses.replace(result, traces={}).to_json()  # the record's JSON part: metrics only
    if keep_traces and result.traces:
        doc["trace_arrays"] = result.traces
    doc["key"] = cell_key(cfg, count_distinct)
    doc["particle_steps"] = cell_work(cfg)
    if diversity is not None:
        doc["distinct_at_onset"] = {pair: {k: v.tolist() for k, v in d.items()} for pair, d in diversity.items()}
    doc["cell_s"] = time.perf_counter() - t0  # wall time of the whole cell, set-up included
    return doc


def distinct_at_onset(config: RunConfig) -> dict[str, dict[str, F64]]:
    """SIR's particle diversity on the last row before the true onset, per SIR pair ("sir/rigid"):
    ``distinct`` (distinct particle states) and ``lineages`` (initial particles that still have a
    descendant), each (trials,). Empty without SIR or without an onset after row 1.

    A second, SIR-only session (each pair has its own random streams, so SIR's particles are those
    of the full run) stops on that row. SIR's transition is deterministic, so copies made by
    resampling never separate again. A state is (x, v, δ_prev): particles pinned at a rigid wall
    share x but are counted once only if their whole state agrees.
    """
    from ..scenario import simulate

    onset = simulate(config.params, 1, config.seed).onset_row
    if onset is None or onset <= 1 or "sir" not in config.filters:
        return {}
    sir = Stepper(config.replace(filters=["sir"], kalman=False, traces="none"))
    sir.advance(onset - 1)
    out: dict[str, dict[str, F64]] = {}
    for (f, m), pf in sir.filters.items():
        states = np.stack([pf.x, pf.v, pf.penetration_prev], axis=-1)
        out[f"{f}/{m}"] = {
            "distinct": np.array([float(np.unique(states[i], axis=0).shape[0]) for i in range(pf.trials)]),
            "lineages": np.array([float(np.unique(pf.lineage[i]).size) for i in range(pf.trials)]),
        }
    return out


def result_from_record(record: Mapping[str, Any]) -> RunResult:
    """The :class:`~csfilter.runner.RunResult` that a cell's record was made from (with its traces
    where the record carries them): ``result_from_record(r).to_json()`` equals ``r`` (every
    per-trial value round-trips exactly)."""
    cfg = RunConfig.from_dict(record["config"])
    sc = record["scenario"]

    def arr(values: Sequence[float | None]) -> F64:
        return np.array([math.nan if v is None else float(v) for v in values], np.float64)

    metrics = {}
    for f, m in cfg.pairs:
        metrics[(f, m)] = {k: arr(v) for k, v in record["per_trial"][f"{f}/{m}"].items()}
    kalman = record["per_trial"].get("kalman")
    baselines = record.get("baselines", {})
    return RunResult(
        config=cfg,
        source=str(sc["source"]),
        steps_done=int(sc["steps"]),
        dt=float(sc["dt"]),
        trials=int(sc["trials"]),
        onset_time=sc["onset_time"],
        has_truth=bool(sc["has_truth"]),
        has_contact=bool(sc["has_contact"]),
        metrics=metrics,
        kalman_metrics=None if kalman is None else {k: arr(v) for k, v in kalman.items()},
        traces=record.get("trace_arrays") or {},
        elapsed_s=float(record["elapsed_s"]),
        baseline_metrics={
            n: {k: arr(v) for k, v in record["per_trial"][n].items()} for n in baselines.get("names", [])
        },
        baselines=baselines,
        scores=record.get("scores", {}),
        wall_motion=record.get("wall_motion", {}),
        warnings=list(record.get("warnings", [])),
    )


# An executor runs cells and yields (cell, record) as each finishes, in any order; a failed cell
# yields (cell, the exception). It must run every cell it is given exactly once to completion.
Executor = Callable[[Sequence[Cell]], Iterable[tuple[Cell, "dict[str, Any] | BaseException"]]]


def run_locally(cells: Sequence[Cell]) -> Iterator[tuple[Cell, dict[str, Any] | BaseException]]:
    """The default executor: every cell in turn, in this process."""
    for c in cells:
        try:
            yield c, run_cell(c.config, count_distinct=c.count_distinct, keep_traces=c.keep_traces)
        except Exception as e:  # one bad cell does not lose the others
            yield c, e


@dataclass
class SweepOutcome:
    """What :func:`run_cells` did: a record (or an error) per cell, in cell order."""

    records: list[dict[str, Any] | None]
    errors: dict[int, str]
    cached: int
    computed: int
    elapsed_s: float

    @property
    def complete(self) -> bool:
        return not self.errors and all(r is not None for r in self.records)


def run_cells(
    cells: Sequence[Cell],
    *,
    execute: Executor | None = None,
    cache: CellCache | None = None,
    on_record: Callable[[Cell, dict[str, Any] | None, str | None, bool], None] | None = None,
) -> SweepOutcome:
    """Every cell's record: from ``cache`` where present, else computed by ``execute`` (default
    :func:`run_locally`) and written to ``cache`` as it arrives. ``on_record(cell, record, error,
    cached)`` is called once per cell. A cell that several cells share (the same key) runs once."""
    t0 = time.perf_counter()
    records: list[dict[str, Any] | None] = [None] * len(cells)
    errors: dict[int, str] = {}
    todo: dict[str, list[int]] = {}  # key → positions in ``cells`` of the cells with that config
    cached = 0
    for i, c in enumerate(cells):
        hit = cache.get(c) if cache is not None and not c.keep_traces else None
        if hit is not None:
            records[i] = hit
            cached += 1
            if on_record is not None:
                on_record(c, hit, None, True)
        else:
            todo.setdefault(c.key, []).append(i)
    computed = 0
    runner = execute or run_locally
    for cell, rec in runner([cells[group[0]] for group in todo.values()]):
        for i in todo.get(cell.key, []):
            c = cells[i]
            if isinstance(rec, BaseException):
                errors[i] = f"{type(rec).__name__}: {rec}"
                if on_record is not None:
                    on_record(c, None, errors[i], False)
                continue
            records[i] = rec
            if on_record is not None:
                on_record(c, rec, None, False)
        if not isinstance(rec, BaseException):
            computed += 1
            if cache is not None and "trace_arrays" not in rec:
                cache.put(rec)
    return SweepOutcome(records, errors, cached, computed, time.perf_counter() - t0)
