"""PX4 adapter against a fake PX4 peer on loopback UDP (pymavlink); live SITL on request.

The fake keeps PX4's offboard rules (more than 1 s of setpoints before OFFBOARD, Hold when they
stop for 0.5 s, frames 1 and 8 only), so every start here streams for more than a second.
"""

import os
import time

import numpy as np
import pytest

pytest.importorskip("pymavlink")

from vgswarm.adapters.common import empty_perception
from vgswarm.adapters.fakes import (
    PX4_AUTO_SUB_MODE_LOITER,
    PX4_MAIN_MODE_AUTO,
    PX4_MAIN_MODE_OFFBOARD,
    PX4_MAIN_MODE_POSCTL,
    FakePx4,
)
from vgswarm.adapters.px4 import (
    MAV_FRAME_BODY_NED,
    MAV_FRAME_BODY_OFFSET_NED,
    MAV_FRAME_LOCAL_NED,
    TYPE_MASK_VELOCITY_YAW,
    TYPE_MASK_VELOCITY_YAW_RATE,
    Px4Error,
    Px4Link,
    Px4Swarm,
)
from vgswarm.interface import Command, Mission

MISSION = Mission(
    control_dt=0.02,
    max_speed=3.0,
    min_speed=0.0,
    safe_distance=3.0,
    altitude=2.0,
    sensing_range=20.0,
)
VELOCITY_BITS = 8 | 16 | 32
PRESTREAM_S = 1.1  # just over PX4's (and the fake's) 1 s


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


def nothing(t, motions):
    return empty_perception(len(motions), t)


def test_arm_offboard_and_body_setpoints():
    with FakePx4() as fake:
        fake.velocity_ned, fake.yaw, fake.yaw_rate = (1.0, 0.0, 0.0), np.pi / 2, 0.2
        link = Px4Link(fake.address, frame="body")
        ctrl = Constant()
        swarm = Px4Swarm([link], ctrl, MISSION, nothing)  # default prestream_s, 1 Hz heartbeats
        swarm.start()
        swarm.run(5)
        link.close()
    kinds = [k for k, _ in fake.events]
    # Setpoints were streaming before any command; arming came before OFFBOARD.
    assert kinds[0] == "setpoint"
    assert kinds.index("arm") < kinds.index("mode")
    assert ("arm", True) in fake.events and ("mode", PX4_MAIN_MODE_OFFBOARD) in fake.events
    assert fake.offboard_since >= 50  # > 1 s of setpoints at 50 Hz before OFFBOARD
    assert link.mode == "OFFBOARD" and link.in_offboard
    flown = fake.setpoints[fake.offboard_since :]
    assert all(s["received_armed"] and s["received_mode"] == PX4_MAIN_MODE_OFFBOARD for s in flown)
    last = fake.setpoints[-1]
    assert last["coordinate_frame"] == MAV_FRAME_BODY_NED
    assert last["type_mask"] == TYPE_MASK_VELOCITY_YAW_RATE == 1479
    assert last["type_mask"] & VELOCITY_BITS == 0  # velocity used, position/accel/yaw ignored
    assert last["target_system"] == 1
    # vgswarm body (right 1, nose 2, up 0.5) -> FRD (2, 1, -0.5); CCW 0.1 -> NED -0.1.
    assert np.allclose([last["vx"], last["vy"], last["vz"]], [2.0, 1.0, -0.5], atol=1e-6)
    assert np.isclose(last["yaw_rate"], -0.1, atol=1e-6)
    # Telemetry became own motion: heading east, moving north = moving left.
    seen = ctrl.seen[-1]
    assert np.allclose(seen.own_velocity, [[-1.0, 0.0, 0.0]], atol=1e-6)
    assert np.allclose(seen.own_yaw_rate, [-0.2], atol=1e-6)


