"""The measured detector model (profile ``cnn``): its statistics, the calibration that fits it
and the comparison of two detectors on recorded flights.

The flights here are short V-GRN episodes whose "CNN" boxes come from the synthetic detector
itself with a known measured model: calibration must recover that model, and a flight it did
not see must then agree with it. The shipped profile's provenance must name the shipped model.
"""

import json

import numpy as np
import pytest
from typer.testing import CliRunner

pytest.importorskip("numba")

from test_perception_synthetic import ALT, make_world
from vgswarm.cli import app
from vgswarm.detector.calibrate import agreement, calibrate_profile, compare, parse_seeds
from vgswarm.detector.flights import (
    episode_world,
    flight_arrays,
    flight_files,
    model_sha256,
    save_flight,
)
from vgswarm.errors import ConfigError
from vgswarm.perception.detector import DEFAULT_MODEL
from vgswarm.perception.synthetic import (
    CNN_PROFILE,
    DetectorConfig,
    DetectorNoise,
    SyntheticDetector,
    scene_from_world,
)
from vgswarm.registry import make_controller, make_sensor
from vgswarm.sim.engine import run_episode
from vgswarm.sim.scenarios import apply_overrides, builtin_scenario

TRUE = DetectorNoise(
    model="cnn", min_box_px=2.0, aspect_bias_frac=0.0, edge_sigma_px=0.4, edge_sigma_frac=0.02,
    edge_bias_px=0.5, edge_bias_frac=0.0, edge_persistence=0.6, recall_max=(0.97, 0.97, 0.99),
    recall_half_px=(5.0, 5.0, 3.0), recall_width_px=(1.0, 1.0, 0.75), miss_persistence=0.5,
    confusion=((0.95, 0.05, 0.0), (0.1, 0.9, 0.0), (0.0, 0.0, 1.0)), false_positive_rate=0.01,
)  # fmt: skip


def _flight(seed: int, d0: float, duration_s: float = 4.0):
    spec = apply_overrides(builtin_scenario("open"),
                           {"realism": "airsim", "d0": d0, "duration_s": duration_s})  # fmt: skip
    episode = run_episode(spec, seed, make_controller("vgrn"), make_sensor("vision", spec))
    size = np.array([spec.captor.size_m] * spec.captors + [spec.target.vehicle.size_m])
    det = SyntheticDetector(config=DetectorConfig(noise=TRUE))
    rng = np.random.default_rng(seed)
    worlds, windows, dets = [], [], []
    for k in range(0, episode.time_s.size - 1):
        world = episode_world(episode, k, size)
        if k in (0, 40):
            det.reset()
        table = det.detect(scene_from_world(world, None, None, det.reach), rng)
        dets.append([(table.camera[table.drone == o], table.cls[table.drone == o],
                      table.box[table.drone == o], np.full(int((table.drone == o).sum()), 0.9))
                     for o in range(spec.captors)])  # fmt: skip
        worlds.append(world)
        windows.append(0 if k < 40 else 1)
    return flight_arrays(seed, worlds, windows, dets)


@pytest.fixture(scope="module")
def flights(tmp_path_factory):
    root = tmp_path_factory.mktemp("flights")
    meta = {"model": "synthetic", "model_sha256": "-", "config": {"test": True}}
    # The unseen flight is long enough for its false positives to be counted to better than a
    # factor of 2 (about 40 expected; 4 s would give 6-13, and a Poisson count of 6 is off by
    # more than that one time in ten).
    for seed, d0, length in ((1, 22.0, 4.0), (2, 30.0, 4.0), (3, 26.0, 12.0)):
        save_flight(root, seed, _flight(seed, d0, length), meta)
    return root


