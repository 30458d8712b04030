"""``claims.md``: the reproduction as a page to read — the summary of every claim with its verdict,
region and failing checks, each claim in detail with its checks and measured values, the regions,
the simulated truths, the event metrics, PJPF's two readings, the sweeps, the grid, the mapping
experiments and the thresholds."""

from __future__ import annotations

from typing import Any

from ..._version import __version__
from ...params import PRESET_DESCRIPTIONS, Params
from ..claims import DERIVED, THRESHOLDS, _fmt, _metric_label, _thr
from ..experiments import MAP_PRIOR_OFFSET, MAP_PRIOR_STD, MAP_SPECS, Sweep
from ..verdicts import grid_default
from .model import Report
from .tables import EVENT_TABLE, event_table, grid_table, map_summary, region_text, sweep_table

__all__ = ["write_markdown"]

_INTRO = (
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
)


def _claims_rows(report: Report) -> list[tuple[str, str, str, str, str]]:
    rows = []
    for c in report.claims:
        rows.append(
            (
                c["id"],
                c["figure"],
                c["reading"],
                c["verdict"],
                "; ".join(c["failed_checks"][:3])
                + (f"; … {len(c['failed_checks']) - 3} more" if len(c["failed_checks"]) > 3 else ""),
            )
        )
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


