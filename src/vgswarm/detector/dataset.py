"""YOLO-format datasets rendered from random scenes, with exact projected boxes.

Every frame is one observer's stitched 2x2 frame of a random scene (captors, targets, pillars at
random distances, heights and attitudes; random sun, sky, ground and pillar textures; sensor
noise). Labels are :func:`vgswarm.perception.render.object_boxes`: the same geometry the
renderer draws, projected through the same camera model, so label and pixels agree to about a
pixel (tests check it).

Splits come from different seeds (``SeedSequence([seed, split])``), frame ``i`` of a split from
``SeedSequence([seed, split, i])``, so any frame can be regenerated alone. ``train`` and
``val`` hold crops at native pixel scale (objects keep the size they have in the full frame, so
a model trained on crops runs on the full 1280 x 960 frame; and Ultralytics validates at the
training size, which would shrink full frames); ``test`` holds full stitched frames for
:mod:`vgswarm.detector.evaluate`.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from vgswarm.errors import ConfigError
from vgswarm.perception.camera import CameraRig
from vgswarm.perception.render import Environment, Renderer, RenderScene, save_png, yaw_rotation
from vgswarm.perception.synthetic import CLASS_CAPTOR, CLASS_NAMES, CLASS_TARGET

SPLITS: dict[str, int] = {"train": 0, "val": 1, "test": 2}
# 2: pillars cut by an image border are labelled by the pixels they cover (render.object_boxes)
# 3: so are drones
DATASET_VERSION = 3
# settings a resumed dataset may change: more (or fewer) frames of the same kind
SIZES_OF_SPLITS = frozenset({"train_frames", "val_frames", "test_frames"})


@dataclass(frozen=True)
class DatasetConfig:
    """Sizes and the label rule of a generated dataset."""

    seed: int = 0
    train_frames: int = 600
    val_frames: int = 60
    test_frames: int = 100
    crop: int = 320
    crops_per_frame: int = 4
    min_side_px: float = 2.0  # both box sides at least this (the stride-4 head's limit)
    min_geo_px: float = 3.0  # and sqrt(w h) at least this; smaller objects stay unlabelled
    crop_keep_fraction: float = 0.4  # a box cut by a crop keeps a label if this much remains
    max_range_m: float = 28.0


def random_scene(rng: np.random.Generator, max_range_m: float = 28.0
                 ) -> tuple[RenderScene, int, Environment]:  # fmt: skip
    """A random scene, the observer's body index in it, and its environment."""
    alt = float(rng.uniform(0.6, 6.0)) if rng.random() < 0.8 else float(rng.uniform(6.0, 12.0))
    n_cap = int(rng.integers(0, 7))
    n_tgt = int(rng.integers(0, 3))
    if n_cap + n_tgt == 0:
        n_cap = 1
    pos = [np.array([0.0, 0.0, alt])]
    kind = [CLASS_CAPTOR]
    size = [0.35]
    tilt = np.deg2rad(4.0)
    yaw, pitch, roll = [rng.uniform(0, 2 * np.pi)], [rng.normal(0, tilt)], [rng.normal(0, tilt)]
    for k in range(n_cap + n_tgt):
        cls = CLASS_CAPTOR if k < n_cap else CLASS_TARGET
        # Log-uniform distance: many near, a fair share of tiny far ones.
        d = float(np.exp(rng.uniform(np.log(0.9), np.log(max_range_m))))
        az = rng.uniform(0, 2 * np.pi)
        z = float(np.clip(alt + rng.normal(0, 0.25 * d + 0.3), 0.3, 15.0))
        dz = z - alt
        hor = np.sqrt(max(d * d - dz * dz, 0.04))
        pos.append(np.array([hor * np.cos(az), hor * np.sin(az), z]))
        kind.append(cls)
        size.append(0.35 if cls == CLASS_CAPTOR else 0.9)
        yaw.append(rng.uniform(0, 2 * np.pi))
        pitch.append(rng.normal(0, np.deg2rad(8)))
        roll.append(rng.normal(0, np.deg2rad(8)))
    p = np.array(pos)
    n_pil = int(rng.integers(0, 6))
    pillars = []
    for _ in range(n_pil):
        for _try in range(10):
            d = rng.uniform(2.0, 30.0)
            az = rng.uniform(0, 2 * np.pi)
            r = rng.uniform(0.15, 1.2)
            c = np.array([d * np.cos(az), d * np.sin(az)])
            if np.all(np.hypot(*(p[:, :2] - c).T) > r + 0.8):
                pillars.append([c[0], c[1], r, rng.uniform(1.5, 15.0)])
                break
    scene = RenderScene(
        position=p,
        rotation=yaw_rotation(np.array(yaw), np.array(pitch), np.array(roll)),
        kind=np.array(kind),
        size=np.array(size),
        visible=np.ones(len(p), bool),
        obstacles=np.array(pillars, float).reshape(-1, 4),
    )
    env = Environment() if rng.random() < 0.15 else Environment.random(rng)
    return scene, 0, env


