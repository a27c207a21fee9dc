"""The adaptive entrapping pattern C_P: shapes from the paper and the documented decisions."""

import numpy as np
import pytest
from matplotlib.path import Path

from vgswarm.grn.field import FieldParams
from vgswarm.grn.pattern import (
    Pattern,
    PatternParams,
    contour_polylines,
    entrapping_pattern,
    pattern_field,
)

FP = FieldParams()
PP = PatternParams()
SAFE = PP.safe_distance_m
ORIGIN = np.zeros((1, 2))


def lane_pillars(half_width=5.0, spacing=1.5):
    ys = np.arange(-20.0, 20.0 + 1e-9, spacing)
    left = np.stack([np.full_like(ys, -half_width), ys], axis=1)
    return np.vstack([left, left * [-1.0, 1.0]])


def cone_pillars():
    ys = np.arange(-12.0, 12.0 + 1e-9, 1.5)
    xs = 8.0 + (3.0 - 8.0) * (ys + 12.0) / 24.0
    right = np.stack([xs, ys], axis=1)
    return np.vstack([right * [-1.0, 1.0], right])


def min_distance(points, others):
    return float(np.min(np.linalg.norm(points[:, None] - others[None], axis=-1)))


def assert_first_crossing(p: Pattern, targets, obstacles, radius, rims=False):
    """M equals the level on the contour and stays below it on the rays before the contour.
    With ``rims`` (a pattern under the stretch limit), rays whose contour point is on the safe
    circle hold M at or above the level there instead, as the stretch limit defines them (the
    level set crosses them inside the safe circle); the others are first crossings."""
    m_on = pattern_field(p.contour, targets, p.enclosed, obstacles, radius, None, FP)
    on_rim = (p.radii <= SAFE + 1e-6) if rims else np.zeros(p.radii.shape, bool)
    assert np.max(np.abs(m_on[~on_rim] - p.level)) < 1e-4
    assert np.all(m_on[on_rim] >= p.level - 1e-9)
    dirs = np.stack([np.cos(p.ray_angles), np.sin(p.ray_angles)], axis=-1)
    r = np.linspace(0.0, 1.0 - 1e-4, 400)[None, :] * p.radii[:, None]
    pts = p.centre + r[..., None] * dirs[:, None, :]
    m_in = pattern_field(pts.reshape(-1, 2), targets, p.enclosed, obstacles, radius, None, FP)
    assert np.all(m_in.reshape(r.shape)[~on_rim] < p.level)
    assert on_rim.sum() <= p.radii.size // 8  # a few rays facing the pillar, not the contour


def test_open_field_gives_a_circle_at_the_safe_distance():
    p = entrapping_pattern(ORIGIN, None, None, None, None, FP, PP)
    assert p.has_target and p.feasible and p.balanced
    assert p.level == pytest.approx(p.min_level)
    assert np.all(np.abs(p.radii - SAFE) < 0.05 * SAFE)
    assert p.radii.shape == (PP.n_rays,) and p.contour.shape == (PP.n_rays, 2)
    assert p.enclosed.tolist() == [True]
    assert_first_crossing(p, ORIGIN, None, None)


# the pattern as the paper defines it, however far it stretches (max_stretch_m off)
UNLIMITED = PatternParams(max_stretch_m=np.inf)


def test_parallel_lanes_give_an_ellipse_along_the_lane():
    pillars = lane_pillars()
    p = entrapping_pattern(ORIGIN, None, pillars, 0.3, None, FP, UNLIMITED)
    assert p.feasible and p.balanced
    along = np.ptp(p.contour[:, 1])
    across = np.ptp(p.contour[:, 0])
    assert along / across >= 1.3
    assert min_distance(p.contour, pillars) - 0.3 > 1.0
    assert min_distance(p.contour, ORIGIN) >= SAFE * 0.999
    assert_first_crossing(p, ORIGIN, pillars, 0.3)


