"""Compiled geometry of the synthetic detector (:mod:`vgswarm.perception.synthetic`).

One kernel projects every body and pillar of a :class:`~vgswarm.perception.synthetic.Scene` into
every camera, trims the boxes the image border cuts, applies the occlusion rule and lists the
boxes kept; a second applies the detector noise to them. The random numbers (miss draws, edge
jitter, false positives) are drawn in NumPy between the two, with the same Generator calls in the
same order and sizes as :meth:`SyntheticDetector.detect`'s NumPy path, so that both paths consume
the same random streams.

The kernels follow the NumPy code step for step, with the same operations in the same order
(they differ only in the last bits of ``atan2``/``sin``/``tan``/``exp`` and of the 3 x 3 camera
rotations). The decisions that depend on how values from several arrays were batched in NumPy
are replicated too: the border trimming processes a border pair only when some outline of the
whole batch (all cut bodies, or all cut pillars) reaches beyond it, and the occlusion coverage
is always the dense pairwise sum that the NumPy path recomputes near the threshold (same terms,
padded to the largest camera group, summed in NumPy's pairwise order), so keep/drop decisions
agree also on exact ties.

Import this module only after ``check_kernels("compiled")`` accepted the choice: it needs Numba.
"""

from __future__ import annotations

import itertools
import math
from typing import TYPE_CHECKING

import numpy as np

from vgswarm.compiled import BlockRunner, jit, row_blocks
from vgswarm.compiled.summation import pairwise_sum
from vgswarm.perception import synthetic
from vgswarm.perception.camera import _THETA_LIMIT
from vgswarm.perception.synthetic import CLASS_OBSTACLE, CLASS_TARGET, DetectionTable, Scene

if TYPE_CHECKING:
    from vgswarm.perception.synthetic import BodyShapes, DetectorNoise, SyntheticDetector
    from vgswarm.sim.world import WorldView

# Lens codes of the kernels (camera.CameraModel.kind).
LENS_CODES: dict[str, int] = {"equidistant": 0, "pinhole": 1, "sine": 2}
# Slots of the float parameter vector of the geometry kernel.
_FX, _FY, _CX, _CY, _W, _H, _MAX_AZ, _LENS, _CORNER_RAY, _PIN_LIM, _PIN_COS2 = range(11)
_N_PARAMS = 11


@jit
def _lens(x, y, z, theta, prm):
    """Extended projection (CameraModel.project_extended) of one camera-frame ray whose
    angle off the axis ``theta = atan2(hypot(x, y), z)`` is given."""
    lens = prm[_LENS]
    rxy = math.sqrt(x * x + y * y)
    if lens == 0.0:
        rho = theta
    elif lens == 1.0:
        lim = prm[_PIN_LIM]
        t_in = min(theta, lim)
        rho = math.tan(t_in) + (theta - t_in) / prm[_PIN_COS2]
    else:
        half_pi = math.pi / 2
        rho = math.sin(min(theta, half_pi)) + max(theta - half_pi, 0.0)
    if rxy <= 1e-12 * abs(z) and z < 0:
        # straight behind the camera: any direction; +x lands outside the image
        x = 1.0
        rxy = 1.0
    scale = rho / max(rxy, 1e-300)
    return prm[_CX] + prm[_FX] * scale * x, prm[_CY] + prm[_FY] * scale * y


@jit
def _lens_f_theta(x, y, z, theta, cx, cy, fx, fy):
    """:func:`_lens` of the f-theta lens (``rho = theta``), the same operations without
    branches."""
    rxy = math.sqrt(x * x + y * y)
    behind = (rxy <= 1e-12 * abs(z)) & (z < 0)
    x = 1.0 if behind else x
    rxy = 1.0 if behind else rxy
    scale = theta / max(rxy, 1e-300)
    return cx + fx * scale * x, cy + fy * scale * y


@jit
def _project(x, y, z, prm):
    """Extended projection (CameraModel.project_extended) of one camera-frame ray."""
    return _lens(x, y, z, math.atan2(math.sqrt(x * x + y * y), z), prm)


@jit
def _rotate(px, py, pz, rot, c):
    """Body-frame point in camera ``c``'s frame: ``p @ rot[c]`` (rot = body_to_cam^T)."""
    return (
        px * rot[c, 0, 0] + py * rot[c, 1, 0] + pz * rot[c, 2, 0],
        px * rot[c, 0, 1] + py * rot[c, 1, 1] + pz * rot[c, 2, 1],
        px * rot[c, 0, 2] + py * rot[c, 1, 2] + pz * rot[c, 2, 2],
    )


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
def _outline_box(pix, k, w, h, beyond_u, beyond_v, corners_seen, out):
    """border.visible_outline_box for one closed outline ``pix[:k]``; the flags say whether
    any outline of the NumPy batch reached beyond a border pair (NumPy then processes it for
    all outlines). Writes ``out[:4]``; returns whether any part is inside."""
    lo_u, lo_v, hi_u, hi_v = np.inf, np.inf, -np.inf, -np.inf
    for q in range(k):
        u, v = pix[q, 0], pix[q, 1]
        if u >= 0.0 and u <= w and v >= 0.0 and v <= h:
            lo_u, hi_u = min(lo_u, u), max(hi_u, u)
            lo_v, hi_v = min(lo_v, v), max(hi_v, v)
    size = (w, h)
    for axis in range(2):
        if (axis == 0 and not beyond_u) or (axis == 1 and not beyond_v):
            continue
        other = 1 - axis
        do_corners = corners_seen and axis == 1 and beyond_u
        on0 = False
        on1 = False
        cnt00 = 0  # crossings of line 0 (v = 0) left of u = 0, ... (u index, line index)
        cnt01 = 0
        cnt10 = 0
        cnt11 = 0
        lo_o, hi_o = np.inf, -np.inf
        for q in range(k):
            q1 = q + 1 if q + 1 < k else 0
            a_ax, a_ot = pix[q, axis], pix[q, other]
            d_ax = pix[q1, axis] - a_ax
            d_ot = pix[q1, other] - a_ot
            for li in range(2):
                line = 0.0 if li == 0 else size[axis]
                t = (line - a_ax) / d_ax
                at = a_ot + t * d_ot
                if t >= 0.0 and t <= 1.0 and at >= 0.0 and at <= size[other]:
                    lo_o, hi_o = min(lo_o, at), max(hi_o, at)
                    if li == 0:
                        on0 = True
                    else:
                        on1 = True
                if do_corners:
                    above = a_ax > line
                    if above != ((a_ax + d_ax) > line):
                        if at < 0.0:
                            if li == 0:
                                cnt00 += 1
                            else:
                                cnt01 += 1
                        if at < w:
                            if li == 0:
                                cnt10 += 1
                            else:
                                cnt11 += 1
        lo_a, hi_a = np.inf, -np.inf
        if on0:
            lo_a, hi_a = min(lo_a, 0.0), max(hi_a, 0.0)
        if on1:
            lo_a, hi_a = min(lo_a, size[axis]), max(hi_a, size[axis])
        if axis == 0:
            lo_v, hi_v = min(lo_v, lo_o), max(hi_v, hi_o)
            lo_u, hi_u = min(lo_u, lo_a), max(hi_u, hi_a)
        else:
            lo_u, hi_u = min(lo_u, lo_o), max(hi_u, hi_o)
            lo_v, hi_v = min(lo_v, lo_a), max(hi_v, hi_a)
        if do_corners:
            # corners (0, 0), (0, h), (w, 0), (w, h): inside on an odd count
            for corner, cnt in enumerate((cnt00, cnt01, cnt10, cnt11)):
                if cnt % 2 == 1:
                    cu = 0.0 if corner < 2 else w
                    cv = 0.0 if corner % 2 == 0 else h
                    lo_u, hi_u = min(lo_u, cu), max(hi_u, cu)
                    lo_v, hi_v = min(lo_v, cv), max(hi_v, cv)
    if math.isfinite(lo_u):
        out[0], out[1], out[2], out[3] = lo_u, lo_v, hi_u, hi_v
        return True
    out[0] = out[1] = out[2] = out[3] = 0.0
    return False


