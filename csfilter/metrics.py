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

A metric that needs a truth the scenario lacks is NaN.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

__all__ = ["METRICS", "MetricAccumulator", "summarize"]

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


def _seq_add(acc: F64, block: F64) -> F64:
    """acc + Σ_j block[:, j], added strictly left to right (np.cumsum is sequential, unlike np.sum).

    So a trial's sums do not depend on how the steps were split into blocks or how many trials
    share the batch: a live session stepping one row at a time and a batch run agree to the bit.
    """
    return np.cumsum(np.concatenate([acc[:, None], block], axis=1), axis=1)[:, -1]


class MetricAccumulator:
    """Online metrics for ``trials`` trials. Call :meth:`update` per block, then :meth:`result`."""

    def __init__(self, trials: int, dt: float, threshold: float):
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
        if "resampled" in out:
            self._resamples += out["resampled"].sum(axis=1)
            self._resets += out["reset"].sum(axis=1)
            self._lost += out["lost"].sum(axis=1)
            self._min_ess = np.minimum(self._min_ess, out["ess"].min(axis=1))
            self._unique = out["unique"][:, -1].astype(np.float64)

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
