"""The suite report's figures, drawn from the figure episodes' run directories.

Each figure reads ``trajectory.parquet`` and ``config.json`` of a run written by
:func:`vgswarm.results.write_run`, so the pictures can be redrawn without simulating again.
Figures are PNGs at 90 dpi, kept small (well under 300 KB each).
"""

from __future__ import annotations

import itertools
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.lines import Line2D
from matplotlib.patches import Circle, Patch

from vgswarm import metrics
from vgswarm.interface import Behaviour
from vgswarm.viz.trajectory import STATE_COLOURS

# The scenarios of the paper's figures (Fig. 10-12) and of the extra panels, in report order.
DYNAMIC = "dynamic_target"
OBSTACLE_SCENARIOS: tuple[str, ...] = ("parallel_lanes", "conical_lanes", "random_obstacles")
SWARM = "swarm10"
FAULTS = "faults"
FIGURE_SCENARIOS: tuple[str, ...] = (DYNAMIC, *OBSTACLE_SCENARIOS, SWARM, FAULTS)
TIMELINE_SCENARIOS: tuple[str, ...] = (DYNAMIC, "parallel_lanes", FAULTS)

DPI = 90
_CMAP = "tab10"


@dataclass(frozen=True)
class RunData:
    """One episode, read back from its run directory."""

    name: str
    seed: int
    spec: dict[str, Any]
    obstacles: np.ndarray  # (k, 4)
    time_s: np.ndarray  # (T,)
    position: np.ndarray  # (T, b, 3)
    velocity: np.ndarray  # (T, b, 3)
    state: np.ndarray  # (T, n) Behaviour codes
    failed: np.ndarray  # (T, n)
    n: int

    @property
    def target(self) -> np.ndarray:
        """The first (or only) target's positions (T, 3)."""
        return self.position[:, self.n]

    @property
    def targets(self) -> np.ndarray:
        """Every target's positions (T, m, 3)."""
        return self.position[:, self.n :]

    @property
    def safe(self) -> float:
        return float(self.spec["safe_distance_m"])

    def distances(self) -> np.ndarray:
        """Horizontal captor-to-target distance (T, n)."""
        return np.linalg.norm(self.position[:, : self.n, :2] - self.target[:, None, :2], axis=-1)

    def entrapment_error(self) -> np.ndarray:
        return metrics.entrapment_error(
            self.position[:, : self.n], self.target, ~self.failed, self.safe
        )

    def paper_success(self) -> np.ndarray:
        """Per tick: the paper's three-sector criterion holds."""
        spec = self.spec
        ok, bearing = metrics.ring_qualified(
            self.position[:, : self.n],
            self.velocity[:, : self.n],
            self.target,
            self.velocity[:, self.n],
            ~self.failed,
            self.safe,
            spec["ring_tolerance_m"],
            spec["stop_speed_mps"],
        )
        return metrics.sector_success(ok, bearing, np.deg2rad(spec["sector_offset_deg"]))


def load_run(run_dir: Path) -> RunData:
    from vgswarm.results import CONFIG, TRAJECTORY, load_trajectory

    run_dir = Path(run_dir)
    config = json.loads((run_dir / CONFIG).read_text(encoding="utf-8"))
    traj = load_trajectory(run_dir / TRAJECTORY)
    n = int((traj["kind"][0] == "captor").sum())
    obstacles = np.asarray(config.get("resolved_obstacles") or [], float).reshape(-1, 4)
    return RunData(
        name=config["scenario"]["name"],
        seed=int(config["seed"]),
        spec=config["scenario"],
        obstacles=obstacles,
        time_s=traj["time_s"][:, 0].astype(float),
        position=traj["position"],
        velocity=traj["velocity"],
        state=traj["state"][:, :n].astype(int),
        failed=traj["failed"][:, :n].astype(bool),
        n=n,
    )


def _colour(i: int):
    return plt.get_cmap(_CMAP)(i % 10)


