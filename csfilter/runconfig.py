"""The run config: what a run needs beyond the physics, each field declared once.

A field of :class:`RunConfig` is one declaration, :func:`run_field` in the class body, whose
:class:`RunField` says its kind, default, allowed values and how the dashboard shows it. From
it alone come :meth:`RunConfig.from_dict`'s validation (a checker per kind), :meth:`RunConfig.to_dict`,
the REST request model (``app/api/schema.py``) and the dashboard's controls (``/api/schema``'s
``run`` list, which ``static/controls.js`` reads). Adding a field is one line in the class body.
"""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

from .baselines import BASELINE_NAMES, BASELINES
from .params import MODEL_NAMES, PRESETS, TRACE_LEVELS, Params
from .spec import MAX_ERRORS, UNLISTED, ConfigError, _Listed, describe_value
from .variants import DEFAULT_FILTERS, NAMES, WALL_MODES
from .wallmotion import twin_count

__all__ = ["RUN_FIELD", "RUN_FIELDS", "RunConfig", "RunField", "run_field", "run_fields"]

RunKind = Literal["choice", "names", "int", "bool", "params", "knobs"]
Control = Literal["page", "number", "checkbox", "select", "none"]
Errors = list[tuple[str, str]]


@dataclass(frozen=True)
class RunField:
    """Declaration of one top-level field of a :class:`RunConfig` (its ``params`` are :data:`~csfilter.params.SCHEMA`).

    kind: ``choice`` (one of ``choices``), ``names`` (a list drawn from ``choices``, non-empty
    unless ``empty``), ``int`` (a whole number in [lo, hi]), ``bool``, ``params`` or ``knobs``
    (an object: a name from ``choices`` → that baseline's knobs → a number in the knob's range,
    the knobs of :data:`csfilter.baselines.BASELINES`).

    control: how the dashboard shows it: ``page`` (a control of the page's own, e.g. the filter
    checkboxes), ``none`` (kept from the loaded config), or a control the page builds from this
    declaration (``number``, ``checkbox``, ``select``; the default follows the kind). ``featured``
    built controls sit among the main controls, the others under "More parameters".
    """

    name: str
    kind: RunKind
    default: Any
    description: str
    choices: Sequence[str] = ()
    lo: int | None = None
    hi: int | None = None
    empty: bool = False
    label: str = ""
    control: Control | None = None
    featured: bool = False

    def shown_as(self) -> Control:
        if self.control is not None:
            return self.control
        return {"int": "number", "bool": "checkbox", "choice": "select"}.get(self.kind, "none")  # type: ignore[return-value]

    def to_dict(self) -> dict[str, Any]:
        """What the dashboard reads of it (``/api/schema``'s ``run`` list)."""
        default = self.default
        if isinstance(default, Sequence) and not isinstance(default, str):
            default = list(default)
        return {
            "name": self.name,
            "kind": self.kind,
            "label": self.label or self.name.replace("_", " "),
            "description": self.description,
            "default": default,
            "choices": list(self.choices),
            "lo": self.lo,
            "hi": self.hi,
            "empty": self.empty,
            "control": self.shown_as(),
            "featured": self.featured,
        }

    def dump(self, value: Any) -> Any:
        """The field's value as JSON writes it (``to_dict``)."""
        if self.kind == "params":
            return value.to_dict()
        if self.kind == "names":
            return list(value)
        if self.kind == "knobs":
            return {name: dict(knobs) for name, knobs in value}
        return value

    def fresh_default(self) -> Any:
        """The default as a value of the field (a live view of a registry's names read now)."""
        if isinstance(self.default, Sequence) and not isinstance(self.default, (str, tuple)):
            return tuple(self.default)
        return self.default

    def parse(self, value: object, errors: Errors) -> Any:
        """``value`` checked against the declaration (problems appended to ``errors``)."""
        return _CHECKS[self.kind](self, value, errors)


