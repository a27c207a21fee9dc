"""The compiled V-GRN controller tick against the NumPy reference: same commands, same state."""

import copy
from dataclasses import replace

import numpy as np
import pytest

from reference.controller import ReferenceController
from vgswarm.agent import VgrnController, VgrnParams
from vgswarm.errors import ConfigError
from vgswarm.grn.field import FieldParams
from vgswarm.interface import Behaviour, Mission, Perception
from vgswarm.perception.oracle import OracleSensor
from vgswarm.registry import make_controller, make_sensor
from vgswarm.results import summarize
from vgswarm.sim.engine import run_episode
from vgswarm.sim.scenarios import apply_overrides, builtin_scenario

MISSION = Mission(
    control_dt=0.05, max_speed=5.0, min_speed=0.0, safe_distance=3.0, altitude=2.0,
    sensing_range=20.0,
)  # fmt: skip
TOL = 1e-9
STATE = ("memory", "ever_seen", "lost_time", "heading", "search_leg", "search_time",
         "goto_memory", "state")  # fmt: skip


class _Recorder:
    """A reference controller that keeps a copy of every (perception, active) it is given."""

    def __init__(self, params: VgrnParams | None = None) -> None:
        self.inner, self.name, self.log = ReferenceController(params), "vgrn", []

    def reset(self, n_drones, mission, rng) -> None:
        self.n_drones, self.mission = n_drones, mission
        self.inner.reset(n_drones, mission, rng)

    def act(self, perception, active):
        self.log.append((copy.deepcopy(perception), np.array(active, dtype=bool)))
        return self.inner.act(perception, active)


def _spec(name: str, duration: float, captors: int = 0):
    over = {"duration_s": duration}
    if captors:  # as benchmarks/run.py builds rtf_captors_N
        safe = max(4.0, 1.5 * captors / (2 * np.pi))
        over.update(captors=captors, safe_distance_m=safe, d0=safe + 8.0, start_spread_deg=180.0)
    return apply_overrides(builtin_scenario(name), over)


_RECORDINGS: dict = {}


def _recording(name: str, duration: float, captors: int = 0, controller: str = "vgrn"):
    key = (name, duration, captors, controller)
    if key not in _RECORDINGS:
        spec = _spec(name, duration, captors)
        rec = _Recorder(make_controller(controller).params)
        run_episode(spec, 0, rec, make_sensor("vision", spec))
        _RECORDINGS[key] = rec
    return _RECORDINGS[key]


def _replay(log, n, mission, ctrl, seed=7):
    ctrl.reset(n, mission, np.random.default_rng(seed))
    out = []
    for perception, active in log:
        cmd = ctrl.act(perception, active)
        out.append((cmd, {k: getattr(ctrl, k).copy() for k in STATE}))
    return out


def _assert_same(reference_run, compiled_run):
    for tick, ((a, sa), (b, sb)) in enumerate(zip(reference_run, compiled_run, strict=True)):
        where = f"tick {tick}"
        np.testing.assert_array_equal(a.state, b.state, err_msg=where)
        np.testing.assert_allclose(b.velocity, a.velocity, rtol=0, atol=TOL, err_msg=where)
        np.testing.assert_array_equal(a.yaw_rate, b.yaw_rate, err_msg=where)
        assert a.extras.keys() == b.extras.keys()
        for key in a.extras:
            x, y = a.extras[key], b.extras[key]
            np.testing.assert_array_equal(np.isnan(x), np.isnan(y), err_msg=f"{where} {key}")
            np.testing.assert_allclose(y, x, rtol=TOL, atol=TOL, err_msg=f"{where} {key}")
        for key in ("ever_seen", "goto_memory", "state"):
            np.testing.assert_array_equal(sa[key], sb[key], err_msg=f"{where} {key}")
        for key in ("memory", "lost_time", "heading", "search_leg", "search_time"):
            np.testing.assert_allclose(sb[key], sa[key], rtol=0, atol=TOL, err_msg=f"{where} {key}")


def _both(log, n, mission, threads=1, params=None):
    with np.errstate(all="ignore"):  # garbage in masked slots is part of some tests
        reference = _replay(log, n, mission, ReferenceController(params))
    return reference, _replay(log, n, mission, VgrnController(params, threads=threads))


CASES = [
    ("open", 8.0, 0),
    ("random_obstacles", 3.0, 0),
    ("parallel_lanes", 3.0, 0),
    ("conical_lanes", 3.0, 0),
    ("swarm10", 1.5, 30),
    ("fast_escape", 5.0, 0),  # captors chasing at full speed, squeezed beside each other
]


