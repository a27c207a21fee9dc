"""Closed-form V-GRN fields (eq. 5-9) against their definitions and the grid reference."""

import numpy as np
import pytest
import scipy.special

from vgswarm.grn.field import (
    FieldParams,
    concentration,
    evaluate_field,
    fuse,
    k0_fast,
    prepare_sources,
    sig,
    solve_grid_steady_state,
    source_sum,
    sum_prepared,
)

RNG = np.random.default_rng(7)


def test_field_params_reject_bad_values():
    with pytest.raises(ValueError, match="target_length_m"):
        FieldParams(target_length_m=0.0)
    with pytest.raises(ValueError, match="obstacle_length_m"):
        FieldParams(obstacle_length_m=-1.0)
    with pytest.raises(ValueError, match="neighbour_radius_m"):
        FieldParams(neighbour_radius_m=0.0)
    with pytest.raises(ValueError, match="k"):
        FieldParams(k=0.0)
    with pytest.raises(ValueError, match="theta"):
        FieldParams(theta=float("nan"))


def test_concentration_is_one_inside_and_decays_outward():
    radius, length = 0.45, 20.0
    r = np.linspace(0.0, 200.0, 20001)
    c = concentration(r, length, radius)
    assert np.all(c[r <= radius] == 1.0)
    outside = c[r > radius]
    assert np.all(np.diff(outside) < 0)
    assert np.all((outside > 0) & (outside < 1))
    far = concentration(np.array([1e6, np.inf]), length, radius)
    assert np.all(far == 0.0)


def test_concentration_broadcasts_over_radii():
    radius = np.array([0.2, 0.5, 1.0])
    c = concentration(np.array([[0.1], [0.5], [2.0]]), 1.5, radius)
    assert c.shape == (3, 3)
    assert c[0].tolist() == [1.0, 1.0, 1.0]
    assert c[1, 0] < 1.0 and c[1, 1] == 1.0


def test_k0_table_matches_scipy():
    x = np.exp(RNG.uniform(np.log(1e-8), np.log(300.0), 200_000))
    assert np.max(np.abs(k0_fast(x) - scipy.special.k0(x))) < 1e-6


def test_source_sum_matches_sum_of_concentrations():
    points = RNG.normal(scale=5.0, size=(200, 2))
    sources = RNG.normal(scale=5.0, size=(7, 2))
    radius = RNG.uniform(0.1, 1.0, size=7)
    got = source_sum(points, sources, None, 1.5, radius)
    r = np.linalg.norm(points[:, None] - sources[None], axis=-1)
    want = concentration(r, 1.5, radius).sum(axis=-1)
    assert got.shape == (200,)
    assert np.max(np.abs(got - want)) < 1e-5


def test_masked_sources_contribute_nothing():
    points = RNG.normal(scale=3.0, size=(50, 2))
    sources = RNG.normal(scale=3.0, size=(5, 2))
    mask = np.array([True, False, True, False, False])
    garbage = sources.copy()
    garbage[1] = np.nan
    garbage[3] = np.inf
    with np.errstate(all="raise"):
        got = source_sum(points, garbage, mask, 1.5, 0.3)
    want = source_sum(points, sources[mask], None, 1.5, 0.3)
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-12)
    assert np.all(source_sum(points, garbage, np.zeros(5, bool), 1.5, 0.3) == 0.0)
    empty = source_sum(points, np.zeros((0, 2)), np.zeros(0, bool), 1.5, 0.3)
    assert empty.shape == (50,) and np.all(empty == 0.0)


