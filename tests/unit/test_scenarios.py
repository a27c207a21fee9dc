import numpy as np
import pytest

from vgswarm.errors import ScenarioError
from vgswarm.grn.pattern import entrapping_pattern, pattern_params_for
from vgswarm.sim.scenarios import (
    apply_overrides,
    build_layout,
    builtin_scenario,
    distance_to_path,
    load_scenario_file,
    scenario_names,
    settable_keys,
    target_paths,
)

REQUIRED = {
    "open",
    "dynamic_target",
    "parallel_lanes",
    "conical_lanes",
    "random_obstacles",
    "realworld_replica",
    "swarm10",
    "faults",
}


def test_registry_has_the_paper_scenarios():
    assert REQUIRED <= set(scenario_names())
    for name in scenario_names():
        assert builtin_scenario(name).description


def test_unknown_scenario_lists_known():
    with pytest.raises(ScenarioError, match="known: open"):
        builtin_scenario("nope")


def test_average_initial_distance_is_d0_and_drawn_from_seed():
    spec = apply_overrides(builtin_scenario("open"), ["d0=14", "captors=6"])
    a = build_layout(spec, np.random.default_rng(3))
    b = build_layout(spec, np.random.default_rng(3))
    c = build_layout(spec, np.random.default_rng(4))
    dist = np.linalg.norm(a.captor_position[:, :2] - a.target_position[0, :2], axis=1)
    assert len(dist) == 6 and dist.mean() == pytest.approx(14.0)
    assert np.array_equal(a.captor_position, b.captor_position)
    assert not np.array_equal(a.captor_position, c.captor_position)
    # behind the target (south), noses towards it
    assert np.all(a.captor_position[:, 1] < a.target_position[0, 1])


def test_random_obstacles_seeded_and_clear_of_starts():
    spec = builtin_scenario("random_obstacles")
    a = build_layout(spec, np.random.default_rng(0))
    b = build_layout(spec, np.random.default_rng(1))
    assert len(a.obstacles) == 14 and not np.array_equal(a.obstacles, b.obstacles)
    starts = np.vstack([a.target_position[:, :2], a.captor_position[:, :2]])
    gap = np.linalg.norm(starts[:, None] - a.obstacles[None, :, :2], axis=2) - a.obstacles[:, 2]
    assert gap.min() >= 4.0


def test_lanes_are_rows_of_pillars():
    obstacles = build_layout(builtin_scenario("parallel_lanes"), np.random.default_rng(0)).obstacles
    assert set(np.round(np.abs(obstacles[:, 0]), 6)) == {5.0}
    assert len(obstacles) == 2 * 41


def test_override_errors_are_clear():
    spec = builtin_scenario("open")
    with pytest.raises(ScenarioError, match="unknown scenario key 'bogus'; valid keys: name"):
        apply_overrides(spec, ["bogus=1"])
    with pytest.raises(ScenarioError, match=r"captor\.max_speed_mps"):
        apply_overrides(spec, ["captor.max_speed_mps=-1"])
    with pytest.raises(ScenarioError, match="duration_s"):
        apply_overrides(spec, ["duration_s=0"])
    with pytest.raises(ScenarioError, match="KEY=VALUE"):
        apply_overrides(spec, ["d0"])
    with pytest.raises(ScenarioError, match="fault names captor 3 but the scenario has 3"):
        apply_overrides(builtin_scenario("faults"), ["captors=3"])
    assert "target.vehicle.max_speed_mps" in settable_keys()


def test_scenario_files_toml_and_yaml(tmp_path):
    toml = tmp_path / "mine.toml"
    toml.write_text(
        'base = "open"\ncaptors = 5\n[[obstacles]]\nkind = "pillar"\nposition = [3.0, 3.0]\n'
    )
    spec = load_scenario_file(toml)
    assert spec.name == "mine" and spec.captors == 5 and len(spec.obstacles) == 1
    yml = tmp_path / "mine.yaml"
    yml.write_text("name: custom\ncaptors: 3\ntarget:\n  behaviour: evasive\n")
    spec = load_scenario_file(yml)
    assert spec.name == "custom" and spec.target.behaviour == "evasive"


