"""Animate a run directory (``vgswarm run`` output) as a top view: GIF, or MP4 with ffmpeg.

Each frame shows the pillars, every body's trail so far (coloured by captor, as in
``trajectory.png``), the captors coloured by their FSM state, every target, its safe ring (left
out while it shares a merged pattern) and the true V-GRN entrapping pattern of each group of
targets among the pillars. Artists are made once and
only their data change; the static background is drawn once and blitted, and the pattern is
computed in one batched call for the distinct target positions, so a frame costs a few
milliseconds.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.collections import PatchCollection
from matplotlib.lines import Line2D
from matplotlib.patches import Circle
from tqdm import tqdm

from vgswarm.atomic import ensure_writable_dir
from vgswarm.errors import ConfigError
from vgswarm.interface import Behaviour
from vgswarm.results import CONFIG, SUMMARY, TRAJECTORY, load_trajectory
from vgswarm.viz.patterns import batched_contours, group_contours
from vgswarm.viz.trajectory import STATE_COLOURS


def _load_run(run_dir: Path) -> tuple[dict[str, Any], dict[str, np.ndarray], dict[str, Any]]:
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise ConfigError(f"run directory {str(run_dir)!r} does not exist")
    missing = [name for name in (CONFIG, TRAJECTORY) if not (run_dir / name).is_file()]
    if missing:
        raise ConfigError(
            f"{str(run_dir)!r} is not a run directory: missing {', '.join(missing)} "
            "(write one with `vgswarm run --out DIR`)"
        )
    try:
        config = json.loads((run_dir / CONFIG).read_text(encoding="utf-8"))
        traj = load_trajectory(run_dir / TRAJECTORY)
    except (OSError, ValueError, KeyError) as err:
        raise ConfigError(f"cannot read the run in {str(run_dir)!r}: {err}") from None
    if not isinstance(config, dict):
        raise ConfigError(f"{str(run_dir / CONFIG)!r} does not hold a run's config (a JSON object)")
    summary_path = run_dir / SUMMARY
    try:
        text = summary_path.read_text(encoding="utf-8") if summary_path.is_file() else "{}"
        summary = json.loads(text)
    except (OSError, ValueError) as err:
        raise ConfigError(f"cannot read {str(summary_path)!r}: {err}") from None
    return config, traj, summary if isinstance(summary, dict) else {}


def pattern_contours(
    target_xy: np.ndarray, obstacles: np.ndarray, safe_distance_m: float
) -> np.ndarray:
    """True V-GRN pattern contour ``(F, R, 2)`` around each target position ``(F, 2)``."""
    return batched_contours(target_xy[:, None], obstacles, safe_distance_m)


class _GifSink:
    """Frames -> animated GIF with Pillow (it comes with matplotlib).

    matplotlib's PillowWriter redraws the whole figure for every frame (``savefig``); we blit
    instead and hand Pillow the canvas buffer. Frames share one palette taken from the first
    frame plus every state colour, so colours do not flicker and quantizing stays cheap.
    """

    def __init__(self, path: Path, fps: float, palette_rgb: np.ndarray) -> None:
        self.path, self.fps, self.frames = path, fps, []
        self.swatch = palette_rgb
        self.palette: Any = None

    def add(self, rgb: np.ndarray) -> None:
        from PIL import Image

        image = Image.fromarray(rgb)
        if self.palette is None:
            strip = np.broadcast_to(self.swatch[None], (8, *self.swatch.shape)).repeat(8, axis=1)
            sample = np.vstack([rgb, np.pad(strip, ((0, 0), (0, rgb.shape[1] - strip.shape[1]),
                                                    (0, 0)), mode="edge")])  # fmt: skip
            self.palette = Image.fromarray(sample).quantize(
                colors=255, method=Image.Quantize.MEDIANCUT
            )
        self.frames.append(image.quantize(palette=self.palette, dither=Image.Dither.NONE))

    def close(self) -> None:
        first, *rest = self.frames
        first.save(
            self.path,
            format="GIF",
            save_all=True,
            append_images=rest,
            duration=max(20, round(1000.0 / self.fps)),
            loop=0,
            optimize=False,
        )


class _Mp4Sink:
    """Frames -> H.264 MP4 through an ffmpeg process fed raw RGB on its standard input."""

    def __init__(self, path: Path, fps: float, size: tuple[int, int]) -> None:
        import subprocess

        width, height = size
        self.proc = subprocess.Popen(
            [
                _ffmpeg(), "-y", "-loglevel", "error", "-f", "rawvideo", "-pix_fmt", "rgb24",
                "-s", f"{width}x{height}", "-r", f"{fps:g}", "-i", "-",
                "-vf", "pad=ceil(iw/2)*2:ceil(ih/2)*2", "-vcodec", "libx264",
                "-pix_fmt", "yuv420p", "-f", "mp4", str(path),
            ],
            stdin=subprocess.PIPE,
            stderr=subprocess.PIPE,
        )  # fmt: skip

    def add(self, rgb: np.ndarray) -> None:
        self.proc.stdin.write(np.ascontiguousarray(rgb).tobytes())

    def close(self) -> None:
        _, err = self.proc.communicate()
        if self.proc.returncode != 0:
            raise ConfigError(f"ffmpeg failed: {err.decode(errors='replace').strip()[:300]}")


def _ffmpeg() -> str:
    """The ffmpeg binary matplotlib is configured with, if it exists."""
    import shutil

    found = shutil.which(matplotlib.rcParams["animation.ffmpeg_path"])
    if found is None:
        raise ConfigError(
            "writing MP4 needs ffmpeg on PATH (e.g. `apt-get install ffmpeg`); "
            "or write a GIF (--out FILE.gif)"
        )
    return found


def _check_format(out: Path) -> str:
    suffix = out.suffix.lower()
    if suffix not in (".gif", ".mp4"):
        raise ConfigError(f"unknown animation format {suffix or '(none)'!r}; use .gif or .mp4")
    if suffix == ".mp4":
        _ffmpeg()
    return suffix


def animate_run(
    run_dir: Path,
    out: Path | None = None,
    *,
    fps: float = 10.0,
    every: int | None = None,
    dpi: int = 90,
    progress: bool = False,
) -> Path:
    """Render the episode in ``run_dir`` to ``out`` (default ``run_dir/animation.gif``).

    ``every``: draw every K-th control tick (default: real-time playback at ``fps``, i.e.
    ``round(control_hz / fps)``). The last tick is always drawn. ``progress``: a progress bar
    of the frames on stderr. Missing folders of ``out`` are created. Returns the written path.
    """
    if not np.isfinite(fps) or fps <= 0:
        raise ConfigError(f"fps must be positive, got {fps}")
    if every is not None and every < 1:
        raise ConfigError(f"every must be at least 1, got {every}")
    run_dir = Path(run_dir)
    out = Path(out) if out is not None else run_dir / "animation.gif"
    suffix = _check_format(out)
    # the run first: with the default output inside it, a missing run is the error to report
    config, traj, summary = _load_run(run_dir)
    if out.is_dir():
        raise ConfigError(f"output {str(out)!r} is a folder; give a .gif or .mp4 file name")
    ensure_writable_dir(out.parent)

    scenario = config.get("scenario", {})
    safe = float(scenario.get("safe_distance_m", 3.0))
    control_hz = float(scenario.get("control_hz", 20.0))
    every = every or max(1, round(control_hz / fps))
    obstacles = np.asarray(config.get("resolved_obstacles") or np.zeros((0, 4)), float)
    obstacles = obstacles.reshape(-1, 4)
    pos = traj["position"]  # (T, b, 3)
    time_s = traj["time_s"][:, 0]
    kind = traj["kind"][0]
    captors = np.flatnonzero(kind == "captor")
    targets = np.flatnonzero(kind == "target")
    if len(targets) == 0:
        raise ConfigError(f"the trajectory in {str(run_dir)!r} has no target")
    state = traj["state"][:, captors].astype(int)
    frames = np.unique(np.append(np.arange(0, len(time_s), every), len(time_s) - 1))
    groups, contours = group_contours(pos[frames][:, targets, :2], obstacles, safe)

    # Square view over everything that moves, with a margin for the ring and the pattern.
    xy = pos[..., :2].reshape(-1, 2)
    centre = (xy.min(axis=0) + xy.max(axis=0)) / 2
    half = max(float(np.ptp(xy, axis=0).max()) / 2, safe) + 3.0
    lo, hi = centre - half, centre + half

    fig, ax = plt.subplots(figsize=(6.4, 6.4), dpi=dpi)
    inside = (np.abs(obstacles[:, :2] - centre) <= half + obstacles[:, 2:3]).all(axis=1)
    ax.add_collection(
        PatchCollection(
            [Circle((x, y), r) for x, y, r, _h in obstacles[inside]],
            facecolor="#555555",
            edgecolor="none",
            zorder=2,
        )
    )
    pattern_lines = [
        ax.plot([], [], color="#27ae60", lw=1.6, zorder=3, label="V-GRN pattern")[0]
        for _ in targets
    ]
    rings = [
        Circle((0, 0), safe, fill=False, ls="--", lw=1.0, color="#c0392b", zorder=3,
               label=f"ring r = {safe:g} m")
        for _ in targets
    ]  # fmt: skip
    for ring in rings:
        ax.add_patch(ring)
    ident = plt.get_cmap("tab10")(np.arange(len(captors)) % 10)
    trails = [
        ax.plot([], [], lw=1.1, color=ident[i], alpha=0.8, zorder=4)[0] for i in range(len(captors))
    ]
    target_trails = [ax.plot([], [], color="#c0392b", lw=1.8, zorder=4)[0] for _ in targets]
    (target_dot,) = ax.plot([], [], "*", ms=15, color="#c0392b", mec="black", zorder=7)
    palette = np.array([matplotlib.colors.to_rgba(STATE_COLOURS[b]) for b in Behaviour])
    dots = ax.scatter(
        pos[0, captors, 0], pos[0, captors, 1], s=70, c=palette[state[0]],
        edgecolors="black", linewidths=1.0, zorder=6,
    )  # fmt: skip
    label = ax.text(
        0.02, 0.98, "", transform=ax.transAxes, va="top", fontsize=9, family="monospace",
        bbox={"boxstyle": "round", "fc": "white", "alpha": 0.85},
    )  # fmt: skip
    handles = [
        Line2D([], [], marker="o", ls="", mfc=STATE_COLOURS[b], mec="none", label=b.name.lower())
        for b in Behaviour
        if b != Behaviour.INIT
    ]
    ax.legend(
        handles=[pattern_lines[0], rings[0], *handles],
        loc="upper right",
        fontsize=7,
        framealpha=0.85,
    )
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_aspect("equal")
    ax.grid(alpha=0.3)
    ax.set_xlabel("x east (m)")
    ax.set_ylabel("y north (m)")
    ax.set_title(
        f"{scenario.get('name', '?')} | {config.get('controller', '?')} + "
        f"{config.get('perception', '?')} | seed {config.get('seed', '?')}",
        fontsize=10,
    )
    fig.tight_layout()
    success = summary.get("success_time_s")
    pattern_success = summary.get("pattern_success_time_s")
    names = [b.name.lower() for b in Behaviour]

    dynamic = [*pattern_lines, *rings, *trails, *target_trails, dots, target_dot, label]
    for artist in dynamic:
        artist.set_animated(True)  # left out of the background, drawn per frame
    canvas = fig.canvas
    canvas.draw()
    background = canvas.copy_from_bbox(fig.bbox)
    width, height = canvas.get_width_height()
    sink_palette = np.vstack([palette[:, :3], [[0.753, 0.224, 0.169], [0, 0, 0], [1, 1, 1]]])
    sink_palette = np.vstack([sink_palette, ident[:, :3]])

    # Written under a temporary name (same suffix: ffmpeg picks the container from it), then
    # renamed: an interrupted render leaves no half file under the final name.
    tmp = out.with_name(f".{out.stem}.partial{out.suffix}")
    sink: _GifSink | _Mp4Sink
    if suffix == ".gif":
        sink = _GifSink(tmp, fps, (sink_palette * 255).round().astype(np.uint8))
    else:
        sink = _Mp4Sink(tmp, fps, (width, height))
    bar = tqdm(
        total=len(frames), disable=not progress, unit="frame", desc="animate", leave=False,
        dynamic_ncols=True,
    )  # fmt: skip
    try:
        for f, k in enumerate(frames):
            for i, c in enumerate(captors):
                trails[i].set_data(pos[: k + 1, c, 0], pos[: k + 1, c, 1])
            shared = np.bincount(groups[f], minlength=len(targets))[groups[f]] > 1
            for j, t in enumerate(targets):
                target_trails[j].set_data(pos[: k + 1, t, 0], pos[: k + 1, t, 1])
                rings[j].set_center(pos[k, t, :2])
                rings[j].set_visible(not shared[j])  # a merged target's ring has no meaning
                # one line per group: drawn by its lowest-numbered target
                loop = np.vstack([contours[f, j], contours[f, j][:1]])
                pattern_lines[j].set_data(*(loop.T if groups[f, j] == j else ([], [])))
            target_dot.set_data(pos[k, targets, 0], pos[k, targets, 1])
            dots.set_offsets(pos[k, captors, :2])
            dots.set_facecolors(palette[state[k]])
            counts = np.bincount(state[k], minlength=len(names))
            text = f"t = {time_s[k]:5.2f} s\n" + " ".join(
                f"{names[s][:4]}:{counts[s]}" for s in np.flatnonzero(counts)
            )
            # both criteria: in lanes the pattern (an ellipse) is met while the ring never is
            if success is not None and time_s[k] >= success - 1e-9:
                text += f"\nring: entrapped at {success:.2f} s"
            if pattern_success is not None and time_s[k] >= pattern_success - 1e-9:
                text += f"\npattern: entrapped at {pattern_success:.2f} s"
            label.set_text(text)
            canvas.restore_region(background)
            for artist in sorted(dynamic, key=lambda a: a.get_zorder()):
                ax.draw_artist(artist)
            sink.add(np.asarray(canvas.buffer_rgba())[..., :3].copy())
            bar.update(1)
        sink.close()
        os.replace(tmp, out)
    finally:
        bar.close()
        plt.close(fig)
        tmp.unlink(missing_ok=True)
    return out
