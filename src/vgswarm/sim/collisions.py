"""Contact detection between UAV spheres, and between spheres and pillars.

Contacts are evaluated at every physics step (:mod:`vgswarm.compiled.vehicles`); an *event* is
the onset of a contact (a pair that was apart at the previous step and touches now), so a long
scrape counts once.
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


class CollisionMonitor:
    """Counts contact onsets over an episode; the compiled sub-steps
    (:func:`vgswarm.compiled.vehicles.advance`) keep its contact tables up to date."""

    def __init__(self, n_captors: int, n_bodies: int, n_obstacles: int) -> None:
        self.n_captors = n_captors
        # Body pairs in contact at the last check, as sorted keys a * n_bodies + b (a < b).
        self.touching = np.zeros(0, dtype=np.int64)
        self.obst = np.zeros((n_bodies, n_obstacles), dtype=bool)
        self.events: list[CollisionEvent] = []

    def counts(self) -> dict[str, int]:
        kinds = ("captor-captor", "captor-target", "captor-obstacle", "target-obstacle")
        out = {k: 0 for k in kinds}
        for event in self.events:
            out[event.kind] = out.get(event.kind, 0) + 1
        return out

    def captor_collisions(self) -> int:
        """Events involving a captor: the swarm controller's safety record."""
        return sum(1 for e in self.events if e.kind.startswith("captor"))
