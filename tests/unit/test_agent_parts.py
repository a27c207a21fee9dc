"""The reference controller's parts: perception helpers, the C_P reuse rule, the safety filter."""

import numpy as np
import pytest

import reference.controller as cache_mod
from reference.controller import LevelReuse, compact, safety_filter, sanitised, within
from vgswarm.grn.field import FieldParams
from vgswarm.grn.pattern import PatternParams, entrapping_pattern
from vgswarm.interface import Perception


def _perception(targets, tmask, nb, nmask, obs, orad, omask):
    n = len(tmask)
    return Perception(
        0.0,
        np.asarray(targets, float),
        np.asarray(tmask),
        np.asarray(nb, float),
        np.asarray(nmask),
        np.asarray(obs, float),
        np.asarray(orad, float),
        np.asarray(omask),
        np.zeros((n, 3)),
    )


def test_compact_keeps_order_and_drops_unused_columns():
    keep = np.array([[False, True, False, True], [False, False, False, True]])
    pos = np.arange(24, dtype=float).reshape(2, 4, 3)
    rad = np.arange(8, dtype=float).reshape(2, 4)
    p, r, k = compact(keep, pos, rad)
    assert p.shape == (2, 2, 3) and k.tolist() == [[True, True], [True, False]]
    assert r[0].tolist() == [1.0, 3.0] and r[1, 0] == 7.0


def test_compact_matches_a_row_by_row_gather_for_any_mask():
    rng = np.random.default_rng(4)
    for prefix in (True, False):
        counts = rng.integers(0, 6, 5)
        keep = np.arange(6)[None, :] < counts[:, None]
        if not prefix:
            keep = rng.random((5, 6)) < 0.4
        pos, rad = rng.normal(size=(5, 6, 3)), rng.random((5, 6))
        p, r, k = compact(keep, pos, rad)
        width = keep.sum(axis=1).max()
        for row in range(5):
            order = np.concatenate([np.flatnonzero(keep[row]), np.flatnonzero(~keep[row])])
            assert np.array_equal(p[row], pos[row, order[:width]])
            assert np.array_equal(r[row], rad[row, order[:width]])
            assert np.array_equal(k[row], keep[row, order[:width]])


def test_within():
    pts = np.array([[0.0, 0.0], [5.0, 0.0]])
    centres = np.array([[[0.3, 0.0, 0.0], [9.0, 9.0, 0.0]]])
    assert within(pts, centres, np.array([[0.5, 0.5]])).tolist() == [[True, False]]
    assert not within(pts, centres, np.array([[-1.0, 0.5]])).any()
    # batched over drones and many centres: the same as the all-pairs definition
    rng = np.random.default_rng(1)
    pts = rng.normal(scale=3.0, size=(200, 2))
    centres = rng.normal(scale=3.0, size=(3, 7, 3))
    reach = rng.uniform(-0.5, 1.5, size=(3, 7))
    d2 = ((pts[None, :, None, :] - centres[:, None, :, :2]) ** 2).sum(-1)
    brute = ((d2 < reach[:, None, :] ** 2) & (reach[:, None, :] > 0)).any(-1)
    assert np.array_equal(within(pts, centres, reach), brute)
    assert within(pts, centres[:, :0], reach[:, :0]).shape == (3, 200)


def test_sanitised_masks_bad_estimates_and_drops_padding():
    p = _perception(
        targets=[[[1.0, 2.0, 0.0], [np.nan, 0.0, 0.0]]],
        tmask=[[True, True]],
        nb=[[[1.0, 1.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]]],
        nmask=[[True, False, False]],
        obs=[[[3.0, 0.0, 0.0], [4.0, 0.0, 0.0]]],
        orad=[[0.0, np.inf]],
        omask=[[True, True]],
    )
    s = sanitised(p, max_dz=1.0)
    assert s.targets.shape[1] == 1 and s.target_mask.tolist() == [[True]]
    assert s.neighbours.shape[1] == 1
    assert s.obstacle_mask.tolist() == [[True]] and s.obstacle_radius[0, 0] == pytest.approx(0.05)
    empty = sanitised(
        _perception(
            np.zeros((1, 0, 3)),
            np.zeros((1, 0), bool),
            np.zeros((1, 0, 3)),
            np.zeros((1, 0), bool),
            np.zeros((1, 0, 3)),
            np.zeros((1, 0)),
            np.zeros((1, 0), bool),
        ),
        max_dz=1.0,
    )
    assert empty.targets.shape == (1, 1, 3) and not empty.target_mask.any()


