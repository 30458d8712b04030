"""The trace store: the engine of one config plus the per-step traces kept for the page."""

from __future__ import annotations

import itertools
import logging
import math
import time
from typing import Any

import numpy as np

from csfilter._types import F64
from csfilter.metrics import REGISTRY, summarize
from csfilter.params import RunConfig
from csfilter.runner import Advance, Stepper
from csfilter.scenario import Trajectory, TrajectoryScenario

from .. import scene as scene_mod
from . import teach
from .wire import MAP_KEYS, Arrays, Pair, _floats, _rounded, _same, page_scores, wall_posterior

log = logging.getLogger("csfilter.live")

# Fields kept per pair and step, looked up by name in each filter's out_fields.
_KEEP = ("confidence", "mean_x", "std_x", "ess", "mean_v", "mean_u")
# With the wall estimated, also its posterior (trial 0): the mean and the 90 % interval's ends.
_KEEP_MAP = ("wall_mean", "wall_q05", "wall_q95")
STAGES = ("before", "predict", "weight", "resample")
COMMON = "*common"  # in a steps message's "same": the truth, sensor and Kalman traces are unchanged
HIST_BINS = 48


class LiveRun:
    """The engine of one config plus the per-step traces kept for the page (trial 0, bands)."""

    def __init__(self, cfg: RunConfig, log_traj: Trajectory | None = None):
        self.log_traj = log_traj
        self.engine = Stepper(cfg, TrajectoryScenario(log_traj) if log_traj is not None else None, traces="none")
        self.cfg = self.engine.config  # a log sets its own time step and length
        self.steps = self.engine.steps
        self.dt = self.engine.dt
        self.trials = self.engine.trials
        self.pairs: list[Pair] = list(self.engine.filters)
        bank = self.engine.bank
        # the baseline detectors stepped beside the filters (their lanes on the page)
        self.baselines: list[str] = list(bank.names) if bank is not None else []
        self.baseline_info: dict[str, Any] = bank.info() if bank is not None else {}
        s = self.steps
        p = self.cfg.params
        self.mapped = self.cfg.estimates_wall
        # the wall drawn as the truth: the simulated world's, or the one given to the filters;
        # none for an estimated wall on a recorded log (the scene then centres on the prior)
        self.true_wall: float | None = p.wall if (not self.mapped or self.engine.scenario.has_truth) else None
        centre = p.wall_prior_mean if p.wall_prior == "normal" else 0.5 * (p.wall_prior_lo + p.wall_prior_hi)
        self.origin = self.true_wall if self.true_wall is not None else float(centre)
        fields = next(iter(self.engine.filters.values())).out_fields  # the same columns for every filter
        self.keep = [fields.index(k) for k in _KEEP]
        self.keep_map = [fields.index(k) for k in _KEEP_MAP] if self.mapped else []
        self._i_conf, self._i_x = fields.index("confidence"), fields.index("mean_x")
        self._i_res = fields.index("resampled")
        self.out = {pr: np.full((s, len(_KEEP)), np.nan) for pr in self.pairs}
        self.map_out = {pr: np.full((s, len(_KEEP_MAP)), np.nan) for pr in self.pairs} if self.mapped else {}
        self.wall_now: dict[Pair, dict[str, Any]] = {}
        self.band = {pr: np.full((s, 4), np.nan) for pr in self.pairs} if self.trials > 1 else {}
        self.base_conf = {b: np.full(s, np.nan) for b in self.baselines}  # trial 0's confidence
        self.time = np.full(s, np.nan)
        self.truth = {k: np.full(s, np.nan) for k in ("true_x", "true_v", "true_u", "lam", "contact", "obs", "reading")}
        self.kalman_x = np.full(s, np.nan)
        self.kalman_v = np.full(s, np.nan)
        # off-contact confidence (mean confidence while truly not in contact), per pair and trial
        self._off_sum = {pr: np.zeros(self.trials) for pr in self.pairs}
        self._off_n = 0
        n = self.cfg.params.particles
        self.shown = scene_mod.subset(n, self.cfg.seed)
        self.snaps: dict[Pair, F64] = {}
        r0 = self.engine.first_rows
        self.true_x_now: float = float(r0.true_x[0]) if r0.true_x is not None else math.nan
        for pr, pf in self.engine.filters.items():
            idx = self.shown
            self.snaps[pr] = np.stack(
                [pf.x[0, idx], pf.v[0, idx], pf.weights[0, idx], pf.contact[0, idx].astype(float)], axis=1
            )
            if self.mapped:  # the prior
                self.wall_now[pr] = wall_posterior(pf.walls[0], pf.weights[0])
        self.sec_per_step = 1e-5 * max(1, n) * len(self.pairs) * self.trials / 1e3 + 2e-5  # refined by timing
        self.teach_pair: Pair | None = None
        self.stages: dict[str, Any] | None = None
        self.stage_snaps: list[F64] = []

    @property
    def row(self) -> int:
        return self.engine.row

    def onset_time(self) -> float | None:
        on = self.engine.onset_row
        return None if on is None else on * self.dt

    def compute(self, n: int) -> tuple[int, int]:
        """Advance ``n`` steps (fewer at the end); returns the index range ``[i0, i1)`` filled."""
        eng = self.engine
        i0 = eng.row
        n = min(n, self.steps - i0)
        if n <= 0:
            return i0, i0
        t0 = time.perf_counter()
        done = 0
        while done < n:
            k = min(n - done, eng.block_steps())
            last = done + k == n
            if last and k > 1:
                self._store(eng.advance(k - 1))
                k = 1
            pre = self._before() if last and self.teach_pair is not None else None
            adv = eng.advance(k, snapshot=last)
            self._store(adv)
            if pre is not None:
                self._stages(pre, adv)
            done = eng.row - i0
        per = (time.perf_counter() - t0) / n
        self.sec_per_step = 0.7 * self.sec_per_step + 0.3 * per
        return i0, eng.row

    def _store(self, adv: Advance) -> None:
        rows = adv.rows
        i0 = rows.start - 1
        sl = slice(i0, i0 + rows.count)
        self.time[sl] = rows.time
        tr = self.truth
        for key, arr in (
            ("true_x", rows.true_x),
            ("true_v", rows.true_v),
            ("true_u", rows.true_force),
            ("lam", rows.contact_force),
        ):
            if arr is not None:
                tr[key][sl] = arr
        if rows.true_x is not None:
            self.true_x_now = float(rows.true_x[-1])
        if rows.true_contact is not None:
            tr["contact"][sl] = rows.true_contact
        tr["obs"][sl] = rows.obs[0]
        tr["reading"][sl] = rows.reading[0]
        off = None if rows.true_contact is None else ~np.asarray(rows.true_contact, bool)
        if off is not None:
            self._off_n += int(off.sum())
        for pr, out in adv.outputs.items():
            self.out[pr][sl] = out[0][:, self.keep]
            if self.mapped:
                self.map_out[pr][sl] = out[0][:, self.keep_map]
            if self.trials > 1:
                q = np.quantile(out[:, :, [self._i_conf, self._i_x]], [0.1, 0.9], axis=0)  # (2, S, 2)
                self.band[pr][sl] = np.stack([q[0, :, 0], q[1, :, 0], q[0, :, 1], q[1, :, 1]], axis=1)
            if off is not None:
                self._off_sum[pr] += out[:, off, self._i_conf].sum(axis=1)
        for b, out in adv.baselines.items():
            self.base_conf[b][sl] = out[0, :, 0]
        if adv.kalman is not None:
            self.kalman_x[sl] = adv.kalman[0, :, 0]
            self.kalman_v[sl] = adv.kalman[0, :, 1]
        for pr, snap in adv.snapshots.items():
            self.snaps[pr] = snap[0, -1][self.shown]
            if self.mapped:  # every particle's wall (the weights before resampling, as the engine's quantiles)
                q = self.map_out[pr][sl][-1]
                self.wall_now[pr] = wall_posterior(snap[0, -1][:, 4], snap[0, -1][:, 2], {"q05": q[1], "q95": q[2]})

    # ------------------------------------------------------------------ teaching: one step in stages
    def _before(self) -> dict[str, Any]:
        assert self.teach_pair is not None
        pf = self.engine.filters[self.teach_pair]
        return {
            "row": self.engine.row,
            "x": pf.x[0].copy(),
            "v": pf.v[0].copy(),
            "w": pf.weights[0].copy(),
            "contact": pf.contact[0].astype(float),
            "true_x": self.true_x_now,
        }

    def _stages(self, pre: dict[str, Any], adv: Advance) -> None:
        pr = self.teach_pair
        assert pr is not None
        pf = self.engine.filters[pr]
        snap = adv.snapshots[pr][0, -1]  # after predict and weight, before resampling: (N, 4)
        out = adv.outputs[pr][0, -1]
        post = {
            "x": pf.x[0].copy(),
            "v": pf.v[0].copy(),
            "w": pf.weights[0].copy(),
            "contact": pf.contact[0].astype(float),
        }
        clouds = [
            (pre["x"], pre["v"], pre["w"], pre["contact"]),
            (snap[:, 0], snap[:, 1], pre["w"], snap[:, 3]),
            (snap[:, 0], snap[:, 1], snap[:, 2], snap[:, 3]),
            (post["x"], post["v"], post["w"], post["contact"]),
        ]
        rows = adv.rows
        k = pre["row"]
        true_next = float(rows.true_x[-1]) if rows.true_x is not None else math.nan
        obs_next = float(rows.obs[0, -1])
        wall = self.true_wall if self.true_wall is not None else self.origin
        marks = [v * 1e3 for v in (pre["true_x"], true_next, obs_next) if math.isfinite(v)]
        # the axis over where the weight is, the truth, the observation and a near wall (app.live.teach)
        edges = teach.zoom_edges([(c[0] * 1e3, c[2]) for c in clouds], marks, wall * 1e3, HIST_BINS)
        stages = [_stage(name, x, w, c, edges) for name, (x, _v, w, c) in zip(STAGES, clouds, strict=True)]
        for a, b in itertools.pairwise(stages):  # read with a resolution: rounding noise is "unchanged"
            b["change"] = teach.spread_change(a["std_mm"], b["std_mm"])
        for st in stages:
            st["spread_text"] = teach.spread_text(st["std_mm"])
        p = self.cfg.params
        self.stages = {
            "pair": f"{pr[0]}/{pr[1]}",
            "filter": pr[0],
            "model": pr[1],
            "row": k,
            "time": (k + 1) * self.dt,
            "edges_mm": _floats(edges, 5),
            "true_before_mm": pre["true_x"] * 1e3 if math.isfinite(pre["true_x"]) else None,
            "true_mm": true_next * 1e3 if math.isfinite(true_next) else None,
            "obs_mm": obs_next * 1e3 if math.isfinite(obs_next) else None,
            "reading": float(rows.reading[0, -2])
            if rows.count > 1
            else float(self.truth["reading"][k - 1])
            if k > 0
            else float(self.engine.first_rows.reading[0, 0]),
            "wall_mm": None if self.true_wall is None else wall * 1e3,
            "wall_label": "true wall" if self.mapped else "wall",
            "resampled": bool(out[self._i_res] > 0.5),
            "likelihood": teach.likelihood_curve(
                edges, obs_next * 1e3 if math.isfinite(obs_next) else None, p.obs_noise * 1e3
            ),
            "resample": teach.resample_summary(snap[:, 0], post["x"]) if out[self._i_res] > 0.5 else None,
            "stages": stages,
            "particles": p.particles,
            "dt": p.dt,
            "obs_noise": p.obs_noise,
            "input_noise": p.input_noise,
            "state_noise_pos": p.state_noise_pos,
            "state_noise_vel": p.state_noise_vel,
            "force_walk_noise": p.force_walk_noise,
            "projection_width": p.projection_width,
            "ess_threshold": p.ess_threshold,
        }
        idx = self.shown
        self.stage_snaps = [np.stack([x[idx], v[idx], w[idx], c[idx]], axis=1) for (x, v, w, c) in clouds]
        self.stage_truth = [pre["true_x"], true_next, true_next, true_next]

    # ------------------------------------------------------------------ page data
    def payload(self, i0: int, i1: int, skip: frozenset[str] = frozenset()) -> tuple[dict[str, Any], Arrays]:
        """Per-step chart data of steps ``[i0, i1)``: header fields and ``(key, pair, values)``
        arrays (see :func:`encode_steps`): times in s, positions in mm, ESS / N.

        Each baseline detector's confidence (trial 0) is ``bconf`` under its name.
        Pairs and baselines named in ``skip`` are left out (their traces equal what the page already has), and
        so are the truth, sensor and Kalman traces when ``skip`` holds :data:`COMMON`.
        """
        n = self.cfg.params.particles
        sl = slice(i0, i1)
        head: dict[str, Any] = {"start": i0, "count": i1 - i0}
        if skip:
            head["same"] = sorted(skip)
        arrays: Arrays = [] if COMMON in skip else self._common(i0, i1)
        for pr in self.pairs:
            name = f"{pr[0]}/{pr[1]}"
            if name in skip:
                continue
            a = self.out[pr][sl]
            arrays += [
                ("conf", name, _rounded(a[:, 0], 4)),
                ("x", name, _rounded(a[:, 1] * 1e3, 5)),
                ("std", name, _rounded(a[:, 2] * 1e3, 5)),
                ("ess", name, _rounded(a[:, 3] / n, 4)),
                ("v", name, _rounded(a[:, 4] * 1e3, 4)),
                ("u", name, _rounded(a[:, 5], 4)),
            ]
            if self.mapped:
                m = self.map_out[pr][sl]
                arrays += [(k, name, _rounded(m[:, j] * 1e3, 5)) for j, k in enumerate(MAP_KEYS)]
            if self.trials > 1:
                b = self.band[pr][sl]
                arrays += [
                    ("conf_lo", name, _rounded(b[:, 0], 4)),
                    ("conf_hi", name, _rounded(b[:, 1], 4)),
                    ("x_lo", name, _rounded(b[:, 2] * 1e3, 5)),
                    ("x_hi", name, _rounded(b[:, 3] * 1e3, 5)),
                ]
        arrays += [("bconf", b, _rounded(self.base_conf[b][sl], 4)) for b in self.baselines if b not in skip]
        return head, arrays

    def _common(self, i0: int, i1: int) -> Arrays:
        sl = slice(i0, i1)
        tr = self.truth
        return [
            ("time", "", _rounded(self.time[sl], 6)),
            ("true_x", "", _rounded(tr["true_x"][sl] * 1e3, 5)),
            ("true_v", "", _rounded(tr["true_v"][sl] * 1e3, 4)),
            ("true_u", "", _rounded(tr["true_u"][sl], 5)),
            ("lam", "", _rounded(tr["lam"][sl], 4)),
            ("reading", "", _rounded(tr["reading"][sl], 5)),
            ("obs", "", _rounded(tr["obs"][sl] * 1e3, 5)),
            ("contact", "", _rounded(tr["contact"][sl], 0)),
            ("kalman_x", "", _rounded(self.kalman_x[sl] * 1e3, 5)),
            ("kalman_v", "", _rounded(self.kalman_v[sl] * 1e3, 4)),
        ]

    def same_as(self, other: LiveRun, i0: int, i1: int) -> frozenset[str]:
        """Pairs and baselines whose kept traces over ``[i0, i1)`` equal ``other``'s bit for bit, and
        ``COMMON`` when the truth, sensor and Kalman traces do too."""
        if other.trials != self.trials or other.row < i1 or other.mapped != self.mapped:
            return frozenset()
        out = {
            f"{pr[0]}/{pr[1]}"
            for pr in self.pairs
            if pr in other.out
            and _same(self.out[pr][i0:i1], other.out[pr][i0:i1])
            and (not self.band or _same(self.band[pr][i0:i1], other.band[pr][i0:i1]))
            and (not self.mapped or _same(self.map_out[pr][i0:i1], other.map_out[pr][i0:i1]))
        }
        out |= {
            b
            for b in self.baselines
            if b in other.base_conf and _same(self.base_conf[b][i0:i1], other.base_conf[b][i0:i1])
        }
        if (
            _same(self.time[i0:i1], other.time[i0:i1])
            and _same(self.kalman_x[i0:i1], other.kalman_x[i0:i1])
            and _same(self.kalman_v[i0:i1], other.kalman_v[i0:i1])
            and all(_same(a[i0:i1], other.truth[k][i0:i1]) for k, a in self.truth.items())
        ):
            out.add(COMMON)
        return frozenset(out)

    def metrics(self) -> dict[str, Any]:
        """The metrics so far, per pair, baseline detector (and Kalman): name → metric →
        mean/p10/p90/n over trials, and every lane's scores so far (:func:`page_scores`).

        ``off_confidence`` (mean confidence while truly out of contact: how sure a lane is of a
        contact that is not there) is computed here from the per-trial sums.
        """
        res = self.engine.result()
        shown = [name for name, m in REGISTRY.items() if m.column is not None]  # the page's table (any table)
        table: dict[str, Any] = {}
        for pr, m in res.metrics.items():
            vals = dict(m)
            vals["off_confidence"] = (self._off_sum[pr] / self._off_n) if self._off_n else np.full(self.trials, np.nan)
            table[f"{pr[0]}/{pr[1]}"] = {k: summarize(vals[k]) for k in shown if k in vals}
        for b, m in res.baseline_metrics.items():  # the engine's metrics, as the result has them
            table[b] = {k: summarize(v) for k, v in m.items() if k in shown}
        if res.kalman_metrics is not None:
            table["kalman"] = {k: summarize(v) for k, v in res.kalman_metrics.items()}
        return {
            "row": self.row,
            "steps": self.steps,
            "trials": self.trials,
            "onset_time": res.onset_time,
            "has_truth": res.has_truth,
            "has_contact": res.has_contact,
            "table": table,
            "scores": page_scores(res.scores),
        }

    def nbytes(self) -> int:
        arrays = [
            self.time,
            self.kalman_x,
            self.kalman_v,
            *self.truth.values(),
            *self.out.values(),
            *self.band.values(),
            *self.snaps.values(),
            *self.map_out.values(),
            *self.base_conf.values(),
        ]
        engine = sum(pf.x.nbytes * 6 for pf in self.engine.filters.values())
        return int(sum(a.nbytes for a in arrays) + engine)


def _stage(name: str, x: np.ndarray, w: np.ndarray, c: np.ndarray, edges: np.ndarray) -> dict[str, Any]:
    """One stage's cloud summed up: its weighted histogram, mean, spread, ESS, confidence."""
    wn = w / w.sum() if w.sum() > 0 else np.full(len(w), 1.0 / len(w))
    hist, _ = np.histogram(x * 1e3, edges, weights=wn)
    mean = float((wn * x).sum())
    return {
        "name": name,
        "hist": _floats(hist, 5),
        "mean_mm": mean * 1e3,
        "std_mm": float(np.sqrt(max(float((wn * (x - mean) ** 2).sum()), 0.0))) * 1e3,
        "ess": float(1.0 / np.sum(wn * wn)) / len(wn),
        "confidence": float((wn * c).sum()),
        "distinct": int(np.unique(x).size),
    }
