"""Sweep reports say how the trials actually ran, and flag horizons past the episode's end."""

import pytest

from vgswarm.experiments.robustness import robustness_markdown
from vgswarm.experiments.runner import describe_backend
from vgswarm.experiments.suite import METHODS, report_markdown

RUN = {"command": "vgswarm x", "sweep_wall_s": 1.0, "trials": 2, "trials_run": 2,
       "root_seed": 0}  # fmt: skip


@pytest.mark.parametrize(
    ("backend", "workers", "address", "text"),
    [
        ("serial", 2, None, "serially in this process"),
        ("processes", 1, None, "in 1 local worker process"),
        ("processes", 4, None, "in 4 local worker processes"),
        ("dask", 3, None, "on a local dask cluster of 3 workers"),
        ("dask", 3, "tcp://10.0.0.1:8786", "on the dask scheduler at tcp://10.0.0.1:8786"),
    ],
)
def test_reports_say_what_ran(backend, workers, address, text):
    assert describe_backend(backend, workers, address) == text
    run = {**RUN, "backend": backend, "workers": workers, "dask_address": address}
    rob = robustness_markdown([], {**run, "seeds_count": 1, "duration_s": 20.0})
    assert f"trials ran {text})" in rob and f"backend {backend}," not in rob
    suite = {**run, "seeds": [1], "figure_seed": 1, "scenarios": ["open"], "duration_s": None,
             "episodes_wall_s": 0.0, "figures_wall_s": 0.0, "trial_compute_s": 0.0}  # fmt: skip
    md = report_markdown([], METHODS, suite, {}, None)
    assert f"Trials ran {text}." in md and "Backend " not in md


def test_robustness_notes_episodes_shorter_than_the_horizon():
    run = {**RUN, "backend": "serial", "workers": 1, "seeds_count": 1}
    short = robustness_markdown([], {**run, "duration_s": 3.0})
    assert "Note: episodes of 3 s end before the 10 s horizon" in short
    assert "lower bounds" in short
    assert "Note:" not in robustness_markdown([], {**run, "duration_s": 10.0})
