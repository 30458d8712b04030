"""What the writers of the reproduction's folder are given: :class:`Report`, and the JSON writer
they share."""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..experiments import Experiment, Grid, Sweep
from ..verdicts import Region, _region_at_default

__all__ = ["Report", "write_json"]


@dataclass
class Report:
    """Everything the writers need: the runs, the judged claims, the findings, the timings."""

    out: Path
    trials: int
    seed: int
    quick: bool
    experiments: dict[str, Experiment]
    sweeps: dict[str, Sweep]
    grid: Grid
    claims: list[dict[str, Any]]
    sweep_claims: dict[str, dict[str, list[bool]]]
    figures: list[dict[str, Any]]
    png_note: str | None
    wall_time_s: float
    engine_time_s: float
    particle_steps: float
    files: list[str] = field(default_factory=list)
    map_experiments: dict[str, Experiment] = field(default_factory=dict)
    map_claims: list[dict[str, Any]] = field(default_factory=list)
    map_rows: list[dict[str, Any]] = field(default_factory=list)
    regions: list[Region] = field(default_factory=list)
    bouncing_claims: dict[str, str] = field(default_factory=dict)
    findings: list[dict[str, Any]] = field(default_factory=list)
    pjpf: dict[str, Any] = field(default_factory=dict)
    truths: dict[str, dict[str, float | None]] = field(default_factory=dict)

    def region_summary(self, cid: str) -> dict[str, Any] | None:
        """verdict at the default point, fraction of the grid where the claim holds (and per window)."""
        if cid not in self.grid.spec.claims:
            return None
        main, at_default = _region_at_default(self.regions, self.grid, cid)
        per_window = {f"{1e3 * r.window:g} ms": r.fraction for r in self.regions if r.claim == cid and r.window}
        n = sum(len(row) for row in main.verdicts)
        return {
            "verdict_at_default": at_default,
            "fraction": main.fraction,
            "cells": n,
            "cells_holding": round(main.fraction * n),
            "fraction_per_window": per_window,
        }


def _json_default(o: Any) -> Any:
    if isinstance(o, np.generic):
        return o.item()
    raise TypeError(type(o).__name__)


def _clean(o: Any) -> Any:
    if isinstance(o, float):
        return o if math.isfinite(o) else None
    if isinstance(o, dict):
        return {k: _clean(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_clean(v) for v in o]
    return o


def write_json(path: Path, doc: Any) -> None:
    """``doc`` as JSON (indented by one, UTF-8 text, NaN and infinities as null)."""
    path.write_text(json.dumps(_clean(doc), indent=1, allow_nan=False, default=_json_default, ensure_ascii=False))
