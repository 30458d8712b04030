"""csfilter: particle filters for contact-SLAM problems.

A palm pushed toward a wall, rigid (LCP) and compliant (Voigt–Kelvin) contact, the SIR, NIPF,
NSPF, PJPF and FSPF particle filters, a Kalman baseline and the detectors a practitioner tries first
(:data:`BASELINES`), after "An Evaluation of Particle Filters for Contact-SLAM Problems". Start with :class:`RunConfig` and :func:`run`::

    import csfilter
    cfg = csfilter.RunConfig.from_dict({"filters": ["nipf"], "models": ["rigid"], "trials": 10})
    result = csfilter.run(cfg)

Every name below is imported from its module when it is first used, so ``import csfilter`` (and
``csfilter --help``) loads neither numba nor the compiled kernels.
"""

import importlib as _importlib
import importlib.util as _util
import typing as _typing

from ._version import __version__

if _typing.TYPE_CHECKING:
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
        stability_problems,
    )
    from .resampling import SCHEMES, ess, resample, resample_counts
    from .runconfig import RunConfig
    from .runner import Cancelled, RunResult, Stepper, run
    from .scenario import (
        LogFormatError,
        SimulatedScenario,
        Trajectory,
        TrajectoryScenario,
        load_log,
        log_config,
        make_scenario,
        simulate,
    )

_HOME: dict[str, str] = {
    "BASELINES": "baselines",
    **dict.fromkeys(("compliant_step", "in_contact", "rigid_step"), "dynamics"),
    **dict.fromkeys(("MAP_FIELDS", "OUT_FIELDS", "VARIANTS", "ParticleFilter", "Variant"), "filters"),
    **dict.fromkeys(("KALMAN_FIELDS", "KalmanFilter"), "kalman"),
    **dict.fromkeys(("MAP_METRICS", "METRICS", "MetricAccumulator", "summarize"), "metrics"),
    **dict.fromkeys(
        (
            "FILTER_NAMES",
            "MODEL_NAMES",
            "PRESETS",
            "SCHEMA",
            "ConfigError",
            "Params",
            "ParamSpec",
            "stability_problems",
        ),
        "params",
    ),
    "RunConfig": "runconfig",
    **dict.fromkeys(("SCHEMES", "ess", "resample", "resample_counts"), "resampling"),
    **dict.fromkeys(("Cancelled", "RunResult", "Stepper", "run"), "runner"),
    **dict.fromkeys(
        (
            "LogFormatError",
            "SimulatedScenario",
            "Trajectory",
            "TrajectoryScenario",
            "load_log",
            "log_config",
            "make_scenario",
            "simulate",
        ),
        "scenario",
    ),
}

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
    "make_scenario",
    "resample",
    "resample_counts",
    "rigid_step",
    "run",
    "simulate",
    "stability_problems",
    "summarize",
]


def __getattr__(name: str) -> _typing.Any:
    module = _HOME.get(name)
    if module is None:  # a submodule, as ``csfilter.params`` after ``import csfilter``
        if name.startswith("__") or _util.find_spec(f"{__name__}.{name}") is None:
            raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
        return _importlib.import_module(f"{__name__}.{name}")
    value = getattr(_importlib.import_module(f"{__name__}.{module}"), name)
    globals()[name] = value  # once imported, an ordinary attribute
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
