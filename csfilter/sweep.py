"""Parameter sweeps: a grid of run configs ("cells"), each run once and cached by its config hash.

A sweep answers a study's question — which filter, at which noise, bias, stiffness and particle
count, detects contact fastest without false alarms? — with one :class:`~csfilter.params.RunConfig`
per point of a grid. This module is the engine side: it expands a grid, names every cell by the
hash of its full config, runs a cell, caches its record on disk, and turns the records into a
tidy table and Plotly figures. *Where* cells run is not its concern: :func:`run_cells` takes an
executor (by default: one after the other, in this process); the job system of the web app
supplies one that runs each cell as a task on a Dask cluster. Cells are deterministic for their
config, so a cell's record is the same whichever executor, machine or worker count ran it.

Grid file (JSON)::

    {"name": "noise against bias",
     "base": {"preset": "physical-like", "filters": ["nipf", "fspf"], "trials": 20,
              "params": {"steps": 1000}},
     "grid": {"input_noise": {"log": [0.25, 4], "num": 5},
              "ft_bias": {"lin": [0, 2], "num": 5},
              "models": ["rigid", "compliant"],
              "seed": [0, 1]}}

- ``base`` is a run config as ``csfilter run`` takes it (every key optional).
- ``grid`` names the swept fields, in order (the last varies fastest): any parameter of the
  schema, or ``filters``, ``models`` (a name or a list of names per value), ``trials``, ``seed``,
  ``preset`` (``wall`` is the wall's position, a parameter; ``"wall": "estimated"`` in ``base``
  estimates it). Values are a list, or a range ``{"lin": [lo, hi], "num": n}`` /
  ``{"log": [lo, hi], "num": n}`` (values rounded to 12 significant digits; whole-number fields
  to whole numbers).
- Cells record metrics only (``traces`` is ``"none"``); each cell's record is what
  ``csfilter run --traces none`` writes for its config (with the map metrics where the wall is
  estimated: the table then has their columns too).

Cache: ``DIR/cells/<key>.json``, key = SHA-256 of the canonical JSON of the csfilter version and
the cell's full config. An entry is written to a temporary file and renamed into place, so a
killed process leaves either a whole entry or none, and two writers of the same cell write the
same bytes to the same name.
"""

from __future__ import annotations

import csv
import dataclasses
import hashlib
import io
import itertools
import json
import math
import os
import tempfile
import time
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ._types import F64
from ._version import __version__
from .metrics import KALMAN_METRICS, MAP_METRICS, METRICS
from .params import FILTER_NAMES, MODEL_NAMES, PRESETS, SCHEMA, ConfigError, RunConfig
from .runner import RunResult, Stepper

__all__ = [
    "AXIS_FIELDS",
    "STATS",
    "Axis",
    "Cell",
    "CellCache",
    "Executor",
    "Grid",
    "SweepOutcome",
    "cell_key",
    "cell_work",
    "cells_from_configs",
    "distinct_at_onset",
    "figures",
    "parse_grid",
    "result_from_record",
    "run_cell",
    "run_cells",
    "run_locally",
    "table",
    "table_columns",
    "table_metrics",
    "write_csv",
    "write_parquet",
]

_SPECS = {s.name: s for s in SCHEMA}
# Fields a grid may sweep besides the parameters of the schema.
AXIS_FIELDS: tuple[str, ...] = ("filters", "models", "trials", "seed", "preset")
STATS: tuple[str, ...] = ("mean", "std", "p10", "p50", "p90", "n")
_GRID_KEYS = ("name", "base", "grid")
_CACHE_FORMAT = 1
DEFAULT_MAX_CELLS = 100_000


