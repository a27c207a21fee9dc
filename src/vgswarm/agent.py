"""One drone's V-GRN controller (paper Fig. 2 and 6), batched over drones.

Per control tick and drone, from that drone's own perception only:

1. **Memory.** The last seen target position is kept in the body frame and moved by the
   drone's own motion (odometry), so a target lost for a moment is still tracked.
2. **Upper layer.** The pattern field M (targets and obstacles, eq. 5-9) gives the pattern
   level C_P (:mod:`vgswarm.grn.pattern`) and the drone's own concentration C_C = M(0).
3. **FSM.** The offset ``(C_C - C_P) / |grad M|`` (metres to the contour, positive outside)
   selects APPROACHING / DEPARTING / KEEPING with hysteresis (:mod:`vgswarm.behavior`).
4. **Lower layer.** Costs on 180 directions x 5 circles (:mod:`vgswarm.grn.motion`); the
   lowest summed cost gives the direction, the state gives the step ``s``, eq. 10 the velocity.

Motion costs, all in metres (field differences divided by ``|grad M|`` at the drone, so that the
terms are comparable however far the target is):

* APPROACHING ``(M - C_C) / g``: descend the pattern field (towards the target);
* DEPARTING ``-(M - C_C) / g``: climb it (away from the target);
* KEEPING ``|M - C_P| / g``: stay on the contour;
* SEARCHING: progress along the search heading (or towards where the target was last seen).

Every state adds ``w_spread * N_spread`` (neighbour concentration with a long diffusion
length, which spreads drones along the pattern) and ``w_hazard * H`` (short-range concentration
of neighbours and pillar surfaces, plus a hard penalty inside the clearance), which keeps drones
apart. Eq. 8's fused M is what sets the pattern and the FSM; the neighbour terms act on motion
only (DESIGN §3), which is why they are separate terms here rather than inside M.
"""

from __future__ import annotations

from dataclasses import dataclass, fields, is_dataclass, replace
from dataclasses import field as dc_field
from typing import Any, NamedTuple

import numpy as np

from vgswarm.behavior import (
    APPROACHING,
    DEPARTING,
    KEEPING,
    SEARCHING,
    FsmParams,
    next_state,
)
from vgswarm.compiled import check_kernels, check_threads
from vgswarm.errors import ConfigError
from vgswarm.geometry import norm
from vgswarm.grn.field import (
    FieldParams,
    PreparedSources,
    prepare_lengths,
    prepare_sources,
    source_sum,
    sum_prepared,
    sum_prepared_many,
)
from vgswarm.grn.motion import SamplingParams, best_direction, eq10_velocity, sample_points
from vgswarm.grn.pattern import (
    PatternParams,
    pattern_params_for,
    pattern_sources,
    prepared_pattern_field,
)
from vgswarm.grn.pattern_cache import PatternLevelCache
from vgswarm.grn.safety import safety_filter
from vgswarm.interface import Behaviour, Command, Mission, Perception
from vgswarm.percepts import compact, sanitised, within

_TRACKING = (APPROACHING, DEPARTING, KEEPING)


