"""Compiled local map: :meth:`vgswarm.perception.localmap.LocalMap.step` and
:meth:`~vgswarm.perception.localmap.LocalMap.nearest_all` for all drones in one machine-code
pass each, on the same packed state (``LocalMap._store``).

The NumPy code works on padded ``(drones, boxes, objects)`` blocks; here each drone's boxes
and objects are walked in the same order, with the same formulas, thresholds and
tie-breaking:

- input checks count each rejected box under its first reason, clip boxes only when some box
  needed a check (the NumPy fast path returns clean tables untouched) and drop boxes clipped
  to nothing silently;
- the optimal assignment is the shortest augmenting path algorithm that scipy's
  ``linear_sum_assignment`` runs (Crouse 2016), with the same order of columns, the same
  preference for a free column on equal path costs and the same arithmetic, so that it picks
  the same assignment on ties; drones whose boxes and objects pair off one to one skip it, as
  in :func:`vgswarm.perception.localmap._assign`;
- new objects get slots as :meth:`LocalMap._allot` gives them: the choice between "free slots
  in order" and "nearest first, evicting far objects" is made for all drones at once (as the
  NumPy code does), and track ids are handed out drone by drone in that order.

The map draws no random numbers. Results differ from the NumPy path only in the last bits of
``exp``/``log``/``sin``/``cos``/``atan2``/``asin`` (NumPy's SIMD versions against the C
library's), of three-term dot products and of the depth filter's prediction (a BLAS matrix
product in NumPy).

Import this module only after :func:`vgswarm.compiled.check_kernels` accepted ``"compiled"``.
"""

from __future__ import annotations

import logging
import math

import numpy as np

from vgswarm.compiled import BlockRunner, jit, row_blocks
from vgswarm.compiled.ranging import (
    RI_B2C,
    RI_KIND,
    RI_NCAM,
    RP_CX,
    RP_CY,
    RP_H,
    RP_W,
    fmax,
    fmin,
    measure_rows,
    pillar_width_distance,
    project,
    ranger_params,
)
from vgswarm.perception import localmap as _lm
from vgswarm.perception.ranging import _prediction_matrices
from vgswarm.perception.synthetic import CLASS_OBSTACLE, CLASS_TARGET, N_CLASSES, DetectionTable

log = logging.getLogger("vgswarm.perception.localmap")

# Record columns (see vgswarm.perception.localmap).
POS, BOX, KF = _lm._POS.start, _lm._BOX.start, _lm._KF.start
D, RAD, CLS, CAM, LOST, HITS, ID, GT, ACT = (_lm._D, _lm._RAD, _lm._CLS, _lm._CAM, _lm._LOST,
                                            _lm._HITS, _lm._ID, _lm._GT, _lm._ACT)  # fmt: skip
# Detection feature columns.
FBOX, FPOS, FBEAR = _lm._FBOX.start, _lm._FPOS.start, _lm._FBEAR.start
FDIST, FCLS, FCAM, FREL, FRAD, FGT, FGROUND, FSIN = (_lm._FDIST, _lm._FCLS, _lm._FCAM, _lm._FREL,
                                                     _lm._FRAD, _lm._FGT, _lm._FGROUND,
                                                     _lm._FSIN)  # fmt: skip
FAZ, FCUT, NF = _lm._FAZ.start, _lm._FCUT.start, _lm._NF
FORBIDDEN = _lm._FORBIDDEN
TWO_PI = 2 * np.pi

