"""The map's metrics, with the wall estimated: the wall's (and K's, C's) posterior against the truth.

The truth is the simulated world's wall, and its K and C when the world is compliant
(:func:`map_truth`); a metric that needs a truth the scenario lacks is NaN. "At the end" is the
last row (the shared :attr:`~csfilter.metrics.accumulate.RunState.map_last`); "from the onset on"
counts the rows at or after the first true onset. Every map row (the wall, K, C, the F/T bias) has
the same three metrics at the end, its error and its 50 % / 90 % coverage, made by one function
(:func:`_row`).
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


def _row(
    param: str,
    what: str,
    symbol: str,
    unit: str,
    need: str,
    error_column: Column | None = None,
    cover90_column: Column | None = None,
) -> tuple[type[Metric], type[Metric], type[Metric]]:
    """The three end-of-run metrics of one map row, made alike for every row (the wall, K, C and
    the F/T bias): ``{param}_error``, |posterior mean − truth|, and ``{param}_cover50`` /
    ``{param}_cover90``, 1 where the truth lies in the central 50 % / 90 % interval.

    ``what`` names the row in the error's label, ``symbol`` its truth (``true {symbol}``), ``unit``
    the error's unit, ``need`` what the truth needs (:data:`~csfilter.metrics.declare.NEEDS`). The
    classes come back unregistered: the caller registers each with :func:`metric` where it stands
    in the listing order."""
    camel = "".join(w.capitalize() for w in param.split("_"))
    truth = f"true {symbol}"

    def make(base: type[Metric], kind: str, unit: str, label: str, doc: str, **attrs: object) -> type[Metric]:
        name = camel + kind.capitalize()
        body = {"__doc__": doc, "__module__": __name__, "__qualname__": name, "name": f"{param}_{kind}"}
        return type(
            name, (base,), {**body, "unit": unit, "label": label, "needs": ("map", need), "param": param, **attrs}
        )

    error = make(
        _Error,
        "error",
        unit,
        f"{what} estimate error at the end",
        f"|posterior mean − {truth}| at the last row (NaN without a {truth}).",
        column=error_column,
    )
    covers = [
        make(
            _Cover,
            f"cover{p}",
            "",
            f"{truth} in the {p} % interval at the end (fraction of trials)",
            f"1 if the {truth} lies in its central {p} % interval ({lo} … {hi}) at the last row, else 0: "
            "the mean over trials is the coverage.",
            lo=lo,
            hi=hi,
            column=column,
        )
        for p, lo, hi, column in (("50", "q25", "q75", None), ("90", "q05", "q95", cover90_column))
    ]
    return error, covers[0], covers[1]


_WALL = _row(
    "wall",
    "wall",
    "wall",
    "m",
    "true wall",
    error_column=Column("map", "wall error", 1e3, "mm"),
    cover90_column=Column("map", "90 % holds truth", 100.0, "% trials"),
)
WallError = metric(_WALL[0])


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


WallCover50 = metric(_WALL[1])
WallCover90 = metric(_WALL[2])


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


StiffnessError, StiffnessCover50, StiffnessCover90 = map(
    metric, _row("stiffness", "stiffness", "K", "N/m", "stiffness")
)
DampingError, DampingCover50, DampingCover90 = map(metric, _row("damping", "damping", "C", "N·s/m", "damping"))
FtBiasError, FtBiasCover50, FtBiasCover90 = map(metric, _row("ft_bias", "F/T bias", "F/T bias", "N", "ft_bias"))
