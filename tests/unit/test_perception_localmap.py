"""The local map: input checks, confirmation and removal, own-motion propagation, association."""

import logging

import numpy as np
import pytest

from reference.localmap import box_iou
from test_perception_synthetic import ALT, make_world
from vgswarm.geometry import body_to_world, world_to_body
from vgswarm.perception.camera import CameraRig
from vgswarm.perception.localmap import LocalMap, LocalMapConfig
from vgswarm.perception.ranging import Ranger, RangingModel
from vgswarm.perception.synthetic import (
    DetectionTable,
    DetectorConfig,
    DetectorNoise,
    SyntheticDetector,
    scene_from_world,
)

DT = 0.05


def new_map(**cfg: object) -> tuple[LocalMap, SyntheticDetector]:
    rig = CameraRig()
    lmap = LocalMap(rig, Ranger(rig, RangingModel.default()), LocalMapConfig(**cfg))
    lmap.reset(1)
    return lmap, SyntheticDetector(rig, DetectorConfig(noise=DetectorNoise.none()))


def step(lmap: LocalMap, det: DetectionTable, v=(0.0, 0.0, 0.0), w: float = 0.0) -> None:
    lmap.step(det, np.array([v], dtype=float), np.array([w]), DT, np.array([ALT]))


def ids_by_gt(lmap: LocalMap) -> dict[int, int]:
    act = lmap.active[0]
    return dict(zip(lmap.gt[0][act].tolist(), lmap.track_id[0][act].tolist(), strict=True))


def test_box_iou() -> None:
    a = np.array([10.0, 10.0, 4.0, 4.0])
    assert box_iou(a, a) == pytest.approx(1.0)
    assert box_iou(a, np.array([12.0, 10.0, 4.0, 4.0])) == pytest.approx(8 / 24)
    assert box_iou(a, np.array([30.0, 10.0, 4.0, 4.0])) == 0.0
    assert box_iou(a, np.array([np.nan, 10.0, 4.0, 4.0])) == 0.0


def test_bad_boxes_are_rejected_and_counted(caplog: pytest.LogCaptureFixture) -> None:
    lmap, _ = new_map()
    boxes = [
        [320, 240, 20, 8],  # good
        [np.nan, 240, 20, 8],
        [320, 240, 0.0, 8],
        [320, 240, 20, -3],
        [700, 240, 20, 8],  # outside the image
        [320, 240, 20, 8],  # camera 7 does not exist
        [639.5, 240, 3.0, 8],  # 1 px over the border: clipped, kept
    ]
    det = DetectionTable.from_arrays(
        np.zeros(7), [0, 0, 0, 0, 0, 7, 1], np.zeros(7), np.array(boxes, float)
    )
    with caplog.at_level(logging.WARNING):
        step(lmap, det)
        step(lmap, det)
    r = lmap.rejections
    assert (r.not_finite, r.non_positive_size, r.outside_image, r.bad_index) == (2, 4, 2, 2)
    assert r.total == 10
    assert sum("rejected" in rec.message for rec in caplog.records) == 4  # once per reason
    assert lmap.active[0].sum() == 2 and lmap.confirmed[0].sum() == 2
    assert np.all(lmap.box[0][lmap.active[0]][:, 0] + lmap.box[0][lmap.active[0]][:, 2] / 2
                  <= 640)  # fmt: skip


def test_confirmation_misses_and_removal() -> None:
    lmap, det = new_map(lost_frames=5)
    seen = det.detect(scene_from_world(make_world([(0.0, 6.0, ALT, 1)]), [0]))
    step(lmap, seen)
    assert lmap.active[0].sum() == 1 and not lmap.confirmed[0].any()
    step(lmap, DetectionTable.empty())  # a tentative object missed once is forgotten
    assert not lmap.active[0].any()
    step(lmap, seen)
    step(lmap, seen)
    assert lmap.confirmed[0].sum() == 1
    for k in range(5):
        step(lmap, DetectionTable.empty())
        assert lmap.confirmed[0].sum() == 1 and lmap.lost[0].max() == k + 1
    step(lmap, DetectionTable.empty())
    assert not lmap.active[0].any()
    rec = lmap.records(0)
    assert rec.size == 0 and "N" in rec.dtype.names


