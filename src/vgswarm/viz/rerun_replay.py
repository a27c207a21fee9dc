"""Replay an episode in the Rerun viewer: write a ``.rrd`` recording, headless.

:func:`write_rerun` (alias :func:`record_episode`) turns an
:class:`~vgswarm.sim.engine.Episode` into a Rerun recording file; nothing is spawned or served,
open it later with ``rerun episode.rrd``. Timelines: ``sim_time`` (seconds of simulated time)
and ``tick`` (control tick). Entities (world frame ENU, z up, metres):

* ``world/obstacles`` (static): pillars as cylinders standing on z = 0;
* ``world/target`` and ``world/captors/{i}``: bodies as spheres of their collision radius,
  captors coloured and labelled by their behaviour state; ``.../trail`` the last ``trail_s``
  seconds of path; ``world/captors/{i}/velocity`` the captor's velocity as an arrow (the
  recorded velocity, which tracks the command with the vehicle's lag);
* ``world/pattern``: the V-GRN entrapping pattern around the true (first) target among the true
  pillars (:func:`vgswarm.grn.pattern.entrapping_pattern`, default field parameters);
  ``world/captors/{i}/pattern``: captor ``i``'s own contour, the contour at *its* recorded level
  C_P (extras ``c_p``, V-GRN controller only) of that true field: what it aims for, up to its
  perception error (cleared while it tracks no target);
* ``fsm/captor_{i}``: behaviour state changes (state timeline, one colour per state);
* ``metrics/...``: entrapment error (eq. 11), paper success flag (three sectors), max-gap
  success flag, mean pattern radius; ``captors/{i}/...``: distance to the target, speed,
  state code and every recorded extra (``c_c``, ``c_p``, ``pattern_offset_m``);
* ``events/collisions``: one warning per collision onset;
* recording properties ``vgswarm``: scenario, seed, controller, perception, vgswarm and Rerun
  versions.

Rerun's file format changes between minor versions: the ``viz`` extra pins the minor version
and :func:`write_rerun` returns it in its metadata for the run's ``config.json``.
"""

from __future__ import annotations

import os
import uuid
from pathlib import Path
from typing import Any

import numpy as np

from vgswarm.interface import Behaviour
from vgswarm.sim.engine import Episode

__all__ = ["STATE_COLOURS", "inspect_rrd", "record_episode", "write_rerun"]

TIMELINE = "sim_time"
TESTED_RERUN_MINOR = "0.41"

STATE_COLOURS: dict[Behaviour, tuple[int, int, int]] = {
    Behaviour.INIT: (150, 150, 150),
    Behaviour.SEARCHING: (230, 190, 40),
    Behaviour.APPROACHING: (50, 120, 230),
    Behaviour.DEPARTING: (240, 130, 40),
    Behaviour.KEEPING: (40, 170, 80),
    Behaviour.FAILED: (60, 60, 60),
}
_TARGET_COLOUR = (220, 40, 40)
_PILLAR_COLOUR = (120, 110, 100)
_PATTERN_COLOUR = (200, 60, 200)
_OWN_PATTERN_COLOUR = (150, 200, 230)


def _rerun():
    try:
        import rerun as rr
    except ImportError as err:  # pragma: no cover - depends on the installed extras
        raise ImportError(
            "writing Rerun recordings needs the viz extra: pip install 'vgswarm[viz]'"
        ) from err
    return rr


