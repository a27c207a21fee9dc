"""The compiled synthetic detector (``kernels="compiled"``) against the NumPy one: same rows in
the same order, boxes to rounding, and the same random draws (the Generators end in the same
state), on scenes recorded from short vision episodes and on edge cases."""

import dataclasses

import numpy as np
import pytest

pytest.importorskip("numba")

from test_perception_synthetic import ALT, make_world, occlusion_cases
from vgswarm.errors import ConfigError
from vgswarm.perception.camera import CameraModel, CameraRig
from vgswarm.perception.synthetic import (
    BodyShapes,
    DetectionTable,
    DetectorConfig,
    DetectorNoise,
    Scene,
    SyntheticDetector,
    scene_from_world,
)
from vgswarm.registry import make_controller, make_sensor
from vgswarm.sim.engine import run_episode
from vgswarm.sim.scenarios import apply_overrides, builtin_scenario
from vgswarm.sim.world import WorldView

BOX_ATOL = 1e-9  # px
LENSES = ("equidistant", "pinhole", "sine")
NOISES = {
    "default": DetectorNoise(),
    "none": DetectorNoise.none(),
    # many false positives, no view bias, a flat miss rate: the other branches of the noise
    "fp": DetectorNoise(false_positive_rate=0.5, aspect_bias_frac=0.0, miss_half_px=0.0),
}


def pair(lens: str = "equidistant", noise: str = "default") -> tuple[SyntheticDetector, ...]:
    rig, config = CameraRig(CameraModel(lens)), DetectorConfig(noise=NOISES[noise])
    return SyntheticDetector(rig, config), SyntheticDetector(rig, config, kernels="compiled")


def assert_same(a: DetectionTable, b: DetectionTable) -> None:
    for name in ("drone", "camera", "cls", "gt"):
        got, want = getattr(b, name), getattr(a, name)
        assert got.dtype == want.dtype and np.array_equal(got, want), name
    assert b.box.shape == a.box.shape
    np.testing.assert_allclose(b.box, a.box, rtol=0, atol=BOX_ATOL)


def check(dets: tuple[SyntheticDetector, ...], scene: Scene, seed: int = 0) -> DetectionTable:
    """Detect ``scene`` with both detectors from Generators of one seed; compare tables and
    the Generators' final states."""
    numpy_det, compiled_det = dets
    rng_a, rng_b = np.random.default_rng(seed), np.random.default_rng(seed)
    a, b = numpy_det.detect(scene, rng_a), compiled_det.detect(scene, rng_b)
    assert_same(a, b)
    assert rng_b.bit_generator.state == rng_a.bit_generator.state
    return a


def record_worlds(spec) -> list[WorldView]:
    """The worlds a NumPy-path vision episode sensed, tick by tick."""
    sensor = make_sensor("vision", spec)
    worlds: list[WorldView] = []
    sense = sensor.sense

    def recording(world, *args):
        worlds.append(world)
        return sense(world, *args)

    sensor.sense = recording
    run_episode(spec, 0, make_controller("vgrn"), sensor)
    return worlds


def _swarm_spec(n: int, duration: float):
    # as benchmarks/run.py builds rtf_captors_N
    safe = max(4.0, 1.5 * n / (2 * np.pi))
    overrides = {"captors": n, "safe_distance_m": safe, "d0": safe + 8.0,
                 "start_spread_deg": 180.0, "duration_s": duration}  # fmt: skip
    return apply_overrides(builtin_scenario("swarm10"), overrides)


# a landed captor that stays visible and a stopped one that vanishes, early in the episode
EARLY_FAULTS = [
    {"captor": 0, "time_s": 0.5, "mode": "land", "visible": True},
    {"captor": 3, "time_s": 1.0, "mode": "stop", "visible": False},
]
EPISODES = {
    "open": lambda: apply_overrides(builtin_scenario("open"), {"duration_s": 3.0}),
    "random_obstacles": lambda: apply_overrides(
        builtin_scenario("random_obstacles"), {"duration_s": 3.0}
    ),
    "parallel_lanes": lambda: apply_overrides(
        builtin_scenario("parallel_lanes"), {"duration_s": 3.0}
    ),
    "conical_lanes": lambda: apply_overrides(
        builtin_scenario("conical_lanes"), {"duration_s": 3.0}
    ),
    "faults": lambda: apply_overrides(
        builtin_scenario("faults"), {"duration_s": 3.0, "faults": EARLY_FAULTS}
    ),
    "captors_30": lambda: _swarm_spec(30, 1.0),
}


