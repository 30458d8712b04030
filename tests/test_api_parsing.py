"""The REST layer's pure parts, without a server: settings from the environment, strict JSON,
content negotiation, and the work and result-size estimates behind the limits."""

from __future__ import annotations

import json
import re
from typing import Any

import pytest

import csfilter
from app.api.runs import ApiError, _dotted, _loc, _negotiate, parse_json, run_config_schema
from app.jobs import check_limits, estimate
from app.settings import Settings, SettingsError
from csfilter import SCHEMA, RunConfig


def test_settings_from_the_environment() -> None:
    s = Settings.from_env({"CSFILTER_WORKERS": "3", "CSFILTER_MAX_UPLOAD_BYTES": "2M", "CSFILTER_MAX_WORK": "1e8",
                           "CSFILTER_RESULT_TTL_S": "60", "CSFILTER_SYNC_WORK": ""})
    assert (s.workers, s.max_upload_bytes, s.max_work, s.result_ttl_s) == (3, 2 << 20, 1e8, 60.0)
    assert s.sync_work == Settings().sync_work  # empty = default
    assert Settings.from_env({}).workers >= 1
    assert {d["env"] for d in Settings.describe()} == {f"CSFILTER_{k.upper()}" for k in (
        "workers", "small_workers", "sync_work", "sync_timeout_s", "max_work", "max_server_work", "max_particle_states",
        "max_result_bytes", "result_store_bytes", "result_ttl_s", "max_runs", "max_queued", "max_body_bytes",
        "max_upload_bytes", "cancel_grace_s", "scheduler", "dask_dashboard", "max_sweep_cells", "max_sweeps",
        "sweep_dir")}


@pytest.mark.parametrize(("env", "text"), [
    ({"CSFILTER_MAX_WORK": "lots"}, "CSFILTER_MAX_WORK='lots' is not a number"),
    ({"CSFILTER_MAX_WORK": "nan"}, "must be finite"),
    ({"CSFILTER_MAX_QUEUED": "0"}, "at least 1"),
    ({"CSFILTER_MAX_RUNS": "2.5"}, "whole number"),
    ({"CSFILTER_MAX_BODY_BYTES": "100.5"}, "whole number"),
    ({"CSFILTER_CANCEL_GRACE_S": "-1"}, "at least 0"),
])
def test_bad_settings_stop_the_server_naming_the_variable(env: dict[str, str], text: str) -> None:
    with pytest.raises(SettingsError, match=text.replace("(", r"\(")):
        Settings.from_env(env)


def _errors(raw: str) -> list[dict[str, Any]]:
    with pytest.raises(ApiError) as e:
        parse_json(raw, [])
    assert e.value.status == 422
    detail: list[dict[str, Any]] = e.value.detail
    return detail


def test_strict_json_names_every_non_finite_number_and_duplicate_key() -> None:
    errs = _errors('{"params": {"mass": NaN, "force": -Infinity}, "filters": ["sir", 1e400], "seed": 1, "seed": 2}')
    by_field = {e["field"]: e for e in errs}
    assert len(errs) == 4 and set(by_field) == {"params.mass", "params.force", "filters[1]", "seed"}
    assert by_field["params.mass"]["loc"] == ["body", "params", "mass"]
    assert by_field["filters[1]"]["loc"] == ["body", "filters", 1]
    assert "NaN" in by_field["params.mass"]["msg"] and "-Infinity" in by_field["params.force"]["msg"]
    assert "1e400" in by_field["filters[1]"]["msg"] and by_field["seed"]["msg"] == "duplicate key"
    assert _errors('{"a": 1')[0]["msg"].startswith("invalid JSON at line 1, column 8")
    assert parse_json('{"params": {"mass": 2.5}, "filters": ["sir"]}', []) == {"params": {"mass": 2.5},
                                                                               "filters": ["sir"]}


def test_non_utf8_and_huge_numbers_are_422_not_500() -> None:
    with pytest.raises(ApiError) as e:
        parse_json(b'{"a": "\xff"}', [])
    assert "not UTF-8" in e.value.detail[0]["msg"]
    assert "invalid JSON" in _errors('{"seed": ' + "9" * 5000 + "}")[0]["msg"]
    assert "invalid JSON" in _errors("[" * 100_000 + "]" * 100_000)[0]["msg"]


def test_paths_round_trip_between_config_errors_and_locations() -> None:
    for path in ("params.mass", "filters[2]", "trials", "config.params.obs_noise", "models[0]"):
        assert _dotted(_loc(path)) == path
    assert _loc("") == []


@pytest.mark.parametrize(("accept", "fmt"), [
    (None, "json"), ("*/*", "json"), ("application/json", "json"), ("text/csv", "csv"),
    ("text/csv, application/json;q=0.5", "csv"), ("application/json;q=0.4, text/csv;q=0.9", "csv"),
    ("text/*", "csv"), ("text/csv;q=0, */*", "json"), ("image/png", None), ("text/html, */*;q=0.1", "json"),
])
def test_accept_negotiation(accept: str | None, fmt: str | None) -> None:
    assert _negotiate(accept) == fmt


@pytest.mark.parametrize("config", [
    {"params": {"steps": 120}},
    {"params": {"steps": 80}, "trials": 6},
    {"params": {"steps": 60}, "trials": 3, "traces": "all", "filters": ["nipf", "fspf"]},
    {"trials": 25, "traces": "none", "params": {"steps": 40}},
    {"filters": ["sir"], "models": ["compliant"], "kalman": False, "params": {"steps": 200}},
])
def test_result_size_estimate_is_an_upper_bound(config: dict[str, Any]) -> None:
    cfg = RunConfig.from_dict(config)
    result = csfilter.run(cfg)
    size = len(json.dumps(result.to_json(), allow_nan=False, separators=(",", ":")))
    size += len(result.to_csv()) if result.traces else 0
    est = estimate(cfg)
    # an upper bound, and not a loose one: within a factor 4 (it is what the traces limit refuses)
    assert size <= est.result_bytes <= 4 * size
    assert est.work == cfg.params.particles * cfg.params.steps * cfg.trials * len(cfg.pairs)


def test_limit_errors_name_the_limit_the_value_and_the_variable() -> None:
    s = Settings(max_work=1e6, max_particle_states=1e3, max_result_bytes=10_000)
    errs = check_limits(estimate(RunConfig.from_dict({"params": {"particles": 200, "steps": 1000}})), s)
    by_var = {re.findall(r"CSFILTER_[A-Z_]+", e.msg)[0]: e for e in errs}
    assert set(by_var) == {"CSFILTER_MAX_WORK", "CSFILTER_MAX_PARTICLE_STATES", "CSFILTER_MAX_RESULT_BYTES"}
    w = by_var["CSFILTER_MAX_WORK"]
    assert (w.limit, w.value) == (1e6, 200 * 1000 * 10) and "2e+06" in w.msg and "1e+06" in w.msg
    assert check_limits(estimate(RunConfig.from_dict({})), Settings()) == []


def test_the_body_schema_is_generated_from_the_parameter_schema() -> None:
    schema = run_config_schema()
    props = schema["properties"]["params"]["properties"]
    assert list(props) == [s.name for s in SCHEMA]
    for s in SCHEMA:
        if s.kind == "choice":
            assert props[s.name]["enum"] == list(s.choices)
        else:
            assert (props[s.name]["minimum"], props[s.name]["maximum"]) == (s.lo, s.hi)
    assert schema["additionalProperties"] is False
    # every documented top-level field is one RunConfig accepts, and nothing else
    assert set(schema["properties"]) == set(RunConfig().to_dict())
