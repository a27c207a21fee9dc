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
only (docs/vgrn.md), which is why they are separate terms here rather than inside M.

Each departure from the paper's text (neighbours outside M, the costs in metres, spreading,
hazard, the contour terms of eq. 10, the safety filter) is a switch of :class:`Departures`;
the controllers ``vgrn_paper`` and ``vgrn_paper_safety`` (:mod:`vgswarm.registry`) turn them off.

Each step runs in Numba kernels (:mod:`vgswarm.compiled.controller`); ``tests/reference``
holds the same tick in plain NumPy.
"""

from __future__ import annotations

from dataclasses import dataclass, fields, is_dataclass, replace
from dataclasses import field as dc_field
from typing import Any

import numpy as np
import scipy.special

from vgswarm.behavior import FsmParams
from vgswarm.compiled import BlockRunner, check_threads, row_blocks
from vgswarm.compiled import controller as kernels
from vgswarm.compiled import vgrn as tick_kernels
from vgswarm.compiled.calls import KernelCall
from vgswarm.compiled.field import k0_offset, sig
from vgswarm.errors import ConfigError
from vgswarm.grn.field import FieldParams
from vgswarm.grn.motion import SamplingParams, sample_points
from vgswarm.grn.pattern import PatternParams, pattern_params_for
from vgswarm.interface import Behaviour, Command, Mission, Perception

# Python's calls into the controller's kernels (see KernelCall)
_TICK, _PREPARE = KernelCall(tick_kernels.tick), KernelCall(tick_kernels.prepare)
_FINISH_BLOCK, _PATTERN_LEVELS = (
    KernelCall(tick_kernels.finish_block),
    KernelCall(kernels.pattern_levels),
)

# Below this many rows per thread, handing rows to another thread costs more than it saves.
_MIN_ROWS_PER_THREAD = 8
BRAKE_SHARE = 0.75
"""Braking plans on at most this share of the vehicle's acceleration limit (the rest is
margin for the velocity loop's lag and for disturbances)."""


@dataclass(frozen=True)
class MotionParams:
    """Weights and speed rule of the lower layer (see module docstring and docs/vgrn.md)."""

    speed_gain: float = 1.5  # 1/s: step s = gain * distance to the pattern (approach/depart)
    keep_gain: float = 10.0  # m/s per unit of spreading pressure while keeping
    keep_max_speed: float = 3.0  # m/s
    keep_deadband_mps: float = 0.05
    pattern_reuse_m: float = 0.02  # reuse C_P while the target-relative scene moved less
    approach_spread_m: float = 3.0  # approaching drones this close to the pattern spread too
    # the offset's tick-to-tick ranging noise (about 0.1 m) stays inside the deadband, and the
    # gain turns what passes it into less than the 0.3 m/s a stopped captor may move
    settle_deadband_m: float = 0.1
    settle_bias_m: float = 0.1  # settle just outside the contour: never inside the safe disc
    settle_gain: float = 1.0  # 1/s: normal correction towards the contour while keeping
    # keeping: the sampled direction never climbs the spreading pressure along the contour
    keep_descend: bool = True
    # the pattern's contour runs on the safe circle where M there is above C_P: the offset, the
    # FSM and the sample costs use M capped at C_P + slope (d - safe distance) (rim_slope); off
    # where the neighbours are inside M (departures.neighbours_outside_m off)
    keep_rims: bool = True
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
    # no faster towards a target than still stops this share of the safe distance from it
    target_keep_out_share: float = 0.5
    vertical_gain: float = 1.0  # the k of eq. 10 on dh
    k: float = 1.0  # the scaling factor k of eq. 10
    gradient_step_m: float = 0.05
    reached_m: float = 1.0  # close enough to where the target was last seen
    obstacle_reach_target_m: float = 12.0  # pillars farther from the target do not shape it
    sample_obstacle_reach_m: float = 7.0  # nor, beyond this, the field sampled for motion


@dataclass(frozen=True)
class Departures:
    """Which of our departures from the paper's controller are on (docs/vgrn.md, "Departures
    from the paper"). Each is on by default; off is the paper's text. The controller
    ``vgrn_paper`` turns them all off, safety filter included; ``vgrn_paper_safety`` keeps
    the safety filter."""

    # off: eq. 8's sig(N^2) (neighbour_length_m) is inside M at C_C, grad M and the samples
    neighbours_outside_m: bool = True
    # off: the cost of a sample is M itself in every engaged state (the paper's "minimum
    # concentration": the lowest sum of M over the five circles wins)
    metre_costs: bool = True
    # off: no spreading term in the costs and no step from the spreading pressure (keeping
    # drones then move only by the settling term, approaching ones do not slide)
    spreading: bool = True
    # off: no short-range hazard term and no forbidden samples near neighbours and pillars
    hazard: bool = True
    # off: eq. 10 alone: no settling along grad M while keeping, no slide along the contour
    contour_terms: bool = True
    # off: no safety filter after eq. 10 (neighbours, pillars and the target keep-out)
    safety_filter: bool = True


