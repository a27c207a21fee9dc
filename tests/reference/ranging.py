"""Monocular ranging of detections, as plain NumPy over all boxes at once: the reference the
compiled ranging (:mod:`vgswarm.compiled.ranging`) is checked against.

Rays through a box's centre and edges give its equivalent width and height; the power law
``D = alpha A^beta`` (paper eq. 2) of the class's measure gives its range; the position lies
along the centre ray (or follows eq. 3); a pillar is put at its axis at eye level, ranged from
its foot when that is in view. The depth filter's prediction and update close the module.

Body-fixed cameras: with an attitude estimate, each box's rays are turned into the level
camera of the same heading (:func:`tilted_rays`) before anything is read off them.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from vgswarm.compiled.ranging import Measurements
from vgswarm.geometry import norm, tilt_rotation
from vgswarm.perception.ranging import BORDER_TOL_PX, Ranger, box_rays, paper_position_formula
from vgswarm.perception.synthetic import CLASS_OBSTACLE, DetectionTable

TAN_2DEG = float(np.tan(np.deg2rad(2.0)))
WHOLE_FRACTION = 0.8


def pillar_width_distance(ranger: Ranger, sin_half: np.ndarray) -> np.ndarray:
    """Axis distance of pillars from the sine of half their angular width by the pillar
    width law (what :meth:`measure` does for a pillar whose foot is out of view)."""
    p = ranger.params
    k = p.primary[CLASS_OBSTACLE]
    w_eq = ranger.rig.model.fx * 2.0 * np.asarray(sin_half, dtype=float)
    la, beta = p.log_alpha[CLASS_OBSTACLE, k], p.beta[CLASS_OBSTACLE, k]
    return np.exp(la + beta * np.log(np.maximum(w_eq, 1e-9)))


def tilted_rays(
    ranger: Ranger, det: DetectionTable, attitude: np.ndarray, cut: np.ndarray
) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """:func:`box_rays` of boxes seen by tilted cameras, in the level camera of each drone's
    heading, and those levellers ``(m, 3, 3)``. The image is turned at each box by the angle
    of the level down direction; a drone's box ``w x h`` (not cut by the border) is the box of
    a level ellipse turned by it, a pillar's a slanted band, whose sides are sampled at the
    box's mid-height and its foot at the lowest point of its axis."""
    model = ranger.rig.model
    tilt = tilt_rotation(*np.asarray(attitude, dtype=float)[det.drone].T)
    level = ranger.rig.body_to_cam[det.camera] @ tilt @ ranger.rig.cam_to_body[det.camera]
    g = box_rays(det.box, model, det.cls)
    is_obs = det.cls == CLASS_OBSTACLE
    bx, by, bw, bh = det.box.T
    rays = g["rays"].copy()  # a pillar's sides sampled by the level rule
    w_eq, h_eq = model.fx * g["chord_w"], g["h_eq"].copy()
    for r in range(det.n):
        centre = rays[r, 0]
        u0, v0 = model.project(centre)
        u1, v1 = model.project(centre + 1e-3 * level[r, 1])
        roll = np.arctan2(u1 - u0, v1 - v0) if np.isfinite([u0, u1]).all() else 0.0
        c, sn = abs(np.cos(roll)), abs(np.sin(roll))
        conditioned = c * c - sn * sn >= 0.34
        if is_obs[r]:
            # the level rule's samples stay unless the band can be unpicked
            w = bw[r] * c - bh[r] * sn if cut[r] else (bw[r] * c - bh[r] * sn) / (c * c - sn * sn)
            if conditioned and w > 0:
                half_u = 0.5 * w / c
                v_foot = by[r] + 0.5 * bh[r] - 0.5 * w * sn
                rays[r, 1] = model.unproject(np.array([bx[r] - half_u, by[r]]), clip=True)
                rays[r, 2] = model.unproject(np.array([bx[r] + half_u, by[r]]), clip=True)
                rays[r, 4] = model.unproject(
                    np.array([bx[r] + (v_foot - by[r]) * np.tan(roll), v_foot]), clip=True
                )
        elif not cut[r] and roll != 0.0 and conditioned:
            den = c * c - sn * sn
            a2 = (c * c * w_eq[r] ** 2 - sn * sn * h_eq[r] ** 2) / den
            b2 = (c * c * h_eq[r] ** 2 - sn * sn * w_eq[r] ** 2) / den
            if a2 > 0 and b2 > 0:
                w_eq[r], h_eq[r] = np.sqrt(a2), np.sqrt(b2)
    rays = np.einsum("mij,mkj->mki", level, rays)
    out = {"centre": rays[:, 0], "bottom": rays[:, 4], "w_eq": w_eq, "h_eq": h_eq,
           "chord_w": g["chord_w"]}  # fmt: skip
    if is_obs.any():
        az_l = np.arctan2(rays[:, 1, 0], rays[:, 1, 2])
        az_r = np.arctan2(rays[:, 2, 0], rays[:, 2, 2])
        chord = 2 * np.sin(np.maximum(az_r - az_l, 0.0) / 2)
        out["chord_w"] = np.where(is_obs, chord, g["chord_w"])
        out["w_eq"] = np.where(is_obs, model.fx * chord, w_eq)
        out["axis_azimuth"] = 0.5 * (az_l + az_r)
        out["edge_azimuth"] = np.stack([az_l, az_r], axis=-1)
    return out, level


