"""Renderer: output size, lens model, and drone pixels where the camera model projects them."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("moderngl")

from vgswarm.perception.camera import CameraModel, CameraRig
from vgswarm.perception.render import (
    Renderer,
    RenderScene,
    object_boxes,
    split_stitched,
    stitched_rays,
    yaw_rotation,
)


@pytest.fixture(scope="module")
def renderer() -> Renderer:
    try:
        return Renderer()
    except Exception as exc:
        pytest.skip(f"no headless OpenGL context: {exc}")


def _scene(pos: np.ndarray, kind: list[int], yaw: list[float], visible=None) -> RenderScene:
    n = len(kind)
    size = np.where(np.array(kind) == 1, 0.9, 0.35)
    vis = np.ones(n, bool) if visible is None else np.asarray(visible)
    return RenderScene(
        np.asarray(pos, float),
        yaw_rotation(np.array(yaw)),
        np.array(kind),
        size,
        vis,
        np.array([[-6.0, 8.0, 0.6, 5.0]]),
    )


def test_output_size_and_tiles(renderer: Renderer) -> None:
    scene = _scene([[0, 0, 2.0], [3, 1, 2.0]], [0, 1], [0.0, 0.4])
    frames = renderer.render(scene, [0])
    assert frames.shape == (1, 960, 1280, 3) and frames.dtype == np.uint8
    tiles = split_stitched(frames[0])
    assert tiles.shape == (4, 480, 640, 3)
    # Sky above, ground below, in every camera.
    assert (tiles[:, 20, 320, 2].astype(int) > tiles[:, 460, 320, 2]).all()


def test_rays_follow_the_camera_model() -> None:
    rig = CameraRig()
    rays = stitched_rays(rig)
    assert rays.shape == (960, 1280, 3)
    np.testing.assert_allclose(np.linalg.norm(rays, axis=-1), 1.0, atol=1e-9)
    # Pixel centres of the front tile re-project onto themselves through camera.py.
    v, u = 123, 456
    cam = rig.body_to_cam[0] @ rays[v, u]
    np.testing.assert_allclose(rig.model.project(cam), [u + 0.5, v + 0.5], atol=1e-9)
    # The centre of the front camera looks along the nose (body +y).
    np.testing.assert_allclose(rays[240, 320], [0, 1, 0], atol=3e-3)


@pytest.mark.parametrize(
    ("kind", "dist", "bearing_deg", "dz"),
    [(0, 3.0, 10.0, 0.3), (1, 8.0, 100.0, -0.5), (0, 12.0, 200.0, 0.0), (1, 5.0, -75.0, 1.0)],
)
def test_drone_pixels_where_projected(renderer: Renderer, kind: int, dist: float,
                                      bearing_deg: float, dz: float) -> None:  # fmt: skip
    b = np.deg2rad(bearing_deg)
    # Observer faces east (yaw 0): bearing is clockwise from the nose.
    rel = np.array([dist * np.cos(b), -dist * np.sin(b), 2.0 + dz])
    with_it = _scene([[0, 0, 2.0], rel], [0, kind], [0.0, 0.7])
    without = _scene([[0, 0, 2.0], rel], [0, kind], [0.0, 0.7], visible=[True, False])
    a = renderer.render(with_it, [0])[0].astype(int)
    z = renderer.render(without, [0])[0].astype(int)
    diff = np.abs(a - z).sum(-1) > 12
    boxes = renderer.boxes(with_it, 0)
    drone = boxes["cls"] == kind
    assert drone.any()
    for cam, box in zip(boxes["camera"][drone], boxes["box"][drone], strict=True):
        x0, y0 = (cam % 2) * 640, (cam // 2) * 480
        ys, xs = np.nonzero(diff[y0 : y0 + 480, x0 : x0 + 640])
        assert xs.size > 0
        got = np.array([xs.min(), ys.min(), xs.max() + 1, ys.max() + 1], float)
        np.testing.assert_allclose(got, box, atol=1.6)


def _assert_label_is_the_changed_pixels(diff: np.ndarray, boxes: dict, keep: np.ndarray) -> None:
    """In every camera, the one kept label is the bounding box of the pixels that ``diff``
    (stitched frame, bool) marks, and there is no label where no pixel changed."""
    for cam in range(4):
        x0, y0 = (cam % 2) * 640, (cam // 2) * 480
        ys, xs = np.nonzero(diff[y0 : y0 + 480, x0 : x0 + 640])
        label = boxes["box"][keep & (boxes["camera"] == cam)]
        assert len(label) == (1 if xs.size else 0), f"camera {cam}"
        if xs.size:
            got = np.array([xs.min(), ys.min(), xs.max() + 1, ys.max() + 1], float)
            np.testing.assert_allclose(label[0], got, atol=1.6, err_msg=f"camera {cam}")


@pytest.mark.parametrize(
    ("pillar", "clipped_camera"),
    # Near pillars a wide-angle lens bends across a border: clipping the projected silhouette
    # to the image gave these boxes 152 and 12 x 419 px where the pillar covers 18 and 9 x 16.
    [([2.46, -0.44, 0.52, 6.8], 1), ([-2.67, 0.63, 0.33, 3.1], 3), ([-6.0, 8.0, 0.6, 5.0], 3)],
)
def test_pillar_boxes_are_the_pixels_it_covers(renderer: Renderer, pillar: list[float],
                                               clipped_camera: int) -> None:  # fmt: skip
    """A pillar's label is where its pixels are, in every camera, also where it is cut."""

    def scene(obstacles: list[list[float]]) -> RenderScene:
        return RenderScene(np.array([[0, 0, 2.0]]), yaw_rotation(np.array([0.0])), np.array([0]),
                           np.array([0.35]), np.ones(1, bool),
                           np.array(obstacles, float).reshape(-1, 4))  # fmt: skip

    a = renderer.render(scene([pillar]), [0])[0].astype(int)
    z = renderer.render(scene([]), [0])[0].astype(int)
    diff = np.abs(a - z).sum(-1) > 24
    boxes = renderer.boxes(scene([pillar]), 0, min_side_px=0.5)
    _assert_label_is_the_changed_pixels(diff, boxes, np.ones(len(boxes["cls"]), bool))
    assert (boxes["camera"] == clipped_camera).any()


