"""Running a MuJoCo world: the substeps between two rows and the truth each row gets.

The filters' clock has rows k = 0 … K at t_k = k·h (h = ``params.dt``); MuJoCo steps
``h / mj_timestep`` substeps between two rows. The controls (the arm's reference, the foot's
push-off, the table's force profile) are set once per row, as a robot's control loop would. Each
row's truth follows the closed-form block's convention, so that the filters' model
m·(v_{k+1} − v_k) = h·(u_k − λ_{k+1}) reads the same in every world:

- x_k, v_k: the palm's surface point (the foot's sole, x = −height) along the wall normal and its
  velocity, at t_k;
- u_k (``true_force``): the applied force over the step from k to k+1, the mean over its substeps:
  mujoco-arm, what the wrist's force sensor measures (the force between arm and palm);
  mujoco-table, the commanded push; mujoco-foot, gravity plus the leg's push on the foot, from
  the foot's momentum: u_k = m·(v_{k+1} − v_k)/h + λ_{k+1};
- λ_k (``contact_force``): the mean normal force of the palm–wall (foot–ground) contacts over the
  step that ends at row k (``mj_contactForce``, summed over the pair's contacts); λ_0 = 0;
- the contact flag: λ_k above ``mj_contact_threshold`` (row 0: the start gap within the contact
  tolerance);
- the wall (``true_wall``): where the wall's surface is at t_k (mujoco-foot: it sinks as the ground
  settles);
- the sensed force s_k: the true value behind the F/T reading of row k, the mean over the step from
  k to k+1 of what the sensor measures: u_k for the palm worlds, the ground reaction force
  λ_{k+1} for the foot (its sensor is a load cell under the foot).

A trial's physics (start gap, speeds, push-off time, settle rate) is drawn by
:func:`~csfilter.worlds.models.trial_physics`; a trial's truth is a pure function of the
parameters, the seed and the trial id (MuJoCo is deterministic on one machine and version), and
is cached by :mod:`csfilter.worlds.cache`.
"""

from __future__ import annotations

import functools
from typing import Any

import mujoco
import numpy as np

from .._types import F64
from ..params import ConfigError, Params
from . import models

__all__ = ["ROWS", "simulate_trial"]

ROWS = ("x", "v", "u", "lam", "contact", "wall", "sensed")
"""The rows of a trial's truth array (7, K+1)."""
X, V, U, LAM, CONTACT, WALL, SENSED = range(len(ROWS))


def sensed_force(truth: F64, measures: str) -> F64:
    """What the F/T reading of each row measures (trials, K+1), from every trial's truth (trials, 7,
    K+1): the world's own sensor (``world``: SENSED), the applied force u_k (``applied``), or the
    contact force over the step k → k+1, λ_{k+1} (``contact``; the last row repeats its λ)."""
    if measures == "applied":
        return truth[:, U]
    if measures == "contact":
        lam = truth[:, LAM]
        return np.concatenate([lam[:, 1:], lam[:, -1:]], axis=1)
    return truth[:, SENSED]


@functools.lru_cache(maxsize=64)
def _model(xml: str) -> mujoco.MjModel:
    """The compiled model of an MJCF text (an MjModel is read-only while stepping: shared)."""
    return mujoco.MjModel.from_xml_string(xml)


