"""The departures from the paper (agent.Departures) change the sample costs and the command as
they say, on constructed cases: the reference's costs term by term, the compiled command's
direction."""

from dataclasses import replace

import numpy as np
import pytest

from reference.controller import ReferenceController, sanitised
from vgswarm.agent import PAPER_DEPARTURES, Departures, VgrnController, VgrnParams
from vgswarm.behavior import APPROACHING, DEPARTING, KEEPING
from vgswarm.errors import ConfigError
from vgswarm.grn.field import prepare_sources, sig, sum_prepared
from vgswarm.grn.pattern import pattern_field
from vgswarm.interface import Mission, Perception
from vgswarm.registry import make_controller

MISSION = Mission(
    control_dt=0.05, max_speed=5.0, min_speed=0.0, safe_distance=3.0, altitude=2.0,
    sensing_range=20.0,
)  # fmt: skip


def _scene(target=(0.0, 8.0), neighbour=(0.6, 0.5)) -> Perception:
    """One drone, a target ahead and a neighbour close by on its right (None: no neighbour)."""
    return Perception(
        0.0,
        np.array([[[*target, 0.0]]]),
        np.ones((1, 1), bool),
        np.array([[[*(neighbour or (0.0, 0.0)), 0.0]]]),
        np.full((1, 1), neighbour is not None),
        np.zeros((1, 0, 3)),
        np.zeros((1, 0)),
        np.zeros((1, 0), bool),
        np.zeros((1, 3)),
        None,
    )


def _costs(departures: Departures, state: int = APPROACHING, p: Perception | None = None):
    """The reference's sample costs of the scene's drone in ``state``, and its upper layer."""
    ctrl = ReferenceController(replace(VgrnParams(), departures=departures))
    ctrl.reset(1, MISSION, np.random.default_rng(0))
    p = sanitised(p or _scene(), ctrl.params.motion.neighbour_max_dz_m)
    tracking, seen = ctrl.track(p)
    up = ctrl.upper_layer(p, tracking, seen)
    ctrl.state = np.array([state], np.int8)
    return ctrl.costs(p, up)[0], up, ctrl, p


def _pattern_m(ctrl, up) -> np.ndarray:
    fp = ctrl.params.field
    return pattern_field(ctrl.samples, up["targets"], up["pattern_mask"], up["obstacles"],
                         up["radius"], up["omask"], fp)[0]  # fmt: skip


def _neighbour_n(ctrl, p, length) -> np.ndarray:
    fp = ctrl.params.field
    src = prepare_sources(p.neighbours, p.neighbour_mask, length, fp.neighbour_radius_m)
    return sum_prepared(ctrl.samples, src)[0]


def test_the_paper_cost_is_the_fused_m_with_the_neighbours_inside():
    cost, up, ctrl, p = _costs(replace(PAPER_DEPARTURES, safety_filter=True))
    fp = ctrl.params.field
    n_sum = _neighbour_n(ctrl, p, fp.neighbour_length_m)
    expected = _pattern_m(ctrl, up) - sig(0.0, fp.theta, fp.k) + sig(n_sum**2, fp.theta, fp.k)
    np.testing.assert_allclose(cost, expected, rtol=0, atol=1e-12)
    # near the neighbour the neighbour term raises M; far from it, it adds (almost) nothing
    d = np.hypot(*(ctrl.samples - [0.6, 0.5]).T)
    lift = expected - _pattern_m(ctrl, up)
    assert lift[d < 0.5].min() > 0.05 and lift[d > 3.0].max() < 1e-3
    # C_C holds the neighbour term too
    _, ours_up, _, _ = _costs(Departures())
    assert up["c_c"][0] > ours_up["c_c"][0] + 0.01


def test_metre_costs_off_is_m_itself_in_every_engaged_state():
    only_shape = Departures(spreading=False, hazard=False, metre_costs=False)
    for state in (APPROACHING, DEPARTING):
        cost, up, ctrl, _ = _costs(only_shape, state)
        np.testing.assert_allclose(cost, _pattern_m(ctrl, up), rtol=0, atol=1e-12)
    ours, up, ctrl, _ = _costs(Departures(spreading=False, hazard=False), DEPARTING)
    np.testing.assert_allclose(ours, -(_pattern_m(ctrl, up) - up["c_c"][0]) / up["g"][0])


def test_spreading_off_removes_exactly_the_spreading_term():
    ours, _, ctrl, p = _costs(Departures())
    without, _, _, _ = _costs(Departures(spreading=False))
    spread = ctrl.params.motion.w_spread * _neighbour_n(ctrl, p, ctrl.params.motion.spread_length_m)
    np.testing.assert_allclose(ours - without, spread, rtol=0, atol=1e-9)
    assert spread.min() > 0


