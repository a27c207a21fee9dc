"""The PettingZoo environment: API and seed checkers, episode bookkeeping, reward, policies."""

import numpy as np
import pytest

pytest.importorskip("pettingzoo")
pytest.importorskip("gymnasium")

from pettingzoo.test import parallel_api_test, parallel_seed_test

from vgswarm.agent import VgrnController
from vgswarm.interface import Behaviour
from vgswarm.registry import make_sensor
from vgswarm.results import summarize
from vgswarm.rl import RandomPolicy, RewardConfig, VgrnPolicy, parallel_env, rollout
from vgswarm.rl.reward import collisions_per_captor, reward_terms, ring_status
from vgswarm.sim.collisions import CollisionEvent
from vgswarm.sim.engine import run_episode
from vgswarm.sim.scenarios import apply_overrides, builtin_scenario

FAULTS = [
    {"captor": 0, "time_s": 0.5, "mode": "land", "visible": True},
    {"captor": 3, "time_s": 1.0, "mode": "stop", "visible": False},
]


def test_parallel_api_and_seed_checkers_pass():
    parallel_api_test(parallel_env("open", overrides={"duration_s": 1.5}), num_cycles=100)
    # Agents leaving mid-episode (faults), oracle perception, pillars.
    faults = parallel_env(
        "faults", overrides={"duration_s": 1.5, "faults": FAULTS}, perception="oracle"
    )
    parallel_api_test(faults, num_cycles=100)
    parallel_seed_test(
        lambda: parallel_env("random_obstacles", overrides={"duration_s": 1.0}), num_cycles=30
    )


def test_seeded_reset_is_the_engine_episode_and_unseeded_resets_are_reproducible():
    env = parallel_env("random_obstacles", overrides={"duration_s": 1.0}, perception="oracle")
    env.reset(seed=5)
    spec = env.spec
    engine = run_episode(spec, 5, VgrnController(), make_sensor("oracle", spec))
    assert np.array_equal(env.stepper.state.position, engine.position[0])
    assert np.array_equal(env.stepper.obstacles, engine.obstacles)
    first = [env.reset()[0]["captor_0"] for _ in range(2)]
    env.reset(seed=5)
    again = [env.reset()[0]["captor_0"] for _ in range(2)]
    assert all(np.array_equal(a, b) for a, b in zip(first, again, strict=True))
    assert not np.array_equal(first[0], first[1])


def test_truncation_at_the_duration_and_termination_on_faults():
    env = parallel_env("faults", overrides={"duration_s": 1.5, "faults": FAULTS})
    obs, infos = env.reset(seed=0)
    assert set(obs) == set(env.possible_agents) and infos["captor_1"]["time_s"] == 0.0
    steps, terminated_at = 0, {}
    while env.agents:
        obs, _, terms, truncs, infos = env.step({a: np.zeros(3, np.float32) for a in env.agents})
        steps += 1
        for agent, done in terms.items():
            if done:
                terminated_at[agent] = infos[agent]["time_s"]
    assert steps == 30  # 1.5 s at 20 Hz
    assert terminated_at == {"captor_0": 0.5, "captor_3": 1.0}
    assert truncs == dict.fromkeys(["captor_1", "captor_2", "captor_4", "captor_5"], True)
    assert env.state().shape == env.state_space.shape == (6 * 7,)
    ep = env.episode()
    assert ep.position.shape[0] == 31 and (ep.state[-1, [0, 3]] == Behaviour.FAILED).all()
    with pytest.raises(RuntimeError, match="reset"):
        env.step({})


def test_actions_are_scaled_validated_and_missing_agents_hover():
    env = parallel_env("open", overrides={"duration_s": 2.0}, perception="oracle")
    env.reset(seed=0)
    with pytest.raises(ValueError, match="3 finite"):
        env.step({"captor_0": np.array([np.nan, 0, 0])})
    with pytest.raises(KeyError):
        env.step({"nobody": np.zeros(3)})
    for _ in range(30):  # 1.5 s: long enough to reach the speed limit
        env.step({"captor_0": np.array([0.0, 1.0, 0.0], np.float32)})
    speed = np.linalg.norm(env.stepper.state.velocity[:4], axis=1)
    assert speed[0] == pytest.approx(env.mission.max_speed, rel=1e-3)
    assert np.allclose(speed[1:], 0.0)


