"""Filters against baselines: on each scenario, every filter beside the detectors a practitioner
tries first, with a verdict fixed in advance.

For each scenario of :data:`~csfilter.paper.experiments.YARDSTICK_PRESETS` that is registered
(the closed-form presets, and the MuJoCo worlds once they exist), one run of every filter, both
contact models and every baseline over the reproduction's trials (the main experiment where
there is one, else a run of its own through :func:`~csfilter.paper.experiments.run_configs`).
Each lane — a filter/model pair or a baseline — gets the two scores of
:data:`~csfilter.paper.claims.YARDSTICK`: the primary, the mean touch-down/lift-off recall at
its operating point with ≤ 1 false alarm per second (read off its own ROC,
:func:`csfilter.scores.operating_point`), and the Brier score. The best baseline per score is the
one with the best mean; each filter's per-trial difference to it is bootstrapped over trials
(paired: every lane sees the same sensor data), and the verdict is *better*, *equal within
Monte-Carlo error* or *worse*. The baselines were tuned on trials that are never scored
(:mod:`csfilter.baselines.tuning`); the verdicts are results, never tuned.
"""

from __future__ import annotations

import html
import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from .._streams import yardstick_rng
from .._types import F64
from ..metrics import summarize
from ..params import PRESETS
from ..runner import RunResult, pair_name
from ..sweep import Executor
from . import targets
from .claims import BOOTSTRAP_RESAMPLES, YARDSTICK
from .experiments import YARDSTICK_PRESETS, Experiment, experiment_config, run_configs
from .verdicts import _boot

__all__ = ["compare", "html_section", "markdown", "presets", "run_yardstick", "summary_lines"]

BETTER, EQUAL, WORSE = "better", "equal within Monte-Carlo error", "worse"
_FIELDS = {
    "sheet": "the scores, budget and interval, fixed before any comparison was seen (claims.YARDSTICK)",
    "scenarios[].preset": "the scenario (a preset)",
    "scenarios[].best_baseline": "score → the baseline with the best mean on it",
    "scenarios[].lanes[]": "lane (filter/model or baseline), kind, recall_at_budget and brier (summaries over "
    "trials), the operating point (threshold, touch/lift recall and delay s, false alarms /s), the Brier "
    "decomposition (reliability, resolution, uncertainty), and for a filter vs_best: score → baseline, mean "
    "difference (filter − baseline for recall, baseline − filter for Brier: > 0 is the filter better), ci95, verdict",
    "scenarios[].results": "the file of the run the table is computed from (its per-trial values)",
    "scenarios[].tuning": "baseline → its settings and how they were chosen (the run's 'baselines' section)",
    "target_sheet": "issue 22.6's targets, fixed before any row was seen (paper.targets.TARGETS)",
    "targets[].rows[]": "per scenario: the known-wall run (detection only), before (the former options) and after "
    "(a researcher's options) with the wall estimated; options, and per target (map, touchdown, recall) the best "
    "filter, its figures, met and by how much (value − target); results: the run's file",
}


def presets() -> list[str]:
    """The scenarios compared: :data:`YARDSTICK_PRESETS` that are registered presets."""
    return [p for p in YARDSTICK_PRESETS if p in PRESETS]