def test_ned_frame_velocity_and_yaw():
    with FakePx4(heartbeat_hz=5) as fake:
        fake.yaw = np.pi / 2
        link = Px4Link(fake.address, frame="ned")
        swarm = Px4Swarm([link], Constant(), MISSION, nothing, prestream_s=PRESTREAM_S)
        swarm.start()
        swarm.run(3)
        link.close()
    last = fake.setpoints[-1]
    assert last["coordinate_frame"] == MAV_FRAME_LOCAL_NED
    assert last["type_mask"] == TYPE_MASK_VELOCITY_YAW == 2503
    # Facing east: forward 2 -> east 2, right 1 -> south (north -1), up 0.5 -> down -0.5.
    assert np.allclose([last["vx"], last["vy"], last["vz"]], [-1.0, 2.0, -0.5], atol=1e-5)
    assert np.isclose(last["yaw"], np.pi / 2 - 0.1 * MISSION.control_dt, atol=1e-5)


def test_body_offset_frame_is_refused():
    # PX4 drops MAV_FRAME_BODY_OFFSET_NED setpoints: the adapter refuses the frame up front.
    with pytest.raises(ValueError, match=r"MAV_FRAME_BODY_OFFSET_NED \(9\).*frame='body'"):
        Px4Link("udpout:127.0.0.1:9", frame="body_offset")
    with pytest.raises(ValueError, match="choose one of"):
        Px4Link("udpout:127.0.0.1:9", frame="enu")


def _raw_client(fake):
    """A bare pymavlink GCS on the fake, to send what the adapter never sends."""
    from pymavlink import mavutil

    conn = mavutil.mavlink_connection(fake.address, source_system=250, dialect="common")
    conn.mav.heartbeat_send(6, 8, 0, 0, 4)  # GCS, no autopilot: makes the fake stream to us
    assert conn.wait_heartbeat(timeout=5) is not None
    return conn


def _stream(conn, seconds, frame, rate_hz=50):
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        conn.mav.set_position_target_local_ned_send(
            0, 1, 1, frame, TYPE_MASK_VELOCITY_YAW_RATE, 0, 0, 0, 1.0, 0, 0, 0, 0, 0, 0, 0
        )
        time.sleep(1 / rate_hz)


def _command(conn, command, *params):
    p = [float(v) for v in params] + [0.0] * (7 - len(params))
    conn.mav.command_long_send(1, 1, command, 0, *p)
    ack = conn.recv_match(type="COMMAND_ACK", blocking=True, timeout=3)
    assert ack is not None and ack.command == command
    return ack.result


def test_fake_keeps_px4_offboard_rules():
    from pymavlink import mavutil

    m = mavutil.mavlink
    with FakePx4(heartbeat_hz=5) as fake:
        conn = _raw_client(fake)
        offboard = (m.MAV_CMD_DO_SET_MODE, m.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 6)
        # Frame 9 setpoints are dropped: not recorded, not a keep-alive.
        _stream(conn, 1.3, MAV_FRAME_BODY_OFFSET_NED)
        assert _command(conn, *offboard) == m.MAV_RESULT_DENIED
        assert not fake.setpoints and len(fake.ignored) > 20
        # Half a second of frame 8 is too short, more than a second is enough.
        _stream(conn, 0.5, MAV_FRAME_BODY_NED)
        assert _command(conn, *offboard) == m.MAV_RESULT_DENIED
        _stream(conn, 0.7, MAV_FRAME_BODY_NED)
        assert _command(conn, *offboard) == m.MAV_RESULT_ACCEPTED
        assert fake.main_mode == PX4_MAIN_MODE_OFFBOARD
        # Setpoints stop: after 0.5 s the fake falls back to Hold (AUTO.LOITER), like PX4.
        time.sleep(0.7)
        assert (fake.main_mode, fake.sub_mode) == (PX4_MAIN_MODE_AUTO, PX4_AUTO_SUB_MODE_LOITER)
        assert ("failsafe", "offboard setpoints lost") in fake.events
        # A mode with a sub mode keeps it in the heartbeat (MAVSDK's Hold is AUTO + LOITER).
        assert _command(conn, m.MAV_CMD_DO_SET_MODE, 1, PX4_MAIN_MODE_POSCTL) == 0
        assert _command(conn, m.MAV_CMD_DO_SET_MODE, 1, PX4_MAIN_MODE_AUTO, 3) == 0
        hb = conn.recv_match(type="HEARTBEAT", blocking=True, timeout=2)
        hb = conn.recv_match(type="HEARTBEAT", blocking=True, timeout=2)
        assert hb.autopilot == m.MAV_AUTOPILOT_PX4
        assert hb.custom_mode == (PX4_AUTO_SUB_MODE_LOITER << 24) | (PX4_MAIN_MODE_AUTO << 16)
        conn.close()


