"""Metrics on hand-made trajectories with known answers, including the sector edge cases."""

import numpy as np
import pytest

from vgswarm import metrics
from vgswarm.interface import Behaviour
from vgswarm.results import summarize
from vgswarm.sim.engine import Episode
from vgswarm.sim.scenarios import builtin_scenario

THIRD = 2 * np.pi / 3


def _sector(bearings, qualified=None, offset=0.0):
    b = np.asarray(bearings, float)[None]
    q = np.ones_like(b, bool) if qualified is None else np.asarray(qualified, bool)[None]
    return bool(metrics.sector_success(q, b, offset)[0])


@pytest.mark.parametrize(
    ("bearings", "expected"),
    [
        ([0.0, THIRD, 2 * THIRD], True),  # exactly on each sector's start: in that sector
        ([-1e-17, THIRD, 2 * THIRD], False),  # just below 0 wraps into sector 2, sector 0 empty
        ([-np.pi, 0.1, 2 * THIRD + 0.1], True),  # -pi is 180 deg: sector 1
        ([np.pi, 0.1, 2 * THIRD + 0.1], True),  # +pi likewise
        ([0.1, THIRD - 1e-12, 2 * THIRD], False),  # just below 120 deg is sector 0, not 1
        ([THIRD - 1e-12, 2 * THIRD - 1e-12, 2 * THIRD], True),  # just below each edge
        ([2 * np.pi - 1e-15, 0.1, THIRD + 0.1], True),  # float edge at 2 pi stays in sector 2
        ([0.1, 0.2, THIRD + 0.1, 2 * THIRD + 0.1], True),  # two in one sector is fine
        ([0.1, 0.2, THIRD + 0.1], False),  # ...but does not fill an empty one
    ],
)
def test_sector_boundaries(bearings, expected):
    assert _sector(bearings) == expected


def test_sector_offset_rotates_the_sectors():
    deg = np.deg2rad
    bearings = [deg(5), deg(130), deg(250)]  # sectors 0/1/2 with offset 0
    assert _sector(bearings)
    # offset 10 deg: 5 deg falls into [250, 370) = sector 2, together with 250 deg
    assert not _sector(bearings, offset=deg(10))
    assert _sector([deg(15), deg(135), deg(255)], offset=deg(10))


def test_unqualified_captors_do_not_fill_sectors():
    assert not _sector([0.1, THIRD + 0.1, 2 * THIRD + 0.1], qualified=[True, True, False])


@pytest.mark.parametrize(
    ("degrees", "expected"),
    [
        ([0, 120, 240], True),  # gaps of exactly 120 deg pass
        ([0, 120, 240.001], False),
        ([350, 110, 230], True),  # wraps through 0
        ([0, 0, 120, 240], True),  # co-located captors count separately
        ([0, 180], False),  # fewer than three
    ],
)
def test_max_gap_edges(degrees, expected):
    b = np.deg2rad(np.asarray(degrees, float))[None]
    assert bool(metrics.max_gap_success(np.ones_like(b, bool), b)[0]) == expected


def test_ring_tolerance_is_inclusive_and_speed_is_relative():
    pos = np.array([[[4.0, 0, 2], [0, 4.0 + 1e-6, 2], [2.0, 0, 2]]])
    vel = np.zeros_like(pos)
    ok, _ = metrics.ring_qualified(
        pos, vel, np.zeros((1, 3)), np.zeros((1, 3)), np.ones((1, 3), bool), 3.0, 1.0, 0.3
    )
    assert ok[0].tolist() == [True, False, True]
    # escorting a target that moves at 2 m/s counts as stopped
    moving = np.full((1, 3), 2.0)
    ok, _ = metrics.ring_qualified(
        pos, vel + moving[:, None], np.zeros((1, 3)), moving, np.ones((1, 3), bool), 3, 1, 0.3
    )
    assert ok[0].tolist() == [True, False, True]


