"""A quadrotor and its cascaded autopilot as plain NumPy, one body at a time, with vectors and
matrices: the reference :mod:`vgswarm.compiled.quadrotor` is checked against.

Autopilot: velocity error (plus integral) -> acceleration (clipped) -> thrust vector (tilt
limited) -> body rates from the tilt error (reduced attitude) and the yaw-rate command ->
torques from the rate error (plus gyroscopic term) -> rotor thrusts (X mixer, yaw given up
first) -> rotor speeds. Body: first-order motors, rotor thrust and reaction torque, linear and
rotor drag against the air, Newton-Euler, semi-implicit Euler.
"""

from __future__ import annotations

import numpy as np

G = 9.80665
E3 = np.array([0.0, 0.0, 1.0])
ARM_X = np.array([1.0, -1.0, 1.0, -1.0])
ARM_Y = np.array([-1.0, 1.0, 1.0, -1.0])
SPIN = np.array([1.0, 1.0, -1.0, -1.0])


def rotation_matrix(q: np.ndarray) -> np.ndarray:
    w, x, y, z = q
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])  # fmt: skip


def quaternion_product(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    w1, v1 = a[0], a[1:]
    w2, v2 = b[0], b[1:]
    return np.concatenate([[w1 * w2 - v1 @ v2], w1 * v2 + w2 * v1 + np.cross(v1, v2)])


def autopilot(af: dict, s: dict, v_sp: np.ndarray, yaw_rate_sp: float, dt: float) -> np.ndarray:
    """Rotor speed commands (4,) for world velocity set-point ``v_sp``; updates the integral."""
    speed = np.linalg.norm(v_sp)
    v_sp = v_sp * min(1.0, af["max_speed"] / max(speed, 1e-12))
    error = v_sp - s["v"]
    accel = af["velocity_gain"] * error + af["velocity_integral_gain"] * s["integral"]
    if np.linalg.norm(accel) > af["max_accel"]:
        accel = accel * af["max_accel"] / np.linalg.norm(accel)
    else:
        s["integral"] = s["integral"] + error * dt
    m = af["mass"]
    force = m * accel + m * G * E3
    force[2] = max(force[2], 0.1 * m * G)
    most = force[2] * np.tan(af["max_tilt"])
    if np.linalg.norm(force[:2]) > most:
        force[:2] *= most / np.linalg.norm(force[:2])
    r = rotation_matrix(s["q"])
    axis = r[:, 2]
    tilt_error = r.T @ np.cross(axis, force / np.linalg.norm(force))
    rates = np.clip(af["attitude_gain"] * tilt_error[:2], -af["max_body_rate"], af["max_body_rate"])
    yaw_rate = np.clip(yaw_rate_sp, -af["max_yaw_rate"], af["max_yaw_rate"])
    rate_sp = np.array([rates[0], rates[1], yaw_rate])
    thrust = max(force @ axis, 0.0)
    inertia = np.asarray(af["inertia"])
    w = s["w"]
    torque = inertia * (af["rate_gain"] * (rate_sp - w)) + np.cross(w, inertia * w)
    d = af["arm"] / np.sqrt(2.0)
    c = af["torque_coeff"] / af["thrust_coeff"]
    base = thrust / 4 + torque[0] * ARM_Y / (4 * d) - torque[1] * ARM_X / (4 * d)
    yaw = -SPIN * torque[2] / (4 * c)
    lo = af["thrust_coeff"] * af["rotor_min"] ** 2
    hi = af["thrust_coeff"] * af["rotor_max"] ** 2
    share = 1.0
    for k in range(4):
        if yaw[k] > 0 and base[k] + yaw[k] > hi:
            share = min(share, max(hi - base[k], 0.0) / yaw[k])
        elif yaw[k] < 0 and base[k] + yaw[k] < lo:
            share = min(share, max(base[k] - lo, 0.0) / -yaw[k])
    rotor_thrust = np.clip(base + share * yaw, lo, hi)
    return np.sqrt(rotor_thrust / af["thrust_coeff"])


def body_step(af: dict, s: dict, command: np.ndarray, wind: np.ndarray, dt: float) -> None:
    """Motors, forces and torques, then the state over ``dt`` (in place)."""
    s["omega"] = s["omega"] + (command - s["omega"]) * (dt / (af["motor_tau"] + dt))
    f = af["thrust_coeff"] * s["omega"] ** 2
    d = af["arm"] / np.sqrt(2.0)
    torque = np.array([
        np.sum(ARM_Y * d * f), -np.sum(ARM_X * d * f),
        -np.sum(SPIN * af["torque_coeff"] * s["omega"] ** 2),
    ])  # fmt: skip
    r = rotation_matrix(s["q"])
    air = r.T @ (s["v"] - wind)
    across = af["drag_xy"] + af["rotor_drag"] * np.sum(s["omega"])
    force_body = np.array([-across * air[0], -across * air[1], f.sum() - af["drag_z"] * air[2]])
    s["v"] = s["v"] + (r @ force_body / af["mass"] - G * E3) * dt
    s["p"] = s["p"] + s["v"] * dt
    if s["p"][2] < 0:
        s["p"][2] = 0.0
        s["v"][2] = max(s["v"][2], 0.0)
    inertia = np.asarray(af["inertia"])
    w = s["w"]
    s["w"] = w + (torque - np.cross(w, inertia * w)) / inertia * dt
    q = s["q"] + 0.5 * dt * quaternion_product(s["q"], np.concatenate([[0.0], s["w"]]))
    s["q"] = q / np.linalg.norm(q)


def fly(af: dict, s: dict, v_sp: np.ndarray, yaw_rate_sp: float, wind: np.ndarray, dt: float,
        inner: int) -> None:  # fmt: skip
    """One physics step of ``dt`` in ``inner`` autopilot-and-body steps."""
    h = dt / inner
    for _ in range(inner):
        command = autopilot(af, s, v_sp, yaw_rate_sp, h)
        body_step(af, s, command, wind, h)
