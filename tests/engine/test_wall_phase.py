"""A wall re-estimated at each new contact phase (``wall_motion`` per_phase), and ``auto``'s choice
among the static map, the random walk at each size of its ladder and the per-phase jump.

The data of the per-phase tests: a hop in the virtual world (the filters' rigid model is right):
the palm is pushed onto the wall (2 N), pulled off it (−2 N from 0.6 s to 0.8 s), pushed back
and lands again at about 1.3 s; the wall moves by ``shift`` at 0.9 s, while the palm is off it
(a ground that settles between hops). Its references: given the contact phases, the rigid wall
is linear-Gaussian in the observations (in contact the palm is at its wall), so the exact
posterior of the wall at the end is a Kalman update of the first phase's wall carried through
the jump. The walk-size tests use the settling wall of test_wall_motion (the palm stays on it),
whose reference is the local-level Kalman filter's evidence for each walk size.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest
from test_wall_motion import _settling

from csfilter.dynamics import rigid_step
from csfilter.params import RunConfig
from csfilter.runner import Stepper
from csfilter.scenario import Trajectory, TrajectoryScenario

STEPS = 800
MOVE = 0.9  # s: when the wall moves (the palm is off it from 0.6 s to about 1.3 s)


def _hop(p: Any, trials: int, seed: int, shift: float) -> Trajectory:
    """The hop: the truth by the rigid model with the wall moved by ``shift`` at MOVE; the
    readings are the applied force with the preset's F/T noise, the observations the position
    with its position noise."""
    t = np.arange(STEPS + 1) * p.dt
    u = np.where(t < 0.6, 2.0, np.where(t < 0.8, -2.0, 2.0))
    wall = np.where(t < MOVE, p.wall, p.wall + shift)
    x, v, lam = np.zeros(STEPS + 1), np.zeros(STEPS + 1), np.zeros(STEPS + 1)
    for k in range(STEPS):
        s = rigid_step(x[k], v[k], u[k], mass=p.mass, dt=p.dt, wall=float(wall[k + 1]))
        x[k + 1], v[k + 1], lam[k + 1] = float(s.x), float(s.v), float(s.force)
    contact = (lam > 0.0) | (wall - x <= p.contact_tolerance)
    rng = np.random.default_rng(seed)
    obs = x[None] + p.obs_noise * rng.standard_normal((trials, STEPS + 1))
    reading = u[None] + p.ft_noise * rng.standard_normal((trials, STEPS + 1))
    return Trajectory(
        p.dt, t, obs, reading, true_x=x, true_v=v, true_force=u, contact_force=lam, true_contact=contact, true_wall=wall
    )


def _config(trials: int, particles: int, filters: tuple[str, ...], seed: int, **params: Any) -> RunConfig:
    return RunConfig.from_dict(
        {
            "wall": "estimated",
            "trials": trials,
            "seed": seed,
            "kalman": False,
            "baselines": [],
            "traces": "none",
            "filters": list(filters),
            "models": ["rigid"],
            "params": {"particles": particles, "steps": STEPS, **params},
        }
    )


def _final_walls(cfg: RunConfig, traj: Trajectory, pair: tuple[str, str]) -> tuple[np.ndarray, np.ndarray]:
    """Each trial's posterior mean and std of the wall at the end."""
    st = Stepper(cfg.replace(params={"wall": float(traj.true_wall[-1])}), TrajectoryScenario(traj), traces="none")
    while not st.done:
        st.advance(st.block_steps())
    fields = st.filters[pair].out_fields
    last = st._last[pair]
    return last[:, fields.index("wall_mean")], last[:, fields.index("wall_std")]


def _reference(p: Any, traj: Trajectory, jump: str, jump_std: float) -> tuple[np.ndarray, np.ndarray]:
    """The exact posterior of the wall at the end given the contact phases, per trial: the wall
    prior N(mean, std²) updated by the first phase's observations (o = x_w + N(0, σ_o²)), carried
    through the jump (its variance + jump_std², or the prior again for a jump that redraws it),
    updated by the second phase's. The truncation of the jump to the palm's reach is ignored: the
    palm turns back ≥ 10 mm short of the wall, 2 jump std or more (it drops ≤ 2.3 % of the jump's
    mass, all of it ≥ 10 mm from the second phase's observations, 0.04 mm apart)."""
    first = traj.true_contact & (traj.time < MOVE)
    second = traj.true_contact & (traj.time >= MOVE)
    r = p.obs_noise**2
    means, stds = [], []
    for o in traj.obs:
        v0 = p.wall_prior_std**2
        v1 = 1.0 / (1.0 / v0 + first.sum() / r)
        m1 = v1 * (p.wall_prior_mean / v0 + o[first].sum() / r)
        m1, v1 = (p.wall_prior_mean, v0) if jump == "prior" else (m1, v1 + jump_std**2)
        v2 = 1.0 / (1.0 / v1 + second.sum() / r)
        means.append(v2 * (m1 / v1 + o[second].sum() / r))
        stds.append(math.sqrt(v2))
    return np.array(means), np.array(stds)


