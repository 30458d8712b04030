"""GET /api/schema: the parameter schema, presets, filters and models (the dashboard builds its
sliders from it; REST clients read names, units and ranges from it); and the request model of a
run config, derived from the same schema.

:data:`RunConfigBody` is a pydantic model generated from :data:`csfilter.params.SCHEMA` (the
``params``) and the declarations of :class:`csfilter.runconfig.RunConfig`'s fields (the top-level
fields), never written by hand: its JSON Schema is the request body that the OpenAPI document
shows. It is made when first asked for, from the config class as it is then (a field declared in
the class body appears here, in ``/api/schema``'s ``run`` list and on the dashboard). The body itself is still
parsed and validated by :meth:`csfilter.params.RunConfig.from_dict` (as the CLI does), whose
messages say what was wrong and what is allowed.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, Literal

from fastapi import APIRouter
from pydantic import BaseModel, ConfigDict, Field, create_model

from csfilter import runconfig
from csfilter.filters import VARIANTS
from csfilter.metrics import NEEDS, REGISTRY, TABLES
from csfilter.params import (
    MODEL_NAMES,
    PRESET_DESCRIPTIONS,
    PRESETS,
    SCHEMA,
    TRACE_LEVELS,
    Params,
    ParamSpec,
)
from csfilter.runconfig import RunField, run_fields
from csfilter.style import COLORS, DASH, MARKERS

__all__ = ["ParamsBody", "router", "run_config_body", "run_config_schema", "schema_document"]

router = APIRouter(tags=["schema"])
_FORBID = ConfigDict(extra="forbid")


def _choice(choices: Sequence[str]) -> Any:
    return Literal[tuple(choices)]


def _param_field(s: ParamSpec) -> tuple[Any, Any]:
    unit = f" [{s.unit}]" if s.unit else ""
    title, description = s.label, f"{s.label}{unit}. {s.help}"
    if s.kind == "choice":
        return _choice(s.choices), Field(default=s.default, title=title, description=description)
    kind = int if s.kind == "int" else float
    return kind, Field(default=s.default, ge=s.lo, le=s.hi, title=title, description=description)


def _run_field(f: RunField) -> tuple[Any, Any]:
    if f.kind == "params":
        return ParamsBody, Field(default_factory=ParamsBody, description=f.description)
    if f.kind == "choice":
        return _choice(f.choices), Field(default=f.default, description=f.description)
    if f.kind == "names":
        items = _choice(f.choices)
        return list[items], Field(default=list(f.default), min_length=0 if f.empty else 1, description=f.description)  # type: ignore[valid-type]
    if f.kind == "knobs":
        return _knobs_model(f), Field(default={}, description=f.description)  # {} stated in the OpenAPI document
    if f.kind == "int":
        return int, Field(default=f.default, ge=f.lo, le=f.hi, description=f.description)
    return bool, Field(default=f.default, description=f.description)


def _knobs_model(f: RunField) -> Any:
    """The object of a ``knobs`` field: per baseline an optional object of its knobs, each a number in its range."""
    from csfilter.baselines import BASELINES

    per = {}
    for name in f.choices:
        knobs = {
            k.name: (float, Field(default=None, ge=k.lo, le=k.hi, description=f"{k.label} [{k.unit}]. {k.help}"))
            for k in BASELINES[name].knobs
        }
        per[name] = (create_model(f"{name}_knobs", __config__=_FORBID, **knobs), Field(default=None))  # type: ignore[call-overload]
    return create_model(f"{f.name}_body", __config__=_FORBID, **per)  # type: ignore[call-overload]


ParamsBody: type[BaseModel] = create_model(  # type: ignore[call-overload]
    "Params", __config__=_FORBID, **{s.name: _param_field(s) for s in SCHEMA}
)
_BODIES: dict[type, type[BaseModel]] = {}


def run_config_body() -> type[BaseModel]:
    """The request model of a run config, from the fields :class:`RunConfig` declares now
    (one model per config class, made once)."""
    cls = runconfig.RunConfig
    fields = run_fields(cls)
    if cls not in _BODIES:
        _BODIES[cls] = create_model(  # type: ignore[call-overload]
            "RunConfig",
            __config__=_FORBID,
            __doc__="The config format of `csfilter run CONFIG.json` and the dashboard's "
            "export. Every field is optional; parameters not given come from the preset. Steps are `params.steps`.",
            **{f.name: _run_field(f) for f in fields},
        )
    return _BODIES[cls]


def _inline(node: Any, defs: dict[str, Any]) -> Any:
    """``node`` with every ``$ref`` to ``#/$defs/…`` replaced by its definition (the request schema
    sits in the operation itself, where pydantic's ``$defs`` would not resolve); what sits beside a
    ``$ref`` (the field's default and description) is kept over the definition's."""
    if isinstance(node, dict):
        ref = node.get("$ref")
        if isinstance(ref, str) and ref.startswith("#/$defs/"):
            beside = {k: _inline(v, defs) for k, v in node.items() if k != "$ref"}
            return {**_inline(defs[ref.removeprefix("#/$defs/")], defs), **beside}
        return {k: _inline(v, defs) for k, v in node.items() if k != "$defs"}
    if isinstance(node, list):
        return [_inline(v, defs) for v in node]
    return node


def run_config_schema() -> dict[str, Any]:
    """JSON Schema of a run config (the POST /api/runs body), from :func:`run_config_body`."""
    doc = run_config_body().model_json_schema()
    out: dict[str, Any] = _inline(doc, doc.get("$defs", {}))
    return out


def schema_document() -> dict[str, Any]:
    return {
        "params": [s.to_dict() for s in SCHEMA],
        "presets": {
            name: {
                "description": PRESET_DESCRIPTIONS[name],
                "params": Params.from_dict(values).to_dict(),
                "overrides": values,
            }
            for name, values in PRESETS.items()
        },
        "filters": [
            {
                "name": v.name,
                "label": v.label,
                "description": v.description,
                "color": COLORS[v.name],
                "marker": MARKERS[v.name],
            }
            for v in VARIANTS.values()
        ],
        "models": [{"name": m, "dash": DASH[m]} for m in MODEL_NAMES],
        "traces": list(TRACE_LEVELS),
        # the run config's fields: the dashboard builds a control for each it does not show itself
        "run": [f.to_dict() for f in run_fields(runconfig.RunConfig)],
        "metrics": {name: m.describe() for name, m in REGISTRY.items()},
        "metric_needs": NEEDS,
        "metric_tables": TABLES,
        "colors": COLORS,
    }


@router.get("/schema", summary="Parameter schema, presets, filters and models")
def get_schema() -> dict[str, Any]:
    """Every parameter with its label, unit, default, allowed range, group and slider scale; the
    presets with their full parameter sets; each filter's one-line description and colour."""
    return schema_document()
