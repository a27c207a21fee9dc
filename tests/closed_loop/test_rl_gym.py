"""The single-captor Gymnasium environment: registration, the API checker, teammates on V-GRN."""

import warnings

import numpy as np
import pytest

pytest.importorskip("gymnasium")
pytest.importorskip("pettingzoo")

import gymnasium
from gymnasium.utils.env_checker import check_env

import vgswarm.rl as rl
from vgswarm.results import summarize
from vgswarm.rl import EntrapEnv, VgrnPolicy


def test_registered_env_passes_check_env_without_warnings():
    env = gymnasium.make(rl.ENV_ID, overrides={"duration_s": 1.0})
    assert isinstance(env.unwrapped, EntrapEnv)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env.unwrapped)
    assert not [str(w.message) for w in caught]
    env.close()


def test_module_prefixed_id_and_options():
    env = gymnasium.make(
        f"vgswarm.rl:{rl.ENV_ID}", scenario="swarm10", captor=9, perception="oracle",
        overrides={"duration_s": 0.5},
    )  # fmt: skip
    obs, info = env.reset(seed=3)
    assert env.observation_space.contains(obs) and info["time_s"] == 0.0
    assert env.unwrapped.agent == "captor_9"
    with pytest.raises(ValueError, match="out of range"):
        EntrapEnv("open", captor=4)


def test_learner_driven_by_vgrn_entraps_with_its_vgrn_teammates():
    env = EntrapEnv("open", overrides={"d0": 6.0, "duration_s": 6.0}, perception="oracle")
    obs, _ = env.reset(seed=0)
    learner = VgrnPolicy()
    parallel = env.parallel
    learner.reset(parallel.possible_agents, parallel.mission, parallel.layout, parallel.policy_rng)
    done, total, steps = False, 0.0, 0
    while not done:
        action = learner.act({env.agent: obs})[env.agent]
        obs, reward, terminated, truncated, info = env.step(action)
        total += reward
        done = terminated or truncated
        steps += 1
    assert truncated and not terminated and steps == 120
    summary = summarize(env.episode())
    assert summary["first_success_time_s"] is not None and summary["collisions"] == 0
    assert info["success"] and total > 0
    # Teammates' behaviour states were recorded from their V-GRN.
    assert np.isfinite(env.episode().extras["c_p"][-1, 1:]).all()
