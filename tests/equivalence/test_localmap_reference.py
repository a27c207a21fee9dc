"""The local map and ranging kernels against the NumPy references (tests/reference): the same
detection tables and odometry, recorded from short vision episodes, fed to a fresh map of each,
compared after every tick."""

import logging

import numpy as np
import pytest
from scipy.optimize import linear_sum_assignment

from reference import localmap as reference
from reference import ranging as reference_ranging
from vgswarm.compiled import localmap as kernels
from vgswarm.perception.localmap import BoxRejections, LocalMap, LocalMapConfig
from vgswarm.perception.ranging import Ranger, RangingModel
from vgswarm.perception.synthetic import (
    CLASS_CAPTOR,
    CLASS_OBSTACLE,
    CLASS_TARGET,
    DetectionTable,
)
from vgswarm.registry import make_controller, make_sensor
from vgswarm.sim.engine import run_episode
from vgswarm.sim.scenarios import apply_overrides, builtin_scenario

MAXIMA = {CLASS_TARGET: 4, CLASS_CAPTOR: 16, CLASS_OBSTACLE: 16}
# Record columns compared exactly (class, camera, misses, hits, id, truth, live; both layouts
# keep them together) and to rounding (position, box, depth filter, radius).
DISCRETE = slice(kernels.CLS, kernels.ACT + 1)
CONTINUOUS = slice(kernels.POS, kernels.RAD + 1)


def _spec(name: str, captors: int = 0, duration: float = 2.0, realism: str | None = None):
    overrides: dict = {"duration_s": duration}
    if realism is not None:
        overrides["realism"] = realism
    if captors:
        # As benchmarks/run.py builds rtf_captors_N.
        safe = max(4.0, 1.5 * captors / (2 * np.pi))
        overrides |= {"captors": captors, "safe_distance_m": safe, "d0": safe + 8.0,
                      "start_spread_deg": 180.0}  # fmt: skip
    if name == "faults":
        overrides["faults"] = [
            {"captor": 0, "time_s": 0.5, "mode": "land", "visible": True},
            {"captor": 3, "time_s": 1.0, "mode": "stop", "visible": False},
        ]
    return apply_overrides(builtin_scenario(name), overrides)


_RECORDINGS: dict[tuple, tuple] = {}


def record(
    name: str,
    captors: int = 0,
    duration: float = 2.0,
    camera_model: str | None = None,
    realism: str | None = None,
):
    """The vision sensor of an episode and every ``map.step`` call it made (the default
    realism: quadrotors, so tilted cameras and attitude estimates; ``ideal``: level)."""
    key = (name, captors, duration, camera_model, realism)
    if key not in _RECORDINGS:
        spec = _spec(name, captors, duration, realism)
        sensor = make_sensor("vision", spec, camera_model=camera_model)
        vision = sensor.inner
        calls = []
        step = vision.map.step

        def recording_step(det, v, w, dt, altitude=None, attitude=None):
            calls.append((det, v.copy(), w.copy(), dt, None if altitude is None else
                          np.array(altitude), None if attitude is None else
                          np.array(attitude)))  # fmt: skip
            step(det, v, w, dt, altitude, attitude)

        vision.map.step = recording_step
        run_episode(spec, 0, make_controller("vgrn"), sensor)
        _RECORDINGS[key] = (spec.captors, vision, calls)
    return _RECORDINGS[key]


def maps(vision, n: int, config: LocalMapConfig | None = None) -> tuple:
    """A reference map and a compiled one, both reset for ``n`` drones."""
    config = config or vision.config.local_map
    a = reference.LocalMap(vision.rig, vision.ranger, config)
    b = LocalMap(vision.rig, vision.ranger, config)
    a.reset(n)
    b.reset(n)
    return a, b