def _pillars(ax, obstacles: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> None:
    for x, y, r, _h in obstacles:
        if lo[0] - r <= x <= hi[0] + r and lo[1] - r <= y <= hi[1] + r:
            ax.add_patch(Circle((x, y), r, color="#555555", zorder=2))


def _state_legend(ax, loc: str = "upper right", extra: list | None = None) -> None:
    handles = [Patch(color=STATE_COLOURS[s], label=s.name.lower()) for s in Behaviour]
    ax.legend(handles=handles + (extra or []), loc=loc, fontsize=7, ncol=2)


def _top_view(ax, run: RunData, title: str, pad: float = 3.0) -> None:
    """Paths, start (o), final formation coloured by state, failed captors (x), the ring of
    every target (the merged pattern, instead, of targets that share one)."""
    n = run.n
    pos = run.position
    xy = pos[..., :2].reshape(-1, 2)
    lo, hi = xy.min(axis=0) - pad, xy.max(axis=0) + pad
    _pillars(ax, run.obstacles, lo, hi)
    targets = run.targets
    shared = np.zeros(targets.shape[1], dtype=bool)
    if targets.shape[1] > 1:
        from vgswarm.viz.patterns import group_contours

        groups, contours = group_contours(targets[-1:, :, :2], run.obstacles, run.safe)
        shared = np.bincount(groups[0], minlength=len(shared))[groups[0]] > 1
        for j in np.flatnonzero(shared & (groups[0] == np.arange(len(shared)))):
            loop = np.vstack([contours[0, j], contours[0, j][:1]])
            ax.plot(loop[:, 0], loop[:, 1], ls=":", lw=1.2, color="#c0392b", zorder=3)
    for j in range(targets.shape[1]):
        target = targets[:, j]
        ax.plot(target[:, 0], target[:, 1], color="black", lw=1.2, ls="--", zorder=3)
        if not shared[j]:
            ax.add_patch(
                Circle(
                    target[-1, :2], run.safe, fill=False, ls=":", lw=1.2, color="#c0392b",
                    zorder=3,
                )
            )  # fmt: skip
    for i in range(n):
        c = _colour(i)
        ax.plot(pos[:, i, 0], pos[:, i, 1], lw=1.1, color=c, alpha=0.8, zorder=4)
        ax.plot(*pos[0, i, :2], "o", ms=4, mfc="white", mec=c, zorder=5)
        if run.failed[-1, i]:
            ax.plot(*pos[-1, i, :2], "x", ms=9, mew=2.2, color="#c0392b", zorder=6)
        else:
            state = Behaviour(int(run.state[-1, i]))
            ax.plot(*pos[-1, i, :2], "o", ms=7, color=STATE_COLOURS[state], mec="black", zorder=6)
    for j in range(targets.shape[1]):
        ax.plot(*targets[-1, j, :2], "*", ms=15, color="#ff4757", mec="black", zorder=7)
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(title, fontsize=10)
    ax.grid(alpha=0.25)


def _save(fig, path: Path) -> Path:
    fig.savefig(path, format="png", dpi=DPI)
    plt.close(fig)
    return path


def fig_dynamic(run: RunData, path: Path) -> Path:
    """Fig. 10: paths with formation snapshots, and distance to the target over time."""
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(11.0, 4.8), gridspec_kw={"width_ratios": [1, 1.3]})
    n = run.n
    pos, target, t = run.position, run.target, run.time_s
    xy = pos[..., :2].reshape(-1, 2)
    lo, hi = xy.min(axis=0) - 3.0, xy.max(axis=0) + 3.0
    for i in range(n):
        ax.plot(pos[:, i, 0], pos[:, i, 1], lw=0.9, color=_colour(i), alpha=0.55)
    ax.plot(target[:, 0], target[:, 1], color="black", lw=1.4, ls="--", label="target path")
    quantiles = [0.2, 0.45, 0.62, 1.0]  # dynamic_target: hovering, drifting, escaping, the end
    picks = np.unique(np.searchsorted(t, np.quantile(t, quantiles)).clip(0, len(t) - 1))
    shades = plt.get_cmap("Greys")(np.linspace(0.45, 0.95, len(picks)))
    labels: dict[int, list[str]] = {}  # snapshots where the target stood still share a label
    for k in picks:
        same = [j for j in labels if np.linalg.norm(target[j, :2] - target[k, :2]) < 1.0]
        labels.setdefault(same[0] if same else int(k), []).append(f"{t[k]:.0f}")
    for j, texts in labels.items():
        ax.annotate(
            ", ".join(texts) + " s", target[j, :2] + [run.safe + 0.4, 0.0], fontsize=8,
            color="#333333",
        )  # fmt: skip
    for k, shade in zip(picks, shades, strict=True):
        ax.add_patch(Circle(target[k, :2], run.safe, fill=False, ls=":", color=shade, lw=1.2))
        ax.plot(*target[k, :2], "*", ms=12, color="#ff4757", mec="black", zorder=6)
        for i in range(n):
            state = Behaviour(int(run.state[k, i]))
            ax.plot(*pos[k, i, :2], "o", ms=6, color=STATE_COLOURS[state], mec="black", zorder=6)
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_aspect("equal")
    ax.set_title(f"{run.name}: paths and formation snapshots (seed {run.seed})", fontsize=10)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.grid(alpha=0.25)
    ax.legend(loc="lower left", fontsize=7)

    dist = run.distances()
    for i in range(n):
        bx.plot(t, dist[:, i], lw=1.1, color=_colour(i), label=f"captor {i}")
    tol = float(run.spec["ring_tolerance_m"])
    bx.axhspan(run.safe - tol, run.safe + tol, color="#27ae60", alpha=0.15, label="ring ± tol")
    speed = np.linalg.norm(run.velocity[:, n, :2], axis=1)
    cx = bx.twinx()
    cx.plot(t, speed, color="black", lw=1.0, ls=":")
    cx.set_ylabel("target speed (m/s), dotted")
    bx.set_xlabel("time (s)")
    bx.set_ylabel("distance to target (m)")
    bx.set_title("captor distance to the target", fontsize=10)
    bx.grid(alpha=0.3)
    bx.legend(loc="upper right", fontsize=7)
    fig.tight_layout()
    return _save(fig, path)