@pytest.mark.parametrize("jump", ["normal", "prior"])
def test_the_per_phase_wall_is_the_exact_posterior_given_the_contact_phases(jump: str) -> None:
    """NIPF at 1000 particles on 20 hops whose wall moved 3 mm in flight: the posterior mean at the
    end within 0.25 reference std of the exact one in every trial, and its std within 20 %
    (measured: z = (mean − exact)/std within ±0.19, spread 0.06 (normal) and 0.09 (prior); std
    ratio 0.87–1.06 and 0.93–1.16). The static map fails the same check by 70 std."""
    cfg = _config(20, 1000, ("nipf",), 5, wall_motion="per_phase", wall_jump=jump)
    p = cfg.params
    traj = _hop(p, 20, 21, 0.003)
    ref_mean, ref_std = _reference(p, traj, jump, p.wall_jump_std)
    mean, std = _final_walls(cfg, traj, ("nipf", "rigid"))
    z = (mean - ref_mean) / ref_std
    assert np.abs(z).max() < 0.25, np.round(z, 3)
    assert np.all(np.abs(std / ref_std - 1.0) < 0.2), np.round(std / ref_std, 3)
    static, _ = _final_walls(cfg.replace(params={"wall_motion": "static"}), traj, ("nipf", "rigid"))
    assert np.abs((static - ref_mean) / ref_std).min() > 20.0


def test_a_vanishing_jump_is_the_static_map() -> None:
    """On hops whose wall does not move, a jump of 0.1 µm: the per-phase wall at the end is the
    static map's to within a quarter of the exact posterior's std in every trial, and on average
    less than half as far from it as the static map is from the exact posterior (the filters' own
    Monte-Carlo error; measured: 0.185 std at most, 0.054 on average, against 0.372; both filters' z against the exact static posterior: mean −0.19 and −0.20,
    spread 0.47 and 0.48). The jump's draws are not the static map's (it takes no Liu–West move
    in flight), so the two agree to the filters' error, not to the bit."""
    cfg = _config(20, 1000, ("nipf",), 5, wall_motion="per_phase", wall_jump_std=1e-7)
    p = cfg.params
    traj = _hop(p, 20, 21, 0.0)
    ref_mean, ref_std = _reference(p, traj, "normal", 0.0)
    jumped, _ = _final_walls(cfg, traj, ("nipf", "rigid"))
    static, _ = _final_walls(cfg.replace(params={"wall_motion": "static"}), traj, ("nipf", "rigid"))
    gap = np.abs(jumped - static) / ref_std
    assert gap.max() < 0.25, np.round(gap, 3)
    assert gap.mean() < 0.5 * np.mean(np.abs(static - ref_mean) / ref_std)


def test_per_phase_is_the_static_map_where_the_palm_never_leaves_its_wall() -> None:
    """The virtual preset's palm lands once and stays: no particle of SIR (no proposal noise) ever
    lifts off and turns back, so its per-phase run is the static one to the bit."""
    outs = []
    for motion in ("static", "per_phase"):
        cfg = RunConfig.from_dict(
            {
                "wall": "estimated",
                "trials": 3,
                "seed": 2,
                "kalman": False,
                "baselines": [],
                "traces": "none",
                "filters": ["sir"],
                "models": ["rigid"],
                "params": {"steps": 300, "wall_motion": motion},
            }
        )
        st = Stepper(cfg, traces="none")
        outs.append(np.concatenate([st.advance(64).outputs[("sir", "rigid")] for _ in range(5)], axis=1))
    assert np.array_equal(outs[0], outs[1])


def _auto(shift: float) -> dict[str, Any]:
    cfg = _config(20, 150, ("nipf",), 3, wall_motion="auto")
    traj = _hop(cfg.params, 20, 11, shift)
    return Stepper(cfg.replace(params={"wall": float(traj.true_wall[-1])}), TrajectoryScenario(traj)).run().to_json()


