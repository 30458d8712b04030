"""The chooser between one core and all of them for one trial's chunks (``pool.ThreadChooser``):
what it runs next from what it has measured. (That the choice never changes a result is in
``tests/engine/test_streams.py``.)"""

from __future__ import annotations

import pytest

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


def test_a_ways_first_sample_is_replaced_by_a_lower_second() -> None:
    """The first parallel block pays numba starting its threads (0.25 s for 5 steps at 1e4): a
    lower second sample replaces it rather than being averaged in; later samples are averaged."""
    ch = ThreadChooser()
    ch.record(True, 5e-6 * 50_000, 50_000)  # 5,000 ns per particle-step
    ch.record(True, 20e-9 * 10_000, 10_000)
    assert ch.cost[True] == pytest.approx(20e-9)
    ch.record(True, 30e-9 * 10_000, 10_000)
    assert ch.cost[True] == pytest.approx(20e-9 + ThreadChooser.ALPHA * (30e-9 - 20e-9))
    ch2 = ThreadChooser()
    ch2.record(False, 10e-9, 1)
    ch2.record(False, 40e-9, 1)  # a higher second sample does not replace the first
    assert ch2.cost[False] == pytest.approx(10e-9)
