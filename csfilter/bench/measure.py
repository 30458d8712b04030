"""What the bench measures, each stage writing its figures into a :class:`Report`.

Every implementation times the same thing: one full run (the prior draw, then every step of
the plan at that size) per repeat, the implementations interleaved within each round so that
they see the same load of a shared machine. The median over repeats is reported. A short probe
(a few steps, after a warm-up that compiles and fills caches) only decides whether a run fits
the plan's time limit and how many repeats it gets; it is never a reported figure.

One job: measuring. Each stage (time_sizes, check_agreement, measure_batch, measure_recompute,
measure_map, measure_memory, measure_bound, measure_linearity) times one figure of the report on
the same Plan and writes it into the same Report; the peers are in peers.py and the verdicts and
printing in report.py.
"""

from __future__ import annotations

import datetime
import functools
import gc
import importlib.metadata
import math
import os
import platform
import subprocess
import sys
import time
import tracemalloc
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .._kernels import pool
from .._version import __version__
from ..filters import ParticleFilter
from ..params import RunConfig
from ..runner import Stepper
from . import peers as P
from .agreement import Reference


@dataclass(frozen=True)
class Plan:
    """Sizes of one bench run. ``steps`` maps each timed size to the steps of its full run."""

    steps: dict[int, int]
    repeats: dict[int, int]  # repeats at each size (fewer for a run that would exceed budget_s)
    budget_s: float  # time a size may take per implementation, beyond its first run
    max_run_s: float  # an implementation whose one run would take longer is not timed at that size
    agree_steps: int
    agree_seeds: int
    agree_pool: int
    agree_null: int
    batch_trials: int
    batch_particles: int
    batch_steps: int
    batch_repeats: int
    recompute_steps: int
    recompute_repeats: int
    memory_particles: int
    memory_steps: int
    map_sizes: tuple[int, ...]
    copy_mb: int
    linearity: bool
    approximate: bool  # figures from shortened runs (``--quick``): printed as approximate

    @property
    def sizes(self) -> tuple[int, ...]:
        return tuple(self.steps)


FULL = Plan(
    steps={150: 1000, 10_000: 1000, 1_000_000: 1000},
    repeats={150: 21, 10_000: 7, 1_000_000: 3},
    budget_s=240.0,
    max_run_s=300.0,
    agree_steps=1000,
    agree_seeds=48,
    agree_pool=256,
    agree_null=99,
    batch_trials=100,
    batch_particles=1000,
    batch_steps=1000,
    batch_repeats=5,
    recompute_steps=1000,
    recompute_repeats=15,
    memory_particles=1_000_000,
    memory_steps=50,
    map_sizes=(150, 10_000, 1_000_000),
    copy_mb=512,
    linearity=True,
    approximate=False,
)
QUICK = Plan(
    steps={150: 1000, 10_000: 200, 1_000_000: 3},
    repeats={150: 3, 10_000: 1, 1_000_000: 1},
    budget_s=1.0,
    max_run_s=2.0,
    agree_steps=300,
    agree_seeds=48,
    agree_pool=256,
    agree_null=99,
    batch_trials=100,
    batch_particles=1000,
    batch_steps=50,
    batch_repeats=2,
    recompute_steps=1000,
    recompute_repeats=3,
    memory_particles=1_000_000,
    memory_steps=4,
    map_sizes=(150, 10_000, 1_000_000),
    copy_mb=64,
    linearity=False,
    approximate=True,
)


@dataclass
class Report:
    """Everything measured, JSON-able."""

    machine: dict[str, Any] = field(default_factory=dict)
    agreement: list[dict[str, Any]] = field(default_factory=list)
    timings: list[dict[str, Any]] = field(default_factory=list)
    batch: list[dict[str, Any]] = field(default_factory=list)
    recompute: dict[str, Any] = field(default_factory=dict)
    memory: dict[str, Any] = field(default_factory=dict)
    bound: dict[str, Any] = field(default_factory=dict)
    linearity: dict[str, Any] = field(default_factory=dict)
    targets: list[dict[str, Any]] = field(default_factory=list)
    skipped: list[dict[str, str]] = field(default_factory=list)
    map_cost: list[dict[str, Any]] = field(default_factory=list)
    map_recompute: dict[str, Any] = field(default_factory=dict)
    plan: dict[str, Any] = field(default_factory=dict)


