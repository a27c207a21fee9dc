"""Fan trials out over a backend and keep every finished trial on disk.

Layout of a sweep directory::

    DIR/sweep.json          the resolved sweep: configs, resolved scenarios, seeds, backend
    DIR/trials/<key>.parquet one row per finished trial (RECORD_SCHEMA), written atomically

Each trial's file is named by :func:`~vgswarm.experiments.trial.trial_key` (a hash of the
resolved scenario, controller, perception and seed) and appears only once it is complete. A
rerun lists the directory, skips those keys and runs the rest: an interrupted sweep loses only
the trials in flight and never duplicates a row. :func:`load_results` (or
``pyarrow.dataset.dataset(DIR / "trials")``) reads them all as one table. A sweep reads only
the ``*.parquet`` files there, one at a time: one that cannot be read (truncated, empty, not a
trial) is moved to ``DIR/trials/_damaged/`` with a one-line warning, and its trial runs again;
other files (a ``README.txt``) are left alone. One directory serves one sweep: a sweep whose
plan does not include every stored trial (other settings, fewer runs) is refused
(:func:`check_same_sweep`); the same sweep resumes and a larger one extends.

Seeds: :func:`trial_seeds` derives run ``i``'s seed from ``SeedSequence(root_seed).spawn(...)[i]``
(its first 32-bit word). The child ``i`` does not depend on how many are spawned, so ``--runs 30``
after ``--runs 20`` reuses the first 20 trials; every config gets the same seed list (common
random numbers: rows and controllers are compared on the same initial layouts); a trial's seed is
directly reusable as ``vgswarm run --seed``.

Backends, all through one loop (submit, then consume results as they complete):
``serial`` (in this process), ``processes`` (``concurrent.futures.ProcessPoolExecutor``,
``spawn`` start method, default all cores; Ctrl-C, or SIGINT or SIGTERM to the parent alone,
kills the workers at once, and workers exit by themselves when the parent dies, see
:mod:`vgswarm.experiments.pool`) and ``dask`` (a ``distributed`` client's executor: a local
cluster, or an existing scheduler given by ``dask_address``, which must answer within
:data:`DASK_CONNECT_TIMEOUT_S`).
"""

from __future__ import annotations

import concurrent.futures as cf
import contextlib
import json
import logging
import os
import platform
import sys
import time
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
from tqdm import tqdm

from vgswarm import __version__
from vgswarm.atomic import ensure_writable_dir, write_json_atomic
from vgswarm.errors import ConfigError, VgswarmError, first_line
from vgswarm.experiments.pool import process_pool, submit_all
from vgswarm.experiments.trial import RECORD_SCHEMA, TrialConfig, run_trial, trial_key

Backend = Literal["serial", "processes", "dask"]
BACKENDS: tuple[str, ...] = ("serial", "processes", "dask")
TRIALS_DIR = "trials"
# where unreadable trial files are moved (pyarrow.dataset skips names starting with "_")
DAMAGED_DIR = "_damaged"
SWEEP_FILE = "sweep.json"
# how long a client waits for an existing dask scheduler (distributed's default is 30 s)
DASK_CONNECT_TIMEOUT_S = 10.0

Record = dict[str, Any]
# record columns added after trials were first stored, and their value in older trials
COLUMNS_ADDED_LATER: dict[str, str] = {"controller_params": "{}"}


class TrialError(VgswarmError):
    """A trial raised; the message names it (scenario, controller, perception, seed)."""


def trial_seeds(root_seed: int, runs: int) -> list[int]:
    """Seeds of runs ``0..runs-1`` derived from ``root_seed`` (see the module docstring)."""
    if root_seed < 0:
        raise ConfigError(f"root seed must be a non-negative integer, got {root_seed}")
    children = np.random.SeedSequence(root_seed).spawn(runs)
    return [int(c.generate_state(1, np.uint32)[0]) for c in children]


@dataclass(frozen=True, slots=True)
class Trial:
    """One unit of work: a config, a seed, and the key its record is stored under."""

    config: TrialConfig
    seed: int
    key: str


def plan_trials(configs: Sequence[TrialConfig], seeds: Sequence[int]) -> list[Trial]:
    """Every (config, seed) pair in config-major order, validated, duplicates dropped."""
    trials: list[Trial] = []
    seen: set[str] = set()
    for config in configs:
        spec = config.check()
        for seed in seeds:
            key = trial_key(config, seed, spec)
            if key not in seen:
                seen.add(key)
                trials.append(Trial(config, int(seed), key))
    return trials


