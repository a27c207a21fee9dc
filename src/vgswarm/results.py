"""An episode's summary, and the files a run writes: trajectory, config, summary, picture."""

from __future__ import annotations

import json
import platform
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from vgswarm import __version__, metrics
from vgswarm.atomic import write_files_atomically
from vgswarm.interface import Behaviour
from vgswarm.sim.engine import Episode

TRAJECTORY = "trajectory.parquet"
CONFIG = "config.json"
SUMMARY = "summary.json"
PICTURE = "trajectory.png"
# what write_run writes, and files derived from a run (``vgswarm animate``'s default outputs)
RUN_OUTPUTS: tuple[str, ...] = (TRAJECTORY, CONFIG, SUMMARY, PICTURE)
DERIVED_OUTPUTS: tuple[str, ...] = ("animation.gif", "animation.mp4")


def success_series(ep: Episode) -> dict[str, np.ndarray]:
    """Per-tick success flags and entrapment error (docs/results.md, "Several targets").

    Per target j (``target_*``, (T, m)): with the target alone in its group, the paper's ring
    criterion (``target_sector``, ``target_max_gap``) and the pattern criterion
    (``target_pattern_sector``) around it; while it shares a merged pattern with other targets
    (``merged``), the ring has no meaning and both criteria are the pattern's, around the
    group's centre, for every member of the group. ``sector``, ``pattern_sector`` and
    ``max_gap`` (T,) hold when they hold for every target at once; with one target they are the
    one target's. ``entrapment_error`` is eq. 11 with each captor measured from its nearest
    target's ring (its group's contour while that is merged).
    """
    n, m = ep.n_captors, ep.n_targets
    spec = ep.spec
    eligible = ~ep.failed
    offset = np.deg2rad(spec.sector_offset_deg)
    patterns = true_patterns(ep)
    captor_pos, captor_vel = ep.position[:, :n], ep.velocity[:, :n]
    ticks = len(ep.time_s)
    ring, pattern, gap = (np.zeros((ticks, m), dtype=bool) for _ in range(3))
    errors = np.empty((ticks, n, m))
    for j in range(m):
        qualified, bearing = metrics.ring_qualified(
            captor_pos,
            captor_vel,
            ep.position[:, n + j],
            ep.velocity[:, n + j],
            eligible,
            spec.safe_distance_m,
            spec.ring_tolerance_m,
            spec.stop_speed_mps,
        )
        on_pattern, pattern_bearing = metrics.contour_qualified(
            captor_pos,
            captor_vel,
            patterns.centre[:, j],
            patterns.centre_velocity[:, j],
            eligible,
            patterns.ray_angles,
            patterns.radii[:, j],
            spec.ring_tolerance_m,
            spec.stop_speed_mps,
        )
        merged = patterns.merged[:, j]
        pattern[:, j] = metrics.sector_success(on_pattern, pattern_bearing, offset)
        ring[:, j] = np.where(
            merged, pattern[:, j], metrics.sector_success(qualified, bearing, offset)
        )
        gap[:, j] = np.where(
            merged,
            metrics.max_gap_success(on_pattern, pattern_bearing),
            metrics.max_gap_success(qualified, bearing),
        )
        if m > 1:
            ring_error = np.abs(
                np.linalg.norm(captor_pos[..., :2] - ep.position[:, None, n + j, :2], axis=-1)
                - spec.safe_distance_m
            )
            contour_error = np.abs(
                metrics.contour_offset(
                    captor_pos, patterns.centre[:, j], patterns.ray_angles, patterns.radii[:, j]
                )[0]
            )
            errors[..., j] = np.where(merged[:, None], contour_error, ring_error)
    if m == 1:
        error = metrics.entrapment_error(
            captor_pos, ep.position[:, n], eligible, spec.safe_distance_m
        )
    else:
        nearest = _nearest_target(ep)
        own = np.take_along_axis(errors, nearest[..., None], axis=-1)[..., 0]
        count = eligible.sum(axis=-1)
        total = np.where(eligible, own, 0.0).sum(axis=-1)
        error = np.where(count > 0, total / np.maximum(count, 1), np.nan)
    return {
        "sector": ring.all(axis=1),
        "pattern_sector": pattern.all(axis=1),
        "pattern_radius_mean": patterns.radii.mean(axis=(1, 2))
        if m > 1
        else patterns.radii[:, 0].mean(axis=1),
        "max_gap": gap.all(axis=1),
        "entrapment_error": error,
        "target_sector": ring,
        "target_pattern_sector": pattern,
        "target_max_gap": gap,
        "merged": patterns.merged,
    }


