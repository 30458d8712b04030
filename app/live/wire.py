"""The messages of the page's websocket: the binary steps frame, pair descriptions, the wall posterior."""

from __future__ import annotations

import json
from collections.abc import Awaitable, Callable, Mapping
from typing import Any

import numpy as np

from csfilter._types import F64
from csfilter.filters import VARIANTS
from csfilter.style import BASELINE_DASH, COLORS, DASH, LABELS, MARKERS

from .. import scene as scene_mod

Pair = tuple[str, str]
# Bins of the weighted histogram of the particles' walls drawn in the scene (a stack of thin walls).
WALL_BINS = scene_mod.MAP_BINS
Sender = Callable[[str | bytes], Awaitable[None]]  # text: a JSON message; bytes: a binary steps frame


# Keys of a steps message: the truth, sensor and Kalman traces, the per-pair traces, the band.
COMMON_KEYS = ("time", "true_x", "true_v", "true_u", "lam", "reading", "obs", "contact", "kalman_x", "kalman_v")
PER_PAIR = ("conf", "x", "std", "ess", "v", "u")
MAP_KEYS = ("w_mean", "w_q05", "w_q95")
# Per baseline detector (csfilter.baselines): its confidence (0 or 1 for a binary detector), trial 0.
BASELINE_KEYS = ("bconf",)
BAND_KEYS = ("conf_lo", "conf_hi", "x_lo", "x_hi")


def _floats(a: F64, nd: int) -> list[float | None]:
    """JSON-safe list (NaN → null), rounded to ``nd`` decimals."""
    return [None if v != v else v for v in np.round(np.asarray(a, np.float64), nd).tolist()]


def _rounded(a: F64, nd: int) -> F64:
    """``a`` rounded to ``nd`` decimals as float64 (NaN stays NaN): what the page is sent."""
    return np.asarray(np.round(np.asarray(a, np.float64), nd), np.float64)


# ---------------------------------------------------------------------- the steps wire format
# A "steps" message carries thousands of numbers per change. It goes as one binary websocket
# frame, not JSON: a little-endian uint32 n, n bytes of a JSON header (padded with spaces so
# that the arrays start at a multiple of 8 bytes), then float64 little-endian arrays of
# header["count"] values each, in the order header["arrays"] lists them as [key, pair] (pair ""
# for the truth, sensor and Kalman traces). NaN stands for "no value" (JSON's null). The page
# reads the arrays in place (Float64Array views over the frame); encoding costs a memcpy, not a
# float-to-text conversion per number.
Arrays = list[tuple[str, str, F64]]


def encode_steps(head: Mapping[str, Any], arrays: Arrays) -> bytes:
    """One binary ``steps`` frame (see above) from its header fields and ``(key, pair, values)``."""
    count = int(head["count"])
    header = {**head, "arrays": [[k, pr] for k, pr, _ in arrays]}
    text = json.dumps(header, separators=(",", ":"), allow_nan=False).encode()
    text += b" " * (-(4 + len(text)) % 8)
    body = np.empty((len(arrays), count), "<f8")
    for i, (_k, _pr, a) in enumerate(arrays):
        body[i] = a
    return len(text).to_bytes(4, "little") + text + body.tobytes()


def decode_message(data: str | bytes) -> dict[str, Any]:
    """A message of the page's websocket as a dict: JSON as it is; a binary ``steps`` frame with its
    arrays as lists (NaN → None) placed as the JSON form had them — the truth, sensor and Kalman
    traces at the top, per pair under their key (``conf``, ``x``, …) and the 10–90 % band under
    ``band`` (for Python clients and tests)."""
    if isinstance(data, str):
        out: dict[str, Any] = json.loads(data)
        return out
    n = int.from_bytes(data[:4], "little")
    head: dict[str, Any] = json.loads(data[4 : 4 + n])
    count = int(head["count"])
    body = (
        np.frombuffer(data, "<f8", offset=4 + n).reshape(len(head["arrays"]), count)
        if count
        else np.zeros((len(head["arrays"]), 0))
    )
    msg = {k: v for k, v in head.items() if k != "arrays"}
    for key in (*PER_PAIR, *BASELINE_KEYS):
        msg.setdefault(key, {})
    for (key, pr), row in zip(head.pop("arrays"), body, strict=True):
        values = [None if v != v else v for v in row.tolist()]
        if not pr:
            msg[key] = values
        elif key in BAND_KEYS:
            msg.setdefault("band", {}).setdefault(pr, {})[key] = values
        else:
            msg.setdefault(key, {})[pr] = values
    return msg


