"""Fake peers that speak the real protocols, for tests and for trying the adapters offline.

* :class:`FakeAirSimServer`: a msgpack-RPC server in a separate process (TCP, loopback, port
  chosen by the OS) implementing the calls :class:`~vgswarm.adapters.airsim.AirSimSwarm` uses,
  with small deterministic answers; every call is appended to a JSON-lines log.
* :class:`FakePx4`: a MAVLink peer on loopback UDP (a thread, ``pymavlink``) that behaves like a
  PX4 autopilot as far as offboard control goes: HEARTBEAT with PX4 custom modes, telemetry
  (LOCAL_POSITION_NED, ATTITUDE), COMMAND_ACK for arming and mode changes, and a record of every
  SET_POSITION_TARGET_LOCAL_NED it received.

Neither models flight: the fake AirSim integrates commanded velocities exactly; the fake PX4
reports the telemetry it was given.
"""

from __future__ import annotations

import json
import math
import multiprocessing as mp
import os
import socket
import threading
import time
from pathlib import Path
from typing import Any

# ---------------------------------------------------------------------------------- AirSim
_IMAGE_W, _IMAGE_H = 8, 6


def _vec(x: float, y: float, z: float) -> dict[str, float]:
    return {"x_val": float(x), "y_val": float(y), "z_val": float(z)}


class _AirSimWorld:
    """The fake server's state: vehicles moved exactly by their last velocity command."""

    def __init__(self, vehicles: list[str]) -> None:
        self.vehicles = {
            v: {
                "pos": [0.0, 2.0 * i, -2.0],
                "vel": [0.0, 0.0, 0.0],
                "yaw": 0.0,
                "yaw_rate": 0.0,
                "api": False,
                "armed": False,
            }
            for i, v in enumerate(vehicles)
        }
        self.time_ns = 0
        self.paused = False

    def handle(self, method: str, params: list) -> Any:
        fn = getattr(self, "rpc_" + method, None)
        if fn is None:
            raise KeyError(f"rpc method {method} not found")
        return fn(*params)

    def rpc_ping(self) -> bool:
        return True

    def rpc_listVehicles(self) -> list[str]:
        return list(self.vehicles)

    def rpc_enableApiControl(self, enabled: bool, name: str) -> None:
        self.vehicles[name]["api"] = bool(enabled)

    def rpc_armDisarm(self, arm: bool, name: str) -> bool:
        self.vehicles[name]["armed"] = bool(arm)
        return True

    def rpc_simPause(self, paused: bool) -> None:
        self.paused = bool(paused)

    def rpc_simIsPaused(self) -> bool:
        return self.paused

    def rpc_simContinueForTime(self, seconds: float) -> None:
        for v in self.vehicles.values():
            c, s = math.cos(v["yaw"]), math.sin(v["yaw"])
            fwd, right, down = v["vel"]
            v["pos"][0] += (c * fwd - s * right) * seconds
            v["pos"][1] += (s * fwd + c * right) * seconds
            v["pos"][2] += down * seconds
            v["yaw"] += v["yaw_rate"] * seconds
        self.time_ns += round(seconds * 1e9)
        self.paused = True

    def rpc_takeoff(self, timeout_s: float, name: str) -> bool:
        self.vehicles[name]["pos"][2] = -3.0
        return True

    def rpc_land(self, timeout_s: float, name: str) -> bool:
        self.vehicles[name]["pos"][2] = 0.0
        return True

    def rpc_moveByVelocityBodyFrame(self, vx, vy, vz, duration, drivetrain, yaw_mode, name):
        v = self.vehicles[name]
        if not v["api"]:
            raise RuntimeError(f"{name}: API control is not enabled")
        v["vel"] = [float(vx), float(vy), float(vz)]
        v["yaw_rate"] = math.radians(yaw_mode["yaw_or_rate"]) if yaw_mode["is_rate"] else 0.0

    def rpc_getMultirotorState(self, name: str) -> dict[str, Any]:
        v = self.vehicles[name]
        c, s = math.cos(v["yaw"]), math.sin(v["yaw"])
        fwd, right, down = v["vel"]
        kin = {
            "position": _vec(*v["pos"]),
            "orientation": {
                "w_val": math.cos(v["yaw"] / 2),
                "x_val": 0.0,
                "y_val": 0.0,
                "z_val": math.sin(v["yaw"] / 2),
            },
            "linear_velocity": _vec(c * fwd - s * right, s * fwd + c * right, down),
            "angular_velocity": _vec(0.0, 0.0, v["yaw_rate"]),
            "linear_acceleration": _vec(0, 0, 0),
            "angular_acceleration": _vec(0, 0, 0),
        }
        return {
            "kinematics_estimated": kin,
            "timestamp": self.time_ns,
            "landed_state": 1,
            "collision": {"has_collided": False},
            "ready": True,
            "can_arm": True,
        }

    def rpc_simGetImages(self, requests: list[dict], name: str) -> list[dict[str, Any]]:
        index = list(self.vehicles).index(name)
        out = []
        for k, req in enumerate(requests):
            # Deterministic pixels: B, G, R = vehicle, camera, column (raw BGR, like Unreal).
            data = bytearray()
            for _row in range(_IMAGE_H):
                for col in range(_IMAGE_W):
                    data += bytes((index, k, col))
            out.append(
                {
                    "image_data_uint8": bytes(data),
                    "image_data_float": [],
                    "camera_name": req["camera_name"],
                    "camera_position": _vec(0, 0, 0),
                    "camera_orientation": {"w_val": 1.0, "x_val": 0.0, "y_val": 0.0, "z_val": 0.0},
                    "time_stamp": self.time_ns,
                    "message": "",
                    "pixels_as_float": False,
                    "compress": False,
                    "width": _IMAGE_W,
                    "height": _IMAGE_H,
                    "image_type": req["image_type"],
                }
            )
        return out


