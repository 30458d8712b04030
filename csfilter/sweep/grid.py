"""The grid: a sweep's document validated and expanded into cells, each named by its config's hash.

See :mod:`csfilter.sweep` for the grid file's format. Every problem is reported with its path
(``grid.K``, ``base.params.mass``, or the first failing cell's coordinates).
"""

from __future__ import annotations

import hashlib
import itertools
import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .._version import __version__
from ..params import MODEL_NAMES, PRESETS, SCHEMA, ConfigError, RunConfig
from ..variants import NAMES

__all__ = [
    "AXIS_FIELDS",
    "DEFAULT_MAX_CELLS",
    "Axis",
    "Cell",
    "Grid",
    "cell_key",
    "cell_work",
    "cells_from_configs",
    "jsonable",
    "parse_grid",
    "value_label",
]

_SPECS = {s.name: s for s in SCHEMA}
# Fields a grid may sweep besides the parameters of the schema.
AXIS_FIELDS: tuple[str, ...] = ("filters", "models", "trials", "seed", "preset")
_GRID_KEYS = ("name", "base", "grid")
_CACHE_FORMAT = 1
DEFAULT_MAX_CELLS = 100_000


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
                    "values": [jsonable(v) for v in a.values],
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
            where = ", ".join(f"{k}={value_label(v)}" for k, v in coords.items())
            raise ConfigError([(_axis_path(p, coords), f"in the cell {where}: {m}") for p, m in e.errors]) from None
        cells.append(Cell(index, coords, cfg, cell_key(cfg)))
    spec = {"name": name, "base": dict(base), "grid": {a.name: raw_axes[a.name] for a in axes}}
    return Grid(name, dict(base), tuple(axes), tuple(cells), spec)


def value_label(v: Any) -> str:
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
            errors.append((f"{path}[{i}]", f"the value {value_label(c)} appears twice"))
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
        allowed = tuple(NAMES) if name == "filters" else MODEL_NAMES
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


def jsonable(v: Any) -> Any:
    return list(v) if isinstance(v, tuple) else v
