"""Reports from hand-made trial records (no simulation): held and first success side by side,
Wilson intervals on every rate, and the paired comparison of methods on the same seeds."""

import math

import numpy as np
import pyarrow as pa
import pytest

from vgswarm.experiments import robustness, suite, table1
from vgswarm.experiments.trial import RECORD_SCHEMA, TrialConfig, trial_key

SEEDS = list(range(100, 110))  # ten seeds


def _record(config: TrialConfig, seed: int, held: float | None, first: float | None) -> dict:
    spec = config.resolve()
    row = dict.fromkeys(RECORD_SCHEMA.names)
    row |= {
        "trial_key": trial_key(config, seed, spec), "scenario": spec.name, "seed": seed,
        "controller": config.controller, "perception": config.perception, "d0_m": spec.d0,
        "duration_s": spec.duration_s, "captors": spec.captors, "success_time_s": held,
        "first_success_time_s": first, "success_time_max_gap_s": held,
        "pattern_success_time_s": held, "pattern_first_success_time_s": first,
        "success_hold_s": spec.success_hold_s, "success_at_end": held is not None,
        "collisions": 0, "final_entrapment_error_m": 0.1, "mean_entrapment_error_m": 0.5,
    }  # fmt: skip
    return row


def _table(rows: list[dict]) -> pa.Table:
    return pa.Table.from_pylist(rows, schema=RECORD_SCHEMA)


def _suite_records() -> pa.Table:
    """Scenario open: V-GRN + vision holds on seeds 0-6 (first reached 0.5 s earlier on each,
    and on seed 7 only reached, never held); the oracle holds on every seed, 1 s sooner; the
    baseline only on seeds 0-1 and 9."""
    vision, oracle, baseline = (suite.suite_configs(["open"], [m])[0] for m in suite.METHODS)
    rows = []
    for i, seed in enumerate(SEEDS):
        held = 6.0 + 0.1 * i if i < 7 else None
        first = 5.5 + 0.1 * i if i < 8 else None
        rows.append(_record(vision, seed, held, first))
        rows.append(_record(oracle, seed, 5.0 + 0.1 * i, 5.0 + 0.1 * i))
        ok = i in (0, 1, 9)
        rows.append(_record(baseline, seed, 4.0 if ok else None, 4.0 if ok else None))
    return _table(rows)


def test_suite_rows_show_held_and_first_success_with_intervals():
    rows = suite.summarize_suite(_suite_records(), ["open"], suite.METHODS, SEEDS)
    vision = rows[0]
    assert vision["runs"] == 10 and vision["success_hold_s"] == 1.0
    assert vision["success_pct"] == 70.0 and vision["first_success_pct"] == 80.0
    assert vision["pattern_success_pct"] == 70.0 and vision["pattern_first_success_pct"] == 80.0
    assert vision["success_at_end_pct"] == 70.0
    for prefix in ("success", "first_success", "pattern_success", "pattern_first_success",
                   "success_at_end"):  # fmt: skip
        lo, p, hi = (vision[f"{prefix}{s}_pct"] for s in ("_lo", "", "_hi"))
        assert 0.0 < lo < p < hi < 100.0
    assert vision["median_success_time_s"] == pytest.approx(6.3)
    assert vision["median_first_success_time_s"] == pytest.approx(5.85)
    text = suite.suite_text(rows, suite.paired_rows(_suite_records(), ["open"], suite.METHODS,
                                                    SEEDS))  # fmt: skip
    head = text.splitlines()[0]
    assert "ring held %" in head and "ring first %" in head and "pattern first %" in head
    assert "70 (40-89)" in text and "80 (49-94)" in text  # Wilson intervals of 7/10 and 8/10
    words = " ".join(text.split())  # the notes are wrapped
    assert "held for 1 s without a break" in words and "McNemar p" in words


def test_paired_comparison_of_methods_on_the_same_seeds():
    paired = suite.paired_rows(_suite_records(), ["open"], suite.METHODS, SEEDS)
    assert [(p["method_a"], p["method_b"]) for p in paired] == [
        ("vgrn-vision", "vgrn-oracle"), ("vgrn-vision", "baseline-vision")
    ]  # fmt: skip
    oracle, baseline = paired
    # vision held on seeds 0-6, the oracle on all ten: 3 discordant seeds, all for the oracle
    assert (oracle["both_succeed"], oracle["only_a_succeeds"], oracle["only_b_succeeds"],
            oracle["neither_succeeds"]) == (7, 0, 3, 0)  # fmt: skip
    assert oracle["success_p"] == pytest.approx(0.25)  # 2 / 2**3
    # on the 7 seeds both hold, vision is 1 s slower every time
    assert oracle["time_pairs"] == 7 and oracle["median_time_diff_s"] == pytest.approx(1.0)
    assert oracle["time_p"] == pytest.approx(2 / 2**7)  # exact signed-rank, all one way
    # the baseline holds on seeds 0, 1 and 9: discordant 5 (vision) against 1 (baseline)
    assert (baseline["both_succeed"], baseline["only_a_succeeds"],
            baseline["only_b_succeeds"], baseline["neither_succeeds"]) == (2, 5, 1, 2)  # fmt: skip
    assert baseline["success_p"] == pytest.approx(14 / 64)
    assert baseline["time_pairs"] == 2 and baseline["median_time_diff_s"] == pytest.approx(2.05)
    lines = suite.paired_table(paired, suite.METHODS)
    assert lines[0] == (
        "| scenario | A vs B | seeds: both / only A / only B / neither | McNemar p | "
        "both succeed | median time A - B (s) | Wilcoxon p |"
    )
    assert lines[2] == (
        "| `open` | V-GRN + vision vs V-GRN + oracle | 7 / 0 / 3 / 0 | 0.250 | 7 | +1.00 | 0.016 |"
    )
    csv_text = suite.paired_csv(paired)
    assert csv_text.splitlines()[0].split(",") == list(suite.PAIRED_COLUMNS)
    # without the reference method there is nothing to pair
    assert suite.paired_rows(_suite_records(), ["open"], suite.METHODS[1:], SEEDS) == []