# Float settings (``lp``) and int settings (``li``) of the map.
LP_IOU_MIN, LP_GATE_ABS, LP_GATE_REL, LP_SIGMA, LP_UNRELIABLE = 0, 1, 2, 3, 6
LP_ACCEL, LP_RATE0, LP_RADIUS_GAIN, LP_BORDER_TOL = 7, 10, 13, 14
LP_ACROSS_M, LP_ACROSS_REL, LP_RANGE_M, LP_RANGE_REL = 15, 16, 17, 18
LP_EVICT, LP_MIN_RADIUS, LP_U_OVERLAP, LP_DEG1 = 19, 20, 21, 22
LI_LOST_FRAMES, LI_CONFIRM, LI_FILTER = 0, 1, 2
# Counters (``counters``): the next track id, then BoxRejections' fields in order.
C_NEXT_ID, C_REJECT = 0, 1
REASONS = ("not_finite", "non_positive_size", "outside_image", "bad_index")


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
def _validate(drone, cam, cls, box, n, nc, w_img, h_img, tol, counters):
    """:func:`validate_detections`: rows kept (into the input, by drone) and their boxes."""
    m0 = drone.shape[0]
    fast = True
    for r in range(m0):
        h2, h3 = box[r, 2] * 0.5, box[r, 3] * 0.5
        if not (h2 > 0 and h3 > 0 and box[r, 0] - h2 >= 0 and box[r, 1] - h3 >= 0
                and box[r, 0] + h2 <= w_img and box[r, 1] + h3 <= h_img):  # fmt: skip
            fast = False
            break
        if not (0 <= drone[r] < n and 0 <= cam[r] < nc and 0 <= cls[r] < N_CLASSES):
            fast = False
            break
        if r > 0 and drone[r] < drone[r - 1]:
            fast = False
            break
    if fast:
        return np.arange(m0), box.copy(), m0
    unsorted = False
    for r in range(1, m0):
        if drone[r] < drone[r - 1]:
            unsorted = True
            break
    order = np.argsort(drone, kind="mergesort") if unsorted else np.arange(m0)
    src = np.empty(m0, dtype=np.int64)
    out = np.empty((m0, 4))
    m = 0
    for q in range(m0):
        r = order[q]
        if not (math.isfinite(box[r, 0]) and math.isfinite(box[r, 1])
                and math.isfinite(box[r, 2]) and math.isfinite(box[r, 3])):  # fmt: skip
            counters[C_REJECT] += 1
            continue
        b0, b1, b2, b3 = box[r, 0], box[r, 1], box[r, 2], box[r, 3]
        if not (b2 > 0 and b3 > 0):
            counters[C_REJECT + 1] += 1
            continue
        x0, x1 = b0 - b2 / 2, b0 + b2 / 2
        y0, y1 = b1 - b3 / 2, b1 + b3 / 2
        if not (x0 >= -tol and y0 >= -tol and x1 <= w_img + tol and y1 <= h_img + tol):
            counters[C_REJECT + 2] += 1
            continue
        if not (0 <= drone[r] < n and 0 <= cam[r] < nc and 0 <= cls[r] < N_CLASSES):
            counters[C_REJECT + 3] += 1
            continue
        x0, x1 = fmin(fmax(x0, 0.0), w_img), fmin(fmax(x1, 0.0), w_img)
        y0, y1 = fmin(fmax(y0, 0.0), h_img), fmin(fmax(y1, 0.0), h_img)
        w, h = x1 - x0, y1 - y0
        if w > 0 and h > 0:
            src[m] = r
            out[m, 0], out[m, 1], out[m, 2], out[m, 3] = (x0 + x1) / 2, (y0 + y1) / 2, w, h
            m += 1
    return src, out, m


# -- own motion ------------------------------------------------------------------------------
@jit
def _propagate(store, vel, yaw, dt, pred, accel, rp, kind, b2c, lo, hi):
    """:meth:`LocalMap._propagate` of every live record of drones lo..hi-1, and its miss
    counted."""
    t_max = store.shape[1] - 1
    kf = np.empty(5)
    for i in range(lo, hi):
        dpsi = yaw[i] * dt
        cs, sn = math.cos(dpsi), math.sin(dpsi)
        for t in range(t_max):
            rec = store[i, t]
            if not rec[ACT] > 0:
                continue
            o0, o1, o2 = rec[POS], rec[POS + 1], rec[POS + 2]
            p0, p1, p2 = o0 - vel[i, 0] * dt, o1 - vel[i, 1] * dt, o2 - vel[i, 2] * dt
            n0 = cs * p0 + sn * p1
            n1 = cs * p1 - sn * p0
            n2 = 0.0 if rec[CLS] == CLASS_OBSTACLE else p2
            d_old = math.sqrt(o0 * o0 + o1 * o1 + o2 * o2)
            d_new = fmax(math.sqrt(n0 * n0 + n1 * n1 + n2 * n2), 1e-6)
            base = b2c + 9 * int(rec[CAM])
            u_o, v_o = project(
                rp,
                kind,
                rp[base] * o0 + rp[base + 1] * o1 + rp[base + 2] * o2,
                rp[base + 3] * o0 + rp[base + 4] * o1 + rp[base + 5] * o2,
                rp[base + 6] * o0 + rp[base + 7] * o1 + rp[base + 8] * o2,
            )
            u_n, v_n = project(
                rp,
                kind,
                rp[base] * n0 + rp[base + 1] * n1 + rp[base + 2] * n2,
                rp[base + 3] * n0 + rp[base + 4] * n1 + rp[base + 5] * n2,
                rp[base + 6] * n0 + rp[base + 7] * n1 + rp[base + 8] * n2,
            )
            rec[BOX] += u_n - u_o
            rec[BOX + 1] += v_n - v_o
            ratio = d_old / d_new
            rec[BOX + 2] *= ratio
            rec[BOX + 3] *= ratio
            rec[D] = d_new
            if dt > 0:
                a = accel[int(rec[CLS])]
                q = a * a
                for j in range(5):
                    acc = 0.0
                    for k in range(5):
                        acc += rec[KF + k] * pred[5 * k + j]
                    kf[j] = acc + q * pred[25 + j]
                for j in range(5):
                    rec[KF + j] = kf[j]
            scale = fmax(rec[D], 0.05) / d_new
            rec[POS], rec[POS + 1], rec[POS + 2] = n0 * scale, n1 * scale, n2 * scale
            rec[LOST] += 1.0


