"""The behaviour FSM of every drone (paper Fig. 6): its states and settings.

States: INIT -> SEARCHING (random search until a target is seen) -> APPROACHING / DEPARTING /
KEEPING, chosen by the drone's offset from its pattern, ``(C_C - C_P) / |grad M|``: the
first-order distance in metres from the drone to the pattern contour, positive outside (where M
is higher). KEEPING is entered within ``keep_enter_m`` and left beyond ``keep_exit_m``
(hysteresis, so a drone on the contour does not chatter). A target missing for longer than
``lost_timeout_s`` sends the drone back to SEARCHING. FAILED is absorbing. The transition runs in
:func:`vgswarm.compiled.controller.next_state`.
"""

from __future__ import annotations

from dataclasses import dataclass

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
