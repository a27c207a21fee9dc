"""The quadrotor's rigid body (:func:`vgswarm.compiled.quadrotor.rigid_body_step`) against
RotorPy (spencerfolk/rotorpy, ``Multirotor``), an independent multirotor simulator, flown
open loop through the same rotor-speed commands.

One airframe (AirSim-like: 1 kg, inertia (0.0066, 0.0081, 0.0126) kg m^2, arm 0.2275 m,
k_f 9.31e-6, k_m 1.24e-7, rotors 60..669.9 rad/s, motor tau 0.02 s) is given to both: RotorPy
gets our rotor positions (X, arms at 45 degrees, our order) and the sign of each rotor's
reaction torque about body +z (RotorPy's ``rotor_directions``: +1 for a clockwise rotor, as in
its PX4 quad-X parameters), ``k_eta = thrust_coeff``, ``k_m = torque_coeff``, ``tau_m``, the
same inertia, and our gravity (RotorPy fixes ``g = 9.81`` in its constructor; left so, the two
would part by 15 mm in height over 3 s for that alone). Both start level at hover (heading
0.4 rad, 30 m up, so the ground is never reached) and are stepped at 1 ms for 3 s with the
same commands: (a) hover speeds; (b) a roll doublet (left rotors +3 %, right -3 % for 0.2 s,
then the other way for 0.2 s); (c) a yaw step (clockwise pair +3 %, counter-clockwise pair
-3 %); (d) a collective step of +5 %.

Two sets of physics:

- no aerodynamics: RotorPy ``aero=False``, our drag coefficients 0 — thrust, reaction
  torque, motors, gravity and the rigid body only;
- rotor drag in a steady wind of (4, -2, 0.5) m/s: RotorPy ``aero=True`` with only ``k_d``
  (= our ``rotor_drag_coeff``, 1e-4) non-zero, cases (a) and (d). The models share only this
  term, and only while every rotor turns at the same speed and the body does not rotate:
  RotorPy applies each rotor's drag at its hub, from the airspeed there (the body's plus
  rate x arm), whereas ours applies the sum at the centre of mass from the body's airspeed.
  So RotorPy has a yaw damping of k_d * sum(omega) * arm^2 (about 0.011 N m s, a 1.2 s time
  constant for this airframe) and a yaw moment from differential rotor speeds in wind that
  ours lacks, and cases (b) and (c) differ by design (measured: 0.22 m and 1.4 degrees after
  the roll doublet, 49 degrees of heading after the yaw step).
  RotorPy's quadratic frame drag (c_D), induced inflow (k_z), translational lift (k_h) and
  flapping (k_flap) have no counterpart here (ours: linear body drag), and are 0 / off.

What is compared at every step: position, velocity, attitude (the angle of R_ours^T R_rotorpy,
free of the quaternion order w,x,y,z vs x,y,z,w and of its sign), body rates and rotor speeds.
The differences are those of the integrators alone: ours is semi-implicit Euler with an
implicit-Euler motor (omega += (cmd - omega) dt / (tau + dt)), RotorPy scipy's RK45 over each
1 ms step; they are O(dt) (measured: halving dt halves every one). The tolerances (table
``BOUNDS``) are about twice the differences measured at 1 ms (RotorPy 3.0.0, scipy 1.17): at
most 13 mm, 0.5 mm/s, 0.17 degrees and 0.011 rad/s over 3 s; the motions compared are metres
and tens of degrees (see ``test_commands_make_the_bodies_move``).
"""

import numpy as np
import pytest
from rotorpy.vehicles.multirotor import Multirotor
from scipy.spatial.transform import Rotation

from vgswarm.compiled.quadrotor import GRAVITY_MPS2, ROTOR_SPIN, ROTOR_X, ROTOR_Y, rigid_body_step
from vgswarm.compiled.vehicles import Bodies
from vgswarm.config import AirframeSpec, VehicleSpec
from vgswarm.sim.vehicles import airframe_arrays, resting_attitude

AIRFRAME = dict(
    mass_kg=1.0, inertia_kgm2=(0.0066, 0.0081, 0.0126), arm_m=0.2275, thrust_coeff=9.31e-6,
    torque_coeff=1.24e-7, rotor_speed_min_rads=60.0, rotor_speed_max_rads=669.9,
    motor_tau_s=0.02, drag_coeff_xy=0.0, drag_coeff_z=0.0, rotor_drag_coeff=0.0,
    max_tilt_deg=35.0, attitude_gain=6.0, rate_gain=20.0, max_body_rate_rads=4.0,
    velocity_integral_gain=0.0,
)  # fmt: skip
ROTOR_DRAG = 1e-4  # N / (m/s) / (rad/s), the rotor-drag case
WIND = np.array([4.0, -2.0, 0.5])  # m/s, world, the rotor-drag case
DT, DURATION = 1e-3, 3.0
START, YAW = np.array([1.0, 2.0, 30.0]), 0.4