@pytest.mark.parametrize(
    ("position", "yaw", "clipped_camera"),
    # A target half a metre to a metre away, cut by a border: clipping its projected vertices
    # gave boxes of 76 x 156 and 199 x 16 px where it covers 76 x 41 and 48 x 14.
    [([0.27, 0.92, 1.93], 0.7, 0), ([0.6, 0.08, 1.34], 1.8, 1)],
)
def test_drone_boxes_cut_by_a_border_are_its_pixels(
    renderer: Renderer, position: list[float], yaw: float, clipped_camera: int
) -> None:
    with_it = _scene([[0, 0, 2.0], position], [0, 1], [0.0, yaw])
    without = _scene([[0, 0, 2.0], position], [0, 1], [0.0, yaw], visible=[True, False])
    diff = np.abs(renderer.render(with_it, [0])[0].astype(int)
                  - renderer.render(without, [0])[0].astype(int)).sum(-1) > 24  # fmt: skip
    boxes = renderer.boxes(with_it, 0, min_side_px=0.5)
    drone = boxes["cls"] == 1
    _assert_label_is_the_changed_pixels(diff, boxes, drone)
    assert boxes["truncated"][drone & (boxes["camera"] == clipped_camera)].all()


def test_boxes_without_gl_agree_with_pinhole_model() -> None:
    """Ground-truth boxes work for every lens model (no GL needed)."""
    rig = CameraRig(CameraModel("pinhole"))
    scene = _scene([[0, 0, 2.0], [5.0, 0.0, 2.0]], [0, 1], [0.0, 0.0])
    b = object_boxes(rig, scene, 0)
    front = (b["camera"] == 0) & (b["cls"] == 1)
    assert front.sum() == 1
    box = b["box"][front][0]
    # A 0.9 m wide target 5 m ahead: about fx * 0.9 / 5 pixels wide at the centre.
    assert abs((box[2] - box[0]) - rig.model.fx * 0.9 / 4.6) < 4.0
    assert abs(0.5 * (box[0] + box[2]) - 320) < 0.5


