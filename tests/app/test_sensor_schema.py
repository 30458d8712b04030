"""The sensor model's and the bias prior's fields as the REST API and the dashboard see them: in
the served schema (the dashboard's controls are built from it) and in the run config's JSON
Schema, with their choices; a wrong value is refused naming the field and what is allowed."""

from __future__ import annotations

import json

import pytest

from app.api.runs import run_config_schema
from app.api.schema import schema_document
from csfilter import ConfigError, RunConfig


def test_the_sensor_fields_are_served_with_their_choices() -> None:
    params = {p["name"]: p for p in schema_document()["params"]}
    assert params["ft_model"]["choices"] == ["applied", "contact"] and params["ft_model"]["default"] == "applied"
    assert params["ft_measures"]["choices"] == ["world", "applied", "contact"]
    assert params["ft_bias_prior"]["choices"] == ["known", "normal", "uniform"]
    assert params["ft_bias_prior_std"]["unit"] == "N" and params["ft_bias_prior_std"]["lo"] > 0
    text = json.dumps(run_config_schema())
    for name in ("ft_model", "ft_measures", "ft_bias_prior", "ft_bias_prior_mean"):
        assert f'"{name}"' in text
    metrics = schema_document()["metrics"]
    assert {"ft_bias_error", "ft_bias_cover50", "ft_bias_cover90"} <= set(metrics)


@pytest.mark.parametrize(
    ("params", "field", "said"),
    [
        ({"ft_model": "lambda"}, "ft_model", "contact"),
        ({"ft_measures": 3}, "ft_measures", "world"),
        ({"ft_bias_prior_std": 0.0}, "ft_bias_prior_std", "allowed range"),
        (
            {"ft_bias_prior": "uniform", "ft_bias_prior_lo": 1.0, "ft_bias_prior_hi": -1.0},
            "ft_bias_prior_hi",
            "low < high",
        ),
    ],
)
def test_a_wrong_sensor_field_is_refused_by_name(params: dict[str, object], field: str, said: str) -> None:
    with pytest.raises(ConfigError) as e:
        RunConfig.from_dict({"params": params})
    assert any(field in path and said in text for path, text in e.value.errors), e.value.errors