def run_field(
    default: Any,
    description: str,
    kind: RunKind,
    choices: Sequence[str] = (),
    *,
    lo: int | None = None,
    hi: int | None = None,
    empty: bool = False,
    label: str = "",
    control: Control | None = None,
    featured: bool = False,
) -> Any:
    """A dataclass field of :class:`RunConfig` whose metadata is its :class:`RunField` (named later)."""
    spec = RunField("", kind, default, description, choices, lo, hi, empty, label, control, featured)
    if kind == "params":
        return field(default_factory=Params, metadata={"run": spec})
    if kind == "knobs":
        return field(default=(), metadata={"run": spec})
    if kind == "names":  # a live view of a registry (the names registered when the config is made)
        return field(default_factory=lambda: tuple(default), metadata={"run": spec})
    return field(default=default, metadata={"run": spec})


_FIELDS: dict[type, tuple[RunField, ...]] = {}


def run_fields(cls: type[RunConfig] | None = None) -> tuple[RunField, ...]:
    """The declarations of ``cls``'s fields (default :class:`RunConfig`), in their order (read
    once per class: a dataclass's fields are fixed when it is made)."""
    cls = cls or RunConfig
    if cls not in _FIELDS:
        _FIELDS[cls] = tuple(dataclasses.replace(f.metadata["run"], name=f.name) for f in dataclasses.fields(cls))
    return _FIELDS[cls]