@pytest.mark.parametrize(("name", "duration", "captors"), CASES)
def test_recorded_vision_episodes_give_the_same_commands(name, duration, captors):
    rec = _recording(name, duration, captors)
    reference_run, compiled_run = _both(rec.log, rec.n_drones, rec.mission, 2 if captors else 1)
    _assert_same(reference_run, compiled_run)
    if name == "open":  # the sequence exercises more than one behaviour
        seen = {int(s) for cmd, _ in reference_run for s in cmd.state}
        assert {Behaviour.APPROACHING, Behaviour.KEEPING} <= seen


@pytest.mark.parametrize(
    ("name", "duration", "controller"),
    [("open", 6.0, "vgrn_paper"), ("random_obstacles", 3.0, "vgrn_paper_safety")],
)
def test_recorded_episodes_of_the_paper_variants_give_the_same_commands(name, duration, controller):
    """Episodes flown by the paper-literal controllers (every departure off, with and without
    the safety filter), replayed through the compiled kernels and the reference."""
    params = make_controller(controller).params
    rec = _recording(name, duration, controller=controller)
    reference_run, compiled_run = _both(rec.log, rec.n_drones, rec.mission, params=params)
    _assert_same(reference_run, compiled_run)
    seen = {int(s) for cmd, _ in reference_run for s in cmd.state}
    assert Behaviour.APPROACHING in seen


@pytest.mark.parametrize(
    "off", ["neighbours_outside_m", "metre_costs", "spreading", "hazard", "contour_terms",
            "safety_filter"],
)  # fmt: skip
def test_each_departure_off_gives_the_same_commands(off):
    """One departure off at a time, on the hand-made edge ticks and a recorded episode."""
    params = make_controller("vgrn", params={f"departures.{off}": False}).params
    n, ticks = _edge_sequence()
    _assert_same(*_both(ticks, n, MISSION, params=params))
    rec = _recording("open", 8.0)
    _assert_same(*_both(rec.log[::4], rec.n_drones, rec.mission, params=params))


def _perception(n, targets, tmask, neighbours, nmask, obstacles, radius, omask, yaw=True):
    return Perception(
        0.0,
        np.asarray(targets, float).reshape(n, -1, 3),
        np.asarray(tmask, bool).reshape(n, -1),
        np.asarray(neighbours, float).reshape(n, -1, 3),
        np.asarray(nmask, bool).reshape(n, -1),
        np.asarray(obstacles, float).reshape(n, -1, 3),
        np.asarray(radius, float).reshape(n, -1),
        np.asarray(omask, bool).reshape(n, -1),
        np.tile([0.3, -0.2, 0.0], (n, 1)),
        np.full(n, 0.1) if yaw else None,
    )


def _edge_sequence():
    """Hand-made ticks: nothing seen, NaN estimates and garbage in masked slots, rows packed
    and unpacked, a neighbour far above, pillars near and far, a lost target, idle drones."""
    nan = np.nan
    n = 3
    none3, none = np.zeros((n, 0, 3)), np.zeros((n, 0))
    empty = _perception(n, none3, none, none3, none, none3, none, none)
    targets = [
        [[1.0, 9.0, 0.5], [nan, nan, nan]],
        [[nan, 2.0, 0.0], [0.5, 4.0, -0.2]],  # a NaN estimate (masked by sanitising)
        [[7.0, 7.0, 0.0], [-8.0, 8.0, 0.0]],  # two targets far apart: two groups
    ]
    tmask = [[True, False], [True, True], [True, True]]
    neighbours = [
        [[1.5, 0.2, 0.0], [0.0, -0.9, 0.0], [1e3, -4e2, 7.0]],  # masked garbage (finite, see
        [[-0.7, 0.4, 0.1], [2.0, 2.0, 3.0], [1e9, 0.5, 0.0]],  # below); one far above
        [[0.3, 1.2, 0.0], [-1.0, -1.0, 0.0], [1.6, -0.6, 0.0]],
    ]
    nmask = [[True, True, False], [True, True, False], [True, True, True]]
    obstacles = [
        [[0.0, 1.4, 0.0], [0.9, -0.3, 0.0], [1e4, 2e4, 0.0]],  # one within the safety margin
        [[2.5, 6.0, 0.0], [-0.4, -0.9, 0.0], [4.0, -3.0, 0.0]],
        [[5.0, 5.0, 0.0], [1.0, 1.0, 0.0], [-2.0, 1.0, 0.0]],
    ]
    # 0.02: below the minimum radius; inf: a bad estimate, masked by sanitising
    radius = [[0.4, 0.5, nan], [0.3, 0.02, 0.7], [0.6, np.inf, 0.5]]
    # drone 1 keeps every pillar column: the others' masked NaN garbage stays in place
    omask = [[True, True, False], [True, True, True], [True, True, True]]
    full = _perception(n, targets, tmask, neighbours, nmask, obstacles, radius, omask)
    no_yaw = replace(full, own_yaw_rate=None)
    lost = replace(full, target_mask=np.zeros((n, 2), bool))
    moved = replace(full, targets=full.targets + np.array([0.05, 0.0, 0.0]))
    drift = replace(full, targets=full.targets + np.array([0.01, 0.0, 0.0]))
    one_col = replace(full, targets=full.targets[:, :1], target_mask=full.target_mask[:, :1])
    all_on = np.ones(n, bool)
    some = np.array([True, False, True])
    ticks = [(empty, all_on), (full, some)] + [(full, all_on)] * 3
    ticks += [(drift, all_on), (moved, all_on), (no_yaw, all_on), (one_col, all_on)]
    ticks += [(lost, all_on)] * 30 + [(empty, all_on)] * 3 + [(full, all_on)] * 2
    return n, ticks


