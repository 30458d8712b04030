"""The parameter schema: every physical, sensor and filter parameter in one place.

Each field of :class:`Params` carries its own :class:`ParamSpec` (label, unit, default, allowed
range, group, help text, slider scale). Everything else is generated from it: the dashboard's
sliders, the REST validation and ``/api/schema``, the command-line flags and the docs.
:class:`RunConfig` adds what a run needs beyond the physics (filters, models, trials, seed,
traces) and is the one config format read by ``csfilter run``, ``POST /api/runs`` and exported
by the dashboard.

Validation happens here, at the boundary (``from_dict``); the objects are frozen afterwards.
Errors are collected, each with the path of the offending field, in a :class:`ConfigError`.
"""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

from .baselines import BASELINE_NAMES, BASELINES
from .resampling import SCHEME_NAMES
from .variants import DEFAULT_FILTERS, FILTER_NAMES, NAMES, WALL_MODES

__all__ = [
    "FILTER_NAMES",
    "MAP_METHODS",
    "MAP_PRIOR_KINDS",
    "MAX_ERRORS",
    "MODEL_NAMES",
    "PRESETS",
    "RUN_FIELDS",
    "SCHEMA",
    "TRACE_LEVELS",
    "WALL_MODES",
    "WORLD_NAMES",
    "ConfigError",
    "ParamSpec",
    "Params",
    "RunConfig",
    "RunField",
    "describe_value",
    "known_map_value",
    "preset_params",
    "prior_problems",
    "prior_support",
    "stability_problems",
    "world_problems",
]

Kind = Literal["float", "int", "choice"]

MODEL_NAMES: tuple[str, ...] = ("rigid", "compliant")
TRACE_LEVELS: tuple[str, ...] = ("none", "summary", "all")
RESAMPLING_SCHEMES = SCHEME_NAMES  # the resampling registry's names (a live view)


MAX_ERRORS = 50
"""At most this many problems are listed in a :class:`ConfigError`; the rest are counted."""
UNLISTED = ("", "")
"""Appended instead of a problem once :data:`MAX_ERRORS` are listed: counted, never formatted
(a body can hold a hundred thousand bad items; describing each would cost more than reading it)."""


class ConfigError(ValueError):
    """Invalid configuration. ``errors`` lists ``(path, message)`` pairs, path like ``params.mass``.

    Only the first :data:`MAX_ERRORS` problems are kept and ``omitted`` counts the others, so an
    answer to a body with thousands of bad keys stays small (its size does not grow with them).
    """

    def __init__(self, errors: Sequence[tuple[str, str]], omitted: int = 0):
        errors = list(errors)
        self.errors: list[tuple[str, str]] = errors[:MAX_ERRORS]
        self.omitted: int = omitted + max(0, len(errors) - MAX_ERRORS)
        text = "; ".join(f"{p}: {m}" if p else m for p, m in self.errors)
        if self.omitted:
            text += f"; and {self.omitted} more problem(s) not listed"
        super().__init__(text)


def describe_value(value: object, limit: int = 60) -> str:
    """A short description of any value for an error message, bounded in size and work.

    Strings and numbers are shown as Python writes them (cut to about ``limit`` characters, with
    their length); containers only by their size, never by recursing into them, so a value nested
    a thousand levels deep or an integer of a million digits costs no more than a small one.
    """
    if isinstance(value, bool) or value is None:
        return repr(value)
    if isinstance(value, int):
        digits = _digits(value)
        if digits <= limit:
            return repr(value)
        if digits > 4000:  # beyond Python's int-to-text limit: describe it, do not convert it
            return f"an integer of about {digits} digits"
        text = str(value)
        return f"{text[:20]}… (an integer of {digits} digits)"
    if isinstance(value, float):
        return repr(value)
    if isinstance(value, str):
        if len(value) <= limit:
            return repr(value)
        return f"{value[:limit]!r}… ({len(value)} characters)"
    if isinstance(value, Mapping):
        return f"an object with {len(value)} key(s)"
    if isinstance(value, (list, tuple)):
        return f"a list of {len(value)} item(s)"
    return f"a value of type {type(value).__name__}"


def _digits(value: int) -> int:
    """Decimal digits of ``|value|`` (exact below 4000 digits, else within one), without str()."""
    bits = abs(value).bit_length()
    if bits < 13_000:
        return len(str(abs(value)))
    return int(bits * 0.30102999566398120) + 1


class _Listed:
    """Names an allowed list in the first error of its kind only; later ones point back to it.

    A body with 90 000 unknown keys would otherwise repeat the list of known names 90 000 times.
    """

    def __init__(self, what: str, allowed: Sequence[str]):
        self.what = what
        self.allowed = allowed
        self.first: str | None = None

    def __call__(self, path: str, detail: str = "") -> str:
        if self.first is None:
            self.first = path
            return f"{self.what}{detail}; allowed: {', '.join(self.allowed)}"
        return f"{self.what}{detail} (the allowed names are listed with {self.first or 'the first such error'})"


@dataclass(frozen=True)
class ParamSpec:
    """Declaration of one parameter: what it means, its unit and what values are allowed."""

    name: str
    label: str
    unit: str
    default: float | int | str
    kind: Kind
    group: str
    help: str
    lo: float | None = None
    hi: float | None = None
    choices: Sequence[str] = ()
    scale: Literal["linear", "log"] = "linear"
    step: float | None = None

    def to_dict(self) -> dict[str, Any]:
        # Not dataclasses.asdict: it deep-copies ``choices``, which for resampling is a live view
        # of the registry (numba dispatchers), and two threads copying one dispatcher race.
        d = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        d["choices"] = list(self.choices)
        return d

    def check(self, value: object) -> tuple[float | int | str | None, str | None]:
        """Return ``(coerced value, None)`` or ``(None, message)`` saying what is allowed."""
        if self.kind == "choice":
            if isinstance(value, str) and value in self.choices:
                return value, None
            return None, f"got {describe_value(value)}; allowed: {', '.join(self.choices)}"
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            what = describe_value(value)
            if isinstance(value, (bool, str)) or value is None:
                what = f"{type(value).__name__} {what}"
            return None, f"expected a number, got {what}"
        if isinstance(value, float) and not math.isfinite(value):
            return None, f"got {value!r}; must be a finite number"
        number: float | int
        if self.kind == "int":
            if isinstance(value, float) and not value.is_integer():
                return None, f"got {value!r}; must be a whole number"
            number = int(value)
        else:
            # an int too large for a float (≥ 1e309) is out of every range; compare it exactly
            number = float(value) if isinstance(value, float) or _digits(value) <= 300 else value
        if (self.lo is not None and number < self.lo) or (self.hi is not None and number > self.hi):
            unit = f" {self.unit}" if self.unit else ""
            shown = (
                f"{number:g}{unit}" if isinstance(number, float) or _digits(number) <= 300 else describe_value(number)
            )
            return None, f"got {shown}; allowed range is [{self.lo:g}, {self.hi:g}]{unit}"
        return number, None


def _p(
    default: float | int | str,
    label: str,
    unit: str,
    group: str,
    help: str,
    lo: float | None = None,
    hi: float | None = None,
    *,
    kind: Kind | None = None,
    choices: Sequence[str] = (),
    scale: Literal["linear", "log"] = "linear",
    step: float | None = None,
) -> Any:
    """A dataclass field whose metadata is its :class:`ParamSpec` (the name is filled in later)."""
    if kind is None:
        kind = "choice" if choices else ("int" if isinstance(default, int) else "float")
    spec = ParamSpec("", label, unit, default, kind, group, help, lo, hi, choices, scale, step)
    return field(default=default, metadata={"spec": spec})


_DEFAULT_MASS = 2.0
_DEFAULT_K = 1.0e4
_DEFAULT_TRUE_K = 1.0e5
# Damping ratio 0.7: C = 2 * 0.7 * sqrt(K m) (docs/design.md section 3).
_DEFAULT_C = round(2 * 0.7 * math.sqrt(_DEFAULT_K * _DEFAULT_MASS), 1)
_DEFAULT_ZETA = 0.7
# The filters' F/T error model: NIPF's input noise, FSPF's F/T likelihood width and its prior
# force spread were once one parameter σ_ε; each is its own now and they share this default.
_DEFAULT_FT_ERROR = 0.5
FORCE_PROFILES: tuple[str, ...] = ("constant", "guarded", "guarded-approach")
PJPF_DISTANCES: tuple[str, ...] = ("spring", "gap")
# What the filters take the F/T reading to be (ft_model), and what the simulated sensor measures
# (ft_measures; "world": each world's own sensor, see the README's sensor-model section).
FT_MODELS: tuple[str, ...] = ("applied", "contact")
FT_MEASURES: tuple[str, ...] = ("world", "applied", "contact")