PAPER_DEPARTURES = Departures(
    neighbours_outside_m=False, metre_costs=False, spreading=False, hazard=False,
    contour_terms=False, safety_filter=False,
)  # fmt: skip
"""The paper-literal controller: every departure off."""


@dataclass(frozen=True)
class VgrnParams:
    """Every V-GRN setting; ``pattern.safe_distance_m`` is replaced by the mission's."""

    field: FieldParams = dc_field(default_factory=FieldParams)
    pattern: PatternParams = dc_field(default_factory=PatternParams)
    sampling: SamplingParams = dc_field(default_factory=SamplingParams)
    fsm: FsmParams = dc_field(default_factory=FsmParams)
    motion: MotionParams = dc_field(default_factory=MotionParams)
    departures: Departures = dc_field(default_factory=Departures)


# parameters for which infinity means "no limit"
UNBOUNDED_PARAMS = frozenset({"pattern.max_stretch_m"})


def _parsed(value: Any, like: Any, unbounded: bool = False) -> Any:
    """``value`` as the type of ``like``; a bool only from a bool, 0/1 or true/false; a float
    finite unless ``unbounded`` (then +inf too)."""
    if isinstance(like, bool):
        if isinstance(value, bool):
            return value
        text = str(value).strip().lower()
        if text in ("1", "true", "on", "yes"):
            return True
        if text in ("0", "false", "off", "no"):
            return False
        raise ValueError("expected true or false")
    if isinstance(value, bool):
        raise ValueError(f"expected a {type(like).__name__}, got a bool")
    out = type(like)(value)
    if isinstance(out, float) and not np.isfinite(out) and not (unbounded and out == np.inf):
        raise ValueError("must be finite" + (" or inf" if unbounded else ""))
    return out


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
                params,
                **{
                    group: replace(
                        sub, **{name: _parsed(value, getattr(sub, name), key in UNBOUNDED_PARAMS)}
                    )
                },
            )
        except (TypeError, ValueError) as err:
            raise ConfigError(f"V-GRN parameter {key}={value!r}: {err}") from None
    return params


def rim_slope(fp: FieldParams, safe_distance: float) -> float:
    """The slope of M at the safe distance from a lone target in the open (per metre):
    ``d/dr sig(1 - T^2)``, the slope of the cap that keeps the pattern's rims
    (``motion.keep_rims``). M is concave there, so in the open the cap never acts."""
    a, length = fp.target_radius_m, fp.target_length_m
    r = max(safe_distance, a)
    k0_a = float(scipy.special.k0(a / length))
    t = float(scipy.special.k0(r / length)) / k0_a
    dt = -float(scipy.special.k1(r / length)) / (length * k0_a)
    s = sig(1.0 - t * t, fp.theta, fp.k)
    return float(fp.k * s * (1.0 - s) * (-2.0 * t * dt))


