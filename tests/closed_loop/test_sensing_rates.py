"""Camera and detector rates: the detector's outputs at its own rate, from the newest camera
frame (the world as it was then), the local maps coasting on odometry in between."""

import numpy as np
import pytest

from vgswarm.errors import ScenarioError
from vgswarm.registry import make_controller, make_sensor
from vgswarm.sim.engine import run_episode
from vgswarm.sim.scenarios import apply_overrides, builtin_scenario, validate_scenario


def _recording(sensor):
    """The sensor with every ``sense`` world and every ``coast`` tick recorded."""
    log = {"worlds": [], "coasts": [], "targets": []}
    sense, coast = sensor.sense, sensor.coast

    def recording_sense(world, *args):
        log["worlds"].append(world)
        p = sense(world, *args)
        log["targets"].append(("sense", p.targets.copy(), p.target_mask.copy()))
        return p

    def recording_coast(time_s, *args):
        log["coasts"].append(time_s)
        p = coast(time_s, *args)
        log["targets"].append(("coast", p.targets.copy(), p.target_mask.copy()))
        return p

    sensor.sense, sensor.coast = recording_sense, recording_coast
    return log


def _fly(overrides):
    spec = apply_overrides(builtin_scenario("open"),
                           {"realism": "ideal", "duration_s": 4.0, **overrides})  # fmt: skip
    sensor = make_sensor("vision", spec)
    log = _recording(sensor)
    ep = run_episode(spec, 0, make_controller("vgrn"), sensor)
    return spec, ep, log


def test_a_slow_detector_senses_at_its_rate_and_the_maps_coast_between():
    spec, ep, log = _fly({"detector_hz": 5.0})
    ticks = spec.ticks
    assert len(log["worlds"]) == pytest.approx(ticks / 4, abs=1)
    assert len(log["worlds"]) + len(log["coasts"]) == ticks
    # between two outputs the target moves in each captor's map by the captor's own motion
    moved = [
        np.abs(a[1] - b[1])[a[2] & b[2]].max()
        for a, b in zip(log["targets"], log["targets"][1:], strict=False)
        if b[0] == "coast" and (a[2] & b[2]).any()
    ]
    assert moved and max(moved) > 0.01
    assert ep.position.shape[0] == ticks + 1


def test_camera_frames_show_the_world_when_they_were_taken():
    spec, ep, log = _fly({"camera_hz": 7.0})
    dt = spec.control_dt
    times = np.array([w.time_s for w in log["worlds"]])
    # one detection per camera frame, of the world when the frame was shot
    frames = np.unique(np.floor(np.arange(spec.ticks) * dt * 7.0 + 1e-9)) / 7.0
    np.testing.assert_allclose(times, frames, atol=1e-9)
    assert len(log["worlds"]) + len(log["coasts"]) == spec.ticks
    # the frame's bodies lie between the recorded states of the ticks around it
    for w in log["worlds"][1:]:
        at = w.time_s / dt
        a = int(np.floor(at + 1e-9))
        f = at - a
        expected = ep.position[a] + f * (ep.position[min(a + 1, len(ep.position) - 1)]
                                         - ep.position[a])  # fmt: skip
        np.testing.assert_allclose(w.position, expected, atol=1e-9)


def test_a_detector_faster_than_its_camera_is_refused():
    spec = builtin_scenario("open")
    with pytest.raises(ScenarioError, match="detector_hz"):
        validate_scenario(
            {**spec.model_dump(mode="json"), "camera_hz": 10.0, "detector_hz": 15.0}, "test"
        )
