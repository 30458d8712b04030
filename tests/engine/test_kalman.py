"""The Kalman baseline against a textbook matrix implementation."""

from __future__ import annotations

import numpy as np

from csfilter import KalmanFilter, Params, simulate


def textbook_kf(p: Params, obs: np.ndarray, reading: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Thrun et al., Table 3.1, with the free-motion model of csfilter.kalman."""
    h, m = p.dt, p.mass
    A = np.array([[1.0, h], [0.0, 1.0]])
    B = np.array([[h * h / m], [h / m]])
    Q = p.input_noise**2 * (B @ B.T)
    C = np.array([[1.0, 0.0]])
    R = np.array([[p.obs_noise**2]])
    mu = np.array([[obs[0]], [p.v0]])
    S = np.diag([p.init_pos_spread**2, p.init_vel_spread**2])
    means, stds = [], []
    for k in range(obs.size - 1):
        mu = A @ mu + B * reading[k]
        S = A @ S @ A.T + Q
        if np.isfinite(obs[k + 1]):
            K = S @ C.T @ np.linalg.inv(C @ S @ C.T + R)
            mu = mu + K @ (obs[k + 1] - C @ mu)
            S = (np.eye(2) - K @ C) @ S
        means.append(mu[:, 0].copy())
        stds.append(np.sqrt(np.diag(S)))
    return np.array(means), np.array(stds)


def test_kalman_matches_textbook_to_1e_9() -> None:
    p = Params.from_dict({"wall": 10.0, "steps": 400, "ft_bias": 0.3})
    traj = simulate(p, trials=2, seed=4)
    obs = traj.obs.copy()
    obs[:, 50:60] = np.nan  # missing observations: predict only
    kf = KalmanFilter(p, trials=2)
    kf.initialize(obs[:, 0])
    out = kf.step(traj.reading[:, :-1], obs[:, 1:])
    for t in range(2):
        mean, std = textbook_kf(p, obs[t], traj.reading[t])
        # Both are the same algebra in float64; differences are rounding, ≪ 1e-9 m (positions ~5e-2 m).
        np.testing.assert_allclose(out[t, :, 0], mean[:, 0], rtol=0, atol=1e-9)
        np.testing.assert_allclose(out[t, :, 1], mean[:, 1], rtol=0, atol=1e-9)
        np.testing.assert_allclose(out[t, :, 2], std[:, 0], rtol=0, atol=1e-9)
        np.testing.assert_allclose(out[t, :, 3], std[:, 1], rtol=0, atol=1e-9)
    # blocks of any size give the same answer
    kf2 = KalmanFilter(p, trials=2)
    kf2.initialize(obs[:, 0])
    parts = [kf2.step(traj.reading[:, a:b], obs[:, a + 1 : b + 1]) for a, b in ((0, 7), (7, 300), (300, 400))]
    np.testing.assert_array_equal(np.concatenate(parts, axis=1), out)
