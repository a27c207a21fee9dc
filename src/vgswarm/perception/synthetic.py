"""Geometric detector: the boxes a good real detector would report, with its typical errors.

Every body is a solid whose silhouette is sampled and pushed through the camera model of each
of the four cameras: drones are ellipsoids (width ``size``, height ``size * height_ratio``; an
ellipsoid's outline does not change with the drone's yaw, as a quadcopter's roughly does not),
pillars are vertical cylinders from the ground to their top. The box is the bounding box of the
projected samples, clipped at the image border; a box the border cuts is then trimmed to the part
of the object in view (a dense outline clipped to the image),
as a real detector's box is. All samples are points of the solid, so the box never exceeds the
exact one; the samples sit on the silhouette's horizontal and vertical
extremes (ellipsoid: tangent points; pillar: both vertical edges at foot, eye level and top,
and the nearest points of foot and top rims), which makes boxes exact for objects at eye level.
Pillar samples outside the vertical field of view slide along their vertical line to its edge
(and lie exactly on the border, so that a cut edge stays cut under noise), so a cut pillar's box
bounds the part in view (with a fisheye lens the part beyond the border bends further in and
would widen the box; a line beyond the image corner's azimuth bounds it only at the side
border).

Occlusion rule: a box is dropped when at least ``occlusion_drop_fraction`` (default 0.5) of its
area is covered by boxes of nearer objects in the same camera. Coverage is the sum of pairwise
overlaps, capped at 1: exact when the occluders do not overlap each other (the usual case with a
few objects), conservative otherwise. Boxes kept are not trimmed (a detector trained on full
objects reports the whole object when most of it is visible).

Noise (see :class:`DetectorNoise` for the defaults and their reasons): each box edge moves by
Gaussian jitter that grows with the box side; a smooth, view-dependent scale bias (a real
detector draws a slightly different box from each side of the same drone); misses whose
probability rises as boxes shrink; a hard minimum box side; rare false positives.
"""

from __future__ import annotations

import functools
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

from vgswarm.compiled import BlockRunner, check_threads, row_blocks
from vgswarm.compiled.calls import KernelCall
from vgswarm.geometry import tilt_rotation
from vgswarm.perception.camera import THETA_LIMIT, CameraModel, CameraRig, extended_lens_scale
from vgswarm.sim.world import WorldView

CLASS_CAPTOR = 0
CLASS_TARGET = 1
CLASS_OBSTACLE = 2
CLASS_NAMES: tuple[str, ...] = ("captor", "target", "obstacle")
N_CLASSES = 3


