"""Training smoke test: a couple of iterations, export to ONNX, run it with onnxruntime.

Skipped unless the ``train`` extra (torch, torchvision, ultralytics, onnx, onnxslim) is installed.
"""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

pytest.importorskip("moderngl")
pytest.importorskip("ultralytics")
pytest.importorskip("onnxslim")


def test_train_one_epoch_and_export(tmp_path, monkeypatch) -> None:
    from vgswarm.detector.commands import ship
    from vgswarm.detector.train import TrainConfig, train
    from vgswarm.perception.detector import OnnxDetector

    monkeypatch.setenv("YOLO_CONFIG_DIR", str(tmp_path / "yolo"))
    # Render in another process: Mesa's llvmpipe and torch's triton each load an LLVM, and
    # loading both into one process crashes.
    data = tmp_path / "ds"
    code = (
        "from vgswarm.detector.dataset import DatasetConfig, generate; "
        f"generate({str(data)!r}, DatasetConfig(seed=7, train_frames=2, val_frames=1, "
        "test_frames=0, crops_per_frame=2), progress=False)"
    )
    subprocess.run([sys.executable, "-c", code], check=True, timeout=300)
    cfg = TrainConfig(epochs=1, batch=2, workers=0, threads=2)
    best = train(data / "data.yaml", tmp_path / "run", cfg)
    assert best.exists()
    info = ship(best, tmp_path / "m.onnx", data, tmp_path / "run")
    assert 1_200_000 < info["params"] < 1_500_000
    det = OnnxDetector(tmp_path / "m.onnx")
    assert det.input_shape == (960, 1280)
    out = det.detect(np.zeros((960, 1280, 3), np.uint8), conf=0.6)
    assert out.boxes.shape[1] == 4
