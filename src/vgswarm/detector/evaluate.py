"""AP50 and AP50-95 of the run-time detector (numpy + onnxruntime only) on full stitched frames.

Average precision as COCO computes it: per class, detections of all images sorted by score,
greedily matched (highest score first) to the unmatched ground truth box of best IoU at each
threshold 0.50, 0.55, ..., 0.95; the precision envelope sampled at 101 recall points; mean over
the classes that have ground truth. Detections use the paper's NMS IoU 0.5 and a confidence
floor of 0.001 (the paper reports AP at p_conf = 0.1 %); ``recall_at_conf`` and
``precision_at_conf`` give the operating point at the run-time threshold 0.6.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from vgswarm.perception.detector import PAPER_CONF, OnnxDetector, box_iou_matrix
from vgswarm.perception.synthetic import CLASS_NAMES

IOU_THRESHOLDS = np.round(np.arange(0.5, 0.96, 0.05), 2)


def _match(det_boxes: np.ndarray, det_scores: np.ndarray, gt: np.ndarray,
           thresholds: np.ndarray) -> np.ndarray:  # fmt: skip
    """True-positive flags ``(len(det), len(thresholds))`` for one image and class."""
    tp = np.zeros((det_boxes.shape[0], thresholds.size), dtype=bool)
    if not det_boxes.shape[0] or not gt.shape[0]:
        return tp
    iou = box_iou_matrix(det_boxes, gt)
    order = np.argsort(-det_scores, kind="stable")
    for t, thr in enumerate(thresholds):
        used = np.zeros(gt.shape[0], dtype=bool)
        for i in order:
            cand = np.where(used, -1.0, iou[i])
            j = int(np.argmax(cand))
            if cand[j] >= thr:
                used[j] = True
                tp[i, t] = True
    return tp


def average_precision(tp: np.ndarray, scores: np.ndarray, n_gt: int) -> np.ndarray:
    """AP per threshold (101-point interpolation) from stacked TP flags and scores."""
    if n_gt == 0:
        return np.full(tp.shape[1], np.nan)
    if tp.shape[0] == 0:
        return np.zeros(tp.shape[1])
    order = np.argsort(-scores, kind="stable")
    tps = np.cumsum(tp[order], axis=0)
    fps = np.cumsum(~tp[order], axis=0)
    recall = tps / n_gt
    precision = tps / np.maximum(tps + fps, 1)
    # Monotone envelope from the right, then sample at recall 0, 0.01, ..., 1.
    env = np.maximum.accumulate(precision[::-1], axis=0)[::-1]
    grid = np.linspace(0, 1, 101)
    ap = np.zeros(tp.shape[1])
    for t in range(tp.shape[1]):
        idx = np.searchsorted(recall[:, t], grid, side="left")
        ok = idx < recall.shape[0]
        ap[t] = np.where(ok, env[np.minimum(idx, recall.shape[0] - 1), t], 0.0).mean()
    return ap


def evaluate_predictions(preds: list[tuple[np.ndarray, np.ndarray, np.ndarray]],
                         truths: list[np.ndarray], n_classes: int = len(CLASS_NAMES),
                         conf: float = PAPER_CONF) -> dict:  # fmt: skip
    """AP metrics from per-image predictions ``(boxes xyxy, scores, cls)`` and ground truth
    ``(k, 5)`` ``[cls, x0, y0, x1, y1]``."""
    per_class = {}
    aps = []
    tp_conf = fp_conf = n_gt_all = 0
    for c in range(n_classes):
        tps, scs, n_gt = [], [], 0
        for (boxes, scores, cls), gt in zip(preds, truths, strict=True):
            d = cls == c
            g = gt[gt[:, 0] == c, 1:]
            n_gt += g.shape[0]
            tp = _match(boxes[d], scores[d], g, IOU_THRESHOLDS)
            tps.append(tp)
            scs.append(scores[d])
            hi = scores[d] >= conf
            tp_conf += int(_match(boxes[d][hi], scores[d][hi], g, IOU_THRESHOLDS[:1]).sum())
            fp_conf += int(hi.sum())
        tp_all = np.concatenate(tps) if tps else np.zeros((0, IOU_THRESHOLDS.size), bool)
        sc_all = np.concatenate(scs) if scs else np.zeros(0)
        ap = average_precision(tp_all, sc_all, n_gt)
        n_gt_all += n_gt
        per_class[CLASS_NAMES[c] if c < len(CLASS_NAMES) else str(c)] = {
            "n_gt": n_gt, "ap50": float(ap[0]), "ap50_95": float(np.mean(ap))}  # fmt: skip
        if n_gt:
            aps.append(ap)
    fp_conf -= tp_conf
    ap_arr = np.array(aps) if aps else np.zeros((1, IOU_THRESHOLDS.size))
    return {
        "ap50": float(ap_arr[:, 0].mean()),
        "ap50_95": float(ap_arr.mean()),
        "per_class": per_class,
        "n_gt": n_gt_all,
        "recall_at_conf": tp_conf / max(n_gt_all, 1),
        "precision_at_conf": tp_conf / max(tp_conf + fp_conf, 1),
        "conf": conf,
    }


def evaluate(model: str | Path | None, dataset: str | Path, split: str = "test",
             limit: int | None = None, threads: int = 1) -> dict:  # fmt: skip
    """Evaluate an ONNX model on a dataset split of full frames (runtime path only)."""
    from PIL import Image

    from vgswarm.detector.dataset import read_labels

    det = OnnxDetector(model, conf=0.001, threads=threads)
    images = sorted((Path(dataset) / "images" / split).glob("*.png"))[:limit]
    if not images:
        raise FileNotFoundError(f"no images in {Path(dataset) / 'images' / split}")
    preds, truths, times = [], [], []
    for p in images:
        img = np.asarray(Image.open(p).convert("RGB"))
        # Timed: what the closed loop runs (letterbox, inference, decode + NMS at conf 0.6).
        t0 = time.perf_counter()
        out, s, pad = det.raw(img)
        det.postprocess(out, s, pad, img.shape[:2], PAPER_CONF)
        times.append(time.perf_counter() - t0)
        d = det.postprocess(out, s, pad, img.shape[:2], 0.001)
        preds.append((d.boxes, d.scores, d.cls))
        lbl = Path(dataset) / "labels" / split / f"{p.stem}.txt"
        truths.append(read_labels(lbl, img.shape[1], img.shape[0]))
    out = evaluate_predictions(preds, truths)
    # The first inference warms the session up; the median is the steady per-frame time
    # (one onnxruntime thread unless ``threads`` says otherwise).
    out["ms_per_frame"] = float(1000 * np.median(times[1:] if len(times) > 1 else times))
    out["images"] = len(images)
    out["input_shape"] = list(det.input_shape)
    out["model"] = str(det.path)
    out["threads"] = threads
    out["params"] = model_parameters(det.path)
    out["size_bytes"] = det.path.stat().st_size
    out["dataset_version"] = dataset_version(dataset)
    return out


def dataset_version(dataset: str | Path) -> int | None:
    """The label-rule version a dataset was written with (its ``meta.json``), None if unknown."""
    import json

    try:
        return int(json.loads((Path(dataset) / "meta.json").read_text())["version"])
    except (OSError, ValueError, KeyError, TypeError):
        return None


def model_parameters(path: str | Path) -> int:
    """Parameter count of the trained network (from the metadata JSON shipped beside the ONNX
    file; counting ONNX initializers would also count the exported anchor grid), -1 if none."""
    import json

    meta = Path(path).with_suffix(".json")
    return int(json.loads(meta.read_text()).get("params", -1)) if meta.exists() else -1
