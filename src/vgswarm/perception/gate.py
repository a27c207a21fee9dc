"""A range gate on any sensor: objects estimated beyond ``range_m`` are dropped.

Scenarios set ``sensing_range_m`` for cameras weaker than the defaults (the paper's outdoor
captors could not see a target 15 m away); the gate applies it to what the perception chain
estimated, as a detector's confidence cut on small boxes would.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vgswarm.geometry import norm
from vgswarm.interface import Perception
from vgswarm.sim.world import WorldView


@dataclass
class RangeGatedSensor:
    inner: object
    range_m: float

    @property
    def name(self) -> str:
        return self.inner.name

    def reset(self, n_captors: int, rng: np.random.Generator) -> None:
        self.inner.reset(n_captors, rng)

    def sense(
        self,
        world: WorldView,
        own_velocity_body: np.ndarray,
        yaw_rate: np.ndarray,
        dt: float,
        altitude: np.ndarray | None = None,
        attitude: np.ndarray | None = None,
    ) -> Perception:
        return self._gate(self.inner.sense(world, own_velocity_body, yaw_rate, dt, altitude,
                                           attitude))  # fmt: skip

    def coast(
        self, time_s: float, own_velocity_body: np.ndarray, yaw_rate: np.ndarray, dt: float
    ) -> Perception | None:
        """The inner sensor's tick without a new frame, gated (None: it cannot coast)."""
        coast = getattr(self.inner, "coast", None)
        return None if coast is None else self._gate(coast(time_s, own_velocity_body, yaw_rate,
                                                           dt))  # fmt: skip

    def _gate(self, p: Perception) -> Perception:
        r = self.range_m
        # built field by field: dataclasses.replace costs more than the three masks
        return Perception(
            p.time_s,
            p.targets,
            p.target_mask & (norm(p.targets, axis=-1) < r),
            p.neighbours,
            p.neighbour_mask & (norm(p.neighbours, axis=-1) < r),
            p.obstacles,
            p.obstacle_radius,
            p.obstacle_mask & (norm(p.obstacles[..., :2], axis=-1) - p.obstacle_radius < r),
            p.own_velocity,
            p.own_yaw_rate,
        )