class _World:
    """How one world is driven and read; :func:`simulate_trial` steps it."""

    def __init__(self, p: Params, tp: models.TrialPhysics, model: mujoco.MjModel, data: mujoco.MjData):
        self.p, self.tp, self.model, self.data = p, tp, model, data
        self._buf = np.zeros(6)
        self._pair = (model.geom("palm" if p.world != "mujoco-foot" else "foot").id, self._other())

    def _other(self) -> int:
        return int(self.model.geom("wall").id)

    def normal_force(self) -> float:
        """The normal force of the palm–wall (foot–ground) contacts at this substep, N (≥ 0)."""
        d = self.data
        if d.ncon == 0:
            return 0.0
        a, b = self._pair
        con = d.contact
        g1, g2 = con.geom1, con.geom2
        total = 0.0
        for i in range(d.ncon):
            if (g1[i] == a and g2[i] == b) or (g1[i] == b and g2[i] == a):
                mujoco.mj_contactForce(self.model, d, i, self._buf)
                total += self._buf[0]
        return total

    def start(self) -> None:
        """Set the initial velocity (v0 toward the wall)."""

    def control(self, k: int, t: float) -> None:
        """Set the controls for the step from row k (at t s) to row k+1."""

    def sensed(self, lam: float) -> float:
        """What the force sensor measures at this substep (``lam`` the contact's normal force), N."""
        return 0.0

    def state(self) -> tuple[float, float, float]:
        """(x m, v m/s, the wall's surface m) now."""
        raise NotImplementedError


class _Arm(_World):
    def start(self) -> None:
        self.data.qvel[0] = self.p.v0

    def control(self, k: int, t: float) -> None:
        p, tp = self.p, self.tp
        if p.mj_servo == "velocity":
            self.data.ctrl[0] = tp.speed
            return
        # the reference (in joint coordinates: 0 at the start) moves at the arm speed and stops
        # press depth beyond the wall; ctrl carries the velocity feed-forward kv/kp·v_ref
        end = tp.gap + p.mj_press_depth
        ref = min(tp.speed * t, end)
        v_ref = tp.speed if tp.speed * t < end else 0.0
        self.data.ctrl[0] = ref + (p.mj_kv / p.mj_kp * v_ref if p.mj_kp > 0 else 0.0)

    def sensed(self, lam: float) -> float:
        return float(self.data.sensordata[0])  # the wrist: the force between arm and palm, along x

    def state(self) -> tuple[float, float, float]:
        return self.p.wall - self.tp.gap + float(self.data.qpos[0]), float(self.data.qvel[0]), self.p.wall


class _Foot(_World):
    def _other(self) -> int:
        return int(self.model.geom("ground").id)

    def start(self) -> None:
        self.data.qvel[self.model.joint("hop").dofadr[0]] = -self.p.v0
        self._hop = int(self.model.joint("hop").qposadr[0])
        self._leg = int(self.model.joint("leg").qposadr[0])
        self._ground = int(self.model.joint("ground").qposadr[0])

    def control(self, k: int, t: float) -> None:
        on = self.tp.pushoff_time <= t < self.tp.pushoff_time + self.p.mj_pushoff_duration
        self.data.ctrl[0] = self.p.mj_pushoff_force if on else 0.0

    def sensed(self, lam: float) -> float:
        return lam  # a load cell under the foot: the ground reaction force

    def state(self) -> tuple[float, float, float]:
        # from qpos, not xpos: after mj_step the positions are new but the kinematics are the old
        # state's (slide joints only, so qpos and qvel share indices)
        d = self.data
        sole = -self.p.wall + self.tp.gap + float(d.qpos[self._hop] + d.qpos[self._leg])
        vz = float(d.qvel[self._hop] + d.qvel[self._leg])
        surface = -self.p.wall + float(d.qpos[self._ground])
        return -sole, -vz, -surface


class _Table(_World):
    def start(self) -> None:
        self.data.qvel[0] = self.p.v0
        self._sensed = False
        self._u = _initial_push(self.p, self.tp)

    def control(self, k: int, t: float) -> None:
        if k > 0:
            self._u = self._push(t)
        self.data.ctrl[0] = self._u

    def _push(self, t: float) -> float:
        """The closed-form block's force profile, on this trial's scale (see Params.force_profile)."""
        p, s = self.p, self.tp.push_scale
        if p.force_profile == "constant":
            return p.force * s
        if self._sensed:
            return p.hold_force * s
        if p.force_profile == "guarded":
            return p.force * s * (min(1.0, t / p.ramp_time) if p.ramp_time > 0 else 1.0)
        limit = abs(p.force) * s
        v = float(self.data.qvel[0])
        return min(max(p.velocity_gain * (p.approach_speed * s - v), -limit), limit)

    def contact_seen(self, lam: float) -> None:
        """The guarded moves hold their force once contact has been sensed (a step with λ > 0)."""
        if lam > 0.0:
            self._sensed = True

    def sensed(self, lam: float) -> float:
        return self._u

    def state(self) -> tuple[float, float, float]:
        return self.p.wall - self.tp.gap + float(self.data.qpos[0]), float(self.data.qvel[0]), self.p.wall


