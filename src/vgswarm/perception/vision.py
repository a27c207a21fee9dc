"""The vision sensor: four cameras -> synthetic detections -> ranging -> local map -> Perception,
and the ranging evaluation against ground truth (error over distance, table and plot).
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from vgswarm.compiled import check_threads
from vgswarm.geometry import norm
from vgswarm.interface import Perception
from vgswarm.perception.camera import DEFAULT_CAMERA_KIND, CameraKind, CameraModel, CameraRig
from vgswarm.perception.localmap import BoxRejections, LocalMap, LocalMapConfig
from vgswarm.perception.ranging import Ranger, RangingModel
from vgswarm.perception.synthetic import (
    CLASS_CAPTOR,
    CLASS_NAMES,
    CLASS_OBSTACLE,
    CLASS_TARGET,
    DetectionTable,
    DetectorConfig,
    DetectorNoise,
    Scene,
    SyntheticDetector,
)
from vgswarm.sim.world import WorldView


class VisionConfig(BaseModel):
    """Settings of the whole vision chain. ``ranging_path`` None uses the shipped coefficients
    of ``camera_model``; ``position`` picks X, Y, Z from the camera model (exact) or the
    paper's eq. 3; ``drone_measure`` overrides the coefficient file's primary box measure for
    drones (``"area"`` is the paper's eq. 2; the shipped files use ``"width"``, see
    :mod:`vgswarm.perception.ranging`)."""

    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)

    camera_model: CameraKind = DEFAULT_CAMERA_KIND
    detector: DetectorConfig = Field(default_factory=DetectorConfig)
    local_map: LocalMapConfig = Field(default_factory=LocalMapConfig)
    ranging_path: str | None = None
    position: Literal["camera", "paper"] = "camera"
    obstacle_ranging: Literal["ground", "width"] = "ground"
    drone_measure: Literal["area", "width", "height"] | None = None
    max_targets: int = Field(4, ge=1)
    max_neighbours: int = Field(16, ge=1)
    max_obstacles: int = Field(16, ge=1)

    def with_noise(self, noise: DetectorNoise | str) -> VisionConfig:
        """A copy with another detector noise (a :class:`DetectorNoise` or a preset name)."""
        if isinstance(noise, str):
            noise = DetectorNoise.preset(noise)
        return self.model_copy(
            update={"detector": self.detector.model_copy(update={"noise": noise})}
        )


class VisionSensor:
    """What each captor's own cameras tell it, batched over captors.

    Row ``i`` of every output depends only on what captor ``i``'s cameras see and on its own
    odometry; the ground-truth :class:`WorldView` only drives the synthetic cameras (and gives
    each captor its own altitude, as its altimeter would).
    """

    name = "vision"

    def __init__(
        self,
        config: VisionConfig | None = None,
        ranging: RangingModel | None = None,
        threads: int = 1,
    ) -> None:
        """``threads`` > 1 shares the detector's projections and the local map's association
        among threads (the same perception for any number)."""
        self.config = config or VisionConfig()
        self.threads = check_threads(threads)
        c = self.config
        self.rig = CameraRig(CameraModel(c.camera_model))
        if ranging is None:
            ranging = (
                RangingModel.load(c.ranging_path)
                if c.ranging_path
                else RangingModel.default(c.camera_model)
            )
        self.ranging = ranging
        self.detector = SyntheticDetector(self.rig, c.detector, self.threads)
        self.ranger = Ranger(self.rig, ranging, c.position, c.obstacle_ranging, c.drone_measure,
                             c.detector.shapes)  # fmt: skip
        self.map = LocalMap(self.rig, self.ranger, c.local_map, self.threads)
        self.n_captors = 0
        self._rng: np.random.Generator | None = None
        self.last_detections = DetectionTable.empty()

    @property
    def rejections(self) -> BoxRejections:
        """Detections rejected at the local map's input since :meth:`reset`."""
        return self.map.rejections

    def reset(self, n_captors: int, rng: np.random.Generator) -> None:
        """Forget all maps; sense for ``n_captors`` captors with randomness from ``rng``."""
        self.n_captors = int(n_captors)
        self._rng = rng
        self.map.reset(self.n_captors)
        self.last_detections = DetectionTable.empty()
        reset_detector = getattr(self.detector, "reset", None)  # the measured noise's memory
        if reset_detector is not None:
            reset_detector()

    def sense(
        self,
        world: WorldView,
        own_velocity_body: np.ndarray,
        yaw_rate: np.ndarray,
        dt: float,
        altitude: np.ndarray | None = None,
        attitude: np.ndarray | None = None,
    ) -> Perception:
        """One frame for every captor: ``own_velocity_body`` ``(n, 3)`` and ``yaw_rate``
        ``(n,)`` are each captor's odometry over the last ``dt`` seconds, ``altitude (n,)``
        its altimeter's reading (None: the truth), ``attitude (n, 2)`` its AHRS's roll and
        pitch, which de-rotate what its body-fixed cameras see (None: level cameras)."""
        if self._rng is None:
            raise RuntimeError("call VisionSensor.reset(n_captors, rng) before sensing")
        if world.n_captors != self.n_captors:
            raise ValueError(
                f"VisionSensor was reset for {self.n_captors} captors but the world has "
                f"{world.n_captors}; call reset(n_captors, rng) first"
            )
        det, altitude = self.detector.detect_world(world, self._rng, altitude)
        return self._update(det, own_velocity_body, yaw_rate, dt, world.time_s, altitude,
                            attitude)  # fmt: skip

    def sense_scene(
        self,
        scene: Scene,
        own_velocity_body: np.ndarray,
        yaw_rate: np.ndarray,
        dt: float,
        time_s: float = 0.0,
        attitude: np.ndarray | None = None,
    ) -> Perception:
        """Like :meth:`sense` for a ready-made :class:`Scene` (one row per observer; its
        ``tilt`` is the cameras' true tilt, ``attitude`` the AHRS's estimate of it)."""
        if self._rng is None:
            raise RuntimeError("call VisionSensor.reset(n_captors, rng) before sensing")
        if scene.n_observers != self.n_captors:
            raise ValueError(f"scene has {scene.n_observers} observers, expected {self.n_captors}")
        det = self.detector.detect(scene, self._rng)
        return self._update(det, own_velocity_body, yaw_rate, dt, time_s, scene.altitude,
                            attitude)  # fmt: skip

    def _update(self, det, own_velocity_body, yaw_rate, dt, time_s, altitude, attitude):
        """The maps after the detections ``det``, and what they report."""
        v = np.asarray(own_velocity_body, dtype=float).reshape(self.n_captors, 3)
        w = np.asarray(yaw_rate, dtype=float).reshape(self.n_captors)
        self.last_detections = det
        self.map.step(det, v, w, dt, altitude, attitude)
        return self._perception(time_s, v, w)

    def coast(
        self, time_s: float, own_velocity_body: np.ndarray, yaw_rate: np.ndarray, dt: float
    ) -> Perception:
        """A tick without a new detector output: each captor's map moves by its odometry
        (:meth:`LocalMap.coast`) and reports what it holds."""
        if self._rng is None:
            raise RuntimeError("call VisionSensor.reset(n_captors, rng) before sensing")
        v = np.asarray(own_velocity_body, dtype=float).reshape(self.n_captors, 3)
        w = np.asarray(yaw_rate, dtype=float).reshape(self.n_captors)
        self.map.coast(v, w, dt)
        self.last_detections = DetectionTable.empty()
        return self._perception(time_s, v, w)

    def _perception(
        self, time_s: float, own_velocity: np.ndarray, yaw_rate: np.ndarray
    ) -> Perception:
        c, m = self.config, self.map
        near = m.nearest_all({CLASS_TARGET: c.max_targets, CLASS_CAPTOR: c.max_neighbours,
                              CLASS_OBSTACLE: c.max_obstacles})  # fmt: skip
        targets, t_mask, _ = near[CLASS_TARGET]
        neigh, n_mask, _ = near[CLASS_CAPTOR]
        obs, o_mask, radius = near[CLASS_OBSTACLE]
        return Perception(
            time_s=float(time_s),
            targets=targets,
            target_mask=t_mask,
            neighbours=neigh,
            neighbour_mask=n_mask,
            obstacles=obs,
            obstacle_radius=radius,
            obstacle_mask=o_mask,
            own_velocity=own_velocity.copy(),
            own_yaw_rate=yaw_rate.copy(),
        )