# -- de-duplication across cameras -------------------------------------------------------------
@jit
def _same_pillar(f, a, b, near, lp, nc):
    """:meth:`LocalMap._same_pillar` of detection rows ``a``, ``b``: the same conditions,
    the cheap ones first."""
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
    agree = abs(f[a, FDIST] - f[b, FDIST]) <= lp[LP_GATE_ABS] + 2 * lp[LP_GATE_REL] * near
    if not (agree or not uncut):
        return False
    aza0, aza1, azb0, azb1 = f[a, FAZ], f[a, FAZ + 1], f[b, FAZ], f[b, FAZ + 1]
    ref = 0.5 * (aza0 + aza1)
    w_a = fmax(aza1 - aza0, 0.0) if (oka0 and oka1) else np.inf
    w_b = fmax(azb1 - azb0, 0.0) if (okb0 and okb1) else np.inf
    tol = lp[LP_DEG1] + 0.25 * fmin(w_a, w_b)
    rel_b0 = ref + _wrap(azb0 - ref)
    rel_b1 = ref + _wrap(azb1 - ref)
    edges_agree = (not both0 or abs(aza0 - rel_b0) <= tol) and (
        not both1 or abs(aza1 - rel_b1) <= tol)  # fmt: skip
    cross = (not oka0 or not okb1 or aza0 <= rel_b1 + tol) and (
        not okb0 or not oka1 or rel_b0 <= aza1 + tol)  # fmt: skip
    return edges_agree and cross


@jit
def _merge_edges(f, r, o0, o1, rp, ri):
    """:meth:`LocalMap._merge_edges` for kept pillar row ``r``: its cut edges 0 / 1 taken from
    the dropped rows ``o0`` / ``o1`` (-1: none)."""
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
    d = pillar_width_distance(rp, ri, s)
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
def _deduplicate(f, lo, hi, side, margin, keep, lp, rp, ri, ci, pillar_dup):
    """:meth:`LocalMap._deduplicate` of one drone's rows ``lo:hi``; ``ci`` and
    ``pillar_dup`` are work arrays of at least ``hi - lo`` (rows and columns)."""
    nc = ri[RI_NCAM]
    nci = 0
    for r in range(lo, hi):
        if side[r] >= lp[LP_U_OVERLAP]:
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
                dup = _same_pillar(f, ra, rb, near, lp, nc)
            else:
                cut = f[ra, FREL] <= 0 or f[rb, FREL] <= 0
                ss = 0.0
                for k in range(3):
                    if cut:
                        dk = (f[ra, FBEAR + k] - f[rb, FBEAR + k]) * near
                    else:
                        dk = f[ra, FPOS + k] - f[rb, FPOS + k]
                    ss += dk * dk
                gate = lp[LP_GATE_ABS] + lp[LP_GATE_REL] * near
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
            _merge_edges(f, r, o0, o1, rp, ri)


# -- assignment ------------------------------------------------------------------------------
@jit
def _lsap(cost):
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
def _assign(allowed, cost, nk, nt, col, taken, rows, cols):
    """:func:`vgswarm.perception.localmap._assign` for one drone: ``col[:nk]`` the object
    of each box (-1: none), ``taken[:nt]`` which objects got one (``rows``, ``cols``: work
    arrays of at least ``nk`` / ``nt``)."""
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
    pick = _lsap(sub)
    for a in range(r_idx.size):
        b = pick[a]
        if b >= 0 and sub[a, b] < FORBIDDEN:
            col[r_idx[a]] = c_idx[b]
            taken[c_idx[b]] = True