def assert_same_maps(a: reference.LocalMap, b: LocalMap, tick: int) -> None:
    assert a.rejections == b.rejections, tick
    assert a.next_id == b.next_id, tick
    np.testing.assert_array_equal(a.state[..., DISCRETE], b.state[..., DISCRETE], err_msg=str(tick))
    live = a.active
    np.testing.assert_allclose(b.state[live][:, CONTINUOUS], a.state[live][:, CONTINUOUS],
                               rtol=1e-9, atol=1e-9, err_msg=str(tick))  # fmt: skip
    for name in ("pos", "box", "depth", "depth_filter", "radius"):
        np.testing.assert_allclose(getattr(b, name)[live], getattr(a, name)[live], rtol=1e-9,
                                   atol=1e-9, err_msg=f"{name} at tick {tick}")  # fmt: skip
    for name in ("cls", "camera", "lost", "hits", "track_id", "gt", "confirmed"):
        np.testing.assert_array_equal(getattr(b, name), getattr(a, name), err_msg=name)
    for drone in range(min(a.n, 3)):
        ra, rb = a.records(drone), b.records(drone)
        assert ra.dtype == rb.dtype and ra.shape == rb.shape
        for name in ra.dtype.names:
            np.testing.assert_allclose(rb[name], ra[name], rtol=1e-9, atol=1e-9, err_msg=name)
    near_a, near_b = a.nearest_all(MAXIMA), b.nearest_all(MAXIMA)
    for c in MAXIMA:
        (pa, ma, ra), (pb, mb, rb) = near_a[c], near_b[c]
        np.testing.assert_array_equal(ma, mb, err_msg=f"tick {tick} class {c}")
        np.testing.assert_allclose(pb, pa, rtol=1e-9, atol=1e-9, err_msg=f"tick {tick}")
        np.testing.assert_allclose(rb, ra, rtol=1e-9, atol=1e-9, err_msg=f"tick {tick}")
        assert pb.shape == pa.shape and pb.dtype == pa.dtype and mb.dtype == ma.dtype
        assert pb.flags.c_contiguous and mb.flags.c_contiguous and rb.flags.c_contiguous


def replay(vision, n: int, calls, config: LocalMapConfig | None = None) -> tuple:
    a, b = maps(vision, n, config)
    for tick, (det, v, w, dt, alt, att) in enumerate(calls):
        a.step(det, v, w, dt, alt, att)
        b.step(det, v, w, dt, alt, att)
        assert_same_maps(a, b, tick)
    return a, b


@pytest.mark.parametrize(
    ("name", "captors", "realism"),
    [("open", 0, None), ("random_obstacles", 0, None), ("parallel_lanes", 0, None),
     ("conical_lanes", 0, None), ("swarm10", 30, None), ("faults", 0, None),
     ("random_obstacles", 0, "ideal"), ("parallel_lanes", 0, "ideal")],
)  # fmt: skip
def test_map_matches_reference_on_episodes(name: str, captors: int, realism: str | None) -> None:
    n, vision, calls = record(name, captors, realism=realism)
    assert (calls[-1][5] is None) == (realism == "ideal")
    a, _ = replay(vision, n, calls)
    assert a.active.any()


@pytest.mark.parametrize("camera_model", ["pinhole", "sine"])
def test_map_matches_reference_with_other_lenses(camera_model: str) -> None:
    n, vision, calls = record("random_obstacles", 0, 1.5, camera_model)
    replay(vision, n, calls)


def test_map_matches_reference_with_other_settings() -> None:
    """A small map (full maps evict), no depth filter, no confirmation delay, no altitude."""
    n, vision, calls = record("parallel_lanes")
    config = LocalMapConfig(max_tracks=6, filter_depth=False, confirm_hits=1, lost_frames=3)
    replay(vision, n, [(d, v, w, dt, None, att) for d, v, w, dt, _, att in calls], config)
    replay(vision, n, calls, config)


