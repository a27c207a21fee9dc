"""Fixed-size observation vectors built from one captor's own perception, and back.

Each captor's observation is one ``float32`` vector made only from its own row of
:class:`~vgswarm.interface.Perception` (body frame: x right, y nose, z up; metres, m/s), its
own odometry and the mission clock. Layout (``D = 6 + 4 * (Kt + Kn + Ko)``):

=====================  ===========================================  ========================
slice                  fields                                       bounds
=====================  ===========================================  ========================
``[0:3]``              own velocity ``vx, vy, vz`` (body frame)     +-``speed_bound_mps``
``[3]``                own yaw rate (rad/s, counter-clockwise)      +-``yaw_rate_bound_rps``
``[4]``                ``active``: 1 once started and not failed    [0, 1]
``[5]``                elapsed fraction of the scenario duration    [0, 1]
next ``4 * Kt``        targets: ``x, y, z, present`` per slot       +-``position_bound_m``
next ``4 * Kn``        neighbours: ``x, y, z, present`` per slot    +-``position_bound_m``
next ``4 * Ko``        pillars: ``x, y, radius, present`` per slot  +-``position_bound_m``
=====================  ===========================================  ========================

A slot's ``present`` is 1 when it holds an object (the sensor's mask and a finite estimate),
else 0 and the slot is all zeros. When a drone reports more objects of a class than there are
slots, the nearest are kept (horizontal distance; pillars by distance to the surface); kept
objects stay in the sensor's order, so a slot follows the same object from tick to tick as
long as the sensor's order does. Pillar ``x, y`` is the point of its axis at the drone's
altitude. Values are clipped to the bounds (a position bound of twice the sensing range never
clips in practice). :meth:`ObservationLayout.fields` names every index.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vgswarm.config import ScenarioSpec
from vgswarm.interface import Perception

__all__ = ["HEADER", "ObservationLayout"]

HEADER = ("vx", "vy", "vz", "yaw_rate", "active", "time_fraction")
_SLOT = 4
_TARGET_FIELDS = ("x", "y", "z", "present")
_OBSTACLE_FIELDS = ("x", "y", "radius", "present")


@dataclass(frozen=True)
class ObservationLayout:
    """Slot counts and bounds of the observation vector (module docstring for the layout)."""

    max_targets: int = 4
    max_neighbours: int = 16
    max_obstacles: int = 16
    position_bound_m: float = 40.0
    speed_bound_mps: float = 10.0
    yaw_rate_bound_rps: float = 4.0

    def __post_init__(self) -> None:
        for name in ("max_targets", "max_neighbours", "max_obstacles"):
            if getattr(self, name) < 0:
                raise ValueError(f"ObservationLayout.{name} must be >= 0")
        for name in ("position_bound_m", "speed_bound_mps", "yaw_rate_bound_rps"):
            if not getattr(self, name) > 0:
                raise ValueError(f"ObservationLayout.{name} must be > 0")

    @classmethod
    def for_scenario(
        cls,
        spec: ScenarioSpec,
        max_targets: int = 4,
        max_neighbours: int = 16,
        max_obstacles: int = 16,
    ) -> ObservationLayout:
        """Bounds from the scenario: twice the sensing range, 1.5 x the fastest captor motion
        (its speed limit or the 1 m/s of a landing fault), 1.5 x its yaw-rate limit."""
        return cls(
            max_targets=max_targets,
            max_neighbours=max_neighbours,
            max_obstacles=max_obstacles,
            position_bound_m=2.0 * spec.sensing_range_m,
            speed_bound_mps=1.5 * max(spec.captor.max_speed_mps, 1.0),
            yaw_rate_bound_rps=1.5 * spec.captor.max_yaw_rate_rps,
        )

    # ------------------------------------------------------------------ indices
    @property
    def size(self) -> int:
        return len(HEADER) + _SLOT * (self.max_targets + self.max_neighbours + self.max_obstacles)

    @property
    def targets(self) -> slice:
        start = len(HEADER)
        return slice(start, start + _SLOT * self.max_targets)

    @property
    def neighbours(self) -> slice:
        start = self.targets.stop
        return slice(start, start + _SLOT * self.max_neighbours)

    @property
    def obstacles(self) -> slice:
        start = self.neighbours.stop
        return slice(start, start + _SLOT * self.max_obstacles)

    def fields(self) -> list[str]:
        """The name of every index, e.g. ``"neighbour[2].y"``."""
        names = list(HEADER)
        for label, count, parts in (
            ("target", self.max_targets, _TARGET_FIELDS),
            ("neighbour", self.max_neighbours, _TARGET_FIELDS),
            ("obstacle", self.max_obstacles, _OBSTACLE_FIELDS),
        ):
            names += [f"{label}[{k}].{p}" for k in range(count) for p in parts]
        return names

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """``(low, high)`` float32 arrays of shape ``(size,)``."""
        high = np.empty(self.size)
        high[0:3] = self.speed_bound_mps
        high[3] = self.yaw_rate_bound_rps
        high[4:6] = 1.0
        high[len(HEADER) :] = self.position_bound_m
        present = np.arange(len(HEADER), self.size)[_SLOT - 1 :: _SLOT]
        high[present] = 1.0
        low = -high
        low[4:6] = 0.0
        low[present] = 0.0
        radius = self.obstacles.start + 2 + _SLOT * np.arange(self.max_obstacles)
        low[radius] = 0.0
        return low.astype(np.float32), high.astype(np.float32)

    # ------------------------------------------------------------------ encode / decode
    def encode(
        self, perception: Perception, active: np.ndarray, time_fraction: float
    ) -> np.ndarray:
        """Observations ``(n, size)`` float32, row ``i`` from row ``i`` of ``perception`` only."""
        n = perception.n_drones
        out = np.zeros((n, self.size))
        out[:, 0:3] = perception.own_velocity
        if perception.own_yaw_rate is not None:
            out[:, 3] = perception.own_yaw_rate
        out[:, 4] = np.asarray(active, dtype=bool)
        out[:, 5] = np.clip(time_fraction, 0.0, 1.0)
        p = perception
        t_ok = p.target_mask & np.isfinite(p.targets).all(axis=-1)
        n_ok = p.neighbour_mask & np.isfinite(p.neighbours).all(axis=-1)
        o_ok = (
            p.obstacle_mask
            & np.isfinite(p.obstacles[..., :2]).all(axis=-1)
            & np.isfinite(p.obstacle_radius)
            & (p.obstacle_radius > 0)
        )
        norm = np.linalg.norm
        t_key = norm(np.nan_to_num(p.targets[..., :2]), axis=-1)
        n_key = norm(np.nan_to_num(p.neighbours[..., :2]), axis=-1)
        o_key = norm(np.nan_to_num(p.obstacles[..., :2]), axis=-1) - np.nan_to_num(
            p.obstacle_radius
        )
        obstacle_xyr = np.concatenate([p.obstacles[..., :2], p.obstacle_radius[..., None]], axis=-1)
        for sl, values, ok, key, count in (
            (self.targets, p.targets, t_ok, t_key, self.max_targets),
            (self.neighbours, p.neighbours, n_ok, n_key, self.max_neighbours),
            (self.obstacles, obstacle_xyr, o_ok, o_key, self.max_obstacles),
        ):
            out[:, sl] = _slots(values, ok, key, count).reshape(n, -1)
        low, high = self.bounds()
        return np.clip(out, low, high).astype(np.float32)

    def decode(self, observations: np.ndarray, time_s: float = 0.0) -> Perception:
        """The :class:`~vgswarm.interface.Perception` batch that ``observations (m, size)`` hold.

        Rows keep the observation's order; ``present`` slots become the masks; pillars get
        ``z = 0`` (their axis at the drone's altitude).
        """
        obs = np.asarray(observations, dtype=float).reshape(-1, self.size)
        m = obs.shape[0]

        def unpack(sl: slice, count: int) -> tuple[np.ndarray, np.ndarray]:
            block = obs[:, sl].reshape(m, count, _SLOT)
            return block[..., :3], block[..., 3] > 0.5

        targets, tmask = unpack(self.targets, self.max_targets)
        neighbours, nmask = unpack(self.neighbours, self.max_neighbours)
        pillars, omask = unpack(self.obstacles, self.max_obstacles)
        obstacles = np.zeros_like(pillars)
        obstacles[..., :2] = pillars[..., :2]
        radius = np.where(omask, pillars[..., 2], 0.0)
        return Perception(
            time_s=float(time_s),
            targets=np.where(tmask[..., None], targets, 0.0),
            target_mask=tmask,
            neighbours=np.where(nmask[..., None], neighbours, 0.0),
            neighbour_mask=nmask,
            obstacles=np.where(omask[..., None], obstacles, 0.0),
            obstacle_radius=radius,
            obstacle_mask=omask,
            own_velocity=obs[:, 0:3].copy(),
            own_yaw_rate=obs[:, 3].copy(),
        )

    @staticmethod
    def active(observations: np.ndarray) -> np.ndarray:
        """The ``active`` flag of observations ``(m, size)`` as bool ``(m,)``."""
        return np.asarray(observations).reshape(len(observations), -1)[:, 4] > 0.5


def _slots(values: np.ndarray, ok: np.ndarray, key: np.ndarray, count: int) -> np.ndarray:
    """``(n, count, 4)``: the ``count`` nearest valid objects per row, in sensor order, + flag."""
    n, k = ok.shape
    out = np.zeros((n, count, _SLOT))
    if count == 0 or k == 0:
        return out
    rank_key = np.where(ok, key, np.inf)
    nearest = np.argsort(rank_key, axis=1, kind="stable")[:, :count]
    keep = np.zeros_like(ok)
    np.put_along_axis(keep, nearest, True, axis=1)
    keep &= ok
    # Kept objects, in the sensor's order, gathered to the front.
    order = np.argsort(~keep, axis=1, kind="stable")[:, :count]
    width = order.shape[1]
    chosen = np.take_along_axis(keep, order, axis=1)
    gathered = np.take_along_axis(values, order[..., None], axis=1)
    out[:, :width, :3] = np.where(chosen[..., None], gathered[..., :3], 0.0)
    out[:, :width, 3] = chosen
    return out