class DetectorNoise(BaseModel):
    """Detector error model. ``DetectorNoise.none()`` gives exact boxes.

    Defaults describe a detector like the paper's (AP50 97.6 %, AP50-95 80.5 % at native
    resolution on the stitched frame):

    - ``edge_sigma_px`` 0.25 px + ``edge_sigma_frac`` 3 % of the box side per edge: sub-pixel
      edge localisation plus an error proportional to size. With the bias below, boxes of
      drones at 2-10 m have a mean IoU of 0.86 with the truth (5th percentile 0.74), about
      what an AP50-95 of 80 % implies.
    - ``aspect_bias_frac`` 2 %: box scale varies as ``1 + b sin(2 aspect + phase)`` with the
      side the drone is seen from (paper IV-A: "a slightly different bounding box at different
      perspectives"); unlike jitter, filtering over time does not remove it.
    - ``min_box_px`` 2 px: nothing narrower or lower is ever detected (a stride-4 head cannot).
    - misses: ``miss_floor`` 1 % everywhere, rising as a logistic of the geometric-mean side
      ``sqrt(w h)``, 50 % at ``miss_half_px`` 3.5 px with width ``miss_width_px`` 0.75 px: a
      captor is missed ~3 % of frames at 10 m and ~30 % at 15 m, the paper's "effective range
      of 10 m".
    - ``false_positive_rate`` 0.001 per camera frame (one every ~12 s per drone at 4 x 20 Hz;
      a confidence threshold of 0.6 makes them rare), side log-uniform in
      [``fp_min_px``, ``fp_max_px``], class uniform.
    """

    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)

    edge_sigma_px: float = Field(0.25, ge=0.0)
    edge_sigma_frac: float = Field(0.03, ge=0.0, le=0.5)
    aspect_bias_frac: float = Field(0.02, ge=0.0, lt=0.5)
    min_box_px: float = Field(2.0, gt=0.0)
    miss_floor: float = Field(0.01, ge=0.0, le=1.0)
    miss_half_px: float = Field(3.5, ge=0.0)
    miss_width_px: float = Field(0.75, gt=0.0)
    false_positive_rate: float = Field(0.001, ge=0.0)
    fp_min_px: float = Field(4.0, gt=0.0)
    fp_max_px: float = Field(40.0, gt=0.0)

    # The measured model (``model="cnn"``, :mod:`vgswarm.detector.calibrate`); the fields
    # below are read only by it, and the hand-set ``ideal`` model ignores them.
    model: Literal["ideal", "cnn"] = "ideal"
    """``ideal``: the hand-set model above (misses independent from frame to frame).
    ``cnn``: recall a logistic of the box's short side per class, two-state Markov misses and
    AR(1) edge errors per (observer, object), a bias of the edges, class swaps and false
    positives of fitted classes, sizes and heights."""
    recall_max: tuple[float, float, float] = (0.99, 0.99, 0.99)
    """Per class (captor, target, obstacle): the recall of large boxes."""
    recall_half_px: tuple[float, float, float] = (3.0, 3.0, 3.0)
    """Per class: the short side (px) at which recall is half of ``recall_max``."""
    recall_width_px: tuple[float, float, float] = (0.75, 0.75, 0.75)
    """Per class: the logistic's width (px)."""
    miss_persistence: float = Field(0.0, ge=0.0, lt=1.0)
    """Lag-1 correlation of an object's misses from one detector output to the next:
    ``P(miss | missed) = p + rho (1 - p)``, ``P(miss | seen) = p (1 - rho)``, which keeps the
    miss rate ``p`` of its size and makes misses come in runs of mean ``1 / (1 - P(miss |
    missed))``."""
    edge_persistence: float = Field(0.0, ge=0.0, lt=1.0)
    """Lag-1 correlation of each edge's error (AR(1); its spread stays ``sigma`` of the
    size: heteroscedastic)."""
    edge_bias_px: float = 0.0
    edge_bias_frac: float = 0.0
    """Each edge moves outwards by ``edge_bias_px + edge_bias_frac * side`` (negative: the
    box shrinks)."""
    confusion: tuple[tuple[float, float, float], ...] = (
        (1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0),
    )  # fmt: skip
    """Row: true class; column: the probability of reporting each class (captors and targets
    swap between themselves only, so that a detection's truth index stays a body's)."""
    crowd_margin_px: float = Field(3.0, ge=0.0)
    crowd_half_px: float = Field(0.0, ge=0.0)
    """A box with another kept box of its camera within ``crowd_margin_px`` has the recall of
    a box this much smaller (the CNN merges or loses small objects that touch in the
    image)."""
    fp_class_weights: tuple[float, float, float] = (1.0, 1.0, 1.0)
    """Relative frequencies of the false positives' classes."""
    fp_v_range: tuple[float, float] = (0.0, 1.0)
    """Where false positives' centres fall, as fractions of the image height (0: top)."""

    @model_validator(mode="after")
    def _cnn_fields(self) -> DetectorNoise:
        if any(not 0.0 <= r <= 1.0 for r in self.recall_max):
            raise ValueError("recall_max must lie in [0, 1]")
        if any(h < 0.0 for h in self.recall_half_px) or any(w <= 0 for w in self.recall_width_px):
            raise ValueError("recall_half_px must be >= 0 and recall_width_px > 0")
        rows = np.asarray(self.confusion, dtype=float)
        if rows.shape != (3, 3) or np.any(rows < 0) or np.any(np.abs(rows.sum(1) - 1) > 1e-6):
            raise ValueError("confusion must be 3 rows of 3 probabilities, each row summing to 1")
        if rows[0, 2] > 0 or rows[1, 2] > 0 or rows[2, 2] != 1.0:
            # a swap keeps the truth's index space: bodies stay bodies, pillars pillars
            raise ValueError(
                "confusion swaps the drone classes only: its last row must be "
                "(0, 0, 1) and its last column 0 elsewhere"
            )
        if any(w < 0 for w in self.fp_class_weights) or sum(self.fp_class_weights) <= 0:
            raise ValueError("fp_class_weights must be non-negative, not all zero")
        lo, hi = self.fp_v_range
        if not 0.0 <= lo < hi <= 1.0:
            raise ValueError("fp_v_range must be (lo, hi) with 0 <= lo < hi <= 1")
        return self

    @classmethod
    def none(cls) -> DetectorNoise:
        """Exact boxes: no jitter, bias, misses or false positives; boxes under 1 px dropped."""
        return cls(
            edge_sigma_px=0.0,
            edge_sigma_frac=0.0,
            aspect_bias_frac=0.0,
            min_box_px=1.0,
            miss_floor=0.0,
            miss_half_px=0.0,
            false_positive_rate=0.0,
        )

    @classmethod
    def preset(cls, name: str) -> DetectorNoise:
        """``"default"`` (alias ``"ideal"``: the hand-set model), ``"none"`` (alias
        ``"exact"``), ``"cnn"`` (the model measured from the shipped CNN,
        :data:`CNN_PROFILE`) or the path of a detector profile (``.json``, from ``vgswarm
        calibrate-detector``)."""
        if name in ("default", "ideal"):
            return cls()
        if name in ("none", "exact"):
            return cls.none()
        if name == "cnn":
            return load_profile(CNN_PROFILE)
        if name.endswith(".json"):
            return load_profile(name)
        raise ValueError(
            f"unknown detector noise preset {name!r}; use 'ideal' (alias 'default'), 'cnn', "
            "'none' or a profile .json"
        )

    @property
    def is_exact(self) -> bool:
        return (
            self.model == "ideal"
            and self.edge_sigma_px == 0.0
            and self.edge_sigma_frac == 0.0
            and self.aspect_bias_frac == 0.0
            and self.miss_floor == 0.0
            and self.miss_half_px == 0.0
            and self.false_positive_rate == 0.0
        )


