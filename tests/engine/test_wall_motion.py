"""A map that may move (``wall_motion``), the choice between a static and a moving wall by the
model evidence (auto), and the warning for a posterior piled up at its prior's edge.

The data: the virtual world (the filters' rigid model is right) with a wall that settles after
the touchdown, d·(1 − exp(−t/τ)) beyond where it was touched, the palm staying on it (its
observations keep their noise); the truth at the end is the settled wall. d = 0 is a static wall.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np
import pytest

from csfilter.params import RunConfig
from csfilter.runner import Stepper
from csfilter.scenario import Trajectory, TrajectoryScenario, simulate

TRIALS = 20
PARTICLES = 150
SETTLE = 0.003  # m
TAU = 0.1  # s


def _settling(cfg: RunConfig, settle: float) -> tuple[Trajectory, float]:
    """The config's world with its wall settling by ``settle`` after the touchdown; and the
    settled wall."""
    p = cfg.params
    tr = simulate(p, trials=cfg.trials, seed=11)
    onset = tr.onset_row
    assert onset is not None and tr.true_x is not None and tr.true_contact is not None
    wall = np.full(tr.time.shape, p.wall)
    wall[onset:] += settle * (1.0 - np.exp(-(tr.time[onset:] - tr.time[onset]) / TAU))
    x = np.where(tr.true_contact, wall, tr.true_x)
    obs = tr.obs + (x - tr.true_x)[None, :]
    return dataclasses.replace(tr, obs=obs, true_x=x, true_wall=wall), float(wall[-1])


def _run(motion: str, settle: float, filters: tuple[str, ...] = ("nipf", "sir"), **params: Any) -> dict[str, Any]:
    base = RunConfig.from_dict(
        {
            "wall": "estimated",
            "trials": TRIALS,
            "seed": 3,
            "kalman": False,
            "baselines": [],
            "traces": "summary",
            "filters": list(filters),
            "models": ["rigid"],
            "params": {"particles": PARTICLES, **params},
        }
    )
    traj, final = _settling(base, settle)
    cfg = base.replace(params={"wall": final, "wall_motion": motion})  # the truth the metrics judge by
    return Stepper(cfg, TrajectoryScenario(traj)).run().to_json()


def _cover90(doc: dict[str, Any], name: str) -> float:
    return float(doc["metrics"][name]["wall_cover90"]["mean"])


def test_a_static_map_loses_a_settling_wall_and_a_moving_one_holds_it() -> None:
    """The issue's symptom, reproduced and fixed: with a static map every trial's 90 % interval at
    the end misses the settled wall (it stays on the first wall, 2 mm short); with the wall's
    random walk it holds it in at least 80 % (measured 0.95 with NIPF and SIR, 20 trials)."""
    static = _run("static", SETTLE)
    moving = _run("random_walk", SETTLE)
    for name in ("nipf/rigid", "sir/rigid"):
        assert _cover90(static, name) == 0.0
        assert _cover90(moving, name) >= 0.8
        err = moving["metrics"][name]["wall_error"]["mean"]
        assert abs(err) < 5e-4  # within 0.5 mm of the settled wall (measured 0.04 mm)
    assert "wall_motion" not in static  # a static map reports nothing new
    assert set(moving["wall_motion"]["nipf/rigid"]) == {"walk_std", "evidence"}


def test_auto_picks_the_moving_map_on_a_settling_wall_and_keeps_its_interval() -> None:
    """auto with the walk at Wall walk std alone (wall_walk_sizes 1) beside the static and the
    per-phase maps: the palm never leaves the settling wall, so the per-phase map is the static
    one and the random walk wins."""
    doc = _run("auto", SETTLE, wall_walk_sizes=1)
    moving = _run("random_walk", SETTLE)
    for name in ("nipf/rigid", "sir/rigid"):
        m = doc["wall_motion"][name]
        assert m["moving_rate"] >= 0.9 and m["joint_choice"] == "random_walk"  # measured 1.0
        diff = np.array(m["evidence_moving"]) - np.array(m["evidence_static"])
        assert (diff > 0).mean() == m["moving_rate"]
        # the chosen filter's metrics: on the trials it chose the moving map, the moving run's own
        chose = np.array([c == "random_walk" for c in m["chosen"]])
        ours = np.array(doc["per_trial"][name]["wall_cover90"])
        theirs = np.array(moving["per_trial"][name]["wall_cover90"])
        assert np.array_equal(ours[chose], theirs[chose])
        assert _cover90(doc, name) >= 0.8
    # the twin's evidence is the random_walk run's own (the same seeds, the same streams): the same
    # per-step factors, summed in blocks of another size (the twin doubles a step's memory), so
    # equal to the rounding of a sum of 500 terms
    twin = doc["wall_motion"]["nipf/rigid"]["evidence_moving"]
    assert twin == pytest.approx(moving["wall_motion"]["nipf/rigid"]["evidence"], rel=1e-13, abs=0)


def test_auto_keeps_the_static_map_on_a_static_wall() -> None:
    """On a wall that does not move the random walk only spreads the map: the static filter's
    evidence is higher than every random walk's in every trial (measured with the default touched-wall
    move "gibbs", NIPF: by 8.3–14.6 nats at the smallest walk std, 31–45 at the middle one; with the
    Liu–West move one trial in 20 preferred the smallest walk by 5.6 nats), the per-phase map is the
    static one there (the palm never leaves the wall), and auto keeps the static map, with the static
    run's own metrics."""
    doc = _run("auto", 0.0, filters=("nipf",))
    static = _run("static", 0.0, filters=("nipf",))
    m = doc["wall_motion"]["nipf/rigid"]
    assert m["moving_rate"] <= 0.1 and m["joint_choice"] == "static"  # measured 0.0
    ev_static = np.array(m["evidence_static"])
    walks = [
        ev for c, ev in zip(m["candidates"], m["evidence_by_candidate"], strict=True) if c["motion"] == "random_walk"
    ]
    assert len(walks) >= 1
    for ev in walks:
        assert min(ev_static - np.array(ev)) > 1.0
    keep = [c == "static" for c in m["chosen"]]
    for k, ours in doc["per_trial"]["nipf/rigid"].items():
        theirs = static["per_trial"]["nipf/rigid"][k]
        assert [a for a, c in zip(ours, keep, strict=True) if c] == [a for a, c in zip(theirs, keep, strict=True) if c]
    assert _cover90(doc, "nipf/rigid") >= 0.7  # the static filter's own coverage (measured 0.85)


