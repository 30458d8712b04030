"""The map's metrics, with the wall estimated: the wall's (and K's, C's) posterior against the truth.

The truth is the simulated world's wall, and its K and C when the world is compliant
(:func:`map_truth`); a metric that needs a truth the scenario lacks is NaN. "At the end" is the
last row (the shared :attr:`~csfilter.metrics.accumulate.RunState.map_last`); "from the onset on"
counts the rows at or after the first true onset.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from .._types import F64
from ..params import Params
from .accumulate import Block, RunState, seq_add
from .declare import Column, Metric, metric

__all__ = [
    "DampingCover50",
    "DampingCover90",
    "DampingError",
    "FtBiasCover50",
    "FtBiasCover90",
    "FtBiasError",
    "StiffnessCover50",
    "StiffnessCover90",
    "StiffnessError",
    "WallConvergeTime",
    "WallCover50",
    "WallCover90",
    "WallCover90Post",
    "WallError",
    "WallEstimate",
    "WallRmse",
    "WallRmsePost",
    "WallStd",
    "WallWidth90",
    "map_truth",
]


def map_truth(params: Params, estimated: tuple[bool, ...], simulated: bool) -> dict[str, float | None]:
    """The true value of each estimated map parameter (None: unknown, e.g. a recorded log, or
    K and C of a rigid world, which have no true value). A MuJoCo world's is
    :func:`csfilter.worlds.map_truth`: the wall's surface (the foot's ground where it settles),
    and K, C only where its contact is a Voigt–Kelvin wall. The F/T bias (``estimated[3]``) is the
    simulated sensor's ``ft_bias`` (its start value, where it drifts)."""
    bias = {"ft_bias": float(params.ft_bias) if simulated else None} if len(estimated) > 3 and estimated[3] else {}
    if simulated and params.world != "closed-form":
        from ..worlds import map_truth as world_map_truth

        world = world_map_truth(params)
        keep = ("wall", *(n for n, e in (("stiffness", estimated[1]), ("damping", estimated[2])) if e))
        return {**{k: world[k] for k in keep}, **bias}
    compliant = simulated and params.truth_model == "compliant"
    out: dict[str, float | None] = {"wall": params.wall if simulated else None}
    if estimated[1]:
        out["stiffness"] = params.truth_stiffness if compliant else None
    if estimated[2]:
        out["damping"] = params.truth_damping if compliant else None
    return {**out, **bias}


class _Last(Metric):
    """A statistic of the wall's posterior at the last row (needs no truth)."""

    needs = ("map",)

    def last(self, stat: str) -> F64:
        return self.run.map_last[f"wall_{stat}"]


@metric
class WallEstimate(_Last):
    """The posterior mean of the wall at the last row (needs no truth)."""

    name, unit, label = "wall_estimate", "m", "posterior mean of the wall at the end"
    column = Column("map", "wall estimate", 1e3, "mm")

    def result(self) -> F64:
        return self.last("mean")


class _Error(Metric):
    """|posterior mean − truth| of the map parameter ``param`` at the last row."""

    param = "wall"

    def result(self) -> F64:
        truth = self.run.map_truth[self.param] if self.run.map_truth else None
        if truth is None:
            return self.run.nan()
        return np.abs(self.run.map_last[f"{self.param}_mean"] - truth)


class _Cover(Metric):
    """1 if the truth of ``param`` lies in the central interval ``lo`` … ``hi`` at the last row."""

    param, lo, hi = "wall", "q05", "q95"

    def result(self) -> F64:
        truth = self.run.map_truth[self.param] if self.run.map_truth else None
        if truth is None:
            return self.run.nan()
        last = self.run.map_last
        p = self.param
        return ((last[f"{p}_{self.lo}"] <= truth) & (truth <= last[f"{p}_{self.hi}"])).astype(np.float64)


@metric
class WallError(_Error):
    """|posterior mean − true wall| at the last row."""

    name, unit, label = "wall_error", "m", "wall estimate error at the end"
    needs = ("map", "true wall")
    column = Column("map", "wall error", 1e3, "mm")


