"""The V-GRN controller: hand-made motion cases, memory, and closed-loop behaviour."""

import dataclasses

import numpy as np
import pytest

from reference.controller import best_direction, eq10_velocity
from vgswarm.agent import VgrnController, override_params
from vgswarm.errors import ConfigError
from vgswarm.grn.motion import SamplingParams, sample_points
from vgswarm.interface import Behaviour, Mission, Perception
from vgswarm.perception.oracle import OracleSensor
from vgswarm.registry import make_controller, make_sensor
from vgswarm.results import success_series, summarize
from vgswarm.sim.engine import run_episode
from vgswarm.sim.scenarios import apply_overrides, builtin_scenario

MISSION = Mission(
    control_dt=0.05,
    max_speed=5.0,
    min_speed=0.0,
    safe_distance=3.0,
    altitude=2.0,
    sensing_range=20.0,
)


def perception(target=None, neighbours=(), obstacles=(), n=1, velocity=(0.0, 0.0, 0.0)):
    t = np.zeros((n, 1, 3))
    tmask = np.zeros((n, 1), bool)
    if target is not None:
        t[:, 0] = target
        tmask[:] = True
    nb = np.array(neighbours, float).reshape(1, -1, 3).repeat(n, 0)
    ob = np.array([o[:3] for o in obstacles], float).reshape(1, -1, 3).repeat(n, 0)
    orad = np.array([o[3] for o in obstacles], float).reshape(1, -1).repeat(n, 0)
    return Perception(
        0.0,
        t,
        tmask,
        nb,
        np.ones(nb.shape[:2], bool),
        ob,
        orad,
        np.ones(ob.shape[:2], bool),
        np.tile(velocity, (n, 1)),
        np.zeros(n),
    )


def controller(n=1):
    c = VgrnController()
    c.reset(n, MISSION, np.random.default_rng(0))
    c.act(perception(n=n), np.ones(n, bool))  # leave INIT
    return c


def heading_deg(cmd):
    v = cmd.velocity[0]
    return np.degrees(np.arctan2(v[0], v[1])) % 360  # from the nose, towards the right


def test_sampling_geometry_follows_the_paper():
    sp = SamplingParams()
    pts = sample_points(sp).reshape(180, 5, 2)
    assert np.allclose(np.linalg.norm(pts, axis=-1)[0], [0.5, 1.1, 1.7, 2.3, 2.9])
    assert np.allclose(pts[0, 0], [0.0, 0.5]) and np.allclose(pts[45, 0], [0.5, 0.0])
    cost = np.ones((1, 900))
    cost[0, 10 * 5 : (10 + 1) * 5] = 0.0
    assert best_direction(cost, sp)[0] == 10
    v = eq10_velocity(np.array([np.pi / 2]), np.array([2.0]), np.array([0.5]), 1.0)
    assert np.allclose(v, [[2.0, 0.0, 0.5]])


def test_approach_heads_for_a_target_ahead():
    c = controller()
    cmd = c.act(perception(target=(0.0, 12.0, 0.0)), np.ones(1, bool))
    assert cmd.state[0] == Behaviour.APPROACHING
    assert heading_deg(cmd) == pytest.approx(0.0, abs=2.1)
    assert np.linalg.norm(cmd.velocity[0]) > 2.0


def test_approach_turns_towards_a_target_on_the_right():
    c = controller()
    cmd = c.act(perception(target=(10.0, 0.0, 0.0)), np.ones(1, bool))
    assert heading_deg(cmd) == pytest.approx(90.0, abs=2.1)


def test_depart_moves_away_from_a_close_target():
    c = controller()
    cmd = c.act(perception(target=(0.0, 1.2, 0.0)), np.ones(1, bool))
    assert cmd.state[0] == Behaviour.DEPARTING
    assert heading_deg(cmd) == pytest.approx(180.0, abs=2.1)


def test_pillar_in_the_way_deflects_the_approach():
    c = controller()
    cmd = c.act(
        perception(target=(0.0, 12.0, 0.0), obstacles=[(0.0, 1.2, 0.0, 0.4)]), np.ones(1, bool)
    )
    assert abs(((heading_deg(cmd) + 180) % 360) - 180) > 15.0


def test_keeping_drone_on_the_ring_moves_away_from_a_close_neighbour():
    c = controller()
    # On the ring (3 m south of the target), a neighbour 1.5 m to the left along the ring.
    p = perception(target=(0.0, 3.05, 0.0), neighbours=[(-1.5, 0.4, 0.0)])
    for _ in range(3):
        cmd = c.act(p, np.ones(1, bool))
    assert cmd.state[0] == Behaviour.KEEPING
    assert cmd.velocity[0, 0] > 0.2  # to the right, away from the neighbour


def test_no_faster_towards_a_neighbour_than_still_stops():
    """A sluggish, delayed drone (0.8 s response, 2 m/s^2) flying at 3 m/s at a neighbour
    2.5 m ahead is told to head no further towards it: it could not stop short. Without a
    response time it is told to go on (the target lies beyond)."""
    sluggish = dataclasses.replace(MISSION, response_s=0.8, max_accel=2.0)
    p = perception(target=(4.0, 12.0, 0.0), neighbours=[(0.0, 2.5, 0.0)],
                   velocity=(0.0, 3.0, 0.0))  # fmt: skip
    towards = {}
    for name, mission in (("sluggish", sluggish), ("instant", MISSION)):
        c = VgrnController()
        c.reset(1, mission, np.random.default_rng(0))
        c.act(perception(n=1), np.ones(1, bool))  # leave INIT
        towards[name] = c.act(p, np.ones(1, bool)).velocity[0, 1]  # the nose points at it
    assert towards["sluggish"] <= 1e-9 < 0.5 < towards["instant"]