@jit
def _put_ray(out, s, x, y, z, rot, c):
    """Body-frame point ``(x, y, z)`` in camera ``c``'s frame into column ``s`` of ``out``
    (rows ``_BUF_X`` ..., and atan2's first argument ``hypot(x, y)`` in ``_BUF_THETA``)."""
    xc, yc, zc = _rotate(x, y, z, rot, c)
    out[_BUF_X, s], out[_BUF_Y, s], out[_BUF_Z, s] = xc, yc, zc
    out[_BUF_THETA, s] = math.sqrt(xc * xc + yc * yc)


@jit
def _body_outline(basis, i, b, dense, rot, c, out, s0):
    """Camera-frame points (:func:`_put_ray`) of a body's dense silhouette outline in camera
    ``c``, from column ``s0`` of ``out``; returns their count."""
    k = dense.shape[1]
    for q in range(k):
        cs, sn = dense[0, q], dense[1, q]
        x = basis[i, b, 0, 0] + cs * basis[i, b, 1, 0] + sn * basis[i, b, 2, 0]
        y = basis[i, b, 0, 1] + cs * basis[i, b, 1, 1] + sn * basis[i, b, 2, 1]
        z = basis[i, b, 0, 2] + cs * basis[i, b, 1, 2] + sn * basis[i, b, 2, 2]
        _put_ray(out, s0 + q, x, y, z, rot, c)
    return k


@jit
def _rim_point(px, py, r, tx, ty, nx, ny, cs, sn, z, rot, c, out, s):
    """The rim point at angle ``psi`` (``cs, sn = cos, sin psi``) and height ``z`` of a
    pillar seen from the origin, in camera ``c``'s frame into column ``s`` of ``out``."""
    x = px + r * (cs * tx + sn * nx)
    y = py + r * (cs * ty + sn * ny)
    _put_ray(out, s, x, y, z, rot, c)


@jit
def _pillar_outline(pil, line_s, arc_in, rot, c, out, s0, elev, z_up):
    """Camera-frame points (:func:`_put_ray`) of synthetic._pillar_outline of pillar ``pil``
    in camera ``c``, from column ``s0`` of ``out``; returns their count."""
    px, py, r, z0, z1 = pil[0], pil[1], pil[2], pil[3], pil[4]
    d = max(math.hypot(px, py), 1e-9)
    cos_g = min(r / d, 1.0)
    g = math.acos(cos_g)
    tx, ty = -px / d, -py / d
    nx, ny = ty, -tx
    hor = math.sqrt(max(d * d - r * r, 1e-18))
    nl = line_s.shape[0]
    na = arc_in.shape[0]
    e0, e1 = math.atan2(z0, hor), math.atan2(z1, hor)
    near = 0
    for q in range(nl):
        elev[q] = e0 + line_s[q] * (e1 - e0)
        if abs(elev[q]) < abs(elev[near]):
            near = q
    elev[near] = min(max(0.0, e0), e1)
    for q in range(nl):
        z_up[q] = hor * math.tan(elev[q])
    k = s0
    cos_p, sin_p = math.cos(g), math.sin(g)
    cos_m, sin_m = math.cos(-g), math.sin(-g)
    for q in range(nl):
        _rim_point(px, py, r, tx, ty, nx, ny, cos_p, sin_p, z_up[q], rot, c, out, k)
        k += 1
    for q in range(na):
        if z1 > 0:
            psi = g - 2 * g * arc_in[q]
        else:
            psi = g + (2 * np.pi - 2 * g) * arc_in[q]
        _rim_point(px, py, r, tx, ty, nx, ny, math.cos(psi), math.sin(psi), z1, rot, c, out,
                   k)  # fmt: skip
        k += 1
    for q in range(nl):
        _rim_point(px, py, r, tx, ty, nx, ny, cos_m, sin_m, z_up[nl - 1 - q], rot, c, out,
                   k)  # fmt: skip
        k += 1
    for q in range(na):
        if z0 < 0:
            psi = -g + 2 * g * arc_in[q]
        else:
            psi = -g - (2 * np.pi - 2 * g) * arc_in[q]
        _rim_point(px, py, r, tx, ty, nx, ny, math.cos(psi), math.sin(psi), z0, rot, c, out,
                   k)  # fmt: skip
        k += 1
    return k - s0


@jit
def _cut_outline(i, c, mo, nb, basis, pillars, dense, line_s, arc_in, rot, out, s0, elev,
                 z_up):  # fmt: skip
    if mo < nb:
        return _body_outline(basis, i, mo, dense, rot, c, out, s0)
    return _pillar_outline(pillars[i, mo - nb], line_s, arc_in, rot, c, out, s0, elev, z_up)


@jit
def _dense_coverage(grp, cnt, s, terms, slots):
    """The NumPy path's dense coverage of group box ``s``: the overlaps of the nearer boxes
    in object order, padded with zeros to ``slots``, summed in NumPy's pairwise order."""
    b0, b1, b2, b3, di = grp[s, 0], grp[s, 1], grp[s, 2], grp[s, 3], grp[s, 4]
    for t in range(slots):
        terms[t] = 0.0
    for t in range(cnt):
        if grp[t, 4] < di:
            iw = min(b2, grp[t, 2]) - max(b0, grp[t, 0])
            ih = min(b3, grp[t, 3]) - max(b1, grp[t, 1])
            terms[t] = max(iw, 0.0) * max(ih, 0.0)
    return pairwise_sum(terms, 0, slots)


@jit
def occlusion_free(box, present, depth, fraction):
    """SyntheticDetector._occlusion_free: False where the nearer present boxes of the same
    (observer, camera) cover ``fraction`` of a present box ``box (n, C, M, 4)``
    (:func:`occlusion_free_listed` of every present box)."""
    n, nc, m = present.shape
    listed = np.empty((n * nc * m, 3), dtype=np.int64)
    n_listed = 0
    for i in range(n):
        for c in range(nc):
            for mo in range(m):
                if present[i, c, mo]:
                    listed[n_listed, 0], listed[n_listed, 1], listed[n_listed, 2] = i, c, mo
                    n_listed += 1
    slots, n_present = present_slots(present, listed, n_listed)
    return occlusion_free_listed(box, present, depth, fraction, listed, n_listed, slots,
                                 n_present)  # fmt: skip


@jit
def present_slots(present, listed, n_listed):
    """The most present boxes of one (observer, camera) among the listed slots (sorted by
    observer and camera), the length the NumPy path pads every group's dense sums to; and
    the number of present boxes."""
    slots = n_present = 0
    j = 0
    while j < n_listed:
        i, c = listed[j, 0], listed[j, 1]
        cnt = 0
        while j < n_listed and listed[j, 0] == i and listed[j, 1] == c:
            cnt += present[i, c, listed[j, 2]]
            j += 1
        slots = max(slots, cnt)
        n_present += cnt
    return slots, n_present


