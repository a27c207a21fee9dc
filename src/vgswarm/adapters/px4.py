"""Fly vgswarm controllers on PX4 autopilots in offboard velocity control (MAVLink).

One :class:`Px4Link` per vehicle (PX4 SITL instance ``i`` listens for offboard APIs on UDP
``14540 + i``). The link sends a GCS heartbeat, tracks the vehicle's HEARTBEAT, LOCAL_POSITION_NED
and ATTITUDE, and sends SET_POSITION_TARGET_LOCAL_NED velocity setpoints in one of

* ``frame="body"`` (default): ``MAV_FRAME_BODY_NED``, velocity + yaw rate (like MAVSDK's
  ``VelocityBodyYawspeed``);
* ``frame="ned"``: ``MAV_FRAME_LOCAL_NED``, velocity + absolute yaw (like MAVSDK's
  ``VelocityNedYaw``): the body command is rotated by the measured yaw and the yaw setpoint is
  the measured yaw advanced by ``yaw_rate * control_dt``.

These are the only two frames PX4 accepts in SET_POSITION_TARGET_LOCAL_NED; it drops others
(``MAV_FRAME_BODY_OFFSET_NED`` included) without counting them as offboard keep-alives, so they
are refused here.

:class:`Px4Swarm` runs a controller on many links: :meth:`Px4Swarm.start` streams zero setpoints,
arms each vehicle (``MAV_CMD_COMPONENT_ARM_DISARM``, waiting for COMMAND_ACK) and switches it to
OFFBOARD (``MAV_CMD_DO_SET_MODE``, PX4 custom main mode 6, waiting for COMMAND_ACK and for a
HEARTBEAT showing it) while still streaming; :meth:`Px4Swarm.step` reads telemetry into
``Perception.own_velocity`` / ``own_yaw_rate``, calls the controller and sends the setpoints. A
vehicle whose perception has not been fresh for ``perception_timeout_s`` is sent zero velocity
and zero yaw rate (hold) until perception returns. A vehicle that leaves OFFBOARD, disarms or
whose heartbeat stops for ``heartbeat_timeout_s`` is a *fault*: it is held and never re-engaged,
and :meth:`Px4Swarm.step` raises :class:`Px4Error` (``on_fault="raise"``) or flies on without
it (``on_fault="hold"``, reported in :attr:`Px4Swarm.faults`).

Written on ``pymavlink`` (pure Python, the ``px4`` extra); checked against MAVSDK 4.x in both
directions (tests/closed_loop/test_px4_mavsdk.py, docs/px4.md).
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from vgswarm.adapters.common import (
    OwnMotion,
    body_to_frd,
    empty_perception,
    frd_to_ned,
    with_own_motion,
    yaw_rate_to_ned,
)
from vgswarm.interface import Command, Controller, Mission, Perception

PX4_MAIN_MODE_OFFBOARD = 6
PX4_MAIN_MODES = {
    1: "MANUAL",
    2: "ALTCTL",
    3: "POSCTL",
    4: "AUTO",
    5: "ACRO",
    6: "OFFBOARD",
    7: "STABILIZED",
    8: "RATTITUDE",
}
PX4_AUTO_SUB_MODES = {
    1: "READY",
    2: "TAKEOFF",
    3: "LOITER",
    4: "MISSION",
    5: "RTL",
    6: "LAND",
    8: "FOLLOW_TARGET",
    9: "PRECLAND",
}
MAV_FRAME_LOCAL_NED = 1
MAV_FRAME_BODY_NED = 8
MAV_FRAME_BODY_OFFSET_NED = 9  # not accepted by PX4: refused (see _REFUSED_FRAMES)
FRAMES = {"ned": MAV_FRAME_LOCAL_NED, "body": MAV_FRAME_BODY_NED}
_REFUSED_FRAMES = {
    "body_offset": "MAV_FRAME_BODY_OFFSET_NED (9) is dropped by PX4's receiver of "
    "SET_POSITION_TARGET_LOCAL_NED ('coordinate frame unsupported'), so the vehicle would fall "
    "out of offboard; "
    "use frame='body' (MAV_FRAME_BODY_NED, 8) for body-frame velocities"
}
ON_FAULT = ("raise", "hold")

# POSITION_TARGET_TYPEMASK bits: ignore x, y, z (1, 2, 4), ax, ay, az (64, 128, 256), yaw
# (1024), yaw rate (2048). Velocity bits (8, 16, 32) stay clear: velocity is used.
_IGNORE_POSITION = 1 | 2 | 4
_IGNORE_ACCEL = 64 | 128 | 256
TYPE_MASK_VELOCITY_YAW_RATE = _IGNORE_POSITION | _IGNORE_ACCEL | 1024  # 1479
TYPE_MASK_VELOCITY_YAW = _IGNORE_POSITION | _IGNORE_ACCEL | 2048  # 2503


class Px4Error(RuntimeError):
    """A vehicle did not answer, refused a command, dropped out of offboard or went silent.

    ``faults`` maps the index of each faulty vehicle to what happened (empty for errors of a
    single command).
    """

    def __init__(self, message: str, faults: dict[int, str] | None = None) -> None:
        super().__init__(message)
        self.faults = dict(faults or {})


def mode_name(main_mode: int, sub_mode: int = 0) -> str:
    """A PX4 custom mode as text, e.g. ``OFFBOARD`` or ``AUTO.LOITER``."""
    name = PX4_MAIN_MODES.get(main_mode, f"mode {main_mode}")
    if main_mode == 4 and sub_mode:
        name += "." + PX4_AUTO_SUB_MODES.get(sub_mode, str(sub_mode))
    return name


def _mavutil():
    os.environ.setdefault("MAVLINK20", "1")
    try:
        from pymavlink import mavutil
    except ImportError as err:  # pragma: no cover - exercised only without the extra
        raise ImportError("the PX4 adapter needs pymavlink: pip install 'vgswarm[px4]'") from err
    return mavutil


@dataclass
class VehicleState:
    """What a link knows about its vehicle from telemetry (NED)."""

    system: int = 0
    heartbeat_s: float = -np.inf  # monotonic time of the last HEARTBEAT
    armed: bool = False
    main_mode: int = 0
    sub_mode: int = 0
    position_ned: np.ndarray = field(default_factory=lambda: np.zeros(3))
    velocity_ned: np.ndarray = field(default_factory=lambda: np.zeros(3))
    yaw: float = 0.0
    yaw_rate: float = 0.0
    position_s: float = -np.inf
    attitude_s: float = -np.inf
    boot_ms: int = 0


class Px4Link:
    """One MAVLink connection to one PX4 vehicle.

    ``address`` is a pymavlink connection string: ``udpin:0.0.0.0:14540`` for PX4 SITL (PX4
    sends to the offboard port), ``udpout:HOST:PORT`` to a vehicle that waits for us, or a serial
    device. ``system`` is the vehicle's MAVLink system id (0: take it from its first heartbeat).
    """

    def __init__(
        self,
        address: str,
        system: int = 0,
        frame: str = "body",
        source_system: int = 245,
        ack_timeout_s: float = 3.0,
    ) -> None:
        if frame in _REFUSED_FRAMES:
            raise ValueError(f"frame {frame!r}: {_REFUSED_FRAMES[frame]}")
        if frame not in FRAMES:
            raise ValueError(f"frame {frame!r}: choose one of {sorted(FRAMES)}")
        self._mu = _mavutil()
        self.mavlink = self._mu.mavlink
        self.address = address
        self.frame = frame
        self.ack_timeout_s = ack_timeout_s
        self.conn = self._mu.mavlink_connection(
            address, source_system=source_system, source_component=191, dialect="common"
        )
        self.state = VehicleState(system=system)
        self._acks: dict[int, int] = {}
        self._t0 = time.monotonic()
        self._last_gcs_heartbeat = -np.inf
        self._last_setpoint: tuple[np.ndarray, float] = (np.zeros(3), 0.0)

    # ------------------------------------------------------------------ receiving
    def pump(self, timeout_s: float = 0.0) -> None:
        """Handle every message received so far (waiting up to ``timeout_s`` for the first)."""
        self._heartbeat_out()
        msg = self.conn.recv_match(blocking=timeout_s > 0, timeout=timeout_s or None)
        while msg is not None:
            self._handle(msg)
            msg = self.conn.recv_match(blocking=False)

    def _handle(self, msg: Any) -> None:
        kind = msg.get_type()
        src = msg.get_srcSystem()
        st = self.state
        if kind == "HEARTBEAT":
            if msg.autopilot == self.mavlink.MAV_AUTOPILOT_INVALID or msg.type in (
                self.mavlink.MAV_TYPE_GCS,
                self.mavlink.MAV_TYPE_ONBOARD_CONTROLLER,
            ):
                return
            if st.system == 0:
                st.system = src
            if src != st.system:
                return
            st.heartbeat_s = time.monotonic()
            st.armed = bool(msg.base_mode & self.mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
            st.main_mode = (msg.custom_mode >> 16) & 0xFF
            st.sub_mode = (msg.custom_mode >> 24) & 0xFF
            return
        if st.system and src != st.system:
            return
        if kind == "LOCAL_POSITION_NED":
            st.position_ned = np.array([msg.x, msg.y, msg.z], dtype=float)
            st.velocity_ned = np.array([msg.vx, msg.vy, msg.vz], dtype=float)
            st.position_s, st.boot_ms = time.monotonic(), int(msg.time_boot_ms)
        elif kind == "ATTITUDE":
            st.yaw, st.yaw_rate = float(msg.yaw), float(msg.yawspeed)
            st.attitude_s = time.monotonic()
        elif kind == "COMMAND_ACK":
            self._acks[int(msg.command)] = int(msg.result)

    def _heartbeat_out(self, period_s: float = 0.5) -> None:
        now = time.monotonic()
        if now - self._last_gcs_heartbeat >= period_s:
            self._last_gcs_heartbeat = now
            self.conn.mav.heartbeat_send(
                self.mavlink.MAV_TYPE_ONBOARD_CONTROLLER,
                self.mavlink.MAV_AUTOPILOT_INVALID,
                0,
                0,
                self.mavlink.MAV_STATE_ACTIVE,
            )

    @property
    def mode(self) -> str:
        """The vehicle's mode as its last HEARTBEAT reported it (``OFFBOARD``, ``AUTO.LOITER``)."""
        return mode_name(self.state.main_mode, self.state.sub_mode)

    @property
    def in_offboard(self) -> bool:
        """Armed and in OFFBOARD at the last HEARTBEAT."""
        return self.state.armed and self.state.main_mode == PX4_MAIN_MODE_OFFBOARD

    def wait_heartbeat(self, timeout_s: float = 10.0) -> None:
        """Wait for the vehicle's first HEARTBEAT; :class:`Px4Error` after ``timeout_s``."""
        deadline = time.monotonic() + timeout_s
        while self.state.heartbeat_s == -np.inf:
            if time.monotonic() > deadline:
                raise Px4Error(f"no heartbeat from a vehicle on {self.address} in {timeout_s} s")
            self.pump(0.05)

    def motion(self) -> OwnMotion:
        st = self.state
        return OwnMotion(
            st.boot_ms * 1e-3, st.position_ned.copy(), st.velocity_ned.copy(), st.yaw, st.yaw_rate
        )

    # ------------------------------------------------------------------ commands
    def command(self, command: int, *params: float, keepalive: bool = True) -> None:
        """COMMAND_LONG to the vehicle; wait for COMMAND_ACK, resending every second.

        With ``keepalive`` the last setpoint keeps streaming while waiting (PX4 leaves offboard,
        and refuses to enter it, when setpoints stop for more than about half a second).
        """
        p = [float(v) for v in params] + [0.0] * (7 - len(params))
        self._acks.pop(command, None)
        deadline = time.monotonic() + self.ack_timeout_s
        confirmation, next_send = 0, 0.0
        while command not in self._acks:
            now = time.monotonic()
            if now > deadline:
                raise Px4Error(f"no COMMAND_ACK for command {command} from {self.address}")
            if now >= next_send:
                self.conn.mav.command_long_send(self.state.system, 1, command, confirmation, *p)
                confirmation, next_send = min(confirmation + 1, 255), now + 1.0
            if keepalive:
                self.resend()
            self.pump(0.02)
        result = self._acks.pop(command)
        if result != self.mavlink.MAV_RESULT_ACCEPTED:
            raise Px4Error(f"command {command} refused by {self.address} (MAV_RESULT {result})")

    def arm(self, arm: bool = True) -> None:
        self.command(self.mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1.0 if arm else 0.0)

    def set_offboard(self) -> None:
        self.command(
            self.mavlink.MAV_CMD_DO_SET_MODE,
            self.mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
            PX4_MAIN_MODE_OFFBOARD,
        )

    def send_velocity(self, velocity_body: np.ndarray, yaw_rate: float, dt: float = 0.05) -> None:
        """Send one setpoint: vgswarm body velocity (right, nose, up) and yaw rate (CCW)."""
        v = np.asarray(velocity_body, dtype=float)
        self._last_setpoint = (v.copy(), float(yaw_rate))
        frd = body_to_frd(v)
        rate_ned = float(yaw_rate_to_ned(yaw_rate))
        frame = FRAMES[self.frame]
        if frame == MAV_FRAME_LOCAL_NED:
            vel = frd_to_ned(frd, self.state.yaw)
            yaw = float(
                np.arctan2(
                    np.sin(self.state.yaw + rate_ned * dt), np.cos(self.state.yaw + rate_ned * dt)
                )
            )
            mask, rate_ned = TYPE_MASK_VELOCITY_YAW, 0.0
        else:
            vel, yaw, mask = frd, 0.0, TYPE_MASK_VELOCITY_YAW_RATE
        ms = int((time.monotonic() - self._t0) * 1000) & 0xFFFFFFFF
        self.conn.mav.set_position_target_local_ned_send(
            ms,
            self.state.system,
            1,
            frame,
            mask,
            0.0,
            0.0,
            0.0,
            float(vel[0]),
            float(vel[1]),
            float(vel[2]),
            0.0,
            0.0,
            0.0,
            yaw,
            rate_ned,
        )

    def hold(self) -> None:
        """Zero velocity and yaw rate: hover where the vehicle is."""
        self.send_velocity(np.zeros(3), 0.0)

    def resend(self) -> None:
        v, r = self._last_setpoint
        self.send_velocity(v, r)

    def close(self) -> None:
        self.conn.close()