def _serve_airsim(sock: socket.socket, vehicles: list[str], log_path: str) -> None:
    import msgpack

    world = _AirSimWorld(vehicles)
    with open(log_path, "a", encoding="utf-8") as log:
        while True:
            try:
                conn, _ = sock.accept()
            except OSError:
                return
            unpacker = msgpack.Unpacker(raw=False)
            with conn:
                while True:
                    try:
                        chunk = conn.recv(1 << 16)
                    except OSError:
                        break
                    if not chunk:
                        break
                    unpacker.feed(chunk)
                    for message in unpacker:
                        _kind, msgid, method, params = message
                        log.write(json.dumps({"method": method, "params": params}) + "\n")
                        log.flush()
                        if method == "__shutdown__":
                            conn.sendall(msgpack.packb([1, msgid, None, None]))
                            return
                        try:
                            reply = [1, msgid, None, world.handle(method, params)]
                        except Exception as err:  # the error travels back, as rpclib's does
                            reply = [1, msgid, f"{type(err).__name__}: {err}", None]
                        conn.sendall(msgpack.packb(reply, use_bin_type=True))


def _airsim_main(port_queue, vehicles: list[str], log_path: str) -> None:
    sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    sock.bind(("127.0.0.1", 0))
    sock.listen(4)
    port_queue.put(sock.getsockname()[1])
    _serve_airsim(sock, vehicles, log_path)
    sock.close()


class FakeAirSimServer:
    """A fake Cosys-AirSim msgpack-RPC server in its own process; use as a context manager.

    ``port`` is where it listens on 127.0.0.1; :meth:`calls` returns the logged calls
    (``{"method": ..., "params": [...]}`` in arrival order).
    """

    def __init__(
        self, log_path: str | Path, vehicles: tuple[str, ...] = ("Captor0", "Captor1", "Target")
    ) -> None:
        self.log_path = Path(log_path)
        self.log_path.write_text("")
        ctx = mp.get_context("spawn")
        self._queue = ctx.Queue()
        self._proc = ctx.Process(
            target=_airsim_main, daemon=True, args=(self._queue, list(vehicles), str(self.log_path))
        )
        self.port = 0

    def __enter__(self) -> FakeAirSimServer:
        import queue

        self._proc.start()
        deadline = time.monotonic() + 60.0
        while True:
            try:
                self.port = int(self._queue.get(timeout=0.1))
                return self
            except queue.Empty:
                if not self._proc.is_alive() or time.monotonic() > deadline:
                    raise RuntimeError("the fake AirSim server did not start") from None

    def __exit__(self, *exc: object) -> None:
        self.close()

    def calls(self) -> list[dict[str, Any]]:
        lines = self.log_path.read_text(encoding="utf-8").splitlines()
        return [json.loads(line) for line in lines if line.strip()]

    def close(self) -> None:
        if self._proc.is_alive():
            try:
                from vgswarm.adapters.rpc import RpcClient

                with RpcClient("127.0.0.1", self.port, timeout_s=2.0) as c:
                    c.call("__shutdown__")
            except Exception:
                pass
            self._proc.join(timeout=5)
            if self._proc.is_alive():  # pragma: no cover
                self._proc.terminate()
                self._proc.join(timeout=5)


# ---------------------------------------------------------------------------------- PX4
PX4_MAIN_MODE_POSCTL = 3
PX4_MAIN_MODE_OFFBOARD = 6


