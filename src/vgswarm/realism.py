"""Realism profiles: how real the simulated world is, one scenario key (``realism``).

Each profile sets the same parts of a scenario: the captors' and the target's airframes (none:
the ideal point model), the captors' velocity response and limits where the profile has its
own, the wind, the captors' own-state sensors and the sensing-to-actuation latency. A part the
scenario sets itself wins; anything else comes from the profile, and the resolved values are
what a run records in ``config.json``.

- ``ideal``: a point that follows its velocity command with a first-order lag, exact own
  state, still air, no latency (kept for ablations and for the paper's idealised reading).
- ``airsim``: the paper's simulation: AirSim's default quadrotor flown by its velocity mode,
  a small twin-rotor target, AirSim's simulated odometry and barometer, still air, and an
  image pipeline's delay.
- ``field``: the paper's real flights: H350-class captors at 1 m/s, a Matrice 200-class
  target, odometry that drifts, a barometer with bias, light wind and a large image delay.

The numbers and where they come from: ``docs/realism.md``.
"""

from __future__ import annotations

from typing import Any

from pydantic import BaseModel

REALISM_PROFILES: dict[str, dict[str, Any]] = {
    "ideal": {
        "captor.airframe": None,
        "captor.tau_s": 0.15,
        "target.vehicle.airframe": None,
        "wind": {},
        "own_state": {},
        "latency_s": 0.0,
    },
    "airsim": {
        "captor.airframe": "airsim_quad",
        "captor.tau_s": 0.3,
        "target.vehicle.airframe": "dual_rotor",
        "wind": {},
        "own_state": {
            "velocity_noise_mps": 0.05,
            "velocity_bias_walk_mps": 0.01,
            "altitude_noise_m": 0.05,
            "altitude_bias_m": 0.1,
            "yaw_rate_noise_dps": 0.5,
            "yaw_rate_bias_dps": 0.1,
            "attitude_noise_deg": 0.1,
            "attitude_bias_deg": 0.2,
        },
        "latency_s": 0.1,
    },
    "field": {
        "captor.airframe": "h350",
        "captor.tau_s": 0.5,
        "captor.max_speed_mps": 1.0,
        "captor.max_accel_mps2": 2.0,
        "target.vehicle.airframe": "m200_v2",
        "wind": {"steady_mps": (1.5, 0.5, 0.0), "turbulence": "light"},
        "own_state": {
            "velocity_noise_mps": 0.1,
            "velocity_bias_walk_mps": 0.03,
            "altitude_noise_m": 0.1,
            "altitude_bias_m": 0.3,
            "yaw_rate_noise_dps": 1.0,
            "yaw_rate_bias_dps": 0.3,
            "attitude_noise_deg": 0.3,
            "attitude_bias_deg": 1.0,
        },
        "latency_s": 0.3,
    },
}
DEFAULT_REALISM = "airsim"


def with_profile(data: dict[str, Any], model: type[BaseModel]) -> dict[str, Any]:
    """``data`` (scenario fields for ``model``) with every part of its ``realism`` profile that
    it does not set itself filled in. Nested settings may be dicts or models; a part inside a
    nested setting the data leaves out starts from that setting's default."""
    name = data.get("realism", DEFAULT_REALISM)
    if name not in REALISM_PROFILES:
        return data  # validation names the field and the choices
    out = dict(data)
    for path, value in REALISM_PROFILES[name].items():
        parts = path.split(".")
        listed = _listed_field(out, model, parts[0])
        if listed is None:
            out = _fill(out, model, parts, value)
        else:
            # a list that stands for the field (``targets`` for ``target``): each entry
            item_model = model.model_fields[parts[0]].annotation
            out[listed] = [_fill(item, item_model, parts[1:], value) for item in out[listed]]
    return out


def _listed_field(data: dict[str, Any], model: type[BaseModel], key: str) -> str | None:
    """The key of a list that ``data`` gives instead of the single setting ``key`` (the
    plural, ``targets`` for ``target``), where the model has one and the data gives it."""
    plural = f"{key}s"
    if plural in model.model_fields and isinstance(data.get(plural), list | tuple):
        return plural
    return None


def _fill(node: Any, model: type[BaseModel], path: list[str], value: Any) -> dict[str, Any]:
    data = _as_dict(node)
    key, rest = path[0], path[1:]
    if not rest:
        data.setdefault(key, value)
        return data
    field = model.model_fields[key]
    child_model = field.annotation
    child = data[key] if key in data else field.get_default(call_default_factory=True)
    data[key] = _fill(child, child_model, rest, value)
    return data


def _as_dict(node: Any) -> dict[str, Any]:
    """The fields ``node`` sets: a model's explicitly set fields, or a dict's own."""
    if isinstance(node, BaseModel):
        return {k: getattr(node, k) for k in node.model_fields_set}
    return dict(node)


def profile_paths() -> list[str]:
    """The dotted scenario keys that any profile sets."""
    return list(dict.fromkeys(p for profile in REALISM_PROFILES.values() for p in profile))
