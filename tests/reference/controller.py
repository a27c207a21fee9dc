"""The V-GRN controller tick in plain NumPy, step by step as the paper and docs/vgrn.md tell it.

The reference of :mod:`vgswarm.compiled.controller` (which :class:`vgswarm.agent.VgrnController`
runs): same inputs, same state, same command, to rounding. Vectorised over drones, no caches
beyond the model's own C_P reuse rule (``pattern_reuse_m``) and no fast paths.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from vgswarm.agent import BRAKE_SHARE, VgrnParams, rim_slope
from vgswarm.behavior import APPROACHING, DEPARTING, FAILED, INIT, KEEPING, SEARCHING, FsmParams
from vgswarm.compiled.controller import MIN_PILLAR_RADIUS_M
from vgswarm.grn.field import prepare_sources, sig, source_sum, sum_prepared
from vgswarm.grn.motion import SamplingParams, sample_points
from vgswarm.grn.pattern import entrapping_pattern, pattern_field, pattern_params_for
from vgswarm.interface import Behaviour, Command, Mission, Perception


def norm(a: np.ndarray, axis: int = -1, keepdims: bool = False) -> np.ndarray:
    return np.sqrt(np.sum(a * a, axis=axis, keepdims=keepdims))


# ------------------------------------------------------------------ perception
def compact(keep: np.ndarray, positions: np.ndarray, radius: np.ndarray):
    """Gather the kept objects of every row to the front (order kept) and drop the columns
    nobody keeps; when some row keeps every column nothing moves."""
    width = int(keep.sum(axis=1).max(initial=0))
    if width == keep.shape[1]:
        return positions, radius, keep
    order = np.argsort(~keep, axis=1, kind="stable")[:, :width]
    rows = np.arange(keep.shape[0])[:, None]
    return positions[rows, order], radius[rows, order], keep[rows, order]


def sanitised(p: Perception, max_dz: float) -> Perception:
    """Mask objects with non-finite estimates, give pillars a positive radius, drop padding
    columns (at least one target column stays), and mask neighbours far above or below: they
    neither hold a place on the pattern nor block the way at the drone's own height."""
    tmask = p.target_mask & np.isfinite(p.targets).all(axis=-1)
    nmask = p.neighbour_mask & np.isfinite(p.neighbours).all(axis=-1)
    omask = p.obstacle_mask & np.isfinite(p.obstacles).all(axis=-1) & np.isfinite(p.obstacle_radius)
    radius = np.where(omask, np.maximum(p.obstacle_radius, MIN_PILLAR_RADIUS_M), 1.0)
    targets, _, tmask = compact(tmask, p.targets, tmask.astype(float))
    neighbours, _, nmask = compact(nmask, p.neighbours, nmask.astype(float))
    obstacles, radius, omask = compact(omask, p.obstacles, radius)
    if targets.shape[1] == 0:
        targets, tmask = np.zeros((p.n_drones, 1, 3)), np.zeros((p.n_drones, 1), dtype=bool)
    nmask = nmask & (np.abs(neighbours[..., 2]) < max_dz)
    return replace(
        p, targets=targets, target_mask=tmask, neighbours=neighbours, neighbour_mask=nmask,
        obstacles=obstacles, obstacle_radius=radius, obstacle_mask=omask,
    )  # fmt: skip


def within(points: np.ndarray, centres: np.ndarray, reach: np.ndarray) -> np.ndarray:
    """(B, P): point p lies within ``reach (B, K)`` (> 0) of some centre ``(B, K, 2|3)``."""
    d2 = np.sum((points[None, :, None, :] - centres[:, None, :, :2]) ** 2, axis=-1)
    return ((d2 < (reach * reach)[:, None, :]) & (reach > 0)[:, None, :]).any(axis=-1)


