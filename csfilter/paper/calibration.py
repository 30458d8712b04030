"""How often the wall's intervals hold the truth: the calibration measurement of the README.

:func:`wall_coverage` runs the mapping experiment ``map_virtual`` of ``csfilter reproduce`` (the
virtual preset, a rigid wall and zero-mean noise, so the rigid filters' model is right; the wall
estimated from a prior 3 mm too far ± 5 mm) for ``trials`` trials and reports, for each
(filter, model) pair, the fraction of trials whose central 90 % (q05 … q95) and 50 % (q25 … q75)
intervals hold the true wall at chosen rows: ``end`` (the last row) and ``+N ms`` (N ms after
the first true contact). Two binomial standard errors, 2·sqrt(p(1 − p)/trials) at the nominal
p, are the issue's bands (300 trials: 0.87–0.93 and 0.44–0.56).

    python -m csfilter.paper.calibration --trials 300 --particles 150 --replicas 4 [--set map_discount=0.9]
    python -m csfilter.paper.calibration --trials 300 --set map_touched_move=liu-west   # the default is gibbs

prints the table (and ``--json`` the figures).
"""

from __future__ import annotations

import argparse
import json
import math
import time
from collections.abc import Sequence
from typing import Any

import numpy as np

from ..params import RunConfig

__all__ = ["coverage_config", "main", "wall_coverage"]

NOMINAL = {"cover90": 0.9, "cover50": 0.5}


def coverage_config(trials: int, seed: int = 0, *, particles: int = 150, replicas: int = 1, **params: Any) -> RunConfig:
    """The run of the measurement: ``map_virtual`` (every filter and model, the wall estimated),
    no baselines, no traces, with ``particles``, ``map_replicas`` = ``replicas`` and ``params``."""
    from .experiments import MAP_SPECS, map_config

    spec = next(s for s in MAP_SPECS if s.name == "map_virtual")
    cfg = map_config(spec, trials, seed)
    return cfg.replace(traces="none", baselines=[], params={"particles": particles, "map_replicas": replicas, **params})


def wall_coverage(config: RunConfig, after_contact: Sequence[float] = (0.05,)) -> dict[str, Any]:
    """Coverage of the wall's 90 % and 50 % intervals per pair of ``config`` (the wall estimated,
    a simulated world with a contact) at the last row and ``after_contact`` seconds after the first
    true contact. Returns {"rows": {label: row}, "pairs": {pair: {label: {"cover90", "cover50"}}},
    "ms_per_trial": the run's wall-clock time per trial, "trials", "onset_row", "config": the run's
    config (``RunConfig.to_dict``)}."""
    from ..runner import Stepper, pair_name

    if not config.estimates_wall:
        raise ValueError("the wall's coverage needs a run with the wall estimated")
    t0 = time.perf_counter()
    stepper = Stepper(config, traces="none")
    truth = config.params.wall
    inside: dict[str, dict[str, list[np.ndarray]]] = {
        pair_name(p): {"cover90": [], "cover50": []} for p in stepper.filters
    }
    while not stepper.done:
        adv = stepper.advance(stepper.block_steps())
        for pair, pf in stepper.filters.items():
            out = adv.outputs[pair]
            col = {f: out[:, :, pf.out_fields.index(f)] for f in ("wall_q05", "wall_q25", "wall_q75", "wall_q95")}
            keep = inside[pair_name(pair)]
            keep["cover90"].append((col["wall_q05"] <= truth) & (truth <= col["wall_q95"]))
            keep["cover50"].append((col["wall_q25"] <= truth) & (truth <= col["wall_q75"]))
    elapsed = time.perf_counter() - t0
    onset = stepper.onset_row
    if onset is None:
        raise ValueError("the run has no true contact")
    rows = {"end": stepper.steps}
    for s in after_contact:
        rows[f"+{1e3 * s:g} ms"] = min(onset + round(s / stepper.dt), stepper.steps)
    pairs: dict[str, dict[str, dict[str, float]]] = {}
    for name, keep in inside.items():
        full = {k: np.concatenate(v, axis=1) for k, v in keep.items()}  # (trials, steps): row r at r − 1
        pairs[name] = {label: {k: float(full[k][:, row - 1].mean()) for k in full} for label, row in rows.items()}
    return {
        "trials": stepper.trials,
        "onset_row": onset,
        "rows": rows,
        "pairs": pairs,
        "ms_per_trial": 1e3 * elapsed / stepper.trials,
        "config": config.to_dict(),
    }


def band(nominal: float, trials: int) -> tuple[float, float]:
    """Two binomial standard errors about ``nominal`` for ``trials`` trials."""
    half = 2.0 * math.sqrt(nominal * (1.0 - nominal) / trials)
    return nominal - half, nominal + half


def _number(text: str) -> Any:
    """A --set value: an int, else a float, else the text (a choice)."""
    for kind in (int, float):
        try:
            return kind(text)
        except ValueError:
            pass
    return text


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        prog="python -m csfilter.paper.calibration", description=__doc__.split("\n\n")[0] if __doc__ else None
    )
    ap.add_argument("--trials", type=int, default=300)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--particles", type=int, default=150)
    ap.add_argument("--replicas", type=int, default=1, help="map_replicas (1: one filter's own intervals)")
    ap.add_argument("--filters", default=None, help="comma-separated filters (default: every filter)")
    ap.add_argument("--models", default=None, help="comma-separated models (default: both)")
    ap.add_argument("--after", type=float, nargs="*", default=[0.05], help="seconds after the first contact")
    ap.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="NAME=VALUE",
        help="another parameter, e.g. --set map_discount=0.9 (repeatable)",
    )
    ap.add_argument("--json", action="store_true", help="print the figures as JSON")
    a = ap.parse_args(argv)
    extra: dict[str, Any] = {}
    for item in a.set:
        name, _, value = item.partition("=")
        extra[name] = _number(value)
    cfg = coverage_config(a.trials, a.seed, particles=a.particles, replicas=a.replicas, **extra)
    if a.filters or a.models:
        cfg = cfg.replace(
            **({"filters": a.filters.split(",")} if a.filters else {}),
            **({"models": a.models.split(",")} if a.models else {}),
        )
    res = wall_coverage(cfg, a.after)
    if a.json:
        print(json.dumps(res, indent=1))
        return 0
    lo90, hi90 = band(0.9, a.trials)
    lo50, hi50 = band(0.5, a.trials)
    print(
        f"{a.trials} trials, seed {a.seed}, {a.particles} particles, map_replicas {a.replicas}"
        f"{''.join(f', {k} {v}' for k, v in extra.items())}; "
        f"first contact at row {res['onset_row']}; bands 90 % {lo90:.3f}–{hi90:.3f}, 50 % {lo50:.3f}–{hi50:.3f}; "
        f"{res['ms_per_trial']:.1f} ms per trial (every pair)"
    )
    labels = list(res["rows"])
    print(f"{'pair':16s}" + "".join(f" | {lb + ' 90 %':>12s} {lb + ' 50 %':>12s}" for lb in labels))
    for name, by in res["pairs"].items():
        print(f"{name:16s}" + "".join(f" | {by[lb]['cover90']:12.3f} {by[lb]['cover50']:12.3f}" for lb in labels))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
