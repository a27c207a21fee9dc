"""The V-GRN controller tick in Numba kernels, one per step of the paper's pipeline.

:mod:`vgswarm.compiled.vgrn` runs them in this order each tick:

1. :func:`prepare_rows`: :func:`sanitise` (finite estimates only, packed to the front of each
   row, neighbours far above or below dropped: they count for motion at their own height
   only); :func:`track_targets` (the memory: last seen target, moved by odometry; who tracks a
   target); :func:`select_pattern_obstacles` and :func:`check_level_cache` (the pillars that
   shape the pattern, and the rows whose C_P must be searched again: ``pattern_reuse_m``).
2. :func:`pattern_levels`: C_P, the level search of :func:`vgswarm.grn.pattern.entrapping_pattern`.
3. Per block of rows (one block a thread): :func:`list_distances` lists the squared distances of
   every (point, source) pair, one loop takes their logarithms, and
   :func:`finish_rows` runs the upper layer (C_C, grad M), the FSM, the sample costs, the best
   direction, eq. 10, the safety filter and the speed clip.

Parameters and work arrays travel in named tuples (:class:`Settings`, :class:`Work`, ...), built
by the controller. docs/vgrn.md (section 4) tells why the arithmetic is laid out as it is (the
log pass, the per-source loops, the order of the sums); ``tests/reference/controller.py``
is the same tick in plain NumPy.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numba
import numpy as np

from vgswarm.behavior import APPROACHING, DEPARTING, FAILED, INIT, KEEPING, SEARCHING
from vgswarm.compiled import jit
from vgswarm.compiled.field import (
    fclip,
    fmax,
    fmin,
    k0_of_finite_log_r2,
    k0_of_log_r2,
    nan_to_num,
    sig,
)
from vgswarm.compiled.summation import pairwise_sum

# A pillar radius below this is a bad estimate; it is raised to it (the field needs a disc).
MIN_PILLAR_RADIUS_M = 0.05
# Squared distances listed at a time (1 MiB: they stay in a core's L2 cache through the log
# pass; at 100 captors a row needs ~14,500 and the whole swarm 12 MB).
ROWS_BUFFER_ENTRIES = 1 << 17


class Settings(NamedTuple):
    """The tick's constants, from :class:`vgswarm.agent.VgrnParams` and the mission."""

    dt: float
    sqrt_dt: float
    max_dz: float  # neighbours farther above or below do not count
    lost_timeout: float
    reached: float
    reach_target: float  # pillars farther from the target do not shape the pattern
    reuse: float  # pattern_reuse_m
    min_pillar: float
    # fields: the sigmoid of eq. 9; per kernel the squared source radius, the weight
    # 1 / K0(radius / length) and the K0 table offset (t: target, o: pillar, s: spreading,
    # h: hazard; a pillar's weight depends on its radius and is per pillar)
    theta: float
    ksig: float
    sig0: float
    rad2_t: float
    w_t: float
    off_t: float
    off_o: float
    rad2_n: float
    w_s: float
    off_s: float
    w_h: float
    off_h: float
    h2: float  # twice the gradient step
    keep_enter: float
    keep_exit: float
    # sample costs
    sample_reach: float
    nb_close_reach: float
    nb_clear2: float
    ob_hazard_reach: float
    ob_clear: float
    forbidden: float
    w_spread: float
    w_hazard: float
    leg_s: float
    max_turn: float
    # eq. 10 and the keeping, settling and sliding terms
    speed_gain: float
    brake2: float
    brake_margin: float
    half_gain: float
    min_speed: float
    max_speed: float
    keep_gain: float
    keep_max: float
    keep_deadband: float
    search_speed: float
    vertical_gain: float
    k10: float
    settle_bias: float
    settle_deadband: float
    settle_gain: float
    approach_spread: float
    # safety filter
    safety_radius: float
    ob_safety: float
    safety_gain: float
    target_keep_out: float  # centre distance from a target the drone can always stop short of
    lead_s: float  # sensing to the command's effect: the safety filter looks this far ahead
    slide_gain: float  # the slide along the contour per unit of spreading pressure
    keep_descend: float  # keeping: no direction that climbs the spreading pressure (1: on)
    # the pattern's rims: M capped by C_P + rim_slope (d - safe_distance), d the distance to
    # the nearest enclosed target (0: off)
    rim_slope: float
    safe_distance: float
    # departures from the paper with a branch of their own (agent.Departures; 1: ours, 0: the
    # paper's): neighbours outside M (else eq. 8's sig(N^2), weight w_nf and K0 table offset
    # off_nf, inside M), costs in metres per state (else M itself), the safety filter
    neighbours_outside_m: float
    w_nf: float
    off_nf: float
    metre_costs: float
    safety_on: float


class PatternSearch(NamedTuple):
    """The level search's settings and sample offsets (from ``PatternParams``)."""

    safe: float
    max_r: float
    step: float
    margin: float
    bal_tol: float
    bal_step: float
    merge: float
    stretch: float  # max_stretch_m (inf: no limit)
    refine: int
    bal_steps: int
    stretch_steps: int
    far: int  # stride of the far lattice
    big_j: int  # last lattice index
    ring: np.ndarray  # offsets on a safe circle
    disc: np.ndarray  # offsets inside a safe disc
    dirs: np.ndarray  # ray directions
    line: np.ndarray  # fractions along a pillar's chord of a safe disc


class Samples(NamedTuple):
    """The lower layer's geometry: motion samples (x and y rows), the gradient probe, and the
    sin and cos of the direction angles."""

    xy: np.ndarray
    probe: np.ndarray
    sin_dir: np.ndarray
    cos_dir: np.ndarray
    n_circles: int


class Raw(NamedTuple):
    """One tick's perception, as the sensors give it (masked slots may hold garbage)."""

    targets: np.ndarray
    target_mask: np.ndarray
    neighbours: np.ndarray
    neighbour_mask: np.ndarray
    obstacles: np.ndarray
    obstacle_radius: np.ndarray
    obstacle_mask: np.ndarray
    k0_pattern: np.ndarray  # K0(radius / length) of each seen pillar, by SciPy
    k0_hazard: np.ndarray
    own_velocity: np.ndarray
    yaw_rate: np.ndarray
    has_yaw: bool


class Track(NamedTuple):
    """Each drone's memory and behaviour, carried from tick to tick."""

    memory: np.ndarray  # last seen target, body frame
    ever_seen: np.ndarray
    lost_time: np.ndarray
    goto_memory: np.ndarray
    state: np.ndarray
    heading: np.ndarray  # search heading's wander around the leg
    search_leg: np.ndarray
    search_time: np.ndarray


class LevelCache(NamedTuple):
    """C_P and enclosed targets per row, and the target-relative scene they were found for."""

    key_t: np.ndarray
    key_o: np.ndarray
    key_r: np.ndarray
    old_tm: np.ndarray
    old_pm: np.ndarray
    level: np.ndarray
    enclosed: np.ndarray


class Work(NamedTuple):
    """A tick's sanitised map and per-row marks (tg: targets with the remembered one last)."""

    tg: np.ndarray
    tm: np.ndarray
    nb: np.ndarray
    nm: np.ndarray
    ob: np.ndarray
    orad: np.ndarray
    om: np.ndarray
    w_pat: np.ndarray
    w_haz: np.ndarray
    in_pattern: np.ndarray  # pillars that shape the pattern
    pob: np.ndarray  # those pillars, packed (the level cache's key)
    prad: np.ndarray
    pm: np.ndarray
    use_po: np.ndarray  # pattern pillars near enough to the samples
    use_ho: np.ndarray  # pillars near enough for the hazard term
    tracking: np.ndarray
    seen: np.ndarray
    miss: np.ndarray  # rows whose C_P is searched again
    row_start: np.ndarray
    forbid: np.ndarray  # samples too close to a neighbour (0) or a pillar (1)
    lead: np.ndarray  # (n, 2) own displacement over lead_s, by odometry


class Widths(NamedTuple):
    """Columns in use this tick: targets with the memory, neighbours, pillars."""

    k1: int
    n: int
    o: int


class PatternMap(NamedTuple):
    """What the level search reads of a row's map."""

    tg: np.ndarray
    tm: np.ndarray
    ob: np.ndarray
    orad: np.ndarray
    w_pat: np.ndarray
    in_pattern: np.ndarray