def _initial_push(p: Params, tp: models.TrialPhysics) -> float:
    s = tp.push_scale
    if p.force_profile == "guarded":
        return 0.0 if p.ramp_time > 0 else p.force * s
    if p.force_profile == "guarded-approach":
        limit = abs(p.force) * s
        return min(max(p.velocity_gain * (p.approach_speed * s - p.v0), -limit), limit)
    return p.force * s


_WORLDS: dict[str, type[_World]] = {"mujoco-arm": _Arm, "mujoco-foot": _Foot, "mujoco-table": _Table}


def simulate_trial(p: Params, seed: int, trial: int, *, substeps: list[float] | None = None) -> F64:
    """The truth of one trial, (7, K+1) float64, rows :data:`ROWS` (see the module docstring).

    ``substeps``: if given, the contact's normal force of every substep is appended to it (N; the
    rows hold their means). Raises :class:`~csfilter.params.ConfigError` when MuJoCo diverges (it
    would reset the state and carry on), naming the parameters to change.
    """
    tp = models.trial_physics(p, seed, trial)
    model = _model(models.mjcf(p, tp))
    data = mujoco.MjData(model)
    world = _WORLDS[p.world](p, tp, model, data)
    world.start()
    mujoco.mj_forward(model, data)
    h, n, steps = p.dt, round(p.dt / p.mj_timestep), p.steps
    out = np.zeros((len(ROWS), steps + 1))
    x, v, wall = world.state()
    out[X, 0], out[V, 0], out[WALL, 0] = x, v, wall
    out[CONTACT, 0] = float(wall - x <= p.contact_tolerance)
    seen = getattr(world, "contact_seen", None)
    foot = p.world == "mujoco-foot"
    for k in range(steps + 1):  # step k: row k → k+1; the last one only for u_K and s_K
        world.control(k, k * h)
        u_sum = lam_sum = 0.0
        for _ in range(n):
            mujoco.mj_step(model, data)  # the forces of a step are those at its start: read after it
            lam_j = world.normal_force()
            lam_sum += lam_j
            if substeps is not None:
                substeps.append(lam_j)
            u_sum += world.sensed(lam_j)
        lam = lam_sum / n
        x1, v1, wall1 = world.state()
        out[U, k] = p.mass * (v1 - v) / h + lam if foot else u_sum / n
        out[SENSED, k] = lam if foot else u_sum / n
        if seen is not None:
            seen(lam)
        if k < steps:
            out[X, k + 1], out[V, k + 1], out[WALL, k + 1] = x1, v1, wall1
            out[LAM, k + 1] = lam
            out[CONTACT, k + 1] = float(lam > p.mj_contact_threshold)
        v = v1
    _check(p, data, out)
    return out


MAX_SPEED = 100.0
"""m/s: no world here moves this fast; a state that does has diverged (a saturated servo or a
contact that throws the palm away stays finite, so MuJoCo's own warning does not see it)."""


def _check(p: Params, data: Any, out: F64) -> None:
    bad = data.warning[mujoco.mjtWarning.mjWARN_BADQACC]
    finite = bool(np.isfinite(out).all())
    fast = np.flatnonzero(np.abs(out[V]) > MAX_SPEED) if finite else np.array([0])
    if bad.number > 0 or not finite or fast.size:
        when = bad.time if bad.number > 0 else fast[0] * p.dt
        raise ConfigError(
            [
                (
                    "params.mj_timestep",
                    f"the {p.world} world diverged in MuJoCo (at t = {when:.4g} s: "
                    + ("non-finite state" if bad.number > 0 or not finite else f"faster than {MAX_SPEED:g} m/s")
                    + "): use a smaller mj_timestep or a softer contact (solref), servo or leg",
                )
            ]
        )