@jit
def occlusion_free_listed(box, present, depth, fraction, listed, n_listed, slots, n_present):
    """:func:`occlusion_free` with the (observer, camera, object) slots to look at listed in
    that order, every present one among them (the detector's candidates): the boxes of the
    other slots are never read. ``slots``, ``n_present``: :func:`present_slots` of the
    whole scene, which may list more groups than this call.

    The decision is the one the dense sum the NumPy path takes near the threshold gives
    (:func:`_dense_coverage`), so decisions agree even on exact ties. That sum is taken only
    near the threshold: elsewhere the overlaps are found by a sweep over the group's boxes
    sorted by left edge (a pair that does not overlap horizontally adds nothing) and summed
    in another order, which changes a sum of c non-negative terms by under ``2 c eps`` of
    it, so it lies on the same side of the threshold."""
    n, nc, m = present.shape
    free = np.ones((n, nc, m), dtype=np.bool_)
    if n_present < 2:  # as the NumPy path: nothing to compare
        return free
    members = np.empty(m, dtype=np.int64)
    left = np.empty(m)
    grp = np.empty((m, 5))  # the group's boxes (u0, v0, u1, v1) and depths, in object order
    covered = np.empty(m)
    terms = np.zeros(slots)
    j = 0
    while j < n_listed:
        i, c = listed[j, 0], listed[j, 1]
        cnt = 0
        finite = True
        while j < n_listed and listed[j, 0] == i and listed[j, 1] == c:
            mo = listed[j, 2]
            j += 1
            if present[i, c, mo]:
                members[cnt] = mo
                for e in range(4):
                    grp[cnt, e] = box[i, c, mo, e]
                    finite &= math.isfinite(grp[cnt, e])
                grp[cnt, 4] = depth[i, mo]
                finite &= not math.isnan(grp[cnt, 4])
                covered[cnt] = 0.0
                cnt += 1
        if not finite:  # the sweep's order needs numbers: the dense sums
            for s in range(cnt):
                area = (grp[s, 2] - grp[s, 0]) * (grp[s, 3] - grp[s, 1])
                limit = fraction * max(area, 1e-300)
                free[i, c, members[s]] = _dense_coverage(grp, cnt, s, terms, slots) < limit
            continue
        # the group by left edge, ties in object order (any stable sort gives this order)
        for s in range(cnt):
            left[s] = grp[s, 0]
        order = np.argsort(left[:cnt], kind="mergesort")
        for p in range(cnt):
            a = order[p]
            a0, a1, a2, a3, da = grp[a, 0], grp[a, 1], grp[a, 2], grp[a, 3], grp[a, 4]
            for q in range(p + 1, cnt):
                b = order[q]
                if not grp[b, 0] < a2:
                    break  # this box and all after it start right of a's end
                db = grp[b, 4]
                if da == db:
                    continue
                iw = min(a2, grp[b, 2]) - max(a0, grp[b, 0])
                ih = min(a3, grp[b, 3]) - max(a1, grp[b, 1])
                inter = max(iw, 0.0) * max(ih, 0.0)
                if da < db:
                    covered[b] += inter
                else:
                    covered[a] += inter
        for s in range(cnt):
            area = (grp[s, 2] - grp[s, 0]) * (grp[s, 3] - grp[s, 1])
            limit = fraction * max(area, 1e-300)
            cov = covered[s]
            if abs(cov - limit) <= 1e-9 * max(cov, limit):
                cov = _dense_coverage(grp, cnt, s, terms, slots)
            free[i, c, members[s]] = cov < limit
    return free


# Rows of the sample buffer between the two phases of detect_geometry: each projected
# silhouette sample's camera-frame x, y (slid into view for pillars), z, then atan2's first
# argument hypot(x, y) that the NumPy pass overwrites with the angle off the axis, and the
# pillar samples' flags (_SLIDE_*).
_BUF_X, _BUF_Y, _BUF_Z, _BUF_THETA, _BUF_FLAG = range(5)
BUFFER_ROWS = 5
# Pillar-sample flags: within the vertical field (not slid), slid to the top border, slid to
# the bottom border, beyond the top border table's azimuth on a lens whose corners see.
_SLIDE_CLEAR, _SLIDE_UP, _SLIDE_DOWN, _SLIDE_BEYOND = 1, 2, 4, 8


