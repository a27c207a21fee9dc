"""Choosing the kernels: validated everywhere, recorded with results, refused without Numba."""

import json

import numpy as np
import pytest
from typer.testing import CliRunner

import vgswarm.compiled as compiled
from vgswarm.cli import app
from vgswarm.errors import ConfigError
from vgswarm.experiments.trial import TrialConfig, trial_key
from vgswarm.registry import make_controller, make_sensor
from vgswarm.sim.scenarios import builtin_scenario

runner = CliRunner()


def test_unknown_kernels_are_refused_by_name():
    spec = builtin_scenario("open")
    with pytest.raises(ConfigError, match="unknown kernels 'gpu'; known: numpy, compiled"):
        make_controller("vgrn", "gpu")
    with pytest.raises(ConfigError, match="unknown kernels"):
        make_sensor("vision", spec, kernels="gpu")
    with pytest.raises(ConfigError, match="unknown kernels"):
        TrialConfig(kernels="numpy").model_copy(update={"kernels": "gpu"}).check()


def test_compiled_without_numba_names_the_extra(monkeypatch):
    monkeypatch.setattr(compiled, "compiled_available", lambda: False)
    with pytest.raises(ConfigError, match=r"pip install 'vgswarm\[fast\]'"):
        make_controller("vgrn", "compiled")
    result = runner.invoke(app, ["run", "--kernels", "compiled", "--duration", "0.1"])
    assert result.exit_code == 2
    assert "error: kernels 'compiled' needs numba, from the fast extra" in result.output
    assert "Traceback" not in result.output


def test_trial_keys_of_numpy_runs_are_unchanged_and_compiled_runs_differ():
    # the key of the default trial before the option existed
    assert trial_key(TrialConfig(), 0) == "ef83d8f00e4c740a"
    assert trial_key(TrialConfig(kernels="compiled"), 0) != trial_key(TrialConfig(), 0)


def test_run_records_the_kernels(tmp_path):
    pytest.importorskip("numba")
    out = tmp_path / "run"
    result = runner.invoke(
        app, ["run", "--kernels", "compiled", "--duration", "0.5", "--out", str(out),
              "--no-progress"],
    )  # fmt: skip
    assert result.exit_code == 0, result.output
    assert json.loads((out / "config.json").read_text())["kernels"] == "compiled"


@pytest.mark.parametrize(
    ("command", "table"),
    [
        (["table1", "--runs", "1", "--distances", "6", "--duration", "1"], "table1.csv"),
        (["robustness", "--seeds", "1", "--factors", "latency_s", "--duration", "1"],
         "robustness.csv"),
        (["suite", "--seeds", "1", "--scenarios", "open", "--duration", "1"], "suite.csv"),
    ],
)  # fmt: skip
def test_sweeps_run_their_trials_compiled(tmp_path, command, table):
    pytest.importorskip("numba")
    out = tmp_path / "sweep"
    result = runner.invoke(
        app, [*command, "--kernels", "compiled", "--out", str(out), "--backend", "serial",
              "--no-progress"],
    )  # fmt: skip
    assert result.exit_code == 0, result.output
    sweep = json.loads((out / "sweep.json").read_text())
    assert {c["kernels"] for c in sweep["configs"]} == {"compiled"}
    assert sweep["kernels"] == "compiled"  # the experiment's settings
    assert len((out / table).read_text().splitlines()) >= 2  # the rows found their trials


def test_learning_environments_take_the_kernels():
    pytest.importorskip("numba")
    pytest.importorskip("pettingzoo")
    from vgswarm.rl import VgrnPolicy, parallel_env, rollout
    from vgswarm.sim.scenarios import apply_overrides

    spec = apply_overrides(builtin_scenario("open"), {"d0": 6.0, "duration_s": 3.0})
    runs = {}
    for k in ("numpy", "compiled"):
        env, policy = parallel_env(spec, kernels=k), VgrnPolicy(kernels=k)
        runs[k] = rollout(env, policy, seed=0)
        assert env.stepper.kernels == k and policy.controller.kernels == k
    np.testing.assert_allclose(
        runs["compiled"].episode.position, runs["numpy"].episode.position, atol=1e-9
    )
    with pytest.raises(ConfigError, match="unknown kernels"):
        VgrnPolicy(kernels="gpu")


def test_first_compile_is_announced_once_before_the_work(tmp_path, monkeypatch):
    pytest.importorskip("numba")
    compiled.warm_up()  # every kernel, from the cache or compiled now
    assert not compiled.first_compile_pending()
    from vgswarm.compiled import detector

    # the detector's route for large scenes (NumPy arctan2 between its kernels) included
    big_route = (
        detector.prepare_samples,
        detector.project_candidates,
        detector.trim_boxes,
        detector.keep_boxes,
    )
    assert all(kernel.signatures for kernel in big_route)
    calls = []
    monkeypatch.setattr(compiled, "first_compile_pending", lambda: True)
    monkeypatch.setattr(compiled, "warm_up", lambda: calls.append("warm"))
    result = runner.invoke(
        app, ["run", "--kernels", "compiled", "--duration", "0.2", "--out", str(tmp_path / "r"),
              "--no-progress"],
    )  # fmt: skip
    assert result.exit_code == 0, result.output
    assert "compiling the kernels once" in result.output and calls == ["warm"]
    result = runner.invoke(
        app, ["table1", "--runs", "1", "--distances", "6", "--duration", "0.2", "--kernels",
              "compiled", "--backend", "serial", "--out", str(tmp_path / "t")],
    )  # fmt: skip
    assert result.exit_code == 0, result.output
    assert calls == ["warm", "warm"]
