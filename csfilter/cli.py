"""The ``csfilter`` command: run, reproduce, bench, schema, kernels; and serve, sweep, startup.

The engine's own subcommands are imported here by name; the web app registers its own (serve,
sweep, startup) and the cluster behind ``--scheduler`` from its side, through entry points
(:mod:`csfilter.extensions`), so that nothing here imports ``app``.

Every parameter flag of ``csfilter run`` is generated from the schema (:mod:`csfilter.params`);
the config file format is the one the REST API takes and the dashboard exports. Commands that run
the filters first make the compiled kernels ready (:mod:`csfilter.kernel_cache`), with one
progress line on stderr while they compile (none with ``--quiet``).

One job: this file is the command line of the engine (each subcommand's parser and what it runs); it
is long because each subcommand's flags and messages are written out, not because it computes
anything.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from . import extensions

__all__ = ["build_parser", "main"]

_EPILOG = """\
examples:
  csfilter run --preset physical-like --filters nipf,sir --trials 30 --out result.json
  csfilter run config.json --stiffness 5e4 --seed 3
  csfilter run --log my_robot.csv --wall 0.12 --filters nipf,fspf
  csfilter run --log my_robot.csv --filters nipf,fspf        # no --wall: the wall is estimated
  csfilter run --estimate-wall --wall-prior-mean 0.053 --wall-prior-std 0.005
  csfilter reproduce --quick --out paper
  csfilter sweep grid.json --out study
  csfilter serve --port 8000