CNN_PROFILE = Path(__file__).resolve().parent.parent / "models" / "detector_cnn.json"
"""The shipped detector profile ``cnn``: the noise measured from ``vgdet_p2.onnx``."""


def load_profile(path: str | Path) -> DetectorNoise:
    """The :class:`DetectorNoise` of a detector profile file (``{"noise": {...}, ...}``); a
    :class:`~vgswarm.errors.ConfigError` naming the file for a missing or bad one."""
    from pydantic import ValidationError

    from vgswarm.errors import ConfigError, first_validation_error

    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        raise ConfigError(f"detector profile {str(path)!r} not found") from None
    except (OSError, ValueError) as err:
        raise ConfigError(f"cannot read detector profile {str(path)!r}: {err}") from None
    if not isinstance(data, dict) or not isinstance(data.get("noise"), dict):
        raise ConfigError(f"detector profile {str(path)!r} has no 'noise' object")
    try:
        return DetectorNoise(**data["noise"])
    except ValidationError as err:
        raise ConfigError(
            f"detector profile {str(path)!r}: {first_validation_error(err)}"
        ) from None
    except TypeError as err:
        raise ConfigError(f"detector profile {str(path)!r}: {err}") from None


class BodyShapes(BaseModel):
    """Heights of the drone ellipsoids as a fraction of their width (``WorldView.size``):
    captor 0.12 m / 0.35 m, target 0.30 m / 0.90 m."""

    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)

    captor_height_ratio: float = Field(0.12 / 0.35, gt=0.0)
    target_height_ratio: float = Field(0.30 / 0.90, gt=0.0)


class DetectorConfig(BaseModel):
    """Everything the synthetic detector needs besides the camera rig."""

    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)

    noise: DetectorNoise = Field(default_factory=DetectorNoise)
    shapes: BodyShapes = Field(default_factory=BodyShapes)
    occlusion_drop_fraction: float = Field(0.5, gt=0.0, le=1.0)
    silhouette_samples: int = Field(8, ge=8, multiple_of=4)


@dataclass(frozen=True, slots=True)
class Scene:
    """What each observer's cameras face, relative to the observer, in its body frame.

    Row ``i`` holds observer ``i``'s view; bodies and pillars may differ per row (calibration
    and evaluation put one object in front of each of many observers). Pillars are
    ``[x, y, radius, z_bottom, z_top]`` with heights relative to the cameras.
    """

    rel_pos: np.ndarray  # (n, B, 3) body centres
    size: np.ndarray  # (n, B) width (m)
    height: np.ndarray  # (n, B) height (m)
    cls: np.ndarray  # (n, B) class id
    mask: np.ndarray  # (n, B) bool: body exists and is not the observer itself
    gt: np.ndarray  # (n, B) ground-truth body index
    aspect: np.ndarray  # (n, B) direction of the observer seen from the body, in its own frame
    pillars: np.ndarray  # (n, P, 5)
    pillar_mask: np.ndarray  # (n, P) bool
    pillar_gt: np.ndarray  # (n, P) obstacle index
    altitude: np.ndarray  # (n,) observer height above the ground
    tilt: np.ndarray | None = None
    """(n, 3, 3) each observer's level-from-body rotation (:func:`~vgswarm.geometry.
    tilt_rotation`): its body-fixed cameras tilt with it. None: level cameras."""

    @property
    def n_observers(self) -> int:
        return int(self.altitude.shape[0])


