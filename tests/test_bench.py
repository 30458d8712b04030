"""Tests of the speed work: pinned engine outputs, block/batch invariance, the benchmark's
agreement check and the memory claims.

The pinned hashes were recorded from the engine with chunked random streams (each chunk of
``csfilter._kernels.CHUNK`` particles draws from its own stream; numba 0.68, numpy 2.4), after
``tests/test_engine_agreement.py`` had shown its results distributed as the former engine's.
Performance changes must keep every output bit-identical, so these hashes must not change. If
one fails after a numba/numpy upgrade or on another CPU, check first that the invariance tests
below (and ``tests/test_streams.py``) still pass; re-pin only when the engine's arithmetic or
streams are meant to change, with the agreement test run against the former engine, and say so
in the commit.
"""

from __future__ import annotations

import hashlib
import math

import numpy as np
import pytest

from csfilter.filters import OUT_FIELDS
from csfilter.params import RunConfig
from csfilter.runner import Session


def _digest(cfg: RunConfig, block: int, *, snapshot: bool = False) -> str:
    """sha256 (first 16 hex digits) of every filter's per-step outputs, snapshots and final state."""
    session = Session(cfg, traces="none")
    outs: dict[tuple[str, str], list[np.ndarray]] = {pair: [] for pair in session.filters}
    snaps: dict[tuple[str, str], list[np.ndarray]] = {pair: [] for pair in session.filters}
    while not session.done:
        adv = session.advance(block, snapshot=snapshot)
        for pair in session.filters:
            outs[pair].append(adv.outputs[pair])
            if snapshot:
                snaps[pair].append(adv.snapshots[pair])
    h = hashlib.sha256()
    # every output but the ``unique`` diagnostic, whose meaning was changed on purpose (distinct
    # ancestors at the last resampling → distinct lineages since t = 0); re-pinned then with the
    # other outputs checked unchanged
    keep = [j for j, f in enumerate(OUT_FIELDS) if f != "unique"]
    for pair, pf in session.filters.items():
        h.update(np.ascontiguousarray(np.concatenate(outs[pair], axis=1)[:, :, keep]).tobytes())
        if snapshot:
            h.update(np.ascontiguousarray(np.concatenate(snaps[pair], axis=1)).tobytes())
        for a in (pf.x, pf.v, pf.u, pf.penetration_prev, pf.log_weights, pf.contact):
            h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()[:16]


def _cfg(**kw: object) -> RunConfig:
    return RunConfig.from_dict({"kalman": False, "traces": "none", **kw})  # type: ignore[arg-type]


# name → (config, block size, snapshot, pinned digest)
PINS: dict[str, tuple[RunConfig, int, bool, str]] = {
    # every filter × model, the default (paper) size, several trials
    "all-pairs": (_cfg(trials=3, seed=7, params={"steps": 200}), 64, False, "03c6e81833d72782"),
    # the force-ramped physical-like world (compliant truth, bias, friction, ramped guarded move), pinned
    # when it was the "physical-like" preset; its true wall damping was then given in N·s/m as
    # round(2·0.7·√(K·m), 1) = 626.1, which this damping ratio reproduces to the bit
    "physical-like": (_cfg(preset="physical-like-bouncing", trials=2, seed=3,
                           params={"steps": 300, "truth_damping_ratio": 626.1 / (2 * math.sqrt(1e5 * 2.0))}),
                      300, False, "bef2e73140766a16"),
    # the velocity-limited guarded approach (the physical-like preset)
    "guarded-approach": (_cfg(preset="physical-like", trials=2, seed=3, params={"steps": 300}), 300, False,
                         "d4b5cada312fb6db"),
    # the other resampling schemes, resampling every step
    "stratified": (_cfg(filters=["nipf", "pjpf"], trials=2, seed=1,
                        params={"steps": 80, "resampling": "stratified", "ess_threshold": 1.0}), 80, False, "58e642cc62b719b4"),
    "multinomial": (_cfg(filters=["nspf", "fspf"], trials=2, seed=2,
                         params={"steps": 80, "resampling": "multinomial", "ess_threshold": 0.9}), 80, False, "4176188ef9a35814"),
    "residual": (_cfg(filters=["sir", "nipf"], trials=2, seed=4,
                      params={"steps": 80, "resampling": "residual", "ess_threshold": 0.9}), 80, False, "f68c66cc1002e5af"),
    # snapshots (particles after each step, before resampling)
    "snapshot": (_cfg(filters=["nipf", "nspf"], trials=2, seed=5, params={"steps": 40, "particles": 50}), 7, True,
                 "df92e197d41c99e7"),
    # the multi-threaded path (trials × particles ≥ 20000)
    "parallel-trials": (_cfg(filters=["nipf"], trials=8, seed=6, params={"steps": 60, "particles": 3000}), 60, False,
                        "bdf79094dcf572d5"),
    # one trial of several particle chunks (their steps on numba's threads)
    "large-n": (_cfg(filters=["nipf", "pjpf"], models=["rigid"], seed=8, params={"steps": 12, "particles": 70_000}),
                12, False, "28f83c16b26d0b84"),
}


