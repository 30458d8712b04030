"""Step-by-step and batch runs of every configured filter: the one path from a config to a result.

A :class:`Stepper` holds a scenario, every configured (filter, model) pair as a
:class:`~csfilter.filters.ParticleFilter` over the same trials, the Kalman baseline, the
baseline detectors (:class:`~csfilter.baselines.bank.Bank`, tuned once on trials that are never
scored), online metrics and scores (:mod:`csfilter.scores`, the same for filters and detectors)
and (optionally) a history of per-step traces. :meth:`Stepper.advance` runs the next
steps — one for a live dashboard, a block of many for a batch — and :meth:`Stepper.run` runs
to the end and returns a :class:`RunResult`. A batch is the stepper run to the end: the live
dashboard, the CLI and the REST API all go through here.

Memory: the scenario is generated block by block and metrics are online, so with
``traces="none"`` memory does not grow with the number of steps.

One job: stepping a run's filters over its scenario and gathering what they produce. The parts
that step beside the configured filters (the auto twins of a moving map, the map replicas) are
built by :func:`_twins` and pooled by :mod:`csfilter.replicas`; the per-step history
(:class:`_History`) stays here because only the stepper writes it.
"""

from __future__ import annotations

import csv
import functools
import io
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from ._kernels.layout import MAP_PARAMS
from ._kernels.pool import run_tasks
from ._types import F64
from ._version import __version__
from .baselines.bank import BASELINE_FIELDS, Bank
from .filters import MAP_FIELDS, ParticleFilter, out_fields
from .kalman import KALMAN_FIELDS, KalmanFilter
from .metrics import KALMAN_METRICS, MetricAccumulator, TrialwiseAccumulator, map_truth, seq_add, summarize
from .params import RunConfig, prior_support
from .replicas import pool_map, replica_trial_ids
from .scenario import Rows, RowStream, describe_wall_prior, make_scenario
from .scores import Scorer, TrialwiseScorer, confidence_grid
from .wallmotion import candidates, params_for, twin_count

__all__ = ["Advance", "Cancelled", "RunResult", "Scenario", "Stepper", "run"]

Pair = tuple[str, str]
Twin = tuple[Pair, int]  # an auto twin: its pair and its candidate motion's index (csfilter.wallmotion)
# Per-step fields kept in a history (all of OUT_FIELDS for the single run, these for summaries).
SUMMARY_FIELDS: tuple[str, ...] = (
    "confidence",
    "mean_x",
    "mean_v",
    "mean_u",
    "std_x",
    "ess",
    "wall_mean",
    "wall_std",
    "wall_q05",
    "wall_q50",
    "wall_q95",
)
_BLOCK_BYTES = 16 << 20
# wall_motion auto: a difference of log evidences below this (nats; a Bayes factor below e, "not
# worth more than a bare mention", Kass & Raftery 1995) is reported as within noise
WEAK_EVIDENCE = 1.0
# a map posterior at the end piles up at its prior's edge when its 90 % interval reaches within
# this fraction of a bounded prior's width of an end, or its mean lies this many std from a normal
# prior's mean (runner.Stepper.map_warnings)
EDGE_FRACTION = 0.02
EDGE_SIGMAS = 3.0
# the truth kept in a run's traces (trial 0's); true_wall only where the world moves its wall
_TRACED_TRUTH = ("true_x", "true_v", "true_force", "contact_force", "true_contact", "true_wall")


class Scenario(Protocol):
    dt: float
    steps: int
    trials: int
    has_truth: bool
    has_contact: bool

    def stream(self) -> RowStream: ...


def _twins(config: RunConfig, p: Any, ids: NDArray[np.int64]) -> dict[Twin, ParticleFilter]:
    """wall_motion "auto": for each filter a twin per other candidate motion of its wall
    (csfilter.wallmotion.candidates: the random walk at each size of its ladder, the per-phase
    jump), keyed (pair, k) with k the candidate's index (0 is the run's own, static, filter), on
    the same seed (its noise and resampling streams are the static one's: common random numbers);
    all run on the same rows and the result keeps, per trial, the one with the highest model
    evidence. Else none."""
    if not twin_count(p, config.estimates_wall):
        return {}
    return {
        (pair, k): ParticleFilter(
            pair[0], pair[1], params_for(p, m), seed=config.seed, trial_ids=ids, estimate_map=True
        )
        for pair in config.pairs
        for k, m in enumerate(candidates(p))
        if k > 0
    }


def twin_name(key: Twin) -> str:
    """A twin's name in the run's histories: its pair's and its candidate's index."""
    return f"{pair_name(key[0])}#{key[1]}"


class Cancelled(Exception):
    """A run stopped because its ``should_stop`` callback said so."""


def pair_name(pair: Pair) -> str:
    return f"{pair[0]}/{pair[1]}"


@dataclass
class Advance:
    """What one :meth:`Stepper.advance` produced: the rows consumed and each filter's outputs.

    outputs : pair → (trials, S, F), F the filter's ``out_fields`` (OUT_FIELDS, log_evidence
    and, with the wall estimated, MAP_FIELDS); kalman : (trials, S, 4) or None;
    snapshots : pair → (trials, S, N, 4) (x, v, weight, contact) when requested, (trials, S, N, 7)
    with the wall estimated (also each particle's wall, K, C); baselines : detector name →
    (trials, S, 4), the fields BASELINE_FIELDS (confidence, score, mean_x, mean_v).
    """

    rows: Rows
    outputs: dict[Pair, F64]
    kalman: F64 | None
    snapshots: dict[Pair, F64] = field(default_factory=dict)
    baselines: dict[str, F64] = field(default_factory=dict)


