"""Colours and line styles shared by every face (dashboard charts, 3-D scene, paper figures).

One colour per filter, the same everywhere, from the Okabe–Ito palette (told apart with every
common colour-vision deficiency); the contact model is the line style, and each filter also has
its own marker symbol, so no pair of traces is told apart by colour alone.
"""

from __future__ import annotations

__all__ = ["COLORS", "DASH", "LABELS", "MARKERS", "rgb"]

COLORS: dict[str, str] = {
    "sir": "#d55e00",  # vermillion
    "nipf": "#0072b2",  # blue
    "nspf": "#e69f00",  # orange
    "pjpf": "#cc79a7",  # reddish purple
    "fspf": "#009e73",  # bluish green
    "kalman": "#6e6e6e",  # grey
    "truth": "#111111",
    "obs": "#8a8a8a",
    "onset": "#56b4e9",  # sky blue: the true contact onset marker
    "wall": "#8c564b",
}
DASH: dict[str, str] = {"rigid": "solid", "compliant": "dash"}
# Plotly marker symbols, one per filter (the second cue beside colour).
MARKERS: dict[str, str] = {
    "sir": "circle",
    "nipf": "square",
    "nspf": "diamond",
    "pjpf": "triangle-up",
    "fspf": "x",
    "kalman": "cross",
}
LABELS: dict[str, str] = {
    "sir": "SIR",
    "nipf": "NIPF",
    "nspf": "NSPF",
    "pjpf": "PJPF",
    "fspf": "FSPF",
    "kalman": "Kalman",
    "rigid": "rigid",
    "compliant": "compliant",
}


def rgb(name: str) -> tuple[int, int, int]:
    """The colour of ``name`` as an (r, g, b) tuple of 0–255 ints (for viser)."""
    h = COLORS[name].lstrip("#")
    return int(h[0:2], 16), int(h[2:4], 16), int(h[4:6], 16)
