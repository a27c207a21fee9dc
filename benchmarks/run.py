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


def _rtf(spec, perception: str, repeats: int) -> tuple[float, float]:
    """Median real-time factor over ``repeats`` runs, and wall seconds per drone-tick."""
    factors, per_tick = [], []
    for seed in range(repeats):
        sensor = make_sensor(perception, spec)
        t0 = time.perf_counter()
        ep = run_episode(spec, seed, make_controller("vgrn"), sensor)
        wall = time.perf_counter() - t0
        factors.append(ep.time_s[-1] / wall)
        per_tick.append(wall / (len(ep.time_s) - 1) / spec.captors)
    return statistics.median(factors), statistics.median(per_tick)


@benchmark
def realtime(quick: bool) -> list[dict]:
    """Real-time factor of the full pipeline at 20 Hz, one core, as the swarm grows."""
    out = []
    perception = _perception()
    duration = 10.0 if quick else 20.0
    spec = apply_overrides(builtin_scenario("open"), {"duration_s": duration})
    rtf, tick = _rtf(spec, perception, 1 if quick else 3)
    out.append(
        {
            "name": "rtf_open_4",
            "value": round(rtf, 1),
            "unit": "x real time",
            "us_per_drone_tick": round(tick * 1e6, 1),
            "perception": perception,
        }
    )
    for n in (10, 30) if quick else (10, 30, 100):
        # The ring must fit the swarm: about 1.5 m of arc per captor.
        safe = max(4.0, 1.5 * n / (2 * np.pi))
        spec = apply_overrides(
            builtin_scenario("swarm10"),
            {
                "captors": n,
                "safe_distance_m": safe,
                "d0": safe + 8.0,
                "start_spread_deg": 180.0,
                "duration_s": 5.0 if quick else 10.0,
            },
        )
        rtf, tick = _rtf(spec, perception, 1)
        out.append(
            {
                "name": f"rtf_captors_{n}",
                "value": round(rtf, 2),
                "unit": "x real time",
                "us_per_drone_tick": round(tick * 1e6, 1),
                "perception": perception,
            }
        )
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
