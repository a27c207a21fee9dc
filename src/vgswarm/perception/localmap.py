"""Each drone's local map: the objects it has seen lately, as the paper's
``[X, Y, Z, x, y, W, H, T, N]`` records (position, box, type, lost counter).

One tick: reject bad boxes (counted, never passed on) -> range every box -> move the stored
objects by the drone's own motion (odometry) and predict their boxes -> drop the duplicate of
an object seen by two cameras at once (the cameras overlap by 30 deg) -> associate boxes to
stored objects by optimal assignment (scipy's ``linear_sum_assignment``, only where a drone
has competing candidates) on box IoU within a camera, then, among what is left, by a position
gate (0.5 m + 25 % of the range) for objects moving from one camera to another or reappearing
after misses -> Kalman-update the matched objects' depth, start tentative objects from the rest
-> count misses and forget objects missed for more than ``lost_frames`` frames.

Pillars need more care than drones, and a drone flying along a wall of them shows why:

- *Their place is sharp across the line of sight, loose along it.* The tangent edges of a
  pillar's box give its azimuth to a fraction of a degree; its range comes from the foot, the
  box's most jittered edge (several per cent per frame). Pillars are gated separately across
  (0.3 m + 5 %) and along (0.5 m + 40 %) the line of sight, also for IoU matches: the boxes of
  a wall seen at a grazing angle overlap heavily, and IoU alone swaps neighbours.
- *A box cut by the image border shows only part of the pillar.* Its edge on the border is not
  a tangent, so its width and centre say nothing. Such a box only turns a stored pillar (by its
  uncut edge, with the radius and range the map knows) and never starts one; a pillar cut by
  the facing borders of two neighbouring cameras (close, in their overlap) is put together from
  the edge each camera sees.
- *The same pillar in two cameras* has the same edge azimuths in both (the cameras share one
  centre), while neighbouring pillars of a wall do not; positions would not tell them apart.
- *Walls hold more pillars than a map.* When a map is full, a new object takes the slot of the
  farthest one not seen this frame, if clearly farther (``evict_margin_m``); targets are never
  pushed out by other classes. Otherwise a map full of far pillars keeps a near one out.
- *A range jump can fail the gate* and start a second record; a stale pillar record within
  the gate of, and not nearer than, one seen this frame is forgotten.
- Pillars stand still: their depth filter starts with almost no rate (``initial_rate_sigma``),
  so that coasting through misses does not extrapolate range noise.

Defaults (:class:`LocalMapConfig`): ``lost_frames`` N = 20 frames = 1 s at 20 Hz. The paper
keeps objects "obtained during the last few seconds"; 1 s bridges a neighbour passing in front
of the target (a 0.35 m drone crossing at 1-2 m/s hides it for 0.2-0.5 s) and streaks of
misses at long range, while a target moving at 3 m/s cannot drift more than 3 m from a stale
record before it is dropped. New objects are reported once seen in ``confirm_hits`` = 2 frames
(50 ms), which keeps single-frame false positives out of the controller; a tentative object
missed once is forgotten.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, fields

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, field_validator

from vgswarm.compiled import BlockRunner, check_threads
from vgswarm.compiled import localmap as kernels
from vgswarm.compiled.calls import KernelCall
from vgswarm.perception.camera import CameraRig
from vgswarm.perception.ranging import Ranger, tilt_matrices
from vgswarm.perception.synthetic import N_CLASSES, DetectionTable

_COAST = KernelCall(kernels.coast)

log = logging.getLogger(__name__)


class LocalMapConfig(BaseModel):
    """Association and bookkeeping settings of the local map (see the module docstring)."""

    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)

    max_tracks: int = Field(32, ge=1)
    lost_frames: int = Field(20, ge=0)
    confirm_hits: int = Field(2, ge=1)
    iou_min: float = Field(0.05, gt=0.0, le=1.0)
    gate_abs_m: float = Field(0.5, ge=0.0)
    gate_rel: float = Field(0.25, ge=0.0)
    # Single-frame relative depth error per class (captor, target, obstacle) assumed by the
    # Kalman filter: about what the default detector noise gives at 10 m (captor boxes there
    # are 11 x 4 px); pillars, ranged from their foot, err by 8-14 % per frame at 3-9 m.
    range_rel_sigma: tuple[float, float, float] = (0.08, 0.05, 0.10)
    unreliable_sigma_factor: float = Field(5.0, ge=1.0)
    # Unknown motion of the object along the line of sight: drones manoeuvre, pillars do not.
    accel_sigma: tuple[float, float, float] = (3.0, 3.0, 0.2)
    # Prior on that motion when an object is first seen; pillars stand still, and a loose
    # prior would let range noise over the first frames set them drifting while coasting.
    initial_rate_sigma: tuple[float, float, float] = (2.0, 2.0, 0.05)
    radius_gain: float = Field(0.3, gt=0.0, le=1.0)
    filter_depth: bool = True
    border_tol_px: float = Field(2.0, ge=0.0)
    # Pillars: gates across the line of sight and along it (range), metres + fraction of
    # the range (see vgswarm.compiled.localmap._pillar_gap).
    pillar_gate_across_m: float = Field(0.3, ge=0.0)
    pillar_gate_across_rel: float = Field(0.05, ge=0.0)
    pillar_gate_range_m: float = Field(0.5, ge=0.0)
    pillar_gate_range_rel: float = Field(0.4, ge=0.0)
    evict_margin_m: float = Field(0.5, ge=0.0)
    min_radius_m: float = Field(0.05, gt=0.0)

    @field_validator("initial_rate_sigma", mode="before")
    @classmethod
    def _per_class(cls, value: object) -> object:
        """One number applies to every class."""
        if isinstance(value, int | float):
            return (float(value),) * N_CLASSES
        return value

    @field_validator("initial_rate_sigma")
    @classmethod
    def _positive(cls, value: tuple[float, float, float]) -> tuple[float, float, float]:
        if min(value) <= 0:
            raise ValueError("initial_rate_sigma must be positive")
        return value


@dataclass
class BoxRejections:
    """How many detections were rejected at the map's input, by reason."""

    not_finite: int = 0
    non_positive_size: int = 0
    outside_image: int = 0
    bad_index: int = 0

    @property
    def total(self) -> int:
        return sum(getattr(self, f.name) for f in fields(self))

    def as_dict(self) -> dict[str, int]:
        return {f.name: getattr(self, f.name) for f in fields(self)}


