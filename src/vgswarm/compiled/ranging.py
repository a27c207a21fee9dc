"""Compiled monocular ranging: :meth:`vgswarm.perception.ranging.Ranger.measure` one detection
at a time, for the compiled local map (:mod:`vgswarm.compiled.localmap`).

The ranger's settings travel as two flat arrays (:func:`ranger_params`): one float array with
the lens, the power laws and the rig's rotations, one int array with the choices. Every
formula keeps the NumPy code's operations in the same order, so results differ only in the
last bits of ``exp``/``log``/``sin``/``atan2`` (NumPy's SIMD versions against the C library's)
and of three-term dot products.

Import this module only after :func:`vgswarm.compiled.check_kernels` accepted ``"compiled"``.
"""

from __future__ import annotations

import math

import numpy as np

from vgswarm.compiled import jit
from vgswarm.perception import ranging as _ranging
from vgswarm.perception.camera import CAMERA_KINDS
from vgswarm.perception.ranging import Measurements, Ranger
from vgswarm.perception.synthetic import CLASS_OBSTACLE, DetectionTable

# Float parameters (``rp``): lens, image, constants, then per-class tables and per-camera
# rotations at the offsets held in the int parameters.
RP_FX, RP_FY, RP_CX, RP_CY, RP_W, RP_H, RP_TOP = 0, 1, 2, 3, 4, 5, 6
RP_SIN_H, RP_SIN_V, RP_TAN_2DEG, RP_BORDER, RP_WHOLE = 7, 8, 9, 10, 11
RP_LOG_ALPHA, RP_BETA, RP_ASPECT = 12, 21, 30  # (3, 3), (3, 3), (3,)
RP_MOUNT = 33  # (n_cameras,), then cam_to_body and body_to_cam (n_cameras, 3, 3)
# Int parameters (``ri``).
RI_KIND, RI_NCAM, RI_PRIMARY, RI_DRONE_MEASURE, RI_PAPER, RI_GROUND = 0, 1, 2, 5, 6, 7
RI_C2B, RI_B2C = 8, 9
RI_SIZE = 10
KIND_PINHOLE, KIND_EQUIDISTANT, KIND_SINE = (CAMERA_KINDS.index(k) for k in
                                             ("pinhole", "equidistant", "sine"))  # fmt: skip


def ranger_params(ranger: Ranger) -> tuple[np.ndarray, np.ndarray]:
    """``ranger``'s lens, power laws, rig and choices as the flat ``(rp, ri)`` the kernels read."""
    rig = ranger.rig
    model = rig.model
    nc = rig.n_cameras
    top = {"pinhole": np.inf, "equidistant": np.pi * (1 - 1e-9), "sine": 1.0}[model.kind]
    head = [
        model.fx, model.fy, model.cx, model.cy, float(model.width), float(model.height), top,
        float(np.sin(np.deg2rad(model.fov_h_deg) / 2)),
        float(np.sin(np.deg2rad(model.fov_v_deg) / 2)),
        _ranging._TAN_2DEG, _ranging.BORDER_TOL_PX, _ranging._WHOLE_FRACTION,
    ]  # fmt: skip
    rp = np.concatenate([
        np.asarray(head, dtype=float), ranger._log_alpha.ravel(), ranger._beta.ravel(),
        ranger._aspect.ravel(), ranger._mount.ravel(), rig.cam_to_body.ravel(),
        rig.body_to_cam.ravel(),
    ])  # fmt: skip
    ri = np.zeros(RI_SIZE, dtype=np.int64)
    ri[RI_KIND] = CAMERA_KINDS.index(model.kind)
    ri[RI_NCAM] = nc
    ri[RI_PRIMARY : RI_PRIMARY + 3] = ranger._primary
    ri[RI_DRONE_MEASURE] = -1 if ranger._drone_measure is None else ranger._drone_measure
    ri[RI_PAPER] = ranger.position == "paper"
    ri[RI_GROUND] = ranger.obstacle_ranging == "ground"
    ri[RI_C2B] = RP_MOUNT + nc
    ri[RI_B2C] = RP_MOUNT + nc + 9 * nc
    return rp, ri