@jit
def prepare_samples(
    rel_pos, size, height, mask, pillars, pillar_mask, prm, rot, mount, samples, top, buf,
):  # fmt: skip
    """Phase A of :func:`detect_geometry`: each object's silhouette, depth and the cameras
    it may appear in, then the camera-frame samples of those (observer, camera, object)
    candidates in ``buf`` (rows ``_BUF_*``, candidate ``k``'s samples at ``k * K ...``),
    with ``atan2``'s arguments of their projection in rows ``_BUF_THETA`` and ``_BUF_Z``.

    ``buf`` must hold ``n * C * M * K`` samples. Returns ``(depth, basis, candidates,
    n_candidates)``."""
    n, nb = rel_pos.shape[0], rel_pos.shape[1]
    npil = pillars.shape[1]
    m = nb + npil
    nc = rot.shape[0]
    ks = samples.shape[1]
    corner_ray = prm[_CORNER_RAY] != 0.0
    top_az, top_tan = top[0], top[1]
    top_last = top_az[top_az.shape[0] - 1]
    # |y| under this tangent times max(|x|, |z|) lies below the top border's tangent times
    # hypot(x, z) at any azimuth, with a margin far above rounding
    clear_tan = np.inf
    for t in range(top_tan.shape[0]):
        clear_tan = min(clear_tan, top_tan[t])
    clear_tan *= 0.999

    # -- per observer: each object's silhouette samples, depth, angular half-width and
    # visibility, then its samples in the cameras it may appear in (one observer at a time,
    # so that its samples are still in cache)
    pts = np.empty((m, 3, ks))  # of the current observer: x, y, z rows, samples contiguous
    depth = np.empty((n, m))
    half = np.empty(m)
    exists = np.zeros(m, dtype=np.bool_)
    bearing = np.empty(m)  # azimuth of the centre, clockwise from the nose
    basis = np.empty((n, nb, 3, 3))  # o, e1, e2 of the bodies' silhouette circles
    cand = np.empty((n * nc * m, 3), dtype=np.int64)
    n_cand = 0
    for i in range(n):
        for b in range(nb):
            cx_, cy_, cz_ = rel_pos[i, b, 0], rel_pos[i, b, 1], rel_pos[i, b, 2]
            sa = max(size[i, b] * 0.5, 1e-6)
            sb = max(height[i, b] * 0.5, 1e-6)
            qx, qy, qz = -cx_ / sa, -cy_ / sa, -cz_ / sb
            qqx, qqy, qqz = qx * qx, qy * qy, qz * qz
            l2 = qqx + qqy + qqz
            outside = l2 > 1.0 + 1e-9
            inv_l2 = 1.0 / max(l2, 1.0 + 1e-9)
            rho = math.sqrt(1.0 - inv_l2)
            hxy = math.sqrt(qqx + qqy)
            flat = hxy < 1e-9
            inv_h = 1.0 / (1.0 if flat else hxy)
            u1x = 1.0 if flat else -qy * inv_h
            u1y = 0.0 if flat else qx * inv_h
            sq = math.sqrt(inv_l2)
            nx_, ny_, nz_ = qx * sq, qy * sq, qz * sq
            ox = cx_ + sa * qx * inv_l2
            oy = cy_ + sa * qy * inv_l2
            oz = cz_ + sb * qz * inv_l2
            ra = rho * sa
            e1x, e1y, e1z = ra * u1x, ra * u1y, 0.0
            ra_nz = ra * nz_
            e2x, e2y = -ra_nz * u1y, ra_nz * u1x
            e2z = (rho * sb) * (nx_ * u1y - ny_ * u1x)
            basis[i, b, 0, 0], basis[i, b, 0, 1], basis[i, b, 0, 2] = ox, oy, oz
            basis[i, b, 1, 0], basis[i, b, 1, 1], basis[i, b, 1, 2] = e1x, e1y, e1z
            basis[i, b, 2, 0], basis[i, b, 2, 1], basis[i, b, 2, 2] = e2x, e2y, e2z
            for q in range(ks):
                cs, sn = samples[0, q], samples[1, q]
                pts[b, 0, q] = ox + cs * e1x + sn * e2x
                pts[b, 1, q] = oy + cs * e1y + sn * e2y
                pts[b, 2, q] = oz + cs * e1z + sn * e2z
            dist = math.sqrt(cx_ * cx_ + cy_ * cy_ + cz_ * cz_)
            depth[i, b] = dist
            half[b] = math.asin(min(size[i, b] * 0.5 / max(dist, 1e-9), 1.0))
            exists[b] = mask[i, b] and outside
            bearing[b] = math.atan2(cx_, cy_)
        for p in range(npil):
            mo = nb + p
            px, py, r = pillars[i, p, 0], pillars[i, p, 1], pillars[i, p, 2]
            z0, z1 = pillars[i, p, 3], pillars[i, p, 4]
            d = max(math.sqrt(px * px + py * py), 1e-9)
            p_out = d > r * (1 + 1e-9) and z1 > z0
            cos_g = min(r / d, 1.0)
            sin_g = math.sqrt(1.0 - cos_g * cos_g)
            tx, ty = -px / d, -py / d
            ox, oy = px + r * cos_g * tx, py + r * cos_g * ty
            ax, ay = r * sin_g * ty, -r * sin_g * tx
            wx, wy = r * (1 - cos_g) * tx, r * (1 - cos_g) * ty
            z_eye = min(max(0.0, z0), z1)
            for q in range(ks):
                ca, cc_ = samples[2, q], samples[4, q]
                pts[mo, 0, q] = ox + ca * ax + cc_ * wx
                pts[mo, 1, q] = oy + ca * ay + cc_ * wy
                code = samples[3, q]
                pts[mo, 2, q] = z0 if code == 0.0 else (z_eye if code == 1.0 else z1)
            depth[i, mo] = math.hypot(px, py) - r
            half[mo] = math.asin(cos_g)
            exists[mo] = pillar_mask[i, p] and p_out
            bearing[mo] = math.atan2(px, py)

        for c in range(nc):
            r00, r01, r02 = rot[c, 0, 0], rot[c, 0, 1], rot[c, 0, 2]
            r10, r11, r12 = rot[c, 1, 0], rot[c, 1, 1], rot[c, 1, 2]
            r20, r21, r22 = rot[c, 2, 0], rot[c, 2, 1], rot[c, 2, 2]
            for mo in range(m):
                if not exists[mo]:
                    continue
                off = _azimuth_offset(bearing[mo] - mount[c])
                if not off <= prm[_MAX_AZ] + half[mo] + 0.02:
                    continue
                cand[n_cand, 0], cand[n_cand, 1], cand[n_cand, 2] = i, c, mo
                s0 = n_cand * ks
                n_cand += 1
                if mo < nb:
                    # _rotate with the rotation in registers (the stores to buf might alias
                    # rot as far as the compiler knows), into slices indexed from 0
                    # (rows of contiguous samples that the compiler vectorises; no flags,
                    # project_candidates reads them for pillars only)
                    pxs, pys, pzs = pts[mo, 0], pts[mo, 1], pts[mo, 2]
                    bx, by = buf[_BUF_X, s0 : s0 + ks], buf[_BUF_Y, s0 : s0 + ks]
                    bz, bt = buf[_BUF_Z, s0 : s0 + ks], buf[_BUF_THETA, s0 : s0 + ks]
                    for q in range(ks):
                        px, py, pz = pxs[q], pys[q], pzs[q]
                        x = px * r00 + py * r10 + pz * r20
                        y = px * r01 + py * r11 + pz * r21
                        z = px * r02 + py * r12 + pz * r22
                        bx[q], by[q], bz[q] = x, y, z
                        bt[q] = math.sqrt(x * x + y * y)
                    continue
                # Consecutive pillar samples on one vertical line share x and z exactly (the
                # rotations leave z out of them): its azimuth and slide limit are computed
                # once, and only where needed.
                line_x, line_z, az, lim = np.nan, np.nan, 0.0, 0.0
                az_known = lim_known = False
                for q in range(ks):
                    x, y, z = _rotate(pts[mo, 0, q], pts[mo, 1, q], pts[mo, 2, q],
                                      rot, c)  # fmt: skip
                    if not (x == line_x and z == line_z):
                        line_x, line_z = x, z
                        az_known = lim_known = False
                    if abs(y) <= clear_tan * max(abs(x), abs(z)):
                        # within the vertical field at any azimuth (|y| < lim): the slide
                        # leaves the sample where it is
                        flag = _SLIDE_CLEAR
                    else:
                        # slide the sample along its vertical line into the vertical field
                        if not az_known:
                            az, az_known = abs(math.atan2(x, z)), True
                        if not lim_known:
                            lim = math.hypot(x, z) * _interp(az, top_az, top_tan)
                            lim_known = True
                        side = az <= top_last
                        flag = 0
                        if side:
                            if y < -lim:
                                flag |= _SLIDE_UP
                            if y > lim:
                                flag |= _SLIDE_DOWN
                            y = min(max(y, -lim), lim)
                        elif corner_ray:
                            flag |= _SLIDE_BEYOND
                    s = s0 + q
                    buf[_BUF_X, s], buf[_BUF_Y, s], buf[_BUF_Z, s] = x, y, z
                    buf[_BUF_THETA, s] = math.sqrt(x * x + y * y)
                    buf[_BUF_FLAG, s] = float(flag)
    return depth, basis, cand, n_cand


