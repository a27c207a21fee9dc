"""Monocular ranging: optical expansion (eq. 1), the power law D = alpha * A^beta (eq. 2), and
X, Y, Z from the camera model (or the paper's eq. 3). The per-tick ranging of every box runs in
:mod:`vgswarm.compiled.ranging`; this module holds the ranging model, its calibration and the
:class:`Ranger` that binds a model to a camera rig.

Box sizes are measured as angles, not raw pixels: a box's width is ``2 sin(a / 2)`` of the angle
``a`` between the rays through the middle of its left and right edges (the chord between the
unit rays), times the on-axis focal length ``fx`` (its height likewise with ``fy``). Near the
optical axis this is the pixel size; off axis it undoes the lens's magnification, which for a
120 deg lens changes raw box areas by 20 % (f-theta) to 8x (pinhole) at the image edge and
would otherwise bias distances by bearing. The sine of the half angle makes the width of a
sphere or a cylinder exactly inversely proportional to distance (``sin(a / 2) = r / D``), at
any range. With that, one power law per class holds at every bearing, and its exponent is
-0.5 on area (-1 on width) for every camera model.

Which size ranges what. Drones use the box **width** by default, not the paper's area: the
outline of a drone (an ellipsoid with a vertical axis) is exactly as wide from any side and any
elevation, while its apparent height grows as soon as it is seen from above or below. Over
1.25-10 m (``evaluate_ranging``), with a 1 m altitude difference area ranging errs by 8.0 % on
average (p95 22 %) and width ranging by 3.3 % (p95 7.9 %); at equal altitudes area is a little
better (2.4 % vs 2.6 %). The area law of eq. 2 is still fitted and can be chosen
(``VisionConfig(drone_measure="area")``). A box cut by the left or right image border uses its
height, one cut at the top or bottom its width; cut on both, it is flagged unreliable (the
Kalman filter then trusts it 25x less). So is a box cut by one border whose cut side spans less
than 0.8 of half the drone (its width against its height and the class's shape): the centre is
out of view, and the box bounds only an end of the drone (as a real detector's box does), so
its other side is short too.

Pillars are usually cut at the top: by default their distance comes from where the pillar
meets the ground (the bottom edge of the box, seen from the drone's own altitude above flat
ground: altimeter), falling back on the width law when the foot is out of view, where the local
map then uses the radius it learnt while the foot was in view; the radius follows from the
box's angular width. ``obstacle_ranging="width"`` uses the width law only. A pillar box cut
by the left or right image border is flagged unreliable: its edge on the border is not a
tangent of the pillar, so width, centre and radius are meaningless; the body-frame azimuths of
both edges and which is cut are reported (``Measurements.edge_azimuth``, ``edge_cut``) for the
local map, which uses the uncut edge.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from vgswarm.compiled.calls import KernelCall
from vgswarm.compiled.ranging import LENS_KINDS, Boxes, Measurements, RangerParams, measure_rows
from vgswarm.errors import first_validation_error
from vgswarm.geometry import tilt_rotation
from vgswarm.perception.camera import (
    CAMERA_KINDS,
    DEFAULT_CAMERA_KIND,
    CameraKind,
    CameraModel,
    CameraRig,
)
from vgswarm.perception.synthetic import (
    CLASS_NAMES,
    CLASS_OBSTACLE,
    CLASS_TARGET,
    BodyShapes,
    DetectionTable,
    DetectorConfig,
    DetectorNoise,
    Scene,
    SyntheticDetector,
)

_MEASURE_ROWS = KernelCall(measure_rows)

Measure = Literal["area", "width", "height"]
MEASURES: tuple[str, ...] = ("area", "width", "height")
DEFAULT_RANGING_FILE = "default_ranging.json"
RANGING_FORMAT = "vgswarm-ranging"
BORDER_TOL_PX = 1.0  # a box edge this close to the image border is taken as cut


class RangingModelError(ValueError):
    """A ranging coefficients file is missing, malformed or made for another camera."""


# -- eq. 1 and eq. 2 -------------------------------------------------------------------------
def optical_expansion_depth(
    size_i: np.ndarray,
    size_j: np.ndarray,
    displacement: np.ndarray,
    measure: Measure = "area",
) -> np.ndarray:
    """Depth at observation ``i`` from box sizes at ``i`` and ``j`` (eq. 1).

    ``displacement`` is ``C_Zj - C_Zi``, the camera's own motion towards the object along the
    optical axis between the two observations (positive when approaching). ``measure`` says
    whether the sizes are areas (the paper's ``sqrt(s_i / s_j)``) or lengths. Exact for an
    object whose image size is inversely proportional to depth (a flat face seen by a pinhole).
    """
    ratio = np.asarray(size_i, dtype=float) / np.asarray(size_j, dtype=float)
    if measure == "area":
        ratio = np.sqrt(ratio)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.asarray(displacement, dtype=float) / (1.0 - ratio)


class PowerLaw(BaseModel):
    """``D = alpha * size ** beta`` (eq. 2)."""

    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)

    alpha: float = Field(gt=0.0)
    beta: float = Field(lt=0.0)
    rms_log_residual: float = Field(0.0, ge=0.0)
    n_samples: int = Field(0, ge=0)

    def __call__(self, size: np.ndarray) -> np.ndarray:
        return self.alpha * np.asarray(size, dtype=float) ** self.beta


def fit_power_law(size: np.ndarray, distance: np.ndarray, trim_sigma: float = 3.0) -> PowerLaw:
    """Least-squares fit of ``log D = log alpha + beta log size``, refitted once without points
    beyond ``trim_sigma`` robust standard deviations (labels from optical expansion have a few
    wild ones when the two boxes hardly differ)."""
    size = np.asarray(size, dtype=float).ravel()
    distance = np.asarray(distance, dtype=float).ravel()
    ok = np.isfinite(size) & np.isfinite(distance) & (size > 0) & (distance > 0)
    if ok.sum() < 3:
        raise ValueError(f"need at least 3 positive, finite samples to fit, got {int(ok.sum())}")
    x, y = np.log(size[ok]), np.log(distance[ok])
    keep = np.ones(x.shape, dtype=bool)
    for _ in range(2):
        xm, ym = x[keep].mean(), y[keep].mean()
        beta = float(np.sum((x[keep] - xm) * (y[keep] - ym)) / np.sum((x[keep] - xm) ** 2))
        log_alpha = float(ym - beta * xm)
        res = y - (log_alpha + beta * x)
        mad = float(np.median(np.abs(res[keep] - np.median(res[keep]))))
        keep = np.abs(res) <= trim_sigma * max(1.4826 * mad, 1e-12)
    rms = float(np.sqrt(np.mean(res[keep] ** 2)))
    if beta >= 0:
        raise ValueError(f"fitted exponent {beta:.3f} is not negative: the data do not shrink")
    return PowerLaw(alpha=float(np.exp(log_alpha)), beta=beta, rms_log_residual=rms,
                    n_samples=int(keep.sum()))  # fmt: skip


class ClassRanging(BaseModel):
    """Power laws of one class, by box measure; ``primary`` is used for uncut boxes."""

    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)

    primary: Measure
    laws: dict[Measure, PowerLaw]

    @model_validator(mode="after")
    def _primary_present(self) -> ClassRanging:
        if self.primary not in self.laws:
            raise ValueError(f"primary measure {self.primary!r} has no power law")
        return self


class RangingModel(BaseModel):
    """Ranging coefficients per class for one camera model; saved as JSON.

    The coefficients belong to the camera they were calibrated with: :meth:`check_camera`
    refuses a different lens, resolution or field of view.
    """

    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)

    format: Literal["vgswarm-ranging"] = RANGING_FORMAT
    version: Literal[1] = 1
    camera_model: CameraKind
    image_size: tuple[int, int]
    fov_deg: tuple[float, float]
    classes: dict[str, ClassRanging]
    provenance: dict[str, str | float | int] = Field(default_factory=dict)

    @model_validator(mode="after")
    def _all_classes(self) -> RangingModel:
        missing = [c for c in CLASS_NAMES if c not in self.classes]
        if missing:
            raise ValueError(f"missing classes {missing}; need all of {list(CLASS_NAMES)}")
        return self

    def check_camera(self, model: CameraModel) -> None:
        """Raise :class:`RangingModelError` unless these coefficients fit camera ``model``."""
        mine = (self.camera_model, tuple(self.image_size), tuple(self.fov_deg))
        theirs = (model.kind, (model.width, model.height), (model.fov_h_deg, model.fov_v_deg))
        if mine[0] != theirs[0] or mine[1] != theirs[1] or not np.allclose(mine[2], theirs[2]):
            raise RangingModelError(
                f"ranging coefficients were calibrated for {mine} but the camera is {theirs}; "
                "fly with the camera it was made for (vgswarm run --camera-model "
                f"{self.camera_model}), or calibrate this camera (vgswarm calibrate)"
            )

    def tables(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``alpha``, ``beta`` as ``(classes, measures)`` arrays (NaN where no law) and the
        primary measure index per class."""
        alpha = np.full((len(CLASS_NAMES), len(MEASURES)), np.nan)
        beta = np.full_like(alpha, np.nan)
        primary = np.zeros(len(CLASS_NAMES), dtype=np.int64)
        for ci, name in enumerate(CLASS_NAMES):
            cr = self.classes[name]
            primary[ci] = MEASURES.index(cr.primary)
            for measure, law in cr.laws.items():
                alpha[ci, MEASURES.index(measure)] = law.alpha
                beta[ci, MEASURES.index(measure)] = law.beta
        return alpha, beta, primary

    def save(self, path: str | Path) -> Path:
        """Write the coefficients as JSON to ``path`` (folders created) and return it."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(self.model_dump(mode="json"), indent=2) + "\n")
        return path

    @classmethod
    def from_dict(cls, data: object, source: str = "<dict>") -> RangingModel:
        try:
            return cls.model_validate(data)
        except ValidationError as exc:
            raise RangingModelError(
                f"{source} is not a valid ranging model: {first_validation_error(exc)}"
            ) from None

    @classmethod
    def load(cls, path: str | Path) -> RangingModel:
        """Read a file written by :meth:`save` (or ``vgswarm calibrate``)."""
        path = Path(path)
        if not path.is_file():
            raise RangingModelError(
                f"ranging coefficients file {path} not found; create it with vgswarm calibrate"
            )
        try:
            data = json.loads(path.read_text())
        except json.JSONDecodeError as exc:
            raise RangingModelError(f"{path} is not valid JSON: {exc}") from exc
        return cls.from_dict(data, source=str(path))

    @classmethod
    def default(cls, camera_kind: str = DEFAULT_CAMERA_KIND) -> RangingModel:
        """The shipped coefficients for ``camera_kind`` (see :func:`generate_default_ranging`)."""
        text = resources.files("vgswarm.perception").joinpath(DEFAULT_RANGING_FILE).read_text()
        models = json.loads(text)["models"]
        if camera_kind not in models:
            raise RangingModelError(
                f"no shipped ranging coefficients for camera model {camera_kind!r}; "
                f"available: {sorted(models)}"
            )
        return cls.from_dict(models[camera_kind], source=f"{DEFAULT_RANGING_FILE}[{camera_kind}]")


# -- box geometry ----------------------------------------------------------------------------
# Box points whose rays are taken: centre, left, right, top, bottom.
_RAY_OFFSETS = np.array([[0, 0], [-0.5, 0], [0.5, 0], [0, -0.5], [0, 0.5]], dtype=float)


def box_rays(
    box: np.ndarray, model: CameraModel, cls: np.ndarray | None = None
) -> dict[str, np.ndarray]:
    """Camera-frame unit rays through a box's centre and edge midpoints, and its equivalent
    width / height: the chord ``2 sin(angle / 2)`` between the edge rays, times the on-axis
    focal length (see the module docstring).

    With ``cls``, pillars (class 2) are measured as vertical cylinders: a fisheye lens bows
    their silhouette edges away from the image centre, so an edge's extreme lies at eye level
    on the side away from the centre and at the end farthest from the horizon on the side
    towards it. Each edge is sampled there, and its ray's azimuth (constant along a vertical
    line for a level camera) gives the tangent planes; ``axis_azimuth`` is halfway between
    them and the width is ``2 fx sin(half the angle between them)``.
    """
    pix = box[:, None, :2] + _RAY_OFFSETS * box[:, None, 2:]
    obs = None if cls is None else cls == CLASS_OBSTACLE
    if obs is not None and obs.any():
        x0, x1 = pix[:, 1, 0], pix[:, 2, 0]
        y0, y1 = pix[:, 3, 1], pix[:, 4, 1]
        eye = np.minimum(np.maximum(model.cy, y0), y1)
        end = np.where(np.abs(y0 - model.cy) > np.abs(y1 - model.cy), y0, y1)
        pix[:, 1, 1] = np.where(obs, np.where(x0 < model.cx, eye, end), pix[:, 1, 1])
        pix[:, 2, 1] = np.where(obs, np.where(x1 > model.cx, eye, end), pix[:, 2, 1])
    rays = model.unproject(pix, clip=True)
    dw = rays[:, 1] - rays[:, 2]
    dh = rays[:, 3] - rays[:, 4]
    chord_w = np.sqrt(np.einsum("mk,mk->m", dw, dw))
    chord_h = np.sqrt(np.einsum("mk,mk->m", dh, dh))
    out = {"centre": rays[:, 0], "bottom": rays[:, 4], "chord_w": chord_w, "chord_h": chord_h,
           "rays": rays}  # fmt: skip
    if obs is not None and obs.any():
        az_l = np.arctan2(rays[:, 1, 0], rays[:, 1, 2])
        az_r = np.arctan2(rays[:, 2, 0], rays[:, 2, 2])
        out["chord_w"] = np.where(obs, 2 * np.sin(np.maximum(az_r - az_l, 0.0) / 2), chord_w)
        out["axis_azimuth"] = 0.5 * (az_l + az_r)
        out["edge_azimuth"] = np.stack([az_l, az_r], axis=-1)
    out["w_eq"] = model.fx * out["chord_w"]
    out["h_eq"] = model.fy * chord_h
    return out


def border_cuts(box: np.ndarray, model: CameraModel) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Whether boxes touch the left/right border, the top border, the bottom border."""
    x0, x1 = box[:, 0] - box[:, 2] / 2, box[:, 0] + box[:, 2] / 2
    y0, y1 = box[:, 1] - box[:, 3] / 2, box[:, 1] + box[:, 3] / 2
    lr = (x0 <= BORDER_TOL_PX) | (x1 >= model.width - BORDER_TOL_PX)
    return lr, y0 <= BORDER_TOL_PX, y1 >= model.height - BORDER_TOL_PX