def test_fake_telemetry_requests_and_intervals():
    from pymavlink import mavutil

    m = mavutil.mavlink
    with FakePx4(heartbeat_hz=5) as fake:
        fake.position_ned, fake.velocity_ned = (111.32, 0.0, -10.0), (1.0, 2.0, -0.5)
        conn = _raw_client(fake)
        status = conn.recv_match(type="SYS_STATUS", blocking=True, timeout=2)
        assert status is not None and status.onboard_control_sensors_health & 1  # gyro healthy
        gpos = conn.recv_match(type="GLOBAL_POSITION_INT", blocking=True, timeout=2)
        assert gpos.relative_alt == 10_000 and (gpos.vx, gpos.vy, gpos.vz) == (100, 200, -50)
        assert gpos.lat > 47.397742e7 + 9000  # 111 m north is about 0.001 deg
        request = (m.MAV_CMD_REQUEST_MESSAGE, m.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
        assert _command(conn, *request) == m.MAV_RESULT_ACCEPTED
        version = conn.recv_match(type="AUTOPILOT_VERSION", blocking=True, timeout=2)
        assert version.capabilities & m.MAV_PROTOCOL_CAPABILITY_MAVLINK2
        assert version.flight_sw_version >> 16 == (1 << 8) | 14  # PX4 1.14
        assert _command(conn, m.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, 1) == 0
        assert conn.recv_match(type="AUTOPILOT_VERSION", blocking=True, timeout=2) is not None
        # ATTITUDE at 5 Hz instead of 50 Hz, then off.
        interval = (m.MAV_CMD_SET_MESSAGE_INTERVAL, m.MAVLINK_MSG_ID_ATTITUDE)
        assert _command(conn, *interval, 200_000) == m.MAV_RESULT_ACCEPTED
        assert fake.intervals[m.MAVLINK_MSG_ID_ATTITUDE] == pytest.approx(0.2)
        assert _command(conn, *interval, -1) == m.MAV_RESULT_ACCEPTED
        time.sleep(0.1)
        while conn.recv_match(blocking=False) is not None:
            pass
        end, kinds = time.monotonic() + 0.5, set()
        while time.monotonic() < end:
            msg = conn.recv_match(blocking=True, timeout=0.1)
            if msg is not None:
                kinds.add(msg.get_type())
        assert "LOCAL_POSITION_NED" in kinds and "ATTITUDE" not in kinds
        assert _command(conn, 31999) == m.MAV_RESULT_UNSUPPORTED  # a command PX4 does not know
        conn.close()


def test_udpin_link_on_the_port_px4_streams_to():
    # PX4 SITL streams to the offboard port from boot; the link listens (docs/px4.md).
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    with FakePx4(send_to=port, heartbeat_hz=5) as fake:
        assert fake.listen_address == f"udpin:127.0.0.1:{port}"
        link = Px4Link(fake.listen_address)
        swarm = Px4Swarm([link], Constant(), MISSION, nothing, prestream_s=PRESTREAM_S)
        swarm.start()
        swarm.run(3)
        link.close()
    assert ("mode", PX4_MAIN_MODE_OFFBOARD) in fake.events
    assert np.isclose(fake.setpoints[-1]["vx"], 2.0)


def test_offboard_loss_raises_and_holds():
    with FakePx4(heartbeat_hz=10) as fake:
        link = Px4Link(fake.address)
        swarm = Px4Swarm([link], Constant(), MISSION, nothing, prestream_s=PRESTREAM_S)
        swarm.start()
        swarm.run(3)
        time.sleep(0.8)  # a stalled loop: no setpoints for longer than COM_OF_LOSS_T
        time.sleep(0.15)  # and one more heartbeat showing the failsafe mode
        n_before = len(fake.setpoints)
        with pytest.raises(Px4Error, match=r"vehicle 0 .*left OFFBOARD, now in AUTO\.LOITER") as e:
            swarm.step()
        assert e.value.faults == {0: "left OFFBOARD, now in AUTO.LOITER"}
        assert swarm.lost.tolist() == [True]
        time.sleep(0.05)
        link.close()
    # What was sent after the fault is a hold, and nothing re-engaged OFFBOARD.
    after = fake.setpoints[n_before:]
    assert after and all(s["vx"] == s["vy"] == s["vz"] == s["yaw_rate"] == 0.0 for s in after)
    assert [m for k, m in fake.events if k == "mode"][-1] == PX4_MAIN_MODE_AUTO


def test_pilot_takeover_holds_one_vehicle_and_the_other_flies_on():
    with FakePx4(system=1, heartbeat_hz=10) as a, FakePx4(system=2, heartbeat_hz=10) as b:
        links = [Px4Link(a.address), Px4Link(b.address)]
        swarm = Px4Swarm(
            links, Constant(), MISSION, nothing, prestream_s=PRESTREAM_S, on_fault="hold"
        )
        swarm.start()
        swarm.run(2)
        b.set_mode(PX4_MAIN_MODE_POSCTL)  # the pilot of vehicle 1 takes over
        for _ in range(15):  # 0.3 s: at least two heartbeats
            swarm.step()
        for link in links:
            link.close()
    assert swarm.faults == {1: "left OFFBOARD, now in POSCTL"}
    assert swarm.failsafe.tolist() == [False, True]
    assert np.isclose(a.setpoints[-1]["vx"], 2.0)  # still flying
    assert b.setpoints[-1]["vx"] == 0.0  # held
    assert [m for k, m in b.events if k == "mode"][-1] == PX4_MAIN_MODE_POSCTL


def test_heartbeat_loss_raises():
    with FakePx4(heartbeat_hz=10) as fake:
        link = Px4Link(fake.address)
        swarm = Px4Swarm(
            [link], Constant(), MISSION, nothing, prestream_s=PRESTREAM_S, heartbeat_timeout_s=0.3
        )
        swarm.start()
        swarm.run(2)
        fake.mute()
        t0 = time.monotonic()
        with pytest.raises(Px4Error, match=r"no HEARTBEAT for 0\.\d s \(timeout 0\.3 s\)"):
            for _ in range(50):
                swarm.step()
        assert 0.2 < time.monotonic() - t0 < 0.6
        link.close()


def test_refuses_bad_fault_settings():
    with pytest.raises(ValueError, match="on_fault"):
        Px4Swarm([], Constant(), MISSION, nothing, on_fault="ignore")
    with pytest.raises(ValueError, match="heartbeat_timeout_s"):
        Px4Swarm([], Constant(), MISSION, nothing, heartbeat_timeout_s=0)


def test_short_prestream_is_refused_by_offboard():
    with FakePx4(heartbeat_hz=5) as fake:
        link = Px4Link(fake.address)
        swarm = Px4Swarm([link], Constant(), MISSION, nothing, prestream_s=0.2)
        with pytest.raises(Px4Error, match="refused"):
            swarm.start()
        link.close()
    assert ("arm", True) in fake.events
    assert ("mode", PX4_MAIN_MODE_OFFBOARD) not in fake.events


def test_failsafe_holds_after_perception_loss():
    lost_after = 0.15
    state = {"t_lost": None}

    def flaky(t, motions):
        if state["t_lost"] is None:
            state["t_lost"] = time.monotonic() + lost_after
        fresh = time.monotonic() < state["t_lost"]
        return empty_perception(1, t) if fresh else None

    with FakePx4(heartbeat_hz=5) as fake:
        link = Px4Link(fake.address)
        swarm = Px4Swarm(
            [link], Constant(), MISSION, flaky, perception_timeout_s=0.1, prestream_s=PRESTREAM_S
        )
        swarm.start()
        flags, stamps = [], []
        for _ in range(25):  # 0.5 s at 50 Hz
            stamps.append(time.monotonic())
            swarm.step()
            flags.append(bool(swarm.failsafe[0]))
        link.close()
    assert not flags[0] and flags[-1]  # flew first, held at the end
    first = flags.index(True)
    assert stamps[first] >= state["t_lost"] + 0.1 - 0.01  # not before loss + timeout
    assert all(flags[first:])  # and held from then on
    flown = fake.setpoints[fake.offboard_since :]
    moving = [s for s in flown if abs(s["vx"]) > 0]
    assert moving and np.isclose(moving[0]["vx"], 2.0)
    tail = flown[-5:]
    for s in tail:
        assert s["type_mask"] == TYPE_MASK_VELOCITY_YAW_RATE
        assert s["vx"] == s["vy"] == s["yaw_rate"] == 0.0 and abs(s["vz"]) == 0.0


def test_two_vehicles_each_get_their_setpoints():
    with FakePx4(system=1, heartbeat_hz=5) as a, FakePx4(system=2, heartbeat_hz=5) as b:
        links = [Px4Link(a.address), Px4Link(b.address)]
        swarm = Px4Swarm(links, Constant(), MISSION, nothing, prestream_s=PRESTREAM_S)
        swarm.start()
        swarm.run(3)
        for link in links:
            link.close()
    for fake, system in ((a, 1), (b, 2)):
        assert ("mode", PX4_MAIN_MODE_OFFBOARD) in fake.events
        assert {s["target_system"] for s in fake.setpoints} == {system}


def test_refused_arming_raises_and_never_enters_offboard():
    with FakePx4(refuse_arm=True) as fake:
        link = Px4Link(fake.address)
        swarm = Px4Swarm([link], Constant(), MISSION, nothing, prestream_s=0.05)
        with pytest.raises(Px4Error, match="refused"):
            swarm.start()
        link.close()
    assert not any(k == "mode" for k, _ in fake.events)


def test_vgrn_controller_flies_towards_a_seen_target():
    from vgswarm.agent import VgrnController

    def target_ahead(t, motions):
        p = empty_perception(1, t)
        from dataclasses import replace

        return replace(p, targets=np.array([[[0.0, 10.0, 0.0]]]), target_mask=np.array([[True]]))

    with FakePx4(heartbeat_hz=5) as fake:
        link = Px4Link(fake.address)
        swarm = Px4Swarm([link], VgrnController(), MISSION, target_ahead, prestream_s=PRESTREAM_S)
        swarm.start()
        swarm.run(10)
        link.close()
    last = fake.setpoints[-1]
    assert last["vx"] > 0.1  # forward, towards the target 10 m ahead


@pytest.mark.skipif(
    not os.environ.get("VGSWARM_PX4_ADDRESS"),
    reason="set VGSWARM_PX4_ADDRESS (e.g. udpin:0.0.0.0:14540) for PX4 SITL",
)
def test_live_sitl_hold():
    link = Px4Link(os.environ["VGSWARM_PX4_ADDRESS"])
    swarm = Px4Swarm(
        [link],
        Constant(),
        Mission(0.05, 1.0, 0.0, 3.0, 2.0, 20.0),
        lambda t, m: None,
        perception_timeout_s=0.0,
    )  # always failsafe: hold
    try:
        swarm.start(heartbeat_timeout_s=20)
        swarm.run(40)
        assert link.state.main_mode == PX4_MAIN_MODE_OFFBOARD and link.state.armed
    finally:
        link.arm(False)
        link.close()
