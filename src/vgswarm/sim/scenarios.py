"""Scenario registry, user scenario files, ``--set`` overrides, and seeded initial layouts.

Each built-in scenario is a small declarative dict validated into a
:class:`~vgswarm.config.ScenarioSpec`. A user file (TOML or YAML) holds the same fields, and may
name a built-in ``base`` whose values it overrides.
"""

from __future__ import annotations

import json
import tomllib
import types
import typing
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from pydantic import BaseModel, ValidationError

from vgswarm.config import Pillar, PillarRow, RandomPillars, ScenarioSpec, name_problem
from vgswarm.errors import ScenarioError, first_validation_error
from vgswarm.metrics import min_pairwise_distance
from vgswarm.realism import profile_paths

# Lanes are 10 m wide: wide enough for a 3 m safe ring to squeeze into an ellipse without
# pushing captors onto the pillars, narrow enough that the pillars bend the pattern.
_LANE_HALF_WIDTH_M = 5.0

_BUILTIN: dict[str, dict[str, Any]] = {
    "open": {
        "description": "Static target in the open; captors start behind it at average distance "
        "d0 (paper Table 1).",
        "duration_s": 20.0,
    },
    "dynamic_target": {
        "description": "Target hovers, then drifts slowly, then escapes fast; captors must "
        "re-encircle (paper Fig. 10-11).",
        "duration_s": 50.0,
        "target": {
            "behaviour": "waypoints",
            "start_hold_s": 12.0,
            "waypoints": [
                {"position": [0.0, 6.0, 2.0], "speed_mps": 0.5, "hold_s": 4.0},
                {"position": [0.0, 21.0, 2.0], "speed_mps": 2.5, "hold_s": 0.0},
            ],
        },
    },
    "parallel_lanes": {
        "description": "Narrow road between two rows of pillars; the target moves along it and "
        "the pattern becomes an ellipse (paper Fig. 12A).",
        "duration_s": 45.0,
        "d0": 7.0,
        "start_spread_deg": 40.0,
        "target": {
            "behaviour": "waypoints",
            "position": [0.0, -8.0, 2.0],
            "start_hold_s": 15.0,
            "waypoints": [{"position": [0.0, 10.0, 2.0], "speed_mps": 0.6}],
        },
        "obstacles": [
            {
                "kind": "row",
                "start": [-_LANE_HALF_WIDTH_M, -30.0],
                "end": [-_LANE_HALF_WIDTH_M, 30.0],
            },
            {
                "kind": "row",
                "start": [_LANE_HALF_WIDTH_M, -30.0],
                "end": [_LANE_HALF_WIDTH_M, 30.0],
            },
        ],
    },
    "conical_lanes": {
        "description": "A lane that narrows ahead of the target; the pattern becomes a droplet "
        "wider on the wide side (paper Fig. 12B).",
        "duration_s": 45.0,
        "d0": 7.0,
        "start_spread_deg": 50.0,
        "target": {
            "behaviour": "waypoints",
            "position": [0.0, -6.0, 2.0],
            "start_hold_s": 15.0,
            "waypoints": [{"position": [0.0, 4.0, 2.0], "speed_mps": 0.5}],
        },
        "obstacles": [
            {"kind": "row", "start": [-11.0, -20.0], "end": [-4.0, 8.0]},
            {"kind": "row", "start": [11.0, -20.0], "end": [4.0, 8.0]},
        ],
    },
    "road": {
        "description": "The paper's narrow road: the target flies from the open into 10 m "
        "lanes, then into a cone that opens out; the pattern goes circle, ellipse, droplet "
        "(paper Fig. 12A-B).",
        "duration_s": 55.0,
        "d0": 7.0,
        "start_spread_deg": 50.0,
        "target": {
            "behaviour": "waypoints",
            "position": [0.0, -6.0, 2.0],
            "start_hold_s": 10.0,
            "waypoints": [{"position": [0.0, 18.0, 2.0], "speed_mps": 0.7}],
        },
        "obstacles": [
            {
                "kind": "row",
                "start": [-_LANE_HALF_WIDTH_M, 0.0],
                "end": [-_LANE_HALF_WIDTH_M, 14.0],
            },
            {"kind": "row", "start": [_LANE_HALF_WIDTH_M, 0.0], "end": [_LANE_HALF_WIDTH_M, 14.0]},
            # the cone starts one pillar spacing past the lanes and opens to 22 m
            {"kind": "row", "start": [-_LANE_HALF_WIDTH_M, 15.5], "end": [-11.0, 30.0]},
            {"kind": "row", "start": [_LANE_HALF_WIDTH_M, 15.5], "end": [11.0, 30.0]},
        ],
    },
    "random_obstacles": {
        "description": "Pillars scattered at random (drawn from the seed) around a static "
        "target (paper Fig. 12C-D).",
        "duration_s": 30.0,
        "obstacles": [{"kind": "random", "count": 14, "area": [-14, 14, -14, 14]}],
    },
    "obstacle_course": {
        "description": "The target flies 22 m north through random pillars (drawn from the "
        "seed), some within the safe distance of its path; the pattern bends around each one "
        "it passes (paper Fig. 12C-D, with a moving target).",
        "duration_s": 55.0,
        "d0": 7.0,
        "start_spread_deg": 50.0,
        "target": {
            "behaviour": "waypoints",
            "position": [0.0, -8.0, 2.0],
            "start_hold_s": 10.0,
            "waypoints": [{"position": [0.0, 14.0, 2.0], "speed_mps": 0.6}],
        },
        "obstacles": [
            {
                "kind": "random",
                "count": 16,
                "area": [-7.0, 7.0, -6.0, 22.0],
                "path_clearance_m": 2.0,
            }
        ],
    },
    "realworld_replica": {
        "description": "The paper's outdoor test: 4 captors 15 m behind a target they cannot "
        "see at first, start at 10 s, 1 m/s, sensing latency.",
        "duration_s": 90.0,
        "d0": 15.0,
        "start_spread_deg": 30.0,
        "sensing_range_m": 12.0,
        "start_delay_s": 10.0,
        # H350-class captors at 1 m/s, image delay, drift and wind: the field profile
        "realism": "field",
    },
    "swarm10": {
        "description": "Ten captors entrap one static target (paper Fig. 14).",
        "duration_s": 30.0,
        "captors": 10,
        "start_spread_deg": 120.0,
        "safe_distance_m": 4.0,
    },
    "faults": {
        "description": "Six captors; two fail mid-run (one lands and stays visible, one "
        "vanishes); the rest still entrap.",
        "duration_s": 35.0,
        "captors": 6,
        "start_spread_deg": 90.0,
        "faults": [
            {"captor": 0, "time_s": 6.0, "mode": "land", "visible": True},
            {"captor": 3, "time_s": 10.0, "mode": "stop", "visible": False},
        ],
    },
    "escape": {
        "description": "An evasive target flees from the captors it sees towards the widest gap.",
        "duration_s": 40.0,
        "captors": 5,
        "start_spread_deg": 150.0,
        "target": {
            "behaviour": "evasive",
            "flee_radius_m": 7.0,
            "vehicle": {
                "max_speed_mps": 1.5,
                "max_accel_mps2": 3.0,
                "radius_m": 0.45,
                "size_m": 0.9,
            },
        },
    },
    "fast_escape": {
        "description": "The evasive target of escape, as fast and as agile as the captors "
        "(5 m/s, 6 m/s^2).",
        "duration_s": 40.0,
        "captors": 5,
        "start_spread_deg": 150.0,
        "target": {
            "behaviour": "evasive",
            "flee_radius_m": 7.0,
            "vehicle": {
                "max_speed_mps": 5.0,
                "max_accel_mps2": 6.0,
                "radius_m": 0.45,
                "size_m": 0.9,
            },
        },
    },
    "two_targets": {
        "description": "Two targets 30 m apart, four captors behind each; after 20 s they fly "
        "together until 5 m apart: two patterns, then one merged around both.",
        "duration_s": 65.0,
        "captors": 8,
        "targets": [
            {
                "behaviour": "waypoints",
                "position": [-15.0, 0.0, 2.0],
                "start_hold_s": 20.0,
                "waypoints": [{"position": [-2.5, 0.0, 2.0], "speed_mps": 0.5}],
            },
            {
                "behaviour": "waypoints",
                "position": [15.0, 0.0, 2.0],
                "start_hold_s": 20.0,
                "waypoints": [{"position": [2.5, 0.0, 2.0], "speed_mps": 0.5}],
            },
        ],
    },
}


