"""Start layouts: large swarms are placed by construction, what fits is said when nothing does,
the layouts that sampling found before stay the same, and no body starts inside a pillar."""

import numpy as np
import pytest

from vgswarm.errors import ScenarioError
from vgswarm.metrics import min_pairwise_distance
from vgswarm.sim.scenarios import apply_overrides, build_layout, builtin_scenario, scenario_names


def _legacy_starts(spec, target_xy, rng, n=None):
    """The sampler every layout came from before captors were placed by construction: the
    reference that the layouts it could place must not change (``n`` captors, default all)."""
    n = spec.captors if n is None else n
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
        dist = dist - dist.mean() + spec.d0
        xy = target_xy + dist[:, None] * np.column_stack([np.cos(bearings), np.sin(bearings)])
        closest = min_pairwise_distance(xy[None], np.ones((1, n), dtype=bool))
        if np.all(dist > spec.safe_distance_m * 0.5) and closest >= spec.start_min_separation_m:
            z = spec.altitude_m + rng.uniform(-spec.altitude_jitter_m, spec.altitude_jitter_m, n)
            return np.column_stack([xy, z])
    return None


def _layout_rng(seed: int) -> np.random.Generator:
    # the stream the simulator draws layouts from (the first of four spawned from the seed)
    return np.random.default_rng(np.random.SeedSequence(seed).spawn(4)[0])


def _closest(xy: np.ndarray) -> float:
    return min_pairwise_distance(xy[None, :, :2], np.ones((1, len(xy)), dtype=bool))


def _one_target(name):
    return len(builtin_scenario(name).all_targets) == 1


@pytest.mark.parametrize("name", [n for n in scenario_names() if _one_target(n)])
def test_builtin_layouts_are_what_sampling_gave(name):
    spec = builtin_scenario(name)
    target = np.asarray(spec.target.position[:2])
    for seed in range(4):
        expected = _legacy_starts(spec, target, _layout_rng(seed))
        got = build_layout(spec, _layout_rng(seed)).captor_position
        np.testing.assert_array_equal(got, expected)


@pytest.mark.parametrize("name", [n for n in scenario_names() if not _one_target(n)])
def test_several_targets_each_get_their_block_of_captors(name):
    """start_around split: consecutive blocks, each drawn as one target's captors would be,
    one after the other from the same stream; first: all around the first target."""
    spec = builtin_scenario(name)
    m = len(spec.all_targets)
    for seed in range(3):
        rng = _layout_rng(seed)
        sizes = [len(block) for block in np.array_split(np.arange(spec.captors), m)]
        expected = np.vstack([
            _legacy_starts(spec, np.asarray(t.position[:2]), rng, size)
            for t, size in zip(spec.all_targets, sizes, strict=True)
        ])  # fmt: skip
        layout = build_layout(spec, _layout_rng(seed))
        np.testing.assert_array_equal(layout.captor_position, expected)
        assert layout.target_position.shape == (m, 3)
        first = apply_overrides(spec, {"start_around": "first"})
        around = build_layout(first, _layout_rng(seed)).captor_position
        dist = np.linalg.norm(around[:, :2] - np.asarray(spec.all_targets[0].position[:2]), axis=1)
        assert np.allclose(dist.mean(), spec.d0)


def test_larger_swarms_that_sampling_placed_keep_their_layouts():
    spec = apply_overrides(builtin_scenario("open"), {"captors": 100, "d0": 40,
                                                      "start_spread_deg": 360})  # fmt: skip
    for seed in range(3):
        expected = _legacy_starts(spec, np.zeros(2), np.random.default_rng(seed))
        assert expected is not None
        np.testing.assert_array_equal(
            build_layout(spec, np.random.default_rng(seed)).captor_position, expected
        )


@pytest.mark.parametrize("jitter", [0.0, 1.0])
def test_hundreds_of_captors_fit_where_the_circle_has_room(jitter):
    # 300 captors at 76 m all around: 1.6 m of arc each, 1 m apart needed
    spec = apply_overrides(
        builtin_scenario("open"),
        {"captors": 300, "d0": 76, "start_spread_deg": 360, "start_jitter_m": jitter},
    )
    assert _legacy_starts(spec, np.zeros(2), np.random.default_rng(0)) is None  # failed before
    for seed in range(3):
        layout = build_layout(spec, np.random.default_rng(seed))
        xy = layout.captor_position
        assert _closest(xy) >= spec.start_min_separation_m
        dist = np.linalg.norm(xy[:, :2] - layout.target_position[0, :2], axis=1)
        assert dist.mean() == pytest.approx(76.0)
        assert np.ptp(dist) <= 2 * jitter + 1e-9


def test_what_cannot_be_placed_says_what_would_fit():
    spec = apply_overrides(
        builtin_scenario("open"),
        {"captors": 300, "d0": 40, "start_spread_deg": 360, "start_jitter_m": 0},
    )
    with pytest.raises(ScenarioError) as err:
        build_layout(spec, np.random.default_rng(0))
    text = str(err.value)
    assert "cannot place 300 captors" in text and "0.84 m of arc each" in text
    assert "d0 >= 47.8 m" in text and "at most 251 captors" in text
    # and the advice holds: at the d0 it names, they fit
    fits = apply_overrides(spec, {"d0": 47.8})
    assert _closest(build_layout(fits, np.random.default_rng(0)).captor_position) >= 1.0
    narrow = apply_overrides(builtin_scenario("open"), {"captors": 50})
    with pytest.raises(ScenarioError, match=r"start_spread_deg >= \d+"):
        build_layout(narrow, np.random.default_rng(0))


def test_a_body_inside_a_pillar_is_refused():
    on_target = apply_overrides(
        builtin_scenario("open"),
        {"obstacles": [{"kind": "pillar", "position": [0.0, 0.0], "radius_m": 0.5}]},
    )
    with pytest.raises(ScenarioError, match=r"the target starts inside the pillar at \(0, 0\)"):
        build_layout(on_target, np.random.default_rng(0))
    # a row through the captors' start arc (10 m south of the target)
    wall = apply_overrides(
        builtin_scenario("open"),
        {"obstacles": [{"kind": "row", "start": [-20, -10], "end": [20, -10], "spacing_m": 0.5,
                        "radius_m": 0.4}], "start_jitter_m": 0},
    )  # fmt: skip
    with pytest.raises(ScenarioError, match=r"captor \d starts inside the pillar"):
        build_layout(wall, np.random.default_rng(0))
    # random pillars keep clear of the starts by themselves
    build_layout(builtin_scenario("random_obstacles"), np.random.default_rng(0))