def test_own_motion_propagation_while_coasting() -> None:
    lmap, det = new_map(lost_frames=100)
    world = make_world([(2.0, 8.0, ALT, 1)], [(-3.0, 5.0, 0.4, 6.0)])
    for _ in range(3):
        step(lmap, det.detect(scene_from_world(world, [0])))
    # Fly blind: forward 1.5 m/s, right 0.5 m/s, turning left 0.4 rad/s, for 2 s.
    pos, yaw = np.array([0.0, 0.0, ALT]), np.pi / 2
    v_body = np.array([0.5, 1.5, 0.0])
    for _ in range(40):
        step(lmap, DetectionTable.empty(), v_body, 0.4)
        pos = pos + body_to_world(v_body, yaw) * DT  # move, then turn: as the map assumes
        yaw += 0.4 * DT
    truth_target = world_to_body(world.position[1] - pos, yaw)
    truth_pillar = world_to_body(np.r_[world.obstacles[0, :2], ALT] - pos, yaw)
    truth_pillar[2] = 0.0
    sel = lmap.active[0]
    est = lmap.pos[0][sel]
    cls = lmap.cls[0][sel]
    np.testing.assert_allclose(est[cls == 1][0], truth_target, atol=0.15)
    np.testing.assert_allclose(est[cls == 2][0], truth_pillar, atol=0.15)


@pytest.mark.parametrize("noisy", [False, True])
def test_identities_kept_through_a_crossing_and_misses(noisy: bool) -> None:
    # Two captors cross in front of the observer, the far one hidden for a while.
    lmap, det = new_map()
    if noisy:
        det = SyntheticDetector(det.rig, DetectorConfig())
    rng = np.random.default_rng(1)
    history: dict[int, set[int]] = {1: set(), 2: set()}
    hidden = 0
    for f in range(70):
        x = -1.2 + 2.4 * f / 69
        world = make_world([(x, 5.0, ALT, 0), (-x, 9.0, ALT, 0)])
        table = det.detect(scene_from_world(world, [0]), rng)
        hidden += int(not (table.gt == 2).any())
        if 50 <= f < 55:  # and a few frames without any detection at all
            table = DetectionTable.empty()
        step(lmap, table)
        for gt, tid in ids_by_gt(lmap).items():
            history.setdefault(gt, set()).add(tid)  # gt -1: a false positive
    assert hidden >= 4  # the far captor really was occluded for a while
    assert len(history[1]) == 1 and len(history[2]) == 1
    assert history[1] != history[2]


def test_identity_kept_across_cameras_and_no_duplicates() -> None:
    # The observer turns on the spot: a static captor sweeps through front, overlap, right.
    lmap, det = new_map()
    ids = set()
    n_tracks = []
    for f in range(50):
        yaw = np.pi / 2 + 1.0 * f * DT  # turning left: the captor moves right in the images
        world = make_world([(0.0, 7.0, ALT, 0)], observer_yaw=yaw)
        step(lmap, det.detect(scene_from_world(world, [0])), w=1.0 if f else 0.0)
        ids |= set(lmap.track_id[0][lmap.active[0]].tolist())
        n_tracks.append(lmap.active[0].sum())
        truth = world_to_body(world.position[1] - world.position[0], yaw)
        np.testing.assert_allclose(lmap.pos[0][lmap.active[0]][0], truth, rtol=0.03, atol=0.05)
    assert len(ids) == 1
    assert max(n_tracks) == 1  # seen by two cameras at 45 deg, stored once


def test_near_target_through_the_camera_overlap_is_stored_once() -> None:
    # A target 3 m away spans 17 deg: crossing the overlap, one camera's box is often cut to an
    # end of the target, which ranges too far; the two views must still be merged.
    lmap, det = new_map()
    n_tracks, errors = [], []
    for f in range(50):
        yaw = np.pi / 2 + 1.0 * f * DT
        world = make_world([(0.0, 3.0, ALT, 1)], observer_yaw=yaw)
        step(lmap, det.detect(scene_from_world(world, [0])), w=1.0 if f else 0.0)
        n_tracks.append(int(lmap.active[0].sum()))
        truth = world_to_body(world.position[1] - world.position[0], yaw)
        errors.append(np.linalg.norm(lmap.pos[0][lmap.active[0]][0] - truth))
    assert max(n_tracks) == 1
    assert max(errors) < 0.15


def test_map_capacity_is_respected() -> None:
    lmap, det = new_map(max_tracks=3)
    bodies = [(x, 6.0, ALT, 0) for x in (-3.0, -1.5, 0.0, 1.5, 3.0)]
    for _ in range(3):
        step(lmap, det.detect(scene_from_world(make_world(bodies), [0])))
    assert lmap.active[0].sum() == 3
