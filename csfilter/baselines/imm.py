"""An interacting-multiple-model (IMM) filter with a free and a contact mode; its contact-mode
probability is the confidence.

Both modes are linear-Gaussian in z = [x, v] with the observation o = x + γ, γ ~ N(0, σ_o²):

- free: the Kalman baseline's model (:mod:`csfilter.kalman`), z⁺ = A z + B r, A = [[1, h], [0, 1]],
  B = [h²/m, h/m], Q_f = σ_ε² B Bᵀ (r the F/T reading, σ_ε the input noise);
- contact, the palm held: z⁺ = [x, 0] + w, w ~ N(0, diag(σ_c², (σ_c/h)²)): the palm stays where
  it is, at rest, jittering by σ_c per step (the held noise).

The mode is a Markov chain with P(free → contact) = p_t and P(contact → free) = p_l per step.
Each step is Bar-Shalom's IMM cycle: mix the two modes' estimates with the mixing probabilities,
predict each with its model, update each with the observation (a missing one skips the update),
and weight the modes by their predicted probability times the likelihood of the innovation
(computed in log space). The prior is the Kalman baseline's, N([o_0, v̄0], diag(σ_x0², σ_v0²)),
in each mode, with mode probabilities ½, ½. The estimate is the modes' mixture.

Tuned: p_t, p_l and σ_c. The confidence is read at the run's detection threshold (like a
filter's). Score: the log-odds of the contact mode minus logit(θ). ROC: over θ, the filters' grid.
"""

from __future__ import annotations

import math

import numpy as np

from .._types import F64
from ..kernel_cache import kernel, warmup
from ..scores import confidence_grid
from .base import Baseline, Context, Knob, Lane, LaneOut, Settings

__all__ = ["Imm", "ImmModel"]

PROBS = (1e-4, 1e-3, 1e-2, 1e-1)
HELD_NOISE = (0.01, 0.1, 1.0)  # × σ_o


@kernel(nogil=True)
def _imm_block(reading, obs, model, trans, x, p, mu, out):  # type: ignore[no-untyped-def]
    """reading, obs (T, S); model = [h, m, q_f (σ_ε²), r (σ_o²), q_cx, q_cv]; trans (2, 2),
    trans[i, j] = P(i → j); x (T, 2, 2) [mode, (x, v)], p (T, 2, 3) [mode, (Pxx, Pxv, Pvv)],
    mu (T, 2) in/out; out (T, S, 4) = contact probability, mean x, mean v, log-odds contact."""
    h, m, qf, r, qcx, qcv = model[0], model[1], model[2], model[3], model[4], model[5]
    b0 = h * h / m
    b1 = h / m
    two_pi = 2.0 * math.pi
    n_t, n_s = reading.shape
    mx = np.empty((2, 2))
    mp = np.empty((2, 3))
    cbar = np.empty(2)
    logw = np.empty(2)
    for t in range(n_t):
        for s in range(n_s):
            # mixing: cbar_j = Σ_i trans[i, j] μ_i, ω_ij = trans[i, j] μ_i / cbar_j
            for j in range(2):
                cbar[j] = trans[0, j] * mu[t, 0] + trans[1, j] * mu[t, 1]
            for j in range(2):
                w0 = trans[0, j] * mu[t, 0] / cbar[j]
                w1 = trans[1, j] * mu[t, 1] / cbar[j]
                ax = w0 * x[t, 0, 0] + w1 * x[t, 1, 0]
                av = w0 * x[t, 0, 1] + w1 * x[t, 1, 1]
                mx[j, 0] = ax
                mx[j, 1] = av
                pxx = 0.0
                pxv = 0.0
                pvv = 0.0
                for i in range(2):
                    wi = w0 if i == 0 else w1
                    dx = x[t, i, 0] - ax
                    dv = x[t, i, 1] - av
                    pxx += wi * (p[t, i, 0] + dx * dx)
                    pxv += wi * (p[t, i, 1] + dx * dv)
                    pvv += wi * (p[t, i, 2] + dv * dv)
                mp[j, 0] = pxx
                mp[j, 1] = pxv
                mp[j, 2] = pvv
            u = reading[t, s]
            # free: z = A z + B u, P = A P Aᵀ + q_f B Bᵀ
            xf = mx[0, 0] + h * mx[0, 1] + b0 * u
            vf = mx[0, 1] + b1 * u
            x[t, 0, 0] = xf
            x[t, 0, 1] = vf
            p[t, 0, 0] = mp[0, 0] + 2.0 * h * mp[0, 1] + h * h * mp[0, 2] + qf * b0 * b0
            p[t, 0, 1] = mp[0, 1] + h * mp[0, 2] + qf * b0 * b1
            p[t, 0, 2] = mp[0, 2] + qf * b1 * b1
            # contact (held): z = [x, 0] + w
            x[t, 1, 0] = mx[1, 0]
            x[t, 1, 1] = 0.0
            p[t, 1, 0] = mp[1, 0] + qcx
            p[t, 1, 1] = 0.0
            p[t, 1, 2] = qcv
            o = obs[t, s]
            if o == o:
                for j in range(2):
                    pxx, pxv, pvv = p[t, j, 0], p[t, j, 1], p[t, j, 2]
                    sres = pxx + r
                    innov = o - x[t, j, 0]
                    kx = pxx / sres
                    kv = pxv / sres
                    x[t, j, 0] += kx * innov
                    x[t, j, 1] += kv * innov
                    p[t, j, 0] = pxx - kx * pxx
                    p[t, j, 1] = pxv - kx * pxv
                    p[t, j, 2] = pvv - kv * pxv
                    logw[j] = math.log(cbar[j]) - 0.5 * (innov * innov / sres + math.log(two_pi * sres))
            else:
                for j in range(2):
                    logw[j] = math.log(cbar[j])
            top = max(logw[0], logw[1])
            e0 = math.exp(logw[0] - top)
            e1 = math.exp(logw[1] - top)
            mu[t, 0] = e0 / (e0 + e1)
            mu[t, 1] = e1 / (e0 + e1)
            out[t, s, 0] = mu[t, 1]
            out[t, s, 1] = mu[t, 0] * x[t, 0, 0] + mu[t, 1] * x[t, 1, 0]
            out[t, s, 2] = mu[t, 0] * x[t, 0, 1] + mu[t, 1] * x[t, 1, 1]
            out[t, s, 3] = logw[1] - logw[0]


