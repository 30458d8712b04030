"""The server's cost estimate of a run counts every filter it holds at once."""

from __future__ import annotations

from app.jobs.cost import estimate
from csfilter.params import RunConfig


def test_the_particles_held_count_the_replicas_and_the_auto_twins() -> None:
    """A run with the wall estimated holds map_replicas filters per pair and, with wall_motion
    auto, a twin per other candidate motion (1 + wall_walk_sizes + 1 filters in all); its work and
    its particle states grow alike."""
    cfg = RunConfig.from_dict({"wall": "estimated", "trials": 2, "filters": ["nipf"], "models": ["rigid"]})
    one = estimate(cfg)
    assert one.particle_states == 2 * cfg.params.particles
    for params, filters in (
        ({"wall_motion": "auto"}, 5),
        ({"wall_motion": "auto", "wall_walk_sizes": 1}, 3),
        ({"wall_motion": "auto", "map_replicas": 2}, 6),
        ({"wall_motion": "per_phase"}, 1),
    ):
        e = estimate(cfg.replace(params=params))
        assert e.particle_states == filters * one.particle_states, params
        assert e.work == filters * one.work, params