# --------------------------------------------------------------------------- the grid
@dataclass(frozen=True)
class Axis:
    """One swept field and its values, in order (a ``filters``/``models`` value is a tuple of names)."""

    name: str
    values: tuple[Any, ...]

    @property
    def numeric(self) -> bool:
        return (self.name in _SPECS and _SPECS[self.name].kind != "choice") or self.name in ("trials", "seed")

    @property
    def log(self) -> bool:
        """Whether the values read best on a log axis (a log range, or a log-scaled parameter)."""
        spec = _SPECS.get(self.name)
        vals = [float(v) for v in self.values] if self.numeric else []
        return bool(spec is not None and spec.scale == "log" and vals and min(vals) > 0)

    def label(self, value: Any) -> str:
        """A value as text (a table cell, an axis tick)."""
        if isinstance(value, tuple):
            return "+".join(value)
        return f"{value:g}" if isinstance(value, float) else str(value)

    @property
    def title(self) -> str:
        spec = _SPECS.get(self.name)
        if spec is None:
            return self.name
        return f"{spec.label} ({spec.unit})" if spec.unit else spec.label


@dataclass(frozen=True)
class Cell:
    """One point of a grid: its position, its coordinates (axis → value) and its run config.

    count_distinct : the record also holds SIR's particle diversity just before the true onset
    (:func:`distinct_at_onset`; the reproduction's grid reads it).
    keep_traces : the cell runs with its config's traces and its record carries them, as the
    engine's arrays, under ``trace_arrays`` (exact, for a caller in memory — the reproduction's
    figures —, not JSON: such a record is never written to a :class:`CellCache`).
    """

    index: int
    coords: Mapping[str, Any]
    config: RunConfig
    key: str
    count_distinct: bool = False
    keep_traces: bool = False

    @property
    def work(self) -> float:
        return cell_work(self.config)


@dataclass(frozen=True)
class Grid:
    """A validated sweep: the base config, the axes and every cell (in axis order, last fastest)."""

    name: str
    base: Mapping[str, Any]
    axes: tuple[Axis, ...]
    cells: tuple[Cell, ...]
    spec: Mapping[str, Any] = field(default_factory=dict)

    @property
    def work(self) -> float:
        """Particle-steps of all cells."""
        return float(sum(c.work for c in self.cells))

    def to_dict(self) -> dict[str, Any]:
        """The grid as given (``parse_grid`` of it gives the same cells)."""
        return dict(self.spec)

    def describe(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "cells": len(self.cells),
            "particle_steps": self.work,
            "axes": [
                {
                    "name": a.name,
                    "title": a.title,
                    "values": [_jsonable(v) for v in a.values],
                    "numeric": a.numeric,
                    "log": a.log,
                }
                for a in self.axes
            ],
        }


def cell_key(config: RunConfig, count_distinct: bool = False) -> str:
    """SHA-256 (hex) of the csfilter version and the full config (and of what else the record
    holds): the name of a cell's record."""
    doc: dict[str, Any] = {"cell_format": _CACHE_FORMAT, "csfilter": __version__, "config": config.to_dict()}
    if count_distinct:
        doc["distinct_at_onset"] = True
    text = json.dumps(doc, sort_keys=True, separators=(",", ":"), allow_nan=False)
    return hashlib.sha256(text.encode()).hexdigest()


def cell_work(config: RunConfig) -> float:
    """particles × steps × trials × (filter, model) pairs (:meth:`RunConfig.work`)."""
    return config.work()


def cells_from_configs(
    configs: Sequence[RunConfig],
    coords: Sequence[Mapping[str, Any]] | None = None,
    *,
    count_distinct: bool = False,
    keep_traces: bool = False,
) -> list[Cell]:
    """Cells for explicit configs, e.g. a sweep whose fields are linked: traces set to ``"none"``
    unless ``keep_traces``; with ``count_distinct`` each record also holds :func:`distinct_at_onset`
    (see :class:`Cell`)."""
    out = []
    for i, cfg in enumerate(configs):
        c = cfg if keep_traces or cfg.traces == "none" else cfg.replace(traces="none")
        out.append(
            Cell(
                i,
                dict(coords[i]) if coords is not None else {},
                c,
                cell_key(c, count_distinct),
                count_distinct,
                keep_traces and c.traces != "none",
            )
        )
    return out


