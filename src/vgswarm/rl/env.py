"""A PettingZoo ``ParallelEnv`` over any vgswarm scenario: one agent per captor.

* **Agents** ``captor_0 .. captor_{n-1}``. A captor that fails (scenario ``faults``) is
  *terminated* at the tick its fault takes effect and leaves ``agents``; everyone is *truncated*
  when the scenario's duration has elapsed (``duration_s * control_hz`` steps, to the nearest
  whole).
  With ``terminate_on_success`` every agent terminates as soon as the paper criterion holds.
* **Observations** (:mod:`vgswarm.rl.observation`): a ``Box`` float32 vector per captor built
  only from that captor's own perception, own odometry and the mission clock.
* **Actions**: ``Box(-1, 1, (3,), float32)`` per captor, a body-frame velocity command
  (x right, y nose, z up) in units of the scenario's captor speed limit; the vehicle clips the
  commanded speed to that limit, as it does for any controller. Yaw rate is commanded 0 (no
  vgswarm controller turns). A live agent missing from the action dict hovers (zero velocity).
  Commands reach the vehicle after the scenario's latency; before ``start_delay_s`` and after
  a fault they are ignored, exactly as in :func:`vgswarm.sim.engine.run_episode`.
* **Reward** (:mod:`vgswarm.rl.reward`): progress towards the ring, sector coverage, success,
  minus collisions.
* **Rendering**: ``render_mode="rgb_array"`` (what Stable-Baselines3's ``make_vec_env`` asks
  for) makes :meth:`VgSwarmParallelEnv.render` return a top view (:mod:`vgswarm.rl.render`) as
  an ``(H, W, 3)`` uint8 array; ``None`` (default) renders nothing; other modes are refused.
* **Seeding**: ``reset(seed=s)`` gives the episode ``vgswarm run --seed s`` gives (same layout,
  sensor noise and, for :class:`~vgswarm.rl.policies.VgrnPolicy`, controller stream).
  ``reset()`` without a seed draws the next episode's seed from the generator of the last
  seeded reset, so a sequence of resets is reproducible.

:meth:`VgSwarmParallelEnv.episode` returns the episode so far as a
:class:`~vgswarm.sim.engine.Episode`, which :func:`vgswarm.results.summarize` and
:func:`vgswarm.viz.rerun_replay.write_rerun` take, so learned and hand-designed controllers are
measured by the same metrics.
"""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np
from gymnasium import spaces
from gymnasium.utils import seeding
from pettingzoo import ParallelEnv

from vgswarm.config import ScenarioSpec
from vgswarm.errors import ScenarioError
from vgswarm.interface import Behaviour, Mission
from vgswarm.registry import make_sensor
from vgswarm.rl.observation import ObservationLayout
from vgswarm.rl.render import RENDER_MODES, TopView, check_render_mode
from vgswarm.rl.reward import RewardConfig, collisions_per_captor, reward_terms, ring_status
from vgswarm.sim.engine import Episode, Sensor
from vgswarm.sim.scenarios import apply_overrides, builtin_scenario
from vgswarm.sim.stepper import SwarmStepper

__all__ = ["VgSwarmParallelEnv", "parallel_env", "resolve_spec"]

_SEED_RANGE = 2**31 - 1


def resolve_spec(
    scenario: str | ScenarioSpec, overrides: dict[str, Any] | list[str] | None = None
) -> ScenarioSpec:
    """A built-in scenario by name (or a spec), with ``--set``-style overrides applied."""
    spec = builtin_scenario(scenario) if isinstance(scenario, str) else scenario
    return apply_overrides(spec, overrides) if overrides else spec