class LocalMap:
    """The local maps of ``n`` drones, as padded arrays ``(n, max_tracks)``; one tick runs in
    :mod:`vgswarm.compiled.localmap`, which owns the storage layout."""

    def __init__(
        self,
        rig: CameraRig,
        ranger: Ranger,
        config: LocalMapConfig | None = None,
        threads: int = 1,
    ) -> None:
        """``threads`` > 1 shares the association step of a tick among threads (the same map
        for any number)."""
        self.threads = check_threads(threads)
        self.rig, self.ranger = rig, ranger
        self.config = c = config or LocalMapConfig()
        model = rig.model
        # Boxes reaching this far from the image centre column may also be in the neighbouring
        # camera (the cameras overlap; fisheye corners reach further round).
        reach = np.arctan2(*model.unproject(np.array([[0.0, 0.0], [0.0, model.cy]]))[:, [0, 2]].T)
        neighbour_gap = np.deg2rad(90.0) - float(np.max(np.abs(reach)))
        edge_dir = np.array([np.sin(neighbour_gap - 0.05), 0.0, np.cos(neighbour_gap - 0.05)])
        self.params = kernels.MapParams(
            iou_min=c.iou_min, gate_abs=c.gate_abs_m, gate_rel=c.gate_rel,
            sigma=np.asarray(c.range_rel_sigma, dtype=float),
            unreliable=c.unreliable_sigma_factor, accel=np.asarray(c.accel_sigma, dtype=float),
            rate0=np.asarray(c.initial_rate_sigma, dtype=float) ** 2,
            radius_gain=c.radius_gain, border_tol=c.border_tol_px,
            across_m=c.pillar_gate_across_m, across_rel=c.pillar_gate_across_rel,
            range_m=c.pillar_gate_range_m, range_rel=c.pillar_gate_range_rel,
            evict=c.evict_margin_m, min_radius=c.min_radius_m,
            u_overlap=float(abs(model.project(edge_dir)[0] - model.cx)),
            deg1=float(np.deg2rad(1.0)), lost_frames=c.lost_frames, confirm=c.confirm_hits,
            filter_depth=c.filter_depth,
        )  # fmt: skip
        self.runner = BlockRunner(self.threads, "localmap")
        self.reset(0)

    def reset(self, n_drones: int) -> None:
        """Forget everything; prepare maps for ``n_drones`` drones."""
        self.n = int(n_drones)
        self.store = kernels.new_store(self.n, self.config.max_tracks)
        self.state = self.store[:, : self.config.max_tracks]
        self.next_id = 0
        self.rejections = BoxRejections()

    # -- views ----------------------------------------------------------------------------
    @property
    def active(self) -> np.ndarray:
        return self.state[..., kernels.ACT] > 0

    @property
    def confirmed(self) -> np.ndarray:
        """Objects reported to the controller ``(n, max_tracks)``."""
        return self.active & (self.state[..., kernels.HITS] >= self.config.confirm_hits)

    @property
    def cls(self) -> np.ndarray:
        return self.state[..., kernels.CLS].astype(np.int64)

    @property
    def pos(self) -> np.ndarray:
        return self.state[..., kernels.POS : kernels.POS + 3]

    @property
    def box(self) -> np.ndarray:
        return self.state[..., kernels.BOX : kernels.BOX + 4]

    @property
    def depth(self) -> np.ndarray:
        return self.state[..., kernels.D]

    @property
    def depth_filter(self) -> np.ndarray:
        """``(n, max_tracks, 5)``: depth, its rate and their covariance ``[p00, p01, p11]``."""
        return self.state[..., kernels.KF : kernels.KF + 5]

    @property
    def radius(self) -> np.ndarray:
        return self.state[..., kernels.RAD]

    @property
    def lost(self) -> np.ndarray:
        return self.state[..., kernels.LOST].astype(np.int64)

    @property
    def hits(self) -> np.ndarray:
        return self.state[..., kernels.HITS].astype(np.int64)

    @property
    def camera(self) -> np.ndarray:
        return self.state[..., kernels.CAM].astype(np.int64)

    @property
    def track_id(self) -> np.ndarray:
        return np.where(self.active, self.state[..., kernels.ID], -1).astype(np.int64)

    @property
    def gt(self) -> np.ndarray:
        return self.state[..., kernels.GT].astype(np.int64)

    # -- one tick -------------------------------------------------------------------------
    def step(
        self,
        det: DetectionTable,
        own_velocity: np.ndarray,
        yaw_rate: np.ndarray,
        dt: float,
        altitude: np.ndarray | None = None,
        attitude: np.ndarray | None = None,
    ) -> None:
        """Update all maps with one frame of detections and the odometry since the last one.

        ``own_velocity`` ``(n, 3)`` is the body-frame velocity and ``yaw_rate`` ``(n,)`` the
        turn rate (CCW) over the last ``dt`` seconds; ``altitude`` ``(n,)`` (altimeter) lets
        pillars be ranged from their foot; ``attitude`` ``(n, 2)`` (AHRS roll and pitch)
        de-rotates the body-fixed cameras' detections (None: level cameras).
        """
        odometry = self._odometry(own_velocity, yaw_rate, dt, altitude, attitude)
        counters = np.array([self.next_id, 0, 0, 0, 0], dtype=np.int64)
        kernels.step(self.store, det, odometry, self.params, self.ranger.params, self.runner,
                     counters)  # fmt: skip
        self.next_id = int(counters[kernels.C_NEXT_ID])
        rej = self.rejections
        for name, k in zip(kernels.REASONS, counters[kernels.C_REJECT :].tolist(), strict=True):
            if k:
                if getattr(rej, name) == 0:
                    log.warning("local map: rejected %d detection(s): %s (counted in "
                                "BoxRejections.%s; further ones are counted silently)", k, name,
                                name)  # fmt: skip
                setattr(rej, name, getattr(rej, name) + k)

    def coast(self, own_velocity: np.ndarray, yaw_rate: np.ndarray, dt: float) -> None:
        """A tick without a new frame (the detector runs slower than the controller): every
        object moves by the drone's own motion over ``dt``; no miss is counted."""
        _COAST(self.store, self._odometry(own_velocity, yaw_rate, dt, None, None),
                      self.params, self.ranger.params)  # fmt: skip

    def _odometry(self, own_velocity, yaw_rate, dt, altitude, attitude) -> kernels.Odometry:
        n, dt = self.n, float(dt)
        return kernels.Odometry(
            np.ascontiguousarray(own_velocity, dtype=float).reshape(n, 3),
            np.ascontiguousarray(yaw_rate, dtype=float).reshape(n), dt,
            kernels.kalman_prediction(dt) if dt > 0 else _NO_PREDICTION,
            np.zeros(max(n, 1)) if altitude is None
            else np.ascontiguousarray(altitude, dtype=float).reshape(-1),
            altitude is not None, tilt_matrices(attitude),
        )  # fmt: skip

    # -- read-out -------------------------------------------------------------------------
    def nearest(self, cls: int, k_max: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Up to ``k_max`` nearest confirmed objects of class ``cls`` per drone: positions
        ``(n, k_max, 3)``, mask ``(n, k_max)`` and radii ``(n, k_max)`` (0 for drones)."""
        return self.nearest_all({cls: k_max})[cls]

    def nearest_all(
        self, maxima: dict[int, int]
    ) -> dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]]:
        """:meth:`nearest` for several classes ``{class: k_max}`` with a single sort."""
        return kernels.nearest(self.store, self.config.confirm_hits, maxima)

    def records(self, drone: int) -> np.ndarray:
        """Drone ``drone``'s map as the paper's records ``[X, Y, Z, x, y, W, H, T, N]`` (box
        centre and size in its camera's pixels), plus the camera, a track id and whether it is
        confirmed, as a structured array."""
        dtype = [
            ("X", "f8"), ("Y", "f8"), ("Z", "f8"), ("x", "f8"), ("y", "f8"), ("W", "f8"),
            ("H", "f8"), ("T", "i8"), ("N", "i8"), ("camera", "i8"), ("id", "i8"),
            ("confirmed", "?"),
        ]  # fmt: skip
        sel = np.nonzero(self.active[drone])[0]
        rec = np.empty(sel.size, dtype=dtype)
        for j, name in enumerate(("X", "Y", "Z")):
            rec[name] = self.pos[drone, sel, j]
        for j, name in enumerate(("x", "y", "W", "H")):
            rec[name] = self.box[drone, sel, j]
        rec["T"], rec["N"] = self.cls[drone, sel], self.lost[drone, sel]
        rec["camera"], rec["id"] = self.camera[drone, sel], self.track_id[drone, sel]
        rec["confirmed"] = self.confirmed[drone, sel]
        return rec


_NO_PREDICTION = np.zeros(30)