@metric
class WallRmse(Metric):
    """RMS error of the wall's posterior mean over the whole run (the map error over time is the
    trace ``wall_mean`` − truth)."""

    name, unit, label = "wall_rmse", "m", "RMS wall estimate error, whole run"
    needs = ("map", "true wall")

    def __init__(self, run: RunState) -> None:
        super().__init__(run)
        self.sse = np.zeros(run.trials)
        self.n = 0

    def update(self, b: Block) -> None:
        err = b.out["wall_mean"] - self.run.true_wall
        self.sse = seq_add(self.sse, err * err)
        self.n += b.rows.size

    def result(self) -> F64:
        return np.sqrt(self.sse / self.n) if self.n else self.run.nan()


class _FromOnset(Metric):
    """A wall metric over the rows from the first true onset on (in blocks with a true contact flag)."""

    needs = ("map", "true wall")

    def __init__(self, run: RunState) -> None:
        super().__init__(run)
        self.n = 0

    def update(self, b: Block) -> None:
        if b.true_contact is None or self.run.onset is None:
            return
        truth = self.run.true_wall
        post = b.rows >= self.run.onset
        inside = (b.out["wall_q05"] <= truth) & (truth <= b.out["wall_q95"])
        self.fold(b, post, inside, truth)
        self.n += int(post.sum())

    def fold(self, b: Block, post: NDArray[np.bool_], inside: NDArray[np.bool_], truth: float) -> None:
        """Add this block's rows (``post``: from the onset on; ``inside``: the 90 % interval holds the truth)."""
        raise NotImplementedError

    def result(self) -> F64:
        return self.value() if self.n and self.run.onset is not None else self.run.nan()

    def value(self) -> F64:
        raise NotImplementedError


@metric
class WallRmsePost(_FromOnset):
    """RMS error of the wall's posterior mean over the rows from the onset on."""

    name, unit, label = "wall_rmse_post", "m", "RMS wall estimate error from the onset on"

    def __init__(self, run: RunState) -> None:
        super().__init__(run)
        self.sse = np.zeros(run.trials)

    def fold(self, b: Block, post: NDArray[np.bool_], inside: NDArray[np.bool_], truth: float) -> None:
        err = b.out["wall_mean"] - truth
        self.sse = seq_add(self.sse, np.where(post, err * err, 0.0))

    def value(self) -> F64:
        return np.sqrt(self.sse / self.n)


@metric
class WallStd(_Last):
    """The posterior standard deviation of the wall at the last row (needs no truth)."""

    name, unit, label = "wall_std", "m", "posterior std of the wall at the end"

    def result(self) -> F64:
        return self.last("std")


@metric
class WallWidth90(_Last):
    """Width of the wall's 90 % interval at the last row, q95 − q05 (needs no truth)."""

    name, unit, label = "wall_width90", "m", "width of the wall's 90 % interval at the end"
    column = Column("map", "90 % width", 1e3, "mm")

    def result(self) -> F64:
        return self.last("q95") - self.last("q05")


@metric
class WallCover50(_Cover):
    """1 if the true wall lies in the central 50 % interval (q25 … q75) at the last row, else 0:
    the mean over trials is the coverage."""

    name, unit, label = "wall_cover50", "", "true wall in the 50 % interval at the end (fraction of trials)"
    needs = ("map", "true wall")
    lo, hi = "q25", "q75"


@metric
class WallCover90(_Cover):
    """1 if the true wall lies in the central 90 % interval (q05 … q95) at the last row, else 0:
    the mean over trials is the coverage."""

    name, unit, label = "wall_cover90", "", "true wall in the 90 % interval at the end (fraction of trials)"
    needs = ("map", "true wall")
    column = Column("map", "90 % holds truth", 100.0, "% trials")


@metric
class WallCover90Post(_FromOnset):
    """Fraction of the rows from the onset on whose 90 % interval holds the true wall."""

    name, unit, label = (
        "wall_cover90_post",
        "",
        "fraction of rows from the onset on whose 90 % interval holds the true wall",
    )

    def __init__(self, run: RunState) -> None:
        super().__init__(run)
        self.count = np.zeros(run.trials)

    def fold(self, b: Block, post: NDArray[np.bool_], inside: NDArray[np.bool_], truth: float) -> None:
        self.count += np.sum(inside & post, axis=1)

    def value(self) -> F64:
        return self.count / self.n


