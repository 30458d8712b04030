"""The agreement check: an implementation is timed only if it runs the filter csfilter runs.

Five tests per implementation. The four statistical ones are judged against csfilter's own
null distribution — what the test gives for ``len(null)`` pseudo-peers made of R fresh
csfilter runs each — so no implementation sets its own tolerance:

1. **Physics** (``D``): per step k and quantity q (posterior mean position, contact confidence),
   d = mean over the peer's R runs − mean over a pool of M csfilter runs, z = d / se with
   se² = s²_peer/R + s²_cs/M; D = Σ_q mean_k z² (≈ 2 when both estimate the same posterior;
   steps are correlated, so D fluctuates more than a χ² would). At steps where neither has any
   spread (every particle resting on the wall), the means must agree to ``atol``. The pooled
   se is robust where csfilter's own spread is tiny, but it grows with the peer's spread: tests
   2 and 3 bound that spread.
2. **Variance ratio** (``V``): Σ_k s²_peer / Σ_k s²_cs of the posterior mean position across
   seeds, its |log|: the Monte Carlo error of the estimate, which scales as 1/N. Fewer
   particles or no resampling make it larger, so a noisier, cheaper filter cannot widen test
   1's tolerance. (The contact confidence's ratio is reported, not judged: its spread sits in
   the few steps of contact onset and varies sevenfold between sets of csfilter runs.)
3. **Step variance** (``I``): the same for each step's change of the posterior mean position,
   m_k − m_{k−1}, as |log mean_k (s²_peer,k / s²_cs,k)|. The level's error persists over many
   steps (test 2 sums a few independent values per run); a step's change carries that step's
   fresh Monte Carlo error (the propagated input noise and the resampling, both ∝ 1/N), and each
   step weighs the same, so this test sees a cheaper filter with fewer seeds.
4. **Resampling count** (``C``): resamplings per run of the peer (mean over its R runs) against
   csfilter's pool, |d| / (s_cs·sqrt(1/R + 1/M)). A wider likelihood or a lower ESS threshold
   resamples less often. Only steps before the last count: particles resamples a step's weights
   at the start of the next step.
5. **Particles seen by the resampler**: every resampling of every run must be given exactly N
   weights (exact, no statistics).

Tests 1–4 pass if the statistic is ≤ the largest of the null's. An implementation that runs the
same filter is refused by each with probability 1/(len(null)+1), by any with at most
4/(len(null)+1); the seeds are fixed, so the outcome is deterministic.

Power and false refusals, measured at 150 particles × 300 steps against the reference the tests
build (a pool of M = 256 csfilter runs, nulls of 99 pseudo-peers), over 20 disjoint sets of R
seeds of each implementation: with R = 48 a peer running N/3 particles behind a faked resampler
tally was refused in 20 of 20 sets (by tests 2 and 3, each time), the input noise 20 % low in 20
of 20 (test 1: D 6.2–15.4 against the null's largest 4.59), the honest numpy reference in 0 of
20 (D 1.2–4.4). With R = 24: N/3 20 of 20, the input noise only 14 of 20 (the null's largest D
5.92), the honest 0 of 20. With banks of independent runs (thresholds at the null's 99th
percentile), R = 24: the honest numpy reference and FilterPy were refused by one of tests 1–3 in 3
and 2 of 80 sets. With the former setting (R = 6, M = 32, the threshold at the 95th percentile as
with 19 pseudo-peers) test 3 refused N/3 in 80 of 80 sets where test 2 refused 62 %, but the input
noise 20 % low was refused in only 31 % (test 1): that case needs the seeds.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from .._types import F64
from .peers import Csfilter, Implementation, Problem

QUANTITIES = ("mean_x", "confidence")


@dataclass(frozen=True)
class Runs:
    """R runs of one implementation: traces (R, S, 2) and, per run, its resamplings.

    counts : (R,) resamplings of steps 0 … S−2; sizes : particles each resampling was given
    (None when not recorded, e.g. traces loaded from a file).
    """

    traces: F64
    counts: NDArray[np.int64] | None = None
    sizes: tuple[int, ...] | None = None


def _counts_before_last(events: list[tuple[int, int]], steps: int) -> int:
    return sum(1 for k, _ in events if k < steps - 1)


def runs_of(impl: type[Implementation], problem: Problem, seeds: range, steps: int) -> Runs:
    """Run ``impl`` once per seed and keep what its resampler was given."""
    traces: list[F64] = []
    counts: list[int] = []
    sizes: list[int] = []
    for s in seeds:
        obj = impl(problem, s)
        traces.append(obj.run(steps))
        counts.append(_counts_before_last(obj.events, steps))
        sizes.extend(n for _, n in obj.events)
    return Runs(np.stack(traces), np.array(counts, np.int64), tuple(sizes))


def csfilter_runs(problem: Problem, seed: int, runs: int, steps: int) -> Runs:
    """``runs`` independent csfilter runs (the trials of one batch)."""
    cs = Csfilter(problem, seed, trials=runs)
    tr = cs.run_all(steps)
    counts = cs.resampled[:, : max(steps - 1, 0)].sum(axis=1).astype(np.int64)
    return Runs(tr, counts, (cs.n,) * int(counts.sum()))


def csfilter_traces(problem: Problem, seed: int, runs: int, steps: int) -> F64:
    """(runs, steps, 2) traces of ``runs`` independent csfilter runs."""
    return csfilter_runs(problem, seed, runs, steps).traces


def traces(impl: type[Implementation], problem: Problem, seeds: range, steps: int) -> F64:
    """(len(seeds), steps, 2) traces (mean_x, confidence) of ``impl``, one run per seed."""
    return runs_of(impl, problem, seeds, steps).traces


def statistic(peer: F64, pool: F64, atol: float = 1e-9) -> tuple[float, dict[str, float], int]:
    """(D, D per quantity, count of zero-spread steps that differ by more than atol)."""
    per: dict[str, float] = {}
    mismatch = 0
    for j, q in enumerate(QUANTITIES[: peer.shape[2]]):
        a, b = peer[:, :, j], pool[:, :, j]
        d = a.mean(axis=0) - b.mean(axis=0)
        se = np.sqrt(a.var(axis=0, ddof=1) / a.shape[0] + b.var(axis=0, ddof=1) / b.shape[0])
        spread = se > atol
        z = d[spread] / se[spread]
        per[q] = float(np.mean(z * z)) if z.size else 0.0
        mismatch += int(np.count_nonzero(np.abs(d[~spread]) > atol))
    return sum(per.values()), per, mismatch


def variance_ratio(peer: F64, pool: F64, atol: float = 1e-9) -> tuple[float, dict[str, float]]:
    """(|log(Σ_k s²_peer / Σ_k s²_cs)| of the posterior mean position, the ratio per quantity),
    over the steps where csfilter's runs spread."""
    per: dict[str, float] = {}
    for j, q in enumerate(QUANTITIES[: peer.shape[2]]):
        vp, vc = peer[:, :, j].var(axis=0, ddof=1), pool[:, :, j].var(axis=0, ddof=1)
        keep = np.sqrt(vc) > atol
        per[q] = float(vp[keep].sum() / vc[keep].sum()) if keep.any() else 1.0
    v = per[QUANTITIES[0]]
    return (abs(float(np.log(v))) if v > 0 else float("inf")), per