class ImmModel:
    """The two modes' matrices as numpy arrays (what a reference implementation needs): F, B, Q
    per mode, H, R, the transition matrix (``trans[i, j]`` = P(i → j)) and the prior."""

    def __init__(self, settings: Settings, ctx: Context):
        h, m = ctx.dt, ctx.mass
        self.dt = h
        self.mass = m
        b = np.array([h * h / m, h / m])
        self.F = (np.array([[1.0, h], [0.0, 1.0]]), np.array([[1.0, 0.0], [0.0, 0.0]]))
        self.B = (b[:, None], np.zeros((2, 1)))
        sc = settings["held_noise"]
        self.Q = (ctx.input_noise**2 * np.outer(b, b), np.diag([sc * sc, (sc / h) ** 2]))
        self.H = np.array([[1.0, 0.0]])
        self.R = np.array([[ctx.obs_noise**2]])
        pt, pl = settings["touch_prob"], settings["lift_prob"]
        self.trans = np.array([[1.0 - pt, pt], [pl, 1.0 - pl]])
        self.prior_v = ctx.prior_vel_mean
        self.prior_P = np.diag([ctx.init_pos_spread**2, ctx.init_vel_spread**2])
        self.vector = np.array([h, m, ctx.input_noise**2, ctx.obs_noise**2, sc * sc, (sc / h) ** 2])


class Imm(Baseline):
    name = "imm"
    label = "IMM (free / held)"
    description = (
        "An interacting-multiple-model filter with two linear-Gaussian modes, free motion (the Kalman baseline's "
        "model) and the palm held; its contact-mode probability is the confidence."
    )
    knobs = (
        Knob("touch_prob", "P(free → contact)", "", 1e-12, 0.5, "log", "probability per step of entering contact"),
        Knob("lift_prob", "P(contact → free)", "", 1e-12, 0.5, "log", "probability per step of leaving contact"),
        Knob("held_noise", "Held noise σ_c", "m", 1e-12, 1.0, "log", "std of the held palm's position per step"),
    )
    binary = False
    roc_knob = "confidence"
    context_fields = (
        "dt",
        "threshold",
        "mass",
        "input_noise",
        "obs_noise",
        "init_pos_spread",
        "init_vel_spread",
        "prior_vel_mean",
    )

    def coarse(self, ctx: Context) -> dict[str, tuple[float, ...]]:
        return {
            "touch_prob": PROBS,
            "lift_prob": PROBS,
            "held_noise": tuple(ctx.obs_noise * k for k in HELD_NOISE),
        }

    def defaults(self, ctx: Context) -> Settings:
        return {"touch_prob": 1e-2, "lift_prob": 1e-2, "held_noise": 0.1 * ctx.obs_noise}

    def roc_grid(self, settings: Settings, ctx: Context) -> F64:
        return confidence_grid(ctx.threshold)

    def lane(self, settings: Settings, ctx: Context, trials: int, roc: F64 | None) -> Lane:
        return _Lane(ImmModel(settings, ctx), ctx.threshold, trials, roc)


class _Lane(Lane):
    def __init__(self, model: ImmModel, threshold: float, trials: int, roc: F64 | None):
        self.model = model
        self.roc = roc
        self.logit = math.log(threshold) - math.log1p(-threshold) if 0.0 < threshold < 1.0 else math.nan
        self.threshold = threshold
        self.x = np.zeros((trials, 2, 2))
        self.p = np.zeros((trials, 2, 3))
        self.mu = np.full((trials, 2), 0.5)

    def initialize(self, obs0: F64, reading0: F64) -> None:
        m = self.model
        self.x[:, :, 0] = obs0[:, None]
        self.x[:, :, 1] = m.prior_v
        self.p[:] = [m.prior_P[0, 0], m.prior_P[0, 1], m.prior_P[1, 1]]

    def step(self, reading: F64, obs: F64) -> LaneOut:
        out = np.empty((*reading.shape, 4))
        _imm_block(
            np.ascontiguousarray(reading, np.float64),
            np.ascontiguousarray(obs, np.float64),
            self.model.vector,
            self.model.trans,
            self.x,
            self.p,
            self.mu,
            out,
        )
        conf = out[:, :, 0]
        if math.isfinite(self.logit):
            score = out[:, :, 3] - self.logit
        else:  # θ = 0 or 1: the score is the confidence's margin
            score = conf - self.threshold
        roc = None if self.roc is None else conf[:, :, None] >= self.roc[None, None, :]
        return LaneOut(conf.copy(), score, mean_x=out[:, :, 1].copy(), mean_v=out[:, :, 2].copy(), roc=roc)


@warmup(__name__)
def _warm() -> None:
    ctx = Context(0.002, 0.05, 0.5, 2.0, 0.5, 5e-4, 1e-3, 1e-2, 0.0, 5e-4, 0.1, (0.0,) * 20)
    lane = Imm().lane(Imm().defaults(ctx), ctx, 2, confidence_grid(0.5))
    lane.initialize(np.zeros(2), np.zeros(2))
    lane.step(np.ones((2, 3)), np.full((2, 3), np.nan))