@pytest.mark.parametrize("name", list(PINS))
def test_outputs_are_pinned(name: str) -> None:
    cfg, block, snapshot, pinned = PINS[name]
    assert _digest(cfg, block, snapshot=snapshot) == pinned


@pytest.mark.parametrize("name", ["all-pairs", "snapshot"])
def test_outputs_do_not_depend_on_block_size(name: str) -> None:
    cfg, _, snapshot, _ = PINS[name]
    assert _digest(cfg, 1, snapshot=snapshot) == _digest(cfg, cfg.params.steps, snapshot=snapshot)


def _filter_outputs(trial_ids: list[int], parallel: bool | None, n: int = 400, steps: int = 50) -> np.ndarray:
    from csfilter.filters import ParticleFilter
    from csfilter.scenario import simulate

    cfg = _cfg(params={"steps": steps, "particles": n})
    traj = simulate(cfg.params, trials=max(trial_ids) + 1, seed=9)
    pf = ParticleFilter("nspf", "compliant", cfg.params, seed=9, trial_ids=trial_ids, parallel=parallel)
    pf.initialize(traj.obs[trial_ids, 0], traj.reading[trial_ids, 0])
    out, _ = pf.step(traj.reading[trial_ids, :-1], traj.obs[trial_ids, 1:])
    return out


def test_a_trial_is_the_same_alone_in_a_batch_and_on_any_number_of_threads() -> None:
    ids = [0, 1, 2, 3, 4]
    serial = _filter_outputs(ids, parallel=False)
    assert np.array_equal(serial, _filter_outputs(ids, parallel=True), equal_nan=True)
    assert np.array_equal(serial[3:4], _filter_outputs([3], parallel=False), equal_nan=True)


def test_one_thread_gives_the_pinned_outputs_of_several_chunks(monkeypatch: pytest.MonkeyPatch) -> None:
    """One trial of several chunks, its chunks on one thread instead of numba's threads: same bits."""
    from csfilter import _kernels

    monkeypatch.setattr(_kernels, "may_use_threads", lambda: False)
    cfg, block, snapshot, pinned = PINS["large-n"]
    assert cfg.params.particles > 2 * _kernels.CHUNK  # several chunks
    assert _digest(cfg, block, snapshot=snapshot) == pinned


# --------------------------------------------------------------------------- the benchmark
# The agreement check at small sizes: 150 particles, 300 steps, 6 seeds per implementation,
# a pool of 32 csfilter runs, and 19 csfilter pseudo-peers for the null distribution (so a
# correct implementation is refused with probability 1/20 for a random draw; the seeds are
# fixed, so the outcome is deterministic).
AGREE = {"steps": 300, "seeds": 6, "pool": 32, "null_reps": 19}


@pytest.fixture(scope="module")
def reference():  # type: ignore[no-untyped-def]
    from csfilter import _bench_peers as P

    return P.Reference.build(P.make_problem(steps=AGREE["steps"], particles=150), **AGREE)