"""


def _flag(name: str) -> str:
    return "--" + name.replace("_", "-")


def _add_run(sub: Any, full: bool = True) -> None:
    """``csfilter run``; with ``full`` false only its name and help line (its flags come from the
    parameter schema, which imports the compiled kernels' declarations: only ``csfilter run`` and
    ``csfilter run --help`` need them)."""
    help_line = "run filters on a scenario and write a JSON result"
    if not full:
        sub.add_parser("run", help=help_line)
        return
    from .baselines import BASELINE_NAMES
    from .params import MODEL_NAMES, PRESETS, SCHEMA, TRACE_LEVELS
    from .variants import DEFAULT_FILTERS, NAMES

    p = sub.add_parser(
        "run",
        help=help_line,
        description="Run the chosen filters on a simulated scenario (or a recorded CSV log) and write a "
        "JSON result: the config echoed back, per-filter metrics and per-step traces. Flags override the "
        "config file, which overrides the preset.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog=_EPILOG,
    )
    p.add_argument("config", nargs="?", type=Path, help="JSON config (the format POST /api/runs takes)")
    p.add_argument("--out", "-o", default="result.json", help="result file, '-' for stdout (default: result.json)")
    p.add_argument("--csv", type=Path, help="also write the per-step traces of trial 0 as CSV")
    p.add_argument(
        "--log", type=Path, help="run on a recorded CSV log (time,position,force[,contact]) instead of a simulation"
    )
    p.add_argument("--preset", choices=list(PRESETS), help="parameter preset (default: virtual)")
    p.add_argument("--filters", help=f"comma-separated, from {','.join(NAMES)} (default: {','.join(DEFAULT_FILTERS)})")
    p.add_argument("--models", help=f"comma-separated, from {','.join(MODEL_NAMES)} (default: both)")
    p.add_argument("--trials", type=int, help="independent trials (default: 1)")
    p.add_argument("--seed", type=int, help="random seed (default: 0)")
    p.add_argument("--traces", choices=TRACE_LEVELS, help="per-step traces to keep (default: summary)")
    p.add_argument("--no-kalman", action="store_true", help="skip the Kalman baseline")
    p.add_argument(
        "--baselines",
        help=f"comma-separated baseline detectors, from {','.join(BASELINE_NAMES)} (default: all; "
        "tuned on unscored trials, or in-sample on a --log)",
    )
    p.add_argument("--no-baselines", action="store_true", help="run no baseline detector")
    p.add_argument(
        "--estimate-wall",
        action="store_true",
        help="estimate the wall (and K, C where their prior is not 'known') from the priors "
        "--wall-prior… instead of giving it to the filters; the default with --log and no --wall",
    )
    p.add_argument("--quiet", "-q", action="store_true", help="no progress or summary table")
    p.add_argument(
        "--scheduler",
        metavar="ADDRESS",
        help="run on this existing Dask cluster (tcp://HOST:8786; "
        "default: $CSFILTER_SCHEDULER if set, else in this process)",
    )
    g = p.add_argument_group("parameters (see `csfilter schema`)")
    for spec in SCHEMA:
        unit = f" [{spec.unit}]" if spec.unit else ""
        rng = f"; {', '.join(spec.choices)}" if spec.choices else f"; {spec.lo:g} to {spec.hi:g}"
        g.add_argument(
            _flag(spec.name),
            dest=f"param_{spec.name}",
            metavar="X" if spec.kind != "choice" else "{" + ",".join(spec.choices) + "}",
            type=str,
            help=f"{spec.label}{unit} (default {spec.default}{rng})",
        )
    p.set_defaults(func=_cmd_run)


def _parse_value(spec_kind: str, raw: str) -> Any:
    if spec_kind == "choice":
        return raw
    try:
        return float(raw) if spec_kind == "float" else (int(raw) if raw.lstrip("-").isdigit() else float(raw))
    except ValueError:
        return raw  # validation reports it with the allowed range


def config_from_args(args: argparse.Namespace) -> dict[str, Any]:
    """The config dict: file, then flags."""
    from .params import SCHEMA, ConfigError

    data: dict[str, Any] = {}
    if args.config is not None:
        problem = _unreadable(args.config)
        if problem:
            raise ConfigError([("", f"config file {problem}")])
        try:
            data = json.loads(args.config.read_text(encoding="utf-8-sig"))
        except OSError as e:
            raise ConfigError([("", f"config file {args.config}: {e.strerror or e}")]) from None
        except UnicodeDecodeError as e:
            raise ConfigError([("", f"{args.config} is not UTF-8 text ({e.reason} at byte {e.start})")]) from None
        except json.JSONDecodeError as e:
            raise ConfigError([("", f"{args.config} is not valid JSON: {e}")]) from None
        except RecursionError:
            raise ConfigError([("", f"{args.config} is not valid JSON: nested too deeply to read")]) from None
        except ValueError:  # an integer of more digits than Python converts
            raise ConfigError(
                [("", f"{args.config} is not valid JSON: it holds an integer too long to read (more than 4300 digits)")]
            ) from None
        if not isinstance(data, dict):
            raise ConfigError([("", f"{args.config} must hold a JSON object")])
        if "fit" in data and isinstance(data.get("config"), dict):
            data = dict(data["config"])  # a file of `csfilter fit`: its fitted config
    for key in ("preset", "trials", "seed", "traces"):
        if getattr(args, key) is not None:
            data[key] = getattr(args, key)
    for key in ("filters", "models", "baselines"):
        if getattr(args, key) is not None:
            data[key] = [s.strip() for s in getattr(args, key).split(",") if s.strip()]
    if args.no_kalman:
        data["kalman"] = False
    if args.no_baselines:
        data["baselines"] = []
    if args.estimate_wall:
        data["wall"] = "estimated"
    params = dict(data.get("params", {})) if isinstance(data.get("params", {}), dict) else data.get("params")
    for spec in SCHEMA:
        raw = getattr(args, f"param_{spec.name}")
        if raw is not None and isinstance(params, dict):
            params[spec.name] = _parse_value(spec.kind, raw)
    if params:
        data["params"] = params
    return data


class _Progress:
    """A progress bar on stderr: redrawn on a terminal, a line per 10 % otherwise."""

    def __init__(self, enabled: bool):
        self.enabled = enabled
        self.tty = sys.stderr.isatty()
        self.t0 = time.perf_counter()
        self.last = 0.0
        self.decile = 0

    def __call__(self, frac: float) -> None:
        if not self.enabled:
            return
        now = time.perf_counter()
        el = now - self.t0
        eta = el / frac * (1 - frac) if frac > 0 else 0.0
        text = f"{100 * frac:5.1f}%  {el:6.1f} s elapsed, ~{eta:5.1f} s left"
        if self.tty:
            if now - self.last < 0.2 and frac < 1:
                return
            self.last = now
            sys.stderr.write(f"\r[{'#' * int(30 * frac):<30}] {text}" + ("\n" if frac >= 1 else ""))
        elif int(frac * 10) > self.decile:
            self.decile = int(frac * 10)
            sys.stderr.write(f"progress {text}\n")
        sys.stderr.flush()


def _unreadable(path: Path) -> str | None:
    """Why ``path`` cannot be read as a file, or None."""
    if not path.exists():
        return f"{path} not found"
    if path.is_dir():
        return f"{path} is a folder, not a file"
    return None


def _unwritable(path: Path) -> str | None:
    """Why a file cannot be written at ``path``, or None (checked before a run, not after it)."""
    if path.is_dir():
        return f"{path} is a folder; give a file name"
    folder = path.parent
    if not folder.exists():
        return f"the folder {folder} does not exist (create it first)"
    if not folder.is_dir():
        return f"{folder} is not a folder"
    if not os.access(folder, os.W_OK) or (path.exists() and not os.access(path, os.W_OK)):
        return f"{path} cannot be written (permission denied)"
    return None


class PathError(ValueError):
    """A file given on the command line cannot be read or written."""


def _check_paths(args: argparse.Namespace) -> None:
    problems = []
    if args.log is not None and (why := _unreadable(args.log)):
        problems.append(f"--log: log file {why}")
    if args.out != "-" and (why := _unwritable(Path(args.out))):
        problems.append(f"--out: {why}")
    if args.csv is not None and (why := _unwritable(args.csv)):
        problems.append(f"--csv: {why}")
    if problems:
        raise PathError("; ".join(problems))


def compile_kernels(quiet: bool = False) -> None:
    """Load or compile the kernels, with one progress line on stderr while they compile."""
    from .kernel_cache import ProgressLine, ensure_compiled

    line = ProgressLine(enabled=not quiet)
    try:
        ensure_compiled(line)
    finally:
        line.finish()


def _cmd_run(args: argparse.Namespace) -> int:
    from .params import RunConfig
    from .runner import Stepper
    from .scenario import TrajectoryScenario, load_log, log_config, log_wall_defaults

    _check_paths(args)
    data = config_from_args(args)
    trajectory = None
    note = None
    if args.log is not None:
        try:
            trajectory = load_log(args.log)
        except OSError as e:
            raise PathError(f"--log: cannot read {args.log}: {e.strerror or e}") from None
        data, note = log_wall_defaults(data, trajectory)
        cfg = log_config(RunConfig.from_dict(data), trajectory)
    else:
        cfg = RunConfig.from_dict(data)
    if note and not args.quiet:
        print(f"csfilter: {note} (give --wall X to fix it, or --wall-prior… to set the prior)", file=sys.stderr)
    address = getattr(args, "scheduler", None) or os.environ.get("CSFILTER_SCHEDULER")
    if address:  # the same Stepper.run, as a task on a cluster (the app's job system; its workers
        # make the kernels ready themselves)
        trials = trajectory.trials if trajectory is not None else cfg.trials
        work = cfg.work(trials)
        try:
            body, csv = extensions.cluster().run(address, cfg, trajectory, _Progress(not args.quiet and work > 2e7))
        except extensions.ClusterUnavailable as e:
            print(f"csfilter: {e}", file=sys.stderr)
            return 2
        doc = json.loads(body)
        csv_text = None if csv is None else csv.decode()
        elapsed = float(doc["elapsed_s"])
        summary = (trials, cfg.params.steps, len(cfg.pairs))
    else:
        compile_kernels(args.quiet)  # after the input is validated: a typo never waits for a compile
        scenario = TrajectoryScenario(trajectory) if trajectory is not None else None
        stepper = Stepper(cfg, scenario)
        work = cfg.work(stepper.trials, stepper.steps)
        progress = _Progress(not args.quiet and work > 2e7)
        summary = (stepper.trials, stepper.steps, len(stepper.filters))
        result = stepper.run(progress=progress)
        doc = result.to_json()
        csv_text = result.to_csv() if args.csv is not None else None
        elapsed = result.elapsed_s
    text = json.dumps(doc, allow_nan=False)
    if args.out == "-":
        sys.stdout.write(text + "\n")
    else:
        Path(args.out).write_text(text)
    if args.csv is not None:
        if csv_text is None:
            raise ValueError("this run recorded no traces; run it with traces 'summary' or 'all' to write --csv")
        args.csv.write_text(csv_text)
    if not args.quiet and args.out != "-":
        print(_table(doc))
        for line in _map_lines(doc):
            print(line)
        print(
            f"{summary[0]} trial(s) × {summary[1]} steps × {summary[2]} filter(s), "
            f"{cfg.params.particles} particles: {elapsed:.2f} s. Result: {args.out}"
        )
    return 0


_SHOWN_TRIALS = 5  # trials whose evidences the CLI prints (all of them are in the result)


def _best_moving(m: dict[str, Any]) -> list[str]:
    """wall_motion auto: per trial, the moving candidate with the highest evidence, as the CLI
    names it (the random walk with its size)."""
    moving = [
        (c, ev) for c, ev in zip(m["candidates"], m["evidence_by_candidate"], strict=True) if c["motion"] != "static"
    ]
    names = [c["motion"] + (f" {c['walk_std']:g} m/√s" if "walk_std" in c else "") for c, _ in moving]
    out = []
    for t in range(len(m["evidence_static"])):
        values = [-math.inf if ev[t] is None else ev[t] for _, ev in moving]
        out.append(names[values.index(max(values))])
    return out


def _jump(m: dict[str, Any]) -> str:
    """How a wall re-estimated at each contact phase jumps, as the CLI says it."""
    return "a new draw of its prior" if m["jump"] == "prior" else f"{m['jump_std']:g} m"


def _map_lines(doc: dict[str, Any]) -> list[str]:
    """What a run with the wall estimated should say besides its table: the wall prior, the model
    evidence of each filter's wall motion and the choice (``wall_motion`` auto), and warnings."""
    lines = []
    if "map_prior" in doc:
        lines.append(f"wall prior: {doc['map_prior']['wall']}")
    for name, m in doc.get("wall_motion", {}).items():
        if "evidence_static" not in m:
            ev = ", ".join("-inf" if v is None else f"{v:.1f}" for v in m["evidence"][:_SHOWN_TRIALS])
            ev += ", …" if len(m["evidence"]) > _SHOWN_TRIALS else ""
            how = f"walk {m['walk_std']:g} m/√s" if "jump" not in m else f"jump per contact phase: {_jump(m)}"
            lines.append(f"{name}: moving wall ({how}), log evidence per trial {ev}")
            continue
        per = []
        for s_, m_, b, c, w, weak in zip(
            m["evidence_static"],
            m["evidence_moving"],
            _best_moving(m),
            m["chosen"],
            m["chosen_walk_std"],
            m["within_noise"],
            strict=True,
        ):
            s_txt = "-inf" if s_ is None else f"{s_:.1f}"
            m_txt = "-inf" if m_ is None else f"{m_:.1f}"
            size = "" if w is None else f" {w:g} m/√s"
            per.append(f"{s_txt} vs {m_txt} ({b}) → {c}{size}{' (within noise)' if weak else ''}")
        more = f"; … {len(per) - _SHOWN_TRIALS} more trial(s) in the result" if len(per) > _SHOWN_TRIALS else ""
        sizes = ", ".join(f"{w:g}" for w in m["walk_sizes"])
        joint = m["joint_choice"] + ("" if m["joint_walk_std"] is None else f" {m['joint_walk_std']:g} m/√s")
        lines.append(
            f"{name}: wall motion auto, log evidence static vs the best moving (walk {sizes} m/√s; "
            f"jump per contact phase: {_jump(m)}): {'; '.join(per[:_SHOWN_TRIALS])}{more}; "
            f"moving chosen in {100 * m['moving_rate']:.0f} % of trials; over all trials: {joint}"
        )
    lines += [f"warning: {w}" for w in doc.get("warnings", [])]
    return lines


