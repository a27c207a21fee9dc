"""A classical distributed encirclement controller: the baseline V-GRN is compared against.

Each drone, from its own perception only:

1. searches (flies forward on a slowly wandering heading) until it sees a target;
2. closes the radial error to the encirclement radius R (the safe distance) with a P-law;
3. spreads along the circle by equalising the angular gaps to the nearest neighbour on each
   side *as it sees them* (cyclic pursuit towards uniform spacing);
4. keeps clear of neighbours and pillars with short-range repulsion;
5. matches the target's altitude.

It needs no field and no pattern, which makes it the natural yardstick for what the V-GRN adds
(adaptive, obstacle-aware patterns).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vgswarm.geometry import norm
from vgswarm.interface import Behaviour, Command, Mission, Perception


@dataclass
class BaselineParams:
    radial_gain: float = 1.2  # 1/s
    tangential_gain: float = 1.0  # 1/s on the arc-length gap difference
    vertical_gain: float = 1.0  # 1/s
    repulsion_radius_m: float = 1.5
    repulsion_gain: float = 3.0  # m/s at contact
    keep_tolerance_m: float = 0.5
    search_speed_fraction: float = 0.6
    search_turn_rate_rps: float = 0.3


class BaselineController:
    """Approach to the safe radius, then spread by angular-gap equalisation."""

    name = "baseline"

    def __init__(self, params: BaselineParams | None = None) -> None:
        self.params = params or BaselineParams()

    def reset(self, n_drones: int, mission: Mission, rng: np.random.Generator) -> None:
        self.mission = mission
        self.rng = rng
        self.search_turn = np.zeros(n_drones)

    def act(self, perception: Perception, active: np.ndarray) -> Command:
        p, m = self.params, self.mission
        n = perception.n_drones
        targets = perception.targets
        t_dist = np.where(perception.target_mask, norm(targets[..., :2], axis=-1), np.inf)
        has_target = np.isfinite(t_dist).any(axis=1) if t_dist.shape[1] else np.zeros(n, bool)
        nearest = np.argmin(t_dist, axis=1) if t_dist.shape[1] else np.zeros(n, int)
        tgt = (
            targets[np.arange(n), nearest] if targets.shape[1] else np.zeros((n, 3))
        )  # (n, 3) body frame
        d = np.maximum(norm(tgt[:, :2], axis=1), 1e-6)
        to_target = tgt[:, :2] / d[:, None]
        radial_err = d - m.safe_distance
        v = np.zeros((n, 3))
        v[:, :2] = p.radial_gain * radial_err[:, None] * to_target

        # Angular gaps around the target, measured from this drone's own view.
        me_rel = -tgt[:, :2]  # my position relative to the target
        phi_me = np.arctan2(me_rel[:, 1], me_rel[:, 0])
        nb_rel = perception.neighbours[..., :2] - tgt[:, None, :2]
        phi_nb = np.arctan2(nb_rel[..., 1], nb_rel[..., 0])
        ccw = (phi_nb - phi_me[:, None]) % (2 * np.pi)
        nb_ok = perception.neighbour_mask & (ccw > 1e-9)
        gap_ahead = np.where(nb_ok, ccw, np.inf).min(axis=1, initial=np.inf)
        gap_behind = 2 * np.pi - np.where(nb_ok, ccw, -np.inf).max(axis=1, initial=-np.inf)
        has_nb = nb_ok.any(axis=1)
        # Without neighbours both gaps are the whole circle: nothing to equalise.
        gap_ahead = np.where(has_nb, gap_ahead, 2 * np.pi)
        gap_behind = np.where(has_nb, gap_behind, 2 * np.pi)
        gap_diff = (gap_ahead - gap_behind) / 2
        tangent = np.column_stack([-me_rel[:, 1], me_rel[:, 0]]) / d[:, None]
        near_ring = np.clip(1.0 - np.abs(radial_err) / m.safe_distance, 0.0, 1.0)
        v[:, :2] += (p.tangential_gain * m.safe_distance * gap_diff * near_ring)[:, None] * tangent
        v[:, 2] = p.vertical_gain * tgt[:, 2]

        # Searching drones fly forward on a slowly wandering heading.
        self.search_turn += self.rng.normal(0.0, 0.2, n) * np.sqrt(m.control_dt)
        self.search_turn = np.clip(self.search_turn, -1, 1)
        search_v = np.zeros((n, 3))
        search_v[:, 1] = p.search_speed_fraction * m.max_speed
        v = np.where(has_target[:, None], v, search_v)
        yaw_rate = np.where(has_target, 0.0, self.search_turn * p.search_turn_rate_rps)

        v[:, :2] += self._repulsion(perception)
        speed = norm(v, axis=1)
        v *= np.minimum(1.0, m.max_speed / np.maximum(speed, 1e-9))[:, None]

        spread_ok = np.abs(gap_diff) * m.safe_distance < p.keep_tolerance_m
        state = np.where(
            ~has_target,
            Behaviour.SEARCHING,
            np.where(
                (np.abs(radial_err) < p.keep_tolerance_m) & spread_ok,
                Behaviour.KEEPING,
                np.where(radial_err > 0, Behaviour.APPROACHING, Behaviour.DEPARTING),
            ),
        )
        return Command(velocity=v, yaw_rate=yaw_rate, state=state.astype(np.int8))

    def _repulsion(self, perception: Perception) -> np.ndarray:
        p = self.params
        out = np.zeros((perception.n_drones, 2))
        for rel, mask, radius in (
            (perception.neighbours[..., :2], perception.neighbour_mask, 0.0),
            (perception.obstacles[..., :2], perception.obstacle_mask, perception.obstacle_radius),
        ):
            if rel.shape[1] == 0:
                continue
            dist = np.maximum(norm(rel, axis=-1), 1e-6)
            surface = dist - radius
            strength = np.clip(1.0 - surface / p.repulsion_radius_m, 0.0, None) * mask
            out -= ((p.repulsion_gain * strength / dist)[..., None] * rel).sum(axis=1)
        return out