def _shade(ax, t: np.ndarray, mask: np.ndarray, **kw) -> None:
    """Shade the time spans where ``mask`` holds."""
    if not mask.any():
        return
    edges = np.flatnonzero(np.diff(np.r_[0, mask.astype(int), 0]))
    dt = float(np.median(np.diff(t))) if len(t) > 1 else 0.05
    for a, b in zip(edges[::2], edges[1::2], strict=True):
        ax.axvspan(t[a], t[min(b, len(t)) - 1] + dt, **kw)


def fig_entrapment_error(main: RunData, others: list[RunData], path: Path) -> Path:
    """Fig. 11: eq. 11 per tick for the dynamic target, and for every figure episode."""
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(11.0, 4.0))
    t = main.time_s
    ax.plot(t, main.entrapment_error(), color="#2e86de", lw=1.6, label="eq. 11 error")
    _shade(ax, t, main.paper_success(), color="#27ae60", alpha=0.2, lw=0)
    ax.plot([], [], color="#27ae60", alpha=0.4, lw=6, label="paper criterion holds")
    cx = ax.twinx()
    cx.plot(t, np.linalg.norm(main.velocity[:, main.n, :2], axis=1), color="black", ls=":", lw=1)
    cx.set_ylabel("target speed (m/s), dotted")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("average entrapment error (m)")
    ax.set_title(f"{main.name}: entrapment error (seed {main.seed})", fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(loc="upper right", fontsize=7)
    for k, run in enumerate([main, *others]):
        bx.plot(run.time_s, run.entrapment_error(), lw=1.1, color=_colour(k), label=run.name)
    bx.set_yscale("log")
    bx.set_xlabel("time (s)")
    bx.set_ylabel("eq. 11 error (m, log)")
    bx.set_title("entrapment error in every figure episode", fontsize=10)
    bx.grid(alpha=0.3, which="both")
    bx.legend(loc="upper right", fontsize=7)
    fig.tight_layout()
    return _save(fig, path)


def fig_obstacles(runs: list[RunData], path: Path, trail_s: float = 6.0) -> Path:
    """Fig. 12: field and true pattern at the target's final position, captors on top."""
    from vgswarm.grn.pattern import pattern_params_for
    from vgswarm.viz.field import plot_field

    fig, axes = plt.subplots(1, len(runs), figsize=(4.3 * len(runs), 4.6), squeeze=False)
    for ax, run in zip(axes[0], runs, strict=True):
        target = run.target[-1, :2]
        res = plot_field(
            ax,
            target,
            run.obstacles,
            pattern_params=pattern_params_for(run.safe),
            half_width=8.0,
            resolution=121,
        )
        t = run.time_s
        recent = t >= t[-1] - trail_s
        for i in range(run.n):
            p = run.position[recent, i, :2]
            ax.plot(p[:, 0], p[:, 1], color="white", lw=0.9, alpha=0.9, zorder=5)
            state = Behaviour(int(run.state[-1, i]))
            ax.plot(*p[-1], "o", ms=7, color=STATE_COLOURS[state], mec="black", zorder=6)
        ax.set_title(
            f"{run.name} (t = {t[-1]:.0f} s)\npattern {res['x_extent_m']:.1f} x "
            f"{res['y_extent_m']:.1f} m",
            fontsize=9,
        )
        ax.tick_params(labelsize=7)
    fig.tight_layout()
    return _save(fig, path)


def fig_timelines(runs: list[RunData], path: Path) -> Path:
    """One panel per run: a bar per captor, coloured by its FSM state at every tick."""
    heights = [max(r.n, 2) for r in runs]
    fig, axes = plt.subplots(
        len(runs), 1, figsize=(10.0, 0.26 * sum(heights) + 0.9 * len(runs) + 0.4),
        gridspec_kw={"height_ratios": heights}, squeeze=False,
    )  # fmt: skip
    for ax, run in zip(axes[:, 0], runs, strict=True):
        t = run.time_s
        dt = float(np.median(np.diff(t))) if len(t) > 1 else 0.05
        for i in range(run.n):
            s = run.state[:, i]
            edges = np.r_[0, np.flatnonzero(np.diff(s)) + 1, len(s)]
            for a, b in itertools.pairwise(edges):
                state = Behaviour(int(s[a]))
                ax.broken_barh([(t[a], t[b - 1] - t[a] + dt)], (i - 0.4, 0.8),
                               color=STATE_COLOURS[state], lw=0)  # fmt: skip
        success = run.paper_success()
        if success.any():
            ax.axvline(t[np.argmax(success)], color="black", lw=1.0, ls="--")
        ax.set_yticks(range(run.n))
        ax.set_yticklabels([f"c{i}" for i in range(run.n)], fontsize=7)
        ax.set_ylim(-0.6, run.n - 0.4)
        ax.set_xlim(t[0], t[-1] + dt)
        ax.set_title(f"{run.name} (seed {run.seed}); dashed: first success", fontsize=9)
        ax.tick_params(axis="x", labelsize=8)
    axes[-1, 0].set_xlabel("time (s)")
    handles = [Patch(color=STATE_COLOURS[s], label=s.name.lower()) for s in Behaviour]
    fig.legend(handles=handles, loc="upper center", ncol=len(handles), fontsize=8)
    fig.tight_layout(rect=(0.0, 0.0, 1.0, 0.97 - 0.1 / len(runs)))
    return _save(fig, path)


def fig_swarm(run: RunData, path: Path) -> Path:
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(11.0, 4.8), gridspec_kw={"width_ratios": [1, 1.2]})
    _top_view(ax, run, f"{run.name}: {run.n} captors (seed {run.seed})")
    _state_legend(ax, loc="lower left")
    dist = run.distances()
    for i in range(run.n):
        bx.plot(run.time_s, dist[:, i], lw=1.0, color=_colour(i))
    tol = float(run.spec["ring_tolerance_m"])
    bx.axhspan(run.safe - tol, run.safe + tol, color="#27ae60", alpha=0.15)
    success = run.paper_success()
    if success.any():
        bx.axvline(run.time_s[np.argmax(success)], color="black", ls="--", lw=1.0,
                   label="first success")  # fmt: skip
        bx.legend(loc="upper right", fontsize=7)
    bx.set_xlabel("time (s)")
    bx.set_ylabel("distance to target (m)")
    bx.set_title("distance to the target; green: ring ± tolerance", fontsize=10)
    bx.grid(alpha=0.3)
    fig.tight_layout()
    return _save(fig, path)