def scenario_names() -> list[str]:
    """Names of the built-in scenarios, in registry order."""
    return list(_BUILTIN)


def validate_scenario(data: dict[str, Any], where: str) -> ScenarioSpec:
    """Validate a scenario dict; errors name ``where`` and the offending field."""
    try:
        return ScenarioSpec.model_validate(data)
    except ValidationError as err:
        raise ScenarioError(f"{where}: {first_validation_error(err, 'scenario')}") from None


def builtin_scenario(name: str) -> ScenarioSpec:
    """The built-in scenario ``name``; unknown names list the known ones."""
    if name not in _BUILTIN:
        raise ScenarioError(f"unknown scenario {name!r}; known: {', '.join(_BUILTIN)}")
    return validate_scenario({"name": name, **_BUILTIN[name]}, f"built-in scenario {name!r}")


def _deep_merge(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for key, value in over.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = _deep_merge(out[key], value)
        else:
            out[key] = value
    return out


class _UniqueKeyLoader(yaml.SafeLoader):
    """PyYAML's safe loader, refusing a key given twice in one mapping (as TOML does; PyYAML
    would silently keep the last value). Keys merged in with ``<<`` may still be overridden."""

    def construct_mapping(self, node: yaml.Node, deep: bool = False) -> dict[Any, Any]:
        if isinstance(node, yaml.MappingNode):
            seen: dict[Any, yaml.Node] = {}
            for key_node, _ in node.value:
                if key_node.tag == "tag:yaml.org,2002:merge":
                    continue
                key = self.construct_object(key_node, deep=True)
                try:
                    first = seen.get(key)
                except TypeError:  # an unhashable key: PyYAML reports it itself
                    continue
                if first is not None:
                    raise yaml.constructor.ConstructorError(
                        None,
                        None,
                        f"duplicate key {key!r} (line {key_node.start_mark.line + 1}; first at "
                        f"line {first.start_mark.line + 1})",
                        key_node.start_mark,
                    )
                seen[key] = key_node
        return super().construct_mapping(node, deep=deep)


def _parse_text(text: str, suffix: str) -> Any:
    """TOML or YAML text as data; an empty file (or one of comments only) is an empty table
    in both."""
    if suffix == ".toml":
        return tomllib.loads(text)
    data = yaml.load(text, Loader=_UniqueKeyLoader)  # a SafeLoader: no arbitrary objects
    return {} if data is None else data


def load_scenario_file(path: str | Path) -> ScenarioSpec:
    """Read a user scenario from TOML (``.toml``) or YAML (``.yaml``/``.yml``), UTF-8 text.

    Both formats read the same: a key given twice is refused, and an empty file is a scenario
    of default values (named after the file).

    ``base`` names a built-in scenario whose values the file's override (deep-merged). The
    scenario is named ``name`` if the file sets it, else after the file's stem (never after the
    base: its results must not land in the built-in scenario's folders).
    """
    path = Path(path)
    where = f"scenario file {str(path)!r}"
    if not path.is_file():
        raise ScenarioError(f"{where} does not exist or is not a file")
    suffix = path.suffix.lower()
    if suffix not in (".toml", ".yaml", ".yml"):
        raise ScenarioError(f"{where}: unknown extension {suffix!r}; use .toml, .yaml or .yml")
    try:
        text = path.read_bytes().decode("utf-8-sig")
    except UnicodeDecodeError as err:
        raise ScenarioError(
            f"{where} is not UTF-8 text ({err.reason} at byte {err.start}); save it as UTF-8"
        ) from None
    except OSError as err:
        raise ScenarioError(f"{where} cannot be read: {err.strerror or err}") from None
    try:
        data = _parse_text(text, suffix)
    except yaml.constructor.ConstructorError as err:
        detail = err.problem or str(err).splitlines()[0]
        raise ScenarioError(f"{where} is not valid {suffix[1:]}: {detail}") from None
    except (tomllib.TOMLDecodeError, yaml.YAMLError) as err:
        detail = str(err).splitlines()[0] if str(err) else type(err).__name__
        raise ScenarioError(f"{where} is not valid {suffix[1:]}: {detail}") from None
    if not isinstance(data, dict):
        raise ScenarioError(f"{where} must hold a table of settings")
    base = data.pop("base", None)
    if base is not None:
        if not isinstance(base, str):
            raise ScenarioError(
                f"{where}: base must be the name of a built-in scenario, got "
                f"{type(base).__name__} {base!r}; known: {', '.join(_BUILTIN)}"
            )
        if base not in _BUILTIN:
            raise ScenarioError(f"{where}: unknown base {base!r}; known: {', '.join(_BUILTIN)}")
        data = _deep_merge(_BUILTIN[base], data)
    if "name" not in data:
        problem = name_problem(path.stem)
        if problem is not None:
            raise ScenarioError(
                f"{where}: the file name gives the scenario name, but {problem}; rename the "
                "file or set name in it"
            )
        data["name"] = path.stem
    return validate_scenario(data, where)


class _FileDumper(yaml.SafeDumper):
    """Lists of numbers on one line (``position: [0.0, 0.0, 2.0]``), as a person writes them."""


def _represent_list(dumper: yaml.SafeDumper, data: list) -> yaml.Node:
    flow = all(isinstance(v, int | float | str | bool) or v is None for v in data)
    return dumper.represent_sequence("tag:yaml.org,2002:seq", data, flow_style=flow)


_FileDumper.add_representer(list, _represent_list)


def scenario_file_text(spec: ScenarioSpec) -> str:
    """Every setting of ``spec`` as the text of a YAML scenario file (``vgswarm scenarios
    --show``). It leaves out ``name``: saved as ``FILE.yaml``, the scenario is named ``FILE``,
    so that its results do not land in the built-in scenario's folders."""
    data = spec.model_dump(mode="json")
    data.pop("name")
    head = (
        f"# Every setting of the built-in scenario {spec.name!r} (docs/scenarios.md describes "
        "each key).\n# Save as FILE.yaml, edit, run: vgswarm run --scenario-file FILE.yaml\n"
    )
    body = yaml.dump(data, Dumper=_FileDumper, sort_keys=False, allow_unicode=True, width=96)
    return head + body


def settable_keys(model: type[BaseModel] = ScenarioSpec, prefix: str = "") -> list[str]:
    """Every dotted key ``--set`` accepts: every field, and the fields of nested settings
    (optional ones included)."""
    keys: list[str] = []
    for name, field in model.model_fields.items():
        keys.append(f"{prefix}{name}")
        nested = _nested_model(field.annotation)
        if nested is not None:
            keys.extend(settable_keys(nested, f"{prefix}{name}."))
    return keys


def _nested_model(annotation: Any) -> type[BaseModel] | None:
    """The settings model of a field typed ``Model`` or ``Model | None``, else None."""
    options = typing.get_args(annotation) if typing.get_origin(annotation) in _UNIONS else ()
    for option in (annotation, *options):
        if isinstance(option, type) and issubclass(option, BaseModel):
            return option
    return None


_UNIONS = (typing.Union, types.UnionType)


def _parse_value(text: str) -> Any:
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        return text


def apply_overrides(spec: ScenarioSpec, overrides: list[str] | dict[str, Any]) -> ScenarioSpec:
    """Apply ``KEY=VALUE`` overrides (values parsed as JSON where possible, else strings)."""
    if isinstance(overrides, dict):
        items = list(overrides.items())
    else:
        items = []
        for item in overrides:
            key, sep, value = item.partition("=")
            if not sep or not key.strip():
                raise ScenarioError(f"--set expects KEY=VALUE, got {item!r}")
            items.append((key.strip(), _parse_value(value.strip())))
    valid = settable_keys()
    where = f"scenario {spec.name!r} with overrides"
    for key, value in items:
        if key not in valid:
            raise ScenarioError(f"unknown scenario key {key!r}; valid keys: {', '.join(valid)}")
        # one at a time, each validated: a later key may reach into what an earlier one set
        # (an airframe preset, then one of its values)
        data = spec.model_dump(mode="json")
        if key == "realism":
            data = _without_profile(data, spec)
        node = data
        *parents, leaf = key.split(".")
        for depth, part in enumerate(parents):
            if node.get(part) is None:
                whole = ".".join(parents[: depth + 1])
                raise ScenarioError(
                    f"cannot set {key!r}: {whole!r} is not set in scenario {spec.name!r}; "
                    f"set {whole!r} first (for an airframe, a preset name)"
                )
            node = node[part]
        node[leaf] = value
        spec = validate_scenario(data, where)
    return spec


def _without_profile(data: dict[str, Any], spec: ScenarioSpec) -> dict[str, Any]:
    """``data`` without the parts that ``spec``'s realism profile gave it (those equal to what
    the profile alone resolves them to), so that another profile fills them; parts the
    scenario set to other values stay."""
    reference = ScenarioSpec(name=spec.name, realism=spec.realism).model_dump(mode="json")
    for path in profile_paths():
        first, *rest = path.split(".")
        listed = f"{first}s" if rest and isinstance(data.get(f"{first}s"), list) else None
        # a list that stands for the setting (``targets`` for ``target``): each entry
        for node in data[listed] if listed else [data]:
            _drop_if_same(node, reference[first] if listed else reference,
                          rest if listed else [first, *rest])  # fmt: skip
    return data


def _drop_if_same(node: dict[str, Any], ref: dict[str, Any], path: list[str]) -> None:
    """Remove ``path`` from ``node`` where it holds what it holds in ``ref``."""
    *parents, leaf = path
    for part in parents:
        node, ref = node[part], ref[part]
    if node.get(leaf) == ref.get(leaf):
        node.pop(leaf, None)


def resolve_scenario(
    name: str | None = None, file: str | Path | None = None, overrides: list[str] | None = None
) -> ScenarioSpec:
    """The scenario a run uses: built-in ``name`` or a ``file``, then the overrides."""
    if (name is None) == (file is None):
        raise ScenarioError("give exactly one of a scenario name or a scenario file")
    spec = load_scenario_file(file) if file is not None else builtin_scenario(name)
    return apply_overrides(spec, overrides or []) if overrides else spec


# ----------------------------------------------------------------------------- initial layout


@dataclass(frozen=True, slots=True)
class InitialLayout:
    """Where everything starts, drawn from the seed."""

    captor_position: np.ndarray  # (n, 3)
    captor_yaw: np.ndarray  # (n,)
    target_position: np.ndarray  # (m, 3), one row per target
    target_yaw: np.ndarray  # (m,)
    obstacles: np.ndarray  # (k, 4) [x, y, radius, height]


def row_pillars(row: PillarRow) -> np.ndarray:
    """Pillars ``(k, 4)`` [x, y, radius, height] along one row."""
    start, end = np.asarray(row.start), np.asarray(row.end)
    length = float(np.linalg.norm(end - start))
    count = int(np.floor(length / row.spacing_m)) + 1
    frac = np.linspace(0.0, 1.0, count) if count > 1 else np.zeros(1)
    xy = start + frac[:, None] * (end - start)
    return np.column_stack([xy, np.full(count, row.radius_m), np.full(count, row.height_m)])


def target_paths(spec: ScenarioSpec) -> list[np.ndarray]:
    """Each target's planned flight path ``(m, 2)``: its start, then its waypoints in order."""
    return [
        np.asarray(
            [target.position[:2], *(wp.position[:2] for wp in target.waypoints)], dtype=float
        ).reshape(-1, 2)
        for target in spec.all_targets
    ]


def distance_to_path(xy: np.ndarray, path: np.ndarray) -> float:
    """Distance from ``xy`` (2,) to the polyline ``path`` (m, 2) (its one point if m == 1)."""
    if len(path) == 1:
        return float(np.linalg.norm(xy - path[0]))
    start, leg = path[:-1], np.diff(path, axis=0)
    length2 = np.maximum(np.einsum("ij,ij->i", leg, leg), 1e-12)
    frac = np.clip(np.einsum("ij,ij->i", xy - start, leg) / length2, 0.0, 1.0)
    return float(np.min(np.linalg.norm(start + frac[:, None] * leg - xy, axis=1)))


def _random_pillars(
    layout: RandomPillars,
    keep_clear: np.ndarray,
    placed: np.ndarray,
    rng: np.random.Generator,
    paths: list[np.ndarray],
) -> np.ndarray:
    xmin, xmax, ymin, ymax = layout.area
    pillars: list[np.ndarray] = []
    existing = placed.copy()
    attempts = 0
    while len(pillars) < layout.count:
        attempts += 1
        if attempts > 200 * max(layout.count, 1):
            path_note = (
                f", path_clearance_m={layout.path_clearance_m}"
                if layout.path_clearance_m is not None
                else ""
            )
            raise ScenarioError(
                f"could not place {layout.count} random pillars in area {layout.area} with "
                f"min_gap_m={layout.min_gap_m} and clearance_m={layout.clearance_m}"
                f"{path_note}; lower count or gaps, or enlarge the area"
            )
        xy = np.array([rng.uniform(xmin, xmax), rng.uniform(ymin, ymax)])
        radius = rng.uniform(*layout.radius_range_m)
        if len(keep_clear) and np.min(np.linalg.norm(keep_clear - xy, axis=1)) < (
            layout.clearance_m + radius
        ):
            continue
        if (
            layout.path_clearance_m is not None
            and min(distance_to_path(xy, path) for path in paths) < layout.path_clearance_m + radius
        ):
            continue
        if len(existing):
            gaps = np.linalg.norm(existing[:, :2] - xy, axis=1) - existing[:, 2] - radius
            if np.min(gaps) < layout.min_gap_m:
                continue
        pillar = np.array([xy[0], xy[1], radius, layout.height_m])
        pillars.append(pillar)
        existing = np.vstack([existing, pillar])
    return np.array(pillars).reshape(-1, 4)


def _captor_starts(
    spec: ScenarioSpec, target_xy: np.ndarray, rng: np.random.Generator, count: int
) -> tuple[np.ndarray, np.ndarray]:
    """Start positions and yaws of ``count`` captors: on an arc of ``start_spread_deg`` around
    ``start_bearing_deg`` at average distance ``d0`` from ``target_xy``, one bearing slot each.

    First, up to 200 draws of every captor at once, bearings jittered by up to 0.35 of a slot,
    each draw kept only if every pair is ``start_min_separation_m`` apart. Where that fails
    (hundreds of captors on a tight arc), :func:`_spaced_starts` places them so that the
    separation holds by construction. Layouts that the first way finds are unchanged by the
    second, so seeds keep their layouts.
    """
    n = count
    spread = np.deg2rad(spec.start_spread_deg)
    centre = np.deg2rad(spec.start_bearing_deg)
    for _ in range(200):
        if n == 1 or spread == 0.0:
            bearings = np.full(n, centre)
        else:
            slot = spread / n
            bearings = centre - spread / 2 + slot * (np.arange(n) + 0.5)
            bearings = bearings + rng.uniform(-0.35, 0.35, n) * slot
        dist = spec.d0 + rng.uniform(-spec.start_jitter_m, spec.start_jitter_m, n)
        dist = dist - dist.mean() + spec.d0  # the average initial distance is exactly d0
        xy = target_xy + dist[:, None] * np.column_stack([np.cos(bearings), np.sin(bearings)])
        closest = min_pairwise_distance(xy[None], np.ones((1, n), dtype=bool))
        if np.all(dist > spec.safe_distance_m * 0.5) and closest >= spec.start_min_separation_m:
            return _with_altitude_and_yaw(spec, xy, target_xy, rng)
    xy = _spaced_starts(spec, target_xy, rng, n)
    return _with_altitude_and_yaw(spec, xy, target_xy, rng)


def _with_altitude_and_yaw(
    spec: ScenarioSpec, xy: np.ndarray, target_xy: np.ndarray, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    n = len(xy)
    z = spec.altitude_m + rng.uniform(-spec.altitude_jitter_m, spec.altitude_jitter_m, n)
    to_target = target_xy - xy
    yaw = np.arctan2(to_target[:, 1], to_target[:, 0])
    return np.column_stack([xy, z]), yaw


def _arc_gap(separation: float, radius: float) -> float:
    """The bearing difference (rad) at which two points at ``radius`` or farther from the
    centre are at least ``separation`` apart."""
    return 2.0 * float(np.arcsin(min(1.0, separation / (2.0 * radius))))


def _spaced_starts(
    spec: ScenarioSpec, target_xy: np.ndarray, rng: np.random.Generator, count: int
) -> np.ndarray:
    """Captors whose separation holds by construction: distances jittered as usual, and each
    bearing jittered within its own slot, by at most what keeps neighbours ``g`` apart, where
    ``g`` is the bearing gap that gives ``start_min_separation_m`` at the smallest distance
    (two points at least ``r`` from the centre and ``g`` apart in bearing are at least
    ``2 r sin(g / 2)`` apart). ScenarioError, saying what would fit, where even evenly spaced
    bearings are too close."""
    n = count
    spread = np.deg2rad(spec.start_spread_deg)
    centre = np.deg2rad(spec.start_bearing_deg)
    sep = spec.start_min_separation_m
    jitter = spec.start_jitter_m
    # the smallest distance recentring can give: one captor at -jitter, shifted by up to jitter
    nearest = spec.d0 - 2.0 * jitter * (n - 1) / n if n > 1 else spec.d0
    # n equal slots; on a full circle the two ends' slots are neighbours too, as wide
    slots = spread / n
    need = _arc_gap(sep, nearest) if nearest > sep / 2 else np.inf
    if n > 1 and (spread == 0.0 or slots < need or nearest <= spec.safe_distance_m * 0.5):
        raise ScenarioError(_placement_advice(spec, nearest, n))
    dist = spec.d0 + rng.uniform(-jitter, jitter, n)
    dist = dist - dist.mean() + spec.d0
    if n == 1:
        bearings = np.full(1, centre)
    else:
        # each captor stays within +-amp of its slot's centre: neighbours >= slots - 2 amp
        amp = min(0.35 * slots, max(0.0, (slots - need) / 2.0))
        bearings = centre - spread / 2 + (spread / n) * (np.arange(n) + 0.5)
        bearings = bearings + rng.uniform(-1.0, 1.0, n) * amp
    return target_xy + dist[:, None] * np.column_stack([np.cos(bearings), np.sin(bearings)])


def _placement_advice(spec: ScenarioSpec, nearest: float, count: int) -> str:
    """Why ``count`` captors (those around one target) cannot be placed, and the d0, spread or
    count that would fit."""
    n = count
    sep = spec.start_min_separation_m
    margin = spec.d0 - nearest  # how much nearer than d0 the distance jitter may bring one
    spread = np.deg2rad(spec.start_spread_deg)
    slot = spread / n
    fits = []
    if spread > 0:
        # the nearest captor must sit where one slot of bearing spans the separation
        radius = sep / (2.0 * np.sin(min(np.pi / 2, slot / 2.0)))
        d0_needed = max(radius, spec.safe_distance_m * 0.5) + margin
        fits.append(f"d0 >= {np.ceil(d0_needed * 10) / 10:g} m")
    if nearest > max(sep / 2, spec.safe_distance_m * 0.5):
        per = _arc_gap(sep, nearest)
        spread_needed = float(np.degrees(per * n))
        if spread_needed <= 360.0 and spread_needed > spec.start_spread_deg:
            fits.append(f"start_spread_deg >= {np.ceil(spread_needed):g}")
        count = max(1, int(np.floor(spread / per + 1e-9)))
        fits.append(f"at most {count} captor{'s' if count > 1 else ''}")
    return (
        f"cannot place {n} captors at average distance d0={spec.d0:g} m within a "
        f"{spec.start_spread_deg:g} deg spread keeping {sep:g} m apart: that leaves "
        f"{spec.d0 * slot:.2f} m of arc each at d0, and the nearest start distance is "
        f"{nearest:.2f} m (start_jitter_m={spec.start_jitter_m:g}); what would fit: "
        + ", or ".join(fits)
    )


def start_overlaps(
    position: np.ndarray, radius: np.ndarray, obstacles: np.ndarray, n_captors: int
) -> list[str]:
    """Bodies that start touching a pillar (they would collide at once), one line each."""
    problems = []
    for i, (p, r) in enumerate(zip(position, radius, strict=True)):
        if len(obstacles) == 0:
            break
        gap = np.hypot(*(obstacles[:, :2] - p[:2]).T) - obstacles[:, 2] - r
        hit = np.flatnonzero((gap < 0.0) & (p[2] - r < obstacles[:, 3]))
        if len(hit):
            j = int(hit[np.argmin(gap[hit])])
            x, y, pr = obstacles[j, :3]
            if i < n_captors:
                body = f"captor {i}"
            else:
                many = len(position) - n_captors > 1
                body = f"target {i - n_captors}" if many else "the target"
            problems.append(
                f"{body} starts inside the pillar at ({x:g}, {y:g}) m of radius {pr:g} m"
            )
    return problems


def captor_blocks(spec: ScenarioSpec) -> list[int]:
    """How many captors start around each target (``start_around``), in target order: the
    captors in consecutive blocks, captor 0 first."""
    m = len(spec.all_targets)
    if m == 1 or spec.start_around == "first":
        return [spec.captors] + [0] * (m - 1)
    base, extra = divmod(spec.captors, m)
    return [base + (j < extra) for j in range(m)]


def _all_captor_starts(
    spec: ScenarioSpec, target_pos: np.ndarray, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """Every captor's start position and yaw, block by block (:func:`captor_blocks`); with one
    target, the draws of :func:`_captor_starts` alone (seeds keep their layouts)."""
    blocks = [(j, count) for j, count in enumerate(captor_blocks(spec)) if count]
    starts = [_captor_starts(spec, target_pos[j, :2], rng, count) for j, count in blocks]
    position = np.vstack([p for p, _ in starts])
    yaw = np.concatenate([y for _, y in starts])
    if len(blocks) > 1:
        # blocks drawn apart may still meet each other's targets or captors
        closest = min_pairwise_distance(position[None], np.ones((1, len(position)), dtype=bool))
        to_target = np.linalg.norm(position[:, None, :2] - target_pos[None, :, :2], axis=-1)
        if closest < spec.start_min_separation_m or to_target.min() <= spec.safe_distance_m * 0.5:
            raise ScenarioError(
                f"scenario {spec.name!r}: the captors that start around different targets come "
                f"too close (closest pair {closest:.2f} m apart, closest to a target "
                f"{to_target.min():.2f} m): start the targets farther apart, or set "
                "start_around to first"
            )
    return position, yaw


def build_layout(spec: ScenarioSpec, rng: np.random.Generator) -> InitialLayout:
    """Draw the initial layout of ``spec`` from ``rng`` (deterministic for a given seed)."""
    targets = spec.all_targets
    target_pos = np.array([t.position for t in targets], dtype=float)
    captor_pos, captor_yaw = _all_captor_starts(spec, target_pos, rng)
    fixed = [np.empty((0, 4))]
    for layout in spec.obstacles:
        if isinstance(layout, Pillar):
            fixed.append(np.array([[*layout.position, layout.radius_m, layout.height_m]]))
        elif isinstance(layout, PillarRow):
            fixed.append(row_pillars(layout))
    obstacles = np.vstack(fixed)
    # placed pillars and rows first, checked before the random ones (which keep clear)
    radius = np.array([spec.captor.radius_m] * spec.captors + [t.vehicle.radius_m for t in targets])
    overlaps = start_overlaps(np.vstack([captor_pos, target_pos]), radius, obstacles, spec.captors)
    if overlaps:
        more = f" (and {len(overlaps) - 1} more)" if len(overlaps) > 1 else ""
        raise ScenarioError(
            f"scenario {spec.name!r}: {overlaps[0]}{more}; it would collide at once: move the "
            "obstacle, or the start (target.position, d0, start_bearing_deg, start_spread_deg)"
        )
    keep_clear = np.vstack([target_pos[:, :2], captor_pos[:, :2]])
    for layout in spec.obstacles:
        if isinstance(layout, RandomPillars):
            pillars = _random_pillars(layout, keep_clear, obstacles, rng, target_paths(spec))
            obstacles = np.vstack([obstacles, pillars])
    return InitialLayout(
        captor_position=captor_pos,
        captor_yaw=captor_yaw,
        target_position=target_pos,
        target_yaw=np.deg2rad([t.heading_deg for t in targets]),
        obstacles=obstacles,
    )
