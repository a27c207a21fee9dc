"""Boxes of objects cut by the image border bound the pixels the object covers (geometric
detector), and ranging distrusts a cut box that shows only an end of a drone."""

import numpy as np
import pytest

from test_perception_synthetic import ALT, exact, make_world
from vgswarm.perception.camera import CameraModel, CameraRig
from vgswarm.perception.ranging import Ranger, RangingModel
from vgswarm.perception.render import RenderScene, object_boxes
from vgswarm.perception.synthetic import CLASS_OBSTACLE, BodyShapes, scene_from_world

W, H = 640.0, 480.0


def square(u0: float, v0: float, u1: float, v1: float) -> np.ndarray:
    return np.array([[u0, v0], [u1, v0], [u1, v1], [u0, v1]], float)


def visible_outline_box(outlines: np.ndarray, w: float, h: float, corners_seen: bool = True):
    """The kernel on each of ``outlines (P, K, 2)``: boxes ``(P, 4)`` and whether any part of
    each is in view."""
    from vgswarm.compiled.detector import visible_outline_box as kernel

    box = np.zeros((len(outlines), 4))
    inside = [kernel(np.ascontiguousarray(o, dtype=float), len(o), w, h, corners_seen, box[k])
              for k, o in enumerate(outlines)]  # fmt: skip
    return box, np.array(inside)


def detected_box(table, camera: int, cls_obstacle: bool, gt: int) -> np.ndarray:
    """Edges ``[u0, v0, u1, v1]`` of the one detection of ``gt`` in ``camera``."""
    sel = (table.camera == camera) & (table.gt == gt) & ((table.cls == CLASS_OBSTACLE)
                                                         == cls_obstacle)  # fmt: skip
    assert sel.sum() == 1
    b = table.box[sel][0]
    return np.concatenate([b[:2] - b[2:] / 2, b[:2] + b[2:] / 2])


def test_visible_outline_box_cases() -> None:
    outlines = np.stack([
        square(100, 100, 200, 150),  # wholly inside
        square(-50, 100, 30, 150),  # cut by the left border
        square(-50, -40, 30, 20),  # covers the top-left corner
        square(-10, -10, W + 10, H + 10),  # encloses the whole image
        square(700, 100, 800, 150),  # wholly outside
        # a thin slanted sliver that crosses the top-right corner region outside the image:
        np.array([[600.0, -5.0], [660.0, 10.0], [655.0, 12.0], [655.0, 12.0]]),
    ])  # fmt: skip
    box, inside = visible_outline_box(outlines, W, H)
    np.testing.assert_array_equal(inside, [True, True, True, True, False, True])
    np.testing.assert_allclose(box[0], [100, 100, 200, 150])
    np.testing.assert_allclose(box[1], [0, 100, 30, 150])
    np.testing.assert_allclose(box[2], [0, 0, 30, 20])
    np.testing.assert_allclose(box[3], [0, 0, W, H])
    # the sliver enters by the top border and leaves by the right one
    assert box[5][0] == pytest.approx(655 - 55 * 12 / 17) and box[5][1] == 0.0
    assert box[5][2] == W
    assert 0.0 < box[5][3] < 12.0
    # a lens whose corners see nothing: an enclosed corner does not count
    _, inside_dead = visible_outline_box(outlines[3:4], W, H, corners_seen=False)
    assert not inside_dead[0]


def pixels_box(hit: np.ndarray) -> np.ndarray:
    """Box ``[u0, v0, u1, v1]`` of the pixels ``hit (H, W)``, pixel edges included."""
    cols, rows = np.nonzero(hit.any(axis=0))[0], np.nonzero(hit.any(axis=1))[0]
    return np.array([cols[0], rows[0], cols[-1] + 1, rows[-1] + 1], float)


