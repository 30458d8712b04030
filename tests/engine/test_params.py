"""The parameter schema, presets and run-config validation."""

from __future__ import annotations

import dataclasses
import json

import pytest

from csfilter import PRESETS, SCHEMA, ConfigError, Params, RunConfig


def test_every_field_is_declared_with_unit_label_default_and_range() -> None:
    names = [f.name for f in dataclasses.fields(Params)]
    assert [s.name for s in SCHEMA] == names
    for spec in SCHEMA:
        assert spec.label and spec.group and spec.help
        if spec.kind == "choice":
            assert spec.default in spec.choices
        else:
            assert spec.lo is not None and spec.hi is not None
            assert spec.lo <= spec.default <= spec.hi, spec.name  # type: ignore[operator]
    for name in (
        "mass",
        "dt",
        "wall",
        "stiffness",
        "damping",
        "input_noise",
        "state_noise_pos",
        "state_noise_vel",
        "obs_noise",
        "ft_noise",
        "ft_bias",
        "force_walk_noise",
        "projection_width",
        "particles",
        "resampling",
        "ess_threshold",
        "contact_tolerance",
        "steps",
        "x0",
        "v0",
        "force_profile",
    ):
        assert name in names


def test_defaults_and_presets_are_valid_and_round_trip() -> None:
    for preset in PRESETS:
        cfg = RunConfig.from_dict({"preset": preset})
        again = RunConfig.from_dict(json.loads(json.dumps(cfg.to_dict())))
        assert again == cfg
    assert RunConfig.from_dict({"preset": "physical-like"}).params.ft_bias != 0
    assert RunConfig.from_dict({"preset": "virtual"}).params.ft_bias == 0


@pytest.mark.parametrize(
    ("params", "path", "match"),
    [
        ({"mass": float("nan")}, "params.mass", "must be a finite number"),
        ({"mass": 0}, "params.mass", r"allowed range is \[0.01, 1000\] kg"),
        ({"obs_noise": -1e-3}, "params.obs_noise", r"allowed range"),
        ({"input_noise": float("inf")}, "params.input_noise", "finite"),
        ({"particles": 10.5}, "params.particles", "whole number"),
        ({"particles": True}, "params.particles", "expected a number, got bool"),
        ({"mass": "2"}, "params.mass", "expected a number, got str"),
        ({"resampling": "bogus"}, "params.resampling", "allowed: systematic, stratified, multinomial, residual"),
        ({"masss": 1}, "params.masss", "unknown parameter"),
    ],
)
def test_bad_parameters_name_the_field_and_what_is_allowed(params: dict[str, object], path: str, match: str) -> None:
    with pytest.raises(ConfigError) as e:
        RunConfig.from_dict({"params": params})
    paths = [p for p, _ in e.value.errors]
    assert path in paths
    assert any(__import__("re").search(match, m) for _, m in e.value.errors), e.value.errors


@pytest.mark.parametrize(
    ("data", "path"),
    [
        ({"filters": ["sir", "ekf"]}, "filters[1]"),
        ({"filters": []}, "filters"),
        ({"models": ["soft"]}, "models[0]"),
        ({"trials": 0}, "trials"),
        ({"trials": 2.5}, "trials"),
        ({"seed": -1}, "seed"),
        ({"traces": "lots"}, "traces"),
        ({"kalman": "yes"}, "kalman"),
        ({"preset": "real"}, "preset"),
        ({"colour": "red"}, "colour"),
    ],
)
def test_bad_run_fields(data: dict[str, object], path: str) -> None:
    with pytest.raises(ConfigError) as e:
        RunConfig.from_dict(data)
    assert path in [p for p, _ in e.value.errors]


def test_all_errors_are_collected() -> None:
    with pytest.raises(ConfigError) as e:
        RunConfig.from_dict({"trials": -1, "params": {"mass": -1, "dt": 0}})
    assert {p for p, _ in e.value.errors} == {"trials", "params.mass", "params.dt"}


def test_replace_validates() -> None:
    cfg = RunConfig()
    assert cfg.replace(params={"stiffness": 2e4}).params.stiffness == 2e4
    with pytest.raises(ConfigError, match="unstable"):
        cfg.replace(params={"stiffness": 1e8})
    with pytest.raises(ConfigError):
        Params().replace(mass=-1.0)


def test_true_wall_damping_is_set_by_its_ratio() -> None:
    import math

    p = Params.from_dict({"truth_damping_ratio": 0.3, "truth_stiffness": 4e4, "mass": 1.5})
    assert p.truth_damping == pytest.approx(2 * 0.3 * math.sqrt(4e4 * 1.5), rel=1e-15)
    assert "truth_damping" not in p.to_dict()  # derived, not a second parameter
    # an unstable true wall names the ratio and a stable bound for it
    with pytest.raises(ConfigError) as e:
        RunConfig.from_dict({"preset": "physical-like", "params": {"truth_damping_ratio": 20.0}})
    ((path, msg),) = e.value.errors
    assert path == "params.truth_damping_ratio" and "ζ <" in msg
    bound = float(msg.split("ζ < ")[1].split()[0])
    RunConfig.from_dict({"preset": "physical-like", "params": {"truth_damping_ratio": 0.99 * bound}})
    # a rigid truth ignores the true wall's damping
    RunConfig.from_dict({"params": {"truth_damping_ratio": 20.0}})