def test_perception_is_the_same() -> None:
    n, vision, calls = record("random_obstacles")
    a, b = maps(vision, n)
    for det, v, w, dt, alt, att in calls:
        a.step(det, v, w, dt, alt, att)
        b.step(det, v, w, dt, alt, att)
    sensor_map = vision.map
    try:
        vision.map = a
        pa = vision._perception(1.0, calls[-1][1], calls[-1][2])
        vision.map = b
        pb = vision._perception(1.0, calls[-1][1], calls[-1][2])
    finally:
        vision.map = sensor_map
    for field in ("targets", "neighbours", "obstacles", "obstacle_radius"):
        np.testing.assert_allclose(getattr(pb, field), getattr(pa, field), rtol=1e-9, atol=1e-9)
    for field in ("target_mask", "neighbour_mask", "obstacle_mask"):
        np.testing.assert_array_equal(getattr(pb, field), getattr(pa, field))
    assert pa.obstacle_mask.any() and pa.neighbour_mask.any()


def _garble(det: DetectionTable, n: int, rng: np.random.Generator) -> DetectionTable:
    """``det`` plus rows of every kind the map must reject or clip, in shuffled order."""
    bad = np.array([
        [np.nan, 240, 20, 8], [320, np.inf, 20, 8], [320, 240, 0.0, 8], [320, 240, 20, -3],
        [700, 240, 20, 8], [320, -30, 20, 8], [320, 240, 20, 8], [320, 240, 20, 8],
        [320, 240, 20, 8], [320, 240, 20, 8], [-1.0, 240, 1.0, 8], [639.5, 240, 3.0, 8],
        [320, 479.2, 10, 3.0],
    ])  # fmt: skip
    k = bad.shape[0]
    drone = rng.integers(0, n, k)
    drone[6], drone[7] = -1, n  # no such drone
    camera = rng.integers(0, 4, k)
    camera[8] = 7  # no such camera
    cls = rng.integers(0, 3, k)
    cls[9] = 5  # no such class
    table = DetectionTable(
        np.concatenate([det.drone, drone]), np.concatenate([det.camera, camera]),
        np.concatenate([det.cls, cls]), np.concatenate([det.box, bad]),
        np.concatenate([det.gt, np.full(k, -1)]),
    )  # fmt: skip
    return table.select(rng.permutation(table.n))


def test_bad_input_is_counted_alike(caplog: pytest.LogCaptureFixture) -> None:
    n, vision, calls = record("random_obstacles")
    rng = np.random.default_rng(3)
    # Every third table garbled, every third only shuffled (clean boxes out of drone order).
    garbled = []
    for t, (det, v, w, dt, alt, att) in enumerate(calls):
        if t % 3 == 1:
            det = _garble(det, n, rng)
        elif t % 3 == 2:
            det = det.select(rng.permutation(det.n))
        garbled.append((det, v, w, dt, alt, att))
    a, _ = maps(vision, n)
    with caplog.at_level(logging.WARNING, logger="vgswarm.perception.localmap"):
        for det, v, w, dt, alt, att in garbled:
            a.step(det, v, w, dt, alt, att)
    reference_log = [r.getMessage() for r in caplog.records]
    assert len(reference_log) == 4  # one warning per reason, the first time only
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="vgswarm.perception.localmap"):
        a, b = replay(vision, n, garbled)
    replay_log = [r.getMessage() for r in caplog.records]
    assert replay_log == reference_log * 2  # the replay's reference map logs too
    rej = b.rejections
    assert rej.not_finite and rej.non_positive_size and rej.outside_image and rej.bad_index


def test_empty_tables_blind_spells_and_reacquisition() -> None:
    """Empty tables, one drone seeing nothing for a while (longer than lost_frames), then
    seeing again; all drones blind for a few frames."""
    n, vision, calls = record("open", 0, 3.0)
    edited = []
    for t, (det, v, w, dt, alt, att) in enumerate(calls):
        if 5 <= t < 9:
            det = DetectionTable.empty()
        elif 12 <= t < 40:
            det = det.select(np.nonzero(det.drone != 0)[0])
        elif 42 <= t < 47:
            det = det.select(np.nonzero(det.drone != 1)[0])
        edited.append((det, v, w, dt, alt, att))
    _, b = replay(vision, n, edited)
    assert b.active[0].any()