def ellipsoid_pixels(rig: CameraRig, cam: int, centre: np.ndarray, semi: np.ndarray) -> np.ndarray:
    """Pixels of camera ``cam`` whose centre rays hit an axis-aligned ellipsoid (body frame)."""
    vv, uu = np.mgrid[0 : int(H), 0 : int(W)]
    pix = np.stack([uu + 0.5, vv + 0.5], -1).reshape(-1, 2).astype(float)
    d = rig.to_body(rig.model.unproject(pix), cam) / semi
    o = -centre / semi
    a = np.einsum("ij,ij->i", d, d)
    b = d @ o
    c = o @ o - 1.0
    disc = b * b - a * c
    hit = (disc >= 0) & (-b + np.sqrt(np.maximum(disc, 0.0)) > 0)
    return hit.reshape(int(H), int(W))


@pytest.mark.parametrize("azimuth_deg, dist", [(64.0, 1.2), (70.0, 0.9), (57.0, 1.0)])
def test_cut_drone_box_bounds_its_pixels(azimuth_deg: float, dist: float) -> None:
    # A near target beyond, on, and inside the front camera's right border (60 deg), a little
    # below the eye: the lens bends its outline, so the part outside lands above and below
    # the part inside.
    a = np.deg2rad(azimuth_deg)
    rel = np.array([dist * np.sin(a), dist * np.cos(a), -0.15])
    world = make_world([(rel[0], rel[1], ALT + rel[2], 1)])
    det = exact()
    box = detected_box(det.detect(scene_from_world(world, [0])), 0, False, 1)
    semi = np.array([0.45, 0.45, 0.45 * BodyShapes().target_height_ratio])
    truth = pixels_box(ellipsoid_pixels(det.rig, 0, rel, semi))
    np.testing.assert_allclose(box, truth, atol=1.5)
    assert box[2] == W  # cut by the right border


@pytest.mark.parametrize(
    "x, y, radius, height, cam",
    [(0.83, 2.97, 0.48, 3.0, 1), (1.26, -3.78, 0.34, 9.0, 1), (-2.43, 0.6, 0.32, 3.0, 0),
     (-1.29, -3.3, 0.31, 3.0, 3)],
)  # fmt: skip
def test_cut_pillar_box_bounds_its_pixels(
    x: float, y: float, radius: float, height: float, cam: int
) -> None:
    # Near pillars cut by a side border, where the lens bends the part outside the image far
    # up or down (clipping the outline's box put these boxes' far edge 40-390 px off). The
    # renderer's labels cast the rays of every pixel of the box at the cylinder: an
    # independent reference.
    world = make_world([(0.0, 30.0, ALT, 1)], [(x, y, radius, height)])
    table = exact().detect(scene_from_world(world, [0]))
    rig = CameraRig(CameraModel("equidistant"))
    lab = object_boxes(rig, RenderScene.from_world(world), 0)
    sel = (lab["cls"] == CLASS_OBSTACLE) & (lab["camera"] == cam)
    assert sel.sum() == 1 and lab["truncated"][sel][0]
    box = detected_box(table, cam, True, 0)
    assert box[0] == 0.0 or box[2] == W
    np.testing.assert_allclose(box, lab["box"][sel][0], atol=1.5)


def test_ranging_distrusts_a_cut_drone_whose_centre_is_out_of_view() -> None:
    rig = CameraRig(CameraModel("equidistant"))
    det = exact()
    ranger = Ranger(rig, RangingModel.default())
    # Targets 4 m away, their centres 2 deg inside, on, 2 deg beyond and 4 deg beyond the front
    # camera's right border: half of the 0.9 m target spans 6.4 deg.
    bearings = [58.0, 60.0, 62.0, 64.0]
    reliable, dist = [], []
    for b in bearings:
        a = np.deg2rad(b)
        world = make_world([(4 * np.sin(a), 4 * np.cos(a), ALT, 1)])
        table = det.detect(scene_from_world(world, [0]))
        front = (table.camera == 0) & (table.gt == 1)
        assert front.sum() == 1
        meas = ranger.measure(table, np.array([ALT]))
        reliable.append(bool(meas.reliable[front][0]))
        dist.append(float(meas.dist[front][0]))
    assert reliable == [True, True, False, False]
    # the trusted ones range right; the distrusted ones would range too far
    np.testing.assert_allclose(dist[:2], 4.0, rtol=0.04)
    assert dist[3] > 4.3
