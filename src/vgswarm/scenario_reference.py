"""The reference of scenario files and ``--set`` keys (``docs/scenarios.md``), generated from
the pydantic schema in :mod:`vgswarm.config` so that it cannot fall behind it.

``vgswarm scenarios --keys > docs/scenarios.md`` rewrites the page; a test checks that the page
is up to date.
"""

from __future__ import annotations

import ast
import inspect
import re
import textwrap
import types
import typing
from functools import cache
from typing import Any

from pydantic import BaseModel
from pydantic_core import PydanticUndefined

from vgswarm.config import Pillar, PillarRow, RandomPillars, ScenarioSpec

_UNIONS = (typing.Union, types.UnionType)

INTRO = """\
# Scenario files and `--set` keys

A scenario is every setting of an episode except the seed, the controller and the perception.
Start from a built-in one (`vgswarm scenarios` lists them), change some settings with `--set`,
or write your own file.

## `--set KEY=VALUE`

`vgswarm run --scenario open --set d0=14 --set captor.max_speed_mps=3` changes settings of the
scenario, one at a time, in order. `KEY` is a dotted path from the tables below; `VALUE` is read
as JSON where it can be (`14`, `true`, `[0, 5, 2]`, `{"kind": "pillar", "position": [0, 0]}`)
and as text otherwise (`--set realism=field`). A whole list is set at once
(`--set 'obstacles=[{"kind": "pillar", "position": [0, 4]}]'`). A key inside an optional
setting needs that setting first (`--set captor.airframe=h350 --set captor.airframe.mass_kg=1.6`).

## Scenario files

`vgswarm run --scenario-file my.toml` (or `.yaml` / `.yml`) reads the same keys, nested as
tables. TOML and YAML read alike: UTF-8 text; a key given twice is an error; an empty file is
a scenario of default values. `base` names a built-in scenario whose settings the file changes
(nested tables are merged key by key; lists are replaced whole). The scenario is named `name`
if the file sets it, else after the file (`my.toml` gives `my`): letters, digits, `_`, `-` and
`.`, as it names output folders. `vgswarm scenarios --show NAME` prints every setting of a
built-in scenario as a YAML file to start from.

```toml
# my.toml
base = "open"
captors = 6
start_spread_deg = 90

[captor]
max_speed_mps = 3.0

[[obstacles]]
kind = "pillar"
position = [0.0, 6.0]
radius_m = 0.5
```

```yaml
# my.yaml
base: open
captors: 6
start_spread_deg: 90
captor:
  max_speed_mps: 3.0
obstacles:
  - {kind: pillar, position: [0.0, 6.0], radius_m: 0.5}
```

Every number must be finite, and a boolean is not a number. A body that starts inside a
pillar is refused (it would collide at once). The captors start on an arc of
`start_spread_deg` around `start_bearing_deg`, at average distance `d0` from the target, each
in its own slot of bearing, at least `start_min_separation_m` apart; when they do not fit, the
error says which `d0`, spread or number of captors would.

Units are in the names: `_m` metres, `_s` seconds, `_mps` m/s, `_mps2` m/s², `_deg` degrees,
`_rps` and `_rads` rad/s, `_dps` degrees per second, `_hz` hertz, `_kg` kilograms. Positions
are world east, north, up (m).
"""


@cache
def _attribute_docs(model: type[BaseModel]) -> dict[str, str]:
    """The docstrings written under a model's fields (a string right after ``x: float``)."""
    docs: dict[str, str] = {}
    for klass in reversed(model.__mro__):
        if not (isinstance(klass, type) and issubclass(klass, BaseModel)) or klass is BaseModel:
            continue
        try:
            tree = ast.parse(textwrap.dedent(inspect.getsource(klass)))
        except (OSError, TypeError, SyntaxError):
            continue
        body = tree.body[0].body if tree.body and isinstance(tree.body[0], ast.ClassDef) else []
        for node, after in zip(body, [*body[1:], None], strict=True):
            if (
                isinstance(node, ast.AnnAssign)
                and isinstance(node.target, ast.Name)
                and isinstance(after, ast.Expr)
                and isinstance(after.value, ast.Constant)
                and isinstance(after.value.value, str)
            ):
                docs[node.target.id] = " ".join(inspect.cleandoc(after.value.value).split())
    return docs


