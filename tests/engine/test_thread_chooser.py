"""The chooser between one core and all of them for one trial's chunks (``pool.ThreadChooser``):
what it runs next from what it has measured. (That the choice never changes a result is in
``tests/engine/test_streams.py``.)"""

from __future__ import annotations

import pytest

from csfilter._kernels import pool
from csfilter._kernels.pool import ThreadChooser


def _measured(par_ns: float, serial_ns: float, n: int = 10_000) -> ThreadChooser:
    """A chooser past its first two blocks, each way measured twice at the given cost."""
    ch = ThreadChooser()
    for par, ns in ((True, par_ns), (False, serial_ns), (True, par_ns), (False, serial_ns)):
        ch.record(par, ns * 1e-9 * n, n)
    ch.blocks = 2
    return ch


def test_the_slower_way_is_explored_for_a_quarter_block_in_time_not_in_steps() -> None:
    """Under load the parallel region cost ~1,000 ns per particle-step at 1e4 against 15 ns on one
    core: exploring it for a quarter block of steps (100) cost a second; its block is scaled by the
    cost ratio, at least one step. When the two are close it is the quarter block."""
    n = 10_000
    full = ThreadChooser.WORK // n
    ch = _measured(par_ns=1000.0, serial_ns=15.0, n=n)
    ways = [ch.next(n) for _ in range(2 * ThreadChooser.EXPLORE)]
    explores = [w for w in ways if w[0]]
    assert explores and all(steps == max(1, int(full // 4 * 15.0 / 1000.0)) for _, steps in explores)
    assert all(steps == full for par, steps in ways if not par)
    close = _measured(par_ns=12.0, serial_ns=10.0, n=n)
    explores = [w for w in (close.next(n) for _ in range(2 * ThreadChooser.EXPLORE)) if w[0]]
    assert explores and all(steps == int(full // 4 * 10.0 / 12.0) for _, steps in explores)


def test_the_first_parallel_block_is_not_counted_and_an_explored_way_takes_its_new_sample() -> None:
    """The first parallel block pays numba starting its threads (68 ms for the bench's 1-step
    warm-up at 1e4): it is not counted. The way that runs averages its samples; the way explored
    takes its new sample, so a slow sample of it lasts one exploration."""
    ch = ThreadChooser()
    ch.record(True, 68e-3, 10_000)  # 6,800 ns per particle-step
    assert ch.cost == {}
    ch.record(False, 50e-9 * 10_000, 10_000)
    ch.record(True, 36e-9 * 10_000, 10_000)
    assert ch.cost == {False: pytest.approx(50e-9), True: pytest.approx(36e-9)}
    ch.record(True, 46e-9 * 10_000, 10_000)  # the way that runs: averaged
    assert ch.cost[True] == pytest.approx(36e-9 + ThreadChooser.ALPHA * (46e-9 - 36e-9))
    ch.record(False, 90e-9 * 10_000, 10_000)  # the way explored: replaced, up or down
    assert ch.cost[False] == pytest.approx(90e-9)
    ch.record(False, 30e-9 * 10_000, 10_000)
    assert ch.cost[False] == pytest.approx(30e-9) and not ch.best()
    ch.record(True, 20e-9 * 10_000, 10_000)  # now the way explored
    assert ch.cost[True] == pytest.approx(20e-9) and ch.best()


class _Machine:
    """A model of 2 idle cores at 1e4 particles, as measured in the bench: a step costs 36 µs on
    both cores and 51 µs on one; numba starts its threads in the first parallel call (68 ms) and
    they sleep between calls, waking in ``wake`` seconds; the bench runs its peers for 0.36 s
    between two runs of csfilter."""

    def __init__(self, n: int = 10_000, wake: float = 2e-4) -> None:
        self.n, self.wake, self.t = n, wake, 0.0
        self.started = False
        self.awake = False
        self.par_steps = 0

    def clock(self) -> float:
        return self.t

    def run(self, a: int, b: int, par: bool) -> None:
        if par:
            if not self.started:
                self.t += 0.068
                self.started = True
            elif not self.awake:
                self.t += self.wake
            self.par_steps += b - a
        self.awake = par
        self.t += (b - a) * (36e-6 if par else 51e-6) * self.n / 10_000

    def between_runs(self) -> None:
        self.t += 0.36
        self.awake = False


def _bench_runs(machine: _Machine, runs: int = 7) -> list[tuple[float, int]]:
    """The bench's sequence at 1e4 for one filter: a 1-step warm-up, a 10-step probe, then
    ``runs`` runs of 1000 steps; each run's (seconds, parallel steps)."""
    ch = ThreadChooser()
    got = []
    for steps in (1, 10, *([1000] * runs)):
        t0, p0 = machine.t, machine.par_steps
        pool.pf_block_chosen(ch, machine.n, steps, machine.run, machine.clock)
        got.append((machine.t - t0, machine.par_steps - p0))
        machine.between_runs()
    return got[2:]


def test_starting_the_threads_does_not_keep_a_run_on_one_core() -> None:
    """In the full bench (idle, 2 cores) csfilter's 1e4 runs had a median of 44.8 ms on 1.2 cores
    where alone they take 36 ms on 2: the bench's 1-step warm-up is the first parallel call, so
    the chooser took numba starting its threads (68 ms) for the cost of a parallel step, ran on
    one core, and explored both cores on 1-step blocks (the cost ratio made them short), each
    paying the threads' wake-up. Every timed run now runs on both cores but for its explorations
    of one core."""
    runs = _bench_runs(_Machine())
    for seconds, par_steps in runs:
        assert par_steps >= 900
        assert seconds < 0.040  # 1000 × 36 µs, a wake-up and the explorations on one core (one core: 51 ms)


def test_a_loaded_machine_costs_the_bench_runs_little_on_both_cores() -> None:
    """At load 6.5 a parallel step at 1e4 took 17 ms (1,680 ns per particle-step) against 100 µs
    on one core: the chooser measures both cores on single steps, so the bench's seven runs stay
    within 10 % of one core's time."""

    class Loaded(_Machine):
        def run(self, a: int, b: int, par: bool) -> None:
            self.par_steps += (b - a) if par else 0
            self.t += (b - a) * (16.8e-3 if par else 100e-6)

    runs = _bench_runs(Loaded())
    assert sum(s for s, _ in runs) < 1.1 * 7 * 1000 * 100e-6


def test_the_default_chunks_balance_a_small_trial_over_the_threads() -> None:
    """At 1e4 on 2 threads, chunks of 2048 made 5 chunks, one thread running 3 of them (5,904
    particles): the default takes 4 chunks of 2560 (5,120 / 4,880). From 8 chunks of CHUNK per
    thread, and on one thread, it is CHUNK, or past MAX_CHUNKS chunks of CHUNK the fewest whole
    blocks that make at most MAX_CHUNKS (the chunks the kernels run: ParticleFilter.chunks says
    123 at 1e6, not 489); one block is one chunk."""
    from csfilter._kernels import layout
    from csfilter.filters import default_chunk

    assert default_chunk(10_000, 2) == 2560 and layout.chunks(10_000, 2560) == 4
    assert default_chunk(10_000, 1) == layout.CHUNK
    assert default_chunk(150, 2) == layout.CHUNK
    assert default_chunk(1_000_000, 2) == 8192 and layout.chunks(1_000_000, 8192) == 123
    assert default_chunk(1_000_000, 1) == 8192
    assert default_chunk(layout.MAX_CHUNKS * layout.CHUNK, 2) == layout.CHUNK
    assert default_chunk(layout.MAX_CHUNKS * layout.CHUNK + 1, 2) == layout.CHUNK + layout.BLOCK
    for n in (10_000, 300_000, 1_000_000, 5_000_000):
        for threads in (1, 2, 64):
            assert layout.chunks(n, default_chunk(n, threads)) <= layout.MAX_CHUNKS
    for n in (2049, 4196, 6161, 10_000, 20_000, 30_000):
        c = default_chunk(n, 2)
        assert c % layout.BLOCK == 0 and c <= 2 * layout.CHUNK
        k = layout.chunks(n, c)
        busiest = -(-k // 2) * c
        assert busiest <= -(-layout.chunks(n) // 2) * layout.CHUNK  # never worse than CHUNK's


def test_the_engine_runs_the_chosen_blocks_and_gets_the_serial_bits(monkeypatch: pytest.MonkeyPatch) -> None:
    """A 1e4 trial as the bench runs it (a 1-step warm-up, then a 10-step probe): the first
    parallel block is not counted; both cores are then measured on a block of two steps, its
    first step run on its own (waking the threads), and one core on the rest; the outputs are
    the serial filter's, bit for bit."""
    import numpy as np

    from csfilter.filters import ParticleFilter
    from csfilter.params import tiny_params

    if not pool.may_use_threads():
        pytest.skip("one thread: the chooser is not used")
    p = tiny_params().replace(particles=10_000)
    calls: list[tuple[int, bool]] = []
    real = pool.pf_block_chunks

    def spy(block, steps, scratch, par):  # type: ignore[no-untyped-def]
        calls.append((steps.reading.shape[1], par))
        real(block, steps, scratch, par)

    monkeypatch.setattr(pool, "pf_block_chunks", spy)
    rng = np.random.default_rng(3)
    reading, obs = rng.normal(size=(1, 11)), rng.normal(0.0, 0.01, size=(1, 11))
    outs = []
    for parallel in (None, False):
        pf = ParticleFilter("nipf", "rigid", p, seed=7, trial_ids=1, parallel=parallel)
        pf.initialize(np.zeros(1), np.zeros(1))
        a, _ = pf.step(reading[:, :1], obs[:, :1])
        b, _ = pf.step(reading[:, 1:], obs[:, 1:])
        outs.append(np.concatenate([a, b], axis=1))
        if parallel is None:
            assert calls == [(1, True), (1, True), (1, True), (8, False)]
            assert set(pf._chooser.cost) == {True, False} and pf._chooser.runs == {True: 2, False: 1}
    assert np.array_equal(outs[0], outs[1], equal_nan=True)
