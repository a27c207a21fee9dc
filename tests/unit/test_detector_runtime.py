"""Run-time detector pieces: decode + NMS on hand-made outputs, letterbox, camera mapping, AP."""

from __future__ import annotations

import numpy as np
import pytest

from vgswarm.detector.evaluate import average_precision, evaluate_predictions
from vgswarm.perception.camera import CameraRig
from vgswarm.perception.detector import (
    Detections,
    batched_nms,
    decode,
    letterbox,
    nms,
    to_cameras,
)


def _raw(rows: list[tuple[float, float, float, float, int, float]], nc: int = 3,
         pad: int = 20) -> np.ndarray:  # fmt: skip
    """A fake ``(1, 4 + nc, anchors)`` output: rows (cx, cy, w, h, class, score) then
    ``pad`` background anchors with low scores."""
    out = np.zeros((1, 4 + nc, len(rows) + pad), np.float32)
    for j, (cx, cy, w, h, c, s) in enumerate(rows):
        out[0, :4, j] = cx, cy, w, h
        out[0, 4 + c, j] = s
        out[0, 4 + (c + 1) % nc, j] = s / 3  # a weaker second class must not win
    out[0, :4, len(rows) :] = 50.0
    out[0, 4:, len(rows) :] = 0.01
    return out


def test_decode_threshold_nms_and_classes() -> None:
    raw = _raw([
        (100, 100, 40, 20, 0, 0.95),  # kept
        (102, 101, 40, 20, 0, 0.85),  # IoU ~0.85 with the first: suppressed
        (125, 100, 40, 20, 0, 0.80),  # IoU ~0.23 with the first: kept
        (101, 100, 40, 20, 1, 0.70),  # other class: never suppressed by class 0
        (300, 300, 10, 10, 2, 0.55),  # below the paper's 0.6: dropped
    ])  # fmt: skip
    det = decode(raw, conf=0.6, iou=0.5)
    assert det.n == 3
    np.testing.assert_allclose(det.scores, [0.95, 0.80, 0.70], atol=1e-6)
    np.testing.assert_array_equal(det.cls, [0, 0, 1])
    np.testing.assert_allclose(det.boxes[0], [80, 90, 120, 110])
    # A 2-D output (no batch axis) decodes the same.
    det2 = decode(raw[0], conf=0.6, iou=0.5)
    np.testing.assert_allclose(det2.boxes, det.boxes)


def test_decode_empty_and_iou_edge() -> None:
    assert decode(_raw([], pad=5), conf=0.6).n == 0
    # IoU exactly at the threshold keeps the box (suppression needs IoU > iou).
    a = np.array([[0, 0, 10, 10], [0, 0, 10, 10 * 0.5 / 1.0]], float)
    iou = 0.5  # box 2 is half of box 1: IoU 0.5
    np.testing.assert_array_equal(nms(a, np.array([0.9, 0.8]), iou), [0, 1])
    np.testing.assert_array_equal(nms(a, np.array([0.9, 0.8]), 0.49), [0])
    np.testing.assert_array_equal(
        batched_nms(a, np.array([0.9, 0.8]), np.array([0, 1]), 0.1), [0, 1]
    )


def test_letterbox_scale_and_padding() -> None:
    img = np.full((480, 640, 3), 7, np.uint8)
    canvas, s, (px, py) = letterbox(img, (640, 640))
    assert canvas.shape == (640, 640, 3) and s == 1.0 and (px, py) == (0.0, 80.0)
    assert canvas[0, 0, 0] == 114 and canvas[80, 0, 0] == 7 and canvas[559, 0, 0] == 7
    _, s1, pad = letterbox(np.zeros((960, 1280, 3), np.uint8), (960, 1280))
    assert s1 == 1.0 and pad == (0.0, 0.0)


def test_boxes_map_to_cameras() -> None:
    rig = CameraRig()
    det = Detections(
        boxes=np.array([[100, 100, 140, 120], [650, 500, 700, 520], [630, 200, 660, 220]], float),
        scores=np.array([0.9, 0.8, 0.7]), cls=np.array([0, 1, 0]),
    )  # fmt: skip
    cam, _, box, _ = to_cameras(det, rig)
    np.testing.assert_array_equal(cam, [0, 3, 1])  # front, left (bottom right), right
    np.testing.assert_allclose(box[0], [120, 110, 40, 20])
    np.testing.assert_allclose(box[1], [35, 30, 50, 20])
    # A box across the front/right seam belongs to the tile of its centre, clipped to it.
    np.testing.assert_allclose(box[2], [10, 210, 20, 20])


def test_average_precision_perfect_and_partial() -> None:
    gt = [np.array([[0, 10, 10, 20, 20], [1, 50, 50, 80, 70]], float)]
    perfect = [(gt[0][:, 1:], np.array([0.9, 0.8]), gt[0][:, 0].astype(int))]
    res = evaluate_predictions(perfect, gt)
    assert res["ap50"] == pytest.approx(1.0) and res["ap50_95"] == pytest.approx(1.0)
    shifted = gt[0][:, 1:] + np.array([[2, 0, 2, 0], [0, 0, 0, 0]])
    res2 = evaluate_predictions([(shifted, np.array([0.9, 0.8]), np.array([0, 1]))], gt)
    assert res2["ap50"] == pytest.approx(1.0) and res2["ap50_95"] < 1.0
    # A false positive scored above the true positive halves precision at full recall.
    tp = np.array([[False], [True]])
    ap = average_precision(tp, np.array([0.9, 0.5]), 1)
    assert ap[0] == pytest.approx(0.5)