_CELL = 12  # characters per table column: headings wrap onto lines of this width


def _met(doc: dict[str, Any]) -> set[str]:
    """What the run of a result ``doc`` has, as the metrics' needs name it (:data:`csfilter.metrics.NEEDS`)."""
    sc = doc["scenario"]
    met = {"particles"}
    met |= {"truth"} if sc.get("has_truth") else set()
    met |= {"contact"} if sc.get("has_contact") else set()
    if doc["config"].get("wall") == "estimated":
        met |= {"map"} | ({"true wall"} if (sc.get("map_truth") or {}).get("wall") is not None else set())
    return met


def _columns(doc: dict[str, Any], title: str, table: str, needs: str | None = None) -> list[str]:
    """The run table ``table`` of the declared metrics that this run can show
    (:func:`csfilter.metrics.shown`): the headings (wrapped), a rule and one row per filter (those
    holding ``needs``, if given), each metric's mean over trials × its column's scale."""
    import textwrap

    from .metrics import shown

    cols = [(c.name, c.column) for c in shown(table, _met(doc)) if c.column is not None]
    heads = [textwrap.wrap(col.heading + (f" ({col.unit})" if col.unit else ""), _CELL) for _, col in cols]
    depth = max((len(h) for h in heads), default=1)
    lines = [
        (title if i == depth - 1 else "").ljust(16)
        + "".join(f" {(h[i - depth + len(h)] if i >= depth - len(h) else ''):>{_CELL}}" for h in heads).rstrip()
        for i in range(depth)
    ]
    lines.append("-" * (16 + (_CELL + 1) * len(heads)))
    for name, m in doc["metrics"].items():
        if needs is not None and needs not in m:
            continue
        cells = []
        for key, col in cols:
            s = m.get(key)
            cells.append(f" {s['mean'] * col.scale:>{_CELL}.3f}" if s and s["mean"] is not None else f" {'-':>{_CELL}}")
        lines.append(f"{name:<16}" + "".join(cells))
    return lines