def work_buffers(n: int, kt: int, kn: int, ko: int, geo: Samples, threads: int):
    """Work arrays for ``kt`` target, ``kn`` neighbour and ``ko`` pillar columns, and one
    distance buffer per thread with room for a few rows (always for one whole row)."""
    k1 = max(kt, 1) + 1
    n_samples = geo.xy.shape[1]
    points = n_samples + geo.probe.shape[0]
    f, b = np.zeros, (lambda *shape: np.zeros(shape, bool))
    work = Work(
        tg=f((n, k1, 3)), tm=b(n, k1), nb=f((n, kn, 3)), nm=b(n, kn), ob=f((n, ko, 3)),
        orad=np.ones((n, ko)), om=b(n, ko), w_pat=f((n, ko)), w_haz=f((n, ko)),
        in_pattern=b(n, ko), pob=f((n, ko, 3)), prad=np.ones((n, ko)), pm=b(n, ko),
        use_po=b(n, ko), use_ho=b(n, ko), tracking=b(n), seen=b(n), miss=b(n),
        row_start=np.zeros(n, np.int64), forbid=b(n, 2, n_samples), lead=f((n, 2)),
    )  # fmt: skip
    size = max(points * (k1 + kn + ko), ROWS_BUFFER_ENTRIES)
    return work, [np.empty(size) for _ in range(threads)]


def grown_cache(old: LevelCache | None, n: int, k1: int, ko: int) -> LevelCache:
    """A cache for ``k1`` target and ``ko`` pillar columns holding ``old``'s rows (same n)."""
    new = LevelCache(
        np.zeros((n, k1, 2)), np.zeros((n, ko, 2)), np.zeros((n, ko)), np.zeros((n, k1), bool),
        np.zeros((n, ko), bool), np.full(n, np.nan), np.zeros((n, k1), bool),
    )  # fmt: skip
    if old is not None:
        for a, b in zip(new, old, strict=True):
            a[tuple(slice(0, m) for m in b.shape)] = b
    return new


def step(fn):
    """A step of a kernel, compiled into the kernels that call it rather than on its own:
    each function compiled apart costs start-up time, more so with named tuples to pass. The
    settings are :func:`vgswarm.compiled.jit`'s (no fast-math: inlining changes no bits)."""
    return numba.njit(inline="always", nogil=True, error_model="numpy")(fn)


# ---------------------------------------------------------------------------------------------
# 1: sanitise, memory, the pattern's pillars, the reuse rule


@jit
def _finite3(a, i, k) -> bool:
    return math.isfinite(a[i, k, 0]) and math.isfinite(a[i, k, 1]) and math.isfinite(a[i, k, 2])


@jit
def _layout(valid, dest) -> int:
    """Column each valid object goes to (-1: dropped); returns the width. When some row keeps
    every column nothing moves; otherwise every row's objects are packed to the front."""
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
def _fill3(dst, i, j, value) -> None:
    for c in range(3):
        dst[i, j, c] = value


@jit
def _copy3(dst, i, j, src, k) -> None:
    """``dst[i, j] = src[i, k]`` for positions (x, y, z)."""
    for c in range(3):
        dst[i, j, c] = src[i, k, c]


@step
def _valid_layout(mask, positions, radius):
    """Where each finite, masked-in object goes (:func:`_layout`), and the width."""
    n, kk = mask.shape
    valid = np.empty((n, kk), np.bool_)
    for i in range(n):
        for k in range(kk):
            valid[i, k] = mask[i, k] and _finite3(positions, i, k) and math.isfinite(radius[i, k])
    dest = np.empty((n, kk), np.int64)
    return dest, _layout(valid, dest)


@step
def sanitise(raw, s, w):
    """Pack the finite estimates of ``raw`` into ``w``; returns the target, neighbour and
    pillar widths (at least one target column)."""
    n, kt = raw.target_mask.shape
    dest_t, width_t = _valid_layout(raw.target_mask, raw.targets, np.zeros((n, kt)))
    dest_n, width_n = _valid_layout(
        raw.neighbour_mask, raw.neighbours, np.zeros(raw.neighbour_mask.shape)
    )
    dest_o, width_o = _valid_layout(raw.obstacle_mask, raw.obstacles, raw.obstacle_radius)
    big_k = max(width_t, 1)
    tg, tm, nb, nm, ob, om, orad = w.tg, w.tm, w.nb, w.nm, w.ob, w.om, w.orad
    for i in range(n):
        for x in range(2):
            ahead = raw.own_velocity[i, x] * s.lead_s
            w.lead[i, x] = ahead if math.isfinite(ahead) else 0.0
        for j in range(big_k + 1):
            tm[i, j] = False
            _fill3(tg, i, j, 0.0)
        for k in range(kt):
            j = dest_t[i, k]
            if j >= 0:
                tm[i, j] = True
                _copy3(tg, i, j, raw.targets, k)
        for j in range(width_n):
            nm[i, j] = False
            _fill3(nb, i, j, 0.0)
        for k in range(raw.neighbour_mask.shape[1]):
            j = dest_n[i, k]
            if j >= 0:
                _copy3(nb, i, j, raw.neighbours, k)
                nm[i, j] = abs(raw.neighbours[i, k, 2]) < s.max_dz
        for j in range(width_o):
            om[i, j] = False
            orad[i, j] = 1.0
            w.w_pat[i, j] = 0.0
            w.w_haz[i, j] = 0.0
            _fill3(ob, i, j, 0.0)
        for k in range(raw.obstacle_mask.shape[1]):
            j = dest_o[i, k]
            if j >= 0:
                om[i, j] = True
                _copy3(ob, i, j, raw.obstacles, k)
                orad[i, j] = max(raw.obstacle_radius[i, k], s.min_pillar)
                w.w_pat[i, j] = 1.0 / raw.k0_pattern[i, k]
                w.w_haz[i, j] = 1.0 / raw.k0_hazard[i, k]
    return big_k, width_n, width_o


@step
def track_targets(raw, s, w, track, big_k) -> None:
    """Memory: the last seen target moved by the drone's own motion, or the nearest target
    seen now; who tracks one (seen, or lost less than ``lost_timeout`` ago); the remembered
    target joins the map while it is tracked but not seen."""
    dt = s.dt
    for i in range(raw.target_mask.shape[0]):
        mx = track.memory[i, 0] - raw.own_velocity[i, 0] * dt
        my = track.memory[i, 1] - raw.own_velocity[i, 1] * dt
        mz = track.memory[i, 2] - raw.own_velocity[i, 2] * dt
        if raw.has_yaw:
            # the body frame turned by w dt counter-clockwise: world-fixed points turn back
            a = -raw.yaw_rate[i] * dt
            ca, sa = math.cos(a), math.sin(a)
            x, y = mx, my
            mx = ca * x - sa * y
            my = sa * x + ca * y
        seen_i = False
        best = math.inf
        nearest = 0
        for j in range(big_k):
            if w.tm[i, j]:
                seen_i = True
                d = math.sqrt(w.tg[i, j, 0] * w.tg[i, j, 0] + w.tg[i, j, 1] * w.tg[i, j, 1])
                if d < best:
                    best = d
                    nearest = j
        if seen_i:
            mx, my, mz = w.tg[i, nearest, 0], w.tg[i, nearest, 1], w.tg[i, nearest, 2]
        track.memory[i, 0], track.memory[i, 1], track.memory[i, 2] = mx, my, mz
        was_tracking = track.ever_seen[i] and not seen_i
        track.lost_time[i] = 0.0 if seen_i else track.lost_time[i] + dt
        track.ever_seen[i] = track.ever_seen[i] or seen_i
        trk = seen_i or (track.ever_seen[i] and track.lost_time[i] <= s.lost_timeout)
        st = track.state[i]
        tracking_state = st == APPROACHING or st == DEPARTING or st == KEEPING
        # lost too long: first fly to where the target was last seen, then search
        lost_now = was_tracking and not trk and tracking_state
        goto = (track.goto_memory[i] or lost_now) and not seen_i
        if math.sqrt(mx * mx + my * my) < s.reached:
            goto = False
        track.goto_memory[i] = goto
        w.seen[i] = seen_i
        w.tracking[i] = trk
        w.tg[i, big_k, 0], w.tg[i, big_k, 1], w.tg[i, big_k, 2] = mx, my, mz
        w.tm[i, big_k] = trk and not seen_i


@step
def select_pattern_obstacles(s, w, track, width_o) -> int:
    """Mark the pillars within ``reach_target`` of a tracked target's surface (farther ones
    change the field near it by less than 1e-3) and pack them into ``w.pob``; returns the
    packed width."""
    n = w.tracking.size
    keep = np.zeros((n, width_o), np.bool_)
    for i in range(n):
        if not w.tracking[i]:
            continue
        for j in range(width_o):
            if w.om[i, j]:
                dx = w.ob[i, j, 0] - track.memory[i, 0]
                dy = w.ob[i, j, 1] - track.memory[i, 1]
                keep[i, j] = math.sqrt(dx * dx + dy * dy) - w.orad[i, j] < s.reach_target
    dest = np.empty((n, width_o), np.int64)
    width_p = _layout(keep, dest) if width_o > 0 else 0
    for i in range(n):
        for j in range(width_p):
            w.pm[i, j] = False
            w.prad[i, j] = 1.0
            _fill3(w.pob, i, j, 0.0)
        for j in range(width_o):
            w.in_pattern[i, j] = keep[i, j]
            d = dest[i, j]
            if d >= 0:
                w.pm[i, d] = True
                w.prad[i, d] = w.orad[i, j]
                _copy3(w.pob, i, d, w.ob, j)
    return width_p


