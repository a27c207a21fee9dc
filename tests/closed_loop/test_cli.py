import json
import sys

import pyarrow.parquet as pq
import pytest
from typer.testing import CliRunner

from vgswarm import cli
from vgswarm.cli import app
from vgswarm.grn.pattern import PatternParams
from vgswarm.results import load_trajectory

runner = CliRunner()


def _invoke(*args):
    return runner.invoke(app, list(args))


def test_run_writes_every_promised_file(tmp_path):
    out = tmp_path / "run"
    res = _invoke(
        "run",
        "--scenario",
        "open",
        "--seed",
        "0",
        "--duration",
        "3",
        "--out",
        str(out),
        "--json",
        "--controller",
        "baseline",
    )
    assert res.exit_code == 0, res.output
    summary = json.loads(res.stdout)
    for key in (
        "scenario",
        "seed",
        "duration_s",
        "collisions",
        "final_distances_m",
        "success_time_s",
        "first_success_time_s",
        "pattern_success_time_s",
        "pattern_first_success_time_s",
    ):
        assert key in summary
    assert summary["duration_s"] == pytest.approx(3.0)
    assert {p.name for p in out.iterdir()} == {
        "trajectory.parquet",
        "config.json",
        "summary.json",
        "trajectory.png",
    }
    config = json.loads((out / "config.json").read_text())
    assert config["seed"] == 0 and config["scenario"]["duration_s"] == 3.0
    traj = load_trajectory(out / "trajectory.parquet")
    assert traj["position"].shape == (61, 5, 3)
    assert set(pq.read_table(out / "trajectory.parquet").column_names) >= {
        "time_s",
        "x",
        "y",
        "z",
        "vx",
        "vy",
        "vz",
        "state",
        "state_name",
    }
    assert (out / "trajectory.png").read_bytes()[:4] == b"\x89PNG"


def test_set_overrides_reach_the_config(tmp_path):
    res = _invoke(
        "run",
        "--scenario",
        "open",
        "--set",
        "d0=14",
        "--set",
        "captors=6",
        "--duration",
        "1",
        "--out",
        str(tmp_path),
        "--json",
    )
    assert res.exit_code == 0, res.output
    config = json.loads((tmp_path / "config.json").read_text())
    assert config["scenario"]["d0"] == 14 and config["scenario"]["captors"] == 6


def test_controller_params_reach_the_controller_and_the_config(tmp_path):
    res = _invoke("run", "--controller", "vgrn_paper_safety", "--param",
                  "departures.spreading=true", "--duration", "0.5", "--out", str(tmp_path),
                  "--json")  # fmt: skip
    assert res.exit_code == 0, res.output
    config = json.loads((tmp_path / "config.json").read_text())
    assert config["controller_params"] == {"departures.spreading": "true"}
    assert json.loads(res.stdout)["controller"] == "vgrn_paper_safety"


def test_scenarios_lists_descriptions():
    res = _invoke("scenarios")
    assert res.exit_code == 0 and "parallel_lanes" in res.stdout and "Table 1" in res.stdout


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--scenario", "mars"], "unknown scenario 'mars'"),
        (["--set", "bogus=1"], "unknown scenario key 'bogus'"),
        (["--set", "captor.max_speed_mps=-3"], "greater than 0"),
        (["--duration", "0"], "duration_s"),
        (["--controller", "magic"], "unknown controller 'magic'"),
        (["--param", "field.nope=1"], "unknown V-GRN parameter 'field.nope'"),
        (["--param", "departures.spreading=maybe"], "expected true or false"),
        (["--param", "target_length_m"], "--param expects KEY=VALUE"),
        (["--controller", "baseline", "--param", "field.theta=0.4"], "not 'baseline'"),
        (["--scenario-file", "/nonexistent.toml"], "does not exist"),
        (["--out", "/proc/forbidden"], "cannot be written"),
        (["--seed", "-1"], "non-negative"),
    ],
)
def test_bad_input_is_one_line_error(args, message, tmp_path):
    if "--out" not in args:
        args = [*args, "--out", str(tmp_path / "o")]
    res = _invoke("run", *args)
    assert res.exit_code != 0
    assert message in res.output
    assert "Traceback" not in res.output
    assert len(res.output.strip().splitlines()) == 1