def test_source_sum_batch_axis_matches_per_drone_calls():
    B, P, K = 4, 30, 6
    points = RNG.normal(scale=4.0, size=(B, P, 2))
    sources = RNG.normal(scale=4.0, size=(B, K, 3))  # the z column is ignored
    mask = RNG.random((B, K)) > 0.3
    radius = RNG.uniform(0.2, 0.8, size=(B, K))
    got = source_sum(points, sources, mask, 1.5, radius)
    assert got.shape == (B, P)
    for b in range(B):
        want = source_sum(points[b], sources[b, mask[b], :2], None, 1.5, radius[b, mask[b]])
        np.testing.assert_allclose(got[b], want, rtol=0, atol=1e-12)
    # shared points against per-drone sources, and per-drone points against shared sources
    shared = source_sum(points[0], sources, mask, 1.5, radius)
    np.testing.assert_allclose(
        shared[2], source_sum(points[0], sources[2], mask[2], 1.5, radius[2])
    )
    one_map = source_sum(points, sources[0], mask[0], 1.5, radius[0])
    np.testing.assert_allclose(
        one_map[3], source_sum(points[3], sources[0], mask[0], 1.5, radius[0])
    )


def test_source_sum_large_batches_match_small_blocks():
    # big inputs are processed in blocks; they must agree with the direct evaluation
    points = RNG.normal(scale=6.0, size=(3, 5000, 2))
    sources = RNG.normal(scale=6.0, size=(3, 20, 2))
    got = source_sum(points, sources, None, 1.5, 0.3)
    for b in range(3):
        for p0 in (0, 2500, 4990):
            sl = slice(p0, p0 + 10)
            want = source_sum(points[b, sl], sources[b], None, 1.5, 0.3)
            np.testing.assert_allclose(got[b, sl], want, rtol=0, atol=1e-12)


def test_prepare_sources_rejects_non_positive_radius():
    with pytest.raises(ValueError, match="radii"):
        prepare_sources(np.zeros((2, 2)), None, 1.0, np.array([0.3, 0.0]))


def test_scalar_radius_preparation_equals_per_source_radii():
    # the scalar fast path must give exactly what one radius per source gives
    sources = RNG.normal(scale=4.0, size=(3, 6, 2))
    mask = RNG.random((3, 6)) < 0.7
    mask[2] = False  # a drone that sees nothing
    points = RNG.normal(scale=4.0, size=(3, 50, 2))
    fast = prepare_sources(sources, mask, 0.6, 0.2)
    slow = prepare_sources(sources, mask, 0.6, np.full((3, 6), 0.2))
    for a, b in ((fast.xy, slow.xy), (fast.rad2, slow.rad2), (fast.weight, slow.weight)):
        assert np.array_equal(a, b)
    assert fast.exact == slow.exact
    assert np.array_equal(sum_prepared(points, fast), sum_prepared(points, slow))
    assert prepare_sources(sources, mask, 1.0, 1e-8).exact  # tiny sources take scipy's K0
    with pytest.raises(ValueError, match="radii"):
        prepare_sources(sources, mask, 1.0, 0.0)
    # a bad radius on sources nobody sees is no error (they contribute nothing)
    assert not prepare_sources(sources, np.zeros((3, 6), bool), 1.0, 0.0).weight.any()


def test_sig_is_eq9_and_does_not_overflow():
    assert sig(0.5, 0.5, 4.0) == pytest.approx(0.5)
    assert sig(1.0, 0.5, 4.0) == pytest.approx(1.0 / (1.0 + np.exp(-2.0)))
    with np.errstate(all="raise"):
        extreme = sig(np.array([-1e6, 1e6]), 0.5, 4.0)
    assert extreme.tolist() == [0.0, 1.0]