def run_yardstick(
    experiments: Mapping[str, Experiment],
    trials: int,
    seed: int,
    execute: Executor | None = None,
    *,
    quick: bool = False,
) -> tuple[dict[str, Any], dict[str, Experiment]]:
    """Compare on every scenario; reuse ``experiments`` (preset → its run) where they hold one;
    judge issue 22.6's targets (:mod:`csfilter.paper.targets`; with ``quick`` on the first
    ``targets.QUICK_TRIALS`` trials). Returns the section and the runs made for it (name → run:
    the report writes each one's result beside the main experiments', as ``results/<name>.json``)."""
    extra = [
        (f"yardstick_{p}", experiment_config(p, trials, seed, traces="none")) for p in presets() if p not in experiments
    ]
    # issue 22.6's targets: every scenario again with the wall estimated, before and after the new options
    n = min(trials, targets.QUICK_TRIALS) if quick else trials
    aims = [(f"targets_{p}_{w}", cfg) for p in presets() for w, cfg in targets.target_configs(p, n, seed).items()]
    named = extra + aims
    ran = {e.name: e for e in run_configs(named, execute=execute)} if named else {}
    scenarios, aimed = [], []
    for s, preset in enumerate(presets()):
        name = preset if preset in experiments else f"yardstick_{preset}"
        exp = experiments[preset] if preset in experiments else ran[name]
        sc = compare(preset, exp.result, seed, s)
        scenarios.append({**sc, "results": f"results/{result_file(name)}.json"})
        runs = {w: ran[f"targets_{preset}_{w}"] for w in ("before", "after")}
        files = {w: f"results/{result_file(e.name)}.json" for w, e in runs.items()}
        aimed.append(targets.judge(preset, s, seed, exp, runs, sc["best_baseline"]["recall_at_budget"], files))
    doc = {
        "sheet": {k: {"value": v, "meaning": m} for k, (v, m) in YARDSTICK.items()},
        "fields": _FIELDS,
        "scenarios": scenarios,
        "target_sheet": {k: {"value": v, "meaning": m} for k, (v, m) in targets.TARGETS.items()},
        "targets": aimed,
        "configs": {e.name: e.config.to_dict() for e in ran.values()},
    }
    return doc, ran


def result_file(name: str) -> str:
    """A run's name as the reproduction's file name (``physical-like`` → ``physical_like``)."""
    return name.replace("-", "_").replace("=", "_").replace(".", "p")


def _arr(values: list[float | None] | None, n: int) -> F64:
    if values is None:
        return np.zeros(n)  # no threshold of its grid within the budget: it detects nothing there
    return np.array([math.nan if v is None else float(v) for v in values], np.float64)


def _lanes(result: RunResult) -> dict[str, dict[str, Any]]:
    """Every scored lane: kind, per-trial primary and Brier, its operating point and Brier terms."""
    out: dict[str, dict[str, Any]] = {}
    per_lane = {pair_name(p): ("filter", m) for p, m in result.metrics.items()}
    per_lane |= {n: ("baseline", m) for n, m in result.baseline_metrics.items()}
    for name, (kind, metrics) in per_lane.items():
        sc = result.scores.get(name)
        if sc is None:
            continue
        op = sc["at_false_rate"]
        out[name] = {
            "kind": kind,
            "primary": _arr(None if op is None else op["per_trial_recall"], result.trials),
            "brier": np.asarray(metrics["brier"], np.float64),
            "op": op,
            "decomposition": sc["brier"],
        }
    return out


def _mean(a: F64) -> float:
    v = a[np.isfinite(a)]
    return float(v.mean()) if v.size else math.nan


def _versus(d: F64, rng: np.random.Generator) -> dict[str, Any]:
    """Mean of the paired differences d (> 0: the filter is better), its bootstrap interval, the verdict."""
    d = d[np.isfinite(d)]
    assert YARDSTICK["interval"][0] == 0.95  # the percentile interval _boot computes
    if d.size == 0:
        return {"difference": None, "ci95": None, "verdict": "undefined", "n": 0}
    ci = _boot(lambda i: d[i].mean(axis=1), d.size, rng, BOOTSTRAP_RESAMPLES)
    if ci is None:
        verdict = "undecided (fewer than 2 trials)"
    elif ci[0] > 0:
        verdict = BETTER
    elif ci[1] < 0:
        verdict = WORSE
    else:
        verdict = EQUAL
    return {
        "difference": float(d.mean()),
        "ci95": None if ci is None else list(ci),
        "verdict": verdict,
        "n": int(d.size),
    }