@jit
def fmax(a: float, b: float) -> float:
    """``np.maximum`` of two floats (NaN wins)."""
    return a if (a >= b or a != a) else b


@jit
def fmin(a: float, b: float) -> float:
    """``np.minimum`` of two floats (NaN wins)."""
    return a if (a <= b or a != a) else b


@jit
def unproject(rp, kind, u, v, out):
    """:meth:`CameraModel.unproject` with ``clip`` of pixel ``(u, v)`` into ``out`` (3,)."""
    mx = (u - rp[RP_CX]) / rp[RP_FX]
    my = (v - rp[RP_CY]) / rp[RP_FY]
    rho = math.hypot(mx, my)
    rho_c = fmin(rho, rp[RP_TOP])
    if kind == KIND_PINHOLE:
        theta = math.atan(rho_c)
    elif kind == KIND_EQUIDISTANT:
        theta = rho_c if rho_c < np.pi else np.nan
    else:
        theta = math.asin(fmin(rho_c, 1.0)) if rho_c <= 1.0 else np.nan
    s = math.sin(theta) / fmax(rho, 1e-300) if rho > 1e-12 else 1.0
    out[0] = mx * s
    out[1] = my * s
    out[2] = math.cos(theta)


@jit
def project(rp, kind, x, y, z):
    """:meth:`CameraModel.project` of camera-frame ray ``(x, y, z)``: pixel ``(u, v)``."""
    rxy = math.sqrt(x * x + y * y)
    theta = math.atan2(rxy, z)
    if kind == KIND_EQUIDISTANT:
        rho = theta if theta < np.pi else np.nan
    elif kind == KIND_PINHOLE:
        lim = np.pi / 2
        rho = np.nan if theta >= lim else math.tan(fmin(theta, lim))
    else:
        rho = np.nan if theta > np.pi / 2 else math.sin(fmin(theta, np.pi / 2))
    scale = rho / fmax(rxy, 1e-300)
    return rp[RP_CX] + rp[RP_FX] * scale * x, rp[RP_CY] + rp[RP_FY] * scale * y


@jit
def pillar_width_distance(rp, ri, s):
    """:meth:`Ranger.pillar_width_distance` of one ``sin_half``."""
    k = ri[RI_PRIMARY + CLASS_OBSTACLE]
    w_eq = rp[RP_FX] * 2.0 * s
    la = rp[RP_LOG_ALPHA + 3 * CLASS_OBSTACLE + k]
    beta = rp[RP_BETA + 3 * CLASS_OBSTACLE + k]
    return math.exp(la + beta * math.log(fmax(w_eq, 1e-9)))


@jit
def _rotate(rp, at, cam, x, out):
    """``out = R[cam] @ x`` for the rotations stored at ``rp[at:]``."""
    base = at + 9 * cam
    for i in range(3):
        out[i] = rp[base + 3 * i] * x[0] + rp[base + 3 * i + 1] * x[1] + rp[base + 3 * i + 2] * x[2]