def test_guarded_approach_servo_must_be_stable() -> None:
    with pytest.raises(ConfigError) as e:
        RunConfig.from_dict({"preset": "physical-like", "params": {"velocity_gain": 2500.0}})
    ((path, msg),) = e.value.errors
    assert path == "params.velocity_gain" and "use gain < 2000 N·s/m" in msg
    RunConfig.from_dict({"preset": "physical-like", "params": {"velocity_gain": 1999.0}})
    RunConfig.from_dict({"params": {"velocity_gain": 2500.0}})  # not used by a constant force


def test_preset_params_are_complete_and_schema_shows_them() -> None:
    from csfilter.params import PRESET_DESCRIPTIONS, preset_params

    assert set(PRESET_DESCRIPTIONS) == set(PRESETS)
    for name, overrides in PRESETS.items():
        full = preset_params(name).to_dict()
        assert set(full) == {s.name for s in SCHEMA}
        assert all(full[k] == v for k, v in overrides.items())
    with pytest.raises(ConfigError, match="allowed: virtual, physical-like, physical-like-bouncing"):
        preset_params("real")


# --------------------------------------------------------------------------- hostile input
@pytest.mark.parametrize("preset", [[], {}, ["virtual"], {"virtual": 1}])
def test_unhashable_preset_is_a_config_error_naming_preset(preset: object) -> None:
    with pytest.raises(ConfigError) as e:
        RunConfig.from_dict({"preset": preset})
    assert [p for p, _ in e.value.errors] == ["preset"]
    assert "allowed: virtual, physical-like" in e.value.errors[0][1]


@pytest.mark.parametrize(
    ("data", "path"),
    [
        ({"seed": 10**400}, "seed"),
        ({"trials": -(10**400)}, "trials"),
        ({"params": {"mass": 10**400}}, "params.mass"),
        ({"params": {"steps": 10**400}}, "params.steps"),
        ({"params": {"force": -(10**5000)}}, "params.force"),
    ],
)
def test_integers_beyond_float_range_are_out_of_range_not_an_overflow(data: dict[str, object], path: str) -> None:
    with pytest.raises(ConfigError) as e:
        RunConfig.from_dict(data)
    ((p, msg),) = e.value.errors
    assert p == path and "digits" in msg and ("allowed range" in msg or "expected a whole number" in msg)
    assert len(msg) < 200  # the number is described, not printed in full


def test_big_integers_inside_the_range_are_exact() -> None:
    assert RunConfig.from_dict({"seed": 2**63 - 1}).seed == 2**63 - 1
    assert RunConfig.from_dict({"params": {"mass": 3, "steps": 7.0}}).params.mass == 3.0


def test_deeply_nested_values_are_described_without_recursing() -> None:
    deep: object = []
    for _ in range(100_000):  # far beyond Python's recursion limit: repr() of it would raise
        deep = [deep]
    with pytest.raises(ConfigError) as e:
        RunConfig.from_dict({"params": {"mass": deep}, "kalman": deep, "traces": deep, "filters": [deep]})
    msgs = dict(e.value.errors)
    assert msgs["params.mass"] == "expected a number, got a list of 1 item(s)"
    assert "a list of 1 item(s)" in msgs["kalman"] and "a list of 1 item(s)" in msgs["traces"]
    assert "expected a string, got a list of 1 item(s)" in msgs["filters[0]"]


def test_long_strings_are_cut_in_messages() -> None:
    with pytest.raises(ConfigError) as e:
        RunConfig.from_dict({"preset": "x" * 1_000_000})
    msg = e.value.errors[0][1]
    assert "(1000000 characters)" in msg and len(msg) < 200


def test_error_lists_are_capped_and_the_allowed_names_listed_once() -> None:
    from csfilter.params import MAX_ERRORS

    with pytest.raises(ConfigError) as e:
        RunConfig.from_dict({"params": {f"k{i}": 1 for i in range(90_000)}})
    errs = e.value.errors
    assert len(errs) == MAX_ERRORS and e.value.omitted == 90_000 - MAX_ERRORS
    assert [p for p, _ in errs] == [f"params.k{i}" for i in range(MAX_ERRORS)]
    listing = [m for _, m in errs if "mass, dt, steps" in m]
    assert len(listing) == 1 and errs[0][1].startswith("unknown parameter; allowed: mass, dt")
    assert all(m == "unknown parameter (the allowed names are listed with params.k0)" for _, m in errs[1:])
    assert str(e.value).endswith(f"and {90_000 - MAX_ERRORS} more problem(s) not listed")
    # the same for names in a list and for top-level fields
    with pytest.raises(ConfigError) as e:
        RunConfig.from_dict({"filters": ["ekf", "ukf"], "a": 1, "b": 2})
    msgs = dict(e.value.errors)
    assert sum("sir, nipf, nspf" in m for m in msgs.values()) == 1
    assert sum("preset, params, filters" in m for m in msgs.values()) == 1
    assert msgs["filters[1]"] == "unknown name 'ukf' (the allowed names are listed with filters[0])"


def test_a_string_is_not_a_list_of_filters() -> None:
    with pytest.raises(ConfigError) as e:
        RunConfig.from_dict({"filters": "nipf"})
    ((path, msg),) = e.value.errors
    assert path == "filters" and "expected a list of names, got the string 'nipf'" in msg and '["nipf"]' in msg
    with pytest.raises(ConfigError) as e:
        RunConfig.from_dict({"models": "rigid"})
    assert e.value.errors[0][0] == "models"
