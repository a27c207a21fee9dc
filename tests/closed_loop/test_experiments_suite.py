"""Scenario suite: the report opens with figures, tables per scenario and method, resuming."""

import csv
import json

import pytest
import typer
from typer.testing import CliRunner

from vgswarm.experiments.commands import register
from vgswarm.experiments.suite import CSV_COLUMNS, METHODS, PAIRED_COLUMNS, run_suite


def _first_content_line(text: str) -> str:
    lines = [ln for ln in text.splitlines() if ln.strip()]
    assert lines[0].startswith("# ")
    return lines[1]


def test_suite_report_opens_with_figures_and_resumes(tmp_path):
    out = tmp_path / "suite"
    kw = {
        "seeds": 1,
        "scenarios": ["dynamic_target", "faults"],
        "duration_s": 1.5,
        "backend": "serial",
        "progress": False,
    }
    suite = run_suite(out, **kw)
    text = suite.report.read_text()
    first = _first_content_line(text)
    assert first.startswith("![") and "](figures/" in first
    # every figure the report links exists and is a small PNG
    assert set(suite.figures) == {"fig10", "fig11", "fsm", "faults"}
    for path in suite.figures.values():
        assert f"]({path.relative_to(out).as_posix()})" in text
        assert path.read_bytes()[:4] == b"\x89PNG" and path.stat().st_size < 300_000
    # one row per (scenario, method); the comparison table names every method
    assert len(suite.rows) == 2 * len(METHODS)
    assert [r["method"] for r in suite.rows[:3]] == [m.name for m in METHODS]
    assert all(r["runs"] == 1 for r in suite.rows)
    for m in METHODS:
        assert f"{m.label}: held % | first % | median held (s)" in text
    assert "| `faults` |" in text and "min separation (m)" in text
    assert "| held success % (95 % CI) | first success % (95 % CI) |" in text
    # the paired comparison: every other method against V-GRN + vision, per scenario
    assert "## Paired comparison (same seeds; 1 per row)" in text
    assert "| McNemar p |" in text and "| Wilcoxon p |" in text
    assert "| `faults` | V-GRN + vision vs baseline + vision |" in text
    assert [(p["scenario"], p["method_b"]) for p in suite.paired] == [
        (s, m.name) for s in ("dynamic_target", "faults") for m in METHODS[1:]
    ]
    with open(out / "suite.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert list(rows[0]) == list(CSV_COLUMNS) and len(rows) == 6
    with open(out / "paired.csv", newline="") as fh:
        paired = list(csv.DictReader(fh))
    assert list(paired[0]) == list(PAIRED_COLUMNS) and len(paired) == 4
    assert all(int(p["pairs"]) == 1 for p in paired)
    # results and resolved configs are kept next to the report
    assert (out / "results.parquet").is_file() and (out / "sweep.json").is_file()
    config = json.loads((out / "episodes" / "faults" / "config.json").read_text())
    assert config["scenario"]["duration_s"] == 1.5 and config["perception"] == "vision"
    assert suite.settings["trials_run"] == 6

    again = run_suite(out, **kw)
    assert again.settings["trials_run"] == 0  # every trial was stored: nothing reruns
    assert again.settings["episodes_wall_s"] < 1.0  # and the figure episodes are reused
    assert again.rows == suite.rows and again.paired == suite.paired


def test_cli_suite_any_scenario_still_opens_with_a_picture(tmp_path):
    app = typer.Typer(add_completion=False, pretty_exceptions_enable=False)
    register(app)
    out = tmp_path / "s"
    args = ["suite", "--out", str(out), "--seeds", "1", "--scenarios", "open", "--duration",
            "0.5", "--backend", "serial", "--no-progress"]  # fmt: skip
    res = CliRunner().invoke(app, args)
    assert res.exit_code == 0, res.output
    text = (out / "report.md").read_text()
    assert _first_content_line(text).startswith("![overview_open](figures/overview_open.png)")
    assert "--scenarios open" in text  # the exact command is in the report
    bad = CliRunner().invoke(app, ["suite", "--out", str(out), "--scenarios", "nowhere"])
    assert bad.exit_code == 2 and "unknown scenario 'nowhere'" in bad.output
    bad = CliRunner().invoke(app, ["suite", "--out", str(out), "--seeds", "0"])
    assert bad.exit_code == 2 and "--seeds" in bad.output


def test_cli_suite_unreachable_dask_scheduler_is_one_line(tmp_path, monkeypatch):
    pytest.importorskip("distributed")
    from vgswarm.experiments import runner

    monkeypatch.setattr(runner, "DASK_CONNECT_TIMEOUT_S", 1.0, raising=False)
    app = typer.Typer(add_completion=False, pretty_exceptions_enable=False)
    register(app)
    args = ["suite", "--out", str(tmp_path / "s"), "--seeds", "1", "--scenarios", "open",
            "--duration", "0.5", "--backend", "dask", "--dask-address", "tcp://127.0.0.1:1",
            "--no-progress"]  # fmt: skip
    res = CliRunner().invoke(app, args)
    assert res.exit_code == 2 and "Traceback" not in res.output
    assert len(res.output.strip().splitlines()) == 1
    assert "cannot reach the dask scheduler at 'tcp://127.0.0.1:1'" in res.output
