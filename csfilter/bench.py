"""``csfilter bench``: speed of the engine against peer libraries, the machine's bound, targets.

One run measures everything side by side on this machine, so the ratios are fair even when the
machine is shared (the load is printed before and after):

1. Agreement. Every implementation (:mod:`csfilter._bench_peers`) runs the same filter (rigid
   wall, noisy-input PF, systematic resampling at ESS < N/2) over R seeds; its posterior mean and
   contact-confidence traces are compared with a pool of csfilter runs, against the measured
   spread of csfilter's own pseudo-peers (:class:`~csfilter._bench_peers.Agreement`). An
   implementation that disagrees gets no time.
2. Time per step (median over repeats after a warm-up run; each repeat times S steps and
   subtracts a run of 0 steps, so the prior draw every run starts with is not counted) at 150,
   1e4, 1e6 particles, particle-steps per second, and csfilter's speed-up over each peer
   measured in the same run, the implementations interleaved so they see the same load.
3. A batch of 100 trials × 1000 particles (particle-steps per second).
4. The dashboard's full recompute: ``Session.run`` of the default config (5 filters × 2 models,
   150 particles, Kalman, summary traces) with 1000 steps.
5. Peak memory at 1e6 particles (tracemalloc, which sees numpy's and numba's allocations; and
   the growth of the resident set) against the size of the particle arrays themselves.
6. The machine's bound: memory bandwidth (a large copy), the bytes a particle-step must touch,
   the compute floor (one normal draw and one ``exp`` per particle-step), and how close
   csfilter gets.
7. Linearity in particles, trials and steps, and memory independent of steps without history.
8. The map: the same filter with the wall estimated (resample–move, the default) against the
   wall known, at every size, interleaved like 2.; and the full recompute of 4. with the wall
   estimated.

``--quick`` runs small sizes in seconds; ``--json OUT`` writes every figure.
"""

from __future__ import annotations

import argparse
import functools
import gc
import json
import math
import os
import platform
import sys
import time
import tracemalloc
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from . import __version__, _kernels
from . import _bench_peers as P
from .filters import ParticleFilter
from .params import RunConfig
from .runner import Session

__all__ = ["add_parser", "main"]

# Targets of issue 6 (2 cores).
TARGET_SPEEDUP_SMALL = 5.0  # × fastest peer at 150 particles
TARGET_SPEEDUP_LARGE = 2.0  # × fastest peer at 1e4 and 1e6
TARGET_RECOMPUTE_MS = 50.0
TARGET_BATCH = 1e8  # particle-steps/s
TARGET_MEMORY_RATIO = 2.0
TARGET_MAP_RATIO = 1.5  # wall estimated / wall known, per particle-step at the same size


@dataclass(frozen=True)
class Plan:
    """Sizes of one bench run."""

    sizes: tuple[int, ...]
    agree_steps: int
    agree_seeds: int
    agree_pool: int
    agree_null: int
    repeats: int
    min_seconds: float  # aim for at least this much time per timed run
    max_seconds: float  # skip an implementation whose timed run would take longer
    batch_trials: int
    batch_particles: int
    batch_steps: int
    recompute_steps: int
    recompute_repeats: int
    memory_particles: int
    memory_steps: int
    copy_mb: int


FULL = Plan((150, 10_000, 1_000_000), 1000, 8, 64, 99, 7, 0.4, 60.0, 100, 1000, 300, 1000, 9, 1_000_000, 20, 512)
QUICK = Plan((150, 10_000), 300, 6, 32, 19, 3, 0.05, 5.0, 20, 1000, 50, 1000, 3, 100_000, 10, 64)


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


def _say(text: str = "") -> None:
    print(text, flush=True)


# --------------------------------------------------------------------------- machine
def _loadavg() -> list[float]:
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


def machine() -> dict[str, Any]:
    """nproc, CPU model, load, library versions, numba's threading layer."""
    import numba

    info: dict[str, Any] = {
        "nproc": _kernels.threads(),
        "cpu_count": os.cpu_count(),
        "cpu_model": _cpu_model(),
        "loadavg_start": _loadavg(),
        "python": platform.python_version(),
        "numpy": np.__version__,
        "numba": numba.__version__,
        "csfilter": __version__,
    }
    for impl in P.PEERS:
        if P.available(impl) is None:
            mod = sys.modules.get(impl.library)
            info[impl.library] = str(getattr(mod, "__version__", "installed"))
    return info


