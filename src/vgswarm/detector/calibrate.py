"""The detector error model measured from the shipped CNN, fitted, and compared.

Truth is the synthetic detector's exact boxes of the recorded worlds (no noise, boxes from
1 px): what the noise model starts from. The CNN's boxes (:mod:`vgswarm.detector.flights`)
and a synthetic detector's noisy boxes are matched to them the same way, camera by camera,
greedily by IoU (at least :data:`MATCH_IOU`), regardless of class. Then:

- recall: the share of truth boxes matched, against the short side of the truth box, per class;
- edge error: a matched box's edge minus the truth's, signed outwards (positive: the box is
  larger), for edges off the image border;
- temporal correlation: from one output to the next of the same object seen by the same
  observer, ``P(miss | missed)`` against ``P(miss | seen)`` (and run lengths of misses), and the
  lag-1 correlation of the normalised edge errors;
- false positives: detections matched to no truth box, per stitched frame (four cameras), with
  their classes, sizes and image heights;
- class confusion of matched boxes, and the CNN's confidence against size.

:func:`fit` turns the measurement into a :class:`~vgswarm.perception.synthetic.DetectorNoise`
with ``model="cnn"``; :func:`compare` runs both detectors on the same frames.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from vgswarm.errors import ConfigError
from vgswarm.perception.synthetic import (
    CLASS_NAMES,
    DetectionTable,
    DetectorConfig,
    DetectorNoise,
    SyntheticDetector,
    scene_from_world,
)

BINS_PX = (1.0, 2.0, 3.0, 4.0, 6.0, 8.0, 12.0, 16.0, 24.0, 32.0, 64.0, 1280.0)
"""Edges of the short-side size bins (px)."""
MATCH_IOU = 0.2
CROWD_MARGIN_PX = 3.0  # a truth box with another within this (same camera) is "crowded"
MIN_FIT_BOXES = 30  # a class with fewer truth boxes keeps the default recall curve


@dataclass
class Measurement:
    """Matched truth boxes (one row each) and unmatched detections (false positives)."""

    seq: list[np.ndarray] = field(default_factory=list)  # sequence id (flight, window)
    frame: list[np.ndarray] = field(default_factory=list)
    observer: list[np.ndarray] = field(default_factory=list)
    camera: list[np.ndarray] = field(default_factory=list)
    key: list[np.ndarray] = field(default_factory=list)  # 2 gt (+1 for pillars)
    cls: list[np.ndarray] = field(default_factory=list)
    short: list[np.ndarray] = field(default_factory=list)
    side: list[np.ndarray] = field(default_factory=list)  # (k, 4) the side along each edge
    matched: list[np.ndarray] = field(default_factory=list)
    crowded: list[np.ndarray] = field(default_factory=list)
    det_cls: list[np.ndarray] = field(default_factory=list)
    err: list[np.ndarray] = field(default_factory=list)  # (k, 4) outward, NaN: on the border
    score: list[np.ndarray] = field(default_factory=list)
    fp_cls: list[np.ndarray] = field(default_factory=list)
    fp_box: list[np.ndarray] = field(default_factory=list)  # (k, 4) cx, cy, w, h
    frames: int = 0  # observer frames (stitched, four cameras)

    def arrays(self) -> dict[str, np.ndarray]:
        out = {}
        for name in ("seq", "frame", "observer", "camera", "key", "cls", "short", "matched",
                     "crowded", "det_cls", "score", "fp_cls"):  # fmt: skip
            parts = getattr(self, name)
            out[name] = np.concatenate(parts) if parts else np.zeros(0)
        for name in ("side", "err", "fp_box"):
            parts = getattr(self, name)
            out[name] = np.concatenate(parts) if parts else np.zeros((0, 4))
        out["matched"] = out["matched"].astype(bool)
        out["crowded"] = out["crowded"].astype(bool)
        return out


def _xyxy(box: np.ndarray) -> np.ndarray:
    return np.column_stack([box[:, 0] - box[:, 2] / 2, box[:, 1] - box[:, 3] / 2,
                            box[:, 0] + box[:, 2] / 2, box[:, 1] + box[:, 3] / 2])  # fmt: skip


def _greedy_match(truth: np.ndarray, det: np.ndarray) -> np.ndarray:
    """For each truth box (xyxy) the index of its detection, -1 where none: pairs taken by
    falling IoU, at least :data:`MATCH_IOU`, each box at most once."""
    from vgswarm.perception.detector import box_iou_matrix

    out = np.full(truth.shape[0], -1, dtype=np.int64)
    if not truth.shape[0] or not det.shape[0]:
        return out
    iou = box_iou_matrix(truth, det)
    ti, di = np.nonzero(iou >= MATCH_IOU)
    order = np.lexsort((di, ti, -iou[ti, di]))
    used = np.zeros(det.shape[0], dtype=bool)
    for t, d in zip(ti[order], di[order], strict=True):
        if out[t] < 0 and not used[d]:
            out[t], used[d] = d, True
    return out


def measure_frame(m: Measurement, seq: int, frame: int, truth: DetectionTable,
                  det: DetectionTable, score: np.ndarray | None, size: tuple[float, float],
                  n_observers: int) -> None:  # fmt: skip
    """Add one frame's truth boxes and detections (all observers) to ``m``."""
    width, height = size
    hi = np.array([width, height, width, height])
    truth_xy, det_xy = _xyxy(truth.box), _xyxy(det.box)
    det_used = np.zeros(det.n, dtype=bool)
    groups = set(zip(truth.drone.tolist(), truth.camera.tolist(), strict=True))
    groups |= set(zip(det.drone.tolist(), det.camera.tolist(), strict=True))
    for o, c in sorted(groups):
        ti = np.nonzero((truth.drone == o) & (truth.camera == c))[0]
        di = np.nonzero((det.drone == o) & (det.camera == c))[0]
        match = _greedy_match(truth_xy[ti], det_xy[di])
        ok = match >= 0
        det_used[di[match[ok]]] = True
        if not ti.size:
            continue
        t = truth_xy[ti]
        d = np.full((ti.size, 4), np.nan)
        d[ok] = det_xy[di[match[ok]]]
        # outward: left and top edges count moving left / up as positive
        err = np.column_stack([t[:, 0] - d[:, 0], t[:, 1] - d[:, 1], d[:, 2] - t[:, 2],
                               d[:, 3] - t[:, 3]])  # fmt: skip
        border = (t <= 0.0) | (t >= hi) | ~((d > 0.0) & (d < hi))
        err[border] = np.nan
        w, h = t[:, 2] - t[:, 0], t[:, 3] - t[:, 1]
        m.seq.append(np.full(ti.size, seq))
        m.frame.append(np.full(ti.size, frame))
        m.observer.append(np.full(ti.size, o))
        m.camera.append(np.full(ti.size, c))
        is_body = truth.cls[ti] != 2
        m.key.append(2 * truth.gt[ti] + (~is_body).astype(np.int64))
        m.cls.append(truth.cls[ti])
        m.short.append(np.minimum(w, h))
        m.side.append(np.column_stack([w, h, w, h]))
        m.matched.append(ok)
        g = CROWD_MARGIN_PX
        a, b = t[:, None], t[None, :]
        near = ((a[..., 0] - g < b[..., 2]) & (b[..., 0] < a[..., 2] + g)
                & (a[..., 1] - g < b[..., 3]) & (b[..., 1] < a[..., 3] + g))  # fmt: skip
        m.crowded.append(np.any(near & ~np.eye(ti.size, dtype=bool), axis=1))
        dc = np.full(ti.size, -1, dtype=np.int64)
        dc[ok] = det.cls[di[match[ok]]]
        m.det_cls.append(dc)
        m.err.append(err)
        sc = np.full(ti.size, np.nan)
        if score is not None and di.size:
            sc[ok] = score[di[match[ok]]]
        m.score.append(sc)
    fp = ~det_used
    m.fp_cls.append(det.cls[fp])
    m.fp_box.append(det.box[fp])
    m.frames += int(n_observers)


