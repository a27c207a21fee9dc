"""The part of a projected outline that lies inside the image, as a box.

A wide-angle lens bends a near object that the image border cuts: the part of its outline
outside the image can lie far above or below the part inside, so clipping the outline's
bounding box to the image gives a box over pixels the object never reaches. A real detector
(and the renderer's labels, :func:`vgswarm.perception.render.object_boxes`) bounds the pixels
the object covers. For a closed outline polygon those are bounded by three kinds of point: the
vertices inside the image, the crossings of its edges with the four border lines, and the image
corners it encloses (an object that covers a whole corner of the image).
"""

from __future__ import annotations

import numpy as np


def visible_outline_box(
    outline: np.ndarray, width: float, height: float, corners_seen: bool = True
) -> tuple[np.ndarray, np.ndarray]:
    """Boxes ``[u0, v0, u1, v1]`` ``(P, 4)`` of the parts of closed pixel outlines ``(P, K, 2)``
    (vertices in order, the last joined to the first) inside ``[0, width] x [0, height]``,
    and whether any part is inside ``(P,)``. ``corners_seen=False`` for a lens whose image
    corners see nothing (they then never count as covered)."""
    a = np.asarray(outline, dtype=float)
    b = np.roll(a, -1, axis=1)
    ua, va, ub, vb = a[..., 0], a[..., 1], b[..., 0], b[..., 1]
    du, dv = ub - ua, vb - va
    pts = [a]
    ok = [(ua >= 0.0) & (ua <= width) & (va >= 0.0) & (va <= height)]
    with np.errstate(divide="ignore", invalid="ignore"):
        for line in (0.0, float(width)):  # vertical border lines u = line
            t = (line - ua) / du
            v_at = va + t * dv
            pts.append(np.stack([np.full_like(v_at, line), v_at], axis=-1))
            ok.append((du != 0.0) & (t >= 0.0) & (t <= 1.0) & (v_at >= 0.0) & (v_at <= height))
        for line in (0.0, float(height)):  # horizontal border lines v = line
            t = (line - va) / dv
            u_at = ua + t * du
            pts.append(np.stack([u_at, np.full_like(u_at, line)], axis=-1))
            ok.append((dv != 0.0) & (t >= 0.0) & (t <= 1.0) & (u_at >= 0.0) & (u_at <= width))
        if corners_seen:
            corner = np.array([[0.0, 0.0], [width, 0.0], [0.0, height], [width, height]])
            # Even-odd rule: a ray from the corner towards +u crosses the outline an odd
            # number of times when the corner is inside.
            cu, cv = corner[:, 0][None, :, None], corner[:, 1][None, :, None]
            straddle = (va[:, None, :] > cv) != (vb[:, None, :] > cv)
            u_cross = ua[:, None, :] + (cv - va[:, None, :]) * du[:, None, :] / dv[:, None, :]
            odd = (np.count_nonzero(straddle & (u_cross > cu), axis=-1) % 2) == 1
            pts.append(np.broadcast_to(corner, (a.shape[0], 4, 2)))
            ok.append(odd)
    p = np.concatenate(pts, axis=1)
    m = np.concatenate(ok, axis=1)
    lo = np.where(m[..., None], p, np.inf).min(axis=1)
    hi = np.where(m[..., None], p, -np.inf).max(axis=1)
    any_inside = m.any(axis=1)
    box = np.concatenate([lo, hi], axis=-1)
    return np.where(any_inside[:, None], box, 0.0), any_inside
