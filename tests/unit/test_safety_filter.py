"""The safety filter meets every intruder's bound at once: a drone squeezed between neighbours,
with a target ahead, never flies towards any of them faster than it can stop for it."""

import numpy as np
import pytest

from reference.controller import _stoppable, nearest_within, safety_filter
from vgswarm.agent import VgrnController
from vgswarm.interface import Mission, Perception

LEAD_S, BRAKE2, KEEP_OUT = 0.4, 6.0, 1.5  # the airsim captor: 0.1 s + 0.3 s, 3 m/s^2, d / 2
# A tick of fast_escape (seed 673228719, captor 4 at 22.75 s, body frame): a neighbour 0.79 m
# ahead-left and one 0.93 m behind-right, both inside the 1.1 m radius, a coasting one and
# two ghosts farther left, one far behind, the fleeing target 5.5 m ahead-right. Cutting the
# speed towards each intruder in turn let the cut for the target (last) and for the neighbour
# behind give back speed towards the one ahead: 1.1 m/s at 0.79 m, and 0.4 s later they touched.
SQUEEZE_NEIGHBOURS = [[-0.15, 0.78, -0.02], [0.54, -0.76, -0.01], [-1.35, 1.69, 0.01],
                      [-2.91, 0.66, -0.02], [-3.05, 0.58, -0.03], [-7.84, 1.07, 0.07]]  # fmt: skip
SQUEEZE_TARGET = [4.66, 2.86, 0.0]
SQUEEZE_VELOCITY = [2.48, 1.48, 0.02]


def _scene(n_rows: int = 1) -> Perception:
    nb = np.array([SQUEEZE_NEIGHBOURS] * n_rows, float)
    return Perception(
        0.0,
        np.array([[SQUEEZE_TARGET]] * n_rows, float),
        np.ones((n_rows, 1), bool),
        nb,
        np.ones(nb.shape[:2], bool),
        np.zeros((n_rows, 0, 3)),
        np.zeros((n_rows, 0)),
        np.zeros((n_rows, 0), bool),
        np.array([SQUEEZE_VELOCITY] * n_rows, float),
        np.zeros(n_rows),
    )


def _bounds(p: Perception, row: int = 0):
    """Each intruder's unit direction and the fastest the drone may fly towards it."""
    lead = p.own_velocity[row, :2] * LEAD_S
    out = []
    for pos, radius, share in [(x[:2], 1.1, 0.5) for x in p.neighbours[row]] + [
        (p.targets[row, 0, :2], KEEP_OUT, 1.0)
    ]:
        dist = np.hypot(*pos)
        room = share * (min(dist, np.hypot(*(pos - lead))) - radius)
        out.append((pos / dist, _stoppable(room, LEAD_S, BRAKE2)))
    return out


@pytest.mark.parametrize("wanted", [(5.0, 0.0), (3.0, 1.0), (0.0, 5.0), (-2.0, 4.0), (4.2, 2.6)])
def test_squeezed_drone_flies_towards_no_intruder_faster_than_it_can_stop(wanted):
    p = _scene()
    out = safety_filter(np.array([wanted]), p, 1.1, 0.6, 2.0, LEAD_S, BRAKE2, KEEP_OUT)[0]
    for unit, allowed in _bounds(p):
        assert out @ unit <= allowed + 1e-9


def test_compiled_squeezed_drone_flies_towards_no_intruder_faster_than_it_can_stop():
    """The same tick through the compiled controller, engaged on the target."""
    mission = Mission(
        control_dt=0.05, max_speed=5.0, min_speed=0.0, safe_distance=3.0, altitude=2.0,
        sensing_range=20.0, response_s=LEAD_S, max_accel=6.0,
    )  # fmt: skip
    ctrl = VgrnController()
    ctrl.reset(1, mission, np.random.default_rng(0))
    p = _scene()
    for _ in range(4):  # INIT, SEARCHING, then engaged
        cmd = ctrl.act(p, np.ones(1, bool))
    v = cmd.velocity[0, :2]
    for unit, allowed in _bounds(p):
        assert v @ unit <= allowed + 1e-9


def test_nearest_within_is_the_nearest_point_that_meets_every_bound():
    """Against a dense grid of velocities, on random sets of bounds (0 always meets them)."""
    rng = np.random.default_rng(3)
    g = np.linspace(-6.0, 6.0, 241)
    grid = np.stack(np.meshgrid(g, g), axis=-1).reshape(-1, 2)
    for _ in range(40):
        k = int(rng.integers(1, 6))
        ang = rng.uniform(0, 2 * np.pi, k)
        units = np.column_stack([np.cos(ang), np.sin(ang)])
        bounds = rng.choice([0.0, 0.5, 2.0, np.inf], k) * rng.uniform(0.5, 1.0, k)
        v = rng.uniform(-5.0, 5.0, 2)
        out = nearest_within(v, units, bounds)
        assert np.all(units @ out <= bounds + 1e-9)
        ok = np.all(grid @ units.T <= bounds + 1e-12, axis=1)
        best = np.min(np.sum((grid[ok] - v) ** 2, axis=1))
        assert np.sum((out - v) ** 2) <= best + 1e-12