def _trial_files(folder: Path) -> list[Path]:
    """The trial files of ``folder``: ``*.parquet`` directly in it, not hidden (temporary)."""
    if not folder.is_dir():
        return []
    return sorted(
        p for p in folder.glob("*.parquet") if not p.name.startswith((".", "_")) and p.is_file()
    )


def finished_keys(out_dir: Path) -> set[str]:
    """Keys of the trials already stored under ``out_dir`` (by file name; see
    :func:`set_aside_damaged` for files that cannot be read)."""
    return {p.stem for p in _trial_files(Path(out_dir) / TRIALS_DIR)}


def read_trial_file(path: Path) -> pa.Table | None:
    """The one-row record stored in ``path``, or None if it is not a readable trial file
    (truncated, empty, another kind of file, other columns, or a row of another key).

    A record of an older :data:`RECORD_SCHEMA` (before held success, say) lacks columns and is
    not readable either: its trial key changed with the scenario schema anyway, so a sweep sets
    it aside and runs the trial again rather than reporting old numbers under new names."""
    try:
        table = pq.read_table(path)
        for name, value in COLUMNS_ADDED_LATER.items():
            if name not in table.column_names:  # a trial stored before the column existed
                table = table.append_column(name, pa.array([value] * table.num_rows))
        table = table.select(list(RECORD_SCHEMA.names)).cast(RECORD_SCHEMA)
    except (OSError, ValueError, KeyError, pa.ArrowException):
        return None
    if table.num_rows != 1 or table.column("trial_key")[0].as_py() != Path(path).stem:
        return None
    return table


def set_aside_damaged(out_dir: Path, say: Callable[[str], None] | None = None) -> list[Path]:
    """Move the unreadable trial files of ``out_dir`` into ``trials/_damaged/``; return where
    they went. Their trials count as not run, so the next sweep runs them again.

    ``_damaged`` starts with ``_``, which ``pyarrow.dataset`` skips, so the folder stays
    readable as one dataset. ``say`` gets one line naming the files (default: stderr).
    """
    folder = Path(out_dir) / TRIALS_DIR
    damaged = [p for p in _trial_files(folder) if read_trial_file(p) is None]
    if not damaged:
        return []
    aside = folder / DAMAGED_DIR
    aside.mkdir(exist_ok=True)
    moved = []
    for path in damaged:
        target = aside / path.name
        for i in range(1, 1000):  # never overwrite a file set aside before
            if not target.exists():
                break
            target = aside / f"{path.stem}.{i}{path.suffix}"
        os.replace(path, target)
        moved.append(target)
    names = ", ".join(p.name for p in damaged[:5]) + (" ..." if len(damaged) > 5 else "")
    many = len(damaged) > 1
    message = (
        f"warning: {len(damaged)} unreadable trial file{'s' if many else ''} ({names}: "
        f"damaged, or written by an older vgswarm) moved to {aside}; "
        f"{'their trials run' if many else 'its trial runs'} again"
    )
    (say or (lambda m: print(m, file=sys.stderr)))(message)
    return moved


def load_results(out_dir: Path, keys: Iterable[str] | None = None) -> pa.Table:
    """Stored records as one table: the given ``keys`` in that order, or all sorted by key.

    Files are read one at a time; one that cannot be read is left out (:func:`run_sweep` sets
    such files aside before it runs).
    """
    tables = {}
    for path in _trial_files(Path(out_dir) / TRIALS_DIR):
        table = read_trial_file(path)
        if table is not None:
            tables[path.stem] = table
    order = sorted(tables) if keys is None else [k for k in keys if k in tables]
    if not order:
        return RECORD_SCHEMA.empty_table()
    return pa.concat_tables([tables[k] for k in order])


def check_same_sweep(out_dir: Path, planned: set[str], stored: set[str] | None = None) -> None:
    """Refuse ``out_dir`` when it stores trials that the planned sweep does not include.

    A rerun of the same sweep (resume) and a larger one (more seeds, more configs) pass: every
    stored trial is one of theirs. Anything else would leave ``trials/`` (what
    :func:`load_results` and ``pyarrow.dataset`` read) mixing two sweeps, while ``sweep.json``
    describes only the last one.
    """
    stored = finished_keys(out_dir) if stored is None else stored
    foreign = stored - planned
    if foreign:
        raise ConfigError(
            f"{str(out_dir)!r} already holds another sweep: {len(foreign)} of the "
            f"{len(stored)} trials stored in {TRIALS_DIR}/ are not part of this one (other "
            "settings, or fewer runs); pick another --out or remove that folder"
        )


