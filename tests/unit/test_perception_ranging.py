"""Optical expansion, the power-law fit, coefficients files, the depth filter, positions."""

import dataclasses
import json

import numpy as np
import pytest

from reference.ranging import DepthKalman
from test_perception_synthetic import ALT, make_world
from vgswarm.perception.camera import CameraModel, CameraRig
from vgswarm.perception.ranging import (
    PowerLaw,
    Ranger,
    RangingModel,
    RangingModelError,
    box_rays,
    calibrate,
    default_ranging_path,
    fit_power_law,
    generate_default_ranging,
    optical_expansion_depth,
)
from vgswarm.perception.synthetic import (
    CLASS_OBSTACLE,
    DetectorConfig,
    DetectorNoise,
    SyntheticDetector,
    scene_from_world,
)


def test_optical_expansion_exact_on_noiseless_data() -> None:
    # A flat face of width 0.5 m seen by a pinhole: image size exactly f * 0.5 / Z.
    f, z_i = 184.75, np.array([12.0, 7.0, 3.0])
    step = np.array([2.0, 1.5, 0.5])  # own motion towards the object
    w_i, w_j = f * 0.5 / z_i, f * 0.5 / (z_i - step)
    np.testing.assert_allclose(optical_expansion_depth(w_i, w_j, step, "width"), z_i)
    np.testing.assert_allclose(optical_expansion_depth(w_i**2, w_j**2, step, "area"), z_i)
    # Moving away works the same way (negative displacement).
    np.testing.assert_allclose(optical_expansion_depth(w_j, w_i, -step, "width"), z_i - step)


def test_optical_expansion_on_synthetic_boxes() -> None:
    det = SyntheticDetector(config=DetectorConfig(noise=DetectorNoise.none()))
    model = det.rig.model
    sizes = []
    for d in (10.0, 7.0):
        table = det.detect(scene_from_world(make_world([(0.0, d, ALT, 0)]), [0]))
        sizes.append(box_rays(table.box, model)["w_eq"][0])
    # Chord-based widths make a drone's width exactly inversely proportional to distance.
    assert optical_expansion_depth(sizes[0], sizes[1], 3.0, "width") == pytest.approx(10.0, 1e-9)


def test_fit_power_law_recovers_coefficients() -> None:
    a = np.geomspace(10, 5000, 50)
    law = fit_power_law(a, 60.0 * a**-0.5)
    assert law.alpha == pytest.approx(60.0) and law.beta == pytest.approx(-0.5)
    np.testing.assert_allclose(law(a), 60.0 * a**-0.5)
    noisy = 60.0 * a**-0.5 * np.exp(np.random.default_rng(0).normal(0, 0.02, a.size))
    noisy[7] *= 3.0  # one wild label is trimmed
    assert fit_power_law(a, noisy).beta == pytest.approx(-0.5, abs=0.02)
    with pytest.raises(ValueError, match="at least 3"):
        fit_power_law([1.0, 2.0], [1.0, 0.5])
    with pytest.raises(ValueError, match="not negative"):
        fit_power_law(a, a)


def test_calibrated_beta_close_to_theory() -> None:
    exact = calibrate("pinhole", noise=DetectorNoise.none()).model
    for name in ("captor", "target"):
        assert exact.classes[name].laws["area"].beta == pytest.approx(-0.5, abs=0.01)
        assert exact.classes[name].laws["width"].beta == pytest.approx(-1.0, abs=0.015)
    assert exact.classes["obstacle"].laws["width"].beta == pytest.approx(-1.0, abs=0.01)
    noisy = calibrate("equidistant", seed=3).model
    assert noisy.classes["captor"].laws["area"].beta == pytest.approx(-0.5, abs=0.03)
    assert noisy.classes["captor"].laws["width"].beta == pytest.approx(-1.0, abs=0.04)


def test_default_coefficients_regenerate(tmp_path) -> None:
    out = tmp_path / "ranging.json"
    doc = generate_default_ranging(out)
    shipped = json.loads(default_ranging_path().read_text())
    assert json.loads(out.read_text()) == doc
    assert shipped.keys() == doc.keys() and shipped["models"].keys() == doc["models"].keys()
    for kind, model in doc["models"].items():
        for name, cls in model["classes"].items():
            for measure, law in cls["laws"].items():
                ref = shipped["models"][kind]["classes"][name]["laws"][measure]
                assert law["alpha"] == pytest.approx(ref["alpha"], rel=1e-9), (kind, name)
                assert law["beta"] == pytest.approx(ref["beta"], rel=1e-9), (kind, name)


def test_ranging_model_file_round_trip_and_errors(tmp_path) -> None:
    model = RangingModel.default()
    path = model.save(tmp_path / "sub" / "coef.json")
    assert RangingModel.load(path) == model
    with pytest.raises(RangingModelError, match="not found"):
        RangingModel.load(tmp_path / "missing.json")
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(RangingModelError, match="not valid JSON"):
        RangingModel.load(bad)
    data = model.model_dump(mode="json")
    del data["classes"]["target"]
    bad.write_text(json.dumps(data))
    with pytest.raises(RangingModelError, match="missing classes"):
        RangingModel.load(bad)
    data = model.model_dump(mode="json")
    data["classes"]["captor"]["laws"]["area"]["beta"] = 0.3
    bad.write_text(json.dumps(data))
    with pytest.raises(RangingModelError, match="beta"):
        RangingModel.load(bad)
    with pytest.raises(RangingModelError, match="calibrated for"):
        model.check_camera(CameraModel("pinhole"))
    with pytest.raises(RangingModelError, match="no shipped"):
        RangingModel.default("fisheye")
    assert PowerLaw(alpha=2.0, beta=-1.0)(4.0) == pytest.approx(0.5)


