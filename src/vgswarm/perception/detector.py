"""Run-time detector: the shipped ONNX model on the stitched frame, with numpy + onnxruntime
only (no torch, no Ultralytics).

Pipeline (as the paper: one inference on the 2x2 stitched frame at size 1280):
letterbox the RGB frame to the model's input (scale to fit, pad with grey 114, which is what the
model saw in training), run the graph, decode its ``(1, 4 + nc, anchors)`` output (centre x,
centre y, width, height in input pixels, then one sigmoid score per class), keep anchors whose
best class score reaches ``conf`` (0.6, the paper's), class-wise greedy NMS at IoU ``iou`` (0.5,
the paper's), undo the letterbox, and map every box to the camera whose tile holds its centre
(:meth:`CameraRig.from_stitched`), clipped to that tile.
"""

from __future__ import annotations

import ast
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from vgswarm.errors import ConfigError, first_line
from vgswarm.perception.camera import CameraRig
from vgswarm.perception.synthetic import DetectionTable

MODELS_DIR = Path(__file__).resolve().parent.parent / "models"
DEFAULT_MODEL = MODELS_DIR / "vgdet_p2.onnx"
PAPER_CONF = 0.6
PAPER_IOU = 0.5


@dataclass(frozen=True)
class Detections:
    """Boxes ``[x0, y0, x1, y1]`` in frame pixels, scores and class ids."""

    boxes: np.ndarray  # (k, 4)
    scores: np.ndarray  # (k,)
    cls: np.ndarray  # (k,)

    @property
    def n(self) -> int:
        return int(self.scores.shape[0])

    @classmethod
    def empty(cls) -> Detections:
        return cls(np.zeros((0, 4)), np.zeros(0), np.zeros(0, dtype=np.int64))


def letterbox(image: np.ndarray, shape: tuple[int, int], pad_value: int = 114
              ) -> tuple[np.ndarray, float, tuple[float, float]]:  # fmt: skip
    """Fit ``image`` (h, w, 3) into ``shape`` (h, w) keeping its aspect ratio, centred on a
    grey canvas. Returns the canvas, the scale and the (x, y) padding in canvas pixels."""
    h, w = image.shape[:2]
    th, tw = shape
    s = min(th / h, tw / w)
    nh, nw = round(h * s), round(w * s)
    if (nh, nw) != (h, w):
        from PIL import Image

        image = np.asarray(Image.fromarray(image).resize((nw, nh), Image.BILINEAR))
    px, py = (tw - nw) / 2, (th - nh) / 2
    x0, y0 = round(px - 0.1), round(py - 0.1)
    canvas = np.full((th, tw, 3), pad_value, dtype=np.uint8)
    canvas[y0 : y0 + nh, x0 : x0 + nw] = image
    return canvas, s, (float(x0), float(y0))