def parse_grid(doc: Any, *, max_cells: int = DEFAULT_MAX_CELLS) -> Grid:
    """Validate a grid document (see the module docstring) and expand it into cells.

    Raises :class:`~csfilter.params.ConfigError` listing every problem with its path (``grid.K``,
    ``base.params.mass``, or the first failing cell's coordinates).
    """
    if not isinstance(doc, Mapping):
        raise ConfigError([("", f"expected a JSON object with 'base' and 'grid', got {type(doc).__name__}")])
    errors: list[tuple[str, str]] = [
        (str(k), f"unknown field; allowed: {', '.join(_GRID_KEYS)}") for k in doc if k not in _GRID_KEYS
    ]
    name = doc.get("name", "sweep")
    if not isinstance(name, str) or len(name) > 200:
        errors.append(("name", "expected a text of at most 200 characters"))
        name = "sweep"
    base = doc.get("base", {})
    if not isinstance(base, Mapping):
        errors.append(("base", f"expected an object (a run config), got {type(base).__name__}"))
        base = {}
    raw_axes = doc.get("grid")
    if not isinstance(raw_axes, Mapping) or not raw_axes:
        errors.append(
            (
                "grid",
                "expected a non-empty object: swept field → list of values or a range "
                '{"lin"|"log": [lo, hi], "num": n}',
            )
        )
        raw_axes = {}
    axes: list[Axis] = []
    for key, raw in raw_axes.items():
        axis = _parse_axis(str(key), raw, errors)
        if axis is not None:
            axes.append(axis)
    if not errors:
        try:
            base_cfg = RunConfig.from_dict(base)
        except ConfigError as e:
            errors.extend((f"base.{p}" if p else "base", m) for p, m in e.errors)
        else:
            del base_cfg
    count = math.prod(len(a.values) for a in axes) if axes else 0
    if not errors and count > max_cells:
        errors.append(
            ("grid", f"{' × '.join(str(len(a.values)) for a in axes)} = {count} cells; the limit is {max_cells}")
        )
    if errors:
        raise ConfigError(errors)
    cells: list[Cell] = []
    for index, combo in enumerate(itertools.product(*(a.values for a in axes))):
        coords = {a.name: v for a, v in zip(axes, combo, strict=True)}
        d = _cell_dict(base, coords)
        try:
            cfg = RunConfig.from_dict(d)
        except ConfigError as e:
            where = ", ".join(f"{k}={_label(v)}" for k, v in coords.items())
            raise ConfigError([(_axis_path(p, coords), f"in the cell {where}: {m}") for p, m in e.errors]) from None
        cells.append(Cell(index, coords, cfg, cell_key(cfg)))
    spec = {"name": name, "base": dict(base), "grid": {a.name: raw_axes[a.name] for a in axes}}
    return Grid(name, dict(base), tuple(axes), tuple(cells), spec)


def _label(v: Any) -> str:
    if isinstance(v, tuple):
        return "+".join(v)
    return f"{v:g}" if isinstance(v, float) else str(v)


def _axis_path(path: str, coords: Mapping[str, Any]) -> str:
    """A config error's path, pointed at the axis that set the field when one did."""
    head = path.split(".")[-1].split("[")[0]
    if head in coords:
        return f"grid.{head}"
    return f"base.{path}" if path else "base"


def _cell_dict(base: Mapping[str, Any], coords: Mapping[str, Any]) -> dict[str, Any]:
    d: dict[str, Any] = {k: v for k, v in base.items()}
    params = dict(d.get("params", {}) or {})
    for name, value in coords.items():
        if name in _SPECS:
            params[name] = value
        elif name in ("filters", "models"):
            d[name] = list(value)
        else:
            d[name] = value
    d["params"] = params
    d["traces"] = "none"
    return d