def fig_faults(run: RunData, path: Path) -> Path:
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(11.0, 4.8), gridspec_kw={"width_ratios": [1, 1.2]})
    _top_view(ax, run, f"{run.name}: {run.n} captors, failures marked x (seed {run.seed})")
    failed = Line2D([], [], marker="x", ls="", color="#c0392b", mew=2, label="failed here")
    _state_legend(ax, loc="lower left", extra=[failed])
    dist = run.distances()
    t = run.time_s
    for i in range(run.n):
        failed = run.failed[:, i]
        label = f"c{i}" + (" (failed)" if failed[-1] else "")
        bx.plot(t, dist[:, i], lw=1.0, color=_colour(i), ls=":" if failed[-1] else "-",
                label=label)  # fmt: skip
    for fault in run.spec.get("faults", []):
        bx.axvline(float(fault["time_s"]), color="#c0392b", ls="--", lw=1.0)
    bx.plot(t, run.entrapment_error(), color="black", lw=1.6, label="eq. 11 (working)")
    tol = float(run.spec["ring_tolerance_m"])
    bx.axhspan(run.safe - tol, run.safe + tol, color="#27ae60", alpha=0.15)
    bx.set_xlabel("time (s)")
    bx.set_ylabel("distance to target (m)")
    bx.set_title("distance to the target; dashed red: faults", fontsize=10)
    bx.grid(alpha=0.3)
    bx.legend(loc="upper right", fontsize=7, ncol=2)
    fig.tight_layout()
    return _save(fig, path)


