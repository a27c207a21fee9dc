"""Bad input to `render`, `dataset`, `train-detector` and `eval-detector` is one line and exit
2, before work."""

import pytest
from typer.testing import CliRunner

from vgswarm.cli import app


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["render", "--drones", "9"], "no captor 9; 'open' has captors 0-3"),
        (["render", "--drones", "4"], "no captor 4"),  # the target is not a captor
        (["render", "--drones", "-1"], "no captor -1"),
        (["render", "--drones", "x"], "comma-separated captor indices"),
        (["render", "--time", "inf"], "--time must be a finite"),
        (["render", "--time", "nan"], "--time must be a finite"),
        (["render", "--seed", "-1"], "--seed must be a non-negative"),
        (["render", "--out", "/proc/x"], "cannot be written"),
        (["dataset", "--seed", "-1"], "--seed must be a non-negative"),
        (["eval-detector", "--limit", "0"], "--limit must be at least 1"),
        (["eval-detector", "--limit", "-1"], "--limit must be at least 1"),
        (["eval-detector", "--threads", "0"], "--threads must be at least 1"),
        (["train-detector", "--run", ""], "--run must not be empty"),
        (["train-detector", "--export", " "], "--export must not be empty"),
    ],
)
def test_bad_input_is_one_line(args, message, tmp_path):
    if "--out" not in args and args[0] in ("render", "dataset"):
        args = [*args, "--out", str(tmp_path / "o")]
    res = CliRunner().invoke(app, args)
    assert res.exit_code == 2, res.output
    assert message in res.output and len(res.output.strip().splitlines()) == 1
    assert not (tmp_path / "o").exists() or not any((tmp_path / "o").iterdir())


def test_an_output_that_is_a_file_is_refused(tmp_path):
    afile = tmp_path / "afile"
    afile.write_text("")
    res = CliRunner().invoke(app, ["render", "--out", str(afile)])
    assert res.exit_code == 2 and "cannot be written" in res.output


def test_a_model_that_is_no_onnx_file_is_one_line(tmp_path):
    pytest.importorskip("onnxruntime")
    bad = tmp_path / "bad.onnx"
    bad.write_text("{}")
    res = CliRunner().invoke(app, ["eval-detector", "--model", str(bad), "--data", str(tmp_path)])
    assert res.exit_code == 2
    assert "cannot load the detector model" in res.output and "Traceback" not in res.output
    assert len(res.output.strip().splitlines()) == 1
