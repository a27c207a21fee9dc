"""Pillar walls through the whole vision chain: every pillar near a drone flying past and along a
row must be in its Perception, in the right place and with a positive radius, and the
``parallel_lanes`` scenario must run without captor-pillar collisions on vision."""

import numpy as np
import pytest

from vgswarm.geometry import body_to_world, world_to_body
from vgswarm.perception.camera import CameraRig
from vgswarm.perception.ranging import Ranger, RangingModel
from vgswarm.perception.synthetic import (
    CLASS_OBSTACLE,
    DetectorConfig,
    SyntheticDetector,
    scene_from_world,
)
from vgswarm.perception.vision import VisionSensor
from vgswarm.registry import make_controller, make_sensor
from vgswarm.results import summarize
from vgswarm.sim.engine import run_episode
from vgswarm.sim.scenarios import apply_overrides, builtin_scenario
from vgswarm.sim.world import WorldView

DT = 0.05
ALT = 2.0
RADIUS = 0.3


def lane_walls(half_width: float = 5.0, spacing: float = 1.5, length: float = 30.0) -> np.ndarray:
    """Two rows of pillars at x = +-``half_width``, as in ``parallel_lanes``: 82 pillars, far
    more than a local map holds."""
    y = np.arange(-length, length + 1e-9, spacing)
    rows = [np.c_[np.full(y.shape, x), y, np.full(y.shape, RADIUS), np.full(y.shape, 10.0)]
            for x in (-half_width, half_width)]  # fmt: skip
    return np.vstack(rows)


def world_at(pos: np.ndarray, yaw: float, pillars: np.ndarray) -> WorldView:
    """One observer captor at ``pos`` heading ``yaw``, a target 8 m ahead on the lane axis."""
    position = np.array([pos, [0.0, pos[1] + 8.0, ALT]])
    return WorldView(
        time_s=0.0, position=position, velocity=np.zeros_like(position), yaw=np.array([yaw, 0.0]),
        kind=np.array([0, 1]), radius=np.array([0.2, 0.5]), size=np.array([0.35, 0.9]),
        visible=np.ones(2, bool), obstacles=pillars, n_captors=1,
    )  # fmt: skip


def weave(frames: int = 240) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Fly north along the lane at 1.5 m/s, weaving towards the right wall (down to 0.55 m from
    the pillar surfaces) and back, nose along the velocity. Returns the poses at each frame and
    the odometry since the previous one (body-frame velocity, yaw rate), move-then-turn as the
    local map assumes."""
    pos = np.array([2.0, -9.0, ALT])
    yaw = np.pi / 2
    poses, yaws, vels, rates = [], [], [], []
    for k in range(frames):
        t = k * DT
        # Lateral offset 2.0 + 2.15 sin: x from -0.15 to 4.15 (the wall surface is at 4.7).
        vx = 2.15 * (2 * np.pi / 6.0) * np.cos(2 * np.pi * t / 6.0)
        v_world = np.array([vx, 1.5, 0.0])
        heading = np.arctan2(v_world[1], v_world[0])
        w = (heading - yaw) / DT if k else 0.0
        v_body = world_to_body(v_world, yaw)
        if k:
            pos = pos + body_to_world(v_body, yaw) * DT
            yaw = yaw + w * DT
        poses.append(pos.copy())
        yaws.append(yaw)
        vels.append(v_body if k else np.zeros(3))
        rates.append(w)
    return np.array(poses), np.array(yaws), np.array(vels), np.array(rates)


def test_a_pillar_cut_by_the_border_stays_cut_under_noise() -> None:
    # 1.3 m away its foot is below the image: the box edge on the border must not move with
    # the noise, or the foot seems in view and the pillar is ranged metres too far.
    bearings = np.deg2rad(np.arange(0.0, 360.0, 10.0))
    pillars = [(1.3 * np.sin(b), 1.3 * np.cos(b), RADIUS, 10.0) for b in bearings]
    rig = CameraRig()
    det = SyntheticDetector(rig, DetectorConfig())
    ranger = Ranger(rig, RangingModel.default())
    rng = np.random.default_rng(0)
    for p in pillars:
        world = world_at(np.array([0.0, 0.0, ALT]), np.pi / 2, np.array([p]))
        for _ in range(20):
            table = det.detect(scene_from_world(world), rng)
            table = table.select(np.nonzero((table.cls == CLASS_OBSTACLE) & (table.gt >= 0))[0])
            assert np.all(table.box[:, 1] + table.box[:, 3] / 2 == rig.model.height)
            assert not ranger.measure(table, np.array([ALT])).grounded.any()


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_every_near_pillar_of_a_wall_is_in_the_perception(seed: int) -> None:
    pillars = lane_walls()
    poses, yaws, vels, rates = weave()
    sensor = VisionSensor()
    sensor.reset(1, np.random.default_rng(seed))
    checked, problems = 0, []
    for k in range(poses.shape[0]):
        world = world_at(poses[k], yaws[k], pillars)
        p = sensor.sense(world, vels[k][None], rates[k : k + 1], DT)
        if not np.all(p.obstacle_radius[p.obstacle_mask] > 0):
            problems.append((k, "radius <= 0"))
        if k < 10:  # 0.5 s to confirm and settle
            continue
        rel = world_to_body(np.c_[pillars[:, :2] - poses[k, :2], np.zeros(len(pillars))],
                            yaws[k])  # fmt: skip
        near = np.nonzero(np.hypot(rel[:, 0], rel[:, 1]) <= 3.0)[0]
        est = p.obstacles[0][p.obstacle_mask[0]]
        rad = p.obstacle_radius[0][p.obstacle_mask[0]]
        for j in near:
            checked += 1
            err = np.linalg.norm(est[:, :2] - rel[j, :2], axis=1)
            if err.size == 0 or err.min() > 0.5:
                problems.append((k, int(j), float(err.min()) if err.size else None))
            elif rad[np.argmin(err)] <= 0:
                problems.append((k, int(j), "radius"))
    assert checked > 250
    assert not problems, f"{len(problems)} of {checked} near-pillar checks failed: {problems[:10]}"


def test_parallel_lanes_on_vision_has_no_pillar_collisions() -> None:
    spec = apply_overrides(builtin_scenario("parallel_lanes"), {"duration_s": 20.0})
    ep = run_episode(spec, 1, make_controller("vgrn"), make_sensor("vision", spec))
    summary = summarize(ep)
    assert summary["collisions_by_kind"]["captor-obstacle"] == 0, ep.collisions