@pytest.fixture(scope="module")
def worlds() -> dict[str, list[WorldView]]:
    return {name: record_worlds(make()) for name, make in EPISODES.items()}


@pytest.fixture(scope="module")
def episodes(worlds) -> dict[str, list[Scene]]:
    """The scenes the vision sensor built from those worlds for its detector."""
    return {name: [scene_from_world(w) for w in ws] for name, ws in worlds.items()}


@pytest.mark.parametrize("noise", ["default", "none"])
@pytest.mark.parametrize("name", list(EPISODES))
def test_recorded_episodes_match(episodes, name: str, noise: str) -> None:
    dets = pair("equidistant", noise)
    rows = 0
    for t, scene in enumerate(episodes[name]):
        rows += check(dets, scene, seed=t).n
    assert rows > 0
    if name == "faults":  # a body is masked for every observer
        assert (~episodes[name][-1].mask).sum() > episodes[name][-1].n_observers


@pytest.mark.parametrize("lens", ["pinhole", "sine"])
def test_recorded_episodes_match_other_lenses(episodes, lens: str) -> None:
    dets = pair(lens, "default")
    for name in ("parallel_lanes", "captors_30"):
        for t, scene in enumerate(episodes[name][::3]):
            check(dets, scene, seed=t)


def test_one_generator_over_a_whole_episode(episodes) -> None:
    # One Generator carried from tick to tick, as the vision sensor does.
    numpy_det, compiled_det = pair("equidistant", "fp")
    rng_a, rng_b = np.random.default_rng(5), np.random.default_rng(5)
    for scene in episodes["random_obstacles"]:
        assert_same(numpy_det.detect(scene, rng_a), compiled_det.detect(scene, rng_b))
    assert rng_b.bit_generator.state == rng_a.bit_generator.state


def constructed_worlds() -> list[tuple[object, list[int] | None]]:
    """The worlds of the synthetic-detector and border tests (exact boxes, borders, cut
    drones and pillars, occlusion, hidden bodies), with their observers."""
    out = [
        (make_world([(0.0, 6.0, ALT, 1)]), [0]),
        (make_world([], [(0.0, 8.0, 0.4, 6.0)]), [0]),
        (make_world([(5 * np.sin(1.0647), 5 * np.cos(1.0647), ALT, 1)]), [0]),
        (make_world([(0.0, -5.0, ALT, 0)]), None),
        (make_world([(0.0, 15.0, ALT, 0)]), [0]),
        (make_world([(0.0, 40.0, ALT, 0)]), [0]),
        (
            make_world(
                [
                    (0.0, 9.0, ALT, 0),
                    (3.0, 9.0, ALT, 0),
                    (-6.0, 6.0, ALT, 0),
                    (1.12, 9.0, ALT, 0),
                    (0.0, 4.0, ALT, 1),
                ],
                [(-3.0, 3.0, 0.4, 6.0)],
            ),
            [0],
        ),
        (
            make_world(
                [(1.0, 5.0, ALT, 0), (-2.0, 7.0, 2.5, 0), (0.0, 9.0, ALT, 1)],
                [(4.0, 4.0, 0.4, 6.0)],
            ),
            None,
        ),
        (make_world([]), None),  # the observer alone
    ]
    hidden = make_world([(0.0, -5.0, ALT, 0)])
    out.append((dataclasses.replace(hidden, visible=np.array([True, False])), None))
    for azimuth, dist in ((64.0, 1.2), (70.0, 0.9), (57.0, 1.0)):
        a = np.deg2rad(azimuth)
        out.append((make_world([(dist * np.sin(a), dist * np.cos(a), ALT - 0.15, 1)]), [0]))
    for x, y, radius, height in ((0.83, 2.97, 0.48, 3.0), (1.26, -3.78, 0.34, 9.0),
                                 (-2.43, 0.6, 0.32, 3.0), (-1.29, -3.3, 0.31, 3.0)):  # fmt: skip
        out.append((make_world([(0.0, 30.0, ALT, 1)], [(x, y, radius, height)]), [0]))
    for bearing in (58.0, 60.0, 62.0, 64.0):
        a = np.deg2rad(bearing)
        out.append((make_world([(4 * np.sin(a), 4 * np.cos(a), ALT, 1)]), [0]))
    return out