def _nearest_target(ep: Episode) -> np.ndarray:
    """(T, n) the index of each captor's nearest target (horizontally)."""
    n = ep.n_captors
    rel = ep.position[:, :n, None, :2] - ep.position[:, None, n:, :2]
    return np.argmin(np.linalg.norm(rel, axis=-1), axis=-1)


@dataclass(frozen=True)
class TruePatterns:
    """The V-GRN pattern around each true target among the true pillars, per tick (T ticks,
    m targets, R rays): ground truth for the success criteria."""

    ray_angles: np.ndarray  # (R,)
    centre: np.ndarray  # (T, m, 3) the target itself, or the mean of its merged group
    centre_velocity: np.ndarray  # (T, m, 3) the velocity of that centre
    radii: np.ndarray  # (T, m, R) the contour's distance from the centre along each ray
    merged: np.ndarray  # (T, m) bool: the target shares its pattern with other targets


def true_patterns(ep: Episode, recompute_m: float = 0.25) -> TruePatterns:
    """The pattern of each target's group (single linkage within ``merge_factor`` safe
    distances, as the controller merges them): one contour around the group's mean, from that
    group's targets and the pillars within 15 m of them (ellipse in lanes, droplet in a cone,
    peanut around two close targets). A group's pattern is recomputed only when its members
    change or one has moved ``recompute_m`` since the last time.
    """
    from vgswarm.grn.pattern import entrapping_pattern, pattern_params_for

    n, m = ep.n_captors, ep.n_targets
    params = pattern_params_for(ep.spec.safe_distance_m)
    target_pos, target_vel = ep.position[:, n:], ep.velocity[:, n:]
    groups = metrics.target_groups(target_pos, params.merge_factor * params.safe_distance_m)
    ticks = len(ep.time_s)
    centre, centre_vel = target_pos.copy(), target_vel.copy()
    radii = np.empty((ticks, m, params.n_rays))
    merged = np.zeros((ticks, m), dtype=bool)
    obs = ep.obstacles
    angles = None
    last: dict[tuple[int, ...], tuple[np.ndarray, np.ndarray]] = {}
    for k in range(ticks):
        for label in np.unique(groups[k]):
            members = np.flatnonzero(groups[k] == label)
            xy = target_pos[k, members, :2]
            key = tuple(members.tolist())
            seen = last.get(key)
            if seen is None or np.linalg.norm(xy - seen[0], axis=-1).max() > recompute_m:
                gap = np.linalg.norm(obs[:, None, :2] - xy[None], axis=-1).min(
                    axis=1, initial=np.inf
                )
                near = gap - obs[:, 2] < 15.0
                pat = entrapping_pattern(
                    xy[None], None, obs[near, :2], obs[near, 2], None, pattern_params=params
                )
                angles, seen = pat.ray_angles, (xy, pat.radii[0])
                last[key] = seen
            radii[k, members] = seen[1]
            if len(members) > 1:
                merged[k, members] = True
                centre[k, members] = target_pos[k, members].mean(axis=0)
                centre_vel[k, members] = target_vel[k, members].mean(axis=0)
    return TruePatterns(angles, centre, centre_vel, radii, merged)


# ``collisions`` in summary.json counts the collisions of captors: with each other, with the
# target and with pillars; ``collisions_by_kind`` also has the target's with pillars
CAPTOR_COLLISION_KINDS: tuple[str, ...] = ("captor-captor", "captor-target", "captor-obstacle")


def _round(x: float | None, nd: int = 4) -> float | None:
    return None if x is None or not np.isfinite(x) else round(float(x), nd)