def _parse_axis(name: str, raw: Any, errors: list[tuple[str, str]]) -> Axis | None:
    path = f"grid.{name}"
    if name not in _SPECS and name not in AXIS_FIELDS:
        errors.append(
            (
                path,
                f"unknown field; a grid sweeps parameters of the schema or {', '.join(AXIS_FIELDS)} "
                "(see `csfilter schema`)",
            )
        )
        return None
    if isinstance(raw, Mapping):
        values = _range(path, raw, errors)
        if values is None:
            return None
    elif isinstance(raw, list) and raw:
        values = list(raw)
    else:
        errors.append((path, 'expected a non-empty list of values or a range {"lin"|"log": [lo, hi], "num": n}'))
        return None
    out: list[Any] = []
    for i, v in enumerate(values):
        c = _coerce(name, v, f"{path}[{i}]", errors)
        if c is None:
            continue
        if c in out:
            errors.append((f"{path}[{i}]", f"the value {_label(c)} appears twice"))
            continue
        out.append(c)
    return Axis(name, tuple(out)) if out and len(out) == len(values) else None


def _range(path: str, raw: Mapping[str, Any], errors: list[tuple[str, str]]) -> list[Any] | None:
    kinds = [k for k in ("lin", "log") if k in raw]
    extra = [k for k in raw if k not in ("lin", "log", "num")]
    ends = raw.get(kinds[0]) if len(kinds) == 1 else None
    num = raw.get("num")
    if len(kinds) != 1 or extra or not isinstance(ends, list) or len(ends) != 2 or not all(_is_number(x) for x in ends):
        errors.append(
            (
                path,
                'a range is {"lin": [lo, hi], "num": n} or {"log": [lo, hi], "num": n} with finite numbers lo and hi',
            )
        )
        return None
    if not (isinstance(num, int) and not isinstance(num, bool) and 1 <= num <= DEFAULT_MAX_CELLS):
        errors.append((f"{path}.num", f"got {num!r}; expected a whole number of values in [1, {DEFAULT_MAX_CELLS}]"))
        return None
    lo, hi = float(ends[0]), float(ends[1])
    if kinds[0] == "log":
        if lo <= 0 or hi <= 0:
            errors.append((f"{path}.log", f"got [{lo:g}, {hi:g}]; a log range needs both ends > 0"))
            return None
        vals = np.geomspace(lo, hi, num) if num > 1 else np.array([lo])
    else:
        vals = np.linspace(lo, hi, num) if num > 1 else np.array([lo])
    # 12 significant digits: a log range from 0.25 to 4 holds 2, not 1.9999999999999996
    return [float(f"{x:.12g}") for x in vals]


def _is_number(x: Any) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)


def _coerce(name: str, v: Any, path: str, errors: list[tuple[str, str]]) -> Any:
    if name in ("filters", "models"):
        allowed = FILTER_NAMES if name == "filters" else MODEL_NAMES
        names = [v] if isinstance(v, str) else v
        if not isinstance(names, list) or not names or not all(isinstance(n, str) and n in allowed for n in names):
            errors.append((path, f"got {v!r}; expected a name or a non-empty list of names from {', '.join(allowed)}"))
            return None
        return tuple(dict.fromkeys(names))
    if name == "preset":
        if not isinstance(v, str) or v not in PRESETS:
            errors.append((path, f"got {v!r}; allowed: {', '.join(PRESETS)}"))
            return None
        return v
    spec = _SPECS.get(name)
    if spec is not None and spec.kind == "choice":
        if not isinstance(v, str) or v not in spec.choices:
            errors.append((path, f"got {v!r}; allowed: {', '.join(spec.choices)}"))
            return None
        return v
    if not _is_number(v):
        errors.append((path, f"expected a finite number, got {v!r}"))
        return None
    whole = name in ("trials", "seed") or (spec is not None and spec.kind == "int")
    if whole:
        return round(v)
    return float(v)


def _jsonable(v: Any) -> Any:
    return list(v) if isinstance(v, tuple) else v