SCENARIO, FORCE, SENSORS, NOISE, CONTACT, MAP, PARTICLES = (
    "Palm and wall",
    "Applied force",
    "Sensors",
    "Filter noise",
    "Filter contact model",
    "Wall estimation (map)",
    "Particles and metrics",
)
# --- the truth engines beside the closed-form block (csfilter.worlds) and their parameters ---
WORLD_NAMES: tuple[str, ...] = ("closed-form", "mujoco-arm", "mujoco-foot", "mujoco-table")
SOLREF_FORMATS: tuple[str, ...] = ("standard", "direct")
MJ_SERVOS: tuple[str, ...] = ("position", "velocity")
WORLD = "MuJoCo world"
PRIOR_KINDS: tuple[str, ...] = ("normal", "uniform")
MAP_PRIOR_KINDS: tuple[str, ...] = ("known", *PRIOR_KINDS)
# The wall's prior may also be soft-uniform: flat on [lo, hi] with normal tails of std beyond each
# end (no hard edge: every wall has some prior mass).
WALL_PRIOR_KINDS: tuple[str, ...] = (*PRIOR_KINDS, "soft-uniform")
# Whether the estimated wall is static, follows a random walk (wall_walk_std), or both are run and
# the one with the higher model evidence is kept (auto).
WALL_MOTIONS: tuple[str, ...] = ("static", "random_walk", "auto")
MAP_METHODS: tuple[str, ...] = ("resample-move", "liu-west", "naive")
# A normal prior on K or C is truncated to mean ± this many std (and to ≥ 0): a bounded support
# whose upper end is checked for stability, like a uniform range.
PRIOR_TRUNCATION_SIGMAS = 5.0


