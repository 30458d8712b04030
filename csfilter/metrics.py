"""Metrics of tracking and contact prediction, computed online, block by block.

:class:`MetricAccumulator` consumes a filter's per-step outputs as they are produced, so a batch
run needs no history (the event matcher keeps only the crossings and events of the last
tolerance window, and one delay per detected event). Each metric is per trial; :func:`summarize`
reduces trials to mean / std / 10-50-90 % quantiles. With rows r = 1 … K, θ the detection
threshold and W the event window (``event_window``):

Tracking:

- ``rmse_pos_pre``, ``rmse_vel_pre``: RMS error of the posterior mean against the truth over the
  rows before the onset (the whole run if contact never happens), m and m/s.
- ``rmse_pos``: RMS position error over the whole run, m.
- ``rmse_obs``: RMS distance of the estimate to the observations (needs no truth), m.

Contact events, every one of them, in both directions. A *true event* is a row where the true
contact flag changes: a touch-down (out → in) or a lift-off (in → out). A *crossing* is a row
where the filter's detected state (confidence ≥ θ) changes the same way. Before row 1 both count
as out of contact. Each true event is matched to the earliest still unmatched crossing of its
type within ±W of it (events taken in time order; a crossing matches at most one event):

- ``touch_events``, ``lift_events``: true events of each type.
- ``touch_recall``, ``lift_recall``: fraction of the true events matched (NaN without events).
- ``touch_precision``, ``lift_precision``: fraction of the filter's crossings matched to a true
  event (NaN without crossings).
- ``touch_delay_mean`` / ``_median``, ``lift_delay_mean`` / ``_median``: signed delay of the
  matched crossings after their events, s (negative: early; NaN when none matched).
- ``false_touch_rate``: unmatched touch-down crossings at rows truly out of contact, per second
  out of contact, 1/s (false contacts: each spurious "contact" episode counts once);
  ``false_lift_rate``: unmatched lift-off crossings at rows truly in contact, per second in
  contact, 1/s (false releases).
- ``state_accuracy``: fraction of rows where the detected state equals the true one.
- ``post_confidence``: mean confidence over the rows truly in contact; ``off_confidence``: mean
  confidence over the rows truly out of contact (0 is right). Each alone can be perfect for a
  filter that always (never) says "contact"; read them together.
- ``false_alarm``: 1 if the confidence reached θ more than W before the first onset, else 0
  (a crossing within the window is an early detection, not a false alarm).
- ``brier``: mean squared difference of the confidence and the true contact flag (calibration;
  0 is perfect, 0.25 is a constant ½).
- ``tv_confidence``: total variation of the confidence over the run, Σ|c_r − c_{r−1}|.

First-onset metrics (the original definitions, kept unchanged; they look only at the first true
onset and its first crossing):

- ``detection_delay``: time from the onset to the first row at or after it with confidence ≥ θ,
  s (NaN when never detected). It is 0 when an alarm raised before the onset persists, so it
  rewards early alarms; ``touch_delay_*`` do not.
- ``false_alarm_any``: 1 if the confidence reached θ at any row before the onset, else 0 (even a
  single step early).
- ``false_alarm_lead``: how long before the onset the first such crossing came, s (NaN if none).
- ``drops``: times the confidence fell from ≥ θ to < θ after the detection.

Diagnostics: ``resamples``, ``resets``, ``lost``: counts of those step diagnostics; ``min_ess``;
``final_unique``.

With the wall estimated (the map), also (MAP_METRICS; the truth is the simulated world's wall,
and its K and C when the world is compliant):

- ``wall_estimate``: the posterior mean of the wall at the last row, m (needs no truth).
- ``wall_error``: |posterior mean − true wall| at the last row, m.
- ``wall_rmse``, ``wall_rmse_post``: RMS error of the posterior mean over the whole run and over
  the rows from the onset on, m (the map error over time is the trace ``wall_mean`` − truth).
- ``wall_std``, ``wall_width90``: posterior std and width of the 90 % interval (q95 − q05) at
  the last row, m (need no truth).
- ``wall_cover50``, ``wall_cover90``: 1 if the truth lies in the central 50 % (q25 … q75) or
  90 % (q05 … q95) interval at the last row, else 0: their means over trials are the coverages.
- ``wall_cover90_post``: fraction of the rows from the onset on whose 90 % interval holds the truth.
- ``wall_converge_time``: time from the onset to the first row at or after it whose 90 % interval
  is narrower than ``converge_width`` and holds the truth, s (NaN if never).
- ``stiffness_error``, ``stiffness_cover50``, ``stiffness_cover90`` and the same for
  ``damping``: as for the wall, where that parameter is estimated.

A metric that needs a truth the scenario lacks is NaN.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from ._types import F64
from .params import Params

__all__ = [
    "MAP_METRICS",
    "METRICS",
    "EventMatcher",
    "MetricAccumulator",
    "TrialwiseAccumulator",
    "map_metric_names",
    "map_truth",
    "summarize",
]

METRICS: dict[str, tuple[str, str]] = {
    "rmse_pos_pre": ("m", "pre-contact position RMSE"),
    "rmse_vel_pre": ("m/s", "pre-contact velocity RMSE"),
    "rmse_pos": ("m", "position RMSE, whole run"),
    "rmse_obs": ("m", "RMS distance estimate to observations"),
    "touch_events": ("", "true touch-downs"),
    "touch_recall": ("", "touch-downs detected within the window (recall)"),
    "touch_precision": ("", "touch-down crossings matching a true touch-down (precision)"),
    "touch_delay_mean": ("s", "mean delay of detected touch-downs (negative: early)"),
    "touch_delay_median": ("s", "median delay of detected touch-downs (negative: early)"),
    "lift_events": ("", "true lift-offs"),
    "lift_recall": ("", "lift-offs detected within the window (recall)"),
    "lift_precision": ("", "lift-off crossings matching a true lift-off (precision)"),
    "lift_delay_mean": ("s", "mean delay of detected lift-offs (negative: early)"),
    "lift_delay_median": ("s", "median delay of detected lift-offs (negative: early)"),
    "false_touch_rate": ("1/s", "false touch-downs per second out of contact"),
    "false_lift_rate": ("1/s", "false lift-offs per second in contact"),
    "state_accuracy": ("", "fraction of steps with the right contact state"),
    "post_confidence": ("", "mean confidence while in contact"),
    "off_confidence": ("", "mean confidence while out of contact"),
    "false_alarm": ("", "alarm more than the event window before the onset (fraction of trials)"),
    "brier": ("", "Brier score of the contact confidence"),
    "tv_confidence": ("", "total variation of the confidence, Σ|Δc|"),
    "detection_delay": ("s", "first-onset detection delay"),
    "false_alarm_any": ("", "first onset: any alarm before it (fraction of trials)"),
    "false_alarm_lead": ("s", "first onset: lead of the first early alarm"),
    "drops": ("", "confidence drops after detection"),
    "resamples": ("", "resampling steps"),
    "resets": ("", "weight resets (all weights vanished)"),
    "lost": ("", "steps with every likelihood below float64 range"),
    "min_ess": ("", "smallest ESS"),
    "final_unique": ("", "distinct lineages at the end (SIR: distinct particles)"),
}
KALMAN_METRICS = ("rmse_pos_pre", "rmse_vel_pre", "rmse_pos", "rmse_obs")
# the metrics that need a confidence and a true contact flag
_CONTACT_METRICS = tuple(
    k
    for k in METRICS
    if k not in KALMAN_METRICS and k not in ("resamples", "resets", "lost", "min_ess", "final_unique")
)
MAP_METRICS: dict[str, tuple[str, str]] = {
    "wall_estimate": ("m", "posterior mean of the wall at the end"),
    "wall_error": ("m", "wall estimate error at the end"),
    "wall_rmse": ("m", "RMS wall estimate error, whole run"),
    "wall_rmse_post": ("m", "RMS wall estimate error from the onset on"),
    "wall_std": ("m", "posterior std of the wall at the end"),
    "wall_width90": ("m", "width of the wall's 90 % interval at the end"),
    "wall_cover50": ("", "true wall in the 50 % interval at the end (fraction of trials)"),
    "wall_cover90": ("", "true wall in the 90 % interval at the end (fraction of trials)"),
    "wall_cover90_post": ("", "fraction of rows from the onset on whose 90 % interval holds the true wall"),
    "wall_converge_time": ("s", "time from the onset until the 90 % interval is narrow and holds the truth"),
    "stiffness_error": ("N/m", "stiffness estimate error at the end"),
    "stiffness_cover50": ("", "true K in the 50 % interval at the end (fraction of trials)"),
    "stiffness_cover90": ("", "true K in the 90 % interval at the end (fraction of trials)"),
    "damping_error": ("N·s/m", "damping estimate error at the end"),
    "damping_cover50": ("", "true C in the 50 % interval at the end (fraction of trials)"),
    "damping_cover90": ("", "true C in the 90 % interval at the end (fraction of trials)"),
}
_WALL_METRICS = tuple(k for k in MAP_METRICS if k.startswith("wall_"))


def map_metric_names(estimated: tuple[bool, bool, bool]) -> tuple[str, ...]:
    """The map metrics of a filter that estimates (wall, K, C) as flagged."""
    out = list(_WALL_METRICS)
    for name, est in (("stiffness", estimated[1]), ("damping", estimated[2])):
        if est:
            out += [f"{name}_error", f"{name}_cover50", f"{name}_cover90"]
    return tuple(out)


def map_truth(params: Params, estimated: tuple[bool, bool, bool], simulated: bool) -> dict[str, float | None]:
    """The true value of each estimated map parameter (None: unknown, e.g. a recorded log, or
    K and C of a rigid world, which have no true value). A MuJoCo world's is
    :func:`csfilter.worlds.map_truth`: the wall's surface (the foot's ground where it settles),
    and K, C only where its contact is a Voigt–Kelvin wall."""
    if simulated and params.world != "closed-form":
        from .worlds import map_truth as world_map_truth

        world = world_map_truth(params)
        keep = ("wall", *(n for n, e in (("stiffness", estimated[1]), ("damping", estimated[2])) if e))
        return {k: world[k] for k in keep}
    compliant = simulated and params.truth_model == "compliant"
    out: dict[str, float | None] = {"wall": params.wall if simulated else None}
    if estimated[1]:
        out["stiffness"] = params.truth_stiffness if compliant else None
    if estimated[2]:
        out["damping"] = params.truth_damping if compliant else None
    return out


def _seq_add(acc: F64, block: F64) -> F64:
    """acc + Σ_j block[:, j], added strictly left to right (np.cumsum is sequential, unlike np.sum).

    So a trial's sums do not depend on how the steps were split into blocks or how many trials
    share the batch: a live session stepping one row at a time and a batch run agree to the bit.
    """
    return np.cumsum(np.concatenate([acc[:, None], block], axis=1), axis=1)[:, -1]


class EventMatcher:
    """Online matching of true events to the filter's crossings of one type, per trial.

    Feed rows in time order with :meth:`add` (events and crossings of a block, any block size).
    Each true event is matched to the earliest unmatched crossing within ±``window`` rows; a
    crossing that arrives while an event waits is matched to the oldest waiting one. Only items
    of the last ``window`` rows are kept (one queue per trial is non-empty at a time), so the
    state is bounded and the outcome does not depend on how the rows were split into blocks.
    Unmatched crossings are counted by the true contact state at their row.
    """

    def __init__(self, trials: int, window: int):
        self.window = window
        self.events = np.zeros(trials, np.int64)
        self.crossings = np.zeros(trials, np.int64)
        self.delays: list[list[int]] = [[] for _ in range(trials)]  # rows, crossing − event
        self._false = np.zeros((trials, 2), np.int64)  # unmatched crossings [out of, in] contact
        self._waiting_events: list[list[int]] = [[] for _ in range(trials)]
        self._waiting_crossings: list[list[tuple[int, bool]]] = [[] for _ in range(trials)]

    def add(
        self,
        event_rows: NDArray[np.int64],
        crossing_rows: list[NDArray[np.int64]],
        crossing_in_contact: list[NDArray[np.bool_]],
    ) -> None:
        """event_rows (E,): rows of true events (the same for every trial); per trial, the rows of
        its crossings and the true contact flag at each; all ascending and later than before."""
        self.events += event_rows.size
        for i, cross in enumerate(crossing_rows):
            self.crossings[i] += cross.size
            if cross.size == 0 and event_rows.size == 0:
                continue
            # merge in time order; at the same row the crossing goes first, so that it can close
            # an older waiting event and the new event then takes the earliest waiting crossing
            items = sorted(
                [(int(r), 0, bool(c)) for r, c in zip(cross, crossing_in_contact[i], strict=True)]
                + [(int(r), 1, False) for r in event_rows]
            )
            ev, cr, delays = self._waiting_events[i], self._waiting_crossings[i], self.delays[i]
            for row, is_event, in_contact in items:
                oldest = row - self.window
                while ev and ev[0] < oldest:
                    ev.pop(0)  # missed: no crossing within the window
                while cr and cr[0][0] < oldest:
                    self._false[i, int(cr.pop(0)[1])] += 1  # no event within the window
                if is_event:
                    if cr:
                        delays.append(cr.pop(0)[0] - row)
                    else:
                        ev.append(row)
                elif ev:
                    delays.append(row - ev.pop(0))
                else:
                    cr.append((row, in_contact))

    def result(self, dt: float) -> dict[str, F64]:
        """Per trial (trials,): events, recall, precision, delay_mean and delay_median (s), and
        the unmatched crossings at rows truly out of contact (false_out) and in contact (false_in).
        Items still waiting count as unmatched (the run ended within their window)."""
        matched = np.array([len(d) for d in self.delays], np.float64)
        with np.errstate(invalid="ignore", divide="ignore"):
            recall = np.where(self.events > 0, matched / np.maximum(self.events, 1), np.nan)
            precision = np.where(self.crossings > 0, matched / np.maximum(self.crossings, 1), np.nan)
        false = self._false.astype(np.float64)
        for i, cr in enumerate(self._waiting_crossings):
            for _, in_contact in cr:
                false[i, int(in_contact)] += 1
        return {
            "events": self.events.astype(np.float64),
            "recall": recall,
            "precision": precision,
            "delay_mean": np.array([np.mean(d) * dt if d else np.nan for d in self.delays]),
            "delay_median": np.array([np.median(d) * dt if d else np.nan for d in self.delays]),
            "false_out": false[:, 0],
            "false_in": false[:, 1],
        }


class MetricAccumulator:
    """Online metrics for ``trials`` trials. Call :meth:`update` per block, then :meth:`result`.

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
        (see :func:`map_truth`); None for a known map (no map metrics)."""
        self.trials = trials
        self.dt = dt
        self.threshold = threshold
        self.window_rows = math.floor(window / dt + 1e-9)
        self._touch = EventMatcher(trials, self.window_rows)
        self._lift = EventMatcher(trials, self.window_rows)
        self._prev_true = False
        self._n_in = 0
        self._n_right = np.zeros(trials)
        self._off_sum = np.zeros(trials)
        self._tv = np.zeros(trials)
        self._prev_conf = np.full(trials, np.nan)
        z = np.zeros(trials)
        self._sse_pos_pre, self._sse_vel_pre, self._sse_pos, self._sse_obs = z.copy(), z.copy(), z.copy(), z.copy()
        self._n_pre = 0
        self._n_all = 0
        self._n_obs = np.zeros(trials)
        self._detect_row = np.full(trials, -1)
        self._alarm_row = np.full(trials, -1)
        self._post_sum = z.copy()
        self._n_post = 0
        self._drops = z.copy()
        self._above = np.zeros(trials, bool)
        self._brier = z.copy()
        self._n_brier = 0
        self._resamples, self._resets, self._lost = z.copy(), z.copy(), z.copy()
        self._min_ess = np.full(trials, np.inf)
        self._unique = np.full(trials, np.nan)
        self.onset: int | None = None
        self._has_truth = False
        self._has_contact = False
        self.map_truth = map_truth
        self.converge_width = converge_width
        if map_truth is not None:
            self._map_last: dict[str, F64] = {}
            self._wall_sse = z.copy()
            self._wall_sse_post = z.copy()
            self._wall_cover_post = z.copy()
            self._n_wall = 0
            self._n_wall_post = 0
            self._converge_row = np.full(trials, -1)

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
        mx = out["mean_x"]
        if true_contact is not None:
            self._has_contact = True
            if self.onset is None and true_contact.any():
                self.onset = int(rows[np.argmax(true_contact)])
            pre = rows < self.onset if self.onset is not None else np.ones(rows.size, bool)
        else:
            pre = np.ones(rows.size, bool)
        if true_x is not None and true_v is not None:
            self._has_truth = True
            ex = mx - true_x
            ev = out["mean_v"] - true_v
            self._sse_pos = _seq_add(self._sse_pos, ex * ex)
            self._sse_pos_pre = _seq_add(self._sse_pos_pre, np.where(pre, ex * ex, 0.0))
            self._sse_vel_pre = _seq_add(self._sse_vel_pre, np.where(pre, ev * ev, 0.0))
            self._n_pre += int(pre.sum())
            self._n_all += rows.size
        eo = mx - obs
        ok = np.isfinite(eo)
        self._sse_obs = _seq_add(self._sse_obs, np.where(ok, eo * eo, 0.0))
        self._n_obs += ok.sum(axis=1)
        if "confidence" in out and true_contact is not None:
            conf = out["confidence"]
            above = conf >= self.threshold
            # early false alarm: first crossing before the onset
            pre_above = above & pre
            first = np.where(pre_above.any(axis=1), rows[np.argmax(pre_above, axis=1)], -1)
            self._alarm_row = np.where(self._alarm_row < 0, first, self._alarm_row)
            post = ~pre
            post_above = above & post
            first = np.where(post_above.any(axis=1), rows[np.argmax(post_above, axis=1)], -1)
            newly = (self._detect_row < 0) & (first >= 0)
            self._detect_row = np.where(newly, first, self._detect_row)
            # drops after detection: above -> below transitions at rows after the detection row
            prev = np.concatenate([self._above[:, None], above[:, :-1]], axis=1)
            after = (rows[None, :] > self._detect_row[:, None]) & (self._detect_row[:, None] >= 0)
            self._drops += np.sum(prev & ~above & after, axis=1)
            self._above = above[:, -1].copy()
            self._post_sum = _seq_add(self._post_sum, np.where(true_contact, conf, 0.0))
            self._n_post += int(true_contact.sum())
            d = conf - true_contact
            self._brier = _seq_add(self._brier, d * d)
            self._n_brier += rows.size
            # every event, both directions: true events and crossings of the detected state
            prev_true = np.concatenate([[self._prev_true], true_contact[:-1]])
            self._prev_true = bool(true_contact[-1])
            for matcher, events, crossed in (
                (self._touch, true_contact & ~prev_true, above & ~prev),
                (self._lift, ~true_contact & prev_true, ~above & prev),
            ):
                matcher.add(rows[events], [rows[c] for c in crossed], [true_contact[c] for c in crossed])
            self._n_in += int(true_contact.sum())
            self._n_right += np.sum(above == true_contact, axis=1)
            self._off_sum = _seq_add(self._off_sum, np.where(true_contact, 0.0, conf))
            prev_conf = np.concatenate([self._prev_conf[:, None], conf[:, :-1]], axis=1)
            step = np.abs(conf - prev_conf)
            self._tv = _seq_add(self._tv, np.where(np.isfinite(step), step, 0.0))
            self._prev_conf = conf[:, -1].copy()
        if self.map_truth is not None:
            self._update_map(rows, out, true_contact is not None)
        if "resampled" in out:
            self._resamples += out["resampled"].sum(axis=1)
            self._resets += out["reset"].sum(axis=1)
            self._lost += out["lost"].sum(axis=1)
            self._min_ess = np.minimum(self._min_ess, out["ess"].min(axis=1))
            self._unique = out["unique"][:, -1].astype(np.float64)

    def _update_map(self, rows: NDArray[np.int64], out: dict[str, F64], has_contact: bool) -> None:
        assert self.map_truth is not None
        for name in self.map_truth:
            for st in ("mean", "std", "q05", "q25", "q75", "q95"):
                self._map_last[f"{name}_{st}"] = out[f"{name}_{st}"][:, -1].copy()
        true_wall = self.map_truth["wall"]
        if true_wall is None:
            return
        err = out["wall_mean"] - true_wall
        self._wall_sse = _seq_add(self._wall_sse, err * err)
        self._n_wall += rows.size
        if not has_contact or self.onset is None:
            return
        post = rows >= self.onset
        inside = (out["wall_q05"] <= true_wall) & (true_wall <= out["wall_q95"])
        self._wall_sse_post = _seq_add(self._wall_sse_post, np.where(post, err * err, 0.0))
        self._wall_cover_post += np.sum(inside & post, axis=1)
        self._n_wall_post += int(post.sum())
        narrow = (out["wall_q95"] - out["wall_q05"]) < self.converge_width
        ok = inside & narrow & post
        first = np.where(ok.any(axis=1), rows[np.argmax(ok, axis=1)], -1)
        self._converge_row = np.where(self._converge_row < 0, first, self._converge_row)

    def _map_result(self) -> dict[str, F64]:
        assert self.map_truth is not None
        nan = np.full(self.trials, np.nan)
        last = self._map_last
        r: dict[str, F64] = {}
        if not last:
            return {
                k: nan.copy()
                for k in map_metric_names((True, "stiffness" in self.map_truth, "damping" in self.map_truth))
            }
        r["wall_estimate"] = last["wall_mean"]
        r["wall_std"] = last["wall_std"]
        r["wall_width90"] = last["wall_q95"] - last["wall_q05"]
        for name, truth in self.map_truth.items():
            if truth is None:
                cover50 = cover90 = err = nan
            else:
                err = np.abs(last[f"{name}_mean"] - truth)
                cover50 = ((last[f"{name}_q25"] <= truth) & (truth <= last[f"{name}_q75"])).astype(np.float64)
                cover90 = ((last[f"{name}_q05"] <= truth) & (truth <= last[f"{name}_q95"])).astype(np.float64)
            r[f"{name}_error"] = err
            r[f"{name}_cover50"] = cover50
            r[f"{name}_cover90"] = cover90
        if self.map_truth["wall"] is not None and self._n_wall:
            r["wall_rmse"] = np.sqrt(self._wall_sse / self._n_wall)
        else:
            r["wall_rmse"] = nan
        if self._n_wall_post and self.onset is not None:
            r["wall_rmse_post"] = np.sqrt(self._wall_sse_post / self._n_wall_post)
            r["wall_cover90_post"] = self._wall_cover_post / self._n_wall_post
            r["wall_converge_time"] = np.where(
                self._converge_row >= 0, (self._converge_row - self.onset) * self.dt, np.nan
            )
        else:
            r["wall_rmse_post"] = r["wall_cover90_post"] = r["wall_converge_time"] = nan
        return {k: r[k] for k in map_metric_names((True, "stiffness" in self.map_truth, "damping" in self.map_truth))}

    def result(self) -> dict[str, F64]:
        """Per-trial metrics, name → (trials,) float64 (NaN where undefined)."""
        nan = np.full(self.trials, np.nan)

        def ratio(num: F64, den: float | F64) -> F64:
            with np.errstate(invalid="ignore", divide="ignore"):
                return np.where(np.asarray(den) > 0, num / np.maximum(den, 1e-300), np.nan)

        r: dict[str, F64] = {}
        if self._has_truth:
            r["rmse_pos_pre"] = np.sqrt(ratio(self._sse_pos_pre, self._n_pre))
            r["rmse_vel_pre"] = np.sqrt(ratio(self._sse_vel_pre, self._n_pre))
            r["rmse_pos"] = np.sqrt(ratio(self._sse_pos, self._n_all))
        else:
            r["rmse_pos_pre"] = r["rmse_vel_pre"] = r["rmse_pos"] = nan
        r["rmse_obs"] = np.sqrt(ratio(self._sse_obs, self._n_obs))
        if self._has_contact and self._n_brier:
            onset = self.onset
            alarmed = self._alarm_row >= 0
            if onset is not None:
                r["detection_delay"] = np.where(self._detect_row >= 0, (self._detect_row - onset) * self.dt, np.nan)
                r["false_alarm_lead"] = np.where(alarmed, (onset - self._alarm_row) * self.dt, np.nan)
                r["post_confidence"] = ratio(self._post_sum, self._n_post)
            else:
                r["detection_delay"] = r["false_alarm_lead"] = r["post_confidence"] = nan
            r["false_alarm_any"] = alarmed.astype(np.float64)
            # the first crossing is the earliest: an alarm more than W early exists iff it is one
            # (without any true contact every crossing is a false alarm)
            early = alarmed if onset is None else alarmed & (onset - self._alarm_row > self.window_rows)
            r["false_alarm"] = early.astype(np.float64)
            r["drops"] = self._drops.copy()
            r["brier"] = self._brier / self._n_brier
            t_out = (self._n_brier - self._n_in) * self.dt
            t_in = self._n_in * self.dt
            for name, m in (("touch", self._touch), ("lift", self._lift)):
                ev = m.result(self.dt)
                for k in ("events", "recall", "precision", "delay_mean", "delay_median"):
                    r[f"{name}_{k}"] = ev[k]
                # a false touch-down starts a false contact while truly off the wall; a false
                # lift-off starts a false release while truly on it (their closing crossings
                # are not counted again)
                if name == "touch":
                    r["false_touch_rate"] = ev["false_out"] / t_out if t_out > 0 else nan.copy()
                else:
                    r["false_lift_rate"] = ev["false_in"] / t_in if t_in > 0 else nan.copy()
            r["state_accuracy"] = self._n_right / self._n_brier
            r["off_confidence"] = ratio(self._off_sum, self._n_brier - self._n_in)
            r["tv_confidence"] = self._tv.copy()
        else:
            for k in _CONTACT_METRICS:
                r[k] = nan.copy()
        r["resamples"] = self._resamples.copy()
        r["resets"] = self._resets.copy()
        r["lost"] = self._lost.copy()
        r["min_ess"] = np.where(np.isfinite(self._min_ess), self._min_ess, np.nan)
        r["final_unique"] = self._unique.copy()
        if self.map_truth is not None:
            r.update(self._map_result())
        return r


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


def summarize(values: F64) -> dict[str, float | int | None]:
    """mean, std, p10, p50, p90 over the finite values and their count ``n`` (None if none)."""
    v = np.asarray(values, np.float64)
    v = v[np.isfinite(v)]
    if v.size == 0:
        return {"mean": None, "std": None, "p10": None, "p50": None, "p90": None, "n": 0}
    q = np.quantile(v, [0.1, 0.5, 0.9])
    return {
        "mean": float(v.mean()),
        "std": float(v.std(ddof=1)) if v.size > 1 else 0.0,
        "p10": float(q[0]),
        "p50": float(q[1]),
        "p90": float(q[2]),
        "n": int(v.size),
    }