class VgSwarmParallelEnv(ParallelEnv):
    """Every captor of ``scenario`` as a PettingZoo agent (module docstring for the API)."""

    metadata: ClassVar[dict[str, Any]] = {
        "name": "vgswarm_entrap_v0",
        "render_modes": list(RENDER_MODES),
        "is_parallelizable": True,
    }

    def __init__(
        self,
        scenario: str | ScenarioSpec = "open",
        *,
        overrides: dict[str, Any] | list[str] | None = None,
        perception: str | Sensor = "vision",
        layout: ObservationLayout | None = None,
        reward: RewardConfig | None = None,
        terminate_on_success: bool = False,
        render_mode: str | None = None,
    ) -> None:
        self.render_mode = check_render_mode(render_mode)
        self.spec: ScenarioSpec = resolve_spec(scenario, overrides)
        if len(self.spec.all_targets) > 1:
            raise ScenarioError(
                f"scenario {self.spec.name!r} has {len(self.spec.all_targets)} targets; the "
                "learning environment (its reward and state) handles one target"
            )
        self.metadata = {**self.metadata, "render_fps": round(1.0 / self.spec.control_dt)}
        self._view = TopView(self.spec) if self.render_mode == "rgb_array" else None
        if isinstance(perception, str):
            sensor = make_sensor(perception, self.spec)
        else:
            sensor = perception
        self.layout = layout or ObservationLayout.for_scenario(self.spec)
        self.reward_config = reward or RewardConfig()
        self.terminate_on_success = terminate_on_success
        self.stepper = SwarmStepper(self.spec, sensor)
        n = self.spec.captors
        self.possible_agents = [f"captor_{i}" for i in range(n)]
        self.agents: list[str] = []
        self._index = {a: i for i, a in enumerate(self.possible_agents)}
        low, high = self.layout.bounds()
        self.observation_spaces = {
            a: spaces.Box(low, high, dtype=np.float32) for a in self.possible_agents
        }
        self.action_spaces = {
            a: spaces.Box(-1.0, 1.0, shape=(3,), dtype=np.float32) for a in self.possible_agents
        }
        b = n + 1
        self.state_space = spaces.Box(-np.inf, np.inf, shape=(6 * b,), dtype=np.float32)
        self._covered = 0
        self._np_random: np.random.Generator | None = None
        self._np_random_seed: int | None = None

    # ------------------------------------------------------------------ spaces
    def observation_space(self, agent: str) -> spaces.Box:
        return self.observation_spaces[agent]

    def action_space(self, agent: str) -> spaces.Box:
        return self.action_spaces[agent]

    @property
    def mission(self) -> Mission:
        """What every captor is told before take-off (rates, speed limit, safe distance)."""
        return self.stepper.mission

    @property
    def policy_rng(self) -> np.random.Generator:
        """The run's controller stream (the one ``run_episode`` gives its controller)."""
        return self.stepper.controller_rng

    @property
    def np_random(self) -> np.random.Generator:
        if self._np_random is None:
            self._np_random, self._np_random_seed = seeding.np_random()
        return self._np_random

    # ------------------------------------------------------------------ API
    def reset(
        self, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, dict[str, Any]]]:
        if seed is not None:
            self._np_random, self._np_random_seed = seeding.np_random(seed)
            episode_seed = int(seed)
        else:
            episode_seed = int(self.np_random.integers(0, _SEED_RANGE))
        self.stepper.reset(episode_seed)
        self.agents = [a for a in self.possible_agents if not self.stepper.failed[self._index[a]]]
        st = self.stepper
        self._error, on_ring, _, covered = ring_status(
            self.spec, st.state.position, st.state.velocity, st.failed
        )
        zero = np.zeros(st.n, dtype=int)
        self._covered = covered
        if self._view is not None:
            self._view.reset()
            self._view.record(st.state.position)
        return self._observations(self.agents), self._infos(self.agents, on_ring, covered, zero)

    def step(self, actions: dict[str, Any]) -> tuple[dict, dict, dict, dict, dict]:
        if not self.agents:
            raise RuntimeError("every agent is done: call reset()")
        st = self.stepper
        velocity = np.zeros((st.n, 3))
        for agent, action in actions.items():
            if agent not in self._index:
                raise KeyError(f"unknown agent {agent!r}; agents: {self.possible_agents}")
            if agent not in self.agents:
                continue  # done agents' actions are ignored, as PettingZoo allows
            a = np.asarray(action, dtype=float)
            if a.shape != (3,) or not np.isfinite(a).all():
                raise ValueError(f"action of {agent} must be 3 finite numbers, got {action!r}")
            velocity[self._index[agent]] = np.clip(a, -1.0, 1.0) * self.mission.max_speed
        events = st.step(velocity)
        collisions = collisions_per_captor(events, st.n)
        error, on_ring, _, covered = ring_status(
            self.spec, st.state.position, st.state.velocity, st.failed
        )
        terms = reward_terms(
            self.reward_config,
            self.spec.control_dt,
            self._error,
            error,
            on_ring,
            covered,
            collisions,
        )
        self._error, self._covered = error, covered
        if self._view is not None:
            self._view.record(st.state.position)
        live = list(self.agents)
        success = covered == 3
        rewards = {a: float(terms.total[self._index[a]]) for a in live}
        terminations = {
            a: bool(st.failed[self._index[a]] or (self.terminate_on_success and success))
            for a in live
        }
        truncations = {a: bool(st.done and not terminations[a]) for a in live}
        observations = self._observations(live)
        infos = self._infos(live, on_ring, covered, collisions)
        self.agents = [a for a in live if not (terminations[a] or truncations[a])]
        return observations, rewards, terminations, truncations, infos

    def render(self) -> np.ndarray | None:
        """With ``render_mode="rgb_array"``: the top view now, ``(H, W, 3)`` uint8; else None."""
        if self._view is None:
            return None
        if not hasattr(self.stepper, "state"):
            raise RuntimeError("call reset() before render()")
        st = self.stepper
        return self._view.frame(
            st.state.position, st.failed, st.obstacles, st.time_s, self._covered
        )

    def close(self) -> None:
        """Release the renderer's figure (nothing else is held)."""
        if self._view is not None:
            self._view.close()

    def state(self) -> np.ndarray:
        """Global state for centralised training: world positions then velocities of every
        body (captors, then the target), ``(6 * (n + 1),)`` float32. Never an observation."""
        s = self.stepper.state
        return np.concatenate([s.position.ravel(), s.velocity.ravel()]).astype(np.float32)

    # ------------------------------------------------------------------ extras
    def annotate(
        self,
        states: dict[str, int] | None = None,
        extras: dict[str, dict[str, float]] | None = None,
    ) -> None:
        """Behaviour codes and diagnostics to record for this tick (before :meth:`step`).

        ``states`` maps agents to :class:`~vgswarm.interface.Behaviour` codes; ``extras`` maps
        a column name (``"c_p"``) to per-agent values. Agents left out keep the default record
        (SEARCHING / APPROACHING by whether they see a target) and NaN extras.
        """
        st = self.stepper
        code = None
        if states:
            seen = st.perception().target_mask.any(axis=1)
            code = np.where(seen, Behaviour.APPROACHING, Behaviour.SEARCHING).astype(np.int8)
            for agent, value in states.items():
                code[self._index[agent]] = int(value)
        columns = {}
        for name, values in (extras or {}).items():
            column = np.full(st.n, np.nan)
            for agent, value in values.items():
                column[self._index[agent]] = float(value)
            columns[name] = column
        st.annotate(code, columns)

    def episode(self) -> Episode:
        """The episode so far in the engine's record format (complete after truncation)."""
        return self.stepper.episode()

    # ------------------------------------------------------------------ internals
    def _observations(self, agents: list[str]) -> dict[str, np.ndarray]:
        st = self.stepper
        if not agents:
            return {}
        obs = self.layout.encode(st.perception(), st.active, st.tick / st.ticks)
        return {a: obs[self._index[a]].copy() for a in agents}

    def _infos(
        self, agents: list[str], on_ring: np.ndarray, covered: int, collisions: np.ndarray
    ) -> dict[str, dict[str, Any]]:
        st = self.stepper
        return {
            a: {
                "time_s": float(st.time_s),
                "entrapment_error_m": float(self._error[self._index[a]]),
                "on_ring": bool(on_ring[self._index[a]]),
                "sectors_covered": int(covered),
                "success": bool(covered == 3),
                "collisions": int(collisions[self._index[a]]),
            }
            for a in agents
        }


def parallel_env(scenario: str | ScenarioSpec = "open", **kwargs: Any) -> VgSwarmParallelEnv:
    """PettingZoo-style constructor: ``parallel_env("open", perception="oracle")``."""
    return VgSwarmParallelEnv(scenario, **kwargs)