# Largest difference allowed over the run: position (m), velocity (m/s), attitude (degrees),
# body rate (rad/s), rotor speed (rad/s). About twice what was measured (in the comment).
BOUNDS = {
    # no aerodynamics; measured: hover 0 (to rounding), roll doublet 6.4 mm, 0.25 mm/s,
    # 0.083 deg, 0.0052 rad/s, 0.28 rad/s; yaw step 6 um, 2 um/s, 0.045 deg, 1.1e-4 rad/s,
    # 0.14 rad/s; collective step 1.2 mm, 0.18 mm/s, 0, 0, 0.23 rad/s
    ("none", "hover"): (1e-6, 1e-6, 1e-6, 1e-6, 1e-6),
    ("none", "roll"): (0.013, 5e-4, 0.17, 0.011, 0.6),
    ("none", "yaw"): (2e-5, 1e-5, 0.09, 2.5e-4, 0.3),
    ("none", "collective"): (0.0025, 4e-4, 1e-6, 1e-6, 0.5),
    # rotor drag in wind; measured: hover 1.3 mm, 0.15 mm/s, 0, 0, 0; collective step
    # 1.8 mm, 0.19 mm/s, 0, 0, 0.23 rad/s
    ("rotor_drag", "hover"): (0.0027, 3e-4, 1e-6, 1e-6, 1e-6),
    ("rotor_drag", "collective"): (0.0037, 4e-4, 1e-6, 1e-6, 0.5),
}


def airframe(rotor_drag: float):
    spec = VehicleSpec(airframe=AirframeSpec(**{**AIRFRAME, "rotor_drag_coeff": rotor_drag}))
    af, quadrotor = airframe_arrays([(spec, 1)])
    return af, quadrotor


def rotorpy_params(rotor_drag: float) -> dict:
    """RotorPy's parameters of the same airframe."""
    a = AIRFRAME
    d = a["arm_m"] / np.sqrt(2.0)
    return {
        "mass": a["mass_kg"], "Ixx": a["inertia_kgm2"][0], "Iyy": a["inertia_kgm2"][1],
        "Izz": a["inertia_kgm2"][2], "Ixy": 0.0, "Ixz": 0.0, "Iyz": 0.0,
        "num_rotors": 4,
        "rotor_pos": {f"r{k + 1}": np.array([ROTOR_X[k] * d, ROTOR_Y[k] * d, 0.0])
                      for k in range(4)},
        # RotorPy: the sign of each rotor's reaction torque about body +z (+1: clockwise)
        "rotor_directions": -ROTOR_SPIN,
        "rotor_speed_min": a["rotor_speed_min_rads"], "rotor_speed_max": a["rotor_speed_max_rads"],
        "k_eta": a["thrust_coeff"], "k_m": a["torque_coeff"],
        "k_d": rotor_drag, "k_z": 0.0, "k_h": 0.0, "k_flap": 0.0,
        "c_Dx": 0.0, "c_Dy": 0.0, "c_Dz": 0.0,
        "tau_m": a["motor_tau_s"], "motor_noise_std": 0.0,
    }  # fmt: skip


def commands(case: str, hover_speed: float) -> np.ndarray:
    """Rotor-speed commands ``(steps, 4)`` of a case, from hover."""
    steps = round(DURATION / DT)
    t = np.arange(steps) * DT
    c = np.full((steps, 4), hover_speed)
    if case == "roll":
        left_up = 0.03 * np.sign(ROTOR_Y)  # + rolls right side down (about +x forward)
        c[(t >= 0.5) & (t < 0.7)] *= 1.0 + left_up
        c[(t >= 0.7) & (t < 0.9)] *= 1.0 - left_up
    elif case == "yaw":
        c[t >= 0.5] *= 1.0 - 0.03 * ROTOR_SPIN  # clockwise pair up, counter-clockwise down
    elif case == "collective":
        c[t >= 0.5] *= 1.05
    return c