@dataclass(frozen=True)
class RunConfig:
    """Everything a run needs: the parameters plus which filters, how many trials, which seed.

    ``to_dict()`` output is accepted unchanged by ``from_dict`` (and so by the CLI and REST).

    ``wall``: ``known`` — every filter is given the wall ``params.wall`` (and K, C); ``estimated``
    — each particle carries its own wall (and, for the compliant model, K and C where their
    prior is not ``known``) drawn from the priors in ``params``; a simulated world still puts its
    true wall at ``params.wall``.
    """

    preset: str = run_field(
        "virtual", "parameter preset; params given override it", "choice", tuple(PRESETS), control="page"
    )
    params: Params = run_field(  # noqa: RUF009 (a default_factory: each config its own Params)
        {}, "parameters (see the parameter schema); those not given come from the preset", "params", control="page"
    )
    filters: tuple[str, ...] = run_field(DEFAULT_FILTERS, "the particle filters to run", "names", NAMES, control="page")
    models: tuple[str, ...] = run_field(
        MODEL_NAMES, "the filters' contact models", "names", MODEL_NAMES, control="page"
    )
    trials: int = run_field(
        1, "independent trials (each its own truth and sensor data)", "int", lo=1, hi=100_000, control="page"
    )
    seed: int = run_field(
        0, "random seed: the same config and seed give the same result", "int", lo=0, hi=2**63 - 1, control="page"
    )
    kalman: bool = run_field(True, "also run the Kalman baseline", "bool", control="none")
    traces: str = run_field(
        "summary",
        "per-step traces: none, summary (trial 0 + mean/p10/p90 over trials), all",
        "choice",
        TRACE_LEVELS,
        control="none",
    )
    wall: str = run_field(
        "known",
        "known: the filters are given params.wall (and K, C); estimated: each particle carries its own wall "
        "(and K, C where their prior is not 'known') drawn from the priors params.wall_prior…, and the result "
        "gains the wall's posterior per step and map metrics",
        "choice",
        WALL_MODES,
        control="page",
    )
    baselines: tuple[str, ...] = run_field(
        BASELINE_NAMES,
        "the baseline detectors run beside the filters (their metrics and scores are in the result under "
        "their names): position, force (thresholds), cusum (a CUSUM test on the force), imm (a two-mode IMM "
        "filter); [] runs none",
        "names",
        BASELINE_NAMES,
        empty=True,
        control="none",
    )
    baseline_params: tuple[tuple[str, tuple[tuple[str, float], ...]], ...] = run_field(
        {},
        'a baseline\'s knobs fixed by hand, e.g. {"position": {"distance": 0.001}}; the knobs not given are '
        "tuned on unscored trials (see the README's section on baselines)",
        "knobs",
        BASELINE_NAMES,
        control="none",
    )
    """The knobs given per baseline, as sorted (name, ((knob, value), …)) pairs (see :meth:`given`)."""

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> RunConfig:
        if not isinstance(data, Mapping):
            raise ConfigError([("", f"expected a JSON object, got {type(data).__name__}")])
        fields = run_fields(cls)
        keys = tuple(f.name for f in fields)
        errors: Errors = []
        unknown = _Listed("unknown field", keys)
        for key in data:
            if key not in keys:
                errors.append((str(key), unknown(str(key))) if len(errors) < MAX_ERRORS else UNLISTED)
        values: dict[str, Any] = {}
        for f in fields:
            if f.kind != "params":  # the parameters go over the preset's: read once it is known
                values[f.name] = f.parse(data[f.name] if f.name in data else f.fresh_default(), errors)
        omitted = 0
        for f in fields:
            if f.kind == "params":
                try:
                    base = Params.from_dict(PRESETS[values.get("preset", "virtual")])
                    values[f.name] = Params.from_dict(data.get(f.name, {}), base=base)
                except ConfigError as e:
                    errors.extend(e.errors)
                    omitted += e.omitted
        if errors:
            raise ConfigError(errors, omitted)
        return cls(**values)

    def to_dict(self) -> dict[str, Any]:
        return {f.name: f.dump(getattr(self, f.name)) for f in run_fields(type(self))}

    def given(self, baseline: str) -> dict[str, float]:
        """The knobs of ``baseline`` given by hand (the others are tuned)."""
        return dict(dict(self.baseline_params).get(baseline, ()))

    def replace(self, **changes: Any) -> RunConfig:
        """A validated copy; ``params=`` may be a partial mapping applied over the current ones."""
        d = self.to_dict()
        if isinstance(changes.get("params"), Mapping):
            d["params"] = {**d["params"], **changes.pop("params")}
        d.update(changes)
        return type(self).from_dict(d)

    @property
    def estimates_wall(self) -> bool:
        return self.wall == "estimated"

    @property
    def pairs(self) -> list[tuple[str, str]]:
        """The (filter, model) combinations run, filter-major."""
        return [(f, m) for f in self.filters for m in self.models]

    def work(self, trials: int | None = None, steps: int | None = None) -> float:
        """The run's work in particle-steps: particles × steps × trials × (filter, model) pairs
        (with the wall estimated, × the filters each pair runs: ``map_replicas``, plus with
        ``wall_motion`` auto a twin per other candidate motion, ``wall_walk_sizes`` + 1 of them:
        csfilter.wallmotion.twin_count).

        The one measure of a run's cost that limits, budgets, progress bars and speed figures use;
        ``trials`` and ``steps`` replace the config's where the data decides them (a recorded log).
        """
        p = self.params
        return (
            float(p.particles)
            * (p.steps if steps is None else steps)
            * (self.trials if trials is None else trials)
            * len(self.pairs)
            * ((p.map_replicas + twin_count(p, True)) if self.estimates_wall else 1)
        )


# --------------------------------------------------------------------------- one checker per kind
def _choice(f: RunField, value: object, errors: Errors) -> str:
    if isinstance(value, str) and value in f.choices:
        return value
    errors.append((f.name, f"got {describe_value(value)}; allowed: {', '.join(f.choices)}"))
    return str(f.default)  # a valid stand-in: the checks that follow (the preset's params) still run


def _bool(f: RunField, value: object, errors: Errors) -> bool:
    if not isinstance(value, bool):
        errors.append((f.name, f"expected true or false, got {describe_value(value)}"))
        return bool(f.default)
    return value


def _ranged(f: RunField, value: object, errors: Errors) -> int:
    assert f.lo is not None and f.hi is not None
    return _int(value, f.name, f.lo, f.hi, errors)


