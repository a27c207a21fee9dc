"""Learning environments over vgswarm scenarios (the ``rl`` extra: pettingzoo, gymnasium).

* :class:`~vgswarm.rl.env.VgSwarmParallelEnv` (``parallel_env``): PettingZoo ``ParallelEnv``,
  one agent per captor;
* :class:`~vgswarm.rl.single.EntrapEnv`, registered with Gymnasium as ``vgswarm/Entrap-v0``
  when this package is imported: one learner captor, the others driven by the V-GRN;
* :class:`~vgswarm.rl.policies.VgrnPolicy`, :class:`~vgswarm.rl.policies.RandomPolicy` and
  :func:`~vgswarm.rl.policies.rollout`: hand-designed and learned controllers in one harness;
* :class:`~vgswarm.rl.observation.ObservationLayout`, :class:`~vgswarm.rl.reward.RewardConfig`
  and :class:`~vgswarm.sim.stepper.SwarmStepper` (these three need no extra).

See docs/rl.md.
"""

from __future__ import annotations

import importlib
from typing import Any

from vgswarm.rl.observation import ObservationLayout
from vgswarm.rl.reward import RewardConfig
from vgswarm.sim.stepper import SwarmStepper

_LAZY = {
    "VgSwarmParallelEnv": "vgswarm.rl.env",
    "parallel_env": "vgswarm.rl.env",
    "EntrapEnv": "vgswarm.rl.single",
    "ENV_ID": "vgswarm.rl.single",
    "register_envs": "vgswarm.rl.single",
    "Policy": "vgswarm.rl.policies",
    "RandomPolicy": "vgswarm.rl.policies",
    "VgrnPolicy": "vgswarm.rl.policies",
    "Rollout": "vgswarm.rl.policies",
    "rollout": "vgswarm.rl.policies",
}

__all__ = ["ObservationLayout", "RewardConfig", "SwarmStepper", *_LAZY]


def __getattr__(name: str) -> Any:
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module 'vgswarm.rl' has no attribute {name!r}")
    try:
        return getattr(importlib.import_module(module), name)
    except ImportError as err:
        raise ImportError(
            f"vgswarm.rl.{name} needs the rl extra: pip install 'vgswarm[rl]' ({err})"
        ) from err


try:  # registering needs only gymnasium; without the extra the package still imports
    from vgswarm.rl.single import register_envs as _register
except ImportError:  # pragma: no cover - depends on the installed extras
    pass
else:
    _register()