def draw_suite_figures(episode_dirs: dict[str, Path], fig_dir: Path) -> dict[str, Path]:
    """Every figure whose episodes exist; keys in report order (see suite._CAPTIONS)."""
    from vgswarm.atomic import ensure_writable_dir

    fig_dir = ensure_writable_dir(Path(fig_dir))
    runs = {name: load_run(d) for name, d in episode_dirs.items()}
    out: dict[str, Path] = {}
    if DYNAMIC in runs:
        out["fig10"] = fig_dynamic(runs[DYNAMIC], fig_dir / "fig10_dynamic_target.png")
        others = [r for k, r in runs.items() if k != DYNAMIC]
        out["fig11"] = fig_entrapment_error(
            runs[DYNAMIC], others, fig_dir / "fig11_entrapment_error.png"
        )
    obstacle_runs = [runs[s] for s in OBSTACLE_SCENARIOS if s in runs]
    if obstacle_runs:
        out["fig12"] = fig_obstacles(obstacle_runs, fig_dir / "fig12_obstacle_fields.png")
    timeline_runs = [runs[s] for s in TIMELINE_SCENARIOS if s in runs] or list(runs.values())[:3]
    if timeline_runs:
        out["fsm"] = fig_timelines(timeline_runs, fig_dir / "fsm_timelines.png")
    if SWARM in runs:
        out["swarm10"] = fig_swarm(runs[SWARM], fig_dir / "swarm10.png")
    if FAULTS in runs:
        out["faults"] = fig_faults(runs[FAULTS], fig_dir / "faults.png")
    if set(out) <= {"fsm"}:  # none of the paper's figure scenarios: a top view of each episode
        overview = {}
        for name, run in runs.items():
            fig, ax = plt.subplots(figsize=(5.5, 5.0))
            _top_view(ax, run, f"{name} (seed {run.seed})")
            _state_legend(ax, loc="lower left")
            fig.tight_layout()
            overview[f"overview_{name}"] = _save(fig, fig_dir / f"overview_{name}.png")
        out = {**overview, **out}
    return out


__all__ = ["RunData", "draw_suite_figures", "load_run"]
