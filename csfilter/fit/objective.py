"""The objective: the particle filter's own estimate of the log-likelihood of a log, log p̂(o_1:T | θ).

Every filter writes, per step, log p̂(o_s | o_1 … o_{s−1}) = log Σ_i W_i·p(o_s | particle i) (its
``log_evidence`` output; the product of the factors is an unbiased estimate of the evidence).
Summed over the log's steps it is the log-likelihood of the positions (and, for FSPF, of the
readings) given the first row, under the parameters θ of the config. One evaluation is one
:class:`FitCell` — θ and the filter's seed — run by :func:`run_cell` through
:class:`~csfilter.runner.Stepper`, exactly as ``csfilter run --log`` runs the filter: a fitted
config gives the same figure there. Every cell of a fit uses the seeds of the fit (common random
numbers): the particle noise is then the same function of θ at every point, and differences
between points are smooth but for the jumps of resampling.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass

from ..params import ConfigError, RunConfig
from ..runner import Stepper
from ..scenario import Trajectory, TrajectoryScenario

__all__ = ["Executor", "FitCell", "cell_config", "log_likelihood", "run_cell", "run_locally"]


@dataclass(frozen=True)
class FitCell:
    """One evaluation of a fit: parameter values (schema name → value, natural units) and the
    filter's seed. ``index`` is its place in the fit's list of evaluations."""

    index: int
    values: tuple[tuple[str, float], ...]
    seed: int

    @property
    def params(self) -> dict[str, float]:
        return dict(self.values)


def cell_config(base: RunConfig, cell: FitCell) -> RunConfig:
    """The run config of ``cell``: ``base`` with the cell's values and seed (validated; raises
    :class:`~csfilter.params.ConfigError` for a point the schema refuses, e.g. an unstable K, C)."""
    return base.replace(params=cell.params, seed=cell.seed)


def log_likelihood(trajectory: Trajectory, config: RunConfig) -> float:
    """Σ_s log p̂(o_s | o_1 … o_{s−1}) of ``config``'s one filter on trial 0 of ``trajectory``, nats
    (−inf where the filter lost the log: every particle's likelihood vanished at a step)."""
    if len(config.pairs) != 1:
        raise ValueError(f"a fit runs one filter with one model; the config has {len(config.pairs)} pairs")
    stepper = Stepper(config, TrajectoryScenario(trajectory), traces="none")
    (pf,) = stepper.filters.values()
    j = pf.out_fields.index("log_evidence")
    total = 0.0
    while not stepper.done:
        adv = stepper.advance(stepper.block_steps())
        (out,) = adv.outputs.values()
        total += float(out[0, :, j].sum())
    return total if math.isfinite(total) or total == -math.inf else -math.inf


def run_cell(trajectory: Trajectory, base: RunConfig, cell: FitCell) -> float:
    """The log-likelihood of one cell, nats; −inf for a point the schema refuses (outside the
    compliant model's stability region) or where the filter lost the log."""
    try:
        cfg = cell_config(base, cell)
    except ConfigError:
        return -math.inf
    return log_likelihood(trajectory, cfg)


Executor = Callable[[Sequence[FitCell]], Iterable[tuple[FitCell, "float | BaseException"]]]
"""Runs cells and yields (cell, log-likelihood or the exception it raised), in any order: the
engine's way of running elsewhere (the CLI's is a Dask cluster, one task per cell)."""


def run_locally(
    trajectory: Trajectory, base: RunConfig
) -> Callable[[Sequence[FitCell]], Iterator[tuple[FitCell, float | BaseException]]]:
    """The default executor: every cell in turn, in this process."""

    def execute(cells: Sequence[FitCell]) -> Iterator[tuple[FitCell, float | BaseException]]:
        for c in cells:
            try:
                yield c, run_cell(trajectory, base, c)
            except Exception as e:  # one bad cell does not lose the others
                yield c, e

    return execute


def values_of(names: Sequence[str], point: Mapping[str, float]) -> tuple[tuple[str, float], ...]:
    return tuple((n, float(point[n])) for n in names)
