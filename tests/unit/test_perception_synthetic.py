"""The geometric detector: exact boxes, occlusion, clipping, limits and noise."""

import dataclasses

import numpy as np
import pytest
from pydantic import ValidationError

from reference.detector import DetectorReference
from vgswarm.perception.camera import CameraModel, CameraRig
from vgswarm.perception.synthetic import (
    CLASS_CAPTOR,
    CLASS_OBSTACLE,
    CLASS_TARGET,
    DetectionTable,
    DetectorConfig,
    DetectorNoise,
    SyntheticDetector,
    scene_from_world,
)
from vgswarm.sim.world import WorldView

ALT = 2.0


def make_world(
    bodies: list[tuple[float, float, float, int]],
    obstacles: list[tuple[float, float, float, float]] = (),
    observer_yaw: float = np.pi / 2,
) -> WorldView:
    """Observer captor at (0, 0, ALT) facing world +y (so body y = world y, body x = world x),
    then ``bodies`` as (x, y, z, kind); captors must come before targets."""
    pos = np.array([(0.0, 0.0, ALT)] + [b[:3] for b in bodies], dtype=float)
    kind = np.array([0] + [b[3] for b in bodies])
    n = pos.shape[0]
    size = np.where(kind == 1, 0.9, 0.35)
    return WorldView(
        time_s=0.0, position=pos, velocity=np.zeros_like(pos),
        yaw=np.r_[observer_yaw, np.zeros(n - 1)], kind=kind,
        radius=np.where(kind == 1, 0.5, 0.2), size=size, visible=np.ones(n, bool),
        obstacles=np.array(obstacles, dtype=float).reshape(-1, 4),
        n_captors=int((kind == 0).sum()),
    )  # fmt: skip


def exact(kind: str = "equidistant") -> SyntheticDetector:
    return SyntheticDetector(
        CameraRig(CameraModel(kind)), DetectorConfig(noise=DetectorNoise.none())
    )


def rows(det: DetectionTable, drone: int = 0) -> dict[tuple[int, int], np.ndarray]:
    """{(gt, camera): box} of one observer's non-obstacle detections."""
    sel = (det.drone == drone) & (det.cls != CLASS_OBSTACLE)
    return {(int(g), int(c)): b for g, c, b in zip(det.gt[sel], det.camera[sel], det.box[sel],
                                                   strict=True)}  # fmt: skip


def test_exact_ellipsoid_box_matches_geometry() -> None:
    world = make_world([(0.0, 6.0, ALT, 1)])
    det = exact().detect(scene_from_world(world, [0]))
    (box,) = rows(det).values()
    f = CameraModel().fx
    a, b, d = 0.45, 0.15, 6.0
    width = 2 * f * np.arcsin(a / d)  # f-theta lens: pixels are angles
    height = 2 * f * np.arctan(b / np.sqrt(d * d - a * a))  # tangents to the vertical section
    np.testing.assert_allclose(box, [320, 240, width, height], rtol=1e-9)


def test_exact_pillar_box_matches_geometry() -> None:
    r, h, d = 0.4, 6.0, 8.0
    world = make_world([], [(0.0, d, r, h)])
    det = exact().detect(scene_from_world(world, [0]))
    sel = (det.cls == CLASS_OBSTACLE) & (det.camera == 0)
    (box,) = det.box[sel]
    f = CameraModel().fx
    assert box[2] == pytest.approx(2 * f * np.arcsin(r / d), rel=1e-9)
    # Foot: nearest point of the base; top: nearest point of the top rim.
    bottom = 240 + f * np.arctan(ALT / (d - r))
    top = 240 - f * np.arctan((h - ALT) / (d - r))
    assert box[1] + box[3] / 2 == pytest.approx(bottom, rel=1e-9)
    assert box[1] - box[3] / 2 == pytest.approx(top, rel=1e-9)


def test_box_clipped_at_image_border() -> None:
    # A target 61 deg to the right straddles the front camera's right edge (60 deg).
    a = np.deg2rad(61.0)
    world = make_world([(5 * np.sin(a), 5 * np.cos(a), ALT, 1)])
    det = exact().detect(scene_from_world(world, [0]))
    front = rows(det)[(1, 0)]
    assert front[0] + front[2] / 2 == pytest.approx(640.0)
    assert front[0] - front[2] / 2 > 500
    assert (1, 1) in rows(det)  # and it is whole in the right camera