PerceptionSource = Callable[
    [float, list[OwnMotion]], "Perception | tuple[Perception, np.ndarray] | None"
]


class Px4Swarm:
    """A vgswarm controller flying ``links`` in offboard velocity control, one tick per call.

    ``perception_source(time_s, motions)`` returns the swarm's
    :class:`~vgswarm.interface.Perception` (all rows fresh), a ``(perception, fresh)`` pair with
    a per-vehicle bool mask, or ``None`` (nothing fresh). Own motion in it is overwritten by
    telemetry. Vehicles without fresh perception for ``perception_timeout_s`` hold (zero
    velocity); ``failsafe`` tells which did at the last tick.

    Each tick also checks every vehicle: still armed and in OFFBOARD at its last HEARTBEAT, and a
    HEARTBEAT within ``heartbeat_timeout_s`` (PX4 sends one a second; 3 s is MAVSDK's
    connection timeout). A vehicle failing either is held from then on (zero setpoints, no
    attempt to re-engage OFFBOARD: the pilot or PX4's failsafe has it) and recorded in
    ``faults``; with ``on_fault="raise"`` the tick then raises :class:`Px4Error` naming them,
    with ``"hold"`` the others fly on.
    """

    def __init__(
        self,
        links: Sequence[Px4Link],
        controller: Controller,
        mission: Mission,
        perception_source: PerceptionSource,
        perception_timeout_s: float = 0.5,
        prestream_s: float = 1.5,
        heartbeat_timeout_s: float = 3.0,
        on_fault: str = "raise",
        seed: int = 0,
    ) -> None:
        if on_fault not in ON_FAULT:
            raise ValueError(f"on_fault {on_fault!r}: choose one of {list(ON_FAULT)}")
        if heartbeat_timeout_s <= 0:
            raise ValueError(f"heartbeat_timeout_s must be positive, not {heartbeat_timeout_s}")
        self.links = list(links)
        self.controller = controller
        self.mission = mission
        self.perception_source = perception_source
        self.perception_timeout_s = float(perception_timeout_s)
        # PX4 (v1.14 docs) switches to OFFBOARD only after more than 1 s of setpoints.
        self.prestream_s = float(prestream_s)
        self.heartbeat_timeout_s = float(heartbeat_timeout_s)
        self.on_fault = on_fault
        self.rng = np.random.default_rng(seed)
        n = len(self.links)
        self.last_fresh = np.full(n, time.monotonic())
        self.failsafe = np.zeros(n, dtype=bool)
        self.faults: dict[int, str] = {}
        self._t0 = time.monotonic()
        self._next_tick = None

    @property
    def lost(self) -> np.ndarray:
        """Which vehicles had a fault (left OFFBOARD, disarmed, went silent): ``(n,)`` bool."""
        mask = np.zeros(len(self.links), dtype=bool)
        mask[list(self.faults)] = True
        return mask

    def start(self, heartbeat_timeout_s: float = 10.0) -> None:
        """Wait for heartbeats, run the controller once (warm-up), stream zero setpoints, arm,
        switch to OFFBOARD and wait until every vehicle's HEARTBEAT shows it armed in OFFBOARD;
        reset the controller."""
        for link in self.links:
            link.wait_heartbeat(heartbeat_timeout_s)
        # One tick before flying: a first act() may compile kernels for many seconds, far longer
        # than PX4 waits for the next setpoint in OFFBOARD (COM_OF_LOSS_T).
        n = len(self.links)
        self.controller.reset(n, self.mission, self.rng)
        motions = [link.motion() for link in self.links]
        self.controller.act(empty_perception(n, 0.0, motions), np.ones(n, dtype=bool))
        self._stream_for(self.prestream_s)
        for link in self.links:
            link.arm(True)
        for link in self.links:
            link.set_offboard()
        # The ACK comes before the next HEARTBEAT: wait for it so that step() judges the mode
        # on what the vehicle reports, not on a heartbeat sent before the switch.
        wait_s = max(link.ack_timeout_s for link in self.links)
        self._stream_for(wait_s, until=lambda: all(link.in_offboard for link in self.links))
        slow = [i for i, link in enumerate(self.links) if not link.in_offboard]
        if slow:
            what = ", ".join(
                f"vehicle {i} ({self.links[i].address}): {self._describe(i)}" for i in slow
            )
            raise Px4Error(
                f"OFFBOARD accepted but not reported by HEARTBEAT within {wait_s} s: {what}",
                {i: self._describe(i) for i in slow},
            )
        self.controller.reset(len(self.links), self.mission, self.rng)
        self._t0 = time.monotonic()
        self.last_fresh[:] = self._t0
        self.failsafe[:] = False
        self.faults = {}

    def _stream_for(self, seconds: float, until: Callable[[], bool] | None = None) -> None:
        end = time.monotonic() + seconds
        while True:
            for link in self.links:
                link.hold()
                link.pump()
            if time.monotonic() >= end or (until is not None and until()):
                return
            time.sleep(min(0.05, self.mission.control_dt))

    def _describe(self, i: int) -> str:
        st = self.links[i].state
        return f"{'armed' if st.armed else 'disarmed'}, mode {self.links[i].mode}"

    def check(self) -> dict[int, str]:
        """New faults since the last check: ``{vehicle: what happened}`` (also in ``faults``)."""
        now = time.monotonic()
        new: dict[int, str] = {}
        for i, link in enumerate(self.links):
            if i in self.faults:
                continue
            silent = now - link.state.heartbeat_s
            if silent > self.heartbeat_timeout_s:
                new[i] = f"no HEARTBEAT for {silent:.1f} s (timeout {self.heartbeat_timeout_s} s)"
            elif not link.state.armed:
                new[i] = f"disarmed (mode {link.mode})"
            elif link.state.main_mode != PX4_MAIN_MODE_OFFBOARD:
                new[i] = f"left OFFBOARD, now in {link.mode}"
        self.faults.update(new)
        return new

    def step(self) -> Command:
        """Read telemetry, check modes and heartbeats, sense, act, send; then sleep to keep
        the control rate. Raises :class:`Px4Error` on a fault when ``on_fault="raise"``."""
        for link in self.links:
            link.pump()
        new = self.check()
        if new and self.on_fault == "raise":
            for link in self.links:  # leave every vehicle holding, not flying the last command
                link.hold()
            what = "; ".join(
                f"vehicle {i} ({self.links[i].address}): {why}" for i, why in sorted(new.items())
            )
            raise Px4Error(f"stopped flying: {what}", self.faults)
        now = time.monotonic()
        t = now - self._t0
        motions = [link.motion() for link in self.links]
        n = len(self.links)
        got = self.perception_source(t, motions)
        if got is None:
            perception, fresh = empty_perception(n, t), np.zeros(n, dtype=bool)
        elif isinstance(got, tuple):
            perception, fresh = got[0], np.asarray(got[1], dtype=bool)
        else:
            perception, fresh = got, np.ones(n, dtype=bool)
        perception = with_own_motion(perception, motions)
        self.last_fresh[fresh] = now
        self.failsafe = (now - self.last_fresh > self.perception_timeout_s) | self.lost
        active = ~self.failsafe
        command = self.controller.act(perception, active)
        for i, link in enumerate(self.links):
            if self.failsafe[i]:
                link.hold()
            else:
                link.send_velocity(
                    command.velocity[i], float(command.yaw_rate[i]), self.mission.control_dt
                )
        self._pace()
        return command

    def _pace(self) -> None:
        dt = self.mission.control_dt
        now = time.monotonic()
        self._next_tick = (now if self._next_tick is None else self._next_tick) + dt
        if self._next_tick > now:
            time.sleep(self._next_tick - now)
        else:
            self._next_tick = now

    def run(self, ticks: int) -> list[Command]:
        """``ticks`` calls of :meth:`step`."""
        return [self.step() for _ in range(ticks)]

    def stop(self) -> None:
        """Send every vehicle one hold setpoint; when the stream then stops, PX4 leaves
        OFFBOARD by its offboard-loss failsafe (``COM_OF_LOSS_T``, then ``COM_OBL_RC_ACT``)."""
        for link in self.links:
            link.hold()