@dataclass(frozen=True)
class Params:
    """All parameters of a scenario and of the filters run on it (SI units throughout)."""

    # --- the simulated world (ground truth) ---
    mass: float = _p(
        _DEFAULT_MASS, "Palm mass m", "kg", SCENARIO, "Mass of the palm (block).", 0.01, 1000.0, scale="log"
    )
    dt: float = _p(
        0.002,
        "Time step h",
        "s",
        SCENARIO,
        "Control/filter period; 0.002 s is a 500 Hz robot loop.",
        1e-5,
        0.1,
        scale="log",
    )
    steps: int = _p(500, "Steps", "", SCENARIO, "Number of time steps simulated and filtered.", 1, 1_000_000, step=1)
    wall: float = _p(
        0.05,
        "Wall position x_w",
        "m",
        SCENARIO,
        "Position of the wall; the palm moves toward +x.",
        -10.0,
        10.0,
        step=0.001,
    )
    x0: float = _p(
        0.0, "Initial position x0", "m", SCENARIO, "True start position of the palm.", -10.0, 10.0, step=0.001
    )
    v0: float = _p(
        0.0,
        "Initial velocity v0",
        "m/s",
        SCENARIO,
        "True start velocity of the palm (the filters' prior mean is prior_vel_mean, not this).",
        -10.0,
        10.0,
        step=0.01,
    )
    truth_model: str = _p(
        "rigid",
        "True contact model",
        "",
        SCENARIO,
        "How the simulated world resolves contact (the filters do not know this).",
        choices=MODEL_NAMES,
    )
    truth_stiffness: float = _p(
        _DEFAULT_TRUE_K,
        "True stiffness",
        "N/m",
        SCENARIO,
        "Wall stiffness of a compliant truth.",
        1.0,
        1e9,
        scale="log",
    )
    truth_damping_ratio: float = _p(
        _DEFAULT_ZETA,
        "True damping ratio ζ",
        "",
        SCENARIO,
        "Damping ratio of a compliant truth's wall: its damping is C = 2ζ√(K·m) with the true stiffness K.",
        0.0,
        100.0,
        step=0.05,
    )
    friction: float = _p(
        0.0,
        "Friction",
        "N",
        SCENARIO,
        "Coulomb friction on the true palm, unknown to the filters.",
        0.0,
        1000.0,
        step=0.01,
    )
    # --- the applied force ---
    force_profile: str = _p(
        "constant",
        "Force profile",
        "",
        FORCE,
        "constant: u = force. guarded: ramp the force to force, then hold_force once the palm touches the wall (on a stiff wall it hits fast and bounces). guarded-approach: a velocity servo drives the palm at approach_speed (|u| ≤ force), then holds hold_force once it touches the wall.",
        choices=FORCE_PROFILES,
    )
    force: float = _p(
        2.0,
        "Applied force u",
        "N",
        FORCE,
        "Force pushing the palm toward the wall (guarded-approach: the most force the velocity servo applies).",
        -1000.0,
        1000.0,
        step=0.1,
    )
    ramp_time: float = _p(
        0.1, "Ramp time", "s", FORCE, "Guarded move: time to ramp the force from 0.", 0.0, 100.0, step=0.01
    )
    hold_force: float = _p(
        1.0, "Hold force", "N", FORCE, "Guarded move: force held after contact is sensed.", -1000.0, 1000.0, step=0.1
    )
    approach_speed: float = _p(
        0.05,
        "Approach speed",
        "m/s",
        FORCE,
        "Guarded approach: the velocity the servo drives the palm toward the wall at, until contact.",
        -10.0,
        10.0,
        step=0.005,
    )
    velocity_gain: float = _p(
        40.0,
        "Velocity gain",
        "N·s/m",
        FORCE,
        "Guarded approach: u = gain·(approach_speed − v), limited to ±force; m/gain is the servo's time constant.",
        0.0,
        1e6,
        scale="log",
    )
    # --- sensors (truth side) ---
    obs_noise: float = _p(
        5e-4,
        "Position noise σ_o",
        "m",
        SENSORS,
        "Std of the position observation noise (also the filters' likelihood width).",
        1e-7,
        1.0,
        scale="log",
    )
    ft_noise: float = _p(
        0.1, "F/T noise σ_ft", "N", SENSORS, "Std of the zero-mean F/T sensor noise.", 0.0, 100.0, step=0.01
    )
    ft_bias: float = _p(
        0.0,
        "F/T bias",
        "N",
        SENSORS,
        "Constant F/T sensor offset; non-zero makes the noise non-zero-mean.",
        -100.0,
        100.0,
        step=0.05,
    )
    ft_measures: str = _p(
        "world",
        "F/T sensor measures",
        "",
        SENSORS,
        "What the simulated F/T sensor measures: the applied force u (applied: a wrist sensor between arm and "
        "palm), the contact force λ the wall or ground exerts (contact: a foot or fingertip sensor; reading row k "
        "holds λ over the step k → k+1), or the world's own sensor (world: the closed-form block and the palm "
        "worlds the applied force, mujoco-foot the ground reaction).",
        choices=FT_MEASURES,
    )
    # --- sensor realism, for every truth engine (csfilter.sensors; 0 turns each off) ---
    ft_drift: float = _p(
        0.0,
        "F/T bias drift σ_b",
        "N/√s",
        SENSORS,
        "The F/T bias wanders from ft_bias as a random walk: after t seconds it has moved by N(0, σ_b²·t). "
        "0: a constant bias.",
        0.0,
        100.0,
        step=0.01,
    )
    ft_resolution: float = _p(
        0.0,
        "F/T resolution",
        "N",
        SENSORS,
        "Quantisation step of the F/T reading: each reading is rounded to the nearest multiple (0: none; "
        "a WAM-class F/T resolves 0.05–0.08 N).",
        0.0,
        100.0,
        step=0.01,
    )
    obs_resolution: float = _p(
        0.0,
        "Position resolution",
        "m",
        SENSORS,
        "Quantisation step of the position observation: each is rounded to the nearest multiple (0: none).",
        0.0,
        1.0,
        step=1e-5,
    )
    ft_latency: int = _p(
        0,
        "F/T latency",
        "steps",
        SENSORS,
        "Row k delivers the F/T reading measured at row k − n (the rows before the first one arrives hold it).",
        0,
        1000,
        step=1,
    )
    obs_latency: int = _p(
        0,
        "Position latency",
        "steps",
        SENSORS,
        "Row k delivers the position measured at row k − n (the rows before the first one arrives hold it).",
        0,
        1000,
        step=1,
    )
    dropout: float = _p(
        0.0,
        "Sample dropout",
        "",
        SENSORS,
        "Probability that a row's sensor packet is lost (each row after the first, independently); the "
        "driver then repeats the last delivered position and F/T reading.",
        0.0,
        0.9,
        step=0.01,
    )
    # --- the MuJoCo worlds (csfilter.worlds): which engine simulates the truth, and its physics ---
    world: str = _p(
        "closed-form",
        "Truth engine",
        "",
        WORLD,
        "What simulates the truth. closed-form: the block of the paper (rigid or compliant wall, the force "
        "profiles above). MuJoCo worlds, where x is along the contact normal: mujoco-arm, a palm on a wrist F/T "
        "sensor carried against the wall by a servoed arm (the sensor sees the force between arm and palm); "
        "mujoco-foot, a foot on a sprung leg that drops onto a ground that settles, stands, pushes off and lands "
        "again (x = −height of the sole, the sensor sees the ground reaction force); mujoco-table, a palm pushed "
        "along a table (with friction) into the wall by the force profile above.",
        choices=WORLD_NAMES,
    )
    mj_timestep: float = _p(
        0.0005,
        "MuJoCo timestep",
        "s",
        WORLD,
        "MuJoCo's opt.timestep; it must divide the time step h (h/timestep whole substeps per row).",
        1e-6,
        0.01,
        scale="log",
    )
    mj_solref: str = _p(
        "standard",
        "solref format",
        "",
        WORLD,
        "The contact's solref: standard (timeconst, dampratio) or direct (−stiffness, −damping), MuJoCo's two formats.",
        choices=SOLREF_FORMATS,
    )
    mj_timeconst: float = _p(
        0.02,
        "solref timeconst",
        "s",
        WORLD,
        "Standard solref[0]: the time constant of the contact's reference spring (MuJoCo's default 0.02; "
        "at least 2 × the MuJoCo timestep).",
        1e-6,
        10.0,
        scale="log",
    )
    mj_dampratio: float = _p(
        1.0,
        "solref dampratio",
        "",
        WORLD,
        "Standard solref[1]: the damping ratio of the reference spring (1: critical).",
        0.01,
        100.0,
        scale="log",
    )
    mj_stiffness: float = _p(
        1e4,
        "solref stiffness",
        "N/m/kg",
        WORLD,
        "Direct solref[0] = −stiffness: MuJoCo's mass-normalised contact stiffness (with a constant "
        "impedance d ≪ 1 the wall is a spring of K = stiffness × the contact's effective mass).",
        1.0,
        1e10,
        scale="log",
    )
    mj_damping: float = _p(
        100.0,
        "solref damping",
        "N·s/m/kg",
        WORLD,
        "Direct solref[1] = −damping: MuJoCo's mass-normalised contact damping (C = damping × the effective mass).",
        0.0,
        1e7,
        step=1.0,
    )
    mj_solimp_d0: float = _p(
        0.9,
        "solimp d0",
        "",
        WORLD,
        "solimp[0]: the contact's impedance at zero penetration (MuJoCo's default 0.9).",
        0.0001,
        0.9999,
        step=0.01,
    )
    mj_solimp_dwidth: float = _p(
        0.95,
        "solimp dwidth",
        "",
        WORLD,
        "solimp[1]: the impedance at a penetration of solimp width and beyond (MuJoCo's default 0.95).",
        0.0001,
        0.9999,
        step=0.01,
    )
    mj_solimp_width: float = _p(
        0.001,
        "solimp width",
        "m",
        WORLD,
        "solimp[2]: the penetration over which the impedance goes from d0 to dwidth.",
        1e-9,
        1.0,
        scale="log",
    )
    mj_solimp_midpoint: float = _p(
        0.5, "solimp midpoint", "", WORLD, "solimp[3]: the midpoint of the impedance's sigmoid.", 0.0, 1.0, step=0.05
    )
    mj_solimp_power: float = _p(
        2.0, "solimp power", "", WORLD, "solimp[4]: the power of the impedance's sigmoid (1: linear).", 1.0, 10.0
    )
    mj_contact_threshold: float = _p(
        0.01,
        "Contact force threshold",
        "N",
        WORLD,
        "A MuJoCo world's row is in contact when the mean normal force of its step exceeds this.",
        0.0,
        100.0,
        scale="linear",
        step=0.001,
    )
    mj_jitter: float = _p(
        0.1,
        "Trial jitter",
        "",
        WORLD,
        "Each trial draws its own physics from its own random stream: the start gap, the approach speed (arm) "
        "or pushing force and friction (table), the drop height, push-off time and ground settle rate (foot), "
        "each uniform within ± this fraction of its value. 0: every trial has the same physics.",
        0.0,
        0.5,
        step=0.01,
    )
    mj_arm_mass: float = _p(
        4.0,
        "Arm mass",
        "kg",
        WORLD,
        "mujoco-arm: the moving mass behind the wrist sensor (the palm's is Palm mass m).",
        0.01,
        1000.0,
        scale="log",
    )
    mj_servo: str = _p(
        "position",
        "Arm servo",
        "",
        WORLD,
        "mujoco-arm: position, a PD servo tracks a reference moving at the arm speed that stops press depth "
        "beyond the wall (it presses with kp × press depth); velocity, a velocity servo kv·(speed − v) "
        "(it presses with min(kv × speed, force limit)).",
        choices=MJ_SERVOS,
    )
    mj_speed: float = _p(
        0.05, "Arm speed", "m/s", WORLD, "mujoco-arm: the commanded approach speed.", 1e-4, 10.0, scale="log"
    )
    mj_kp: float = _p(
        500.0, "Servo kp", "N/m", WORLD, "mujoco-arm, position servo: its stiffness.", 0.0, 1e7, scale="linear"
    )
    mj_kv: float = _p(
        60.0, "Servo kv", "N·s/m", WORLD, "mujoco-arm: the servo's velocity gain.", 0.0, 1e6, scale="linear"
    )
    mj_press_depth: float = _p(
        0.004,
        "Press depth",
        "m",
        WORLD,
        "mujoco-arm, position servo: how far beyond the wall the reference stops.",
        0.0,
        1.0,
        step=0.0005,
    )
    mj_force_limit: float = _p(
        10.0, "Servo force limit", "N", WORLD, "mujoco-arm: the servo's force is limited to ± this.", 0.01, 1e5
    )
    mj_body_mass: float = _p(
        2.0,
        "Body mass",
        "kg",
        WORLD,
        "mujoco-foot: the mass carried by the leg (the foot's is Palm mass m).",
        0.01,
        1000.0,
        scale="log",
    )
    mj_leg_stiffness: float = _p(
        1000.0, "Leg stiffness", "N/m", WORLD, "mujoco-foot: the leg's spring.", 1.0, 1e7, scale="log"
    )
    mj_leg_damping: float = _p(40.0, "Leg damping", "N·s/m", WORLD, "mujoco-foot: the leg's damper.", 0.0, 1e5)
    mj_pushoff_time: float = _p(
        0.6, "Push-off time", "s", WORLD, "mujoco-foot: when the leg pushes off.", 0.0, 1000.0, step=0.01
    )
    mj_pushoff_force: float = _p(
        80.0,
        "Push-off force",
        "N",
        WORLD,
        "mujoco-foot: the leg's actuator force during the push-off (0: no push-off).",
        0.0,
        1e4,
    )
    mj_pushoff_duration: float = _p(
        0.06, "Push-off duration", "s", WORLD, "mujoco-foot: how long the leg pushes.", 0.0, 100.0, step=0.01
    )
    mj_settle: float = _p(
        0.003,
        "Ground settle depth",
        "m",
        WORLD,
        "mujoco-foot: how far the ground's surface can sink under load (its travel); it stays where it sank.",
        0.0,
        0.1,
        step=0.0005,
    )
    mj_ground_yield: float = _p(
        10.0,
        "Ground yield force",
        "N",
        WORLD,
        "mujoco-foot: the load below which the ground does not sink (its frictionloss).",
        0.0,
        1e5,
    )
    mj_ground_damping: float = _p(
        2000.0,
        "Ground settle damping",
        "N·s/m",
        WORLD,
        "mujoco-foot: the ground sinks at (load − yield force) / this.",
        1.0,
        1e8,
        scale="log",
    )
    mj_friction: float = _p(
        0.05,
        "Table friction μ",
        "",
        WORLD,
        "mujoco-table: the friction coefficient between palm and table (friction force μ·m·g against the motion).",
        0.0,
        10.0,
        step=0.01,
    )
    # --- filter noise models (eqs. 10-12) ---
    input_noise: float = _p(
        _DEFAULT_FT_ERROR,
        "Input noise σ_ε",
        "N",
        NOISE,
        "NIPF: std of the Gaussian noise added to the F/T reading (eq. 10); also the Kalman filter's process noise.",
        1e-6,
        100.0,
        step=0.01,
    )
    state_noise_pos: float = _p(
        1e-4, "State noise σ_x", "m", NOISE, "NSPF/PJPF: position noise added each step.", 0.0, 1.0, scale="log"
    )
    state_noise_vel: float = _p(
        1e-2, "State noise σ_v", "m/s", NOISE, "NSPF/PJPF: velocity noise added each step.", 0.0, 10.0, scale="log"
    )
    force_walk_noise: float = _p(
        0.05,
        "Force walk σ_w",
        "N",
        NOISE,
        "FSPF: std of the applied-force random walk per step (eq. 12).",
        0.0,
        100.0,
        step=0.01,
    )
    ft_likelihood_width: float = _p(
        _DEFAULT_FT_ERROR,
        "F/T likelihood σ_r",
        "N",
        NOISE,
        "FSPF: std of the F/T likelihood N(r; u, σ_r) weighting each particle's force state u by the reading r.",
        1e-6,
        100.0,
        step=0.01,
    )
    ft_model: str = _p(
        "applied",
        "F/T sensor model",
        "",
        NOISE,
        "What the filters take the F/T reading r to be. applied (the paper's model): the applied force, the "
        "input u = r − b. contact: the contact force λ the wall exerts (a foot or fingertip sensor); the input u is "
        "the known applied force (a simulated world's commanded force, a log's input column, else 0) and every "
        "filter weighs its particles by N(r − b; λ, σ_r). b: the F/T bias (0 unless estimated, ft_bias_prior).",
        choices=FT_MODELS,
    )
    init_force_spread: float = _p(
        _DEFAULT_FT_ERROR,
        "Prior σ_u0",
        "N",
        NOISE,
        "FSPF: spread of the initial force states around the first F/T reading.",
        0.0,
        100.0,
        step=0.01,
    )
    projection_width: float = _p(
        1e-4,
        "Projection width",
        "m",
        NOISE,
        "PJPF: width w of the weight exp(-d²/2w²) on the distance d to the contact constraint.",
        1e-9,
        1.0,
        scale="log",
    )
    pjpf_distance: str = _p(
        "spring",
        "PJPF distance",
        "",
        NOISE,
        "PJPF with the compliant model: the gap in the distance d is measured from the penetration the spring explains, Ψ + λ/K (spring), or directly, Ψ = x_w − x (gap). The rigid model always uses Ψ.",
        choices=PJPF_DISTANCES,
    )
    init_pos_spread: float = _p(
        1e-3,
        "Prior σ_x0",
        "m",
        NOISE,
        "Spread of the initial particles around the first observation.",
        0.0,
        1.0,
        scale="log",
    )
    prior_vel_mean: float = _p(
        0.0,
        "Prior mean v̄0",
        "m/s",
        NOISE,
        "The filters' (and the Kalman filter's) prior mean velocity: what they believe, not the true v0.",
        -10.0,
        10.0,
        step=0.01,
    )
    init_vel_spread: float = _p(
        1e-2,
        "Prior σ_v0",
        "m/s",
        NOISE,
        "Spread of the initial particle velocities around the prior mean v̄0.",
        0.0,
        10.0,
        scale="log",
    )
    # --- the filters' compliant contact model ---
    stiffness: float = _p(
        _DEFAULT_K,
        "Stiffness K",
        "N/m",
        CONTACT,
        "Contact stiffness of the filters' compliant model (eq. 9).",
        1.0,
        1e9,
        scale="log",
    )
    damping: float = _p(
        _DEFAULT_C,
        "Damping C",
        "N·s/m",
        CONTACT,
        "Contact damping of the filters' compliant model (eq. 9).",
        0.0,
        1e7,
        step=1.0,
    )
    # --- the map: priors of the wall (and K, C) when the wall is estimated (RunConfig.wall) ---
    wall_prior: str = _p(
        "normal",
        "Wall prior",
        "",
        MAP,
        "Prior of the wall position x_w when it is estimated: normal (mean, std), uniform (lo, hi), or soft-uniform: flat on (lo, hi) with normal tails of std beyond each end, so that no wall is excluded.",
        choices=WALL_PRIOR_KINDS,
    )
    wall_prior_mean: float = _p(
        0.05,
        "Wall prior mean",
        "m",
        MAP,
        "Mean of a normal wall prior: your best guess of x_w.",
        -10.0,
        10.0,
        step=0.001,
    )
    wall_prior_std: float = _p(
        0.005,
        "Wall prior std",
        "m",
        MAP,
        "Std of a normal wall prior: how far off the guess may be; of a soft-uniform one, its tails' width.",
        1e-6,
        10.0,
        scale="log",
    )
    wall_prior_lo: float = _p(
        0.03, "Wall prior low", "m", MAP, "Lower end of a uniform wall prior.", -10.0, 10.0, step=0.001
    )
    wall_prior_hi: float = _p(
        0.07, "Wall prior high", "m", MAP, "Upper end of a uniform wall prior.", -10.0, 10.0, step=0.001
    )
    wall_motion: str = _p(
        "static",
        "Wall motion",
        "",
        MAP,
        "Estimated wall: static (it never moves), random_walk (it may move: each particle's wall follows a random walk of Wall walk std, e.g. a ground that settles), or auto (both are run on the same random numbers and the one with the higher model evidence, the filter's marginal likelihood of the data, is kept, per trial; the result reports both evidences and the choice).",
        choices=WALL_MOTIONS,
    )
    wall_walk_std: float = _p(
        0.005,
        "Wall walk std",
        "m/√s",
        MAP,
        "A moving wall's random walk: its std grows by this over a second (per step: this × sqrt(dt)).",
        1e-7,
        10.0,
        scale="log",
    )
    stiffness_prior: str = _p(
        "known",
        "Stiffness prior",
        "",
        MAP,
        "Compliant model, estimated wall: known (use Stiffness K), or estimate K with a normal (mean, std; truncated to ±5 std and ≥ 0) or uniform (lo, hi) prior.",
        choices=MAP_PRIOR_KINDS,
    )
    stiffness_prior_mean: float = _p(
        _DEFAULT_K, "Stiffness prior mean", "N/m", MAP, "Mean of a normal prior on K.", 1.0, 1e9, scale="log"
    )
    stiffness_prior_std: float = _p(
        _DEFAULT_K / 2, "Stiffness prior std", "N/m", MAP, "Std of a normal prior on K.", 1e-3, 1e9, scale="log"
    )
    stiffness_prior_lo: float = _p(
        2e3, "Stiffness prior low", "N/m", MAP, "Lower end of a uniform prior on K.", 1.0, 1e9, scale="log"
    )
    stiffness_prior_hi: float = _p(
        2e5, "Stiffness prior high", "N/m", MAP, "Upper end of a uniform prior on K.", 1.0, 1e9, scale="log"
    )
    damping_prior: str = _p(
        "known",
        "Damping prior",
        "",
        MAP,
        "Compliant model, estimated wall: known (use Damping C), or estimate C with a normal (mean, std; truncated to ±5 std and ≥ 0) or uniform (lo, hi) prior.",
        choices=MAP_PRIOR_KINDS,
    )
    damping_prior_mean: float = _p(
        _DEFAULT_C, "Damping prior mean", "N·s/m", MAP, "Mean of a normal prior on C.", 0.0, 1e7, step=1.0
    )
    damping_prior_std: float = _p(
        100.0, "Damping prior std", "N·s/m", MAP, "Std of a normal prior on C.", 1e-3, 1e7, scale="log"
    )
    damping_prior_lo: float = _p(
        0.0, "Damping prior low", "N·s/m", MAP, "Lower end of a uniform prior on C.", 0.0, 1e7, step=1.0
    )
    damping_prior_hi: float = _p(
        1000.0, "Damping prior high", "N·s/m", MAP, "Upper end of a uniform prior on C.", 0.0, 1e7, step=1.0
    )
    ft_bias_prior: str = _p(
        "known",
        "F/T bias prior",
        "",
        MAP,
        "Estimated wall: known (the filters' sensor is unbiased, b = 0), or estimate the F/T bias b with a normal "
        "(mean, std) or uniform (lo, hi) prior; the filters subtract each particle's b from the reading.",
        choices=MAP_PRIOR_KINDS,
    )
    ft_bias_prior_mean: float = _p(
        0.0, "F/T bias prior mean", "N", MAP, "Mean of a normal prior on the F/T bias.", -100.0, 100.0, step=0.05
    )
    ft_bias_prior_std: float = _p(
        2.0, "F/T bias prior std", "N", MAP, "Std of a normal prior on the F/T bias.", 1e-6, 100.0, scale="log"
    )
    ft_bias_prior_lo: float = _p(
        -5.0, "F/T bias prior low", "N", MAP, "Lower end of a uniform prior on the F/T bias.", -100.0, 100.0, step=0.05
    )
    ft_bias_prior_hi: float = _p(
        5.0, "F/T bias prior high", "N", MAP, "Upper end of a uniform prior on the F/T bias.", -100.0, 100.0, step=0.05
    )
    map_method: str = _p(
        "resample-move",
        "Map estimator",
        "",
        MAP,
        "How the parameters move after each resampling so that copies do not collapse. resample-move: a particle that has not touched its wall redraws it from its exact conditional (the prior beyond where its palm has been), one that has touched takes the Liu–West kernel; liu-west: the Liu–West kernel for every particle; naive: copies only (the augmented-state filter, which collapses).",
        choices=MAP_METHODS,
    )
    map_discount: float = _p(
        0.98,
        "Liu–West discount δ",
        "",
        MAP,
        "Discount factor δ of the Liu–West kernel: shrinkage a = (3δ − 1)/(2δ), jitter h² = 1 − a² of the parameter variance. 1: no jitter.",
        0.8,
        1.0,
        step=0.005,
    )
    map_replicas: int = _p(
        1,
        "Map replicas M",
        "",
        MAP,
        "Independent filters of N particles each run per filter and model with the wall estimated. M > 1 reports their pooled map posterior, whose interval carries the estimate's own Monte-Carlo error (the replicas' spread): calibrated at 150 particles, at M× the cost. 1: one filter and its own posterior.",
        1,
        16,
        step=1,
    )
    # --- particles, resampling, metrics ---
    particles: int = _p(
        150,
        "Particles N",
        "",
        PARTICLES,
        "Particles per filter (the paper uses 150).",
        1,
        10_000_000,
        scale="log",
        step=1,
    )
    resampling: str = _p("systematic", "Resampling", "", PARTICLES, "Resampling scheme.", choices=RESAMPLING_SCHEMES)
    ess_threshold: float = _p(
        0.5,
        "ESS threshold",
        "× N",
        PARTICLES,
        "Resample when ESS < threshold × N (0: never, 1: every step).",
        0.0,
        1.0,
        step=0.05,
    )
    contact_tolerance: float = _p(
        1e-6,
        "Contact tolerance ε",
        "m",
        PARTICLES,
        "A particle is in contact when its contact force λ > 0 or its gap Ψ ≤ ε.",
        0.0,
        0.1,
        scale="log",
    )
    confidence_threshold: float = _p(
        0.5,
        "Detection threshold",
        "",
        PARTICLES,
        "Contact confidence above which contact counts as detected (metrics).",
        0.0,
        1.0,
        step=0.05,
    )
    event_window: float = _p(
        0.010,
        "Event window",
        "s",
        PARTICLES,
        "Tolerance of the event metrics: a true touch-down or lift-off is detected when the confidence crosses the threshold the same way within ± this window; an alarm within it before the onset is no false alarm.",
        0.0,
        10.0,
        step=0.001,
    )
    map_converge_width: float = _p(
        1e-3,
        "Map converged width",
        "m",
        PARTICLES,
        "Estimated wall: the map has converged once its 90 % interval is narrower than this and holds the true wall (metrics).",
        1e-7,
        1.0,
        scale="log",
    )

    # ------------------------------------------------------------------ API
    @classmethod
    def from_dict(cls, data: Mapping[str, Any], *, base: Params | None = None, path: str = "params") -> Params:
        """Validate ``data`` (a partial mapping) over ``base`` (default: the defaults)."""
        if not isinstance(data, Mapping):
            raise ConfigError([(path, f"expected an object, got {type(data).__name__}")])
        errors: list[tuple[str, str]] = []
        values = dataclasses.asdict(base) if base is not None else {}
        specs = _SPECS_BY_NAME
        unknown = _Listed("unknown parameter", list(specs))
        for key, raw in data.items():
            spec = specs.get(key) if isinstance(key, str) else None
            if spec is not None:
                value, msg = spec.check(raw)
                if msg is None:
                    values[key] = value
                    continue
            if len(errors) >= MAX_ERRORS:
                errors.append(UNLISTED)
            elif spec is None:
                errors.append((f"{path}.{key}", unknown(f"{path}.{key}")))
            else:
                errors.append((f"{path}.{key}", msg or ""))
        if errors:
            raise ConfigError(errors)
        params = cls(**values)
        problems = stability_problems(params) + prior_problems(params) + world_problems(params)
        if problems:
            raise ConfigError([(f"{path}.{k}", m) for k, m in problems])
        return params

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    def replace(self, **changes: Any) -> Params:
        """A validated copy with ``changes`` applied."""
        return Params.from_dict(changes, base=self)

    def spec(self, name: str) -> ParamSpec:
        return _SPECS_BY_NAME[name]

    @property
    def truth_damping(self) -> float:
        """Damping of a compliant truth's wall, C = 2ζ√(K·m), N·s/m (derived, not a parameter)."""
        return 2.0 * self.truth_damping_ratio * math.sqrt(self.truth_stiffness * self.mass)