def scene_from_world(
    world: WorldView,
    observers: np.ndarray | None = None,
    shapes: BodyShapes | None = None,
    reach: float = math.inf,
    altitude: np.ndarray | None = None,
) -> Scene:
    """The scene each of ``observers`` (body indices; default: all captors) faces in ``world``,
    at their true heights above the ground or at ``altitude`` (their altimeters' readings).

    Row ``i`` lists the bodies in ascending order (``gt``), the observer itself masked. With
    a finite ``reach`` (:attr:`SyntheticDetector.reach` of the detector that will see it) a
    row leaves out the bodies that can neither yield a box nor hide one that can, and rows
    are padded (masked) to the longest: the detector finds the same detections in it, at a
    cost that grows with what each observer may see instead of with the swarm."""
    shapes = shapes or BodyShapes()
    obs = np.arange(world.n_captors) if observers is None else np.asarray(observers)
    obs = np.ascontiguousarray(obs, np.int64).reshape(-1)
    w = _world_arrays(world)
    arrays, height = _scene_rows_call()(
        w.position, w.yaw, obs, w.kind, w.size, w.visible, w.obstacles, _height_ratios(shapes),
        float(reach),
    )  # fmt: skip
    altitude = height if altitude is None else np.ascontiguousarray(altitude, dtype=np.float64)
    return Scene(*arrays, altitude=altitude, tilt=_observer_tilt(world, obs))


def _world_arrays(world: WorldView):
    from vgswarm.compiled import detector as kernels

    c, f64 = np.ascontiguousarray, np.float64
    return kernels.World(
        c(world.position, f64).reshape(-1, 3), c(world.yaw, f64), c(world.kind, np.int64),
        c(world.size, f64), c(world.visible, np.bool_), c(world.obstacles, f64).reshape(-1, 4),
    )  # fmt: skip


def _observer_tilt(world: WorldView, obs: np.ndarray) -> np.ndarray | None:
    """The observers' level-from-body rotations (None: every camera level)."""
    roll_pitch = None if world.tilt is None else np.asarray(world.tilt, dtype=float)[obs]
    if roll_pitch is None or not np.any(roll_pitch != 0.0):
        return None
    return np.ascontiguousarray(tilt_rotation(roll_pitch[:, 0], roll_pitch[:, 1]))


@functools.cache
def _scene_rows_call() -> KernelCall:
    from vgswarm.compiled import detector as kernels

    return KernelCall(kernels.scene_rows)


def _height_ratios(shapes: BodyShapes) -> np.ndarray:
    """The kernels' table of height ratios by body kind (target, captor), made again only for
    other shapes than last time (an identity test: hashing a model costs more than the table)."""
    global _ratios_of
    if _ratios_of[0] is not shapes:
        _ratios_of = (shapes, np.array([shapes.target_height_ratio, shapes.captor_height_ratio]))
    return _ratios_of[1]


_ratios_of: tuple[BodyShapes | None, np.ndarray] = (None, np.zeros(2))


@dataclass(frozen=True, slots=True)
class DetectionTable:
    """A flat table of detections, one row each, sorted by drone.

    ``box`` is ``[cx, cy, w, h]`` in the pixels of camera ``camera``; ``gt`` is the true body
    index (obstacle index for class 2), -1 for false positives: for evaluation only.
    """

    drone: np.ndarray  # (m,) int
    camera: np.ndarray  # (m,) int
    cls: np.ndarray  # (m,) int
    box: np.ndarray  # (m, 4) float
    gt: np.ndarray  # (m,) int

    @property
    def n(self) -> int:
        return int(self.drone.shape[0])

    @classmethod
    def empty(cls) -> DetectionTable:
        z = np.zeros(0, dtype=np.int64)
        return cls(z, z.copy(), z.copy(), np.zeros((0, 4)), z.copy())

    @classmethod
    def from_arrays(
        cls,
        drone: np.ndarray,
        camera: np.ndarray,
        class_id: np.ndarray,
        box: np.ndarray,
        gt: np.ndarray | None = None,
    ) -> DetectionTable:
        """Build a table from columns (e.g. the output of a real detector), sorted by drone."""
        drone = np.asarray(drone, dtype=np.int64).reshape(-1)
        gt_arr = np.full(drone.shape, -1, dtype=np.int64) if gt is None else np.asarray(gt)
        table = cls(
            drone,
            np.asarray(camera, dtype=np.int64).reshape(-1),
            np.asarray(class_id, dtype=np.int64).reshape(-1),
            np.asarray(box, dtype=float).reshape(-1, 4),
            gt_arr.astype(np.int64).reshape(-1),
        )
        if table.n and np.any(np.diff(drone) < 0):
            table = table.select(np.argsort(drone, kind="stable"))
        return table

    def select(self, index: np.ndarray) -> DetectionTable:
        return DetectionTable(
            self.drone[index], self.camera[index], self.cls[index], self.box[index], self.gt[index]
        )

    def to_records(self) -> np.ndarray:
        """The table as a NumPy structured array (fields drone, camera, cls, cx, cy, w, h, gt)."""
        dtype = [
            ("drone", "i4"), ("camera", "i1"), ("cls", "i1"),
            ("cx", "f4"), ("cy", "f4"), ("w", "f4"), ("h", "f4"), ("gt", "i4"),
        ]  # fmt: skip
        rec = np.empty(self.n, dtype=dtype)
        for name in ("drone", "camera", "cls", "gt"):
            rec[name] = getattr(self, name)
        for k, name in enumerate(("cx", "cy", "w", "h")):
            rec[name] = self.box[:, k]
        return rec