@step
def _scene_changed(i, w, cache, cur_t, cur_o, k1, width_p, count, reuse) -> bool:
    """Whether row i's objects, radii or target count changed, or its target-relative scene
    moved by more than ``reuse`` since its C_P was searched."""
    moved = 0.0
    for j in range(k1):
        for c in range(2):
            moved = fmax(moved, abs(cur_t[j, c] - cache.key_t[i, j, c]))
    for j in range(width_p):
        for c in range(2):
            moved = fmax(moved, abs(cur_o[j, c] - cache.key_o[i, j, c]))
    changed = count > 1  # grouping then depends on the observer
    for j in range(k1):
        changed = changed or w.tm[i, j] != cache.old_tm[i, j]
    radius_moved = 0.0
    for j in range(width_p):
        changed = changed or w.pm[i, j] != cache.old_pm[i, j]
        key = w.prad[i, j] if w.pm[i, j] else 0.0
        radius_moved = fmax(radius_moved, abs(key - cache.key_r[i, j]))
    changed = changed or radius_moved > 1e-9
    return changed or moved > reuse


@step
def check_level_cache(s, w, cache, k1, width_p, fresh) -> int:
    """The reuse rule of C_P: mark in ``w.miss`` the rows with a target whose scene is new
    (``fresh``: the column widths changed) or changed (:func:`_scene_changed`); returns how
    many. The key moves only when C_P is searched again, so a slow drift cannot creep past
    the reuse distance."""
    n_miss = 0
    cur_t = np.empty((k1, 2))
    cur_o = np.empty((max(width_p, 1), 2))
    for i in range(w.tracking.size):
        first = 0
        count = 0
        for j in range(k1):
            if w.tm[i, j]:
                if count == 0:
                    first = j
                count += 1
        ax, ay = w.tg[i, first, 0], w.tg[i, first, 1]
        for j in range(k1):
            cur_t[j, 0] = w.tg[i, j, 0] - ax if w.tm[i, j] else 0.0
            cur_t[j, 1] = w.tg[i, j, 1] - ay if w.tm[i, j] else 0.0
        for j in range(width_p):
            cur_o[j, 0] = w.pob[i, j, 0] - ax if w.pm[i, j] else 0.0
            cur_o[j, 1] = w.pob[i, j, 1] - ay if w.pm[i, j] else 0.0
        if fresh:
            stale = True
            cache.level[i] = math.nan
            for j in range(k1):
                cache.enclosed[i, j] = False
        else:
            stale = _scene_changed(i, w, cache, cur_t, cur_o, k1, width_p, count, s.reuse)
        if stale:
            for j in range(k1):
                cache.key_t[i, j, 0], cache.key_t[i, j, 1] = cur_t[j, 0], cur_t[j, 1]
            for j in range(width_p):
                cache.key_o[i, j, 0], cache.key_o[i, j, 1] = cur_o[j, 0], cur_o[j, 1]
        for j in range(width_p):
            cache.key_r[i, j] = w.prad[i, j] if w.pm[i, j] else 0.0
            cache.old_pm[i, j] = w.pm[i, j]
        for j in range(k1):
            cache.old_tm[i, j] = w.tm[i, j]
        if count == 0:
            cache.level[i] = math.nan
            for j in range(k1):
                cache.enclosed[i, j] = False
        w.miss[i] = stale and count > 0
        if w.miss[i]:
            n_miss += 1
    return n_miss


@jit
def prepare_rows(raw, s, w, track, cache, cached_widths):
    """Step 1 for every row. ``cached_widths`` are the (target, pattern pillar) widths the
    cache's rows were keyed with; returns the number of rows whose C_P must be searched again,
    the target, neighbour, pillar and pattern pillar widths."""
    big_k, width_n, width_o = sanitise(raw, s, w)
    track_targets(raw, s, w, track, big_k)
    width_p = select_pattern_obstacles(s, w, track, width_o)
    fresh = cached_widths[0] != big_k + 1 or cached_widths[1] != width_p
    n_miss = check_level_cache(s, w, cache, big_k + 1, width_p, fresh)
    return n_miss, big_k, width_n, width_o, width_p


# ---------------------------------------------------------------------------------------------
# 3: the squared distances of one block of rows (their logs are taken by NumPy in one pass)


@jit
def _r2_to(r2_buf, at, xs, ys, cx, cy, floor2) -> None:
    """``r2_buf[at + p]`` = max(|(xs[p], ys[p]) - (cx, cy)|^2, floor2) for every point p."""
    out = r2_buf[at : at + xs.size]  # a slice: contiguous stores that LLVM vectorises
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


@step
def _row_entries(i, w, wd, active, geo, s) -> int:
    """How many pairs row i lists; marks the pillars near enough to the samples for the
    pattern field (farther ones add a constant below 1e-6) and for the hazard term."""
    n_probed = 0
    for j in range(wd.k1):
        n_probed += w.tm[i, j]
    for j in range(wd.n):
        n_probed += w.nm[i, j]
    n_streamed = n_probed
    for j in range(wd.o):
        ob = w.ob[i, j]
        d = math.sqrt(ob[0] * ob[0] + ob[1] * ob[1]) - w.orad[i, j]
        w.use_po[i, j] = w.in_pattern[i, j] and d < s.sample_reach
        w.use_ho[i, j] = w.om[i, j] and d < s.ob_hazard_reach
        n_probed += w.in_pattern[i, j]
        n_streamed += w.use_po[i, j] or w.use_ho[i, j]
    n_samples = geo.xy.shape[1] if active[i] else 0
    return geo.probe.shape[0] * n_probed + n_samples * n_streamed


@step
def _probe_r2(i, w, wd, geo, s, r2_buf, ptr) -> int:
    """The probe points' pairs, point by point: targets, pattern pillars, neighbours."""
    for q in range(geo.probe.shape[0]):
        px, py = geo.probe[q, 0], geo.probe[q, 1]
        for j in range(wd.k1):
            if w.tm[i, j]:
                dx = px - w.tg[i, j, 0]
                dy = py - w.tg[i, j, 1]
                r2 = dx * dx
                r2 += dy * dy
                r2_buf[ptr] = fmax(r2, s.rad2_t)
                ptr += 1
        for j in range(wd.o):
            if w.in_pattern[i, j]:
                dx = px - w.ob[i, j, 0]
                dy = py - w.ob[i, j, 1]
                r2 = dx * dx
                r2 += dy * dy
                r2_buf[ptr] = fmax(r2, w.orad[i, j] * w.orad[i, j])
                ptr += 1
        for j in range(wd.n):
            if w.nm[i, j]:
                dx = px - w.nb[i, j, 0]
                dy = py - w.nb[i, j, 1]
                r2 = dx * dx
                r2 += dy * dy
                r2_buf[ptr] = fmax(r2, s.rad2_n)
                ptr += 1
    return ptr


@step
def _sample_r2(i, w, wd, geo, s, r2_buf, ptr) -> int:
    """The motion samples' pairs, source by source (targets, near pillars, neighbours),
    marking the samples too close to a neighbour or a pillar in ``w.forbid``."""
    xs, ys = geo.xy[0], geo.xy[1]
    n_samples = xs.size
    for j in range(wd.k1):
        if w.tm[i, j]:
            _r2_to(r2_buf, ptr, xs, ys, w.tg[i, j, 0], w.tg[i, j, 1], s.rad2_t)
            ptr += n_samples
    w.forbid[i] = False
    for j in range(wd.o):
        if w.use_po[i, j] or w.use_ho[i, j]:
            a2 = w.orad[i, j] * w.orad[i, j]
            ox, oy = w.ob[i, j, 0], w.ob[i, j, 1]
            if w.use_ho[i, j]:
                reach = w.orad[i, j] + s.ob_clear
                _r2_marking(r2_buf, ptr, xs, ys, ox, oy, a2, w.forbid[i, 1], reach * reach)
            else:
                _r2_to(r2_buf, ptr, xs, ys, ox, oy, a2)
            ptr += n_samples
    for j in range(wd.n):
        if w.nm[i, j]:
            x, y = w.nb[i, j, 0], w.nb[i, j, 1]
            # only a neighbour within the clearance of the outer circle can forbid a sample
            if math.sqrt(x * x + y * y) < s.nb_close_reach:
                _r2_marking(r2_buf, ptr, xs, ys, x, y, s.rad2_n, w.forbid[i, 0], s.nb_clear2)
            else:
                _r2_to(r2_buf, ptr, xs, ys, x, y, s.rad2_n)
            ptr += n_samples
    return ptr


