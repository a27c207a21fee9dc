"""Several targets: the scenario schema (``target`` or ``targets``), the start blocks, success per
target on hand-made trajectories (ring while apart, merged pattern while close), and the
groups the pattern merges."""

import numpy as np
import pytest

from vgswarm import metrics
from vgswarm.config import ScenarioSpec
from vgswarm.errors import ScenarioError
from vgswarm.experiments.trial import TrialConfig, trial_key
from vgswarm.grn.pattern import PatternParams
from vgswarm.interface import Behaviour, Mission, Perception
from vgswarm.results import summarize, true_patterns
from vgswarm.sim.episode import Episode
from vgswarm.sim.scenarios import (
    apply_overrides,
    build_layout,
    builtin_scenario,
    captor_blocks,
    scenario_file_text,
    validate_scenario,
)
from vgswarm.viz.patterns import group_contours

TWO = [{"position": [-10.0, 0.0, 2.0]}, {"position": [10.0, 0.0, 2.0]}]


# ----------------------------------------------------------------------------- schema


def test_a_list_of_targets_each_gets_the_realism_airframe():
    spec = validate_scenario({"name": "x", "targets": TWO}, "test")
    assert [t.position[0] for t in spec.all_targets] == [-10.0, 10.0]
    assert all(t.vehicle.airframe.name == "dual_rotor" for t in spec.all_targets)  # airsim
    ideal = validate_scenario({"name": "x", "targets": TWO, "realism": "ideal"}, "test")
    assert all(t.vehicle.airframe is None for t in ideal.all_targets)
    # switching the profile with --set swaps the targets' airframes too
    switched = apply_overrides(spec, ["realism=ideal"])
    assert switched.all_targets == ideal.all_targets


def test_one_target_keeps_its_record_and_trial_keys():
    spec = builtin_scenario("open")
    assert spec.all_targets == (spec.target,)
    record = spec.model_dump(mode="json")
    assert "targets" not in record and "start_around" not in record and "target" in record
    # the key of the default trial, as pinned before targets existed (and changed since by
    # success_hold_s alone, tests/closed_loop/test_startup.py)
    assert trial_key(TrialConfig(), 0) == "5147eeb3a2615ce3"


def test_a_record_of_several_targets_reads_back_the_same():
    spec = builtin_scenario("two_targets")
    record = spec.model_dump(mode="json")
    assert "target" not in record and len(record["targets"]) == 2
    assert ScenarioSpec.model_validate(record) == spec
    assert apply_overrides(spec, {"d0": 9.0}).all_targets == spec.all_targets
    assert "targets:" in scenario_file_text(spec) and "\ntarget:" not in scenario_file_text(spec)


@pytest.mark.parametrize(
    ("data", "message"),
    [
        ({"target": {"position": [0, 0, 2]}, "targets": TWO}, "either target .* or targets"),
        ({"target": {}, "targets": TWO}, "not both"),
        ({"targets": []}, "targets is empty"),
        ({"targets": [{"position": [0, 0, 2]}, {"position": [0.5, 0, 2]}]}, "targets 0 and 1"),
    ],
)
def test_bad_target_lists_are_refused_in_one_line(data, message):
    with pytest.raises(ScenarioError, match=message) as err:
        validate_scenario({"name": "x", **data}, "test")
    assert "\n" not in str(err.value)


def test_setting_target_on_a_scenario_of_several_names_the_problem():
    with pytest.raises(ScenarioError, match="'target' is not set"):
        apply_overrides(builtin_scenario("two_targets"), {"target.position": [0, 0, 2]})


def test_captor_blocks_split_or_first():
    spec = validate_scenario({"name": "x", "captors": 7, "targets": [*TWO, {}]}, "test")
    assert captor_blocks(spec) == [3, 2, 2]
    assert captor_blocks(apply_overrides(spec, {"start_around": "first"})) == [7, 0, 0]
    layout = build_layout(spec, np.random.default_rng(0))
    assert layout.target_position.shape == (3, 3) and layout.target_yaw.shape == (3,)
    # each block sits d0 from its own target on average
    own = np.repeat(np.arange(3), [3, 2, 2])
    dist = np.linalg.norm(layout.captor_position[:, :2] - layout.target_position[own, :2], axis=1)
    for j in range(3):
        assert dist[own == j].mean() == pytest.approx(spec.d0)


def test_blocks_that_meet_are_refused():
    near = [{"position": [0.0, 0.0, 2.0]}, {"position": [1.5, 0.0, 2.0]}]
    spec = validate_scenario({"name": "x", "captors": 8, "targets": near}, "test")
    with pytest.raises(ScenarioError, match="start_around to first"):
        build_layout(spec, np.random.default_rng(0))


# ----------------------------------------------------------------------------- success


