"""Compiled scalar pieces of the concentration fields (:mod:`vgswarm.grn.field`).

The same K0 table and interpolation formula as the NumPy code, evaluated one (point, source)
pair at a time inside the controller's kernels, and the sigmoid of eq. 9 with the arithmetic of
``scipy.special.expit``.
"""

from __future__ import annotations

import math

import numpy as np

from vgswarm.compiled import jit
from vgswarm.grn.field import K0_DTAB, K0_S_LO, K0_STEP, K0_TAB, K0_U_MAX

# Module constants are frozen into the compiled code (the table is 128 KiB, cached with it).
_TABLE = np.ascontiguousarray(K0_TAB, dtype=np.float64)
_DTABLE = np.ascontiguousarray(K0_DTAB, dtype=np.float64)
_UMAX = float(K0_U_MAX)
# ``u = log(r^2) * (0.5 / h) - (s_lo + log(length)) / h``: the NumPy code's two factors
_U_SCALE = 0.5 / K0_STEP


def k0_offset(length: float) -> float:
    """The length-dependent term of the table index, computed as the NumPy code does."""
    return float((K0_S_LO + np.log(length)) / K0_STEP)


@jit
def k0_of_log_r2(log_r2: float, offset: float) -> float:
    """K0(sqrt(r2) / length) from ln(r2) by linear interpolation in the table.

    ``offset`` is :func:`k0_offset` of the length. Past the table's end the value is 0; NaN in,
    NaN out (the NumPy code's clipped index keeps the NaN weight). Selects, not branches, so
    that loops over many points vectorise.
    """
    finite = log_r2 == log_r2
    value = k0_of_finite_log_r2(log_r2 if finite else 0.0, offset)
    return value if finite else log_r2


@jit
def k0_of_finite_log_r2(log_r2: float, offset: float) -> float:
    """:func:`k0_of_log_r2` for ``log_r2`` known not to be NaN (ln of a squared distance
    floored at a positive radius, from finite positions; +inf gives 0): no NaN select, which
    takes a fifth of the time of the vectorised neighbour loops (``k0_of_log_r2`` calls this
    with 0 in place of a NaN)."""
    u = log_r2 * _U_SCALE
    u -= offset
    u = u if u < _UMAX else _UMAX  # one vminpd (u is not NaN)
    i = int(u)  # truncation, as NumPy's cast to intp
    frac = u - i
    # np.take(..., mode="clip"): u <= _UMAX already keeps i within the table
    j = max(i, 0)
    frac *= _DTABLE[j]
    frac += _TABLE[j]
    return frac


@jit
def sig(x: float, theta: float, k: float) -> float:
    """Eq. 9's sigmoid as ``scipy.special.expit`` computes it: ``1 / (1 + exp(-z))``.

    For very negative z, exp(-z) overflows to inf and the result is exactly 0, as in SciPy;
    IEEE overflow raises nothing in compiled code, so no branch is needed (one would change
    the subnormal results SciPy gives between z = -745 and z = -709).
    """
    z = k * (x - theta)
    return 1.0 / (1.0 + math.exp(-z))


@jit
def fmax(a: float, b: float) -> float:
    """``np.maximum`` for two floats (NaN propagates)."""
    if a != a or b != b:
        return math.nan
    return a if a > b else b


@jit
def fmin(a: float, b: float) -> float:
    """``np.minimum`` for two floats (NaN propagates)."""
    if a != a or b != b:
        return math.nan
    return a if a < b else b


@jit
def fclip(x: float, lo: float, hi: float) -> float:
    """``np.clip`` for a float: ``minimum(maximum(x, lo), hi)``."""
    return fmin(fmax(x, lo), hi)


@jit
def nan_to_num(x: float) -> float:
    """``np.nan_to_num`` for a float."""
    if x != x:
        return 0.0
    if x == math.inf:
        return 1.7976931348623157e308
    if x == -math.inf:
        return -1.7976931348623157e308
    return x
