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
    d = np.roll(a, -1, axis=1) - a  # edge k runs from vertex k to vertex k + 1
    size = (float(width), float(height))
    # Candidates for each coordinate, with masks: the vertices inside, then the crossings of
    # the edges with the two border lines across that coordinate and with the two along it.
    inside = (
        (a[..., 0] >= 0.0) & (a[..., 0] <= size[0]) & (a[..., 1] >= 0.0) & (a[..., 1] <= size[1])
    )
    cand: list[list[np.ndarray]] = [[a[..., 0]], [a[..., 1]]]
    ok: list[list[np.ndarray]] = [[inside], [inside]]
    with np.errstate(divide="ignore", invalid="ignore"):
        for axis in (0, 1):
            other = 1 - axis
            lines = np.array([0.0, size[axis]])
            t = (lines - a[..., axis, None]) / d[..., axis, None]  # (P, K, 2); NaN/inf: parallel
            at = a[..., other, None] + t * d[..., other, None]
            hit = (t >= 0.0) & (t <= 1.0) & (at >= 0.0) & (at <= size[other])
            cand[axis].append(np.broadcast_to(lines, t.shape))
            cand[other].append(at)
            ok[axis].append(hit)
            ok[other].append(hit)
        if corners_seen:
            # Even-odd rule: a ray from a corner towards +u crosses the outline an odd number of
            # times when the corner is inside.
            cu = np.array([0.0, size[0], 0.0, size[0]])[:, None]
            cv = np.array([0.0, 0.0, size[1], size[1]])[:, None]
            va, ua = a[:, None, :, 1], a[:, None, :, 0]
            straddle = (va > cv) != (va + d[:, None, :, 1] > cv)
            u_cross = ua + (cv - va) * d[:, None, :, 0] / d[:, None, :, 1]
            odd = (np.count_nonzero(straddle & (u_cross > cu), axis=-1) % 2) == 1  # (P, 4)
            cand[0].append(np.broadcast_to(cu[:, 0], odd.shape))
            cand[1].append(np.broadcast_to(cv[:, 0], odd.shape))
            ok[0].append(odd)
            ok[1].append(odd)
    n = a.shape[0]
    box = np.empty((n, 4))
    for axis in (0, 1):
        c = np.concatenate([x.reshape(n, -1) for x in cand[axis]], axis=1)
        m = np.concatenate([x.reshape(n, -1) for x in ok[axis]], axis=1)
        box[:, axis] = np.where(m, c, np.inf).min(axis=1)
        box[:, axis + 2] = np.where(m, c, -np.inf).max(axis=1)
    any_inside = np.isfinite(box[:, 0])
    return np.where(any_inside[:, None], box, 0.0), any_inside