@jit
def project_candidates(buf, cand, n_cand, ks, basis, pillars, prm, rot, top, dense, line_s,
                       arc_in, obuf, raw, seen):  # fmt: skip
    """Phase B of :func:`detect_geometry`: the candidates' sample boxes from
    :func:`prepare_samples`' samples and their angles off the axis, projected as
    :func:`_lens` does, into ``raw (n, C, M, 4)`` and ``seen (n, C, M)`` (zeros where no
    candidate is); the cut ones listed, with the camera-frame points of their dense outlines
    in ``obuf`` (rows as ``buf``'s; grown when too small).

    Returns ``(cut, n_cut, outline_start, obuf)``: cut box ``j``'s outline takes columns
    ``outline_start[j]`` to ``outline_start[j + 1]`` of ``obuf``."""
    nb = basis.shape[1]
    w, h = prm[_W], prm[_H]
    cx, cy, fx, fy = prm[_CX], prm[_CY], prm[_FX], prm[_FY]
    f_theta = prm[_LENS] == 0.0
    corner_ray = prm[_CORNER_RAY] != 0.0
    top_az = top[0]
    top_last = top_az[top_az.shape[0] - 1]
    longest = max(dense.shape[1], 2 * (line_s.shape[0] + arc_in.shape[0]))
    elev = np.empty(line_s.shape[0])
    z_up = np.empty(line_s.shape[0])
    cut = np.empty((n_cand, 3), dtype=np.int64)  # at most every candidate is cut
    outline_start = np.empty(n_cand + 1, dtype=np.int64)
    outline_start[0] = 0
    n_cut = 0
    used = n_cand * ks
    # Row views indexed by the (non-negative) loop counters: no wrap-around checks, and the
    # samples are projected right where they are read instead of in a pass of their own
    xs, ys, zs = buf[_BUF_X, :used], buf[_BUF_Y, :used], buf[_BUF_Z, :used]
    ts, flags = buf[_BUF_THETA, :used], buf[_BUF_FLAG, :used]
    for j in range(n_cand):
        i, c, mo = cand[j, 0], cand[j, 1], cand[j, 2]
        s0 = j * ks
        is_body = mo < nb
        u0, v0, u1, v1 = np.inf, np.inf, -np.inf, -np.inf
        inside = False
        if is_body:
            # the common case in a loop without branches
            for q in range(ks):
                s = s0 + q
                if f_theta:
                    u, v = _lens_f_theta(xs[s], ys[s], zs[s], ts[s], cx, cy, fx, fy)
                else:
                    u, v = _lens(xs[s], ys[s], zs[s], ts[s], prm)
                u0, v0 = min(u0, u), min(v0, v)
                u1, v1 = max(u1, u), max(v1, v)
                inside |= (u >= 0) & (u <= w) & (v >= 0) & (v <= h)
        else:
            line_x, line_z, az = np.nan, np.nan, 0.0
            for q in range(ks):
                s = s0 + q
                x, z = xs[s], zs[s]
                if f_theta:
                    u, v = _lens_f_theta(x, ys[s], z, ts[s], cx, cy, fx, fy)
                else:
                    u, v = _lens(x, ys[s], z, ts[s], prm)
                flag = int(flags[s])
                if flag == _SLIDE_CLEAR:
                    if corner_ray and (v < 0.0 or v > h):
                        if not (x == line_x and z == line_z):
                            line_x, line_z = x, z
                            az = abs(math.atan2(x, z))
                        if not az <= top_last:
                            if x > 0:
                                u = max(u, w)
                            elif x < 0:
                                u = min(u, 0.0)
                else:
                    # A sample slid to the border lies on it: snap it there exactly
                    if flag & _SLIDE_UP:
                        v = 0.0
                    if flag & _SLIDE_DOWN:
                        v = h
                    if flag & _SLIDE_BEYOND and (v < 0.0 or v > h):
                        if x > 0:
                            u = max(u, w)
                        elif x < 0:
                            u = min(u, 0.0)
                u0, v0 = min(u0, u), min(v0, v)
                u1, v1 = max(u1, u), max(v1, v)
                inside |= (u >= 0) & (u <= w) & (v >= 0) & (v <= h)
        raw[i, c, mo, 0], raw[i, c, mo, 1] = u0, v0
        raw[i, c, mo, 2], raw[i, c, mo, 3] = u1, v1
        seen[i, c, mo] = inside
        cut_side = u0 < 0.0 or u1 > w
        if inside and (cut_side or (is_body and (v0 < 0.0 or v1 > h))):
            cut[n_cut, 0], cut[n_cut, 1], cut[n_cut, 2] = i, c, mo
            n_cut += 1
    # The cut boxes' outlines in a loop of their own, which keeps the rare outline code out
    # of the loop above
    for j in range(n_cut):
        i, c, mo = cut[j, 0], cut[j, 1], cut[j, 2]
        s0 = outline_start[j]
        if s0 + longest > obuf.shape[1]:
            grown = np.empty((obuf.shape[0], 2 * (s0 + longest)))
            grown[:, :s0] = obuf[:, :s0]
            obuf = grown
        k = _cut_outline(i, c, mo, nb, basis, pillars, dense, line_s, arc_in, rot, obuf, s0,
                         elev, z_up)  # fmt: skip
        outline_start[j + 1] = s0 + k
    return cut, n_cut, outline_start, obuf


@jit
def finish_boxes(raw, seen, cand, n_cand, cut, n_cut, outline_start, obuf, depth, nb, cls, gt,
                 pillar_gt, prm, min_box_px, occlusion_fraction):  # fmt: skip
    """Phase C of :func:`detect_geometry`: :func:`trim_boxes`, then :func:`keep_boxes` of all
    candidates."""
    clipped, present, slots, n_present = trim_boxes(raw, seen, cand, n_cand, cut, n_cut,
                                                    outline_start, obuf, nb, prm)  # fmt: skip
    return keep_boxes(0, n_cand, raw, clipped, present, depth, cand, slots, n_present, nb, cls,
                      gt, pillar_gt, min_box_px, occlusion_fraction)  # fmt: skip


@jit
def trim_boxes(raw, seen, cand, n_cand, cut, n_cut, outline_start, obuf, nb, prm):
    """The cut boxes trimmed to their outlines in view (``obuf`` with the outline points'
    angles off the axis), every box clipped to the image, and the present ones.

    Only the candidates ``cand[:n_cand]`` (in (observer, camera, object) order) can be seen:
    the other slots of ``raw`` and ``seen`` are zeros and False, and are not looked at.
    Returns ``(clipped, present, slots, n_present)``: the clipped boxes (set at candidates
    only), which are present, and :func:`present_slots`."""
    n, nc, m = seen.shape
    w, h = prm[_W], prm[_H]
    corner_ray = prm[_CORNER_RAY] != 0.0
    n_points = outline_start[n_cut]
    pix = np.empty((n_points, 2))  # the outlines' pixels
    beyond = np.zeros((2, 2), dtype=np.bool_)  # (body, pillar) batch x (u, v)
    for j in range(n_cut):
        batch = 0 if cut[j, 2] < nb else 1
        for s in range(outline_start[j], outline_start[j + 1]):
            u, v = _lens(obuf[_BUF_X, s], obuf[_BUF_Y, s], obuf[_BUF_Z, s],
                         obuf[_BUF_THETA, s], prm)  # fmt: skip
            pix[s, 0], pix[s, 1] = u, v
            if u < 0.0 or u > w:
                beyond[batch, 0] = True
            if v < 0.0 or v > h:
                beyond[batch, 1] = True

    # -- clip to the image; trim the cut boxes to the part of the object in view
    clipped = np.empty((n, nc, m, 4))
    hi = (w, h, w, h)
    for j in range(n_cand):
        i, c, mo = cand[j, 0], cand[j, 1], cand[j, 2]
        for e in range(4):
            clipped[i, c, mo, e] = min(max(raw[i, c, mo, e], 0.0), hi[e])
    vis = np.empty(4)
    for j in range(n_cut):
        i, c, mo = cut[j, 0], cut[j, 1], cut[j, 2]
        batch = 0 if mo < nb else 1
        s0, s1 = outline_start[j], outline_start[j + 1]
        ok = _outline_box(pix[s0:s1], s1 - s0, w, h, beyond[batch, 0], beyond[batch, 1],
                          corner_ray, vis)  # fmt: skip
        seen[i, c, mo] = ok
        for e in range(4):
            if vis[e] > 0.0 and vis[e] < hi[e]:
                raw[i, c, mo, e] = vis[e]
            clipped[i, c, mo, e] = vis[e]

    # -- present boxes
    present = np.zeros((n, nc, m), dtype=np.bool_)
    for j in range(n_cand):
        i, c, mo = cand[j, 0], cand[j, 1], cand[j, 2]
        bw = clipped[i, c, mo, 2] - clipped[i, c, mo, 0]
        bh = clipped[i, c, mo, 3] - clipped[i, c, mo, 1]
        present[i, c, mo] = seen[i, c, mo] and bw > 0 and bh > 0
    slots, n_present = present_slots(present, cand, n_cand)
    return clipped, present, slots, n_present