def test_boxes_agree_with_the_synthetic_detector() -> None:
    """The rendered drones have the synthetic ellipsoids' extents: same boxes within ~1 px."""
    from vgswarm.perception.synthetic import (
        DetectorConfig,
        DetectorNoise,
        SyntheticDetector,
        scene_from_world,
    )
    from vgswarm.sim.world import WorldView

    rng = np.random.default_rng(4)
    n = 5
    pos = np.column_stack([rng.uniform(-8, 8, n), rng.uniform(-8, 8, n), rng.uniform(1.5, 3, n)])
    kind = np.array([0, 0, 0, 0, 1])
    world = WorldView(
        0.0,
        pos,
        np.zeros((n, 3)),
        rng.uniform(0, 6, n),
        kind,
        np.full(n, 0.3),
        np.where(kind == 1, 0.9, 0.35),
        np.ones(n, bool),
        np.zeros((0, 4)),
        4,
    )
    rig = CameraRig()
    syn = SyntheticDetector(rig, DetectorConfig(noise=DetectorNoise.none()))
    table = syn.detect(scene_from_world(world))
    scene = RenderScene.from_world(world)
    compared = 0
    for o in range(4):
        b = object_boxes(rig, scene, o)
        for c, g, box in zip(b["camera"], b["gt"], b["box"], strict=True):
            m = (table.drone == o) & (table.camera == c) & (table.gt == g)
            if not m.any() or b["truncated"][(b["camera"] == c) & (b["gt"] == g)].any():
                continue
            cx, _, w, h = table.box[m][0]
            np.testing.assert_allclose([box[2] - box[0], 0.5 * (box[0] + box[2])], [w, cx],
                                       atol=max(0.6, 0.02 * w))  # fmt: skip
            # Heights differ more when seen from above or below (flat mesh vs ellipsoid).
            assert abs((box[3] - box[1]) - h) <= 1.0 + 0.1 * h
            compared += 1
    assert compared >= 4


def test_tilted_cameras_agree_with_the_synthetic_detector() -> None:
    """Body-fixed cameras: captors rolled and pitched by up to 26 deg see the rendered drones
    and pillars where the synthetic detector puts them (within a few pixels); the level
    detector misses them by tens of pixels."""
    from vgswarm.perception.synthetic import (
        DetectorConfig,
        DetectorNoise,
        SyntheticDetector,
        scene_from_world,
    )
    from vgswarm.sim.world import WorldView

    rng = np.random.default_rng(4)
    n = 6
    pos = np.column_stack([rng.uniform(-8, 8, n), rng.uniform(-8, 8, n), rng.uniform(1.5, 3, n)])
    kind = np.array([0, 0, 0, 0, 0, 1])
    tilt = np.zeros((n, 2))
    tilt[:5] = rng.uniform(-0.45, 0.45, (5, 2))
    args = (0.0, pos, np.zeros((n, 3)), rng.uniform(0, 6, n), kind, np.full(n, 0.3),
            np.where(kind == 1, 0.9, 0.35), np.ones(n, bool),
            np.array([[4.0, 3.0, 0.3, 6.0], [-5.0, 2.0, 0.4, 6.0]]), 5)  # fmt: skip
    world, level = WorldView(*args, tilt=tilt), WorldView(*args)
    rig = CameraRig()
    syn = SyntheticDetector(rig, DetectorConfig(noise=DetectorNoise.none()))
    scene = RenderScene.from_world(world)
    labels = [object_boxes(rig, scene, o) for o in range(5)]

    def offsets(table):
        out = []
        for o, b in enumerate(labels):
            for c, g, cls, box in zip(b["camera"], b["gt"], b["cls"], b["box"], strict=True):
                m = (table.drone == o) & (table.camera == c) & (table.gt == g) & (table.cls == cls)
                if not m.any():
                    out.append((np.inf, np.inf, np.inf))
                    continue
                cx, cy, w, _ = table.box[m][0]
                out.append((abs(0.5 * (box[0] + box[2]) - cx), abs(0.5 * (box[1] + box[3]) - cy),
                            abs((box[2] - box[0]) - w) / max(w, 1.0)))  # fmt: skip
        return np.array(out)

    tilted = offsets(syn.detect(scene_from_world(world)))
    assert len(tilted) >= 30
    assert np.isfinite(tilted).all()  # every rendered object is detected
    # box centres, px (heights differ most: flat mesh against ellipsoid)
    assert tilted[:, :2].max() < 3.0 and np.median(tilted[:, :2]) < 0.5
    assert np.median(tilted[:, 2]) < 0.03  # widths: mesh against ellipsoid
    flat = offsets(syn.detect(scene_from_world(level)))
    assert np.nanmax(np.where(np.isfinite(flat), flat, np.nan)[:, :2]) > 50.0