def paper_position_formula(
    x: np.ndarray,
    y: np.ndarray,
    distance: np.ndarray,
    width: int = 640,
    height: int = 480,
    fov_h_deg: float = 120.0,
    fov_v_deg: float = 90.0,
) -> np.ndarray:
    """The paper's eq. 3: ``X = 2 x D sin(FOVh/2) / W``, ``Y = sqrt(D^2 - X^2)``,
    ``Z = 2 y D sin(FOVv/2) / H``.

    ``x``, ``y`` are the box centre's offsets from the image centre in pixels (x to the right,
    y up). Returns ``(..., 3)`` in the camera's Fig. 3 frame (X right, Y along the optical axis,
    Z up). Exact for the sine camera model when ``Z = 0``; for ``Z != 0`` the paper's ``Y``
    leaves out ``Z`` (``D * d_z`` would be ``sqrt(D^2 - X^2 - Z^2)``).
    """
    d = np.asarray(distance, dtype=float)
    big_x = 2 * np.asarray(x, dtype=float) * d * np.sin(np.deg2rad(fov_h_deg) / 2) / width
    big_z = 2 * np.asarray(y, dtype=float) * d * np.sin(np.deg2rad(fov_v_deg) / 2) / height
    big_y = np.sqrt(np.maximum(d * d - big_x * big_x, 0.0))
    return np.stack(np.broadcast_arrays(big_x, big_y, big_z), axis=-1)


