"""Vehicle stepping and contact onsets as plain NumPy over all bodies: the reference the
compiled sub-steps (:mod:`vgswarm.compiled.vehicles`) are checked against.

A body's velocity tracks its set-point as a first-order lag (time constant ``tau``) whose
acceleration is capped and whose speed never exceeds its limit; yaw rate likewise. A contact
event is the onset of a sphere-sphere or sphere-pillar contact.
"""

from __future__ import annotations

import numpy as np

from vgswarm.geometry import body_to_world, norm
from vgswarm.sim.collisions import CollisionEvent
from vgswarm.sim.vehicles import VehicleParams, VehicleState


def command_to_world(velocity: np.ndarray, yaw: np.ndarray, body_frame: np.ndarray) -> np.ndarray:
    """World-frame velocity set-points; rows flagged ``body_frame`` are rotated by ``yaw``."""
    rotated = body_to_world(velocity, yaw)
    return np.where(body_frame[:, None], rotated, velocity)


def step_vehicles(
    state: VehicleState,
    velocity_setpoint_world: np.ndarray,
    yaw_rate_setpoint: np.ndarray,
    params: VehicleParams,
    dt: float,
) -> None:
    """Advance ``state`` in place by ``dt`` seconds.

    The set-point is first clipped to the speed limit, then the first-order response
    ``(v_sp - v) / tau`` is clipped to the acceleration limit, and the resulting velocity is
    clipped to the speed limit again (so a limit is never exceeded, whatever the set-point).
    Position uses the velocity at the end of the step (semi-implicit Euler).
    """
    speed_sp = norm(velocity_setpoint_world, axis=1)
    scale = np.minimum(1.0, params.max_speed / np.maximum(speed_sp, 1e-12))
    v_sp = velocity_setpoint_world * scale[:, None]

    to_setpoint = v_sp - state.velocity
    accel = to_setpoint / params.tau[:, None]
    accel_norm = norm(accel, axis=1)
    accel *= np.minimum(1.0, params.max_accel / np.maximum(accel_norm, 1e-12))[:, None]
    # Never overshoot the set-point within one step (dt may exceed tau).
    dv = accel * dt
    overshoot = norm(dv, axis=1) > norm(to_setpoint, axis=1)
    new_velocity = np.where(overshoot[:, None], v_sp, state.velocity + dv)

    speed = norm(new_velocity, axis=1)
    new_velocity *= np.minimum(1.0, params.max_speed / np.maximum(speed, 1e-12))[:, None]
    position = state.position + new_velocity * dt
    # The ground stops descent: a landed vehicle rests at z = 0.
    grounded = position[:, 2] < 0.0
    if grounded.any():
        position[grounded, 2] = 0.0
        new_velocity[grounded, 2] = np.maximum(new_velocity[grounded, 2], 0.0)
    state.velocity = new_velocity
    state.position = position

    # np.clip's own arithmetic, without its dispatch (this runs at every physics step)
    yr_sp = np.minimum(np.maximum(yaw_rate_setpoint, -params.max_yaw_rate), params.max_yaw_rate)
    alpha = np.minimum(1.0, dt / params.yaw_tau)
    state.yaw_rate = state.yaw_rate + (yr_sp - state.yaw_rate) * alpha
    state.yaw = (state.yaw + state.yaw_rate * dt + np.pi) % (2.0 * np.pi) - np.pi


def body_contacts(position: np.ndarray, radius: np.ndarray, present: np.ndarray) -> np.ndarray:
    """Upper-triangular (b, b) matrix of touching sphere pairs among ``present`` bodies."""
    delta = position[:, None, :] - position[None, :, :]
    dist2 = np.einsum("ijk,ijk->ij", delta, delta)
    reach = radius[:, None] + radius[None, :]
    touching = dist2 < reach * reach
    touching &= present[:, None] & present[None, :]
    return np.triu(touching, k=1)


