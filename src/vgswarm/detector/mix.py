"""A training list that weights crops with tiny drones (the detector's weakest objects).

The held-out split's misses are mostly drones a few pixels across (docs/detector.md). Stage 4 of
the shipped model was fine-tuned on a list of crops drawn from generated datasets: every crop
holding a drone (captor or target) whose box is under ``max_side_px`` on its short side, filled
up to ``total`` with other crops drawn at random. The list is a text file of image paths, which
Ultralytics reads as a training set; labels stay beside the images in the datasets.

``python -m vgswarm.detector.mix OUT_DIR DATASET [DATASET ...]`` writes ``OUT_DIR/train.txt``
and ``OUT_DIR/data.yaml`` (validation: the first dataset's ``val`` split).
"""

from __future__ import annotations

import argparse
import random
from pathlib import Path

from vgswarm.errors import ConfigError
from vgswarm.perception.synthetic import CLASS_CAPTOR, CLASS_NAMES, CLASS_TARGET


def has_tiny_drone(label_file: Path, crop_px: float, max_side_px: float) -> bool:
    """Whether a YOLO label file (normalised to a ``crop_px`` square) holds a drone box whose
    short side is under ``max_side_px``."""
    for line in label_file.read_text().splitlines():
        parts = line.split()
        if len(parts) != 5:
            continue
        cls, _x, _y, w, h = parts
        if int(cls) in (CLASS_CAPTOR, CLASS_TARGET) and min(float(w), float(h)) * crop_px < (
            max_side_px
        ):
            return True
    return False


def tiny_drone_mix(datasets: list[Path], total: int = 1800, max_side_px: float = 5.0,
                   crop_px: float = 640.0, seed: int = 0) -> list[Path]:  # fmt: skip
    """Training images: all crops with a tiny drone, then random others up to ``total``
    (``random.Random(seed)``), shuffled. The order is reproducible for the same inputs."""
    tiny: list[Path] = []
    other: list[Path] = []
    for ds in datasets:
        labels = sorted((Path(ds) / "labels" / "train").glob("*.txt"))
        if not labels:
            raise ConfigError(f"no training labels in {Path(ds) / 'labels' / 'train'}")
        for lbl in labels:
            image = (Path(ds) / "images" / "train" / f"{lbl.stem}.png").resolve()
            (tiny if has_tiny_drone(lbl, crop_px, max_side_px) else other).append(image)
    rng = random.Random(seed)
    if len(tiny) >= total:
        chosen = rng.sample(tiny, total)
    else:
        chosen = tiny + rng.sample(other, min(total - len(tiny), len(other)))
    rng.shuffle(chosen)
    return chosen


def write_mix(out_dir: Path, datasets: list[Path], **kwargs) -> Path:
    """Write ``train.txt`` and ``data.yaml`` for :func:`tiny_drone_mix`; returns the yaml."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    images = tiny_drone_mix(datasets, **kwargs)
    (out_dir / "train.txt").write_text("".join(f"{p}\n" for p in images))
    names = "".join(f"  {i}: {n}\n" for i, n in enumerate(CLASS_NAMES))
    val = (Path(datasets[0]) / "images" / "val").resolve()
    yaml = out_dir / "data.yaml"
    yaml.write_text(f"path: {out_dir.resolve()}\ntrain: {(out_dir / 'train.txt').resolve()}\n"
                    f"val: {val}\nnames:\n{names}")  # fmt: skip
    return yaml


def main() -> None:
    """Command line: see the module docstring."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out")
    ap.add_argument("datasets", nargs="+")
    ap.add_argument("--total", type=int, default=1800)
    ap.add_argument("--max-side-px", type=float, default=5.0)
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args()
    path = write_mix(Path(a.out), [Path(d) for d in a.datasets], total=a.total,
                     max_side_px=a.max_side_px, seed=a.seed)  # fmt: skip
    print(path)


if __name__ == "__main__":
    main()