def test_flying_into_the_target_is_penalised_per_collision():
    env = parallel_env("open", overrides={"d0": 5.0, "duration_s": 2.5}, perception="oracle")
    env.reset(seed=0)
    total = dict.fromkeys(env.possible_agents, 0.0)
    hits = dict.fromkeys(env.possible_agents, 0)
    while env.agents:  # every captor starts facing the target: nose-first into it
        _, rewards, _, _, infos = env.step({a: np.array([0, 1, 0], np.float32) for a in env.agents})
        for a in rewards:
            total[a] += rewards[a]
            hits[a] += infos[a]["collisions"]
    counts = env.episode().collision_counts
    assert counts["captor-target"] >= 1 and sum(hits.values()) >= counts["captor-target"]
    hit = [a for a in hits if hits[a]]
    assert all(total[a] < -5.0 for a in hit)


def test_reward_terms():
    cfg = RewardConfig(progress=1.0, sector=1.0, success=2.0, ring=0.5, collision=10.0)
    terms = reward_terms(
        cfg, 0.05, np.array([2.0, 1.0]), np.array([1.5, 1.2]), np.array([True, False]), 3,
        np.array([0, 2]),
    )  # fmt: skip
    np.testing.assert_allclose(terms.progress, [0.5, -0.2])
    np.testing.assert_allclose(terms.sector, [0.05, 0.05])
    np.testing.assert_allclose(terms.success, [0.1, 0.1])
    np.testing.assert_allclose(terms.ring, [0.025, 0.0])
    np.testing.assert_allclose(terms.collision, [0.0, -20.0])
    events = [
        CollisionEvent(0.1, "captor-captor", 0, 1),
        CollisionEvent(0.2, "captor-target", 2, 4),
        CollisionEvent(0.3, "target-obstacle", 4, 0),
    ]
    assert collisions_per_captor(events, 4).tolist() == [1, 1, 1, 0]
    spec = builtin_scenario("open")
    # Captors east, north-west and south-west of the target, on the ring, stopped: 3 sectors.
    ang = np.deg2rad([10.0, 130.0, 250.0, 0.0])
    pos = np.zeros((5, 3))
    pos[:4, :2] = 3.0 * np.column_stack([np.cos(ang), np.sin(ang)])
    pos[3, :2] = [8.0, 0.0]
    error, on_ring, _, covered = ring_status(spec, pos, np.zeros((5, 3)), np.zeros(4, bool))
    assert covered == 3 and on_ring.tolist() == [True, True, True, False]
    np.testing.assert_allclose(error, [0, 0, 0, 5], atol=1e-12)


def test_random_and_vgrn_policies_run_and_vgrn_entraps_through_the_env():
    spec = apply_overrides(builtin_scenario("open"), {"d0": 6.0, "duration_s": 9.0})
    random = rollout(parallel_env(spec), RandomPolicy(seed=1), seed=0)
    assert random.steps == 180 and random.episode.controller == "random"
    assert summarize(random.episode)["success_time_s"] is None
    vgrn = rollout(parallel_env(spec), VgrnPolicy(), seed=0)
    summary = summarize(vgrn.episode)
    assert summary["controller"] == "vgrn" and summary["perception"] == "vision"
    assert summary["success_time_s"] is not None and summary["success_time_s"] <= 9.0
    assert summary["collisions"] == 0
    assert "c_p" in vgrn.episode.extras
    assert (vgrn.episode.state[-1] == Behaviour.KEEPING).sum() >= 3
    # Reaching the ring pays: V-GRN's returns beat random commands.
    assert min(vgrn.returns.values()) > max(random.returns.values())
    # Same harness, same numbers as the engine (float32 observations differ only slightly).
    engine = summarize(run_episode(spec, 0, VgrnController(), make_sensor("vision", spec)))
    assert abs(summary["success_time_s"] - engine["success_time_s"]) <= 0.5


def test_terminate_on_success_ends_the_episode_at_the_criterion():
    spec = apply_overrides(builtin_scenario("open"), {"d0": 6.0, "duration_s": 8.0})
    env = parallel_env(spec, perception="oracle", terminate_on_success=True)
    result = rollout(env, VgrnPolicy(), seed=0)
    # the first tick the criterion holds, not held success: the episode stops right there
    success = summarize(result.episode)["first_success_time_s"]
    assert success is not None and result.steps == round(success / spec.control_dt)
