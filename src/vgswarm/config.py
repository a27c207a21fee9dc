"""Typed, validated settings: scenarios and their parts. One place for defaults.

A scenario is declarative data (:class:`ScenarioSpec`). Built-in scenarios live in
:mod:`vgswarm.sim.scenarios`; users write the same fields in a TOML or YAML file. Every field
has a unit in its name or docstring. Validation errors name the field and the problem.

Every number must be finite (NaN and infinities are refused), and a boolean is never taken for
a number (``captors: true`` is an error, not 1 captor); plain integers are fine for floats.
"""

from __future__ import annotations

import math
import re
from typing import Annotated, Literal

from pydantic import (
    BaseModel,
    BeforeValidator,
    ConfigDict,
    Field,
    SerializerFunctionWrapHandler,
    field_validator,
    model_serializer,
    model_validator,
)

from vgswarm.realism import DEFAULT_REALISM, with_profile


def _no_bool_for_int(value: object) -> object:
    if isinstance(value, bool):
        raise ValueError("Input should be a valid integer, not a boolean")
    return value


def _no_bool_for_float(value: object) -> object:
    if isinstance(value, bool):
        raise ValueError("Input should be a valid number, not a boolean")
    return value


Int = Annotated[int, BeforeValidator(_no_bool_for_int)]
Float = Annotated[float, BeforeValidator(_no_bool_for_float)]
PositiveFloat = Annotated[Float, Field(gt=0.0)]
NonNegFloat = Annotated[Float, Field(ge=0.0)]
Vec3 = tuple[Float, Float, Float]
Vec2 = tuple[Float, Float]

NAME_PATTERN = re.compile(r"[A-Za-z0-9_-][A-Za-z0-9_.-]*")
NAME_MAX_LEN = 100
MAX_CONTROL_TICKS = 1_000_000


def name_problem(name: str) -> str | None:
    """Why ``name`` cannot name a scenario (it becomes part of output folder names), or None."""
    if len(name) <= NAME_MAX_LEN and NAME_PATTERN.fullmatch(name):
        return None
    return (
        f"{name!r} is not a valid scenario name: use 1 to {NAME_MAX_LEN} letters, digits, "
        "'_', '-' or '.', not starting with '.' (it names output folders)"
    )


class StrictModel(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)


class AirframeSpec(StrictModel):
    """A quadrotor's rigid body, rotors and autopilot (X layout; see ``docs/airframes.md``).

    ``name`` is a preset (:data:`vgswarm.sim.airframes.PRESETS`) or ``custom``; a scenario may
    give a preset's name alone (``captor.airframe = "h350"``).
    """

    name: str = "custom"
    mass_kg: PositiveFloat
    inertia_kgm2: tuple[PositiveFloat, PositiveFloat, PositiveFloat]
    """Ixx, Iyy, Izz about the body's forward, left and up axes."""
    arm_m: PositiveFloat
    """Centre of mass to each rotor's axis."""
    thrust_coeff: PositiveFloat
    """Rotor thrust over rotor speed squared, N / (rad/s)^2."""
    torque_coeff: PositiveFloat
    """Rotor reaction torque over rotor speed squared, N m / (rad/s)^2."""
    rotor_speed_min_rads: NonNegFloat
    rotor_speed_max_rads: PositiveFloat
    motor_tau_s: PositiveFloat
    drag_coeff_xy: NonNegFloat
    """Linear body drag along the body's forward and left axes, N per m/s of airspeed."""
    drag_coeff_z: NonNegFloat
    rotor_drag_coeff: NonNegFloat
    """Each rotor's drag across its axis, N per m/s of airspeed per rad/s of rotor speed."""
    max_tilt_deg: Annotated[Float, Field(gt=0.0, lt=90.0)]
    attitude_gain: PositiveFloat
    """Tilt error (rad) to body rate (rad/s), 1/s."""
    rate_gain: PositiveFloat
    """Body-rate error to angular acceleration, 1/s."""
    max_body_rate_rads: PositiveFloat
    velocity_integral_gain: NonNegFloat
    """Integral of the velocity error to acceleration, 1/s^2 (cancels drag and steady wind)."""

    @model_validator(mode="after")
    def _can_fly(self) -> AirframeSpec:
        if self.rotor_speed_min_rads >= self.rotor_speed_max_rads:
            raise ValueError("airframe rotor_speed_min_rads must be below rotor_speed_max_rads")
        thrust_to_weight = (
            4.0 * self.thrust_coeff * self.rotor_speed_max_rads**2 / (self.mass_kg * 9.80665)
        )
        if thrust_to_weight < 1.2:
            raise ValueError(
                f"airframe {self.name!r} has a thrust-to-weight ratio of {thrust_to_weight:.2f}; "
                "it needs at least 1.2 to hover and manoeuvre (raise thrust_coeff or "
                "rotor_speed_max_rads, or lower mass_kg)"
            )
        return self


