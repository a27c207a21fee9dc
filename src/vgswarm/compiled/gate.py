"""The perception's range gate in a kernel: which estimates lie within the sensing range."""

from __future__ import annotations

import math

from vgswarm.compiled import jit


@jit
def _mask_within(mask, pos, range_m):
    for i in range(pos.shape[0]):
        for j in range(pos.shape[1]):
            x, y, z = pos[i, j, 0], pos[i, j, 1], pos[i, j, 2]
            mask[i, j] = mask[i, j] and math.sqrt(x * x + y * y + z * z) < range_m


@jit
def within_range(targets, target_mask, neighbours, neighbour_mask, obstacles, radius,
                 obstacle_mask, range_m):  # fmt: skip
    """The masks of the estimates nearer than ``range_m``: targets and neighbours ``(n, k, 3)``
    by their distance, pillars by the horizontal distance to their surface (new arrays)."""
    t_mask, n_mask, o_mask = target_mask.copy(), neighbour_mask.copy(), obstacle_mask.copy()
    _mask_within(t_mask, targets, range_m)
    _mask_within(n_mask, neighbours, range_m)
    for i in range(obstacles.shape[0]):
        for j in range(obstacles.shape[1]):
            x, y = obstacles[i, j, 0], obstacles[i, j, 1]
            o_mask[i, j] = o_mask[i, j] and math.sqrt(x * x + y * y) - radius[i, j] < range_m
    return t_mask, n_mask, o_mask