def kernel_settings(params: VgrnParams, mission: Mission) -> kernels.Settings:
    """The kernels' constants for this mission."""
    fp, mp, fsm, dp = params.field, params.motion, params.fsm, params.departures
    reach_max = float(params.sampling.radii[-1])

    def weight(radius: float, length: float) -> float:
        return 1.0 / float(scipy.special.k0(radius / length))

    values = dict(
        dt=mission.control_dt,
        sqrt_dt=np.sqrt(mission.control_dt),
        max_dz=mp.neighbour_max_dz_m,
        lost_timeout=fsm.lost_timeout_s,
        reached=mp.reached_m,
        reach_target=mp.obstacle_reach_target_m,
        reuse=mp.pattern_reuse_m,
        min_pillar=kernels.MIN_PILLAR_RADIUS_M,
        theta=fp.theta,
        ksig=fp.k,
        sig0=sig(0.0, fp.theta, fp.k),
        rad2_t=fp.target_radius_m * fp.target_radius_m,
        w_t=weight(fp.target_radius_m, fp.target_length_m),
        off_t=k0_offset(fp.target_length_m),
        off_o=k0_offset(fp.obstacle_length_m),
        rad2_n=fp.neighbour_radius_m * fp.neighbour_radius_m,
        w_s=weight(fp.neighbour_radius_m, mp.spread_length_m),
        off_s=k0_offset(mp.spread_length_m),
        w_h=weight(fp.neighbour_radius_m, mp.hazard_length_m),
        off_h=k0_offset(mp.hazard_length_m),
        h2=2 * mp.gradient_step_m,
        keep_enter=fsm.keep_enter_m,
        keep_exit=fsm.keep_exit_m,
        sample_reach=reach_max + mp.sample_obstacle_reach_m,
        nb_close_reach=reach_max + mp.neighbour_clearance_m,
        nb_clear2=mp.neighbour_clearance_m * mp.neighbour_clearance_m,
        ob_hazard_reach=reach_max + 4.0 * mp.hazard_length_m,
        ob_clear=mp.obstacle_clearance_m,
        forbidden=mp.forbidden_cost if dp.hazard else 0.0,
        w_spread=mp.w_spread if dp.spreading else 0.0,
        w_hazard=mp.w_hazard if dp.hazard else 0.0,
        leg_s=mp.search_leg_s,
        max_turn=mp.search_max_turn_rad,
        speed_gain=mp.speed_gain,
        # braking no harder than the vehicle can, with room for its response
        brake2=2.0 * min(mp.brake_decel, BRAKE_SHARE * mission.max_accel),
        lead_s=mission.response_s,
        brake_margin=mp.brake_margin_m,
        half_gain=0.5 * mp.speed_gain,
        min_speed=mission.min_speed,
        max_speed=mission.max_speed,
        keep_gain=mp.keep_gain,
        keep_max=mp.keep_max_speed,
        keep_deadband=mp.keep_deadband_mps,
        search_speed=min(mp.search_speed, mission.max_speed),
        vertical_gain=mp.vertical_gain,
        k10=mp.k,
        settle_bias=mp.settle_bias_m,
        settle_deadband=mp.settle_deadband_m,
        settle_gain=mp.settle_gain if dp.contour_terms else 0.0,
        slide_gain=mp.keep_gain if dp.contour_terms else 0.0,
        keep_descend=mp.keep_descend,
        # on the pattern field: with the neighbours inside M it would flatten their bumps too
        rim_slope=(
            rim_slope(fp, mission.safe_distance)
            if mp.keep_rims and dp.neighbours_outside_m
            else 0.0
        ),
        safe_distance=mission.safe_distance,
        approach_spread=mp.approach_spread_m,
        safety_radius=mp.safety_radius_m,
        ob_safety=mp.obstacle_safety_m,
        safety_gain=mp.safety_gain,
        target_keep_out=mp.target_keep_out_share * mission.safe_distance,
        # the departures from the paper that need a branch of their own (0: the paper's)
        neighbours_outside_m=dp.neighbours_outside_m,
        w_nf=weight(fp.neighbour_radius_m, fp.neighbour_length_m),
        off_nf=k0_offset(fp.neighbour_length_m),
        metre_costs=dp.metre_costs,
        safety_on=dp.safety_filter,
    )
    # one type per field: an int where a float was would compile the kernels anew
    return kernels.Settings(**{k: float(v) for k, v in values.items()})


