"""The cost model and per-request limits of a run, known before it starts (no Dask, no web).

"Work" is particle-steps: particles × steps × trials × (filter, model) pairs. A run's result size
is estimated from the traces it asks for, so a request that would exceed the result limits is
refused with a 422 before any worker spends time on it.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from csfilter.baselines.bank import BASELINE_FIELDS, BASELINE_METRICS
from csfilter.filters import estimated_params, out_fields
from csfilter.kalman import KALMAN_FIELDS
from csfilter.metrics import KALMAN_METRICS, METRICS, map_metric_names
from csfilter.params import RunConfig
from csfilter.runner import SUMMARY_FIELDS
from csfilter.wallmotion import twin_count

from ..settings import Settings

__all__ = ["THROUGHPUT", "Estimate", "LimitError", "ServerBusy", "check_limits", "estimate"]

# Engine throughput on one core of this kind of machine (docs/design.md section 6), particle-steps/s; used
# only for the Retry-After hint of a busy server.
THROUGHPUT = 2e7
# JSON bytes per recorded float (repr of a float64 is ≤ 24 characters with its separator).
_BYTES_PER_VALUE = 24
# A lane's scores: a ROC of 12 fields over at most 32 thresholds, the reliability diagram, the Brier
# terms and the operating point (plus its per-trial recall); a baseline's settings and tuning, in bytes.
_SCORE_VALUES = 12 * 32 + 100
_BASELINE_INFO_BYTES = 4096


# --------------------------------------------------------------------------- work and limits
@dataclass(frozen=True)
class Estimate:
    """What a run will cost, known before it starts.

    work : particle-steps, particles × steps × trials × pairs; particle_states : particles ×
    trials × pairs (held in memory at once); result_bytes : upper estimate of JSON + CSV size.
    """

    work: float
    particle_states: float
    result_bytes: float
    particles: int
    steps: int
    trials: int
    pairs: int
    traces: str = "summary"

    def to_dict(self) -> dict[str, Any]:
        return {
            "particle_steps": self.work,
            "particles": self.particles,
            "steps": self.steps,
            "trials": self.trials,
            "pairs": self.pairs,
            "result_bytes_estimate": int(self.result_bytes),
        }


def estimate(config: RunConfig, steps: int | None = None, trials: int | None = None) -> Estimate:
    """The cost of ``config`` (``steps``/``trials`` from a log, else from the config)."""
    p = config.params
    steps = p.steps if steps is None else steps
    trials = config.trials if trials is None else trials
    pairs = len(config.pairs)
    k = 1 if config.kalman else 0
    # an estimated wall adds the map's columns to every filter's per-step output and its metrics
    fields = out_fields(config.estimates_wall)
    n_out, n_k = len(fields), len(KALMAN_FIELDS)
    n_sum = sum(f in SUMMARY_FIELDS for f in fields)
    n_metrics = pairs * len(METRICS)
    if config.estimates_wall:
        n_metrics += sum(len(map_metric_names(estimated_params(p, m))) for _, m in config.pairs)
    b = len(config.baselines)
    n_metrics += b * len(BASELINE_METRICS)
    values = (trials + 6) * (n_metrics + k * len(KALMAN_METRICS))  # per_trial + 6-number summaries
    values += (pairs + b) * (_SCORE_VALUES + trials)
    n_out_b = b * len(BASELINE_FIELDS)  # a baseline's every field is also in the summary
    if config.traces != "none":
        per_step = pairs * n_out + k * n_k + n_out_b
        stats = trials > 1 and config.traces == "summary"
        values += (steps + 1) * 8  # truth
        values += steps * per_step  # trial 0, every field
        if stats:
            values += steps * 3 * (pairs * n_sum + k * n_k + n_out_b)
        if config.traces == "all":
            values += trials * steps * per_step
        values += steps * (8 + per_step + ((pairs * n_sum + k * n_k + n_out_b) if stats else 0))  # CSV
    return Estimate(
        work=config.work(trials, steps),
        # every filter held at once: with the wall estimated the replicas and auto's twins too
        particle_states=float(p.particles)
        * trials
        * pairs
        * ((p.map_replicas + twin_count(p, True)) if config.estimates_wall else 1),
        result_bytes=float(values * _BYTES_PER_VALUE + 4096 + b * _BASELINE_INFO_BYTES),
        particles=p.particles,
        steps=steps,
        trials=trials,
        pairs=pairs,
        traces=config.traces,
    )


@dataclass(frozen=True)
class LimitError:
    """A per-request limit exceeded: where (a config path), the limit and the value sent."""

    loc: tuple[str, ...]
    msg: str
    limit: float
    value: float

    def to_dict(self) -> dict[str, Any]:
        return {"loc": ["body", *self.loc], "msg": self.msg, "type": "limit", "limit": self.limit, "value": self.value}


def check_limits(est: Estimate, settings: Settings) -> list[LimitError]:
    """Per-request limits (the server-wide budget is checked at submission, under the lock)."""
    out: list[LimitError] = []
    budget = min(settings.max_work, settings.max_server_work)
    if est.work > budget:
        out.append(
            LimitError(
                ("params", "particles"),
                f"work budget exceeded: particles × steps × trials × (filter, model) pairs = {est.particles} × "
                f"{est.steps} × {est.trials} × {est.pairs} = {est.work:.4g} particle-steps; the limit per request is "
                f"{budget:.4g} (CSFILTER_MAX_WORK)",
                budget,
                est.work,
            )
        )
    if est.particle_states > settings.max_particle_states:
        out.append(
            LimitError(
                ("params", "particles"),
                f"too many particles held at once: particles × trials × pairs = {est.particles} × {est.trials} × "
                f"{est.pairs} = {est.particle_states:.4g}; the limit is {settings.max_particle_states:.4g} "
                "(CSFILTER_MAX_PARTICLE_STATES)",
                settings.max_particle_states,
                est.particle_states,
            )
        )
    cap = min(settings.max_result_bytes, settings.store_bytes)
    if est.result_bytes > cap:
        var = (
            "CSFILTER_MAX_RESULT_BYTES"
            if settings.max_result_bytes <= settings.store_bytes
            else "CSFILTER_RESULT_STORE_BYTES, the whole result store"
        )
        fewer = {
            "all": "use traces 'summary' or 'none', or fewer steps or trials",
            "summary": "use traces 'none', or fewer steps or trials",
        }.get(est.traces, "use fewer trials or pairs")
        out.append(
            LimitError(
                ("traces",),
                f"the result would be about {est.result_bytes / 2**20:.1f} MiB; the limit is "
                f"{cap / 2**20:.1f} MiB ({var}): {fewer}",
                cap,
                est.result_bytes,
            )
        )
    return out


class ServerBusy(Exception):
    """The server-wide budget or the queue is full; retry after ``retry_after`` s."""

    def __init__(self, message: str, retry_after: float):
        super().__init__(message)
        self.retry_after = retry_after
