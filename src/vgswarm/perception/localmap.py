"""Each drone's local map: the objects it has seen lately, as the paper's
``[X, Y, Z, x, y, W, H, T, N]`` records (position, box, type, lost counter).

One tick: reject bad boxes (counted, never passed on) -> range every box -> move the stored
objects by the drone's own motion (odometry) and predict their boxes -> drop the duplicate of
an object seen by two cameras at once (the cameras overlap by 30 deg) -> associate boxes to
stored objects by optimal assignment (scipy's ``linear_sum_assignment``, only where a drone
has competing candidates) on box IoU within a camera, then, among what is left, by a position
gate (0.5 m + 25 % of the range) for objects moving from one camera to another or reappearing
after misses -> Kalman-update the matched objects' depth, start tentative objects from the rest
-> count misses and forget objects missed for more than ``lost_frames`` frames.

Defaults (:class:`LocalMapConfig`): ``lost_frames`` N = 20 frames = 1 s at 20 Hz. The paper
keeps objects "obtained during the last few seconds"; 1 s bridges a neighbour passing in front
of the target (a 0.35 m drone crossing at 1-2 m/s hides it for 0.2-0.5 s) and streaks of
misses at long range, while a target moving at 3 m/s cannot drift more than 3 m from a stale
record before it is dropped. New objects are reported once seen in ``confirm_hits`` = 2 frames
(50 ms), which keeps single-frame false positives out of the controller; a tentative object
missed once is forgotten.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, fields

import numpy as np
from pydantic import BaseModel, ConfigDict, Field
from scipy.optimize import linear_sum_assignment

from vgswarm.perception.camera import CameraRig
from vgswarm.perception.ranging import Measurements, Ranger, kalman_predict, kalman_update
from vgswarm.perception.synthetic import CLASS_OBSTACLE, N_CLASSES, DetectionTable

log = logging.getLogger(__name__)

_FORBIDDEN = 1e6


class LocalMapConfig(BaseModel):
    """Association and bookkeeping settings of the local map (see the module docstring)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    max_tracks: int = Field(32, ge=1)
    lost_frames: int = Field(20, ge=0)
    confirm_hits: int = Field(2, ge=1)
    iou_min: float = Field(0.05, gt=0.0, le=1.0)
    gate_abs_m: float = Field(0.5, ge=0.0)
    gate_rel: float = Field(0.25, ge=0.0)
    # Single-frame relative depth error per class (captor, target, obstacle) assumed by the
    # Kalman filter: about what the default detector noise gives at 10 m (captor boxes there
    # are 11 x 4 px).
    range_rel_sigma: tuple[float, float, float] = (0.08, 0.05, 0.04)
    unreliable_sigma_factor: float = Field(5.0, ge=1.0)
    # Unknown motion of the object along the line of sight: drones manoeuvre, pillars do not.
    accel_sigma: tuple[float, float, float] = (3.0, 3.0, 0.2)
    initial_rate_sigma: float = Field(2.0, gt=0.0)
    radius_gain: float = Field(0.3, gt=0.0, le=1.0)
    filter_depth: bool = True
    border_tol_px: float = Field(2.0, ge=0.0)


@dataclass
class BoxRejections:
    """How many detections were rejected at the map's input, by reason."""

    not_finite: int = 0
    non_positive_size: int = 0
    outside_image: int = 0
    bad_index: int = 0

    @property
    def total(self) -> int:
        return sum(getattr(self, f.name) for f in fields(self))

    def as_dict(self) -> dict[str, int]:
        return {f.name: getattr(self, f.name) for f in fields(self)}


