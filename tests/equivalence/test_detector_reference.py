"""The compiled synthetic detector against its NumPy reference (tests/reference/detector.py):
same rows in the same order, boxes to rounding, the same random draws (the Generators end in
the same state), on scenes recorded from short vision episodes and on constructed cases. The
compiled detector sees each scene as the vision sensor builds it (rows culled to what each
observer may see) and in full; the reference always in full."""

import dataclasses

import numpy as np
import pytest

pytest.importorskip("numba")

from reference.detector import DetectorReference, detector_scene
from test_compiled_detector import random_scene
from test_perception_synthetic import ALT, make_world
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


def pair(lens: str = "equidistant", noise: str = "default", config: DetectorConfig | None = None):
    rig = CameraRig(CameraModel(lens))
    config = config or DetectorConfig(noise=NOISES[noise])
    return DetectorReference(rig, config), SyntheticDetector(rig, config)


def assert_same(a: DetectionTable, b: DetectionTable) -> None:
    for name in ("drone", "camera", "cls", "gt"):
        got, want = getattr(b, name), getattr(a, name)
        assert got.dtype == want.dtype and np.array_equal(got, want), name
    assert b.box.shape == a.box.shape
    np.testing.assert_allclose(b.box, a.box, rtol=0, atol=BOX_ATOL)


def check(dets, scene: Scene, seed: int = 0, culled: Scene | None = None) -> DetectionTable:
    """Detect ``scene`` with both detectors (and ``culled``, the same scene culled, with the
    compiled one) from Generators of one seed; compare tables and final Generator states."""
    reference, compiled = dets
    rng_a, rng_b = np.random.default_rng(seed), np.random.default_rng(seed)
    a, b = reference.detect(scene, rng_a), compiled.detect(scene, rng_b)
    assert_same(a, b)
    assert rng_b.bit_generator.state == rng_a.bit_generator.state
    if culled is not None:
        rng_c = np.random.default_rng(seed)
        assert_same(a, compiled.detect(culled, rng_c))
        assert rng_c.bit_generator.state == rng_a.bit_generator.state
    return a


def check_world(dets, world: WorldView, observers=None, seed: int = 0) -> DetectionTable:
    culled = scene_from_world(world, observers, None, dets[1].reach)
    return check(dets, detector_scene(world, observers), seed, culled)


def record_worlds(spec) -> list[WorldView]:
    """The worlds a vision episode sensed, tick by tick."""
    sensor = make_sensor("vision", spec)
    worlds: list[WorldView] = []
    sense = sensor.sense

    def recording(world, *args):
        worlds.append(world)
        return sense(world, *args)

    sensor.sense = recording
    run_episode(spec, 0, make_controller("vgrn"), sensor)
    return worlds


def swarm_spec(n: int, duration: float, spread: float = 180.0):
    safe = max(4.0, 1.5 * n / (2 * np.pi))
    overrides = {"captors": n, "safe_distance_m": safe, "d0": safe + 8.0,
                 "start_spread_deg": spread, "duration_s": duration}  # fmt: skip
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
    "captors_30": lambda: swarm_spec(30, 1.0),
    # quadrotors: body-fixed cameras tilted by the flight
    "open_airsim": lambda: apply_overrides(
        builtin_scenario("open"), {"duration_s": 3.0, "realism": "airsim"}
    ),
    "parallel_lanes_airsim": lambda: apply_overrides(
        builtin_scenario("parallel_lanes"), {"duration_s": 3.0, "realism": "airsim"}
    ),
}


@pytest.fixture(scope="module")
def worlds() -> dict[str, list[WorldView]]:
    return {name: record_worlds(make()) for name, make in EPISODES.items()}


@pytest.mark.parametrize("noise", ["default", "none"])
@pytest.mark.parametrize("name", list(EPISODES))
def test_recorded_episodes_match(worlds, name: str, noise: str) -> None:
    dets = pair("equidistant", noise)
    rows = 0
    for t, world in enumerate(worlds[name]):
        rows += check_world(dets, world, seed=t).n
    assert rows > 0
    if name == "faults":  # a body is masked for every observer
        last = detector_scene(worlds[name][-1])
        assert (~last.mask).sum() > last.n_observers


@pytest.mark.parametrize("lens", ["pinhole", "sine"])
def test_recorded_episodes_match_other_lenses(worlds, lens: str) -> None:
    dets = pair(lens, "default")
    for name in ("parallel_lanes", "captors_30"):
        for t, world in enumerate(worlds[name][::3]):
            check_world(dets, world, seed=t)