class Ranger:
    """Turns detections into positions with a :class:`RangingModel` and a camera rig.

    ``drone_measure`` overrides the model's primary measure for drones (None: the model's).
    """

    def __init__(
        self,
        rig: CameraRig,
        model: RangingModel,
        position: Literal["camera", "paper"] = "camera",
        obstacle_ranging: Literal["ground", "width"] = "ground",
        drone_measure: Measure | None = None,
        shapes: BodyShapes | None = None,
    ) -> None:
        model.check_camera(rig.model)
        self.rig, self.model = rig, model
        shapes = shapes or BodyShapes()
        self.position, self.obstacle_ranging = position, obstacle_ranging
        alpha, beta, primary = model.tables()
        if drone_measure is not None:
            for name in CLASS_NAMES[:2]:
                if drone_measure not in model.classes[name].laws:
                    raise RangingModelError(
                        f"ranging model has no {drone_measure!r} law for "
                        f"{name}; recalibrate or pick another measure"
                    )
        cam = rig.model
        top = {"pinhole": np.inf, "equidistant": np.pi * (1 - 1e-9), "sine": 1.0}[cam.kind]
        self.params = RangerParams(
            kind=LENS_KINDS[cam.kind], fx=cam.fx, fy=cam.fy, cx=cam.cx, cy=cam.cy,
            width=float(cam.width), height=float(cam.height), top=top,
            sin_half_fov_h=float(np.sin(np.deg2rad(cam.fov_h_deg) / 2)),
            sin_half_fov_v=float(np.sin(np.deg2rad(cam.fov_v_deg) / 2)),
            border_tol=BORDER_TOL_PX, log_alpha=np.log(alpha), beta=np.ascontiguousarray(beta),
            # Width over height of each drone class seen level: tells a cut box whose other
            # side still spans the whole drone from one that shows only its end.
            aspect=np.array([1.0 / shapes.captor_height_ratio,
                             1.0 / shapes.target_height_ratio, 1.0]),
            primary=np.asarray(primary, dtype=np.int64),
            drone_measure=-1 if drone_measure is None else MEASURES.index(drone_measure),
            paper_position=position == "paper", ground_ranging=obstacle_ranging == "ground",
            n_cameras=int(rig.n_cameras), mount=np.deg2rad(np.asarray(rig.mount_deg, dtype=float)),
            cam_to_body=np.ascontiguousarray(rig.cam_to_body, dtype=float),
            body_to_cam=np.ascontiguousarray(rig.body_to_cam, dtype=float),
        )  # fmt: skip

    def measure(
        self,
        det: DetectionTable,
        altitude: np.ndarray | None = None,
        attitude: np.ndarray | None = None,
    ) -> Measurements:
        """Range every detection of a validated table; ``altitude`` (per drone, from its
        altimeter) enables ground ranging of pillars; ``attitude`` (per drone, its AHRS's
        roll and pitch) de-rotates its body-fixed cameras' rays (None: level cameras)."""
        out = Measurements.empty(det.n)
        i64 = np.int64
        boxes = Boxes(np.ascontiguousarray(det.box, dtype=float).reshape(-1, 4),
                      np.ascontiguousarray(det.cls, i64), np.ascontiguousarray(det.camera, i64),
                      np.ascontiguousarray(det.drone, i64))  # fmt: skip
        alt = np.zeros(1) if altitude is None else np.ascontiguousarray(altitude, dtype=float)
        _MEASURE_ROWS(self.params, boxes, alt, altitude is not None, tilt_matrices(attitude), out)
        return out