# --------------------------------------------------------------------------- timing
def _time_once(fn: Callable[[], object]) -> float:
    t0 = time.perf_counter()
    fn()
    return time.perf_counter() - t0


def _steps_for(impl: P.Implementation, plan: Plan, limit: int) -> tuple[int, int, float]:
    """(steps per run ≤ limit, runs per timed repeat, s/step) so that a repeat lasts about
    min_seconds, from a warm-up run of 3 steps (which also compiles and fills caches)."""
    probe = max(1, min(3, limit))
    per_step = _time_once(lambda: impl.run(probe)) / probe
    steps = int(min(limit, max(probe, math.ceil(plan.min_seconds / max(per_step, 1e-9)))))
    loops = int(max(1, min(100, math.ceil(plan.min_seconds / max(per_step * steps, 1e-9)))))
    return steps, loops, per_step


def time_sizes(plan: Plan, agreed: list[type[P.Implementation]], problem: P.Problem, report: Report) -> None:
    """µs/step of every agreeing implementation at each size, the implementations interleaved in
    every repeat so that they see the same machine load."""
    for n in plan.sizes:
        pr = problem.with_particles(n)
        probed: list[tuple[type[P.Implementation], P.Implementation, int, float]] = []
        for cls in agreed:
            obj = cls(pr, 0)
            steps, _, per_step = _steps_for(obj, plan, pr.steps)
            if per_step * steps * (plan.repeats + 1) > plan.max_seconds:
                report.skipped.append({"implementation": cls.name, "particles": str(n),
                                       "why": f"too slow for this run: ~{per_step * 1e6:,.0f} µs/step"})
                continue
            probed.append((cls, obj, steps, per_step))
        # Every implementation times the same steps (the cost per step changes along the run:
        # resampling is frequent early, contact comes later); fast ones repeat them more often.
        common = min(st for _, _, st, _ in probed)
        impls: list[tuple[type[P.Implementation], P.Implementation, int, int]] = []
        for cls, obj, _, per_step in probed:
            loops = int(max(1, min(200, math.ceil(plan.min_seconds / max(per_step * common, 1e-9)))))
            obj.run(min(common, 20))  # warm-up at the timed size
            impls.append((cls, obj, common, loops))
        times: dict[str, list[float]] = {cls.name: [] for cls, _, _, _ in impls}

        def repeat(o: P.Implementation, steps: int, loops: int) -> float:
            # Time per step without the prior draw every run starts with: (t(S) − t(0)) / S.
            t_steps = _time_once(lambda: [o.run(steps) for _ in range(loops)])
            t_init = _time_once(lambda: [o.run(0) for _ in range(loops)])
            return max(t_steps - t_init, 1e-9) / (steps * loops)

        for _ in range(plan.repeats):
            for cls, obj, steps, loops in impls:
                times[cls.name].append(repeat(obj, steps, loops))
        for cls, _, steps, loops in impls:
            med = float(np.median(times[cls.name]))
            report.timings.append({
                "implementation": cls.name, "particles": n, "steps_per_run": steps, "runs_per_repeat": loops,
                "repeats": plan.repeats, "us_per_step": med * 1e6, "us_per_step_min": min(times[cls.name]) * 1e6,
                "particle_steps_per_s": n / med,
            })
    cs = {r["particles"]: r["us_per_step"] for r in report.timings if r["implementation"] == P.Csfilter.name}
    for r in report.timings:
        if r["particles"] in cs:
            r["csfilter_speedup"] = r["us_per_step"] / cs[r["particles"]]


