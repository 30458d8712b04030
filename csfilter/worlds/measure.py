"""Figures of the MuJoCo worlds: a trial's truth in numbers, what a world costs, how much its
truth depends on MuJoCo's contact parameters. ``csfilter simulate`` prints them
(``--bench``, ``--sensitivity``; the summary of a written log).

- :func:`summary`: one trial's events and contact figures (onset, impact speed, peak and settled
  contact force, deepest and resting penetration, where the wall ends up);
- :func:`bench`: seconds to simulate 1000 steps of each MuJoCo preset cold (the model compiled and
  stepped), from the disk cache and from the memory cache (median of repeats);
- :func:`sensitivity`: :func:`summary` over a one-at-a-time grid of solref, solimp and the
  timestep around each preset.
"""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable, Iterable
from typing import Any

import numpy as np

from .._types import F64
from ..params import PRESETS, Params, RunConfig
from . import simulate as sim

__all__ = ["MUJOCO_PRESETS", "SENSITIVITY", "bench", "format_bench", "format_sensitivity", "sensitivity", "summary"]

MUJOCO_PRESETS = tuple(name for name, d in PRESETS.items() if d.get("world", "closed-form") != "closed-form")


def summary(p: Params, truth: F64) -> dict[str, Any]:
    """Figures of one trial's truth (7, K+1) (:data:`~csfilter.worlds.simulate.ROWS`), SI units;
    None where the trial never touches."""
    contact = truth[sim.CONTACT] > 0.5
    changes = np.flatnonzero(np.diff(contact.astype(int))) + 1
    pen = truth[sim.X] - truth[sim.WALL]
    out: dict[str, Any] = {
        "events_s": [float(r * p.dt) for r in changes],
        "onset_s": None,
        "impact_speed": None,
        "peak_force": None,
        "settled_force": float(truth[sim.LAM, -20:].mean()),
        "deepest": float(pen.max()),
        "resting": float(pen[-20:].mean()),
        "wall_end": float(truth[sim.WALL, -1]),
    }
    if changes.size:
        on = int(changes[0])
        out["onset_s"] = on * p.dt
        out["impact_speed"] = float(truth[sim.V, on - 1])
        out["peak_force"] = float(truth[sim.LAM, on : on + max(1, round(0.1 / p.dt))].max())
    return out


def _median_time(fn: Callable[[], object], repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def bench(presets: Iterable[str] = MUJOCO_PRESETS, steps: int = 1000, repeats: int = 3) -> list[dict[str, Any]]:
    """Seconds per ``steps`` steps of one trial of each preset: ``cold`` (MJCF compiled and
    stepped, no cache), ``disk`` (read from the disk cache, memory cache empty), ``memory``."""
    return [_bench_one(name, steps, repeats) for name in presets]


def _bench_one(name: str, steps: int, repeats: int) -> dict[str, Any]:
    from .cache import CACHE, truth_key

    p = RunConfig.from_dict({"preset": name, "params": {"steps": steps}}).params
    shape = (len(sim.ROWS), steps + 1)
    key = truth_key(p, 0, 0)

    def compute() -> F64:
        return sim.simulate_trial(p, 0, 0)

    def cold() -> None:
        sim._model.cache_clear()
        compute()

    def disk() -> None:
        CACHE.forget()
        CACHE.get(key, shape, compute)

    CACHE.get(key, shape, compute)  # the entry the cached timings read
    cold_s = _median_time(cold, repeats)
    disk_s = _median_time(disk, repeats)
    memory_s = _median_time(lambda: CACHE.get(key, shape, compute), max(repeats, 20))
    return {
        "preset": name,
        "world": p.world,
        "steps": steps,
        "substeps": round(p.dt / p.mj_timestep),
        "cold_s": cold_s,
        "disk_s": disk_s,
        "memory_s": memory_s,
    }


def format_bench(rows: list[dict[str, Any]]) -> str:
    head = f"{'preset':<18}{'world':<14}{'steps':>7}{'substeps':>10}{'cold ms':>10}{'disk ms':>10}{'memory µs':>12}"
    lines = [head, "-" * len(head)]
    for r in rows:
        lines.append(
            f"{r['preset']:<18}{r['world']:<14}{r['steps']:>7}{r['substeps']:>10}{1e3 * r['cold_s']:>10.1f}"
            f"{1e3 * r['disk_s']:>10.2f}{1e6 * r['memory_s']:>12.1f}"
        )
    return "\n".join(lines)


# one parameter at a time around each preset: (parameter, values)
SENSITIVITY: dict[str, list[tuple[str, list[Any]]]] = {
    "mujoco-palm": [
        ("mj_timeconst", [0.005, 0.01, 0.02, 0.04]),
        ("mj_dampratio", [0.5, 1.0, 2.0]),
        ("mj_solimp_d0", [0.5, 0.9, 0.99]),
        ("mj_timestep", [0.001, 0.0005, 0.00025]),
    ],
    "mujoco-foot": [
        ("mj_timeconst", [0.005, 0.01, 0.02]),
        ("mj_solimp_d0", [0.5, 0.9, 0.94]),
        ("mj_timestep", [0.001, 0.0005, 0.00025]),
    ],
    "mujoco-soft-wall": [
        ("mj_stiffness", [1e4, 2e4, 4e4]),
        ("mj_damping", [20.0, 60.0, 180.0]),
        ("mj_timestep", [0.001, 0.0005, 0.00025]),
    ],
}


def sensitivity(grid: dict[str, list[tuple[str, list[Any]]]] = SENSITIVITY) -> list[dict[str, Any]]:
    """:func:`summary` of trial 0 (seed 0) of each preset with one parameter changed at a time."""
    rows = []
    for preset, axes in grid.items():
        for name, values in axes:
            for value in values:
                p = RunConfig.from_dict({"preset": preset, "params": {name: value}}).params
                s = summary(p, sim.trial_truth(p, 0, 0))
                rows.append({"preset": preset, "param": name, "value": value, **s})
    return rows


def format_sensitivity(rows: list[dict[str, Any]]) -> str:
    head = (
        f"{'preset':<18}{'parameter':<14}{'value':>9}{'onset s':>9}{'peak N':>9}{'settled N':>11}"
        f"{'deepest µm':>12}{'resting µm':>12}{'wall end mm':>13}"
    )
    lines = [head, "-" * len(head)]

    def num(v: float | None, fmt: str) -> str:
        return format(v, fmt) if v is not None else "-"

    for r in rows:
        lines.append(
            f"{r['preset']:<18}{r['param']:<14}{r['value']:>9g}{num(r['onset_s'], '9.3f')}{num(r['peak_force'], '9.1f')}"
            f"{r['settled_force']:>11.2f}{1e6 * r['deepest']:>12.0f}{1e6 * r['resting']:>12.1f}"
            f"{1e3 * r['wall_end']:>13.3f}"
        )
    return "\n".join(lines)
