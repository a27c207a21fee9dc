"""``render_mode="rgb_array"`` for the learning environments: a small top view of the world.

Drawn with Matplotlib's Agg canvas (no window, no pyplot state, so it works in worker
processes of vector environments): the target and the desired ring around it (radius = the
scenario's safe distance), each captor with its recent trail (failed captors grey), pillars, and
the clock and the number of ring sectors covered. One frame costs a few tens of milliseconds,
so it is drawn only when :meth:`render` is called.
"""

from __future__ import annotations

from collections import deque

import numpy as np

from vgswarm.config import ScenarioSpec

__all__ = ["RENDER_MODES", "TopView", "check_render_mode"]

RENDER_MODES = ("rgb_array",)


def check_render_mode(render_mode: str | None) -> str | None:
    """``render_mode`` if supported (``None`` or ``"rgb_array"``); a clear ``ValueError``
    otherwise."""
    if render_mode is None or render_mode in RENDER_MODES:
        return render_mode
    raise ValueError(
        f"render_mode {render_mode!r} is not supported: use 'rgb_array' (a top view as an "
        "(H, W, 3) uint8 array) or None; for a replay, record the episode (env.episode() with "
        "vgswarm.viz.rerun_replay.write_rerun)"
    )


class TopView:
    """Frames of one scenario's world seen from above, ``size_px`` square, RGB uint8."""

    def __init__(self, spec: ScenarioSpec, size_px: int = 320, trail_s: float = 10.0) -> None:
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure

        self.spec = spec
        self.size_px = int(size_px)
        self.figure = Figure(figsize=(self.size_px / 100, self.size_px / 100), dpi=100)
        self.canvas = FigureCanvasAgg(self.figure)
        self.axes = self.figure.add_axes((0.1, 0.08, 0.86, 0.84))
        self._trail: deque[np.ndarray] = deque(maxlen=max(1, round(trail_s / spec.control_dt)))

    def reset(self) -> None:
        """Forget the trails (a new episode)."""
        self._trail.clear()

    def record(self, position: np.ndarray) -> None:
        """Remember the bodies' positions of this tick (captors then the target), for trails."""
        self._trail.append(np.asarray(position, dtype=float)[:, :2].copy())

    def frame(
        self,
        position: np.ndarray,
        failed: np.ndarray,
        obstacles: np.ndarray,
        time_s: float,
        sectors_covered: int,
    ) -> np.ndarray:
        """The current view as an ``(size_px, size_px, 3)`` uint8 array."""
        ax, n = self.axes, len(failed)
        xy = np.asarray(position, dtype=float)[:, :2]
        target = xy[n]
        ring = self.spec.safe_distance_m
        ax.cla()
        for x, y, radius, _height in np.asarray(obstacles, dtype=float).reshape(-1, 4):
            ax.add_patch(_circle((x, y), radius, color="0.6", fill=True))
        ax.add_patch(_circle(target, ring, color="tab:green", fill=False, linestyle="--"))
        if len(self._trail) > 1:
            trail = np.array(self._trail)  # (t, b, 2)
            for i in range(n + 1):
                color = "tab:red" if i == n else ("0.6" if failed[i] else "tab:blue")
                ax.plot(trail[:, i, 0], trail[:, i, 1], color=color, linewidth=0.6, alpha=0.6)
        alive = ~np.asarray(failed, dtype=bool)
        ax.scatter(xy[:n][alive, 0], xy[:n][alive, 1], s=14, color="tab:blue", zorder=3)
        ax.scatter(xy[:n][~alive, 0], xy[:n][~alive, 1], s=14, color="0.5", marker="x", zorder=3)
        ax.scatter([target[0]], [target[1]], s=40, color="tab:red", marker="*", zorder=4)
        # A square view around the target that holds every body and the ring.
        half = max(ring * 1.3, float(np.abs(xy - target).max()) + 2.0)
        ax.set_xlim(target[0] - half, target[0] + half)
        ax.set_ylim(target[1] - half, target[1] + half)
        ax.set_aspect("equal")
        ax.tick_params(labelsize=6)
        ax.set_title(f"t = {time_s:.1f} s, sectors {sectors_covered}/3", fontsize=8)
        self.canvas.draw()
        rgba = np.asarray(self.canvas.buffer_rgba())
        return np.ascontiguousarray(rgba[..., :3])

    def close(self) -> None:
        """Release the figure."""
        self.figure.clear()


def _circle(center, radius: float, **style):
    from matplotlib.patches import Circle

    return Circle((float(center[0]), float(center[1])), float(radius), **style)
