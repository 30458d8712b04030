"""The parameter schema: every physical, sensor and filter parameter, declared once.

One job: this file is the declaration of :class:`Params`, a field per parameter, each carrying
its own :class:`ParamSpec` (label, unit, default, allowed range, group, help text, slider scale,
whether the dashboard features it); it is long because there are a hundred parameters, not
because it does several things. Everything else is generated from it: the dashboard's sliders,
the REST validation and ``/api/schema``, the command-line flags and the docs. Beside it, each in
its own module and re-exported here: how a field is declared and a config refused
(:mod:`csfilter.spec`), the checks across fields (:mod:`csfilter.param_checks`), the presets
(:mod:`csfilter.presets`) and :class:`RunConfig` (:mod:`csfilter.runconfig`), what a run needs
beyond the physics, the one config format of ``csfilter run``, ``POST /api/runs`` and the
dashboard's export.

Validation happens at the boundary (``from_dict``); the objects are frozen afterwards.
Errors are collected, each with the path of the offending field, in a :class:`ConfigError`.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from .param_checks import (
    PRIOR_TRUNCATION_SIGMAS,
    known_map_value,
    prior_problems,
    prior_support,
    stability_problems,
    world_problems,
)
from .presets import PRESET_DESCRIPTIONS, PRESETS
from .resampling import SCHEME_NAMES
from .spec import MAX_ERRORS, UNLISTED, ConfigError, Kind, ParamSpec, _Listed, _p, describe_value
from .variants import FILTER_NAMES, WALL_MODES

__all__ = [
    "FILTER_NAMES",
    "MAP_METHODS",
    "MAP_PRIOR_KINDS",
    "MAX_ERRORS",
    "MODEL_NAMES",
    "PRESETS",
    "PRESET_DESCRIPTIONS",
    "PRIOR_TRUNCATION_SIGMAS",
    "SCHEMA",
    "TRACE_LEVELS",
    "WALL_MODES",
    "WORLD_NAMES",
    "ConfigError",
    "Kind",
    "ParamSpec",
    "Params",
    "describe_value",
    "known_map_value",
    "preset_params",
    "prior_problems",
    "prior_support",
    "stability_problems",
    "world_problems",
]

MODEL_NAMES: tuple[str, ...] = ("rigid", "compliant")
TRACE_LEVELS: tuple[str, ...] = ("none", "summary", "all")
RESAMPLING_SCHEMES = SCHEME_NAMES  # the resampling registry's names (a live view)
_RUN_NAMES = ("RUN_FIELDS", "RUN_FIELD", "RunConfig", "RunField", "_RUN_KEYS", "run_field")


def __getattr__(name: str) -> Any:
    """:class:`RunConfig` and its field declarations live in :mod:`csfilter.runconfig` (which
    imports this module): loaded when first asked for here."""
    if name in _RUN_NAMES:
        from . import runconfig

        return getattr(runconfig, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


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
# Whether the estimated wall is static, follows a random walk (wall_walk_std), jumps at each new
# contact phase (wall_jump, wall_jump_std), or each of these is run and the one with the highest
# model evidence is kept (auto).
WALL_MOTIONS: tuple[str, ...] = ("static", "random_walk", "per_phase", "auto")
# How a wall re-estimated at each new contact phase (per_phase) jumps: by N(0, wall_jump_std²)
# from the wall it left, or by a fresh draw of its prior.
WALL_JUMPS: tuple[str, ...] = ("normal", "prior")
MAP_METHODS: tuple[str, ...] = ("resample-move", "liu-west", "naive")
# How a particle that has touched its (rigid) wall moves it after a resampling (issue 22.4).
MAP_TOUCHED_MOVES: tuple[str, ...] = ("liu-west", "gibbs")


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
        featured=True,
    )
    ft_noise: float = _p(
        0.1,
        "F/T noise σ_ft",
        "N",
        SENSORS,
        "Std of the zero-mean F/T sensor noise.",
        0.0,
        100.0,
        step=0.01,
        featured=True,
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
        featured=True,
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
        featured=True,
    )
    state_noise_pos: float = _p(
        1e-4,
        "State noise σ_x",
        "m",
        NOISE,
        "NSPF/PJPF: position noise added each step.",
        0.0,
        1.0,
        scale="log",
        featured=True,
    )
    state_noise_vel: float = _p(
        1e-2,
        "State noise σ_v",
        "m/s",
        NOISE,
        "NSPF/PJPF: velocity noise added each step.",
        0.0,
        10.0,
        scale="log",
        featured=True,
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
        featured=True,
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
        featured=True,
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
        "Estimated wall: static (it never moves), random_walk (it may move: each particle's wall follows a random walk of Wall walk std, e.g. a ground that settles), per_phase (it may move while the palm is off it: a particle that lifts off its wall takes a jump of its wall when it turns back at least 2 Wall jump std away, Wall jump, so a ground that settles between hops is found again at the next touchdown), or auto (static, the random walk at each size of the Wall walk sizes ladder and per_phase are run on the same random numbers and the one with the highest model evidence, the filter's marginal likelihood of the data, is kept, per trial; the result reports every evidence and the choice).",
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
    wall_walk_sizes: int = _p(
        3,
        "Wall walk sizes",
        "",
        MAP,
        "wall_motion auto: how many random-walk sizes it compares by evidence, a factor-of-3 ladder centred on Wall walk std (3: std/3, std, 3·std; 1: std alone). Each size is one more filter per pair.",
        1,
        7,
        step=1,
    )
    wall_jump: str = _p(
        "normal",
        "Wall jump",
        "",
        MAP,
        "wall_motion per_phase: how the wall jumps at each new contact phase: normal (by N(0, Wall jump std²) from the wall the particle left) or prior (a fresh draw of the wall's prior).",
        choices=WALL_JUMPS,
    )
    wall_jump_std: float = _p(
        0.005,
        "Wall jump std",
        "m",
        MAP,
        "wall_motion per_phase: the std of the wall's jump at each new contact phase (Wall jump normal); also how far the palm must be clear of its wall before it jumps, 2 × this, with either jump (a palm that only bounces off its wall keeps it).",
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
        "How the parameters move after each resampling so that copies do not collapse. resample-move: a particle that has not touched its wall redraws it from its exact conditional (the prior beyond where its palm has been), one that has touched moves as map_touched_move says (by default its exact conditional where the model allows, else the Liu–West kernel); liu-west: the Liu–West kernel for every particle; naive: copies only (the augmented-state filter, which collapses).",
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
    map_touched_move: str = _p(
        "gibbs",
        "Touched wall move",
        "",
        MAP,
        "How the wall of a particle that has touched it moves after a resampling. liu-west: the Liu–West kernel "
        "(map_discount). gibbs: a draw from its exact conditional given the particle's noise — the prior times the "
        "Gaussian of the observations since its first contact, cut to the walls that give the same first contact "
        "(sufficient statistics carried per particle) — with the particle moved along. Rigid model, a static wall and "
        "the applied-force sensor model only, for the filters without state noise (SIR, NIPF, FSPF); elsewhere, and for "
        "a particle that bounced or lifted off, the Liu–West kernel.",
        choices=MAP_TOUCHED_MOVES,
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
        featured=True,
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


def tiny_params() -> Params:
    """The defaults with 3 steps and 8 particles: what the kernels' warm-ups compile with."""
    return Params.from_dict({"steps": 3, "particles": 8})


def preset_params(name: str) -> Params:
    """Every parameter of preset ``name`` (its overrides applied over the defaults)."""
    if name not in PRESETS:
        raise ConfigError([("preset", f"got {name!r}; allowed: {', '.join(PRESETS)}")])
    return Params.from_dict(PRESETS[name])
