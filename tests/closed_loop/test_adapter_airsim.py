"""Cosys-AirSim adapter against a fake msgpack-RPC server in another process; live on request."""

import io
import json
import os
from dataclasses import replace

import numpy as np
import pytest

pytest.importorskip("msgpack")

from vgswarm.adapters.airsim import (
    AirSimSwarm,
    Frames,
    decode_image,
    settings,
    write_settings,
)
from vgswarm.adapters.common import empty_perception
from vgswarm.adapters.fakes import FakeAirSimServer
from vgswarm.adapters.rpc import RpcClient, RpcError
from vgswarm.interface import Command, Mission

MISSION = Mission(
    control_dt=0.05,
    max_speed=3.0,
    min_speed=0.0,
    safe_distance=3.0,
    altitude=2.0,
    sensing_range=20.0,
)
CAMERAS = ["front", "right", "back", "left"]


class Constant:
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


class StubPerception:
    """Stands in for the image detector: records the frames, sees nothing."""

    def __init__(self):
        self.frames: list[Frames] = []

    def __call__(self, frames):
        self.frames.append(frames)
        return empty_perception(len(frames.vehicles), frames.time_s)


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    log = tmp_path_factory.mktemp("airsim") / "calls.jsonl"
    with FakeAirSimServer(log) as srv:
        yield srv


def new_calls(server, since):
    return server.calls()[since:]


def test_lock_step_wire_protocol(server):
    start = len(server.calls())
    ctrl, perceive = Constant(), StubPerception()
    swarm = AirSimSwarm(ctrl, MISSION, perceive, port=server.port)
    assert swarm.start() == ("Captor0", "Captor1")  # "Target" is not flown
    swarm.run(3)
    swarm.stop()
    swarm.close()
    calls = new_calls(server, start)
    methods = [c["method"] for c in calls]
    assert methods[:8] == [
        "ping",
        "listVehicles",
        "enableApiControl",
        "armDisarm",
        "enableApiControl",
        "armDisarm",
        "simPause",
        "simPause",
    ]
    assert calls[2]["params"] == [True, "Captor0"] and calls[3]["params"] == [True, "Captor0"]
    # Each tick: pause -> (state, images) per vehicle -> moves -> continue -> poll paused.
    tick = [
        "simPause",
        "getMultirotorState",
        "simGetImages",
        "getMultirotorState",
        "simGetImages",
        "moveByVelocityBodyFrame",
        "moveByVelocityBodyFrame",
        "simContinueForTime",
        "simIsPaused",
    ]
    body = methods[7 : 7 + 3 * len(tick)]
    assert body == tick * 3
    ticks = [calls[7 + k * len(tick) : 7 + (k + 1) * len(tick)] for k in range(3)]
    for t in ticks:
        assert t[0]["params"] == [True]
        assert t[1]["params"] == ["Captor0"] and t[3]["params"] == ["Captor1"]
        requests, vehicle = t[2]["params"]
        assert vehicle == "Captor0"
        assert [r["camera_name"] for r in requests] == CAMERAS
        assert all(r["image_type"] == 0 and r["compress"] is False for r in requests)
        for move, name in ((t[5], "Captor0"), (t[6], "Captor1")):
            vx, vy, vz, duration, drivetrain, yaw_mode, vehicle = move["params"]
            # body (right 1, nose 2, up 0.5) -> FRD (2, 1, -0.5); 0.1 rad/s CCW -> -5.73 deg/s
            assert np.allclose([vx, vy, vz], [2.0, 1.0, -0.5])
            assert duration == pytest.approx(2 * MISSION.control_dt) and drivetrain == 0
            assert yaw_mode["is_rate"] is True
            assert yaw_mode["yaw_or_rate"] == pytest.approx(-np.rad2deg(0.1))
            assert vehicle == name
        assert t[7]["params"] == [pytest.approx(MISSION.control_dt)]
    # stop(): hover, unpause, release control.
    assert methods[-5:] == [
        "moveByVelocityBodyFrame",
        "moveByVelocityBodyFrame",
        "simPause",
        "enableApiControl",
        "enableApiControl",
    ]
    assert calls[-3]["params"] == [False] and calls[-1]["params"] == [False, "Captor1"]

    # What the perception and the controller received.
    f = perceive.frames[-1]
    assert f.images.shape == (2, 4, 6, 8, 3) and f.images.dtype == np.uint8
    # Fake pixels are raw BGR (vehicle, camera, column): decoded to RGB.
    assert np.array_equal(f.images[1, 2, 0, 5], [5, 2, 1])
    times = [fr.time_s for fr in perceive.frames]
    assert np.allclose(np.diff(times), MISSION.control_dt)
    # The fake integrates commands exactly, so the measured motion is the last command.
    seen = ctrl.seen[-1]
    assert np.allclose(seen.own_velocity, [[1.0, 2.0, 0.5]] * 2, atol=1e-9)
    assert np.allclose(seen.own_yaw_rate, [0.1, 0.1], atol=1e-9)