def test_one_generator_over_a_whole_episode(worlds) -> None:
    # One Generator carried from tick to tick, as the vision sensor does.
    reference, compiled = pair("equidistant", "fp")
    rng_a, rng_b = np.random.default_rng(5), np.random.default_rng(5)
    for world in worlds["random_obstacles"]:
        culled = scene_from_world(world, None, None, compiled.reach)
        assert_same(reference.detect(detector_scene(world), rng_a), compiled.detect(culled, rng_b))
    assert rng_b.bit_generator.state == rng_a.bit_generator.state


CROWD = ((0.0, 9.0, 0), (3.0, 9.0, 0), (-6.0, 6.0, 0), (1.12, 9.0, 0), (0.0, 4.0, 1))
FAR_BODIES = ((30.0, 0), (90.0, 0), (150.0, 1), (400.0, 0), (600.0, 1))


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
                [(x, y, ALT, k) for x, y, k in CROWD],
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
        # far bodies behind near ones, some beyond reach: the cull must leave the near boxes
        (make_world([(0.0, y, ALT, k) for y, k in FAR_BODIES]), [0]),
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
        check_world(dets, world, observers, seed=k)


def test_cut_boxes_are_trimmed_alike() -> None:
    # The cut drones and pillars above do reach the trimming (their box sits on the border).
    dets = pair("equidistant", "none")
    for world, observers in constructed_worlds()[11:18]:
        table = check_world(dets, world, observers)
        edges = np.concatenate([table.box[:, :2] - table.box[:, 2:] / 2,
                                table.box[:, :2] + table.box[:, 2:] / 2], axis=1)  # fmt: skip
        assert np.any((np.abs(edges[:, 0]) < 1e-9) | (np.abs(edges[:, 2] - 640.0) < 1e-9))


@pytest.mark.parametrize("lens", LENSES)
def test_random_near_scenes_match(lens: str) -> None:
    rng = np.random.default_rng(11)
    for noise in ("default", "none"):
        dets = pair(lens, noise)
        for k in range(25):
            check(dets, random_scene(rng), seed=k)


def test_other_detector_settings(worlds) -> None:
    # more silhouette samples (pillar samples repeat), another occlusion threshold, a larger
    # minimum box (a shorter reach)
    config = DetectorConfig(silhouette_samples=16, occlusion_drop_fraction=0.3,
                            noise=DetectorNoise(min_box_px=6.0))  # fmt: skip
    dets = pair(config=config)
    rng = np.random.default_rng(12)
    for k in range(10):
        check(dets, random_scene(rng), seed=k)
    for k, world in enumerate(worlds["conical_lanes"][::6]):
        check_world(dets, world, seed=k)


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
    reference, compiled = pair("equidistant", "none")
    assert compiled.detect(all_masked).n == 0 == reference.detect(all_masked).n
    assert compiled.detect(no_observers).n == 0


def test_noise_and_rng_handling() -> None:
    reference, compiled = pair("equidistant", "default")
    scene = detector_scene(make_world([(0.0, 6.0, ALT, 1)]), [0])
    with pytest.raises(ValueError, match="Generator"):
        compiled.detect(scene)
    # a new configuration (another noise) takes effect on the next frame
    for det in (reference, compiled):
        det.config = DetectorConfig(noise=NOISES["fp"])
    check((reference, compiled), scene, seed=3)
    for det in (reference, compiled):
        det.config = DetectorConfig(noise=DetectorNoise.none())
    assert_same(reference.detect(scene), compiled.detect(scene))


def test_hundred_captors_match() -> None:
    # the benchmark's 100-captor ring: many boxes per camera, much occlusion
    worlds = record_worlds(swarm_spec(100, 0.5, spread=360.0))
    for noise in ("default", "none"):
        dets = pair("equidistant", noise)
        for t, world in enumerate(worlds[::2]):
            assert check_world(dets, world, seed=t).n > 1000


