"""GET /api/schema: the parameter schema, presets, filters and models (the dashboard builds its
sliders from it; REST clients read names, units and ranges from it); and the request model of a
run config, derived from the same schema.

:data:`RunConfigBody` is a pydantic model generated from :data:`csfilter.params.SCHEMA` (the
``params``) and :data:`csfilter.params.RUN_FIELDS` (the top-level fields), never written by hand:
its JSON Schema is the request body that the OpenAPI document shows. The body itself is still
parsed and validated by :meth:`csfilter.params.RunConfig.from_dict` (as the CLI does), whose
messages say what was wrong and what is allowed.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, Literal

from fastapi import APIRouter
from pydantic import BaseModel, ConfigDict, Field, create_model

from csfilter.filters import VARIANTS
from csfilter.metrics import NEEDS, REGISTRY, TABLES
from csfilter.params import (
    MODEL_NAMES,
    PRESET_DESCRIPTIONS,
    PRESETS,
    RUN_FIELDS,
    SCHEMA,
    TRACE_LEVELS,
    Params,
    ParamSpec,
    RunField,
)
from csfilter.style import COLORS, DASH, MARKERS

__all__ = ["ParamsBody", "RunConfigBody", "router", "run_config_schema", "schema_document"]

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
        return list[items], Field(default=list(f.default), min_length=1, description=f.description)  # type: ignore[valid-type]
    if f.kind == "int":
        return int, Field(default=f.default, ge=f.lo, le=f.hi, description=f.description)
    return bool, Field(default=f.default, description=f.description)


ParamsBody: type[BaseModel] = create_model(  # type: ignore[call-overload]
    "Params", __config__=_FORBID, **{s.name: _param_field(s) for s in SCHEMA}
)
RunConfigBody: type[BaseModel] = create_model(  # type: ignore[call-overload]
    "RunConfig",
    __config__=_FORBID,
    __doc__="The config format of `csfilter run CONFIG.json` and the dashboard's "
    "export. Every field is optional; parameters not given come from the preset. Steps are `params.steps`.",
    **{f.name: _run_field(f) for f in RUN_FIELDS},
)


def _inline(node: Any, defs: dict[str, Any]) -> Any:
    """``node`` with every ``$ref`` to ``#/$defs/…`` replaced by its definition (the request schema
    sits in the operation itself, where pydantic's ``$defs`` would not resolve)."""
    if isinstance(node, dict):
        ref = node.get("$ref")
        if isinstance(ref, str) and ref.startswith("#/$defs/"):
            return _inline(defs[ref.removeprefix("#/$defs/")], defs)
        return {k: _inline(v, defs) for k, v in node.items() if k != "$defs"}
    if isinstance(node, list):
        return [_inline(v, defs) for v in node]
    return node


def run_config_schema() -> dict[str, Any]:
    """JSON Schema of a run config (the POST /api/runs body), from :data:`RunConfigBody`."""
    doc = RunConfigBody.model_json_schema()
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