def write_rerun(
    episode: Episode,
    path: str | Path,
    *,
    trail_s: float = 3.0,
    patterns: bool = True,
    recording_id: str | None = None,
) -> dict[str, Any]:
    """Write ``episode`` to the Rerun recording ``path`` (``.rrd``); return its metadata.

    ``trail_s`` is the length of the trails; ``patterns`` False skips the pattern contours
    (the only costly part, a few field evaluations per target move). The metadata holds the
    Rerun SDK version, the application and recording ids, the timeline and the entity paths.
    """
    rr = _rerun()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    ep = episode
    recording_id = recording_id or str(uuid.uuid4())
    rec = rr.RecordingStream("vgswarm", recording_id=recording_id)
    rec.set_log_time_enabled(False)  # simulated time only: no wall clock in the file
    partial = path.with_name(path.name + ".partial")
    rec.save(str(partial))
    try:
        entities = _write(rr, rec, ep, trail_s=trail_s, patterns=patterns)
        rec.flush()
    except BaseException:
        rec.disconnect()
        partial.unlink(missing_ok=True)
        raise
    rec.disconnect()
    os.replace(partial, path)  # a reader never sees a half-written recording
    return {
        "rerun_sdk": rr.__version__,
        "path": str(path),
        "application_id": "vgswarm",
        "recording_id": recording_id,
        "timelines": [TIMELINE, "tick"],
        "ticks": len(ep.time_s),
        "entities": sorted(entities),
    }


