"""What the MuJoCo presets' descriptions state, measured from their simulated truth.

Shared by the test that re-measures the descriptions (tests/engine/test_worlds.py) and by
whoever rewrites them: ``python tests/engine/worlds_figures.py`` prints every figure.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from csfilter.params import RunConfig
from csfilter.scenario import simulate

TRIALS = 20  # trials 0 … 19 of seed 0: each draws its own physics (the ranges the texts state)


def _events(contact: np.ndarray) -> np.ndarray:
    """Rows where the contact flag changes (touch-downs and lift-offs alternate from out)."""
    return np.flatnonzero(np.diff(contact.astype(int))) + 1


def figures(preset: str, trials: int = TRIALS) -> dict[str, Any]:
    """Per-trial figures of a preset's truth, each a (trials,) array, plus the parameters."""
    p = RunConfig.from_dict({"preset": preset}).params
    tr = simulate(p, trials=trials, seed=0)
    pt = tr.per_trial
    assert pt is not None and pt.true_contact is not None and pt.true_x is not None and pt.true_v is not None
    assert pt.contact_force is not None and pt.true_wall is not None
    out: dict[str, list[float]] = {}

    def put(name: str, value: float) -> None:
        out.setdefault(name, []).append(float(value))

    for i in range(trials):
        c, lam, x, v, wall = pt.true_contact[i], pt.contact_force[i], pt.true_x[i], pt.true_v[i], pt.true_wall[i]
        ev = _events(c)
        on = int(ev[0])
        put("gap_mm", 1e3 * (wall[0] - x[0]))
        put("onset_s", on * p.dt)
        put("impact_speed", v[on - 1])
        put("events", ev.size)
        put("peak_force", lam[on : on + int(0.1 / p.dt)].max())  # of the first impact
        put("settled_force", lam[-20:].mean())
        put("penetration_um", 1e6 * (x[-20:] - wall[-20:]).mean())
        put("contact_fraction", c[on:].mean())
        put("wall_end_mm", 1e3 * wall[-1])
        if p.world == "mujoco-foot" and ev.size >= 3:
            put("liftoff_s", ev[1] * p.dt)
            put("landing2_s", ev[2] * p.dt)
            put("flight_height_mm", 1e3 * -(x[ev[1] : ev[2]].min() - wall[ev[1]]))
            put("peak_force2", lam[ev[2] : ev[2] + int(0.1 / p.dt)].max())
            settled = np.flatnonzero(wall >= wall[-1] - 1e-6)[0]
            put("settle_after_landing_s", (settled - on) * p.dt)
            put("standing_force", lam[ev[1] - int(0.1 / p.dt) : ev[1] - int(0.05 / p.dt)].mean())
    return {"params": p, **{k: np.asarray(v) for k, v in out.items()}}


def _show(preset: str) -> None:
    f = figures(preset)
    print(preset)
    for k, v in f.items():
        if k != "params":
            print(f"  {k:24} trial 0 {v[0]:10.4g}   min {v.min():10.4g}   max {v.max():10.4g}")


if __name__ == "__main__":
    for name in ("mujoco-palm", "mujoco-foot", "mujoco-soft-wall"):
        _show(name)
