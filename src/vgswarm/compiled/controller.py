"""Compiled V-GRN controller tick: :meth:`vgswarm.agent.VgrnController.act` in two Numba passes.

``prepare_tick`` sanitises the perception (the same masks, compaction and column layout as
:func:`vgswarm.percepts.sanitised`), applies the level mask to neighbours, propagates and
updates the target memory, picks the pillars that shape the pattern, runs the pattern-level
cache check of :class:`vgswarm.grn.pattern_cache.PatternLevelCache` (same keys, same staleness
rule, same recompute-all on a change of width) and lists the squared distances of every
(point, source) pair the field kernels need. The rows it marks get C_P from ``pattern_levels``,
:func:`vgswarm.grn.pattern.entrapping_pattern`'s level search compiled (misses are the rule,
not the exception, where vision noise moves the pillars by more than the reuse distance every
tick), and one NumPy ``np.log`` pass takes every logarithm (SIMD: several times faster than
a scalar log per pair, and the NumPy path's own routine). Then ``finish_tick`` does the rest
row by row: the pattern field probe (C_C and its gradient), the FSM, the search heading, the
900 motion-sample costs, the best direction, eq. 10 with the keeping / settling / sliding
terms, the safety filter and the speed clip.

The motion samples dominate (at 100 captors a drone has up to 16 neighbours, two kernels
each, at 900 samples): their distances are listed source by source (all samples of one
source together), and the costs' sums are built source by source into per-sample sums by
contiguous, branch-free loops that LLVM vectorises (AVX-512 gathers for the K0 table). Each
sample's sums still take the sources in the NumPy code's order.

Arithmetic follows the NumPy code operation by operation (same K0 table and interpolation, the
sigmoid as SciPy computes it, sums in the same order, NumPy's pairwise sums where it uses
them), so results agree to the last bits of ``cos``, of the level search's scalar ``log`` and
of the sums that BLAS (matmul) may order otherwise. Garbage (NaN) in a masked slot never
reaches a result, here as in the NumPy path.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np
import scipy.special

from vgswarm.behavior import APPROACHING, DEPARTING, FAILED, INIT, KEEPING, SEARCHING
from vgswarm.compiled import BlockRunner, jit, row_blocks
from vgswarm.compiled.field import (
    fclip,
    fmax,
    fmin,
    k0_of_finite_log_r2,
    k0_of_log_r2,
    k0_offset,
    nan_to_num,
    sig,
)
from vgswarm.compiled.summation import pairwise_sum
from vgswarm.errors import ConfigError
from vgswarm.grn.pattern import PatternParams
from vgswarm.interface import Command, Perception
from vgswarm.percepts import MIN_PILLAR_RADIUS_M

if TYPE_CHECKING:
    from vgswarm.agent import VgrnController

# Slots of the float parameter vector handed to the kernels.
(
    _DT,
    _SQRT_DT,
    _MAX_DZ,
    _LOST_TIMEOUT,
    _REACHED,
    _REACH_TARGET,
    _REUSE,
    _THETA,
    _KSIG,
    _RAD2_T,
    _W_T,
    _OFF_T,
    _OFF_O,
    _RAD2_N,
    _W_S,
    _OFF_S,
    _W_H,
    _OFF_H,
    _H2,
    _KEEP_ENTER,
    _KEEP_EXIT,
    _SAMPLE_REACH,
    _NB_CLOSE_REACH,
    _NB_CLEAR2,
    _OB_HAZARD_REACH,
    _OB_CLEAR,
    _FORBIDDEN,
    _W_SPREAD,
    _W_HAZARD,
    _LEG_S,
    _MAX_TURN,
    _SPEED_GAIN,
    _BRAKE2,
    _BRAKE_MARGIN,
    _HALF_GAIN,
    _MIN_SPEED,
    _MAX_SPEED,
    _KEEP_GAIN,
    _KEEP_MAX,
    _KEEP_DEADBAND,
    _SEARCH_SPEED,
    _VERTICAL_GAIN,
    _K10,
    _SETTLE_BIAS,
    _SETTLE_DEADBAND,
    _SETTLE_GAIN,
    _APPROACH_SPREAD,
    _SAFETY_RADIUS,
    _OB_SAFETY,
    _SAFETY_GAIN,
    _MIN_PILLAR,
    _N_PARAMS,
) = range(52)

# Squared distances listed at a time (1 MiB: they stay in a core's L2 cache through the
# log pass; at 100 captors a row needs ~14,500 and the whole swarm 12 MB).
_ROWS_BUFFER_ENTRIES = 1 << 17
# Below this many rows per thread, handing rows to another thread costs more than it saves.
_MIN_ROWS_PER_THREAD = 8

# dims: K (sanitised target columns), K1 (with the memory), neighbour, obstacle and pattern
# obstacle columns
_DIM_K, _DIM_K1, _DIM_N, _DIM_O, _DIM_PO = range(5)


@jit
def _finite3(a, i, k) -> bool:
    return math.isfinite(a[i, k, 0]) and math.isfinite(a[i, k, 1]) and math.isfinite(a[i, k, 2])


@jit
def _layout(valid, dest) -> int:
    """Column each valid object goes to, as :func:`vgswarm.percepts.compact` places it.

    ``dest (n, K)`` gets the column (-1 for dropped objects); returns the width. When some row
    keeps every column nothing moves; otherwise every row's objects are packed to the front.
    """
    n, kk = valid.shape
    width = 0
    for i in range(n):
        count = 0
        for k in range(kk):
            if valid[i, k]:
                count += 1
        width = max(width, count)
    identity = width == kk
    for i in range(n):
        j = 0
        for k in range(kk):
            if valid[i, k]:
                dest[i, k] = k if identity else j
                j += 1
            else:
                dest[i, k] = -1
    return width


@jit
def prepare_tick(
    targets,
    target_mask,
    neighbours,
    neighbour_mask,
    obstacles,
    obstacle_radius,
    obstacle_mask,
    k0_pattern,
    k0_hazard,
    own_velocity,
    yaw_rate,
    has_yaw,
    memory,
    ever_seen,
    lost_time,
    goto_memory,
    state,
    prm,
    tg,
    tm,
    nb,
    nm,
    ob,
    orad,
    om,
    w_pat,
    w_haz,
    in_pattern,
    pob,
    prad,
    pm,
    tracking,
    seen,
    dims,
    key_t,
    key_o,
    key_r,
    old_tm,
    old_pm,
    level,
    enclosed,
    cache_dims,
    miss,
) -> int:
    """Sanitise, track, select the pattern's pillars and check the C_P cache (module doc).

    Writes the work buffers and the state arrays in place; returns the number of rows whose
    C_P must be recomputed (flagged in ``miss``).
    """
    n, kt = target_mask.shape
    kn = neighbour_mask.shape[1]
    ko = obstacle_mask.shape[1]
    dt = prm[_DT]

    # --- sanitise (percepts.sanitised): finite estimates only, compacted the same way
    valid_t = np.empty((n, kt), np.bool_)
    for i in range(n):
        for k in range(kt):
            valid_t[i, k] = target_mask[i, k] and _finite3(targets, i, k)
    dest_t = np.empty((n, kt), np.int64)
    width_t = _layout(valid_t, dest_t)
    big_k = max(width_t, 1)
    k1 = big_k + 1
    valid_n = np.empty((n, kn), np.bool_)
    for i in range(n):
        for k in range(kn):
            valid_n[i, k] = neighbour_mask[i, k] and _finite3(neighbours, i, k)
    dest_n = np.empty((n, kn), np.int64)
    width_n = _layout(valid_n, dest_n)
    valid_o = np.empty((n, ko), np.bool_)
    for i in range(n):
        for k in range(ko):
            valid_o[i, k] = (
                obstacle_mask[i, k]
                and _finite3(obstacles, i, k)
                and math.isfinite(obstacle_radius[i, k])
            )
    dest_o = np.empty((n, ko), np.int64)
    width_o = _layout(valid_o, dest_o)

    max_dz = prm[_MAX_DZ]
    for i in range(n):
        for j in range(k1):
            tm[i, j] = False
            for c in range(3):
                tg[i, j, c] = 0.0
        for k in range(kt):
            j = dest_t[i, k]
            if j >= 0:
                tm[i, j] = True
                for c in range(3):
                    tg[i, j, c] = targets[i, k, c]
        for j in range(width_n):
            nm[i, j] = False
            for c in range(3):
                nb[i, j, c] = 0.0
        for k in range(kn):
            j = dest_n[i, k]
            if j >= 0:
                for c in range(3):
                    nb[i, j, c] = neighbours[i, k, c]
                # neighbours far above or below do not count for motion (agent.act)
                nm[i, j] = abs(neighbours[i, k, 2]) < max_dz
        for j in range(width_o):
            om[i, j] = False
            orad[i, j] = 1.0
            w_pat[i, j] = 0.0
            w_haz[i, j] = 0.0
            for c in range(3):
                ob[i, j, c] = 0.0
        for k in range(ko):
            j = dest_o[i, k]
            if j >= 0:
                om[i, j] = True
                for c in range(3):
                    ob[i, j, c] = obstacles[i, k, c]
                orad[i, j] = max(obstacle_radius[i, k], prm[_MIN_PILLAR])
                w_pat[i, j] = 1.0 / k0_pattern[i, k]
                w_haz[i, j] = 1.0 / k0_hazard[i, k]

    # --- memory and tracking (agent._track)
    lost_timeout, reached_m = prm[_LOST_TIMEOUT], prm[_REACHED]
    for i in range(n):
        mx = memory[i, 0] - own_velocity[i, 0] * dt
        my = memory[i, 1] - own_velocity[i, 1] * dt
        mz = memory[i, 2] - own_velocity[i, 2] * dt
        if has_yaw:
            # the body frame turned by w dt counter-clockwise: world-fixed points turn back
            a = -yaw_rate[i] * dt
            ca, sa = math.cos(a), math.sin(a)
            x, y = mx, my
            mx = ca * x - sa * y
            my = sa * x + ca * y
        seen_i = False
        best = math.inf
        nearest = 0
        for j in range(big_k):
            if tm[i, j]:
                seen_i = True
                d = math.sqrt(tg[i, j, 0] * tg[i, j, 0] + tg[i, j, 1] * tg[i, j, 1])
                if d < best:
                    best = d
                    nearest = j
        if seen_i:
            mx, my, mz = tg[i, nearest, 0], tg[i, nearest, 1], tg[i, nearest, 2]
        memory[i, 0], memory[i, 1], memory[i, 2] = mx, my, mz
        was_tracking = ever_seen[i] and not seen_i
        lost_time[i] = 0.0 if seen_i else lost_time[i] + dt
        ever_seen[i] = ever_seen[i] or seen_i
        trk = seen_i or (ever_seen[i] and lost_time[i] <= lost_timeout)
        s = state[i]
        tracking_state = s == APPROACHING or s == DEPARTING or s == KEEPING
        lost_now = was_tracking and not trk and tracking_state
        goto = (goto_memory[i] or lost_now) and not seen_i
        if math.sqrt(mx * mx + my * my) < reached_m:
            goto = False
        goto_memory[i] = goto
        seen[i] = seen_i
        tracking[i] = trk
        # the remembered target joins the map while it is tracked but not seen
        tg[i, big_k, 0], tg[i, big_k, 1], tg[i, big_k, 2] = mx, my, mz
        tm[i, big_k] = trk and not seen_i

    # --- pillars that shape the pattern (agent._pattern_obstacles)
    keep = np.zeros((n, width_o), np.bool_)
    reach_target = prm[_REACH_TARGET]
    for i in range(n):
        if not tracking[i]:
            continue
        for j in range(width_o):
            if om[i, j]:
                dx = ob[i, j, 0] - memory[i, 0]
                dy = ob[i, j, 1] - memory[i, 1]
                keep[i, j] = math.sqrt(dx * dx + dy * dy) - orad[i, j] < reach_target
    dest_p = np.empty((n, width_o), np.int64)
    width_p = _layout(keep, dest_p) if width_o > 0 else 0
    for i in range(n):
        for j in range(width_p):
            pm[i, j] = False
            prad[i, j] = 1.0
            for c in range(3):
                pob[i, j, c] = 0.0
        for j in range(width_o):
            in_pattern[i, j] = keep[i, j]
            d = dest_p[i, j]
            if d >= 0:
                pm[i, d] = True
                prad[i, d] = orad[i, j]
                for c in range(3):
                    pob[i, d, c] = ob[i, j, c]

    # --- the C_P cache check (PatternLevelCache.level)
    fresh = cache_dims[0] != k1 or cache_dims[1] != width_p
    reuse = prm[_REUSE]
    n_miss = 0
    cur_t = np.empty((k1, 2))
    cur_o = np.empty((max(width_p, 1), 2))
    for i in range(n):
        first = 0
        count = 0
        for j in range(k1):
            if tm[i, j]:
                if count == 0:
                    first = j
                count += 1
        ax, ay = tg[i, first, 0], tg[i, first, 1]
        for j in range(k1):
            cur_t[j, 0] = tg[i, j, 0] - ax if tm[i, j] else 0.0
            cur_t[j, 1] = tg[i, j, 1] - ay if tm[i, j] else 0.0
        for j in range(width_p):
            cur_o[j, 0] = pob[i, j, 0] - ax if pm[i, j] else 0.0
            cur_o[j, 1] = pob[i, j, 1] - ay if pm[i, j] else 0.0
        if fresh:
            stale = True
            level[i] = math.nan
            for j in range(k1):
                enclosed[i, j] = False
        else:
            moved = 0.0
            for j in range(k1):
                for c in range(2):
                    moved = fmax(moved, abs(cur_t[j, c] - key_t[i, j, c]))
            for j in range(width_p):
                for c in range(2):
                    moved = fmax(moved, abs(cur_o[j, c] - key_o[i, j, c]))
            changed = count > 1
            for j in range(k1):
                changed = changed or tm[i, j] != old_tm[i, j]
            radius_moved = 0.0
            for j in range(width_p):
                changed = changed or pm[i, j] != old_pm[i, j]
                key = prad[i, j] if pm[i, j] else 0.0
                radius_moved = fmax(radius_moved, abs(key - key_r[i, j]))
            changed = changed or radius_moved > 1e-9
            stale = changed or moved > reuse
        if stale:
            # the key moves only on recomputation, so a slow drift cannot creep past reuse_m
            for j in range(k1):
                key_t[i, j, 0], key_t[i, j, 1] = cur_t[j, 0], cur_t[j, 1]
            for j in range(width_p):
                key_o[i, j, 0], key_o[i, j, 1] = cur_o[j, 0], cur_o[j, 1]
        for j in range(width_p):
            key_r[i, j] = prad[i, j] if pm[i, j] else 0.0
            old_pm[i, j] = pm[i, j]
        for j in range(k1):
            old_tm[i, j] = tm[i, j]
        if count == 0:
            level[i] = math.nan
            for j in range(k1):
                enclosed[i, j] = False
        miss[i] = stale and count > 0
        if miss[i]:
            n_miss += 1
    cache_dims[0], cache_dims[1] = k1, width_p
    dims[_DIM_K], dims[_DIM_K1], dims[_DIM_N] = big_k, k1, width_n
    dims[_DIM_O], dims[_DIM_PO] = width_o, width_p
    return n_miss


@jit
def _r2_to(r2_buf, at, xs, ys, cx, cy, floor2) -> None:
    """``r2_buf[at + p]`` = max(|(xs[p], ys[p]) - (cx, cy)|^2, floor2) for every point p.

    One source, every point: a branch-free contiguous loop that LLVM vectorises (indexing a
    slice with the loop counter, which Numba knows is not negative: ``r2_buf[at + p]`` would
    make LLVM compute every lane's wrap-around and scatter).
    """
    out = r2_buf[at : at + xs.size]
    for p in range(xs.size):
        dx = xs[p] - cx
        dy = ys[p] - cy
        r2 = dx * dx
        r2 += dy * dy
        out[p] = fmax(r2, floor2)


@jit
def _r2_marking(r2_buf, at, xs, ys, cx, cy, floor2, flag, reach2) -> None:
    """:func:`_r2_to`, and ``flag[p]`` set where point p is closer than sqrt(reach2)."""
    out = r2_buf[at : at + xs.size]
    for p in range(xs.size):
        dx = xs[p] - cx
        dy = ys[p] - cy
        r2 = dx * dx
        r2 += dy * dy
        out[p] = fmax(r2, floor2)
        flag[p] |= r2 < reach2


@jit
def fill_r2(
    lo, stop, tg, tm, nb, nm, ob, orad, om, in_pattern, dims, active, sample_xy, probe, prm,
    use_po, use_ho, row_start, r2_buf, forbid,
):  # fmt: skip
    """Squared distances (floored at the source radius) of every (point, source) pair whose
    K0 the rows from ``lo`` need, in the order :func:`finish_tick` reads their logarithms.

    NumPy then takes their logarithms in one SIMD pass (the NumPy path's own ``np.log``,
    several times faster than a scalar log per pair, and bit-identical to it). Per row: the 5
    probe points x (valid targets, pattern pillars, neighbours), point by point; then, for a
    started drone, source by source (valid targets, pillars near enough for the pattern or the
    hazard term, neighbours), the squared distances of all motion samples, so that the motion
    costs stream them one source at a time; on the way, ``forbid[i, 0]`` / ``forbid[i, 1]``
    mark the samples too close to a neighbour / a pillar.

    Rows are listed while they fit in ``r2_buf`` (at least one, which always fits), up to
    ``stop``: a buffer of ~1 MiB stays in the core's cache from this pass through NumPy's log
    to ``finish_tick``, where one list for the whole swarm (12 MB at 100 drones) did not.
    ``row_start[i]`` is where row i begins in the buffer. Returns (the row after the last
    listed, the number of entries).
    """
    k1, width_n, width_o = dims[_DIM_K1], dims[_DIM_N], dims[_DIM_O]
    rad2_t, rad2_n = prm[_RAD2_T], prm[_RAD2_N]
    xs, ys = sample_xy[0], sample_xy[1]
    n_samples = xs.size
    n_probe = probe.shape[0]
    budget = r2_buf.size
    ptr = 0
    for i in range(lo, stop):
        n_probed = 0
        for j in range(k1):
            if tm[i, j]:
                n_probed += 1
        for j in range(width_n):
            if nm[i, j]:
                n_probed += 1
        n_streamed = n_probed
        for j in range(width_o):
            d = math.sqrt(ob[i, j, 0] * ob[i, j, 0] + ob[i, j, 1] * ob[i, j, 1]) - orad[i, j]
            # pillars far from the drone add a constant below 1e-6 over the samples
            use_po[i, j] = in_pattern[i, j] and d < prm[_SAMPLE_REACH]
            use_ho[i, j] = om[i, j] and d < prm[_OB_HAZARD_REACH]
            n_probed += in_pattern[i, j]
            n_streamed += use_po[i, j] or use_ho[i, j]
        entries = n_probe * n_probed + (n_samples * n_streamed if active[i] else 0)
        if ptr + entries > budget and i > lo:
            return i, ptr
        row_start[i] = ptr
        for q in range(n_probe):
            px, py = probe[q, 0], probe[q, 1]
            for j in range(k1):
                if tm[i, j]:
                    dx = px - tg[i, j, 0]
                    dy = py - tg[i, j, 1]
                    r2 = dx * dx
                    r2 += dy * dy
                    r2_buf[ptr] = fmax(r2, rad2_t)
                    ptr += 1
            for j in range(width_o):
                if in_pattern[i, j]:
                    dx = px - ob[i, j, 0]
                    dy = py - ob[i, j, 1]
                    r2 = dx * dx
                    r2 += dy * dy
                    r2_buf[ptr] = fmax(r2, orad[i, j] * orad[i, j])
                    ptr += 1
            for j in range(width_n):
                if nm[i, j]:
                    dx = px - nb[i, j, 0]
                    dy = py - nb[i, j, 1]
                    r2 = dx * dx
                    r2 += dy * dy
                    r2_buf[ptr] = fmax(r2, rad2_n)
                    ptr += 1
        if not active[i]:
            continue  # an idle drone's velocity is zero: no motion costs
        for j in range(k1):
            if tm[i, j]:
                _r2_to(r2_buf, ptr, xs, ys, tg[i, j, 0], tg[i, j, 1], rad2_t)
                ptr += n_samples
        forbid[i] = False
        for j in range(width_o):
            if use_po[i, j] or use_ho[i, j]:
                a2 = orad[i, j] * orad[i, j]
                if use_ho[i, j]:
                    reach = orad[i, j] + prm[_OB_CLEAR]
                    _r2_marking(r2_buf, ptr, xs, ys, ob[i, j, 0], ob[i, j, 1], a2, forbid[i, 1],
                                reach * reach)  # fmt: skip
                else:
                    _r2_to(r2_buf, ptr, xs, ys, ob[i, j, 0], ob[i, j, 1], a2)
                ptr += n_samples
        for j in range(width_n):
            if nm[i, j]:
                x, y = nb[i, j, 0], nb[i, j, 1]
                # only a neighbour within the clearance of the outer circle can forbid a sample
                if math.sqrt(x * x + y * y) < prm[_NB_CLOSE_REACH]:
                    _r2_marking(r2_buf, ptr, xs, ys, x, y, rad2_n, forbid[i, 0], prm[_NB_CLEAR2])
                else:
                    _r2_to(r2_buf, ptr, xs, ys, x, y, rad2_n)
                ptr += n_samples
    return stop, ptr


@jit
def _sig_m(t_sum, o_sum, theta, ksig, sig0) -> float:
    """M of the pattern field from its sums T and O (prepared_pattern_field)."""
    out = sig(1.0 - t_sum * t_sum, theta, ksig)
    # without pillars sig(O^2) is sig(0) = sig0 exactly: skip its exp
    out = out + (sig(o_sum * o_sum, theta, ksig) if o_sum != 0.0 else sig0)
    out += sig0
    return out


@jit
def _next_state(prev, trk, offset, started, prm) -> int:
    """behavior.next_state for one drone (never failed by the controller itself)."""
    band = prm[_KEEP_EXIT] if prev == KEEPING else prm[_KEEP_ENTER]
    off = offset if trk else 0.0
    if abs(off) <= band:
        engaged = KEEPING
    elif off > 0:
        engaged = APPROACHING
    else:
        engaged = DEPARTING
    out = engaged if trk else SEARCHING
    if not started:
        out = INIT
    if started and prev == INIT:
        out = SEARCHING
    if prev == FAILED:
        out = FAILED
    return out


@jit
def _safety(vx, vy, rx, ry, depth, use, gain):
    """One kind of intruder of grn.safety.safety_filter: project out, then push away."""
    for k in range(use.size):
        if use[k] and depth[k] > 0:
            m = fmax(math.sqrt(rx[k] * rx[k] + ry[k] * ry[k]), 1e-9)
            ux, uy = rx[k] / m, ry[k] / m
            towards = vx * ux + vy * uy
            if towards > 0:
                vx -= towards * ux
                vy -= towards * uy
    px, py = 0.0, 0.0
    started = False
    for k in range(use.size):
        if use[k] and depth[k] > 0:
            m = fmax(math.sqrt(rx[k] * rx[k] + ry[k] * ry[k]), 1e-9)
            ux, uy = rx[k] / m, ry[k] / m
            push = gain * depth[k]
            if started:
                px += push * ux
                py += push * uy
            else:
                px, py = push * ux, push * uy
                started = True
    if started:
        vx -= px
        vy -= py
    return vx, vy


@jit
def _add_k0(acc, logs, at, offset, weight) -> None:
    """``acc[p] += K0 * weight`` from ``logs[at + p]`` for every sample p (one source)."""
    log_r2 = logs[at : at + acc.size]  # a slice: contiguous loads (see _r2_to)
    for p in range(acc.size):
        # logs of floored squared distances from sanitised (finite) positions: never NaN
        acc[p] += k0_of_finite_log_r2(log_r2[p], offset) * weight


@jit
def _add_k0_pair(acc_a, acc_b, logs, at, off_a, w_a, off_b, w_b) -> None:
    """:func:`_add_k0` of two kernels (two lengths) on the same distances."""
    log_r2 = logs[at : at + acc_a.size]
    for p in range(acc_a.size):
        acc_a[p] += k0_of_finite_log_r2(log_r2[p], off_a) * w_a
        acc_b[p] += k0_of_finite_log_r2(log_r2[p], off_b) * w_b


@jit
def finish_tick(
    lo,
    hi,
    tg,
    tm,
    nb,
    nm,
    ob,
    orad,
    om,
    w_pat,
    w_haz,
    in_pattern,
    use_po,
    use_ho,
    tracking,
    dims,
    level,
    enclosed,
    memory,
    state,
    heading,
    search_leg,
    search_time,
    goto_memory,
    turn,
    active,
    sample_xy,
    probe,
    sin_dir,
    cos_dir,
    n_circles,
    prm,
    row_start,
    logs,
    forbid,
    velocity,
    extras,
) -> None:
    """Upper layer, FSM, search heading, motion costs, eq. 10 and safety for rows lo..hi-1.

    ``logs`` holds ln(r2) of the pairs :func:`fill_r2` listed for these rows, read in the same
    order, and ``forbid`` its marks of the samples too close to a neighbour or a pillar.
    Writes ``velocity (n, 3)``, ``extras (3, n)`` (c_c, c_p, offset) and the state arrays.
    """
    k1, width_n, width_o = dims[_DIM_K1], dims[_DIM_N], dims[_DIM_O]
    theta, ksig = prm[_THETA], prm[_KSIG]
    w_t, off_t, off_o = prm[_W_T], prm[_OFF_T], prm[_OFF_O]
    w_s, off_s, w_h, off_h = prm[_W_S], prm[_OFF_S], prm[_W_H], prm[_OFF_H]
    sig0 = sig(0.0, theta, ksig)
    h2 = prm[_H2]
    dt = prm[_DT]
    n_probe = probe.shape[0]
    n_samples = sample_xy.shape[1]
    n_dirs = n_samples // n_circles
    encl = np.empty(k1, np.bool_)
    ob_j = np.empty(width_o, np.int64)
    probe_m = np.empty(n_probe)
    probe_s = np.empty(n_probe)
    depth_n = np.empty(width_n)
    depth_o = np.empty(width_o)
    rx_n, ry_n = np.empty(width_n), np.empty(width_n)
    rx_o, ry_o = np.empty(width_o), np.empty(width_o)
    xs, ys = sample_xy[0], sample_xy[1]
    t_acc, o_acc, ob_hazard = np.empty(n_samples), np.empty(n_samples), np.empty(n_samples)
    nb_spread, nb_hazard = np.empty(n_samples), np.empty(n_samples)
    for i in range(lo, hi):
        trk = tracking[i]
        ptr = row_start[i]
        # ---- the row's sources, in _fill_r2's order
        n_t = 0
        for j in range(k1):
            if tm[i, j]:
                encl[n_t] = enclosed[i, j]  # the pattern is built around these only
                n_t += 1
        n_nb = 0
        for j in range(width_n):
            if nm[i, j]:
                n_nb += 1
        # ---- upper layer: C_C and grad M on the pattern field; spreading at the probe
        for q in range(n_probe):
            t_sum = 0.0
            for j in range(n_t):
                if encl[j]:
                    t_sum += k0_of_log_r2(logs[ptr], off_t) * w_t
                ptr += 1
            o_sum = 0.0
            for j in range(width_o):
                if in_pattern[i, j]:
                    o_sum += k0_of_log_r2(logs[ptr], off_o) * w_pat[i, j]
                    ptr += 1
            spread = 0.0
            for _ in range(n_nb):
                spread += k0_of_log_r2(logs[ptr], off_s) * w_s
                ptr += 1
            probe_m[q] = _sig_m(t_sum, o_sum, theta, ksig, sig0)
            probe_s[q] = spread
        c_c = probe_m[0]
        gx = (probe_m[1] - probe_m[2]) / h2
        gy = (probe_m[3] - probe_m[4]) / h2
        g = fmax(math.sqrt(gx * gx + gy * gy), 1e-12)
        c_p = level[i] if trk else math.nan
        c_p0 = nan_to_num(c_p)
        offset = (c_c - c_p0) / g if trk else 0.0
        extras[0, i], extras[1, i] = c_c, c_p
        extras[2, i] = offset if trk else math.nan

        # ---- FSM and search heading (agent._search_direction)
        started = active[i]
        new = _next_state(state[i], trk, offset, started, prm)
        state[i] = new
        searching = new == SEARCHING
        if searching and started:
            search_time[i] = search_time[i] + dt
        else:
            search_time[i] = 0.0
        if search_time[i] > prm[_LEG_S]:
            search_leg[i] = search_leg[i] + np.pi
            search_time[i] = 0.0
        heading[i] = fclip(heading[i] + turn[i] * prm[_SQRT_DT], -prm[_MAX_TURN], prm[_MAX_TURN])
        if not started:
            velocity[i, 0], velocity[i, 1], velocity[i, 2] = 0.0, 0.0, 0.0
            continue
        if goto_memory[i]:
            mnorm = fmax(math.sqrt(memory[i, 0] * memory[i, 0] + memory[i, 1] * memory[i, 1]), 1e-9)
            sx, sy = memory[i, 0] / mnorm, memory[i, 1] / mnorm
        else:
            head = heading[i] + search_leg[i]
            sx, sy = math.sin(head), math.cos(head)
        n_ob = 0
        for j in range(width_o):
            if use_po[i, j] or use_ho[i, j]:
                ob_j[n_ob] = j
                n_ob += 1

        # ---- motion costs on D directions x C circles, summed per direction
        approaching, departing = new == APPROACHING, new == DEPARTING
        # Each source's terms go into per-sample sums, source by source in _fill_r2's order
        # (the order in which the NumPy code adds them too): contiguous, branch-free loops.
        t_acc[:] = 0.0
        o_acc[:] = 0.0
        ob_hazard[:] = 0.0
        nb_spread[:] = 0.0
        nb_hazard[:] = 0.0
        for j in range(n_t):
            if encl[j] and not searching:
                _add_k0(t_acc, logs, ptr, off_t, w_t)
            ptr += n_samples
        for q in range(n_ob):
            j = ob_j[q]
            if use_po[i, j] and not searching:
                _add_k0(o_acc, logs, ptr, off_o, w_pat[i, j])
            if use_ho[i, j]:
                _add_k0(ob_hazard, logs, ptr, off_h, w_haz[i, j])
            ptr += n_samples
        for _ in range(n_nb):
            # the spreading and hazard kernels share the neighbours' distances
            _add_k0_pair(nb_spread, nb_hazard, logs, ptr, off_s, w_s, off_h, w_h)
            ptr += n_samples
        nb_forbid, ob_forbid = forbid[i, 0], forbid[i, 1]
        best, best_dir, nan_dir = math.inf, 0, -1
        for d in range(n_dirs):
            total = 0.0
            for c in range(n_circles):
                p = d * n_circles + c
                if searching:
                    cost = -(xs[p] * sx + ys[p] * sy)  # progress along the search heading
                else:
                    m = _sig_m(t_acc[p], o_acc[p], theta, ksig, sig0)
                    if approaching:
                        cost = (m - c_c) / g
                    elif departing:
                        cost = -((m - c_c) / g)
                    else:
                        cost = abs(m - c_p0) / g
                forbidden = 0.0
                if nb_forbid[p]:
                    forbidden += prm[_FORBIDDEN]
                if ob_forbid[p]:
                    forbidden += prm[_FORBIDDEN]
                cost = cost + prm[_W_SPREAD] * nb_spread[p]
                cost = cost + prm[_W_HAZARD] * (nb_hazard[p] + ob_hazard[p])
                cost = cost + forbidden
                total = cost if c == 0 else total + cost
            # np.argmin: the first minimum, or the first NaN
            if nan_dir < 0:
                if total != total:
                    nan_dir = d
                elif total < best:
                    best, best_dir = total, d
        if nan_dir >= 0:
            best_dir = nan_dir

        # ---- eq. 10 with the dynamic step (agent._velocity)
        distance = abs(offset)
        braking = math.sqrt(prm[_BRAKE2] * fmax(distance - prm[_BRAKE_MARGIN], 0.0))
        step = fmin(prm[_SPEED_GAIN] * distance, fmax(braking, prm[_HALF_GAIN] * distance))
        step = fclip(step, prm[_MIN_SPEED], prm[_MAX_SPEED])
        nx, ny = gx / g, gy / g
        tx, ty = -ny, nx
        sgx = (probe_s[1] - probe_s[2]) / h2
        sgy = (probe_s[3] - probe_s[4]) / h2
        along = prm[_W_SPREAD] * (sgx * tx + sgy * ty)
        keep_step = fclip(prm[_KEEP_GAIN] * abs(along), 0.0, prm[_KEEP_MAX])
        if not keep_step > prm[_KEEP_DEADBAND]:
            keep_step = 0.0
        keeping = new == KEEPING
        if keeping:
            step = keep_step
        if searching:
            step = prm[_SEARCH_SPEED]
        dh = memory[i, 2] if trk else 0.0
        ks = prm[_K10] * step
        vx = ks * sin_dir[best_dir]
        vy = ks * cos_dir[best_dir]
        vz = prm[_K10] * (prm[_VERTICAL_GAIN] * dh)
        # keeping: close the remaining offset along the field gradient, normal to the contour
        settle_error = offset - prm[_SETTLE_BIAS]
        settle = -prm[_SETTLE_GAIN] * settle_error
        if not abs(settle_error) > prm[_SETTLE_DEADBAND]:
            settle = 0.0
        if not keeping:
            settle = 0.0
        vx += settle * nx
        vy += settle * ny
        # approaching near the pattern: spread along the contour already
        closeness = fclip(1.0 - offset / prm[_APPROACH_SPREAD], 0.0, 1.0)
        slide = fclip(-prm[_KEEP_GAIN] * along, -prm[_KEEP_MAX], prm[_KEEP_MAX])
        slide_c = slide * closeness if approaching and offset < prm[_APPROACH_SPREAD] else 0.0
        vx += slide_c * tx
        vy += slide_c * ty
        # ---- safety filter (grn.safety): neighbours first, then pillars
        for j in range(width_n):
            rx_n[j], ry_n[j] = nb[i, j, 0], nb[i, j, 1]
            depth_n[j] = -1.0
            if nm[i, j]:
                depth_n[j] = prm[_SAFETY_RADIUS] - math.sqrt(rx_n[j] * rx_n[j] + ry_n[j] * ry_n[j])
        vx, vy = _safety(vx, vy, rx_n, ry_n, depth_n, nm[i, :width_n], prm[_SAFETY_GAIN])
        for j in range(width_o):
            rx_o[j], ry_o[j] = ob[i, j, 0], ob[i, j, 1]
            depth_o[j] = -1.0
            if om[i, j]:
                depth_o[j] = (prm[_OB_SAFETY] + orad[i, j]) - math.sqrt(
                    rx_o[j] * rx_o[j] + ry_o[j] * ry_o[j]
                )
        vx, vy = _safety(vx, vy, rx_o, ry_o, depth_o, om[i, :width_o], prm[_SAFETY_GAIN])
        speed = math.sqrt(vx * vx + vy * vy + vz * vz)
        scale = fmin(1.0, prm[_MAX_SPEED] / fmax(speed, 1e-9))
        velocity[i, 0], velocity[i, 1], velocity[i, 2] = vx * scale, vy * scale, vz * scale


# ---------------------------------------------------------------------------------------------
# The level search (grn.pattern.entrapping_pattern) for the rows the cache check marked: the
# same samples, brackets, refinements and decisions, per row (only the fallback's inner
# lattice depends on the other rows, as in NumPy). Only C_P and the enclosed targets are
# produced: the controller uses nothing else of the pattern.
(
    _PS_SAFE,
    _PS_MAX_R,
    _PS_STEP,
    _PS_MARGIN,
    _PS_BAL_TOL,
    _PS_BAL_STEP,
    _PS_MERGE,
    _N_PS,
) = range(8)
# integer settings: refine iterations, balance steps, far stride, lattice end J
_PI_REFINE, _PI_BAL, _PI_FAR, _PI_J, _N_PI = range(5)


@jit
def _map_m(px, py, tx, ty, n_t, ox, oy, oa2, ow, n_o, prm, sig0) -> float:
    """M of one row's pattern map (grn.pattern._Maps.M) at (px, py)."""
    theta, ksig = prm[_THETA], prm[_KSIG]
    rad2_t, w_t, off_t, off_o = prm[_RAD2_T], prm[_W_T], prm[_OFF_T], prm[_OFF_O]
    t_sum = 0.0
    for q in range(n_t):
        dx = px - tx[q]
        dy = py - ty[q]
        r2 = dx * dx
        r2 += dy * dy
        t_sum += k0_of_log_r2(math.log(fmax(r2, rad2_t)), off_t) * w_t
    o_sum = 0.0
    for q in range(n_o):
        dx = px - ox[q]
        dy = py - oy[q]
        r2 = dx * dx
        r2 += dy * dy
        o_sum += k0_of_log_r2(math.log(fmax(r2, oa2[q])), off_o) * ow[q]
    # N is left out of the pattern field; its constant sig(0) term stays
    out = sig(1.0 - t_sum * t_sum, theta, ksig) + sig0
    out += sig(o_sum * o_sum, theta, ksig) if o_sum != 0.0 else sig0
    return out


@jit
def _secant(level, lo_r, lo_m, hi_r, hi_m) -> float:
    """Where the line through (lo_r, lo_m) and (hi_r, hi_m) reaches ``level``."""
    dm = hi_m - lo_m
    frac = (level - lo_m) / dm if dm > 0 else 1.0
    return lo_r + fclip(frac, 0.0, 1.0) * (hi_r - lo_r)


@jit
def _refine(level, lo_r, lo_m, hi_r, hi_m, cx, cy, dx, dy, src, prm, pi, sig0) -> float:
    """Regula falsi inside [lo, hi] on the ray (cx, cy) + r (dx, dy) (_Rays.refine)."""
    tx, ty, n_t, ox, oy, oa2, ow, n_o = src
    for _ in range(pi[_PI_REFINE]):
        r_new = _secant(level, lo_r, lo_m, hi_r, hi_m)
        mm = _map_m(cx + r_new * dx, cy + r_new * dy, tx, ty, n_t, ox, oy, oa2, ow, n_o, prm, sig0)
        if mm >= level:
            hi_r, hi_m = r_new, mm
        else:
            lo_r, lo_m = r_new, mm
    return _secant(level, lo_r, lo_m, hi_r, hi_m)


@jit
def _lattice_r(j, ps) -> float:
    return min(j * ps[_PS_STEP], ps[_PS_MAX_R])


@jit
def _march(level, r_lo, cx, cy, dirs, src, prm, ps, pi, sig0, radius, best, profile) -> None:
    """First crossing of ``level`` on every ray from r_lo (_Rays.march), for one row.

    ``radius`` (NaN where none), ``best`` (largest M seen) and the lattice ``profile`` (NaN
    where not sampled) are written per ray.
    """
    tx, ty, n_t, ox, oy, oa2, ow, n_o = src
    step, max_r, big_j = ps[_PS_STEP], ps[_PS_MAX_R], pi[_PI_J]
    far = pi[_PI_FAR]
    for r in range(dirs.shape[0]):
        dx, dy = dirs[r, 0], dirs[r, 1]
        for j in range(big_j + 1):
            profile[r, j] = math.nan
        radius[r] = math.nan
        r_prev = r_lo[r]
        m_prev = _map_m(
            cx + r_prev * dx, cy + r_prev * dy, tx, ty, n_t, ox, oy, oa2, ow, n_o, prm, sig0
        )
        best[r] = m_prev
        if m_prev >= level:
            radius[r] = r_prev
            continue
        if not r_prev < max_r:
            continue
        j_next = math.floor(r_prev / step + 1e-9) + 1
        n, stride, chunk = 2, 1, 0
        while True:
            got = False
            lo_r = lo_m = hi_r = hi_m = 0.0
            jj = 0
            rr = mm = 0.0
            for q in range(n):
                jj = min(j_next + stride * q, big_j)
                rr = _lattice_r(jj, ps)
                mm = _map_m(
                    cx + rr * dx, cy + rr * dy, tx, ty, n_t, ox, oy, oa2, ow, n_o, prm, sig0
                )
                profile[r, jj] = mm
                if not got and mm >= level:
                    got = True
                    lo_r, lo_m, hi_r, hi_m = r_prev, m_prev, rr, mm
                best[r] = fmax(best[r], mm)
                r_prev, m_prev = rr, mm
            j_next += n * stride
            chunk += 1
            if chunk >= 2:
                n, stride = min(2 * n, 16), far
            if got:
                radius[r] = _refine(
                    level, lo_r, lo_m, hi_r, hi_m, cx, cy, dx, dy, src, prm, pi, sig0
                )
                break
            if not jj < big_j:
                break


@jit
def _imbalance(cx, cy, rad, dirs, seg) -> float:
    """|arc-length centroid of the contour - centre| / mean radius (grn.pattern._imbalance)."""
    nr = dirs.shape[0]
    sx, sy = 0.0, 0.0
    for r in range(nr):
        s = (r + 1) % nr
        px, py = cx + rad[r] * dirs[r, 0], cy + rad[r] * dirs[r, 1]
        qx, qy = cx + rad[s] * dirs[s, 0], cy + rad[s] * dirs[s, 1]
        dx, dy = qx - px, qy - py
        seg[r] = math.sqrt(dx * dx + dy * dy)
        mx, my = 0.5 * (qx + px), 0.5 * (qy + py)
        if r == 0:
            sx, sy = mx * seg[r], my * seg[r]
        else:
            sx += mx * seg[r]
            sy += my * seg[r]
    total = fmax(pairwise_sum(seg, 0, nr), 1e-12)
    gx, gy = sx / total - cx, sy / total - cy
    mean = pairwise_sum(rad, 0, nr) / nr
    return math.sqrt(gx * gx + gy * gy) / fmax(mean, 1e-12)


@jit
def _argmax(a, n) -> int:
    """``np.argmax`` of ``a[:n]``: the first maximum, or the first NaN."""
    best, at = a[0], 0
    if best != best:
        return 0
    for q in range(1, n):
        v = a[q]
        if v != v:
            return q
        if v > best:
            best, at = v, q
    return at


@jit
def pattern_levels(
    tg, tm, ob, orad, w_pat, in_pattern, k1, width_o, miss, prm, ps, pi, ring, disc, dirs, lin,
    level, enclosed,
) -> None:  # fmt: skip
    """C_P and the enclosed targets of the ``miss`` rows (entrapping_pattern, module doc)."""
    nr = dirs.shape[0]
    big_j = pi[_PI_J]
    safe, max_r, step, margin = ps[_PS_SAFE], ps[_PS_MAX_R], ps[_PS_STEP], ps[_PS_MARGIN]
    sig0 = sig(0.0, prm[_THETA], prm[_KSIG])
    rows = np.flatnonzero(miss)
    n_rows = rows.size
    use = np.zeros((n_rows, k1), np.bool_)
    tx, ty = np.empty((n_rows, k1)), np.empty((n_rows, k1))
    n_t = np.zeros(n_rows, np.int64)
    ox, oy = np.empty((n_rows, max(width_o, 1))), np.empty((n_rows, max(width_o, 1)))
    oa2, ow = np.empty((n_rows, max(width_o, 1))), np.empty((n_rows, max(width_o, 1)))
    oa = np.empty((n_rows, max(width_o, 1)))
    n_o = np.zeros(n_rows, np.int64)
    centre = np.empty((n_rows, 2))
    lvl = np.empty(n_rows)
    r_lo = np.empty((n_rows, nr))
    rad = np.empty((n_rows, nr))
    best = np.empty((n_rows, nr))
    profile = np.empty((n_rows, nr, big_j + 1))
    closed = np.zeros(n_rows, np.bool_)
    reach = np.zeros((k1, k1), np.bool_)
    m_ring = np.empty(ring.shape[0])
    seg = np.empty(nr)
    for li in range(n_rows):
        i = rows[li]
        # group the targets by single linkage; the pattern is built around the nearest group
        for a in range(k1):
            for b in range(k1):
                reach[a, b] = False
                if tm[i, a] and tm[i, b]:
                    dx = tg[i, a, 0] - tg[i, b, 0]
                    dy = tg[i, a, 1] - tg[i, b, 1]
                    reach[a, b] = math.sqrt(dx * dx + dy * dy) <= ps[_PS_MERGE]
        for c in range(k1):  # transitive closure (NumPy: repeated squaring, same result)
            for a in range(k1):
                if reach[a, c]:
                    for b in range(k1):
                        if reach[c, b]:
                            reach[a, b] = True
        nearest, d_near = 0, math.inf
        for a in range(k1):
            if tm[i, a]:
                d = math.sqrt(tg[i, a, 0] * tg[i, a, 0] + tg[i, a, 1] * tg[i, a, 1])
                if d < d_near:
                    nearest, d_near = a, d
        count = 0
        cx, cy = 0.0, 0.0
        for a in range(k1):
            use[li, a] = reach[nearest, a] and tm[i, a]
            if use[li, a]:
                tx[li, count], ty[li, count] = tg[i, a, 0], tg[i, a, 1]
                cx += tg[i, a, 0]
                cy += tg[i, a, 1]
                count += 1
        n_t[li] = count
        cx, cy = cx / count, cy / count
        centre[li, 0], centre[li, 1] = cx, cy
        q = 0
        for j in range(width_o):
            if in_pattern[i, j]:
                ox[li, q], oy[li, q] = ob[i, j, 0], ob[i, j, 1]
                oa[li, q], oa2[li, q] = orad[i, j], orad[i, j] * orad[i, j]
                ow[li, q] = w_pat[i, j]
                q += 1
        n_o[li] = q
        src = (tx[li], ty[li], count, ox[li], oy[li], oa2[li], ow[li], q)

        # safe-distance bound: the largest M on the safe circles (_rim_max)
        peak = -math.inf
        for a in range(count):
            for s in range(ring.shape[0]):
                m_ring[s] = _map_m(tx[li, a] + ring[s, 0], ty[li, a] + ring[s, 1], *src, prm, sig0)
            ns = ring.shape[0]
            j = _argmax(m_ring, ns)
            y0, ym, yp = m_ring[j], m_ring[(j - 1) % ns], m_ring[(j + 1) % ns]
            curv = ym - 2.0 * y0 + yp
            # a parabola through the best sample and its neighbours finds the peak between
            pk = y0 - ((yp - ym) * (yp - ym) / (8.0 * curv) if curv < 0 else 0.0)
            peak = fmax(peak, pk)
        any_into = False
        for a in range(count):
            for o in range(n_o[li]):
                dx, dy = ox[li, o] - tx[li, a], oy[li, o] - ty[li, a]
                if math.sqrt(dx * dx + dy * dy) < safe + oa[li, o]:
                    any_into = True
        if any_into:
            # an obstacle reaching into a safe disc can put M's maximum inside it
            md = -math.inf
            for a in range(count):
                for s in range(disc.shape[0]):
                    md = fmax(
                        md,
                        _map_m(tx[li, a] + disc[s, 0], ty[li, a] + disc[s, 1], *src, prm, sig0),
                    )
            ml = -math.inf
            for a in range(count):
                for o in range(n_o[li]):
                    offx, offy = ox[li, o] - tx[li, a], oy[li, o] - ty[li, a]
                    a_r = oa[li, o]
                    if not math.sqrt(offx * offx + offy * offy) < safe + a_r:
                        continue
                    dist = fmax(math.sqrt(offx * offx + offy * offy), 1e-9)
                    s0 = fclip(dist - a_r - 0.5, 0.0, safe)
                    s1 = fclip(dist + a_r, 0.0, safe)
                    ux, uy = offx / dist, offy / dist
                    for t in range(lin.size):
                        s = s0 + (s1 - s0) * lin[t]
                        ml = fmax(
                            ml, _map_m(tx[li, a] + s * ux, ty[li, a] + s * uy, *src, prm, sig0)
                        )
            peak = fmax(peak, fmax(md, ml))
        lvl[li] = peak + margin

        # rays start where they leave the safe disc holding the centre
        for r in range(nr):
            far = 0.0
            for a in range(count):
                wx, wy = tx[li, a] - cx, ty[li, a] - cy
                ww = wx * wx + wy * wy
                if ww < safe * safe:
                    bd = wx * dirs[r, 0] + wy * dirs[r, 1]
                    ex = bd + math.sqrt(fmax(bd * bd - ww + safe * safe, 0.0))
                    far = fmax(far, ex)
            r_lo[li, r] = fmin(far, max_r)
        _march(lvl[li], r_lo[li], cx, cy, dirs, src, prm, ps, pi, sig0, rad[li], best[li],
               profile[li])  # fmt: skip
        closed[li] = True
        for r in range(nr):
            if not math.isfinite(rad[li, r]):
                closed[li] = False

    # infeasible rows: the largest closed level, searched from the centre outward; the inner
    # lattice sampled is as deep as the deepest start among these rows (as in NumPy)
    deepest = -math.inf
    for li in range(n_rows):
        if not closed[li]:
            for r in range(nr):
                deepest = fmax(deepest, r_lo[li, r])
    n_in = 0
    if deepest > -math.inf:
        n_in = min(math.ceil(deepest / step - 1e-9) + 1, big_j + 1)
    for li in range(n_rows):
        if closed[li]:
            continue
        cx, cy = centre[li, 0], centre[li, 1]
        src = (tx[li], ty[li], n_t[li], ox[li], oy[li], oa2[li], ow[li], n_o[li])
        fb = math.inf
        for r in range(nr):
            if not math.isfinite(rad[li, r]):
                fb = fmin(fb, best[li, r])
        fb -= margin
        lvl[li] = fb
        for r in range(nr):
            prof = profile[li, r]
            dx, dy = dirs[r, 0], dirs[r, 1]
            for j in range(n_in):
                if prof[j] != prof[j]:
                    rr = _lattice_r(j, ps)
                    prof[j] = _map_m(cx + rr * dx, cy + rr * dy, *src, prm, sig0)
            radius = math.nan
            last = -1
            for j in range(big_j + 1):
                if prof[j] >= fb:
                    if j == 0:
                        radius = 0.0
                    else:
                        lo_j = last if last >= 0 else j
                        radius = _refine(fb, _lattice_r(lo_j, ps), prof[lo_j], _lattice_r(j, ps),
                                         prof[j], cx, cy, dx, dy, src, prm, pi, sig0)  # fmt: skip
                    break
                if prof[j] == prof[j]:
                    last = j
            if not math.isfinite(radius):
                # sampling can miss the limiting ray's peak by a hair: take its best sample
                best_j, best_v = 0, -math.inf
                for j in range(big_j + 1):
                    v = prof[j] if prof[j] == prof[j] else -math.inf
                    if v > best_v:
                        best_j, best_v = j, v
                radius = _lattice_r(best_j, ps)
            rad[li, r] = radius

    # balance: raise the level in a few bounded steps while the contour stays closed
    new_rad = np.empty(nr)
    new_best = np.empty(nr)
    new_prof = np.empty((nr, big_j + 1))
    for li in range(n_rows):
        i = rows[li]
        cx, cy = centre[li, 0], centre[li, 1]
        if closed[li] and _imbalance(cx, cy, rad[li], dirs, seg) > ps[_PS_BAL_TOL]:
            src = (tx[li], ty[li], n_t[li], ox[li], oy[li], oa2[li], ow[li], n_o[li])
            cur_lvl = lvl[li]
            cur_rad = rad[li].copy()
            for _ in range(pi[_PI_BAL]):
                cur_lvl = cur_lvl + ps[_PS_BAL_STEP]
                # a higher level is first reached beyond the lower one's crossing
                _march(cur_lvl, cur_rad, cx, cy, dirs, src, prm, ps, pi, sig0, new_rad, new_best,
                       new_prof)  # fmt: skip
                ok = True
                for r in range(nr):
                    if not math.isfinite(new_rad[r]):
                        ok = False
                if not ok:
                    break
                if _imbalance(cx, cy, new_rad, dirs, seg) <= ps[_PS_BAL_TOL]:
                    lvl[li] = cur_lvl
                    break
                cur_rad[:] = new_rad
        level[i] = lvl[li]
        for a in range(k1):
            enclosed[i, a] = use[li, a]


def _k0_inverse_ok(radius: float, length: float) -> bool:
    """Whether sources of this radius use the K0 table in the NumPy code (not scipy's K0)."""
    return min(radius, 1.0) / length >= 1e-6


class CompiledTick:
    """The compiled :meth:`VgrnController.act`: work buffers, the C_P cache and the constants.

    The controller state (memory, FSM state, search heading, ...) stays on the controller, in
    the same arrays as the NumPy path, updated in place.
    """

    def __init__(self, controller: VgrnController) -> None:
        prm = controller.params
        fp, mp = prm.field, prm.motion
        for radius, length, what in (
            (fp.target_radius_m, fp.target_length_m, "target"),
            (fp.neighbour_radius_m, mp.spread_length_m, "spreading"),
            (fp.neighbour_radius_m, mp.hazard_length_m, "hazard"),
            (MIN_PILLAR_RADIUS_M, fp.obstacle_length_m, "obstacle"),
            (MIN_PILLAR_RADIUS_M, mp.hazard_length_m, "pillar hazard"),
        ):
            if not _k0_inverse_ok(radius, length):
                raise ConfigError(
                    f"kernels 'compiled' need {what} sources of at least 1e-6 diffusion lengths"
                )
        self.field_params = fp
        sampling = prm.sampling
        self.n_circles = int(sampling.n_circles)
        # x and y of the motion samples as two contiguous rows, for the per-source loops
        self.sample_xy = np.ascontiguousarray(controller._samples.T, dtype=np.float64)
        self.probe = np.ascontiguousarray(controller._probe, dtype=np.float64)
        angles = sampling.angles
        # NumPy's own sin/cos of the direction angles: eq. 10 then matches bit for bit
        self.sin_dir, self.cos_dir = np.sin(angles), np.cos(angles)
        self.obstacle_length = fp.obstacle_length_m
        self.hazard_length = mp.hazard_length_m
        self.sigma = mp.search_turn_sigma
        self._shape: tuple[int, ...] = ()
        self._cache_shape: tuple[int, int, int] = (0, 0, 0)
        self.runner = BlockRunner(controller.threads, "vgrn")

    def reset(self, controller: VgrnController, n_drones: int) -> None:
        """Constants that depend on the mission; an empty cache."""
        prm, m = controller.params, controller.mission
        fp, mp, fsm = prm.field, prm.motion, prm.fsm
        reach_max = float(prm.sampling.radii[-1])
        values = {
            _DT: m.control_dt,
            _SQRT_DT: np.sqrt(m.control_dt),
            _MAX_DZ: mp.neighbour_max_dz_m,
            _LOST_TIMEOUT: fsm.lost_timeout_s,
            _REACHED: mp.reached_m,
            _REACH_TARGET: mp.obstacle_reach_target_m,
            _REUSE: mp.pattern_reuse_m,
            _THETA: fp.theta,
            _KSIG: fp.k,
            _RAD2_T: fp.target_radius_m * fp.target_radius_m,
            _W_T: 1.0 / float(scipy.special.k0(fp.target_radius_m / fp.target_length_m)),
            _OFF_T: k0_offset(fp.target_length_m),
            _OFF_O: k0_offset(fp.obstacle_length_m),
            _RAD2_N: fp.neighbour_radius_m * fp.neighbour_radius_m,
            _W_S: 1.0 / float(scipy.special.k0(fp.neighbour_radius_m / mp.spread_length_m)),
            _OFF_S: k0_offset(mp.spread_length_m),
            _W_H: 1.0 / float(scipy.special.k0(fp.neighbour_radius_m / mp.hazard_length_m)),
            _OFF_H: k0_offset(mp.hazard_length_m),
            _H2: 2 * mp.gradient_step_m,
            _KEEP_ENTER: fsm.keep_enter_m,
            _KEEP_EXIT: fsm.keep_exit_m,
            _SAMPLE_REACH: prm.sampling.radii[-1] + mp.sample_obstacle_reach_m,
            _NB_CLOSE_REACH: reach_max + mp.neighbour_clearance_m,
            _NB_CLEAR2: mp.neighbour_clearance_m * mp.neighbour_clearance_m,
            _OB_HAZARD_REACH: reach_max + 4.0 * mp.hazard_length_m,
            _OB_CLEAR: mp.obstacle_clearance_m,
            _FORBIDDEN: mp.forbidden_cost,
            _W_SPREAD: mp.w_spread,
            _W_HAZARD: mp.w_hazard,
            _LEG_S: mp.search_leg_s,
            _MAX_TURN: mp.search_max_turn_rad,
            _SPEED_GAIN: mp.speed_gain,
            _BRAKE2: 2.0 * mp.brake_decel,
            _BRAKE_MARGIN: mp.brake_margin_m,
            _HALF_GAIN: 0.5 * mp.speed_gain,
            _MIN_SPEED: m.min_speed,
            _MAX_SPEED: m.max_speed,
            _KEEP_GAIN: mp.keep_gain,
            _KEEP_MAX: mp.keep_max_speed,
            _KEEP_DEADBAND: mp.keep_deadband_mps,
            _SEARCH_SPEED: min(mp.search_speed, m.max_speed),
            _VERTICAL_GAIN: mp.vertical_gain,
            _K10: mp.k,
            _SETTLE_BIAS: mp.settle_bias_m,
            _SETTLE_DEADBAND: mp.settle_deadband_m,
            _SETTLE_GAIN: mp.settle_gain,
            _APPROACH_SPREAD: mp.approach_spread_m,
            _SAFETY_RADIUS: mp.safety_radius_m,
            _OB_SAFETY: mp.obstacle_safety_m,
            _SAFETY_GAIN: mp.safety_gain,
            _MIN_PILLAR: MIN_PILLAR_RADIUS_M,
        }
        self.prm = np.zeros(_N_PARAMS)
        for slot, value in values.items():
            self.prm[slot] = value
        self.no_yaw = np.zeros(n_drones)
        self._pattern_settings(controller.pattern_params)
        self._shape = ()
        self._grow_cache(n_drones, 0, 0, fresh=True)

    def _pattern_settings(self, pp: PatternParams) -> None:
        """The level search's settings and sample offsets, computed as grn.pattern does."""
        self.ps = np.zeros(_N_PS)
        self.ps[_PS_SAFE] = pp.safe_distance_m
        self.ps[_PS_MAX_R] = pp.max_radius_m
        self.ps[_PS_STEP] = pp.radial_step_m
        self.ps[_PS_MARGIN] = pp.level_margin
        self.ps[_PS_BAL_TOL] = pp.balance_tolerance
        self.ps[_PS_BAL_STEP] = pp.balance_level_step
        self.ps[_PS_MERGE] = pp.merge_factor * pp.safe_distance_m
        self.pi = np.zeros(_N_PI, dtype=np.int64)
        self.pi[_PI_REFINE] = pp.refine_iterations
        self.pi[_PI_BAL] = pp.balance_steps
        self.pi[_PI_FAR] = max(round(pp.far_step_m / pp.radial_step_m), 1)
        self.pi[_PI_J] = int(np.ceil(pp.max_radius_m / pp.radial_step_m - 1e-9))
        n = pp.n_safe_samples
        ang = np.linspace(0.0, 2.0 * np.pi, n, endpoint=False)
        self.ring = pp.safe_distance_m * np.stack([np.cos(ang), np.sin(ang)], axis=-1)
        fr = np.linspace(0.0, 1.0, 16, endpoint=False)
        ang_d = ang[:: max(n // 90, 1)]
        unit = np.stack([np.cos(ang_d), np.sin(ang_d)], axis=-1)[None]
        self.disc = np.ascontiguousarray(
            (pp.safe_distance_m * fr[:, None, None] * unit).reshape(-1, 2)
        )
        ray_angles = np.linspace(0.0, 2.0 * np.pi, pp.n_rays, endpoint=False)
        self.dirs = np.stack([np.cos(ray_angles), np.sin(ray_angles)], axis=-1)
        self.line = np.linspace(0.0, 1.0, 32)

    # ------------------------------------------------------------------ buffers
    def _grow_cache(self, n: int, k1: int, ko: int, fresh: bool = False) -> None:
        """Cache arrays for up to ``k1`` target and ``ko`` pillar columns, content kept."""
        if not fresh and (n, k1, ko) == self._cache_shape:
            return
        fresh = fresh or n != self._cache_shape[0]
        old = None if fresh else (self.key_t, self.key_o, self.key_r, self.old_tm, self.old_pm,
                                  self.enclosed)  # fmt: skip
        self.key_t = np.zeros((n, k1, 2))
        self.key_o = np.zeros((n, ko, 2))
        self.key_r = np.zeros((n, ko))
        self.old_tm = np.zeros((n, k1), bool)
        self.old_pm = np.zeros((n, ko), bool)
        self.enclosed = np.zeros((n, k1), bool)
        if old is None:
            self.level = np.full(n, np.nan)
            self.cache_dims = np.full(2, -1, dtype=np.int64)  # no cached row yet
        else:
            ok1, oko = old[0].shape[1], old[1].shape[1]
            self.key_t[:, :ok1] = old[0]
            self.key_o[:, :oko] = old[1]
            self.key_r[:, :oko] = old[2]
            self.old_tm[:, :ok1] = old[3]
            self.old_pm[:, :oko] = old[4]
            self.enclosed[:, :ok1] = old[5]
        self._cache_shape = (n, k1, ko)

    def _buffers(self, n: int, kt: int, kn: int, ko: int) -> None:
        shape = (n, kt, kn, ko)
        if shape == self._shape:
            return
        k1 = max(kt, 1) + 1
        self.tg, self.tm = np.zeros((n, k1, 3)), np.zeros((n, k1), bool)
        self.nb, self.nm = np.zeros((n, kn, 3)), np.zeros((n, kn), bool)
        self.ob, self.om = np.zeros((n, ko, 3)), np.zeros((n, ko), bool)
        self.orad, self.w_pat, self.w_haz = np.ones((n, ko)), np.zeros((n, ko)), np.zeros((n, ko))
        self.in_pattern = np.zeros((n, ko), bool)
        self.use_po, self.use_ho = np.zeros((n, ko), bool), np.zeros((n, ko), bool)
        self.row_start = np.zeros(n, dtype=np.int64)
        # room for the (point, source) pairs of a few rows, and always for one whole row
        points = self.sample_xy.shape[1] + self.probe.shape[0]
        size = max(points * (k1 + kn + ko), _ROWS_BUFFER_ENTRIES)
        self.r2 = [np.empty(size) for _ in range(self.runner.threads)]  # one per thread
        # samples too close to a neighbour (0) or a pillar (1), per row
        self.forbid = np.zeros((n, 2, self.sample_xy.shape[1]), bool)
        self.pob, self.prad, self.pm = (
            np.zeros((n, ko, 3)),
            np.ones((n, ko)),
            np.zeros((n, ko), bool),
        )
        self.tracking, self.seen, self.miss = (np.zeros(n, bool) for _ in range(3))
        self.dims = np.zeros(6, dtype=np.int64)
        # K0 of the radii where no pillar is seen: never read, so any value does
        self.k0_unseen = np.ones((n, ko))
        _, ck1, cko = self._cache_shape
        self._grow_cache(n, max(k1, ck1), max(ko, cko))
        self._shape = shape

    # ------------------------------------------------------------------ the tick
    def act(self, ctrl: VgrnController, p: Perception, active: np.ndarray) -> Command:
        """:meth:`VgrnController.act` (same inputs, state and result)."""
        n = p.n_drones
        # The NumPy path's only draw (agent._search_direction), same call; nothing else in a
        # tick draws, so drawing first consumes the stream in the same order.
        turn = ctrl.rng.normal(0.0, self.sigma, n)
        # one memory layout and dtype per argument: each other one would compile the kernels anew
        f64, contiguous = np.float64, np.ascontiguousarray
        targets = contiguous(p.targets, dtype=f64)
        neighbours = contiguous(p.neighbours, dtype=f64)
        obstacles = contiguous(p.obstacles, dtype=f64)
        radius = contiguous(p.obstacle_radius, dtype=f64)
        kt, kn, ko = targets.shape[1], neighbours.shape[1], obstacles.shape[1]
        self._buffers(n, kt, kn, ko)
        obstacle_mask = contiguous(p.obstacle_mask, dtype=bool)
        if obstacle_mask.any():
            # 1 / K0(radius / length) needs SciPy's exact K0, as prepare_sources does; only
            # the seen pillars' values are read (the padded columns are most of the table)
            r = np.maximum(radius[obstacle_mask], MIN_PILLAR_RADIUS_M)
            k0_pattern, k0_hazard = np.ones((n, ko)), np.ones((n, ko))
            k0_pattern[obstacle_mask] = scipy.special.k0(r / self.obstacle_length)
            k0_hazard[obstacle_mask] = scipy.special.k0(r / self.hazard_length)
        else:
            k0_pattern = k0_hazard = self.k0_unseen
        yaw = p.own_yaw_rate
        active = contiguous(active, dtype=bool)
        n_miss = prepare_tick(
            targets,
            contiguous(p.target_mask, dtype=bool),
            neighbours,
            contiguous(p.neighbour_mask, dtype=bool),
            obstacles,
            radius,
            obstacle_mask,
            k0_pattern,
            k0_hazard,
            contiguous(p.own_velocity, dtype=f64),
            self.no_yaw if yaw is None else contiguous(yaw, dtype=f64),
            yaw is not None,
            ctrl.memory,
            ctrl.ever_seen,
            ctrl.lost_time,
            ctrl.goto_memory,
            ctrl.state,
            self.prm,
            self.tg,
            self.tm,
            self.nb,
            self.nm,
            self.ob,
            self.orad,
            self.om,
            self.w_pat,
            self.w_haz,
            self.in_pattern,
            self.pob,
            self.prad,
            self.pm,
            self.tracking,
            self.seen,
            self.dims,
            self.key_t,
            self.key_o,
            self.key_r,
            self.old_tm,
            self.old_pm,
            self.level,
            self.enclosed,
            self.cache_dims,
            self.miss,
        )
        if n_miss:
            self._recompute_levels(ctrl)
        velocity = np.empty((n, 3))
        extras = np.empty((3, n))
        # Rows are independent from here on (each writes its own row of every array), so
        # the threads' blocks give the same bits as one pass over all rows.
        blocks = row_blocks(n, self.runner.threads, _MIN_ROWS_PER_THREAD)
        self.runner.map(
            self._finish_rows,
            [(ctrl, lo, hi, buf, turn, active, velocity, extras)
             for (lo, hi), buf in zip(blocks, self.r2, strict=False)],
        )  # fmt: skip
        return Command(
            velocity=velocity,
            yaw_rate=np.zeros(n),
            state=ctrl.state.copy(),
            extras={"c_c": extras[0], "c_p": extras[1], "pattern_offset_m": extras[2]},
        )

    def _finish_rows(
        self,
        ctrl: VgrnController,
        lo: int,
        stop: int,
        buffer: np.ndarray,
        turn: np.ndarray,
        active: np.ndarray,
        velocity: np.ndarray,
        extras: np.ndarray,
    ) -> None:
        """Rows lo..stop-1 after the cache check, a buffer's worth of rows at a time: their
        squared distances, NumPy's log of them, then :func:`finish_tick`."""
        while lo < stop:
            hi, used = fill_r2(
                lo, stop, self.tg, self.tm, self.nb, self.nm, self.ob, self.orad, self.om,
                self.in_pattern, self.dims, active, self.sample_xy, self.probe, self.prm,
                self.use_po, self.use_ho, self.row_start, buffer, self.forbid,
            )  # fmt: skip
            logs = buffer[:used]
            np.log(logs, out=logs)
            finish_tick(
                lo,
                hi,
                self.tg,
                self.tm,
                self.nb,
                self.nm,
                self.ob,
                self.orad,
                self.om,
                self.w_pat,
                self.w_haz,
                self.in_pattern,
                self.use_po,
                self.use_ho,
                self.tracking,
                self.dims,
                self.level,
                self.enclosed,
                ctrl.memory,
                ctrl.state,
                ctrl.heading,
                ctrl.search_leg,
                ctrl.search_time,
                ctrl.goto_memory,
                turn,
                active,
                self.sample_xy,
                self.probe,
                self.sin_dir,
                self.cos_dir,
                self.n_circles,
                self.prm,
                self.row_start,
                logs,
                self.forbid,
                velocity,
                extras,
            )
            lo = hi

    def _recompute_levels(self, ctrl: VgrnController) -> None:
        """C_P of the rows the cache check marked, by the compiled level search."""
        pattern_levels(
            self.tg,
            self.tm,
            self.ob,
            self.orad,
            self.w_pat,
            self.in_pattern,
            int(self.dims[_DIM_K1]),
            int(self.dims[_DIM_O]),
            self.miss,
            self.prm,
            self.ps,
            self.pi,
            self.ring,
            self.disc,
            self.dirs,
            self.line,
            self.level,
            self.enclosed,
        )

    def levels_of(
        self,
        targets: np.ndarray,
        target_mask: np.ndarray,
        obstacles: np.ndarray,
        radius: np.ndarray,
        obstacle_mask: np.ndarray,
    ) -> tuple[np.ndarray, np.ndarray]:
        """C_P ``(B,)`` and the enclosed targets ``(B, K)`` of every row by the compiled level
        search: ``entrapping_pattern(...).level`` and ``.enclosed`` for rows with a target, as
        the cache calls it (radii > 0 where masked in; after :meth:`reset`)."""
        targets = np.ascontiguousarray(targets, dtype=np.float64)
        obstacles = np.ascontiguousarray(obstacles, dtype=np.float64)
        radius = np.ascontiguousarray(np.broadcast_to(radius, obstacle_mask.shape), np.float64)
        target_mask = np.ascontiguousarray(target_mask, dtype=bool)
        obstacle_mask = np.ascontiguousarray(obstacle_mask, dtype=bool)
        b, k = target_mask.shape
        safe_radius = np.where(obstacle_mask, radius, 1.0)
        weight = np.where(
            obstacle_mask, 1.0 / scipy.special.k0(safe_radius / self.obstacle_length), 0.0
        )
        level, enclosed = np.full(b, np.nan), np.zeros((b, k), bool)
        pattern_levels(
            targets,
            target_mask,
            obstacles,
            safe_radius,
            weight,
            obstacle_mask,
            k,
            obstacle_mask.shape[1],
            target_mask.any(axis=1),
            self.prm,
            self.ps,
            self.pi,
            self.ring,
            self.disc,
            self.dirs,
            self.line,
            level,
            enclosed,
        )
        return level, enclosed
