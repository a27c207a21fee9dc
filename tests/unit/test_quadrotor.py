"""The quadrotor and its autopilot, one body flown through ``advance``: hover, velocity steps
(response, overshoot, tilt), the tilt limit, yaw rate, wind rejection, and every preset."""

import numpy as np
import pytest

from vgswarm.compiled.quadrotor import roll_pitch_all
from vgswarm.compiled.vehicles import Bodies, Commands, Contacts, Dynamics, advance
from vgswarm.config import VehicleSpec
from vgswarm.sim.airframes import PRESETS
from vgswarm.sim.vehicles import VehicleParams, airframe_arrays, inner_steps, resting_attitude

DT = 0.01


class Flight:
    """One quadrotor at 10 m, level, heading east, flown step by step."""

    def __init__(self, vehicle: VehicleSpec, yaw: float = 0.0):
        self.af, self.quad = airframe_arrays([(vehicle, 1)])
        self.attitude = resting_attitude(np.array([yaw]), self.af, self.quad)
        self.bodies = Bodies(
            np.array([[0.0, 0.0, 10.0]]), np.zeros((1, 3)), np.array([yaw]), np.zeros(1)
        )
        self.limits = VehicleParams(*(np.ones(1) for _ in VehicleParams._fields))
        self.contacts = Contacts(
            np.full(1, 0.2), np.ones(1, bool), np.zeros((0, 4)), np.zeros((1, 0), bool), 1
        )

    def fly(self, seconds, velocity=(0.0, 0.0, 0.0), yaw_rate=0.0, wind=(0.0, 0.0, 0.0)):
        """Fly ``seconds`` with a world-frame set-point; the speed, tilt (deg) and yaw rate
        after each physics step."""
        steps = round(seconds / DT)
        speed, tilt, turn = np.empty(steps), np.empty(steps), np.empty(steps)
        for k in range(steps):
            commands = Commands(
                np.array([[velocity]], float),
                np.full((1, 1), yaw_rate),
                np.zeros(1, bool),
                np.array([[wind]], float),
            )
            advance(
                self.bodies,
                self.attitude,
                commands,
                Dynamics(self.limits, self.af, self.quad, inner_steps(DT)),
                DT,
                self.contacts,
                np.zeros(0, np.int64),
                False,
                np.zeros((4, 4), np.int64),
            )
            speed[k] = self.bodies.velocity[0, 0]
            angles = roll_pitch_all(self.attitude.quaternion, np.empty((1, 2)))
            tilt[k] = np.degrees(np.hypot(*angles[0]))
            turn[k] = self.bodies.yaw_rate[0]
        return speed, tilt, turn


@pytest.mark.parametrize("preset", sorted(PRESETS))
def test_every_preset_hovers_in_place(preset):
    flight = Flight(VehicleSpec(airframe=preset))
    _, tilt, _ = flight.fly(5.0)
    assert np.abs(flight.bodies.position[0] - [0, 0, 10]).max() < 1e-3
    assert tilt.max() < 0.01


@pytest.mark.parametrize("preset", sorted(PRESETS))
def test_every_preset_follows_a_velocity_step_like_its_lag(preset):
    tau = 0.4
    flight = Flight(VehicleSpec(airframe=preset, tau_s=tau, max_accel_mps2=4.0))
    speed, tilt, _ = flight.fly(15.0, velocity=(2.0, 0.0, 0.0))
    t = np.arange(1, len(speed) + 1) * DT
    rise = t[np.argmax(speed >= 0.9 * 2.0)]
    assert 1.0 * tau < rise < 6.0 * tau, rise  # the lag (and the acceleration cap) set it
    assert speed.max() < 2.0 * 1.15  # little overshoot
    p = PRESETS[preset]
    if p["velocity_integral_gain"] > 0:
        assert abs(speed[-1] - 2.0) < 0.05  # the integral cancels the drag (in seconds)
    else:  # a proportional loop leaves the error at which it balances the linear drag
        drag = p["drag_coeff_xy"] + 4 * p["rotor_drag_coeff"] * p["rotor_speed_max_rads"]
        assert abs(speed[-1] - 2.0) < 1.1 * drag * 2.0 * tau / p["mass_kg"] + 0.01
    # accelerating at up to 4 m/s^2 tilts the body by about atan(4 / g) = 22 degrees
    assert 8.0 < tilt.max() <= PRESETS[preset]["max_tilt_deg"] + 1.0


def test_the_tilt_limit_holds_when_the_acceleration_limit_is_high():
    vehicle = VehicleSpec(
        airframe="airsim_quad", tau_s=0.1, max_accel_mps2=30.0, max_speed_mps=15.0
    )
    _, tilt, _ = Flight(vehicle).fly(2.0, velocity=(15.0, 0.0, 0.0))
    limit = PRESETS["airsim_quad"]["max_tilt_deg"]
    assert limit - 3.0 < tilt.max() < limit + 1.5


def test_yaw_rate_follows_its_command():
    _, _, turn = Flight(VehicleSpec(airframe="h350")).fly(2.0, yaw_rate=0.8)
    assert abs(turn[-1] - 0.8) < 0.02


def test_the_integral_holds_station_against_steady_wind():
    flight = Flight(VehicleSpec(airframe="h350"))
    flight.fly(40.0, wind=(4.0, 0.0, 0.0))
    assert np.linalg.norm(flight.bodies.velocity[0]) < 0.05
    # air moving east, nose east: it leans back, thrust against the air, to hold still
    angles = roll_pitch_all(flight.attitude.quaternion, np.empty((1, 2)))
    assert np.degrees(angles[0, 1]) > 0.5


def test_a_body_frame_command_turns_with_the_heading():
    flight = Flight(VehicleSpec(airframe="airsim_quad"), yaw=np.pi / 2)  # nose north
    commands = Commands(
        np.array([[[0.0, 1.0, 0.0]]]), np.zeros((1, 1)), np.ones(1, bool), np.zeros((1, 1, 3))
    )  # body y is the nose
    for _ in range(300):
        advance(
            flight.bodies,
            flight.attitude,
            commands,
            Dynamics(flight.limits, flight.af, flight.quad, inner_steps(DT)),
            DT,
            flight.contacts,
            np.zeros(0, np.int64),
            False,
            np.zeros((4, 4), np.int64),
        )
    assert flight.bodies.velocity[0, 1] > 0.9 and abs(flight.bodies.velocity[0, 0]) < 0.05
