"""Reference of the synthetic detector: plain NumPy, shaped like the model it implements.

Every body is a solid whose silhouette is sampled and pushed through the camera model of each
camera: drones are ellipsoids, pillars vertical cylinders. The box is the bounding box of the
projected samples, clipped at the image border; a box the border cuts is trimmed to the part of
the object in view (a dense outline clipped to the image, :func:`detector_visible_outline_box`).
A box is dropped when nearer boxes of the same camera cover ``occlusion_drop_fraction`` of its
area (coverage: the sum of the overlaps, in object order), or when it is narrower or lower than
``min_box_px``. Then the noise: misses, jitter and view bias per kept box, false positives per
camera, drawn in the order the compiled detector draws them.

The cameras are fixed to the body: an observer whose scene has a ``tilt`` sees every object
as its dense outline through its tilted cameras, clipped to the image.

No culling and no fast paths: every body is projected in every camera it may appear in.
"""

from __future__ import annotations

import numpy as np

from vgswarm.geometry import tilt_rotation
from vgswarm.perception.camera import CameraRig
from vgswarm.perception.synthetic import (
    ARC_SAMPLES,
    BODY_OUTLINE,
    CLASS_OBSTACLE,
    CLASS_TARGET,
    LINE_SAMPLES,
    TURNED_SAMPLES,
    BodyShapes,
    DetectionTable,
    DetectorConfig,
    Scene,
    add_false_positives,
)
from vgswarm.sim.world import WorldView


def detector_scene(
    world: WorldView,
    observers: np.ndarray | None = None,
    shapes: BodyShapes | None = None,
) -> Scene:
    """The scene each of ``observers`` (default: all captors) faces in ``world``, every body
    in every row (``scene_from_world`` with no reach)."""
    shapes = shapes or BodyShapes()
    obs = np.arange(world.n_captors) if observers is None else np.asarray(observers, dtype=int)
    pos = np.asarray(world.position, dtype=float)
    yaw = np.asarray(world.yaw, dtype=float)
    n, b = obs.shape[0], pos.shape[0]
    po = pos[obs]
    cy, sy = np.cos(yaw[obs])[:, None], np.sin(yaw[obs])[:, None]
    rel_w = pos[None, :, :] - po[:, None, :]
    # World to body (geometry.world_to_body, inlined): x right = (sin, -cos), y nose = (cos, sin).
    rel = np.empty((n, b, 3))
    rel[..., 0] = rel_w[..., 0] * sy - rel_w[..., 1] * cy
    rel[..., 1] = rel_w[..., 0] * cy + rel_w[..., 1] * sy
    rel[..., 2] = rel_w[..., 2]
    kind = np.asarray(world.kind, dtype=np.int64)
    ratio = np.where(kind == CLASS_TARGET, shapes.target_height_ratio, shapes.captor_height_ratio)
    size = np.asarray(world.size, dtype=float)
    mask = np.repeat(np.asarray(world.visible, dtype=bool)[None, :], n, axis=0)
    mask[np.arange(n), obs] = False
    # Aspect: bearing of the observer in the body's own heading frame.
    aspect = np.arctan2(-rel_w[..., 1], -rel_w[..., 0]) - yaw[None, :]
    ob = np.asarray(world.obstacles, dtype=float).reshape(-1, 4)
    p = ob.shape[0]
    pil = np.empty((n, p, 5))
    if p:
        dx = ob[None, :, 0] - po[:, None, 0]
        dy = ob[None, :, 1] - po[:, None, 1]
        pil[..., 0] = dx * sy - dy * cy
        pil[..., 1] = dx * cy + dy * sy
        pil[..., 2] = ob[None, :, 2]
        pil[..., 3] = -po[:, None, 2]
        pil[..., 4] = ob[None, :, 3] - po[:, None, 2]
    return Scene(
        rel_pos=rel,
        size=np.repeat(size[None, :], n, axis=0),
        height=np.repeat((size * ratio)[None, :], n, axis=0),
        cls=np.repeat(kind[None, :], n, axis=0),
        mask=mask,
        gt=np.repeat(np.arange(b)[None, :], n, axis=0),
        aspect=aspect,
        pillars=pil,
        pillar_mask=np.ones((n, p), dtype=bool),
        pillar_gt=np.repeat(np.arange(p)[None, :], n, axis=0),
        altitude=po[:, 2].copy(),
        tilt=_observer_tilt(world, obs),
    )


def _observer_tilt(world: WorldView, obs: np.ndarray) -> np.ndarray | None:
    """Level-from-body rotations of tilted observers (None when all fly level)."""
    if world.tilt is None or not np.any(np.asarray(world.tilt)[obs] != 0.0):
        return None
    roll, pitch = np.asarray(world.tilt, dtype=float)[obs].T
    return tilt_rotation(roll, pitch)