def _schema() -> tuple[ParamSpec, ...]:
    out = []
    for f in dataclasses.fields(Params):
        spec: ParamSpec = f.metadata["spec"]
        out.append(dataclasses.replace(spec, name=f.name))
    return tuple(out)


SCHEMA: tuple[ParamSpec, ...] = _schema()
_SPECS_BY_NAME = {s.name: s for s in SCHEMA}


def stability_problems(p: Params) -> list[tuple[str, str]]:
    """Explicit-stepping stability of the compliant model, for the filters' and the true wall.

    The penetration obeys δ⁺ = (2 − a − b)·δ − (1 − b)·δ⁻ with a = h²K/m, b = hC/m, whose roots
    lie inside the unit circle iff b < 2 and a + 2b < 4 (Jury's test; a > 0 always). b = 0
    (no damping) is marginally stable: the palm bounces without losing energy, which is allowed.
    Returns ``(field, message)`` pairs, empty when both walls are stable.
    """
    out: list[tuple[str, str]] = []
    h, m = p.dt, p.mass
    for k_name, c_name, who in (
        ("stiffness", "damping", "filters' compliant model"),
        ("truth_stiffness", "truth_damping_ratio", "true compliant wall"),
    ):
        truth = who.startswith("true")
        if truth and p.truth_model != "compliant":
            continue
        k = getattr(p, k_name)
        c = p.truth_damping if truth else p.damping
        # the true wall's damping is set by its ratio ζ: C = 2ζ√(K·m), so c_per converts C to ζ
        c_per = 1.0 / (2.0 * math.sqrt(k * m)) if truth else 1.0
        c_unit = "" if truth else " N·s/m"
        c_sym = "ζ" if truth else "C"
        a, b = h * h * k / m, h * c / m
        if b >= 2.0:
            # b < 2 follows from a + 2b < 4 when a > 0: suggest the bound that meets both
            c_max = (4.0 - a) * m / (2.0 * h) if a < 4.0 else 2.0 * m / h
            out.append(
                (
                    c_name,
                    f"{who} is unstable with explicit stepping: hC/m = {b:.3g} must be < 2; "
                    f"with h = {h:g} s and m = {m:g} kg use {c_sym} < {c_max * c_per:.4g}{c_unit}",
                )
            )
        elif a + 2.0 * b >= 4.0:
            k_max = (4.0 - 2.0 * b) * m / (h * h)
            c_max = (4.0 - a) * m / (2.0 * h)
            hint = f"use K < {k_max:.4g} N/m" + (f" or {c_sym} < {c_max * c_per:.4g}{c_unit}" if c_max > 0 else "")
            out.append(
                (
                    k_name,
                    f"{who} is unstable with explicit stepping: h²K/m + 2hC/m = {a + 2 * b:.3g} "
                    f"must be < 4; with h = {h:g} s, m = {m:g} kg, C = {c:.4g} N·s/m {hint}",
                )
            )
    if p.force_profile == "guarded-approach" and h * p.velocity_gain / m >= 2.0:
        # v⁺ = v + (h/m)·g·(v_a − v): the explicit servo loop converges only if h·g/m < 2
        out.append(
            (
                "velocity_gain",
                f"the guarded approach's velocity servo is unstable: h·gain/m = "
                f"{h * p.velocity_gain / m:.3g} must be < 2; with h = {h:g} s and m = {m:g} kg use gain < "
                f"{2.0 * m / h:.4g} N·s/m",
            )
        )
    return out