@jit
def keep_boxes(lo, hi, raw, clipped, present, depth, cand, slots, n_present, nb, cls, gt,
               pillar_gt, min_box_px, occlusion_fraction):  # fmt: skip
    """The minimum size and the occlusion rule for candidates lo..hi-1 (whole observers), and
    the boxes kept: ``(observer, camera, object, class, truth, clipped box, unclipped box)``
    in candidate order."""
    n, nc, m = present.shape
    listed = cand[lo:hi]
    if m > 1:
        free = occlusion_free_listed(clipped, present, depth, occlusion_fraction, listed,
                                     hi - lo, slots, n_present)  # fmt: skip
    else:
        free = np.ones((n, nc, m), dtype=np.bool_)
    out_i = np.empty(hi - lo, dtype=np.int64)
    out_c = np.empty(hi - lo, dtype=np.int64)
    out_m = np.empty(hi - lo, dtype=np.int64)
    n_keep = 0
    for j in range(hi - lo):
        i, c, mo = listed[j, 0], listed[j, 1], listed[j, 2]
        bw = clipped[i, c, mo, 2] - clipped[i, c, mo, 0]
        bh = clipped[i, c, mo, 3] - clipped[i, c, mo, 1]
        if present[i, c, mo] and bw >= min_box_px and bh >= min_box_px and free[i, c, mo]:
            out_i[n_keep], out_c[n_keep], out_m[n_keep] = i, c, mo
            n_keep += 1

    kept_cls = np.empty(n_keep, dtype=np.int64)
    kept_gt = np.empty(n_keep, dtype=np.int64)
    kept_clip = np.empty((n_keep, 4))
    kept_raw = np.empty((n_keep, 4))
    for j in range(n_keep):
        i, c, mo = out_i[j], out_c[j], out_m[j]
        if mo < nb:
            kept_cls[j], kept_gt[j] = cls[i, mo], gt[i, mo]
        else:
            kept_cls[j], kept_gt[j] = CLASS_OBSTACLE, pillar_gt[i, mo - nb]
        for e in range(4):
            kept_clip[j, e] = clipped[i, c, mo, e]
            kept_raw[j, e] = raw[i, c, mo, e]
    return (out_i[:n_keep].copy(), out_c[:n_keep].copy(), out_m[:n_keep].copy(), kept_cls,
            kept_gt, kept_clip, kept_raw)  # fmt: skip


@jit
def _scalar_atan2(rows, used):
    """``rows[_BUF_THETA] = atan2(rows[_BUF_THETA], rows[_BUF_Z])`` over the first ``used``
    columns, by the C library."""
    for s in range(used):
        rows[_BUF_THETA, s] = math.atan2(rows[_BUF_THETA, s], rows[_BUF_Z, s])


@jit
def _geometry_scalar_atan2(
    rel_pos, size, height, mask, cls, gt, pillars, pillar_mask, pillar_gt,
    prm, rot, mount, samples, top, dense, line_s, arc_in, min_box_px, occlusion_fraction,
    buf, obuf,
):  # fmt: skip
    """:func:`detect_geometry`'s phases in one call, with the C library's atan2 in between
    (for small scenes, where the calls cost more than the scalar atan2s)."""
    ks = samples.shape[1]
    depth, basis, cand, n_cand = prepare_samples(
        rel_pos, size, height, mask, pillars, pillar_mask, prm, rot, mount, samples, top, buf
    )
    _scalar_atan2(buf, n_cand * ks)
    n, m = rel_pos.shape[0], rel_pos.shape[1] + pillars.shape[1]
    raw = np.zeros((n, rot.shape[0], m, 4))
    seen = np.zeros((n, rot.shape[0], m), dtype=np.bool_)
    cut, n_cut, start, obuf = project_candidates(
        buf, cand, n_cand, ks, basis, pillars, prm, rot, top, dense, line_s, arc_in, obuf, raw,
        seen,
    )  # fmt: skip
    _scalar_atan2(obuf, start[n_cut])
    kept = finish_boxes(raw, seen, cand, n_cand, cut, n_cut, start, obuf, depth,
                        rel_pos.shape[1], cls, gt, pillar_gt, prm, min_box_px,
                        occlusion_fraction)  # fmt: skip
    return kept, obuf


# detect_geometry takes the C library's atan2 inside one kernel call up to this many
# (observer, camera, object) samples, NumPy's in passes between three calls beyond.
SCALAR_ATAN2_MAX_SAMPLES = 1024
# Below this many observers per thread, handing observers to another thread costs more than
# it saves (measured on 2 cores: 15 observers a thread made the projections 40 % slower, 30
# and 50 a thread 5-15 % faster).
MIN_OBSERVERS_PER_THREAD = 24


class GeometryWork:
    """Work arrays of :func:`detect_geometry`, kept from call to call (allocating and first
    touching them each tick would cost more than filling them)."""

    def __init__(self) -> None:
        self.samples = np.empty((BUFFER_ROWS, 0))
        self.outlines = np.empty((BUFFER_ROWS, 256))

        self._others: list[GeometryWork] = []

    def sample_buffer(self, need: int) -> np.ndarray:
        """The sample buffer, grown to at least ``need`` columns."""
        if self.samples.shape[1] < need:
            self.samples = np.empty((BUFFER_ROWS, need))
        return self.samples

    def per_block(self, blocks: int) -> list[GeometryWork]:
        """This one and work arrays of its own for each further block (thread)."""
        while len(self._others) < blocks - 1:
            self._others.append(GeometryWork())
        return [self, *self._others[: blocks - 1]]


def _numpy_atan2(rows: np.ndarray, used: int) -> None:
    if used:
        theta = rows[_BUF_THETA, :used]
        np.arctan2(theta, rows[_BUF_Z, :used], out=theta)


def detect_geometry(
    rel_pos, size, height, mask, cls, gt, pillars, pillar_mask, pillar_gt,
    prm, rot, mount, samples, top, dense, line_s, arc_in, min_box_px, occlusion_fraction,
    work: GeometryWork | None = None, numpy_atan2: bool | None = None,
    runner: BlockRunner | None = None,
):  # fmt: skip
    """The boxes a noise-free detector keeps, in the NumPy path's order (observer, camera,
    object: bodies then pillars).

    ``prm``: camera parameters (slots ``_FX`` ...); ``rot`` ``(C, 3, 3)``: body to camera,
    transposed; ``mount`` ``(C,)`` camera azimuths; ``samples`` ``(5, K)``: the silhouette
    sample coefficients (ellipsoid cos, sin; pillar across, height code, towards); ``top``
    ``(2, T)``: top border azimuth and tangent table; ``dense`` ``(2, 32)``: cos, sin of
    the cut-body outline; ``line_s``, ``arc_in``: pillar-outline parameters; ``work``: the
    work arrays to reuse (new ones when None).

    Every projected point's angle off the camera axis, ``atan2(hypot(x, y), z)``, is taken
    between the kernels (:func:`prepare_samples`, :func:`project_candidates`, then
    :func:`trim_boxes` and :func:`keep_boxes`) in one NumPy pass over all silhouette samples
    and one over all cut-box outline points (a pass of each per block of observers):
    NumPy's vectorised ``arctan2`` costs a fraction of the scalar one, and the projected
    points then equal the NumPy path's bit for bit (same operations in the same order
    otherwise). ``numpy_atan2`` False (default: False up to ``SCALAR_ATAN2_MAX_SAMPLES``
    samples) runs the kernels in one call with the C library's atan2 instead, which is
    faster for a few samples. ``runner`` shares the projections, the occlusion and the
    choice of the boxes kept among its threads, blocks of observers each (the trimming
    decides for all observers at once); the result is the same for any number of threads.

    Returns ``(observer, camera, object, class, truth, clipped box, unclipped box)`` of the
    kept boxes, boxes as edges ``[u0, v0, u1, v1]``; the unclipped box has the edges that
    the border trimming moved into view in their new place.
    """
    work = GeometryWork() if work is None else work
    ks = samples.shape[1]
    n, m, nc = rel_pos.shape[0], rel_pos.shape[1] + pillars.shape[1], rot.shape[0]
    need = n * nc * m * ks
    if numpy_atan2 is None:
        numpy_atan2 = need > SCALAR_ATAN2_MAX_SAMPLES
    if not numpy_atan2:
        kept, work.outlines = _geometry_scalar_atan2(
            rel_pos, size, height, mask, cls, gt, pillars, pillar_mask, pillar_gt, prm, rot,
            mount, samples, top, dense, line_s, arc_in, min_box_px, occlusion_fraction,
            work.sample_buffer(need), work.outlines,
        )  # fmt: skip
        return kept
    runner = BlockRunner(1, "detector") if runner is None else runner
    blocks = row_blocks(n, runner.threads, MIN_OBSERVERS_PER_THREAD)
    raw, seen = np.zeros((n, nc, m, 4)), np.zeros((n, nc, m), dtype=bool)
    depth = np.empty((n, m))
    jobs = [
        (lo, hi, block_work, raw, seen, depth, rel_pos, size, height, mask, pillars,
         pillar_mask, prm, rot, mount, samples, top, dense, line_s, arc_in)
        for (lo, hi), block_work in zip(blocks, work.per_block(len(blocks)), strict=True)
    ]  # fmt: skip
    parts = runner.map(_project_block, jobs)
    if len(parts) == 1:
        cand, cut, start, outlines = parts[0]
    else:  # the blocks' lists in observer order, as one block lists them
        cand = np.concatenate([p[0] for p in parts])
        cut = np.concatenate([p[1] for p in parts])
        ends = np.cumsum([0] + [int(p[2][-1]) for p in parts])
        start = np.concatenate([p[2][:-1] + e for p, e in zip(parts, ends, strict=False)]
                               + [ends[-1:]])  # fmt: skip
        outlines = np.concatenate([p[3][:, : int(p[2][-1])] for p in parts], axis=1)
    # trimming decides for all observers at once; the occlusion and the boxes kept go by block
    clipped, present, slots, n_present = trim_boxes(
        raw, seen, cand, cand.shape[0], cut, cut.shape[0], start, outlines, rel_pos.shape[1], prm
    )
    firsts = np.cumsum([0] + [p[0].shape[0] for p in parts])
    kept = runner.map(keep_boxes, [
        (lo, hi, raw, clipped, present, depth, cand, slots, n_present, rel_pos.shape[1], cls,
         gt, pillar_gt, min_box_px, occlusion_fraction)
        for lo, hi in itertools.pairwise(firsts.tolist())
    ])  # fmt: skip
    if len(kept) == 1:
        return kept[0]
    return tuple(np.concatenate(columns) for columns in zip(*kept, strict=True))