def _table(report: Report, sizes: tuple[int, ...]) -> str:
    names: list[str] = []
    for r in report.timings:
        if r["implementation"] not in names:
            names.append(r["implementation"])
    cell = {(r["implementation"], r["particles"]): r for r in report.timings}
    head = f"{'implementation':<24}" + "".join(f"{_n(n) + ' particles':>34}" for n in sizes)
    sub = f"{'':<24}" + "".join(f"{'µs/step':>11}{'p-steps/s':>11}{'cs ×':>12}" for _ in sizes)
    lines = [head, sub, "-" * len(head)]
    for name in names:
        row = f"{name:<24}"
        for n in sizes:
            if (name, n) not in cell:
                row += f"{'—':>34}"
                continue
            r = cell[(name, n)]
            sp = r.get("csfilter_speedup")
            ratio = "" if name == P.Csfilter.name or sp is None else f"{sp:.1f}"
            row += f"{_fmt_us(r['us_per_step']):>11}{r['particle_steps_per_s']:>11.2e}{ratio:>12}"
        lines.append(row)
    lines.append("cs × = (peer µs/step) / (csfilter µs/step) in this run: how many times faster csfilter is.")
    return "\n".join(lines)


def _n(n: int) -> str:
    return f"1e{int(math.log10(n))}" if n >= 1000 and 10 ** round(math.log10(n)) == n else str(n)


def _fmt_us(us: float) -> str:
    return f"{us:.1f}" if us < 1000 else f"{us:,.0f}"


# --------------------------------------------------------------------------- agreement
def check_agreement(plan: Plan, problem: P.Problem, report: Report) -> list[type[P.Implementation]]:
    """Run the agreement check; return the implementations that may be timed."""
    pr = problem.with_particles(150)
    t0 = time.perf_counter()
    ref = P.Reference.build(pr, steps=plan.agree_steps, seeds=plan.agree_seeds, pool=plan.agree_pool,
                            null_reps=plan.agree_null)
    _say(f"Agreement at 150 particles, {plan.agree_steps} steps: each implementation over {plan.agree_seeds} "
         f"seeds vs a pool of {plan.agree_pool} csfilter runs; Monte Carlo error from {plan.agree_null} csfilter "
         f"pseudo-peers of {plan.agree_seeds} runs (reference built in {time.perf_counter() - t0:.1f} s)")
    agreed: list[type[P.Implementation]] = [P.Csfilter]
    for impl in P.IMPLEMENTATIONS:
        if impl is P.Csfilter:
            continue
        why = P.available(impl)
        if why is not None:
            report.skipped.append({"implementation": impl.name, "particles": "all", "why": why})
            _say(f"  {impl.name}: not run ({why}); install the extra: pip install -e '.[bench]'")
            continue
        try:
            a = ref.check(impl)
        except Exception as e:  # a peer that cannot express or run the filter is reported, not faked
            report.skipped.append({"implementation": impl.name, "particles": "all", "why": f"{type(e).__name__}: {e}"})
            _say(f"  {impl.name}: failed to run ({type(e).__name__}: {e})")
            continue
        report.agreement.append({"implementation": impl.name, "agrees": a.ok, "D": a.statistic,
                                 "D_per_quantity": a.per_quantity, "null_max": a.limit,
                                 "null_median": float(np.median(a.null)), "zero_spread_mismatches": a.exact_mismatch,
                                 "seeds": a.seeds, "steps": a.steps})
        _say("  " + a.describe())
        if a.ok:
            agreed.append(impl)
        else:
            report.skipped.append({"implementation": impl.name, "particles": "all",
                                   "why": "disagrees with csfilter: no time reported"})
    return agreed


# --------------------------------------------------------------------------- batch, recompute
def measure_batch(plan: Plan, problem: P.Problem, report: Report) -> None:
    pr = problem.with_particles(plan.batch_particles)
    t, steps = plan.batch_trials, plan.batch_steps
    for cls in (P.Csfilter, P.NumpyReference):
        obj = cls(pr, 0, trials=t)  # type: ignore[call-arg]
        runner = obj.run_all if isinstance(obj, P.Csfilter) else obj.run
        runner(min(steps, 5))
        reps = [_time_once(lambda r=runner: r(steps)) - _time_once(lambda r=runner: r(0))  # type: ignore[misc]
                for _ in range(max(2, plan.repeats - 2))]
        med = float(np.median(reps))
        report.batch.append({"implementation": cls.name, "trials": t, "particles": plan.batch_particles,
                             "steps": steps, "seconds": med, "particle_steps_per_s": t * plan.batch_particles * steps / med})


