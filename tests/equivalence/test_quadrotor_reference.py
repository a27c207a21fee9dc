"""The compiled quadrotor and autopilot against the NumPy reference (tests/reference/
quadrotor.py): three different airframes flown through the same varying set-points, yaw-rate
commands and gusty air for 3 s; every state agrees to rounding."""

import numpy as np

from reference import quadrotor as reference
from vgswarm.compiled.vehicles import Bodies, Commands, Contacts, Dynamics, advance
from vgswarm.config import AirframeSpec, VehicleSpec
from vgswarm.sim.vehicles import VehicleParams, airframe_arrays, inner_steps, resting_attitude

AIRFRAME = dict(
    mass_kg=1.0,
    inertia_kgm2=(0.0066, 0.0081, 0.0126),
    arm_m=0.2275,
    thrust_coeff=9.31e-6,
    torque_coeff=1.24e-7,
    rotor_speed_min_rads=60.0,
    rotor_speed_max_rads=669.9,
    motor_tau_s=0.02,
    drag_coeff_xy=0.3,
    drag_coeff_z=0.3,
    rotor_drag_coeff=1e-4,
    max_tilt_deg=35.0,
    attitude_gain=6.0,
    rate_gain=20.0,
    max_body_rate_rads=4.0,
    velocity_integral_gain=1.0,
)


def vehicles():
    heavy = {
        **AIRFRAME,
        "mass_kg": 1.8,
        "inertia_kgm2": (0.02, 0.021, 0.035),
        "arm_m": 0.175,
        "thrust_coeff": 2.2e-5,
        "max_tilt_deg": 25.0,
    }
    return [
        (VehicleSpec(airframe=AirframeSpec(**AIRFRAME), tau_s=0.3), 1),
        (VehicleSpec(airframe=AirframeSpec(**heavy), tau_s=0.5, max_accel_mps2=2.0), 1),
        (VehicleSpec(airframe=AirframeSpec(**AIRFRAME), max_speed_mps=2.0, tau_s=0.2), 1),
    ]


def as_dict(af, i):
    return {
        name: (
            np.asarray(getattr(af, name)[i]) if name == "inertia" else float(getattr(af, name)[i])
        )
        for name in af._fields
    }


def test_compiled_quadrotor_matches_reference():
    rng = np.random.default_rng(7)
    specs = vehicles()
    af, quad = airframe_arrays(specs)
    b, steps, dt = 3, 300, 0.01
    yaw = np.array([0.3, -2.0, 1.0])
    attitude = resting_attitude(yaw, af, quad)
    position = rng.uniform(-5, 5, (b, 3)) + np.array([0.0, 0.0, 6.0])
    bodies = Bodies(position.copy(), np.zeros((b, 3)), yaw.copy(), np.zeros(b))
    states = [
        dict(
            p=position[i].copy(),
            v=np.zeros(3),
            q=attitude.quaternion[i].copy(),
            w=np.zeros(3),
            omega=attitude.rotor_speed[i].copy(),
            integral=np.zeros(3),
        )
        for i in range(b)
    ]
    # set-points that jump every 0.5 s, yaw rates, and air with gusts
    jumps = rng.uniform(-4, 4, (steps // 50 + 1, b, 3))
    velocity = np.repeat(jumps, 50, axis=0)[:steps]
    yaw_rate = np.repeat(rng.uniform(-1.5, 1.5, (steps // 50 + 1, b)), 50, axis=0)[:steps]
    wind = np.cumsum(rng.normal(0, 0.2, (steps, b, 3)), axis=0)
    limits = VehicleParams(*(np.ones(b) for _ in VehicleParams._fields))
    inner = inner_steps(dt)
    contacts = Contacts(
        np.full(b, 0.2), np.ones(b, bool), np.zeros((0, 4)), np.zeros((b, 0), bool), b
    )
    advance(
        bodies,
        attitude,
        Commands(velocity, yaw_rate, np.zeros(b, bool), wind),
        Dynamics(limits, af, quad, inner),
        dt,
        contacts,
        np.zeros(0, np.int64),
        False,
        np.zeros((4, 4), np.int64),
    )
    for i in range(b):
        frame, s = as_dict(af, i), states[i]
        for k in range(steps):
            reference.fly(frame, s, velocity[k, i], yaw_rate[k, i], wind[k, i], dt, inner)
        np.testing.assert_allclose(bodies.position[i], s["p"], rtol=0, atol=1e-8)
        np.testing.assert_allclose(bodies.velocity[i], s["v"], rtol=0, atol=1e-8)
        np.testing.assert_allclose(attitude.quaternion[i], s["q"], rtol=0, atol=1e-9)
        np.testing.assert_allclose(attitude.body_rate[i], s["w"], rtol=0, atol=1e-8)
        np.testing.assert_allclose(attitude.rotor_speed[i], s["omega"], rtol=1e-10, atol=1e-7)
    # the run flew: the bodies moved and tilted
    assert np.linalg.norm(bodies.position - position, axis=1).min() > 1.0
    assert np.abs(attitude.quaternion[:, 1:3]).max() > 0.05
