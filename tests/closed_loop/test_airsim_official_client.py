"""The fake Cosys-AirSim server driven by the official client (``cosysairsim`` 3.5, over its
``rpc-msgpack``/tornado 6 stack), so that the fake answers what a real server answers."""

import io

import numpy as np
import pytest

pytest.importorskip("msgpack")
airsim = pytest.importorskip("cosysairsim")

from vgswarm.adapters.airsim import AirSimSwarm  # noqa: E402
from vgswarm.adapters.common import empty_perception  # noqa: E402
from vgswarm.adapters.fakes import AIRSIM_FRAME_S, FakeAirSimServer  # noqa: E402
from vgswarm.interface import Command, Mission  # noqa: E402


@pytest.fixture
def server(tmp_path):
    with FakeAirSimServer(tmp_path / "calls.jsonl") as srv:
        yield srv


@pytest.fixture
def client(server):
    c = airsim.MultirotorClient(port=server.port, timeout_value=10)
    yield c
    c.client.close()


def test_connection_control_and_state(client, server, capsys):
    client.confirmConnection()
    out = capsys.readouterr().out
    assert "Connected!" in out and "Server Ver:4 (Min Req: 4)" in out and "upgrade" not in out
    assert client.listVehicles() == ["Captor0", "Captor1", "Target"]
    # vehicle_name='' (every call's default) is the first vehicle, as in AirSim.
    assert client.isApiControlEnabled() is False
    client.enableApiControl(True)
    assert client.isApiControlEnabled() and client.isApiControlEnabled("Captor0")
    assert not client.isApiControlEnabled("Captor1")
    assert client.armDisarm(True) is True
    state = client.getMultirotorState()
    assert isinstance(state, airsim.MultirotorState)
    assert state.kinematics_estimated.position.z_val == pytest.approx(-2.0)
    pose = client.simGetVehiclePose("Captor1")
    assert isinstance(pose, airsim.Pose) and pose.position.y_val == pytest.approx(2.0)
    assert pose.orientation.w_val == pytest.approx(1.0)
    with pytest.raises(Exception, match="Nobody"):
        client.simGetVehiclePose("Nobody")


def test_moves_answer_when_they_end_or_are_superseded(client):
    client.enableApiControl(True)
    client.armDisarm(True)
    client.simPause(True)
    start = client.simGetVehiclePose().position
    move = client.moveByVelocityBodyFrameAsync(1.0, 0.0, 0.0, duration=0.5)
    client.simContinueForTime(0.3)
    assert client.simIsPause()
    assert move.result is None  # still moving: no answer yet
    client.simContinueForTime(0.3)
    assert move.get() is True  # ended after 0.5 s of simulated time
    moved = client.simGetVehiclePose().position
    # 0.5 s at 1 m/s forward (north, yaw 0), then hovering: 0.5 m, not 0.6 m.
    assert moved.x_val - start.x_val == pytest.approx(0.5, abs=1e-6)
    state = client.getMultirotorState()
    assert state.kinematics_estimated.linear_velocity.x_val == 0.0

    long_move = client.moveByVelocityAsync(0.0, 1.0, 0.0, duration=10.0)
    client.simContinueForTime(0.1)
    assert long_move.result is None
    hover = client.hoverAsync()  # supersedes the long move: it answers False at once
    assert long_move.get() is False and hover.get() is True
    east = client.simGetVehiclePose().position.y_val
    assert east == pytest.approx(0.1, abs=1e-6)  # NED move: 0.1 s east at 1 m/s

    t0 = client.getMultirotorState().timestamp
    client.simContinueForFrames(3)
    assert client.getMultirotorState().timestamp - t0 == round(3 * AIRSIM_FRAME_S * 1e9)

    takeoff = client.takeoffAsync(timeout_sec=5)
    client.simContinueForTime(1.5)
    assert takeoff.get() is True
    assert client.simGetVehiclePose().position.z_val == pytest.approx(-3.0)


def test_images_compressed_and_raw(client):
    from PIL import Image

    png = client.simGetImage("right", airsim.ImageType.Scene, "Captor1")
    rgb = np.asarray(Image.open(io.BytesIO(png)))
    assert rgb.shape == (6, 8, 3) and rgb[0, 5].tolist() == [5, 1, 1]  # R, G, B = col, cam, veh
    requests = [
        airsim.ImageRequest("front", airsim.ImageType.Scene),  # compress=True: the default
        airsim.ImageRequest("right", airsim.ImageType.Scene, False, False),
    ]
    compressed, raw = client.simGetImages(requests, "Captor1")
    assert isinstance(compressed, airsim.ImageResponse) and compressed.compress is True
    decoded = np.asarray(Image.open(io.BytesIO(compressed.image_data_uint8)))
    assert decoded.shape == (6, 8, 3) and decoded[0, 3].tolist() == [3, 0, 1]
    assert raw.compress is False and (raw.width, raw.height) == (8, 6)
    bgr = np.frombuffer(raw.image_data_uint8, dtype=np.uint8).reshape(6, 8, 3)
    assert bgr[0, 3].tolist() == [1, 1, 3]  # raw is BGR, like Unreal


def test_reset_returns_vehicles_and_releases_control(client):
    client.enableApiControl(True)
    client.armDisarm(True)
    client.simPause(True)
    move = client.moveByVelocityBodyFrameAsync(2.0, 0.0, 0.0, duration=5.0)
    client.simContinueForTime(1.0)
    assert client.simGetVehiclePose().position.x_val == pytest.approx(2.0)
    client.reset()
    assert move.get() is False  # cancelled by the reset
    assert client.simGetVehiclePose().position.x_val == 0.0
    # After reset AirSim wants enableApiControl and armDisarm again (client docstring).
    assert client.isApiControlEnabled() is False
    with pytest.raises(Exception, match="API control is not enabled"):
        client.moveByVelocityAsync(1.0, 0.0, 0.0, 1.0).get()


class Forward:
    name = "forward"

    def reset(self, n, mission, rng):
        self.n = n

    def act(self, perception, active):
        return Command(
            np.tile([0.0, 1.0, 0.0], (self.n, 1)), np.zeros(self.n), np.zeros(self.n, np.int8)
        )


def test_adapter_with_compressed_images_next_to_the_official_client(server, client):
    """The adapter flies with PNG images while the official client watches the same server."""
    frames = []

    def perceive(f):
        frames.append(f)
        return empty_perception(len(f.vehicles), f.time_s)

    mission = Mission(0.05, 3.0, 0.0, 3.0, 2.0, 20.0)
    swarm = AirSimSwarm(Forward(), mission, perceive, port=server.port, compress=True)
    swarm.start()
    swarm.run(10)
    # 10 ticks of 0.05 s at 1 m/s forward: 0.5 m north, seen by the other client.
    assert client.simGetVehiclePose("Captor0").position.x_val == pytest.approx(0.5, abs=1e-6)
    assert client.isApiControlEnabled("Captor1")
    swarm.stop()
    swarm.close()
    assert frames[-1].images.shape == (2, 4, 6, 8, 3)
    assert frames[-1].images[1, 2, 0, 5].tolist() == [5, 2, 1]  # PNG decoded to RGB