@jit
def list_distances(lo, stop, w, wd, active, geo, s, r2_buf):
    """Squared distances (floored at the source radius) of the pairs whose K0 rows ``lo``..
    need, in the order :func:`finish_rows` reads them, while they fit in ``r2_buf`` (at least
    one row). ``w.row_start[i]`` is where row i begins. Returns (the row after the last
    listed, the number of entries)."""
    ptr = 0
    for i in range(lo, stop):
        entries = _row_entries(i, w, wd, active, geo, s)
        if ptr + entries > r2_buf.size and i > lo:
            return i, ptr
        w.row_start[i] = ptr
        ptr = _probe_r2(i, w, wd, geo, s, r2_buf, ptr)
        if active[i]:  # an idle drone's velocity is zero: no motion costs
            ptr = _sample_r2(i, w, wd, geo, s, r2_buf, ptr)
    return stop, ptr


# ---------------------------------------------------------------------------------------------
# 3: upper layer, FSM, lower layer, eq. 10, safety: row by row


class _Scratch(NamedTuple):
    encl: np.ndarray
    ob_j: np.ndarray
    probe_m: np.ndarray
    probe_s: np.ndarray
    t_acc: np.ndarray  # per sample: T, O, pillar hazard, spreading, neighbour hazard
    o_acc: np.ndarray
    ob_hazard: np.ndarray
    nb_spread: np.ndarray
    nb_hazard: np.ndarray
    nb_field: np.ndarray  # N of eq. 8, where the neighbours are inside M


class Upper(NamedTuple):
    """What the upper layer hands to the FSM and the lower layer for one drone."""

    c_c: float  # M at the drone
    gx: float  # grad M
    gy: float
    g: float  # |grad M|
    sgx: float  # grad of the spreading concentration
    sgy: float


@jit
def fused_m(t_sum, o_sum, s) -> float:
    """Eq. 8 at steady state on the pattern field (no N): sig(1 - T^2) + sig(O^2) + sig(0)."""
    out = sig(1.0 - t_sum * t_sum, s.theta, s.ksig)
    # without pillars sig(O^2) is sig(0) exactly: skip its exp
    out = out + (sig(o_sum * o_sum, s.theta, s.ksig) if o_sum != 0.0 else s.sig0)
    out += s.sig0
    return out


@jit
def fused_m_n(t_sum, o_sum, n_sum, s) -> float:
    """Eq. 8 at steady state with the neighbours: sig(1 - T^2) + sig(O^2) + sig(N^2)
    (:func:`fused_m` where N is 0)."""
    if n_sum == 0.0:
        return fused_m(t_sum, o_sum, s)
    out = sig(1.0 - t_sum * t_sum, s.theta, s.ksig)
    out = out + (sig(o_sum * o_sum, s.theta, s.ksig) if o_sum != 0.0 else s.sig0)
    out += sig(n_sum * n_sum, s.theta, s.ksig)
    return out


@step
def rim_cap(i, w, wd, sc, px, py, m, c_cap, s) -> float:
    """M at ``(px, py)`` with the pattern's rims: no more than ``c_cap + rim_slope (d -
    safe_distance)``, d the distance to the nearest enclosed target. Its ``c_cap`` level set
    is then the pattern's contour: the first crossing of C_P beyond the safe circle, or the
    safe circle itself where M there is already above C_P (a pillar near the target, the
    walls of a lane beside it); inside a safe disc it is always below C_P. ``c_cap`` NaN
    (no target tracked, or the rims off): M itself."""
    if not c_cap == c_cap:
        return m
    d2 = math.inf
    n_t = 0
    for j in range(wd.k1):
        if w.tm[i, j]:
            if sc.encl[n_t]:
                dx = px - w.tg[i, j, 0]
                dy = py - w.tg[i, j, 1]
                r2 = dx * dx
                r2 += dy * dy
                d2 = fmin(d2, r2)
            n_t += 1
    if d2 == math.inf:
        return m
    return fmin(m, c_cap + s.rim_slope * (math.sqrt(d2) - s.safe_distance))


@step
def upper_layer(i, w, wd, sc, n_t, n_nb, logs, ptr, s, geo, c_cap):
    """C_C and grad M (central differences at the probe) on the pattern field (with the
    neighbours' N where they are inside M, capped at the pattern's rims), and the gradient
    of the spreading concentration there; returns them and the next log read."""
    for q in range(sc.probe_m.size):
        t_sum = 0.0
        for j in range(n_t):
            if sc.encl[j]:
                t_sum += k0_of_log_r2(logs[ptr], s.off_t) * s.w_t
            ptr += 1
        o_sum = 0.0
        for j in range(wd.o):
            if w.in_pattern[i, j]:
                o_sum += k0_of_log_r2(logs[ptr], s.off_o) * w.w_pat[i, j]
                ptr += 1
        spread = 0.0
        n_sum = 0.0
        for _ in range(n_nb):
            spread += k0_of_log_r2(logs[ptr], s.off_s) * s.w_s
            if s.neighbours_outside_m == 0.0:
                n_sum += k0_of_log_r2(logs[ptr], s.off_nf) * s.w_nf
            ptr += 1
        m_q = fused_m_n(t_sum, o_sum, n_sum, s)
        sc.probe_m[q] = rim_cap(i, w, wd, sc, geo.probe[q, 0], geo.probe[q, 1], m_q, c_cap, s)
        sc.probe_s[q] = spread
    m, sp = sc.probe_m, sc.probe_s
    gx = (m[1] - m[2]) / s.h2
    gy = (m[3] - m[4]) / s.h2
    g = fmax(math.sqrt(gx * gx + gy * gy), 1e-12)
    sgx = (sp[1] - sp[2]) / s.h2
    sgy = (sp[3] - sp[4]) / s.h2
    return Upper(m[0], gx, gy, g, sgx, sgy), ptr


@step
def next_state(prev, trk, offset, started, s) -> int:
    """The FSM (paper Fig. 6): KEEPING within the hysteresis band of the contour, else
    APPROACHING outside and DEPARTING inside; SEARCHING without a target; INIT until started
    and always through SEARCHING; FAILED stays."""
    band = s.keep_exit if prev == KEEPING else s.keep_enter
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


@step
def search_heading(i, track, s, turn, searching) -> None:
    """The search heading's random walk around its leg, which reverses every ``leg_s``."""
    track.search_time[i] = track.search_time[i] + s.dt if searching else 0.0
    if track.search_time[i] > s.leg_s:
        track.search_leg[i] = track.search_leg[i] + np.pi
        track.search_time[i] = 0.0
    track.heading[i] = fclip(track.heading[i] + turn * s.sqrt_dt, -s.max_turn, s.max_turn)


@step
def search_direction(i, track):
    """Unit search direction: towards the remembered target after a loss, else the heading."""
    if track.goto_memory[i]:
        mx, my = track.memory[i, 0], track.memory[i, 1]
        mnorm = fmax(math.sqrt(mx * mx + my * my), 1e-9)
        return mx / mnorm, my / mnorm
    head = track.heading[i] + track.search_leg[i]
    return math.sin(head), math.cos(head)


@jit
def _add_k0(acc, logs, at, offset, weight) -> None:
    """``acc[p] += K0 * weight`` from ``logs[at + p]`` for every sample p (one source)."""
    log_r2 = logs[at : at + acc.size]  # a slice: contiguous loads
    for p in range(acc.size):
        # logs of floored squared distances from finite positions: never NaN
        acc[p] += k0_of_finite_log_r2(log_r2[p], offset) * weight


@jit
def _add_k0_pair(acc_a, acc_b, logs, at, off_a, w_a, off_b, w_b) -> None:
    """:func:`_add_k0` of two kernels (two lengths) on the same distances."""
    log_r2 = logs[at : at + acc_a.size]
    for p in range(acc_a.size):
        acc_a[p] += k0_of_finite_log_r2(log_r2[p], off_a) * w_a
        acc_b[p] += k0_of_finite_log_r2(log_r2[p], off_b) * w_b


@step
def sample_fields(i, w, sc, n_t, n_ob, n_nb, searching, logs, ptr, s) -> None:
    """The sums at every motion sample, source by source: T and O of the pattern field
    (not needed while searching), the pillars' hazard, the neighbours' spreading and hazard
    (and their N, where they are inside M)."""
    n_samples = sc.t_acc.size
    sc.t_acc[:] = 0.0
    sc.o_acc[:] = 0.0
    sc.ob_hazard[:] = 0.0
    sc.nb_spread[:] = 0.0
    sc.nb_hazard[:] = 0.0
    sc.nb_field[:] = 0.0
    for j in range(n_t):
        if sc.encl[j] and not searching:
            _add_k0(sc.t_acc, logs, ptr, s.off_t, s.w_t)
        ptr += n_samples
    for q in range(n_ob):
        j = sc.ob_j[q]
        if w.use_po[i, j] and not searching:
            _add_k0(sc.o_acc, logs, ptr, s.off_o, w.w_pat[i, j])
        if w.use_ho[i, j]:
            _add_k0(sc.ob_hazard, logs, ptr, s.off_h, w.w_haz[i, j])
        ptr += n_samples
    for _ in range(n_nb):
        _add_k0_pair(sc.nb_spread, sc.nb_hazard, logs, ptr, s.off_s, s.w_s, s.off_h, s.w_h)
        if s.neighbours_outside_m == 0.0 and not searching:
            _add_k0(sc.nb_field, logs, ptr, s.off_nf, s.w_nf)
        ptr += n_samples