def measure_recompute(plan: Plan, report: Report) -> None:
    cfg = RunConfig.from_dict({"params": {"steps": plan.recompute_steps}})
    Session(cfg).run()  # warm-up
    reps = [_time_once(lambda: Session(cfg).run()) for _ in range(plan.recompute_repeats)]
    report.recompute = {"what": f"Session.run, default config: {len(cfg.pairs)} filter×model pairs, "
                                f"{cfg.params.particles} particles, {plan.recompute_steps} steps, Kalman, "
                                f"traces={cfg.traces}",
                        "ms_median": float(np.median(reps)) * 1e3, "ms_min": min(reps) * 1e3, "repeats": len(reps)}


# --------------------------------------------------------------------------- the map
class CsfilterMap(P.Csfilter):
    """The benchmark's filter with the wall estimated (default prior and method)."""

    name = "csfilter, wall estimated"

    def __init__(self, problem: P.Problem, seed: int, *, trials: int = 1):
        super().__init__(problem, seed, trials=trials)
        self.pf = ParticleFilter("nipf", "rigid", self.p, seed=seed, trial_ids=trials, estimate_map=True)


def measure_map(plan: Plan, problem: P.Problem, report: Report) -> None:
    """µs/step with the wall estimated against known at every size, and the full recompute with
    the wall estimated.

    The cost ratio is the median over at least 9 repeats of the ratio of the two runs timed back
    to back (in alternating order), so that the load of a shared machine, which drifts between
    repeats, cancels in each ratio; both run the same steps, long enough to time (a probe of 50
    steps, or all if fewer, sizes them to about ``min_seconds``)."""
    for n in plan.sizes:
        pr = problem.with_particles(n)
        impls: list[P.Implementation] = [P.Csfilter(pr, 0), CsfilterMap(pr, 0)]
        probe = min(50, pr.steps)
        for obj in impls:
            obj.run(probe)  # warm-up (compiles, fills caches)
        per_step = max(_time_once(functools.partial(obj.run, probe)) / probe for obj in impls)
        steps = int(min(pr.steps, max(probe, math.ceil(plan.min_seconds / max(per_step, 1e-9)))))
        loops = int(max(1, min(200, math.ceil(plan.min_seconds / max(per_step * steps, 1e-9)))))

        def repeat(o: P.Implementation, steps: int = steps, loops: int = loops) -> float:
            t_steps = _time_once(lambda: [o.run(steps) for _ in range(loops)])
            t_init = _time_once(lambda: [o.run(0) for _ in range(loops)])
            return max(t_steps - t_init, 1e-9) / (steps * loops)

        known: list[float] = []
        mapped: list[float] = []
        for k in range(max(plan.repeats, 9)):
            if k % 2:
                mapped.append(repeat(impls[1]))
                known.append(repeat(impls[0]))
            else:
                known.append(repeat(impls[0]))
                mapped.append(repeat(impls[1]))
        ratios = [b / a for a, b in zip(known, mapped, strict=True)]
        report.map_cost.append({"particles": n, "steps": steps, "runs_per_repeat": loops, "repeats": len(ratios),
                                "known_us_per_step": float(np.median(known)) * 1e6,
                                "estimated_us_per_step": float(np.median(mapped)) * 1e6,
                                "ratio": float(np.median(ratios)),
                                "ratio_p25_p75": [float(q) for q in np.quantile(ratios, [0.25, 0.75])]})
    cfg = RunConfig.from_dict({"wall": "estimated", "params": {"steps": plan.recompute_steps}})
    Session(cfg).run()  # warm-up
    reps = [_time_once(lambda: Session(cfg).run()) for _ in range(plan.recompute_repeats)]
    report.map_recompute = {"what": f"Session.run, default config with the wall estimated: {len(cfg.pairs)} pairs, "
                                    f"{cfg.params.particles} particles, {plan.recompute_steps} steps",
                            "ms_median": float(np.median(reps)) * 1e3, "ms_min": min(reps) * 1e3,
                            "repeats": len(reps)}


# --------------------------------------------------------------------------- memory
_RSS_SCRIPT = """
import sys
from pathlib import Path
from csfilter.params import RunConfig
from csfilter.runner import Session
def status(key):
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith(key + ":"):
            return int(line.split()[1]) * 1024
def cfg(n, steps):
    return RunConfig.from_dict({"filters": ["nipf"], "models": ["rigid"], "kalman": False, "traces": "none",
                                "params": {"particles": n, "steps": steps}})
Session(cfg(1000, 5)).run()  # imports and compiled kernels are not the run's memory
before = status("VmRSS")
Path("/proc/self/clear_refs").write_text("5")  # reset the peak (VmHWM) to the current RSS
Session(cfg(int(sys.argv[1]), int(sys.argv[2]))).run()
print(status("VmHWM") - before)
"""


