"""Realism profiles and their parts: what each profile resolves to, what a scenario or --set
keeps for itself, the wind model's statistics and the own-state sensors."""

import numpy as np
import pytest

from vgswarm.config import OwnStateSpec, ScenarioSpec, WindSpec
from vgswarm.errors import ScenarioError
from vgswarm.realism import REALISM_PROFILES
from vgswarm.sim.airframes import PRESETS
from vgswarm.sim.own_state import OwnStateSensors
from vgswarm.sim.scenarios import apply_overrides, builtin_scenario, validate_scenario
from vgswarm.sim.wind import WindField, dryden_filters


def test_profiles_set_the_same_parts():
    parts = {frozenset(p) for p in REALISM_PROFILES.values()} | {
        frozenset(REALISM_PROFILES["ideal"])
    }
    assert (
        len({frozenset(p) - {"captor.max_speed_mps", "captor.max_accel_mps2"} for p in parts}) == 1
    )


def test_ideal_is_the_point_model_in_still_air():
    spec = ScenarioSpec(name="x", realism="ideal")
    assert spec.captor.airframe is None and spec.target.vehicle.airframe is None
    assert spec.latency_s == 0.0 and spec.wind == WindSpec() and spec.own_state == OwnStateSpec()


def test_airsim_resolves_its_parts_and_keeps_the_targets_own_limits():
    spec = validate_scenario({"name": "x", "realism": "airsim"}, "test")
    assert spec.captor.airframe.name == "airsim_quad"
    assert spec.captor.airframe.mass_kg == PRESETS["airsim_quad"]["mass_kg"]
    assert spec.target.vehicle.airframe.name == "dual_rotor"
    assert spec.target.vehicle.max_speed_mps == 3.0  # the target's default, not a captor's
    assert spec.latency_s == 0.1 and spec.own_state.velocity_noise_mps > 0


def test_a_scenario_setting_wins_over_the_profile():
    spec = validate_scenario(
        {"name": "x", "realism": "field", "latency_s": 0.05, "captor": {"max_speed_mps": 2.5}},
        "test",
    )
    assert spec.latency_s == 0.05 and spec.captor.max_speed_mps == 2.5
    assert spec.captor.airframe.name == "h350" and spec.wind.turbulence == "light"


def test_switching_profile_with_set_keeps_what_was_customised():
    spec = apply_overrides(builtin_scenario("open"), {"realism": "airsim", "latency_s": 0.2})
    switched = apply_overrides(spec, {"realism": "field"})
    assert switched.captor.airframe.name == "h350"
    assert switched.latency_s == 0.2  # customised: stays
    assert switched.captor.max_speed_mps == 1.0  # the field profile's
    back = apply_overrides(switched, {"realism": "ideal"})
    assert back.captor.airframe is None and back.wind == WindSpec()


def test_the_resolved_spec_round_trips():
    spec = apply_overrides(builtin_scenario("open"), {"realism": "field"})
    again = ScenarioSpec.model_validate(spec.model_dump(mode="json"))
    assert again == spec


def test_airframe_errors_are_clear():
    with pytest.raises(ScenarioError, match=r"unknown airframe preset 'nope'.*h350"):
        apply_overrides(builtin_scenario("open"), {"captor.airframe": "nope"})
    with pytest.raises(ScenarioError, match=r"'captor\.airframe' is not set"):
        apply_overrides(builtin_scenario("open"), {"realism": "ideal",
                                                    "captor.airframe.mass_kg": 2.0})  # fmt: skip
    with pytest.raises(ScenarioError, match=r"thrust-to-weight ratio of 0\.4"):
        apply_overrides(
            builtin_scenario("open"), {"captor.airframe": "h350", "captor.airframe.mass_kg": 9.0}
        )
    heavier = apply_overrides(
        builtin_scenario("open"), {"captor.airframe": "h350", "captor.airframe.mass_kg": 2.0}
    )
    assert heavier.captor.airframe.mass_kg == 2.0


