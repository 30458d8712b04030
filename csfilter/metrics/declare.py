"""How a metric is declared: one small class per metric, registered by name.

A metric is a subclass of :class:`Metric` with its ``name``, SI ``unit``, ``label``, what it
``needs`` of a run (:data:`NEEDS`), optionally how it shows in the run tables (``column``), and two
methods: ``update`` folds one block of rows in, ``result`` gives one value per trial. Its docstring
is its description (the dashboard's tooltip, the REST schema's text). ``@metric`` registers a
built-in one; a plug-in calls :func:`register` the same way. Every face reads the registry: the
accumulator computes every registered metric (:mod:`csfilter.metrics.accumulate`), and the run
JSON, the CLI's table, the REST schema and the dashboard's table list them from it.

The views :data:`METRICS` and :data:`MAP_METRICS` (name → (unit, label)) and :data:`KALMAN_METRICS`
are live: a metric registered later is in them.
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, ClassVar, TypeVar

from .._types import F64, Names

if TYPE_CHECKING:
    from .accumulate import Block, RunState

__all__ = [
    "KALMAN_METRICS",
    "MAP_METRICS",
    "METRICS",
    "NEEDS",
    "REGISTRY",
    "TABLES",
    "Column",
    "Metric",
    "map_metric_names",
    "metric",
    "register",
    "shown",
]

NEEDS: dict[str, str] = {
    "truth": "the simulated truth: the true position and velocity",
    "contact": "the true contact flag and the filter's contact confidence",
    "particles": "a particle filter's step diagnostics (resampling, ESS, lineages); the Kalman filter has none",
    "map": "the wall estimated: the metric exists only then",
    "true wall": "the true wall, with the map (a simulation's; a recorded log has none)",
    "stiffness": "the stiffness K estimated with the wall: the metric exists only then",
    "damping": "the damping C estimated with the wall: the metric exists only then",
    "ft_bias": "the F/T bias estimated with the wall: the metric exists only then",
}
"""What a metric may need of a run. A block that lacks a need is not given to the metric's
``update``; a metric that never saw a block with all its needs is NaN. ``map``, ``stiffness`` and
``damping`` also decide whether the metric exists in a run at all."""
PRESENCE = ("map", "stiffness", "damping", "ft_bias")
TABLES: dict[str, str] = {
    "run": "the run's table: one row per filter (the CLI's summary, the dashboard's contact view)",
    "map": "the map's table, with the wall estimated (the CLI's second table, the dashboard's map view)",
}


@dataclass(frozen=True)
class Column:
    """How a metric shows in a run table: which one (:data:`TABLES`), its heading, and the scale and
    unit of the shown number (the mean over trials × ``scale``, e.g. 1e3 and "ms" for seconds).

    A table shows a metric where the run has what it needs; ``instead_of`` names a metric this one
    stands in for, shown only where that one is not (the distance to the observations where no
    truth gives the error)."""

    table: str
    heading: str
    scale: float = 1.0
    unit: str = ""
    instead_of: str | None = None

    def __post_init__(self) -> None:
        if self.table not in TABLES:
            raise ValueError(f"column table {self.table!r}: allowed {', '.join(TABLES)}")

    def to_dict(self) -> dict[str, Any]:
        return {
            "table": self.table,
            "heading": self.heading,
            "scale": self.scale,
            "unit": self.unit,
            "instead_of": self.instead_of,
        }


class Metric:
    """One per-trial metric, computed online (subclass it; the docstring is its description).

    The accumulator makes one instance per (filter, model) pair of a run, calls :meth:`update`
    with every block that holds what the metric ``needs``, and :meth:`result` at the end (only if
    some block held it; else :meth:`absent`, NaN unless the metric says otherwise). ``self.run`` is the state the metrics of one pair
    share (:class:`~csfilter.metrics.accumulate.RunState`: the run's constants, the onset, the
    detection rows, the event matchers, the map's last posterior).
    """

    name: ClassVar[str]
    unit: ClassVar[str]
    label: ClassVar[str]
    needs: ClassVar[tuple[str, ...]] = ()
    column: ClassVar[Column | None] = None

    def __init__(self, run: RunState) -> None:
        self.run = run

    def update(self, block: Block) -> None:
        """Fold one block of rows in (default: nothing; the metric reads the shared state)."""

    def result(self) -> F64:
        """Per trial (trials,) float64, NaN where undefined."""
        raise NotImplementedError

    def absent(self) -> F64:
        """The value in a run where no block held what the metric needs (default NaN)."""
        return self.run.nan()

    @classmethod
    def description(cls) -> str:
        """The docstring's first paragraph, on one line, as plain text (its literals unquoted)."""
        doc = (cls.__doc__ or cls.label).strip().split("\n\n")[0]
        return " ".join(doc.split()).replace("``", "")

    @classmethod
    def describe(cls) -> dict[str, Any]:
        """What the REST schema says of the metric."""
        return {
            "unit": cls.unit,
            "label": cls.label,
            "description": cls.description(),
            "needs": list(cls.needs),
            "column": cls.column.to_dict() if cls.column is not None else None,
        }


REGISTRY: dict[str, type[Metric]] = {}
"""Every metric, by name, in declaration order (the order of every table and listing)."""

M = TypeVar("M", bound=type[Metric])


def register(cls: M) -> M:
    """Add the metric ``cls`` to :data:`REGISTRY` (a plug-in's or a test's; usable as a decorator).

    Registering the same class again is a no-op; another class under a taken name is refused."""
    problems = [f"{a} is missing" for a in ("name", "unit", "label") if not isinstance(getattr(cls, a, None), str)]
    if not problems:
        if not cls.name.isidentifier():
            problems.append(f"name {cls.name!r} must be an identifier")
        unknown = [n for n in cls.needs if n not in NEEDS]
        if unknown:
            problems.append(f"needs {unknown} are not among {', '.join(NEEDS)}")
        if cls.result is Metric.result:
            problems.append("result() is not defined")
    if problems:
        raise ValueError(f"metric {getattr(cls, 'name', cls.__name__)!r}: " + "; ".join(problems))
    have = REGISTRY.get(cls.name)
    if have is not None and have is not cls:
        raise ValueError(f"a different metric is already registered as {cls.name!r} ({have.__qualname__})")
    REGISTRY[cls.name] = cls
    return cls


metric = register  # the built-ins' decorator


class _View(Mapping[str, tuple[str, str]]):
    """name → (unit, label) of the registered metrics with (``map``) or without the map."""

    def __init__(self, mapped: bool):
        self._mapped = mapped

    def _names(self) -> list[str]:
        return [n for n, c in REGISTRY.items() if ("map" in c.needs) == self._mapped]

    def __getitem__(self, name: str) -> tuple[str, str]:
        c = REGISTRY.get(name)
        if c is None or ("map" in c.needs) != self._mapped:
            raise KeyError(name)
        return c.unit, c.label

    def __iter__(self) -> Iterator[str]:
        return iter(self._names())

    def __len__(self) -> int:
        return len(self._names())

    def __repr__(self) -> str:
        return repr(dict(self))


METRICS: Mapping[str, tuple[str, str]] = _View(mapped=False)
"""Every run metric (not of the map): name → (SI unit, label)."""
MAP_METRICS: Mapping[str, tuple[str, str]] = _View(mapped=True)
"""Every map metric (with the wall estimated): name → (SI unit, label)."""


class _Kalman(Mapping[str, type[Metric]]):
    """The run metrics a mean estimate without particles or confidence has (needs ⊆ {truth})."""

    def _names(self) -> list[str]:
        return [n for n, c in REGISTRY.items() if set(c.needs) <= {"truth"}]

    def __getitem__(self, name: str) -> type[Metric]:
        if name not in self._names():
            raise KeyError(name)
        return REGISTRY[name]

    def __iter__(self) -> Iterator[str]:
        return iter(self._names())

    def __len__(self) -> int:
        return len(self._names())


KALMAN_METRICS: Names = Names(_Kalman())
"""The metrics the Kalman baseline reports: those that need nothing but the truth."""


def shown(table: str, met: set[str]) -> list[type[Metric]]:
    """The metrics the run table ``table`` shows for a run that has the needs ``met`` (e.g.
    ``{"truth", "contact", "particles"}``), in the registry's order: the faces' one rule."""

    def meets(c: type[Metric]) -> bool:
        return all(n in met for n in c.needs)

    out = []
    for c in REGISTRY.values():
        col = c.column
        if col is None or col.table != table or not meets(c):
            continue
        other = REGISTRY.get(col.instead_of) if col.instead_of else None
        if other is not None and meets(other):
            continue
        out.append(c)
    return out


def map_metric_names(estimated: tuple[bool, ...]) -> tuple[str, ...]:
    """The map metrics of a filter that estimates (wall, K, C[, F/T bias]) as flagged (the wall
    always is, with the map)."""
    have = {
        "map": True,
        "stiffness": estimated[1],
        "damping": estimated[2],
        "ft_bias": len(estimated) > 3 and estimated[3],
    }
    return tuple(n for n, c in REGISTRY.items() if "map" in c.needs and all(have[p] for p in PRESENCE if p in c.needs))
