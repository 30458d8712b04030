"""``csfilter bench``: speed of the engine against peer libraries, the machine's floor, targets.

One run measures everything side by side on this machine, so the ratios are fair even when the
machine is shared (the date, CPU, affinity and load are printed first):

1. Agreement (:mod:`.agreement`). Every implementation (:mod:`.peers`) runs the same filter
   (rigid wall, noisy-input PF, systematic resampling at ESS < N/2) over R seeds; its traces,
   their spread across seeds, how often it resampled and how many particles its resampler was
   given are compared with csfilter's, each against csfilter's own null distribution. An
   implementation that disagrees gets no time.
2. Full runs (:mod:`.measure`): every implementation times the same whole run (the prior draw and
   every step) at 150, 1e4 and 1e6 particles, one run per repeat, interleaved; a batch of 100
   trials × 1000 particles; the dashboard's full recompute; the cost of estimating the wall;
   peak memory at 1e6 particles; the compute floor and memory bandwidth; linearity.
3. Verdicts (:mod:`.report`): each target met or missed with its figure and its distance to the
   compute floor; for a missed one, what limits it. ``--write-readme`` puts the same into the
   README's performance section.

``--quick`` shortens the runs to finish within a minute and marks its figures approximate.
"""

from __future__ import annotations

import argparse
import json
import time
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from .measure import FULL, QUICK, Plan, Report, session_peak

__all__ = ["FULL", "QUICK", "Plan", "Report", "add_parser", "main", "run_bench", "session_peak"]


_MEASURE = ("FULL", "QUICK", "Plan", "Report", "session_peak")