def world_problems(p: Params) -> list[tuple[str, str]]:
    """What MuJoCo would not simulate as stated, for a MuJoCo world (none for the closed-form one).

    - the MuJoCo timestep must divide the time step h into whole substeps (rows are sampled at h);
    - a standard solref needs timeconst ≥ 2 × timestep: below it MuJoCo's ``refsafe`` silently uses
      2 × timestep instead, so the stated contact would not be the simulated one;
    - a direct solref is a spring-damper on the penetration with (mass-normalised) stiffness
      k_e = stiffness·(d/dwidth)² and damping b_e = damping·d/dwidth, d up to max(d0, dwidth), which
      MuJoCo's semi-implicit Euler integrates stably only if h·b_e < 2 and h²·k_e + 2h·b_e < 4 (h the
      MuJoCo timestep; the Jury test of the closed-form compliant model);
    - the arm's servo and the leg's spring, integrated explicitly, obey the same bound on their masses;
    - the palm (foot) must start off the wall (ground): the start gap wall − x0 must not be negative.
    """
    if p.world == "closed-form":
        return []
    out: list[tuple[str, str]] = []
    h, ts = p.dt, p.mj_timestep
    n = round(h / ts)
    if n < 1 or abs(n * ts - h) > 1e-9 * h:
        near = [h / k for k in (1, 2, 4, 5, 10) if h / k >= 1e-6]
        out.append(
            (
                "mj_timestep",
                f"got {ts:g} s; it must divide the time step h = {h:g} s into whole substeps (h/n, e.g. "
                + ", ".join(f"{v:g}" for v in near)
                + " s)",
            )
        )
        return out
    if p.mj_solref == "standard":
        if p.mj_timeconst < 2 * ts:
            out.append(
                (
                    "mj_timeconst",
                    f"got {p.mj_timeconst:g} s; a standard solref needs timeconst ≥ 2 × the MuJoCo timestep = "
                    f"{2 * ts:g} s (below it MuJoCo's refsafe replaces it by that value)",
                )
            )
    else:
        d = max(p.mj_solimp_d0, p.mj_solimp_dwidth)
        k_e = p.mj_stiffness * (d / p.mj_solimp_dwidth) ** 2
        b_e = p.mj_damping * d / p.mj_solimp_dwidth
        if ts * b_e >= 2.0 or ts * ts * k_e + 2.0 * ts * b_e >= 4.0:
            k_max = (4.0 - 2.0 * ts * b_e) / (ts * ts) / (d / p.mj_solimp_dwidth) ** 2
            out.append(
                (
                    "mj_stiffness",
                    f"a direct solref of stiffness {p.mj_stiffness:g} and damping {p.mj_damping:g} is unstable with "
                    f"the MuJoCo timestep {ts:g} s: h·b = {ts * b_e:.3g} must be < 2 and h²·k + 2h·b = "
                    f"{ts * ts * k_e + 2 * ts * b_e:.3g} < 4"
                    + (f"; use stiffness < {k_max:.4g} or a smaller timestep" if k_max > 0 else "; lower the damping"),
                )
            )
    if p.world == "mujoco-arm":
        m = p.mass + p.mj_arm_mass
        a, b = ts * ts * p.mj_kp / m if p.mj_servo == "position" else 0.0, ts * p.mj_kv / m
        if b >= 2.0 or a + 2.0 * b >= 4.0:
            out.append(
                (
                    "mj_kp" if p.mj_servo == "position" else "mj_kv",
                    f"the arm's servo is unstable with the MuJoCo timestep {ts:g} s on {m:g} kg: "
                    f"h²·kp/m + 2h·kv/m = {a + 2 * b:.3g} must be < 4"
                    + (
                        f"; use kp < {(4.0 - 2.0 * b) * m / (ts * ts):.4g} N/m or a smaller mj_timestep"
                        if p.mj_servo == "position" and b < 2.0
                        else f"; use kv < {2.0 * m / ts:.4g} N·s/m or a smaller mj_timestep"
                    ),
                )
            )
    if p.world == "mujoco-foot":
        mu = p.mass * p.mj_body_mass / (p.mass + p.mj_body_mass)  # the leg's reduced mass
        a, b = ts * ts * p.mj_leg_stiffness / mu, ts * p.mj_leg_damping / mu
        if b >= 2.0 or a + 2.0 * b >= 4.0:
            out.append(
                (
                    "mj_leg_stiffness",
                    f"the leg's spring is unstable with the MuJoCo timestep {ts:g} s on its reduced mass {mu:.3g} kg: "
                    f"h²·k/μ + 2h·c/μ = {a + 2 * b:.3g} must be < 4; use a softer leg or a smaller mj_timestep",
                )
            )
    if p.wall - p.x0 < 0:
        out.append(
            (
                "x0",
                f"a MuJoCo world starts off the wall: got x0 = {p.x0:g} m beyond the wall at {p.wall:g} m "
                "(the start gap wall − x0 must be ≥ 0)",
            )
        )
    return out