@pytest.mark.parametrize(
    ("text", "suffix", "message"),
    [
        ("captors = [", ".toml", "not valid toml"),
        ("captors: [1", ".yaml", "not valid yaml"),
        ("captors = -2", ".toml", "captors: Input should be greater than or equal to 1"),
        ("speed = 3", ".toml", "speed: Extra inputs are not permitted"),
        ('base = "mars"', ".toml", "unknown base 'mars'"),
        ("[target]\nbehaviour = 'waypoints'", ".toml", "needs at least one entry"),
        ("- 1\n- 2", ".yaml", "must hold a table"),
        ("x", ".json", "unknown extension"),
    ],
)
def test_scenario_file_errors(tmp_path, text, suffix, message):
    path = tmp_path / f"bad{suffix}"
    path.write_text(text)
    with pytest.raises(ScenarioError, match=message):
        load_scenario_file(path)


def test_missing_file():
    with pytest.raises(ScenarioError, match="does not exist"):
        load_scenario_file("/nonexistent/x.toml")


def test_distance_to_path_measures_to_the_nearest_leg():
    path = np.array([[0.0, 0.0], [0.0, 10.0], [10.0, 10.0]])
    assert distance_to_path(np.array([3.0, 5.0]), path) == pytest.approx(3.0)
    assert distance_to_path(np.array([5.0, 12.0]), path) == pytest.approx(2.0)
    assert distance_to_path(np.array([0.0, -4.0]), path) == pytest.approx(4.0)  # past the start
    assert distance_to_path(np.array([3.0, 4.0]), path[:1]) == pytest.approx(5.0)


def test_obstacle_course_pillars_crowd_the_target_path_without_blocking_it():
    spec = builtin_scenario("obstacle_course")
    (path,) = target_paths(spec)
    assert path.tolist() == [[0.0, -8.0], [0.0, 14.0]]
    (layout,) = spec.obstacles
    for seed in range(5):
        obstacles = build_layout(spec, np.random.default_rng(seed)).obstacles
        surface = np.array([distance_to_path(o[:2], path) - o[2] for o in obstacles])
        assert len(obstacles) == layout.count
        assert surface.min() >= layout.path_clearance_m
        # some come within the safe distance of the path: the pattern must bend around them
        assert (surface < spec.safe_distance_m).any()


def test_path_clearance_that_cannot_be_met_is_a_clear_error():
    spec = apply_overrides(
        builtin_scenario("obstacle_course"),
        {
            "obstacles": [
                {
                    "kind": "random",
                    "count": 40,
                    "area": [-3.0, 3.0, -6.0, 12.0],
                    "path_clearance_m": 2.5,
                }
            ]
        },
    )
    with pytest.raises(ScenarioError, match=r"path_clearance_m=2\.5"):
        build_layout(spec, np.random.default_rng(0))


def test_road_pattern_goes_circle_ellipse_droplet():
    """The true pattern along the road (paper Fig. 12A-B): a circle in the open, an ellipse
    along the lanes, a droplet wider on the cone's wide side, all feasible."""
    spec = builtin_scenario("road")
    obstacles = build_layout(spec, np.random.default_rng(0)).obstacles
    params = pattern_params_for(spec.safe_distance_m)

    def pattern_at(y):
        return entrapping_pattern(np.array([[0.0, y]]), None, obstacles[:, :2],
                                  obstacles[:, 2], None, pattern_params=params)  # fmt: skip

    circle, ellipse, droplet = pattern_at(-6.0), pattern_at(8.0), pattern_at(16.0)
    assert circle.feasible and ellipse.feasible and droplet.feasible
    assert np.all(np.abs(circle.radii - spec.safe_distance_m) < 0.05 * spec.safe_distance_m)
    along, across = np.ptp(ellipse.contour[:, 1]), np.ptp(ellipse.contour[:, 0])
    # it reaches the stretch limit ahead and behind (1.3 with a 1 m limit)
    assert (
        along / across >= (spec.safe_distance_m + params.max_stretch_m - 0.1) / spec.safe_distance_m
    )
    c = droplet.contour
    wide, narrow = np.abs(c[c[:, 1] > 16.0, 0]).mean(), np.abs(c[c[:, 1] < 16.0, 0]).mean()
    assert wide > 1.05 * narrow


def test_fast_escape_target_is_as_fast_and_agile_as_the_captors():
    spec = builtin_scenario("fast_escape")
    assert spec.target.behaviour == "evasive"
    assert spec.target.vehicle.max_speed_mps == spec.captor.max_speed_mps
    assert spec.target.vehicle.max_accel_mps2 == spec.captor.max_accel_mps2