def _airframe_preset(value: object) -> object:
    if isinstance(value, str):
        from vgswarm.sim.airframes import PRESETS

        if value not in PRESETS:
            raise ValueError(f"unknown airframe preset {value!r}; presets: {', '.join(PRESETS)}")
        return {"name": value, **PRESETS[value]}
    return value


class VehicleSpec(StrictModel):
    """How one kind of UAV flies: its limits and velocity response, and, with an ``airframe``,
    a quadrotor rigid body flown by a cascaded autopilot (without one: a point whose velocity
    follows the set-point as a first-order lag, the ideal model).

    ``tau_s`` is the velocity response's time constant in both models (for a quadrotor, the
    inverse of its velocity loop's gain); ``max_accel_mps2`` caps the acceleration the
    autopilot asks for.
    """

    max_speed_mps: PositiveFloat = 5.0
    max_accel_mps2: PositiveFloat = 6.0
    tau_s: PositiveFloat = 0.15
    max_yaw_rate_rps: PositiveFloat = 1.5
    yaw_tau_s: PositiveFloat = 0.2
    radius_m: PositiveFloat = 0.2
    size_m: PositiveFloat = 0.35
    airframe: Annotated[AirframeSpec | None, BeforeValidator(_airframe_preset)] = None


class Gust(StrictModel):
    """A discrete gust: the air's velocity rises as ``(1 - cos)`` from ``start_s`` to its peak
    ``velocity_mps`` (world) halfway through ``duration_s`` and falls back to zero."""

    start_s: NonNegFloat
    duration_s: PositiveFloat
    velocity_mps: Vec3


class WindSpec(StrictModel):
    """The air's velocity at each drone (world ENU, m/s): ``steady_mps`` plus Dryden
    turbulence (MIL-F-8785C low-altitude forms, intensity by name, carried past each drone at
    ``turbulence_airspeed_mps``) plus discrete ``gusts``. Only quadrotors feel it."""

    steady_mps: Vec3 = (0.0, 0.0, 0.0)
    turbulence: Literal["none", "light", "moderate", "severe"] = "none"
    turbulence_airspeed_mps: PositiveFloat = 3.0
    gusts: tuple[Gust, ...] = ()


class OwnStateSpec(StrictModel):
    """What each captor's own sensors tell it about itself, without GPS (standard deviations).

    Velocity from visual-inertial odometry: white noise each control tick and a bias that
    random-walks. Altitude from a barometer: white noise and a constant bias drawn per captor.
    Heading from the gyro: a constant yaw-rate bias per captor, so the heading drifts. Roll
    and pitch from the AHRS, which the cameras' detections are de-rotated with: a constant
    bias per captor and axis (gravity's direction misjudged) and white noise. All zero: the
    truth (the ideal model).
    """

    velocity_noise_mps: NonNegFloat = 0.0
    velocity_bias_walk_mps: NonNegFloat = 0.0
    """Growth of the velocity bias, m/s per square root of a second."""
    altitude_noise_m: NonNegFloat = 0.0
    altitude_bias_m: NonNegFloat = 0.0
    yaw_rate_noise_dps: NonNegFloat = 0.0
    yaw_rate_bias_dps: NonNegFloat = 0.0
    attitude_noise_deg: NonNegFloat = 0.0
    """White noise on the AHRS's roll and pitch, each tick."""
    attitude_bias_deg: NonNegFloat = 0.0
    """Constant error of the AHRS's roll and pitch, drawn per captor and axis."""