def _project_block(
    lo, hi, work, raw, seen, depth, rel_pos, size, height, mask, pillars, pillar_mask, prm, rot,
    mount, samples, top, dense, line_s, arc_in,
):  # fmt: skip
    """Phases A and B of :func:`detect_geometry` for observers lo..hi-1, with NumPy's
    ``arctan2`` passes; writes their rows of ``raw``, ``seen`` and ``depth``. Returns their
    candidates and cut boxes (observer numbers of the whole scene), the outlines' starts and
    the outlines."""
    ks = samples.shape[1]
    need = (hi - lo) * rot.shape[0] * (rel_pos.shape[1] + pillars.shape[1]) * ks
    buf = work.sample_buffer(need)
    block_pillars = pillars[lo:hi]
    block_depth, basis, cand, n_cand = prepare_samples(
        rel_pos[lo:hi], size[lo:hi], height[lo:hi], mask[lo:hi], block_pillars,
        pillar_mask[lo:hi], prm, rot, mount, samples, top, buf,
    )  # fmt: skip
    _numpy_atan2(buf, n_cand * ks)
    cut, n_cut, start, work.outlines = project_candidates(
        buf, cand, n_cand, ks, basis, block_pillars, prm, rot, top, dense, line_s, arc_in,
        work.outlines, raw[lo:hi], seen[lo:hi],
    )  # fmt: skip
    _numpy_atan2(work.outlines, int(start[n_cut]))
    depth[lo:hi] = block_depth
    cand, cut = cand[:n_cand], cut[:n_cut]
    if lo:
        cand[:, 0] += lo
        cut[:, 0] += lo
    return cand, cut, start[: n_cut + 1], work.outlines


@jit
def apply_noise(ii, cc, mm, cls, gt, clip, raw, u_draw, eps, aspect, nb, noise, hi, exact):
    """The detection table's columns (observer, camera, class, box ``[cx, cy, w, h]``, truth)
    of the kept boxes ``clip`` after the noise, less those missed or shrunk to nothing;
    ``raw`` are their unclipped boxes, ``mm`` their objects. ``noise``: edge sigma px, edge
    sigma fraction, aspect bias, miss floor, miss half px, miss width px; ``u_draw`` ``(K,)``
    and ``eps`` ``(K, 4)`` are the NumPy path's draws (unused when ``exact``)."""
    k = ii.shape[0]
    sig_px, sig_frac, bias_frac = noise[0], noise[1], noise[2]
    floor, half_px, width_px = noise[3], noise[4], noise[5]
    box = np.empty((k, 4))
    ok = np.ones(k, dtype=np.bool_)
    eb = np.empty(4)
    edge = np.empty(4)
    n_ok = 0
    for j in range(k):
        if exact:
            for e in range(4):
                eb[e] = clip[j, e]
        else:
            bw = clip[j, 2] - clip[j, 0]
            bh = clip[j, 3] - clip[j, 1]
            if half_px > 0:
                z = (half_px - math.sqrt(bw * bh)) / width_px
                p_miss = floor + (1 - floor) / (1 + math.exp(-min(max(z, -50.0), 50.0)))
            else:
                p_miss = floor
            for e in range(4):
                edge[e] = raw[j, e]
            if bias_frac > 0 and nb > 0:
                mo = mm[j]
                mb = min(mo, nb - 1)
                bias = bias_frac * math.sin(2 * aspect[ii[j], mb] + 2.399963 * mb)
                scale = 1.0 + bias if mo < nb else 1.0
                for e in range(2):
                    mid = 0.5 * (raw[j, e] + raw[j, e + 2])
                    hw = 0.5 * (raw[j, e + 2] - raw[j, e]) * scale
                    edge[e], edge[e + 2] = mid - hw, mid + hw
            for e in range(4):
                sig = sig_px + sig_frac * (clip[j, e % 2 + 2] - clip[j, e % 2])
                free = edge[e] > 0.0 and edge[e] < hi[e]
                moved = edge[e] + (eps[j, e] * sig if free else 0.0)
                eb[e] = min(max(moved, 0.0), hi[e])
            ok[j] = u_draw[j] >= p_miss and eb[2] - eb[0] > 0.5 and eb[3] - eb[1] > 0.5
        if ok[j]:
            box[n_ok, 0] = 0.5 * (eb[0] + eb[2])
            box[n_ok, 1] = 0.5 * (eb[1] + eb[3])
            box[n_ok, 2] = eb[2] - eb[0]
            box[n_ok, 3] = eb[3] - eb[1]
            n_ok += 1
    sel = np.nonzero(ok)[0]
    return ii[sel], cc[sel], cls[sel], box[:n_ok].copy(), gt[sel]


