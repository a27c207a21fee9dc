"""Rendered sequences from flights, with the shipped CNN's detections: the data the detector
error model (:mod:`vgswarm.detector.calibrate`) is measured on.

A flight is one episode of a scenario (default ``open`` with ``realism=airsim``: quadrotor
captors whose body-fixed cameras tilt with them) flown by V-GRN on the synthetic detector.
From it, windows of consecutive control ticks are taken; at every tick of a window each
captor's stitched frame is rendered (:class:`~vgswarm.perception.render.Renderer`, the
environment drawn per captor and window, sensor noise per frame as in the training data) and
the ONNX detector runs on it. The file of a flight holds the world at each recorded tick (what the
synthetic detector needs to see the same frames) and the CNN's boxes with their scores.

Seed ``s`` fixes the flight (episode seed ``s``, ``d0`` from :attr:`FlightConfig.d0_m` in turn,
environments (one per captor and window) and pixel noise from ``SeedSequence([s, 19])``), so
a dataset directory can be extended with more seeds or resumed: a seed whose file exists is
kept.
"""

from __future__ import annotations

import hashlib
import json
import os
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from vgswarm.atomic import ensure_writable_dir, write_json_atomic
from vgswarm.errors import ConfigError
from vgswarm.sim.world import WorldView

FLIGHTS_VERSION = 2  # 2: an environment per captor and window
_WORLD_KEYS = ("time_s", "position", "velocity", "yaw", "tilt", "window")
_DET_KEYS = ("det_frame", "det_observer", "det_camera", "det_cls", "det_box", "det_score")


@dataclass(frozen=True)
class FlightConfig:
    """What a flight records. ``d0_m`` cycles with the seed (flight ``s`` starts at
    ``d0_m[s % len(d0_m)]``) so that a few seeds cover near and far drones."""

    scenario: str = "open"
    realism: str = "airsim"
    d0_m: tuple[float, ...] = (10.0, 16.0, 22.0)
    windows_s: tuple[float, ...] = (0.5, 6.0, 12.0)
    frames_per_window: int = 12
    conf: float = 0.6
    iou: float = 0.5
    environments: str = "per_observer"
    """``per_observer``: each captor's camera sequence of a window in its own environment
    (lighting, sky, ground: the CNN's recall depends on them much more than on the flight);
    ``per_window``: one for all captors of a window."""
    overrides: dict[str, object] = field(default_factory=dict)

    def spec(self, seed: int):
        from vgswarm.sim.scenarios import apply_overrides, builtin_scenario

        base = builtin_scenario(self.scenario)
        d0 = self.d0_m[seed % len(self.d0_m)]
        last = max(self.windows_s) + (self.frames_per_window + 1) * base.control_dt
        values = {"realism": self.realism, "d0": d0, "duration_s": last, **self.overrides}
        return apply_overrides(base, values)


