"""Scenario validation of hostile or careless input: non-finite numbers, booleans for numbers,
unsafe names, durations that do not fit the control tick, and files the loader cannot read."""

import json

import pytest
from typer.testing import CliRunner

from vgswarm.cli import app
from vgswarm.config import ScenarioSpec
from vgswarm.errors import ScenarioError
from vgswarm.sim.scenarios import (
    apply_overrides,
    builtin_scenario,
    load_scenario_file,
    scenario_names,
)

runner = CliRunner()


def _one_line_error(res, message):
    assert res.exit_code != 0, res.output
    assert message in res.output, res.output
    assert "Traceback" not in res.output
    assert len(res.output.strip().splitlines()) == 1, res.output


# ----------------------------------------------------------------- non-finite numbers (1, 2)


@pytest.mark.parametrize(
    ("override", "field"),
    [
        ("target.heading_deg=NaN", "target.heading_deg"),
        ("sector_offset_deg=NaN", "sector_offset_deg"),
        ("start_bearing_deg=NaN", "start_bearing_deg"),
        ("start_bearing_deg=-Infinity", "start_bearing_deg"),
        ("target.position=[NaN,0,2]", "target.position.0"),
        ("target.velocity_mps=[Infinity,0,0]", "target.velocity_mps.0"),
        ("d0=Infinity", "d0"),
        ("duration_s=Infinity", "duration_s"),
        ("duration_s=NaN", "duration_s"),
        ("latency_s=Infinity", "latency_s"),
        ("captor.max_speed_mps=Infinity", "captor.max_speed_mps"),
        ("target.vehicle.tau_s=NaN", "target.vehicle.tau_s"),
        ("captors=Infinity", "captors"),
        ('obstacles=[{"kind":"pillar","position":[NaN,1]}]', "obstacles.0.pillar.position.0"),
        ('faults=[{"captor":0,"time_s":Infinity}]', "faults.0.time_s"),
    ],
)
def test_non_finite_numbers_are_rejected_naming_the_field(override, field):
    with pytest.raises(ScenarioError, match=f"{field}: Input should be a finite number"):
        apply_overrides(builtin_scenario("open"), [override])


def test_non_finite_in_scenario_files(tmp_path):
    toml = tmp_path / "nan.toml"
    toml.write_text("[target]\nheading_deg = nan\n")
    with pytest.raises(ScenarioError, match=r"nan\.toml.*target\.heading_deg: .*finite"):
        load_scenario_file(toml)
    yml = tmp_path / "inf.yaml"
    yml.write_text("sector_offset_deg: .inf\n")
    with pytest.raises(ScenarioError, match=r"inf\.yaml.*sector_offset_deg: .*finite"):
        load_scenario_file(yml)


@pytest.mark.parametrize("duration", ["inf", "nan"])
def test_cli_infinite_duration_is_a_one_line_error(tmp_path, duration):
    res = runner.invoke(app, ["run", "--duration", duration, "--out", str(tmp_path / "o")])
    _one_line_error(res, "duration_s: Input should be a finite number")


def test_cli_nan_heading_is_a_one_line_error(tmp_path):
    args = ["run", "--set", "target.heading_deg=NaN", "--out", str(tmp_path / "o")]
    _one_line_error(runner.invoke(app, args), "target.heading_deg")
    assert not (tmp_path / "o").exists()


# ----------------------------------------------------------------- scenario files (3, 4)


@pytest.mark.parametrize(
    ("text", "suffix"),
    [("base: [open]\n", ".yaml"), ("base: {a: 1}\n", ".yaml"), ("base = [\"open\"]\n", ".toml"),
     ("base = 3\n", ".toml")],
)  # fmt: skip
def test_base_that_is_not_a_name(tmp_path, text, suffix):
    path = tmp_path / f"b{suffix}"
    path.write_text(text)
    with pytest.raises(ScenarioError, match=rf"b{suffix}.*base must be the name of a built-in"):
        load_scenario_file(path)


@pytest.mark.parametrize("suffix", [".toml", ".yaml"])
def test_file_not_utf8(tmp_path, suffix):
    path = tmp_path / f"u16{suffix}"
    path.write_bytes("captors = 3\n".encode("utf-16"))  # starts with \xff\xfe
    with pytest.raises(ScenarioError, match=rf"u16{suffix}.*not UTF-8 text"):
        load_scenario_file(path)


