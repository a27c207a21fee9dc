"""The true V-GRN pattern contours that the pictures draw, for one target or several.

Targets within the merge distance (``merge_factor`` safe distances, single linkage) share one
merged contour around their mean, as the controller builds it (:mod:`vgswarm.grn.pattern`);
pillars farther than 15 m from every target of a group do not shape its pattern. Patterns are
computed in one batched call per group size for the distinct positions, rounded to 0.1 m.
"""

from __future__ import annotations

import numpy as np

from vgswarm.metrics import target_groups

# Pillars further than this from the target change its pattern by < 1e-3 (docs/vgrn.md).
PATTERN_REACH_M = 15.0
# Target positions closer than this share one pattern computation.
PATTERN_GRID_M = 0.1


def batched_contours(
    targets_xy: np.ndarray, obstacles: np.ndarray, safe_distance_m: float
) -> np.ndarray:
    """The contour ``(U, R, 2)`` of one pattern around all ``K`` targets of each row of
    ``targets_xy (U, K, 2)`` (each row one group)."""
    from vgswarm.grn.pattern import entrapping_pattern, pattern_params_for

    rows = len(targets_xy)
    cells = np.round(targets_xy.reshape(rows, -1) / PATTERN_GRID_M)
    _, first, inverse = np.unique(cells, axis=0, return_index=True, return_inverse=True)
    centres = targets_xy[first]  # (U', K, 2): evaluated at a real position of each cell
    params = pattern_params_for(safe_distance_m)
    if len(obstacles):
        gap = np.linalg.norm(obstacles[None, None, :, :2] - centres[:, :, None], axis=-1)
        near = gap.min(axis=1) - obstacles[None, :, 2] < PATTERN_REACH_M
        pat = entrapping_pattern(
            centres, None, obstacles[:, :2], obstacles[:, 2], near, pattern_params=params
        )
    else:
        pat = entrapping_pattern(centres, None, None, None, None, pattern_params=params)
    return pat.contour[inverse.reshape(-1)]


def group_contours(
    targets_xy: np.ndarray, obstacles: np.ndarray, safe_distance_m: float
) -> tuple[np.ndarray, np.ndarray]:
    """Each target's group ``(F, m)`` (named by its lowest target index) and the contour of
    that group's pattern ``(F, m, R, 2)``, per frame of ``targets_xy (F, m, 2)``; targets of
    one group share the same contour."""
    from vgswarm.grn.pattern import PatternParams

    frames, m = targets_xy.shape[:2]
    merge = PatternParams().merge_factor * safe_distance_m
    groups = target_groups(targets_xy, merge)
    if m == 1:
        return groups, batched_contours(targets_xy, obstacles, safe_distance_m)[:, None]
    members_of: dict[int, list[tuple[int, np.ndarray]]] = {}
    for f in range(frames):
        for label in np.unique(groups[f]):
            members = np.flatnonzero(groups[f] == label)
            members_of.setdefault(len(members), []).append((f, members))
    contours = None
    for rows in members_of.values():
        xy = np.stack([targets_xy[f, members] for f, members in rows])
        found = batched_contours(xy, obstacles, safe_distance_m)
        if contours is None:
            contours = np.empty((frames, m, *found.shape[1:]))
        for (f, members), contour in zip(rows, found, strict=True):
            contours[f, members] = contour
    return groups, contours