def measure(
    ranger: Ranger,
    det: DetectionTable,
    altitude: np.ndarray | None = None,
    attitude: np.ndarray | None = None,
) -> Measurements:
    """Range every detection; ``altitude`` (per drone, from its altimeter) enables ground
    ranging of pillars; ``attitude`` (per drone, AHRS roll and pitch) de-rotates the rays of
    its body-fixed cameras."""
    p = ranger.params
    cam_model = ranger.rig.model
    box, cls = det.box, det.cls
    m = det.n
    is_obs = cls == CLASS_OBSTACLE
    any_obs = bool(is_obs.any())
    half_h = box[:, 3] / 2
    y0, y1 = box[:, 1] - half_h, box[:, 1] + half_h
    x0, x1 = box[:, 0] - box[:, 2] / 2, box[:, 0] + box[:, 2] / 2
    cut_lr = (x0 <= BORDER_TOL_PX) | (x1 >= cam_model.width - BORDER_TOL_PX)
    cut_tb = (y0 <= BORDER_TOL_PX) | (y1 >= cam_model.height - BORDER_TOL_PX)
    level = None
    if attitude is None:
        g = box_rays(box, cam_model, cls)
    else:
        g, level = tilted_rays(ranger, det, attitude, np.where(is_obs, cut_tb, cut_lr | cut_tb))
    if p.drone_measure < 0:
        measure = p.primary[cls]
    else:
        measure = np.where(is_obs, p.primary[cls], p.drone_measure)
    drone = ~is_obs
    measure = np.where(drone & cut_lr & ~cut_tb, 2, np.where(drone & cut_tb & ~cut_lr, 1,
                                                             measure))  # fmt: skip
    # A box cut by one border bounds the part in view. Its other side is the whole drone's
    # only while the drone's centre is in view, when the cut side still spans at least half
    # the drone (half the width its height implies, or the height its width implies).
    # Otherwise the box shows an end of the drone, both sides shrink, and the range would
    # come out too long.
    implied_w = 0.5 * p.aspect[cls] * g["h_eq"]
    implied_h = 0.5 * g["w_eq"] / p.aspect[cls]
    whole = np.where(cut_lr, g["w_eq"] >= WHOLE_FRACTION * implied_w,
                     g["h_eq"] >= WHOLE_FRACTION * implied_h)  # fmt: skip
    reliable = np.where(is_obs, ~cut_lr, ~(cut_lr & cut_tb) & (whole | ~(cut_lr | cut_tb)))
    la = p.log_alpha[cls, measure]
    missing = ~np.isfinite(la)
    if missing.any():
        measure = np.where(missing, p.primary[cls], measure)
        la = p.log_alpha[cls, measure]
        reliable &= ~missing
    vals = np.where(measure == 0, g["w_eq"] * g["h_eq"],
                    np.where(measure == 1, g["w_eq"], g["h_eq"]))  # fmt: skip
    dist = np.exp(la + p.beta[cls, measure] * np.log(np.maximum(vals, 1e-9)))

    rot = ranger.rig.cam_to_body[det.camera]
    if ranger.position == "paper":
        local = paper_position_formula(
            box[:, 0] - cam_model.cx, np.where(is_obs, 0.0, cam_model.cy - box[:, 1]), dist,
            cam_model.width, cam_model.height, cam_model.fov_h_deg, cam_model.fov_v_deg,
        )  # fmt: skip
        ray_cam = np.empty_like(local)
        ray_cam[:, 0], ray_cam[:, 1], ray_cam[:, 2] = local[:, 0], -local[:, 2], local[:, 1]
        ray_cam /= np.maximum(norm(ray_cam, axis=-1, keepdims=True), 1e-300)
        if level is not None:
            ray_cam = np.einsum("mij,mj->mi", level, ray_cam)
    else:
        ray_cam = g["centre"]
    bearing = np.einsum("mij,mj->mi", rot, ray_cam)
    radius = np.zeros(m)
    grounded = np.zeros(m, dtype=bool)
    s = np.zeros(m)
    edge_az = np.zeros((m, 2))
    edge_cut = np.zeros((m, 2), dtype=bool)
    if any_obs:
        mount = p.mount[det.camera][:, None]
        edge_az = np.where(is_obs[:, None], g["edge_azimuth"] + mount, 0.0)
        edge_cut[:, 0] = is_obs & (x0 <= BORDER_TOL_PX)
        edge_cut[:, 1] = is_obs & (x1 >= cam_model.width - BORDER_TOL_PX)
        # Edges in the wrong order (a noisy sliver): no width, so no range or radius.
        reliable &= ~is_obs | (edge_az[:, 1] > edge_az[:, 0])
        # The axis point at eye level: along the axis azimuth, level with the camera.
        az = g["axis_azimuth"]
        flat_cam = np.zeros((m, 3))
        flat_cam[:, 0], flat_cam[:, 2] = np.sin(az), np.cos(az)
        flat = np.einsum("mij,mj->mi", rot, flat_cam)
        # sin of the half angle = radius / distance
        s = np.minimum(np.maximum(g["chord_w"] / 2, 1e-3), 0.999)
        d_axis = dist
        if ranger.obstacle_ranging == "ground" and altitude is not None:
            alt = np.asarray(altitude, dtype=float)[det.drone]
            foot = np.einsum("mij,mj->mi", rot, g["bottom"])
            tan_dep = -foot[:, 2] / np.maximum(np.hypot(foot[:, 0], foot[:, 1]), 1e-12)
            # The foot must be in view and clearly below the horizon to range from it; the
            # nearest point of the base, rho = d - r, with r = d sin(half angle).
            ground = (is_obs & (y1 < cam_model.height - BORDER_TOL_PX)
                      & (tan_dep > TAN_2DEG) & (alt > 0.05))  # fmt: skip
            rho = alt / np.maximum(tan_dep, 1e-12)
            d_axis = np.where(ground, rho / (1 - s), d_axis)
            grounded = ground
        radius = np.where(is_obs, s * d_axis, 0.0)
        bearing = np.where(is_obs[:, None], flat, bearing)
        dist = np.where(is_obs, d_axis, dist)
    return Measurements(bearing * dist[:, None], dist, bearing, reliable, radius, grounded, s,
                        edge_az, edge_cut)  # fmt: skip