def test_wilson_interval_known_values():
    lo, hi = metrics.wilson_interval(np.array([0, 10, 20]), np.array([20, 20, 20]))
    assert lo[0] == 0.0 and hi[0] == pytest.approx(0.16113, abs=1e-4)
    assert lo[1] == pytest.approx(0.29929, abs=1e-4) and hi[1] == pytest.approx(0.70071, abs=1e-4)
    assert lo[2] == pytest.approx(0.83887, abs=1e-4) and hi[2] == 1.0
    lo, hi = metrics.wilson_interval(0, 0)
    assert np.isnan(lo) and np.isnan(hi)
    # all or none: the bound at the end is exact, not the formula's float error
    lo, hi = metrics.wilson_interval(np.arange(1, 40), np.arange(1, 40))
    assert np.all(hi == 1.0) and np.all(lo < 1.0)
    lo, hi = metrics.wilson_interval(np.zeros(39), np.arange(1, 40))
    assert np.all(lo == 0.0) and np.all(hi > 0.0)


def test_paired_success_counts_discordant_seeds_and_tests_them_exactly():
    from scipy.stats import binomtest

    from vgswarm.experiments.aggregate import paired_success

    a = [True] * 7 + [False] * 3  # 10 seeds: A succeeds on 7
    b = [True] * 2 + [False] * 6 + [True, False]  # B on 3; seed 8: only B
    out = paired_success(a, b)
    assert (out["pairs"], out["both"], out["only_a"], out["only_b"], out["neither"]) == (
        10, 2, 5, 1, 2
    )  # fmt: skip
    # exact McNemar: 5 of 6 discordant pairs one way, two-sided: 2 * (1 + 6) / 64
    assert out["p"] == pytest.approx(14 / 64) == pytest.approx(binomtest(5, 6).pvalue)
    one_way = paired_success([True] * 6 + [False] * 4, [False] * 6 + [True] * 0 + [False] * 4)
    assert one_way["only_a"] == 6 and one_way["p"] == pytest.approx(2 / 64)  # below 0.05
    same = paired_success([True, False, True], [True, False, True])
    assert same["only_a"] == same["only_b"] == 0 and same["p"] == 1.0
    with pytest.raises(ValueError, match="differ in length"):
        paired_success([True], [True, False])


def test_paired_times_on_the_seeds_both_succeed():
    from scipy.stats import wilcoxon

    from vgswarm.experiments.aggregate import paired_times

    a = np.array([5.0, 6.1, 7.2, np.nan, 6.0, 5.5, 8.0])
    b = np.array([6.0, 6.0, 8.0, 5.0, np.nan, 6.5, 9.5])
    out = paired_times(a, b)
    diff = np.array([-1.0, 0.1, -0.8, -1.0, -1.5])  # seeds 3 and 4: one never succeeds
    assert out["n"] == 5
    assert out["median_diff_s"] == pytest.approx(-1.0)
    assert out["p"] == pytest.approx(wilcoxon(diff).pvalue)
    assert 0.0 < out["p"] < 1.0
    # float noise of tick times does not break ties: 6.35 - 6.3 and 0.05 rank alike
    tied = paired_times([6.35, 1.05, 2.0], [6.3, 1.0, 2.0])
    assert tied["n"] == 3 and tied["median_diff_s"] == pytest.approx(0.05)
    assert paired_times([1.0, 2.0], [1.0, 2.0]) == {"n": 2, "median_diff_s": 0.0, "p": 1.0}
    assert paired_times([np.nan, 1.0], [2.0, np.nan]) == {"n": 0, "median_diff_s": None,
                                                          "p": None}  # fmt: skip


def test_p_value_cells():
    from vgswarm.experiments.aggregate import fmt_p

    assert fmt_p(None) == "-" and fmt_p(0.0312) == "0.031" and fmt_p(1e-5) == "<0.001"
    assert fmt_p(1.0) == "1.000"


def test_success_within_and_min_target_distance():
    times = np.array([5.95, 6.0, 6.05, np.nan, 3 * 2.0])
    assert metrics.success_within(times, 6).tolist() == [True, True, False, False, True]
    pos = np.array([[[3.0, 0, 2], [0.5, 0, 2]], [[2.5, 0, 2], [0.4, 0, 2]]])
    present = np.array([[True, False], [True, False]])
    assert metrics.min_target_distance(pos, np.zeros((2, 3)), present) == pytest.approx(2.5)


