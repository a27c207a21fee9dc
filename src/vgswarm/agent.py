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
from typing import Any

import numpy as np

from vgswarm.behavior import FsmParams, next_state
from vgswarm.errors import ConfigError
from vgswarm.grn.field import FieldParams, source_sum
from vgswarm.grn.motion import SamplingParams, best_direction, eq10_velocity, sample_points
from vgswarm.grn.pattern import PatternParams, entrapping_pattern, pattern_field
from vgswarm.interface import Behaviour, Command, Mission, Perception

_TRACKING = (Behaviour.APPROACHING, Behaviour.DEPARTING, Behaviour.KEEPING)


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


class VgrnController:
    """The V-GRN controller of every captor; row ``i`` uses drone ``i``'s perception only."""

    name = "vgrn"

    def __init__(self, params: VgrnParams | None = None) -> None:
        self.params = params or VgrnParams()
        self._samples = sample_points(self.params.sampling)
        h = self.params.motion.gradient_step_m
        self._probe = np.array([[0.0, 0.0], [h, 0.0], [-h, 0.0], [0.0, h], [0.0, -h]])

    def reset(self, n_drones: int, mission: Mission, rng: np.random.Generator) -> None:
        self.mission = mission
        self.rng = rng
        self.pattern_params = replace(self.params.pattern, safe_distance_m=mission.safe_distance)
        self.state = np.full(n_drones, Behaviour.INIT, dtype=np.int8)
        self.memory = np.zeros((n_drones, 3))
        self.ever_seen = np.zeros(n_drones, dtype=bool)
        self.lost_time = np.full(n_drones, np.inf)
        self.heading = np.zeros(n_drones)  # search heading wander around the leg (rad)
        self.search_leg = np.zeros(n_drones)  # leg direction from the nose (rad)
        self.search_time = np.zeros(n_drones)
        self.goto_memory = np.zeros(n_drones, dtype=bool)
        self._cache: dict[str, np.ndarray] | None = None

    # ------------------------------------------------------------------ memory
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

    def act(self, perception: Perception, active: np.ndarray) -> Command:
        prm, mp, m = self.params, self.params.motion, self.mission
        n = perception.n_drones
        dt = m.control_dt
        perception = _sanitised(perception)
        self._propagate_memory(perception)

        targets, tmask = perception.targets, perception.target_mask
        seen = tmask.any(axis=1)
        if targets.shape[1]:
            dist = np.where(tmask, np.linalg.norm(targets[..., :2], axis=-1), np.inf)
            nearest = targets[np.arange(n), np.argmin(dist, axis=1)]
            self.memory = np.where(seen[:, None], nearest, self.memory)
        was_tracking = self.ever_seen & ~seen
        self.lost_time = np.where(seen, 0.0, self.lost_time + dt)
        self.ever_seen |= seen
        tracking = seen | (self.ever_seen & (self.lost_time <= prm.fsm.lost_timeout_s))
        # Lost too long: first fly to where the target was last seen, then search at random.
        lost_now = was_tracking & ~tracking & np.isin(self.state, _TRACKING)
        self.goto_memory = (self.goto_memory | lost_now) & ~seen
        reached = np.linalg.norm(self.memory[:, :2], axis=1) < mp.reached_m
        self.goto_memory &= ~reached

        # Map used by the upper layer: what is seen, else the remembered target.
        remembered = tracking & ~seen
        map_targets = np.concatenate([targets, self.memory[:, None, :]], axis=1)
        map_mask = np.concatenate([tmask, remembered[:, None]], axis=1)
        # The pattern sees pillars near the target; motion sees pillars near the drone.
        obstacles, oradius, omask = self._pattern_obstacles(perception, tracking)
        level, enclosed = self._pattern_level(map_targets, map_mask, obstacles, oradius, omask)
        # C_C on the same field as C_P: only the target group the pattern is built around.
        pattern_mask = map_mask & enclosed
        probe = pattern_field(
            self._probe, map_targets, pattern_mask, obstacles, oradius, omask, prm.field
        )
        c_c = probe[:, 0]
        h = mp.gradient_step_m
        grad = np.column_stack([probe[:, 1] - probe[:, 2], probe[:, 3] - probe[:, 4]]) / (2 * h)
        g = np.maximum(np.linalg.norm(grad, axis=1), 1e-12)
        c_p = np.where(tracking, level, np.nan)
        offset = np.where(tracking, (c_c - np.nan_to_num(c_p)) / g, 0.0)

        started = np.asarray(active, dtype=bool)
        self.state = next_state(self.state, tracking, offset, started, np.zeros(n, bool), prm.fsm)
        state = self.state

        # ---------------------------------------------------------------- lower layer
        pts = self._samples
        # Pillars far from the drone add a constant below 1e-6 over the few metres sampled.
        reach = prm.sampling.radii[-1] + mp.sample_obstacle_reach_m
        near = omask & (np.linalg.norm(obstacles[..., :2], axis=-1) - oradius < reach)
        s_obs, s_rad, s_mask = _compact(near, obstacles, oradius)
        m_pat = pattern_field(pts, map_targets, pattern_mask, s_obs, s_rad, s_mask, prm.field)
        rel = (m_pat - c_c[:, None]) / g[:, None]
        cost = np.where(
            (state == Behaviour.APPROACHING)[:, None],
            rel,
            np.where(
                (state == Behaviour.DEPARTING)[:, None],
                -rel,
                np.abs(m_pat - np.nan_to_num(c_p)[:, None]) / g[:, None],
            ),
        )
        searching = state == Behaviour.SEARCHING
        search_dir = self._search_direction(searching & started)
        search_cost = -(pts @ search_dir.T).T  # (n, P): progress along the search heading
        cost = np.where(searching[:, None], search_cost, cost)
        hazard, spread, forbidden = self._neighbour_and_obstacle_terms(perception, pts)
        cost = cost + mp.w_spread * spread + mp.w_hazard * hazard + forbidden

        idx, _ = best_direction(cost, prm.sampling)
        theta = prm.sampling.angles[idx]

        # Dynamic step s: far from the pattern fast, on it slow, braking so as not to overshoot.
        distance = np.abs(offset)
        # Brake for the distance left after the vehicle's response lag, not the raw distance.
        # Close to the pattern the P-law alone acts (at half gain), so no drone stalls short.
        braking = np.sqrt(2.0 * mp.brake_decel * np.maximum(distance - mp.brake_margin_m, 0.0))
        step = np.minimum(
            mp.speed_gain * distance, np.maximum(braking, 0.5 * mp.speed_gain * distance)
        )
        step = np.clip(step, m.min_speed, m.max_speed)
        # Keeping: step from the spreading pressure, the neighbour-field gradient along the
        # contour; it vanishes when neighbours are evenly spaced on the pattern.
        normal = grad / g[:, None]
        tangent = np.column_stack([-normal[:, 1], normal[:, 0]])
        spread_probe = self._spread_field(perception, self._probe)
        spread_grad = np.column_stack(
            [spread_probe[:, 1] - spread_probe[:, 2], spread_probe[:, 3] - spread_probe[:, 4]]
        ) / (2 * h)
        along = mp.w_spread * np.einsum("ij,ij->i", spread_grad, tangent)
        pressure = np.abs(along)
        keep_step = np.clip(mp.keep_gain * pressure, 0.0, mp.keep_max_speed)
        keep_step = np.where(keep_step > mp.keep_deadband_mps, keep_step, 0.0)
        keeping = state == Behaviour.KEEPING
        step = np.where(keeping, keep_step, step)
        step = np.where(searching, min(mp.search_speed, m.max_speed), step)
        dh = np.where(tracking, self.memory[:, 2], 0.0)
        velocity = eq10_velocity(theta, step, mp.vertical_gain * dh, mp.k)
        # Keeping: the sampled direction moves drones along the contour (the five circles favour
        # chords of it); the remaining offset is closed along the field gradient, normal to it.
        settle_error = offset - mp.settle_bias_m
        settle = np.where(
            np.abs(settle_error) > mp.settle_deadband_m, -mp.settle_gain * settle_error, 0.0
        )
        velocity[:, :2] += np.where(keeping, settle, 0.0)[:, None] * normal
        # Approaching near the pattern (a target that runs keeps drones approaching): spread
        # along the contour already, so the swarm closes around it rather than trailing it.
        near = (state == Behaviour.APPROACHING) & (offset < mp.approach_spread_m)
        closeness = np.clip(1.0 - offset / mp.approach_spread_m, 0.0, 1.0)
        slide = np.clip(-mp.keep_gain * along, -mp.keep_max_speed, mp.keep_max_speed)
        velocity[:, :2] += np.where(near, slide * closeness, 0.0)[:, None] * tangent
        velocity[:, :2] = self._safety_filter(velocity[:, :2], perception)
        speed = np.linalg.norm(velocity, axis=1)
        velocity *= np.minimum(1.0, m.max_speed / np.maximum(speed, 1e-9))[:, None]
        velocity = np.where(started[:, None], velocity, 0.0)
        return Command(
            velocity=velocity,
            yaw_rate=np.zeros(n),
            state=state.copy(),
            extras={
                "c_c": c_c,
                "c_p": c_p,
                "pattern_offset_m": np.where(tracking, offset, np.nan),
            },
        )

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
        self.heading = self.heading + self.rng.normal(0.0, mp.search_turn_sigma, len(searching)) * (
            np.sqrt(dt)
        )
        self.heading = np.clip(self.heading, -mp.search_max_turn_rad, mp.search_max_turn_rad)
        heading = self.heading + self.search_leg
        wander = np.column_stack([np.sin(heading), np.cos(heading)])
        to_memory = self.memory[:, :2] / np.maximum(
            np.linalg.norm(self.memory[:, :2], axis=1, keepdims=True), 1e-9
        )
        return np.where(self.goto_memory[:, None], to_memory, wander)

    def _pattern_level(self, targets, target_mask, obstacles, radius, obstacle_mask):
        """C_P and the enclosed targets per drone, recomputed only where the scene changed.

        The pattern field has no neighbours, so C_P depends only on where targets and pillars
        are relative to each other, not on where the drone is: a drone flying past a static
        scene keeps its level. Rows whose target-relative geometry moved by more than
        ``pattern_reuse_m`` (or whose objects changed) are recomputed.
        """
        mp = self.params.motion
        n = targets.shape[0]
        first = np.argmax(target_mask, axis=1)
        anchor = targets[np.arange(n), first, :2]
        key_t = np.where(target_mask[..., None], targets[..., :2] - anchor[:, None], 0.0)
        key_o = np.where(obstacle_mask[..., None], obstacles[..., :2] - anchor[:, None], 0.0)
        key_r = np.where(obstacle_mask, radius, 0.0)
        has_target = target_mask.any(axis=1)
        cache = self._cache
        if (
            cache is None
            or cache["key_t"].shape != key_t.shape
            or (cache["key_o"].shape != key_o.shape)
        ):
            stale = np.ones(n, dtype=bool)
            level = np.full(n, np.nan)
            enclosed = np.zeros(target_mask.shape, dtype=bool)
        else:
            level, enclosed = cache["level"].copy(), cache["enclosed"].copy()
            moved = np.maximum(
                np.abs(key_t - cache["key_t"]).max(axis=(1, 2), initial=0.0),
                np.abs(key_o - cache["key_o"]).max(axis=(1, 2), initial=0.0),
            )
            changed = (
                (target_mask != cache["target_mask"]).any(axis=1)
                | (obstacle_mask != cache["obstacle_mask"]).any(axis=1)
                | (np.abs(key_r - cache["key_r"]).max(axis=1, initial=0.0) > 1e-9)
                | (target_mask.sum(axis=1) > 1)  # target grouping depends on the observer
            )
            stale = changed | (moved > mp.pattern_reuse_m)
        rows = np.flatnonzero(stale & has_target)
        if rows.size:
            pat = entrapping_pattern(
                targets[rows],
                target_mask[rows],
                obstacles[rows],
                radius[rows],
                obstacle_mask[rows],
                self.params.field,
                self.pattern_params,
            )
            level[rows], enclosed[rows] = pat.level, pat.enclosed
            # Only refreshed rows move their key: slow drift cannot creep past the threshold.
        key_t_new = key_t if cache is None or stale.all() else cache["key_t"].copy()
        key_o_new = key_o if cache is None or stale.all() else cache["key_o"].copy()
        if cache is not None and not stale.all():
            key_t_new[stale], key_o_new[stale] = key_t[stale], key_o[stale]
        level[~has_target] = np.nan
        enclosed[~has_target] = False
        self._cache = {
            "key_t": key_t_new,
            "key_o": key_o_new,
            "key_r": key_r,
            "target_mask": target_mask.copy(),
            "obstacle_mask": obstacle_mask.copy(),
            "level": level,
            "enclosed": enclosed,
        }
        return level, enclosed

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
        surface_target = np.linalg.norm(obs[..., :2] - self.memory[:, None, :2], axis=-1) - rad
        keep = mask & tracking[:, None] & (surface_target < mp.obstacle_reach_target_m)
        return _compact(keep, obs, rad)

    def _safety_filter(self, velocity: np.ndarray, perception: Perception) -> np.ndarray:
        """Remove velocity towards anything inside its safety radius and push away from it.

        The sampled costs already steer clear of neighbours and pillars; this last check also
        covers the normal settling term and the motion of neighbours during the sensing delay.
        """
        mp = self.params.motion
        rel = [perception.neighbours[..., :2], perception.obstacles[..., :2]]
        depth = [
            np.where(
                perception.neighbour_mask,
                mp.safety_radius_m - np.linalg.norm(rel[0], axis=-1),
                -1.0,
            ),
            np.where(
                perception.obstacle_mask,
                mp.obstacle_safety_m + perception.obstacle_radius - np.linalg.norm(rel[1], axis=-1),
                -1.0,
            ),
        ]
        out = velocity.copy()
        for r, d in zip(rel, depth, strict=True):
            if r.shape[1] == 0:
                continue
            inside = d > 0  # (n, K)
            if not inside.any():
                continue
            unit = r / np.maximum(np.linalg.norm(r, axis=-1, keepdims=True), 1e-9)
            # Strip the component towards each intruder (closest first is unnecessary: the
            # projections only ever remove approach speed).
            for k in np.flatnonzero(inside.any(axis=0)):
                towards = np.einsum("ij,ij->i", out, unit[:, k])
                cut = inside[:, k] & (towards > 0)
                out -= np.where(cut, towards, 0.0)[:, None] * unit[:, k]
            out -= ((mp.safety_gain * np.where(inside, d, 0.0))[..., None] * unit).sum(axis=1)
        return out

    def _spread_field(self, perception: Perception, pts: np.ndarray) -> np.ndarray:
        return source_sum(
            pts,
            perception.neighbours,
            perception.neighbour_mask,
            self.params.motion.spread_length_m,
            self.params.field.neighbour_radius_m,
        )

    def _neighbour_and_obstacle_terms(self, perception: Perception, pts: np.ndarray):
        mp, fp = self.params.motion, self.params.field
        nb, nmask = perception.neighbours, perception.neighbour_mask
        obs, orad = perception.obstacles, perception.obstacle_radius
        # Only pillars within reach of the samples can matter for hazard and clearance.
        reach = self.params.sampling.radii[-1] + 4.0 * mp.hazard_length_m
        near = perception.obstacle_mask & (np.linalg.norm(obs[..., :2], axis=-1) - orad < reach)
        obs, orad, omask = _compact(near, obs, orad)
        spread = self._spread_field(perception, pts)
        hazard = source_sum(pts, nb, nmask, mp.hazard_length_m, fp.neighbour_radius_m)
        forbidden = np.zeros_like(hazard)
        if nb.shape[1]:
            close = _within(pts, nb, np.where(nmask, mp.neighbour_clearance_m, -1.0))
            forbidden += close * mp.forbidden_cost
        if obs.shape[1]:
            hazard = hazard + source_sum(pts, obs, omask, mp.hazard_length_m, orad)
            close = _within(pts, obs, np.where(omask, orad + mp.obstacle_clearance_m, -1.0))
            forbidden += close * mp.forbidden_cost
        return hazard, spread, forbidden


