"""A snapshot of the true world, as sensors see it (ground truth; controllers never see it)."""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum

import numpy as np


class BodyKind(IntEnum):
    CAPTOR = 0
    TARGET = 1


@dataclass(frozen=True, slots=True)
class WorldView:
    """Ground truth at one instant. Bodies are captors first, then targets.

    ``visible`` is False for bodies that sensors must not report (a failed captor configured to
    vanish). ``size`` is the physical extent across (m) used by cameras; ``radius`` is the
    collision sphere. Obstacles are vertical pillars ``[x, y, radius, height]`` standing on z = 0.
    """

    time_s: float
    position: np.ndarray  # (b, 3) world ENU
    velocity: np.ndarray  # (b, 3)
    yaw: np.ndarray  # (b,)
    kind: np.ndarray  # (b,) BodyKind
    radius: np.ndarray  # (b,)
    size: np.ndarray  # (b,)
    visible: np.ndarray  # (b,) bool
    obstacles: np.ndarray  # (k, 4)
    n_captors: int
    tilt: np.ndarray | None = None
    """(b, 2) roll and pitch (rad, :func:`~vgswarm.geometry.tilt_rotation`) of bodies whose
    attitude is modelled: body-fixed cameras tilt with them. None: level flight."""

    @property
    def captor_slice(self) -> slice:
        return slice(0, self.n_captors)

    @property
    def target_slice(self) -> slice:
        return slice(self.n_captors, None)