class DetectorReference:
    """Projects the shapes of a :class:`Scene` through a :class:`CameraRig` into detections."""

    def __init__(self, rig: CameraRig | None = None, config: DetectorConfig | None = None) -> None:
        self.rig = rig or CameraRig()
        self.config = config or DetectorConfig()
        model = self.rig.model
        k = self.config.silhouette_samples
        phi = np.arange(k) * (2 * np.pi / k)
        self._cos_phi, self._sin_phi = np.cos(phi), np.sin(phi)
        dense = np.arange(BODY_OUTLINE) * (2 * np.pi / BODY_OUTLINE)
        self._dense_cos, self._dense_sin = np.cos(dense), np.sin(dense)
        turned = np.arange(TURNED_SAMPLES) * (2 * np.pi / TURNED_SAMPLES)
        self._turned_cos, self._turned_sin = np.cos(turned), np.sin(turned)
        # Pillar samples, as coefficients on (across, up, towards the camera): both vertical
        # edges at the foot, at eye level (where a fisheye lens bends an edge furthest out)
        # and at the top, then the nearest points of foot and top rims (lowest / highest in
        # the image), repeated to the ellipsoid's sample count.
        base_a = np.array([1.0, 1.0, 1.0, -1.0, -1.0, -1.0, 0.0, 0.0])
        base_z = np.array([0, 1, 2, 0, 1, 2, 0, 2])
        base_c = np.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0, 1.0])
        rep = np.arange(k) % base_a.size
        self._pil_a, self._pil_z, self._pil_c = base_a[rep], base_z[rep], base_c[rep]
        self._hi = np.array([model.width, model.height, model.width, model.height], dtype=float)
        self._cam_to_cam = np.ascontiguousarray(np.swapaxes(self.rig.body_to_cam, -1, -2))
        self._mount = np.deg2rad(np.asarray(self.rig.mount_deg, dtype=float))
        # Widest azimuth off a camera's axis that still lands in its image (the top and bottom
        # corners of a fisheye image reach further round than its edge centres).
        border = np.concatenate([
            np.stack([np.linspace(0, model.width, 65), np.zeros(65)], -1),
            np.stack([np.linspace(0, model.width, 65), np.full(65, model.height)], -1),
            np.stack([np.zeros(49), np.linspace(0, model.height, 49)], -1),
            np.stack([np.full(49, model.width), np.linspace(0, model.height, 49)], -1),
        ])  # fmt: skip
        rays = model.unproject(border, clip=True)
        self._max_azimuth = float(np.nanmax(np.abs(np.arctan2(rays[:, 0], rays[:, 2]))))
        self._max_off_axis = float(np.nanmax(np.arccos(np.clip(rays[:, 2], -1.0, 1.0))))
        # Top border as tan(elevation) against azimuth: clips vertical pillar lines to the
        # part in view, so that boxes bound what is visible, not what lies beyond the border.
        # Where the image corner has a ray (fisheye: equidistant), the corners reach further
        # round than the side borders at eye level (71.5 deg against 60 deg for the default
        # lens), and a line beyond the side border is still seen near the corners, between
        # the side and top borders: the table runs out to the corner. Otherwise (pinhole:
        # the same 60 deg; sine: dead corners) it stops at the half field of view.
        half_h = np.arctan2(*model.unproject(np.array([model.width, model.cy]))[[0, 2]])
        top = model.unproject(np.stack([np.linspace(model.cx, model.width, 129),
                                        np.zeros(129)], -1), clip=True)  # fmt: skip
        top_az = np.arctan2(top[:, 0], top[:, 2])
        top_tan = -top[:, 1] / np.hypot(top[:, 0], top[:, 2])
        self._corner_ray = bool(np.isfinite(model.unproject(np.array([model.width, 0.0]))).all())
        if self._corner_ray:
            keep = np.cumprod(np.r_[True, np.diff(top_az) > 1e-12]).astype(bool)
        else:
            keep = top_az <= half_h + 1e-9
        self._top_az, self._top_tan = top_az[keep], top_tan[keep]

    # -- geometry -------------------------------------------------------------------------
    def _ellipsoid_basis(self, scene: Scene) -> tuple[np.ndarray, ...]:
        """Silhouette of each ellipsoid as ``o + cos(phi) e1 + sin(phi) e2``."""
        c = scene.rel_pos
        semi = np.empty(c.shape)  # semi-axes (a, a, b)
        semi[..., 0] = semi[..., 1] = np.maximum(scene.size * 0.5, 1e-6)
        semi[..., 2] = np.maximum(scene.height * 0.5, 1e-6)
        # In coordinates where the ellipsoid is the unit sphere, the silhouette seen from the
        # camera q0 is the circle of tangent points t with |t| = 1 and t . q0 = 1.
        q = -c / semi
        qq = q * q
        l2 = qq[..., 0] + qq[..., 1] + qq[..., 2]
        outside = l2 > 1.0 + 1e-9
        inv_l2 = 1.0 / np.maximum(l2, 1.0 + 1e-9)
        rho = np.sqrt(1.0 - inv_l2)
        # u1 horizontal and u2 = n x u1: samples 0, K/4, K/2, 3K/4 sit on the box extremes
        # when the body is seen at eye level.
        hxy = np.sqrt(qq[..., 0] + qq[..., 1])
        flat = hxy < 1e-9
        inv_h = 1.0 / np.where(flat, 1.0, hxy)
        qx, qy = q[..., 0], q[..., 1]
        u1x = np.where(flat, 1.0, -qy * inv_h)
        u1y = np.where(flat, 0.0, qx * inv_h)
        nrm = q * np.sqrt(inv_l2)[..., None]
        o = c + semi * q * inv_l2[..., None]
        ra = rho * semi[..., 0]
        e1 = np.empty(c.shape)
        e2 = np.empty(c.shape)
        e1[..., 0], e1[..., 1], e1[..., 2] = ra * u1x, ra * u1y, 0.0
        ra_nz = ra * nrm[..., 2]
        e2[..., 0] = -ra_nz * u1y
        e2[..., 1] = ra_nz * u1x
        e2[..., 2] = (rho * semi[..., 2]) * (nrm[..., 0] * u1y - nrm[..., 1] * u1x)
        return o, e1, e2, outside

    def _samples(
        self, scene: Scene
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, tuple[np.ndarray, ...]]:
        """Body-frame samples ``(n, M, K, 3)`` of all bodies then pillars, whether the camera
        is outside each solid, the horizontal angle each solid spans from its centre, the
        distance of each body's centre ``(n, B)`` and the bodies' silhouette circles
        ``(o, e1, e2)``."""
        o, e1, e2, outside = self._ellipsoid_basis(scene)
        basis = (o, e1, e2)
        pts = (o[..., None, :] + self._cos_phi[:, None] * e1[..., None, :]
               + self._sin_phi[:, None] * e2[..., None, :])  # fmt: skip
        dist_b = np.sqrt(np.einsum("nbk,nbk->nb", scene.rel_pos, scene.rel_pos))
        half_b = np.arcsin(np.minimum(scene.size * 0.5 / np.maximum(dist_b, 1e-9), 1.0))
        if not scene.pillars.shape[1]:
            return pts, outside, half_b, dist_b, basis
        pil = scene.pillars
        px, py, r, z0, z1 = (pil[..., k] for k in range(5))
        d = np.maximum(np.sqrt(px * px + py * py), 1e-9)
        p_out = (d > r * (1 + 1e-9)) & (z1 > z0)
        cos_g = np.minimum(r / d, 1.0)
        sin_g = np.sqrt(1.0 - cos_g * cos_g)
        tx, ty = -px / d, -py / d  # towards the camera
        base = np.zeros((*px.shape, 3, 3))  # o, across, towards
        base[..., 0, 0], base[..., 0, 1] = px + r * cos_g * tx, py + r * cos_g * ty
        base[..., 1, 0], base[..., 1, 1] = r * sin_g * ty, -r * sin_g * tx
        base[..., 2, 0], base[..., 2, 1] = r * (1 - cos_g) * tx, r * (1 - cos_g) * ty
        ppts = (base[..., None, 0, :] + self._pil_a[:, None] * base[..., None, 1, :]
                + self._pil_c[:, None] * base[..., None, 2, :])  # fmt: skip
        zz = ppts[..., 2]
        zz[..., self._pil_z == 0] = z0[..., None]
        zz[..., self._pil_z == 1] = np.minimum(np.maximum(0.0, z0), z1)[..., None]
        zz[..., self._pil_z == 2] = z1[..., None]
        pts = np.concatenate([pts, ppts], axis=1)
        outside = np.concatenate([outside, p_out], axis=1)
        half = np.concatenate([half_b, np.arcsin(cos_g)], axis=1)
        return pts, outside, half, dist_b, basis

    def exact_boxes(self, scene: Scene) -> dict[str, np.ndarray]:
        """Noise-free geometry: unclipped and clipped edge boxes ``[u0, v0, u1, v1]`` ``(n,
        cams, M, 4)`` of all bodies then pillars, their class and ground truth ``(n, M)``,
        depth ``(n, M)`` and whether each is in each camera's view ``(n, cams, M)``."""
        if scene.tilt is not None:
            return self._tilted_boxes(scene)
        pts, outside, half, depth, basis = self._samples(scene)
        n, m = pts.shape[:2]
        nc = self.rig.n_cameras
        cls, gt, exists = scene.cls, scene.gt, scene.mask
        centre_x, centre_y = scene.rel_pos[..., 0], scene.rel_pos[..., 1]
        if scene.pillars.shape[1]:
            pil = scene.pillars
            pd = np.hypot(pil[..., 0], pil[..., 1]) - pil[..., 2]
            depth = np.concatenate([depth, pd], axis=1)
            cls = np.concatenate([cls, np.full(pd.shape, CLASS_OBSTACLE)], axis=1)
            gt = np.concatenate([gt, scene.pillar_gt], axis=1)
            exists = np.concatenate([exists, scene.pillar_mask], axis=1)
            centre_x = np.concatenate([centre_x, pil[..., 0]], axis=1)
            centre_y = np.concatenate([centre_y, pil[..., 1]], axis=1)
        exists = exists & outside
        # Only the cameras an object can appear in are projected.
        off = np.arctan2(centre_x, centre_y)[:, None, :] - self._mount[None, :, None]
        off = np.abs((off + np.pi) % (2 * np.pi) - np.pi)
        cand = exists[:, None, :] & (off <= self._max_azimuth + half[:, None, :] + 0.02)
        ii, cc, mm = np.nonzero(cand)
        cam = np.matmul(pts[ii, mm], self._cam_to_cam[cc])  # (P, K, 3)
        nb = scene.rel_pos.shape[1]
        model = self.rig.model
        slid = None
        if m > nb:
            pc = np.nonzero(mm >= nb)[0]
            if pc.size:
                # Every pillar sample sits on a vertical line of its surface: slide it along
                # that line into the camera's vertical field.
                cp = cam[pc]
                hor = np.hypot(cp[..., 0], cp[..., 2])
                az = np.abs(np.arctan2(cp[..., 0], cp[..., 2]))
                lim = hor * np.interp(az, self._top_az, self._top_tan)
                y = cp[..., 1]
                side = az <= self._top_az[-1]
                up, down = side & (y < -lim), side & (y > lim)
                cp[..., 1] = np.where(side, np.minimum(np.maximum(y, -lim), lim), y)
                cam[pc] = cp
                beyond = ~side & self._corner_ray
                slid = (pc, up, down, beyond & (cp[..., 0] > 0), beyond & (cp[..., 0] < 0))
        pix = model.project_extended(cam)
        if slid is not None:
            # A sample slid to the border lies on it: snap it there exactly, so that the box
            # edge counts as cut (the interpolated border leaves it a hair inside, and the
            # noise would then move a cut edge as if it were the pillar's foot or top).
            pc, up, down, right, left = slid
            u, v = pix[pc, :, 0], pix[pc, :, 1]
            v[up] = 0.0
            v[down] = float(model.height)
            # A line beyond the corner's azimuth that a fisheye bends back over the image
            # above or below it is out of view there: it bounds the box only as far as that
            # side border (its top would otherwise stretch the box far inwards).
            out = (v < 0.0) | (v > model.height)
            u = np.where(right & out, np.maximum(u, model.width),
                         np.where(left & out, np.minimum(u, 0.0), u))  # fmt: skip
            pix[pc, :, 0], pix[pc, :, 1] = u, v
        lin = (ii * nc + cc) * m + mm
        box_p = np.concatenate([pix.min(axis=1), pix.max(axis=1)], axis=1)  # (P, 4)
        # A body wholly outside the image can still have a bounding box that overlaps it (one
        # right behind the camera surrounds the anti-axis); it needs a sample inside the image.
        u, v = pix[..., 0], pix[..., 1]
        inside = ((u >= 0) & (u <= model.width) & (v >= 0) & (v <= model.height)).any(axis=1)
        trimmed, visible = self._trim_cut(scene, basis, ii, cc, mm, box_p, inside)
        raw = np.zeros((n * nc * m, 4))
        raw[lin] = box_p
        clipped = np.minimum(np.maximum(raw, 0.0), self._hi)
        clipped[lin[trimmed]] = visible
        seen = np.zeros(n * nc * m, dtype=bool)
        seen[lin] = inside
        raw = raw.reshape(n, nc, m, 4)
        clipped = clipped.reshape(n, nc, m, 4)
        seen = seen.reshape(n, nc, m)
        return {
            "raw": raw,
            "clipped": clipped,
            "depth": depth,
            "cls": np.asarray(cls),
            "gt": np.asarray(gt),
            "exists": seen,
        }

    def _tilted_boxes(self, scene: Scene) -> dict[str, np.ndarray]:
        """:meth:`exact_boxes` of tilted observers: each object's outline (level frame)
        through camera ``c`` of observer ``i`` as ``p @ tilt[i] @ body_to_cam[c].T``, its box
        the outline's bounding box, trimmed to the part inside the image."""
        _, outside, half, depth, (o, e1, e2) = self._samples(scene)
        n, m = outside.shape
        nb, nc = scene.rel_pos.shape[1], self.rig.n_cameras
        cls, gt, exists = scene.cls, scene.gt, scene.mask
        centre_x, centre_y = scene.rel_pos[..., 0], scene.rel_pos[..., 1]
        if m > nb:
            pil = scene.pillars
            depth = np.concatenate([depth, np.hypot(pil[..., 0], pil[..., 1]) - pil[..., 2]], 1)
            cls = np.concatenate([cls, np.full(pil.shape[:2], CLASS_OBSTACLE)], axis=1)
            gt = np.concatenate([gt, scene.pillar_gt], axis=1)
            exists = np.concatenate([exists, scene.pillar_mask], axis=1)
            centre_x = np.concatenate([centre_x, pil[..., 0]], axis=1)
            centre_y = np.concatenate([centre_y, pil[..., 1]], axis=1)
        exists = exists & outside
        # A camera turned by the tilt angle sees within the image's widest off-axis angle plus
        # that angle of its level axis, so within as much azimuth of its mount.
        tilt = np.asarray(scene.tilt, dtype=float)
        angle = np.arccos(np.clip(0.5 * (np.trace(tilt, axis1=1, axis2=2) - 1.0), -1.0, 1.0))
        off = np.arctan2(centre_x, centre_y)[:, None, :] - self._mount[None, :, None]
        off = np.abs((off + np.pi) % (2 * np.pi) - np.pi)
        limit = self._max_off_axis + angle[:, None, None]
        cand = exists[:, None, :] & (off <= limit + half[:, None, :] + 0.02)
        model = self.rig.model
        w, h = float(model.width), float(model.height)
        raw = np.zeros((n, nc, m, 4))
        clipped = np.zeros((n, nc, m, 4))
        seen = np.zeros((n, nc, m), dtype=bool)
        for i, c, mo in zip(*np.nonzero(cand), strict=True):
            cam = tilt[i] @ self._cam_to_cam[c]
            if mo < nb:
                coarse = (o[i, mo] + self._turned_cos[:, None] * e1[i, mo]
                          + self._turned_sin[:, None] * e2[i, mo])  # fmt: skip
                box = sampled_extent(model.project_extended(coarse @ cam))
                if box[0] >= 0.0 and box[1] >= 0.0 and box[2] <= w and box[3] <= h:
                    raw[i, c, mo] = clipped[i, c, mo] = box
                    seen[i, c, mo] = True
                    continue
                pts = (o[i, mo] + self._dense_cos[:, None] * e1[i, mo]
                       + self._dense_sin[:, None] * e2[i, mo])  # fmt: skip
            else:
                pts = _pillar_outline(scene.pillars[i, mo - nb][None])[0]
            pix = model.project_extended(pts @ cam)
            box = np.concatenate([pix.min(axis=0), pix.max(axis=0)])
            vis, inside = detector_visible_outline_box(pix, w, h, self._corner_ray)
            moved_in = (vis > 0.0) & (vis < self._hi)
            raw[i, c, mo] = np.where(moved_in, vis, box)
            clipped[i, c, mo] = vis
            seen[i, c, mo] = inside
        return {"raw": raw, "clipped": clipped, "depth": depth, "cls": np.asarray(cls),
                "gt": np.asarray(gt), "exists": seen}  # fmt: skip

    def _trim_cut(
        self, scene: Scene, basis: tuple[np.ndarray, ...], ii: np.ndarray, cc: np.ndarray,
        mm: np.ndarray, box: np.ndarray, inside: np.ndarray,
    ) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
        """Trim the projected boxes ``box (P, 4)`` of (observer ``ii``, camera ``cc``, object
        ``mm``) that the image border cuts to the part of the object in view.

        Bodies cut by any border and pillars cut by a side border get a dense outline polygon
        (pillars cut only at the top or bottom are already exact: their samples slide along
        their vertical lines into view). Returns which of the P boxes were trimmed and their
        visible boxes; ``inside`` is updated in place, and in ``box`` an edge that the trimming
        moved inside the image takes its new place (the noise then moves it as a free edge),
        while an edge on the border stays beyond it."""
        w, h = float(self.rig.model.width), float(self.rig.model.height)
        nb = scene.rel_pos.shape[1]
        body = mm < nb
        cut_side = (box[:, 0] < 0.0) | (box[:, 2] > w)
        cut = inside & (cut_side | (body & ((box[:, 1] < 0.0) | (box[:, 3] > h))))
        sel = np.nonzero(cut)[0]
        if not sel.size:
            return sel, np.zeros((0, 4))
        ci, cm, cb = cc[sel], mm[sel], body[sel]
        vis = np.empty((sel.size, 4))
        seen = np.empty(sel.size, dtype=bool)
        if cb.any():
            o, e1, e2 = (x[ii[sel[cb]], cm[cb]] for x in basis)
            pts = (o[:, None, :] + self._dense_cos[:, None] * e1[:, None, :]
                   + self._dense_sin[:, None] * e2[:, None, :])  # fmt: skip
            vis[cb], seen[cb] = _outline_boxes(self._project_outline(pts, ci[cb]), w, h,
                                               self._corner_ray)  # fmt: skip
        if not cb.all():
            pil = scene.pillars[ii[sel[~cb]], cm[~cb] - nb]
            vis[~cb], seen[~cb] = _outline_boxes(
                self._project_outline(_pillar_outline(pil), ci[~cb]), w, h, self._corner_ray
            )
        inside[sel] = seen
        moved_in = (vis > 0.0) & (vis < self._hi)
        box[sel] = np.where(moved_in, vis, box[sel])
        return sel, vis

    def _project_outline(self, pts: np.ndarray, cams: np.ndarray) -> np.ndarray:
        """Pixels ``(Q, K, 2)`` of body-frame outline points ``(Q, K, 3)`` in cameras ``(Q,)``."""
        return self.rig.model.project_extended(np.matmul(pts, self._cam_to_cam[cams]))

    # -- detection ------------------------------------------------------------------------
    def detect(self, scene: Scene, rng: np.random.Generator | None = None) -> DetectionTable:
        """Detections of every observer's four cameras; ``rng`` may be None only without noise."""
        noise = self.config.noise
        exact = noise.is_exact
        if rng is None and not exact:
            raise ValueError("a noisy detector needs an np.random.Generator; pass rng=...")
        geo = self.exact_boxes(scene)
        box = geo["clipped"]
        n, _, m = box.shape[:3]
        w = box[..., 2] - box[..., 0]
        h = box[..., 3] - box[..., 1]
        present = geo["exists"] & (w > 0) & (h > 0)
        keep = present & (w >= noise.min_box_px) & (h >= noise.min_box_px)
        if m > 1:
            keep &= self.occlusion_free(box, w * h, present, geo["depth"])
        ii, cc, mm = np.nonzero(keep)
        eb = box[ii, cc, mm]
        if not exact and ii.size:
            raw = geo["raw"][ii, cc, mm]
            bw, bh = w[ii, cc, mm], h[ii, cc, mm]
            u = rng.random(ii.size)
            eps = rng.standard_normal((ii.size, 4))
            if noise.miss_half_px > 0:
                z = (noise.miss_half_px - np.sqrt(bw * bh)) / noise.miss_width_px
                p_miss = noise.miss_floor + (1 - noise.miss_floor) / (
                    1 + np.exp(-np.minimum(np.maximum(z, -50.0), 50.0)))  # fmt: skip
            else:
                p_miss = noise.miss_floor
            nb = scene.rel_pos.shape[1]
            if noise.aspect_bias_frac > 0 and nb:
                body = mm < nb
                mb = np.minimum(mm, nb - 1)
                # Golden-angle phases: unrelated view-dependent errors for different bodies.
                phase = 2.399963 * scene.gt[ii, mb]
                bias = noise.aspect_bias_frac * np.sin(2 * scene.aspect[ii, mb] + phase)
                scale = np.where(body, 1.0 + bias, 1.0)[:, None]
                mid = 0.5 * (raw[:, :2] + raw[:, 2:])
                half = 0.5 * (raw[:, 2:] - raw[:, :2]) * scale
                raw = np.concatenate([mid - half, mid + half], axis=-1)
            side = eb[:, 2:] - eb[:, :2]
            sig = noise.edge_sigma_px + noise.edge_sigma_frac * side
            sig = np.concatenate([sig, sig], axis=-1)
            cls_out = geo["cls"][ii, mm].astype(np.int64)
            if noise.model == "cnn":
                u_cls = rng.random(ii.size)
                # a neighbour within the margin in the same camera: recall of a smaller box
                m = noise.crowd_margin_px
                same = (ii[:, None] == ii[None, :]) & (cc[:, None] == cc[None, :])
                a, b = eb[:, None], eb[None, :]
                near = ((a[..., 0] - m < b[..., 2]) & (b[..., 0] < a[..., 2] + m)
                        & (a[..., 1] - m < b[..., 3]) & (b[..., 1] < a[..., 3] + m))  # fmt: skip
                crowded = np.any(same & near & ~np.eye(ii.size, dtype=bool), axis=1)
                p_miss, eps, cls_out = self._measured(
                    noise, scene, ii, mm, nb, np.minimum(bw, bh), eps, u, u_cls, cls_out, crowded
                )
                out = noise.edge_bias_px + noise.edge_bias_frac * side
                shift = eps * sig + np.concatenate([-out, out], axis=-1)
            else:
                shift = eps * sig
            # A detector's box edge on the image border stays on it: only free edges move.
            free = (raw > 0.0) & (raw < self._hi)
            eb = np.minimum(np.maximum(raw + np.where(free, shift, 0.0), 0.0), self._hi)
            ok = (u >= p_miss) & (eb[:, 2] - eb[:, 0] > 0.5) & (eb[:, 3] - eb[:, 1] > 0.5)
            ii, cc, mm, eb, cls_override = ii[ok], cc[ok], mm[ok], eb[ok], cls_out[ok]
        elif noise.model == "cnn":
            none = np.zeros(0)  # an output without boxes still ends every object's run
            self._measured(noise, scene, ii, mm, 1, none, none.reshape(0, 4), none, none, ii)
        out_box = np.empty((ii.size, 4))
        out_box[:, 0] = 0.5 * (eb[:, 0] + eb[:, 2])
        out_box[:, 1] = 0.5 * (eb[:, 1] + eb[:, 3])
        out_box[:, 2] = eb[:, 2] - eb[:, 0]
        out_box[:, 3] = eb[:, 3] - eb[:, 1]
        cls_table = geo["cls"][ii, mm].astype(np.int64)
        if not exact and noise.model == "cnn" and cls_table.size:
            cls_table = cls_override
        table = DetectionTable(
            ii.astype(np.int64), cc.astype(np.int64), cls_table,
            out_box, geo["gt"][ii, mm].astype(np.int64),
        )  # fmt: skip
        if not exact and noise.false_positive_rate > 0:
            table = add_false_positives(table, n, self.rig, noise, rng)
        return table

    def reset(self) -> None:
        """Forget every object's state (the measured model's memory)."""
        self._tracks: dict[tuple[int, int], tuple[int, bool, np.ndarray]] = {}
        self._call = 0
        self._observers = -1

    def _measured(self, noise, scene, ii, mm, nb, short, eps, u, u_cls, cls, crowded=None):
        """The measured model, box by box: each object's miss rate (a logistic of its short
        side per class), its two-state Markov miss probability and AR(1) edge errors given
        what it drew at the previous output (state kept per (observer, object), read for all
        boxes then written in table order), and class swaps; ``crowded`` boxes (a neighbour
        within ``crowd_margin_px`` in the same camera) count ``crowd_half_px`` smaller. Returns the
        miss probabilities, the edges' normalised errors and the reported classes."""
        if not hasattr(self, "_tracks") or self._observers != scene.n_observers:
            self.reset()
            self._observers = scene.n_observers
        self._call += 1
        rho, phi = noise.miss_persistence, noise.edge_persistence
        rows = np.asarray(noise.confusion, float)
        cdf = np.cumsum(rows / rows.sum(axis=1, keepdims=True), axis=1)
        cdf[:, -1] = 1.0
        p_out, z_out, cls_out = np.empty(ii.size), np.empty((ii.size, 4)), cls.copy()
        updates = []
        for j in range(ii.size):
            body = mm[j] < nb
            gt = scene.gt[ii[j], mm[j]] if body else scene.pillar_gt[ii[j], mm[j] - nb]
            key = (int(ii[j]), 2 * int(gt) + (0 if body else 1))
            c = int(min(max(cls[j], 0), 2))
            s = short[j] - (noise.crowd_half_px if crowded is not None and crowded[j] else 0.0)
            zz = (s - noise.recall_half_px[c]) / noise.recall_width_px[c]
            p = 1.0 - noise.recall_max[c] / (1.0 + np.exp(-min(max(zz, -50.0), 50.0)))
            prev = self._tracks.get(key)
            if prev is None or prev[0] != self._call - 1:
                z = eps[j].copy()
            else:
                p = p + rho * (1.0 - p) if prev[1] else p * (1.0 - rho)
                z = phi * prev[2] + np.sqrt(max(1.0 - phi * phi, 0.0)) * eps[j]
            p_out[j], z_out[j] = p, z
            if 0 <= cls[j] <= 2:
                cls_out[j] = int(np.argmax(u_cls[j] < cdf[cls[j]]))
            updates.append((key, bool(u[j] < p), z))
        for key, missed, z in updates:
            self._tracks[key] = (self._call, missed, z)
        return p_out, z_out, cls_out

    def occlusion_free(
        self, box: np.ndarray, area: np.ndarray, present: np.ndarray, depth: np.ndarray
    ) -> np.ndarray:
        """False where the nearer present boxes of the same camera cover
        ``occlusion_drop_fraction`` of a present box: the sum of their overlaps with it, in
        object order."""
        free = np.ones(present.shape, dtype=bool)
        for i, c, mo in zip(*np.nonzero(present), strict=True):
            others = np.nonzero(present[i, c] & (depth[i] < depth[i, mo]))[0]
            b, o = box[i, c, mo], box[i, c, others]
            iw = np.minimum(b[2], o[:, 2]) - np.maximum(b[0], o[:, 0])
            ih = np.minimum(b[3], o[:, 3]) - np.maximum(b[1], o[:, 1])
            covered = np.sum(np.maximum(iw, 0.0) * np.maximum(ih, 0.0))
            limit = self.config.occlusion_drop_fraction * max(area[i, c, mo], 1e-300)
            free[i, c, mo] = covered < limit
        return free


