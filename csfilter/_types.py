"""Type aliases shared by the engine and the app, declared once, and :class:`Names`, the live view of
a registry's names that the variant and resampling registries hand to the parameter schema."""

from __future__ import annotations

from collections.abc import Iterator, Mapping, Sequence
from typing import overload

import numpy as np
from numpy.typing import NDArray

__all__ = ["F64", "Names"]

F64 = NDArray[np.float64]
"""A float64 array: every state, weight and trace of the engine."""


class Names(Sequence[str]):
    """The names of a registry as it is now (a read-only, live view: it grows when a name is
    registered), usable wherever a tuple of allowed names is."""

    def __init__(self, registry: Mapping[str, object]):
        self._registry = registry

    @overload
    def __getitem__(self, i: int) -> str: ...
    @overload
    def __getitem__(self, i: slice) -> Sequence[str]: ...
    def __getitem__(self, i: int | slice) -> str | Sequence[str]:
        return tuple(self._registry)[i]

    def __len__(self) -> int:
        return len(self._registry)

    def __iter__(self) -> Iterator[str]:
        return iter(tuple(self._registry))

    def __contains__(self, name: object) -> bool:
        return name in self._registry

    def __repr__(self) -> str:
        return repr(tuple(self._registry))
