"""Reproduce the paper: its six result figures (Figs. 3–8) and its section V claims, checked.

``csfilter reproduce`` runs the paper's two experiments in simulation — *virtual* (rigid wall,
zero-mean F/T noise) and *physical-like* (biased F/T sensor, stiff compliant wall, friction, a
velocity-limited guarded move; a simulated stand-in for the paper's WAM experiment, not recorded
data) — with every filter (SIR, NIPF, NSPF, PJPF, FSPF) and both contact models over many trials,
plus the earlier bouncing physical-like truth for comparison and parameter sweeps (σ_ε, F/T bias,
stiffness K, the true wall's damping ratio, the approach speed) where a claim's outcome depends on a
parameter. Every physical-experiment claim is also judged on each cell of a σ_ε × F/T bias grid
(and at several event windows where it uses one), so its verdict is shown with the parameters it
depends on. It writes into one folder:

- ``fig3_…`` – ``fig8_…``: the analogues of the paper's figures (Plotly HTML, offline; PNG where
  kaleido can drive a local Chromium), ``sweep_…``, ``grid_…`` and ``regions_…`` (where each claim
  holds, the default point ringed);
- ``claims.md`` / ``claims.json``: every claim as a checkable statement with its metric, the
  exact check and threshold (fixed here in the code *before* any result is seen), the measured
  values per filter (mean, p10, p90 over trials), a bootstrap 95 % interval, the verdict at the
  default and the fraction of the grid where it holds; measured findings that are not claims
  (SIR's collapse without bias); the event metrics per filter; PJPF's two distance readings;
- ``config.json`` and ``configs/*.json``: the exact run configs and seeds (each runnable with
  ``csfilter run configs/<name>.json``), ``results/*.json`` the per-trial metrics;
- ``index.html``: one page linking every figure and showing the claims table.

How a claim is judged: each check compares a statistic over trials (a mean, a paired
difference or a ratio of means, all trials seeing the same sensor data across filters) with a
threshold. A check *passes* when the point estimate is on the claimed side; it is *robust* when
the whole bootstrap 95 % interval is. A claim holds when every check passes, and is marked
marginal when some passing check is not robust. All runs of the sweeps, the grid and the mapping
experiments go through :func:`run_configs`.

Beyond the paper, the mapping experiments (:data:`MAP_SPECS`) estimate the wall as the paper's
C-SLAM framing asks: every filter starts from a prior guessed 3 mm too far (± 5 mm), with a
correct model, the naive augmented filter, a biased sensor, and a compliant wall with the filters'
K wrong or K and C estimated. Each gets a figure of the wall's posterior over time with the
truth, a figure of its error against its interval, a verdict per filter ("maps well",
"accurate, overconfident", "wrong wall") and checkable claims (:data:`MAP_CLAIMS`), reported
apart from the paper's. Their thresholds follow from their meaning (the convergence width, the
nominal coverage less the binomial spread of 30 trials), but unlike the paper's claims, which
filters they name was written after exploratory runs of this engine: they record what it does,
so that a change that breaks it shows. The physical-like world itself (every mismatch at once)
is mapped too and reported per filter, without a claim.
"""

from __future__ import annotations

import argparse
import html
import json
import math
import os
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from . import __version__
from ._streams import claim_rng
from .metrics import MAP_METRICS, METRICS, summarize
from .params import FILTER_NAMES, MODEL_NAMES, PRESETS, Params, RunConfig
from .runner import RunResult, Session
from .scenario import simulate
from .style import COLORS, LABELS
from .sweep import Executor

__all__ = [
    "CLAIMS",
    "DERIVED",
    "MAP_CLAIMS",
    "MAP_SPECS",
    "SWEEPS",
    "THRESHOLDS",
    "Check",
    "Claim",
    "Experiment",
    "MapSpec",
    "Report",
    "SweepSpec",
    "add_parser",
    "evaluate_claim",
    "main",
    "map_config",
    "map_verdict",
    "reproduce",
    "run_experiment",
]

F64 = NDArray[np.float64]
V, P = "virtual", "physical-like"
ALL_PAIRS: tuple[str, ...] = tuple(f"{f}/{m}" for f in FILTER_NAMES for m in MODEL_NAMES)

# --------------------------------------------------------------------------- thresholds
# Fixed from the meaning of each claim before any result was looked at (see the module docstring
# and claims.md); never adjusted to make a claim pass.
THRESHOLDS: dict[str, tuple[float, str]] = {
    "onset_window": (0.010, "s: a confidence rise 'very close to the actual contact' is its first crossing of the "
                     "detection threshold within ±10 ms (5 steps, ~3 mm of travel at the approach speed) of the onset"),
    "near_fraction": (0.9, "fraction of trials that must rise near the onset for 'every filter rises near contact'"),
    "high_confidence": (0.8, "mean post-contact confidence that counts as 'high' / 'consistent'"),
    "low_confidence": (0.6, "mean post-contact confidence at or below which the confidence has 'dropped'"),
    "better_margin": (0.2, "paired difference of mean post-contact confidence for 'significantly better'"),
    "gentle_margin": (0.1, "paired gain of NSPF/PJPF's post-contact confidence from the compliant model"),
    "accept_fraction": (0.8, "fraction of trials with an acceptable contact prediction (rise near the onset and "
                        "post-contact confidence ≥ high_confidence) for a filter to be 'acceptable'"),
    "track_factor": (2.0, "'performs very similarly' to the Kalman filter: pre-contact RMSE at most this factor "
                     "times Kalman's"),
    "diverge_sigmas": (4.0, "'diverges': pre-contact RMSE at least this many observation-noise σ_o"),
    "track_sigmas": (1.0, "'tracks': pre-contact RMSE at most this many σ_o (no worse than the raw observations)"),
    "diverge_factor": (3.0, "SIR's pre-contact RMSE over another filter's for 'SIR diverges while the others do not'"),
    "far_ahead": (0.020, "s: an early alarm at least this long before the onset is 'far ahead' (10 steps)"),
    "alarm_fraction": (0.8, "fraction of trials with an early alarm for 'SIR predicts contact early'"),
    "few_fraction": (0.1, "× N: at most this many distinct particles is 'collapsed to few particles'"),
    "slight_brier": (0.05, "a Brier-score difference at most this large is 'slightly better' / 'not very different'"),
    "trend_rho": (-0.9, "Spearman ρ of the mean against the swept value at most this for 'decreases with'"),
    "map_error": (0.001, "m: a mean wall error at the end at most this (the convergence width) is 'accurate'"),
    "map_coverage": (0.8, "fraction of trials whose 90 % interval holds the true wall at the end for an 'honest' "
                     "interval (nominal 0.9; 0.8 allows the binomial spread of 30 trials, ±0.055, twice)"),
    "map_converged": (0.8, "fraction of trials in which the map converges (90 % interval narrower than the width "
                      "and holding the truth) for 'converges'"),
    "collapse_coverage": (0.5, "a 90 % interval holding the truth in fewer than this fraction of trials has "
                          "'collapsed' or is 'biased beyond its interval'"),
}


def _thr(name: str) -> float:
    return THRESHOLDS[name][0]


BOOTSTRAP_RESAMPLES = 2000

# Metrics derived here from the engine's per-trial metrics: name → (unit, label).
DERIVED: dict[str, tuple[str, str]] = {
    "near_onset": ("", "first crossing within ±10 ms of the onset (fraction)"),
    "acceptable": ("", "acceptable prediction: near onset, post conf. ≥ 0.8 (fraction)"),
    "acceptable_events": ("", "every touch-down and lift-off detected within ±10 ms, no false one (fraction)"),
    "distinct_at_onset": ("", "distinct particle states (x, v, δ_prev) just before the true onset"),
    "lineages_at_onset": ("", "distinct lineages (initial particles with a descendant) just before the true onset"),
    "wall_converged": ("", "map converged after the onset (fraction of trials)"),
}
# Display scale and unit per metric (SI → readable).
_DISPLAY: dict[str, tuple[float, str]] = {
    "rmse_pos_pre": (1e3, "mm"), "rmse_pos": (1e3, "mm"), "rmse_obs": (1e3, "mm"), "rmse_vel_pre": (1e3, "mm/s"),
    "detection_delay": (1e3, "ms"), "false_alarm_lead": (1e3, "ms"), "touch_delay_mean": (1e3, "ms"),
    "touch_delay_median": (1e3, "ms"), "lift_delay_mean": (1e3, "ms"), "lift_delay_median": (1e3, "ms"),
    "false_touch_rate": (1.0, "/s"), "false_lift_rate": (1.0, "/s"),
    "wall_error": (1e3, "mm"), "wall_std": (1e3, "mm"), "wall_width90": (1e3, "mm"), "wall_rmse_post": (1e3, "mm"),
    "wall_converge_time": (1e3, "ms"),
}


def _metric_label(m: str) -> str:
    return (DERIVED.get(m) or METRICS.get(m) or MAP_METRICS.get(m) or ("", m))[1]


def _fmt(value: float | None, metric: str) -> str:
    if value is None or not math.isfinite(value):
        return "–"
    scale, unit = _DISPLAY.get(metric, (1.0, ""))
    v = value * scale
    s = f"{v:.3g}" if abs(v) < 1e4 else f"{v:.3e}"
    return f"{s} {unit}".rstrip()


# --------------------------------------------------------------------------- experiments
@dataclass
class Experiment:
    """One run of every (filter, model) pair over ``trials`` trials, with derived metrics.

    per_trial : pair name ("nipf/rigid", "kalman") → metric → (trials,) float64, SI units.
    """

    name: str
    config: RunConfig
    result: RunResult
    per_trial: dict[str, dict[str, F64]]
    onset_row: int | None
    elapsed_s: float


def experiment_config(preset: str, trials: int, seed: int, params: Mapping[str, Any] | None = None,
                      traces: str = "all") -> RunConfig:
    """The run config of one experiment: every filter, both models, the Kalman baseline."""
    return RunConfig.from_dict({"preset": preset, "params": dict(params or {}), "trials": trials, "seed": seed,
                                "traces": traces, "filters": list(FILTER_NAMES), "models": list(MODEL_NAMES),
                                "kalman": True})


def run_experiment(name: str, config: RunConfig, *, count_distinct: bool = True) -> Experiment:
    """Run ``config`` in this process and derive the reproduction's extra per-trial metrics.

    The run itself is exactly ``csfilter run`` of ``config`` (same blocks, bit-identical
    metrics). With ``count_distinct`` SIR's particle diversity just before the true onset is
    counted too (:func:`csfilter.sweep.distinct_at_onset`).
    """
    from .sweep import distinct_at_onset

    t0 = time.perf_counter()
    session = Session(config)
    onset = simulate(config.params, 1, config.seed).onset_row
    diversity = distinct_at_onset(config) if count_distinct else {}
    result = session.run()
    return _experiment(name, config, result, onset, diversity, time.perf_counter() - t0)


def _experiment(name: str, config: RunConfig, result: RunResult, onset: int | None,
                diversity: Mapping[str, Mapping[str, F64]], elapsed: float) -> Experiment:
    per: dict[str, dict[str, F64]] = {}
    for (f, m), metrics in result.metrics.items():
        name_fm = f"{f}/{m}"
        d = {k: np.asarray(v, np.float64) for k, v in metrics.items()}
        d.update(derive_window(d, config.params.event_window, config.params.dt, onset is not None))
        d["acceptable_events"] = _acceptable_events(d, onset is not None)
        if name_fm in diversity:
            d["distinct_at_onset"] = np.asarray(diversity[name_fm]["distinct"], np.float64)
            d["lineages_at_onset"] = np.asarray(diversity[name_fm]["lineages"], np.float64)
        if "wall_converge_time" in d:
            d["wall_converged"] = np.where(np.isnan(d["wall_error"]), np.nan,
                                           np.isfinite(d["wall_converge_time"]).astype(np.float64))
        per[name_fm] = d
    if result.kalman_metrics is not None:
        per["kalman"] = {k: np.asarray(v, np.float64) for k, v in result.kalman_metrics.items()}
    return Experiment(name, config, result, per, onset, elapsed)


def derive_window(d: Mapping[str, F64], window: float, dt: float, has_onset: bool = True) -> dict[str, F64]:
    """The window-dependent contact metrics of one pair, from its first-onset metrics.

    Returns ``near_onset`` (the first crossing of the threshold lies within ±``window`` of the
    onset), ``acceptable`` (near the onset and post-contact confidence ≥ high_confidence) and
    ``false_alarm`` (a crossing more than ``window`` before the onset). At the run's own
    ``event_window`` the last equals the engine's ``false_alarm`` exactly (both count whole
    steps), so the tolerance window can be varied without re-running the filters.
    """
    w = math.floor(window / dt + 1e-9)
    fa_any, lead, delay = d["false_alarm_any"], d["false_alarm_lead"], d["detection_delay"]
    with np.errstate(invalid="ignore"):
        lead_rows = np.round(lead / dt)
        delay_rows = np.round(delay / dt)
        near = np.where(fa_any > 0.5, lead_rows <= w, np.isfinite(delay) & (delay_rows <= w)).astype(np.float64)
        acceptable = ((near > 0.5) & (d["post_confidence"] >= _thr("high_confidence"))).astype(np.float64)
        false_alarm = np.where(np.isfinite(fa_any), (fa_any > 0.5) & (lead_rows > w), np.nan)
    if not has_onset:
        near = np.full_like(fa_any, np.nan)
        acceptable = near.copy()
        false_alarm = np.asarray(d["false_alarm"], np.float64).copy()
    return {"near_onset": near, "acceptable": acceptable, "false_alarm": false_alarm}


def _acceptable_events(d: Mapping[str, F64], has_onset: bool) -> F64:
    """1 where the detected contact state follows the truth up to the event window: every true
    touch-down and lift-off matched and every crossing matched to one (precision and recall 1)."""
    if not has_onset:
        return np.full_like(d["touch_recall"], np.nan)
    with np.errstate(invalid="ignore"):
        ok = (d["touch_recall"] == 1) & (d["touch_precision"] == 1)
        ok &= (d["lift_events"] == 0) | (d["lift_recall"] == 1)
        ok &= np.isnan(d["lift_precision"]) | (d["lift_precision"] == 1)
    return np.asarray(ok, np.float64)


