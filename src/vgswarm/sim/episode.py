"""What an episode is made of: the sensor interface, the mission, and the recorded episode."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from vgswarm.config import ScenarioSpec
from vgswarm.interface import Mission, Perception
from vgswarm.sim.collisions import CollisionEvent
from vgswarm.sim.world import WorldView

OWN_STATE_COLUMNS = (
    "odom_vx", "odom_vy", "odom_vz", "gyro_yaw_rate", "baro_z", "ahrs_roll", "ahrs_pitch",
)  # fmt: skip
LAND_SPEED_MPS = 1.0
"""Descent speed of a captor that fails in ``land`` mode."""


class Sensor(Protocol):
    name: str

    def reset(self, n_captors: int, rng: np.random.Generator) -> None: ...

    def sense(
        self,
        world: WorldView,
        own_velocity_body: np.ndarray,
        yaw_rate: np.ndarray,
        dt: float,
        altitude: np.ndarray | None = None,
        attitude: np.ndarray | None = None,
    ) -> Perception:
        """One frame for every captor. ``own_velocity_body (n, 3)``, ``yaw_rate (n,)``,
        ``altitude (n,)`` and ``attitude (n, 2)`` (roll, pitch) are what each captor's own
        sensors say about itself (``altitude`` None: the truth; ``attitude`` None: level
        cameras); ``world`` only drives the simulated cameras."""
        ...


@dataclass
class Episode:
    """Everything recorded in one run, sampled at every control tick (and the final state)."""

    spec: ScenarioSpec
    seed: int
    controller: str
    sensor: str
    time_s: np.ndarray  # (T,)
    position: np.ndarray  # (T, b, 3)
    velocity: np.ndarray  # (T, b, 3)
    yaw: np.ndarray  # (T, b)
    roll: np.ndarray  # (T, b) rad, positive right side down
    pitch: np.ndarray  # (T, b) rad, positive nose up
    state: np.ndarray  # (T, n) Behaviour codes of captors
    failed: np.ndarray  # (T, n) bool
    kind: np.ndarray  # (b,) the n captors, then the targets
    radius: np.ndarray  # (b,)
    obstacles: np.ndarray  # (k, 4)
    collisions: list[CollisionEvent]
    collision_counts: dict[str, int]
    extras: dict[str, np.ndarray] = field(default_factory=dict)  # name -> (T, n)
    own_state: dict[str, np.ndarray] = field(default_factory=dict)
    """What each captor's own sensors said about it at each tick, name -> (T, n): ``odom_vx``,
    ``odom_vy``, ``odom_vz`` (body frame: x right, y nose, z up), ``gyro_yaw_rate`` (rad/s),
    ``baro_z`` (m), ``ahrs_roll``, ``ahrs_pitch`` (rad)."""
    wall_s: float = 0.0
    startup_s: float = 0.0
    """Of ``wall_s``, the set-up and the first control tick (which loads the compiled
    kernels): what every episode pays once, whatever its length."""

    @property
    def n_captors(self) -> int:
        return self.state.shape[1]

    @property
    def n_targets(self) -> int:
        """Bodies after the captors: the targets, in the scenario's order."""
        return self.position.shape[1] - self.n_captors


def mission_for(spec: ScenarioSpec) -> Mission:
    """What every captor is told before take-off."""
    return Mission(
        control_dt=spec.control_dt,
        max_speed=spec.captor.max_speed_mps,
        min_speed=spec.min_speed_mps,
        safe_distance=spec.safe_distance_m,
        altitude=spec.altitude_m,
        sensing_range=spec.sensing_range_m,
        response_s=spec.latency_s + spec.captor.tau_s,
        max_accel=spec.captor.max_accel_mps2,
    )
