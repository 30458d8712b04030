"""The REST layer's pure parts, without a server: settings from the environment, strict JSON,
content negotiation, and the work and result-size estimates behind the limits."""

from __future__ import annotations

import concurrent.futures
import json
import re
from typing import Any

import pytest

import csfilter
from app.api.body import parse_json
from app.api.errors import ApiError
from app.api.errors import dotted as _dotted
from app.api.errors import loc_of as _loc
from app.api.runs import _negotiate, run_config_schema
from app.jobs import check_limits, estimate
from app.settings import Settings, SettingsError
from csfilter import SCHEMA, RunConfig


def test_settings_from_the_environment() -> None:
    s = Settings.from_env(
        {
            "CSFILTER_WORKERS": "3",
            "CSFILTER_MAX_UPLOAD_BYTES": "2M",
            "CSFILTER_MAX_WORK": "1e8",
            "CSFILTER_RESULT_TTL_S": "60",
            "CSFILTER_SYNC_WORK": "",
        }
    )
    assert (s.workers, s.max_upload_bytes, s.max_work, s.result_ttl_s) == (3, 2 << 20, 1e8, 60.0)
    assert s.sync_work == Settings().sync_work  # empty = default
    assert Settings.from_env({}).workers >= 1
    assert {d["env"] for d in Settings.describe()} == {
        f"CSFILTER_{k.upper()}"
        for k in (
            "workers",
            "small_workers",
            "sync_work",
            "sync_timeout_s",
            "max_work",
            "max_server_work",
            "max_particle_states",
            "max_result_bytes",
            "result_store_bytes",
            "result_ttl_s",
            "max_runs",
            "max_queued",
            "max_body_bytes",
            "max_upload_bytes",
            "cancel_grace_s",
            "scheduler",
            "dask_dashboard",
            "max_sweep_cells",
            "max_sweeps",
            "sweep_dir",
            "validate_cpu_s",
            "validate_queue",
            "worker_hang_s",
            "worker_replace_s",
            "cluster_recreate_s",
            "no_worker_fail_s",
        )
    } | {
        f"CSFILTER_LIVE_{k.upper()}"
        for k in (
            "max_sessions",
            "max_followers",
            "grace_s",
            "idle_s",
            "max_particles",
            "max_particle_states",
            "max_steps",
            "max_trials",
            "fps",
            "follower_fps",
            "chunk_s",
            "reap_every_s",
            "retry_s",
        )
    }
    live = Settings.from_env({"CSFILTER_LIVE_MAX_SESSIONS": "3"}).live  # one loader reads both groups
    assert live.max_sessions == 3 and live.grace_s == Settings().live.grace_s


@pytest.mark.parametrize(
    ("env", "text"),
    [
        ({"CSFILTER_MAX_WORK": "lots"}, "CSFILTER_MAX_WORK='lots' is not a number"),
        ({"CSFILTER_MAX_WORK": "nan"}, "must be finite"),
        ({"CSFILTER_MAX_QUEUED": "0"}, "at least 1"),
        ({"CSFILTER_MAX_RUNS": "2.5"}, "whole number"),
        ({"CSFILTER_MAX_BODY_BYTES": "100.5"}, "whole number"),
        ({"CSFILTER_CANCEL_GRACE_S": "-1"}, "at least 0"),
    ],
)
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
    assert (
        "too large for a 64-bit float" in by_field["filters[1]"]["msg"] and by_field["seed"]["msg"] == "duplicate key"
    )
    assert _errors('{"a": 1')[0]["msg"].startswith("invalid JSON at line 1, column 8")
    assert parse_json('{"params": {"mass": 2.5}, "filters": ["sir"]}', []) == {
        "params": {"mass": 2.5},
        "filters": ["sir"],
    }


def test_non_utf8_and_huge_numbers_are_422_not_500() -> None:
    with pytest.raises(ApiError) as e:
        parse_json(b'{"a": "\xff"}', [])
    assert "not UTF-8" in e.value.detail[0]["msg"]
    (long,) = _errors('{"params": {"seed": ' + "9" * 5001 + "}}")
    assert long["field"] == "params.seed" and long["msg"] == (
        "an integer of 5001 digits is too long to read (at most 4300 digits)"
    )
    assert "set_int_max_str_digits" not in str(long)
    (deep,) = _errors("[" * 100_000 + "]" * 100_000)
    assert deep["msg"].startswith("invalid JSON: nested too deeply") and deep["type"] == "json_too_deep"


def test_nesting_deeper_than_the_limit_is_named_where_it_goes_too_deep() -> None:
    from app.api.body import MAX_DEPTH

    for depth in (MAX_DEPTH + 1, 500, 980):  # 500-980 pass json.loads and broke the old recursive walk
        body = '{"params": {"mass": ' + "[" * depth + "]" * depth + "}}"
        # on a fresh thread (as the server parses large bodies), so json.loads starts from an empty stack
        with concurrent.futures.ThreadPoolExecutor(1) as pool:
            (e,) = pool.submit(_errors, body).result()
        assert e["type"] == "json_too_deep" and f"deeper than {MAX_DEPTH} levels" in e["msg"]
        assert e["loc"] == ["body", "params", "mass", *[0] * (MAX_DEPTH - 2)]
    nested = '{"params": {"mass": ' + "[" * (MAX_DEPTH - 2) + "]" * (MAX_DEPTH - 2) + "}}"
    assert parse_json(nested, [])["params"]["mass"]  # at the limit: read, left to the validation


