"""The local maps of all drones, one tick in three kernels (paper section II.C).

A tick walks the pipeline of :mod:`vgswarm.perception.localmap`: check the boxes
(:func:`validate_boxes`) -> move the stored objects by the drone's own motion and predict their
depth (:func:`propagate`, the Kalman prediction) -> range every box (:func:`range_boxes`, eq. 2
and 4 in :mod:`vgswarm.compiled.ranging`) -> drop an object's second view from a neighbouring
camera (:func:`deduplicate`) -> associate boxes to objects, by IoU within a camera then by
position (:func:`associate`, optimal assignment) -> Kalman-update the matched objects, start
new ones in free or evicted slots (:func:`update_tracks`) -> forget objects missed too long
(:func:`expire`). :func:`nearest` reads the confirmed objects out.

The optimal assignment is the shortest augmenting path algorithm of scipy's
``linear_sum_assignment`` (Crouse 2016), with the same order of columns, the same preference
for a free column on equal path costs and the same arithmetic, so that it picks the same
assignment on ties. The map draws no random numbers.

Storage: every drone's map is ``max_tracks`` slots of :data:`NCOL` floats (plus one empty slot
that stands in for "no object"), the columns named below; :func:`new_store` makes one.
"""

from __future__ import annotations

import functools
import math
from typing import NamedTuple

import numpy as np

from vgswarm.compiled import BlockRunner, jit, row_blocks
from vgswarm.compiled.calls import KernelCall
from vgswarm.compiled.ranging import (
    CLASS_OBSTACLE,
    CLASS_TARGET,
    N_CLASSES,
    Boxes,
    Measurements,
    RangerParams,
    fmax,
    fmin,
    measure_rows,
    pillar_width_distance,
    project,
)

# Columns of a slot: body-frame position (3), box [cx, cy, w, h] (4), depth filter [d, v, p00,
# p01, p11] (5; d is the depth), radius, class, camera, misses, hits, track id, ground truth id,
# live.
POS, BOX, KF = 0, 3, 7
D, RAD, CLS, CAM, LOST, HITS, ID, GT, ACT = 7, 12, 13, 14, 15, 16, 17, 18, 19
NCOL = 20
# Columns of a box's feature row: box (4), position (3), bearing (3), distance, class, camera,
# reliable, radius, truth, ranged from the foot, sin of half the width, edge azimuths (2),
# edges cut (2).
FBOX, FPOS, FBEAR = 0, 4, 7
FDIST, FCLS, FCAM, FREL, FRAD, FGT, FGROUND, FSIN = 10, 11, 12, 13, 14, 15, 16, 17
FAZ, FCUT, NF = 18, 20, 22
FORBIDDEN = 1e6
TWO_PI = 2 * np.pi
# Counters: the next track id, then the rejections by reason (REASONS).
C_NEXT_ID, C_REJECT = 0, 1
REASONS = ("not_finite", "non_positive_size", "outside_image", "bad_index")
# Below this many drones per thread, handing drones to another thread costs more than it saves
# (measured on 2 cores: nothing gained at 15 drones a thread, ~8 % of the step at 50).
_MIN_ROWS_PER_THREAD = 24


class MapParams(NamedTuple):
    """The local map's settings (:class:`vgswarm.perception.localmap.LocalMapConfig`) as the
    kernels read them; per-class tables indexed by class."""

    iou_min: float
    gate_abs: float
    gate_rel: float
    sigma: np.ndarray  # relative depth error of one frame
    unreliable: float  # its factor for unreliable boxes
    accel: np.ndarray  # unknown acceleration along the line of sight
    rate0: np.ndarray  # variance of the depth rate of a new object
    radius_gain: float
    border_tol: float
    across_m: float
    across_rel: float
    range_m: float
    range_rel: float
    evict: float
    min_radius: float
    u_overlap: float  # boxes reaching this far from the centre column may be in two cameras
    deg1: float
    lost_frames: int
    confirm: int
    filter_depth: bool


class Frame(NamedTuple):
    """One tick's detections: the input columns, and the rows kept (``src``, into the input,
    by drone: drone ``i``'s are ``first[i]:first[i + 1]``) with their clipped boxes."""

    drone: np.ndarray
    camera: np.ndarray
    cls: np.ndarray
    gt: np.ndarray
    src: np.ndarray
    box: np.ndarray
    first: np.ndarray
    max_k: int  # the most boxes of one drone (at least 2)


class Odometry(NamedTuple):
    """Each drone's own motion since the last frame, and what it needs of it."""

    velocity: np.ndarray  # (n, 3) body frame
    yaw_rate: np.ndarray  # (n,)
    dt: float
    prediction: np.ndarray  # (30,) kalman_prediction(dt)
    altitude: np.ndarray  # (n,) or a dummy
    has_altitude: bool
    tilt: np.ndarray  # (n, 3, 3) level-from-body rotations from the AHRS, or (0, 3, 3): level


class Features(NamedTuple):
    """Per kept box: its feature row, de-duplication keys and what the tick decided."""

    f: np.ndarray  # (m, NF)
    side: np.ndarray  # reach from the image centre column
    margin: np.ndarray  # distance from the border (+1e4 when reliable): the better view
    keep: np.ndarray  # not a second view of an object
    match: np.ndarray  # slot of the object the box updates (-1: none)


def new_store(n: int, max_tracks: int) -> np.ndarray:
    """Empty maps of ``n`` drones: ``(n, max_tracks + 1, NCOL)``; the extra slot's class (-2)
    matches no detection."""
    store = np.zeros((n, max_tracks + 1, NCOL))
    store[..., ID] = -1
    store[..., GT] = -1
    store[:, max_tracks, CLS] = -2
    return store


@functools.lru_cache(maxsize=16)
def kalman_prediction(dt: float) -> np.ndarray:
    """The depth filter's constant-velocity prediction over ``dt``, linear in the packed state
    ``x = [d, v, p00, p01, p11]``: ``x' = x A + q^2 [0, 0, dt^4/4, dt^3/2, dt^2]`` for white
    acceleration noise ``q``; ``A`` (5 x 5, row-major) then that vector."""
    a = np.eye(5)
    a[1, 0] = dt
    a[3, 2], a[4, 2] = 2 * dt, dt * dt
    a[4, 3] = dt
    return np.concatenate([a.ravel(), [0.0, 0.0, dt**4 / 4, dt**3 / 2, dt * dt]])


@jit
def _wrap(a):
    """Angles to [-pi, pi), as ``(a + pi) % (2 pi) - pi``; the remainder of a number already
    in [0, 2 pi) is that number, so the division is skipped there."""
    x = a + np.pi
    if 0.0 <= x < TWO_PI:
        return x - np.pi
    return x % TWO_PI - np.pi


@jit
def _gt(a, b):
    """``a > b`` with NaN above everything (NumPy's sort order)."""
    return a > b or (a != a and b == b)