def test_calibration_recovers_a_known_model_and_agrees_on_an_unseen_flight(flights):
    profile = calibrate_profile(flights, [1, 2], progress=False)
    fitted = DetectorNoise(**profile["noise"])
    assert profile["provenance"]["dataset_seeds"] == [1, 2]
    assert fitted.model == "cnn"
    assert abs(fitted.recall_half_px[0] - 5.0) < 0.6
    assert abs(fitted.miss_persistence - 0.5) < 0.2
    assert abs(fitted.edge_persistence - 0.6) < 0.15
    assert abs(fitted.edge_bias_px - 0.5) < 0.2
    assert abs(fitted.confusion[0][1] - 0.05) < 0.03
    assert fitted.false_positive_rate == pytest.approx(0.01, rel=0.5)
    result = compare(flight_files(flights, [3]), fitted, progress=False, repeats=5)
    assert sum(n >= 30 for n in result["n_boxes"]) >= 3
    # Three 4 s flights pin the recall's half point to about 0.5 px (asserted above), which
    # moves recall by up to 0.1 where the logistic is steepest, and misses come in runs: the
    # issue's 0.05 is for full datasets (benchmarks/detector_profile.py agree), 0.1 here.
    assert agreement(result, min_boxes=100, recall_tol=0.1) == [], result
    # the hand-set model does not fit these boxes: the comparison can fail
    ideal = compare(flight_files(flights, [3]), DetectorNoise(), progress=False, repeats=2)
    assert agreement(ideal, min_boxes=100, recall_tol=0.1)


def test_compare_detectors_json_and_calibrate_cli(flights, tmp_path):
    out = tmp_path / "p.json"
    res = CliRunner().invoke(app, ["calibrate-detector", "--data", str(flights), "--seeds",
                                   "1,2", "--out", str(out), "--no-progress"])  # fmt: skip
    assert res.exit_code == 0, res.output
    res = CliRunner().invoke(app, ["compare-detectors", "--data", str(flights), "--seeds", "3",
                                   "--profile", str(out), "--json", "--repeats", "2"])  # fmt: skip
    assert res.exit_code == 0, res.output
    result = json.loads(res.output)
    keys = {"bins_px", "cnn_recall", "synthetic_recall", "n_boxes", "cnn_edge_err_px",
            "synthetic_edge_err_px", "cnn_fp_per_frame", "synthetic_fp_per_frame"}  # fmt: skip
    assert keys <= set(result)
    assert len(result["cnn_recall"]) == len(result["bins_px"]) - 1 == len(result["n_boxes"])


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["compare-detectors", "--data", "{tmp}/none"], "no recorded flights"),
        (["compare-detectors", "--data", "{flights}", "--seeds", "9"], "no flight of seed(s) 9"),
        (["compare-detectors", "--data", "{flights}", "--seeds", "x"], "seeds must look like"),
        (["compare-detectors", "--data", "{flights}", "--profile", "{tmp}/bad.json"],
         "detector profile"),
        (["compare-detectors", "--data", "{flights}", "--profile", "foo"], "unknown detector"),
        (["compare-detectors", "--data", "{flights}", "--repeats", "0"], "--repeats must be"),
        (["calibrate-detector", "--data", "{flights}", "--out", "{tmp}/p.txt"], ".json file"),
        (["calibrate-detector", "--data", "{tmp}/bad", "--out", "{tmp}/p.json"], "cannot read"),
        (["run", "--detector-profile", "{tmp}/bad.json"], "detector profile"),
    ],
)  # fmt: skip
def test_bad_input_is_one_line(flights, tmp_path, args, message):
    (tmp_path / "bad.json").write_text('{"noise": {"recall_max": [2, 0, 0]}}')
    (tmp_path / "bad").mkdir()
    (tmp_path / "bad" / "meta.json").write_text("{not json")
    args = [a.format(tmp=tmp_path, flights=flights) for a in args]
    res = CliRunner().invoke(app, args)
    assert res.exit_code == 2, res.output
    assert message in res.output and len(res.output.strip().splitlines()) == 1, res.output


def test_a_damaged_flight_file_is_a_clear_error(flights, tmp_path):
    import shutil

    shutil.copytree(flights, tmp_path / "f")
    (tmp_path / "f" / "flight_00003.npz").write_bytes(b"garbage")
    with pytest.raises(ConfigError, match="cannot read flight file"):
        compare(flight_files(tmp_path / "f", [3]), TRUE, progress=False)
    assert parse_seeds("1,3-5") == [1, 3, 4, 5]


