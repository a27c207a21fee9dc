"""Run one episode: a controller drives every captor of a scenario through its own sensors.

The world itself (sensing, latency, faults, physics, collisions, recording) is
:class:`~vgswarm.sim.stepper.SwarmStepper`; this module closes the loop with a
:class:`~vgswarm.interface.Controller`. Every random draw comes from streams spawned from the
run's seed, so a seed fixes the episode bit for bit.
"""

from __future__ import annotations

import math
import time

import numpy as np
from tqdm import tqdm

from vgswarm.config import ScenarioSpec
from vgswarm.interface import Command, Controller
from vgswarm.sim.episode import Episode, Sensor, mission_for
from vgswarm.sim.stepper import SwarmStepper

__all__ = ["Episode", "Sensor", "mission_for", "run_episode"]


def _check_command(cmd: Command, n: int, controller: str, time_s: float) -> None:
    if cmd.velocity.shape != (n, 3) or cmd.yaw_rate.shape != (n,) or cmd.state.shape != (n,):
        raise RuntimeError(
            f"controller {controller!r} returned commands of shapes {cmd.velocity.shape}, "
            f"{cmd.yaw_rate.shape}, {cmd.state.shape}; expected ({n}, 3), ({n},), ({n},)"
        )
    if math.isfinite(cmd.velocity.sum() + cmd.yaw_rate.sum()):
        return  # one sum is finite when every term is: the common case in one pass
    bad = ~(np.isfinite(cmd.velocity).all(axis=1) & np.isfinite(cmd.yaw_rate))
    if bad.any():
        raise RuntimeError(
            f"controller {controller!r} returned a non-finite command at t={time_s:.2f} s for "
            f"captors {np.nonzero(bad)[0].tolist()}"
        )


def run_episode(
    spec: ScenarioSpec,
    seed: int,
    controller: Controller,
    sensor: Sensor,
    *,
    progress: bool = False,
) -> Episode:
    """Simulate ``spec`` with ``seed``; ``controller`` drives every captor."""
    name = getattr(controller, "name", type(controller).__name__)
    t0 = time.perf_counter()
    startup_s = None
    world = SwarmStepper(spec, sensor, name)
    world.reset(seed)
    controller.reset(spec.captors, world.mission, world.controller_rng)
    with tqdm(
        total=world.ticks, disable=not progress, unit="tick", desc=spec.name, leave=False
    ) as bar:
        while not world.done:
            cmd = controller.act(world.perception(), world.active)
            _check_command(cmd, spec.captors, name, world.time_s)
            world.annotate(cmd.state, cmd.extras)
            world.step(cmd.velocity, cmd.yaw_rate)
            if startup_s is None:
                startup_s = time.perf_counter() - t0
            bar.update(1)
    episode = world.episode()
    episode.startup_s = min(startup_s or 0.0, episode.wall_s)
    return episode