def _pillar_outline(pil: np.ndarray) -> np.ndarray:
    """Silhouette polygons ``(Q, 2 * (LINE_SAMPLES + ARC_SAMPLES), 3)`` of pillars
    ``[x, y, r, z0, z1]`` ``(Q, 5)`` seen from the origin: one vertical tangent line from foot
    to top, the top rim's visible arc, the other tangent line down, the foot rim's visible
    arc. Lines are sampled evenly in elevation, where a wide-angle lens bends them most. A
    rim's near arc bounds the outline on the side away from the eye (seen from below, the
    top's near arc is highest in the image); seen from beyond a rim's plane, its far arc
    does."""
    px, py, r, z0, z1 = (pil[:, k] for k in range(5))
    d = np.maximum(np.hypot(px, py), 1e-9)
    cos_g = np.minimum(r / d, 1.0)
    g = np.arccos(cos_g)  # rim angle of the tangent points from the point nearest the eye
    tx, ty = -px / d, -py / d  # towards the eye
    nx, ny = ty, -tx
    hor = np.sqrt(np.maximum(d * d - r * r, 1e-18))  # eye to either tangent line
    s = np.linspace(0.0, 1.0, LINE_SAMPLES)
    e0, e1 = np.arctan2(z0, hor), np.arctan2(z1, hor)
    elev = e0[:, None] + s * (e1 - e0)[:, None]
    # The sample nearest eye level moves onto it: there a lens bends a vertical line furthest
    # out, which makes the box's side edge.
    near = np.argmin(np.abs(elev), axis=1)
    rows = np.arange(len(pil))
    elev[rows, near] = np.minimum(np.maximum(0.0, e0), e1)
    z_up = hor[:, None] * np.tan(elev)  # (Q, L) foot to top
    inner = np.arange(1, ARC_SAMPLES + 1) / (ARC_SAMPLES + 1)

    def rim(psi: np.ndarray, z: np.ndarray) -> np.ndarray:
        """Points at rim angles ``psi (Q, S)`` and heights ``z`` (broadcast to it)."""
        psi = np.broadcast_to(psi, np.broadcast_shapes(psi.shape, z.shape))
        c, sn = np.cos(psi), np.sin(psi)
        out = np.empty((*psi.shape, 3))
        out[..., 0] = px[:, None] + r[:, None] * (c * tx[:, None] + sn * nx[:, None])
        out[..., 1] = py[:, None] + r[:, None] * (c * ty[:, None] + sn * ny[:, None])
        out[..., 2] = z
        return out

    gg = g[:, None]
    # top arc from +g to -g (near side, through 0; far side, through pi), foot arc back
    top_psi = np.where((z1 > 0)[:, None], gg - 2 * gg * inner, gg + (2 * np.pi - 2 * gg) * inner)
    foot_psi = np.where((z0 < 0)[:, None], -gg + 2 * gg * inner,
                        -gg - (2 * np.pi - 2 * gg) * inner)  # fmt: skip
    return np.concatenate([rim(gg, z_up), rim(top_psi, z1[:, None]), rim(-gg, z_up[:, ::-1]),
                           rim(foot_psi, z0[:, None])], axis=1)  # fmt: skip


