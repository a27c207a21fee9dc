import numpy as np
import pytest

from vgswarm.compiled.vehicles import Bodies, Commands, Contacts, Dynamics, advance
from vgswarm.config import VehicleSpec
from vgswarm.geometry import body_to_world, world_to_body
from vgswarm.sim.vehicles import VehicleParams, VehicleState, airframe_arrays, resting_attitude


def step_vehicles(state, setpoint, yaw_setpoint, params, dt, body_frame=None):
    """One physics step of the compiled sub-steps, set-points in the world frame unless
    ``body_frame``."""
    b = state.position.shape[0]
    frame = np.zeros(b, dtype=bool) if body_frame is None else np.asarray(body_frame, bool)
    no_contacts = Contacts(
        np.zeros(b), np.zeros(b, bool), np.zeros((0, 4)), np.zeros((b, 0), bool), b
    )
    commands = Commands(
        np.asarray(setpoint, float).reshape(1, b, 3),
        np.asarray(yaw_setpoint, float)[None],
        frame,
        np.zeros((1, b, 3)),
    )
    airframe, _ = airframe_arrays([(VehicleSpec(), b)])
    attitude = resting_attitude(state.yaw, airframe, np.zeros(b, bool))
    advance(
        Bodies(state.position, state.velocity, state.yaw, state.yaw_rate),
        attitude,
        commands,
        Dynamics(params, airframe, np.zeros(b, bool), 1),
        dt,
        no_contacts,
        np.zeros(0, np.int64),
        False,
        np.zeros((1, 4), np.int64),
    )


def _params(n=1, tau=0.2, accel=100.0, speed=10.0):
    return VehicleParams(
        tau=np.full(n, tau),
        max_accel=np.full(n, accel),
        max_speed=np.full(n, speed),
        yaw_tau=np.full(n, 0.2),
        max_yaw_rate=np.full(n, 1.0),
    )


def _state(n=1):
    return VehicleState(np.zeros((n, 3)), np.zeros((n, 3)), np.zeros(n), np.zeros(n))


def test_first_order_lag_reaches_63_percent_after_tau():
    state, params, dt = _state(), _params(tau=0.2), 0.001
    for _ in range(200):  # 0.2 s = one time constant
        step_vehicles(state, np.array([[1.0, 0, 0]]), np.zeros(1), params, dt)
    assert state.velocity[0, 0] == pytest.approx(1 - np.exp(-1), abs=5e-3)


def test_acceleration_limit_caps_velocity_change():
    state, params, dt = _state(), _params(tau=0.01, accel=2.0), 0.01
    for _ in range(50):  # 0.5 s at 2 m/s^2 -> at most 1 m/s
        step_vehicles(state, np.array([[5.0, 0, 0]]), np.zeros(1), params, dt)
    assert state.velocity[0, 0] == pytest.approx(1.0, abs=1e-9)


def test_speed_limit_never_exceeded():
    state, params = _state(3), _params(3, tau=0.05, accel=50.0, speed=2.0)
    for _ in range(300):
        step_vehicles(state, np.array([[9.0, 9.0, 9.0]] * 3), np.zeros(3), params, 0.01)
        assert np.all(np.linalg.norm(state.velocity, axis=1) <= 2.0 + 1e-12)
    assert np.linalg.norm(state.velocity, axis=1) == pytest.approx([2.0] * 3)


def test_yaw_rate_tracked_and_limited():
    state, params = _state(), _params()
    for _ in range(300):
        step_vehicles(state, np.zeros((1, 3)), np.array([5.0]), params, 0.01)
    assert state.yaw_rate[0] == pytest.approx(1.0, abs=1e-6)  # limited to max_yaw_rate


def test_ground_stops_descent():
    state, params = _state(), _params()
    state.position[0, 2] = 0.05
    for _ in range(100):
        step_vehicles(state, np.array([[0, 0, -1.0]]), np.zeros(1), params, 0.01)
    assert state.position[0, 2] == 0.0


def test_body_frame_convention():
    # Nose along world +x (yaw 0): body +y (forward) is world +x, body +x (right) is world -y.
    assert np.allclose(body_to_world(np.array([0.0, 1.0, 0.0]), 0.0), [1, 0, 0])
    assert np.allclose(body_to_world(np.array([1.0, 0.0, 0.0]), 0.0), [0, -1, 0])
    rng = np.random.default_rng(1)
    v, yaw = rng.normal(size=(20, 3)), rng.uniform(-np.pi, np.pi, 20)
    assert np.allclose(world_to_body(body_to_world(v, yaw), yaw), v)
    # A body-frame command is rotated by the yaw; a world-frame one is not.
    state, params = _state(2), _params(2, tau=1e-3, accel=1e6)
    step_vehicles(state, [[0.0, 1, 0], [0.0, 1, 0]], np.zeros(2), params, 0.01, [True, False])
    assert np.allclose(state.velocity, [[1, 0, 0], [0, 1, 0]])
