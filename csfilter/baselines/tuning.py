"""Fair tuning: each baseline's knobs chosen on trials that are never scored, by a stated objective.

Where the data come from:

- a simulated run: :data:`TUNING_TRIALS` (fewer for long runs: at most :data:`TUNING_ROWS` rows
  in all, at least one trial) fresh trials of the same world, simulated from the same config
  through :func:`csfilter.scenario.make_scenario` with trial ids from
  :func:`csfilter._streams.tuning_trial_ids` (2⁴⁰ on), so their sensor data are never a scored
  trial's; the tuning depends on the config and seed only, never on how many trials are scored;
- a recorded log (any scenario that is not simulated from a config): there are no unscored
  trials, so the knobs are tuned on the log itself and the result says ``in-sample`` (an upper
  bound for the baseline); without a contact column there is no objective, and each detector
  runs at its stated defaults;
- knobs the user gives (``baseline_params``) are fixed and only the others are searched.

The objective (:data:`OBJECTIVE`): the event F1 of touch-downs and lift-offs together at
± ``event_window`` (F1 = 2·matched / (true events + crossings), pooled over both types and the
tuning trials, with the event matcher's definitions; :func:`csfilter.scores.event_f1` says why
not the mean of one F1 per type), maximised; ties go to the fewer false alarms per second, then
to the earlier candidate in the grid's order.

The search is coarse to fine: every combination of the tuned knobs' coarse values (each
detector states its grid, in physical units or in noise scales measured on the tuning data),
then, around the best, every combination of each knob's best value and the midpoints between it
and its coarse neighbours (geometric midpoints on a log knob). A careful practitioner's search,
no finer.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
import threading
import time
from collections import OrderedDict
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .._streams import tuning_trial_ids
from .._types import F64
from ..params import CONTACT, MAP, NOISE, SCHEMA, Params
from ..scenario import make_scenario
from ..scores import EventCounter, event_f1, pooled_event_f1
from . import BASELINES
from .base import Baseline, Context, Settings, TuneData, noise_scale

__all__ = [
    "OBJECTIVE",
    "TUNING_ROWS",
    "TUNING_TRIALS",
    "Tuned",
    "Tuning",
    "clear_cache",
    "context",
    "evaluate",
    "metric_threshold",
    "tune",
    "tuning_rows",
]

TUNING_TRIALS = 10
TUNING_ROWS = 20_000
OBJECTIVE = (
    "maximise the event F1 of touch-downs and lift-offs together at ± event_window (2·matched / (true events + "
    "crossings), pooled over the tuning trials); ties: fewer false alarms per second, then the grid's order"
)
_FT_QUANTILES = tuple(0.025 + 0.05 * k for k in range(20))
_POS_FLOOR, _FT_FLOOR = 1e-9, 1e-6
_CACHE_SIZE = 256
_BATCH_CELLS = 1 << 22  # detected states (trials × rows × candidates) matched at once


@dataclass(frozen=True)
class Tuned:
    """One detector's settings and how they were found.

    source: ``tuned`` (searched), ``given`` (every knob given) or ``defaults`` (nothing to tune on);
    given: the knobs the user fixed; objective, false_rate: the chosen candidate's F1 and false
    alarms per second on the tuning data (None when not tuned); candidates: how many were tried;
    grid: the coarse values of each searched knob.
    """

    name: str
    settings: Settings
    source: str
    given: tuple[str, ...] = ()
    objective: float | None = None
    false_rate: float | None = None
    candidates: int = 0
    grid: dict[str, list[float]] = field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        return {
            "settings": dict(self.settings),
            "source": self.source,
            "given": list(self.given),
            "objective": self.objective,
            "false_rate": self.false_rate,
            "candidates": self.candidates,
            "grid": {k: list(v) for k, v in self.grid.items()},
        }


@dataclass(frozen=True)
class Tuning:
    """Every detector's :class:`Tuned`, the context they run with, and the tuning data's origin.

    data: ``simulated`` (unscored trials of the same world), ``in-sample`` (the scored log itself),
    ``none`` (nothing needed, or nothing to tune on); trial_ids: the tuning trials' ids (simulated);
    rows: rows per tuning trial; elapsed_s: the tuning's wall time (the first time this config was tuned
    in the process; a cached tuning is reused). The JSON form leaves the time out: a result is a
    function of its config, byte for byte.
    """

    detectors: dict[str, Tuned]
    context: Context
    data: str
    seed: int | None
    trial_ids: tuple[int, ...]
    rows: int
    elapsed_s: float

    def to_json(self) -> dict[str, Any]:
        return {
            "data": self.data,
            "in_sample": self.data == "in-sample",
            "objective": OBJECTIVE,
            "seed": self.seed,
            "trial_ids": list(self.trial_ids),
            "rows": self.rows,
            "scales": {"position": self.context.obs_scale, "force": self.context.ft_scale},
        }


def context(p: Params, wall_known: bool, data: TuneData | None, scales: tuple[Any, ...] | None = None) -> Context:
    """The detectors' context: the config's model, and noise scales from ``data`` where there is
    some (``scales``: those of :func:`data_scales` already computed for it)."""
    if data is not None:
        obs_scale, ft_scale, levels = scales if scales is not None else data_scales(data)
    else:
        obs_scale, ft_scale, levels = p.obs_noise, max(p.ft_noise, 1e-3), ()
    return Context(
        dt=p.dt,
        wall=p.wall if wall_known else None,
        threshold=p.confidence_threshold,
        mass=p.mass,
        input_noise=p.input_noise,
        obs_noise=p.obs_noise,
        init_pos_spread=p.init_pos_spread,
        init_vel_spread=p.init_vel_spread,
        prior_vel_mean=p.prior_vel_mean,
        obs_scale=obs_scale,
        ft_scale=ft_scale,
        ft_levels=levels,
    )


def data_scales(data: TuneData) -> tuple[float, float, tuple[float, ...]]:
    """The position and F/T noise scales of ``data`` and the quantiles of its readings."""
    r = data.reading[np.isfinite(data.reading)]
    levels = tuple(float(q) for q in np.quantile(r, _FT_QUANTILES)) if r.size else (0.0,) * len(_FT_QUANTILES)
    return noise_scale(data.obs, _POS_FLOOR), noise_scale(data.reading, _FT_FLOOR), levels


def metric_threshold(det: Baseline, ctx: Context) -> float:
    """Where the per-event metrics read a detector's confidence: 0.5 for a binary one (its 0/1),
    the run's detection threshold for one with a probability."""
    return 0.5 if det.binary else ctx.threshold