def _table(doc: dict[str, Any]) -> str:
    lines = _columns(doc, "filter", "run")
    onset = doc["scenario"]["onset_time"]
    lines.append(f"true contact onset: {onset:.4f} s" if onset is not None else "no true contact in this run")
    if doc.get("scores"):
        lines += ["", _events_table(doc)]
    if doc["config"].get("wall") == "estimated":
        lines += ["", _map_table(doc)]
    return "\n".join(lines)


def _events_table(doc: dict[str, Any]) -> str:
    """Every lane's events at its own threshold and its scores: recall at ≤ 1 false alarm per
    second (the threshold read off its ROC) and the Brier score's reliability and resolution."""
    cols = [
        ("touch_recall", 1, "touch recall"),
        ("lift_recall", 1, "lift recall"),
        ("false_touch_rate", 1, "false touch /s"),
        ("false_lift_rate", 1, "false lift /s"),
    ]
    head = f"{'events':<16}" + "".join(f"{c[2]:>16}" for c in cols)
    head += f"{'recall @≤1 FA/s':>17}{'at threshold':>14}{'Brier rel':>11}{'Brier res':>11}"
    lines = [head, "-" * len(head)]

    def cell(v: float | None, width: int, fmt: str = ".3f") -> str:
        return f"{v:>{width}{fmt}}" if v is not None else f"{'-':>{width}}"

    for name, sc in doc["scores"].items():
        m = doc["metrics"].get(name, {})
        row = f"{name:<16}" + "".join(cell((m.get(k) or {}).get("mean"), 16) for k, _, _ in cols)
        op = sc.get("at_false_rate")
        row += cell(op["recall"] if op else None, 17) + cell(op["threshold"] if op else None, 14, ".4g")
        b = sc.get("brier") or {}
        row += cell(b.get("reliability"), 11, ".4f") + cell(b.get("resolution"), 11, ".4f")
        lines.append(row)
    info = doc.get("baselines")
    if info:
        t = info["tuning"]
        where = {
            "simulated": f"tuned on {len(t['trial_ids'])} unscored trial(s) of the same world",
            "in-sample": "tuned in-sample on this log (an upper bound for them)",
            "none": "run at given or default settings (nothing to tune on)",
        }[t["data"]]
        lines.append(f"baselines ({', '.join(info['names'])}): {where}; settings in the result's 'baselines'")
    return "\n".join(lines)