# -- ranging evaluation ----------------------------------------------------------------------
@dataclass(frozen=True)
class RangingEvaluation:
    """Position error of the vision chain against ground truth, by distance bin.

    ``table`` rows: class name (or ``"all"``), bin ``[lo, hi)`` in metres, samples, detection
    rate, mean / median / p95 relative position error in %. ``samples`` holds per-sample
    class, true distance, bearing (deg, clockwise from the nose) and relative error (NaN when
    the object was not in the map).
    """

    table: list[dict[str, float | str | int]]
    summary: dict[str, float | int]
    samples: dict[str, np.ndarray] = field(repr=False)

    def to_dict(self) -> dict:
        """JSON-ready summary and table."""
        return {**self.summary, "table": self.table}

    def to_csv(self, path: str | Path) -> Path:
        """Write the table as CSV."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        cols = list(self.table[0].keys()) if self.table else []
        lines = [",".join(cols)]
        for row in self.table:
            lines.append(",".join(f"{row[c]:.4g}" if isinstance(row[c], float) else str(row[c])
                                  for c in cols))  # fmt: skip
        path.write_text("\n".join(lines) + "\n")
        return path


def _eval_scene(
    cls: np.ndarray, dist: np.ndarray, bearing: np.ndarray, aspect: np.ndarray,
    altitude: float, height_offset: float, config: VisionConfig,
) -> Scene:  # fmt: skip
    n = dist.shape[0]
    rel = np.zeros((n, 1, 3))
    hor = np.sqrt(np.maximum(dist**2 - height_offset**2, 0.0))
    rel[:, 0, 0] = hor * np.sin(bearing)
    rel[:, 0, 1] = hor * np.cos(bearing)
    rel[:, 0, 2] = height_offset
    shapes = config.detector.shapes
    size = np.where(cls == CLASS_TARGET, 0.9, 0.35)
    ratio = np.where(cls == CLASS_TARGET, shapes.target_height_ratio, shapes.captor_height_ratio)
    return Scene(
        rel, size[:, None], (size * ratio)[:, None], cls[:, None], np.ones((n, 1), bool),
        np.zeros((n, 1), int), aspect[:, None], np.zeros((n, 0, 5)), np.zeros((n, 0), bool),
        np.zeros((n, 0), int), np.full(n, altitude),
    )  # fmt: skip


def evaluate_ranging(
    config: VisionConfig | None = None,
    ranging: RangingModel | None = None,
    *,
    distances: np.ndarray | None = None,
    bearings_deg: np.ndarray | None = None,
    classes: tuple[int, ...] = (CLASS_CAPTOR, CLASS_TARGET),
    frames: int = 20,
    warmup: int = 10,
    dt: float = 0.05,
    altitude: float = 2.0,
    height_offset_m: float = 0.0,
    bin_edges: np.ndarray | None = None,
    seed: int = 0,
) -> RangingEvaluation:
    """Measure the chain's position error for static drones placed around a static observer.

    Every (class, distance, bearing) is one observer looking at one drone ``height_offset_m``
    above its own altitude (distances are 3D; default: distances 0.75-14.75 m every 0.5 m,
    bearings every 15 deg, captors and targets,
    each drone turned at random so that view-dependent box errors are sampled). The sensor runs
    ``frames`` frames at ``dt``; the errors of the map's estimate in the frames after
    ``warmup`` are the samples (as the paper averages 20+ estimates per observation point).
    """
    config = config or VisionConfig()
    distances = np.arange(0.75, 15.0, 0.5) if distances is None else np.asarray(distances, float)
    bearings_deg = np.arange(0.0, 360.0, 15.0) if bearings_deg is None else np.asarray(
        bearings_deg, float)  # fmt: skip
    edges = np.arange(0.0, 16.0, 1.0) if bin_edges is None else np.asarray(bin_edges, float)
    cc, dd, bb = np.meshgrid(np.asarray(classes), distances, np.deg2rad(bearings_deg),
                             indexing="ij")  # fmt: skip
    cls, dist, bear = cc.ravel(), dd.ravel(), bb.ravel()
    rng = np.random.default_rng(seed)
    aspect = rng.uniform(0.0, 2 * np.pi, size=dist.shape)
    scene = _eval_scene(cls, dist, bear, aspect, altitude, height_offset_m, config)
    truth = scene.rel_pos[:, 0, :]
    sensor = VisionSensor(config, ranging)
    n = dist.shape[0]
    sensor.reset(n, rng)
    zeros3, zeros1 = np.zeros((n, 3)), np.zeros(n)
    errs = []
    for f in range(frames):
        p = sensor.sense_scene(scene, zeros3, zeros1, dt, f * dt)
        if f < warmup:
            continue
        est = np.where((cls == CLASS_TARGET)[:, None, None], _pad(p.targets, p.neighbours),
                       _pad(p.neighbours, p.targets))  # fmt: skip
        mask = np.where((cls == CLASS_TARGET)[:, None], _pad(p.target_mask, p.neighbour_mask),
                        _pad(p.neighbour_mask, p.target_mask))  # fmt: skip
        e = norm(est - truth[:, None, :], axis=-1)
        e = np.where(mask, e, np.inf).min(axis=1)
        errs.append(np.where(np.isfinite(e), e / dist, np.nan))
    rel = np.stack(errs, axis=1)  # (n, frames - warmup)
    k = rel.shape[1]
    samples = {
        "cls": np.repeat(cls, k),
        "distance": np.repeat(dist, k),
        "bearing_deg": np.repeat(np.rad2deg(bear), k),
        "rel_error": rel.ravel(),
    }
    return _summarise(samples, classes, edges)


def _pad(a: np.ndarray, like: np.ndarray) -> np.ndarray:
    k = max(a.shape[1], like.shape[1])
    if a.shape[1] == k:
        return a
    pad = [(0, 0), (0, k - a.shape[1])] + [(0, 0)] * (a.ndim - 2)
    return np.pad(a, pad)


def _stats(rel: np.ndarray) -> dict[str, float | int]:
    ok = rel[np.isfinite(rel)]
    if ok.size == 0:
        return {"n": int(rel.size), "detection_rate": 0.0, "mean_pct": float("nan"),
                "median_pct": float("nan"), "p95_pct": float("nan")}  # fmt: skip
    return {
        "n": int(rel.size),
        "detection_rate": float(ok.size / rel.size),
        "mean_pct": float(100 * ok.mean()),
        "median_pct": float(100 * np.median(ok)),
        "p95_pct": float(100 * np.percentile(ok, 95)),
    }


def _summarise(
    samples: dict[str, np.ndarray], classes: tuple[int, ...], edges: np.ndarray
) -> RangingEvaluation:
    table: list[dict[str, float | str | int]] = []
    groups = [(CLASS_NAMES[c], samples["cls"] == c) for c in classes]
    groups.append(("all", np.ones(samples["cls"].shape, dtype=bool)))
    for name, sel in groups:
        for lo, hi in itertools.pairwise(edges):
            inb = sel & (samples["distance"] >= lo) & (samples["distance"] < hi)
            if inb.any():
                table.append({"class": name, "lo_m": float(lo), "hi_m": float(hi),
                              **_stats(samples["rel_error"][inb])})  # fmt: skip
    near = samples["distance"] <= 10.0
    s_all = _stats(samples["rel_error"][near])
    summary: dict[str, float | int] = {
        "mean_rel_error_within_10m_pct": s_all["mean_pct"],
        "p95_rel_error_within_10m_pct": s_all["p95_pct"],
        "median_rel_error_within_10m_pct": s_all["median_pct"],
        "detection_rate_within_10m": s_all["detection_rate"],
        "n_samples_within_10m": s_all["n"],
    }
    for c in classes:
        s_c = _stats(samples["rel_error"][near & (samples["cls"] == c)])
        summary[f"{CLASS_NAMES[c]}_mean_rel_error_within_10m_pct"] = s_c["mean_pct"]
        summary[f"{CLASS_NAMES[c]}_p95_rel_error_within_10m_pct"] = s_c["p95_pct"]
    return RangingEvaluation(table, summary, samples)


def plot_ranging_errors(evaluation: RangingEvaluation, path: str | Path) -> Path:
    """Draw mean and p95 relative position error against distance per class to a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig, ax = plt.subplots(figsize=(7, 4.2), dpi=120)
    names = sorted({str(r["class"]) for r in evaluation.table}, key=lambda s: (s == "all", s))
    for i, name in enumerate(names):
        rows = [r for r in evaluation.table if r["class"] == name]
        mid = [(float(r["lo_m"]) + float(r["hi_m"])) / 2 for r in rows]
        colour = f"C{i}"
        width = 2.2 if name == "all" else 1.4
        ax.plot(mid, [r["mean_pct"] for r in rows], "-o", color=colour, lw=width, ms=3,
                label=f"{name} mean")  # fmt: skip
        ax.plot(mid, [r["p95_pct"] for r in rows], "--", color=colour, lw=1.0,
                label=f"{name} p95")  # fmt: skip
    ax.axhline(5.0, color="k", lw=0.8, ls=":", label="5 % target (mean)")
    ax.axhline(11.0, color="0.5", lw=0.8, ls="-.", label="paper: < 11 %")
    ax.axvline(10.0, color="0.6", lw=0.8)
    ax.set_xlabel("true distance (m)")
    ax.set_ylabel("relative position error (%)")
    s = evaluation.summary
    ax.set_title(
        f"vision ranging: mean {s['mean_rel_error_within_10m_pct']:.2f} %, "
        f"p95 {s['p95_rel_error_within_10m_pct']:.2f} % within 10 m",
        fontsize=10,
    )
    ax.set_ylim(bottom=0)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path