def test_stretch_limit_keeps_the_lane_ellipse_within_a_metre_of_the_safe_distance():
    """By default the lane pattern may reach at most max_stretch_m beyond the safe distance:
    a shorter ellipse, at a lower level, clipped to the safe circle beside the walls (where M
    there already exceeds the level), at the first crossing of the level everywhere else."""
    pillars = lane_pillars()
    free = entrapping_pattern(ORIGIN, None, pillars, 0.3, None, FP, UNLIMITED)
    p = entrapping_pattern(ORIGIN, None, pillars, 0.3, None, FP, PP)
    assert np.ptp(free.contour[:, 1]) / 2 > SAFE + PP.max_stretch_m + 1.0  # it would stretch
    assert p.feasible and p.level < free.level
    assert np.all(p.radii >= SAFE * 0.999)
    assert np.all(p.radii <= SAFE + PP.max_stretch_m)
    assert p.radii.max() > SAFE + PP.max_stretch_m - 0.1  # as long as the limit lets it be
    along, across = np.ptp(p.contour[:, 1]), np.ptp(p.contour[:, 0])
    assert along / across >= (SAFE + PP.max_stretch_m - 0.1) / SAFE  # 1.3 with a 1 m limit
    m_on = pattern_field(p.contour, ORIGIN, p.enclosed, pillars, 0.3, None, FP)
    crossing = p.radii > SAFE + 1e-6
    assert crossing.sum() >= PP.n_rays // 2
    assert np.max(np.abs(m_on[crossing] - p.level)) < 1e-4
    assert np.all(m_on[~crossing] >= p.level - 1e-9)  # clipped: M already above the level


def test_conical_lane_gives_a_droplet_wider_on_the_wide_side():
    pillars = cone_pillars()
    p = entrapping_pattern(ORIGIN, None, pillars, 0.3, None, FP, PP)
    assert p.feasible
    c = p.contour
    wide, narrow = np.abs(c[c[:, 1] < 0, 0]).mean(), np.abs(c[c[:, 1] > 0, 0]).mean()
    assert wide > 1.05 * narrow
    assert min_distance(c, pillars) - 0.3 > 1.0


