"""Contact detection between UAV spheres, and between spheres and pillars.

Contacts are evaluated at every physics step; an *event* is the onset of a contact (a pair that
was apart at the previous step and touches now), so a long scrape counts once.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True, slots=True)
class CollisionEvent:
    time_s: float
    kind: str  # "captor-captor", "captor-target", "captor-obstacle", "target-obstacle"
    a: int  # body index
    b: int  # body index, or obstacle index for "*-obstacle"


def body_contacts(position: np.ndarray, radius: np.ndarray, present: np.ndarray) -> np.ndarray:
    """Upper-triangular (b, b) matrix of touching sphere pairs among ``present`` bodies."""
    delta = position[:, None, :] - position[None, :, :]
    dist2 = np.einsum("ijk,ijk->ij", delta, delta)
    reach = radius[:, None] + radius[None, :]
    touching = dist2 < reach * reach
    touching &= present[:, None] & present[None, :]
    return np.triu(touching, k=1)


def obstacle_contacts(
    position: np.ndarray, radius: np.ndarray, present: np.ndarray, obstacles: np.ndarray
) -> np.ndarray:
    """(b, k) matrix: sphere of body i intersects pillar j (a vertical cylinder on z = 0)."""
    if len(obstacles) == 0:
        return np.zeros((len(position), 0), dtype=bool)
    dxy = position[:, None, :2] - obstacles[None, :, :2]
    horizontal = np.sqrt(np.einsum("ijk,ijk->ij", dxy, dxy))
    touching = horizontal < obstacles[None, :, 2] + radius[:, None]
    touching &= position[:, None, 2] - radius[:, None] < obstacles[None, :, 3]
    return touching & present[:, None]


class CollisionMonitor:
    """Counts contact onsets over an episode."""

    def __init__(self, n_captors: int, n_bodies: int, n_obstacles: int) -> None:
        self.n_captors = n_captors
        self._pairs = np.zeros((n_bodies, n_bodies), dtype=bool)
        self._obst = np.zeros((n_bodies, n_obstacles), dtype=bool)
        self.events: list[CollisionEvent] = []

    def update(
        self,
        time_s: float,
        position: np.ndarray,
        radius: np.ndarray,
        present: np.ndarray,
        obstacles: np.ndarray,
    ) -> None:
        pairs = body_contacts(position, radius, present)
        obst = obstacle_contacts(position, radius, present, obstacles)
        new_pairs = pairs & ~self._pairs
        new_obst = obst & ~self._obst
        self._pairs, self._obst = pairs, obst
        if new_pairs.any():
            for a, b in zip(*np.nonzero(new_pairs), strict=True):
                both_captors = b < self.n_captors
                kind = "captor-captor" if both_captors else "captor-target"
                if a >= self.n_captors:
                    kind = "target-target"
                self.events.append(CollisionEvent(time_s, kind, int(a), int(b)))
        if new_obst.any():
            for a, j in zip(*np.nonzero(new_obst), strict=True):
                kind = "captor-obstacle" if a < self.n_captors else "target-obstacle"
                self.events.append(CollisionEvent(time_s, kind, int(a), int(j)))

    @property
    def contact_tables(self) -> tuple[np.ndarray, np.ndarray]:
        """The contacts of the last check: ``(b, b)`` upper-triangular body pairs and ``(b, k)``
        body-pillar pairs. Compiled sub-steps update them in place."""
        return self._pairs, self._obst

    def apart_for(
        self,
        position: np.ndarray,
        radius: np.ndarray,
        present: np.ndarray,
        obstacles: np.ndarray,
        reach: np.ndarray,
    ) -> bool:
        """True when no contact exists now and none can begin while every body moves at most
        ``reach (b,)`` metres: :meth:`update` would then find nothing, so it may be skipped.

        Growing a body's sphere by ``reach`` (and a margin) only errs towards checking:
        skipping never changes what is counted.
        """
        if self._pairs.any() or self._obst.any():
            return False
        # the contact tests themselves, with every body grown by how far it can move
        grown = radius + reach + 1e-6
        return not (
            body_contacts(position, grown, present).any()
            or obstacle_contacts(position, grown, present, obstacles).any()
        )

    def counts(self) -> dict[str, int]:
        kinds = ("captor-captor", "captor-target", "captor-obstacle", "target-obstacle")
        out = {k: 0 for k in kinds}
        for event in self.events:
            out[event.kind] = out.get(event.kind, 0) + 1
        return out

    def captor_collisions(self) -> int:
        """Events involving a captor: the swarm controller's safety record."""
        return sum(1 for e in self.events if e.kind.startswith("captor"))
