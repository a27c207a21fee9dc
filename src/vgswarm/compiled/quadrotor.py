"""A quadrotor as a rigid body, flown by a cascaded autopilot that takes velocity commands.

The autopilot follows a multirotor flight stack's cascade (velocity -> attitude -> body rate ->
motor mixing), each stage a named kernel:

1. :func:`velocity_loop`: the velocity error (with an integral, which cancels drag and steady
   wind) gives a desired acceleration, clipped to the vehicle's acceleration limit; with
   gravity it is the thrust vector the vehicle wants, tilted at most ``max_tilt``.
2. :func:`attitude_loop`: the tilt error between the body's thrust axis and the wanted one
   gives roll and pitch rates (reduced attitude, tilt before heading); the yaw-rate command is
   the body's z rate.
3. :func:`rate_loop`: the rate error gives an angular acceleration and so the torque.
4. :func:`mix`: collective thrust and torques become four rotor thrusts (X layout), yaw
   given up first when a rotor saturates, then rotor speed commands.

The body (:func:`rigid_body_step`): first-order motors, thrust and reaction torque of each
rotor, linear body drag and rotor (H-force) drag against the air velocity (wind), Newton-Euler
equations, integrated semi-implicitly at ``inner`` steps per physics step.

Frames: world ENU, body FLU (x nose, y left, z up); the attitude is the unit quaternion
``(w, x, y, z)`` from body to world. Rotors: 0 front-right and 1 back-left spin
counter-clockwise seen from above, 2 front-left and 3 back-right clockwise.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from vgswarm.compiled import inline, jit

GRAVITY_MPS2 = 9.80665

# Rotor layout (X): direction of each arm (unit multiples of arm / sqrt 2) and spin (+1: CCW).
ROTOR_X = np.array([1.0, -1.0, 1.0, -1.0])
ROTOR_Y = np.array([-1.0, 1.0, 1.0, -1.0])
ROTOR_SPIN = np.array([1.0, 1.0, -1.0, -1.0])


class Airframe(NamedTuple):
    """Per-body airframe and autopilot settings, each an array of shape ``(b,)`` (``inertia``
    ``(b, 3)``: Ixx, Iyy, Izz about the FLU axes)."""

    mass: np.ndarray
    inertia: np.ndarray
    arm: np.ndarray  # centre to rotor axis (m)
    thrust_coeff: np.ndarray  # N / (rad/s)^2
    torque_coeff: np.ndarray  # N m / (rad/s)^2
    rotor_min: np.ndarray  # rad/s
    rotor_max: np.ndarray  # rad/s
    motor_tau: np.ndarray  # s
    drag_xy: np.ndarray  # N / (m/s), along the body's x and y
    drag_z: np.ndarray  # N / (m/s), along the body's z
    rotor_drag: np.ndarray  # N / (m/s) / (rad/s), each rotor, across its axis
    max_tilt: np.ndarray  # rad
    attitude_gain: np.ndarray  # 1/s
    rate_gain: np.ndarray  # 1/s
    max_body_rate: np.ndarray  # rad/s (roll and pitch)
    velocity_gain: np.ndarray  # 1/s
    velocity_integral_gain: np.ndarray  # 1/s^2
    max_accel: np.ndarray  # m/s^2
    max_speed: np.ndarray  # m/s
    max_yaw_rate: np.ndarray  # rad/s


class Attitude(NamedTuple):
    """What a quadrotor has beyond a point's state, updated in place: ``quaternion (b, 4)``
    body to world, ``body_rate (b, 3)`` (FLU, rad/s), ``rotor_speed (b, 4)`` (rad/s) and the
    autopilot's ``velocity_integral (b, 3)`` (m)."""

    quaternion: np.ndarray
    body_rate: np.ndarray
    rotor_speed: np.ndarray
    velocity_integral: np.ndarray


class Wrench(NamedTuple):
    """Collective thrust (N) and body torques (N m) the autopilot asks for."""

    thrust: float
    tx: float
    ty: float
    tz: float


