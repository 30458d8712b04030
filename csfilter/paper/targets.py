"""Issue 22.6's targets on the yardstick's scenarios, before and after the options that work added.

On each scenario of the comparison with the baselines (:mod:`csfilter.paper.yardstick`) every
filter and contact model runs once more with the wall estimated, in two configurations:

- *before*: the options that existed when the yardstick's verdicts were first measured: the
  reading taken as the applied force, a normal wall prior guessed as the mapping experiments guess
  it (:data:`~csfilter.paper.experiments.MAP_PRIOR_OFFSET` beyond the true wall, ± MAP_PRIOR_STD),
  a static wall, an unbiased sensor, one filter per pair;
- *after*: what a researcher would configure for the sensor and the world the scenario has
  (:data:`RESEARCHER`): the F/T model the sensor has (``ft_model: contact`` where it reads the
  ground's reaction), the sensor's bias estimated where the sensor is biased (the ``ft_bias_prior``
  map row), the wall's motion chosen by the evidence where the ground may settle (``wall_motion:
  auto``), K and C estimated where the wall's are unknown, the soft-uniform prior a log gets
  (:func:`csfilter.scenario.log_wall_prior` of trial 0's positions: the whole travel ± 25 %, soft
  tails) and :data:`REPLICAS` map replicas (the interval carries its own Monte-Carlo error).

Each row is judged on the three targets of :data:`TARGETS`, fixed before any row was seen, with the
best filter per target (the best baseline is the comparison's, on the same sensor data: every run
of a scenario sees the same trials), and the scenario's known-wall run (the comparison's own) is a
row too for the two detection targets. A target missed is reported with its margin, never tuned
away.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from .._streams import yardstick_rng
from .._types import F64
from ..metrics import map_truth
from ..params import MODEL_NAMES, RunConfig
from ..runner import RunResult
from ..variants import PAPER_FILTERS
from .claims import _thr
from .experiments import MAP_PRIOR_OFFSET, MAP_PRIOR_STD, Experiment

__all__ = ["REPLICAS", "RESEARCHER", "TARGETS", "judge", "markdown", "summary_lines", "target_configs"]

# Fixed before any row was measured (issue 22.6's wording; the touch-down fraction is the claims'
# near_fraction, as claim C06 reads "detected near the onset").
TARGETS: dict[str, tuple[float, str]] = {
    "wall_error": (1e-3, "the best filter's wall at the end of the run within this of the truth (m; mean over trials)"),
    "wall_cover90": (0.8, "… with a 90 % interval that holds the truth in at least this share of the trials"),
    "touch_window": (0.010, "the first touch-down detected within this of the true onset (s; the event window)"),
    "touch_fraction": (
        _thr("near_fraction"),
        "… in at least this share of the trials (the share of claim C06; an alarm more than the window early "
        "counts as missed)",
    ),
    "recall": (
        0.0,
        "the best filter's per-event touch-down/lift-off recall at ≤ 1 false alarm/s minus the best baseline's "
        "(the comparison's primary score): at least this",
    ),
}
REPLICAS = 4  # map replicas of the "after" runs (issue 22.4: calibrated at 150 particles with M = 4)

# What a researcher would configure per scenario, beside the soft-uniform log prior and the replicas.
RESEARCHER: dict[str, dict[str, Any]] = {
    "virtual": {},  # the filters' rigid model is the world's, the sensor unbiased, the wall fixed
    "physical-like": {"ft_bias_prior": "normal"},  # a +1 N bias: estimated (prior N(0, 2²) N)
    "mujoco-palm": {"ft_bias_prior": "normal"},  # a 0.3 N bias drifting 0.05 N/√s: estimated as static
    "mujoco-foot": {"ft_model": "contact", "wall_motion": "auto"},  # a load cell; a ground that settles
    # K and C unknown: uniform priors wide of the truth (22000 N/m, 66 N·s/m) that the compliant model
    # can step stably at h = 2 ms on 1.1 kg (h²K/m + 2hC/m < 4 at the corner 1e5 N/m, 500 N·s/m)
    "mujoco-soft-wall": {
        "stiffness_prior": "uniform",
        "stiffness_prior_lo": 2e3,
        "stiffness_prior_hi": 1e5,
        "damping_prior": "uniform",
        "damping_prior_lo": 0.0,
        "damping_prior_hi": 500.0,
    },
}
WHY: dict[str, str] = {
    "virtual": "the correct model: soft-uniform log prior and replicas only",
    "physical-like": "+ the F/T bias estimated",
    "mujoco-palm": "+ the F/T bias estimated",
    "mujoco-foot": "+ the load cell read as the contact force, the wall's motion chosen by the evidence",
    "mujoco-soft-wall": "+ K and C estimated (uniform priors)",
}


def _true_wall(config: RunConfig) -> float:
    wall = map_truth(config.params, (True, False, False), True)["wall"]
    assert wall is not None
    return float(wall)


QUICK_TRIALS = 4  # --quick: the targets' runs take the first trials only (the same trials' data)


def target_configs(preset: str, trials: int, seed: int) -> dict[str, RunConfig]:
    """The scenario's "before" and "after" runs: every filter and model, the wall estimated."""
    from ..scenario import log_wall_prior, simulate

    base = RunConfig.from_dict(
        {
            "preset": preset,
            "trials": trials,
            "seed": seed,
            "traces": "none",
            "filters": list(PAPER_FILTERS),
            "models": list(MODEL_NAMES),
            "kalman": False,
            "baselines": [],  # the comparison's baselines saw the same trials: theirs are used
            "wall": "estimated",
        }
    )
    guess = _true_wall(base) + MAP_PRIOR_OFFSET
    before = base.replace(
        params={
            "ft_model": "applied",
            "wall_prior": "normal",
            "wall_prior_mean": guess,
            "wall_prior_std": MAP_PRIOR_STD,
        }
    )
    prior = log_wall_prior(simulate(base.params, 1, seed))
    after = base.replace(params={**prior, **RESEARCHER.get(preset, {}), "map_replicas": REPLICAS})
    return {"before": before, "after": after}


