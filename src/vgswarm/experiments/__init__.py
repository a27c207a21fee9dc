"""Experiments: one trial -> one record, sweeps over backends, and the paper's tables.

* :func:`run_trial` (``trial.py``): a pure ``(TrialConfig, seed) -> record`` function;
* :func:`run_sweep` (``runner.py``): fans trials out (serial, processes, dask), stores each
  record as a Parquet file the moment it finishes, resumes by skipping stored trials;
* :func:`run_table1` (``table1.py``): paper Table 1 with Wilson intervals, beside the paper;
* ``commands.register(app)``: the ``table1`` and ``animate`` commands.
"""

from vgswarm.experiments.runner import (
    BACKENDS,
    TrialError,
    load_results,
    plan_trials,
    run_sweep,
    trial_seeds,
)
from vgswarm.experiments.table1 import run_table1
from vgswarm.experiments.trial import RECORD_SCHEMA, TrialConfig, run_trial, trial_key

__all__ = [
    "BACKENDS",
    "RECORD_SCHEMA",
    "TrialConfig",
    "TrialError",
    "load_results",
    "plan_trials",
    "run_sweep",
    "run_table1",
    "run_trial",
    "trial_key",
    "trial_seeds",
]