@jit
def _associate(store, i, f, rows, nk, lp, match, work, wf, wb, wi):
    """Box-to-object association of drone ``i``'s kept rows ``rows[:nk]``: ``match[row]`` the
    slot of the object each box updates (-1: none).

    The work arrays (reused from drone to drone): ``work`` ``(3, K, T)`` floats (IoU, its
    cost, gap), ``wb`` ``(4, K, T)`` bools (same class, near, allowed; row 0 of the fourth:
    objects taken), ``wf`` ``(>= 17, T)`` floats (per object), ``wi`` ``(>= 5, max(K, T))`` ints,
    for ``K >= 1`` boxes and ``T`` slots.
    """
    t_max = store.shape[1] - 1
    slots = wi[0]
    na = 0
    for t in range(t_max):
        if store[i, t, ACT] > 0:
            slots[na] = t
            na += 1
    if na == 0 or nk == 0:
        return
    iou, cost, gap = work[0], work[1], work[2]
    same, near, allowed = wb[0], wb[1], wb[2]
    # Per object: what the pillar gates need (LocalMap._pillar_gap).
    az_t, d_t, r_t = wf[0], wf[1], wf[2]
    across_gate, along_gate, gam = wf[3], wf[4], wf[5]
    # The objects' columns the pairs read, gathered once (contiguous, and not reloaded for
    # every box: the writes to the pair tables could alias the store).
    cls_t, cam_t, gate_t = wf[6], wf[7], wf[8]
    bx_t, by_t, bw_t, bh_t, barea_t = wf[9], wf[10], wf[11], wf[12], wf[13]
    px_t, py_t, pz_t = wf[14], wf[15], wf[16]
    for q in range(na):
        tr = store[i, slots[q]]
        cls_t[q], cam_t[q] = tr[CLS], tr[CAM]
        gate_t[q] = lp[LP_GATE_ABS] + lp[LP_GATE_REL] * tr[D]
        bx_t[q], by_t[q], bw_t[q], bh_t[q] = tr[BOX], tr[BOX + 1], tr[BOX + 2], tr[BOX + 3]
        barea_t[q] = tr[BOX + 2] * tr[BOX + 3]
        px_t[q], py_t[q], pz_t[q] = tr[POS], tr[POS + 1], tr[POS + 2]
    for q in range(na):
        tr = store[i, slots[q]]
        # Only pillar boxes read these, and only against pillars (same class): the other
        # objects skip the atan2 and asin.
        if tr[CLS] != CLASS_OBSTACLE:
            continue
        az_t[q] = math.atan2(tr[POS], tr[POS + 1])
        d_t[q] = fmax(tr[D], 1e-6)
        r_t[q] = tr[RAD]
        across_gate[q] = lp[LP_ACROSS_M] + lp[LP_ACROSS_REL] * d_t[q]
        along_gate[q] = lp[LP_RANGE_M] + lp[LP_RANGE_REL] * d_t[q]
        gam[q] = math.asin(fmin(r_t[q] / d_t[q], 0.999))
    iou_min = lp[LP_IOU_MIN]
    for k in range(nk):
        r = rows[k]
        f_cls, f_cam = f[r, FCLS], f[r, FCAM]
        g_obs = f_cls == CLASS_OBSTACLE
        g_cut = g_obs and f[r, FREL] <= 0
        az = math.atan2(f[r, FBEAR], f[r, FBEAR + 1]) if g_obs else 0.0
        fb0, fb1, fb2, fb3 = f[r, FBOX], f[r, FBOX + 1], f[r, FBOX + 2], f[r, FBOX + 3]
        ah2, ah3 = fb2 * 0.5, fb3 * 0.5
        f_area = fb2 * fb3
        use_r = f[r, FCUT] > 0 and not f[r, FCUT + 1] > 0
        edge = f[r, FAZ + 1] if use_r else f[r, FAZ]
        by_radius = f[r, FGROUND] <= 0
        f_sin, f_dist = fmax(f[r, FSIN], 1e-3), f[r, FDIST]
        for q in range(na):
            iou[k, q] = 0.0
            gap[k, q] = np.inf
            same[k, q] = near[k, q] = allowed[k, q] = False
            # Gaps only matter between boxes and objects of one class: elsewhere neither
            # pass of the assignment can pair them.
            if not f_cls == cls_t[q]:
                continue
            same[k, q] = True
            if f_cam == cam_t[q]:
                bh2, bh3 = bw_t[q] * 0.5, bh_t[q] * 0.5
                lo0 = fmax(fb0 - ah2, bx_t[q] - bh2)
                lo1 = fmax(fb1 - ah3, by_t[q] - bh3)
                hi0 = fmin(fb0 + ah2, bx_t[q] + bh2)
                hi1 = fmin(fb1 + ah3, by_t[q] + bh3)
                inter = fmax(hi0 - lo0, 0.0) * fmax(hi1 - lo1, 0.0)
                union = f_area + barea_t[q] - inter
                v = inter / union
                iou[k, q] = v if v >= 0.0 else 0.0
            if g_cut:
                pred = az_t[q] + (gam[q] if use_r else -gam[q])
                gap[k, q] = d_t[q] * abs(_wrap(edge - pred)) / across_gate[q]
            elif g_obs:
                if by_radius and r_t[q] > 0:
                    d = r_t[q] / f_sin
                else:
                    d = f_dist
                along = abs(d - d_t[q]) / along_gate[q]
                if along > 1.0:
                    gap[k, q] = along  # beyond the gate whatever the bearing says
                else:
                    across = d_t[q] * abs(_wrap(az - az_t[q]))
                    gap[k, q] = fmax(across / across_gate[q], along)
            else:
                # The first pass pairs other classes by IoU alone: their gaps are only read
                # by the second pass, for boxes left over (below).
                allowed[k, q] = iou[k, q] >= iou_min
            if g_obs:
                near[k, q] = gap[k, q] <= 1.0
                allowed[k, q] = iou[k, q] >= iou_min and near[k, q]
            # the assignment reads the costs of allowed pairs only
            cost[k, q] = 1.0 - iou[k, q]
    col, col2, cnt_r, cnt_c = wi[1], wi[2], wi[3], wi[4]
    taken = wb[3, 0]
    _assign(allowed, cost, nk, na, col, taken, cnt_r, cnt_c)
    # Then by position among what is left: a move to another camera or a reappearance. The
    # second pass reads the gaps of same-class pairs of a box and an object both left over
    # only; those of the classes the first pass skipped are computed now.
    for k in range(nk):
        r = rows[k]
        if col[k] >= 0 or f[r, FCLS] == CLASS_OBSTACLE:
            continue
        fp0, fp1, fp2 = f[r, FPOS], f[r, FPOS + 1], f[r, FPOS + 2]
        for q in range(na):
            if not same[k, q] or taken[q]:
                continue
            d0, d1, d2 = fp0 - px_t[q], fp1 - py_t[q], fp2 - pz_t[q]
            ss = 0.0
            ss += d0 * d0
            ss += d1 * d1
            ss += d2 * d2
            gap[k, q] = math.sqrt(ss) / gate_t[q]
            near[k, q] = gap[k, q] <= 1.0
    any_pos = False
    for k in range(nk):
        for q in range(na):
            allowed[k, q] = same[k, q] and near[k, q] and col[k] < 0 and not taken[q]
            any_pos |= allowed[k, q]
    if any_pos:
        _assign(allowed, gap, nk, na, col2, taken, cnt_r, cnt_c)
        for k in range(nk):
            if col[k] < 0:
                col[k] = col2[k]
    for k in range(nk):
        if col[k] >= 0:
            match[rows[k]] = slots[col[k]]


