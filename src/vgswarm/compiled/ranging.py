"""Monocular ranging of every detection, one box at a time (paper section II.B).

A box goes through the paper's steps: rays through its centre and edges (:func:`box_rays`),
the size measure it is ranged by (:func:`choose_measure`), the power law ``D = alpha A^beta``
(eq. 2, :func:`power_law`), the position along the centre ray or by the paper's eq. 3
(:func:`paper_ray`), and for pillars the axis point at eye level, ranged from the foot when it
is in view (:func:`pillar_axis`). The ranger's settings travel as one :class:`RangerParams`.

The cameras are fixed to the body: a drone whose attitude estimate (AHRS roll and pitch) is
given has its rays de-rotated into the level frame of its heading (:func:`level_rays`) before
bearings, azimuths and the foot's depression are read off them.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from vgswarm.compiled import inline, jit

# The detector's class ids (vgswarm.perception.synthetic) and the lens models the kernels know
# (vgswarm.perception.camera); tests check that they agree. vgswarm.perception imports this
# package, so it imports nothing from there.
CLASS_CAPTOR, CLASS_TARGET, CLASS_OBSTACLE, N_CLASSES = 0, 1, 2, 3
KIND_PINHOLE, KIND_EQUIDISTANT, KIND_SINE = 0, 1, 2
LENS_KINDS = {"pinhole": KIND_PINHOLE, "equidistant": KIND_EQUIDISTANT, "sine": KIND_SINE}
MEASURE_AREA, MEASURE_WIDTH, MEASURE_HEIGHT = 0, 1, 2
# A pillar's foot must lie this far below the horizon (tan 2 deg) to be ranged from.
FOOT_MIN_TAN = float(np.tan(np.deg2rad(2.0)))
# A cut side spanning this fraction of half the drone: an ellipse seen level whose centre is
# out of view by t of its half-width shows a cut side of (1 - t) and another side of
# sqrt(1 - t^2) of the whole, so 0.8 admits t <= 0.22 (the other side within 2.5 %).
WHOLE_FRACTION = 0.8


class RangerParams(NamedTuple):
    """A ranger's lens, power laws, rig and choices, as the kernels read them."""

    kind: int  # LENS_KINDS of the camera model
    fx: float
    fy: float
    cx: float
    cy: float
    width: float
    height: float
    top: float  # the largest normalised radius the lens maps
    sin_half_fov_h: float
    sin_half_fov_v: float
    border_tol: float  # a box edge this close to the image border is cut
    log_alpha: np.ndarray  # (class, measure): log of eq. 2's alpha (-inf: no law)
    beta: np.ndarray  # (class, measure)
    aspect: np.ndarray  # (class,) width over height of a drone seen level
    primary: np.ndarray  # (class,) measure ranged by
    drone_measure: int  # measure for drones (-1: each class's primary)
    paper_position: bool  # X, Y, Z by eq. 3 instead of the lens's centre ray
    ground_ranging: bool  # pillars from their foot where it is in view
    n_cameras: int
    mount: np.ndarray  # (camera,) yaw of each camera (rad)
    cam_to_body: np.ndarray  # (camera, 3, 3)
    body_to_cam: np.ndarray  # (camera, 3, 3)


class Boxes(NamedTuple):
    """Validated detections: ``box`` ``(m, 4)`` ``[cx, cy, w, h]`` and per row class, camera
    and observing drone."""

    box: np.ndarray
    cls: np.ndarray
    camera: np.ndarray
    drone: np.ndarray


class Measurements(NamedTuple):
    """Per-detection ranging results, body frame.

    Drones: ``pos`` is the body centre and ``dist`` its distance. Obstacles: ``pos`` is the
    pillar axis at the drone's altitude (z = 0) and ``dist`` its horizontal distance.
    """

    pos: np.ndarray  # (m, 3)
    dist: np.ndarray  # (m,)
    bearing: np.ndarray  # (m, 3) unit; horizontal for obstacles
    reliable: np.ndarray  # (m,) bool
    radius: np.ndarray  # (m,) obstacle radius, 0 for drones
    grounded: np.ndarray  # (m,) bool: pillar ranged from its foot (else from its width)
    sin_half: np.ndarray  # (m,) pillar: sin of half its angular width (radius / distance)
    # Pillars: body-frame azimuths (rad, clockwise from the nose) of the box's left and right
    # edges, and whether each edge is the image border (then it bounds only the part in view,
    # not the pillar). Zero / False for drones.
    edge_azimuth: np.ndarray  # (m, 2)
    edge_cut: np.ndarray  # (m, 2) bool

    @classmethod
    def empty(cls, m: int) -> Measurements:
        """Room for ``m`` rows."""
        return cls(np.empty((m, 3)), np.empty(m), np.empty((m, 3)), np.empty(m, dtype=bool),
                   np.empty(m), np.empty(m, dtype=bool), np.empty(m), np.empty((m, 2)),
                   np.empty((m, 2), dtype=bool))  # fmt: skip


