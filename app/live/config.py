"""The page's settings: the dashboard's defaults and the parsing of what the page asks for."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from csfilter.params import ConfigError, RunConfig, preset_params
from csfilter.scenario import Trajectory, log_config, log_wall_defaults

from ..settings import LiveSettings

SPEEDS: tuple[float, ...] = (0.02, 0.05, 0.1, 0.25, 0.5, 1.0, 2.0, 5.0)
DEFAULT_CONFIG: dict[str, Any] = {
    "preset": "virtual",
    "filters": ["sir", "nipf", "nspf", "pjpf", "fspf"],
    "models": ["rigid"],
    "seed": 0,
}
PAGE_KEYS = ("preset", "params", "filters", "models", "seed", "trials", "wall", "baselines", "baseline_params")
# Keys of a full run config the dashboard accepts but sets itself (a config file from
# `csfilter run` may hold them).
FIXED_KEYS = ("kalman", "traces")


def page_limits(s: LiveSettings) -> dict[str, Any]:
    """The limits the page is told in its ``hello`` (it checks its inputs against them)."""
    return {
        "max_particles": s.max_particles,
        "max_particle_states": s.max_particle_states,
        "max_steps": s.max_steps,
        "max_trials": s.max_trials,
        "speeds": list(SPEEDS),
        "grace_s": s.grace_s,
        "retry_s": s.retry_s,
    }


def dashboard_problems(cfg: RunConfig, s: LiveSettings) -> list[tuple[str, str]]:
    """What the live dashboard refuses beyond the schema (sizes that would not stay live)."""
    out: list[tuple[str, str]] = []
    p = cfg.params
    big = "; use `csfilter run` or POST /api/runs for bigger runs"
    n = len(cfg.pairs)
    if cfg.trials > s.max_trials:
        out.append(("trials", f"got {cfg.trials}; the live dashboard runs at most {s.max_trials} trials{big}"))
    if p.particles > s.max_particles:
        out.append(
            (
                "params.particles",
                f"got {p.particles}; the live dashboard runs at most {s.max_particles} particles per filter{big}",
            )
        )
    elif p.particles * n * cfg.trials > s.max_particle_states:
        t = cfg.trials
        each = s.max_particle_states // (n * t)
        what = f"{n} filter/model pairs" + (f" × {t} trials" if t > 1 else "")
        out.append(
            (
                "params.particles",
                f"{p.particles} particles × {what} = {p.particles * n * t}; the live "
                f"dashboard runs at most {s.max_particle_states} particles in all (at most "
                f"{each} each for {what}){big}",
            )
        )
    if p.steps > s.max_steps:
        out.append(
            (
                "params.steps",
                f"got {p.steps}; the live dashboard keeps every step and runs at most {s.max_steps} steps{big}",
            )
        )
    return out


def parse_page_config(data: object, s: LiveSettings) -> RunConfig:
    """The run config for what the page asks: ``{preset, params, filters, models, seed, trials}``.

    ``wall`` is ``known`` or ``estimated`` (then the priors are the map's parameters in
    ``params``); ``baselines`` and ``baseline_params`` choose the baseline detectors run beside
    the filters and their given settings, as in a run config (all of them, tuned, by default). Per-step traces and the Kalman baseline are on (``kalman`` and ``traces`` of a
    loaded config file are accepted and set by the dashboard): the same config ``csfilter run``
    and POST /api/runs accept (``to_dict()`` is what "download config" gives). Raises
    :class:`ConfigError`.
    """
    if not isinstance(data, Mapping):
        raise ConfigError([("", f"expected a JSON object, got {type(data).__name__}")])
    errors = [
        (str(k), f"not a dashboard setting; allowed: {', '.join(PAGE_KEYS)}")
        for k in data
        if k not in PAGE_KEYS and k not in FIXED_KEYS
    ]
    if errors:
        raise ConfigError(errors)
    cfg = RunConfig.from_dict(
        {"trials": 1, **{k: data[k] for k in PAGE_KEYS if k in data}, "traces": "summary", "kalman": True}
    )
    problems = dashboard_problems(cfg, s)
    if problems:
        raise ConfigError(problems)
    return cfg


# What a log's wall defaults set (csfilter.scenario.log_wall_defaults): restored when the page
# goes back from a log to the simulation.
LOG_WALL_PARAMS = ("wall_prior", "wall_prior_mean", "wall_prior_std", "wall_prior_lo", "wall_prior_hi")


def log_page_config(cfg: RunConfig, traj: Trajectory) -> tuple[RunConfig, str | None]:
    """The page's settings ``cfg`` for the recorded log ``traj``, with the wall defaults of
    ``csfilter run --log`` and POST /api/runs: ``(config, note)``.

    What the page holds beyond its preset counts as given, as a flag or a field does on the
    command line. So a wall the user set (``params.wall`` differs from the preset's) is kept
    known; otherwise the wall is estimated, from the user's own wall prior if any field of it
    was changed, else from a prior around the log's furthest position
    (:func:`csfilter.scenario.log_wall_defaults`). The log sets the time step and length and
    one trial (:func:`csfilter.scenario.log_config`). ``note`` says what was assumed (None if
    nothing). Raises :class:`ConfigError` when the settings cannot take the log.
    """
    base = preset_params(cfg.preset).to_dict()
    d = cfg.to_dict()
    given = {k: v for k, v in d["params"].items() if base.get(k) != v}
    data: dict[str, Any] = {**d, "params": given, "trials": 1}
    if cfg.wall == "known" and "wall" not in given:
        data.pop("wall")  # the page's default, not the user's word: a log without a wall estimates it
    data, note = log_wall_defaults(data, traj)
    return log_config(RunConfig.from_dict(data), traj), note


def resolve_page_config(
    data: object, current: RunConfig, s: LiveSettings
) -> tuple[RunConfig | None, list[tuple[str, str]]]:
    """Apply what can be applied of ``data``: ``(config, refused)``.

    Each refused field keeps the value of ``current`` and the rest of the message is applied, so
    one bad value never blocks the others. ``config`` is None only when nothing can be made of
    the message (it is not an object).
    """
    try:
        return parse_page_config(data, s), []
    except ConfigError as e:
        refused = list(e.errors)
    if not isinstance(data, Mapping):
        return None, refused
    cur = current.to_dict()
    d: dict[str, Any] = {k: v for k, v in data.items()}
    if isinstance(d.get("params"), Mapping):
        d["params"] = dict(d["params"])
    errs = refused = _blame(refused, d, cur)
    for _ in range(6):  # each round replaces the refused fields; stability can name a partner
        for path, _msg in errs:
            head = path.split(".")[0].split("[")[0]
            if head == "params" and "." in path and isinstance(d.get("params"), dict):
                name = path.split(".", 1)[1]
                if name in cur["params"]:
                    d["params"][name] = cur["params"][name]
                else:
                    d["params"].pop(name, None)
            elif head in cur:
                d[head] = cur[head]
            else:
                d.pop(head, None)
        try:
            return parse_page_config(d, s), refused
        except ConfigError as e:
            errs = _blame(list(e.errors), d, cur)
            refused += [x for x in errs if x not in refused]
    return None, refused


def _blame(errors: list[tuple[str, str]], data: Mapping[str, Any], cur: Mapping[str, Any]) -> list[tuple[str, str]]:
    """``errors`` laid on the fields the message changed.

    A check across the fields of one prior (a uniform prior's low < high) names one of them; when
    the message left that one as it was, the fault is a partner's that it changed (the low end
    typed above the high end, the kind switched to uniform): the error goes to that partner, so
    the page marks the control the user typed in, keeps what was typed there, and putting the
    partner back makes the rest of the message valid.
    """
    params = data.get("params")
    now = cur.get("params", {})
    if not isinstance(params, Mapping):
        return errors
    out: list[tuple[str, str]] = []
    for path, msg in errors:
        name = path[len("params.") :] if path.startswith("params.") else ""
        if "_prior" in name and name in now and params.get(name) == now[name]:
            group = name.split("_prior")[0] + "_prior"
            moved = [k for k, v in params.items() if k.startswith(group) and k in now and v != now[k]]
            if moved:
                out += [(f"params.{k}", msg) for k in moved if (f"params.{k}", msg) not in out]
                continue
        if (path, msg) not in out:
            out.append((path, msg))
    return out
