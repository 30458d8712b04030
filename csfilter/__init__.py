"""csfilter: particle filters for contact-SLAM problems.

A palm pushed toward a wall, rigid (LCP) and compliant (Voigt–Kelvin) contact, the SIR, NIPF,
NSPF, PJPF and FSPF particle filters, a Kalman baseline and the detectors a practitioner tries first
(:data:`BASELINES`), after "An Evaluation of Particle Filters for Contact-SLAM Problems". Start with :class:`RunConfig` and :func:`run`::

    import csfilter
    cfg = csfilter.RunConfig.from_dict({"filters": ["nipf"], "models": ["rigid"], "trials": 10})
    result = csfilter.run(cfg)
"""

from ._version import __version__
from .baselines import BASELINES
from .dynamics import compliant_step, in_contact, rigid_step
from .filters import MAP_FIELDS, OUT_FIELDS, VARIANTS, ParticleFilter, Variant
from .kalman import KALMAN_FIELDS, KalmanFilter
from .metrics import MAP_METRICS, METRICS, MetricAccumulator, summarize
from .params import (
    FILTER_NAMES,
    MODEL_NAMES,
    PRESETS,
    SCHEMA,
    ConfigError,
    Params,
    ParamSpec,
    RunConfig,
    stability_problems,
)
from .resampling import SCHEMES, ess, resample, resample_counts
from .runner import Cancelled, RunResult, Stepper, run
from .scenario import LogFormatError, SimulatedScenario, Trajectory, TrajectoryScenario, load_log, log_config, simulate

__all__ = [
    "BASELINES",
    "FILTER_NAMES",
    "KALMAN_FIELDS",
    "MAP_FIELDS",
    "MAP_METRICS",
    "METRICS",
    "MODEL_NAMES",
    "OUT_FIELDS",
    "PRESETS",
    "SCHEMA",
    "SCHEMES",
    "VARIANTS",
    "Cancelled",
    "ConfigError",
    "KalmanFilter",
    "LogFormatError",
    "MetricAccumulator",
    "ParamSpec",
    "Params",
    "ParticleFilter",
    "RunConfig",
    "RunResult",
    "SimulatedScenario",
    "Stepper",
    "Trajectory",
    "TrajectoryScenario",
    "Variant",
    "__version__",
    "compliant_step",
    "ess",
    "in_contact",
    "load_log",
    "log_config",
    "resample",
    "resample_counts",
    "rigid_step",
    "run",
    "simulate",
    "stability_problems",
    "summarize",
]