# --------------------------------------------------------------------------- the scenario
MAX_ROWS = 10_000_000
"""A MuJoCo scenario holds every trial's truth in memory (7 float64 per row): at most this many
rows (trials × (steps + 1); 560 MB)."""


def trial_truth(p: Params, seed: int, trial: int, *, cache: bool = True) -> F64:
    """One trial's truth (7, K+1), from the cache (:mod:`csfilter.worlds.cache`) or simulated."""
    from .cache import CACHE, truth_key

    shape = (len(ROWS), p.steps + 1)
    if not cache:
        return simulate_trial(p, seed, trial)
    return CACHE.get(truth_key(p, seed, trial), shape, lambda: simulate_trial(p, seed, trial))


class MujocoScenario:
    """A MuJoCo world (``params.world``) for trials ``trial_ids``: each trial its own physics
    (:func:`~csfilter.worlds.models.trial_physics`), the sensors of
    :class:`~csfilter.sensors.SensorLayer` on it. Rows carry trial 0's truth in their fields and
    every trial's in ``per_trial``."""

    has_truth = True
    has_contact = True
    varies_by_trial = True

    def __init__(self, params: Params, seed: int = 0, trial_ids: Any = 1, *, cache: bool = True):
        if params.world not in _WORLDS:
            raise ConfigError(
                [("params.world", f"got {params.world!r}; a MuJoCo world is one of {', '.join(_WORLDS)}")]
            )
        self.params = params
        self.seed = seed
        ids = np.arange(trial_ids) if isinstance(trial_ids, int) else np.asarray(trial_ids, np.int64)
        self.trial_ids = ids
        self.trials = int(ids.size)
        self.dt = params.dt
        self.steps = params.steps
        self.cache = cache
        rows = self.trials * (self.steps + 1)
        if rows > MAX_ROWS:
            raise ConfigError(
                [
                    (
                        "trials",
                        f"a MuJoCo world holds its truth in memory: trials × (steps + 1) = {rows} rows, at most "
                        f"{MAX_ROWS} are allowed; run fewer trials or steps per run",
                    )
                ]
            )
        self._truth: F64 | None = None

    def truth(self) -> F64:
        """Every trial's truth, (trials, 7, K+1) (see :data:`ROWS`)."""
        if self._truth is None:
            self._truth = np.stack(
                [trial_truth(self.params, self.seed, int(t), cache=self.cache) for t in self.trial_ids]
            )
        return self._truth

    def stream(self) -> Any:
        from ..scenario import Rows, RowStream, Truth
        from ..sensors import SensorLayer

        truth = self.truth()
        sensors = SensorLayer(self.params, self.seed, self.trial_ids)
        sensed = sensed_force(truth, self.params.ft_measures)
        dt = self.dt

        def fields(a: F64) -> dict[str, Any]:
            return {
                "true_x": a[..., X, :].copy(),
                "true_v": a[..., V, :].copy(),
                "true_force": a[..., U, :].copy(),
                "contact_force": a[..., LAM, :].copy(),
                "true_contact": a[..., CONTACT, :] > 0.5,
                "true_wall": a[..., WALL, :].copy(),
            }

        class _S(RowStream):
            def _make(self, start: int, count: int) -> Rows:
                block = truth[:, :, start : start + count]
                obs, reading = sensors.measure(block[:, X], sensed[:, start : start + count])
                return Rows(
                    start,
                    (start + np.arange(count, dtype=np.float64)) * dt,
                    obs,
                    reading,
                    Truth(**fields(block)),
                    **fields(block[0]),
                )

        return _S(self.steps + 1)