# -- writing ---------------------------------------------------------------------------------
@jit
def _write(store, i, t, f, r, is_new, new_id, lp, filter_depth):
    """:meth:`LocalMap._write` of detection row ``r`` into slot ``t`` of drone ``i``."""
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
    infl = 1.0 if rel else lp[LP_UNRELIABLE]
    sd = lp[LP_SIGMA + cls] * infl * z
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
        k0, k1, k2, k3, k4 = z, 0.0, var, 0.0, lp[LP_RATE0 + cls]
    b0, b1, b2 = f[r, FBEAR], f[r, FBEAR + 1], f[r, FBEAR + 2]
    if is_obs:
        if is_new or not filter_depth:
            gain = 1.0
        else:
            gain = lp[LP_RADIUS_GAIN] if (rel and not known) else 0.0
        if edge_only:
            # LocalMap._edge_bearing: the uncut edge is a tangent of the stored pillar.
            az = math.atan2(rec[POS], rec[POS + 1])
            gam = math.asin(fmin(old_rad / fmax(rec[D], 1e-6), 0.999))
            cut0, cut1 = f[r, FCUT] > 0, f[r, FCUT + 1] > 0
            if cut1 and not cut0:
                az = f[r, FAZ] + gam
            elif cut0 and not cut1:
                az = f[r, FAZ + 1] - gam
            b0, b1, b2 = math.sin(az), math.cos(az), 0.0
        radius = fmax((1 - gain) * old_rad + gain * f[r, FRAD], lp[LP_MIN_RADIUS])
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
def _drop_duplicate_pillars(store, i, lp, az, drop):
    """:meth:`LocalMap._drop_duplicate_pillars` for drone ``i`` (``az``, ``drop``: work
    arrays of the slots)."""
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
        across_gate = lp[LP_ACROSS_M] + lp[LP_ACROSS_REL] * da
        along_gate = lp[LP_RANGE_M] + lp[LP_RANGE_REL] * da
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


# Below this many drones per thread, handing drones to another thread costs more than it saves
# (measured on 2 cores: nothing gained at 15 drones a thread, ~8 % of the step at 50).
_MIN_ROWS_PER_THREAD = 24