def run_configs(named: Sequence[tuple[str, RunConfig]], *, count_distinct: bool = False,
                execute: Executor | None = None) -> list[Experiment]:
    """Run every ``(name, config)`` and return its :class:`Experiment`, in order.

    The one place where the reproduction's sweeps, grid, extra readings and mapping experiments
    run their configs: each config is independent and seeded by itself, so each is a cell of a
    sweep, run through :func:`csfilter.sweep.run_cells` and ``execute`` (default: in turn, in this
    process; the CLI's ``--scheduler`` gives one that runs every cell as a task on a Dask cluster).
    A config's traces come back with it (the engine's arrays, as a cell that keeps its traces).
    Either way the metrics and traces are those of :func:`run_experiment` of each config, bit for bit.
    """
    from .sweep import cells_from_configs, result_from_record, run_cells

    configs = [cfg for _, cfg in named]
    traced = any(cfg.traces != "none" for cfg in configs)  # the mapping experiments' figures draw their traces
    outcome = run_cells(cells_from_configs(configs, count_distinct=count_distinct, keep_traces=traced),
                        execute=execute)
    if outcome.errors:
        i, err = next(iter(outcome.errors.items()))
        raise RuntimeError(f"{len(outcome.errors)} of the runs failed; {named[i][0]}: {err}")
    out = []
    for (name, cfg), rec in zip(named, outcome.records, strict=True):
        assert rec is not None
        onset = simulate(cfg.params, 1, cfg.seed).onset_row
        diversity = {pair: {k: np.asarray(v, np.float64) for k, v in d.items()}
                     for pair, d in rec.get("distinct_at_onset", {}).items()}
        out.append(_experiment(name, cfg, result_from_record(rec), onset, diversity, float(rec["cell_s"])))
    return out


# --------------------------------------------------------------------------- sweeps
@dataclass(frozen=True)
class SweepSpec:
    """A one-parameter sweep over a preset, re-checking the claims that depend on it."""

    name: str
    preset: str
    param: str
    label: str
    values: tuple[float, ...]
    claims: tuple[str, ...]
    metrics: tuple[tuple[str, float, str], ...]
    why: str
    log_x: bool = True
    extra: Callable[[float, Mapping[str, Any]], dict[str, Any]] | None = None

    def params_at(self, value: float, base: Mapping[str, Any]) -> dict[str, Any]:
        d: dict[str, Any] = {self.param: value}
        if self.extra is not None:
            d.update(self.extra(value, base))
        return d


def _damping_for(k: float, base: Mapping[str, Any]) -> dict[str, Any]:
    # keep the damping ratio at the default 0.7: C = 2·0.7·√(K·m)
    return {"damping": round(2 * 0.7 * math.sqrt(k * float(base["mass"])), 1)}


_CONTACT_PANELS = (("post_confidence", 1.0, "mean confidence while in contact"),
                   ("acceptable", 1.0, "fraction of trials acceptable"),
                   ("false_alarm", 1.0, "fraction of trials with early alarm"),
                   ("brier", 1.0, "Brier score (0 = perfect)"))
# σ_ε as the filters' F/T error model, as it was before it was split into three parameters:
# NIPF's input noise, FSPF's F/T likelihood width and FSPF's prior force spread, all set to σ_ε
FT_ERROR_ALSO = ("ft_likelihood_width", "init_force_spread")


def _ft_error_for(sigma: float, base: Mapping[str, Any]) -> dict[str, Any]:
    return dict.fromkeys(FT_ERROR_ALSO, sigma)


SIGMA_LABEL = "filters' F/T error σ_ε (N)"
SWEEPS: tuple[SweepSpec, ...] = (
    SweepSpec(
        "input_noise", P, "input_noise", SIGMA_LABEL, (0.25, 0.5, 1.0, 2.0, 4.0),
        ("C03", "C11", "C12", "C15"),
        (("rmse_pos_pre", 1e3, "pre-contact RMSE (mm)"), ("acceptable", 1.0, "fraction of trials acceptable"),
         ("false_alarm", 1.0, "fraction of trials with early alarm"), ("rmse_obs", 1e3, "RMS distance to observations (mm)")),
        "NIPF and FSPF can absorb a biased F/T reading only if their F/T error model σ_ε is wide enough; the "
        "physical-like preset's bias is 1 N. σ_ε sets NIPF's input noise and FSPF's F/T likelihood width and prior "
        "force spread together.",
        extra=_ft_error_for,
    ),
    SweepSpec(
        "ft_bias", P, "ft_bias", "F/T sensor bias (N)", (0.0, 0.5, 1.0, 2.0), ("C02", "C03", "C05", "C11", "C15"),
        (("rmse_pos_pre", 1e3, "pre-contact RMSE (mm)"), ("acceptable", 1.0, "fraction of trials acceptable"),
         ("false_alarm", 1.0, "fraction of trials with early alarm"), ("post_confidence", 1.0, "mean confidence while in contact")),
        "The physical experiment's failure mode is the non-zero-mean F/T error; σ_ε stays at its default 0.5 N.",
        log_x=False,
    ),
    SweepSpec(
        "stiffness_virtual", V, "stiffness", "filters' contact stiffness K (N/m)", (1e3, 3e3, 1e4, 3e4, 1e5),
        ("C09", "C10"), _CONTACT_PANELS,
        "The compliant model's behaviour after contact depends on K (damping C scaled to keep ratio 0.7).",
        extra=_damping_for,
    ),
    SweepSpec(
        "stiffness_physical", P, "stiffness", "filters' contact stiffness K (N/m)", (1e3, 3e3, 1e4, 3e4, 1e5),
        ("C11", "C12"), _CONTACT_PANELS,
        "Compliant vs rigid under the biased sensor may depend on K (damping C scaled to keep ratio 0.7).",
        extra=_damping_for,
    ),
    SweepSpec(
        "truth_damping", P, "truth_damping_ratio", "true wall's damping ratio ζ", (0.1, 0.2, 0.4, 0.7, 1.0, 2.0),
        ("C11", "C12", "C13", "C15"), _CONTACT_PANELS,
        "A less damped true wall makes the palm bounce off it after the impact (at the default 0.05 m/s guarded "
        "approach from ζ ≈ 0.4 down); C11–C13 are about the confidence after contact.",
    ),
    SweepSpec(
        "approach_speed", P, "approach_speed", "guarded approach speed (m/s)", (0.02, 0.05, 0.1, 0.2, 0.4),
        ("C05", "C11", "C12", "C13", "C15"), _CONTACT_PANELS,
        "A faster approach hits the stiff wall harder and bounces (from ≈ 0.1 m/s), and leaves less time for a "
        "biased filter to drift before the onset.",
    ),
)


@dataclass
class Sweep:
    spec: SweepSpec
    configs: list[RunConfig]
    runs: list[Experiment]


def run_sweep(spec: SweepSpec, trials: int, seed: int, execute: Executor | None = None) -> Sweep:
    """Every value of ``spec`` with the same seed (common random numbers across values), each
    value a cell of a sweep (see :func:`run_configs`)."""
    base = experiment_config(spec.preset, trials, seed, traces="none").params.to_dict()
    configs = [experiment_config(spec.preset, trials, seed, spec.params_at(v, base), traces="none") for v in spec.values]
    runs = run_configs([(f"{spec.name}={v:g}", c) for v, c in zip(spec.values, configs, strict=True)],
                       execute=execute)
    return Sweep(spec, configs, runs)


@dataclass(frozen=True)
class GridSpec:
    """A two-parameter grid (y-major) of whole experiments, on which claims are judged cell by cell.

    ``x_also`` are parameters set to the x value too; ``quick_*`` are the coarser values of a
    quick run. ``windows`` are the event tolerance windows (s) at which the ``window_claims`` are
    judged as well (derived from each cell's first-onset metrics, no re-run). ``filters`` are
    the ones drawn in the metric heatmaps.
    """

    name: str
    preset: str
    x_param: str
    x_label: str
    x_values: tuple[float, ...]
    y_param: str
    y_label: str
    y_values: tuple[float, ...]
    filters: tuple[str, ...]
    why: str
    x_also: tuple[str, ...] = ()
    quick_x_values: tuple[float, ...] = ()
    quick_y_values: tuple[float, ...] = ()
    claims: tuple[str, ...] = ()
    windows: tuple[float, ...] = ()
    window_claims: tuple[str, ...] = ()

    def values(self, quick: bool) -> tuple[tuple[float, ...], tuple[float, ...]]:
        if quick and self.quick_x_values:
            return self.quick_x_values, self.quick_y_values or self.y_values
        return self.x_values, self.y_values

    def params_at(self, x: float, y: float) -> dict[str, float]:
        return {self.x_param: x, **{k: x for k in self.x_also}, self.y_param: y}


GRID = GridSpec(
    "noise_vs_bias", P, "input_noise", SIGMA_LABEL, (0.125, 0.25, 0.5, 1.0, 2.0, 4.0, 8.0),
    "ft_bias", "F/T sensor bias (N)", (0.0, 0.25, 0.5, 1.0, 1.5, 2.0), ("nipf", "fspf"),
    "Every physical-experiment claim judged over the filters' F/T error model σ_ε (NIPF's input noise, FSPF's "
    "F/T likelihood width and FSPF's prior force spread, all set to σ_ε) and the true F/T bias "
    "(whether NIPF and FSPF track and predict contact depends on σ_ε relative to the bias), and over the "
    "event tolerance window where a claim uses it.",
    x_also=FT_ERROR_ALSO,
    quick_x_values=(0.25, 0.5, 1.0, 2.0, 4.0), quick_y_values=(0.0, 1.0, 2.0),
    claims=("C02", "C03", "C04", "C05", "C11", "C12", "C13", "C14", "C15"),
    windows=(0.004, 0.010, 0.020, 0.040), window_claims=("C05", "C11"),
)


@dataclass
class Grid:
    spec: GridSpec
    x_values: tuple[float, ...]
    y_values: tuple[float, ...]
    configs: list[list[RunConfig]]
    runs: list[list[Experiment]]

    def cell(self, x: float, y: float) -> Experiment:
        return self.runs[self.y_values.index(y)][self.x_values.index(x)]


def run_grid(spec: GridSpec, trials: int, seed: int, quick: bool = False, execute: Executor | None = None) -> Grid:
    """Every (x, y) of ``spec``: the whole experiment (every filter and model, the Kalman filter,
    SIR's distinct particles at the onset) with the same seed; rows are y values; each (x, y) a
    cell of a sweep (see :func:`run_configs`)."""
    xs, ys = spec.values(quick)
    configs = [[experiment_config(spec.preset, trials, seed, spec.params_at(x, y), traces="none") for x in xs]
               for y in ys]
    flat = run_configs([(f"{spec.name}[{x:g},{y:g}]", configs[j][i]) for j, y in enumerate(ys) for i, x in enumerate(xs)],
                       count_distinct=True, execute=execute)
    runs = [flat[j * len(xs):(j + 1) * len(xs)] for j in range(len(ys))]
    return Grid(spec, xs, ys, configs, runs)


def _grid_table(grid: Grid, metric: str) -> dict[str, list[list[dict[str, float | int | None]]]]:
    """pair → [y][x] summaries of ``metric``."""
    pairs = [f"{f}/{m}" for f in grid.spec.filters for m in MODEL_NAMES]
    return {p: [[summarize(r.per_trial[p][metric]) for r in row] for row in grid.runs] for p in pairs}


# --------------------------------------------------------------------------- claims
@dataclass(frozen=True)
class Check:
    """One comparison. kind: ``mean`` (of a), ``diff`` (mean of a − b, paired within an
    experiment), ``ratio`` (mean a / mean b) or ``trend`` (Spearman ρ of a's mean against a
    sweep's values). The threshold is ``threshold`` × the experiment's parameter ``per`` if given."""

    kind: str
    metric: str
    a: str
    op: str
    threshold: float
    b: str | None = None
    exp: str = V
    exp_b: str | None = None
    per: str | None = None
    sweep: str | None = None

    def describe(self, thr: float) -> str:
        ea = "" if self.kind == "trend" else f" [{self.exp}]"
        eb = f" [{self.exp_b}]" if self.exp_b and self.exp_b != self.exp else ""
        unit_thr = _fmt(thr, self.metric) if self.kind in ("mean", "diff") else f"{thr:g}"
        per = f" (= {self.threshold:g} × {self.per})" if self.per else ""
        if self.kind == "mean":
            return f"mean {self.metric} of {self.a}{ea} {self.op} {unit_thr}{per}"
        if self.kind == "diff":
            paired = "paired " if (self.exp_b or self.exp) == self.exp else ""
            return f"{paired}mean difference {self.metric}: {self.a}{ea} − {self.b}{eb} {self.op} {unit_thr}{per}"
        if self.kind == "ratio":
            return f"mean {self.metric} of {self.a}{ea} / mean of {self.b}{eb} {self.op} {unit_thr}{per}"
        return f"Spearman ρ of mean {self.metric} of {self.a} against {self.sweep} {self.op} {unit_thr}"


@dataclass(frozen=True)
class Claim:
    """A qualitative finding of the paper as a checkable statement."""

    id: str
    figure: str
    statement: str
    reading: str
    metrics: tuple[str, ...]
    pairs: tuple[str, ...]
    experiments: tuple[str, ...]
    checks: tuple[Check, ...]
    sweeps: tuple[str, ...] = ()


def _m(metric: str, a: str, op: str, thr: float, exp: str, per: str | None = None) -> Check:
    return Check("mean", metric, a, op, thr, exp=exp, per=per)


def _d(metric: str, a: str, b: str, op: str, thr: float, exp: str, exp_b: str | None = None) -> Check:
    return Check("diff", metric, a, op, thr, b=b, exp=exp, exp_b=exp_b)


def _r(metric: str, a: str, b: str, op: str, thr: float, exp: str) -> Check:
    return Check("ratio", metric, a, op, thr, b=b, exp=exp)


_NOT_SIR = tuple(p for p in ALL_PAIRS if not p.startswith("sir/"))
_SIR = ("sir/rigid", "sir/compliant")
_CONTACT_METRICS = ("post_confidence", "off_confidence", "near_onset", "detection_delay", "false_alarm",
                    "false_alarm_lead", "drops", "brier")
_EVENT_METRICS = ("touch_recall", "touch_precision", "touch_delay_median", "lift_events", "lift_recall",
                  "lift_precision", "false_touch_rate", "false_lift_rate", "state_accuracy")

