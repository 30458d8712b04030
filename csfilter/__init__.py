"""csfilter: particle filters for contact-SLAM problems.

A palm pushed toward a wall, rigid (LCP) and compliant (Voigt–Kelvin) contact, the SIR, NIPF,
NSPF, PJPF and FSPF particle filters and a Kalman baseline, after "An Evaluation of Particle
Filters for Contact-SLAM Problems". Start with :class:`RunConfig` and :func:`run`::

    import csfilter
    cfg = csfilter.RunConfig.from_dict({"filters": ["nipf"], "models": ["rigid"], "trials": 10})
    result = csfilter.run(cfg)
"""

__version__ = "0.1.0"

from .dynamics import compliant_step, in_contact, rigid_step  # noqa: E402
from .filters import OUT_FIELDS, VARIANTS, ParticleFilter, Variant  # noqa: E402
from .kalman import KALMAN_FIELDS, KalmanFilter  # noqa: E402
from .metrics import METRICS, MetricAccumulator, summarize  # noqa: E402
from .params import (  # noqa: E402
    FILTER_NAMES,
    MODEL_NAMES,
    PRESETS,
    SCHEMA,
    ConfigError,
    ParamSpec,
    Params,
    RunConfig,
    stability_problems,
)
from .resampling import SCHEMES, ess, resample, resample_counts  # noqa: E402
from .runner import Cancelled, RunResult, Session, run  # noqa: E402
from .scenario import LogFormatError, SimulatedScenario, Trajectory, TrajectoryScenario, load_log, simulate  # noqa: E402

__all__ = [
    "FILTER_NAMES",
    "KALMAN_FIELDS",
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
    "ParticleFilter",
    "Params",
    "RunConfig",
    "RunResult",
    "Session",
    "SimulatedScenario",
    "Trajectory",
    "TrajectoryScenario",
    "Variant",
    "__version__",
    "compliant_step",
    "ess",
    "in_contact",
    "load_log",
    "resample",
    "resample_counts",
    "rigid_step",
    "run",
    "simulate",
    "stability_problems",
    "summarize",
]
