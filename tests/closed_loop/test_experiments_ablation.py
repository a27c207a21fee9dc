"""Ablation sweep: levels as configs, a 2-level sweep that runs and resumes, one-line errors."""

import csv
import json

import pyarrow as pa
import pyarrow.parquet as pq
import pytest
import typer
from typer.testing import CliRunner

from vgswarm.errors import ConfigError
from vgswarm.experiments.ablation import (
    CSV_COLUMNS,
    DEPARTURE_LEVELS,
    FACTORS,
    level_config,
    plot_ablation,
    run_ablation,
)
from vgswarm.experiments.commands import register
from vgswarm.experiments.runner import read_trial_file
from vgswarm.experiments.trial import RECORD_SCHEMA, TrialConfig, run_trial, trial_key


def test_levels_map_to_configs():
    nominal = TrialConfig(scenario="open", overrides={"d0": 10.0})
    departures = FACTORS["departures"]
    assert level_config("open", departures, "ours") == nominal
    # a default level is the default itself: the factors share the nominal trials
    assert level_config("open", FACTORS["target_length_m"], 20.0) == nominal
    assert level_config("open", FACTORS["safe_distance_m"], 3.0) == nominal
    spreading = level_config("open", departures, "spreading")
    assert spreading.controller_params == {"departures.spreading": False}
    assert level_config("open", departures, "paper").controller == "vgrn_paper"
    assert level_config("open", departures, "paper_safety").controller == "vgrn_paper_safety"
    added = level_config("open", departures, "paper_safety+spreading")
    assert added.controller == "vgrn_paper_safety"
    assert added.controller_params == {"departures.spreading": True}
    pair = level_config("open", departures, "paper_safety+metre_costs+spreading")
    assert pair.controller_params == {"departures.metre_costs": True, "departures.spreading": True}
    for bad in ("paper_safety+safety_filter", "paper_safety+hazard+hazard", "paper_safety+"):
        with pytest.raises(ConfigError, match="unknown departures level"):
            level_config("open", departures, bad)
    assert level_config("open", FACTORS["safe_distance_m"], 4.0).resolve().safe_distance_m == 4
    lanes = level_config("parallel_lanes", FACTORS["obstacle_length_m"], 1.0)
    assert lanes.overrides == {} and lanes.controller_params == {"field.obstacle_length_m": 1.0}
    assert set(DEPARTURE_LEVELS) >= {"ours", "paper", "neighbours_outside_m", "safety_filter"}
    with pytest.raises(ConfigError, match="unknown departures level 'nope'"):
        level_config("open", departures, "nope")
    with pytest.raises(ConfigError, match="--controller vgrn_paper"):
        level_config("open", FACTORS["neighbour_length_m"], 1.2)
    paper = level_config("open", FACTORS["neighbour_length_m"], 1.2, "vgrn_paper")
    assert paper.controller_params == {"field.neighbour_length_m": 1.2}


def test_controller_params_reach_the_controller_and_the_record(tmp_path):
    base = TrialConfig(scenario="open", overrides={"d0": 6, "duration_s": 0.5})
    assert "controller_params" not in json.dumps(base.model_dump()["overrides"])
    off = base.model_copy(update={"controller_params": {"departures.safety_filter": False}})
    assert trial_key(off, 1) != trial_key(base, 1)
    record = run_trial(off, 1)
    assert json.loads(record["controller_params"]) == {"departures.safety_filter": False}
    # a trial stored before the column existed still reads, as the controller's own params
    old = pa.Table.from_pylist([record], schema=RECORD_SCHEMA).drop_columns(["controller_params"])
    pq.write_table(old, tmp_path / f"{record['trial_key']}.parquet")
    table = read_trial_file(tmp_path / f"{record['trial_key']}.parquet")
    assert table is not None and table.column("controller_params").to_pylist() == ["{}"]
    with pytest.raises(ConfigError, match=r"unknown V-GRN parameter 'field\.nope'"):
        base.model_copy(update={"controller_params": {"field.nope": 1.0}}).check()


def test_two_levels_one_seed_run_and_resume(tmp_path):
    levels = {"target_length_m": [15.0, 20.0]}
    kwargs = dict(seeds=1, factors=["target_length_m"], levels=levels, duration_s=1.0,
                  backend="serial", progress=False)  # fmt: skip
    first = run_ablation(tmp_path / "a", **kwargs)
    assert first.settings["trials"] == 2 and first.settings["trials_run"] == 2
    with open(tmp_path / "a" / "ablation.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert list(rows[0]) == list(CSV_COLUMNS)
    assert [(r["factor"], r["level"], r["runs"]) for r in rows] == [
        ("target_length_m", "15", "1"), ("target_length_m", "20", "1"),
    ]  # fmt: skip
    assert (tmp_path / "a" / "ablation.png").read_bytes()[:4] == b"\x89PNG"
    sweep = json.loads((tmp_path / "a" / "sweep.json").read_text())
    assert {"field.target_length_m": 15.0} in [c["controller_params"] for c in sweep["configs"]]
    again = run_ablation(tmp_path / "a", **kwargs)
    assert again.settings["trials_run"] == 0
    assert again.rows == first.rows
    md = (tmp_path / "a" / "ablation.md").read_text()
    assert md.splitlines()[2].startswith("![") and "`target_length_m`" in md


def _cli(*args):
    app = typer.Typer(add_completion=False, pretty_exceptions_enable=False)
    register(app)
    return CliRunner().invoke(app, list(args))


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--factors", "departures,nope"], "unknown factor 'nope'"),
        (["--levels", "target_length_m=a,b"], "expects numbers"),
        (["--levels", "departures=ours,nope"], "unknown departures level 'nope'"),
        (["--factors", "neighbour_length_m"], "acts only where the neighbours are inside M"),
        (["--factors", "target_length_m", "--levels", "spread_length_m=2"], "not among"),
        (["--levels", "target_length_m=-1"], "positive"),
        (["--scenario", "mars"], "unknown scenario 'mars'"),
        (["--controller", "magic"], "unknown controller 'magic'"),
    ],
)
def test_ablation_cli_refuses_bad_input_in_one_line(args, message, tmp_path):
    res = _cli("ablation", "--out", str(tmp_path / "o"), "--seeds", "1", "--backend", "serial",
               *args)  # fmt: skip
    assert res.exit_code == 2, res.output
    assert message in res.output and len(res.output.strip().splitlines()) == 1
    assert not (tmp_path / "o").exists()


def test_plot_takes_every_run_successful_and_categorical_levels(tmp_path):
    """10 of 10: the Wilson upper bound may fall a rounding error below the rate."""
    row = {c: 0 for c in CSV_COLUMNS} | {
        "factor": "departures", "success_pct": 100.0, "success_lo_pct": 72.2,
        "success_hi_pct": 100.0 - 1e-12, "success_10s_pct": 100.0, "success_10s_lo_pct": 72.2,
        "success_10s_hi_pct": 100.0 - 1e-12, "median_success_time_s": None,
        "runs_with_contact_pct": 0.0, "runs_with_contact_lo_pct": 1e-12,
        "runs_with_contact_hi_pct": 27.8,
    }  # fmt: skip
    rows = [row | {"level": "ours"}, row | {"level": "paper"}]
    plot_ablation(rows, tmp_path / "p.png", "title")
    assert (tmp_path / "p.png").read_bytes()[:4] == b"\x89PNG"