def _type_name(annotation: Any) -> str:
    """A short, readable type: ``number``, ``[number, number]``, ``one of "a", "b"``."""
    origin = typing.get_origin(annotation)
    args = typing.get_args(annotation)
    if origin is typing.Annotated:
        bounds = [
            f"{sym} {getattr(m, attr):g}"
            for meta in args[1:]
            for m in getattr(meta, "metadata", [meta])
            for attr, sym in (("gt", ">"), ("ge", ">="), ("lt", "<"), ("le", "<="))
            if isinstance(getattr(m, attr, None), int | float)
        ]
        base = _type_name(args[0])
        return f"{base} ({', '.join(bounds)})" if bounds else base
    if origin is typing.Literal:
        return "one of " + ", ".join(f"`{a}`" for a in args)
    if origin in _UNIONS:
        names = [_type_name(a) for a in args if a is not type(None)]
        text = " or ".join(dict.fromkeys(names))
        return f"{text} or none" if type(None) in args else text
    if origin is tuple:
        if len(args) == 2 and args[1] is Ellipsis:
            if _nested(args[0]) == [Pillar, PillarRow, RandomPillars]:
                return "list of obstacle tables (below)"
            return f"list of {_type_name(args[0])}"
        return "[" + ", ".join(_type_name(a) for a in args) + "]"
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return f"table ({annotation.__name__})"
    return {float: "number", int: "integer", bool: "true/false", str: "text"}.get(
        annotation, getattr(annotation, "__name__", str(annotation))
    )


def _default(field: Any, value: Any = PydanticUndefined) -> str:
    """How a default reads in the table; ``value``: the default in its place (a nested
    table's default can differ from its class's: the target flies another vehicle)."""
    if value is PydanticUndefined:
        if field.is_required():
            return "required"
        value = field.get_default(call_default_factory=True)
    if value is PydanticUndefined:
        return "required"
    if isinstance(value, BaseModel):
        return "see below"
    if isinstance(value, tuple) and not value:
        return "none"
    if isinstance(value, tuple):
        return "[" + ", ".join(f"{v:g}" if isinstance(v, float) else str(v) for v in value) + "]"
    if isinstance(value, float):
        return f"{value:g}"
    if value is None:
        return "none"
    if isinstance(value, bool):
        return str(value).lower()
    return f"`{value}`" if isinstance(value, str) and value else str(value) or '""'


def _nested(annotation: Any) -> list[type[BaseModel]]:
    """The settings models a field holds (itself, optionally, or as a list's items)."""
    found = []
    stack = [annotation]
    while stack:
        a = stack.pop()
        if isinstance(a, type) and issubclass(a, BaseModel):
            found.append(a)
        else:
            stack.extend(reversed(typing.get_args(a)))
    return list(dict.fromkeys(found))


def _markdown(text: str) -> str:
    """Docstring markup (reStructuredText) as Markdown: ``x`` and :mod:`x` become `x`."""
    text = re.sub(r":[a-z]+:`~?([^`]+)`", r"`\1`", text)
    return text.replace("``", "`")


def _cell(text: str) -> str:
    return _markdown(text).replace("|", "\\|").replace("\n", " ")


def _table(model: type[BaseModel], prefix: str, instance: BaseModel | None = None) -> list[str]:
    docs = _attribute_docs(model)
    lines = ["| key | type | default | meaning |", "|---|---|---|---|"]
    for name, field in model.model_fields.items():
        annotation = field.annotation
        # the Annotated metadata (bounds) is kept by pydantic in field.metadata
        if field.metadata:
            annotation = typing.Annotated[annotation, *field.metadata]
        value = PydanticUndefined if instance is None else getattr(instance, name)
        default = _default(field, value)
        if model is ScenarioSpec and name == "name":
            default = "the file's name"
        meaning = docs.get(name) or MEANINGS.get(f"{model.__name__}.{name}", "")
        lines.append(
            f"| `{prefix}{name}` | {_cell(_type_name(annotation))} | "
            f"{_cell(default)} | {_cell(meaning)} |"
        )
    return lines


def _doc(model: type[BaseModel]) -> str:
    return _markdown(" ".join(inspect.cleandoc(model.__doc__ or "").split()))