class Waypoint(StrictModel):
    """Fly to ``position`` at ``speed_mps``, then hold there for ``hold_s``."""

    position: Vec3
    speed_mps: PositiveFloat = 1.0
    hold_s: NonNegFloat = 0.0


class TargetSpec(StrictModel):
    """The target and how it moves.

    ``behaviour``: ``static`` hovers; ``waypoints`` flies the legs in order (after
    ``start_hold_s``); ``constant_velocity`` flies ``velocity_mps``; ``evasive`` flees from
    captors it sees within ``flee_radius_m`` towards the widest gap between them, avoiding
    pillars, at up to ``vehicle.max_speed_mps``.
    """

    behaviour: Literal["static", "waypoints", "constant_velocity", "evasive"] = "static"
    position: Vec3 = (0.0, 0.0, 2.0)
    heading_deg: Float = 90.0
    velocity_mps: Vec3 = (0.0, 0.0, 0.0)
    waypoints: tuple[Waypoint, ...] = ()
    start_hold_s: NonNegFloat = 0.0
    flee_radius_m: PositiveFloat = 6.0
    flee_gain: PositiveFloat = 1.0
    vehicle: VehicleSpec = VehicleSpec(
        max_speed_mps=3.0, max_accel_mps2=4.0, radius_m=0.45, size_m=0.9
    )

    @model_validator(mode="after")
    def _waypoints_needed(self) -> TargetSpec:
        if self.behaviour == "waypoints" and not self.waypoints:
            raise ValueError("target.behaviour 'waypoints' needs at least one entry in waypoints")
        return self


class Pillar(StrictModel):
    kind: Literal["pillar"] = "pillar"
    position: Vec2
    radius_m: PositiveFloat = 0.3
    height_m: PositiveFloat = 10.0


class PillarRow(StrictModel):
    """Pillars every ``spacing_m`` on the segment from ``start`` to ``end`` (a lane wall)."""

    kind: Literal["row"] = "row"
    start: Vec2
    end: Vec2
    spacing_m: PositiveFloat = 1.5
    radius_m: PositiveFloat = 0.3
    height_m: PositiveFloat = 10.0


class RandomPillars(StrictModel):
    """``count`` pillars drawn from the run's seed inside ``area`` (xmin, xmax, ymin, ymax).

    Pillars keep ``min_gap_m`` between surfaces and ``clearance_m`` from the target's and the
    captors' start positions. With ``path_clearance_m`` set, their surfaces also keep that far
    from every target's flight path (its start and waypoints, joined by straight legs), so that
    a target flying its waypoints passes close to pillars without hitting them.
    """

    kind: Literal["random"] = "random"
    count: Annotated[Int, Field(ge=0, le=500)] = 10
    area: tuple[Float, Float, Float, Float] = (-15.0, 15.0, -15.0, 15.0)
    radius_range_m: tuple[PositiveFloat, PositiveFloat] = (0.2, 0.6)
    height_m: PositiveFloat = 10.0
    min_gap_m: NonNegFloat = 2.0
    clearance_m: NonNegFloat = 4.0
    path_clearance_m: NonNegFloat | None = None

    @model_validator(mode="after")
    def _ordered(self) -> RandomPillars:
        xmin, xmax, ymin, ymax = self.area
        if xmin >= xmax or ymin >= ymax:
            raise ValueError("random obstacle area must be (xmin, xmax, ymin, ymax) with min < max")
        if self.radius_range_m[0] > self.radius_range_m[1]:
            raise ValueError("radius_range_m must be (low, high) with low <= high")
        return self


ObstacleLayout = Annotated[Pillar | PillarRow | RandomPillars, Field(discriminator="kind")]


class Fault(StrictModel):
    """Captor ``captor`` fails at ``time_s``: it lands (``land``) or hovers in place (``stop``).

    ``visible`` False makes it vanish from every sensor and from collision checks (as if it had
    been removed); True keeps it as a silent obstacle others still see.
    """

    captor: Annotated[Int, Field(ge=0)]
    time_s: NonNegFloat
    mode: Literal["land", "stop"] = "land"
    visible: bool = True