def sampled_extent(pix: np.ndarray) -> np.ndarray:
    """Box ``[u0, v0, u1, v1]`` of a silhouette sampled at equal steps round its tangent
    circle, ``pix (K, 2)``: each edge at the vertex of the parabola through the extreme sample
    and its two neighbours (kept within half a step of that sample)."""
    k = pix.shape[0]
    box = np.empty(4)
    for axis in range(2):
        for edge, sign in ((axis, -1.0), (axis + 2, 1.0)):
            y = sign * pix[:, axis]
            q = int(np.argmax(y))
            before, peak, after = y[(q - 1) % k], y[q], y[(q + 1) % k]
            bend = before - 2.0 * peak + after
            if bend < 0.0:
                at = np.clip(0.5 * (before - after) / bend, -0.5, 0.5)
                peak = peak - 0.25 * (before - after) * at
            box[edge] = sign * peak
    return box


def _outline_boxes(outlines: np.ndarray, width: float, height: float, corners_seen: bool):
    boxes = [detector_visible_outline_box(o, width, height, corners_seen) for o in outlines]
    return np.array([b for b, _ in boxes]).reshape(-1, 4), np.array([s for _, s in boxes], bool)


def detector_visible_outline_box(
    outline: np.ndarray, width: float, height: float, corners_seen: bool = True
) -> tuple[np.ndarray, bool]:
    """Box ``[u0, v0, u1, v1]`` of the part of a closed pixel outline ``(K, 2)`` (vertices in
    order, the last joined to the first) inside ``[0, width] x [0, height]``, and whether any
    part is. It is bounded by the vertices inside, the crossings of the edges with the border
    lines (and the lines themselves where the outline reaches them in view), and the image
    corners the outline encloses (even-odd rule); ``corners_seen=False`` for a lens whose
    corners see nothing. Border lines the outline does not reach beyond are not looked at."""
    a = np.asarray(outline, dtype=float)
    d = np.roll(a, -1, axis=0) - a  # edge k: vertex k to vertex k + 1
    size = np.array([width, height], dtype=float)
    inside = np.all((a >= 0.0) & (a <= size), axis=1)
    pts = [a[inside]]
    beyond = (a.min(axis=0) < 0.0) | (a.max(axis=0) > size)  # per axis
    with np.errstate(divide="ignore", invalid="ignore"):
        for axis in (0, 1):
            if not beyond[axis]:
                continue
            other = 1 - axis
            for line in (0.0, size[axis]):
                t = (line - a[:, axis]) / d[:, axis]
                at = a[:, other] + t * d[:, other]
                hit = (t >= 0.0) & (t <= 1.0) & (at >= 0.0) & (at <= size[other])
                cross = np.empty((int(hit.sum()), 2))
                cross[:, axis], cross[:, other] = line, at[hit]
                pts.append(cross)
                if corners_seen and axis == 1 and beyond[0]:
                    straddle = (a[:, 1] > line) != (a[:, 1] + d[:, 1] > line)
                    for u in (0.0, size[0]):
                        if np.count_nonzero(straddle & (at < u)) % 2 == 1:
                            pts.append(np.array([[u, line]]))
    pts = np.concatenate(pts)
    if not pts.shape[0]:
        return np.zeros(4), False
    return np.concatenate([pts.min(axis=0), pts.max(axis=0)]), True
