"""Fly vgswarm controllers in Cosys-AirSim: four cameras per captor in, body velocities out,
the simulation stepped in lock-step so that control runs at a fixed simulated rate.

One control tick (:meth:`AirSimSwarm.step`), for ``n`` captors named ``vehicles``::

    simPause(True)
    for each vehicle: getMultirotorState(name); simGetImages([front, right, back, left], name)
    perception = image_perception(Frames(...))      # pluggable: images + own motion -> Perception
    command = controller.act(perception, active)
    for each vehicle: moveByVelocityBodyFrame(fwd, right, down, duration, 0, yaw_mode, name)
    simContinueForTime(control_dt); poll simIsPaused() until the server paused again

Everything goes through :class:`vgswarm.adapters.rpc.RpcClient` (msgpack-RPC over TCP, the
``airsim`` extra needs only ``msgpack``), so neither the official ``cosysairsim`` client nor
its ``rpc-msgpack`` transport (msgpack >= 1.0 and tornado >= 6.1) is needed; the ``dev`` extra
installs them to check the fake server against the official client. :func:`settings` writes the
matching multi-vehicle ``settings.json``. Images are requested uncompressed by default (raw BGR,
no PNG encoding on the server); ``compress=True`` (the official client's default) gets PNG.
"""

from __future__ import annotations

import io
import json
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from vgswarm.adapters.common import (
    OwnMotion,
    body_to_frd,
    with_own_motion,
    yaw_from_quaternion,
    yaw_rate_to_ned,
)
from vgswarm.adapters.rpc import RpcClient, RpcError
from vgswarm.interface import Command, Controller, Mission, Perception
from vgswarm.perception.camera import CAMERA_MOUNT_DEG, CAMERA_NAMES

DEFAULT_PORT = 41451
SCENE = 0  # ImageType.Scene
MAX_DEGREE_OF_FREEDOM = 0  # DrivetrainType in Cosys-AirSim


# ---------------------------------------------------------------------------------- settings
def settings(
    captors: Sequence[tuple[float, float, float]] | int,
    target: tuple[float, float, float] | None = (10.0, 0.0, -2.0),
    width: int = 640,
    height: int = 480,
    fov_deg: float = 120.0,
    clock_speed: float = 1.0,
    prefix: str = "Captor",
) -> dict[str, Any]:
    """A Cosys-AirSim ``settings.json`` (as a dict) for ``captors`` multirotors and a target.

    ``captors`` is a list of NED start positions (m) or a count (placed 2 m apart along east).
    Each captor carries four Scene cameras ``front``/``right``/``back``/``left`` at yaw 0, 90,
    180, 270 deg, horizontal FOV ``fov_deg``, ``width`` x ``height`` (the paper's rig). The
    target, if given, is one more multirotor named ``Target``.
    """
    if isinstance(captors, int):
        captors = [(0.0, 2.0 * i, 0.0) for i in range(captors)]
    cameras = {
        name: {
            "CaptureSettings": [
                {"ImageType": SCENE, "Width": width, "Height": height, "FOV_Degrees": fov_deg}
            ],
            "X": 0.0,
            "Y": 0.0,
            "Z": 0.0,
            "Pitch": 0.0,
            "Roll": 0.0,
            "Yaw": mount,
        }
        for name, mount in zip(CAMERA_NAMES, CAMERA_MOUNT_DEG, strict=True)
    }
    vehicles: dict[str, Any] = {}
    for i, (x, y, z) in enumerate(captors):
        vehicles[f"{prefix}{i}"] = {
            "VehicleType": "SimpleFlight",
            "X": x,
            "Y": y,
            "Z": z,
            "Yaw": 0.0,
            "Cameras": json.loads(json.dumps(cameras)),
        }
    if target is not None:
        tx, ty, tz = target
        vehicles["Target"] = {"VehicleType": "SimpleFlight", "X": tx, "Y": ty, "Z": tz, "Yaw": 0.0}
    return {
        "SettingsVersion": 2.0,
        "SimMode": "Multirotor",
        "ClockSpeed": clock_speed,
        "Vehicles": vehicles,
    }


def write_settings(path: str | Path, **kwargs: Any) -> Path:
    """Write :func:`settings` ``(**kwargs)`` to ``path`` (``~/Documents/AirSim/settings.json``)."""
    path = Path(path).expanduser()
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(settings(**kwargs), indent=2) + "\n")
    return path


