"""Benchmarks: print one JSON line per figure ``{"name", "value", "unit", ...}``.

    python benchmarks/run.py [--quick] [--only NAME ...]

Single-core figures pin BLAS/OpenMP threads to 1 before NumPy loads (on a 2-core machine,
oversubscribed threads can make a library look 100x slower); the load average is recorded with
every figure so that a busy machine shows in the numbers. Not part of the test suite.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import json  # noqa: E402
import platform  # noqa: E402
import statistics  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from collections.abc import Callable  # noqa: E402

import numpy as np  # noqa: E402

from vgswarm.registry import SENSORS, make_controller, make_sensor  # noqa: E402
from vgswarm.sim.engine import run_episode  # noqa: E402
from vgswarm.sim.scenarios import apply_overrides, builtin_scenario  # noqa: E402

BENCHMARKS: dict[str, Callable[[bool], list[dict]]] = {}


def benchmark(fn: Callable[[bool], list[dict]]) -> Callable[[bool], list[dict]]:
    BENCHMARKS[fn.__name__] = fn
    return fn


def _perception() -> str:
    return "vision" if "vision" in SENSORS else "oracle"


class _TimedSensor:
    """Sensor wrapper: wall time in ``sense`` and the objects each drone sees on average."""

    def __init__(self, inner) -> None:
        self.inner, self.name = inner, inner.name
        self.seconds, self.seen, self.calls = 0.0, 0.0, 0

    def reset(self, n_captors, rng) -> None:
        self.inner.reset(n_captors, rng)

    def sense(self, world, own_velocity_body, yaw_rate, dt, altitude=None, attitude=None):
        t0 = time.perf_counter()
        p = self.inner.sense(world, own_velocity_body, yaw_rate, dt, altitude, attitude)
        self.seconds += time.perf_counter() - t0
        seen = p.target_mask.sum(1) + p.neighbour_mask.sum(1) + p.obstacle_mask.sum(1)
        self.seen += float(seen.mean())
        self.calls += 1
        return p


class _TimedController:
    def __init__(self, inner) -> None:
        self.inner, self.name, self.seconds = inner, inner.name, 0.0

    def reset(self, n_drones, mission, rng) -> None:
        self.inner.reset(n_drones, mission, rng)

    def act(self, perception, active):
        t0 = time.perf_counter()
        cmd = self.inner.act(perception, active)
        self.seconds += time.perf_counter() - t0
        return cmd


def _rtf(spec, perception: str, repeats: int, threads: int = 1) -> dict:
    """Median real-time factor over ``repeats`` runs, and the cost per drone-tick by stage
    (wall time: with ``threads`` > 1, a drone-tick costs the machine up to that many times
    more core time)."""
    # JIT compilation (or loading it from the cache) is start-up, not the figure
    warm = apply_overrides(spec, {"duration_s": 0.5})
    run_episode(warm, 0, make_controller("vgrn"), make_sensor(perception, warm))
    rows = []
    for seed in range(repeats):
        sensor = _TimedSensor(make_sensor(perception, spec, threads=threads))
        controller = _TimedController(make_controller("vgrn", threads))
        t0 = time.perf_counter()
        ep = run_episode(spec, seed, controller, sensor)
        wall = time.perf_counter() - t0
        drone_ticks = (len(ep.time_s) - 1) * spec.captors
        rows.append(
            {
                "rtf": ep.time_s[-1] / wall,
                "us_per_drone_tick": 1e6 * wall / drone_ticks,
                "perception_us": 1e6 * sensor.seconds / drone_ticks,
                "controller_us": 1e6 * controller.seconds / drone_ticks,
                "simulator_us": 1e6 * (wall - sensor.seconds - controller.seconds) / drone_ticks,
                "objects_seen": sensor.seen / max(sensor.calls, 1),
            }
        )
    best = sorted(rows, key=lambda r: r["rtf"])[len(rows) // 2]  # the median run
    return {k: round(v, 2 if k == "rtf" else 1) for k, v in best.items()}


@benchmark
def realtime(quick: bool) -> list[dict]:
    """Real-time factor of the full pipeline at 20 Hz, one core, as the swarm grows; for 30 and
    100 captors also on two cores (``_2threads``: ``--threads 2``). ``rtf_open_4`` is the
    ideal world (point vehicles, level cameras); ``rtf_open_4_airsim`` the default realism
    (quadrotors flown at 500 Hz inside, tilted cameras, own-state noise)."""
    out = []
    perception = _perception()
    duration = 10.0 if quick else 20.0
    runs = [("rtf_open_4", perception, "ideal"), ("rtf_open_4_airsim", perception, "airsim"),
            ("rtf_open_4_oracle", "oracle", "ideal")]  # fmt: skip
    for name, sensor_name, realism in runs:
        spec = apply_overrides(builtin_scenario("open"),
                               {"duration_s": duration, "realism": realism})  # fmt: skip
        r = _rtf(spec, sensor_name, 1 if quick else 3)
        out.append({"name": name, "value": r.pop("rtf"), "unit": "x real time",
                    "perception": sensor_name, "realism": realism, **r})  # fmt: skip
    for n in (10, 30, 100):
        # The ring must fit the swarm: about 1.5 m of arc per captor.
        safe = max(4.0, 1.5 * n / (2 * np.pi))
        spec = apply_overrides(
            builtin_scenario("swarm10"),
            {
                "captors": n,
                "safe_distance_m": safe,
                "d0": safe + 8.0,
                # 100 captors 1 m apart need the whole circle to start from
                "start_spread_deg": 180.0 if n <= 30 else 360.0,
                "duration_s": (2.0 if n >= 100 else 5.0) if quick else 10.0,
            },
        )
        r = _rtf(spec, perception, 1)
        out.append({"name": f"rtf_captors_{n}", "value": r.pop("rtf"), "unit": "x real time",
                    "perception": perception, **r})  # fmt: skip
        if n >= 16 and (os.cpu_count() or 1) >= 2:
            # --threads 2: the drones' rows shared between two cores (blocks of >= 8 drones)
            r = _rtf(spec, perception, 1, threads=2)
            out.append({"name": f"rtf_captors_{n}_2threads", "value": r.pop("rtf"),
                        "unit": "x real time", "perception": perception, "threads": 2,
                        **r})  # fmt: skip
    return out


# One process per swarm size: its peak RSS is that size's alone.
_SCALING_CHILD = """
import json, resource, sys, time
import numpy as np
from vgswarm.registry import make_controller, make_sensor
from vgswarm.results import summarize
from vgswarm.sim.engine import run_episode
from vgswarm.sim.scenarios import apply_overrides, builtin_scenario
n, perception = int(sys.argv[1]), sys.argv[2]
def spec(duration):
    arc = n / (2 * np.pi)  # the ring grows with the swarm: each drone sees about as many others
    return apply_overrides(builtin_scenario("swarm10"), {
        "captors": n, "safe_distance_m": 1.5 * arc, "d0": 3.5 * arc,
        "start_spread_deg": 360.0, "duration_s": duration})
