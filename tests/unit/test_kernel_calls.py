"""KernelCall: the compiled version it calls is the one Numba's dispatcher would pick."""

from typing import NamedTuple

import numba
import numpy as np
import pytest

from vgswarm.compiled.calls import KernelCall, same_numba_type


class Pair(NamedTuple):
    a: np.ndarray
    scale: float


@numba.njit
def _weighted_sum(pair, offset):
    total = 0.0
    for v in pair.a.ravel():
        total += v
    return total * pair.scale + offset


def _signatures(kernel):
    return set(kernel.overloads)


def test_calls_give_the_dispatchers_results_and_reuse_its_version():
    call = KernelCall(_weighted_sum)
    pair = Pair(np.arange(4.0), 2.0)
    assert call(pair, 1.0) == _weighted_sum(pair, 1.0) == 13.0
    compiled = _signatures(_weighted_sum)
    # new arrays and floats of the same types: the same version, no new compilation
    for k in range(3):
        assert call(Pair(np.full(5, float(k)), 0.5), 2.0) == 0.5 * 5 * k + 2.0
    assert _signatures(_weighted_sum) == compiled


@pytest.mark.parametrize(
    "other",
    [
        Pair(np.arange(4, dtype=np.int64), 2.0),  # another dtype
        Pair(np.arange(4.0).reshape(2, 2), 2.0),  # another dimension
        Pair(np.arange(8.0)[::2], 2.0),  # not contiguous
        Pair(np.arange(4.0), 2),  # an int for a float
    ],
)
def test_another_numba_type_goes_through_the_dispatcher(other):
    call = KernelCall(_weighted_sum)
    call(Pair(np.arange(4.0), 2.0), 1.0)
    assert call(other, 1.0) == _weighted_sum(other, 1.0)
    assert tuple(numba.typeof(x) for x in (other, 1.0)) in _signatures(_weighted_sum)


def test_read_only_arrays_are_another_type():
    a, b = np.arange(3.0), np.arange(3.0)
    b.flags.writeable = False
    assert same_numba_type(a, a.copy())
    assert not same_numba_type(a, b)
    assert not same_numba_type(1, 1.0) and not same_numba_type(True, 1)
    assert same_numba_type((a, 1.0), (a.copy(), 2.0))
    assert not same_numba_type((a,), (a, a))


def test_a_plain_function_is_called_as_it_is():
    """Without Numba's JIT (NUMBA_DISABLE_JIT=1) kernels are plain functions."""
    call = KernelCall(lambda a, b: a + b)
    assert [call(1, 2), call(3, 4)] == [3, 7]