# ---------------------------------------------------------------------------------- images
def image_request(camera: str, compress: bool = False) -> dict[str, Any]:
    """One ``ImageRequest`` as the server expects it on the wire (a msgpack map)."""
    return {
        "camera_name": camera,
        "image_type": SCENE,
        "pixels_as_float": False,
        "compress": compress,
        "annotation_name": "",
    }


def decode_image(response: dict[str, Any], bgr: bool = True) -> np.ndarray:
    """An ``ImageResponse`` map -> ``(H, W, 3)`` uint8 RGB.

    Compressed responses are PNG (decoded with Pillow); uncompressed Scene images are raw
    ``H x W x C`` bytes in the server's channel order (BGR for Unreal: flipped when ``bgr``).
    """
    data = response.get("image_data_uint8", b"")
    if isinstance(data, list):
        data = bytes(data)
    if isinstance(data, str):
        data = data.encode("utf-8", "surrogateescape")
    if not data:
        raise RpcError(f"empty image from camera {response.get('camera_name', '?')!r}")
    if response.get("compress"):
        from PIL import Image

        with Image.open(io.BytesIO(data)) as img:
            return np.asarray(img.convert("RGB"))
    h, w = int(response["height"]), int(response["width"])
    if h <= 0 or w <= 0 or len(data) % (h * w):
        raise RpcError(f"image of {len(data)} bytes does not fit {w}x{h}")
    img = np.frombuffer(data, dtype=np.uint8).reshape(h, w, len(data) // (h * w))[..., :3]
    return np.ascontiguousarray(img[..., ::-1] if bgr else img)


def motion_from_state(state: dict[str, Any], time_s: float) -> OwnMotion:
    """Own motion from a ``getMultirotorState`` answer (its ``kinematics_estimated``)."""
    kin = state["kinematics_estimated"]

    def vec(key: str) -> np.ndarray:
        v = kin[key]
        return np.array([v["x_val"], v["y_val"], v["z_val"]], dtype=float)

    q = kin["orientation"]
    yaw = yaw_from_quaternion(q["w_val"], q["x_val"], q["y_val"], q["z_val"])
    # angular_velocity is in the body frame (FRD): its z is the yaw rate, clockwise positive.
    return OwnMotion(
        time_s,
        vec("position"),
        vec("linear_velocity"),
        yaw,
        float(kin["angular_velocity"]["z_val"]),
    )


@dataclass(frozen=True, slots=True)
class Frames:
    """What :class:`AirSimSwarm` hands to the image perception at one control tick."""

    time_s: float
    images: np.ndarray  # (n, 4, H, W, 3) uint8 RGB, cameras in CAMERA_NAMES order
    motions: tuple[OwnMotion, ...]  # each captor's own motion (NED)
    vehicles: tuple[str, ...]


ImagePerception = Callable[[Frames], Perception]


# ---------------------------------------------------------------------------------- runner
class AirSimSwarm:
    """Lock-step loop running one vgswarm controller for ``vehicles`` on a Cosys-AirSim server.

    ``image_perception`` turns the four camera images of every captor into a
    :class:`~vgswarm.interface.Perception` (for example a detector + ranging + local map). Its
    ``own_velocity`` / ``own_yaw_rate`` are replaced by the simulator's kinematics.
    """

    def __init__(
        self,
        controller: Controller,
        mission: Mission,
        image_perception: ImagePerception,
        vehicles: Sequence[str] | None = None,
        host: str = "127.0.0.1",
        port: int = DEFAULT_PORT,
        timeout_s: float = 10.0,
        compress: bool = False,
        bgr: bool = True,
        takeoff_s: float = 0.0,
        seed: int = 0,
        client: RpcClient | None = None,
    ) -> None:
        self.controller = controller
        self.mission = mission
        self.image_perception = image_perception
        self.client = client or RpcClient(host, port, timeout_s)
        self.requested = None if vehicles is None else tuple(vehicles)
        self.compress, self.bgr = compress, bgr
        self.takeoff_s = float(takeoff_s)
        self.rng = np.random.default_rng(seed)
        self.vehicles: tuple[str, ...] = ()
        self.time_s = 0.0
        self.ticks = 0
        self.last_command: Command | None = None

    # ------------------------------------------------------------------ setup
    def start(self) -> tuple[str, ...]:
        """Check the server, take API control, arm, optionally take off, pause; reset the
        controller. Returns the vehicles flown."""
        c = self.client
        if c.call("ping") is not True:
            raise RpcError("the AirSim server did not answer ping with true")
        known = tuple(c.call("listVehicles"))
        if self.requested is None:
            self.vehicles = tuple(v for v in known if v != "Target")
        else:
            missing = [v for v in self.requested if v not in known]
            if missing:
                raise RpcError(f"vehicles {missing} not on the server (it has {list(known)})")
            self.vehicles = self.requested
        if not self.vehicles:
            raise RpcError("no vehicles to fly")
        for name in self.vehicles:
            c.call("enableApiControl", True, name)
            if c.call("armDisarm", True, name) is False:
                raise RpcError(f"{name} refused to arm")
        if self.takeoff_s > 0:
            for name in self.vehicles:
                c.call_async("takeoff", self.takeoff_s, name)
            self._continue(self.takeoff_s)
        c.call("simPause", True)
        self.controller.reset(len(self.vehicles), self.mission, self.rng)
        self.ticks = 0
        return self.vehicles

    # ------------------------------------------------------------------ one tick
    def step(self) -> Command:
        """One lock-step control tick (see the module docstring)."""
        c, dt = self.client, self.mission.control_dt
        c.call("simPause", True)
        motions, images = [], []
        for name in self.vehicles:
            state = c.call("getMultirotorState", name)
            stamp = state.get("timestamp", 0)
            motions.append(motion_from_state(state, float(stamp) * 1e-9))
            requests = [image_request(cam, self.compress) for cam in CAMERA_NAMES]
            responses = c.call("simGetImages", requests, name)
            if len(responses) != len(CAMERA_NAMES):
                raise RpcError(f"{name}: {len(responses)} images for 4 cameras")
            images.append([decode_image(r, self.bgr) for r in responses])
        self.time_s = motions[0].time_s
        frames = Frames(
            self.time_s, np.array(images, dtype=np.uint8), tuple(motions), self.vehicles
        )
        perception = with_own_motion(self.image_perception(frames), motions)
        active = np.ones(len(self.vehicles), dtype=bool)
        command = self.controller.act(perception, active)
        self.send(command)
        self._continue(dt)
        self.last_command = command
        self.ticks += 1
        return command

    def send(self, command: Command) -> None:
        """Send each vehicle its body-frame velocity and yaw rate (not waiting for answers)."""
        frd = body_to_frd(command.velocity)
        yaw_rate_deg = np.rad2deg(yaw_rate_to_ned(command.yaw_rate))
        duration = 2.0 * self.mission.control_dt  # outlasts the tick: no gap between commands
        for i, name in enumerate(self.vehicles):
            yaw_mode = {"is_rate": True, "yaw_or_rate": float(yaw_rate_deg[i])}
            self.client.call_async(
                "moveByVelocityBodyFrame",
                float(frd[i, 0]),
                float(frd[i, 1]),
                float(frd[i, 2]),
                duration,
                MAX_DEGREE_OF_FREEDOM,
                yaw_mode,
                name,
            )

    def run(self, ticks: int) -> list[Command]:
        """:meth:`start` (if needed) and ``ticks`` control ticks."""
        if not self.vehicles:
            self.start()
        return [self.step() for _ in range(ticks)]

    def stop(self, land: bool = False) -> None:
        """Hover every vehicle, release API control and unpause the simulation."""
        c = self.client
        for name in self.vehicles:
            c.call_async(
                "moveByVelocityBodyFrame",
                0.0,
                0.0,
                0.0,
                1.0,
                MAX_DEGREE_OF_FREEDOM,
                {"is_rate": True, "yaw_or_rate": 0.0},
                name,
            )
            if land:
                c.call_async("land", 30.0, name)
        c.call("simPause", False)
        for name in self.vehicles:
            c.call("enableApiControl", False, name)
        c.forget()

    def close(self) -> None:
        self.client.close()

    def _continue(self, seconds: float, poll_s: float = 0.001) -> None:
        c = self.client
        c.call("simContinueForTime", float(seconds))
        deadline = time.monotonic() + max(10.0, 20.0 * seconds)
        while not c.call("simIsPaused"):
            if time.monotonic() > deadline:
                raise RpcError(f"the simulation did not pause again after {seconds} s")
            time.sleep(poll_s)
        c.forget()  # answers of superseded move commands