class _History:
    """Per-step traces: everything for trial 0, mean/p10/p90 over trials or every trial."""

    def __init__(self, level: str, steps: int, trials: int, fields: dict[str, tuple[str, ...]]):
        self.level = level
        self.fields = fields
        self.single = {n: np.full((steps, len(f)), np.nan) for n, f in fields.items()}
        self.stats: dict[str, F64] = {}
        self.every: dict[str, F64] = {}
        if level == "summary" and trials > 1:
            self.stats = {n: np.full((steps, len(f), 3), np.nan) for n, f in fields.items()}
        if level == "all":
            self.every = {n: np.full((trials, steps, len(f)), np.nan) for n, f in fields.items()}

    def record(self, name: str, i0: int, out: F64) -> None:
        """out (trials, S, F): rows i0+1 … (index i0 in the arrays)."""
        s = out.shape[1]
        self.single[name][i0 : i0 + s] = out[0]
        if name in self.stats:
            q = np.quantile(out, [0.1, 0.9], axis=0)
            self.stats[name][i0 : i0 + s, :, 0] = out.mean(axis=0)
            self.stats[name][i0 : i0 + s, :, 1] = q[0]
            self.stats[name][i0 : i0 + s, :, 2] = q[1]
        if name in self.every:
            self.every[name][:, i0 : i0 + s] = out


@dataclass(frozen=True)
class _Block:
    """One block of :meth:`Stepper.advance` as its tasks read it: the rows, the filters' reading
    and known input (trials, S), the row indices, the truth, whether to snapshot, the index of
    its first step (``i0``) and whether it ends the run."""

    rows: Rows
    reading: F64
    inputs: F64
    row_idx: NDArray[np.int64]
    truth: Any
    snapshot: bool
    i0: int
    last: bool


def _cost(pf: ParticleFilter) -> float:
    """A filter's relative cost per particle-step, to start the longest tasks first (measured at
    150 particles: a state-noise or projection step about twice a plain one, FSPF's 1.6 times, the
    compliant model a little more); it only orders the work."""
    v = pf.variant
    base = 2.3 if (v.state_noise or v.projection) else 1.6 if v.force_state else 1.0
    return pf.trials * pf.n * (base + (0.2 if pf.model == "compliant" else 0.0))


