"""The environments with the RL libraries people train with: Stable-Baselines3 (PPO, its vector
environments), TorchRL's PettingZoo wrapper, SuperSuit; and the ``rgb_array`` top view."""

import numpy as np
import pytest

gymnasium = pytest.importorskip("gymnasium")
pytest.importorskip("pettingzoo")

import vgswarm.rl  # noqa: F401, E402  (registers vgswarm/Entrap-v0)
from vgswarm.rl import EntrapEnv, parallel_env  # noqa: E402

# Short episodes on the oracle sensor: the libraries' plumbing is under test, not learning.
FAST = {"perception": "oracle", "overrides": {"duration_s": 2.0}}
TAB_RED, TAB_BLUE = np.array([214, 39, 40]), np.array([31, 119, 180])


def _pixels_near(frame: np.ndarray, rgb: np.ndarray, tol: int = 40) -> int:
    return int((np.abs(frame.astype(int) - rgb).sum(axis=-1) < tol).sum())


def test_rgb_array_top_view():
    env = gymnasium.make("vgswarm/Entrap-v0", render_mode="rgb_array", **FAST)
    assert env.metadata["render_modes"] == ["rgb_array"] and env.metadata["render_fps"] == 20
    env.reset(seed=0)
    first = env.render()
    assert first.shape == (320, 320, 3) and first.dtype == np.uint8
    # The target (red star) and the captors (blue dots) are drawn.
    assert _pixels_near(first, TAB_RED) > 10 and _pixels_near(first, TAB_BLUE) > 30
    for _ in range(20):
        env.step(np.array([0.0, 1.0, 0.0], dtype=np.float32))
    later = env.render()
    assert later.shape == first.shape and not np.array_equal(later, first)  # moved, clock on
    env.close()
    # Without a render mode nothing is drawn; unsupported modes are refused, saying why.
    assert EntrapEnv(**FAST).render() is None
    with pytest.raises(ValueError, match=r"render_mode 'human' is not supported: use 'rgb_array'"):
        parallel_env("open", render_mode="human")


def test_rgb_array_parallel_env_shows_failed_captors():
    env = parallel_env("faults", render_mode="rgb_array", perception="oracle")
    env.reset(seed=0)
    while env.agents and len(env.agents) == len(env.possible_agents):
        env.step({a: np.zeros(3, dtype=np.float32) for a in env.agents})
    assert env.agents, "a captor failed: the scenario goes on with the others"
    frame = env.render()
    grey = (np.abs(frame.astype(int) - 128).sum(axis=-1) < 20).sum()  # failed: grey cross
    assert frame.shape == (320, 320, 3) and grey > 5


def test_sb3_ppo_on_make_vec_env():
    pytest.importorskip("torch")
    sb3 = pytest.importorskip("stable_baselines3")
    from stable_baselines3.common.env_checker import check_env
    from stable_baselines3.common.env_util import make_vec_env

    check_env(EntrapEnv(**FAST), warn=True)
    # make_vec_env asks for render_mode="rgb_array" by default (it used to raise here).
    venv = make_vec_env("vgswarm/Entrap-v0", n_envs=2, seed=0, env_kwargs=FAST)
    venv.reset()
    frames = venv.get_images()
    assert len(frames) == 2 and frames[0].shape == (320, 320, 3)
    model = sb3.PPO("MlpPolicy", venv, n_steps=64, batch_size=64, n_epochs=2, seed=0, device="cpu")
    model.learn(total_timesteps=256)
    assert model.num_timesteps >= 256
    obs = venv.reset()
    action, _ = model.predict(obs, deterministic=True)
    assert action.shape == (2, 3) and np.all(np.abs(action) <= 1.0)
    venv.close()


def test_sb3_subprocess_vector_env_with_the_module_id():
    pytest.importorskip("torch")
    pytest.importorskip("stable_baselines3")
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import SubprocVecEnv

    # Spawned workers have not imported vgswarm.rl: the "module:id" form registers it there.
    venv = make_vec_env(
        "vgswarm.rl:vgswarm/Entrap-v0",
        n_envs=2,
        seed=0,
        env_kwargs=FAST,
        vec_env_cls=SubprocVecEnv,
        vec_env_kwargs={"start_method": "spawn"},
    )
    try:
        obs = venv.reset()
        for _ in range(5):
            obs, rewards, _dones, infos = venv.step(np.zeros((2, 3), dtype=np.float32))
        assert obs.shape == (2, *venv.observation_space.shape) and np.isfinite(rewards).all()
        assert {"sectors_covered", "entrapment_error_m"} <= set(infos[0])
    finally:
        venv.close()


def test_torchrl_pettingzoo_wrapper_specs():
    pytest.importorskip("torch")
    pytest.importorskip("torchrl")
    from torchrl.envs import PettingZooWrapper
    from torchrl.envs.utils import check_env_specs

    env = PettingZooWrapper(env=parallel_env("open", **FAST), use_mask=True)
    check_env_specs(env, seed=0)
    rollout = env.rollout(5)
    assert rollout.batch_size == (5,)
    env.close()


def test_supersuit_black_death_keeps_failed_captors_as_zeros():
    ss = pytest.importorskip("supersuit")

    env = ss.black_death_v3(parallel_env("faults", perception="oracle"))
    observations, _ = env.reset(seed=0)
    n = len(env.possible_agents)
    failed_at = None
    for tick in range(400):
        actions = {a: np.zeros(3, dtype=np.float32) for a in env.agents}
        observations, rewards, *_ = env.step(actions)
        if failed_at is None and any(not observations[a].any() for a in observations):
            failed_at = tick
        if failed_at is not None and tick > failed_at + 2:
            break
    assert failed_at is not None, "the faults scenario has a captor fail"
    # Every agent is still there; the dead ones observe zeros and get 0 reward.
    assert len(observations) == n and len(env.agents) == n
    dead = [a for a in observations if not observations[a].any()]
    assert dead and all(rewards[a] == 0.0 for a in dead)
