"""The filter's random generators as a numba typed list (what :class:`.layout.Streams` holds).

The lists share their generators' state with the Python objects, so a stream advanced inside a
kernel is the same stream seen from Python. Built by cached kernels: numba compiles its own
typed-list helpers afresh in every process (about 0.5 s of CPU at each start).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from numba.typed import List

from ..kernel_cache import kernel
from .layout import OPTS


@kernel(**OPTS)
def _generators_new(first):  # type: ignore[no-untyped-def]
    lst = List()
    lst.append(first)
    return lst


@kernel(**OPTS)
def _generators_append(lst, g):  # type: ignore[no-untyped-def]
    lst.append(g)


@kernel(**OPTS)
def _generators_empty(template):  # type: ignore[no-untyped-def]
    lst = List()
    lst.append(template)  # types the list
    lst.pop()
    return lst


_TEMPLATE = np.random.default_rng(0)  # only its type is used: an empty list needs an element type


def generator_list(generators: Sequence[np.random.Generator]) -> Any:
    """The generators as a numba typed list (what the kernels take), sharing their state with the
    Python objects; may be empty."""
    if not generators:
        return _generators_empty(_TEMPLATE)
    lst = _generators_new(generators[0])
    for g in generators[1:]:
        _generators_append(lst, g)
    return lst