@pytest.mark.parametrize("level", ["light", "moderate"])
def test_dryden_turbulence_has_its_intensity(level):
    dt, steps = 0.01, 60_000
    field = WindField(WindSpec(turbulence=level), 20, dt, 2.0, np.random.default_rng(1))
    air = np.concatenate([field.next(1000) for _ in range(steps // 1000)])
    h = 10.0  # feet: the model's floor, below 2 m
    sigma_w = 0.1 * {"light": 15, "moderate": 30}[level] * 0.514444
    sigma_u = sigma_w / (0.177 + 0.000823 * h) ** 0.4
    std = air.reshape(-1, 3).std(axis=0)
    np.testing.assert_allclose(std, [sigma_u, sigma_u, sigma_w], rtol=0.08)
    assert abs(air.reshape(-1, 3).mean(axis=0)).max() < 0.1 * sigma_u


def test_dryden_filters_are_low_pass():
    (num_u, den_u), *_ = dryden_filters("light", 2.0, 3.0)
    assert len(den_u) == 2 and den_u[-1] == 1.0 and num_u[0] > 0


def test_steady_wind_and_a_gust():
    spec = WindSpec(
        steady_mps=(2.0, 0.0, 0.0),
        gusts=({"start_s": 1.0, "duration_s": 2.0, "velocity_mps": (0, 3.0, 0)},),
    )
    field = WindField(spec, 2, 0.01, 2.0, np.random.default_rng(0))
    air = field.next(400)
    assert np.all(air[:, :, 0] == 2.0)
    assert air[:100, :, 1].max() == 0.0 and air[300:, :, 1].max() == 0.0
    assert air[200, 0, 1] == pytest.approx(3.0)


def test_wind_is_the_same_for_the_same_seed_and_still_air_draws_nothing():
    a = WindField(WindSpec(turbulence="light"), 3, 0.01, 2.0, np.random.default_rng(5))
    b = WindField(WindSpec(turbulence="light"), 3, 0.01, 2.0, np.random.default_rng(5))
    assert np.array_equal(np.concatenate([a.next(5), a.next(5)]), b.next(10))
    rng = np.random.default_rng(5)
    WindField(WindSpec(), 3, 0.01, 2.0, rng).next(10)
    assert rng.random() == np.random.default_rng(5).random()


def test_exact_own_state_is_the_truth_and_draws_nothing():
    rng = np.random.default_rng(3)
    sensors = OwnStateSensors(OwnStateSpec(), 2, rng)
    v, w, h, a = np.ones((2, 3)), np.zeros(2), np.full(2, 2.0), np.full((2, 2), 0.1)
    assert sensors.read(v, w, h, a, 0.05) == (v, w, h, a)
    assert rng.random() == np.random.default_rng(3).random()


def test_odometry_bias_walks_and_altimeter_bias_holds():
    spec = OwnStateSpec(velocity_bias_walk_mps=0.1, altitude_bias_m=0.5)
    sensors = OwnStateSensors(spec, 4000, np.random.default_rng(0))
    for _ in range(100):  # 5 s
        v, _, h, a = sensors.read(
            np.zeros((4000, 3)), np.zeros(4000), np.full(4000, 2.0), np.zeros((4000, 2)), 0.05
        )
    assert v.std() == pytest.approx(0.1 * np.sqrt(5.0), rel=0.05)
    assert (h - 2.0).std() == pytest.approx(0.5, rel=0.05)
    assert not a.any()  # no AHRS error asked for


def test_ahrs_bias_holds_and_noise_is_white():
    spec = OwnStateSpec(attitude_bias_deg=1.0, attitude_noise_deg=0.2)
    sensors = OwnStateSensors(spec, 4000, np.random.default_rng(1))
    tilt = np.full((4000, 2), 0.3)
    reads = [sensors.read(np.zeros((4000, 3)), np.zeros(4000), np.zeros(4000), tilt, 0.05)[3]
             for _ in range(2)]  # fmt: skip
    error = np.rad2deg(reads[0] - tilt)
    assert error.std() == pytest.approx(np.hypot(1.0, 0.2), rel=0.05)
    # the bias is the same in both readings: their difference is the noise alone
    assert np.rad2deg(reads[1] - reads[0]).std() == pytest.approx(0.2 * np.sqrt(2), rel=0.05)