# -- depth Kalman filter ---------------------------------------------------------------------
@lru_cache(maxsize=16)
def prediction_matrices(dt: float) -> tuple[np.ndarray, np.ndarray]:
    a = np.eye(5)
    a[1, 0] = dt
    a[3, 2], a[4, 2] = 2 * dt, dt * dt
    a[4, 3] = dt
    qv = np.array([0.0, 0.0, dt**4 / 4, dt**3 / 2, dt * dt])
    a.setflags(write=False)
    qv.setflags(write=False)
    return a, qv


def kalman_predict(state: np.ndarray, dt: float, accel_sigma: np.ndarray | float) -> np.ndarray:
    """Constant-velocity prediction of depth filters ``state[..., 0:5] = [d, v, p00, p01,
    p11]`` over ``dt`` with white-acceleration noise ``accel_sigma`` (m/s^2); returns a copy."""
    # The prediction is linear in the packed state: x' = x A + q^2 [0, 0, dt^4/4, dt^3/2, dt^2].
    a, qv = prediction_matrices(float(dt))
    q = np.asarray(accel_sigma, dtype=float) ** 2
    return state @ a + q[..., None] * qv


def kalman_update(state: np.ndarray, z: np.ndarray, r: np.ndarray) -> np.ndarray:
    """Fuse depth measurements ``z`` with variances ``r`` into ``state`` (see
    :func:`kalman_predict`); returns a copy."""
    d, v, p00, p01, p11 = (state[..., k] for k in range(5))
    s = p00 + r
    k0, k1 = p00 / s, p01 / s
    y = z - d
    out = np.empty_like(state)
    out[..., 0] = d + k0 * y
    out[..., 1] = v + k1 * y
    out[..., 2] = (1 - k0) * p00
    out[..., 3] = (1 - k0) * p01
    out[..., 4] = p11 - k1 * p01
    return out


@dataclass(slots=True)
class DepthKalman:
    """Constant-velocity Kalman filter on depth, one per track, vectorised over ``shape``.

    State ``[d, v]``: depth and its rate from the object's own motion (the local map applies
    the drone's own motion geometrically before predicting). ``state[..., :]`` holds
    ``[d, v, p00, p01, p11]``.
    """

    state: np.ndarray

    @classmethod
    def zeros(cls, shape: tuple[int, ...]) -> DepthKalman:
        return cls(np.zeros((*shape, 5)))

    @property
    def d(self) -> np.ndarray:
        return self.state[..., 0]

    @property
    def v(self) -> np.ndarray:
        return self.state[..., 1]

    @property
    def sigma(self) -> np.ndarray:
        """Standard deviation of the depth estimate."""
        return np.sqrt(self.state[..., 2])

    def start(self, mask: np.ndarray, z: np.ndarray, r: np.ndarray, v_sigma: float) -> None:
        """Start filters where ``mask`` from a first measurement ``z`` with variance ``r``."""
        init = np.stack(np.broadcast_arrays(z, 0.0, r, 0.0, v_sigma**2), axis=-1)
        self.state = np.where(np.asarray(mask)[..., None], init, self.state)

    def predict(self, dt: float, accel_sigma: np.ndarray | float) -> None:
        """Advance all filters by ``dt``."""
        self.state = kalman_predict(self.state, dt, accel_sigma)

    def update(self, z: np.ndarray, r: np.ndarray, mask: np.ndarray) -> None:
        """Fuse measurements ``z`` (variance ``r``) where ``mask``."""
        new = kalman_update(self.state, np.where(mask, z, 0.0), np.where(mask, r, 1.0))
        self.state = np.where(np.asarray(mask)[..., None], new, self.state)
