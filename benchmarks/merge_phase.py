"""What happens when two targets' patterns merge, over many seeds (docs/results.md).

    python benchmarks/merge_phase.py [--scenario two_targets] [--runs 20] [--workers 2]

Runs the episodes again (V-GRN, vision, seeds from root seed 0 as every sweep) and prints one
JSON object: when the targets first share a merged pattern, how many captors depart within 2 s
of it, how long after it the swarm is entrapped in the merged pattern, on what share of the
ticks after that the criterion holds, and the closest captor-to-target distance before and
after the merge.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import json  # noqa: E402
from concurrent.futures import ProcessPoolExecutor  # noqa: E402
from functools import partial  # noqa: E402

import numpy as np  # noqa: E402

from vgswarm.experiments.runner import trial_seeds  # noqa: E402
from vgswarm.interface import Behaviour  # noqa: E402
from vgswarm.registry import make_controller, make_sensor  # noqa: E402
from vgswarm.results import success_series  # noqa: E402
from vgswarm.sim.engine import run_episode  # noqa: E402
from vgswarm.sim.scenarios import builtin_scenario  # noqa: E402


def one_seed(scenario: str, seed: int) -> dict:
    spec = builtin_scenario(scenario)
    ep = run_episode(spec, seed, make_controller("vgrn"), make_sensor("vision", spec))
    series = success_series(ep)
    n, t = ep.n_captors, ep.time_s
    rel = ep.position[:, :n, None, :2] - ep.position[:, None, n:, :2]
    nearest = np.linalg.norm(rel, axis=-1).min(axis=-1)  # (T, n) to the nearest target
    merged = series["merged"].all(axis=1)
    if not merged.any():
        return {"seed": seed, "merged_s": None}
    k = int(np.argmax(merged))
    window = (t >= t[k]) & (t < t[k] + 2.0)
    entrapped = merged & series["sector"]
    first = int(np.argmax(entrapped)) if entrapped.any() else None
    return {
        "seed": seed,
        "merged_s": float(t[k]),
        "departing_within_2s": int((ep.state[window] == Behaviour.DEPARTING).any(axis=0).sum()),
        "entrapped_after_merge_s": None if first is None else round(float(t[first] - t[k]), 3),
        "held_share": None if first is None else float(series["sector"][first:].mean()),
        "closest_before_merge_m": float(nearest[:k].min()),
        "closest_after_merge_m": float(nearest[k:].min()),
    }


def _spread(values: list[float]) -> dict[str, float] | None:
    if not values:
        return None
    return {
        "min": round(min(values), 3),
        "median": round(float(np.median(values)), 3),
        "max": round(max(values), 3),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="two_targets")
    parser.add_argument("--runs", type=int, default=20)
    parser.add_argument("--workers", type=int, default=2)
    args = parser.parse_args()
    seeds = trial_seeds(0, args.runs)
    with ProcessPoolExecutor(args.workers) as pool:
        rows = list(pool.map(partial(one_seed, args.scenario), seeds))
    merged = [r for r in rows if r["merged_s"] is not None]

    def values(key: str) -> list[float]:
        return [r[key] for r in merged if r[key] is not None]

    print(
        json.dumps(
            {
                "scenario": args.scenario,
                "runs": len(rows),
                "merged_runs": len(merged),
                "merged_s": _spread(values("merged_s")),
                "departing_within_2s": _spread(values("departing_within_2s")),
                "entrapped_after_merge_s": _spread(values("entrapped_after_merge_s")),
                "held_share": _spread(values("held_share")),
                "closest_before_merge_m": _spread(values("closest_before_merge_m")),
                "closest_after_merge_m": _spread(values("closest_after_merge_m")),
            },
            indent=1,
        )
    )


if __name__ == "__main__":
    main()
