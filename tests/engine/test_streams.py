"""The counter-based random streams and the fused per-chunk step: results fixed by the seed alone
(never by the thread count or the chunk size), per-step statistics right when combined over
blocks and chunks, and the vectorised ``exp`` against numpy's."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest
from philox_reference import reference_normals

from csfilter import _streams
from csfilter._kernels import layout
from csfilter._kernels.fastmath import exp_array
from csfilter.filters import OUT_FIELDS, ParticleFilter
from csfilter.params import RunConfig
from csfilter.scenario import simulate

# --------------------------------------------------------------------------- threads
# Runs in a child process whose NUMBA_NUM_THREADS is set by the test; prints one JSON line of
# SHA-256 digests: one trial at each size (its chunks on numba's threads), and a batch of trials
# (trial groups on the thread pool). Few steps at the big sizes keep the test short; an ESS
# threshold of 1 makes every step of the middle size resample.
_CHILD = r"""
import hashlib, json, sys
import numpy as np
from csfilter.kernel_cache import ensure_compiled
from csfilter.filters import ParticleFilter
from csfilter.params import RunConfig
from csfilter.scenario import simulate

ensure_compiled()
digests = {}
for label, variant, n, steps, trials, chunk, extra in json.loads(sys.argv[1]):
    p = RunConfig.from_dict({"params": {"steps": steps, "particles": n, **extra}}).params
    traj = simulate(p, trials=trials, seed=11)
    pf = ParticleFilter(variant, "rigid", p, seed=5, trial_ids=trials, chunk=chunk)
    pf.initialize(traj.obs[:, 0], traj.reading[:, 0])
    out, _ = pf.step(traj.reading[:, :-1], traj.obs[:, 1:])
    h = hashlib.sha256(np.ascontiguousarray(out).tobytes())
    for a in (pf.x, pf.v, pf.u, pf.log_weights, pf.contact, pf.lineage):
        h.update(np.ascontiguousarray(a).tobytes())
    digests[label] = h.hexdigest()
