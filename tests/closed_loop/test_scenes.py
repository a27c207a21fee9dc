"""Scenes where the target moves among pillars, under the default airsim profile with vision:
the pattern must follow the target into narrow places and stay within reach of it."""

import numpy as np

from vgswarm.agent import VgrnController
from vgswarm.registry import make_sensor
from vgswarm.results import success_series, summarize
from vgswarm.sim.engine import run_episode
from vgswarm.sim.scenarios import builtin_scenario

# the first seed of `vgswarm suite` (root seed 0)
SEED = 3757552657


def _episode(name):
    spec = builtin_scenario(name)
    return spec, run_episode(spec, SEED, VgrnController(), make_sensor("vision", spec))


def _final_distances(ep):
    n = ep.n_captors
    return np.linalg.norm(ep.position[-1, :n, :2] - ep.position[-1, n, :2], axis=1)


def test_cone_end_is_held_within_the_rows():
    """Once the target has flown into the narrow end of the cone (10 m between the rows, 8 m
    where they end 4 m ahead), every captor stays within 1.5 m of the safe circle (the unlimited
    pattern sent them to 6-8 m, one past the end of the rows) and inside the rows."""
    spec, ep = _episode("conical_lanes")
    assert spec.realism == "airsim"
    n = ep.n_captors
    summary = summarize(ep)
    assert summary["collisions"] == 0
    arrived = ep.time_s >= 36.0  # the target reaches its waypoint at about 35 s
    rel = ep.position[arrived, :n, :2] - ep.position[arrived, n, None, :2]
    dist = np.linalg.norm(rel, axis=-1)
    assert dist.max() <= spec.safe_distance_m + 1.5
    assert dist.min() >= spec.safe_distance_m - 0.8
    # inside the rows: the row end is at |x| = 4, y = 8, and no captor passes it
    assert ep.position[arrived, :n, 1].max() < 8.0
    assert np.abs(_final_distances(ep)).max() <= spec.safe_distance_m + 1.0


def test_road_is_held_at_the_end_after_lanes_and_cone():
    """The target flies from the open through 10 m lanes into the opening cone; the captors
    follow it all the way (the unlimited pattern left two of them 9-16 m behind in the lanes)
    and hold it at the end: the paper criterion at the last tick, every captor within 1 m of
    the ring over the last 2 s, without contact."""
    spec, ep = _episode("road")
    summary = summarize(ep)
    assert summary["collisions"] == 0
    assert summary["success_time_s"] is not None and summary["success_time_s"] < 10.0
    assert success_series(ep)["sector"][-1]
    n = ep.n_captors
    last = ep.time_s >= ep.time_s[-1] - 2.0
    ring = np.linalg.norm(ep.position[last, :n, :2] - ep.position[last, n, None, :2], axis=-1)
    assert np.all(np.abs(ring - spec.safe_distance_m) <= 1.0)
    in_lanes = (ep.position[:, n, 1] > 2.0) & (ep.position[:, n, 1] < 14.0)
    rel = ep.position[in_lanes, :n, :2] - ep.position[in_lanes, n, None, :2]
    assert np.linalg.norm(rel, axis=-1).max() <= spec.safe_distance_m + 2.0  # never left behind
