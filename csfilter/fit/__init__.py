"""``csfilter fit``: the parameters a user cannot know, estimated from a log.

:func:`fit` maximises the particle filter's own marginal likelihood log p̂(o_1:T | θ) of a
recorded (or simulated) log over the parameters of :data:`FITTABLE` (position noise, mass, K, C,
input noise, FSPF's widths), by a response surface on common random numbers, with standard
errors from the surface's curvature inflated by its Monte-Carlo error. The result is a run
config (``csfilter run`` and the dashboard take it) and a table. The engine function runs its
cells through an executor it is given (a Dask cluster for the CLI), and imports nothing of it.

- :mod:`.table` — the fittable parameters, one declaration each; what a log tells of them.
- :mod:`.transforms` — the scales they are fitted on.
- :mod:`.objective` — one evaluation (a cell): θ and a seed → the log-likelihood.
- :mod:`.surface` — the designs, the quadratic by weighted least squares, the trust-region step.
- :mod:`.engine` — the search, the intervals and the warnings (:func:`fit`).
- :mod:`.check` — the check on simulated logs whose truth is known, and the noise measurement.

Every name below is imported from its module when it is first used (as :mod:`csfilter` does), so
that ``csfilter fit``'s parser (``csfilter --help`` builds it) reads :data:`FITTABLE` without
loading the filters or numba.
"""

import importlib as _importlib
import typing as _typing

if _typing.TYPE_CHECKING:
    from .engine import DEFAULT_FILTER, DEFAULT_MODEL, DEFAULT_PARTICLES, FitOptions, FitResult, base_config, fit
    from .objective import Executor, FitCell, log_likelihood, run_cell, run_locally
    from .table import FITTABLE, Fittable, LogStats, default_names, log_stats, parse_names
    from .transforms import TRANSFORMS, Transform

_HOME: dict[str, str] = {
    **dict.fromkeys(
        ("DEFAULT_FILTER", "DEFAULT_MODEL", "DEFAULT_PARTICLES", "FitOptions", "FitResult", "base_config", "fit"),
        "engine",
    ),
    **dict.fromkeys(("Executor", "FitCell", "log_likelihood", "run_cell", "run_locally"), "objective"),
    **dict.fromkeys(("FITTABLE", "Fittable", "LogStats", "default_names", "log_stats", "parse_names"), "table"),
    **dict.fromkeys(("TRANSFORMS", "Transform"), "transforms"),
}

__all__ = [
    "DEFAULT_FILTER",
    "DEFAULT_MODEL",
    "DEFAULT_PARTICLES",
    "FITTABLE",
    "TRANSFORMS",
    "Executor",
    "FitCell",
    "FitOptions",
    "FitResult",
    "Fittable",
    "LogStats",
    "Transform",
    "base_config",
    "default_names",
    "fit",
    "log_likelihood",
    "log_stats",
    "parse_names",
    "run_cell",
    "run_locally",
]


def __getattr__(name: str) -> _typing.Any:
    module = _HOME.get(name)
    if module is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(_importlib.import_module(f"{__name__}.{module}"), name)
    globals()[name] = value  # once imported, an ordinary attribute
    return value
