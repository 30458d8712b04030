"""``csfilter sweep``: a grid of runs on a Dask cluster, and ``--bench``, the job system measured.

``csfilter sweep GRID.json`` expands the grid (see :mod:`csfilter.sweep`), starts an embedded
``LocalCluster`` sized to the usable CPUs (or connects to ``--scheduler`` / ``CSFILTER_SCHEDULER``),
runs every cell not yet in ``--out DIR/cells/`` as a task, with a progress bar, and writes the
tidy table (``table.csv``, ``table.parquet`` when pyarrow is installed) and offline Plotly
figures. Interrupted (Ctrl-C, SIGTERM), it kills its workers at once (a cell that was running is
lost; every finished one is already in the cache) and exits within seconds: the same command
resumes where it stopped. The embedded cluster is tended while it runs (a stopped or hung worker
replaced, an empty slot refilled: :meth:`app.jobs.cluster.Cluster.tend`); if it has no worker at all
for ``CSFILTER_NO_WORKER_FAIL_S`` the command stops, saying why, rather than wait for ever.
"""

from __future__ import annotations

import _thread
import argparse
import json
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from csfilter import __version__
from csfilter import sweep as S

__all__ = ["add_parser"]


def add_parser(sub: Any) -> None:
    p = sub.add_parser(
        "sweep",
        help="run a grid of configs (one task per cell) on a Dask cluster; table and figures",
        description="Run every cell of a grid (swept schema fields, filters, models, trials, seed; lists or lin/log "
        "ranges) as a task on an embedded Dask cluster of worker processes (or --scheduler), cache each cell by "
        "the hash of its config in --out/cells/ (a re-run computes nothing twice), and write table.csv "
        "(table.parquet with pyarrow) and Plotly heatmaps or line plots.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="grid file:\n" + (S.__doc__ or "").split("Grid file (JSON)::", 1)[-1].split("- ``base``")[0],
    )
    p.add_argument("grid", nargs="?", type=Path, help="grid file (JSON)")
    p.add_argument(
        "--out", "-o", type=Path, default=Path("sweep"), help="output folder and cell cache (default ./sweep)"
    )
    p.add_argument(
        "--scheduler",
        metavar="ADDRESS",
        help="an existing Dask scheduler, tcp://HOST:8786 (default: $CSFILTER_SCHEDULER, else an embedded cluster)",
    )
    p.add_argument("--workers", type=int, help="embedded cluster: worker processes (default: the usable CPUs)")
    p.add_argument("--local", action="store_true", help="run the cells one after the other in this process (no Dask)")
    p.add_argument("--x", help="swept field for the figures' x axis (default: the first swept numeric field)")
    p.add_argument("--y", help="swept field for the heatmaps' y axis (default: the second; none: line plots)")
    p.add_argument(
        "--metrics",
        help="comma-separated metrics to plot (default: detection_delay, false_alarm, post_confidence, rmse_pos_pre)",
    )
    p.add_argument("--no-figures", action="store_true", help="write the table only")
    p.add_argument("--quiet", "-q", action="store_true", help="no progress bar")
    p.add_argument(
        "--bench",
        action="store_true",
        help="measure the job system instead: cells/s and particle-steps/s "
        "of a sweep on 1 and 2 workers of the embedded cluster, per-task overhead, scaling efficiency",
    )
    p.add_argument("--cells", type=int, default=1000, help="--bench: cells per sweep (default 1000)")
    p.add_argument("--json", type=Path, help="--bench: also write the figures as JSON")
    p.set_defaults(func=_cmd_sweep)