class SyntheticDetector:
    """Projects the shapes of a :class:`Scene` through a :class:`CameraRig` into detections.

    The geometry runs in the kernels of :mod:`vgswarm.compiled.detector`, one call per block
    of observers; ``threads`` > 1 shares the blocks among threads (the same detections for any
    number)."""

    def __init__(
        self, rig: CameraRig | None = None, config: DetectorConfig | None = None, threads: int = 1
    ) -> None:
        from vgswarm.compiled import detector as kernels

        self.threads = check_threads(threads)
        self._kernels = kernels
        self._runner = BlockRunner(self.threads, "detector")
        self._keep_boxes = KernelCall(kernels.keep_boxes)
        self._world_boxes = KernelCall(kernels.world_boxes)
        self._apply_noise = KernelCall(kernels.apply_noise)
        self.rig = rig or CameraRig()
        self.config = config or DetectorConfig()
        self._camera = _camera_constants(self.rig, kernels)
        self._shapes = _sample_coefficients(self.config.silhouette_samples, kernels)
        model = self.rig.model
        corner = math.hypot(model.cx / model.fx, model.cy / model.fy)
        self._lens_scale = min(model.fx, model.fy) * extended_lens_scale(model, corner, _SPREAD)
        self._config_seen: DetectorConfig | None = None
        self._image_size = np.array([float(model.width), float(model.height)])
        self.reset()
        self._no_tracks = self._tracks

    def reset(self) -> None:
        """Forget every object's miss state and edge errors (the measured model's memory from
        one detector output to the next); a new episode starts with this."""
        self._tracks = self._kernels.Tracks(
            0, np.zeros((0, 0), dtype=np.int64), np.zeros((0, 0), dtype=np.bool_),
            np.zeros((0, 0, 4)),
        )  # fmt: skip

    def _next_tracks(self, n: int, gt: np.ndarray):
        """The tracks for this output, sized for ``n`` observers and objects up to ``gt``'s
        largest (grown, state kept; reset where the number of observers changed)."""
        t = self._tracks
        if t.last.shape[0] != n:
            t = self._kernels.Tracks(
                0, np.zeros((n, 0), dtype=np.int64), np.zeros((n, 0), dtype=np.bool_),
                np.zeros((n, 0, 4)),
            )  # fmt: skip
        need = 2 * (int(gt.max()) + 1) if gt.size else 0
        m = t.last.shape[1]
        if need > m:
            grow = max(need, 2 * m)
            last = np.full((n, grow), -2, dtype=np.int64)
            missed = np.zeros((n, grow), dtype=np.bool_)
            z = np.zeros((n, grow, 4))
            last[:, :m], missed[:, :m], z[:, :m] = t.last, t.missed, t.z
            t = self._kernels.Tracks(t.call, last, missed, z)
        self._tracks = t = t._replace(call=t.call + 1)
        return t

    @property
    def reach(self) -> float:
        """Beyond this many times its bounding radius (the largest semi-axis) a body's box is
        narrower or lower than ``min_box_px``.

        Every silhouette and outline point lies within ``asin(r / d)`` of the body's centre
        direction; a box with a point in the image then lies within ``theta_image + 2 asin(r /
        d)`` of the optical axis (``theta_image``: the image corner's angle), where the lens
        moves a pixel by at most ``L`` times the angle between two rays
        (:func:`~vgswarm.perception.camera.extended_lens_scale`). The box side is then at most
        ``2 L asin(r / d)``."""
        return self._limits()[0].reach

    def _limits(self):
        """The configuration's constants for the kernels (looked up again after a change)."""
        config = self.config
        if config is not self._config_seen:
            noise = config.noise
            self._config_seen = config
            # A margin far above the rounding of the projections.
            scale = self._lens_scale * 1.01
            reach = math.inf
            if math.isfinite(scale):
                reach = 1.0 / math.sin(min(noise.min_box_px / (2 * scale), _SPREAD / 2))
            self._limit_args = self._kernels.Limits(
                float(noise.min_box_px), float(config.occlusion_drop_fraction), reach
            )
            self._noise_args = self._kernels.Noise(
                float(noise.edge_sigma_px), float(noise.edge_sigma_frac),
                float(noise.aspect_bias_frac), float(noise.miss_floor),
                float(noise.miss_half_px), float(noise.miss_width_px),
            )  # fmt: skip
            self._cnn_args = self._kernels.CnnNoise(
                noise.model == "cnn", np.array(noise.recall_max, dtype=float),
                np.array(noise.recall_half_px, dtype=float),
                np.array(noise.recall_width_px, dtype=float), float(noise.miss_persistence),
                float(noise.edge_persistence), float(noise.edge_bias_px),
                float(noise.edge_bias_frac), confusion_cdf(noise.confusion),
                float(noise.crowd_margin_px), float(noise.crowd_half_px),
            )  # fmt: skip
        return self._limit_args, self._noise_args

    def detect(self, scene: Scene, rng: np.random.Generator | None = None) -> DetectionTable:
        """Detections of every observer's four cameras; ``rng`` may be None only without noise."""
        self._check_rng(rng)
        kernels, (limits, _) = self._kernels, self._limits()
        arrays = _scene_arrays(scene, kernels)
        n = scene.n_observers
        blocks = row_blocks(n, self.threads, kernels.MIN_OBSERVERS_PER_THREAD)
        lens, rig = self._camera
        tilt = _NO_TILT if scene.tilt is None else np.ascontiguousarray(scene.tilt, dtype=float)
        if tilt.shape[0] not in (0, n):
            raise ValueError(f"scene.tilt has {tilt.shape[0]} rows for {n} observers")
        jobs = [(arrays, lo, hi, lens, rig, self._shapes, limits, tilt) for lo, hi in blocks]
        parts = self._runner.map(self._keep_boxes, jobs)
        kept = parts[0] if len(parts) == 1 else tuple(map(np.concatenate, zip(*parts, strict=True)))
        return self._noisy(kept, arrays.aspect, n, rng)

    def detect_world(
        self, world: WorldView, rng: np.random.Generator | None, altitude: np.ndarray | None
    ) -> tuple[DetectionTable, np.ndarray]:
        """``detect(scene_from_world(world, None, shapes, reach, altitude), rng)`` and that
        scene's altitudes, the scene and its boxes in one kernel call where the captors are one
        block of observers."""
        n = world.n_captors
        if len(row_blocks(n, self.threads, self._kernels.MIN_OBSERVERS_PER_THREAD)) > 1:
            scene = scene_from_world(world, None, self.config.shapes, self.reach, altitude)
            return self.detect(scene, rng), scene.altitude
        self._check_rng(rng)
        limits, _ = self._limits()
        observers = _captor_indices(n)
        tilt = _observer_tilt(world, observers)
        lens, rig = self._camera
        kept, aspect, height = self._world_boxes(
            _world_arrays(world), observers, _height_ratios(self.config.shapes), limits.reach,
            lens, rig, self._shapes, limits, _NO_TILT if tilt is None else tilt,
        )  # fmt: skip
        altitude = height if altitude is None else np.ascontiguousarray(altitude, dtype=np.float64)
        return self._noisy(kept, aspect, n, rng), altitude

    def _check_rng(self, rng: np.random.Generator | None) -> None:
        if rng is None and not self.config.noise.is_exact:
            raise ValueError("a noisy detector needs an np.random.Generator; pass rng=...")

    def _noisy(self, kept, aspect, n: int, rng: np.random.Generator | None) -> DetectionTable:
        """The table of the ``kept`` boxes (:func:`~vgswarm.compiled.detector.keep_boxes`)
        after the noise, false positives added: the detector's draws, in a fixed order."""
        noise = self.config.noise
        exact = noise.is_exact
        k = kept[0].shape[0]
        cnn, u_class, tracks = self._cnn_args, _NO_DRAWS, self._no_tracks
        if exact or not k:
            u_draw, eps = np.zeros(0), np.zeros((0, 4))
        else:
            u_draw = rng.random(k)
            eps = rng.standard_normal((k, 4))
            if cnn.on:
                u_class = rng.random(k)
        if cnn.on:
            # a tick without a kept box still ends every object's run of outputs
            tracks = self._next_tracks(n, kept[4])
        table = DetectionTable(*self._apply_noise(
            kept, aspect, aspect.shape[1], self._limits()[1], self._image_size, u_draw, eps,
            cnn, u_class, tracks,
        ))  # fmt: skip
        if not exact and noise.false_positive_rate > 0:
            table = add_false_positives(table, n, self.rig, noise, rng)
        return table


