"""The profile likelihood of each fitted parameter, and its likelihood-ratio interval.

Part of a fit's search (:class:`csfilter.fit.engine._Search` is a :class:`Profiling`): once the
final surface is known, each parameter's profile path is evaluated with every replicate seed and
each side of it fitted by its own quadratic (``FitOptions(profile=True)``).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np

from .transforms import Transform

__all__ = ["Profiling"]

# the profile's points, in standard errors each side of the estimate, and further out where the
# profile has not fallen by _LR_DROP within them
_PROFILE_T = (1.0, 2.0, 3.0, 4.0)
_PROFILE_FAR = (6.0, 9.0)
# χ²₁(0.95)/2: a likelihood-ratio 95 % interval holds the values within this many nats of the maximum
_LR_DROP = 1.920729410347062


class Profiling:
    """The profile step of a fit's search; the search gives the cells' runner, the parameters'
    names, transforms and bounds, and the list its warnings go to."""

    d: int
    names: tuple[str, ...]
    tf: Sequence[Transform]
    lo: np.ndarray
    hi: np.ndarray
    warnings: list[str]
    run_cells: Callable[[str, Sequence[Mapping[str, float]], Sequence[int]], np.ndarray]

    def natural(self, z: np.ndarray) -> dict[str, float]:
        raise NotImplementedError

    def _clip(self, z: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def profile(
        self, zhat: np.ndarray, cov_stat: np.ndarray, se_mc: np.ndarray, quantile: np.ndarray, seeds: Sequence[int]
    ) -> dict[str, dict[str, Any]]:
        """The profile likelihood of each parameter, evaluated: along the path on which the other
        parameters maximise the final surface given this one, z(t) = ẑ + t·Σ_{·j}/√Σ_jj (t in
        standard errors of parameter j, Σ = (−H)⁻¹), the log-likelihood at t = ±1, ±2, ±3, ±4
        with every replicate seed (and at ±6, ±9 on a side that has not yet fallen far enough).
        Each side is its own quadratic in t (:meth:`_profile_curve`), so the profile may be skewed,
        as a noise width's is; the interval is where it lies within χ²₁(0.95)/2 = 1.92 nats of its
        value at the estimate (the likelihood-ratio interval), each end then moved out by the
        estimate's Monte-Carlo error, √(half-width² + (q·SE_MC)²).

        The path is the surface's conditional maximiser, not a re-maximisation at every point, so
        its values are at most the true profile's (the error is second order in the surface's)."""
        d = self.d
        se = np.sqrt(np.clip(np.diag(cov_stat), 1e-300, None))
        dirs = [cov_stat[:, j] / se[j] for j in range(d)]
        tvals: list[list[float]] = [[0.0] for _ in range(d)]
        yvals: list[list[np.ndarray]] = [[] for _ in range(d)]
        pts: list[np.ndarray] = []

        def run(want: list[tuple[int, float]], stage: str) -> None:
            zs = [self._clip(zhat + t * dirs[j]) for j, t in want]
            y = self.run_cells(stage, [self.natural(z) for z in zs] * len(seeds), [r for r in seeds for _ in zs])
            y = y.reshape(len(seeds), len(zs))
            for k, ((j, _t), z) in enumerate(zip(want, zs, strict=True)):
                tvals[j].append(float((z[j] - zhat[j]) / se[j]))  # the bound may have clipped it
                yvals[j].append(y[:, k])
                pts.append(z)

        centre = self.run_cells("profile", [self.natural(zhat)] * len(seeds), list(seeds))
        for j in range(d):
            yvals[j].append(np.asarray(centre, np.float64))
        run([(j, sign * t) for j in range(d) for t in _PROFILE_T for sign in (1.0, -1.0)], "profile")
        curves = [self._profile_curve(tvals[j], yvals[j]) for j in range(d)]
        far = [
            (j, sign * t)
            for j in range(d)
            for sign in (1.0, -1.0)
            if curves[j][1][1 if sign > 0 else 0]
            for t in _PROFILE_FAR
        ]
        far = [(j, t) for j, t in far if self._inside(zhat, dirs[j], t, j)]
        if far:
            run(far, "profile (far)")
            curves = [self._profile_curve(tvals[j], yvals[j]) for j in range(d)]
        out: dict[str, dict[str, Any]] = {}
        for j, (n, tf) in enumerate(zip(self.names, self.tf, strict=True)):
            (lo_t, hi_t), (open_lo, open_hi), t_arr, drop = curves[j]
            mc = quantile[j] * se_mc[j] / se[j] if math.isfinite(se_mc[j]) else 0.0
            lo_t = -math.sqrt(lo_t * lo_t + mc * mc) if lo_t < 0 else lo_t
            hi_t = math.sqrt(hi_t * hi_t + mc * mc) if hi_t > 0 else hi_t
            lo_z = max(float(self.lo[j]), float(zhat[j] + lo_t * se[j]))
            hi_z = min(float(self.hi[j]), float(zhat[j] + hi_t * se[j]))
            sides = [side for side, o in (("lower", open_lo), ("upper", open_hi)) if o]
            if sides:
                self.warnings.append(
                    f"{n}'s profile likelihood did not fall by {_LR_DROP:.2f} nats on its {' and '.join(sides)} "
                    "side within the range evaluated (or the bounds): its profile interval is open there"
                )
            order = np.argsort(t_arr)
            out[n] = {
                "interval95": [tf.inverse(lo_z), tf.inverse(hi_z)],
                "t": [float(t_arr[i]) for i in order],
                "drop": [float(drop[i]) for i in order],
                "values": [tf.inverse(float(zhat[j] + t_arr[i] * se[j])) for i in order],
                "open": sides,
            }
        return out

    def _inside(self, zhat: np.ndarray, direction: np.ndarray, t: float, j: int) -> bool:
        """Whether z(t) on parameter j's path is still inside its bounds (else it adds nothing)."""
        z = zhat[j] + t * direction[j]
        return bool(self.lo[j] < z < self.hi[j])

    @staticmethod
    def _profile_curve(
        t: Sequence[float], y: Sequence[np.ndarray]
    ) -> tuple[tuple[float, float], tuple[bool, bool], np.ndarray, np.ndarray]:
        """The likelihood-ratio interval of one parameter's profile, in t: ``y`` holds, per point,
        every seed's value, the first point being the estimate (t = 0). With common random numbers
        a seed's values differ by its offset, so the profile is each seed's fall below its own
        value at the estimate, averaged over the seeds; each side is a quadratic through the
        origin, b·t + c·t², fitted by least squares to that side's falls (weighted like the
        surfaces' points); an end is where its side's curve first reaches χ²₁(0.95)/2 walking out
        from the estimate. The reference is the estimate, not the largest value along the path:
        the largest of noisy values sits above the profile's maximum, and would narrow every
        interval. Returns ((lo, hi), (lower open, upper open), the points' t, their mean fall)."""
        t_arr = np.asarray(t, np.float64)
        ys = np.column_stack(y)  # (seeds, points)
        drop = np.mean(ys[:, :1] - ys, axis=0)
        ends: list[float] = []
        opens: list[bool] = []
        for sign in (-1.0, 1.0):
            side = np.sign(t_arr) == sign
            tt, dd = t_arr[side], drop[side]
            fin = np.isfinite(dd)
            w = np.where(fin, 1.0 / (1.0 + (np.maximum(np.where(fin, dd, 0.0), 0.0) / 10.0) ** 2), 0.0)
            x = np.column_stack([tt, tt * tt]) * np.sqrt(w)[:, None]
            coef, *_ = np.linalg.lstsq(x[fin], (np.where(fin, dd, 0.0) * np.sqrt(w))[fin], rcond=None)
            reach = float(np.max(np.abs(tt))) if tt.size else 0.0
            grid = np.linspace(0.0, sign * reach, 4001)
            f = coef[0] * grid + coef[1] * grid * grid
            over = np.nonzero(f >= _LR_DROP)[0]
            if over.size == 0:
                ends.append(sign * reach)
                opens.append(True)
                continue
            k = int(over[0])
            # between grid[k − 1] (below the level) and grid[k] (at or above it)
            ends.append(float(grid[k - 1] + (grid[k] - grid[k - 1]) * (_LR_DROP - f[k - 1]) / (f[k] - f[k - 1])))
            opens.append(False)
        return (ends[0], ends[1]), (opens[0], opens[1]), t_arr, drop