# --------------------------------------------------------------------------- running a cell
def run_cell(
    config: RunConfig,
    *,
    should_stop: Callable[[], bool] | None = None,
    progress: Callable[[float], None] | None = None,
    count_distinct: bool = False,
    keep_traces: bool = False,
) -> dict[str, Any]:
    """Run one cell and return its record: ``RunResult.to_json()`` (metrics only) plus ``key``
    and ``particle_steps`` (and ``distinct_at_onset`` with ``count_distinct``; ``trace_arrays``
    with ``keep_traces``, see :class:`Cell`). Raises :class:`~csfilter.runner.Cancelled` if
    ``should_stop`` says so."""
    cfg = config if keep_traces or config.traces == "none" else config.replace(traces="none")
    t0 = time.perf_counter()
    diversity = distinct_at_onset(cfg) if count_distinct else None
    result = Stepper(cfg).run(progress=progress, should_stop=should_stop)
    doc = dataclasses.replace(result, traces={}).to_json()  # the record's JSON part: metrics only
    if keep_traces and result.traces:
        doc["trace_arrays"] = result.traces
    doc["key"] = cell_key(cfg, count_distinct)
    doc["particle_steps"] = cell_work(cfg)
    if diversity is not None:
        doc["distinct_at_onset"] = {pair: {k: v.tolist() for k, v in d.items()} for pair, d in diversity.items()}
    doc["cell_s"] = time.perf_counter() - t0  # wall time of the whole cell, set-up included
    return doc


def distinct_at_onset(config: RunConfig) -> dict[str, dict[str, F64]]:
    """SIR's particle diversity on the last row before the true onset, per SIR pair ("sir/rigid"):
    ``distinct`` (distinct particle states) and ``lineages`` (initial particles that still have a
    descendant), each (trials,). Empty without SIR or without an onset after row 1.

    A second, SIR-only session (each pair has its own random streams, so SIR's particles are those
    of the full run) stops on that row. SIR's transition is deterministic, so copies made by
    resampling never separate again. A state is (x, v, δ_prev): particles pinned at a rigid wall
    share x but are counted once only if their whole state agrees.
    """
    from .scenario import simulate

    onset = simulate(config.params, 1, config.seed).onset_row
    if onset is None or onset <= 1 or "sir" not in config.filters:
        return {}
    sir = Stepper(config.replace(filters=["sir"], kalman=False, traces="none"))
    sir.advance(onset - 1)
    out: dict[str, dict[str, F64]] = {}
    for (f, m), pf in sir.filters.items():
        states = np.stack([pf.x, pf.v, pf.penetration_prev], axis=-1)
        out[f"{f}/{m}"] = {
            "distinct": np.array([float(np.unique(states[i], axis=0).shape[0]) for i in range(pf.trials)]),
            "lineages": np.array([float(np.unique(pf.lineage[i]).size) for i in range(pf.trials)]),
        }
    return out


def result_from_record(record: Mapping[str, Any]) -> RunResult:
    """The :class:`~csfilter.runner.RunResult` that a cell's record was made from (with its traces
    where the record carries them): ``result_from_record(r).to_json()`` equals ``r`` (every
    per-trial value round-trips exactly)."""
    cfg = RunConfig.from_dict(record["config"])
    sc = record["scenario"]

    def arr(values: Sequence[float | None]) -> F64:
        return np.array([math.nan if v is None else float(v) for v in values], np.float64)

    metrics = {}
    for f, m in cfg.pairs:
        metrics[(f, m)] = {k: arr(v) for k, v in record["per_trial"][f"{f}/{m}"].items()}
    kalman = record["per_trial"].get("kalman")
    baselines = record.get("baselines", {})
    return RunResult(
        config=cfg,
        source=str(sc["source"]),
        steps_done=int(sc["steps"]),
        dt=float(sc["dt"]),
        trials=int(sc["trials"]),
        onset_time=sc["onset_time"],
        has_truth=bool(sc["has_truth"]),
        has_contact=bool(sc["has_contact"]),
        metrics=metrics,
        kalman_metrics=None if kalman is None else {k: arr(v) for k, v in kalman.items()},
        traces=record.get("trace_arrays") or {},
        elapsed_s=float(record["elapsed_s"]),
        baseline_metrics={
            n: {k: arr(v) for k, v in record["per_trial"][n].items()} for n in baselines.get("names", [])
        },
        baselines=baselines,
        scores=record.get("scores", {}),
    )


