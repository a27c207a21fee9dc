"""Policies on the environment API, and the harness that runs one through an episode.

A policy maps the live agents' observations to their actions. Learned policies and the
hand-designed V-GRN controller run through the same :func:`rollout`, so they are measured with
the same episode record and metrics (:func:`vgswarm.results.summarize`).

``Policy`` protocol:

* ``reset(agents, mission, layout, rng)``: before an episode: every possible agent in order,
  what the captors are told before take-off, the observation layout, and a random stream;
* ``act(observations) -> actions``: one tick, ``{agent: obs}`` of the live agents to
  ``{agent: action}``;
* optional ``annotations() -> (states, extras)``: what the policy wants recorded for the tick it
  just acted on (behaviour codes, diagnostics such as ``c_p``); :func:`rollout` passes it to
  :meth:`~vgswarm.rl.env.VgSwarmParallelEnv.annotate`.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from vgswarm.agent import VgrnController, VgrnParams
from vgswarm.interface import Mission
from vgswarm.rl.observation import ObservationLayout
from vgswarm.sim.engine import Episode

__all__ = ["Policy", "RandomPolicy", "Rollout", "VgrnPolicy", "rollout"]


class Policy(Protocol):
    name: str

    def reset(
        self,
        agents: Sequence[str],
        mission: Mission,
        layout: ObservationLayout,
        rng: np.random.Generator,
    ) -> None: ...

    def act(self, observations: dict[str, np.ndarray]) -> dict[str, np.ndarray]: ...


class RandomPolicy:
    """Uniform random body-frame velocity commands in [-1, 1]^3 (units of the speed limit)."""

    name = "random"

    def __init__(self, seed: int | None = None) -> None:
        self.seed = seed

    def reset(self, agents, mission, layout, rng) -> None:
        self.rng = rng if self.seed is None else np.random.default_rng(self.seed)

    def act(self, observations: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        return {a: self.rng.uniform(-1.0, 1.0, 3).astype(np.float32) for a in sorted(observations)}


class VgrnPolicy:
    """The V-GRN controller (:class:`vgswarm.agent.VgrnController`) as a policy.

    Each tick it decodes the observations back into a body-frame
    :class:`~vgswarm.interface.Perception` (one row per possible agent; agents without an
    observation are inactive rows), runs the controller, and returns its velocity command
    divided by the speed limit. Row ``i`` of the controller uses only agent ``i``'s
    observation, so the policy is decentralised like the controller. It differs from the
    controller in the engine only by what the observation keeps: ``float32`` precision and at
    most the layout's number of objects per class.
    """

    name = "vgrn"

    def __init__(self, params: VgrnParams | None = None) -> None:
        self.params = params

    def reset(
        self,
        agents: Sequence[str],
        mission: Mission,
        layout: ObservationLayout,
        rng: np.random.Generator,
    ) -> None:
        self.agents = list(agents)
        self._index = {a: i for i, a in enumerate(self.agents)}
        self.mission = mission
        self.layout = layout
        self.controller = VgrnController(self.params)
        self.controller.reset(len(self.agents), mission, rng)
        self._tick = 0
        self._last: tuple[dict[str, int], dict[str, dict[str, float]]] = ({}, {})

    def act(self, observations: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        n = len(self.agents)
        batch = np.zeros((n, self.layout.size), dtype=np.float32)
        present = np.zeros(n, dtype=bool)
        for agent, obs in observations.items():
            i = self._index[agent]
            batch[i], present[i] = obs, True
        perception = self.layout.decode(batch, self._tick * self.mission.control_dt)
        active = present & self.layout.active(batch)
        cmd = self.controller.act(perception, active)
        self._tick += 1
        scale = 1.0 / self.mission.max_speed
        actions = {
            a: np.clip(cmd.velocity[self._index[a]] * scale, -1.0, 1.0).astype(np.float32)
            for a in observations
        }
        states = {a: int(cmd.state[self._index[a]]) for a in observations}
        extras = {
            name: {a: float(values[self._index[a]]) for a in observations}
            for name, values in cmd.extras.items()
        }
        self._last = (states, extras)
        return actions

    def annotations(self) -> tuple[dict[str, int], dict[str, dict[str, float]]]:
        """Behaviour codes and V-GRN levels (``c_c``, ``c_p``, ``pattern_offset_m``) of the
        last :meth:`act`."""
        return self._last


@dataclass
class Rollout:
    """One episode through the environment: the record, each agent's return, the steps run."""

    episode: Episode
    returns: dict[str, float]
    steps: int


def rollout(env: Any, policy: Policy, seed: int | None = None) -> Rollout:
    """Run ``policy`` on ``env`` (a :class:`~vgswarm.rl.env.VgSwarmParallelEnv`) for one
    episode from ``reset(seed=seed)`` until no agent is left."""
    observations, _ = env.reset(seed=seed)
    policy.reset(env.possible_agents, env.mission, env.layout, env.policy_rng)
    returns = dict.fromkeys(env.possible_agents, 0.0)
    annotations = getattr(policy, "annotations", None)
    steps = 0
    while env.agents:
        actions = policy.act(observations)
        if annotations is not None:
            states, extras = annotations()
            env.annotate(states, extras)
        observations, rewards, _, _, _ = env.step(actions)
        for agent, r in rewards.items():
            returns[agent] += r
        steps += 1
    episode = env.episode()
    episode.controller = getattr(policy, "name", type(policy).__name__)
    return Rollout(episode, returns, steps)
