"""What the baselines cost a run: ``python -m csfilter.baselines.cost [--preset P] [--trials N] [--repeats R]``.

Times the same config with no baseline and with every baseline, alternately in one process
(so both see the same machine load), after one warm run of each (the kernels loaded, and the
baselines' tuning done once and cached, as a process that runs a config again reuses it), and
prints the medians side by side, their ratio, the share of the baselines' own steps, and the
one-off tuning's time measured on a fresh cache. A printout, never a timed test.
"""

from __future__ import annotations

import argparse
import gc
import os
import statistics
import time
from collections.abc import Sequence

from ..params import RunConfig
from ..runner import Stepper
from . import tuning


def _once(cfg: RunConfig) -> tuple[float, float]:
    """(wall time of Stepper(cfg).run(), seconds in the baselines' steps); each from a clean heap
    (the garbage of the run before collected first, untimed)."""
    gc.collect()
    t0 = time.perf_counter()
    st = Stepper(cfg)
    st.run()
    return time.perf_counter() - t0, 0.0 if st.bank is None else st.bank.elapsed


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m csfilter.baselines.cost", description=__doc__.split("\n")[0])
    ap.add_argument("--preset", default="virtual")
    ap.add_argument("--trials", type=int, default=1)
    ap.add_argument("--particles", type=int, default=150)
    ap.add_argument("--repeats", type=int, default=15)
    args = ap.parse_args(argv)
    base = {"preset": args.preset, "trials": args.trials, "params": {"particles": args.particles}}
    without = RunConfig.from_dict({**base, "baselines": []})
    with_all = RunConfig.from_dict(base)
    _once(without)  # warm: every kernel loaded (or compiled) before anything is timed
    _once(with_all)
    tuning.clear_cache()  # the one-off tuning, timed on a fresh cache
    t0 = time.perf_counter()
    tuned = tuning.tune(with_all.params, not with_all.estimates_wall, with_all.baselines, {}, seed=with_all.seed)
    tune_s = time.perf_counter() - t0
    _once(with_all)  # cache the tuning for the timed runs
    a: list[float] = []
    b: list[float] = []
    own: list[float] = []
    for _ in range(args.repeats):
        a.append(_once(without)[0])
        wall, steps = _once(with_all)
        b.append(wall)
        own.append(steps)
    ma, mb, mo = statistics.median(a), statistics.median(b), statistics.median(own)
    p = with_all.params
    print(
        f"{args.preset}: {with_all.trials} trial(s) × {p.steps} steps × {len(with_all.pairs)} filter/model pairs, "
        f"{p.particles} particles, Kalman, traces {with_all.traces}; median of {args.repeats} alternating runs"
    )
    print(f"  filters only (baselines [])        {1e3 * ma:8.2f} ms")
    print(f"  with {', '.join(with_all.baselines):<29} {1e3 * mb:8.2f} ms")
    print(f"  ratio                              {mb / ma:8.3f}  ({100 * (mb / ma - 1):+.1f} %)")
    print(f"  of which the baselines' own steps  {1e3 * mo:8.2f} ms (lanes, metrics, scores)")
    cands = sum(t.candidates for t in tuned.detectors.values())
    print(
        f"  one-off tuning (cached per config)  {1e3 * tune_s:8.1f} ms: {cands} candidates on "
        f"{len(tuned.trial_ids)} trials × {tuned.rows} rows"
    )
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"  load average at the end: {load:.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