def held_success_times(ep: Episode, series: dict[str, np.ndarray]) -> dict[str, float | None]:
    """The success times of ``summary.json``, unrounded (None: never), in its key order.

    ``success_time_s`` (the headline: the paper's ring criterion), ``success_time_max_gap_s``
    and ``pattern_success_time_s`` are *held* success: the first time from which the criterion
    holds for the scenario's ``success_hold_s`` without a break (the start of the hold,
    :func:`vgswarm.metrics.first_held_time`). ``first_success_time_s`` and
    ``pattern_first_success_time_s`` are the first tick the ring and pattern criteria hold at
    all, however briefly.
    """
    t, hold = ep.time_s, ep.spec.success_hold_s
    return {
        "success_time_s": metrics.first_held_time(t, series["sector"], hold),
        "first_success_time_s": metrics.first_time(t, series["sector"]),
        "success_time_max_gap_s": metrics.first_held_time(t, series["max_gap"], hold),
        "pattern_success_time_s": metrics.first_held_time(t, series["pattern_sector"], hold),
        "pattern_first_success_time_s": metrics.first_time(t, series["pattern_sector"]),
    }


def summarize(ep: Episode) -> dict[str, Any]:
    """The headline numbers of an episode (``summary.json``)."""
    n = ep.n_captors
    series = success_series(ep)
    held = held_success_times(ep, series)
    success_time = held["success_time_s"]
    final_dist = np.linalg.norm(
        ep.position[-1, :n, None, :2] - ep.position[-1, None, n:, :2], axis=-1
    ).min(axis=1)
    present = ~ep.failed
    seen = np.isin(ep.state, [Behaviour.APPROACHING, Behaviour.DEPARTING, Behaviour.KEEPING])
    first_seen = metrics.first_time(ep.time_s, seen.any(axis=1))
    speeds = np.linalg.norm(ep.velocity[:, :n], axis=2)
    end = success_time if success_time is not None else ep.time_s[-1]
    window = (ep.time_s >= (first_seen if first_seen is not None else np.inf)) & (ep.time_s <= end)
    avg_speed = float(speeds[window][present[window]].mean()) if window.any() else None
    err = series["entrapment_error"]
    return {
        "scenario": ep.spec.name,
        "seed": ep.seed,
        "controller": ep.controller,
        "perception": ep.sensor,
        "duration_s": float(ep.time_s[-1]),
        "captors": n,
        "targets": ep.n_targets,
        "collisions": sum(ep.collision_counts.get(k, 0) for k in CAPTOR_COLLISION_KINDS),
        "collisions_counted": list(CAPTOR_COLLISION_KINDS),
        "collisions_by_kind": ep.collision_counts,
        **{name: _round(t, 3) for name, t in held.items()},
        "pattern_success_at_end": bool(series["pattern_sector"][-1]),
        "success_at_end": bool(series["sector"][-1]),
        "per_target": _per_target(ep, series),
        "first_detection_s": _round(first_seen, 3),
        "avg_speed_mps": _round(avg_speed),
        "final_distances_m": [round(float(d), 3) for d in final_dist],
        "final_entrapment_error_m": _round(err[-1]),
        "mean_entrapment_error_m": _round(
            float(np.nanmean(err)) if np.isfinite(err).any() else None
        ),
        "max_tilt_deg": _round(_max_tilt_deg(ep, present), 3),
        "min_captor_separation_m": _round(
            metrics.min_pairwise_distance(ep.position[:, :n], present)
        ),
        "criterion": {
            "ring_radius_m": ep.spec.safe_distance_m,
            "ring_tolerance_m": ep.spec.ring_tolerance_m,
            "stop_speed_mps": ep.spec.stop_speed_mps,
            "sector_offset_deg": ep.spec.sector_offset_deg,
            "success_hold_s": ep.spec.success_hold_s,
        },
        "wall_s": round(ep.wall_s, 3),
        "startup_s": round(ep.startup_s, 3),
        "realtime_factor": _realtime_factor(ep),
    }