def tilt_matrices(attitude: np.ndarray | None) -> np.ndarray:
    """Level-from-body rotations ``(n, 3, 3)`` of roll and pitch estimates ``(n, 2)``, as the
    ranging kernels take them (None: an empty array, level cameras)."""
    if attitude is None:
        return _LEVEL
    a = np.asarray(attitude, dtype=float).reshape(-1, 2)
    if not np.isfinite(a).all():
        raise ValueError("attitude estimates must be finite")
    return np.ascontiguousarray(tilt_rotation(a[:, 0], a[:, 1]))


_LEVEL = np.zeros((0, 3, 3))


# -- calibration -----------------------------------------------------------------------------
@dataclass(frozen=True)
class CalibrationFlight:
    """One class's calibration flight: per frame, odometry, true distance and box sizes."""

    cls: int
    along: np.ndarray  # odometry: position along the flight line (m)
    sweep: np.ndarray  # which sweep the frame belongs to
    true_distance: np.ndarray  # for diagnostics only; the labels never use it
    sizes: dict[str, np.ndarray]  # smoothed equivalent area / width / height, NaN if unknown
    label: np.ndarray  # optical-expansion depth, NaN where no label


@dataclass(frozen=True)
class CalibrationResult:
    model: RangingModel
    flights: dict[str, CalibrationFlight] = field(repr=False)

    def label_error_pct(self) -> dict[str, float]:
        """Median |label - truth| / truth of the optical-expansion labels, per class (%)."""
        out = {}
        for name, f in self.flights.items():
            ok = np.isfinite(f.label)
            rel = np.abs(f.label[ok] - f.true_distance[ok]) / f.true_distance[ok]
            out[name] = float(100 * np.median(rel)) if ok.any() else float("nan")
        return out


