"""The stepper is the engine loop driven from outside: same seed, same controller, same bits."""

import numpy as np
import pytest

from vgswarm.agent import VgrnController
from vgswarm.baseline import BaselineController
from vgswarm.interface import Behaviour
from vgswarm.registry import make_sensor
from vgswarm.sim.engine import run_episode
from vgswarm.sim.scenarios import apply_overrides, builtin_scenario
from vgswarm.sim.stepper import SwarmStepper

FAULTS = [
    {"captor": 0, "time_s": 1.0, "mode": "land", "visible": True},
    {"captor": 3, "time_s": 1.5, "mode": "stop", "visible": False},
]


def _through_stepper(spec, seed, controller, perception):
    stepper = SwarmStepper(spec, make_sensor(perception, spec), controller.name)
    stepper.reset(seed)
    controller.reset(stepper.n, stepper.mission, stepper.controller_rng)
    while not stepper.done:
        cmd = controller.act(stepper.perception(), stepper.active)
        stepper.annotate(cmd.state, cmd.extras)
        stepper.step(cmd.velocity, cmd.yaw_rate)
    return stepper.episode()


def _assert_same(a, b):
    for name in ("time_s", "position", "velocity", "yaw", "state", "failed", "obstacles"):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name
    assert a.collisions == b.collisions and a.collision_counts == b.collision_counts
    assert a.extras.keys() == b.extras.keys()
    for name in a.extras:
        assert np.array_equal(a.extras[name], b.extras[name], equal_nan=True), name


@pytest.mark.parametrize(
    ("name", "over", "perception", "controller"),
    [
        # faults (land + vanish), target hold; camera perception with its own noise streams
        ("faults", {"duration_s": 2.5, "faults": FAULTS}, "oracle", VgrnController),
        ("open", {"duration_s": 2.0}, "vision", VgrnController),
        # latency and a start delay; pillars; another controller
        (
            "random_obstacles",
            {"duration_s": 2.0, "latency_s": 0.25, "start_delay_s": 0.5},
            "oracle",
            BaselineController,
        ),
    ],
)
def test_stepper_reproduces_run_episode_bit_for_bit(name, over, perception, controller):
    spec = apply_overrides(builtin_scenario(name), over)
    engine = run_episode(spec, 7, controller(), make_sensor(perception, spec))
    if spec.faults:
        assert engine.failed[-1].tolist() == [True, False, False, True, False, False]
    _assert_same(engine, _through_stepper(spec, 7, controller(), perception))


def test_stepper_guards_and_default_states():
    spec = apply_overrides(builtin_scenario("open"), {"duration_s": 0.2, "start_delay_s": 0.1})
    stepper = SwarmStepper(spec, make_sensor("oracle", spec))
    with pytest.raises(RuntimeError, match="reset"):
        stepper.perception()
    stepper.reset(0)
    with pytest.raises(ValueError, match="non-finite"):
        stepper.step(np.full((4, 3), np.nan))
    while not stepper.done:
        stepper.step(np.zeros((4, 3)))
    with pytest.raises(RuntimeError, match="over"):
        stepper.step(np.zeros((4, 3)))
    ep = stepper.episode()
    assert ep.position.shape == (5, 5, 3)
    # Before the start delay INIT; then, without annotations, APPROACHING (the target is seen).
    assert (ep.state[:2] == Behaviour.INIT).all()
    assert (ep.state[2:] == Behaviour.APPROACHING).all()