def validate_detections(
    det: DetectionTable,
    rig: CameraRig,
    n_drones: int,
    counter: BoxRejections,
    border_tol_px: float = 2.0,
) -> DetectionTable:
    """Drop rows with non-finite boxes, sizes <= 0, boxes reaching more than ``border_tol_px``
    outside the image, or drone / camera / class indices out of range; count each under its
    first reason and log a warning the first time a reason occurs. Boxes within the tolerance
    are clipped to the image; rows are sorted by drone."""
    if det.n == 0:
        return det
    model = rig.model
    box, drone = det.box, det.drone
    # Fast path for clean input; NaN fails every comparison, so it takes the slow path.
    half = box[:, 2:] * 0.5
    if (
        (half > 0).all() and (box[:, :2] - half >= 0).all()
        and (box[:, :2] + half <= (model.width, model.height)).all()
        and drone[0] >= 0 and drone[-1] < n_drones and (drone[1:] >= drone[:-1]).all()
        and det.camera.min() >= 0 and det.camera.max() < rig.n_cameras
        and det.cls.min() >= 0 and det.cls.max() < N_CLASSES
    ):  # fmt: skip
        return det
    if (drone[1:] < drone[:-1]).any():
        det = det.select(np.argsort(drone, kind="stable"))
        box, drone = det.box, det.drone
    finite = np.all(np.isfinite(box), axis=1)
    b = np.where(finite[:, None], box, 0.0)
    positive = (b[:, 2] > 0) & (b[:, 3] > 0)
    x0, x1 = b[:, 0] - b[:, 2] / 2, b[:, 0] + b[:, 2] / 2
    y0, y1 = b[:, 1] - b[:, 3] / 2, b[:, 1] + b[:, 3] / 2
    tol = border_tol_px
    inside = (x0 >= -tol) & (y0 >= -tol) & (x1 <= model.width + tol) & (y1 <= model.height + tol)
    index_ok = (
        (drone >= 0) & (drone < n_drones) & (det.camera >= 0)
        & (det.camera < rig.n_cameras) & (det.cls >= 0) & (det.cls < N_CLASSES)
    )  # fmt: skip
    good = finite & positive & inside & index_ok
    if good.all():
        return _clip_boxes(det, model.width, model.height)
    reasons = (
        ("not_finite", ~finite),
        ("non_positive_size", finite & ~positive),
        ("outside_image", finite & positive & ~inside),
        ("bad_index", finite & positive & inside & ~index_ok),
    )
    for name, bad in reasons:
        k = int(bad.sum())
        if k:
            if getattr(counter, name) == 0:
                log.warning("local map: rejected %d detection(s): %s (counted in "
                            "BoxRejections.%s; further ones are counted silently)", k, name,
                            name)  # fmt: skip
            setattr(counter, name, getattr(counter, name) + k)
    return _clip_boxes(det.select(np.nonzero(good)[0]), model.width, model.height)


def _clip_boxes(det: DetectionTable, width: int, height: int) -> DetectionTable:
    b = det.box
    x0 = np.clip(b[:, 0] - b[:, 2] / 2, 0, width)
    x1 = np.clip(b[:, 0] + b[:, 2] / 2, 0, width)
    y0 = np.clip(b[:, 1] - b[:, 3] / 2, 0, height)
    y1 = np.clip(b[:, 1] + b[:, 3] / 2, 0, height)
    box = np.stack([(x0 + x1) / 2, (y0 + y1) / 2, x1 - x0, y1 - y0], axis=-1)
    keep = (box[:, 2] > 0) & (box[:, 3] > 0)
    return DetectionTable(det.drone[keep], det.camera[keep], det.cls[keep], box[keep],
                          det.gt[keep])  # fmt: skip


