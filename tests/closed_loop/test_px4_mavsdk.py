"""Interoperability with MAVSDK 4.x (the PX4 project's own MAVLink library), both directions.

* A MAVSDK client (Action, Telemetry, Offboard: the code PX4 users fly with) flies
  :class:`~vgswarm.adapters.fakes.FakePx4`, over the ``udpin`` path of docs/px4.md.
* The adapter (:class:`~vgswarm.adapters.px4.Px4Swarm`) flies an autopilot made of MAVSDK's
  server plugins (ActionServer, TelemetryServer, MavlinkDirectServer to see the setpoints).

mavsdk 4.x is a ctypes binding to the C++ library it ships (``libcmavsdk.so``), run in-process:
no ``mavsdk_server`` is started. The tests skip only if that library cannot be loaded here.
"""

import socket
import threading
import time

import numpy as np
import pytest

pytest.importorskip("pymavlink")
try:
    import mavsdk
    from mavsdk import ComponentType, Configuration, Mavsdk
except OSError as err:  # the bundled libcmavsdk.so does not load on this platform
    pytest.skip(f"mavsdk's native library cannot run here: {err}", allow_module_level=True)
except ImportError:
    pytest.skip("mavsdk is not installed: pip install 'vgswarm[dev]'", allow_module_level=True)

from vgswarm.adapters.common import empty_perception
from vgswarm.adapters.fakes import PX4_MAIN_MODE_AUTO, PX4_MAIN_MODE_OFFBOARD, FakePx4
from vgswarm.adapters.px4 import MAV_FRAME_BODY_NED, Px4Link, Px4Swarm
from vgswarm.interface import Command, Mission

MISSION = Mission(
    control_dt=0.05,
    max_speed=3.0,
    min_speed=0.0,
    safe_distance=3.0,
    altitude=2.0,
    sensing_range=20.0,
)


@pytest.fixture(autouse=True)
def mavsdk_logs():
    """MAVSDK's log lines, kept (and out of the test output) to explain a failure."""
    lines: list[str] = []

    def keep(level, message, file, line):
        lines.append(f"[{level.name}] {message}")
        return True  # do not print

    mavsdk.log_subscribe(keep)
    yield lines
    mavsdk.log_unsubscribe()


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_for(condition, timeout_s: float, what: str):
    """Poll ``condition()`` until it is truthy; fail the test naming ``what`` otherwise."""
    deadline = time.monotonic() + timeout_s
    while True:
        value = condition()
        if value:
            return value
        if time.monotonic() > deadline:
            pytest.fail(f"{what}: not within {timeout_s} s")
        time.sleep(0.02)


