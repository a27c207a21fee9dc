"""Small helpers shared by the suite and the robustness sweep: columns, rates, medians, cells.

Definitions (the same everywhere in the reports):

* a run *succeeds by* ``h`` seconds when its first success time (paper criterion unless stated)
  is at most ``h``; with ``h = None`` it succeeds when it succeeds at all within its episode;
* rates are percentages of runs with a 95 % Wilson score interval
  (:func:`vgswarm.metrics.wilson_interval`);
* the median time to success is over the runs that succeed (None if none does);
* success is *held* success (the criterion held ``success_hold_s`` from then on) unless named
  *first* success (the first tick the criterion held at all);
* two methods are compared on the same seeds, pair by pair (:func:`paired_success`,
  :func:`paired_times`).
"""

from __future__ import annotations

import concurrent.futures as cf
import textwrap
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
import pyarrow as pa

from vgswarm import metrics
from vgswarm.experiments.pool import process_pool, submit_all


def column(records: pa.Table, name: str) -> np.ndarray:
    """A numeric column as float, nulls as NaN."""
    return np.array(
        [np.nan if v is None else v for v in records.column(name).to_pylist()], dtype=float
    )


def select(records: pa.Table, keys: Sequence[str]) -> pa.Table:
    """The rows of ``records`` whose ``trial_key`` is in ``keys`` (in the table's order)."""
    wanted = set(keys)
    mask = [k in wanted for k in records.column("trial_key").to_pylist()]
    return records.filter(pa.array(mask, type=pa.bool_()))


def rate(times: np.ndarray, horizon_s: float | None = None) -> dict[str, float | None]:
    """Success percentage by ``horizon_s`` (None: at all) with its Wilson bounds."""
    times = np.asarray(times, dtype=float)
    n = len(times)
    horizon = np.inf if horizon_s is None else horizon_s
    ok = np.isfinite(times) & (times <= horizon + 1e-9)
    k = int(ok.sum())
    if n == 0:
        return {"pct": None, "lo_pct": None, "hi_pct": None, "k": 0, "n": 0}
    lo, hi = metrics.wilson_interval(k, n)
    return {"pct": 100.0 * k / n, "lo_pct": 100.0 * float(lo), "hi_pct": 100.0 * float(hi),
            "k": k, "n": n}  # fmt: skip


def paired_success(a_ok: Sequence[bool], b_ok: Sequence[bool]) -> dict[str, Any]:
    """Exact McNemar test of two methods' success on the same seeds (pair ``i``: seed ``i``).

    Only discordant pairs carry information: ``only_a`` seeds where A succeeds and B does not,
    ``only_b`` the reverse. Under "no difference" each discordant pair goes either way with
    probability 1/2, so ``p`` is the two-sided exact binomial (sign) test of ``only_a`` out of
    ``only_a + only_b`` (:func:`scipy.stats.binomtest`); 1 when there are no discordant pairs.
    """
    from scipy.stats import binomtest

    a = np.asarray(a_ok, dtype=bool)
    b = np.asarray(b_ok, dtype=bool)
    if a.shape != b.shape:
        raise ValueError(f"paired samples differ in length: {a.shape} and {b.shape}")
    only_a, only_b = int((a & ~b).sum()), int((~a & b).sum())
    discordant = only_a + only_b
    p = float(binomtest(only_a, discordant, 0.5).pvalue) if discordant else 1.0
    return {"pairs": int(a.size), "both": int((a & b).sum()), "only_a": only_a,
            "only_b": only_b, "neither": int((~a & ~b).sum()), "p": p}  # fmt: skip


def paired_times(a_times: Sequence[float], b_times: Sequence[float]) -> dict[str, Any]:
    """Wilcoxon signed-rank test of two methods' times to success on the seeds both succeed.

    NaN is "never". ``n``: seeds where both succeed; ``median_diff_s``: median of the paired
    differences A - B (negative: A faster), None without pairs; ``p``: two-sided
    :func:`scipy.stats.wilcoxon` (zero differences dropped, as Wilcoxon does; differences are
    rounded to the microsecond so that equal tick times tie), 1 when every difference is zero,
    None without pairs.
    """
    from scipy.stats import wilcoxon

    a = np.asarray(a_times, dtype=float)
    b = np.asarray(b_times, dtype=float)
    if a.shape != b.shape:
        raise ValueError(f"paired samples differ in length: {a.shape} and {b.shape}")
    both = np.isfinite(a) & np.isfinite(b)
    diff = np.round(a[both] - b[both], 6)
    if not diff.size:
        return {"n": 0, "median_diff_s": None, "p": None}
    p = float(wilcoxon(diff).pvalue) if np.any(diff != 0) else 1.0
    return {"n": int(diff.size), "median_diff_s": float(np.median(diff)), "p": p}