def _rss_growth(particles: int, steps: int) -> dict[str, int]:
    """Growth of the resident set (peak minus before) of a fresh process running the session."""
    import subprocess

    try:
        done = subprocess.run([sys.executable, "-c", _RSS_SCRIPT, str(particles), str(steps)], capture_output=True,
                              text=True, timeout=600, check=True)
        return {"rss_growth_bytes": int(done.stdout.strip().splitlines()[-1])}
    except (OSError, ValueError, IndexError, subprocess.SubprocessError):
        return {}


def session_peak(particles: int, steps: int, trials: int = 1, *, traces: str = "none") -> tuple[int, int]:
    """(tracemalloc peak bytes of a NIPF/rigid ``Session.run``, bytes of its particle arrays)."""
    cfg = RunConfig.from_dict({"filters": ["nipf"], "models": ["rigid"], "kalman": False, "traces": traces,
                               "trials": trials, "params": {"particles": particles, "steps": steps}})
    gc.collect()
    tracemalloc.start()
    try:
        session = Session(cfg)
        session.run()
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    pf = next(iter(session.filters.values()))
    arrays = sum(a.nbytes for a in (pf.x, pf.v, pf.u, pf.penetration_prev, pf.log_weights, pf.contact, pf.lineage))
    return peak, arrays


def measure_memory(plan: Plan, problem: P.Problem, report: Report) -> None:
    n, steps = plan.memory_particles, plan.memory_steps
    session_peak(1000, 5)  # compile outside the measurement
    peak, arrays = session_peak(n, steps)
    rss = _rss_growth(n, steps)
    ref_peak = None
    try:
        gc.collect()
        tracemalloc.start()
        P.NumpyReference(problem.with_particles(n), 0).run(min(steps, 5))
        ref_peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    report.memory = {"particles": n, "steps": steps, "particle_array_bytes": arrays, "tracemalloc_peak_bytes": peak,
                     "ratio": peak / arrays, **rss, "numpy_reference_peak_bytes": ref_peak,
                     "arrays": "x, v, u, penetration_prev, log_weights (float64) and contact (bool): 41 B/particle"}


# --------------------------------------------------------------------------- bound
def measure_bound(plan: Plan, report: Report) -> None:
    """Memory bandwidth (copy), compute floor (normal draw + exp), bytes per particle-step."""
    from numba import njit

    n = plan.copy_mb * 2**20 // 8
    a = np.ones(n)
    b = np.empty(n)
    np.copyto(b, a)
    copy = min(_time_once(lambda: np.copyto(b, a)) for _ in range(5))
    bandwidth = 2 * a.nbytes / copy  # read + write

    @njit(cache=False, nogil=True)
    def normals(rng: Any, out: Any) -> None:
        for i in range(out.shape[0]):
            out[i] = rng.standard_normal()

    @njit(cache=False, nogil=True, error_model="numpy")
    def exps(x: Any, out: Any) -> None:
        for i in range(x.shape[0]):
            out[i] = math.exp(x[i])

    m = 1 << 20
    buf = np.empty(m)
    rng = np.random.default_rng(0)
    normals(rng, buf[:10])
    t_norm = min(_time_once(lambda: normals(rng, buf)) for _ in range(5)) / m
    t_np_norm = min(_time_once(lambda: rng.standard_normal(out=buf)) for _ in range(5)) / m
    src = -np.abs(rng.standard_normal(m))
    exps(src[:10], buf[:10])
    t_exp = min(_time_once(lambda: exps(src, buf)) for _ in range(5)) / m
    # A NIPF rigid step must read and write x, v, log-weight (3 × 8 B each way) and write the
    # contact flag (1 B): 49 B per particle-step at the very least.
    min_bytes = 49
    report.bound = {"copy_bytes": 2 * plan.copy_mb * 2**20, "bandwidth_bytes_per_s": bandwidth,
                    "min_bytes_per_particle_step": min_bytes,
                    "bandwidth_bound_particle_steps_per_s": bandwidth / min_bytes,
                    "normal_draw_ns_numba": t_norm * 1e9, "normal_draw_ns_numpy": t_np_norm * 1e9,
                    "exp_ns": t_exp * 1e9, "compute_floor_ns_per_particle_step": (t_norm + t_exp) * 1e9}


