"""Session set-up shared by every test module."""

from __future__ import annotations

import os
import tempfile

import pytest


def pytest_sessionstart(session: pytest.Session) -> None:
    """Make the compiled kernels ready once, before any test starts servers, workers or CLI runs.

    The tests never use this machine's per-user kernel cache: unless CSFILTER_CACHE_DIR or
    NUMBA_CACHE_DIR is set, they use one under pytest's cache folder (kept between runs), and
    every process the tests start inherits it."""
    if not (os.environ.get("CSFILTER_CACHE_DIR") or os.environ.get("NUMBA_CACHE_DIR")):
        cache = getattr(session.config, "cache", None)
        folder = cache.mkdir("csfilter-kernels") if cache is not None else tempfile.mkdtemp(prefix="csfilter-kernels-")
        os.environ["CSFILTER_CACHE_DIR"] = str(folder)
    from csfilter.kernel_cache import ProgressLine, ensure_compiled, status

    line = ProgressLine()
    ensure_compiled(line)
    line.finish()
    assert status()["state"] == "ready", status()
