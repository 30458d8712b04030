"""The MuJoCo worlds as MJCF: one builder per world, from the parameters and one trial's draws.

Every world shares the closed-form block's convention: x is the coordinate along the contact
normal, positive toward the wall (the ground), and the wall's surface starts at ``params.wall``.

- ``mujoco-arm``: an arm link of ``mj_arm_mass`` on a slide joint along x carries the palm (a
  sphere of ``mass`` and radius :data:`PALM_RADIUS`) as a child body with no joint of its own; a
  MuJoCo ``force`` sensor at the mounting site measures the force between arm and palm, so the
  palm's inertia sits between the sensor and the contact (the filters' m·a = u − λ holds for the
  palm, with u the sensor's force). The arm is driven by a position servo (a PD on a reference
  that moves at ``mj_speed`` and stops ``mj_press_depth`` beyond the wall, velocity feed-forward
  included) or by a velocity servo kv·(speed − v); either force is limited to ±``mj_force_limit``.
- ``mujoco-foot``: a body of ``mj_body_mass`` on a vertical slide joint, and below it on a leg
  (a slide joint with a spring ``mj_leg_stiffness``, a damper ``mj_leg_damping``, a push-off
  motor and a limit at its rest length :data:`LEG_LENGTH`, so that it compresses but never
  stretches: at full extension the body carries the foot) the foot, a sphere of ``mass`` and
  radius :data:`FOOT_RADIUS`. It falls from ``wall −
  x0`` above the ground, lands, stands, pushes off at ``mj_pushoff_time`` and lands again. The
  ground is a plate on a vertical slide joint: it yields under a load above ``mj_ground_yield``
  (its frictionloss), sinks at (load − yield)/``mj_ground_damping`` and stops at its travel
  ``mj_settle`` (a joint limit); with no spring it stays where it sank. The plate's weight is
  compensated (gravcomp), so only the foot's load moves it. Here x = −(height of the sole).
- ``mujoco-table``: the palm (``mass``, radius :data:`PALM_RADIUS`) rests on a table with two
  slide joints (along x, and up/down so that its weight presses it on the table) and is pushed
  along x by the closed-form block's force profile (``force_profile``…) into the wall; the table's
  friction (``mj_friction``) resists the motion. The F/T reading is the commanded force.

The contact that matters (palm–wall, foot–ground) takes the wall's (ground's) ``solref`` and
``solimp`` from the parameters (the wall geom has priority). Options: the Euler integrator,
elliptic friction cones and MuJoCo's exact constraint-space diagonal (``diagexact``), so the
impedance d means what the docs say for these one-dimensional contacts.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from .._streams import WORLD, scenario_rng
from ..params import Params

__all__ = [
    "FOOT_RADIUS",
    "GROUND_MASS",
    "LEG_LENGTH",
    "PALM_RADIUS",
    "TrialPhysics",
    "equivalent_wall",
    "map_truth",
    "mjcf",
    "trial_physics",
]

PALM_RADIUS = 0.03
"""The palm's radius, m (its surface point on the wall normal is the observed position)."""
FOOT_RADIUS = 0.02
"""The foot's radius, m (the sole is its lowest point)."""
LEG_LENGTH = 0.25
"""The leg's rest length from the body to the foot's centre, m."""
GROUND_MASS = 0.5
"""The settling ground plate's mass, kg (its weight is compensated)."""
GRAVITY = 9.81


@dataclass(frozen=True)
class TrialPhysics:
    """What one trial draws: each value is its parameter × (1 + jitter·U), U uniform on [−1, 1]
    from the trial's own WORLD stream, so trials face slightly different physics.

    gap : m, the start gap wall − x0 (the foot's drop height); speed : m/s, the arm's commanded
    speed; push_scale : the table's force profile (force, hold force, approach speed) × this;
    friction : the table's μ; pushoff_time : s; ground_damping : N·s/m (the foot's settle rate).
    """

    gap: float
    speed: float
    push_scale: float
    friction: float
    pushoff_time: float
    ground_damping: float


