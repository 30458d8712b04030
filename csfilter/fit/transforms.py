"""The scales a fitted parameter is searched, fitted and reported on.

A positive scale (a noise width, a mass, a stiffness) is fitted on its logarithm: the likelihood
is much closer to a quadratic in log σ than in σ (a width can neither cross zero nor be
symmetric about its estimate), and a Wald interval on the log scale maps back to a positive,
asymmetric interval. A location (an offset, a position) is fitted as it is.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

__all__ = ["TRANSFORMS", "Transform"]


@dataclass(frozen=True)
class Transform:
    """A monotone map from a parameter's value (natural units) to the fitted coordinate z."""

    name: Literal["log", "identity"]

    def forward(self, value: float) -> float:
        """z of ``value``; a log transform needs value > 0."""
        if self.name == "log":
            if not value > 0:
                raise ValueError(f"a log-scaled parameter must be > 0, got {value!r}")
            return math.log(value)
        return float(value)

    def inverse(self, z: float) -> float:
        """The value of coordinate ``z``."""
        return math.exp(z) if self.name == "log" else float(z)

    def derivative(self, z: float) -> float:
        """d value / d z at ``z`` (for a standard error in natural units by the delta method)."""
        return math.exp(z) if self.name == "log" else 1.0


TRANSFORMS: dict[str, Transform] = {t: Transform(t) for t in ("log", "identity")}