@jit
def fmax(a: float, b: float) -> float:
    """``np.maximum`` of two floats (NaN wins)."""
    return a if (a >= b or a != a) else b


@jit
def fmin(a: float, b: float) -> float:
    """``np.minimum`` of two floats (NaN wins)."""
    return a if (a <= b or a != a) else b


@jit
def unproject(rp, u, v, out):
    """:meth:`CameraModel.unproject` with ``clip`` of pixel ``(u, v)`` into ``out`` (3,)."""
    mx = (u - rp.cx) / rp.fx
    my = (v - rp.cy) / rp.fy
    rho = math.hypot(mx, my)
    rho_c = fmin(rho, rp.top)
    if rp.kind == KIND_PINHOLE:
        theta = math.atan(rho_c)
    elif rp.kind == KIND_EQUIDISTANT:
        theta = rho_c if rho_c < np.pi else np.nan
    else:
        theta = math.asin(fmin(rho_c, 1.0)) if rho_c <= 1.0 else np.nan
    s = math.sin(theta) / fmax(rho, 1e-300) if rho > 1e-12 else 1.0
    out[0] = mx * s
    out[1] = my * s
    out[2] = math.cos(theta)


@jit
def project(rp, x, y, z):
    """:meth:`CameraModel.project` of camera-frame ray ``(x, y, z)``: pixel ``(u, v)``."""
    rxy = math.sqrt(x * x + y * y)
    theta = math.atan2(rxy, z)
    if rp.kind == KIND_EQUIDISTANT:
        rho = theta if theta < np.pi else np.nan
    elif rp.kind == KIND_PINHOLE:
        lim = np.pi / 2
        rho = np.nan if theta >= lim else math.tan(fmin(theta, lim))
    else:
        rho = np.nan if theta > np.pi / 2 else math.sin(fmin(theta, np.pi / 2))
    scale = rho / fmax(rxy, 1e-300)
    return rp.cx + rp.fx * scale * x, rp.cy + rp.fy * scale * y


@jit
def rotate(r, x, out):
    """``out = r @ x`` for one 3 x 3 rotation."""
    for i in range(3):
        out[i] = r[i, 0] * x[0] + r[i, 1] * x[1] + r[i, 2] * x[2]


@jit
def leveller(rp, cam, tilt, out):
    """``out`` (3, 3): camera ``cam``'s rays to the same camera levelled, ``body_to_cam @ tilt
    @ cam_to_body`` (``tilt``: the drone's level-from-body rotation)."""
    b2c, c2b = rp.body_to_cam[cam], rp.cam_to_body[cam]
    for i in range(3):
        for j in range(3):
            acc = 0.0
            for a in range(3):
                for b in range(3):
                    acc += b2c[i, a] * tilt[a, b] * c2b[b, j]
            out[i, j] = acc


@jit
def level_rays(m, rays, k0, k1, tmp):
    """Rays ``rays[k0:k1]`` (camera frame) through leveller ``m`` (:func:`leveller`)."""
    for k in range(k0, k1):
        rotate(m, rays[k], tmp)
        rays[k, 0], rays[k, 1], rays[k, 2] = tmp[0], tmp[1], tmp[2]


@jit
def image_roll(rp, level, ray):
    """The angle (rad) by which a tilted camera's image is turned at ``ray`` (camera frame):
    that of the level frame's down direction from the image's +v axis, taken through the lens
    a small step along it (``level``: :func:`leveller`)."""
    eps = 1e-3
    # level down (+y of the level camera) in the tilted camera: row 1 of the leveller
    u0, v0 = project(rp, ray[0], ray[1], ray[2])
    u1, v1 = project(rp, ray[0] + eps * level[1, 0], ray[1] + eps * level[1, 1],
                     ray[2] + eps * level[1, 2])  # fmt: skip
    if not (math.isfinite(u0) and math.isfinite(u1)):
        return 0.0
    return math.atan2(u1 - u0, v1 - v0)


