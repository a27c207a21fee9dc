"""The quadrotor and its autopilot, one body flown through ``advance``: hover, velocity steps
(response, overshoot, tilt), the tilt limit, yaw rate, wind rejection, and every preset."""

import numpy as np
import pytest

from vgswarm.config import VehicleSpec
from vgswarm.sim.airframes import PRESETS
from vgswarm.sim.vehicles import SoloFlight

DT = 0.01


class Flight(SoloFlight):
    """One quadrotor at 10 m, level, heading east."""

    def __init__(self, vehicle: VehicleSpec, yaw: float = 0.0):
        super().__init__(vehicle, DT, altitude_m=10.0, yaw=yaw)

    def fly(self, seconds, velocity=(0.0, 0.0, 0.0), yaw_rate=0.0, wind=(0.0, 0.0, 0.0)):
        """Fly ``seconds`` with a world-frame set-point; the speed, tilt (deg) and yaw rate
        after each physics step."""
        steps = round(seconds / DT)
        speed, tilt, turn = np.empty(steps), np.empty(steps), np.empty(steps)
        for k in range(steps):
            self.step(velocity, yaw_rate, wind)
            speed[k] = self.bodies.velocity[0, 0]
            tilt[k] = np.degrees(np.hypot(*self.roll_pitch()))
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
    assert np.degrees(flight.roll_pitch()[1]) > 0.5


def test_a_body_frame_command_turns_with_the_heading():
    flight = Flight(VehicleSpec(airframe="airsim_quad"), yaw=np.pi / 2)  # nose north
    for _ in range(300):
        flight.step((0.0, 1.0, 0.0), body_frame=True)  # body y is the nose
    assert flight.bodies.velocity[0, 1] > 0.9 and abs(flight.bodies.velocity[0, 0]) < 0.05