def trial_physics(p: Params, seed: int, trial: int) -> TrialPhysics:
    """The physics of trial ``trial`` (eight uniforms drawn whatever the world, so that a world's
    draws never move when another world's are added)."""
    u = scenario_rng(seed, trial, WORLD).uniform(-1.0, 1.0, 8)
    j = p.mj_jitter

    def scaled(value: float, i: int) -> float:
        return float(value * (1.0 + j * u[i]))

    return TrialPhysics(
        gap=scaled(p.wall - p.x0, 0),
        speed=scaled(p.mj_speed, 1),
        push_scale=scaled(1.0, 2),
        friction=scaled(p.mj_friction, 3),
        pushoff_time=scaled(p.mj_pushoff_time, 4),
        ground_damping=scaled(p.mj_ground_damping, 5),
    )


def _f(x: float) -> str:
    """A number as MJCF text, exactly (repr round-trips a float)."""
    return repr(float(x))


def _vec(*xs: float) -> str:
    return " ".join(_f(x) for x in xs)


def _option(p: Params) -> str:
    return (
        f'<option timestep="{_f(p.mj_timestep)}" integrator="Euler" cone="elliptic"><flag diagexact="enable"/></option>'
    )


def _contact(p: Params) -> str:
    """solref and solimp of the contact the world is about, as MJCF attributes."""
    if p.mj_solref == "standard":
        ref = _vec(p.mj_timeconst, p.mj_dampratio)
    else:
        ref = _vec(-p.mj_stiffness, -p.mj_damping)
    imp = _vec(p.mj_solimp_d0, p.mj_solimp_dwidth, p.mj_solimp_width, p.mj_solimp_midpoint, p.mj_solimp_power)
    return f'solref="{ref}" solimp="{imp}" priority="1"'


def _wall(p: Params) -> str:
    """A wall box whose face is at x = wall; it collides with the palm only (contype 1)."""
    return (
        f'<geom name="wall" type="box" pos="{_vec(p.wall + 0.05, 0, 0.1)}" size="0.05 0.3 0.3" '
        f'contype="1" conaffinity="1" condim="1" {_contact(p)}/>'
    )


def arm_xml(p: Params, tp: TrialPhysics) -> str:
    """The palm on a wrist F/T sensor, carried by a servoed arm (joint ``arm``: 0 at the start)."""
    x0 = p.wall - tp.gap
    limit = _vec(-p.mj_force_limit, p.mj_force_limit)
    if p.mj_servo == "position":
        servo = f'<position name="servo" joint="arm" kp="{_f(p.mj_kp)}" kv="{_f(p.mj_kv)}" forcerange="{limit}"/>'
    else:
        servo = f'<velocity name="servo" joint="arm" kv="{_f(p.mj_kv)}" forcerange="{limit}"/>'
    return f"""<mujoco model="mujoco-arm">
  {_option(p)}
  <worldbody>
    {_wall(p)}
    <body name="arm" pos="{_vec(x0 - PALM_RADIUS, 0, 0.1)}">
      <joint name="arm" type="slide" axis="1 0 0"/>
      <geom name="link" type="capsule" fromto="{_vec(-0.4, 0, 0, -PALM_RADIUS - 0.01, 0, 0)}" size="0.02"
            mass="{_f(p.mj_arm_mass)}" contype="0" conaffinity="0"/>
      <body name="palm">
        <site name="wrist" pos="0 0 0"/>
        <geom name="palm" type="sphere" size="{_f(PALM_RADIUS)}" mass="{_f(p.mass)}" contype="1" conaffinity="1"/>
      </body>
    </body>
  </worldbody>
  <actuator>{servo}</actuator>
  <sensor><force name="wrist" site="wrist"/></sensor>
</mujoco>"""