@jit
def slanted_pillar_rays(rp, box, roll, cut_tb, rays):
    """The side and foot rays (``rays[1]``, ``rays[2]``, ``rays[4]``) of a pillar in an image
    turned by ``roll``: the pillar is a band slanted by ``roll`` whose box ``W x H`` has
    ``W = w c + L s`` and ``H = L c + w s`` (``w`` its width across, ``L`` its length; a band
    cut by the top or bottom border: ``W = w / c + H s / c``). Its sides are sampled where the
    box's mid-height crosses them, its foot at the lowest point of its axis; a box too
    ill-conditioned to unpick (beyond 35 deg of roll) keeps its midpoints."""
    bx, by, bw, bh = box[0], box[1], box[2], box[3]
    c, s = abs(math.cos(roll)), abs(math.sin(roll))
    den = c * c - s * s
    if den < 0.34:
        return
    w = bw * c - bh * s if cut_tb else (bw * c - bh * s) / den
    if not w > 0.0:
        return
    half_u = 0.5 * w / c
    unproject(rp, bx - half_u, by, rays[1])
    unproject(rp, bx + half_u, by, rays[2])
    v_foot = by + 0.5 * bh - 0.5 * w * s
    unproject(rp, bx + (v_foot - by) * math.tan(roll), v_foot, rays[4])


@jit
def level_box_size(w, h, roll):
    """The sides ``(w, h)`` of a drone's box as a level camera would see them, from its box
    ``w x h`` in an image turned by ``roll``: a drone seen from near its own height is an
    ellipse whose axes are level and vertical, and the box of that ellipse turned by ``roll``
    has ``w^2 = c^2 A^2 + s^2 B^2``, ``h^2 = s^2 A^2 + c^2 B^2`` (A, B the sides wanted).
    Beyond 35 deg of roll the solution is too ill-conditioned: the box is kept."""
    c2, s2 = math.cos(roll) ** 2, math.sin(roll) ** 2
    den = c2 - s2
    if den < 0.34:
        return w, h
    a2 = (c2 * w * w - s2 * h * h) / den
    b2 = (c2 * h * h - s2 * w * w) / den
    if not (a2 > 0.0 and b2 > 0.0):
        return w, h
    return math.sqrt(a2), math.sqrt(b2)


@jit
def power_law(log_alpha, beta, size):
    """Eq. 2, ``D = alpha A^beta``, of a box size (area, width or height)."""
    return math.exp(log_alpha + beta * math.log(fmax(size, 1e-9)))


@jit
def pillar_width_distance(rp, s):
    """Axis distance of a pillar from the sine ``s`` of half its angular width, by the pillar
    width law (as for a pillar whose foot is out of view)."""
    k = rp.primary[CLASS_OBSTACLE]
    return power_law(rp.log_alpha[CLASS_OBSTACLE, k], rp.beta[CLASS_OBSTACLE, k],
                     rp.fx * 2.0 * s)  # fmt: skip


@jit
def box_rays(rp, box, is_obs, need_centre, need_h, need_bottom, rays):
    """Unit rays (camera frame) through a box's centre, left, right, top and bottom edge
    midpoints into ``rays`` (5, 3), only those asked for (plus the side edges always).

    A fisheye bows a pillar's silhouette away from the image centre, so its side edges are
    sampled where they reach furthest out: at eye level on the side away from the centre, at
    the end farthest from the horizon on the side towards it."""
    bx, by, bw, bh = box[0], box[1], box[2], box[3]
    pu1, pv1 = bx + -0.5 * bw, by + 0.0 * bh
    pu2, pv2 = bx + 0.5 * bw, by + 0.0 * bh
    pv3, pv4 = by + -0.5 * bh, by + 0.5 * bh
    if is_obs:
        eye = fmin(fmax(rp.cy, pv3), pv4)
        end = pv3 if abs(pv3 - rp.cy) > abs(pv4 - rp.cy) else pv4
        pv1 = eye if pu1 < rp.cx else end
        pv2 = eye if pu2 > rp.cx else end
    if need_centre:
        unproject(rp, bx + 0.0 * bw, by + 0.0 * bh, rays[0])
    unproject(rp, pu1, pv1, rays[1])
    unproject(rp, pu2, pv2, rays[2])
    if need_h:
        unproject(rp, bx + 0.0 * bw, pv3, rays[3])
    if need_bottom:
        unproject(rp, bx + 0.0 * bw, pv4, rays[4])