def say(text: str = "") -> None:
    print(text, flush=True)


# --------------------------------------------------------------------------- machine
def loadavg() -> list[float]:
    try:
        return [float(x) for x in Path("/proc/loadavg").read_text().split()[:3]]
    except OSError:
        return []


def _cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def _affinity() -> list[int]:
    if hasattr(os, "sched_getaffinity"):
        return sorted(os.sched_getaffinity(0))
    return list(range(os.cpu_count() or 1))


def machine() -> dict[str, Any]:
    """Date, CPU model, cores and affinity, load, library versions, the peers found."""
    import numba

    info: dict[str, Any] = {
        "date": datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%d %H:%M UTC"),
        "threads": pool.threads(),
        "cpu_count": os.cpu_count(),
        "affinity": _affinity(),
        "cpu_model": _cpu_model(),
        "loadavg_start": loadavg(),
        "python": platform.python_version(),
        "numpy": np.__version__,
        "numba": numba.__version__,
        "csfilter": __version__,
        "peers": {},
        "peers_missing": {},
    }
    for impl in P.PEERS:
        why = P.available(impl)
        if why is None:
            try:
                info["peers"][impl.name] = importlib.metadata.version(impl.library)
            except importlib.metadata.PackageNotFoundError:
                info["peers"][impl.name] = str(getattr(sys.modules.get(impl.library), "__version__", "installed"))
        else:
            info["peers_missing"][impl.name] = why
    return info


def time_once(fn: Callable[[], object]) -> float:
    t0 = time.perf_counter()
    fn()
    return time.perf_counter() - t0


def timed(fn: Callable[[], object]) -> tuple[float, float]:
    """(wall seconds, CPU seconds of the whole process: every thread) of one call of ``fn``. The
    CPU time is what the work cost whatever share of a loaded machine it was given; CPU ÷ wall is
    how many cores it kept busy on average."""
    w0, c0 = time.perf_counter(), time.process_time()
    fn()
    return time.perf_counter() - w0, time.process_time() - c0


def cpu_once(fn: Callable[[], object]) -> float:
    """CPU seconds of the calling thread for one call of ``fn`` (a single-threaded kernel): what it
    costs, whatever share of a loaded machine it was given."""
    t0 = time.thread_time()
    fn()
    return time.thread_time() - t0


# --------------------------------------------------------------------------- full runs
PREDICT_FACTOR = 3.0


