"""The physics sub-steps of one control tick: vehicle dynamics and contact onsets.

Each sub-step flies every body: a quadrotor through its autopilot and rigid-body dynamics
(:mod:`vgswarm.compiled.quadrotor`), or, in the ideal model, a point whose velocity tracks its
set-point as a first-order lag under acceleration and speed limits (:func:`track_setpoint`) and
whose yaw rate tracks its own likewise (:func:`track_yaw`). Then, when contacts are watched,
the onsets of sphere-sphere and sphere-pillar contacts are recorded (:func:`record_contacts`).
The point model uses only + - * /, sqrt, min, max, sin, cos and the floored remainder, which
the C library and NumPy round alike.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from vgswarm.compiled import jit
from vgswarm.compiled.quadrotor import Airframe, fly, level_quaternion, roll_pitch_all

# Event kinds, in the order CollisionMonitor names them.
EVENT_KINDS = ("captor-captor", "captor-target", "target-target", "captor-obstacle",
               "target-obstacle")  # fmt: skip


class Bodies(NamedTuple):
    """Mutable state of ``b`` bodies (world frame), updated in place."""

    position: np.ndarray  # (b, 3)
    velocity: np.ndarray  # (b, 3)
    yaw: np.ndarray  # (b,)
    yaw_rate: np.ndarray  # (b,)


class Contacts(NamedTuple):
    """What the contact checks read, and the body-pillar contact table ``obst`` ``(b, k)`` they
    keep up to date. Bodies are the captors (``n_captors``), then the target. Body pairs in
    contact are kept as a sorted list of keys ``a * b + b'`` (a < b'), so that memory grows
    with the contacts, not with the pairs."""

    radius: np.ndarray  # (b,)
    present: np.ndarray  # (b,) bool: bodies that can touch (visible)
    obstacles: np.ndarray  # (k, 4) pillars: x, y, radius, height
    obst: np.ndarray
    n_captors: int


@jit
def _norm3(x: float, y: float, z: float) -> float:
    return math.sqrt(x * x + y * y + z * z)


class Grid(NamedTuple):
    """Present bodies binned in cubes of side ``side``: a hashed cell list (``head`` of each
    hash bucket, ``chain`` to the next body in it, in index order)."""

    side: float
    cube: np.ndarray  # (b, 3) each body's cube
    head: np.ndarray  # (buckets,) first body of each bucket, -1: none
    chain: np.ndarray  # (b,) next body in the same bucket, -1: none


@jit
def _bucket(x, y, z, mask):
    # large odd multipliers spread neighbouring cubes over the buckets
    return ((x * 73856093) ^ (y * 19349663) ^ (z * 83492791)) & mask


@jit
def _cells(position, present, reach):
    """The grid whose cubes are at least as wide as the largest ``reach[a] + reach[b]``, so
    that bodies closer than that lie in the same or neighbouring cubes."""
    b = position.shape[0]
    widest = 0.0
    for i in range(b):
        if present[i]:
            widest = max(widest, reach[i])
    # a margin, so that rounding in the division never puts such bodies two cubes apart
    side = 2.0 * widest * (1.0 + 1e-6) + 1e-9
    buckets = 1
    while buckets < 2 * b:
        buckets *= 2
    grid = Grid(side, np.empty((b, 3), dtype=np.int64), np.empty(buckets, dtype=np.int64),
                np.empty(b, dtype=np.int64))  # fmt: skip
    for h in range(buckets):
        grid.head[h] = -1
    for i in range(b - 1, -1, -1):  # pushed from the last body on: chains run in index order
        if present[i]:
            for x in range(3):
                grid.cube[i, x] = math.floor(position[i, x] / side)
            h = _bucket(grid.cube[i, 0], grid.cube[i, 1], grid.cube[i, 2], buckets - 1)
            grid.chain[i] = grid.head[h]
            grid.head[h] = i
    return grid


@jit
def _neighbours(i, grid, out):
    """The present bodies after ``i`` in its own and the 26 neighbouring cubes, in index order,
    into ``out``; returns how many."""
    n = 0
    mask = grid.head.size - 1
    ci = grid.cube[i]
    for dx in range(-1, 2):
        for dy in range(-1, 2):
            for dz in range(-1, 2):
                x, y, z = ci[0] + dx, ci[1] + dy, ci[2] + dz
                j = grid.head[_bucket(x, y, z, mask)]
                while j >= 0:
                    cj = grid.cube[j]
                    if j > i and cj[0] == x and cj[1] == y and cj[2] == z:
                        out[n] = j
                        n += 1
                    j = grid.chain[j]
    for q in range(1, n):  # a few neighbours: insertion sort
        v, p = out[q], q - 1
        while p >= 0 and out[p] > v:
            out[p + 1] = out[p]
            p -= 1
        out[p + 1] = v
    return n


@jit
def _pillar_touches(c, position, i, j, grow):
    dx = position[i, 0] - c.obstacles[j, 0]
    dy = position[i, 1] - c.obstacles[j, 1]
    return math.sqrt(dx * dx + dy * dy) < c.obstacles[j, 2] + grow and (
        position[i, 2] - grow < c.obstacles[j, 3]
    )


@jit
def apart_for(contacts, touching, position, reach) -> bool:
    """No contact now, and none can begin while every body moves at most ``reach (b,)``
    metres: the tests themselves with every sphere grown by its reach (and a margin), which
    errs towards checking only."""
    c = contacts
    b = position.shape[0]
    if touching.size:
        return False
    for i in range(b):
        for j in range(c.obst.shape[1]):
            if c.obst[i, j]:
                return False
    grown = np.empty(b)
    for i in range(b):
        grown[i] = c.radius[i] + reach[i] + 1e-6
    grid = _cells(position, c.present, grown)
    near = np.empty(b, dtype=np.int64)
    for i in range(b):
        if not c.present[i]:
            continue
        gi = grown[i]
        for q in range(_neighbours(i, grid, near)):
            j = near[q]
            dx = position[i, 0] - position[j, 0]
            dy = position[i, 1] - position[j, 1]
            dz = position[i, 2] - position[j, 2]
            reach_ij = gi + grown[j]
            if dx * dx + dy * dy + dz * dz < reach_ij * reach_ij:
                return False
        for j in range(c.obstacles.shape[0]):
            if _pillar_touches(c, position, i, j, gi):
                return False
    return True


@jit
def _add_event(events, count, sub, kind, a, b):
    """Append onset ``(sub-step, kind, a, b)`` at row ``count``; returns the table (a larger
    copy when full)."""
    if count >= events.shape[0]:
        grown = np.empty((2 * events.shape[0] + 64, 4), dtype=np.int64)
        for r in range(count):
            for k in range(4):
                grown[r, k] = events[r, k]
        events = grown
    events[count, 0] = sub
    events[count, 1] = kind
    events[count, 2] = a
    events[count, 3] = b
    return events


@jit
def _spheres_touch(c, position, i, j):
    dx = position[i, 0] - position[j, 0]
    dy = position[i, 1] - position[j, 1]
    dz = position[i, 2] - position[j, 2]
    reach = c.radius[i] + c.radius[j]
    return (dx * dx + dy * dy + dz * dz < reach * reach) and c.present[i] and c.present[j]


@jit
def record_contacts(contacts, touching, position, sub, events, count):
    """Append the onsets of sub-step ``sub`` (a pair apart at the last check that touches now)
    to ``events`` from row ``count``, body pairs in index order then body-pillar pairs, and
    refresh the contacts. Returns the body pairs in contact (sorted keys), the table and the
    new count."""
    c = contacts
    b = position.shape[0]
    still = np.empty(touching.size, dtype=np.int64)  # last check's pairs still in contact
    n_still = 0
    for q in range(touching.size):
        if _spheres_touch(c, position, touching[q] // b, touching[q] % b):
            still[n_still] = touching[q]
            n_still += 1
    onsets = np.empty(16, dtype=np.int64)
    n_on = 0
    grid = _cells(position, c.present, c.radius)
    near = np.empty(b, dtype=np.int64)
    last = 0  # the pairs come in ascending key order: one walk along the last check's
    for i in range(b):
        if not c.present[i]:
            continue
        for q in range(_neighbours(i, grid, near)):
            j = near[q]
            key = i * b + j
            while last < touching.size and touching[last] < key:
                last += 1
            if last < touching.size and touching[last] == key:
                continue  # in contact at the last check: no onset
            if _spheres_touch(c, position, i, j):
                kind = 2 if i >= c.n_captors else (0 if j < c.n_captors else 1)
                events = _add_event(events, count, sub, kind, i, j)
                count += 1
                if n_on == onsets.size:
                    wider = np.empty(2 * onsets.size, dtype=np.int64)
                    for q2 in range(n_on):
                        wider[q2] = onsets[q2]
                    onsets = wider
                onsets[n_on] = key
                n_on += 1
    for i in range(b):
        for j in range(c.obstacles.shape[0]):
            now = _pillar_touches(c, position, i, j, c.radius[i]) and c.present[i]
            if now and not c.obst[i, j]:
                events = _add_event(events, count, sub, 3 if i < c.n_captors else 4, i, j)
                count += 1
            c.obst[i, j] = now
    return _merge(still, n_still, onsets, n_on), events, count


@jit
def _merge(a, na, b, nb):
    """The sorted union of sorted ``a[:na]`` and ``b[:nb]`` (no key in both)."""
    out = np.empty(na + nb, dtype=np.int64)
    p = q = 0
    for k in range(na + nb):
        if q >= nb or (p < na and a[p] < b[q]):
            out[k] = a[p]
            p += 1
        else:
            out[k] = b[q]
            q += 1
    return out


@jit
def track_setpoint(bodies, i, sx, sy, sz, limits, dt):
    """Body ``i``'s velocity tracks the world-frame set-point ``(sx, sy, sz)``: the set-point
    clipped to the speed limit, the first-order response ``(v_sp - v) / tau`` clipped to the
    acceleration limit, never overshooting the set-point within the step (dt may exceed tau),
    the result clipped to the speed limit again. Position follows with the new velocity
    (semi-implicit Euler); the ground stops descent."""
    p, v = bodies.position, bodies.velocity
    scale = min(1.0, limits.max_speed[i] / max(_norm3(sx, sy, sz), 1e-12))
    vx, vy, vz = sx * scale, sy * scale, sz * scale
    tx, ty, tz = vx - v[i, 0], vy - v[i, 1], vz - v[i, 2]
    ax, ay, az = tx / limits.tau[i], ty / limits.tau[i], tz / limits.tau[i]
    limit = min(1.0, limits.max_accel[i] / max(_norm3(ax, ay, az), 1e-12))
    ax, ay, az = ax * limit, ay * limit, az * limit
    dx, dy, dz = ax * dt, ay * dt, az * dt
    if _norm3(dx, dy, dz) > _norm3(tx, ty, tz):
        nx, ny, nz = vx, vy, vz
    else:
        nx, ny, nz = v[i, 0] + dx, v[i, 1] + dy, v[i, 2] + dz
    limit = min(1.0, limits.max_speed[i] / max(_norm3(nx, ny, nz), 1e-12))
    nx, ny, nz = nx * limit, ny * limit, nz * limit
    p[i, 0] = p[i, 0] + nx * dt
    p[i, 1] = p[i, 1] + ny * dt
    p[i, 2] = p[i, 2] + nz * dt
    if p[i, 2] < 0.0:
        p[i, 2] = 0.0
        nz = max(nz, 0.0)
    v[i, 0], v[i, 1], v[i, 2] = nx, ny, nz


@jit
def track_yaw(bodies, i, yaw_setpoint, limits, dt):
    """Body ``i``'s yaw rate tracks its clipped set-point as a first-order lag; yaw wraps to
    [-pi, pi) (Python's floored remainder, as NumPy's)."""
    yr = bodies.yaw_rate
    yr_sp = min(max(yaw_setpoint, -limits.max_yaw_rate[i]), limits.max_yaw_rate[i])
    alpha = min(1.0, dt / limits.yaw_tau[i])
    yr[i] = yr[i] + (yr_sp - yr[i]) * alpha
    bodies.yaw[i] = (bodies.yaw[i] + yr[i] * dt + np.pi) % (2.0 * np.pi) - np.pi


class Commands(NamedTuple):
    """What the ``S`` physics steps of a tick apply: velocity set-points ``velocity (S, b, 3)``
    in each body's command frame (rotated by its heading at each step where ``body_frame
    (b,)``, as an autopilot in body-velocity mode does), yaw-rate set-points ``yaw_rate (S, b)``
    and the air's velocity at each body ``wind (S, b, 3)`` (world)."""

    velocity: np.ndarray
    yaw_rate: np.ndarray
    body_frame: np.ndarray
    wind: np.ndarray