def known_map_value(p: Params, name: str) -> float:
    """The value the filters use for map parameter ``name`` when it is not estimated: the wall,
    K and C of the filters' model; the F/T bias 0 (``ft_bias`` is the simulated sensor's, which
    the filters do not know)."""
    return 0.0 if name == "ft_bias" else float(getattr(p, name))


def prior_support(p: Params, name: str) -> tuple[float, float]:
    """The support [lo, hi] of the prior of map parameter ``name`` (wall, stiffness, damping, ft_bias).

    A normal or soft-uniform wall prior and a normal F/T bias prior are unbounded (−inf, inf); a
    normal K or C prior is truncated to mean ± PRIOR_TRUNCATION_SIGMAS·std and to ≥ 0; a uniform
    prior is its range.
    """
    kind = getattr(p, f"{name}_prior")
    if kind == "soft-uniform":
        return -math.inf, math.inf
    if kind == "uniform":
        return float(getattr(p, f"{name}_prior_lo")), float(getattr(p, f"{name}_prior_hi"))
    if kind == "known":
        value = known_map_value(p, name)
        return value, value
    mean, std = float(getattr(p, f"{name}_prior_mean")), float(getattr(p, f"{name}_prior_std"))
    if name in ("wall", "ft_bias"):
        return -math.inf, math.inf
    return max(0.0, mean - PRIOR_TRUNCATION_SIGMAS * std), mean + PRIOR_TRUNCATION_SIGMAS * std


def prior_problems(p: Params) -> list[tuple[str, str]]:
    """Consistency of the map priors: a uniform range needs lo < hi, a truncated normal K or C
    prior a non-empty support, and every K, C the priors allow must keep the filters' compliant
    model stable (the largest K with the largest C; a known one at its value). Checked whether or
    not the wall is estimated in a run, like every other field."""
    out: list[tuple[str, str]] = []
    units = {"wall": "m", "stiffness": "N/m", "damping": "N·s/m", "ft_bias": "N"}
    for name in ("wall", "stiffness", "damping", "ft_bias"):
        if getattr(p, f"{name}_prior") in ("uniform", "soft-uniform"):
            lo, hi = getattr(p, f"{name}_prior_lo"), getattr(p, f"{name}_prior_hi")
            if not lo < hi:
                out.append(
                    (
                        f"{name}_prior_hi",
                        f"a {getattr(p, f'{name}_prior')} prior needs low < high; got low {lo:g} {units[name]}, high {hi:g} {units[name]}",
                    )
                )
    for name in ("stiffness", "damping"):
        if getattr(p, f"{name}_prior") == "normal":
            mean, std = getattr(p, f"{name}_prior_mean"), getattr(p, f"{name}_prior_std")
            if mean + PRIOR_TRUNCATION_SIGMAS * std <= 0:
                out.append(
                    (
                        f"{name}_prior_mean",
                        f"a normal prior on {name} needs mean + "
                        f"{PRIOR_TRUNCATION_SIGMAS:g} std > 0; got {mean:g} ± {std:g} {units[name]}",
                    )
                )
    if out or (p.stiffness_prior == "known" and p.damping_prior == "known"):
        return out
    k_hi, c_hi = prior_support(p, "stiffness")[1], prior_support(p, "damping")[1]
    h, m = p.dt, p.mass
    a, b = h * h * k_hi / m, h * c_hi / m
    if b >= 2.0 or a + 2.0 * b >= 4.0:
        k_field = "stiffness_prior_hi" if p.stiffness_prior == "uniform" else "stiffness_prior_mean"
        c_field = "damping_prior_hi" if p.damping_prior == "uniform" else "damping_prior_mean"
        fld = k_field if p.stiffness_prior != "known" else c_field
        out.append(
            (
                fld,
                f"the priors allow K = {k_hi:g} N/m with C = {c_hi:g} N·s/m, for which the filters' compliant "
                f"model is unstable with explicit stepping (needs hC/m = {b:.3g} < 2 and h²K/m + 2hC/m = "
                f"{a + 2 * b:.3g} < 4 with h = {h:g} s, m = {m:g} kg); narrow the prior",
            )
        )
    return out