def fly_both(physics: str, case: str) -> dict[str, np.ndarray]:
    """Both models through a case; every step's states, ours and RotorPy's."""
    rotor_drag = ROTOR_DRAG if physics == "rotor_drag" else 0.0
    wind = WIND if physics == "rotor_drag" else np.zeros(3)
    af, quadrotor = airframe(rotor_drag)
    att = resting_attitude(np.array([YAW]), af, quadrotor)
    bodies = Bodies(START[None].copy(), np.zeros((1, 3)), np.array([YAW]), np.zeros(1))
    q = att.quaternion[0]
    state = {
        "x": START.copy(),
        "v": np.zeros(3),
        "q": np.r_[q[1:], q[0]],  # x, y, z, w
        "w": np.zeros(3),
        "wind": wind.copy(),
        "rotor_speeds": att.rotor_speed[0].copy(),
    }
    vehicle = Multirotor(
        rotorpy_params(rotor_drag),
        initial_state=state,
        control_abstraction="cmd_motor_speeds",
        aero=physics == "rotor_drag",
    )
    vehicle.g = GRAVITY_MPS2
    vehicle.weight = np.array([0.0, 0.0, -vehicle.mass * GRAVITY_MPS2])
    cmd = commands(case, att.rotor_speed[0, 0])
    # our gravity took: at hover in still air RotorPy's vehicle does not accelerate
    still = {**state, "wind": np.zeros(3)}
    assert np.abs(vehicle.statedot(still, {"cmd_motor_speeds": cmd[0]}, DT)["vdot"]).max() < 1e-9

    keys = ("x", "v", "R", "w", "rotor_speeds")
    ours: dict[str, list] = {k: [] for k in keys}
    theirs: dict[str, list] = {k: [] for k in keys}
    for c in cmd:
        rigid_body_step(bodies, att, af, 0, c, wind, DT)
        state = vehicle.step(state, {"cmd_motor_speeds": c}, DT)
        q = att.quaternion[0]
        for out, values in (
            (ours, (bodies.position[0], bodies.velocity[0], np.r_[q[1:], q[0]],
                    att.body_rate[0], att.rotor_speed[0])),
            (theirs, (state["x"], state["v"], state["q"], state["w"], state["rotor_speeds"])),
        ):  # fmt: skip
            for k, value in zip(keys, values, strict=True):
                out[k].append(Rotation.from_quat(value).as_matrix() if k == "R" else value.copy())
    return {f"{who}_{k}": np.array(d[k]) for who, d in (("ours", ours), ("rp", theirs))
            for k in keys}  # fmt: skip


def differences(run: dict[str, np.ndarray]) -> np.ndarray:
    """The largest difference over the run of position, velocity, attitude (degrees), body
    rate and rotor speed."""
    # the angle of R_ours^T R_rotorpy from |R_ours - R_rotorpy| = 2 sqrt(2) sin(angle / 2)
    # (exact near 0, where the trace's arccos is not)
    chord = np.linalg.norm(run["ours_R"] - run["rp_R"], axis=(1, 2)) / (2.0 * np.sqrt(2.0))
    return np.array([
        np.linalg.norm(run["ours_x"] - run["rp_x"], axis=1).max(),
        np.linalg.norm(run["ours_v"] - run["rp_v"], axis=1).max(),
        np.degrees(2.0 * np.arcsin(np.clip(chord, 0.0, 1.0))).max(),
        np.linalg.norm(run["ours_w"] - run["rp_w"], axis=1).max(),
        np.abs(run["ours_rotor_speeds"] - run["rp_rotor_speeds"]).max(),
    ])  # fmt: skip


_RUNS: dict[tuple[str, str], dict[str, np.ndarray]] = {}


def run_of(physics: str, case: str) -> dict[str, np.ndarray]:
    if (physics, case) not in _RUNS:
        _RUNS[(physics, case)] = fly_both(physics, case)
    return _RUNS[(physics, case)]


@pytest.mark.parametrize(("physics", "case"), list(BOUNDS))
def test_quadrotor_agrees_with_rotorpy(physics, case):
    found = differences(run_of(physics, case))
    names = ("position (m)", "velocity (m/s)", "attitude (deg)", "body rate (rad/s)",
             "rotor speed (rad/s)")  # fmt: skip
    for name, value, bound in zip(names, found, BOUNDS[(physics, case)], strict=True):
        assert value <= bound, f"{physics}/{case}: {name} differs by {value:.3g} > {bound:.3g}"


def test_commands_make_the_bodies_move():
    """The comparisons are not vacuous, and both models turn the right way: left rotors up
    roll the body right side down (+x), the clockwise pair up yaws it counter-clockwise seen
    from above (+z: a clockwise rotor's reaction torque on the body), and the collective step
    climbs."""
    t = np.arange(round(DURATION / DT)) * DT
    for who in ("ours", "rp"):
        roll = run_of("none", "roll")
        first = (t > 0.5) & (t < 0.7)
        assert roll[f"{who}_w"][first, 0].min() >= 0.0 and roll[f"{who}_w"][first, 0].max() > 2.0
        tilt = np.degrees(np.arccos(roll[f"{who}_R"][-1, 2, 2]))
        assert tilt > 25.0 and np.linalg.norm(roll[f"{who}_x"][-1] - START) > 10.0
        assert roll[f"{who}_x"][:, 2].min() > 5.0  # the ground is never reached
        yaw = run_of("none", "yaw")
        assert yaw[f"{who}_w"][-1, 2] > 1.0 and np.abs(yaw[f"{who}_w"][-1, :2]).max() < 1e-9
        climb = run_of("none", "collective")
        assert climb[f"{who}_x"][-1, 2] - START[2] > 2.5
        drift = run_of("rotor_drag", "hover")
        assert np.linalg.norm(drift[f"{who}_x"][-1] - START) > 3.0
