"""``csfilter fit LOG.csv``: the parameters a user cannot know, estimated from the log, on Dask.

The engine (:func:`csfilter.fit.fit`) proposes batches of evaluations; each evaluation (θ, seed)
is a cell run on the job system exactly as ``csfilter sweep`` runs its cells: an embedded
``LocalCluster`` sized to the usable CPUs by default, ``--scheduler tcp://HOST:PORT`` (or
``CSFILTER_SCHEDULER``) for another, ``--local`` in this process. The log's rows go to the
workers once (scattered to every worker), not once per cell. Progress goes to stderr; Ctrl-C or
SIGTERM cancel the cells not finished and stop the embedded workers. ``--check N`` fits N
simulated logs whose truth is known and prints the coverage of the intervals.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import sys
import time
import uuid
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from csfilter.fit.table import FITTABLE
from csfilter.variants import FILTER_NAMES

if TYPE_CHECKING:  # the engine, the schema and the job system load when a fit runs, not for --help
    from csfilter.fit import FitCell, FitResult
    from csfilter.params import RunConfig
    from csfilter.scenario import Trajectory

__all__ = ["add_parser"]


def add_parser(sub: Any) -> None:
    names = ", ".join(FITTABLE)
    p = sub.add_parser(
        "fit",
        help="estimate the filter's unknown parameters (noise, mass, K, C) from a log by maximum likelihood",
        description="Estimate the parameters a user cannot know (position noise, mass, K, C, input noise, FSPF's "
        "widths) from a recorded CSV log by maximising the particle filter's own marginal likelihood "
        "log p(o_1:T | θ), with common random numbers, on a response surface; standard errors from its curvature "
        "inflated by the Monte-Carlo error of replicate seeds; 95 % Wald intervals on the fitted scale (log for "
        "positive scales); --profile adds likelihood-ratio intervals. Writes a config that `csfilter run` takes (with --log) and a table.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="examples:\n  csfilter fit robot.csv --out fitted.json\n  csfilter run fitted.json --log robot.csv\n"
        "  csfilter fit robot.csv --fit obs_noise,mass --filter fspf --model rigid --local\n"
        "  csfilter fit --check 30\n\nfittable parameters: " + names,
    )
    p.add_argument("log", nargs="?", type=Path, help="the CSV log (time,position,force[,contact])")
    p.add_argument("--config", type=Path, help="a JSON run config the fixed values come from (default: the defaults)")
    p.add_argument(
        "--out",
        "-o",
        help="the fitted config and fit report (default fitted.json); with --check, the check's every fit (default: none)",
    )
    p.add_argument(
        "--fit",
        dest="names",
        help=f"comma-separated parameters to fit (from {names}; default: those the "
        "log can tell for the filter and model)",
    )
    p.add_argument(
        "--filter", choices=list(FILTER_NAMES), help="the filter whose likelihood is maximised (default nipf)"
    )
    p.add_argument("--model", help="its contact model, rigid or compliant (default compliant)")
    p.add_argument("--particles", type=int, help="particles per evaluation (default 1000)")
    p.add_argument("--replicates", type=int, default=3, help="filter seeds of the final design (default 3)")
    p.add_argument("--seed", type=int, default=0, help="the first filter seed (default 0)")
    p.add_argument(
        "--profile",
        action="store_true",
        help="also each parameter's profile-likelihood 95 %% interval (the log-likelihood evaluated along the "
        "path where the others maximise it; ~40 more points per replicate seed)",
    )
    p.add_argument("--wall", type=float, help="the wall's position, m, if known (default: estimated from the log)")
    p.add_argument(
        "--scheduler",
        metavar="ADDRESS",
        help="an existing Dask scheduler, tcp://HOST:8786 (default: $CSFILTER_SCHEDULER, else an embedded cluster)",
    )
    p.add_argument("--workers", type=int, help="embedded cluster: worker processes (default: the usable CPUs)")
    p.add_argument("--local", action="store_true", help="run the cells one after the other in this process (no Dask)")
    p.add_argument(
        "--check",
        type=int,
        metavar="N",
        help="instead: fit N simulated logs whose truth is known and print how often the 95 %% intervals hold it "
        "(--fit, --particles, --replicates, --profile apply)",
    )
    p.add_argument("--quiet", "-q", action="store_true", help="no progress on stderr")
    p.set_defaults(func=_cmd_fit)


def _say(quiet: bool) -> Callable[[str], None]:
    return (lambda s: None) if quiet else (lambda s: print(s, file=sys.stderr, flush=True))


def _cmd_fit(args: argparse.Namespace) -> int:
    say = _say(args.quiet)
    if args.check is not None:
        return _cmd_check(args, say)
    if args.log is None:
        print("csfilter fit: give a CSV log (or --check N); see csfilter fit --help", file=sys.stderr)
        return 2
    if args.out is None:
        args.out = "fitted.json"
    from csfilter.cli import PathError, _unreadable, _unwritable
    from csfilter.fit import FitOptions, base_config, fit
    from csfilter.params import ConfigError
    from csfilter.scenario import load_log

    if (why := _unreadable(args.log)) is not None:
        raise PathError(f"log file {why}")
    if args.out != "-" and (why := _unwritable(Path(args.out))):
        raise PathError(f"--out: {why}")
    try:
        trajectory = load_log(args.log)
    except OSError as e:
        raise PathError(f"cannot read {args.log}: {e.strerror or e}") from None
    config = _config(args)
    if args.particles is not None and args.particles < 1:
        raise ConfigError([("particles", f"got {args.particles}; at least 1")])
    if args.replicates < 1:
        raise ConfigError(
            [("replicates", f"got {args.replicates}; at least 1 (2 or more measure the Monte-Carlo error)")]
        )
    # validate everything (names, the config against the log) before a cluster starts
    base, note = base_config(trajectory, config, filter=args.filter, model=args.model, particles=args.particles)
    if args.names is not None:
        from csfilter.fit import parse_names

        parse_names(args.names, base.filters[0], base.models[0])
    if note:
        say(f"csfilter fit: {note}")
    options = FitOptions(replicates=args.replicates, seed=args.seed, profile=args.profile)
    with _executor(args, trajectory, base, say) as execute:
        result = fit(
            trajectory,
            config,
            names=args.names,
            filter=args.filter,
            model=args.model,
            particles=args.particles,
            options=options,
            execute=execute,
            progress=_progress(args.quiet),
        )
    _write(args.out, result)
    print(result.table())
    if args.out != "-":
        print(f"fitted config: {args.out} (csfilter run {args.out} --log {args.log})")
    return 0


def _config(args: argparse.Namespace) -> dict[str, Any]:
    from csfilter.params import ConfigError

    data: dict[str, Any] = {}
    if args.config is not None:
        try:
            data = json.loads(args.config.read_text(encoding="utf-8-sig"))
        except (OSError, ValueError) as e:
            raise ConfigError([("config", f"{args.config} is not a readable JSON file: {e}")]) from None
        if isinstance(data, dict) and isinstance(data.get("config"), dict):
            data = dict(data["config"])  # a fitted file or a result: its config
        if not isinstance(data, dict):
            raise ConfigError([("config", f"{args.config} must hold a JSON object")])
    if args.wall is not None:
        data = {**data, "wall": "known", "params": {**dict(data.get("params", {})), "wall": args.wall}}
    return data


def _write(out: str, result: FitResult) -> None:
    text = json.dumps(result.to_json(), indent=1, allow_nan=False)
    if out == "-":
        sys.stdout.write(text + "\n")
        return
    path = Path(out)
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(text, encoding="utf-8")
    tmp.replace(path)


def _progress(quiet: bool) -> Callable[[str, int, int], None] | None:
    if quiet:
        return None
    t0 = time.perf_counter()
    state = {"cells": 0}

    def progress(stage: str, done: int, total: int) -> None:
        if done == total:
            state["cells"] += total
            print(
                f"csfilter fit: {stage}: {total} cells ({state['cells']} in all, {time.perf_counter() - t0:.1f} s)",
                file=sys.stderr,
                flush=True,
            )

    return progress


@contextlib.contextmanager
def _cluster(args: argparse.Namespace, say: Callable[[str], None]) -> Iterator[Any]:
    """The Dask cluster the cells run on, open while the block runs (None with --local: in this
    process), as ``csfilter sweep`` starts its own: ``--scheduler`` / ``CSFILTER_SCHEDULER``, else
    an embedded cluster of ``--workers`` (default the usable CPUs) that loads the kernels this
    process compiled. SIGTERM ends the command through its clean-up."""
    from csfilter.cli import PathError, compile_kernels

    from .jobs.remote import scheduler_address, sigterm_exits

    address = None if args.local else scheduler_address(args.scheduler)
    if not address:
        compile_kernels(args.quiet)  # once here; the embedded workers then load the kernels
    with sigterm_exits():
        if args.local:
            yield None
            return
        from .jobs.cluster import ClusterError, start
        from .settings import usable_cpus

        try:
            cluster = start(address, workers=args.workers or usable_cpus(), dashboard=None)
        except ClusterError as e:
            raise PathError(f"{e}") from None
        try:
            say(
                f"csfilter fit: Dask {'cluster' if address else 'embedded cluster'} at {cluster.scheduler_address} "
                f"({len(cluster.client.scheduler_info(n_workers=-1)['workers'])} workers)"
            )
            yield cluster
        finally:
            cluster.close()


@contextlib.contextmanager
def _executor(
    args: argparse.Namespace, trajectory: Trajectory, base: RunConfig, say: Callable[[str], None]
) -> Iterator[Any]:
    """The cells' executor for the run: None (in this process) with --local, else the cluster's."""
    with _cluster(args, say) as cluster:
        yield None if cluster is None else dask_executor(cluster.client, trajectory, base)


def dask_executor(
    client: Any, trajectory: Trajectory, base: RunConfig
) -> Callable[[Sequence[FitCell]], Iterator[tuple[FitCell, float | BaseException]]]:
    """Every cell a task on ``client``'s cluster through the job system's
    :func:`~app.jobs.sweeps.map_cells` (as ``csfilter sweep`` runs its cells), with the log and the
    base config scattered to the workers once (a sweep's cells carry their whole config; a fit's
    hundreds of cells share one log); results yielded as they finish. Leaving the loop early (an
    error, Ctrl-C) cancels the cells not finished."""
    from csfilter.fit.objective import run_cell

    from .jobs.sweeps import map_cells

    log_future = client.scatter(trajectory, broadcast=True, hash=False)
    base_future = client.scatter(base, broadcast=True, hash=False)
    gid = uuid.uuid4().hex[:12]

    def execute(cells: Sequence[FitCell]) -> Iterator[tuple[FitCell, float | BaseException]]:
        keys = [f"csfilter-fit-{gid}-{c.index}" for c in cells]
        columns: list[Sequence[Any]] = [[log_future] * len(cells), [base_future] * len(cells), list(cells)]
        with contextlib.closing(map_cells(client, run_cell, cells, columns, keys)) as running:
            for cell, res in running:
                yield cell, (res if isinstance(res, BaseException) else float(res))

    return execute


def _cmd_check(args: argparse.Namespace, say: Callable[[str], None]) -> int:
    from csfilter.cli import PathError, _unwritable
    from csfilter.fit import FitOptions, parse_names
    from csfilter.fit.check import CHECK_WORLD, Coverage, coverage
    from csfilter.params import ConfigError

    if args.check < 1:
        raise ConfigError([("check", f"got {args.check}; fit at least 1 log")])
    if args.replicates < 1:
        raise ConfigError([("replicates", f"got {args.replicates}; at least 1")])
    names = parse_names(args.names, "nipf", "compliant") if args.names is not None else None
    if args.out is not None and args.out != "-" and (why := _unwritable(Path(args.out))):
        raise PathError(f"--out: {why}")
    particles = args.particles or 1000
    say(
        f"csfilter fit --check: {args.check} simulated logs of {json.dumps(CHECK_WORLD)}, {particles} particles"
        + (f", fitting {', '.join(names)} (the rest at the truth)" if names else "")
    )

    def on_fit(i: int, r: FitResult) -> None:
        say(f"  log {i}: {r.evaluations} evaluations, {r.elapsed_s:.1f} s, {len(r.warnings)} warning(s)")

    options = FitOptions(replicates=args.replicates, seed=args.seed, profile=args.profile)
    with _cluster(args, say) as cluster:
        cov: Coverage = coverage(
            args.check,
            particles=particles,
            options=options,
            names=names,
            processes=1,  # --local: in this process
            executor=None if cluster is None else (lambda traj, base: dask_executor(cluster.client, traj, base)),
            on_fit=on_fit,
        )
    print(cov.table())
    if args.out is not None:
        text = json.dumps(cov.to_json(), indent=1, allow_nan=False)
        if args.out == "-":
            sys.stdout.write(text + "\n")
        else:
            Path(args.out).write_text(text, encoding="utf-8")
            print(f"every fit: {args.out}")
    return 0