def pair_info(pair: Pair) -> dict[str, Any]:
    f, m = pair
    return {
        "name": f"{f}/{m}",
        "filter": f,
        "model": m,
        "label": f"{LABELS[f]} {m}",
        "color": COLORS[f],
        "dash": DASH[m],
        "marker": MARKERS[f],
        "description": VARIANTS[f].description,
    }


def baseline_info(name: str, info: Mapping[str, Any]) -> dict[str, Any]:
    """A baseline detector's lane as the page draws it, from the run's ``baselines`` section
    (:meth:`csfilter.baselines.bank.Bank.info`): its short label, its title (the detector's own
    label) and description, whether it is binary
    (its confidence is 0 or 1: drawn as a step), its colour and line style."""
    d = info["detectors"][name]
    return {
        "name": name,
        "label": LABELS[name] if name in LABELS else d["label"],  # short, for legends
        "title": d["label"],
        "description": d["description"],
        "binary": bool(d["binary"]),
        "color": COLORS[name],
        "dash": BASELINE_DASH[name],
        "roc": d["roc"],
    }


# What the page draws of a lane's scores (csfilter.scores.Scorer.result): the ROC's recall and
# false-alarm rate over its grid, the operating point, the reliability diagram and the Brier score.
_ROC_KEYS = ("thresholds", "recall", "false_rate")
_POINT_KEYS = ("budget", "threshold", "index", "recall", "false_rate", "touch_delay", "lift_delay")


def page_scores(scores: Mapping[str, Mapping[str, Any]]) -> dict[str, dict[str, Any]]:
    """The run's scores so far, lane → the part the page's ROC and reliability charts draw (the
    values as the result holds them: the same floats)."""
    out: dict[str, dict[str, Any]] = {}
    for name, s in scores.items():
        point = s["at_false_rate"]
        out[name] = {
            "threshold": s["threshold"],
            "events": s["events"],
            "roc": {k: s["roc"][k] for k in _ROC_KEYS},
            "at_false_rate": None if point is None else {k: point[k] for k in _POINT_KEYS},
            "reliability": s["reliability"],
            "brier": s["brier"],
        }
    return out


def _same(a: F64, b: F64) -> bool:
    return a.shape == b.shape and bool(np.array_equal(a, b, equal_nan=True))


def wall_posterior(walls: F64, weights: F64, quantiles: Mapping[str, float] | None = None) -> dict[str, Any]:
    """The wall posterior of one filter's cloud as the scene draws it: a weighted histogram of the
    particles' walls ``walls`` (N,) m with ``weights`` (N,) over WALL_BINS bins between the
    smallest and largest wall (``edges`` m, ``share`` of the weight per bin), the weighted
    ``mean`` and the 5 % and 95 % quantiles ``q05``, ``q95`` (given: the engine's, else computed
    here, as the smallest wall whose cumulative weight reaches the level)."""
    w = np.clip(np.nan_to_num(np.asarray(weights, np.float64)), 0.0, None)
    x = np.asarray(walls, np.float64)
    total = float(w.sum())
    w = w / total if total > 0 else np.full(len(x), 1.0 / max(len(x), 1))
    lo, hi = float(x.min()), float(x.max())
    edges = np.linspace(lo, hi, WALL_BINS + 1) if hi > lo else np.array([lo, hi])
    share = np.histogram(x, edges, weights=w)[0] if hi > lo else np.array([1.0])
    if quantiles is None:
        order = np.argsort(x)
        cdf = np.cumsum(w[order])
        qs = {
            f"q{round(q * 100):02d}": float(x[order][min(int(np.searchsorted(cdf, q)), len(x) - 1)])
            for q in (0.05, 0.95)
        }
    else:
        qs = {k: float(quantiles[k]) for k in ("q05", "q95")}
    return {"edges": edges, "share": share, "mean": float((w * x).sum()), **qs}