def add_false_positives(
    table: DetectionTable, n: int, rig: CameraRig, noise: DetectorNoise, rng: np.random.Generator
) -> DetectionTable:
    """``table`` with false positives added: a Poisson number per camera of each of ``n``
    observers, of a random class and a log-uniform size, anywhere in the image (truth -1);
    rows sorted by observer, stably."""
    counts = rng.poisson(noise.false_positive_rate, size=(n, rig.n_cameras))
    k = int(counts.sum())
    if k == 0:
        return table
    ii, cc = np.nonzero(counts)
    rep = counts[ii, cc]
    drone, cam = np.repeat(ii, rep), np.repeat(cc, rep)
    measured = noise.model == "cnn"
    if measured:
        weights = np.asarray(noise.fp_class_weights, dtype=float)
        cls = np.minimum(np.searchsorted(np.cumsum(weights / weights.sum()),
                                         rng.random(k), side="right"), N_CLASSES - 1)  # fmt: skip
    else:
        cls = rng.integers(0, N_CLASSES, size=k)
    side = np.exp(rng.uniform(np.log(noise.fp_min_px), np.log(noise.fp_max_px), size=k))
    aspect = np.where(cls == CLASS_OBSTACLE, 0.3, 3.0)  # width / height
    w, h = side * np.sqrt(aspect), side / np.sqrt(aspect)
    model = rig.model
    w, h = np.minimum(w, model.width), np.minimum(h, model.height)
    cx = rng.uniform(w / 2, model.width - w / 2)
    if measured:
        lo, hi = noise.fp_v_range
        v_lo = np.minimum(np.maximum(lo * model.height, h / 2), model.height - h / 2)
        v_hi = np.maximum(np.minimum(hi * model.height, model.height - h / 2), v_lo)
        cy = rng.uniform(v_lo, v_hi)
    else:
        cy = rng.uniform(h / 2, model.height - h / 2)
    fp = DetectionTable(
        drone, cam, cls.astype(np.int64), np.stack([cx, cy, w, h], -1), np.full(k, -1)
    )
    merged = DetectionTable(
        np.concatenate([table.drone, fp.drone]),
        np.concatenate([table.camera, fp.camera]),
        np.concatenate([table.cls, fp.cls]),
        np.concatenate([table.box, fp.box]),
        np.concatenate([table.gt, fp.gt]),
    )
    return merged.select(np.argsort(merged.drone, kind="stable"))