# --------------------------------------------------------------------------- executing cells
# An executor runs cells and yields (cell, record) as each finishes, in any order; a failed cell
# yields (cell, the exception). It must run every cell it is given exactly once to completion.
Executor = Callable[[Sequence[Cell]], Iterable[tuple[Cell, "dict[str, Any] | BaseException"]]]


def run_locally(cells: Sequence[Cell]) -> Iterator[tuple[Cell, dict[str, Any] | BaseException]]:
    """The default executor: every cell in turn, in this process."""
    for c in cells:
        try:
            yield c, run_cell(c.config, count_distinct=c.count_distinct, keep_traces=c.keep_traces)
        except Exception as e:  # one bad cell does not lose the others
            yield c, e


class CellCache:
    """Cell records on disk, ``root/cells/<key>.json``; each written atomically (temp + rename)."""

    def __init__(self, root: Path | str):
        self.root = Path(root)
        self.dir = self.root / "cells"

    def path(self, key: str) -> Path:
        return self.dir / f"{key}.json"

    def get(self, cell: Cell) -> dict[str, Any] | None:
        """The cached record of ``cell``, or None (absent, unreadable, or for another config)."""
        try:
            doc = json.loads(self.path(cell.key).read_text())
        except (OSError, ValueError):
            return None
        if not isinstance(doc, dict) or doc.get("key") != cell.key or doc.get("config") != cell.config.to_dict():
            return None
        return doc

    def put(self, record: Mapping[str, Any]) -> Path:
        key = str(record["key"])
        self.dir.mkdir(parents=True, exist_ok=True)
        text = json.dumps(record, allow_nan=False, separators=(",", ":"))
        fd, tmp = tempfile.mkstemp(prefix=f".{key[:16]}.", suffix=".tmp", dir=self.dir)
        try:
            with os.fdopen(fd, "w") as f:
                f.write(text)
                f.flush()
                os.fsync(f.fileno())
            os.replace(tmp, self.path(key))
        except BaseException:
            with _suppress():
                os.unlink(tmp)
            raise
        return self.path(key)

    def keys(self) -> list[str]:
        """Keys of every complete entry (temporary files are not entries)."""
        if not self.dir.is_dir():
            return []
        return sorted(p.stem for p in self.dir.glob("*.json"))


class _suppress:
    def __enter__(self) -> None:
        return None

    def __exit__(self, *exc: object) -> bool:
        return True


@dataclass
class SweepOutcome:
    """What :func:`run_cells` did: a record (or an error) per cell, in cell order."""

    records: list[dict[str, Any] | None]
    errors: dict[int, str]
    cached: int
    computed: int
    elapsed_s: float

    @property
    def complete(self) -> bool:
        return not self.errors and all(r is not None for r in self.records)


def run_cells(
    cells: Sequence[Cell],
    *,
    execute: Executor | None = None,
    cache: CellCache | None = None,
    on_record: Callable[[Cell, dict[str, Any] | None, str | None, bool], None] | None = None,
) -> SweepOutcome:
    """Every cell's record: from ``cache`` where present, else computed by ``execute`` (default
    :func:`run_locally`) and written to ``cache`` as it arrives. ``on_record(cell, record, error,
    cached)`` is called once per cell. A cell that several cells share (the same key) runs once."""
    t0 = time.perf_counter()
    records: list[dict[str, Any] | None] = [None] * len(cells)
    errors: dict[int, str] = {}
    todo: dict[str, list[int]] = {}  # key → positions in ``cells`` of the cells with that config
    cached = 0
    for i, c in enumerate(cells):
        hit = cache.get(c) if cache is not None and not c.keep_traces else None
        if hit is not None:
            records[i] = hit
            cached += 1
            if on_record is not None:
                on_record(c, hit, None, True)
        else:
            todo.setdefault(c.key, []).append(i)
    computed = 0
    runner = execute or run_locally
    for cell, rec in runner([cells[group[0]] for group in todo.values()]):
        for i in todo.get(cell.key, []):
            c = cells[i]
            if isinstance(rec, BaseException):
                errors[i] = f"{type(rec).__name__}: {rec}"
                if on_record is not None:
                    on_record(c, None, errors[i], False)
                continue
            records[i] = rec
            if on_record is not None:
                on_record(c, rec, None, False)
        if not isinstance(rec, BaseException):
            computed += 1
            if cache is not None and "trace_arrays" not in rec:
                cache.put(rec)
    return SweepOutcome(records, errors, cached, computed, time.perf_counter() - t0)