def _per_target(ep: Episode, series: dict[str, np.ndarray]) -> list[dict[str, Any]]:
    """Each target's own success (``success_series``' ``target_*``), in the scenario's order;
    ``success_time_s`` is the whole swarm's: when every target is entrapped at once.
    ``merged_s``: when the target first shares a merged pattern (None: never);
    ``merged_success_time_s``: the first time after that it is entrapped in a merged pattern.
    Success times are held success, as the swarm's (:func:`held_success_times`);
    ``first_success_time_s`` is the target's first tick on the ring criterion."""
    t, hold = ep.time_s, ep.spec.success_hold_s
    out = []
    for j in range(ep.n_targets):
        ring, pattern = series["target_sector"][:, j], series["target_pattern_sector"][:, j]
        merged = series["merged"][:, j]
        out.append(
            {
                "target": j,
                "success_time_s": _round(metrics.first_held_time(t, ring, hold), 3),
                "first_success_time_s": _round(metrics.first_time(t, ring), 3),
                "pattern_success_time_s": _round(metrics.first_held_time(t, pattern, hold), 3),
                "success_at_end": bool(ring[-1]),
                "pattern_success_at_end": bool(pattern[-1]),
                "merged_s": _round(metrics.first_time(t, merged), 3),
                "merged_success_time_s": _round(metrics.first_held_time(t, merged & ring, hold), 3),
                "merged_at_end": bool(merged[-1]),
            }
        )
    return out


def _realtime_factor(ep: Episode) -> float:
    """Simulated over wall time after start-up (set-up and the first control tick, which loads
    the compiled kernels): the rate a longer episode runs at. Three significant digits:
    rendered perception runs at a few thousandths of real time."""
    simulated = float(ep.time_s[-1])
    wall = ep.wall_s
    if len(ep.time_s) > 2 and 0.0 < ep.startup_s < ep.wall_s:
        simulated -= float(ep.time_s[1] - ep.time_s[0])  # the first tick is start-up
        wall -= ep.startup_s
    return float(f"{simulated / max(wall, 1e-9):.3g}")


def _max_tilt_deg(ep: Episode, present: np.ndarray) -> float:
    """The largest angle between a working captor's z axis and the vertical."""
    n = ep.n_captors
    tilt = np.arccos(np.clip(np.cos(ep.roll[:, :n]) * np.cos(ep.pitch[:, :n]), -1.0, 1.0))
    return float(np.degrees(tilt[present].max())) if present.any() else 0.0


def resolved_config(ep: Episode, extra: dict[str, Any] | None = None) -> dict[str, Any]:
    """Everything needed to rerun the episode (``config.json``)."""
    return {
        "vgswarm_version": __version__,
        "python": platform.python_version(),
        "numpy": np.__version__,
        "seed": ep.seed,
        "controller": ep.controller,
        "perception": ep.sensor,
        "scenario": ep.spec.model_dump(mode="json"),
        "resolved_obstacles": ep.obstacles.round(6).tolist(),
        **(extra or {}),
    }


def trajectory_table(ep: Episode) -> pa.Table:
    """Long-format table: one row per control tick and body."""
    ticks, b = ep.position.shape[:2]
    n = ep.n_captors
    state = np.full((ticks, b), -1, dtype=np.int8)
    state[:, :n] = ep.state
    failed = np.zeros((ticks, b), dtype=bool)
    failed[:, :n] = ep.failed
    columns: dict[str, Any] = {
        "tick": np.repeat(np.arange(ticks, dtype=np.int32), b),
        "time_s": np.repeat(ep.time_s, b),
        "body": np.tile(np.arange(b, dtype=np.int16), ticks),
        "kind": np.tile(np.where(ep.kind == 0, "captor", "target"), ticks),
        "x": ep.position[..., 0].ravel(),
        "y": ep.position[..., 1].ravel(),
        "z": ep.position[..., 2].ravel(),
        "vx": ep.velocity[..., 0].ravel(),
        "vy": ep.velocity[..., 1].ravel(),
        "vz": ep.velocity[..., 2].ravel(),
        "yaw": ep.yaw.ravel(),
        "roll": ep.roll.ravel(),
        "pitch": ep.pitch.ravel(),
        "state": state.ravel(),
        "state_name": np.array([s.name for s in Behaviour] + ["TARGET"])[state.ravel()],
        "failed": failed.ravel(),
    }
    for name, values in {**ep.own_state, **ep.extras}.items():
        full = np.full((ticks, b), np.nan)
        full[:, :n] = values
        columns[name] = full.ravel()
    meta = {"vgswarm.behaviour_codes": json.dumps({s.name: int(s) for s in Behaviour})}
    return pa.table(columns).replace_schema_metadata(meta)