def test_nothing_seen_behind_or_of_self_or_invisible() -> None:
    world = make_world([(0.0, -5.0, ALT, 0)])
    det = exact().detect(scene_from_world(world))
    r0 = rows(det, 0)
    assert set(r0) == {(1, 2)}  # only the back camera of observer 0 sees it
    assert all(g != 0 for g, _ in r0) and all(g != 1 for g, _ in rows(det, 1))
    hidden = dataclasses.replace(world, visible=np.array([True, False]))
    assert rows(exact().detect(scene_from_world(hidden)), 0) == {}


def test_min_box_size() -> None:
    # Captor height 0.12 m: about 36.7 px / distance with the default lens.
    near = make_world([(0.0, 15.0, ALT, 0)])
    far = make_world([(0.0, 40.0, ALT, 0)])
    assert rows(exact().detect(scene_from_world(near, [0])))
    assert not rows(exact().detect(scene_from_world(far, [0])))
    det = SyntheticDetector(config=DetectorConfig(noise=DetectorNoise(
        min_box_px=3.0, miss_floor=0, miss_half_px=0, false_positive_rate=0)))  # fmt: skip
    assert not rows(det.detect(scene_from_world(near, [0]), np.random.default_rng(0)))


def test_occlusion_by_nearer_body_and_pillar() -> None:
    # Captor 1 right behind the target: dropped. Captor 2 beside it: kept. Captor 3 behind
    # a pillar: dropped. Captor 4 about a quarter behind the target's box: kept.
    world = make_world(
        [(0.0, 9.0, ALT, 0), (3.0, 9.0, ALT, 0), (-6.0, 6.0, ALT, 0), (1.12, 9.0, ALT, 0),
         (0.0, 4.0, ALT, 1)],
        [(-3.0, 3.0, 0.4, 6.0)],
    )  # fmt: skip
    det = exact().detect(scene_from_world(world, [0]))
    seen = {g for g, c in rows(det) if c == 0} | {g for g, c in rows(det) if c == 3}
    assert 5 in seen  # the target, nearest, is never dropped
    assert 1 not in seen
    assert 2 in seen
    assert 3 not in seen
    assert 4 in seen
    assert ((det.cls == CLASS_OBSTACLE) & (det.gt == 0)).any()
    # Without occluders every captor is seen.
    alone = make_world([(0.0, 9.0, ALT, 0), (-6.0, 6.0, ALT, 0)])
    assert {g for g, _ in rows(exact().detect(scene_from_world(alone, [0])))} == {1, 2}


def test_none_preset_gives_exact_boxes_and_noise_is_deterministic() -> None:
    world = make_world([(1.0, 5.0, ALT, 0), (-2.0, 7.0, 2.5, 0), (0.0, 9.0, ALT, 1)],
                       [(4.0, 4.0, 0.4, 6.0)])  # fmt: skip
    scene = scene_from_world(world)
    det = exact()
    geo = DetectorReference(det.rig, det.config).exact_boxes(scene)
    table = det.detect(scene)
    edges = np.concatenate([table.box[:, :2] - table.box[:, 2:] / 2,
                            table.box[:, :2] + table.box[:, 2:] / 2], axis=1)  # fmt: skip
    m = geo["cls"].shape[1]
    nb = scene.rel_pos.shape[1]
    col = np.where(table.cls == CLASS_OBSTACLE, nb + table.gt, table.gt)
    assert m == nb + 1
    np.testing.assert_allclose(edges, geo["clipped"][table.drone, table.camera, col])
    noisy = SyntheticDetector()
    a = noisy.detect(scene, np.random.default_rng(7))
    b = noisy.detect(scene, np.random.default_rng(7))
    np.testing.assert_array_equal(a.box, b.box)
    with pytest.raises(ValueError, match="Generator"):
        noisy.detect(scene)


def test_jitter_grows_with_box_size_and_misses_with_smallness() -> None:
    det = SyntheticDetector(config=DetectorConfig(noise=DetectorNoise(false_positive_rate=0)))
    rng = np.random.default_rng(0)
    sd = {}
    for d in (2.0, 12.0):
        scene = scene_from_world(make_world([(0.0, d, ALT, 1)]), [0])
        w = [det.detect(scene, rng).box[:, 2] for _ in range(300)]
        w = np.concatenate([x[:1] for x in w if x.size])
        sd[d] = (w.std(), w.mean())
    assert sd[2.0][0] > 3 * sd[12.0][0]  # in pixels, jitter grows with the box
    assert sd[2.0][0] / sd[2.0][1] < sd[12.0][0] / sd[12.0][1]  # the floor matters when small
    hit = {}
    for d in (8.0, 18.0):
        scene = scene_from_world(make_world([(0.0, d, ALT, 0)]), [0])
        hit[d] = np.mean([det.detect(scene, rng).n for _ in range(300)])
    assert hit[8.0] > 0.9 and hit[18.0] < 0.7