CLAIMS: tuple[Claim, ...] = (
    Claim(
        "C01", "Fig. 3",
        "“All filtering methods perform very similarly on tracking tasks in the virtual experiments” "
        "(and are compared to Kalman filters in the linear tracking stage).",
        "With zero-mean F/T noise every filter's pre-contact position RMSE is within a factor "
        f"{_thr('track_factor'):g} of the Kalman filter's (ratio of means, paired over trials).",
        ("rmse_pos_pre", "rmse_vel_pre"), (*ALL_PAIRS, "kalman"), (V,),
        tuple(_r("rmse_pos_pre", p, "kalman", "<=", _thr("track_factor"), V) for p in ALL_PAIRS),
    ),
    Claim(
        "C02", "Fig. 4",
        "“In the physical experiments, SIR diverge[s] from the actual trajectory soon after tracking starts … "
        "because the F/T sensor readings … have a non-zero mean Gaussian noise.”",
        f"Under the biased sensor SIR's pre-contact RMSE is at least {_thr('diverge_sigmas'):g} σ_o "
        "(it no longer follows the observations).",
        ("rmse_pos_pre", "rmse_vel_pre"), (*ALL_PAIRS, "kalman"), (P,),
        tuple(_m("rmse_pos_pre", p, ">=", _thr("diverge_sigmas"), P, per="obs_noise") for p in _SIR),
        ("ft_bias",),
    ),
    Claim(
        "C03", "Fig. 4",
        "“… while other filtering methods perform similarly” (NIPF, NSPF, PJPF, FSPF keep tracking under the "
        "biased sensor).",
        f"Each non-SIR filter's pre-contact RMSE under the biased sensor is at most {_thr('track_sigmas'):g} σ_o, "
        f"and SIR's is at least {_thr('diverge_factor'):g}× theirs (same model, paired).",
        ("rmse_pos_pre", "rmse_obs"), (*ALL_PAIRS, "kalman"), (P,),
        tuple(_m("rmse_pos_pre", p, "<=", _thr("track_sigmas"), P, per="obs_noise") for p in _NOT_SIR)
        + tuple(_r("rmse_pos_pre", f"sir/{p.split('/')[1]}", p, ">=", _thr("diverge_factor"), P) for p in _NOT_SIR),
        ("input_noise", "ft_bias"),
    ),
    Claim(
        "C04", "Fig. 4",
        "“The degeneracy of the particle filter happens and all particles except one particle die” (SIR under "
        "the biased sensor).",
        f"Just before the onset SIR holds at most {_thr('few_fraction'):g}·N distinct particle states under the "
        "biased sensor, and fewer than in the virtual experiment.",
        ("distinct_at_onset", "min_ess", "rmse_pos_pre"), _SIR, (P, V),
        tuple(_m("distinct_at_onset", p, "<=", _thr("few_fraction"), P, per="particles") for p in _SIR)
        + tuple(_d("distinct_at_onset", p, p, "<", 0.0, P, V) for p in _SIR),
    ),
    Claim(
        "C05", "Figs. 7–8",
        "“SIR particle filter predict[s] contact far ahead of actual contact as a result of the divergence.”",
        f"Under the biased sensor SIR's confidence crosses the detection threshold more than the event window "
        f"(±{1e3 * _thr('onset_window'):g} ms) before the onset in ≥ {_thr('alarm_fraction'):g} of the trials, its "
        f"first crossing on average ≥ {1e3 * _thr('far_ahead'):g} ms early.",
        ("false_alarm", "false_alarm_any", "false_alarm_lead"), ALL_PAIRS, (P,),
        tuple(_m("false_alarm", p, ">=", _thr("alarm_fraction"), P) for p in _SIR)
        + tuple(_m("false_alarm_lead", p, ">=", _thr("far_ahead"), P) for p in _SIR),
        ("ft_bias", "approach_speed"),
    ),
    Claim(
        "C06", "Figs. 5–6",
        "“In the virtual experiments all the filtering methods show a boost of the contact confidence very "
        "close to the actual contact.”",
        f"For every filter and model, the first crossing of the detection threshold lies within "
        f"±{1e3 * _thr('onset_window'):g} ms of the true onset in ≥ {_thr('near_fraction'):g} of the trials.",
        ("near_onset", "detection_delay", "false_alarm", "false_alarm_lead"), ALL_PAIRS, (V,),
        tuple(_m("near_onset", p, ">=", _thr("near_fraction"), V) for p in ALL_PAIRS),
    ),
    Claim(
        "C07", "Fig. 5",
        "Rigid model: NIPF and FSPF keep a high contact confidence after contact, while the vibration "
        "“explains the major drop of contact confidence for NSPF and PJPF”.",
        f"Virtual, rigid: mean post-contact confidence ≥ {_thr('high_confidence'):g} for NIPF and FSPF and ≤ "
        f"{_thr('low_confidence'):g} for NSPF and PJPF.",
        _CONTACT_METRICS, ALL_PAIRS, (V,),
        (_m("post_confidence", "nipf/rigid", ">=", _thr("high_confidence"), V),
         _m("post_confidence", "fspf/rigid", ">=", _thr("high_confidence"), V),
         _m("post_confidence", "nspf/rigid", "<=", _thr("low_confidence"), V),
         _m("post_confidence", "pjpf/rigid", "<=", _thr("low_confidence"), V)),
    ),
    Claim(
        "C08", "Fig. 5",
        "“NIPF and FSPF perform significantly better than NSPF and PJPF in the rigid body model case.”",
        f"Virtual, rigid: the paired difference of mean post-contact confidence, NIPF or FSPF minus NSPF or "
        f"PJPF, is ≥ {_thr('better_margin'):g}.",
        ("post_confidence",), ALL_PAIRS, (V,),
        tuple(_d("post_confidence", f"{a}/rigid", f"{b}/rigid", ">=", _thr("better_margin"), V)
              for a in ("nipf", "fspf") for b in ("nspf", "pjpf")),
    ),
    Claim(
        "C09", "Figs. 5–6",
        "“SIR particle filter with rigid body model as well as SIR particle filter, NIPF and FSPF with compliant "
        "body model show consistence of the contact confidence.”",
        f"Virtual: mean post-contact confidence ≥ {_thr('high_confidence'):g} for SIR/rigid, SIR/compliant, "
        "NIPF/compliant and FSPF/compliant.",
        _CONTACT_METRICS, ALL_PAIRS, (V,),
        tuple(_m("post_confidence", p, ">=", _thr("high_confidence"), V)
              for p in ("sir/rigid", "sir/compliant", "nipf/compliant", "fspf/compliant")),
        ("stiffness_virtual",),
    ),
    Claim(
        "C10", "Figs. 5–6",
        "“In the compliant body model, however, the particles are moved back to the boundary ‘gently’ by the "
        "compliant constraint” (NSPF and PJPF lose less confidence than with the rigid model).",
        f"Virtual: NSPF's and PJPF's mean post-contact confidence is ≥ {_thr('gentle_margin'):g} higher with the "
        "compliant model than with the rigid one (paired).",
        ("post_confidence", "drops"), ALL_PAIRS, (V,),
        tuple(_d("post_confidence", f"{f}/compliant", f"{f}/rigid", ">=", _thr("gentle_margin"), V)
              for f in ("nspf", "pjpf")),
        ("stiffness_virtual",),
    ),
    Claim(
        "C11", "Figs. 7–8",
        "“For the physical experiments … only FSPF and NIPF give acceptable contact prediction.”",
        f"Under the biased sensor, a trial's prediction is acceptable when its first threshold crossing is within "
        f"±{1e3 * _thr('onset_window'):g} ms of the onset and its post-contact confidence is ≥ "
        f"{_thr('high_confidence'):g}. NIPF and FSPF (both models) are acceptable in ≥ "
        f"{_thr('accept_fraction'):g} of the trials; SIR, NSPF and PJPF in fewer.",
        ("acceptable", *_CONTACT_METRICS), ALL_PAIRS, (P,),
        tuple(_m("acceptable", p, ">=", _thr("accept_fraction"), P) for p in ALL_PAIRS
              if p.split("/")[0] in ("nipf", "fspf"))
        + tuple(_m("acceptable", p, "<", _thr("accept_fraction"), P) for p in ALL_PAIRS
                if p.split("/")[0] not in ("nipf", "fspf")),
        ("input_noise", "ft_bias", "stiffness_physical", "truth_damping", "approach_speed"),
    ),
    Claim(
        "C12", "Figs. 7–8",
        "“The rigid body model and compliant body model do not perform very differently and the compliant "
        "body model performs slightly better.”",
        f"Under the biased sensor, for NIPF and FSPF: the paired Brier score difference rigid − compliant is > 0 "
        f"(compliant better) and ≤ {_thr('slight_brier'):g} (not very different).",
        ("brier", "post_confidence", "acceptable"), ALL_PAIRS, (P,),
        tuple(_d("brier", f"{f}/rigid", f"{f}/compliant", ">", 0.0, P) for f in ("nipf", "fspf"))
        + tuple(_d("brier", f"{f}/rigid", f"{f}/compliant", "<=", _thr("slight_brier"), P) for f in ("nipf", "fspf")),
        ("input_noise", "stiffness_physical", "truth_damping", "approach_speed"),
    ),
    Claim(
        "C13", "Figs. 7–8",
        "“Even though SIR particle filter makes bad contact prediction, its behavior shows that the compliant "
        "body model makes the contact prediction smoother than the rigid body model.”",
        "Under the biased sensor, SIR's total variation of the confidence Σ|Δc| over the run is larger with the "
        "rigid model than with the compliant one (paired difference > 0).",
        ("tv_confidence", "drops"), ALL_PAIRS, (P,),
        (_d("tv_confidence", "sir/rigid", "sir/compliant", ">", 0.0, P),),
        ("truth_damping", "approach_speed"),
    ),
    Claim(
        "C14", "Sec. V-A",
        "“The noise level needs to be picked carefully … lower noise level will favor the state transition model "
        "and higher noise level will favor the observation model.”",
        f"Across the σ_ε sweep (biased sensor), NIPF's RMS distance to the observations decreases with σ_ε "
        f"(Spearman ρ of the means ≤ {_thr('trend_rho'):g}), for both models.",
        ("rmse_obs",), ("nipf/rigid", "nipf/compliant"), (P,),
        tuple(Check("trend", "rmse_obs", p, "<=", _thr("trend_rho"), exp=P, sweep="input_noise")
              for p in ("nipf/rigid", "nipf/compliant")),
        ("input_noise",),
    ),
    Claim(
        "C15", "Figs. 7–8",
        "C11 scored on every contact event: “only FSPF and NIPF give acceptable contact prediction”.",
        f"As C11, but a trial is acceptable when its detected contact state follows the truth up to the event "
        f"window (±{1e3 * _thr('onset_window'):g} ms): every true touch-down and lift-off is matched by a threshold "
        f"crossing and every crossing by a true event. NIPF and FSPF (both models) are acceptable in ≥ "
        f"{_thr('accept_fraction'):g} of the trials; SIR, NSPF and PJPF in fewer.",
        ("acceptable_events", *_EVENT_METRICS), ALL_PAIRS, (P,),
        tuple(_m("acceptable_events", p, ">=", _thr("accept_fraction"), P) for p in ALL_PAIRS
              if p.split("/")[0] in ("nipf", "fspf"))
        + tuple(_m("acceptable_events", p, "<", _thr("accept_fraction"), P) for p in ALL_PAIRS
                if p.split("/")[0] not in ("nipf", "fspf")),
        ("input_noise", "ft_bias", "truth_damping", "approach_speed"),
    ),
)
# The event-window threshold is the engine's default event window: one number, in one place each.
assert THRESHOLDS["onset_window"][0] == Params().event_window


# --------------------------------------------------------------------------- mapping (not in the paper)
@dataclass(frozen=True)
class MapSpec:
    """One mapping experiment: every filter estimates the wall (prior: MAP_PRIOR_OFFSET too far,
    MAP_PRIOR_STD) on ``preset`` with ``params``, with the contact models ``models``."""

    name: str
    label: str
    preset: str
    params: Mapping[str, Any]
    models: tuple[str, ...]
    why: str


MAP_PRIOR_OFFSET = 0.003  # m: the guessed wall is 3 mm beyond the true one …
MAP_PRIOR_STD = 0.005  # m: … with 5 mm uncertainty
_COMPLIANT_WALL = {"truth_model": "compliant", "truth_stiffness": Params().truth_stiffness,
                   "truth_damping_ratio": Params().truth_damping_ratio}
_KC = {"stiffness_prior": "uniform", "stiffness_prior_lo": 1e4, "stiffness_prior_hi": 3e5,
       "damping_prior": "uniform", "damping_prior_lo": 0.0, "damping_prior_hi": 1000.0}
MAP_SPECS: tuple[MapSpec, ...] = (
    MapSpec("map_virtual", "correct model: rigid wall, zero-mean F/T noise", V, {}, MODEL_NAMES,
            "The rigid filters' model is the world's: the map should be accurate and its intervals honest."),
    MapSpec("map_naive", "naive augmented filter (walls only copied)", V, {"map_method": "naive"}, MODEL_NAMES,
            "The same world without any move of the walls after resampling: the degeneracy the remedy prevents."),
    MapSpec("map_bias", "biased F/T sensor (+1 N), rigid wall", V, {"ft_bias": 1.0}, MODEL_NAMES,
            "The physical experiment's failure mode alone: filters that cannot absorb the bias drift before contact."),
    MapSpec("map_compliance", "compliant wall (K = 1e5 N/m), the filters' K = 1e4 N/m known", V, _COMPLIANT_WALL,
            MODEL_NAMES, "Compliance alone, with the compliant filters' stiffness ten times too soft."),
    MapSpec("map_compliance_kc", "compliant wall, K and C estimated (uniform priors)", V, {**_COMPLIANT_WALL, **_KC},
            ("compliant",), "The compliant filters estimate K ∈ [1e4, 3e5] N/m and C ∈ [0, 1000] N·s/m with the wall."),
    MapSpec("map_compliance_kc_1000", "compliant wall, K and C estimated, 1000 particles", V,
            {**_COMPLIANT_WALL, **_KC, "particles": 1000}, ("compliant",),
            "As above with 1000 particles: whether the intervals' calibration is a matter of particle count."),
    MapSpec("map_physical", "physical-like world: F/T bias, stiff compliant wall, friction, guarded approach", P, {},
            MODEL_NAMES, "Every mismatch of the physical-like preset at once (+1 N F/T bias, K = 1e5 N/m against "
            "the filters' 1e4, 0.2 N friction, a 0.05 m/s guarded approach from 20 mm): measured and reported "
            "per filter, with no claim written for it."),
)


def map_config(spec: MapSpec, trials: int, seed: int) -> RunConfig:
    """The run config of one mapping experiment: every filter, the wall estimated, no Kalman."""
    wall = float(spec.params.get("wall", Params.from_dict(PRESETS[spec.preset]).wall))
    params = {"wall_prior_mean": wall + MAP_PRIOR_OFFSET, "wall_prior_std": MAP_PRIOR_STD, **spec.params}
    return RunConfig.from_dict({"preset": spec.preset, "params": params, "trials": trials, "seed": seed,
                                "traces": "summary", "filters": list(FILTER_NAMES), "models": list(spec.models),
                                "kalman": False, "wall": "estimated"})


def map_verdict(per_trial: Mapping[str, F64]) -> str:
    """``maps well`` (mean error ≤ map_error and 90 % coverage ≥ map_coverage), ``accurate,
    overconfident`` (the error but not the coverage) or ``wrong wall``."""
    err = float(np.nanmean(per_trial["wall_error"]))
    cover = float(np.nanmean(per_trial["wall_cover90"]))
    if err <= _thr("map_error"):
        return "maps well" if cover >= _thr("map_coverage") else "accurate, overconfident"
    return "wrong wall"


