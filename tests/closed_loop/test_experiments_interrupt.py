"""Interrupting a sweep: SIGINT to the parent alone ends it at once (exit 130) and it resumes."""

import multiprocessing
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

import vgswarm
from vgswarm.experiments.pool import process_pool
from vgswarm.experiments.runner import finished_keys, load_results, trial_seeds

SRC = str(Path(vgswarm.__file__).resolve().parents[1])
ARGS = ["table1", "--runs", "3", "--distances", "6", "--duration", "3", "--workers", "2",
        "--backend", "processes", "--no-progress"]  # fmt: skip

# Trials of every seed but one sleep for two minutes in the worker: the sweep is interrupted
# while trials are in flight, whatever the machine's speed.
SLOW_TRIAL = """
import os
import time

from vgswarm.experiments import runner

_real = runner._checked_trial
FAST = int(os.environ["VGSWARM_TEST_FAST_SEED"])


def checked_trial(config, seed, key):
    if seed != FAST:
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


def _env(tmp_path: Path) -> dict[str, str]:
    return dict(
        os.environ,
        PYTHONPATH=os.pathsep.join([SRC, str(tmp_path)]),
        OMP_NUM_THREADS="1",
        VGSWARM_TEST_FAST_SEED=str(trial_seeds(0, 3)[0]),
    )


def _stored(out: Path) -> list[Path]:
    return list((out / "trials").glob("*.parquet"))


def test_sigint_to_the_parent_alone_exits_130_at_once_and_resumes(tmp_path):
    (tmp_path / "slowtrial.py").write_text(textwrap.dedent(SLOW_TRIAL))
    (tmp_path / "driver.py").write_text(textwrap.dedent(DRIVER))
    out = tmp_path / "sweep"
    args = [*ARGS, "--out", str(out)]
    env = _env(tmp_path)
    proc = subprocess.Popen(
        [sys.executable, str(tmp_path / "driver.py"), *args],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        start_new_session=True,  # its own group: the signal below reaches the parent only
    )
    try:
        deadline = time.monotonic() + 60
        while not _stored(out):
            assert proc.poll() is None, proc.communicate()[1].decode()
            assert time.monotonic() < deadline, "no trial finished within 60 s"
            time.sleep(0.05)
        # two workers are alive, each in a trial that would take two minutes
        os.kill(proc.pid, signal.SIGINT)
        t0 = time.monotonic()
        try:
            _, err = proc.communicate(timeout=15)
        except subprocess.TimeoutExpired:
            pytest.fail("the sweep did not exit within 15 s of SIGINT to its parent")
        assert time.monotonic() - t0 < 15
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    text = err.decode()
    assert proc.returncode == 130, text
    assert "error: interrupted; finished trials are kept" in text and "Traceback" not in text
    assert "leaked" not in text  # killed workers leave no named semaphores behind
    assert len(_stored(out)) == 1

    # the same command, with real trials, runs the other two and no trial twice
    res = subprocess.run(
        [sys.executable, "-m", "vgswarm.cli", *args],
        env=env,
        capture_output=True,
        timeout=120,
    )
    assert res.returncode == 0, res.stderr.decode()
    table = load_results(out)
    keys = table.column("trial_key").to_pylist()
    assert table.num_rows == 3 and len(set(keys)) == 3 and set(keys) == finished_keys(out)
    # the table printed: d0 = 6 m, 3 runs
    assert any(line.split()[:2] == ["6", "3"] for line in res.stdout.decode().splitlines())


def _boom() -> None:
    raise RuntimeError("stop")


def test_an_error_in_the_block_kills_busy_workers_without_waiting():
    before = set(multiprocessing.active_children())
    t0 = time.monotonic()
    with pytest.raises(RuntimeError, match="stop"), process_pool(2) as pool:
        for _ in range(3):
            pool.submit(time.sleep, 60)
        time.sleep(0.5)  # let the workers start their sleep
        _boom()
    assert time.monotonic() - t0 < 20  # not the 60 s the sleeps would take
    assert set(multiprocessing.active_children()) <= before
