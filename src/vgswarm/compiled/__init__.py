"""Compiled kernels (Numba) of the per-tick chain: vehicles, detection, ranging, the local map
and the V-GRN controller, each stage one or a few machine-code passes over the swarm.

They are the one implementation of the tick; ``tests/reference`` holds plain NumPy references
that the tests check them against. Results are deterministic for a given seed on a given
machine. Randomness is drawn in NumPy, outside the kernels, in a fixed order.

``threads`` > 1 (``--threads N``) runs the parts of a tick where each drone reads and writes
its own rows only on blocks of drones, one block a thread (:class:`BlockRunner`): the same bits
for any number of threads. Start-up (compiling once per machine) is :mod:`vgswarm.startup`.
"""

from __future__ import annotations

import functools
import hashlib
import itertools
import os
import tempfile
from collections.abc import Callable
from concurrent import futures
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import TypeVar

from vgswarm.errors import ConfigError

F = TypeVar("F", bound=Callable)
R = TypeVar("R")


def check_threads(threads: int) -> int:
    """``threads`` if it is a whole number >= 1, else ConfigError."""
    if isinstance(threads, bool) or not isinstance(threads, int) or threads < 1:
        raise ConfigError(f"threads must be a whole number >= 1, got {threads!r}")
    return threads


@functools.lru_cache(maxsize=64)
def row_blocks(n: int, threads: int, min_rows: int) -> tuple[tuple[int, int], ...]:
    """``(lo, hi)`` of contiguous blocks of ``n`` rows, one per thread, each of at least
    ``min_rows`` rows (so fewer blocks where there are few rows). Cached: every tick asks
    again for the same few."""
    parts = min(threads, max(n // min_rows, 1))
    bounds = [n * k // parts for k in range(parts + 1)]
    return tuple(itertools.pairwise(bounds))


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


def inline(fn: F) -> F:
    """Compile ``fn`` into every kernel that calls it (Numba's ``inline="always"``).

    For helpers called once per box with named tuples that hold arrays: a call that is not
    inlined counts a reference to each of those arrays on the way in and out, which costs
    more than such a helper's arithmetic. Its callers are cached, so it needs no cache itself.
    """
    import numba

    return numba.njit(inline="always", nogil=True, error_model="numpy")(fn)  # type: ignore[return-value]