@jit
def scene_arrays(pos, yaw, observers, kind, size, visible, obstacles, target_ratio, captor_ratio):
    """The arrays of synthetic.scene_from_world's Scene (same formulas, same order): what
    each of ``observers`` (body indices, NumPy's negative indexing allowed) faces."""
    n, b, p = observers.shape[0], pos.shape[0], obstacles.shape[0]
    obs = np.empty(n, dtype=np.int64)
    for i in range(n):
        o = observers[i]
        if o < 0:
            o += b
        if o < 0 or o >= b:
            raise IndexError("observer index out of range")
        obs[i] = o
    rel = np.empty((n, b, 3))
    aspect = np.empty((n, b))
    mask = np.empty((n, b), dtype=np.bool_)
    sizes = np.empty((n, b))
    height = np.empty((n, b))
    cls = np.empty((n, b), dtype=np.int64)
    gt = np.empty((n, b), dtype=np.int64)
    pil = np.empty((n, p, 5))
    pillar_mask = np.ones((n, p), dtype=np.bool_)
    pillar_gt = np.empty((n, p), dtype=np.int64)
    altitude = np.empty(n)
    for i in range(n):
        o = obs[i]
        cy, sy = math.cos(yaw[o]), math.sin(yaw[o])
        ox, oy, oz = pos[o, 0], pos[o, 1], pos[o, 2]
        for j in range(b):
            wx, wy, wz = pos[j, 0] - ox, pos[j, 1] - oy, pos[j, 2] - oz
            # world to body: x right = (sin, -cos), y nose = (cos, sin)
            rel[i, j, 0] = wx * sy - wy * cy
            rel[i, j, 1] = wx * cy + wy * sy
            rel[i, j, 2] = wz
            aspect[i, j] = math.atan2(-wy, -wx) - yaw[j]
            mask[i, j] = visible[j]
            ratio = target_ratio if kind[j] == CLASS_TARGET else captor_ratio
            sizes[i, j] = size[j]
            height[i, j] = size[j] * ratio
            cls[i, j] = kind[j]
            gt[i, j] = j
        for k in range(p):
            dx, dy = obstacles[k, 0] - ox, obstacles[k, 1] - oy
            pil[i, k, 0] = dx * sy - dy * cy
            pil[i, k, 1] = dx * cy + dy * sy
            pil[i, k, 2] = obstacles[k, 2]
            pil[i, k, 3] = -oz
            pil[i, k, 4] = obstacles[k, 3] - oz
            pillar_gt[i, k] = k
        altitude[i] = oz
    for i in range(n):
        mask[i, obs[i]] = False
    return rel, sizes, height, cls, mask, gt, aspect, pil, pillar_mask, pillar_gt, altitude


def compiled_scene_from_world(
    world: WorldView, observers: np.ndarray | None, shapes: BodyShapes
) -> Scene:
    """synthetic.scene_from_world with its arithmetic in one kernel."""
    c, f64 = np.ascontiguousarray, np.float64
    if observers is None:
        obs = np.arange(world.n_captors, dtype=np.int64)
    else:
        obs = c(observers, dtype=np.int64).reshape(-1)
    arrays = scene_arrays(
        c(world.position, f64).reshape(-1, 3), c(world.yaw, f64), obs,
        c(world.kind, np.int64), c(world.size, f64), c(world.visible, np.bool_),
        c(world.obstacles, f64).reshape(-1, 4), float(shapes.target_height_ratio),
        float(shapes.captor_height_ratio),
    )  # fmt: skip
    rel, sizes, height, cls, mask, gt, aspect, pil, pillar_mask, pillar_gt, altitude = arrays
    return Scene(rel_pos=rel, size=sizes, height=height, cls=cls, mask=mask, gt=gt, aspect=aspect,
                 pillars=pil, pillar_mask=pillar_mask, pillar_gt=pillar_gt,
                 altitude=altitude)  # fmt: skip


class CompiledDetectorKernels:
    """The compiled :meth:`SyntheticDetector.detect` of one detector: its constants packed
    for the kernels (taken from the detector, so that both paths use the same tables)."""

    def __init__(self, detector: SyntheticDetector, threads: int = 1) -> None:
        self._runner = BlockRunner(threads, "detector")
        model = detector.rig.model
        prm = np.zeros(_N_PARAMS)
        prm[_FX], prm[_FY], prm[_CX], prm[_CY] = model.fx, model.fy, model.cx, model.cy
        prm[_W], prm[_H] = float(model.width), float(model.height)
        prm[_MAX_AZ] = detector._max_azimuth
        prm[_LENS] = LENS_CODES[model.kind]
        prm[_CORNER_RAY] = float(detector._corner_ray)
        lim = _THETA_LIMIT["pinhole"]
        prm[_PIN_LIM] = lim
        prm[_PIN_COS2] = np.cos(lim) ** 2
        self._prm = prm
        self._rot = np.ascontiguousarray(detector._cam_to_cam, dtype=float)
        self._mount = np.ascontiguousarray(detector._mount, dtype=float)
        coefficients = [detector._cos_phi, detector._sin_phi, detector._pil_a,
                        detector._pil_z.astype(float), detector._pil_c]  # fmt: skip
        self._samples = np.ascontiguousarray(np.stack(coefficients))
        self._top = np.ascontiguousarray(np.stack([detector._top_az, detector._top_tan]))
        self._dense = np.ascontiguousarray(np.stack([detector._dense_cos, detector._dense_sin]))
        self._line_s = np.linspace(0.0, 1.0, synthetic._LINE_SAMPLES)
        self._arc_in = np.arange(1, synthetic._ARC_SAMPLES + 1) / (synthetic._ARC_SAMPLES + 1)
        self._hi = np.ascontiguousarray(detector._hi, dtype=float)
        self._no_draws = np.zeros(0)
        self._work = GeometryWork()
        self._no_eps = np.zeros((0, 4))
        self._noise_seen: DetectorNoise | None = None
        self._noise_vec = np.zeros(6)

    def geometry(
        self, detector: SyntheticDetector, scene: Scene, numpy_atan2: bool | None = None
    ) -> tuple[np.ndarray, ...]:
        """:func:`detect_geometry` of ``scene``: the noise-free boxes ``detector`` keeps."""
        config = detector.config
        f64, i64, flag, c = np.float64, np.int64, np.bool_, np.ascontiguousarray
        return detect_geometry(
            c(scene.rel_pos, f64), c(scene.size, f64), c(scene.height, f64),
            c(scene.mask, flag), c(scene.cls, i64), c(scene.gt, i64), c(scene.pillars, f64),
            c(scene.pillar_mask, flag), c(scene.pillar_gt, i64), self._prm, self._rot,
            self._mount, self._samples, self._top, self._dense, self._line_s, self._arc_in,
            float(config.noise.min_box_px), float(config.occlusion_drop_fraction), self._work,
            numpy_atan2, self._runner,
        )  # fmt: skip

    def detect(
        self, detector: SyntheticDetector, scene: Scene, rng: np.random.Generator | None,
        exact: bool,
    ) -> DetectionTable:  # fmt: skip
        """``detector.detect(scene, rng)`` with the geometry in compiled kernels (the caller
        checked ``rng``)."""
        config = detector.config
        noise = config.noise
        c, f64 = np.ascontiguousarray, np.float64
        ii, cc, mm, cls, gt, clip, raw = self.geometry(detector, scene)
        k = ii.shape[0]
        if exact or not k:
            u_draw, eps = self._no_draws, self._no_eps
        else:
            u_draw = rng.random(k)
            eps = rng.standard_normal((k, 4))
        if noise is not self._noise_seen:
            self._noise_seen = noise
            self._noise_vec = np.array([noise.edge_sigma_px, noise.edge_sigma_frac,
                                        noise.aspect_bias_frac, noise.miss_floor,
                                        noise.miss_half_px, noise.miss_width_px])  # fmt: skip
        table = DetectionTable(*apply_noise(
            ii, cc, mm, cls, gt, clip, raw, u_draw, eps, c(scene.aspect, f64),
            scene.rel_pos.shape[1], self._noise_vec, self._hi, exact or not k,
        ))  # fmt: skip
        if not exact and noise.false_positive_rate > 0:
            table = detector._add_false_positives(table, scene.n_observers, self._rot.shape[0],
                                                  rng)  # fmt: skip
        return table