def test_zero_time_step_and_turns() -> None:
    """dt = 0 skips the depth prediction; fast turns move boxes across cameras."""
    n, vision, calls = record("random_obstacles")
    edited = [(d, v, w + (3.0 if t % 4 == 0 else 0.0), 0.0 if t % 7 == 3 else dt, alt, att)
              for t, (d, v, w, dt, alt, att) in enumerate(calls)]  # fmt: skip
    replay(vision, n, edited)


def test_failed_drones_and_reset() -> None:
    n, vision, calls = record("faults")
    a, b = replay(vision, n, calls)
    a.reset(n)
    b.reset(n)
    for tick, (det, v, w, dt, alt, att) in enumerate(calls[:10]):
        a.step(det, v, w, dt, alt, att)
        b.step(det, v, w, dt, alt, att)
        assert_same_maps(a, b, tick)


def test_ranging_matches_reference() -> None:
    n, vision, calls = record("random_obstacles")
    rig = vision.rig
    # Coefficients without a height law for captors: a box cut at the side falls back on the
    # primary measure and is unreliable.
    doc = vision.ranging.model_dump()
    del doc["classes"]["captor"]["laws"]["height"]
    partial = RangingModel.from_dict(doc)
    rangers = [
        vision.ranger,
        Ranger(rig, vision.ranging, position="paper"),
        Ranger(rig, vision.ranging, obstacle_ranging="width", drone_measure="area"),
        Ranger(rig, vision.ranging, drone_measure="height"),
        Ranger(rig, partial),
    ]
    for ranger in rangers:
        for det, _, _, _, alt, att in calls[::4]:
            det = reference.validate_detections(det, rig, n, BoxRejections())
            for altitude, attitude in ((alt, att), (None, att), (alt, None)):
                a = reference_ranging.measure(ranger, det, altitude, attitude)
                b = ranger.measure(det, altitude, attitude)
                for field in ("pos", "dist", "bearing", "radius", "sin_half", "edge_azimuth"):
                    np.testing.assert_allclose(getattr(b, field), getattr(a, field), rtol=1e-9,
                                               atol=1e-9, err_msg=field)  # fmt: skip
                for field in ("reliable", "grounded", "edge_cut"):
                    np.testing.assert_array_equal(getattr(b, field), getattr(a, field))


def test_lsap_takes_scipy_decisions_on_ties() -> None:
    rng = np.random.default_rng(1)
    for trial in range(3000):
        nr, nc = rng.integers(1, 10, size=2)
        if trial % 3 == 0:
            cost = rng.integers(0, 3, size=(nr, nc)).astype(float)
        elif trial % 3 == 1:
            cost = np.where(rng.random((nr, nc)) < 0.5, 1e6, rng.random((nr, nc)))
        else:
            cost = np.where(rng.random((nr, nc)) < 0.3, 1e6, np.round(rng.random((nr, nc)), 1))
        rows, cols = linear_sum_assignment(cost)
        expected = np.full(nr, -1)
        expected[rows] = cols
        np.testing.assert_array_equal(kernels.solve_assignment(cost), expected, err_msg=str(cost))


def test_kernel_constants_agree_with_perception() -> None:
    from vgswarm.compiled import ranging as ranging_kernels
    from vgswarm.perception import synthetic
    from vgswarm.perception.camera import CAMERA_KINDS

    assert set(ranging_kernels.LENS_KINDS) == set(CAMERA_KINDS)
    for name in ("CLASS_CAPTOR", "CLASS_TARGET", "CLASS_OBSTACLE", "N_CLASSES"):
        assert getattr(ranging_kernels, name) == getattr(synthetic, name)
