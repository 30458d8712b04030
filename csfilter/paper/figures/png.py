"""PNG renderings of the figures: kaleido driving a local Chromium, never a downloaded one."""

from __future__ import annotations

import os
import shutil
from collections.abc import Sequence
from pathlib import Path

import plotly.graph_objects as go

__all__ = ["find_browser", "write_pngs"]


def find_browser() -> str | None:
    """A Chromium-family browser for kaleido: ``$BROWSER_PATH`` or one found on ``PATH``."""
    env = os.environ.get("BROWSER_PATH")
    if env and Path(env).exists():
        return env
    for name in ("chromium", "chromium-browser", "google-chrome", "google-chrome-stable", "chrome"):
        found = shutil.which(name)
        if found:
            return found
    return None


def write_pngs(figs: Sequence[go.Figure], paths: Sequence[Path]) -> str | None:
    """Render PNGs with kaleido in one browser session. Returns None or why it could not.

    kaleido ≥ 1 drives an installed Chromium (found by :func:`find_browser` and passed as
    ``BROWSER_PATH``); it never downloads one here.
    """
    import importlib.util

    import plotly.io as pio

    if importlib.util.find_spec("kaleido") is None:
        return "kaleido is not installed (pip install 'kaleido>=1'); PNGs skipped"
    browser = find_browser()
    if browser is None:
        return "no Chromium/Chrome found for kaleido (set BROWSER_PATH); PNGs skipped"
    old = os.environ.get("BROWSER_PATH")
    os.environ["BROWSER_PATH"] = browser
    try:
        pio.write_images(list(figs), [str(p) for p in paths], format="png", scale=1)
    except Exception as e:  # kaleido/browser failures are reported, not fatal
        return f"PNG rendering failed ({type(e).__name__}: {e}); PNGs skipped"
    finally:
        if old is None:
            os.environ.pop("BROWSER_PATH", None)
        else:
            os.environ["BROWSER_PATH"] = old
    return None
