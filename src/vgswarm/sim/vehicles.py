"""UAV dynamics: first-order velocity and yaw-rate tracking under acceleration and speed limits.

A multirotor's flight controller tracks a velocity set-point; to the swarm layer it looks like a
first-order lag (time constant ``tau``) whose output acceleration is capped (``max_accel``) and
whose speed never exceeds ``max_speed``. Yaw rate is tracked the same way. Body-frame commands
are held in the body frame: they are rotated by the current yaw at every physics step, as an
autopilot in body-velocity mode does.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vgswarm.geometry import body_to_world, norm


@dataclass(slots=True)
class VehicleParams:
    """Per-body limits, as arrays of shape (b,)."""

    tau: np.ndarray
    max_accel: np.ndarray
    max_speed: np.ndarray
    yaw_tau: np.ndarray
    max_yaw_rate: np.ndarray

    @classmethod
    def stack(cls, parts: list[VehicleParams]) -> VehicleParams:
        return cls(
            *(np.concatenate([getattr(p, f) for p in parts]) for f in cls.__dataclass_fields__)
        )


@dataclass(slots=True)
class VehicleState:
    """Mutable state of ``b`` bodies (world frame)."""

    position: np.ndarray  # (b, 3)
    velocity: np.ndarray  # (b, 3)
    yaw: np.ndarray  # (b,)
    yaw_rate: np.ndarray  # (b,)

    def copy(self) -> VehicleState:
        return VehicleState(
            self.position.copy(), self.velocity.copy(), self.yaw.copy(), self.yaw_rate.copy()
        )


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
