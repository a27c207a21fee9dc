"""The V-GRN lower layer: sample the field around the drone, pick a direction, set the speed.

Paper II.D: points on five circles around the drone (radius 0.5 m, then every 0.6 m) in 180
directions (2 deg apart); the direction whose summed cost over the five circles is lowest wins;
the velocity is eq. 10, ``v = [k s sin(theta), k s cos(theta), k dh]`` with ``theta`` measured
from the body y axis (the nose) towards x (right) and ``dh`` the height difference to the
target. What the cost is depends on the behaviour state; see :mod:`vgswarm.agent`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class SamplingParams:
    n_directions: int = 180
    first_radius_m: float = 0.5
    radius_step_m: float = 0.6
    n_circles: int = 5

    def __post_init__(self) -> None:
        if self.n_directions < 4 or self.n_circles < 1:
            raise ValueError("sampling needs at least 4 directions and 1 circle")
        if self.first_radius_m <= 0 or self.radius_step_m < 0:
            raise ValueError("sampling radii must be positive")

    @property
    def radii(self) -> np.ndarray:
        return self.first_radius_m + self.radius_step_m * np.arange(self.n_circles)

    @property
    def angles(self) -> np.ndarray:
        """Direction angles from the nose (body +y), clockwise towards +x, in [0, 2 pi)."""
        return np.arange(self.n_directions) * (2.0 * np.pi / self.n_directions)


def sample_points(params: SamplingParams) -> np.ndarray:
    """Sample offsets ``(D * C, 2)`` in the body frame, direction-major (D dirs, C circles)."""
    theta = params.angles[:, None]
    r = params.radii[None, :]
    pts = np.stack([r * np.sin(theta), r * np.cos(theta)], axis=-1)  # (D, C, 2)
    return pts.reshape(-1, 2)
