"""One scenario stepped one control tick at a time from outside: the engine loop inside out.

A world that waits for commands: :func:`vgswarm.sim.engine.run_episode` drives it with a
controller, the learning environments (:mod:`vgswarm.rl`) with a policy. Order of events
within a tick:

1. faults due at ``t`` take effect (failed captors ignore commands; ``land`` descends at 1 m/s);
2. every captor senses (:meth:`perception`; once per tick, the sensor is stateful);
3. the caller's body-frame commands are queued ``latency_s`` ahead (rows of inactive captors are
   zeroed, as the engine does);
4. each target picks its set-point, then ``substeps`` physics steps run, the collision monitor
   watching each of them.

Its streams are spawned from the seed (layout, sensor, controller, spare), so a seed fixes the
episode bit for bit, and :meth:`episode` returns the :class:`~vgswarm.sim.episode.Episode`
record the metrics and replay tools read.
"""

from __future__ import annotations

import math
import time
from collections import deque

import numpy as np

from vgswarm.compiled.calls import KernelCall
from vgswarm.compiled.quadrotor import roll_pitch_all
from vgswarm.compiled.vehicles import (
    EVENT_KINDS,
    Bodies,
    Commands,
    Contacts,
    Dynamics,
    tick,
)
from vgswarm.config import ScenarioSpec
from vgswarm.geometry import body_to_world, clip_norm, world_to_body, wrap_angle
from vgswarm.interface import Behaviour, Mission, Perception
from vgswarm.sim.collisions import CollisionEvent, CollisionMonitor
from vgswarm.sim.episode import (
    LAND_SPEED_MPS,
    OWN_STATE_COLUMNS,
    Episode,
    Sensor,
    mission_for,
)
from vgswarm.sim.own_state import OwnStateSensors
from vgswarm.sim.scenarios import build_layout
from vgswarm.sim.targets import TargetBehaviour
from vgswarm.sim.vehicles import (
    VehicleParams,
    VehicleState,
    airframe_arrays,
    inner_steps,
    resting_attitude,
    vehicle_params,
)
from vgswarm.sim.wind import WindField
from vgswarm.sim.world import BodyKind, WorldView

# Python's calls into the tick's kernels (see KernelCall)
_PHYSICS_TICK, _ROLL_PITCH_ALL = KernelCall(tick), KernelCall(roll_pitch_all)

__all__ = ["SwarmStepper"]

# The autopilot's position hold while captors wait for the start (state INIT).
HOLD_GAIN_PER_S = 1.0
HOLD_MAX_SPEED_MPS = 1.0