def test_malformed_scenario_file(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("captors = [")
    res = _invoke("run", "--scenario-file", str(bad), "--out", str(tmp_path / "o"))
    assert res.exit_code == 2 and "not valid toml" in res.output


def test_interrupted_run_writes_nothing(tmp_path, monkeypatch):
    import vgswarm.sim.engine as engine

    def boom(*a, **k):
        raise KeyboardInterrupt

    monkeypatch.setattr(engine, "run_episode", boom)
    out = tmp_path / "o"
    res = _invoke("run", "--out", str(out))
    assert res.exit_code == 130 and "no results were written" in res.output
    assert not any(p for p in out.iterdir() if not p.name.startswith("."))


def test_figures_command_draws_the_gallery(tmp_path):
    res = _invoke("figures", "--out", str(tmp_path))
    assert res.exit_code == 0, res.output
    assert (tmp_path / "vgrn_fields.png").read_bytes()[:4] == b"\x89PNG"
    lanes = next(line for line in res.stdout.splitlines() if line.startswith("parallel lanes"))
    # the lane ellipse reaches the stretch limit ahead and behind (1.3 with a 1 m limit)
    stretch = PatternParams().max_stretch_m
    assert float(lanes.rsplit("=", 1)[1]) >= round((3.0 + stretch - 0.1) / 3.0, 2)


def test_default_perception_is_vision_and_vgrn(tmp_path):
    res = _invoke("run", "--duration", "1", "--out", str(tmp_path), "--json")
    assert res.exit_code == 0, res.output
    summary = json.loads(res.stdout)
    assert summary["perception"] == "vision" and summary["controller"] == "vgrn"


def test_calibrate_then_fly_with_the_file(tmp_path):
    path = tmp_path / "ranging.json"
    res = _invoke("calibrate", "--out", str(path))
    assert res.exit_code == 0, res.output
    assert json.loads(path.read_text())["camera_model"] == "equidistant"
    res = _invoke(
        "run", "--duration", "1", "--ranging", str(path), "--out", str(tmp_path / "r"), "--json"
    )
    assert res.exit_code == 0, res.output
    saved = json.loads((tmp_path / "r" / "config.json").read_text())["perception_config"]
    assert saved["ranging_path"] == str(path) and saved["camera_model"] == "equidistant"


def test_another_lens_is_calibrated_and_flown(tmp_path):
    path = tmp_path / "pinhole.json"
    res = _invoke("calibrate", "--camera-model", "pinhole", "--out", str(path))
    assert res.exit_code == 0 and "--camera-model pinhole" in res.output
    fly = ["run", "--duration", "1", "--ranging", str(path), "--out", str(tmp_path / "r")]
    res = _invoke(*fly)
    assert res.exit_code == 2 and "vgswarm run --camera-model pinhole" in res.output
    res = _invoke(*fly, "--camera-model", "pinhole", "--json")
    assert res.exit_code == 0, res.output
    saved = json.loads((tmp_path / "r" / "config.json").read_text())["perception_config"]
    assert saved["camera_model"] == "pinhole"
    res = _invoke("run", "--camera-model", "pinhole", "--perception", "oracle", *fly[1:3])
    assert res.exit_code == 2 and "applies to --perception vision" in res.output


def test_eval_ranging_json_meets_the_target(tmp_path):
    res = _invoke("eval-ranging", "--out", str(tmp_path), "--json")
    assert res.exit_code == 0, res.output
    summary = json.loads(res.stdout)
    assert summary["mean_rel_error_within_10m_pct"] <= 5.0
    assert "p95_rel_error_within_10m_pct" in summary
    assert {p.name for p in tmp_path.iterdir()} >= {"ranging_error.csv", "ranging_error.png"}


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["run", "--ranging", "/nonexistent.json"], "not found"),
        (["run", "--perception", "oracle", "--ranging", "x.json"], "not the oracle"),
        (["calibrate", "--noise", "bogus"], "unknown detector noise preset"),
        (["calibrate", "--camera-model", "fisheye"], "unknown camera model"),
        (["calibrate", "--seed", "-1"], "--seed must be a non-negative integer"),
        (["eval-ranging", "--seed", "-1"], "--seed must be a non-negative integer"),
    ],
)
def test_perception_bad_input(args, message, tmp_path):
    res = _invoke(*args, "--out", str(tmp_path / "o"))
    assert res.exit_code != 0 and message in res.output and "Traceback" not in res.output


