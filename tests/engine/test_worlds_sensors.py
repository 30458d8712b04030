"""The sensor layer every truth engine shares: noise, drift, quantisation, latency and dropout.

Each feature is checked against what it states (csfilter.sensors), not only that it changes the
readings; the statistical checks are seeded and their tolerances are several standard errors.
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from csfilter._streams import FT, OBS, scenario_rng
from csfilter.params import Params
from csfilter.scenario import SimulatedScenario
from csfilter.sensors import SensorLayer


def _truth(count: int) -> tuple[np.ndarray, np.ndarray]:
    t = np.arange(count) * 0.002
    return 0.05 * np.sin(3 * t), 2.0 + np.cos(5 * t)


def _measure(params: dict[str, object], trials: int = 3, count: int = 400, blocks: int = 1, seed: int = 4):
    p = Params.from_dict(params)
    layer = SensorLayer(p, seed, np.arange(trials))
    x, u = _truth(count)
    cuts = np.linspace(0, count, blocks + 1).astype(int)
    parts = [layer.measure(x[a:b], u[a:b]) for a, b in itertools.pairwise(cuts)]
    return np.concatenate([o for o, _ in parts], axis=1), np.concatenate([r for _, r in parts], axis=1)


def test_default_sensors_are_the_plain_noisy_ones_bit_for_bit() -> None:
    # the formula of the sensors before the layer existed: one draw per row from each channel's stream
    p = Params.from_dict({"ft_bias": 0.3})
    x, u = _truth(300)
    obs, reading = _measure({"ft_bias": 0.3}, count=300)
    for i in range(3):
        assert np.array_equal(obs[i], x + p.obs_noise * scenario_rng(4, i, OBS).standard_normal(300))
        assert np.array_equal(reading[i], u + p.ft_bias + p.ft_noise * scenario_rng(4, i, FT).standard_normal(300))


@pytest.mark.parametrize(
    "params",
    [
        {"ft_latency": 3, "obs_latency": 5},
        {"ft_drift": 0.5},
        {"dropout": 0.3, "ft_resolution": 0.05, "obs_resolution": 1e-4},
    ],
)
def test_block_size_does_not_change_the_readings(params: dict[str, object]) -> None:
    whole = _measure(params, blocks=1)
    split = _measure(params, blocks=7)
    assert np.array_equal(whole[0], split[0]) and np.array_equal(whole[1], split[1])


def test_latency_shifts_by_exactly_its_rows() -> None:
    plain_obs, plain_reading = _measure({})
    obs, reading = _measure({"ft_latency": 4, "obs_latency": 2}, blocks=5)
    assert np.array_equal(reading[:, 4:], plain_reading[:, :-4])
    assert np.array_equal(obs[:, 2:], plain_obs[:, :-2])
    # before the first measurement arrives, the sensor holds it
    assert np.array_equal(reading[:, :4], np.repeat(plain_reading[:, :1], 4, axis=1))
    assert np.array_equal(obs[:, :2], np.repeat(plain_obs[:, :1], 2, axis=1))


def test_quantised_values_are_multiples_of_the_resolution() -> None:
    obs, reading = _measure({"ft_resolution": 0.05, "obs_resolution": 2e-5})
    for values, res in ((reading, 0.05), (obs, 2e-5)):
        steps = values / res
        assert np.allclose(steps, np.round(steps), rtol=0, atol=1e-6)
    plain_obs, plain_reading = _measure({})
    # rounding to the nearest multiple moves each value by at most half a step
    assert np.abs(reading - plain_reading).max() <= 0.025 + 1e-12
    assert np.abs(obs - plain_obs).max() <= 1e-5 + 1e-15


def test_drift_is_a_random_walk_with_the_stated_variance_growth() -> None:
    # Var b_k = σ_b²·k·h. The drift alone is what the reading minus the no-drift reading leaves
    # (same noise streams). With 3000 trials the sample variance has a relative standard error
    # √(2/3000) = 2.6 %; the tolerance is 10 % (almost 4 standard errors).
    sigma, trials, count = 0.4, 3000, 201
    p = {"ft_drift": sigma, "ft_noise": 0.1}
    _, with_drift = _measure(p, trials=trials, count=count)
    _, without = _measure({"ft_noise": 0.1}, trials=trials, count=count)
    drift = with_drift - without
    assert np.all(drift[:, 0] == 0.0)  # the bias starts at ft_bias
    h = Params().dt
    for k in (25, 100, 200):
        assert drift[:, k].var() == pytest.approx(sigma**2 * k * h, rel=0.10), k
    # independent increments: successive steps are uncorrelated (|ρ| < 4/√N)
    inc = np.diff(drift, axis=1)
    rho = np.corrcoef(inc[:, 50], inc[:, 51])[0, 1]
    assert abs(rho) < 4 / math.sqrt(trials)


def test_dropout_repeats_the_last_packet_at_the_stated_rate() -> None:
    # 40 trials × 2500 rows: the rate of lost rows has a standard error √(p(1−p)/n) = 0.0013 at
    # p = 0.2; the tolerance is 4 standard errors.
    rate, trials, count = 0.2, 40, 2500
    plain_obs, plain_reading = _measure({}, trials=trials, count=count)
    obs, reading = _measure({"dropout": rate}, trials=trials, count=count, blocks=3)
    repeated = (obs[:, 1:] == obs[:, :-1]) & (reading[:, 1:] == reading[:, :-1])
    kept = (obs == plain_obs) & (reading == plain_reading)
    assert kept[:, 0].all()  # row 0 is never lost
    # every row is either delivered as measured or repeats the previous delivered packet
    assert np.all(kept[:, 1:] | repeated)
    lost = ~kept[:, 1:]
    n = lost.size
    assert abs(lost.mean() - rate) < 4 * math.sqrt(rate * (1 - rate) / n)


def test_the_closed_form_world_uses_the_layer() -> None:
    p = Params.from_dict({"steps": 120, "ft_latency": 2, "ft_resolution": 0.1})
    rows = SimulatedScenario(p, seed=2, trial_ids=2).stream().take(121)
    assert rows.true_force is not None
    plain = SimulatedScenario(p.replace(ft_latency=0, ft_resolution=0.0), seed=2, trial_ids=2).stream().take(121)
    assert np.allclose(rows.reading[:, 2:], np.round(plain.reading[:, :-2] / 0.1) * 0.1, rtol=0, atol=1e-12)
    assert np.array_equal(rows.obs, plain.obs)