def _impl(name: str):  # type: ignore[no-untyped-def]
    from csfilter import _bench_peers as P

    return next(i for i in P.IMPLEMENTATIONS if i.name == name)


@pytest.mark.parametrize("name", ["csfilter, 1 call/step", "numpy reference", "FilterPy + numpy", "pfilter",
                                  "particles", "Stone Soup"])
def test_every_implementation_agrees_with_csfilter(reference, name: str) -> None:  # type: ignore[no-untyped-def]
    from csfilter import _bench_peers as P

    impl = _impl(name)
    why = P.available(impl)
    if why is not None:
        pytest.skip(why)
    a = reference.check(impl)
    assert a.ok, a.describe()


def _broken(**changes: float):  # type: ignore[no-untyped-def]
    import dataclasses

    from csfilter import _bench_peers as P

    class Broken(P.NumpyReference):
        name = "numpy reference with " + ", ".join(f"{k}={v}" for k, v in changes.items())

        def __init__(self, problem: P.Problem, seed: int, *, trials: int = 1):
            super().__init__(problem, seed, trials=trials)
            self.p = dataclasses.replace(self.p, **changes)

    return Broken


@pytest.mark.parametrize("changes", [{"mass": 2.1}, {"input_noise": 0.4}, {"wall": 0.0502}],
                         ids=["mass+5%", "input-noise-20%", "wall+0.2mm"])
def test_the_agreement_check_refuses_a_wrong_filter(reference, changes: dict[str, float]) -> None:  # type: ignore[no-untyped-def]
    """A filter that is slightly wrong (5 % mass, 20 % input noise, 0.2 mm wall) gets no time."""
    a = reference.check(_broken(**changes))
    assert not a.ok, a.describe()


def test_a_batch_without_history_uses_memory_independent_of_steps() -> None:
    """tracemalloc peak of a NIPF run with traces='none': the same for 200 and 2000 steps (to
    2 %, allocator noise), and about 10× for 10× the particles (8–12×: fixed costs)."""
    from csfilter.bench import session_peak

    session_peak(1000, 5)  # compile outside the measurement
    short, arrays = session_peak(20_000, 200)
    long, _ = session_peak(20_000, 2000)
    assert abs(long - short) <= 0.02 * short
    assert short <= 2.0 * arrays
    big, _ = session_peak(200_000, 200)
    assert 8.0 <= big / short <= 12.0


def test_bench_runs_end_to_end_and_writes_json(tmp_path, monkeypatch: pytest.MonkeyPatch) -> None:  # type: ignore[no-untyped-def]
    """A tiny plan through every stage: the table, targets and the JSON file."""
    import json

    from csfilter import bench
    from csfilter.cli import main

    tiny = bench.Plan((150,), 100, 4, 16, 9, 2, 0.01, 2.0, 4, 200, 20, 100, 2, 20_000, 5, 8)
    monkeypatch.setattr(bench, "QUICK", tiny)
    monkeypatch.setattr(bench, "_LINEARITY", False)
    out = tmp_path / "bench.json"
    assert main(["bench", "--quick", "--json", str(out)]) == 0
    doc = json.loads(out.read_text())
    names = {r["implementation"] for r in doc["timings"]}
    assert {"csfilter", "numpy reference"} <= names
    assert all(r["us_per_step"] > 0 for r in doc["timings"])
    assert doc["recompute"]["ms_median"] > 0 and doc["memory"]["ratio"] > 1
    assert {t["target"].split(" ")[0] for t in doc["targets"]} >= {"≥", "full", "batch", "memory", "wall"}
    assert [r["particles"] for r in doc["map_cost"]] == [150]
    row = doc["map_cost"][0]
    assert row["repeats"] >= 9 and row["ratio_p25_p75"][0] <= row["ratio"] <= row["ratio_p25_p75"][1]
    assert row["estimated_us_per_step"] > 0 and row["known_us_per_step"] > 0
    assert doc["map_recompute"]["ms_median"] > 0