# ------------------------------------------------------------------ FSM (paper Fig. 6)
def next_state(previous, tracking, offset_m, started, failed, params: FsmParams) -> np.ndarray:
    """KEEPING within the hysteresis band of the contour (entered within ``keep_enter_m``, left
    beyond ``keep_exit_m``), else APPROACHING outside, DEPARTING inside; SEARCHING without a
    target; INIT until started and always through SEARCHING; FAILED is absorbing."""
    band = np.where(previous == KEEPING, params.keep_exit_m, params.keep_enter_m)
    offset = np.where(tracking, offset_m, 0.0)
    engaged = np.where(
        np.abs(offset) <= band, KEEPING, np.where(offset > 0, APPROACHING, DEPARTING)
    )
    out = np.where(tracking, engaged, SEARCHING)
    out = np.where(started, out, INIT)
    out = np.where(started & (previous == INIT), SEARCHING, out)
    out = np.where(failed | (previous == FAILED), FAILED, out)
    return out.astype(np.int8)


# ------------------------------------------------------------------ lower layer
def best_direction(cost: np.ndarray, params: SamplingParams, climb=None) -> np.ndarray:
    """Index of the direction whose cost summed over the circles is lowest (first on ties);
    with ``climb (B, 2)``, directions with a positive part along it do not compete."""
    summed = cost.reshape(cost.shape[0], params.n_directions, params.n_circles).sum(axis=2)
    if climb is not None:
        theta = params.angles
        up = climb[:, 0:1] * np.sin(theta)[None] + climb[:, 1:2] * np.cos(theta)[None] > 0.0
        summed = np.where(up, np.inf, summed)
    return np.argmin(summed, axis=1)


def eq10_velocity(theta, step, dh, k) -> np.ndarray:
    """Paper eq. 10: ``v = [k s sin(theta), k s cos(theta), k dh]`` in the body frame."""
    return np.column_stack([k * step * np.sin(theta), k * step * np.cos(theta), k * dh])


def safety_filter(velocity, p: Perception, neighbour_radius_m, obstacle_margin_m, gain,
                  lead_s=0.0, brake2=np.inf, target_keep_out_m=0.0):  # fmt: skip
    """Every intruder (a neighbour closer than ``neighbour_radius_m``, a pillar whose surface is
    closer than ``obstacle_margin_m``, a target closer than ``target_keep_out_m``) bounds the
    horizontal speed towards it: none once inside, and with a response time ``lead_s`` no more
    than the speed that still stops, braking at ``brake2 / 2`` after ``lead_s``, within the
    room left to its radius: from the nearer of where it is and where it will be when a
    command takes effect (the drone's own motion over ``lead_s`` taken away); half of that
    room for a neighbour, which brakes for the other half.

    Per kind (neighbours, pillars, targets, in that order) the speed towards each is cut to
    its bound, then the drone is pushed away by ``gain`` times each one's depth inside; the
    result is then brought within every bound at once (:func:`nearest_within`), since a
    later cut or push can give speed back towards an earlier intruder."""
    lead = p.own_velocity[:, :2] * lead_s
    lead = np.where(np.isfinite(lead), lead, 0.0)
    out = velocity.copy()
    neighbour_radius = np.full(p.neighbour_mask.shape, neighbour_radius_m)
    pillar_radius = obstacle_margin_m + p.obstacle_radius
    target_radius = np.full(p.target_mask.shape, target_keep_out_m)
    kinds = ((p.neighbours, p.neighbour_mask, neighbour_radius, 0.5),
             (p.obstacles, p.obstacle_mask, pillar_radius, 1.0),
             (p.targets, p.target_mask, target_radius, 1.0))  # fmt: skip
    for i in range(out.shape[0]):
        v = out[i].copy()
        units, bounds = [], []
        for positions, mask, radius, share in kinds:
            push = np.zeros(2)
            for k in np.nonzero(mask[i])[0]:
                now = positions[i, k, :2]
                dist = float(np.hypot(*now))
                depth = radius[i, k] - dist
                room = -depth
                if lead_s > 0:
                    room = share * (min(dist, float(np.hypot(*(now - lead[i])))) - radius[i, k])
                unit = now / max(dist, 1e-9)
                towards = float(v @ unit)
                allowed = _stoppable(room, lead_s, brake2)
                if towards > allowed:
                    v = v - (towards - allowed) * unit
                if depth > 0:
                    push += gain * depth * unit
                units.append(unit)
                bounds.append(allowed)
            v = v - push
        out[i] = nearest_within(v, np.array(units).reshape(-1, 2), np.array(bounds))
    return out


