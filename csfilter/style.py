"""Colours and line styles shared by every face (dashboard charts, 3-D scene, paper figures).

One colour per filter, the same everywhere, from the Okabe–Ito palette (told apart with every
common colour-vision deficiency); the contact model is the line style, and each filter also has
its own marker symbol, so no pair of traces is told apart by colour alone. A filter registered
without an entry here (a plug-in's variant) gets a colour of Paul Tol's muted palette and a marker
of its own, chosen from its name (the same in every face and every run), and its declared label.
"""

from __future__ import annotations

import zlib
from collections.abc import Sequence

from .variants import VARIANTS

__all__ = ["COLORS", "DASH", "LABELS", "MARKERS", "rgb"]


class _Styles(dict[str, str]):
    """A style table whose unknown names get one of ``spare``, picked by a hash of the name."""

    def __init__(self, table: dict[str, str], spare: Sequence[str]):
        super().__init__(table)
        self.spare = tuple(spare)

    def __missing__(self, name: str) -> str:
        return self.spare[zlib.crc32(name.encode()) % len(self.spare)]


class _Labels(dict[str, str]):
    """Labels; a registered variant without one here shows its declared label."""

    def __missing__(self, name: str) -> str:
        variant = VARIANTS.get(name)
        return variant.label if variant is not None else name


_TOL_MUTED = ("#332288", "#117733", "#44aa99", "#882255", "#999933", "#aa4499", "#88ccee", "#661100")
COLORS: dict[str, str] = _Styles(
    {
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
    },
    _TOL_MUTED,
)
DASH: dict[str, str] = {"rigid": "solid", "compliant": "dash"}
# Plotly marker symbols, one per filter (the second cue beside colour).
MARKERS: dict[str, str] = _Styles(
    {
        "sir": "circle",
        "nipf": "square",
        "nspf": "diamond",
        "pjpf": "triangle-up",
        "fspf": "x",
        "kalman": "cross",
    },
    ("star", "hexagon", "pentagon", "triangle-down", "bowtie", "hourglass"),
)
LABELS: dict[str, str] = _Labels(
    {
        "sir": "SIR",
        "nipf": "NIPF",
        "nspf": "NSPF",
        "pjpf": "PJPF",
        "fspf": "FSPF",
        "kalman": "Kalman",
        "rigid": "rigid",
        "compliant": "compliant",
    }
)


def rgb(name: str) -> tuple[int, int, int]:
    """The colour of ``name`` as an (r, g, b) tuple of 0–255 ints (for viser)."""
    h = COLORS[name].lstrip("#")
    return int(h[0:2], 16), int(h[2:4], 16), int(h[4:6], 16)
