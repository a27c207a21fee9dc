"""Episode metrics: entrapment success (paper Fig. 8), entrapment error (eq. 11), safety.

Thresholds (documented in docs and in every summary):

* *on the ring*: a captor's horizontal distance to the target is within ``tolerance`` of the
  encirclement radius (the scenario's safe distance);
* *stopped*: its speed relative to the target is below ``stop_speed`` (relative, so that a
  swarm escorting a moving target counts as stopped around it);
* failed captors never count.

The paper's criterion splits the disc around the target into three fixed 120 deg sectors
(starting at ``sector_offset``, world frame) and succeeds when each holds at least one captor
that is stopped on the ring. The rotation-invariant variant succeeds when at least three such
captors leave no angular gap over 120 deg; it implies the paper's criterion.

A criterion *succeeds* at the first time from which it holds without a break for the scenario's
``success_hold_s`` (:func:`first_held_time`, held success, the headline of every report);
:func:`first_time` gives the first tick it holds at all (first success).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from scipy.spatial import cKDTree

_SECTOR = 2.0 * np.pi / 3.0


def ring_qualified(
    captor_pos: np.ndarray,
    captor_vel: np.ndarray,
    target_pos: np.ndarray,
    target_vel: np.ndarray,
    eligible: np.ndarray,
    radius: float,
    tolerance: float,
    stop_speed: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Per tick and captor: stopped on the ring (T, n), and the bearing from the target (T, n)."""
    rel = captor_pos[..., :2] - target_pos[:, None, :2]
    dist = np.linalg.norm(rel, axis=-1)
    rel_speed = np.linalg.norm(captor_vel - target_vel[:, None, :], axis=-1)
    ok = eligible & (np.abs(dist - radius) <= tolerance) & (rel_speed < stop_speed)
    return ok, np.arctan2(rel[..., 1], rel[..., 0])


