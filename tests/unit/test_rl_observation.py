"""Observation vectors: layout, per-drone independence, truncation to the nearest, round trip."""

from dataclasses import fields

import numpy as np
import pytest

from vgswarm.interface import Perception
from vgswarm.rl.observation import HEADER, ObservationLayout
from vgswarm.sim.scenarios import builtin_scenario


def _perception(n=3, kt=2, kn=5, ko=6, seed=0):
    rng = np.random.default_rng(seed)
    return Perception(
        time_s=1.0,
        targets=rng.uniform(-10, 10, (n, kt, 3)),
        target_mask=rng.random((n, kt)) < 0.7,
        neighbours=rng.uniform(-10, 10, (n, kn, 3)),
        neighbour_mask=rng.random((n, kn)) < 0.7,
        obstacles=np.concatenate([rng.uniform(-10, 10, (n, ko, 2)), np.zeros((n, ko, 1))], -1),
        obstacle_radius=rng.uniform(0.2, 0.6, (n, ko)),
        obstacle_mask=rng.random((n, ko)) < 0.7,
        own_velocity=rng.uniform(-3, 3, (n, 3)),
        own_yaw_rate=rng.uniform(-1, 1, n),
    )


def test_layout_names_every_index_and_bounds_hold():
    layout = ObservationLayout(max_targets=2, max_neighbours=3, max_obstacles=4)
    names = layout.fields()
    assert len(names) == layout.size == len(HEADER) + 4 * (2 + 3 + 4)
    assert names[layout.neighbours.start] == "neighbour[0].x"
    assert names[layout.obstacles.start + 2] == "obstacle[0].radius"
    low, high = layout.bounds()
    obs = layout.encode(_perception(), np.array([True, False, True]), 0.5)
    assert obs.dtype == np.float32 and obs.shape == (3, layout.size)
    assert (obs >= low).all() and (obs <= high).all()
    assert obs[:, 4].tolist() == [1.0, 0.0, 1.0] and (obs[:, 5] == 0.5).all()


def test_row_i_depends_only_on_drone_i():
    layout = ObservationLayout()
    p = _perception()
    base = layout.encode(p, np.ones(3, bool), 0.1)
    other = _perception(seed=1)
    # Every other drone's perception replaced: drone 0's observation must not change.
    mixed = Perception(
        p.time_s,
        *(
            np.concatenate([getattr(p, f.name)[:1], getattr(other, f.name)[1:]])
            for f in fields(Perception)
            if f.name != "time_s"
        ),
    )
    assert np.array_equal(layout.encode(mixed, np.ones(3, bool), 0.1)[0], base[0])


def test_round_trip_keeps_every_object_when_slots_suffice():
    layout = ObservationLayout(max_targets=2, max_neighbours=5, max_obstacles=6)
    p = _perception()
    q = layout.decode(layout.encode(p, np.ones(3, bool), 0.0))
    for i in range(3):
        for values, mask, back, back_mask in [
            (p.targets, p.target_mask, q.targets, q.target_mask),
            (p.neighbours, p.neighbour_mask, q.neighbours, q.neighbour_mask),
        ]:
            assert back_mask[i].sum() == mask[i].sum()
            # kept in the sensor's order
            np.testing.assert_allclose(back[i][back_mask[i]], values[i][mask[i]], atol=1e-5)
        np.testing.assert_allclose(
            q.obstacle_radius[i][q.obstacle_mask[i]],
            p.obstacle_radius[i][p.obstacle_mask[i]],
            atol=1e-6,
        )
    np.testing.assert_allclose(q.own_velocity, p.own_velocity, atol=1e-5)
    np.testing.assert_allclose(q.own_yaw_rate, p.own_yaw_rate, atol=1e-6)


def test_truncation_keeps_the_nearest_in_sensor_order_and_masks_bad_estimates():
    layout = ObservationLayout(max_targets=1, max_neighbours=2, max_obstacles=1)
    p = Perception(
        time_s=0.0,
        targets=np.array([[[np.nan, 1.0, 0.0], [5.0, 0.0, 0.0]]]),
        target_mask=np.array([[True, True]]),
        neighbours=np.array([[[9.0, 0, 0], [1.0, 0, 0], [4.0, 0, 0], [2.0, 0, 0]]]),
        neighbour_mask=np.array([[True, True, False, True]]),
        obstacles=np.array([[[3.0, 0, 0], [2.0, 0, 0]]]),
        obstacle_radius=np.array([[1.5, np.nan]]),
        obstacle_mask=np.array([[True, True]]),
        own_velocity=np.zeros((1, 3)),
    )
    q = layout.decode(layout.encode(p, np.ones(1, bool), 0.0))
    assert q.targets[0, 0, 0] == 5.0 and q.target_mask.tolist() == [[True]]
    assert q.neighbours[0, :, 0].tolist() == [1.0, 2.0] and q.neighbour_mask.all()
    assert q.obstacles[0, 0, 0] == 3.0 and q.obstacle_radius[0, 0] == 1.5


def test_bounds_follow_the_scenario():
    spec = builtin_scenario("realworld_replica")
    layout = ObservationLayout.for_scenario(spec, max_neighbours=3)
    assert layout.position_bound_m == 2 * spec.sensing_range_m == 24.0
    assert layout.speed_bound_mps == 1.5  # 1 m/s captors (a landing fault also descends at 1)
    with pytest.raises(ValueError):
        ObservationLayout(max_targets=-1)