def test_edge_cases_give_the_same_commands():
    n, ticks = _edge_sequence()
    reference_run, compiled_run = _both(ticks, n, MISSION)
    _assert_same(reference_run, compiled_run)
    states = {int(s) for cmd, _ in reference_run for s in cmd.state}
    assert Behaviour.SEARCHING in states and Behaviour.INIT in states
    assert all(np.isfinite(cmd.velocity).all() for cmd, _ in compiled_run)


def test_garbage_in_masked_slots_never_reaches_the_command():
    """A NaN in a masked column gives the same command as a zero there, even when another
    row has an intruder in that column."""
    n, ticks = _edge_sequence()
    full = ticks[2][0]
    near = full.neighbours.copy()
    near[0, 2] = [np.nan, 1.0, 0.0]  # masked
    near[2, 2] = [0.6, -0.6, 0.0]  # inside the safety radius of drone 2, column 2
    garbage = replace(full, neighbours=near)
    clean = replace(garbage, neighbours=np.where(garbage.neighbour_mask[..., None], near, 0.0))
    reference, a = _both([(garbage, np.ones(n, bool))] * 3, n, MISSION)
    _, b = _both([(clean, np.ones(n, bool))] * 3, n, MISSION)
    _assert_same(b, a)
    _assert_same(reference, b)
    assert np.isfinite(a[-1][0].velocity).all()


def _one_target(n):
    return _perception(
        n,
        np.tile([2.0, 9.0, 0.0], (n, 1)),
        np.ones((n, 1)),
        np.tile([1.0, 1.0, 0.0], (n, 1)),
        np.ones((n, 1)),
        np.tile([-1.0, 3.0, 0.0], (n, 1)),
        np.full((n, 1), 0.4),
        np.ones((n, 1)),
    )


def test_rows_are_independent():
    full, alone = VgrnController(), VgrnController()
    full.reset(3, MISSION, np.random.default_rng(0))
    alone.reset(1, MISSION, np.random.default_rng(0))
    p3, p1 = _one_target(3), _one_target(3).row(1)
    for _ in range(4):
        a = full.act(p3, np.ones(3, bool))
        b = alone.act(p1, np.ones(1, bool))
        np.testing.assert_allclose(a.velocity[1], b.velocity[0], rtol=0, atol=1e-12)
        assert a.state[1] == b.state[0]


def test_closed_loop_open_entraps_like_the_reference():
    spec = apply_overrides(builtin_scenario("open"), {"d0": 10.0, "duration_s": 12.0})
    runs = {
        name: run_episode(spec, 0, ctrl, OracleSensor(spec.sensing_range_m))
        for name, ctrl in (("reference", ReferenceController()), ("compiled", VgrnController()))
    }
    summaries = {k: summarize(ep) for k, ep in runs.items()}
    for s in summaries.values():
        assert s["success_time_s"] is not None and s["success_time_s"] <= 10.0
        assert s["collisions"] == 0
        assert min(s["final_distances_m"]) >= 3.0 * 0.97
    assert summaries["compiled"]["success_time_s"] == pytest.approx(
        summaries["reference"]["success_time_s"], abs=0.1
    )
    np.testing.assert_array_equal(runs["reference"].state, runs["compiled"].state)
    np.testing.assert_allclose(runs["compiled"].position, runs["reference"].position, atol=1e-6)


def test_sources_below_the_k0_table_are_refused():
    tiny = replace(VgrnParams(), field=FieldParams(target_radius_m=1e-8))
    with pytest.raises(ConfigError, match="1e-6 diffusion lengths"):
        VgrnController(tiny)


