"""Start-up of the compiled chain: the first run on a machine compiles every kernel once (then
Numba's cache in :func:`vgswarm.compiled.cache_dir` serves every later process)."""

from __future__ import annotations

import os
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

from vgswarm.compiled import cache_dir

# What the first run on a machine waits for (`compile_once` on a 2-core machine: 69 s; one
# process alone, `jit_cold_s`: 87 s); said before the wait so that it is not taken for a hang.
FIRST_COMPILE_ESTIMATE = "about a minute"


# The kernels a tick calls from Python, the last ones a first run compiles: while one is not
# cached (no run yet, or a first run interrupted while compiling), a run would stop to compile
# it where it is first needed (the level search: when a target is first seen, tens of seconds).
# On one thread these are the entry points (each compiles the kernels it calls first).
TICK_KERNELS = (
    "vehicles.tick", "detector.world_boxes", "detector.apply_noise", "localmap.step_frame",
    "localmap.nearest_kernel", "gate.within_range", "vgrn.tick",
)  # fmt: skip


def first_compile_pending() -> bool:
    """Whether a kernel of the tick is not cached yet for these sources (the next run compiles:
    :func:`compile_once` then compiles them all before the run)."""
    cached = {path.name.split("-")[0] for path in Path(cache_dir()).rglob("*.nbi")}
    return not cached.issuperset(TICK_KERNELS)


def fly_two_ticks(controller: str, perception: str) -> None:
    """Two ticks of ``random_obstacles`` (pillars, neighbours, a target) with these."""
    from vgswarm.registry import make_controller, make_sensor
    from vgswarm.sim.engine import run_episode
    from vgswarm.sim.scenarios import apply_overrides, builtin_scenario

    spec = builtin_scenario("random_obstacles")
    spec = apply_overrides(spec, {"duration_s": 2 * spec.control_dt})
    run_episode(spec, 0, make_controller(controller), make_sensor(perception, spec))


# Two halves of the chain that compile independently (each also compiles the vehicles): the
# cameras with a controller that has nothing to compile, and the V-GRN with the oracle.
_HALVES = (("baseline", "vision"), ("vgrn", "oracle"))


def warm_up() -> None:
    """Compile (or load from the cache) every kernel of the chain by flying two ticks of
    ``random_obstacles`` with vision perception and the V-GRN controller.

    A sweep calls this before it fans out, so that its workers load the kernels instead of
    each compiling them. With two or more cores the two halves of the chain compile at once in
    two processes (Numba compiles in one thread), which shortens the first run on a machine.
    """
    if (os.cpu_count() or 1) >= 2 and first_compile_pending():
        # fresh interpreters rather than multiprocessing: nothing of the caller's script runs
        code = "import sys; from vgswarm.startup import fly_two_ticks; fly_two_ticks(*sys.argv[1:])"
        halves = [subprocess.Popen([sys.executable, "-c", code, *half]) for half in _HALVES]
        for process in halves:
            process.wait()  # a half that failed is compiled (or reports its error) below
    fly_two_ticks("vgrn", "vision")


def compile_once(say: Callable[[str], None] | None = None) -> None:
    """Compile every kernel now if none is cached yet, first telling ``say`` why it waits."""
    if first_compile_pending():
        if say is not None:
            say(
                "compiling the kernels once for this machine and version "
                f"({FIRST_COMPILE_ESTIMATE}; later runs start in about a second) ..."
            )
        warm_up()