def _map_table(doc: dict[str, Any]) -> str:
    """The wall estimate per filter (means over trials)."""
    lines = _columns(doc, "map", "map", needs="wall_estimate")
    truth = doc["scenario"].get("map_truth", {}).get("wall")
    lines.append(f"true wall: {1e3 * truth:.3f} mm" if truth is not None else "true wall unknown (a recorded log)")
    return "\n".join(lines)


def _cmd_schema(args: argparse.Namespace) -> int:
    from .params import PRESET_DESCRIPTIONS, PRESETS, SCHEMA, preset_params

    doc = {
        "params": [s.to_dict() for s in SCHEMA],
        "presets": PRESETS,
        "preset_descriptions": PRESET_DESCRIPTIONS,
        "preset_params": {name: preset_params(name).to_dict() for name in PRESETS},
    }
    print(json.dumps(doc, indent=2))
    return 0


def _cmd_kernels(args: argparse.Namespace) -> int:
    from . import kernel_cache

    if args.clear:
        removed = kernel_cache.clear()
        print(f"removed {len(removed)} compiled-kernel folder(s) from {kernel_cache.cache_root()}")
        return 0
    compile_kernels(args.quiet)
    st = kernel_cache.status()
    doc: dict[str, Any] = {"root": str(kernel_cache.cache_root()), **st, "groups": []}
    for g in kernel_cache.groups():
        files = [p for p in g.folder.iterdir() if p.suffix in (".nbi", ".nbc")] if g.folder.is_dir() else []
        doc["groups"].append(
            {
                "module": g.module,
                "state": g.state,
                "kernels": len(g.kernels),
                "folder": str(g.folder),
                "files": len(files),
                "bytes": sum(p.stat().st_size for p in files),
            }
        )
    if args.json:
        print(json.dumps(doc, indent=2))
        return 0
    print(f"{st['state']}: {st['detail']}")
    for g in doc["groups"]:
        print(
            f"  {g['module']:<22} {g['state']:<7} {g['kernels']:>3} kernels  {g['bytes'] / 1e6:5.2f} MB  {g['folder']}"
        )
    return 0


