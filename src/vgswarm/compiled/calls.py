"""Calling a compiled kernel from Python without paying Numba's type dispatch every tick.

Numba's dispatcher types every argument on every call to pick the compiled version: about
0.5 us for each array inside a named tuple, so a kernel handed the controller's work buffers
spends longer being dispatched than running on a small swarm. The per-tick kernels are handed
the same buffers (the same objects) every tick, and fresh arrays of the same dtype, layout and
dimension. :class:`KernelCall` keeps the compiled version the dispatcher chose for the last
call and goes straight to it when every argument is the same object as then or has the same
type fingerprint (Numba's own key from a value to its type, computed in C). Same machine
code, same bits.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

try:  # the C function behind Numba's dispatch (numba/_dispatcher.cpp)
    from numba._dispatcher import compute_fingerprint
except ImportError:  # pragma: no cover - another Numba layout: plain dispatch
    compute_fingerprint = None


def same_numba_type(a: Any, b: Any) -> bool:
    """Whether Numba gives ``a`` and ``b`` the same type (False where it cannot tell)."""
    if a is b:
        return True
    if type(a) is not type(b) or compute_fingerprint is None:
        return False
    try:
        return compute_fingerprint(a) == compute_fingerprint(b)
    except (TypeError, ValueError, NotImplementedError):
        return False


class KernelCall:
    """``KernelCall(kernel)(*args)`` is ``kernel(*args)`` for a Numba dispatcher ``kernel``
    (positional arguments only), with the dispatch skipped where each argument is the last
    call's object or has its type fingerprint. One per call site: its last arguments are what
    the next call is compared with (and stay referenced until then)."""

    __slots__ = ("_last", "kernel")

    def __init__(self, kernel: Callable[..., Any]) -> None:
        self.kernel = kernel
        # (arguments, their fingerprints, compiled entry point) of the last call; None: none
        # yet; False: no fingerprint or no version to name, so always dispatch
        self._last: tuple[tuple, tuple, Callable[..., Any]] | bool | None = None

    def __call__(self, *args: Any) -> Any:
        last = self._last
        if last:
            previous, prints, entry = last
            if len(previous) == len(args) and all(
                a is p or (type(a) is type(p) and compute_fingerprint(a) == f)
                for a, p, f in zip(args, previous, prints, strict=True)
            ):
                self._last = (args, prints, entry)
                return entry(*args)
        result = self.kernel(*args)
        if last is not False:
            self._last = self._resolve(args)
        return result

    def _resolve(self, args: tuple) -> tuple[tuple, tuple, Callable[..., Any]] | bool:
        overloads = getattr(self.kernel, "overloads", None)
        if compute_fingerprint is None or overloads is None:  # not compiled (NUMBA_DISABLE_JIT)
            return False
        try:
            prints = tuple(map(compute_fingerprint, args))
        except (TypeError, ValueError, NotImplementedError):
            return False
        compiled = overloads.get(tuple(map(self.kernel.typeof_pyval, args)))
        return False if compiled is None else (args, prints, compiled.entry_point)