# --------------------------------------------------------------------------- linearity
def measure_linearity(plan: Plan, problem: P.Problem, report: Report) -> None:
    """Time per particle-step across particles, trials and steps; memory vs steps/particles/trials."""
    def per_ps(n: int, trials: int, steps: int) -> float:
        obj = P.Csfilter(problem.with_particles(n), 0, trials=trials)
        obj.run_all(min(steps, 5))
        t = min(_time_once(lambda: obj.run_all(steps)) - _time_once(lambda: obj.run_all(0)) for _ in range(3))
        return max(t, 1e-9) / (n * trials * steps) * 1e9

    big = plan.sizes[-1]
    particles = sorted({1000, 10_000, min(big, 100_000), big})
    rows = {"particles": [{"particles": n, "ns_per_particle_step": per_ps(n, 1, max(3, min(300, 3_000_000 // n)))}
                          for n in particles],
            "trials": [{"trials": t, "ns_per_particle_step": per_ps(1000, t, 100)} for t in (10, 100)],
            "steps": [{"steps": s, "ns_per_particle_step": per_ps(10_000, 1, s)} for s in (100, 1000)]}
    mem_n = 20_000
    mem = {
        "steps": [{"steps": s, "peak_bytes": session_peak(mem_n, s)[0]} for s in (200, 2000)],
        "particles": [{"particles": n, "peak_bytes": session_peak(n, 50)[0]} for n in (mem_n, 10 * mem_n)],
        "trials": [{"trials": t, "peak_bytes": session_peak(2000, 50, t)[0]} for t in (10, 100)],
    }
    report.linearity = {"time": rows, "memory": mem,
                        "memory_note": f"traces='none', NIPF/rigid; steps rows at {mem_n} particles"}


# --------------------------------------------------------------------------- targets
def evaluate_targets(plan: Plan, report: Report) -> None:
    def fastest_peer(n: int) -> dict[str, Any] | None:
        rows = [r for r in report.timings if r["particles"] == n and r["implementation"] in {c.name for c in P.PEERS}]
        return min(rows, key=lambda r: r["us_per_step"]) if rows else None

    for n in plan.sizes:
        target = TARGET_SPEEDUP_SMALL if n <= 150 else TARGET_SPEEDUP_LARGE
        best = fastest_peer(n)
        if best is None:
            report.targets.append({"target": f"≥ {target:g}× fastest peer at {_n(n)} particles", "met": None,
                                   "figure": "no peer measured"})
            continue
        sp = best["csfilter_speedup"]
        report.targets.append({"target": f"≥ {target:g}× fastest peer at {_n(n)} particles", "met": sp >= target,
                               "figure": f"{sp:.1f}× ({best['implementation']}: {_fmt_us(best['us_per_step'])} µs/step)"})
    rc = report.recompute["ms_median"]
    report.targets.append({"target": f"full recompute < {TARGET_RECOMPUTE_MS:g} ms", "met": rc < TARGET_RECOMPUTE_MS,
                           "figure": f"{rc:.1f} ms"})
    cs_batch = next(b for b in report.batch if b["implementation"] == P.Csfilter.name)
    bt = cs_batch["particle_steps_per_s"]
    report.targets.append({"target": f"batch ≥ {TARGET_BATCH:.0e} particle-steps/s ({cs_batch['trials']} × "
                                     f"{cs_batch['particles']})", "met": bt >= TARGET_BATCH, "figure": f"{bt:.2e}"})
    for row in report.map_cost:
        report.targets.append({"target": f"wall estimated ≤ {TARGET_MAP_RATIO:g}× known at {_n(row['particles'])} "
                                         "particles", "met": row["ratio"] <= TARGET_MAP_RATIO,
                               "figure": f"{row['ratio']:.2f}× (median ratio; {_fmt_us(row['estimated_us_per_step'])} "
                                         f"vs {_fmt_us(row['known_us_per_step'])} µs/step)"})
    if report.map_recompute:
        mrc = report.map_recompute["ms_median"]
        report.targets.append({"target": f"full recompute with the wall estimated < {TARGET_RECOMPUTE_MS:g} ms",
                               "met": mrc < TARGET_RECOMPUTE_MS, "figure": f"{mrc:.1f} ms"})
    mr = report.memory["ratio"]
    report.targets.append({"target": f"memory at {_n(report.memory['particles'])} particles ≤ "
                                     f"{TARGET_MEMORY_RATIO:g}× particle arrays",
                           "met": mr <= TARGET_MEMORY_RATIO, "figure": f"{mr:.2f}×"})


# --------------------------------------------------------------------------- output
def _print_report(plan: Plan, report: Report) -> None:
    m = report.machine
    _say()
    _say(_table(report, plan.sizes))
    for s in report.skipped:
        if s["particles"] != "all":
            _say(f"  not timed: {s['implementation']} at {s['particles']} particles ({s['why']})")
    _say()
    for b in report.batch:
        _say(f"Batch {b['trials']} trials × {b['particles']} particles × {b['steps']} steps, {b['implementation']}: "
             f"{b['seconds'] * 1e3:.0f} ms = {b['particle_steps_per_s']:.2e} particle-steps/s")
    rc = report.recompute
    _say(f"Full recompute ({rc['what']}): {rc['ms_median']:.1f} ms median (min {rc['ms_min']:.1f} ms)")
    if report.map_recompute:
        mrc = report.map_recompute
        _say(f"Full recompute with the wall estimated: {mrc['ms_median']:.1f} ms median (min {mrc['ms_min']:.1f} ms)")
    for row in report.map_cost:
        _say(f"Wall estimated vs known (NIPF, rigid, resample–move) at {_n(row['particles'])} particles: "
             f"{_fmt_us(row['estimated_us_per_step'])} vs {_fmt_us(row['known_us_per_step'])} µs/step = "
             f"{row['ratio']:.2f}× (median of {row['repeats']} back-to-back ratios; quartiles "
             f"{row['ratio_p25_p75'][0]:.2f}–{row['ratio_p25_p75'][1]:.2f}×)")
    mem = report.memory
    rss = f", resident-set growth {mem['rss_growth_bytes'] / 1e6:.0f} MB" if "rss_growth_bytes" in mem else ""
    ref = (f"; numpy reference peak {mem['numpy_reference_peak_bytes'] / 1e6:.0f} MB"
           if mem.get("numpy_reference_peak_bytes") else "")
    _say(f"Memory at {mem['particles']:,} particles ({mem['steps']} steps, no history): peak "
         f"{mem['tracemalloc_peak_bytes'] / 1e6:.0f} MB (tracemalloc) = {mem['ratio']:.2f}× the particle arrays "
         f"({mem['particle_array_bytes'] / 1e6:.0f} MB){rss}{ref}")
    bd = report.bound
    cs_big = [r for r in report.timings if r["implementation"] == P.Csfilter.name and r["particles"] == plan.sizes[-1]]
    _say(f"Machine bound: memory bandwidth {bd['bandwidth_bytes_per_s'] / 1e9:.1f} GB/s (copy of "
         f"{bd['copy_bytes'] / 2**21:.0f} MB); a particle-step must touch ≥ {bd['min_bytes_per_particle_step']} B → "
         f"≤ {bd['bandwidth_bound_particle_steps_per_s']:.2e} particle-steps/s from memory. Compute floor per "
         f"particle-step on one core: a normal draw {bd['normal_draw_ns_numba']:.1f} ns (numpy's own: "
         f"{bd['normal_draw_ns_numpy']:.1f} ns) + an exp {bd['exp_ns']:.1f} ns = "
         f"{bd['compute_floor_ns_per_particle_step']:.1f} ns.")
    if cs_big:
        r = cs_big[0]
        ns = 1e9 / r["particle_steps_per_s"]
        _say(f"  csfilter at {_n(r['particles'])} particles: {ns:.1f} ns/particle-step, i.e. "
             f"{49 * r['particle_steps_per_s'] / 1e9:.1f} GB/s of the minimum traffic = "
             f"{100 * r['particle_steps_per_s'] / bd['bandwidth_bound_particle_steps_per_s']:.0f} % of the bandwidth "
             f"bound; {ns / bd['compute_floor_ns_per_particle_step']:.1f}× the one-core compute floor (the rest: "
             f"the model step, sums in particle order, resampling; the floor itself is serial per trial)")
    lin = report.linearity
    if lin:
        t = lin["time"]
        _say("Linearity (ns per particle-step, constant = linear): particles "
             + ", ".join(f"{_n(x['particles'])}: {x['ns_per_particle_step']:.1f}" for x in t["particles"])
             + "; trials (×1000 particles) " + ", ".join(f"{x['trials']}: {x['ns_per_particle_step']:.1f}" for x in t["trials"])
             + "; steps (1e4 particles) " + ", ".join(f"{x['steps']}: {x['ns_per_particle_step']:.1f}" for x in t["steps"]))
        mm = lin["memory"]
        _say("  peak memory without history: steps " + ", ".join(f"{x['steps']}: {x['peak_bytes'] / 1e6:.2f} MB" for x in mm["steps"])
             + "; particles " + ", ".join(f"{x['particles']:,}: {x['peak_bytes'] / 1e6:.2f} MB" for x in mm["particles"])
             + "; trials (2000 particles) " + ", ".join(f"{x['trials']}: {x['peak_bytes'] / 1e6:.2f} MB" for x in mm["trials"]))
    _say()
    _say("Targets (issue 6, this machine):")
    for tg in report.targets:
        mark = "MET " if tg["met"] else ("n/a " if tg["met"] is None else "MISSED")
        _say(f"  [{mark:<6}] {tg['target']}: {tg['figure']}")
    _say()
    _say(f"Machine: {m['nproc']} threads ({m['cpu_count']} CPUs), {m['cpu_model']}; load average "
         f"{' '.join(f'{x:.2f}' for x in m['loadavg_start'])} at start, "
         f"{' '.join(f'{x:.2f}' for x in m.get('loadavg_end', []))} at end (other processes share the cores); "
         f"numpy {m['numpy']}, numba {m['numba']}")


_LINEARITY = True  # tests switch the linearity stage off to stay short


def run_bench(quick: bool = False) -> Report:
    plan = QUICK if quick else FULL
    report = Report(machine=machine())
    m = report.machine
    _say(f"csfilter bench{' --quick' if quick else ''}: {m['nproc']} threads, {m['cpu_model']}, load "
         f"{' '.join(f'{x:.2f}' for x in m['loadavg_start'])}")
    problem = P.make_problem(steps=max(plan.agree_steps, 1000))
    agreed = check_agreement(plan, problem, report)
    _say("Timing …")
    time_sizes(plan, agreed, problem, report)
    measure_batch(plan, problem, report)
    measure_recompute(plan, report)
    measure_map(plan, problem, report)
    measure_memory(plan, problem, report)
    measure_bound(plan, report)
    if _LINEARITY:
        measure_linearity(plan, problem, report)
    evaluate_targets(plan, report)
    report.machine["loadavg_end"] = _loadavg()
    _print_report(plan, report)
    return report


def add_parser(sub: Any) -> None:
    p = sub.add_parser(
        "bench",
        help="speed against peer libraries (FilterPy, pfilter, particles, Stone Soup, numpy)",
        description="Check that every implementation agrees with csfilter, then time them side by side "
        "(150, 1e4, 1e6 particles), a 100-trial batch, the dashboard's full recompute, the cost of estimating "
        "the wall against knowing it, peak memory at 1e6 particles, the machine's memory bandwidth and compute "
        "floor, and linearity; report the targets. "
        "Peers come from the optional extra: pip install -e '.[bench]'.",
    )
    p.add_argument("--quick", action="store_true", help="small sizes, a few seconds")
    p.add_argument("--json", dest="json_out", type=Path, metavar="OUT", help="write every figure to OUT as JSON")
    p.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    report = run_bench(quick=bool(args.quick))
    if args.json_out is not None:
        doc = {k: getattr(report, k) for k in report.__dataclass_fields__}
        args.json_out.write_text(json.dumps(doc, indent=2, default=float))
        _say(f"Wrote {args.json_out}")
    return 0