class SwarmStepper:
    """The world of ``spec`` seen by ``sensor``, advanced by :meth:`step`, one control tick a call.

    Bodies are the ``n`` captors, then the ``m`` targets (indices ``n`` to ``n + m - 1``, in
    the scenario's order). Call :meth:`reset` first.
    """

    def __init__(
        self,
        spec: ScenarioSpec,
        sensor: Sensor,
        controller_name: str = "external",
    ):
        self.spec = spec
        self.sensor = sensor
        self.controller_name = controller_name
        self.n = spec.captors
        self.n_targets = len(spec.all_targets)
        self.ticks = spec.ticks
        self.mission: Mission = mission_for(spec)
        # the spec's derived rates, read several times a tick
        self._control_dt, self._physics_dt = spec.control_dt, spec.physics_dt
        self._substeps, self._detection_hz = spec.substeps, spec.detection_hz
        self._ready = False

    # ------------------------------------------------------------------ set-up
    def reset(self, seed: int) -> None:
        """Start the episode of ``seed``: the layout and streams ``run_episode(spec, seed)`` uses.

        ``controller_rng`` is the stream the engine hands its controller; give it to a
        stateful policy to reproduce an engine run exactly.
        """
        spec, n, m = self.spec, self.n, self.n_targets
        targets = spec.all_targets
        self._wall0 = time.perf_counter()
        self.seed = int(seed)
        layout_rng, sensor_rng, controller_rng, world_rng = (
            np.random.default_rng(s) for s in np.random.SeedSequence(self.seed).spawn(4)
        )
        wind_rng, own_state_rng = world_rng.spawn(2)
        self.controller_rng = controller_rng
        layout = build_layout(spec, layout_rng)
        b = n + m
        self.kind = np.array([BodyKind.CAPTOR] * n + [BodyKind.TARGET] * m, dtype=np.int8)
        self.radius = np.array([spec.captor.radius_m] * n + [t.vehicle.radius_m for t in targets])
        self.size = np.array([spec.captor.size_m] * n + [t.vehicle.size_m for t in targets])
        self.params = VehicleParams.stack(
            [vehicle_params(spec.captor, n), *(vehicle_params(t.vehicle, 1) for t in targets)]
        )
        self.state = VehicleState(
            position=np.vstack([layout.captor_position, layout.target_position]),
            velocity=np.zeros((b, 3)),
            yaw=np.concatenate([layout.captor_yaw, layout.target_yaw]),
            yaw_rate=np.zeros(b),
        )
        airframe, quadrotor = airframe_arrays(
            [(spec.captor, n), *((t.vehicle, 1) for t in targets)]
        )
        self.attitude = resting_attitude(self.state.yaw, airframe, quadrotor)
        # Bodies with an attitude tilt their cameras; point bodies fly level.
        self._tilted = bool(quadrotor.any())
        self._tilted_captors = bool(quadrotor[:n].any())
        self.dynamics = Dynamics(self.params, airframe, quadrotor, inner_steps(spec.physics_dt))
        self.wind = WindField(spec.wind, b, spec.physics_dt, spec.altitude_m, wind_rng)
        self.obstacles = np.ascontiguousarray(layout.obstacles, dtype=float)
        self.targets = [TargetBehaviour(t) for t in targets]
        self.sensor.reset(n, sensor_rng)
        self.own_state = OwnStateSensors(spec.own_state, n, own_state_rng)
        self.monitor = CollisionMonitor(n, b, len(self.obstacles))
        # Speeds never exceed their limits, so far-apart bodies cannot touch within a tick.
        self._reach = self.params.max_speed * (spec.substeps * spec.physics_dt)
        # The set-points of a tick's physics steps, refilled every tick (nothing keeps them).
        self._setpoints = np.empty((spec.substeps, b, 3))
        self._yaw_setpoints = np.empty((spec.substeps, b))
        # Onsets of a tick; the sub-steps hand back a larger table when it fills.
        self._event_rows = np.zeros((64, 4), dtype=np.int64)
        self._latency_steps = round(spec.latency_s / spec.physics_dt)
        self._faults = sorted(spec.faults, key=lambda f: f.time_s)
        self._next_fault = 0
        self.failed = np.zeros(n, dtype=bool)
        self.landing = np.zeros(n, dtype=bool)
        self.visible = np.ones(b, dtype=bool)
        # The contact checks' view of the bodies: arrays that faults and the checks update in
        # place, so one table serves the whole episode.
        self._contacts = Contacts(self.radius, self.visible, self.obstacles, self.monitor.obst, n)
        self._pending: deque[tuple[int, np.ndarray, np.ndarray]] = deque()
        self._applied_vel = np.zeros((n, 3))
        self._applied_yaw_rate = np.zeros(n)
        self._setpoint = np.zeros((b, 3))
        self._yaw_setpoint = np.zeros(b)
        self._body_frame = np.array([True] * n + [False] * m)
        self._level = np.zeros((n, 2))  # the roll and pitch of bodies that fly level
        self._tilt_now: np.ndarray | None = None  # _roll_pitch() of this tick, once computed
        self._states = np.full(n, Behaviour.INIT, dtype=np.int8)
        T = self.ticks + 1
        self._rec_pos = np.empty((T, b, 3))
        self._rec_vel = np.empty((T, b, 3))
        self._rec_yaw = np.empty((T, b))
        self._rec_tilt = np.empty((T, b, 2))
        self._rec_own = np.full((T, n, len(OWN_STATE_COLUMNS)), np.nan)
        self._rec_state = np.empty((T, n), dtype=np.int8)
        self._rec_failed = np.empty((T, n), dtype=bool)
        self._rec_extras: dict[str, np.ndarray] = {}
        self._note_state: np.ndarray | None = None
        self._note_extras: dict[str, np.ndarray] = {}
        self.tick = 0
        self._perception: Perception | None = None
        self._held: Perception | None = None
        # own displacement while holding: horizontally by odometry, vertically by the
        # barometer against its reading at take-off (an autopilot holds height on it)
        self._drift = np.zeros((n, 3))
        self._takeoff_altitude: np.ndarray | None = None
        self._last_frame = -1
        self._ready = True
        self._apply_faults()

    # ------------------------------------------------------------------ queries
    @property
    def time_s(self) -> float:
        return self.tick * self._control_dt

    @property
    def done(self) -> bool:
        """The scenario's duration has elapsed."""
        return self.tick >= self.ticks

    @property
    def started(self) -> bool:
        return self.time_s >= self.spec.start_delay_s - 1e-9

    @property
    def active(self) -> np.ndarray:
        """(n,) captors whose commands are applied at this tick (started and not failed)."""
        return ~self.failed & self.started

    def world(self) -> WorldView:
        s = self.state
        return WorldView(
            time_s=self.time_s,
            position=s.position,
            velocity=s.velocity,
            yaw=s.yaw,
            kind=self.kind,
            radius=self.radius,
            size=self.size,
            visible=self.visible,
            obstacles=self.obstacles,
            n_captors=self.n,
            tilt=self._roll_pitch() if self._tilted else None,
        )

    def perception(self) -> Perception:
        """What every captor's own sensors report at this tick (sensed once, then cached)."""
        self._check_ready()
        if self._perception is None:
            s, n = self.state, self.n
            dt = self._control_dt
            world = self.world()
            true_tilt = world.tilt[:n] if world.tilt is not None else self._level
            velocity, yaw_rate, altitude, attitude = self.own_state.read(
                world_to_body(s.velocity[:n], s.yaw[:n]), s.yaw_rate[:n], s.position[:n, 2],
                true_tilt, dt,
            )  # fmt: skip
            frame = math.floor(self.time_s * self._detection_hz + 1e-9)
            coast = getattr(self.sensor, "coast", None)
            held = None
            if frame <= self._last_frame and self._held is not None:
                # No new detector output: the maps coast on odometry (a sensor that cannot
                # coast holds what it last reported).
                held = None if coast is None else coast(self.time_s, velocity, yaw_rate, dt)
                held = self._held if held is None else held
            else:
                self._last_frame = frame
                held = self.sensor.sense(
                    self._frame_world(world), velocity, yaw_rate, dt, altitude,
                    attitude if self._tilted_captors else None,
                )  # fmt: skip
            self._perception = self._held = held
            if not self.started:
                # the autopilot's position hold before the mission: where its odometry says
                # it has drifted since take-off, and its barometer how far it climbed
                self._drift[:, :2] += body_to_world(velocity, s.yaw[:n])[:, :2] * dt
                if self._takeoff_altitude is None:
                    self._takeoff_altitude = altitude.copy()
                self._drift[:, 2] = altitude - self._takeoff_altitude
            own = self._rec_own[self.tick]  # the columns of OWN_STATE_COLUMNS
            own[:, :3], own[:, 3], own[:, 4], own[:, 5:] = velocity, yaw_rate, altitude, attitude
        return self._perception

    # ------------------------------------------------------------------ stepping
    def annotate(
        self, state: np.ndarray | None = None, extras: dict[str, np.ndarray] | None = None
    ) -> None:
        """What to record for this tick besides the physics: behaviour codes (n,) and extras.

        Without a call, a captor's recorded state is SEARCHING while it sees no target and
        APPROACHING while it does (INIT before the start, FAILED after a fault, as always).
        """
        if state is not None:
            self._note_state = np.asarray(state, dtype=np.int8).reshape(self.n)
        for name, values in (extras or {}).items():
            self._note_extras[name] = np.asarray(values, dtype=float).reshape(self.n)

    def step(
        self, velocity_body: np.ndarray, yaw_rate: np.ndarray | None = None
    ) -> list[CollisionEvent]:
        """Apply body-frame velocity commands ``(n, 3)`` (and yaw rates ``(n,)``) for one tick.

        Returns the collision events (onsets) of this tick.
        """
        self._check_ready()
        if self.done:
            raise RuntimeError("the episode is over: call reset()")
        n, k = self.n, self.tick
        velocity = np.asarray(velocity_body, dtype=float).reshape(n, 3)
        yaw_rate = np.zeros(n) if yaw_rate is None else np.asarray(yaw_rate, float).reshape(n)
        # one sum is finite when every term is (the full test only when it is not)
        if not math.isfinite(velocity.sum() + yaw_rate.sum()) and not (
            np.isfinite(velocity).all() and np.isfinite(yaw_rate).all()
        ):
            raise ValueError(f"non-finite command at t={self.time_s:.2f} s")
        perception = self.perception()  # the sensor must advance every tick
        started = self.started
        active = self.active
        if self._note_state is None:
            code = np.where(
                perception.target_mask.any(axis=1), Behaviour.APPROACHING, Behaviour.SEARCHING
            )
        else:
            code = self._note_state
        states = np.array(code, dtype=np.int8)
        if not started:
            states[:] = Behaviour.INIT
        states[self.failed] = Behaviour.FAILED
        self._states = states

        s = self.state
        self._rec_pos[k], self._rec_vel[k], self._rec_yaw[k] = s.position, s.velocity, s.yaw
        self._rec_tilt[k] = self._roll_pitch()
        self._rec_state[k], self._rec_failed[k] = self._states, self.failed
        for name, values in self._note_extras.items():
            if name not in self._rec_extras:
                self._rec_extras[name] = np.full((self.ticks + 1, n), np.nan)
            self._rec_extras[name][k] = values
        self._note_state, self._note_extras = None, {}

        applied = np.where(active[:, None], velocity, 0.0)
        if not started:
            applied = np.where(self.failed[:, None], 0.0, self._hold_command())
        self._pending.append(
            (
                k * self._substeps + self._latency_steps,
                applied,
                np.where(active, yaw_rate, 0.0),
            )
        )
        captor_positions = s.position[:n][self.visible[:n]]
        for j, target in enumerate(self.targets):
            self._setpoint[n + j] = target.setpoint(
                self.time_s, s.position[n + j], captor_positions, self.obstacles
            )
        first_event = len(self.monitor.events)
        self._advance(k, self._reach)
        self.tick += 1
        self._perception = None
        if not self.done:
            self._apply_faults()
        return self.monitor.events[first_event:]

    def _setpoints_of_tick(self, k: int) -> tuple[np.ndarray, np.ndarray]:
        """The command-frame set-points ``(S, b, 3)`` and yaw-rate set-points ``(S, b)`` of the
        ``S`` physics steps of tick ``k``: what is in flight, overridden for failed captors."""
        n, substeps = self.n, self._substeps
        out, out_yaw = self._setpoints, self._yaw_setpoints
        out[:, n:], out_yaw[:, n:] = self._setpoint[n:], self._yaw_setpoint[n:]
        first, sub = k * substeps, 0
        while sub < substeps:
            while self._pending and self._pending[0][0] <= first + sub:
                _, self._applied_vel, self._applied_yaw_rate = self._pending.popleft()
            # what was applied last holds until the next command in flight arrives
            end = substeps if not self._pending else min(self._pending[0][0] - first, substeps)
            out[sub:end, :n], out_yaw[sub:end, :n] = self._applied_vel, self._applied_yaw_rate
            sub = end
        if self.failed.any():
            captors, captors_yaw = out[:, :n], out_yaw[:, :n]
            captors[:, self.failed] = 0.0
            captors_yaw[:, self.failed] = 0.0
            captors[:, self.landing, 2] = -LAND_SPEED_MPS
        return out, out_yaw

    def _advance(self, k: int, reach: np.ndarray) -> None:
        """The physics steps of tick ``k`` in one kernel call, contacts watched at each of
        them unless no body can touch another or a pillar within the tick, and the bodies'
        roll and pitch after them."""
        s, m = self.state, self.monitor
        setpoints, yaw_setpoints = self._setpoints_of_tick(k)
        # New arrays each tick: views taken of the old state stay as they were.
        s.position, s.velocity = s.position.copy(), s.velocity.copy()
        s.yaw, s.yaw_rate = s.yaw.copy(), s.yaw_rate.copy()
        commands = Commands(setpoints, yaw_setpoints, self._body_frame,
                            self.wind.next(setpoints.shape[0]))  # fmt: skip
        self._tilt_now = np.empty((self.n + self.n_targets, 2))
        m.touching, self._event_rows, count = _PHYSICS_TICK(
            Bodies(s.position, s.velocity, s.yaw, s.yaw_rate), self.attitude, commands,
            self.dynamics, self._physics_dt, self._contacts, m.touching, reach,
            self._event_rows, self._tilt_now,
        )  # fmt: skip
        if not count:
            return
        dt_phys, substeps = self._physics_dt, self._substeps
        for sub, kind, a, b in self._event_rows[:count].tolist():
            time_s = (k * substeps + sub + 1) * dt_phys
            m.events.append(CollisionEvent(time_s, EVENT_KINDS[kind], a, b))

    def episode(self) -> Episode:
        """The record so far (complete once :attr:`done`), as ``run_episode`` returns it."""
        self._check_ready()
        k = self.tick
        s = self.state
        pos, vel = self._rec_pos[: k + 1].copy(), self._rec_vel[: k + 1].copy()
        yaw, tilt = self._rec_yaw[: k + 1].copy(), self._rec_tilt[: k + 1].copy()
        tilt[k] = self._roll_pitch()
        own = self._rec_own[: k + 1].copy()
        if k > 0:
            own[k] = own[k - 1]
        state, failed = self._rec_state[: k + 1].copy(), self._rec_failed[: k + 1].copy()
        pos[k], vel[k], yaw[k] = s.position, s.velocity, s.yaw
        state[k], failed[k] = self._states, self.failed
        extras = {}
        for name, values in self._rec_extras.items():
            extras[name] = values[: k + 1].copy()
            if k > 0:
                extras[name][k] = extras[name][k - 1]
        return Episode(
            spec=self.spec,
            seed=self.seed,
            controller=self.controller_name,
            sensor=self.sensor.name,
            time_s=np.arange(k + 1) * self.spec.control_dt,
            position=pos,
            velocity=vel,
            yaw=yaw,
            roll=tilt[:, :, 0],
            pitch=tilt[:, :, 1],
            state=state,
            failed=failed,
            kind=self.kind,
            radius=self.radius,
            obstacles=self.obstacles,
            collisions=list(self.monitor.events),
            collision_counts=self.monitor.counts(),
            extras=extras,
            own_state={name: own[:, :, c] for c, name in enumerate(OWN_STATE_COLUMNS)},
            wall_s=time.perf_counter() - self._wall0,
        )

    # ------------------------------------------------------------------ internals
    def _hold_command(self) -> np.ndarray:
        """Body-frame velocity commands ``(n, 3)`` of captors waiting for the start: the
        autopilot's position hold, back towards where they took off by their odometry (a
        velocity hold alone drifts with the wind until neighbours touch)."""
        back = clip_norm(-HOLD_GAIN_PER_S * self._drift, HOLD_MAX_SPEED_MPS)
        return world_to_body(back, self.state.yaw[: self.n])

    def _frame_world(self, now: WorldView) -> WorldView:
        """The world as the newest camera frame saw it: at the last multiple of the camera
        period, the bodies between their recorded states (``now`` when it falls on this tick)."""
        if self.spec.camera_hz is None:
            return now
        dt = self.spec.control_dt
        shot = math.floor(self.time_s * self.spec.camera_hz + 1e-9) / self.spec.camera_hz
        ago = (self.time_s - shot) / dt  # control ticks
        if ago < 1e-9 or self.tick == 0:
            return now
        at = max(self.tick - ago, 0.0)
        a = min(math.floor(at), self.tick - 1)
        f = at - a

        def between(recorded: np.ndarray, current: np.ndarray) -> np.ndarray:
            later = current if a + 1 >= self.tick else recorded[a + 1]
            return recorded[a] + f * (later - recorded[a])

        yaw_a = self._rec_yaw[a]
        yaw_b = now.yaw if a + 1 >= self.tick else self._rec_yaw[a + 1]
        tilt = None if now.tilt is None else between(self._rec_tilt, now.tilt)
        # built field by field: dataclasses.replace costs more than the interpolation
        return WorldView(
            time_s=shot,
            position=between(self._rec_pos, now.position),
            velocity=between(self._rec_vel, now.velocity),
            yaw=yaw_a + f * wrap_angle(yaw_b - yaw_a),
            kind=now.kind,
            radius=now.radius,
            size=now.size,
            visible=now.visible,
            obstacles=now.obstacles,
            n_captors=now.n_captors,
            tilt=tilt,
        )

    def _roll_pitch(self) -> np.ndarray:
        """(b, 2) every body's roll and pitch now (rad); a new array each tick, as the state's."""
        if self._tilt_now is None:
            bodies = self.n + self.n_targets
            self._tilt_now = _ROLL_PITCH_ALL(self.attitude.quaternion, np.empty((bodies, 2)))
        return self._tilt_now

    def _apply_faults(self) -> None:
        t = self.time_s
        while self._next_fault < len(self._faults) and self._faults[self._next_fault].time_s <= (
            t + 1e-9
        ):
            fault = self._faults[self._next_fault]
            self.failed[fault.captor] = True
            self.landing[fault.captor] = fault.mode == "land"
            self.visible[fault.captor] = fault.visible
            self._next_fault += 1

    def _check_ready(self) -> None:
        if not self._ready:
            raise RuntimeError("call reset(seed) before using the stepper")
