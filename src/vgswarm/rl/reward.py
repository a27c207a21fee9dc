"""The training reward: progress towards the entrapment criterion, minus collisions.

Per captor ``i`` and control tick (``dt`` seconds), with ``d_i`` its horizontal distance to the
target and ``D`` the scenario's safe distance, evaluated on the true state after the tick:

``r_i = progress * (e_i(t) - e_i(t + dt))``
``    + sector * dt * covered(t + dt) / 3``
``    + success * dt * [paper criterion holds at t + dt]``
``    + ring * dt * [captor i is stopped on the ring at t + dt]``
``    - collision * (collision onsets involving captor i during the tick)``

where ``e_i = |d_i - D|`` (eq. 11's term; its decrease is the progress, in metres),
``covered`` is the number of the three fixed 120 deg sectors around the target that hold a
captor stopped on the ring (the paper's Fig. 8 criterion is ``covered == 3``), and "stopped on
the ring" uses the scenario's ``ring_tolerance_m`` and ``stop_speed_mps``
(:func:`vgswarm.metrics.ring_qualified`). Collisions are the onsets the
:class:`~vgswarm.sim.collisions.CollisionMonitor` counts at every physics step (captor-captor
counts for both, captor-target and captor-pillar for the captor). The sector and success terms
are shared by every captor (the swarm's task); the progress, ring and collision terms are the
captor's own. Rewards use the true state (they are a training signal, never an observation).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vgswarm import metrics
from vgswarm.config import ScenarioSpec

__all__ = ["RewardConfig", "RewardTerms", "ring_status"]


@dataclass(frozen=True)
class RewardConfig:
    """Weights of the reward terms (module docstring); set one to 0 to drop its term."""

    progress: float = 1.0  # per metre of reduction of |d - safe distance|
    sector: float = 1.0  # per second with all three sectors covered (pro rata)
    success: float = 1.0  # per second while the paper criterion holds
    ring: float = 0.5  # per second while this captor is stopped on the ring
    collision: float = 10.0  # per collision onset involving this captor


@dataclass(frozen=True)
class RewardTerms:
    """One tick's reward split into its terms, each ``(n,)``; ``total`` is their sum."""

    progress: np.ndarray
    sector: np.ndarray
    success: np.ndarray
    ring: np.ndarray
    collision: np.ndarray

    @property
    def total(self) -> np.ndarray:
        return self.progress + self.sector + self.success + self.ring + self.collision


def ring_status(
    spec: ScenarioSpec, position: np.ndarray, velocity: np.ndarray, failed: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    """At one instant: ``e_i (n,)``, stopped on the ring ``(n,)``, sector index ``(n,)``,
    number of covered sectors. Bodies are the captors then the target (index ``n``)."""
    n = len(failed)
    eligible = ~np.asarray(failed, dtype=bool)
    qualified, bearing = metrics.ring_qualified(
        position[None, :n],
        velocity[None, :n],
        position[None, n],
        velocity[None, n],
        eligible[None],
        spec.safe_distance_m,
        spec.ring_tolerance_m,
        spec.stop_speed_mps,
    )
    dist = np.linalg.norm(position[:n, :2] - position[n, :2], axis=1)
    error = np.abs(dist - spec.safe_distance_m)
    offset = np.deg2rad(spec.sector_offset_deg)
    sector = np.floor(((bearing[0] - offset) % (2 * np.pi)) / (2 * np.pi / 3)).astype(int)
    sector = np.minimum(sector, 2)
    covered = len(set(sector[qualified[0]].tolist()))
    return error, qualified[0], sector, covered


def reward_terms(
    config: RewardConfig,
    dt: float,
    error_before: np.ndarray,
    error_after: np.ndarray,
    on_ring: np.ndarray,
    covered: int,
    collisions: np.ndarray,
) -> RewardTerms:
    """The terms of one tick from the ring status before and after it and the collision counts."""
    n = len(error_after)
    shared = np.ones(n)
    return RewardTerms(
        progress=config.progress * (error_before - error_after),
        sector=config.sector * dt * covered / 3.0 * shared,
        success=config.success * dt * float(covered == 3) * shared,
        ring=config.ring * dt * on_ring.astype(float),
        collision=-config.collision * collisions.astype(float),
    )


def collisions_per_captor(events: list, n_captors: int) -> np.ndarray:
    """Collision onsets involving each captor ``(n,)`` among ``events``."""
    count = np.zeros(n_captors, dtype=int)
    for event in events:
        if event.a < n_captors:
            count[event.a] += 1
        if event.kind == "captor-captor" and event.b < n_captors:
            count[event.b] += 1
    return count