def _add_kernels(sub: Any) -> None:
    p = sub.add_parser(
        "kernels",
        help="compile (or check) the filter kernels; show or clear their cache",
        description="Make the compiled kernels ready, as every command that runs the filters does on its "
        "first use: check the cached ones, or compile them once (one process at a time) and cache them. "
        "The cache lives in CSFILTER_CACHE_DIR, else NUMBA_CACHE_DIR, else the per-user cache folder, "
        "one folder per csfilter/numba version, CPU and kernel source.",
    )
    p.add_argument("--clear", action="store_true", help="delete every compiled-kernel folder (all versions)")
    p.add_argument("--json", action="store_true", help="print the state as JSON")
    p.add_argument("--quiet", "-q", action="store_true", help="no progress line while compiling")
    p.set_defaults(func=_cmd_kernels)


def _add_simulate(sub: Any, full: bool = True) -> None:
    """``csfilter simulate``; with ``full`` false only its name and help line (as for ``run``: its
    flags come from the parameter schema)."""
    help_line = "simulate a scenario and write one trial as a CSV log (what the filters see)"
    if not full:
        sub.add_parser("simulate", help=help_line)
        return
    from .params import PRESETS, SCHEMA

    p = sub.add_parser(
        "simulate",
        help=help_line,
        description="Simulate the scenario of a config (a preset, a config file, flags; any truth engine: "
        "the closed-form block or a MuJoCo world) and write one trial as the CSV log that `csfilter run --log` "
        "reads: time, position (the delivered observation), force (the delivered F/T reading), the true "
        "contact flag and input (the known applied force, which a filter with ft_model contact takes). A summary of the trial's truth goes to stderr. --bench prints what the MuJoCo worlds "
        "cost, --sensitivity how their truth moves with MuJoCo's contact parameters.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="examples:\n  csfilter simulate --preset mujoco-foot --trial 3 --out foot.csv\n"
        "  csfilter run --log foot.csv --preset mujoco-foot --wall 0 --filters nipf,fspf\n"
        "  csfilter simulate --bench\n",
    )
    p.add_argument("config", nargs="?", type=Path, help="JSON config (the format csfilter run takes)")
    p.add_argument("--out", "-o", help="the CSV log to write, '-' for stdout")
    p.add_argument("--preset", choices=list(PRESETS), help="parameter preset (default: virtual)")
    p.add_argument("--seed", type=int, help="random seed (default: 0)")
    p.add_argument("--trial", type=int, default=0, help="which trial of the seed (default: 0)")
    p.add_argument("--bench", action="store_true", help="print the cost of 1000 steps of each MuJoCo preset")
    p.add_argument(
        "--sensitivity", action="store_true", help="print the MuJoCo presets' truth over solref, solimp, timestep"
    )
    p.add_argument("--quiet", "-q", action="store_true", help="no summary on stderr")
    g = p.add_argument_group("parameters (see `csfilter schema`)")
    for spec in SCHEMA:
        unit = f" [{spec.unit}]" if spec.unit else ""
        g.add_argument(
            _flag(spec.name),
            dest=f"param_{spec.name}",
            metavar="X" if spec.kind != "choice" else "{" + ",".join(spec.choices) + "}",
            type=str,
            help=f"{spec.label}{unit}",
        )
    p.set_defaults(func=_cmd_simulate, trials=None, traces=None, filters=None, models=None)
    p.set_defaults(no_kalman=False, estimate_wall=False, baselines=None, no_baselines=False)


