"""Closed loop on pixels: render every captor's four cameras, run the ONNX detector on each
stitched frame, and feed its boxes to the same ranging + local map chain as the vision sensor.

:class:`RenderedSensor` wraps a :class:`~vgswarm.perception.vision.VisionSensor` and swaps its
synthetic detector for one that renders and detects, so that everything after the boxes
(ranging, Kalman smoothing, the local map, the Perception it returns) is the vision sensor's own
code. Per-tick wall time of each stage is kept in :attr:`RenderedSensor.timing`.
"""

from __future__ import annotations

import os
import time
from pathlib import Path

import numpy as np

from vgswarm.interface import Perception
from vgswarm.perception.detector import PAPER_CONF, PAPER_IOU, OnnxDetector, detections_table
from vgswarm.perception.render import Environment, Renderer, RenderScene
from vgswarm.perception.synthetic import DetectionTable, Scene
from vgswarm.perception.vision import VisionConfig, VisionSensor
from vgswarm.sim.world import WorldView


class _RenderedDetections:
    """Stands in for the synthetic detector inside the vision sensor: ignores the geometric
    :class:`Scene` and detects on the rendered frames of the current world instead."""

    # the geometric scene is not looked at, so no body in it need be culled
    reach = float("inf")

    def __init__(self, owner: RenderedSensor) -> None:
        self.owner = owner

    def detect(self, scene: Scene, rng: np.random.Generator | None = None) -> DetectionTable:
        return self.owner._detect_current()

    def detect_world(
        self, world: WorldView, rng: np.random.Generator | None, altitude: np.ndarray | None
    ) -> tuple[DetectionTable, np.ndarray]:
        """The detections and the captors' altitudes (their true heights where None)."""
        height = world.position[: world.n_captors, 2] if altitude is None else altitude
        return self.owner._detect_current(), np.ascontiguousarray(height, dtype=np.float64)


class RenderedSensor:
    """Sensor protocol (``reset`` / ``sense``) on rendered images and the ONNX detector."""

    name = "rendered"

    def __init__(self, config: VisionConfig | None = None, model: str | Path | None = None,
                 conf: float = PAPER_CONF, iou: float = PAPER_IOU, threads: int | None = None,
                 environment: Environment | None = None, keep_frames: bool = False,
                 ) -> None:  # fmt: skip
        self.vision = VisionSensor(config)
        if not hasattr(self.vision, "detector"):
            raise RuntimeError("VisionSensor no longer exposes .detector; update RenderedSensor")
        self.rig = self.vision.rig
        self.threads = detector_threads() if threads is None else int(threads)
        self.detector = OnnxDetector(model, conf=conf, iou=iou, threads=self.threads)
        self.environment = environment or Environment()
        self.keep_frames = keep_frames
        self.renderer: Renderer | None = None
        self.vision.detector = _RenderedDetections(self)
        self._world: WorldView | None = None
        self.last_frames: np.ndarray | None = None
        self.timing: dict[str, list[float]] = {}
        self._tick: dict[str, float] = {}

    def reset(self, n_captors: int, rng: np.random.Generator) -> None:
        """Forget maps and timings; sense for ``n_captors`` captors."""
        if self.renderer is None:
            # The GL context is made lazily: building the sensor stays cheap.
            self.renderer = Renderer(self.rig)
        self.vision.reset(n_captors, rng)
        self.timing = {"render_s": [], "detect_s": [], "chain_s": [], "total_s": []}

    @property
    def n_captors(self) -> int:
        return self.vision.n_captors

    def sense(self, world: WorldView, own_velocity_body: np.ndarray, yaw_rate: np.ndarray,
              dt: float, altitude: np.ndarray | None = None,
              attitude: np.ndarray | None = None) -> Perception:  # fmt: skip
        """One frame for every captor, from what its rendered cameras show (tilted with the
        bodies where the world models their attitude)."""
        self._world = world
        self._tick = {"render_s": 0.0, "detect_s": 0.0}
        t0 = time.perf_counter()
        perception = self.vision.sense(world, own_velocity_body, yaw_rate, dt, altitude,
                                       attitude)  # fmt: skip
        total = time.perf_counter() - t0
        self.timing["render_s"].append(self._tick["render_s"])
        self.timing["detect_s"].append(self._tick["detect_s"])
        self.timing["chain_s"].append(total - self._tick["render_s"] - self._tick["detect_s"])
        self.timing["total_s"].append(total)
        return perception

    def coast(self, time_s: float, own_velocity_body: np.ndarray, yaw_rate: np.ndarray,
              dt: float) -> Perception:  # fmt: skip
        """A tick without a new detector output (:meth:`VisionSensor.coast`): nothing is
        rendered."""
        return self.vision.coast(time_s, own_velocity_body, yaw_rate, dt)

    @property
    def last_detections(self) -> DetectionTable:
        return self.vision.last_detections

    def _detect_current(self) -> DetectionTable:
        if self._world is None or self.renderer is None:
            raise RuntimeError("call RenderedSensor.reset(...) and sense(...) first")
        world = self._world
        t0 = time.perf_counter()
        frames = self.renderer.render(RenderScene.from_world(world),
                                      np.arange(world.n_captors), self.environment)  # fmt: skip
        t1 = time.perf_counter()
        table = detections_table(frames, self.detector, self.rig)
        t2 = time.perf_counter()
        self._tick["render_s"] += t1 - t0
        self._tick["detect_s"] += t2 - t1
        self.last_frames = frames if self.keep_frames else None
        return table

    def timing_summary(self) -> dict[str, float]:
        """Mean milliseconds per control tick of each stage, and ticks counted."""
        out: dict[str, float] = {k.replace("_s", "_ms"): float(1000 * np.mean(v)) if v else 0.0
                                 for k, v in self.timing.items()}  # fmt: skip
        out["ticks"] = float(len(self.timing.get("total_s", [])))
        n = max(self.n_captors, 1)
        out["render_ms_per_drone"] = out.get("render_ms", 0.0) / n
        out["detect_ms_per_frame"] = out.get("detect_ms", 0.0) / n
        out["detector_threads"] = float(self.threads)
        return out


def detector_threads() -> int:
    """onnxruntime threads for the closed loop: ``OMP_NUM_THREADS`` where set (joblib's sweep
    workers and the single-core benchmarks set it), else every core."""
    try:
        wanted = int(os.environ.get("OMP_NUM_THREADS", ""))
    except ValueError:
        wanted = 0
    return max(1, wanted if wanted > 0 else (os.cpu_count() or 1))


def make_rendered_sensor(spec: object | None = None) -> RenderedSensor:
    """Factory for ``registry.SENSORS["rendered"]`` (takes the scenario spec, like the others;
    the shipped model and default camera model need nothing from it)."""
    return RenderedSensor()