_MAP_METRICS = ("wall_error", "wall_std", "wall_cover50", "wall_cover90", "wall_converged", "wall_converge_time",
                "final_unique")
MAP_CLAIMS: tuple[Claim, ...] = (
    Claim(
        "M1", "map", "With a correct model the wall is estimated accurately and with an honest uncertainty.",
        f"Correct model (rigid wall, zero-mean noise): SIR, NIPF and FSPF with the rigid model end with a mean "
        f"wall error ≤ {1e3 * _thr('map_error'):g} mm, their 90 % interval holds the truth in ≥ "
        f"{_thr('map_coverage'):g} of the trials and the map converges in ≥ {_thr('map_converged'):g}.",
        _MAP_METRICS, tuple(f"{f}/rigid" for f in FILTER_NAMES), ("map_virtual",),
        tuple(c for f in ("sir", "nipf", "fspf") for c in (
            _m("wall_error", f"{f}/rigid", "<=", _thr("map_error"), "map_virtual"),
            _m("wall_cover90", f"{f}/rigid", ">=", _thr("map_coverage"), "map_virtual"),
            _m("wall_converged", f"{f}/rigid", ">=", _thr("map_converged"), "map_virtual"))),
    ),
    Claim(
        "M2", "map", "A static parameter only copied by resampling degenerates (the naive augmented filter).",
        f"Naive filter, correct model: NIPF/rigid ends with at most {_thr('few_fraction'):g}·N distinct walls and its "
        f"90 % interval holds the truth in fewer than {_thr('collapse_coverage'):g} of the trials.",
        _MAP_METRICS, ("nipf/rigid", "fspf/rigid"), ("map_naive",),
        (_m("final_unique", "nipf/rigid", "<=", _thr("few_fraction"), "map_naive", per="particles"),
         _m("wall_cover90", "nipf/rigid", "<", _thr("collapse_coverage"), "map_naive")),
    ),
    Claim(
        "M3", "map", "Under a biased F/T sensor, the filters that keep tracking the palm still map the wall; the "
        "ones that drift put it in the wrong place.",
        f"Biased sensor (+1 N), rigid wall: NSPF and PJPF (rigid) end within {1e3 * _thr('map_error'):g} mm of the "
        "true wall; SIR, NIPF and FSPF (rigid, σ_ε = 0.5 N) do not.",
        _MAP_METRICS, ALL_PAIRS, ("map_bias",),
        tuple(_m("wall_error", f"{f}/rigid", "<=", _thr("map_error"), "map_bias") for f in ("nspf", "pjpf"))
        + tuple(_m("wall_error", f"{f}/rigid", ">", _thr("map_error"), "map_bias") for f in ("sir", "nipf", "fspf")),
    ),
    Claim(
        "M4", "map", "A wrong known stiffness biases the compliant filters' wall beyond their own uncertainty.",
        f"Compliant wall (K = 1e5 N/m), the filters' K = 1e4 N/m: every compliant filter's 90 % interval holds the "
        f"true wall in fewer than {_thr('collapse_coverage'):g} of the trials.",
        _MAP_METRICS, tuple(f"{f}/compliant" for f in FILTER_NAMES), ("map_compliance",),
        tuple(_m("wall_cover90", f"{f}/compliant", "<", _thr("collapse_coverage"), "map_compliance")
              for f in FILTER_NAMES),
    ),
    Claim(
        "M5", "map", "Estimating K and C with the wall makes the compliant map accurate, and with enough particles "
        "honest.",
        f"Compliant wall, K and C estimated: NIPF/compliant ends within {1e3 * _thr('map_error'):g} mm with 150 "
        f"particles, and with 1000 particles its 90 % interval holds the truth in ≥ {_thr('map_coverage'):g} of "
        "the trials.",
        (*_MAP_METRICS, "stiffness_error", "stiffness_cover90"), tuple(f"{f}/compliant" for f in FILTER_NAMES),
        ("map_compliance_kc", "map_compliance_kc_1000"),
        (_m("wall_error", "nipf/compliant", "<=", _thr("map_error"), "map_compliance_kc"),
         _m("wall_error", "nipf/compliant", "<=", _thr("map_error"), "map_compliance_kc_1000"),
         _m("wall_cover90", "nipf/compliant", ">=", _thr("map_coverage"), "map_compliance_kc_1000")),
    ),
)


_OPS: dict[str, Callable[[float, float], bool]] = {
    ">=": lambda a, b: a >= b, "<=": lambda a, b: a <= b, ">": lambda a, b: a > b, "<": lambda a, b: a < b,
}


def _ranks(y: F64) -> F64:
    """Ranks 0 … k−1 along the last axis (ties broken by order; the means are continuous)."""
    return np.argsort(np.argsort(y, axis=-1), axis=-1).astype(np.float64)


def _spearman(x: F64, y: F64) -> F64:
    """Spearman ρ of x (k,) against each row of y (..., k); NaN where y has a NaN."""
    rx = _ranks(x)
    ry = _ranks(y)
    rx = rx - rx.mean()
    ry = ry - ry.mean(axis=-1, keepdims=True)
    den = np.sqrt((rx * rx).sum() * (ry * ry).sum(axis=-1))
    with np.errstate(invalid="ignore", divide="ignore"):
        rho = (ry * rx).sum(axis=-1) / den
    return np.where(np.isfinite(y).all(axis=-1), rho, np.nan)


def _boot(stat: Callable[[NDArray[np.int64]], F64], n: int, rng: np.random.Generator,
          resamples: int) -> tuple[float, float] | None:
    """Percentile 95 % interval of ``stat`` over ``resamples`` resamplings of n trials.

    stat maps an index array (resamples, n) to (resamples,) values."""
    if n < 2:
        return None
    vals = np.asarray(stat(rng.integers(0, n, (resamples, n))), np.float64)
    vals = vals[np.isfinite(vals)]
    if vals.size < resamples // 2:
        return None
    lo, hi = np.quantile(vals, [0.025, 0.975])
    return float(lo), float(hi)