def test_run_records_a_rerun_file(tmp_path):
    pytest.importorskip("rerun")
    rrd = tmp_path / "episode.rrd"
    res = _invoke(
        "run",
        "--duration",
        "1",
        "--perception",
        "oracle",
        "--out",
        str(tmp_path),
        "--record",
        str(rrd),
        "--json",
    )
    assert res.exit_code == 0, res.output
    assert rrd.stat().st_size > 0
    replay = json.loads((tmp_path / "config.json").read_text())["replay"]
    assert replay["rerun_sdk"].startswith("0.41")
    bad = _invoke("run", "--duration", "1", "--out", str(tmp_path), "--record", "x.txt")
    assert bad.exit_code != 0 and ".rrd" in bad.output


def test_stage_timing_is_found_through_sensor_wrappers():
    # rendered perception keeps per-stage timing; `vgswarm run` must find it under the range gate
    from vgswarm.cli import _stage_timing
    from vgswarm.perception.gate import RangeGatedSensor

    class Timed:
        name = "timed"

        def timing_summary(self):
            return {"render_ms": 1.5, "ticks": 2.0}

    assert _stage_timing(RangeGatedSensor(Timed(), 10.0)) == {"render_ms": 1.5, "ticks": 2.0}
    assert _stage_timing(RangeGatedSensor(object(), 10.0)) is None


def test_a_wrong_ranging_file_is_one_line(tmp_path):
    bad = tmp_path / "r.json"
    bad.write_text('{"alpha": "x"}')
    res = _invoke("run", "--ranging", str(bad), "--duration", "1", "--out", str(tmp_path / "o"))
    assert res.exit_code == 2 and "not a valid ranging model" in res.output
    assert len(res.output.strip().splitlines()) == 1 and "errors.pydantic.dev" not in res.output


def test_record_is_checked_before_the_episode_runs(tmp_path, monkeypatch):
    import vgswarm.sim.engine as engine

    def never(*a, **k):
        raise AssertionError("the episode ran")

    monkeypatch.setattr(engine, "run_episode", never)
    res = _invoke("run", "--record", "/proc/x.rrd", "--out", str(tmp_path / "o"))
    assert res.exit_code == 2 and "cannot be written" in res.output
    monkeypatch.setattr(cli.importlib.util, "find_spec", lambda name: None)
    res = _invoke("run", "--record", str(tmp_path / "x.rrd"), "--out", str(tmp_path / "o"))
    assert res.exit_code == 2 and "needs the viz extra" in res.output


def test_a_missing_extra_is_named_not_a_traceback(monkeypatch, capsys):
    import vgswarm.detector.evaluate as evaluate

    def no_runtime(*a, **k):
        raise ModuleNotFoundError("No module named 'onnxruntime'", name="onnxruntime")

    monkeypatch.setattr(evaluate, "evaluate", no_runtime)
    monkeypatch.setattr(sys, "argv", ["vgswarm", "eval-detector", "--data", "nowhere"])
    with pytest.raises(SystemExit) as stop:
        cli.main()
    assert stop.value.code == 2
    err = capsys.readouterr().err.strip()
    assert err == (
        "error: this command needs 'onnxruntime', from the vision extra: "
        "pip install 'vgswarm[vision]'"
    )
    # a module no extra provides is a bug, not a missing extra: it is not disguised
    assert cli.missing_extra_message(ModuleNotFoundError("x", name="vgswarm.nothing")) is None


def test_the_gallery_panels_share_the_colour_bar_scale(tmp_path, monkeypatch):
    from matplotlib.collections import QuadMesh
    from matplotlib.figure import Figure

    from vgswarm.viz.field import field_gallery

    seen = []
    monkeypatch.setattr(Figure, "savefig", lambda fig, path, **kw: seen.append(fig))
    field_gallery(tmp_path / "g.png")
    panels = seen[0].axes[:4]  # the fifth axes is the colour bar
    meshes = [c for ax in panels for c in ax.collections if isinstance(c, QuadMesh)]
    assert len(meshes) == 4
    assert len({m.get_clim() for m in meshes}) == 1
