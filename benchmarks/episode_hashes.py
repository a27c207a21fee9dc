"""Bit-identity check for refactors of the compiled chain: a hash of every recorded array of
twelve episodes (nine scenarios, 30 and 100 captors, 100 captors on two threads).

    python benchmarks/episode_hashes.py > before.json     # on the tree before the change
    python benchmarks/episode_hashes.py --check before.json   # after it: exit 1 on a difference

Hashes hold on one machine (same CPU, same library versions). Not part of the test suite.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys

import numpy as np

from vgswarm.registry import make_controller, make_sensor
from vgswarm.sim.engine import run_episode
from vgswarm.sim.scenarios import apply_overrides, builtin_scenario

SCENARIOS = ("open", "dynamic_target", "parallel_lanes", "conical_lanes", "random_obstacles",
             "realworld_replica", "swarm10", "faults", "escape")  # fmt: skip


def episode_hash(spec, threads: int = 1) -> str:
    ep = run_episode(spec, 0, make_controller("vgrn", threads), make_sensor("vision", spec,
                     threads=threads))  # fmt: skip
    digest = hashlib.sha256()
    for array in (ep.position, ep.velocity, ep.state):
        digest.update(np.ascontiguousarray(array).tobytes())
    for name, array in sorted(ep.extras.items()):
        digest.update(name.encode() + np.ascontiguousarray(array).tobytes())
    return digest.hexdigest()[:16]


def ring(captors: int, duration_s: float):
    safe = max(4.0, 1.5 * captors / (2 * np.pi))
    return apply_overrides(builtin_scenario("swarm10"), {
        "captors": captors, "safe_distance_m": safe, "d0": safe + 8.0,
        "start_spread_deg": 360.0, "duration_s": duration_s})  # fmt: skip


def hashes() -> dict[str, str]:
    out = {}
    for name in SCENARIOS:
        spec = builtin_scenario(name)
        out[name] = episode_hash(apply_overrides(spec, {"duration_s": min(spec.duration_s, 25.0)}))
    out["captors30"] = episode_hash(ring(30, 4.0))
    out["captors100"] = episode_hash(ring(100, 2.0))
    out["captors100_2threads"] = episode_hash(ring(100, 2.0), threads=2)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--check", metavar="JSON", help="compare with hashes saved before")
    args = parser.parse_args()
    now = hashes()
    if args.check is None:
        print(json.dumps(now, indent=1))
        return
    with open(args.check, encoding="utf-8") as f:
        before = json.load(f)
    differ = {k: [before.get(k), v] for k, v in now.items() if before.get(k) != v}
    print(json.dumps(differ or "all equal", indent=1))
    sys.exit(1 if differ else 0)


if __name__ == "__main__":
    main()
