"""The Kalman filter for the free-motion (pre-contact) stage: the paper's tracking baseline.

Before contact the model is linear: z = [x, v], z⁺ = A z + B (r + ε), o = x + γ with
A = [[1, h], [0, 1]], B = [h²/m, h/m], ε ~ N(0, σ_ε²) (the NIPF's noise model), γ ~ N(0, σ_o²),
so Q = σ_ε² B Bᵀ and R = σ_o². The prior is N([o_0, v0], diag(σ_x0², σ_v0²)), the particle
filters' prior. It knows nothing of the wall: after contact it is no longer a valid model.
"""

from __future__ import annotations

import numpy as np

from ._types import F64
from .kernel_cache import kernel, warmup
from .params import Params, tiny_params

__all__ = ["KALMAN_FIELDS", "KalmanFilter"]

KALMAN_FIELDS: tuple[str, ...] = ("mean_x", "mean_v", "std_x", "std_v")


@kernel(nogil=True)
def _kf_block(mean, cov, reading, obs, h, m, q, r, out):  # type: ignore[no-untyped-def]
    """mean (T, 2), cov (T, 3) = [Pxx, Pxv, Pvv] in/out; reading, obs (T, S); out (T, S, 4)."""
    b0 = h * h / m
    b1 = h / m
    for t in range(mean.shape[0]):
        x, v = mean[t, 0], mean[t, 1]
        pxx, pxv, pvv = cov[t, 0], cov[t, 1], cov[t, 2]
        for s in range(reading.shape[1]):
            u = reading[t, s]
            # predict: z = A z + B u, P = A P Aᵀ + q B Bᵀ
            x = x + h * v + b0 * u
            v = v + b1 * u
            nxx = pxx + 2.0 * h * pxv + h * h * pvv + q * b0 * b0
            nxv = pxv + h * pvv + q * b0 * b1
            nvv = pvv + q * b1 * b1
            pxx, pxv, pvv = nxx, nxv, nvv
            o = obs[t, s]
            if o == o:  # update with o = x + γ
                sres = pxx + r
                kx = pxx / sres
                kv = pxv / sres
                innov = o - x
                x = x + kx * innov
                v = v + kv * innov
                # Joseph-free form is exact here in exact arithmetic: P = (I - K H) P
                pvv = pvv - kv * pxv
                pxv = pxv - kx * pxv
                pxx = pxx - kx * pxx
            out[t, s, 0] = x
            out[t, s, 1] = v
            out[t, s, 2] = np.sqrt(max(pxx, 0.0))
            out[t, s, 3] = np.sqrt(max(pvv, 0.0))
        mean[t, 0], mean[t, 1] = x, v
        cov[t, 0], cov[t, 1], cov[t, 2] = pxx, pxv, pvv


class KalmanFilter:
    """Free-motion Kalman filter over ``trials`` independent trials (no randomness)."""

    name = "kalman"

    def __init__(self, params: Params, trials: int = 1):
        self.params = params
        self.trials = trials
        self.mean = np.zeros((trials, 2))
        self.cov = np.zeros((trials, 3))

    def initialize(self, first_obs: F64) -> None:
        """Prior N([o_0, v̄0], diag(σ_x0², σ_v0²)), v̄0 = prior_vel_mean; first_obs (trials,)."""
        p = self.params
        self.mean[:, 0] = first_obs
        self.mean[:, 1] = p.prior_vel_mean
        self.cov[:] = [p.init_pos_spread**2, 0.0, p.init_vel_spread**2]

    def step(self, reading: F64, obs: F64) -> F64:
        """Advance S steps: reading r_k, obs o_{k+1} (trials, S). Returns (trials, S, 4)."""
        p = self.params
        out = np.empty((*reading.shape, len(KALMAN_FIELDS)))
        _kf_block(
            self.mean,
            self.cov,
            np.ascontiguousarray(reading, np.float64),
            np.ascontiguousarray(obs, np.float64),
            p.dt,
            p.mass,
            p.input_noise**2,
            p.obs_noise**2,
            out,
        )
        return out


@warmup(__name__)
def _warm() -> None:
    kf = KalmanFilter(tiny_params(), trials=2)
    kf.initialize(np.zeros(2))
    kf.step(np.zeros((2, 3)), np.zeros((2, 3)))
