"""The last check on a velocity command: never towards a neighbour or pillar that is too close.

The sampled costs already steer clear of neighbours and pillars; this filter also covers terms
added after sampling (the normal settling term, the spreading slide) and the motion of
neighbours during the sensing delay.
"""

from __future__ import annotations

import numpy as np

from vgswarm.geometry import norm
from vgswarm.interface import Perception


def safety_filter(
    velocity: np.ndarray,
    perception: Perception,
    neighbour_radius_m: float,
    obstacle_margin_m: float,
    gain: float,
) -> np.ndarray:
    """Horizontal velocity ``(B, 2)`` with the component towards every intruder removed.

    An intruder is a neighbour closer than ``neighbour_radius_m`` (centre distance) or a pillar
    whose surface is closer than ``obstacle_margin_m``; each also adds a push away of ``gain``
    times its depth inside that radius.
    """
    rel = [perception.neighbours[..., :2], perception.obstacles[..., :2]]
    depth = [
        np.where(perception.neighbour_mask, neighbour_radius_m - norm(rel[0], axis=-1), -1.0),
        np.where(
            perception.obstacle_mask,
            obstacle_margin_m + perception.obstacle_radius - norm(rel[1], axis=-1),
            -1.0,
        ),
    ]
    out = velocity.copy()
    for r, d in zip(rel, depth, strict=True):
        if r.shape[1] == 0:
            continue
        inside = d > 0  # (B, K)
        if not inside.any():
            continue
        unit = r / np.maximum(norm(r, axis=-1, keepdims=True), 1e-9)
        # A masked slot may hold garbage (NaN): 0 * NaN would leak it into the row's command,
        # and only when another row's intruder shares its column.
        unit = np.where(inside[..., None], unit, 0.0)
        # The projections only ever remove approach speed, so their order does not matter.
        for k in np.flatnonzero(inside.any(axis=0)):
            towards = np.einsum("ij,ij->i", out, unit[:, k])
            cut = inside[:, k] & (towards > 0)
            out -= np.where(cut, towards, 0.0)[:, None] * unit[:, k]
        out -= ((gain * np.where(inside, d, 0.0))[..., None] * unit).sum(axis=1)
    return out