def test_suite_report_tables_name_held_and_first():
    rows = suite.summarize_suite(_suite_records(), ["open"], suite.METHODS, SEEDS)
    table = suite.scenario_table(rows)
    assert "held success % (95 % CI) | first success % (95 % CI)" in table[0]
    assert "| `open` | 10 | 70 (40-89) | 80 (49-94) | 6.30 | 5.85 |" in table[2]
    comparison = suite.comparison_table(rows, suite.METHODS)
    assert "V-GRN + oracle: held % | first % | median held (s) | coll." in comparison[0]
    assert "| 100 (72-100) | 100 (72-100) | 5.45 | 0 |" in comparison[2]


def _table1_records() -> pa.Table:
    (config,) = table1.table1_configs([10.0], "vgrn", "vision")
    # first success at 5.5 + 0.5 i, held 1 s later on seeds 0-7, never held on 8-9
    rows = [
        _record(config, seed, 6.5 + 0.5 * i if i < 8 else None, 5.5 + 0.5 * i)
        for i, seed in enumerate(SEEDS)
    ]
    return _table(rows)


def test_table1_rows_show_held_and_first_success():
    (row,) = table1.summarize_rows(_table1_records(), [10.0])
    # first: 5.5 6.0 ... 10.0; held: 6.5 7.0 ... 10.0 on the first eight
    assert row["first_success_6s_pct"] == 20.0 and row["success_6s_pct"] == 0.0
    assert row["first_success_10s_pct"] == 100.0 and row["success_10s_pct"] == 80.0
    assert row["success_14s_pct"] == 80.0 and row["success_hold_s"] == 1.0
    assert row["success_max_gap_10s_pct"] == 80.0
    assert row["median_success_time_s"] == pytest.approx(8.25)
    assert row["median_first_success_time_s"] == pytest.approx(7.75)
    for c in table1.COLUMNS:
        if c.endswith("_lo_pct"):
            assert row[c] <= row[c.replace("_lo_pct", "_pct")] <= row[c.replace("_lo", "_hi")]
    settings = {"controller": "vgrn", "perception": "vision", "runs": 10, "duration_s": 15.0,
                "root_seed": 0, "realism": "airsim"}  # fmt: skip
    md = table1.table1_markdown([row], settings)
    assert "| 10 | 10 | 0 (0-28) | 20 (6-51) | 80 |" in md  # held, first, the paper's 80 %
    assert "| 80 (49-94) | 100 (72-100) | 100 |" in md
    assert "median held (s) | median first (s)" in md
    text = table1.table1_text([row], settings)
    assert "held <= 6 s %" in text and "first <= 6 s %" in text
    assert "held for 1 s without a break" in " ".join(text.split())


def test_robustness_rows_show_held_and_first_success():
    row = robustness.summarize_level(_table1_records())
    assert row["success_10s_pct"] == 80.0 and row["first_success_10s_pct"] == 100.0
    assert row["success_pct"] == 80.0 and row["first_success_pct"] == 100.0
    assert row["first_success_lo_pct"] == pytest.approx(72.2, abs=0.1)
    assert row["median_first_success_time_s"] == pytest.approx(7.75)
    assert row["success_hold_s"] == 1.0
    assert set(robustness.CSV_COLUMNS) - {"factor", "level", "captors"} <= set(row)


def test_records_without_any_success_report_dashes_not_errors():
    (config,) = table1.table1_configs([6.0], "vgrn", "vision")
    records = _table([_record(config, s, None, None) for s in SEEDS[:3]])
    (row,) = table1.summarize_rows(records, [6.0])
    assert row["success_10s_pct"] == 0.0 and row["median_success_time_s"] is None
    group = suite.summarize_group(records)
    assert group["median_first_success_time_s"] is None and group["success_pct"] == 0.0
    assert math.isclose(group["success_hi_pct"], 56.15, abs_tol=0.01)
    assert np.isfinite(group["success_lo_pct"])