def test_false_positives_are_rare_and_well_formed() -> None:
    noise = DetectorNoise(false_positive_rate=0.05)
    det = SyntheticDetector(config=DetectorConfig(noise=noise))
    scene = scene_from_world(make_world([]), [0])
    tables = [det.detect(scene, np.random.default_rng(s)) for s in range(200)]
    n_fp = sum(t.n for t in tables)
    assert 20 < n_fp < 65  # 200 frames x 4 cameras x 0.05
    fp = np.concatenate([t.box for t in tables])
    assert np.all(fp[:, :2] - fp[:, 2:] / 2 >= 0) and np.all(fp[:, 0] + fp[:, 2] / 2 <= 640)
    assert all(np.all(t.gt == -1) for t in tables)


def test_noise_settings_are_validated_and_records_have_fields() -> None:
    with pytest.raises(ValidationError):
        DetectorNoise(edge_sigma_px=-1.0)
    with pytest.raises(ValueError, match="preset"):
        DetectorNoise.preset("loud")
    assert DetectorNoise.preset("exact").is_exact and not DetectorNoise().is_exact
    world = make_world([(0.0, 5.0, ALT, 0)])
    rec = exact().detect(scene_from_world(world, [0])).to_records()
    assert rec.dtype.names == ("drone", "camera", "cls", "cx", "cy", "w", "h", "gt")
    assert rec["cls"][0] == CLASS_CAPTOR and CLASS_TARGET == 1


def _dense_occlusion_free(box, present, depth, fraction):
    """Reference: every pair of present boxes of a camera, coverage summed densely."""
    free = np.ones(present.shape, dtype=bool)
    for i, c in zip(*np.nonzero(present.any(axis=2)), strict=True):
        idx = np.nonzero(present[i, c])[0]
        b, d = box[i, c, idx], depth[i, idx]
        iw = np.minimum(b[:, None, 2], b[None, :, 2]) - np.maximum(b[:, None, 0], b[None, :, 0])
        ih = np.minimum(b[:, None, 3], b[None, :, 3]) - np.maximum(b[:, None, 1], b[None, :, 1])
        inter = np.maximum(iw, 0.0) * np.maximum(ih, 0.0)
        covered = np.where(d[None, :] < d[:, None], inter, 0.0).sum(axis=1)
        area = (b[:, 2] - b[:, 0]) * (b[:, 3] - b[:, 1])
        free[i, c, idx] = covered < fraction * np.maximum(area, 1e-300)
    return free


def occlusion_cases(grid: bool):
    """Random camera groups of boxes ``(box, present, depth)``; ``grid`` puts the boxes on a
    coarse grid, so that coverage hits the threshold exactly (ties in depth too)."""
    rng = np.random.default_rng(3)
    for _ in range(40):
        n, m = int(rng.integers(1, 5)), int(rng.integers(1, 30))
        u0, v0 = rng.uniform(0, 640, (n, 4, m)), rng.uniform(0, 480, (n, 4, m))
        w, h = rng.uniform(1, 200, (n, 4, m)), rng.uniform(1, 200, (n, 4, m))
        depth = rng.uniform(1, 10, (n, m))
        if grid:
            u0, v0 = np.round(u0 / 40) * 40, np.round(v0 / 40) * 40
            w, h = rng.choice([20.0, 40.0, 80.0], (2, n, 4, m))
            depth = rng.integers(1, 4, (n, m)).astype(float)
        box = np.stack([u0, v0, np.minimum(u0 + w, 640), np.minimum(v0 + h, 480)], -1)
        yield box, rng.random((n, 4, m)) < 0.8, depth


@pytest.mark.parametrize("grid", [False, True])
def test_occlusion_sweep_matches_all_pairs(grid: bool) -> None:
    from test_compiled_detector import listed_occlusion_free

    for box, present, depth in occlusion_cases(grid):
        got = listed_occlusion_free(box, present, depth, 0.5)
        assert np.array_equal(got, _dense_occlusion_free(box, present, depth, 0.5))