@dataclass(frozen=True)
class MotionParams:
    """Weights and speed rule of the lower layer (see module docstring and docs/vgrn.md)."""

    speed_gain: float = 1.5  # 1/s: step s = gain * distance to the pattern (approach/depart)
    keep_gain: float = 10.0  # m/s per unit of spreading pressure while keeping
    keep_max_speed: float = 3.0  # m/s
    keep_deadband_mps: float = 0.05
    pattern_reuse_m: float = 0.02  # reuse C_P while the target-relative scene moved less
    approach_spread_m: float = 3.0  # approaching drones this close to the pattern spread too
    settle_deadband_m: float = 0.05
    settle_bias_m: float = 0.1  # settle just outside the contour: never inside the safe disc
    settle_gain: float = 1.5  # 1/s: normal correction towards the contour while keeping
    brake_decel: float = 3.0  # m/s^2: approach no faster than sqrt(2 a d) at distance d ...
    brake_margin_m: float = 0.5  # ... where d stops this short of the pattern
    spread_length_m: float = 4.0
    neighbour_max_dz_m: float = 1.0  # neighbours farther above/below are ignored for motion
    w_spread: float = 3.0
    hazard_length_m: float = 0.5
    w_hazard: float = 6.0
    neighbour_clearance_m: float = 0.8  # centre distance below which a sample is forbidden
    obstacle_clearance_m: float = 0.45  # surface distance below which a sample is forbidden
    forbidden_cost: float = 1e3
    search_speed: float = 2.0
    search_turn_sigma: float = 0.15  # rad/sqrt(s): random walk of the search heading
    search_max_turn_rad: float = 0.5  # the heading wanders at most this far from its leg
    search_leg_s: float = 20.0  # after this long without a find, sweep back the other way
    safety_radius_m: float = 1.1  # centre distance to a neighbour where the safety filter acts
    obstacle_safety_m: float = 0.6  # surface distance to a pillar where it acts
    safety_gain: float = 2.0  # 1/s push away inside the safety radius
    vertical_gain: float = 1.0  # the k of eq. 10 on dh
    k: float = 1.0  # the scaling factor k of eq. 10
    gradient_step_m: float = 0.05
    reached_m: float = 1.0  # close enough to where the target was last seen
    obstacle_reach_target_m: float = 12.0  # pillars farther from the target do not shape it
    sample_obstacle_reach_m: float = 7.0  # nor, beyond this, the field sampled for motion


@dataclass(frozen=True)
class VgrnParams:
    """Every V-GRN setting; ``pattern.safe_distance_m`` is replaced by the mission's."""

    field: FieldParams = dc_field(default_factory=FieldParams)
    pattern: PatternParams = dc_field(default_factory=PatternParams)
    sampling: SamplingParams = dc_field(default_factory=SamplingParams)
    fsm: FsmParams = dc_field(default_factory=FsmParams)
    motion: MotionParams = dc_field(default_factory=MotionParams)


def override_params(params: VgrnParams, overrides: dict[str, Any]) -> VgrnParams:
    """Return ``params`` with dotted overrides such as ``{"field.theta": 0.4}``."""
    for key, value in overrides.items():
        group, _, name = key.partition(".")
        sub = getattr(params, group, None)
        if not is_dataclass(sub) or name not in {f.name for f in fields(sub)}:
            valid = [
                f"{g.name}.{f.name}"
                for g in fields(params)
                for f in fields(getattr(params, g.name))
            ]
            raise ConfigError(f"unknown V-GRN parameter {key!r}; valid: {', '.join(valid)}")
        try:
            params = replace(
                params, **{group: replace(sub, **{name: type(getattr(sub, name))(value)})}
            )
        except (TypeError, ValueError) as err:
            raise ConfigError(f"V-GRN parameter {key}={value!r}: {err}") from None
    return params


class _UpperLayer(NamedTuple):
    """What the upper layer hands to the FSM and the lower layer, per drone."""

    targets: np.ndarray  # (n, K, 3) map targets (seen, plus the remembered one)
    pattern_mask: np.ndarray  # (n, K) the targets the pattern is built around
    obstacles: np.ndarray  # (n, Ko, 3) pillars that shape the pattern
    obstacle_radius: np.ndarray
    obstacle_mask: np.ndarray
    c_c: np.ndarray  # (n,) M at the drone
    c_p: np.ndarray  # (n,) pattern level, NaN when not tracking
    grad: np.ndarray  # (n, 2) grad M at the drone
    g: np.ndarray  # (n,) |grad M|
    offset: np.ndarray  # (n,) metres to the contour, positive outside
    target_sources: PreparedSources  # the pattern's targets, prepared for the lower layer