def contour_qualified(
    captor_pos: np.ndarray,
    captor_vel: np.ndarray,
    target_pos: np.ndarray,
    target_vel: np.ndarray,
    eligible: np.ndarray,
    ray_angles: np.ndarray,
    radii: np.ndarray,
    tolerance: float,
    stop_speed: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Like :func:`ring_qualified`, but the ring is a star-shaped contour around the target.

    ``radii (T, R)`` are the contour's distances from the target along ``ray_angles (R,)``
    (world frame, uniformly spaced from ``ray_angles[0]``); a captor qualifies when it is
    stopped within ``tolerance`` of the contour along its own bearing.
    """
    off, bearing = contour_offset(captor_pos, target_pos, ray_angles, radii)
    rel_speed = np.linalg.norm(captor_vel - target_vel[:, None, :], axis=-1)
    ok = eligible & (np.abs(off) <= tolerance) & (rel_speed < stop_speed)
    return ok, bearing


def contour_offset(
    captor_pos: np.ndarray, centre: np.ndarray, ray_angles: np.ndarray, radii: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Per tick and captor (T, n): how far outside the star-shaped contour (``radii (T, R)``
    from ``centre (T, 2|3)`` along ``ray_angles (R,)``) it is along its own bearing (negative
    inside; the contour's radius there interpolated between rays), and that bearing."""
    rel = captor_pos[..., :2] - centre[:, None, :2]
    dist = np.linalg.norm(rel, axis=-1)
    bearing = np.arctan2(rel[..., 1], rel[..., 0])
    n_rays = len(ray_angles)
    pos = ((bearing - ray_angles[0]) % (2 * np.pi)) / (2 * np.pi) * n_rays
    lo = np.floor(pos).astype(int) % n_rays
    hi = (lo + 1) % n_rays
    frac = pos - np.floor(pos)
    r_lo = np.take_along_axis(radii, lo, axis=1)
    r_hi = np.take_along_axis(radii, hi, axis=1)
    contour_r = (1 - frac) * r_lo + frac * r_hi
    return dist - contour_r, bearing


def target_groups(target_pos: np.ndarray, merge_distance: float) -> np.ndarray:
    """Per tick and target (T, m): the target's group, named by its lowest target index.

    Groups are single-linkage clusters of the horizontal positions ``target_pos (T, m, 2|3)``:
    two targets within ``merge_distance`` are in one group, as the V-GRN pattern merges them
    (:mod:`vgswarm.grn.pattern`).
    """
    xy = np.asarray(target_pos, dtype=float)[..., :2]
    m = xy.shape[1]
    reach = np.linalg.norm(xy[:, :, None] - xy[:, None], axis=-1) <= merge_distance
    for _ in range(int(np.ceil(np.log2(max(m, 2))))):
        reach = np.matmul(reach.astype(np.int64), reach.astype(np.int64)) > 0
    return np.argmax(reach, axis=-1)  # the first True of each row: the group's lowest index


def sector_success(qualified: np.ndarray, bearing: np.ndarray, offset_rad: float = 0.0):
    """Paper criterion per tick (T,): every fixed 120 deg sector holds a qualified captor."""
    sector = np.floor(((bearing - offset_rad) % (2 * np.pi)) / _SECTOR).astype(int)
    sector = np.minimum(sector, 2)  # guards the floating-point edge at exactly 2*pi
    hits = np.stack([(qualified & (sector == s)).any(axis=-1) for s in range(3)], axis=-1)
    return hits.all(axis=-1)


def max_gap_success(qualified: np.ndarray, bearing: np.ndarray) -> np.ndarray:
    """Rotation-invariant criterion per tick (T,): >= 3 qualified captors, no gap over 120 deg."""
    angles = np.where(qualified, bearing % (2 * np.pi), np.nan)
    angles = np.sort(angles, axis=-1)  # NaNs sort last
    count = qualified.sum(axis=-1)
    gaps = np.diff(angles, axis=-1)  # NaN beyond the valid ones
    inner = np.nanmax(np.where(np.isnan(gaps), -np.inf, gaps), axis=-1, initial=-np.inf)
    last = np.take_along_axis(angles, np.maximum(count - 1, 0)[:, None], axis=-1)[:, 0]
    wrap = angles[:, 0] + 2 * np.pi - last
    largest = np.maximum(inner, wrap)
    return (count >= 3) & (largest <= _SECTOR + 1e-9)


def first_time(times: np.ndarray, mask: np.ndarray) -> float | None:
    """First time at which ``mask`` holds, or None."""
    idx = np.flatnonzero(mask)
    return float(times[idx[0]]) if len(idx) else None


def first_held_time(times: np.ndarray, mask: np.ndarray, hold_s: float) -> float | None:
    """First time ``t`` from which ``mask`` holds without a break for ``hold_s``, or None.

    Held means: ``mask`` is true at every tick from ``t`` on, up to a tick at or after
    ``t + hold_s``, so the hold window must end inside the episode (a hold longer than what is
    left of it never counts). The start ``t`` is returned, the moment the encirclement is
    reached, as the paper counts it; ``t + hold_s`` is when it is known to have held. At 20 Hz
    a 1 s hold is 21 ticks in a row (both ends included). ``hold_s = 0`` gives
    :func:`first_time`. A 1e-9 s slack absorbs the float error of tick times.
    """
    times = np.asarray(times, dtype=float)
    mask = np.asarray(mask, dtype=bool)
    if not mask.any():
        return None
    # runs of consecutive true ticks: [start, end] inclusive
    edges = np.diff(np.concatenate([[False], mask, [False]]).astype(np.int8))
    starts = np.flatnonzero(edges == 1)
    ends = np.flatnonzero(edges == -1) - 1
    long_enough = times[ends] - times[starts] >= hold_s - 1e-9
    return float(times[starts[long_enough][0]]) if long_enough.any() else None


def entrapment_error(
    captor_pos: np.ndarray, target_pos: np.ndarray, eligible: np.ndarray, radius: float
) -> np.ndarray:
    """Paper eq. 11 per tick (T,): mean |distance to target - radius| over eligible captors."""
    dist = np.linalg.norm(captor_pos[..., :2] - target_pos[:, None, :2], axis=-1)
    err = np.where(eligible, np.abs(dist - radius), 0.0)
    count = eligible.sum(axis=-1)
    return np.where(count > 0, err.sum(axis=-1) / np.maximum(count, 1), np.nan)


def min_pairwise_distance(captor_pos: np.ndarray, present: np.ndarray) -> float:
    """Smallest centre distance between two present captors over the episode (inf if < 2).

    One tick at a time, and within a tick only the pairs a k-d tree finds at the smallest
    distance (re-measured as ``np.linalg.norm`` does): memory and cost grow with the captors,
    not with their pairs."""
    best = np.inf
    for pos, here in zip(captor_pos, present, strict=True):
        p = pos[here]
        if p.shape[0] < 2:
            continue
        tree = cKDTree(p)
        nearest = float(tree.query(p, k=2)[0][:, 1].min())
        if not nearest <= best * (1 + 1e-9):
            continue
        pairs = tree.query_pairs(nearest * (1 + 1e-9) + 1e-300, output_type="ndarray")
        if pairs.size:
            best = min(best, float(np.linalg.norm(p[pairs[:, 0]] - p[pairs[:, 1]], axis=-1).min()))
    return float(best)


def min_target_distance(
    captor_pos: np.ndarray, target_pos: np.ndarray, present: np.ndarray
) -> float:
    """Smallest horizontal captor-to-target distance over the episode (inf if none present).

    The safety counterpart of the ring: a value below the safe distance means some captor cut
    inside the encirclement radius. ``target_pos`` is (T, 3) for one target or (T, m, 3) for
    several (the nearest counts).
    """
    targets = target_pos if target_pos.ndim == 3 else target_pos[:, None]
    rel = captor_pos[:, :, None, :2] - targets[:, None, :, :2]
    dist = np.linalg.norm(rel, axis=-1).min(axis=-1, initial=np.inf)
    dist = np.where(present, dist, np.inf)
    return float(dist.min()) if dist.size else float("inf")


def success_within(success_times: np.ndarray, horizon_s: float) -> np.ndarray:
    """Per trial: succeeded no later than ``horizon_s`` (NaN success time = never).

    A 1e-9 s slack absorbs the float error of tick times such as ``120 * 0.05``.
    """
    times = np.asarray(success_times, dtype=float)
    return np.isfinite(times) & (times <= horizon_s + 1e-9)


def wilson_interval(
    successes: np.ndarray | int, trials: np.ndarray | int, confidence: float = 0.95
) -> tuple[np.ndarray, np.ndarray]:
    """Wilson score interval ``(low, high)`` for a binomial proportion, as fractions in [0, 1].

    Preferred over the normal approximation because it stays inside [0, 1] and is not
    degenerate at 0 or n successes (0/20 gives [0, 0.161], not [0, 0]). ``trials`` of 0 give NaN.
    """
    from scipy.special import ndtri

    k = np.asarray(successes, dtype=float)
    n = np.asarray(trials, dtype=float)
    z = float(ndtri(0.5 + confidence / 2.0))
    with np.errstate(invalid="ignore", divide="ignore"):
        p = k / n
        denom = 1.0 + z * z / n
        centre = (p + z * z / (2.0 * n)) / denom
        half = z * np.sqrt(p * (1.0 - p) / n + z * z / (4.0 * n * n)) / denom
    # exactly 0 at k = 0 and 1 at k = n (the formula's float error gives 0.99999999999999989)
    low = np.where(n > 0, np.where(k <= 0, 0.0, np.clip(centre - half, 0.0, 1.0)), np.nan)
    high = np.where(n > 0, np.where(k >= n, 1.0, np.clip(centre + half, 0.0, 1.0)), np.nan)
    return low, high


def outcome_text(summary: dict[str, Any]) -> str:
    """Both success criteria of a run's summary in words, the ring's (the paper's) first:
    "ring: entrapped at 4.20 s, pattern: not entrapped"; with several targets, each one's
    ring success after it.

    The times are held success (``success_time_s``, ``pattern_success_time_s``); when the
    criterion was first reached earlier (``first_success_time_s``,
    ``pattern_first_success_time_s``) that is said too: "entrapped at 5.10 s (first at
    4.20 s)", or "reached at 4.20 s, not held" when it never held long enough. Summaries
    written before held success (no ``first_*`` keys) read as before."""

    def one(held: float | None, first: float | None) -> str:
        if held is None:
            return "not entrapped" if first is None else f"reached at {first:.2f} s, not held"
        if first is None or first >= held:
            return f"entrapped at {held:.2f} s"
        return f"entrapped at {held:.2f} s (first at {first:.2f} s)"

    ring = one(summary.get("success_time_s"), summary.get("first_success_time_s"))
    pattern = one(
        summary.get("pattern_success_time_s"), summary.get("pattern_first_success_time_s")
    )
    text = f"ring: {ring}, pattern: {pattern}"
    per_target = summary.get("per_target") or []
    if len(per_target) > 1:  # the swarm's time is when every target is entrapped at once
        each = ", ".join(
            f"T{t['target']} " + ("never" if t["success_time_s"] is None else
                                  f"{t['success_time_s']:.2f} s")
            for t in per_target
        )  # fmt: skip
        text += f" (every target; each: {each})"
    return text