@pytest.mark.parametrize("noise", list(NOISES))
@pytest.mark.parametrize("lens", LENSES)
def test_constructed_scenes_match(lens: str, noise: str) -> None:
    dets = pair(lens, noise)
    for k, (world, observers) in enumerate(constructed_worlds()):
        check(dets, scene_from_world(world, observers), seed=k)


def test_cut_boxes_are_trimmed_alike() -> None:
    # The cut drones and pillars above do reach the trimming (their box sits on the border).
    dets = pair("equidistant", "none")
    for world, observers in constructed_worlds()[10:17]:
        table = check(dets, scene_from_world(world, observers))
        edges = np.concatenate([table.box[:, :2] - table.box[:, 2:] / 2,
                                table.box[:, :2] + table.box[:, 2:] / 2], axis=1)  # fmt: skip
        assert np.any((np.abs(edges[:, 0]) < 1e-9) | (np.abs(edges[:, 2] - 640.0) < 1e-9))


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


@pytest.mark.parametrize("lens", LENSES)
def test_random_near_scenes_match(lens: str) -> None:
    rng = np.random.default_rng(11)
    for noise in ("default", "none"):
        dets = pair(lens, noise)
        for k in range(25):
            check(dets, random_scene(rng), seed=k)


def test_other_detector_settings(episodes) -> None:
    # more silhouette samples (pillar samples repeat), another occlusion threshold
    config = DetectorConfig(silhouette_samples=16, occlusion_drop_fraction=0.3)
    dets = SyntheticDetector(config=config), SyntheticDetector(config=config, kernels="compiled")
    rng = np.random.default_rng(12)
    for k in range(10):
        check(dets, random_scene(rng), seed=k)
    for k, scene in enumerate(episodes["conical_lanes"][::6]):
        check(dets, scene, seed=k)


def test_empty_and_degenerate_scenes() -> None:
    rng = np.random.default_rng(2)
    base = random_scene(rng)
    no_observers = Scene(
        rel_pos=np.zeros((0, 3, 3)), size=np.zeros((0, 3)), height=np.zeros((0, 3)),
        cls=np.zeros((0, 3), np.int64), mask=np.zeros((0, 3), bool),
        gt=np.zeros((0, 3), np.int64), aspect=np.zeros((0, 3)), pillars=np.zeros((0, 2, 5)),
        pillar_mask=np.zeros((0, 2), bool), pillar_gt=np.zeros((0, 2), np.int64),
        altitude=np.zeros(0),
    )  # fmt: skip
    no_bodies = dataclasses.replace(
        base, rel_pos=base.rel_pos[:, :0], size=base.size[:, :0], height=base.height[:, :0],
        cls=base.cls[:, :0], mask=base.mask[:, :0], gt=base.gt[:, :0], aspect=base.aspect[:, :0],
    )  # fmt: skip
    no_pillars = dataclasses.replace(
        base, pillars=base.pillars[:, :0], pillar_mask=base.pillar_mask[:, :0],
        pillar_gt=base.pillar_gt[:, :0],
    )  # fmt: skip
    one_body = dataclasses.replace(
        no_pillars, rel_pos=base.rel_pos[:, :1], size=base.size[:, :1], height=base.height[:, :1],
        cls=base.cls[:, :1], mask=np.ones((3, 1), bool), gt=base.gt[:, :1],
        aspect=base.aspect[:, :1],
    )  # fmt: skip
    all_masked = dataclasses.replace(
        base, mask=np.zeros_like(base.mask), pillar_mask=np.zeros_like(base.pillar_mask)
    )
    # garbage in masked slots must not matter
    garbage_pos = np.where(base.mask[..., None], base.rel_pos, np.nan)
    garbage_pil = np.where(base.pillar_mask[..., None], base.pillars, np.inf)
    garbage = dataclasses.replace(base, rel_pos=garbage_pos, pillars=garbage_pil,
                                  size=np.where(base.mask, base.size, np.nan))  # fmt: skip
    inside = dataclasses.replace(base, rel_pos=base.rel_pos * 1e-3)  # observers inside bodies
    for noise in NOISES:
        dets = pair("equidistant", noise)
        for k, scene in enumerate([no_observers, no_bodies, no_pillars, one_body, all_masked,
                                   inside]):  # fmt: skip
            check(dets, scene, seed=k)
        with np.errstate(invalid="ignore"):
            check(dets, garbage, seed=9)
    numpy_det, compiled_det = pair("equidistant", "none")
    assert compiled_det.detect(all_masked).n == 0 == numpy_det.detect(all_masked).n
    assert compiled_det.detect(no_observers).n == 0