def _episode(targets_xy: np.ndarray, captors_xy: np.ndarray, spec: ScenarioSpec) -> Episode:
    """A still episode of 21 ticks (1 s, the default success hold): captors and targets where
    given, every captor KEEPING."""
    ticks, n, m = 21, len(captors_xy), len(targets_xy)
    pos = np.zeros((ticks, n + m, 3))
    pos[:, :n, :2], pos[:, n:, :2], pos[..., 2] = captors_xy, targets_xy, 2.0
    return Episode(
        spec=spec, seed=0, controller="handmade", sensor="none",
        time_s=np.arange(ticks) * 0.05, position=pos, velocity=np.zeros_like(pos),
        yaw=np.zeros((ticks, n + m)), roll=np.zeros((ticks, n + m)),
        pitch=np.zeros((ticks, n + m)),
        state=np.full((ticks, n), Behaviour.KEEPING, np.int8),
        failed=np.zeros((ticks, n), bool), kind=np.array([0] * n + [1] * m, np.int8),
        radius=np.array([0.2] * n + [0.45] * m), obstacles=np.zeros((0, 4)),
        collisions=[], collision_counts={},
    )  # fmt: skip


def _ring(centre, radius, bearings_deg):
    b = np.deg2rad(bearings_deg)
    return np.asarray(centre) + radius * np.column_stack([np.cos(b), np.sin(b)])


def test_each_far_target_is_judged_by_its_own_ring():
    spec = builtin_scenario("two_targets")
    targets = np.array([[-10.0, 0.0], [10.0, 0.0]])
    both = np.vstack(
        [_ring(targets[0], 3.0, [30, 150, 270]), _ring(targets[1], 3.0, [30, 150, 270])]
    )
    summary = summarize(_episode(targets, both, spec))
    assert summary["targets"] == 2 and summary["success_time_s"] == 0.0
    assert [t["success_time_s"] for t in summary["per_target"]] == [0.0, 0.0]
    assert [t["first_success_time_s"] for t in summary["per_target"]] == [0.0, 0.0]
    # held for the whole second of the episode; a hold any longer does not fit in it
    longer = spec.model_copy(update={"success_hold_s": 1.5})
    held = summarize(_episode(targets, both, longer))
    assert held["success_time_s"] is None and held["first_success_time_s"] == 0.0
    assert [t["success_time_s"] for t in held["per_target"]] == [None, None]
    assert not any(t["merged_at_end"] for t in summary["per_target"])
    # the second target's captors 2 m off its ring: the first is entrapped, the swarm is not
    one = np.vstack(
        [_ring(targets[0], 3.0, [30, 150, 270]), _ring(targets[1], 5.0, [30, 150, 270])]
    )
    summary = summarize(_episode(targets, one, spec))
    assert summary["success_time_s"] is None and not summary["success_at_end"]
    per = summary["per_target"]
    assert per[0]["success_time_s"] == 0.0 and per[1]["success_time_s"] is None
    assert per[1]["pattern_success_time_s"] is None


def test_merged_targets_are_entrapped_by_the_pattern_around_both():
    spec = builtin_scenario("two_targets")
    targets = np.array([[-2.5, 0.0], [2.5, 0.0]])
    patterns = true_patterns(_episode(targets, np.zeros((1, 2)), spec))
    assert patterns.merged.all()
    np.testing.assert_allclose(patterns.centre[0, :, :2], 0.0, atol=1e-12)
    # captors on the merged contour at six bearings: every 120 deg sector is held
    pick = [0, 12, 24, 36, 48, 60]  # of 72 rays, 60 deg apart
    contour = patterns.radii[0, 0, pick, None] * np.column_stack(
        [np.cos(patterns.ray_angles[pick]), np.sin(patterns.ray_angles[pick])]
    )
    summary = summarize(_episode(targets, contour, spec))
    assert summary["success_time_s"] == 0.0 and summary["pattern_success_time_s"] == 0.0
    assert all(t["merged_at_end"] and t["success_at_end"] for t in summary["per_target"])
    # not one target's ring: the far half of the contour is well beyond either ring
    to_target = np.linalg.norm(contour[:, None] - targets[None], axis=-1)
    assert (to_target.max(axis=0) > 3.0 + spec.ring_tolerance_m).all()
    assert summary["final_entrapment_error_m"] < 0.02  # measured from the contour


def test_target_groups_link_chains_and_name_them_by_the_lowest_index():
    xy = np.array([[[0.0, 0.0], [20.0, 0.0], [8.0, 0.0], [16.0, 0.0]]])
    np.testing.assert_array_equal(metrics.target_groups(xy, 9.0), [[0, 0, 0, 0]])
    np.testing.assert_array_equal(metrics.target_groups(xy, 7.0), [[0, 1, 2, 1]])


def test_min_target_distance_takes_the_nearest_target():
    captors = np.array([[[0.0, 0.0, 2.0]]])
    targets = np.array([[[5.0, 0.0, 2.0], [0.0, 2.0, 2.0]]])
    assert metrics.min_target_distance(captors, targets, np.ones((1, 1), bool)) == 2.0


# ----------------------------------------------------------------------------- figures


