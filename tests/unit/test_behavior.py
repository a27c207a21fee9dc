"""Every transition of the behaviour FSM (paper Fig. 6), in the reference and the kernel."""

import numpy as np
import pytest

from reference.controller import next_state
from vgswarm.agent import VgrnParams, kernel_settings
from vgswarm.behavior import FsmParams
from vgswarm.compiled import controller as kernels
from vgswarm.interface import Behaviour as B

P = FsmParams(keep_enter_m=0.3, keep_exit_m=0.8)


def step(prev, tracking=True, offset=0.0, started=True, failed=False):
    out = next_state(
        np.array([prev]),
        np.array([tracking]),
        np.array([offset]),
        np.array([started]),
        np.array([failed]),
        P,
    )
    return B(int(out[0]))


@pytest.mark.parametrize(
    ("prev", "kwargs", "expected"),
    [
        (B.INIT, {"started": False}, B.INIT),
        (B.INIT, {"tracking": True, "offset": 5.0}, B.SEARCHING),  # always via SEARCHING
        (B.SEARCHING, {"tracking": False}, B.SEARCHING),
        (B.SEARCHING, {"offset": 5.0}, B.APPROACHING),
        (B.SEARCHING, {"offset": -2.0}, B.DEPARTING),
        (B.SEARCHING, {"offset": 0.1}, B.KEEPING),
        (B.APPROACHING, {"offset": 0.5}, B.APPROACHING),
        (B.APPROACHING, {"offset": 0.2}, B.KEEPING),
        (B.APPROACHING, {"offset": -1.0}, B.DEPARTING),
        (B.DEPARTING, {"offset": -0.2}, B.KEEPING),
        (B.DEPARTING, {"offset": 1.0}, B.APPROACHING),
        (B.KEEPING, {"offset": 0.6}, B.KEEPING),  # hysteresis: inside the exit band
        (B.KEEPING, {"offset": -0.6}, B.KEEPING),
        (B.KEEPING, {"offset": 0.9}, B.APPROACHING),
        (B.KEEPING, {"offset": -0.9}, B.DEPARTING),
        (B.KEEPING, {"tracking": False}, B.SEARCHING),  # lost longer than the timeout
        (B.APPROACHING, {"tracking": False}, B.SEARCHING),
        (B.DEPARTING, {"tracking": False}, B.SEARCHING),
        (B.KEEPING, {"failed": True}, B.FAILED),
        (B.SEARCHING, {"failed": True}, B.FAILED),
        (B.FAILED, {"offset": 0.0}, B.FAILED),  # absorbing
    ],
)
def test_transition(prev, kwargs, expected):
    assert step(prev, **kwargs) == expected


def test_vectorised_over_drones():
    out = next_state(
        np.array([B.SEARCHING, B.KEEPING, B.APPROACHING]),
        np.array([True, True, False]),
        np.array([3.0, 0.5, 0.0]),
        np.ones(3, bool),
        np.zeros(3, bool),
        P,
    )
    assert out.tolist() == [B.APPROACHING, B.KEEPING, B.SEARCHING]


def test_band_must_be_ordered():
    with pytest.raises(ValueError, match="hysteresis"):
        FsmParams(keep_enter_m=1.0, keep_exit_m=0.5)


def test_the_kernel_makes_every_transition_of_the_reference():
    from dataclasses import replace

    from vgswarm.interface import Mission

    mission = Mission(control_dt=0.05, max_speed=5.0, min_speed=0.0, safe_distance=3.0,
                      altitude=2.0, sensing_range=20.0)  # fmt: skip
    s = kernel_settings(replace(VgrnParams(), fsm=P), mission)
    for prev in B:
        for tracking in (False, True):
            for started in (False, True):
                for offset in (-1.0, -0.5, -0.3, 0.0, 0.29, 0.31, 0.8, 0.81, 5.0):
                    expected = step(prev, tracking=tracking, offset=offset, started=started)
                    got = kernels.next_state(int(prev), tracking, offset, started, s)
                    assert got == expected, (prev, tracking, offset, started)
