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


def _ticks(seconds: float, hz: float = 20.0) -> np.ndarray:
    return np.arange(round(seconds * hz) + 1) / hz


def _holds(t: np.ndarray, start: float, stop: float) -> np.ndarray:
    """True on the ticks from ``start`` to ``stop`` inclusive (with float slack)."""
    return (t >= start - 1e-9) & (t <= stop + 1e-9)


def test_held_success_that_holds_exactly_the_hold():
    t = _ticks(10.0)
    mask = _holds(t, 2.0, 3.0)  # 21 ticks: 2.00, 2.05, ..., 3.00, then false at 3.05
    assert metrics.first_held_time(t, mask, 1.0) == pytest.approx(2.0)
    assert metrics.first_time(t, mask) == pytest.approx(2.0)


def test_held_success_that_drops_before_the_hold_ends_does_not_count():
    t = _ticks(10.0)
    mask = _holds(t, 2.0, 2.9)  # false from 2.95 s: 0.95 s after it began
    assert metrics.first_time(t, mask) == pytest.approx(2.0)
    assert metrics.first_held_time(t, mask, 1.0) is None
    # a later stretch that does hold is the success time, not the first one
    mask |= _holds(t, 4.5, 6.0)
    assert metrics.first_held_time(t, mask, 1.0) == pytest.approx(4.5)
    assert metrics.first_held_time(t, mask, 0.9) == pytest.approx(2.0)


def test_a_hold_longer_than_what_is_left_of_the_episode_never_counts():
    t = _ticks(5.0)
    mask = _holds(t, 4.5, 5.0)  # holds to the last tick, 0.5 s
    assert metrics.first_held_time(t, mask, 0.5) == pytest.approx(4.5)
    assert metrics.first_held_time(t, mask, 1.0) is None
    assert metrics.first_held_time(t, np.ones_like(t, bool), 6.0) is None  # longer than it all
    assert metrics.first_held_time(t, np.ones_like(t, bool), 5.0) == 0.0


@pytest.mark.parametrize("seed", range(5))
def test_hold_zero_is_the_first_success(seed):
    rng = np.random.default_rng(seed)
    t = _ticks(8.0)
    mask = rng.random(len(t)) < 0.3
    assert metrics.first_held_time(t, mask, 0.0) == metrics.first_time(t, mask)
    assert metrics.first_held_time(t, np.zeros_like(mask), 0.0) is None
    # a held time is never before the first, and a longer hold never comes earlier
    times = [metrics.first_held_time(t, mask, h) for h in (0.0, 0.05, 0.1, 0.2, 0.4)]
    never = [x is None for x in times]
    assert never == sorted(never)  # once a hold is never met, no longer one is
    finite = [x for x in times if x is not None]
    assert finite == sorted(finite)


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