_NO_TILT = np.zeros((0, 3, 3))
_NO_DRAWS = np.zeros(0)


@functools.lru_cache(maxsize=16)
def _captor_indices(n: int) -> np.ndarray:
    return np.arange(n, dtype=np.int64)


def confusion_cdf(confusion) -> np.ndarray:
    """Each row of a confusion matrix summed cumulatively, the last column exactly 1."""
    rows = np.asarray(confusion, dtype=float)
    cdf = np.cumsum(rows / rows.sum(axis=1, keepdims=True), axis=1)
    cdf[:, -1] = 1.0
    return np.ascontiguousarray(cdf)


# The most angle 2 asin(r / d) covers beyond the reach (SyntheticDetector.reach).
_SPREAD = 0.1


def _scene_arrays(scene: Scene, kernels):
    c, f64, i64, flag = np.ascontiguousarray, np.float64, np.int64, np.bool_
    return kernels.SceneArrays(
        c(scene.rel_pos, f64), c(scene.size, f64), c(scene.height, f64), c(scene.cls, i64),
        c(scene.mask, flag), c(scene.gt, i64), c(scene.aspect, f64), c(scene.pillars, f64),
        c(scene.pillar_mask, flag), c(scene.pillar_gt, i64),
    )  # fmt: skip


# Outline vertices of a cut object. An ellipse's 32-gon lies within 0.5 % of its radius of the
# ellipse; a pillar's tangent lines need more, where a lens bends them near the border.
BODY_OUTLINE = 32
# Samples of a body's silhouette in a tilted camera, its box refined between them.
TURNED_SAMPLES = 16
LINE_SAMPLES = 28  # per vertical edge of a pillar
ARC_SAMPLES = 4  # inner points per rim arc


