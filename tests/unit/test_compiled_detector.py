"""Kernels of the compiled synthetic detector on their own: the occlusion rule, the reach
that culls far bodies, the modulo and sum they replicate; and the crowded random scenes the
reference and thread tests share."""

import numpy as np
import pytest

pytest.importorskip("numba")

from reference.detector import DetectorReference
from test_perception_synthetic import ALT, make_world, occlusion_cases
from vgswarm.perception.camera import CameraModel, CameraRig
from vgswarm.perception.synthetic import (
    DetectorConfig,
    DetectorNoise,
    Scene,
    SyntheticDetector,
    scene_from_world,
)


def random_scene(rng: np.random.Generator, n: int = 3, b: int = 10, p: int = 8) -> Scene:
    """Bodies and pillars all round and near the observers: many boxes cut by the border,
    bodies behind the cameras or around them, pillars seen from above or below, masked
    slots."""
    az = rng.uniform(-np.pi, np.pi, (n, b))
    dist = np.exp(rng.uniform(np.log(0.15), np.log(15.0), (n, b)))
    rel = np.stack([dist * np.sin(az), dist * np.cos(az), rng.uniform(-2.0, 2.0, (n, b))], -1)
    size = rng.uniform(0.2, 1.0, (n, b))
    cls = rng.integers(0, 2, (n, b))
    pa = rng.uniform(-np.pi, np.pi, (n, p))
    pd = np.exp(rng.uniform(np.log(0.6), np.log(12.0), (n, p)))
    alt = rng.uniform(0.5, 4.0, n)
    z0 = np.repeat(-alt[:, None], p, axis=1)
    z1 = rng.uniform(-1.0, 8.0, (n, p)) - alt[:, None]
    pillars = np.stack([pd * np.sin(pa), pd * np.cos(pa), rng.uniform(0.1, 0.8, (n, p)), z0, z1],
                       -1)  # fmt: skip
    return Scene(
        rel_pos=rel, size=size, height=size * rng.uniform(0.2, 1.0, (n, b)), cls=cls,
        mask=rng.random((n, b)) < 0.85, gt=np.repeat(np.arange(b)[None], n, axis=0),
        aspect=rng.uniform(-np.pi, np.pi, (n, b)), pillars=pillars,
        pillar_mask=rng.random((n, p)) < 0.85, pillar_gt=np.repeat(np.arange(p)[None], n, 0),
        altitude=alt,
    )  # fmt: skip


def listed_occlusion_free(box, present, depth, fraction):
    """The kernel's occlusion rule on dense ``(n, C, M)`` cases, as dense decisions."""
    from vgswarm.compiled.detector import occlusion_free

    n, nc, m = present.shape
    ii, cc, mm = (x.ravel() for x in np.indices((n, nc, m)))
    free = occlusion_free(ii * nc + cc, np.ascontiguousarray(box.reshape(-1, 4)),
                          present.ravel().copy(), depth[ii, mm].copy(), fraction)  # fmt: skip
    return free.reshape(n, nc, m)


@pytest.mark.parametrize("fraction", [1e-6, 0.3, 0.5, 1.0])
def test_occlusion_decisions_are_the_references(fraction: float) -> None:
    # the sweep's running sums against the reference's sums in object order, also at
    # thresholds met exactly (grid cases)
    reference = DetectorReference(config=DetectorConfig(occlusion_drop_fraction=fraction))
    for grid in (False, True):
        for box, present, depth in occlusion_cases(grid):
            area = (box[..., 2] - box[..., 0]) * (box[..., 3] - box[..., 1])
            want = reference.occlusion_free(box, area, present, depth)
            assert np.array_equal(listed_occlusion_free(box, present, depth, fraction), want)


def test_occlusion_non_finite_boxes_take_the_sums_in_object_order() -> None:
    box = np.array([[[[0.0, 0.0, 10.0, 10.0], [2.0, 2.0, 8.0, 8.0], [np.nan, 0.0, 5.0, 5.0]]]])
    present = np.ones((1, 1, 3), dtype=bool)
    depth = np.array([[2.0, 1.0, 3.0]])
    # box 1 (nearest) covers 36 % of box 0; box 2's coverage is NaN: not free
    assert listed_occlusion_free(box, present, depth, 0.5).tolist() == [[[True, True, False]]]
    assert listed_occlusion_free(box, present, depth, 0.3).tolist() == [[[False, True, False]]]


