"""The one way a run enters the job system: its config (and log) → its cost → the limits → a job.

``POST /api/runs`` and the live dashboard's exports both call :func:`submit_run`, so a run costs,
is limited and is queued the same whichever face sent it. Validation of the request itself (its
JSON, its upload) stays with the face; what is checked here needs the job system's settings.
"""

from __future__ import annotations

from dataclasses import dataclass

from csfilter.params import RunConfig
from csfilter.scenario import Trajectory, log_config

from .cost import LimitError, check_limits, estimate
from .manager import Job, JobManager

__all__ = ["OverLimit", "Submission", "submit_run"]


class OverLimit(Exception):
    """The run is over a per-request limit (a 422 before any work starts)."""

    def __init__(self, errors: list[LimitError]):
        super().__init__("; ".join(e.msg for e in errors))
        self.errors = errors


@dataclass(frozen=True)
class Submission:
    """A queued job, and whether it is small (on the small-run lane, answered synchronously)."""

    job: Job
    small: bool


def submit_run(
    manager: JobManager,
    config: RunConfig,
    trajectory: Trajectory | None = None,
    *,
    source: str | None = None,
    background: bool = False,
    owner: str | None = None,
) -> Submission:
    """Queue ``config`` (on ``trajectory``, a recorded log, when given) as a job.

    A log sets the run's time step and length (``log_config``, as ``csfilter run --log`` does).
    A run whose work is at most ``sync_work`` is small unless ``background``. Raises
    :class:`~csfilter.params.ConfigError` (the config cannot take the log), :class:`OverLimit`
    and :class:`~app.jobs.cost.ServerBusy`. ``owner``: the digest of the token that may cancel it."""
    if trajectory is not None:
        config = log_config(config, trajectory)
        est = estimate(config, trajectory.steps, trajectory.trials)
    else:
        est = estimate(config)
    over = check_limits(est, manager.settings)
    if over:
        raise OverLimit(over)
    small = est.work <= manager.settings.sync_work and not background
    if source is None:
        source = trajectory.source if trajectory is not None else "simulated"
    job = manager.submit(config, est, trajectory=trajectory, source=source, priority=small, owner=owner)
    return Submission(job, small)
