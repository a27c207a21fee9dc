"""The physics sub-steps of one control tick, compiled: vehicle dynamics and contact onsets.

The same arithmetic as :func:`vgswarm.sim.vehicles.step_vehicles`,
:func:`~vgswarm.sim.vehicles.command_to_world` and
:class:`~vgswarm.sim.collisions.CollisionMonitor`, in the same order, so the two agree bit for
bit (only + - * /, sqrt, min, max, sin, cos and the floored remainder, which the C library and
NumPy round alike here; a test checks whole episodes).
"""

from __future__ import annotations

import math

import numpy as np

from vgswarm.compiled import jit

# Event kinds, in the order CollisionMonitor names them.
EVENT_KINDS = ("captor-captor", "captor-target", "target-target", "captor-obstacle",
               "target-obstacle")  # fmt: skip


@jit
def _norm3(x: float, y: float, z: float) -> float:
    return math.sqrt(x * x + y * y + z * z)


@jit
def apart_for(position, radius, present, obstacles, reach, pairs, obst) -> bool:
    """:meth:`CollisionMonitor.apart_for`: no contact now, none possible within ``reach``."""
    b = position.shape[0]
    for i in range(b):
        for j in range(b):
            if pairs[i, j]:
                return False
        for j in range(obst.shape[1]):
            if obst[i, j]:
                return False
    for i in range(b):
        if not present[i]:
            continue
        gi = radius[i] + reach[i] + 1e-6
        for j in range(i + 1, b):
            if not present[j]:
                continue
            dx = position[i, 0] - position[j, 0]
            dy = position[i, 1] - position[j, 1]
            dz = position[i, 2] - position[j, 2]
            grown = gi + (radius[j] + reach[j] + 1e-6)
            if dx * dx + dy * dy + dz * dz < grown * grown:
                return False
        for j in range(obstacles.shape[0]):
            dx = position[i, 0] - obstacles[j, 0]
            dy = position[i, 1] - obstacles[j, 1]
            if math.sqrt(dx * dx + dy * dy) < obstacles[j, 2] + gi and (
                position[i, 2] - gi < obstacles[j, 3]
            ):
                return False
    return True


@jit
def _contacts(position, radius, present, obstacles, pairs, obst, n_captors, sub, events, count):
    """One :meth:`CollisionMonitor.update`: refresh the contact tables in place and append the
    onsets as rows ``(sub-step, kind, a, b)`` to ``events`` from row ``count``; returns the new
    count (rows past the table's end are counted, not written)."""
    b = position.shape[0]
    for i in range(b):
        for j in range(i + 1, b):
            dx = position[i, 0] - position[j, 0]
            dy = position[i, 1] - position[j, 1]
            dz = position[i, 2] - position[j, 2]
            reach = radius[i] + radius[j]
            touching = (dx * dx + dy * dy + dz * dz < reach * reach) and present[i] and present[j]
            if touching and not pairs[i, j]:
                if count < events.shape[0]:
                    kind = 0 if j < n_captors else 1
                    if i >= n_captors:
                        kind = 2
                    events[count, 0] = sub
                    events[count, 1] = kind
                    events[count, 2] = i
                    events[count, 3] = j
                count += 1
            pairs[i, j] = touching
    for i in range(b):
        for j in range(obstacles.shape[0]):
            dx = position[i, 0] - obstacles[j, 0]
            dy = position[i, 1] - obstacles[j, 1]
            touching = (
                math.sqrt(dx * dx + dy * dy) < obstacles[j, 2] + radius[i]
                and position[i, 2] - radius[i] < obstacles[j, 3]
                and present[i]
            )
            if touching and not obst[i, j]:
                if count < events.shape[0]:
                    events[count, 0] = sub
                    events[count, 1] = 3 if i < n_captors else 4
                    events[count, 2] = i
                    events[count, 3] = j
                count += 1
            obst[i, j] = touching
    return count


@jit
def advance(
    position, velocity, yaw, yaw_rate,
    setpoint, yaw_setpoint, body_frame,
    tau, max_accel, max_speed, yaw_tau, max_yaw_rate, dt,
    check, radius, present, obstacles, pairs, obst, n_captors, events,
):  # fmt: skip
    """Run ``setpoint.shape[0]`` physics steps in place: ``setpoint (S, b, 3)`` in each body's
    command frame (rotated by its yaw at each step where ``body_frame``), ``yaw_setpoint
    (S, b)``. With ``check``, contacts are updated after every step; returns the number of
    onsets written to ``events`` (see :func:`_contacts`)."""
    count = 0
    b = position.shape[0]
    two_pi = 2.0 * np.pi
    for sub in range(setpoint.shape[0]):
        for i in range(b):
            sx, sy, sz = setpoint[sub, i, 0], setpoint[sub, i, 1], setpoint[sub, i, 2]
            if body_frame[i]:
                c, s = math.cos(yaw[i]), math.sin(yaw[i])
                sx, sy = sx * s + sy * c, -sx * c + sy * s
            scale = min(1.0, max_speed[i] / max(_norm3(sx, sy, sz), 1e-12))
            vx, vy, vz = sx * scale, sy * scale, sz * scale
            tx, ty, tz = vx - velocity[i, 0], vy - velocity[i, 1], vz - velocity[i, 2]
            ax, ay, az = tx / tau[i], ty / tau[i], tz / tau[i]
            limit = min(1.0, max_accel[i] / max(_norm3(ax, ay, az), 1e-12))
            ax, ay, az = ax * limit, ay * limit, az * limit
            dx, dy, dz = ax * dt, ay * dt, az * dt
            if _norm3(dx, dy, dz) > _norm3(tx, ty, tz):
                nx, ny, nz = vx, vy, vz
            else:
                nx, ny, nz = velocity[i, 0] + dx, velocity[i, 1] + dy, velocity[i, 2] + dz
            limit = min(1.0, max_speed[i] / max(_norm3(nx, ny, nz), 1e-12))
            nx, ny, nz = nx * limit, ny * limit, nz * limit
            position[i, 0] = position[i, 0] + nx * dt
            position[i, 1] = position[i, 1] + ny * dt
            position[i, 2] = position[i, 2] + nz * dt
            if position[i, 2] < 0.0:  # the ground stops descent
                position[i, 2] = 0.0
                nz = max(nz, 0.0)
            velocity[i, 0], velocity[i, 1], velocity[i, 2] = nx, ny, nz
            yr_sp = min(max(yaw_setpoint[sub, i], -max_yaw_rate[i]), max_yaw_rate[i])
            alpha = min(1.0, dt / yaw_tau[i])
            yaw_rate[i] = yaw_rate[i] + (yr_sp - yaw_rate[i]) * alpha
            # Python's floored remainder, as NumPy's np.remainder
            yaw[i] = (yaw[i] + yaw_rate[i] * dt + np.pi) % two_pi - np.pi
        if check:
            count = _contacts(
                position, radius, present, obstacles, pairs, obst, n_captors, sub, events, count
            )
    return count
