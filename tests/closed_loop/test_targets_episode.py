"""A two-target episode through the whole chain: deterministic, every target moves by its own
behaviour, and the run's files, picture and animation hold both targets."""

import json

import numpy as np
import pyarrow.parquet as pq
import pytest
from typer.testing import CliRunner

from vgswarm.cli import app
from vgswarm.registry import make_controller, make_sensor
from vgswarm.results import write_run
from vgswarm.sim.engine import run_episode
from vgswarm.sim.scenarios import apply_overrides, builtin_scenario
from vgswarm.viz.animate import animate_run


def _moving_two_targets():
    """two_targets, 2 s, the targets flying towards each other from the start."""
    spec = builtin_scenario("two_targets")
    targets = [t.model_dump(mode="json") | {"start_hold_s": 0.0} for t in spec.all_targets]
    return apply_overrides(spec, {"duration_s": 2.0, "targets": targets})


@pytest.fixture(scope="module")
def episode():
    spec = _moving_two_targets()
    return run_episode(spec, 3, make_controller("vgrn"), make_sensor("vision", spec))


def test_two_targets_run_the_same_bits_twice(episode):
    spec = episode.spec
    again = run_episode(spec, 3, make_controller("vgrn"), make_sensor("vision", spec))
    np.testing.assert_array_equal(again.position, episode.position)
    np.testing.assert_array_equal(again.state, episode.state)
    assert episode.n_captors == 8 and episode.n_targets == 2
    np.testing.assert_array_equal(episode.kind, [0] * 8 + [1] * 2)


def test_each_target_flies_its_own_waypoints(episode):
    start, end = episode.position[0, 8:, :2], episode.position[-1, 8:, :2]
    np.testing.assert_allclose(start, [[-15.0, 0.0], [15.0, 0.0]])
    moved = end[:, 0] - start[:, 0]
    assert moved[0] > 0.3 and moved[1] < -0.3  # towards each other, at up to 0.5 m/s
    assert np.abs(moved).max() <= 0.5 * 2.0 + 1e-6
    # each block of captors sees only its own target (30 m apart, 20 m sensing range)
    assert (episode.state[-1] != 1).all()  # none is still searching


def test_the_run_files_hold_every_target(episode, tmp_path):
    summary = write_run(episode, tmp_path)
    assert summary["targets"] == 2 and len(summary["per_target"]) == 2
    on_disk = json.loads((tmp_path / "summary.json").read_text())
    assert [t["target"] for t in on_disk["per_target"]] == [0, 1]
    config = json.loads((tmp_path / "config.json").read_text())
    assert len(config["scenario"]["targets"]) == 2 and "target" not in config["scenario"]
    kinds = pq.read_table(tmp_path / "trajectory.parquet").column("kind").to_pylist()
    assert kinds[:10].count("target") == 2
    assert (tmp_path / "trajectory.png").stat().st_size > 10_000
    gif = animate_run(tmp_path, every=10)
    assert gif.stat().st_size > 0


def test_the_scenario_is_listed():
    result = CliRunner().invoke(app, ["scenarios"])
    assert result.exit_code == 0 and "two_targets" in result.stdout


def test_the_learning_environment_refuses_several_targets():
    from vgswarm.errors import ScenarioError
    from vgswarm.rl import parallel_env

    with pytest.raises(ScenarioError, match="2 targets"):
        parallel_env("two_targets")