def foot_xml(p: Params, tp: TrialPhysics) -> str:
    """The foot on a sprung leg above a settling ground plate (joints ``hop``, ``leg``, ``ground``)."""
    surface = -p.wall  # height of the ground's surface (x = −height)
    limit_ref = _vec(2 * p.mj_timestep, 1.0)  # travel limits as stiff as MuJoCo allows (refsafe: ≥ 2 × timestep)
    push_range = _vec(0.0, max(p.mj_pushoff_force, 1e-9))
    return f"""<mujoco model="mujoco-foot">
  {_option(p)}
  <worldbody>
    <body name="ground" pos="{_vec(0, 0, surface)}" gravcomp="1">
      <joint name="ground" type="slide" axis="0 0 1" limited="true" range="{_vec(-max(p.mj_settle, 1e-9), 0)}"
             damping="{_f(tp.ground_damping)}" frictionloss="{_f(p.mj_ground_yield)}" solreflimit="{limit_ref}"/>
      <geom name="ground" type="box" pos="0 0 -0.02" size="0.3 0.3 0.02" mass="{_f(GROUND_MASS)}"
            contype="1" conaffinity="1" condim="1" {_contact(p)}/>
    </body>
    <body name="body" pos="{_vec(0, 0, surface + tp.gap + FOOT_RADIUS + LEG_LENGTH)}">
      <joint name="hop" type="slide" axis="0 0 1"/>
      <geom name="body" type="box" size="0.06 0.06 0.03" mass="{_f(p.mj_body_mass)}" contype="0" conaffinity="0"/>
      <body name="foot" pos="{_vec(0, 0, -LEG_LENGTH)}">
        <joint name="leg" type="slide" axis="0 0 1" limited="true" range="{_vec(0.0, LEG_LENGTH / 2)}"
               stiffness="{_f(p.mj_leg_stiffness)}" springref="0" damping="{_f(p.mj_leg_damping)}"
               solreflimit="{limit_ref}"/>
        <geom name="foot" type="sphere" size="{_f(FOOT_RADIUS)}" mass="{_f(p.mass)}" contype="1" conaffinity="1"/>
      </body>
    </body>
  </worldbody>
  <actuator><motor name="push" joint="leg" gear="-1" ctrllimited="true" ctrlrange="{push_range}"/></actuator>
</mujoco>"""


def table_xml(p: Params, tp: TrialPhysics) -> str:
    """The palm on a table, pushed along x into the wall (joints ``x`` and ``z``; motor ``push``)."""
    x0 = p.wall - tp.gap
    mu = max(tp.friction, 0.0)
    # the palm starts at rest on the table, already sunk to where its weight holds it (MuJoCo's
    # default contact), so that it presses with exactly m·g from the first step
    z0 = PALM_RADIUS - rest_depth(GRAVITY, (0.02, 1.0), MUJOCO_SOLIMP)
    return f"""<mujoco model="mujoco-table">
  {_option(p)}
  <worldbody>
    <geom name="table" type="plane" size="2 2 0.01" contype="2" conaffinity="2" condim="3" friction="{_vec(mu, 0, 0)}"/>
    {_wall(p)}
    <body name="palm" pos="{_vec(x0 - PALM_RADIUS, 0, z0)}">
      <joint name="x" type="slide" axis="1 0 0"/>
      <joint name="z" type="slide" axis="0 0 1"/>
      <geom name="palm" type="sphere" size="{_f(PALM_RADIUS)}" mass="{_f(p.mass)}" contype="3" conaffinity="3"
            condim="3" friction="{_vec(mu, 0, 0)}"/>
    </body>
  </worldbody>
  <actuator><motor name="push" joint="x"/></actuator>
</mujoco>"""


_BUILDERS = {"mujoco-arm": arm_xml, "mujoco-foot": foot_xml, "mujoco-table": table_xml}