def stale_outputs(out_dir: Path, keep: Iterable[str | Path] = ()) -> list[str]:
    """The outputs of a run found in ``out_dir``: what :func:`write_run` replaces or removes.

    Only known outputs count: :data:`RUN_OUTPUTS`, :data:`DERIVED_OUTPUTS` (drawn from a
    trajectory by ``vgswarm animate``) and the Rerun recording that the ``config.json`` there
    names (``replay.path``), if it lies directly in ``out_dir`` (a relative path is taken from
    the current folder). ``keep``: paths left out (the new run's own recording). Names are
    relative to ``out_dir``; only files that exist are listed.
    """
    out_dir = Path(out_dir)
    names = [*RUN_OUTPUTS, *DERIVED_OUTPUTS]
    try:
        old = json.loads((out_dir / CONFIG).read_text(encoding="utf-8"))
        replay = old.get("replay") if isinstance(old, dict) else None
        recording = replay.get("path") if isinstance(replay, dict) else None
    except (OSError, ValueError):
        recording = None
    if isinstance(recording, str) and recording.endswith(".rrd"):
        where = Path(recording)
        # a relative path was relative to the older run's working folder: assumed to be ours
        if where.resolve().parent == out_dir.resolve():
            names.append(where.name)
    kept = {Path(k).resolve() for k in keep}
    return [
        n for n in dict.fromkeys(names)
        if (out_dir / n).is_file() and (out_dir / n).resolve() not in kept
    ]  # fmt: skip


def write_run(
    ep: Episode,
    out_dir: Path,
    picture: bool = True,
    extra_config: dict | None = None,
    extra_summary: dict | None = None,
) -> dict[str, Any]:
    """Write the trajectory, resolved config, summary and picture of ``ep`` into ``out_dir``.

    ``extra_summary`` entries (such as a sensor's per-stage timing) are added to summary.json.
    A directory that holds an older run is cleaned of that run's outputs that the new files do
    not replace (:func:`stale_outputs`: its picture, ``animation.gif`` / ``.mp4``, the ``.rrd``
    its config names), in the same atomic step; other files are left alone. A recording named
    in ``extra_config["replay"]["path"]`` belongs to the new run and is kept.
    """
    summary = summarize(ep) | (extra_summary or {})

    def write_json(data: dict[str, Any]):
        def writer(path: Path) -> None:
            path.write_text(json.dumps(data, indent=2) + "\n", encoding="utf-8")

        return writer

    writers = {
        TRAJECTORY: lambda path: pq.write_table(trajectory_table(ep), path),
        CONFIG: write_json(resolved_config(ep, extra_config)),
        SUMMARY: write_json(summary),
    }
    if picture:
        from vgswarm.viz.trajectory import plot_episode

        writers[PICTURE] = lambda path: plot_episode(ep, summary, path)
    replay = (extra_config or {}).get("replay")
    own = [replay["path"]] if isinstance(replay, dict) and replay.get("path") else []
    stale = [n for n in stale_outputs(Path(out_dir), keep=own) if n not in writers]
    write_files_atomically(Path(out_dir), writers, remove=stale)
    return summary


def load_trajectory(path: str | Path) -> dict[str, np.ndarray]:
    """Read ``trajectory.parquet`` back into arrays shaped (T, b, ...)."""
    table = pq.read_table(path)
    ticks = int(pc.max(table["tick"]).as_py()) + 1
    b = int(pc.max(table["body"]).as_py()) + 1
    out = {}
    for name in table.column_names:
        col = table[name].to_numpy(zero_copy_only=False)
        out[name] = col.reshape(ticks, b)
    out["position"] = np.stack([out["x"], out["y"], out["z"]], axis=-1)
    out["velocity"] = np.stack([out["vx"], out["vy"], out["vz"]], axis=-1)
    return out
