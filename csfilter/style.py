"""Colours and line styles shared by every face (dashboard charts, 3-D scene, paper figures).

One colour per filter, the same everywhere; the contact model is the line style.
"""

from __future__ import annotations

__all__ = ["COLORS", "DASH", "LABELS", "rgb"]

COLORS: dict[str, str] = {
    "sir": "#d62728",  # red
    "nipf": "#1f77b4",  # blue
    "nspf": "#ff7f0e",  # orange
    "pjpf": "#9467bd",  # purple
    "fspf": "#2ca02c",  # green
    "kalman": "#7f7f7f",  # grey
    "truth": "#111111",
    "obs": "#9e9e9e",
    "onset": "#e377c2",  # the true contact onset marker
    "wall": "#8c564b",
}
DASH: dict[str, str] = {"rigid": "solid", "compliant": "dash"}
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