def mjcf(p: Params, tp: TrialPhysics) -> str:
    """The MJCF of world ``p.world`` for one trial's physics."""
    return _BUILDERS[p.world](p, tp)


def effective_mass(p: Params) -> float:
    """The contact's mass in constraint space, 1/(J M⁻¹ Jᵀ), kg: what MuJoCo's mass-normalised
    stiffness and damping are multiplied by to give N/m and N·s/m. The arm moves with the palm;
    the foot's contact also moves the ground plate (the body behind the leg does not count: the
    foot's own slide joint decouples it)."""
    if p.world == "mujoco-arm":
        return p.mass + p.mj_arm_mass
    if p.world == "mujoco-foot":
        return 1.0 / (1.0 / p.mass + 1.0 / GROUND_MASS)
    return p.mass


EQUIVALENT_MAX_IMPEDANCE = 0.01
"""A MuJoCo contact is a Voigt–Kelvin wall (to 1 %) only with a constant impedance d this small."""


def equivalent_wall(p: Params) -> tuple[float, float] | None:
    """(K N/m, C N·s/m) of the Voigt–Kelvin wall a MuJoCo contact is, or None where it is none.

    MuJoCo's constraint obeys a + d·(b·v + k·r) = (1 − d)·a₀ along the normal (a₀ the
    acceleration without the contact, r the signed distance). With a constant impedance
    d = d0 = dwidth the contact force on the effective mass m is m·d·(k·δ + b·δ̇) + d·u: a spring
    K = m·d·k and damper C = m·d·b, plus a share d of the applied force u taken up at once. Only
    when d ≤ :data:`EQUIVALENT_MAX_IMPEDANCE` is that share negligible and the wall a Voigt–Kelvin
    one; direct solref then gives K = m·stiffness, C = m·damping, standard solref K =
    m/(timeconst·dampratio)², C = 2m/timeconst.
    """
    if p.world == "closed-form" or p.mj_solimp_d0 != p.mj_solimp_dwidth:
        return None
    d = p.mj_solimp_d0
    if d > EQUIVALENT_MAX_IMPEDANCE:
        return None
    m = effective_mass(p)
    if p.mj_solref == "direct":
        return m * p.mj_stiffness, m * p.mj_damping
    return m / (p.mj_timeconst * p.mj_dampratio) ** 2, 2.0 * m / p.mj_timeconst


def map_truth(p: Params) -> dict[str, float | None]:
    """The true map of a MuJoCo world: where the wall's surface is (the foot's ground: where it
    settles, ``wall + mj_settle``, its travel limit; the limit itself yields by micrometres), and
    the wall's K and C where it is a Voigt–Kelvin wall (:func:`equivalent_wall`), else None."""
    wall = p.wall + p.mj_settle if p.world == "mujoco-foot" else p.wall
    kc = equivalent_wall(p)
    return {"wall": wall, "stiffness": None if kc is None else kc[0], "damping": None if kc is None else kc[1]}


def weight(p: Params) -> float:
    """The palm's (foot's) weight, N."""
    return p.mass * GRAVITY


def settle_time(p: Params, load: float) -> float:
    """How long the foot's ground takes to sink its whole travel under a steady ``load`` N, s
    (inf when the load does not exceed the yield force)."""
    if load <= p.mj_ground_yield:
        return math.inf
    return p.mj_settle * p.mj_ground_damping / (load - p.mj_ground_yield)


Solimp = tuple[float, float, float, float, float]
MUJOCO_SOLIMP: Solimp = (0.9, 0.95, 0.001, 0.5, 2.0)
"""MuJoCo's default solimp (and solref "0.02 1"): the contacts a world does not set, e.g. the table's."""


def _solimp(p: Params) -> Solimp:
    return (p.mj_solimp_d0, p.mj_solimp_dwidth, p.mj_solimp_width, p.mj_solimp_midpoint, p.mj_solimp_power)