def _runs(noise: DetectorNoise, frames: int = 3000, distance: float = 18.0):
    """Misses and the left-edge error of one captor seen head-on, output after output."""
    det = SyntheticDetector(config=DetectorConfig(noise=noise))
    scene = scene_from_world(make_world([(0.0, distance, ALT, 0)]), [0])
    truth = SyntheticDetector(config=DetectorConfig(noise=DetectorNoise.none())).detect(scene)
    rng = np.random.default_rng(4)
    seen, err = np.zeros(frames, bool), np.full(frames, np.nan)
    for t in range(frames):
        table = det.detect(scene, rng).select(slice(None))
        hit = table.gt == truth.gt[0]
        seen[t] = hit.any()
        if seen[t]:
            b = table.box[hit][0]
            err[t] = (b[0] - b[2] / 2) - (truth.box[0, 0] - truth.box[0, 2] / 2)
    return seen, err, truth.box[0]


def test_measured_model_statistics():
    # a box with a short side of about 4.4 px: recall from the logistic, misses in runs, and
    # edge errors correlated from one output to the next
    noise = TRUE.model_copy(update={"false_positive_rate": 0.0, "miss_persistence": 0.7,
                                    "confusion": DetectorNoise().confusion})  # fmt: skip
    seen, err, box = _runs(noise)
    short = min(box[2], box[3])
    p = 1 - 0.97 / (1 + np.exp(-(short - 5.0) / 1.0))
    miss = ~seen
    assert miss.mean() == pytest.approx(p, abs=0.05)
    after_miss = miss[1:][miss[:-1]].mean()
    assert after_miss == pytest.approx(p + 0.7 * (1 - p), abs=0.06)
    e = err[np.isfinite(err)] + 0.5  # the bias moves the left edge left by 0.5 px
    assert abs(np.mean(e)) < 0.1
    both = np.isfinite(err[1:]) & np.isfinite(err[:-1])
    lag1 = np.corrcoef(err[1:][both], err[:-1][both])[0, 1]
    assert lag1 == pytest.approx(0.6, abs=0.1)
    # the hand-set model's misses and edge errors are independent from output to output
    seen_i, err_i, _ = _runs(DetectorNoise(false_positive_rate=0.0, miss_floor=0.3,
                                           miss_half_px=0.0))  # fmt: skip
    mi = ~seen_i
    assert mi[1:][mi[:-1]].mean() == pytest.approx(0.3, abs=0.06)
    both = np.isfinite(err_i[1:]) & np.isfinite(err_i[:-1])
    assert abs(np.corrcoef(err_i[1:][both], err_i[:-1][both])[0, 1]) < 0.1


def test_reset_forgets_and_ideal_is_the_default():
    assert DetectorNoise.preset("ideal") == DetectorNoise() == DetectorNoise.preset("default")
    assert DetectorNoise().model == "ideal"
    scene = scene_from_world(make_world([(0.0, 18.0, ALT, 0)]), [0])
    det = SyntheticDetector(config=DetectorConfig(noise=TRUE))
    first = det.detect(scene, np.random.default_rng(1))
    det.detect(scene, np.random.default_rng(2))
    det.reset()
    again = det.detect(scene, np.random.default_rng(1))
    np.testing.assert_array_equal(first.box, again.box)


def test_shipped_profile_names_the_shipped_model():
    data = json.loads(CNN_PROFILE.read_text())
    assert data["provenance"]["model_sha256"] == model_sha256(DEFAULT_MODEL)
    assert data["provenance"]["dataset_seeds"]
    noise = DetectorNoise.preset("cnn")
    assert noise.model == "cnn" and noise != DetectorNoise()
    sensor = make_sensor("vision", builtin_scenario("open"), noise={"profile": "cnn"})
    assert sensor.inner.config.detector.noise == noise
