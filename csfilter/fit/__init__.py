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
"""

from .engine import DEFAULT_FILTER, DEFAULT_MODEL, DEFAULT_PARTICLES, FitOptions, FitResult, base_config, fit
from .objective import Executor, FitCell, log_likelihood, run_cell, run_locally
from .table import FITTABLE, Fittable, LogStats, default_names, log_stats, parse_names
from .transforms import TRANSFORMS, Transform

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
