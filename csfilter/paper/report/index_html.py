"""``index.html``: one page linking every figure, with the claims table, the findings, the mapping
experiments and the sweeps (offline: no script, one inline style sheet)."""

from __future__ import annotations

import html

from ..._version import __version__
from ...style import COLORS, LABELS
from ...variants import PAPER_FILTERS
from ..claims import _fmt
from ..experiments import MAP_PRIOR_OFFSET, MAP_PRIOR_STD
from .model import Report
from .tables import map_summary, region_text

__all__ = ["write_index"]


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


def write_index(report: Report) -> None:
    e = html.escape
    e0 = next(iter(report.experiments.values()))
    key = "".join(
        f'<span><i class="sw" style="background:{COLORS[f]}"></i>{LABELS[f]}</span>' for f in (*PAPER_FILTERS, "kalman")
    )
    key += (
        f'<span><i class="sw" style="background:{COLORS["onset"]}"></i>true contact onset</span>'
        "<span>solid: rigid model · dashed: compliant · dotted: single run (trial 0)</span>"
    )
    rows = []
    for c in report.claims:
        failed = "<br>".join(e(f) for f in c["failed_checks"][:4])
        if len(c["failed_checks"]) > 4:
            failed += f"<br>… {len(c['failed_checks']) - 4} more"
        bounce = c.get("bouncing_verdict")
        bounce_td = f'<td class="{_verdict_class(bounce)}">{e(bounce)}</td>' if bounce else "<td>–</td>"
        rows.append(
            f"<tr><td>{e(c['id'])}</td><td>{e(c['figure'])}</td><td>{e(c['statement'])}</td>"
            f'<td>{e(c["reading"])}</td><td class="{_verdict_class(c["verdict"])}">{e(c["verdict"])}</td>'
            f'<td>{e(region_text(c))}</td>{bounce_td}<td class="small">{failed or "–"}</td></tr>'
        )
    cards = []
    for f in report.figures:
        img = f'<a href="{e(f["file"])}"><img src="{e(f["png"])}" alt="{e(f["title"])}"></a>' if f["png"] else ""
        cards.append(
            f'<div class="card"><b>{e(f["paper_figure"])}</b>: <a href="{e(f["file"])}">{e(f["title"])}</a>{img}</div>'
        )
    sweeps = []
    for name, sw in report.sweeps.items():
        head = "".join(f"<th>{v:g}</th>" for v in sw.spec.values)
        body = "".join(
            f"<tr><td>{e(cid)}</td>"
            + "".join(f'<td class="{"holds" if h else "fails"}">{"holds" if h else "fails"}</td>' for h in held)
            + "</tr>"
            for cid, held in report.sweep_claims[name].items()
        )
        sweeps.append(
            f'<h3><a href="sweep_{e(name)}.html">{e(sw.spec.label)}</a> ({e(sw.spec.preset)})</h3>'
            f'<p class="small">{e(sw.spec.why)}</p><table><tr><th>claim</th>{head}</tr>{body}</table>'
        )
    p = e0.config.params
    findings = "".join(f"<h3>{e(f['id'])}: {e(f['title'])}</h3><p>{e(f['statement'])}</p>" for f in report.findings)
    page = f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>csfilter: reproduction of the paper's section V</title>
<meta name="viewport" content="width=device-width, initial-scale=1"><style>{_CSS}</style></head><body>
<h1>Reproduction: An Evaluation of Particle Filters for Contact-SLAM Problems</h1>
<p>{report.trials} trials per experiment{" (quick run)" if report.quick else ""}, seed {report.seed},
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
{"".join(rows)}</table>
{findings}
{_map_index(report)}
<h2>Figures</h2><div class="grid">{"".join(cards)}</div>
<p class="small">PNG: {e(report.png_note or "rendered with kaleido")}</p>
<h2>Parameter sweeps</h2>{"".join(sweeps)}
</body></html>
"""
    (report.out / "index.html").write_text(page)


def _map_index(report: Report) -> str:
    if not report.map_rows:
        return ""
    e = html.escape
    claims = "".join(
        f"<tr><td>{e(c['id'])}</td><td>{e(c['statement'])}</td><td>{e(c['reading'])}</td>"
        f'<td class="{_verdict_class(c["verdict"])}">{e(c["verdict"])}</td>'
        f'<td class="small">{"<br>".join(e(f) for f in c["failed_checks"][:4]) or "–"}</td></tr>'
        for c in report.map_claims
    )
    rows = "".join(
        f"<tr><td>{e(r['experiment'])}</td><td>{e(r['pair'])}</td><td>{r['particles']}</td>"
        f"<td>{e(_fmt(r['wall_error'], 'wall_error'))}</td><td>{r['wall_cover50']:.2f}</td>"
        f"<td>{r['wall_cover90']:.2f}</td><td>{r['wall_converged']:.2f}</td>"
        f'<td class="{"holds" if r["verdict"] == "maps well" else ("marginal" if r["verdict"].startswith("accurate") else "fails")}">'
        f"{e(r['verdict'])}</td></tr>"
        for r in report.map_rows
    )
    sentences = "".join(f"<li>{e(x)}</li>" for x in map_summary(report.map_rows))
    return (
        f'<h2>Mapping: the wall estimated (not in the paper)</h2><p class="small">Prior '
        f"{1e3 * MAP_PRIOR_OFFSET:g} mm too far, ± {1e3 * MAP_PRIOR_STD:g} mm. Figures: "
        '<code>fig_map_*.html</code>; details in <a href="claims.md">claims.md</a>.</p><ul>'
        + sentences
        + "</ul><table><tr><th>id</th><th>finding</th><th>checked as</th><th>verdict</th><th>failing checks</th>"
        f"</tr>{claims}</table><table><tr><th>experiment</th><th>filter/model</th><th>N</th><th>mean error</th>"
        "<th>50 % coverage</th><th>90 % coverage</th><th>converged</th><th>verdict</th></tr>" + rows + "</table>"
    )
