"""PX4 adapter against a fake PX4 peer on loopback UDP (pymavlink); live SITL on request."""

import os
import time

import numpy as np
import pytest

pytest.importorskip("pymavlink")

from vgswarm.adapters.common import empty_perception
from vgswarm.adapters.fakes import PX4_MAIN_MODE_OFFBOARD, FakePx4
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
        swarm = Px4Swarm([link], ctrl, MISSION, nothing, prestream_s=0.2)
        swarm.start()
        swarm.run(5)
        link.close()
    kinds = [k for k, _ in fake.events]
    # Setpoints were streaming before any command; arming came before OFFBOARD.
    assert kinds[0] == "setpoint"
    assert kinds.index("arm") < kinds.index("mode")
    assert ("arm", True) in fake.events and ("mode", PX4_MAIN_MODE_OFFBOARD) in fake.events
    assert fake.offboard_since >= 3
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
    with FakePx4() as fake:
        fake.yaw = np.pi / 2
        link = Px4Link(fake.address, frame="ned")
        swarm = Px4Swarm([link], Constant(), MISSION, nothing, prestream_s=0.1)
        swarm.start()
        swarm.run(3)
        link.close()
    last = fake.setpoints[-1]
    assert last["coordinate_frame"] == MAV_FRAME_LOCAL_NED
    assert last["type_mask"] == TYPE_MASK_VELOCITY_YAW == 2503
    # Facing east: forward 2 -> east 2, right 1 -> south (north -1), up 0.5 -> down -0.5.
    assert np.allclose([last["vx"], last["vy"], last["vz"]], [-1.0, 2.0, -0.5], atol=1e-5)
    assert np.isclose(last["yaw"], np.pi / 2 - 0.1 * MISSION.control_dt, atol=1e-5)


def test_body_offset_frame():
    with FakePx4() as fake:
        link = Px4Link(fake.address, frame="body_offset")
        link.wait_heartbeat(5)
        link.send_velocity(np.array([0.0, 1.0, 0.0]), 0.0)
        time.sleep(0.1)
        link.close()
    assert fake.setpoints[-1]["coordinate_frame"] == MAV_FRAME_BODY_OFFSET_NED
    assert np.isclose(fake.setpoints[-1]["vx"], 1.0)


def test_failsafe_holds_after_perception_loss():
    lost_after = 0.15
    state = {"t_lost": None}

    def flaky(t, motions):
        if state["t_lost"] is None:
            state["t_lost"] = time.monotonic() + lost_after
        fresh = time.monotonic() < state["t_lost"]
        return empty_perception(1, t) if fresh else None

    with FakePx4() as fake:
        link = Px4Link(fake.address)
        swarm = Px4Swarm(
            [link], Constant(), MISSION, flaky, perception_timeout_s=0.1, prestream_s=0.1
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
    with FakePx4(system=1) as a, FakePx4(system=2) as b:
        links = [Px4Link(a.address), Px4Link(b.address)]
        swarm = Px4Swarm(links, Constant(), MISSION, nothing, prestream_s=0.1)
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

    with FakePx4() as fake:
        link = Px4Link(fake.address)
        swarm = Px4Swarm([link], VgrnController(), MISSION, target_ahead, prestream_s=0.1)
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