class VgrnController:
    """The V-GRN controller of every captor; row ``i`` uses drone ``i``'s perception only."""

    name = "vgrn"

    def __init__(
        self, params: VgrnParams | None = None, kernels: str = "numpy", threads: int = 1
    ) -> None:
        """``kernels="compiled"`` runs each tick in Numba kernels (the same computation, to
        rounding; :mod:`vgswarm.compiled.controller`); ``"numpy"`` needs no extra install.
        ``threads`` > 1 (compiled kernels only) shares the drones' rows of a tick among that
        many threads; the result is the same bit for bit."""
        self.params = params or VgrnParams()
        self.kernels = check_kernels(kernels)
        self.threads = check_threads(threads, self.kernels)
        self._samples = sample_points(self.params.sampling)
        h = self.params.motion.gradient_step_m
        # C_C and the two central differences of the gradient, in one field evaluation.
        self._probe = np.array([[0.0, 0.0], [h, 0.0], [-h, 0.0], [0.0, h], [0.0, -h]])
        self._compiled = None
        if self.kernels == "compiled":
            from vgswarm.compiled.controller import CompiledTick  # needs numba: import late

            self._compiled = CompiledTick(self)

    def reset(self, n_drones: int, mission: Mission, rng: np.random.Generator) -> None:
        self.mission = mission
        self.rng = rng
        self.pattern_params = pattern_params_for(mission.safe_distance, self.params.pattern)
        self.state = np.full(n_drones, Behaviour.INIT, dtype=np.int8)
        self.memory = np.zeros((n_drones, 3))
        self.ever_seen = np.zeros(n_drones, dtype=bool)
        self.lost_time = np.full(n_drones, np.inf)
        self.heading = np.zeros(n_drones)  # search heading wander around the leg (rad)
        self.search_leg = np.zeros(n_drones)  # leg direction from the nose (rad)
        self.search_time = np.zeros(n_drones)
        self.goto_memory = np.zeros(n_drones, dtype=bool)
        self._levels = PatternLevelCache(self.params.motion.pattern_reuse_m)
        if self._compiled is not None:
            self._compiled.reset(self, n_drones)

    def act(self, perception: Perception, active: np.ndarray) -> Command:
        if self._compiled is not None:
            return self._compiled.act(self, perception, active)
        n = perception.n_drones
        perception = sanitised(perception)
        # Neighbours far above or below (one that has landed) neither hold a place on the
        # pattern nor block this drone's way at its own height: spacing around them would
        # leave a sector empty. Collisions are checked in 3D by the simulator regardless.
        level = np.abs(perception.neighbours[..., 2]) < self.params.motion.neighbour_max_dz_m
        perception = replace(perception, neighbour_mask=perception.neighbour_mask & level)
        tracking, seen = self._track(perception)
        up = self._upper_layer(perception, tracking, seen)
        # Neighbours act through two kernels (spreading, hazard), sampled at the motion samples
        # and, for spreading, at the gradient probe: prepare them once.
        neighbour_sources = prepare_lengths(
            perception.neighbours,
            perception.neighbour_mask,
            (self.params.motion.spread_length_m, self.params.motion.hazard_length_m),
            self.params.field.neighbour_radius_m,
        )
        started = np.asarray(active, dtype=bool)
        self.state = next_state(
            self.state, tracking, up.offset, started, np.zeros(n, bool), self.params.fsm
        )
        state = self.state
        theta = self._direction(perception, up, neighbour_sources, state, started)
        velocity = self._velocity(perception, up, neighbour_sources[0], state, theta, tracking)
        velocity = np.where(started[:, None], velocity, 0.0)
        return Command(
            velocity=velocity,
            yaw_rate=np.zeros(n),
            state=state.copy(),
            extras={
                "c_c": up.c_c,
                "c_p": up.c_p,
                "pattern_offset_m": np.where(tracking, up.offset, np.nan),
            },
        )

    # ------------------------------------------------------------------ memory
    def _track(self, perception: Perception) -> tuple[np.ndarray, np.ndarray]:
        """Update the target memory; return who tracks a target and who sees one now."""
        mp, dt = self.params.motion, self.mission.control_dt
        self._propagate_memory(perception)
        targets, tmask = perception.targets, perception.target_mask
        n = perception.n_drones
        seen = tmask.any(axis=1)
        dist = np.where(tmask, norm(targets[..., :2], axis=-1), np.inf)
        nearest = targets[np.arange(n), np.argmin(dist, axis=1)]
        self.memory = np.where(seen[:, None], nearest, self.memory)
        was_tracking = self.ever_seen & ~seen
        self.lost_time = np.where(seen, 0.0, self.lost_time + dt)
        self.ever_seen |= seen
        tracking = seen | (self.ever_seen & (self.lost_time <= self.params.fsm.lost_timeout_s))
        # Lost too long: first fly to where the target was last seen, then search at random.
        lost_now = was_tracking & ~tracking & _is_tracking_state(self.state)
        self.goto_memory = (self.goto_memory | lost_now) & ~seen
        reached = norm(self.memory[:, :2], axis=1) < mp.reached_m
        self.goto_memory &= ~reached
        return tracking, seen

    def _propagate_memory(self, perception: Perception) -> None:
        dt = self.mission.control_dt
        moved = self.memory - perception.own_velocity * dt
        if perception.own_yaw_rate is not None:
            # The body frame turned by w*dt counter-clockwise: world-fixed points turn back.
            a = -perception.own_yaw_rate * dt
            c, s = np.cos(a), np.sin(a)
            x, y = moved[:, 0].copy(), moved[:, 1].copy()
            moved[:, 0] = c * x - s * y
            moved[:, 1] = s * x + c * y
        self.memory = moved

    # ------------------------------------------------------------------ upper layer
    def _upper_layer(self, perception: Perception, tracking, seen) -> _UpperLayer:
        prm, mp = self.params, self.params.motion
        # Map used by the upper layer: what is seen, else the remembered target.
        remembered = tracking & ~seen
        targets = np.concatenate([perception.targets, self.memory[:, None, :]], axis=1)
        mask = np.concatenate([perception.target_mask, remembered[:, None]], axis=1)
        obstacles, oradius, omask = self._pattern_obstacles(perception, tracking)
        level, enclosed = self._levels.level(
            targets, mask, obstacles, oradius, omask, prm.field, self.pattern_params
        )
        # C_C on the same field as C_P: only the target group the pattern is built around.
        pattern_mask = mask & enclosed
        target_sources, obstacle_sources = pattern_sources(
            targets, pattern_mask, obstacles, oradius, omask, prm.field
        )
        probe = prepared_pattern_field(self._probe, target_sources, obstacle_sources, prm.field)
        c_c = probe[:, 0]
        grad = _central_gradient(probe, mp.gradient_step_m)
        g = np.maximum(norm(grad, axis=1), 1e-12)
        c_p = np.where(tracking, level, np.nan)
        offset = np.where(tracking, (c_c - np.nan_to_num(c_p)) / g, 0.0)
        return _UpperLayer(
            targets,
            pattern_mask,
            obstacles,
            oradius,
            omask,
            c_c,
            c_p,
            grad,
            g,
            offset,
            target_sources,
        )

    def _pattern_obstacles(self, perception: Perception, tracking: np.ndarray):
        """Pillars close enough to the tracked target to shape its pattern.

        Beyond ``obstacle_reach_target_m`` a pillar changes the field near the target by less
        than 1e-3; dropping it saves most of the work in long lanes, and keeps the set (hence
        the cached C_P) stable while the drone flies.
        """
        mp = self.params.motion
        obs, rad, mask = perception.obstacles, perception.obstacle_radius, perception.obstacle_mask
        if obs.shape[1] == 0:
            return obs, rad, mask
        surface_target = norm(obs[..., :2] - self.memory[:, None, :2], axis=-1) - rad
        keep = mask & tracking[:, None] & (surface_target < mp.obstacle_reach_target_m)
        return compact(keep, obs, rad)

    # ------------------------------------------------------------------ lower layer
    def _direction(
        self,
        perception: Perception,
        up: _UpperLayer,
        neighbour_sources: list[PreparedSources],
        state,
        started,
    ) -> np.ndarray:
        """The sampled direction (angle from the nose) with the lowest summed cost."""
        prm, mp = self.params, self.params.motion
        pts = self._samples
        # Pillars far from the drone add a constant below 1e-6 over the few metres sampled.
        reach = prm.sampling.radii[-1] + mp.sample_obstacle_reach_m
        near = up.obstacle_mask & (
            norm(up.obstacles[..., :2], axis=-1) - up.obstacle_radius < reach
        )
        s_obs, s_rad, s_mask = compact(near, up.obstacles, up.obstacle_radius)
        near_sources = None
        if s_obs.shape[1]:
            near_sources = prepare_sources(s_obs, s_mask, prm.field.obstacle_length_m, s_rad)
        m_pat = prepared_pattern_field(pts, up.target_sources, near_sources, prm.field)
        g = up.g[:, None]
        rel = (m_pat - up.c_c[:, None]) / g
        cost = np.where(
            (state == APPROACHING)[:, None],
            rel,
            np.where(
                (state == DEPARTING)[:, None],
                -rel,
                np.abs(m_pat - np.nan_to_num(up.c_p)[:, None]) / g,
            ),
        )
        searching = state == SEARCHING
        search_dir = self._search_direction(searching & started)
        search_cost = -(pts @ search_dir.T).T  # (n, P): progress along the search heading
        cost = np.where(searching[:, None], search_cost, cost)
        hazard, spreading, forbidden = self._neighbour_and_obstacle_terms(
            perception, neighbour_sources, pts
        )
        cost = cost + mp.w_spread * spreading + mp.w_hazard * hazard + forbidden
        idx, _ = best_direction(cost, prm.sampling)
        return prm.sampling.angles[idx]

    def _velocity(
        self, perception: Perception, up: _UpperLayer, spread: PreparedSources, state, theta,
        tracking,
    ):  # fmt: skip
        """Eq. 10 with the dynamic step, plus the keeping and spreading terms, made safe."""
        mp, m = self.params.motion, self.mission
        # Dynamic step s: far from the pattern fast, on it slow, braking so as not to overshoot.
        distance = np.abs(up.offset)
        # Brake for the distance left after the vehicle's response lag, not the raw distance.
        # Close to the pattern the P-law alone acts (at half gain), so no drone stalls short.
        braking = np.sqrt(2.0 * mp.brake_decel * np.maximum(distance - mp.brake_margin_m, 0.0))
        step = np.minimum(
            mp.speed_gain * distance, np.maximum(braking, 0.5 * mp.speed_gain * distance)
        )
        step = np.clip(step, m.min_speed, m.max_speed)
        # Keeping: step from the spreading pressure, the neighbour-field gradient along the
        # contour; it vanishes when neighbours are evenly spaced on the pattern.
        normal = up.grad / up.g[:, None]
        tangent = np.column_stack([-normal[:, 1], normal[:, 0]])
        spread_grad = _central_gradient(sum_prepared(self._probe, spread), mp.gradient_step_m)
        along = mp.w_spread * np.einsum("ij,ij->i", spread_grad, tangent)
        keep_step = np.clip(mp.keep_gain * np.abs(along), 0.0, mp.keep_max_speed)
        keep_step = np.where(keep_step > mp.keep_deadband_mps, keep_step, 0.0)
        keeping = state == KEEPING
        step = np.where(keeping, keep_step, step)
        step = np.where(state == SEARCHING, min(mp.search_speed, m.max_speed), step)
        dh = np.where(tracking, self.memory[:, 2], 0.0)
        velocity = eq10_velocity(theta, step, mp.vertical_gain * dh, mp.k)
        # Keeping: the sampled direction moves drones along the contour (the five circles favour
        # chords of it); the remaining offset is closed along the field gradient, normal to it.
        settle_error = up.offset - mp.settle_bias_m
        settle = np.where(
            np.abs(settle_error) > mp.settle_deadband_m, -mp.settle_gain * settle_error, 0.0
        )
        velocity[:, :2] += np.where(keeping, settle, 0.0)[:, None] * normal
        # Approaching near the pattern (a target that runs keeps drones approaching): spread
        # along the contour already, so the swarm closes around it rather than trailing it.
        near = (state == APPROACHING) & (up.offset < mp.approach_spread_m)
        closeness = np.clip(1.0 - up.offset / mp.approach_spread_m, 0.0, 1.0)
        slide = np.clip(-mp.keep_gain * along, -mp.keep_max_speed, mp.keep_max_speed)
        velocity[:, :2] += np.where(near, slide * closeness, 0.0)[:, None] * tangent
        velocity[:, :2] = safety_filter(
            velocity[:, :2], perception, mp.safety_radius_m, mp.obstacle_safety_m, mp.safety_gain
        )
        speed = norm(velocity, axis=1)
        return velocity * np.minimum(1.0, m.max_speed / np.maximum(speed, 1e-9))[:, None]

    def _search_direction(self, searching: np.ndarray) -> np.ndarray:
        """Unit search direction (n, 2) in the body frame: a slowly wandering heading along a
        leg that reverses every ``search_leg_s``, or the remembered target position after a
        loss."""
        mp = self.params.motion
        dt = self.mission.control_dt
        self.search_time = np.where(searching, self.search_time + dt, 0.0)
        sweep_back = self.search_time > mp.search_leg_s
        self.search_leg = np.where(sweep_back, self.search_leg + np.pi, self.search_leg)
        self.search_time = np.where(sweep_back, 0.0, self.search_time)
        turn = self.rng.normal(0.0, mp.search_turn_sigma, len(searching)) * np.sqrt(dt)
        self.heading = np.clip(self.heading + turn, -mp.search_max_turn_rad, mp.search_max_turn_rad)
        heading = self.heading + self.search_leg
        wander = np.column_stack([np.sin(heading), np.cos(heading)])
        to_memory = self.memory[:, :2] / np.maximum(
            norm(self.memory[:, :2], axis=1, keepdims=True), 1e-9
        )
        return np.where(self.goto_memory[:, None], to_memory, wander)

    def _neighbour_and_obstacle_terms(
        self, perception: Perception, neighbour_sources: list[PreparedSources], pts: np.ndarray
    ):
        """Spreading, hazard and forbidden-sample terms of the motion cost at ``pts``."""
        mp = self.params.motion
        reach_max = float(self.params.sampling.radii[-1])
        # the spreading and hazard kernels share the neighbours' distances to the samples
        spreading, hazard = sum_prepared_many(pts, neighbour_sources)
        nb, nmask = perception.neighbours, perception.neighbour_mask
        forbidden = np.zeros_like(hazard)
        if nb.shape[1]:
            # Only a neighbour within the clearance of the outermost circle can forbid a sample.
            close_by = nmask & (norm(nb[..., :2], axis=-1) < reach_max + mp.neighbour_clearance_m)
            if close_by.any():
                c_nb, _, c_mask = compact(close_by, nb, close_by.astype(float))
                close = within(pts, c_nb, np.where(c_mask, mp.neighbour_clearance_m, -1.0))
                forbidden += close * mp.forbidden_cost
        obs, orad = perception.obstacles, perception.obstacle_radius
        # Only pillars within reach of the samples can matter for hazard and clearance.
        reach = reach_max + 4.0 * mp.hazard_length_m
        near = perception.obstacle_mask & (norm(obs[..., :2], axis=-1) - orad < reach)
        obs, orad, omask = compact(near, obs, orad)
        if obs.shape[1]:
            hazard = hazard + source_sum(pts, obs, omask, mp.hazard_length_m, orad)
            close = within(pts, obs, np.where(omask, orad + mp.obstacle_clearance_m, -1.0))
            forbidden += close * mp.forbidden_cost
        return hazard, spreading, forbidden


def _is_tracking_state(state: np.ndarray) -> np.ndarray:
    """``np.isin(state, _TRACKING)`` without its set-up cost (it runs every tick)."""
    out = state == _TRACKING[0]
    for code in _TRACKING[1:]:
        out |= state == code
    return out


def _central_gradient(probe: np.ndarray, h: float) -> np.ndarray:
    """Gradient (B, 2) from a field sampled at the probe points [0, +x, -x, +y, -y]."""
    return np.column_stack([probe[:, 1] - probe[:, 2], probe[:, 3] - probe[:, 4]]) / (2 * h)
