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
    d = np.concatenate((a[:, 1:], a[:, :1]), axis=1) - a  # edge k: vertex k to vertex k + 1
    size = (float(width), float(height))
    inside = ((a[..., 0] >= 0.0) & (a[..., 0] <= size[0]) & (a[..., 1] >= 0.0)
              & (a[..., 1] <= size[1]))  # fmt: skip
    lo = np.where(inside[..., None], a, np.inf).min(axis=1)  # (P, 2): u, v
    hi = np.where(inside[..., None], a, -np.inf).max(axis=1)
    # Only outlines that reach beyond a pair of border lines can cross them, and only those
    # that reach beyond both lines of a corner can enclose it.
    beyond = np.stack([a.min(axis=1) < 0.0, a.max(axis=1) > size], axis=-1).any(axis=0)  # (2, 2)
    with np.errstate(divide="ignore", invalid="ignore"):
        for axis in (0, 1):
            if not beyond[axis].any():
                continue
            other = 1 - axis
            lines = np.array([0.0, size[axis]])
            t = (lines - a[..., axis, None]) / d[..., axis, None]  # (P, K, 2); NaN/inf: parallel
            at = a[..., other, None] + t * d[..., other, None]
            hit = (t >= 0.0) & (t <= 1.0) & (at >= 0.0) & (at <= size[other])
            lo[:, other] = np.minimum(lo[:, other], np.where(hit, at, np.inf).min(axis=(1, 2)))
            hi[:, other] = np.maximum(hi[:, other], np.where(hit, at, -np.inf).max(axis=(1, 2)))
            # the border line itself, where the outline reaches it in view
            on_line = hit.any(axis=1)  # (P, 2)
            lo[:, axis] = np.minimum(lo[:, axis], np.where(on_line, lines, np.inf).min(axis=1))
            hi[:, axis] = np.maximum(hi[:, axis], np.where(on_line, lines, -np.inf).max(axis=1))
            if corners_seen and axis == 1 and beyond[0].any():
                # Even-odd rule along the top and bottom border lines: a corner is inside when
                # an odd number of edges cross its line to the left of it (edges that straddle
                # the line, so that a vertex touching it counts twice or not at all).
                above = a[..., 1, None] > lines
                straddle = above != ((a[..., 1] + d[..., 1])[..., None] > lines)
                corner_in = np.stack(
                    [
                        np.count_nonzero(straddle & (at < u), axis=1) % 2 == 1
                        for u in (0.0, size[0])
                    ],
                    axis=1,
                ).reshape(-1, 4)  # (P, 4): (0, 0), (0, h), (w, 0), (w, h)
                cu = np.array([0.0, 0.0, size[0], size[0]])
                cv = np.array([0.0, size[1], 0.0, size[1]])
                for k, c in ((0, cu), (1, cv)):
                    lo[:, k] = np.minimum(lo[:, k], np.where(corner_in, c, np.inf).min(axis=1))
                    hi[:, k] = np.maximum(hi[:, k], np.where(corner_in, c, -np.inf).max(axis=1))
    any_inside = np.isfinite(lo[:, 0])
    box = np.concatenate([lo, hi], axis=1)
    return np.where(any_inside[:, None], box, 0.0), any_inside