def _write_record(folder: Path, record: Record) -> None:
    """One row, written to a hidden temporary file and renamed: complete or absent."""
    path = folder / f"{record['trial_key']}.parquet"
    tmp = folder / f".tmp-{record['trial_key']}-{os.getpid()}.parquet"
    try:
        pq.write_table(pa.Table.from_pylist([record], schema=RECORD_SCHEMA), tmp)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise


def _describe(trial: Trial) -> str:
    c = trial.config
    scen = c.scenario if isinstance(c.scenario, str) else c.scenario.get("name", "<dict>")
    over = f" {json.dumps(c.overrides, sort_keys=True)}" if c.overrides else ""
    return f"{scen}{over} {c.controller}/{c.perception} seed {trial.seed}"


def _trial_error(trial: Trial, err: Exception) -> TrialError:
    detail = str(err) if isinstance(err, VgswarmError) else f"{type(err).__name__}: {err}"
    return TrialError(f"trial {_describe(trial)} failed: {detail}")


def _checked_trial(config: TrialConfig, seed: int, key: str) -> Record:
    record = run_trial(config, seed)
    if record["trial_key"] != key:  # would mean the key is not stable across processes
        raise RuntimeError(f"trial key changed in the worker: {key} -> {record['trial_key']}")
    return record


@contextlib.contextmanager
def _executor(backend: str, workers: int, dask_address: str | None) -> Iterator[Any]:
    """The executor of ``backend`` (None for serial)."""
    if backend == "serial":
        yield None
    elif backend == "processes":
        # spawn: the same on every OS, and no fork of a process that already runs threads;
        # an exception (Ctrl-C included) kills the workers rather than waiting for them
        with process_pool(workers) as pool:
            yield pool
    elif backend == "dask":
        Client, LocalCluster = _distributed()
        if dask_address:
            client = _connect(Client, dask_address)
            cluster = None
        else:
            # one single-threaded worker process per core, like the process pool
            cluster = LocalCluster(
                n_workers=workers,
                threads_per_worker=1,
                processes=True,
                dashboard_address=None,
                silence_logs=logging.ERROR,
            )
            client = Client(cluster)
        try:
            with client.get_executor(pure=False) as pool:
                yield pool
        finally:
            client.close()
            if cluster is not None:
                cluster.close()
    else:
        raise ConfigError(f"unknown backend {backend!r}; known: {', '.join(BACKENDS)}")


def _distributed() -> tuple[Any, Any]:
    """``distributed``'s Client and LocalCluster; ConfigError naming the extra without it."""
    try:
        from distributed import Client, LocalCluster
    except ImportError:
        raise ConfigError(
            "backend 'dask' needs dask.distributed; install it with "
            "`pip install 'vgswarm[cluster]'` (or `pip install 'dask[distributed]'`)"
        ) from None
    return Client, LocalCluster


def _connect(client_class: Any, address: str) -> Any:
    """A client of the dask scheduler at ``address``; ConfigError if it cannot be reached."""
    try:
        return client_class(address, timeout=DASK_CONNECT_TIMEOUT_S)
    except (OSError, TimeoutError, ValueError) as err:
        detail = first_line(err)
        raise ConfigError(
            f"cannot reach the dask scheduler at {address!r} ({detail}); check --dask-address "
            "and that the scheduler is running"
        ) from None


def describe_backend(backend: str, workers: int, dask_address: str | None = None) -> str:
    """How the trials ran, for reports: "serially in this process", "in 4 local worker
    processes", "on the dask scheduler at tcp://...", "on a local dask cluster of 4 workers"."""
    plural = "" if workers == 1 else "es"
    if backend == "serial":
        return "serially in this process"
    if backend == "processes":
        return f"in {workers} local worker process{plural}"
    if backend == "dask":
        if dask_address:
            return f"on the dask scheduler at {dask_address}"
        return f"on a local dask cluster of {workers} worker{'' if workers == 1 else 's'}"
    return f"with backend {backend}"


def _results(
    backend: str, todo: Sequence[Trial], workers: int, dask_address: str | None
) -> Iterator[tuple[Trial, Record]]:
    """Yield (trial, record) as trials complete; worker errors become :class:`TrialError`."""
    with _executor(backend, workers, dask_address) as pool:
        if pool is None:
            for trial in todo:
                try:
                    record = _checked_trial(trial.config, trial.seed, trial.key)
                except Exception as err:
                    raise _trial_error(trial, err) from err
                yield trial, record
            return
        submitted = submit_all(pool, _checked_trial, [(t.config, t.seed, t.key) for t in todo])
        futures = dict(zip(submitted, todo, strict=True))
        try:
            for future in cf.as_completed(futures):
                trial = futures[future]
                try:
                    record = future.result()
                except Exception as err:
                    raise _trial_error(trial, err) from err
                yield trial, record
        finally:
            for future in futures:
                future.cancel()


