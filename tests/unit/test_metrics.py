import numpy as np
import pytest

from vgswarm import metrics


def _ring(angles_deg, radius=3.0, speed=0.0):
    a = np.deg2rad(np.asarray(angles_deg, float))
    pos = np.stack([radius * np.cos(a), radius * np.sin(a), np.full_like(a, 2.0)], -1)[None]
    vel = np.zeros_like(pos)
    vel[..., 0] = speed
    return pos, vel


def _qualify(angles, **kw):
    pos, vel = _ring(angles, **kw)
    return metrics.ring_qualified(
        pos, vel, np.zeros((1, 3)), np.zeros((1, 3)), np.ones(pos.shape[:2], bool), 3.0, 0.5, 0.3
    )


@pytest.mark.parametrize(
    ("angles", "sector", "gap"),
    [
        ([10, 130, 250], True, True),
        ([119, 121, 359], True, False),  # fixed sectors hit, but a 238 deg gap
        ([1, 239], False, False),
        ([0, 90, 180, 270], True, True),
        ([10, 20, 30], False, False),
    ],
)
def test_sector_and_gap_criteria(angles, sector, gap):
    q, b = _qualify(angles)
    assert metrics.sector_success(q, b)[0] == sector
    assert metrics.max_gap_success(q, b)[0] == gap


def test_moving_or_off_ring_captors_do_not_count():
    q, b = _qualify([10, 130, 250], speed=1.0)
    assert not metrics.sector_success(q, b)[0]
    q, b = _qualify([10, 130, 250], radius=5.0)
    assert not metrics.sector_success(q, b)[0]


def test_entrapment_error_and_first_time():
    pos, _ = _ring([0, 120, 240], radius=4.0)
    err = metrics.entrapment_error(pos, np.zeros((1, 3)), np.ones((1, 3), bool), 3.0)
    assert err[0] == pytest.approx(1.0)
    assert metrics.first_time(np.array([0.0, 0.5, 1.0]), np.array([False, True, True])) == 0.5
    assert metrics.first_time(np.array([0.0, 0.5]), np.array([False, False])) is None


def _dense_min_pairwise_distance(captor_pos, present):
    """Every pair of every tick at once: the definition."""
    delta = captor_pos[:, :, None, :] - captor_pos[:, None, :, :]
    dist = np.linalg.norm(delta, axis=-1)
    n = captor_pos.shape[1]
    both = present[:, :, None] & present[:, None, :] & ~np.eye(n, dtype=bool)[None]
    dist = np.where(both, dist, np.inf)
    return float(dist.min()) if dist.size else float("inf")


def test_min_pairwise_distance_equals_the_dense_definition():
    rng = np.random.default_rng(0)
    for trial in range(200):
        t, n = rng.integers(1, 6), rng.integers(0, 30)
        pos = rng.normal(size=(t, n, 3)) * rng.uniform(0.1, 50)
        if trial % 5 == 0 and n > 1:
            pos[:, 1] = pos[:, 0]  # two captors in one place
        if trial % 7 == 0:
            pos = np.round(pos, 1)  # ties
        present = rng.random((t, n)) < 0.8
        expected = _dense_min_pairwise_distance(pos, present)
        assert metrics.min_pairwise_distance(pos, present) == expected
