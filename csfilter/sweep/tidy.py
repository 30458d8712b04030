"""The tidy table of a sweep: one row per (cell, filter/model pair) with every metric's summary
over the cell's trials; as CSV (floats exact) and Parquet (with pyarrow)."""

from __future__ import annotations

import csv
import io
import math
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from ..metrics import MAP_METRICS, METRICS
from .cache import atomic_write
from .grid import Grid, jsonable

__all__ = ["STATS", "table", "table_columns", "table_metrics", "write_csv", "write_parquet"]

STATS: tuple[str, ...] = ("mean", "std", "p10", "p50", "p90", "n")


def table_metrics(grid: Grid) -> tuple[str, ...]:
    """The metrics the table holds: every run metric, and the map metrics when some cell
    estimates the wall (empty where a pair has none: the Kalman filter, K of a rigid model)."""
    if any(c.config.estimates_wall for c in grid.cells):
        return (*METRICS, *MAP_METRICS)
    return tuple(METRICS)


def table_columns(grid: Grid) -> list[str]:
    """Column names of :func:`table`: coordinates, filter, model, trials, seed, then each metric's
    (:func:`table_metrics`) mean, std, p10, p50, p90 and n (finite trials)."""
    coords = [a.name for a in grid.axes if a.name not in ("trials", "seed", "filters", "models")]
    cols = ["cell", *coords, "filter", "model", "trials", "seed"]
    for m in table_metrics(grid):
        cols += [f"{m}_{s}" for s in STATS]
    return cols


def table(grid: Grid, records: Sequence[Mapping[str, Any] | None]) -> list[dict[str, Any]]:
    """The tidy table: one row per (cell, filter/model pair) — and one for the Kalman filter when
    it ran — with every metric's mean and spread over the cell's trials (None where undefined)."""
    cols = table_columns(grid)
    coord_names = [c for c in cols[1 : cols.index("filter")]]
    metrics = table_metrics(grid)
    rows: list[dict[str, Any]] = []
    for cell, rec in zip(grid.cells, records, strict=True):
        if rec is None:
            continue
        for pair, stats in rec["metrics"].items():
            f, _, m = pair.partition("/")
            row: dict[str, Any] = {"cell": cell.index}
            for name in coord_names:
                row[name] = jsonable(cell.coords[name])
            row |= {"filter": f, "model": m or None, "trials": cell.config.trials, "seed": cell.config.seed}
            for metric in metrics:
                s = stats.get(metric)
                for st in STATS:
                    row[f"{metric}_{st}"] = None if s is None else s[st]
            rows.append(row)
    return rows


def write_csv(rows: Sequence[Mapping[str, Any]], columns: Sequence[str], path: Path | str | None = None) -> str:
    """The table as CSV text (floats exact, empty where undefined); written to ``path`` if given."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(columns)
    for row in rows:
        w.writerow([_csv_value(row.get(c)) for c in columns])
    text = buf.getvalue()
    if path is not None:
        atomic_write(Path(path), text.encode())
    return text


def _csv_value(v: Any) -> str:
    if v is None:
        return ""
    if isinstance(v, float):
        return repr(v) if math.isfinite(v) else ""
    if isinstance(v, list):
        return "+".join(map(str, v))
    return str(v)


def write_parquet(rows: Sequence[Mapping[str, Any]], columns: Sequence[str], path: Path | str) -> bool:
    """The table as Parquet when pyarrow is installed (True), else nothing (False)."""
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError:
        return False
    data: dict[str, list[Any]] = {c: [] for c in columns}
    for row in rows:
        for c in columns:
            v = row.get(c)
            data[c].append("+".join(v) if isinstance(v, list) else v)
    arrays = {}
    for c, vals in data.items():
        if c.endswith("_n") or c in ("cell", "trials", "seed"):
            arrays[c] = pa.array(vals, pa.int64())
        elif all(v is None or (isinstance(v, (int, float)) and not isinstance(v, bool)) for v in vals):
            arrays[c] = pa.array([None if v is None else float(v) for v in vals], pa.float64())
        else:
            arrays[c] = pa.array([None if v is None else str(v) for v in vals], pa.string())
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp")
    pq.write_table(pa.table(arrays), str(tmp))
    os.replace(tmp, path)
    return True