class FakePx4:
    """A fake PX4 on loopback UDP (bound to a free port), run in a thread.

    ``address`` is what an adapter connects to (``udpout:127.0.0.1:PORT``). Set ``velocity_ned``,
    ``yaw`` and ``yaw_rate`` to change the telemetry it streams. After :meth:`close`, ``events``
    is the ordered list of what it received: ``("arm", bool)``, ``("mode", main_mode)``,
    ``("setpoint", msg_dict)``; ``setpoints`` holds the SET_POSITION_TARGET_LOCAL_NED dicts.
    """

    def __init__(self, system: int = 1, refuse_arm: bool = False, rate_hz: float = 50.0) -> None:
        os.environ.setdefault("MAVLINK20", "1")
        from pymavlink import mavutil

        self._mavutil = mavutil
        self.system = system
        self.refuse_arm = refuse_arm
        self.rate_hz = rate_hz
        self.conn = mavutil.mavlink_connection(
            "udpin:127.0.0.1:0", source_system=system, source_component=1, dialect="common"
        )
        self.port = int(self.conn.port.getsockname()[1])
        self.address = f"udpout:127.0.0.1:{self.port}"
        self.velocity_ned = (0.0, 0.0, 0.0)
        self.position_ned = (0.0, 0.0, -2.0)
        self.yaw = 0.0
        self.yaw_rate = 0.0
        self.armed = False
        self.main_mode = PX4_MAIN_MODE_POSCTL
        self.events: list[tuple[str, Any]] = []
        self.setpoints: list[dict[str, Any]] = []
        self.offboard_since: int | None = None
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, daemon=True, name="fake-px4")
        self._t0 = time.monotonic()

    def __enter__(self) -> FakePx4:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=5)
        self.conn.close()

    def _loop(self) -> None:
        mavlink = self._mavutil.mavlink
        period = 1.0 / self.rate_hz
        next_tx = 0.0
        while not self._stop.is_set():
            msg = self.conn.recv_match(blocking=True, timeout=period / 2)
            if msg is not None:
                self._handle(msg, mavlink)
            now = time.monotonic()
            # Stream only once a client is known (udpin learns it from the first packet).
            if now >= next_tx and self._peer_known():
                next_tx = now + period
                self._send_telemetry(mavlink, now)

    def _peer_known(self) -> bool:
        return bool(getattr(self.conn, "clients", None) or getattr(self.conn, "last_address", None))

    def _send_telemetry(self, mavlink, now: float) -> None:
        ms = int((now - self._t0) * 1000)
        base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if self.armed:
            base |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        custom = self.main_mode << 16
        mav = self.conn.mav
        mav.heartbeat_send(
            mavlink.MAV_TYPE_QUADROTOR,
            mavlink.MAV_AUTOPILOT_PX4,
            base,
            custom,
            mavlink.MAV_STATE_ACTIVE,
        )
        mav.local_position_ned_send(ms, *self.position_ned, *self.velocity_ned)
        mav.attitude_send(ms, 0.0, 0.0, self.yaw, 0.0, 0.0, self.yaw_rate)

    def _handle(self, msg, mavlink) -> None:
        kind = msg.get_type()
        if kind == "COMMAND_LONG":
            if msg.target_system not in (0, self.system):
                return
            result = mavlink.MAV_RESULT_ACCEPTED
            if msg.command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
                if self.refuse_arm and msg.param1 > 0.5:
                    result = mavlink.MAV_RESULT_DENIED
                else:
                    self.armed = msg.param1 > 0.5
                    self.events.append(("arm", self.armed))
            elif msg.command == mavlink.MAV_CMD_DO_SET_MODE:
                main = int(msg.param2)
                # PX4 rejects OFFBOARD unless setpoints are already streaming.
                if main == PX4_MAIN_MODE_OFFBOARD and not self.setpoints:
                    result = mavlink.MAV_RESULT_DENIED
                else:
                    self.main_mode = main
                    self.events.append(("mode", main))
                    if main == PX4_MAIN_MODE_OFFBOARD:
                        self.offboard_since = len(self.setpoints)
            else:
                result = mavlink.MAV_RESULT_UNSUPPORTED
            self.conn.mav.command_ack_send(msg.command, result)
        elif kind == "SET_POSITION_TARGET_LOCAL_NED":
            if msg.target_system not in (0, self.system):
                return
            d = msg.to_dict()
            d["received_mode"] = self.main_mode
            d["received_armed"] = self.armed
            with self._lock:
                self.setpoints.append(d)
                self.events.append(("setpoint", d))