def __getattr__(name: str) -> Any:
    # the measurement's names, imported with it (numba, the peers) only when first used, so that
    # ``csfilter --help`` does not load them
    if name in _MEASURE:
        from . import measure

        return getattr(measure, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def _plan(name: str) -> Plan:
    """``FULL`` or ``QUICK``: this package's where one was set here (a test's), else the measurement's."""
    plan = globals().get(name)
    if plan is None:
        from . import measure

        plan = getattr(measure, name)
    return plan  # type: ignore[no-any-return]


def run_bench(quick: bool = False, plan: Plan | None = None) -> Report:
    """Measure everything of ``plan`` (default: FULL, or QUICK with ``quick``) and print it."""
    from . import peers as P
    from .measure import (
        Report,
        check_agreement,
        loadavg,
        machine,
        measure_batch,
        measure_bound,
        measure_linearity,
        measure_map,
        measure_memory,
        measure_recompute,
        say,
        time_sizes,
    )
    from .report import evaluate_targets, header_lines, print_report

    plan = plan or _plan("QUICK" if quick else "FULL")
    wall0, cpu0 = time.perf_counter(), time.process_time()
    report = Report(machine=machine())
    report.plan = {
        "steps": {str(k): v for k, v in plan.steps.items()},
        "approximate": plan.approximate,
        "max_run_s": plan.max_run_s,
        "budget_s": plan.budget_s,
    }
    for line in header_lines(report, plan, plan.approximate):
        say(line)
    problem = P.make_problem(steps=max(plan.agree_steps, *plan.steps.values(), plan.batch_steps))
    stages: dict[str, float] = {}

    def stage(name: str, fn: Callable[[], object]) -> None:
        t0 = time.perf_counter()
        fn()
        stages[name] = time.perf_counter() - t0

    t0 = time.perf_counter()
    agreed = check_agreement(plan, problem, report)
    stages["agreement"] = time.perf_counter() - t0
    say("Timing full runs …")
    stage("full runs", lambda: time_sizes(plan, agreed, problem, report))
    stage("batch", lambda: measure_batch(plan, problem, report))
    stage("recompute", lambda: measure_recompute(plan, report))
    stage("map", lambda: measure_map(plan, problem, report))
    stage("memory", lambda: measure_memory(plan, problem, report))
    stage("floor", lambda: measure_bound(plan, report))
    if plan.linearity:
        stage("linearity", lambda: measure_linearity(plan, problem, report))
    report.plan["stage_seconds"] = stages
    evaluate_targets(plan, report)
    report.machine["loadavg_end"] = loadavg()
    _cpu_share(report, time.perf_counter() - wall0, time.process_time() - cpu0)
    print_report(plan, report)
    m = report.machine
    say(
        f"{'LOADED MACHINE: ' if m['loaded'] else ''}load average {m['loadavg_start'][0]:.2f} at start, "
        f"{m['loadavg_end'][0]:.2f} at end; this process received {m['cpu_seconds']:.1f} s of CPU in "
        f"{m['wall_seconds']:.1f} s ({100 * m['cpu_share']:.0f} % of {m['cores']} cores)"
        + ("; the ratios were measured side by side in this run, not idle figures" if m["loaded"] else "")
    )
    return report


def _cpu_share(report: Report, wall: float, cpu: float) -> None:
    """The CPU this run received (seconds, and its share of the cores it may use) and whether the
    machine was loaded (:func:`csfilter.bench.report.loaded`), into the report's machine record."""
    from .report import loaded

    m = report.machine
    cores = len(m.get("affinity") or [1])
    m["wall_seconds"] = wall
    m["cpu_seconds"] = cpu
    m["cores"] = cores
    m["cpu_share"] = cpu / max(wall * cores, 1e-9)
    m["loaded"] = loaded(report)


def add_parser(sub: Any) -> None:
    p = sub.add_parser(
        "bench",
        help="speed against peer libraries (FilterPy, pfilter, particles, Stone Soup, numpy); the targets",
        description="Check that every implementation runs the same filter as csfilter (traces, their spread, "
        "resamplings, the particles its resampler sees), then time full runs side by side (150, 1e4, 1e6 "
        "particles), a 100-trial batch, the dashboard's full recompute, the cost of estimating the wall, peak "
        "memory at 1e6 particles and the machine's compute floor; print each target met or missed. "
        "Peers come from the optional extra: pip install -e '.[bench]'.",
    )
    p.add_argument("--quick", action="store_true", help="shortened runs, under a minute; figures approximate")
    p.add_argument("--json", dest="json_out", type=Path, metavar="OUT", help="write every figure to OUT as JSON")
    p.add_argument(
        "--max-run",
        type=float,
        metavar="SECONDS",
        help="do not time an implementation whose one run would take longer (default: 300, --quick 2)",
    )
    p.add_argument(
        "--budget",
        type=float,
        metavar="SECONDS",
        help="the time each implementation may spend at a size beyond its first run, and the map's pairs of "
        "full runs at a size (default: 240, --quick 1); a smaller budget means fewer repeats, never shorter runs",
    )
    p.add_argument(
        "--write-readme",
        nargs="?",
        const=Path("README.md"),
        type=Path,
        metavar="README",
        help="replace the performance section of README (default ./README.md) between its bench "
        "markers with this run's figures",
    )
    p.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    import dataclasses

    from .measure import say
    from .report import check_markers, readme_section, write_readme

    plan = _plan("QUICK" if args.quick else "FULL")
    for flag, name in (("--max-run", "max_run"), ("--budget", "budget")):
        value = getattr(args, name)
        if value is None:
            continue
        if not value > 0 or value == float("inf"):
            raise ValueError(f"{flag} must be a positive, finite number of seconds, not {value}")
        plan = dataclasses.replace(plan, **{f"{name}_s": float(value)})
    readme: Path | None = args.write_readme
    if readme is not None:
        if not readme.is_file():
            raise ValueError(f"--write-readme: {readme} is not a file")
        check_markers(readme)  # before the run, not after minutes of it
    report = run_bench(plan=plan)
    if args.json_out is not None:
        doc = {k: getattr(report, k) for k in report.__dataclass_fields__}
        args.json_out.write_text(json.dumps(doc, indent=2, default=float))
        say(f"Wrote {args.json_out}")
    if readme is not None:
        write_readme(readme, readme_section(plan, report))
        say(f"Wrote the performance section of {readme}")
    return 0