# --------------------------------------------------------------------------- the table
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
                row[name] = _jsonable(cell.coords[name])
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
        _atomic_write(Path(path), text.encode())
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


def _atomic_write(path: Path, data: bytes) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_bytes(data)
    os.replace(tmp, path)


# --------------------------------------------------------------------------- figures
_DEFAULT_METRICS = ("detection_delay", "false_alarm", "post_confidence", "rmse_pos_pre")


def plot_axes(grid: Grid, x: str | None = None, y: str | None = None) -> tuple[Axis | None, Axis | None]:
    """The axes to plot over: the given names, else the first two swept fields with more than one
    value (``seed`` is never an axis: figures average over seeds, the replicates)."""
    by_name = {a.name: a for a in grid.axes}
    for n in (x, y):
        if n is not None and n not in by_name:
            raise ConfigError([("plot", f"{n!r} is not a swept field; swept: {', '.join(by_name) or 'none'}")])
    for n in (x, y):
        if n is not None and (not by_name[n].numeric or n == "seed"):
            raise ConfigError(
                [
                    (
                        "plot",
                        f"{n!r} cannot be a plot axis: plots are over numeric fields other than "
                        "seed (the replicates, averaged over)",
                    )
                ]
            )
    free = [a for a in grid.axes if len(a.values) > 1 and a.numeric and a.name != "seed"]
    ax = by_name[x] if x is not None else (free[0] if free else None)
    rest = [a for a in free if a is not ax]
    ay = by_name[y] if y is not None else (rest[0] if rest and x is None else None)
    if ax is not None and ay is not None and ax.name == ay.name:
        raise ConfigError([("plot", "x and y must be different fields")])
    return ax, ay


def _facets(grid: Grid, used: set[str]) -> list[dict[str, Any]]:
    """Every combination of the swept fields not plotted and not averaged (seed)."""
    others = [a for a in grid.axes if a.name not in used and a.name != "seed" and len(a.values) > 1]
    return [
        dict(zip([a.name for a in others], combo, strict=True))
        for combo in itertools.product(*(a.values for a in others))
    ] or [{}]


def _mean_over_seeds(
    grid: Grid, rows: Sequence[Mapping[str, Any]], metric: str, where: Mapping[str, Any], pair: tuple[str, str | None]
) -> float:
    vals = []
    for r in rows:
        cell = grid.cells[r["cell"]]
        if (r["filter"], r["model"]) != pair or any(cell.coords.get(k) != v for k, v in where.items()):
            continue
        v = r.get(f"{metric}_mean")
        if v is not None:
            vals.append(float(v))
    return float(np.mean(vals)) if vals else math.nan