def reference_markdown() -> str:
    """The whole of ``docs/scenarios.md``."""
    defaults = ScenarioSpec(name="defaults")
    out = [INTRO, "## Every key", ""]
    out += [f"### The scenario (`{ScenarioSpec.__name__}`)", "", _doc(ScenarioSpec), ""]
    out += _table(ScenarioSpec, "", defaults)
    sections: list[tuple[str, type[BaseModel], BaseModel | None, bool]] = []

    def visit(model: type[BaseModel], prefix: str, instance: BaseModel | None) -> None:
        for name, field in model.model_fields.items():
            value = None if instance is None else getattr(instance, name)
            for sub in _nested(field.annotation):
                if sub in (Pillar, PillarRow, RandomPillars):
                    continue  # obstacles: listed below, by kind
                many = typing.get_origin(field.annotation) is tuple
                inner = value if isinstance(value, sub) else None
                sections.append((f"{prefix}{name}", sub, inner, many))
                if not many:
                    visit(sub, f"{prefix}{name}.", inner)

    visit(ScenarioSpec, "", defaults)
    for key, model, instance, many in sections:
        title = f"`{key}`: a list of tables" if many else f"`{key}`"
        out += ["", f"### {title} (`{model.__name__}`)", ""]
        doc = _doc(model)
        if doc:
            out += [doc, ""]
        if instance is None and not many and not _default_of(model):
            out += ["Not set by default; give a preset's name or every key.", ""]
        out += _table(model, "" if many else f"{key}.", instance)
    out += [
        "",
        "### `obstacles`: a list of tables, each with a `kind`",
        "",
        "Pillars are vertical cylinders standing on the ground; positions are (x, y) in metres.",
    ]
    for model in (Pillar, PillarRow, RandomPillars):
        kind = model.model_fields["kind"].default
        out += ["", f'#### `kind = "{kind}"` (`{model.__name__}`)', ""]
        doc = _doc(model)
        if doc:
            out += [doc, ""]
        out += _table(model, "")
    return "\n".join(out) + "\n"


def _default_of(model: type[BaseModel]) -> bool:
    """Whether ``model`` can be built from its defaults alone."""
    return all(not f.is_required() for f in model.model_fields.values())


