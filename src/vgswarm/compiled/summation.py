"""NumPy's pairwise summation in compiled code, so that compiled sums equal ``np.sum``."""

from __future__ import annotations

import numpy as np

from vgswarm.compiled import jit


@jit
def pairwise_block(a, start, n) -> float:
    """NumPy's pairwise summation of ``a[start:start + n]`` for n <= 128 (eight partial sums)."""
    if n < 8:
        res = 0.0
        for q in range(n):
            res += a[start + q]
        return res
    r0, r1, r2, r3 = a[start], a[start + 1], a[start + 2], a[start + 3]
    r4, r5, r6, r7 = a[start + 4], a[start + 5], a[start + 6], a[start + 7]
    q = 8
    while q + 8 <= n:
        b = start + q
        r0 += a[b]
        r1 += a[b + 1]
        r2 += a[b + 2]
        r3 += a[b + 3]
        r4 += a[b + 4]
        r5 += a[b + 5]
        r6 += a[b + 6]
        r7 += a[b + 7]
        q += 8
    res = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
    while q < n:
        res += a[start + q]
        q += 1
    return res


@jit
def pairwise_sum(a, start, n) -> float:
    """``np.sum`` of the contiguous ``a[start:start + n]``: NumPy's pairwise summation.

    NumPy halves blocks longer than 128 (the first half a multiple of 8) and adds the halves'
    sums; the recursion runs on an explicit stack (Numba's cache mishandles recursion).
    """
    if n <= 128:
        return pairwise_block(a, start, n)
    size = 64
    st_s, st_n = np.empty(size, np.int64), np.empty(size, np.int64)
    phase = np.zeros(size, np.int64)  # 0: start, 1: left half summed, 2: both summed
    left, right = np.empty(size), np.empty(size)
    d = 0
    st_s[0], st_n[0] = start, n
    while True:
        s, m = st_s[d], st_n[d]
        if m <= 128 or phase[d] == 2:
            v = pairwise_block(a, s, m) if m <= 128 else left[d] + right[d]
            if d == 0:
                return v
            d -= 1
            if phase[d] == 0:
                left[d], phase[d] = v, 1
            else:
                right[d], phase[d] = v, 2
            continue
        half = m // 2
        half -= half % 8
        child_s, child_n = (s, half) if phase[d] == 0 else (s + half, m - half)
        d += 1
        st_s[d], st_n[d], phase[d] = child_s, child_n, 0
