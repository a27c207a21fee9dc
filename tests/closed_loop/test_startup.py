"""Start-up of the compiled chain: announced once before the work, recorded with results; the
removed ``--kernels`` option is refused with a one-line error."""

import json

import pytest
from typer.testing import CliRunner

import vgswarm.startup as startup
from vgswarm.cli import app
from vgswarm.experiments.trial import TrialConfig, trial_key

runner = CliRunner()


def test_trial_keys_are_pinned():
    # The key of the default trial. It changes only with the scenario schema (the realism
    # parts, for example; then success_hold_s, whose records hold held success): sweeps written
    # before such a change then start afresh.
    assert trial_key(TrialConfig(), 0) == "5147eeb3a2615ce3"


def test_a_trial_config_naming_kernels_is_refused():
    with pytest.raises(ValueError, match="kernels"):
        TrialConfig(kernels="compiled")


def test_the_kernels_option_is_gone():
    result = runner.invoke(app, ["run", "--kernels", "compiled", "--duration", "0.1"])
    assert result.exit_code == 2
    assert "No such option" in result.output and "Traceback" not in result.output


def test_run_records_the_numba_version(tmp_path):
    from importlib.metadata import version

    out = tmp_path / "run"
    result = runner.invoke(app, ["run", "--duration", "0.3", "--out", str(out), "--no-progress"])
    assert result.exit_code == 0, result.output
    config = json.loads((out / "config.json").read_text())
    assert config["numba"] == version("numba") and "kernels" not in config


def test_first_compile_is_announced_once_before_the_work(tmp_path, monkeypatch):
    startup.warm_up()  # every kernel, from the cache or compiled now
    assert not startup.first_compile_pending()
    calls = []
    monkeypatch.setattr(startup, "first_compile_pending", lambda: True)
    monkeypatch.setattr(startup, "warm_up", lambda: calls.append("warm"))
    result = runner.invoke(
        app, ["run", "--duration", "0.2", "--out", str(tmp_path / "r"), "--no-progress"]
    )
    assert result.exit_code == 0, result.output
    assert "compiling the kernels once" in result.output and calls == ["warm"]
    result = runner.invoke(
        app, ["table1", "--runs", "1", "--distances", "6", "--duration", "0.2",
              "--backend", "serial", "--out", str(tmp_path / "t")],
    )  # fmt: skip
    assert result.exit_code == 0, result.output
    assert calls == ["warm", "warm"]


def test_a_partly_filled_cache_still_counts_as_a_first_compile(tmp_path, monkeypatch):
    """A first run interrupted while compiling leaves some kernels cached: the next run must
    still compile them all first, not stop mid-episode for the one it lacks."""
    import importlib

    for name in startup.TICK_KERNELS:  # the names are the kernels' own (the list cannot rot)
        module, function = name.split(".")
        kernel = getattr(importlib.import_module(f"vgswarm.compiled.{module}"), function)
        assert hasattr(kernel, "overloads"), name
    monkeypatch.setattr(startup, "cache_dir", lambda: str(tmp_path))
    assert startup.first_compile_pending()
    folder = tmp_path / "compiled_abc"
    folder.mkdir()
    for name in startup.TICK_KERNELS[:-1]:
        (folder / f"{name}-10.py311.nbi").write_bytes(b"")
    assert startup.first_compile_pending()
    (folder / f"{startup.TICK_KERNELS[-1]}-10.py311.nbi").write_bytes(b"")
    assert not startup.first_compile_pending()