# --------------------------------------------------------------------------- presets
PRESETS: dict[str, dict[str, Any]] = {
    # Zero-mean sensor noise and a rigid wall, as in the paper's virtual experiments.
    "virtual": {},
    # A biased F/T sensor and a world the filters' models do not match exactly: a stiff compliant
    # wall, Coulomb friction and a guarded move as a robot arm makes it (velocity-limited, then a
    # held force). Simulated, not recorded: "physical-like".
    "physical-like": {
        "truth_model": "compliant",
        "friction": 0.2,
        "force_profile": "guarded-approach",
        "x0": 0.03,
        "force": 3.0,
        "approach_speed": 0.05,
        "velocity_gain": 40.0,
        "hold_force": 2.0,
        "ft_noise": 0.2,
        "ft_bias": 1.0,
    },
    # The earlier physical-like world: the force ramps to 3 N with no speed limit, so the palm hits
    # the stiff wall fast and bounces off it before it settles.
    "physical-like-bouncing": {
        "truth_model": "compliant",
        "friction": 0.2,
        "force_profile": "guarded",
        "force": 3.0,
        "hold_force": 2.0,
        "ramp_time": 0.1,
        "ft_noise": 0.2,
        "ft_bias": 1.0,
    },
    # --- worlds the filters did not write: simulated by MuJoCo (csfilter.worlds) ---
    # The paper's physical set-up: a palm (hand + F/T beyond the wrist, 1.1 kg) on a wrist F/T
    # sensor, carried against the wall by a position-servoed arm; a WAM-class F/T (resolution
    # 0.05 N, a slowly drifting bias, one sample of latency).
    "mujoco-palm": {
        "world": "mujoco-arm",
        "mass": 1.1,
        "x0": 0.03,
        "steps": 600,
        "ft_noise": 0.1,
        "ft_bias": 0.3,
        "ft_drift": 0.05,
        "ft_resolution": 0.05,
        "ft_latency": 1,
        "obs_noise": 2e-4,
    },
    # A foot (0.2 kg) on a sprung leg under a 2 kg body, dropped 5 cm onto a ground that settles
    # by 3 mm, standing, pushing off and landing again, logged at 1 kHz as a hopping leg's is
    # (foot height and a load cell's ground reaction force; 1 % of the packets lost).
    "mujoco-foot": {
        "world": "mujoco-foot",
        "mass": 0.2,
        "dt": 0.001,
        "steps": 1500,
        "wall": 0.0,
        "x0": -0.05,
        "ft_noise": 0.5,
        "ft_resolution": 0.1,
        "ft_latency": 1,
        "obs_noise": 5e-4,
        "dropout": 0.01,
        "wall_prior_mean": 0.0,
        "wall_prior_lo": -0.02,
        "wall_prior_hi": 0.02,
        "mj_timeconst": 0.01,
    },
    # A palm pushed along a table (μ = 0.05) by the guarded approach into a wall whose stiffness
    # and damping the filters do not know: MuJoCo's direct solref with a constant impedance of
    # 0.0001, i.e. a Voigt–Kelvin wall of K = 1.1 kg × 20000 = 22000 N/m, C = 1.1 kg × 60 = 66 N·s/m.
    "mujoco-soft-wall": {
        "world": "mujoco-table",
        "mass": 1.1,
        "x0": 0.03,
        "force_profile": "guarded-approach",
        "force": 3.0,
        "hold_force": 2.0,
        "mj_solref": "direct",
        "mj_stiffness": 20000.0,
        "mj_damping": 60.0,
        "mj_solimp_d0": 0.0001,
        "mj_solimp_dwidth": 0.0001,
        "ft_noise": 0.1,
        "ft_resolution": 0.05,
    },
}
# The impact speeds, forces and bounce figures below are measured from the simulated truth (a
# test re-measures them, so the text cannot drift from the simulation).
PRESET_DESCRIPTIONS: dict[str, str] = {
    "virtual": "Zero-mean F/T noise, rigid wall: the filters' rigid model matches the truth. A constant 2 N "
    "push from rest, 50 mm from the wall: impact at 0.31 m/s after 0.32 s, then the palm stays on the wall "
    "with a 2.0 N contact force.",
    "physical-like": "Biased F/T sensor (+1 N), stiff compliant wall (K = 1e5 N/m, ζ = 0.7), 0.2 N friction, "
    "and a velocity-limited guarded move: a servo drives the palm at 0.05 m/s from 20 mm away (at most 3 N) "
    "and holds 2 N once it touches. Impact at 0.045 m/s after 0.49 s; the palm stays in contact (100 % of the "
    "time after the onset), pressing with 1.8 N (2 N less the friction; 29 N peak at the impact). A simulated "
    "stand-in for the paper's WAM experiment, not real data.",
    "physical-like-bouncing": "As physical-like, but the force ramps to 3 N in 0.1 s with no speed limit, "
    "from 50 mm away (the earlier preset): impact at 0.37 m/s after 0.32 s; the palm bounces off the wall and is "
    "out of contact for 27 % of the time after the onset (up to 3.5 mm away) before it settles at 1.8 N "
    "(240 N peak). Simulated, not real data.",
    "mujoco-palm": "MuJoCo: a 1.1 kg palm on a wrist F/T sensor (it measures the force between arm and palm, "
    "so the palm's inertia sits between sensor and wall), carried by a 4 kg arm whose position servo (kp 500 N/m, "
    "kv 60 N·s/m) tracks a reference moving at 0.05 m/s that stops 4 mm beyond the wall, from 18–22 mm away "
    "(each trial draws its gap and speed within ±10 %). Trial 0 touches after 0.37 s at 0.059 m/s (20 trials: "
    "0.34–0.46 s, 0.048–0.064 m/s), peaks at 26 N (21–27 N) and stays on the wall (100 % of the time after the "
    "onset), pressing with 2.0 N, 17 µm into MuJoCo's default contact (solref 0.02 1, solimp 0.9 0.95 0.001). "
    "F/T: noise 0.1 N, a 0.3 N bias drifting by 0.05 N/√s, 0.05 N resolution, one step of latency; position "
    "noise 0.2 mm.",
    "mujoco-foot": "MuJoCo, at 1 kHz: a 0.2 kg foot on a sprung leg (1000 N/m, 40 N·s/m) under a 2 kg body, "
    "dropped 45–55 mm onto a ground that settles (each trial draws its drop, push-off time and settle rate within "
    "±10 %); x = −height of the sole. Trial 0 lands after 0.100 s at 0.97 m/s (20 trials: 0.097–0.107 s), the "
    "ground reaction peaking at 53 N; the ground sinks its 3 mm travel within 0.25 s of the landing (0.19–0.26 s) "
    "and stays: the settled surface is 3.0 mm below where it started (x_w = 3.0 mm, the map's truth). Standing, "
    "the foot presses 22 N (its weight and the body's) and sinks 0.8 mm into the ground elastically (solref "
    "0.01 1). The leg pushes off with 80 N at 0.6 s: lift-off at 0.61 s (0.58–0.69 s), a 32 mm hop, landing again "
    "at 0.78 s (0.74–0.85 s; 45 N peak). The force sensor is a load cell under the foot: it reads the ground "
    "reaction force, not the applied force the filters' model expects; noise 0.5 N, 0.1 N resolution, one step "
    "of latency; position noise 0.5 mm; 1 % of the packets lost (the last one repeated).",
    "mujoco-soft-wall": "MuJoCo: a 1.1 kg palm pushed along a table (friction μ = 0.05: 0.54 N) by the guarded "
    "approach (0.05 m/s, at most 3 N; 2 N once it touches; each trial draws its gap, push and friction within "
    "±10 %) into a wall the filters do not know: MuJoCo's direct solref (stiffness 20000, damping 60 per kg, a "
    "constant impedance of 0.0001), a Voigt–Kelvin wall of K = 22000 N/m, C = 66 N·s/m (ζ = 0.21; the map's "
    "truth). Trial 0 touches after 0.49 s at 0.042 m/s (20 trials: 0.46–0.70 s, 0.031–0.042 m/s), peaks at "
    "6.6 N (5.2–6.8 N) and stays in contact (100 %), pressing 2.2 N (1.8–2.2 N) 99 µm into the wall (u/K). "
    "F/T: noise 0.1 N, 0.05 N resolution.",
}


def tiny_params() -> Params:
    """The defaults with 3 steps and 8 particles: what the kernels' warm-ups compile with."""
    return Params.from_dict({"steps": 3, "particles": 8})


def preset_params(name: str) -> Params:
    """Every parameter of preset ``name`` (its overrides applied over the defaults)."""
    if name not in PRESETS:
        raise ConfigError([("preset", f"got {name!r}; allowed: {', '.join(PRESETS)}")])
    return Params.from_dict(PRESETS[name])


# --------------------------------------------------------------------------- run config
@dataclass(frozen=True)
class RunField:
    """Declaration of one top-level field of a :class:`RunConfig` (its ``params`` are :data:`SCHEMA`).

    kind: ``choice`` (one of ``choices``), ``names`` (a list drawn from ``choices``, non-empty
    unless ``empty``), ``int`` (a whole number in [lo, hi]), ``bool``, ``params`` or ``knobs``
    (an object: a name from ``choices`` → that baseline's knobs → a number in the knob's range,
    the knobs of :data:`csfilter.baselines.BASELINES`). :meth:`RunConfig.from_dict` validates with
    these ranges and defaults, and the REST request schema is generated from them.
    """

    name: str
    kind: Literal["choice", "names", "int", "bool", "params", "knobs"]
    default: Any
    description: str
    choices: Sequence[str] = ()
    lo: int | None = None
    hi: int | None = None
    empty: bool = False