# -- one tick --------------------------------------------------------------------------------
# LocalMap.step in three kernels: checks (all drones), then one call per block of drones
# (propagation, ranging, de-duplication and association: each drone's boxes and tracks only,
# so blocks may run in threads), then updates (all drones: new tracks take ids in drone order,
# and room for them is decided for the whole swarm at once).
@jit
def step_validate(n, drone_in, cam_in, cls_in, box_in, lp, rp, ri, counters):
    """The checks of :meth:`LocalMap.step` (rejections counted in ``counters``).

    Returns ``(src, box, first, max_k)``: the input row of each box kept and the box (drone
    ``i``'s are ``first[i]:first[i + 1]``), and the most boxes of one drone (at least 2).
    """
    src, box_all, m = _validate(drone_in, cam_in, cls_in, box_in, n, ri[RI_NCAM], rp[RP_W],
                                rp[RP_H], lp[LP_BORDER_TOL], counters)  # fmt: skip
    first = np.zeros(n + 1, dtype=np.int64)
    for r in range(m):
        first[drone_in[src[r]] + 1] += 1
    for i in range(n):
        first[i + 1] += first[i]
    max_k = 2
    for i in range(n):
        max_k = max(max_k, first[i + 1] - first[i])
    return src[:m].copy(), box_all[:m].copy(), first, max_k


@jit
def step_block(
    lo, hi, store, src, box_all, first, max_k, drone_in, cam_in, cls_in, gt_in, vel, yaw, dt,
    pred, altitude, has_altitude, lp, rp, ri, f, side, margin, keep, match,
) -> bool:  # fmt: skip
    """Propagation, ranging (the feature rows ``f`` and de-duplication keys of their boxes),
    de-duplication and association of drones lo..hi-1. Returns whether every one of them has
    a free slot for each of its new objects."""
    _propagate(store, vel, yaw, dt, pred, lp[LP_ACCEL : LP_ACCEL + 3], rp, ri[RI_KIND],
               ri[RI_B2C], lo, hi)  # fmt: skip
    r0, r1 = first[lo], first[hi]
    if r1 == r0:
        return True  # no box: nothing new to make room for
    _features(r0, r1, src, box_all, drone_in, cam_in, cls_in, gt_in, altitude, has_altitude,
              rp, ri, f, side, margin)  # fmt: skip
    return step_associate(lo, hi, store, f, side, margin, first, max_k, lp, rp, ri, keep, match)


@jit
def _features(r0, r1, src, box_all, drone_in, cam_in, cls_in, gt_in, altitude, has_altitude,
              rp, ri, f, side, margin) -> None:  # fmt: skip
    """:meth:`Ranger.measure` of kept boxes r0..r1-1, into their rows of ``f``, and their
    de-duplication keys."""
    w_img, cx, cy = rp[RP_W], rp[RP_CX], rp[RP_CY]
    m = r1 - r0
    box = box_all[r0:r1]
    drone = np.empty(m, dtype=np.int64)
    cam = np.empty(m, dtype=np.int64)
    cls = np.empty(m, dtype=np.int64)
    for k in range(m):
        r = src[r0 + k]
        drone[k], cam[k], cls[k] = drone_in[r], cam_in[r], cls_in[r]
    pos, bearing, edge_az = np.empty((m, 3)), np.empty((m, 3)), np.empty((m, 2))
    dist, radius, sin_half = np.empty(m), np.empty(m), np.empty(m)
    reliable = np.empty(m, dtype=np.bool_)
    grounded = np.empty(m, dtype=np.bool_)
    edge_cut = np.empty((m, 2), dtype=np.bool_)
    measure_rows(box, cls, cam, drone, altitude, has_altitude, rp, ri, pos, dist, bearing,
                 reliable, radius, grounded, sin_half, edge_az, edge_cut)  # fmt: skip
    for k in range(m):
        r = r0 + k
        for j in range(4):
            f[r, FBOX + j] = box[k, j]
        for j in range(3):
            f[r, FPOS + j] = pos[k, j]
            f[r, FBEAR + j] = bearing[k, j]
        f[r, FDIST], f[r, FCLS], f[r, FCAM] = dist[k], cls[k], cam[k]
        f[r, FREL], f[r, FRAD], f[r, FGT] = reliable[k], radius[k], gt_in[src[r]]
        f[r, FGROUND], f[r, FSIN] = grounded[k], sin_half[k]
        f[r, FAZ], f[r, FAZ + 1] = edge_az[k, 0], edge_az[k, 1]
        f[r, FCUT], f[r, FCUT + 1] = edge_cut[k, 0], edge_cut[k, 1]
        side[r] = abs(box[k, 0] - cx) + box[k, 2] / 2
        margin[r] = fmin(w_img / 2 - side[r], cy - abs(box[k, 1] - cy) - box[k, 3] / 2) + (
            1e4 if reliable[k] else 0.0)  # fmt: skip