def hold_words(rows: Sequence[dict[str, Any]]) -> str:
    """The hold of the rows' held success in words: ``"1 s"``, or a general phrase when rows
    differ or say nothing (``success_hold_s`` None)."""
    holds = {r.get("success_hold_s") for r in rows} - {None}
    return f"{holds.pop():g} s" if len(holds) == 1 else "the scenario's success_hold_s"


def fmt_p(p: float | None) -> str:
    """A p-value cell: ``"-"`` for None, ``"<0.001"``, else three decimals (``"0.031"``)."""
    if p is None or not np.isfinite(p):
        return "-"
    return "<0.001" if p < 0.001 else f"{p:.3f}"


def median_finite(values: np.ndarray) -> float | None:
    values = np.asarray(values, dtype=float)
    values = values[np.isfinite(values)]
    return float(np.median(values)) if len(values) else None


def mean_finite(values: np.ndarray) -> float | None:
    values = np.asarray(values, dtype=float)
    values = values[np.isfinite(values)]
    return float(values.mean()) if len(values) else None


def min_finite(values: np.ndarray) -> float | None:
    values = np.asarray(values, dtype=float)
    values = values[np.isfinite(values)]
    return float(values.min()) if len(values) else None


def fmt(value: Any, decimals: int = 1, empty: str = "-") -> str:
    """A table cell: ``empty`` for None, integers as integers, floats with ``decimals``."""
    if value is None or (isinstance(value, float) and not np.isfinite(value)):
        return empty
    if isinstance(value, (int, np.integer)) and not isinstance(value, bool):
        return str(int(value))
    return f"{float(value):.{decimals}f}"


def text_table(head: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    """Columns aligned for a terminal: the first left-aligned, the others right-aligned."""
    widths = [max(len(str(c)) for c in col) for col in zip(head, *rows, strict=True)]

    def line(cells: Sequence[str]) -> str:
        first = f"{cells[0]:<{widths[0]}}"
        rest = [f"{c:>{w}}" for c, w in zip(cells[1:], widths[1:], strict=True)]
        return "  ".join([first, *rest]).rstrip()

    return "\n".join([line(head), *(line(r) for r in rows)]) + "\n"


def wrapped(paragraphs: Sequence[str], width: int = 96) -> str:
    """Notes under a terminal table, each paragraph wrapped to ``width``."""
    return "".join(textwrap.fill(p, width) + "\n" for p in paragraphs)


def pct_ci(pct: float | None, lo: float | None, hi: float | None) -> str:
    """``"80 (38-96)"``: a rate and its interval, in percent."""
    if pct is None:
        return "-"
    return f"{pct:.0f} ({lo:.0f}-{hi:.0f})"


def parallel_map(
    fn: Callable[..., Any], calls: Sequence[tuple], workers: int, progress: Callable | None = None
) -> list[Any]:
    """``[fn(*args) for args in calls]``, in local processes (spawn, :func:`process_pool`) when
    ``workers > 1``.

    For the few full episodes a report draws; sweeps go through :func:`run_sweep`.
    ``progress`` is called once per finished call.
    """
    if workers <= 1 or len(calls) <= 1:
        out = []
        for args in calls:
            out.append(fn(*args))
            if progress is not None:
                progress()
        return out
    # process_pool: Ctrl-C or a failed call kills the other workers instead of waiting for them
    with process_pool(min(workers, len(calls))) as pool:
        futures = submit_all(pool, fn, calls)
        for future in cf.as_completed(futures):
            future.result()  # raise early
            if progress is not None:
                progress()
        return [f.result() for f in futures]