def _write(rr: Any, rec: Any, ep: Episode, *, trail_s: float, patterns: bool) -> set[str]:
    """Log everything of ``ep`` into ``rec``; return the entity paths written."""
    import rerun.blueprint as rrb

    from vgswarm import __version__
    from vgswarm.results import success_series

    n = ep.n_captors
    ticks = len(ep.time_s)
    times = np.asarray(ep.time_s, dtype=float)
    entities: set[str] = set()

    def log(entity: str, archetype: Any, static: bool = False) -> None:
        entities.add(entity)
        rec.log(entity, archetype, static=static)

    def columns(entity: str, values: np.ndarray) -> None:
        entities.add(entity)
        values = np.asarray(values, dtype=float)
        keep = np.isfinite(values)
        if not keep.any():
            return
        rec.send_columns(
            entity,
            indexes=[rr.TimeColumn(TIMELINE, duration=times[keep])],
            columns=rr.Scalars.columns(scalars=values[keep]),
        )

    rec.send_property(
        "vgswarm",
        rr.AnyValues(
            scenario=ep.spec.name,
            seed=int(ep.seed),
            controller=ep.controller,
            perception=ep.sensor,
            vgswarm_version=__version__,
            rerun_sdk=rr.__version__,
        ),
    )
    rec.send_blueprint(
        rrb.Blueprint(
            rrb.Horizontal(
                rrb.Spatial3DView(origin="/world", name="scene"),
                rrb.Vertical(
                    rrb.StateTimelineView(origin="/fsm", name="behaviour"),
                    rrb.TimeSeriesView(origin="/metrics", name="metrics"),
                    rrb.TextLogView(origin="/events", name="events"),
                ),
                column_shares=[3, 2],
            ),
            rrb.TimePanel(timeline=TIMELINE, state="collapsed"),
            collapse_panels=True,
        )
    )

    # ---------------------------------------------------------------- static scene
    log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    obstacles = np.asarray(ep.obstacles, dtype=float).reshape(-1, 4)
    if len(obstacles):
        log(
            "world/obstacles",
            rr.Cylinders3D(
                centers=np.column_stack([obstacles[:, :2], obstacles[:, 3] / 2.0]),
                lengths=obstacles[:, 3],
                radii=obstacles[:, 2],
                colors=[_PILLAR_COLOUR],
            ),
            static=True,
        )
    states = [s for s in Behaviour]
    for i in range(n):
        log(
            f"fsm/captor_{i}",
            rr.StateConfiguration(
                values=[s.name for s in states],
                labels=[s.name.lower() for s in states],
                colors=[(*STATE_COLOURS[s], 255) for s in states],
            ),
            static=True,
        )

    # ---------------------------------------------------------------- time-varying scene
    # Whole series go out as columns (one call per entity rather than one per tick).
    pos, vel = ep.position, ep.velocity
    every = np.arange(ticks)
    index = [rr.TimeColumn(TIMELINE, duration=times), rr.TimeColumn("tick", sequence=every)]

    def send(entity: str, cols: Any, rows: np.ndarray | None = None) -> None:
        entities.add(entity)
        idx = index
        if rows is not None:
            idx = [
                rr.TimeColumn(TIMELINE, duration=times[rows]),
                rr.TimeColumn("tick", sequence=rows),
            ]
        rec.send_columns(entity, indexes=idx, columns=cols)

    def send_contours(entity: str, rows: np.ndarray, lines: list, colour: tuple) -> None:
        """Closed contours at ``rows``; a None line leaves its row empty (nothing drawn)."""
        if not len(rows):
            return
        strips = [line for line in lines if line is not None]
        lengths = [0 if line is None else 1 for line in lines]
        cols = rr.LineStrips3D.columns(strips=strips, colors=[colour] * len(strips))
        send(entity, cols.partition(lengths), rows)

    trail = max(1, round(trail_s / max(ep.spec.control_dt, 1e-9)))

    def trails(body: int) -> list[np.ndarray]:
        return [pos[max(0, k - trail) : k + 1, body] for k in range(ticks)]

    m = ep.n_targets
    for j in range(m):
        # one target: world/target; several: world/target_0, world/target_1, ...
        entity, name = ("world/target", "target") if m == 1 else (f"world/target_{j}", f"T{j}")
        log(entity, rr.Points3D.from_fields(radii=[float(ep.radius[n + j])]), static=True)
        send(
            entity,
            rr.Points3D.columns(
                positions=pos[:, n + j],
                colors=np.tile(np.array(_TARGET_COLOUR, np.uint8), (ticks, 1)),
                labels=[name] * ticks,
            ),
        )
        log(f"{entity}/trail", rr.LineStrips3D.from_fields(colors=[_TARGET_COLOUR]), static=True)
        send(f"{entity}/trail", rr.LineStrips3D.columns(strips=trails(n + j)))
    palette = np.zeros((max(STATE_COLOURS) + 1, 3), dtype=np.uint8)
    for state, colour in STATE_COLOURS.items():
        palette[state] = colour
    for i in range(n):
        base = f"world/captors/{i}"
        codes = ep.state[:, i].astype(int)
        colours = palette[codes]
        names = [f"c{i} {Behaviour(c).name.lower()}" for c in codes]
        log(base, rr.Points3D.from_fields(radii=[float(ep.radius[i])]), static=True)
        send(base, rr.Points3D.columns(positions=pos[:, i], colors=colours, labels=names))
        send(
            f"{base}/velocity",
            rr.Arrows3D.columns(origins=pos[:, i], vectors=vel[:, i], colors=colours),
        )
        send(f"{base}/trail", rr.LineStrips3D.columns(strips=trails(i), colors=colours))
        changes = np.flatnonzero(np.r_[True, codes[1:] != codes[:-1]])
        for k in changes:
            rec.set_time(TIMELINE, duration=float(times[k]))
            rec.set_time("tick", sequence=int(k))
            log(f"fsm/captor_{i}", rr.StateChange(state=Behaviour(codes[k]).name))
    rec.reset_time()

    if patterns:
        contours = _PatternContours(ep)
        moved = np.r_[True, np.any(pos[1:, n] != pos[:-1, n], axis=1)]
        rows = np.flatnonzero(moved)
        lines = [contours.true_contour(k) for k in rows]
        send_contours("world/pattern", rows, lines, _PATTERN_COLOUR)
        c_p = ep.extras.get("c_p")
        for i in range(n if c_p is not None else 0):
            level = c_p[:, i]
            unchanged = (level[1:] == level[:-1]) | (np.isnan(level[1:]) & np.isnan(level[:-1]))
            rows = np.flatnonzero(moved | ~np.r_[False, unchanged])
            lines = [contours.captor_contour(k, float(level[k])) for k in rows]
            send_contours(f"world/captors/{i}/pattern", rows, lines, _OWN_PATTERN_COLOUR)

    # ---------------------------------------------------------------- events and series
    for event in ep.collisions:
        rec.set_time(TIMELINE, duration=float(event.time_s))
        rec.set_time("tick", sequence=int(np.searchsorted(times, event.time_s)))
        log(
            "events/collisions",
            rr.TextLog(f"{event.kind}: {event.a} / {event.b}", level="WARN"),
        )
    rec.reset_time()
    series = success_series(ep)
    columns("metrics/entrapment_error_m", series["entrapment_error"])
    columns("metrics/success", series["sector"].astype(float))
    columns("metrics/success_max_gap", series["max_gap"].astype(float))
    columns("metrics/pattern_radius_mean_m", series["pattern_radius_mean"])
    # to the nearest target
    distance = np.linalg.norm(pos[:, :n, None, :2] - pos[:, None, n:, :2], axis=-1).min(axis=-1)
    speed = np.linalg.norm(vel[:, :n], axis=-1)
    for i in range(n):
        columns(f"captors/{i}/distance_m", distance[:, i])
        columns(f"captors/{i}/speed_mps", speed[:, i])
        columns(f"captors/{i}/state", ep.state[:, i].astype(float))
        for name, values in ep.extras.items():
            columns(f"captors/{i}/{name}", values[:, i])
    return entities


