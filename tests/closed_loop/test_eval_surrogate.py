"""`vgswarm eval-surrogate`: rendered frames + CNN against the synthetic detector + profile."""

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from vgswarm.cli import app
from vgswarm.detector.surrogate import ARMS, arm_summary, verdict

pytest.importorskip("moderngl")
pytest.importorskip("onnxruntime")


def test_the_verdict_compares_rates_by_their_intervals_and_medians_within_half_a_second():
    nan = np.nan
    a = arm_summary(np.array([5.0, 6.0, 7.0, nan, 6.5, 6.0, 5.5, 6.2, 6.1, 5.9]))
    b = arm_summary(np.array([5.2, 6.3, 7.1, 6.6, nan, 6.1, 5.4, 6.0, nan, 6.3]))
    assert a["successes"] == 9 and a["runs"] == 10 and a["median_success_s"] == 6.0
    assert verdict(a, b) == (True, [])
    slow = arm_summary(np.array([7.0, 7.5, 8.0, nan, 7.2, 6.9, 7.4, 7.1, 7.3, 7.0]))
    ok, why = verdict(a, slow)
    assert not ok and "median success times" in why[0]
    rare = arm_summary(np.array([6.0, nan, nan, nan, nan, nan, nan, nan, nan, nan]))
    ok, why = verdict(a, rare)
    assert not ok and all("outside" in r for r in why) and len(why) == 2


def test_eval_surrogate_flies_both_arms_and_resumes(tmp_path):
    out = tmp_path / "s"
    args = ["eval-surrogate", "--out", str(out), "--seeds", "1", "--duration", "0.1",
            "--backend", "serial", "--no-progress"]  # fmt: skip
    runner = CliRunner()
    first = runner.invoke(app, args)
    assert first.exit_code == 0, first.output
    report = json.loads((out / "surrogate.json").read_text())
    assert set(report["arms"]) == set(ARMS) and report["trials_run"] == 2
    assert all(report["arms"][a]["runs"] == 1 for a in ARMS)
    assert "rendered_cnn" in (out / "surrogate.md").read_text()
    again = runner.invoke(app, args)
    assert again.exit_code == 0, again.output
    assert json.loads((out / "surrogate.json").read_text())["trials_run"] == 0


def test_a_bad_profile_is_one_line(tmp_path):
    result = CliRunner().invoke(app, ["eval-surrogate", "--out", str(tmp_path / "s"),
                                      "--profile", "nope", "--seeds", "1"])  # fmt: skip
    assert result.exit_code == 2 and "Traceback" not in result.output
    assert "profile" in result.output and not (tmp_path / "s").exists()