def _sample_coefficients(k: int, kernels):
    """The silhouette samples: ``k`` angles round an ellipsoid's tangent circle; for pillars
    both vertical edges at the foot, at eye level (where a fisheye lens bends an edge furthest
    out) and at the top, then the nearest points of foot and top rims (lowest / highest in the
    image), repeated to ``k``; and the cut outlines' vertices."""
    phi = np.arange(k) * (2 * np.pi / k)
    turned = np.arange(TURNED_SAMPLES) * (2 * np.pi / TURNED_SAMPLES)
    dense = np.arange(BODY_OUTLINE) * (2 * np.pi / BODY_OUTLINE)
    rep = np.arange(k) % 8
    across = np.array([1.0, 1.0, 1.0, -1.0, -1.0, -1.0, 0.0, 0.0])[rep]
    height = np.array([0.0, 1.0, 2.0, 0.0, 1.0, 2.0, 0.0, 2.0])[rep]
    towards = np.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0, 1.0])[rep]
    return kernels.Shapes(
        np.cos(phi), np.sin(phi), np.cos(turned), np.sin(turned), across, height, towards,
        np.cos(dense), np.sin(dense),
        np.linspace(0.0, 1.0, LINE_SAMPLES), np.arange(1, ARC_SAMPLES + 1) / (ARC_SAMPLES + 1),
    )  # fmt: skip


def _camera_constants(rig: CameraRig, kernels):
    model: CameraModel = rig.model
    # Widest azimuth off a camera's axis that still lands in its image (the top and bottom
    # corners of a fisheye image reach further round than its edge centres).
    border = np.concatenate([
        np.stack([np.linspace(0, model.width, 65), np.zeros(65)], -1),
        np.stack([np.linspace(0, model.width, 65), np.full(65, model.height)], -1),
        np.stack([np.zeros(49), np.linspace(0, model.height, 49)], -1),
        np.stack([np.full(49, model.width), np.linspace(0, model.height, 49)], -1),
    ])  # fmt: skip
    rays = model.unproject(border, clip=True)
    max_azimuth = float(np.nanmax(np.abs(np.arctan2(rays[:, 0], rays[:, 2]))))
    max_off_axis = float(np.nanmax(np.arccos(np.clip(rays[:, 2], -1.0, 1.0))))
    # Top border as tan(elevation) against azimuth: clips vertical pillar lines to the part in
    # view. Where the image corner has a ray (fisheye: equidistant), the corners reach further
    # round than the side borders at eye level (71.5 deg against 60 deg for the default lens),
    # and a line beyond the side border is still seen near the corners: the table runs out to
    # the corner. Otherwise (pinhole: the same 60 deg; sine: dead corners) it stops at the
    # half field of view.
    half_h = np.arctan2(*model.unproject(np.array([model.width, model.cy]))[[0, 2]])
    top = model.unproject(np.stack([np.linspace(model.cx, model.width, 129),
                                    np.zeros(129)], -1), clip=True)  # fmt: skip
    top_az = np.arctan2(top[:, 0], top[:, 2])
    top_tan = -top[:, 1] / np.hypot(top[:, 0], top[:, 2])
    corner_ray = bool(np.isfinite(model.unproject(np.array([model.width, 0.0]))).all())
    if corner_ray:
        keep = np.cumprod(np.r_[True, np.diff(top_az) > 1e-12]).astype(bool)
    else:
        keep = top_az <= half_h + 1e-9
    limit = float(THETA_LIMIT["pinhole"])
    lens = kernels.Lens(
        kernels.LENS_CODES[model.kind], model.fx, model.fy, model.cx, model.cy,
        float(model.width), float(model.height), limit, float(np.cos(limit) ** 2), max_azimuth,
        corner_ray, max_off_axis,
    )  # fmt: skip
    return lens, kernels.Rig(
        np.ascontiguousarray(np.swapaxes(rig.body_to_cam, -1, -2), dtype=float),
        np.deg2rad(np.asarray(rig.mount_deg, dtype=float)), np.ascontiguousarray(top_az[keep]),
        np.ascontiguousarray(top_tan[keep]),
    )  # fmt: skip