def test_lone_surrogates_in_keys_and_strings_are_named_with_an_encodable_path() -> None:
    errs = _errors('{"\\ud800": 1, "params": {"mass": "a\\udfffb", "ok\\udbff": 2}, "filters": ["\\ud83d"]}')
    by_field = {e["field"]: e for e in errs}
    assert set(by_field) == {"\\ud800", "params.mass", "params.ok\\udbff", "filters[0]"}, by_field
    assert all("lone UTF-16 surrogate" in e["msg"] for e in errs)
    json.dumps(errs, ensure_ascii=False).encode("utf-8")  # the answer can be encoded
    # a proper pair (an astral character written as two escapes) is text, not an error
    assert parse_json('{"k": "\\ud83d\\ude00"}', []) == {"k": "\U0001f600"}


def test_problem_lists_are_capped_with_a_count() -> None:
    from csfilter.params import MAX_ERRORS

    errs = _errors('{"params": [' + ", ".join(["NaN"] * 5000) + "]}")
    assert len(errs) == MAX_ERRORS + 1
    assert errs[-1]["type"] == "too_many_errors" and errs[-1]["count"] == 5000 - MAX_ERRORS
    assert f"{5000 - MAX_ERRORS} more problem(s)" in errs[-1]["msg"]


def test_paths_round_trip_between_config_errors_and_locations() -> None:
    for path in ("params.mass", "filters[2]", "trials", "config.params.obs_noise", "models[0]"):
        assert _dotted(_loc(path)) == path
    assert _loc("") == []


@pytest.mark.parametrize(
    ("accept", "fmt"),
    [
        (None, "json"),
        ("*/*", "json"),
        ("application/json", "json"),
        ("text/csv", "csv"),
        ("text/csv, application/json;q=0.5", "csv"),
        ("application/json;q=0.4, text/csv;q=0.9", "csv"),
        ("text/*", "csv"),
        ("text/csv;q=0, */*", "json"),
        ("image/png", None),
        ("text/html, */*;q=0.1", "json"),
        # a malformed q-value is ignored (as if absent), not read as q=0 (which gave 406)
        ("text/csv;q=high", "csv"),
        ("application/json;q=", "json"),
        ("text/csv;q=2, application/json;q=0.5", "csv"),
        ("application/json;q=nan", "json"),
        ("text/csv; Q=0.3, application/json;q=0.2", "csv"),
    ],
)
def test_accept_negotiation(accept: str | None, fmt: str | None) -> None:
    assert _negotiate(accept) == fmt


@pytest.mark.parametrize(
    "config",
    [
        {"params": {"steps": 120}},
        {"params": {"steps": 80}, "trials": 6},
        {"params": {"steps": 60}, "trials": 3, "traces": "all", "filters": ["nipf", "fspf"]},
        {"trials": 25, "traces": "none", "params": {"steps": 40}},
        {"filters": ["sir"], "models": ["compliant"], "kalman": False, "params": {"steps": 200}},
        # the wall estimated: every filter's output gains the map's columns, its metrics the map metrics
        {"wall": "estimated", "params": {"steps": 120}},
        {"wall": "estimated", "params": {"steps": 60}, "trials": 3, "traces": "all", "filters": ["nipf", "fspf"]},
        {"wall": "estimated", "trials": 25, "traces": "none", "params": {"steps": 40, "stiffness_prior": "uniform"}},
    ],
)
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


@pytest.mark.parametrize(
    ("traces", "remedy"),
    [
        ("all", "use traces 'summary' or 'none', or fewer steps or trials"),
        ("summary", "use traces 'none', or fewer steps or trials"),
        ("none", "use fewer trials or pairs"),
    ],
)
def test_result_size_message_suggests_only_what_is_not_already_set(traces: str, remedy: str) -> None:
    est = estimate(RunConfig.from_dict({"trials": 50, "traces": traces, "params": {"steps": 1000}}))
    (err,) = check_limits(est, Settings(max_result_bytes=4096))
    assert err.msg.endswith(remedy) and "(CSFILTER_MAX_RESULT_BYTES)" in err.msg, err.msg
    if traces != "all":
        assert "'summary' or" not in err.msg


def test_result_size_message_names_the_store_when_the_store_is_the_binding_limit() -> None:
    est = estimate(RunConfig.from_dict({"trials": 50, "params": {"steps": 1000}}))
    (err,) = check_limits(est, Settings(max_result_bytes=1 << 30, store_bytes=4096))
    assert "CSFILTER_RESULT_STORE_BYTES" in err.msg and "CSFILTER_MAX_RESULT_BYTES" not in err.msg
    assert err.limit == 4096