def model_sha256(path: str | Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            digest.update(chunk)
    return digest.hexdigest()


def flight_path(directory: Path, seed: int) -> Path:
    return Path(directory) / f"flight_{seed:05d}.npz"


def record(directory: str | Path, seeds: list[int], cfg: FlightConfig | None = None,
           model: str | Path | None = None, threads: int | None = None,
           progress: bool = True) -> Path:  # fmt: skip
    """Record flights ``seeds`` into ``directory`` (``meta.json`` and one ``.npz`` per seed);
    seeds already recorded with the same settings are kept."""
    from tqdm import tqdm

    from vgswarm.perception.detector import DEFAULT_MODEL, OnnxDetector
    from vgswarm.perception.render import Renderer
    from vgswarm.perception.rendered import detector_threads

    cfg = cfg or FlightConfig()
    directory = ensure_writable_dir(Path(directory))
    model_path = Path(model) if model is not None else DEFAULT_MODEL
    meta = {"version": FLIGHTS_VERSION, "config": _jsonable(asdict(cfg)),
            "model": model_path.name, "model_sha256": model_sha256(model_path)}  # fmt: skip
    old = read_meta(directory) if (directory / "meta.json").exists() else None
    if old is not None:
        if {k: old.get(k) for k in ("version", "config", "model_sha256")} != {
            k: meta[k] for k in ("version", "config", "model_sha256")
        }:
            raise ConfigError(
                f"{directory} holds flights recorded with other settings or another model; "
                "record into a new directory"
            )
        meta["seeds"] = sorted(set(old.get("seeds", [])))
    else:
        meta["seeds"] = []
    detector = OnnxDetector(model_path, conf=cfg.conf, iou=cfg.iou,
                            threads=detector_threads() if threads is None else threads)  # fmt: skip
    renderer = None
    for seed in tqdm(seeds, desc="flights", disable=not progress):
        if seed < 0:
            raise ConfigError(f"seeds must be non-negative, got {seed}")
        path = flight_path(directory, seed)
        if not path.exists():
            if renderer is None:
                renderer = Renderer()
            arrays = _record_one(seed, cfg, detector, renderer, progress)
            _save_npz_atomic(path, arrays)
        meta["seeds"] = sorted(set(meta["seeds"]) | {int(seed)})
        write_json_atomic(directory / "meta.json", meta)
    return directory


def _jsonable(value):
    return json.loads(json.dumps(value))


def _record_one(seed: int, cfg: FlightConfig, detector, renderer, progress: bool) -> dict:
    from tqdm import tqdm

    from vgswarm.detector.dataset import sensor_noise
    from vgswarm.perception.render import Environment, RenderScene
    from vgswarm.registry import make_controller, make_sensor
    from vgswarm.sim.engine import run_episode

    spec = cfg.spec(seed)
    episode = run_episode(spec, seed, make_controller("vgrn"), make_sensor("vision", spec))
    dt = spec.control_dt
    ticks = []
    windows = []
    for w, start in enumerate(cfg.windows_s):
        k0 = round(start / dt)
        for k in range(k0, min(k0 + cfg.frames_per_window, episode.time_s.size)):
            ticks.append(k)
            windows.append(w)
    rng = np.random.default_rng(np.random.SeedSequence([seed, 19]))
    n = spec.captors
    if cfg.environments not in ("per_observer", "per_window"):
        raise ConfigError(f"environments must be per_observer or per_window, got "
                          f"{cfg.environments!r}")  # fmt: skip
    shared = cfg.environments == "per_window"
    envs = []
    for _ in cfg.windows_s:
        row = [Environment() if rng.random() < 0.15 else Environment.random(rng)
               for _ in range(1 if shared else n)]  # fmt: skip
        envs.append(row * n if shared else row)
    size = np.array([spec.captor.size_m] * n + [t.vehicle.size_m for t in spec.all_targets])
    worlds, dets = [], []
    for k, w in tqdm(list(zip(ticks, windows, strict=True)), desc=f"seed {seed}",
                     disable=not progress, leave=False):  # fmt: skip
        world = episode_world(episode, k, size)
        scene = RenderScene.from_world(world)
        per_observer = []
        for o in range(n):
            img = sensor_noise(renderer.render(scene, [o], envs[w][o])[0], rng)
            per_observer.append(detector.detect_cameras(img, renderer.rig))
        worlds.append(world)
        dets.append(per_observer)
    return flight_arrays(seed, worlds, windows, dets)


def flight_arrays(seed: int, worlds: list[WorldView], windows: list[int],
                  dets: list[list[tuple]]) -> dict[str, np.ndarray]:  # fmt: skip
    """The arrays of a flight file: ``worlds`` (one per frame, of one episode), the window of
    each frame, and per frame and observer the detections ``(camera, cls, box [cx, cy, w,
    h], score)``."""
    out: dict[str, list] = {key: [] for key in _WORLD_KEYS + _DET_KEYS}
    for f, (world, w) in enumerate(zip(worlds, windows, strict=True)):
        for o, (cam, cls, box, score) in enumerate(dets[f]):
            out["det_frame"].append(np.full(np.shape(cam), f))
            out["det_observer"].append(np.full(np.shape(cam), o))
            out["det_camera"].append(np.asarray(cam))
            out["det_cls"].append(np.asarray(cls))
            out["det_box"].append(np.asarray(box, dtype=float).reshape(-1, 4))
            out["det_score"].append(np.asarray(score, dtype=float))
        out["time_s"].append(world.time_s)
        out["position"].append(world.position)
        out["velocity"].append(world.velocity)
        out["yaw"].append(world.yaw)
        tilt = world.tilt if world.tilt is not None else np.zeros((world.kind.shape[0], 2))
        out["tilt"].append(tilt)
        out["window"].append(w)
    arrays = {key: np.asarray(out[key]) for key in _WORLD_KEYS}
    for key in _DET_KEYS:
        parts = out[key]
        arrays[key] = np.concatenate(parts) if parts else np.zeros(0)
    arrays["det_box"] = arrays["det_box"].reshape(-1, 4)
    first = worlds[0]
    arrays.update(kind=np.asarray(first.kind), radius=np.asarray(first.radius),
                  size=np.asarray(first.size), obstacles=np.asarray(first.obstacles),
                  n_captors=np.array(first.n_captors), seed=np.array(seed))  # fmt: skip
    return arrays


def save_flight(directory: str | Path, seed: int, arrays: dict[str, np.ndarray],
                meta: dict) -> Path:  # fmt: skip
    """Write flight ``seed`` (``arrays``: :func:`flight_arrays`) into ``directory`` and list
    it in its ``meta.json`` (``meta``: the directory's settings, written when new)."""
    directory = ensure_writable_dir(Path(directory))
    path = flight_path(directory, seed)
    _save_npz_atomic(path, arrays)
    old = read_meta(directory) if (directory / "meta.json").exists() else dict(meta)
    old["version"] = FLIGHTS_VERSION
    old["seeds"] = sorted(set(old.get("seeds", [])) | {int(seed)})
    write_json_atomic(directory / "meta.json", old)
    return path


def episode_world(episode, k: int, size: np.ndarray) -> WorldView:
    """The world of ``episode`` at tick ``k``, bodies tilted by their recorded roll and pitch."""
    tilt = np.stack([episode.roll[k], episode.pitch[k]], -1)
    return WorldView(
        time_s=float(episode.time_s[k]), position=episode.position[k],
        velocity=episode.velocity[k], yaw=episode.yaw[k], kind=episode.kind,
        radius=episode.radius, size=size, visible=np.ones(episode.kind.shape[0], bool),
        obstacles=episode.obstacles, n_captors=episode.n_captors, tilt=tilt,
    )  # fmt: skip


def _save_npz_atomic(path: Path, arrays: dict) -> None:
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        with open(tmp, "wb") as fh:
            np.savez_compressed(fh, **arrays)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def read_meta(directory: str | Path) -> dict:
    path = Path(directory) / "meta.json"
    try:
        meta = json.loads(path.read_text())
    except FileNotFoundError:
        raise ConfigError(
            f"{directory} holds no recorded flights (no meta.json); record them with "
            "`vgswarm record-flights`"
        ) from None
    except (OSError, ValueError) as err:
        raise ConfigError(f"cannot read {path}: {err}") from None
    if not isinstance(meta, dict) or meta.get("version") not in (1, FLIGHTS_VERSION):
        raise ConfigError(f"{path} is not a flights file (version 1 or {FLIGHTS_VERSION})")
    return meta


@dataclass
class Flight:
    """One recorded flight: worlds per frame and the CNN's detections."""

    seed: int
    worlds: list[WorldView]
    window: np.ndarray  # (F,) which window each frame belongs to
    det: dict[str, np.ndarray]  # det_* columns

    @property
    def n_frames(self) -> int:
        return len(self.worlds)


def load_flight(path: str | Path) -> Flight:
    """A flight file; a clear :class:`ConfigError` for a missing or damaged one."""
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as data:
            a = {key: data[key] for key in data.files}
    except FileNotFoundError:
        raise ConfigError(f"flight file {path} not found") from None
    except (OSError, ValueError, EOFError) as err:
        raise ConfigError(f"cannot read flight file {path}: {err}") from None
    needed = set(_WORLD_KEYS + _DET_KEYS) | {"kind", "radius", "size", "obstacles", "n_captors"}
    missing = sorted(needed - set(a))
    if missing:
        raise ConfigError(f"flight file {path} lacks {', '.join(missing)}")
    n = int(a["n_captors"])
    worlds = []
    for f in range(a["time_s"].shape[0]):
        worlds.append(WorldView(
            time_s=float(a["time_s"][f]), position=a["position"][f], velocity=a["velocity"][f],
            yaw=a["yaw"][f], kind=a["kind"], radius=a["radius"], size=a["size"],
            visible=np.ones(a["kind"].shape[0], bool), obstacles=a["obstacles"].reshape(-1, 4),
            n_captors=n, tilt=a["tilt"][f],
        ))  # fmt: skip
    det = {key: a[key] for key in _DET_KEYS}
    det["det_box"] = det["det_box"].reshape(-1, 4)
    return Flight(int(a.get("seed", -1)), worlds, a["window"].astype(np.int64), det)


def flight_files(directory: str | Path, seeds: list[int] | None = None) -> list[Path]:
    """The flight files of ``directory`` (those of ``seeds`` only, where given)."""
    meta = read_meta(directory)
    recorded = [int(s) for s in meta.get("seeds", [])]
    chosen = recorded if seeds is None else [int(s) for s in seeds]
    missing = [s for s in chosen if s not in recorded]
    if missing:
        raise ConfigError(
            f"{directory} holds no flight of seed(s) {', '.join(map(str, missing))} "
            f"(recorded: {', '.join(map(str, recorded)) or 'none'})"
        )
    if not chosen:
        raise ConfigError(f"{directory} holds no recorded flights")
    return [flight_path(Path(directory), s) for s in chosen]
