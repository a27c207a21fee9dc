"""Each drone's local map as plain NumPy over padded ``(drones, boxes, objects)`` blocks: the
reference the compiled local map (:mod:`vgswarm.compiled.localmap`) is checked against.

One tick (see :mod:`vgswarm.perception.localmap`): reject bad boxes -> range every box -> move
the stored objects by the drone's own motion and predict their boxes and depths -> drop the
second view of an object seen by two cameras -> associate boxes to objects by optimal
assignment on IoU within a camera, then on a position gate -> Kalman-update the matched objects,
start new ones -> forget objects missed too long.
"""

from __future__ import annotations

import logging

import numpy as np
from scipy.optimize import linear_sum_assignment

from reference.ranging import kalman_predict, kalman_update, measure, pillar_width_distance
from vgswarm.compiled.ranging import Measurements
from vgswarm.perception.camera import CameraRig
from vgswarm.perception.localmap import BoxRejections, LocalMapConfig
from vgswarm.perception.ranging import Ranger
from vgswarm.perception.synthetic import CLASS_OBSTACLE, CLASS_TARGET, N_CLASSES, DetectionTable

log = logging.getLogger("vgswarm.perception.localmap")

_FORBIDDEN = 1e6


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
    busy = np.nonzero((rows > 1).any(axis=1) | (cols > 1).any(axis=1))[0]
    if not busy.size:
        return match, taken
    # The solver sees each such drone's boxes and objects that have any candidate. Index
    # lists of all those drones are built at once and the results scattered at once, so
    # that the loop holds little besides the solver.
    masked = np.where(allowed[busy], cost[busy], _FORBIDDEN)
    rb, rk = np.nonzero(rows[busy])
    cb, ct = np.nonzero(cols[busy])
    r_cut = np.searchsorted(rb, np.arange(busy.size + 1))
    c_cut = np.searchsorted(cb, np.arange(busy.size + 1))
    out_k, out_t = [], []
    for b in range(busy.size):
        r_idx = rk[r_cut[b] : r_cut[b + 1]]
        c_idx = ct[c_cut[b] : c_cut[b + 1]]
        sub = masked[b, r_idx[:, None], c_idx]
        ra, ca = linear_sum_assignment(sub)
        ok = sub[ra, ca] < _FORBIDDEN
        out_k.append(r_idx[ra[ok]])
        out_t.append(c_idx[ca[ok]])
    match[busy[rb], rk] = -1
    taken[busy[cb], ct] = False
    ob = np.repeat(busy, [x.size for x in out_k])
    mk, mt = np.concatenate(out_k), np.concatenate(out_t)
    match[ob, mk] = mt
    taken[ob, mt] = True
    return match, taken


# Columns of the packed per-object state ``(n, max_tracks, _NCOL)``: one gather or scatter
# moves a whole record, which keeps the per-tick cost in a few dozen array operations.
_POS, _BOX, _KF = slice(0, 3), slice(3, 7), slice(7, 12)
_D, _RAD, _CLS, _CAM, _LOST, _HITS, _ID, _GT, _ACT = 7, 12, 13, 14, 15, 16, 17, 18, 19
_NCOL = 20
# Columns of the per-detection feature table gathered into ``(n, k, _NF)``.
_FBOX, _FPOS, _FBEAR = slice(0, 4), slice(4, 7), slice(7, 10)
_FDIST, _FCLS, _FCAM, _FREL, _FRAD, _FGT, _FGROUND, _FSIN = 10, 11, 12, 13, 14, 15, 16, 17
_FAZ, _FCUT = slice(18, 20), slice(20, 22)
_NF = 22


def _wrap(a: np.ndarray) -> np.ndarray:
    """Angles to [-pi, pi)."""
    return (a + np.pi) % (2 * np.pi) - np.pi


