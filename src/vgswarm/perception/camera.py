"""Camera models with exact ``project`` / ``unproject``, the four-camera rig and the stitched frame.

Camera frame (OpenCV convention): x to the right of the image, y down, z along the optical axis.
Pixels: ``u`` to the right, ``v`` down, origin at the top-left corner of the image, principal
point at the image centre. Every model is radially symmetric in normalised coordinates
``m = ((u - cx) / fx, (v - cy) / fy)``: a ray at angle ``theta`` off the axis lands at radius
``|m| = g(theta)`` in the direction of its (x, y) components, with

- ``pinhole``:     g = tan(theta)   (rectilinear; only theta < 90 deg),
- ``equidistant``: g = theta        (f-theta fisheye; theta < 180 deg),
- ``sine``:        g = sin(theta)   (orthographic fisheye; theta <= 90 deg).

``fx`` and ``fy`` are set so that the image edges sit at half the field of view:
``fx = (W / 2) / g(FOVh / 2)``, ``fy = (H / 2) / g(FOVv / 2)``.

Why the sine model is the one under which the paper's eq. 3 is exact: with ``g = sin`` the
pixel offset is ``u - cx = fx * d_x`` where ``d`` is the unit ray, i.e. ``x = (W / 2) * (X / D) /
sin(FOVh / 2)``, which is eq. 3 solved for ``X``; likewise ``Z`` with ``fy``. Eq. 3's
``Y = sqrt(D^2 - X^2)`` then matches ``D * d_z`` only when ``Z = 0`` (the paper drops ``Z`` there).

Default model: ``equidistant``. A 120 x 90 deg lens on a 640 x 480 sensor has square pixels only
under the f-theta law (``fx = fy = 305.6 px/rad``); pinhole would need ``fx = 184.8`` and
``fy = 240`` and the sine model 369.5 and 339.4. The f-theta law is also the common design of real
wide-angle and fisheye lenses, and it maps the whole image to rays (the sine model leaves the
image corners without any ray, and the pinhole stretches the edges 4x at 60 deg off axis).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal, get_args

import numpy as np

CameraKind = Literal["pinhole", "equidistant", "sine"]
CAMERA_KINDS: tuple[str, ...] = get_args(CameraKind)
DEFAULT_CAMERA_KIND: CameraKind = "equidistant"

CAMERA_NAMES: tuple[str, ...] = ("front", "right", "back", "left")
# Optical axis of each camera, clockwise from the nose (body +y), viewed from above.
CAMERA_MOUNT_DEG: tuple[float, ...] = (0.0, 90.0, 180.0, 270.0)
# Stitched 2x2 frame: camera k sits at tile (row k // 2, column k % 2):
#   +-------+-------+
#   | front | right |
#   +-------+-------+
#   | back  | left  |
#   +-------+-------+
STITCH_COLUMNS = 2


def _g(kind: str, theta: np.ndarray) -> np.ndarray:
    if kind == "pinhole":
        return np.tan(theta)
    if kind == "equidistant":
        return theta
    return np.sin(theta)


def _g_inv(kind: str, rho: np.ndarray) -> np.ndarray:
    if kind == "pinhole":
        return np.arctan(rho)
    if kind == "equidistant":
        return np.where(rho < np.pi, rho, np.nan)
    with np.errstate(invalid="ignore"):
        return np.where(rho <= 1.0, np.arcsin(np.minimum(rho, 1.0)), np.nan)


# Beyond this angle the exact projection is unusable (pinhole explodes, sine folds back); the
# extended projection continues linearly from here so that out-of-view points land far outside
# the image in the right direction, which lets clipping at the border work for any model.
THETA_LIMIT = {"pinhole": np.deg2rad(80.0), "equidistant": np.pi, "sine": np.pi / 2}


def extended_rho(kind: str, theta: np.ndarray) -> np.ndarray:
    """Normalised image radius of rays at ``theta`` off the axis under the extended
    projection (:meth:`CameraModel.project_extended`); increasing in ``theta``."""
    theta = np.asarray(theta, dtype=float)
    if kind == "equidistant":
        return theta
    if kind == "pinhole":
        lim = THETA_LIMIT["pinhole"]
        t_in = np.minimum(theta, lim)
        return np.tan(t_in) + (theta - t_in) / np.cos(lim) ** 2
    return np.sin(np.minimum(theta, np.pi / 2)) + np.maximum(theta - np.pi / 2, 0.0)


def extended_lens_scale(model: CameraModel, radius: float, spread: float) -> float:
    """The most the extended projection stretches an angle, in normalised image units per
    radian (times ``fx`` or ``fy``: pixels), over the rays up to ``spread`` beyond the angle
    that lands at normalised radius ``radius``; inf if those reach straight behind.

    A radial law ``rho = g(theta)`` stretches by ``g'(theta)`` along the radius and by
    ``g(theta) / sin(theta)`` across it; both grow with ``theta`` for the three lenses."""
    grid = np.linspace(0.0, np.pi, 100_001)
    at = int(np.searchsorted(extended_rho(model.kind, grid), radius))
    theta = float(grid[min(at, grid.size - 1)]) + spread
    if at >= grid.size or theta >= np.pi - 1e-6:
        return float("inf")
    t = np.linspace(1e-6, theta, 4097)
    rho = extended_rho(model.kind, t)
    slope = np.gradient(rho, t)
    return float(max(np.max(slope), np.max(rho / np.sin(t)), 1.0)) * 1.001


@dataclass(frozen=True, slots=True)
class CameraModel:
    """One camera's intrinsics: a radially symmetric lens model, image size and field of view."""

    kind: CameraKind = DEFAULT_CAMERA_KIND
    width: int = 640
    height: int = 480
    fov_h_deg: float = 120.0
    fov_v_deg: float = 90.0
    fx: float = field(init=False)
    fy: float = field(init=False)
    cx: float = field(init=False)
    cy: float = field(init=False)

    def __post_init__(self) -> None:
        if self.kind not in CAMERA_KINDS:
            raise ValueError(f"unknown camera model {self.kind!r}; choose one of {CAMERA_KINDS}")
        if self.width <= 0 or self.height <= 0:
            raise ValueError(f"image size must be positive, got {self.width}x{self.height}")
        limit = 180.0 if self.kind in ("pinhole", "sine") else 360.0
        for name, fov in (("fov_h_deg", self.fov_h_deg), ("fov_v_deg", self.fov_v_deg)):
            if not 0.0 < fov < limit:
                raise ValueError(f"{name}={fov} is outside (0, {limit}) for a {self.kind} lens")
        half_h, half_v = np.deg2rad(self.fov_h_deg) / 2, np.deg2rad(self.fov_v_deg) / 2
        object.__setattr__(self, "fx", float(self.width / 2 / _g(self.kind, half_h)))
        object.__setattr__(self, "fy", float(self.height / 2 / _g(self.kind, half_v)))
        object.__setattr__(self, "cx", self.width / 2.0)
        object.__setattr__(self, "cy", self.height / 2.0)

    def project(self, dirs: np.ndarray) -> np.ndarray:
        """Pixels ``(..., 2)`` of camera-frame rays ``(..., 3)``; NaN where no pixel exists."""
        return self._project(dirs, extended=False)

    def project_extended(self, dirs: np.ndarray) -> np.ndarray:
        """Like :meth:`project` but finite everywhere: out-of-view rays land outside the image.

        Used to clip shapes at the image border: a point behind the camera is placed far out in
        the direction of its (x, y) components instead of being dropped.
        """
        return self._project(dirs, extended=True)

    def _project(self, dirs: np.ndarray, extended: bool) -> np.ndarray:
        dirs = np.asarray(dirs, dtype=float)
        x, y, z = dirs[..., 0], dirs[..., 1], dirs[..., 2]
        rxy = np.sqrt(x * x + y * y)
        theta = np.arctan2(rxy, z)
        kind = self.kind
        if kind == "equidistant":
            rho = theta if extended else np.where(theta < np.pi, theta, np.nan)
        elif kind == "pinhole":
            lim = THETA_LIMIT["pinhole"] if extended else np.pi / 2
            rho = np.tan(np.minimum(theta, lim))
            if extended:
                rho += (theta - np.minimum(theta, lim)) / np.cos(lim) ** 2
            else:
                rho = np.where(theta >= lim, np.nan, rho)
        else:
            rho = np.sin(np.minimum(theta, np.pi / 2))
            if extended:
                rho += np.maximum(theta - np.pi / 2, 0.0)
            else:
                rho = np.where(theta > np.pi / 2, np.nan, rho)
        # On the axis x = y = 0, so any finite scale gives the principal point.
        if extended:
            behind = (rxy <= 1e-12 * np.abs(z)) & (z < 0)
            if behind.any():
                # Straight behind the camera the direction is arbitrary; pick +x so that the
                # extended projection still lands outside the image.
                x = np.where(behind, 1.0, x)
                rxy = np.where(behind, 1.0, rxy)
        scale = rho / np.maximum(rxy, 1e-300)
        out = np.empty((*dirs.shape[:-1], 2))
        out[..., 0] = self.cx + self.fx * scale * x
        out[..., 1] = self.cy + self.fy * scale * y
        return out

    def unproject(self, pixels: np.ndarray, clip: bool = False) -> np.ndarray:
        """Unit camera-frame rays ``(..., 3)`` of pixels ``(..., 2)``; NaN where no ray exists.

        With ``clip`` a pixel without a ray (sine-model image corners) gets the nearest valid ray.
        """
        pixels = np.asarray(pixels, dtype=float)
        mx = (pixels[..., 0] - self.cx) / self.fx
        my = (pixels[..., 1] - self.cy) / self.fy
        rho = np.hypot(mx, my)
        if clip:
            top = {"pinhole": np.inf, "equidistant": np.pi * (1 - 1e-9), "sine": 1.0}[self.kind]
            rho_c = np.minimum(rho, top)
        else:
            rho_c = rho
        theta = _g_inv(self.kind, rho_c)
        s = np.where(rho > 1e-12, np.sin(theta) / np.maximum(rho, 1e-300), 1.0)
        out = np.empty((*pixels.shape[:-1], 3))
        out[..., 0] = mx * s
        out[..., 1] = my * s
        out[..., 2] = np.cos(theta)
        return out

    def in_image(self, pixels: np.ndarray) -> np.ndarray:
        """True where pixels lie inside the image rectangle (edges included)."""
        u, v = pixels[..., 0], pixels[..., 1]
        return (u >= 0) & (u <= self.width) & (v >= 0) & (v <= self.height)


