"""Reproduce the paper: its six result figures (Figs. 3–8) and its section V claims, checked.

``csfilter reproduce`` runs the paper's two experiments in simulation — *virtual* (rigid wall,
zero-mean F/T noise) and *physical-like* (biased F/T sensor, stiff compliant wall, friction, a
velocity-limited guarded move; a simulated stand-in for the paper's WAM experiment, not recorded
data) — with every filter (SIR, NIPF, NSPF, PJPF, FSPF) and both contact models over many trials,
plus the earlier bouncing physical-like truth for comparison and parameter sweeps (σ_ε, F/T bias,
stiffness K, the true wall's damping ratio, the approach speed) where a claim's outcome depends on a
parameter. Every physical-experiment claim is also judged on each cell of a σ_ε × F/T bias grid
(and at several event windows where it uses one), so its verdict is shown with the parameters it
depends on. It writes into one folder:

- ``fig3_…`` – ``fig8_…``: the analogues of the paper's figures (Plotly HTML, offline; PNG where
  kaleido can drive a local Chromium), ``sweep_…``, ``grid_…`` and ``regions_…`` (where each claim
  holds, the default point ringed);
- ``claims.md`` / ``claims.json``: every claim as a checkable statement with its metric, the
  exact check and threshold (fixed in :mod:`~csfilter.paper.claims` *before* any result is seen), the measured
  values per filter (mean, p10, p90 over trials), a bootstrap 95 % interval, the verdict at the
  default and the fraction of the grid where it holds; measured findings that are not claims
  (SIR's collapse without bias); the event metrics per filter; PJPF's two distance readings;
- ``config.json`` and ``configs/*.json``: the exact run configs and seeds (each runnable with
  ``csfilter run configs/<name>.json``), ``results/*.json`` the per-trial metrics;
- ``index.html``: one page linking every figure and showing the claims table.

How a claim is judged: each check compares a statistic over trials (a mean, a paired
difference or a ratio of means, all trials seeing the same sensor data across filters) with a
threshold. A check *passes* when the point estimate is on the claimed side; it is *robust* when
the whole bootstrap 95 % interval is. A claim holds when every check passes, and is marked
marginal when some passing check is not robust. All runs of the sweeps, the grid and the mapping
experiments go through :func:`~csfilter.paper.experiments.run_configs`.

Beyond the paper, the mapping experiments (:data:`~csfilter.paper.experiments.MAP_SPECS`) estimate the wall as the paper's
C-SLAM framing asks: every filter starts from a prior guessed 3 mm too far (± 5 mm), with a
correct model, the naive augmented filter, a biased sensor, and a compliant wall with the filters'
K wrong or K and C estimated. Each gets a figure of the wall's posterior over time with the
truth, a figure of its error against its interval, a verdict per filter ("maps well",
"accurate, overconfident", "wrong wall") and checkable claims (:data:`~csfilter.paper.claims.MAP_CLAIMS`), reported
apart from the paper's. Their thresholds follow from their meaning (the convergence width, the
nominal coverage less the binomial spread of 30 trials), but unlike the paper's claims, which
filters they name was written after exploratory runs of this engine: they record what it does,
so that a change that breaks it shows. The physical-like world itself (every mismatch at once)
is mapped too and reported per filter, without a claim.

The steps live apart: :mod:`~csfilter.paper.claims` (the claims and thresholds),
:mod:`~csfilter.paper.experiments` (the runs), :mod:`~csfilter.paper.verdicts` (the judging),
:mod:`~csfilter.paper.figures` and :mod:`~csfilter.paper.report` (the writers); this module runs
them in that order (:func:`reproduce`); :mod:`~csfilter.paper.command` is the ``csfilter
reproduce`` command.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ..sweep import Executor
from . import claims as sheet
from .claims import B, P, V
from .experiments import (
    GRID,
    MAP_SPECS,
    SWEEPS,
    Experiment,
    Grid,
    Sweep,
    experiment_config,
    map_config,
    run_configs,
    run_experiment,
    run_grid,
    run_pjpf_readings,
    run_sweep,
    truth_figures,
)
from .report import Report, map_table_rows, write_data, write_figures, write_index, write_markdown
from .verdicts import evaluate_claim, evaluate_regions, pjpf_comparison, sir_collapse
from .yardstick import run_yardstick

__all__ = ["Runs", "judge", "reproduce", "run_all"]


@dataclass
class Runs:
    """Every run of the reproduction: the three main experiments, the sweeps, the grid, PJPF's gap
    reading and the mapping experiments."""

    experiments: dict[str, Experiment]
    sweeps: dict[str, Sweep]
    grid: Grid
    gap: dict[str, Experiment]
    maps: dict[str, Experiment]
    yardstick: dict[str, Any]  # filters against baselines (:mod:`csfilter.paper.yardstick`)
    yardstick_runs: dict[str, Experiment]  # the runs made for it alone (the MuJoCo presets)

    def every(self) -> list[Experiment]:
        """Each run once (the sweeps' values, the grid's cells), for the engine's totals (the paper's
        runs: the yardstick's own runs of the MuJoCo scenarios are timed in its line of the log)."""
        return [
            *self.experiments.values(),
            *(r for sw in self.sweeps.values() for r in sw.runs),
            *(r for row in self.grid.runs for r in row),
            *self.gap.values(),
            *self.maps.values(),
        ]


