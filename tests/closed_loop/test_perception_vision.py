"""The vision sensor end to end, and the ranging evaluation."""

import dataclasses

import numpy as np
import pytest

from test_perception_synthetic import ALT, make_world
from vgswarm.geometry import world_to_body
from vgswarm.interface import Perception
from vgswarm.perception.vision import (
    VisionConfig,
    VisionSensor,
    evaluate_ranging,
    plot_ranging_errors,
)

DT = 0.05


def hand_made_world():
    # Observer 0 at the origin facing north; captor 1 to the north-east at 5 m; captor 2
    # behind; the target north-west, half a metre higher; a pillar to the east.
    return make_world(
        [(3.0, 4.0, ALT, 0), (0.5, -7.0, ALT, 0), (-2.0, 6.0, ALT + 0.5, 1)],
        [(6.0, -1.0, 0.4, 6.0)],
    )


def sense(sensor: VisionSensor, world, frames: int = 2) -> Perception:
    n = world.n_captors
    sensor.reset(n, np.random.default_rng(0))
    for _ in range(frames):
        p = sensor.sense(world, np.zeros((n, 3)), np.zeros(n), DT)
    return p


def test_sensor_returns_truth_with_exact_noise() -> None:
    world = hand_made_world()
    cfg = VisionConfig().with_noise("none")
    p = sense(VisionSensor(cfg), world)
    assert isinstance(p, Perception) and p.n_drones == 3
    assert p.targets.shape == (3, cfg.max_targets, 3)
    assert p.neighbours.shape == (3, cfg.max_neighbours, 3)
    assert p.obstacles.shape == (3, cfg.max_obstacles, 3)
    assert p.obstacle_radius.shape == p.obstacle_mask.shape == (3, cfg.max_obstacles)
    for i in range(3):
        rel = world_to_body(world.position - world.position[i], world.yaw[i])
        others = [j for j in (0, 1, 2) if j != i]
        got = p.neighbours[i][p.neighbour_mask[i]]
        assert got.shape[0] == 2
        for j in others:
            err = np.min(np.linalg.norm(got - rel[j], axis=1)) / np.linalg.norm(rel[j])
            assert err < 0.03, (i, j, err)
        (target,) = p.targets[i][p.target_mask[i]]
        assert np.linalg.norm(target - rel[3]) / np.linalg.norm(rel[3]) < 0.03
        (pillar,) = p.obstacles[i][p.obstacle_mask[i]]
        axis = world_to_body(np.r_[world.obstacles[0, :2] - world.position[i, :2], 0.0],
                             world.yaw[i])  # fmt: skip
        np.testing.assert_allclose(pillar, axis, atol=0.05 * np.linalg.norm(axis))
        assert p.obstacle_radius[i][p.obstacle_mask[i]][0] == pytest.approx(0.4, abs=0.05)
    np.testing.assert_array_equal(p.own_velocity, np.zeros((3, 3)))


def test_first_frame_reports_nothing_yet_and_noise_works() -> None:
    world = hand_made_world()
    p1 = sense(VisionSensor(VisionConfig().with_noise("none")), world, frames=1)
    assert not p1.target_mask.any()  # objects are confirmed on their second sighting
    p = sense(VisionSensor(), world, frames=10)
    assert p.target_mask.sum() == 3 and p.neighbour_mask.sum() == 6


def test_rows_depend_only_on_own_odometry() -> None:
    world = hand_made_world()
    a, b = VisionSensor(), VisionSensor()
    a.reset(3, np.random.default_rng(5))
    b.reset(3, np.random.default_rng(5))
    v = np.zeros((3, 3))
    w = np.zeros(3)
    v_b, w_b = v.copy(), w.copy()
    v_b[1] = [0.5, 1.0, 0.0]
    w_b[2] = 0.7
    for _ in range(6):
        pa = a.sense(world, v, w, DT)
        pb = b.sense(world, v_b, w_b, DT)
    for field in ("targets", "neighbours", "obstacles", "obstacle_radius"):
        np.testing.assert_array_equal(getattr(pa, field)[0], getattr(pb, field)[0])


def test_sensor_errors_are_clear() -> None:
    sensor = VisionSensor()
    world = hand_made_world()
    with pytest.raises(RuntimeError, match="reset"):
        sensor.sense(world, np.zeros((3, 3)), np.zeros(3), DT)
    sensor.reset(2, np.random.default_rng(0))
    with pytest.raises(ValueError, match="reset for 2 captors"):
        sensor.sense(world, np.zeros((3, 3)), np.zeros(3), DT)


def test_paper_position_option_runs() -> None:
    cfg = VisionConfig(camera_model="sine", position="paper").with_noise("none")
    world = hand_made_world()
    p = sense(VisionSensor(cfg), world)
    rel = world_to_body(world.position - world.position[0], world.yaw[0])
    got = p.neighbours[0][p.neighbour_mask[0]]
    assert np.min(np.linalg.norm(got - rel[1], axis=1)) < 0.15


def test_evaluate_ranging_meets_target_and_plots(tmp_path) -> None:
    ev = evaluate_ranging(
        distances=np.array([1.5, 4.0, 7.0, 9.5, 13.0]), bearings_deg=np.arange(0, 360, 45),
        frames=14, warmup=8,
    )  # fmt: skip
    s = ev.summary
    assert s["mean_rel_error_within_10m_pct"] <= 5.0
    assert s["p95_rel_error_within_10m_pct"] <= 15.0
    assert s["detection_rate_within_10m"] > 0.95
    assert {r["class"] for r in ev.table} == {"captor", "target", "all"}
    out = plot_ranging_errors(ev, tmp_path / "plot.png")
    assert out.stat().st_size > 5000
    csv = ev.to_csv(tmp_path / "table.csv")
    assert csv.read_text().startswith("class,lo_m,hi_m,n,detection_rate")
    assert "table" in ev.to_dict()


def test_world_with_failed_captor_hidden() -> None:
    world = hand_made_world()
    world = dataclasses.replace(world, visible=np.array([True, False, True, True]))
    p = sense(VisionSensor(VisionConfig().with_noise("none")), world)
    assert p.neighbour_mask[0].sum() == 1 and p.neighbour_mask[2].sum() == 1