def test_auto_refinds_a_wall_that_moved_between_hops_and_keeps_a_static_one() -> None:
    """20 hops, NIPF at 150 particles: the static map keeps the first wall, 3 mm short (90 %
    coverage at the end 0.00); auto picks the per-phase jump in ≥ 90 % of trials (measured 20 of
    20) and holds the moved wall in ≥ 85 % (measured 0.95, |error| 0.024 mm); on a wall that
    does not move it keeps the static map (measured 19 of 20 trials, jointly static)."""
    moved = _auto(0.003)
    m = moved["wall_motion"]["nipf/rigid"]
    assert [c["motion"] for c in m["candidates"]] == [
        "static",
        "random_walk",
        "random_walk",
        "random_walk",
        "per_phase",
    ]
    assert m["walk_sizes"] == pytest.approx([0.005 / 3, 0.005, 0.015], rel=1e-15)
    assert np.mean([c == "per_phase" for c in m["chosen"]]) >= 0.9 and m["joint_choice"] == "per_phase"
    assert moved["metrics"]["nipf/rigid"]["wall_cover90"]["mean"] >= 0.85
    table = np.array(m["evidence_by_candidate"])
    assert [m["candidates"][k]["motion"] for k in table.argmax(axis=0)] == m["chosen"]
    static = _auto(0.0)["wall_motion"]["nipf/rigid"]
    assert static["joint_choice"] == "static" and static["moving_rate"] <= 0.1


def _local_level_evidence(obs: np.ndarray, r: float, q: float) -> float:
    """The exact log evidence of o_k = w_k + N(0, r), w_k = w_{k−1} + N(0, q), w_0 at the first
    observation with variance r (the local-level model's Kalman filter)."""
    m, v, ll = obs[0], r, 0.0
    for y in obs:
        v += q
        s = v + r
        ll -= 0.5 * (math.log(2.0 * math.pi * s) + (y - m) ** 2 / s)
        m += v / s * (y - m)
        v *= r / s
    return ll


@pytest.mark.parametrize("given", [0.0005, 0.005])
def test_auto_chooses_the_walk_size_the_exact_evidence_prefers(given: float) -> None:
    """A wall settling 3 mm under the palm, the walk given 3× too small or too large: auto's
    ladder (given/3, given, 3·given) picks, in every trial, the size whose exact local-level
    evidence over the contact's observations is the highest (measured: 1.5 mm/√s from 0.5 and
    1.67 from 5 mm/√s, in 20 of 20 trials). The filters' lead of that size over the given one is
    not the exact lead: 22.0 against 20.8 nats on average from 5 mm/√s, but 93.3 against 29.8
    from 0.5 mm/√s (150 particles follow a walk too slow for the wall worse than the exact
    filter does), and a size far too large is far below the exact evidence (−34,000 against −84
    nats at 15 mm/√s: a walk of 0.7 mm a step, more than the position noise); so only the
    choice and the lead's sign are asserted."""
    base = RunConfig.from_dict(
        {
            "wall": "estimated",
            "trials": 20,
            "seed": 3,
            "kalman": False,
            "baselines": [],
            "traces": "none",
            "filters": ["nipf"],
            "models": ["rigid"],
            "params": {"particles": 150, "wall_motion": "auto", "wall_walk_std": given},
        }
    )
    traj, final = _settling(base, 0.003)
    doc = Stepper(base.replace(params={"wall": final}), TrajectoryScenario(traj)).run().to_json()
    m = doc["wall_motion"]["nipf/rigid"]
    p = base.params
    sizes = m["walk_sizes"]
    assert sizes == pytest.approx([given / 3, given, 3 * given], rel=1e-15)
    contact = np.asarray(traj.true_contact)
    exact = np.array(
        [[_local_level_evidence(o[contact], p.obs_noise**2, s**2 * p.dt) for s in sizes] for o in traj.obs]
    )
    best = exact.argmax(axis=1)
    assert np.all(best == best[0]) and best[0] in (0, 2)  # the given size is off, a neighbour wins
    assert m["chosen_walk_std"] == [sizes[best[0]]] * 20
    assert m["joint_walk_std"] == sizes[best[0]]
    walks = np.array(m["evidence_by_candidate"][1:4]).T  # trials × sizes
    lead = walks[:, best[0]] - walks[:, 1]
    exact_lead = exact[:, best[0]] - exact[:, 1]
    assert np.all(lead > 0) and np.all(exact_lead > 0)


def test_the_work_counts_every_candidate() -> None:
    """RunConfig.work: auto runs 1 + wall_walk_sizes + 1 filters per pair (static, the walks, the
    per-phase jump); per_phase and random_walk one."""
    cfg = _config(2, 100, ("nipf",), 0)
    one = cfg.work()
    assert cfg.replace(params={"wall_motion": "per_phase"}).work() == one
    assert cfg.replace(params={"wall_motion": "auto"}).work() == 5 * one
    assert cfg.replace(params={"wall_motion": "auto", "wall_walk_sizes": 1}).work() == 3 * one
    assert cfg.replace(params={"wall_motion": "auto", "map_replicas": 2}).work() == 6 * one
