"""Threads in the compiled chain: checked, and the same bits for any number of them."""

import itertools
import json
import threading

import numpy as np
import pytest
from typer.testing import CliRunner

from vgswarm.cli import app
from vgswarm.compiled import BlockRunner, check_threads, row_blocks
from vgswarm.errors import ConfigError
from vgswarm.registry import make_controller, make_sensor
from vgswarm.sim.engine import run_episode
from vgswarm.sim.scenarios import apply_overrides, builtin_scenario

runner = CliRunner()


def _swarm(captors: int, duration: float):
    safe = max(4.0, 1.5 * captors / (2 * np.pi))
    over = {"captors": captors, "safe_distance_m": safe, "d0": safe + 8.0,
            "start_spread_deg": 360.0, "duration_s": duration}  # fmt: skip
    return apply_overrides(builtin_scenario("swarm10"), over)


@pytest.mark.parametrize("bad", [0, -2, 1.5, "2", True, None])
def test_threads_must_be_a_whole_number_of_at_least_one(bad):
    with pytest.raises(ConfigError, match="threads must be a whole number >= 1"):
        check_threads(bad)


def test_bad_threads_are_a_one_line_error_everywhere():
    spec = builtin_scenario("open")
    with pytest.raises(ConfigError, match="threads must be a whole number >= 1"):
        make_controller("vgrn", 0)
    with pytest.raises(ConfigError, match="threads must be a whole number >= 1"):
        make_sensor("vision", spec, threads=-1)
    result = runner.invoke(app, ["run", "--threads", "0", "--duration", "0.1"])
    assert result.exit_code == 2
    assert "error: threads must be a whole number >= 1" in result.output
    assert "Traceback" not in result.output


@pytest.mark.parametrize(("n", "threads"), [(0, 2), (1, 4), (7, 2), (16, 2), (30, 3), (100, 8)])
def test_row_blocks_cover_every_row_once_in_order(n, threads):
    blocks = row_blocks(n, threads, 8)
    assert blocks[0][0] == 0 and blocks[-1][1] == n
    assert all(a[1] == b[0] for a, b in itertools.pairwise(blocks))
    assert len(blocks) == min(threads, max(n // 8, 1))
    assert len(blocks) == 1 or min(hi - lo for lo, hi in blocks) >= 8


def test_block_runner_keeps_the_order_and_reraises():
    run = BlockRunner(3, "test")
    names = run.map(lambda k: (k, threading.current_thread().name), [(0,), (1,), (2,)])
    assert [k for k, _ in names] == [0, 1, 2]
    assert names[0][1] == threading.current_thread().name  # the caller takes the first block
    assert all(name.startswith("vgswarm-test") for _, name in names[1:])

    def fail(k):
        if k == 2:
            raise ValueError("block 2")
        return k

    with pytest.raises(ValueError, match="block 2"):
        run.map(fail, [(0,), (1,), (2,)])


def _episode(spec, threads: int):
    return run_episode(
        spec,
        3,
        make_controller("vgrn", threads),
        make_sensor("vision", spec, threads=threads),
    )


def _small_blocks(monkeypatch) -> None:
    """Blocks of 8 rows in every stage (the detector and the map hand out 24 by default)."""
    import vgswarm.compiled.detector as compiled_detector
    import vgswarm.compiled.localmap as compiled_localmap

    monkeypatch.setattr(compiled_detector, "MIN_OBSERVERS_PER_THREAD", 8)
    monkeypatch.setattr(compiled_localmap, "_MIN_ROWS_PER_THREAD", 8)


def test_threads_and_small_buffers_give_the_same_episode_bit_for_bit(monkeypatch):
    import vgswarm.compiled.controller as compiled_controller

    spec = _swarm(24, 2.0)  # 24 drones: three blocks of 8 with 3 threads
    one = _episode(spec, 1)
    _small_blocks(monkeypatch)
    assert one.state.max() > 0  # the drones did more than stand still
    for threads in (2, 3):
        many = _episode(spec, threads)
        np.testing.assert_array_equal(many.position, one.position)
        np.testing.assert_array_equal(many.state, one.state)
    # a buffer for one row at a time: every row is its own fill / log / finish pass
    monkeypatch.setattr(compiled_controller, "ROWS_BUFFER_ENTRIES", 1)
    small = _episode(spec, 2)
    np.testing.assert_array_equal(small.position, one.position)
    np.testing.assert_array_equal(small.state, one.state)


def test_run_records_the_threads(tmp_path):
    out = tmp_path / "run"
    result = runner.invoke(
        app, ["run", "--threads", "2", "--duration", "0.5", "--out", str(out), "--no-progress"]
    )
    assert result.exit_code == 0, result.output
    config = json.loads((out / "config.json").read_text())
    assert config["threads"] == 2


@pytest.mark.parametrize("lens", ["equidistant", "pinhole"])
def test_detector_threads_give_the_same_table_on_crowded_scenes(lens, monkeypatch):
    from test_compiled_detector import random_scene
    from vgswarm.perception.camera import CameraModel, CameraRig
    from vgswarm.perception.synthetic import SyntheticDetector

    _small_blocks(monkeypatch)
    rig = CameraRig(CameraModel(lens))
    one, three = (SyntheticDetector(rig, threads=t) for t in (1, 3))
    rng = np.random.default_rng(5)
    n_cut = 0
    for k in range(6):
        # 40 observers in 3 blocks, bodies and pillars all round: many boxes cut by the border
        scene = random_scene(rng, n=40, b=12, p=6)
        rng_a, rng_b = np.random.default_rng(k), np.random.default_rng(k)
        a, b = one.detect(scene, rng_a), three.detect(scene, rng_b)
        for name in ("drone", "camera", "cls", "gt", "box"):
            np.testing.assert_array_equal(getattr(b, name), getattr(a, name), err_msg=name)
        assert rng_b.bit_generator.state == rng_a.bit_generator.state
        assert len(np.unique(a.drone)) > 30
        edges = np.concatenate([a.box[:, :2] - a.box[:, 2:] / 2, a.box[:, :2] + a.box[:, 2:] / 2],
                               axis=1)  # fmt: skip
        n_cut += int(np.sum(np.isclose(edges[:, 0], 0.0) | np.isclose(edges[:, 2], 640.0)))
    assert n_cut > 50  # the blocks' outlines were merged, not only their boxes
