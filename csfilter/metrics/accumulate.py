"""The accumulator: every registered metric of one (filter, model) pair, fed block by block.

:class:`MetricAccumulator` keeps what the metrics of a pair share in one :class:`RunState` (the
first true onset, the first detection and alarm rows, the event matchers of both directions, the
map's last posterior) and hands each block of rows to every metric as a :class:`Block`, with the
per-block quantities several metrics read (rows before the onset, the detected state and its value
one row earlier) computed once. Only the blocks that hold what a metric needs reach it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from .._types import F64
from ..kernel_cache import kernel, warmup
from .declare import PRESENCE, REGISTRY, Metric
from .matcher import EventMatcher

__all__ = ["Block", "MetricAccumulator", "RunState", "ratio", "seq_add"]

_MAP_STATS = ("mean", "std", "q05", "q25", "q75", "q95")


@kernel(nogil=True)
def _row_sums(acc, block, out):  # type: ignore[no-untyped-def]
    """out[i] = acc[i] + block[i, 0] + block[i, 1] + …, each row's terms added in order (the
    rows' sums side by side, so that they run as independent chains)."""
    t, s = block.shape
    for i in range(t):
        out[i] = acc[i]
    for j in range(s):
        for i in range(t):
            out[i] += block[i, j]


def seq_add(acc: F64, block: F64) -> F64:
    """acc + Σ_j block[:, j], added strictly left to right (as np.cumsum, unlike np.sum).

    So a trial's sums do not depend on how the steps were split into blocks or how many trials
    share the batch: a live session stepping one row at a time and a batch run agree to the bit.
    Compiled: np.cumsum along the rows ran each row as one chain of dependent additions (35 µs for
    10 × 1000 against 5.5 µs here, the same bits).
    """
    out = np.empty(np.shape(block)[0])
    _row_sums(np.ascontiguousarray(acc, np.float64), np.ascontiguousarray(block, np.float64), out)
    return out


@warmup(__name__)
def _warm() -> None:
    seq_add(np.zeros(2), np.ones((2, 3)))


def ratio(num: F64, den: float | F64) -> F64:
    """num / den where den > 0, else NaN."""
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(np.asarray(den) > 0, num / np.maximum(den, 1e-300), np.nan)


class RunState:
    """What the metrics of one pair share: the run's constants and the running state several read.

    ``window_rows``: the event window W in whole steps. ``judged`` counts the rows with a
    confidence and a true contact flag, ``in_contact`` those truly in contact; ``detect_row`` and
    ``alarm_row`` (trials,) are the first row at or after the onset with confidence ≥ θ and the
    first before it (−1: none yet); ``touch`` and ``lift`` match true events to crossings;
    ``map_last`` holds each estimated map parameter's posterior statistics at the last row.
    """

    def __init__(
        self,
        trials: int,
        dt: float,
        threshold: float,
        window: float,
        map_truth: dict[str, float | None] | None,
        converge_width: float,
    ):
        self.trials = trials
        self.dt = dt
        self.threshold = threshold
        self.window_rows = math.floor(window / dt + 1e-9)
        self.map_truth = map_truth
        self.converge_width = converge_width
        self.onset: int | None = None
        self.judged = 0
        self.in_contact = 0
        self.detect_row = np.full(trials, -1)
        self.alarm_row = np.full(trials, -1)
        self.touch = EventMatcher(trials, self.window_rows)
        self.lift = EventMatcher(trials, self.window_rows)
        self.above = np.zeros(trials, bool)  # the detected state at the last row seen
        self.prev_true = False
        self.prev_conf = np.full(trials, np.nan)
        self.map_last: dict[str, F64] = {}
        self._events: dict[str, dict[str, F64]] = {}

    @property
    def true_wall(self) -> float:
        """The true wall (m), for a metric that needs it (``true wall``)."""
        truth = self.map_truth["wall"] if self.map_truth is not None else None
        assert truth is not None, "a metric that needs the true wall ran without it"
        return truth

    def nan(self) -> F64:
        """(trials,) NaN."""
        return np.full(self.trials, np.nan)

    def events(self, direction: str) -> dict[str, F64]:
        """The ``touch`` or ``lift`` matcher's per-trial result (:meth:`EventMatcher.result`),
        computed once per :meth:`MetricAccumulator.result`."""
        if direction not in self._events:
            self._events[direction] = (self.touch if direction == "touch" else self.lift).result(self.dt)
        return self._events[direction]


@dataclass
class Block:
    """One block of rows as every metric sees it.

    rows (S,) row indices; out: field → (trials, S) filter outputs; obs (trials, S); the truth
    arrays (S,) or None; ``pre`` (S,): rows before the first true onset (every row while none is
    known). With a confidence and a true contact flag (the ``contact`` need): ``conf`` and ``above``
    (confidence ≥ θ), (trials, S), ``flag`` the true contact flag (S,), and each one row earlier
    (``prev_above``, ``prev_conf``, the first column from the block before; ``prev_true`` (S,)
    likewise for the true flag).
    """

    rows: NDArray[np.int64]
    out: dict[str, F64]
    obs: F64
    true_x: F64 | None
    true_v: F64 | None
    true_contact: NDArray[np.bool_] | None
    pre: NDArray[np.bool_]
    met: frozenset[str] = frozenset()
    conf: F64 = field(default_factory=lambda: np.zeros((0, 0)))
    flag: NDArray[np.bool_] = field(default_factory=lambda: np.zeros(0, bool))
    above: NDArray[np.bool_] = field(default_factory=lambda: np.zeros((0, 0), bool))
    prev_above: NDArray[np.bool_] = field(default_factory=lambda: np.zeros((0, 0), bool))
    prev_conf: F64 = field(default_factory=lambda: np.zeros((0, 0)))
    prev_true: NDArray[np.bool_] = field(default_factory=lambda: np.zeros(0, bool))


