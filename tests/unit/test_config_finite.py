"""Perception settings refuse NaN and infinities, like scenarios do."""

import json
import math

import pytest

from vgswarm.errors import ConfigError
from vgswarm.perception.localmap import LocalMapConfig
from vgswarm.perception.ranging import RangingModel, RangingModelError
from vgswarm.perception.synthetic import DetectorNoise
from vgswarm.registry import make_sensor
from vgswarm.sim.scenarios import builtin_scenario


@pytest.mark.parametrize("value", [math.inf, -math.inf, math.nan])
def test_detector_noise_must_be_finite(value):
    with pytest.raises(ValueError, match="finite number"):
        DetectorNoise(edge_sigma_px=value)


def test_noise_override_error_is_a_config_error():
    spec = builtin_scenario("open")
    with pytest.raises(ConfigError, match="edge_sigma_px: Input should be a finite number"):
        make_sensor("vision", spec, noise={"edge_sigma_px": math.inf})


def test_local_map_settings_must_be_finite():
    with pytest.raises(ValueError, match="finite number"):
        LocalMapConfig(gate_abs_m=math.inf)
    with pytest.raises(ValueError, match="finite number"):
        LocalMapConfig(accel_sigma=(1.0, math.nan, 1.0))


def test_ranging_file_with_non_finite_coefficients(tmp_path):
    good = RangingModel.default()
    data = good.model_dump(mode="python")
    law = next(iter(data["classes"]["captor"]["laws"]))
    data["classes"]["captor"]["laws"][law]["alpha"] = math.inf
    path = tmp_path / "ranging.json"
    path.write_text(json.dumps(data))  # json writes bare Infinity and reads it back
    with pytest.raises(RangingModelError, match="finite number"):
        RangingModel.load(path)
    assert RangingModel.from_dict(good.model_dump(mode="python")) == good
