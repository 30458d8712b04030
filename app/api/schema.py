"""GET /api/schema: the parameter schema, presets, filters and models (the dashboard builds its
sliders from it; REST clients read names, units and ranges from it)."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter

from csfilter.filters import VARIANTS
from csfilter.metrics import METRICS
from csfilter.params import MODEL_NAMES, PRESET_DESCRIPTIONS, PRESETS, SCHEMA, TRACE_LEVELS, Params
from csfilter.style import COLORS, DASH, MARKERS

router = APIRouter(tags=["schema"])


def schema_document() -> dict[str, Any]:
    return {
        "params": [s.to_dict() for s in SCHEMA],
        "presets": {
            name: {"description": PRESET_DESCRIPTIONS[name], "params": Params.from_dict(values).to_dict(), "overrides": values}
            for name, values in PRESETS.items()
        },
        "filters": [
            {"name": v.name, "label": v.label, "description": v.description, "color": COLORS[v.name],
             "marker": MARKERS[v.name]}
            for v in VARIANTS.values()
        ],
        "models": [{"name": m, "dash": DASH[m]} for m in MODEL_NAMES],
        "traces": list(TRACE_LEVELS),
        "metrics": {k: {"unit": u, "label": lab} for k, (u, lab) in METRICS.items()},
        "colors": COLORS,
    }


@router.get("/schema", summary="Parameter schema, presets, filters and models")
def get_schema() -> dict[str, Any]:
    """Every parameter with its label, unit, default, allowed range, group and slider scale; the
    presets with their full parameter sets; each filter's one-line description and colour."""
    return schema_document()