def _int(value: object, path: str, lo: int, hi: int, errors: Errors) -> int:
    if isinstance(value, int) and not isinstance(value, bool) and lo <= value <= hi:
        return value
    if isinstance(value, float) and math.isfinite(value) and value.is_integer() and lo <= value <= hi:
        return int(value)
    errors.append((path, f"got {describe_value(value)}; expected a whole number in [{lo}, {hi}]"))
    return lo


def _names(f: RunField, value: object, errors: Errors) -> tuple[str, ...]:
    allowed, path, empty = f.choices, f.name, f.empty
    if isinstance(value, (list, tuple)) and not value and empty:
        return ()
    if isinstance(value, str):
        errors.append(
            (
                path,
                f"expected a list of names, got the string {describe_value(value)}; write it as "
                f"[{json.dumps(value)}] (names from {', '.join(allowed)})",
            )
        )
        return ()
    if not isinstance(value, (list, tuple)) or not value:
        what = "a list" if empty else "a non-empty list"
        errors.append((path, f"expected {what} drawn from {', '.join(allowed)}, got {describe_value(value)}"))
        return ()
    unknown = _Listed("unknown name", allowed)
    out: list[str] = []
    for i, v in enumerate(value):
        if (not isinstance(v, str) or v not in allowed) and len(errors) >= MAX_ERRORS:
            errors.append(UNLISTED)
        elif not isinstance(v, str) or v not in allowed:
            detail = f" {describe_value(v)}" if isinstance(v, str) else f": expected a string, got {describe_value(v)}"
            errors.append((f"{path}[{i}]", unknown(f"{path}[{i}]", detail)))
        elif v not in out:
            out.append(v)
    return tuple(out)


def _knobs(f: RunField, value: object, errors: Errors) -> tuple[tuple[str, tuple[tuple[str, float], ...]], ...]:
    """A ``knobs`` field validated: baseline name → knob → a number in the knob's range."""
    path = f.name
    if not isinstance(value, Mapping):
        errors.append((path, f"expected an object (baseline name → knob → value), got {describe_value(value)}"))
        return ()
    out = []
    names = _Listed("unknown baseline", f.choices)
    for name, knobs in value.items():
        where = f"{path}.{name}"
        if len(errors) >= MAX_ERRORS:
            errors.append(UNLISTED)
            continue
        if not isinstance(name, str) or name not in f.choices:
            errors.append((where, names(where)))
            continue
        got = _knob_values(name, knobs, where, errors)
        if got:
            out.append((name, tuple(sorted(got))))
    return tuple(sorted(out))


def _knob_values(name: str, knobs: object, where: str, errors: Errors) -> list[tuple[str, float]]:
    declared = {k.name: k for k in BASELINES[name].knobs}
    if not isinstance(knobs, Mapping):
        errors.append((where, f"expected an object of knobs ({', '.join(declared)}), got {describe_value(knobs)}"))
        return []
    got = []
    for key, v in knobs.items():
        if len(errors) >= MAX_ERRORS:
            errors.append(UNLISTED)
        elif key not in declared:
            errors.append((f"{where}.{key}", f"unknown knob of {name}; allowed: {', '.join(declared)}"))
        else:
            number, problem = declared[key].check(v)
            if problem is not None or number is None:
                errors.append((f"{where}.{key}", problem or "invalid"))
            else:
                got.append((str(key), number))
    return got


def _params(f: RunField, value: object, errors: Errors) -> Params:  # read by from_dict over the preset
    raise AssertionError("params are read over the preset by RunConfig.from_dict")


_CHECKS: dict[str, Callable[[RunField, Any, Errors], Any]] = {
    "choice": _choice,
    "bool": _bool,
    "int": _ranged,
    "names": _names,
    "knobs": _knobs,
    "params": _params,
}

RUN_FIELDS: tuple[RunField, ...] = run_fields()
RUN_FIELD: dict[str, RunField] = {f.name: f for f in RUN_FIELDS}
_RUN_KEYS = tuple(RUN_FIELD)
