"""`vgswarm animate`: a GIF from a short run, and clear errors."""

import shutil
from pathlib import Path

import pytest
import typer
from PIL import Image
from typer.testing import CliRunner

from vgswarm.errors import ConfigError
from vgswarm.experiments.commands import register
from vgswarm.registry import make_controller, make_sensor
from vgswarm.results import write_run
from vgswarm.sim.engine import run_episode
from vgswarm.sim.scenarios import apply_overrides, builtin_scenario
from vgswarm.viz.animate import animate_run, pattern_contours


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    """A 1 s run among pillars (21 control ticks), written as `vgswarm run` does."""
    spec = apply_overrides(builtin_scenario("parallel_lanes"), {"duration_s": 1.0})
    ep = run_episode(spec, 0, make_controller("vgrn"), make_sensor("oracle", spec))
    out = tmp_path_factory.mktemp("run")
    write_run(ep, out, picture=False)
    return out


def test_gif_from_a_short_run(run_dir, tmp_path):
    out = animate_run(run_dir, tmp_path / "a.gif", fps=5, every=4)
    with Image.open(out) as gif:
        assert gif.format == "GIF"
        assert gif.n_frames == 6  # ticks 0, 4, 8, 12, 16 and the last one, 20
        assert gif.info["duration"] == 200 and gif.info["loop"] == 0
        assert gif.size[0] > 300 and gif.size[0] == gif.size[1]
    assert not list(tmp_path.glob(".*partial*"))


def test_default_output_and_real_time_frames(run_dir):
    out = animate_run(run_dir)  # 10 fps, 20 Hz control -> every 2nd tick
    assert out == run_dir / "animation.gif"
    with Image.open(out) as gif:
        assert gif.n_frames == 11


def test_pattern_contours_follow_the_target():
    import numpy as np

    xy = np.array([[0.0, 0.0], [0.01, 0.0], [5.0, 0.0]])
    contours = pattern_contours(xy, np.zeros((0, 4)), 3.0)
    assert contours.shape[0] == 3
    radius = np.linalg.norm(contours - xy[:, None], axis=-1)
    assert np.allclose(radius[[0, 2]], 3.0, atol=0.05)
    np.testing.assert_allclose(contours[1], contours[0])  # same cell: computed once


def test_errors(run_dir, tmp_path, monkeypatch):
    with pytest.raises(ConfigError, match="does not exist"):
        animate_run(tmp_path / "nope")
    with pytest.raises(ConfigError, match=r"missing config\.json, trajectory\.parquet"):
        animate_run(tmp_path)
    with pytest.raises(ConfigError, match=r"use \.gif or \.mp4"):
        animate_run(run_dir, tmp_path / "a.avi")
    with pytest.raises(ConfigError, match="every"):
        animate_run(run_dir, tmp_path / "a.gif", every=0)
    # the missing input is named as the run, not as the (default) output folder inside it
    with pytest.raises(ConfigError, match=r"run directory .* does not exist"):
        animate_run(tmp_path / "nope", None)
    with pytest.raises(ConfigError, match="cannot be written"):
        animate_run(run_dir, Path("/proc/a.gif"))
    odd = tmp_path / "odd"
    shutil.copytree(run_dir, odd)
    (odd / "config.json").write_text("[1]")
    with pytest.raises(ConfigError, match="does not hold a run's config"):
        animate_run(odd, tmp_path / "b.gif")
    monkeypatch.setattr(shutil, "which", lambda name: None)
    with pytest.raises(ConfigError, match="MP4 needs ffmpeg"):
        animate_run(run_dir, tmp_path / "a.mp4")


def test_cli_animate(run_dir, tmp_path):
    app = typer.Typer(add_completion=False, pretty_exceptions_enable=False)
    register(app)
    out = tmp_path / "cli.gif"
    res = CliRunner().invoke(app, ["animate", str(run_dir), "--out", str(out), "--every", "10"])
    assert res.exit_code == 0, res.output
    assert out.read_bytes()[:4] == b"GIF8"
    bad = CliRunner().invoke(app, ["animate", str(tmp_path / "missing")])
    assert bad.exit_code != 0 and len(bad.output.strip().splitlines()) == 1
    assert "does not exist" in bad.output


@pytest.mark.skipif(shutil.which("ffmpeg") is None, reason="ffmpeg not installed")
def test_mp4_with_ffmpeg(run_dir, tmp_path):
    out = animate_run(run_dir, tmp_path / "a.mp4", every=5)
    assert out.stat().st_size > 1000 and out.read_bytes()[4:8] == b"ftyp"
