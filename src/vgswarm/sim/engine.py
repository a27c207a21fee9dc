"""The stepping loop: sensing, control, latency, faults, physics, collisions, recording.

Control runs every ``1 / control_hz`` seconds; physics runs ``substeps`` times per control tick.
A command computed at control tick ``k`` reaches the vehicles ``latency_s`` later (rounded to a
physics step). Failed captors ignore their controller: ``land`` descends at 1 m/s to the
ground, ``stop`` hovers. Every random draw comes from streams spawned from the run's seed, so a
seed fixes the episode bit for bit.
"""

from __future__ import annotations

import time
from collections import deque
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
from tqdm import tqdm

from vgswarm.config import ScenarioSpec, VehicleSpec
from vgswarm.geometry import world_to_body
from vgswarm.interface import Behaviour, Command, Controller, Mission, Perception
from vgswarm.sim.collisions import CollisionEvent, CollisionMonitor
from vgswarm.sim.scenarios import InitialLayout, build_layout
from vgswarm.sim.targets import TargetBehaviour
from vgswarm.sim.vehicles import VehicleParams, VehicleState, command_to_world, step_vehicles
from vgswarm.sim.world import BodyKind, WorldView

_LAND_SPEED_MPS = 1.0


class Sensor(Protocol):
    name: str

    def reset(self, n_captors: int, rng: np.random.Generator) -> None: ...

    def sense(
        self, world: WorldView, own_velocity_body: np.ndarray, yaw_rate: np.ndarray, dt: float
    ) -> Perception: ...


@dataclass
class Episode:
    """Everything recorded in one run, sampled at every control tick (and the final state)."""

    spec: ScenarioSpec
    seed: int
    controller: str
    sensor: str
    time_s: np.ndarray  # (T,)
    position: np.ndarray  # (T, b, 3)
    velocity: np.ndarray  # (T, b, 3)
    yaw: np.ndarray  # (T, b)
    state: np.ndarray  # (T, n) Behaviour codes of captors
    failed: np.ndarray  # (T, n) bool
    kind: np.ndarray  # (b,)
    radius: np.ndarray  # (b,)
    obstacles: np.ndarray  # (k, 4)
    collisions: list[CollisionEvent]
    collision_counts: dict[str, int]
    extras: dict[str, np.ndarray] = field(default_factory=dict)  # name -> (T, n)
    wall_s: float = 0.0

    @property
    def n_captors(self) -> int:
        return self.state.shape[1]


def mission_for(spec: ScenarioSpec) -> Mission:
    """What every captor is told before take-off."""
    return Mission(
        control_dt=spec.control_dt,
        max_speed=spec.captor.max_speed_mps,
        min_speed=spec.min_speed_mps,
        safe_distance=spec.safe_distance_m,
        altitude=spec.altitude_m,
        sensing_range=spec.sensing_range_m,
    )


def _params(vehicle: VehicleSpec, count: int) -> VehicleParams:
    full = np.full
    return VehicleParams(
        tau=full(count, vehicle.tau_s),
        max_accel=full(count, vehicle.max_accel_mps2),
        max_speed=full(count, vehicle.max_speed_mps),
        yaw_tau=full(count, vehicle.yaw_tau_s),
        max_yaw_rate=full(count, vehicle.max_yaw_rate_rps),
    )


