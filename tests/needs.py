"""Skip a test whose outside tool is missing — or fail it when CSFILTER_STRICT=1 (CI sets it), so
a missing install step can never pass as a green run."""

from __future__ import annotations

import os
from typing import NoReturn

import pytest


def missing(reason: str) -> NoReturn:
    if os.environ.get("CSFILTER_STRICT") == "1":
        pytest.fail(f"{reason} (required: CSFILTER_STRICT=1)")
    pytest.skip(reason)