def _scenes(rng, b=60):
    """Random maps: one to three targets (some grouped, some apart), up to six pillars around
    them (some inside a safe disc), padded columns."""
    k, ko = 3, 6
    targets = np.zeros((b, k, 3))
    targets[..., :2] = rng.uniform(-4.0, 4.0, (b, k, 2)) + rng.uniform(-9.0, 9.0, (b, 1, 2))
    targets[b // 2 :, 1:, :2] += rng.choice([0.0, 12.0], (b - b // 2, k - 1, 1))
    tmask = rng.uniform(size=(b, k)) < [1.0, 0.4, 0.2]  # the cache asks for rows with one
    obstacles = targets[:, :1] + np.concatenate(
        [rng.uniform(-7.0, 7.0, (b, ko, 2)), np.zeros((b, ko, 1))], axis=-1
    )
    radius = rng.uniform(0.1, 0.8, (b, ko))
    omask = rng.uniform(size=(b, ko)) < 0.5
    # a pillar pair beside the target: unbalanced at the minimal level (tests/unit/test_grn_pattern)
    targets[0], tmask[0], omask[0], radius[0] = 0.0, [True, False, False], False, 0.3
    obstacles[0, :2], omask[0, :2] = [[4.3, 1.0, 0.0], [4.3, -1.0, 0.0]], True
    return targets, tmask, obstacles, radius, omask


UNLIMITED = {"max_stretch_m": np.inf}


@pytest.mark.parametrize(
    ("pattern", "seed"),
    [
        ({}, 0),
        (UNLIMITED, 0),
        ({"balance_tolerance": 0.08, **UNLIMITED}, 1),
        ({"balance_tolerance": 0.01, "balance_steps": 3, **UNLIMITED}, 2),
    ],
)
def test_level_search_matches_entrapping_pattern(pattern, seed):
    from vgswarm.grn.pattern import PatternParams, entrapping_pattern

    params = replace(VgrnParams(), pattern=PatternParams(**pattern))
    ctrl = VgrnController(params)
    ctrl.reset(1, MISSION, np.random.default_rng(0))
    scenes = _scenes(np.random.default_rng(seed))
    level, enclosed = ctrl.pattern_levels(*scenes)
    expected = entrapping_pattern(*scenes, params.field, ctrl.pattern_params)
    np.testing.assert_array_equal(np.isnan(level), np.isnan(expected.level))
    np.testing.assert_allclose(level, expected.level, rtol=0, atol=TOL)
    np.testing.assert_array_equal(enclosed, expected.enclosed)
    # the scenes exercise every branch of the search
    fallback = expected.level < expected.min_level  # some ray never reached the bound
    assert (~expected.feasible).any() and fallback.any()
    assert (expected.enclosed.sum(axis=1) > 1).any()
    assert (expected.enclosed.sum(axis=1) < scenes[1].sum(axis=1)).any()
    tried = ~fallback & (expected.level == expected.min_level) & ~expected.balanced
    if pattern.get("balance_steps") == 3:
        assert tried.any()  # balance steps tried and given up
    elif "balance_tolerance" in pattern:
        assert (expected.level > expected.min_level).any()  # raised until balanced
    elif not pattern:
        # the stretch limit lowered closed, feasible patterns below the safe-distance bound
        assert (expected.feasible & (expected.level < expected.min_level)).any()


def test_k0_lookups_match_the_numpy_table_bit_for_bit():
    """The branch-free K0 lookups (the general one and the one for logs known not to be NaN)
    give the NumPy table's values exactly, below, inside and past the table, NaN included."""
    from vgswarm.compiled.field import k0_of_finite_log_r2, k0_of_log_r2, k0_offset
    from vgswarm.grn.field import k0_of_log_r2 as numpy_k0_of_log_r2

    rng = np.random.default_rng(3)
    log_r2 = np.concatenate(
        [np.log(rng.uniform(1e-14, 1e4, 400)), rng.uniform(-30.0, 12.0, 400),
         [-27.7, 0.0, 9.2, 11.0, 40.0, 1e300, np.inf]]
    )  # fmt: skip
    for length in (0.7, 2.0, 5.0):
        expected = numpy_k0_of_log_r2(log_r2, length)
        offset = k0_offset(length)
        general = np.array([k0_of_log_r2(x, offset) for x in log_r2])
        finite = np.array([k0_of_finite_log_r2(x, offset) for x in log_r2])
        np.testing.assert_array_equal(general, expected)
        np.testing.assert_array_equal(finite, expected)
        assert np.isnan(k0_of_log_r2(np.nan, offset))
