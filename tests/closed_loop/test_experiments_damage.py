"""Sweeps survive damage and kills: unreadable trial files are set aside and rerun; SIGTERM
ends a sweep like Ctrl-C (exit 143); workers do not outlive a parent killed with SIGKILL."""

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

import vgswarm
from vgswarm.experiments.runner import (
    DAMAGED_DIR,
    finished_keys,
    load_results,
    run_sweep,
    set_aside_damaged,
    trial_seeds,
)
from vgswarm.experiments.trial import TrialConfig

SRC = str(Path(vgswarm.__file__).resolve().parents[1])
CONFIG = TrialConfig(
    scenario="open", overrides={"duration_s": 0.5}, controller="baseline", perception="oracle"
)


def test_damaged_and_foreign_files_are_set_aside_and_their_trials_rerun(tmp_path, capsys):
    out = tmp_path / "sweep"
    seeds = [1, 2]
    first = run_sweep([CONFIG], seeds, out, backend="serial", progress=False)
    trials = out / "trials"
    files = sorted(trials.glob("*.parquet"))
    assert first.num_rows == 2 and len(files) == 2
    truncated = files[0]
    truncated.write_bytes(truncated.read_bytes()[:40])  # cut mid-file
    empty = trials / "0123456789abcdef.parquet"
    empty.write_bytes(b"")
    readme = trials / "README.txt"
    readme.write_text("notes about this sweep\n")
    # read one file at a time: the damaged ones are left out, not a traceback
    assert load_results(out).num_rows == 1

    again = run_sweep([CONFIG], seeds, out, backend="serial", progress=False)
    err = capsys.readouterr().err
    warning = [line for line in err.splitlines() if line.startswith("warning:")]
    assert len(warning) == 1 and "2 unreadable trial files" in warning[0]
    assert truncated.name in warning[0] and empty.name in warning[0]
    assert "Traceback" not in err
    assert again.num_rows == 2
    assert again.column("trial_key").to_pylist() == first.column("trial_key").to_pylist()
    assert again.column("seed").to_pylist() == seeds
    aside = trials / DAMAGED_DIR
    assert {p.name for p in aside.iterdir()} == {truncated.name, empty.name}
    assert readme.read_text() == "notes about this sweep\n"  # a foreign file is left alone
    assert finished_keys(out) == set(first.column("trial_key").to_pylist())
    # the folder set aside starts with "_": pyarrow.dataset skips it
    import pyarrow.dataset as ds

    readme.unlink()
    assert ds.dataset(trials, format="parquet").count_rows() == 2
    # a second file of the same name set aside later keeps the first one
    empty.write_bytes(b"")
    assert set_aside_damaged(out, say=lambda m: None)[0].name == f"{empty.stem}.1.parquet"


def test_trials_of_an_older_record_schema_rerun_instead_of_crashing(tmp_path, capsys):
    # a sweep written before held success: its records lack the first-success columns, and its
    # keys came from a scenario without success_hold_s
    import pyarrow as pa
    import pyarrow.parquet as pq

    from vgswarm.experiments.trial import RECORD_SCHEMA, run_trial

    out = tmp_path / "sweep"
    trials = out / "trials"
    trials.mkdir(parents=True)
    new = {"first_success_time_s", "pattern_first_success_time_s", "success_hold_s"}
    old_schema = pa.schema([f for f in RECORD_SCHEMA if f.name not in new])
    record = run_trial(CONFIG, 1) | {"trial_key": "0ld0ld0ld0ld0ld0"}
    old = {k: v for k, v in record.items() if k not in new}
    pq.write_table(
        pa.Table.from_pylist([old], schema=old_schema), trials / "0ld0ld0ld0ld0ld0.parquet"
    )
    assert load_results(out).num_rows == 0  # left out, no traceback
    result = run_sweep([CONFIG], [1], out, backend="serial", progress=False)
    err = capsys.readouterr().err
    assert (
        "1 unreadable trial file (0ld0ld0ld0ld0ld0.parquet: damaged, or written by an older "
        "vgswarm)"
        in err
        and "its trial runs again" in err
        and "Traceback" not in err
    )
    assert result.num_rows == 1 and result.column("success_hold_s").to_pylist() == [1.0]
    assert (trials / DAMAGED_DIR / "0ld0ld0ld0ld0ld0.parquet").is_file()


