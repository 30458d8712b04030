"""Truth from an independent physics engine: MuJoCo worlds the filters' model did not write.

Beside the closed-form block of :mod:`csfilter.scenario` (whose truth is the filters' own
model), ``params.world`` selects a world simulated by MuJoCo: a palm on a wrist F/T sensor
carried against a wall by a servoed arm (``mujoco-arm``), a foot on a sprung leg landing on a
ground that settles (``mujoco-foot``), a palm pushed along a table into a wall (``mujoco-table``).
Each trial draws its own physics (start gap, speeds, push-off time, settle rate) from its own
random stream, so a detector tuned on some trials meets new physics on others.

- :mod:`.models`: the MJCF of each world, a trial's draws, the wall a MuJoCo contact amounts to;
- :mod:`.simulate`: stepping MuJoCo between the rows, each row's truth, :class:`MujocoScenario`;
- :mod:`.cache`: the truth cached by its config hash, in memory and on disk.

Only :mod:`.simulate` (and the cache's key) imports ``mujoco``; importing this package does not,
so the engine stays light until a MuJoCo world runs. :func:`csfilter.scenario.make_scenario`
picks the engine from the parameters.
"""

from __future__ import annotations

from .models import equivalent_wall, map_truth, trial_physics

__all__ = ["equivalent_wall", "map_truth", "trial_physics"]
