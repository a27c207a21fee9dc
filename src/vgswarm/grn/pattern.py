"""The adaptive entrapping pattern: the contour level C_P of the V-GRN field (paper II.D).

The pattern is the contour of the *pattern field* closest to the target(s) that

(a) encloses every target it is built around,
(b) keeps at least ``safe_distance_m`` from every visible target everywhere, and
(c) is approximately balanced around the target (see *Balance* below).

Decisions where the paper is silent (docs/vgrn.md tells why):

* **Pattern field.** M from the enclosed targets and the obstacles only
  (``include_neighbours=False``). Neighbours shape motion, not the pattern, so drones that see the
  same targets and obstacles agree on the same pattern. Compute C_C with
  ``pattern_field(..., target_mask=pattern.enclosed, ...)`` so that it lives on the same field.
* **Level.** With no obstacle inside a target's safe disc, M grows along every ray leaving the
  target up to the safe distance, so the largest M inside the disc sits on its rim. The smallest
  admissible level is therefore the largest M sampled on the safe circle of every enclosed target
  (over the whole disc when an obstacle's body reaches into it) plus ``level_margin``: no point
  with M >= level then lies inside any safe disc. That is O(rays), not O(rays x radii).
* **Contour.** Rays leave the centre (mean of the enclosed targets) at ``n_rays`` equal angles;
  the contour point on each ray is the first crossing of the level. Radii are sampled on all rays
  at once from the rim outward in steps of ``radial_step_m`` (``far_step_m`` beyond 1.5 m past
  the rim; only rays not yet crossed go on), and each bracket is refined by regula falsi.
* **Enclosure.** If some ray does not reach the level within ``max_radius_m``, the pattern is
  infeasible (``feasible=False``) and the level falls back to the largest closed level (the
  minimum over rays of the maximum of M along the ray). Its contour is the first crossing from
  the centre, so it may come closer than the safe distance, and it collapses onto the centre
  when the target sits in an obstacle's high-M zone.
  ``feasible`` also requires the final contour to enclose the targets it is built around and to
  keep the safe distance from every visible target.
* **Balance.** ``imbalance = |centroid of the contour curve - centre| / mean contour radius``,
  the centroid weighted by arc length. Uniformly spaced contour points have equal counts in
  opposite half-planes through the centre in every direction exactly when this first moment
  vanishes, so it is the rotation-invariant form of the paper's "equal numbers of points in the
  four quadrants" (a quadrant count would depend on each drone's heading, and drones would then
  disagree). ``balanced = imbalance <= balance_tolerance``. An unbalanced feasible pattern tries
  up to ``balance_steps`` higher levels, each ``balance_level_step`` above the last, while the
  contour stays closed; the first balanced one is kept, else the minimal level with
  ``balanced=False``.
* **Stretch limit.** No contour point may lie more than ``max_stretch_m`` beyond the safe
  distance from its nearest enclosed target (for one target: from the centre; measured from
  a merged group's centre, it would pinch the group's contour onto the rims). Where the
  contour of the level found so far does (a lane ahead and behind the target, a pillar just
  outside the safe circle), the level is lowered by bisection, in ``stretch_steps`` halvings
  from the smallest M on the rims up to that level, to the highest level whose contour,
  searched from the rims outward, fits. A ray whose rim M already exceeds the level keeps its
  contour point on the rim, so the safe distance still holds on the contour; the level set
  itself lies inside the rim there, and the controller keeps the rim (M capped on the rims,
  docs/vgrn.md). Without the limit, four captors spread along a lane contour 11-13 m long sit
  two at each end and none beside the target (docs/vgrn.md).
* **Several targets.** Targets are grouped by single linkage: two are in one group when they are
  within ``merge_factor * safe_distance_m`` of each other. A group gives one merged contour around
  its mean. The pattern is built around the group holding the visible target nearest to the
  ``observer`` (default the frame origin, i.e. the drone itself in its body frame); ``enclosed``
  tells which targets that is. Only that group is in the pattern field: another group's low-M
  well would pull the contour out towards it. The safe distance is still checked against every
  visible target. Far-apart targets therefore get separate patterns, and each drone entraps the
  group nearest to it; the switch from one merged to two separate patterns is abrupt.
* **No target.** A drone with no visible target gets ``has_target=False``; its ``level``,
  ``min_level``, ``imbalance``, ``centre``, ``radii`` and ``contour`` are NaN, ``feasible`` and
  ``balanced`` False. This is the only place NaN appears.

Inputs may have any leading batch shape (one row per drone, each with its own map); they
broadcast against each other. Position arrays may carry a z column, which is ignored.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from vgswarm.geometry import norm
from vgswarm.grn.field import (
    FieldParams,
    prepare_sources,
    require_positive,
    sig,
    sum_prepared,
)

__all__ = [
    "Pattern",
    "PatternParams",
    "contour_polylines",
    "entrapping_pattern",
    "pattern_field",
    "pattern_params_for",
]


@dataclass(frozen=True)
class PatternParams:
    """Parameters of the pattern search (lengths in metres, levels in units of M)."""

    safe_distance_m: float = 3.0
    n_rays: int = 72
    max_radius_m: float = 15.0
    # coarse step along rays, finer than an obstacle's bump; brackets are refined by regula falsi
    radial_step_m: float = 0.25
    # sample spacing once a ray is 1.5 m past the rim (a multiple of radial_step_m)
    far_step_m: float = 0.5
    refine_iterations: int = 2
    # samples on each safe circle; the peak is refined by a parabola through the best three
    n_safe_samples: int = 180
    level_margin: float = 1e-6
    # largest accepted |contour centroid - centre| / mean radius; a droplet in a cone is ~0.1,
    # a contour squeezed against one wall ~0.5
    balance_tolerance: float = 0.25
    balance_steps: int = 4
    balance_level_step: float = 0.01
    # targets closer than merge_factor * safe_distance_m share one pattern; up to about 4 the
    # merged contour (a peanut) still encloses both with the default field
    merge_factor: float = 3.0
    # no contour point farther than this beyond the safe distance: where keeping the safe
    # distance everywhere would stretch the pattern farther (a narrow lane, a pillar near the
    # target), the level is lowered until it fits, by bisection in stretch_steps halvings; the
    # contour then stays on the safe circle where M already exceeds the level there (inf: off).
    # 0.7 m leaves room, within the 1 m ring tolerance of the paper criterion, for the keepers'
    # 0.1 m settling bias and their ranging error (docs/vgrn.md)
    max_stretch_m: float = 0.7
    stretch_steps: int = 8

    def __post_init__(self) -> None:
        require_positive(
            self, "safe_distance_m", "max_radius_m", "radial_step_m", "far_step_m", "merge_factor"
        )
        if self.max_radius_m <= self.safe_distance_m:
            raise ValueError("PatternParams.max_radius_m must exceed safe_distance_m")
        if self.n_rays < 8 or self.n_safe_samples < 8:
            raise ValueError("PatternParams.n_rays and n_safe_samples must be >= 8")
        if not self.max_stretch_m > 0:
            raise ValueError("PatternParams.max_stretch_m must be > 0 (inf: no limit)")
        for name in ("refine_iterations", "balance_steps", "stretch_steps"):
            if getattr(self, name) < 0:
                raise ValueError(f"PatternParams.{name} must be >= 0")
        for name in ("level_margin", "balance_tolerance", "balance_level_step"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"PatternParams.{name} must be >= 0")


def pattern_params_for(safe_distance_m: float, base: PatternParams | None = None) -> PatternParams:
    """``base`` (default: the defaults) for a ring of ``safe_distance_m``, searching rays at
    least 12 m beyond it (the defaults' margin: 3 m ring, 15 m reach), so that a mission's wide
    ring (a large swarm) never falls outside the pattern search."""
    base = base or PatternParams()
    reach = max(base.max_radius_m, safe_distance_m + 12.0)
    return replace(base, safe_distance_m=safe_distance_m, max_radius_m=reach)


@dataclass(frozen=True)
class Pattern:
    """The entrapping pattern of each drone (batch shape ``S``, ``n_rays`` rays, ``K`` targets).

    ``level`` is C_P; ``min_level`` the safe-distance bound it started from; ``radii`` the
    distance from ``centre`` to the first crossing of ``level`` along each of ``ray_angles``
    (radians, counter-clockwise from +x); ``contour`` those points. NaN only where
    ``has_target`` is False.
    """

    level: np.ndarray  # S
    min_level: np.ndarray  # S
    has_target: np.ndarray  # S bool
    feasible: np.ndarray  # S bool
    balanced: np.ndarray  # S bool
    imbalance: np.ndarray  # S
    centre: np.ndarray  # S + (2,)
    enclosed: np.ndarray  # S + (K,) bool
    ray_angles: np.ndarray  # (n_rays,)
    radii: np.ndarray  # S + (n_rays,)
    contour: np.ndarray  # S + (n_rays, 2)


def pattern_field(
    points: np.ndarray,
    targets: np.ndarray,
    target_mask: np.ndarray | None,
    obstacles: np.ndarray | None,
    obstacle_radius: np.ndarray | float | None,
    obstacle_mask: np.ndarray | None,
    field_params: FieldParams,
) -> np.ndarray:
    """M of the pattern field (targets and obstacles, no neighbours) at ``points (..., P, 2)``.

    To compare a drone's C_C with its C_P, pass ``pattern.enclosed`` as ``target_mask``.
    """
    fp = field_params
    sig0 = float(sig(0.0, fp.theta, fp.k))
    tg = prepare_sources(targets, target_mask, fp.target_length_m, fp.target_radius_m)
    out = sig(1.0 - np.square(sum_prepared(points, tg)), fp.theta, fp.k)
    if obstacles is None or obstacles.shape[-2] == 0:
        out += sig0  # sig(O^2) of no obstacles
    else:
        ob = prepare_sources(obstacles, obstacle_mask, fp.obstacle_length_m, obstacle_radius)
        out = out + sig(np.square(sum_prepared(points, ob)), fp.theta, fp.k)
    out += sig0  # N is left out of the pattern field; its constant sig(0) term stays
    return out


class _Maps:
    """Every drone's map, flattened to a batch of B rows, and the pattern field over it."""

    def __init__(self, targets, tmask, obstacles, orad, omask, fp: FieldParams):
        self.fp = fp
        self.tg = prepare_sources(targets, tmask, fp.target_length_m, fp.target_radius_m)
        self.ob = prepare_sources(obstacles, omask, fp.obstacle_length_m, orad)
        self.has_obstacles = obstacles.shape[1] > 0
        self.n = targets.shape[0]
        self.sig0 = float(sig(0.0, fp.theta, fp.k))

    def M(self, rows: np.ndarray | None, pts: np.ndarray) -> np.ndarray:
        """M at ``pts (R, S, 2)``, row r on drone ``rows[r]``'s map (None: row r is drone r)."""
        th, k = self.fp.theta, self.fp.k
        tg = self.tg if rows is None else self.tg.rows(rows)
        T = sum_prepared(pts, tg)
        # N is left out of the pattern field; its constant sig(0) term stays so levels match M
        out = sig(1.0 - T * T, th, k) + self.sig0
        if self.has_obstacles:
            ob = self.ob if rows is None else self.ob.rows(rows)
            out += sig(np.square(sum_prepared(pts, ob)), th, k)
        else:
            out += self.sig0
        return out


def _secant(level, lo_r, lo_m, hi_r, hi_m) -> np.ndarray:
    """Where the straight line through (lo_r, lo_m) and (hi_r, hi_m) reaches ``level``."""
    dm = hi_m - lo_m
    frac = np.where(dm > 0, (level - lo_m) / np.where(dm > 0, dm, 1.0), 1.0)
    return lo_r + np.clip(frac, 0.0, 1.0) * (hi_r - lo_r)


class _Rays:
    """``nr`` rays from each of L centres, flattened drone-major to R = L * nr rays."""

    def __init__(self, maps: _Maps, drones: np.ndarray | None, centre, dirs, pp: PatternParams):
        self.maps, self.drones, self.pp = maps, drones, pp
        self.L, self.nr = centre.shape[0], dirs.shape[0]
        self.R = self.L * self.nr
        ids = np.arange(maps.n) if drones is None else drones
        self.rows = np.repeat(ids, self.nr)
        self.origin = np.repeat(centre, self.nr, axis=0)
        self.dirs = np.tile(dirs, (self.L, 1))
        # the sample lattice r = j * step, j = 0..J, its last point moved onto max_radius
        self.J = int(np.ceil(pp.max_radius_m / pp.radial_step_m - 1e-9))

    def lattice_r(self, j: np.ndarray) -> np.ndarray:
        return np.minimum(j * self.pp.radial_step_m, self.pp.max_radius_m)

    def M(self, sel: np.ndarray, r: np.ndarray) -> np.ndarray:
        """M at radii ``r (len(sel), S)`` along rays ``sel``."""
        pts = self.origin[sel, None, :] + r[:, :, None] * self.dirs[sel, None, :]
        if sel.size == self.R:
            # all rays at once: evaluate drone by drone, which saves gathering the maps per ray
            return self.maps.M(self.drones, pts.reshape(self.L, -1, 2)).reshape(self.R, -1)
        return self.maps.M(self.rows[sel], pts)

    def refine(self, sel, level, lo_r, lo_m, hi_r, hi_m) -> np.ndarray:
        """Crossing of ``level`` inside brackets [lo, hi] on rays ``sel`` by regula falsi."""
        # M is smooth within one step, so each iteration gains about two digits
        for _ in range(self.pp.refine_iterations):
            r_new = _secant(level, lo_r, lo_m, hi_r, hi_m)
            mm = self.M(sel, r_new[:, None])[:, 0]
            up = mm >= level
            hi_r, hi_m = np.where(up, r_new, hi_r), np.where(up, mm, hi_m)
            lo_r, lo_m = np.where(up, lo_r, r_new), np.where(up, lo_m, mm)
        return _secant(level, lo_r, lo_m, hi_r, hi_m)

    def march(self, level: np.ndarray, r_lo: np.ndarray):
        """First crossing of ``level (L,)`` along every ray for r in [r_lo (L, nr), max_radius].

        Returns per ray (R,): the crossing radius (NaN where none), the largest M seen, and the
        lattice samples taken, ``profile (R, J + 1)``, NaN where not sampled. Samples sit on the
        lattice (plus r_lo), so later searches on the same rays can reuse them.
        """
        R, J = self.R, self.J
        level = np.repeat(level, self.nr)
        r_lo = r_lo.ravel()
        profile = np.full((R, J + 1), np.nan)
        radius = np.full(R, np.nan)
        m_prev = self.M(np.arange(R), r_lo[:, None])[:, 0]
        best_m, r_prev = m_prev.copy(), r_lo.copy()
        hit = m_prev >= level
        radius[hit] = r_lo[hit]
        lo_r, lo_m, hi_r, hi_m = np.zeros(R), np.zeros(R), np.zeros(R), np.zeros(R)
        bracketed = np.zeros(R, dtype=bool)
        active = ~hit & (r_lo < self.pp.max_radius_m)
        j_next = np.floor(r_lo / self.pp.radial_step_m + 1e-9).astype(np.intp) + 1
        # short first chunks at full resolution: most rays cross soon after the rim; the rest go
        # on in longer chunks, sampled every far_stride lattice points
        far_stride = max(round(self.pp.far_step_m / self.pp.radial_step_m), 1)
        n, stride, chunk = 2, 1, 0
        while active.any():
            idx = np.flatnonzero(active)
            jj = np.minimum(j_next[idx, None] + stride * np.arange(n), J)
            rr = self.lattice_r(jj)
            m = self.M(idx, rr)
            profile[idx[:, None], jj] = m
            ge = m >= level[idx, None]
            got = ge.any(axis=1)
            j = np.argmax(ge, axis=1)
            ar = np.arange(idx.size)
            h = idx[got]
            lo_r[h] = np.where(j > 0, rr[ar, j - 1], r_prev[idx])[got]
            lo_m[h] = np.where(j > 0, m[ar, j - 1], m_prev[idx])[got]
            hi_r[h], hi_m[h] = rr[ar, j][got], m[ar, j][got]
            bracketed[h] = True
            best_m[idx] = np.maximum(best_m[idx], m.max(axis=1))
            r_prev[idx], m_prev[idx] = rr[:, -1], m[:, -1]
            j_next[idx] += n * stride
            active[idx] = ~got & (jj[:, -1] < J)
            chunk += 1
            if chunk >= 2:
                n, stride = min(2 * n, 16), far_stride
        b = np.flatnonzero(bracketed)
        if b.size:
            radius[b] = self.refine(b, level[b], lo_r[b], lo_m[b], hi_r[b], hi_m[b])
        return radius, best_m, profile

    def first_crossing_in_profile(self, sel, level, profile) -> np.ndarray:
        """First crossing of ``level (len(sel),)`` from lattice samples ``profile[sel]``.

        Missing samples (NaN) count as below the level. Returns NaN where none is found.
        """
        ge = profile >= level[:, None]
        got = ge.any(axis=1)
        j = np.argmax(ge, axis=1)
        radius = np.full(sel.size, np.nan)
        radius[got & (j == 0)] = 0.0
        # far from the rim the lattice is sampled sparsely: bracket with the last sample taken
        cols = np.arange(profile.shape[1])
        last = np.maximum.accumulate(np.where(np.isfinite(profile), cols, -1), axis=1)
        k = np.flatnonzero(got & (j > 0))
        if k.size:
            lo_j = last[k, j[k] - 1]
            lo_j = np.where(lo_j >= 0, lo_j, j[k])
            lo_m = profile[k, lo_j]
            radius[k] = self.refine(
                sel[k],
                level[k],
                self.lattice_r(lo_j),
                lo_m,
                self.lattice_r(j[k]),
                profile[k, j[k]],
            )
        return radius


def _imbalance(contour: np.ndarray, centre: np.ndarray, radii: np.ndarray) -> np.ndarray:
    """|arc-length centroid of the closed contour - centre| / mean radius, per row."""
    nxt = np.roll(contour, -1, axis=-2)
    seg = norm(nxt - contour, axis=-1)
    mid = 0.5 * (nxt + contour)
    total = np.maximum(seg.sum(axis=-1, keepdims=True), 1e-12)
    centroid = (mid * seg[..., None]).sum(axis=-2) / total
    return norm(centroid - centre, axis=-1) / np.maximum(radii.mean(axis=-1), 1e-12)


def _batch(arr, tail: int) -> tuple[int, ...]:
    return np.shape(arr)[: np.ndim(arr) - tail]


def _rim_max(maps: _Maps, drones, live, targets, use, pp: PatternParams, into, obstacles, orad):
    """Largest M on the safe circles of the ``use``-masked targets.

    ``into (L, K, Ko)`` flags obstacles reaching into a target's safe disc; for those drones
    the maximum is taken over the whole disc.
    """
    n = pp.n_safe_samples
    ang = np.linspace(0.0, 2.0 * np.pi, n, endpoint=False)
    ring = pp.safe_distance_m * np.stack([np.cos(ang), np.sin(ang)], axis=-1)
    K = targets.shape[1]
    L = live.size
    m = maps.M(drones, (targets[:, :, None, :] + ring).reshape(L, K * n, 2)).reshape(L, K, n)
    # a parabola through the best sample and its two neighbours recovers the peak between samples
    j = np.argmax(m, axis=-1)[..., None]
    y0 = np.take_along_axis(m, j, -1)[..., 0]
    ym = np.take_along_axis(m, (j - 1) % n, -1)[..., 0]
    yp = np.take_along_axis(m, (j + 1) % n, -1)[..., 0]
    curv = ym - 2.0 * y0 + yp
    peak = y0 - np.where(curv < 0, (yp - ym) ** 2 / (8.0 * np.where(curv < 0, curv, -1.0)), 0.0)
    peak = np.where(use, peak, -np.inf).max(axis=1)
    disc_rows = into.any(axis=(1, 2))
    if disc_rows.any():
        # an obstacle reaching into a safe disc can put M's maximum inside it: sample the disc
        d = np.flatnonzero(disc_rows)
        fr = np.linspace(0.0, 1.0, 16, endpoint=False)
        ang_d = ang[:: max(n // 90, 1)]
        disc = (
            pp.safe_distance_m
            * fr[:, None, None]
            * np.stack([np.cos(ang_d), np.sin(ang_d)], axis=-1)[None]
        ).reshape(-1, 2)
        pts_d = (targets[d][:, :, None, :] + disc).reshape(d.size, -1, 2)
        md = maps.M(live[d], pts_d).reshape(d.size, K, -1)
        md = np.where(use[d][..., None], md, -np.inf).max(axis=(1, 2))
        # the peak sits on or near the obstacle: sample each target-to-obstacle line densely
        # ``d`` counts live drones; the obstacle arrays hold every drone
        rows = live[d]
        tk, ob = targets[d][:, :, None, :], obstacles[rows][:, None]
        a = orad[rows][:, None, :, None]
        off = ob - tk
        dist = np.maximum(norm(off, axis=-1, keepdims=True), 1e-9)
        s0 = np.clip(dist - a - 0.5, 0.0, pp.safe_distance_m)
        s1 = np.clip(dist + a, 0.0, pp.safe_distance_m)
        s = s0 + (s1 - s0) * np.linspace(0.0, 1.0, 32)
        line = tk[..., None, :] + s[..., None] * (off / dist)[..., None, :]
        ml = maps.M(live[d], line.reshape(d.size, -1, 2)).reshape(s.shape)
        ml = np.where(into[d][..., None], ml, -np.inf).max(axis=(1, 2, 3))
        peak[d] = np.maximum(peak[d], np.maximum(md, ml))
    return peak


def _reach(centre, dirs, rad, targets, use):
    """Per contour point (rows, rays): its distance to the nearest enclosed target."""
    # offset first: with one target at the centre it is exactly zero
    off = (centre[:, None] - targets)[:, None] + (rad[..., None] * dirs)[:, :, None]
    return np.where(use[:, None], norm(off, axis=-1), np.inf).min(axis=2)


def _limit_stretch(maps, drones, live, centre, dirs, pp, lvl, rad, r_lo, targets, use):
    """Rows whose contour (searched again from the rims) has a point farther than
    ``max_stretch_m`` beyond the safe distance from its nearest enclosed target: the largest
    level between the smallest M on the rims (where the contour is the rims themselves) and
    the one found, by bisection, whose contour fits; returns the levels and radii."""
    if not np.isfinite(pp.max_stretch_m):
        return lvl, rad
    cap = pp.safe_distance_m + pp.max_stretch_m
    nr = dirs.shape[0]
    rays = _Rays(maps, drones, centre, dirs, pp)
    now = rays.march(lvl, r_lo)[0].reshape(-1, nr)
    over = np.flatnonzero(~(_reach(centre, dirs, now, targets, use) <= cap).all(axis=1))
    if not over.size:
        return lvl, rad
    lvl, rad = lvl.copy(), rad.copy()
    sub = _Rays(maps, live[over], centre[over], dirs, pp)
    rim = sub.M(np.arange(sub.R), r_lo[over].reshape(-1, 1)).reshape(over.size, nr)
    lo, hi = rim.min(axis=1), lvl[over]
    best = r_lo[over].copy()  # the contour at lo: every ray already there at its rim
    for _ in range(pp.stretch_steps):
        mid = 0.5 * (lo + hi)
        trial = sub.march(mid, r_lo[over])[0].reshape(over.size, nr)
        fits = (_reach(centre[over], dirs, trial, targets[over], use[over]) <= cap).all(axis=1)
        lo, hi = np.where(fits, mid, lo), np.where(fits, hi, mid)
        best = np.where(fits[:, None], trial, best)
    shrink = lo < lvl[over]
    lvl[over[shrink]], rad[over[shrink]] = lo[shrink], best[shrink]
    return lvl, rad


def entrapping_pattern(
    targets: np.ndarray,
    target_mask: np.ndarray | None,
    obstacles: np.ndarray | None,
    obstacle_radius: np.ndarray | float | None,
    obstacle_mask: np.ndarray | None,
    field_params: FieldParams | None = None,
    pattern_params: PatternParams | None = None,
    *,
    observer: np.ndarray | None = None,
) -> Pattern:
    """Find each drone's entrapping pattern: the level C_P and its contour (module docstring).

    Shapes: ``targets (..., K, 2|3)``, ``target_mask (..., K)``, ``obstacles (..., Ko, 2|3)``,
    ``obstacle_radius`` scalar or ``(..., Ko)``, ``obstacle_mask (..., Ko)`` (masks None: all
    valid; obstacles None: none), ``observer (..., 2)`` (default the origin). Leading axes
    broadcast; the result carries their broadcast shape.
    """
    fp = FieldParams() if field_params is None else field_params
    pp = PatternParams() if pattern_params is None else pattern_params

    targets = np.asarray(targets, dtype=float)[..., :2]
    tmask = (
        np.ones(targets.shape[:-1], dtype=bool)
        if target_mask is None
        else np.asarray(target_mask, dtype=bool)
    )
    if obstacles is None:
        obstacles = np.zeros((0, 2))
        omask = np.zeros((0,), dtype=bool)
        orad = np.ones((0,))
    else:
        obstacles = np.asarray(obstacles, dtype=float)[..., :2]
        omask = (
            np.ones(obstacles.shape[:-1], dtype=bool)
            if obstacle_mask is None
            else np.asarray(obstacle_mask, dtype=bool)
        )
        if obstacle_radius is None:
            raise ValueError("obstacles need obstacle_radius (scalar or one per obstacle)")
        orad = np.asarray(obstacle_radius, dtype=float)
        orad = np.broadcast_to(orad, np.broadcast_shapes(orad.shape, omask.shape))
    observer = np.zeros(2) if observer is None else np.asarray(observer, dtype=float)[..., :2]

    batch = np.broadcast_shapes(
        _batch(targets, 2),
        _batch(tmask, 1),
        _batch(obstacles, 2),
        _batch(omask, 1),
        _batch(orad, 1),
        _batch(observer, 1),
    )
    K, Ko = targets.shape[-2], obstacles.shape[-2]
    B = int(np.prod(batch))
    targets = np.broadcast_to(targets, (*batch, K, 2)).reshape(B, K, 2)
    tmask = np.broadcast_to(tmask, (*batch, K)).reshape(B, K)
    obstacles = np.broadcast_to(obstacles, (*batch, Ko, 2)).reshape(B, Ko, 2)
    omask = np.broadcast_to(omask, (*batch, Ko)).reshape(B, Ko)
    orad = np.broadcast_to(orad, (*batch, Ko)).reshape(B, Ko)
    observer = np.broadcast_to(observer, (*batch, 2)).reshape(B, 2)
    # garbage in masked rows must not reach the geometry below
    targets = np.where(tmask[..., None], targets, 0.0)

    nr = pp.n_rays
    ray_angles = np.linspace(0.0, 2.0 * np.pi, nr, endpoint=False)
    dirs = np.stack([np.cos(ray_angles), np.sin(ray_angles)], axis=-1)

    level = np.full(B, np.nan)
    min_level = np.full(B, np.nan)
    feasible = np.zeros(B, dtype=bool)
    balanced = np.zeros(B, dtype=bool)
    imbalance = np.full(B, np.nan)
    centre = np.full((B, 2), np.nan)
    radii = np.full((B, nr), np.nan)
    enclosed = np.zeros((B, K), dtype=bool)
    has_target = tmask.any(axis=1)

    live = np.flatnonzero(has_target)
    if live.size:
        tg, tm = targets[live], tmask[live]

        # group targets by single linkage (transitive closure by repeated squaring)
        d_tt = norm(tg[:, :, None] - tg[:, None], axis=-1)
        reach = (d_tt <= pp.merge_factor * pp.safe_distance_m) & tm[:, :, None] & tm[:, None]
        for _ in range(int(np.ceil(np.log2(max(K, 2))))):
            reach = (reach.astype(float) @ reach.astype(float)) > 0
        d_obs = np.where(tm, norm(tg - observer[live, None], axis=-1), np.inf)
        nearest = np.argmin(d_obs, axis=1)
        use = reach[np.arange(live.size), nearest] & tm
        enclosed[live] = use
        c = (tg * use[..., None]).sum(axis=1) / use.sum(axis=1, keepdims=True)
        centre[live] = c
        # only the enclosed group shapes its pattern: another group's low-M well would pull the
        # contour out towards it
        maps = _Maps(targets, enclosed, obstacles, orad, omask, fp)

        # safe-distance bound on the level
        R = pp.safe_distance_m
        d_to = norm(obstacles[live][:, None] - tg[:, :, None], axis=-1)
        into = (d_to < R + orad[live][:, None]) & omask[live][:, None] & use[..., None]
        # None: every drone is live, so the maps need no gathering
        drones = None if live.size == B else live
        lvl = _rim_max(maps, drones, live, tg, use, pp, into, obstacles, orad) + pp.level_margin
        min_level[live] = lvl

        # rays start where they leave the safe disc holding the centre: no crossing inside
        L = live.size
        w = tg - c[:, None]
        bdot = np.einsum("bkd,rd->bkr", w, dirs)
        disc_c = (np.einsum("bkd,bkd->bk", w, w) < R * R) & use
        ex = bdot + np.sqrt(np.maximum(bdot**2 - (w * w).sum(-1)[..., None] + R * R, 0.0))
        r_lo = np.minimum(np.where(disc_c[..., None], ex, 0.0).max(axis=1), pp.max_radius_m)

        rays = _Rays(maps, drones, c, dirs, pp)
        rad, best_m, profile = rays.march(lvl, r_lo)
        rad, best_m = rad.reshape(L, nr), best_m.reshape(L, nr)
        closed = np.isfinite(rad).all(axis=1)

        # infeasible: the largest closed level, searched from the centre outward
        open_ = np.flatnonzero(~closed)
        if open_.size:
            fb = np.where(np.isfinite(rad[open_]), np.inf, best_m[open_]).min(axis=1)
            fb -= pp.level_margin
            lvl[open_] = fb
            sel = (open_[:, None] * nr + np.arange(nr)).ravel()
            prof = profile[sel]
            # the march started at the rim; only the lattice inside it is still unsampled
            n_in = int(np.ceil(r_lo[open_].max() / pp.radial_step_m - 1e-9)) + 1
            j_in = np.arange(min(n_in, rays.J + 1))
            r_in = np.broadcast_to(rays.lattice_r(j_in), (sel.size, j_in.size))
            inner = rays.M(sel, r_in)
            todo = np.isnan(prof[:, : j_in.size])
            prof[:, : j_in.size] = np.where(todo, inner, prof[:, : j_in.size])
            rad_o = rays.first_crossing_in_profile(sel, np.repeat(fb, nr), prof)
            # sampling can miss the limiting ray's peak by a hair: take its best sample
            best_j = np.argmax(np.where(np.isnan(prof), -np.inf, prof), axis=1)
            rad_o = np.where(np.isfinite(rad_o), rad_o, rays.lattice_r(best_j))
            rad[open_] = rad_o.reshape(open_.size, nr)

        pts = c[:, None] + rad[..., None] * dirs
        imb = _imbalance(pts, c, rad)

        # balance: raise the level in a few bounded steps while the contour stays closed
        try_rows = np.flatnonzero(closed & (imb > pp.balance_tolerance))
        cur_lvl, cur_rad = lvl[try_rows].copy(), rad[try_rows].copy()
        for _ in range(pp.balance_steps):
            if not try_rows.size:
                break
            cur_lvl = cur_lvl + pp.balance_level_step
            # a higher level is first reached beyond the lower one's crossing: march on from it
            sub = _Rays(maps, live[try_rows], c[try_rows], dirs, pp)
            new_rad = sub.march(cur_lvl, cur_rad)[0].reshape(try_rows.size, nr)
            ok = np.isfinite(new_rad).all(axis=1)
            new_pts = c[try_rows, None] + new_rad[..., None] * dirs
            new_imb = np.where(ok, _imbalance(new_pts, c[try_rows], new_rad), np.inf)
            good = ok & (new_imb <= pp.balance_tolerance)
            g = try_rows[good]
            lvl[g], rad[g], imb[g] = cur_lvl[good], new_rad[good], new_imb[good]
            keep = ok & ~good
            try_rows, cur_lvl, cur_rad = try_rows[keep], cur_lvl[keep], new_rad[keep]

        lvl, rad = _limit_stretch(maps, drones, live, c, dirs, pp, lvl, rad, r_lo, tg, use)

        pts = c[:, None] + rad[..., None] * dirs
        imb = _imbalance(pts, c, rad)
        # the safe distance is checked on the final contour against every visible target
        d_ct = norm(pts[:, :, None] - tg[:, None], axis=-1)
        d_min = np.where(tm[:, None], d_ct, np.inf).min(axis=(1, 2))
        # (a) every enclosed target lies inside the star-shaped contour seen from the centre
        rho = norm(w, axis=-1)
        phi = np.arctan2(w[..., 1], w[..., 0]) % (2.0 * np.pi)
        u = phi / (2.0 * np.pi / nr)
        j0 = np.floor(u).astype(np.intp) % nr
        f = u - np.floor(u)
        r_phi = (1 - f) * np.take_along_axis(rad, j0, 1) + f * np.take_along_axis(
            rad, (j0 + 1) % nr, 1
        )
        inside = np.where(use, rho < r_phi, True).all(axis=1)
        level[live] = lvl
        radii[live] = rad
        imbalance[live] = imb
        feasible[live] = closed & inside & (d_min >= R * (1.0 - 1e-3))
        balanced[live] = imb <= pp.balance_tolerance

    contour = centre[:, None] + radii[..., None] * dirs
    return Pattern(
        level=level.reshape(batch),
        min_level=min_level.reshape(batch),
        has_target=has_target.reshape(batch),
        feasible=feasible.reshape(batch),
        balanced=balanced.reshape(batch),
        imbalance=imbalance.reshape(batch),
        centre=centre.reshape(*batch, 2),
        enclosed=enclosed.reshape(*batch, K),
        ray_angles=ray_angles,
        radii=radii.reshape(*batch, nr),
        contour=contour.reshape(*batch, nr, 2),
    )


def contour_polylines(
    x: np.ndarray, y: np.ndarray, field: np.ndarray, level: float
) -> list[np.ndarray]:
    """Polylines ``(n, 2)`` of ``field (ny, nx)`` at ``level`` on the grid axes ``x``, ``y``.

    For figures: the pattern itself comes from :func:`entrapping_pattern`.
    """
    import contourpy

    gen = contourpy.contour_generator(x=np.asarray(x), y=np.asarray(y), z=np.asarray(field))
    return [np.asarray(line) for line in gen.lines(level)]