def _cmd_simulate(args: argparse.Namespace) -> int:
    if args.bench or args.sensitivity:
        from .worlds import measure

        if args.bench:
            print(measure.format_bench(measure.bench()))
        if args.sensitivity:
            print(measure.format_sensitivity(measure.sensitivity()))
        return 0
    if not args.out:
        raise PathError("--out: give the CSV log to write (or '-' for stdout)")
    if args.out != "-" and (why := _unwritable(Path(args.out))):
        raise PathError(f"--out: {why}")
    from .params import ConfigError, RunConfig

    if args.trial < 0:
        raise ConfigError([("trial", f"got {args.trial}; a trial is a whole number ≥ 0")])
    from .scenario import Trajectory, log_text, make_scenario, write_log

    cfg = RunConfig.from_dict(config_from_args(args))
    p = cfg.params
    sc = make_scenario(p, cfg.seed, [args.trial])
    rows = sc.stream().take(p.steps + 1)
    traj = Trajectory(
        p.dt,
        rows.time,
        rows.obs,
        rows.reading,
        true_contact=rows.true_contact,
        true_force=rows.true_force,  # the known applied force ū: the log's input column
        source=f"simulated: {cfg.preset}",
    )
    if args.out == "-":
        sys.stdout.write(log_text(traj))
    else:
        write_log(traj, args.out)
    if not args.quiet:
        contact = rows.true_contact
        events = [] if contact is None else [k for k in range(1, contact.size) if contact[k] != contact[k - 1]]
        times = ", ".join(f"{k * p.dt:.3f}" for k in events[:8]) + (" …" if len(events) > 8 else "")
        where = "stdout" if args.out == "-" else args.out
        print(
            f"csfilter: {p.world} world, preset {cfg.preset}, seed {cfg.seed}, trial {args.trial}: {p.steps + 1} rows "
            f"at {p.dt:g} s; contact changes at {times or 'no row'} s. Log: {where}",
            file=sys.stderr,
        )
    return 0


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The ``csfilter`` parser. Every subcommand is built with its flags, except ``run`` when
    ``command`` names another one (or is ``""``: none, e.g. for ``csfilter --help``); building
    ``run``'s flags imports the parameter schema."""
    parser = argparse.ArgumentParser(
        prog="csfilter",
        description="Particle filters for contact-SLAM: simulate a palm pushed toward a wall, run the SIR, NIPF, "
        "NSPF, PJPF and FSPF filters (rigid or compliant contact) and a Kalman baseline, and measure tracking "
        "and contact prediction.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog=_EPILOG,
    )
    from ._version import __version__

    parser.add_argument("--version", action="version", version=f"csfilter {__version__}")
    from .bench import add_parser as add_bench
    from .paper.command import add_parser as add_reproduce

    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    _add_run(sub, full=command is None or command == "run")
    add_reproduce(sub)
    add_bench(sub)
    for add in extensions.command_adders():  # serve, sweep, startup: registered by the app's package
        add(sub)
    _add_kernels(sub)
    _add_simulate(sub, full=command is None or command == "simulate")
    sp = sub.add_parser(
        "schema",
        help="print the parameter schema and presets as JSON",
        description="Print every parameter (name, label, unit, default, range) and the presets: "
        "each one's overrides, description and complete parameters.",
    )
    sp.set_defaults(func=_cmd_schema)
    return parser


