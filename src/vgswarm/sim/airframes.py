"""Quadrotor airframe presets (X layout) for :class:`vgswarm.config.AirframeSpec`.

Each preset's values, and where every one comes from, are in ``docs/airframes.md``. In short:

- ``airsim_quad``: AirSim's generic quad and SimpleFlight (microsoft/AirSim
  ``MultiRotorParams.hpp``, ``RotorParams.hpp``, ``simple_flight/firmware/Params.hpp``).
- ``h350``: a 350 mm captor with a Jetson Xavier NX: an estimate from parts, GWS 9x5 propeller data
  (UIUC, as AirSim uses it) and PX4 autopilot defaults.
- ``m200_v2``: DJI Matrice 200 V2: mass, wheelbase, top speed and tilt from DJI's specifications;
  rotors, inertia and drag estimated (drag set so that the published top speed is reached).
- ``dual_rotor``: the small simulated target, as an equivalent 0.8 kg quadrotor: an estimate.
- Drag terms follow RotorPy (spencerfolk/rotorpy) and PX4's Gazebo motor model (rotor drag).
- Autopilot gains and limits: PX4 defaults (``MC_*``, ``MPC_*``), SimpleFlight's for AirSim.
"""

from __future__ import annotations

PRESETS: dict[str, dict[str, object]] = {
    "airsim_quad": {
        "mass_kg": 1.0,
        "inertia_kgm2": (0.0067212, 0.0080407, 0.0142789),
        "arm_m": 0.2275,
        "thrust_coeff": 9.3144e-6,
        "torque_coeff": 1.2383e-7,
        "rotor_speed_max_rads": 669.857,
        "rotor_speed_min_rads": 33.49,
        "motor_tau_s": 0.005,
        "drag_coeff_xy": 0.0687,
        "drag_coeff_z": 0.404,
        "rotor_drag_coeff": 0.0,
        "max_tilt_deg": 32.727,
        "attitude_gain": 6.25,
        "rate_gain": 92.0,
        "max_body_rate_rads": 2.5,
        "velocity_integral_gain": 0.0,
    },
    "h350": {
        "mass_kg": 1.8,
        "inertia_kgm2": (0.0085, 0.0105, 0.0168),
        "arm_m": 0.175,
        "thrust_coeff": 9.3144e-6,
        "torque_coeff": 1.2383e-7,
        "rotor_speed_max_rads": 1000.0,
        "rotor_speed_min_rads": 100.0,
        "motor_tau_s": 0.03,
        "drag_coeff_xy": 0.153,
        "drag_coeff_z": 0.306,
        "rotor_drag_coeff": 1.96e-4,
        "max_tilt_deg": 45.0,
        "attitude_gain": 6.5,
        "rate_gain": 52.0,
        "max_body_rate_rads": 3.84,
        "velocity_integral_gain": 0.4,
    },
    "m200_v2": {
        "mass_kg": 4.69,
        "inertia_kgm2": (0.111, 0.121, 0.189),
        "arm_m": 0.3215,
        "thrust_coeff": 1.1866e-4,
        "torque_coeff": 2.965e-6,
        "rotor_speed_max_rads": 460.0,
        "rotor_speed_min_rads": 46.0,
        "motor_tau_s": 0.05,
        "drag_coeff_xy": 0.664,
        "drag_coeff_z": 1.33,
        "rotor_drag_coeff": 5.65e-4,
        "max_tilt_deg": 35.0,
        "attitude_gain": 6.5,
        "rate_gain": 21.0,
        "max_body_rate_rads": 3.84,
        "velocity_integral_gain": 0.4,
    },
    "dual_rotor": {
        "mass_kg": 0.8,
        "inertia_kgm2": (0.00226, 0.00288, 0.0045),
        "arm_m": 0.12,
        "thrust_coeff": 1.8412e-6,
        "torque_coeff": 1.624e-8,
        "rotor_speed_max_rads": 1650.0,
        "rotor_speed_min_rads": 165.0,
        "motor_tau_s": 0.02,
        "drag_coeff_xy": 0.0735,
        "drag_coeff_z": 0.147,
        "rotor_drag_coeff": 5.81e-5,
        "max_tilt_deg": 45.0,
        "attitude_gain": 6.5,
        "rate_gain": 71.0,
        "max_body_rate_rads": 3.84,
        "velocity_integral_gain": 0.4,
    },
}