@jit
def step_associate(lo, hi, store, f, side, margin, first, max_k, lp, rp, ri, keep, match) -> bool:
    """De-duplication and association of drones lo..hi-1 (``keep`` and ``match`` of their
    rows). Returns whether every one of them has a free slot for each of its new objects."""
    t_max = store.shape[1] - 1
    # Work arrays for each drone's de-duplication, association and pillar check (the last
    # rows of wi, wf and wb[3] serve the other steps)
    pillar_dup = np.empty((max_k, max_k), dtype=np.bool_)
    work = np.empty((3, max_k, t_max))
    wb = np.empty((4, max_k, t_max), dtype=np.bool_)
    wf = np.empty((18, t_max))
    wi = np.empty((6, max(max_k, t_max)), dtype=np.int64)
    ci = wi[5]
    rows = np.empty(max_k, dtype=np.int64)
    room_all = True
    for i in range(lo, hi):
        lo_r, hi_r = first[i], first[i + 1]
        for r in range(lo_r, hi_r):
            keep[r] = True
            match[r] = -1
        _deduplicate(f, lo_r, hi_r, side, margin, keep, lp, rp, ri, ci, pillar_dup)
        nk = 0
        for r in range(lo_r, hi_r):
            if keep[r]:
                rows[nk] = r
                nk += 1
        _associate(store, i, f, rows, nk, lp, match, work, wf, wb, wi)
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
def step_update(store, f, first, keep, match, room_all, lp, li, counters):
    """Track updates, new tracks (ids in drone order), pillar de-duplication and expiry of
    :meth:`LocalMap.step` for all drones, after :func:`step_associate` of all of them."""
    n, t_max = store.shape[0], store.shape[1] - 1
    m = f.shape[0]
    if m > 0:
        filter_depth = li[LI_FILTER] != 0
        cand = np.empty(m, dtype=np.int64)
        key_u = np.empty(m)
        order_u = np.empty(m, dtype=np.int64)
        skey = np.empty(t_max)
        neg = np.empty(t_max)
        order_t = np.empty(t_max, dtype=np.int64)
        seen = np.empty(t_max, dtype=np.bool_)
        take_r = np.empty(m, dtype=np.int64)
        take_t = np.empty(m, dtype=np.int64)
        for i in range(n):
            lo, hi = first[i], first[i + 1]
            nu = 0
            seen[:] = False
            for r in range(lo, hi):
                if not keep[r]:
                    continue
                if match[r] >= 0:
                    seen[match[r]] = True
                elif not (f[r, FCLS] == CLASS_OBSTACLE and f[r, FREL] <= 0):
                    cand[nu] = r
                    nu += 1
            # LocalMap._allot: slots for the new objects.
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
                        skey[t] = store[i, t, D] - (
                            1e4 if store[i, t, CLS] == CLASS_TARGET else 0.0)  # fmt: skip
                    neg[t] = -skey[t]
                _stable_order(neg, t_max, order_t)
                for q in range(min(nu, t_max)):
                    t = order_t[q]
                    if key_u[order_u[q]] + lp[LP_EVICT] < skey[t]:
                        take_r[n_take], take_t[n_take] = cand[order_u[q]], t
                        n_take += 1
            for r in range(lo, hi):
                if keep[r] and match[r] >= 0:
                    _write(store, i, match[r], f, r, False, 0, lp, filter_depth)
            for q in range(n_take):
                _write(store, i, take_t[q], f, take_r[q], True, counters[C_NEXT_ID], lp,
                       filter_depth)  # fmt: skip
                counters[C_NEXT_ID] += 1
        az_w, drop_w = np.empty(t_max), np.empty(t_max, dtype=np.bool_)
        for i in range(n):
            _drop_duplicate_pillars(store, i, lp, az_w, drop_w)
    lost_frames, confirm = li[LI_LOST_FRAMES], li[LI_CONFIRM]
    for i in range(n):
        for t in range(t_max):
            rec = store[i, t]
            if rec[ACT] > 0 and (rec[LOST] > lost_frames or (rec[HITS] < confirm
                                                              and rec[LOST] > 0)):  # fmt: skip
                rec[ACT] = 0.0
                rec[ID] = -1.0


# -- read-out --------------------------------------------------------------------------------
@jit
def nearest_kernel(store, confirm, block_cls, block_k, pos, mask, rad):
    """:meth:`LocalMap.nearest_all` into flat outputs: class block ``b`` holds ``(n,
    block_k[b], 3)`` positions (``(n, block_k[b])`` masks and radii) after the blocks before
    it."""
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


