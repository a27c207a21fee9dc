"""The behaviour FSM of every drone (paper Fig. 6), as a pure vectorised transition function.

States: INIT -> SEARCHING (random search until a target is seen) -> APPROACHING / DEPARTING /
KEEPING, chosen by the drone's offset from its pattern, ``(C_C - C_P) / |grad M|``: the
first-order distance in metres from the drone to the pattern contour, positive outside (where M
is higher). KEEPING is entered within ``keep_enter_m`` and left beyond ``keep_exit_m``
(hysteresis, so a drone on the contour does not chatter). A target missing for longer than
``lost_timeout_s`` sends the drone back to SEARCHING. FAILED is absorbing.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vgswarm.interface import Behaviour

# Plain int codes: an IntEnum member lookup costs microseconds, and this runs every tick.
INIT, SEARCHING, APPROACHING, DEPARTING, KEEPING, FAILED = (
    int(Behaviour.INIT),
    int(Behaviour.SEARCHING),
    int(Behaviour.APPROACHING),
    int(Behaviour.DEPARTING),
    int(Behaviour.KEEPING),
    int(Behaviour.FAILED),
)


@dataclass(frozen=True)
class FsmParams:
    keep_enter_m: float = 0.35
    keep_exit_m: float = 0.8
    lost_timeout_s: float = 1.0

    def __post_init__(self) -> None:
        if not 0 < self.keep_enter_m <= self.keep_exit_m:
            raise ValueError("need 0 < keep_enter_m <= keep_exit_m (hysteresis band)")
        if self.lost_timeout_s < 0:
            raise ValueError("lost_timeout_s must be >= 0")


def next_state(
    previous: np.ndarray,
    tracking: np.ndarray,
    offset_m: np.ndarray,
    started: np.ndarray,
    failed: np.ndarray,
    params: FsmParams,
) -> np.ndarray:
    """New behaviour codes ``(B,)``.

    ``tracking``: the drone sees a target, or lost it less than ``lost_timeout_s`` ago.
    ``offset_m``: signed offset from the pattern (ignored where not tracking).
    """
    prev = np.asarray(previous)
    keeping = prev == KEEPING
    band = np.where(keeping, params.keep_exit_m, params.keep_enter_m)
    offset = np.where(tracking, offset_m, 0.0)
    engaged = np.where(
        np.abs(offset) <= band,
        KEEPING,
        np.where(offset > 0, APPROACHING, DEPARTING),
    )
    out = np.where(tracking, engaged, SEARCHING)
    out = np.where(started, out, INIT)
    # INIT always passes through SEARCHING first (paper Fig. 6).
    out = np.where(started & (prev == INIT), SEARCHING, out)
    out = np.where(failed | (prev == FAILED), FAILED, out)
    return out.astype(np.int8)