def test_a_posterior_at_its_prior_edge_is_a_warning() -> None:
    """A uniform prior that ends 1 mm short of the wall: the posterior piles up at its upper end,
    and the result says so; a prior that holds the wall gives no warning."""
    wall = 0.05
    short = _run("static", 0.0, filters=("nipf",), wall_prior="uniform", wall_prior_lo=0.03, wall_prior_hi=wall - 1e-3)
    assert len(short["warnings"]) == 1
    text = short["warnings"][0]
    assert text.startswith("nipf/rigid: the wall's posterior at the end reaches within 2 % of its prior's end")
    assert f"in {TRIALS} of {TRIALS} trial(s)" in text and "widen it" in text
    fine = _run("static", 0.0, filters=("nipf",), wall_prior="uniform", wall_prior_lo=0.03, wall_prior_hi=0.07)
    assert "warnings" not in fine
    assert fine["map_prior"] == {"wall": "uniform over [30, 70] mm"}


def test_the_evidence_is_the_same_bits_however_the_run_is_split() -> None:
    """wall_motion auto's log evidences (and so its choice) are the step-by-step sums of the
    filters' per-step evidences, left to right: the same bits run whole, in blocks of 37 steps or
    one step at a time; and they equal a left-to-right sum of the per-step outputs."""
    cfg = RunConfig.from_dict(
        {
            "wall": "estimated",
            "trials": 2,
            "seed": 5,
            "kalman": False,
            "baselines": [],
            "traces": "none",
            "filters": ["nipf"],
            "models": ["rigid"],
            "params": {"particles": 60, "steps": 150, "wall_motion": "auto"},
        }
    )
    docs = []
    for block in (cfg.params.steps, 37, 1):
        stepper = Stepper(cfg, traces="none")
        per_step: list[np.ndarray] = []
        while not stepper.done:
            adv = stepper.advance(block)
            pf = stepper.filters[("nipf", "rigid")]
            per_step.append(adv.outputs[("nipf", "rigid")][:, :, pf.out_fields.index("log_evidence")])
        docs.append(stepper.wall_motion())
        ll = np.concatenate(per_step, axis=1)
        total = np.zeros(cfg.trials)
        for s in range(ll.shape[1]):
            total = total + ll[:, s]
        assert np.array_equal(stepper.evidence[("nipf", "rigid")], total)
    assert docs[0] == docs[1] == docs[2]
    assert docs[0]["nipf/rigid"]["evidence_static"]  # the run did produce evidences