# Calibration objects: captor and target at their nominal sizes, a reference pillar.
CALIBRATION_SIZES = {"captor": 0.35, "target": 0.9}
CALIBRATION_PILLAR = {"radius": 0.4, "height": 8.0}
CALIBRATION_RANGE_M = {"captor": (0.75, 16.0), "target": (1.0, 16.0), "obstacle": (1.5, 16.0)}


def _flight_scene(
    cls: int, distance: np.ndarray, aspect: np.ndarray, altitude: float, shapes: BodyShapes
) -> Scene:
    n = distance.shape[0]
    if cls == CLASS_OBSTACLE:
        pil = np.zeros((n, 1, 5))
        pil[:, 0, 1] = distance
        pil[:, 0, 2] = CALIBRATION_PILLAR["radius"]
        pil[:, 0, 3] = -altitude
        pil[:, 0, 4] = CALIBRATION_PILLAR["height"] - altitude
        return Scene(
            np.zeros((n, 0, 3)), np.zeros((n, 0)), np.zeros((n, 0)), np.zeros((n, 0), int),
            np.zeros((n, 0), bool), np.zeros((n, 0), int), np.zeros((n, 0)),
            pil, np.ones((n, 1), bool), np.zeros((n, 1), int), np.full(n, altitude),
        )  # fmt: skip
    size = CALIBRATION_SIZES[CLASS_NAMES[cls]]
    ratio = shapes.target_height_ratio if cls == CLASS_TARGET else shapes.captor_height_ratio
    rel = np.zeros((n, 1, 3))
    rel[:, 0, 1] = distance
    return Scene(
        rel, np.full((n, 1), size), np.full((n, 1), size * ratio), np.full((n, 1), cls),
        np.ones((n, 1), bool), np.zeros((n, 1), int), aspect[:, None],
        np.zeros((n, 0, 5)), np.zeros((n, 0), bool), np.zeros((n, 0), int), np.full(n, altitude),
    )  # fmt: skip


