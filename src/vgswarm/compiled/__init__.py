"""Compiled kernels (Numba) for the per-tick hot chain: the same computation as the NumPy code,
one machine-code pass per stage instead of hundreds of small NumPy calls.

Opt in with ``kernels="compiled"`` (``--kernels compiled`` on the command line); the default,
``"numpy"``, needs nothing beyond the core install. Both are deterministic for a given seed on a
given machine. They agree to rounding, not bit for bit: NumPy's ``exp``/``log``/``arctan2`` use
SIMD routines whose last bit differs from the C library's that compiled code calls, and sums may
be taken in another order. Randomness is always drawn in NumPy, in the same order, so both
kernels consume the same random streams.

``threads`` > 1 (``--threads N``) runs the parts of a compiled tick where each drone reads and
writes its own rows only on blocks of drones, one block a thread (:class:`BlockRunner`): the
same bits for any number of threads.

Modules in this package import Numba at import time; import them only after
:func:`check_kernels` accepted ``"compiled"``.
"""

from __future__ import annotations

import functools
import hashlib
import importlib.util
import itertools
import os
import tempfile
from collections.abc import Callable
from concurrent import futures
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Literal, TypeVar

from vgswarm.errors import ConfigError

Kernels = Literal["numpy", "compiled"]
KERNELS: tuple[str, ...] = ("numpy", "compiled")
DEFAULT_KERNELS: Kernels = "numpy"

F = TypeVar("F", bound=Callable)
R = TypeVar("R")


@functools.cache
def compiled_available() -> bool:
    """Whether Numba is installed (the ``fast`` extra). Looked up once: the check runs where
    the compiled scene is built, every tick, and the lookup costs ~30 us."""
    return importlib.util.find_spec("numba") is not None


def check_kernels(kernels: str) -> Kernels:
    """``kernels`` if it is a known choice whose dependencies are installed, else ConfigError."""
    if kernels not in KERNELS:
        raise ConfigError(f"unknown kernels {kernels!r}; known: {', '.join(KERNELS)}")
    if kernels == "compiled" and not compiled_available():
        raise ConfigError(
            "kernels 'compiled' needs numba, from the fast extra: pip install 'vgswarm[fast]'"
        )
    return kernels  # type: ignore[return-value]


def check_threads(threads: int, kernels: str = "compiled") -> int:
    """``threads`` if it is a whole number >= 1 that ``kernels`` can use, else ConfigError.

    Only the compiled kernels share a tick among threads (they release the GIL); the NumPy
    path is vectorised over all drones in one thread.
    """
    if isinstance(threads, bool) or not isinstance(threads, int) or threads < 1:
        raise ConfigError(f"threads must be a whole number >= 1, got {threads!r}")
    if threads > 1 and kernels != "compiled":
        raise ConfigError(f"threads > 1 need kernels 'compiled' (got kernels {kernels!r})")
    return threads


def row_blocks(n: int, threads: int, min_rows: int) -> list[tuple[int, int]]:
    """``(lo, hi)`` of contiguous blocks of ``n`` rows, one per thread, each of at least
    ``min_rows`` rows (so fewer blocks where there are few rows)."""
    parts = min(threads, max(n // min_rows, 1))
    bounds = [n * k // parts for k in range(parts + 1)]
    return list(itertools.pairwise(bounds))


class BlockRunner:
    """Runs a kernel on blocks of rows in parallel: the calling thread takes the first block,
    a pool of ``threads - 1`` threads the others. The kernels release the GIL; each block
    writes its own rows only, so the result does not depend on the number of threads."""

    def __init__(self, threads: int, name: str) -> None:
        self.threads = threads
        self._pool = (
            ThreadPoolExecutor(threads - 1, thread_name_prefix=f"vgswarm-{name}")
            if threads > 1
            else None
        )

    def map(self, fn: Callable[..., R], jobs: list[tuple]) -> list[R]:
        """``fn(*job)`` for every job, results in the jobs' order."""
        if self._pool is None or len(jobs) == 1:
            return [fn(*job) for job in jobs]
        others = [self._pool.submit(fn, *job) for job in jobs[1:]]
        try:
            first = fn(*jobs[0])
        finally:
            futures.wait(others)  # no block still writes when this returns or raises
        return [first, *(f.result() for f in others)]


@functools.cache
def cache_dir() -> str:
    """Where compiled kernels are cached: a folder named after a hash of this package's sources
    and Numba's version, under ``$NUMBA_CACHE_DIR`` or ``~/.cache/vgswarm/numba``.

    Numba checks a cached kernel against its own file only, so a kernel that calls one in
    another file would outlive a change there; one folder per version of all the sources
    rules that out.
    """
    import numba

    digest = hashlib.sha256(numba.__version__.encode())
    for path in sorted(Path(__file__).parent.glob("*.py")):
        digest.update(path.name.encode() + b"\0" + path.read_bytes())
    home = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    base = os.environ.get("NUMBA_CACHE_DIR") or os.path.join(home, "vgswarm", "numba")
    folder = os.path.join(base, digest.hexdigest()[:16])
    try:
        os.makedirs(folder, exist_ok=True)
        with tempfile.TemporaryFile(dir=folder):
            pass
    except OSError:  # a read-only home: cache per user in the temporary folder
        folder = os.path.join(tempfile.gettempdir(), f"vgswarm-numba-{os.getuid()}",
                              digest.hexdigest()[:16])  # fmt: skip
    return folder


def first_compile_pending() -> bool:
    """Whether no kernel is cached yet for these sources (the next compiled run compiles)."""
    return not any(Path(cache_dir()).rglob("*.nbi"))


def warm_up() -> None:
    """Compile (or load from the cache) every kernel of the compiled chain: fly two ticks of
    ``random_obstacles`` (pillars, neighbours, a target) with vision perception.

    A sweep calls this before it fans out, so that its workers load the kernels instead of
    each compiling them.
    """
    from vgswarm.registry import make_controller, make_sensor
    from vgswarm.sim.engine import run_episode
    from vgswarm.sim.scenarios import apply_overrides, builtin_scenario

    check_kernels("compiled")
    spec = builtin_scenario("random_obstacles")
    spec = apply_overrides(spec, {"duration_s": 2 * spec.control_dt})
    controller = make_controller("vgrn", "compiled")
    run_episode(spec, 0, controller, make_sensor("vision", spec, kernels="compiled"),
                kernels="compiled")  # fmt: skip


def compile_once(say: Callable[[str], None] | None = None) -> None:
    """Compile every kernel now if none is cached yet, first telling ``say`` why it waits."""
    if first_compile_pending():
        if say is not None:
            say("compiling the kernels once for this machine and version (about a minute) ...")
        warm_up()


def jit(fn: F) -> F:
    """Compile ``fn`` with the project's Numba settings.

    ``cache=True``: compiled once per machine and source version (:func:`cache_dir`, which
    becomes ``numba.config.CACHE_DIR`` for the whole process; loading takes about a second
    afterwards). ``error_model="numpy"``: a division by zero gives inf
    or NaN as in NumPy instead of raising. No ``fastmath`` and no ``parallel``: results must
    not depend on the compiler's reassociation or the number of threads.
    """
    import numba

    numba.config.CACHE_DIR = cache_dir()
    return numba.njit(cache=True, nogil=True, error_model="numpy")(fn)  # type: ignore[return-value]
