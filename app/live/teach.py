""" "How it works", explained: what one step in stages sends the page beyond the histograms (see
:meth:`app.live.store.LiveRun._stages`).

- :func:`spread_change`: how the cloud's width changed, read with a resolution, so that rounding
  noise reads "unchanged" (a spread of 1e-14 mm is every particle at one place, not a narrowing);
- :func:`zoom_edges`: the histogram's bins over where the weight is (weighted quantiles of every
  stage, plus the truth, the observation and a near wall), not over light tails;
- :func:`likelihood_curve`: the position likelihood p(o | x) the weight stage multiplies by, on a
  fine grid of the histogram's axis (a density, 1/mm: the page draws it on its own axis);
- :func:`resample_summary`: after resampling, how many particles survive (have a copy) and which
  were copied most.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from csfilter._types import F64

__all__ = [
    "RELATIVE",
    "RESOLUTION_MM",
    "likelihood_curve",
    "resample_summary",
    "spread_change",
    "spread_text",
    "zoom_edges",
]

# A spread below a nanometre is rounding noise of positions near 0.05 m (a float64 holds them to
# ~1e-14 mm): the particles are at one place. Changes within 2 % of the width read as unchanged.
RESOLUTION_MM = 1e-6
RELATIVE = 0.02
CURVE_POINTS = 161


def spread_change(before_mm: float, after_mm: float, resolution_mm: float = RESOLUTION_MM) -> str:
    """``"unchanged"``, ``"narrows"`` or ``"spreads"``: the change of the spread, counted only when
    it exceeds both ``resolution_mm`` and :data:`RELATIVE` of the larger width."""
    d = after_mm - before_mm
    if abs(d) <= max(resolution_mm, RELATIVE * max(abs(before_mm), abs(after_mm))):
        return "unchanged"
    return "narrows" if d < 0 else "spreads"


def spread_text(v_mm: float, resolution_mm: float = RESOLUTION_MM) -> str:
    """The spread as a caption shows it: two significant digits, or "below 1e-06 mm" (one point)."""
    if not math.isfinite(v_mm):
        return "unknown"
    if v_mm < resolution_mm:
        return f"below {resolution_mm:g} mm: every particle at one place"
    return f"{float(f'{v_mm:.2g}'):g} mm"


def _wquantile(x: F64, w: F64, qs: tuple[float, float]) -> tuple[float, float]:
    o = np.argsort(x)
    c = np.cumsum(w[o])
    c = c / c[-1]
    lo = float(x[o][min(int(np.searchsorted(c, qs[0])), len(x) - 1)])
    hi = float(x[o][min(int(np.searchsorted(c, qs[1])), len(x) - 1)])
    return lo, hi


def zoom_edges(
    clouds_mm: list[tuple[F64, F64]], marks_mm: list[float], wall_mm: float, bins: int, min_width: float = 0.2
) -> F64:
    """Bin edges over where the weight of every stage is (its weighted 0.5 %–99.5 % range), the
    marks (truth, observation) and the wall when it is within two widths of the cloud."""
    lo, hi = math.inf, -math.inf
    for x, w in clouds_mm:
        ws = w if w.sum() > 0 else np.ones_like(w)
        a, b = _wquantile(x, ws, (0.005, 0.995))
        lo, hi = min(lo, a), max(hi, b)
    for m in marks_mm:
        if math.isfinite(m):
            lo, hi = min(lo, m), max(hi, m)
    width = max(hi - lo, min_width)
    if math.isfinite(wall_mm) and wall_mm - hi < 2.0 * width and lo - wall_mm < 2.0 * width:
        lo, hi = min(lo, wall_mm), max(hi, wall_mm)
    if hi - lo < min_width:
        c = 0.5 * (lo + hi)
        lo, hi = c - 0.5 * min_width, c + 0.5 * min_width
    pad = 0.08 * (hi - lo)
    return np.linspace(lo - pad, hi + pad, bins + 1)


def likelihood_curve(edges_mm: F64, obs_mm: float | None, sigma_mm: float) -> dict[str, Any] | None:
    """The position likelihood p(o | x) = N(o; x, σ_o) over the histogram's axis: ``x_mm`` and
    ``y`` (a density, 1/mm). The weight stage multiplies each particle's weight by it (and, for
    FSPF and PJPF, by their own further factors), then normalises. None without an observation."""
    if obs_mm is None or not math.isfinite(obs_mm) or not sigma_mm > 0:
        return None
    x = np.linspace(float(edges_mm[0]), float(edges_mm[-1]), CURVE_POINTS)
    y = np.exp(-0.5 * ((x - obs_mm) / sigma_mm) ** 2) / (sigma_mm * math.sqrt(2 * math.pi))
    return {"x_mm": [round(float(v), 6) for v in x], "y": [round(float(v), 6) for v in y], "sigma_mm": sigma_mm}


def resample_summary(before_x: F64, after_x: F64, top: int = 5) -> dict[str, Any]:
    """Who survived resampling: each particle after it is a copy of one before (the same position
    to the bit); ``survivors`` have at least one copy, ``copied`` the most-copied (position, copies)."""
    vals, counts = np.unique(after_x, return_counts=True)
    known = np.isin(vals, before_x)
    o = np.argsort(-counts, kind="stable")[:top]
    return {
        "survivors": int(vals.size),
        "dropped": int(np.unique(before_x).size - vals.size),
        "copies_max": int(counts.max()) if counts.size else 0,
        "copied": [{"x_mm": float(vals[i]) * 1e3, "copies": int(counts[i])} for i in o if counts[i] > 1],
        "copies_of_before": bool(known.all()),  # every particle after is one before (no move after resampling)
    }
