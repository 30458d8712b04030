"""``csfilter reproduce``: its arguments and what it prints; the reproduction itself is
:func:`csfilter.paper.reproduce.reproduce`, imported only when the command runs (so that
``csfilter --help`` loads neither numba nor Plotly)."""

from __future__ import annotations

import argparse
import contextlib
import os
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

from .. import extensions

if TYPE_CHECKING:
    from ..sweep import Executor

__all__ = ["add_parser", "main"]


def add_parser(sub: Any) -> None:
    """Register ``csfilter reproduce`` on an argparse subparsers object."""
    p = sub.add_parser(
        "reproduce",
        help="regenerate the paper's figures 3-8 and check its claims",
        description="Run the paper's virtual and physical-like experiments (simulated) with every filter and both "
        "contact models over many trials, plus parameter sweeps; write Figs. 3-8 (HTML, offline; PNG when "
        "possible), claims.md/claims.json, config.json and index.html into --out.",
    )
    p.add_argument(
        "--out", "-o", type=Path, default=Path("reproduction"), help="output folder (default: ./reproduction)"
    )
    p.add_argument(
        "--trials", type=int, default=None, help="trials per experiment and sweep value (default: 30; 6 with --quick)"
    )
    p.add_argument("--seed", type=int, default=0, help="random seed (default: 0)")
    p.add_argument("--quick", action="store_true", help="a small run (6 trials) that takes well under a minute")
    p.add_argument("--no-png", action="store_true", help="skip the PNG renderings")
    p.add_argument("--quiet", "-q", action="store_true", help="print only the summary")
    p.add_argument(
        "--scheduler",
        metavar="ADDRESS",
        help="run the runs of the sweeps, the grid and the mapping "
        "experiments (each a cell) on this Dask cluster (tcp://HOST:8786; default: $CSFILTER_SCHEDULER if set, else in this process); the "
        "results are the same",
    )
    p.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    """``csfilter reproduce``: returns 0 (claims that do not hold are results, not errors)."""
    trials = args.trials if args.trials is not None else (6 if args.quick else 30)
    if trials < 2:
        print("csfilter reproduce: --trials must be at least 2 (spreads need trials)", file=sys.stderr)
        return 2

    def say(s: str) -> None:
        if not args.quiet:
            print(s, flush=True)

    say(f"csfilter reproduce: {trials} trials, seed {args.seed}, into {args.out}/")
    address = getattr(args, "scheduler", None) or os.environ.get("CSFILTER_SCHEDULER")
    execute: Executor | None = None
    with contextlib.ExitStack() as stack:
        if address:  # the sweeps', grid's and mapping experiments' runs as tasks on a cluster (the job system)
            try:
                execute, where = stack.enter_context(extensions.cluster().executor(address))
            except extensions.ClusterUnavailable as e:
                print(f"csfilter reproduce: {e}", file=sys.stderr)
                return 2
            say(f"  sweeps, grid and mapping experiments on the Dask cluster at {where}")
        from .reproduce import reproduce

        report = reproduce(
            args.out,
            trials=trials,
            seed=args.seed,
            quick=bool(args.quick),
            png=not args.no_png,
            log=say,
            execute=execute,
        )
    width = max(len(c["id"]) for c in report.claims)
    for c in report.claims:
        print(f"  {c['id']:<{width}}  {c['figure']:<10} {c['verdict']:<17} {c['reading'][:90]}")
    n_hold = sum(c["holds"] for c in report.claims)
    print(f"{n_hold} of {len(report.claims)} claims hold. {report.png_note or 'PNGs written.'}")
    print("Mapping (the wall estimated; not in the paper):")
    for c in report.map_claims:
        print(f"  {c['id']:<{width}}  {'map':<10} {c['verdict']:<17} {c['reading'][:90]}")
    from .report import map_summary

    for sentence in map_summary(report.map_rows):
        print(f"  - {sentence}")
    print(
        f"wall time {report.wall_time_s:.1f} s (engine {report.engine_time_s:.1f} s, "
        f"{report.particle_steps / max(report.engine_time_s, 1e-9):.3g} particle-steps/s). "
        f"Open {report.out / 'index.html'}"
    )
    return 0