def _compact(keep: np.ndarray, positions: np.ndarray, radius: np.ndarray):
    """Gather the kept objects of every row to the front and drop columns nobody keeps."""
    width = int(keep.sum(axis=1).max(initial=0))
    if width == keep.shape[1]:
        return positions, radius, keep
    order = np.argsort(~keep, axis=1, kind="stable")[:, :width]
    return (
        np.take_along_axis(positions, order[..., None], axis=1),
        np.take_along_axis(radius, order, axis=1),
        np.take_along_axis(keep, order, axis=1),
    )


def _within(points: np.ndarray, centres: np.ndarray, reach: np.ndarray) -> np.ndarray:
    """(B, P) bool: point p lies within ``reach (B, K)`` of some centre ``(B, K, 2|3)``."""
    dx = points[None, :, None, 0] - centres[:, None, :, 0]
    dy = points[None, :, None, 1] - centres[:, None, :, 1]
    r2 = np.where(reach > 0, reach * reach, -1.0)[:, None, :]
    return (dx * dx + dy * dy < r2).any(axis=-1)


_MIN_PILLAR_RADIUS_M = 0.05


def _sanitised(p: Perception) -> Perception:
    """Mask objects with non-finite estimates, give pillars a positive radius, and drop the
    padding columns no drone uses (sensors pad to fixed sizes; the field need not pay for it).

    Any sensor may hand over a bad estimate now and then (a fresh track whose radius is not
    known yet); the controller must not fail on it.
    """
    tmask = p.target_mask & np.isfinite(p.targets).all(axis=-1)
    nmask = p.neighbour_mask & np.isfinite(p.neighbours).all(axis=-1)
    omask = p.obstacle_mask & np.isfinite(p.obstacles).all(axis=-1) & np.isfinite(p.obstacle_radius)
    radius = np.where(
        omask, np.maximum(np.nan_to_num(p.obstacle_radius), _MIN_PILLAR_RADIUS_M), 1.0
    )
    targets, _, tmask = _compact(tmask, p.targets, tmask.astype(float))
    neighbours, _, nmask = _compact(nmask, p.neighbours, nmask.astype(float))
    obstacles, radius, omask = _compact(omask, p.obstacles, radius)
    if targets.shape[1] == 0:  # keep one (masked) target column: memory is stored beside it
        targets, tmask = np.zeros((p.n_drones, 1, 3)), np.zeros((p.n_drones, 1), dtype=bool)
    return replace(
        p,
        targets=targets,
        target_mask=tmask,
        neighbours=neighbours,
        neighbour_mask=nmask,
        obstacles=obstacles,
        obstacle_radius=radius,
        obstacle_mask=omask,
    )