@jit
def choose_measure(rp, c, is_obs, cut_lr, cut_tb):
    """The size a box of class ``c`` is ranged by (area, width or height) and whether its
    class has a law for it: a drone box cut at a side is ranged by its height, one cut at the
    top or bottom by its width; a missing law falls back on the class's primary one."""
    primary = rp.primary[c]
    measure = primary if (rp.drone_measure < 0 or is_obs) else rp.drone_measure
    if not is_obs and cut_lr and not cut_tb:
        measure = MEASURE_HEIGHT
    elif not is_obs and cut_tb and not cut_lr:
        measure = MEASURE_WIDTH
    if not math.isfinite(rp.log_alpha[c, measure]):
        return primary, True
    return measure, False


@jit
def drone_box_whole(rp, c, cut_lr, cut_tb, w_eq, h_eq):
    """Whether a drone box's sizes span the whole drone: a box cut by one border still does
    while its cut side spans most of half the drone (against the class's shape)."""
    if not (cut_lr or cut_tb):
        return True
    aspect = rp.aspect[c]
    if cut_lr:
        whole = w_eq >= WHOLE_FRACTION * (0.5 * aspect * h_eq)
    else:
        whole = h_eq >= WHOLE_FRACTION * (0.5 * w_eq / aspect)
    return (not (cut_lr and cut_tb)) and whole


@jit
def paper_ray(rp, bx, by, d, is_obs, ray_cam):
    """Eq. 3 (``X = 2 x D sin(FOVh/2) / W``, ``Y = sqrt(D^2 - X^2)``, ``Z = 2 y D sin(FOVv/2)
    / H``) as a unit camera-frame ray into ``ray_cam``; pillars at eye level."""
    bxp = 2 * (bx - rp.cx) * d * rp.sin_half_fov_h / rp.width
    yy = 0.0 if is_obs else rp.cy - by
    bzp = 2 * yy * d * rp.sin_half_fov_v / rp.height
    byp = math.sqrt(fmax(d * d - bxp * bxp, 0.0))
    ray_cam[0], ray_cam[1], ray_cam[2] = bxp, -bzp, byp
    nrm = fmax(math.sqrt(bxp * bxp + bzp * bzp + byp * byp), 1e-300)
    for k in range(3):
        ray_cam[k] = ray_cam[k] / nrm


@jit
def pillar_axis(rp, cam, az, s, d, alt, foot_ray, y1, use_ground, bearing, tmp):
    """A pillar's axis at eye level: the horizontal ``bearing`` (body frame) of the box's axis
    azimuth ``az`` and its distance, from the foot (the nearest point of the base, ``rho = d -
    r`` with ``r = d s``) where the foot is in view and clearly below the horizon, else the
    width law's ``d``. Returns ``(distance, grounded)``."""
    tmp[0], tmp[1], tmp[2] = math.sin(az), 0.0, math.cos(az)
    rotate(rp.cam_to_body[cam], tmp, bearing)
    if not use_ground:
        return d, False
    rotate(rp.cam_to_body[cam], foot_ray, tmp)
    tan_dep = -tmp[2] / fmax(math.hypot(tmp[0], tmp[1]), 1e-12)
    ground = (y1 < rp.height - rp.border_tol) and (tan_dep > FOOT_MIN_TAN) and (alt > 0.05)
    if ground:
        return (alt / fmax(tan_dep, 1e-12)) / (1 - s), True
    return d, False