def pattern_search(pp: PatternParams) -> kernels.PatternSearch:
    """The level search's settings and sample offsets, as grn.pattern computes them."""
    n = pp.n_safe_samples
    ang = np.linspace(0.0, 2.0 * np.pi, n, endpoint=False)
    fr = np.linspace(0.0, 1.0, 16, endpoint=False)
    ang_d = ang[:: max(n // 90, 1)]
    unit = np.stack([np.cos(ang_d), np.sin(ang_d)], axis=-1)[None]
    ray_angles = np.linspace(0.0, 2.0 * np.pi, pp.n_rays, endpoint=False)
    return kernels.PatternSearch(
        safe=float(pp.safe_distance_m),
        max_r=float(pp.max_radius_m),
        step=float(pp.radial_step_m),
        margin=float(pp.level_margin),
        bal_tol=float(pp.balance_tolerance),
        bal_step=float(pp.balance_level_step),
        merge=float(pp.merge_factor * pp.safe_distance_m),
        stretch=float(pp.max_stretch_m),
        refine=int(pp.refine_iterations),
        bal_steps=int(pp.balance_steps),
        stretch_steps=int(pp.stretch_steps),
        far=int(max(round(pp.far_step_m / pp.radial_step_m), 1)),
        big_j=int(np.ceil(pp.max_radius_m / pp.radial_step_m - 1e-9)),
        ring=pp.safe_distance_m * np.stack([np.cos(ang), np.sin(ang)], axis=-1),
        disc=np.ascontiguousarray((pp.safe_distance_m * fr[:, None, None] * unit).reshape(-1, 2)),
        dirs=np.stack([np.cos(ray_angles), np.sin(ray_angles)], axis=-1),
        line=np.linspace(0.0, 1.0, 32),
    )


class VgrnController:
    """The V-GRN controller of every captor; row ``i`` uses drone ``i``'s perception only.

    ``threads`` > 1 shares the drones' rows of a tick among that many threads; the result is
    the same bit for bit.
    """

    name = "vgrn"

    def __init__(
        self, params: VgrnParams | None = None, threads: int = 1, name: str = "vgrn"
    ) -> None:
        self.name = name
        self.params = params or VgrnParams()
        self.threads = check_threads(threads)
        fp, mp = self.params.field, self.params.motion
        for radius, length, what in (
            (fp.target_radius_m, fp.target_length_m, "target"),
            (fp.neighbour_radius_m, mp.spread_length_m, "spreading"),
            (fp.neighbour_radius_m, mp.hazard_length_m, "hazard"),
            (fp.neighbour_radius_m, fp.neighbour_length_m, "neighbour"),
            (kernels.MIN_PILLAR_RADIUS_M, fp.obstacle_length_m, "obstacle"),
            (kernels.MIN_PILLAR_RADIUS_M, mp.hazard_length_m, "pillar hazard"),
        ):
            if min(radius, 1.0) / length < 1e-6:  # below the K0 table
                raise ConfigError(f"{what} sources must be at least 1e-6 diffusion lengths")
        sampling, h = self.params.sampling, mp.gradient_step_m
        angles = sampling.angles
        self._samples = kernels.Samples(
            # x and y of the motion samples as two contiguous rows, for the per-source loops
            xy=np.ascontiguousarray(sample_points(sampling).T),
            # C_C and the two central differences of the gradient
            probe=np.array([[0.0, 0.0], [h, 0.0], [-h, 0.0], [0.0, h], [0.0, -h]]),
            # NumPy's own sin and cos of the direction angles (what the reference uses)
            sin_dir=np.sin(angles),
            cos_dir=np.cos(angles),
            n_circles=int(sampling.n_circles),
        )
        self._runner = BlockRunner(self.threads, "vgrn")

    def reset(self, n_drones: int, mission: Mission, rng: np.random.Generator) -> None:
        self.mission = mission
        self.rng = rng
        self.pattern_params = pattern_params_for(mission.safe_distance, self.params.pattern)
        self._settings = kernel_settings(self.params, mission)
        self._search = pattern_search(self.pattern_params)
        track = kernels.Track(
            memory=np.zeros((n_drones, 3)),
            ever_seen=np.zeros(n_drones, dtype=bool),
            lost_time=np.full(n_drones, np.inf),
            goto_memory=np.zeros(n_drones, dtype=bool),
            state=np.full(n_drones, Behaviour.INIT, dtype=np.int8),
            heading=np.zeros(n_drones),
            search_leg=np.zeros(n_drones),
            search_time=np.zeros(n_drones),
        )
        # the kernels update these arrays in place
        self._track = track
        (self.memory, self.ever_seen, self.lost_time, self.goto_memory, self.state,
         self.heading, self.search_leg, self.search_time) = track  # fmt: skip
        self._cache = kernels.grown_cache(None, n_drones, 0, 0)
        self._cache_widths = (-1, -1)  # no cached row yet
        self._shape: tuple[int, ...] = ()
        self._no_yaw = np.zeros(n_drones)
        self._no_k0 = np.ones(0)

    def act(self, perception: Perception, active: np.ndarray) -> Command:
        n = perception.n_drones
        # the tick's only random draw: one per drone, searching or not
        turn = self.rng.normal(0.0, self.params.motion.search_turn_sigma, n)
        raw = self._raw(perception)
        self._buffers(n, *(a.shape[1] for a in (raw.targets, raw.neighbours, raw.obstacles)))
        s, w, track, geo = self._settings, self._work, self._track, self._samples
        out = (np.empty((n, 3)), np.empty((3, n)))
        active = np.ascontiguousarray(active, dtype=bool)
        blocks = row_blocks(n, self.threads, _MIN_ROWS_PER_THREAD)
        if len(blocks) == 1:
            widths, width_p = _TICK(raw, s, w, track, self._cache, self._cache_widths,
                                    self._search, turn, active, geo, self._r2[0], out)  # fmt: skip
        else:
            widths, width_p = _PREPARE(raw, s, w, track, self._cache, self._cache_widths,
                                       self._search)  # fmt: skip
            # Rows are independent from here on (each writes its own row of every array), so
            # the threads' blocks give the same bits as one pass over all rows.
            self._runner.map(
                _FINISH_BLOCK,
                [(lo, hi, w, widths, self._cache, track, turn, active, geo, s, buf, out)
                 for (lo, hi), buf in zip(blocks, self._r2, strict=False)],
            )  # fmt: skip
        self._cache_widths = (widths.k1, width_p)
        velocity, extras = out
        return Command(
            velocity=velocity,
            yaw_rate=np.zeros(n),
            state=track.state.copy(),
            extras={"c_c": extras[0], "c_p": extras[1], "pattern_offset_m": extras[2]},
        )

    def _raw(self, p: Perception) -> kernels.Raw:
        """The perception in one dtype and layout per array (each other one would compile the
        kernels anew), with SciPy's exact K0 of the seen pillars' radii."""
        f64, contiguous = np.float64, np.ascontiguousarray
        radius = contiguous(p.obstacle_radius, dtype=f64)
        obstacle_mask = contiguous(p.obstacle_mask, dtype=bool)
        if not obstacle_mask.any():
            # no pillar seen: the kernels read no K0, so one array of ones serves every tick
            if self._no_k0.shape != radius.shape:
                self._no_k0 = np.ones(radius.shape)
            k0_pattern = k0_hazard = self._no_k0
        else:
            k0_pattern, k0_hazard = np.ones(radius.shape), np.ones(radius.shape)
            r = np.maximum(radius[obstacle_mask], kernels.MIN_PILLAR_RADIUS_M)
            k0_pattern[obstacle_mask] = scipy.special.k0(r / self.params.field.obstacle_length_m)
            k0_hazard[obstacle_mask] = scipy.special.k0(r / self.params.motion.hazard_length_m)
        yaw = p.own_yaw_rate
        return kernels.Raw(
            contiguous(p.targets, dtype=f64), contiguous(p.target_mask, dtype=bool),
            contiguous(p.neighbours, dtype=f64), contiguous(p.neighbour_mask, dtype=bool),
            contiguous(p.obstacles, dtype=f64), radius, obstacle_mask, k0_pattern, k0_hazard,
            contiguous(p.own_velocity, dtype=f64),
            self._no_yaw if yaw is None else contiguous(yaw, dtype=f64), yaw is not None,
        )  # fmt: skip

    def _buffers(self, n: int, kt: int, kn: int, ko: int) -> None:
        """Work arrays for this many columns; the cache grows to them, keeping its rows."""
        if (n, kt, kn, ko) == self._shape:
            return
        self._work, self._r2 = kernels.work_buffers(n, kt, kn, ko, self._samples, self.threads)
        k1, ck1, cko = max(kt, 1) + 1, self._cache.key_t.shape[1], self._cache.key_r.shape[1]
        if k1 > ck1 or ko > cko:
            self._cache = kernels.grown_cache(self._cache, n, max(k1, ck1), max(ko, cko))
        self._shape = (n, kt, kn, ko)

    def pattern_levels(
        self,
        targets: np.ndarray,
        target_mask: np.ndarray,
        obstacles: np.ndarray,
        radius: np.ndarray,
        obstacle_mask: np.ndarray,
    ) -> tuple[np.ndarray, np.ndarray]:
        """C_P ``(B,)`` and the enclosed targets ``(B, K)`` of maps by the tick's level search
        (``entrapping_pattern(...).level`` and ``.enclosed``; NaN without a target; after
        :meth:`reset`, radii > 0 where masked in)."""
        obstacle_mask = np.ascontiguousarray(obstacle_mask, dtype=bool)
        radius = np.broadcast_to(radius, obstacle_mask.shape)
        safe_radius = np.ascontiguousarray(np.where(obstacle_mask, radius, 1.0), np.float64)
        weight = 1.0 / scipy.special.k0(safe_radius / self.params.field.obstacle_length_m)
        target_mask = np.ascontiguousarray(target_mask, dtype=bool)
        pattern_map = kernels.PatternMap(
            np.ascontiguousarray(targets, dtype=np.float64), target_mask,
            np.ascontiguousarray(obstacles, dtype=np.float64), safe_radius,
            np.where(obstacle_mask, weight, 0.0), obstacle_mask,
        )  # fmt: skip
        level, enclosed = np.full(len(target_mask), np.nan), np.zeros(target_mask.shape, bool)
        _PATTERN_LEVELS(pattern_map, target_mask.shape[1], obstacle_mask.shape[1],
                               target_mask.any(axis=1), self._settings, self._search, level,
                               enclosed)  # fmt: skip
        return level, enclosed
