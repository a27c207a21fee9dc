"""The measured detector profile against the CNN and in closed loop (not part of the tests).

    python benchmarks/detector_profile.py agree --data DIR [--profile cnn]
    python benchmarks/detector_profile.py closed-loop [--seeds 10] [--d0 10]

``agree``: `compare-detectors` on flights the calibration never saw (record them with
``vgswarm record-flights --out DIR --seeds 100-102``); exits 1 unless recall agrees within
0.05 in every bin with at least 30 boxes and false positives within a factor of 2.

``closed-loop``: ``open`` with ``realism=airsim`` flown by V-GRN on the synthetic detector with
the hand-set noise (``ideal``) and with the ``cnn`` profile, the same seeds: success rate (with
its 95 % Wilson interval) and median success time of each. One JSON line per profile.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time


def agree(args) -> int:
    from vgswarm.detector.calibrate import agreement, compare, parse_seeds
    from vgswarm.detector.flights import flight_files
    from vgswarm.perception.synthetic import DetectorNoise

    files = flight_files(args.data, parse_seeds(args.seeds))
    result = compare(files, DetectorNoise.preset(args.profile), progress=False)
    problems = agreement(result)
    result.pop("cnn")
    result.pop("synthetic")
    print(json.dumps({**result, "agree": not problems, "disagreements": problems}))
    return 0 if not problems else 1


def closed_loop(args) -> int:
    from vgswarm.metrics import wilson_interval
    from vgswarm.registry import make_controller, make_sensor
    from vgswarm.results import summarize
    from vgswarm.sim.engine import run_episode
    from vgswarm.sim.scenarios import apply_overrides, builtin_scenario

    spec = apply_overrides(
        builtin_scenario("open"), {"realism": "airsim", "d0": args.d0, "duration_s": args.duration}
    )
    for profile in args.profiles:
        times, wall = [], time.perf_counter()
        for seed in range(args.seeds):
            sensor = make_sensor("vision", spec, noise={"profile": profile})
            ep = run_episode(spec, seed, make_controller("vgrn"), sensor)
            times.append(summarize(ep)["success_time_s"])
        ok = [t for t in times if t is not None]
        low, high = wilson_interval(len(ok), len(times))
        print(json.dumps({
            "profile": profile, "scenario": "open", "realism": "airsim", "d0": args.d0,
            "seeds": args.seeds, "duration_s": args.duration, "successes": len(ok),
            "success_rate": len(ok) / len(times), "wilson_95": [float(low), float(high)],
            "median_success_s": statistics.median(ok) if ok else None,
            "success_times_s": times, "wall_s": round(time.perf_counter() - wall, 1),
        }), flush=True)  # fmt: skip
    return 0


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="what", required=True)
    a = sub.add_parser("agree")
    a.add_argument("--data", required=True)
    a.add_argument("--profile", default="cnn")
    a.add_argument("--seeds", default=None)
    c = sub.add_parser("closed-loop")
    c.add_argument("--seeds", type=int, default=10)
    c.add_argument("--d0", type=float, default=10.0)
    c.add_argument("--duration", type=float, default=30.0)
    c.add_argument("--profiles", nargs="+", default=["ideal", "cnn"])
    args = parser.parse_args()
    return agree(args) if args.what == "agree" else closed_loop(args)


if __name__ == "__main__":
    sys.exit(main())
