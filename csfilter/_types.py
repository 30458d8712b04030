"""Type aliases shared by the engine and the app, declared once."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

__all__ = ["F64"]

F64 = NDArray[np.float64]
"""A float64 array: every state, weight and trace of the engine."""