def box_iou(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """IoU of ``[cx, cy, w, h]`` boxes, broadcasting over leading axes; 0 where undefined."""
    ah, bh = a[..., 2:] * 0.5, b[..., 2:] * 0.5
    lo = np.maximum(a[..., :2] - ah, b[..., :2] - bh)
    hi = np.minimum(a[..., :2] + ah, b[..., :2] + bh)
    span = np.maximum(hi - lo, 0.0)
    inter = span[..., 0] * span[..., 1]
    union = a[..., 2] * a[..., 3] + b[..., 2] * b[..., 3] - inter
    with np.errstate(invalid="ignore", divide="ignore"):
        iou = inter / union
    return np.where(iou >= 0.0, iou, 0.0)


def _assign(allowed: np.ndarray, cost: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Optimal one-to-one assignment of boxes ``(n, k)`` to objects ``(n, t)`` per drone among
    ``allowed`` pairs (pairs with a single candidate on both sides need no solver). Returns
    the object column of each box (-1: none) and which object columns were taken."""
    n, k, t = allowed.shape
    match = np.full((n, k), -1, dtype=np.int64)
    taken = np.zeros((n, t), dtype=bool)
    rows = allowed.sum(axis=2)
    cols = allowed.sum(axis=1)
    simple = allowed & (rows[:, :, None] == 1) & (cols[:, None, :] == 1)
    ii, kk, jj = np.nonzero(simple)
    match[ii, kk] = jj
    taken[ii, jj] = True
    for i in np.nonzero((rows > 1).any(axis=1) | (cols > 1).any(axis=1))[0]:
        r_idx = np.nonzero(rows[i])[0]
        c_idx = np.nonzero(cols[i])[0]
        sub = np.where(allowed[i][np.ix_(r_idx, c_idx)], cost[i][np.ix_(r_idx, c_idx)],
                       _FORBIDDEN)  # fmt: skip
        ra, ca = linear_sum_assignment(sub)
        ok = sub[ra, ca] < _FORBIDDEN
        match[i, r_idx] = -1
        taken[i, c_idx] = False
        match[i, r_idx[ra[ok]]] = c_idx[ca[ok]]
        taken[i, c_idx[ca[ok]]] = True
    return match, taken


# Columns of the packed per-object state ``(n, max_tracks, _NCOL)``: one gather or scatter
# moves a whole record, which keeps the per-tick cost in a few dozen array operations.
_POS, _BOX, _KF = slice(0, 3), slice(3, 7), slice(7, 12)
_D, _RAD, _CLS, _CAM, _LOST, _HITS, _ID, _GT, _ACT = 7, 12, 13, 14, 15, 16, 17, 18, 19
_NCOL = 20
# Columns of the per-detection feature table gathered into ``(n, k, _NF)``.
_FBOX, _FPOS, _FBEAR = slice(0, 4), slice(4, 7), slice(7, 10)
_FDIST, _FCLS, _FCAM, _FREL, _FRAD, _FGT, _FGROUND, _FSIN = 10, 11, 12, 13, 14, 15, 16, 17
_NF = 18


class LocalMap:
    """The local maps of ``n`` drones, as padded arrays ``(n, max_tracks)``."""

    def __init__(
        self, rig: CameraRig, ranger: Ranger, config: LocalMapConfig | None = None
    ) -> None:
        self.rig, self.ranger = rig, ranger
        self.config = config or LocalMapConfig()
        c = self.config
        self._sigma = np.asarray(c.range_rel_sigma, dtype=float)
        self._accel = np.asarray(c.accel_sigma, dtype=float)
        model = rig.model
        # Boxes reaching this far from the image centre column may also be in the neighbouring
        # camera (the cameras overlap; fisheye corners reach further round).
        reach = np.arctan2(*model.unproject(np.array([[0.0, 0.0], [0.0, model.cy]]))[:, [0, 2]].T)
        neighbour_gap = np.deg2rad(90.0) - float(np.max(np.abs(reach)))
        edge_dir = np.array([np.sin(neighbour_gap - 0.05), 0.0, np.cos(neighbour_gap - 0.05)])
        self._u_overlap = float(abs(model.project(edge_dir)[0] - model.cx))
        self.rejections = BoxRejections()
        self.reset(0)

    def reset(self, n_drones: int) -> None:
        """Forget everything; prepare maps for ``n_drones`` drones."""
        self.n = int(n_drones)
        t = self.config.max_tracks
        # One extra slot per drone stands in for "no object" in padded gathers; its class
        # (-2) matches no detection.
        self._store = np.zeros((self.n, t + 1, _NCOL))
        self._store[..., _ID] = -1
        self._store[..., _GT] = -1
        self._store[:, t, _CLS] = -2
        self.state = self._store[:, :t]
        self._rows = np.arange(self.n)[:, None]
        self._next_id = 0
        self.rejections = BoxRejections()

    # -- views ----------------------------------------------------------------------------
    @property
    def active(self) -> np.ndarray:
        return self.state[..., _ACT] > 0

    @property
    def confirmed(self) -> np.ndarray:
        """Objects reported to the controller ``(n, max_tracks)``."""
        return self.active & (self.state[..., _HITS] >= self.config.confirm_hits)

    @property
    def cls(self) -> np.ndarray:
        return self.state[..., _CLS].astype(np.int64)

    @property
    def pos(self) -> np.ndarray:
        return self.state[..., _POS]

    @property
    def box(self) -> np.ndarray:
        return self.state[..., _BOX]

    @property
    def depth(self) -> np.ndarray:
        return self.state[..., _D]

    @property
    def radius(self) -> np.ndarray:
        return self.state[..., _RAD]

    @property
    def lost(self) -> np.ndarray:
        return self.state[..., _LOST].astype(np.int64)

    @property
    def track_id(self) -> np.ndarray:
        return np.where(self.active, self.state[..., _ID], -1).astype(np.int64)

    @property
    def gt(self) -> np.ndarray:
        return self.state[..., _GT].astype(np.int64)

    # -- one tick -------------------------------------------------------------------------
    def step(
        self,
        det: DetectionTable,
        own_velocity: np.ndarray,
        yaw_rate: np.ndarray,
        dt: float,
        altitude: np.ndarray | None = None,
    ) -> None:
        """Update all maps with one frame of detections and the odometry since the last one.

        ``own_velocity`` ``(n, 3)`` is the body-frame velocity and ``yaw_rate`` ``(n,)`` the
        turn rate (CCW) over the last ``dt`` seconds; ``altitude`` ``(n,)`` (altimeter) lets
        pillars be ranged from their foot.
        """
        c = self.config
        det = validate_detections(det, self.rig, self.n, self.rejections, c.border_tol_px)
        st = self.state
        act = st[..., _ACT] > 0
        if act.any():
            self._propagate(act, np.asarray(own_velocity, float), np.asarray(yaw_rate, float), dt)
            st[..., _LOST] += act
        if det.n:
            self._associate(det, self.ranger.measure(det, altitude))
        lost = st[..., _LOST]
        forget = (st[..., _ACT] > 0) & (
            (lost > c.lost_frames) | ((st[..., _HITS] < c.confirm_hits) & (lost > 0))
        )
        if forget.any():
            st[forget, _ACT] = 0.0
            st[forget, _ID] = -1.0

    def _propagate(self, act: np.ndarray, vel: np.ndarray, yaw_rate: np.ndarray, dt: float) -> None:
        ii, tt = np.nonzero(act)
        rec = self.state[ii, tt]  # (A, _NCOL): work on the live records only
        old = rec[:, _POS]
        dpsi = yaw_rate[ii] * dt
        cs, sn = np.cos(dpsi), np.sin(dpsi)
        p = old - vel[ii] * dt
        new = np.empty_like(p)
        # A CCW turn of the body turns the objects' body-frame coordinates clockwise.
        new[:, 0] = cs * p[:, 0] + sn * p[:, 1]
        new[:, 1] = cs * p[:, 1] - sn * p[:, 0]
        new[:, 2] = np.where(rec[:, _CLS] == CLASS_OBSTACLE, 0.0, p[:, 2])
        d_old = np.sqrt(np.einsum("ak,ak->a", old, old))
        d_new = np.maximum(np.sqrt(np.einsum("ak,ak->a", new, new)), 1e-6)
        # Predicted box: the stored box moves as the object's projection moves and scales
        # with depth, so that IoU association survives the drone's own turns.
        rot = self.rig.body_to_cam[rec[:, _CAM].astype(np.int64)]
        pix = self.rig.model.project(np.matmul(rot, np.stack([old, new])[..., None])[..., 0])
        rec[:, 3:5] += pix[1] - pix[0]
        rec[:, 5:7] *= (d_old / d_new)[:, None]
        rec[:, _D] = d_new
        if dt > 0:
            accel = self._accel[rec[:, _CLS].astype(np.int64)]
            rec[:, _KF] = kalman_predict(rec[:, _KF], dt, accel)
        rec[:, _POS] = new * (np.maximum(rec[:, _D], 0.05) / d_new)[:, None]
        self.state[ii, tt] = rec

    def _associate(self, det: DetectionTable, meas: Measurements) -> None:
        c = self.config
        n, t_max = self.n, c.max_tracks
        m = det.n
        model = self.rig.model
        b = det.box
        # Per-detection features, plus a dummy last row (class -1) for empty slots.
        f = np.empty((m + 1, _NF))
        f[:m, _FBOX] = b
        f[:m, _FPOS] = meas.pos
        f[:m, _FBEAR] = meas.bearing
        f[:m, _FDIST] = meas.dist
        f[:m, _FCLS] = det.cls
        f[:m, _FCAM] = det.camera
        f[:m, _FREL] = meas.reliable
        f[:m, _FRAD] = meas.radius
        f[:m, _FGT] = det.gt
        f[:m, _FGROUND] = meas.grounded
        f[:m, _FSIN] = meas.sin_half
        f[m] = 0.0
        f[m, _FCLS] = -1.0
        side = np.abs(b[:, 0] - model.cx) + b[:, 2] / 2
        margin = np.minimum(model.width / 2 - side, model.cy - np.abs(b[:, 1] - model.cy) - b[
            :, 3] / 2) + np.where(meas.reliable, 1e4, 0.0)  # fmt: skip

        # The same object seen by two cameras at once: only boxes reaching into a camera
        # overlap can be; keep the one farther from the image border.
        keep = np.ones(m + 1, dtype=bool)
        ci = np.nonzero(side >= self._u_overlap)[0]
        if ci.size > 1:
            cd = det.drone[ci]
            cnt = np.bincount(cd, minlength=n)
            kc = int(cnt.max())
            if kc > 1:
                cslot = np.full((n, kc), m, dtype=np.int64)
                cslot[cd, np.arange(ci.size) - (np.cumsum(cnt) - cnt)[cd]] = ci
                fc = f[cslot]  # (n, kc, _NF)
                cls_c = fc[..., _FCLS]
                pair = ((cls_c[:, :, None] == cls_c[:, None, :]) & (cls_c[:, :, None] >= 0)
                        & (fc[:, :, None, _FCAM] != fc[:, None, :, _FCAM]))  # fmt: skip
                if pair.any():
                    diff = fc[:, :, None, _FPOS] - fc[:, None, :, _FPOS]
                    dist = fc[..., _FDIST]
                    near = np.minimum(dist[:, :, None], dist[:, None, :])
                    gate = c.gate_abs_m + c.gate_rel * near
                    dup = pair & (np.einsum("nabk,nabk->nab", diff, diff) <= gate * gate)
                    mc = np.append(margin, -np.inf)[cslot]
                    tie = (mc[:, None, :] == mc[:, :, None]) & (
                        cslot[:, None, :] < cslot[:, :, None]
                    )
                    better = (mc[:, None, :] > mc[:, :, None]) | tie
                    keep[cslot[np.any(dup & better, axis=2)]] = False
        keep = keep[:m]
        kept = np.nonzero(keep)[0]
        drone = det.drone[kept]
        counts = np.bincount(drone, minlength=n)
        kd = int(counts.max())
        slot = np.full((n, kd), m, dtype=np.int64)
        slot[drone, np.arange(kept.size) - (np.cumsum(counts) - counts)[drone]] = kept
        g = f[slot]  # (n, kd, _NF)

        # Live objects, padded per drone the same way.
        st = self.state
        ai, at = np.nonzero(st[..., _ACT] > 0)
        match = np.full((n, kd), -1, dtype=np.int64)  # matched slot in the map
        if ai.size:
            tc = np.bincount(ai, minlength=n)
            tslot = np.full((n, int(tc.max())), t_max, dtype=np.int64)
            tslot[ai, np.arange(ai.size) - (np.cumsum(tc) - tc)[ai]] = at
            tr = self._store[self._rows, tslot]  # (n, ta, _NCOL)
            same = g[:, :, None, _FCLS] == tr[:, None, :, _CLS]
            same_cam = same & (g[:, :, None, _FCAM] == tr[:, None, :, _CAM])
            iou = np.where(same_cam, box_iou(g[:, :, None, _FBOX], tr[:, None, :, _BOX]), 0.0)
            col, taken = _assign(iou >= c.iou_min, 1.0 - iou)
            # Then position gating between what is left: a move to another camera, or a
            # reappearance after misses.
            diff = g[:, :, None, _FPOS] - tr[:, None, :, _POS]
            gap = np.sqrt(np.einsum("nktj,nktj->nkt", diff, diff))
            gate = c.gate_abs_m + c.gate_rel * tr[:, None, :, _D]
            by_pos = same & (gap <= gate) & (col < 0)[:, :, None] & ~taken[:, None, :]
            if by_pos.any():
                col2, _ = _assign(by_pos, gap / gate)
                col = np.where(col < 0, col2, col)
            hit = col >= 0
            match[hit] = tslot[np.nonzero(hit)[0], col[hit]]

        # Matched objects, then tentative new ones in free slots, updated in one scatter.
        mi, mk = np.nonzero(match >= 0)
        mt = match[mi, mk]
        n_old = mi.size
        ui, uk = np.nonzero((g[..., _FCLS] >= 0) & (match < 0))
        if ui.size:
            free = st[..., _ACT] <= 0
            nfree = free.sum(axis=1)
            per = np.bincount(ui, minlength=n)
            urank = np.arange(ui.size) - (np.cumsum(per) - per)[ui]
            room = urank < nfree[ui]
            ui, uk, urank = ui[room], uk[room], urank[room]
            ut = np.nonzero(free)[1][(np.cumsum(nfree) - nfree)[ui] + urank]
            mi, mk, mt = (np.concatenate(x) for x in ((mi, ui), (mk, uk), (mt, ut)))
        if mi.size:
            self._write(mi, mt, g[mi, mk], np.arange(mi.size) >= n_old)

    def _write(self, i: np.ndarray, t: np.ndarray, g: np.ndarray, is_new: np.ndarray) -> None:
        c = self.config
        old = self.state[i, t]
        cls = g[:, _FCLS].astype(np.int64)
        is_obs = cls == CLASS_OBSTACLE
        grounded = g[:, _FGROUND] > 0
        # A pillar whose foot is out of view (too close) is ranged from its width with the
        # radius the map learnt while the foot was in view, not the calibration's radius.
        known = is_obs & ~grounded & ~is_new & (old[:, _RAD] > 0)
        z = np.where(known, old[:, _RAD] / np.maximum(g[:, _FSIN], 1e-3), g[:, _FDIST])
        infl = np.where(g[:, _FREL] > 0, 1.0, c.unreliable_sigma_factor)
        r = (self._sigma[cls] * infl * z) ** 2
        start = np.zeros((i.size, 5))
        start[:, 0], start[:, 2], start[:, 4] = z, r, c.initial_rate_sigma**2
        if c.filter_depth:
            kf = np.where(is_new[:, None], start, kalman_update(old[:, _KF], z, r))
        else:
            kf = start
        # The radius follows the reliable measurements; one from a width (foot out of view)
        # only echoes the radius assumed, so it is kept out once the map knows better.
        gain = np.where(is_new | ~np.bool_(c.filter_depth), 1.0,
                        np.where((g[:, _FREL] > 0) & ~known, c.radius_gain, 0.0))  # fmt: skip
        row = np.empty((i.size, _NCOL))
        row[:, _POS] = g[:, _FBEAR] * np.maximum(kf[:, 0], 0.05)[:, None]
        row[:, _BOX] = g[:, _FBOX]
        row[:, _KF] = kf
        row[:, _RAD] = np.where(is_obs, (1 - gain) * old[:, _RAD] + gain * g[:, _FRAD], 0.0)
        row[:, _CLS] = cls
        row[:, _CAM] = g[:, _FCAM]
        row[:, _LOST] = 0.0
        row[:, _HITS] = np.where(is_new, 1.0, old[:, _HITS] + 1.0)
        new_rank = np.cumsum(is_new)
        row[:, _ID] = np.where(is_new, self._next_id + new_rank - 1, old[:, _ID])
        self._next_id += int(new_rank[-1])
        row[:, _GT] = g[:, _FGT]
        row[:, _ACT] = 1.0
        self.state[i, t] = row

    # -- read-out -------------------------------------------------------------------------
    def nearest(self, cls: int, k_max: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Up to ``k_max`` nearest confirmed objects of class ``cls`` per drone: positions
        ``(n, k_max, 3)``, mask ``(n, k_max)`` and radii ``(n, k_max)`` (0 for drones)."""
        return self.nearest_all({cls: k_max})[cls]

    def nearest_all(
        self, maxima: dict[int, int]
    ) -> dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]]:
        """:meth:`nearest` for several classes ``{class: k_max}`` with a single sort."""
        st = self.state
        n, t = st.shape[:2]
        sel = (st[..., _ACT] > 0) & (st[..., _HITS] >= self.config.confirm_hits)
        cls = st[..., _CLS]
        # One sort by (class, depth): each class's objects then sit together, nearest first.
        order = np.argsort(np.where(sel, cls * 1e6 + st[..., _D], np.inf), axis=1, kind="stable")
        picked = st[self._rows, order]
        out = {}
        counts = [(sel & (cls == c)).sum(axis=1) for c in range(N_CLASSES)]
        firsts = np.cumsum([np.zeros(n, dtype=np.int64), *counts[:-1]], axis=0)
        for c, k_max in maxima.items():
            j = np.arange(k_max)
            mask = j[None, :] < counts[c][:, None]
            rec = picked[self._rows, np.minimum(firsts[c][:, None] + j[None, :], t - 1)]
            pos = np.where(mask[..., None], rec[..., _POS], 0.0)
            out[c] = (pos, mask, np.where(mask, rec[..., _RAD], 0.0))
        return out

    def records(self, drone: int) -> np.ndarray:
        """Drone ``drone``'s map as the paper's records ``[X, Y, Z, x, y, W, H, T, N]`` (box
        centre and size in its camera's pixels), plus the camera, a track id and whether it is
        confirmed, as a structured array."""
        dtype = [
            ("X", "f8"), ("Y", "f8"), ("Z", "f8"), ("x", "f8"), ("y", "f8"), ("W", "f8"),
            ("H", "f8"), ("T", "i8"), ("N", "i8"), ("camera", "i8"), ("id", "i8"),
            ("confirmed", "?"),
        ]  # fmt: skip
        st = self.state[drone]
        sel = np.nonzero(st[:, _ACT] > 0)[0]
        rec = np.empty(sel.size, dtype=dtype)
        for j, name in enumerate(("X", "Y", "Z", "x", "y", "W", "H")):
            rec[name] = st[sel, j]
        rec["T"], rec["N"] = st[sel, _CLS], st[sel, _LOST]
        rec["camera"], rec["id"] = st[sel, _CAM], st[sel, _ID]
        rec["confirmed"] = self.confirmed[drone, sel]
        return rec
