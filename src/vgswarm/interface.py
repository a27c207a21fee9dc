"""The controller interface: what a drone's own sensors give, and what its controller returns.

Everything is batched over drones for speed, but row ``i`` of a :class:`Perception` holds only
what drone ``i``'s own sensors produced, in drone ``i``'s body frame (y = nose, x = right,
z = up). A controller must compute row ``i`` of its :class:`Command` from row ``i`` alone (and
from its own memory of earlier rows ``i``); the tests check this by perturbing other rows.
There is no channel between drones: no radio, no shared map, no global positions.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import IntEnum
from typing import Protocol

import numpy as np


class Behaviour(IntEnum):
    """Behaviour codes recorded for every captor at every control tick (paper Fig. 6)."""

    INIT = 0
    SEARCHING = 1
    APPROACHING = 2
    DEPARTING = 3
    KEEPING = 4
    FAILED = 5


@dataclass(frozen=True, slots=True)
class Perception:
    """One control tick of perception for ``n`` drones, padded to fixed sizes with masks.

    Positions are relative to the drone, in its body frame, in metres. Obstacles are vertical
    pillars: ``obstacles`` holds the point of the pillar axis at the drone's altitude.
    ``own_velocity`` is the drone's odometry (its own motion, body frame); drones know their own
    motion (velocity and yaw rate), never anyone else's.
    """

    time_s: float
    targets: np.ndarray  # (n, Kt, 3)
    target_mask: np.ndarray  # (n, Kt) bool
    neighbours: np.ndarray  # (n, Kn, 3)
    neighbour_mask: np.ndarray  # (n, Kn) bool
    obstacles: np.ndarray  # (n, Ko, 3)
    obstacle_radius: np.ndarray  # (n, Ko)
    obstacle_mask: np.ndarray  # (n, Ko) bool
    own_velocity: np.ndarray  # (n, 3)
    own_yaw_rate: np.ndarray | None = None  # (n,) rad/s from the gyro; None: not measured

    @property
    def n_drones(self) -> int:
        return int(self.own_velocity.shape[0])

    def row(self, i: int) -> Perception:
        """Drone ``i``'s perception alone, as a batch of one."""
        sl = slice(i, i + 1)
        return Perception(
            self.time_s,
            self.targets[sl],
            self.target_mask[sl],
            self.neighbours[sl],
            self.neighbour_mask[sl],
            self.obstacles[sl],
            self.obstacle_radius[sl],
            self.obstacle_mask[sl],
            self.own_velocity[sl],
            None if self.own_yaw_rate is None else self.own_yaw_rate[sl],
        )


@dataclass(slots=True)
class Command:
    """Velocity commands for ``n`` drones in their body frames, plus what to record.

    ``extras`` holds optional per-drone diagnostics (for example the V-GRN levels ``c_c`` and
    ``c_p``); the engine records each as a column of the trajectory.
    """

    velocity: np.ndarray  # (n, 3) body frame, m/s
    yaw_rate: np.ndarray  # (n,) rad/s, counter-clockwise positive
    state: np.ndarray  # (n,) Behaviour codes
    extras: dict[str, np.ndarray] = field(default_factory=dict)


@dataclass(frozen=True, slots=True)
class Mission:
    """What a drone is told before take-off (not sensed): rates, limits and the safe distance."""

    control_dt: float
    max_speed: float
    min_speed: float
    safe_distance: float
    altitude: float
    sensing_range: float
    response_s: float = 0.0
    """How long after sensing a command is mostly in effect: the sensing-to-actuation
    latency plus the vehicle's velocity response time (0: at once)."""
    max_accel: float = math.inf
    """The vehicle's acceleration limit (m/s^2), which braking must respect."""


class Controller(Protocol):
    """A swarm of independent per-drone controllers, evaluated together for speed."""

    name: str

    def reset(self, n_drones: int, mission: Mission, rng: np.random.Generator) -> None:
        """Forget everything and prepare for ``n_drones`` drones."""

    def act(self, perception: Perception, active: np.ndarray) -> Command:
        """Return commands for all drones; rows where ``active`` is False are ignored."""