def time_sizes(plan: Plan, agreed: list[type[P.Implementation]], problem: P.Problem, report: Report) -> None:
    """Seconds per full run of every agreeing implementation at each size (median of its
    repeats), interleaved round by round.

    Whether a run fits ``max_run_s`` is predicted two ways, both of which overestimate, and the
    smaller prediction is used: from a probe of the first few steps (the steps that resample
    most: it overestimated FilterPy's run at 1e6 sixfold), and from the implementation's full
    runs at the previous size, PREDICT_FACTOR × its time per particle-step there (the cost per
    particle-step grows with N once the arrays leave the cache, but a per-step fixed cost makes
    a small size's rate too high). The peer predicted fastest is timed even beyond the limit, so
    that every speed-up has a figure. The repeats are set from the first measured run."""
    rate: dict[str, tuple[int, float]] = {}  # name → (size, s per particle-step of its full runs there)
    for n, steps in plan.steps.items():
        t_size = time.perf_counter()
        pr = problem.with_particles(n)
        impls: list[tuple[type[P.Implementation], P.Implementation]] = []
        times: dict[str, list[float]] = {}
        cpus: dict[str, list[float]] = {}
        over: list[tuple[float, type[P.Implementation], P.Implementation, str]] = []
        for cls in agreed:
            obj = cls(pr, 0)
            obj.run(1)  # warm-up: compiles, fills caches
            probe = min(steps, max(2, min(10, 5_000_000 // n)))
            t_probe, c_probe = timed(functools.partial(obj.run, probe))
            estimate = t_probe / probe * steps
            how = f"from its first {probe} steps"
            if cls.name in rate:
                n0, per_ps = rate[cls.name]
                if PREDICT_FACTOR * per_ps * n * steps < estimate:
                    estimate = PREDICT_FACTOR * per_ps * n * steps
                    how = f"{PREDICT_FACTOR:g}× its time per particle-step in full runs at {n0:,} particles"
            times[cls.name] = [t_probe] if probe == steps else []  # a probe of the whole run is a repeat
            cpus[cls.name] = [c_probe] if probe == steps else []
            if estimate > plan.max_run_s and cls is not P.Csfilter:  # csfilter is what is measured
                over.append((estimate, cls, obj, how))
                continue
            impls.append((cls, obj))
        _keep_a_peer(plan, n, steps, impls, over, report)
        reps = {cls.name: plan.repeats[n] for cls, _ in impls}
        for r in range(plan.repeats[n]):
            for cls, obj in impls:
                if len(times[cls.name]) < reps[cls.name]:
                    wall, cpu = timed(functools.partial(obj.run, steps))
                    times[cls.name].append(wall)
                    cpus[cls.name].append(cpu)
                if r == 0:  # as many repeats as fit the budget, from the first measured run
                    reps[cls.name] = int(max(1, min(plan.repeats[n], 1 + plan.budget_s // times[cls.name][0])))
        say(
            f"  {n:,} particles × {steps} steps: {len(impls)} implementations timed in "
            f"{time.perf_counter() - t_size:.0f} s"
        )
        _record_timings(report, impls, times, cpus, n, steps, rate)
    cs = {row["particles"]: row for row in report.timings if row["implementation"] == P.Csfilter.name}
    for row in report.timings:
        if row["particles"] in cs:
            row["csfilter_speedup"] = row["run_s"] / cs[row["particles"]]["run_s"]
            row["csfilter_cpu_speedup"] = row["cpu_s"] / max(cs[row["particles"]]["cpu_s"], 1e-12)


def _keep_a_peer(
    plan: Plan,
    n: int,
    steps: int,
    impls: list[tuple[type[P.Implementation], P.Implementation]],
    over: list[tuple[float, type[P.Implementation], P.Implementation, str]],
    report: Report,
) -> None:
    """The speed-up target needs a peer: if none fits the limit, the one predicted fastest is
    timed anyway (once, if its run exceeds the budget); the others over the limit are skipped."""
    peer_names = {c.name for c in P.PEERS} if any(P.available(c) is None for c in P.PEERS) else {P.NumpyReference.name}
    timed_peer = any(cls.name in peer_names for cls, _ in impls)
    for estimate, cls, obj, how in sorted(over, key=lambda o: o[0]):
        if not timed_peer and cls.name in peer_names:
            timed_peer = True
            impls.append((cls, obj))
            continue
        report.skipped.append(
            {
                "implementation": cls.name,
                "particles": str(n),
                "why": f"one run of {steps} steps predicted to take {estimate:,.0f} s ({how}) "
                f"> the limit {plan.max_run_s:g} s (--max-run)",
            }
        )


def _record_timings(
    report: Report,
    impls: list[tuple[type[P.Implementation], P.Implementation]],
    times: dict[str, list[float]],
    cpus: dict[str, list[float]],
    n: int,
    steps: int,
    rate: dict[str, tuple[int, float]],
) -> None:
    """Each timed implementation's median run at this size into the report (and its rate into
    ``rate``): wall time (the ratios) and the process's CPU time (what limits it)."""
    for cls, _ in impls:
        t = times[cls.name]
        med = float(np.median(t))
        cpu = float(np.median(cpus[cls.name]))
        rate[cls.name] = (n, med / (n * steps))
        report.timings.append(
            {
                "implementation": cls.name,
                "particles": n,
                "steps": steps,
                "repeats": len(t),
                "run_s": med,
                "run_s_min": min(t),
                "us_per_step": med / steps * 1e6,
                "ns_per_particle_step": med / (steps * n) * 1e9,
                "particle_steps_per_s": n * steps / med,
                "cpu_s": cpu,
                "cpu_us_per_step": cpu / steps * 1e6,
                "cpu_ns_per_particle_step": cpu / (steps * n) * 1e9,
                "cores_busy": cpu / max(med, 1e-12),
            }
        )


# --------------------------------------------------------------------------- agreement
def check_agreement(plan: Plan, problem: P.Problem, report: Report) -> list[type[P.Implementation]]:
    """Run the agreement check; return the implementations that may be timed."""
    pr = problem.with_particles(150)
    t0 = time.perf_counter()
    ref = Reference.build(
        pr, steps=plan.agree_steps, seeds=plan.agree_seeds, pool=plan.agree_pool, null_reps=plan.agree_null
    )
    say(
        f"Agreement at 150 particles, {plan.agree_steps} steps: each implementation over {plan.agree_seeds} "
        f"seeds vs a pool of {plan.agree_pool} csfilter runs; physics, variance ratio, step variance, resamplings per "
        f"run and the particles its resampler is given, each against {plan.agree_null} csfilter pseudo-peers "
        f"(an implementation that runs the same filter is refused with probability ≤ 4/{plan.agree_null + 1}; "
        f"reference built in {time.perf_counter() - t0:.1f} s)"
    )
    agreed: list[type[P.Implementation]] = [P.Csfilter]
    for impl in P.IMPLEMENTATIONS:
        if impl is P.Csfilter:
            continue
        why = P.available(impl)
        if why is not None:
            report.skipped.append({"implementation": impl.name, "particles": "all", "why": why})
            continue
        try:
            a = ref.check(impl)
        except Exception as e:  # a peer that cannot express or run the filter is reported, not faked
            report.skipped.append({"implementation": impl.name, "particles": "all", "why": f"{type(e).__name__}: {e}"})
            say(f"  {impl.name}: failed to run ({type(e).__name__}: {e})")
            continue
        report.agreement.append(
            {
                "implementation": impl.name,
                "agrees": a.ok,
                "checks": a.checks,
                "D": a.statistic,
                "D_per_quantity": a.per_quantity,
                "null_max": a.limit,
                "variance_log_ratio": a.variance,
                "variance_ratio": a.variance_per_quantity,
                "variance_null_max": max(a.variance_null),
                "step_variance_log_ratio": a.step_variance,
                "step_variance_ratio": a.step_ratio,
                "step_variance_null_max": max(a.step_variance_null),
                "resamplings_per_run": a.resamplings,
                "resamplings_pool": a.resamplings_pool,
                "resampling_distance": a.count,
                "resampling_null_max": max(a.count_null),
                "resampler_sizes": list(a.sizes_seen or ()),
                "zero_spread_mismatches": a.exact_mismatch,
                "seeds": a.seeds,
                "steps": a.steps,
            }
        )
        say("  " + a.describe())
        if a.ok:
            agreed.append(impl)
        else:
            report.skipped.append(
                {"implementation": impl.name, "particles": "all", "why": "disagrees with csfilter: no time reported"}
            )
    return agreed


# --------------------------------------------------------------------------- batch, recompute
def measure_batch(plan: Plan, problem: P.Problem, report: Report) -> None:
    """Full runs of a batch of independent trials, csfilter and the numpy reference interleaved."""
    pr = problem.with_particles(plan.batch_particles)
    t, steps = plan.batch_trials, plan.batch_steps
    cs = P.Csfilter(pr, 0, trials=t)
    ref = P.NumpyReference(pr, 0, trials=t)
    runners: list[tuple[str, Callable[[int], object]]] = [(P.Csfilter.name, cs.run_all), (ref.name, ref.run)]
    for _, fn in runners:
        fn(min(steps, 3))
    reps: dict[str, list[float]] = {name: [] for name, _ in runners}
    cpus: dict[str, list[float]] = {name: [] for name, _ in runners}
    for _ in range(plan.batch_repeats):
        for name, fn in runners:
            wall, cpu = timed(functools.partial(fn, steps))
            reps[name].append(wall)
            cpus[name].append(cpu)
    for name, _ in runners:
        med = float(np.median(reps[name]))
        cpu = float(np.median(cpus[name]))
        report.batch.append(
            {
                "implementation": name,
                "trials": t,
                "particles": plan.batch_particles,
                "steps": steps,
                "seconds": med,
                "repeats": plan.batch_repeats,
                "threads": pool.threads(),
                "particle_steps_per_s": t * plan.batch_particles * steps / med,
                "cpu_s": cpu,
                "cpu_ns_per_particle_step": cpu / (t * plan.batch_particles * steps) * 1e9,
                "cores_busy": cpu / max(med, 1e-12),
            }
        )


def recompute_config(steps: int, **extra: Any) -> RunConfig:
    """The dashboard's default config: every filter × model, its particles, Kalman, summary traces."""
    return RunConfig.from_dict({**extra, "params": {"steps": steps}})


def measure_recompute(plan: Plan, report: Report) -> None:
    cfg = recompute_config(plan.recompute_steps)
    Stepper(cfg).run()  # warm-up
    both = [timed(lambda: Stepper(cfg).run()) for _ in range(plan.recompute_repeats)]
    reps = [w for w, _ in both]
    report.recompute = {
        "what": f"Stepper.run, default config: {len(cfg.pairs)} filter×model pairs, "
        f"{cfg.params.particles} particles, {plan.recompute_steps} steps, Kalman, "
        f"traces={cfg.traces}",
        "pairs": len(cfg.pairs),
        "particles": cfg.params.particles,
        "steps": plan.recompute_steps,
        "ms_median": float(np.median(reps)) * 1e3,
        "ms_min": min(reps) * 1e3,
        "cpu_ms_median": float(np.median([c for _, c in both])) * 1e3,
        "repeats": len(reps),
    }


# --------------------------------------------------------------------------- the map
class CsfilterMap(P.Csfilter):
    """The benchmark's filter with the wall estimated (default prior and method, or ``map``: the
    map's settings changed, for the stages of its cost)."""

    name = "csfilter, wall estimated"

    def __init__(self, problem: P.Problem, seed: int, *, trials: int = 1, **map: Any):
        super().__init__(problem, seed, trials=trials)
        p = self.p.replace(**map) if map else self.p
        self.pf = ParticleFilter("nipf", "rigid", p, seed=seed, trial_ids=trials, estimate_map=True)


# The map's cost in stages, each measured by switching the later ones off (the same full run):
# its posterior and the copies alone (map_method naive: no move after a resampling), then the
# Liu–West move of every particle, then the default (the exact move of a touched wall and the
# statistics it reads, every step). What each stage adds is the difference of two neighbours'
# CPU time: an attribution, since a filter that moves its map differently resamples a little
# differently (the steps and particles are the same).
MAP_STAGES: tuple[tuple[str, str, dict[str, str]], ...] = (
    ("posterior", "the posterior (mean, std, quantiles) every step and the copies: no move", {"map_method": "naive"}),
    ("liu_west", "the Liu–West move of every particle at a resampling", {"map_touched_move": "liu-west"}),
    ("exact", "the exact move of a touched wall (the default) and the statistics it carries every step", {}),
)


def measure_map(plan: Plan, problem: P.Problem, report: Report) -> None:
    """The wall estimated against known over full runs at every size, the map's cost in stages
    (:data:`MAP_STAGES`, run beside them), and the full recompute with the wall estimated.

    At each size both run the plan's full run there (the steps of :attr:`Plan.steps`, the whole
    problem at a size it does not time), timed back to back in alternating order, wall and CPU
    time; the cost ratio is the median over the repeats of the two runs' CPU-time ratio (the
    work, whatever share of a loaded machine each was given; the load drifts between repeats and
    cancels in each ratio), the wall-time ratio beside it. Repeats until ``budget_s`` is spent, at
    least 3 and at most 9, but none that would take the size past 3 × ``budget_s``."""
    for n in plan.map_sizes:
        pr = problem.with_particles(n)
        steps = int(min(pr.steps, plan.steps.get(n, pr.steps)))
        # the known wall, then the map's stages (the default last): every one in each repeat, the
        # order rotated from repeat to repeat
        impls: list[P.Implementation] = [P.Csfilter(pr, 0), *(CsfilterMap(pr, 0, **kw) for _, _, kw in MAP_STAGES)]
        for obj in impls:
            obj.run(min(steps, 3))  # warm-up (compiles, fills caches)
        times: list[list[tuple[float, float]]] = [[] for _ in impls]
        t_size = time.perf_counter()
        for k in range(9):
            order = impls[k % len(impls) :] + impls[: k % len(impls)]
            got = {id(o): timed(functools.partial(o.run, steps)) for o in order}
            for j, obj in enumerate(impls):
                times[j].append(got[id(obj)])
            spent = time.perf_counter() - t_size
            enough = spent > plan.budget_s and k >= 2  # at least 3 repeats within the budget
            if enough or spent * (k + 2) / (k + 1) > 3 * plan.budget_s:  # the next would go far beyond
                break
        known, mapped = times[0], times[-1]
        cpu_ratios = [b[1] / max(a[1], 1e-12) for a, b in zip(known, mapped, strict=True)]
        wall_ratios = [b[0] / max(a[0], 1e-12) for a, b in zip(known, mapped, strict=True)]
        # each stage's CPU per particle-step beyond the one before it (the known wall first)
        cpu_ns = [float(np.median([c for _, c in t])) / (steps * n) * 1e9 for t in times]
        stages = [
            {"stage": key, "what": what, "ns_per_particle_step": cpu_ns[j + 1] - cpu_ns[j]}
            for j, (key, what, _) in enumerate(MAP_STAGES)
        ]
        report.map_cost.append(
            {
                "particles": n,
                "steps": steps,
                "runs_per_repeat": 1,
                "repeats": len(cpu_ratios),
                "clock": "CPU time of the process",
                "known_us_per_step": float(np.median([c for _, c in known])) / steps * 1e6,
                "estimated_us_per_step": float(np.median([c for _, c in mapped])) / steps * 1e6,
                "known_wall_us_per_step": float(np.median([w for w, _ in known])) / steps * 1e6,
                "estimated_wall_us_per_step": float(np.median([w for w, _ in mapped])) / steps * 1e6,
                "ratio": float(np.median(cpu_ratios)),
                "ratio_p25_p75": [float(q) for q in np.quantile(cpu_ratios, [0.25, 0.75])],
                "wall_ratio": float(np.median(wall_ratios)),
                "known_ns_per_particle_step": cpu_ns[0],
                "stages": stages,
            }
        )
        say(f"  the map at {n:,} particles × {steps} steps: {len(cpu_ratios)} repeats of {len(impls)} full runs")
    cfg = recompute_config(plan.recompute_steps, wall="estimated")
    Stepper(cfg).run()  # warm-up
    both = [timed(lambda: Stepper(cfg).run()) for _ in range(plan.recompute_repeats)]
    reps = [w for w, _ in both]
    report.map_recompute = {
        "what": f"Stepper.run, default config with the wall estimated: {len(cfg.pairs)} pairs, "
        f"{cfg.params.particles} particles, {plan.recompute_steps} steps",
        "ms_median": float(np.median(reps)) * 1e3,
        "ms_min": min(reps) * 1e3,
        "repeats": len(reps),
    }


# --------------------------------------------------------------------------- memory
_RSS_SCRIPT = """
import sys
from pathlib import Path
from csfilter.params import RunConfig
from csfilter.runner import Stepper
def status(key):
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith(key + ":"):
            return int(line.split()[1]) * 1024
def cfg(n, steps):
    return RunConfig.from_dict({"filters": ["nipf"], "models": ["rigid"], "kalman": False, "traces": "none",
                                "params": {"particles": n, "steps": steps}})
Stepper(cfg(1000, 5)).run()  # imports and compiled kernels are not the run's memory
before = status("VmRSS")
Path("/proc/self/clear_refs").write_text("5")  # reset the peak (VmHWM) to the current RSS
Stepper(cfg(int(sys.argv[1]), int(sys.argv[2]))).run()
print(status("VmHWM") - before)
"""


def rss_growth(particles: int, steps: int) -> dict[str, int]:
    """Growth of the resident set (peak minus before) of a fresh process running the stepper."""
    try:
        done = subprocess.run(
            [sys.executable, "-c", _RSS_SCRIPT, str(particles), str(steps)],
            capture_output=True,
            text=True,
            timeout=600,
            check=True,
        )
        return {"rss_growth_bytes": int(done.stdout.strip().splitlines()[-1])}
    except (OSError, ValueError, IndexError, subprocess.SubprocessError):
        return {}


def session_peak(particles: int, steps: int, trials: int = 1, *, traces: str = "none") -> tuple[int, int]:
    """(tracemalloc peak bytes of a NIPF/rigid ``Stepper.run``, bytes of its particle arrays).

    tracemalloc sees numpy's allocations and those of the compiled kernels (numba's runtime
    allocates through Python's allocator)."""
    cfg = RunConfig.from_dict(
        {
            "filters": ["nipf"],
            "models": ["rigid"],
            "kalman": False,
            "baselines": [],  # the filter's own memory: the detectors' tuning holds up to TUNING_ROWS rows
            "traces": traces,
            "trials": trials,
            "params": {"particles": particles, "steps": steps},
        }
    )
    gc.collect()
    tracemalloc.start()
    try:
        stepper = Stepper(cfg)
        stepper.run()
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    pf = next(iter(stepper.filters.values()))
    arrays = sum(a.nbytes for a in (pf.x, pf.v, pf.u, pf.penetration_prev, pf.log_weights, pf.contact, pf.lineage))
    return peak, arrays


def measure_memory(plan: Plan, problem: P.Problem, report: Report) -> None:
    """Peak memory of a run at ``memory_particles`` two ways, against its particle arrays: the
    target's figure is the larger (tracemalloc misses memory outside Python's allocators; the
    resident set also holds pages freed to the allocator but not to the system)."""
    n, steps = plan.memory_particles, plan.memory_steps
    session_peak(1000, 5)  # compile outside the measurement
    peak, arrays = session_peak(n, steps)
    rss = rss_growth(n, steps)
    gc.collect()
    tracemalloc.start()
    try:
        P.NumpyReference(problem.with_particles(n), 0).run(min(steps, 5))
        ref_peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    worst = max(peak, rss.get("rss_growth_bytes", 0))
    report.memory = {
        "particles": n,
        "steps": steps,
        "particle_array_bytes": arrays,
        "tracemalloc_peak_bytes": peak,
        "tracemalloc_ratio": peak / arrays,
        **rss,
        "peak_bytes": worst,
        "ratio": worst / arrays,
        "numpy_reference_peak_bytes": ref_peak,
        "arrays": "x, v, u, penetration_prev, log_weights (float64), contact (bool), lineage",
    }


# --------------------------------------------------------------------------- bound
def measure_bound(plan: Plan, report: Report) -> None:
    """Memory bandwidth (copy), compute floor (the cheaper normal draw + the cheaper exp, in CPU
    time), bytes per particle-step."""
    from numba import njit

    n = plan.copy_mb * 2**20 // 8
    a = np.ones(n)
    b = np.empty(n)
    np.copyto(b, a)
    copy = min(time_once(lambda: np.copyto(b, a)) for _ in range(5))
    bandwidth = 2 * a.nbytes / copy  # read + write
    # per second of CPU (one thread copies): what a core streams, whatever share it was given
    bandwidth_cpu = 2 * a.nbytes / max(min(cpu_once(lambda: np.copyto(b, a)) for _ in range(5)), 1e-9)

    @njit(cache=False, nogil=True)
    def normals(rng: Any, out: Any) -> None:
        for i in range(out.shape[0]):
            out[i] = rng.standard_normal()

    @njit(cache=False, nogil=True, error_model="numpy")
    def exps(x: Any, out: Any) -> None:
        for i in range(x.shape[0]):
            out[i] = math.exp(x[i])

    # The floor's kernels in CPU time (the calling thread's), so that a loaded machine, which gives
    # them a share of a core, does not inflate them; the wall time beside it gives that share.
    m = 1 << 20
    buf = np.empty(m)
    rng = np.random.default_rng(0)
    normals(rng, buf[:10])
    w0, c0 = time.perf_counter(), time.thread_time()
    t_norm = min(cpu_once(lambda: normals(rng, buf)) for _ in range(5)) / m
    t_np_norm = min(cpu_once(lambda: rng.standard_normal(out=buf)) for _ in range(5)) / m
    # the engine's own normal: Philox4x32-10 and a branch-free Box–Muller, vectorised
    from .._kernels.philox import fill_normals

    fill_normals(1, 2, 0, 0, 0, buf[:10])
    t_philox = min(cpu_once(lambda: fill_normals(1, 2, 0, 0, 0, buf)) for _ in range(5)) / m
    src = -np.abs(rng.standard_normal(m))
    exps(src[:10], buf[:10])
    t_libm = min(cpu_once(lambda: exps(src, buf)) for _ in range(5)) / m
    # The engine's own exp is a branch-free polynomial that vectorises: the floor takes the cheaper.
    from .._kernels.fastmath import exp_array

    exp_array(src[:10], buf[:10])
    t_poly = min(cpu_once(lambda: exp_array(src, buf)) for _ in range(5)) / m
    share = (time.thread_time() - c0) / max(time.perf_counter() - w0, 1e-9)
    t_exp = min(t_libm, t_poly)
    t_norm_best = min(t_norm, t_philox)
    # A NIPF rigid step must read and write x, v, log-weight (3 × 8 B each way) and write the
    # contact flag (1 B): 49 B per particle-step at the very least.
    min_bytes = 49
    cores = len(_affinity())
    floor = (t_norm_best + t_exp) * 1e9
    report.bound = {
        "copy_bytes": 2 * plan.copy_mb * 2**20,
        "bandwidth_bytes_per_s": bandwidth,
        "bandwidth_bytes_per_cpu_s": bandwidth_cpu,
        "min_bytes_per_particle_step": min_bytes,
        "bandwidth_bound_particle_steps_per_s": bandwidth / min_bytes,
        "normal_draw_ns_numba": t_norm * 1e9,
        "normal_draw_ns_numpy": t_np_norm * 1e9,
        "normal_draw_ns_engine": t_philox * 1e9,
        "floor_clock": "CPU time of the calling thread",
        "floor_cpu_share": share,
        "exp_ns": t_exp * 1e9,
        "exp_ns_libm": t_libm * 1e9,
        "exp_ns_engine": t_poly * 1e9,
        "compute_floor_ns_per_particle_step": floor,
        "cores": cores,
        "compute_floor_ns_all_cores": floor / cores,
    }


# --------------------------------------------------------------------------- linearity
def measure_linearity(plan: Plan, problem: P.Problem, report: Report) -> None:
    """Time per particle-step across particles, trials and steps; memory vs steps/particles/trials."""

    def per_ps(n: int, trials: int, steps: int) -> float:
        obj = P.Csfilter(problem.with_particles(n), 0, trials=trials)
        obj.run_all(min(steps, 5))
        t = min(time_once(lambda: obj.run_all(steps)) for _ in range(3))
        return max(t, 1e-9) / (n * trials * steps) * 1e9

    particles = [1000, 10_000, 100_000, 1_000_000]
    rows = {
        "particles": [
            {"particles": n, "ns_per_particle_step": per_ps(n, 1, max(20, min(1000, 30_000_000 // n)))}
            for n in particles
        ],
        "trials": [{"trials": t, "ns_per_particle_step": per_ps(1000, t, 200)} for t in (10, 100)],
        "steps": [{"steps": s, "ns_per_particle_step": per_ps(10_000, 1, s)} for s in (100, 1000)],
    }
    mem_n = 20_000
    mem = {
        "steps": [{"steps": s, "peak_bytes": session_peak(mem_n, s)[0]} for s in (200, 2000)],
        "particles": [{"particles": n, "peak_bytes": session_peak(n, 50)[0]} for n in (mem_n, 10 * mem_n)],
        "trials": [{"trials": t, "peak_bytes": session_peak(2000, 50, t)[0]} for t in (10, 100)],
    }
    report.linearity = {
        "time": rows,
        "memory": mem,
        "memory_note": f"traces='none', NIPF/rigid; steps rows at {mem_n} particles",
    }
