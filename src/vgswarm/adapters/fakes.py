"""Fake peers that speak the real protocols, for tests and for trying the adapters offline.

* :class:`FakeAirSimServer`: a msgpack-RPC server in a separate process (TCP, loopback, port
  chosen by the OS) implementing the calls :class:`~vgswarm.adapters.airsim.AirSimSwarm` and the
  official ``cosysairsim`` client's basics use (connection checks, API control, arming, the
  simulation clock, velocity moves answered when they end or are superseded, state, pose, raw
  and PNG images, reset; ``''`` for the default vehicle), with small deterministic answers;
  every call is appended to a JSON-lines log.
* :class:`FakePx4`: a MAVLink peer on loopback UDP (a thread, ``pymavlink``) that behaves like a
  PX4 autopilot as far as offboard control goes: HEARTBEAT with PX4 custom main and sub modes,
  telemetry (LOCAL_POSITION_NED, ATTITUDE, GLOBAL_POSITION_INT, SYS_STATUS), COMMAND_ACK for
  arming, mode changes and message requests, PX4's offboard rules (a setpoint stream of more than
  a second before OFFBOARD, Hold when it stops, only frames 1 and 8), and a record of every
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
# What a Cosys-AirSim 3.x server reports; the official client (cosysairsim 3.5) is version 4 and
# wants a server of at least 4 in confirmConnection.
AIRSIM_SERVER_VERSION = 4
AIRSIM_MIN_CLIENT_VERSION = 4
AIRSIM_FRAME_S = 1.0 / 60.0  # one rendered frame, for simContinueForFrames
_TAKEOFF_S = 1.0  # how long the fake's takeoff and land take (simulated)


def _vec(x: float, y: float, z: float) -> dict[str, float]:
    return {"x_val": float(x), "y_val": float(y), "z_val": float(z)}


def _quat_yaw(yaw: float) -> dict[str, float]:
    return {"w_val": math.cos(yaw / 2), "x_val": 0.0, "y_val": 0.0, "z_val": math.sin(yaw / 2)}


class _Task:
    """A motion call in progress: answered when it ends (``True``) or is superseded
    (``False``), as AirSim's ``SingleTaskCall`` + ``waitForFunction`` do."""

    def __init__(self, reply: Any, end_ns: int, on_end: Any = None) -> None:
        self.reply, self.end_ns, self.on_end = reply, end_ns, on_end


