"""Compiled kernels (Numba) for the per-tick hot chain: the same computation as the NumPy code,
one machine-code pass per stage instead of hundreds of small NumPy calls.

Opt in with ``kernels="compiled"`` (``--kernels compiled`` on the command line); the default,
``"numpy"``, needs nothing beyond the core install. Both are deterministic for a given seed on a
given machine. They agree to rounding, not bit for bit: NumPy's ``exp``/``log``/``arctan2`` use
SIMD routines whose last bit differs from the C library's that compiled code calls, and sums may
be taken in another order. Randomness is always drawn in NumPy, in the same order, so both
kernels consume the same random streams.

Modules in this package import Numba at import time; import them only after
:func:`check_kernels` accepted ``"compiled"``.
"""

from __future__ import annotations

import importlib.util
from collections.abc import Callable
from typing import Literal, TypeVar

from vgswarm.errors import ConfigError

Kernels = Literal["numpy", "compiled"]
KERNELS: tuple[str, ...] = ("numpy", "compiled")
DEFAULT_KERNELS: Kernels = "numpy"

F = TypeVar("F", bound=Callable)


def compiled_available() -> bool:
    """Whether Numba is installed (the ``fast`` extra)."""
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


def jit(fn: F) -> F:
    """Compile ``fn`` with the project's Numba settings.

    ``cache=True``: compiled once per machine and source version (about a second to load
    afterwards). ``error_model="numpy"``: a division by zero gives inf or NaN as in NumPy
    instead of raising. No ``fastmath`` and no ``parallel``: results must not depend on the
    compiler's reassociation or the number of threads.
    """
    import numba

    return numba.njit(cache=True, nogil=True, error_model="numpy")(fn)  # type: ignore[return-value]