@inline
def measure_box(rp, boxes, r, altitude, has_altitude, tilt, any_obs, out, rays, work):
    """Range row ``r`` of ``boxes`` into row ``r`` of ``out`` (:class:`Measurements`);
    ``tilt`` ``(drones, 3, 3)`` the drones' level-from-body rotations (empty: level cameras);
    ``rays`` (5, 3) and ``work`` (6, 3) are scratch."""
    c, cam = boxes.cls[r], boxes.camera[r]
    is_obs = c == CLASS_OBSTACLE
    bx, by, bw, bh = boxes.box[r, 0], boxes.box[r, 1], boxes.box[r, 2], boxes.box[r, 3]
    x0, x1 = bx - bw / 2, bx + bw / 2
    y0, y1 = by - bh / 2, by + bh / 2
    tol = rp.border_tol
    cut_lr = (x0 <= tol) or (x1 >= rp.width - tol)
    cut_tb = (y0 <= tol) or (y1 >= rp.height - tol)
    measure, missing = choose_measure(rp, c, is_obs, cut_lr, cut_tb)
    # Only the rays something reads: the centre ray gives a drone's bearing, the top and
    # bottom ones its height (for the measure or a cut box's test), the bottom one a
    # pillar's foot.
    tilted = tilt.shape[0] > 0
    # A tilted drone's box is de-rotated (:func:`level_box_size`): it needs both sides.
    need_h = (measure != MEASURE_WIDTH or (not is_obs and (cut_lr or cut_tb))
              or (tilted and not is_obs))  # fmt: skip
    use_ground = rp.ground_ranging and has_altitude
    box_rays(rp, boxes.box[r], is_obs, tilted or not (is_obs or rp.paper_position),
             need_h, need_h or (is_obs and use_ground), rays)  # fmt: skip
    ray_cam, b, tmp, level = work[0], work[1], work[2], work[3:6]
    roll = 0.0
    if tilted:
        leveller(rp, cam, tilt[boxes.drone[r]], level)
        roll = image_roll(rp, level, rays[0])
        if is_obs:
            slanted_pillar_rays(rp, boxes.box[r], roll, cut_tb, rays)
        level_rays(level, rays, 0, 5, tmp)
    dw0, dw1, dw2 = rays[1, 0] - rays[2, 0], rays[1, 1] - rays[2, 1], rays[1, 2] - rays[2, 2]
    chord_w = math.sqrt(dw0 * dw0 + dw1 * dw1 + dw2 * dw2)
    h_eq = np.nan
    if need_h:
        dh0, dh1, dh2 = rays[3, 0] - rays[4, 0], rays[3, 1] - rays[4, 1], rays[3, 2] - rays[4, 2]
        h_eq = rp.fy * math.sqrt(dh0 * dh0 + dh1 * dh1 + dh2 * dh2)
    az_l = az_r = 0.0
    if is_obs:
        # A pillar's width is the angle between its tangent planes (the edges' azimuths).
        az_l = math.atan2(rays[1, 0], rays[1, 2])
        az_r = math.atan2(rays[2, 0], rays[2, 2])
        chord_w = 2 * math.sin(fmax(az_r - az_l, 0.0) / 2)
    w_eq = rp.fx * chord_w
    if roll != 0.0 and not (is_obs or cut_lr or cut_tb):
        w_eq, h_eq = level_box_size(w_eq, h_eq, roll)
    rel = (not cut_lr) if is_obs else drone_box_whole(rp, c, cut_lr, cut_tb, w_eq, h_eq)
    rel = rel and not missing
    if measure == MEASURE_AREA:
        size = w_eq * h_eq
    elif measure == MEASURE_WIDTH:
        size = w_eq
    else:
        size = h_eq
    d = power_law(rp.log_alpha[c, measure], rp.beta[c, measure], size)
    if rp.paper_position:
        paper_ray(rp, bx, by, d, is_obs, ray_cam)
        if tilted:
            level_rays(level, work, 0, 1, tmp)
    else:
        for k in range(3):
            ray_cam[k] = rays[0, k]
    rotate(rp.cam_to_body[cam], ray_cam, b)
    s = fmin(fmax(chord_w / 2, 1e-3), 0.999) if any_obs else 0.0
    rad, ground, az0, az1 = 0.0, False, 0.0, 0.0
    if is_obs:
        az0, az1 = az_l + rp.mount[cam], az_r + rp.mount[cam]
        rel = rel and az1 > az0  # edges in the wrong order (a noisy sliver): no width
        alt = altitude[boxes.drone[r]] if use_ground else 0.0
        d, ground = pillar_axis(rp, cam, 0.5 * (az_l + az_r), s, d, alt, rays[4], y1,
                                use_ground, b, tmp)  # fmt: skip
        rad = s * d
    for k in range(3):
        out.bearing[r, k] = b[k]
        out.pos[r, k] = b[k] * d
    out.dist[r], out.reliable[r], out.radius[r] = d, rel, rad
    out.grounded[r], out.sin_half[r] = ground, s
    out.edge_azimuth[r, 0], out.edge_azimuth[r, 1] = az0, az1
    out.edge_cut[r, 0] = is_obs and x0 <= tol
    out.edge_cut[r, 1] = is_obs and x1 >= rp.width - tol


@jit
def measure_rows(rp, boxes, altitude, has_altitude, tilt, out):
    """Range every row of ``boxes`` into ``out`` (:class:`Measurements`); ``tilt``: each
    drone's level-from-body rotation ``(drones, 3, 3)`` from its attitude estimate (empty:
    level cameras)."""
    m = boxes.box.shape[0]
    any_obs = False
    for r in range(m):
        any_obs |= boxes.cls[r] == CLASS_OBSTACLE
    rays, work = np.empty((5, 3)), np.empty((6, 3))
    for r in range(m):
        measure_box(rp, boxes, r, altitude, has_altitude, tilt, any_obs, out, rays, work)
