"""A range gate on any sensor: objects estimated beyond ``range_m`` are dropped.

Scenarios set ``sensing_range_m`` for cameras weaker than the defaults (the paper's outdoor
captors could not see a target 15 m away); the gate applies it to what the perception chain
estimated, as a detector's confidence cut on small boxes would.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vgswarm.compiled.calls import KernelCall
from vgswarm.compiled.gate import within_range
from vgswarm.interface import Perception
from vgswarm.sim.world import WorldView

_WITHIN_RANGE = KernelCall(within_range)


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
        c, f64, flag = np.ascontiguousarray, np.float64, np.bool_
        target_mask, neighbour_mask, obstacle_mask = _WITHIN_RANGE(
            c(p.targets, f64), c(p.target_mask, flag), c(p.neighbours, f64),
            c(p.neighbour_mask, flag), c(p.obstacles, f64), c(p.obstacle_radius, f64),
            c(p.obstacle_mask, flag), float(self.range_m),
        )  # fmt: skip
        # built field by field: dataclasses.replace costs more
        return Perception(
            p.time_s,
            p.targets,
            target_mask,
            p.neighbours,
            neighbour_mask,
            p.obstacles,
            p.obstacle_radius,
            obstacle_mask,
            p.own_velocity,
            p.own_yaw_rate,
        )
