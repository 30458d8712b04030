"""The engine's outputs pinned bit for bit, and their invariance to block size, batching and threads.

The pinned hashes were recorded from the engine with counter-based random streams (every draw
Philox4x32-10 of (trial, step, purpose, particle) with a Box–Muller normal, a step's sums folded
block by block; numba 0.68, numpy 2.4), after ``tests/engine/test_engine_agreement.py`` had shown
its results distributed as the former engine's (the chunked numpy streams).
Performance changes must keep every output bit-identical, so these hashes must not change. If
one fails after a numba/numpy upgrade or on another CPU, check first that the invariance tests
below (and ``tests/engine/test_streams.py``) still pass; re-pin only when the engine's arithmetic or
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
from csfilter.runner import Stepper


def _digest(cfg: RunConfig, block: int, *, snapshot: bool = False) -> str:
    """sha256 (first 16 hex digits) of every filter's per-step outputs, snapshots and final state."""
    stepper = Stepper(cfg, traces="none")
    outs: dict[tuple[str, str], list[np.ndarray]] = {pair: [] for pair in stepper.filters}
    snaps: dict[tuple[str, str], list[np.ndarray]] = {pair: [] for pair in stepper.filters}
    while not stepper.done:
        adv = stepper.advance(block, snapshot=snapshot)
        for pair in stepper.filters:
            outs[pair].append(adv.outputs[pair])
            if snapshot:
                snaps[pair].append(adv.snapshots[pair])
    h = hashlib.sha256()
    # every output but the ``unique`` diagnostic, whose meaning was changed on purpose (distinct
    # ancestors at the last resampling → distinct lineages since t = 0); re-pinned then with the
    # other outputs checked unchanged
    keep = [j for j, f in enumerate(OUT_FIELDS) if f != "unique"]
    for pair, pf in stepper.filters.items():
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
    "all-pairs": (_cfg(trials=3, seed=7, params={"steps": 200}), 64, False, "a04eb088873685dd"),
    # the force-ramped physical-like world (compliant truth, bias, friction, ramped guarded move), pinned
    # when it was the "physical-like" preset; its true wall damping was then given in N·s/m as
    # round(2·0.7·√(K·m), 1) = 626.1, which this damping ratio reproduces to the bit
    "physical-like": (
        _cfg(
            preset="physical-like-bouncing",
            trials=2,
            seed=3,
            params={"steps": 300, "truth_damping_ratio": 626.1 / (2 * math.sqrt(1e5 * 2.0))},
        ),
        300,
        False,
        "d2cda0581132d3b5",
    ),
    # the velocity-limited guarded approach (the physical-like preset)
    "guarded-approach": (
        _cfg(preset="physical-like", trials=2, seed=3, params={"steps": 300}),
        300,
        False,
        "36d343e65e7c58dd",
    ),
    # the other resampling schemes, resampling every step
    "stratified": (
        _cfg(
            filters=["nipf", "pjpf"],
            trials=2,
            seed=1,
            params={"steps": 80, "resampling": "stratified", "ess_threshold": 1.0},
        ),
        80,
        False,
        "9421c781bae09fc7",
    ),
    "multinomial": (
        _cfg(
            filters=["nspf", "fspf"],
            trials=2,
            seed=2,
            params={"steps": 80, "resampling": "multinomial", "ess_threshold": 0.9},
        ),
        80,
        False,
        "0e45693824af0ba7",
    ),
    "residual": (
        _cfg(
            filters=["sir", "nipf"],
            trials=2,
            seed=4,
            params={"steps": 80, "resampling": "residual", "ess_threshold": 0.9},
        ),
        80,
        False,
        "5ffcd8e672ae3da5",
    ),
    # snapshots (particles after each step, before resampling)
    "snapshot": (
        _cfg(filters=["nipf", "nspf"], trials=2, seed=5, params={"steps": 40, "particles": 50}),
        7,
        True,
        "992d65acee20ab9e",
    ),
    # the multi-threaded path (trials × particles ≥ 20000)
    "parallel-trials": (
        _cfg(filters=["nipf"], trials=8, seed=6, params={"steps": 60, "particles": 3000}),
        60,
        False,
        "34d062f07e3812db",
    ),
    # one trial of several particle chunks (their steps on numba's threads)
    "large-n": (
        _cfg(filters=["nipf", "pjpf"], models=["rigid"], seed=8, params={"steps": 12, "particles": 70_000}),
        12,
        False,
        "d8761b063888e49e",
    ),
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
    from csfilter._kernels import layout, pool

    monkeypatch.setattr(pool, "may_use_threads", lambda: False)
    cfg, block, snapshot, pinned = PINS["large-n"]
    assert cfg.params.particles > 2 * layout.CHUNK  # several chunks
    assert _digest(cfg, block, snapshot=snapshot) == pinned


def test_a_registered_variant_joins_no_default_run_and_changes_no_pin(monkeypatch: pytest.MonkeyPatch) -> None:
    """A variant a plug-in registers is offered to every run config, but the default filters are
    their own declaration: a config that names none runs the five it ran before, bit for bit."""
    from csfilter.variants import DEFAULT_FILTERS, NAMES, PAPER_FILTERS, VARIANTS, Variant

    toy = Variant("toyplug", "Toy", "A plug-in's variant: NIPF's flags under another name.", input_noise=True)
    monkeypatch.setitem(VARIANTS, toy.name, toy)  # removed again after the test
    cfg = _cfg(trials=3, seed=7, params={"steps": 200})  # the "all-pairs" pin, its config built anew
    assert toy.name in NAMES and RunConfig.from_dict({"filters": [toy.name]}).filters == (toy.name,)
    assert cfg.filters == DEFAULT_FILTERS == PAPER_FILTERS
    assert _digest(cfg, 64) == PINS["all-pairs"][3]