class _AirSimWorld:
    """The fake server's state: vehicles moved exactly by their current velocity command.

    Simulated time advances by ``simContinueForTime``/``simContinueForFrames`` and, while not
    paused, with the wall clock (:meth:`tick`). Motion calls (``moveByVelocity*``, ``takeoff``,
    ``land``, ``hover``) are answered only when they end or the next motion call for the same
    vehicle supersedes them: ``handle`` returns :data:`_LATER` for them and the server sends the
    answer through the task's ``reply``.
    """

    def __init__(self, vehicles: list[str]) -> None:
        self.names = list(vehicles)
        self.time_ns = 0
        self.paused = False
        self.tasks: dict[str, _Task] = {}
        self._wall = time.monotonic()
        self.reset_state()

    def reset_state(self) -> None:
        self.vehicles = {
            v: {
                "pos": [0.0, 2.0 * i, -2.0],
                "vel": [0.0, 0.0, 0.0],  # FRD body frame (body=True) or NED (body=False)
                "body": True,
                "yaw": 0.0,
                "yaw_rate": 0.0,
                "api": False,
                "armed": False,
            }
            for i, v in enumerate(self.names)
        }

    # ------------------------------------------------------------------ dispatch
    def handle(self, method: str, params: list, reply: Any = None) -> Any:
        fn = getattr(self, "rpc_" + method, None)
        if fn is None:
            raise KeyError(f"rpc method {method} not found")
        if method in _MOTION_CALLS:
            return fn(*params, reply=reply)
        return fn(*params)

    def vehicle(self, name: str) -> dict[str, Any]:
        """``''`` is the default vehicle (the first in settings), as in AirSim."""
        if name == "":
            name = self.names[0]
        try:
            return self.vehicles[name]
        except KeyError:
            raise KeyError(f"vehicle {name!r} not found (the server has {self.names})") from None

    def _name(self, name: str) -> str:
        self.vehicle(name)
        return name or self.names[0]

    # ------------------------------------------------------------------ time
    def tick(self) -> None:
        """Advance with the wall clock while the simulation runs (AirSim's ClockSpeed 1)."""
        now = time.monotonic()
        if not self.paused:
            self.advance(now - self._wall)
        self._wall = now

    def advance(self, seconds: float) -> None:
        """Move every vehicle by ``seconds`` of simulated time, ending tasks on the way."""
        end_ns = self.time_ns + round(seconds * 1e9)
        while True:
            due = [(t.end_ns, n) for n, t in self.tasks.items() if t.end_ns <= end_ns]
            stop_ns = min(due)[0] if due else end_ns
            self._integrate((stop_ns - self.time_ns) * 1e-9)
            self.time_ns = stop_ns
            if not due:
                return
            for when, name in sorted(due):
                if when == stop_ns:
                    self._finish(name, True)

    def _integrate(self, dt: float) -> None:
        for v in self.vehicles.values():
            if v["body"]:
                c, s = math.cos(v["yaw"]), math.sin(v["yaw"])
                fwd, right, down = v["vel"]
                north, east = c * fwd - s * right, s * fwd + c * right
            else:
                north, east, down = v["vel"]
            v["pos"][0] += north * dt
            v["pos"][1] += east * dt
            v["pos"][2] += down * dt
            v["yaw"] += v["yaw_rate"] * dt

    def _finish(self, name: str, completed: bool) -> None:
        task = self.tasks.pop(name, None)
        if task is None:
            return
        v = self.vehicles[name]
        if completed:
            # A finished move leaves the vehicle hovering where it is.
            v["vel"], v["yaw_rate"] = [0.0, 0.0, 0.0], 0.0
            if task.on_end is not None:
                task.on_end(v)
        if task.reply is not None:
            task.reply(completed)

    def _start_task(self, name: str, duration_s: float, reply: Any, on_end: Any = None) -> object:
        self._finish(name, False)  # the new motion call supersedes the running one
        end_ns = self.time_ns + max(0, round(float(duration_s) * 1e9))
        self.tasks[name] = _Task(reply, end_ns, on_end)
        if end_ns == self.time_ns:
            self._finish(name, True)
        return _LATER

    def _require_api(self, name: str) -> dict[str, Any]:
        v = self.vehicle(name)
        if not v["api"]:
            raise RuntimeError(f"{self._name(name)}: API control is not enabled")
        return v

    # ------------------------------------------------------------------ connection
    def rpc_ping(self) -> bool:
        return True

    def rpc_getServerVersion(self) -> int:
        return AIRSIM_SERVER_VERSION

    def rpc_getMinRequiredClientVersion(self) -> int:
        return AIRSIM_MIN_CLIENT_VERSION

    def rpc_listVehicles(self) -> list[str]:
        return list(self.names)

    def rpc_reset(self) -> None:
        """Vehicles back to their start, API control and arming released (as AirSim does)."""
        for name in list(self.tasks):
            self._finish(name, False)
        self.reset_state()

    # ------------------------------------------------------------------ vehicle
    def rpc_enableApiControl(self, enabled: bool, name: str = "") -> None:
        self.vehicle(name)["api"] = bool(enabled)

    def rpc_isApiControlEnabled(self, name: str = "") -> bool:
        return bool(self.vehicle(name)["api"])

    def rpc_armDisarm(self, arm: bool, name: str = "") -> bool:
        self.vehicle(name)["armed"] = bool(arm)
        return True

    # ------------------------------------------------------------------ simulation clock
    def rpc_simPause(self, paused: bool) -> None:
        self.tick()
        self.paused = bool(paused)

    def rpc_simIsPaused(self) -> bool:
        return self.paused

    def rpc_simContinueForTime(self, seconds: float) -> None:
        self.tick()
        self.advance(float(seconds))
        self.paused = True

    def rpc_simContinueForFrames(self, frames: int) -> None:
        self.tick()
        self.advance(int(frames) * AIRSIM_FRAME_S)
        self.paused = True

    # ------------------------------------------------------------------ motion (answered later)
    def rpc_takeoff(self, timeout_s: float, name: str = "", reply: Any = None) -> object:
        self._require_api(name)

        def up(v):
            v["pos"][2] = -3.0

        return self._start_task(self._name(name), min(float(timeout_s), _TAKEOFF_S), reply, up)

    def rpc_land(self, timeout_s: float, name: str = "", reply: Any = None) -> object:
        self._require_api(name)

        def down(v):
            v["pos"][2] = 0.0

        return self._start_task(self._name(name), min(float(timeout_s), _TAKEOFF_S), reply, down)

    def rpc_hover(self, name: str = "", reply: Any = None) -> object:
        v = self._require_api(name)
        v["vel"], v["yaw_rate"] = [0.0, 0.0, 0.0], 0.0
        return self._start_task(self._name(name), 0.0, reply)

    def _velocity(self, frd_or_ned, body, duration, yaw_mode, name, reply) -> object:
        v = self._require_api(name)
        v["vel"], v["body"] = [float(c) for c in frd_or_ned], body
        v["yaw_rate"] = math.radians(yaw_mode["yaw_or_rate"]) if yaw_mode["is_rate"] else 0.0
        return self._start_task(self._name(name), duration, reply)

    def rpc_moveByVelocityBodyFrame(
        self, vx, vy, vz, duration, drivetrain, yaw_mode, name="", reply=None
    ):
        return self._velocity((vx, vy, vz), True, duration, yaw_mode, name, reply)

    def rpc_moveByVelocity(self, vx, vy, vz, duration, drivetrain, yaw_mode, name="", reply=None):
        return self._velocity((vx, vy, vz), False, duration, yaw_mode, name, reply)

    # ------------------------------------------------------------------ state
    def _ned_velocity(self, v: dict[str, Any]) -> tuple[float, float, float]:
        if not v["body"]:
            return tuple(v["vel"])
        c, s = math.cos(v["yaw"]), math.sin(v["yaw"])
        fwd, right, down = v["vel"]
        return (c * fwd - s * right, s * fwd + c * right, down)

    def rpc_getMultirotorState(self, name: str = "") -> dict[str, Any]:
        v = self.vehicle(name)
        kin = {
            "position": _vec(*v["pos"]),
            "orientation": _quat_yaw(v["yaw"]),
            "linear_velocity": _vec(*self._ned_velocity(v)),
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

    def rpc_simGetVehiclePose(self, name: str = "") -> dict[str, Any]:
        v = self.vehicle(name)
        return {"position": _vec(*v["pos"]), "orientation": _quat_yaw(v["yaw"])}

    # ------------------------------------------------------------------ images
    def _pixels(self, name: str, camera: int) -> bytes:
        """Deterministic raw BGR pixels (like Unreal): B, G, R = vehicle, camera, column."""
        index = self.names.index(self._name(name))
        row = b"".join(bytes((index, camera, col)) for col in range(_IMAGE_W))
        return row * _IMAGE_H

    @staticmethod
    def _png(bgr: bytes) -> bytes:
        import io

        from PIL import Image

        # Real servers compress RGB into PNG (the decoded image is RGB, not BGR).
        rgb = bytearray(bgr)
        rgb[0::3], rgb[2::3] = bgr[2::3], bgr[0::3]
        buf = io.BytesIO()
        Image.frombytes("RGB", (_IMAGE_W, _IMAGE_H), bytes(rgb)).save(buf, format="PNG")
        return buf.getvalue()

    def rpc_simGetImage(
        self, camera_name: str, image_type: int, name: str = "", annotation_name: str = ""
    ) -> bytes:
        """One compressed (PNG) image, as AirSim's simGetImage returns it."""
        self.vehicle(name)
        return self._png(self._pixels(name, _camera_index(camera_name)))

    def rpc_simGetImages(self, requests: list[dict], name: str = "") -> list[dict[str, Any]]:
        self.vehicle(name)
        out = []
        for k, req in enumerate(requests):
            data = self._pixels(name, k)
            compress = bool(req.get("compress", True))
            out.append(
                {
                    "image_data_uint8": self._png(data) if compress else data,
                    "image_data_float": [],
                    "camera_name": req["camera_name"],
                    "camera_position": _vec(0, 0, 0),
                    "camera_orientation": _quat_yaw(0.0),
                    "time_stamp": self.time_ns,
                    "message": "",
                    "pixels_as_float": False,
                    "compress": compress,
                    "width": _IMAGE_W,
                    "height": _IMAGE_H,
                    "image_type": req["image_type"],
                    "annotation_name": req.get("annotation_name", ""),
                }
            )
        return out


_LATER = object()  # a motion call: the answer is sent when the motion ends or is superseded
_MOTION_CALLS = frozenset({"takeoff", "land", "hover", "moveByVelocityBodyFrame", "moveByVelocity"})


def _camera_index(camera_name: str) -> int:
    names = ("front", "right", "back", "left")
    return names.index(camera_name) if camera_name in names else 0


def _serve_airsim(sock: socket.socket, vehicles: list[str], log_path: str) -> None:
    """Serve every connection from one thread (select), so that a motion call left unanswered
    does not hold up the calls behind it, as rpclib's worker threads do not."""
    import select

    import msgpack

    world = _AirSimWorld(vehicles)
    unpackers: dict[socket.socket, Any] = {}
    sock.setblocking(False)

    def send(conn: socket.socket, msgid: int, error: Any, result: Any) -> None:
        try:
            conn.sendall(msgpack.packb([1, msgid, error, result], use_bin_type=True))
        except OSError:
            pass  # the client went away; its pending answers go nowhere

    with open(log_path, "a", encoding="utf-8") as log:
        while True:
            readable, _, _ = select.select([sock, *unpackers], [], [], 0.002)
            world.tick()
            for s in readable:
                if s is sock:
                    try:
                        conn, _ = sock.accept()
                    except OSError:
                        return
                    conn.setblocking(True)
                    conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
                    unpackers[conn] = msgpack.Unpacker(raw=False)
                    continue
                try:
                    chunk = s.recv(1 << 16)
                except OSError:
                    chunk = b""
                if not chunk:
                    unpackers.pop(s)
                    s.close()
                    continue
                unpackers[s].feed(chunk)
                for message in unpackers[s]:
                    if message[0] == 2:  # a notification: [2, method, params], no answer
                        _kind, method, params = message
                        msgid = None
                    else:
                        _kind, msgid, method, params = message
                    log.write(json.dumps({"method": method, "params": params}) + "\n")
                    log.flush()
                    if method == "__shutdown__":
                        send(s, msgid, None, None)
                        return

                    def reply(result, conn=s, msgid=msgid):
                        if msgid is not None:
                            send(conn, msgid, None, result)

                    try:
                        result = world.handle(method, params, reply)
                    except Exception as err:  # the error travels back, as rpclib's does
                        if msgid is not None:
                            send(s, msgid, f"{type(err).__name__}: {err}", None)
                        continue
                    if result is not _LATER and msgid is not None:
                        send(s, msgid, None, result)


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
PX4_MAIN_MODE_AUTO = 4
PX4_MAIN_MODE_OFFBOARD = 6
PX4_AUTO_SUB_MODE_LOITER = 3  # AUTO.LOITER: what PX4 and MAVSDK call "Hold"
MAV_FRAME_LOCAL_NED = 1
MAV_FRAME_BODY_NED = 8
# PX4's receiver (mavlink_receiver.cpp) accepts only these frames in SET_POSITION_TARGET_LOCAL_NED;
# anything else is dropped with "coordinate frame unsupported" and is not even a keep-alive.
PX4_SETPOINT_FRAMES = (MAV_FRAME_LOCAL_NED, MAV_FRAME_BODY_NED)
# PX4 SITL's default home (Zurich), for GLOBAL_POSITION_INT.
HOME_LAT_DEG, HOME_LON_DEG, HOME_ALT_M = 47.397742, 8.545594, 488.0
_EARTH_RADIUS_M = 6_378_137.0
# PX4 v1.14, official release: major << 24 | minor << 16 | patch << 8 | FIRMWARE_VERSION_TYPE.
PX4_FLIGHT_SW_VERSION = (1 << 24) | (14 << 16) | (0 << 8) | 255
_ON_REQUEST = (148, 242)  # AUTOPILOT_VERSION, HOME_POSITION: sent only when asked for


class FakePx4:
    """A fake PX4 on loopback UDP (bound to a free port), run in a thread.

    Behaves like PX4 where offboard control is concerned:

    * OFFBOARD (``MAV_CMD_DO_SET_MODE``, main mode 6) is refused unless setpoints have been
      streaming without a gap for more than ``prestream_s`` (PX4: more than 1 s);
    * in OFFBOARD, ``offboard_loss_s`` without a setpoint (PX4's ``COM_OF_LOSS_T``) switches to
      Hold (AUTO.LOITER), PX4's offboard-loss failsafe without RC;
    * SET_POSITION_TARGET_LOCAL_NED in frames other than LOCAL_NED (1) and BODY_NED (8) is
      dropped (recorded in ``ignored``) and does not keep offboard alive;
    * HEARTBEAT at ``heartbeat_hz`` with the PX4 custom main *and* sub mode;
      LOCAL_POSITION_NED, ATTITUDE, GLOBAL_POSITION_INT, SYS_STATUS and EXTENDED_SYS_STATE
      at ``rate_hz`` (SYS_STATUS at 2 Hz), each changeable with ``MAV_CMD_SET_MESSAGE_INTERVAL``;
      AUTOPILOT_VERSION and HOME_POSITION on ``MAV_CMD_REQUEST_MESSAGE`` (the former also on
      ``MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES``); COMMAND_ACK for every COMMAND_LONG/INT.

    ``address`` is what an adapter connects to (``udpout:127.0.0.1:PORT``). With ``send_to``, the
    fake streams from start-up to ``127.0.0.1:send_to``, as PX4 SITL streams to the offboard API
    port 14540: connect with ``udpin:127.0.0.1:<send_to>`` (``listen_address``). Set
    ``velocity_ned``, ``position_ned``, ``yaw`` and ``yaw_rate`` to change the telemetry (the fake
    does not fly), :meth:`set_mode` to switch modes as a pilot would, :meth:`mute` to stop
    sending. ``events`` is the ordered list of what happened: ``("arm", bool)``,
    ``("mode", main_mode)``, ``("setpoint", msg_dict)``, ``("failsafe", reason)``;
    ``setpoints`` holds the accepted SET_POSITION_TARGET_LOCAL_NED dicts.
    """

    def __init__(
        self,
        system: int = 1,
        refuse_arm: bool = False,
        rate_hz: float = 50.0,
        heartbeat_hz: float = 1.0,
        send_to: int | None = None,
        prestream_s: float = 1.0,
        offboard_loss_s: float = 0.5,
    ) -> None:
        os.environ.setdefault("MAVLINK20", "1")
        from pymavlink import mavutil

        self._mavutil = mavutil
        mavlink = mavutil.mavlink
        self.system = system
        self.refuse_arm = refuse_arm
        self.rate_hz = rate_hz
        self.prestream_s = float(prestream_s)
        self.offboard_loss_s = float(offboard_loss_s)
        self.conn = mavutil.mavlink_connection(
            "udpin:127.0.0.1:0", source_system=system, source_component=1, dialect="common"
        )
        self.port = int(self.conn.port.getsockname()[1])
        self.address = f"udpout:127.0.0.1:{self.port}"
        self.listen_address = None if send_to is None else f"udpin:127.0.0.1:{int(send_to)}"
        if send_to is not None:
            # pymavlink's udpin writes to every client it knows: make the offboard port one.
            peer = ("127.0.0.1", int(send_to))
            self.conn.clients.add(peer)
            self.conn.clients_last_alive[peer] = time.time()
        self.velocity_ned = (0.0, 0.0, 0.0)
        self.position_ned = (0.0, 0.0, -2.0)
        self.yaw = 0.0
        self.yaw_rate = 0.0
        self.armed = False
        self.main_mode = PX4_MAIN_MODE_POSCTL
        self.sub_mode = 0
        self.events: list[tuple[str, Any]] = []
        self.setpoints: list[dict[str, Any]] = []
        self.ignored: list[dict[str, Any]] = []
        self.commands: list[tuple[int, tuple[float, ...]]] = []
        self.offboard_since: int | None = None
        # Period (s) of each streamed message; None: not streamed (SET_MESSAGE_INTERVAL -1).
        fast = 1.0 / rate_hz
        self.intervals: dict[int, float | None] = {
            mavlink.MAVLINK_MSG_ID_HEARTBEAT: 1.0 / heartbeat_hz,
            mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED: fast,
            mavlink.MAVLINK_MSG_ID_ATTITUDE: fast,
            mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: fast,
            mavlink.MAVLINK_MSG_ID_SYS_STATUS: 0.5,
            mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 0.5,
        }
        self._defaults = dict(self.intervals)
        self._next_tx = dict.fromkeys(self.intervals, 0.0)
        self._stream_since: float | None = None  # start of the current unbroken setpoint stream
        self._last_setpoint = -math.inf
        self._muted = threading.Event()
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

    def mute(self, muted: bool = True) -> None:
        """Stop (or resume) sending anything, as a vehicle whose link went down."""
        if muted:
            self._muted.set()
        else:
            self._muted.clear()

    def set_mode(self, main_mode: int, sub_mode: int = 0) -> None:
        """Switch mode on the vehicle's side (a pilot taking over, a failsafe)."""
        with self._lock:
            self.main_mode, self.sub_mode = int(main_mode), int(sub_mode)
            self.events.append(("mode", self.main_mode))

    @property
    def custom_mode(self) -> int:
        """PX4's HEARTBEAT custom_mode: sub mode in bits 24-31, main mode in bits 16-23."""
        return (self.sub_mode << 24) | (self.main_mode << 16)

    # ------------------------------------------------------------------ loop
    def _loop(self) -> None:
        mavlink = self._mavutil.mavlink
        while not self._stop.is_set():
            msg = self.conn.recv_match(blocking=True, timeout=0.005)
            while msg is not None:
                self._handle(msg, mavlink)
                msg = self.conn.recv_match(blocking=False)
            now = time.monotonic()
            self._offboard_watchdog(now)
            if self._muted.is_set() or not self._peer_known():
                continue  # udpin learns a client from its first packet (or from send_to)
            for msg_id, period in self.intervals.items():
                if period is not None and now >= self._next_tx[msg_id]:
                    self._next_tx[msg_id] = now + period
                    self._send(msg_id, mavlink, now)

    def _peer_known(self) -> bool:
        return bool(self.conn.clients)

    def _offboard_watchdog(self, now: float) -> None:
        with self._lock:
            if now - self._last_setpoint > self.offboard_loss_s:
                self._stream_since = None
            if self.main_mode == PX4_MAIN_MODE_OFFBOARD and self._stream_since is None:
                self.main_mode, self.sub_mode = PX4_MAIN_MODE_AUTO, PX4_AUTO_SUB_MODE_LOITER
                self.events.append(("failsafe", "offboard setpoints lost"))
                self.events.append(("mode", self.main_mode))

    def _send(self, msg_id: int, mavlink, now: float) -> None:
        mav = self.conn.mav
        ms = int((now - self._t0) * 1000)
        if msg_id == mavlink.MAVLINK_MSG_ID_HEARTBEAT:
            base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
            if self.armed:
                base |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
            state = mavlink.MAV_STATE_ACTIVE if self.armed else mavlink.MAV_STATE_STANDBY
            mav.heartbeat_send(
                mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, base, self.custom_mode, state
            )
        elif msg_id == mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED:
            mav.local_position_ned_send(ms, *self.position_ned, *self.velocity_ned)
        elif msg_id == mavlink.MAVLINK_MSG_ID_ATTITUDE:
            mav.attitude_send(ms, 0.0, 0.0, self.yaw, 0.0, 0.0, self.yaw_rate)
        elif msg_id == mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT:
            n, e, d = self.position_ned
            vn, ve, vd = self.velocity_ned
            lat = HOME_LAT_DEG + math.degrees(n / _EARTH_RADIUS_M)
            lon = HOME_LON_DEG + math.degrees(
                e / (_EARTH_RADIUS_M * math.cos(math.radians(HOME_LAT_DEG)))
            )
            hdg = round(math.degrees(self.yaw) % 360.0 * 100) % 36000
            mav.global_position_int_send(
                ms,
                round(lat * 1e7),
                round(lon * 1e7),
                round((HOME_ALT_M - d) * 1000),
                round(-d * 1000),
                round(vn * 100),
                round(ve * 100),
                round(vd * 100),
                hdg,
            )
        elif msg_id == mavlink.MAVLINK_MSG_ID_SYS_STATUS:
            sensors = (
                mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO
                | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
                | mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG
                | mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
                | mavlink.MAV_SYS_STATUS_SENSOR_GPS
                | mavlink.MAV_SYS_STATUS_PREARM_CHECK  # PX4: pre-arm checks pass (armable)
            )
            # 12.15 V, 1.2 A, 90 % battery; all sensors present, enabled and healthy.
            mav.sys_status_send(sensors, sensors, sensors, 200, 12150, 120, 90, 0, 0, 0, 0, 0, 0)
        elif msg_id == mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE:
            landed = (
                mavlink.MAV_LANDED_STATE_IN_AIR
                if self.armed
                else mavlink.MAV_LANDED_STATE_ON_GROUND
            )
            mav.extended_sys_state_send(mavlink.MAV_VTOL_STATE_UNDEFINED, landed)
        elif msg_id == mavlink.MAVLINK_MSG_ID_HOME_POSITION:
            lat, lon = round(HOME_LAT_DEG * 1e7), round(HOME_LON_DEG * 1e7)
            q = [1.0, 0.0, 0.0, 0.0]
            mav.home_position_send(lat, lon, round(HOME_ALT_M * 1000), 0, 0, 0, q, 0, 0, 0)
        elif msg_id == mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            caps = (
                mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT
                | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
                | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT
                | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
                | mavlink.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
                | mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
            )
            zeros8 = [0] * 8
            mav.autopilot_version_send(
                caps, PX4_FLIGHT_SW_VERSION, 0, 0, 0, zeros8, zeros8, zeros8, 0, 0, self.system
            )

    # ------------------------------------------------------------------ receiving
    def _handle(self, msg, mavlink) -> None:
        kind = msg.get_type()
        if kind == "COMMAND_LONG":
            params = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6)
            self._command(msg, msg.command, params, mavlink)
        elif kind == "COMMAND_INT":
            params = (msg.param1, msg.param2, msg.param3, msg.param4, msg.x, msg.y)
            self._command(msg, msg.command, params, mavlink)
        elif kind == "SET_POSITION_TARGET_LOCAL_NED":
            if msg.target_system not in (0, self.system):
                return
            d = msg.to_dict()
            with self._lock:
                if msg.coordinate_frame not in PX4_SETPOINT_FRAMES:
                    self.ignored.append(d)
                    return
                now = time.monotonic()
                if self._stream_since is None:
                    self._stream_since = now
                self._last_setpoint = now
                d["received_mode"] = self.main_mode
                d["received_armed"] = self.armed
                self.setpoints.append(d)
                self.events.append(("setpoint", d))

    def _command(self, msg, command: int, params: tuple[float, ...], mavlink) -> None:
        if msg.target_system not in (0, self.system):
            return
        self.commands.append((int(command), tuple(float(p) for p in params)))
        send_after: int | None = None
        result = mavlink.MAV_RESULT_ACCEPTED
        with self._lock:
            if command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
                if self.refuse_arm and params[0] > 0.5:
                    result = mavlink.MAV_RESULT_DENIED
                else:
                    self.armed = params[0] > 0.5
                    self.events.append(("arm", self.armed))
            elif command == mavlink.MAV_CMD_DO_SET_MODE:
                result = self._set_mode(int(params[0]), int(params[1]), int(params[2]), mavlink)
            elif command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
                msg_id, interval_us = int(params[0]), params[1]
                if msg_id not in self.intervals:
                    result = mavlink.MAV_RESULT_DENIED
                elif interval_us < 0:
                    self.intervals[msg_id] = None
                elif interval_us == 0:
                    self.intervals[msg_id] = self._defaults[msg_id]
                else:
                    self.intervals[msg_id] = interval_us * 1e-6
            elif command == mavlink.MAV_CMD_REQUEST_MESSAGE:
                msg_id = int(params[0])
                if msg_id in self.intervals or msg_id in _ON_REQUEST:
                    send_after = msg_id
                else:
                    result = mavlink.MAV_RESULT_DENIED
            elif command == mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
                send_after = mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION
            else:
                result = mavlink.MAV_RESULT_UNSUPPORTED
        self.conn.mav.command_ack_send(
            command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()
        )
        if send_after is not None:
            self._send(send_after, mavlink, time.monotonic())

    def _set_mode(self, base: int, main: int, sub: int, mavlink) -> int:
        if not base & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return mavlink.MAV_RESULT_UNSUPPORTED  # only PX4 custom modes are modelled
        if main == PX4_MAIN_MODE_OFFBOARD:
            # PX4 switches to OFFBOARD only on a setpoint stream older than about a second.
            now = time.monotonic()
            streaming = self._stream_since is not None and now - self._last_setpoint <= (
                self.offboard_loss_s
            )
            if not streaming or now - self._stream_since <= self.prestream_s:
                return mavlink.MAV_RESULT_DENIED
        # Only AUTO has sub modes; PX4 keeps the one asked for (MAVSDK's Hold: AUTO.LOITER).
        self.main_mode, self.sub_mode = main, sub if main == PX4_MAIN_MODE_AUTO else 0
        self.events.append(("mode", main))
        if main == PX4_MAIN_MODE_OFFBOARD:
            self.offboard_since = len(self.setpoints)
        return mavlink.MAV_RESULT_ACCEPTED