def test_mavsdk_client_flies_the_fake_px4(mavsdk_logs):
    from mavsdk.plugins.action import Action
    from mavsdk.plugins.offboard import Offboard, OffboardError, VelocityBodyYawspeed
    from mavsdk.plugins.telemetry import FlightMode, Telemetry

    port = free_udp_port()
    with FakePx4(send_to=port, heartbeat_hz=5) as fake:
        fake.velocity_ned, fake.position_ned, fake.yaw = (1.0, 0.5, -0.25), (3.0, 4.0, -5.0), 0.3
        gcs = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
        try:
            # The udpin path of docs/px4.md: the vehicle streams to the port before anyone talks.
            assert gcs.add_any_connection(f"udpin://127.0.0.1:{port}") == 0
            vehicle = gcs.first_autopilot(5.0)
            assert vehicle is not None, "\n".join(mavsdk_logs[-20:])
            assert vehicle.autopilot_type() == mavsdk.Autopilot.PX4
            assert vehicle.get_system_id() == 1
            telemetry, action, offboard = Telemetry(vehicle), Action(vehicle), Offboard(vehicle)

            # Telemetry: LOCAL_POSITION_NED, GLOBAL_POSITION_INT, ATTITUDE, HEARTBEAT, SYS_STATUS.
            pv = wait_for(
                lambda: (p := telemetry.position_velocity_ned()).velocity.north_m_s and p,
                3,
                "position_velocity_ned",
            )
            assert (pv.position.north_m, pv.position.east_m, pv.position.down_m) == (3, 4, -5)
            assert pv.velocity.east_m_s == pytest.approx(0.5)
            position = wait_for(lambda: (p := telemetry.position()).latitude_deg and p, 3, "gps")
            assert position.latitude_deg == pytest.approx(47.397742 + 3 / 111_319.5, abs=1e-6)
            assert position.relative_altitude_m == pytest.approx(5.0)
            wait_for(lambda: telemetry.attitude_euler().yaw_deg > 17, 3, "attitude yaw 17.2 deg")
            assert telemetry.flight_mode() == FlightMode.POSCTL and not telemetry.armed()
            wait_for(lambda: telemetry.health().is_armable, 3, "armable from SYS_STATUS")

            action.arm()
            wait_for(telemetry.armed, 3, "armed in HEARTBEAT")

            # Offboard: a setpoint starts MAVSDK's 20 Hz stream; PX4 (and the fake) refuse
            # OFFBOARD until it has run for more than a second.
            offboard.set_velocity_body(VelocityBodyYawspeed(1.0, 0.5, -0.2, 10.0))
            with pytest.raises(OffboardError, match="COMMAND_DENIED"):
                offboard.start()
            time.sleep(1.2)
            offboard.start()
            wait_for(lambda: telemetry.flight_mode() == FlightMode.OFFBOARD, 3, "OFFBOARD")
            assert offboard.is_active()
            time.sleep(0.3)
            flown = fake.setpoints[fake.offboard_since :]
            assert len(flown) >= 4 and all(s["received_mode"] == 6 for s in flown)
            last = flown[-1]
            assert last["coordinate_frame"] == MAV_FRAME_BODY_NED and last["type_mask"] == 1479
            assert [last["vx"], last["vy"], last["vz"]] == pytest.approx([1.0, 0.5, -0.2])
            assert last["yaw_rate"] == pytest.approx(np.radians(10.0))

            # Stop: MAVSDK switches to Hold (AUTO.LOITER) and must read it back as HOLD, not
            # UNKNOWN: the fake keeps the sub mode.
            offboard.stop()
            wait_for(lambda: telemetry.flight_mode() == FlightMode.HOLD, 3, "HOLD after stop")
            assert (fake.main_mode, fake.sub_mode) == (PX4_MAIN_MODE_AUTO, 3)
            action.disarm()
            wait_for(lambda: not telemetry.armed(), 3, "disarmed")
        finally:
            gcs.destroy()
    commands = {c for c, _ in fake.commands}
    assert {400, 176, 512} <= commands  # arm/disarm, set mode, request message
    assert ("arm", True) in fake.events and ("arm", False) in fake.events


class Constant:
    """Commands (right 1, nose 2, up 0.5) m/s and 0.1 rad/s CCW; remembers what it saw."""

    name = "constant"

    def reset(self, n, mission, rng):
        self.n, self.seen = n, []

    def act(self, perception, active):
        self.seen.append(perception)
        return Command(
            np.tile([1.0, 2.0, 0.5], (self.n, 1)),
            np.full(self.n, 0.1),
            np.zeros(self.n, dtype=np.int8),
        )