def resolve_workers(workers: int | None) -> int:
    """``workers`` or all cores; must be positive."""
    if workers is None:
        return max(1, os.cpu_count() or 1)
    if workers < 1:
        raise ConfigError(f"workers must be at least 1, got {workers}")
    return workers


def run_sweep(
    configs: Sequence[TrialConfig],
    seeds: Sequence[int],
    out_dir: Path,
    *,
    backend: Backend = "processes",
    workers: int | None = None,
    dask_address: str | None = None,
    progress: bool = True,
    on_record: Callable[[Record], None] | None = None,
    meta: dict[str, Any] | None = None,
) -> pa.Table:
    """Run every (config, seed) not yet stored in ``out_dir``; return all their records.

    Records are stored as each trial finishes (module docstring), then ``on_record`` is called
    with it (an exception there stops the sweep; stored trials stay). The returned table has
    one row per (config, seed), config-major, in ``seeds`` order. ``meta`` is added to
    ``sweep.json``.
    """
    if backend not in BACKENDS:
        raise ConfigError(f"unknown backend {backend!r}; known: {', '.join(BACKENDS)}")
    if not configs or not seeds:
        raise ConfigError("a sweep needs at least one config and one seed")
    workers = resolve_workers(workers)
    if backend == "dask":
        _distributed()  # before anything is written: a missing extra leaves no folder behind
    out_dir = ensure_writable_dir(Path(out_dir))
    trials = plan_trials(configs, seeds)
    set_aside_damaged(out_dir)
    done = finished_keys(out_dir)
    check_same_sweep(out_dir, {t.key for t in trials}, done)
    folder = ensure_writable_dir(out_dir / TRIALS_DIR)
    todo = [t for t in trials if t.key not in done]
    # serial runs in this process whatever ``workers`` says
    _write_sweep_file(
        out_dir, configs, seeds, trials, backend, 1 if backend == "serial" else workers, meta
    )

    if todo:
        from vgswarm.startup import compile_once

        # here, once, rather than in every worker at the same time
        compile_once((lambda m: print(m, file=sys.stderr)) if progress else None)
        bar = tqdm(
            total=len(trials),
            initial=len(trials) - len(todo),
            disable=not progress,
            unit="trial",
            desc="sweep",
            dynamic_ncols=True,
        )
        stream = _results(backend, todo, min(workers, len(todo)), dask_address)
        # closing(): an exception below shuts the pool down now, not when the generator is
        # garbage-collected
        try:
            with contextlib.closing(stream):
                for _trial, record in stream:
                    _write_record(folder, record)
                    bar.update(1)
                    if on_record is not None:
                        on_record(record)
        finally:
            bar.close()
    return load_results(out_dir, [t.key for t in trials])


def _write_sweep_file(
    out_dir: Path,
    configs: Sequence[TrialConfig],
    seeds: Sequence[int],
    trials: Sequence[Trial],
    backend: str,
    workers: int,
    meta: dict[str, Any] | None,
) -> None:
    data = {
        "vgswarm_version": __version__,
        "python": platform.python_version(),
        "numpy": np.__version__,
        **(meta or {}),
        "backend": backend,
        "workers": workers,
        "seeds": [int(s) for s in seeds],
        "configs": [
            {**c.model_dump(mode="json"), "resolved_scenario": c.resolve().model_dump(mode="json")}
            for c in configs
        ],
        "trial_keys": [t.key for t in trials],
    }
    write_json_atomic(out_dir / SWEEP_FILE, data)


def run_recorded_sweep(
    configs: Sequence[TrialConfig],
    seeds: Sequence[int],
    out_dir: Path,
    settings: dict[str, Any],
    *,
    backend: Backend = "processes",
    workers: int | None = None,
    dask_address: str | None = None,
    progress: bool = True,
) -> pa.Table:
    """:func:`run_sweep` with ``settings`` (less its ``command``) stored beside the trials, and
    the sweep's wall time, trial count and trials run now (not resumed) added to ``settings``."""
    if Path(out_dir).is_dir():
        set_aside_damaged(out_dir)  # before counting what is stored, so that they count as not run
    before = len(finished_keys(out_dir))
    t0 = time.perf_counter()
    records = run_sweep(
        configs,
        seeds,
        out_dir,
        backend=backend,
        workers=workers,
        dask_address=dask_address,
        progress=progress,
        meta={k: v for k, v in settings.items() if k != "command"},
    )
    settings.update(
        sweep_wall_s=time.perf_counter() - t0,
        trials=records.num_rows,
        trials_run=len(finished_keys(out_dir)) - before,
    )
    return records
