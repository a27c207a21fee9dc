"""Every transition of the behaviour FSM (paper Fig. 6)."""

import numpy as np
import pytest

from vgswarm.behavior import FsmParams, next_state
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