def figures(
    grid: Grid,
    rows: Sequence[Mapping[str, Any]],
    *,
    metrics: Sequence[str] = _DEFAULT_METRICS,
    x: str | None = None,
    y: str | None = None,
    max_panels: int = 24,
) -> list[tuple[str, Any]]:
    """Plotly figures (name, figure): for each metric a heatmap over two swept fields (one panel
    per filter/model and per combination of the other swept fields), or lines over one field.
    Values are the cell means over trials, averaged over seeds when seed is swept."""
    import plotly.graph_objects as go

    from .plotting import grid_figure
    from .style import COLORS, DASH, LABELS

    known = {**METRICS, **MAP_METRICS} if len(table_metrics(grid)) > len(METRICS) else dict(METRICS)
    for m in metrics:
        if m not in known:
            raise ConfigError([("metric", f"unknown metric {m!r}; allowed: {', '.join(known)}")])
    ax, ay = plot_axes(grid, x, y)
    if ax is None:
        return []
    pairs = list(dict.fromkeys((r["filter"], r["model"]) for r in rows))
    facets = _facets(grid, {ax.name} | ({ay.name} if ay is not None else set()))
    seeds = next((len(a.values) for a in grid.axes if a.name == "seed"), 1)
    note = f"cell means over {grid.cells[0].config.trials if grid.cells else 0} trials"
    note += f", averaged over {seeds} seeds" if seeds > 1 else ""
    out: list[tuple[str, Any]] = []
    for metric in metrics:
        unit, label = known[metric]
        usable = [p for p in pairs if p[0] != "kalman" or metric in KALMAN_METRICS]
        # of those, the lanes that have the metric somewhere, if any does (a threshold detector has
        # no tracking metrics)
        usable = [
            p
            for p in usable
            if any((r["filter"], r["model"]) == p and r.get(f"{metric}_mean") is not None for r in rows)
        ] or usable
        if ay is not None:
            panels = []
            for facet in facets:
                for pair in usable:
                    z = np.array(
                        [
                            [
                                _mean_over_seeds(grid, rows, metric, {**facet, ax.name: xv, ay.name: yv}, pair)
                                for xv in ax.values
                            ]
                            for yv in ay.values
                        ]
                    )
                    title = _pair_title(pair, LABELS) + "".join(f", {k}={_label(v)}" for k, v in facet.items())
                    panels.append((title, z))
            panels = panels[:max_panels]
            finite = np.concatenate([p[1][np.isfinite(p[1])] for p in panels]) if panels else np.array([])
            zmin = float(finite.min()) if finite.size else 0.0
            zmax = float(finite.max()) if finite.size else 1.0
            scale = (
                "RdYlGn_r"
                if metric in ("detection_delay", "false_alarm", "false_alarm_lead", "brier", "drops")
                or metric.startswith("rmse")
                else "Viridis"
            )
            fig = grid_figure(
                ax.title,
                [_tick(v) for v in ax.values],
                ay.title,
                [_tick(v) for v in ay.values],
                [(t, z, ".3g", scale, zmin, zmax) for t, z in panels],
                f"{grid.name}: {label}" + (f" ({unit})" if unit else ""),
                note,
            )
            out.append((f"heatmap_{metric}", fig))
        else:
            fig = go.Figure()
            xs = [float(v) if ax.numeric else _label(v) for v in ax.values]
            for facet in facets:
                for pair in usable:
                    ys = [_mean_over_seeds(grid, rows, metric, {**facet, ax.name: xv}, pair) for xv in ax.values]
                    f, m = pair
                    name = _pair_title(pair, LABELS) + "".join(f", {k}={_label(v)}" for k, v in facet.items())
                    fig.add_trace(
                        go.Scatter(
                            x=xs,
                            y=ys,
                            mode="lines+markers",
                            name=name,
                            line={"color": COLORS.get(f, "#333"), "dash": DASH.get(m or "", "solid")},
                        )
                    )
            fig.update_layout(
                title={"text": f"{grid.name}: {label}<br><sup>{note}</sup>", "x": 0.01},
                template="plotly_white",
                width=1100,
                height=620,
                xaxis={"title": ax.title, "type": "log" if ax.log else ("linear" if ax.numeric else "category")},
                yaxis={"title": f"{label}" + (f" ({unit})" if unit else "")},
            )
            out.append((f"lines_{metric}", fig))
    return out


def _tick(v: Any) -> float:
    return float(v)


def _pair_title(pair: tuple[str, str | None], labels: Mapping[str, str]) -> str:
    f, m = pair
    return labels.get(f, f) + (f" ({m})" if m else "")