def test_utf8_with_bom_is_read(tmp_path):
    path = tmp_path / "bom.toml"
    path.write_bytes(b"\xef\xbb\xbfcaptors = 3\n")
    assert load_scenario_file(path).captors == 3


def test_cli_bad_base_and_encoding_are_one_line_errors(tmp_path):
    yml = tmp_path / "list.yaml"
    yml.write_text("base: [open]\n")
    res = runner.invoke(app, ["run", "--scenario-file", str(yml), "--out", str(tmp_path / "o")])
    _one_line_error(res, "list.yaml")
    raw = tmp_path / "raw.toml"
    raw.write_bytes(b"\xff\xfe\x00\x01garbage")
    res = runner.invoke(app, ["run", "--scenario-file", str(raw), "--out", str(tmp_path / "o")])
    _one_line_error(res, "raw.toml")


def test_file_with_base_is_named_after_its_stem(tmp_path):
    good = tmp_path / "good.toml"
    good.write_text('base = "open"\nd0 = 14\ncaptors = 6\n')
    spec = load_scenario_file(good)
    assert spec.name == "good" and spec.d0 == 14 and spec.captors == 6
    assert spec.duration_s == builtin_scenario("open").duration_s
    named = tmp_path / "named.yaml"
    named.write_text("base: open\nname: mine\n")
    assert load_scenario_file(named).name == "mine"


def test_cli_file_with_base_does_not_write_into_the_builtin_folder(tmp_path, monkeypatch):
    good = tmp_path / "good.toml"
    good.write_text('base = "open"\nd0 = 14\ncaptors = 6\n')
    monkeypatch.chdir(tmp_path)
    args = ["run", "--scenario-file", str(good), "--duration", "0.1", "--perception", "oracle"]
    res = runner.invoke(app, [*args, "--no-progress"])
    assert res.exit_code == 0, res.output
    assert (tmp_path / "runs" / "good-vgrn-seed0").is_dir()
    assert not (tmp_path / "runs" / "open-vgrn-seed0").exists()


def test_file_stem_that_is_not_a_safe_name(tmp_path):
    path = tmp_path / "my scenario.toml"
    path.write_text('base = "open"\n')
    with pytest.raises(ScenarioError, match=r"file name.*set name"):
        load_scenario_file(path)
    path.write_text('base = "open"\nname = "mine"\n')
    assert load_scenario_file(path).name == "mine"


# ----------------------------------------------------------------- durations and rates (5)


@pytest.mark.parametrize("hz", ["1e-3", "0.5", "0", "1001"])
def test_control_rate_bounds(hz):
    with pytest.raises(ScenarioError, match="control_hz"):
        apply_overrides(builtin_scenario("open"), [f"control_hz={hz}", "physics_hz=100"])


@pytest.mark.parametrize("hz", ["0.5", "2001"])
def test_physics_rate_bounds(hz):
    with pytest.raises(ScenarioError, match="physics_hz"):
        apply_overrides(builtin_scenario("open"), [f"physics_hz={hz}", "control_hz=1"])


def test_duration_shorter_than_one_control_tick():
    with pytest.raises(ScenarioError, match=r"duration_s 0\.01 s is shorter than one control tick"):
        apply_overrides(builtin_scenario("open"), {"duration_s": 0.01})
    assert apply_overrides(builtin_scenario("open"), {"duration_s": 0.05}).ticks == 1


def test_cli_duration_shorter_than_a_tick(tmp_path):
    res = runner.invoke(app, ["run", "--duration", "0.01", "--out", str(tmp_path / "o")])
    _one_line_error(res, "shorter than one control tick")


def test_cli_slow_control_rate_is_rejected(tmp_path):
    args = ["run", "--set", "control_hz=1e-3", "--duration", "3", "--out", str(tmp_path / "o")]
    _one_line_error(runner.invoke(app, args), "control_hz")


def test_duration_rounds_to_the_nearest_tick():
    spec = builtin_scenario("open")
    assert apply_overrides(spec, {"duration_s": 3.0}).ticks == 60
    assert apply_overrides(spec, {"duration_s": 3.01}).ticks == 60  # not 61
    assert apply_overrides(spec, {"duration_s": 3.04}).ticks == 61
    assert apply_overrides(spec, {"duration_s": 0.07}).ticks == 1


