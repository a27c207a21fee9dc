"""Training the detector with Ultralytics (the ``train`` extra) and exporting it to ONNX.

Offline by construction: ``YOLO_OFFLINE=true`` and ``YOLO_AUTOINSTALL=false`` are set before
Ultralytics is imported, ``YOLO_CONFIG_DIR`` points at a writable folder that holds
``Ultralytics/Arial.ttf`` (a copy of matplotlib's DejaVuSans, so no font is fetched), the model
comes from our own YAML (never a ``.pt`` name that is not on disk), and AMP stays off (its check
downloads a reference model). Uses the first GPU when torch sees one, else the CPU with
``threads`` torch threads. Checkpoints (``last.pt`` every epoch) make runs resumable.
"""

from __future__ import annotations

import json
import os
import shutil
from dataclasses import asdict, dataclass
from pathlib import Path

MODEL_YAML = Path(__file__).with_name("model_yaml") / "vgdet_p2.yaml"


@dataclass(frozen=True)
class TrainConfig:
    """Hyper-parameters (Ultralytics names). Augmentation keeps objects near their native
    pixel size (``scale`` small) since the model runs on full frames at native resolution."""

    epochs: int = 60
    imgsz: int = 320
    batch: int = 16
    workers: int = 1
    threads: int = 1
    seed: int = 0
    patience: int = 100
    lr0: float = 0.002
    mosaic: float = 1.0
    close_mosaic: int = 3
    warmup_epochs: float = 1.0
    scale: float = 0.25
    translate: float = 0.1
    fliplr: float = 0.5
    hsv_h: float = 0.01
    hsv_s: float = 0.4
    hsv_v: float = 0.3
    optimizer: str = "AdamW"
    cos_lr: bool = False
    # wall-clock budget in hours (Ultralytics' ``time``): fits the schedule to it, epochs ignored
    time_h: float | None = None


def offline_env(config_dir: str | Path | None = None) -> Path:
    """Set the environment Ultralytics needs to run without any download; returns the
    config dir (default ``~/.cache/vgswarm/ultralytics``)."""
    cfg = Path(config_dir or os.environ.get("YOLO_CONFIG_DIR")
               or Path.home() / ".cache" / "vgswarm" / "ultralytics")  # fmt: skip
    font = cfg / "Ultralytics" / "Arial.ttf"
    if not font.exists():
        import matplotlib

        font.parent.mkdir(parents=True, exist_ok=True)
        src = Path(matplotlib.get_data_path()) / "fonts" / "ttf" / "DejaVuSans.ttf"
        shutil.copyfile(src, font)
    os.environ["YOLO_CONFIG_DIR"] = str(cfg)
    os.environ["YOLO_OFFLINE"] = "true"
    os.environ["YOLO_AUTOINSTALL"] = "false"
    return cfg


def pick_device() -> str:
    """``"0"`` when torch sees a CUDA GPU, else ``"cpu"``."""
    import torch

    return "0" if torch.cuda.is_available() else "cpu"


def train(data_yaml: str | Path, out_dir: str | Path, cfg: TrainConfig | None = None,
          resume: bool = False, device: str | None = None,
          init: str | Path | None = None) -> Path:  # fmt: skip
    """Train from scratch (or resume ``out_dir/train/weights/last.pt``, or continue from the
    weights ``init`` of an earlier run with a fresh schedule); returns best.pt."""
    cfg = cfg or TrainConfig()
    offline_env()
    import torch

    torch.set_num_threads(cfg.threads)
    from ultralytics import YOLO

    out_dir = Path(out_dir).resolve()
    last = out_dir / "train" / "weights" / "last.pt"
    device = device or pick_device()
    if resume and last.exists():
        model = YOLO(str(last))
        model.train(resume=True, device=device, workers=cfg.workers, amp=False)
    else:
        out_dir.mkdir(parents=True, exist_ok=True)
        (out_dir / "train_config.json").write_text(json.dumps(
            {**asdict(cfg), "model_yaml": MODEL_YAML.name, "data": str(data_yaml),
             "device": device, "init": str(init) if init else None}, indent=2) + "\n")  # fmt: skip
        model = YOLO(str(MODEL_YAML))
        model.train(
            data=str(data_yaml), project=str(out_dir), name="train", exist_ok=True,
            epochs=cfg.epochs, imgsz=cfg.imgsz, batch=cfg.batch, workers=cfg.workers,
            seed=cfg.seed, deterministic=True, patience=cfg.patience, device=device,
            amp=False, pretrained=str(init) if init else False, optimizer=cfg.optimizer,
            lr0=cfg.lr0,
            cos_lr=cfg.cos_lr, warmup_epochs=cfg.warmup_epochs, mosaic=cfg.mosaic,
            close_mosaic=cfg.close_mosaic,
            scale=cfg.scale, translate=cfg.translate, fliplr=cfg.fliplr, hsv_h=cfg.hsv_h,
            hsv_s=cfg.hsv_s, hsv_v=cfg.hsv_v, mixup=0.0, degrees=0.0, plots=False,
            save_period=-1, verbose=False, **({"time": cfg.time_h} if cfg.time_h else {}),
        )  # fmt: skip
    return out_dir / "train" / "weights" / "best.pt"


def export_onnx(weights: str | Path, out: str | Path, imgsz: tuple[int, int] = (960, 1280),
                opset: int = 17) -> Path:  # fmt: skip
    """Export ``weights`` to a static ONNX graph of input ``(1, 3, h, w)``; output
    ``(1, 4 + nc, anchors)`` (xywh in input pixels, then per-class sigmoid scores)."""
    offline_env()
    from ultralytics import YOLO

    model = YOLO(str(weights))
    path = model.export(format="onnx", imgsz=list(imgsz), opset=opset, simplify=True,
                        dynamic=False, nms=False, device="cpu")  # fmt: skip
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(path, out)
    return out


def count_parameters(weights: str | Path) -> int:
    """Parameters of a checkpoint's model."""
    offline_env()
    from ultralytics import YOLO

    return int(sum(p.numel() for p in YOLO(str(weights)).model.parameters()))


def main() -> None:
    """``python -m vgswarm.detector.train DATA OUT [--epochs N] [--resume]`` for nohup runs."""
    import argparse

    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("data")
    ap.add_argument("out")
    ap.add_argument("--epochs", type=int, default=TrainConfig.epochs)
    ap.add_argument("--batch", type=int, default=TrainConfig.batch)
    ap.add_argument("--threads", type=int, default=TrainConfig.threads)
    ap.add_argument("--resume", action="store_true")
    ap.add_argument("--init", default=None, help="continue from these weights (.pt)")
    ap.add_argument("--imgsz", type=int, default=TrainConfig.imgsz, help="the dataset's crop")
    ap.add_argument("--lr0", type=float, default=TrainConfig.lr0)
    ap.add_argument("--warmup-epochs", type=float, default=TrainConfig.warmup_epochs)
    ap.add_argument("--hours", type=float, default=None, help="time budget (overrides epochs)")
    a = ap.parse_args()
    cfg = TrainConfig(epochs=a.epochs, batch=a.batch, threads=a.threads, imgsz=a.imgsz,
                      lr0=a.lr0, warmup_epochs=a.warmup_epochs, time_h=a.hours)  # fmt: skip
    print(train(a.data, a.out, cfg, resume=a.resume, init=a.init))


if __name__ == "__main__":
    main()
