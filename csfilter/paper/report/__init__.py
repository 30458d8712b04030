"""The reproduction's folder, one writer per file (each takes a finished :class:`Report` and
computes nothing of the science itself):

- :mod:`~csfilter.paper.report.figures`: ``fig3_…`` – ``fig8_…``, the analogues of the paper's
  figures (Plotly HTML, offline; PNG where kaleido can drive a local Chromium), ``sweep_…``,
  ``grid_…``, ``regions_…`` (where each claim holds, the default point ringed) and the mapping figures;
- :mod:`~csfilter.paper.report.config_json`: ``config.json`` and ``configs/*.json``, the exact run
  configs and seeds (each runnable with ``csfilter run configs/<name>.json``), ``results/*.json``
  the per-trial metrics;
- :mod:`~csfilter.paper.report.claims_json`: ``claims.json``, every claim as a checkable statement
  with its metric, the exact check and threshold, the measured values per filter (mean, p10, p90
  over trials), a bootstrap 95 % interval, the verdict at the default and the fraction of the grid
  where it holds; measured findings that are not claims; the event metrics per filter; PJPF's two
  distance readings;
- :mod:`~csfilter.paper.report.claims_md`: ``claims.md``, the same as a page to read;
- :mod:`~csfilter.paper.report.index_html`: ``index.html``, one page linking every figure and
  showing the claims table.

What they share: :class:`Report` and the JSON writer (:mod:`~csfilter.paper.report.model`), and the
tables several of them show (:mod:`~csfilter.paper.report.tables`).
"""

from __future__ import annotations

from .claims_json import claims_document, write_claims
from .claims_md import write_markdown
from .config_json import write_config
from .figures import write_figures
from .index_html import write_index
from .model import Report
from .tables import EVENT_TABLE, map_summary, map_table_rows

__all__ = [
    "EVENT_TABLE",
    "Report",
    "claims_document",
    "map_summary",
    "map_table_rows",
    "write_claims",
    "write_config",
    "write_data",
    "write_figures",
    "write_index",
    "write_markdown",
]


def write_data(report: Report) -> None:
    """``configs/``, ``results/``, ``config.json`` and ``claims.json``; then the folder's file list."""
    write_config(report)
    write_claims(report)
    report.files = sorted(str(p.relative_to(report.out)) for p in report.out.rglob("*") if p.is_file())
