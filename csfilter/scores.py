"""Scores that rank honestly: the event ROC, the delay at a stated false-alarm rate, the
reliability diagram and the Brier score's decomposition, computed online for every lane.

A *lane* is anything that says "contact" or not at each row: a (filter, model) pair, whose
detected state is its confidence ≥ θ, or a baseline detector, whose detected state is its own
decision at a value of its threshold. :class:`Scorer` takes, block by block, a lane's detected
state at every value of a grid of thresholds and, for the lanes with a confidence, the confidence
itself. Its memory does not grow with the run: like :class:`~csfilter.metrics.EventMatcher` it
keeps only the crossings of the last event window.

The event ROC. At each threshold of the grid, the true events (touch-downs and lift-offs) and the
lane's crossings are matched exactly as the per-event metrics match them
(:class:`~csfilter.metrics.EventMatcher`: each true event takes the earliest unmatched crossing
of its type within ±W rows, a crossing matches at most one event, before row 1 both count as out
of contact), so at the lane's own threshold the ROC holds the very numbers the metrics report:
``touch_recall``, ``lift_recall``, ``touch_precision``, ``lift_precision``, ``touch_delay``,
``lift_delay`` (the mean signed delay of the matched crossings, s), ``false_touch_rate`` (false
touch-downs per second out of contact), ``false_lift_rate`` (false lift-offs per second in
contact), and ``false_rate``: both kinds of false alarm per second of the run. ``recall`` is the
mean of the touch-down and lift-off recalls over the types the truth holds. Every value is the
mean over trials of the per-trial value.

An event ROC is not monotone in the threshold in general: raising the threshold can split one
crossing into two (a dip of the confidence between them) or drop a crossing that matched, so
detection and false-alarm rates can each rise and fall along it. What is monotone is the
state-level ROC, ``row_tpr`` (fraction of the rows truly in contact detected) and ``row_fpr``
(fraction of the rows truly out of contact detected), also reported.

The operating point (:func:`operating_point`): among the thresholds whose mean ``false_rate`` is
at most :data:`FALSE_ALARM_BUDGET` (1 false alarm per second), the one with the highest mean
``recall`` (ties: the lower false-alarm rate, then the threshold nearest the lane's own, then the
lower one). Its recall and its
delays are "the detection rate and delay at ≤ 1 false alarm per second". The threshold is read
off the scored trials' own ROC, for filters and baselines alike.

The reliability diagram pools every scored row of every trial into :data:`RELIABILITY_BINS`
equal bins of the confidence ([0, 0.1), …, [0.9, 1.0]): per bin the count, the mean confidence
and the observed contact frequency. With N rows, n_k rows in bin k, f̄_k their mean
confidence, ō_k their contact frequency and ō the overall one, Murphy's decomposition is
``reliability`` = Σ n_k (f̄_k − ō_k)² / N, ``resolution`` = Σ n_k (ō_k − ō)² / N and
``uncertainty`` = ō (1 − ō). The Brier score of the binned forecasts (each confidence replaced by
its bin's mean), ``binned``, equals reliability − resolution + uncertainty exactly; the Brier
score of the confidences themselves adds the within-bin terms (Stephenson, Coelho and Jolliffe
2008): ``brier`` = reliability − resolution + uncertainty + ``within_variance`` −
``within_covariance``, with within_variance = Σ_k Σ_{i∈k} (f_i − f̄_k)² / N and
within_covariance = 2 Σ_k Σ_{i∈k} (f_i − f̄_k)(o_i − ō_k) / N. Sums are added row by row in time
order, so the scores do not depend on how the run was split into blocks.

One job: this file computes the lanes' scores online (the event ROC, delays, reliability, Brier); it
is long because the matcher's compiled kernel and the scorers that feed it share one state.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ._types import F64
from .kernel_cache import kernel, warmup

__all__ = [
    "CONFIDENCE_THRESHOLDS",
    "FALSE_ALARM_BUDGET",
    "RELIABILITY_BINS",
    "ROC_FIELDS",
    "EventCounter",
    "Scorer",
    "TrialwiseScorer",
    "brier_decomposition",
    "confidence_grid",
    "event_f1",
    "operating_point",
    "pooled_event_f1",
]

CONFIDENCE_THRESHOLDS: tuple[float, ...] = (
    0.01,
    0.02,
    0.05,
    *(round(0.05 * k, 2) for k in range(2, 19)),
    0.95,
    0.98,
    0.99,
)
"""The ROC's grid for a lane with a confidence (a filter, the IMM): 0.01 … 0.99, plus the run's
own detection threshold (:func:`confidence_grid`)."""
FALSE_ALARM_BUDGET = 1.0
"""False alarms per second (touch-downs and lift-offs together) allowed at the operating point."""
RELIABILITY_BINS = 10
ROC_FIELDS: tuple[str, ...] = (
    "touch_recall",
    "lift_recall",
    "recall",
    "touch_precision",
    "lift_precision",
    "touch_delay",
    "lift_delay",
    "false_touch_rate",
    "false_lift_rate",
    "false_rate",
    "row_tpr",
    "row_fpr",
)
# counts per (trial, threshold, type): crossings, matched, Σ delay (rows), false out of contact, false in contact
_CROSS, _MATCHED, _DELAY, _FALSE_OUT, _FALSE_IN = range(5)


def confidence_grid(threshold: float) -> F64:
    """:data:`CONFIDENCE_THRESHOLDS` with ``threshold`` (the run's detection threshold) added, sorted."""
    return np.unique(np.array([*CONFIDENCE_THRESHOLDS, float(threshold)], np.float64))


# --------------------------------------------------------------------------- the matcher, compiled
@kernel(nogil=True)
def _expire(t, r, window, ev_rows, ev_base, seen, front, ring, head, size, counts, i, g):  # type: ignore[no-untyped-def]
    """Drop the waiting items of type t older than r − window (missed events; false crossings)."""
    oldest = r - window
    k = front[i, g, t]
    while k < seen:
        j = k - ev_base
        if j >= 0 and ev_rows[j] >= oldest:
            break
        k += 1
    front[i, g, t] = k
    cap = ring.shape[3]
    while size[i, g, t] > 0:
        c = ring[i, g, t, head[i, g, t]]
        if (c >> 1) >= oldest:
            break
        counts[i, g, t, 3 + (c & 1)] += 1
        head[i, g, t] = (head[i, g, t] + 1) % cap
        size[i, g, t] -= 1


@kernel(nogil=True)
def _count_block(  # type: ignore[no-untyped-def]
    dec,
    true_c,
    rows,
    window,
    touch_rows,
    touch_base,
    touch_at,
    lift_rows,
    lift_base,
    lift_at,
    seen0,
    prev_dec,
    front,
    ring,
    head,
    size,
    counts,
    row_hits,
):
    """Match one block. dec (T, G, S) bool: the detected state; true_c (S,) bool; rows (S,) int64.

    touch_rows / lift_rows: the rows of the known events of each type from index *_base on;
    touch_at / lift_at (S,): the event index at each row, or −1; seen0 (2,): events before the block.
    State (in/out): prev_dec (T, G) bool; front (T, G, 2) the oldest waiting event's index (= the
    events seen when none waits); ring (T, G, 2, C) waiting crossings (row·2 + in contact), a ring
    from head of size; counts (T, G, 2, 5); row_hits (T, G, 2): detected rows truly [out, in].
    """
    n_t, n_g, n_s = dec.shape
    cap = ring.shape[3]
    any_event = (touch_at >= 0) | (lift_at >= 0)
    for i in range(n_t):
        for g in range(n_g):
            pd = prev_dec[i, g]
            seen_t = seen0[0]
            seen_l = seen0[1]
            for s in range(n_s):
                d = dec[i, g, s]
                r = rows[s]
                tc = true_c[s]
                if d:
                    row_hits[i, g, 1 if tc else 0] += 1
                if d != pd:  # a crossing of type t: touch-down (0) when rising, lift-off (1) when falling
                    t = 0 if d else 1
                    if t == 0:
                        _expire(0, r, window, touch_rows, touch_base, seen_t, front, ring, head, size, counts, i, g)
                        seen, ev_rows, base = seen_t, touch_rows, touch_base
                    else:
                        _expire(1, r, window, lift_rows, lift_base, seen_l, front, ring, head, size, counts, i, g)
                        seen, ev_rows, base = seen_l, lift_rows, lift_base
                    counts[i, g, t, 0] += 1
                    k = front[i, g, t]
                    if k < seen:  # the oldest waiting event takes it
                        counts[i, g, t, 1] += 1
                        counts[i, g, t, 2] += r - ev_rows[k - base]
                        front[i, g, t] = k + 1
                    else:
                        if size[i, g, t] >= cap:
                            raise RuntimeError("event matcher: crossing ring overflow")
                        ring[i, g, t, (head[i, g, t] + size[i, g, t]) % cap] = 2 * r + (1 if tc else 0)
                        size[i, g, t] += 1
                    pd = d
                if not any_event[s]:
                    continue
                for t in range(2):
                    k = touch_at[s] if t == 0 else lift_at[s]
                    if k < 0:
                        continue
                    if t == 0:
                        _expire(0, r, window, touch_rows, touch_base, seen_t, front, ring, head, size, counts, i, g)
                    else:
                        _expire(1, r, window, lift_rows, lift_base, seen_l, front, ring, head, size, counts, i, g)
                    if size[i, g, t] > 0:  # the oldest waiting crossing is matched
                        c = ring[i, g, t, head[i, g, t]]
                        head[i, g, t] = (head[i, g, t] + 1) % cap
                        size[i, g, t] -= 1
                        counts[i, g, t, 1] += 1
                        counts[i, g, t, 2] += (c >> 1) - r
                        front[i, g, t] = k + 1
                    if t == 0:
                        seen_t = k + 1
                    else:
                        seen_l = k + 1
            prev_dec[i, g] = pd


class EventCounter:
    """The event matcher of :class:`~csfilter.metrics.EventMatcher`, compiled and run at G
    thresholds at once, over ``trials`` trials: per (trial, threshold) and type, the events, the
    crossings, the matched ones and their delays, and the unmatched crossings by the true state.

    Feed blocks in time order with :meth:`update`; :meth:`counts` reads the totals at any time
    (items still waiting count as unmatched, as in the matcher's result).
    """

    def __init__(self, trials: int, thresholds: int, window: int, dt: float = 1.0):
        self.trials = trials
        self.window = window
        self.dt = dt
        cap = window // 2 + 2  # crossings of one type within W + 1 rows are at least 2 rows apart
        self._prev_dec = np.zeros((trials, thresholds), np.bool_)
        self._front = np.zeros((trials, thresholds, 2), np.int64)
        self._ring = np.zeros((trials, thresholds, 2, cap), np.int64)
        self._head = np.zeros((trials, thresholds, 2), np.int64)
        self._size = np.zeros((trials, thresholds, 2), np.int64)
        self._counts = np.zeros((trials, thresholds, 2, 5), np.int64)
        self._row_hits = np.zeros((trials, thresholds, 2), np.int64)
        self._events = [np.zeros(0, np.int64), np.zeros(0, np.int64)]  # recent event rows per type
        self._base = [0, 0]  # index of the first recent event
        self._seen = [0, 0]  # events so far per type
        self._prev_true = False
        self.rows_in = 0
        self.rows_out = 0

    def update(self, rows: NDArray[np.int64], detected: NDArray[np.bool_], true_contact: NDArray[np.bool_]) -> None:
        """rows (S,) ascending and later than before; detected (trials, S, G); true_contact (S,)."""
        true_contact = np.ascontiguousarray(true_contact, np.bool_)
        rows = np.ascontiguousarray(rows, np.int64)
        prev = np.concatenate([[self._prev_true], true_contact[:-1]])
        self._prev_true = bool(true_contact[-1])
        at = []
        for t, mask in enumerate((true_contact & ~prev, ~true_contact & prev)):
            new = rows[mask]
            idx = np.full(rows.size, -1, np.int64)
            idx[mask] = self._seen[t] + np.arange(new.size)
            at.append(idx)
            self._events[t] = np.concatenate([self._events[t], new])
        _count_block(
            np.ascontiguousarray(np.asarray(detected, np.bool_).transpose(0, 2, 1)),  # (trials, G, S): rows inner
            true_contact,
            rows,
            self.window,
            self._events[0],
            self._base[0],
            at[0],
            self._events[1],
            self._base[1],
            at[1],
            np.array(self._seen, np.int64),
            self._prev_dec,
            self._front,
            self._ring,
            self._head,
            self._size,
            self._counts,
            self._row_hits,
        )
        last = int(rows[-1])
        for t in range(2):
            self._seen[t] += int((at[t] >= 0).sum())
            keep = self._events[t] >= last - self.window  # older events can match nothing any more
            self._base[t] += int((~keep).sum())
            self._events[t] = self._events[t][keep]
        n_in = int(true_contact.sum())
        self.rows_in += n_in
        self.rows_out += true_contact.size - n_in

    @property
    def events(self) -> tuple[int, int]:
        """True (touch-downs, lift-offs) so far."""
        return self._seen[0], self._seen[1]

    def counts(self) -> dict[str, NDArray[np.int64]]:
        """(trials, G, 2) per type [touch, lift]: crossings, matched, delay_rows (Σ crossing − event
        row of the matched), false_out, false_in (unmatched crossings at rows truly out of / in
        contact, waiting ones included); (trials, G, 2) row_hits: detected rows truly [out, in]."""
        c = self._counts
        false = c[..., _FALSE_OUT : _FALSE_IN + 1].copy()
        if self._size.any():  # waiting crossings count as unmatched, by their true state: all slots at once
            cap = self._ring.shape[3]
            held = (np.arange(cap) - self._head[..., None]) % cap < self._size[..., None]  # the occupied slots
            flag = self._ring & 1
            false[..., 0] += (held & (flag == 0)).sum(axis=3)
            false[..., 1] += (held & (flag == 1)).sum(axis=3)
        return {
            "crossings": c[..., _CROSS].copy(),
            "matched": c[..., _MATCHED].copy(),
            "delay_rows": c[..., _DELAY].copy(),
            "false_out": false[..., 0],
            "false_in": false[..., 1],
            "row_hits": self._row_hits.copy(),
        }


def event_f1(counter: EventCounter) -> tuple[F64, F64]:
    """The event F1 per threshold (G,) over touch-downs and lift-offs together, pooled over trials:
    2·matched / (true events + crossings), the harmonic mean of the events' precision and recall
    (1 where there was nothing to detect and nothing was claimed); and the false alarms per second
    of the run (G,), pooled.

    One F1 over both types, not the mean of one per type: a world without lift-offs would give
    the lift-off F1 no value but 0 (any crossing) or 1 (none), so a detector that never fires
    would outscore one that finds every touch-down and raises one false alarm."""
    return pooled_event_f1([counter])


def pooled_event_f1(counters: Sequence[EventCounter]) -> tuple[F64, F64]:
    """:func:`event_f1` pooled over counters that each saw their own truth (one per trial of a
    world whose trials differ): the same sums, over every counter's trials."""
    events = matched = crossings = false = 0.0
    rows = 0
    for counter in counters:
        c = counter.counts()
        events += float(sum(counter.events)) * counter.trials
        matched = matched + c["matched"].sum(axis=(0, 2)).astype(np.float64)  # (G,)
        crossings = crossings + c["crossings"].sum(axis=(0, 2)).astype(np.float64)
        false = false + (c["false_out"][..., 0] + c["false_in"][..., 1]).sum(axis=0).astype(np.float64)
        rows += (counter.rows_in + counter.rows_out) * counter.trials
    den = events + np.asarray(crossings, np.float64)
    with np.errstate(invalid="ignore", divide="ignore"):
        f1 = np.where(den > 0, 2.0 * np.asarray(matched) / np.maximum(den, 1.0), 1.0)
    return f1, np.asarray(false, np.float64) / max(rows, 1) / counters[0].dt


# --------------------------------------------------------------------------- reliability, compiled
@kernel(nogil=True)
def _reliability_block(conf, true_c, bins, sums):  # type: ignore[no-untyped-def]
    """conf (T, S), true_c (S,); sums (bins, 5) += per bin: n, Σf, Σo, Σf², Σf·o, row by row in
    time order (trials within a row), so the totals do not depend on the blocks."""
    n_t, n_s = conf.shape
    for s in range(n_s):
        o = 1.0 if true_c[s] else 0.0
        for i in range(n_t):
            f = conf[i, s]
            if not (f >= 0.0 and f <= 1.0):
                continue
            k = min(int(f * bins), bins - 1)
            sums[k, 0] += 1.0
            sums[k, 1] += f
            sums[k, 2] += o
            sums[k, 3] += f * f
            sums[k, 4] += f * o


def brier_decomposition(sums: F64) -> dict[str, float | None]:
    """Murphy's decomposition from per-bin sums (bins, 5) = n, Σf, Σo, Σf², Σf·o (see the module
    docstring): brier, binned, reliability, resolution, uncertainty, within_variance,
    within_covariance (None without rows)."""
    bins = sums.tolist()  # ten bins: plain floats, in bin order
    total = sum(b[0] for b in bins)
    if total == 0:
        return dict.fromkeys(
            ("brier", "binned", "reliability", "resolution", "uncertainty", "within_variance", "within_covariance")
        )
    obar = sum(b[2] for b in bins) / total
    rel = res = wbv = wbc = binned = brier = 0.0
    for n, sf, so, sff, sfo in bins:
        # Σ (f − o)² = Σf² − 2Σfo + Σo (o is 0 or 1)
        brier += sff - 2.0 * sfo + so
        if n == 0:
            continue
        fk, ok = sf / n, so / n
        rel += n * (fk - ok) ** 2
        res += n * (ok - obar) ** 2
        # Σ_i (f_i − f̄)² = Σf² − n f̄², Σ_i (f_i − f̄)(o_i − ō_k) = Σfo − n f̄ ō_k
        wbv += sff - n * fk * fk
        wbc += sfo - n * fk * ok
        binned += n * fk * fk - 2.0 * fk * so + so
    return {
        "brier": brier / total,
        "binned": binned / total,
        "reliability": rel / total,
        "resolution": res / total,
        "uncertainty": obar * (1.0 - obar),
        "within_variance": wbv / total,
        "within_covariance": 2.0 * wbc / total,
    }


@kernel(nogil=True)
def _roc_table(matched, crossings, delay, false_out, false_in, hits, ev_t, ev_l, rows_in, rows_out, dt, out):  # type: ignore[no-untyped-def]
    """out (T, F, G): the ROC_FIELDS from the counts (T, G, 2) per type; NaN where undefined. The
    same arithmetic as the per-event metrics (a ratio, then × dt), so the values agree to the bit."""
    nan = np.nan
    t_in = rows_in * dt
    t_out = rows_out * dt
    total = t_in + t_out
    n_t, n_g = matched.shape[0], matched.shape[1]
    for i in range(n_t):
        for g in range(n_g):
            for t in range(2):
                m = float(matched[i, g, t])
                c = float(crossings[i, g, t])
                ev = ev_t if t == 0 else ev_l
                out[i, t, g] = m / ev if ev > 0 else nan  # touch_recall, lift_recall
                out[i, 3 + t, g] = m / c if c > 0 else nan  # precisions
                out[i, 5 + t, g] = delay[i, g, t] / m * dt if m > 0 else nan  # delays
            if ev_t > 0 and ev_l > 0:
                out[i, 2, g] = (out[i, 0, g] + out[i, 1, g]) / 2.0
            elif ev_t > 0:
                out[i, 2, g] = out[i, 0, g]
            elif ev_l > 0:
                out[i, 2, g] = out[i, 1, g]
            else:
                out[i, 2, g] = nan
            out[i, 7, g] = false_out[i, g, 0] / t_out if t_out > 0 else nan
            out[i, 8, g] = false_in[i, g, 1] / t_in if t_in > 0 else nan
            out[i, 9, g] = (false_out[i, g, 0] + false_in[i, g, 1]) / total if total > 0 else nan
            out[i, 10, g] = hits[i, g, 1] / rows_in if rows_in > 0 else nan
            out[i, 11, g] = hits[i, g, 0] / rows_out if rows_out > 0 else nan


# --------------------------------------------------------------------------- a lane's scores
class Scorer:
    """The scores of one lane over ``trials`` trials (see the module docstring).

    ``thresholds`` (G,): the ROC's grid in the lane's own units (a confidence for a filter, the
    detector's threshold for a baseline), ascending as given; ``used`` the index of the lane's
    own threshold in it (where the per-event metrics are read); ``name``/``unit`` say what the
    thresholds are. ``window`` is the event window W in rows, ``dt`` the time step in s.
    ``confidence``: whether the lane has a confidence to score the calibration of.
    """

    def __init__(
        self,
        trials: int,
        dt: float,
        window: int,
        thresholds: Sequence[float] | F64,
        used: int,
        *,
        name: str = "confidence",
        unit: str = "",
        confidence: bool = True,
    ):
        self.trials = trials
        self.dt = dt
        self.thresholds = np.asarray(thresholds, np.float64)
        self.used = int(used)
        self.name = name
        self.unit = unit
        self.events = EventCounter(trials, self.thresholds.size, window, dt)
        self._sums = np.zeros((RELIABILITY_BINS, 5)) if confidence else None

    def update(
        self,
        rows: NDArray[np.int64],
        detected: NDArray[np.bool_],
        true_contact: NDArray[np.bool_],
        confidence: F64 | None = None,
    ) -> None:
        """One block: rows (S,); detected (trials, S, G) at each threshold; true_contact (S,);
        confidence (trials, S) in [0, 1] (for the reliability diagram)."""
        self.events.update(rows, detected, true_contact)
        if self._sums is not None and confidence is not None:
            _reliability_block(
                np.ascontiguousarray(confidence, np.float64),
                np.ascontiguousarray(true_contact, np.bool_),
                RELIABILITY_BINS,
                self._sums,
            )

    def roc(self) -> dict[str, F64]:
        """Per (trial, threshold) (trials, G): every :data:`ROC_FIELDS` value (NaN where undefined)."""
        return dict(zip(ROC_FIELDS, np.moveaxis(self._table(), 1, 0), strict=True))

    def _table(self) -> F64:
        """(trials, F, G): the ROC_FIELDS per trial and threshold."""
        c = self.events.counts()
        ev = self.events.events
        out = np.empty((self.trials, len(ROC_FIELDS), self.thresholds.size))
        _roc_table(
            c["matched"],
            c["crossings"],
            c["delay_rows"],
            c["false_out"],
            c["false_in"],
            c["row_hits"],
            float(ev[0]),
            float(ev[1]),
            float(self.events.rows_in),
            float(self.events.rows_out),
            self.dt,
            out,
        )
        return out

    def result(self) -> dict[str, Any]:
        """The lane's scores as JSON-able values (None where undefined): threshold name, unit and
        grid, the used threshold, the ROC (each field's mean over trials per threshold), the
        operating point at :data:`FALSE_ALARM_BUDGET`, the reliability diagram and the Brier
        decomposition (None for a lane without a confidence)."""
        table = self._table()
        per = dict(zip(ROC_FIELDS, np.moveaxis(table, 1, 0), strict=True))
        means = _nanmean(table)  # (trials, F, G) → (F, G)
        by_field = dict(zip(ROC_FIELDS, means, strict=True))
        out: dict[str, Any] = {
            "threshold": {"name": self.name, "unit": self.unit, "used": float(self.thresholds[self.used])},
            "trials": self.trials,
            "events": dict(zip(("touch", "lift"), self._event_totals(), strict=True)),
            "roc": {"thresholds": self.thresholds.tolist(), **{k: _nums(v) for k, v in by_field.items()}},
            "at_false_rate": _operating(by_field, per["recall"], self.thresholds, FALSE_ALARM_BUDGET, self.used),
            "reliability": None,
            "brier": None,
        }
        sums = self._reliability_sums()
        if sums is not None:
            out["reliability"] = _reliability(sums)
            out["brier"] = brier_decomposition(sums)
        return out

    def _event_totals(self) -> tuple[int, int]:
        """True (touch-downs, lift-offs) of the scored trials, summed over trials' own truths."""
        return self.events.events

    def _reliability_sums(self) -> F64 | None:
        return self._sums


class TrialwiseScorer(Scorer):
    """:class:`Scorer` for trials that each have their own truth (a MuJoCo world draws each
    trial's physics): one single-trial scorer per trial, each fed its trial's row of the (trials, S)
    truth, so every event is matched against that trial's own events. The ROC table is the trials'
    tables stacked; the reliability diagram pools every trial's rows, as :class:`Scorer` does; the
    event counts are the trials' totals."""

    def __init__(
        self,
        trials: int,
        dt: float,
        window: int,
        thresholds: Sequence[float] | F64,
        used: int,
        *,
        name: str = "confidence",
        unit: str = "",
        confidence: bool = True,
    ):
        super().__init__(trials, dt, 0, thresholds, used, name=name, unit=unit, confidence=confidence)
        self._each = [
            Scorer(1, dt, window, thresholds, used, name=name, unit=unit, confidence=confidence) for _ in range(trials)
        ]

    def update(
        self,
        rows: NDArray[np.int64],
        detected: NDArray[np.bool_],
        true_contact: NDArray[np.bool_],
        confidence: F64 | None = None,
    ) -> None:
        """As :meth:`Scorer.update`, with true_contact (trials, S) (or (S,), shared)."""
        truth = np.broadcast_to(true_contact, (self.trials, np.asarray(rows).size))
        for i, one in enumerate(self._each):
            one.update(rows, detected[i : i + 1], truth[i], None if confidence is None else confidence[i : i + 1])

    def _table(self) -> F64:
        return np.concatenate([one._table() for one in self._each], axis=0)

    def _event_totals(self) -> tuple[int, int]:
        totals = [one.events.events for one in self._each]
        return sum(t[0] for t in totals), sum(t[1] for t in totals)

    def _reliability_sums(self) -> F64 | None:
        if self._sums is None:
            return None
        return np.sum([one._sums for one in self._each], axis=0)


def operating_point(
    per: dict[str, F64], thresholds: F64, budget: float = FALSE_ALARM_BUDGET, used: int | None = None
) -> dict[str, Any] | None:
    """The best threshold with a mean false-alarm rate ≤ ``budget`` (see the module docstring):
    its threshold and index, the means over trials of recall, touch_recall, lift_recall,
    touch_delay, lift_delay (s), false_rate, and ``per_trial_recall`` (trials,) for paired
    comparisons. Ties go to the lower false-alarm rate, then to the threshold nearest the lane's
    own (index ``used``), then to the lower one. None when no threshold meets the budget or no
    recall is defined."""
    means = {
        k: _nanmean(per[k])
        for k in ("false_rate", "recall", "touch_recall", "lift_recall", "touch_delay", "lift_delay")
    }
    return _operating(means, per["recall"], thresholds, budget, used)


def _operating(
    means: dict[str, F64], per_recall: F64, thresholds: F64, budget: float, used: int | None
) -> dict[str, Any] | None:
    """:func:`operating_point` from the means over trials (G,) per field and the per-trial recall."""
    fr, rec = means["false_rate"], means["recall"]
    ok = np.flatnonzero(np.isfinite(fr) & (fr <= budget) & np.isfinite(rec))
    if ok.size == 0:
        return None
    home = 0 if used is None else used
    j = min(ok.tolist(), key=lambda j: (-rec[j], fr[j], abs(j - home), j))
    return {
        "budget": budget,
        "threshold": float(thresholds[j]),
        "index": int(j),
        "recall": _num(rec[j]),
        "touch_recall": _num(means["touch_recall"][j]),
        "lift_recall": _num(means["lift_recall"][j]),
        "touch_delay": _num(means["touch_delay"][j]),
        "lift_delay": _num(means["lift_delay"][j]),
        "false_rate": _num(fr[j]),
        "per_trial_recall": _nums(per_recall[:, j]),
    }


def _nanmean(a: F64) -> F64:
    """Mean over trials (axis 0) of the finite values; NaN where none."""
    ok = np.isfinite(a)
    n = ok.sum(axis=0)
    s = np.where(ok, a, 0.0).sum(axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(n > 0, s / np.maximum(n, 1), np.nan)


def _num(x: float) -> float | None:
    x = float(x)
    return x if math.isfinite(x) else None


def _nums(a: F64) -> list[float | None]:
    return [x if math.isfinite(x) else None for x in np.asarray(a, np.float64).tolist()]


_EDGES = [k / RELIABILITY_BINS for k in range(RELIABILITY_BINS + 1)]


def _reliability(sums: F64) -> dict[str, Any]:
    n = sums[:, 0]
    with np.errstate(invalid="ignore", divide="ignore"):
        conf = np.where(n > 0, sums[:, 1] / np.maximum(n, 1), np.nan)
        freq = np.where(n > 0, sums[:, 2] / np.maximum(n, 1), np.nan)
    return {
        "lo": _EDGES[:-1],
        "hi": _EDGES[1:],
        "count": [int(x) for x in n.tolist()],
        "confidence": _nums(conf),
        "frequency": _nums(freq),
    }


@warmup(__name__)
def _warm() -> None:
    sc = Scorer(2, 0.002, 5, [0.25, 0.5], 1)
    conf = np.array([[0.0, 0.6, 0.7, 0.2], [0.9, 0.1, 0.8, 0.8]])
    truth = np.array([False, True, True, False])
    sc.update(np.arange(1, 5), conf[:, :, None] >= sc.thresholds, truth, conf)
    sc.result()
