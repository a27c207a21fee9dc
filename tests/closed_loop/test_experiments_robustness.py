"""Robustness sweep: CSV columns, levels as configs, and perception noise in trial configs."""

import csv
import hashlib
import json

import pytest
import typer
from typer.testing import CliRunner

from vgswarm.errors import ConfigError
from vgswarm.experiments.commands import register
from vgswarm.experiments.robustness import (
    CSV_COLUMNS,
    FACTORS,
    FAULT_CAPTORS,
    level_config,
    run_robustness,
)
from vgswarm.experiments.trial import TrialConfig, run_trial, trial_key
from vgswarm.sim.scenarios import builtin_scenario

LEADING = ["factor", "level", "runs", "success_10s_pct", "success_10s_lo_pct",
           "success_10s_hi_pct", "first_success_10s_pct", "first_success_10s_lo_pct",
           "first_success_10s_hi_pct", "median_success_time_s",
           "median_first_success_time_s"]  # fmt: skip


def test_empty_perception_noise_keeps_the_old_trial_key():
    config = TrialConfig(scenario="open", overrides={"d0": 7})
    payload = {
        "scenario": config.resolve().model_dump(mode="json"),
        "controller": config.controller,
        "perception": config.perception,
        "seed": 5,
    }
    text = json.dumps(payload, sort_keys=True, separators=(",", ":"))
    assert trial_key(config, 5) == hashlib.sha256(text.encode()).hexdigest()[:16]
    noisy = config.model_copy(update={"perception_noise": {"miss_floor": 0.3}})
    assert trial_key(noisy, 5) != trial_key(config, 5)


def test_perception_noise_reaches_the_sensor_and_the_record():
    base = TrialConfig(scenario="open", overrides={"d0": 6, "duration_s": 1.0})
    blind = base.model_copy(update={"perception_noise": {"miss_floor": 1.0}})
    seen = run_trial(base, 1)
    never = run_trial(blind, 1)
    assert json.loads(never["perception_noise"]) == {"miss_floor": 1.0}
    assert json.loads(seen["perception_noise"]) == {}
    assert seen["first_detection_s"] is not None and never["first_detection_s"] is None
    with pytest.raises(ConfigError, match="oracle"):
        blind.model_copy(update={"perception": "oracle"}).check()
    with pytest.raises(ConfigError, match="miss_floor"):
        base.model_copy(update={"perception_noise": {"miss_floor": 2.0}}).check()


def test_levels_map_to_configs():
    nominal = level_config(FACTORS["miss_floor"], 0.01)
    assert nominal.perception_noise == {}  # the default level is the default detector
    assert level_config(FACTORS["edge_sigma_frac"], 0.03) == nominal
    default_latency = builtin_scenario("open").latency_s  # the realism profile's
    assert default_latency in FACTORS["latency_s"].levels
    assert trial_key(level_config(FACTORS["latency_s"], default_latency), 1) == trial_key(
        nominal, 1
    )
    assert trial_key(level_config(FACTORS["latency_s"], 0.0), 1) != trial_key(nominal, 1)
    assert level_config(FACTORS["miss_floor"], 0.4).perception_noise == {"miss_floor": 0.4}
    assert level_config(FACTORS["latency_s"], 0.5).resolve().latency_s == 0.5
    spec = level_config(FACTORS["failed_captors"], 2).resolve()
    assert spec.captors == FAULT_CAPTORS and [f.captor for f in spec.faults] == [0, 1]
    with pytest.raises(ConfigError):
        level_config(FACTORS["failed_captors"], 1.5)


def test_robustness_csv_plot_and_cli(tmp_path):
    latency = builtin_scenario("open").latency_s  # the default level, shared with miss_floor's
    levels = {"miss_floor": [0.01, 0.5], "latency_s": [latency, 0.25], "failed_captors": [1]}
    result = run_robustness(
        tmp_path / "r", seeds=1, levels=levels, factors=list(levels), duration_s=1.0,
        backend="serial", progress=False,
    )  # fmt: skip
    with open(tmp_path / "r" / "robustness.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert list(rows[0])[: len(LEADING)] == LEADING and list(rows[0]) == list(CSV_COLUMNS)
    assert [(r["factor"], r["level"]) for r in rows] == [
        ("miss_floor", "0.01"), ("miss_floor", "0.5"), ("latency_s", f"{latency:g}"),
        ("latency_s", "0.25"), ("failed_captors", "1"),
    ]  # fmt: skip
    assert all(r["runs"] == "1" for r in rows)
    assert 0.0 <= float(rows[0]["success_10s_lo_pct"]) <= float(rows[0]["success_10s_hi_pct"])
    assert result.settings["trials"] == 4  # the two nominal levels share their trial
    assert (tmp_path / "r" / "robustness.png").read_bytes()[:4] == b"\x89PNG"
    assert (tmp_path / "r" / "results.parquet").is_file()
    md = (tmp_path / "r" / "robustness.md").read_text()
    assert md.splitlines()[2].startswith("![")
    assert "| held <= 10 s % (95 % CI) | first <= 10 s % (95 % CI) |" in md
    assert "median held time (s) | median first time (s)" in md and "for 1 s" in md

    app = typer.Typer(add_completion=False, pretty_exceptions_enable=False)
    register(app)
    args = ["robustness", "--out", str(tmp_path / "c"), "--seeds", "1",
            "--factors", "latency_s,nope", "--backend", "serial"]  # fmt: skip
    res = CliRunner().invoke(app, args)
    assert res.exit_code == 2 and "unknown factor 'nope'" in res.output
