"""Where the work runs: the shared thread pool for trials, numba's threads for one trial's
chunks, and the choice between one core and all of them. None of it changes a result.

Trials are independent: :func:`pf_block_threads` runs groups of trials on Python threads (the
kernels release the GIL), one barrier per block; a single trial with several chunks spreads its
chunks over numba's threads instead (:func:`pf_block_chunks`), one parallel region per step,
when :class:`ThreadChooser` measures that it pays.
"""

from __future__ import annotations

import functools
import itertools
import os
import threading
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from typing import TypeVar

import numba
import numpy as np

from .drivers import BoundBlock
from .layout import Scratch, Steps

# Trials × particles from which a batch spreads its trials over threads.
PARALLEL_WORK = 20_000

_pool: ThreadPoolExecutor | None = None
_pool_lock = threading.Lock()
_local = threading.local()  # .worker is True on the pool's own threads

T = TypeVar("T")


def threads() -> int:
    """Worker threads: NUMBA_NUM_THREADS if set, else the usable CPUs."""
    env = os.environ.get("NUMBA_NUM_THREADS")
    if env and env.isdigit() and int(env) > 0:
        return int(env)
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)


def _mark_worker() -> None:
    _local.worker = True


def run_tasks(tasks: Sequence[Callable[[], T]]) -> list[T]:
    """Run independent tasks (kernels that release the GIL) on the shared thread pool and return
    their results in order. Serial when there is one thread or one task, or when called from a
    pool thread (no nested waits, so no deadlock)."""
    global _pool
    if len(tasks) <= 1 or threads() <= 1 or getattr(_local, "worker", False):
        return [t() for t in tasks]
    with _pool_lock:
        if _pool is None:
            _pool = ThreadPoolExecutor(max_workers=threads(), thread_name_prefix="csfilter", initializer=_mark_worker)
        pool = _pool
    futures = [pool.submit(t) for t in tasks]
    return [f.result() for f in futures]


def may_use_threads() -> bool:
    """Whether a call may spread its work over threads: not on a pool thread (the pool already
    runs independent tasks side by side, one per core) and not with one thread."""
    return threads() > 1 and not getattr(_local, "worker", False)


def pf_block_chunks(block: BoundBlock, steps: Steps, scratch: Scratch, par: bool) -> None:
    """:func:`.drivers.pf_block` over one trial, its chunks on numba's threads if ``par``, handed
    out one at a time so that a thread slowed down by another process takes fewer of them."""
    with numba.parallel_chunksize(1 if par else 0):
        block(0, 1, steps, scratch, par)


def pf_block_threads(block: BoundBlock, steps: Steps, scratches: Sequence[Scratch]) -> None:
    """:func:`.drivers.pf_block` over all trials, the trials split into contiguous groups run on
    the shared thread pool, one group per set of scratch arrays; one wait per call."""
    edges = np.linspace(0, block.trials, len(scratches) + 1).astype(np.int64)
    run_tasks(
        [
            functools.partial(block, int(a), int(b), steps, sc, False)
            for (a, b), sc in zip(itertools.pairwise(edges), scratches, strict=True)
        ]
    )


class ThreadChooser:
    """Chooses, block by block, whether one trial's chunks run on one thread or on all of numba's
    threads, from the measured speed of each; the results are the same either way.

    The parallel step waits for every thread once a step. When another process holds the second
    core, that wait can make a step slower than on one core, and how busy the machine is changes
    while it runs. So both ways are timed as the run goes (:func:`pf_block_chosen`): the steps
    are run in blocks of about WORK particle-steps; the faster way runs, and every EXPLORE-th
    block the other, on a block a quarter as long *in time* (its steps scaled by the two ways'
    cost ratio, at least one), so that a change in the machine's load shows within a few blocks
    at a cost of about 1/(4·EXPLORE) of the run however slow the other way is. Both cores
    first, on blocks of two steps (one that wakes the threads, one timed) until one is counted,
    then one core on a quarter block: at load 6.5 a parallel step at 1e4 took 17 ms (1,680 ns
    per particle-step against 10 on one core), so a first parallel block of a quarter (100
    steps) would cost 1.7 s.

    The way that runs keeps an exponential mean (weight ALPHA) of its seconds per particle-step;
    the way explored takes its new sample as its cost (its last one is EXPLORE blocks old, and
    a mean of such samples would hold a slow one for several explorations). The first parallel
    block is not counted: it holds numba starting its threads (68 ms for the one step of the
    bench's warm-up at 1e4, 7,000 ns per particle-step against 4).

    Measured at load 12.8 on 2 cores, 1e4 particles × 1000 steps, one filter run three times:
    the parallel region cost ~1,000 ns per particle-step against 15 ns on one core (each step
    waited for a descheduled thread), so the old quarter block of 100 parallel steps made one run
    1,132 ms of wall time where one core takes 122 ms.
    """

    WORK = 4_000_000
    EXPLORE = 8
    ALPHA = 0.3

    def __init__(self) -> None:
        self.cost: dict[bool, float] = {}
        self.blocks = 0
        self.runs: dict[bool, int] = {False: 0, True: 0}

    def best(self) -> bool:
        """The way that is faster so far (both cores until one core has been measured)."""
        if False not in self.cost or True not in self.cost:
            return True
        return self.cost[True] <= self.cost[False]

    def next(self, n: int) -> tuple[bool, int]:
        """(parallel, steps) for the next block of a trial of ``n`` particles."""
        steps = max(1, self.WORK // n)
        self.blocks += 1
        if True not in self.cost:  # first, and again after the first block (not counted)
            return True, min(2, steps)
        if False not in self.cost:
            return False, max(1, steps // 4)
        best = self.best()
        if self.blocks > 2 and self.blocks % self.EXPLORE == 0 and len(self.cost) == 2:
            ratio = self.cost[best] / max(self.cost[not best], 1e-300)
            return not best, max(1, int(steps // 4 * min(1.0, ratio)))
        return best, steps

    def record(self, par: bool, seconds: float, particle_steps: int) -> None:
        """Fold one block's time into that way's cost."""
        self.runs[par] += 1
        if par and self.runs[par] == 1:  # numba starting its threads
            return
        c = seconds / max(particle_steps, 1)
        old = self.cost.get(par)
        if old is None or par != self.best():  # a first sample, or the way explored
            self.cost[par] = c
        else:
            self.cost[par] = old + self.ALPHA * (c - old)


def pf_block_chosen(
    chooser: ThreadChooser, n: int, steps: int, run: Callable[[int, int, bool], None], clock: Callable[[], float]
) -> None:
    """Steps 0 … ``steps``−1 of one trial of ``n`` particles in the blocks ``chooser`` hands out,
    each run by ``run(a, b, parallel)`` (steps a … b−1) and timed by ``clock`` (seconds) into the
    chooser. A parallel block of several steps runs its first step on its own, not timed: numba's
    threads sleep soon after their last parallel region (after a serial block, or between calls),
    and waking them took 0.2–8 ms at load 2.4 at 1e4 (a step: 36 µs on 2 idle cores): what the
    block that wakes them costs, not what a step on both cores costs."""
    a = 0
    while a < steps:
        par, k = chooser.next(n)
        b = min(steps, a + k)
        if par and b - a > 1:
            run(a, a + 1, True)
            a += 1
        t0 = clock()
        run(a, b, par)
        chooser.record(par, clock() - t0, n * (b - a))
        a = b
