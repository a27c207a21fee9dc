"""Frame conversions shared by the AirSim and PX4 adapters (no optional dependency)."""

import numpy as np

from vgswarm.adapters.common import (
    OwnMotion,
    body_to_frd,
    empty_perception,
    frd_to_body,
    frd_to_ned,
    ned_to_frd,
    with_own_motion,
    yaw_from_quaternion,
    yaw_rate_to_ned,
)


def test_body_frd_round_trip_and_axes():
    v = np.array([[1.0, 2.0, 3.0]])  # right, nose, up
    assert np.allclose(body_to_frd(v), [[2.0, 1.0, -3.0]])  # forward, right, down
    assert np.allclose(frd_to_body(body_to_frd(v)), v)


def test_ned_frd_rotation():
    east = np.array([0.0, 1.0, 0.0])
    # Facing east (yaw +90 deg, clockwise from north): east is straight ahead.
    assert np.allclose(ned_to_frd(east, np.pi / 2), [1.0, 0.0, 0.0])
    assert np.allclose(frd_to_ned(ned_to_frd(east, 0.3), 0.3), east)


def test_own_motion_in_body_frame():
    m = OwnMotion(1.0, np.array([0.0, 0.0, -5.0]), np.array([1.0, 0.0, -0.5]), np.pi / 2, 0.2)
    # Heading east, moving north: north is on the left (-x), climbing (+z).
    assert np.allclose(m.body_velocity, [-1.0, 0.0, 0.5])
    assert m.body_yaw_rate == -0.2  # clockwise in NED is clockwise: negative in vgswarm
    assert m.altitude == 5.0
    assert np.allclose(yaw_rate_to_ned(0.2), -0.2)


def test_yaw_from_quaternion():
    yaw = 0.7
    assert np.isclose(yaw_from_quaternion(np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)), yaw)


def test_empty_perception_with_motion():
    m = OwnMotion(0.0, np.zeros(3), np.array([0.0, 2.0, 0.0]), 0.0, 0.0)
    p = with_own_motion(empty_perception(1, 0.0), [m])
    assert p.n_drones == 1 and not p.target_mask.any()
    assert np.allclose(p.own_velocity, [[2.0, 0.0, 0.0]])