@inline
def rotation(q):
    """The rotation matrix of unit quaternion ``q`` (w, x, y, z), body to world."""
    w, x, y, z = q[0], q[1], q[2], q[3]
    r = np.empty((3, 3))
    r[0, 0] = 1.0 - 2.0 * (y * y + z * z)
    r[0, 1] = 2.0 * (x * y - w * z)
    r[0, 2] = 2.0 * (x * z + w * y)
    r[1, 0] = 2.0 * (x * y + w * z)
    r[1, 1] = 1.0 - 2.0 * (x * x + z * z)
    r[1, 2] = 2.0 * (y * z - w * x)
    r[2, 0] = 2.0 * (x * z - w * y)
    r[2, 1] = 2.0 * (y * z + w * x)
    r[2, 2] = 1.0 - 2.0 * (x * x + y * y)
    return r


@jit
def level_quaternion(yaw, out):
    """The quaternion of a level body heading ``yaw`` (rad, counter-clockwise from east)."""
    out[0], out[1], out[2], out[3] = math.cos(0.5 * yaw), 0.0, 0.0, math.sin(0.5 * yaw)


@jit
def heading(q) -> float:
    """The heading (rad, [-pi, pi]) of the body's nose projected on the ground."""
    w, x, y, z = q[0], q[1], q[2], q[3]
    return math.atan2(2.0 * (x * y + w * z), 1.0 - 2.0 * (y * y + z * z))


@jit
def velocity_loop(af, i, att, v, sx, sy, sz, dt):
    """Step 1: the thrust vector (world, N) body ``i`` wants for the world-frame velocity
    set-point ``(sx, sy, sz)``, its integral updated (held while the acceleration limit
    binds, against wind-up)."""
    scale = min(1.0, af.max_speed[i] / max(math.sqrt(sx * sx + sy * sy + sz * sz), 1e-12))
    e0, e1, e2 = sx * scale - v[0], sy * scale - v[1], sz * scale - v[2]
    held = att.velocity_integral[i]
    kp, ki = af.velocity_gain[i], af.velocity_integral_gain[i]
    a0, a1, a2 = kp * e0 + ki * held[0], kp * e1 + ki * held[1], kp * e2 + ki * held[2]
    norm = math.sqrt(a0 * a0 + a1 * a1 + a2 * a2)
    if norm > af.max_accel[i]:
        limit = af.max_accel[i] / norm
        a0, a1, a2 = a0 * limit, a1 * limit, a2 * limit
    else:
        held[0], held[1], held[2] = held[0] + e0 * dt, held[1] + e1 * dt, held[2] + e2 * dt
    m = af.mass[i]
    fz = max(m * (a2 + GRAVITY_MPS2), 0.1 * m * GRAVITY_MPS2)  # never ask to fall freely
    fx, fy = m * a0, m * a1
    across = math.sqrt(fx * fx + fy * fy)
    most = fz * math.tan(af.max_tilt[i])
    if across > most:
        fx, fy = fx * most / across, fy * most / across
    return fx, fy, fz


@jit
def attitude_loop(af, i, r, fx, fy, fz, yaw_rate_setpoint):
    """Step 2: body-rate set-points (FLU) that turn the thrust axis ``r[:, 2]`` towards the
    wanted thrust direction, and the collective thrust: the wanted force along the axis."""
    f = math.sqrt(fx * fx + fy * fy + fz * fz)
    dx, dy, dz = fx / f, fy / f, fz / f
    bx, by, bz = r[0, 2], r[1, 2], r[2, 2]
    # the axis of the tilt error (its length the sine of the angle), world then body frame
    ex, ey, ez = by * dz - bz * dy, bz * dx - bx * dz, bx * dy - by * dx
    e_roll = r[0, 0] * ex + r[1, 0] * ey + r[2, 0] * ez
    e_pitch = r[0, 1] * ex + r[1, 1] * ey + r[2, 1] * ez
    limit = af.max_body_rate[i]
    p = min(max(af.attitude_gain[i] * e_roll, -limit), limit)
    q = min(max(af.attitude_gain[i] * e_pitch, -limit), limit)
    yr = min(max(yaw_rate_setpoint, -af.max_yaw_rate[i]), af.max_yaw_rate[i])
    thrust = max(fx * bx + fy * by + fz * bz, 0.0)
    return p, q, yr, thrust


