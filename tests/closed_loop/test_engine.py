import numpy as np
import pytest

from vgswarm.baseline import BaselineController
from vgswarm.interface import Behaviour
from vgswarm.perception.oracle import OracleSensor
from vgswarm.results import summarize
from vgswarm.sim.engine import run_episode
from vgswarm.sim.scenarios import apply_overrides, builtin_scenario, scenario_names


def _run(name, seed=0, **over):
    spec = builtin_scenario(name)
    if over:
        spec = apply_overrides(spec, over)
    return run_episode(spec, seed, BaselineController(), OracleSensor(spec.sensing_range_m))


@pytest.mark.parametrize("name", scenario_names())
def test_every_scenario_builds_and_runs(name):
    ep = _run(name, duration_s=2.0)
    assert ep.position.shape == (41, ep.spec.captors + len(ep.spec.all_targets), 3)
    assert np.isfinite(ep.position).all() and np.isfinite(ep.velocity).all()
    summary = summarize(ep)
    assert summary["scenario"] == name and len(summary["final_distances_m"]) == ep.spec.captors


def test_same_seed_bit_identical_different_seed_differs():
    a, b, c = (
        _run("random_obstacles", 5, duration_s=4.0),
        _run("random_obstacles", 5, duration_s=4.0),
        _run("random_obstacles", 6, duration_s=4.0),
    )
    assert np.array_equal(a.position, b.position) and np.array_equal(a.state, b.state)
    assert not np.array_equal(a.position, c.position)


def test_baseline_surrounds_static_target_without_collisions():
    ep = _run("open", 0)
    summary = summarize(ep)
    assert summary["success_time_s"] is not None and summary["success_time_s"] < 10
    assert summary["collisions"] == 0


def test_latency_delays_the_first_motion():
    # the point vehicle: it moves as soon as a command acts
    fast = _run("open", 0, duration_s=1.0, realism="ideal")
    slow = _run("open", 0, duration_s=1.0, realism="ideal", latency_s=0.5)
    speed = lambda ep: np.linalg.norm(ep.velocity[:, 0], axis=1)  # noqa: E731
    t_fast = ep_time = fast.time_s[np.argmax(speed(fast) > 0.05)]
    t_slow = slow.time_s[np.argmax(speed(slow) > 0.05)]
    assert t_slow - ep_time == pytest.approx(0.5, abs=0.06) and t_fast < 0.1


def test_start_delay_holds_captors_in_init():
    ep = _run("open", 0, duration_s=2.0, start_delay_s=1.0)
    before = ep.time_s < 1.0
    assert np.all(ep.state[before] == Behaviour.INIT)
    # the autopilot holds position by odometry: it only corrects the odometry's noise
    assert np.abs(ep.velocity[before][:, :-1]).max() < 0.1
    assert np.abs(ep.position[before][:, :-1] - ep.position[0, :-1]).max() < 0.05
    assert np.all(ep.state[~before] != Behaviour.INIT)


def test_faults_land_or_vanish():
    ep = _run("faults", 0, duration_s=14.0)
    t = ep.time_s
    assert np.all(ep.state[t >= 6.0, 0] == Behaviour.FAILED)
    assert ep.position[-1, 0, 2] == 0.0  # landed
    assert np.all(ep.failed[t >= 10.0, 3]) and not ep.failed[t < 5.9].any()
    # the vanished captor 3 hovers: its altitude stays where it was
    assert abs(ep.position[-1, 3, 2] - ep.position[np.searchsorted(t, 10.0), 3, 2]) < 0.05


def test_collisions_are_counted():
    # Captors told to keep no distance fly into the target.
    ep = _run("open", 0, duration_s=8.0, safe_distance_m=0.1)
    assert summarize(ep)["collisions"] > 0


def test_evasive_target_flees():
    ep = _run("escape", 0, duration_s=6.0)
    assert np.linalg.norm(ep.position[-1, -1, :2] - ep.position[0, -1, :2]) > 1.0


def test_waypoint_target_follows_legs():
    spec = builtin_scenario("dynamic_target")
    ep = run_episode(
        apply_overrides(spec, {"duration_s": 40.0}), 0, BaselineController(), OracleSensor()
    )
    target = ep.position[:, -1]
    assert np.allclose(target[ep.time_s < 11.9, :2], target[0, :2])
    assert target[-1, 1] == pytest.approx(21.0, abs=0.1)


def test_controller_sees_only_its_own_row():
    spec = builtin_scenario("open")
    from vgswarm.sim.engine import mission_for

    ctrl_a, ctrl_b = BaselineController(), BaselineController()
    ep = _run("open", 0, duration_s=1.0)
    sensor = OracleSensor()
    from vgswarm.sim.world import WorldView

    world = WorldView(
        0.0,
        ep.position[5],
        ep.velocity[5],
        ep.yaw[5],
        ep.kind,
        ep.radius,
        np.ones(len(ep.kind)),
        np.ones(len(ep.kind), bool),
        ep.obstacles,
        4,
    )
    p = sensor.sense(world, np.zeros((4, 3)), np.zeros(4), 0.05)
    for c in (ctrl_a, ctrl_b):
        c.reset(4, mission_for(spec), np.random.default_rng(0))
    full = ctrl_a.act(p, np.ones(4, bool))
    alone = ctrl_b.act(p.row(2), np.ones(1, bool))
    assert np.allclose(full.velocity[2], alone.velocity[0])


@pytest.mark.parametrize("name", scenario_names())
def test_every_scenario_runs_on_vision(name):
    from vgswarm.agent import VgrnController
    from vgswarm.registry import make_sensor

    spec = apply_overrides(builtin_scenario(name), {"duration_s": 2.0})
    ep = run_episode(spec, 0, VgrnController(), make_sensor("vision", spec))
    assert np.isfinite(ep.position).all() and ep.sensor == "vision"


def test_waiting_captors_hold_height_on_the_barometer():
    """Before the start, the autopilot holds each captor's height on its barometer: its
    odometry's vertical bias would walk it metres away from its neighbours' height (and out
    of their cameras' view) in the field profile."""
    ep = _run("open", 0, realism="field", duration_s=10.0, start_delay_s=10.0)
    climb = np.abs(ep.position[-1, :-1, 2] - ep.position[0, :-1, 2])
    assert climb.max() < 0.3


def test_waiting_captors_hold_position_in_the_wind(monkeypatch):
    """Before the start, the autopilot holds each captor where its odometry says it took off:
    in a steady wind with turbulence the captors stay within the odometry's drift (0.5 m in
    8 s here) instead of being blown about (1.6 m with a velocity hold alone)."""
    import vgswarm.sim.stepper as stepper

    def drift():
        ep = _run("open", 0, realism="field", duration_s=8.0, start_delay_s=8.0)
        return np.linalg.norm(ep.position[-1, :-1, :2] - ep.position[0, :-1, :2], axis=1).max()

    assert drift() < 0.8
    monkeypatch.setattr(stepper, "HOLD_GAIN_PER_S", 0.0)
    assert drift() > 1.2
