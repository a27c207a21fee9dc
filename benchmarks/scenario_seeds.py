"""V-GRN with vision on one scenario over many seeds: how often it holds the target at the end.

    python benchmarks/scenario_seeds.py conical_lanes --seeds 20 --workers 2 --out runs/seeds
    python benchmarks/scenario_seeds.py conical_lanes --param pattern.max_stretch_m=inf

Seeds derive from root seed 0 as in ``vgswarm suite`` (its first seeds are the suite's). Per
seed it records the ring criterion (``success_at_end``) and the pattern criterion
(``pattern_success_at_end``) at the last tick, whether the ring criterion held over the whole
last 2 s, collisions, and how many captors end outside the pillar rows (beyond a row's line,
seen from the target). Writes ``OUT/SCENARIO.json`` (atomically) and prints one line per seed
and a summary. Not part of the test suite.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
from pathlib import Path

import numpy as np

from vgswarm.agent import VgrnController, VgrnParams, override_params
from vgswarm.atomic import write_json_atomic
from vgswarm.config import PillarRow
from vgswarm.experiments.runner import trial_seeds
from vgswarm.registry import make_sensor
from vgswarm.results import success_series, summarize
from vgswarm.sim.engine import run_episode
from vgswarm.sim.scenarios import builtin_scenario

HOLD_WINDOW_S = 2.0


def outside_rows(spec, captor_xy: np.ndarray, target_xy: np.ndarray) -> int:
    """Captors on the far side of a pillar row's line from the target, within the row's span."""
    outside = np.zeros(len(captor_xy), dtype=bool)
    for row in spec.obstacles:
        if not isinstance(row, PillarRow):
            continue
        start, end = np.asarray(row.start), np.asarray(row.end)
        along = end - start
        normal = np.array([-along[1], along[0]])
        side_target = np.sign(normal @ (target_xy - start))
        frac = (captor_xy - start) @ along / (along @ along)
        beyond = np.sign((captor_xy - start) @ normal) != side_target
        outside |= beyond & (frac >= 0.0) & (frac <= 1.0)
    return int(outside.sum())


def one_seed(args: tuple[str, int, dict]) -> dict:
    name, seed, params = args
    spec = builtin_scenario(name)
    controller = VgrnController(override_params(VgrnParams(), params))
    episode = run_episode(spec, seed, controller, make_sensor("vision", spec))
    summary = summarize(episode)
    series = success_series(episode)
    n = episode.n_captors
    window = episode.time_s >= episode.time_s[-1] - HOLD_WINDOW_S
    return {
        "seed": seed,
        "success_time_s": summary["success_time_s"],
        "success_at_end": summary["success_at_end"],
        "pattern_success_at_end": summary["pattern_success_at_end"],
        "held_last_2s": bool(series["sector"][window].all()),
        "collisions": summary["collisions"],
        "collisions_by_kind": summary["collisions_by_kind"],
        "outside_rows_at_end": outside_rows(
            spec, episode.position[-1, :n, :2], episode.position[-1, n, :2]
        ),
        "final_distances_m": summary["final_distances_m"],
        "final_entrapment_error_m": summary["final_entrapment_error_m"],
        "min_captor_separation_m": summary["min_captor_separation_m"],
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("scenario")
    parser.add_argument("--seeds", type=int, default=20)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--skip", type=int, default=0, help="skip the first SKIP seeds")
    parser.add_argument(
        "--param", action="append", default=[], help="V-GRN parameter KEY=VALUE (repeatable)"
    )
    parser.add_argument("--out", type=Path, default=Path("runs/seeds"))
    args = parser.parse_args()
    params = dict(item.split("=", 1) for item in args.param)
    # a bad name or parameter fails here, not in every worker
    builtin_scenario(args.scenario)
    override_params(VgrnParams(), params)
    seeds = trial_seeds(0, args.seeds)[args.skip :]
    rows = []
    with multiprocessing.get_context("spawn").Pool(args.workers) as pool:
        for row in pool.imap(one_seed, [(args.scenario, s, params) for s in seeds]):
            rows.append(row)
            print(json.dumps(row), flush=True)
    totals = {
        "scenario": args.scenario,
        "realism": builtin_scenario(args.scenario).realism,
        "perception": "vision",
        "controller": "vgrn",
        "params": params,
        "seeds": len(rows),
        "success_ever": sum(r["success_time_s"] is not None for r in rows),
        "success_at_end": sum(r["success_at_end"] for r in rows),
        "pattern_success_at_end": sum(r["pattern_success_at_end"] for r in rows),
        "held_last_2s": sum(r["held_last_2s"] for r in rows),
        "collisions": sum(r["collisions"] for r in rows),
        "runs_with_a_captor_outside_rows": sum(r["outside_rows_at_end"] > 0 for r in rows),
    }
    args.out.mkdir(parents=True, exist_ok=True)
    name = args.scenario if not args.skip else f"{args.scenario}-from-{args.skip}"
    write_json_atomic(args.out / f"{name}.json", {"totals": totals, "runs": rows})
    print(json.dumps(totals))


if __name__ == "__main__":
    main()