def record_episode(episode: Episode, path: str | Path) -> dict[str, Any]:
    """``vgswarm run --record PATH``: write the replay of ``episode``; return the metadata to
    keep in the run's ``config.json`` (under ``"replay"``), Rerun version included."""
    return write_rerun(episode, path)


def inspect_rrd(path: str | Path) -> dict[str, Any]:
    """Reopen a recording with the Rerun SDK (no viewer): its ids, entity paths with their row
    counts, and the ``vgswarm`` properties. Reading is local and offline."""
    _rerun()
    from rerun.chunk import RrdReader

    reader = RrdReader(str(path))
    recordings = reader.recordings()
    if not recordings:
        raise ValueError(f"{path}: no recording in this file")
    entry = recordings[0]
    rows: dict[str, int] = {}
    properties: dict[str, Any] = {}
    for chunk in reader.stream(store=entry):
        entity = chunk.entity_path.lstrip("/")
        rows[entity] = rows.get(entity, 0) + chunk.num_rows
        if entity == "__properties/vgswarm":
            batch = chunk.to_record_batch().to_pydict()
            for key, value in batch.items():
                if key.startswith("rerun.") or not value:
                    continue
                first = value[0]
                properties[key.split(":")[-1]] = first[0] if isinstance(first, list) else first
    return {
        "application_id": entry.application_id,
        "recording_id": entry.recording_id,
        "entities": rows,
        "properties": properties,
        "blueprints": len(reader.blueprints()),
    }


def read_scalars(path: str | Path, entity: str) -> tuple[np.ndarray, np.ndarray]:
    """Times (s) and values of the scalar series ``entity`` in the recording ``path``."""
    _rerun()
    from rerun.chunk import RrdReader

    times: list[float] = []
    values: list[float] = []
    want = "/" + entity.lstrip("/")
    for chunk in RrdReader(str(path)).stream():
        if chunk.entity_path != want:
            continue
        batch = chunk.to_record_batch().to_pydict()
        column = next(k for k in batch if k.endswith(":scalars"))
        times += [t.total_seconds() for t in batch[TIMELINE]]
        values += [v[0] for v in batch[column]]
    order = np.argsort(times, kind="stable")
    return np.asarray(times)[order], np.asarray(values, dtype=float)[order]