def _truth_lines(report: Report) -> list[str]:
    lines = [
        "## The simulated truths",
        "",
        "Measured from each preset's simulated truth (the same for every trial):",
        "",
        "| preset | onset | impact speed | in contact after the onset | farthest off the wall after the onset "
        "| contact force (settled) | peak contact force | touch-downs / lift-offs |",
        "| --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for name, t in report.truths.items():
        if t["onset_s"] is None:
            lines.append(f"| {name} | no contact | – | – | – | – | – | – |")
            continue
        lines.append(
            f"| {name} | {t['onset_s']:.3f} s | {t['impact_speed']:.3g} m/s | "
            f"{100 * float(t['contact_fraction_after_onset'] or 0):.0f} % | "
            f"{1e3 * float(t['max_gap_after_onset'] or 0):.2f} mm | {t['contact_force']:.2f} N | "
            f"{t['peak_force']:.0f} N | {t['touch_downs']:g} / {t['lift_offs']:g} |"
        )
    lines += ["", "Preset descriptions (also in `csfilter schema`):", ""]
    lines += [f"- `{k}`: {PRESET_DESCRIPTIONS[k]}" for k in report.truths]
    return [*lines, ""]


def _event_lines(report: Report) -> list[str]:
    lines = [
        "## Event metrics at the defaults",
        "",
        f"Every true touch-down and lift-off matched to a threshold crossing of the same direction within "
        f"±{1e3 * Params().event_window:g} ms (`event_window`); delays are signed (negative: early). Mean over "
        "trials; `–` where undefined (no such event or crossing).",
        "",
    ]
    for name, e in report.experiments.items():
        cols = EVENT_TABLE
        lines += [f"### {name}", "", "| filter/model | " + " | ".join(cols) + " |", "| --- |" + " --- |" * len(cols)]
        for pair, d in event_table(e).items():
            lines.append(f"| {pair} | " + " | ".join(_fmt(d[m]["mean"], m) for m in cols) + " |")  # type: ignore[arg-type]
        lines.append("")
    return lines


def _region_lines(report: Report) -> list[str]:
    g = report.grid
    x0, y0 = grid_default(g.spec)
    lines = [
        f"## Claims as regions: `regions_{g.spec.name}.html`",
        "",
        g.spec.why,
        "",
        f"Grid: {g.spec.x_label} ∈ {{{', '.join(f'{v:g}' for v in g.x_values)}}} (columns) × {g.spec.y_label} ∈ "
        f"{{{', '.join(f'{v:g}' for v in g.y_values)}}} (rows), {len(g.x_values) * len(g.y_values)} cells; "
        f"each cell is the whole physical-like experiment ({report.trials} trials, seed {report.seed}) judged "
        f"with the same checks as the default point (σ_ε = {x0:g} N, bias = {y0:g} N, marked *). "
        f"The event-window claims ({', '.join(g.spec.window_claims)}) are judged at windows ±"
        f"{', ±'.join(f'{1e3 * w:g}' for w in g.spec.windows)} ms as well. C14 is a trend along σ_ε, judged "
        "per row. ✔ holds, ~ holds (marginal), ✘ does not hold.",
        "",
    ]
    sym = {"holds": "✔", "holds (marginal)": "~", "does not hold": "✘"}
    for r in report.regions:
        n = sum(len(row) for row in r.verdicts)
        k = sum(h for row in r.holds for h in row)
        win = "" if r.window is None else f", window ±{1e3 * r.window:g} ms"
        lines += [
            f"**{r.claim}{win}**: holds in {k} of {n} cells ({100 * r.fraction:.0f} %).",
            "",
            "| bias \\ σ_ε | " + " | ".join(f"{v:g}" for v in g.x_values) + " |",
            "| --- |" + " --- |" * len(g.x_values),
        ]
        for y, row in zip(g.y_values, r.verdicts, strict=True):
            cells = [sym[v] + ("*" if (x == x0 and y == y0) else "") for x, v in zip(g.x_values, row, strict=True)]
            lines.append(f"| {y:g} | " + " | ".join(cells) + " |")
        lines.append("")
    return lines


def _finding_lines(report: Report) -> list[str]:
    lines = []
    for f in report.findings:
        lines += [
            f"## Measured: {f['title']} ({f['id']})",
            "",
            f["statement"],
            "",
            "| case | filter/model | distinct states just before the onset: mean [min, max] | distinct lineages "
            "then (mean) | trials whose confidence crossed θ before the onset |",
            "| --- | --- | --- | --- | --- |",
        ]
        for r in f["rows"]:
            lines.append(
                f"| {r['case']} | {r['pair']} | {r['distinct_at_onset']['mean']:.3g} [{r['min']:g}, "
                f"{r['max']:g}] | {r['lineages_at_onset']['mean']:.3g} | "
                f"{100 * r['alarm_before_onset']['mean']:.0f} % |"
            )
        lines.append("")
    return lines


def _pjpf_lines(report: Report) -> list[str]:
    pj = report.pjpf
    lines = [
        "## PJPF's distance: two readings, compliant model",
        "",
        "The paper leaves PJPF's distance to the complementarity set open. *spring* (the default) measures the "
        "gap from the penetration the spring explains, Ψ + λ/K, so a particle resting on the compliant wall is "
        "on the set; *gap* measures Ψ = x_w − x directly, so that particle is penalised for its penetration "
        "(`pjpf_distance`; the rigid model is the same under both). Same seeds and random streams: paired "
        "trial by trial. Mean [p10, p90] over trials.",
        "",
    ]
    for preset, per in pj["table"].items():
        lines += [f"### {preset}", "", "| metric | spring | gap |", "| --- | --- | --- |"]
        for m in pj["metrics"]:
            cells = []
            for reading in ("spring", "gap"):
                st = per[reading][m]
                cells.append(
                    "–" if st["mean"] is None else f"{_fmt(st['mean'], m)} [{_fmt(st['p10'], m)}, {_fmt(st['p90'], m)}]"
                )
            lines.append(f"| {m} | " + " | ".join(cells) + " |")
        lines.append("")
    lines += [
        f"C10 (the compliant model moves NSPF's and PJPF's particles back “gently”): {pj['C10']['spring']} with "
        f"the spring reading, {pj['C10']['gap']} with the gap reading.",
        "",
    ]
    return lines


def _map_markdown(report: Report) -> list[str]:
    if not report.map_rows:
        return []
    lines = [
        "## Mapping: the wall estimated (not in the paper)",
        "",
        f"Every filter estimates the wall from a prior {1e3 * MAP_PRIOR_OFFSET:g} mm too far "
        f"(± {1e3 * MAP_PRIOR_STD:g} mm). Verdict: *maps well* = mean error ≤ {1e3 * _thr('map_error'):g} mm "
        f"and the 90 % interval holds the truth at the end in ≥ {_thr('map_coverage'):g} of the trials; "
        "*accurate, overconfident* = the error but not the coverage; *wrong wall* otherwise. The thresholds "
        "follow from their meaning; which filters the claims below name was written after exploratory runs of "
        "this engine (they record what it does), unlike the paper's claims above.",
        "",
    ]
    lines += [f"- {sentence}" for sentence in map_summary(report.map_rows)]
    lines += [
        "",
        "| experiment | filter/model | N | mean error | mean std | 50 % coverage | 90 % coverage | "
        "converged (median time) | distinct lineages | verdict |",
        "| --- |" + " --- |" * 9,
    ]
    for r in report.map_rows:
        conv = r["wall_converge_time_median"]
        lines.append(
            f"| {r['experiment']} | {r['pair']} | {r['particles']} | {_fmt(r['wall_error'], 'wall_error')} | "
            f"{_fmt(r['wall_std'], 'wall_std')} | {r['wall_cover50']:.2f} | {r['wall_cover90']:.2f} | "
            f"{r['wall_converged']:.2f} ({_fmt(conv, 'wall_converge_time')}) | {r['final_unique']:.1f} | "
            f"{r['verdict']} |"
        )
    lines += ["", "### Mapping claims", ""]
    for c in report.map_claims:
        lines += [
            f"#### {c['id']}: {c['verdict']}",
            "",
            f"> {c['statement']}",
            "",
            f"Read as: {c['reading']}",
            "",
            "| | check | value | 95 % CI | trials |",
            "| --- | --- | --- | --- | --- |",
        ]
        lines += [_check_line(ch) for ch in c["checks"]]
        lines.append("")
    for spec in MAP_SPECS:
        lines += [
            f"- `{spec.name}`: {spec.label}. {spec.why} Figures: `fig_{spec.name}.html`, `fig_{spec.name}_error.html`."
        ]
    lines.append("")
    return lines


def _header_lines(report: Report) -> list[str]:
    p = next(iter(report.experiments.values())).config.params
    return [
        "# Reproduction of “An Evaluation of Particle Filters for Contact-SLAM Problems”, section V",
        "",
        f"`csfilter reproduce` {__version__}: {report.trials} trials per experiment, per sweep value and per grid "
        f"cell, seed {report.seed}{' (quick run)' if report.quick else ''}, {p.particles} particles, "
        f"{p.steps} steps of {1e3 * p.dt:g} ms. Wall time {report.wall_time_s:.1f} s "
        f"(engine {report.engine_time_s:.1f} s, {report.particle_steps / max(report.engine_time_s, 1e-9):.3g} "
        "particle-steps/s). The configs are in `config.json` and `configs/`; every number below is "
        "reproducible from them.",
        "",
        *_INTRO,
        "",
    ]


def _summary_lines(report: Report) -> list[str]:
    lines = [
        "## Summary",
        "",
        "| id | figure | checkable statement | verdict at the default | region: holds in | with the bouncing truth "
        "| failing checks |",
        "| --- | --- | --- | --- | --- | --- | --- |",
    ]
    by_id = {c["id"]: c for c in report.claims}
    for cid, fig, reading, verdict, failed in _claims_rows(report):
        c = by_id[cid]
        lines.append(
            f"| {cid} | {fig} | {reading} | **{verdict}** | {region_text(c)} | "
            f"{c.get('bouncing_verdict') or '–'} | {failed or '–'} |"
        )
    return [*lines, ""]


def _values_lines(c: dict[str, Any]) -> list[str]:
    """A claim's measured values per experiment: mean [p10, p90] of each of its metrics per pair."""
    lines = []
    metrics = list(c["metrics"])
    for exp, per in c["values"].items():
        lines += [
            f"Measured, {exp} (mean [p10, p90] over trials):",
            "",
            "| filter/model | " + " | ".join(metrics) + " |",
            "| --- |" + " --- |" * len(metrics),
        ]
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
    return lines


def _claim_lines(report: Report, c: dict[str, Any]) -> list[str]:
    """One claim in detail: the statement, its reading, its region, its checks, values and sweeps."""
    lines = [
        f"### {c['id']} ({c['figure']}): {c['verdict']}",
        "",
        f"> {c['statement']}",
        "",
        f"Read as: {c['reading']}",
        "",
    ]
    if c.get("region"):
        r = c["region"]
        lines += [
            f"Verdict at the default point: **{r['verdict_at_default']}**. Over the σ_ε × bias grid it holds "
            f"in {region_text(c)} of the cells (`regions_{report.grid.spec.name}.html`)."
            + (f" With the bouncing truth: {c['bouncing_verdict']}." if c.get("bouncing_verdict") else ""),
            "",
        ]
    lines += ["| | check | value | 95 % CI | trials |", "| --- | --- | --- | --- | --- |"]
    lines += [_check_line(ch) for ch in c["checks"]]
    lines.append("")
    lines += _values_lines(c)
    for sname in c["sweeps"]:
        if sname in report.sweep_claims and c["id"] in report.sweep_claims[sname]:
            sw = report.sweeps[sname]
            held = report.sweep_claims[sname][c["id"]]
            lines.append(
                f"Dependence on {sw.spec.label} (sweep `{sname}`): "
                + ", ".join(f"{v:g}: {'holds' if h else 'fails'}" for v, h in zip(sw.spec.values, held, strict=True))
                + f" — see `sweep_{sname}.html`."
            )
            lines.append("")
    return lines


def _sweep_lines(report: Report, name: str, sw: Sweep) -> list[str]:
    """One sweep: which claims hold at each value, and its first two metrics per pair."""
    lines = [f"### {sw.spec.label} ({sw.spec.preset}), `sweep_{name}.html`", "", sw.spec.why, ""]
    head = "| claim | " + " | ".join(f"{v:g}" for v in sw.spec.values) + " |"
    lines += [head, "| --- |" + " --- |" * len(sw.spec.values)]
    for cid, held in report.sweep_claims[name].items():
        lines.append(f"| {cid} | " + " | ".join("holds" if h else "fails" for h in held) + " |")
    lines.append("")
    table = sweep_table(sw)
    for metric, _, _ in sw.spec.metrics[:2]:
        lines += [
            f"Mean {metric} ({_metric_label(metric)}):",
            "",
            head.replace("claim", "filter/model"),
            "| --- |" + " --- |" * len(sw.spec.values),
        ]
        for pair, per_value in table[metric].items():
            lines.append(f"| {pair} | " + " | ".join(_fmt(st["mean"], metric) for st in per_value) + " |")  # type: ignore[arg-type]
        lines.append("")
    return lines


def _grid_lines(report: Report) -> list[str]:
    g = report.grid
    lines = [f"## Grid metrics: {g.spec.x_label} × {g.spec.y_label} ({g.spec.preset}), `grid_{g.spec.name}.html`", ""]
    for metric in ("rmse_pos_pre", "acceptable"):
        for pair, grid_cells in grid_table(g, metric).items():
            lines += [
                f"Mean {metric} of {pair} (rows: {g.spec.y_label}; columns: {g.spec.x_label}):",
                "",
                "| bias \\ σ_ε | " + " | ".join(f"{v:g}" for v in g.x_values) + " |",
                "| --- |" + " --- |" * len(g.x_values),
            ]
            for y, grid_row in zip(g.y_values, grid_cells, strict=True):
                lines.append(f"| {y:g} | " + " | ".join(_fmt(cell["mean"], metric) for cell in grid_row) + " |")  # type: ignore[arg-type]
            lines.append("")
    return lines


def write_markdown(report: Report) -> None:
    """``claims.md``."""
    lines = _header_lines(report) + _summary_lines(report) + _finding_lines(report)
    lines += ["## Claims in detail", ""]
    for c in report.claims:
        lines += _claim_lines(report, c)
    lines += _region_lines(report) + _truth_lines(report) + _event_lines(report) + _pjpf_lines(report)
    lines += ["## Sweeps", ""]
    for name, sw in report.sweeps.items():
        lines += _sweep_lines(report, name, sw)
    lines += _grid_lines(report)
    lines += _map_markdown(report)
    lines += ["## Thresholds (fixed before the results)", "", "| name | value | meaning |", "| --- | --- | --- |"]
    lines += [f"| {k} | {v:g} | {m} |" for k, (v, m) in THRESHOLDS.items()]
    lines += ["", "## Derived metrics", ""]
    lines += [f"- `{k}`: {lab}" for k, (_, lab) in DERIVED.items()]
    lines += ["", f"PNG: {report.png_note or 'written next to each HTML figure'}", ""]
    (report.out / "claims.md").write_text("\n".join(lines))