def test_culled_rows_hold_what_may_be_seen() -> None:
    # A 300-captor ring: each row lists a few dozen bodies, the rows agree with the full
    # scene's, and the detections are the same.
    world = record_worlds(apply_overrides(swarm_spec(300, 0.1, spread=360.0),
                                          {"d0": 3.5 * 300 / (2 * np.pi)}))[0]  # fmt: skip
    reference, compiled = pair("equidistant", "default")
    full, culled = detector_scene(world), scene_from_world(world, None, None, compiled.reach)
    assert culled.rel_pos.shape[1] < 150
    rows, slots = np.nonzero(culled.gt >= 0)
    body = culled.gt[rows, slots]
    for name in ("rel_pos", "size", "height", "cls", "mask", "aspect"):
        want = getattr(full, name)[rows, body]
        np.testing.assert_allclose(getattr(culled, name)[rows, slots], want, rtol=0, atol=1e-12)
    assert not culled.mask[culled.gt < 0].any()
    check((reference, compiled), full, seed=1, culled=culled)


def assert_same_scene(a: Scene, b: Scene) -> None:
    for f in dataclasses.fields(Scene):
        got, want = getattr(b, f.name), getattr(a, f.name)
        if want is None or got is None:  # level observers
            assert got is None and want is None, f.name
            continue
        assert got.shape == want.shape and got.dtype == want.dtype, f.name
        if want.dtype.kind == "f":
            np.testing.assert_allclose(got, want, rtol=0, atol=1e-12, err_msg=f.name)
        else:
            assert np.array_equal(got, want), f.name


def test_scene_from_world_matches(worlds) -> None:
    for name in ("open", "parallel_lanes", "faults", "captors_30"):
        for world in worlds[name][::4]:
            assert_same_scene(detector_scene(world), scene_from_world(world))
    shapes = BodyShapes(captor_height_ratio=0.5)
    for world, observers in constructed_worlds():
        for obs in (observers, [0], [-1, 0]):
            assert_same_scene(detector_scene(world, obs, shapes),
                              scene_from_world(world, obs, shapes))  # fmt: skip
    with pytest.raises(IndexError):
        scene_from_world(constructed_worlds()[3][0], [5])


# the measured model with every part switched on: class-wise logistic recall, persistent misses
# and edge errors, an edge bias, class swaps, false positives of weighted classes in a band
MEASURED = DetectorNoise(
    model="cnn", recall_max=(0.95, 0.9, 0.85), recall_half_px=(4.0, 6.0, 3.0),
    recall_width_px=(1.5, 2.0, 1.0), miss_persistence=0.6, edge_persistence=0.7,
    edge_bias_px=0.4, edge_bias_frac=0.02, edge_sigma_px=0.5, edge_sigma_frac=0.05,
    confusion=((0.8, 0.2, 0.0), (0.25, 0.75, 0.0), (0.0, 0.0, 1.0)),
    false_positive_rate=0.3, fp_class_weights=(2.0, 1.0, 0.5), fp_v_range=(0.3, 0.7),
    crowd_margin_px=4.0, crowd_half_px=3.0,
)  # fmt: skip


@pytest.mark.parametrize("name", ["open_airsim", "random_obstacles", "parallel_lanes"])
def test_measured_noise_over_episodes(worlds, name: str) -> None:
    # One Generator and one detector per side over a whole episode: the per-object states
    # carried from output to output agree, and so do the draws.
    rig = CameraRig()
    reference = DetectorReference(rig, DetectorConfig(noise=MEASURED))
    compiled = SyntheticDetector(rig, DetectorConfig(noise=MEASURED))
    rng_a, rng_b = np.random.default_rng(11), np.random.default_rng(11)
    swapped = rows = 0
    for world in worlds[name]:
        culled = scene_from_world(world, None, None, compiled.reach)
        a = reference.detect(detector_scene(world), rng_a)
        assert_same(a, compiled.detect(culled, rng_b))
        body = (a.gt >= 0) & (a.cls != 2)
        swapped += int(np.sum(a.cls[body] != np.asarray(world.kind)[a.gt[body]]))
        rows += a.n
    assert rng_b.bit_generator.state == rng_a.bit_generator.state
    assert rows > 0 and swapped > 0
    # a reset forgets the states alike: the next episode starts as a fresh detector would
    compiled.reset()
    reference.reset()
    fresh = SyntheticDetector(rig, DetectorConfig(noise=MEASURED))
    first = worlds[name][0]
    rng_a, rng_b, rng_c = (np.random.default_rng(12) for _ in range(3))
    culled = scene_from_world(first, None, None, compiled.reach)
    got = compiled.detect(culled, rng_b)
    assert_same(reference.detect(detector_scene(first), rng_a), got)
    assert_same(fresh.detect(culled, rng_c), got)
