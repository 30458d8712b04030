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


# .ci/run sets this for its first pass (the README's test command): the tests marked ``timed`` then
# run once, in its second pass under the CPU hog (load ≈ 6), not twice.
TIMED_LATER = "CSFILTER_TIMED_LATER"


def _timed_later(config: pytest.Config) -> bool:
    return os.environ.get(TIMED_LATER) == "1" and not config.option.markexpr


def pytest_report_header(config: pytest.Config) -> str | None:
    if _timed_later(config):
        return f"{TIMED_LATER}=1: the tests marked timed are left to .ci/run's pass under the CPU hog"
    return None


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """With CSFILTER_TIMED_LATER=1 and no ``-m``: deselect the ``timed`` tests (the header says so)."""
    if not _timed_later(config):
        return
    later = [item for item in items if item.get_closest_marker("timed") is not None]
    if later:
        config.hook.pytest_deselected(items=later)
        items[:] = [item for item in items if item not in later]
