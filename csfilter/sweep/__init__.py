"""Parameter sweeps: a grid of run configs ("cells"), each run once and cached by its config hash.

A sweep answers a study's question — which filter, at which noise, bias, stiffness and particle
count, detects contact fastest without false alarms? — with one :class:`~csfilter.params.RunConfig`
per point of a grid. This module is the engine side: it expands a grid, names every cell by the
hash of its full config, runs a cell, caches its record on disk, and turns the records into a
tidy table and Plotly figures, one module per stage: :mod:`~csfilter.sweep.grid` (the grid and
its cells), :mod:`~csfilter.sweep.cells` (running cells: *where* they run is an executor's
concern, by default one after the other in this process; the web app's job system supplies one
that runs each cell as a task on a Dask cluster), :mod:`~csfilter.sweep.cache` (the records on
disk), :mod:`~csfilter.sweep.tidy` (the table) and :mod:`~csfilter.sweep.plots` (its figures). Cells are deterministic
for their config, so a cell's record is the same whichever executor, machine or worker count ran
it. Every name is importable from here; a stage is imported when one of its names is first used,
so importing this package costs nothing (``csfilter --help`` loads it).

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

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from .cache import CellCache, atomic_write
    from .cells import Executor, SweepOutcome, distinct_at_onset, result_from_record, run_cell, run_cells, run_locally
    from .grid import (
        AXIS_FIELDS,
        DEFAULT_MAX_CELLS,
        Axis,
        Cell,
        Grid,
        cell_key,
        cell_work,
        cells_from_configs,
        jsonable,
        parse_grid,
        value_label,
    )
    from .plots import DEFAULT_METRICS, figures, plot_axes
    from .tidy import STATS, table, table_columns, table_metrics, write_csv, write_parquet

    _label = value_label
    _atomic_write = atomic_write
    _DEFAULT_METRICS = DEFAULT_METRICS

__all__ = [
    "AXIS_FIELDS",
    "DEFAULT_MAX_CELLS",
    "DEFAULT_METRICS",
    "STATS",
    "Axis",
    "Cell",
    "CellCache",
    "Executor",
    "Grid",
    "SweepOutcome",
    "atomic_write",
    "cell_key",
    "cell_work",
    "cells_from_configs",
    "distinct_at_onset",
    "figures",
    "jsonable",
    "parse_grid",
    "plot_axes",
    "result_from_record",
    "run_cell",
    "run_cells",
    "run_locally",
    "table",
    "table_columns",
    "table_metrics",
    "value_label",
    "write_csv",
    "write_parquet",
]

_STAGES = {
    "grid": (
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
    ),
    "cells": (
        "Executor",
        "SweepOutcome",
        "distinct_at_onset",
        "result_from_record",
        "run_cell",
        "run_cells",
        "run_locally",
    ),
    "cache": ("CellCache", "atomic_write"),
    "tidy": ("STATS", "table", "table_columns", "table_metrics", "write_csv", "write_parquet"),
    "plots": ("DEFAULT_METRICS", "figures", "plot_axes"),
}
_HOME = {name: stage for stage, names in _STAGES.items() for name in names}
# the names the web app has used so far, under their public names now
_ALIASES = {"_label": "value_label", "_atomic_write": "atomic_write", "_DEFAULT_METRICS": "DEFAULT_METRICS"}


def __getattr__(name: str) -> Any:
    public = _ALIASES.get(name, name)
    stage = _HOME.get(public)
    if stage is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(f"{__name__}.{stage}"), public)
    globals()[name] = value  # once imported, an ordinary attribute
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
