"""UAV state and dynamics settings as arrays over bodies.

Two models fly a velocity set-point (:mod:`vgswarm.compiled.vehicles`):

- the ideal point: a first-order lag (time constant ``tau``) whose output acceleration is
  capped (``max_accel``) and whose speed never exceeds ``max_speed``; yaw rate likewise;
- a quadrotor (:mod:`vgswarm.compiled.quadrotor`): a rigid body with rotors, flown by a
  cascaded autopilot, for bodies whose :class:`~vgswarm.config.VehicleSpec` has an airframe.

Body-frame commands are held in the body frame: they are rotated by the current heading at
every physics step, as an autopilot in body-velocity mode does.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from vgswarm.compiled.calls import KernelCall
from vgswarm.compiled.quadrotor import Airframe, Attitude, hover, level_quaternion, roll_pitch_all
from vgswarm.compiled.vehicles import Bodies, Commands, Contacts, Dynamics, advance
from vgswarm.config import AirframeSpec, VehicleSpec

_ADVANCE, _ROLL_PITCH_ALL = KernelCall(advance), KernelCall(roll_pitch_all)

# Autopilot and rigid body run at this rate at least (the motors' and rate loop's time
# constants are a few hundredths of a second).
MAX_INNER_DT_S = 0.002


class VehicleParams(NamedTuple):
    """Per-body limits, as arrays of shape (b,)."""

    tau: np.ndarray
    max_accel: np.ndarray
    max_speed: np.ndarray
    yaw_tau: np.ndarray
    max_yaw_rate: np.ndarray

    @classmethod
    def stack(cls, parts: list[VehicleParams]) -> VehicleParams:
        return cls(*(np.concatenate([getattr(p, f) for p in parts]) for f in cls._fields))


@dataclass(slots=True)
class VehicleState:
    """Mutable state of ``b`` bodies (world frame)."""

    position: np.ndarray  # (b, 3)
    velocity: np.ndarray  # (b, 3)
    yaw: np.ndarray  # (b,)
    yaw_rate: np.ndarray  # (b,)

    def copy(self) -> VehicleState:
        return VehicleState(
            self.position.copy(), self.velocity.copy(), self.yaw.copy(), self.yaw_rate.copy()
        )


def vehicle_params(vehicle: VehicleSpec, count: int) -> VehicleParams:
    """Limits of ``count`` bodies of one vehicle kind, as arrays."""
    full = np.full
    return VehicleParams(
        tau=full(count, vehicle.tau_s),
        max_accel=full(count, vehicle.max_accel_mps2),
        max_speed=full(count, vehicle.max_speed_mps),
        yaw_tau=full(count, vehicle.yaw_tau_s),
        max_yaw_rate=full(count, vehicle.max_yaw_rate_rps),
    )


def airframe_arrays(vehicles: list[tuple[VehicleSpec, int]]) -> tuple[Airframe, np.ndarray]:
    """The :class:`Airframe` of bodies listed as ``(vehicle, count)`` in order, and which of
    them are quadrotors (bodies without an airframe get the first one's, or a placeholder's,
    values, which they never use)."""
    frames = [v.airframe for v, _ in vehicles if v.airframe is not None]
    filler = frames[0] if frames else _PLACEHOLDER
    rows: dict[str, list[np.ndarray]] = {f: [] for f in Airframe._fields}
    quadrotor = []
    for vehicle, count in vehicles:
        a = vehicle.airframe or filler
        values = {
            "mass": a.mass_kg, "arm": a.arm_m, "thrust_coeff": a.thrust_coeff,
            "torque_coeff": a.torque_coeff, "rotor_min": a.rotor_speed_min_rads,
            "rotor_max": a.rotor_speed_max_rads, "motor_tau": a.motor_tau_s,
            "drag_xy": a.drag_coeff_xy, "drag_z": a.drag_coeff_z,
            "rotor_drag": a.rotor_drag_coeff, "max_tilt": np.deg2rad(a.max_tilt_deg),
            "attitude_gain": a.attitude_gain, "rate_gain": a.rate_gain,
            "max_body_rate": a.max_body_rate_rads, "velocity_gain": 1.0 / vehicle.tau_s,
            "velocity_integral_gain": a.velocity_integral_gain,
            "max_accel": vehicle.max_accel_mps2, "max_speed": vehicle.max_speed_mps,
            "max_yaw_rate": vehicle.max_yaw_rate_rps,
        }  # fmt: skip
        for name in Airframe._fields:
            if name == "inertia":
                rows[name].append(np.tile(np.asarray(a.inertia_kgm2, dtype=float), (count, 1)))
            else:
                rows[name].append(np.full(count, float(values[name])))
        quadrotor.append(np.full(count, vehicle.airframe is not None))
    frame = Airframe(*(np.ascontiguousarray(np.concatenate(rows[f])) for f in Airframe._fields))
    return frame, np.concatenate(quadrotor)


def resting_attitude(yaw: np.ndarray, airframe: Airframe, quadrotor: np.ndarray) -> Attitude:
    """Every body level at its ``yaw``, at rest; quadrotors' rotors at hover speed."""
    b = len(yaw)
    attitude = Attitude(np.zeros((b, 4)), np.zeros((b, 3)), np.zeros((b, 4)), np.zeros((b, 3)))
    for i in range(b):
        if quadrotor[i]:
            hover(attitude, airframe, i, float(yaw[i]))
        else:
            level_quaternion(float(yaw[i]), attitude.quaternion[i])
    return attitude


