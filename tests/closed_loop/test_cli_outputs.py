"""The CLI explains itself: both success criteria, what `collisions` counts, start-up apart from
the real-time factor, `--out` alike in every command, `--help` with choices, `-h`, `--version`."""

import json
import re

import pytest
import typer
from typer.testing import CliRunner

import vgswarm
from vgswarm import cli
from vgswarm.cli import app
from vgswarm.metrics import outcome_text
from vgswarm.sim.scenarios import load_scenario_file, scenario_names

runner = CliRunner()
QUICK = ["--duration", "1", "--perception", "oracle", "--no-progress"]


def _one_line_error(res, message: str) -> None:
    assert res.exit_code == 2, res.output
    assert message in res.output, res.output
    assert "Traceback" not in res.output and len(res.output.strip().splitlines()) == 1


def test_outcome_names_both_criteria():
    lanes = {"success_time_s": None, "pattern_success_time_s": 13.2}
    assert outcome_text(lanes) == "ring: not entrapped, pattern: entrapped at 13.20 s"
    both = {"success_time_s": 4.2, "pattern_success_time_s": 4.15}
    assert outcome_text(both) == "ring: entrapped at 4.20 s, pattern: entrapped at 4.15 s"
    held = {"success_time_s": 5.1, "first_success_time_s": 4.2,
            "pattern_success_time_s": None, "pattern_first_success_time_s": 4.15}  # fmt: skip
    assert outcome_text(held) == (
        "ring: entrapped at 5.10 s (first at 4.20 s), pattern: reached at 4.15 s, not held"
    )


def test_run_line_and_summary_explain_themselves(tmp_path, monkeypatch):
    from matplotlib.figure import Figure

    titles = []
    real_savefig = Figure.savefig

    def savefig(fig, *args, **kwargs):
        titles.extend(ax.get_title() for ax in fig.axes)
        return real_savefig(fig, *args, **kwargs)

    monkeypatch.setattr(Figure, "savefig", savefig)
    out = tmp_path / "a" / "b" / "run"  # parent folders are created
    res = runner.invoke(app, ["run", *QUICK, "--out", str(out)])
    assert res.exit_code == 0, res.output
    line = res.stdout.strip()
    assert re.search(r"ring: (not entrapped|entrapped at [\d.]+ s), pattern: ", line), line
    assert "captor collisions" in line and "start-up" in line
    assert any("ring: " in t and "pattern: " in t for t in titles), titles
    summary = json.loads((out / "summary.json").read_text())
    assert summary["collisions_counted"] == ["captor-captor", "captor-target", "captor-obstacle"]
    assert summary["collisions"] == sum(
        summary["collisions_by_kind"][k] for k in summary["collisions_counted"]
    )
    # the real-time factor is over the ticks after start-up (set-up and the first tick)
    assert 0 < summary["startup_s"] < summary["wall_s"]
    # (both times are rounded to the millisecond in summary.json)
    simulated, steady_s = summary["duration_s"] - 0.05, summary["wall_s"] - summary["startup_s"]
    low, high = simulated / (steady_s + 0.001), simulated / max(steady_s - 0.001, 1e-6)
    assert low * 0.99 <= summary["realtime_factor"] <= high * 1.01
    # the same ticks over the whole wall time, start-up included, run slower
    assert summary["realtime_factor"] >= simulated / (summary["wall_s"] + 0.001)


def test_a_pillar_on_the_target_is_refused(tmp_path):
    pillar = '[{"kind": "pillar", "position": [0, 0], "radius_m": 0.5}]'
    out = tmp_path / "o"
    res = runner.invoke(app, ["run", *QUICK, "--set", f"obstacles={pillar}", "--out", str(out)])
    _one_line_error(res, "the target starts inside the pillar at (0, 0) m")
    assert not out.exists()  # a failed run leaves no empty folder


@pytest.mark.parametrize("suffix", [".yaml", ".toml"])
def test_yaml_and_toml_read_alike(tmp_path, suffix):
    twice = "captors: 3\ncaptors: 5\n" if suffix == ".yaml" else "captors = 3\ncaptors = 5\n"
    path = tmp_path / f"twice{suffix}"
    path.write_text(twice)
    res = runner.invoke(app, ["run", "--scenario-file", str(path), "--out", str(tmp_path / "o")])
    _one_line_error(res, f"is not valid {suffix[1:]}")
    nested = tmp_path / f"nested{suffix}"
    nested.write_text(
        "captor:\n  radius_m: 0.2\n  radius_m: 0.3\n"
        if suffix == ".yaml"
        else "[captor]\nradius_m = 0.2\nradius_m = 0.3\n"
    )
    with pytest.raises(vgswarm.errors.ScenarioError, match="not valid"):
        load_scenario_file(nested)
    empty = tmp_path / f"empty{suffix}"
    empty.write_text("# nothing set yet\n")
    spec = load_scenario_file(empty)
    assert spec.name == "empty" and spec.captors == 4  # the defaults, in both formats


def test_a_duplicate_yaml_key_is_named_with_its_line(tmp_path):
    path = tmp_path / "d.yaml"
    path.write_text("d0: 6\ncaptors: 3\nd0: 8\n")
    with pytest.raises(vgswarm.errors.ScenarioError, match=r"duplicate key 'd0' \(line 3"):
        load_scenario_file(path)
    merged = tmp_path / "m.yaml"  # a key merged in with << may still be overridden
    merged.write_text("captor: &fast {max_speed_mps: 4.0, radius_m: 0.2}\n"
                      "target:\n  vehicle:\n    <<: *fast\n    max_speed_mps: 2.0\n")  # fmt: skip
    assert load_scenario_file(merged).target.vehicle.max_speed_mps == 2.0