def test_obstacle_near_the_target_bends_the_contour_but_keeps_the_safe_distance():
    obstacle = np.array([[4.5, 0.5]])
    p = entrapping_pattern(ORIGIN, None, obstacle, 0.5, None, FP, PP)
    assert p.feasible
    assert min_distance(p.contour, ORIGIN) >= SAFE * 0.999
    assert min_distance(p.contour, obstacle) > 0.5
    toward, away = p.radii[0], p.radii[PP.n_rays // 2]
    assert away > toward
    assert_first_crossing(p, ORIGIN, obstacle, 0.5, rims=True)


def test_two_close_targets_share_one_pattern():
    targets = np.array([[-1.0, 0.0], [1.0, 0.0]])
    p = entrapping_pattern(targets, None, None, None, None, FP, PP)
    assert p.feasible and p.balanced
    assert p.enclosed.tolist() == [True, True]
    np.testing.assert_allclose(p.centre, [0.0, 0.0])
    assert Path(p.contour).contains_points(targets).all()
    assert min_distance(p.contour, targets) >= SAFE * 0.999


def test_far_apart_targets_get_the_group_nearest_to_the_observer():
    """Targets 30 m apart (max_radius 15 m): one pattern around the target nearest the drone."""
    targets = np.array([[5.0, 0.0], [35.0, 0.0]])
    p = entrapping_pattern(targets, None, None, None, None, FP, PP)
    assert p.enclosed.tolist() == [True, False]
    np.testing.assert_allclose(p.centre, targets[0])
    assert p.feasible and np.all(np.abs(p.radii - SAFE) < 0.05 * SAFE)
    q = entrapping_pattern(targets, None, None, None, None, FP, PP, observer=[40.0, 0.0])
    assert q.enclosed.tolist() == [False, True]
    np.testing.assert_allclose(q.centre, targets[1])


def test_an_obstacle_inside_the_safe_disc_bounds_the_level_over_the_disc():
    obstacle = np.array([[2.0, 0.0]])
    p = entrapping_pattern(ORIGIN, None, obstacle, 0.4, None, FP, PP)
    r = np.linspace(0.0, SAFE, 61)
    a = np.linspace(0.0, 2 * np.pi, 120, endpoint=False)
    disc = (r[:, None, None] * np.stack([np.cos(a), np.sin(a)], -1)).reshape(-1, 2)
    assert p.min_level >= pattern_field(disc, ORIGIN, None, obstacle, 0.4, None, FP).max()
    # the far side cannot reach that level: infeasible, fall back to the largest closed level
    assert not p.feasible
    assert p.level < p.min_level
    assert np.all(np.isfinite(p.radii)) and np.all(p.radii <= PP.max_radius_m)


def test_balance_search_raises_the_level_only_when_that_balances():
    """The balance search on its own (no stretch limit, which would undo the raised level)."""
    pair = np.array([[4.3, 1.0], [4.3, -1.0]])
    base = entrapping_pattern(ORIGIN, None, pair, 0.3, None, FP, UNLIMITED)
    assert base.feasible and base.balanced and base.imbalance > 0.08
    strict = PatternParams(balance_tolerance=0.08, max_stretch_m=np.inf)
    p = entrapping_pattern(ORIGIN, None, pair, 0.3, None, FP, strict)
    assert p.balanced and p.imbalance <= 0.08
    assert p.level > p.min_level and p.feasible
    hopeless = PatternParams(balance_tolerance=0.01, balance_steps=3, max_stretch_m=np.inf)
    q = entrapping_pattern(ORIGIN, None, pair, 0.3, None, FP, hopeless)
    assert not q.balanced and q.level == q.min_level
    np.testing.assert_allclose(q.radii, base.radii)


def test_batch_rows_match_single_drone_calls_and_no_target_is_nan():
    rng = np.random.default_rng(3)
    B, K, Ko = 5, 2, 12
    targets = rng.uniform(-2.0, 2.0, size=(B, K, 3))
    tmask = np.array([[True, False], [True, True], [False, False], [False, True], [True, False]])
    obstacles = rng.uniform(-12.0, 12.0, size=(B, Ko, 2))
    far = np.linalg.norm(obstacles[:, :, None] - targets[:, None, :, :2], axis=-1).min(-1) > 4.5
    omask = far & (rng.random((B, Ko)) > 0.2)
    radius = rng.uniform(0.2, 0.6, size=(B, Ko))
    batch = entrapping_pattern(targets, tmask, obstacles, radius, omask, FP, PP)
    assert batch.level.shape == (B,) and batch.contour.shape == (B, PP.n_rays, 2)
    assert batch.has_target.tolist() == [True, True, False, True, True]
    for b in range(B):
        one = entrapping_pattern(targets[b], tmask[b], obstacles[b], radius[b], omask[b], FP, PP)
        for name in ("level", "min_level", "imbalance", "centre", "radii", "contour"):
            np.testing.assert_allclose(getattr(batch, name)[b], getattr(one, name), atol=1e-9)
        for name in ("has_target", "feasible", "balanced", "enclosed"):
            assert np.array_equal(getattr(batch, name)[b], getattr(one, name))
    none = 2
    assert np.isnan(batch.level[none]) and np.isnan(batch.min_level[none])
    assert np.all(np.isnan(batch.radii[none])) and np.all(np.isnan(batch.centre[none]))
    assert not batch.feasible[none] and not batch.balanced[none]
    valid = batch.has_target
    assert np.all(np.isfinite(batch.level[valid])) and np.all(np.isfinite(batch.radii[valid]))


def test_batch_rows_without_a_target_do_not_lend_their_pillars_to_the_disc_search():
    # Row 1 has a pillar inside its safe disc (the disc is sampled); row 0 sees no target and
    # holds other pillars. Row 1's result must be its own.
    targets = np.zeros((2, 1, 2))
    tmask = np.array([[False], [True]])
    obstacles = np.array([[[-5.0, 5.0]], [[2.0, 0.0]]])
    batch = entrapping_pattern(targets, tmask, obstacles, 0.4, None, FP, PP)
    one = entrapping_pattern(targets[1], tmask[1], obstacles[1], 0.4, None, FP, PP)
    for name in ("level", "min_level", "radii"):
        np.testing.assert_allclose(getattr(batch, name)[1], getattr(one, name), atol=1e-12)


def test_leading_axes_broadcast():
    targets = np.array([[[0.0, 0.0]], [[1.0, 0.0]]])  # (2, 1, 2)
    obstacles = np.array([[4.5, 0.5]])  # shared by both drones
    p = entrapping_pattern(targets[:, None], None, obstacles, 0.5, None, FP, PP)
    assert p.level.shape == (2, 1) and p.radii.shape == (2, 1, PP.n_rays)
    q = entrapping_pattern(targets[1], None, obstacles, 0.5, None, FP, PP)
    np.testing.assert_allclose(p.radii[1, 0], q.radii)


def test_drones_seeing_a_rotated_map_agree_on_the_level():
    rng = np.random.default_rng(11)
    obstacles = rng.uniform(-10.0, 10.0, size=(15, 2))
    obstacles = obstacles[np.linalg.norm(obstacles, axis=1) > 5.0]
    base = entrapping_pattern(ORIGIN, None, obstacles, 0.3, None, FP, PP)
    angle = 0.37  # not a multiple of the ray spacing
    rot = np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])
    shift = np.array([3.0, -2.0])
    turned = entrapping_pattern(ORIGIN + shift, None, obstacles @ rot.T + shift, 0.3, None, FP, PP)
    assert turned.level == pytest.approx(base.level, abs=1e-4)
    assert turned.imbalance == pytest.approx(base.imbalance, abs=0.01)
    assert turned.feasible == base.feasible