@jit
def _stable_order(keys, n, order):
    """Stable ascending order of ``keys[:n]`` (NaN last) into ``order[:n]`` (insertion sort:
    a few dozen keys, mostly sorted)."""
    for q in range(n):
        order[q] = q
    for q in range(1, n):
        cur = order[q]
        p = q - 1
        while p >= 0 and _gt(keys[order[p]], keys[cur]):
            order[p + 1] = order[p]
            p -= 1
        order[p + 1] = cur


# -- input checks ----------------------------------------------------------------------------
@jit
def _clean_table(drone, cam, cls, box, n, rp):
    """Whether every box lies inside the image with valid indices, in drone order: such a
    table passes untouched."""
    for r in range(drone.shape[0]):
        h2, h3 = box[r, 2] * 0.5, box[r, 3] * 0.5
        if not (h2 > 0 and h3 > 0 and box[r, 0] - h2 >= 0 and box[r, 1] - h3 >= 0
                and box[r, 0] + h2 <= rp.width and box[r, 1] + h3 <= rp.height):  # fmt: skip
            return False
        if not (0 <= drone[r] < n and 0 <= cam[r] < rp.n_cameras and 0 <= cls[r] < N_CLASSES):
            return False
        if r > 0 and drone[r] < drone[r - 1]:
            return False
    return True


@jit
def _check_box(drone, cam, cls, box, r, n, rp, tol):
    """Why row ``r`` is rejected: its index into REASONS, or -1 (kept)."""
    b0, b1, b2, b3 = box[r, 0], box[r, 1], box[r, 2], box[r, 3]
    if not (math.isfinite(b0) and math.isfinite(b1) and math.isfinite(b2)
            and math.isfinite(b3)):  # fmt: skip
        return 0
    if not (b2 > 0 and b3 > 0):
        return 1
    x0, x1 = b0 - b2 / 2, b0 + b2 / 2
    y0, y1 = b1 - b3 / 2, b1 + b3 / 2
    if not (x0 >= -tol and y0 >= -tol and x1 <= rp.width + tol and y1 <= rp.height + tol):
        return 2
    if not (0 <= drone[r] < n and 0 <= cam[r] < rp.n_cameras and 0 <= cls[r] < N_CLASSES):
        return 3
    return -1


@jit
def _validate(drone, cam, cls, box, n, rp, tol, counters):
    """Rows kept (into the input, by drone) and their boxes, clipped to the image; each
    rejected row counted under its first reason, boxes clipped to nothing dropped."""
    m0 = drone.shape[0]
    if _clean_table(drone, cam, cls, box, n, rp):
        return np.arange(m0), box.copy(), m0
    unsorted = False
    for r in range(1, m0):
        unsorted |= drone[r] < drone[r - 1]
    order = np.argsort(drone, kind="mergesort") if unsorted else np.arange(m0)
    src = np.empty(m0, dtype=np.int64)
    out = np.empty((m0, 4))
    m = 0
    for q in range(m0):
        r = order[q]
        reason = _check_box(drone, cam, cls, box, r, n, rp, tol)
        if reason >= 0:
            counters[C_REJECT + reason] += 1
            continue
        b0, b1, b2, b3 = box[r, 0], box[r, 1], box[r, 2], box[r, 3]
        x0, x1 = fmin(fmax(b0 - b2 / 2, 0.0), rp.width), fmin(fmax(b0 + b2 / 2, 0.0), rp.width)
        y0, y1 = fmin(fmax(b1 - b3 / 2, 0.0), rp.height), fmin(fmax(b1 + b3 / 2, 0.0), rp.height)
        w, h = x1 - x0, y1 - y0
        if w > 0 and h > 0:
            src[m] = r
            out[m, 0], out[m, 1], out[m, 2], out[m, 3] = (x0 + x1) / 2, (y0 + y1) / 2, w, h
            m += 1
    return src, out, m


# -- own motion ------------------------------------------------------------------------------
@jit
def _moved_box(rp, rec, o, p):
    """Predict a stored box as its object moves from ``o`` to ``p`` (body frame): it shifts
    with the projection and scales with depth, so that IoU association survives the drone's
    own turns. Returns the new depth."""
    r = rp.body_to_cam[int(rec[CAM])]
    u_o, v_o = project(
        rp,
        r[0, 0] * o[0] + r[0, 1] * o[1] + r[0, 2] * o[2],
        r[1, 0] * o[0] + r[1, 1] * o[1] + r[1, 2] * o[2],
        r[2, 0] * o[0] + r[2, 1] * o[1] + r[2, 2] * o[2],
    )
    u_n, v_n = project(
        rp,
        r[0, 0] * p[0] + r[0, 1] * p[1] + r[0, 2] * p[2],
        r[1, 0] * p[0] + r[1, 1] * p[1] + r[1, 2] * p[2],
        r[2, 0] * p[0] + r[2, 1] * p[1] + r[2, 2] * p[2],
    )
    d_old = math.sqrt(o[0] * o[0] + o[1] * o[1] + o[2] * o[2])
    d_new = fmax(math.sqrt(p[0] * p[0] + p[1] * p[1] + p[2] * p[2]), 1e-6)
    rec[BOX] += u_n - u_o
    rec[BOX + 1] += v_n - v_o
    ratio = d_old / d_new
    rec[BOX + 2] *= ratio
    rec[BOX + 3] *= ratio
    return d_new


@jit
def kalman_predict(rec, pred, accel, kf):
    """The depth filter's prediction of one slot (``pred``: :func:`kalman_prediction`)."""
    q = accel * accel
    for j in range(5):
        acc = 0.0
        for k in range(5):
            acc += rec[KF + k] * pred[5 * k + j]
        kf[j] = acc + q * pred[25 + j]
    for j in range(5):
        rec[KF + j] = kf[j]


@jit
def propagate(store, odo, mp, rp, lo, hi, frame):
    """Move every live object of drones lo..hi-1 by the drone's own motion (a CCW turn of the
    body turns the objects' body-frame coordinates clockwise; pillars stay at eye level),
    predict its box and depth, and, on a ``frame`` tick, count a miss (undone when a box
    updates it). An object already missed coasts on the drone's motion alone: its range
    rate, last measured before the miss, is not carried on (a rate left by a swapped or
    lost track would walk the object into the drone)."""
    t_max = store.shape[1] - 1
    kf, o, p = np.empty(5), np.empty(3), np.empty(3)
    for i in range(lo, hi):
        dpsi = odo.yaw_rate[i] * odo.dt
        cs, sn = math.cos(dpsi), math.sin(dpsi)
        for t in range(t_max):
            rec = store[i, t]
            if not rec[ACT] > 0:
                continue
            o[0], o[1], o[2] = rec[POS], rec[POS + 1], rec[POS + 2]
            p0 = o[0] - odo.velocity[i, 0] * odo.dt
            p1 = o[1] - odo.velocity[i, 1] * odo.dt
            p2 = o[2] - odo.velocity[i, 2] * odo.dt
            p[0], p[1] = cs * p0 + sn * p1, cs * p1 - sn * p0
            p[2] = 0.0 if rec[CLS] == CLASS_OBSTACLE else p2
            d_new = _moved_box(rp, rec, o, p)
            rec[D] = d_new
            if rec[LOST] > 0:
                rec[KF + 1] = 0.0
            if odo.dt > 0:
                kalman_predict(rec, odo.prediction, mp.accel[int(rec[CLS])], kf)
            scale = fmax(rec[D], 0.05) / d_new
            rec[POS], rec[POS + 1], rec[POS + 2] = p[0] * scale, p[1] * scale, p[2] * scale
            if frame:
                rec[LOST] += 1.0


