"""Names a user can pass as ``--controller`` and ``--perception``, and how to build them."""

from __future__ import annotations

from collections.abc import Callable

from vgswarm.compiled import check_threads
from vgswarm.config import ScenarioSpec
from vgswarm.errors import ConfigError, first_validation_error
from vgswarm.interface import Controller
from vgswarm.sim.engine import Sensor


def _baseline(threads: int = 1) -> Controller:
    from vgswarm.baseline import BaselineController

    return BaselineController()  # a few NumPy calls a tick: nothing to compile


def _vgrn(threads: int = 1) -> Controller:
    from vgswarm.agent import VgrnController

    return VgrnController(threads=threads)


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


CONTROLLERS: dict[str, Callable[..., Controller]] = {"vgrn": _vgrn, "baseline": _baseline}
SENSORS: dict[str, Callable[..., Sensor]] = {
    "vision": _vision,
    "oracle": _oracle,
    "rendered": _rendered,
}
DEFAULT_CONTROLLER = "vgrn"
DEFAULT_PERCEPTION = "vision"


def make_controller(name: str, threads: int = 1) -> Controller:
    """The controller ``name``; ``threads`` is how many threads share its tick (the same
    result for any number)."""
    if name not in CONTROLLERS:
        raise ConfigError(f"unknown controller {name!r}; known: {', '.join(CONTROLLERS)}")
    return CONTROLLERS[name](check_threads(threads))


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
