"""Replay: an episode written as a Rerun recording, headless, and reopened with the SDK."""

import numpy as np
import pytest

pytest.importorskip("rerun")

import rerun as rr

from vgswarm.agent import VgrnController
from vgswarm.baseline import BaselineController
from vgswarm.perception.oracle import OracleSensor
from vgswarm.results import success_series
from vgswarm.sim.collisions import CollisionEvent
from vgswarm.sim.engine import run_episode
from vgswarm.sim.scenarios import apply_overrides, builtin_scenario
from vgswarm.viz.rerun_replay import (
    TESTED_RERUN_MINOR,
    inspect_rrd,
    read_scalars,
    record_episode,
    write_rerun,
)


def _episode(name, controller, **over):
    spec = apply_overrides(builtin_scenario(name), over)
    return run_episode(spec, 0, controller, OracleSensor(spec.sensing_range_m))


@pytest.fixture(scope="module")
def open_episode():
    return _episode("open", VgrnController(), d0=6.0, duration_s=6.0)


def test_record_episode_writes_a_recording_the_sdk_reads_back(open_episode, tmp_path):
    path = tmp_path / "nested" / "episode.rrd"
    meta = record_episode(open_episode, path)
    assert path.is_file() and not list(path.parent.glob("*.partial"))
    assert meta["rerun_sdk"] == rr.__version__ and meta["ticks"] == 121
    info = inspect_rrd(path)
    assert info["recording_id"] == meta["recording_id"] and info["application_id"] == "vgswarm"
    assert info["blueprints"] == 1
    props = info["properties"]
    assert props["rerun_sdk"] == rr.__version__
    assert (props["scenario"], props["seed"], props["controller"]) == ("open", 0, "vgrn")
    rows = info["entities"]
    expected = [
        "world/target",
        "world/target/trail",
        "world/pattern",
        "metrics/entrapment_error_m",
        "metrics/success",
        "fsm/captor_0",
    ]
    for i in range(4):
        expected += [f"world/captors/{i}{part}" for part in ("", "/trail", "/velocity", "/pattern")]
    for entity in expected:
        assert entity in rows, entity
    assert rows["world/captors/2"] >= 121  # a row per tick (+ the static radius)
    assert set(meta["entities"]) <= set(rows) | {"world"}
    # The metric series round-trip exactly.
    series = success_series(open_episode)
    times, err = read_scalars(path, "metrics/entrapment_error_m")
    np.testing.assert_allclose(times, open_episode.time_s, atol=1e-9)
    np.testing.assert_allclose(err, series["entrapment_error"])
    _, success = read_scalars(path, "metrics/success")
    assert success.tolist() == series["sector"].astype(float).tolist() and success[-1] == 1.0
    _, c_p = read_scalars(path, "captors/1/c_p")
    assert (
        np.isfinite(c_p).all() and len(c_p) == np.isfinite(open_episode.extras["c_p"][:, 1]).sum()
    )


def test_pillars_faults_collisions_and_a_controller_without_levels(tmp_path):
    ep = _episode("faults", BaselineController(), duration_s=7.0)
    ep.collisions.append(CollisionEvent(1.0, "captor-captor", 1, 2))  # none happen: add one
    meta = write_rerun(ep, tmp_path / "faults.rrd", trail_s=1.0)
    rows = inspect_rrd(tmp_path / "faults.rrd")["entities"]
    assert "events/collisions" in rows and "world/pattern" in rows
    assert not any(e.endswith("/pattern") and e.startswith("world/captors") for e in rows)
    assert meta["entities"] == sorted(meta["entities"])
    lanes = _episode("parallel_lanes", BaselineController(), duration_s=1.0)
    write_rerun(lanes, tmp_path / "lanes.rrd", patterns=False)
    rows = inspect_rrd(tmp_path / "lanes.rrd")["entities"]
    assert rows["world/obstacles"] == 1 and "world/pattern" not in rows


def test_the_installed_rerun_is_the_pinned_minor_version():
    assert rr.__version__.startswith(TESTED_RERUN_MINOR + "."), (
        "the viz extra pins Rerun's minor version (its file format changes between versions); "
        "retest the replay and update TESTED_RERUN_MINOR when moving it"
    )