def step_variance_ratio(peer: F64, pool: F64, atol: float = 1e-9) -> tuple[float, float]:
    """(|log mean_k (s²_peer,k / s²_cs,k)|, the mean ratio) of each step's change of the posterior
    mean position across seeds, over the steps where csfilter's changes spread."""
    a, b = np.diff(peer[:, :, 0], axis=1), np.diff(pool[:, :, 0], axis=1)
    vp, vc = a.var(axis=0, ddof=1), b.var(axis=0, ddof=1)
    keep = np.sqrt(vc) > atol
    r = float(np.mean(vp[keep] / vc[keep])) if keep.any() else 1.0
    return (abs(float(np.log(r))) if r > 0 else float("inf")), r


def count_distance(peer: NDArray[np.int64], pool: NDArray[np.int64]) -> float:
    """|mean resamplings per peer run − pool's| in units of csfilter's standard error."""
    d = float(peer.mean() - pool.mean())
    se = float(pool.std(ddof=1)) * float(np.sqrt(1.0 / peer.size + 1.0 / pool.size))
    if se == 0.0:
        return 0.0 if d == 0.0 else float("inf")
    return abs(d) / se


@dataclass(frozen=True)
class Agreement:
    """One implementation's runs against csfilter's, each test with its null (see the module)."""

    name: str
    seeds: int
    steps: int
    statistic: float
    per_quantity: dict[str, float]
    null: tuple[float, ...]
    exact_mismatch: int
    variance: float = 0.0
    variance_per_quantity: dict[str, float] = field(default_factory=dict)
    variance_null: tuple[float, ...] = ()
    step_variance: float = 0.0
    step_ratio: float = 1.0
    step_variance_null: tuple[float, ...] = ()
    resamplings: float | None = None  # the peer's mean per run
    resamplings_pool: float = 0.0
    count: float | None = None
    count_null: tuple[float, ...] = ()
    particles: int = 0
    sizes_seen: tuple[int, ...] | None = None  # distinct particle counts its resampler was given

    @property
    def limit(self) -> float:
        return max(self.null)

    @property
    def checks(self) -> dict[str, bool]:
        """Every test's verdict (True = passes)."""
        out = {"physics": self.statistic <= self.limit and self.exact_mismatch == 0}
        if self.variance_null:
            out["variance"] = self.variance <= max(self.variance_null)
        if self.step_variance_null:
            out["step variance"] = self.step_variance <= max(self.step_variance_null)
        if self.count is not None and self.count_null:
            out["resamplings"] = self.count <= max(self.count_null)
        if self.sizes_seen is not None:
            out["particles seen"] = self.sizes_seen == (self.particles,) or (
                self.sizes_seen == () and self.resamplings_pool == 0.0
            )
        return out

    @property
    def ok(self) -> bool:
        return all(self.checks.values())

    def describe(self) -> str:
        checks = self.checks

        def cmp(name: str) -> str:
            return "≤" if checks.get(name, True) else ">"

        q = ", ".join(f"{k} {v:.2f}" for k, v in self.per_quantity.items())
        failed = [k for k, v in checks.items() if not v]
        verdict = "agrees" if not failed else "DISAGREES (" + ", ".join(failed) + ")"
        extra = f", {self.exact_mismatch} zero-spread steps differ" if self.exact_mismatch else ""
        parts = [f"D = {self.statistic:.2f} [{q}] {cmp('physics')} {self.limit:.2f}{extra}"]
        if self.variance_null:
            vq = ", ".join(f"{k} {v:.2f}" for k, v in self.variance_per_quantity.items())
            parts.append(
                f"variance ratio [{vq}]: |log| {self.variance:.2f} {cmp('variance')} {max(self.variance_null):.2f}"
            )
        if self.step_variance_null:
            parts.append(
                f"step variance ratio {self.step_ratio:.2f}: |log| {self.step_variance:.2f} "
                f"{cmp('step variance')} {max(self.step_variance_null):.2f}"
            )
        if self.count is not None and self.count_null:
            parts.append(
                f"resamplings/run {self.resamplings:.1f} vs {self.resamplings_pool:.1f}: "
                f"{self.count:.1f} se {cmp('resamplings')} {max(self.count_null):.1f}"
            )
        if self.sizes_seen is not None:
            seen = " or ".join(str(s) for s in self.sizes_seen) if self.sizes_seen else "never called"
            parts.append(f"resampler given {seen} (N = {self.particles})")
        return (
            f"{self.name}: {verdict}: "
            + "; ".join(parts)
            + f"; {self.seeds} runs × {self.steps} steps, nulls of {len(self.null)} csfilter pseudo-peers"
        )


