"""Target behaviours: each turns the target's situation into a world-frame velocity set-point.

The target sees captors directly (it is the simulator's adversary, not a vision agent): the
evasive behaviour uses the true positions of captors within its flee radius.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from vgswarm.config import TargetSpec
from vgswarm.geometry import norm

_ARRIVAL_M = 0.05


@dataclass(slots=True)
class TargetBehaviour:
    """Stateful driver of one target; ``setpoint`` is called once per control tick."""

    spec: TargetSpec
    leg: int = 0
    hold_until: float = field(default=0.0)
    arrived: bool = False

    def __post_init__(self) -> None:
        self.hold_until = self.spec.start_hold_s

    def setpoint(
        self,
        time_s: float,
        position: np.ndarray,
        captors: np.ndarray,
        obstacles: np.ndarray,
    ) -> np.ndarray:
        """World velocity set-point (3,) for a target at ``position`` (3,) at ``time_s``.

        ``captors`` (n, 3) are the positions of the captors the target can see.
        """
        kind = self.spec.behaviour
        if kind == "static":
            return np.zeros(3)
        if kind == "constant_velocity":
            if time_s < self.spec.start_hold_s:
                return np.zeros(3)
            return np.asarray(self.spec.velocity_mps, dtype=float)
        if kind == "waypoints":
            return self._waypoints(time_s, position)
        return self._evasive(position, captors, obstacles)

    def _waypoints(self, time_s: float, position: np.ndarray) -> np.ndarray:
        if time_s < self.hold_until or self.leg >= len(self.spec.waypoints):
            return np.zeros(3)
        wp = self.spec.waypoints[self.leg]
        delta = np.asarray(wp.position, dtype=float) - position
        dist = float(np.linalg.norm(delta))
        if dist < _ARRIVAL_M:
            self.leg += 1
            self.hold_until = time_s + wp.hold_s
            return np.zeros(3)
        # Slow down on arrival so the leg ends at the waypoint rather than past it.
        speed = min(wp.speed_mps, dist / 0.5)
        return delta / dist * speed

    def _evasive(
        self, position: np.ndarray, captors: np.ndarray, obstacles: np.ndarray
    ) -> np.ndarray:
        rel = captors[:, :2] - position[:2]
        dist = norm(rel, axis=1)
        near = dist < self.spec.flee_radius_m
        if not np.any(near):
            return np.zeros(3)
        bearings = np.sort(np.arctan2(rel[near, 1], rel[near, 0]))
        if len(bearings) == 1:
            heading = bearings[0] + np.pi
        else:
            gaps = np.diff(np.concatenate([bearings, bearings[:1] + 2 * np.pi]))
            widest = int(np.argmax(gaps))
            heading = bearings[widest] + gaps[widest] / 2
        # Urgency grows as the nearest captor closes in.
        urgency = np.clip(
            self.spec.flee_gain * (1.0 - dist[near].min() / self.spec.flee_radius_m) * 2, 0, 1
        )
        direction = np.array([np.cos(heading), np.sin(heading)])
        direction = direction + _obstacle_push(position[:2], obstacles)
        length = np.linalg.norm(direction)
        if length < 1e-9:
            return np.zeros(3)
        vxy = direction / length * self.spec.vehicle.max_speed_mps * urgency
        return np.array([vxy[0], vxy[1], 0.0])


def _obstacle_push(xy: np.ndarray, obstacles: np.ndarray, reach_m: float = 2.0) -> np.ndarray:
    """Repulsion (2,) from pillars whose surface is closer than ``reach_m``."""
    if len(obstacles) == 0:
        return np.zeros(2)
    rel = xy - obstacles[:, :2]
    centre_dist = norm(rel, axis=1)
    surface = centre_dist - obstacles[:, 2]
    weight = np.clip(1.0 - surface / reach_m, 0.0, None) * 2.0
    return (rel / np.maximum(centre_dist, 1e-9)[:, None] * weight[:, None]).sum(axis=0)