class Stepper:
    """All configured filters stepping over one scenario (simulated from the config by default)."""

    def __init__(
        self,
        config: RunConfig,
        scenario: Scenario | None = None,
        *,
        traces: str | None = None,
        block_bytes: int = _BLOCK_BYTES,
    ):
        self.config = config
        p = config.params
        simulated = scenario is None
        self.scenario: Scenario = scenario if scenario is not None else make_scenario(p, config.seed, config.trials)
        sc = self.scenario
        self.trials = sc.trials
        self.steps = sc.steps
        self.dt = sc.dt
        if abs(sc.dt - p.dt) > 1e-9 * p.dt or sc.steps != p.steps:
            # a log dictates its own time step and length; the echoed config must say so
            config = config.replace(params={"dt": sc.dt, "steps": sc.steps})
            self.config = config
            p = config.params
        self.params = p
        ids = np.asarray(getattr(sc, "trial_ids", np.arange(self.trials)), np.int64)
        mapped = config.estimates_wall
        self.filters: dict[Pair, ParticleFilter] = {
            pair: ParticleFilter(pair[0], pair[1], p, seed=config.seed, trial_ids=ids, estimate_map=mapped)
            for pair in config.pairs
        }
        self.twins = _twins(config, p, ids)
        # each filter's log evidence so far, per trial: Σ_s log p̂(o_s | o_1 … o_{s−1})
        self.evidence: dict[Pair, F64] = {pair: np.zeros(self.trials) for pair in self.filters}
        self.twin_evidence: dict[Twin, F64] = {key: np.zeros(self.trials) for key in self.twins}
        # map_replicas > 1: replicas 1 … M−1 of every pair, pooled into its map outputs (csfilter.replicas)
        self._replicas: dict[Pair, list[ParticleFilter]] = {
            pair: [
                ParticleFilter(
                    pair[0], pair[1], p, seed=config.seed, trial_ids=replica_trial_ids(ids, r), estimate_map=True
                )
                for r in range(1, p.map_replicas)
            ]
            for pair in (config.pairs if mapped else ())
            if p.map_replicas > 1
        }
        self.kalman = KalmanFilter(p, self.trials) if config.kalman else None
        self._scoring(sc, simulated)
        self._histories(config.traces if traces is None else traces)
        self._block_bytes = block_bytes
        # the results of the Kalman filter and the baselines, formed by their task in the block
        # that ends the run while the filters step (Stepper._step_others); read once by result()
        self._ready_others: tuple[Any, Any, dict[str, Any]] | None = None
        self._ready_scores: dict[Pair, dict[str, Any]] = {}  # the run's filters' (Stepper._step_fold)
        self._stream = sc.stream()
        row0 = self._stream.take(1)
        for pf in self._every_filter():
            pf.initialize(row0.obs[:, 0], row0.reading[:, 0])
        if self.kalman is not None:
            self.kalman.initialize(row0.obs[:, 0])
        if self.bank is not None:
            self.bank.initialize(row0.obs[:, 0], row0.reading[:, 0])
        self._carry = row0.reading[:, 0].copy()
        self._carry_input = self._known_input(row0)[:, 0].copy()
        self.row = 0
        self.first_rows = row0
        if self.traces != "none":
            self._keep_truth(row0, 0)
        self._started = time.perf_counter()
        self.elapsed = 0.0

    def _histories(self, traces: str) -> None:
        """What the run keeps of its steps (``traces``): the filters', the twins', the baselines'
        and the Kalman filter's histories, and each mapped filter's last outputs."""
        self.traces = traces
        self._hist: _History | None = None
        self._khist: _History | None = None
        self._twin_hist: _History | None = None
        self._last: dict[Pair, F64] = {}  # each mapped filter's outputs at the last row (its map's at the end)
        self._twin_last: dict[Twin, F64] = {}
        self._truth: dict[str, F64] = {}
        if self.traces != "none":
            fields = {pair_name(pr): pf.out_fields for pr, pf in self.filters.items()}
            if self.bank is not None:
                fields.update(dict.fromkeys(self.bank.names, BASELINE_FIELDS))
            self._hist = _History(self.traces, self.steps, self.trials, fields)
            twin_fields = {twin_name(key): pf.out_fields for key, pf in self.twins.items()}
            self._twin_hist = _History(self.traces, self.steps, self.trials, twin_fields) if self.twins else None
            self._khist = _History(self.traces, self.steps, self.trials, {"kalman": KALMAN_FIELDS})

    def _scoring(self, sc: Scenario, simulated: bool) -> None:
        """What scores the run: each pair's metric accumulator and scorer, the Kalman filter's
        metrics, and the baselines' bank."""
        config, p = self.config, self.params
        # each trial scored against its own truth where the trials' physics differ (a MuJoCo world)
        varies = bool(getattr(sc, "varies_by_trial", False))
        acc = TrialwiseAccumulator if varies else MetricAccumulator

        # the run's filters whose metrics are alike (the same outputs and map truth) share one
        # accumulator, each its own block of trials in it: every metric is per trial, so each
        # filter's are exactly what an accumulator of its own gives, at a tenth of the calls
        groups: dict[Any, list[Pair]] = {}
        for pair, pf in self.filters.items():
            like = (pf.out_fields, repr(self._map_truth(pf))) if acc is MetricAccumulator else pair
            groups.setdefault(like, []).append(pair)
        self._metric_groups = [
            (pairs, self._accumulator(acc, self.filters[pairs[0]], len(pairs))) for pairs in groups.values()
        ]
        self._twin_metrics = {key: self._accumulator(acc, pf) for key, pf in self.twins.items()}
        self._kalman_metrics = acc(self.trials, self.dt, p.confidence_threshold, p.event_window)
        # the scores of every filter, over the confidence grid with the run's threshold in it
        grid = confidence_grid(p.confidence_threshold)
        used = int(np.flatnonzero(grid == p.confidence_threshold)[0])
        window = math.floor(p.event_window / p.dt + 1e-9)
        self._grid = grid
        scorer = TrialwiseScorer if varies else Scorer
        self._scorers = {pair: scorer(self.trials, self.dt, window, grid, used) for pair in self.filters}
        self._twin_scorers = {key: scorer(self.trials, self.dt, window, grid, used) for key in self.twins}
        # a simulated world (ours, or one that says its params and seed) tunes the baselines on
        # unscored trials of the same world; a recorded one tunes them on itself (in-sample)
        world, world_seed = getattr(sc, "params", None), getattr(sc, "seed", None)
        from_config = simulated or (world is not None and world_seed is not None and bool(sc.has_truth))
        self.bank: Bank | None = None
        if config.baselines:
            self.bank = Bank(
                config, sc, self.trials, simulated=from_config, world=world if world is not None else p, seed=world_seed
            )

    def _map_truth(self, pf: ParticleFilter) -> dict[str, float | None] | None:
        """What filter ``pf``'s map metrics compare with (None with the wall known)."""
        if not self.config.estimates_wall:
            return None
        return map_truth(self.params, pf.estimated, bool(self.scenario.has_truth))

    def _accumulator(self, acc: Any, pf: ParticleFilter, filters: int = 1) -> MetricAccumulator | TrialwiseAccumulator:
        """The online metrics of filter ``pf`` (``acc``: the accumulator class for the scenario),
        or of ``filters`` filters like it, their trials one after the other."""
        p = self.params
        return acc(  # type: ignore[no-any-return]
            self.trials * filters,
            self.dt,
            p.confidence_threshold,
            p.event_window,
            map_truth=self._map_truth(pf),
            converge_width=p.map_converge_width,
        )

    # ------------------------------------------------------------------ stepping
    @property
    def done(self) -> bool:
        return self.row >= self.steps

    @property
    def onset_row(self) -> int | None:
        return self._metric_groups[0][1].onset if self._metric_groups else self._kalman_metrics.onset

    def _every_filter(self) -> list[ParticleFilter]:
        """Every filter that steps: the run's, the auto twins (csfilter.runner._twins) and the map
        replicas (csfilter.replicas)."""
        replicas = [r for rs in self._replicas.values() for r in rs]
        return [*self.filters.values(), *self.twins.values(), *replicas]

    def block_steps(self) -> int:
        """Steps per block so that a block's random numbers fit in ``block_bytes``."""
        every = self._every_filter()
        per_step = sum(pf.bytes_per_step() for pf in every)
        per_step += 8 * self.trials * (2 + sum(len(pf.out_fields) for pf in every))
        return max(1, min(self.steps - self.row, self._block_bytes // max(per_step, 1)))

    def advance(self, steps: int = 1, *, snapshot: bool = False) -> Advance:
        """Run the next ``steps`` steps (fewer at the end). Raises IndexError when done."""
        if self.done:
            raise IndexError("the run is complete; reset to start again")
        t0 = time.perf_counter()
        rows = self._stream.take(min(steps, self.steps - self.row))
        s = rows.count
        reading = np.concatenate([self._carry[:, None], rows.reading[:, :-1]], axis=1)
        self._carry = rows.reading[:, -1].copy()
        known = self._known_input(rows)
        inputs = np.concatenate([self._carry_input[:, None], known[:, :-1]], axis=1)
        self._carry_input = known[:, -1].copy()
        row_idx = rows.start + np.arange(s)
        truth = rows.trial_truth()  # (trials, S) where each trial has its own truth, else (S,)
        last = self.row + s >= self.steps
        block = _Block(rows, reading, inputs, row_idx, truth, snapshot, self.row, last)
        # The filters are independent (each has its own random streams) and their kernels release
        # the GIL: they step side by side on the cores, the longest first, beside one more task
        # for the Kalman filter and the baselines (csfilter._kernels.pool.run_tasks). Each filter's
        # task then folds its outputs into what only it owns (Stepper._fold) while the other core
        # runs a kernel; the metric groups, and a filter pooled with its map replicas, are folded
        # here once every task is done. No result depends on the order.
        pairs: list[tuple[Any, ParticleFilter, bool]] = [(pair, pf, False) for pair, pf in self.filters.items()]
        pairs += [(key, pf, True) for key, pf in self.twins.items()]
        extra = [(pair, r) for pair, rs in self._replicas.items() for r in rs]
        every = [pf for _, pf, _ in pairs] + [r for _, r in extra]
        order = sorted(range(len(every)), key=lambda i: -_cost(every[i]))  # stable: ties keep the config's order

        def task(i: int) -> Callable[[], tuple[F64, F64 | None]]:
            if i >= len(pairs):
                return functools.partial(every[i].step, reading, rows.obs, snapshot=False, inputs=inputs)
            key, pf, twin = pairs[i]
            pooled = key in self._replicas
            return functools.partial(self._step_fold, block, key, pf, twin, not pooled)

        ran = run_tasks([functools.partial(self._step_others, block), *(task(i) for i in order)])
        kout, bouts = ran[0]
        done: list[Any] = [None] * len(every)
        for i, d in zip(order, ran[1:], strict=True):
            done[i] = d
        replica_outs: dict[Pair, list[F64]] = {}
        for (pair, _), (rout, _) in zip(extra, done[len(pairs) :], strict=True):
            replica_outs.setdefault(pair, []).append(rout)
        outputs: dict[Pair, F64] = {}
        snaps: dict[Pair, F64] = {}
        for (key, pf, twin), (out, snap) in zip(pairs, done[: len(pairs)], strict=True):
            if twin:
                continue
            if key in replica_outs:  # pooled with its replicas (csfilter.replicas), then folded
                out = pool_map([out, *replica_outs[key]])
                self._fold(block, key, pf, twin, out)
            outputs[key] = out
            if snap is not None:
                snaps[key] = snap
        self._fold_metrics(block, outputs)
        if self.traces != "none":
            self._keep_truth(rows, rows.start)
        self.row += s
        self.elapsed += time.perf_counter() - t0
        return Advance(rows, outputs, kout, snaps, bouts)

    def _step_fold(self, b: _Block, key: Any, pf: ParticleFilter, twin: bool, fold: bool) -> tuple[F64, F64 | None]:
        """A filter's task in :meth:`advance`: its step over block ``b`` and, with ``fold``, its
        outputs folded (:meth:`_fold`) and, in the block that ends the run, its scores formed
        (kept for :meth:`result`)."""
        out, snap = pf.step(b.reading, b.rows.obs, snapshot=b.snapshot and not twin, inputs=b.inputs)
        if fold:
            self._fold(b, key, pf, twin, out)
            if b.last and not twin and b.truth.true_contact is not None:
                self._ready_scores[key] = self._scorers[key].result()
        return out, snap

    def _fold(self, b: _Block, key: Any, pf: ParticleFilter, twin: bool, out: F64) -> None:
        """Fold one filter's outputs of block ``b`` into what only it owns: its evidence, metrics,
        scorer, history and last outputs."""
        rows, truth = b.rows, b.truth
        fields = {name: out[:, :, j] for j, name in enumerate(pf.out_fields)}
        evidence = self.twin_evidence if twin else self.evidence
        # step by step, left to right from the total so far: the same bits however the run is
        # split into blocks; a pairwise sum per block would not be
        evidence[key] = seq_add(evidence[key], fields["log_evidence"])
        if twin:  # the run's filters: Stepper._fold_metrics
            self._twin_metrics[key].update(b.row_idx, fields, rows.obs, truth.true_x, truth.true_v, truth.true_contact)
        scorer = (self._twin_scorers if twin else self._scorers)[key]
        if truth.true_contact is not None:
            conf = fields["confidence"]
            scorer.update(b.row_idx, conf[:, :, None] >= self._grid, truth.true_contact, conf)
        hist = self._twin_hist if twin else self._hist
        if hist is not None:
            hist.record(twin_name(key) if twin else pair_name(key), b.i0, out)
        if pf.estimate_map:
            (self._twin_last if twin else self._last)[key] = out[:, -1].copy()

    def _fold_metrics(self, b: _Block, outputs: dict[Pair, F64]) -> None:
        """Fold the run's filters' outputs of block ``b`` into their metric groups, a group's
        filters' trials stacked one after the other (Stepper._scoring)."""
        rows, truth = b.rows, b.truth
        for pairs, acc in self._metric_groups:
            k = len(pairs)
            out = outputs[pairs[0]] if k == 1 else np.concatenate([outputs[pair] for pair in pairs], axis=0)
            fields = {name: out[:, :, j] for j, name in enumerate(self.filters[pairs[0]].out_fields)}
            obs = rows.obs if k == 1 else np.tile(rows.obs, (k, 1))
            tx, tv, tc = (
                a if a is None or a.ndim == 1 or k == 1 else np.tile(a, (k, 1))
                for a in (truth.true_x, truth.true_v, truth.true_contact)
            )
            acc.update(b.row_idx, fields, obs, tx, tv, tc)

    def _step_others(self, b: _Block) -> tuple[F64 | None, dict[str, F64]]:
        """The Kalman filter's and the baselines' task in :meth:`advance`: their outputs of block
        ``b``, folded into their metrics, scorers and histories."""
        rows, truth = b.rows, b.truth
        kout = None
        if self.kalman is not None:
            # its input: the reading, or the known applied force where the filters read a contact sensor
            kout = self.kalman.step(b.inputs if self.params.ft_model == "contact" else b.reading, rows.obs)
            kf = {name: kout[:, :, j] for j, name in enumerate(KALMAN_FIELDS)}
            self._kalman_metrics.update(b.row_idx, kf, rows.obs, truth.true_x, truth.true_v, truth.true_contact)
            if self._khist is not None:
                self._khist.record("kalman", b.i0, kout)
        bouts: dict[str, F64] = {}
        if self.bank is not None:  # the baseline detectors, on the same rows
            bouts = self.bank.step(b.row_idx, b.reading, rows.obs, truth.true_x, truth.true_v, truth.true_contact)
            if self._hist is not None:
                for name, out in bouts.items():
                    self._hist.record(name, b.i0, out)
        if b.last:  # their results, while the filters' tasks run
            self._ready_others = self._others_results()
        return kout, bouts

    def _others_results(self) -> tuple[Any, dict[str, Any], dict[str, Any]]:
        """The Kalman filter's metrics (None without it), the baselines' metrics and their scores
        (empty without a bank, the scores also without contact in the scenario)."""
        return (
            None if self.kalman is None else self._kalman_metrics.result(),
            {} if self.bank is None else self.bank.metric_results(),
            {}
            if self.bank is None or not self.scenario.has_contact
            else {n: sc.result() for n, sc in self.bank.scorers.items()},
        )

    def _known_input(self, rows: Rows) -> F64:
        """The known applied force u_k of each row (trials, S), the input of a filter whose F/T model
        is "contact": a simulated world's applied force (its commanded force: the closed-form
        block's force profile, the MuJoCo world's u_k), a log's ``input`` column; 0 where unknown."""
        u = rows.trial_truth().true_force
        shape = (rows.obs.shape[0], rows.count)
        if u is None:
            return np.zeros(shape)
        return np.array(np.broadcast_to(u, shape), np.float64)

    def _keep_truth(self, rows: Rows, start: int) -> None:
        n = self.steps + 1
        if not self._truth:
            self._truth = {
                "time": np.arange(n, dtype=np.float64) * self.dt,
                "obs": np.full(n, np.nan),
                "reading": np.full(n, np.nan),
            }
            for k in _TRACED_TRUTH:
                if getattr(rows, k) is not None:
                    self._truth[k] = np.full(n, np.nan)
        sl = slice(start, start + rows.count)
        self._truth["obs"][sl] = rows.obs[0]
        self._truth["reading"][sl] = rows.reading[0]
        for k in _TRACED_TRUTH:
            a = getattr(rows, k)
            if a is not None and k in self._truth:
                self._truth[k][sl] = a

    def run(
        self, progress: Callable[[float], None] | None = None, should_stop: Callable[[], bool] | None = None
    ) -> RunResult:
        """Run to the end in blocks; ``progress(fraction)`` after each block."""
        while not self.done:
            if should_stop is not None and should_stop():
                raise Cancelled(f"cancelled at step {self.row} of {self.steps}")
            self.advance(self.block_steps())
            if progress is not None:
                progress(self.row / self.steps)
        return self.result()

    # ------------------------------------------------------------------ results
    def wall_motion(self) -> dict[str, dict[str, Any]]:
        """The evidence of each filter's wall motion, per trial, when the wall may move
        (``wall_motion`` random_walk, per_phase or auto; else empty). With auto, every candidate's
        (csfilter.wallmotion.candidates, the static filter's first) and the choice: per trial the
        highest evidence (a lead over the runner-up below WEAK_EVIDENCE nats is reported as within
        noise), its motion and, for a random walk, its size; and the candidate with the highest
        evidence summed over the trials (``joint_*``)."""
        p = self.params
        if not self.config.estimates_wall or p.wall_motion == "static":
            return {}
        out: dict[str, dict[str, Any]] = {}
        cands = candidates(p)
        for pair, ev in self.evidence.items():
            entry: dict[str, Any] = {"walk_std": p.wall_walk_std}
            if p.wall_motion == "per_phase" or p.wall_motion == "auto":
                entry.update(jump=p.wall_jump, **({"jump_std": p.wall_jump_std} if p.wall_jump == "normal" else {}))
            if (pair, 1) not in self.twins:
                out[pair_name(pair)] = {**entry, "evidence": _list(ev)}
                continue
            table = self._evidence_table(pair)
            pick, joint = table.argmax(axis=0), int(table.sum(axis=1).argmax())
            ranked = np.sort(table, axis=0)
            moving = table[1:].max(axis=0)
            entry.update(
                walk_sizes=[m.walk_std for m in cands if m.walk_std is not None],
                candidates=[m.describe() for m in cands],
                evidence_by_candidate=[_list(row) for row in table],
                evidence_static=_list(ev),
                evidence_moving=_list(moving),  # the best moving candidate's, per trial
                chosen=[cands[k].motion for k in pick],
                chosen_walk_std=[cands[k].walk_std for k in pick],
                moving_rate=float((pick > 0).mean()),
                within_noise=[bool(not d >= WEAK_EVIDENCE) for d in ranked[-1] - ranked[-2]],
                joint_choice=cands[joint].motion,
                joint_walk_std=cands[joint].walk_std,
            )
            out[pair_name(pair)] = entry
        return out

    def _evidence_table(self, pair: Pair) -> F64:
        """wall_motion auto: the log evidence of each candidate motion of ``pair`` (rows, the
        static filter's first) per trial (columns)."""
        twins = sorted(k for pr, k in self.twins if pr == pair)
        return np.array([self.evidence[pair], *(self.twin_evidence[(pair, k)] for k in twins)])

    def _chosen(self, metrics: dict[Pair, dict[str, F64]]) -> dict[Pair, tuple[NDArray[np.int64], int]]:
        """wall_motion auto: per pair, the candidate motion with the highest evidence per trial
        (its index; on a tie the earlier, so the static map before a moving one) and over all
        trials; ``metrics`` takes, per trial, the chosen filter's (a metric over all trials: the
        joint choice's)."""
        chosen: dict[Pair, tuple[NDArray[np.int64], int]] = {}
        for pair in self.filters:
            if (pair, 1) not in self.twins:
                continue
            table = self._evidence_table(pair)
            pick, joint = table.argmax(axis=0), int(table.sum(axis=1).argmax())
            every = [metrics[pair], *(self._twin_metrics[(pair, k)].result() for k in range(1, len(table)))]
            trials = np.arange(pick.size)
            metrics[pair] = {
                k: np.array([every[c][k] for c in range(len(every))])[pick, trials]
                if np.shape(v) == pick.shape
                else every[joint][k]
                for k, v in metrics[pair].items()
            }
            chosen[pair] = (pick, joint)
        return chosen

    def map_warnings(self, chosen: dict[Pair, tuple[NDArray[np.int64], int]]) -> list[str]:
        """Where the map's posterior at the end piles up at its prior's edge (the prior may
        exclude the truth): per filter and estimated parameter, the trials whose 90 % interval
        reaches within EDGE_FRACTION of a bounded prior's end, lies beyond a soft-uniform
        prior's flat core, or whose mean is more than EDGE_SIGMAS std from a normal prior's mean."""
        out: list[str] = []
        p = self.params
        units = {"wall": (1e3, "mm"), "stiffness": (1.0, "N/m"), "damping": (1.0, "N·s/m")}
        for pair, pf in self.filters.items():
            last = self._last.get(pair)
            if last is None:
                continue
            if pair in chosen:  # the chosen filter's map, per trial
                pick = chosen[pair][0]
                lasts = np.array([last, *(self._twin_last[(pair, k)] for k in range(1, int(pick.max(initial=0)) + 1))])
                last = lasts[pick, np.arange(pick.size)]
            col = {f: last[:, j] for j, f in enumerate(pf.out_fields)}
            for j, name in enumerate(MAP_PARAMS):
                if not pf.estimated[j]:
                    continue
                why = _edge(p, name, col[f"{name}_mean"], col[f"{name}_q05"], col[f"{name}_q95"])
                if why is None:
                    continue
                scale, unit = units[name]
                text, hit = why
                lo, hi = float(np.min(col[f"{name}_q05"][hit])), float(np.max(col[f"{name}_q95"][hit]))
                out.append(
                    f"{pair_name(pair)}: the {name}'s posterior at the end {text} in {int(hit.sum())} of "
                    f"{hit.size} trial(s) (90 % interval within [{scale * lo:.4g}, {scale * hi:.4g}] {unit}): "
                    "the prior may exclude the truth; widen it"
                )
        return out

    def result(self) -> RunResult:
        # what the last block's task formed (taken once: a second call forms its own)
        ready_others, self._ready_others = self._ready_others, None
        km, baseline_metrics, baseline_scores = ready_others if ready_others is not None else self._others_results()
        ready, self._ready_scores = self._ready_scores, {}
        metrics: dict[Pair, dict[str, F64]] = {}
        for pairs, acc in self._metric_groups:
            r = acc.result()
            for j, pair in enumerate(pairs):
                trials = slice(j * self.trials, (j + 1) * self.trials)
                metrics[pair] = {k: v[trials].copy() for k, v in r.items()} if len(pairs) > 1 else r
        metrics = {pair: metrics[pair] for pair in self.filters}
        chosen = self._chosen(metrics)
        kalman = None
        if self.kalman is not None:
            kalman = {k: km[k] for k in KALMAN_METRICS}
        traces: dict[str, Any] = {}
        if self._hist is not None and self._khist is not None:
            single, stats, every = dict(self._hist.single), dict(self._hist.stats), dict(self._hist.every)
            twin = self._twin_hist
            for pair, (pick, joint) in chosen.items():  # the chosen filter's traces
                name = pair_name(pair)
                if twin is None:
                    continue
                if pick[0]:
                    single[name] = twin.single[twin_name((pair, int(pick[0])))]
                if joint and twin_name((pair, joint)) in twin.stats:
                    stats[name] = twin.stats[twin_name((pair, joint))]
                if name in every:
                    each = [every[name], *(twin.every[twin_name((pair, k))] for k in range(1, int(pick.max()) + 1))]
                    every[name] = np.array(each)[pick, np.arange(pick.size)]
            traces = {
                "fields": {**self._hist.fields, **self._khist.fields},
                "time": self._truth["time"][1 : self.row + 1],
                "truth": {k: v[: self.row + 1] for k, v in self._truth.items()},
                "single": {n: a[: self.row] for n, a in {**single, **self._khist.single}.items()},
                "stats": {n: a[: self.row] for n, a in {**stats, **self._khist.stats}.items()},
                "every": {n: a[:, : self.row] for n, a in {**every, **self._khist.every}.items()},
            }
        sc = self.scenario
        onset = self.onset_row
        scores: dict[str, dict[str, Any]] = {}
        if self.scenario.has_contact:
            for pr, s in self._scorers.items():
                twin = chosen.get(pr, (None, 0))[1]  # the auto twin chosen in its place, if any
                if twin:
                    scores[pair_name(pr)] = self._twin_scorers[(pr, twin)].result()
                else:
                    scores[pair_name(pr)] = ready[pr] if pr in ready else s.result()
            scores.update(baseline_scores)
        return RunResult(
            config=self.config,
            source=str(getattr(getattr(sc, "trajectory", None), "source", "simulated")),
            steps_done=self.row,
            dt=self.dt,
            trials=self.trials,
            onset_time=None if onset is None else onset * self.dt,
            has_truth=bool(sc.has_truth),
            has_contact=bool(sc.has_contact),
            metrics=metrics,
            kalman_metrics=kalman,
            traces=traces,
            elapsed_s=self.elapsed,
            baseline_metrics=baseline_metrics,
            baselines={} if self.bank is None else self.bank.info(),
            scores=scores,
            wall_motion=self.wall_motion(),
            warnings=self.map_warnings(chosen),
        )


@dataclass(frozen=True)
class RunResult:
    """Metrics per (filter, model) pair (arrays over trials) and, if recorded, per-step traces.

    ``traces`` (when not empty): ``time`` (K,) s of rows 1 … K; ``truth`` (K+1,) arrays for
    rows 0 … K (trial 0's observations and readings); ``single``: name → (K, fields) of trial 0;
    ``stats``: name → (K, fields, 3) mean/p10/p90 over trials; ``every``: name → (trials, K,
    fields). Names are ``filter/model`` or ``kalman``; ``fields``: name → its field names (a
    filter's ``out_fields``, or KALMAN_FIELDS).
    """

    config: RunConfig
    source: str
    steps_done: int
    dt: float
    trials: int
    onset_time: float | None
    has_truth: bool
    has_contact: bool
    metrics: dict[Pair, dict[str, F64]]
    kalman_metrics: dict[str, F64] | None
    traces: dict[str, Any]
    elapsed_s: float
    baseline_metrics: dict[str, dict[str, F64]] = field(default_factory=dict)
    baselines: dict[str, Any] = field(default_factory=dict)
    scores: dict[str, dict[str, Any]] = field(default_factory=dict)
    # the evidence of each filter's wall motion and (auto) the choice: Stepper.wall_motion
    wall_motion: dict[str, dict[str, Any]] = field(default_factory=dict)
    # what the user should know about the run: a map posterior piled up at its prior's edge
    warnings: list[str] = field(default_factory=list)

    def trace(self, name: str, fld: str, stat: str = "single") -> F64:
        """One per-step trace: ``stat`` is single (trial 0), mean, p10 or p90."""
        j = self._fields(name).index(fld)
        if stat == "single":
            return np.asarray(self.traces["single"][name][:, j])
        if name in self.traces["stats"]:
            return np.asarray(self.traces["stats"][name][:, j, ("mean", "p10", "p90").index(stat)])
        if name in self.traces["every"]:
            a = self.traces["every"][name][:, :, j]
            return np.asarray(
                a.mean(axis=0) if stat == "mean" else np.quantile(a, 0.1 if stat == "p10" else 0.9, axis=0)
            )
        return np.asarray(self.traces["single"][name][:, j])

    @property
    def map_truth(self) -> dict[str, float | None]:
        """The true map parameters of a simulated world (None where unknown: a log, or K and C of
        a rigid world), whichever the filters estimate."""
        p = self.config.params
        return map_truth(p, (True, True, True, p.ft_bias_prior != "known"), self.has_truth)

    def _fields(self, name: str) -> tuple[str, ...]:
        fields: dict[str, tuple[str, ...]] = self.traces.get("fields", {})
        if name in fields:
            return fields[name]
        if name in self.baseline_metrics:
            return BASELINE_FIELDS
        return KALMAN_FIELDS if name == "kalman" else out_fields(self.config.estimates_wall)

    def to_json(self) -> dict[str, Any]:
        """A JSON-able dict (NaN becomes null). Documented in README ("Result file")."""
        out: dict[str, Any] = {
            "csfilter_version": __version__,
            "config": self.config.to_dict(),
            "scenario": {
                "source": self.source,
                "dt": self.dt,
                "steps": self.steps_done,
                "trials": self.trials,
                "onset_time": self.onset_time,
                "has_truth": self.has_truth,
                "has_contact": self.has_contact,
                **({"map_truth": self.map_truth} if self.config.estimates_wall else {}),
            },
            "metrics": {pair_name(p): {k: summarize(v) for k, v in m.items()} for p, m in self.metrics.items()},
            "per_trial": {pair_name(p): {k: _list(v) for k, v in m.items()} for p, m in self.metrics.items()},
            "elapsed_s": self.elapsed_s,
        }
        if self.kalman_metrics is not None:
            out["metrics"]["kalman"] = {k: summarize(v) for k, v in self.kalman_metrics.items()}
            out["per_trial"]["kalman"] = {k: _list(v) for k, v in self.kalman_metrics.items()}
        for name, m in self.baseline_metrics.items():
            out["metrics"][name] = {k: summarize(v) for k, v in m.items()}
            out["per_trial"][name] = {k: _list(v) for k, v in m.items()}
        if self.baselines:
            out["baselines"] = self.baselines
        if self.scores:
            out["scores"] = self.scores
        if self.wall_motion:
            out["wall_motion"] = self.wall_motion
        if self.config.estimates_wall:
            out["map_prior"] = {"wall": describe_wall_prior(self.config.params)}
        if self.warnings:
            out["warnings"] = list(self.warnings)
        if self.traces:
            tr = self.traces
            out["traces"] = {
                "time": _list(tr["time"]),
                "fields": {
                    "filters": list(out_fields(False)),
                    "kalman": list(KALMAN_FIELDS),
                    **({"map": list(MAP_FIELDS)} if self.config.estimates_wall else {}),
                    **({"baselines": list(BASELINE_FIELDS)} if self.baseline_metrics else {}),
                },
                "truth": {k: _list(v) for k, v in tr["truth"].items()},
                "single": {
                    n: {f: _list(a[:, j]) for j, f in enumerate(self._fields(n))} for n, a in tr["single"].items()
                },
            }
            if tr["stats"]:
                out["traces"]["summary"] = {
                    n: {
                        f: {s: _list(a[:, j, i]) for i, s in enumerate(("mean", "p10", "p90"))}
                        for j, f in enumerate(self._fields(n))
                        if f in SUMMARY_FIELDS or n == "kalman" or n in self.baseline_metrics
                    }
                    for n, a in tr["stats"].items()
                }
            if tr["every"]:
                out["traces"]["every"] = {
                    n: {f: [_list(row) for row in a[:, :, j]] for j, f in enumerate(self._fields(n))}
                    for n, a in tr["every"].items()
                }
        return out

    def to_csv(self) -> str:
        """Per-step traces of trial 0 as CSV: one row per step, one column per (name, field)."""
        if not self.traces:
            raise ValueError("this run recorded no traces; run it with traces 'summary' or 'all'")
        tr = self.traces
        cols: list[tuple[str, F64]] = [("time", tr["truth"]["time"][1:])]
        for k, v in tr["truth"].items():
            if k != "time":
                cols.append((k, v[1:]))
        for n, a in tr["single"].items():
            for j, f in enumerate(self._fields(n)):
                cols.append((f"{n}:{f}", a[:, j]))
        for n, a in tr["stats"].items():
            for j, f in enumerate(self._fields(n)):
                if f in SUMMARY_FIELDS or n in self.baseline_metrics:
                    cols.append((f"{n}:{f}:mean", a[:, j, 0]))
        buf = io.StringIO()
        w = csv.writer(buf, lineterminator="\n")
        w.writerow([c for c, _ in cols])
        for i in range(len(cols[0][1])):
            w.writerow(["" if not math.isfinite(float(c[i])) else repr(float(c[i])) for _, c in cols])
        return buf.getvalue()


def _edge(p: Any, name: str, mean: F64, q05: F64, q95: F64) -> tuple[str, NDArray[np.bool_]] | None:
    """Whether the posterior of map parameter ``name`` (per trial: mean, q05, q95) piles up at
    its prior's edge: (what it does, the trials where it does), or None."""
    kind = getattr(p, f"{name}_prior")
    lo, hi = prior_support(p, name)
    if kind == "soft-uniform":
        a, b = getattr(p, f"{name}_prior_lo"), getattr(p, f"{name}_prior_hi")
        hit = (q05 < a) | (q95 > b)
        return ("lies beyond the flat core of its soft-uniform prior", hit) if hit.any() else None
    if math.isfinite(lo) and math.isfinite(hi):
        band = EDGE_FRACTION * (hi - lo)
        hit = (q05 <= lo + band) | (q95 >= hi - band)
        return (f"reaches within {100 * EDGE_FRACTION:g} % of its prior's end", hit) if hit.any() else None
    mu, sd = getattr(p, f"{name}_prior_mean"), getattr(p, f"{name}_prior_std")
    hit = np.abs(mean - mu) > EDGE_SIGMAS * sd
    return (f"is more than {EDGE_SIGMAS:g} std from its normal prior's mean", hit) if hit.any() else None


def _list(a: F64) -> list[float | None]:
    return [None if not math.isfinite(x) else x for x in np.asarray(a, np.float64).tolist()]


def run(
    config: RunConfig,
    scenario: Scenario | None = None,
    *,
    progress: Callable[[float], None] | None = None,
    should_stop: Callable[[], bool] | None = None,
) -> RunResult:
    """Run ``config`` to the end (on ``scenario``, default: simulated from the config)."""
    return Stepper(config, scenario).run(progress, should_stop)