def test_vgrn_controller_on_stub_detector(server):
    from vgswarm.agent import VgrnController

    def target_ahead(frames):
        p = empty_perception(len(frames.vehicles), frames.time_s)
        n = len(frames.vehicles)
        return replace(
            p,
            targets=np.tile([[[0.0, 10.0, 0.0]]], (n, 1, 1)),
            target_mask=np.ones((n, 1), dtype=bool),
        )

    start = len(server.calls())
    swarm = AirSimSwarm(
        VgrnController(), MISSION, target_ahead, vehicles=["Captor1"], port=server.port
    )
    swarm.run(5)
    swarm.close()
    moves = [c for c in new_calls(server, start) if c["method"] == "moveByVelocityBodyFrame"]
    assert len(moves) == 5 and all(m["params"][-1] == "Captor1" for m in moves)
    assert moves[-1]["params"][0] > 0.1  # forward, towards the target


def test_server_errors_and_unknown_vehicles(server):
    with RpcClient("127.0.0.1", server.port) as c:
        with pytest.raises(RpcError, match="not found"):
            c.call("noSuchMethod")
        assert c.call("ping") is True  # the connection survives an error
    swarm = AirSimSwarm(
        Constant(), MISSION, StubPerception(), vehicles=["Nobody"], port=server.port
    )
    with pytest.raises(RpcError, match="Nobody"):
        swarm.start()
    swarm.close()


def test_connection_refused():
    import socket

    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()  # nobody listens there now
    with pytest.raises(RpcError, match="cannot connect"):
        RpcClient("127.0.0.1", port, timeout_s=1.0)


def test_settings_four_cameras_per_captor(tmp_path):
    s = settings([(0.0, 0.0, 0.0), (0.0, 3.0, 0.0), (3.0, 0.0, 0.0)], target=(10.0, 0.0, -2.0))
    assert s["SimMode"] == "Multirotor"
    vehicles = s["Vehicles"]
    assert list(vehicles) == ["Captor0", "Captor1", "Captor2", "Target"]
    assert vehicles["Captor1"]["Y"] == 3.0
    for name in ("Captor0", "Captor1", "Captor2"):
        cams = vehicles[name]["Cameras"]
        assert list(cams) == CAMERAS
        assert [cams[c]["Yaw"] for c in CAMERAS] == [0.0, 90.0, 180.0, 270.0]
        for cam in cams.values():
            (cap,) = cam["CaptureSettings"]
            assert cap == {"ImageType": 0, "Width": 640, "Height": 480, "FOV_Degrees": 120.0}
    assert "Cameras" not in vehicles["Target"]
    path = write_settings(tmp_path / "AirSim" / "settings.json", captors=2, target=None)
    assert list(json.loads(path.read_text())["Vehicles"]) == ["Captor0", "Captor1"]


def test_decode_png_and_raw():
    from PIL import Image

    rgb = np.zeros((3, 4, 3), dtype=np.uint8)
    rgb[..., 0] = 200
    buf = io.BytesIO()
    Image.fromarray(rgb).save(buf, format="PNG")
    png = {"image_data_uint8": buf.getvalue(), "compress": True, "width": 4, "height": 3}
    assert np.array_equal(decode_image(png), rgb)
    raw = {
        "image_data_uint8": list(rgb[..., ::-1].tobytes()),
        "compress": False,
        "width": 4,
        "height": 3,
    }
    assert np.array_equal(decode_image(raw), rgb)
    with pytest.raises(RpcError):
        decode_image({"image_data_uint8": b"\x00" * 5, "compress": False, "width": 4, "height": 3})


@pytest.mark.skipif(
    not os.environ.get("VGSWARM_AIRSIM_ADDRESS"),
    reason="set VGSWARM_AIRSIM_ADDRESS=host:port for a live Cosys-AirSim server",
)
def test_live_server_one_tick():
    host, _, port = os.environ["VGSWARM_AIRSIM_ADDRESS"].rpartition(":")
    perceive = StubPerception()
    swarm = AirSimSwarm(Constant(), MISSION, perceive, host=host or "127.0.0.1", port=int(port))
    try:
        swarm.start()
        swarm.run(2)
        assert perceive.frames[-1].images.shape[1] == 4
        assert perceive.frames[-1].time_s > perceive.frames[0].time_s
    finally:
        swarm.stop()
        swarm.close()