@dataclass
class Reference:
    """csfilter's side of the check: a pool of M runs and the null distributions for R runs."""

    problem: Problem
    steps: int
    seeds: int
    pool: F64
    null: tuple[float, ...]
    pool_counts: NDArray[np.int64] = field(default_factory=lambda: np.zeros(0, np.int64))
    variance_null: tuple[float, ...] = ()
    count_null: tuple[float, ...] = ()
    step_variance_null: tuple[float, ...] = ()

    @classmethod
    def build(
        cls, problem: Problem, *, steps: int | None = None, seeds: int = 48, pool: int = 256, null_reps: int = 99
    ) -> Reference:
        steps = problem.steps if steps is None else steps
        ref = csfilter_runs(problem, 10_000, pool, steps)
        assert ref.counts is not None
        d_null, v_null, i_null, c_null = [], [], [], []
        for b in range(null_reps):
            fake = csfilter_runs(problem, 20_000 + b, seeds, steps)
            assert fake.counts is not None
            d_null.append(statistic(fake.traces, ref.traces)[0])
            v_null.append(variance_ratio(fake.traces, ref.traces)[0])
            i_null.append(step_variance_ratio(fake.traces, ref.traces)[0])
            c_null.append(count_distance(fake.counts, ref.counts))
        return cls(
            problem, steps, seeds, ref.traces, tuple(d_null), ref.counts, tuple(v_null), tuple(c_null), tuple(i_null)
        )

    def check(self, impl: type[Implementation], name: str | None = None, *, first_seed: int = 0) -> Agreement:
        """Run ``impl`` over seeds ``first_seed`` … ``first_seed`` + R − 1 and compare it with the pool."""
        seeds = range(first_seed, first_seed + self.seeds)
        return self.compare_runs(runs_of(impl, self.problem, seeds, self.steps), name or impl.name)

    def compare(self, peer: F64, name: str) -> Agreement:
        """Traces only (R, S, 2), e.g. loaded from a file: the physics and variance tests."""
        return self.compare_runs(Runs(peer), name)

    def compare_runs(self, runs: Runs, name: str) -> Agreement:
        peer = runs.traces
        pool = self.pool[:, : peer.shape[1], : peer.shape[2]]
        d, per, mismatch = statistic(peer, pool)
        v, vper = variance_ratio(peer, pool)
        iv, iratio = step_variance_ratio(peer, pool)
        count = (
            None if runs.counts is None or not self.pool_counts.size else count_distance(runs.counts, self.pool_counts)
        )
        return Agreement(
            name,
            int(peer.shape[0]),
            int(peer.shape[1]),
            d,
            per,
            self.null,
            mismatch,
            variance=v,
            variance_per_quantity=vper,
            variance_null=self.variance_null,
            step_variance=iv,
            step_ratio=iratio,
            step_variance_null=self.step_variance_null,
            resamplings=None if runs.counts is None else float(runs.counts.mean()),
            resamplings_pool=float(self.pool_counts.mean()) if self.pool_counts.size else 0.0,
            count=count,
            count_null=self.count_null,
            particles=self.problem.params.particles,
            sizes_seen=None if runs.sizes is None else tuple(sorted(set(runs.sizes))),
        )
