"""Success of one scenario over many seeds, per target: the numbers of docs/results.md.

    python benchmarks/seeds.py two_targets [--runs 20] [--out runs/seeds-two_targets]
        [--perception vision] [--workers 2] [--set KEY=VALUE ...]

Seeds derive from root seed 0 as in every sweep (``vgswarm suite`` and ``table1`` use the
same); trials are stored under ``--out`` and a rerun resumes. Prints one JSON object: success
of every target at once (the swarm's ``success_time_s``), of each target, at the end, the
median time, collisions and the closest approaches.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import json  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

from vgswarm.experiments.runner import run_sweep, trial_seeds  # noqa: E402
from vgswarm.experiments.trial import TrialConfig  # noqa: E402
from vgswarm.metrics import wilson_interval  # noqa: E402


def _share(hits: np.ndarray) -> dict[str, float]:
    low, high = wilson_interval(int(hits.sum()), len(hits))
    return {
        "percent": round(100.0 * hits.mean(), 1),
        "ci95": [round(100.0 * float(low), 1), round(100.0 * float(high), 1)],
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("scenario")
    parser.add_argument("--runs", type=int, default=20)
    parser.add_argument("--out", type=Path, default=None)
    parser.add_argument("--perception", default="vision")
    parser.add_argument("--controller", default="vgrn")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--set", dest="overrides", action="append", default=[])
    args = parser.parse_args()
    overrides = {}
    for item in args.overrides:
        key, _, value = item.partition("=")
        try:  # as --set reads it: JSON where it can be, else text
            overrides[key.strip()] = json.loads(value)
        except json.JSONDecodeError:
            overrides[key.strip()] = value.strip()
    config = TrialConfig(
        scenario=args.scenario,
        overrides=overrides,
        controller=args.controller,
        perception=args.perception,
    )
    out = args.out or Path("runs") / f"seeds-{args.scenario}"
    table = run_sweep([config], trial_seeds(0, args.runs), out, workers=args.workers)
    rows = table.to_pylist()
    times = np.array([np.nan if r["success_time_s"] is None else r["success_time_s"] for r in rows])
    per_target = np.array(
        [[np.nan if t is None else t for t in r["target_success_times_s"]] for r in rows]
    )
    merged = np.array(
        [[np.nan if t is None else t for t in r["target_merged_success_times_s"]] for r in rows]
    )
    merged_all = merged.max(axis=1)  # every target entrapped in a merged pattern (NaN: not)
    duration = np.array([r["duration_s"] for r in rows])
    found = np.isfinite(times)
    print(
        json.dumps(
            {
                "scenario": args.scenario,
                "controller": args.controller,
                "perception": args.perception,
                "overrides": overrides,
                "runs": len(rows),
                "all_targets": _share(found & (times <= duration)),
                "per_target": [_share(np.isfinite(column)) for column in per_target.T],
                "at_end": _share(np.array([bool(r["success_at_end"]) for r in rows])),
                "merged": _share(np.isfinite(merged_all)),
                "median_merged_time_s": (
                    float(np.nanmedian(merged_all)) if np.isfinite(merged_all).any() else None
                ),
                "median_time_s": float(np.median(times[found])) if found.any() else None,
                "max_time_s": float(np.max(times[found])) if found.any() else None,
                "collisions": int(sum(r["collisions"] for r in rows)),
                "collisions_captor_target": int(sum(r["collisions_captor_target"] for r in rows)),
                "min_captor_separation_m": min(r["min_captor_separation_m"] for r in rows),
                "min_target_distance_m": min(r["min_target_distance_m"] for r in rows),
                "failed_seeds": [r["seed"] for r, ok in zip(rows, found, strict=True) if not ok],
                "not_entrapped_at_end": [r["seed"] for r in rows if not r["success_at_end"]],
            },
            indent=1,
        )
    )


if __name__ == "__main__":
    main()
