"""Compiled V-GRN controller tick: :meth:`vgswarm.agent.VgrnController.act` in two Numba passes.

``prepare_tick`` sanitises the perception (the same masks, compaction and column layout as
:func:`vgswarm.percepts.sanitised`), applies the level mask to neighbours, propagates and
updates the target memory, picks the pillars that shape the pattern, runs the pattern-level
cache check of :class:`vgswarm.grn.pattern_cache.PatternLevelCache` (same keys, same staleness
rule, same recompute-all on a change of width) and lists the squared distances of every
(point, source) pair the field kernels need. The rows it marks get C_P from the NumPy
:func:`vgswarm.grn.pattern.entrapping_pattern` (same call on the same arrays), and one NumPy
``np.log`` pass takes every logarithm (SIMD: several times faster than a scalar log per pair,
and the NumPy path's own routine). Then ``finish_tick`` does the rest row by row: the pattern
field probe (C_C and its gradient), the FSM, the search heading, the 900 motion-sample costs,
the best direction, eq. 10 with the keeping / settling / sliding terms, the safety filter and
the speed clip.

Arithmetic follows the NumPy code operation by operation (same K0 table and interpolation, the
sigmoid as SciPy computes it, sums in the same order), so results agree to the last bits of
``cos`` and of the sums that BLAS (matmul) may order otherwise. The one deliberate difference:
garbage (NaN) in a masked slot of an uncompacted perception never reaches a result here,
whereas the NumPy safety filter multiplies it by zero (giving NaN) when any row has an
intruder.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np
import scipy.special

from vgswarm.behavior import APPROACHING, DEPARTING, FAILED, INIT, KEEPING, SEARCHING
from vgswarm.compiled import jit
from vgswarm.compiled.field import (
    fclip,
    fmax,
    fmin,
    k0_of_log_r2,
    k0_offset,
    nan_to_num,
    sig,
)
from vgswarm.errors import ConfigError
from vgswarm.grn.pattern import entrapping_pattern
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

# dims: K (sanitised target columns), K1 (with the memory), neighbour, obstacle and pattern
# obstacle columns, entries of the squared-distance list
_DIM_K, _DIM_K1, _DIM_N, _DIM_O, _DIM_PO, _DIM_R2 = range(6)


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
    active,
    samples,
    probe,
    use_po,
    use_ho,
    row_start,
    r2_buf,
) -> int:
    """Sanitise, track, select the pattern's pillars and check the C_P cache (module doc).

    Writes the work buffers and the state arrays in place; returns the number of rows whose
    C_P must be recomputed (flagged in ``miss``). Also lists every squared distance whose
    logarithm the field kernels need in ``r2_buf`` (see :func:`_fill_r2`), ``dims[5]`` long.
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
    dims[_DIM_R2] = _fill_r2(
        tg, tm, nb, nm, ob, orad, om, in_pattern, k1, width_n, width_o, active, samples, probe,
        prm, use_po, use_ho, row_start, r2_buf,
    )  # fmt: skip
    return n_miss