def test_pattern_cache_reuses_until_the_scene_moves(monkeypatch):
    calls = []
    real = cache_mod.entrapping_pattern

    def counted(*args, **kwargs):
        calls.append(len(args[0]))
        return real(*args, **kwargs)

    monkeypatch.setattr(cache_mod, "entrapping_pattern", counted)
    fp, pp = FieldParams(), PatternParams()
    cache = LevelReuse(reuse_m=0.02)
    targets = np.array([[[0.0, 8.0, 0.0]], [[3.0, 4.0, 0.0]]])
    tmask = np.ones((2, 1), bool)
    obs = np.array([[[4.0, 9.0, 0.0]], [[7.0, 5.0, 0.0]]])  # same pillar relative to the target
    orad, omask = np.full((2, 1), 0.4), np.ones((2, 1), bool)
    level, _ = cache.level(targets, tmask, obs, orad, omask, fp, pp)
    direct = entrapping_pattern(targets, tmask, obs, orad, omask, fp, pp).level
    assert np.allclose(level, direct) and calls == [2]
    # The drones flew 1 m: the target-relative scene is the same, nothing is recomputed.
    level2, _ = cache.level(targets - [0, 1, 0], tmask, obs - [0, 1, 0], orad, omask, fp, pp)
    assert calls == [2] and np.array_equal(level, level2)
    # Drone 1's pillar moved 0.5 m relative to its target: only that row is recomputed.
    obs2 = obs.copy()
    obs2[1, 0, 0] += 0.5
    cache.level(targets, tmask, obs2, orad, omask, fp, pp)
    assert calls == [2, 1]


def test_safety_filter_removes_approach_speed_only():
    p = _perception(
        targets=np.zeros((2, 1, 3)),
        tmask=np.zeros((2, 1), bool),
        nb=[[[0.0, 0.8, 0.0]], [[0.0, 0.8, 0.0]]],
        nmask=[[True], [False]],
        obs=np.zeros((2, 0, 3)),
        orad=np.zeros((2, 0)),
        omask=np.zeros((2, 0), bool),
    )
    v = np.array([[1.0, 2.0], [1.0, 2.0]])
    out = safety_filter(v, p, neighbour_radius_m=1.1, obstacle_margin_m=0.6, gain=2.0)
    assert out[0, 1] < 0.0 and out[0, 0] == pytest.approx(1.0)  # no speed towards it, pushed off
    assert np.allclose(out[1], v[1])  # masked neighbour: untouched
    away = safety_filter(np.array([[0.0, -1.0], [0.0, -1.0]]), p, 1.1, 0.6, 0.0)
    assert np.allclose(away, [[0.0, -1.0], [0.0, -1.0]])


def test_safety_filter_ignores_garbage_in_masked_slots_of_other_rows():
    # Row 0 has an intruder in column 0; row 1 holds garbage (NaN) there, masked. Row 1's
    # command must not depend on row 0, nor on what its masked slot holds.
    def filtered(garbage):
        p = _perception(
            targets=np.zeros((2, 1, 3)),
            tmask=np.zeros((2, 1), bool),
            nb=[[[0.0, 0.8, 0.0]], [[garbage, garbage, 0.0]]],
            nmask=[[True], [False]],
            obs=[[[0.9, 0.0, 0.0]], [[garbage, 1.0, 0.0]]],
            orad=[[0.3], [0.3]],
            omask=[[True], [False]],
        )
        return safety_filter(np.array([[1.0, 2.0], [1.0, 2.0]]), p, 1.1, 0.6, 2.0)

    clean, dirty = filtered(0.0), filtered(np.nan)
    assert np.isfinite(dirty).all()
    assert np.array_equal(dirty, clean) and np.array_equal(dirty[1], [1.0, 2.0])