def box_iou_matrix(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """IoU of every box of ``a`` (n, 4) with every box of ``b`` (m, 4), xyxy."""
    iw = np.minimum(a[:, None, 2], b[None, :, 2]) - np.maximum(a[:, None, 0], b[None, :, 0])
    ih = np.minimum(a[:, None, 3], b[None, :, 3]) - np.maximum(a[:, None, 1], b[None, :, 1])
    inter = np.maximum(iw, 0) * np.maximum(ih, 0)
    area_a = (a[:, 2] - a[:, 0]) * (a[:, 3] - a[:, 1])
    area_b = (b[:, 2] - b[:, 0]) * (b[:, 3] - b[:, 1])
    return inter / np.maximum(area_a[:, None] + area_b[None, :] - inter, 1e-12)


def nms(
    boxes: np.ndarray, scores: np.ndarray, iou: float = PAPER_IOU, max_keep: int | None = None
) -> np.ndarray:
    """Greedy non-maximum suppression: indices kept, by falling score. A box is suppressed
    when its IoU with a kept, higher-scoring box exceeds ``iou``; stops after ``max_keep``."""
    order = np.argsort(-scores, kind="stable")
    keep: list[int] = []
    limit = order.size if max_keep is None else int(max_keep)
    while order.size and len(keep) < limit:
        i = int(order[0])
        keep.append(i)
        if order.size == 1:
            break
        rest = order[1:]
        ov = box_iou_matrix(boxes[i : i + 1], boxes[rest])[0]
        order = rest[ov <= iou]
    return np.asarray(keep, dtype=np.int64)


def batched_nms(boxes: np.ndarray, scores: np.ndarray, cls: np.ndarray,
                iou: float = PAPER_IOU, max_keep: int | None = None) -> np.ndarray:  # fmt: skip
    """Class-wise NMS (boxes of different classes never suppress each other)."""
    if boxes.shape[0] == 0:
        return np.zeros(0, dtype=np.int64)
    # Shift each class to its own region of the plane: one NMS call does all classes.
    off = (cls.astype(float) * (boxes.max() + 1.0))[:, None]
    return nms(boxes + off, scores, iou, max_keep)


def decode(output: np.ndarray, conf: float = PAPER_CONF, iou: float = PAPER_IOU,
           max_det: int = 300, max_candidates: int = 30000) -> Detections:  # fmt: skip
    """Detections (input pixels) from a raw ``(1, 4 + nc, anchors)`` or ``(4 + nc, anchors)``
    output: best class per anchor, score threshold, class-wise NMS, at most ``max_det``."""
    out = np.asarray(output)
    if out.ndim == 3:
        out = out[0]
    scores_all = out[4:]
    cls = np.argmax(scores_all, axis=0)
    score = scores_all[cls, np.arange(out.shape[1])]
    sel = np.nonzero(score >= conf)[0]
    if sel.size > max_candidates:
        sel = sel[np.argsort(-score[sel])[:max_candidates]]
    if sel.size == 0:
        return Detections.empty()
    xywh = out[:4, sel].T.astype(float)
    boxes = np.column_stack([xywh[:, :2] - xywh[:, 2:] / 2, xywh[:, :2] + xywh[:, 2:] / 2])
    keep = batched_nms(boxes, score[sel].astype(float), cls[sel], iou, max_det)
    return Detections(boxes[keep], score[sel][keep].astype(float), cls[sel][keep].astype(np.int64))


class OnnxDetector:
    """The ONNX detector on stitched frames. ``threads`` bounds onnxruntime's CPU threads."""

    def __init__(self, path: str | Path | None = None, conf: float = PAPER_CONF,
                 iou: float = PAPER_IOU, threads: int = 1,
                 providers: list[str] | None = None) -> None:  # fmt: skip
        import onnxruntime as ort

        self.path = Path(path) if path is not None else DEFAULT_MODEL
        if not self.path.exists():
            raise FileNotFoundError(f"detector model {self.path} not found")
        opts = ort.SessionOptions()
        opts.intra_op_num_threads = int(threads)
        opts.inter_op_num_threads = 1
        opts.log_severity_level = 3
        try:
            self.session = ort.InferenceSession(
                str(self.path), opts, providers=providers or ["CPUExecutionProvider"]
            )
        except Exception as err:  # onnxruntime's own error types (InvalidProtobuf, Fail, ...)
            raise ConfigError(
                f"cannot load the detector model {self.path}: {first_line(err)}"
            ) from None
        inp = self.session.get_inputs()[0]
        self.input_name = inp.name
        self.input_shape = (int(inp.shape[2]), int(inp.shape[3]))  # (h, w)
        self.conf, self.iou = float(conf), float(iou)
        meta = self.session.get_modelmeta().custom_metadata_map
        self.names = _names(meta.get("names", ""))

    def raw(self, frame: np.ndarray) -> tuple[np.ndarray, float, tuple[float, float]]:
        """Raw network output for an RGB uint8 frame, with the letterbox scale and padding."""
        canvas, s, pad = letterbox(frame, self.input_shape)
        x = (canvas.transpose(2, 0, 1)[None].astype(np.float32)) * np.float32(1 / 255)
        out = self.session.run(None, {self.input_name: x})[0]
        return out, s, pad

    def detect(self, frame: np.ndarray, conf: float | None = None) -> Detections:
        """Detections of an RGB frame in frame pixels."""
        out, s, pad = self.raw(frame)
        return self.postprocess(out, s, pad, frame.shape[:2], conf)

    def postprocess(
        self,
        out: np.ndarray,
        scale: float,
        pad: tuple[float, float],
        frame_hw: tuple[int, int],
        conf: float | None = None,
    ) -> Detections:
        """Decode + NMS of a raw output, boxes back to the frame's pixels."""
        det = decode(out, self.conf if conf is None else conf, self.iou)
        if det.n == 0:
            return det
        px, py = pad
        boxes = (det.boxes - np.array([px, py, px, py])) / scale
        h, w = frame_hw
        boxes = np.clip(boxes, 0, [w, h, w, h])
        return Detections(boxes, det.scores, det.cls)

    def detect_cameras(self, frame: np.ndarray, rig: CameraRig
                       ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:  # fmt: skip
        """Detections of a stitched frame per camera: ``camera``, ``cls``, ``box`` ``[cx, cy,
        w, h]`` in that camera's pixels, ``score``."""
        return to_cameras(self.detect(frame), rig)


def to_cameras(det: Detections, rig: CameraRig
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:  # fmt: skip
    """Map stitched-frame detections to cameras: the tile holding the box centre, clipped."""
    if det.n == 0:
        z = np.zeros(0, dtype=np.int64)
        return z, z.copy(), np.zeros((0, 4)), np.zeros(0)
    centre = 0.5 * (det.boxes[:, :2] + det.boxes[:, 2:])
    cam, _ = rig.from_stitched(centre)
    x0 = (cam % 2) * rig.model.width
    y0 = (cam // 2) * rig.model.height
    off = np.column_stack([x0, y0, x0, y0]).astype(float)
    hi = np.array([rig.model.width, rig.model.height] * 2, dtype=float)
    local = np.clip(det.boxes - off, 0.0, hi)
    box = np.column_stack([0.5 * (local[:, 0] + local[:, 2]), 0.5 * (local[:, 1] + local[:, 3]),
                           local[:, 2] - local[:, 0], local[:, 3] - local[:, 1]])  # fmt: skip
    ok = (box[:, 2] > 0) & (box[:, 3] > 0)
    return cam[ok].astype(np.int64), det.cls[ok], box[ok], det.scores[ok]


def detections_table(frames: np.ndarray, detector: OnnxDetector, rig: CameraRig) -> DetectionTable:
    """A :class:`DetectionTable` (row ``drone`` = frame index) from stitched frames."""
    cols: list[list[np.ndarray]] = [[], [], [], []]
    for i, f in enumerate(frames):
        cam, cls, box, _ = detector.detect_cameras(f, rig)
        cols[0].append(np.full(cam.shape, i, dtype=np.int64))
        cols[1].append(cam)
        cols[2].append(cls)
        cols[3].append(box)
    if not cols[0]:
        return DetectionTable.empty()
    return DetectionTable.from_arrays(np.concatenate(cols[0]), np.concatenate(cols[1]),
                                      np.concatenate(cols[2]), np.concatenate(cols[3]))  # fmt: skip


def _names(text: str) -> dict[int, str]:
    # Ultralytics stores names as a Python dict literal: "{0: 'captor', 1: 'target'}".
    try:
        value = ast.literal_eval(text)
    except (ValueError, SyntaxError):
        return {}
    return {int(k): str(v) for k, v in value.items()} if isinstance(value, dict) else {}
