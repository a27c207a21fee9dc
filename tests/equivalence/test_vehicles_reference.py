"""The compiled physics sub-steps against the NumPy reference (tests/reference/vehicles.py):
whole episodes stepped by both with the same set-points, states and contact onsets compared
bit for bit."""

import numpy as np
import pytest

from reference import vehicles as reference
from vgswarm.geometry import world_to_body
from vgswarm.registry import make_controller, make_sensor
from vgswarm.sim.collisions import CollisionEvent
from vgswarm.sim.engine import run_episode
from vgswarm.sim.scenarios import apply_overrides, builtin_scenario
from vgswarm.sim.stepper import SwarmStepper

FAULTS = [
    {"captor": 0, "time_s": 1.0, "mode": "land", "visible": True},
    {"captor": 3, "time_s": 1.5, "mode": "stop", "visible": False},
]


class ReferenceStepper(SwarmStepper):
    """The stepper with the reference physics and a dense contact monitor."""

    def reset(self, seed: int) -> None:
        super().reset(seed)
        b = self.n + 1
        self.reference_monitor = reference.ContactMonitor(self.n, b, len(self.obstacles))
        self.monitor.events = self.reference_monitor.events

    def _advance(self, k: int, reach: np.ndarray) -> None:
        s, m = self.state, self.reference_monitor
        check = not m.apart_for(s.position, self.radius, self.visible, self.obstacles, reach)
        setpoints, yaw_setpoints = self._setpoints_of_tick(k)
        watch = (m, self.radius, self.visible, self.obstacles, k * self.spec.substeps)
        reference.advance(s, setpoints, yaw_setpoints, self._body_frame, self.params,
                          self.spec.physics_dt, watch if check else None)  # fmt: skip


def _run(stepper_cls, spec, seed=2):
    controller, sensor = make_controller("vgrn"), make_sensor("oracle", spec)
    world = stepper_cls(spec, sensor, "vgrn")
    world.reset(seed)
    controller.reset(spec.captors, world.mission, world.controller_rng)
    while not world.done:
        cmd = controller.act(world.perception(), world.active)
        world.annotate(cmd.state, cmd.extras)
        world.step(cmd.velocity, cmd.yaw_rate)
    return world.episode()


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
    # the point vehicles of the ideal world (the quadrotor has its own reference test)
    spec = apply_overrides(builtin_scenario(scenario),
                           {"realism": "ideal", "duration_s": 4.0, **overrides})  # fmt: skip
    a, b = _run(ReferenceStepper, spec), _run(SwarmStepper, spec)
    _assert_same(a, b)
    engine = run_episode(spec, 2, make_controller("vgrn"), make_sensor("oracle", spec))
    _assert_same(a, engine)


def _random_flight(stepper_cls, spec, seed=0, ticks=300):
    """Captors rushing at the target or at a pillar, jostled at random: many contacts."""
    stepper = stepper_cls(spec, make_sensor("oracle", spec), "rush")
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
        {
            "realism": "ideal",
            "duration_s": 15.0,
            "faults": FAULTS,
            "d0": 3.0,
            "safe_distance_m": 1.0,
        },
    )
    a, b = _random_flight(ReferenceStepper, spec), _random_flight(SwarmStepper, spec)
    kinds = {e.kind for e in a.collisions}
    assert len(a.collisions) >= 5 and {"captor-captor", "captor-obstacle"} <= kinds
    _assert_same(a, b)


def test_event_table_grows_when_a_tick_holds_many_onsets():
    """Captors packed on one spot: every pair touches at once, more onsets than the first
    table's rows."""
    spec = apply_overrides(
        builtin_scenario("open"),
        {"realism": "ideal", "duration_s": 0.2, "captors": 16, "start_spread_deg": 360.0},
    )
    runs = []
    for cls in (ReferenceStepper, SwarmStepper):
        stepper = cls(spec, make_sensor("oracle", spec), "pack")
        stepper.reset(0)
        stepper.state.position[:-1] = stepper.state.position[0] + np.random.default_rng(0).normal(
            0.0, 0.05, (spec.captors, 3))  # fmt: skip
        events = stepper.step(np.zeros((spec.captors, 3)))
        assert len(events) == spec.captors * (spec.captors - 1) // 2 > 64
        assert all(isinstance(e, CollisionEvent) for e in events)
        runs.append(stepper.episode())
    _assert_same(*runs)