def _cmd_sweep(args: argparse.Namespace) -> int:
    if args.bench:
        from .sweep_bench import main as bench_main

        return bench_main(args)
    if args.grid is None:
        print("csfilter sweep: give a grid file (see csfilter sweep --help)", file=sys.stderr)
        return 2
    try:
        doc = json.loads(args.grid.read_text())
    except FileNotFoundError:
        print(f"csfilter sweep: grid file {args.grid} not found", file=sys.stderr)
        return 2
    except (OSError, ValueError) as e:
        print(f"csfilter sweep: {args.grid} is not a readable JSON file: {e}", file=sys.stderr)
        return 2
    grid = S.parse_grid(doc)  # a ConfigError is reported by csfilter's main (exit 2)
    metrics = [m.strip() for m in args.metrics.split(",")] if args.metrics else list(S._DEFAULT_METRICS)
    S.plot_axes(grid, args.x, args.y)  # bad --x/--y: an error now, not after the run
    known = S.table_metrics(grid)
    for m in metrics:
        if m not in known:
            print(f"csfilter sweep: unknown metric {m!r}; allowed: {', '.join(known)}", file=sys.stderr)
            return 2
    out: Path = args.out
    if out.exists() and not out.is_dir():
        print(f"csfilter sweep: --out {out} exists and is not a folder", file=sys.stderr)
        return 2
    out.mkdir(parents=True, exist_ok=True)
    cache = S.CellCache(out)
    _write_index(grid, out)
    from .jobs.remote import scheduler_address, sigterm_exits  # the job system, only when a sweep runs

    hits = sum(1 for c in grid.cells if cache.get(c) is not None)
    say: Callable[[str], None] = (lambda s: None) if args.quiet else (lambda s: print(s, file=sys.stderr, flush=True))
    say(f"csfilter sweep: {len(grid.cells)} cells ({hits} already in {cache.dir}), {grid.work:.3g} particle-steps")
    if hits < len(grid.cells) and (args.local or not scheduler_address(args.scheduler)):
        # the cells run here or on this machine's workers: make the kernels ready once, with a
        # progress line on a first start (the workers then load them)
        from csfilter.cli import compile_kernels

        compile_kernels(args.quiet)
    t0 = time.perf_counter()
    from .jobs.cluster import ClusterError

    stalled: list[str] = []
    try:
        with sigterm_exits():
            outcome = _run(grid, cache, args, say, missing=len(grid.cells) - hits, stalled=stalled)
    except ClusterError as e:
        print(f"csfilter sweep: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        if not stalled:
            raise
        print(f"csfilter sweep: {stalled[0]}; the finished cells are kept in {cache.dir}", file=sys.stderr)
        return 1
    _report(grid, outcome, args, metrics, out, time.perf_counter() - t0)
    return 1 if outcome.errors else 0


def _write_index(grid: S.Grid, out: Path) -> None:
    """sweep.json: the grid, what it amounts to, and every cell's key and coordinates."""
    S._atomic_write(
        out / "sweep.json",
        json.dumps(
            {
                "csfilter_version": __version__,
                "grid": grid.to_dict(),
                **grid.describe(),
                "cells_index": [
                    {
                        "cell": c.index,
                        "key": c.key,
                        "coords": {k: list(v) if isinstance(v, tuple) else v for k, v in c.coords.items()},
                    }
                    for c in grid.cells
                ],
            },
            indent=1,
        ).encode(),
    )


def _report(
    grid: S.Grid, outcome: S.SweepOutcome, args: argparse.Namespace, metrics: list[str], out: Path, wall: float
) -> None:
    """The table (CSV, and Parquet where pyarrow is installed), the figures, and the summary lines."""
    rows = S.table(grid, outcome.records)
    cols = S.table_columns(grid)
    S.write_csv(rows, cols, out / "table.csv")
    written = ["table.csv"]
    if S.write_parquet(rows, cols, out / "table.parquet"):
        written.append("table.parquet")
    if not args.no_figures:
        from csfilter.plotting import write_figure

        for name, fig in S.figures(grid, rows, metrics=metrics, x=args.x, y=args.y):
            write_figure(fig, out / f"{name}.html")
            written.append(f"{name}.html")
    rate = f", {outcome.computed / wall:.3g} cells/s" if outcome.computed and wall > 0 else ""
    print(
        f"{len(grid.cells)} cells: {outcome.computed} computed, {outcome.cached} from the cache, "
        f"{len(outcome.errors)} failed, in {wall:.1f} s{rate}. Wrote {', '.join(written)} into {out}/"
    )
    for i, err in list(outcome.errors.items())[:5]:
        print(
            f"  cell {i} ({', '.join(f'{k}={S._label(v)}' for k, v in grid.cells[i].coords.items())}): {err}",
            file=sys.stderr,
        )


def _run(
    grid: S.Grid,
    cache: S.CellCache,
    args: argparse.Namespace,
    say: Callable[[str], None],
    missing: int,
    stalled: list[str],
) -> S.SweepOutcome:
    from tqdm import tqdm

    cluster = None
    bar = None
    interrupted = True  # until the cells are all in: then the cluster may close at leisure
    try:
        execute: S.Executor | None = None
        if not args.local and missing:
            from .jobs.cluster import start
            from .jobs.remote import scheduler_address
            from .jobs.sweeps import dask_executor
            from .settings import usable_cpus

            address = scheduler_address(args.scheduler)
            cluster = start(address, workers=args.workers or usable_cpus(), dashboard="127.0.0.1:8787")
            say(
                f"Dask {'cluster' if address else 'embedded cluster'} at {cluster.scheduler_address} "
                f"({len(cluster.client.scheduler_info(n_workers=-1)['workers'])} workers), dashboard "
                f"{cluster.dashboard_link or 'none'}"
            )
            execute = dask_executor(cluster.client, lanes=cluster.has_lanes() if address else False)
            if cluster.embedded:
                from .settings import Settings

                def give_up(why: str) -> None:
                    stalled.append(why)
                    _thread.interrupt_main()  # the main thread waits for cells: stop it, saying why

                cluster.watch(no_worker_s=Settings.from_env().no_worker_fail_s, on_no_worker=give_up)
        bar = tqdm(
            total=len(grid.cells), unit="cell", disable=args.quiet, file=sys.stderr, dynamic_ncols=True, smoothing=0.1
        )
        counts = {"cached": 0, "failed": 0}

        def on_record(cell: S.Cell, rec: dict[str, Any] | None, err: str | None, cached: bool) -> None:
            counts["cached"] += int(cached)
            counts["failed"] += int(err is not None)
            assert bar is not None
            bar.update(1)
            bar.set_postfix(counts, refresh=False)

        outcome = S.run_cells(grid.cells, execute=execute, cache=cache, on_record=on_record)
        interrupted = False
        return outcome
    finally:
        if bar is not None:
            bar.close()
        if cluster is not None:
            cluster.close(fast=interrupted)