def impedance(p: Params | Solimp, r: float) -> float:
    """MuJoCo's impedance d at penetration r ≥ 0 m (solimp's polynomial sigmoid from d0 to dwidth)."""
    d0, dw, width, mid, power = _solimp(p) if isinstance(p, Params) else p
    x = min(max(r / width, 0.0), 1.0)
    if power == 1.0 or x in (0.0, 1.0):
        y = x
    elif x <= mid:
        y = x**power / mid ** (power - 1.0)
    else:
        y = 1.0 - (1.0 - x) ** power / (1.0 - mid) ** (power - 1.0)
    return d0 + y * (dw - d0)


def rest_penetration(p: Params, load: float) -> float:
    """How far a steady ``load`` (N, pressing the contact's effective mass into the wall) sinks
    into a MuJoCo contact, m: the rest point of a + d·(b·v + k·r) = (1 − d)·a₀ with v = a = 0,
    a₀ = load/m. Standard solref: r = a₀·(1 − d)·(dwidth·timeconst·dampratio/d)²; direct:
    r = a₀·(1 − d)·dwidth²/(stiffness·d²) (the docs' formulas for a constant impedance d = dwidth,
    here with d = d(r), solved as a fixed point)."""
    if p.mj_solref == "standard":
        return rest_depth(load / effective_mass(p), (p.mj_timeconst, p.mj_dampratio), _solimp(p))
    return rest_depth(load / effective_mass(p), (-p.mj_stiffness, -p.mj_damping), _solimp(p))


def rest_depth(a0: float, solref: tuple[float, float], solimp: Solimp) -> float:
    """The rest penetration (m) of a MuJoCo contact pressed with a constraint-space acceleration
    a0 (m/s²), for MJCF ``solref`` (positive: timeconst, dampratio; negative: −stiffness,
    −damping) and ``solimp`` (see :func:`rest_penetration`)."""
    dw = solimp[1]
    r = 0.0
    for _ in range(200):
        d = impedance(solimp, r)
        if solref[0] > 0:
            nxt = a0 * (1.0 - d) * (dw * solref[0] * solref[1] / d) ** 2
        else:
            nxt = a0 * (1.0 - d) * dw * dw / (-solref[0] * d * d)
        if abs(nxt - r) <= 1e-12 * max(nxt, 1e-30):
            return nxt
        r = 0.5 * (r + nxt)  # damped: d(r) rises with r, so the plain iteration can oscillate
    return r


def softness_bound(p: Params, push: float, speed: float) -> float:
    """The deepest a palm that hits the wall at ``speed`` m/s under a push of at most ``push`` N
    can go into a MuJoCo contact, m (the "stated softness").

    Standard solref: along the normal the contact is a critically damped (dampratio 1) or
    stiffer-damped oscillator of time constant τ = timeconst·dampratio·dwidth/d, τ largest at the
    softest impedance d0; a critically damped oscillator from velocity v under a steady load goes
    no deeper than its rest point plus v·τ/e (r(t) = r_rest·(1 − (1 + t/τ)e^{−t/τ}) + v·t·e^{−t/τ}).
    Direct solref with a constant impedance: a Voigt–Kelvin wall K = m·stiffness (any damping ≥ 0
    only takes energy out), so ½K·r² ≤ ½m·v² + F·r: r ≤ F/K + √((F/K)² + m·v²/K).
    """
    m = effective_mass(p)
    if p.mj_solref == "standard":
        tau = p.mj_timeconst * p.mj_dampratio * p.mj_solimp_dwidth / p.mj_solimp_d0
        return rest_penetration(p, push) + speed * tau / math.e
    k = m * p.mj_stiffness * (min(p.mj_solimp_d0, p.mj_solimp_dwidth) / p.mj_solimp_dwidth) ** 2
    s = push / k
    return s + math.sqrt(s * s + m * speed * speed / k)
