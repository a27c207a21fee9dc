"""Table 1: exact CSV columns, determinism from the root seed, the CLI and its errors."""

import csv

import pytest
import typer
from typer.testing import CliRunner

from vgswarm.experiments.commands import parse_distances, register
from vgswarm.experiments.table1 import COLUMNS, run_table1

LEADING = [
    "d0_m",
    "runs",
    "success_6s_pct",
    "first_success_6s_pct",
    "success_10s_pct",
    "first_success_10s_pct",
    "success_14s_pct",
    "first_success_14s_pct",
    "avg_speed_mps",
    "entrapment_error_m",
]
# held success (the headline) first, then first success
BOUNDS = [
    f"{c}_{h}s_{s}_pct" for c in ("success", "first_success") for h in (6, 10, 14)
    for s in ("lo", "hi")
]  # fmt: skip


def _app() -> typer.Typer:
    app = typer.Typer(add_completion=False, pretty_exceptions_enable=False)
    register(app)
    return app


def _invoke(*args):
    return CliRunner().invoke(_app(), list(args))


def _read_csv(path):
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def test_same_root_seed_same_table(tmp_path):
    # 10.5 s episodes: long enough for d0 = 6 m to entrap, so the table holds real numbers
    kw = {"runs": 2, "distances": (6.0, 8.0), "duration_s": 10.5, "progress": False}
    a = run_table1(tmp_path / "a", backend="serial", **kw)
    b = run_table1(tmp_path / "b", backend="processes", workers=2, **kw)
    text_a = (tmp_path / "a" / "table1.csv").read_text()
    assert text_a == (tmp_path / "b" / "table1.csv").read_text()
    assert a.rows == b.rows
    assert a.rows[0]["success_10s_pct"] > 0  # at least one run from 6 m entrapped by 10 s
    c = run_table1(tmp_path / "c", backend="serial", root_seed=1, **kw)
    assert c.records.column("seed").to_pylist() != a.records.column("seed").to_pylist()

    rows = _read_csv(tmp_path / "a" / "table1.csv")
    assert [r["d0_m"] for r in rows] == ["6", "8"] and all(r["runs"] == "2" for r in rows)
    for r in rows:  # Wilson bounds bracket every rate; held success never beats first success
        for h in (6, 10, 14):
            for c in ("success", "first_success"):
                lo, p, hi = (float(r[f"{c}_{h}s{s}_pct"]) for s in ("_lo", "", "_hi"))
                assert 0.0 <= lo <= p <= hi <= 100.0
            assert float(r[f"success_{h}s_pct"]) <= float(r[f"first_success_{h}s_pct"])
        assert r["success_hold_s"] == "1.00"
    md = (tmp_path / "a" / "table1.md").read_text()
    assert "| 6 | 2 |" in md and "0.76" in md and "93" in md  # the paper's numbers beside ours
    assert "held <= 10 s (95 % CI) | first <= 10 s (95 % CI) | paper 10 s" in md
    assert "median held (s) | median first (s)" in md and "without a break for 1 s" in md
    assert (tmp_path / "a" / "table1_success.png").read_bytes()[:4] == b"\x89PNG"
    assert (tmp_path / "a" / "sweep.json").is_file()


def test_cli_table1_writes_exact_columns(tmp_path):
    out = tmp_path / "t1"
    res = _invoke(
        "table1", "--runs", "1", "--distances", "6,10", "--duration", "0.5",
        "--backend", "serial", "--out", str(out), "--no-progress", "--controller", "baseline",
    )  # fmt: skip
    assert res.exit_code == 0, res.output
    header = (out / "table1.csv").read_text().splitlines()[0].split(",")
    assert header[:10] == LEADING
    assert header[10:22] == BOUNDS
    assert header == list(COLUMNS)
    # stdout: a readable table (every column is in the file), one row per d0, and its notes
    lines = res.stdout.splitlines()
    horizons = [w for h in ("6", "10", "14") for c in ("held", "first")
                for w in (c, "<=", h, "s", "%")]  # fmt: skip
    assert lines[0].split() == ["d0", "m", "runs", *horizons, "speed", "m/s", "median", "held",
                                "s", "median", "first", "s", "error", "m",
                                "collisions"]  # fmt: skip
    assert [line.split()[:2] for line in lines[1:3]] == [["6", "1"], ["10", "1"]]
    assert "episodes of 0.5 s end before the last horizon" in res.stdout
    assert "," not in "".join(lines[:3])  # not the raw CSV
    assert len(list((out / "trials").glob("*.parquet"))) == 2
    # rerunning resumes: nothing new to run, same table
    again = _invoke(
        "table1", "--runs", "1", "--distances", "6,10", "--duration", "0.5",
        "--backend", "serial", "--out", str(out), "--no-progress", "--controller", "baseline",
    )  # fmt: skip
    assert again.exit_code == 0 and again.stdout == res.stdout


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--distances", "6,x"], "'x' is not one"),
        (["--distances", "6,,10"], "comma-separated"),
        (["--distances", "6,-1"], "positive"),
        (["--distances", "6,6"], "distinct"),
        (["--runs", "0"], "--runs must be at least 1"),
        (["--workers", "0"], "--workers must be at least 1"),
        (["--backend", "gpu"], "--backend must be one of"),
        (["--root-seed", "-2"], "non-negative"),
        (["--duration", "0"], "--duration must be positive"),
        (["--controller", "magic"], "unknown controller 'magic'"),
        (["--perception", "telepathy"], "unknown perception 'telepathy'"),
        (["--out", "/proc/forbidden"], "cannot be written"),
    ],
)
def test_cli_table1_bad_input_is_one_line(args, message, tmp_path):
    if "--out" not in args:
        args = [*args, "--out", str(tmp_path / "o")]
    res = _invoke("table1", "--no-progress", "--backend", "serial", *args)
    assert res.exit_code != 0
    assert message in res.output
    assert "Traceback" not in res.output
    assert len(res.output.strip().splitlines()) == 1


def test_parse_distances():
    assert parse_distances(" 6, 10.5 ,14") == [6.0, 10.5, 14.0]
    for bad in ("", "6;10", "inf", "nan", "0"):
        with pytest.raises(ValueError):
            parse_distances(bad)


def test_cli_table1_refuses_an_out_dir_holding_another_sweep(tmp_path):
    out = str(tmp_path / "t1")
    common = ["table1", "--backend", "serial", "--out", out, "--no-progress", "--duration", "0.5"]
    assert _invoke(*common, "--runs", "2", "--distances", "6,10").exit_code == 0
    before = sorted(p.name for p in (tmp_path / "t1" / "trials").iterdir())
    res = _invoke(*common, "--runs", "2", "--distances", "6", "--duration", "0.6")
    assert res.exit_code == 2 and "Traceback" not in res.output
    assert len(res.output.strip().splitlines()) == 1
    assert "already holds another sweep" in res.output and "pick another --out" in res.output
    assert sorted(p.name for p in (tmp_path / "t1" / "trials").iterdir()) == before
    # more runs of the same sweep are fine: the first two are reused
    assert _invoke(*common, "--runs", "3", "--distances", "6,10").exit_code == 0
    assert len(before) == 4 and len(list((tmp_path / "t1" / "trials").iterdir())) == 6