@jit
def rate_loop(af, i, w, p, q, r, thrust):
    """Step 3: the torques that bring body rates ``w`` to ``(p, q, r)`` within about one
    ``1 / rate_gain``, gyroscopic coupling included."""
    j = af.inertia[i]
    k = af.rate_gain[i]
    ax, ay, az = k * (p - w[0]), k * (q - w[1]), k * (r - w[2])
    hx, hy, hz = j[0] * w[0], j[1] * w[1], j[2] * w[2]
    tx = j[0] * ax + (w[1] * hz - w[2] * hy)
    ty = j[1] * ay + (w[2] * hx - w[0] * hz)
    tz = j[2] * az + (w[0] * hy - w[1] * hx)
    return Wrench(thrust, tx, ty, tz)


@jit
def mix(af, i, wrench, out):
    """Step 4: rotor speed commands ``out (4,)`` for the wrench: thrust and roll/pitch first;
    the yaw torque is scaled down until no rotor leaves its range, then rotors are clipped."""
    kf = af.thrust_coeff[i]
    d = af.arm[i] / math.sqrt(2.0)
    c = af.torque_coeff[i] / kf
    lo, hi = kf * af.rotor_min[i] ** 2, kf * af.rotor_max[i] ** 2
    f = np.empty(4)
    yaw_share = 1.0
    for k in range(4):
        f[k] = (wrench.thrust / 4.0 + wrench.tx * ROTOR_Y[k] / (4.0 * d)
                - wrench.ty * ROTOR_X[k] / (4.0 * d))  # fmt: skip
        delta = -ROTOR_SPIN[k] * wrench.tz / (4.0 * c)
        if delta > 0.0 and f[k] + delta > hi:
            yaw_share = min(yaw_share, max(hi - f[k], 0.0) / delta)
        elif delta < 0.0 and f[k] + delta < lo:
            yaw_share = min(yaw_share, max(f[k] - lo, 0.0) / -delta)
    for k in range(4):
        fk = f[k] - yaw_share * ROTOR_SPIN[k] * wrench.tz / (4.0 * c)
        out[k] = math.sqrt(min(max(fk, lo), hi) / kf)


@jit
def rigid_body_step(bodies, att, af, i, command, wind, dt):
    """Body ``i`` over ``dt`` seconds: motors towards ``command (4,)``, rotor forces and
    torques, drag against the air (``wind (3,)``, world), then Newton-Euler, semi-implicit
    (velocities first, positions and attitude with the new ones). The ground stops descent."""
    omega = att.rotor_speed[i]
    follow = dt / (af.motor_tau[i] + dt)
    kf, km, d = af.thrust_coeff[i], af.torque_coeff[i], af.arm[i] / math.sqrt(2.0)
    thrust = tx = ty = tz = spin = 0.0
    for k in range(4):
        omega[k] = omega[k] + (command[k] - omega[k]) * follow
        fk = kf * omega[k] * omega[k]
        thrust += fk
        tx += ROTOR_Y[k] * d * fk
        ty -= ROTOR_X[k] * d * fk
        tz -= ROTOR_SPIN[k] * km * omega[k] * omega[k]
        spin += omega[k]
    q, w = att.quaternion[i], att.body_rate[i]
    r = rotation(q)
    v, p = bodies.velocity[i], bodies.position[i]
    ax, ay, az = v[0] - wind[0], v[1] - wind[1], v[2] - wind[2]  # air velocity, world
    ux = r[0, 0] * ax + r[1, 0] * ay + r[2, 0] * az
    uy = r[0, 1] * ax + r[1, 1] * ay + r[2, 1] * az
    uz = r[0, 2] * ax + r[1, 2] * ay + r[2, 2] * az
    across = af.drag_xy[i] + af.rotor_drag[i] * spin
    fx, fy, fz = -across * ux, -across * uy, thrust - af.drag_z[i] * uz
    m = af.mass[i]
    for x in range(3):
        v[x] += (r[x, 0] * fx + r[x, 1] * fy + r[x, 2] * fz) / m * dt
    v[2] -= GRAVITY_MPS2 * dt
    for x in range(3):
        p[x] += v[x] * dt
    if p[2] < 0.0:
        p[2] = 0.0
        v[2] = max(v[2], 0.0)
    j = af.inertia[i]
    hx, hy, hz = j[0] * w[0], j[1] * w[1], j[2] * w[2]
    w0 = w[0] + (tx - (w[1] * hz - w[2] * hy)) / j[0] * dt
    w1 = w[1] + (ty - (w[2] * hx - w[0] * hz)) / j[1] * dt
    w2 = w[2] + (tz - (w[0] * hy - w[1] * hx)) / j[2] * dt
    w[0], w[1], w[2] = w0, w1, w2
    _turn(q, w0, w1, w2, dt)