class CompiledLocalMap:
    """The compiled kernels bound to one :class:`LocalMap` (its settings packed once)."""

    def __init__(self, lmap: _lm.LocalMap, threads: int = 1) -> None:
        """``threads`` share the association of a tick's drones (the same map for any
        number)."""
        self.lmap = lmap
        self.runner = BlockRunner(threads, "localmap")
        c = lmap.config
        self.rp, self.ri = ranger_params(lmap.ranger)
        self.lp = np.array([
            c.iou_min, c.gate_abs_m, c.gate_rel, *lmap._sigma, c.unreliable_sigma_factor,
            *lmap._accel, *lmap._rate0, c.radius_gain, c.border_tol_px, c.pillar_gate_across_m,
            c.pillar_gate_across_rel, c.pillar_gate_range_m, c.pillar_gate_range_rel,
            c.evict_margin_m, c.min_radius_m, lmap._u_overlap, np.deg2rad(1.0),
        ], dtype=float)  # fmt: skip
        self.li = np.array([c.lost_frames, c.confirm_hits, int(c.filter_depth)], dtype=np.int64)
        self._pred: dict[float, np.ndarray] = {}
        self._layouts: dict[tuple[tuple[int, int], ...], tuple[np.ndarray, np.ndarray, int]] = {}
        self._no_pred = np.zeros(30)

    def step(
        self,
        det: DetectionTable,
        own_velocity: np.ndarray,
        yaw_rate: np.ndarray,
        dt: float,
        altitude: np.ndarray | None,
    ) -> None:
        """:meth:`LocalMap.step` in one kernel call."""
        lmap = self.lmap
        n = lmap.n
        dt = float(dt)
        if dt > 0:
            pred = self._pred.get(dt)
            if pred is None:
                a, qv = _prediction_matrices(dt)
                pred = self._pred[dt] = np.concatenate([a.ravel(), qv])
        else:
            pred = self._no_pred
        vel = np.ascontiguousarray(own_velocity, dtype=float).reshape(n, 3)
        yaw = np.ascontiguousarray(yaw_rate, dtype=float).reshape(n)
        if altitude is None:
            alt, has_alt = np.zeros(max(n, 1)), False
        else:
            alt, has_alt = np.ascontiguousarray(altitude, dtype=float).reshape(-1), True
        rej = lmap.rejections
        counters = np.array([lmap._next_id, 0, 0, 0, 0], dtype=np.int64)
        store = lmap._store
        i64 = np.int64
        drone, cam = np.ascontiguousarray(det.drone, i64), np.ascontiguousarray(det.camera, i64)
        cls, gt = np.ascontiguousarray(det.cls, i64), np.ascontiguousarray(det.gt, i64)
        src, box, first, max_k = step_validate(
            n, drone, cam, cls, np.ascontiguousarray(det.box, dtype=float).reshape(-1, 4),
            self.lp, self.rp, self.ri, counters,
        )  # fmt: skip
        m = src.shape[0]
        f, side, margin = np.empty((m, NF)), np.empty(m), np.empty(m)
        keep, match = np.empty(m, dtype=bool), np.empty(m, dtype=i64)
        room = all(self.runner.map(step_block, [
            (lo, hi, store, src, box, first, max_k, drone, cam, cls, gt, vel, yaw, dt, pred,
             alt, has_alt, self.lp, self.rp, self.ri, f, side, margin, keep, match)
            for lo, hi in row_blocks(n, self.runner.threads, _MIN_ROWS_PER_THREAD)
        ]))  # fmt: skip
        step_update(store, f, first, keep, match, room, self.lp, self.li, counters)
        lmap._next_id = int(counters[C_NEXT_ID])
        for name, k in zip(REASONS, counters[C_REJECT:].tolist(), strict=True):
            if k:
                if getattr(rej, name) == 0:
                    log.warning("local map: rejected %d detection(s): %s (counted in "
                                "BoxRejections.%s; further ones are counted silently)", k, name,
                                name)  # fmt: skip
                setattr(rej, name, getattr(rej, name) + k)

    def nearest_all(
        self, maxima: dict[int, int]
    ) -> dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]]:
        """:meth:`LocalMap.nearest_all` in one kernel call."""
        key = tuple(maxima.items())
        layout = self._layouts.get(key)
        if layout is None:
            layout = self._layouts[key] = (
                np.array([c for c, _ in key], dtype=np.int64),
                np.array([k for _, k in key], dtype=np.int64), sum(k for _, k in key))  # fmt: skip
        block_cls, block_k, total = layout
        lmap = self.lmap
        n = lmap.n
        pos = np.empty(n * total * 3)
        mask = np.empty(n * total, dtype=bool)
        rad = np.empty(n * total)
        nearest_kernel(lmap._store, float(lmap.config.confirm_hits), block_cls, block_k, pos,
                       mask, rad)  # fmt: skip
        out = {}
        off = 0
        for c, k in key:
            out[c] = (pos[3 * n * off : 3 * n * (off + k)].reshape(n, k, 3),
                      mask[n * off : n * (off + k)].reshape(n, k),
                      rad[n * off : n * (off + k)].reshape(n, k))  # fmt: skip
            off += k
        return out