def _local_fit(along: np.ndarray, y: np.ndarray, half_window: np.ndarray) -> np.ndarray:
    """Local quadratic regression of the columns of ``y`` ``(n, k)`` (NaN rows = missing) on
    ``along``, evaluated at each sample over the samples within ``half_window`` of it; NaN
    with fewer than 5 neighbours."""
    ok = np.all(np.isfinite(y), axis=1)
    d = along[None, :] - along[:, None]
    w = ((np.abs(d) <= half_window[:, None]) & ok[None, :]).astype(float)
    wd = w * d
    wd2 = wd * d
    s0, s1, s2 = w.sum(1), wd.sum(1), wd2.sum(1)
    s3, s4 = (wd2 * d).sum(1), (wd2 * d * d).sum(1)
    yy = np.where(ok[:, None], y, 0.0)
    rhs = np.stack([w @ yy, wd @ yy, wd2 @ yy], axis=1)  # (n, 3, k)
    mat = np.stack([np.stack([s0, s1, s2], -1), np.stack([s1, s2, s3], -1),
                    np.stack([s2, s3, s4], -1)], -2)  # fmt: skip
    good = (s0 >= 5) & ok & (np.abs(np.linalg.det(mat)) > 1e-12)
    out = np.full(y.shape, np.nan)
    if good.any():
        out[good] = np.linalg.solve(mat[good], rhs[good])[:, 0, :]
    return out