@inline
def _turn(q, wx, wy, wz, dt):
    """``q`` turned by body rates ``(wx, wy, wz)`` over ``dt``: q' = q + dt/2 q (0, w),
    renormalised."""
    h = 0.5 * dt
    w, x, y, z = q[0], q[1], q[2], q[3]
    q[0] = w - h * (x * wx + y * wy + z * wz)
    q[1] = x + h * (w * wx + y * wz - z * wy)
    q[2] = y + h * (w * wy + z * wx - x * wz)
    q[3] = z + h * (w * wz + x * wy - y * wx)
    n = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    for k in range(4):
        q[k] /= n


@jit
def fly(bodies, att, af, i, sx, sy, sz, yaw_rate_setpoint, wind, dt, inner):
    """Body ``i`` over one physics step of ``dt`` seconds in ``inner`` equal steps, the
    autopilot running at each: world-frame velocity set-point ``(sx, sy, sz)``, yaw-rate
    set-point (rad/s). Its yaw and yaw rate (about world z) are refreshed from the attitude."""
    h = dt / inner
    command = np.empty(4)
    for _ in range(inner):
        r = rotation(att.quaternion[i])
        fx, fy, fz = velocity_loop(af, i, att, bodies.velocity[i], sx, sy, sz, h)
        p, q, yr, thrust = attitude_loop(af, i, r, fx, fy, fz, yaw_rate_setpoint)
        mix(af, i, rate_loop(af, i, att.body_rate[i], p, q, yr, thrust), command)
        rigid_body_step(bodies, att, af, i, command, wind, h)
    q, w = att.quaternion[i], att.body_rate[i]
    r = rotation(q)
    bodies.yaw[i] = heading(q)
    bodies.yaw_rate[i] = r[2, 0] * w[0] + r[2, 1] * w[1] + r[2, 2] * w[2]


@jit
def hover(att, af, i, yaw):
    """Body ``i`` level at ``yaw``, at rest, rotors at hover speed, integral cleared."""
    level_quaternion(yaw, att.quaternion[i])
    speed = math.sqrt(af.mass[i] * GRAVITY_MPS2 / (4.0 * af.thrust_coeff[i]))
    for k in range(4):
        att.rotor_speed[i, k] = min(max(speed, af.rotor_min[i]), af.rotor_max[i])
    for x in range(3):
        att.body_rate[i, x] = 0.0
        att.velocity_integral[i, x] = 0.0


@jit
def tilt(q) -> float:
    """The angle (rad) between the body's z axis and the vertical."""
    return math.acos(min(max(1.0 - 2.0 * (q[1] * q[1] + q[2] * q[2]), -1.0), 1.0))


@jit
def roll_pitch(q):
    """Roll (rad, positive right side down) and pitch (rad, positive nose up) of ``q``."""
    w, x, y, z = q[0], q[1], q[2], q[3]
    roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    pitch = -math.asin(min(max(2.0 * (w * y - z * x), -1.0), 1.0))
    return roll, pitch


@jit
def roll_pitch_all(quaternion, out):
    """Roll and pitch of every row of ``quaternion (b, 4)`` into ``out (b, 2)``."""
    for i in range(quaternion.shape[0]):
        out[i, 0], out[i, 1] = roll_pitch(quaternion[i])
    return out
