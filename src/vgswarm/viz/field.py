"""Pictures of the V-GRN field and its entrapping pattern (paper Fig. 5 and 12)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.patches import Circle

from vgswarm.config import PillarRow
from vgswarm.grn.field import FieldParams, evaluate_field
from vgswarm.grn.pattern import PatternParams, entrapping_pattern
from vgswarm.sim.scenarios import row_pillars


def plot_field(
    ax,
    target: np.ndarray,
    obstacles: np.ndarray,
    field_params: FieldParams | None = None,
    pattern_params: PatternParams | None = None,
    half_width: float = 10.0,
    resolution: int = 241,
    title: str = "",
) -> dict:
    """Draw M (eq. 8) around ``target (2,)`` among pillars ``obstacles (k, 3|4)`` with the pattern.

    Returns the pattern's level, feasibility and extents for captions and tests.
    """
    fp = field_params or FieldParams()
    pp = pattern_params or PatternParams()
    xs = np.linspace(target[0] - half_width, target[0] + half_width, resolution)
    ys = np.linspace(target[1] - half_width, target[1] + half_width, resolution)
    gx, gy = np.meshgrid(xs, ys)
    pts = np.column_stack([gx.ravel(), gy.ravel()])
    obs = np.asarray(obstacles, float).reshape(-1, obstacles.shape[-1] if len(obstacles) else 3)
    field = evaluate_field(
        pts,
        target[None],
        None,
        obs[:, :2] if len(obs) else None,
        obs[:, 2] if len(obs) else None,
        None,
        None,
        None,
        fp,
    ).M.reshape(gx.shape)
    pat = entrapping_pattern(
        target[None],
        None,
        obs[:, :2] if len(obs) else None,
        obs[:, 2] if len(obs) else None,
        None,
        fp,
        pp,
    )
    mesh = ax.pcolormesh(gx, gy, field, shading="auto", cmap="viridis")
    ax.contour(gx, gy, field, levels=12, colors="white", linewidths=0.4, alpha=0.6)
    ring = np.vstack([pat.contour, pat.contour[:1]])
    ax.plot(ring[:, 0], ring[:, 1], color="#ff4757", lw=2.2, label=f"pattern C_P={pat.level:.3f}")
    ax.add_patch(Circle(target, pp.safe_distance_m, fill=False, ls="--", color="white", lw=1.0))
    for x, y, r, *_ in obs:
        ax.add_patch(Circle((x, y), r, color="#2f3542", zorder=3))
    ax.plot(*target, "*", ms=14, color="#ff4757", mec="black", zorder=4)
    ax.set_xlim(xs[0], xs[-1])
    ax.set_ylim(ys[0], ys[-1])
    ax.set_aspect("equal")
    ax.set_title(title, fontsize=10)
    ax.legend(loc="lower right", fontsize=7)
    rel = pat.contour - target
    return {
        "mesh": mesh,
        "level": float(pat.level),
        "feasible": bool(pat.feasible),
        "x_extent_m": float(np.ptp(rel[:, 0])),
        "y_extent_m": float(np.ptp(rel[:, 1])),
    }


def _pillars(rows: list[PillarRow]) -> np.ndarray:
    return np.vstack([row_pillars(r) for r in rows])


def field_gallery(path: str | Path, field_params: FieldParams | None = None) -> dict:
    """Four panels like the paper's Fig. 5 and 12: open, one obstacle, lanes, cone."""
    lanes = _pillars(
        [PillarRow(start=(-5, -30), end=(-5, 30)), PillarRow(start=(5, -30), end=(5, 30))]
    )
    cone = _pillars(
        [PillarRow(start=(-11, -20), end=(-4, 8)), PillarRow(start=(11, -20), end=(4, 8))]
    )
    cases = [
        ("one target", np.array([0.0, 0.0]), np.empty((0, 4))),
        ("target + one pillar", np.array([0.0, 0.0]), np.array([[4.6, 1.0, 0.5, 10.0]])),
        ("parallel lanes", np.array([0.0, 0.0]), lanes),
        ("conical lane", np.array([0.0, 2.0]), cone),
    ]
    fig, axes = plt.subplots(2, 2, figsize=(10, 10), dpi=100)
    info, meshes = {}, []
    for ax, (title, target, obs) in zip(axes.ravel(), cases, strict=True):
        res = plot_field(ax, target, obs, field_params, title=title)
        ratio = res["y_extent_m"] / res["x_extent_m"]
        ax.set_title(f"{title}: along/across {ratio:.2f}", fontsize=10)
        info[title] = {k: v for k, v in res.items() if k != "mesh"} | {"ratio_y_x": ratio}
        meshes.append(res["mesh"])
    # One colour scale for all panels, so that the one colour bar reads right on each.
    lo = min(float(np.min(m.get_array())) for m in meshes)
    hi = max(float(np.max(m.get_array())) for m in meshes)
    for mesh in meshes:
        mesh.set_clim(lo, hi)
    fig.colorbar(meshes[-1], ax=axes, shrink=0.6, label="M (eq. 8)")
    fig.savefig(path)
    plt.close(fig)
    return info