# -- de-duplication across cameras -------------------------------------------------------------
@jit
def _same_pillar(f, a, b, near, mp, nc):
    """Whether pillar boxes ``a``, ``b`` of two cameras show the same pillar. The cameras
    share one centre, so both see its tangent edges at the same body azimuths: each edge both
    boxes see uncut must agree (1 deg + a quarter of the narrower box), a left edge must not
    lie right of a right edge, and ranges of uncut boxes agree loosely (the foot is a box's
    most jittered edge). Without an edge in common, only a pillar cut by the facing borders of
    neighbouring cameras is matched, by the edge each sees."""
    step = (int(f[b, FCAM]) - int(f[a, FCAM])) % nc
    if not (step == 1 or step == nc - 1):
        return False
    oka0, oka1 = f[a, FCUT] <= 0, f[a, FCUT + 1] <= 0
    okb0, okb1 = f[b, FCUT] <= 0, f[b, FCUT + 1] <= 0
    both0, both1 = oka0 and okb0, oka1 and okb1
    facing = (step == 1 and not oka1 and not okb0 and oka0 and okb1) or (
        step == nc - 1 and not oka0 and not okb1 and oka1 and okb0)  # fmt: skip
    if not (both0 or both1 or facing):
        return False
    uncut = f[a, FREL] > 0 and f[b, FREL] > 0
    agree = abs(f[a, FDIST] - f[b, FDIST]) <= mp.gate_abs + 2 * mp.gate_rel * near
    if not (agree or not uncut):
        return False
    aza0, aza1, azb0, azb1 = f[a, FAZ], f[a, FAZ + 1], f[b, FAZ], f[b, FAZ + 1]
    ref = 0.5 * (aza0 + aza1)
    w_a = fmax(aza1 - aza0, 0.0) if (oka0 and oka1) else np.inf
    w_b = fmax(azb1 - azb0, 0.0) if (okb0 and okb1) else np.inf
    tol = mp.deg1 + 0.25 * fmin(w_a, w_b)
    rel_b0 = ref + _wrap(azb0 - ref)
    rel_b1 = ref + _wrap(azb1 - ref)
    edges_agree = (not both0 or abs(aza0 - rel_b0) <= tol) and (
        not both1 or abs(aza1 - rel_b1) <= tol)  # fmt: skip
    cross = (not oka0 or not okb1 or aza0 <= rel_b1 + tol) and (
        not okb0 or not oka1 or rel_b0 <= aza1 + tol)  # fmt: skip
    return edges_agree and cross


@jit
def _merge_edges(f, r, o0, o1, rp):
    """Kept pillar row ``r`` takes its cut edges 0 / 1 from the dropped rows ``o0`` / ``o1``
    (-1: none) that see them, and is ranged anew from its width when both are then known."""
    az0, az1 = f[r, FAZ], f[r, FAZ + 1]
    if o0 >= 0:
        mid = 0.5 * (az0 + az1)
        az0 = mid + _wrap(f[o0, FAZ] - mid)
    if o1 >= 0:
        mid = 0.5 * (az0 + az1)
        az1 = mid + _wrap(f[o1, FAZ + 1] - mid)
    still0 = f[r, FCUT] > 0 and o0 < 0
    still1 = f[r, FCUT + 1] > 0 and o1 < 0
    ok = az1 > az0 and not (still0 or still1)
    s = fmin(fmax(math.sin(0.5 * (az1 - az0)), 1e-3), 0.999)
    d = pillar_width_distance(rp, s)
    axis = 0.5 * (az0 + az1)
    f[r, FAZ], f[r, FAZ + 1] = az0, az1
    f[r, FCUT], f[r, FCUT + 1] = (1.0 if still0 else 0.0), (1.0 if still1 else 0.0)
    if ok:
        f[r, FREL] = 1.0
        f[r, FGROUND] = 0.0
        f[r, FSIN] = s
        f[r, FDIST] = d
        f[r, FRAD] = s * d
        bx, by = math.sin(axis), math.cos(axis)
        f[r, FBEAR], f[r, FBEAR + 1], f[r, FBEAR + 2] = bx, by, 0.0
        f[r, FPOS], f[r, FPOS + 1], f[r, FPOS + 2] = bx * d, by * d, 0.0 * d


@jit
def deduplicate(feat, lo, hi, mp, rp, ci, pillar_dup):
    """Which of one drone's boxes ``lo:hi`` to keep (``feat.keep``) when an object is seen by
    two cameras at once: only boxes reaching into a camera overlap can be; of two boxes of one
    object the one farther from the border is kept. Drones are one object when their positions
    agree (bearings at the nearer range when a box is unreliable), pillars when their edges do
    (:func:`_same_pillar`). ``ci`` and ``pillar_dup`` are work arrays of at least ``hi - lo``
    (rows and columns)."""
    f, side, margin, keep = feat.f, feat.side, feat.margin, feat.keep
    nc = rp.n_cameras
    nci = 0
    for r in range(lo, hi):
        if side[r] >= mp.u_overlap:
            ci[nci] = r
            nci += 1
    if nci < 2:
        return
    for a in range(nci):
        for b in range(nci):
            pillar_dup[a, b] = False
    any_pillar = False
    for a in range(nci):
        ra = ci[a]
        for b in range(a + 1, nci):
            rb = ci[b]
            if not (f[ra, FCLS] == f[rb, FCLS] and f[ra, FCLS] >= 0 and f[ra, FCAM] != f[rb, FCAM]):
                continue
            near = fmin(f[ra, FDIST], f[rb, FDIST])
            obs = f[ra, FCLS] == CLASS_OBSTACLE
            if obs:
                dup = _same_pillar(f, ra, rb, near, mp, nc)
            else:
                cut = f[ra, FREL] <= 0 or f[rb, FREL] <= 0
                ss = 0.0
                for k in range(3):
                    if cut:
                        dk = (f[ra, FBEAR + k] - f[rb, FBEAR + k]) * near
                    else:
                        dk = f[ra, FPOS + k] - f[rb, FPOS + k]
                    ss += dk * dk
                gate = mp.gate_abs + mp.gate_rel * near
                dup = ss <= gate * gate
            if dup:
                # The worse of each pair goes (on a tie the later one).
                if margin[rb] > margin[ra]:
                    keep[ra] = False
                else:
                    keep[rb] = False
                if obs:
                    pillar_dup[a, b] = pillar_dup[b, a] = True
                    any_pillar = True
    if not any_pillar:
        return
    for a in range(nci):
        r = ci[a]
        if not keep[r]:
            continue
        o0 = o1 = -1
        for b in range(nci):
            o = ci[b]
            if not pillar_dup[a, b] or keep[o]:
                continue
            # The first (lowest row) dropped duplicate that sees an edge this box lacks.
            if o0 < 0 and f[r, FCUT] > 0 and not f[o, FCUT] > 0:
                o0 = o
            if o1 < 0 and f[r, FCUT + 1] > 0 and not f[o, FCUT + 1] > 0:
                o1 = o
        if o0 >= 0 or o1 >= 0:
            _merge_edges(f, r, o0, o1, rp)