def test_noise_and_rng_handling() -> None:
    numpy_det, compiled_det = pair("equidistant", "default")
    scene = scene_from_world(make_world([(0.0, 6.0, ALT, 1)]), [0])
    with pytest.raises(ValueError, match="Generator"):
        compiled_det.detect(scene)
    with pytest.raises(ConfigError, match="kernels"):
        SyntheticDetector(kernels="fortran")
    # a new configuration (another noise) takes effect on the next frame
    for det in (numpy_det, compiled_det):
        det.config = DetectorConfig(noise=NOISES["fp"])
    check((numpy_det, compiled_det), scene, seed=3)
    for det in (numpy_det, compiled_det):
        det.config = DetectorConfig(noise=DetectorNoise.none())
    assert_same(numpy_det.detect(scene), compiled_det.detect(scene))


@pytest.mark.parametrize("grid", [False, True])
def test_occlusion_decisions_identical(grid: bool) -> None:
    from vgswarm.compiled.detector import occlusion_free

    det = SyntheticDetector()
    for box, present, depth in occlusion_cases(grid):
        want = det._occlusion_free(box, None, present, depth)
        assert np.array_equal(occlusion_free(box, present, depth, 0.5), want)


@pytest.mark.parametrize("fraction", [1e-6, 0.3, 1.0])
def test_occlusion_decisions_identical_other_fractions(fraction: float) -> None:
    # the sweep's running sums against the NumPy path's, also at thresholds met exactly
    from vgswarm.compiled.detector import occlusion_free

    det = SyntheticDetector(config=DetectorConfig(occlusion_drop_fraction=fraction))
    for grid in (False, True):
        for box, present, depth in occlusion_cases(grid):
            want = det._occlusion_free(box, None, present, depth)
            assert np.array_equal(occlusion_free(box, present, depth, fraction), want)


def test_occlusion_non_finite_boxes_take_the_dense_sums() -> None:
    from vgswarm.compiled.detector import occlusion_free

    box = np.array([[[[0.0, 0.0, 10.0, 10.0], [2.0, 2.0, 8.0, 8.0], [np.nan, 0.0, 5.0, 5.0]]]])
    present = np.ones((1, 1, 3), dtype=bool)
    depth = np.array([[2.0, 1.0, 3.0]])
    # box 1 (nearest) covers 36 % of box 0; box 2's coverage is NaN: not free
    assert occlusion_free(box, present, depth, 0.5).tolist() == [[[True, True, False]]]
    assert occlusion_free(box, present, depth, 0.3).tolist() == [[[False, True, False]]]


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


def test_hundred_captors_match() -> None:
    # the benchmark's 100-captor ring: many boxes per camera, much occlusion
    spec = apply_overrides(_swarm_spec(100, 0.5), {"start_spread_deg": 360.0})
    scenes = [scene_from_world(w) for w in record_worlds(spec)]
    for noise in ("default", "none"):
        dets = pair("equidistant", noise)
        for t, scene in enumerate(scenes[::2]):
            assert check(dets, scene, seed=t).n > 1000


def test_pairwise_sum_is_numpys() -> None:
    from vgswarm.compiled.summation import pairwise_sum

    rng = np.random.default_rng(4)
    for k in [*range(40), 127, 128, 129, 255, 256, 300, 1000, 1500]:
        a = rng.standard_normal(k) * 10.0 ** rng.integers(-4, 6, k)
        assert pairwise_sum(a, 0, k) == np.sum(a)


