"""Reuse each drone's pattern level C_P while the scene it is built from has not changed.

The pattern field has no neighbours, so C_P depends only on where targets and pillars are
relative to each other, not on where the drone is: a drone flying past a static scene keeps its
level. A row is recomputed when its objects change, when it sees several targets (grouping then
depends on the observer), or when its target-relative geometry has moved by more than
``reuse_m`` since that row was last computed (the key moves only on recomputation, so a slow
drift cannot creep past the threshold).
"""

from __future__ import annotations

import numpy as np

from vgswarm.grn.field import FieldParams
from vgswarm.grn.pattern import PatternParams, entrapping_pattern


class PatternLevelCache:
    def __init__(self, reuse_m: float) -> None:
        self.reuse_m = reuse_m
        self._state: dict[str, np.ndarray] | None = None

    def level(
        self,
        targets: np.ndarray,
        target_mask: np.ndarray,
        obstacles: np.ndarray,
        radius: np.ndarray,
        obstacle_mask: np.ndarray,
        field_params: FieldParams,
        pattern_params: PatternParams,
    ) -> tuple[np.ndarray, np.ndarray]:
        """C_P ``(B,)`` (NaN without a target) and the enclosed targets ``(B, K)``."""
        n = targets.shape[0]
        first = np.argmax(target_mask, axis=1)
        anchor = targets[np.arange(n), first, :2]
        key_t = np.where(target_mask[..., None], targets[..., :2] - anchor[:, None], 0.0)
        key_o = np.where(obstacle_mask[..., None], obstacles[..., :2] - anchor[:, None], 0.0)
        key_r = np.where(obstacle_mask, radius, 0.0)
        has_target = target_mask.any(axis=1)
        old = self._state
        if old is None or old["key_t"].shape != key_t.shape or old["key_o"].shape != key_o.shape:
            stale = np.ones(n, dtype=bool)
            level = np.full(n, np.nan)
            enclosed = np.zeros(target_mask.shape, dtype=bool)
            new_key_t, new_key_o = key_t, key_o
        else:
            level, enclosed = old["level"].copy(), old["enclosed"].copy()
            moved = np.maximum(
                np.abs(key_t - old["key_t"]).max(axis=(1, 2), initial=0.0),
                np.abs(key_o - old["key_o"]).max(axis=(1, 2), initial=0.0),
            )
            changed = (
                (target_mask != old["target_mask"]).any(axis=1)
                | (obstacle_mask != old["obstacle_mask"]).any(axis=1)
                | (np.abs(key_r - old["key_r"]).max(axis=1, initial=0.0) > 1e-9)
                | (target_mask.sum(axis=1) > 1)
            )
            stale = changed | (moved > self.reuse_m)
            new_key_t, new_key_o = old["key_t"].copy(), old["key_o"].copy()
            new_key_t[stale], new_key_o[stale] = key_t[stale], key_o[stale]
        rows = np.flatnonzero(stale & has_target)
        if rows.size:
            pat = entrapping_pattern(
                targets[rows],
                target_mask[rows],
                obstacles[rows],
                radius[rows],
                obstacle_mask[rows],
                field_params,
                pattern_params,
            )
            level[rows], enclosed[rows] = pat.level, pat.enclosed
        level[~has_target] = np.nan
        enclosed[~has_target] = False
        self._state = {
            "key_t": new_key_t,
            "key_o": new_key_o,
            "key_r": key_r,
            "target_mask": target_mask.copy(),
            "obstacle_mask": obstacle_mask.copy(),
            "level": level,
            "enclosed": enclosed,
        }
        return level, enclosed