# -- assignment ------------------------------------------------------------------------------
@jit
def solve_assignment(cost):
    """``linear_sum_assignment(cost)`` as the column of each row (-1: none), by scipy's
    algorithm step for step (see the module docstring)."""
    nr0, nc0 = cost.shape
    transpose = nc0 < nr0
    if transpose:
        c = cost.T.copy()
        nr, nc = nc0, nr0
    else:
        c = cost.copy()
        nr, nc = nr0, nc0
    u = np.zeros(nr)
    v = np.zeros(nc)
    spc = np.empty(nc)
    path = np.full(nc, -1, dtype=np.int64)
    col4row = np.full(nr, -1, dtype=np.int64)
    row4col = np.full(nc, -1, dtype=np.int64)
    in_sr = np.zeros(nr, dtype=np.bool_)
    in_sc = np.zeros(nc, dtype=np.bool_)
    remaining = np.empty(nc, dtype=np.int64)
    for cur in range(nr):
        min_val = 0.0
        n_rem = nc
        for it in range(nc):
            remaining[it] = nc - it - 1  # reversed: a constant matrix gives the identity
        in_sr[:] = False
        in_sc[:] = False
        spc[:] = np.inf
        sink = -1
        i = cur
        while sink == -1:
            index = -1
            lowest = np.inf
            in_sr[i] = True
            for it in range(n_rem):
                j = remaining[it]
                r = min_val + c[i, j] - u[i] - v[j]
                if r < spc[j]:
                    path[j] = i
                    spc[j] = r
                # On equal costs a free column wins (it ends the path).
                if spc[j] < lowest or (spc[j] == lowest and row4col[j] == -1):
                    lowest = spc[j]
                    index = it
            min_val = lowest
            if min_val == np.inf:  # infeasible; cannot happen with finite costs
                return np.full(nr0, -1, dtype=np.int64)
            j = remaining[index]
            if row4col[j] == -1:
                sink = j
            else:
                i = row4col[j]
            in_sc[j] = True
            n_rem -= 1
            remaining[index] = remaining[n_rem]
        u[cur] += min_val
        for ii in range(nr):
            if in_sr[ii] and ii != cur:
                u[ii] += min_val - spc[col4row[ii]]
        for jj in range(nc):
            if in_sc[jj]:
                v[jj] -= min_val - spc[jj]
        j = sink
        while True:
            ii = path[j]
            row4col[j] = ii
            j, col4row[ii] = col4row[ii], j
            if ii == cur:
                break
    out = np.full(nr0, -1, dtype=np.int64)
    if transpose:
        for a in range(nr):
            out[col4row[a]] = a
    else:
        for a in range(nr):
            out[a] = col4row[a]
    return out


@jit
def assign(allowed, cost, nk, nt, col, taken, rows, cols):
    """Optimal one-to-one assignment of one drone's ``nk`` boxes to ``nt`` objects among the
    ``allowed`` pairs: ``col[:nk]`` the object of each box (-1: none), ``taken[:nt]`` which
    objects got one (``rows``, ``cols``: work arrays of at least ``nk`` / ``nt``). Boxes and
    objects that pair off one to one need no solver."""
    rows[:nk] = 0
    cols[:nt] = 0
    for k in range(nk):
        for t in range(nt):
            if allowed[k, t]:
                rows[k] += 1
                cols[t] += 1
    busy = False
    for k in range(nk):
        busy |= rows[k] > 1
    for t in range(nt):
        busy |= cols[t] > 1
    col[:nk] = -1
    taken[:nt] = False
    if not busy:
        for k in range(nk):
            for t in range(nt):
                if allowed[k, t]:
                    col[k] = t
                    taken[t] = True
        return
    r_idx = np.nonzero(rows[:nk] > 0)[0]
    c_idx = np.nonzero(cols[:nt] > 0)[0]
    sub = np.empty((r_idx.size, c_idx.size))
    for a in range(r_idx.size):
        for b in range(c_idx.size):
            k, t = r_idx[a], c_idx[b]
            sub[a, b] = cost[k, t] if allowed[k, t] else FORBIDDEN
    pick = solve_assignment(sub)
    for a in range(r_idx.size):
        b = pick[a]
        if b >= 0 and sub[a, b] < FORBIDDEN:
            col[r_idx[a]] = c_idx[b]
            taken[c_idx[b]] = True


class Pairs(NamedTuple):
    """One drone's box-object tables ``(K, T)`` and per-object columns, reused from drone to
    drone (K >= the boxes of a drone, T the slots)."""

    iou: np.ndarray
    cost: np.ndarray
    gap: np.ndarray  # position mismatch, 1 at the gate
    same: np.ndarray  # same class
    near: np.ndarray  # within the gate
    allowed: np.ndarray
    taken: np.ndarray  # (T,) objects matched
    objects: np.ndarray  # (17, T) the objects' columns the pairs read (see _gather_objects)
    slots: np.ndarray  # slot of each live object
    col: np.ndarray  # object of each box, first pass
    col2: np.ndarray  # second pass
    count_k: np.ndarray  # work of assign
    count_t: np.ndarray


@jit
def new_pairs(k, t):
    """Tables for drones of up to ``k`` boxes and ``t`` slots."""
    kt = max(k, t)
    b, i64 = np.bool_, np.int64
    return Pairs(np.empty((k, t)), np.empty((k, t)), np.empty((k, t)), np.empty((k, t), b),
                 np.empty((k, t), b), np.empty((k, t), b), np.empty(t, b), np.empty((17, t)),
                 np.empty(kt, i64), np.empty(kt, i64), np.empty(kt, i64), np.empty(kt, i64),
                 np.empty(kt, i64))  # fmt: skip


