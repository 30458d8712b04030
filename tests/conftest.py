"""Session set-up shared by every test module."""

from __future__ import annotations

import pytest


def pytest_sessionstart(session: pytest.Session) -> None:
    """Compile (or load from numba's cache) every kernel once, in this process, before any test
    starts a server whose worker processes would otherwise all compile them at the same time."""
    import csfilter

    cfg = csfilter.RunConfig.from_dict({"trials": 2, "params": {"steps": 3, "particles": 8}})
    csfilter.run(cfg)