def nearest_within(v: np.ndarray, units: np.ndarray, bounds: np.ndarray) -> np.ndarray:
    """The point nearest to ``v`` with ``units @ x <= bounds`` (bounds >= 0, so 0 is one): in
    2-D, ``v`` itself, its projection onto one bound's line or the crossing of two lines,
    whichever of those meeting every bound is nearest (0 if rounding leaves none)."""

    def meets(x):
        return bool(np.all(units @ x <= bounds + 1e-9))

    if meets(v):
        return v
    finite = np.isfinite(bounds)
    candidates = [v - (v @ u - b) * u for u, b in zip(units[finite], bounds[finite], strict=True)]
    idx = np.flatnonzero(finite)
    for a in range(idx.size):
        for c in range(a + 1, idx.size):
            lines = units[[idx[a], idx[c]]]
            if abs(np.linalg.det(lines)) >= 1e-12:
                candidates.append(np.linalg.solve(lines, bounds[[idx[a], idx[c]]]))
    feasible = [x for x in candidates if meets(x)]
    if not feasible:
        return np.zeros(2)
    return min(feasible, key=lambda x: float(np.sum((x - v) ** 2)))


def _stoppable(room: float, lead_s: float, brake2: float) -> float:
    """Fastest approach that stops within ``room`` after ``lead_s``, braking at brake2 / 2."""
    if not room > 0:
        return 0.0
    if not lead_s > 0:
        return np.inf
    a = 0.5 * brake2
    return a * (np.sqrt(lead_s**2 + 2 * room / a) - lead_s)


def central_gradient(probe: np.ndarray, h: float) -> np.ndarray:
    """Gradient (B, 2) from a field sampled at the probe points [0, +x, -x, +y, -y]."""
    return np.column_stack([probe[:, 1] - probe[:, 2], probe[:, 3] - probe[:, 4]]) / (2 * h)


class LevelReuse:
    """The C_P reuse rule: a row's level is searched again when its objects, their radii or its
    number of targets (> 1: grouping depends on the observer) changed, or when its
    target-relative scene moved by more than ``reuse_m`` since it was last searched."""

    def __init__(self, reuse_m: float) -> None:
        self.reuse_m = reuse_m
        self.old: dict | None = None

    def level(self, targets, tmask, obstacles, radius, omask, fp, pp):
        n = targets.shape[0]
        anchor = targets[np.arange(n), np.argmax(tmask, axis=1), :2]
        key = {
            "t": np.where(tmask[..., None], targets[..., :2] - anchor[:, None], 0.0),
            "o": np.where(omask[..., None], obstacles[..., :2] - anchor[:, None], 0.0),
            "r": np.where(omask, radius, 0.0),
            "tm": tmask,
            "om": omask,
        }
        old = self.old
        if old is None or old["t"].shape != key["t"].shape or old["o"].shape != key["o"].shape:
            stale = np.ones(n, bool)
            level, enclosed = np.full(n, np.nan), np.zeros(tmask.shape, bool)
        else:
            moved = np.maximum(
                np.abs(key["t"] - old["t"]).max(axis=(1, 2), initial=0.0),
                np.abs(key["o"] - old["o"]).max(axis=(1, 2), initial=0.0),
            )
            changed = (
                (tmask != old["tm"]).any(axis=1)
                | (omask != old["om"]).any(axis=1)
                | (np.abs(key["r"] - old["r"]).max(axis=1, initial=0.0) > 1e-9)
                | (tmask.sum(axis=1) > 1)
            )
            stale = changed | (moved > self.reuse_m)
            level, enclosed = old["level"].copy(), old["enclosed"].copy()
            # the key moves only on a new search, so a slow drift cannot creep past reuse_m
            for name in ("t", "o"):
                key[name] = np.where(stale[:, None, None], key[name], old[name])
        rows = np.flatnonzero(stale & tmask.any(axis=1))
        if rows.size:
            pat = entrapping_pattern(
                targets[rows], tmask[rows], obstacles[rows], radius[rows], omask[rows], fp, pp
            )
            level[rows], enclosed[rows] = pat.level, pat.enclosed
        level[~tmask.any(axis=1)] = np.nan
        enclosed[~tmask.any(axis=1)] = False
        self.old = {**key, "level": level, "enclosed": enclosed}
        return level, enclosed