@jit
def _fill_r2(
    tg, tm, nb, nm, ob, orad, om, in_pattern, k1, width_n, width_o, active, samples, probe, prm,
    use_po, use_ho, row_start, r2_buf,
) -> int:  # fmt: skip
    """Squared distances (floored at the source radius) of every (point, source) pair whose
    K0 the tick needs, in the order :func:`finish_tick` reads their logarithms.

    NumPy then takes all the logarithms in one SIMD pass (the NumPy path's own ``np.log``,
    several times faster than a scalar log per pair, and bit-identical to it). Per row: the 5
    probe points x (valid targets, pattern pillars, neighbours); then, for a started drone,
    the motion samples x (valid targets, pillars near enough for the pattern or the hazard
    term, neighbours). Returns the number of entries.
    """
    n = tm.shape[0]
    rad2_t, rad2_n = prm[_RAD2_T], prm[_RAD2_N]
    ptr = 0
    for i in range(n):
        row_start[i] = ptr
        for j in range(width_o):
            d = math.sqrt(ob[i, j, 0] * ob[i, j, 0] + ob[i, j, 1] * ob[i, j, 1]) - orad[i, j]
            # pillars far from the drone add a constant below 1e-6 over the samples
            use_po[i, j] = in_pattern[i, j] and d < prm[_SAMPLE_REACH]
            use_ho[i, j] = om[i, j] and d < prm[_OB_HAZARD_REACH]
        for q in range(probe.shape[0] + samples.shape[0]):
            is_probe = q < probe.shape[0]
            if not is_probe and not active[i]:
                break  # an idle drone's velocity is zero: no motion costs
            if is_probe:
                px, py = probe[q, 0], probe[q, 1]
            else:
                px, py = samples[q - probe.shape[0], 0], samples[q - probe.shape[0], 1]
            for j in range(k1):
                if tm[i, j]:
                    dx = px - tg[i, j, 0]
                    dy = py - tg[i, j, 1]
                    r2 = dx * dx
                    r2 += dy * dy
                    r2_buf[ptr] = fmax(r2, rad2_t)
                    ptr += 1
            for j in range(width_o):
                if in_pattern[i, j] if is_probe else (use_po[i, j] or use_ho[i, j]):
                    dx = px - ob[i, j, 0]
                    dy = py - ob[i, j, 1]
                    r2 = dx * dx
                    r2 += dy * dy
                    a2 = orad[i, j] * orad[i, j]
                    r2_buf[ptr] = fmax(r2, a2)
                    ptr += 1
            for j in range(width_n):
                if nm[i, j]:
                    dx = px - nb[i, j, 0]
                    dy = py - nb[i, j, 1]
                    r2 = dx * dx
                    r2 += dy * dy
                    r2_buf[ptr] = fmax(r2, rad2_n)
                    ptr += 1
    return ptr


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
def finish_tick(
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
    samples,
    probe,
    sin_dir,
    cos_dir,
    n_circles,
    prm,
    row_start,
    logs,
    velocity,
    extras,
) -> None:
    """Upper layer, FSM, search heading, motion costs, eq. 10 and safety for every row.

    ``logs`` holds ln(r2) of the pairs :func:`_fill_r2` listed, read in the same order.
    Writes ``velocity (n, 3)``, ``extras (3, n)`` (c_c, c_p, offset) and the state arrays.
    """
    n = tracking.size
    k1, width_n, width_o = dims[_DIM_K1], dims[_DIM_N], dims[_DIM_O]
    theta, ksig = prm[_THETA], prm[_KSIG]
    w_t, off_t, off_o = prm[_W_T], prm[_OFF_T], prm[_OFF_O]
    w_s, off_s, w_h, off_h = prm[_W_S], prm[_OFF_S], prm[_W_H], prm[_OFF_H]
    sig0 = sig(0.0, theta, ksig)
    h2 = prm[_H2]
    dt = prm[_DT]
    n_probe = probe.shape[0]
    n_samples = samples.shape[0]
    n_dirs = n_samples // n_circles
    encl = np.empty(k1, np.bool_)
    nbx = np.empty(width_n)
    nby = np.empty(width_n)
    nb_close = np.empty(width_n, np.bool_)
    ob_j = np.empty(width_o, np.int64)
    probe_m = np.empty(n_probe)
    probe_s = np.empty(n_probe)
    depth_n = np.empty(width_n)
    depth_o = np.empty(width_o)
    rx_n, ry_n = np.empty(width_n), np.empty(width_n)
    rx_o, ry_o = np.empty(width_o), np.empty(width_o)
    for i in range(n):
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
                nbx[n_nb], nby[n_nb] = nb[i, j, 0], nb[i, j, 1]
                d = math.sqrt(nb[i, j, 0] * nb[i, j, 0] + nb[i, j, 1] * nb[i, j, 1])
                # only a neighbour within the clearance of the outer circle can forbid a sample
                nb_close[n_nb] = d < prm[_NB_CLOSE_REACH]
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
        best, best_dir, nan_dir = math.inf, 0, -1
        for d in range(n_dirs):
            total = 0.0
            for c in range(n_circles):
                p = d * n_circles + c
                px, py = samples[p, 0], samples[p, 1]
                t_sum = 0.0
                for j in range(n_t):
                    if encl[j] and not searching:
                        t_sum += k0_of_log_r2(logs[ptr], off_t) * w_t
                    ptr += 1
                o_sum, hazard_ob = 0.0, 0.0
                forbid_ob = False
                for q in range(n_ob):
                    j = ob_j[q]
                    if use_po[i, j] and not searching:
                        o_sum += k0_of_log_r2(logs[ptr], off_o) * w_pat[i, j]
                    if use_ho[i, j]:
                        hazard_ob += k0_of_log_r2(logs[ptr], off_h) * w_haz[i, j]
                        dx = px - ob[i, j, 0]
                        dy = py - ob[i, j, 1]
                        reach = orad[i, j] + prm[_OB_CLEAR]
                        if dx * dx + dy * dy < reach * reach:
                            forbid_ob = True
                    ptr += 1
                spread, hazard_nb = 0.0, 0.0
                forbid_nb = False
                for q in range(n_nb):
                    # the spreading and hazard kernels share the neighbours' distances
                    log_r2 = logs[ptr]
                    ptr += 1
                    spread += k0_of_log_r2(log_r2, off_s) * w_s
                    hazard_nb += k0_of_log_r2(log_r2, off_h) * w_h
                    if nb_close[q]:
                        dx = px - nbx[q]
                        dy = py - nby[q]
                        if dx * dx + dy * dy < prm[_NB_CLEAR2]:
                            forbid_nb = True
                if searching:
                    cost = -(px * sx + py * sy)  # progress along the search heading
                else:
                    m = _sig_m(t_sum, o_sum, theta, ksig, sig0)
                    if approaching:
                        cost = (m - c_c) / g
                    elif departing:
                        cost = -((m - c_c) / g)
                    else:
                        cost = abs(m - c_p0) / g
                forbidden = 0.0
                if forbid_nb:
                    forbidden += prm[_FORBIDDEN]
                if forbid_ob:
                    forbidden += prm[_FORBIDDEN]
                cost = cost + prm[_W_SPREAD] * spread
                cost = cost + prm[_W_HAZARD] * (hazard_nb + hazard_ob)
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
        self.samples = np.ascontiguousarray(controller._samples, dtype=np.float64)
        self.probe = np.ascontiguousarray(controller._probe, dtype=np.float64)
        angles = sampling.angles
        # NumPy's own sin/cos of the direction angles: eq. 10 then matches bit for bit
        self.sin_dir, self.cos_dir = np.sin(angles), np.cos(angles)
        self.obstacle_length = fp.obstacle_length_m
        self.hazard_length = mp.hazard_length_m
        self.sigma = mp.search_turn_sigma
        self._shape: tuple[int, ...] = ()
        self._cache_shape: tuple[int, int, int] = (0, 0, 0)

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
        self._shape = ()
        self._grow_cache(n_drones, 0, 0, fresh=True)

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
        # room for every (point, source) pair; np.empty touches only the pages used
        points = self.samples.shape[0] + self.probe.shape[0]
        self.r2 = np.empty(n * points * (k1 + kn + ko))
        self.pob, self.prad, self.pm = (
            np.zeros((n, ko, 3)),
            np.ones((n, ko)),
            np.zeros((n, ko), bool),
        )
        self.tracking, self.seen, self.miss = (np.zeros(n, bool) for _ in range(3))
        self.dims = np.zeros(6, dtype=np.int64)
        self.no_obstacles = np.zeros((n, 0))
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
        f64 = np.float64
        targets = np.asarray(p.targets, dtype=f64)
        neighbours = np.asarray(p.neighbours, dtype=f64)
        obstacles = np.asarray(p.obstacles, dtype=f64)
        radius = np.asarray(p.obstacle_radius, dtype=f64)
        kt, kn, ko = targets.shape[1], neighbours.shape[1], obstacles.shape[1]
        self._buffers(n, kt, kn, ko)
        if ko:
            # 1 / K0(radius / length) needs SciPy's exact K0, as prepare_sources does
            r = np.maximum(radius, MIN_PILLAR_RADIUS_M)
            k0_pattern = scipy.special.k0(r / self.obstacle_length)
            k0_hazard = scipy.special.k0(r / self.hazard_length)
        else:
            k0_pattern = k0_hazard = self.no_obstacles
        yaw = p.own_yaw_rate
        active = np.asarray(active, dtype=bool)
        n_miss = prepare_tick(
            targets,
            np.asarray(p.target_mask, dtype=bool),
            neighbours,
            np.asarray(p.neighbour_mask, dtype=bool),
            obstacles,
            radius,
            np.asarray(p.obstacle_mask, dtype=bool),
            k0_pattern,
            k0_hazard,
            np.asarray(p.own_velocity, dtype=f64),
            self.no_yaw if yaw is None else np.asarray(yaw, dtype=f64),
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
            active,
            self.samples,
            self.probe,
            self.use_po,
            self.use_ho,
            self.row_start,
            self.r2,
        )
        if n_miss:
            self._recompute_levels(ctrl)
        pairs = self.r2[: self.dims[_DIM_R2]]
        np.log(pairs, out=pairs)
        velocity = np.empty((n, 3))
        extras = np.empty((3, n))
        finish_tick(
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
            self.samples,
            self.probe,
            self.sin_dir,
            self.cos_dir,
            self.n_circles,
            self.prm,
            self.row_start,
            self.r2,
            velocity,
            extras,
        )
        return Command(
            velocity=velocity,
            yaw_rate=np.zeros(n),
            state=ctrl.state.copy(),
            extras={"c_c": extras[0], "c_p": extras[1], "pattern_offset_m": extras[2]},
        )

    def _recompute_levels(self, ctrl: VgrnController) -> None:
        """C_P of the rows the cache check marked, by the NumPy pattern search (same call)."""
        k1, wp = int(self.dims[_DIM_K1]), int(self.dims[_DIM_PO])
        rows = np.flatnonzero(self.miss)
        pat = entrapping_pattern(
            self.tg[rows, :k1],
            self.tm[rows, :k1],
            self.pob[rows, :wp],
            self.prad[rows, :wp],
            self.pm[rows, :wp],
            self.field_params,
            ctrl.pattern_params,
        )
        self.level[rows] = pat.level
        self.enclosed[rows, :k1] = pat.enclosed