@jit
def _gather_objects(store, i, mp, pairs):
    """The live objects of drone ``i`` (their slots) and the columns the pairs read, gathered
    once (contiguous, and not reloaded for every box: writes to the pair tables could alias
    the store). Returns how many there are."""
    t_max = store.shape[1] - 1
    slots, ob = pairs.slots, pairs.objects
    na = 0
    for t in range(t_max):
        if store[i, t, ACT] > 0:
            slots[na] = t
            na += 1
    for q in range(na):
        tr = store[i, slots[q]]
        ob[6, q], ob[7, q] = tr[CLS], tr[CAM]
        ob[8, q] = mp.gate_abs + mp.gate_rel * tr[D]
        ob[9, q], ob[10, q], ob[11, q], ob[12, q] = tr[BOX], tr[BOX + 1], tr[BOX + 2], tr[BOX + 3]
        ob[13, q] = tr[BOX + 2] * tr[BOX + 3]
        ob[14, q], ob[15, q], ob[16, q] = tr[POS], tr[POS + 1], tr[POS + 2]
        # Only pillar boxes read what the pillar gates need, and only against pillars (same
        # class): the other objects skip the atan2 and asin.
        if tr[CLS] != CLASS_OBSTACLE:
            continue
        ob[0, q] = math.atan2(tr[POS], tr[POS + 1])
        ob[1, q] = fmax(tr[D], 1e-6)
        ob[2, q] = tr[RAD]
        ob[3, q] = mp.across_m + mp.across_rel * ob[1, q]
        ob[4, q] = mp.range_m + mp.range_rel * ob[1, q]
        ob[5, q] = math.asin(fmin(ob[2, q] / ob[1, q], 0.999))
    return na


@jit
def _pillar_gap(f, r, ob, q, az):
    """Mismatch of pillar box ``r`` and stored pillar ``q``, 1 at the gate. Across the line of
    sight a pillar's place is sharp (its tangent edges), along it loose (its range, from the
    most jittered box edge): the gates differ. A box ranged from its width alone is put where
    the stored radius puts it; a box cut by the border is compared by its uncut edge only, a
    tangent of the pillar."""
    az_t, d_t, r_t = ob[0, q], ob[1, q], ob[2, q]
    across_gate, along_gate, gam = ob[3, q], ob[4, q], ob[5, q]
    if f[r, FREL] <= 0:
        use_r = f[r, FCUT] > 0 and not f[r, FCUT + 1] > 0
        edge = f[r, FAZ + 1] if use_r else f[r, FAZ]
        pred = az_t + (gam if use_r else -gam)
        return d_t * abs(_wrap(edge - pred)) / across_gate
    if f[r, FGROUND] <= 0 and r_t > 0:
        d = r_t / fmax(f[r, FSIN], 1e-3)
    else:
        d = f[r, FDIST]
    along = abs(d - d_t) / along_gate
    if along > 1.0:
        return along  # beyond the gate whatever the bearing says
    across = d_t * abs(_wrap(az - az_t))
    return fmax(across / across_gate, along)


@jit
def _box_iou(f, r, ob, q):
    """IoU of box ``r`` and object ``q``'s predicted box; 0 where undefined."""
    fb0, fb1, fb2, fb3 = f[r, FBOX], f[r, FBOX + 1], f[r, FBOX + 2], f[r, FBOX + 3]
    ah2, ah3 = fb2 * 0.5, fb3 * 0.5
    bh2, bh3 = ob[11, q] * 0.5, ob[12, q] * 0.5
    lo0 = fmax(fb0 - ah2, ob[9, q] - bh2)
    lo1 = fmax(fb1 - ah3, ob[10, q] - bh3)
    hi0 = fmin(fb0 + ah2, ob[9, q] + bh2)
    hi1 = fmin(fb1 + ah3, ob[10, q] + bh3)
    inter = fmax(hi0 - lo0, 0.0) * fmax(hi1 - lo1, 0.0)
    v = inter / (fb2 * fb3 + ob[13, q] - inter)
    return v if v >= 0.0 else 0.0


@jit
def _iou_pairs(f, rows, nk, na, mp, pairs):
    """First-pass tables: IoU within a camera, and for pillars also the position gate (the
    boxes of a wall seen at a grazing angle overlap heavily; IoU alone swaps neighbours).
    Only boxes and objects of one class are compared: no pass pairs the others."""
    ob = pairs.objects
    for k in range(nk):
        r = rows[k]
        f_cls, f_cam = f[r, FCLS], f[r, FCAM]
        g_obs = f_cls == CLASS_OBSTACLE
        az = math.atan2(f[r, FBEAR], f[r, FBEAR + 1]) if g_obs else 0.0
        for q in range(na):
            pairs.iou[k, q] = 0.0
            pairs.gap[k, q] = np.inf
            pairs.same[k, q] = pairs.near[k, q] = pairs.allowed[k, q] = False
            if not f_cls == ob[6, q]:
                continue
            pairs.same[k, q] = True
            if f_cam == ob[7, q]:
                pairs.iou[k, q] = _box_iou(f, r, ob, q)
            if g_obs:
                pairs.gap[k, q] = _pillar_gap(f, r, ob, q, az)
                pairs.near[k, q] = pairs.gap[k, q] <= 1.0
                pairs.allowed[k, q] = pairs.iou[k, q] >= mp.iou_min and pairs.near[k, q]
            else:
                # Other classes' gaps are read by the second pass only (computed there).
                pairs.allowed[k, q] = pairs.iou[k, q] >= mp.iou_min
            pairs.cost[k, q] = 1.0 - pairs.iou[k, q]


@jit
def _position_pairs(f, rows, nk, na, pairs):
    """Second-pass tables: among boxes and objects the first pass left over, pairs of one
    class within the position gate (a move to another camera, or a reappearance). Returns
    whether there is any."""
    ob, col, taken = pairs.objects, pairs.col, pairs.taken
    for k in range(nk):
        r = rows[k]
        if col[k] >= 0 or f[r, FCLS] == CLASS_OBSTACLE:
            continue
        fp0, fp1, fp2 = f[r, FPOS], f[r, FPOS + 1], f[r, FPOS + 2]
        for q in range(na):
            if not pairs.same[k, q] or taken[q]:
                continue
            d0, d1, d2 = fp0 - ob[14, q], fp1 - ob[15, q], fp2 - ob[16, q]
            ss = 0.0
            ss += d0 * d0
            ss += d1 * d1
            ss += d2 * d2
            pairs.gap[k, q] = math.sqrt(ss) / ob[8, q]
            pairs.near[k, q] = pairs.gap[k, q] <= 1.0
    any_pos = False
    for k in range(nk):
        for q in range(na):
            pairs.allowed[k, q] = (pairs.same[k, q] and pairs.near[k, q] and col[k] < 0
                                   and not taken[q])  # fmt: skip
            any_pos |= pairs.allowed[k, q]
    return any_pos


@jit
def associate(store, i, feat, rows, nk, mp, pairs):
    """Associate drone ``i``'s kept boxes ``rows[:nk]`` to its stored objects: by optimal
    assignment on IoU within a camera, then among what is left on the position gap;
    ``feat.match[row]`` the slot of the object each box updates (-1: none)."""
    na = _gather_objects(store, i, mp, pairs)
    if na == 0 or nk == 0:
        return
    f, col = feat.f, pairs.col
    _iou_pairs(f, rows, nk, na, mp, pairs)
    assign(pairs.allowed, pairs.cost, nk, na, col, pairs.taken, pairs.count_k, pairs.count_t)
    if _position_pairs(f, rows, nk, na, pairs):
        assign(pairs.allowed, pairs.gap, nk, na, pairs.col2, pairs.taken, pairs.count_k,
               pairs.count_t)  # fmt: skip
        for k in range(nk):
            if col[k] < 0:
                col[k] = pairs.col2[k]
    for k in range(nk):
        if col[k] >= 0:
            feat.match[rows[k]] = pairs.slots[col[k]]


