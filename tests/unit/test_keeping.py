"""Keeping on the pattern: the keeping direction never climbs the spreading pressure, and the
pattern's rims hold where a pillar lifts M above C_P inside the safe distance."""

import numpy as np
import scipy.special

from vgswarm.agent import VgrnController, VgrnParams, override_params
from vgswarm.behavior import DEPARTING, KEEPING
from vgswarm.interface import Mission, Perception

MISSION = Mission(
    control_dt=0.05, max_speed=5.0, min_speed=0.0, safe_distance=3.0, altitude=2.0,
    sensing_range=20.0,
)  # fmt: skip


def _perception(target, neighbours=(), pillars=(), radius=0.4):
    nb = np.array([[*p, 0.0] for p in neighbours] or np.zeros((0, 3)), float)
    ob = np.array([[*p, 0.0] for p in pillars] or np.zeros((0, 3)), float)
    return Perception(
        0.0,
        np.array([[[*target, 0.0]]]),
        np.ones((1, 1), bool),
        nb[None],
        np.ones((1, len(nb)), bool),
        ob[None],
        np.full((1, len(ob)), radius),
        np.ones((1, len(ob)), bool),
        np.zeros((1, 3)),
    )


def _ticks(params, perception, n=4):
    ctrl = VgrnController(override_params(VgrnParams(), params))
    ctrl.reset(1, MISSION, np.random.default_rng(0))
    for _ in range(n):
        cmd = ctrl.act(perception, np.ones(1, bool))
    return cmd


def _climb(target, neighbours, velocity):
    """The part of ``velocity`` along the target's circle that runs up the spreading
    pressure (K0 with the spreading length around each neighbour; positive: it climbs)."""
    mp = VgrnParams().motion

    def spread(x):
        return sum(scipy.special.k0(np.hypot(*(x - np.asarray(q))) / mp.spread_length_m)
                   for q in neighbours)  # fmt: skip

    t = np.asarray(target, float)
    tangent = np.array([t[1], -t[0]]) / np.linalg.norm(t)
    h = 1e-4
    rising = spread(h * tangent) - spread(-h * tangent)
    return np.sign(rising) * (velocity @ tangent)


# a drone 3.05 m from the target (keeping) and its neighbours: in each, the best sample over
# the five circles runs against the pressure at the drone
AGAINST = [
    ((-3.044, 0.198), [(-1.89, -1.69), (1.21, 0.85)]),
    ((-2.558, -1.661), [(1.89, 1.27), (1.74, 2.19), (-2.56, -3.7)]),
    ((2.554, 1.667), [(0.66, 3.53), (-0.32, -3.01)]),
    ((0.739, -2.959), [(-3.38, -3.04), (-3.54, 0.04), (3.19, 0.12)]),
    ((0.951, 2.898), [(-2.77, 0.59), (3.32, 0.36), (3.94, 3.42)]),
    ((1.085, -2.851), [(2.12, 1.83), (-2.48, 0.55), (-3.39, 3.34)]),
]


def test_a_keeping_drone_never_heads_up_the_spreading_pressure():
    """Keeping, the step comes from the spreading pressure at the drone; its direction is
    the best sample among those that do not climb that pressure along the contour. Without
    the rule (``motion.keep_descend`` off) these drones run up it at 0.2-1.5 m/s."""
    for target, neighbours in AGAINST:
        p = _perception(target, neighbours)
        on, off = _ticks({}, p), _ticks({"motion.keep_descend": False}, p)
        assert on.state[0] == off.state[0] == KEEPING
        assert _climb(target, neighbours, on.velocity[0, :2]) <= 0.0
        assert _climb(target, neighbours, off.velocity[0, :2]) > 0.2


def test_a_pillar_inside_the_safe_distance_does_not_hold_keepers_inside_it():
    """A pillar 1.8 m from the target lifts M above C_P on the safe circle behind it, so the
    level set runs between the target and the pillar. With the rims the pattern there is the
    safe circle: a drone on it reads offset 0, one 0.4 m inside reads -0.4 m and departs.
    Without them the drone inside reads itself outside its pattern and keeps its place."""
    pillar_from_target = np.array([0.9, -1.6])
    for deg in (290.0, 300.0, 310.0):
        bearing = np.deg2rad(deg)
        for distance in (3.0, 2.6):
            drone = distance * np.array([np.cos(bearing), np.sin(bearing)])
            p = _perception(tuple(-drone), pillars=[tuple(pillar_from_target - drone)])
            rims, none = _ticks({}, p), _ticks({"motion.keep_rims": False}, p)
            offset = rims.extras["pattern_offset_m"][0]
            assert abs(offset - (distance - 3.0)) < 1e-3
            assert rims.state[0] == (KEEPING if distance == 3.0 else DEPARTING)
            if distance < 3.0:
                assert none.extras["pattern_offset_m"][0] > 0.1
                assert none.state[0] == KEEPING


def test_the_rims_change_nothing_in_the_open():
    """Without pillars M is concave in the distance at the safe circle, below the cap: the
    same commands bit for bit, near and far."""
    for target in ((0.0, 3.2), (2.0, -2.0), (0.0, 9.0), (0.5, 1.0)):
        p = _perception(target, neighbours=[(1.5, 0.5)])
        a, b = _ticks({}, p), _ticks({"motion.keep_rims": False}, p)
        assert np.array_equal(a.velocity, b.velocity)
        assert np.array_equal(a.extras["pattern_offset_m"], b.extras["pattern_offset_m"])
