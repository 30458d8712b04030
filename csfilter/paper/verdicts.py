"""Judging the claims: bootstrap intervals, verdicts, verdicts over the grid, measured findings.

Each check compares a statistic over trials (a mean, a paired difference or a ratio of means, all
trials seeing the same sensor data across filters; or a Spearman trend along a sweep) with its
threshold. A check *passes* when the point estimate is on the claimed side; it is *robust* when
the whole bootstrap 95 % interval is. A claim holds when every check passes, and is marked
marginal when some passing check is not robust. The bootstrap of check j of a claim draws from
its own stream, keyed by the claim's kind and number (:func:`csfilter._streams.claim_key`), so a
verdict depends on the seed only and no two claims share draws.

:func:`evaluate_regions` judges each physical-experiment claim on every cell of the grid exactly
as at the default point; :func:`sir_collapse` and :func:`pjpf_comparison` are measured findings
that are not claims of the paper.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .._streams import claim_rng
from .._types import F64
from ..metrics import MAP_METRICS, METRICS, summarize
from ..params import Params
from . import claims as sheet
from .claims import _SIR, BOOTSTRAP_RESAMPLES, DERIVED, Check, Claim, P, V, _fmt, _metric_label, _thr
from .experiments import Experiment, Grid, GridSpec, Sweep, SweepSpec, at_window, experiment_config

__all__ = [
    "PJPF_METRICS",
    "Region",
    "evaluate_claim",
    "evaluate_regions",
    "grid_default",
    "map_verdict",
    "pjpf_comparison",
    "sir_collapse",
]


def map_verdict(per_trial: Mapping[str, F64]) -> str:
    """``maps well`` (mean error ≤ map_error and 90 % coverage ≥ map_coverage), ``accurate,
    overconfident`` (the error but not the coverage) or ``wrong wall``."""
    err = float(np.nanmean(per_trial["wall_error"]))
    cover = float(np.nanmean(per_trial["wall_cover90"]))
    if err <= _thr("map_error"):
        return "maps well" if cover >= _thr("map_coverage") else "accurate, overconfident"
    return "wrong wall"


_OPS: dict[str, Callable[[float, float], bool]] = {
    ">=": lambda a, b: a >= b,
    "<=": lambda a, b: a <= b,
    ">": lambda a, b: a > b,
    "<": lambda a, b: a < b,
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


def _boot(
    stat: Callable[[NDArray[np.int64]], F64], n: int, rng: np.random.Generator, resamples: int
) -> tuple[float, float] | None:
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


def _check_value(
    check: Check, exps: Mapping[str, Experiment], sweeps: Mapping[str, Sweep], rng: np.random.Generator, resamples: int
) -> tuple[float, tuple[float, float] | None, int]:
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
        return (
            float(_ratio_of_means(a, b)),
            _boot(lambda i: _ratio_of_means(a[i], b[i]), a.size, rng, resamples),
            int(a.size),
        )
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


def evaluate_claim(
    claim: Claim,
    exps: Mapping[str, Experiment],
    sweeps: Mapping[str, Sweep] | None = None,
    *,
    seed: int = 0,
    resamples: int = BOOTSTRAP_RESAMPLES,
) -> dict[str, Any]:
    """Evaluate every check of ``claim``; a JSON-able dict (see claims.md for the fields)."""
    sweeps = sweeps or {}
    checks = []
    for j, chk in enumerate(claim.checks):
        rng = claim_rng(seed, claim.id, j)
        thr = _threshold(chk, exps)
        value, ci, n = _check_value(chk, exps, sweeps, rng, resamples)
        ok = math.isfinite(value) and _OPS[chk.op](value, thr)
        robust = ok and ci is not None and _OPS[chk.op](ci[0], thr) and _OPS[chk.op](ci[1], thr)
        checks.append(
            {
                "description": chk.describe(thr),
                "kind": chk.kind,
                "metric": chk.metric,
                "a": chk.a,
                "b": chk.b,
                "experiment": chk.exp,
                "experiment_b": chk.exp_b or (chk.exp if chk.b else None),
                "op": chk.op,
                "threshold": thr,
                "value": value if math.isfinite(value) else None,
                "ci95": list(ci) if ci is not None else None,
                "n": n,
                "passed": bool(ok),
                "robust": bool(robust),
            }
        )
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
        "id": claim.id,
        "figure": claim.figure,
        "statement": claim.statement,
        "reading": claim.reading,
        "metrics": {
            m: {
                "unit": (DERIVED.get(m) or METRICS.get(m) or MAP_METRICS.get(m) or ("", m))[0],
                "label": _metric_label(m),
            }
            for m in claim.metrics
        },
        "experiments": list(claim.experiments),
        "checks": checks,
        "values": values,
        "holds": holds,
        "marginal": marginal,
        "verdict": verdict,
        "failed_checks": [_failed_text(c) for c in checks if not c["passed"]],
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
    by_id = {c.id: c for c in sheet.CLAIMS}
    out: list[Region] = []
    for cid in spec.claims:
        claim = by_id[cid]
        windows: list[float | None] = list(spec.windows) if cid in spec.window_claims else [None]
        for w in windows:
            verdicts: list[list[str]] = []
            for row_cfg, row in zip(grid.configs, grid.runs, strict=True):
                cells = row if w is None else [at_window(e, w) for e in row]
                row_sweep = Sweep(
                    SweepSpec(spec.x_param, spec.preset, spec.x_param, spec.x_label, grid.x_values, (), (), ""),
                    row_cfg,
                    cells,
                )
                sweeps = {"input_noise": row_sweep}
                trend = all(c.kind == "trend" for c in claim.checks)
                if trend:  # one verdict per row
                    v = evaluate_claim(claim, {spec.preset: cells[0], V: exps[V]}, sweeps, seed=seed)["verdict"]
                    verdicts.append([v] * len(cells))
                else:
                    verdicts.append(
                        [
                            evaluate_claim(claim, {spec.preset: e, V: exps[V]}, sweeps, seed=seed)["verdict"]
                            for e in cells
                        ]
                    )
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
    cases: list[tuple[str, Experiment]] = [
        ("virtual (zero-mean F/T noise, the filters' rigid model is the truth)", exps[V])
    ]
    if 0.0 in grid.y_values:
        cases.append(
            ("physical-like with the F/T bias set to 0 (friction and the compliant wall remain)", grid.cell(x0, 0.0))
        )
    cases.append((f"physical-like (F/T bias {y0:g} N)", exps[P]))
    rows: list[dict[str, Any]] = []
    means: list[tuple[bool, float, float, float]] = []  # (unbiased, mean, min, max)
    for k, (label, e) in enumerate(cases):
        for pair in _SIR:
            d = e.per_trial[pair]["distinct_at_onset"]
            rows.append(
                {
                    "case": label,
                    "pair": pair,
                    "distinct_at_onset": summarize(d),
                    "min": float(np.min(d)),
                    "max": float(np.max(d)),
                    "lineages_at_onset": summarize(e.per_trial[pair]["lineages_at_onset"]),
                    "alarm_before_onset": summarize(e.per_trial[pair]["false_alarm_any"]),
                }
            )
            means.append((k < len(cases) - 1, float(np.mean(d)), float(np.min(d)), float(np.max(d))))
    few = _thr("few_fraction") * n
    unbiased = [m for m in means if m[0]]
    lo = min(m[2] for m in unbiased)
    hi = max(m[3] for m in unbiased)
    collapsed = all(m[1] <= few for m in unbiased)
    top = max(m[1] for m in unbiased)
    if collapsed:
        text = (
            f"Without any F/T bias SIR still collapses: just before the onset it holds {lo:g}–{hi:g} distinct "
            f"particle states of N = {n} (range over trials and both models; the mean at most {top:.3g}, below "
            f"{_thr('few_fraction'):g}·N = {few:g}) in the virtual experiment, where the F/T noise is zero-mean "
            "and the filters' rigid model is the truth, as in the physical-like one with the bias set to 0. "
            "SIR's transition is deterministic, so every resampling that duplicates a particle removes a "
            "distinct state for good: the collapse needs neither a bias nor a divergence, which undercuts the "
            "paper's explanation of it as bias-driven."
        )
    else:
        text = (
            f"Without an F/T bias SIR keeps up to {top:.3g} distinct particle states on average just before the "
            f"onset (of N = {n}, above {_thr('few_fraction'):g}·N = {few:g}; range {lo:g}–{hi:g} over trials and "
            "both models): in these runs the collapse needs the bias, as the paper explains."
        )
    return {
        "id": "S1",
        "title": "SIR collapses to few distinct particles even without an F/T bias",
        "statement": text,
        "collapsed_without_bias": collapsed,
        "few_threshold": few,
        "rows": rows,
    }


PJPF_METRICS = (
    "post_confidence",
    "off_confidence",
    "state_accuracy",
    "touch_recall",
    "touch_precision",
    "false_touch_rate",
    "false_lift_rate",
    "near_onset",
    "brier",
    "rmse_pos_pre",
    "final_unique",
)


def pjpf_comparison(exps: Mapping[str, Experiment], gap: Mapping[str, Experiment], *, seed: int = 0) -> dict[str, Any]:
    """Both readings of PJPF's distance side by side, and C10 re-judged with the gap reading."""
    pair = "pjpf/compliant"
    table = {
        preset: {
            "spring": {m: summarize(exps[preset].per_trial[pair][m]) for m in PJPF_METRICS},
            "gap": {m: summarize(gap[preset].per_trial[pair][m]) for m in PJPF_METRICS},
        }
        for preset in gap
    }
    swapped = {}
    for preset, e in exps.items():
        per = dict(e.per_trial)
        if preset in gap:
            per[pair] = gap[preset].per_trial[pair]
        swapped[preset] = Experiment(e.name, e.config, e.result, per, e.onset_row, e.elapsed_s)
    c10 = next(c for c in sheet.CLAIMS if c.id == "C10")
    return {
        "pair": pair,
        "metrics": list(PJPF_METRICS),
        "table": table,
        "C10": {
            "spring": evaluate_claim(c10, exps, seed=seed)["verdict"],
            "gap": evaluate_claim(c10, swapped, seed=seed)["verdict"],
        },
    }