class MetricAccumulator:
    """Online metrics for ``trials`` trials: every metric registered when it is made. Call
    :meth:`update` per block, then :meth:`result`.

    ``window`` is the event tolerance W in seconds (rounded down to whole steps of ``dt``).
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
        """``map_truth``: with the wall estimated, the true value of each estimated map parameter
        (see :func:`~csfilter.metrics.map.map_truth`); None for a known map (no map metrics)."""
        self.trials = trials
        self.dt = dt
        self.threshold = threshold
        self.map_truth = map_truth
        self.converge_width = converge_width
        self.run = RunState(trials, dt, threshold, window, map_truth, converge_width)
        self.window_rows = self.run.window_rows
        present = {"map"} | set(map_truth or ()) if map_truth is not None else set()
        self._metrics: list[Metric] = [
            cls(self.run) for cls in REGISTRY.values() if all(p in present for p in PRESENCE if p in cls.needs)
        ]
        self._needs = [frozenset(m.needs) - {"stiffness", "damping", "ft_bias"} for m in self._metrics]
        self._seen = [False] * len(self._metrics)

    @property
    def onset(self) -> int | None:
        """The first row truly in contact (None: none seen yet)."""
        return self.run.onset

    def update(
        self,
        rows: NDArray[np.int64],
        out: dict[str, F64],
        obs: F64,
        true_x: F64 | None,
        true_v: F64 | None,
        true_contact: NDArray[np.bool_] | None,
    ) -> None:
        """One block. rows (S,) row indices; out: field → (trials, S); obs (trials, S);
        truth arrays (S,) or None."""
        block = self._block(rows, out, obs, true_x, true_v, true_contact)
        if "contact" in block.met:
            self._track(block)
        for i, m in enumerate(self._metrics):
            if self._needs[i] <= block.met:
                m.update(block)
                self._seen[i] = True
        if "contact" in block.met:
            self.run.above = block.above[:, -1].copy()
            self.run.prev_true = bool(block.flag[-1])
            self.run.prev_conf = block.conf[:, -1].copy()

    def _block(
        self,
        rows: NDArray[np.int64],
        out: dict[str, F64],
        obs: F64,
        true_x: F64 | None,
        true_v: F64 | None,
        true_contact: NDArray[np.bool_] | None,
    ) -> Block:
        run = self.run
        met = set()
        if true_contact is not None:
            if run.onset is None and true_contact.any():
                run.onset = int(rows[np.argmax(true_contact)])
            pre = rows < run.onset if run.onset is not None else np.ones(rows.size, bool)
        else:
            pre = np.ones(rows.size, bool)
        if true_x is not None and true_v is not None:
            met.add("truth")
        if "resampled" in out:
            met.add("particles")
        if self.map_truth is not None:
            met.add("map")
            if self.map_truth.get("wall") is not None:
                met.add("true wall")
            for name in self.map_truth:
                for st in _MAP_STATS:
                    run.map_last[f"{name}_{st}"] = out[f"{name}_{st}"][:, -1].copy()
        block = Block(rows, out, obs, true_x, true_v, true_contact, pre)
        if "confidence" in out and true_contact is not None:
            met.add("contact")
            conf = out["confidence"]
            block.conf = conf
            block.flag = true_contact
            block.above = conf >= self.threshold
            block.prev_above = np.concatenate([run.above[:, None], block.above[:, :-1]], axis=1)
            block.prev_conf = np.concatenate([run.prev_conf[:, None], conf[:, :-1]], axis=1)
            block.prev_true = np.concatenate([[run.prev_true], true_contact[:-1]])
        block.met = frozenset(met)
        return block

    def _track(self, b: Block) -> None:
        """The shared contact state: first alarm and detection rows, events, row counts."""
        run, rows, above = self.run, b.rows, b.above
        pre_above = above & b.pre
        first = np.where(pre_above.any(axis=1), rows[np.argmax(pre_above, axis=1)], -1)
        run.alarm_row = np.where(run.alarm_row < 0, first, run.alarm_row)
        post_above = above & ~b.pre
        first = np.where(post_above.any(axis=1), rows[np.argmax(post_above, axis=1)], -1)
        newly = (run.detect_row < 0) & (first >= 0)
        run.detect_row = np.where(newly, first, run.detect_row)
        truth, prev_true, prev = b.flag, b.prev_true, b.prev_above
        for matcher, events, crossed in (
            (run.touch, truth & ~prev_true, above & ~prev),
            (run.lift, ~truth & prev_true, ~above & prev),
        ):
            matcher.add(rows[events], [rows[c] for c in crossed], [truth[c] for c in crossed])
        run.judged += rows.size
        run.in_contact += int(truth.sum())

    def result(self) -> dict[str, F64]:
        """Per-trial metrics, name → (trials,) float64 (NaN where undefined), in the registry's order."""
        self.run._events = {}
        return {m.name: (m.result() if seen else m.absent()) for m, seen in zip(self._metrics, self._seen, strict=True)}