# -- writing ---------------------------------------------------------------------------------
@jit
def write_track(store, i, t, f, r, is_new, new_id, mp):
    """Box row ``r`` updates (or starts, ``is_new``) the object in slot ``t`` of drone ``i``:
    the Kalman update of its depth, its radius (pillars) and its record.

    A pillar seen through a cut box only turns its bearing: the uncut edge is a tangent of the
    pillar, whose radius and depth the map knows. A pillar whose foot is out of view is ranged
    from its width with the radius learnt while the foot was in view, and that range does not
    feed the radius back."""
    filter_depth = mp.filter_depth
    rec = store[i, t]
    cls = int(f[r, FCLS])
    is_obs = cls == CLASS_OBSTACLE
    rel = f[r, FREL] > 0
    z = f[r, FDIST]
    old_rad = rec[RAD]
    edge_only = known = False
    if is_obs:
        grounded = f[r, FGROUND] > 0
        edge_only = not rel and not is_new
        known = rel and not grounded and not is_new and old_rad > 0
        if known:
            z = old_rad / fmax(f[r, FSIN], 1e-3)
    infl = 1.0 if rel else mp.unreliable
    sd = mp.sigma[cls] * infl * z
    var = sd * sd
    d, v, p00, p01, p11 = rec[KF], rec[KF + 1], rec[KF + 2], rec[KF + 3], rec[KF + 4]
    if edge_only:
        k0 = d  # a pillar seen through a cut box keeps its depth filter
        k1, k2, k3, k4 = v, p00, p01, p11
    elif filter_depth and not is_new:
        s = p00 + var
        g0, g1 = p00 / s, p01 / s
        y = z - d
        k0, k1 = d + g0 * y, v + g1 * y
        k2, k3, k4 = (1 - g0) * p00, (1 - g0) * p01, p11 - g1 * p01
    else:
        k0, k1, k2, k3, k4 = z, 0.0, var, 0.0, mp.rate0[cls]
    b0, b1, b2 = f[r, FBEAR], f[r, FBEAR + 1], f[r, FBEAR + 2]
    if is_obs:
        if is_new or not filter_depth:
            gain = 1.0
        else:
            gain = mp.radius_gain if (rel and not known) else 0.0
        if edge_only:
            # The uncut edge is a tangent of the stored pillar.
            az = math.atan2(rec[POS], rec[POS + 1])
            gam = math.asin(fmin(old_rad / fmax(rec[D], 1e-6), 0.999))
            cut0, cut1 = f[r, FCUT] > 0, f[r, FCUT + 1] > 0
            if cut1 and not cut0:
                az = f[r, FAZ] + gam
            elif cut0 and not cut1:
                az = f[r, FAZ + 1] - gam
            b0, b1, b2 = math.sin(az), math.cos(az), 0.0
        radius = fmax((1 - gain) * old_rad + gain * f[r, FRAD], mp.min_radius)
    else:
        radius = 0.0
    scale = fmax(k0, 0.05)
    hits = 1.0 if is_new else rec[HITS] + 1.0
    track = float(new_id) if is_new else rec[ID]
    rec[POS], rec[POS + 1], rec[POS + 2] = b0 * scale, b1 * scale, b2 * scale
    for j in range(4):
        rec[BOX + j] = f[r, FBOX + j]
    rec[KF], rec[KF + 1], rec[KF + 2], rec[KF + 3], rec[KF + 4] = k0, k1, k2, k3, k4
    rec[RAD] = radius
    rec[CLS] = float(cls)
    rec[CAM] = f[r, FCAM]
    rec[LOST] = 0.0
    rec[HITS] = hits
    rec[ID] = track
    rec[GT] = f[r, FGT]
    rec[ACT] = 1.0


@jit
def drop_duplicate_pillars(store, i, mp, az, drop):
    """Forget drone ``i``'s pillars not seen this frame that lie within the gate of, and not
    nearer than, one that was: second records left behind when a range jump failed the
    association gate (``az``, ``drop``: work arrays of the slots)."""
    t_max = store.shape[1] - 1
    st = store[i]
    n_seen = n_stale = 0
    for a in range(t_max):
        if st[a, ACT] > 0 and st[a, CLS] == CLASS_OBSTACLE:
            az[a] = math.atan2(st[a, POS], st[a, POS + 1])
            if st[a, LOST] == 0:
                n_seen += 1
            elif st[a, LOST] > 0:
                n_stale += 1
    if n_seen == 0 or n_stale == 0:
        return
    drop[:] = False
    for a in range(t_max):
        if not (st[a, ACT] > 0 and st[a, CLS] == CLASS_OBSTACLE and st[a, LOST] == 0):
            continue
        da = st[a, D]
        across_gate = mp.across_m + mp.across_rel * da
        along_gate = mp.range_m + mp.range_rel * da
        for s in range(t_max):
            if not (st[s, ACT] > 0 and st[s, CLS] == CLASS_OBSTACLE and st[s, LOST] > 0):
                continue
            ds = st[s, D]
            if ds >= da and abs(ds - da) <= along_gate:
                if da * abs(_wrap(az[s] - az[a])) <= across_gate:
                    drop[s] = True
    for s in range(t_max):
        if drop[s]:
            st[s, ACT] = 0.0
            st[s, ID] = -1.0


# -- one tick --------------------------------------------------------------------------------
# A tick in three kernels: checks (all drones), then one call per block of drones
# (propagation, ranging, de-duplication and association: each drone's boxes and objects only,
# so blocks may run in threads), then the updates (all drones: new objects take ids in drone
# order, and room for them is decided for the whole swarm at once).
@jit
def validate_boxes(n, drone, cam, cls, box, mp, rp, counters):
    """Check a tick's detections (rejections counted in ``counters``).

    Returns ``(src, box, first, max_k)`` for a :class:`Frame`.
    """
    src, box_all, m = _validate(drone, cam, cls, box, n, rp, mp.border_tol, counters)
    first = np.zeros(n + 1, dtype=np.int64)
    for r in range(m):
        first[drone[src[r]] + 1] += 1
    for i in range(n):
        first[i + 1] += first[i]
    max_k = 2
    for i in range(n):
        max_k = max(max_k, first[i + 1] - first[i])
    return src[:m].copy(), box_all[:m].copy(), first, max_k