class ScenarioSpec(StrictModel):
    """Everything that defines an episode except the seed and the controller.

    An episode runs ``round(duration_s * control_hz)`` control ticks (:attr:`ticks`): a duration
    that is not a whole number of control periods goes to the NEAREST tick (ties to even), so
    the episode may end up to half a control period before or after ``duration_s``. A duration
    shorter than one control period, or longer than 1,000,000 ticks, is refused.
    """

    name: str
    """Letters, digits, ``_``, ``-`` and ``.``, not starting with ``.``: it names output
    folders."""
    description: str = ""
    duration_s: PositiveFloat = 30.0
    """Episode length (s), rounded to the nearest control tick (see the class docstring)."""
    physics_hz: Annotated[Float, Field(ge=1.0, le=2000)] = 100.0
    control_hz: Annotated[Float, Field(ge=1.0, le=1000)] = 20.0

    captors: Annotated[Int, Field(ge=1, le=1000)] = 4
    d0: PositiveFloat = 10.0
    """Average initial captor-to-target distance (m), the x-axis of Table 1."""
    start_bearing_deg: Float = 270.0
    """World bearing, from the target, of the captors' start area (270 = south = behind)."""
    start_spread_deg: Annotated[Float, Field(ge=0, le=360)] = 60.0
    start_jitter_m: NonNegFloat = 1.0
    start_min_separation_m: PositiveFloat = 1.0
    altitude_m: PositiveFloat = 2.0
    altitude_jitter_m: NonNegFloat = 0.3
    captor: VehicleSpec = VehicleSpec()
    min_speed_mps: NonNegFloat = 0.0

    target: TargetSpec = TargetSpec()
    targets: tuple[TargetSpec, ...] = ()
    """Several targets, each a table with the keys of ``target``: give ``target`` (one
    target) or ``targets`` (a list), not both. A scenario's record holds the one it uses."""
    start_around: Literal["split", "first"] = "split"
    """With several targets, where the captors start: ``split`` divides them into consecutive
    blocks as equal as can be (the first ones one larger), block j on the arc (``d0``,
    ``start_bearing_deg``, ``start_spread_deg``) around target j; ``first`` puts every captor
    around the first target. Left out of the record of a scenario with one target."""
    obstacles: tuple[ObstacleLayout, ...] = ()
    faults: tuple[Fault, ...] = ()

    realism: Literal["ideal", "airsim", "field"] = DEFAULT_REALISM
    """How real the world is (:mod:`vgswarm.realism`): it sets the airframes, the wind, the
    own-state sensors and the latency wherever the scenario does not set them itself."""
    wind: WindSpec = WindSpec()
    own_state: OwnStateSpec = OwnStateSpec()
    sensing_range_m: PositiveFloat = 20.0
    latency_s: NonNegFloat = 0.0
    """Sensing-to-actuation latency: a command computed at t acts from t + latency_s."""
    camera_hz: PositiveFloat | None = None
    """Frames per second of every camera (None: a frame at every control tick)."""
    detector_hz: PositiveFloat | None = None
    """Detections per second: each time, the detector takes the newest camera frame, and
    between its outputs each captor's local map coasts on odometry (None: every frame, at
    most one per control tick)."""
    start_delay_s: NonNegFloat = 0.0
    """Captors hover (state INIT) until this time, then start their mission."""

    safe_distance_m: PositiveFloat = 3.0
    """The safe distance every captor is told: no closer to a target; the encirclement radius."""
    ring_tolerance_m: PositiveFloat = 1.0
    stop_speed_mps: PositiveFloat = 0.3
    sector_offset_deg: Float = 0.0
    success_hold_s: NonNegFloat = 1.0
    """Success criterion: how long (s) a criterion must hold without a break to count as
    success; the success time is when that hold began (:func:`vgswarm.metrics.first_held_time`).
    0: the first tick it holds."""

    @model_validator(mode="before")
    @classmethod
    def _realism_profile(cls, data: object) -> object:
        if not isinstance(data, dict):
            return data
        if "target" in data and "targets" in data:
            raise ValueError(
                "give either target (one target) or targets (a list of them), not both"
            )
        if "targets" in data and isinstance(data["targets"], list | tuple) and not data["targets"]:
            raise ValueError("targets is empty: list at least one target, or give target")
        return with_profile(data, cls)

    @model_serializer(mode="wrap")
    def _record(self, handler: SerializerFunctionWrapHandler) -> dict:
        """Only the target key in use, and ``start_around`` only with several targets: the
        record of a one-target scenario is what it was before ``targets`` existed (its trial
        keys stay), and a record read back never holds both keys."""
        data = handler(self)
        data.pop("target" if self.targets else "targets", None)
        if len(self.all_targets) < 2:
            data.pop("start_around", None)
        return data

    @field_validator("name")
    @classmethod
    def _safe_name(cls, value: str) -> str:
        problem = name_problem(value)
        if problem is not None:
            raise ValueError(problem)
        return value

    @model_validator(mode="after")
    def _consistent(self) -> ScenarioSpec:
        if self.physics_hz < self.control_hz:
            raise ValueError("physics_hz must be at least control_hz")
        ratio = self.physics_hz / self.control_hz
        if abs(ratio - round(ratio)) > 1e-9:
            raise ValueError("physics_hz must be an integer multiple of control_hz")
        ticks = self.duration_s * self.control_hz
        if ticks < 1.0 - 1e-9:
            raise ValueError(
                f"duration_s {self.duration_s:g} s is shorter than one control tick "
                f"({self.control_dt:g} s at control_hz {self.control_hz:g})"
            )
        if round(ticks) > MAX_CONTROL_TICKS:
            raise ValueError(
                f"duration_s {self.duration_s:g} s at control_hz {self.control_hz:g} is "
                f"{round(ticks)} control ticks; at most {MAX_CONTROL_TICKS} control ticks"
            )
        frames = self.camera_hz if self.camera_hz is not None else self.control_hz
        if self.detector_hz is not None and self.detector_hz > min(frames, self.control_hz) + 1e-9:
            raise ValueError(
                f"detector_hz {self.detector_hz:g} exceeds the camera rate ({frames:g} Hz) or "
                f"the control rate ({self.control_hz:g} Hz); it takes at most one frame a tick"
            )
        if self.min_speed_mps > self.captor.max_speed_mps:
            raise ValueError("min_speed_mps must not exceed captor.max_speed_mps")
        for fault in self.faults:
            if fault.captor >= self.captors:
                raise ValueError(
                    f"fault names captor {fault.captor} but the scenario has {self.captors} "
                    f"captors (0..{self.captors - 1})"
                )
        targets = self.all_targets
        for i, first in enumerate(targets):
            for j in range(i + 1, len(targets)):
                second = targets[j]
                gap = math.dist(first.position, second.position)
                if gap < first.vehicle.radius_m + second.vehicle.radius_m:
                    raise ValueError(
                        f"targets {i} and {j} start {gap:g} m apart, touching (radii "
                        f"{first.vehicle.radius_m:g} m and {second.vehicle.radius_m:g} m)"
                    )
        return self

    @property
    def all_targets(self) -> tuple[TargetSpec, ...]:
        """Every target: ``targets``, or the one ``target``."""
        return self.targets or (self.target,)

    @property
    def ticks(self) -> int:
        """Control ticks of the episode: ``duration_s * control_hz`` to the nearest whole."""
        return max(1, round(self.duration_s * self.control_hz))

    @property
    def detection_hz(self) -> float:
        """How often the captors get new detections: the detector's rate, else the camera's,
        at most the control rate."""
        if self.detector_hz is not None:
            return self.detector_hz
        return min(self.camera_hz or self.control_hz, self.control_hz)

    @property
    def control_dt(self) -> float:
        return 1.0 / self.control_hz

    @property
    def physics_dt(self) -> float:
        return 1.0 / self.physics_hz

    @property
    def substeps(self) -> int:
        return round(self.physics_hz / self.control_hz)