def compare(preset: str, result: RunResult, seed: int, index: int) -> dict[str, Any]:
    """One scenario's table: every lane's scores and each filter's verdicts against the best baseline."""
    lanes = _lanes(result)
    base = [n for n, v in lanes.items() if v["kind"] == "baseline"]
    best: dict[str, str | None] = {"recall_at_budget": None, "brier": None}
    if base:
        best["recall_at_budget"] = max(base, key=lambda n: (_mean(lanes[n]["primary"]), -base.index(n)))
        best["brier"] = min(base, key=lambda n: (_mean(lanes[n]["brier"]), base.index(n)))
    rows = []
    for j, (name, v) in enumerate(lanes.items()):
        op = v["op"] or {}
        dec = v["decomposition"] or {}
        row: dict[str, Any] = {
            "lane": name,
            "kind": v["kind"],
            "recall_at_budget": summarize(v["primary"]),
            "brier": summarize(v["brier"]),
            "operating_point": {
                k: op.get(k)
                for k in ("threshold", "touch_recall", "lift_recall", "touch_delay", "lift_delay", "false_rate")
            }
            if v["op"]
            else None,
            "decomposition": {k: dec.get(k) for k in ("reliability", "resolution", "uncertainty")},
        }
        if v["kind"] == "filter" and base:
            vs = {}
            for k, (score, sign) in enumerate((("recall_at_budget", 1.0), ("brier", -1.0))):
                b = best[score]
                assert b is not None
                key = "primary" if score == "recall_at_budget" else "brier"
                rng = yardstick_rng(seed, index, 2 * j + k)
                vs[score] = {"baseline": b, **_versus(sign * (v[key] - lanes[b][key]), rng)}
            row["vs_best"] = vs
        rows.append(row)
    return {
        "preset": preset,
        "trials": result.trials,
        "best_baseline": best,
        "lanes": rows,
        "tuning": {n: d for n, d in result.baselines.get("detectors", {}).items()},
        "tuning_data": result.baselines.get("tuning"),
    }


# --------------------------------------------------------------------------- the writers' parts
def _f(x: float | None, scale: float = 1.0, digits: str = ".3g", unit: str = "") -> str:
    if x is None or not math.isfinite(x):
        return "–"
    return f"{x * scale:{digits}}{unit}"


def _vs(row: Mapping[str, Any], score: str) -> str:
    vs = row.get("vs_best", {}).get(score)
    if vs is None:
        return ""
    ci = vs["ci95"]
    interval = f" [{ci[0]:+.3f}, {ci[1]:+.3f}]" if ci else ""
    return f"{vs['verdict']} ({_f(vs['difference'], digits='+.3f')}{interval})"


def summary_lines(doc: Mapping[str, Any]) -> list[str]:
    """One sentence per scenario: the best baselines and how many filters are better, equal, worse."""
    out = []
    for sc in doc.get("scenarios", []):
        best = sc["best_baseline"]
        rows = {r["lane"]: r for r in sc["lanes"]}
        parts = []
        for score, label in (("recall_at_budget", "recall at ≤ 1 false alarm/s"), ("brier", "Brier")):
            b = best[score]
            if b is None:
                continue
            counts = {BETTER: 0, EQUAL: 0, WORSE: 0}
            for r in sc["lanes"]:
                v = r.get("vs_best", {}).get(score)
                if v is not None and v["verdict"] in counts:
                    counts[v["verdict"]] += 1
            parts.append(
                f"{label}: best baseline {b} ({_f(rows[b][score]['mean'])}); filters better {counts[BETTER]}, "
                f"equal {counts[EQUAL]}, worse {counts[WORSE]}"
            )
        out.append(f"{sc['preset']} ({sc['trials']} trials): " + "; ".join(parts))
    return out + targets.summary_lines(doc)


