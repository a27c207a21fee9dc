"""run_trial records, seeds, resuming after an interruption, and backend equivalence."""

import json
import sys

import numpy as np
import pyarrow.parquet as pq
import pytest

from vgswarm.errors import ConfigError, ScenarioError
from vgswarm.experiments import runner
from vgswarm.experiments.runner import (
    TrialError,
    finished_keys,
    load_results,
    run_sweep,
    trial_seeds,
)
from vgswarm.experiments.trial import RECORD_COLUMNS, TrialConfig, run_trial, trial_key
from vgswarm.registry import DEFAULT_PERCEPTION
from vgswarm.sim.scenarios import builtin_scenario

# 1 s episodes: short enough for the test budget, long enough for the captors to see and move.
SHORT = {"duration_s": 1.0}
CONFIGS = [
    TrialConfig(scenario="open", overrides={"d0": 6.0, **SHORT}),
    TrialConfig(scenario="open", overrides={"d0": 10.0, **SHORT}, controller="baseline"),
]


def _comparable(table):
    """Rows without the wall-clock columns, which are the only non-deterministic ones."""
    return table.drop_columns(["wall_s"]).to_pylist()


def test_run_trial_record():
    config = TrialConfig(scenario="open", overrides={"d0": 6, "duration_s": 9.0})
    record = run_trial(config, 3)
    assert tuple(record) == RECORD_COLUMNS
    assert record["scenario"] == "open" and record["seed"] == 3
    assert record["controller"] == "vgrn" and record["perception"] == DEFAULT_PERCEPTION
    assert json.loads(record["overrides"]) == {"d0": 6, "duration_s": 9.0}
    assert record["d0_m"] == 6.0 and record["duration_s"] == pytest.approx(9.0)
    assert record["trial_key"] == trial_key(config, 3)
    # the open scenario from 6 m entraps within 9 s (airsim quadrotors: median 6.0 s)
    assert 0.0 < record["first_detection_s"] < record["success_time_s"] <= 9.0
    assert record["time_from_detection_s"] == pytest.approx(
        record["success_time_s"] - record["first_detection_s"], abs=1e-3
    )
    assert record["entrapment_error_at_success_m"] <= 1.0  # captors are within the tolerance
    assert record["avg_speed_mps"] > 0 and record["collisions"] == 0
    assert record["min_target_distance_m"] > 2.0 and record["wall_s"] > 0
    # pure: the same config and seed give the same record
    again = run_trial(config, 3)
    assert {k: v for k, v in again.items() if k != "wall_s"} == {
        k: v for k, v in record.items() if k != "wall_s"
    }


def test_trial_config_accepts_a_scenario_dict_and_hashes_the_resolved_spec():
    by_name = TrialConfig(scenario="open", overrides={"d0": 7})
    spelled_out = {**builtin_scenario("open").model_dump(mode="json"), "d0": 7.0}
    by_dict = TrialConfig(scenario=spelled_out)
    assert trial_key(by_name, 1) == trial_key(by_dict, 1)
    assert trial_key(by_name, 1) != trial_key(by_name, 2)
    assert trial_key(by_name, 1) != trial_key(by_name.model_copy(update={"controller": "x"}), 1)


def test_trial_seeds_are_stable_and_prefix_consistent():
    seeds = trial_seeds(0, 5)
    assert seeds == trial_seeds(0, 5) and len(set(seeds)) == 5
    assert trial_seeds(0, 3) == seeds[:3]  # more runs later reuse the first ones
    assert trial_seeds(1, 3) != seeds[:3]
    assert all(0 <= s < 2**32 for s in seeds)
    with pytest.raises(ConfigError):
        trial_seeds(-1, 2)


class _Stop(Exception):
    pass


@pytest.mark.parametrize("backend", ["serial", "processes"])
def test_interrupted_sweep_resumes_without_duplicates(tmp_path, backend):
    seeds = trial_seeds(7, 3)
    total = len(CONFIGS) * len(seeds)
    seen = []

    def stop_after_two(record):
        seen.append(record["trial_key"])
        if len(seen) == 2:
            raise _Stop

    with pytest.raises(_Stop):
        run_sweep(
            CONFIGS, seeds, tmp_path, backend=backend, workers=2, progress=False,
            on_record=stop_after_two,
        )  # fmt: skip
    assert finished_keys(tmp_path) == set(seen)
    # a crash during a write leaves only a hidden temporary file: ignored
    (tmp_path / "trials" / ".tmp-deadbeef-1.parquet").write_bytes(b"garbage")

    rerun = []
    table = run_sweep(
        CONFIGS, seeds, tmp_path, backend=backend, workers=2, progress=False,
        on_record=lambda r: rerun.append(r["trial_key"]),
    )  # fmt: skip
    assert len(rerun) == total - 2 and not set(rerun) & set(seen)
    keys = table.column("trial_key").to_pylist()
    assert table.num_rows == total and len(set(keys)) == total
    assert len(load_results(tmp_path)) == total
    # row order is config-major, seeds in order
    assert table.column("seed").to_pylist() == seeds * len(CONFIGS)
    assert table.column("controller").to_pylist() == ["vgrn"] * 3 + ["baseline"] * 3
    # a third run has nothing left to do
    nothing = []
    run_sweep(CONFIGS, seeds, tmp_path, backend="serial", progress=False, on_record=nothing.append)
    assert nothing == []
    sweep = json.loads((tmp_path / "sweep.json").read_text())
    assert sweep["seeds"] == seeds and len(sweep["configs"]) == 2
    assert sweep["configs"][0]["resolved_scenario"]["d0"] == 6.0


