"""Start-up of the compiled chain: the first run on a machine compiles every kernel once (then
Numba's cache in :func:`vgswarm.compiled.cache_dir` serves every later process)."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

from vgswarm.compiled import cache_dir

# What the first run on a machine waits for, measured with `python benchmarks/run.py --only jit`
# on a 2-core machine; said before the wait so that a silent minute is not taken for a hang.
FIRST_COMPILE_ESTIMATE = "about 40 s"


def first_compile_pending() -> bool:
    """Whether no kernel is cached yet for these sources (the next run compiles)."""
    return not any(Path(cache_dir()).rglob("*.nbi"))


def warm_up() -> None:
    """Compile (or load from the cache) every kernel of the chain: fly two ticks of
    ``random_obstacles`` (pillars, neighbours, a target) with vision perception.

    A sweep calls this before it fans out, so that its workers load the kernels instead of
    each compiling them.
    """
    from vgswarm.registry import make_controller, make_sensor
    from vgswarm.sim.engine import run_episode
    from vgswarm.sim.scenarios import apply_overrides, builtin_scenario

    spec = builtin_scenario("random_obstacles")
    spec = apply_overrides(spec, {"duration_s": 2 * spec.control_dt})
    run_episode(spec, 0, make_controller("vgrn"), make_sensor("vision", spec))


def compile_once(say: Callable[[str], None] | None = None) -> None:
    """Compile every kernel now if none is cached yet, first telling ``say`` why it waits."""
    if first_compile_pending():
        if say is not None:
            say(
                "compiling the kernels once for this machine and version "
                f"({FIRST_COMPILE_ESTIMATE}; later runs start in about a second) ..."
            )
        warm_up()