print(json.dumps(digests))
"""
# Each run twice, with two chunk sizes (the second's label ends in "/chunk"): the same bits.
_C = layout.CHUNK
_RUNS = [
    *(
        r
        for label, variant, n, steps, trials, extra, other in (
            ("150", "nipf", 150, 200, 1, {}, 64),
            ("1e4", "fspf", 10_000, 30, 1, {}, 8 * _C),
            ("1e5", "nspf", 100_000, 8, 1, {"ess_threshold": 1.0}, 5 * _C),
            ("1e6", "nipf", 1_000_000, 6, 1, {}, 64 * _C),
            ("batch", "pjpf", 2000, 20, 12, {}, 512),
        )
        for r in (
            (label, variant, n, steps, trials, _C, extra),
            (f"{label}/chunk", variant, n, steps, trials, other, extra),
        )
    )
]


def _child_digests(threads: int) -> dict[str, str]:
    env = {**os.environ, "NUMBA_NUM_THREADS": str(threads)}
    done = subprocess.run(
        [sys.executable, "-c", _CHILD, json.dumps(_RUNS)], env=env, capture_output=True, text=True, timeout=600
    )
    assert done.returncode == 0, done.stderr[-3000:]
    digests: dict[str, str] = json.loads(done.stdout.strip().splitlines()[-1])
    return digests


@pytest.mark.slow
def test_results_do_not_depend_on_the_number_of_threads_or_the_chunk_size() -> None:
    """1, 2 and 4 numba threads (4 on fewer cores still splits the chunks four ways) and two
    chunk sizes: the same bits at 150, 1e4, 1e5 and 1e6 particles and for a batch of trials."""
    one = _child_digests(1)
    assert set(one) == {r[0] for r in _RUNS}
    for label in {r[0] for r in _RUNS if not r[0].endswith("/chunk")}:
        assert one[f"{label}/chunk"] == one[label], label
    assert _child_digests(2) == one
    assert _child_digests(4) == one


def _one_trial(n: int, steps: int, par: bool | None, *, snapshot: bool = False, **extra: object):  # type: ignore[no-untyped-def]
    p = RunConfig.from_dict({"params": {"steps": steps, "particles": n, **extra}}).params
    traj = simulate(p, trials=1, seed=3)
    pf = ParticleFilter("nspf", "compliant", p, seed=4, trial_ids=1, parallel=par)
    pf.initialize(traj.obs[:, 0], traj.reading[:, 0])
    out, snap = pf.step(traj.reading[:, :-1], traj.obs[:, 1:], snapshot=snapshot)
    return pf, out, snap


def test_the_parallel_and_the_serial_chunk_loop_give_the_same_bits() -> None:
    """The same trial with its chunks on threads and on one thread, whatever the chooser picks."""
    n = 3 * layout.CHUNK + 17
    a, out_a, _ = _one_trial(n, 10, None)
    b, out_b, _ = _one_trial(n, 10, False)
    assert np.array_equal(out_a, out_b, equal_nan=True)
    for name in ("x", "v", "u", "log_weights", "lineage"):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name


def test_the_proposal_noise_is_philox_of_each_particles_counter() -> None:
    """Particle i's proposal noise at step s is Box–Muller of Philox4x32-10 at counter
    (i, s, NOISE, 0) under its trial's key (the table of csfilter._streams): a filter's first two
    moves, redone in numpy from an independent Philox (philox_reference.py), give its
    particles (to rounding), whatever the chunks."""
    n = 2 * layout.CHUNK + 100
    p = RunConfig.from_dict({"params": {"particles": n, "ess_threshold": 0.0}}).params
    pf = ParticleFilter("nspf", "rigid", p, seed=21, trial_ids=[4], chunk=layout.CHUNK // 2)
    pf.initialize(np.zeros(1), np.zeros(1))
    key = _streams.philox_keys(21, np.array([4]), _streams.filter_key("nspf", "rigid"))[0]
    for s in range(2):
        x0, v0 = pf.x[0].copy(), pf.v[0].copy()
        pf.step(np.zeros((1, 1)), np.full((1, 1), np.nan))
        z0, z1 = reference_normals(key, np.arange(n), s, 0, 0)
        # no force and no contact (the wall is far from x = 0): free flight, then the state noise η
        assert p.wall - pf.x[0].max() > 0.01
        np.testing.assert_allclose(pf.x[0], x0 + p.dt * v0 + p.state_noise_pos * z0, rtol=0, atol=1e-15)
        np.testing.assert_allclose(pf.v[0], v0 + p.state_noise_vel * z1, rtol=0, atol=1e-14)


def test_per_step_statistics_combined_over_chunks_match_numpy() -> None:
    """Mean, spread, ESS and contact confidence of a trial of several chunks, combined block by
    block (log-sum-exp rescaling, Chan's variance), against numpy on the snapshot's normalised
    weights. Tolerance 1e-9 relative: two orders of summation of ~1e5 terms."""
    _, out, snap = _one_trial(2 * layout.CHUNK + 999, 6, None, snapshot=True, ess_threshold=0.3)
    assert snap is not None
    f = {name: OUT_FIELDS.index(name) for name in ("mean_x", "mean_v", "std_x", "confidence", "ess")}
    for s in range(out.shape[1]):
        x, v, w, c = (snap[0, s, :, j] for j in range(4))
        assert abs(w.sum() - 1.0) < 1e-12
        mean = np.sum(w * x)
        np.testing.assert_allclose(out[0, s, f["mean_x"]], mean, rtol=1e-9)
        np.testing.assert_allclose(out[0, s, f["mean_v"]], np.sum(w * v), rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(out[0, s, f["std_x"]], np.sqrt(np.sum(w * (x - mean) ** 2)), rtol=1e-9)
        np.testing.assert_allclose(out[0, s, f["confidence"]], np.sum(w * c), rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(out[0, s, f["ess"]], 1.0 / np.sum(w * w), rtol=1e-9)


# --------------------------------------------------------------------------- exp
def _exact_exp(x: np.ndarray) -> np.ndarray:
    return np.exp(x.astype(np.longdouble))


def test_vectorised_exp_is_within_one_ulp() -> None:
    """_exp against numpy.exp (at most 1 ulp apart) and against an extended-precision exp (at
    most 1 ulp from the exact value) on the range the engine uses (log-weights relative to their
    maximum, −708.39 … 0), on its positive side up to 709.43, and at the edges; 0 below −708.39
    (where exp is subnormal: weights that small count as none) and for NaN and −inf."""
    rng = np.random.default_rng(0)
    x = np.concatenate(
        [
            rng.uniform(-708.39, 0.0, 400_000),
            rng.uniform(-40.0, 0.0, 400_000),
            rng.uniform(0.0, 709.43, 100_000),
            np.linspace(-1e-6, 1e-6, 2001),
            [0.0, -0.0, -708.39, 709.43, -5e-324, 0.5 * np.log(2.0), -0.5 * np.log(2.0)],
        ]
    )
    got = np.empty_like(x)
    exp_array(x, got)
    want = np.exp(x)
    ulp = np.spacing(want)
    assert np.max(np.abs(got - want) / ulp) <= 1.0
    if np.finfo(np.longdouble).nmant > np.finfo(np.float64).nmant:  # an extended type to judge by
        exact = _exact_exp(x)
        err = np.abs((got.astype(np.longdouble) - exact) / ulp.astype(np.longdouble))
        assert float(err.max()) <= 1.0
    low = np.array([-708.4, -745.2, -1e4, -np.inf, np.nan])
    out = np.empty_like(low)
    exp_array(low, out)
    assert np.array_equal(out, np.zeros(5))
