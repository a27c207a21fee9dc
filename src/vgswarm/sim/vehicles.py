"""UAV dynamics: first-order velocity and yaw-rate tracking under acceleration and speed limits.

A multirotor's flight controller tracks a velocity set-point; to the swarm layer it looks like a
first-order lag (time constant ``tau``) whose output acceleration is capped (``max_accel``) and
whose speed never exceeds ``max_speed``. Yaw rate is tracked the same way. Body-frame commands
are held in the body frame: they are rotated by the current yaw at every physics step, as an
autopilot in body-velocity mode does. The sub-steps run in :mod:`vgswarm.compiled.vehicles`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np


class VehicleParams(NamedTuple):
    """Per-body limits, as arrays of shape (b,)."""

    tau: np.ndarray
    max_accel: np.ndarray
    max_speed: np.ndarray
    yaw_tau: np.ndarray
    max_yaw_rate: np.ndarray

    @classmethod
    def stack(cls, parts: list[VehicleParams]) -> VehicleParams:
        return cls(*(np.concatenate([getattr(p, f) for p in parts]) for f in cls._fields))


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