SLOW_TRIAL = """
import os
import time
from pathlib import Path

from vgswarm.experiments import runner

_real = runner._checked_trial
FAST = int(os.environ["VGSWARM_TEST_FAST_SEED"])
PIDS = Path(os.environ["VGSWARM_TEST_PID_DIR"])


def checked_trial(config, seed, key):
    if seed != FAST:
        (PIDS / str(os.getpid())).write_text("")
        time.sleep(120)
    return _real(config, seed, key)
"""
DRIVER = """
import sys

if __name__ == "__main__":
    import slowtrial
    from vgswarm.experiments import runner

    runner._checked_trial = slowtrial.checked_trial
    from vgswarm.cli import main

    sys.argv = ["vgswarm", *sys.argv[1:]]
    main()
"""
ARGS = ["table1", "--runs", "3", "--distances", "6", "--duration", "0.5", "--workers", "2",
        "--backend", "processes", "--no-progress", "--controller", "baseline",
        "--perception", "oracle"]  # fmt: skip


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (FileNotFoundError, ProcessLookupError):
        return False
    return state not in ("Z", "X")  # a zombie has exited


def _start(tmp_path: Path, fast: bool) -> tuple[subprocess.Popen, Path, Path]:
    (tmp_path / "slowtrial.py").write_text(textwrap.dedent(SLOW_TRIAL))
    (tmp_path / "driver.py").write_text(textwrap.dedent(DRIVER))
    pids = tmp_path / "pids"
    pids.mkdir()
    out = tmp_path / "sweep"
    env = dict(
        os.environ,
        PYTHONPATH=os.pathsep.join([SRC, str(tmp_path)]),
        OMP_NUM_THREADS="1",
        # no fast seed at all: every trial sleeps
        VGSWARM_TEST_FAST_SEED=str(trial_seeds(0, 3)[0] if fast else -1),
        VGSWARM_TEST_PID_DIR=str(pids),
    )
    proc = subprocess.Popen(
        [sys.executable, str(tmp_path / "driver.py"), *ARGS, "--out", str(out)],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        start_new_session=True,  # its own group: signals reach the parent only
    )
    return proc, pids, out


def _wait_for(condition, proc: subprocess.Popen, what: str, timeout: float = 60) -> None:
    deadline = time.monotonic() + timeout
    while not condition():
        assert proc.poll() is None, proc.communicate()[1].decode()
        assert time.monotonic() < deadline, f"{what} within {timeout} s"
        time.sleep(0.05)


def _finished(out: Path) -> list[Path]:
    # not the hidden temporary file a record is written to before it is renamed
    return [p for p in (out / "trials").glob("*.parquet") if not p.name.startswith(".")]


def _workers(pids: Path) -> list[int]:
    return [int(p.name) for p in pids.iterdir()]


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_sigterm_ends_the_sweep_like_ctrl_c_with_exit_143(tmp_path):
    proc, pids, out = _start(tmp_path, fast=True)
    try:
        _wait_for(lambda: _finished(out), proc, "a trial finished")
        _wait_for(lambda: len(_workers(pids)) == 2, proc, "two workers in slow trials")
        os.kill(proc.pid, signal.SIGTERM)
        try:
            _, err = proc.communicate(timeout=15)
        except subprocess.TimeoutExpired:
            pytest.fail("the sweep did not exit within 15 s of SIGTERM")
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    text = err.decode()
    assert proc.returncode == 143, text
    assert "error: terminated; finished trials are kept" in text and "Traceback" not in text
    assert len(_finished(out)) == 1
    assert not any(_alive(pid) for pid in _workers(pids))


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_workers_exit_when_the_parent_is_killed(tmp_path):
    proc, pids, _ = _start(tmp_path, fast=False)
    try:
        _wait_for(lambda: len(_workers(pids)) == 2, proc, "two workers in slow trials")
        workers = _workers(pids)
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=10)
        deadline = time.monotonic() + 10
        while any(_alive(pid) for pid in workers) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert not any(_alive(pid) for pid in workers), "a worker outlived its parent"
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
        for pid in _workers(pids):
            if _alive(pid):
                os.kill(pid, signal.SIGKILL)


WATCHED = """
import os
import subprocess
import sys

code = "import sys; from vgswarm.experiments import pool; pool._watch_parent(int(sys.argv[1]))"
child = subprocess.Popen(
    [sys.executable, "-c", code, str(os.getpid())], stdout=subprocess.DEVNULL
)
print(child.pid, flush=True)
"""


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_the_watchdog_alone_ends_an_orphan(tmp_path):
    # without the kernel's help (PR_SET_PDEATHSIG): the portable path, polling the parent id
    env = dict(os.environ, PYTHONPATH=SRC)
    res = subprocess.run(
        [sys.executable, "-c", WATCHED], env=env, capture_output=True, timeout=60, text=True
    )
    pid = int(res.stdout.split()[0])
    deadline = time.monotonic() + 10
    while _alive(pid) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not _alive(pid)