def evaluate(
    det: Baseline, candidates: Sequence[Settings], data: TuneData, ctx: Context, window: int
) -> list[tuple[float, float]]:
    """The objective of each of ``candidates`` on ``data``: (mean event F1, false alarms per second)."""
    assert data.true_contact is not None
    trials, rows = data.obs.shape
    out: list[tuple[float, float]] = []
    per_batch = max(1, _BATCH_CELLS // max(trials * rows, 1))
    index = np.arange(1, rows, dtype=np.int64)
    for b in range(0, len(candidates), per_batch):
        batch = candidates[b : b + per_batch]
        detected = np.empty((trials, rows - 1, len(batch)), np.bool_)
        for j, settings in enumerate(batch):
            lane = det.lane(det.calibrate(settings, data, ctx), ctx, trials, None)
            lane.initialize(data.obs[:, 0], data.reading[:, 0])
            detected[:, :, j] = lane.step(data.reading[:, :-1], data.obs[:, 1:]).confidence >= metric_threshold(
                det, ctx
            )
        if data.true_contact.ndim == 1:
            counter = EventCounter(trials, len(batch), window, data.dt)
            counter.update(index, detected, data.true_contact[1:])
            f1, false = event_f1(counter)
        else:  # each trial against its own truth
            counters = [EventCounter(1, len(batch), window, data.dt) for _ in range(trials)]
            for i, counter in enumerate(counters):
                counter.update(index, detected[i : i + 1], data.true_contact[i, 1:])
            f1, false = pooled_event_f1(counters)
        out += [(float(a), float(c)) for a, c in zip(f1, false, strict=True)]
    return out


def _between(values: Sequence[float], best: float, log: bool) -> list[float]:
    """best and the midpoints between it and its coarse neighbours (geometric on a log knob)."""
    vals = sorted(set(values))
    i = vals.index(best)
    out = [best]
    for j in (i - 1, i + 1):
        if 0 <= j < len(vals):
            nb = vals[j]
            out.append(math.sqrt(nb * best) if log and nb > 0 and best > 0 else 0.5 * (nb + best))
    return sorted(set(out))


def _search(
    det: Baseline, given: Mapping[str, float], data: TuneData, ctx: Context, window: int
) -> tuple[Settings, float, float, int, dict[str, list[float]]]:
    free = [k for k in det.tuned_knobs if k.name not in given]
    grid = {k: v for k, v in det.coarse(ctx).items() if k in {f.name for f in free}}
    tried: dict[tuple[float, ...], tuple[float, float]] = {}
    order: list[tuple[float, ...]] = []

    def run(values: Sequence[tuple[float, ...]]) -> None:
        new = [c for c in dict.fromkeys(values) if c not in tried]
        settings = [{**given, **{k.name: v for k, v in zip(free, c, strict=True)}} for c in new]
        for combo, score in zip(new, evaluate(det, settings, data, ctx, window), strict=True):
            tried[combo] = score
            order.append(combo)

    def best() -> tuple[float, ...]:
        return min(order, key=lambda c: (-tried[c][0], tried[c][1], order.index(c)))

    run(list(itertools.product(*(sorted(set(grid[k.name])) for k in free))))
    top = best()
    fine = [_between(grid[k.name], v, k.scale == "log") for k, v in zip(free, top, strict=True)]
    run(list(itertools.product(*fine)))
    top = best()
    settings = {**given, **{k.name: v for k, v in zip(free, top, strict=True)}}
    f1, false = tried[top]
    return settings, f1, false, len(tried), {k: sorted(set(v)) for k, v in grid.items()}


def _tune_one(det: Baseline, given: Mapping[str, float], data: TuneData | None, ctx: Context, window: int) -> Tuned:
    given = {k: float(v) for k, v in given.items()}
    names = tuple(sorted(given))
    if not det.needs_data(given, ctx):
        return Tuned(det.name, det.calibrate(dict(given), data, ctx), "given", names)
    if data is None or data.true_contact is None:
        settings = {**det.defaults(ctx), **given}
        return Tuned(det.name, det.calibrate(settings, data, ctx), "defaults", names)
    if all(k.name in given for k in det.tuned_knobs):  # only a calibration to do
        return Tuned(det.name, det.calibrate(dict(given), data, ctx), "given", names)
    settings, f1, false, n, grid = _search(det, given, data, ctx, window)
    return Tuned(det.name, det.calibrate(settings, data, ctx), "tuned", names, f1, false, n, grid)


def tuning_rows(steps: int) -> tuple[int, int]:
    """(tuning trials, rows each) for a run of ``steps`` steps."""
    rows = steps + 1
    return max(1, min(TUNING_TRIALS, TUNING_ROWS // rows)), rows


# Parameters only the filters read (their noise and contact models, the map's priors, the particle
# machinery): the tuning trials do not depend on them, so sweeping them reuses the tuning data.
_FILTER_ONLY = {s.name for s in SCHEMA if s.group in (NOISE, CONTACT, MAP)} | {
    "particles",
    "resampling",
    "ess_threshold",
    "map_converge_width",
}
_data_cache: OrderedDict[Any, tuple[TuneData, tuple[int, ...], tuple[Any, ...]]] = OrderedDict()
_cache: OrderedDict[Any, Tuned] = OrderedDict()
_runs: OrderedDict[Any, Tuning] = OrderedDict()  # a whole run's tuning by its exact inputs
_cache_lock = threading.Lock()


def _remember(cache: OrderedDict[Any, Any], key: Any, value: Any) -> None:
    with _cache_lock:
        cache[key] = value
        while len(cache) > _CACHE_SIZE:
            cache.popitem(last=False)


def _recall(cache: OrderedDict[Any, Any], key: Any) -> Any:
    with _cache_lock:
        if key in cache:
            cache.move_to_end(key)
            return cache[key]
    return None


def _world_key(world: Params) -> Params:
    """``world`` with the filter-only parameters at their defaults: what the tuning trials depend on."""
    return dataclasses.replace(world, **{k: getattr(_DEFAULTS, k) for k in _FILTER_ONLY})


_DEFAULTS = Params()


def _simulated(world: Params, seed: int) -> tuple[TuneData, tuple[int, ...], tuple[Any, ...], Any]:
    """The tuning trials of ``world``: their rows, ids and noise scales (cached), and the data's cache key."""
    n_trials, rows = tuning_rows(world.steps)
    key = (_world_key(world), seed, n_trials, rows)
    hit = _recall(_data_cache, key)
    if hit is not None:
        return hit[0], hit[1], hit[2], key
    trial_ids = tuning_trial_ids(n_trials)
    sc = make_scenario(world, seed, trial_ids)
    got = sc.stream().take(rows)
    data = TuneData(got.obs, got.reading, got.trial_truth().true_contact, world.dt)  # each trial its own
    ids = tuple(int(i) for i in getattr(sc, "trial_ids", trial_ids))
    scales = data_scales(data)
    _remember(_data_cache, key, (data, ids, scales))
    return data, ids, scales, key


def clear_cache() -> None:
    """Forget every cached tuning (the next run tunes afresh)."""
    with _cache_lock:
        _cache.clear()
        _data_cache.clear()
        _runs.clear()


def tune(
    params: Params,
    wall_known: bool,
    names: Sequence[str],
    given: Mapping[str, Mapping[str, float]],
    *,
    seed: int | None = None,
    world: Params | None = None,
    recorded: TuneData | None = None,
) -> Tuning:
    """Tune the detectors ``names`` for a run of ``params``.

    Simulated (``recorded`` None): on unscored trials of the world ``world`` (default ``params``)
    with ``seed``, built by :func:`~csfilter.scenario.make_scenario` with the tuning trial ids.
    Recorded: in-sample on ``recorded`` (the scored data themselves). ``given``: name → the knobs
    the user fixed. In a simulated tuning, the trials are cached by the world they depend on and
    each detector's result by those trials and what the detector reads of the run
    (:attr:`~csfilter.baselines.base.Baseline.context_fields`): a sweep of a parameter that only the
    filters read reuses them.
    """
    world = params if world is None else world
    t0 = time.perf_counter()
    frozen = (params, world, wall_known, seed, tuple((n, tuple(sorted(given.get(n, {}).items()))) for n in names))
    hit: Tuning | None = _recall(_runs, frozen) if recorded is None else None
    if hit is not None:
        return dataclasses.replace(hit, elapsed_s=time.perf_counter() - t0)
    window = math.floor(params.event_window / params.dt + 1e-9)
    bare = context(params, wall_known, None)
    dets = [BASELINES[n] for n in names]
    needs = any(d.needs_data(given.get(d.name, {}), bare) for d in dets)
    data: TuneData | None = None
    ids: tuple[int, ...] = ()
    source = "none"
    rows = 0
    data_key: Any = None
    scales = None
    if needs and recorded is not None:
        data, source, rows = (
            recorded,
            "in-sample" if recorded.true_contact is not None else "none",
            recorded.obs.shape[1],
        )
    elif needs:
        data, ids, scales, data_key = _simulated(world, 0 if seed is None else seed)
        source, rows = "simulated", data.obs.shape[1]
    ctx = context(params, wall_known, data, scales) if data is not None else bare
    detectors = {}
    for d in dets:
        mine = given.get(d.name, {})
        key = None
        if recorded is None:
            fields = d.context_fields or tuple(f.name for f in dataclasses.fields(Context))
            reads = tuple(getattr(ctx, f) for f in fields)
            key = (data_key, type(d), reads, window, tuple(sorted(mine.items())))
            hit = _recall(_cache, key)
            if hit is not None:
                detectors[d.name] = hit
                continue
        detectors[d.name] = _tune_one(d, mine, data, ctx, window)
        if key is not None:
            _remember(_cache, key, detectors[d.name])
    out = Tuning(detectors, ctx, source, seed, ids, rows, time.perf_counter() - t0)
    if recorded is None:
        _remember(_runs, frozen, out)
    return out


def recorded_data(obs: F64, reading: F64, true_contact: Any, dt: float) -> TuneData:
    """A scenario's every row as tuning data (in-sample)."""
    tc = None if true_contact is None else np.asarray(true_contact, np.bool_)
    return TuneData(np.asarray(obs, np.float64), np.asarray(reading, np.float64), tc, dt)
