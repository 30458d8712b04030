"""Metrics of tracking and contact prediction, computed online, block by block.

:class:`MetricAccumulator` consumes a filter's per-step outputs as they are produced, so a batch
run needs no history. Each metric is per trial; :func:`summarize` reduces trials to
mean / std / 10-50-90 % quantiles. With rows r = 1 … K, ``onset`` the first row truly in
contact and θ the detection threshold:

- ``rmse_pos_pre``, ``rmse_vel_pre``: RMS error of the posterior mean against the truth over the
  rows before the onset (the whole run if contact never happens), m and m/s.
- ``rmse_pos``: RMS position error over the whole run, m.
- ``rmse_obs``: RMS distance of the estimate to the observations (needs no truth), m.
- ``detection_delay``: time from the onset to the first row at or after it with confidence ≥ θ,
  s (NaN when never detected).
- ``false_alarm``: 1 if the confidence reached θ before the onset, else 0.
- ``false_alarm_lead``: how long before the onset the first such crossing came, s (NaN if none).
- ``post_confidence``: mean confidence over the rows truly in contact.
- ``drops``: times the confidence fell from ≥ θ to < θ after the detection.
- ``brier``: mean squared difference of the confidence and the true contact flag (calibration;
  0 is perfect, 0.25 is a constant ½).
- ``resamples``, ``resets``, ``lost``: counts of those step diagnostics; ``min_ess``; ``final_unique``.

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

import numpy as np
from numpy.typing import NDArray

from .params import Params

__all__ = ["MAP_METRICS", "METRICS", "MetricAccumulator", "map_metric_names", "map_truth", "summarize"]

F64 = NDArray[np.float64]

METRICS: dict[str, tuple[str, str]] = {
    "rmse_pos_pre": ("m", "pre-contact position RMSE"),
    "rmse_vel_pre": ("m/s", "pre-contact velocity RMSE"),
    "rmse_pos": ("m", "position RMSE, whole run"),
    "rmse_obs": ("m", "RMS distance estimate to observations"),
    "detection_delay": ("s", "contact detection delay"),
    "false_alarm": ("", "early false alarm (fraction of trials)"),
    "false_alarm_lead": ("s", "lead of the early false alarm"),
    "post_confidence": ("", "mean confidence while in contact"),
    "drops": ("", "confidence drops after detection"),
    "brier": ("", "Brier score of the contact confidence"),
    "resamples": ("", "resampling steps"),
    "resets": ("", "weight resets (all weights vanished)"),
    "lost": ("", "steps with every likelihood below float64 range"),
    "min_ess": ("", "smallest ESS"),
    "final_unique": ("", "distinct lineages at the end (SIR: distinct particles)"),
}
KALMAN_METRICS = ("rmse_pos_pre", "rmse_vel_pre", "rmse_pos", "rmse_obs")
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
    K and C of a rigid world, which have no true value)."""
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


class MetricAccumulator:
    """Online metrics for ``trials`` trials. Call :meth:`update` per block, then :meth:`result`."""

    def __init__(self, trials: int, dt: float, threshold: float, *, map_truth: dict[str, float | None] | None = None,
                 converge_width: float = 1e-3):
        """``map_truth``: with the wall estimated, the true value of each estimated map parameter
        (see :func:`map_truth`); None for a known map (no map metrics)."""
        self.trials = trials
        self.dt = dt
        self.threshold = threshold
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

    def update(self, rows: NDArray[np.int64], out: dict[str, F64], obs: F64, true_x: F64 | None,
               true_v: F64 | None, true_contact: NDArray[np.bool_] | None) -> None:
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
            return {k: nan.copy() for k in map_metric_names((True, "stiffness" in self.map_truth,
                                                             "damping" in self.map_truth))}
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
            r["wall_converge_time"] = np.where(self._converge_row >= 0, (self._converge_row - self.onset) * self.dt,
                                               np.nan)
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
            if onset is not None:
                r["detection_delay"] = np.where(self._detect_row >= 0, (self._detect_row - onset) * self.dt, np.nan)
                r["false_alarm_lead"] = np.where(self._alarm_row >= 0, (onset - self._alarm_row) * self.dt, np.nan)
                r["post_confidence"] = ratio(self._post_sum, self._n_post)
            else:
                r["detection_delay"] = r["false_alarm_lead"] = r["post_confidence"] = nan
            r["false_alarm"] = (self._alarm_row >= 0).astype(np.float64)
            r["drops"] = self._drops.copy()
            r["brier"] = self._brier / self._n_brier
        else:
            for k in ("detection_delay", "false_alarm", "false_alarm_lead", "post_confidence", "drops", "brier"):
                r[k] = nan
        r["resamples"] = self._resamples.copy()
        r["resets"] = self._resets.copy()
        r["lost"] = self._lost.copy()
        r["min_ess"] = np.where(np.isfinite(self._min_ess), self._min_ess, np.nan)
        r["final_unique"] = self._unique.copy()
        if self.map_truth is not None:
            r.update(self._map_result())
        return r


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