def test_fuse_and_evaluate_field():
    p = FieldParams()
    points = RNG.normal(scale=4.0, size=(2, 40, 2))
    targets = np.array([[[0.0, 0.0]], [[1.0, 1.0]]])
    obstacles = RNG.normal(scale=4.0, size=(2, 3, 2))
    neighbours = RNG.normal(scale=4.0, size=(2, 2, 2))
    fs = evaluate_field(
        points, targets, None, obstacles, 0.4, None, neighbours, None, p, include_neighbours=True
    )
    T = source_sum(points, targets, None, p.target_length_m, p.target_radius_m)
    O = source_sum(points, obstacles, None, p.obstacle_length_m, 0.4)  # noqa: E741
    N = source_sum(points, neighbours, None, p.neighbour_length_m, p.neighbour_radius_m)
    np.testing.assert_allclose(fs.T, T)
    np.testing.assert_allclose(fs.O, O)
    np.testing.assert_allclose(fs.N, N)
    want = sig(1 - T**2, p.theta, p.k) + sig(O**2, p.theta, p.k) + sig(N**2, p.theta, p.k)
    np.testing.assert_allclose(fs.M, want)
    np.testing.assert_allclose(fuse(T, O, N, p), want)
    no_n = evaluate_field(
        points, targets, None, obstacles, 0.4, None, neighbours, None, p, include_neighbours=False
    )
    assert np.all(no_n.N == 0.0)
    np.testing.assert_allclose(no_n.M, fuse(T, O, np.zeros_like(T), p))
    bare = evaluate_field(points, targets, None, None, None, None, None, None, p)
    assert bare.M.shape == (2, 40) and np.all(bare.O == 0.0)
    with pytest.raises(ValueError, match="obstacle_radius"):
        evaluate_field(points, targets, None, obstacles, None, None, None, None, p)


def _outside_sources(pts, discs, margin):
    dist = np.linalg.norm(pts[..., None, :] - discs[:, :2], axis=-1) - discs[:, 2]
    return np.all(dist > margin, axis=-1)


def test_grid_reference_matches_closed_form():
    """Region: |x|, |y| <= 10 m (walls at 60 m), more than one cell outside every source radius.

    Tolerance: 3 % of each field's range there. Measured at 0.2 m cells: T 0.6 %, O 1.6 %,
    M 2.0 %; the error shrinks with the cell size (discretisation of the small obstacles).
    """
    p = FieldParams()
    h = 0.2
    target = np.array([[0.3, -0.2, p.target_radius_m]])
    obstacles = np.array([[3.1, 1.2, 0.5], [-2.5, -3.0, 0.3]])
    grid = solve_grid_steady_state(
        targets=target[:, :2], obstacles=obstacles, params=p, extent=60.0, resolution_m=h
    )
    assert grid.converged
    pts = grid.points()
    closed = evaluate_field(
        pts, target[:, :2], None, obstacles[:, :2], obstacles[:, 2], None, None, None, p
    )
    region = (
        (np.abs(pts[..., 0]) <= 10.0)
        & (np.abs(pts[..., 1]) <= 10.0)
        & _outside_sources(pts, np.vstack([target, obstacles]), h)
    )
    for name in ("T", "O", "M"):
        ref, fast = getattr(grid, name)[region], getattr(closed, name)[region]
        span = fast.max() - fast.min()
        assert np.max(np.abs(ref - fast)) < 0.03 * span, name
    assert np.all(grid.N == 0.0)


def test_grid_steady_state_is_independent_of_the_time_step():
    p = FieldParams()
    kw = dict(obstacles=[(0.0, 0.0, 0.4)], neighbours=[(2.0, 0.0)], params=p, extent=8.0)
    a = solve_grid_steady_state(**kw, resolution_m=0.2, dt=0.5, tol=1e-10)
    b = solve_grid_steady_state(**kw, resolution_m=0.2, dt=8.0, tol=1e-10)
    assert a.converged and b.converged and a.steps > b.steps
    for name in ("O", "N", "M"):
        np.testing.assert_allclose(getattr(a, name), getattr(b, name), atol=1e-8)
    # a lone source, rasterised and normalised to 1 on its rim, follows K0 outside it
    r = np.hypot(*np.moveaxis(a.points(), -1, 0))
    ring = (r > 0.6) & (r < 3.0)
    want = concentration(r[ring], p.obstacle_length_m, 0.4)
    assert np.max(np.abs(a.O[ring] - want)) < 0.03


def test_grid_solver_validates_its_input():
    with pytest.raises(ValueError, match="radius"):
        solve_grid_steady_state(obstacles=[(0.0, 0.0)])
    with pytest.raises(ValueError, match="3 cells"):
        solve_grid_steady_state(targets=[(0.0, 0.0)], extent=0.1, resolution_m=0.1)
    with pytest.raises(ValueError, match="> 0"):
        solve_grid_steady_state(targets=[(0.0, 0.0)], dt=0.0)
