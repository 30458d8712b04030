"""What the reproduction runs: the paper's experiments, the sweeps, the grid and the mapping runs.

- :func:`run_experiment`: one preset with every filter, both contact models and the Kalman
  baseline over many trials (the virtual and physical-like experiments, and the earlier bouncing
  physical-like truth for comparison), with the reproduction's derived per-trial metrics
  (:func:`derive_window`, the events' acceptability, SIR's distinct particles at the onset);
- :data:`SWEEPS`: one-parameter sweeps (σ_ε, F/T bias, stiffness K, the true wall's damping
  ratio, the approach speed) where a claim's outcome depends on a parameter;
- :data:`GRID`: a σ_ε × F/T bias grid on which every physical-experiment claim is judged cell by
  cell;
- :data:`MAP_SPECS`: beyond the paper, the wall estimated as its C-SLAM framing asks, from a
  prior guessed 3 mm too far (± 5 mm): a correct model, the naive augmented filter, a biased
  sensor, a compliant wall with the filters' K wrong or K and C estimated, and the whole
  physical-like world.

Every run of the sweeps, the grid and the mapping experiments goes through :func:`run_configs`,
one cell of a sweep each (in this process, or as tasks on a cluster through ``execute``), with
the metrics bit-identical to ``csfilter run`` of the same config. It is one file of some 600
lines: the declarations of what runs (most of it data: the sweeps, the grid, the mapping
experiments) beside the few functions that run them, which read them.

One job: this file declares what the reproduction runs (the experiments, sweeps, grid and mapping
runs) and runs it; it is long because each experiment states its own settings.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from .._types import F64
from ..params import MODEL_NAMES, PRESETS, Params, RunConfig
from ..runner import RunResult, Stepper
from ..scenario import simulate
from ..sweep import Executor
from ..variants import PAPER_FILTERS
from .claims import P, V, _thr

__all__ = [
    "FT_ERROR_ALSO",
    "GRID",
    "MAP_PRIOR_OFFSET",
    "MAP_PRIOR_STD",
    "MAP_SPECS",
    "SIGMA_LABEL",
    "SWEEPS",
    "YARDSTICK_PRESETS",
    "Experiment",
    "Grid",
    "GridSpec",
    "MapSpec",
    "Sweep",
    "SweepSpec",
    "at_window",
    "derive_window",
    "experiment_config",
    "map_config",
    "run_configs",
    "run_experiment",
    "run_grid",
    "run_pjpf_readings",
    "run_sweep",
    "truth_figures",
]


# The scenarios of the comparison of the filters with the baselines, in order: the closed-form
# presets and the MuJoCo worlds; a preset is compared only where it is registered in PRESETS.
YARDSTICK_PRESETS: tuple[str, ...] = ("virtual", "physical-like", "mujoco-palm", "mujoco-foot", "mujoco-soft-wall")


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


def experiment_config(
    preset: str, trials: int, seed: int, params: Mapping[str, Any] | None = None, traces: str = "all"
) -> RunConfig:
    """The run config of one experiment: every filter, both models, the Kalman baseline."""
    return RunConfig.from_dict(
        {
            "preset": preset,
            "params": dict(params or {}),
            "trials": trials,
            "seed": seed,
            "traces": traces,
            "filters": list(PAPER_FILTERS),
            "models": list(MODEL_NAMES),
            "kalman": True,
        }
    )


def run_experiment(name: str, config: RunConfig, *, count_distinct: bool = True) -> Experiment:
    """Run ``config`` in this process and derive the reproduction's extra per-trial metrics.

    The run itself is exactly ``csfilter run`` of ``config`` (same blocks, bit-identical
    metrics). With ``count_distinct`` SIR's particle diversity just before the true onset is
    counted too (:func:`csfilter.sweep.distinct_at_onset`).
    """
    from ..sweep import distinct_at_onset

    t0 = time.perf_counter()
    stepper = Stepper(config)
    onset = simulate(config.params, 1, config.seed).onset_row
    diversity = distinct_at_onset(config) if count_distinct else {}
    result = stepper.run()
    return _experiment(name, config, result, onset, diversity, time.perf_counter() - t0)


def _experiment(
    name: str,
    config: RunConfig,
    result: RunResult,
    onset: int | None,
    diversity: Mapping[str, Mapping[str, F64]],
    elapsed: float,
) -> Experiment:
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
            d["wall_converged"] = np.where(
                np.isnan(d["wall_error"]), np.nan, np.isfinite(d["wall_converge_time"]).astype(np.float64)
            )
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


def run_configs(
    named: Sequence[tuple[str, RunConfig]], *, count_distinct: bool = False, execute: Executor | None = None
) -> list[Experiment]:
    """Run every ``(name, config)`` and return its :class:`Experiment`, in order.

    The one place where the reproduction's sweeps, grid, extra readings and mapping experiments
    run their configs: each config is independent and seeded by itself, so each is a cell of a
    sweep, run through :func:`csfilter.sweep.run_cells` and ``execute`` (default: in turn, in this
    process; the CLI's ``--scheduler`` gives one that runs every cell as a task on a Dask cluster).
    A config's traces come back with it (the engine's arrays, as a cell that keeps its traces).
    Either way the metrics and traces are those of :func:`run_experiment` of each config, bit for bit.
    """
    from ..sweep import cells_from_configs, result_from_record, run_cells

    configs = [cfg for _, cfg in named]
    traced = any(cfg.traces != "none" for cfg in configs)  # the mapping experiments' figures draw their traces
    outcome = run_cells(cells_from_configs(configs, count_distinct=count_distinct, keep_traces=traced), execute=execute)
    if outcome.errors:
        i, err = next(iter(outcome.errors.items()))
        raise RuntimeError(f"{len(outcome.errors)} of the runs failed; {named[i][0]}: {err}")
    out = []
    for (name, cfg), rec in zip(named, outcome.records, strict=True):
        assert rec is not None
        onset = simulate(cfg.params, 1, cfg.seed).onset_row
        diversity = {
            pair: {k: np.asarray(v, np.float64) for k, v in d.items()}
            for pair, d in rec.get("distinct_at_onset", {}).items()
        }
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


_CONTACT_PANELS = (
    ("post_confidence", 1.0, "mean confidence while in contact"),
    ("acceptable", 1.0, "fraction of trials acceptable"),
    ("false_alarm", 1.0, "fraction of trials with early alarm"),
    ("brier", 1.0, "Brier score (0 = perfect)"),
)
# σ_ε, the paper's one F/T error model of the filters, is three parameters of the engine: NIPF's
# input noise, FSPF's F/T likelihood width and FSPF's prior force spread; sweeping σ_ε sets all three
FT_ERROR_ALSO = ("ft_likelihood_width", "init_force_spread")


def _ft_error_for(sigma: float, base: Mapping[str, Any]) -> dict[str, Any]:
    return dict.fromkeys(FT_ERROR_ALSO, sigma)


SIGMA_LABEL = "filters' F/T error σ_ε (N)"
SWEEPS: tuple[SweepSpec, ...] = (
    SweepSpec(
        "input_noise",
        P,
        "input_noise",
        SIGMA_LABEL,
        (0.25, 0.5, 1.0, 2.0, 4.0),
        ("C03", "C11", "C12", "C15"),
        (
            ("rmse_pos_pre", 1e3, "pre-contact RMSE (mm)"),
            ("acceptable", 1.0, "fraction of trials acceptable"),
            ("false_alarm", 1.0, "fraction of trials with early alarm"),
            ("rmse_obs", 1e3, "RMS distance to observations (mm)"),
        ),
        "NIPF and FSPF can absorb a biased F/T reading only if their F/T error model σ_ε is wide enough; the "
        "physical-like preset's bias is 1 N. σ_ε sets NIPF's input noise and FSPF's F/T likelihood width and prior "
        "force spread together.",
        extra=_ft_error_for,
    ),
    SweepSpec(
        "ft_bias",
        P,
        "ft_bias",
        "F/T sensor bias (N)",
        (0.0, 0.5, 1.0, 2.0),
        ("C02", "C03", "C05", "C11", "C15"),
        (
            ("rmse_pos_pre", 1e3, "pre-contact RMSE (mm)"),
            ("acceptable", 1.0, "fraction of trials acceptable"),
            ("false_alarm", 1.0, "fraction of trials with early alarm"),
            ("post_confidence", 1.0, "mean confidence while in contact"),
        ),
        "The physical experiment's failure mode is the non-zero-mean F/T error; σ_ε stays at its default 0.5 N.",
        log_x=False,
    ),
    SweepSpec(
        "stiffness_virtual",
        V,
        "stiffness",
        "filters' contact stiffness K (N/m)",
        (1e3, 3e3, 1e4, 3e4, 1e5),
        ("C09", "C10"),
        _CONTACT_PANELS,
        "The compliant model's behaviour after contact depends on K (damping C scaled to keep ratio 0.7).",
        extra=_damping_for,
    ),
    SweepSpec(
        "stiffness_physical",
        P,
        "stiffness",
        "filters' contact stiffness K (N/m)",
        (1e3, 3e3, 1e4, 3e4, 1e5),
        ("C11", "C12"),
        _CONTACT_PANELS,
        "Compliant vs rigid under the biased sensor may depend on K (damping C scaled to keep ratio 0.7).",
        extra=_damping_for,
    ),
    SweepSpec(
        "truth_damping",
        P,
        "truth_damping_ratio",
        "true wall's damping ratio ζ",
        (0.1, 0.2, 0.4, 0.7, 1.0, 2.0),
        ("C11", "C12", "C13", "C15"),
        _CONTACT_PANELS,
        "A less damped true wall makes the palm bounce off it after the impact (at the default 0.05 m/s guarded "
        "approach from ζ ≈ 0.4 down); C11–C13 are about the confidence after contact.",
    ),
    SweepSpec(
        "approach_speed",
        P,
        "approach_speed",
        "guarded approach speed (m/s)",
        (0.02, 0.05, 0.1, 0.2, 0.4),
        ("C05", "C11", "C12", "C13", "C15"),
        _CONTACT_PANELS,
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
    configs = [
        experiment_config(spec.preset, trials, seed, spec.params_at(v, base), traces="none") for v in spec.values
    ]
    runs = run_configs([(f"{spec.name}={v:g}", c) for v, c in zip(spec.values, configs, strict=True)], execute=execute)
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
    "noise_vs_bias",
    P,
    "input_noise",
    SIGMA_LABEL,
    (0.125, 0.25, 0.5, 1.0, 2.0, 4.0, 8.0),
    "ft_bias",
    "F/T sensor bias (N)",
    (0.0, 0.25, 0.5, 1.0, 1.5, 2.0),
    ("nipf", "fspf"),
    "Every physical-experiment claim judged over the filters' F/T error model σ_ε (NIPF's input noise, FSPF's "
    "F/T likelihood width and FSPF's prior force spread, all set to σ_ε) and the true F/T bias "
    "(whether NIPF and FSPF track and predict contact depends on σ_ε relative to the bias), and over the "
    "event tolerance window where a claim uses it.",
    x_also=FT_ERROR_ALSO,
    quick_x_values=(0.25, 0.5, 1.0, 2.0, 4.0),
    quick_y_values=(0.0, 1.0, 2.0),
    claims=("C02", "C03", "C04", "C05", "C11", "C12", "C13", "C14", "C15"),
    windows=(0.004, 0.010, 0.020, 0.040),
    window_claims=("C05", "C11"),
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
    configs = [
        [experiment_config(spec.preset, trials, seed, spec.params_at(x, y), traces="none") for x in xs] for y in ys
    ]
    flat = run_configs(
        [(f"{spec.name}[{x:g},{y:g}]", configs[j][i]) for j, y in enumerate(ys) for i, x in enumerate(xs)],
        count_distinct=True,
        execute=execute,
    )
    runs = [flat[j * len(xs) : (j + 1) * len(xs)] for j in range(len(ys))]
    return Grid(spec, xs, ys, configs, runs)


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
_COMPLIANT_WALL = {
    "truth_model": "compliant",
    "truth_stiffness": Params().truth_stiffness,
    "truth_damping_ratio": Params().truth_damping_ratio,
}
_KC = {
    "stiffness_prior": "uniform",
    "stiffness_prior_lo": 1e4,
    "stiffness_prior_hi": 3e5,
    "damping_prior": "uniform",
    "damping_prior_lo": 0.0,
    "damping_prior_hi": 1000.0,
}
MAP_SPECS: tuple[MapSpec, ...] = (
    MapSpec(
        "map_virtual",
        "correct model: rigid wall, zero-mean F/T noise",
        V,
        {},
        MODEL_NAMES,
        "The rigid filters' model is the world's: the map should be accurate and its intervals honest.",
    ),
    MapSpec(
        "map_naive",
        "naive augmented filter (walls only copied)",
        V,
        {"map_method": "naive"},
        MODEL_NAMES,
        "The same world without any move of the walls after resampling: the degeneracy the remedy prevents.",
    ),
    MapSpec(
        "map_bias",
        "biased F/T sensor (+1 N), rigid wall",
        V,
        {"ft_bias": 1.0},
        MODEL_NAMES,
        "The physical experiment's failure mode alone: filters that cannot absorb the bias drift before contact.",
    ),
    MapSpec(
        "map_compliance",
        "compliant wall (K = 1e5 N/m), the filters' K = 1e4 N/m known",
        V,
        _COMPLIANT_WALL,
        MODEL_NAMES,
        "Compliance alone, with the compliant filters' stiffness ten times too soft.",
    ),
    MapSpec(
        "map_compliance_kc",
        "compliant wall, K and C estimated (uniform priors)",
        V,
        {**_COMPLIANT_WALL, **_KC},
        ("compliant",),
        "The compliant filters estimate K ∈ [1e4, 3e5] N/m and C ∈ [0, 1000] N·s/m with the wall.",
    ),
    MapSpec(
        "map_compliance_kc_1000",
        "compliant wall, K and C estimated, 1000 particles",
        V,
        {**_COMPLIANT_WALL, **_KC, "particles": 1000},
        ("compliant",),
        "As above with 1000 particles: whether the intervals' calibration is a matter of particle count.",
    ),
    MapSpec(
        "map_physical",
        "physical-like world: F/T bias, stiff compliant wall, friction, guarded approach",
        P,
        {},
        MODEL_NAMES,
        "Every mismatch of the physical-like preset at once (+1 N F/T bias, K = 1e5 N/m against "
        "the filters' 1e4, 0.2 N friction, a 0.05 m/s guarded approach from 20 mm): measured and reported "
        "per filter, with no claim written for it.",
    ),
)


def map_config(spec: MapSpec, trials: int, seed: int) -> RunConfig:
    """The run config of one mapping experiment: every filter, the wall estimated, no Kalman."""
    wall = float(spec.params.get("wall", Params.from_dict(PRESETS[spec.preset]).wall))
    params = {"wall_prior_mean": wall + MAP_PRIOR_OFFSET, "wall_prior_std": MAP_PRIOR_STD, **spec.params}
    return RunConfig.from_dict(
        {
            "preset": spec.preset,
            "params": params,
            "trials": trials,
            "seed": seed,
            "traces": "summary",
            "filters": list(PAPER_FILTERS),
            "models": list(spec.models),
            "kalman": False,
            "wall": "estimated",
        }
    )


def at_window(e: Experiment, window: float) -> Experiment:
    """``e`` with its window-dependent metrics (:func:`derive_window`) at another event window."""
    dt = e.config.params.dt
    per = {
        pair: ({**d, **derive_window(d, window, dt, e.onset_row is not None)} if pair != "kalman" else d)
        for pair, d in e.per_trial.items()
    }
    return Experiment(f"{e.name}@{1e3 * window:g}ms", e.config, e.result, per, e.onset_row, e.elapsed_s)


def run_pjpf_readings(trials: int, seed: int, execute: Executor | None = None) -> dict[str, Experiment]:
    """PJPF on the compliant model with the direct-gap reading, per preset (same seeds and
    random streams as the main experiments, so the two readings are paired trial by trial);
    each preset a cell of a sweep (see :func:`run_configs`)."""
    named = [
        (
            f"pjpf_gap_{preset}",
            RunConfig.from_dict(
                {
                    "preset": preset,
                    "params": {"pjpf_distance": "gap"},
                    "trials": trials,
                    "seed": seed,
                    "traces": "none",
                    "filters": ["pjpf"],
                    "models": ["compliant"],
                    "kalman": False,
                }
            ),
        )
        for preset in (V, P)
    ]
    return dict(zip((V, P), run_configs(named, execute=execute), strict=True))


def truth_figures(preset: str) -> dict[str, float | None]:
    """What a preset's truth does: onset, impact speed, contact after the onset, contact force."""
    p = experiment_config(preset, 1, 0).params
    tr = simulate(p, 1, 0)
    assert tr.true_v is not None and tr.true_x is not None and tr.contact_force is not None
    assert tr.true_contact is not None
    on = tr.onset_row
    if on is None:
        return {
            "onset_s": None,
            "impact_speed": None,
            "contact_fraction_after_onset": None,
            "max_gap_after_onset": None,
            "contact_force": None,
            "peak_force": None,
        }
    after = tr.true_contact[on:]
    return {
        "onset_s": on * p.dt,
        "impact_speed": float(tr.true_v[on - 1]),
        "contact_fraction_after_onset": float(after.mean()),
        "max_gap_after_onset": float(max(0.0, (p.wall - tr.true_x[on:]).max())),
        "contact_force": float(tr.contact_force[-20:].mean()),
        "peak_force": float(tr.contact_force.max()),
        "touch_downs": float(np.sum(after[1:] & ~after[:-1]) + 1),
        "lift_offs": float(np.sum(~after[1:] & after[:-1])),
    }