def _expansion_labels(
    along: np.ndarray, s: np.ndarray, measure: Measure, window: tuple[float, float]
) -> np.ndarray:
    """Median eq. 1 depth of each frame against the frames of the same straight flight whose
    linear size ratio is within ``window``."""
    label = np.full(s.shape, np.nan)
    f = np.nonzero(np.isfinite(s))[0]
    if f.size < 3:
        return label
    disp = along[f][None, :] - along[f][:, None]  # C_Zj - C_Zi
    ratio = s[f][:, None] / s[f][None, :]
    lin = np.sqrt(ratio) if measure == "area" else ratio
    ok = (disp > 0) & (lin >= window[0]) & (lin <= window[1])
    z = np.where(ok, optical_expansion_depth(s[f][:, None], s[f][None, :], disp, measure), np.nan)
    enough = ok.sum(axis=1) >= 3
    if enough.any():
        label[f[enough]] = np.nanmedian(z[enough], axis=1)
    return label


def calibration_flight(
    cls: int,
    detector: SyntheticDetector,
    rng: np.random.Generator,
    speed: float = 1.0,
    rate_hz: float = 20.0,
    sweeps: int = 4,
    altitude: float = 2.0,
    ratio_window: tuple[float, float] = (0.35, 0.75),
    smooth_frac: float = 0.1,
    label_measure: Measure | None = None,
) -> CalibrationFlight:
    """Fly straight at a static object of class ``cls`` on the front camera's axis and back.

    Sweeps alternate approach and retreat between the class's range limits; the object turns
    by 180 / ``sweeps`` deg between sweeps so that view-dependent box errors average out.
    Only odometry and boxes make the labels: box sizes along each sweep are smoothed (local
    quadratic fit over +-``smooth_frac`` of a first distance guess; single noisy boxes would
    otherwise enter both sides of eq. 1 and bias the exponent towards 0), then each frame is
    labelled by eq. 1 against every frame of its sweep whose linear size ratio lies in
    ``ratio_window`` (far enough apart for a precise label), taking the median.
    """
    name = CLASS_NAMES[cls]
    near, far = CALIBRATION_RANGE_M[name]
    step = speed / rate_hz
    one = np.arange(far, near - 1e-9, -step)
    along_list, dist_list, sweep_list, aspect_list = [], [], [], []
    for k in range(sweeps):
        d = one if k % 2 == 0 else one[::-1]
        dist_list.append(d)
        along_list.append(far - d)  # odometry towards the object from the start point
        sweep_list.append(np.full(d.shape, k))
        aspect_list.append(np.full(d.shape, np.pi * k / sweeps))
    dist = np.concatenate(dist_list)
    along = np.concatenate(along_list)
    sweep = np.concatenate(sweep_list)
    scene = _flight_scene(cls, dist, np.concatenate(aspect_list), altitude, detector.config.shapes)
    det = detector.detect(scene, rng)
    cam_model = detector.rig.model
    # The calibration object is the detection of its class in the front camera nearest to the
    # image centre (what a person running the calibration would pick; false positives are
    # elsewhere). Boxes cut where the measure is taken are left out.
    cut_lr, cut_t, cut_b = border_cuts(det.box, cam_model)
    cut = cut_lr if cls == CLASS_OBSTACLE else cut_lr | cut_t | cut_b
    idx = np.nonzero((det.camera == 0) & (det.cls == cls) & ~cut)[0]
    off = np.hypot(det.box[idx, 0] - cam_model.cx, det.box[idx, 1] - cam_model.cy)
    idx = idx[np.lexsort((off, det.drone[idx]))]
    first = np.ones(idx.shape, dtype=bool)
    first[1:] = det.drone[idx][1:] != det.drone[idx][:-1]
    idx = idx[first]
    n = dist.shape[0]
    g = box_rays(det.box[idx], cam_model, det.cls[idx])
    raw = {k: np.full(n, np.nan) for k in MEASURES}
    frames = det.drone[idx]
    raw["area"][frames] = g["w_eq"] * g["h_eq"]
    raw["width"][frames] = g["w_eq"]
    raw["height"][frames] = g["h_eq"]
    if label_measure is None or cls == CLASS_OBSTACLE:
        label_measure = "width" if cls == CLASS_OBSTACLE else "area"
    sizes = {k: np.full(n, np.nan) for k in MEASURES}
    label = np.full(n, np.nan)
    for k in range(sweeps):
        f = sweep == k
        # First pass: raw boxes give a rough distance, which sets the smoothing window.
        rough = _expansion_labels(along[f], raw[label_measure][f], label_measure, ratio_window)
        guess = np.nanmedian(rough) if np.isfinite(rough).any() else far
        rough = np.where(np.isfinite(rough), rough, guess)
        half = np.maximum(smooth_frac * rough, 2.5 * step)
        smooth = _local_fit(along[f], np.stack([raw[m][f] for m in MEASURES], -1), half)
        for j, m in enumerate(MEASURES):
            sizes[m][f] = smooth[:, j]
        label[f] = _expansion_labels(along[f], sizes[label_measure][f], label_measure,
                                     ratio_window)  # fmt: skip
    return CalibrationFlight(cls, along, sweep, dist, sizes, label)


