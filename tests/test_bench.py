"""Tests of the speed work: pinned engine outputs, block/batch invariance, the benchmark's
agreement check and the memory claims.

The pinned hashes were recorded from the engine as it was *before* any performance work
(commit fcd99eb, numba 0.68, numpy 2.4, this machine kind). Performance changes must keep
every output bit-identical, so these hashes must never change. If one fails after a numba/numpy
upgrade or on another CPU, check first that the invariance tests below still pass; re-pin only
when the engine's arithmetic is meant to change, and say so in the commit.
"""

from __future__ import annotations

import hashlib

import numpy as np
import pytest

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
    for pair, pf in session.filters.items():
        h.update(np.ascontiguousarray(np.concatenate(outs[pair], axis=1)).tobytes())
        if snapshot:
            h.update(np.ascontiguousarray(np.concatenate(snaps[pair], axis=1)).tobytes())
        for a in (pf.x, pf.v, pf.u, pf.penetration_prev, pf.log_weights, pf.contact, pf.unique):
            h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()[:16]


def _cfg(**kw: object) -> RunConfig:
    return RunConfig.from_dict({"kalman": False, "traces": "none", **kw})  # type: ignore[arg-type]


# name → (config, block size, snapshot, pinned digest)
PINS: dict[str, tuple[RunConfig, int, bool, str]] = {
    # every filter × model, the default (paper) size, several trials
    "all-pairs": (_cfg(trials=3, seed=7, params={"steps": 200}), 64, False, "b1e6e70130ed300d"),
    # the physical-like preset (compliant truth, bias, friction, guarded move)
    "physical-like": (_cfg(preset="physical-like", trials=2, seed=3, params={"steps": 300}), 300, False, "8f2a45b633d36bd3"),
    # the other resampling schemes, resampling every step
    "stratified": (_cfg(filters=["nipf", "pjpf"], trials=2, seed=1,
                        params={"steps": 80, "resampling": "stratified", "ess_threshold": 1.0}), 80, False, "c722ceeecee0c059"),
    "multinomial": (_cfg(filters=["nspf", "fspf"], trials=2, seed=2,
                         params={"steps": 80, "resampling": "multinomial", "ess_threshold": 0.9}), 80, False, "75b94b46bde662e9"),
    "residual": (_cfg(filters=["sir", "nipf"], trials=2, seed=4,
                      params={"steps": 80, "resampling": "residual", "ess_threshold": 0.9}), 80, False, "a180264e178c35cd"),
    # snapshots (particles after each step, before resampling)
    "snapshot": (_cfg(filters=["nipf", "nspf"], trials=2, seed=5, params={"steps": 40, "particles": 50}), 7, True,
                 "6f509d4e0fae62f4"),
    # the multi-threaded path (trials × particles ≥ 20000)
    "parallel-trials": (_cfg(filters=["nipf"], trials=8, seed=6, params={"steps": 60, "particles": 3000}), 60, False,
                        "e092f6240178611f"),
    # one trial with many particles (the path a particle-parallel kernel would take)
    "large-n": (_cfg(filters=["nipf", "pjpf"], models=["rigid"], seed=8, params={"steps": 12, "particles": 70_000}),
                12, False, "ad01f24022d5c24c"),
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


def test_particle_parallel_passes_give_the_pinned_outputs(monkeypatch: pytest.MonkeyPatch) -> None:
    """One trial with many particles splits its elementwise passes over threads: same bits."""
    from csfilter import _kernels

    monkeypatch.setattr(_kernels, "PARALLEL_PARTICLES", 1)
    cfg, block, snapshot, pinned = PINS["large-n"]
    assert cfg.params.particles > 2 * _kernels.CHUNK  # several chunks
    assert _digest(cfg, block, snapshot=snapshot) == pinned
