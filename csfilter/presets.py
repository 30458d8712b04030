"""The parameter presets: each a set of overrides of the defaults, with its description.

The impact speeds, forces and bounce figures in the descriptions are measured from the simulated
truth (a test re-measures them, so the text cannot drift from the simulation).
"""

from __future__ import annotations

from typing import Any

__all__ = ["PRESETS", "PRESET_DESCRIPTIONS"]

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
    # (foot height and a load cell's ground reaction force; 1 % of the packets lost). The filters
    # read that F/T column as what it is, the contact force λ (ft_model contact), with the world's
    # known applied force (gravity and the leg's push) as their input.
    "mujoco-foot": {
        "world": "mujoco-foot",
        "ft_model": "contact",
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
    "reaction force, and the filters read it so (ft_model contact: the reading is the contact force λ, the "
    "world's applied force, gravity and the leg's push, their known input); noise 0.5 N, 0.1 N resolution, one step "
    "of latency; position noise 0.5 mm; 1 % of the packets lost (the last one repeated).",
    "mujoco-soft-wall": "MuJoCo: a 1.1 kg palm pushed along a table (friction μ = 0.05: 0.54 N) by the guarded "
    "approach (0.05 m/s, at most 3 N; 2 N once it touches; each trial draws its gap, push and friction within "
    "±10 %) into a wall the filters do not know: MuJoCo's direct solref (stiffness 20000, damping 60 per kg, a "
    "constant impedance of 0.0001), a Voigt–Kelvin wall of K = 22000 N/m, C = 66 N·s/m (ζ = 0.21; the map's "
    "truth). Trial 0 touches after 0.49 s at 0.042 m/s (20 trials: 0.46–0.70 s, 0.031–0.042 m/s), peaks at "
    "6.6 N (5.2–6.8 N) and stays in contact (100 %), pressing 2.2 N (1.8–2.2 N) 99 µm into the wall (u/K). "
    "F/T: noise 0.1 N, 0.05 N resolution.",
}