# Commands that run the filters and whose arguments argparse has already checked (``run``
# compiles after validating its config; ``serve`` compiles behind its open port).
_COMPILE_FIRST = ("reproduce", "bench")


def _command(argv: Sequence[str]) -> str:
    """The subcommand ``argv`` names: its first argument that is not an option ("" if none)."""
    return next((a for a in argv if not a.startswith("-")), "")


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser(_command(argv))
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        if args.command in _COMPILE_FIRST:
            compile_kernels(bool(getattr(args, "quiet", False)))
        return int(args.func(args))
    except ValueError as e:  # a ConfigError, a LogFormatError, a PathError
        from .params import ConfigError  # loaded already if it was one

        if not isinstance(e, ConfigError):
            print(f"csfilter: {e}", file=sys.stderr)
            return 2
        print("csfilter: invalid configuration:", file=sys.stderr)
        for path, msg in e.errors:
            # a key may hold a lone surrogate ("\\ud800" in the file), which no stream can encode
            line = f"  {path or '(config)'}: {msg}".encode("utf-8", "backslashreplace").decode("utf-8")
            print(line, file=sys.stderr)
        if e.omitted:
            print(f"  … and {e.omitted} more problem(s) not listed", file=sys.stderr)
        return 2
    except OSError as e:  # e.g. the disk filled up while writing the result
        print(f"csfilter: {e}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("\ncsfilter: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    raise SystemExit(main())