def stitched_labels(renderer: Renderer, scene: RenderScene, observer: int,
                    cfg: DatasetConfig) -> np.ndarray:  # fmt: skip
    """Labels ``(k, 5)`` ``[cls, u0, v0, u1, v1]`` in stitched pixels, after the size rule."""
    b = renderer.boxes(scene, observer, min_side_px=0.5)
    rig = renderer.rig
    if not b["cls"].size:
        return np.zeros((0, 5))
    lo = rig.to_stitched(b["camera"], b["box"][:, :2])
    hi = rig.to_stitched(b["camera"], b["box"][:, 2:])
    rows = np.column_stack([b["cls"], lo, hi])
    return rows[_size_ok(rows[:, 1:], cfg)]


def _size_ok(box: np.ndarray, cfg: DatasetConfig) -> np.ndarray:
    w, h = box[:, 2] - box[:, 0], box[:, 3] - box[:, 1]
    return (np.minimum(w, h) >= cfg.min_side_px) & (np.sqrt(np.maximum(w * h, 0)) >= cfg.min_geo_px)


def sensor_noise(img: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Gaussian pixel noise and, sometimes, a slight blur (what a cheap camera adds)."""
    out = img.astype(np.float32)
    if rng.random() < 0.3:
        # 3-tap separable blur of random strength: a slightly soft lens.
        a = rng.uniform(0.05, 0.25)
        out = (1 - 2 * a) * out + a * (np.roll(out, 1, 0) + np.roll(out, -1, 0))
        out = (1 - 2 * a) * out + a * (np.roll(out, 1, 1) + np.roll(out, -1, 1))
    sigma = np.float32(rng.uniform(0.0, 4.0))
    out += sigma * rng.standard_normal(size=out.shape, dtype=np.float32)
    return np.clip(out + 0.5, 0, 255).astype(np.uint8)


def _yolo_lines(rows: np.ndarray, width: int, height: int) -> str:
    lines = []
    for cls, u0, v0, u1, v1 in rows:
        cx, cy = (u0 + u1) / 2 / width, (v0 + v1) / 2 / height
        w, h = (u1 - u0) / width, (v1 - v0) / height
        lines.append(f"{int(cls)} {cx:.6f} {cy:.6f} {w:.6f} {h:.6f}")
    return "\n".join(lines) + ("\n" if lines else "")


def _crops(rows: np.ndarray, frame_wh: tuple[int, int], cfg: DatasetConfig,
           rng: np.random.Generator) -> list[tuple[int, int]]:  # fmt: skip
    """Top-left corners of crops: most around labelled objects, one at random."""
    w, h = frame_wh
    c = cfg.crop
    out = []
    for k in range(cfg.crops_per_frame):
        if rows.shape[0] and k < cfg.crops_per_frame - 1:
            r = rows[rng.integers(rows.shape[0])]
            cx, cy = (r[1] + r[3]) / 2, (r[2] + r[4]) / 2
            x0 = cx - rng.uniform(0.1, 0.9) * c
            y0 = cy - rng.uniform(0.1, 0.9) * c
        else:
            x0, y0 = rng.uniform(0, w - c), rng.uniform(0, h - c)
        out.append((int(np.clip(round(x0), 0, w - c)), int(np.clip(round(y0), 0, h - c))))
    return out


def _crop_rows(rows: np.ndarray, x0: int, y0: int, cfg: DatasetConfig) -> np.ndarray:
    if not rows.shape[0]:
        return rows
    c = cfg.crop
    box = rows[:, 1:] - np.array([x0, y0, x0, y0])
    clipped = np.clip(box, 0, c)
    area = (box[:, 2] - box[:, 0]) * (box[:, 3] - box[:, 1])
    kept = (clipped[:, 2] - clipped[:, 0]) * (clipped[:, 3] - clipped[:, 1])
    ok = (kept >= cfg.crop_keep_fraction * np.maximum(area, 1e-9)) & _size_ok(clipped, cfg)
    return np.column_stack([rows[ok, 0], clipped[ok]])


def frame(renderer: Renderer, cfg: DatasetConfig, split: str, index: int
          ) -> tuple[np.ndarray, np.ndarray, np.random.Generator]:  # fmt: skip
    """Frame ``index`` of ``split``: stitched image, labels ``[cls, u0, v0, u1, v1]`` and the
    generator positioned after the scene was drawn (for crops)."""
    rng = np.random.default_rng(np.random.SeedSequence([cfg.seed, SPLITS[split], index]))
    scene, obs, env = random_scene(rng, cfg.max_range_m)
    img = renderer.render(scene, [obs], env)[0]
    img = sensor_noise(img, rng)
    return img, stitched_labels(renderer, scene, obs, cfg), rng


def generate(out: str | Path, cfg: DatasetConfig | None = None, renderer: Renderer | None = None,
             progress: bool = True, resume: bool = False) -> Path:  # fmt: skip
    """Write the dataset to ``out`` (images/, labels/, data.yaml, meta.json). With ``resume``
    frames whose files all exist are kept (frames are deterministic, so this is safe); without
    it ``out`` must not hold a dataset already."""
    from tqdm import tqdm

    cfg = cfg or DatasetConfig()
    out = Path(out)
    if resume:
        _check_resumable(out, cfg)
    elif (out / "meta.json").exists() or any((out / "images").glob("*/*.png")):
        # writing over it would leave its extra frames, with their labels, among the new ones
        raise ConfigError(
            f"{out} already holds a dataset; pass --resume to keep its frames (same settings) "
            "or write to a new directory"
        )
    renderer = renderer or Renderer(CameraRig())
    w, h = renderer.size
    counts: dict[str, dict[str, int]] = {}
    for split, n in (("train", cfg.train_frames), ("val", cfg.val_frames),
                     ("test", cfg.test_frames)):  # fmt: skip
        (out / "images" / split).mkdir(parents=True, exist_ok=True)
        (out / "labels" / split).mkdir(parents=True, exist_ok=True)
        n_img = n_box = 0
        per_cls = np.zeros(len(CLASS_NAMES), int)
        for i in tqdm(range(n), desc=split, disable=not progress, leave=False):
            names = (
                [f"{i:05d}"]
                if split == "test"
                else [f"{i:05d}_{k}" for k in range(cfg.crops_per_frame)]
            )
            lbl = [out / "labels" / split / f"{nm}.txt" for nm in names]
            if resume and all(f.exists() and (out / "images" / split / f"{f.stem}.png").exists()
                              for f in lbl):  # fmt: skip
                for f in lbl:
                    size = (w, h) if split == "test" else (cfg.crop, cfg.crop)
                    rr = read_labels(f, *size)
                    n_img += 1
                    n_box += rr.shape[0]
                    per_cls += np.bincount(rr[:, 0].astype(int), minlength=len(CLASS_NAMES))
                continue
            img, rows, rng = frame(renderer, cfg, split, i)
            if split == "test":
                items = [(f"{i:05d}", img, rows, w, h)]
            else:
                items = []
                for k, (x0, y0) in enumerate(_crops(rows, (w, h), cfg, rng)):
                    sub = img[y0 : y0 + cfg.crop, x0 : x0 + cfg.crop]
                    items.append((f"{i:05d}_{k}", sub, _crop_rows(rows, x0, y0, cfg), cfg.crop,
                                  cfg.crop))  # fmt: skip
            for name, im, rr, iw, ih in items:
                save_png(str(out / "images" / split / f"{name}.png"), im)
                (out / "labels" / split / f"{name}.txt").write_text(_yolo_lines(rr, iw, ih))
                n_img += 1
                n_box += rr.shape[0]
                per_cls += np.bincount(rr[:, 0].astype(int), minlength=len(CLASS_NAMES))
        counts[split] = {
            "images": n_img,
            "boxes": n_box,
            **{CLASS_NAMES[c]: int(per_cls[c]) for c in range(len(CLASS_NAMES))},
        }
    names = "\n".join(f"  {i}: {n}" for i, n in enumerate(CLASS_NAMES))
    (out / "data.yaml").write_text(
        f"path: {out.resolve()}\ntrain: images/train\nval: images/val\ntest: images/test\n"
        f"names:\n{names}\n"
    )
    meta = {"version": DATASET_VERSION, "config": asdict(cfg), "counts": counts,
            "camera_model": renderer.rig.model.kind, "frame_size": [w, h]}  # fmt: skip
    (out / "meta.json").write_text(json.dumps(meta, indent=2) + "\n")
    return out


def _check_resumable(out: Path, cfg: DatasetConfig) -> None:
    """Refuse to resume into a dataset written with other settings or label rules: its frames
    would be mixed with different ones."""
    meta_path = out / "meta.json"
    if not meta_path.exists():
        return
    try:
        meta = json.loads(meta_path.read_text())
    except (OSError, ValueError) as exc:
        raise ConfigError(f"cannot read {meta_path} to resume: {exc}") from exc
    if meta.get("version") != DATASET_VERSION:
        raise ConfigError(
            f"{out} was written by dataset version {meta.get('version')}, this is version "
            f"{DATASET_VERSION} (other label rules); write to a new directory instead of --resume"
        )
    old = meta.get("config", {})
    changed = [k for k, v in asdict(cfg).items() if k not in SIZES_OF_SPLITS and old.get(k) != v]
    if changed:
        raise ConfigError(
            f"{out} was written with other settings ({', '.join(changed)}); resume with the same "
            "settings or write to a new directory"
        )


def read_labels(path: str | Path, width: int, height: int) -> np.ndarray:
    """YOLO label file to ``(k, 5)`` ``[cls, u0, v0, u1, v1]`` pixels."""
    text = Path(path).read_text().split()
    if not text:
        return np.zeros((0, 5))
    a = np.array(text, float).reshape(-1, 5)
    cx, cy, w, h = a[:, 1] * width, a[:, 2] * height, a[:, 3] * width, a[:, 4] * height
    return np.column_stack([a[:, 0], cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2])
