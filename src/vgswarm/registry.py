"""Names a user can pass as ``--controller`` and ``--perception``, and how to build them."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from vgswarm.compiled import check_threads
from vgswarm.config import ScenarioSpec
from vgswarm.errors import ConfigError, first_validation_error
from vgswarm.interface import Controller
from vgswarm.sim.engine import Sensor


def _baseline(threads: int = 1, params: dict[str, Any] | None = None) -> Controller:
    from vgswarm.baseline import BaselineController

    if params:
        raise ConfigError("controller parameters apply to the V-GRN controllers, not 'baseline'")
    return BaselineController()  # a few NumPy calls a tick: nothing to compile


def _vgrn_variant(name: str, paper: bool, safety_filter: bool) -> Callable[..., Controller]:
    """A V-GRN controller: ours, or the paper-literal one (every departure off, agent.Departures)
    with or without our safety filter; ``params`` are dotted overrides on top."""

    def build(threads: int = 1, params: dict[str, Any] | None = None) -> Controller:
        from dataclasses import replace

        from vgswarm.agent import PAPER_DEPARTURES, VgrnController, VgrnParams, override_params

        base = VgrnParams()
        if paper:
            base = replace(base, departures=replace(PAPER_DEPARTURES, safety_filter=safety_filter))
            # the paper's pattern is the level set however far it stretches
            base = override_params(base, {"pattern.max_stretch_m": float("inf")})
        return VgrnController(override_params(base, params or {}), threads=threads, name=name)

    return build


CONTROLLERS: dict[str, Callable[..., Controller]] = {
    "vgrn": _vgrn_variant("vgrn", paper=False, safety_filter=True),
    "vgrn_paper": _vgrn_variant("vgrn_paper", paper=True, safety_filter=False),
    "vgrn_paper_safety": _vgrn_variant("vgrn_paper_safety", paper=True, safety_filter=True),
    "baseline": _baseline,
}
"""``vgrn``: ours. ``vgrn_paper``: the paper's controller as written (neighbours inside M, the
cost the sum of M over the samples, no spreading, hazard, contour or safety terms).
``vgrn_paper_safety``: the same with our safety filter. ``baseline``: a geometric controller."""


def _oracle(
    spec: ScenarioSpec,
    ranging: str | None = None,
    noise: dict | None = None,
    threads: int = 1,
) -> Sensor:
    from vgswarm.perception.oracle import OracleSensor

    return OracleSensor(range_m=spec.sensing_range_m)


def _vision(
    spec: ScenarioSpec,
    ranging: str | None = None,
    noise: dict | None = None,
    camera_model: str | None = None,
    threads: int = 1,
) -> Sensor:
    from pydantic import ValidationError

    from vgswarm.perception.gate import RangeGatedSensor
    from vgswarm.perception.ranging import RangingModelError
    from vgswarm.perception.synthetic import DetectorNoise
    from vgswarm.perception.vision import VisionConfig, VisionSensor

    try:
        config = VisionConfig(
            ranging_path=ranging, **({"camera_model": camera_model} if camera_model else {})
        )
    except ValidationError as err:
        raise ConfigError(f"camera model {camera_model!r}: {first_validation_error(err)}") from None
    if noise:
        noise = dict(noise)
        profile = noise.pop("profile", None)  # a detector profile: ideal, cnn or a .json
        try:
            base = DetectorNoise.preset(str(profile)) if profile is not None else DetectorNoise()
        except ValueError as err:
            raise ConfigError(f"detector profile: {err}") from None
        try:
            config = config.with_noise(DetectorNoise(**{**base.model_dump(), **noise}))
        except ValidationError as err:
            raise ConfigError(f"detector noise {first_validation_error(err)}") from None
    try:
        sensor = VisionSensor(config, threads=threads)
    except (RangingModelError, OSError) as err:
        raise ConfigError(f"ranging file {ranging!r}: {err}") from None
    return RangeGatedSensor(sensor, spec.sensing_range_m)


def _rendered(
    spec: ScenarioSpec,
    ranging: str | None = None,
    noise: dict | None = None,
    threads: int = 1,
) -> Sensor:
    try:
        from vgswarm.perception.rendered import make_rendered_sensor
    except ImportError as err:
        raise ConfigError(
            f"--perception rendered needs the vision extra (pip install 'vgswarm[vision]'): {err}"
        ) from None
    if ranging is not None or noise:
        raise ConfigError("--ranging and detector noise apply to --perception vision")
    return make_rendered_sensor(spec)


SENSORS: dict[str, Callable[..., Sensor]] = {
    "vision": _vision,
    "oracle": _oracle,
    "rendered": _rendered,
}
DEFAULT_CONTROLLER = "vgrn"
DEFAULT_PERCEPTION = "vision"


def make_controller(
    name: str, threads: int = 1, params: dict[str, Any] | None = None
) -> Controller:
    """The controller ``name``; ``threads`` is how many threads share its tick (the same
    result for any number); ``params`` are dotted V-GRN parameter overrides
    (``{"field.target_length_m": 15, "departures.spreading": False}``, see
    :class:`vgswarm.agent.VgrnParams`)."""
    if name not in CONTROLLERS:
        raise ConfigError(f"unknown controller {name!r}; known: {', '.join(CONTROLLERS)}")
    return CONTROLLERS[name](check_threads(threads), params or None)


def make_sensor(
    name: str,
    spec: ScenarioSpec,
    ranging: str | None = None,
    noise: dict | None = None,
    camera_model: str | None = None,
    threads: int = 1,
) -> Sensor:
    """The sensor ``name`` for ``spec``.

    ``ranging`` is a calibration file and ``noise`` overrides fields of
    :class:`~vgswarm.perception.synthetic.DetectorNoise` (camera perception only; its key
    ``profile`` starts from a detector profile instead of the hand-set noise: ``ideal``,
    ``cnn`` or a profile ``.json``);
    ``camera_model`` picks the lens of ``vision`` perception (default: equidistant; shipped
    ranging coefficients exist for each lens, and a ``ranging`` file must match the lens);
    ``threads`` is how many threads share the vision chain's tick (the same result for any
    number).
    """
    threads = check_threads(threads)
    if name not in SENSORS:
        raise ConfigError(f"unknown perception {name!r}; known: {', '.join(SENSORS)}")
    if (ranging is not None or noise) and name == "oracle":
        raise ConfigError("--ranging and detector noise apply to camera perception, not the oracle")
    if camera_model is not None:
        if name != "vision":
            raise ConfigError(f"--camera-model applies to --perception vision, not {name!r}")
        return SENSORS[name](spec, ranging, noise, camera_model=camera_model, threads=threads)
    return SENSORS[name](spec, ranging, noise, threads=threads)
