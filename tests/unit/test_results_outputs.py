"""Output files: atomic writes get ordinary permissions; a reused run directory keeps no stale
outputs of an older run."""

import json
import os
import stat

import pytest

from vgswarm.atomic import write_files_atomically, write_json_atomic
from vgswarm.experiments.runner import run_sweep
from vgswarm.experiments.trial import TrialConfig
from vgswarm.registry import make_controller, make_sensor
from vgswarm.results import stale_outputs, write_run
from vgswarm.sim.engine import run_episode
from vgswarm.sim.scenarios import apply_overrides, builtin_scenario


def _mode(path) -> int:
    return stat.S_IMODE(os.stat(path).st_mode)


@pytest.fixture
def umask():
    """Set the process umask for one test (``umask(0o027)``), restore it after."""
    saved = os.umask(0o022)
    yield os.umask
    os.umask(saved)


@pytest.mark.parametrize("mask", [0o022, 0o027, 0o002])
def test_atomic_writes_get_the_mode_of_an_ordinary_open(tmp_path, umask, mask):
    umask(mask)
    write_json_atomic(tmp_path / "a.json", {"x": 1})
    write_files_atomically(tmp_path, {"b.txt": lambda p: p.write_text("b")})
    with open(tmp_path / "plain.txt", "w") as fh:
        fh.write("reference")
    assert _mode(tmp_path / "a.json") == 0o666 & ~mask == _mode(tmp_path / "plain.txt")
    assert _mode(tmp_path / "b.txt") == 0o666 & ~mask
    assert json.loads((tmp_path / "a.json").read_text()) == {"x": 1}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.json", "b.txt", "plain.txt"]


def test_sweep_json_has_the_mode_of_the_trial_files(tmp_path, umask):
    umask(0o022)
    config = TrialConfig(scenario="open", overrides={"d0": 6.0, "duration_s": 0.5})
    run_sweep([config], [0], tmp_path, backend="serial", progress=False)
    trial = next((tmp_path / "trials").glob("*.parquet"))
    assert _mode(tmp_path / "sweep.json") == 0o644 == _mode(trial)


@pytest.fixture(scope="module")
def episode():
    spec = apply_overrides(builtin_scenario("open"), {"duration_s": 0.5})
    return run_episode(spec, 0, make_controller("vgrn"), make_sensor("oracle", spec))


def test_a_reused_run_directory_loses_the_older_runs_outputs_only(tmp_path, episode):
    out = tmp_path / "run"
    write_run(episode, out, picture=False)
    # outputs of the older run that the new one will not write, and files that are not ours
    recording = out / "older.rrd"
    config = json.loads((out / "config.json").read_text())
    config["replay"] = {"path": str(recording)}
    (out / "config.json").write_text(json.dumps(config))
    for name in ("trajectory.png", "animation.gif", "animation.mp4", "older.rrd", "notes.txt",
                 "unrelated.rrd"):  # fmt: skip
        (out / name).write_bytes(b"old")
    (out / "figures").mkdir()
    assert sorted(stale_outputs(out)) == sorted(
        ["trajectory.parquet", "config.json", "summary.json", "trajectory.png", "animation.gif",
         "animation.mp4", "older.rrd"]
    )  # fmt: skip

    write_run(episode, out, picture=False)
    assert sorted(p.name for p in out.iterdir()) == [
        "config.json", "figures", "notes.txt", "summary.json", "trajectory.parquet",
        "unrelated.rrd",
    ]  # fmt: skip
    assert "replay" not in json.loads((out / "config.json").read_text())


def test_the_new_runs_own_recording_is_kept(tmp_path, episode):
    out = tmp_path / "run"
    recording = out / "episode.rrd"
    out.mkdir()
    recording.write_bytes(b"new")  # `vgswarm run --record` writes it before write_run
    extra = {"replay": {"path": str(recording)}}
    write_run(episode, out, picture=False, extra_config=extra)
    (out / "animation.gif").write_bytes(b"gif")
    recording.write_bytes(b"newer")
    write_run(episode, out, picture=False, extra_config=extra)  # the same recording again
    assert recording.read_bytes() == b"newer" and not (out / "animation.gif").exists()
    write_run(episode, out, picture=False)  # a run without a recording: the old one goes
    assert not recording.exists()
