"""The compiled physics sub-steps give the NumPy simulator's numbers bit for bit."""

import numpy as np
import pytest

pytest.importorskip("numba")

from vgswarm.errors import ConfigError
from vgswarm.geometry import world_to_body
from vgswarm.registry import make_controller, make_sensor
from vgswarm.sim.engine import run_episode
from vgswarm.sim.scenarios import apply_overrides, builtin_scenario
from vgswarm.sim.stepper import SwarmStepper

FAULTS = [
    {"captor": 0, "time_s": 1.0, "mode": "land", "visible": True},
    {"captor": 3, "time_s": 1.5, "mode": "stop", "visible": False},
]


def _assert_same(a, b):
    for name in ("position", "velocity", "yaw", "state", "failed"):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name
    assert a.collisions == b.collisions and a.collision_counts == b.collision_counts


@pytest.mark.parametrize(
    ("scenario", "overrides"),
    [
        ("open", {}),
        ("parallel_lanes", {}),
        ("escape", {}),
        ("open", {"faults": FAULTS, "latency_s": 0.03}),
    ],
)
def test_episodes_are_bit_identical(scenario, overrides):
    spec = apply_overrides(builtin_scenario(scenario), {"duration_s": 4.0, **overrides})
    a, b = (
        run_episode(spec, 2, make_controller("vgrn"), make_sensor("oracle", spec), kernels=k)
        for k in ("numpy", "compiled")
    )
    _assert_same(a, b)


def _random_flight(spec, kernels, seed=0, ticks=300):
    """Captors rushing at the target or at a pillar, jostled at random: many contacts."""
    stepper = SwarmStepper(spec, make_sensor("oracle", spec), "rush", kernels)
    stepper.reset(seed)
    rng = np.random.default_rng(seed)
    n = stepper.n
    for _ in range(ticks):
        if stepper.done:
            break
        s = stepper.state
        goal = np.repeat(s.position[n : n + 1], n, axis=0)
        goal[::2, :2] = stepper.obstacles[: len(goal[::2]), :2]
        to_target = goal - s.position[:n]
        world = 3.0 * to_target / np.linalg.norm(to_target, axis=1, keepdims=True)
        world += rng.normal(0.0, 1.5, (n, 3))
        stepper.step(world_to_body(world, s.yaw[:n]), rng.normal(0.0, 1.0, n))
    return stepper.episode()


def test_contact_onsets_match_in_a_crowd_of_pillars():
    spec = apply_overrides(
        builtin_scenario("random_obstacles"),
        {"duration_s": 15.0, "faults": FAULTS, "d0": 3.0, "safe_distance_m": 1.0},
    )
    a, b = _random_flight(spec, "numpy"), _random_flight(spec, "compiled")
    kinds = {e.kind for e in a.collisions}
    assert len(a.collisions) >= 5 and {"captor-captor", "captor-obstacle"} <= kinds
    _assert_same(a, b)


def test_unknown_kernels_are_refused():
    spec = builtin_scenario("open")
    with pytest.raises(ConfigError, match="unknown kernels"):
        SwarmStepper(spec, make_sensor("oracle", spec), "x", "fortran")
