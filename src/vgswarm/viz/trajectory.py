"""Top view of an episode: obstacles, paths, final formation, the encirclement ring."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.patches import Circle

from vgswarm.interface import Behaviour

STATE_COLOURS = {
    Behaviour.INIT: "#9e9e9e",
    Behaviour.SEARCHING: "#8e44ad",
    Behaviour.APPROACHING: "#2e86de",
    Behaviour.DEPARTING: "#e67e22",
    Behaviour.KEEPING: "#27ae60",
    Behaviour.FAILED: "#c0392b",
}

# Optional overlay drawn under the paths (e.g. the V-GRN pattern); set by the controller module.
Overlay = Callable[[Any, Any], None]


def _draw_true_patterns(ax, ep, targets_xy: np.ndarray) -> np.ndarray:
    """The V-GRN entrapping pattern of each group of targets at their final positions (ground
    truth: one merged contour around targets within the merge distance); returns which
    targets share a merged pattern."""
    from vgswarm.viz.patterns import group_contours

    groups, contours = group_contours(targets_xy[None], ep.obstacles, ep.spec.safe_distance_m)
    label = "V-GRN pattern"
    for j in np.unique(groups[0]):
        ring = np.vstack([contours[0, j], contours[0, j][:1]])
        ax.plot(ring[:, 0], ring[:, 1], color="#27ae60", lw=1.6, zorder=3, label=label)
        label = None
    return np.bincount(groups[0], minlength=len(targets_xy))[groups[0]] > 1


def plot_episode(ep, summary: dict[str, Any], path: Path, overlay: Overlay | None = None) -> None:
    """Draw the top view of ``ep`` into the PNG file ``path``."""
    n = ep.n_captors
    fig, ax = plt.subplots(figsize=(7.5, 7.0), dpi=110)
    pos = ep.position
    targets = pos[:, n:]  # (T, m, 3)
    everything = pos[..., :2].reshape(-1, 2)
    lo, hi = everything.min(axis=0) - 3.0, everything.max(axis=0) + 3.0
    for x, y, r, _h in ep.obstacles:
        if lo[0] - r <= x <= hi[0] + r and lo[1] - r <= y <= hi[1] + r:
            ax.add_patch(Circle((x, y), r, color="#555555", zorder=2))
    if overlay is not None:
        overlay(ax, ep)
    merged = _draw_true_patterns(ax, ep, targets[-1, :, :2])
    ring_label = f"ring r = {ep.spec.safe_distance_m:g} m"
    for j in np.flatnonzero(~merged):  # a merged target's ring has no meaning
        ax.add_patch(
            Circle(
                targets[-1, j, :2],
                ep.spec.safe_distance_m,
                fill=False,
                ls="--",
                lw=1.0,
                color="#c0392b",
                zorder=3,
                label=ring_label,
            )
        )
        ring_label = None
    cmap = plt.get_cmap("tab10")
    for i in range(n):
        colour = cmap(i % 10)
        ax.plot(pos[:, i, 0], pos[:, i, 1], lw=1.2, color=colour, alpha=0.85, zorder=4)
        ax.plot(*pos[0, i, :2], "o", ms=4, mfc="white", mec=colour, zorder=5)
        final_state = Behaviour(int(ep.state[-1, i]))
        ax.plot(
            *pos[-1, i, :2],
            "o",
            ms=8,
            color=colour,
            mec=STATE_COLOURS[final_state],
            mew=2,
            zorder=6,
        )
    several = targets.shape[1] > 1
    for j in range(targets.shape[1]):
        track = targets[:, j]
        label = ("targets" if several else "target") if j == 0 else None
        ax.plot(track[:, 0], track[:, 1], "-", color="#c0392b", lw=2.0, zorder=4, label=label)
        ax.plot(*track[-1, :2], "*", ms=16, color="#c0392b", mec="black", zorder=7)
        if several:
            ax.annotate(f"T{j}", track[-1, :2], xytext=(6, 6), textcoords="offset points",
                        fontsize=9, color="#c0392b", zorder=8)  # fmt: skip
    ax.plot([], [], "o", mfc="white", mec="black", ls="", label="captor start")
    ax.plot([], [], "o", color="black", ls="", label="captor end")
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_aspect("equal")
    ax.grid(alpha=0.3)
    ax.set_xlabel("x east (m)")
    ax.set_ylabel("y north (m)")
    from vgswarm.metrics import outcome_text

    outcome = outcome_text(summary).replace(" (every target", "\n(every target")
    ax.set_title(
        f"{ep.spec.name} | {ep.controller} + {ep.sensor} | seed {ep.seed}\n"
        f"{outcome}; collisions {summary.get('collisions', 0)}",
        fontsize=10,
    )
    ax.legend(loc="upper right", fontsize=8, framealpha=0.85)
    fig.tight_layout()
    fig.savefig(path, format="png")
    plt.close(fig)