def _mean(a: F64) -> float:
    v = np.asarray(a, np.float64)
    v = v[np.isfinite(v)]
    return float(v.mean()) if v.size else math.nan


def _num(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


def _filters(e: Experiment) -> list[str]:
    return [k for k in e.per_trial if k != "kalman"]


def _map_target(e: Experiment) -> dict[str, Any]:
    """The filter whose wall is within the target with the best coverage (else the nearest wall)."""
    thr, cov = TARGETS["wall_error"][0], TARGETS["wall_cover90"][0]
    rows = {f: (_mean(e.per_trial[f]["wall_error"]), _mean(e.per_trial[f]["wall_cover90"])) for f in _filters(e)}
    close = [f for f, (err, _) in rows.items() if err <= thr]
    best = (
        max(close, key=lambda f: (rows[f][1], -rows[f][0]))
        if close
        else min(rows, key=lambda f: rows[f][0] if math.isfinite(rows[f][0]) else math.inf)
    )
    err, cover = rows[best]
    pt = e.per_trial[best]
    return {
        "best": best,
        "wall_error": _num(err),
        "wall_cover90": _num(cover),
        "wall_rmse_post": _num(_mean(pt["wall_rmse_post"])),
        "wall_cover90_post": _num(_mean(pt["wall_cover90_post"])),
        "met": bool(err <= thr and cover >= cov),
        "margin": {"wall_error": _num(thr - err), "wall_cover90": _num(cover - cov)},
    }


def _touch_target(e: Experiment) -> dict[str, Any]:
    """The filter whose first touch-down is detected within the window in the most trials."""
    frac = TARGETS["touch_fraction"][0]
    rows = {f: _mean(e.per_trial[f]["near_onset"]) for f in _filters(e)}
    first = {f: _first_crossing(e.per_trial[f]) for f in rows}
    best = max(rows, key=lambda f: (rows[f] if math.isfinite(rows[f]) else -1.0, -_abs_median(first[f])))
    return {
        "best": best,
        "near_onset": _num(rows[best]),
        "median_first_crossing": _num(_median(first[best])),
        "met": bool(rows[best] >= frac),
        "margin": _num(rows[best] - frac),
    }


def _first_crossing(pt: Mapping[str, F64]) -> F64:
    """Per trial, the first crossing of the threshold relative to the true onset (s; negative: an
    alarm that early, NaN: never crossed)."""
    fa = np.asarray(pt["false_alarm_any"], np.float64)
    return np.where(fa > 0.5, -np.asarray(pt["false_alarm_lead"], np.float64), pt["detection_delay"])


def _median(a: F64) -> float:
    v = a[np.isfinite(a)]
    return float(np.median(v)) if v.size else math.nan


def _abs_median(a: F64) -> float:
    m = _median(a)
    return abs(m) if math.isfinite(m) else math.inf


def _recall_target(
    result: RunResult, baseline: str | None, base_recall: F64 | None, rng: np.random.Generator
) -> dict[str, Any]:
    """The best filter's recall at the budget against the best baseline's, paired over trials."""
    from .yardstick import _lanes, _versus

    lanes = {n: v for n, v in _lanes(result).items() if v["kind"] == "filter"}
    best = max(lanes, key=lambda n: (_mean(lanes[n]["primary"]), -list(lanes).index(n)))
    mine = lanes[best]["primary"]
    out: dict[str, Any] = {"best": best, "recall": _num(_mean(mine)), "baseline": baseline}
    if baseline is None or base_recall is None:
        return {**out, "met": None, "margin": None}
    base_recall = base_recall[: mine.size]  # --quick: the target runs' first trials
    vs = _versus(mine - base_recall, rng)
    diff = _mean(mine) - _mean(base_recall)
    return {
        **out,
        "baseline_recall": _num(_mean(base_recall)),
        "met": bool(diff >= TARGETS["recall"][0]),
        "margin": _num(diff - TARGETS["recall"][0]),
        "ci95": vs["ci95"],
        "verdict": vs["verdict"],
    }


def _options(config: RunConfig, keys: tuple[str, ...]) -> dict[str, Any]:
    d = config.to_dict()["params"]
    return {k: d[k] for k in keys}


_SHOWN = (
    "ft_model",
    "wall_prior",
    "wall_prior_mean",
    "wall_prior_std",
    "wall_prior_lo",
    "wall_prior_hi",
    "wall_motion",
    "ft_bias_prior",
    "stiffness_prior",
    "damping_prior",
    "map_replicas",
)


def judge(
    preset: str,
    index: int,
    seed: int,
    known: Experiment,
    runs: Mapping[str, Experiment],
    best_baseline: str | None,
    files: Mapping[str, str],
) -> dict[str, Any]:
    """One scenario's rows: its known-wall run (the comparison's; detection only), before, after."""
    from .yardstick import _lanes

    base = _lanes(known.result)
    base_recall = base[best_baseline]["primary"] if best_baseline in base else None
    rows: list[dict[str, Any]] = [
        {
            "row": "wall known: the comparison above",
            "options": _options(known.config, ("ft_model",)),
            "map": None,
            "touchdown": _touch_target(known),
            "recall": _recall_target(known.result, best_baseline, base_recall, yardstick_rng(seed, index, 100)),
        }
    ]
    for k, (name, e) in enumerate(runs.items()):
        rows.append(
            {
                "row": f"{name}: {WHY.get(preset, '') if name == 'after' else 'the former options'}",
                "options": _options(e.config, _SHOWN),
                "results": files[name],
                "map": _map_target(e),
                "touchdown": _touch_target(e),
                "recall": _recall_target(e.result, best_baseline, base_recall, yardstick_rng(seed, index, 101 + k)),
                "wall_motion": _moving_rate(e.result),
            }
        )
    return {"preset": preset, "trials": known.result.trials, "target_trials": runs["after"].result.trials, "rows": rows}


def _moving_rate(result: RunResult) -> dict[str, float] | None:
    """wall_motion auto: per pair, the share of trials whose moving twin had the higher evidence."""
    wm = getattr(result, "wall_motion", None) or {}
    rates = {pair: float(d["moving_rate"]) for pair, d in wm.items() if "moving_rate" in d}
    return rates or None


# --------------------------------------------------------------------------- the writers' parts
def _mm(x: float | None) -> str:
    return "–" if x is None else f"{1e3 * x:.2f} mm"


def _met(t: Mapping[str, Any], text: str, short: list[str]) -> str:
    """ "**met** figures", or "**missed** by the shortfalls: figures"."""
    if t["met"] is None:
        return text
    return f"**met**: {text}" if t["met"] else f"**missed** by {', '.join(short)}: {text}"


def cells(row: Mapping[str, Any]) -> tuple[str, str, str]:
    """The three targets of one row, as text: met or missed, by how much, the best filter's figures."""
    m = row["map"]
    wall = "–"
    if m is not None:
        mg = m["margin"]
        short = [f"{_mm(-mg['wall_error'])} of error"] if (mg["wall_error"] or 0) < 0 else []
        short += [f"{-mg['wall_cover90']:.2f} of coverage"] if (mg["wall_cover90"] or 0) < 0 else []
        wall = _met(
            m,
            f"{m['best']} {_mm(m['wall_error'])}, cover90 {_f(m['wall_cover90'])} (from the onset: RMS "
            f"{_mm(m['wall_rmse_post'])}, cover {_f(m['wall_cover90_post'])})",
            short,
        )
    t = row["touchdown"]
    fc = t["median_first_crossing"]
    touch = _met(
        t,
        f"{t['best']} in {_f(t['near_onset'])} of trials (median first crossing "
        f"{_f(None if fc is None else 1e3 * fc, '+.0f')} ms)",
        [f"{-(t['margin'] or 0):.2f} of the trials"],
    )
    r = row["recall"]
    ci = r.get("ci95")
    interval = f", 95 % CI [{ci[0]:+.3f}, {ci[1]:+.3f}]" if ci else ""
    recall = _met(
        r,
        f"{r['best']} {_f(r['recall'], '.3f')} vs {r['baseline']} {_f(r.get('baseline_recall'), '.3f')} "
        f"(difference {_f(r['margin'], '+.3f')}{interval})",
        [f"{-(r['margin'] or 0):.3f}"],
    )
    return wall, touch, recall


def _f(x: float | None, digits: str = ".2f") -> str:
    return "–" if x is None or not math.isfinite(x) else f"{x:{digits}}"


def summary_lines(doc: Mapping[str, Any]) -> list[str]:
    """Per scenario and row, which targets were met."""
    out = []
    for sc in doc.get("targets", []):
        for row in sc["rows"]:
            got = [
                f"{name} {'met' if t['met'] else 'missed'}"
                for name, t in (("wall", row["map"]), ("touch-down", row["touchdown"]), ("recall", row["recall"]))
                if t is not None and t["met"] is not None
            ]
            out.append(f"{sc['preset']}, {row['row'].split(':')[0]}: " + ", ".join(got))
    return out


def markdown(doc: Mapping[str, Any]) -> list[str]:
    """The claims.md subsection of issue 22.6's targets."""
    if not doc.get("targets"):
        return []
    lines = [
        "### Issue 22.6's targets, before and after the new options",
        "",
        "Each scenario once more with the wall estimated: *before* with the options the verdicts above were first "
        "measured with (reading = applied force, a normal prior 3 mm beyond the true wall ± 5 mm, static wall, no "
        "bias row, one filter per pair), *after* with what a researcher would configure for the sensor and world "
        f"(the soft-uniform prior a log gets, {REPLICAS} map replicas, and per scenario as stated). Targets, fixed "
        "before any row was seen:",
        "",
        *(f"- **{k}** ({v:g}): {m}" for k, (v, m) in TARGETS.items()),
        "",
        "| scenario | row | wall within 1 mm, cover90 ≥ 0.8 (at the end) | touch-down within 10 ms | recall @ ≤ 1 FA/s "
        "≥ best baseline's |",
        "| --- | --- | --- | --- | --- |",
    ]
    for sc in doc["targets"]:
        for row in sc["rows"]:
            wall, touch, recall = cells(row)
            lines.append(f"| {sc['preset']} | {row['row']} | {wall} | {touch} | {recall} |")
    lines += [""]
    for sc in doc["targets"]:
        for row in sc["rows"]:
            if row.get("wall_motion"):
                rates = ", ".join(f"{p} {v:.2f}" for p, v in row["wall_motion"].items())
                lines.append(
                    f"- {sc['preset']}, {row['row'].split(':')[0]}: share of trials that chose the moving wall: {rates}"
                )
    lines.append("")
    return lines