@pytest.mark.parametrize("seed", [0, 3, 4])
def test_a_sluggish_delayed_quadrotor_touches_nothing(seed):
    """2 m/s^2, a 0.5 s velocity response and 0.3 s latency on AirSim's quadrotor, cameras
    and all: these seeds touched the target before the safety filter braked for the room."""
    spec = apply_overrides(builtin_scenario("open"), {
        "realism": "airsim", "d0": 10.0, "duration_s": 20.0, "captor.max_accel_mps2": 2.0,
        "captor.tau_s": 0.5, "latency_s": 0.3,
    })  # fmt: skip
    summary = summarize(run_episode(spec, seed, make_controller("vgrn"),
                                    make_sensor("vision", spec)))  # fmt: skip
    assert sum(summary["collisions_by_kind"].values()) == 0
    assert summary["success_time_s"] is not None


@pytest.mark.parametrize("seed", [2078861726, 3860999861])
def test_captors_chasing_a_fast_evader_side_by_side_do_not_touch(seed):
    """fast_escape: in these seeds two captors chasing the target at speed, each with other
    neighbours and the target bounding it, touched at 3.7 s when the bounds were met one
    after another (a later cut gave back speed towards an earlier intruder)."""
    spec = apply_overrides(builtin_scenario("fast_escape"), {"duration_s": 4.5})
    summary = summarize(run_episode(spec, seed, make_controller("vgrn"),
                                    make_sensor("vision", spec)))  # fmt: skip
    assert sum(summary["collisions_by_kind"].values()) == 0
    assert summary["min_captor_separation_m"] > 0.7


def test_memory_keeps_tracking_then_searches_where_it_was_seen():
    c = controller()
    seen = perception(target=(0.0, 8.0, 0.0))
    c.act(seen, np.ones(1, bool))
    gone = perception(target=None)
    states = [Behaviour(int(c.act(gone, np.ones(1, bool)).state[0])) for _ in range(10)]
    assert states[0] == Behaviour.APPROACHING  # still tracked from memory
    for _ in range(20):
        cmd = c.act(gone, np.ones(1, bool))
    assert cmd.state[0] == Behaviour.SEARCHING
    assert heading_deg(cmd) == pytest.approx(0.0, abs=3.0)  # towards where it was last seen
    assert c.goto_memory[0]


def test_rows_are_independent():
    p = perception(target=(2.0, 9.0, 0.0), neighbours=[(1.0, 1.0, 0.0)], n=3)
    a, b = controller(3), controller(1)
    full = a.act(p, np.ones(3, bool))
    alone = b.act(p.row(1), np.ones(1, bool))
    assert np.allclose(full.velocity[1], alone.velocity[0])


def test_parameter_overrides():
    params = override_params(VgrnController().params, {"field.theta": 0.4, "motion.w_spread": 2})
    assert params.field.theta == 0.4 and params.motion.w_spread == 2.0
    with pytest.raises(ConfigError, match=r"unknown V-GRN parameter 'field\.nope'"):
        override_params(params, {"field.nope": 1})
    with pytest.raises(ConfigError, match="must be a finite number"):
        override_params(params, {"field.k": -1})


def _episode(name, seed=0, **over):
    spec = apply_overrides(builtin_scenario(name), over) if over else builtin_scenario(name)
    return run_episode(spec, seed, VgrnController(), OracleSensor(spec.sensing_range_m))


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_open_d0_10_succeeds_within_10_s_without_collisions(seed):
    summary = summarize(_episode("open", seed, d0=10.0, duration_s=12.0))
    assert summary["success_time_s"] is not None and summary["success_time_s"] <= 10.0
    assert summary["collisions"] == 0
    assert min(summary["final_distances_m"]) >= 3.0 * 0.97


def test_dynamic_target_re_encircles_after_the_escape():
    ep = _episode("dynamic_target", 0)
    series = success_series(ep)
    speed = np.linalg.norm(ep.velocity[:, -1], axis=1)
    escape_end = ep.time_s[np.flatnonzero(speed > 1.5)[-1]]
    assert series["sector"][ep.time_s < 12.0].any()  # entrapped before the target moves
    assert not series["sector"][np.searchsorted(ep.time_s, escape_end)]  # broken by the escape
    assert series["sector"][ep.time_s > escape_end + 1.0].any()  # and formed again
    assert summarize(ep)["collisions"] == 0


@pytest.mark.parametrize("name", ["parallel_lanes", "conical_lanes"])
def test_lanes_encircle_on_the_pattern_without_collisions(name):
    summary = summarize(_episode(name, 0, duration_s=25.0))
    assert summary["collisions"] == 0
    assert summary["pattern_success_time_s"] is not None


def test_evasive_target_is_surrounded_and_held():
    summary = summarize(_episode("escape", 0, duration_s=15.0))
    assert summary["success_time_s"] is not None and summary["success_at_end"]
    assert summary["collisions"] == 0


def test_landed_captors_do_not_block_the_ring():
    faults = [{"captor": i, "time_s": 3.0, "mode": "land", "visible": True} for i in range(3)]
    ep = _episode("open", 1, captors=6, start_spread_deg=90.0, duration_s=12.0, faults=faults)
    summary = summarize(ep)
    assert summary["success_time_s"] is not None and summary["collisions"] == 0