OUT_COMMANDS = [
    ["run", *QUICK],
    ["figures"],
    ["eval-ranging"],
    ["table1", "--runs", "1", "--distances", "6", "--duration", "0.5", "--backend", "serial"],
    ["suite", "--seeds", "1", "--scenarios", "open", "--duration", "0.5", "--backend", "serial"],
    ["robustness", "--seeds", "1", "--factors", "latency_s", "--backend", "serial"],
    ["calibrate"],
    ["render"],
    ["dataset"],
]


@pytest.mark.parametrize("args", OUT_COMMANDS, ids=lambda a: a[0])
def test_out_is_checked_alike_in_every_command(args, tmp_path):
    res = runner.invoke(app, [*args, "--out", ""])
    _one_line_error(res, "--out must not be empty")
    a_file = tmp_path / "taken"
    a_file.write_text("")
    res = runner.invoke(app, [*args, "--out", str(a_file / "sub")])
    _one_line_error(res, "cannot be created: ")
    assert "is a file, not a folder" in res.output
    if args[0] != "calibrate":  # calibrate writes a file: a file there is replaced
        res = runner.invoke(app, [*args, "--out", str(a_file)])
        _one_line_error(res, "cannot be written: it is a file, not a folder")


def test_file_outputs_refuse_a_folder_and_make_their_parents(tmp_path):
    res = runner.invoke(app, ["calibrate", "--out", str(tmp_path)])
    _one_line_error(res, "is a folder; give a file name")
    res = runner.invoke(app, ["run", *QUICK, "--out", str(tmp_path / "r")])
    assert res.exit_code == 0, res.output
    gif = tmp_path / "new" / "folder" / "a.gif"
    res = runner.invoke(app, ["animate", str(tmp_path / "r"), "--out", str(gif), "--every", "10"])
    assert res.exit_code == 0, res.output
    assert gif.read_bytes()[:4] == b"GIF8"
    assert "frame" in res.stderr  # a progress bar of the frames
    res = runner.invoke(app, ["animate", str(tmp_path / "r"), "--out", ""])
    _one_line_error(res, "--out must not be empty")


def test_a_missing_extra_leaves_no_empty_folder(tmp_path, monkeypatch):
    from vgswarm.errors import ConfigError
    from vgswarm.experiments import runner as sweep_runner

    monkeypatch.setattr(cli.importlib.util, "find_spec", lambda name: None)
    out = tmp_path / "deep" / "run"
    res = runner.invoke(app, ["run", *QUICK, "--out", str(out), "--record", str(out / "x.rrd")])
    _one_line_error(res, "needs the viz extra")
    assert not (tmp_path / "deep").exists()

    def no_dask():
        raise ConfigError("backend 'dask' needs dask.distributed")

    monkeypatch.setattr(sweep_runner, "_distributed", no_dask)
    for args in (["table1", "--runs", "1", "--distances", "6"],
                 ["robustness", "--seeds", "1", "--factors", "latency_s"]):  # fmt: skip
        out = tmp_path / "sweeps" / args[0]
        res = runner.invoke(app, [*args, "--backend", "dask", "--out", str(out)])
        _one_line_error(res, "needs dask.distributed")
        assert not (tmp_path / "sweeps").exists()


def test_figures_default_to_runs_not_docs():
    command = typer.main.get_command(app).commands["figures"]
    out = next(p for p in command.params if p.name == "out")
    assert str(out.default) == "runs/figures"


def _help(*args: str) -> str:
    res = runner.invoke(app, [*args], env={"COLUMNS": "200"})
    assert res.exit_code == 0, res.output
    return " ".join(res.stdout.replace("│", " ").split())  # the panel's borders away


def test_help_lists_choices_defaults_and_flags():
    text = _help("run", "-h")
    for name in [*scenario_names(), "vgrn", "baseline", "vision", "oracle", "rendered"]:
        assert name in text
    assert "Default: open." in text and "Default: vgrn." in text
    assert "Default: vision." in text
    assert "<bool>" not in text  # flags are flags
    assert "-h" in text and "--json" in text
    for command in ("table1", "suite", "robustness", "animate", "scenarios", "figures"):
        assert "<bool>" not in _help(command, "--help")
    text = _help("table1", "-h")
    assert "rendered" in text and "baseline" in text
    assert "[default: runs/figures]" in _help("figures", "-h")
    assert "--version" in _help("--help")


def test_version():
    res = runner.invoke(app, ["--version"])
    assert res.exit_code == 0 and res.stdout.strip() == f"vgswarm {vgswarm.__version__}"


def test_robustness_and_suite_print_readable_tables(tmp_path):
    res = runner.invoke(app, ["robustness", "--seeds", "1", "--factors", "latency_s",
                              "--duration", "0.5", "--backend", "serial", "--no-progress",
                              "--out", str(tmp_path / "r")])  # fmt: skip
    assert res.exit_code == 0, res.output
    lines = res.stdout.splitlines()
    assert lines[0].split()[:3] == ["factor", "level", "runs"] and "," not in lines[1]
    assert "episodes of 0.5 s end before the 10 s horizon" in " ".join(res.stdout.split())
    res = runner.invoke(app, ["suite", "--seeds", "1", "--scenarios", "open", "--duration",
                              "0.5", "--backend", "serial", "--no-progress",
                              "--out", str(tmp_path / "s")])  # fmt: skip
    assert res.exit_code == 0, res.output
    head = res.stdout.splitlines()[0].split()
    assert head[:9] == ["scenario", "method", "runs", "ring", "held", "%", "ring", "first", "%"]
    assert "pattern" in head
    # the paired comparison follows, against V-GRN + vision
    assert "McNemar p" in res.stdout and "Wilcoxon p" in res.stdout