def assert_same_scene(a: Scene, b: Scene) -> None:
    for f in dataclasses.fields(Scene):
        got, want = getattr(b, f.name), getattr(a, f.name)
        assert got.shape == want.shape and got.dtype == want.dtype, f.name
        if want.dtype.kind == "f":
            np.testing.assert_allclose(got, want, rtol=0, atol=1e-12, err_msg=f.name)
        else:
            assert np.array_equal(got, want), f.name


def test_scene_from_world_matches(worlds) -> None:
    for name in ("open", "parallel_lanes", "faults", "captors_30"):
        for world in worlds[name][::4]:
            assert_same_scene(scene_from_world(world), scene_from_world(world, kernels="compiled"))
    shapes = BodyShapes(captor_height_ratio=0.5)
    for world, observers in constructed_worlds():
        for obs in (observers, [0], [-1, 0]):
            assert_same_scene(scene_from_world(world, obs, shapes),
                              scene_from_world(world, obs, shapes, kernels="compiled"))  # fmt: skip
    world = constructed_worlds()[3][0]
    with pytest.raises(IndexError):
        scene_from_world(world, [5], kernels="compiled")
    with pytest.raises(ConfigError, match="kernels"):
        scene_from_world(world, kernels="fortran")


@pytest.mark.parametrize("lens", ["equidistant", "sine"])
def test_body_boxes_are_numpys_bit_for_bit(episodes, lens: str) -> None:
    # With NumPy's arctan2 taken between the kernels, every projected body sample and cut
    # outline point equals the NumPy path's (the same operations in the same order
    # otherwise; sin is the same function in both), and so does every body box. Pillars
    # take the C library's atan2, tan and acos on their way and agree to rounding.
    numpy_det, compiled_det = pair(lens, "none")
    kernels = compiled_det._compiled
    n_body = 0
    for name in ("open", "random_obstacles", "parallel_lanes", "captors_30"):
        for scene in episodes[name][::4]:
            geo = numpy_det.exact_boxes(scene)
            kept = kernels.geometry(compiled_det, scene, numpy_atan2=True)
            ii, cc, mm, _, _, clip, raw = kept
            body = mm < scene.rel_pos.shape[1]
            want_clip, want_raw = geo["clipped"][ii, cc, mm], geo["raw"][ii, cc, mm]
            assert np.array_equal(clip[body], want_clip[body])
            assert np.array_equal(raw[body], want_raw[body])
            np.testing.assert_allclose(clip, want_clip, rtol=0, atol=BOX_ATOL)
            np.testing.assert_allclose(raw, want_raw, rtol=0, atol=BOX_ATOL)
            n_body += body.sum()
            # the C library's atan2 instead: the same boxes kept, to rounding
            scalar = kernels.geometry(compiled_det, scene, numpy_atan2=False)
            for got, want in zip(scalar[:5], kept[:5], strict=True):
                assert np.array_equal(got, want)
            np.testing.assert_allclose(scalar[5], clip, rtol=0, atol=BOX_ATOL)
            np.testing.assert_allclose(scalar[6], raw, rtol=0, atol=BOX_ATOL)
    assert n_body > 1000


@pytest.mark.parametrize("route", ["numpy", "scalar"])
def test_both_atan2_routes_match(monkeypatch, episodes, route: str) -> None:
    # The small scenes take the C library's atan2 in one kernel call, the large ones NumPy's
    # between three: the tests above, each scene on the other route too.
    import vgswarm.compiled.detector as kernels

    def other_route(*args):
        raise AssertionError("the other route")

    monkeypatch.setattr(kernels, "SCALAR_ATAN2_MAX_SAMPLES", -1 if route == "numpy" else 10**9)
    monkeypatch.setattr(kernels, "_geometry_scalar_atan2" if route == "numpy" else "_numpy_atan2",
                        other_route)  # fmt: skip
    for lens in LENSES:
        test_constructed_scenes_match(lens, "default")
    test_cut_boxes_are_trimmed_alike()
    test_empty_and_degenerate_scenes()
    dets = pair("equidistant", "default")
    for name in EPISODES:
        for t, scene in enumerate(episodes[name][::6]):
            check(dets, scene, seed=t)