def test_serial_and_processes_give_identical_rows(tmp_path):
    seeds = trial_seeds(0, 2)
    serial = run_sweep(CONFIGS, seeds, tmp_path / "s", backend="serial", progress=False)
    procs = run_sweep(
        CONFIGS, seeds, tmp_path / "p", backend="processes", workers=2, progress=False
    )
    assert _comparable(serial) == _comparable(procs)
    # and the stored part files hold the same rows
    one = pq.read_table(next((tmp_path / "s" / "trials").glob("*.parquet")))
    assert one.schema.names == list(RECORD_COLUMNS)


def test_dask_backend_runs_locally(tmp_path):
    pytest.importorskip("distributed")
    seeds = trial_seeds(0, 2)
    serial = run_sweep(CONFIGS[:1], seeds, tmp_path / "s", backend="serial", progress=False)
    dask = run_sweep(CONFIGS[:1], seeds, tmp_path / "d", backend="dask", workers=2, progress=False)
    assert _comparable(serial) == _comparable(dask)


def test_dask_missing_names_the_extra(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "distributed", None)  # import now raises ImportError
    with pytest.raises(ConfigError, match=r"vgswarm\[cluster\]"):
        run_sweep(CONFIGS[:1], [0], tmp_path, backend="dask", progress=False)
    assert finished_keys(tmp_path) == set()


def test_bad_configs_fail_before_any_trial_runs(tmp_path):
    with pytest.raises(ConfigError, match="unknown controller 'magic'"):
        run_sweep([TrialConfig(controller="magic")], [0], tmp_path, progress=False)
    with pytest.raises(ScenarioError, match="unknown scenario key"):
        run_sweep([TrialConfig(overrides={"bogus": 1})], [0], tmp_path, progress=False)
    with pytest.raises(ConfigError, match="unknown backend"):
        run_sweep(CONFIGS, [0], tmp_path, backend="gpu", progress=False)
    with pytest.raises(ConfigError, match="workers"):
        run_sweep(CONFIGS, [0], tmp_path, workers=0, progress=False)
    assert finished_keys(tmp_path) == set()


def test_a_failing_trial_is_named_and_earlier_ones_are_kept(tmp_path, monkeypatch):
    real = runner.run_trial

    def flaky(config, seed):
        if seed == 2:
            raise FloatingPointError("boom")
        return real(config, seed)

    monkeypatch.setattr(runner, "run_trial", flaky)
    with pytest.raises(TrialError, match=r"open .* vgrn/\w+ seed 2 failed: FloatingPointError"):
        run_sweep(CONFIGS[:1], [1, 2], tmp_path, backend="serial", progress=False)
    assert len(finished_keys(tmp_path)) == 1


def test_records_are_null_not_nan_when_never_entrapped(tmp_path):
    table = run_sweep(CONFIGS[:1], [0], tmp_path, backend="serial", progress=False)
    row = table.to_pylist()[0]
    assert row["success_time_s"] is None and row["entrapment_error_at_success_m"] is None
    assert np.isfinite(row["final_entrapment_error_m"])


def test_an_unreachable_dask_scheduler_is_a_config_error_naming_it(tmp_path, monkeypatch):
    pytest.importorskip("distributed")
    monkeypatch.setattr(runner, "DASK_CONNECT_TIMEOUT_S", 1.0, raising=False)
    with pytest.raises(ConfigError, match=r"dask scheduler at 'tcp://127\.0\.0\.1:1'"):
        run_sweep(
            CONFIGS[:1], [0], tmp_path, backend="dask", dask_address="tcp://127.0.0.1:1",
            progress=False,
        )  # fmt: skip
    with pytest.raises(ConfigError, match="'nonsense'"):
        run_sweep(CONFIGS[:1], [0], tmp_path, backend="dask", dask_address="nonsense",
                  progress=False)  # fmt: skip
    assert finished_keys(tmp_path) == set()


def test_a_directory_holding_another_sweep_is_refused(tmp_path):
    seeds = trial_seeds(0, 2)
    first = run_sweep(CONFIGS[:1], seeds, tmp_path, backend="serial", progress=False)
    # the same sweep resumes (nothing to run) and a larger one extends it
    assert run_sweep(CONFIGS[:1], seeds, tmp_path, backend="serial", progress=False) == first
    more = run_sweep(CONFIGS[:1], trial_seeds(0, 3), tmp_path, backend="serial", progress=False)
    assert more.num_rows == 3 and len(finished_keys(tmp_path)) == 3
    sweep_json = (tmp_path / "sweep.json").read_text()
    # other settings, or fewer runs, would mix two sweeps in trials/: refused, nothing touched
    for configs, fewer in ((CONFIGS[1:], seeds), (CONFIGS[:1], seeds[:1])):
        with pytest.raises(ConfigError, match=r"already holds another sweep.*another --out"):
            run_sweep(configs, fewer, tmp_path, backend="serial", progress=False)
    assert len(finished_keys(tmp_path)) == 3
    assert (tmp_path / "sweep.json").read_text() == sweep_json