@jit
def measure_rows(
    box, cls, cam, drone, altitude, has_altitude, rp, ri,
    pos, dist, bearing, reliable, radius, grounded, sin_half, edge_az, edge_cut,
):  # fmt: skip
    """:meth:`Ranger.measure` of every row of a validated table into the output arrays."""
    m = box.shape[0]
    kind = ri[RI_KIND]
    w_img, h_img, cx, cy, tol = rp[RP_W], rp[RP_H], rp[RP_CX], rp[RP_CY], rp[RP_BORDER]
    any_obs = False
    for r in range(m):
        if cls[r] == CLASS_OBSTACLE:
            any_obs = True
    rays = np.empty((5, 3))
    tmp = np.empty(3)
    ray_cam = np.empty(3)
    b = np.empty(3)
    for r in range(m):
        c = cls[r]
        is_obs = c == CLASS_OBSTACLE
        bx, by, bw, bh = box[r, 0], box[r, 1], box[r, 2], box[r, 3]
        half_h = bh / 2
        y0, y1 = by - half_h, by + half_h
        x0, x1 = bx - bw / 2, bx + bw / 2
        # box_rays: centre, left, right, top, bottom
        pu0, pv0 = bx + 0.0 * bw, by + 0.0 * bh
        pu1, pv1 = bx + -0.5 * bw, by + 0.0 * bh
        pu2, pv2 = bx + 0.5 * bw, by + 0.0 * bh
        pu3, pv3 = bx + 0.0 * bw, by + -0.5 * bh
        pu4, pv4 = bx + 0.0 * bw, by + 0.5 * bh
        if is_obs:
            eye = fmin(fmax(cy, pv3), pv4)
            end = pv3 if abs(pv3 - cy) > abs(pv4 - cy) else pv4
            pv1 = eye if pu1 < cx else end
            pv2 = eye if pu2 > cx else end
        cut_lr = (x0 <= tol) or (x1 >= w_img - tol)
        cut_tb = (y0 <= tol) or (y1 >= h_img - tol)
        primary = ri[RI_PRIMARY + c]
        measure = primary if (ri[RI_DRONE_MEASURE] < 0 or is_obs) else ri[RI_DRONE_MEASURE]
        if not is_obs and cut_lr and not cut_tb:
            measure = 2
        elif not is_obs and cut_tb and not cut_lr:
            measure = 1
        la = rp[RP_LOG_ALPHA + 3 * c + measure]
        missing = not math.isfinite(la)
        if missing:
            measure = primary
            la = rp[RP_LOG_ALPHA + 3 * c + measure]
        # Only the rays something reads: the centre ray gives a drone's bearing, the top and
        # bottom ones its height (for the measure or a cut box's test), the bottom one a
        # pillar's foot.
        need_h = measure != 1 or (not is_obs and (cut_lr or cut_tb))
        ground_mode = ri[RI_GROUND] != 0 and has_altitude
        if not is_obs and not ri[RI_PAPER]:
            unproject(rp, kind, pu0, pv0, rays[0])
        unproject(rp, kind, pu1, pv1, rays[1])
        unproject(rp, kind, pu2, pv2, rays[2])
        if need_h:
            unproject(rp, kind, pu3, pv3, rays[3])
        if need_h or (is_obs and ground_mode):
            unproject(rp, kind, pu4, pv4, rays[4])
        dw0, dw1, dw2 = rays[1, 0] - rays[2, 0], rays[1, 1] - rays[2, 1], rays[1, 2] - rays[2, 2]
        chord_w = math.sqrt(dw0 * dw0 + dw1 * dw1 + dw2 * dw2)
        h_eq = np.nan
        if need_h:
            dh0, dh1 = rays[3, 0] - rays[4, 0], rays[3, 1] - rays[4, 1]
            dh2 = rays[3, 2] - rays[4, 2]
            h_eq = rp[RP_FY] * math.sqrt(dh0 * dh0 + dh1 * dh1 + dh2 * dh2)
        az_l = az_r = 0.0
        if is_obs:
            az_l = math.atan2(rays[1, 0], rays[1, 2])
            az_r = math.atan2(rays[2, 0], rays[2, 2])
            chord_w = 2 * math.sin(fmax(az_r - az_l, 0.0) / 2)
        w_eq = rp[RP_FX] * chord_w
        if is_obs:
            rel = not cut_lr
        elif cut_lr or cut_tb:
            aspect = rp[RP_ASPECT + c]
            if cut_lr:
                whole = w_eq >= rp[RP_WHOLE] * (0.5 * aspect * h_eq)
            else:
                whole = h_eq >= rp[RP_WHOLE] * (0.5 * w_eq / aspect)
            rel = (not (cut_lr and cut_tb)) and whole
        else:
            rel = True
        if missing:
            rel = False
        if measure == 0:
            val = w_eq * h_eq
        elif measure == 1:
            val = w_eq
        else:
            val = h_eq
        d = math.exp(la + rp[RP_BETA + 3 * c + measure] * math.log(fmax(val, 1e-9)))
        if ri[RI_PAPER]:
            bxp = 2 * (bx - cx) * d * rp[RP_SIN_H] / w_img
            yy = 0.0 if is_obs else cy - by
            bzp = 2 * yy * d * rp[RP_SIN_V] / h_img
            byp = math.sqrt(fmax(d * d - bxp * bxp, 0.0))
            ray_cam[0], ray_cam[1], ray_cam[2] = bxp, -bzp, byp
            nrm = fmax(math.sqrt(bxp * bxp + bzp * bzp + byp * byp), 1e-300)
            for k in range(3):
                ray_cam[k] = ray_cam[k] / nrm
        else:
            for k in range(3):
                ray_cam[k] = rays[0, k]
        _rotate(rp, ri[RI_C2B], cam[r], ray_cam, b)
        rad = 0.0
        ground = False
        s = 0.0
        az0 = az1 = 0.0
        cut0 = cut1 = False
        if any_obs:
            s = fmin(fmax(chord_w / 2, 1e-3), 0.999)
        if is_obs:
            mount = rp[RP_MOUNT + cam[r]]
            az0, az1 = az_l + mount, az_r + mount
            cut0, cut1 = x0 <= tol, x1 >= w_img - tol
            rel = rel and az1 > az0
            az = 0.5 * (az_l + az_r)
            tmp[0], tmp[1], tmp[2] = math.sin(az), 0.0, math.cos(az)
            _rotate(rp, ri[RI_C2B], cam[r], tmp, b)
            d_axis = d
            if ground_mode:
                alt = altitude[drone[r]]
                _rotate(rp, ri[RI_C2B], cam[r], rays[4], tmp)
                tan_dep = -tmp[2] / fmax(math.hypot(tmp[0], tmp[1]), 1e-12)
                ground = (y1 < h_img - tol) and (tan_dep > rp[RP_TAN_2DEG]) and (alt > 0.05)
                if ground:
                    rho = alt / fmax(tan_dep, 1e-12)
                    d_axis = rho / (1 - s)
            rad = s * d_axis
            d = d_axis
        for k in range(3):
            bearing[r, k] = b[k]
            pos[r, k] = b[k] * d
        dist[r] = d
        reliable[r] = rel
        radius[r] = rad
        grounded[r] = ground
        sin_half[r] = s
        edge_az[r, 0], edge_az[r, 1] = az0, az1
        edge_cut[r, 0], edge_cut[r, 1] = cut0, cut1


def measure(
    rp: np.ndarray, ri: np.ndarray, det: DetectionTable, altitude: np.ndarray | None = None
) -> Measurements:
    """:meth:`Ranger.measure` of a validated table with the compiled kernel (for tests and
    callers outside the local map)."""
    m = det.n
    pos, bearing, edge_az = np.empty((m, 3)), np.empty((m, 3)), np.empty((m, 2))
    dist, radius, sin_half = np.empty(m), np.empty(m), np.empty(m)
    reliable, grounded = np.empty(m, dtype=bool), np.empty(m, dtype=bool)
    edge_cut = np.empty((m, 2), dtype=bool)
    alt = np.zeros(1) if altitude is None else np.ascontiguousarray(altitude, dtype=float)
    measure_rows(
        np.ascontiguousarray(det.box, dtype=float), det.cls.astype(np.int64),
        det.camera.astype(np.int64), det.drone.astype(np.int64), alt, altitude is not None,
        rp, ri, pos, dist, bearing, reliable, radius, grounded, sin_half, edge_az, edge_cut,
    )  # fmt: skip
    return Measurements(pos, dist, bearing, reliable, radius, grounded, sin_half, edge_az,
                        edge_cut)  # fmt: skip