def inner_steps(physics_dt: float) -> int:
    """Autopilot and rigid-body steps per physics step."""
    return max(1, int(np.ceil(physics_dt / MAX_INNER_DT_S - 1e-9)))


# Values for bodies flown as points in a swarm without quadrotors (never read by the model).
_PLACEHOLDER = AirframeSpec(
    mass_kg=1.0, inertia_kgm2=(0.01, 0.01, 0.02), arm_m=0.2, thrust_coeff=1e-5,
    torque_coeff=1e-7, rotor_speed_min_rads=100.0, rotor_speed_max_rads=1000.0,
    motor_tau_s=0.02, drag_coeff_xy=0.1, drag_coeff_z=0.1, rotor_drag_coeff=0.0,
    max_tilt_deg=30.0, attitude_gain=6.0, rate_gain=20.0, max_body_rate_rads=3.0,
    velocity_integral_gain=0.0,
)  # fmt: skip


class SoloFlight:
    """One vehicle alone in still or moving air, flown one physics step of ``dt`` at a time
    from ``altitude_m`` up, level at ``yaw``: step responses and checks of the vehicle models."""

    def __init__(self, vehicle: VehicleSpec, dt: float, altitude_m: float = 10.0,
                 yaw: float = 0.0) -> None:  # fmt: skip
        airframe, quadrotor = airframe_arrays([(vehicle, 1)])
        self.dt = float(dt)
        self.bodies = Bodies(np.array([[0.0, 0.0, altitude_m]]), np.zeros((1, 3)),
                             np.array([float(yaw)]), np.zeros(1))  # fmt: skip
        self.attitude = resting_attitude(self.bodies.yaw, airframe, quadrotor)
        self.dynamics = Dynamics(vehicle_params(vehicle, 1), airframe, quadrotor,
                                 inner_steps(self.dt))  # fmt: skip
        self._contacts = Contacts(np.full(1, vehicle.radius_m), np.ones(1, bool),
                                  np.zeros((0, 4)), np.zeros((1, 0), bool), 1)  # fmt: skip

    def step(self, velocity=(0.0, 0.0, 0.0), yaw_rate: float = 0.0, wind=(0.0, 0.0, 0.0),
             body_frame: bool = False) -> None:  # fmt: skip
        """One physics step towards the velocity set-point (world frame, or the body frame
        with ``body_frame``: x right, y nose), the yaw-rate set-point, in ``wind`` (world)."""
        commands = Commands(np.array([[velocity]], float), np.full((1, 1), float(yaw_rate)),
                            np.full(1, body_frame), np.array([[wind]], float))  # fmt: skip
        _ADVANCE(self.bodies, self.attitude, commands, self.dynamics, self.dt, self._contacts,
                np.zeros(0, np.int64), False, np.zeros((4, 4), np.int64))  # fmt: skip

    def roll_pitch(self) -> tuple[float, float]:
        """Roll (positive right side down) and pitch (positive nose up) now, rad."""
        roll, pitch = _ROLL_PITCH_ALL(self.attitude.quaternion, np.empty((1, 2)))[0]
        return float(roll), float(pitch)
