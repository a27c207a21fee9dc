"""The oracle sensor: true relative positions of what a drone could see, without noise.

It stands in for the camera chain in ablations and for the baseline. "What a drone could see"
is everything within ``range_m`` and, with ``camera_fov`` on, inside the rig's vertical field
of view (the four 120 deg cameras cover all bearings, +-45 deg in elevation). No occlusion.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vgswarm.geometry import norm, world_to_body
from vgswarm.interface import Perception
from vgswarm.sim.world import BodyKind, WorldView


@dataclass
class OracleSensor:
    range_m: float = 20.0
    camera_fov: bool = True
    vertical_half_fov_deg: float = 45.0
    name: str = "oracle"

    def reset(self, n_captors: int, rng: np.random.Generator) -> None:
        """The oracle keeps no state; present for the sensor interface."""

    def sense(
        self,
        world: WorldView,
        own_velocity_body: np.ndarray,
        yaw_rate: np.ndarray,
        dt: float,
        altitude: np.ndarray | None = None,
        attitude: np.ndarray | None = None,
    ) -> Perception:
        """Every body in range, exactly (``altitude`` and ``attitude`` are not needed:
        positions are true)."""
        n = world.n_captors
        me = world.position[:n]
        rel = world.position[None, :, :] - me[:, None, :]  # (n, b, 3)
        dist = norm(rel, axis=2)
        seen = (dist < self.range_m) & world.visible[None, :]
        seen[np.arange(n), np.arange(n)] = False
        if self.camera_fov:
            horizontal = norm(rel[..., :2], axis=2)
            elevation = np.arctan2(np.abs(rel[..., 2]), np.maximum(horizontal, 1e-9))
            seen &= elevation <= np.deg2rad(self.vertical_half_fov_deg)
        rel_body = world_to_body(rel, world.yaw[:n, None])
        is_target = world.kind == BodyKind.TARGET
        obstacles = world.obstacles
        obs_rel = np.zeros((n, len(obstacles), 3))
        obs_rel[..., :2] = obstacles[None, :, :2] - me[:, None, :2]
        surface = norm(obs_rel[..., :2], axis=2) - obstacles[None, :, 2]
        obs_seen = (surface < self.range_m) & (me[:, None, 2] <= obstacles[None, :, 3])
        return Perception(
            time_s=world.time_s,
            targets=rel_body[:, is_target],
            target_mask=seen[:, is_target],
            neighbours=rel_body[:, ~is_target],
            neighbour_mask=seen[:, ~is_target],
            obstacles=world_to_body(obs_rel, world.yaw[:n, None]),
            obstacle_radius=np.broadcast_to(obstacles[:, 2], (n, len(obstacles))).copy(),
            obstacle_mask=obs_seen,
            own_velocity=own_velocity_body,
            own_yaw_rate=yaw_rate,
        )
