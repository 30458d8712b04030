"""The fixtures every browser test shares (tests/browser only): headless Chromium (``browser``),
the real app on 127.0.0.1 (``live_server``, one per test module), its pages (``new_page``), from
:mod:`conftest_web`, and ``dashboard``, which opens a page on the dashboard once its first run is
there. The helpers that drive and read a page are in :mod:`browser_util`."""

from __future__ import annotations

import functools
from typing import Any

import pytest
from conftest_web import Server, browser, live_server, new_page, open_dashboard  # noqa: F401  (fixtures)


@pytest.fixture
def dashboard(new_page: Any, live_server: Server) -> Any:
    """``dashboard(width=…, height=…, path=…, scene=…)``: :func:`conftest_web.open_dashboard` on the
    module's server; it waits for the 3-D scene to connect unless ``scene=False``."""
    return functools.partial(open_dashboard, new_page, live_server)
