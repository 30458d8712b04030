"""Metrics for runs whose trials each have their own truth (a MuJoCo world draws each trial's
physics): :class:`TrialwiseAccumulator`, one :class:`~csfilter.metrics.accumulate.MetricAccumulator`
per trial behind the same interface."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from .._types import F64
from .accumulate import MetricAccumulator

__all__ = ["TRIALWISE_FLUSH_BYTES", "TrialwiseAccumulator"]


class TrialwiseAccumulator:
    """:class:`MetricAccumulator`'s metrics for trials that each have their own truth (a MuJoCo
    world draws each trial's physics): one accumulator per trial, each fed its trial's row of the
    (trials, S) truth arrays, so every metric (onsets, events, delays) is that trial's. The same
    interface; :attr:`onset` is trial 0's first onset, :attr:`onsets` every trial's.

    Blocks are gathered until they hold :data:`TRIALWISE_FLUSH_BYTES` (and at :meth:`result`)
    before the per-trial accumulators see them: a metric does not depend on how the rows were
    split, and one call per trial per gathered block costs what one batched call costs per block.
    """

    def __init__(
        self,
        trials: int,
        dt: float,
        threshold: float,
        window: float = 0.010,
        *,
        map_truth: dict[str, float | None] | None = None,
        converge_width: float = 1e-3,
    ):
        self.trials = trials
        self._each = [
            MetricAccumulator(1, dt, threshold, window, map_truth=map_truth, converge_width=converge_width)
            for _ in range(trials)
        ]
        self._onsets = np.full(trials, -1)
        self._pending: list[tuple[NDArray[np.int64], dict[str, F64], F64, list[NDArray[np.generic] | None]]] = []
        self._pending_bytes = 0

    @property
    def onset(self) -> int | None:
        return self.onsets[0]

    @property
    def onsets(self) -> list[int | None]:
        return [None if r < 0 else int(r) for r in self._onsets]

    def update(
        self,
        rows: NDArray[np.int64],
        out: dict[str, F64],
        obs: F64,
        true_x: F64 | None,
        true_v: F64 | None,
        true_contact: NDArray[np.bool_] | None,
    ) -> None:
        """As :meth:`MetricAccumulator.update`, with truth arrays (trials, S) (or (S,), shared)."""
        truth: list[NDArray[np.generic] | None] = [true_x, true_v, true_contact]
        if true_contact is not None:
            contact = np.broadcast_to(true_contact, (self.trials, rows.size))
            first = np.where(contact.any(axis=1), rows[np.argmax(contact, axis=1)], -1)
            self._onsets = np.where(self._onsets < 0, first, self._onsets)
        self._pending.append((rows, out, obs, truth))
        self._pending_bytes += obs.nbytes * (len(out) + 4)
        if self._pending_bytes >= TRIALWISE_FLUSH_BYTES:
            self._flush()

    def _flush(self) -> None:
        if not self._pending:
            return
        blocks, self._pending, self._pending_bytes = self._pending, [], 0
        rows = np.concatenate([b[0] for b in blocks])
        out = {k: np.concatenate([b[1][k] for b in blocks], axis=1) for k in blocks[0][1]}
        obs = np.concatenate([b[2] for b in blocks], axis=1)
        truth: list[NDArray[np.generic] | None] = []
        for j in range(3):
            parts = [b[3][j] for b in blocks]
            truth.append(None if parts[0] is None else np.concatenate(parts, axis=-1))  # type: ignore[arg-type]

        def pick(a: NDArray[np.generic] | None, i: int) -> NDArray[np.generic] | None:
            return None if a is None else (a if a.ndim == 1 else a[i])

        for i, acc in enumerate(self._each):
            acc.update(
                rows,
                {k: v[i : i + 1] for k, v in out.items()},
                obs[i : i + 1],
                pick(truth[0], i),  # type: ignore[arg-type]
                pick(truth[1], i),  # type: ignore[arg-type]
                pick(truth[2], i),  # type: ignore[arg-type]
            )

    def result(self) -> dict[str, F64]:
        """Per-trial metrics, name → (trials,) float64."""
        self._flush()
        parts = [a.result() for a in self._each]
        return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}


TRIALWISE_FLUSH_BYTES = 8 << 20
"""A :class:`TrialwiseAccumulator` gathers about this many bytes of blocks before it scores them."""