@pytest.mark.parametrize("lens", ["equidistant", "pinhole", "sine"])
@pytest.mark.parametrize("min_box", [1.0, 2.0, 8.0])
def test_no_box_of_min_size_beyond_reach(lens: str, min_box: float) -> None:
    # Bodies of every size and aspect just inside the reach, all round and at every
    # elevation, in an exact detector with no minimum: no box reaches the minimum size.
    noise = DetectorNoise.none().model_copy(update={"min_box_px": 1e-9})
    det = SyntheticDetector(CameraRig(CameraModel(lens)), DetectorConfig(noise=noise))
    reach = SyntheticDetector(det.rig, DetectorConfig(
        noise=noise.model_copy(update={"min_box_px": min_box}))).reach  # fmt: skip
    rng = np.random.default_rng(8)
    n = 400
    size = rng.uniform(0.05, 2.0, (n, 1))
    height = size * rng.uniform(0.1, 3.0, (n, 1))
    radius = np.maximum(size, height) / 2
    direction = rng.normal(size=(n, 3))
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    rel = direction[:, None, :] * radius[..., None] * reach * 1.000001
    scene = Scene(
        rel_pos=rel, size=size, height=height, cls=np.zeros((n, 1), int),
        mask=np.ones((n, 1), bool), gt=np.zeros((n, 1), int), aspect=np.zeros((n, 1)),
        pillars=np.zeros((n, 0, 5)), pillar_mask=np.zeros((n, 0), bool),
        pillar_gt=np.zeros((n, 0), int), altitude=np.full(n, 2.0),
    )  # fmt: skip
    table = det.detect(scene)
    assert table.n > n // 4  # most are seen, as boxes below the minimum
    assert np.all(np.minimum(table.box[:, 2], table.box[:, 3]) < min_box)


def test_reach_is_infinite_for_a_lens_that_sees_behind() -> None:
    model = CameraModel("equidistant", fov_h_deg=350.0, fov_v_deg=300.0)
    assert SyntheticDetector(CameraRig(model)).reach == np.inf
    world = make_world([(0.0, 500.0, ALT, 0)])
    scene = scene_from_world(world, [0], None, SyntheticDetector(CameraRig(model)).reach)
    assert scene.rel_pos.shape[1] == 2


def test_azimuth_offset_is_the_modulo() -> None:
    from vgswarm.compiled.detector import _azimuth_offset

    rng = np.random.default_rng(6)
    offs = np.concatenate([
        rng.uniform(-3 * np.pi, 3 * np.pi, 2000),
        np.array([0.0, -0.0, np.pi, -np.pi, 2 * np.pi, -2 * np.pi, 3 * np.pi, -3 * np.pi,
                  np.nextafter(np.pi, 0), np.nextafter(-np.pi, 0), np.nextafter(3 * np.pi, 0),
                  1e300, -1e300, np.inf, np.nan]),
    ])  # fmt: skip
    with np.errstate(invalid="ignore"):
        want = np.abs((offs + np.pi) % (2 * np.pi) - np.pi)
    got = np.array([_azimuth_offset(o) for o in offs])
    assert np.array_equal(got, want, equal_nan=True)


def test_pairwise_sum_is_numpys() -> None:
    from vgswarm.compiled.summation import pairwise_sum

    rng = np.random.default_rng(4)
    for k in [*range(40), 127, 128, 129, 255, 256, 300, 1000, 1500]:
        a = rng.standard_normal(k) * 10.0 ** rng.integers(-4, 6, k)
        assert pairwise_sum(a, 0, k) == np.sum(a)


def test_stable_order_is_numpys_stable_argsort() -> None:
    from vgswarm.compiled.detector import stable_order

    rng = np.random.default_rng(9)
    for n in [0, 1, 2, 3, 5, 8, 17, 100, 1000]:
        for keys in (rng.integers(0, 5, n).astype(float), rng.random(n), rng.integers(0, 999, n)):
            order, scratch = np.empty(n, np.int64), np.empty(n, np.int64)
            stable_order(keys, n, order, scratch)
            assert np.array_equal(order, np.argsort(keys, kind="stable"))


def test_refined_extent_finds_a_turned_silhouettes_edges_between_its_samples() -> None:
    """A tilted camera sees a silhouette's extremes between its 16 samples: the parabola
    through the extreme sample and its neighbours finds each edge within 0.06 % of the
    half-width, where the bare samples miss by up to 1.9 % (1 - cos 11.25 deg)."""
    from reference.detector import sampled_extent
    from vgswarm.compiled import detector as kernels

    rng = np.random.default_rng(3)
    phi = np.arange(16) * (2 * np.pi / 16)
    worst_refined = worst_bare = 0.0
    for _ in range(200):
        a, b = rng.uniform(5.0, 40.0, 2)  # semi-axes (px)
        turn, phase = rng.uniform(0.0, np.pi), rng.uniform(0.0, 2 * np.pi)
        u = a * np.cos(phi + phase) * np.cos(turn) - b * np.sin(phi + phase) * np.sin(turn)
        v = a * np.cos(phi + phase) * np.sin(turn) + b * np.sin(phi + phase) * np.cos(turn)
        centre = np.array([300.0, 200.0])
        pix = centre + np.column_stack([u, v])
        half = np.array([np.hypot(a * np.cos(turn), b * np.sin(turn)),
                         np.hypot(a * np.sin(turn), b * np.cos(turn))])  # fmt: skip
        truth = np.concatenate([centre - half, centre + half])
        box = np.empty(5)
        kernels.refined_extent(pix, 16, box)
        assert np.allclose(box[:4], sampled_extent(pix), rtol=0, atol=1e-12)
        scale = np.concatenate([half, half])
        worst_refined = max(worst_refined, np.max(np.abs(box[:4] - truth) / scale))
        bare = np.concatenate([pix.min(0), pix.max(0)])
        worst_bare = max(worst_bare, np.max(np.abs(bare - truth) / scale))
    assert worst_refined < 0.0006 < 0.01 < worst_bare