def test_kalman_filter_reduces_error_on_noisy_sequence() -> None:
    rng = np.random.default_rng(0)
    n_tracks, frames, dt = 200, 40, 0.05
    truth = np.linspace(3.0, 14.0, n_tracks)
    kf = DepthKalman.zeros((n_tracks,))
    raw_err, kf_err = [], []
    for f in range(frames):
        z = truth * (1 + 0.06 * rng.standard_normal(n_tracks))
        r = (0.06 * z) ** 2
        if f == 0:
            kf.start(np.ones(n_tracks, bool), z, r, v_sigma=2.0)
        else:
            kf.predict(dt, accel_sigma=3.0)
            kf.update(z, r, np.ones(n_tracks, bool))
        if f >= 20:
            raw_err.append(z - truth)
            kf_err.append(kf.d - truth)
    rms_raw, rms_kf = np.sqrt(np.mean(np.square(raw_err))), np.sqrt(np.mean(np.square(kf_err)))
    assert rms_kf < 0.5 * rms_raw
    assert np.all(kf.sigma > 0)
    # Masked filters do not move; an approaching object is followed without lag build-up.
    kf2 = DepthKalman.zeros((1,))
    kf2.start(np.array([True]), np.array([10.0]), np.array([0.01]), 2.0)
    kf2.update(np.array([50.0]), np.array([0.01]), np.array([False]))
    assert kf2.d[0] == 10.0
    for f in range(1, 60):
        kf2.predict(dt, 3.0)
        kf2.update(np.array([10.0 - 2.0 * f * dt]), np.array([0.04]), np.array([True]))
    assert kf2.d[0] == pytest.approx(10.0 - 2.0 * 59 * dt, abs=0.1)
    assert kf2.v[0] == pytest.approx(-2.0, abs=0.3)


@pytest.mark.parametrize("position", ["camera", "paper"])
def test_ranger_positions_from_exact_boxes(position: str) -> None:
    kind = "sine" if position == "paper" else "equidistant"
    rig = CameraRig(CameraModel(kind))
    det = SyntheticDetector(rig, DetectorConfig(noise=DetectorNoise.none()))
    ranger = Ranger(rig, RangingModel.default(kind), position=position)
    bearings = np.deg2rad(np.arange(0, 360, 30))
    bodies = [(6 * np.sin(b), 6 * np.cos(b), ALT, 0) for b in bearings[::2]]
    bodies += [(9 * np.sin(b), 9 * np.cos(b), ALT, 1) for b in bearings[1::2]]
    world = make_world(bodies, [(-2.0, -12.0, 0.5, 8.0)])
    table = det.detect(scene_from_world(world, [0]))
    meas = ranger.measure(table, np.array([ALT]))
    truth_bodies = world.position - world.position[0]
    drones = table.cls != CLASS_OBSTACLE
    err = np.linalg.norm(meas.pos[drones] - truth_bodies[table.gt[drones]], axis=1)
    rel = err / np.linalg.norm(truth_bodies[table.gt[drones]], axis=1)
    assert rel.max() < 0.03
    obs = ~drones
    assert obs.any()
    np.testing.assert_allclose(meas.pos[obs], [[-2.0, -12.0, 0.0]] * obs.sum(), atol=0.25)
    np.testing.assert_allclose(meas.radius[obs], 0.5, atol=0.03)
    assert np.all(meas.reliable[drones])


@pytest.mark.parametrize("position", ["camera", "paper"])
def test_tilted_cameras_are_derotated_by_the_attitude_estimate(position: str) -> None:
    """A captor rolled 20 deg and pitched -15 deg (braking hard) ranges what its body-fixed
    cameras see as well as a level one once its AHRS's roll and pitch de-rotate the rays;
    taken for level, the same boxes put the drones metres off and the pillar off its place."""
    rig = CameraRig()
    det = SyntheticDetector(rig, DetectorConfig(noise=DetectorNoise.none()))
    ranger = Ranger(rig, RangingModel.default(), position=position)
    bearings = np.deg2rad(np.arange(0, 360, 30))
    bodies = [(6 * np.sin(b), 6 * np.cos(b), ALT, 0) for b in bearings[::2]]
    bodies += [(9 * np.sin(b), 9 * np.cos(b), ALT, 1) for b in bearings[1::2]]
    level_world = make_world(bodies, [(-2.0, -12.0, 0.5, 8.0)])
    attitude = np.deg2rad([[20.0, -15.0]])
    tilt = np.zeros((level_world.position.shape[0], 2))
    tilt[0] = attitude[0]
    world = dataclasses.replace(level_world, tilt=tilt)
    table = det.detect(scene_from_world(world, [0]))
    truth = world.position - world.position[0]
    drones = table.cls != CLASS_OBSTACLE
    assert drones.sum() >= 10 and (~drones).any()

    def errors(meas):
        whole = drones & meas.reliable  # boxes the border cuts are not ranged by their size
        err = np.linalg.norm(meas.pos[whole] - truth[table.gt[whole]], axis=1)
        pillar = np.linalg.norm(meas.pos[~drones, :2] - [-2.0, -12.0], axis=1)
        return err / np.linalg.norm(truth[table.gt[whole]], axis=1), pillar

    rel, pillar = errors(ranger.measure(table, np.array([ALT]), attitude))
    assert rel.size >= 10
    assert rel.max() < (0.03 if position == "camera" else 0.12)
    assert pillar.max() < 0.5
    rel_level, pillar_level = errors(ranger.measure(table, np.array([ALT])))
    assert rel_level.max() > 0.2 and pillar_level.max() > 2.0