@metric
class WallConvergeTime(_FromOnset):
    """Time from the onset to the first row at or after it whose 90 % interval is narrower than
    ``map_converge_width`` and holds the true wall (NaN if never)."""

    name, unit, label = (
        "wall_converge_time",
        "s",
        "time from the onset until the 90 % interval is narrow and holds the truth",
    )
    column = Column("map", "converged", 1e3, "ms")

    def __init__(self, run: RunState) -> None:
        super().__init__(run)
        self.row = np.full(run.trials, -1)

    def fold(self, b: Block, post: NDArray[np.bool_], inside: NDArray[np.bool_], truth: float) -> None:
        narrow = (b.out["wall_q95"] - b.out["wall_q05"]) < self.run.converge_width
        ok = inside & narrow & post
        first = np.where(ok.any(axis=1), b.rows[np.argmax(ok, axis=1)], -1)
        self.row = np.where(self.row < 0, first, self.row)

    def value(self) -> F64:
        assert self.run.onset is not None
        return np.where(self.row >= 0, (self.row - self.run.onset) * self.run.dt, np.nan)


@metric
class StiffnessError(_Error):
    """|posterior mean − true K| at the last row, where K is estimated (NaN without a true K)."""

    name, unit, label, param = "stiffness_error", "N/m", "stiffness estimate error at the end", "stiffness"
    needs = ("map", "stiffness")


@metric
class StiffnessCover50(_Cover):
    """1 if the true K lies in its central 50 % interval at the last row, else 0."""

    name, unit, label = "stiffness_cover50", "", "true K in the 50 % interval at the end (fraction of trials)"
    needs = ("map", "stiffness")
    param, lo, hi = "stiffness", "q25", "q75"


@metric
class StiffnessCover90(_Cover):
    """1 if the true K lies in its central 90 % interval at the last row, else 0."""

    name, unit, label = "stiffness_cover90", "", "true K in the 90 % interval at the end (fraction of trials)"
    needs = ("map", "stiffness")
    param = "stiffness"


@metric
class DampingError(_Error):
    """|posterior mean − true C| at the last row, where C is estimated (NaN without a true C)."""

    name, unit, label, param = "damping_error", "N·s/m", "damping estimate error at the end", "damping"
    needs = ("map", "damping")


@metric
class DampingCover50(_Cover):
    """1 if the true C lies in its central 50 % interval at the last row, else 0."""

    name, unit, label = "damping_cover50", "", "true C in the 50 % interval at the end (fraction of trials)"
    needs = ("map", "damping")
    param, lo, hi = "damping", "q25", "q75"


@metric
class DampingCover90(_Cover):
    """1 if the true C lies in its central 90 % interval at the last row, else 0."""

    name, unit, label = "damping_cover90", "", "true C in the 90 % interval at the end (fraction of trials)"
    needs = ("map", "damping")
    param = "damping"


@metric
class FtBiasError(_Error):
    """|posterior mean − true F/T bias| at the last row, where the bias is estimated."""

    name, unit, label, param = "ft_bias_error", "N", "F/T bias estimate error at the end", "ft_bias"
    needs = ("map", "ft_bias")


@metric
class FtBiasCover50(_Cover):
    """1 if the true F/T bias lies in its central 50 % interval at the last row, else 0."""

    name, unit, label = "ft_bias_cover50", "", "true F/T bias in the 50 % interval at the end (fraction of trials)"
    needs = ("map", "ft_bias")
    param, lo, hi = "ft_bias", "q25", "q75"


@metric
class FtBiasCover90(_Cover):
    """1 if the true F/T bias lies in its central 90 % interval at the last row, else 0."""

    name, unit, label = "ft_bias_cover90", "", "true F/T bias in the 90 % interval at the end (fraction of trials)"
    needs = ("map", "ft_bias")
    param = "ft_bias"