class LocalMap:
    """The local maps of ``n`` drones, as padded arrays ``(n, max_tracks)``."""

    def __init__(
        self,
        rig: CameraRig,
        ranger: Ranger,
        config: LocalMapConfig | None = None,
    ) -> None:
        self.rig, self.ranger = rig, ranger
        self.config = config or LocalMapConfig()
        c = self.config
        self._sigma = np.asarray(c.range_rel_sigma, dtype=float)
        self._accel = np.asarray(c.accel_sigma, dtype=float)
        self._rate0 = np.broadcast_to(np.asarray(c.initial_rate_sigma, dtype=float) ** 2,
                                      (N_CLASSES,)).copy()  # fmt: skip
        model = rig.model
        # Boxes reaching this far from the image centre column may also be in the neighbouring
        # camera (the cameras overlap; fisheye corners reach further round).
        reach = np.arctan2(*model.unproject(np.array([[0.0, 0.0], [0.0, model.cy]]))[:, [0, 2]].T)
        neighbour_gap = np.deg2rad(90.0) - float(np.max(np.abs(reach)))
        edge_dir = np.array([np.sin(neighbour_gap - 0.05), 0.0, np.cos(neighbour_gap - 0.05)])
        self._u_overlap = float(abs(model.project(edge_dir)[0] - model.cx))
        self.rejections = BoxRejections()
        self._class_ids = np.arange(N_CLASSES, dtype=float)
        self._read_cols: dict[tuple[tuple[int, int], ...], tuple[np.ndarray, ...]] = {}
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

    @property
    def depth_filter(self) -> np.ndarray:
        return self.state[..., _KF]

    @property
    def hits(self) -> np.ndarray:
        return self.state[..., _HITS].astype(np.int64)

    @property
    def camera(self) -> np.ndarray:
        return self.state[..., _CAM].astype(np.int64)

    @property
    def next_id(self) -> int:
        return self._next_id

    # -- one tick -------------------------------------------------------------------------
    def step(
        self,
        det: DetectionTable,
        own_velocity: np.ndarray,
        yaw_rate: np.ndarray,
        dt: float,
        altitude: np.ndarray | None = None,
        attitude: np.ndarray | None = None,
    ) -> None:
        """Update all maps with one frame of detections and the odometry since the last one.

        ``own_velocity`` ``(n, 3)`` is the body-frame velocity and ``yaw_rate`` ``(n,)`` the
        turn rate (CCW) over the last ``dt`` seconds; ``altitude`` ``(n,)`` (altimeter) lets
        pillars be ranged from their foot; ``attitude`` ``(n, 2)`` (AHRS roll and pitch)
        de-rotates the body-fixed cameras' rays.
        """
        c = self.config
        det = validate_detections(det, self.rig, self.n, self.rejections, c.border_tol_px)
        st = self.state
        act = st[..., _ACT] > 0
        if act.any():
            self._propagate(act, np.asarray(own_velocity, float), np.asarray(yaw_rate, float), dt)
            st[..., _LOST] += act
        if det.n:
            self._associate(det, measure(self.ranger, det, altitude, attitude))
            self._drop_duplicate_pillars()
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
        # A record already missed coasts on the drone's motion alone: no range rate.
        rec[rec[:, _LOST] > 0, _KF.start + 1] = 0.0
        if dt > 0:
            accel = self._accel[rec[:, _CLS].astype(np.int64)]
            rec[:, _KF] = kalman_predict(rec[:, _KF], dt, accel)
        rec[:, _POS] = new * (np.maximum(rec[:, _D], 0.05) / d_new)[:, None]
        self.state[ii, tt] = rec

    def _drop_duplicate_pillars(self) -> None:
        """Forget a pillar not seen this frame that lies within the gate of one that was: a
        second record of it, left behind when a range jump failed the association gate."""
        st = self.state
        obs = (st[..., _ACT] > 0) & (st[..., _CLS] == CLASS_OBSTACLE)
        seen = obs & (st[..., _LOST] == 0)
        stale = obs & (st[..., _LOST] > 0)
        if not (seen.any() and stale.any()):
            return
        c = self.config
        pos = st[..., _POS]
        az = np.arctan2(pos[..., 0], pos[..., 1])
        d = st[..., _D]
        # Gates of the pillar seen (rows) against the stale ones (columns). A pillar hidden
        # right behind the one seen can go too (a wall's next pillar, 1.5 m further, from
        # 2.5 m away): it is found again, in two frames, as soon as it shows.
        across = d[:, :, None] * np.abs(_wrap(az[:, None, :] - az[:, :, None]))
        along = np.abs(d[:, None, :] - d[:, :, None])
        dd = d[:, :, None]
        within = (across <= c.pillar_gate_across_m + c.pillar_gate_across_rel * dd) & (
            along <= c.pillar_gate_range_m + c.pillar_gate_range_rel * dd
        )
        # Never one nearer than the pillar seen: a farther pillar cannot hide it, it was only
        # missed this frame (a stale duplicate nearer than its new record just coasts out).
        behind = d[:, None, :] >= d[:, :, None]
        drop = np.any(within & behind & seen[:, :, None] & stale[:, None, :], axis=1)
        if drop.any():
            st[drop, _ACT] = 0.0
            st[drop, _ID] = -1.0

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
        f[:m, _FAZ] = 0.0 if meas.edge_azimuth is None else meas.edge_azimuth
        f[:m, _FCUT] = 0.0 if meas.edge_cut is None else meas.edge_cut
        f[m] = 0.0
        f[m, _FCLS] = -1.0
        side = np.abs(b[:, 0] - model.cx) + b[:, 2] / 2
        margin = np.minimum(model.width / 2 - side, model.cy - np.abs(b[:, 1] - model.cy) - b[
            :, 3] / 2) + np.where(meas.reliable, 1e4, 0.0)  # fmt: skip
        keep = self._deduplicate(f, det.drone, side, margin)
        kept = np.nonzero(keep)[0]
        drone = det.drone[kept]
        counts = np.bincount(drone, minlength=n)
        kd = int(counts.max())
        slot = np.full((n, kd), m, dtype=np.int64)
        slot[drone, np.arange(kept.size) - (np.cumsum(counts) - counts)[drone]] = kept
        g = f[slot]  # (n, kd, _NF)
        g_obs = g[..., _FCLS] == CLASS_OBSTACLE
        # A pillar box cut by the image border bounds only the part in view: it tells where
        # its uncut edge is, not where the pillar is or how wide.
        g_cut = g_obs & (g[..., _FREL] <= 0)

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
            # IoU and position gaps only for the pairs that can be matched at all (same
            # class; for IoU also the same camera): elsewhere IoU is 0 and the gap unused.
            pi, pk, pt = np.nonzero(same_cam)
            iou = np.zeros(same.shape)
            iou[pi, pk, pt] = box_iou(g[pi, pk, _FBOX], tr[pi, pt, _BOX])
            pi, pk, pt = np.nonzero(same)
            diff = g[pi, pk, _FPOS] - tr[pi, pt, _POS]
            gap = np.full(same.shape, np.inf)
            # 1 at the gate
            gap[pi, pk, pt] = np.sqrt(np.einsum("pj,pj->p", diff, diff)) / (
                c.gate_abs_m + c.gate_rel * tr[pi, pt, _D])  # fmt: skip
            if g_obs.any():
                gap = np.where(g_obs[:, :, None], self._pillar_gap(g, tr, g_cut), gap)
            # Pillars of a wall overlap heavily in the image at a grazing angle: a box must
            # also be where the pillar is expected, or IoU would swap neighbours.
            near = gap <= 1.0
            allowed = (iou >= c.iou_min) & (near | ~g_obs[:, :, None])
            col, taken = _assign(allowed, 1.0 - iou)
            # Then position gating between what is left: a move to another camera, or a
            # reappearance after misses.
            by_pos = same & near & (col < 0)[:, :, None] & ~taken[:, None, :]
            if by_pos.any():
                col2, _ = _assign(by_pos, gap)
                col = np.where(col < 0, col2, col)
            hit = col >= 0
            match[hit] = tslot[np.nonzero(hit)[0], col[hit]]

        # Matched objects, then tentative new ones, updated in one scatter.
        mi, mk = np.nonzero(match >= 0)
        mt = match[mi, mk]
        n_old = mi.size
        ui, uk = np.nonzero((g[..., _FCLS] >= 0) & (match < 0) & ~g_cut)
        if ui.size:
            ui, uk, ut = self._allot(g, ui, uk, mi, mt)
            mi, mk, mt = (np.concatenate(x) for x in ((mi, ui), (mk, uk), (mt, ut)))
        if mi.size:
            self._write(mi, mt, g[mi, mk], np.arange(mi.size) >= n_old)

    def _deduplicate(
        self, f: np.ndarray, drone: np.ndarray, side: np.ndarray, margin: np.ndarray
    ) -> np.ndarray:
        """Which detections to keep ``(m,)`` when an object is seen by two cameras at once:
        only boxes reaching into a camera overlap can be; of two boxes of one object the one
        farther from the image border is kept. Drones are the same object when their
        positions agree (their bearings, at the nearer range, when either box is unreliable);
        pillars when their edges do (:meth:`_same_pillar`): ranges of
        neighbouring pillars of a wall differ by less than the position gate, their edge
        azimuths do not. A pillar cut by the border of both cameras takes each tangent edge
        from the camera that sees it (``f`` updated)."""
        c = self.config
        m = f.shape[0] - 1
        keep = np.ones(m, dtype=bool)
        ci = np.nonzero(side >= self._u_overlap)[0]
        if ci.size < 2:
            return keep
        cd = drone[ci]
        cnt = np.bincount(cd, minlength=self.n)
        kc = int(cnt.max())
        if kc < 2:
            return keep
        cslot = np.full((self.n, kc), m, dtype=np.int64)
        cslot[cd, np.arange(ci.size) - (np.cumsum(cnt) - cnt)[cd]] = ci
        cls_c, cam_c = f[cslot, _FCLS], f[cslot, _FCAM]
        # Each pair once, a before b (in detection order).
        order = np.arange(kc)
        pair = ((cls_c[:, :, None] == cls_c[:, None, :]) & (cls_c[:, :, None] >= 0)
                & (cam_c[:, :, None] != cam_c[:, None, :]) & (order[:, None] < order))  # fmt: skip
        pi, pa, pb = np.nonzero(pair)
        if not pi.size:
            return keep
        sa, sb = cslot[pi, pa], cslot[pi, pb]
        # Only the columns needed: whole feature rows only for pairs of pillars.
        near = np.minimum(f[sa, _FDIST], f[sb, _FDIST])
        obs = f[sa, _FCLS] == CLASS_OBSTACLE
        if obs.all():
            dup = self._same_pillar(f[sa], f[sb], near)
        else:
            diff = f[sa, _FPOS] - f[sb, _FPOS]
            # A box cut so far that it shows only an end of a drone ranges it too far: there
            # the two views are compared by bearing, at the nearer range.
            cut = (f[sa, _FREL] <= 0) | (f[sb, _FREL] <= 0)
            if cut.any():
                by_bearing = (f[sa, _FBEAR] - f[sb, _FBEAR]) * near[:, None]
                diff = np.where(cut[:, None], by_bearing, diff)
            gate = c.gate_abs_m + c.gate_rel * near
            dup = np.einsum("pk,pk->p", diff, diff) <= gate * gate
            if obs.any():
                dup[obs] = self._same_pillar(f[sa[obs]], f[sb[obs]], near[obs])
        if not dup.any():
            return keep
        sa, sb, obs = sa[dup], sb[dup], obs[dup]
        # The worse of each pair goes (on a tie the later one).
        a_worse = margin[sb] > margin[sa]
        keep[np.where(a_worse, sa, sb)] = False
        if obs.any():
            self._merge_edges(f, sa[obs], sb[obs], keep)
        return keep

    def _same_pillar(self, fa: np.ndarray, fb: np.ndarray, near: np.ndarray) -> np.ndarray:
        """``(p,)``: whether pillar boxes ``fa``, ``fb`` ``(p, _NF)`` of two cameras show the
        same pillar.

        The cameras share one centre, so both see a pillar's tangent edges at the same body
        azimuths: each edge both boxes see uncut must agree (within 1 deg + a quarter of the
        narrower box), and a left edge must not lie right of a right edge. An edge on the
        image border only bounds the part in view (and a fisheye's corner shows a pillar
        beyond the side border's azimuth), so it is left out. Ranges from the foot differ a
        lot between cameras (the foot is a box's most jittered edge): when both boxes are
        uncut they must only agree loosely. Neighbouring pillars of a wall differ in their
        edges unless one hides the other. The cameras must be neighbours."""
        c = self.config
        az_a, az_b = fa[:, _FAZ], fb[:, _FAZ]
        ok_a, ok_b = fa[:, _FCUT] <= 0, fb[:, _FCUT] <= 0  # (p, 2) edge seen
        ref = 0.5 * (az_a[:, 0] + az_a[:, 1])
        w_a = np.where(ok_a.all(axis=1), np.maximum(az_a[:, 1] - az_a[:, 0], 0.0), np.inf)
        w_b = np.where(ok_b.all(axis=1), np.maximum(az_b[:, 1] - az_b[:, 0], 0.0), np.inf)
        tol = np.deg2rad(1.0) + 0.25 * np.minimum(w_a, w_b)
        # b's edges seen from a's centre, so that angles do not wrap.
        rel_b = ref[:, None] + _wrap(az_b - ref[:, None])
        both = ok_a & ok_b
        edges_agree = np.all(~both | (np.abs(az_a - rel_b) <= tol[:, None]), axis=1)
        # a's left edge vs b's right edge and b's left vs a's right.
        cross = (~ok_a[:, 0] | ~ok_b[:, 1] | (az_a[:, 0] <= rel_b[:, 1] + tol)) & (
            ~ok_b[:, 0] | ~ok_a[:, 1] | (rel_b[:, 0] <= az_a[:, 1] + tol)
        )
        # Without an edge in common, only a pillar cut by the borders that face each other
        # across the overlap of neighbouring cameras (b clockwise of a: a's right border,
        # b's left one) is matched, by a's left edge and b's right one.
        nc = self.rig.n_cameras
        step = (fb[:, _FCAM].astype(np.int64) - fa[:, _FCAM].astype(np.int64)) % nc
        facing = ((step == 1) & ~ok_a[:, 1] & ~ok_b[:, 0] & ok_a[:, 0] & ok_b[:, 1]) | (
            (step == nc - 1) & ~ok_a[:, 0] & ~ok_b[:, 1] & ok_a[:, 1] & ok_b[:, 0]
        )
        uncut = (fa[:, _FREL] > 0) & (fb[:, _FREL] > 0)
        agree = np.abs(fa[:, _FDIST] - fb[:, _FDIST]) <= c.gate_abs_m + 2 * c.gate_rel * near
        return (edges_agree & cross & (both.any(axis=1) | facing) & (agree | ~uncut)
                & ((step == 1) | (step == nc - 1)))  # fmt: skip

    def _merge_edges(self, f: np.ndarray, sa: np.ndarray, sb: np.ndarray, keep: np.ndarray) -> None:
        """Give kept pillar boxes cut on one side the edge that a dropped duplicate (pairs
        ``sa``, ``sb`` of detection rows) sees uncut (the first such duplicate)."""
        kept = np.concatenate([sa, sb])
        other = np.concatenate([sb, sa])
        sel = keep[kept] & ~keep[other]
        kept, other = kept[sel], other[sel]
        cut_k, cut_o = f[kept, _FCUT] > 0, f[other, _FCUT] > 0
        need = cut_k & ~cut_o  # (q, 2): an edge the kept box lacks and the other sees
        if not need.any():
            return
        rows = np.unique(kept[need.any(axis=1)])
        az = f[rows, _FAZ].copy()
        got = np.zeros((rows.size, 2), dtype=bool)
        for e in (0, 1):
            k_e, o_e = kept[need[:, e]], other[need[:, e]]
            if not k_e.size:
                continue
            first = np.lexsort((o_e, k_e))
            k_e, o_e = k_e[first], o_e[first]
            lead = np.r_[True, k_e[1:] != k_e[:-1]]
            k_e, o_e = k_e[lead], o_e[lead]
            at = np.searchsorted(rows, k_e)
            mid = 0.5 * (az[at, 0] + az[at, 1])
            az[at, e] = mid + _wrap(f[o_e, _FAZ.start + e] - mid)
            got[at, e] = True
        left, right = az[:, 0], az[:, 1]
        still_cut = (f[rows, _FCUT] > 0) & ~got
        ok = (right > left) & ~still_cut.any(axis=1)
        s = np.minimum(np.maximum(np.sin(0.5 * (right - left)), 1e-3), 0.999)
        d = pillar_width_distance(self.ranger, s)
        axis = 0.5 * (left + right)
        bearing = np.stack([np.sin(axis), np.cos(axis), np.zeros(axis.shape)], axis=-1)
        f[rows, _FAZ.start] = left
        f[rows, _FAZ.start + 1] = right
        f[rows, _FCUT] = still_cut
        rows, d, s, bearing = rows[ok], d[ok], s[ok], bearing[ok]
        f[rows, _FREL] = 1.0
        f[rows, _FGROUND] = 0.0
        f[rows, _FSIN] = s
        f[rows, _FDIST] = d
        f[rows, _FRAD] = s * d
        f[rows, _FBEAR] = bearing
        f[rows, _FPOS] = bearing * d[:, None]

    def _pillar_gap(self, g: np.ndarray, tr: np.ndarray, g_cut: np.ndarray) -> np.ndarray:
        """``(n, k, t)`` mismatch between pillar boxes ``g`` and stored objects ``tr``, 1 at
        the gate. Across the line of sight a pillar's place is sharp (its tangent edges),
        along it loose (its range, from the most jittered box edge): the gates differ. A box
        ranged from its width alone is put where each candidate's stored radius puts it; a
        box cut by the border is only compared by its uncut edge, a tangent of the pillar."""
        c = self.config
        pos = tr[..., _POS]
        az_t = np.arctan2(pos[..., 0], pos[..., 1])[:, None, :]
        d_t = np.maximum(tr[..., _D], 1e-6)[:, None, :]
        r_t = tr[..., _RAD][:, None, :]
        across_gate = c.pillar_gate_across_m + c.pillar_gate_across_rel * d_t
        along_gate = c.pillar_gate_range_m + c.pillar_gate_range_rel * d_t
        bear = g[..., _FBEAR]
        az = np.arctan2(bear[..., 0], bear[..., 1])[:, :, None]
        by_width = (g[..., _FGROUND] <= 0)[:, :, None] & (r_t > 0)
        d = np.where(by_width, r_t / np.maximum(g[..., _FSIN], 1e-3)[:, :, None],
                     g[..., _FDIST][:, :, None])  # fmt: skip
        across = d_t * np.abs(_wrap(az - az_t))
        gap = np.maximum(across / across_gate, np.abs(d - d_t) / along_gate)
        if g_cut.any():
            gam = np.arcsin(np.minimum(r_t / d_t, 0.999))
            cut = g[..., _FCUT] > 0
            # The right edge when only the left one is cut, else the left edge.
            use_r = (cut[..., 0] & ~cut[..., 1])[:, :, None]
            edge = np.where(use_r, g[..., _FAZ.start + 1][:, :, None], g[..., _FAZ.start][
                :, :, None])  # fmt: skip
            pred = az_t + np.where(use_r, gam, -gam)
            edge_gap = d_t * np.abs(_wrap(edge - pred)) / across_gate
            gap = np.where(g_cut[:, :, None], edge_gap, gap)
        return gap

    def _allot(
        self, g: np.ndarray, ui: np.ndarray, uk: np.ndarray, mi: np.ndarray, mt: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Slots for new objects ``(ui, uk)``: free ones, else those of the farthest objects
        not seen this frame, nearest new objects first. When a map is full, a new object
        takes the slot of one clearly farther (``evict_margin``): what is near matters most
        to a drone, so a full map of far pillars must not keep a near one out. Targets are
        never pushed out by other classes. Returns the new objects that got a slot, and it."""
        c = self.config
        st = self.state
        n, t_max = self.n, c.max_tracks
        key_u = g[ui, uk, _FDIST] - np.where(g[ui, uk, _FCLS] == CLASS_TARGET, 1e4, 0.0)
        free = st[..., _ACT] <= 0
        nfree = free.sum(axis=1)
        per = np.bincount(ui, minlength=n)
        if np.all(per <= nfree):
            # Room for all: free slots in order (no sort needed).
            urank = np.arange(ui.size) - (np.cumsum(per) - per)[ui]
            ut = np.nonzero(free)[1][(np.cumsum(nfree) - nfree)[ui] + urank]
            return ui, uk, ut
        order = np.lexsort((key_u, ui))
        ui, uk, key_u = ui[order], uk[order], key_u[order]
        urank = np.arange(ui.size) - (np.cumsum(per) - per)[ui]
        seen = np.zeros((n, t_max), dtype=bool)
        seen[mi, mt] = True
        key_t = st[..., _D] - np.where(st[..., _CLS] == CLASS_TARGET, 1e4, 0.0)
        skey = np.where(free, np.inf, np.where(seen, -np.inf, key_t))
        sorder = np.argsort(-skey, axis=1, kind="stable")
        fits = urank < t_max
        ui, uk, key_u, urank = ui[fits], uk[fits], key_u[fits], urank[fits]
        ut = sorder[ui, urank]
        room = key_u + c.evict_margin_m < skey[ui, ut]
        return ui[room], uk[room], ut[room]

    def _write(self, i: np.ndarray, t: np.ndarray, g: np.ndarray, is_new: np.ndarray) -> None:
        c = self.config
        old = self.state[i, t]
        cls = g[:, _FCLS].astype(np.int64)
        is_obs = cls == CLASS_OBSTACLE
        any_obs = bool(is_obs.any())
        rel = g[:, _FREL] > 0
        z = g[:, _FDIST]
        if any_obs:
            grounded = g[:, _FGROUND] > 0
            # A pillar seen through a cut box only moves its bearing: the uncut edge is a
            # tangent of the pillar, which the map knows the radius and depth of (never new).
            edge_only = is_obs & ~rel & ~is_new
            # A pillar whose foot is out of view (too close) is ranged from its width with the
            # radius the map learnt while the foot was in view, not the calibration's radius.
            known = is_obs & rel & ~grounded & ~is_new & (old[:, _RAD] > 0)
            z = np.where(known, old[:, _RAD] / np.maximum(g[:, _FSIN], 1e-3), z)
        infl = np.where(rel, 1.0, c.unreliable_sigma_factor)
        r = (self._sigma[cls] * infl * z) ** 2
        start = np.zeros((i.size, 5))
        start[:, 0], start[:, 2], start[:, 4] = z, r, self._rate0[cls]
        if c.filter_depth:
            kf = np.where(is_new[:, None], start, kalman_update(old[:, _KF], z, r))
        else:
            kf = start
        bearing = g[:, _FBEAR]
        row = np.empty((i.size, _NCOL))
        if any_obs:
            kf = np.where(edge_only[:, None], old[:, _KF], kf)
            # The radius follows the reliable measurements; one from a width (foot out of
            # view) only echoes the radius assumed, so it is kept out once the map knows
            # better.
            gain = np.where(is_new | ~np.bool_(c.filter_depth), 1.0,
                            np.where(rel & ~known, c.radius_gain, 0.0))  # fmt: skip
            if edge_only.any():
                bearing = bearing.copy()
                bearing[edge_only] = self._edge_bearing(old[edge_only], g[edge_only])
            radius = np.maximum((1 - gain) * old[:, _RAD] + gain * g[:, _FRAD], c.min_radius_m)
            row[:, _RAD] = np.where(is_obs, radius, 0.0)
        else:
            row[:, _RAD] = 0.0
        row[:, _POS] = bearing * np.maximum(kf[:, 0], 0.05)[:, None]
        row[:, _BOX] = g[:, _FBOX]
        row[:, _KF] = kf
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

    @staticmethod
    def _edge_bearing(old: np.ndarray, g: np.ndarray) -> np.ndarray:
        """Horizontal bearing of stored pillars ``old`` from the uncut edge of cut boxes ``g``
        (the stored bearing where both edges are cut)."""
        pos = old[:, _POS]
        az_t = np.arctan2(pos[:, 0], pos[:, 1])
        gam = np.arcsin(np.minimum(old[:, _RAD] / np.maximum(old[:, _D], 1e-6), 0.999))
        cut = g[:, _FCUT] > 0
        left, right = g[:, _FAZ.start], g[:, _FAZ.start + 1]
        az = np.where(cut[:, 1] & ~cut[:, 0], left + gam,
                      np.where(cut[:, 0] & ~cut[:, 1], right - gam, az_t))  # fmt: skip
        return np.stack([np.sin(az), np.cos(az), np.zeros(az.shape)], axis=-1)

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
        t = st.shape[1]
        sel = (st[..., _ACT] > 0) & (st[..., _HITS] >= self.config.confirm_hits)
        cls = st[..., _CLS]
        # One sort by (class, depth): each class's objects then sit together, nearest first.
        order = np.argsort(np.where(sel, cls * 1e6 + st[..., _D], np.inf), axis=1, kind="stable")
        counts = np.count_nonzero(sel[..., None] & (cls[..., None] == self._class_ids), axis=1)
        firsts = np.cumsum(counts, axis=1) - counts  # (n, classes)
        # Every class's k nearest in one gather: columns [class c: k_max of them], ...
        key = tuple(maxima.items())
        cols = self._read_cols.get(key)
        if cols is None:
            c_of = np.concatenate([np.full(k, c, dtype=np.int64) for c, k in key])
            j = np.concatenate([np.arange(k) for _, k in key])
            bounds = np.cumsum([0] + [k for _, k in key])
            cols = self._read_cols[key] = (c_of, j, bounds)
        c_of, j, bounds = cols
        mask = j < counts[:, c_of]
        at = np.take_along_axis(order, np.minimum(firsts[:, c_of] + j, t - 1), axis=1)
        rec = st[self._rows, at]  # (n, sum k_max, _NCOL)
        pos = np.where(mask[..., None], rec[..., _POS], 0.0)
        rad = np.where(mask, rec[..., _RAD], 0.0)
        out = {}
        for (c, _), lo, hi in zip(key, bounds[:-1], bounds[1:], strict=True):
            out[c] = (pos[:, lo:hi].copy(), mask[:, lo:hi].copy(), rad[:, lo:hi].copy())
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