def _cnn_table(flight, f: int, n: int) -> tuple[DetectionTable, np.ndarray]:
    d = flight.det
    sel = np.nonzero(d["det_frame"] == f)[0]
    sel = sel[np.argsort(d["det_observer"][sel], kind="stable")]
    table = DetectionTable(d["det_observer"][sel].astype(np.int64),
                           d["det_camera"][sel].astype(np.int64),
                           d["det_cls"][sel].astype(np.int64), d["det_box"][sel].reshape(-1, 4),
                           np.full(sel.size, -1, dtype=np.int64))  # fmt: skip
    return table, d["det_score"][sel]


def measure(files: list[Path], noise: DetectorNoise | None = None, seed: int = 0,
            progress: bool = True, repeats: int = 1
            ) -> tuple[Measurement, Measurement | None]:  # fmt: skip
    """The CNN's measurement on the flights ``files`` and, with ``noise``, that of the
    synthetic detector with this noise on the same frames, pooled over ``repeats`` runs with
    independent draws (from ``seed``; its memory reset at each new window): the synthetic
    detector's expected rates, without its own sampling noise."""
    from tqdm import tqdm

    from vgswarm.detector.flights import load_flight

    truth_det = SyntheticDetector(config=DetectorConfig(noise=DetectorNoise.none()))
    syn = None if noise is None else SyntheticDetector(config=DetectorConfig(noise=noise))
    size = (float(truth_det.rig.model.width), float(truth_det.rig.model.height))
    cnn_m, syn_m = Measurement(), (None if noise is None else Measurement())
    flights = [load_flight(p) for p in files]
    total = sum(fl.n_frames for fl in flights)
    with tqdm(total=total, desc="frames", disable=not progress, leave=False) as bar:
        for fi, flight in enumerate(flights):
            rngs = [np.random.default_rng(np.random.SeedSequence([seed, max(flight.seed, 0), r]))
                    for r in range(repeats if syn is not None else 0)]  # fmt: skip
            for f, world in enumerate(flight.worlds):
                seq = fi * 1000 + int(flight.window[f])
                scene = scene_from_world(world)
                truth = truth_det.detect(scene)
                det, score = _cnn_table(flight, f, world.n_captors)
                measure_frame(cnn_m, seq, f, truth, det, score, size, world.n_captors)
                bar.update(1)
            last_window = None
            for r, rng in enumerate(rngs):
                for f, world in enumerate(flight.worlds):
                    if flight.window[f] != last_window:
                        syn.reset()
                    last_window = flight.window[f]
                    truth = truth_det.detect(scene_from_world(world))
                    culled = scene_from_world(world, None, None, syn.reach)
                    measure_frame(syn_m, (r * len(flights) + fi) * 1000 + int(flight.window[f]),
                                  f, truth, syn.detect(culled, rng), None, size,
                                  world.n_captors)  # fmt: skip
                last_window = None
    return cnn_m, syn_m