def _ratio_of_means(a: F64, b: F64) -> F64:
    den = b.mean(axis=-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(den > 0, a.mean(axis=-1) / np.where(den > 0, den, 1.0), np.nan)


def _check_value(check: Check, exps: Mapping[str, Experiment], sweeps: Mapping[str, Sweep],
                 rng: np.random.Generator, resamples: int) -> tuple[float, tuple[float, float] | None, int]:
    """(point estimate, bootstrap 95 % interval, trials used)."""
    if check.kind == "trend":
        assert check.sweep is not None
        sw = sweeps[check.sweep]
        mat = np.stack([r.per_trial[check.a][check.metric] for r in sw.runs])  # (values, trials)
        x = np.asarray(sw.spec.values, np.float64)
        point = float(_spearman(x, mat.mean(axis=1)))
        # the same trials at every swept value (common random numbers): resample trials jointly
        ci = _boot(lambda i: _spearman(x, mat[:, i].mean(axis=2).T), mat.shape[1], rng, resamples)
        return point, ci, int(mat.shape[1])
    xa = exps[check.exp].per_trial[check.a][check.metric]
    if check.kind == "mean":
        v = xa[np.isfinite(xa)]
        if v.size == 0:
            return math.nan, None, 0
        return float(v.mean()), _boot(lambda i: v[i].mean(axis=1), v.size, rng, resamples), int(v.size)
    assert check.b is not None
    exp_b = check.exp_b or check.exp
    xb = exps[exp_b].per_trial[check.b][check.metric]
    if exp_b == check.exp:  # paired: the same trials, the same sensor data
        ok = np.isfinite(xa) & np.isfinite(xb)
        a, b = xa[ok], xb[ok]
        if a.size == 0:
            return math.nan, None, 0
        if check.kind == "diff":
            d = a - b
            return float(d.mean()), _boot(lambda i: d[i].mean(axis=1), d.size, rng, resamples), int(d.size)
        return (float(_ratio_of_means(a, b)), _boot(lambda i: _ratio_of_means(a[i], b[i]), a.size, rng, resamples),
                int(a.size))
    a, b = xa[np.isfinite(xa)], xb[np.isfinite(xb)]  # independent experiments: resample each
    if a.size == 0 or b.size == 0:
        return math.nan, None, 0
    if a.size < 2 or b.size < 2:
        ci = None
    else:
        ra, rb = a[rng.integers(0, a.size, (resamples, a.size))], b[rng.integers(0, b.size, (resamples, b.size))]
        vals = ra.mean(axis=1) - rb.mean(axis=1) if check.kind == "diff" else _ratio_of_means(ra, rb)
        vals = vals[np.isfinite(vals)]
        lo, hi = np.quantile(vals, [0.025, 0.975])
        ci = (float(lo), float(hi))
    point = float(a.mean() - b.mean()) if check.kind == "diff" else float(_ratio_of_means(a, b))
    return point, ci, int(min(a.size, b.size))


def _threshold(check: Check, exps: Mapping[str, Experiment]) -> float:
    if check.per is None:
        return check.threshold
    return check.threshold * float(getattr(exps[check.exp].config.params, check.per))


def evaluate_claim(claim: Claim, exps: Mapping[str, Experiment], sweeps: Mapping[str, Sweep] | None = None, *,
                   seed: int = 0, resamples: int = BOOTSTRAP_RESAMPLES) -> dict[str, Any]:
    """Evaluate every check of ``claim``; a JSON-able dict (see claims.md for the fields)."""
    sweeps = sweeps or {}
    checks = []
    for j, chk in enumerate(claim.checks):
        rng = claim_rng(seed, int(claim.id[1:]), j)
        thr = _threshold(chk, exps)
        value, ci, n = _check_value(chk, exps, sweeps, rng, resamples)
        ok = math.isfinite(value) and _OPS[chk.op](value, thr)
        robust = ok and ci is not None and _OPS[chk.op](ci[0], thr) and _OPS[chk.op](ci[1], thr)
        checks.append({
            "description": chk.describe(thr), "kind": chk.kind, "metric": chk.metric, "a": chk.a, "b": chk.b,
            "experiment": chk.exp, "experiment_b": chk.exp_b or (chk.exp if chk.b else None), "op": chk.op,
            "threshold": thr, "value": value if math.isfinite(value) else None,
            "ci95": list(ci) if ci is not None else None, "n": n, "passed": bool(ok), "robust": bool(robust),
        })
    values: dict[str, dict[str, dict[str, Any]]] = {}
    for e in claim.experiments:
        if e not in exps:
            continue
        values[e] = {}
        for pair in claim.pairs:
            pt = exps[e].per_trial.get(pair)
            if pt is None:
                continue
            values[e][pair] = {m: summarize(pt[m]) for m in claim.metrics if m in pt}
    holds = all(c["passed"] for c in checks)
    marginal = holds and not all(c["robust"] for c in checks)
    verdict = "holds" if holds and not marginal else ("holds (marginal)" if holds else "does not hold")
    return {
        "id": claim.id, "figure": claim.figure, "statement": claim.statement, "reading": claim.reading,
        "metrics": {m: {"unit": (DERIVED.get(m) or METRICS.get(m) or MAP_METRICS.get(m) or ("", m))[0],
                        "label": _metric_label(m)} for m in claim.metrics},
        "experiments": list(claim.experiments), "checks": checks, "values": values, "holds": holds,
        "marginal": marginal, "verdict": verdict, "failed_checks": [_failed_text(c) for c in checks if not c["passed"]],
        "sweeps": list(claim.sweeps),
    }


def _failed_text(ch: dict[str, Any]) -> str:
    """A failing check with its measured value and interval."""
    def f(x: float | None) -> str:
        if x is None:
            return "–"
        return _fmt(x, ch["metric"]) if ch["kind"] in ("mean", "diff") else f"{x:.3g}"

    ci = "" if ch["ci95"] is None else f" [95 % CI {f(ch['ci95'][0])}, {f(ch['ci95'][1])}]"
    return f"{ch['description']}: measured {f(ch['value'])}{ci}"


# --------------------------------------------------------------------------- claims as regions
B = "physical-like-bouncing"
PHYSICAL_CLAIMS: tuple[str, ...] = tuple(c.id for c in CLAIMS if P in c.experiments)


def at_window(e: Experiment, window: float) -> Experiment:
    """``e`` with its window-dependent metrics (:func:`derive_window`) at another event window."""
    dt = e.config.params.dt
    per = {pair: ({**d, **derive_window(d, window, dt, e.onset_row is not None)} if pair != "kalman" else d)
           for pair, d in e.per_trial.items()}
    return Experiment(f"{e.name}@{1e3 * window:g}ms", e.config, e.result, per, e.onset_row, e.elapsed_s)


@dataclass
class Region:
    """The verdict of one claim at every cell of a grid ([y][x], y-major), at one event window
    (None: each cell's own event window, the default)."""

    claim: str
    window: float | None
    verdicts: list[list[str]]

    @property
    def holds(self) -> list[list[bool]]:
        return [[v.startswith("holds") for v in row] for row in self.verdicts]

    @property
    def fraction(self) -> float:
        cells = [h for row in self.holds for h in row]
        return sum(cells) / len(cells)


def grid_default(spec: GridSpec) -> tuple[float, float]:
    """The preset's own (x, y) point: where the single-point verdict is judged."""
    p = experiment_config(spec.preset, 1, 0).params
    return float(getattr(p, spec.x_param)), float(getattr(p, spec.y_param))


def evaluate_regions(grid: Grid, exps: Mapping[str, Experiment], *, seed: int = 0) -> list[Region]:
    """Every claim of the grid at every cell (and the window claims at every window).

    Each cell is judged exactly as the single-point claim is (same checks, thresholds, bootstrap
    and seed), with the cell's experiment in place of the preset's; the virtual experiment stays
    the reference where a claim compares with it. A trend claim over σ_ε (C14) is judged along
    each row of the grid, so its verdict is the same across a row.
    """
    spec = grid.spec
    by_id = {c.id: c for c in CLAIMS}
    out: list[Region] = []
    for cid in spec.claims:
        claim = by_id[cid]
        windows: list[float | None] = list(spec.windows) if cid in spec.window_claims else [None]
        for w in windows:
            verdicts: list[list[str]] = []
            for row_cfg, row in zip(grid.configs, grid.runs, strict=True):
                cells = row if w is None else [at_window(e, w) for e in row]
                row_sweep = Sweep(SweepSpec(spec.x_param, spec.preset, spec.x_param, spec.x_label, grid.x_values, (),
                                            (), ""), row_cfg, cells)
                sweeps = {"input_noise": row_sweep}
                trend = all(c.kind == "trend" for c in claim.checks)
                if trend:  # one verdict per row
                    v = evaluate_claim(claim, {spec.preset: cells[0], V: exps[V]}, sweeps, seed=seed)["verdict"]
                    verdicts.append([v] * len(cells))
                else:
                    verdicts.append([evaluate_claim(claim, {spec.preset: e, V: exps[V]}, sweeps, seed=seed)["verdict"]
                                     for e in cells])
            out.append(Region(cid, w, verdicts))
    return out


def _region_at_default(regions: list[Region], grid: Grid, cid: str) -> tuple[Region, str]:
    """The claim's main region (at the default window) and its verdict at the default point."""
    x0, y0 = grid_default(grid.spec)
    default_w = Params().event_window
    cands = [r for r in regions if r.claim == cid and (r.window is None or abs(r.window - default_w) < 1e-12)]
    r = cands[0]
    return r, r.verdicts[grid.y_values.index(y0)][grid.x_values.index(x0)]


# --------------------------------------------------------------------------- measured findings
def sir_collapse(exps: Mapping[str, Experiment], grid: Grid) -> dict[str, Any]:
    """SIR's distinct particle states just before the onset with and without an F/T bias."""
    x0, y0 = grid_default(grid.spec)
    n = exps[V].config.params.particles
    cases: list[tuple[str, Experiment]] = [("virtual (zero-mean F/T noise, the filters' rigid model is the truth)",
                                            exps[V])]
    if 0.0 in grid.y_values:
        cases.append(("physical-like with the F/T bias set to 0 (friction and the compliant wall remain)",
                      grid.cell(x0, 0.0)))
    cases.append((f"physical-like (F/T bias {y0:g} N)", exps[P]))
    rows: list[dict[str, Any]] = []
    means: list[tuple[bool, float, float, float]] = []  # (unbiased, mean, min, max)
    for k, (label, e) in enumerate(cases):
        for pair in _SIR:
            d = e.per_trial[pair]["distinct_at_onset"]
            rows.append({"case": label, "pair": pair, "distinct_at_onset": summarize(d), "min": float(np.min(d)),
                         "max": float(np.max(d)), "lineages_at_onset": summarize(e.per_trial[pair]["lineages_at_onset"]),
                         "alarm_before_onset": summarize(e.per_trial[pair]["false_alarm_any"])})
            means.append((k < len(cases) - 1, float(np.mean(d)), float(np.min(d)), float(np.max(d))))
    few = _thr("few_fraction") * n
    unbiased = [m for m in means if m[0]]
    lo = min(m[2] for m in unbiased)
    hi = max(m[3] for m in unbiased)
    collapsed = all(m[1] <= few for m in unbiased)
    top = max(m[1] for m in unbiased)
    if collapsed:
        text = (f"Without any F/T bias SIR still collapses: just before the onset it holds {lo:g}–{hi:g} distinct "
                f"particle states of N = {n} (range over trials and both models; the mean at most {top:.3g}, below "
                f"{_thr('few_fraction'):g}·N = {few:g}) in the virtual experiment, where the F/T noise is zero-mean "
                "and the filters' rigid model is the truth, as in the physical-like one with the bias set to 0. "
                "SIR's transition is deterministic, so every resampling that duplicates a particle removes a "
                "distinct state for good: the collapse needs neither a bias nor a divergence, which undercuts the "
                "paper's explanation of it as bias-driven.")
    else:
        text = (f"Without an F/T bias SIR keeps up to {top:.3g} distinct particle states on average just before the "
                f"onset (of N = {n}, above {_thr('few_fraction'):g}·N = {few:g}; range {lo:g}–{hi:g} over trials and "
                "both models): in these runs the collapse needs the bias, as the paper explains.")
    return {"id": "S1", "title": "SIR collapses to few distinct particles even without an F/T bias",
            "statement": text, "collapsed_without_bias": collapsed, "few_threshold": few, "rows": rows}


PJPF_METRICS = ("post_confidence", "off_confidence", "state_accuracy", "touch_recall", "touch_precision",
                "false_touch_rate", "false_lift_rate", "near_onset", "brier", "rmse_pos_pre", "final_unique")


def run_pjpf_readings(trials: int, seed: int, execute: Executor | None = None) -> dict[str, Experiment]:
    """PJPF on the compliant model with the direct-gap reading, per preset (same seeds and
    random streams as the main experiments, so the two readings are paired trial by trial);
    each preset a cell of a sweep (see :func:`run_configs`)."""
    named = [(f"pjpf_gap_{preset}", RunConfig.from_dict({
        "preset": preset, "params": {"pjpf_distance": "gap"}, "trials": trials, "seed": seed, "traces": "none",
        "filters": ["pjpf"], "models": ["compliant"], "kalman": False})) for preset in (V, P)]
    return dict(zip((V, P), run_configs(named, execute=execute), strict=True))


def pjpf_comparison(exps: Mapping[str, Experiment], gap: Mapping[str, Experiment], *, seed: int = 0) -> dict[str, Any]:
    """Both readings of PJPF's distance side by side, and C10 re-judged with the gap reading."""
    pair = "pjpf/compliant"
    table = {preset: {"spring": {m: summarize(exps[preset].per_trial[pair][m]) for m in PJPF_METRICS},
                      "gap": {m: summarize(gap[preset].per_trial[pair][m]) for m in PJPF_METRICS}}
             for preset in gap}
    swapped = {}
    for preset, e in exps.items():
        per = dict(e.per_trial)
        if preset in gap:
            per[pair] = gap[preset].per_trial[pair]
        swapped[preset] = Experiment(e.name, e.config, e.result, per, e.onset_row, e.elapsed_s)
    c10 = next(c for c in CLAIMS if c.id == "C10")
    return {"pair": pair, "metrics": list(PJPF_METRICS), "table": table,
            "C10": {"spring": evaluate_claim(c10, exps, seed=seed)["verdict"],
                    "gap": evaluate_claim(c10, swapped, seed=seed)["verdict"]}}


def truth_figures(preset: str) -> dict[str, float | None]:
    """What a preset's truth does: onset, impact speed, contact after the onset, contact force."""
    p = experiment_config(preset, 1, 0).params
    tr = simulate(p, 1, 0)
    assert tr.true_v is not None and tr.true_x is not None and tr.contact_force is not None
    assert tr.true_contact is not None
    on = tr.onset_row
    if on is None:
        return {"onset_s": None, "impact_speed": None, "contact_fraction_after_onset": None, "max_gap_after_onset": None,
                "contact_force": None, "peak_force": None}
    after = tr.true_contact[on:]
    return {"onset_s": on * p.dt, "impact_speed": float(tr.true_v[on - 1]),
            "contact_fraction_after_onset": float(after.mean()),
            "max_gap_after_onset": float(max(0.0, (p.wall - tr.true_x[on:]).max())),
            "contact_force": float(tr.contact_force[-20:].mean()), "peak_force": float(tr.contact_force.max()),
            "touch_downs": float(np.sum(after[1:] & ~after[:-1]) + 1), "lift_offs": float(np.sum(~after[1:] & after[:-1]))}


# --------------------------------------------------------------------------- the report
@dataclass
class Report:
    out: Path
    trials: int
    seed: int
    quick: bool
    experiments: dict[str, Experiment]
    sweeps: dict[str, Sweep]
    grid: Grid
    claims: list[dict[str, Any]]
    sweep_claims: dict[str, dict[str, list[bool]]]
    figures: list[dict[str, Any]]
    png_note: str | None
    wall_time_s: float
    engine_time_s: float
    particle_steps: float
    files: list[str] = field(default_factory=list)
    map_experiments: dict[str, Experiment] = field(default_factory=dict)
    map_claims: list[dict[str, Any]] = field(default_factory=list)
    map_rows: list[dict[str, Any]] = field(default_factory=list)
    regions: list[Region] = field(default_factory=list)
    bouncing_claims: dict[str, str] = field(default_factory=dict)
    findings: list[dict[str, Any]] = field(default_factory=list)
    pjpf: dict[str, Any] = field(default_factory=dict)
    truths: dict[str, dict[str, float | None]] = field(default_factory=dict)

    def region_summary(self, cid: str) -> dict[str, Any] | None:
        """verdict at the default point, fraction of the grid where the claim holds (and per window)."""
        if cid not in self.grid.spec.claims:
            return None
        main, at_default = _region_at_default(self.regions, self.grid, cid)
        per_window = {f"{1e3 * r.window:g} ms": r.fraction for r in self.regions if r.claim == cid and r.window}
        n = sum(len(row) for row in main.verdicts)
        return {"verdict_at_default": at_default, "fraction": main.fraction, "cells": n,
                "cells_holding": round(main.fraction * n), "fraction_per_window": per_window}


def _particle_steps(exp: Experiment) -> float:
    c = exp.config
    return float(c.trials * c.params.steps * len(c.pairs) * c.params.particles)


def reproduce(out: Path | str = "reproduction", *, trials: int = 30, seed: int = 0, quick: bool = False,
              png: bool = True, log: Callable[[str], None] | None = None, execute: Executor | None = None) -> Report:
    """Run the experiments and sweeps, check the claims and write the folder ``out``. The runs of
    the sweeps, the grid, the extra PJPF readings and the mapping experiments go through
    ``execute`` (see :func:`run_configs`); the three main experiments (all traces) run here."""
    say = log or (lambda s: None)
    t0 = time.perf_counter()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    exps: dict[str, Experiment] = {}
    for preset in (V, P, B):
        exps[preset] = run_experiment(preset, experiment_config(preset, trials, seed))
        say(f"  experiment {preset}: {trials} trials × {len(exps[preset].config.pairs)} filter/model pairs, "
            f"{exps[preset].elapsed_s:.1f} s")
    sweeps: dict[str, Sweep] = {}
    for spec in SWEEPS:
        ts = time.perf_counter()
        sweeps[spec.name] = run_sweep(spec, trials, seed, execute)
        say(f"  sweep {spec.name} ({spec.param} ∈ {', '.join(f'{v:g}' for v in spec.values)}): "
            f"{time.perf_counter() - ts:.1f} s")
    ts = time.perf_counter()
    grid = run_grid(GRID, trials, seed, quick, execute)
    say(f"  grid {GRID.name} ({len(grid.x_values)} × {len(grid.y_values)} cells, every filter): "
        f"{time.perf_counter() - ts:.1f} s")
    ts = time.perf_counter()
    gap = run_pjpf_readings(trials, seed, execute)
    say(f"  PJPF with the direct-gap distance: {time.perf_counter() - ts:.1f} s")
    maps = {e.name: e for e in run_configs([(mspec.name, map_config(mspec, trials, seed)) for mspec in MAP_SPECS],
                                           execute=execute)}
    for mspec in MAP_SPECS:
        say(f"  mapping {mspec.name} ({mspec.label}): {maps[mspec.name].elapsed_s:.1f} s")
    main_exps = {V: exps[V], P: exps[P]}
    claims = [evaluate_claim(c, main_exps, sweeps, seed=seed) for c in CLAIMS]
    by_id = {c.id: c for c in CLAIMS}
    sweep_claims: dict[str, dict[str, list[bool]]] = {}
    for spec in SWEEPS:
        sw = sweeps[spec.name]
        sweep_claims[spec.name] = {
            cid: [bool(evaluate_claim(by_id[cid], {spec.preset: run}, seed=seed, resamples=200)["holds"])
                  for run in sw.runs]
            for cid in spec.claims
        }
    ts = time.perf_counter()
    regions = evaluate_regions(grid, main_exps, seed=seed)
    say(f"  claims judged on every grid cell: {time.perf_counter() - ts:.1f} s")
    bouncing = {cid: evaluate_claim(by_id[cid], {P: exps[B], V: exps[V]}, seed=seed)["verdict"]
                for cid in PHYSICAL_CLAIMS if not any(ch.kind == "trend" for ch in by_id[cid].checks)}
    every = [*exps.values(), *(r for sw in sweeps.values() for r in sw.runs), *(r for row in grid.runs for r in row),
             *gap.values(), *maps.values()]
    engine = sum(e.result.elapsed_s for e in every)
    psteps = sum(_particle_steps(e) for e in every)
    report = Report(out, trials, seed, quick, main_exps | {B: exps[B]}, sweeps, grid, claims, sweep_claims, [], None,
                    0.0, engine, psteps,
                    regions=regions, bouncing_claims=bouncing, findings=[sir_collapse(main_exps, grid)],
                    pjpf={**pjpf_comparison(main_exps, gap, seed=seed), "experiments": gap},
                    truths={k: truth_figures(k) for k in (V, P, B)},
                    map_experiments=maps, map_claims=[evaluate_claim(c, maps, seed=seed) for c in MAP_CLAIMS],
                    map_rows=_map_rows(maps))
    for c in claims:
        c["region"] = report.region_summary(c["id"])
        c["bouncing_verdict"] = bouncing.get(c["id"])
    say("  writing figures …")
    _write_figures(report, png)
    report.wall_time_s = time.perf_counter() - t0
    _write_data(report)
    _write_markdown(report)
    _write_index(report)
    return report


_FIGS = (
    ("fig3_tracking_virtual", "Fig. 3", "Tracking, virtual experiment (zero-mean F/T noise, rigid wall)", V, None),
    ("fig4_tracking_physical_like", "Fig. 4", "Tracking, physical-like experiment (biased F/T sensor, simulated)", P, None),
    ("fig5_confidence_virtual_rigid", "Fig. 5", "Contact confidence, virtual experiment, rigid model", V, "rigid"),
    ("fig6_confidence_virtual_compliant", "Fig. 6", "Contact confidence, virtual experiment, compliant model", V,
     "compliant"),
    ("fig7_confidence_physical_like_rigid", "Fig. 7", "Contact confidence, physical-like experiment, rigid model", P,
     "rigid"),
    ("fig8_confidence_physical_like_compliant", "Fig. 8",
     "Contact confidence, physical-like experiment, compliant model", P, "compliant"),
    ("fig7b_confidence_bouncing_rigid", "Fig. 7 (bouncing truth)",
     "Contact confidence, physical-like with the bouncing truth (force ramp, no speed limit), rigid model", B, "rigid"),
    ("fig8b_confidence_bouncing_compliant", "Fig. 8 (bouncing truth)",
     "Contact confidence, physical-like with the bouncing truth (force ramp, no speed limit), compliant model", B,
     "compliant"),
)


def _map_rows(maps: Mapping[str, Experiment]) -> list[dict[str, Any]]:
    """One row per mapping experiment and filter/model: the summary and the verdict."""
    labels = {s.name: s.label for s in MAP_SPECS}
    rows = []
    for name, e in maps.items():
        for pair, d in e.per_trial.items():
            conv = d["wall_converge_time"]
            rows.append({
                "experiment": name, "label": labels[name], "pair": pair, "particles": e.config.params.particles,
                "wall_error": float(np.nanmean(d["wall_error"])), "wall_std": float(np.nanmean(d["wall_std"])),
                "wall_cover50": float(np.nanmean(d["wall_cover50"])), "wall_cover90": float(np.nanmean(d["wall_cover90"])),
                "wall_converged": float(np.nanmean(d["wall_converged"])),
                "wall_converge_time_median": float(np.nanmedian(conv)) if np.isfinite(conv).any() else None,
                "final_unique": float(np.mean(d["final_unique"])),
                "stiffness_cover90": float(np.nanmean(d["stiffness_cover90"])) if "stiffness_cover90" in d else None,
                "verdict": map_verdict(d),
            })
    return rows


def map_summary(rows: list[dict[str, Any]]) -> list[str]:
    """Sentences: which filters map well, per mapping experiment."""
    out = []
    for spec in MAP_SPECS:
        sub = [r for r in rows if r["experiment"] == spec.name]
        if not sub:
            continue
        by: dict[str, list[str]] = {}
        for r in sub:
            by.setdefault(r["verdict"], []).append(r["pair"])
        parts = [f"{v}: {', '.join(by[v])}" for v in ("maps well", "accurate, overconfident", "wrong wall") if v in by]
        out.append(f"{spec.label} — " + "; ".join(parts))
    return out


def _sweep_table(sw: Sweep) -> dict[str, dict[str, list[dict[str, float | int | None]]]]:
    table: dict[str, dict[str, list[dict[str, float | int | None]]]] = {}
    for metric, _, _ in sw.spec.metrics:
        table[metric] = {p: [summarize(r.per_trial[p][metric]) for r in sw.runs] for p in ALL_PAIRS}
    return table


def _write_figures(report: Report, png: bool) -> None:
    from . import figures as F

    figs: list[Any] = []
    paths: list[Path] = []
    for stem, paper_fig, title, exp, model in _FIGS:
        res = report.experiments[exp].result
        fig = F.tracking_figure(res, title) if model is None else F.confidence_figure(res, model, title)
        figs.append(fig)
        paths.append(report.out / f"{stem}.png")
        F.write_figure(fig, report.out / f"{stem}.html")
        report.figures.append({"file": f"{stem}.html", "png": None, "paper_figure": paper_fig, "title": title,
                               "experiment": exp, "model": model})
    for spec in SWEEPS:
        sw = report.sweeps[spec.name]
        base = experiment_config(spec.preset, 1, 0).params
        default = float(getattr(base, spec.param))
        title = f"Sweep of {spec.label}, {spec.preset} experiment"
        fig = F.sweep_figure(spec.label, spec.values, _sweep_table(sw), spec.metrics, title,
                             f"{report.trials} trials per value, seed {report.seed}; mean with 10–90 % bars; "
                             f"dotted line: the preset's default ({default:g})",
                             log_x=spec.log_x, default=default,
                             labels={m: _metric_label(m) for m, _, _ in spec.metrics})
        stem = f"sweep_{spec.name}"
        figs.append(fig)
        paths.append(report.out / f"{stem}.png")
        F.write_figure(fig, report.out / f"{stem}.html")
        report.figures.append({"file": f"{stem}.html", "png": None, "paper_figure": "sweep", "title": title,
                               "experiment": spec.preset, "model": None})
    g = report.grid
    panels = []
    sigma_o = float(g.configs[0][0].params.obs_noise)
    for f in g.spec.filters:
        pair = f"{f}/rigid"
        rmse = _grid_table(g, "rmse_pos_pre")[pair]
        acc = _grid_table(g, "acceptable")[pair]
        z_rmse = np.array([[np.nan if s["mean"] is None else float(s["mean"]) / sigma_o for s in row] for row in rmse])
        z_acc = np.array([[np.nan if s["mean"] is None else float(s["mean"]) for s in row] for row in acc])
        panels.append((f"{LABELS[f]} (rigid): pre-contact RMSE / σ_o (≤ 1: tracks)", z_rmse, ".2g", "RdYlGn_r", 0.0, 4.0))
        panels.append((f"{LABELS[f]} (rigid): fraction of trials acceptable", z_acc, ".2f", "RdYlGn", 0.0, 1.0))
    stem = f"grid_{g.spec.name}"
    fig = F.grid_figure(g.spec.x_label, g.x_values, g.spec.y_label, g.y_values, panels,
                        "NIPF and FSPF under a biased F/T sensor: input noise σ_ε against the bias (physical-like)",
                        f"{report.trials} trials per cell, seed {report.seed}; rigid model shown (compliant in "
                        "claims.md); RMSE colour scale clipped at 4 σ_o")
    figs.append(fig)
    paths.append(report.out / f"{stem}.png")
    F.write_figure(fig, report.out / f"{stem}.html")
    report.figures.append({"file": f"{stem}.html", "png": None, "paper_figure": "grid", "title": "NIPF and FSPF: "
                           "σ_ε against the F/T bias", "experiment": g.spec.preset, "model": "rigid"})
    x0, y0 = grid_default(g.spec)
    region_panels = []
    for r in report.regions:
        n = sum(len(row) for row in r.verdicts)
        k = sum(h for row in r.holds for h in row)
        win = "" if r.window is None else f", window ±{1e3 * r.window:g} ms"
        region_panels.append((f"{r.claim}{win}: holds in {k}/{n}", r.verdicts))
    stem = f"regions_{g.spec.name}"
    fig = F.region_figure(g.spec.x_label, g.x_values, g.spec.y_label, g.y_values, region_panels, (x0, y0),
                          "Where each physical-experiment claim holds: F/T error model σ_ε × F/T bias (physical-like)",
                          f"{report.trials} trials per cell, seed {report.seed}; green holds, yellow holds but a 95 % "
                          f"interval crosses a threshold, red fails; ring: the preset's default (σ_ε = {x0:g} N, "
                          f"bias = {y0:g} N)")
    figs.append(fig)
    paths.append(report.out / f"{stem}.png")
    F.write_figure(fig, report.out / f"{stem}.html")
    report.figures.append({"file": f"{stem}.html", "png": None, "paper_figure": "regions",
                           "title": "Claims as regions: σ_ε × F/T bias (and the event window)",
                           "experiment": g.spec.preset, "model": None})
    for mspec in MAP_SPECS:
        e = report.map_experiments.get(mspec.name)
        if e is None:
            continue
        for stem, fig, kind in (
            (f"fig_{mspec.name}", F.map_figure(e.result, f"Wall posterior over time: {mspec.label}"), "posterior"),
            (f"fig_{mspec.name}_error",
             F.map_error_figure(e.result, f"Map error against its interval: {mspec.label}"), "error"),
        ):
            figs.append(fig)
            paths.append(report.out / f"{stem}.png")
            F.write_figure(fig, report.out / f"{stem}.html")
            report.figures.append({"file": f"{stem}.html", "png": None, "paper_figure": "map",
                                   "title": f"{'Wall posterior' if kind == 'posterior' else 'Map error'}: "
                                            f"{mspec.label}", "experiment": mspec.name, "model": None})
    if report.map_rows:
        labels = {s.name: s.label for s in MAP_SPECS}
        rows = [(labels[r["experiment"]], r["pair"], r["wall_cover50"], r["wall_cover90"], r["wall_error"])
                for r in report.map_rows]
        fig = F.map_summary_figure(rows, "Coverage of the wall's 50 % and 90 % intervals at the end",
                                   f"{report.trials} trials per experiment, seed {report.seed}; dashed: the "
                                   "nominal 0.5 and 0.9; hover for the mean error")
        figs.append(fig)
        paths.append(report.out / "fig_map_coverage.png")
        F.write_figure(fig, report.out / "fig_map_coverage.html")
        report.figures.append({"file": "fig_map_coverage.html", "png": None, "paper_figure": "map",
                               "title": "Coverage of the wall's intervals, every mapping experiment",
                               "experiment": None, "model": None})
    if png:
        note = F.write_pngs(figs, paths)
        report.png_note = note
        if note is None:
            for entry, pth in zip(report.figures, paths, strict=True):
                if pth.exists():
                    entry["png"] = pth.name
    else:
        report.png_note = "PNGs not requested (--no-png)"


def _json_default(o: Any) -> Any:
    if isinstance(o, np.generic):
        return o.item()
    raise TypeError(type(o).__name__)


def _clean(o: Any) -> Any:
    if isinstance(o, float):
        return o if math.isfinite(o) else None
    if isinstance(o, dict):
        return {k: _clean(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_clean(v) for v in o]
    return o


def _write_json(path: Path, doc: Any) -> None:
    path.write_text(json.dumps(_clean(doc), indent=1, allow_nan=False, default=_json_default, ensure_ascii=False))


def _write_data(report: Report) -> None:
    out = report.out
    (out / "configs").mkdir(exist_ok=True)
    (out / "results").mkdir(exist_ok=True)
    cfg_doc: dict[str, Any] = {
        "csfilter_version": __version__, "command": "csfilter reproduce", "argv": sys.argv[1:],
        "trials": report.trials, "seed": report.seed, "quick": report.quick,
        "bootstrap": {"resamples": BOOTSTRAP_RESAMPLES, "interval": "percentile 95 %",
                      "seeding": "SeedSequence(seed, spawn_key=(claim number, check number))"},
        "thresholds": {k: {"value": v, "meaning": m} for k, (v, m) in THRESHOLDS.items()},
        "experiments": {}, "sweeps": {},
    }
    for name, e in report.experiments.items():
        d = e.config.to_dict()
        cfg_doc["experiments"][name] = d
        _write_json(out / "configs" / f"{_slug(name)}.json", d)
        _write_json(out / "results" / f"{_slug(name)}.json", _result_doc(e))
    for name, sw in report.sweeps.items():
        cfg_doc["sweeps"][name] = {
            "preset": sw.spec.preset, "param": sw.spec.param, "values": list(sw.spec.values),
            "configs": [c.to_dict() for c in sw.configs],
        }
        _write_json(out / "results" / f"sweep_{name}.json",
                    {"param": sw.spec.param, "values": list(sw.spec.values),
                     "runs": [_result_doc(r) for r in sw.runs]})
    g = report.grid
    cfg_doc["grid"] = {"preset": g.spec.preset, "x_param": g.spec.x_param, "x_also": list(g.spec.x_also),
                       "x_values": list(g.x_values), "y_param": g.spec.y_param, "y_values": list(g.y_values),
                       "windows": list(g.spec.windows), "configs": [[c.to_dict() for c in row] for row in g.configs]}
    _write_json(out / "results" / f"grid_{g.spec.name}.json",
                {"x_param": g.spec.x_param, "x_values": list(g.x_values), "y_param": g.spec.y_param,
                 "y_values": list(g.y_values), "runs": [[_result_doc(r) for r in row] for row in g.runs]})
    cfg_doc["pjpf_gap"] = {}
    for preset, e in report.pjpf.get("experiments", {}).items():
        d = e.config.to_dict()
        cfg_doc["pjpf_gap"][preset] = d
        _write_json(out / "configs" / f"pjpf_gap_{_slug(preset)}.json", d)
        _write_json(out / "results" / f"pjpf_gap_{_slug(preset)}.json", _result_doc(e))
    cfg_doc["map_experiments"] = {}
    for name, e in report.map_experiments.items():
        d = e.config.to_dict()
        cfg_doc["map_experiments"][name] = d
        _write_json(out / "configs" / f"{name}.json", d)
        _write_json(out / "results" / f"{name}.json", _result_doc(e))
    _write_json(out / "config.json", cfg_doc)
    claims_doc = {
        "csfilter_version": __version__, "trials": report.trials, "seed": report.seed, "quick": report.quick,
        "wall_time_s": report.wall_time_s, "engine_time_s": report.engine_time_s,
        "particle_steps": report.particle_steps,
        "fields": {
            "claims[].id": "claim id", "claims[].figure": "the paper's figure or section",
            "claims[].statement": "the paper's statement (quoted or paraphrased)",
            "claims[].reading": "how it is read as a checkable statement",
            "claims[].metrics": "metrics used: name → unit, label",
            "claims[].checks": "each exact check: description, kind, metric, a, b, experiment(s), op, threshold, "
                               "value, ci95 (bootstrap over trials), n, passed, robust",
            "claims[].values": "experiment → filter/model → metric → {mean, std, p10, p50, p90, n} over trials (SI units)",
            "claims[].holds": "every check passed", "claims[].marginal": "holds but some interval crosses its threshold",
            "claims[].verdict": "holds | holds (marginal) | does not hold",
            "claims[].region": "the claim over the grid (physical-experiment claims): verdict_at_default, fraction "
                               "of the cells where it holds, cells, cells_holding, fraction_per_window",
            "regions.claims[]": "claim, window (s; null: each cell's own event window), verdicts[y][x], fraction",
            "bouncing.verdicts": "claim id → verdict with the bouncing truth in place of the physical-like one",
            "findings[]": "measured statements that are not claims of the paper",
            "pjpf_distance": "PJPF/compliant with both readings of its distance: preset → reading → metric → summary",
            "truth": "preset → what its simulated truth does (onset s, impact speed m/s, contact fraction after the "
                     "onset, max gap after the onset m, settled and peak contact force N)",
            "event_metrics": "experiment → filter/model → event metric → summary over trials",
            "sweeps[].holds": "claim id → holds at each swept value",
        },
        "thresholds": cfg_doc["thresholds"],
        "claims": report.claims,
        "sweeps": [
            {"name": n, "preset": s.spec.preset, "param": s.spec.param, "label": s.spec.label,
             "values": list(s.spec.values), "why": s.spec.why, "holds": report.sweep_claims[n],
             "metrics": _sweep_table(s)}
            for n, s in report.sweeps.items()
        ],
        "regions": {
            "grid": {"name": g.spec.name, "preset": g.spec.preset, "x_param": g.spec.x_param,
                     "x_also": list(g.spec.x_also), "x_values": list(g.x_values), "y_param": g.spec.y_param,
                     "y_values": list(g.y_values), "default": list(grid_default(g.spec)),
                     "layout": "verdicts[y][x]", "figure": f"regions_{g.spec.name}.html"},
            "claims": [{"claim": r.claim, "window": r.window, "verdicts": r.verdicts, "fraction": r.fraction}
                       for r in report.regions],
            "summary": {cid: report.region_summary(cid) for cid in g.spec.claims},
        },
        "bouncing": {"preset": B, "verdicts": report.bouncing_claims},
        "findings": report.findings,
        "pjpf_distance": {k: v for k, v in report.pjpf.items() if k != "experiments"},
        "truth": report.truths,
        "event_metrics": {name: _event_table(e) for name, e in report.experiments.items()},
        "grid": {"name": g.spec.name, "preset": g.spec.preset, "x_param": g.spec.x_param,
                 "x_values": list(g.x_values), "y_param": g.spec.y_param, "y_values": list(g.y_values),
                 "why": g.spec.why, "layout": "metric → filter/model → [y][x] summary",
                 "metrics": {m: _grid_table(g, m) for m in ("rmse_pos_pre", "acceptable", "false_alarm", "post_confidence")}},
        "figures": report.figures, "png_note": report.png_note,
        "map_claims": report.map_claims,
        "map_summary": {"rows": report.map_rows, "sentences": map_summary(report.map_rows),
                        "prior": {"offset_m": MAP_PRIOR_OFFSET, "std_m": MAP_PRIOR_STD},
                        "experiments": {s.name: {"label": s.label, "why": s.why} for s in MAP_SPECS}},
    }
    _write_json(out / "claims.json", claims_doc)
    report.files = sorted(str(p.relative_to(out)) for p in out.rglob("*") if p.is_file())


EVENT_TABLE = ("touch_recall", "touch_precision", "touch_delay_median", "lift_events", "lift_recall",
               "lift_precision", "lift_delay_median", "false_touch_rate", "false_lift_rate", "state_accuracy",
               "post_confidence", "off_confidence", "false_alarm", "false_alarm_any")


def _event_table(e: Experiment) -> dict[str, dict[str, dict[str, float | int | None]]]:
    """filter/model → event metric → summary over trials."""
    return {pair: {m: summarize(d[m]) for m in EVENT_TABLE} for pair, d in e.per_trial.items() if pair != "kalman"}


def _slug(name: str) -> str:
    return name.replace("-", "_").replace("=", "_").replace(".", "p")


def _result_doc(e: Experiment) -> dict[str, Any]:
    doc = e.result.to_json()
    doc.pop("traces", None)
    doc["derived_per_trial"] = {p: {k: v.tolist() for k, v in d.items() if k in DERIVED} for p, d in e.per_trial.items()}
    doc["onset_row"] = e.onset_row
    return doc


def _claims_rows(report: Report) -> list[tuple[str, str, str, str, str]]:
    rows = []
    for c in report.claims:
        rows.append((c["id"], c["figure"], c["reading"], c["verdict"], "; ".join(c["failed_checks"][:3])
                     + (f"; … {len(c['failed_checks']) - 3} more" if len(c["failed_checks"]) > 3 else "")))
    return rows


def _check_line(ch: dict[str, Any]) -> str:
    v = _fmt_check(ch["value"], ch)
    ci = "–" if ch["ci95"] is None else f"[{_fmt_check(ch['ci95'][0], ch)}, {_fmt_check(ch['ci95'][1], ch)}]"
    mark = "✔" if ch["passed"] else "✘"
    rob = "" if not ch["passed"] else (" robust" if ch["robust"] else " marginal")
    return f"| {mark}{rob} | {ch['description']} | {v} | {ci} | {ch['n']} |"


def _fmt_check(x: float | None, ch: dict[str, Any]) -> str:
    if x is None:
        return "–"
    return _fmt(x, ch["metric"]) if ch["kind"] in ("mean", "diff") else f"{x:.3g}"


def _region_text(c: dict[str, Any]) -> str:
    r = c.get("region")
    if not r:
        return "–"
    text = f"{r['cells_holding']}/{r['cells']} ({100 * r['fraction']:.0f} %)"
    if r["fraction_per_window"]:
        text += "; by window: " + ", ".join(f"±{w} {100 * f:.0f} %" for w, f in r["fraction_per_window"].items())
    return text


def _truth_lines(report: Report) -> list[str]:
    lines = ["## The simulated truths", "",
             "Measured from each preset's simulated truth (the same for every trial):", "",
             "| preset | onset | impact speed | in contact after the onset | farthest off the wall after the onset "
             "| contact force (settled) | peak contact force | touch-downs / lift-offs |",
             "| --- | --- | --- | --- | --- | --- | --- | --- |"]
    for name, t in report.truths.items():
        if t["onset_s"] is None:
            lines.append(f"| {name} | no contact | – | – | – | – | – | – |")
            continue
        lines.append(f"| {name} | {t['onset_s']:.3f} s | {t['impact_speed']:.3g} m/s | "
                     f"{100 * float(t['contact_fraction_after_onset'] or 0):.0f} % | "
                     f"{1e3 * float(t['max_gap_after_onset'] or 0):.2f} mm | {t['contact_force']:.2f} N | "
                     f"{t['peak_force']:.0f} N | {t['touch_downs']:g} / {t['lift_offs']:g} |")
    lines += ["", "Preset descriptions (also in `csfilter schema`):", ""]
    from .params import PRESET_DESCRIPTIONS

    lines += [f"- `{k}`: {PRESET_DESCRIPTIONS[k]}" for k in report.truths]
    return [*lines, ""]


def _event_lines(report: Report) -> list[str]:
    lines = ["## Event metrics at the defaults", "",
             f"Every true touch-down and lift-off matched to a threshold crossing of the same direction within "
             f"±{1e3 * Params().event_window:g} ms (`event_window`); delays are signed (negative: early). Mean over "
             "trials; `–` where undefined (no such event or crossing).", ""]
    for name, e in report.experiments.items():
        cols = EVENT_TABLE
        lines += [f"### {name}", "", "| filter/model | " + " | ".join(cols) + " |", "| --- |" + " --- |" * len(cols)]
        for pair, d in _event_table(e).items():
            lines.append(f"| {pair} | " + " | ".join(_fmt(d[m]["mean"], m) for m in cols) + " |")  # type: ignore[arg-type]
        lines.append("")
    return lines


def _region_lines(report: Report) -> list[str]:
    g = report.grid
    x0, y0 = grid_default(g.spec)
    lines = [f"## Claims as regions: `regions_{g.spec.name}.html`", "", g.spec.why, "",
             f"Grid: {g.spec.x_label} ∈ {{{', '.join(f'{v:g}' for v in g.x_values)}}} (columns) × {g.spec.y_label} ∈ "
             f"{{{', '.join(f'{v:g}' for v in g.y_values)}}} (rows), {len(g.x_values) * len(g.y_values)} cells; "
             f"each cell is the whole physical-like experiment ({report.trials} trials, seed {report.seed}) judged "
             f"with the same checks as the default point (σ_ε = {x0:g} N, bias = {y0:g} N, marked *). "
             f"The event-window claims ({', '.join(g.spec.window_claims)}) are judged at windows ±"
             f"{', ±'.join(f'{1e3 * w:g}' for w in g.spec.windows)} ms as well. C14 is a trend along σ_ε, judged "
             "per row. ✔ holds, ~ holds (marginal), ✘ does not hold.", ""]
    sym = {"holds": "✔", "holds (marginal)": "~", "does not hold": "✘"}
    for r in report.regions:
        n = sum(len(row) for row in r.verdicts)
        k = sum(h for row in r.holds for h in row)
        win = "" if r.window is None else f", window ±{1e3 * r.window:g} ms"
        lines += [f"**{r.claim}{win}**: holds in {k} of {n} cells ({100 * r.fraction:.0f} %).", "",
                  "| bias \\ σ_ε | " + " | ".join(f"{v:g}" for v in g.x_values) + " |",
                  "| --- |" + " --- |" * len(g.x_values)]
        for y, row in zip(g.y_values, r.verdicts, strict=True):
            cells = [sym[v] + ("*" if (x == x0 and y == y0) else "") for x, v in zip(g.x_values, row, strict=True)]
            lines.append(f"| {y:g} | " + " | ".join(cells) + " |")
        lines.append("")
    return lines


def _finding_lines(report: Report) -> list[str]:
    lines = []
    for f in report.findings:
        lines += [f"## Measured: {f['title']} ({f['id']})", "", f["statement"], "",
                  "| case | filter/model | distinct states just before the onset: mean [min, max] | distinct lineages "
                  "then (mean) | trials whose confidence crossed θ before the onset |", "| --- | --- | --- | --- | --- |"]
        for r in f["rows"]:
            lines.append(f"| {r['case']} | {r['pair']} | {r['distinct_at_onset']['mean']:.3g} [{r['min']:g}, "
                         f"{r['max']:g}] | {r['lineages_at_onset']['mean']:.3g} | "
                         f"{100 * r['alarm_before_onset']['mean']:.0f} % |")
        lines.append("")
    return lines


def _pjpf_lines(report: Report) -> list[str]:
    pj = report.pjpf
    lines = ["## PJPF's distance: two readings, compliant model", "",
             "The paper leaves PJPF's distance to the complementarity set open. *spring* (the default) measures the "
             "gap from the penetration the spring explains, Ψ + λ/K, so a particle resting on the compliant wall is "
             "on the set; *gap* measures Ψ = x_w − x directly, so that particle is penalised for its penetration "
             "(`pjpf_distance`; the rigid model is the same under both). Same seeds and random streams: paired "
             "trial by trial. Mean [p10, p90] over trials.", ""]
    for preset, per in pj["table"].items():
        lines += [f"### {preset}", "", "| metric | spring | gap |", "| --- | --- | --- |"]
        for m in pj["metrics"]:
            cells = []
            for reading in ("spring", "gap"):
                st = per[reading][m]
                cells.append("–" if st["mean"] is None else
                             f"{_fmt(st['mean'], m)} [{_fmt(st['p10'], m)}, {_fmt(st['p90'], m)}]")
            lines.append(f"| {m} | " + " | ".join(cells) + " |")
        lines.append("")
    lines += [f"C10 (the compliant model moves NSPF's and PJPF's particles back “gently”): {pj['C10']['spring']} with "
              f"the spring reading, {pj['C10']['gap']} with the gap reading.", ""]
    return lines


def _write_markdown(report: Report) -> None:
    e0 = next(iter(report.experiments.values()))
    lines = [
        "# Reproduction of “An Evaluation of Particle Filters for Contact-SLAM Problems”, section V",
        "",
        f"`csfilter reproduce` {__version__}: {report.trials} trials per experiment, per sweep value and per grid "
        f"cell, seed {report.seed}{' (quick run)' if report.quick else ''}, {e0.config.params.particles} particles, "
        f"{e0.config.params.steps} steps of {1e3 * e0.config.params.dt:g} ms. Wall time {report.wall_time_s:.1f} s "
        f"(engine {report.engine_time_s:.1f} s, {report.particle_steps / max(report.engine_time_s, 1e-9):.3g} "
        "particle-steps/s). The configs are in `config.json` and `configs/`; every number below is "
        "reproducible from them.",
        "",
        "The *physical-like* experiment is simulated (biased F/T sensor +1 N, stiff compliant wall, friction, a "
        "velocity-limited guarded move that stays on the wall), a stand-in for the paper's WAM experiment, not "
        "recorded data. The earlier force-ramped truth, which bounces off the wall, is run as "
        "*physical-like-bouncing* for comparison.",
        "",
        "A check passes when its point estimate is on the claimed side of the threshold and is *robust* when the "
        "whole bootstrap 95 % interval over trials is. Thresholds were fixed from each claim's meaning before "
        "the results were seen (listed at the end). A physical-experiment claim is also judged on every cell of a "
        "σ_ε × F/T bias grid (and over the event window where it uses one): *region* is the share of the grid "
        "where it holds.",
        "",
        "## Summary",
        "",
        "| id | figure | checkable statement | verdict at the default | region: holds in | with the bouncing truth "
        "| failing checks |",
        "| --- | --- | --- | --- | --- | --- | --- |",
    ]
    by_id = {c["id"]: c for c in report.claims}
    for cid, fig, reading, verdict, failed in _claims_rows(report):
        c = by_id[cid]
        lines.append(f"| {cid} | {fig} | {reading} | **{verdict}** | {_region_text(c)} | "
                     f"{c.get('bouncing_verdict') or '–'} | {failed or '–'} |")
    lines.append("")
    lines += _finding_lines(report)
    lines += ["## Claims in detail", ""]
    for c in report.claims:
        lines += [f"### {c['id']} ({c['figure']}): {c['verdict']}", "", f"> {c['statement']}", "",
                  f"Read as: {c['reading']}", ""]
        if c.get("region"):
            r = c["region"]
            lines += [f"Verdict at the default point: **{r['verdict_at_default']}**. Over the σ_ε × bias grid it holds "
                      f"in {_region_text(c)} of the cells (`regions_{report.grid.spec.name}.html`)."
                      + (f" With the bouncing truth: {c['bouncing_verdict']}." if c.get("bouncing_verdict") else ""), ""]
        lines += ["| | check | value | 95 % CI | trials |", "| --- | --- | --- | --- | --- |"]
        lines += [_check_line(ch) for ch in c["checks"]]
        lines.append("")
        for exp, per in c["values"].items():
            metrics = list(c["metrics"])
            lines.append(f"Measured, {exp} (mean [p10, p90] over trials):")
            lines.append("")
            lines.append("| filter/model | " + " | ".join(metrics) + " |")
            lines.append("| --- |" + " --- |" * len(metrics))
            for pair, vals in per.items():
                cells = []
                for m in metrics:
                    st = vals.get(m)
                    if st is None or st["mean"] is None:
                        cells.append("–")
                    else:
                        cells.append(f"{_fmt(st['mean'], m)} [{_fmt(st['p10'], m)}, {_fmt(st['p90'], m)}]")
                lines.append(f"| {pair} | " + " | ".join(cells) + " |")
            lines.append("")
        for sname in c["sweeps"]:
            if sname in report.sweep_claims and c["id"] in report.sweep_claims[sname]:
                sw = report.sweeps[sname]
                held = report.sweep_claims[sname][c["id"]]
                lines.append(f"Dependence on {sw.spec.label} (sweep `{sname}`): "
                             + ", ".join(f"{v:g}: {'holds' if h else 'fails'}" for v, h in zip(sw.spec.values, held, strict=True))
                             + f" — see `sweep_{sname}.html`.")
                lines.append("")
    lines += _region_lines(report)
    lines += _truth_lines(report)
    lines += _event_lines(report)
    lines += _pjpf_lines(report)
    lines += ["## Sweeps", ""]
    for name, sw in report.sweeps.items():
        lines += [f"### {sw.spec.label} ({sw.spec.preset}), `sweep_{name}.html`", "", sw.spec.why, ""]
        head = "| claim | " + " | ".join(f"{v:g}" for v in sw.spec.values) + " |"
        lines += [head, "| --- |" + " --- |" * len(sw.spec.values)]
        for cid, held in report.sweep_claims[name].items():
            lines.append(f"| {cid} | " + " | ".join("holds" if h else "fails" for h in held) + " |")
        lines.append("")
        table = _sweep_table(sw)
        for metric, _, _ in sw.spec.metrics[:2]:
            lines += [f"Mean {metric} ({_metric_label(metric)}):", "", head.replace("claim", "filter/model"),
                      "| --- |" + " --- |" * len(sw.spec.values)]
            for pair, per_value in table[metric].items():
                lines.append(f"| {pair} | " + " | ".join(_fmt(st["mean"], metric) for st in per_value) + " |")  # type: ignore[arg-type]
            lines.append("")
    g = report.grid
    lines += [f"## Grid metrics: {g.spec.x_label} × {g.spec.y_label} ({g.spec.preset}), `grid_{g.spec.name}.html`",
              ""]
    for metric in ("rmse_pos_pre", "acceptable"):
        for pair, grid_cells in _grid_table(g, metric).items():
            lines += [f"Mean {metric} of {pair} (rows: {g.spec.y_label}; columns: {g.spec.x_label}):", "",
                      "| bias \\ σ_ε | " + " | ".join(f"{v:g}" for v in g.x_values) + " |",
                      "| --- |" + " --- |" * len(g.x_values)]
            for y, grid_row in zip(g.y_values, grid_cells, strict=True):
                lines.append(f"| {y:g} | " + " | ".join(_fmt(cell["mean"], metric) for cell in grid_row) + " |")  # type: ignore[arg-type]
            lines.append("")
    lines += _map_markdown(report)
    lines += ["## Thresholds (fixed before the results)", "", "| name | value | meaning |", "| --- | --- | --- |"]
    lines += [f"| {k} | {v:g} | {m} |" for k, (v, m) in THRESHOLDS.items()]
    lines += ["", "## Derived metrics", ""]
    lines += [f"- `{k}`: {lab}" for k, (_, lab) in DERIVED.items()]
    lines += ["", f"PNG: {report.png_note or 'written next to each HTML figure'}", ""]
    (report.out / "claims.md").write_text("\n".join(lines))


def _map_markdown(report: Report) -> list[str]:
    if not report.map_rows:
        return []
    lines = ["## Mapping: the wall estimated (not in the paper)", "",
             f"Every filter estimates the wall from a prior {1e3 * MAP_PRIOR_OFFSET:g} mm too far "
             f"(± {1e3 * MAP_PRIOR_STD:g} mm). Verdict: *maps well* = mean error ≤ {1e3 * _thr('map_error'):g} mm "
             f"and the 90 % interval holds the truth at the end in ≥ {_thr('map_coverage'):g} of the trials; "
             "*accurate, overconfident* = the error but not the coverage; *wrong wall* otherwise. The thresholds "
             "follow from their meaning; which filters the claims below name was written after exploratory runs of "
             "this engine (they record what it does), unlike the paper's claims above.", ""]
    lines += [f"- {sentence}" for sentence in map_summary(report.map_rows)]
    lines += ["", "| experiment | filter/model | N | mean error | mean std | 50 % coverage | 90 % coverage | "
              "converged (median time) | distinct lineages | verdict |", "| --- |" + " --- |" * 9]
    for r in report.map_rows:
        conv = r["wall_converge_time_median"]
        lines.append(f"| {r['experiment']} | {r['pair']} | {r['particles']} | {_fmt(r['wall_error'], 'wall_error')} | "
                     f"{_fmt(r['wall_std'], 'wall_std')} | {r['wall_cover50']:.2f} | {r['wall_cover90']:.2f} | "
                     f"{r['wall_converged']:.2f} ({_fmt(conv, 'wall_converge_time')}) | {r['final_unique']:.1f} | "
                     f"{r['verdict']} |")
    lines += ["", "### Mapping claims", ""]
    for c in report.map_claims:
        lines += [f"#### {c['id']}: {c['verdict']}", "", f"> {c['statement']}", "", f"Read as: {c['reading']}", "",
                  "| | check | value | 95 % CI | trials |", "| --- | --- | --- | --- | --- |"]
        lines += [_check_line(ch) for ch in c["checks"]]
        lines.append("")
    for spec in MAP_SPECS:
        lines += [f"- `{spec.name}`: {spec.label}. {spec.why} Figures: `fig_{spec.name}.html`, "
                  f"`fig_{spec.name}_error.html`."]
    lines.append("")
    return lines


_CSS = """
body{font-family:Helvetica,Arial,sans-serif;margin:24px auto;max-width:1200px;color:#222;line-height:1.4;padding:0 16px}
h1{font-size:1.6em}h2{margin-top:1.6em;border-bottom:1px solid #ddd}
table{border-collapse:collapse;width:100%;font-size:0.92em;margin:8px 0 16px}
th,td{border:1px solid #ddd;padding:6px 8px;text-align:left;vertical-align:top}th{background:#f4f4f4}
.holds{background:#e5f5e0;font-weight:bold}.marginal{background:#fff7d6;font-weight:bold}
.fails{background:#fde0dd;font-weight:bold}
.grid{display:grid;grid-template-columns:repeat(auto-fill,minmax(340px,1fr));gap:16px}
.card{border:1px solid #ddd;border-radius:6px;padding:10px;background:#fafafa}.card img{width:100%;border:1px solid #eee}
.key span{display:inline-block;margin-right:14px}.sw{display:inline-block;width:26px;height:4px;vertical-align:middle;
margin-right:4px}code{background:#f2f2f2;padding:1px 4px;border-radius:3px}.small{font-size:0.88em;color:#555}
"""


def _verdict_class(v: str) -> str:
    return "holds" if v == "holds" else ("marginal" if v.startswith("holds") else "fails")


def _write_index(report: Report) -> None:
    e = html.escape
    e0 = next(iter(report.experiments.values()))
    key = "".join(f'<span><i class="sw" style="background:{COLORS[f]}"></i>{LABELS[f]}</span>' for f in (*FILTER_NAMES, "kalman"))
    key += (f'<span><i class="sw" style="background:{COLORS["onset"]}"></i>true contact onset</span>'
            "<span>solid: rigid model · dashed: compliant · dotted: single run (trial 0)</span>")
    rows = []
    for c in report.claims:
        failed = "<br>".join(e(f) for f in c["failed_checks"][:4])
        if len(c["failed_checks"]) > 4:
            failed += f"<br>… {len(c['failed_checks']) - 4} more"
        bounce = c.get("bouncing_verdict")
        bounce_td = (f'<td class="{_verdict_class(bounce)}">{e(bounce)}</td>' if bounce else "<td>–</td>")
        rows.append(f'<tr><td>{e(c["id"])}</td><td>{e(c["figure"])}</td><td>{e(c["statement"])}</td>'
                    f'<td>{e(c["reading"])}</td><td class="{_verdict_class(c["verdict"])}">{e(c["verdict"])}</td>'
                    f'<td>{e(_region_text(c))}</td>{bounce_td}<td class="small">{failed or "–"}</td></tr>')
    cards = []
    for f in report.figures:
        img = (f'<a href="{e(f["file"])}"><img src="{e(f["png"])}" alt="{e(f["title"])}"></a>' if f["png"] else "")
        cards.append(f'<div class="card"><b>{e(f["paper_figure"])}</b>: <a href="{e(f["file"])}">{e(f["title"])}</a>'
                     f"{img}</div>")
    sweeps = []
    for name, sw in report.sweeps.items():
        head = "".join(f"<th>{v:g}</th>" for v in sw.spec.values)
        body = "".join(
            f"<tr><td>{e(cid)}</td>" + "".join(f'<td class="{"holds" if h else "fails"}">{"holds" if h else "fails"}</td>'
                                                for h in held) + "</tr>"
            for cid, held in report.sweep_claims[name].items())
        sweeps.append(f'<h3><a href="sweep_{e(name)}.html">{e(sw.spec.label)}</a> ({e(sw.spec.preset)})</h3>'
                      f'<p class="small">{e(sw.spec.why)}</p><table><tr><th>claim</th>{head}</tr>{body}</table>')
    p = e0.config.params
    page = f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>csfilter: reproduction of the paper's section V</title>
<meta name="viewport" content="width=device-width, initial-scale=1"><style>{_CSS}</style></head><body>
<h1>Reproduction: An Evaluation of Particle Filters for Contact-SLAM Problems</h1>
<p>{report.trials} trials per experiment{' (quick run)' if report.quick else ''}, seed {report.seed},
{p.particles} particles, {p.steps} steps of {1e3 * p.dt:g} ms; wall time {report.wall_time_s:.1f} s
(engine {report.engine_time_s:.1f} s). csfilter {e(__version__)}.
The <i>physical-like</i> experiment is simulated (biased F/T sensor, stiff compliant wall, friction, a
velocity-limited guarded move), not recorded data. Configs: <a href="config.json">config.json</a>, <code>configs/</code> (each runnable with
<code>csfilter run configs/NAME.json --traces none</code>: the same per-trial metrics, bit for bit); claims: <a href="claims.md">claims.md</a>,
<a href="claims.json">claims.json</a>.</p>
<p class="key">{key}</p>
<h2>Claims</h2>
<p class="small">A check passes when the mean over trials is on the claimed side of its threshold (fixed before the
results were seen); “marginal” when its bootstrap 95 % interval crosses the threshold. Details and per-filter values
in <a href="claims.md">claims.md</a>.</p>
<table><tr><th>id</th><th>figure</th><th>the paper says</th><th>checked as</th><th>verdict at the default</th>
<th>region: holds in (<a href="regions_{e(report.grid.spec.name)}.html">map</a>)</th><th>with the bouncing truth</th>
<th>failing checks</th></tr>
{''.join(rows)}</table>
{''.join(f'<h3>{e(f["id"])}: {e(f["title"])}</h3><p>{e(f["statement"])}</p>' for f in report.findings)}
{_map_index(report)}
<h2>Figures</h2><div class="grid">{''.join(cards)}</div>
<p class="small">PNG: {e(report.png_note or 'rendered with kaleido')}</p>
<h2>Parameter sweeps</h2>{''.join(sweeps)}
</body></html>
"""
    (report.out / "index.html").write_text(page)


def _map_index(report: Report) -> str:
    if not report.map_rows:
        return ""
    e = html.escape
    claims = "".join(
        f'<tr><td>{e(c["id"])}</td><td>{e(c["statement"])}</td><td>{e(c["reading"])}</td>'
        f'<td class="{_verdict_class(c["verdict"])}">{e(c["verdict"])}</td>'
        f'<td class="small">{"<br>".join(e(f) for f in c["failed_checks"][:4]) or "–"}</td></tr>'
        for c in report.map_claims)
    rows = "".join(
        f"<tr><td>{e(r['experiment'])}</td><td>{e(r['pair'])}</td><td>{r['particles']}</td>"
        f"<td>{e(_fmt(r['wall_error'], 'wall_error'))}</td><td>{r['wall_cover50']:.2f}</td>"
        f"<td>{r['wall_cover90']:.2f}</td><td>{r['wall_converged']:.2f}</td>"
        f'<td class="{"holds" if r["verdict"] == "maps well" else ("marginal" if r["verdict"].startswith("accurate") else "fails")}">'
        f"{e(r['verdict'])}</td></tr>"
        for r in report.map_rows)
    sentences = "".join(f"<li>{e(x)}</li>" for x in map_summary(report.map_rows))
    return (f"<h2>Mapping: the wall estimated (not in the paper)</h2><p class=\"small\">Prior "
            f"{1e3 * MAP_PRIOR_OFFSET:g} mm too far, ± {1e3 * MAP_PRIOR_STD:g} mm. Figures: "
            "<code>fig_map_*.html</code>; details in <a href=\"claims.md\">claims.md</a>.</p><ul>" + sentences
            + "</ul><table><tr><th>id</th><th>finding</th><th>checked as</th><th>verdict</th><th>failing checks</th>"
            f"</tr>{claims}</table><table><tr><th>experiment</th><th>filter/model</th><th>N</th><th>mean error</th>"
            "<th>50 % coverage</th><th>90 % coverage</th><th>converged</th><th>verdict</th></tr>" + rows + "</table>")


# --------------------------------------------------------------------------- CLI
def add_parser(sub: Any) -> None:
    """Register ``csfilter reproduce`` on an argparse subparsers object."""
    p = sub.add_parser(
        "reproduce",
        help="regenerate the paper's figures 3-8 and check its claims",
        description="Run the paper's virtual and physical-like experiments (simulated) with every filter and both "
        "contact models over many trials, plus parameter sweeps; write Figs. 3-8 (HTML, offline; PNG when "
        "possible), claims.md/claims.json, config.json and index.html into --out.",
    )
    p.add_argument("--out", "-o", type=Path, default=Path("reproduction"), help="output folder (default: ./reproduction)")
    p.add_argument("--trials", type=int, default=None, help="trials per experiment and sweep value (default: 30; 6 with --quick)")
    p.add_argument("--seed", type=int, default=0, help="random seed (default: 0)")
    p.add_argument("--quick", action="store_true", help="a small run (6 trials) that takes well under a minute")
    p.add_argument("--no-png", action="store_true", help="skip the PNG renderings")
    p.add_argument("--quiet", "-q", action="store_true", help="print only the summary")
    p.add_argument("--scheduler", metavar="ADDRESS", help="run the runs of the sweeps, the grid and the mapping "
                   "experiments (each a cell) on this Dask cluster (tcp://HOST:8786; default: $CSFILTER_SCHEDULER if set, else in this process); the "
                   "results are the same")
    p.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    """``csfilter reproduce``: returns 0 (claims that do not hold are results, not errors)."""
    trials = args.trials if args.trials is not None else (6 if args.quick else 30)
    if trials < 2:
        print("csfilter reproduce: --trials must be at least 2 (spreads need trials)", file=sys.stderr)
        return 2
    def say(s: str) -> None:
        if not args.quiet:
            print(s, flush=True)

    say(f"csfilter reproduce: {trials} trials, seed {args.seed}, into {args.out}/")
    address = getattr(args, "scheduler", None) or os.environ.get("CSFILTER_SCHEDULER")
    cluster = None
    execute: Executor | None = None
    if address:  # the sweeps', grid's and mapping experiments' runs as tasks on a Dask cluster (the job system)
        from app.jobs.cluster import ClusterError, start
        from app.jobs.sweeps import dask_executor

        try:
            cluster = start(address, workers=0)
        except ClusterError as e:
            print(f"csfilter reproduce: {e}", file=sys.stderr)
            return 2
        execute = dask_executor(cluster.client)
        say(f"  sweeps, grid and mapping experiments on the Dask cluster at {cluster.scheduler_address}")
    try:
        report = reproduce(args.out, trials=trials, seed=args.seed, quick=bool(args.quick), png=not args.no_png,
                           log=say, execute=execute)
    finally:
        if cluster is not None:
            cluster.close()
    width = max(len(c["id"]) for c in report.claims)
    for c in report.claims:
        print(f"  {c['id']:<{width}}  {c['figure']:<10} {c['verdict']:<17} {c['reading'][:90]}")
    n_hold = sum(c["holds"] for c in report.claims)
    print(f"{n_hold} of {len(report.claims)} claims hold. {report.png_note or 'PNGs written.'}")
    print("Mapping (the wall estimated; not in the paper):")
    for c in report.map_claims:
        print(f"  {c['id']:<{width}}  {'map':<10} {c['verdict']:<17} {c['reading'][:90]}")
    for sentence in map_summary(report.map_rows):
        print(f"  - {sentence}")
    print(f"wall time {report.wall_time_s:.1f} s (engine {report.engine_time_s:.1f} s, "
          f"{report.particle_steps / max(report.engine_time_s, 1e-9):.3g} particle-steps/s). "
          f"Open {report.out / 'index.html'}")
    return 0