@step
def keep_climb(state, up, s):
    """Keeping (with ``keep_descend``): the spreading pressure along the contour as a vector,
    ``along * t`` (t the contour's tangent); directions with a positive part along it climb
    the pressure. Otherwise zero: every direction competes."""
    if state != KEEPING or s.keep_descend == 0.0:
        return 0.0, 0.0
    nx, ny = up.gx / up.g, up.gy / up.g
    tx, ty = -ny, nx
    along = s.w_spread * (up.sgx * tx + up.sgy * ty)
    return along * tx, along * ty


@step
def best_direction(i, w, wd, sc, geo, s, state, up, c_p0, c_cap, sx, sy) -> int:
    """The direction whose cost summed over the circles is lowest (the first on ties, or the
    first NaN, as np.argmin). Costs in metres: APPROACHING (M - C_C) / g, DEPARTING its
    negative, KEEPING |M - C_P| / g (the paper's M itself in every engaged state where
    ``metre_costs`` is off), SEARCHING minus the progress along the search direction; plus
    spreading, hazard and the forbidden samples. Keeping (with ``keep_descend``), only the
    directions that do not climb the spreading pressure along the contour compete: the step
    comes from that pressure, so a direction against it would push the drone away from where
    its neighbours leave it at rest."""
    xs, ys = geo.xy[0], geo.xy[1]
    nb_forbid, ob_forbid = w.forbid[i, 0], w.forbid[i, 1]
    climb_x, climb_y = keep_climb(state, up, s)
    best, best_dir, nan_dir = math.inf, 0, -1
    for d in range(xs.size // geo.n_circles):
        if climb_x * geo.sin_dir[d] + climb_y * geo.cos_dir[d] > 0.0:
            continue
        total = 0.0
        for c in range(geo.n_circles):
            p = d * geo.n_circles + c
            if state == SEARCHING:
                cost = -(xs[p] * sx + ys[p] * sy)
            else:
                m = fused_m_n(sc.t_acc[p], sc.o_acc[p], sc.nb_field[p], s)
                m = rim_cap(i, w, wd, sc, xs[p], ys[p], m, c_cap, s)
                if s.metre_costs == 0.0:
                    cost = m
                elif state == APPROACHING:
                    cost = (m - up.c_c) / up.g
                elif state == DEPARTING:
                    cost = -((m - up.c_c) / up.g)
                else:
                    cost = abs(m - c_p0) / up.g
            forbidden = 0.0
            if nb_forbid[p]:
                forbidden += s.forbidden
            if ob_forbid[p]:
                forbidden += s.forbidden
            cost = cost + s.w_spread * sc.nb_spread[p]
            cost = cost + s.w_hazard * (sc.nb_hazard[p] + sc.ob_hazard[p])
            cost = cost + forbidden
            total = cost if c == 0 else total + cost
        if nan_dir < 0:
            if total != total:
                nan_dir = d
            elif total < best:
                best, best_dir = total, d
    return nan_dir if nan_dir >= 0 else best_dir


@step
def step_size(state, offset, along, s) -> float:
    """The step s of eq. 10: approaching or departing, fast far from the pattern and slow on
    it, braking for the distance left after the response lag (the P-law at half gain close
    to it); keeping, from the spreading pressure along the contour; searching, fixed."""
    distance = abs(offset)
    room = fmax(distance - s.brake_margin, 0.0)
    if s.lead_s > 0.0:  # the speed that stops in the room left after the response time
        braking = stoppable_speed(room, s)
    else:
        braking = math.sqrt(s.brake2 * room)
    step = fmin(s.speed_gain * distance, fmax(braking, s.half_gain * distance))
    step = fclip(step, s.min_speed, s.max_speed)
    keep_step = fclip(s.keep_gain * abs(along), 0.0, s.keep_max)
    if not keep_step > s.keep_deadband:
        keep_step = 0.0
    if state == KEEPING:
        step = keep_step
    if state == SEARCHING:
        step = s.search_speed
    return step


@step
def eq10_velocity(i, track, geo, s, state, up, offset, best_dir, trk):
    """Eq. 10, ``v = k (s sin theta, s cos theta, dh)``, plus two terms along the contour's
    frame: keeping, the offset closed along the normal (settling just outside the contour);
    approaching near the pattern, a slide along it, so the swarm closes around a target."""
    nx, ny = up.gx / up.g, up.gy / up.g
    tx, ty = -ny, nx
    along = s.w_spread * (up.sgx * tx + up.sgy * ty)
    ks = s.k10 * step_size(state, offset, along, s)
    vx = ks * geo.sin_dir[best_dir]
    vy = ks * geo.cos_dir[best_dir]
    dh = track.memory[i, 2] if trk else 0.0
    vz = s.k10 * (s.vertical_gain * dh)
    settle_error = offset - s.settle_bias
    settle = -s.settle_gain * settle_error
    if not abs(settle_error) > s.settle_deadband or state != KEEPING:
        settle = 0.0
    vx += settle * nx
    vy += settle * ny
    closeness = fclip(1.0 - offset / s.approach_spread, 0.0, 1.0)
    slide = fclip(-s.slide_gain * along, -s.keep_max, s.keep_max)
    near = state == APPROACHING and offset < s.approach_spread
    slide_c = slide * closeness if near else 0.0
    vx += slide_c * tx
    vy += slide_c * ty
    return vx, vy, vz


# Each of two neighbours closing on each other brakes for half the gap.
NEIGHBOUR_SHARE = 0.5


@jit
def stoppable_speed(room, s):
    """The fastest approach that still stops within ``room`` after the response time
    ``lead_s``, braking at ``brake2 / 2``: ``a (sqrt(T^2 + 2 room / a) - T)``. Without a
    response time: any speed short of the room, none beyond it."""
    if not room > 0.0:
        return 0.0
    if not s.lead_s > 0.0:
        return math.inf
    a, t = 0.5 * s.brake2, s.lead_s
    return a * (math.sqrt(t * t + 2.0 * room / a) - t)


# Slack of the safety filter's bounds (m/s): a velocity this far beyond one still meets it.
BOUND_SLACK = 1e-9


@jit
def _meets_bounds(vx, vy, ux, uy, bound, m) -> bool:
    """Whether ``v . u_k <= bound_k`` for the first ``m`` bounds."""
    for k in range(m):
        if vx * ux[k] + vy * uy[k] > bound[k] + BOUND_SLACK:
            return False
    return True


@jit
def _nearest_within(vx, vy, ux, uy, bound, m):
    """The velocity nearest to ``(vx, vy)`` whose speed towards every intruder k (unit
    direction ``u_k``) is at most ``bound_k >= 0``: the projection onto the intersection of
    the half-planes, which holds 0. In 2-D it is ``v`` itself, its projection onto one bound's
    line, or the crossing of two lines: the nearest of those that meets every bound. Bounds no
    slower than ``|v|`` cannot bind (the projection is never faster than ``v``) and are
    skipped. Nothing found (rounding): stop."""
    if _meets_bounds(vx, vy, ux, uy, bound, m):
        return vx, vy
    speed = math.sqrt(vx * vx + vy * vy)
    bx, by, bz = np.empty(m), np.empty(m), np.empty(m)
    n = 0
    for k in range(m):
        if bound[k] < speed:
            bx[n], by[n], bz[n] = ux[k], uy[k], bound[k]
            n += 1
    best, ox, oy = math.inf, 0.0, 0.0
    for k in range(n):
        excess = vx * bx[k] + vy * by[k] - bz[k]
        px, py = vx - excess * bx[k], vy - excess * by[k]
        d2 = (px - vx) * (px - vx) + (py - vy) * (py - vy)
        if d2 < best and _meets_bounds(px, py, bx, by, bz, n):
            best, ox, oy = d2, px, py
    for k in range(n):
        for q in range(k + 1, n):
            det = bx[k] * by[q] - by[k] * bx[q]
            if abs(det) < 1e-12:
                continue
            px = (bz[k] * by[q] - by[k] * bz[q]) / det
            py = (bx[k] * bz[q] - bz[k] * bx[q]) / det
            d2 = (px - vx) * (px - vx) + (py - vy) * (py - vy)
            if d2 < best and _meets_bounds(px, py, bx, by, bz, n):
                best, ox, oy = d2, px, py
    return ox, oy


@step
def _guard_intruder(m, x, y, radius, share, lx, ly, s, ux, uy, bound, push):
    """Intruder ``m`` at ``(x, y)`` with safety radius ``radius``: its direction, the fastest
    the drone may fly towards it (the speed that still stops in the room left,
    :func:`stoppable_speed`; none once inside the radius) and the push away from it
    (``safety_gain`` times its depth inside the radius). The room is measured from the nearer
    of where it is and where it will be once a command takes effect (the drone's own motion
    ``(lx, ly)`` over ``lead_s`` taken away); a neighbour gets ``share`` of it (flying the same
    rule, it brakes for the rest)."""
    dist = math.sqrt(x * x + y * y)
    d = fmax(dist, 1e-9)
    ux[m], uy[m] = x / d, y / d
    depth = radius - dist
    room = -depth
    if s.lead_s > 0.0:
        later = math.sqrt((x - lx) * (x - lx) + (y - ly) * (y - ly))
        room = share * (fmin(dist, later) - radius)
    bound[m] = stoppable_speed(room, s)
    push[m] = s.safety_gain * depth if depth > 0 else 0.0
    return m + 1


@jit
def _cut_and_push(vx, vy, lo, hi, ux, uy, bound, push):
    """One kind of intruder (bounds ``lo..hi-1``): cut the speed towards each in turn to its
    bound, then push away from those inside their radius."""
    for k in range(lo, hi):
        towards = vx * ux[k] + vy * uy[k]
        if towards > bound[k]:
            excess = towards - bound[k]
            vx -= excess * ux[k]
            vy -= excess * uy[k]
    px, py = 0.0, 0.0
    started = False
    for k in range(lo, hi):
        if push[k] > 0.0:
            if started:
                px += push[k] * ux[k]
                py += push[k] * uy[k]
            else:
                px, py = push[k] * ux[k], push[k] * uy[k]
                started = True
    if started:
        vx -= px
        vy -= py
    return vx, vy


@step
def safety_filter(i, w, wd, s, vx, vy):
    """Never towards a neighbour closer than ``safety_radius``, a pillar whose surface is
    closer than ``ob_safety`` or a target closer than ``target_keep_out``, and no faster
    towards one than the drone can still stop for it (:func:`_guard_intruder`). Per kind
    (neighbours, pillars, targets) the speed towards each is cut to its bound and the drone
    pushed away from those inside; a later cut or push can give speed back towards an earlier
    intruder, so the result is then brought within every bound at once
    (:func:`_nearest_within`)."""
    k_max = wd.n + wd.o + wd.k1
    ux, uy, bound, push = np.empty(k_max), np.empty(k_max), np.empty(k_max), np.empty(k_max)
    lx, ly = w.lead[i, 0], w.lead[i, 1]
    m = 0
    for j in range(wd.n):
        if w.nm[i, j]:
            m = _guard_intruder(m, w.nb[i, j, 0], w.nb[i, j, 1], s.safety_radius,
                                NEIGHBOUR_SHARE, lx, ly, s, ux, uy, bound, push)  # fmt: skip
    m_nb = m
    for j in range(wd.o):
        if w.om[i, j]:
            m = _guard_intruder(m, w.ob[i, j, 0], w.ob[i, j, 1], s.ob_safety + w.orad[i, j],
                                1.0, lx, ly, s, ux, uy, bound, push)  # fmt: skip
    m_ob = m
    for j in range(wd.k1 - 1):  # the last column is the remembered target, not one in view
        if w.tm[i, j]:
            m = _guard_intruder(m, w.tg[i, j, 0], w.tg[i, j, 1], s.target_keep_out, 1.0,
                                lx, ly, s, ux, uy, bound, push)  # fmt: skip
    vx, vy = _cut_and_push(vx, vy, 0, m_nb, ux, uy, bound, push)
    vx, vy = _cut_and_push(vx, vy, m_nb, m_ob, ux, uy, bound, push)
    vx, vy = _cut_and_push(vx, vy, m_ob, m, ux, uy, bound, push)
    return _nearest_within(vx, vy, ux, uy, bound, m)


@step
def _row_sources(i, w, wd, cache, sc):
    """Row i's valid targets (marking those the pattern is built around), its near pillars
    and its neighbours, as :func:`list_distances` listed them."""
    n_t = 0
    for j in range(wd.k1):
        if w.tm[i, j]:
            sc.encl[n_t] = cache.enclosed[i, j]
            n_t += 1
    n_nb = 0
    for j in range(wd.n):
        n_nb += w.nm[i, j]
    n_ob = 0
    for j in range(wd.o):
        if w.use_po[i, j] or w.use_ho[i, j]:
            sc.ob_j[n_ob] = j
            n_ob += 1
    return n_t, n_ob, n_nb


@jit
def finish_rows(lo, hi, w, wd, cache, track, turn, active, geo, s, logs, out) -> None:
    """Rows lo..hi-1 from the logs :func:`list_distances` listed: the upper layer, the FSM,
    the search heading, the best direction, eq. 10, the safety filter and the speed clip.
    Writes ``out = (velocity (n, 3), extras (3, n): c_c, c_p, offset)`` and ``track``."""
    velocity, extras = out
    n_samples = geo.xy.shape[1]
    sc = _Scratch(
        np.empty(wd.k1, np.bool_), np.empty(wd.o, np.int64), np.empty(geo.probe.shape[0]),
        np.empty(geo.probe.shape[0]), np.empty(n_samples), np.empty(n_samples),
        np.empty(n_samples), np.empty(n_samples), np.empty(n_samples), np.empty(n_samples),
    )  # fmt: skip
    for i in range(lo, hi):
        trk = w.tracking[i]
        n_t, n_ob, n_nb = _row_sources(i, w, wd, cache, sc)
        c_p = cache.level[i] if trk else math.nan
        c_p0 = nan_to_num(c_p)
        c_cap = c_p if s.rim_slope > 0.0 else math.nan
        up, ptr = upper_layer(i, w, wd, sc, n_t, n_nb, logs, w.row_start[i], s, geo, c_cap)
        offset = (up.c_c - c_p0) / up.g if trk else 0.0
        extras[0, i], extras[1, i] = up.c_c, c_p
        extras[2, i] = offset if trk else math.nan
        started = active[i]
        state = next_state(track.state[i], trk, offset, started, s)
        track.state[i] = state
        search_heading(i, track, s, turn[i], state == SEARCHING and started)
        if not started:
            velocity[i, 0], velocity[i, 1], velocity[i, 2] = 0.0, 0.0, 0.0
            continue
        sx, sy = search_direction(i, track)
        sample_fields(i, w, sc, n_t, n_ob, n_nb, state == SEARCHING, logs, ptr, s)
        best_dir = best_direction(i, w, wd, sc, geo, s, state, up, c_p0, c_cap, sx, sy)
        vx, vy, vz = eq10_velocity(i, track, geo, s, state, up, offset, best_dir, trk)
        if s.safety_on != 0.0:
            vx, vy = safety_filter(i, w, wd, s, vx, vy)
        speed = math.sqrt(vx * vx + vy * vy + vz * vz)
        scale = fmin(1.0, s.max_speed / fmax(speed, 1e-9))
        velocity[i, 0], velocity[i, 1], velocity[i, 2] = vx * scale, vy * scale, vz * scale


# ---------------------------------------------------------------------------------------------
# 2: C_P, the level search of grn.pattern.entrapping_pattern for the rows the cache marked


class RowSources(NamedTuple):
    """One row's pattern field: the targets it is built around and the pattern's pillars."""

    tx: np.ndarray
    ty: np.ndarray
    n_t: int
    ox: np.ndarray
    oy: np.ndarray
    oa: np.ndarray
    oa2: np.ndarray
    ow: np.ndarray
    n_o: int


class _Rows(NamedTuple):
    """The level search's per-row arrays (rows in the order of ``np.flatnonzero(miss)``)."""

    use: np.ndarray  # enclosed targets
    tx: np.ndarray
    ty: np.ndarray
    n_t: np.ndarray
    ox: np.ndarray
    oy: np.ndarray
    oa: np.ndarray
    oa2: np.ndarray
    ow: np.ndarray
    n_o: np.ndarray
    centre: np.ndarray
    lvl: np.ndarray
    r_lo: np.ndarray  # where the rays leave the safe discs
    rad: np.ndarray  # contour radius per ray
    best: np.ndarray  # largest M seen per ray
    profile: np.ndarray  # M on the ray lattice (NaN: not sampled)
    closed: np.ndarray


@jit
def search_m(px, py, src, s) -> float:
    """M of a row's pattern field at (px, py): eq. 8 without N (its sig(0) term stays)."""
    t_sum = 0.0
    for q in range(src.n_t):
        dx = px - src.tx[q]
        dy = py - src.ty[q]
        r2 = dx * dx
        r2 += dy * dy
        t_sum += k0_of_log_r2(math.log(fmax(r2, s.rad2_t)), s.off_t) * s.w_t
    o_sum = 0.0
    for q in range(src.n_o):
        dx = px - src.ox[q]
        dy = py - src.oy[q]
        r2 = dx * dx
        r2 += dy * dy
        o_sum += k0_of_log_r2(math.log(fmax(r2, src.oa2[q])), s.off_o) * src.ow[q]
    out = sig(1.0 - t_sum * t_sum, s.theta, s.ksig) + s.sig0
    out += sig(o_sum * o_sum, s.theta, s.ksig) if o_sum != 0.0 else s.sig0
    return out


@jit
def _secant(level, lo_r, lo_m, hi_r, hi_m) -> float:
    """Where the line through (lo_r, lo_m) and (hi_r, hi_m) reaches ``level``."""
    dm = hi_m - lo_m
    frac = (level - lo_m) / dm if dm > 0 else 1.0
    return lo_r + fclip(frac, 0.0, 1.0) * (hi_r - lo_r)


@jit
def _refine(level, lo, hi, ray, src, s, ps) -> float:
    """Regula falsi for the crossing of ``level`` between the (r, M) pairs ``lo`` and ``hi`` on
    the ray (cx, cy, dx, dy)."""
    lo_r, lo_m = lo
    hi_r, hi_m = hi
    cx, cy, dx, dy = ray
    for _ in range(ps.refine):
        r_new = _secant(level, lo_r, lo_m, hi_r, hi_m)
        mm = search_m(cx + r_new * dx, cy + r_new * dy, src, s)
        if mm >= level:
            hi_r, hi_m = r_new, mm
        else:
            lo_r, lo_m = r_new, mm
    return _secant(level, lo_r, lo_m, hi_r, hi_m)


@jit
def _lattice_r(j, ps) -> float:
    return min(j * ps.step, ps.max_r)


@jit
def _march(level, r_lo, cx, cy, src, s, ps, radius, best, profile) -> None:
    """First crossing of ``level`` on every ray from ``r_lo`` outward: fine lattice steps first,
    then strides of ``ps.far``, each bracket refined. Writes per ray ``radius`` (NaN where
    none), ``best`` (largest M seen) and the lattice ``profile`` (NaN where not sampled)."""
    for r in range(ps.dirs.shape[0]):
        dx, dy = ps.dirs[r, 0], ps.dirs[r, 1]
        for j in range(ps.big_j + 1):
            profile[r, j] = math.nan
        radius[r] = math.nan
        r_prev = r_lo[r]
        m_prev = search_m(cx + r_prev * dx, cy + r_prev * dy, src, s)
        best[r] = m_prev
        if m_prev >= level:
            radius[r] = r_prev
            continue
        if not r_prev < ps.max_r:
            continue
        j_next = math.floor(r_prev / ps.step + 1e-9) + 1
        n, stride, chunk = 2, 1, 0
        while True:
            got = False
            lo_r = lo_m = hi_r = hi_m = 0.0
            jj = 0
            for q in range(n):
                jj = min(j_next + stride * q, ps.big_j)
                rr = _lattice_r(jj, ps)
                mm = search_m(cx + rr * dx, cy + rr * dy, src, s)
                profile[r, jj] = mm
                if not got and mm >= level:
                    got = True
                    lo_r, lo_m, hi_r, hi_m = r_prev, m_prev, rr, mm
                best[r] = fmax(best[r], mm)
                r_prev, m_prev = rr, mm
            j_next += n * stride
            chunk += 1
            if chunk >= 2:
                n, stride = min(2 * n, 16), ps.far
            if got:
                radius[r] = _refine(level, (lo_r, lo_m), (hi_r, hi_m), (cx, cy, dx, dy), src, s, ps)
                break
            if not jj < ps.big_j:
                break


@jit
def _imbalance(cx, cy, rad, dirs, seg) -> float:
    """|arc-length centroid of the contour - centre| / mean radius."""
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


@step
def _rows(n_rows, k1, width_o, nr, big_j) -> _Rows:
    ko = max(width_o, 1)
    return _Rows(
        np.zeros((n_rows, k1), np.bool_), np.empty((n_rows, k1)), np.empty((n_rows, k1)),
        np.zeros(n_rows, np.int64), np.empty((n_rows, ko)), np.empty((n_rows, ko)),
        np.empty((n_rows, ko)), np.empty((n_rows, ko)), np.empty((n_rows, ko)),
        np.zeros(n_rows, np.int64), np.empty((n_rows, 2)), np.empty(n_rows),
        np.empty((n_rows, nr)), np.empty((n_rows, nr)), np.empty((n_rows, nr)),
        np.empty((n_rows, nr, big_j + 1)), np.zeros(n_rows, np.bool_),
    )  # fmt: skip


@step
def _sources(rows, li) -> RowSources:
    return RowSources(
        rows.tx[li], rows.ty[li], rows.n_t[li], rows.ox[li], rows.oy[li], rows.oa[li],
        rows.oa2[li], rows.ow[li], rows.n_o[li],
    )  # fmt: skip


@step
def group_targets(i, li, pm, k1, width_o, ps, rows) -> None:
    """Group row i's targets by single linkage (within ``ps.merge``); the pattern is built
    around the group of the nearest target, centred on its mean, with the pattern's pillars."""
    reach = np.zeros((k1, k1), np.bool_)
    for a in range(k1):
        for b in range(k1):
            if pm.tm[i, a] and pm.tm[i, b]:
                dx = pm.tg[i, a, 0] - pm.tg[i, b, 0]
                dy = pm.tg[i, a, 1] - pm.tg[i, b, 1]
                reach[a, b] = math.sqrt(dx * dx + dy * dy) <= ps.merge
    for c in range(k1):  # transitive closure
        for a in range(k1):
            if reach[a, c]:
                for b in range(k1):
                    if reach[c, b]:
                        reach[a, b] = True
    nearest, d_near = 0, math.inf
    for a in range(k1):
        if pm.tm[i, a]:
            d = math.sqrt(pm.tg[i, a, 0] * pm.tg[i, a, 0] + pm.tg[i, a, 1] * pm.tg[i, a, 1])
            if d < d_near:
                nearest, d_near = a, d
    count = 0
    cx, cy = 0.0, 0.0
    for a in range(k1):
        rows.use[li, a] = reach[nearest, a] and pm.tm[i, a]
        if rows.use[li, a]:
            rows.tx[li, count], rows.ty[li, count] = pm.tg[i, a, 0], pm.tg[i, a, 1]
            cx += pm.tg[i, a, 0]
            cy += pm.tg[i, a, 1]
            count += 1
    rows.n_t[li] = count
    rows.centre[li, 0], rows.centre[li, 1] = cx / count, cy / count
    q = 0
    for j in range(width_o):
        if pm.in_pattern[i, j]:
            rows.ox[li, q], rows.oy[li, q] = pm.ob[i, j, 0], pm.ob[i, j, 1]
            rows.oa[li, q], rows.oa2[li, q] = pm.orad[i, j], pm.orad[i, j] * pm.orad[i, j]
            rows.ow[li, q] = pm.w_pat[i, j]
            q += 1
    rows.n_o[li] = q


@step
def _peak_in_discs(src, s, ps) -> float:
    """The largest M inside the safe discs where a pillar reaches into one (M's maximum may
    then lie inside): on a lattice of the disc and along each such pillar's chord."""
    md = -math.inf
    for a in range(src.n_t):
        for k in range(ps.disc.shape[0]):
            px, py = src.tx[a] + ps.disc[k, 0], src.ty[a] + ps.disc[k, 1]
            md = fmax(md, search_m(px, py, src, s))
    ml = -math.inf
    for a in range(src.n_t):
        for o in range(src.n_o):
            offx, offy = src.ox[o] - src.tx[a], src.oy[o] - src.ty[a]
            a_r = src.oa[o]
            if not math.sqrt(offx * offx + offy * offy) < ps.safe + a_r:
                continue
            dist = fmax(math.sqrt(offx * offx + offy * offy), 1e-9)
            s0 = fclip(dist - a_r - 0.5, 0.0, ps.safe)
            s1 = fclip(dist + a_r, 0.0, ps.safe)
            ux, uy = offx / dist, offy / dist
            for t in range(ps.line.size):
                d = s0 + (s1 - s0) * ps.line[t]
                ml = fmax(ml, search_m(src.tx[a] + d * ux, src.ty[a] + d * uy, src, s))
    return fmax(md, ml)


@step
def safe_level(src, s, ps) -> float:
    """The smallest admissible C_P: the largest M on the enclosed targets' safe circles (each
    peak refined by a parabola through the best sample and its neighbours), over the whole
    disc where a pillar reaches into it, plus the margin."""
    ns = ps.ring.shape[0]
    m_ring = np.empty(ns)
    peak = -math.inf
    for a in range(src.n_t):
        for k in range(ns):
            m_ring[k] = search_m(src.tx[a] + ps.ring[k, 0], src.ty[a] + ps.ring[k, 1], src, s)
        j = _argmax(m_ring, ns)
        y0, ym, yp = m_ring[j], m_ring[(j - 1) % ns], m_ring[(j + 1) % ns]
        curv = ym - 2.0 * y0 + yp
        pk = y0 - ((yp - ym) * (yp - ym) / (8.0 * curv) if curv < 0 else 0.0)
        peak = fmax(peak, pk)
    into = False
    for a in range(src.n_t):
        for o in range(src.n_o):
            dx, dy = src.ox[o] - src.tx[a], src.oy[o] - src.ty[a]
            if math.sqrt(dx * dx + dy * dy) < ps.safe + src.oa[o]:
                into = True
    if into:
        peak = fmax(peak, _peak_in_discs(src, s, ps))
    return peak + ps.margin


@step
def ray_starts(src, cx, cy, ps, r_lo) -> None:
    """Where each ray from the centre leaves the safe discs holding the centre."""
    for r in range(ps.dirs.shape[0]):
        far = 0.0
        for a in range(src.n_t):
            wx, wy = src.tx[a] - cx, src.ty[a] - cy
            ww = wx * wx + wy * wy
            if ww < ps.safe * ps.safe:
                bd = wx * ps.dirs[r, 0] + wy * ps.dirs[r, 1]
                ex = bd + math.sqrt(fmax(bd * bd - ww + ps.safe * ps.safe, 0.0))
                far = fmax(far, ex)
        r_lo[r] = fmin(far, ps.max_r)


@step
def _fallback_radius(level, prof, ray, src, s, ps) -> float:
    """First crossing of ``level`` from the centre on a sampled ray profile, refined; where
    sampling missed the limiting ray's peak by a hair, the best sample."""
    radius = math.nan
    last = -1  # the last sampled lattice point below the level
    for j in range(ps.big_j + 1):
        if prof[j] >= level:
            if j == 0:
                radius = 0.0
            else:
                lo_j = last if last >= 0 else j
                lo, hi = (_lattice_r(lo_j, ps), prof[lo_j]), (_lattice_r(j, ps), prof[j])
                radius = _refine(level, lo, hi, ray, src, s, ps)
            break
        if prof[j] == prof[j]:
            last = j
    if math.isfinite(radius):
        return radius
    best_j, best_v = 0, -math.inf
    for j in range(ps.big_j + 1):
        v = prof[j] if prof[j] == prof[j] else -math.inf
        if v > best_v:
            best_j, best_v = j, v
    return _lattice_r(best_j, ps)


@step
def fallback_levels(rows, s, ps) -> None:
    """Rows whose contour did not close: the largest closed level (the smallest over rays of
    the largest M along each), its contour the first crossing from the centre. The inner
    lattice sampled is as deep as the deepest start among these rows."""
    nr = ps.dirs.shape[0]
    deepest = -math.inf
    for li in range(rows.lvl.size):
        if not rows.closed[li]:
            for r in range(nr):
                deepest = fmax(deepest, rows.r_lo[li, r])
    n_in = 0
    if deepest > -math.inf:
        n_in = min(math.ceil(deepest / ps.step - 1e-9) + 1, ps.big_j + 1)
    for li in range(rows.lvl.size):
        if rows.closed[li]:
            continue
        cx, cy = rows.centre[li, 0], rows.centre[li, 1]
        src = _sources(rows, li)
        fb = math.inf
        for r in range(nr):
            if not math.isfinite(rows.rad[li, r]):
                fb = fmin(fb, rows.best[li, r])
        fb -= ps.margin
        rows.lvl[li] = fb
        for r in range(nr):
            prof = rows.profile[li, r]
            dx, dy = ps.dirs[r, 0], ps.dirs[r, 1]
            for j in range(n_in):
                if prof[j] != prof[j]:
                    rr = _lattice_r(j, ps)
                    prof[j] = search_m(cx + rr * dx, cy + rr * dy, src, s)
            rows.rad[li, r] = _fallback_radius(fb, prof, (cx, cy, dx, dy), src, s, ps)


@step
def balance_level(rows, li, s, ps) -> float:
    """A closed, unbalanced contour (arc-length centroid off the centre by more than
    ``bal_tol`` of the mean radius) tries a few higher levels while it stays closed; the first
    balanced one is C_P, else the level found."""
    nr = ps.dirs.shape[0]
    cx, cy = rows.centre[li, 0], rows.centre[li, 1]
    seg = np.empty(nr)
    if not (rows.closed[li] and _imbalance(cx, cy, rows.rad[li], ps.dirs, seg) > ps.bal_tol):
        return rows.lvl[li]
    src = _sources(rows, li)
    new_rad, new_best = np.empty(nr), np.empty(nr)
    new_prof = np.empty((nr, ps.big_j + 1))
    cur_lvl = rows.lvl[li]
    cur_rad = rows.rad[li].copy()
    for _ in range(ps.bal_steps):
        cur_lvl = cur_lvl + ps.bal_step
        # a higher level is first reached beyond the lower one's crossing
        _march(cur_lvl, cur_rad, cx, cy, src, s, ps, new_rad, new_best, new_prof)
        for r in range(nr):
            if not math.isfinite(new_rad[r]):
                return rows.lvl[li]
        if _imbalance(cx, cy, new_rad, ps.dirs, seg) <= ps.bal_tol:
            return cur_lvl
        cur_rad[:] = new_rad
    return rows.lvl[li]


@step
def _reaches_within(rad, cx, cy, src, cap, ps) -> bool:
    """Every point of the contour ``rad`` lies within ``cap`` of its nearest enclosed target."""
    for r in range(ps.dirs.shape[0]):
        near = math.inf
        for a in range(src.n_t):
            # offset first: with one target at the centre it is exactly zero
            px = (cx - src.tx[a]) + rad[r] * ps.dirs[r, 0]
            py = (cy - src.ty[a]) + rad[r] * ps.dirs[r, 1]
            near = fmin(near, math.sqrt(px * px + py * py))
        if not near <= cap:
            return False
    return True


@step
def limit_stretch(rows, li, lvl, s, ps) -> float:
    """A contour (searched again from the rims) with a point farther than ``ps.stretch`` beyond
    the safe distance from its nearest enclosed target: the largest level between the smallest
    M on the rims (where the contour is the rims themselves) and ``lvl``, by bisection, whose
    contour fits; else ``lvl``."""
    if not math.isfinite(ps.stretch):
        return lvl
    nr = ps.dirs.shape[0]
    cap = ps.safe + ps.stretch
    cx, cy = rows.centre[li, 0], rows.centre[li, 1]
    src = _sources(rows, li)
    rad, best, prof = np.empty(nr), np.empty(nr), np.empty((nr, ps.big_j + 1))
    _march(lvl, rows.r_lo[li], cx, cy, src, s, ps, rad, best, prof)
    if _reaches_within(rad, cx, cy, src, cap, ps):
        return lvl
    lo = math.inf
    for r in range(nr):
        x = cx + rows.r_lo[li, r] * ps.dirs[r, 0]
        y = cy + rows.r_lo[li, r] * ps.dirs[r, 1]
        lo = fmin(lo, search_m(x, y, src, s))
    hi = lvl
    for _ in range(ps.stretch_steps):
        mid = 0.5 * (lo + hi)
        _march(mid, rows.r_lo[li], cx, cy, src, s, ps, rad, best, prof)
        if _reaches_within(rad, cx, cy, src, cap, ps):
            lo = mid
        else:
            hi = mid
    return lo if lo < lvl else lvl


@jit
def pattern_levels(pm, k1, width_o, miss, s, ps, level, enclosed) -> None:
    """C_P and the enclosed targets of the ``miss`` rows: group the targets, bound the level
    by the safe discs, march the rays, fall back where the contour does not close, balance."""
    nr = ps.dirs.shape[0]
    idx = np.flatnonzero(miss)
    rows = _rows(idx.size, k1, width_o, nr, ps.big_j)
    for li in range(idx.size):
        group_targets(idx[li], li, pm, k1, width_o, ps, rows)
        src = _sources(rows, li)
        cx, cy = rows.centre[li, 0], rows.centre[li, 1]
        rows.lvl[li] = safe_level(src, s, ps)
        ray_starts(src, cx, cy, ps, rows.r_lo[li])
        _march(rows.lvl[li], rows.r_lo[li], cx, cy, src, s, ps, rows.rad[li], rows.best[li],
               rows.profile[li])  # fmt: skip
        rows.closed[li] = True
        for r in range(nr):
            if not math.isfinite(rows.rad[li, r]):
                rows.closed[li] = False
    fallback_levels(rows, s, ps)
    for li in range(idx.size):
        level[idx[li]] = limit_stretch(rows, li, balance_level(rows, li, s, ps), s, ps)
        for a in range(k1):
            enclosed[idx[li], a] = rows.use[li, a]