def wall(duration):
    s = spec(duration)
    t0 = time.perf_counter()
    ep = run_episode(s, 0, make_controller("vgrn"), make_sensor(perception, s))
    wall = time.perf_counter() - t0
    summarize(ep)  # the whole-episode metrics count towards the peak memory
    return wall, len(ep.time_s) - 1
run_episode(spec(0.1), 0, make_controller("vgrn"), make_sensor(perception, spec(0.1)))
(short, t_short), (long, t_long) = wall(1.0), wall(4.0)
us = 1e6 * (long - short) / ((t_long - t_short) * n)
print(json.dumps({"us_per_drone_tick": round(us, 1), "rtf": round(4.0 / long, 2),
                  "peak_rss_mb": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024)}))
"""


@benchmark
def scaling(quick: bool) -> list[dict]:
    """Marginal cost per drone-tick (a 4 s run minus a 1 s run) and peak memory (both runs and
    their summaries) as the swarm grows on a ring with 3.5 m of arc a captor, so that each drone
    sees about as many others (one core, one process per size)."""
    out = []
    for n in (100, 300) if quick else (100, 300, 1000):
        done = subprocess.run(
            [sys.executable, "-c", _SCALING_CHILD, str(n), _perception()],
            check=True, capture_output=True, text=True,
        )  # fmt: skip
        row = json.loads(done.stdout.strip().splitlines()[-1])
        out.append({"name": f"scaling_captors_{n}", "value": row.pop("us_per_drone_tick"),
                    "unit": "us per drone-tick (marginal)", **row})  # fmt: skip
    return out


@benchmark
def jit(quick: bool) -> list[dict]:
    """Start-up: a one-tick episode in a fresh process, with Numba's cache empty (compiling
    every kernel) and then filled (loading them)."""
    code = (
        "from vgswarm.registry import make_controller, make_sensor;"
        "from vgswarm.sim.engine import run_episode;"
        "from vgswarm.sim.scenarios import apply_overrides, builtin_scenario;"
        "s = apply_overrides(builtin_scenario('open'), {'duration_s': 0.05});"
        f"run_episode(s, 0, make_controller('vgrn'), make_sensor({_perception()!r}, s))"
    )
    out = []
    with tempfile.TemporaryDirectory() as cache:
        env = {**os.environ, "NUMBA_CACHE_DIR": cache}
        for name in ("jit_cold_s", "jit_cached_s"):
            t0 = time.perf_counter()
            subprocess.run([sys.executable, "-c", code], check=True, env=env)
            wall = time.perf_counter() - t0
            out.append({"name": name, "value": round(wall, 2),
                        "unit": "s wall (python start-up, imports, one tick)"})  # fmt: skip
    return out


@benchmark
def field(quick: bool) -> list[dict]:
    """Closed-form field against the grid reference that reaches the same accuracy."""
    from vgswarm.grn.field import FieldParams, evaluate_field, solve_grid_steady_state
    from vgswarm.grn.motion import SamplingParams, sample_points

    params = FieldParams()
    target = np.array([[0.0, 0.0]])
    obstacles = np.array([[4.0, 1.0, 0.5], [-3.0, -4.0, 0.3]])
    t0 = time.perf_counter()
    grid = solve_grid_steady_state(target, obstacles, params=params, extent=60.0, resolution_m=0.2)
    grid_s = time.perf_counter() - t0
    pts = grid.points().reshape(-1, 2)
    exact = evaluate_field(
        pts, target, None, obstacles[:, :2], obstacles[:, 2], None, None, None, params
    ).M
    inside = (np.abs(pts) <= 10).all(axis=1)
    outside = (np.linalg.norm(pts - target, axis=1) > params.target_radius_m + 0.2) & np.all(
        np.linalg.norm(pts[:, None] - obstacles[None, :, :2], axis=2) > obstacles[:, 2] + 0.2,
        axis=1,
    )
    region = inside & outside
    err = np.abs(grid.M.reshape(-1)[region] - exact[region]).max() / np.ptp(exact[region])
    query = sample_points(SamplingParams())
    repeats = 200 if quick else 2000
    t0 = time.perf_counter()
    for _ in range(repeats):
        evaluate_field(
            query, target, None, obstacles[:, :2], obstacles[:, 2], None, None, None, params
        )
    closed_s = (time.perf_counter() - t0) / repeats
    return [
        {
            "name": "field_speedup_vs_grid",
            "value": round(grid_s / closed_s, 0),
            "unit": "x (grid solve / closed form, one drone's 900 samples)",
            "grid_s": round(grid_s, 3),
            "closed_form_us": round(closed_s * 1e6, 1),
            "grid_rel_error_pct": round(100 * err, 2),
        },
    ]


@benchmark
def table1(quick: bool) -> list[dict]:
    """Wall time of the default ``vgswarm table1`` (3 distances x 20 runs) on all cores."""
    runs = 4 if quick else 20
    env = {k: v for k, v in os.environ.items() if k not in ("OMP_NUM_THREADS",)}
    with tempfile.TemporaryDirectory() as folder:
        cmd = [sys.executable, "-m", "vgswarm.cli", "table1", "--runs", str(runs)]
        cmd += ["--out", folder, "--no-progress"]
        t0 = time.perf_counter()
        subprocess.run(cmd, check=True, env=env, stdout=subprocess.DEVNULL)
        wall = time.perf_counter() - t0
    return [
        {
            "name": "table1_wall_s",
            "value": round(wall, 1),
            "unit": "s wall (whole command, incl. start-up)",
            "runs_per_distance": runs,
            "workers": os.cpu_count(),
        }
    ]


def _stitched_frame() -> tuple[np.ndarray, str]:
    """A rendered 1280x960 stitched frame of ``open`` (noise where no GL context exists)."""
    try:
        from vgswarm.detector.commands import world_at
        from vgswarm.perception.render import Renderer, RenderScene

        world = world_at("open", 2.0, 0)
        renderer = Renderer()
        frame = renderer.render(RenderScene.from_world(world), [0])[0]
        renderer.release()
        return frame, "rendered open t=2 s"
    except Exception as err:  # no EGL here: timing barely depends on the content
        rng = np.random.default_rng(0)
        return rng.integers(0, 256, (960, 1280, 3), dtype=np.uint8), f"noise ({err})"


@benchmark
def detector(quick: bool) -> list[dict]:
    """ONNX detector time per stitched 1280x960 frame: CPU (1 thread, all cores), GPU if any."""
    try:
        import onnxruntime as ort

        from vgswarm.perception.detector import OnnxDetector
    except ImportError:
        return [{"name": "detector_ms_1280", "value": None, "unit": "ms",
                 "skipped": "onnxruntime not installed (vision extra)"}]  # fmt: skip
    frame, source = _stitched_frame()
    repeats = 5 if quick else 20
    setups = [("cpu_1_thread", 1, ["CPUExecutionProvider"]),
              ("cpu_all_cores", os.cpu_count() or 1, ["CPUExecutionProvider"])]  # fmt: skip
    if "CUDAExecutionProvider" in ort.get_available_providers():
        setups.append(("cuda", 1, ["CUDAExecutionProvider", "CPUExecutionProvider"]))
    out = []
    for label, threads, providers in setups:
        det = OnnxDetector(threads=threads, providers=providers)
        det.detect(frame)  # warm-up: first run allocates
        times = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            found = det.detect(frame)
            times.append(time.perf_counter() - t0)
        out.append(
            {
                "name": "detector_ms_1280"
                if label == "cpu_1_thread"
                else f"detector_ms_1280_{label}",
                "value": round(1000 * statistics.median(times), 1),
                "unit": "ms per stitched frame (letterbox + network + decode/NMS)",
                "device": label,
                "threads": threads,
                "frame": source,
                "detections": len(found.scores),
            }
        )
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="shorter runs, fewer repeats")
    parser.add_argument("--only", nargs="*", choices=sorted(BENCHMARKS), help="run only these")
    args = parser.parse_args()
    meta = {
        "python": platform.python_version(),
        "numpy": np.__version__,
        "cpu_count": os.cpu_count(),
    }
    for name in args.only or BENCHMARKS:
        for row in BENCHMARKS[name](args.quick):
            row["load_avg_1m"] = round(os.getloadavg()[0], 2)
            print(json.dumps({**row, **meta}), flush=True)


if __name__ == "__main__":
    main()
