"""A child process for tests/engine/test_kernel_cache.py: ``python kernel_child.py MODE [READY GO]``.

With READY and GO (paths), it imports everything, creates READY, then waits for GO to exist, so
that several children reach the kernels at the same instant. It then runs MODE and prints one
JSON line: ``hash`` (SHA-256 of the outputs), ``compiled_s`` (seconds this process spent
compiling kernels), ``status``, the state of every kernel group, the groups this process compiled
and why each group's cache was not used as it was (``reasons``).

MODE ``small``: the truth simulation and the Kalman filter (two small kernel groups, compiled
lazily on first use). MODE ``faces``: ensure_compiled, then every path the engine runs kernels
on; also reports every csfilter kernel numba compiled afterwards (``late``: should be none).
"""

from __future__ import annotations

import hashlib
import json
import sys
import time
from pathlib import Path

import numpy as np

import csfilter
from csfilter import kernel_cache


def _barrier(ready: str, go: str) -> None:
    Path(ready).touch()
    deadline = time.monotonic() + 120
    while not Path(go).exists():
        if time.monotonic() > deadline:
            raise SystemExit("no go signal within 120 s")
        time.sleep(0.002)


def small() -> str:
    from csfilter.kalman import KalmanFilter

    params = csfilter.RunConfig.from_dict({"params": {"steps": 200}}).params
    traj = csfilter.simulate(params, trials=3, seed=7)
    kf = KalmanFilter(params, trials=3)
    kf.initialize(traj.obs[:, 0])
    out = kf.step(traj.reading[:, :-1], traj.obs[:, 1:])
    h = hashlib.sha256()
    for a in (traj.true_x, traj.obs, traj.reading, out):
        h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()


def faces() -> tuple[str, list[str]]:
    from numba.core import event

    from csfilter import _kernels
    from csfilter.filters import ParticleFilter
    from csfilter.scenario import TrajectoryScenario

    kernel_cache.ensure_compiled()
    late: list[str] = []

    class Listener(event.Listener):  # type: ignore[misc]
        def on_start(self, ev: event.Event) -> None:
            pass

        def on_end(self, ev: event.Event) -> None:
            fn = ev.data["dispatcher"].py_func
            if fn.__module__.startswith("csfilter"):
                late.append(f"{fn.__module__}.{fn.__qualname__}")

    event.register("numba:compile", Listener())
    h = hashlib.sha256()
    # the CLI / REST / csfilter.run face: every filter and model, the Kalman baseline
    cfg = csfilter.RunConfig.from_dict({"trials": 2, "seed": 3, "params": {"steps": 60, "particles": 40}})
    h.update(json.dumps(csfilter.run(cfg).to_json()["per_trial"], sort_keys=True).encode())
    # trials on threads
    cfg = csfilter.RunConfig.from_dict(
        {"trials": 4, "filters": ["pjpf"], "traces": "none", "params": {"steps": 5, "particles": 6000}}
    )
    h.update(json.dumps(csfilter.run(cfg).to_json()["per_trial"], sort_keys=True).encode())
    # one trial of several particle chunks (their steps on numba's threads)
    big = csfilter.RunConfig.from_dict({"params": {"steps": 5, "particles": 2 * _kernels.CHUNK + 5}}).params
    pf = ParticleFilter("nspf", "rigid", big, trial_ids=1)
    pf.initialize(np.zeros(1), np.zeros(1))
    h.update(pf.step(np.zeros((1, 3)), np.full((1, 3), 1e-3))[0].tobytes())
    # the dashboard's snapshots
    p = csfilter.RunConfig.from_dict({"params": {"steps": 5, "particles": 100}}).params
    pf = ParticleFilter("fspf", "compliant", p, trial_ids=1)
    pf.initialize(np.zeros(1), np.zeros(1))
    out, snap = pf.step(np.zeros((1, 4)), np.full((1, 4), 1e-3), snapshot=True)  # the dashboard's snapshots
    h.update(out.tobytes())
    assert snap is not None
    h.update(snap.tobytes())
    # a recorded log (no truth)
    traj = csfilter.simulate(p, trials=1, seed=1)
    log = csfilter.Trajectory(traj.dt, traj.time, traj.obs, traj.reading, source="log")
    res = csfilter.run(
        csfilter.RunConfig.from_dict({"filters": ["nipf"], "models": ["rigid"]}), TrajectoryScenario(log)
    )
    h.update(json.dumps(res.to_json()["per_trial"], sort_keys=True).encode())
    # the resampling functions
    for scheme in csfilter.SCHEMES:
        h.update(csfilter.resample_counts(np.linspace(0.1, 1.0, 9), np.random.default_rng(2), scheme).tobytes())
    return h.hexdigest(), late


def main() -> None:
    mode = sys.argv[1]
    if len(sys.argv) == 4:
        _barrier(sys.argv[2], sys.argv[3])
    late: list[str] = []
    if mode == "small":
        digest = small()
    else:
        digest, late = faces()
    groups = kernel_cache.groups()  # every group declared (csfilter imports its modules lazily)
    print(
        json.dumps(
            {
                "hash": digest,
                "compiled_s": kernel_cache._compile_s,
                "status": kernel_cache.status(),
                "groups": {g.module: g.state for g in groups},
                "late": late,
                "compiled": sorted(g.module for g in groups if g.compiled),
                "reasons": {g.module: g.reason for g in groups},
            }
        )
    )


if __name__ == "__main__":
    main()