def _handmade_episode() -> Episode:
    """3 captors fly radially in at 2 m/s from 5 m and stop on the 3 m ring at t = 1 s, one per
    sector (bearings 30/150/270 deg); they see the target from t = 0.2 s. A fourth captor has
    failed 10 m away and still drifts at 4 m/s: it must not count anywhere."""
    spec = builtin_scenario("open")
    dt = 0.05
    t = np.arange(41) * dt
    bearings = np.deg2rad([30.0, 150.0, 270.0])
    moving = t < 1.0 - 1e-9
    r = np.where(moving, 5.0 - 2.0 * t, 3.0)
    unit = np.column_stack([np.cos(bearings), np.sin(bearings), np.zeros(3)])
    pos = np.zeros((len(t), 5, 3))
    vel = np.zeros_like(pos)
    pos[:, :3] = r[:, None, None] * unit[None]
    pos[:, :3, 2] = 2.0
    vel[:, :3] = np.where(moving, -2.0, 0.0)[:, None, None] * unit[None]
    pos[:, 3] = [10.0, 0.0, 2.0]
    vel[:, 3] = [0.0, 4.0, 0.0]
    pos[:, 4] = [0.0, 0.0, 2.0]  # the target, static
    state = np.full((len(t), 4), Behaviour.KEEPING, dtype=np.int8)
    state[t < 1.0 - 1e-9] = Behaviour.APPROACHING
    state[t < 0.2 - 1e-9] = Behaviour.SEARCHING
    state[:, 3] = Behaviour.FAILED
    failed = np.zeros((len(t), 4), bool)
    failed[:, 3] = True
    return Episode(
        spec=spec,
        seed=0,
        controller="handmade",
        sensor="none",
        time_s=t,
        position=pos,
        velocity=vel,
        yaw=np.zeros((len(t), 5)),
        roll=np.zeros((len(t), 5)),
        pitch=np.zeros((len(t), 5)),
        state=state,
        failed=failed,
        kind=np.array([0, 0, 0, 0, 1], np.int8),
        radius=np.array([0.2] * 4 + [0.45]),
        obstacles=np.zeros((0, 4)),
        collisions=[],
        collision_counts={"captor-captor": 0},
    )


def test_summary_of_a_handmade_episode():
    s = summarize(_handmade_episode())
    # on the ring from 1.0 s to the end at 2.0 s: held exactly the default 1 s
    assert s["criterion"]["success_hold_s"] == 1.0
    assert s["success_time_s"] == pytest.approx(1.0)
    assert s["first_success_time_s"] == pytest.approx(1.0)
    assert s["success_time_max_gap_s"] == pytest.approx(1.0)  # gaps of exactly 120 deg
    assert s["first_detection_s"] == pytest.approx(0.2)
    # ticks 0.2 .. 1.0 s inclusive: 16 at 2 m/s, then one at rest; the failed captor is out
    assert s["avg_speed_mps"] == pytest.approx(32 / 17, abs=1e-4)
    assert s["final_entrapment_error_m"] == pytest.approx(0.0)
    # eq. 11: 2 - 2t on ticks 0..19, then 0; mean over 41 ticks = (40 - 0.1 * 190) / 41
    assert s["mean_entrapment_error_m"] == pytest.approx(21 / 41, abs=1e-4)
    ep = _handmade_episode()
    dmin = metrics.min_target_distance(ep.position[:, :4], ep.position[:, 4], ~ep.failed)
    assert dmin == pytest.approx(3.0)


def test_a_hold_longer_than_what_is_left_leaves_only_first_success():
    ep = _handmade_episode()
    ep.spec = ep.spec.model_copy(update={"success_hold_s": 1.5})  # only 1 s is left
    s = summarize(ep)
    assert s["success_time_s"] is None and s["success_time_max_gap_s"] is None
    assert s["first_success_time_s"] == pytest.approx(1.0)
    assert s["pattern_success_time_s"] is None
    assert s["pattern_first_success_time_s"] == pytest.approx(1.0)
    assert metrics.outcome_text(s) == (
        "ring: reached at 1.00 s, not held, pattern: reached at 1.00 s, not held"
    )
    ep.spec = ep.spec.model_copy(update={"success_hold_s": 0.0})
    assert summarize(ep)["success_time_s"] == pytest.approx(1.0)