# -- statistics -----------------------------------------------------------------------------
def _bin_index(short: np.ndarray) -> np.ndarray:
    return np.digitize(short, BINS_PX) - 1  # bin b: BINS_PX[b] <= s < BINS_PX[b + 1]


def _median(values: np.ndarray) -> float | None:
    values = values[np.isfinite(values)]
    return float(np.median(values)) if values.size else None


def _transitions(a: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Index pairs (previous, next) of rows of the same object, observer and sequence at
    consecutive frames (one row per object and frame: the first camera's)."""
    order = np.lexsort((a["frame"], a["key"], a["observer"], a["seq"]))
    s, o, k, f = (a[n][order] for n in ("seq", "observer", "key", "frame"))
    same = (s[1:] == s[:-1]) & (o[1:] == o[:-1]) & (k[1:] == k[:-1])
    nxt = same & (f[1:] == f[:-1] + 1)
    return order[:-1][nxt], order[1:][nxt], order


def miss_runs(a: dict[str, np.ndarray]) -> dict[str, float | None]:
    """``P(miss | missed)``, ``P(miss | seen)`` at the next output, their difference (the lag-1
    correlation of a two-state chain) and the mean length of runs of misses; an object seen
    by two cameras of one observer at once counts once (seen if either camera saw it)."""
    if not a["seq"].size:
        return {"p_miss_after_miss": None, "p_miss_after_seen": None, "lag1_correlation": None,
                "mean_miss_run": None, "miss_runs": 0}  # fmt: skip
    ids = np.column_stack([a["seq"], a["observer"], a["key"], a["frame"]]).astype(np.int64)
    uniq, inverse = np.unique(ids, axis=0, return_inverse=True)
    seen = np.zeros(uniq.shape[0], dtype=bool)
    np.logical_or.at(seen, inverse.reshape(-1), a["matched"])
    miss = ~seen  # uniq is sorted by sequence, observer, key, frame
    same = np.all(uniq[1:, :3] == uniq[:-1, :3], axis=1)
    nxt = same & (uniq[1:, 3] == uniq[:-1, 3] + 1)
    pm, nm = miss[:-1][nxt], miss[1:][nxt]
    p_mm = float(nm[pm].mean()) if pm.any() else None
    p_md = float(nm[~pm].mean()) if (~pm).any() else None
    runs, run = [], 0
    for i in range(uniq.shape[0]):
        if i > 0 and not nxt[i - 1] and run:
            runs.append(run)
            run = 0
        if miss[i]:
            run += 1
        elif run:
            runs.append(run)
            run = 0
    if run:
        runs.append(run)
    rho = None if p_mm is None or p_md is None else p_mm - p_md
    return {"p_miss_after_miss": p_mm, "p_miss_after_seen": p_md, "lag1_correlation": rho,
            "mean_miss_run": float(np.mean(runs)) if runs else None,
            "miss_runs": len(runs)}  # fmt: skip


def _transitions(a: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Index pairs (previous, next) of rows of the same object, observer, camera and
    sequence at consecutive frames."""
    cam = a.get("camera", np.zeros_like(a["frame"]))
    order = np.lexsort((a["frame"], cam, a["key"], a["observer"], a["seq"]))
    s, o, k, c, f = (x[order] for x in (a["seq"], a["observer"], a["key"], cam, a["frame"]))
    same = (s[1:] == s[:-1]) & (o[1:] == o[:-1]) & (k[1:] == k[:-1]) & (c[1:] == c[:-1])
    nxt = same & (f[1:] == f[:-1] + 1)
    return order[:-1][nxt], order[1:][nxt]


def _fit_persistence(a: dict[str, np.ndarray], p_miss: np.ndarray) -> float:
    """Maximum-likelihood lag-1 correlation ``rho`` of the two-state Markov misses given each
    row's miss rate ``p_miss`` (from the fitted recall curve): a slowly shrinking object is
    missed in runs already, which the chain must not count twice."""
    if not a["seq"].size:
        return 0.0
    ids = np.column_stack([a["seq"], a["observer"], a["key"], a["frame"]]).astype(np.int64)
    uniq, first = np.unique(ids, axis=0, return_index=True)
    inverse = np.unique(ids, axis=0, return_inverse=True)[1].reshape(-1)
    seen = np.zeros(uniq.shape[0], dtype=bool)
    np.logical_or.at(seen, inverse, a["matched"])
    p = p_miss[first]
    same = np.all(uniq[1:, :3] == uniq[:-1, :3], axis=1)
    nxt = same & (uniq[1:, 3] == uniq[:-1, 3] + 1)
    prev_miss, miss, p_now = ~seen[:-1][nxt], ~seen[1:][nxt], p[1:][nxt]
    if miss.size < 20:
        return 0.0
    grid = np.linspace(0.0, 0.95, 96)
    ll = []
    for rho in grid:
        q = np.where(prev_miss, p_now + rho * (1 - p_now), p_now * (1 - rho))
        q = np.clip(q, 1e-9, 1 - 1e-9)
        ll.append(float(np.sum(np.where(miss, np.log(q), np.log1p(-q)))))
    return float(grid[int(np.argmax(ll))])


def _edge_model(a: dict[str, np.ndarray]) -> dict[str, float]:
    """Edge bias and spread as lines in the side (px), from per-bin medians and robust spreads,
    and the lag-1 correlation of the normalised errors."""
    err, side = a["err"].reshape(-1), a["side"].reshape(-1)
    ok = np.isfinite(err)
    err, side = err[ok], side[ok]
    if err.size < 20:
        return {"edge_bias_px": 0.0, "edge_bias_frac": 0.0, "edge_sigma_px": 0.25,
                "edge_sigma_frac": 0.03, "edge_persistence": 0.0}  # fmt: skip
    b = _bin_index(side)
    xs, med, spread, wts = [], [], [], []
    for k in np.unique(b):
        e = err[b == k]
        if e.size < 10:
            continue
        xs.append(float(np.median(side[b == k])))
        med.append(float(np.median(e)))
        spread.append(1.4826 * float(np.median(np.abs(e - np.median(e)))))
        wts.append(1.0)  # every size counts alike, not the commonest
    x, w = np.array(xs), np.array(wts)

    def line(y):
        design = np.column_stack([np.ones_like(x), x]) * w[:, None]
        coef, *_ = np.linalg.lstsq(design, np.array(y) * w, rcond=None)
        return float(coef[0]), float(coef[1])

    bias_px, bias_frac = line(med) if len(xs) >= 2 else (float(np.median(err)), 0.0)
    sig_px, sig_frac = line(spread) if len(xs) >= 2 else (float(np.std(err)), 0.0)
    sig_frac = min(max(sig_frac, 0.0), 0.5)
    sig_px = max(sig_px, 0.05)
    bias_frac = min(max(bias_frac, -0.25), 0.25)
    # lag-1 correlation of normalised errors of the same edge at consecutive outputs
    prev, nxt = _transitions(a)
    r = (a["err"] - (bias_px + bias_frac * a["side"])) / (sig_px + sig_frac * a["side"])
    rp, rn = r[prev].reshape(-1), r[nxt].reshape(-1)
    both = np.isfinite(rp) & np.isfinite(rn) & (np.abs(rp) < 6) & (np.abs(rn) < 6)
    phi = float(np.corrcoef(rp[both], rn[both])[0, 1]) if both.sum() > 20 else 0.0
    return {"edge_bias_px": bias_px, "edge_bias_frac": bias_frac, "edge_sigma_px": sig_px,
            "edge_sigma_frac": sig_frac,
            "edge_persistence": min(max(phi, 0.0), 0.95)}  # fmt: skip


def _fit_recall(short: np.ndarray, hit: np.ndarray) -> tuple[float, float, float]:
    """Maximum-likelihood ``(recall_max, half_px, width_px)`` of a logistic in the short side."""
    from scipy.optimize import minimize

    def nll(p):
        rmax, half, width = 1 / (1 + math.exp(-p[0])), p[1], math.exp(p[2])
        z = np.clip((short - half) / width, -50, 50)
        q = np.clip(rmax / (1 + np.exp(-z)), 1e-9, 1 - 1e-9)
        return -float(np.sum(np.where(hit, np.log(q), np.log1p(-q))))

    best = None
    for half0 in (2.0, 4.0, 8.0):
        res = minimize(nll, np.array([3.0, half0, 0.0]), method="Nelder-Mead",
                       options={"maxiter": 4000, "xatol": 1e-6, "fatol": 1e-9})  # fmt: skip
        if best is None or res.fun < best.fun:
            best = res
    p = best.x
    return (float(1 / (1 + math.exp(-p[0]))), float(max(p[1], 0.0)),
            float(min(max(math.exp(p[2]), 0.05), 50.0)))  # fmt: skip


def summary(m: Measurement) -> dict:
    """Per-bin and overall statistics of a measurement (JSON-ready)."""
    a = m.arrays()
    b = _bin_index(a["short"])
    nb = len(BINS_PX) - 1
    out: dict = {"bins_px": list(BINS_PX), "frames": m.frames}
    n_boxes, recall, edge, conf = [], [], [], []
    per_class: dict[str, list] = {name: [] for name in CLASS_NAMES}
    for k in range(nb):
        sel = b == k
        n_boxes.append(int(sel.sum()))
        recall.append(float(a["matched"][sel].mean()) if sel.any() else None)
        edge.append(_median(np.abs(a["err"][sel & a["matched"]]).reshape(-1)))
        conf.append(_median(a["score"][sel & a["matched"]]))
        for c, name in enumerate(CLASS_NAMES):
            sc = sel & (a["cls"] == c)
            per_class[name].append(float(a["matched"][sc].mean()) if sc.any() else None)
    out.update(n_boxes=n_boxes, recall=recall, edge_err_px=edge, confidence=conf,
               recall_by_class=per_class)  # fmt: skip
    signed = a["err"][a["matched"]]
    out["edge_err_signed_median_px"] = _median(signed.reshape(-1))
    confusion = np.zeros((3, 3), dtype=np.int64)
    mt = a["matched"]
    for t, d in zip(a["cls"][mt].astype(int), a["det_cls"][mt].astype(int), strict=True):
        if 0 <= t < 3 and 0 <= d < 3:
            confusion[t, d] += 1
    out["confusion_counts"] = confusion.tolist()
    out["miss_runs"] = miss_runs(a)
    frames = max(m.frames, 1)
    out["fp_per_frame"] = float(a["fp_cls"].size / frames)
    out["fp_by_class"] = np.bincount(a["fp_cls"].astype(int), minlength=3).tolist()
    fpb = a["fp_box"]
    if fpb.shape[0]:
        side = np.sqrt(np.maximum(fpb[:, 2] * fpb[:, 3], 0))
        out["fp_side_px_quartiles"] = np.percentile(side, [10, 25, 50, 75, 90]).tolist()
        out["fp_v_px_quartiles"] = np.percentile(fpb[:, 1], [5, 25, 50, 75, 95]).tolist()
    return out


def fit(m: Measurement, frame_height: float = 480.0) -> tuple[DetectorNoise, dict]:
    """The ``cnn`` noise model fitted to measurement ``m``, and the measurement's summary."""
    a = m.arrays()
    if a["short"].size < MIN_FIT_BOXES:
        raise ConfigError(
            f"only {a['short'].size} truth boxes in the flights; calibration needs at least "
            f"{MIN_FIT_BOXES} (record more seeds)"
        )
    rmax = list(DetectorNoise.model_fields["recall_max"].default)
    half = list(DetectorNoise.model_fields["recall_half_px"].default)
    width = list(DetectorNoise.model_fields["recall_width_px"].default)
    alone = ~a["crowded"]
    for c in range(3):
        sel = (a["cls"] == c) & alone
        if sel.sum() >= MIN_FIT_BOXES:
            rmax[c], half[c], width[c] = _fit_recall(a["short"][sel], a["matched"][sel])
    stats = summary(m)
    c = np.clip(a["cls"].astype(int), 0, 2)
    z = np.clip((a["short"] - np.array(half)[c]) / np.array(width)[c], -50, 50)
    recall = np.array(rmax)[c] / (1.0 + np.exp(-z))
    crowd = 0.0
    cr = a["crowded"]
    if cr.sum() >= 10:
        # maximum likelihood of the shift of the crowded boxes' recall curve
        grid = np.linspace(0.0, 20.0, 201)
        ll = []
        for shift in grid:
            zc = np.clip((a["short"][cr] - shift - np.array(half)[c[cr]]) / np.array(width)[c[cr]],
                         -50, 50)  # fmt: skip
            q = np.clip(np.array(rmax)[c[cr]] / (1.0 + np.exp(-zc)), 1e-9, 1 - 1e-9)
            ll.append(float(np.sum(np.where(a["matched"][cr], np.log(q), np.log1p(-q)))))
        crowd = float(grid[int(np.argmax(ll))])
        zc = np.clip((a["short"] - crowd - np.array(half)[c]) / np.array(width)[c], -50, 50)
        recall = np.where(cr, np.array(rmax)[c] / (1.0 + np.exp(-zc)), recall)
    rho = _fit_persistence(a, 1.0 - recall)
    stats["crowded_boxes"] = int(a["crowded"].sum())
    stats["crowded_recall"] = (
        float(a["matched"][a["crowded"]].mean()) if a["crowded"].any() else None
    )
    edges = _edge_model(a)
    counts = np.array(stats["confusion_counts"], dtype=float)
    confusion = np.eye(3)
    for c in range(2):
        row = counts[c, :2]
        if row.sum() >= MIN_FIT_BOXES:
            confusion[c, :2] = row / row.sum()
    frames = max(m.frames, 1)
    fp_rate = a["fp_cls"].size / (4.0 * frames)  # per camera frame
    fp_kw: dict = {}
    if a["fp_cls"].size >= 5:
        side = np.sqrt(np.maximum(a["fp_box"][:, 2] * a["fp_box"][:, 3], 1e-6))
        lo, hi = np.percentile(side, [10, 90])
        v = np.clip(a["fp_box"][:, 1] / frame_height, 0.0, 1.0)
        v_lo, v_hi = np.percentile(v, [5, 95])
        if v_hi - v_lo < 0.05:
            v_lo, v_hi = max(v_lo - 0.025, 0.0), min(v_hi + 0.025, 1.0)
        weights = np.bincount(a["fp_cls"].astype(int), minlength=3) + 0.5
        fp_kw = {"fp_min_px": float(max(lo, 1.0)), "fp_max_px": float(max(hi, lo + 1.0)),
                 "fp_v_range": (float(v_lo), float(v_hi)),
                 "fp_class_weights": tuple(float(w) for w in weights)}  # fmt: skip
    small = (a["short"] < 2.0) & (a["short"] >= 1.0)
    min_box = 1.0 if small.sum() >= 10 and a["matched"][small].mean() >= 0.02 else 2.0
    noise = DetectorNoise(
        model="cnn", min_box_px=min_box, aspect_bias_frac=0.0,
        edge_sigma_px=edges["edge_sigma_px"], edge_sigma_frac=edges["edge_sigma_frac"],
        edge_bias_px=edges["edge_bias_px"], edge_bias_frac=edges["edge_bias_frac"],
        edge_persistence=edges["edge_persistence"],
        recall_max=tuple(rmax), recall_half_px=tuple(half), recall_width_px=tuple(width),
        miss_persistence=min(max(rho, 0.0), 0.95),
        confusion=tuple(tuple(float(x) for x in row) for row in confusion),
        crowd_margin_px=CROWD_MARGIN_PX, crowd_half_px=crowd,
        false_positive_rate=float(fp_rate), **fp_kw,
    )  # fmt: skip
    return noise, stats


def compare(files: list[Path], noise: DetectorNoise, seed: int = 0, progress: bool = True,
            repeats: int = 5) -> dict:  # fmt: skip
    """The CNN and the synthetic detector with ``noise`` on the same frames (the synthetic
    one pooled over ``repeats`` runs): the one JSON object of ``vgswarm compare-detectors``,
    plus both full summaries."""
    cnn_m, syn_m = measure(files, noise, seed, progress, repeats)
    cnn, syn = summary(cnn_m), summary(syn_m)
    return {
        "bins_px": list(BINS_PX),
        "n_boxes": cnn["n_boxes"],
        "cnn_recall": cnn["recall"],
        "synthetic_recall": syn["recall"],
        "cnn_edge_err_px": cnn["edge_err_px"],
        "synthetic_edge_err_px": syn["edge_err_px"],
        "cnn_fp_per_frame": cnn["fp_per_frame"],
        "synthetic_fp_per_frame": syn["fp_per_frame"],
        "frames": cnn["frames"],
        "synthetic_repeats": repeats,
        "cnn": cnn,
        "synthetic": syn,
    }


def agreement(result: dict, min_boxes: int = 30, recall_tol: float = 0.05,
              fp_factor: float = 2.0) -> list[str]:  # fmt: skip
    """What breaks the agreement of a :func:`compare` result (empty: they agree): recall
    within ``recall_tol`` in every bin with ``min_boxes`` truth boxes, false positives within
    ``fp_factor``."""
    problems = []
    for k, n in enumerate(result["n_boxes"]):
        if n >= min_boxes:
            a, b = result["cnn_recall"][k], result["synthetic_recall"][k]
            if abs(a - b) > recall_tol:
                lo, hi = result["bins_px"][k], result["bins_px"][k + 1]
                problems.append(f"recall {b:.3f} vs CNN {a:.3f} in bin {lo:g}-{hi:g} px")
    a, b = result["cnn_fp_per_frame"], result["synthetic_fp_per_frame"]
    if (a > 0 or b > 0) and not (a / fp_factor <= b <= a * fp_factor):
        problems.append(f"false positives {b:.4f} vs CNN {a:.4f} per frame")
    return problems


def parse_seeds(text: str | None) -> list[int] | None:
    """``"1,2,5-7"`` -> ``[1, 2, 5, 6, 7]``; None or empty: None (every recorded seed)."""
    if not text:
        return None
    seeds: list[int] = []
    try:
        for part in text.split(","):
            part = part.strip()
            if "-" in part:
                lo, hi = (int(x) for x in part.split("-", 1))
                if hi < lo:
                    raise ValueError
                seeds.extend(range(lo, hi + 1))
            else:
                seeds.append(int(part))
    except ValueError:
        raise ConfigError(f"seeds must look like 1,2,5-7, got {text!r}") from None
    if any(s < 0 for s in seeds):
        raise ConfigError(f"seeds must be non-negative, got {text!r}")
    return seeds


def calibrate_profile(data: str | Path, seeds: list[int] | None = None,
                      progress: bool = True) -> dict:  # fmt: skip
    """The detector profile (JSON-ready) fitted to the flights of ``data``: ``noise`` (the
    :class:`DetectorNoise` fields), ``provenance`` (model and its hash, dataset seeds, the
    flights' settings) and ``measured`` (the CNN's statistics it was fitted to)."""
    from vgswarm.detector.flights import flight_files, read_meta

    meta = read_meta(data)
    files = flight_files(data, seeds)
    m, _ = measure(files, progress=progress)
    noise, stats = fit(m)
    used = sorted(int(p.stem.split("_")[1]) for p in files)
    return {
        "name": "cnn",
        "description": "detector noise measured from the shipped CNN on rendered flights",
        "noise": noise.model_dump(mode="json"),
        "provenance": {
            "model": meta.get("model"),
            "model_sha256": meta.get("model_sha256"),
            "dataset_seeds": used,
            "flights": meta.get("config"),
            "flights_version": meta.get("version"),
            "match_iou": MATCH_IOU,
            "command": f"vgswarm calibrate-detector --data DIR --seeds {','.join(map(str, used))}",
        },
        "measured": stats,
    }