@jit
def range_boxes(frame, r0, r1, odo, rp, feat):
    """Range kept boxes r0..r1-1 (:func:`vgswarm.compiled.ranging.measure_rows`) into their
    feature rows, with their de-duplication keys."""
    m = r1 - r0
    boxes = Boxes(np.empty((m, 4)), np.empty(m, dtype=np.int64), np.empty(m, dtype=np.int64),
                  np.empty(m, dtype=np.int64))  # fmt: skip
    for k in range(m):
        for j in range(4):
            boxes.box[k, j] = frame.box[r0 + k, j]
        r = frame.src[r0 + k]
        boxes.cls[k] = frame.cls[r]
        boxes.camera[k] = frame.camera[r]
        boxes.drone[k] = frame.drone[r]
    out = Measurements(np.empty((m, 3)), np.empty(m), np.empty((m, 3)), np.empty(m, np.bool_),
                       np.empty(m), np.empty(m, np.bool_), np.empty(m), np.empty((m, 2)),
                       np.empty((m, 2), np.bool_))  # fmt: skip
    measure_rows(rp, boxes, odo.altitude, odo.has_altitude, odo.tilt, out)
    f, box = feat.f, boxes.box
    for k in range(m):
        r = r0 + k
        for j in range(4):
            f[r, FBOX + j] = box[k, j]
        for j in range(3):
            f[r, FPOS + j] = out.pos[k, j]
            f[r, FBEAR + j] = out.bearing[k, j]
        f[r, FDIST], f[r, FCLS], f[r, FCAM] = out.dist[k], boxes.cls[k], boxes.camera[k]
        f[r, FREL], f[r, FRAD], f[r, FGT] = out.reliable[k], out.radius[k], frame.gt[frame.src[r]]
        f[r, FGROUND], f[r, FSIN] = out.grounded[k], out.sin_half[k]
        f[r, FAZ], f[r, FAZ + 1] = out.edge_azimuth[k, 0], out.edge_azimuth[k, 1]
        f[r, FCUT], f[r, FCUT + 1] = out.edge_cut[k, 0], out.edge_cut[k, 1]
        side = abs(box[k, 0] - rp.cx) + box[k, 2] / 2
        feat.side[r] = side
        feat.margin[r] = fmin(rp.width / 2 - side, rp.cy - abs(box[k, 1] - rp.cy) - box[k, 3] / 2
                              ) + (1e4 if out.reliable[k] else 0.0)  # fmt: skip


@jit
def step_block(lo, hi, store, frame, odo, mp, rp, feat) -> bool:
    """Propagation, ranging, de-duplication and association of drones lo..hi-1. Returns
    whether every one of them has a free slot for each of its new objects."""
    propagate(store, odo, mp, rp, lo, hi, True)
    r0, r1 = frame.first[lo], frame.first[hi]
    if r1 == r0:
        return True  # no box: nothing new to make room for
    range_boxes(frame, r0, r1, odo, rp, feat)
    return match_boxes(lo, hi, store, frame, mp, rp, feat)


@jit
def match_boxes(lo, hi, store, frame, mp, rp, feat) -> bool:
    """De-duplication and association of drones lo..hi-1 (``feat.keep`` and ``feat.match``
    of their rows). Returns whether every one of them has a free slot for each of its new
    objects."""
    t_max = store.shape[1] - 1
    f, keep, match = feat.f, feat.keep, feat.match
    pairs = new_pairs(frame.max_k, t_max)
    pillar_dup = np.empty((frame.max_k, frame.max_k), dtype=np.bool_)
    ci = np.empty(frame.max_k, dtype=np.int64)
    rows = np.empty(frame.max_k, dtype=np.int64)
    room_all = True
    for i in range(lo, hi):
        lo_r, hi_r = frame.first[i], frame.first[i + 1]
        for r in range(lo_r, hi_r):
            keep[r] = True
            match[r] = -1
        deduplicate(feat, lo_r, hi_r, mp, rp, ci, pillar_dup)
        nk = 0
        for r in range(lo_r, hi_r):
            if keep[r]:
                rows[nk] = r
                nk += 1
        associate(store, i, feat, rows, nk, mp, pairs)
        n_new = 0
        for q in range(nk):
            r = rows[q]
            g_cut = f[r, FCLS] == CLASS_OBSTACLE and f[r, FREL] <= 0
            if f[r, FCLS] >= 0 and match[r] < 0 and not g_cut:
                n_new += 1
        n_free = 0
        for t in range(t_max):
            n_free += not store[i, t, ACT] > 0
        room_all &= n_new <= n_free
    return room_all


@jit
def _evict_slots(store, i, f, cand, nu, seen, mp, take_r, take_t):
    """Slots for drone ``i``'s new objects ``cand[:nu]`` in a full map: those of the farthest
    objects not seen this frame, nearest new objects first, each only if clearly farther
    (``evict``); targets are never pushed out by other classes. Returns how many."""
    t_max = store.shape[1] - 1
    key_u, order_u = np.empty(nu), np.empty(nu, dtype=np.int64)
    skey, neg, order_t = np.empty(t_max), np.empty(t_max), np.empty(t_max, dtype=np.int64)
    for q in range(nu):
        r = cand[q]
        key_u[q] = f[r, FDIST] - (1e4 if f[r, FCLS] == CLASS_TARGET else 0.0)
    _stable_order(key_u, nu, order_u)
    for t in range(t_max):
        if not store[i, t, ACT] > 0:
            skey[t] = np.inf
        elif seen[t]:
            skey[t] = -np.inf
        else:
            skey[t] = store[i, t, D] - (1e4 if store[i, t, CLS] == CLASS_TARGET else 0.0)
        neg[t] = -skey[t]
    _stable_order(neg, t_max, order_t)
    n_take = 0
    for q in range(min(nu, t_max)):
        t = order_t[q]
        if key_u[order_u[q]] + mp.evict < skey[t]:
            take_r[n_take], take_t[n_take] = cand[order_u[q]], t
            n_take += 1
    return n_take


@jit
def update_tracks(store, frame, feat, room_all, mp, counters):
    """Kalman-update the matched objects, start new ones (ids in drone order: free slots in
    order when every drone has room, else :func:`_evict_slots`), then drop duplicate pillar
    records."""
    n, t_max = store.shape[0], store.shape[1] - 1
    f, keep, match = feat.f, feat.keep, feat.match
    m = f.shape[0]
    cand = np.empty(m, dtype=np.int64)
    seen = np.empty(t_max, dtype=np.bool_)
    take_r, take_t = np.empty(m, dtype=np.int64), np.empty(m, dtype=np.int64)
    for i in range(n):
        lo, hi = frame.first[i], frame.first[i + 1]
        nu = 0
        seen[:] = False
        for r in range(lo, hi):
            if not keep[r]:
                continue
            if match[r] >= 0:
                seen[match[r]] = True
            elif not (f[r, FCLS] == CLASS_OBSTACLE and f[r, FREL] <= 0):
                # A pillar box cut by the border never starts an object.
                cand[nu] = r
                nu += 1
        n_take = 0
        if nu > 0 and room_all:
            t = 0
            for q in range(nu):
                while store[i, t, ACT] > 0:
                    t += 1
                take_r[n_take], take_t[n_take] = cand[q], t
                n_take += 1
                t += 1
        elif nu > 0:
            n_take = _evict_slots(store, i, f, cand, nu, seen, mp, take_r, take_t)
        for r in range(lo, hi):
            if keep[r] and match[r] >= 0:
                write_track(store, i, match[r], f, r, False, 0, mp)
        for q in range(n_take):
            write_track(store, i, take_t[q], f, take_r[q], True, counters[C_NEXT_ID], mp)
            counters[C_NEXT_ID] += 1
    az_w, drop_w = np.empty(t_max), np.empty(t_max, dtype=np.bool_)
    for i in range(n):
        drop_duplicate_pillars(store, i, mp, az_w, drop_w)