class _PatternContours:
    """Pattern contours around the true target: the V-GRN pattern and each captor's level.

    The pattern field (targets and pillars, no neighbours) is sampled on a polar grid around
    the true target. The grid is anchored at the target's position and moves (is resampled)
    when the target has moved ``recompute_m`` from its anchor; between anchors the contour
    translates with the target. A captor's contour at level ``c`` is the first crossing of
    ``c`` on each ray, as :func:`~vgswarm.grn.pattern.entrapping_pattern` defines it.
    """

    def __init__(
        self,
        ep: Episode,
        recompute_m: float = 0.25,
        n_rays: int = 72,
        max_radius_m: float = 15.0,
        step_m: float = 0.1,
        obstacle_reach_m: float = 12.0,
    ) -> None:
        from vgswarm.grn.field import FieldParams
        from vgswarm.grn.pattern import pattern_params_for

        self.ep = ep
        self.n = ep.n_captors
        self.fp = FieldParams()
        self.pp = pattern_params_for(ep.spec.safe_distance_m)
        self.angles = np.linspace(0.0, 2 * np.pi, n_rays, endpoint=False)
        self.dirs = np.column_stack([np.cos(self.angles), np.sin(self.angles)])
        self.radii = np.arange(self.fp.target_radius_m, max_radius_m + 1e-9, step_m)
        self.reach = obstacle_reach_m
        # anchor[k]: the tick whose target position the grid of tick k is centred on
        target = ep.position[:, self.n, :2]
        self.anchor = np.zeros(len(target), dtype=int)
        for k in range(1, len(target)):
            last = self.anchor[k - 1]
            moved = np.linalg.norm(target[k] - target[last]) > recompute_m
            self.anchor[k] = k if moved else last
        self._grids: dict[int, tuple[np.ndarray, np.ndarray | None]] = {}

    def _grid(self, k: int) -> tuple[np.ndarray, np.ndarray | None]:
        """Field on the polar grid (rays, samples) and the true contour relative to the anchor."""
        from vgswarm.grn.pattern import entrapping_pattern, pattern_field

        a = int(self.anchor[k])
        if a not in self._grids:
            centre = self.ep.position[a, self.n, :2]
            obs = np.asarray(self.ep.obstacles, dtype=float).reshape(-1, 4)
            near = obs[np.linalg.norm(obs[:, :2] - centre, axis=1) - obs[:, 2] < self.reach]
            pillars = near[:, :2] if len(near) else None
            radius = near[:, 2] if len(near) else None
            pts = centre + self.radii[None, :, None] * self.dirs[:, None, :]
            field = pattern_field(
                pts.reshape(-1, 2), centre[None], None, pillars, radius, None, self.fp
            ).reshape(len(self.angles), len(self.radii))
            pat = entrapping_pattern(centre[None], None, pillars, radius, None, self.fp, self.pp)
            contour = pat.contour.reshape(-1, 2)
            relative = contour - centre if np.isfinite(contour).all() else None
            self._grids[a] = (field, relative)
        return self._grids[a]

    def _lift(self, xy: np.ndarray, k: int) -> np.ndarray:
        """Closed 3D polyline at the target's altitude."""
        z = np.full((len(xy) + 1, 1), self.ep.position[k, self.n, 2])
        return np.hstack([np.vstack([xy, xy[:1]]), z])

    def true_contour(self, k: int) -> np.ndarray | None:
        """The V-GRN pattern around the true target at tick ``k`` (closed polyline)."""
        _, relative = self._grid(k)
        centre = self.ep.position[k, self.n, :2]
        return None if relative is None else self._lift(centre + relative, k)

    def captor_contour(self, k: int, level: float) -> np.ndarray | None:
        """The contour of the true pattern field at ``level`` (None if NaN or not closed)."""
        if not np.isfinite(level):
            return None
        field, _ = self._grid(k)
        above = field >= level
        if not above.any(axis=1).all():
            return None  # the level does not close around the target
        j = np.argmax(above, axis=1)
        jm = np.maximum(j - 1, 0)
        rows = np.arange(len(j))
        m0, m1 = field[rows, jm], field[rows, j]
        frac = np.where(j > 0, (level - m0) / np.maximum(m1 - m0, 1e-12), 0.0)
        r = self.radii[jm] + np.clip(frac, 0.0, 1.0) * (self.radii[j] - self.radii[jm])
        centre = self.ep.position[k, self.n, :2]
        return self._lift(centre + r[:, None] * self.dirs, k)
