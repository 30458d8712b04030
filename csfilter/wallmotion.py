"""The motions of an estimated wall that ``wall_motion`` auto compares by their model evidence.

A wall may be static, follow a random walk of a stated size (``wall_walk_std``), or jump at each
new contact phase (``per_phase``: :func:`csfilter._kernels.wallmap._map_phase`). With ``auto`` the
run's filter is the static one, and a twin of it runs each other candidate on the same random
numbers (:func:`csfilter.runner._twins`): the random walk at every size of a factor-of-3 ladder
centred on ``wall_walk_std`` (``wall_walk_sizes`` of them), and the per-phase jump. The result keeps,
per trial, the candidate with the highest log evidence (the filters' marginal likelihood of the
data), and reports every candidate's evidence and the chosen size. Each candidate is one more
filter per pair: :meth:`csfilter.runconfig.RunConfig.work` counts them (:func:`twin_count`).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

# the ratio of neighbouring sizes of the random walk's ladder
LADDER_RATIO = 3.0


@dataclass(frozen=True)
class Motion:
    """One candidate motion: ``motion`` (static, random_walk or per_phase) and, for the random
    walk, its size (m/√s)."""

    motion: str
    walk_std: float | None = None

    def describe(self) -> dict[str, Any]:
        """The candidate as the result reports it."""
        return {"motion": self.motion, **({} if self.walk_std is None else {"walk_std": self.walk_std})}


def walk_sizes(p: Any) -> list[float]:
    """The random walk's sizes ``auto`` compares (m/√s): ``wall_walk_sizes`` of them, each
    LADDER_RATIO times the one before, centred on ``wall_walk_std`` (the lower one first for an
    even count)."""
    n = int(p.wall_walk_sizes)
    std = float(p.wall_walk_std)
    return [std * LADDER_RATIO**k if k >= 0 else std / LADDER_RATIO**-k for k in range(-(n // 2), n - n // 2)]


def candidates(p: Any) -> list[Motion]:
    """``wall_motion`` auto's candidates, the static map first (the run's own filter), then the
    random walk at each size of :func:`walk_sizes`, then the per-phase jump; for another
    ``wall_motion``, that motion alone."""
    if p.wall_motion != "auto":
        return [Motion(p.wall_motion, p.wall_walk_std if p.wall_motion == "random_walk" else None)]
    return [Motion("static"), *(Motion("random_walk", s) for s in walk_sizes(p)), Motion("per_phase")]


def params_for(p: Any, m: Motion) -> Any:
    """The parameters of the filter that runs candidate ``m``."""
    if m.walk_std is None:
        return dataclasses.replace(p, wall_motion=m.motion)
    return dataclasses.replace(p, wall_motion=m.motion, wall_walk_std=m.walk_std)


def twin_count(p: Any, estimates_wall: bool) -> int:
    """The filters each pair runs beside its own for the wall's motion: auto's candidates but the
    static one (none unless the wall is estimated and ``wall_motion`` is auto)."""
    return len(candidates(p)) - 1 if estimates_wall and p.wall_motion == "auto" else 0