def run_all(trials: int, seed: int, quick: bool, say: Callable[[str], None], execute: Executor | None) -> Runs:
    """Run everything, saying how long each part took; the three main experiments (all traces) in
    this process, the rest through ``execute`` (see :func:`run_configs`)."""
    exps: dict[str, Experiment] = {}
    for preset in (V, P, B):
        exps[preset] = run_experiment(preset, experiment_config(preset, trials, seed))
        say(
            f"  experiment {preset}: {trials} trials × {len(exps[preset].config.pairs)} filter/model pairs, "
            f"{exps[preset].elapsed_s:.1f} s"
        )
    sweeps: dict[str, Sweep] = {}
    for spec in SWEEPS:
        ts = time.perf_counter()
        sweeps[spec.name] = run_sweep(spec, trials, seed, execute)
        say(
            f"  sweep {spec.name} ({spec.param} ∈ {', '.join(f'{v:g}' for v in spec.values)}): "
            f"{time.perf_counter() - ts:.1f} s"
        )
    ts = time.perf_counter()
    grid = run_grid(GRID, trials, seed, quick, execute)
    say(
        f"  grid {GRID.name} ({len(grid.x_values)} × {len(grid.y_values)} cells, every filter): "
        f"{time.perf_counter() - ts:.1f} s"
    )
    ts = time.perf_counter()
    gap = run_pjpf_readings(trials, seed, execute)
    say(f"  PJPF with the direct-gap distance: {time.perf_counter() - ts:.1f} s")
    maps = {
        e.name: e
        for e in run_configs([(mspec.name, map_config(mspec, trials, seed)) for mspec in MAP_SPECS], execute=execute)
    }
    for mspec in MAP_SPECS:
        say(f"  mapping {mspec.name} ({mspec.label}): {maps[mspec.name].elapsed_s:.1f} s")
    ts = time.perf_counter()
    yard, yard_runs = run_yardstick({V: exps[V], P: exps[P]}, trials, seed, execute, quick=quick)
    say(
        f"  filters against baselines ({', '.join(s['preset'] for s in yard['scenarios'])}): {time.perf_counter() - ts:.1f} s"
    )
    return Runs(exps, sweeps, grid, gap, maps, yard, yard_runs)


def _sweep_claims(runs: Runs, seed: int) -> dict[str, dict[str, list[bool]]]:
    """Sweep → claim → whether it holds at each swept value (a quicker bootstrap: 200 resamples)."""
    by_id = {c.id: c for c in sheet.CLAIMS}
    return {
        spec.name: {
            cid: [
                bool(evaluate_claim(by_id[cid], {spec.preset: run}, seed=seed, resamples=200)["holds"])
                for run in runs.sweeps[spec.name].runs
            ]
            for cid in spec.claims
        }
        for spec in SWEEPS
    }


def judge(runs: Runs, out: Path, trials: int, seed: int, quick: bool, say: Callable[[str], None]) -> Report:
    """Every claim at the default, over the sweeps, the grid and the bouncing truth; the findings."""
    exps = runs.experiments
    main_exps = {V: exps[V], P: exps[P]}
    claims = [evaluate_claim(c, main_exps, runs.sweeps, seed=seed) for c in sheet.CLAIMS]
    by_id = {c.id: c for c in sheet.CLAIMS}
    sweep_claims = _sweep_claims(runs, seed)
    ts = time.perf_counter()
    regions = evaluate_regions(runs.grid, main_exps, seed=seed)
    say(f"  claims judged on every grid cell: {time.perf_counter() - ts:.1f} s")
    bouncing = {
        cid: evaluate_claim(by_id[cid], {P: exps[B], V: exps[V]}, seed=seed)["verdict"]
        for cid in sheet.physical_claims()
        if not any(ch.kind == "trend" for ch in by_id[cid].checks)
    }
    every = runs.every()
    report = Report(
        out,
        trials,
        seed,
        quick,
        main_exps | {B: exps[B]},
        runs.sweeps,
        runs.grid,
        claims,
        sweep_claims,
        [],
        None,
        0.0,
        sum(e.result.elapsed_s for e in every),
        sum(e.config.work() for e in every),
        regions=regions,
        bouncing_claims=bouncing,
        findings=[sir_collapse(main_exps, runs.grid)],
        pjpf={**pjpf_comparison(main_exps, runs.gap, seed=seed), "experiments": runs.gap},
        truths={k: truth_figures(k) for k in (V, P, B)},
        map_experiments=runs.maps,
        map_claims=[evaluate_claim(c, runs.maps, seed=seed) for c in sheet.MAP_CLAIMS],
        map_rows=map_table_rows(runs.maps),
        yardstick=runs.yardstick,
        yardstick_runs=runs.yardstick_runs,
    )
    for c in claims:
        c["region"] = report.region_summary(c["id"])
        c["bouncing_verdict"] = bouncing.get(c["id"])
    return report


def reproduce(
    out: Path | str = "reproduction",
    *,
    trials: int = 30,
    seed: int = 0,
    quick: bool = False,
    png: bool = True,
    log: Callable[[str], None] | None = None,
    execute: Executor | None = None,
) -> Report:
    """Run the experiments and sweeps, check the claims and write the folder ``out``. The runs of
    the sweeps, the grid, the extra PJPF readings and the mapping experiments go through
    ``execute`` (see :func:`run_configs`); the three main experiments (all traces) run here."""
    say = log or (lambda s: None)
    t0 = time.perf_counter()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    report = judge(run_all(trials, seed, quick, say, execute), out, trials, seed, quick, say)
    say("  writing figures …")
    write_figures(report, png)
    report.wall_time_s = time.perf_counter() - t0
    write_data(report)
    write_markdown(report)
    write_index(report)
    return report