def _check_command(cmd: Command, n: int, controller: str, time_s: float) -> None:
    if cmd.velocity.shape != (n, 3) or cmd.yaw_rate.shape != (n,) or cmd.state.shape != (n,):
        raise RuntimeError(
            f"controller {controller!r} returned commands of shapes {cmd.velocity.shape}, "
            f"{cmd.yaw_rate.shape}, {cmd.state.shape}; expected ({n}, 3), ({n},), ({n},)"
        )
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
    wall0 = time.perf_counter()
    layout_rng, sensor_rng, controller_rng, _spare = (
        np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(4)
    )
    layout: InitialLayout = build_layout(spec, layout_rng)
    n = spec.captors
    b = n + 1
    kind = np.array([BodyKind.CAPTOR] * n + [BodyKind.TARGET], dtype=np.int8)
    radius = np.array([spec.captor.radius_m] * n + [spec.target.vehicle.radius_m])
    size = np.array([spec.captor.size_m] * n + [spec.target.vehicle.size_m])
    params = VehicleParams.stack([_params(spec.captor, n), _params(spec.target.vehicle, 1)])
    state = VehicleState(
        position=np.vstack([layout.captor_position, layout.target_position]),
        velocity=np.zeros((b, 3)),
        yaw=np.concatenate([layout.captor_yaw, layout.target_yaw]),
        yaw_rate=np.zeros(b),
    )
    obstacles = layout.obstacles
    target = TargetBehaviour(spec.target)
    controller.reset(n, mission_for(spec), controller_rng)
    sensor.reset(n, sensor_rng)
    monitor = CollisionMonitor(n, b, len(obstacles))

    ticks = max(1, round(spec.duration_s * spec.control_hz))
    substeps = spec.substeps
    dt_phys = spec.physics_dt
    latency_steps = round(spec.latency_s / dt_phys)
    faults = sorted(spec.faults, key=lambda f: f.time_s)

    rec_pos = np.empty((ticks + 1, b, 3))
    rec_vel = np.empty((ticks + 1, b, 3))
    rec_yaw = np.empty((ticks + 1, b))
    rec_state = np.empty((ticks + 1, n), dtype=np.int8)
    rec_failed = np.empty((ticks + 1, n), dtype=bool)
    rec_extras: dict[str, np.ndarray] = {}

    failed = np.zeros(n, dtype=bool)
    landing = np.zeros(n, dtype=bool)
    visible = np.ones(b, dtype=bool)
    pending: deque[tuple[int, np.ndarray, np.ndarray]] = deque()
    applied_vel = np.zeros((n, 3))
    applied_yaw_rate = np.zeros(n)
    setpoint = np.zeros((b, 3))
    yaw_setpoint = np.zeros(b)
    body_frame = np.array([True] * n + [False])
    next_fault = 0
    states = np.full(n, Behaviour.INIT, dtype=np.int8)

    bar = tqdm(total=ticks, disable=not progress, unit="tick", desc=spec.name, leave=False)
    for k in range(ticks):
        t = k * spec.control_dt
        while next_fault < len(faults) and faults[next_fault].time_s <= t + 1e-9:
            fault = faults[next_fault]
            failed[fault.captor] = True
            landing[fault.captor] = fault.mode == "land"
            visible[fault.captor] = fault.visible
            next_fault += 1

        world = WorldView(
            time_s=t,
            position=state.position,
            velocity=state.velocity,
            yaw=state.yaw,
            kind=kind,
            radius=radius,
            size=size,
            visible=visible,
            obstacles=obstacles,
            n_captors=n,
        )
        own_vel = world_to_body(state.velocity[:n], state.yaw[:n])
        perception = sensor.sense(world, own_vel, state.yaw_rate[:n], spec.control_dt)
        started = t >= spec.start_delay_s - 1e-9
        active = ~failed & started
        cmd = controller.act(perception, active)
        _check_command(cmd, n, getattr(controller, "name", "?"), t)
        states = np.where(
            failed, Behaviour.FAILED, np.where(started, cmd.state, Behaviour.INIT)
        ).astype(np.int8)

        rec_pos[k], rec_vel[k], rec_yaw[k] = state.position, state.velocity, state.yaw
        rec_state[k], rec_failed[k] = states, failed
        for name, values in cmd.extras.items():
            if name not in rec_extras:
                rec_extras[name] = np.full((ticks + 1, n), np.nan)
            rec_extras[name][k] = values

        pending.append(
            (
                k * substeps + latency_steps,
                np.where(active[:, None], cmd.velocity, 0.0),
                np.where(active, cmd.yaw_rate, 0.0),
            )
        )
        captor_positions = state.position[:n][visible[:n]]
        setpoint[n] = target.setpoint(t, state.position[n], captor_positions, obstacles)

        for s in range(substeps):
            step = k * substeps + s
            while pending and pending[0][0] <= step:
                _, applied_vel, applied_yaw_rate = pending.popleft()
            setpoint[:n] = applied_vel
            yaw_setpoint[:n] = applied_yaw_rate
            # Failure overrides whatever command is still in flight.
            setpoint[:n][failed] = 0.0
            yaw_setpoint[:n][failed] = 0.0
            setpoint[:n][landing, 2] = -_LAND_SPEED_MPS
            world_sp = command_to_world(setpoint, state.yaw, body_frame)
            step_vehicles(state, world_sp, yaw_setpoint, params, dt_phys)
            monitor.update((step + 1) * dt_phys, state.position, radius, visible, obstacles)
        bar.update(1)
    bar.close()

    rec_pos[ticks], rec_vel[ticks], rec_yaw[ticks] = state.position, state.velocity, state.yaw
    rec_state[ticks], rec_failed[ticks] = states, failed
    for values in rec_extras.values():
        values[ticks] = values[ticks - 1]

    return Episode(
        spec=spec,
        seed=seed,
        controller=getattr(controller, "name", type(controller).__name__),
        sensor=sensor.name,
        time_s=np.arange(ticks + 1) * spec.control_dt,
        position=rec_pos,
        velocity=rec_vel,
        yaw=rec_yaw,
        state=rec_state,
        failed=rec_failed,
        kind=kind,
        radius=radius,
        obstacles=obstacles,
        collisions=monitor.events,
        collision_counts=monitor.counts(),
        extras=rec_extras,
        wall_s=time.perf_counter() - wall0,
    )