@jit
def expire(store, mp):
    """Forget objects missed for more than ``lost_frames`` frames, and tentative ones missed
    once."""
    for i in range(store.shape[0]):
        for t in range(store.shape[1] - 1):
            rec = store[i, t]
            if rec[ACT] > 0 and (rec[LOST] > mp.lost_frames or (rec[HITS] < mp.confirm
                                                                 and rec[LOST] > 0)):  # fmt: skip
                rec[ACT] = 0.0
                rec[ID] = -1.0


@jit
def begin_frame(store, det, mp, rp, counters):
    """The checks of a tick's detections ``det`` ``(drone, camera, cls, box, gt)``: the
    :class:`Frame` and its empty :class:`Features`."""
    drone, cam, cls, box, gt = det
    src, kept, first, max_k = validate_boxes(store.shape[0], drone, cam, cls, box, mp, rp,
                                             counters)  # fmt: skip
    m = src.shape[0]
    feat = Features(np.empty((m, NF)), np.empty(m), np.empty(m), np.empty(m, dtype=np.bool_),
                    np.empty(m, dtype=np.int64))  # fmt: skip
    return Frame(drone, cam, cls, gt, src, kept, first, max_k), feat


@jit
def end_frame(store, frame, feat, room_all, mp, counters):
    """The updates of every drone's map (:func:`update_tracks`), then :func:`expire`."""
    if frame.src.shape[0] > 0:
        update_tracks(store, frame, feat, room_all, mp, counters)
    expire(store, mp)


@jit
def step_frame(store, det, odo, mp, rp, counters):
    """:func:`begin_frame`, :func:`step_block` of every drone and :func:`end_frame` in one
    call."""
    frame, feat = begin_frame(store, det, mp, rp, counters)
    room_all = step_block(0, store.shape[0], store, frame, odo, mp, rp, feat)
    end_frame(store, frame, feat, room_all, mp, counters)


# Python's calls into this tick's kernels (see KernelCall)
_STEP_FRAME, _STEP_BLOCK = KernelCall(step_frame), KernelCall(step_block)
_BEGIN_FRAME, _END_FRAME = KernelCall(begin_frame), KernelCall(end_frame)


def step(store, det, odometry: Odometry, mp: MapParams, rp: RangerParams,
         runner: BlockRunner, counters: np.ndarray) -> None:  # fmt: skip
    """One tick of every drone's map in ``store``: detections ``det`` (a DetectionTable), the
    drones' own motion ``odometry``; ``counters`` holds the next track id and receives the
    rejections. One kernel call, or three where threads share the drones' blocks."""
    i64, c = np.int64, np.ascontiguousarray
    columns = (c(det.drone, i64), c(det.camera, i64), c(det.cls, i64),
               c(det.box, dtype=float).reshape(-1, 4), c(det.gt, i64))  # fmt: skip
    blocks = row_blocks(store.shape[0], runner.threads, _MIN_ROWS_PER_THREAD)
    if len(blocks) == 1:
        _STEP_FRAME(store, columns, odometry, mp, rp, counters)
        return
    frame, feat = _BEGIN_FRAME(store, columns, mp, rp, counters)
    room = all(runner.map(_STEP_BLOCK, [(lo, hi, store, frame, odometry, mp, rp, feat)
                                       for lo, hi in blocks]))  # fmt: skip
    _END_FRAME(store, frame, feat, room, mp, counters)


@jit
def coast(store, odometry, mp, rp):
    """A tick without a frame: every drone's objects move by its own motion only (no miss
    counted, nothing forgotten)."""
    propagate(store, odometry, mp, rp, 0, store.shape[0], False)


# -- read-out --------------------------------------------------------------------------------
@jit
def nearest_kernel(store, confirm, block_cls, block_k, pos, mask, rad):
    """:func:`nearest` into flat outputs: class block ``b`` holds ``(n, block_k[b], 3)``
    positions (``(n, block_k[b])`` masks and radii) after the blocks before it. One sort by
    (class, depth) per drone: each class's objects then sit together, nearest first."""
    n, t_max = store.shape[0], store.shape[1] - 1
    keys = np.empty(t_max)
    order = np.empty(t_max, dtype=np.int64)
    counts = np.zeros(N_CLASSES, dtype=np.int64)
    firsts = np.zeros(N_CLASSES, dtype=np.int64)
    for i in range(n):
        counts[:] = 0
        for t in range(t_max):
            rec = store[i, t]
            if rec[ACT] > 0 and rec[HITS] >= confirm:
                keys[t] = rec[CLS] * 1e6 + rec[D]
                for c in range(N_CLASSES):
                    if rec[CLS] == c:
                        counts[c] += 1
            else:
                keys[t] = np.inf
        _stable_order(keys, t_max, order)
        acc = 0
        for c in range(N_CLASSES):
            firsts[c] = acc
            acc += counts[c]
        off = 0
        for b in range(block_cls.size):
            c, k = block_cls[b], block_k[b]
            for j in range(k):
                at = order[min(firsts[c] + j, t_max - 1)]
                ok = j < counts[c]
                e = n * off + i * k + j
                mask[e] = ok
                rad[e] = store[i, at, RAD] if ok else 0.0
                for x in range(3):
                    pos[3 * e + x] = store[i, at, POS + x] if ok else 0.0
            off += k


_NEAREST_KERNEL = KernelCall(nearest_kernel)


def nearest(store, confirm: int, maxima: dict[int, int]) -> dict[int, tuple[np.ndarray, ...]]:
    """Up to ``maxima[c]`` nearest confirmed objects of each class ``c`` per drone: positions
    ``(n, k, 3)``, mask ``(n, k)`` and radii ``(n, k)`` (0 for drones)."""
    key = tuple(maxima.items())
    block_cls, block_k, total = _layout(key)
    n = store.shape[0]
    pos, mask, rad = np.empty(n * total * 3), np.empty(n * total, dtype=bool), np.empty(n * total)
    _NEAREST_KERNEL(store, float(confirm), block_cls, block_k, pos, mask, rad)
    out = {}
    off = 0
    for c, k in key:
        out[c] = (pos[3 * n * off : 3 * n * (off + k)].reshape(n, k, 3),
                  mask[n * off : n * (off + k)].reshape(n, k),
                  rad[n * off : n * (off + k)].reshape(n, k))  # fmt: skip
        off += k
    return out


@functools.lru_cache(maxsize=16)
def _layout(key: tuple[tuple[int, int], ...]) -> tuple[np.ndarray, np.ndarray, int]:
    return (np.array([c for c, _ in key], dtype=np.int64),
            np.array([k for _, k in key], dtype=np.int64), sum(k for _, k in key))  # fmt: skip