def test_hazard_off_removes_the_hazard_term_and_the_forbidden_samples():
    ours, _, ctrl, _ = _costs(Departures())
    without, _, _, _ = _costs(Departures(hazard=False))
    d = np.hypot(*(ctrl.samples - [0.6, 0.5]).T)
    inside = d < ctrl.params.motion.neighbour_clearance_m
    assert inside.any()
    assert (ours - without)[inside].min() >= ctrl.params.motion.forbidden_cost
    assert (ours - without)[~inside].max() < ctrl.params.motion.forbidden_cost
    assert without.max() < 10.0  # no sample is forbidden any more


def _command(controller: str, scene: Perception, ticks: int = 3, **params) -> np.ndarray:
    ctrl = make_controller(controller, params=params or None)
    ctrl.reset(1, MISSION, np.random.default_rng(0))
    for _ in range(ticks):  # INIT, SEARCHING, then engaged
        cmd = ctrl.act(scene, np.ones(1, bool))
    return cmd


def test_compiled_paper_cost_descends_m_even_when_departing():
    """Inside the safe disc (DEPARTING) our cost climbs M, away from the target; the paper's
    minimum of M leads towards it."""
    inside = _scene(target=(0.0, 2.0), neighbour=(9.0, -9.0))
    ours = _command("vgrn", inside)
    paper = _command("vgrn", inside, **{"departures.metre_costs": False})
    assert ours.state[0] == paper.state[0] == DEPARTING
    assert ours.velocity[0, 1] < 0 < paper.velocity[0, 1]


def test_compiled_safety_filter_switch():
    """A neighbour 0.9 m ahead on the way to the target: with the filter the drone does not
    close on it; without, it does."""
    ahead = _scene(target=(0.0, 9.0), neighbour=(0.0, 0.9))
    with_filter = _command("vgrn_paper_safety", ahead)
    without = _command("vgrn_paper", ahead)
    assert with_filter.velocity[0, 1] <= 0.0 < without.velocity[0, 1]


def test_registered_paper_variants_and_bad_parameters():
    assert make_controller("vgrn_paper").params.departures == PAPER_DEPARTURES
    safe = make_controller("vgrn_paper_safety").params.departures
    assert safe == replace(PAPER_DEPARTURES, safety_filter=True)
    assert make_controller("vgrn").params == VgrnParams()
    assert make_controller("vgrn_paper").name == "vgrn_paper"
    assert isinstance(make_controller("vgrn"), VgrnController)
    for params, message in (
        ({"departures.nope": False}, "unknown V-GRN parameter 'departures.nope'"),
        ({"departures.spreading": "maybe"}, "expected true or false"),
        ({"field.target_length_m": float("nan")}, "must be finite"),
        ({"field.neighbour_length_m": 1e6}, "1e-6 diffusion lengths"),
    ):
        with pytest.raises(ConfigError, match=message):
            make_controller("vgrn", params=params)
    with pytest.raises(ConfigError, match="baseline"):
        make_controller("baseline", params={"field.theta": 0.4})
    off = make_controller("vgrn", params={"departures.spreading": "false"}).params
    assert off.departures.spreading is False


def test_compiled_contour_terms_switch():
    """A drone keeping just outside the contour, no neighbour: the settling term alone moves it
    (towards the contour); with the contour terms off eq. 10 gives it no step at all."""
    near = _scene(target=(0.0, 3.25), neighbour=None)
    ours = _command("vgrn", near)
    off = _command("vgrn", near, **{"departures.contour_terms": False})
    assert ours.state[0] == off.state[0] == KEEPING
    assert ours.velocity[0, 1] > 0.05
    np.testing.assert_array_equal(off.velocity[0], 0.0)


def test_paper_variants_drop_the_stretch_limit_and_only_it_may_be_infinite():
    from vgswarm.agent import override_params

    assert make_controller("vgrn").params.pattern.max_stretch_m == 0.7
    for name in ("vgrn_paper", "vgrn_paper_safety"):
        assert make_controller(name).params.pattern.max_stretch_m == np.inf
    unlimited = override_params(VgrnParams(), {"pattern.max_stretch_m": "inf"})
    assert unlimited.pattern.max_stretch_m == np.inf
    with pytest.raises(ConfigError, match=r"must be finite$"):
        override_params(VgrnParams(), {"field.theta": "inf"})
