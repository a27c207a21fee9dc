"""A single-captor Gymnasium environment: one learner captor among V-GRN-driven teammates.

``gymnasium.make("vgswarm/Entrap-v0")`` (after ``import vgswarm.rl``, or with the id
``"vgswarm.rl:vgswarm/Entrap-v0"``, which imports it) builds :class:`EntrapEnv`: the captor
``captor`` (default 0) of ``scenario`` takes the agent's actions; every other captor is driven
by ``others`` (default :class:`~vgswarm.rl.policies.VgrnPolicy`) on its own observation.
Observation, action and reward of the learner are those of
:class:`~vgswarm.rl.env.VgSwarmParallelEnv`. The episode terminates when the learner's captor
fails (or, with ``terminate_on_success``, on success) and truncates at the scenario duration.
``render_mode="rgb_array"`` (Stable-Baselines3's ``make_vec_env`` default) renders a top view.

Subprocess vector environments (``SubprocVecEnv``, ``gymnasium.vector.AsyncVectorEnv``) build
the environment in fresh processes that have not imported :mod:`vgswarm.rl`: pass the id as
``"vgswarm.rl:vgswarm/Entrap-v0"`` so that Gymnasium imports the module (and registers the id)
there first.
"""

from __future__ import annotations

from typing import Any, ClassVar

import gymnasium as gym
import numpy as np

from vgswarm.config import ScenarioSpec
from vgswarm.rl.env import VgSwarmParallelEnv
from vgswarm.rl.observation import ObservationLayout
from vgswarm.rl.policies import Policy, VgrnPolicy
from vgswarm.rl.render import RENDER_MODES
from vgswarm.rl.reward import RewardConfig
from vgswarm.sim.engine import Episode

__all__ = ["ENV_ID", "EntrapEnv", "register_envs"]

ENV_ID = "vgswarm/Entrap-v0"
_SEED_RANGE = 2**31 - 1


class EntrapEnv(gym.Env):
    """One captor of ``scenario`` as a Gymnasium agent (module docstring)."""

    metadata: ClassVar[dict[str, Any]] = {"render_modes": list(RENDER_MODES)}

    def __init__(
        self,
        scenario: str | ScenarioSpec = "open",
        *,
        captor: int = 0,
        overrides: dict[str, Any] | list[str] | None = None,
        perception: str = "vision",
        layout: ObservationLayout | None = None,
        reward: RewardConfig | None = None,
        others: Policy | None = None,
        terminate_on_success: bool = False,
        render_mode: str | None = None,
    ) -> None:
        self.parallel = VgSwarmParallelEnv(
            scenario,
            overrides=overrides,
            perception=perception,
            layout=layout,
            reward=reward,
            terminate_on_success=terminate_on_success,
            render_mode=render_mode,
        )
        if not 0 <= captor < len(self.parallel.possible_agents):
            raise ValueError(
                f"captor {captor} out of range: the scenario has "
                f"{len(self.parallel.possible_agents)} captors"
            )
        self.render_mode = self.parallel.render_mode
        self.metadata = self.parallel.metadata
        self.agent = self.parallel.possible_agents[captor]
        self.others = others or VgrnPolicy()
        self.observation_space = self.parallel.observation_space(self.agent)
        self.action_space = self.parallel.action_space(self.agent)
        self._observations: dict[str, np.ndarray] = {}

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        episode_seed = seed if seed is not None else int(self.np_random.integers(0, _SEED_RANGE))
        env = self.parallel
        observations, infos = env.reset(seed=episode_seed)
        self.others.reset(env.possible_agents, env.mission, env.layout, env.policy_rng)
        self._observations = observations
        if self.agent not in observations:  # failed at t = 0: nothing to control
            raise RuntimeError(f"{self.agent} fails at t = 0 in this scenario; pick another")
        return observations[self.agent], infos[self.agent]

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        env = self.parallel
        if self.agent not in env.agents:
            raise RuntimeError("the episode is over: call reset()")
        teammates = {a: o for a, o in self._observations.items() if a != self.agent}
        actions = self.others.act(teammates) if teammates else {}
        annotations = getattr(self.others, "annotations", None)
        if annotations is not None and teammates:
            env.annotate(*annotations())
        actions[self.agent] = action
        observations, rewards, terminations, truncations, infos = env.step(actions)
        self._observations = {a: o for a, o in observations.items() if a in env.agents}
        return (
            observations[self.agent],
            rewards[self.agent],
            terminations[self.agent],
            truncations[self.agent],
            infos[self.agent],
        )

    def render(self) -> np.ndarray | None:
        """With ``render_mode="rgb_array"``: the top view (every captor, the target, the ring)
        as ``(H, W, 3)`` uint8; else None."""
        return self.parallel.render()

    def close(self) -> None:
        self.parallel.close()

    def episode(self) -> Episode:
        """The episode so far, in the engine's record format."""
        return self.parallel.episode()


def register_envs() -> None:
    """Register ``vgswarm/Entrap-v0`` with Gymnasium (idempotent)."""
    if ENV_ID not in gym.registry:
        gym.register(id=ENV_ID, entry_point="vgswarm.rl.single:EntrapEnv")