def _mount_rotations(mount_deg: tuple[float, ...]) -> np.ndarray:
    m = np.deg2rad(np.asarray(mount_deg, dtype=float))
    s, c = np.sin(m), np.cos(m)
    zero, one = np.zeros_like(m), np.ones_like(m)
    # Rows are the camera axes in body coordinates: image right, image down, optical axis.
    x_c = np.stack([c, -s, zero], axis=-1)
    y_c = np.stack([zero, zero, -one], axis=-1)
    z_c = np.stack([s, c, zero], axis=-1)
    return np.stack([x_c, y_c, z_c], axis=-2)


@dataclass(frozen=True, slots=True)
class CameraRig:
    """Four identical cameras at the body origin: front, right, back, left (optical axes along
    body +y, +x, -y, -x). The rig is ~0.1 m across on the real drone, negligible against ranges,
    so the cameras share the body origin.
    """

    model: CameraModel = field(default_factory=CameraModel)
    mount_deg: tuple[float, ...] = CAMERA_MOUNT_DEG
    body_to_cam: np.ndarray = field(init=False, repr=False)  # (4, 3, 3)
    cam_to_body: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        rot = _mount_rotations(self.mount_deg)
        rot.setflags(write=False)
        inv = np.ascontiguousarray(np.swapaxes(rot, -1, -2))
        inv.setflags(write=False)
        object.__setattr__(self, "body_to_cam", rot)
        object.__setattr__(self, "cam_to_body", inv)

    @property
    def n_cameras(self) -> int:
        return len(self.mount_deg)

    @property
    def stitched_size(self) -> tuple[int, int]:
        """(width, height) of the stitched frame: 1280 x 960 for the default rig."""
        rows = -(-self.n_cameras // STITCH_COLUMNS)
        return self.model.width * STITCH_COLUMNS, self.model.height * rows

    def to_camera(self, vec_body: np.ndarray) -> np.ndarray:
        """Body-frame vectors ``(..., 3)`` in every camera frame: ``(..., n_cameras, 3)``."""
        return np.einsum("cij,...j->...ci", self.body_to_cam, vec_body)

    def to_body(self, vec_cam: np.ndarray, cam: np.ndarray | int) -> np.ndarray:
        """Camera-frame vectors ``(..., 3)`` of cameras ``cam`` (broadcast) in the body frame."""
        rot = self.cam_to_body[np.asarray(cam)]
        return np.einsum("...ij,...j->...i", rot, vec_cam)

    def to_stitched(self, cam: np.ndarray | int, pixels: np.ndarray) -> np.ndarray:
        """Camera pixels ``(..., 2)`` of cameras ``cam`` to stitched-frame pixels."""
        cam = np.asarray(cam)
        out = np.array(pixels, dtype=float, copy=True)
        out[..., 0] += (cam % STITCH_COLUMNS) * self.model.width
        out[..., 1] += (cam // STITCH_COLUMNS) * self.model.height
        return out

    def from_stitched(self, pixels: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Stitched-frame pixels ``(..., 2)`` to ``(camera index, camera pixels)``.

        A pixel on a shared tile edge belongs to the tile on its right / below, except on the
        outer edges of the stitched frame.
        """
        pixels = np.asarray(pixels, dtype=float)
        w, h = self.model.width, self.model.height
        rows = -(-self.n_cameras // STITCH_COLUMNS)
        col = np.clip(np.floor(pixels[..., 0] / w), 0, STITCH_COLUMNS - 1).astype(int)
        row = np.clip(np.floor(pixels[..., 1] / h), 0, rows - 1).astype(int)
        cam = row * STITCH_COLUMNS + col
        local = np.array(pixels, copy=True)
        local[..., 0] -= col * w
        local[..., 1] -= row * h
        return cam, local
