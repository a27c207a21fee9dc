"""The V-GRN controller's tick in one kernel call (:func:`tick`), or two where threads share
the rows (:func:`prepare`, then :func:`finish_block` on each block of rows, one a thread),
over the steps of :mod:`vgswarm.compiled.controller`."""

from __future__ import annotations

import math

from vgswarm.compiled import jit
from vgswarm.compiled.controller import (
    PatternMap,
    Widths,
    finish_rows,
    list_distances,
    pattern_levels,
    prepare_rows,
)


@jit
def prepare(raw, s, w, track, cache, cached_widths, search):
    """Steps 1 and 2 for every row: :func:`prepare_rows`, then the level search of the rows
    whose C_P must be searched again. Returns the tick's :class:`Widths` and pattern pillar
    width (the cache's key for the next tick)."""
    n_miss, big_k, width_n, width_o, width_p = prepare_rows(raw, s, w, track, cache,
                                                            cached_widths)  # fmt: skip
    if n_miss:
        pattern_map = PatternMap(w.tg, w.tm, w.ob, w.orad, w.w_pat, w.in_pattern)
        pattern_levels(pattern_map, big_k + 1, width_o, w.miss, s, search, cache.level,
                       cache.enclosed)  # fmt: skip
    return Widths(big_k + 1, width_n, width_o), width_p


@jit
def finish_block(lo, stop, w, wd, cache, track, turn, active, geo, s, r2_buf, out) -> None:
    """Step 3 for rows lo..stop-1, a buffer's worth of rows at a time: their squared
    distances, the logarithms of them, then :func:`finish_rows`."""
    while lo < stop:
        hi, used = list_distances(lo, stop, w, wd, active, geo, s, r2_buf)
        for j in range(used):
            r2_buf[j] = math.log(r2_buf[j])
        finish_rows(lo, hi, w, wd, cache, track, turn, active, geo, s, r2_buf[:used], out)
        lo = hi


@jit
def tick(raw, s, w, track, cache, cached_widths, search, turn, active, geo, r2_buf, out):
    """:func:`prepare` and :func:`finish_block` of every row in one call."""
    widths, width_p = prepare(raw, s, w, track, cache, cached_widths, search)
    finish_block(0, turn.shape[0], w, widths, cache, track, turn, active, geo, s, r2_buf, out)
    return widths, width_p