class MavsdkAutopilot:
    """An autopilot made of MAVSDK's server plugins on ``udpin://127.0.0.1:port``.

    ActionServer answers arming and mode changes (and puts them in MAVSDK's HEARTBEAT),
    TelemetryServer streams position, velocity and attitude from a thread, MavlinkDirectServer
    hands over every SET_POSITION_TARGET_LOCAL_NED as MAVSDK decoded it.
    """

    def __init__(self, port: int) -> None:
        from mavsdk.plugins.action_server import ActionServer, AllowableFlightModes
        from mavsdk.plugins.mavlink_direct_server import MavlinkDirectServer
        from mavsdk.plugins.telemetry_server import TelemetryServer

        self.mavsdk = Mavsdk(Configuration.create_with_component_type(ComponentType.AUTOPILOT))
        assert self.mavsdk.add_any_connection(f"udpin://127.0.0.1:{port}") == 0
        component = self.mavsdk.server_component()
        self.action = ActionServer(component)
        self.telemetry = TelemetryServer(component)
        self.direct = MavlinkDirectServer(component)
        self.action.set_armable(True, True)
        self.action.set_disarmable(True, True)
        self.action.set_allowable_flight_modes(
            AllowableFlightModes(can_auto_mode=True, can_guided_mode=True)
        )
        self.events: list[tuple[str, object]] = []
        self.setpoints: list[str] = []
        self.action.subscribe_arm_disarm(lambda r, d, _: self.events.append(("arm", r, d.arm)))
        self.action.subscribe_flight_mode_change(lambda r, m, _: self.events.append(("mode", r, m)))
        self.direct.subscribe_message(
            "SET_POSITION_TARGET_LOCAL_NED", lambda m, _: self.setpoints.append(m.fields_json)
        )
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._publish, daemon=True)
        self._thread.start()

    def _publish(self) -> None:
        from mavsdk.plugins import telemetry_server as ts

        while not self._stop.is_set():
            # Heading east (yaw 90 deg), moving north at 1 m/s: to the vehicle, moving left.
            self.telemetry.publish_position_velocity_ned(
                ts.PositionVelocityNed(ts.PositionNed(1.0, 2.0, -3.0), ts.VelocityNed(1.0, 0, 0))
            )
            self.telemetry.publish_attitude(
                ts.EulerAngle(0.0, 0.0, 90.0, 0), ts.AngularVelocityBody(0.0, 0.0, 0.2)
            )
            time.sleep(0.02)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5)
        self.mavsdk.destroy()


def test_adapter_flies_a_mavsdk_autopilot(mavsdk_logs):
    import json

    from mavsdk.plugins.action_server import ActionServerResult, FlightMode

    port = free_udp_port()
    autopilot = MavsdkAutopilot(port)
    try:
        link = Px4Link(f"udpout:127.0.0.1:{port}")
        ctrl = Constant()
        swarm = Px4Swarm(
            [link], ctrl, MISSION, lambda t, m: empty_perception(len(m), t), prestream_s=0.3
        )
        swarm.start()  # returns only once MAVSDK's HEARTBEAT shows armed + OFFBOARD
        assert link.in_offboard and link.state.main_mode == PX4_MAIN_MODE_OFFBOARD
        swarm.run(10)
        swarm.stop()
        n_seen = len(autopilot.setpoints)
        link.close()
    finally:
        autopilot.close()
    ok = ActionServerResult.SUCCESS
    assert autopilot.events == [("arm", ok, True), ("mode", ok, FlightMode.OFFBOARD)], "\n".join(
        mavsdk_logs[-20:]
    )
    assert not swarm.faults
    # MAVSDK decoded the setpoints: body frame, velocity + yaw rate, FRD (2, 1, -0.5), -0.1.
    assert n_seen >= 10
    last = json.loads(autopilot.setpoints[-2])  # the one before stop()'s hold
    assert last["coordinate_frame"] == MAV_FRAME_BODY_NED and last["type_mask"] == 1479
    assert [last["vx"], last["vy"], last["vz"]] == pytest.approx([2.0, 1.0, -0.5])
    assert last["yaw_rate"] == pytest.approx(-0.1)
    assert json.loads(autopilot.setpoints[-1])["vx"] == 0.0
    # TelemetryServer's messages became the controller's own motion.
    seen = ctrl.seen[-1]
    assert np.allclose(seen.own_velocity, [[-1.0, 0.0, 0.0]], atol=1e-5)
    assert np.allclose(seen.own_yaw_rate, [-0.2], atol=1e-5)