class Dynamics(NamedTuple):
    """How each body flies: the first-order model under ``limits`` (VehicleParams), or, where
    ``quadrotor (b,)``, the rigid body of ``airframe`` (:mod:`vgswarm.compiled.quadrotor`)
    integrated at ``inner`` steps per physics step."""

    limits: tuple
    airframe: Airframe
    quadrotor: np.ndarray
    inner: int


@jit
def advance(bodies, attitude, commands, dynamics, dt, contacts, touching, check, events):
    """Run ``commands.velocity.shape[0]`` physics steps of ``dt`` seconds in place (bodies and
    their ``attitude``). With ``check``, contacts are recorded after every step. Returns the
    body pairs in contact, the onset table (``events`` or a larger copy) and its rows."""
    count = 0
    cmd = commands
    for sub in range(cmd.velocity.shape[0]):
        for i in range(bodies.position.shape[0]):
            sx, sy, sz = cmd.velocity[sub, i, 0], cmd.velocity[sub, i, 1], cmd.velocity[sub, i, 2]
            if cmd.body_frame[i]:
                c, s = math.cos(bodies.yaw[i]), math.sin(bodies.yaw[i])
                sx, sy = sx * s + sy * c, -sx * c + sy * s
            if dynamics.quadrotor[i]:
                fly(bodies, attitude, dynamics.airframe, i, sx, sy, sz, cmd.yaw_rate[sub, i],
                    cmd.wind[sub, i], dt, dynamics.inner)  # fmt: skip
            else:
                track_setpoint(bodies, i, sx, sy, sz, dynamics.limits, dt)
                track_yaw(bodies, i, cmd.yaw_rate[sub, i], dynamics.limits, dt)
        if check:
            touching, events, count = record_contacts(contacts, touching, bodies.position, sub,
                                                      events, count)  # fmt: skip
    for i in range(bodies.position.shape[0]):
        if not dynamics.quadrotor[i]:  # points stay level; nothing above reads their attitude
            level_quaternion(bodies.yaw[i], attitude.quaternion[i])
    return touching, events, count


@jit
def tick(bodies, attitude, commands, dynamics, dt, contacts, touching, reach, events, tilt):
    """A control tick's physics in one call: :func:`advance`, contacts watched at every step
    unless :func:`apart_for` (every body moving at most ``reach``) rules them out, then each
    body's roll and pitch into ``tilt`` ``(b, 2)``. Returns what :func:`advance` does."""
    check = not apart_for(contacts, touching, bodies.position, reach)
    touching, events, count = advance(bodies, attitude, commands, dynamics, dt, contacts,
                                      touching, check, events)  # fmt: skip
    roll_pitch_all(attitude.quaternion, tilt)
    return touching, events, count
