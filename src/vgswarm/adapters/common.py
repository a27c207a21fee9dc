"""Frames shared by the adapters: vgswarm body frame <-> FRD body frame <-> NED world frame.

* vgswarm body frame (:mod:`vgswarm.interface`): ``x`` right, ``y`` nose, ``z`` up; yaw rate
  counter-clockwise positive seen from above.
* FRD body frame (PX4 ``MAV_FRAME_BODY_NED``, AirSim ``*BodyFrame`` calls): ``x`` forward,
  ``y`` right, ``z`` down; yaw rate clockwise positive seen from above.
* NED world frame (PX4 ``LOCAL_POSITION_NED``, AirSim kinematics): ``x`` north, ``y`` east,
  ``z`` down; yaw measured from north, clockwise positive.

Both body frames here are *level* (rotated by yaw only), as vgswarm's controllers assume and as
PX4 interprets velocity setpoints in ``MAV_FRAME_BODY_NED``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


def body_to_frd(v: np.ndarray) -> np.ndarray:
    """vgswarm body vectors ``(..., 3)`` (right, nose, up) -> FRD (forward, right, down)."""
    v = np.asarray(v, dtype=float)
    return np.stack([v[..., 1], v[..., 0], -v[..., 2]], axis=-1)


def frd_to_body(v: np.ndarray) -> np.ndarray:
    """FRD vectors ``(..., 3)`` -> vgswarm body (right, nose, up)."""
    v = np.asarray(v, dtype=float)
    return np.stack([v[..., 1], v[..., 0], -v[..., 2]], axis=-1)


def ned_to_frd(v_ned: np.ndarray, yaw: np.ndarray | float) -> np.ndarray:
    """World NED vectors ``(..., 3)`` into the level FRD frame of a vehicle at ``yaw`` (rad)."""
    v = np.asarray(v_ned, dtype=float)
    c, s = np.cos(yaw), np.sin(yaw)
    return np.stack([c * v[..., 0] + s * v[..., 1], -s * v[..., 0] + c * v[..., 1], v[..., 2]], -1)


def frd_to_ned(v_frd: np.ndarray, yaw: np.ndarray | float) -> np.ndarray:
    """Level FRD vectors ``(..., 3)`` of a vehicle at ``yaw`` (rad) into world NED."""
    v = np.asarray(v_frd, dtype=float)
    c, s = np.cos(yaw), np.sin(yaw)
    return np.stack([c * v[..., 0] - s * v[..., 1], s * v[..., 0] + c * v[..., 1], v[..., 2]], -1)


def yaw_rate_to_ned(yaw_rate: np.ndarray | float) -> np.ndarray:
    """vgswarm yaw rate (counter-clockwise positive) -> NED/FRD yaw rate (clockwise positive)."""
    return -np.asarray(yaw_rate, dtype=float)


def yaw_from_quaternion(w: float, x: float, y: float, z: float) -> float:
    """Yaw (rad, NED convention) of an attitude quaternion (body FRD -> world NED)."""
    return float(np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z)))


@dataclass(frozen=True, slots=True)
class OwnMotion:
    """One vehicle's odometry as an autopilot or simulator reports it (NED world frame)."""

    time_s: float
    position_ned: np.ndarray  # (3,) m
    velocity_ned: np.ndarray  # (3,) m/s
    yaw: float  # rad, clockwise from north
    yaw_rate_ned: float  # rad/s, clockwise positive

    @property
    def body_velocity(self) -> np.ndarray:
        """Velocity in the vgswarm body frame (right, nose, up)."""
        return frd_to_body(ned_to_frd(self.velocity_ned, self.yaw))

    @property
    def body_yaw_rate(self) -> float:
        """Yaw rate in the vgswarm convention (counter-clockwise positive)."""
        return -float(self.yaw_rate_ned)

    @property
    def altitude(self) -> float:
        """Height above the local origin (m, up positive)."""
        return -float(self.position_ned[2])


def with_own_motion(perception, motions: list[OwnMotion]):
    """``perception`` with ``own_velocity`` / ``own_yaw_rate`` replaced by measured odometry."""
    from dataclasses import replace

    return replace(
        perception,
        own_velocity=np.array([m.body_velocity for m in motions], dtype=float).reshape(-1, 3),
        own_yaw_rate=np.array([m.body_yaw_rate for m in motions], dtype=float),
    )


def empty_perception(n: int, time_s: float, motions: list[OwnMotion] | None = None):
    """A :class:`~vgswarm.interface.Perception` for ``n`` drones that sees nothing."""
    from vgswarm.interface import Perception

    z3 = np.zeros((n, 1, 3))  # one masked slot each: padded, never empty
    zm = np.zeros((n, 1), dtype=bool)
    p = Perception(
        time_s,
        z3,
        zm,
        z3.copy(),
        zm.copy(),
        z3.copy(),
        np.zeros((n, 1)),
        zm.copy(),
        np.zeros((n, 3)),
        np.zeros(n),
    )
    return with_own_motion(p, motions) if motions is not None else p