def test_pattern_params_reject_bad_values():
    with pytest.raises(ValueError, match="safe_distance_m"):
        PatternParams(safe_distance_m=0.0)
    with pytest.raises(ValueError, match="max_radius_m"):
        PatternParams(max_radius_m=2.0)
    with pytest.raises(ValueError, match="n_rays"):
        PatternParams(n_rays=4)
    with pytest.raises(ValueError, match="balance_steps"):
        PatternParams(balance_steps=-1)
    with pytest.raises(ValueError, match="obstacle_radius"):
        entrapping_pattern(ORIGIN, None, np.ones((1, 2)), None, None)


def test_contour_polylines_trace_the_pattern_level():
    x = np.linspace(-8.0, 8.0, 161)
    xx, yy = np.meshgrid(x, x)
    pts = np.stack([xx, yy], axis=-1).reshape(-1, 2)
    obstacle = np.array([[4.5, 0.5]])
    p = entrapping_pattern(ORIGIN, None, obstacle, 0.5, None, FP, PP)
    field = pattern_field(pts, ORIGIN, None, obstacle, 0.5, None, FP).reshape(xx.shape)
    lines = contour_polylines(x, x, field, float(p.level))
    inner = min(lines, key=lambda line: np.linalg.norm(line, axis=1).mean())
    # the grid contour and the ray contour are the same curve, up to the grid resolution
    assert min_distance(p.contour, inner) < 0.05
    assert np.max(np.min(np.linalg.norm(p.contour[:, None] - inner[None], axis=-1), axis=1)) < 0.1


@pytest.mark.parametrize("with_obstacles", [False, True])
def test_pattern_field_is_eq8_without_neighbours(with_obstacles):
    # the pattern field adds N's constant sig(0) (and O's, with no pillars) as scalars; it must
    # still equal eq. 8 with N = 0 bit for bit, or C_P and C_C would drift from the fused M
    from vgswarm.grn.field import evaluate_field

    rng = np.random.default_rng(3)
    fp = FieldParams()
    points = rng.normal(scale=4.0, size=(2, 300, 2))
    targets = rng.normal(scale=2.0, size=(2, 2, 2))
    obstacles = rng.normal(scale=5.0, size=(2, 3, 2)) if with_obstacles else None
    radius = np.full((2, 3), 0.4) if with_obstacles else None
    got = pattern_field(points, targets, None, obstacles, radius, None, fp)
    want = evaluate_field(
        points, targets, None, obstacles, radius, None, None, None, fp, include_neighbours=False
    ).M
    assert np.array_equal(got, want)


def test_pattern_search_reaches_beyond_a_wide_ring():
    # a large swarm's ring (24 m) must not fall outside the 15 m default ray search
    from vgswarm.grn.pattern import PatternParams, pattern_params_for

    assert pattern_params_for(3.0) == PatternParams()
    wide = pattern_params_for(24.0)
    assert wide.safe_distance_m == 24.0 and wide.max_radius_m == 36.0
    pattern = entrapping_pattern(np.zeros((1, 2)), None, None, None, None, FieldParams(), wide)
    assert pattern.feasible.all()
    np.testing.assert_allclose(pattern.radii, 24.0, rtol=1e-3)
