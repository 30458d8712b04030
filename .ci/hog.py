#!/usr/bin/env python3
"""A CPU hog that keeps the machine's load average near a target, for tests that must hold on a
busy machine.

    python3 .ci/hog.py --load 6 --max-s 1800 &   # then kill it by its PID

It runs busy-loop child processes and every few seconds adds one while the 1-minute load average
is below ``--load`` − 0.5 and stops one while it is above ``--load`` + 0.5 (at most ``--max``
children). The spinners know nothing of the tests: other work on the machine counts towards the
load, so the hog only makes up the difference. It exits, and stops its children, on SIGTERM or
SIGINT, when its parent process is gone, or after ``--max-s`` seconds, whichever comes first:
a CI that dies never leaves it spinning.
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import signal
import sys
import time


def spin() -> None:
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    x = 0
    while True:
        x = (x * 1103515245 + 12345) & 0xFFFFFFFF


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--load", type=float, default=6.0, help="target 1-minute load average (default 6)")
    p.add_argument("--start", type=int, default=0, help="spinners to start with (default: 2 × CPUs)")
    p.add_argument("--max", type=int, default=0, help="most spinners (default: 4 × CPUs)")
    p.add_argument("--every", type=float, default=5.0, help="seconds between two adjustments (default 5)")
    p.add_argument("--max-s", type=float, default=1800.0, help="exit after this many seconds (default 1800)")
    args = p.parse_args()
    cpus = os.cpu_count() or 1
    most = args.max or 4 * cpus
    ctx = mp.get_context("fork")
    kids: list[mp.process.BaseProcess] = []
    stop = False

    def on_signal(signum: int, frame: object) -> None:
        nonlocal stop
        stop = True

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    parent = os.getppid()
    t_end = time.monotonic() + args.max_s

    def add() -> None:
        k = ctx.Process(target=spin, daemon=True)
        k.start()
        kids.append(k)

    for _ in range(min(most, args.start or 2 * cpus)):
        add()
    print(f"hog: pid {os.getpid()}, target load {args.load:g}, {len(kids)} spinners on {cpus} CPUs", flush=True)
    try:
        while not stop and time.monotonic() < t_end and os.getppid() == parent:
            time.sleep(args.every)
            load = os.getloadavg()[0]
            if load < args.load - 0.5 and len(kids) < most:
                add()
            elif load > args.load + 0.5 and len(kids) > 1:
                kids.pop().terminate()
    finally:
        for k in kids:
            k.terminate()
        for k in kids:
            k.join(5)
    return 0


if __name__ == "__main__":
    sys.exit(main())