def test_the_pictures_merge_the_pattern_of_close_targets_only():
    far = np.array([[[-10.0, 0.0], [10.0, 0.0]]])
    close = np.array([[[-2.5, 0.0], [2.5, 0.0]]])
    groups, contours = group_contours(np.vstack([far, close]), np.zeros((0, 4)), 3.0)
    np.testing.assert_array_equal(groups, [[0, 1], [0, 0]])
    radius = np.linalg.norm(contours[0] - far[0][:, None], axis=-1)
    np.testing.assert_allclose(radius, 3.0, atol=0.05)  # two separate rings
    np.testing.assert_array_equal(contours[1, 0], contours[1, 1])  # one shared contour
    # the merged contour encloses both targets and keeps the safe distance from each
    gap = np.linalg.norm(contours[1, 0][:, None] - close[0][None], axis=-1)
    assert gap.min() >= 3.0 * (1 - 1e-3)
    assert np.ptp(contours[1, 0][:, 0]) >= 2 * 5.5 * (1 - 1e-3)  # it spans both safe discs
    # and, under the pattern's stretch limit, reaches no farther from its nearer target;
    # measured from the nearer target, not the centre, the limit leaves it room to bulge out
    # beside the pair (measured from the centre it would pinch the contour onto the rims)
    stretch = PatternParams().max_stretch_m
    assert gap.min(axis=1).max() <= 3.0 + stretch + 0.05
    assert gap.min(axis=1).max() > 3.0 + stretch - 0.1


def test_the_outcome_line_names_each_target():
    summary = {"success_time_s": None, "pattern_success_time_s": None, "per_target": [
        {"target": 0, "success_time_s": 5.85}, {"target": 1, "success_time_s": None}]}  # fmt: skip
    text = metrics.outcome_text(summary)
    assert text.endswith("(every target; each: T0 5.85 s, T1 never)")
    assert "each" not in metrics.outcome_text({**summary, "per_target": summary["per_target"][:1]})


def test_the_controller_encloses_both_targets_only_when_they_are_close():
    """Each drone's own level search (the compiled kernels): two targets 5 m apart, seen from
    6 m away, give one pattern around both; 30 m apart, the pattern of the nearer one alone."""
    from vgswarm.agent import VgrnController
    from vgswarm.sim.episode import mission_for

    controller = VgrnController()
    controller.reset(2, mission_for(builtin_scenario("two_targets")), np.random.default_rng(0))
    # body frame of each drone: the first 6 m south of the pair, the second of the far pair
    targets = np.array([[[-2.5, 6.0, 0.0], [2.5, 6.0, 0.0]], [[-3.0, 6.0, 0.0], [27.0, 6.0, 0.0]]])
    none = np.zeros((2, 0, 3))
    level, enclosed = controller.pattern_levels(
        targets, np.ones((2, 2), bool), none, np.zeros((2, 0)), np.zeros((2, 0), bool)
    )
    assert np.isfinite(level).all()
    np.testing.assert_array_equal(enclosed, [[True, True], [True, False]])


def _pair_ahead(gap: float) -> Perception:
    """One drone on the axis of two targets 5 m apart, ``gap`` from the nearer one."""
    return Perception(
        0.0, np.array([[[0.0, gap, 0.0], [0.0, gap + 5.0, 0.0]]]), np.ones((1, 2), bool),
        np.zeros((1, 0, 3)), np.zeros((1, 0), bool), np.zeros((1, 0, 3)), np.zeros((1, 0)),
        np.zeros((1, 0), bool), np.zeros((1, 3)), None,
    )  # fmt: skip


@pytest.mark.parametrize("gap", [2.3, 2.6])
def test_a_captor_inside_a_safe_disc_of_a_merged_pattern_departs(gap):
    """The stretch limit lowers a merged pair's level until its level set dips inside the
    safe discs at the pair's ends; on the rims the pattern is the safe circle, so a captor
    there, which the level set of M alone puts outside, departs (compiled and reference)."""
    from reference.controller import ReferenceController
    from vgswarm.agent import VgrnController, VgrnParams
    from vgswarm.behavior import DEPARTING
    from vgswarm.grn.pattern import entrapping_pattern

    pair = _pair_ahead(gap)
    free = entrapping_pattern(pair.targets[..., :2], pair.target_mask, np.zeros((1, 0, 2)),
                              np.zeros((1, 0)), np.zeros((1, 0), bool))  # fmt: skip
    assert free.level[0] < free.min_level[0]  # lowered by the stretch limit
    mission = Mission(control_dt=0.05, max_speed=5.0, min_speed=0.0, safe_distance=3.0,
                      altitude=2.0, sensing_range=20.0)  # fmt: skip
    commands = []
    for controller in (VgrnController(VgrnParams()), ReferenceController(VgrnParams())):
        controller.reset(1, mission, np.random.default_rng(0))
        for _ in range(3):  # INIT, SEARCHING, then engaged
            commands.append(controller.act(pair, np.ones(1, bool)))
    compiled, reference = commands[2], commands[5]
    assert compiled.extras["pattern_offset_m"][0] < -0.2
    assert compiled.state[0] == reference.state[0] == DEPARTING
    assert compiled.velocity[0, 1] < -0.1  # away from the nearer target
    np.testing.assert_allclose(compiled.velocity, reference.velocity, atol=1e-9)