RUN_FIELDS: tuple[RunField, ...] = (
    RunField("preset", "choice", "virtual", "parameter preset; params given override it", tuple(PRESETS)),
    RunField("params", "params", {}, "parameters (see the parameter schema); those not given come from the preset"),
    RunField("filters", "names", DEFAULT_FILTERS, "the particle filters to run", NAMES),
    RunField("models", "names", MODEL_NAMES, "the filters' contact models", MODEL_NAMES),
    RunField("trials", "int", 1, "independent trials (each its own truth and sensor data)", lo=1, hi=100_000),
    RunField("seed", "int", 0, "random seed: the same config and seed give the same result", lo=0, hi=2**63 - 1),
    RunField("kalman", "bool", True, "also run the Kalman baseline"),
    RunField(
        "traces",
        "choice",
        "summary",
        "per-step traces: none, summary (trial 0 + mean/p10/p90 over trials), all",
        TRACE_LEVELS,
    ),
    RunField(
        "wall",
        "choice",
        "known",
        "known: the filters are given params.wall (and K, C); estimated: each particle carries its own wall "
        "(and K, C where their prior is not 'known') drawn from the priors params.wall_prior…, and the result "
        "gains the wall's posterior per step and map metrics",
        WALL_MODES,
    ),
    RunField(
        "baselines",
        "names",
        tuple(BASELINES),
        "the baseline detectors run beside the filters (their metrics and scores are in the result under "
        "their names): position, force (thresholds), cusum (a CUSUM test on the force), imm (a two-mode IMM "
        "filter); [] runs none",
        BASELINE_NAMES,
        empty=True,
    ),
    RunField(
        "baseline_params",
        "knobs",
        {},
        'a baseline\'s knobs fixed by hand, e.g. {"position": {"distance": 0.001}}; the knobs not given are '
        "tuned on unscored trials (see the README's section on baselines)",
        BASELINE_NAMES,
    ),
)
RUN_FIELD: dict[str, RunField] = {f.name: f for f in RUN_FIELDS}
_RUN_KEYS = tuple(RUN_FIELD)


@dataclass(frozen=True)
class RunConfig:
    """Everything a run needs: the parameters plus which filters, how many trials, which seed.

    ``to_dict()`` output is accepted unchanged by ``from_dict`` (and so by the CLI and REST).

    ``wall``: ``known`` — every filter is given the wall ``params.wall`` (and K, C); ``estimated``
    — each particle carries its own wall (and, for the compliant model, K and C where their
    prior is not ``known``) drawn from the priors in ``params``; a simulated world still puts its
    true wall at ``params.wall``.
    """

    params: Params = field(default_factory=Params)
    preset: str = "virtual"
    filters: tuple[str, ...] = DEFAULT_FILTERS
    models: tuple[str, ...] = MODEL_NAMES
    trials: int = 1
    seed: int = 0
    kalman: bool = True
    traces: str = "summary"
    wall: str = "known"
    baselines: tuple[str, ...] = tuple(BASELINES)
    baseline_params: tuple[tuple[str, tuple[tuple[str, float], ...]], ...] = ()
    """The knobs given per baseline, as sorted (name, ((knob, value), …)) pairs (see :meth:`given`)."""

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> RunConfig:
        if not isinstance(data, Mapping):
            raise ConfigError([("", f"expected a JSON object, got {type(data).__name__}")])
        errors: list[tuple[str, str]] = []
        unknown = _Listed("unknown field", _RUN_KEYS)
        for key in data:
            if key not in _RUN_KEYS:
                errors.append((str(key), unknown(str(key))) if len(errors) < MAX_ERRORS else UNLISTED)
        preset = data.get("preset", "virtual")
        if not isinstance(preset, str) or preset not in PRESETS:
            errors.append(("preset", f"got {describe_value(preset)}; allowed: {', '.join(PRESETS)}"))
            preset = "virtual"
        filters = _names(data.get("filters", DEFAULT_FILTERS), NAMES, "filters", errors)
        models = _names(data.get("models", MODEL_NAMES), MODEL_NAMES, "models", errors)
        trials = _ranged(data, RUN_FIELD["trials"], errors)
        seed = _ranged(data, RUN_FIELD["seed"], errors)
        kalman = data.get("kalman", True)
        if not isinstance(kalman, bool):
            errors.append(("kalman", f"expected true or false, got {describe_value(kalman)}"))
        traces = data.get("traces", "summary")
        if not isinstance(traces, str) or traces not in TRACE_LEVELS:
            errors.append(("traces", f"got {describe_value(traces)}; allowed: {', '.join(TRACE_LEVELS)}"))
        wall = data.get("wall", "known")
        if not isinstance(wall, str) or wall not in WALL_MODES:
            errors.append(("wall", f"got {describe_value(wall)}; allowed: {', '.join(WALL_MODES)}"))
        baselines = _names(data.get("baselines", tuple(BASELINES)), BASELINE_NAMES, "baselines", errors, empty=True)
        knobs = _knobs(data.get("baseline_params", {}), errors)
        params: Params | None = None
        omitted = 0
        try:
            base = Params.from_dict(PRESETS[preset])
            params = Params.from_dict(data.get("params", {}), base=base)
        except ConfigError as e:
            errors.extend(e.errors)
            omitted += e.omitted
        if errors or params is None:
            raise ConfigError(errors, omitted)
        return cls(
            params, preset, filters, models, trials, seed, bool(kalman), str(traces), str(wall), baselines, knobs
        )

    def to_dict(self) -> dict[str, Any]:
        return {
            "preset": self.preset,
            "params": self.params.to_dict(),
            "filters": list(self.filters),
            "models": list(self.models),
            "trials": self.trials,
            "seed": self.seed,
            "kalman": self.kalman,
            "traces": self.traces,
            "wall": self.wall,
            "baselines": list(self.baselines),
            "baseline_params": {name: dict(knobs) for name, knobs in self.baseline_params},
        }

    def given(self, baseline: str) -> dict[str, float]:
        """The knobs of ``baseline`` given by hand (the others are tuned)."""
        return dict(dict(self.baseline_params).get(baseline, ()))

    def replace(self, **changes: Any) -> RunConfig:
        """A validated copy; ``params=`` may be a partial mapping applied over the current ones."""
        d = self.to_dict()
        if isinstance(changes.get("params"), Mapping):
            d["params"] = {**d["params"], **changes.pop("params")}
        d.update(changes)
        return RunConfig.from_dict(d)

    @property
    def estimates_wall(self) -> bool:
        return self.wall == "estimated"

    @property
    def pairs(self) -> list[tuple[str, str]]:
        """The (filter, model) combinations run, filter-major."""
        return [(f, m) for f in self.filters for m in self.models]

    def work(self, trials: int | None = None, steps: int | None = None) -> float:
        """The run's work in particle-steps: particles × steps × trials × (filter, model) pairs
        (× ``map_replicas`` with the wall estimated: each pair runs that many filters).

        The one measure of a run's cost that limits, budgets, progress bars and speed figures use;
        ``trials`` and ``steps`` replace the config's where the data decides them (a recorded log).
        """
        p = self.params
        return (
            float(p.particles)
            * (p.steps if steps is None else steps)
            * (self.trials if trials is None else trials)
            * len(self.pairs)
            * (p.map_replicas if self.estimates_wall else 1)
        )


def _names(
    value: object, allowed: Sequence[str], path: str, errors: list[tuple[str, str]], *, empty: bool = False
) -> tuple[str, ...]:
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


def _knobs(value: object, errors: list[tuple[str, str]]) -> tuple[tuple[str, tuple[tuple[str, float], ...]], ...]:
    """``baseline_params`` validated: baseline name → knob → a number in the knob's range."""
    path = "baseline_params"
    if not isinstance(value, Mapping):
        errors.append((path, f"expected an object (baseline name → knob → value), got {describe_value(value)}"))
        return ()
    out = []
    names = _Listed("unknown baseline", BASELINE_NAMES)
    for name, knobs in value.items():
        where = f"{path}.{name}"
        if len(errors) >= MAX_ERRORS:
            errors.append(UNLISTED)
            continue
        if not isinstance(name, str) or name not in BASELINES:
            errors.append((where, names(where)))
            continue
        declared = {k.name: k for k in BASELINES[name].knobs}
        if not isinstance(knobs, Mapping):
            errors.append((where, f"expected an object of knobs ({', '.join(declared)}), got {describe_value(knobs)}"))
            continue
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
        if got:
            out.append((name, tuple(sorted(got))))
    return tuple(sorted(out))


def _ranged(data: Mapping[str, Any], spec: RunField, errors: list[tuple[str, str]]) -> int:
    assert spec.lo is not None and spec.hi is not None
    return _int(data.get(spec.name, spec.default), spec.name, spec.lo, spec.hi, errors)


def _int(value: object, path: str, lo: int, hi: int, errors: list[tuple[str, str]]) -> int:
    if isinstance(value, int) and not isinstance(value, bool) and lo <= value <= hi:
        return value
    if isinstance(value, float) and math.isfinite(value) and value.is_integer() and lo <= value <= hi:
        return int(value)
    errors.append((path, f"got {describe_value(value)}; expected a whole number in [{lo}, {hi}]"))
    return lo
