"""Kernels of the synthetic detector (:mod:`vgswarm.perception.synthetic`), one per step.

The steps, in the order a tick runs them (paper IV-A, the detector's boxes):

1. :func:`scene_rows` - what each observer faces, in its body frame, less the bodies that can
   neither be detected nor hide one that can (:func:`reach_test`).
2. :func:`list_candidates` - the (observer, camera, object) triples an object may appear in.
3. :func:`body_silhouette_box`, :func:`pillar_silhouette_box` - the silhouette samples pushed
   through the lens (:func:`lens_projection`): the box of the projected samples.
4. :func:`trim_to_view` - a box the image border cuts, trimmed to the part of the object in view
   (a dense outline clipped to the image, :func:`visible_outline_box`).
5. :func:`occlusion_free` - the occlusion rule, then :func:`keep_boxes` the minimum size.

The cameras are fixed to the body. An observer whose body is tilted (the scene's ``tilt``,
level-from-body rotations) sees through :func:`tilted_cameras`, and every box it sees is the
box of the object's dense outline clipped to the image (step 4's outline, for every box): the
few silhouette samples of step 3 sit on a box's extremes only in a level view.
6. :func:`apply_noise` - jitter, view bias and misses on the kept boxes (the random numbers come
   from NumPy, in the order the detector draws them).

Parameters travel as named tuples: :class:`Lens` and :class:`Rig`, :class:`Shapes` (the sample
coefficients of the silhouettes and outlines), :class:`SceneArrays` (one scene) and
:class:`Limits`. Boxes are edges ``[u0, v0, u1, v1]`` in camera pixels. Named tuples that hold
arrays go to the kernels called once per block only: handed to a function called per sample or
per box, each costs a reference count per array and call (the per-sample steps take the
scalars of :class:`Lens` and plain arrays).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from vgswarm.compiled import jit
from vgswarm.compiled.summation import pairwise_sum

CLASS_TARGET = 1  # as perception.synthetic, which imports this module
CLASS_OBSTACLE = 2
# Lens codes (camera.CameraModel.kind).
LENS_CODES: dict[str, int] = {"equidistant": 0, "pinhole": 1, "sine": 2}
# Pillar-sample flags: slid to the top border, slid to the bottom border, beyond the top
# border table's azimuth on a lens whose corners see.
SLID_UP, SLID_DOWN, BEYOND_TABLE = 1, 2, 4


class Lens(NamedTuple):
    """The camera model (scalars only: the kernels pass it to every projection)."""

    kind: int
    fx: float
    fy: float
    cx: float
    cy: float
    width: float
    height: float
    pinhole_limit: float  # where the pinhole's extended projection turns linear
    pinhole_cos2: float
    max_azimuth: float  # widest azimuth off a camera's axis that lands in its image
    corner_ray: bool  # whether the image corners see a ray
    max_off_axis: float  # widest angle off a camera's axis that lands in its image


class Rig(NamedTuple):
    """``rot[c]`` takes body-frame points to camera ``c``'s frame as ``p @ rot[c]``; ``mount``:
    the cameras' azimuths; ``top_az``, ``top_tan``: the top border as tan(elevation) against
    azimuth."""

    rot: np.ndarray  # (C, 3, 3)
    mount: np.ndarray  # (C,)
    top_az: np.ndarray
    top_tan: np.ndarray


class Shapes(NamedTuple):
    """Sample coefficients. Ellipsoid silhouette: ``o + cos e1 + sin e2``; pillar samples on
    (across, height code 0 foot / 1 eye level / 2 top, towards the camera); cut outlines: a
    body's ``outline_cos/sin`` polygon, a pillar's tangent lines at ``line_s`` and rim arcs at
    ``arc_in``; a body in a tilted camera: ``turned_cos/sin`` (:func:`refined_extent`)."""

    ellipse_cos: np.ndarray
    ellipse_sin: np.ndarray
    turned_cos: np.ndarray
    turned_sin: np.ndarray
    pillar_across: np.ndarray
    pillar_height: np.ndarray
    pillar_towards: np.ndarray
    outline_cos: np.ndarray
    outline_sin: np.ndarray
    line_s: np.ndarray
    arc_in: np.ndarray


class SceneArrays(NamedTuple):
    """The arrays of a :class:`~vgswarm.perception.synthetic.Scene`, contiguous, one dtype
    each."""

    rel_pos: np.ndarray
    size: np.ndarray
    height: np.ndarray
    cls: np.ndarray
    mask: np.ndarray
    gt: np.ndarray
    aspect: np.ndarray
    pillars: np.ndarray
    pillar_mask: np.ndarray
    pillar_gt: np.ndarray


class World(NamedTuple):
    """The bodies and pillars of a :class:`~vgswarm.sim.world.WorldView`, contiguous, one
    dtype each."""

    position: np.ndarray  # (b, 3)
    yaw: np.ndarray  # (b,)
    kind: np.ndarray  # (b,)
    size: np.ndarray  # (b,)
    visible: np.ndarray  # (b,)
    obstacles: np.ndarray  # (k, 4)


class Limits(NamedTuple):
    """``reach``: a body farther than ``reach`` times its bounding radius yields no box of
    ``min_box_px`` (:meth:`SyntheticDetector.reach`)."""

    min_box_px: float
    occlusion_fraction: float
    reach: float


class Grid(NamedTuple):
    """Bodies sorted by the square cell of side ``cell`` they lie in: cell ``(gx, gy)``'s
    bodies are ``order[start[gx * ny + gy]:start[gx * ny + gy + 1]]``."""

    x0: float
    y0: float
    nx: int
    ny: int
    cell: float
    start: np.ndarray
    order: np.ndarray


class Noise(NamedTuple):
    edge_sigma_px: float
    edge_sigma_frac: float
    aspect_bias_frac: float
    miss_floor: float
    miss_half_px: float
    miss_width_px: float


class CnnNoise(NamedTuple):
    """The measured model's constants (:class:`~vgswarm.perception.synthetic.DetectorNoise`
    with ``model="cnn"``); ``on`` False: the hand-set model, and nothing else is read."""

    on: bool
    recall_max: np.ndarray  # (3,) per class
    recall_half_px: np.ndarray  # (3,)
    recall_width_px: np.ndarray  # (3,)
    miss_persistence: float
    edge_persistence: float
    edge_bias_px: float
    edge_bias_frac: float
    confusion_cdf: np.ndarray  # (3, 3) cumulative along each row
    crowd_margin_px: float
    crowd_half_px: float  # how much further right the recall curve of a crowded box sits


class Tracks(NamedTuple):
    """Per (observer row, object key) state of the measured model across detector outputs:
    the key of a body is ``2 gt``, of a pillar ``2 gt + 1``. ``last`` is the output (``call``)
    that last saw the object; ``missed`` and ``z`` (the edges' normalised AR(1) errors) are
    what it drew then."""

    call: int
    last: np.ndarray  # (N, M) int64
    missed: np.ndarray  # (N, M) bool
    z: np.ndarray  # (N, M, 4)


# -- 1. the scene --------------------------------------------------------------------------
@jit
def bounding_radius(size, height):
    """Radius of the sphere round a body's ellipsoid (semi-axes as its silhouette takes them)."""
    return max(max(size * 0.5, 1e-6), max(height * 0.5, 1e-6))


@jit
def reach_test(dist, radius, reach, farthest):
    """Whether a body at ``dist`` matters: it may yield a box (within ``reach`` radii), or it
    is nearer than ``farthest``, the farthest object that may (and may then hide it)."""
    return dist <= radius * reach or dist < farthest


@jit
def stable_order(keys, n, order, scratch):
    """``order[:n]`` such that ``keys[order[:n]]`` ascends, ties in index order (a bottom-up
    merge sort; ``scratch`` holds ``n``). Written out: Numba's own sorts take seconds to
    compile."""
    for k in range(n):
        order[k] = k
    src, dst, width, in_scratch = order, scratch, 1, False
    while width < n:
        for lo in range(0, n, 2 * width):
            mid, hi = min(lo + width, n), min(lo + 2 * width, n)
            i, j = lo, mid
            for k in range(lo, hi):
                if i < mid and (j >= hi or keys[src[i]] <= keys[src[j]]):
                    dst[k] = src[i]
                    i += 1
                else:
                    dst[k] = src[j]
                    j += 1
        src, dst, width, in_scratch = dst, src, 2 * width, not in_scratch
    if in_scratch:
        order[:n] = scratch[:n]


@jit
def _to_body(wx, wy, cy, sy):
    """World to body frame: x right = (sin, -cos), y nose = (cos, sin)."""
    return wx * sy - wy * cy, wx * cy + wy * sy


@jit
def _farthest_pillar(pos, o, cy, sy, obstacles):
    """Depth of the farthest pillar from observer ``o`` (``-inf`` without pillars)."""
    far = -np.inf
    for k in range(obstacles.shape[0]):
        px, py = _to_body(obstacles[k, 0] - pos[o, 0], obstacles[k, 1] - pos[o, 1], cy, sy)
        far = max(far, math.hypot(px, py) - obstacles[k, 2])
    return far


@jit
def _body_cells(pos, cell):
    """The :class:`Grid` of cell side ``cell`` of bodies ``pos``."""
    b = pos.shape[0]
    x0, y0, x1, y1 = np.inf, np.inf, -np.inf, -np.inf
    for j in range(b):
        x0, x1 = min(x0, pos[j, 0]), max(x1, pos[j, 0])
        y0, y1 = min(y0, pos[j, 1]), max(y1, pos[j, 1])
    nx = int((x1 - x0) / cell) + 1
    ny = int((y1 - y0) / cell) + 1
    key = np.empty(b, dtype=np.int64)
    start = np.zeros(nx * ny + 1, dtype=np.int64)
    for j in range(b):
        key[j] = int((pos[j, 0] - x0) / cell) * ny + int((pos[j, 1] - y0) / cell)
        start[key[j] + 1] += 1
    for k in range(nx * ny):
        start[k + 1] += start[k]
    order = np.empty(b, dtype=np.int64)
    fill = start[:-1].copy()
    for j in range(b):  # ascending body index within a cell
        order[fill[key[j]]] = j
        fill[key[j]] += 1
    return Grid(x0, y0, nx, ny, cell, start, order)


@jit
def _near_bodies(pos, o, radius, grid, out):
    """Bodies within ``radius`` (and some beyond) of body ``o`` horizontally, into ``out``;
    returns their count."""
    x0, y0, nx, ny, cell, start, order = grid
    r = radius * (1 + 1e-9) + 1e-9
    gx0 = max(math.floor((pos[o, 0] - r - x0) / cell), 0)
    gx1 = min(math.floor((pos[o, 0] + r - x0) / cell), nx - 1)
    gy0 = max(math.floor((pos[o, 1] - r - y0) / cell), 0)
    gy1 = min(math.floor((pos[o, 1] + r - y0) / cell), ny - 1)
    k = 0
    for gx in range(gx0, gx1 + 1):
        for gy in range(gy0, gy1 + 1):
            for s in range(start[gx * ny + gy], start[gx * ny + gy + 1]):
                out[k] = order[s]
                k += 1
    return k


@jit
def _distances(pos, o, cy, sy, near, k):
    """Distances from body ``o`` (heading cosine and sine ``cy``, ``sy``) to bodies
    ``near[:k]``, taken in its body frame."""
    dist = np.empty(k)
    for s in range(k):
        j = near[s]
        rx, ry = _to_body(pos[j, 0] - pos[o, 0], pos[j, 1] - pos[o, 1], cy, sy)
        rz = pos[j, 2] - pos[o, 2]
        dist[s] = math.sqrt(rx * rx + ry * ry + rz * rz)
    return dist


@jit
def _listed_bodies(pos, o, cy, sy, radius, visible, reach, far_pillar, grid, largest, near):
    """The bodies of observer ``o``'s row in ascending order: all, or with a finite ``reach``
    those that :func:`reach_test` keeps (sorted into ``near[:k]``; returns ``k``)."""
    b = pos.shape[0]
    if not math.isfinite(reach):
        for j in range(b):
            near[j] = j
        return b
    # The farthest body that may yield a box lies within the largest reach of any.
    k = _near_bodies(pos, o, largest, grid, near)
    dist = _distances(pos, o, cy, sy, near, k)
    farthest = far_pillar
    for s in range(k):
        j = near[s]
        if visible[j] and j != o and dist[s] <= radius[j] * reach:
            farthest = max(farthest, dist[s])
    if farthest > largest:  # a far pillar: every body nearer than it may hide it
        k = _near_bodies(pos, o, farthest, grid, near)
        dist = _distances(pos, o, cy, sy, near, k)
    kept = 0
    for s in range(k):
        if reach_test(dist[s], radius[near[s]], reach, farthest):
            near[kept] = near[s]
            kept += 1
    order, scratch = np.empty(kept, dtype=np.int64), np.empty(kept, dtype=np.int64)
    stable_order(near, kept, order, scratch)
    for t in range(kept):
        scratch[t] = near[order[t]]
    near[:kept] = scratch
    return kept


@jit
def scene_rows(pos, yaw, observers, kind, size, visible, obstacles, ratios, reach):
    """The arrays of the :class:`Scene` each of ``observers`` faces (``ratios``: target and
    captor height ratios). With a finite ``reach`` (:class:`Limits`) a row lists only the
    bodies :func:`reach_test` keeps, found through a grid of cells as large as the largest
    reach, and is padded to the longest row; the detector finds the same boxes in it."""
    n, b = observers.shape[0], pos.shape[0]
    radius = np.empty(b)
    largest = 0.0
    for j in range(b):
        ratio = ratios[0] if kind[j] == CLASS_TARGET else ratios[1]
        radius[j] = bounding_radius(size[j], size[j] * ratio)
        if visible[j]:
            largest = max(largest, radius[j] * reach)
    grid = Grid(0.0, 0.0, 1, 1, 1.0, np.zeros(2, dtype=np.int64), np.zeros(0, dtype=np.int64))
    if math.isfinite(reach) and b:
        grid = _body_cells(pos, max(largest, 1e-3))
        if grid.nx * grid.ny > 4 * b + 16:  # few bodies spread wide: coarser cells
            grid = _body_cells(pos, grid.cell * math.sqrt(grid.nx * grid.ny / (4 * b + 16)))
    near = np.empty(b, dtype=np.int64)
    rows = np.empty(4 * b + 16, dtype=np.int64)  # row i: rows[start[i]:start[i + 1]]
    start = np.zeros(n + 1, dtype=np.int64)
    for i in range(n):
        o = observers[i] + b if observers[i] < 0 else observers[i]
        if o < 0 or o >= b:
            raise IndexError("observer index out of range")
        cy, sy = math.cos(yaw[o]), math.sin(yaw[o])
        far = _farthest_pillar(pos, o, cy, sy, obstacles)
        k = _listed_bodies(pos, o, cy, sy, radius, visible, reach, far, grid, largest, near)
        if start[i] + k > rows.shape[0]:
            grown = np.empty(2 * (start[i] + k), dtype=np.int64)
            grown[: start[i]] = rows[: start[i]]
            rows = grown
        rows[start[i] : start[i] + k] = near[:k]
        start[i + 1] = start[i] + k
    return _fill_rows(pos, yaw, observers, kind, size, visible, obstacles, ratios, rows, start)


@jit
def world_boxes(world, observers, ratios, reach, lens, rig, shapes, limits, tilt):
    """:func:`scene_rows` of ``observers`` in ``world``, then :func:`keep_boxes` of all of
    them, in one call: the kept boxes, the scene's aspects and each observer's height."""
    s, height = scene_rows(world.position, world.yaw, observers, world.kind, world.size,
                           world.visible, world.obstacles, ratios, reach)  # fmt: skip
    kept = keep_boxes(s, 0, observers.shape[0], lens, rig, shapes, limits, tilt)
    return kept, s.aspect, height


@jit
def _fill_rows(pos, yaw, observers, kind, size, visible, obstacles, ratios, rows, start):
    n, b, p = observers.shape[0], pos.shape[0], obstacles.shape[0]
    width = 0
    for i in range(n):
        width = max(width, start[i + 1] - start[i])
    s = SceneArrays(
        np.zeros((n, width, 3)), np.zeros((n, width)), np.zeros((n, width)),
        np.zeros((n, width), dtype=np.int64), np.zeros((n, width), dtype=np.bool_),
        np.full((n, width), -1, dtype=np.int64), np.zeros((n, width)), np.empty((n, p, 5)),
        np.ones((n, p), dtype=np.bool_), np.empty((n, p), dtype=np.int64),
    )  # fmt: skip
    altitude = np.empty(n)
    for i in range(n):
        o = observers[i] + b if observers[i] < 0 else observers[i]
        cy, sy = math.cos(yaw[o]), math.sin(yaw[o])
        ox, oy, oz = pos[o, 0], pos[o, 1], pos[o, 2]
        for t in range(start[i + 1] - start[i]):
            j = rows[start[i] + t]
            wx, wy, wz = pos[j, 0] - ox, pos[j, 1] - oy, pos[j, 2] - oz
            s.rel_pos[i, t, 0], s.rel_pos[i, t, 1] = _to_body(wx, wy, cy, sy)
            s.rel_pos[i, t, 2] = wz
            # Aspect: bearing of the observer in the body's own heading frame.
            s.aspect[i, t] = math.atan2(-wy, -wx) - yaw[j]
            s.mask[i, t] = visible[j] and j != o
            ratio = ratios[0] if kind[j] == CLASS_TARGET else ratios[1]
            s.size[i, t] = size[j]
            s.height[i, t] = size[j] * ratio
            s.cls[i, t] = kind[j]
            s.gt[i, t] = j
        for k in range(p):
            dx, dy = obstacles[k, 0] - ox, obstacles[k, 1] - oy
            s.pillars[i, k, 0], s.pillars[i, k, 1] = _to_body(dx, dy, cy, sy)
            s.pillars[i, k, 2] = obstacles[k, 2]
            s.pillars[i, k, 3] = -oz
            s.pillars[i, k, 4] = obstacles[k, 3] - oz
            s.pillar_gt[i, k] = k
        altitude[i] = oz
    return s, altitude


# -- 2. candidates -------------------------------------------------------------------------
@jit
def _azimuth_offset(off):
    """``abs((off + pi) % (2 pi) - pi)``, bit for bit, without the floating-point modulo
    (``fmod``) where it reduces to one exact subtraction or the same rounded addition."""
    two_pi = 2 * np.pi
    x = off + np.pi
    if x >= 0.0 and x < two_pi:
        r = x
    elif x >= two_pi and x < 2 * two_pi:
        r = x - two_pi  # exact (Sterbenz), as fmod's result is
    elif x < 0.0 and x > -two_pi:
        r = x + two_pi  # fmod(x) = x; Python's modulo then adds 2 pi
    else:
        r = x % two_pi
    return abs(r - np.pi)


@jit
def body_extent(body):
    """Depth, angular half-width seen from the centre, bearing (clockwise from the nose) and
    whether the camera is outside the solid, of body ``(x, y, z, size, height)``."""
    cx, cy, cz, size, height = body
    sa, sb = max(size * 0.5, 1e-6), max(height * 0.5, 1e-6)
    qx, qy, qz = -cx / sa, -cy / sa, -cz / sb
    outside = qx * qx + qy * qy + qz * qz > 1.0 + 1e-9
    dist = math.sqrt(cx * cx + cy * cy + cz * cz)
    half = math.asin(min(size * 0.5 / max(dist, 1e-9), 1.0))
    return dist, half, math.atan2(cx, cy), outside


@jit
def pillar_extent(pil):
    """:func:`body_extent` of pillar ``(x, y, radius, z_bottom, z_top)`` (depth: to its
    surface)."""
    px, py, r, z0, z1 = pil
    d = max(math.sqrt(px * px + py * py), 1e-9)
    half = math.asin(min(r / d, 1.0))
    return math.hypot(px, py) - r, half, math.atan2(px, py), d > r * (1 + 1e-9) and z1 > z0


@jit
def _body(s, i, b):
    return (s.rel_pos[i, b, 0], s.rel_pos[i, b, 1], s.rel_pos[i, b, 2], s.size[i, b],
            s.height[i, b])  # fmt: skip


@jit
def _pillar(s, i, p):
    return (s.pillars[i, p, 0], s.pillars[i, p, 1], s.pillars[i, p, 2], s.pillars[i, p, 3],
            s.pillars[i, p, 4])  # fmt: skip


@jit
def list_candidates(s, lo, hi, lens, mount, reach, tilt_angle):
    """The (observer, camera, object) triples of observers ``lo..hi-1`` whose object exists,
    may lie in that camera's view and passes :func:`reach_test`, in that order; and each
    one's depth. Returns ``(cand (k, 3), depth (k,))``.

    A tilted observer (``tilt_angle[i - lo]``, empty for level ones) turns each camera's axis
    by at most its tilt angle from the level axis, and a ray within angle ``a`` of a level
    direction lies within azimuth ``a`` of it: what it sees lies within the image's widest
    angle off the axis plus the tilt, in azimuth, of the camera's mount."""
    nb, m, nc = s.rel_pos.shape[1], s.rel_pos.shape[1] + s.pillars.shape[1], mount.shape[0]
    cand = np.empty(((hi - lo) * nc * m, 3), dtype=np.int64)
    depth = np.empty((hi - lo) * nc * m)
    dist, half, bearing, radius = np.empty(m), np.empty(m), np.empty(m), np.zeros(m)
    exists = np.empty(m, dtype=np.bool_)
    k = 0
    tilted = tilt_angle.shape[0] > 0
    for i in range(lo, hi):
        limit = lens.max_off_axis + tilt_angle[i - lo] if tilted else lens.max_azimuth
        farthest = -np.inf
        for mo in range(m):
            if mo < nb:
                dist[mo], half[mo], bearing[mo], outside = body_extent(_body(s, i, mo))
                radius[mo] = bounding_radius(s.size[i, mo], s.height[i, mo])
                exists[mo] = outside and s.mask[i, mo]
                if exists[mo] and dist[mo] <= radius[mo] * reach:
                    farthest = max(farthest, dist[mo])
            else:
                dist[mo], half[mo], bearing[mo], outside = pillar_extent(_pillar(s, i, mo - nb))
                exists[mo] = outside and s.pillar_mask[i, mo - nb]
                if exists[mo]:
                    farthest = max(farthest, dist[mo])
        for c in range(nc):
            for mo in range(m):
                if not exists[mo]:
                    continue
                if mo < nb and not reach_test(dist[mo], radius[mo], reach, farthest):
                    continue
                off = _azimuth_offset(bearing[mo] - mount[c])
                if not off <= limit + half[mo] + 0.02:
                    continue
                cand[k, 0], cand[k, 1], cand[k, 2] = i, c, mo
                depth[k] = dist[mo]
                k += 1
    return cand[:k], depth[:k]


# -- 3. silhouettes through the lens --------------------------------------------------------
@jit
def lens_projection(x, y, z, lens):
    """Pixel of camera-frame ray ``(x, y, z)`` under the extended projection
    (CameraModel.project_extended): out-of-view rays land outside the image."""
    rxy = math.sqrt(x * x + y * y)
    theta = math.atan2(rxy, z)
    if lens.kind == 0:
        rho = theta
    elif lens.kind == 1:
        t_in = min(theta, lens.pinhole_limit)
        rho = math.tan(t_in) + (theta - t_in) / lens.pinhole_cos2
    else:
        half_pi = math.pi / 2
        rho = math.sin(min(theta, half_pi)) + max(theta - half_pi, 0.0)
    if rxy <= 1e-12 * abs(z) and z < 0:
        # straight behind the camera: any direction; +x lands outside the image
        x = 1.0
        rxy = 1.0
    scale = rho / max(rxy, 1e-300)
    return lens.cx + lens.fx * scale * x, lens.cy + lens.fy * scale * y


@jit
def _rotate(px, py, pz, rot, c):
    """Body-frame point in camera ``c``'s frame: ``p @ rot[c]``."""
    return (
        px * rot[c, 0, 0] + py * rot[c, 1, 0] + pz * rot[c, 2, 0],
        px * rot[c, 0, 1] + py * rot[c, 1, 1] + pz * rot[c, 2, 1],
        px * rot[c, 0, 2] + py * rot[c, 1, 2] + pz * rot[c, 2, 2],
    )


@jit
def ellipsoid_silhouette(body):
    """The circle of tangent points that body ``(x, y, z, size, height)``, an ellipsoid of
    width ``size`` and height ``height``, shows the camera at the origin, as ``o + cos(phi) e1
    + sin(phi) e2``: ``(o, e1, e2)``, with ``e1`` horizontal (phi = 0, pi/2, pi, 3 pi/2 are
    the box extremes seen at eye level)."""
    cx, cy, cz, size, height = body
    sa, sb = max(size * 0.5, 1e-6), max(height * 0.5, 1e-6)
    # In coordinates where the ellipsoid is the unit sphere, the silhouette seen from q0 is
    # the circle of tangent points t with |t| = 1 and t . q0 = 1.
    qx, qy, qz = -cx / sa, -cy / sa, -cz / sb
    qqx, qqy, qqz = qx * qx, qy * qy, qz * qz
    inv_l2 = 1.0 / max(qqx + qqy + qqz, 1.0 + 1e-9)
    rho = math.sqrt(1.0 - inv_l2)
    hxy = math.sqrt(qqx + qqy)
    flat = hxy < 1e-9
    inv_h = 1.0 / (1.0 if flat else hxy)
    u1x = 1.0 if flat else -qy * inv_h
    u1y = 0.0 if flat else qx * inv_h
    sq = math.sqrt(inv_l2)
    nx, ny, nz = qx * sq, qy * sq, qz * sq
    o = (cx + sa * qx * inv_l2, cy + sa * qy * inv_l2, cz + sb * qz * inv_l2)
    ra = rho * sa
    ra_nz = ra * nz
    e1 = (ra * u1x, ra * u1y, 0.0)
    e2 = (-ra_nz * u1y, ra_nz * u1x, (rho * sb) * (nx * u1y - ny * u1x))
    return o, e1, e2


@jit
def _circle_pixel(circle, cs, sn, rot, c, lens):
    """Pixel of the point at ``cs, sn = cos, sin phi`` of silhouette ``circle``."""
    o, e1, e2 = circle
    x, y, z = _rotate(o[0] + cs * e1[0] + sn * e2[0], o[1] + cs * e1[1] + sn * e2[1],
                      o[2] + cs * e1[2] + sn * e2[2], rot, c)  # fmt: skip
    return lens_projection(x, y, z, lens)


@jit
def _grow(box, u, v, lens):
    """``box`` ``[u0, v0, u1, v1, inside]`` grown by pixel ``(u, v)``."""
    box[0], box[1] = min(box[0], u), min(box[1], v)
    box[2], box[3] = max(box[2], u), max(box[3], v)
    if u >= 0 and u <= lens.width and v >= 0 and v <= lens.height:
        box[4] = 1.0


@jit
def body_silhouette_box(body, c, rot, cos, sin, lens, box):
    """The box of ``body``'s silhouette samples at angles ``cos, sin`` in camera ``c`` into
    ``box[:5]`` (``[u0, v0, u1, v1, any sample inside the image]``)."""
    circle = ellipsoid_silhouette(body)
    box[0], box[1], box[2], box[3], box[4] = np.inf, np.inf, -np.inf, -np.inf, 0.0
    for q in range(cos.shape[0]):
        u, v = _circle_pixel(circle, cos[q], sin[q], rot, c, lens)
        _grow(box, u, v, lens)


@jit
def _interp(x, xp, fp):
    """``np.interp(x, xp, fp)`` for one finite ``x`` and increasing ``xp``, same formula."""
    n = xp.shape[0]
    if x < xp[0]:
        return fp[0]
    if x >= xp[n - 1]:
        return fp[n - 1]
    lo, hi = 0, n - 1  # xp[lo] <= x < xp[hi]
    while hi - lo > 1:
        mid = (lo + hi) // 2
        if xp[mid] <= x:
            lo = mid
        else:
            hi = mid
    if xp[lo] == x:
        return fp[lo]
    slope = (fp[lo + 1] - fp[lo]) / (xp[lo + 1] - xp[lo])
    res = slope * (x - xp[lo]) + fp[lo]
    if math.isnan(res):
        res = slope * (x - xp[lo + 1]) + fp[lo + 1]
        if math.isnan(res) and fp[lo] == fp[lo + 1]:
            res = fp[lo]
    return res


@jit
def slide_into_view(x, y, z, top_az, top_tan, corner_ray):
    """A pillar sample slid along its vertical line into the camera's vertical field (so that
    the box bounds the part in view): its new ``y`` and flags (``SLID_*``)."""
    az = abs(math.atan2(x, z))
    lim = math.hypot(x, z) * _interp(az, top_az, top_tan)
    if az <= top_az[top_az.shape[0] - 1]:
        flag = (SLID_UP if y < -lim else 0) | (SLID_DOWN if y > lim else 0)
        return min(max(y, -lim), lim), flag
    return y, BEYOND_TABLE if corner_ray else 0


@jit
def _pillar_pixel(x, y, z, top_az, top_tan, lens):
    """Pixel of pillar sample ``(x, y, z)`` (camera frame), slid into view."""
    y, flag = slide_into_view(x, y, z, top_az, top_tan, lens.corner_ray)
    u, v = lens_projection(x, y, z, lens)
    # A sample slid to the border lies on it: snap it there exactly, so that the edge counts
    # as cut (the interpolated border leaves it a hair inside).
    if flag & SLID_UP:
        v = 0.0
    if flag & SLID_DOWN:
        v = lens.height
    # A line beyond the corner's azimuth that a fisheye bends back over the image above or
    # below it is out of view there: it bounds the box only as far as that side.
    if flag & BEYOND_TABLE and (v < 0.0 or v > lens.height):
        if x > 0:
            u = max(u, lens.width)
        elif x < 0:
            u = min(u, 0.0)
    return u, v


@jit
def pillar_silhouette_box(pil, c, rig, across, height_code, towards, lens, box):
    """The box of pillar ``pil``'s samples (both vertical edges at foot, eye level and top,
    the nearest points of foot and top rims; coefficients on across, height, towards the
    camera) in camera ``c`` into ``box[:5]``."""
    px, py, r, z0, z1 = pil
    d = max(math.sqrt(px * px + py * py), 1e-9)
    cos_g = min(r / d, 1.0)
    sin_g = math.sqrt(1.0 - cos_g * cos_g)
    tx, ty = -px / d, -py / d  # towards the camera
    ox, oy = px + r * cos_g * tx, py + r * cos_g * ty
    ax, ay = r * sin_g * ty, -r * sin_g * tx
    wx, wy = r * (1 - cos_g) * tx, r * (1 - cos_g) * ty
    heights = (z0, min(max(0.0, z0), z1), z1)
    box[0], box[1], box[2], box[3], box[4] = np.inf, np.inf, -np.inf, -np.inf, 0.0
    for q in range(across.shape[0]):
        ca, cc = across[q], towards[q]
        x, y, z = _rotate(ox + ca * ax + cc * wx, oy + ca * ay + cc * wy,
                          heights[int(height_code[q])], rig.rot, c)  # fmt: skip
        u, v = _pillar_pixel(x, y, z, rig.top_az, rig.top_tan, lens)
        _grow(box, u, v, lens)


# -- 4. border trimming ----------------------------------------------------------------------
@jit
def cut_by_border(box, is_body, lens):
    """Whether the image border cuts ``box`` (any border for a body, a side border for a
    pillar: one cut only at the top or bottom is exact already, its samples slid into view)."""
    cut_side = box[0] < 0.0 or box[2] > lens.width
    cut_top = box[1] < 0.0 or box[3] > lens.height
    return box[4] != 0.0 and (cut_side or (is_body and cut_top))


@jit
def body_outline(body, c, rot, cos, sin, lens, pix):
    """Pixels of ``body``'s dense silhouette polygon (angles ``cos, sin``) in camera ``c``
    into ``pix``; returns their count."""
    circle = ellipsoid_silhouette(body)
    for q in range(cos.shape[0]):
        pix[q, 0], pix[q, 1] = _circle_pixel(circle, cos[q], sin[q], rot, c, lens)
    return cos.shape[0]


@jit
def _rim_pixel(pil, frame, cs, sn, z, rot, c, lens):
    """The rim point at angle psi (``cs, sn = cos, sin psi``) from the point nearest the eye,
    at height ``z``; ``frame`` = (towards the eye, across)."""
    tx, ty, nx, ny = frame
    x = pil[0] + pil[2] * (cs * tx + sn * nx)
    y = pil[1] + pil[2] * (cs * ty + sn * ny)
    return lens_projection(*_rotate(x, y, z, rot, c), lens)


@jit
def pillar_outline(pil, c, rot, line_s, arc_in, lens, elev, pix):
    """Pixels of pillar ``pil``'s silhouette polygon in camera ``c``: one vertical tangent
    line from foot to top, the top rim's visible arc, the other line down, the foot rim's
    arc. Lines are sampled evenly in elevation (at ``line_s``), where a wide-angle lens bends
    them most. A rim's near arc bounds the outline on the side away from the eye; seen from
    beyond a rim's plane, its far arc does. Returns the count."""
    px, py, r, z0, z1 = pil
    d = max(math.hypot(px, py), 1e-9)
    g = math.acos(min(r / d, 1.0))  # rim angle of the tangent points
    frame = (-px / d, -py / d, -py / d, px / d)
    hor = math.sqrt(max(d * d - r * r, 1e-18))
    nl, na = line_s.shape[0], arc_in.shape[0]
    e0, e1 = math.atan2(z0, hor), math.atan2(z1, hor)
    near = 0
    for q in range(nl):
        elev[q] = e0 + line_s[q] * (e1 - e0)
        if abs(elev[q]) < abs(elev[near]):
            near = q
    # There a lens bends a vertical line furthest out, which makes the box's side edge.
    elev[near] = min(max(0.0, e0), e1)
    cos_p, sin_p, cos_m, sin_m = math.cos(g), math.sin(g), math.cos(-g), math.sin(-g)
    for q in range(nl):
        z_up, z_down = hor * math.tan(elev[q]), hor * math.tan(elev[nl - 1 - q])
        pix[q, 0], pix[q, 1] = _rim_pixel(pil, frame, cos_p, sin_p, z_up, rot, c, lens)
        q2 = nl + na + q
        pix[q2, 0], pix[q2, 1] = _rim_pixel(pil, frame, cos_m, sin_m, z_down, rot, c, lens)
    for q in range(na):
        t = arc_in[q]
        psi = g - 2 * g * t if z1 > 0 else g + (2 * np.pi - 2 * g) * t
        u, v = _rim_pixel(pil, frame, math.cos(psi), math.sin(psi), z1, rot, c, lens)
        pix[nl + q, 0], pix[nl + q, 1] = u, v
        psi = -g + 2 * g * t if z0 < 0 else -g - (2 * np.pi - 2 * g) * t
        u, v = _rim_pixel(pil, frame, math.cos(psi), math.sin(psi), z0, rot, c, lens)
        pix[2 * nl + na + q, 0], pix[2 * nl + na + q, 1] = u, v
    return 2 * (nl + na)


@jit
def _border_crossings(pix, k, axis, size, corners, lo, hi):
    """Grow the box ``lo, hi`` (u, v) by the crossings of the outline's edges with the two
    border lines of ``axis``, by those lines where it reaches them in view, and (``corners``)
    by the image corners it encloses (even-odd rule along the top and bottom lines: edges
    that straddle the line, so that a vertex touching it counts twice or not at all)."""
    other = 1 - axis
    on = np.zeros(2, dtype=np.bool_)
    count = np.zeros((2, 2), dtype=np.int64)  # (corner u 0 / w, line 0 / h)
    for q in range(k):
        q1 = q + 1 if q + 1 < k else 0
        a_ax, a_ot = pix[q, axis], pix[q, other]
        d_ax, d_ot = pix[q1, axis] - a_ax, pix[q1, other] - a_ot
        for li in range(2):
            line = 0.0 if li == 0 else size[axis]
            t = (line - a_ax) / d_ax
            at = a_ot + t * d_ot
            if t >= 0.0 and t <= 1.0 and at >= 0.0 and at <= size[other]:
                lo[other], hi[other] = min(lo[other], at), max(hi[other], at)
                on[li] = True
            if corners and (a_ax > line) != ((a_ax + d_ax) > line):
                count[0, li] += at < 0.0
                count[1, li] += at < size[0]
    for li in range(2):
        if on[li]:
            line = 0.0 if li == 0 else size[axis]
            lo[axis], hi[axis] = min(lo[axis], line), max(hi[axis], line)
    if corners:
        for cu in range(2):
            for cv in range(2):
                if count[cu, cv] % 2 == 1:
                    lo[0], hi[0] = min(lo[0], cu * size[0]), max(hi[0], cu * size[0])
                    lo[1], hi[1] = min(lo[1], cv * size[1]), max(hi[1], cv * size[1])


@jit
def visible_outline_box(pix, k, width, height, corners_seen, out):
    """The box of the part of closed outline ``pix[:k]`` inside the image into ``out[:4]``:
    bounded by its vertices inside, the crossings of its edges with the border lines and the
    image corners it encloses (``corners_seen`` False: a lens whose corners see nothing).
    Returns whether any part is inside."""
    lo, hi = np.array([np.inf, np.inf]), np.array([-np.inf, -np.inf])
    beyond_u = beyond_v = False
    for q in range(k):
        u, v = pix[q, 0], pix[q, 1]
        if u >= 0.0 and u <= width and v >= 0.0 and v <= height:
            lo[0], hi[0] = min(lo[0], u), max(hi[0], u)
            lo[1], hi[1] = min(lo[1], v), max(hi[1], v)
        beyond_u |= u < 0.0 or u > width
        beyond_v |= v < 0.0 or v > height
    size = (width, height)
    # Only an outline that reaches beyond a pair of border lines can cross them, and only
    # one that reaches beyond both pairs can enclose a corner.
    if beyond_u:
        _border_crossings(pix, k, 0, size, False, lo, hi)
    if beyond_v:
        _border_crossings(pix, k, 1, size, corners_seen and beyond_u, lo, hi)
    if math.isfinite(lo[0]):
        out[0], out[1], out[2], out[3] = lo[0], lo[1], hi[0], hi[1]
        return True
    out[0] = out[1] = out[2] = out[3] = 0.0
    return False


@jit
def trim_to_view(pix, k, lens, box, clipped):
    """Trim ``box`` ``[u0, v0, u1, v1, inside]``, which the border cuts, to the part of the
    object in view, the part of its outline ``pix[:k]`` inside the image, into ``clipped``.
    An edge that the trimming moved inside the image takes its new place in ``box`` (the
    noise then moves it as a free edge); an edge on the border stays beyond it."""
    box[4] = visible_outline_box(pix, k, lens.width, lens.height, lens.corner_ray, clipped)
    hi = (lens.width, lens.height, lens.width, lens.height)
    for e in range(4):
        if clipped[e] > 0.0 and clipped[e] < hi[e]:
            box[e] = clipped[e]


# -- 5. occlusion and the boxes kept ----------------------------------------------------------
@jit
def _dense_coverage(grp, cnt, s, terms):
    """Coverage of group box ``s``: the overlaps of the nearer boxes of its group in object
    order, summed in NumPy's pairwise order (``np.sum``)."""
    b0, b1, b2, b3, di = grp[s, 0], grp[s, 1], grp[s, 2], grp[s, 3], grp[s, 4]
    k = 0
    for t in range(cnt):
        if grp[t, 4] < di:
            iw = min(b2, grp[t, 2]) - max(b0, grp[t, 0])
            ih = min(b3, grp[t, 3]) - max(b1, grp[t, 1])
            terms[k] = max(iw, 0.0) * max(ih, 0.0)
            k += 1
    return pairwise_sum(terms, 0, k)


@jit
def _sweep_coverage(grp, cnt, covered):
    """Coverage of each box of a group by the nearer ones: only boxes that overlap
    horizontally can cover each other, found by a sweep over the boxes by left edge."""
    order, scratch = np.empty(cnt, dtype=np.int64), np.empty(cnt, dtype=np.int64)
    stable_order(grp[:, 0], cnt, order, scratch)
    for s in range(cnt):
        covered[s] = 0.0
    for p in range(cnt):
        a = order[p]
        a0, a1, a2, a3, da = grp[a, 0], grp[a, 1], grp[a, 2], grp[a, 3], grp[a, 4]
        for q in range(p + 1, cnt):
            b = order[q]
            if not grp[b, 0] < a2:
                break  # this box and all after it start right of a's end
            db = grp[b, 4]
            if da == db:
                continue  # a tie counts against neither
            iw = min(a2, grp[b, 2]) - max(a0, grp[b, 0])
            ih = min(a3, grp[b, 3]) - max(a1, grp[b, 1])
            inter = max(iw, 0.0) * max(ih, 0.0)
            if da < db:
                covered[b] += inter
            else:
                covered[a] += inter


@jit
def occlusion_free(group, box, present, depth, fraction):
    """False where the nearer present boxes of the same group (observer and camera; entries
    sorted by group) cover ``fraction`` of a present box's area. Coverage is the sum of the
    pairwise overlaps: exact when the occluders do not overlap each other.

    The sweep sums in another order than the object order; a sum of c non-negative terms in
    two orders differs by under ``2 c eps`` of it, so only boxes within rounding of the
    threshold (and groups with non-finite values) take the sum in object order."""
    n = group.shape[0]
    free = np.ones(n, dtype=np.bool_)
    grp, members = np.empty((n, 5)), np.empty(n, dtype=np.int64)
    covered, terms = np.empty(n), np.empty(n)
    j = 0
    while j < n:
        cnt, finite, g = 0, True, group[j]
        while j < n and group[j] == g:
            if present[j]:
                members[cnt] = j
                for e in range(4):
                    grp[cnt, e] = box[j, e]
                    finite &= math.isfinite(box[j, e])
                grp[cnt, 4] = depth[j]
                finite &= not math.isnan(depth[j])
                cnt += 1
            j += 1
        if finite:
            _sweep_coverage(grp, cnt, covered)
        for s in range(cnt):
            limit = fraction * max((grp[s, 2] - grp[s, 0]) * (grp[s, 3] - grp[s, 1]), 1e-300)
            cov = covered[s]
            if not finite or abs(cov - limit) <= 1e-9 * max(cov, limit):
                cov = _dense_coverage(grp, cnt, s, terms)
            free[members[s]] = cov < limit
    return free


@jit
def tilted_cameras(tilt, rot, lo, hi):
    """The cameras of tilted observers ``lo..hi-1``: ``cams[i - lo, c] = tilt[i] @ rot[c]``
    takes level-frame points to camera ``c``'s frame as ``p @ cams[i - lo, c]`` (``tilt``:
    level-from-body rotations), and each observer's tilt angle."""
    nc = rot.shape[0]
    cams, angle = np.empty((hi - lo, nc, 3, 3)), np.empty(hi - lo)
    for i in range(lo, hi):
        t = tilt[i]
        for c in range(nc):
            for a in range(3):
                for b in range(3):
                    cams[i - lo, c, a, b] = (t[a, 0] * rot[c, 0, b] + t[a, 1] * rot[c, 1, b]
                                             + t[a, 2] * rot[c, 2, b])  # fmt: skip
        cos_angle = 0.5 * (t[0, 0] + t[1, 1] + t[2, 2] - 1.0)
        angle[i - lo] = math.acos(min(max(cos_angle, -1.0), 1.0))
    return cams, angle


@jit
def parabola_peak(y_before, y_peak, y_after):
    """The top of the parabola through three equally spaced samples around the largest one
    (its vertex kept within half a step of it; the middle sample where they bend no way)."""
    bend = y_before - 2.0 * y_peak + y_after
    if not bend < 0.0:
        return y_peak
    at = min(max(0.5 * (y_before - y_after) / bend, -0.5), 0.5)
    return y_peak - 0.25 * (y_before - y_after) * at


@jit
def refined_extent(pix, k, box):
    """``box`` ``[u0, v0, u1, v1, 0]`` of a silhouette whose pixels ``pix[:k]`` sample its
    tangent circle at ``k`` equal steps: each edge from the extreme sample and its two
    neighbours, by :func:`parabola_peak`. A camera turned by the body's tilt sees the extremes
    between the samples; to first order a pixel coordinate is a sinusoid of the angle round the
    circle, whose peak the parabola through 16 samples finds within 0.06 % of the half-width
    (the 32-gon's corners: 0.5 %), at half the projections."""
    for axis in range(2):
        top = bottom = 0
        for q in range(1, k):
            if pix[q, axis] > pix[top, axis]:
                top = q
            if pix[q, axis] < pix[bottom, axis]:
                bottom = q
        before, after = (bottom - 1) % k, (bottom + 1) % k
        box[axis] = -parabola_peak(-pix[before, axis], -pix[bottom, axis], -pix[after, axis])
        before, after = (top - 1) % k, (top + 1) % k
        box[2 + axis] = parabola_peak(pix[before, axis], pix[top, axis], pix[after, axis])
    box[4] = 0.0


@jit
def outline_extent(pix, k, box):
    """``box`` ``[u0, v0, u1, v1, 0]``: the bounding box of outline ``pix[:k]``."""
    box[0], box[1], box[2], box[3], box[4] = np.inf, np.inf, -np.inf, -np.inf, 0.0
    for q in range(k):
        box[0], box[1] = min(box[0], pix[q, 0]), min(box[1], pix[q, 1])
        box[2], box[3] = max(box[2], pix[q, 0]), max(box[3], pix[q, 1])


@jit
def object_boxes(s, cand, lens, rig, shapes, cams, lo):
    """Each candidate's box ``[u0, v0, u1, v1, inside]``, trimmed where the border cuts it,
    and that box clipped to the image. ``cams`` (:func:`tilted_cameras` of observers from
    ``lo``; empty: level observers) are the tilted observers' cameras."""
    k, nb = cand.shape[0], s.rel_pos.shape[1]
    raw, clipped = np.empty((k, 5)), np.empty((k, 4))
    longest = max(
        shapes.outline_cos.shape[0], 2 * (shapes.line_s.shape[0] + shapes.arc_in.shape[0])
    )
    pix, elev = np.empty((longest, 2)), np.empty(shapes.line_s.shape[0])
    hi = (lens.width, lens.height, lens.width, lens.height)
    tilted = cams.shape[0] > 0
    for j in range(k):
        i, c, mo = cand[j, 0], cand[j, 1], cand[j, 2]
        box = raw[j]
        if tilted:
            rot = cams[i - lo]
            if mo < nb:
                body = _body(s, i, mo)
                n_pix = body_outline(body, c, rot, shapes.turned_cos, shapes.turned_sin, lens,
                                     pix)  # fmt: skip
                refined_extent(pix, n_pix, box)
                if box[0] >= 0.0 and box[1] >= 0.0 and box[2] <= hi[0] and box[3] <= hi[1]:
                    box[4] = 1.0  # in view whole: the border search has nothing to trim
                    for e in range(4):
                        clipped[j, e] = box[e]
                    continue
                n_pix = body_outline(body, c, rot, shapes.outline_cos, shapes.outline_sin, lens,
                                     pix)  # fmt: skip
            else:
                n_pix = pillar_outline(_pillar(s, i, mo - nb), c, rot, shapes.line_s,
                                       shapes.arc_in, lens, elev, pix)  # fmt: skip
            outline_extent(pix, n_pix, box)
            if box[0] >= 0.0 and box[1] >= 0.0 and box[2] <= hi[0] and box[3] <= hi[1]:
                # the whole outline in view: what trim_to_view would find, without its search
                box[4] = 1.0
                for e in range(4):
                    clipped[j, e] = box[e]
            else:
                trim_to_view(pix, n_pix, lens, box, clipped[j])
            continue
        if mo < nb:
            body = _body(s, i, mo)
            body_silhouette_box(body, c, rig.rot, shapes.ellipse_cos, shapes.ellipse_sin, lens,
                                box)  # fmt: skip
        else:
            pil = _pillar(s, i, mo - nb)
            pillar_silhouette_box(pil, c, rig, shapes.pillar_across, shapes.pillar_height,
                                  shapes.pillar_towards, lens, box)  # fmt: skip
        if not cut_by_border(box, mo < nb, lens):
            for e in range(4):
                clipped[j, e] = min(max(box[e], 0.0), hi[e])
            continue
        if mo < nb:
            n_pix = body_outline(body, c, rig.rot, shapes.outline_cos, shapes.outline_sin,
                                 lens, pix)  # fmt: skip
        else:
            n_pix = pillar_outline(pil, c, rig.rot, shapes.line_s, shapes.arc_in, lens, elev,
                                   pix)  # fmt: skip
        trim_to_view(pix, n_pix, lens, box, clipped[j])
    return raw, clipped


@jit
def keep_boxes(s, lo, hi, lens, rig, shapes, limits, tilt):
    """The noise-free boxes observers ``lo..hi-1`` keep, in (observer, camera, object) order:
    ``(observer, camera, object, class, truth, clipped box, unclipped box)``; the unclipped box
    has the edges the border trimming moved in their new place. ``tilt`` ``(n, 3, 3)``: the
    observers' level-from-body rotations (empty: level)."""
    if tilt.shape[0] > 0:
        cams, angle = tilted_cameras(tilt, rig.rot, lo, hi)
    else:
        cams, angle = np.empty((0, rig.rot.shape[0], 3, 3)), np.empty(0)
    cand, depth = list_candidates(s, lo, hi, lens, rig.mount, limits.reach, angle)
    k, nb, nc = cand.shape[0], s.rel_pos.shape[1], rig.rot.shape[0]
    raw, clipped = object_boxes(s, cand, lens, rig, shapes, cams, lo)
    present, group = np.empty(k, dtype=np.bool_), np.empty(k, dtype=np.int64)
    for j in range(k):
        bw, bh = clipped[j, 2] - clipped[j, 0], clipped[j, 3] - clipped[j, 1]
        present[j] = raw[j, 4] != 0.0 and bw > 0 and bh > 0
        group[j] = cand[j, 0] * nc + cand[j, 1]
    free = occlusion_free(group, clipped, present, depth, limits.occlusion_fraction)
    kept = np.zeros(k, dtype=np.bool_)
    for j in range(k):
        bw, bh = clipped[j, 2] - clipped[j, 0], clipped[j, 3] - clipped[j, 1]
        kept[j] = present[j] and bw >= limits.min_box_px and bh >= limits.min_box_px and free[j]
    sel = np.nonzero(kept)[0]
    cls, gt = np.empty(sel.shape[0], dtype=np.int64), np.empty(sel.shape[0], dtype=np.int64)
    for t in range(sel.shape[0]):
        i, mo = cand[sel[t], 0], cand[sel[t], 2]
        if mo < nb:
            cls[t], gt[t] = s.cls[i, mo], s.gt[i, mo]
        else:
            cls[t], gt[t] = CLASS_OBSTACLE, s.pillar_gt[i, mo - nb]
    sc = cand[sel]
    return sc[:, 0].copy(), sc[:, 1].copy(), sc[:, 2].copy(), cls, gt, clipped[sel], raw[sel, :4]


# -- 6. noise ---------------------------------------------------------------------------------
@jit
def miss_probability(bw, bh, noise):
    """A floor, rising as a logistic of the box's geometric-mean side."""
    if noise.miss_half_px > 0:
        z = (noise.miss_half_px - math.sqrt(bw * bh)) / noise.miss_width_px
        return noise.miss_floor + (1 - noise.miss_floor) / (1 + math.exp(-min(max(z, -50.0), 50.0)))
    return noise.miss_floor


@jit
def recall_miss_probability(short, c, recall_max, recall_half_px, recall_width_px):
    """The measured model's miss rate of a box of short side ``short`` (px) of class ``c``:
    one less a logistic recall that rises to ``recall_max[c]``."""
    z = (short - recall_half_px[c]) / recall_width_px[c]
    return 1.0 - recall_max[c] / (1.0 + math.exp(-min(max(z, -50.0), 50.0)))


@jit
def markov_miss(p, rho, fresh, was_missed):
    """Miss probability of a two-state Markov chain whose stationary miss rate is ``p`` and
    whose lag-1 correlation is ``rho``: ``p`` for an object not seen at the last output."""
    if fresh:
        return p
    if was_missed:
        return p + rho * (1.0 - p)
    return p * (1.0 - rho)


@jit
def swapped_class(c, u, confusion_cdf):
    """The class reported for true class ``c`` given a uniform draw ``u``."""
    if c < 0 or c > 2:
        return c
    for d in range(3):
        if u < confusion_cdf[c, d]:
            return d
    return c


@jit
def crowded_boxes(ii, cc, clip, margin):
    """Whether each box (sorted by observer and camera) has another box of the same camera
    within ``margin`` px: a detector tends to merge or lose such neighbours."""
    k = ii.shape[0]
    crowded = np.zeros(k, dtype=np.bool_)
    j0 = 0
    while j0 < k:
        j1 = j0
        while j1 < k and ii[j1] == ii[j0] and cc[j1] == cc[j0]:
            j1 += 1
        for a in range(j0, j1):
            for b in range(j0, j1):
                if a != b and (clip[a, 0] - margin < clip[b, 2] and clip[b, 0] < clip[a, 2] + margin
                               and clip[a, 1] - margin < clip[b, 3]
                               and clip[b, 1] < clip[a, 3] + margin):  # fmt: skip
                    crowded[a] = True
        j0 = j1
    return crowded


@jit
def apply_noise(kept, aspect, nb, noise, size, u_draw, eps, cnn, u_class, tracks):
    """The detection table's columns (observer, camera, class, box ``[cx, cy, w, h]``, truth)
    of the boxes ``kept`` (:func:`keep_boxes`) after the noise, less those missed or shrunk to
    nothing. ``u_draw (K,)`` and ``eps (K, 4)`` are the detector's draws, empty for exact
    boxes. With ``cnn.on`` the measured model replaces the miss rule and adds the edge bias,
    ``u_class (K,)`` draws class swaps and ``tracks`` (:class:`Tracks`) carries each object's
    miss state and edge errors from the last output to this one (read for all boxes, then
    written: two cameras that see one object read the same state)."""
    ii, cc, mm, cls, gt, clip, raw = kept
    k = ii.shape[0]
    noisy = u_draw.shape[0] > 0
    measured = noisy and cnn.on
    p_miss = 0.0
    hi = (size[0], size[1], size[0], size[1])
    box = np.empty((k, 4))
    ok = np.ones(k, dtype=np.bool_)
    out_cls = cls.copy()
    eb, edge = np.empty(4), np.empty(4)
    new_missed = np.zeros(k, dtype=np.bool_)
    new_z = np.zeros((k, 4))
    keys = np.zeros(k, dtype=np.int64)
    phi = cnn.edge_persistence
    innovation = math.sqrt(max(1.0 - phi * phi, 0.0))
    crowded = np.zeros(k, dtype=np.bool_)
    if measured and cnn.crowd_half_px != 0.0:
        crowded = crowded_boxes(ii, cc, clip, cnn.crowd_margin_px)
    for j in range(k):
        eb[:] = clip[j]
        if noisy and measured:
            o, key = ii[j], 2 * gt[j] + (1 if mm[j] >= nb else 0)
            keys[j] = key
            fresh = tracks.last[o, key] != tracks.call - 1
            bw, bh = clip[j, 2] - clip[j, 0], clip[j, 3] - clip[j, 1]
            c = min(max(cls[j], 0), 2)
            short = min(bw, bh) - (cnn.crowd_half_px if crowded[j] else 0.0)
            p_rate = recall_miss_probability(short, c, cnn.recall_max, cnn.recall_half_px,
                                             cnn.recall_width_px)  # fmt: skip
            p_miss = markov_miss(p_rate, cnn.miss_persistence, fresh, tracks.missed[o, key])
            for e in range(4):
                z = eps[j, e] if fresh else phi * tracks.z[o, key, e] + innovation * eps[j, e]
                new_z[j, e] = z
            new_missed[j] = u_draw[j] < p_miss
            out_cls[j] = swapped_class(cls[j], u_class[j], cnn.confusion_cdf)
        elif noisy:
            p_miss = miss_probability(clip[j, 2] - clip[j, 0], clip[j, 3] - clip[j, 1], noise)
        if noisy:
            edge[:] = raw[j]
            if noise.aspect_bias_frac > 0 and nb > 0:
                # View bias of bodies; golden-angle phases: unrelated errors for different
                # bodies. Pillars' edges take the same path with a scale of 1.
                scale = 1.0
                if mm[j] < nb:
                    scale += noise.aspect_bias_frac * math.sin(2 * aspect[ii[j], mm[j]]
                                                               + 2.399963 * gt[j])  # fmt: skip
                for e in range(2):
                    mid = 0.5 * (raw[j, e] + raw[j, e + 2])
                    hw = 0.5 * (raw[j, e + 2] - raw[j, e]) * scale
                    edge[e], edge[e + 2] = mid - hw, mid + hw
            for e in range(4):
                side = clip[j, e % 2 + 2] - clip[j, e % 2]
                sig = noise.edge_sigma_px + noise.edge_sigma_frac * side
                # A detector's box edge on the image border stays on it: only free edges move.
                free = edge[e] > 0.0 and edge[e] < hi[e]
                if measured:
                    out = cnn.edge_bias_px + cnn.edge_bias_frac * side
                    shift = new_z[j, e] * sig + (out if e >= 2 else -out)
                    eb[e] = min(max(edge[e] + (shift if free else 0.0), 0.0), hi[e])
                else:
                    eb[e] = min(max(edge[e] + (eps[j, e] * sig if free else 0.0), 0.0), hi[e])
            ok[j] = u_draw[j] >= p_miss and eb[2] - eb[0] > 0.5 and eb[3] - eb[1] > 0.5
        box[j, 0], box[j, 1] = 0.5 * (eb[0] + eb[2]), 0.5 * (eb[1] + eb[3])
        box[j, 2], box[j, 3] = eb[2] - eb[0], eb[3] - eb[1]
    if measured:
        for j in range(k):
            o, key = ii[j], keys[j]
            tracks.last[o, key] = tracks.call
            tracks.missed[o, key] = new_missed[j]
            for e in range(4):
                tracks.z[o, key, e] = new_z[j, e]
    sel = np.nonzero(ok)[0]
    return ii[sel], cc[sel], out_cls[sel], box[sel], gt[sel]


# Below this many observers per thread, handing observers to another thread costs more than
# it saves.
MIN_OBSERVERS_PER_THREAD = 24