class ReferenceController:
    """:class:`vgswarm.agent.VgrnController` in NumPy (same state attributes).

    ``params.departures`` switches our departures from the paper (:class:`vgswarm.agent.
    Departures`): off, the neighbours' sig(N^2) is inside M, the cost is M itself, there is no
    spreading, hazard, settling, slide or safety filter."""

    name = "vgrn"

    def __init__(self, params: VgrnParams | None = None) -> None:
        self.params = params or VgrnParams()
        dp, mp = self.params.departures, self.params.motion
        self.w_spread = mp.w_spread if dp.spreading else 0.0
        self.w_hazard = mp.w_hazard if dp.hazard else 0.0
        self.forbidden_cost = mp.forbidden_cost if dp.hazard else 0.0
        self.settle_gain = mp.settle_gain if dp.contour_terms else 0.0
        self.slide_gain = mp.keep_gain if dp.contour_terms else 0.0
        self.samples = sample_points(self.params.sampling)
        h = self.params.motion.gradient_step_m
        self.probe = np.array([[0.0, 0.0], [h, 0.0], [-h, 0.0], [0.0, h], [0.0, -h]])

    def reset(self, n: int, mission: Mission, rng: np.random.Generator) -> None:
        self.mission, self.rng = mission, rng
        self.pattern_params = pattern_params_for(mission.safe_distance, self.params.pattern)
        self.state = np.full(n, Behaviour.INIT, dtype=np.int8)
        self.memory = np.zeros((n, 3))
        self.ever_seen = np.zeros(n, bool)
        self.lost_time = np.full(n, np.inf)
        self.goto_memory = np.zeros(n, bool)
        self.heading = np.zeros(n)
        self.search_leg = np.zeros(n)
        self.search_time = np.zeros(n)
        self.levels = LevelReuse(self.params.motion.pattern_reuse_m)

    def act(self, perception: Perception, active: np.ndarray) -> Command:
        mp = self.params.motion
        n = perception.n_drones
        turn = self.rng.normal(0.0, mp.search_turn_sigma, n)
        p = sanitised(perception, mp.neighbour_max_dz_m)
        tracking, seen = self.track(p)
        up = self.upper_layer(p, tracking, seen)
        started = np.asarray(active, bool)
        self.state = next_state(
            self.state, tracking, up["offset"], started, np.zeros(n, bool), self.params.fsm
        )
        searching = self.state == SEARCHING
        self.search_heading(searching & started, turn)
        climb = self.keep_climb(p, up)
        theta = self.params.sampling.angles[
            best_direction(self.costs(p, up), self.params.sampling, climb)
        ]
        velocity = self.velocity(p, up, theta, tracking)
        return Command(
            velocity=np.where(started[:, None], velocity, 0.0),
            yaw_rate=np.zeros(n),
            state=self.state.copy(),
            extras={
                "c_c": up["c_c"],
                "c_p": up["c_p"],
                "pattern_offset_m": np.where(tracking, up["offset"], np.nan),
            },
        )

    def track(self, p: Perception):
        """Memory moved by odometry, or the nearest target seen; who tracks a target."""
        dt = self.mission.control_dt
        moved = self.memory - p.own_velocity * dt
        if p.own_yaw_rate is not None:
            # the body frame turned by w dt counter-clockwise: world-fixed points turn back
            a = -p.own_yaw_rate * dt
            x, y = moved[:, 0].copy(), moved[:, 1].copy()
            moved[:, 0] = np.cos(a) * x - np.sin(a) * y
            moved[:, 1] = np.sin(a) * x + np.cos(a) * y
        seen = p.target_mask.any(axis=1)
        dist = np.where(p.target_mask, norm(p.targets[..., :2]), np.inf)
        nearest = p.targets[np.arange(p.n_drones), np.argmin(dist, axis=1)]
        self.memory = np.where(seen[:, None], nearest, moved)
        was_tracking = self.ever_seen & ~seen
        self.lost_time = np.where(seen, 0.0, self.lost_time + dt)
        self.ever_seen |= seen
        tracking = seen | (self.ever_seen & (self.lost_time <= self.params.fsm.lost_timeout_s))
        # lost too long: first fly to where the target was last seen, then search
        lost_now = was_tracking & ~tracking & np.isin(self.state, (APPROACHING, DEPARTING, KEEPING))
        self.goto_memory = (self.goto_memory | lost_now) & ~seen
        self.goto_memory &= norm(self.memory[:, :2]) >= self.params.motion.reached_m
        return tracking, seen

    def neighbour_term(self, points: np.ndarray, p: Perception) -> np.ndarray:
        """What the neighbours add to M at ``points``: sig(N^2) - sig(0) of eq. 8 where they
        are inside M (``departures.neighbours_outside_m`` off), else 0."""
        fp = self.params.field
        if self.params.departures.neighbours_outside_m:
            return np.zeros((p.n_drones, len(points)))
        nb = prepare_sources(p.neighbours, p.neighbour_mask, fp.neighbour_length_m,
                             fp.neighbour_radius_m)  # fmt: skip
        n_sum = sum_prepared(points, nb)
        lift = sig(n_sum * n_sum, fp.theta, fp.k) - sig(0.0, fp.theta, fp.k)
        return np.where(n_sum != 0.0, lift, 0.0)

    def rim_cap(self, m, points, targets, pattern_mask, c_p, tracking) -> np.ndarray:
        """M ``(B, P)`` at ``points (P, 2)`` with the pattern's rims (``motion.keep_rims``):
        no more than ``C_P + slope (d - safe distance)``, d the distance to the nearest
        enclosed target, for drones that track one."""
        if not (self.params.motion.keep_rims and self.params.departures.neighbours_outside_m):
            return m
        diff = points[None, :, None, :] - targets[:, None, :, :2]
        r2 = diff[..., 0] * diff[..., 0] + diff[..., 1] * diff[..., 1]
        d = np.sqrt(np.where(pattern_mask[:, None, :], r2, np.inf).min(axis=2))
        slope = rim_slope(self.params.field, self.mission.safe_distance)
        with np.errstate(invalid="ignore"):
            cap = np.minimum(m, c_p[:, None] + slope * (d - self.mission.safe_distance))
        return np.where(tracking[:, None], cap, m)

    def upper_layer(self, p: Perception, tracking, seen) -> dict:
        """C_P of the pattern field (targets seen, else the remembered one; pillars near the
        target), C_C = M(0) and grad M on the same field, and the offset to the contour."""
        fp, mp = self.params.field, self.params.motion
        targets = np.concatenate([p.targets, self.memory[:, None, :]], axis=1)
        tmask = np.concatenate([p.target_mask, (tracking & ~seen)[:, None]], axis=1)
        near_target = norm(p.obstacles[..., :2] - self.memory[:, None, :2]) - p.obstacle_radius
        keep = p.obstacle_mask & tracking[:, None] & (near_target < mp.obstacle_reach_target_m)
        obstacles, radius, omask = compact(keep, p.obstacles, p.obstacle_radius)
        level, enclosed = self.levels.level(
            targets, tmask, obstacles, radius, omask, fp, self.pattern_params
        )
        pattern_mask = tmask & enclosed
        probe = pattern_field(self.probe, targets, pattern_mask, obstacles, radius, omask, fp)
        probe = probe + self.neighbour_term(self.probe, p)
        c_p = np.where(tracking, level, np.nan)
        probe = self.rim_cap(probe, self.probe, targets, pattern_mask, c_p, tracking)
        grad = central_gradient(probe, mp.gradient_step_m)
        g = np.maximum(norm(grad), 1e-12)
        offset = np.where(tracking, (probe[:, 0] - np.nan_to_num(c_p)) / g, 0.0)
        return dict(targets=targets, pattern_mask=pattern_mask, obstacles=obstacles,
                    radius=radius, omask=omask, c_c=probe[:, 0], c_p=c_p, grad=grad, g=g,
                    offset=offset, tracking=tracking)  # fmt: skip

    def search_heading(self, searching, turn) -> None:
        """The search heading's random walk around a leg that reverses every ``search_leg_s``."""
        mp, dt = self.params.motion, self.mission.control_dt
        self.search_time = np.where(searching, self.search_time + dt, 0.0)
        back = self.search_time > mp.search_leg_s
        self.search_leg = np.where(back, self.search_leg + np.pi, self.search_leg)
        self.search_time = np.where(back, 0.0, self.search_time)
        self.heading = np.clip(
            self.heading + turn * np.sqrt(dt), -mp.search_max_turn_rad, mp.search_max_turn_rad
        )

    def costs(self, p: Perception, up: dict) -> np.ndarray:
        """Sample costs (B, D * C) in metres for each drone's state (agent module doc)."""
        fp, mp = self.params.field, self.params.motion
        pts, state, reach_max = self.samples, self.state, float(self.params.sampling.radii[-1])
        # pillars far from the drone add a constant below 1e-6 over the few metres sampled
        near = up["omask"] & (
            norm(up["obstacles"][..., :2]) - up["radius"] < reach_max + mp.sample_obstacle_reach_m
        )
        obs, rad, omask = compact(near, up["obstacles"], up["radius"])
        m = pattern_field(pts, up["targets"], up["pattern_mask"], obs, rad, omask, fp)
        m = m + self.neighbour_term(pts, p)
        m = self.rim_cap(m, pts, up["targets"], up["pattern_mask"], up["c_p"], up["tracking"])
        g = up["g"][:, None]
        rel = (m - up["c_c"][:, None]) / g
        keeping = np.abs(m - np.nan_to_num(up["c_p"])[:, None]) / g
        cost = np.where((state == DEPARTING)[:, None], -rel, keeping)
        cost = np.where((state == APPROACHING)[:, None], rel, cost)
        if not self.params.departures.metre_costs:
            cost = m  # the paper: the lowest sum of M over the circles
        to_memory = self.memory[:, :2] / np.maximum(norm(self.memory[:, :2], keepdims=True), 1e-9)
        head = self.heading + self.search_leg
        wander = np.column_stack([np.sin(head), np.cos(head)])
        direction = np.where(self.goto_memory[:, None], to_memory, wander)
        cost = np.where((state == SEARCHING)[:, None], -(direction @ pts.T), cost)
        nb = prepare_sources(p.neighbours, p.neighbour_mask, mp.spread_length_m,
                             fp.neighbour_radius_m)  # fmt: skip
        hazard = sum_prepared(
            pts,
            prepare_sources(
                p.neighbours, p.neighbour_mask, mp.hazard_length_m, fp.neighbour_radius_m
            ),
        )
        near = p.obstacle_mask & (
            norm(p.obstacles[..., :2]) - p.obstacle_radius < reach_max + 4.0 * mp.hazard_length_m
        )
        obs, rad, omask = compact(near, p.obstacles, p.obstacle_radius)
        if obs.shape[1]:
            hazard = hazard + source_sum(pts, obs, omask, mp.hazard_length_m, rad)
        clear_nb = np.where(p.neighbour_mask, mp.neighbour_clearance_m, -1.0)
        clear_ob = np.where(omask, rad + mp.obstacle_clearance_m, -1.0)
        forbidden = self.forbidden_cost * (
            within(pts, p.neighbours, clear_nb).astype(float) + within(pts, obs, clear_ob)
        )
        return cost + self.w_spread * sum_prepared(pts, nb) + self.w_hazard * hazard + forbidden

    def spread_along(self, p: Perception, up: dict):
        """The contour's normal and tangent at the drone and the spreading pressure along
        the tangent (``w_spread`` times the spreading concentration's derivative)."""
        fp, mp = self.params.field, self.params.motion
        normal = up["grad"] / up["g"][:, None]
        tangent = np.column_stack([-normal[:, 1], normal[:, 0]])
        spread = prepare_sources(p.neighbours, p.neighbour_mask, mp.spread_length_m,
                                 fp.neighbour_radius_m)  # fmt: skip
        spread_grad = central_gradient(sum_prepared(self.probe, spread), mp.gradient_step_m)
        along = self.w_spread * np.sum(spread_grad * tangent, axis=1)
        return normal, tangent, along

    def keep_climb(self, p: Perception, up: dict) -> np.ndarray:
        """Keeping drones (``motion.keep_descend``): the pressure along the contour as a
        vector; a direction with a positive part along it climbs the pressure. Else 0."""
        _, tangent, along = self.spread_along(p, up)
        on = (self.state == KEEPING) & self.params.motion.keep_descend
        return np.where(on[:, None], along[:, None] * tangent, 0.0)

    def velocity(self, p: Perception, up: dict, theta, tracking) -> np.ndarray:
        """Eq. 10 with the dynamic step, the keeping, settling and sliding terms, made safe."""
        mp, m = self.params.motion, self.mission
        state, offset = self.state, up["offset"]
        distance = np.abs(offset)
        decel = min(mp.brake_decel, BRAKE_SHARE * m.max_accel)
        room = np.maximum(distance - mp.brake_margin_m, 0.0)
        if m.response_s > 0:  # stop in the room left after the response time
            t = m.response_s
            braking = decel * (np.sqrt(t * t + 2.0 * room / decel) - t)
        else:
            braking = np.sqrt(2.0 * decel * room)
        step = np.minimum(
            mp.speed_gain * distance, np.maximum(braking, 0.5 * mp.speed_gain * distance)
        )
        step = np.clip(step, m.min_speed, m.max_speed)
        normal, tangent, along = self.spread_along(p, up)
        keep_step = np.clip(mp.keep_gain * np.abs(along), 0.0, mp.keep_max_speed)
        keep_step = np.where(keep_step > mp.keep_deadband_mps, keep_step, 0.0)
        step = np.where(state == KEEPING, keep_step, step)
        step = np.where(state == SEARCHING, min(mp.search_speed, m.max_speed), step)
        dh = np.where(tracking, self.memory[:, 2], 0.0)
        velocity = eq10_velocity(theta, step, mp.vertical_gain * dh, mp.k)
        # keeping: the remaining offset is closed along the normal, settling just outside
        error = offset - mp.settle_bias_m
        settle = np.where(np.abs(error) > mp.settle_deadband_m, -self.settle_gain * error, 0.0)
        velocity[:, :2] += np.where(state == KEEPING, settle, 0.0)[:, None] * normal
        # approaching near the pattern: slide along it already, to close around the target
        near = (state == APPROACHING) & (offset < mp.approach_spread_m)
        closeness = np.clip(1.0 - offset / mp.approach_spread_m, 0.0, 1.0)
        slide = np.clip(-self.slide_gain * along, -mp.keep_max_speed, mp.keep_max_speed)
        velocity[:, :2] += np.where(near, slide * closeness, 0.0)[:, None] * tangent
        if self.params.departures.safety_filter:
            velocity[:, :2] = self.safe(velocity[:, :2], p)
        speed = norm(velocity, axis=1)
        return velocity * np.minimum(1.0, m.max_speed / np.maximum(speed, 1e-9))[:, None]

    def safe(self, velocity: np.ndarray, p: Perception) -> np.ndarray:
        """The safety filter with this controller's settings."""
        mp, m = self.params.motion, self.mission
        return safety_filter(
            velocity,
            p,
            mp.safety_radius_m,
            mp.obstacle_safety_m,
            mp.safety_gain,
            m.response_s,
            2.0 * min(mp.brake_decel, BRAKE_SHARE * m.max_accel),
            mp.target_keep_out_share * m.safe_distance,
        )