def obstacle_contacts(
    position: np.ndarray, radius: np.ndarray, present: np.ndarray, obstacles: np.ndarray
) -> np.ndarray:
    """(b, k) matrix: sphere of body i intersects pillar j (a vertical cylinder on z = 0)."""
    if len(obstacles) == 0:
        return np.zeros((len(position), 0), dtype=bool)
    dxy = position[:, None, :2] - obstacles[None, :, :2]
    horizontal = np.sqrt(np.einsum("ijk,ijk->ij", dxy, dxy))
    touching = horizontal < obstacles[None, :, 2] + radius[:, None]
    touching &= position[:, None, 2] - radius[:, None] < obstacles[None, :, 3]
    return touching & present[:, None]


class ContactMonitor:
    """Contact onsets of an episode, checked by dense pair tables."""

    def __init__(self, n_captors: int, n_bodies: int, n_obstacles: int) -> None:
        self.n_captors = n_captors
        self._pairs = np.zeros((n_bodies, n_bodies), dtype=bool)
        self._obst = np.zeros((n_bodies, n_obstacles), dtype=bool)
        self.events: list[CollisionEvent] = []

    def update(
        self,
        time_s: float,
        position: np.ndarray,
        radius: np.ndarray,
        present: np.ndarray,
        obstacles: np.ndarray,
    ) -> None:
        pairs = body_contacts(position, radius, present)
        obst = obstacle_contacts(position, radius, present, obstacles)
        new_pairs = pairs & ~self._pairs
        new_obst = obst & ~self._obst
        self._pairs, self._obst = pairs, obst
        if new_pairs.any():
            for a, b in zip(*np.nonzero(new_pairs), strict=True):
                both_captors = b < self.n_captors
                kind = "captor-captor" if both_captors else "captor-target"
                if a >= self.n_captors:
                    kind = "target-target"
                self.events.append(CollisionEvent(time_s, kind, int(a), int(b)))
        if new_obst.any():
            for a, j in zip(*np.nonzero(new_obst), strict=True):
                kind = "captor-obstacle" if a < self.n_captors else "target-obstacle"
                self.events.append(CollisionEvent(time_s, kind, int(a), int(j)))

    def apart_for(
        self,
        position: np.ndarray,
        radius: np.ndarray,
        present: np.ndarray,
        obstacles: np.ndarray,
        reach: np.ndarray,
    ) -> bool:
        """True when no contact exists now and none can begin while every body moves at most
        ``reach (b,)`` metres: :meth:`update` would then find nothing, so it may be skipped.

        Growing a body's sphere by ``reach`` (and a margin) only errs towards checking:
        skipping never changes what is counted.
        """
        if self._pairs.any() or self._obst.any():
            return False
        # the contact tests themselves, with every body grown by how far it can move
        grown = radius + reach + 1e-6
        return not (
            body_contacts(position, grown, present).any()
            or obstacle_contacts(position, grown, present, obstacles).any()
        )


def advance(
    state: VehicleState,
    setpoints: np.ndarray,
    yaw_setpoints: np.ndarray,
    body_frame: np.ndarray,
    params: VehicleParams,
    dt: float,
    watch: tuple[ContactMonitor, np.ndarray, np.ndarray, np.ndarray, int] | None = None,
) -> None:
    """The physics steps of one tick: ``setpoints (S, b, 3)`` in each body's command frame,
    rotated by its yaw at each step where ``body_frame``; with ``watch`` = (monitor, radius,
    present, obstacles, index of the tick's first physics step), contacts are checked after
    every step."""
    for sub in range(setpoints.shape[0]):
        world = command_to_world(setpoints[sub], state.yaw, body_frame)
        step_vehicles(state, world, yaw_setpoints[sub], params, dt)
        if watch is not None:
            monitor, radius, present, obstacles, first = watch
            monitor.update((first + sub + 1) * dt, state.position, radius, present, obstacles)
