"""Small operations on :class:`~vgswarm.interface.Perception` batches and object arrays."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from vgswarm.interface import Perception

MIN_PILLAR_RADIUS_M = 0.05


def compact(keep: np.ndarray, positions: np.ndarray, radius: np.ndarray):
    """Gather the kept objects of every row to the front and drop columns nobody keeps.

    ``keep (B, K)``, ``positions (B, K, D)``, ``radius (B, K)``; returns the three arrays with
    ``K`` reduced to the largest number of kept objects in any row (order preserved).
    """
    width = int(keep.sum(axis=1).max(initial=0))
    if width == keep.shape[1]:
        return positions, radius, keep
    if keep.shape[1] < 2 or not (keep[:, 1:] & ~keep[:, :-1]).any():
        # Every row's kept objects already come first (sensors fill rows from the front):
        # the first ``width`` columns are what the gather below would pick.
        return positions[:, :width].copy(), radius[:, :width].copy(), keep[:, :width].copy()
    order = np.argsort(~keep, axis=1, kind="stable")[:, :width]
    rows = np.arange(keep.shape[0])[:, None]
    return positions[rows, order], radius[rows, order], keep[rows, order]


def within(points: np.ndarray, centres: np.ndarray, reach: np.ndarray) -> np.ndarray:
    """(B, P) bool: point p lies within ``reach (B, K)`` of some centre ``(B, K, 2|3)``.

    Centres with a non-positive reach never count.
    """
    px, py = points[None, :, 0], points[None, :, 1]
    r2 = np.where(reach > 0, reach * reach, -1.0)
    out = np.zeros((centres.shape[0], points.shape[0]), dtype=bool)
    # K is small (a drone's nearby objects): a loop over it beats reducing a short last axis
    for k in range(centres.shape[1]):
        dx = px - centres[:, k, None, 0]
        dy = py - centres[:, k, None, 1]
        out |= dx * dx + dy * dy < r2[:, k, None]
    return out


def sanitised(p: Perception) -> Perception:
    """Mask objects with non-finite estimates, give pillars a positive radius, and drop the
    padding columns no drone uses (sensors pad to fixed sizes; the field need not pay for it).

    Any sensor may hand over a bad estimate now and then (a fresh track whose radius is not
    known yet); a controller must not fail on it. At least one (masked) target column is kept.
    """
    tmask = p.target_mask & np.isfinite(p.targets).all(axis=-1)
    nmask = p.neighbour_mask & np.isfinite(p.neighbours).all(axis=-1)
    omask = p.obstacle_mask & np.isfinite(p.obstacles).all(axis=-1) & np.isfinite(p.obstacle_radius)
    # a kept radius is finite (omask says so); the others are replaced whatever they hold
    radius = np.where(omask, np.maximum(p.obstacle_radius, MIN_PILLAR_RADIUS_M), 1.0)
    targets, _, tmask = compact(tmask, p.targets, tmask.astype(float))
    neighbours, _, nmask = compact(nmask, p.neighbours, nmask.astype(float))
    obstacles, radius, omask = compact(omask, p.obstacles, radius)
    if targets.shape[1] == 0:
        targets, tmask = np.zeros((p.n_drones, 1, 3)), np.zeros((p.n_drones, 1), dtype=bool)
    return replace(
        p,
        targets=targets,
        target_mask=tmask,
        neighbours=neighbours,
        neighbour_mask=nmask,
        obstacles=obstacles,
        obstacle_radius=radius,
        obstacle_mask=omask,
    )