# What the fields without a docstring in vgswarm.config mean (a docstring there wins).
MEANINGS: dict[str, str] = {
    "ScenarioSpec.description": "One line shown by `vgswarm scenarios`.",
    "ScenarioSpec.physics_hz": "Rate of the vehicle dynamics; a whole multiple of control_hz.",
    "ScenarioSpec.control_hz": "Rate at which captors sense and command (control ticks).",
    "ScenarioSpec.captors": "Number of captors.",
    "ScenarioSpec.start_spread_deg": "Width of the arc of bearings the captors start on "
    "(360: all around the target).",
    "ScenarioSpec.start_jitter_m": "Each captor's start distance varies by up to this much "
    "around d0 (the average stays d0).",
    "ScenarioSpec.start_min_separation_m": "Least distance between two captors at the start.",
    "ScenarioSpec.altitude_m": "Flight altitude of the captors (and the altitude they hold).",
    "ScenarioSpec.altitude_jitter_m": "Each captor's start altitude varies by up to this much.",
    "ScenarioSpec.captor": "How the captors fly (below).",
    "ScenarioSpec.min_speed_mps": "Slowest speed a moving captor is commanded.",
    "ScenarioSpec.target": "The target and how it moves (below).",
    "ScenarioSpec.obstacles": "Pillars: single ones, rows, or drawn at random (below).",
    "ScenarioSpec.faults": "Captors that fail during the episode (below).",
    "ScenarioSpec.wind": "The air's velocity (quadrotors only feel it).",
    "ScenarioSpec.own_state": "Noise of each captor's sensors of its own motion.",
    "ScenarioSpec.sensing_range_m": "Farthest distance at which a captor perceives a body.",
    "ScenarioSpec.ring_tolerance_m": "Success criterion: how far from the safe distance a "
    "captor may be and still count as on the ring.",
    "ScenarioSpec.stop_speed_mps": "Success criterion: a captor counts as stopped below this "
    "speed relative to the target.",
    "ScenarioSpec.sector_offset_deg": "Success criterion: where the three fixed 120 deg "
    "sectors start (0 = east).",
    "VehicleSpec.max_speed_mps": "Speed limit.",
    "VehicleSpec.max_accel_mps2": "Acceleration limit.",
    "VehicleSpec.tau_s": "Time constant of the velocity response.",
    "VehicleSpec.max_yaw_rate_rps": "Yaw rate limit.",
    "VehicleSpec.yaw_tau_s": "Time constant of the yaw-rate response.",
    "VehicleSpec.radius_m": "Radius for collisions.",
    "VehicleSpec.size_m": "Size as cameras see it (box side).",
    "VehicleSpec.airframe": "A quadrotor airframe: a preset's name or every key (below); "
    "none: the point model.",
    "AirframeSpec.name": "A preset's name, or `custom`.",
    "AirframeSpec.mass_kg": "Mass.",
    "AirframeSpec.rotor_speed_min_rads": "Slowest rotor speed.",
    "AirframeSpec.rotor_speed_max_rads": "Fastest rotor speed.",
    "AirframeSpec.motor_tau_s": "Time constant of a rotor's speed.",
    "AirframeSpec.drag_coeff_z": "Linear body drag along the body's up axis, N per m/s.",
    "AirframeSpec.max_tilt_deg": "Largest tilt the autopilot commands.",
    "AirframeSpec.max_body_rate_rads": "Largest body rate the autopilot commands.",
    "TargetSpec.behaviour": "How the target moves (see above).",
    "TargetSpec.position": "Start position.",
    "TargetSpec.heading_deg": "Start heading, world bearing (90 = north).",
    "TargetSpec.velocity_mps": "Velocity of behaviour `constant_velocity`.",
    "TargetSpec.waypoints": "Legs of behaviour `waypoints` (below).",
    "TargetSpec.start_hold_s": "The target hovers this long before it moves.",
    "TargetSpec.flee_radius_m": "Behaviour `evasive`: flees from captors within this distance.",
    "TargetSpec.flee_gain": "Behaviour `evasive`: how strongly it flees.",
    "TargetSpec.vehicle": "How the target flies.",
    "Waypoint.position": "Where the leg ends.",
    "Waypoint.speed_mps": "Speed on the leg.",
    "Waypoint.hold_s": "Hover this long at the end of the leg.",
    "WindSpec.steady_mps": "Steady wind velocity.",
    "WindSpec.turbulence": "Dryden turbulence intensity.",
    "WindSpec.turbulence_airspeed_mps": "Airspeed that carries the turbulence past each drone.",
    "WindSpec.gusts": "Discrete gusts (below).",
    "Gust.start_s": "When the gust starts.",
    "Gust.duration_s": "How long it lasts.",
    "Gust.velocity_mps": "Peak air velocity, halfway through.",
    "OwnStateSpec.altitude_noise_m": "Barometer white noise.",
    "OwnStateSpec.altitude_bias_m": "Barometer bias, drawn once per captor.",
    "OwnStateSpec.velocity_noise_mps": "Odometry white noise, each control tick.",
    "OwnStateSpec.yaw_rate_noise_dps": "Gyro white noise.",
    "OwnStateSpec.yaw_rate_bias_dps": "Gyro bias, drawn once per captor.",
    "Pillar.kind": "`pillar`: one pillar.",
    "Pillar.position": "Centre (x, y).",
    "Pillar.radius_m": "Radius.",
    "Pillar.height_m": "Height.",
    "PillarRow.kind": "`row`: pillars along a segment.",
    "PillarRow.start": "One end (x, y).",
    "PillarRow.end": "The other end (x, y).",
    "PillarRow.spacing_m": "Distance between neighbouring pillars' centres.",
    "PillarRow.radius_m": "Radius of each pillar.",
    "PillarRow.height_m": "Height of each pillar.",
    "RandomPillars.kind": "`random`: pillars drawn from the run's seed.",
    "RandomPillars.count": "How many.",
    "RandomPillars.area": "Where: (xmin, xmax, ymin, ymax).",
    "RandomPillars.radius_range_m": "Radii are drawn from (low, high).",
    "RandomPillars.height_m": "Height of each pillar.",
    "RandomPillars.min_gap_m": "Least gap between two pillars' surfaces.",
    "RandomPillars.clearance_m": "Least distance from the target's and captors' starts.",
    "Fault.captor": "Which captor fails (0 is the first).",
    "Fault.time_s": "When it fails.",
    "Fault.mode": "`land`: it lands; `stop`: it hovers in place.",
    "Fault.visible": "Whether others still see it (and can collide with it).",
}