def markdown(doc: Mapping[str, Any]) -> list[str]:
    """The claims.md section "Filters against baselines"."""
    if not doc.get("scenarios"):
        return []
    sheet = doc["sheet"]
    lines = [
        "## Filters against baselines",
        "",
        "Every filter beside the detectors a practitioner tries first (position and force thresholds, a CUSUM test on "
        "the force, a free/held IMM), each tuned on trials that are never scored. Fixed before any comparison was "
        "seen (`claims.YARDSTICK`):",
        "",
    ]
    lines += [f"- **{k}** ({v['value']}): {v['meaning']}" for k, v in sheet.items()]
    lines += [""] + [f"- {s}" for s in summary_lines(doc)] + [""]
    for sc in doc["scenarios"]:
        lines += [
            f"### {sc['preset']}",
            "",
            "| lane | recall @ ≤ 1 FA/s | its threshold | touch delay | lift delay | Brier | reliability | resolution "
            "| vs best baseline: recall | vs best baseline: Brier |",
            "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |",
        ]
        for r in sc["lanes"]:
            op = r["operating_point"] or {}
            d = r["decomposition"]
            name = f"**{r['lane']}**" if r["kind"] == "baseline" else r["lane"]
            lines.append(
                f"| {name} | {_f(r['recall_at_budget']['mean'], digits='.3f')} | {_f(op.get('threshold'), digits='.4g')} "
                f"| {_f(op.get('touch_delay'), 1e3, '.1f', ' ms')} | {_f(op.get('lift_delay'), 1e3, '.1f', ' ms')} "
                f"| {_f(r['brier']['mean'], digits='.4f')} | {_f(d.get('reliability'), digits='.4f')} "
                f"| {_f(d.get('resolution'), digits='.4f')} | {_vs(r, 'recall_at_budget')} | {_vs(r, 'brier')} |"
            )
        tuned = "; ".join(
            f"{n}: " + ", ".join(f"{k} = {v:.4g}" for k, v in t["settings"].items()) + f" ({t['source']})"
            for n, t in sc["tuning"].items()
        )
        data = sc.get("tuning_data") or {}
        lines += [
            "",
            f"Baselines (bold) tuned on {len(data.get('trial_ids', []))} unscored trials ({data.get('data')}): {tuned}.",
            "",
        ]
    return lines + targets.markdown(doc)


def html_section(doc: Mapping[str, Any]) -> str:
    """The index.html section "Filters against baselines"."""
    if not doc.get("scenarios"):
        return ""
    e = html.escape
    items = "".join(f"<li>{e(s)}</li>" for s in summary_lines(doc))
    tables = []
    cls = {BETTER: "holds", EQUAL: "marginal", WORSE: "fails"}
    for sc in doc["scenarios"]:
        body = []
        for r in sc["lanes"]:
            cells = []
            for score in ("recall_at_budget", "brier"):
                v = r.get("vs_best", {}).get(score)
                cells.append(f'<td class="{cls.get(v["verdict"], "")}">{e(_vs(r, score))}</td>' if v else "<td>–</td>")
            name = f"<b>{e(r['lane'])}</b>" if r["kind"] == "baseline" else e(r["lane"])
            body.append(
                f"<tr><td>{name}</td><td>{_f(r['recall_at_budget']['mean'], digits='.3f')}</td>"
                f"<td>{_f(r['brier']['mean'], digits='.4f')}</td>{''.join(cells)}</tr>"
            )
        tables.append(
            f"<h3>{e(sc['preset'])}</h3><table><tr><th>lane</th><th>recall @ ≤ 1 FA/s</th><th>Brier</th>"
            f"<th>vs best baseline: recall</th><th>vs best baseline: Brier</th></tr>{''.join(body)}</table>"
        )
    aims = "".join(
        f"<tr><td>{e(sc['preset'])}</td><td>{e(row['row'])}</td>"
        + "".join(f"<td>{e(c.replace('**', ''))}</td>" for c in targets.cells(row))
        + "</tr>"
        for sc in doc.get("targets", [])
        for row in sc["rows"]
    )
    if aims:
        aims = (
            "<h3>Issue 22.6's targets, before and after the new options</h3><table><tr><th>scenario</th><th>row</th>"
            "<th>wall within 1 mm, cover90 ≥ 0.8</th><th>touch-down within 10 ms</th><th>recall ≥ best baseline's</th>"
            f"</tr>{aims}</table>"
        )
    return (
        '<h2>Filters against baselines</h2><p class="small">Baselines (bold) tuned on unscored trials; scores and '
        'verdicts fixed in advance (see <a href="claims.md">claims.md</a>).</p><ul>'
        + items
        + "</ul>"
        + "".join(tables)
        + aims
    )