def calibrate(
    camera_kind: str = DEFAULT_CAMERA_KIND,
    noise: DetectorNoise | None = None,
    seed: int = 0,
    speed: float = 1.0,
    rate_hz: float = 20.0,
    sweeps: int = 4,
    altitude: float = 2.0,
    drone_measure: Measure = "width",
) -> CalibrationResult:
    """Run a calibration flight per class with the synthetic detector and fit eq. 2.

    Drones get laws on area, width and height; ``drone_measure`` is the primary one (and the
    one the optical-expansion labels use). Pillars get a width law. ``noise`` defaults to the
    default detector noise: calibrate with the detector you will fly with.
    """
    if camera_kind not in CAMERA_KINDS:
        raise ValueError(f"unknown camera model {camera_kind!r}; choose one of {CAMERA_KINDS}")
    noise = DetectorNoise() if noise is None else noise
    rig = CameraRig(CameraModel(camera_kind))
    detector = SyntheticDetector(rig, DetectorConfig(noise=noise))
    rng = np.random.default_rng(seed)
    classes, flights = {}, {}
    for cls, name in enumerate(CLASS_NAMES):
        flight = calibration_flight(cls, detector, rng, speed, rate_hz, sweeps, altitude,
                                    label_measure=drone_measure)  # fmt: skip
        flights[name] = flight
        measures = ("width",) if cls == CLASS_OBSTACLE else MEASURES
        laws = {m: fit_power_law(flight.sizes[m], flight.label) for m in measures}
        classes[name] = ClassRanging(primary="width" if cls == CLASS_OBSTACLE else drone_measure,
                                     laws=laws)  # fmt: skip
    model = RangingModel(
        camera_model=camera_kind,
        image_size=(rig.model.width, rig.model.height),
        fov_deg=(rig.model.fov_h_deg, rig.model.fov_v_deg),
        classes=classes,
        provenance={
            "generator": "vgswarm.perception.ranging.calibrate",
            "noise": "exact" if noise.is_exact else "custom" if noise != DetectorNoise()
            else "default",
            "seed": seed, "speed_mps": speed, "rate_hz": rate_hz, "sweeps": sweeps,
            "altitude_m": altitude, "pillar_radius_m": CALIBRATION_PILLAR["radius"],
        },
    )  # fmt: skip
    return CalibrationResult(model, flights)


def default_ranging_path() -> Path:
    """Where the shipped coefficients live inside the package."""
    return Path(__file__).with_name(DEFAULT_RANGING_FILE)


def generate_default_ranging(path: str | Path | None = None, seed: int = 0) -> dict:
    """Calibrate every camera model with default noise and write the shipped JSON.

    ``path`` defaults to the package's own file; returns the written document.
    """
    doc = {
        "format": "vgswarm-ranging-set",
        "version": 1,
        "models": {
            kind: calibrate(kind, seed=seed).model.model_dump(mode="json") for kind in CAMERA_KINDS
        },
    }
    out = Path(path) if path is not None else default_ranging_path()
    out.write_text(json.dumps(doc, indent=2) + "\n")
    return doc