@pytest.mark.parametrize("hold", ["-0.5", "NaN", "true"])
def test_success_hold_must_be_a_non_negative_number(hold):
    with pytest.raises(ScenarioError, match="success_hold_s: "):
        apply_overrides(builtin_scenario("open"), [f"success_hold_s={hold}"])
    assert builtin_scenario("open").success_hold_s == 1.0  # the default
    assert apply_overrides(builtin_scenario("open"), ["success_hold_s=0"]).success_hold_s == 0


def test_cli_negative_hold_is_a_one_line_error(tmp_path):
    args = ["run", "--set", "success_hold_s=-1", "--out", str(tmp_path / "o")]
    _one_line_error(runner.invoke(app, args), "success_hold_s: Input should be greater than")


def test_duration_too_many_ticks():
    with pytest.raises(ScenarioError, match="at most 1000000 control ticks"):
        apply_overrides(builtin_scenario("open"), {"duration_s": 1e9})


def test_stepper_agrees_with_ticks():
    from vgswarm.sim.stepper import SwarmStepper

    for duration in (0.05, 0.07, 3.01, 3.04, 20.0):
        spec = apply_overrides(builtin_scenario("open"), {"duration_s": duration})
        assert SwarmStepper(spec, sensor=None).ticks == spec.ticks


# ----------------------------------------------------------------- names (6)


@pytest.mark.parametrize(
    "name", ["a/../../x", "../x", ".hidden", "", "a\\b", "a b", "x" * 101, "é", "a\nb"]
)
def test_unsafe_names_are_rejected(name):
    with pytest.raises(ScenarioError, match=r"name: .*letters, digits"):
        apply_overrides(builtin_scenario("open"), {"name": name})


@pytest.mark.parametrize("name", ["open", "my-run_2.v1", "A", "x" * 100, "a..b"])
def test_safe_names_are_accepted(name):
    assert apply_overrides(builtin_scenario("open"), {"name": name}).name == name


def test_cli_unsafe_name(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    args = ["run", "--set", "name=a/../../x", "--duration", "0.1", "--perception", "oracle"]
    _one_line_error(runner.invoke(app, [*args, "--no-progress"]), "name")
    assert not (tmp_path / "runs").exists() and not (tmp_path / "x-vgrn-seed0").exists()


# ----------------------------------------------------------------- booleans for numbers (7)


@pytest.mark.parametrize(
    ("text", "field"),
    [
        ("captors: true\n", "captors"),
        ("d0: false\n", "d0"),
        ("target:\n  position: [true, 0, 2]\n", "target.position.0"),
        ("faults:\n  - {captor: true, time_s: 1}\n", "faults.0.captor"),
        ("obstacles:\n  - {kind: random, count: true}\n", "obstacles.0.random.count"),
    ],
)
def test_booleans_are_not_numbers(tmp_path, text, field):
    path = tmp_path / "b.yaml"
    path.write_text(text)
    with pytest.raises(ScenarioError, match=f"{field}: Input should be a valid (integer|number)"):
        load_scenario_file(path)


def test_booleans_rejected_by_set_and_ints_still_accepted(tmp_path):
    spec = builtin_scenario("open")
    with pytest.raises(ScenarioError, match=r"captors: .*not a boolean"):
        apply_overrides(spec, ["captors=true"])
    assert apply_overrides(spec, ["captors=6"]).captors == 6
    assert apply_overrides(spec, {"captors": 6.0}).captors == 6  # as before: whole floats
    assert apply_overrides(spec, ["d0=7"]).d0 == 7.0  # ints for floats
    path = tmp_path / "ok.toml"
    path.write_text("captors = 5\nd0 = 8\n[target]\nposition = [1, 2, 3]\n")
    assert load_scenario_file(path).target.position == (1.0, 2.0, 3.0)
    path = tmp_path / "ok.yaml"
    path.write_text("captors: 5\nfaults:\n  - {captor: 1, time_s: 2, visible: false}\n")
    assert load_scenario_file(path).faults[0].visible is False


# ----------------------------------------------------------------- nothing else changes


def test_builtin_scenarios_and_defaults_unchanged():
    for name in scenario_names():
        spec = builtin_scenario(name)
        again = ScenarioSpec.model_validate(json.loads(spec.model_dump_json()))
        assert again == spec
    default = ScenarioSpec(name="x")
    assert default.duration_s == 30.0 and default.control_hz == 20.0 and default.captors == 4
    assert builtin_scenario("open").ticks == 400
